"""The coordinator node alone, driven by a test session acting as its workers (real zenoh on loopback)."""

import signal
import time

import zenoh

import messages as M
from kust.tour import screening


GRID = {"bodies": ["2007FS3", "2008CE119", "65733", "3361"], "chunk_bodies": 2}  # 2 tasks


def _start(h, **options):
    opts = {"stage1": GRID, "retry_after_s": 0.05, "linger_s": 0.5, "heartbeat_s": 0.2, **options}
    p = h.node("coordinator", "--mode", "router", "--listen", h.endpoint, node_id="coordinator", options=opts)
    h.open("client", connect=[h.endpoint], proc=p)
    alive = h.collect_alive()
    assert alive.wait_for(lambda it: "coordinator" in h.alive_ids(it), 30, p), p.log
    return p


def _result(h, task, worker_id, data=None):
    seq = M.Sequencer(h.run_id, worker_id)
    data = data if data is not None else screening.screen(dict(task.params)).as_dict()
    return M.TaskResult(header=seq.header(task.id), task_id=task.task_id, kind=task.kind, attempt=task.attempt,
                        worker_id=worker_id, elapsed_s=0.01, data=data)


def test_coordinator_hands_out_tasks_merges_results_and_ends_the_run(harness, tmp_path):
    h = harness
    p = _start(h, out_dir=str(tmp_path), linger_s=60.0)
    token = h.token("w1")
    alive = h.collect_alive()
    assert alive.wait_for(lambda it: "w1" in h.alive_ids(it))
    tasks_seen = h.collect(f"kust/{h.run_id}/tasks/*")
    finished = h.collect(f"kust/{h.run_id}/finished")
    stages = h.collect(f"kust/{h.run_id}/stages/*")
    cands = h.collect(f"kust/{h.run_id}/candidates/*")
    pub = h.publisher(f"kust/{h.run_id}/results/w1")
    h.wait_matching(pub)

    got = []
    for _ in range(2):
        reply = h.request("w1")
        assert reply.status == "task" and reply.task.worker_id == "w1" and reply.task.attempt == 1
        got.append(reply.task)
    assert h.request("w1").status == "none_yet"  # both tasks out, none done yet
    assert tasks_seen.wait_for(lambda it: len(it) == 2)
    assert sorted(t.task_id for t in tasks_seen.decoded(M.Task)) == sorted(t.task_id for t in got)

    for t in got:
        pub.put(M.encode(_result(h, t, "w1")))
    assert finished.wait_for(lambda it: len(it) == 1, 30, p), p.log
    fin = finished.decoded(M.RunFinished)[0]
    assert fin.status == "ok"
    expected = screening.merge_stage1(screening.screen(dict(t.params)).candidates for t in got)
    assert fin.summary["n_kept"] == len(expected) > 0
    assert fin.summary["digest"] == screening.stage1_digest(expected)
    assert cands.wait_for(lambda it: len(it) == len(expected))
    assert [screening.Transfer.from_dict(c.fields_map()) for c in cands.decoded(M.LaunchCandidate)] == expected
    assert stages.decoded(M.StageSummary)[0].digest == fin.summary["digest"]
    head, kept = screening.read_stage1(tmp_path / "stage1.json")
    assert kept == expected

    assert h.request("w1").status == "run_over"  # it lingers while a worker is alive
    assert p.proc.poll() is None
    token.undeclare()  # the last worker left: the coordinator leaves too
    assert p.wait(30) == 0, p.log


def test_wrong_run_in_the_header_is_answered_wrong_run(harness):
    h = harness
    p = _start(h)
    reply = h.request("w1", header_run="some-other-run")
    assert reply.status == "wrong_run" and reply.task is None
    assert h.request("w1").status == "task"  # the coordinator is fine
    assert p.proc.poll() is None


def test_failed_task_is_retried_then_given_up(harness):
    h = harness
    p = _start(h, max_failures=2)
    fpub = h.publisher(f"kust/{h.run_id}/failures/w1")
    h.wait_matching(fpub)
    finished = h.collect(f"kust/{h.run_id}/finished")
    first = h.request("w1").task
    seq = M.Sequencer(h.run_id, "w1")
    fpub.put(M.encode(M.TaskFailure(header=seq.header(), task_id=first.task_id, kind=first.kind, attempt=1,
                                    worker_id="w1", error="RuntimeError: boom", traceback="Traceback ...")))
    # the failed task comes back (attempt 2) before the other one: wait on replies
    again, others = None, []
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        r = h.request("w1")
        if r.status == "task" and r.task.task_id == first.task_id:
            again = r.task
            break
        if r.status == "task":
            others.append(r.task)  # the other task, if the failure had not arrived yet
    assert again is not None and again.attempt == 2
    fpub.put(M.encode(M.TaskFailure(header=seq.header(), task_id=first.task_id, kind=first.kind, attempt=2,
                                    worker_id="w1", error="RuntimeError: boom again")))
    rpub = h.publisher(f"kust/{h.run_id}/results/w1")
    h.wait_matching(rpub)
    if not others:
        r = h.request("w1")
        assert r.status == "task" and r.task.task_id != first.task_id
        others.append(r.task)
    for t in others:
        rpub.put(M.encode(_result(h, t, "w1")))
    assert finished.wait_for(lambda it: len(it) == 1, 30, p), p.log
    fin = finished.decoded(M.RunFinished)[0]
    assert fin.status == "failed" and fin.summary["failed_tasks"] == [first.task_id]
    assert "boom again" in " ".join(fin.summary["errors"][first.task_id])
    assert p.wait(30) == 1


def test_task_of_a_vanished_worker_is_reissued(harness):
    h = harness
    p = _start(h)
    token = h.token("wdead")
    alive = h.collect_alive()
    assert alive.wait_for(lambda it: "wdead" in h.alive_ids(it))
    lost = h.request("wdead").task
    token.undeclare()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        r = h.request("w2")
        if r.status == "task" and r.task.task_id == lost.task_id:
            assert r.task.attempt == 2 and r.task.worker_id == "w2"
            break
    else:
        raise AssertionError(f"task {lost.task_id} was not re-issued\n{p.log}")
    assert p.wait_log(lambda log: "re-queued" in log), p.log


def test_expired_lease_is_reissued(harness):
    h = harness
    p = _start(h, lease_s=0.3)
    a = h.request("wslow").task
    b = h.request("wslow").task
    seen = {}
    deadline = time.monotonic() + 30  # a timeout, not an expectation: leases expire after 0.3 s
    while time.monotonic() < deadline:
        r = h.request("w2")
        if r.status == "task":
            seen[r.task.task_id] = r.task.attempt
        if len(seen) == 2:
            break
    assert seen == {a.task_id: 2, b.task_id: 2}, p.log
    assert p.wait_log(lambda log: "expired" in log), p.log


def test_malformed_messages_are_rejected_logged_and_survived(harness):
    h = harness
    p = _start(h)
    rejected = h.collect(f"kust/{h.run_id}/rejected/*")
    pub = h.publisher(f"kust/{h.run_id}/results/w1")
    fpub = h.publisher(f"kust/{h.run_id}/failures/w1")
    h.wait_matching(pub)
    h.wait_matching(fpub)
    task = h.request("w1").task
    good = _result(h, task, "w1")
    other_worker = _result(h, task, "w9")  # valid message, but on w1's key
    wrong_type = M.NodeStatus(header=M.Sequencer(h.run_id, "w1").header(), node_id="w1", role="screener", state="idle")
    bad_data = _result(h, task, "w1", data={"candidates": [{"body": "x"}], "n_problems": 1})
    pub.put(b"\x00garbage")
    pub.put(M.encode(other_worker))
    pub.put(M.encode(wrong_type))
    pub.put(b"\x81" + b"\xa5_type" + b"\xc0" * 10)
    fpub.put(b"\xff" * 100)
    pub.put(M.encode(bad_data))
    h.request("w1", raw=b"not a request", timeout=1.0)
    assert rejected.wait_for(lambda it: len(it) >= 7, 30, p), (len(rejected.items), p.log)
    rej = rejected.decoded(M.Rejected)
    assert {r.key for r in rej} >= {f"kust/{h.run_id}/results/w1", f"kust/{h.run_id}/failures/w1", f"kust/{h.run_id}/work/screener"}
    assert all(r.node_id == "coordinator" and r.error for r in rej)
    assert any("worker_id" in r.error for r in rej)
    assert p.wait_log(lambda log: log.count("rejected") >= 7), p.log
    # still working: the bad result did not complete the task, the good one does
    assert p.proc.poll() is None
    finished = h.collect(f"kust/{h.run_id}/finished")
    pub.put(M.encode(good))
    other = h.request("w1").task  # the second of the two tasks
    assert other.task_id != task.task_id
    pub.put(M.encode(_result(h, other, "w1")))
    assert finished.wait_for(lambda it: len(it) == 1, 30, p), p.log  # the good results completed the run
    fin = finished.decoded(M.RunFinished)[0]
    assert fin.status == "ok" and fin.summary["n_reissued"] == 0


def _status(h, worker_id, state, current_task=""):
    return M.NodeStatus(header=M.Sequencer(h.run_id, worker_id).header(), node_id=worker_id, role="screener",
                        state=state, current_task=current_task)


def test_an_assignment_the_worker_never_received_expires_despite_its_heartbeats(harness):
    # the reply to a query can be lost (the worker's query timed out); the worker's heartbeats name the
    # task it computes, so they renew that one only, and the lost assignment expires and is re-issued
    h = harness
    p = _start(h, lease_s=1.0)
    status = h.publisher(f"kust/{h.run_id}/status/wbusy")
    h.wait_matching(status)
    lost = h.request("wbusy").task  # never computed
    kept = h.request("wbusy").task  # computed: its heartbeats name it
    reissued = None
    deadline = time.monotonic() + 30  # a timeout, not an expectation: the lease is 1 s
    while time.monotonic() < deadline and reissued is None:
        status.put(M.encode(_status(h, "wbusy", "busy", kept.task_id)))
        r = h.request("w2", timeout=1.0)
        if r is not None and r.status == "task":
            reissued = r.task
        time.sleep(0.1)
    assert reissued is not None and reissued.task_id == lost.task_id and reissued.attempt == 2, p.log
    assert r.status == "task"
    assert h.request("w2").status == "none_yet"  # the task its heartbeats named stays with wbusy


def _rejections_in_log(log):
    """Rejections a node's log reports: one per 'rejected N bytes' line, N per 'rejected N more payloads'."""
    import re

    return (len(re.findall(r"rejected \d+ bytes", log))
            + sum(int(n) for n in re.findall(r"rejected (\d+) more payloads", log)))


def test_hostile_results_do_not_stop_the_coordinator(harness):
    h = harness
    p = _start(h)
    pub = h.publisher(f"kust/{h.run_id}/results/w1")
    h.wait_matching(pub)
    task = h.request("w1").task
    body = task.params["bodies"][0]
    cand = {"body": body, "launch_mjd": 57040.0, "arrival_mjd": 57060.0, "vinf_kms": [1.0, 1.0, 1.0], "vinf_norm_kms": 1.7320508075688772}
    hostile = [
        {"candidates": [], "n_problems": float("inf")},
        {"candidates": [dict(cand, arrival_mjd=57030.0)], "n_problems": 1},
        {"candidates": [dict(cand, vinf_kms=[float("nan"), 1.0, 1.0])], "n_problems": 1},
        {"candidates": [dict(cand, body="1580")], "n_problems": 1},  # not a body of this task
    ]
    for data in hostile:
        pub.put(M.encode(_result(h, task, "w1", data=data)))
    assert p.wait_log(lambda log: _rejections_in_log(log) >= len(hostile), 30), p.log
    # an attempt that was never issued does not complete a task
    other = h.request("w1").task
    pub.put(M.encode(_result(h, M.Task(header=other.header, task_id=other.task_id, kind=other.kind, stage=1, attempt=7,
                                         worker_id="w1", lease_s=1.0, params=other.params), "w1")))
    assert p.wait_log(lambda log: "attempt 7 was never issued to w1" in log, 30), p.log
    assert p.proc.poll() is None, p.log


def test_sigterm_is_a_clean_shutdown(harness):
    h = harness
    p = _start(h)
    finished = h.collect(f"kust/{h.run_id}/finished")
    alive = h.collect_alive()
    assert alive.wait_for(lambda it: "coordinator" in h.alive_ids(it))
    p.signal(signal.SIGTERM)
    assert p.wait(20) == 0, p.log
    assert finished.wait_for(lambda it: len(it) == 1, 5)
    assert finished.decoded(M.RunFinished)[0].status == "stopped"
    assert p.wait_log(lambda log: "signal SIGTERM" in log), p.log


def test_no_new_work_while_no_recorder_is_live_then_on_again(harness):
    """With require_recorder, the loss of the last recorder holds new work back until a recorder is live
    again (a restarted one records from then on), and for at most recorder_timeout_s."""
    h = harness
    grid = {"bodies": ["2007FS3", "2008CE119", "65733", "3361", "1580", "1620"], "chunk_bodies": 1}  # 6 tasks
    p = _start(h, stage1=grid, require_recorder=True, recorder_timeout_s=4.0, max_held=10)
    h.collect(f"kust/{h.run_id}/config")  # the test session records RunConfig, as a recorder would
    rec = h.token("rec", role="recorder")
    assert p.wait_log(lambda log: "run " in log and " open: " in log, 15.0), p.log
    assert h.request("w1").status == "task"
    rec.undeclare()
    del h._tokens["rec"]
    assert p.wait_log(lambda log: "no recorder is live: no new work" in log, 10.0), p.log
    assert h.request("w1").status == "none_yet"
    h.token("rec", role="recorder")  # a new recorder
    assert p.wait_log(lambda log: "recorder rec is back after" in log, 10.0), p.log
    assert h.request("w1").status == "task"
    h._tokens.pop("rec").undeclare()
    assert p.wait_log(lambda log: log.count("no recorder is live: no new work") == 2, 10.0), p.log
    assert h.request("w1").status == "none_yet"
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and h.request("w1").status != "task":  # recorder_timeout_s passed: on without
        time.sleep(0.2)
    assert "handing out work again, unrecorded" in p.log, p.log
