"""`kust shoot TOUR.json --out DIR`: convert an impulsive tour to a validated low-thrust solution."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..errors import InputError

STAGES_FILE = "stages.json"
STAGES_FORMAT = "kust.stages/1"


def register(parser):
    """Convert an impulsive GTOC4 tour (kust.tour/1) to a bounded-thrust trajectory by the indirect method
    (energy-optimal multipoint shooting from the tour itself, then the arctan control law continued to
    T < 0.135 N), drop the flybys the engine cannot pass, write the solution directory and validate it
    independently. Exit code 0 when the solution passes every GTOC4 rule, 1 when the conversion failed or a
    rule fails, 2 on bad input."""
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("tour", nargs="?", metavar="TOUR.json", help="tour file")
    src.add_argument("--example", nargs="?", const="lowthrust", metavar="NAME", help="a shipped example tour (default 'lowthrust')")
    parser.add_argument("--out", metavar="DIR", required=True, help="solution directory to write (trajectory.csv, summary.json)")
    parser.add_argument("--law", choices=("arctan", "logcos"), default="arctan",
                        help="bounded control law: arctan (T = Tmax gamma arctan(chi^s/gamma), default) or logcos (the log-cos functional's "
                             "bounded acceleration)")
    parser.add_argument("--s-final", type=float, default=2.5, metavar="S", help="final exponent of the law arctan(chi^s) (default 2.5; 1 stops at gamma = 2/pi)")
    parser.add_argument("--s-fuel", type=float, default=6.0, metavar="S",
                        help="then continue s to this value, towards the least-propellant bang-bang law (default 6; 0: no fuel stage)")
    parser.add_argument("--max-drops", type=int, default=8, metavar="N", help="most flybys the conversion may drop (default 8)")
    parser.add_argument("--history", metavar="FILE.jsonl", help="write every Newton and continuation step, one JSON object per line")
    parser.add_argument("--no-stages", action="store_true",
                        help=f"do not write {STAGES_FILE} (the thrust profile at the end of every continuation stage) into DIR")
    parser.add_argument("--force", action="store_true", help="overwrite an existing solution directory")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(func=_shoot)


def _shoot(args) -> int:
    from ..solution import validate_solution, write_solution
    from ..tour.cli import check_bodies, example_tours
    from ..tour.model import read_tour
    from .convert import convert_tour, solution_rows, solution_summary

    if args.example is not None:
        tours = example_tours()
        if args.example not in tours:
            raise InputError(f"--example: unknown example {args.example!r} (expected one of {sorted(tours)})")
        path = tours[args.example]
    else:
        path = Path(args.tour)
    if not 1.0 <= args.s_final <= 8.0:
        raise InputError(f"--s-final: expected a value in [1, 8], got {args.s_final}")
    if args.s_fuel and not 1.0 <= args.s_fuel <= 8.0:
        raise InputError(f"--s-fuel: expected 0 or a value in [1, 8] (at most --s-final: no fuel stage), got {args.s_fuel}")
    if args.max_drops < 0:
        raise InputError(f"--max-drops: expected a non-negative integer, got {args.max_drops}")
    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.force:
        raise InputError(f"--out: {out} exists and is not empty (use --force to overwrite)")
    tour = check_bodies(read_tour(path))
    if args.history:
        Path(args.history).parent.mkdir(parents=True, exist_ok=True)
    hist = open(args.history, "w") if args.history else None
    try:
        def on_step(step):
            if hist is not None:
                hist.write(json.dumps({k: v for k, v in step.as_dict().items() if k != "unknowns"}) + "\n")

        conv = convert_tour(tour, law=args.law, s_final=args.s_final, s_fuel=args.s_fuel or None, max_drops=args.max_drops, on_step=on_step,
                            stage_profiles=not args.no_stages)
    finally:
        if hist is not None:
            hist.close()
    _print_stages(conv)
    if not conv.success:
        print(f"kust shoot: conversion failed: {conv.message}", file=sys.stderr)
        return 1
    rows = solution_rows(conv)
    summary = solution_summary(conv)
    write_solution(out, rows, summary)
    report = validate_solution(out)
    summary["validation"] = report.as_dict()
    write_solution(out, rows, summary)
    if not args.no_stages:
        write_stages(out / STAGES_FILE, conv)
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        print()
    else:
        print(f"solution K = {conv.K} ({conv.K - 1} flybys + rendezvous; {conv.K_before} in the tour), final mass "
              f"{conv.final_mass_kg:.3f} kg (impulsive tour {conv.impulsive_mass_kg:.3f} kg), largest thrust "
              f"{conv.max_thrust_n:.7f} N, {conv.nit} Newton iterations, {conv.wall_s:.1f} s")
        for d in conv.dropped:
            print(f"  dropped {d.body} (MJD {d.mjd:.3f}): {d.reason}")
        print(f"  written to {out}")
        print(report.format())
    return 0 if report.ok else 1


def write_stages(path, conv) -> Path:
    """Write the per-stage thrust profiles of a conversion (``Conversion.stage_profiles``) as
    ``{"format": "kust.stages/1", "tmax_n", "stages": [{"stage", "param", "tau", "law", "gamma", "s", "attempt",
    "t_mjd": [...], "thrust_n": [...]}, ...]}``; the last attempt is the tour that was flown."""
    return write_stage_profiles(path, conv.stage_profiles)


def write_stage_profiles(path, profiles) -> Path:
    """The ``kust.stages/1`` file of a list of per-stage thrust profiles (see :func:`write_stages`)."""
    from .. import constants as C

    path = Path(path)
    doc = {"format": STAGES_FORMAT, "tmax_n": C.GTOC4_TMAX_N, "stages": list(profiles)}
    path.write_text(json.dumps(doc, allow_nan=False) + "\n")
    return path


def _print_stages(conv):
    for s in conv.stages:
        print(f"  stage {s.name:<6} {s.param:<4} {s.start:.4g} -> {s.reached:.4g} (target {s.target:.4g})  "
              f"{'ok  ' if s.success else 'skip' if s.message.startswith('skipped') else 'FAIL'} {s.n_steps:3d} steps {s.nit:4d} Newton its {s.wall_s:6.2f} s  {s.message}",
              flush=True)
