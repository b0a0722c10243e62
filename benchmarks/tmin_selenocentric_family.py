"""Where the selenocentric Tmin family stops on its way to EML1 (the open point of issue 4).

    python benchmarks/tmin_selenocentric_family.py [--thrust 0.7] [--target circular|elliptic]
        [--gamma0 0.13] [--revs0 6] [--steps 60]

The selenocentric leg is solved from a start inside the Moon's well, at -gamma0 r_M moving with
-gamma0 v_M on the Moon-Earth line (full perturbations): OM -> Tmin at --revs0 revolutions, then the
range at which T_min equals --thrust. That fixed-thrust solution is continued by pseudo-arclength in
gamma towards gamma1 (EML1, 0.15093; ``Shooter(param="start")`` with ``lunar.selenocentric_start``).
Prints the path (gamma, revolutions) and the largest gamma reached: the fold.

Measured (kust.tmin.lunar's docstring has the whole list), largest gamma reached: 0.2 N 0.144703
(--revs0 17 --steps 140), 0.5 N 0.142966 (--revs0 8), 0.7 N 0.143396 (circular) and 0.143081
(elliptic, --revs0 3).
"""

from __future__ import annotations

import argparse
import math
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--thrust", type=float, default=0.7)
    ap.add_argument("--target", default="circular", choices=("circular", "elliptic"))
    ap.add_argument("--gamma0", type=float, default=0.13)
    ap.add_argument("--revs0", type=float, default=6.0)
    ap.add_argument("--mass", type=float, default=930.0, help="mass at the start of the leg, kg")
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args(argv)

    import numpy as np

    from kust.tmin import dynamics as D
    from kust.tmin import lunar as LU
    from kust.tmin import solver as S
    from kust.tmin.eml1 import eml1_state

    t0 = time.perf_counter()
    prob = LU.LunarProblem(thrust_n=args.thrust, target=args.target)
    eml = eml1_state(prob.epoch_utc, prob.time_scale)
    leg = LU.selenocentric_leg(prob, 2 * math.pi * args.revs0, args.mass, eml, gamma=args.gamma0)
    r0 = S.solve_tmin(leg, rtol=1e-10)
    print(f"gamma0 = {args.gamma0}: T_min({args.revs0} rev) = {r0.thrust_n:.6f} N [{r0.message}] ({time.perf_counter() - t0:.1f} s)")
    if not r0.success:
        return 1
    r1 = S.solve_range_for_thrust(leg, args.thrust, r0.z, anchor="initial", rtol=1e-10)
    print(f"range for {args.thrust} N: {r1.revs:.5f} rev [{r1.message}] ({time.perf_counter() - t0:.1f} s)")
    if not r1.success:
        return 1
    fac = 1e-3  # the continuation parameter is gamma / fac, so that its steps weigh like the unknowns'
    sh = S.Shooter(S.Problem(leg, mode=D.MODE_TMIN, fixed_thrust_n=args.thrust, anchor="initial", rtol=1e-10, atol=1e-10),
                   param="start", start_of=lambda u: LU.selenocentric_start(eml, np.asarray(u) * fac))
    z = np.array(r1.z)
    z[7] = r1.dL
    hist = []
    z2, u_end, ok, n, msg = S.arclength(sh, z, args.gamma0 / fac, eml.gamma / fac, history=hist, max_steps=args.steps, ds0=0.05, ds_max=1.0)
    path = [(h.tau * fac, h.unknowns[7] / (2 * math.pi)) for h in hist if h.residual_max < 1e-7]
    for g, rv in path[:: max(1, len(path) // 25)]:
        print(f"  gamma {g:.6f}  {rv:.5f} rev")
    g_max = max(g for g, _ in path)
    print(f"{'reached EML1' if ok else 'did not reach EML1'} ({msg}); largest gamma {g_max:.6f} of {eml.gamma:.6f}; "
          f"{n} steps, {sh.n_integrations} integrations, {time.perf_counter() - t0:.1f} s")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
