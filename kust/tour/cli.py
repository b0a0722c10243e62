"""`kust tour ...`: impulsive tours."""

from __future__ import annotations

import json
import sys
from importlib import resources
from pathlib import Path

from ..errors import InputError


def example_tours() -> dict:
    """Names and paths of the example tours shipped with kust."""
    folder = resources.files("kust") / "data" / "tours"
    return {Path(p.name).stem: Path(str(p)) for p in folder.iterdir() if p.name.endswith(".json")}


def _tour_args(p, out_help, json_help):
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("tour", nargs="?", metavar="TOUR.json", help="tour file")
    src.add_argument("--example", nargs="?", const="example", metavar="NAME", help="a shipped example tour (default 'example')")
    p.add_argument("--out", metavar="FILE.json", help=out_help)
    p.add_argument("--max-revs", type=int, default=2, help="most revolutions considered per leg (default 2)")
    p.add_argument("--json", action="store_true", help=json_help)


def register(parser):
    """Impulsive GTOC4 tours (file format kust.tour/1)."""
    sub = parser.add_subparsers(dest="tour_command", metavar="SUBCOMMAND")
    ev = sub.add_parser("evaluate", help="evaluate a tour impulsively and check every GTOC4 rule",
                        description="Evaluate a tour: Lambert arcs (lowest total dv over revolution counts), dv per event, "
                                    "mass by the rocket equation, totals, and every GTOC4 rule broken. Exit code 1 if any rule is broken.")
    _tour_args(ev, "write the evaluated tour (with dv, mass, arcs, totals)", "print the evaluated tour as JSON")
    ev.set_defaults(func=_evaluate)
    op = sub.add_parser("optimize", help="re-time a tour for least total dv (the body sequence fixed)",
                        description="Optimise the launch and event epochs for least total impulse (seed step 3) within the GTOC4 "
                                    "rules, then evaluate the result. Exit code 1 if the result still breaks a rule.")
    _tour_args(op, "write the optimised, evaluated tour", "print the optimised tour as JSON")
    op.add_argument("--max-shift", type=float, metavar="DAYS", help="bound on how far each epoch may move")
    op.add_argument("--min-leg", type=float, default=1.0, metavar="DAYS", help="shortest leg allowed (default 1 day)")
    op.set_defaults(func=_optimize)
    gr = sub.add_parser("grow", help="grow and prune a bush of tours in this process; write the best tour",
                        description="Grow the bush (Grigoriev & Zapletin 2009, steps 1-5) in this process with the stage "
                                    "functions of kust.tour.stages: stage one (screened here from the profile's grid unless "
                                    "--stage1 or --launch is given), expansion stages (close approaches, Lambert legs, time "
                                    "optimisation of the last epochs, the thrust capacity check), pruning after each, and the "
                                    "rendezvous tried on late branches. Progress is printed per stage; Ctrl-C stops and keeps "
                                    "the best complete tour found so far. The best tour (most asteroids, then mass) is evaluated "
                                    "and written to --out; --bush writes the per-stage summary.")
    gr.add_argument("--profile", default="quick", metavar="quick|full|FILE.toml",
                    help="run profile (default quick): the grid, expansion, pruning and final-stage settings")
    src = gr.add_mutually_exclusive_group()
    src.add_argument("--stage1", metavar="stage1.json", help="stage-one transfers (written by `kust run`) instead of screening")
    src.add_argument("--launch", metavar="MJD0:MJD1", help="screen stage one over this launch interval (the profile's grid otherwise)")
    gr.add_argument("--stages", type=int, help="most asteroids to add after the first (default: the profile's max_stages)")
    gr.add_argument("--keep", type=int, help="branches kept per stage, B (default: the profile's)")
    gr.add_argument("--children", type=int, help="children kept per branch (default: the profile's)")
    gr.add_argument("--workers", type=int, help="processes running the stage tasks (default 1: this process, whose compiled kernels already use every core)")
    gr.add_argument("--no-capacity", action="store_true", help="turn the thrust capacity check off (impulsive rules only)")
    gr.add_argument("--tours", metavar="DIR", default=None,
                    help="write the best complete tours (keep_tours of the profile) as kust.tour/1 files into DIR")
    gr.add_argument("--out", metavar="TOUR.json", help="write the best tour, evaluated")
    gr.add_argument("--bush", metavar="bush.json", help="write the per-stage summary and the best tours")
    gr.add_argument("--quiet", action="store_true", help="no progress lines")
    gr.add_argument("--json", action="store_true", help="print the best tour as JSON")
    gr.set_defaults(func=_grow, max_revs=2)


def _load(args):
    from .model import read_tour

    if args.example is not None:
        tours = example_tours()
        if args.example not in tours:
            raise InputError(f"--example: expected one of {sorted(tours)}, got {args.example!r}")
        return check_bodies(read_tour(tours[args.example]))
    return check_bodies(read_tour(args.tour))


def check_bodies(tour):
    """The tour, or InputError naming the first event whose body is not a GTOC4 asteroid (bad input: exit 2)."""
    from .. import bodies as B

    table = B.gtoc4_with_earth()
    for k, e in enumerate(tour.events):
        if e.body not in table or e.body == B.EARTH:
            raise InputError(f"{tour.source}: events[{k}].body: expected one of the {len(table) - 1} GTOC4 asteroids, got {e.body!r}")
    return tour


def format_evaluation(res) -> str:
    t = res.tour
    lines = [f"tour {t.source}: K = {res.K} ({res.flybys} flybys + {res.K - res.flybys} rendezvous), "
             f"duration {res.duration_days:.3f} d, arcs up to {res.max_revs} revolutions"]
    if res.launch_vinf_kms is not None:
        vin = sum(x * x for x in res.launch_vinf_kms) ** 0.5
        lines.append(f"  launch  {'EARTH':<12} MJD {t.launch_mjd:10.4f}  |v_inf| {vin:7.4f} km/s  dv_E {res.launch_dv_kms:7.4f} km/s  mass {res.launch_mass_kg:9.3f} kg")
    for k, ev in enumerate(res.events, start=1):
        arc = f"{ev.arc.revs} rev {ev.arc.branch:<10}" if ev.arc else "no arc".ljust(16)
        lines.append(f"  {k:>3} {ev.kind:<10} {ev.body:<12} MJD {ev.mjd:10.4f}  arc {arc}  dv {ev.dv_kms:7.4f} km/s  mass {ev.mass_kg:9.3f} kg")
    lines.append(f"  total dv {res.total_dv_kms:.4f} km/s, final mass {res.final_mass_kg:.3f} kg")
    for w in res.warnings:
        lines.append(f"  warning: {w}")
    if res.violations:
        lines.append(f"  rules broken ({len(res.violations)}):")
        lines += [f"    {v.rule}: {v.message}" for v in res.violations]
    else:
        lines.append("  every GTOC4 rule checked here passes")
    return "\n".join(lines)


def _report(args, res, doc) -> int:
    if args.out:
        Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    if args.json:
        json.dump(doc, sys.stdout, indent=2)
        print()
    else:
        print(format_evaluation(res))
        if args.out:
            print(f"  written to {args.out}")
    return 1 if res.violations else 0


def _grow(args) -> int:
    from . import screening
    from .grow_cli import grow_command

    for name in ("stages", "keep", "children", "workers"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise InputError(f"--{name}: expected a positive integer, got {v}")
    transfers = None
    if args.stage1:
        _, transfers = screening.read_stage1(args.stage1)
        if not transfers:
            raise InputError(f"{args.stage1}: no stage-one transfers to grow from")
    launch = None
    if args.launch:
        try:
            launch = tuple(float(x) for x in args.launch.split(":"))
            if len(launch) != 2:
                raise ValueError
        except ValueError:
            raise InputError(f"--launch: expected MJD0:MJD1, got {args.launch!r}") from None
    res, ev, doc = grow_command(args, transfers, launch)
    if res.best is None:
        print("no complete tour found (none kept 500 kg, ended in time and fitted the engine)", file=sys.stderr)
        return 1
    return _report(args, ev, doc)


def _check_revs(args):
    from .evaluate import MAX_REVS

    if not 0 <= args.max_revs <= MAX_REVS:
        raise InputError(f"--max-revs: expected an integer in [0, {MAX_REVS}], got {args.max_revs}")


def _evaluate(args) -> int:
    from .evaluate import evaluate_tour

    _check_revs(args)
    res = evaluate_tour(_load(args), max_revs=args.max_revs)
    return _report(args, res, res.to_dict())


def _optimize(args) -> int:
    from .optimize import optimize_epochs

    _check_revs(args)
    if args.max_shift is not None and not args.max_shift > 0:
        raise InputError(f"--max-shift: expected a positive number of days, got {args.max_shift}")
    if not args.min_leg > 0:
        raise InputError(f"--min-leg: expected a positive number of days, got {args.min_leg}")
    opt = optimize_epochs(_load(args), max_revs=args.max_revs, min_leg_days=args.min_leg, max_shift_days=args.max_shift)
    doc = opt.evaluation.to_dict()
    doc["optimization"] = {"initial_dv_kms": opt.initial_dv_kms, "total_dv_kms": opt.total_dv_kms, "success": opt.success,
                           "message": opt.message, "nit": opt.nit, "nfev": opt.nfev}
    if not args.json:
        print(f"optimised epochs: total dv {opt.initial_dv_kms:.4f} -> {opt.total_dv_kms:.4f} km/s "
              f"({opt.nit} iterations, {opt.nfev} evaluations: {opt.message})")
    return _report(args, opt.evaluation, doc)
