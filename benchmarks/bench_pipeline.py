"""Whole `kust run` pipelines on the local swarm: wall time per phase, speed-up from 1 to 2 workers per
role, peak memory of each process, recording size and message counts.

    .venv/bin/python benchmarks/bench_pipeline.py --profile quick --workers 1,2 [--until solution] [--json F]

For each worker count it runs ``kust run --profile P --until U --workers N --out TMP`` as a subprocess and
reads the run's own files: summary.json (the wall time of every stage, as the coordinator measured it from
opening a stage to closing it; elapsed; message counts), bush.json and run.mcap (size). Peak memory
(VmHWM) of every `kust node` process is sampled from /proc while the run goes. Prints a table and the
speed-ups of the stage work (screen, expand + finish, shoot) between the first and the last count.
Nothing is asserted; the machine is noisy: compare ratios from one invocation.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _descendants(pid: int) -> set:
    parent = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    parent[int(d)] = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    out, frontier = set(), {pid}
    while frontier:
        nxt = {p for p, q in parent.items() if q in frontier and p not in out}
        out |= nxt
        frontier = nxt
    return out


def _node_name(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            argv = [a.decode() for a in fh.read().split(b"\0") if a]
    except OSError:
        return ""
    return argv[argv.index("--id") + 1] if "node" in argv and "--id" in argv else ""


def _hwm_kb(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def run_once(profile: str, until: str, workers: int) -> dict:
    out = Path(tempfile.mkdtemp(prefix="kust-bench-")) / "out"
    cmd = [sys.executable, "-m", "kust", "run", "--profile", profile, "--until", until, "--workers", str(workers),
           "--out", str(out), "--quiet"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    peak: dict = {}
    while proc.poll() is None:
        for p in _descendants(proc.pid):
            name = _node_name(p)
            if name:
                peak[name] = max(peak.get(name, 0), _hwm_kb(p))
        time.sleep(0.5)
    wall = time.perf_counter() - t0
    text = proc.stdout.read()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}:\n{text}")
    bush = json.loads((out / "bush.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    s = summary["summary"]
    by_kind: dict = {}
    for st in s["stages"]:
        by_kind[st["kind"]] = by_kind.get(st["kind"], 0.0) + st["wall_s"]
    assert len(bush["stages"]) == sum(1 for st in s["stages"] if st["kind"] != "shoot")
    return {"workers": workers, "wall_s": wall, "elapsed_s": summary["elapsed_s"], "stage_s": by_kind,
            "bush_s": sum(by_kind.values()), "best_tour_K": s.get("best_tour_K"), "best_tour_mass_kg": s.get("best_tour_mass_kg"),
            "K": s.get("K"), "final_mass_kg": s.get("final_mass_kg"), "recording_bytes": (out / "run.mcap").stat().st_size,
            "messages": sum(summary["message_counts"].values()), "message_counts": summary["message_counts"],
            "peak_rss_mb": {k: round(v / 1024, 1) for k, v in sorted(peak.items())}, "out": str(out)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--until", default="bush", choices=("bush", "solution"))
    ap.add_argument("--workers", default="1,2", help="worker counts per role, comma-separated")
    ap.add_argument("--json", default=None, metavar="FILE")
    args = ap.parse_args(argv)
    rows = [run_once(args.profile, args.until, int(n)) for n in args.workers.split(",")]
    print(f"profile {args.profile}, until {args.until}")
    print("workers | wall s | screen s | expand s | finish s | shoot s | best tour K, kg | solution K, kg | recording MB | messages | peak RSS MB (max node)")
    for r in rows:
        st = r["stage_s"]
        sol = f"{r['K']}, {r['final_mass_kg']:.1f}" if r.get("K") else "-"
        print(f"{r['workers']:7d} | {r['wall_s']:6.1f} | {st.get('screen', 0):8.1f} | {st.get('expand', 0):8.1f} | "
              f"{st.get('finish', 0):8.1f} | {st.get('shoot', 0):7.1f} | {r['best_tour_K']}, {r['best_tour_mass_kg']:.1f} | {sol} | "
              f"{r['recording_bytes'] / 1e6:12.1f} | {r['messages']:8d} | {max(r['peak_rss_mb'].values(), default=0):.0f}")
    if len(rows) > 1:
        a, b = rows[0], rows[-1]
        for kind in ("screen", "expand", "finish", "shoot"):
            if a["stage_s"].get(kind) and b["stage_s"].get(kind):
                print(f"speed-up {kind} {a['workers']} -> {b['workers']} workers: {a['stage_s'][kind] / b['stage_s'][kind]:.2f}")
        eb = a["stage_s"].get("expand", 0) + a["stage_s"].get("finish", 0)
        fb = b["stage_s"].get("expand", 0) + b["stage_s"].get("finish", 0)
        if fb:
            print(f"speed-up of the bush's stage work (expand + finish) {a['workers']} -> {b['workers']}: {eb / fb:.2f}")
    for r in rows:
        print(f"peak RSS by node ({r['workers']} per role): {r['peak_rss_mb']}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
