"""Recorder speed: does the recorder keep up with >= 50 000 messages/s without loss? And MCAP write/read
rates against the anchors of benchmarks/README.md (MCAP write from Python, zstd ~105 000 msg/s;
read 55-95 000 msg/s; zenoh pub/sub 1 KB BLOCK, 2 processes ~150 000 msg/s).

    .venv/bin/python benchmarks/bench_recorder.py            # everything (~1 min on 2 cores)
    .venv/bin/python benchmarks/bench_recorder.py --quick    # smaller counts

Parts:
1. file: RunRecorder.write (validation + MCAP, zstd chunks) and the bare mcap Writer on the same ~1 KB
   msgpack messages; reading back with scan_recording and with mcap's own reader.
2. live: this process publishes ~1 KB ShootingStep messages (BLOCK, one key) on tcp/127.0.0.1 (free port,
   multicast off) to a recorder in its own process (``python -m nodes.recorder``; it receives there and
   validates + writes in its writer process): (a) as fast as it can, (b) the same with
   writer_process=false (one process), (c) paced at --rate messages/s. Every message has its own header
   seq; the file must hold every seq exactly once (no loss); the lag log_time - send_time shows whether
   the recorder kept up; the recorder's CPU time per message (from its kust.counts metadata) gives the
   rate it sustains when each of its processes has a core (the wall rates depend on what else runs).
The machine is noisy (+-30%): compare ratios taken in one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import messages as m  # noqa: E402
from nodes.recorder import RunRecorder, scan_recording  # noqa: E402

RUN = "bench"
ANCHOR_WRITE = 105_000
ANCHOR_READ = (55_000, 95_000)
ANCHOR_ZENOH = 150_000
TARGET = 50_000


class PayloadFactory:
    """~1 KB ShootingStep payloads with a unique seq and the current send time, without re-encoding:
    the header's seq and send_time_ns are written as fixed-width msgpack ints (uint32 / uint64), valid
    msgpack that decodes to the same message types, patched in place per message."""

    def __init__(self, run_id: str, sender: str, n_unknowns: int = 118):
        seqr = m.Sequencer(run_id, sender)
        msg = m.ShootingStep(header=seqr.header(), task_id="t1", phase="newton", parameter=0.5, iteration=3,
                             residual_norm=1e-3, residual_max=1e-4, step_length=1.0,
                             unknowns=[0.123456789 * i for i in range(n_unknowns)])
        self.key = m.key_for(msg)
        seq_marker, time_marker = 0x7EADBEEF, 0x7EEDFACECAFEBEEF
        hdr = m.Header(run_id=run_id, seq=seq_marker, sender=sender, send_time_ns=time_marker)
        tmpl = m.encode(dataclasses.replace(msg, header=hdr))
        self.template = bytearray(tmpl)
        self.seq_at = tmpl.index(b"\xce" + struct.pack(">I", seq_marker)) + 1
        self.time_at = tmpl.index(b"\xcf" + struct.pack(">Q", time_marker)) + 1
        self.size = len(tmpl)
        probe = self.make(5)
        assert m.decode(probe).header.seq == 5

    def make(self, seq: int) -> bytes:
        b = self.template
        b[self.seq_at:self.seq_at + 4] = struct.pack(">I", seq)
        b[self.time_at:self.time_at + 8] = struct.pack(">Q", time.time_ns())
        return bytes(b)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------------------------------------ file
def bench_file(n: int, tmp: Path) -> dict:
    fac = PayloadFactory(RUN, "w1")
    payloads = [fac.make(i) for i in range(n)]
    key = fac.key
    out = {"n": n, "payload_bytes": fac.size}

    path = tmp / "rr.mcap"
    t = time.perf_counter()
    with RunRecorder(str(path), RUN) as rec:
        for p in payloads:
            rec.write(key, p)
    dt = time.perf_counter() - t
    out["runrecorder_write_msg_s"] = n / dt
    out["file_bytes"] = path.stat().st_size

    t = time.perf_counter()
    for p in payloads[: n // 2]:
        m.decode(p, expected=m.ShootingStep)
    out["decode_validate_us"] = (time.perf_counter() - t) / (n // 2) * 1e6

    raw = tmp / "raw.mcap"
    t = time.perf_counter()
    with open(raw, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="bench")
        sid = w.register_schema(name="kust.ShootingStep/1", encoding="jsonschema", data=m.schema_bytes(m.ShootingStep))
        cid = w.register_channel(topic=key, message_encoding="msgpack", schema_id=sid)
        for i, p in enumerate(payloads):
            w.add_message(channel_id=cid, log_time=i, publish_time=i, sequence=i, data=p)
        w.finish()
    dt = time.perf_counter() - t
    out["mcap_writer_msg_s"] = n / dt

    t = time.perf_counter()
    k = sum(1 for _ in scan_recording(str(path)))
    out["scan_recording_msg_s"] = k / (time.perf_counter() - t)
    t = time.perf_counter()
    with open(path, "rb") as fh:
        k2 = sum(1 for _ in make_reader(fh).iter_messages())
    out["mcap_reader_msg_s"] = k2 / (time.perf_counter() - t)
    assert k == k2 == n
    return out


# ------------------------------------------------------------------------------------------------ live
def bench_live(n: int, rate: float | None, tmp: Path, tag: str, writer_process: bool = True) -> dict:
    fac = PayloadFactory(RUN, "pub")
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([ep]))
    out_file = tmp / f"live-{tag}.mcap"
    with zenoh.open(conf) as s:
        seen = []
        tok_sub = s.liveliness().declare_subscriber(m.alive_key(RUN, "recorder", "rec"), lambda smp: seen.append(smp.kind),
                                                    history=True)
        proc = subprocess.Popen([sys.executable, "-m", "nodes.recorder", "--run", RUN, "--id", "rec", "--connect", ep,
                                 "--out", str(out_file), "--log-level", "warning", "--set", "exit_on_finished=true",
                                 "--set", f"writer_process={'true' if writer_process else 'false'}"],
                                cwd=str(REPO), start_new_session=True)
        try:
            deadline = time.monotonic() + 60
            while not seen:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("recorder did not come up")
                time.sleep(0.01)
            pub = s.declare_publisher(fac.key, congestion_control=zenoh.CongestionControl.BLOCK,
                                      reliability=zenoh.Reliability.RELIABLE)
            while not pub.matching_status.matching:
                time.sleep(0.01)
            t0 = time.perf_counter()
            if rate is None:
                for i in range(n):
                    pub.put(fac.make(i))
            else:
                batch = max(1, int(rate / 1000))  # schedule every ~1 ms
                i = 0
                while i < n:
                    due = t0 + i / rate
                    delay = due - time.perf_counter()
                    if delay > 0:
                        time.sleep(delay)
                    for j in range(i, min(n, i + batch)):
                        pub.put(fac.make(j))
                    i += batch
            t_pub = time.perf_counter() - t0
            fin = m.RunFinished(header=m.Sequencer(RUN, "pub", start=2**31).header(), status="ok", summary={}, outputs={})
            s.put(m.key_for(fin), m.encode(fin), congestion_control=zenoh.CongestionControl.BLOCK)
            rc = proc.wait(300)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        tok_sub.undeclare()
    seqs, lags, times = [], [], []
    from nodes.recorder import RecordingScan
    scan = RecordingScan(str(out_file))
    for ch, msg in scan_recording(str(out_file), scan):
        if ch.topic == fac.key:
            seqs.append(msg.sequence)
            lags.append((msg.log_time - msg.publish_time) / 1e6)
            times.append(msg.log_time)
    lost = n - len(set(seqs))
    dup = len(seqs) - len(set(seqs))
    span = (max(times) - min(times)) / 1e9 if len(times) > 1 else float("nan")
    lags.sort()
    counts = scan.metadata_named("kust.counts") or {}
    rx_cpu = float(counts.get("receiver_cpu_s", "nan"))
    wr_cpu = float(counts.get("writer_cpu_s", "nan"))
    if not writer_process:
        wr_cpu = 0.0  # one process: receiver_cpu_s covers the writing too
    return {"receiver_cpu_us_per_msg": rx_cpu / n * 1e6, "writer_cpu_us_per_msg": wr_cpu / n * 1e6,
            "n": n, "target_rate": rate, "recorder_rc": rc, "publish_s": t_pub, "publish_msg_s": n / t_pub,
            "written": len(seqs), "lost": lost, "duplicated": dup, "in_order": seqs == sorted(seqs),
            "recorder_msg_s": len(times) / span if span > 0 else float("nan"),
            "lag_ms_p50": statistics.median(lags), "lag_ms_p99": lags[int(0.99 * (len(lags) - 1))], "lag_ms_max": lags[-1]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smaller counts")
    ap.add_argument("--rate", type=float, default=TARGET, help=f"paced publishing rate, msg/s (default {TARGET})")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)
    n_file = 30_000 if args.quick else 100_000
    n_live = 60_000 if args.quick else 200_000
    results = {}
    with tempfile.TemporaryDirectory(prefix="kust-bench-rec-") as d:
        tmp = Path(d)
        results["file"] = bench_file(n_file, tmp)
        results["live_max"] = bench_live(n_live, None, tmp, "max")
        results["live_max_one_process"] = bench_live(n_live, None, tmp, "max1", writer_process=False)
        results["live_paced"] = bench_live(n_live, args.rate, tmp, "paced")
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    f = results["file"]
    print(f"MCAP file, {f['n']} ShootingStep messages of {f['payload_bytes']} B (zstd, 256 KiB chunks):")
    print(f"  RunRecorder.write (decode+validate+write): {f['runrecorder_write_msg_s']:>9.0f} msg/s  "
          f"= {f['runrecorder_write_msg_s'] / ANCHOR_WRITE:.2f} x anchor write {ANCHOR_WRITE}")
    print(f"  bare mcap Writer.add_message:              {f['mcap_writer_msg_s']:>9.0f} msg/s  "
          f"= {f['mcap_writer_msg_s'] / ANCHOR_WRITE:.2f} x anchor")
    print(f"  decode + validate alone:                   {f['decode_validate_us']:>9.2f} us/msg")
    print(f"  scan_recording (chunk scan, no index):     {f['scan_recording_msg_s']:>9.0f} msg/s  "
          f"= {f['scan_recording_msg_s'] / ANCHOR_READ[1]:.2f}-{f['scan_recording_msg_s'] / ANCHOR_READ[0]:.2f} x anchor read {ANCHOR_READ[0]}-{ANCHOR_READ[1]}")
    print(f"  mcap make_reader().iter_messages():        {f['mcap_reader_msg_s']:>9.0f} msg/s  "
          f"= {f['mcap_reader_msg_s'] / ANCHOR_READ[1]:.2f}-{f['mcap_reader_msg_s'] / ANCHOR_READ[0]:.2f} x anchor read")
    for name, label in (("live_max", "as fast as the publisher can"),
                        ("live_max_one_process", "as fast as the publisher can, writer_process=false"),
                        ("live_paced", f"paced at {args.rate:.0f} msg/s")):
        r = results[name]
        verdict = "no loss" if r["lost"] == 0 and r["duplicated"] == 0 else f"LOST {r['lost']}, DUPLICATED {r['duplicated']}"
        print(f"live, publisher and recorder in separate processes on loopback, {label}:")
        print(f"  published {r['n']} in {r['publish_s']:.2f} s = {r['publish_msg_s']:.0f} msg/s "
              f"({r['publish_msg_s'] / ANCHOR_ZENOH:.2f} x zenoh anchor {ANCHOR_ZENOH}); written {r['written']}: {verdict}; "
              f"in order: {r['in_order']}")
        print(f"  recorder wrote {r['recorder_msg_s']:.0f} msg/s ({r['recorder_msg_s'] / TARGET:.2f} x target {TARGET}); "
              f"lag receive-send p50 {r['lag_ms_p50']:.1f} ms, p99 {r['lag_ms_p99']:.1f} ms, max {r['lag_ms_max']:.1f} ms")
        cap = 1e6 / max(r["receiver_cpu_us_per_msg"], r["writer_cpu_us_per_msg"])
        print(f"  CPU per message (after start-up): receiving process (zenoh threads included) "
              f"{r['receiver_cpu_us_per_msg']:.1f} us, validating+writing process {r['writer_cpu_us_per_msg']:.1f} us "
              f"-> {cap:.0f} msg/s with a free core per process ({cap / TARGET:.2f} x target)")
    ok = all(results[k]["lost"] == 0 and results[k]["duplicated"] == 0 for k in ("live_max", "live_max_one_process", "live_paced"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
