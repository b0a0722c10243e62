"""Wall time of the seed's lunar Tmin example and where it goes.

    python benchmarks/bench_tmin.py [--thrust 0.2] [--target circular|elliptic] [--profile]

Prints: compile/warm-up time, the per-RHS and per-integration cost of the compiled kernels, the time of
each stage (geocentric / selenocentric: OM, Tmin, fixed-thrust), integrations and steps counted, and the
result against the seed's numbers. --profile adds a cProfile listing of the top functions.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import time

import numpy as np

PAPER = {0.2: dict(duration_days=164.587, final_mass_kg=917.113, revs_geocentric=74.09908, revs_selenocentric=20.02767),
         0.3: dict(duration_days=105.882, final_mass_kg=920.159, revs_geocentric=49.30, revs_selenocentric=6.714),
         0.5: dict(duration_days=64.429, final_mass_kg=918.915, revs_geocentric=29.73, revs_selenocentric=3.858),
         0.7: dict(duration_days=46.903, final_mass_kg=917.355, revs_geocentric=21.13, revs_selenocentric=2.774)}


def kernel_costs():
    from kust.tmin import dynamics as D
    from kust.tmin import lunar as LU
    from kust.tmin import solver as S
    from kust.tmin.eml1 import eml1_state

    t0 = time.perf_counter()
    prob = LU.LunarProblem()
    eml = eml1_state()
    leg = LU.geocentric_leg(prob, 2 * np.pi * 70, eml)
    sh = S.Shooter(S.Problem(leg, mode=D.MODE_TMIN))
    y = np.zeros(D.NY, dtype=complex)
    y[:8] = [*sh.sc.x0, leg.L0, 1.0, -3000.0]
    y[8:16] = [1e-3, 1e-4, 1e-4, 1e-4, 1e-4, 1e-6, -1e-6, 0.0]
    y[D.I_THR] = 1e-3
    out = np.zeros(D.NY, dtype=complex)
    D.rhs(y, 0j, 1.0 + 0j, sh.par, sh.sc.eph, out)
    warm = time.perf_counter() - t0
    n = 20000
    t0 = time.perf_counter()
    for _ in range(n):
        D.rhs(y, 0j, 1.0 + 0j, sh.par, sh.sc.eph, out)
    per_rhs = (time.perf_counter() - t0) / n
    return warm, per_rhs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--thrust", type=float, default=0.2)
    ap.add_argument("--target", default="circular", choices=("circular", "elliptic"))
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args(argv)
    from numba import get_num_threads

    print(f"cores: {os.cpu_count()}, numba threads: {get_num_threads()}")
    warm, per_rhs = kernel_costs()
    print(f"import + compile/cache load: {warm:.2f} s; one right-hand side (Python call overhead included): {per_rhs * 1e6:.2f} us")

    from kust.tmin.lunar import LunarProblem, solve_lunar

    marks = []
    t_start = time.perf_counter()

    def log(msg):
        marks.append((time.perf_counter() - t_start, msg))
        print(f"  [{marks[-1][0]:8.1f} s] {msg}", flush=True)

    prof = cProfile.Profile() if args.profile else None
    if prof:
        prof.enable()
    res = solve_lunar(LunarProblem(thrust_n=args.thrust, target=args.target), log=log)
    if prof:
        prof.disable()
    wall = time.perf_counter() - t_start
    s = res.summary()
    print(f"wall time of the example: {wall:.1f} s ({res.message})")
    for name, leg in (("geocentric", res.geocentric), ("selenocentric", res.selenocentric)):
        if leg is not None:
            print(f"  {name}: {leg.n_integrations} integrations of the last stage's shooter, {leg.n_integration_steps} steps (column 0), "
                  f"{leg.n_newton} Newton iterations in its last stage")
    stages = {}
    for h in res.history:
        stages[h.stage] = stages.get(h.stage, 0) + 1
    print("  recorded steps per stage: " + ", ".join(f"{k}: {v}" for k, v in stages.items()))
    ref = PAPER.get(args.thrust) if args.target == "circular" or args.thrust != 0.2 else None
    for k, v in s.items():
        extra = ""
        if ref and k in ref and isinstance(v, float):
            extra = f"   paper {ref[k]}  diff {v - ref[k]:+.4f} ({(v - ref[k]) / ref[k] * 100:+.3f} %)"
        print(f"  {k:20s} {v}{extra}")
    if prof:
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(12)
        print(buf.getvalue())
    return 0 if res.success else 1


if __name__ == "__main__":
    raise SystemExit(main())
