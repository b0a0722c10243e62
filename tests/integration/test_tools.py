"""kust inspect / kust replay / kust replay --verify on real recordings.

The recordings are made by nodes.recorder.RunRecorder from a stage-one run executed in this process with
the real screening functions (a small grid; a failure, a lost worker and a duplicate result on purpose),
and by a live recorder re-recording a replay. Tampered copies must be caught by --verify. (The launcher
end-to-end — real coordinator, screeners and recorder, then inspect and --verify — is in tests/system.) Zenoh sessions are on tcp/127.0.0.1 with ports
chosen at run time and multicast scouting off; tests wait on liveliness or on counts, never on a sleep.
"""

from __future__ import annotations

import dataclasses
import io
import json
import subprocess
import sys
import threading
import time
from contextlib import redirect_stdout
from pathlib import Path

import pytest
import zenoh

import messages as m
from nodes.runtime import free_port
from kust.cli import main as kust_main
from kust.tour import screening
from nodes import tools
from nodes.recorder import RunRecorder

RUN = "tools1"
REPO = Path(__file__).resolve().parents[2]
BODIES = ["2007FS3", "2008CE119", "2008ON10", "3361", "138175", "1994WR12"]
GRID = {"bodies": BODIES, "chunk_bodies": 2, "launch_step_days": 10.0, "chunk_launches": 201}


# ---------------------------------------------------------------------------------------------- helpers
def peer_config(listen=(), connect=(), mode: str = "peer") -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def wait_for(predicate, timeout: float, what: str, poll: float = 0.01):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


def run_cli(*argv) -> tuple:
    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = kust_main(list(argv))
    return rc, buf.getvalue()


@dataclasses.dataclass
class Event:
    kind: str  # "msg" or "alive"
    key: str
    payload: bytes = b""
    alive: bool = True

    @staticmethod
    def of(msg) -> "Event":
        return Event("msg", m.key_for(msg), m.encode(msg))


def stage1_run(run_id: str = RUN) -> dict:
    """A stage-one run as the coordinator would publish it, computed with the real screening functions.

    Story: 6 tasks, workers w1 and w2. w2 fails its first task (retried on w1: a re-issue caused by a
    failure), later dies holding another task (re-issued to w1: a re-issue caused by a lost worker);
    w1 sends one duplicate result. Returns the events (in order) and what the coordinator decided.
    """
    grid = screening.resolve_grid(GRID)
    tasks = screening.make_tasks(grid)
    results = {t.task_id: screening.screen(t.params).as_dict() for t in tasks}
    co = m.Sequencer(run_id, "coordinator")
    w = {"w1": m.Sequencer(run_id, "w1"), "w2": m.Sequencer(run_id, "w2")}
    ev: list = [Event("alive", m.alive_key(run_id, "coordinator", "coordinator")),
                Event("alive", m.alive_key(run_id, "screener", "w1")), Event("alive", m.alive_key(run_id, "screener", "w2")),
                Event.of(m.RunConfig(header=co.header(), profile="test", config={"stage1": grid, "n_tasks": len(tasks)},
                                     versions={"kust": "0.1.0"}))]

    def issue(task, worker, attempt):
        msg = m.Task(header=co.header(), task_id=task.task_id, kind=screening.TASK_KIND, stage=1, attempt=attempt,
                     worker_id=worker, lease_s=30.0, params=task.params)
        ev.append(Event.of(msg))
        return msg

    def result(task, worker, attempt, data=None):
        ev.append(Event.of(m.TaskResult(header=w[worker].header(), task_id=task.task_id, kind=screening.TASK_KIND,
                                        attempt=attempt, worker_id=worker, elapsed_s=0.01,
                                        data=data if data is not None else results[task.task_id])))

    t = tasks
    issue(t[0], "w1", 1)
    issue(t[1], "w2", 1)
    result(t[0], "w1", 1)
    ev.append(Event.of(m.TaskFailure(header=w["w2"].header(), task_id=t[1].task_id, kind=screening.TASK_KIND, attempt=1,
                                     worker_id="w2", error="RuntimeError: injected", traceback="")))
    issue(t[1], "w1", 2)
    issue(t[2], "w2", 1)
    result(t[1], "w1", 2)
    ev.append(Event("alive", m.alive_key(run_id, "screener", "w2"), alive=False))
    issue(t[2], "w1", 2)
    result(t[2], "w1", 2)
    for task in t[3:]:
        issue(task, "w1", 1)
        result(task, "w1", 1)
    result(t[0], "w1", 1)  # a duplicate, same data
    steps = []
    for i in range(5):
        s = m.ShootingStep(header=w["w1"].header(), task_id="shoot-1", phase="newton", parameter=1.0, iteration=i,
                           residual_norm=10.0 ** -i, residual_max=0.5 * 10.0 ** -i, step_length=1.0, unknowns=[0.1 * i] * 4)
        steps.append(s)
        ev.append(Event.of(s))
    ev.append(Event.of(m.ShootingResult(header=w["w1"].header(), task_id="shoot-1", status=0, message="converged",
                                        converged=True, iterations=5, data={})))
    kept = screening.merge_stage1(results[x.task_id]["candidates"] for x in tasks)
    digest = screening.stage1_digest(kept)
    for k in kept:
        ev.append(Event.of(m.LaunchCandidate(header=co.header(), **k.as_dict())))
    best = [k.as_dict() for k in screening.best_transfers(kept)]
    ev.append(Event.of(m.StageSummary(header=co.header(), stage=1, n_tasks=len(tasks), n_results=len(tasks), n_failures=1,
                                      n_reissued=1, n_kept=len(kept), digest=digest, best=best)))
    ev.append(Event.of(m.RunFinished(header=co.header(), status="ok", summary={"digest": digest, "n_kept": len(kept),
                                     "n_problems": sum(results[x.task_id]["n_problems"] for x in tasks)}, outputs={})))
    return {"events": ev, "tasks": tasks, "kept": kept, "digest": digest, "steps": steps, "results": results}


def write_recording(path, events, run_id: str = RUN, chunk_size: int = 256 * 1024) -> Path:
    with RunRecorder(str(path), run_id, chunk_size=chunk_size) as rec:
        for e in events:
            if e.kind == "alive":
                rec.write_liveliness(e.key, e.alive)
            else:
                rec.write(e.key, e.payload)
    return Path(path)


def replace_msg(events, predicate, change, nth: int = 0):
    """A copy of events where the nth message matching predicate(msg) is replaced by change(msg) (None drops it)."""
    out, seen = [], 0
    for e in events:
        if e.kind == "msg":
            msg = m.decode(e.payload)
            if predicate(msg):
                if seen == nth:
                    seen += 1
                    new = change(msg)
                    if new is not None:
                        out.append(Event.of(new))
                    continue
                seen += 1
        out.append(e)
    assert seen > nth, "nothing matched"
    return out


@pytest.fixture(scope="module")
def run_data():
    return stage1_run()


@pytest.fixture(scope="module")
def recording(run_data, tmp_path_factory):
    return write_recording(tmp_path_factory.mktemp("rec") / "run.mcap", run_data["events"])


# ---------------------------------------------------------------------------------------------- verify
def test_verify_accepts_a_consistent_run(recording, run_data):
    assert len(run_data["kept"]) > 20  # the grid must give the merge something to do
    rc, out = run_cli("replay", "--verify", str(recording))
    assert rc == 0, out
    assert "OK: every decision re-derives" in out and run_data["digest"] in out
    rc, out = run_cli("replay", "--verify", "--json", str(recording))
    doc = json.loads(out)
    assert rc == 0 and doc["ok"] and doc["differences"] == []
    facts = doc["facts"]
    assert facts["reissue_causes"] == {"failure": 1, "worker lost": 1}
    assert set(facts["reissued"]) == {run_data["tasks"][1].task_id, run_data["tasks"][2].task_id}
    assert facts["accepted_results"] == 6 and facts["duplicate_results"] == {run_data["tasks"][0].task_id: 1}
    assert facts["kept"] == len(run_data["kept"]) and facts["digest"] == run_data["digest"]


def _tampered(run_data, tmp_path, name, events):
    return write_recording(tmp_path / f"{name}.mcap", events)


def _is_task(tid):
    return lambda msg: isinstance(msg, m.TaskResult) and msg.task_id == tid


def tamper_cases(run_data):
    t = run_data["tasks"]
    with_cands = next(x.task_id for x in t if run_data["results"][x.task_id]["candidates"])

    def nudge_candidate(msg):
        data = json.loads(json.dumps(msg.data))
        data["candidates"][0]["vinf_norm_kms"] += 1e-5  # the digest hashes values rounded to 6 decimals
        return dataclasses.replace(msg, data=data)

    return {
        "candidate changed in a result": (replace_msg(run_data["events"], _is_task(with_cands), nudge_candidate),
                                          ["StageSummary stage 1: digest", "not in the re-derived kept set"]),
        "result dropped": (replace_msg(run_data["events"], _is_task(t[4].task_id), lambda msg: None),
                           [f"task {t[4].task_id}: no accepted result"]),
        "summary digest changed": (replace_msg(run_data["events"], lambda msg: isinstance(msg, m.StageSummary),
                                               lambda msg: dataclasses.replace(msg, digest="f" * 64)),
                                   ["StageSummary stage 1: digest is 'fff"]),
        "summary reissue count changed": (replace_msg(run_data["events"], lambda msg: isinstance(msg, m.StageSummary),
                                                      lambda msg: dataclasses.replace(msg, n_reissued=0)),
                                          ["n_reissued is 0, re-derived 1"]),
        "candidate message dropped": (replace_msg(run_data["events"], lambda msg: isinstance(msg, m.LaunchCandidate),
                                                  lambda msg: None, nth=3),
                                      ["LaunchCandidate messages:", "were not published"]),
        "task params changed": (replace_msg(run_data["events"], lambda msg: isinstance(msg, m.Task),
                                            lambda msg: dataclasses.replace(msg, params={**msg.params, "vinf_max_kms": 5.0})),
                                [f"task {t[0].task_id} attempt 1: params differ"]),
        "duplicate with other data": (replace_msg(run_data["events"], _is_task(t[0].task_id),
                                                  lambda msg: dataclasses.replace(msg, data={**msg.data, "n_problems": 1}), nth=1),
                                      ["duplicate result from w1 (attempt 1) carries different data"]),
        "result from a worker never given the task": (
            replace_msg(run_data["events"], _is_task(t[3].task_id), lambda msg: dataclasses.replace(msg, worker_id="w9")),
            None),
        "best not the lowest": (replace_msg(run_data["events"], lambda msg: isinstance(msg, m.StageSummary),
                                            lambda msg: dataclasses.replace(msg, best=tuple(
                                                k.as_dict() for k in sorted(run_data["kept"], key=lambda k: -k.vinf_norm_kms)[:5]))),
                                ["StageSummary.best is not the lowest"]),
        "best emptied": (replace_msg(run_data["events"], lambda msg: isinstance(msg, m.StageSummary),
                                     lambda msg: dataclasses.replace(msg, best=())),
                         ["StageSummary.best holds 0 entries, expected"]),
        "finished summary without digest": (replace_msg(run_data["events"], lambda msg: isinstance(msg, m.RunFinished),
                                                        lambda msg: dataclasses.replace(msg, summary={k: v for k, v in msg.summary.items() if k != "digest"})),
                                            ["RunFinished.summary has no 'digest'"]),
    }


@pytest.mark.parametrize("case", ["candidate changed in a result", "result dropped", "summary digest changed",
                                  "summary reissue count changed", "candidate message dropped", "task params changed",
                                  "duplicate with other data", "result from a worker never given the task",
                                  "best not the lowest", "best emptied", "finished summary without digest"])
def test_verify_detects_a_tampered_run(run_data, tmp_path, case):
    events, phrases = tamper_cases(run_data)[case]
    if phrases is None:  # the key changes with the worker id: the message must move to w9's key
        events = [Event("msg", m.key_for(m.decode(e.payload)), e.payload) if e.kind == "msg" else e for e in events]
        phrases = ["attempt 1 from w9: that attempt was not issued to that worker"]
    path = _tampered(run_data, tmp_path, "t", events)
    rc, out = run_cli("replay", "--verify", str(path))
    assert rc == 1, out
    assert "DIFFERENCES" in out
    for phrase in phrases:
        assert phrase in out, out


def test_verify_detects_bytes_changed_in_the_file(recording, tmp_path):
    data = bytearray(recording.read_bytes())
    chunk_start = data.find(b"zstd")  # inside the first chunk record: the compressed records follow
    assert chunk_start > 0
    data[chunk_start + 40] ^= 0xFF
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    rc, out = run_cli("replay", "--verify", str(bad))
    assert rc == 1 and ("truncated" in out or "does not decode" in out), out


def test_verify_refuses_a_truncated_file(recording, tmp_path):
    data = recording.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rc, out = run_cli("replay", "--verify", str(cut))
    assert rc == 1 and "file truncated" in out


# ---------------------------------------------------------------------------------------------- inspect
def test_inspect_json(recording, run_data):
    rc, out = run_cli("inspect", "--json", str(recording))
    assert rc == 0
    rep = json.loads(out)
    assert rep["finished"] and not rep["truncated"] and rep["run_id"] == RUN
    msgs = [e for e in run_data["events"] if e.kind == "msg"]
    alive = [e for e in run_data["events"] if e.kind == "alive"]
    assert rep["messages"] == len(msgs) + len(alive) and rep["valid"] == rep["messages"] and rep["rejected"] == 0
    counts = {}
    for e in msgs:
        counts[e.key] = counts.get(e.key, 0) + 1
    counts[f"kust/{RUN}/alive"] = len(alive)
    assert {c["topic"]: c["count"] for c in rep["channels"]} == counts
    assert rep["counts"]["matches_file"] and rep["counts"]["recorder_written"] == len(msgs)
    assert rep["config"]["profile"] == "test" and rep["config"]["config"]["n_tasks"] == 6
    (stage,) = rep["stages"]
    assert (stage["stage"], stage["tasks"], stage["reissues"], stage["tasks_with_result"], stage["failure_messages"]) == (1, 6, 2, 6, 1)
    assert stage["summary"]["n_kept"] == len(run_data["kept"]) and stage["summary"]["digest"] == run_data["digest"]
    lowest = sorted(run_data["kept"], key=lambda k: (k.vinf_norm_kms, k.body, k.launch_mjd))[:10]
    assert rep["best_candidates"] == [json.loads(json.dumps(k.as_dict())) for k in lowest]
    assert rep["n_candidates"] == len(run_data["kept"])
    assert {(n["node_id"], n["gone"] is not None) for n in rep["nodes"]} == {("coordinator", False), ("w1", False), ("w2", True)}
    assert rep["run_finished"]["status"] == "ok"
    t0 = rep["time_span"]["start_ns"]
    assert t0 > 0 and rep["time_span"]["end_ns"] >= t0


def test_inspect_task_residual_history(recording, run_data):
    rc, out = run_cli("inspect", "--json", "--task", "shoot-1", str(recording))
    hist = json.loads(out)["task"]
    assert [s["residual_norm"] for s in hist["residual_history"]] == [s.residual_norm for s in run_data["steps"]]
    assert [s["iteration"] for s in hist["residual_history"]] == [0, 1, 2, 3, 4]
    assert hist["shooting_result"]["converged"] is True
    rc, text = run_cli("inspect", "--task", "shoot-1", str(recording))
    assert rc == 0 and "residual history" in text and "1.0000e-04" in text
    tid = run_data["tasks"][1].task_id
    rc, out = run_cli("inspect", "--json", "--task", tid, str(recording))
    hist = json.loads(out)["task"]
    assert [(i["attempt"], i["worker_id"]) for i in hist["issues"]] == [(1, "w2"), (2, "w1")]
    assert [f["error"] for f in hist["failures"]] == ["RuntimeError: injected"]
    assert [(r["attempt"], r["worker_id"]) for r in hist["results"]] == [(2, "w1")]


def test_inspect_text_and_bad_input(recording, tmp_path, capsys):
    rc, text = run_cli("inspect", str(recording))
    assert rc == 0
    for phrase in ("(finished)", "channels:", "kust/tools1/results/w1", "stage 1: 6 tasks (2 re-issues)",
                   "best launch candidates", "run finished: ok", "recorder counts:"):
        assert phrase in text, phrase
    assert kust_main(["inspect", "--task", "nope", str(recording)]) == 2
    assert "no task 'nope'" in capsys.readouterr().err
    notmcap = tmp_path / "x.mcap"
    notmcap.write_bytes(b"hello world")
    assert kust_main(["inspect", str(notmcap)]) == 2
    assert "expected an MCAP file" in capsys.readouterr().err
    assert kust_main(["inspect", str(tmp_path / "missing.mcap")]) == 2


def test_inspect_truncated_file(run_data, recording, tmp_path):
    small_chunks = write_recording(tmp_path / "small.mcap", run_data["events"], chunk_size=4096)
    data = small_chunks.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.3)])  # inside the data section: the counts are at its end
    rc, out = run_cli("inspect", "--json", str(cut))
    rep = json.loads(out)
    assert rc == 0 and rep["truncated"] and not rep["finished"] and rep["counts"] is None
    full = json.loads(run_cli("inspect", "--json", str(recording))[1])
    assert 0 < rep["messages"] < full["messages"]
    rc, text = run_cli("inspect", str(cut))
    assert "TRUNCATED" in text and "the recorder did not finish this file" in text


# ---------------------------------------------------------------------------------------------- replay
class FakeClock:
    def __init__(self):
        self.now = 1000.0
        self.sleeps: list = []

    def monotonic(self):
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += s


class FakeSession:
    def __init__(self):
        self.sent: list = []

    def declare_publisher(self, key, **kw):
        session = self

        class Pub:
            matching_status = type("S", (), {"matching": True})()

            def put(self, payload):
                session.sent.append((key, bytes(payload), clock.now))

            def undeclare(self):
                pass

        assert kw["congestion_control"] == zenoh.CongestionControl.BLOCK
        return Pub()


clock = FakeClock()


@pytest.mark.parametrize("speed", [1.0, 4.0, 0.0])
def test_replay_paces_by_recorded_log_time(recording, monkeypatch, speed):
    global clock
    clock = FakeClock()
    monkeypatch.setattr(tools.time, "monotonic", clock.monotonic)
    monkeypatch.setattr(tools.time, "sleep", clock.sleep)
    rec = tools.load(recording)
    session = FakeSession()
    res = tools.replay(rec, session, speed=speed, wait_s=0)
    items = tools.replay_items(rec)
    assert res["published"] == len(items) == len(session.sent)
    assert [(k, p) for k, p, _ in session.sent] == [(k, p) for _, k, p in items]
    t_log0, t_wall0 = items[0][0], session.sent[0][2]
    for (log_time, _, _), (_, _, sent_at) in zip(items, session.sent):
        if speed == 0:
            assert sent_at == t_wall0
        else:
            assert sent_at == pytest.approx(t_wall0 + (log_time - t_log0) / 1e9 / speed, abs=1e-9)


def _collector(session, key_expr):
    got: list = []
    lock = threading.Lock()

    def on_sample(sample):
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))

    sub = session.declare_subscriber(key_expr, on_sample)
    return sub, got


def test_replay_into_a_live_subscriber_bytes_identical(recording):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with zenoh.open(peer_config(listen=[ep])) as listener, zenoh.open(peer_config(connect=[ep])) as talker:
        sub, got = _collector(listener, f"kust/{RUN}/**")
        rec = tools.load(recording)
        res = tools.replay(rec, talker, speed=0, wait_s=10)
        assert res["subscriber_matched"]
        expected = [(k, p) for _, k, p in tools.replay_items(rec)]
        wait_for(lambda: len(got) >= len(expected), 20, "every replayed message")
        assert got == expected
        assert all(not k.endswith("/alive") for k, _ in got)  # the recorder's own channel is not re-published
        sub.undeclare()


def test_replay_cli_new_run_rerecorded_and_verified(recording, tmp_path):
    """kust replay --run NEW --rewrite-headers into a live recorder: the new file verifies on its own."""
    from nodes import recorder as recorder_role
    from nodes.runtime import NodeConfig

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    new = "tools2"
    out = tmp_path / "rerecorded.mcap"
    # the listener is a router; the replay process and the recorder are its clients (a router does not
    # forward between two peers, which it expects to be meshed)
    with zenoh.open(peer_config(listen=[ep], mode="router")) as listener:
        sub, got = _collector(listener, f"kust/{new}/**")
        cfg = NodeConfig(role="recorder", run_id=new, node_id="rec2", connect=(ep,), mode="client",
                         options={"out": str(out), "exit_on_finished": True, "drain_s": 0.2})
        stop = threading.Event()
        th = threading.Thread(target=recorder_role.run, args=(cfg, stop), daemon=True)
        th.start()
        seen = threading.Event()
        tok = listener.liveliness().declare_subscriber(m.alive_key(new, "recorder", "rec2"),
                                                       lambda s: seen.set() if s.kind == zenoh.SampleKind.PUT else None,
                                                       history=True)
        assert seen.wait(20)
        proc = subprocess.run([sys.executable, "-m", "kust", "replay", str(recording), "--run", new, "--rewrite-headers",
                               "--speed", "0", "--mode", "client", "--connect", ep, "--wait-s", "10"],
                              cwd=str(REPO), capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        rec = tools.load(recording)
        n = len(tools.replay_items(rec))
        assert f"replayed {n} messages" in proc.stdout
        th.join(30)
        assert not th.is_alive()
        wait_for(lambda: len(got) >= n, 20, "the replay at the listener")
        assert all(k.startswith(f"kust/{new}/") for k, _ in got)
        tok.undeclare()
        sub.undeclare()
    assert [k.split("/", 2)[2] for k, _ in got] == [k.split("/", 2)[2] for _, k, _ in tools.replay_items(rec)]
    for (_, payload), (_, _, orig) in zip(got, tools.replay_items(rec)):
        a, b = m.decode(payload), m.decode(orig)
        assert a.header.run_id == new and dataclasses.replace(a, header=b.header) == b
    re_rec = tools.load(out)
    assert re_rec.scan.finished and sum(e.rejected for e in re_rec.entries) == 0
    v = tools.verify(re_rec)
    assert v.ok, v.differences
    # no liveliness in the re-recording: the lost-worker re-issue now reads as a lease expiry, still one re-issue
    assert v.facts["reissue_causes"] == {"failure": 1, "lease expired": 1}


def test_replay_cli_keeps_bytes_without_rewrite(recording):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with zenoh.open(peer_config(listen=[ep])) as listener:
        sub, got = _collector(listener, "kust/**")
        proc = subprocess.run([sys.executable, "-m", "kust", "replay", str(recording), "--run", "other", "--speed", "0",
                               "--connect", ep, "--wait-s", "10"], cwd=str(REPO), capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        rec = tools.load(recording)
        expected = [(k.replace(f"kust/{RUN}/", "kust/other/", 1), p) for _, k, p in tools.replay_items(rec)]
        wait_for(lambda: len(got) >= len(expected), 20, "every replayed message")
        assert got == expected
        sub.undeclare()


def test_replay_bad_speed(recording, capsys):
    assert kust_main(["replay", str(recording), "--speed", "-1"]) == 2
    assert "--speed" in capsys.readouterr().err
