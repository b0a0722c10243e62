"""Cost of the multipoint low-thrust shooting (kust.indirect) against the number of legs.

For greedy impulsive tours of 10, 20 and 45 legs (legs of 30-90 days, the GTOC4 rhythm), at the
energy-optimal solution's neighbourhood: the time of one Jacobian (the complex-step integration of every arc,
and the small start/end maps and the sparse assembly) and of one sparse LU solve, the number of unknowns and
the Jacobian's fill; then the whole eps stage (impulses -> energy-optimal thrust) with its Newton iteration
count. The conversions of the shipped lowthrust (2 asteroids) and bush48 (48) tours end to end are timed too.

    python benchmarks/bench_shooting.py [--legs 10 20 45] [--repeat 3]

Anchor: a compiled complex-step prototype needed 38 s for a 49-leg conversion, continuation included.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--legs", type=int, nargs="+", default=[10, 20, 45])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    from kust.indirect import bvp, guess
    from kust.indirect import dynamics as D
    from kust.indirect.convert import convert_tour
    from kust.shooting import continuation, factorize
    from kust.tour.cli import example_tours
    from kust.tour.greedy import greedy_tour
    from kust.tour.model import read_tour

    rows = []
    # warm the JIT up
    convert_tour(read_tour(example_tours()["lowthrust"]), s_final=1.0)
    for n in args.legs:
        t0 = time.perf_counter()
        tour = greedy_tour(n, np.arange(59000.0, 59100.0, 20.0), leg_tofs_days=tuple(range(30, 91, 10)))
        t_tour = time.perf_counter() - t0
        spec, z, ev = guess.tour_spec(tour)
        prob = bvp.MultipointProblem(spec, bvp.Settings(law=D.LAW_QUADRATIC, eps=0.0, param="eps"))
        t0 = time.perf_counter()
        res = continuation(prob, z, 0.0, 1.0, homotopy=False, tol=1e-9)
        t_eps = time.perf_counter() - t0
        nit = sum(1 for s in res.history if s.iteration > 0)
        zs = res.x
        tj, tl, ti = [], [], []
        for _ in range(args.repeat):
            prob.time_integration = 0.0
            t0 = time.perf_counter()
            f, J, _ = prob.jacobian(zs, 1.0)
            tj.append(time.perf_counter() - t0)
            ti.append(prob.time_integration)
            t0 = time.perf_counter()
            factorize(J)(-f)
            tl.append(time.perf_counter() - t0)
        row = {"legs": n, "unknowns": int(J.shape[0]), "arcs": len(prob.layout.nodes), "nnz": int(J.nnz),
               "fill": J.nnz / J.shape[0] ** 2, "jacobian_s": min(tj), "integration_s": min(ti),
               "linear_algebra_s": min(tl), "eps_stage_s": t_eps, "eps_newton_iterations": nit,
               "eps_success": bool(res.success), "impulsive_dv_kms": ev.total_dv_kms, "tour_build_s": t_tour}
        rows.append(row)
        if not args.json:
            print(f"{n:3d} legs: {row['unknowns']:4d} unknowns ({row['arcs']} arcs, fill {row['fill']:.3f}); one Jacobian "
                  f"{1e3 * row['jacobian_s']:.1f} ms (integration {1e3 * row['integration_s']:.1f} ms), sparse LU solve "
                  f"{1e3 * row['linear_algebra_s']:.2f} ms; eps stage {row['eps_stage_s']:.2f} s, {nit} Newton iterations"
                  f"{'' if res.success else ' (FAILED: ' + res.message + ')'}", flush=True)
    ends = {}
    for name in ("lowthrust", "bush48"):
        t0 = time.perf_counter()
        conv = convert_tour(read_tour(example_tours()[name]))
        ends[name] = {"wall_s": time.perf_counter() - t0, "integration_s": conv.integration_s, "newton_iterations": conv.nit,
                      "K_before": conv.K_before, "K": conv.K, "final_mass_kg": conv.final_mass_kg,
                      "impulsive_mass_kg": conv.impulsive_mass_kg, "dropped": [d.body for d in conv.dropped],
                      "stages": [(s.name, s.success, s.n_steps, s.nit, round(s.wall_s, 3)) for s in conv.stages]}
    if args.json:
        print(json.dumps({"scaling": rows, "conversions": ends}, indent=2))
    else:
        for name, e in ends.items():
            print(f"{name}: K {e['K_before']} -> {e['K']} ({e['final_mass_kg']:.3f} kg; impulsive {e['impulsive_mass_kg']:.3f} kg), "
                  f"{e['wall_s']:.2f} s ({e['integration_s']:.2f} s integrating), {e['newton_iterations']} Newton iterations, "
                  f"dropped {e['dropped'] or 'none'}")


if __name__ == "__main__":
    main()
