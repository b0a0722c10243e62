"""`kust tour grow`: the bush in one process (the stage functions of :mod:`kust.tour.stages`), with
progress per stage, Ctrl-C keeping the best complete tour found so far, and ``bush.json``."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from .config import load_profile

BUSH_FORMAT = "kust.bush/1"


def resolve(args, launch=None):
    """The profile with the command line's overrides applied (validated once)."""
    prof = load_profile(args.profile)
    over: dict = {}
    if args.keep is not None:
        over["prune"] = {"keep": args.keep}
    if args.stages is not None:
        over.setdefault("prune", {})["max_stages"] = args.stages
    if args.children is not None:
        over["expand"] = {"max_children": args.children}
    if args.no_capacity:
        over["capacity"] = {"enabled": False}
    if launch is not None:
        over["stage1"] = {"launch_first_mjd": launch[0], "launch_last_mjd": launch[1]}
    return prof, prof.bush.replace(**over) if over else prof.bush


def format_summary(s) -> str:
    if s.kind == "finish":
        best = f"best tour K {s.best_K}, {s.best_mass_kg:.1f} kg" if s.n_kept else "no complete tour yet"
        return (f"stage {s.stage:3d} finish: {s.n_parents:5d} late branches -> {s.n_children:5d} tours; {best}  "
                f"({s.wall_s:.2f} s)")
    p = s.n_passing
    if s.kind == "screen":
        return (f"stage   1 screen: {p.get('n_transfers', 0)} transfers -> {s.n_kept} kept, {s.n_launch_dates} launch dates  "
                f"({s.wall_s:.2f} s)")
    return (f"stage {s.stage:3d} expand: {s.n_parents:5d} parents -> {p.get('n_optimized', 0):6d} children "
            f"({p.get('n_fit_capacity', 0)} fit the engine, {p.get('n_pass_mass', 0)} within bounds) -> {s.n_kept:5d} kept; "
            f"K {s.best_K}, best mass {s.best_mass_kg:.1f} kg, {s.n_launch_dates} launch dates  ({s.wall_s:.2f} s)")


def bush_document(profile: str, cfg, summaries, tours, interrupted: bool, wall_s: float, workers: int = 1) -> dict:
    """The ``kust.bush/1`` document of a bush: its settings, one summary per stage, the best complete tours
    (each with the thrust its impulses need at the capacity check's duty). ``kust tour grow --bush`` and
    the swarm's ``bush.json`` are both this."""
    duty = cfg.capacity.duty
    return {
        "format": BUSH_FORMAT,
        "profile": profile,
        "config": cfg.as_dict(),
        "interrupted": bool(interrupted),
        "workers": workers,
        "wall_s": wall_s,
        "stages": [s.as_dict() for s in summaries],
        "best": [{"K": t.K, "final_mass_kg": t.final_mass_kg, "duration_days": t.branch.duration_days,
                  "required_thrust_n": t.required_thrust_n(duty), "tour": t.to_tour().to_dict()} for t in tours],
    }


def write_tours(directory, tours) -> str:
    """The complete tours (best first) as ``kust.tour/1`` files ``tour-01-K52.json``, ... in ``directory``
    (made if missing; earlier tour files there are replaced). Returns the directory."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for old in d.glob("tour-*.json"):
        old.unlink()
    for i, t in enumerate(tours, 1):
        (d / f"tour-{i:02d}-K{t.K}.json").write_text(json.dumps(t.to_tour().to_dict(), indent=1) + "\n")
    return str(d)


def grow_command(args, transfers=None, launch=None):
    """Run the bush for the parsed arguments; returns (GrowResult, evaluation of the best, its document)."""
    from .evaluate import evaluate_tour
    from .stages import grow

    prof, cfg = resolve(args, launch)
    quiet = args.quiet or args.json
    t0 = time.perf_counter()

    def progress(s):
        if not quiet:
            print(format_summary(s), flush=True)

    workers = args.workers or 1
    if not quiet:
        print(f"kust tour grow: profile {prof.name} ({prof.path}), B = {cfg.prune.keep}, up to {cfg.prune.max_stages} stages, "
              f"capacity check {'on' if cfg.capacity.enabled else 'off'}, {workers} worker process(es)", flush=True)
    res = grow(cfg, transfers, progress, workers=workers)
    wall = time.perf_counter() - t0
    if res.interrupted and not quiet:
        print("interrupted: keeping the best complete tour found so far", flush=True)
    if args.bush:
        doc = bush_document(prof.name, cfg, res.summaries, res.tours, res.interrupted, wall, workers)
        Path(args.bush).write_text(json.dumps(doc, indent=1) + "\n")
    if getattr(args, "tours", None) and res.tours:
        write_tours(args.tours, res.tours)
    if res.best is None:
        return res, None, None
    ev = evaluate_tour(res.best.to_tour(), max_revs=max(args.max_revs, cfg.finish.max_revs))
    doc = ev.to_dict()
    req = res.best.required_thrust_n(cfg.capacity.duty)
    doc["bush"] = {"profile": prof.name, "wall_s": wall, "required_thrust_n": req, "duty": cfg.capacity.duty,
                   "interrupted": res.interrupted}
    if not quiet:
        print(f"best tour: K = {res.best.K}, final mass {res.best.final_mass_kg:.3f} kg; its impulses fit an engine of "
              f"{req:.4f} N at {cfg.capacity.duty:.0%} duty; {wall:.1f} s in all", file=sys.stdout, flush=True)
        if args.bush:
            print(f"  stage summary written to {args.bush}")
    return res, ev, doc
