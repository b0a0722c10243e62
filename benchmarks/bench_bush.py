"""The bush: expansion cost per parent, Lambert throughput, where the time goes, and whole runs.

    .venv/bin/python benchmarks/bench_bush.py expand [--profile quick] [--stage 10] [--parents 200]
    .venv/bin/python benchmarks/bench_bush.py beam --keep 100,300,1000 [--profile full]
    .venv/bin/python benchmarks/bench_bush.py rank --rates 0,60,120,200 [--keep 300] [--profile full]

``expand`` grows a bush of the profile to ``--stage`` (B = ``--keep`` or the profile's), then times the
expansion of ``--parents`` of that stage's branches (the tasks of kust.tour.stages, run one after the
other in this process: one core unless numba's parallel kernels pick up a big batch; set
NUMBA_NUM_THREADS=1 for a strict single core) and prints ms per parent, parents/s, Lambert problems/s
and a cProfile summary. ``beam`` and ``rank`` run whole bushes and print wall time, K, final mass and
the largest thrust any leg of the best tour needs. Nothing is asserted; the machine is noisy (+-30 %).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import time

from kust.tour import stages as ST
from kust.tour.config import load_profile


def _cfg(args, **over):
    cfg = load_profile(args.profile).bush
    tables = {}
    if args.keep:
        tables["prune"] = {"keep": int(str(args.keep).split(",")[0])}
    for k, v in over.items():
        tables.setdefault(k, {}).update(v)
    return cfg.replace(**tables) if tables else cfg


def bench_expand(args) -> dict:
    cfg = _cfg(args, prune={"max_stages": args.stage - 1})
    res = ST.grow(cfg)
    parents = res.kept[: args.parents]
    tasks = ST.Expand.make_tasks(parents, cfg, args.stage)
    ST.Expand.run_task(tasks[0])  # warm: compiled kernels, the position grid
    t0 = time.perf_counter()
    results = [ST.Expand.run_task(t) for t in tasks]
    wall = time.perf_counter() - t0
    lam = sum(r.counts["lambert"] for r in results)
    children = sum(r.counts["n_optimized"] for r in results)
    prof = cProfile.Profile()
    prof.enable()
    for t in tasks:
        ST.Expand.run_task(t)
    prof.disable()
    s = io.StringIO()
    pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(12)
    out = {"stage": args.stage, "parents": len(parents), "tasks": len(tasks), "wall_s": wall,
           "ms_per_parent": 1e3 * wall / len(parents), "parents_per_s": len(parents) / wall,
           "children_optimised": children, "lambert": lam, "lambert_per_s": lam / wall}
    print(json.dumps(out, indent=1))
    print(s.getvalue())
    return out


def _run(cfg):
    t0 = time.perf_counter()
    res = ST.grow(cfg)
    wall = time.perf_counter() - t0
    b = res.best
    n_par = sum(s.n_parents for s in res.summaries if s.kind == "expand")
    lam = sum(s.lambert for s in res.summaries)
    return {"wall_s": round(wall, 1), "K": b.K if b else 0, "final_mass_kg": round(b.final_mass_kg, 2) if b else None,
            "required_thrust_n": round(b.required_thrust_n(cfg.capacity.duty), 4) if b else None,
            "parents": n_par, "lambert": lam, "stages": max(s.stage for s in res.summaries)}


def bench_beam(args) -> list:
    rows = []
    for keep in [int(x) for x in args.keep.split(",")]:
        row = {"keep": keep, **_run(_cfg(args, prune={"keep": keep}))}
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def bench_rank(args) -> list:
    rows = []
    for rate in [float(x) for x in args.rates.split(",")]:
        row = {"rank_kg_per_year": rate, **_run(_cfg(args, prune={"rank_kg_per_year": rate}))}
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("expand", "beam", "rank"))
    p.add_argument("--profile", default="quick")
    p.add_argument("--keep", default="", help="B (expand, rank) or a list of B (beam)")
    p.add_argument("--stage", type=int, default=10)
    p.add_argument("--parents", type=int, default=200)
    p.add_argument("--rates", default="0,60,120,200")
    p.add_argument("--json", metavar="FILE")
    args = p.parse_args(argv)
    if args.what == "beam" and not args.keep:
        args.keep = "100,300,1000"
    out = {"expand": bench_expand, "beam": bench_beam, "rank": bench_rank}[args.what](args)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
