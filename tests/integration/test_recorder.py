"""The recorder: the pure MCAP writer, and the role on real zenoh sessions on loopback.

Sessions listen/connect on tcp/127.0.0.1 with ports chosen at run time, multicast scouting off. Tests wait
on liveliness tokens, on the recorder process exiting after RunFinished, or on the file holding what was
sent — never on a fixed sleep.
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

import msgpack
import pytest
import zenoh
from mcap.reader import NonSeekingReader, make_reader

import messages as m
from nodes.runtime import free_port
from nodes.recorder import RecordingScan, RunRecorder, rejected_topic, scan_recording
from nodes.runtime import NodeConfig

RUN = "rec1"
REPO = Path(__file__).resolve().parents[2]


# ---------------------------------------------------------------------------------------------- helpers
def peer_config(listen=None, connect=None) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen or [])))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
    return conf


def wait_for(predicate, timeout: float, what: str, poll: float = 0.01):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


def wait_token(session, key_expr: str, timeout: float = 20.0) -> None:
    """Block until a liveliness token matching key_expr exists (subscriber with history)."""
    seen = threading.Event()

    def on_sample(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            seen.set()

    sub = session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
    try:
        assert seen.wait(timeout), f"no liveliness token {key_expr} within {timeout} s"
    finally:
        sub.undeclare()


def messages_by_topic(path) -> dict:
    out: dict = {}
    for channel, msg in scan_recording(str(path)):
        out.setdefault(channel.topic, []).append(bytes(msg.data))
    return out


def make_traffic(run_id: str, n_steps: int, sender="shooter-1"):
    """A list of (key, payload): a RunConfig, many ShootingSteps, some statuses; bytes as they will be sent."""
    seq = m.Sequencer(run_id, sender)
    out = [(m.key(m.RunConfig, run_id), m.encode(m.RunConfig(header=seq.header(), profile="test", config={"n": n_steps},
                                                              versions={"kust": "0.1.0"})))]
    for i in range(n_steps):
        msg = m.ShootingStep(header=seq.header(), task_id=f"t{i % 3}", phase="newton", parameter=i * 1e-3,
                             iteration=i, residual_norm=1.0 / (i + 1), residual_max=0.5 / (i + 1), step_length=1.0,
                             unknowns=[float(i), float(-i), 0.5])
        out.append((m.key_for(msg), m.encode(msg)))
        if i % 500 == 0:
            st = m.NodeStatus(header=seq.header(), node_id=sender, role="shooter", state="busy", current_task=f"t{i % 3}",
                              tasks_done=i, uptime_s=float(i))
            out.append((m.key_for(st), m.encode(st)))
    return out


def finished(run_id: str, sender="shooter-1"):
    seq = m.Sequencer(run_id, sender, start=10**6)
    msg = m.RunFinished(header=seq.header(), status="ok", summary={}, outputs={})
    return m.key_for(msg), m.encode(msg)


class Publisher:
    """One session listening on a free loopback port, with BLOCK publishers per key."""

    def __init__(self):
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.session = zenoh.open(peer_config(listen=[self.endpoint]))
        self.pubs: dict = {}

    def pub(self, key: str):
        p = self.pubs.get(key)
        if p is None:
            p = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                               reliability=zenoh.Reliability.RELIABLE)
            wait_for(lambda: p.matching_status.matching, 10.0, f"a subscriber matching {key}")
            self.pubs[key] = p
        return p

    def put(self, key: str, payload: bytes):
        self.pub(key).put(payload)

    def close(self):
        for p in self.pubs.values():
            p.undeclare()
        self.session.close()


def recorder_process(endpoint: str, out: Path, run_id: str = RUN, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "nodes.recorder", "--run", run_id, "--id", "recorder", "--connect", endpoint,
           "--out", str(out), "--log-level", "warning", *extra]
    return subprocess.Popen(cmd, cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)


@pytest.fixture
def publisher():
    p = Publisher()
    yield p
    p.close()


@pytest.fixture
def procs():
    started: list = []
    yield started
    for proc in started:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


# ------------------------------------------------------------------------------------- the pure writer
def test_run_recorder_layout(tmp_path):
    path = tmp_path / "r.mcap"
    traffic = make_traffic(RUN, 20)
    bad = [(f"kust/{RUN}/results/w1", b"\x92\x01\x02"),  # a msgpack array, not a map
           (f"kust/{RUN}/results/w2", traffic[3][1]),  # a ShootingStep on a TaskResult key
           (f"kust/{RUN}/nothing/here", traffic[3][1]),  # no type for this key
           (m.key(m.ShootingStep, RUN, task_id="t9"), traffic[3][1])]  # key detail != task_id
    with RunRecorder(str(path), RUN, recorder_config={"role": "recorder"}) as rec:
        for k, p in traffic:
            assert rec.write(k, p) is True
        for k, p in bad:
            assert rec.write(k, p) is False
        rec.write_liveliness(f"kust/{RUN}/alive/screener/s1", True)
        rec.write_liveliness(f"kust/{RUN}/alive/screener/s1", False)
    reader = make_reader(open(path, "rb"))
    summary = reader.get_summary()
    topics = {ch.topic: ch for ch in summary.channels.values()}
    for k, _ in traffic:
        ch = topics[k]
        schema = summary.schemas[ch.schema_id]
        cls = m.type_for_key(k)
        assert (ch.message_encoding, schema.encoding, schema.name) == ("msgpack", "jsonschema", cls.TYPE)
        assert schema.data == m.schema_bytes(cls) and json.loads(schema.data)["title"] == cls.TYPE
    for k, _ in bad:
        ch = topics[rejected_topic(RUN, k)]
        assert ch.schema_id == 0 and ch.metadata["original_key"] == k and ch.metadata["error"]
    got = messages_by_topic(path)
    sent: dict = {}
    for k, p in traffic:
        sent.setdefault(k, []).append(p)
    for k, payloads in sent.items():
        assert got[k] == payloads  # bytes exactly as written, in order
    for k, p in bad:
        assert got[rejected_topic(RUN, k)] == [p]
    alive = [m.decode(p) for p in got[f"kust/{RUN}/alive"]]
    assert [(a.token, a.alive, a.role, a.node_id) for a in alive] == [
        (f"kust/{RUN}/alive/screener/s1", True, "screener", "s1"), (f"kust/{RUN}/alive/screener/s1", False, "screener", "s1")]
    meta = {md.name: md.metadata for md in reader.iter_metadata()}
    assert json.loads(meta["kust.recording"]["versions"])["mcap"]
    assert json.loads(meta["kust.recording"]["recorder"]) == {"role": "recorder"}
    assert meta["kust.run_config"]["profile"] == "test" and json.loads(meta["kust.run_config"]["config"]) == {"n": 20}
    counts = meta["kust.counts"]
    assert json.loads(counts["written"]) == {k: len(v) for k, v in sent.items()}
    assert json.loads(counts["rejected"]) == {k: 1 for k, _ in bad}
    assert int(counts["total_written"]) == len(traffic) and int(counts["total_rejected"]) == len(bad)
    errors = json.loads(counts["first_errors"])
    assert "expected a msgpack map" in errors[f"kust/{RUN}/results/w1"]
    assert "kust.ShootingStep/1" in errors[f"kust/{RUN}/results/w2"]
    assert "no message type" in errors[f"kust/{RUN}/nothing/here"]
    assert "task_id" in errors[m.key(m.ShootingStep, RUN, task_id="t9")]
    assert counts["status"] == "finished"
    times = [msg.log_time for _, _, msg in reader.iter_messages(log_time_order=False)]
    assert times == sorted(times)


def test_time_based_flush_makes_messages_readable_before_close(tmp_path):
    path = tmp_path / "open.mcap"
    rec = RunRecorder(str(path), RUN, chunk_size=1 << 30, flush_interval_s=0.0)
    traffic = make_traffic(RUN, 5)
    for k, p in traffic:
        rec.write(k, p)
    assert rec.flush_if_due() is True
    scan = RecordingScan(str(path))
    got = [bytes(msg.data) for _, msg in scan_recording(str(path), scan)]
    assert got == [p for _, p in traffic]
    assert scan.truncated and not scan.finished and "footer" in scan.problem
    rec.close()


def test_size_based_chunks_and_truncation_anywhere(tmp_path):
    path = tmp_path / "full.mcap"
    traffic = make_traffic(RUN, 3000)
    with RunRecorder(str(path), RUN, chunk_size=16 * 1024, flush_interval_s=None) as rec:
        for k, p in traffic:
            rec.write(k, p)
    data = path.read_bytes()
    summary = make_reader(open(path, "rb")).get_summary()
    assert summary.statistics.chunk_count >= 5 and summary.statistics.message_count == len(traffic)
    full = [bytes(msg.data) for _, msg in scan_recording(str(path))]
    assert full == [p for _, p in traffic]
    counts = []
    for frac in (0.05, 0.2, 0.37, 0.5, 0.81, 0.99):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        scan = RecordingScan(str(cut))
        got = [bytes(msg.data) for _, msg in scan_recording(str(cut), scan)]
        assert scan.truncated and not scan.footer_seen and scan.problem
        assert got == full[: len(got)]  # a prefix, nothing invented
        counts.append(len(got))
    assert counts == sorted(counts) and counts[-1] > counts[0] > 0


# ------------------------------------------------------------------------------------- real zenoh
@pytest.mark.parametrize("writer_process", [True, False])
def test_recorder_role_in_thread_records_everything(tmp_path, publisher, writer_process):
    """run(cfg, stop) in this process, connected to the publisher: every BLOCK message is written
    (MCAP writing in the spawned writer process, or in this process)."""
    out = tmp_path / "thread.mcap"
    cfg = NodeConfig(role="recorder", run_id=RUN, node_id="rec-t", connect=(publisher.endpoint,),
                     options={"out": str(out), "exit_on_finished": True, "drain_s": 0.2,
                              "writer_process": writer_process})
    stop = threading.Event()
    from nodes import recorder

    rc: list = []
    th = threading.Thread(target=lambda: rc.append(recorder.run(cfg, stop)), daemon=True)
    th.start()
    wait_token(publisher.session, m.alive_key(RUN, "recorder", "rec-t"))
    worker_token = publisher.session.liveliness().declare_token(m.alive_key(RUN, "shooter", "shooter-1"))
    traffic = make_traffic(RUN, 2000)
    bad_key = f"kust/{RUN}/results/w1"
    for k, p in traffic:
        publisher.put(k, p)
    publisher.put(bad_key, b"\xc1 not msgpack")
    publisher.session.put(f"kust/{RUN}/tasks/w1", b"\x80", congestion_control=zenoh.CongestionControl.BLOCK)
    last = finished(RUN)
    publisher.put(*last)
    th.join(30)
    assert not th.is_alive() and rc == [0]
    worker_token.undeclare()
    got = messages_by_topic(out)
    sent: dict = {}
    for k, p in traffic + [last]:
        sent.setdefault(k, []).append(p)
    for k, payloads in sent.items():
        assert got.get(k) == payloads, k
    assert got[rejected_topic(RUN, bad_key)] == [b"\xc1 not msgpack"]
    assert got[rejected_topic(RUN, f"kust/{RUN}/tasks/w1")] == [b"\x80"]
    meta = {md.name: md.metadata for md in make_reader(open(out, "rb")).iter_metadata()}
    assert int(meta["kust.counts"]["total_written"]) == len(traffic) + 1
    assert int(meta["kust.counts"]["total_rejected"]) == 2
    tokens = {m.decode(p).token for p in got[f"kust/{RUN}/alive"]}
    assert m.alive_key(RUN, "recorder", "rec-t") in tokens
    assert json.loads(meta["kust.recording"]["recorder"])["node_id"] == "rec-t"
    assert meta["kust.counts"]["writer_process"] == str(writer_process).lower()
    assert float(meta["kust.counts"]["receiver_cpu_s"]) > 0 and float(meta["kust.counts"]["writer_cpu_s"]) > 0


def test_recorder_process_loses_nothing(tmp_path, publisher, procs):
    """Publisher and recorder in separate processes: N published with BLOCK == N written, per key."""
    out = tmp_path / "proc.mcap"
    proc = recorder_process(publisher.endpoint, out, RUN, "--set", "exit_on_finished=true")
    procs.append(proc)
    wait_token(publisher.session, m.alive_key(RUN, "recorder", "recorder"))
    traffic = make_traffic(RUN, 20000)
    for k, p in traffic:
        publisher.put(k, p)
    last = finished(RUN)
    publisher.put(*last)
    assert proc.wait(60) == 0, proc.stderr.read().decode()
    sent: dict = {}
    for k, p in traffic + [last]:
        sent.setdefault(k, []).append(p)
    got = messages_by_topic(out)
    assert {k: len(v) for k, v in got.items() if k != f"kust/{RUN}/alive"} == {k: len(v) for k, v in sent.items()}
    for k, payloads in sent.items():
        assert got[k] == payloads
    counts = {md.name: md.metadata for md in make_reader(open(out, "rb")).iter_metadata()}["kust.counts"]
    assert json.loads(counts["written"]) == {k: len(v) for k, v in sent.items()}
    assert counts["total_rejected"] == "0"


def test_recorder_stops_on_sigterm_and_records_liveliness(tmp_path, publisher, procs):
    out = tmp_path / "term.mcap"
    worker = publisher.session.liveliness().declare_token(m.alive_key(RUN, "screener", "s-early"))
    proc = recorder_process(publisher.endpoint, out, RUN, "--set", "flush_interval_s=0.05")
    procs.append(proc)
    wait_token(publisher.session, m.alive_key(RUN, "recorder", "recorder"))
    worker.undeclare()

    def saw_token_go():
        scan = RecordingScan(str(out))
        changes = [m.decode(bytes(msg.data)) for ch, msg in scan_recording(str(out), scan) if ch.topic == f"kust/{RUN}/alive"]
        return [(c.node_id, c.alive) for c in changes if c.node_id == "s-early"]

    assert wait_for(saw_token_go, 20.0, "the recorded disappearance of s-early", poll=0.05) == [("s-early", True), ("s-early", False)]
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 0
    scan = RecordingScan(str(out))
    list(scan_recording(str(out), scan))
    assert scan.finished and not scan.truncated
    assert scan.metadata_named("kust.counts")["status"] == "finished"


def test_killed_recorder_file_is_readable_up_to_the_last_chunk(tmp_path, publisher, procs):
    out = tmp_path / "killed.mcap"
    proc = recorder_process(publisher.endpoint, out, RUN, "--set", "flush_interval_s=0.1", "--set", "chunk_size=32768")
    procs.append(proc)
    wait_token(publisher.session, m.alive_key(RUN, "recorder", "recorder"))
    traffic = make_traffic(RUN, 6000)
    first, second = traffic[:3000], traffic[3000:]
    for k, p in first:
        publisher.put(k, p)

    def n_in_file():
        scan = RecordingScan(str(out))
        return sum(1 for _ in scan_recording(str(out), scan)) >= len(first) + 1  # + the recorder's own token

    wait_for(n_in_file, 30.0, "the first batch in the file", poll=0.05)
    for k, p in second:
        publisher.put(k, p)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(10)
    assert proc.returncode == -signal.SIGKILL

    scan = RecordingScan(str(out))
    got = [(ch.topic, bytes(msg.data)) for ch, msg in scan_recording(str(out), scan)]
    assert scan.truncated and not scan.footer_seen and scan.metadata_named("kust.counts") is None
    assert scan.metadata_named("kust.recording")["run_id"] == RUN
    data = [x for x in got if x[0] != f"kust/{RUN}/alive"]
    assert len(data) >= len(first)
    assert data == traffic[: len(data)]  # exactly what was sent, in order, nothing invented
    # mcap's own non-seeking reader reads the same messages before it hits the torn end
    seen = []
    try:
        for _, channel, msg in NonSeekingReader(open(out, "rb")).iter_messages(log_time_order=False):
            if channel.topic != f"kust/{RUN}/alive":
                seen.append((channel.topic, bytes(msg.data)))
    except Exception:
        pass
    assert seen == data


def test_recorder_ignores_other_runs(tmp_path, publisher, procs):
    out = tmp_path / "mine.mcap"
    proc = recorder_process(publisher.endpoint, out, RUN, "--set", "exit_on_finished=true")
    procs.append(proc)
    wait_token(publisher.session, m.alive_key(RUN, "recorder", "recorder"))
    other = make_traffic("other", 10)
    mine = make_traffic(RUN, 10)
    # a publisher on the other run's keys has no matching subscriber: put through the session
    for k, p in other:
        publisher.session.put(k, p, congestion_control=zenoh.CongestionControl.BLOCK)
    for k, p in mine:
        publisher.put(k, p)
    publisher.put(*finished(RUN))
    assert proc.wait(30) == 0
    got = messages_by_topic(out)
    assert all(k.startswith(f"kust/{RUN}/") for k in got)
    assert sum(len(v) for k, v in got.items() if k != f"kust/{RUN}/alive") == len(mine) + 1
    assert msgpack.unpackb(got[m.key(m.RunConfig, RUN)][0])["header"]["run_id"] == RUN


def test_forged_liveliness_and_huge_payloads_are_rejected_and_bounded(tmp_path):
    from nodes.recorder import RAW_KEEP_BYTES

    path = tmp_path / "forged.mcap"
    forged = m.LivelinessChange(header=m.Sequencer(RUN, "intruder").header(), token=f"kust/{RUN}/alive/screener/s1",
                                alive=False, role="screener", node_id="s1")
    alive_key = m.key(m.LivelinessChange, RUN)
    huge = b"\x00" * (RAW_KEEP_BYTES * 10)
    with RunRecorder(str(path), RUN) as rec:
        assert rec.write(alive_key, m.encode(forged)) is False  # only the recorder writes that channel
        assert rec.write(f"kust/{RUN}/results/w1", huge) is False
        rec.write_liveliness(f"kust/{RUN}/alive/screener/s1", True)
    reader = make_reader(open(path, "rb"))
    by_topic = {}
    for _, ch, msg in reader.iter_messages():
        by_topic.setdefault(ch.topic, []).append(msg.data)
    valid_alive = [m.decode(p) for p in by_topic[alive_key]]
    assert len(valid_alive) == 1 and valid_alive[0].alive and valid_alive[0].header.sender != "intruder"
    assert by_topic[rejected_topic(RUN, alive_key)] == [m.encode(forged)]
    raw = by_topic[rejected_topic(RUN, f"kust/{RUN}/results/w1")]
    assert raw == [huge[:RAW_KEEP_BYTES]]
    assert os.path.getsize(path) < RAW_KEEP_BYTES * 4
