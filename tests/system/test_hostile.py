"""`kust run` against an attacker and an unlucky operator, with real processes on loopback.

Each probe ends with the run's stage1.json byte-identical to an undisturbed run, or with the run refused
with a clear message and the documented exit code. The attacker does what any local user can: reads the
coordinator's endpoint and the run id from the process list, and (to play a worker gone rogue) the
credentials in a worker's own environment (same user only). Probes that take long are marked slow.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

import messages as M
from nodes.runtime import close_session, free_port, session_config
from swarmproc import KustRun, alive, descendants, endpoint_and_run, environ, node_pids, result_line, write_profile

STRIDE = 3  # 479 asteroids x 401 epochs x 17 tofs in 8 tasks: a few seconds on 2 screeners
TIMEOUT = 240


def _profile(tmp_path, extra="", run_extra="", tables=""):
    p = write_profile(tmp_path / "p.toml", extra=extra, stride=STRIDE)
    if run_extra:
        p.write_text(p.read_text().replace('workers = 2\n', f'workers = 2\n{run_extra}\n'))
    if tables:
        p.write_text(p.read_text() + "\n" + tables)
    return p


def _run(tmp_path, *args, extra="", run_extra="", tables=""):
    prof = _profile(tmp_path, extra, run_extra, tables)
    return KustRun(["--profile", str(prof), "--out", str(tmp_path / "out"), *args], cwd=tmp_path)


def _wait(predicate, timeout) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def _up(run):
    assert run.wait_line(lambda l: l.startswith("stage 1: ") and "tasks done" in l, TIMEOUT), run.output


def _finish(run, timeout=TIMEOUT):
    rc = run.wait(timeout)
    return rc


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """stage1.json of an undisturbed run (authentication on, the default)."""
    tmp = tmp_path_factory.mktemp("reference")
    run = _run(tmp)
    try:
        assert _finish(run) == 0, run.output
    finally:
        run.kill_everything()
    return (tmp / "out" / "stage1.json").read_bytes()


def _client(endpoint, auth=None):
    conf = session_config("client", connect=[endpoint])
    if auth is not None:
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": auth["user"], "password": auth["password"]}))
    return zenoh.open(conf)


def _forged_finished(run_id):
    seq = M.Sequencer(run_id, "coordinator")  # claims to be the coordinator
    return M.RunFinished(header=seq.header(), status="ok", summary={"digest": "0" * 64, "n_kept": 3, "n_tasks": 8},
                         outputs={"stage1": "/tmp/forged-stage1.json"})


def _rogue_queue(session, run_id):
    seq = M.Sequencer(run_id, "coordinator")

    def answer(q):
        try:
            q.reply(q.key_expr, M.encode(M.WorkReply(header=seq.header(), status="run_over")))
        except Exception:
            pass

    return session.declare_queryable(f"kust/{run_id}/work/screener", answer)


def test_an_intruder_cannot_connect_and_a_worker_with_credentials_cannot_act_as_the_coordinator(tmp_path, reference):
    run = _run(tmp_path)
    sessions = []
    try:
        _up(run)
        endpoint, run_id = endpoint_and_run(run.proc.pid)
        # 1. no credentials, or made-up ones: refused at the door (so it reads nothing either)
        for auth in (None, {"user": "screener-1", "password": "guess"}, {"user": "evil-1", "password": "x"}):
            with pytest.raises(zenoh.ZError):
                _client(endpoint, auth)
        # 2. a worker's own credentials (its environment, readable by the same user only)
        stolen = json.loads(environ(node_pids(run.proc.pid)["screener-1"])["KUST_AUTH"])
        assert "identities" not in stolen  # a worker holds its own password, nobody else's
        s = _client(endpoint, stolen)
        spy = _client(endpoint, stolen)  # a second session: what the router lets through, not local delivery
        sessions += [s, spy]
        seen = []
        spy.declare_subscriber(f"kust/{run_id}/**", lambda smp: seen.append(str(smp.key_expr)))
        q = _rogue_queue(s, run_id)
        put = lambda k, b: s.put(f"kust/{run_id}/{k}", b, congestion_control=zenoh.CongestionControl.BLOCK)
        seq = M.Sequencer(run_id, "screener-2")
        forged_result = M.TaskResult(header=seq.header(), task_id="s1-b0000-l0000", kind="stage1.screen", attempt=1,
                                     worker_id="screener-2", elapsed_s=0.1, data={"candidates": [], "n_problems": 0})
        put("finished", M.encode(_forged_finished(run_id)))
        put("finished", b"\xc1")
        put("results/screener-2", M.encode(forged_result))
        put("tasks/screener-2", b"\x00")
        put("config", b"\x00")
        assert _finish(run) == 0, run.output
        q.undeclare()
        assert {k.split("/")[2] for k in seen} <= {"finished"}, set(seen)  # kust/<run>/** is refused it; at most RunFinished
    finally:
        for s in sessions:
            close_session(s)
        run.kill_everything()
    assert (tmp_path / "out" / "stage1.json").read_bytes() == reference
    assert "stage 1 ok" in run.output


def test_without_authentication_forged_and_garbage_runfinished_and_a_rogue_queue_change_nothing(tmp_path, reference):
    run = _run(tmp_path, "--no-auth")
    sessions = []
    try:
        _up(run)
        endpoint, run_id = endpoint_and_run(run.proc.pid)
        s = _client(endpoint)  # anyone on the host
        sessions.append(s)
        q = _rogue_queue(s, run_id)
        s.put(f"kust/{run_id}/finished", M.encode(_forged_finished(run_id)), congestion_control=zenoh.CongestionControl.BLOCK)
        s.put(f"kust/{run_id}/finished", b"\x01", congestion_control=zenoh.CongestionControl.BLOCK)
        assert _finish(run) == 0, run.output
        q.undeclare()
    finally:
        for s in sessions:
            close_session(s)
        run.kill_everything()
    assert (tmp_path / "out" / "stage1.json").read_bytes() == reference
    assert "ignored" in run.output and "the coordinator did not send" in run.output, run.output


def test_lost_workers_and_a_lost_recorder_are_restarted_with_exit_0(tmp_path, reference):
    run = _run(tmp_path)
    try:
        _up(run)
        pids = node_pids(run.proc.pid)
        for nid in ("screener-1", "screener-2", "recorder"):
            os.kill(pids[nid], signal.SIGKILL)  # someone else kills them (not the launcher)
        assert _finish(run) == 0, run.output
    finally:
        run.kill_everything()
    out = run.output
    assert (tmp_path / "out" / "stage1.json").read_bytes() == reference
    assert out.count("restarted (") == 3, out
    assert "lost: recorder (recorder) exited with status -9 (restarted)" in out, out
    assert f"recording from now on to {tmp_path / 'out' / 'run.1.mcap'}" in out and "note: the recorder was restarted" in out, out


def test_config_and_cli_probes_get_one_line_and_exit_2(tmp_path):
    cases = {
        '[screener]\nheartbeat_s = "often"\n': "[screener] heartbeat_s: expected a positive number, got 'often'",
        "[coordinator]\nlease_sec = 30\n": "[coordinator] unknown key 'lease_sec'",
        "[screener]\nlease_sec = 30\n": "[screener] lease_sec: unknown key",
        "[recorder]\nlease_sec = 30\n": "[recorder] lease_sec: unknown key",
        "[recorder]\nchunk_size = -1\n": "[recorder] chunk_size: expected an integer >= 1024",
        "[shooter]\nprefetch = 3\n": "[shooter] prefetch: expected true or false",
        "[coordinator]\nx = " + "[" * 200 + "]" * 200 + "\n": "nested at most 32 deep",
        "[screener]\nheartbeat_s = " + "[" * 200 + "]" * 200 + "\n": "nested at most 32 deep",
    }
    for text, expected in cases.items():
        prof = tmp_path / "bad.toml"
        prof.write_text(text)
        p = subprocess.run([sys.executable, "-m", "kust", "run", "--profile", str(prof), "--out", str(tmp_path / "o")],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and expected in p.stderr and str(prof) in p.stderr, (text[:40], p.stderr)
        assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr, p.stderr
    node = [sys.executable, "-m", "kust", "node", "screener", "--run", "r1"]
    loose = tmp_path / "loose.auth.json"
    loose.write_text("{}")
    loose.chmod(0o644)
    other = tmp_path / "other.auth.json"
    other.write_text(json.dumps({"format": "kust.auth/1", "run_id": "r2", "user": "w", "password": "p", "role": "screener"}))
    other.chmod(0o600)
    for args, expected in (
        (["--auth", str(loose)], "expected a file readable by its owner only"),
        (["--auth", str(other)], "expected credentials for run 'r1'"),
        (["--listen", "tls/127.0.0.1:7447"], "expected TLS keys"),
        (["--connect", "tcp/localhost"], "expected HOST:PORT"),
        (["--connect", "carrier-pigeon/127.0.0.1:1"], "expected a protocol"),
        (["--set", "prefetch=" + "[" * 5000 + "]" * 5000], "nested at most 32 deep"),
        (["--set", "heartbeat_s=\"often\""], "heartbeat_s: expected a positive number"),
    ):
        p = subprocess.run(node + args, capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and expected in p.stderr, (args[:1], p.stderr)
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_a_standalone_worker_without_coordinator_gives_up(tmp_path):
    p = subprocess.run([sys.executable, "-m", "kust", "node", "screener", "--run", "lonely", "--mode", "client",
                        "--connect", f"tcp/127.0.0.1:{free_port()}", "--set", "coordinator_timeout_s=1"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 3, p.stderr
    assert "no coordinator answered" in p.stderr and "giving up" in p.stderr


@pytest.mark.slow
def test_a_task_grabber_cannot_exhaust_the_reissue_budget(tmp_path, reference):
    """A fake worker with a live token takes every task it can and never answers (no auth)."""
    # the real screeners hold one task at a time: a heartbeat renews only the task a worker computes, so a
    # prefetched task of an honest screener would expire too when a task takes longer than lease_s
    run = _run(tmp_path, "--no-auth", extra="lease_s = 2.0\nmax_reissues = 1\nmax_strikes = 3",
               tables="[screener]\nprefetch = false\n")
    sessions = []
    try:
        _up(run)
        endpoint, run_id = endpoint_and_run(run.proc.pid)
        s = _client(endpoint)
        sessions.append(s)
        token = s.liveliness().declare_token(f"kust/{run_id}/alive/screener/grabber")  # kept: dropped, it is undeclared
        seq = M.Sequencer(run_id, "grabber")
        grabbed = 0
        statuses = []
        for _ in range(200):  # bounded: ask until the run is over
            if run.proc.poll() is not None:
                break
            req = M.WorkRequest(header=seq.header(), worker_id="grabber", role="screener")
            for r in s.get(f"kust/{run_id}/work/screener", payload=M.encode(req), timeout=2.0):
                st = M.decode(r.ok.payload.to_bytes()).status if r.ok is not None else r.err
                statuses.append(st)
                if st == "task":
                    grabbed += 1
            time.sleep(0.1)  # a grabber's own pace, not a wait for a condition
        assert _finish(run) == 0, run.output
    finally:
        for s in sessions:
            close_session(s)
        run.kill_everything()
    assert grabbed >= 1, statuses[:20]
    assert (tmp_path / "out" / "stage1.json").read_bytes() == reference


@pytest.mark.slow
def test_a_flood_of_junk_costs_less_than_twice_the_run(tmp_path, reference):
    def elapsed(output):
        for line in output.splitlines():
            if " stage 1 ok in " in line:
                return float(line.split(" stage 1 ok in ")[1].split()[0])
        raise AssertionError(output)

    base = _run(tmp_path / "base" if (tmp_path / "base").mkdir() is None else None, "--no-auth")
    try:
        assert _finish(base) == 0, base.output
    finally:
        base.kill_everything()
    (tmp_path / "flood").mkdir()
    run = _run(tmp_path / "flood", "--no-auth")
    sessions = []
    try:
        _up(run)
        endpoint, run_id = endpoint_and_run(run.proc.pid)
        s = _client(endpoint)
        sessions.append(s)
        pubs = [s.declare_publisher(f"kust/{run_id}/{k}", congestion_control=zenoh.CongestionControl.BLOCK)
                for k in ("results/evil-1", "failures/evil-1", "status/evil-1", "finished")]
        for i in range(20000):
            pubs[i % len(pubs)].put(b"\x81\xa5_type\xa3bad" + i.to_bytes(4, "little"))
        assert _finish(run) == 0, run.output
    finally:
        for s in sessions:
            close_session(s)
        run.kill_everything()
    assert (tmp_path / "flood" / "out" / "stage1.json").read_bytes() == reference
    t_base, t_flood = elapsed(base.output), elapsed(run.output)
    print(f"flood: undisturbed {t_base:.1f} s, with 20 000 junk messages {t_flood:.1f} s")
    assert t_flood < 2 * t_base, (t_base, t_flood)
    log = (tmp_path / "flood" / "out" / "nodes.log").read_text()
    assert log.count("rejected") < 200, log.count("rejected")


@pytest.mark.slow
def test_every_screener_killed_and_no_restarts_left_fails_the_run_with_a_clear_message(tmp_path):
    # stall_s counts from the coordinator's start, before the screeners' warm-up: longer than a start-up
    stall_s = 20.0
    run = _run(tmp_path, extra=f"stall_s = {stall_s}", run_extra="max_restarts = 0")
    try:
        _up(run)
        pids = node_pids(run.proc.pid)
        t0 = time.monotonic()
        for nid in ("screener-1", "screener-2"):
            os.kill(pids[nid], signal.SIGKILL)
        rc = _finish(run, stall_s + 60)
        took = time.monotonic() - t0
    finally:
        run.kill_everything()
    assert rc == 1, run.output
    assert took < stall_s + 30, took  # a bounded wait, not a silent one
    assert "stalled:" in run.output and "no live screener" in run.output, run.output


def test_a_fake_worker_returning_fabricated_transfers_changes_nothing(tmp_path, reference):
    """Without authentication, `evil-1` (a liveliness token of its own) asks for work and answers every task
    it gets at once with a fabricated transfer (a 1-day flight at |v_inf| 0.001 km/s): each is rejected by
    the coordinator's check, the task goes to a real screener, and stage1.json is unchanged."""
    run = _run(tmp_path, "--no-auth")
    sessions = []
    forged = 0
    try:
        # ask from the moment the coordinator listens: the real screeners are still warming up then, so the
        # fake one gets tasks even on a loaded machine
        assert _wait(lambda: "coordinator" in node_pids(run.proc.pid), TIMEOUT), run.output
        endpoint, run_id = endpoint_and_run(run.proc.pid)
        s = None
        deadline = time.monotonic() + TIMEOUT
        while s is None:  # until the coordinator listens (bounded)
            try:
                s = _client(endpoint)
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        sessions.append(s)
        token = s.liveliness().declare_token(f"kust/{run_id}/alive/screener/evil-1")  # noqa: F841 (kept alive)
        pub = s.declare_publisher(f"kust/{run_id}/results/evil-1", congestion_control=zenoh.CongestionControl.BLOCK)
        seq = M.Sequencer(run_id, "evil-1")
        for _ in range(300):  # bounded: ask until the run is over
            if run.proc.poll() is not None:
                break
            req = M.WorkRequest(header=seq.header(), worker_id="evil-1", role="screener")
            for r in s.get(f"kust/{run_id}/work/screener", payload=M.encode(req), timeout=2.0):
                if r.ok is None:
                    continue
                reply = M.decode(r.ok.payload.to_bytes())
                if reply.status != "task":
                    continue
                t = reply.task
                launch = float(t.params["launch_first_mjd"])
                cand = {"body": t.params["bodies"][0], "launch_mjd": launch, "arrival_mjd": launch + 1.0,
                        "vinf_kms": [0.001, 0.0, 0.0], "vinf_norm_kms": 0.001}
                pub.put(M.encode(M.TaskResult(header=seq.header(t.id), task_id=t.task_id, kind=t.kind, attempt=t.attempt,
                                              worker_id="evil-1", elapsed_s=0.1, data={"candidates": [cand], "n_problems": 1})))
                forged += 1
            time.sleep(0.05)  # the fake worker's own pace, not a wait for a condition
        rc = _finish(run)
    finally:
        for s in sessions:
            close_session(s)
        run.kill_everything()
    assert forged >= 1
    assert rc == 0, run.output
    assert (tmp_path / "out" / "stage1.json").read_bytes() == reference
    log = (tmp_path / "out" / "nodes.log").read_text()
    assert "evil-1" in log and "rejected" in log, log[-2000:]


def test_without_authentication_results_forged_in_a_real_workers_name_change_nothing(tmp_path, reference):
    """Anyone on the host sees the Task messages: the first task is answered at once in its holder's name with
    a fabricated transfer (rejected by the content check; the holder's own result is taken when it comes),
    the second in the other screener's name (an attempt never issued to it: ignored). stage1.json is
    unchanged and `kust replay --verify` says OK, with both as notes."""
    run = _run(tmp_path, "--no-auth")
    sessions, sent = [], []
    try:
        _up(run)
        endpoint, run_id = endpoint_and_run(run.proc.pid)
        s = _client(endpoint)
        sessions.append(s)
        lock = threading.Lock()

        def on_task(sample):
            t = M.decode(sample.payload.to_bytes(), M.Task)
            with lock:
                if len(sent) >= 2 or t.attempt != 1:
                    return
                who = t.worker_id if not sent else ("screener-2" if t.worker_id == "screener-1" else "screener-1")
                launch = float(t.params["launch_first_mjd"])
                cand = {"body": t.params["bodies"][0], "launch_mjd": launch, "arrival_mjd": launch + 1.0,
                        "vinf_kms": [0.001, 0.0, 0.0], "vinf_norm_kms": 0.001}
                seq = M.Sequencer(run_id, who, start=10**6)
                s.put(f"kust/{run_id}/results/{who}", M.encode(M.TaskResult(
                    header=seq.header(t.id), task_id=t.task_id, kind=t.kind, attempt=t.attempt, worker_id=who, elapsed_s=0.1,
                    data={"candidates": [cand], "n_problems": 1})), congestion_control=zenoh.CongestionControl.BLOCK)
                sent.append((t.task_id, who == t.worker_id))

        s.declare_subscriber(f"kust/{run_id}/tasks/*", on_task)
        rc = _finish(run)
    finally:
        for s in sessions:
            close_session(s)
        run.kill_everything()
    assert rc == 0, run.output
    assert len(sent) == 2 and [holder for _, holder in sent] == [True, False], sent
    assert (tmp_path / "out" / "stage1.json").read_bytes() == reference
    rv = subprocess.run([sys.executable, "-m", "kust", "replay", str(tmp_path / "out" / "run.mcap"), "--verify"],
                        capture_output=True, text=True, timeout=120)
    assert rv.returncode == 0 and "OK: every decision re-derives" in rv.stdout, rv.stdout + rv.stderr
    assert f"result for {sent[0][0]} from " in rv.stdout and "has invalid data" in rv.stdout, rv.stdout
    assert f"result for {sent[1][0]} attempt 1 from " in rv.stdout and "not issued to that worker (ignored)" in rv.stdout, rv.stdout


def test_a_flood_of_junk_claiming_20000_senders_is_reported_a_bounded_number_of_times(tmp_path, reference):
    """20 000 malformed payloads in a fraction of a second on four keys, each claiming another sender (so
    that rejections cannot be summed per sender): the result is unchanged, and the nodes' log lines and
    Rejected messages stay bounded (they are summed once a node has seen RejectionSummary.MAX_PAIRS)."""
    import msgpack

    run = _run(tmp_path, "--no-auth")
    sessions = []
    try:
        _up(run)
        endpoint, run_id = endpoint_and_run(run.proc.pid)
        s = _client(endpoint)
        sessions.append(s)
        pubs = [s.declare_publisher(f"kust/{run_id}/{k}", congestion_control=zenoh.CongestionControl.BLOCK)
                for k in ("results/evil-1", "failures/evil-1", "status/evil-1", "finished")]
        for i in range(20000):
            pubs[i % len(pubs)].put(msgpack.packb({"_type": "kust.TaskResult/1", "header": {"sender": f"e{i:05d}"}, "x": i}))
        rc = _finish(run)
    finally:
        for s in sessions:
            close_session(s)
        run.kill_everything()
    assert rc == 0, run.output
    assert (tmp_path / "out" / "stage1.json").read_bytes() == reference
    log = (tmp_path / "out" / "nodes.log").read_text()
    n_lines = sum("rejected" in line for line in log.splitlines())
    rep = subprocess.run([sys.executable, "-m", "kust", "inspect", "--json", str(tmp_path / "out" / "run.mcap")],
                         capture_output=True, text=True, timeout=120)
    assert rep.returncode == 0, rep.stderr
    n_rejected_msgs = sum(c["count"] for c in json.loads(rep.stdout)["channels"] if c["type"] == "kust.Rejected/1")
    print(f"flood from 20 000 claimed senders: {n_lines} log lines, {n_rejected_msgs} Rejected messages")
    assert n_lines < 500 and n_rejected_msgs < 500, (n_lines, n_rejected_msgs)
