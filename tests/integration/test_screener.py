"""The screener node alone, against a test session playing the coordinator (real zenoh on loopback)."""

import queue
import signal


import messages as M
from kust.tour import screening

PARAMS = screening.make_tasks(screening.resolve_grid({"bodies": ["2007FS3", "3361"], "chunk_bodies": 2}))[0].params
# ~0.5 million Lambert problems: many heartbeat periods (0.05 s) long
LONG = screening.make_tasks(screening.resolve_grid({"max_bodies": 150, "chunk_bodies": 150}))[0].params


class FakeCoordinator:
    """A queryable on kust/<run>/work/screener answering from a script of replies (then none_yet)."""

    def __init__(self, h, run_id=None):
        self.h = h
        self.run_id = run_id or h.run_id
        self.seq = M.Sequencer(self.run_id, "fake-coordinator")
        self.script: queue.Queue = queue.Queue()
        self.requests: queue.Queue = queue.Queue()
        self.qbl = h.session.declare_queryable(f"kust/{self.run_id}/work/screener", self._on_query)

    def _on_query(self, q):
        # test double: answering inside the callback is fine here (tiny, no shared state but queues)
        self.requests.put(q.payload.to_bytes())
        try:
            item = self.script.get_nowait()
        except queue.Empty:
            item = M.encode(M.WorkReply(header=self.seq.header(), status="none_yet", retry_after_s=0.05))
        q.reply(q.key_expr, item)
        q.drop()

    def task(self, task_id, worker_id, params, kind=screening.TASK_KIND, attempt=1):
        t = M.Task(header=self.seq.header(), task_id=task_id, kind=kind, stage=1, attempt=attempt,
                   worker_id=worker_id, lease_s=30.0, params=params)
        self.script.put(M.encode(M.WorkReply(header=self.seq.header(), status="task", task=t)))
        return t

    def say(self, status):
        self.script.put(M.encode(M.WorkReply(header=self.seq.header(), status=status)))

    def raw(self, payload: bytes):
        self.script.put(payload)


def _start_screener(h, node_id="scr-1", run_id=None):
    if h.session is None:
        h.open("router", listen=[h.endpoint])
    alive = h.collect_alive(f"kust/{run_id or h.run_id}/alive/**")
    p = h.node("screener", "--mode", "client", "--connect", h.endpoint, node_id=node_id, run_id=run_id,
               options={"heartbeat_s": 0.05, "max_backoff_s": 0.2}, env={"NUMBA_NUM_THREADS": "1"})
    assert alive.wait_for(lambda it: node_id in h.alive_ids(it), 120, p), p.log
    return p, alive


def test_screener_computes_tasks_reports_failures_and_survives_bad_input(harness):
    h = harness
    h.open("router", listen=[h.endpoint])
    fake = FakeCoordinator(h)
    results = h.collect(f"kust/{h.run_id}/results/*")
    failures = h.collect(f"kust/{h.run_id}/failures/*")
    rejected = h.collect(f"kust/{h.run_id}/rejected/*")
    status = h.collect(f"kust/{h.run_id}/status/*")
    p, alive = _start_screener(h)

    t1 = fake.task("t-good", "scr-1", PARAMS)
    assert results.wait_for(lambda it: len(it) == 1, 60, p), p.log
    res = results.decoded(M.TaskResult)[0]
    assert (res.task_id, res.attempt, res.worker_id, res.header.parent_id) == ("t-good", 1, "scr-1", t1.id)
    assert res.data == screening.screen(PARAMS).as_dict()  # bit for bit what the pure function gives
    assert results.items[0][0] == f"kust/{h.run_id}/results/scr-1"

    fake.task("t-bad", "scr-1", {**PARAMS, "bodies": ["no-such-asteroid"]}, attempt=2)
    fake.task("t-kind", "scr-1", PARAMS, kind="no.such.kind")
    assert failures.wait_for(lambda it: len(it) == 2, 60, p), p.log
    f_bad, f_kind = failures.decoded(M.TaskFailure)
    assert f_bad.task_id == "t-bad" and f_bad.attempt == 2 and "no-such-asteroid" in f_bad.error
    assert "Traceback" in f_bad.traceback and "screen" in f_bad.traceback
    assert f_kind.task_id == "t-kind" and "no.such.kind" in f_kind.error

    fake.raw(b"\x93garbage")  # an undecodable reply
    fake.task("t-other", "someone-else", PARAMS)  # a task addressed to another worker
    fake.task("t-good2", "scr-1", PARAMS)
    assert results.wait_for(lambda it: len(it) == 2, 60, p), p.log
    assert rejected.wait_for(lambda it: len(it) >= 2, 30, p), p.log
    assert all(r.node_id == "scr-1" for r in rejected.decoded(M.Rejected))
    assert p.proc.poll() is None

    fake.task("t-long", "scr-1", LONG)  # heartbeats say busy with it while it computes
    assert results.wait_for(lambda it: len(it) == 3, 60, p), p.log
    assert any(s.state == "busy" and s.current_task == "t-long" for s in status.decoded(M.NodeStatus))
    fake.say("run_over")
    assert p.wait(30) == 0, p.log
    assert alive.wait_for(lambda it: "scr-1" not in h.alive_ids(it), 10)
    last = status.decoded(M.NodeStatus)[-1]
    assert last.state == "stopped" and last.tasks_done == 5  # 3 results + 2 failures; t-other was rejected


def test_screener_of_another_run_gets_no_work(harness):
    h = harness
    h.open("router", listen=[h.endpoint])
    fake_a = FakeCoordinator(h)  # run A's work queue: it would hand out a task to anyone asking
    fake_a.task("t-a", "scr-b", PARAMS)
    other_run = h.run_id + "-b"
    fake_b = FakeCoordinator(h, run_id=other_run)  # only counts run B's requests (answers none_yet)
    results = h.collect("kust/**/results/*")
    p, _ = _start_screener(h, node_id="scr-b", run_id=other_run)
    for _ in range(3):  # it is asking, on its own run's key
        req = M.decode(fake_b.requests.get(timeout=30), M.WorkRequest)
        assert req.header.run_id == other_run and req.worker_id == "scr-b"
    assert fake_a.requests.empty() and fake_a.script.qsize() == 1  # run A never heard of it
    assert results.items == []
    assert p.proc.poll() is None


def test_screener_without_coordinator_waits_and_stops_on_sigterm(harness):
    h = harness
    p, alive = _start_screener(h, node_id="scr-lone")
    status = h.collect(f"kust/{h.run_id}/status/*")
    assert status.wait_for(lambda it: len(it) >= 2, 30, p)  # heartbeats while nobody answers
    p.signal(signal.SIGTERM)
    assert p.wait(30) == 0, p.log
    assert alive.wait_for(lambda it: "scr-lone" not in h.alive_ids(it), 10)
    assert p.wait_log(lambda log: "no coordinator answers" in log and "signal SIGTERM" in log), p.log
