"""`kust tmin ...`: the minimum-thrust problems (EML1 elements, the lunar example, a leg, a tour's legs, halo transfers)."""

from __future__ import annotations

import json
import math

from ..errors import InputError


def register(parser):
    """Minimum-thrust problems of the second seed (Earth-Moon transfers; heliocentric leg feasibility)."""
    sub = parser.add_subparsers(dest="tmin_command", metavar="{eml1,lunar,leg,tour,halo}")

    p = sub.add_parser("eml1", help="geocentric and selenocentric osculating elements of EML1 at an epoch")
    p.add_argument("--utc", default="2021-09-18T12:00:00", help="epoch, ISO UTC (default: the seed's 2021-09-18T12:00:00)")
    p.add_argument("--time-scale", default="tdb", choices=("tdb", "tt", "paper"),
                   help="time argument of the ephemeris: tdb (default), tt, or paper = UTC + 32.184 s (the seed's apparent one)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_eml1)

    p = sub.add_parser("lunar", help="the seed's Earth -> EML1 -> lunar orbit minimum-thrust example")
    p.add_argument("--thrust", type=float, default=0.2, help="required thrust T*, N (default 0.2)")
    p.add_argument("--target", default="circular", choices=("circular", "elliptic"), help="lunar target orbit")
    p.add_argument("--time-scale", default="tdb", choices=("tdb", "tt", "paper"), help="time argument of the EML1 epoch")
    p.add_argument("--history", metavar="FILE", help="write every continuation/Newton step to FILE (JSON)")
    p.add_argument("--legs", default="both", choices=("both", "geocentric"),
                   help="both legs (default) or only the geocentric one (its own JSON keys)")
    p.add_argument("--plot", metavar="DIR", help="write PNG figures of the solved legs to DIR (lunar_geocentric.png, "
                   "lunar_selenocentric.png, lunar_thrust.png), one path per line (with --json: the \"plots\" key)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_lunar)

    p = sub.add_parser("leg", help="minimum thrust of an unperturbed heliocentric leg between fixed states and epochs",
                       description="Minimum thrust of a heliocentric leg between fixed states at fixed epochs. Each end is "
                                   "given as a state (--r0/--v0, --rf/--vf) or as a GTOC4 body (--from, --to: the body's "
                                   "state at that epoch, i.e. a rendezvous-to-rendezvous leg).")
    p.add_argument("--r0", type=float, nargs=3, metavar=("X", "Y", "Z"), help="initial position, km")
    p.add_argument("--v0", type=float, nargs=3, metavar=("VX", "VY", "VZ"), help="initial velocity, km/s")
    p.add_argument("--rf", type=float, nargs=3, metavar=("X", "Y", "Z"), help="final position, km")
    p.add_argument("--vf", type=float, nargs=3, metavar=("VX", "VY", "VZ"), help="final velocity, km/s")
    p.add_argument("--from", dest="body0", metavar="NAME", help="start on this GTOC4 body (EARTH or an asteroid) at mjd0")
    p.add_argument("--to", dest="bodyf", metavar="NAME", help="end on this GTOC4 body at mjdf")
    p.add_argument("--mjd0", type=float, required=True, help="departure epoch, MJD")
    p.add_argument("--mjdf", type=float, required=True, help="arrival epoch, MJD")
    p.add_argument("--revs", type=int, default=None, help="whole revolutions to add to the angle (default: try 0..2)")
    p.add_argument("--m0", type=float, default=None, help="initial mass, kg (default: GTOC4 1500)")
    p.add_argument("--isp", type=float, default=None, help="specific impulse, s (default: GTOC4 3000)")
    p.add_argument("--tmax", type=float, default=None, help="available thrust, N, for the feasibility verdict (default: GTOC4 0.135)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_leg)

    p = sub.add_parser("tour", help="minimum thrust of every leg of a kust.tour/1 tour, with the end velocities the tour implies",
                       description="Minimum thrust of every leg of a complete tour (kust.tmin.tour_legs): leg i runs from body i to "
                                   "body i+1 with the velocities the impulsive evaluation implies, each flyby impulse flown on the leg "
                                   "after the body (--share moves a fraction onto the leg before). The legs together are one "
                                   "trajectory, so a largest T_min <= Tmax shows the tour flyable (sufficient, not necessary). "
                                   "Exit 0: every leg converged and needs <= Tmax; 1: some leg needs more or did not converge; 2: bad input.")
    p.add_argument("tour", metavar="TOUR.json", help="a kust.tour/1 tour file")
    p.add_argument("--share", type=float, default=0.0, help="fraction of each flyby impulse flown on the leg before the body (default 0)")
    p.add_argument("--legs", default=None, metavar="I,J,..", help="solve only these legs (0 = the launch leg); the verdict needs all")
    p.add_argument("--all-arcs", action="store_true", help="also start each leg from its other Lambert arcs (up to --max-revs), keep the least T_min")
    p.add_argument("--max-revs", type=int, default=2, help="revolutions of the impulsive evaluation's arcs (default 2)")
    p.add_argument("--m0", type=float, default=None, help="initial mass, kg (default: GTOC4 1500)")
    p.add_argument("--isp", type=float, default=None, help="specific impulse, s (default: GTOC4 3000)")
    p.add_argument("--tmax", type=float, default=None, help="available thrust, N (default: GTOC4 0.135)")
    p.add_argument("--free-flyby", action="store_true",
                   help="choose the flyby velocities (and the launch v_inf within 4 km/s) to lower the largest leg T_min "
                        "(kust.tmin.flyby_velocities); the legs still meet, so the verdict stays sufficient")
    p.add_argument("--keep-launch", action="store_true", help="with --free-flyby: keep the launch v_inf of the fixed test")
    p.add_argument("--passes", type=int, default=None, help="with --free-flyby: calibrated surrogate solves after the first (default 3)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_tour)

    p = sub.add_parser("halo", help="minimum-thrust transfer from a 42164 km circular orbit to a halo orbit's manifold (Table 3)")
    p.add_argument("--orbit", required=True, metavar="NAME", help="L1HO, L1NRHO or L2HO")
    p.add_argument("--model", choices=("cr3bp", "ephemeris"), default=None,
                   help="model of the manifold coast (default: ephemeris, the Earth with the DE421 Moon and the Sun)")
    p.add_argument("--phase", type=float, default=None, help="entry phase, fraction of the period from the apolune (default: the measured choice)")
    p.add_argument("--side", type=int, choices=(1, -1), default=None, help="side of the offset (default: the measured choice)")
    p.add_argument("--search", action="store_true", help="rank 64 phases x 2 sides by the Edelbaum proxy and solve the best --candidates")
    p.add_argument("--candidates", type=int, default=2, help="with --search: entry states solved, the lowest T_min kept (default 2)")
    p.add_argument("--history", metavar="FILE", help="write every continuation/Newton step to FILE (JSON)")
    p.add_argument("--plot", metavar="DIR", help="write PNG figures of the solved transfer to DIR (halo_NAME_geocentric.png, "
                   "halo_NAME_synodic.png, halo_NAME_arrival.png, halo_NAME_thrust.png), one path per line (with --json: the \"plots\" key)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_halo)


def _plot_dir(arg):
    """The --plot directory, checked (and created) before the solve so that a bad path fails in a second, not after minutes."""
    if arg is None:
        return None
    from pathlib import Path

    d = Path(arg)
    if d.exists() and not d.is_dir():
        raise InputError(f"--plot: expected a directory, got the file {arg!r}")
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--plot: cannot create the directory {arg!r}: {e.strerror or e}") from None
    import os

    if not os.access(d, os.W_OK):
        raise InputError(f"--plot: the directory {arg!r} is not writable")
    return d


def _write_plots(draw, result, d, out=None):
    """Draw the figures of a solved result into d; the paths go to stdout (one a line) or into ``out["plots"]``.
    Returns the paths ([] when nothing converged: a note on stderr)."""
    import sys

    if d is None:
        return []
    try:
        paths = [str(p) for p in draw(result, d)]
    except ValueError as e:
        print(f"--plot: no figures: {e}", file=sys.stderr)
        paths = []
    if out is not None:
        out["plots"] = paths
    else:
        for p in paths:
            print(p)
    return paths


def _eml1(args) -> int:
    from .eml1 import eml1_state, elements_table

    st = eml1_state(args.utc, scale=args.time_scale)
    tab = elements_table(st)
    if args.json:
        print(json.dumps(tab))
        return 0
    print(f"EML1 (definition A, ICRF axes) at {args.utc} UTC; ephemeris at JD {st.jd_tdb:.8f} ({args.time_scale}); gamma1 = {st.gamma:.9f}")
    print(f"{'':22s}{'geocentric':>14s}{'selenocentric':>16s}")
    rows = (("semi-major axis, km", "a_km", "{:.2f}"), ("eccentricity", "e", "{:.6f}"), ("inclination, deg", "i_deg", "{:.3f}"),
            ("RAAN, deg", "raan_deg", "{:.3f}"), ("arg. of perigee, deg", "argp_deg", "{:.3f}"), ("true anomaly, deg", "nu_deg", "{:.3f}"))
    for label, key, fmt in rows:
        print(f"{label:22s}{fmt.format(tab['geocentric'][key]):>14s}{fmt.format(tab['selenocentric'][key]):>16s}")
    return 0


def _lunar(args) -> int:
    from .lunar import LunarProblem, solve_lunar

    if not (math.isfinite(args.thrust) and args.thrust > 0):
        raise InputError(f"thrust: expected a positive number of newtons, got {args.thrust}")
    prob = LunarProblem(thrust_n=args.thrust, target=args.target, time_scale=args.time_scale)
    plot_dir = _plot_dir(args.plot)
    from ..plot.tmin import plot_lunar

    if args.legs == "geocentric":
        from .lunar import LunarResult, solve_geocentric

        out, leg = solve_geocentric(prob)
        if args.history:
            with open(args.history, "w") as fh:
                json.dump({"summary": out, "steps": [h.as_dict() for h in leg.history]}, fh)
        nan = float("nan")
        geo_only = LunarResult(0 if out["converged"] else 2, out["message"], prob, leg if out["converged"] else None, None, nan, nan)
        if args.json:
            _write_plots(plot_lunar, geo_only, plot_dir, out)
            print(json.dumps(out))
        else:
            print(f"T* = {args.thrust} N, geocentric leg (initial orbit -> EML1): {'converged' if out['converged'] else 'NOT converged'} ({out['message']})")
            if out["converged"]:
                print(f"  range {out['revs_geocentric']:.5f} rev, {out['duration_days']:.3f} d, {out['mass_at_eml1_kg']:.3f} kg at EML1, "
                      f"departs {out['departure_days_before_eml1']:.3f} d before EML1 at nu = {out['nu0_deg']:.3f} deg")
            _write_plots(plot_lunar, geo_only, plot_dir)
        return 0 if out["converged"] else 1
    res = solve_lunar(prob)
    if args.history:
        with open(args.history, "w") as fh:
            json.dump(res.history_dict(), fh)
    out = res.summary()
    if args.json:
        _write_plots(plot_lunar, res, plot_dir, out)
        print(json.dumps(out))
    else:
        def f(x, fmt):
            return "not reached" if x is None else fmt.format(x)

        print(f"T* = {out['thrust_N']} N to the {args.target} lunar orbit: {'converged' if out['converged'] else 'NOT converged'} ({res.message})")
        print(f"  duration            {f(out['duration_days'], '{:.3f} d')}")
        print(f"  final mass          {f(out['final_mass_kg'], '{:.3f} kg')}")
        print(f"  geocentric range    {f(out['revs_geocentric'], '{:.5f} rev')}")
        print(f"  selenocentric range {f(out['revs_selenocentric'], '{:.5f} rev')}")
        print(f"  departure nu        {f(out['nu0_deg'], '{:.3f} deg')}, arrival nu {f(out['nuf_deg'], '{:.3f} deg')}")
        g = res.geocentric_summary()
        if g is not None:
            print(f"  geocentric leg: {g['duration_days']:.3f} d, {g['mass_at_eml1_kg']:.3f} kg at EML1, departs {g['departure_days_before_eml1']:.3f} d before")
        if out["arrival_condition"] == "knee":
            print(f"  selenocentric arrival epoch: at the knee of T_min(t_f), p_t(K_f) = {res.arrival_pt:.3g} (scaled): T_min still falls "
                  "slowly with later arrival there, and the free-arrival condition p_t = 0 has no root before it")
        elif out["arrival_condition"] == "free":
            print("  selenocentric arrival epoch: free, p_t(K_f) = 0")
        _write_plots(plot_lunar, res, plot_dir)
    return 0 if out["converged"] else 1


def _leg_end(body, r, v, mjd, body_flag, state_flags):
    """One end of a leg: a body's state at ``mjd``, or the given state; exactly one of the two."""
    if body is not None:
        if r is not None or v is not None:
            raise InputError(f"{body_flag}: expected either {body_flag} or {state_flags}, got both")
        from .. import bodies

        rb, vb = bodies.state(body, mjd)
        return rb[0], vb[0]
    if r is None or v is None:
        raise InputError(f"{state_flags}: expected both (or {body_flag} NAME), got {'neither' if r is None and v is None else 'one'}")
    return r, v


def _leg(args) -> int:
    from .leg import solve_helio_leg

    r0, v0 = _leg_end(args.body0, args.r0, args.v0, args.mjd0, "--from", "--r0/--v0")
    rf, vf = _leg_end(args.bodyf, args.rf, args.vf, args.mjdf, "--to", "--rf/--vf")
    res = solve_helio_leg(r0, v0, rf, vf, args.mjd0, args.mjdf, revs=args.revs, m0=args.m0, isp=args.isp, tmax=args.tmax)
    out = res.summary()
    if args.json:
        print(json.dumps(out))
    else:
        for c in out["candidates"]:
            state = f"{c['thrust_N']:.6f} N" if c["converged"] else f"not converged ({c['message']})"
            print(f"  revs {c['revs']}: Tmin {state}")
        if out["converged"]:
            verdict = "feasible" if out["feasible"] else "infeasible"
            print(f"Tmin = {out['thrust_N']:.6f} N ({out['revs']} revs); with Tmax = {out['tmax_N']} N the leg is {verdict}")
        else:
            print("no candidate converged")
    return 0 if out["converged"] else 1


def _tour(args) -> int:
    from ..tour.model import read_tour
    from .tour_legs import tour_leg_tmin

    tour = read_tour(args.tour)
    legs = None
    if args.legs is not None:
        try:
            legs = [int(x) for x in args.legs.split(",") if x.strip()]
        except ValueError:
            raise InputError(f"--legs: expected comma-separated leg indices, got {args.legs!r}") from None
    if not (0 <= args.max_revs <= 20):
        raise InputError(f"--max-revs: expected an integer in [0, 20], got {args.max_revs}")
    if not (math.isfinite(args.share) and 0.0 <= args.share <= 1.0):
        raise InputError(f"--share: expected a fraction in [0, 1], got {args.share}")
    if args.free_flyby:
        return _tour_free(args, tour, legs)
    res = tour_leg_tmin(tour, share=args.share, legs=legs, m0=args.m0, isp=args.isp, tmax=args.tmax, max_revs=args.max_revs,
                        all_arcs=args.all_arcs)
    out = res.to_dict()
    if legs is None:
        ok = res.feasible
    else:
        ok = all(lg["thrust_chained_n"] is not None and lg["thrust_chained_n"] <= res.tmax_n for lg in res.legs)
    if args.json:
        print(json.dumps(out))
        return 0 if ok else 1
    print(f"tour {res.source}: {len(res.legs)} legs, each flyby impulse {1 - res.share:.2f} on the leg after the body, "
          f"Tmax {res.tmax_n} N")
    print(f"  {'leg':>3s} {'from':>10s} {'to':>10s} {'MJD0':>11s} {'days':>7s} {'revs':>4s} {'Tmin N':>9s} {'chained N':>9s} "
          f"{'OM bracket N':>17s} {'time s':>6s}")
    for lg in res.legs:
        b0, b1 = lg["bodies"]
        days = lg["mjdf"] - lg["mjd0"]
        if lg["tmin_chained_n"] is None:
            bound = "" if lg["thrust_chained_n"] is None else f" (flown by the OM trajectory with {lg['thrust_chained_n']:.5f} N)"
            print(f"  {lg['index']:3d} {b0:>10s} {b1:>10s} {lg['mjd0']:11.3f} {days:7.2f} {lg['revs']:4d}  not converged{bound}: {lg['message']}")
            continue
        br = "" if lg["om_lower_n"] is None else f"[{lg['om_lower_n']:.4f}, {lg['om_upper_n']:.4f}]"
        flag = "  > Tmax" if lg["tmin_chained_n"] > res.tmax_n else ""
        print(f"  {lg['index']:3d} {b0:>10s} {b1:>10s} {lg['mjd0']:11.3f} {days:7.2f} {lg['revs']:4d} {lg['tmin_n']:9.5f} "
              f"{lg['tmin_chained_n']:9.5f} {br:>17s} {lg['seconds']:6.2f}{flag}")
    if res.converged:
        print(f"largest Tmin {out['max_tmin_N']:.5f} N (leg {out['worst_leg']}; {out['max_tmin_ref_N']:.5f} N at the initial mass), "
              f"{len(out['legs_above'])} legs above {res.tmax_n} N, final mass {res.final_mass_kg:.1f} kg, {res.seconds:.1f} s")
        if out["below_dry_mass_from_leg"] is not None:
            print(f"  the chained mass is below the dry mass from leg {out['below_dry_mass_from_leg']} on: read the Tmin column (initial mass)")
        if legs is None:
            print("the legs together fly the tour with this thrust: " + ("feasible" if res.feasible else "not shown feasible"))
    else:
        mxs = out["max_thrust_shown_N"]
        print("some leg did not converge" + ("" if mxs is None else f"; with the OM bound there the largest thrust is {mxs:.5f} N")
              + (": the tour is " + ("feasible" if res.feasible else "not shown feasible") if legs is None else ""))
    return 0 if ok else 1


def _tour_free(args, tour, legs) -> int:
    from .flyby_velocities import PASSES, optimise_flyby_velocities

    passes = PASSES if args.passes is None else args.passes
    if not (0 <= passes <= 20):
        raise InputError(f"--passes: expected an integer in [0, 20], got {passes}")
    fr = optimise_flyby_velocities(tour, share=args.share, legs=legs, free_launch=not args.keep_launch, passes=passes, m0=args.m0,
                                   isp=args.isp, tmax=args.tmax, max_revs=args.max_revs, all_arcs=args.all_arcs)
    res = fr.best
    out = fr.to_dict()
    if legs is None:
        ok = res.feasible
    else:
        ok = all(lg["thrust_chained_n"] is not None and lg["thrust_chained_n"] <= res.tmax_n for lg in res.legs)
    if args.json:
        print(json.dumps(out))
        return 0 if ok else 1
    fx = out.get("fixed")
    print(f"tour {res.source}: {len(res.legs)} legs, free velocities at {len(fr.free)} bodies"
          f"{' (with the launch)' if 0 in fr.free else ''}, launch |v_inf| {out['launch_vinf_norm_kms']:.3f} km/s, Tmax {res.tmax_n} N")
    print(f"  {'leg':>3s} {'from':>10s} {'to':>10s} {'days':>7s} {'fixed N':>9s} {'proxy N':>9s} {'Tmin N':>9s} {'chained N':>9s}")
    fixed_by = {lg["index"]: lg["tmin_n"] for lg in fx["legs"]} if fx else {}
    for lg in res.legs:
        b0, b1 = lg["bodies"]
        f = fixed_by.get(lg["index"])
        fs = f"{f:9.5f}" if f is not None else f"{'-':>9s}"
        if lg["tmin_chained_n"] is None:
            bound = "" if lg["thrust_chained_n"] is None else f" (flown by the OM trajectory with {lg['thrust_chained_n']:.5f} N)"
            print(f"  {lg['index']:3d} {b0:>10s} {b1:>10s} {lg['mjdf'] - lg['mjd0']:7.2f} {fs} {lg['proxy_n']:9.5f}  not converged{bound}")
            continue
        flag = "  > Tmax" if lg["tmin_chained_n"] > res.tmax_n else ""
        print(f"  {lg['index']:3d} {b0:>10s} {b1:>10s} {lg['mjdf'] - lg['mjd0']:7.2f} {fs} {lg['proxy_n']:9.5f} {lg['tmin_n']:9.5f} "
              f"{lg['tmin_chained_n']:9.5f}{flag}")
    for h in fr.passes:
        if h["pass"] == "fixed":
            print(f"  fixed velocities: largest Tmin {h['max_tmin_ref_n']:.5f} N, {h['seconds']:.1f} s")
        else:
            print(f"  pass {h['pass']} ({h['stage']}): SLSQP {h['slsqp_iterations']} iterations, largest chained proxy "
                  f"{h['max_chained_proxy_n']:.5f} N, largest chained thrust {h['max_thrust_chained_n']:.5f} N, "
                  f"final mass {h['final_mass_kg']:.1f} kg, {h['seconds']:.1f} s")
    if fx:
        print(f"fixed velocities: largest Tmin {fx['max_tmin_ref_N']:.5f} N, {len(fx['legs_above'])} legs above {res.tmax_n} N")
    if res.converged:
        print(f"free velocities:  largest Tmin {out['max_tmin_ref_N']:.5f} N at 1500 kg ({out['max_tmin_N']:.5f} N chained, leg "
              f"{out['worst_leg']}), {len(out['legs_above'])} legs above {res.tmax_n} N"
              f"{' ' + str(out['legs_above']) if out['legs_above'] else ''}, final mass {res.final_mass_kg:.1f} kg, {fr.seconds:.1f} s")
    else:
        print("free velocities: some leg did not converge")
    if legs is None:
        print("the legs together fly the tour with this thrust: " + ("feasible" if res.feasible else "not shown feasible"))
    return 0 if ok else 1


def _halo(args) -> int:
    from .halo import ORBITS
    from .halo_transfer import HaloTransferProblem, solve_halo_transfer

    if args.orbit not in ORBITS:
        raise InputError(f"--orbit: expected one of {', '.join(ORBITS)}, got {args.orbit!r}")
    if args.candidates < 1:
        raise InputError(f"--candidates: expected a positive integer, got {args.candidates}")
    if args.phase is not None and not (math.isfinite(args.phase) and 0.0 <= args.phase < 1.0):
        raise InputError(f"--phase: expected a fraction of the period in [0, 1), got {args.phase}")
    side = args.side if args.side is not None else (1 if args.phase is not None else None)
    plot_dir = _plot_dir(args.plot)
    res = solve_halo_transfer(HaloTransferProblem(orbit=args.orbit, n_candidates=args.candidates, model=args.model, phase=args.phase,
                                                  side=side, search=args.search))
    if args.history:
        with open(args.history, "w") as fh:
            json.dump(res.history_dict(), fh)
    out = res.summary()
    from ..plot.tmin import plot_halo

    if args.json:
        _write_plots(plot_halo, res, plot_dir, out)
        print(json.dumps(out))
        return 0 if out["converged"] else 1
    print(f"{args.orbit}: period {out['period_days']:.4f} d, Jacobi {out['jacobi_kms2']:.7f} km^2/s^2, "
          f"largest |Floquet multiplier| {out['floquet_max']:.4f}")
    print(f"  Tmin leg: {'converged' if out['converged'] else 'NOT converged'} ({res.message})")
    if out["converged"]:
        print(f"  thrust         {out['thrust_N']:.5f} N (m0 {out['m0_kg']:.1f} kg)")
        print(f"  mass ratio     {out['mu_k']:.5f}")
        print(f"  thrust phase   {out['thrust_days']:.3f} d, coast {out['coast_days']:.1f} d, total {out['total_days']:.3f} d")
        print(f"  revolutions    {out['revs']:.5f}")
        print(f"  entry          phase {out['entry_phase']:.4f} side {out['entry_side']:+d} ({out['entry_kind']} direction, "
              f"{out['manifold_model']} coast), "
              f"initial node {out['raan0_deg']:.3f} deg")
    _write_plots(plot_halo, res, plot_dir)
    return 0 if out["converged"] else 1
