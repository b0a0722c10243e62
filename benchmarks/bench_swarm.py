"""Messaging overhead of the swarm runtime against the zenoh anchors of platform_notes.md.

    .venv/bin/python benchmarks/bench_swarm.py            # everything (~1-2 min on 2 cores)
    .venv/bin/python benchmarks/bench_swarm.py --json     # one JSON document

Measured in one run (the machine is noisy: compare ratios, not absolute figures):

1. zenoh anchors, two processes on loopback (router + client, multicast off): query/reply round trip
   with a trivial queryable (anchor: median 165 us, p99 ~1.5 ms) and 1 KB pub/sub with BLOCK (anchor
   ~150 000 msg/s, nothing lost).
2. the pure work queue (nodes.workqueue) in-process: assign + complete per second.
3. the swarm itself (LocalSwarm: coordinator, recorder, 1 or 2 screeners as processes) on stage-one
   grids cut into small tasks (~0.1-0.5 ms of compute), ~10 ms tasks and the default grid's tasks. From
   the Task and TaskResult messages: per worker, the time from its first assignment to its last result
   minus its own compute (the elapsed_s it reports) is the runtime's overhead: query round trips not
   hidden by prefetch, decoding, encoding and publishing, the coordinator's bookkeeping, and waiting
   for CPU on a machine shared by 3-4 processes. Target: overhead < 5 % of compute for tasks >= 10 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import zenoh  # noqa: E402

import messages as M  # noqa: E402
from launch_scripts.local_swarm import LocalSwarm, free_port  # noqa: E402


def _conf(mode, connect=(), listen=()):
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return c


# ------------------------------------------------------------------------------------------ children
def child_echo(endpoint: str) -> None:
    """A router with a trivial queryable (bench/echo) and a counting subscriber (bench/pub)."""
    import threading

    s = zenoh.open(_conf("router", listen=[endpoint]))
    n = [0]
    done = threading.Event()

    def on_q(q):
        q.reply(q.key_expr, b"ok")
        q.drop()

    def on_pub(sample):
        n[0] += 1

    def on_ctl(q):
        q.reply(q.key_expr, str(n[0]).encode())
        q.drop()

    import signal

    signal.signal(signal.SIGTERM, lambda *a: done.set())
    qbl = s.declare_queryable("bench/echo", on_q)
    sub = s.declare_subscriber("bench/pub", on_pub)
    ctl = s.declare_queryable("bench/count", on_ctl)
    token = s.liveliness().declare_token("bench/alive")  # noqa: F841 (kept alive by the reference)
    while not done.wait(0.2):
        pass
    os._exit(0)  # the benchmark is over; skip zenoh's teardown


def _open_client(endpoint: str, timeout=30.0):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(_conf("client", connect=[endpoint]))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def _count(s) -> int:
    for r in s.get("bench/count", timeout=10):
        return int(r.ok.payload.to_bytes())
    raise RuntimeError("no reply from bench/count")


def bench_zenoh(n_queries=3000, n_pub=200_000) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    child = subprocess.Popen([sys.executable, __file__, "--child-echo", endpoint], start_new_session=True)
    try:
        s = _open_client(endpoint)
        deadline = time.monotonic() + 30
        while not list(s.liveliness().get("bench/alive", timeout=1)):
            if time.monotonic() > deadline:
                raise RuntimeError("echo child not alive")
        for _ in range(200):  # warm-up
            list(s.get("bench/echo", timeout=5))
        rtts = []
        for _ in range(n_queries):
            t0 = time.perf_counter()
            got = [r for r in s.get("bench/echo", timeout=5) if r.ok is not None]
            rtts.append(time.perf_counter() - t0)
            assert got
        rtts.sort()
        print(f"  query: {n_queries} round trips in {sum(rtts):.2f} s", file=sys.stderr, flush=True)
        pub = s.declare_publisher("bench/pub", congestion_control=zenoh.CongestionControl.BLOCK)
        while not pub.matching_status.matching:
            time.sleep(0.001)
        payload = M.encode(M.NodeStatus(header=M.Sequencer("bench", "bench").header(), node_id="x" * 900,
                                        role="bench", state="idle"))
        base = _count(s)
        t0 = time.perf_counter()
        for _ in range(n_pub):
            pub.put(payload)
        t_put = time.perf_counter() - t0
        print(f"  pub: {n_pub} puts in {t_put:.2f} s", file=sys.stderr, flush=True)
        deadline = time.monotonic() + 60
        while _count(s) - base < n_pub and time.monotonic() < deadline:
            time.sleep(0.01)
        t_all = time.perf_counter() - t0
        got = _count(s) - base
        pub.undeclare()
    finally:
        child.terminate()
        child.wait(timeout=30)
    return {"query_rtt_median_us": 1e6 * statistics.median(rtts), "query_rtt_p99_us": 1e6 * rtts[int(0.99 * len(rtts))],
            "pub_payload_bytes": len(payload), "pub_msgs": n_pub, "pub_received": got,
            "pub_rate_msg_s": n_pub / t_all, "pub_put_rate_msg_s": n_pub / t_put}


# ------------------------------------------------------------------------------------------ work queue
def bench_workqueue(n=200_000) -> dict:
    from nodes.workqueue import TaskSpec, WorkQueue

    q = WorkQueue([TaskSpec(f"t{k}", "k", 1, {}) for k in range(n)])
    t0 = time.perf_counter()
    k = 0
    while True:
        a = q.assign("w", float(k))
        if a is None:
            break
        q.complete(a.task_id, "w", a.attempt)
        k += 1
    dt = time.perf_counter() - t0
    return {"tasks": n, "assign_complete_per_s": n / dt}


# ------------------------------------------------------------------------------------------ the swarm
def _analyse(msgs) -> dict:
    """Per-task cycle, compute and overhead from the Task and TaskResult messages of a run."""
    tasks, results = [], {}
    for m in msgs:
        if isinstance(m, M.Task):
            tasks.append(m)
        elif isinstance(m, M.TaskResult):
            results[(m.task_id, m.attempt)] = m
    per_worker = defaultdict(list)
    for t in tasks:
        per_worker[t.worker_id].append(t)
    computes, outside, spans = [], 0.0, 0.0
    for wid, ts in per_worker.items():
        rs = [results[(t.task_id, t.attempt)] for t in ts if (t.task_id, t.attempt) in results]
        computes += [r.elapsed_s for r in rs]
        first = min(t.header.send_time_ns for t in ts)
        last = max(r.header.send_time_ns for r in rs)
        span = (last - first) / 1e9  # this worker: its first assignment to its last result
        spans += span
        outside += span - sum(r.elapsed_s for r in rs)
    first = min(t.header.send_time_ns for t in tasks)
    last = max(r.header.send_time_ns for r in results.values())
    return {
        "tasks": len(tasks),
        "compute_ms_median": 1e3 * statistics.median(computes),
        "overhead_ms_per_task": 1e3 * outside / len(computes),
        "overhead_pct_of_compute": 100.0 * outside / sum(computes),
        "first_task_to_last_result_s": (last - first) / 1e9,
        "tasks_per_s": len(tasks) / ((last - first) / 1e9),
    }


def bench_swarm_run(label: str, stage1: dict, workers: int, record: bool = True) -> dict:
    """One run on a local swarm (with the recorder unless ``record`` is false); the Task and
    TaskResult messages are taken by the launcher's own observer session."""
    import threading

    seen, lock = [], threading.Lock()

    def tap(key, sample):
        if "/tasks/" in key or "/results/" in key:
            with lock:
                seen.append(sample.payload.to_bytes())

    with tempfile.TemporaryDirectory() as tmp:
        mcap = os.path.join(tmp, "run.mcap") if record else None
        opts = {"stage1": stage1, "out_dir": tmp, "require_recorder": record, "retry_after_s": 0.01}
        swarm = LocalSwarm(f"bench-{uuid.uuid4().hex[:6]}", workers={"screener": workers}, coordinator_options=opts,
                           recorder_out=mcap, log_stream=None)
        swarm.add_tap(tap)  # before start: workers pull tasks as soon as they are alive
        with swarm:
            fin = swarm.wait_finished(1800)
            assert fin is not None and fin.status == "ok", fin
        problems = swarm.stop()
        assert not problems, problems
    out = _analyse([M.decode(p) for p in seen])
    out.update(label=label, workers=workers, recorder=record, n_problems=fin.summary["n_problems"])
    return out


SMALL = {"max_bodies": 60, "chunk_bodies": 1, "chunk_launches": 20}  # 1260 tasks of 180 problems
TEN_MS = {"body_stride": 4, "chunk_bodies": 5}  # 72 tasks of 18 045 problems (~10 ms)
FULL = {"chunk_bodies": 32}  # the default profile's grid: 45 tasks of ~115 000 problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--child-echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child_echo:
        child_echo(args.child_echo)
        return 0
    zenoh.init_log_from_env_or("error")
    report = {"zenoh": bench_zenoh(), "workqueue": bench_workqueue(), "swarm": []}

    for label, grid, workers in (("small tasks", SMALL, 1), ("small tasks", SMALL, 2),
                                 ("~10 ms tasks", TEN_MS, 1), ("~10 ms tasks", TEN_MS, 2),
                                 ("default grid", FULL, 2)):
        report["swarm"].append(bench_swarm_run(label, grid, workers))
    z = report["zenoh"]
    report["ratios"] = {
        "query_rtt_vs_anchor_165us": z["query_rtt_median_us"] / 165.0,
        "pub_rate_vs_anchor_150k": z["pub_rate_msg_s"] / 150_000.0,
        "overhead_per_task_vs_measured_rtt": [s["overhead_ms_per_task"] * 1e3 / z["query_rtt_median_us"] for s in report["swarm"]],
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"zenoh query/reply RTT: median {z['query_rtt_median_us']:.0f} us, p99 {z['query_rtt_p99_us']:.0f} us "
          f"(anchor 165 us / ~1500 us; ratio {report['ratios']['query_rtt_vs_anchor_165us']:.2f})")
    print(f"zenoh pub/sub {z['pub_payload_bytes']} B BLOCK: {z['pub_rate_msg_s']:.0f} msg/s, {z['pub_received']}/{z['pub_msgs']} received "
          f"(anchor ~150 000 msg/s; ratio {report['ratios']['pub_rate_vs_anchor_150k']:.2f})")
    print(f"work queue (pure): {report['workqueue']['assign_complete_per_s']:.0f} assign+complete/s")
    print(f"{'run':<14} {'workers':>7} {'tasks':>6} {'compute ms':>11} {'overhead ms':>12} {'overhead %':>11} {'tasks/s':>8} {'ovh/RTT':>8}")
    for s, ratio in zip(report["swarm"], report["ratios"]["overhead_per_task_vs_measured_rtt"]):
        print(f"{s['label']:<14} {s['workers']:>7} {s['tasks']:>6} {s['compute_ms_median']:>11.2f} {s['overhead_ms_per_task']:>12.2f} "
              f"{s['overhead_pct_of_compute']:>10.1f}% {s['tasks_per_s']:>8.0f} {ratio:>8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
