"""Release of the arrival epoch of a Tmin leg: from a solution with both epochs fixed to the free-arrival
point (p_t(Kf) = 0), or to the knee of T_min(t_f) where that has no root first.

Used for the selenocentric leg of the lunar example (``lunar.solve_selenocentric_timed``), where the
free-arrival problem itself folds on every continuation path from EML1.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .. import shooting as SH
from . import dynamics as D
from .problem import LegSpec, Problem, Shooter
from .solve import RTOL_PATH, TOL_PATH, _newton


def release_arrival_time(leg: LegSpec, z, sp=1.0, rtol=1e-11, history=None, tol=TOL_PATH, step_frac=0.01, max_step_frac=0.05,
                         min_step_frac=1e-5, max_steps=120, nearest=False, knee_sign=None):
    """Free the arrival epoch of a Tmin solution z of ``leg`` (time_mode "fixed", angular range fixed).

    The free-arrival condition is p_t(Kf) = 0, i.e. dT_min/dt_f = 0. The family of fixed-epoch
    solutions is followed in t_f (tangent predictor dz/dt_f = -J^-1 df/dt_f by complex step, Newton
    corrector, step adapted) in the direction in which T_min decreases (-sign p_t(Kf)) until
    - p_t(Kf) changes sign: the root by secant, then Newton on the free-arrival problem -> kind "free";
    - |p_t(Kf)| has a local minimum first (T_min(t_f) has an inflection where it almost stops falling,
      and falls faster again beyond it): the vertex of the parabola through the last three points, and
      the fixed-epoch solution there -> kind "knee".
    With ``nearest`` the march goes instead towards the nearest local minimum of |p_t(Kf)| (both sides
    probed first; used to follow a knee already found when the range changes). With ``knee_sign`` (+1 or
    -1) sign changes of p_t(Kf) are not stopping points and the knee is the local minimum of
    knee_sign * p_t(Kf): the same inflection of T_min(t_f), followed where p_t crosses zero near it.
    Returns (z, tf_s, kind, pt, message, n_steps); kind is None when the march fails. z solves the
    free-arrival leg for "free" and the fixed-epoch leg at tf_s otherwise; pt is p_t(Kf) there (scaled)."""
    if leg.time_mode != "fixed":
        raise ValueError(f"release_arrival_time: the leg must have time_mode 'fixed', got {leg.time_mode!r}")
    hist = history if history is not None else []
    rp = max(rtol, RTOL_PATH)
    sh = Shooter(Problem(leg, mode=D.MODE_TMIN, rtol=rp, atol=rp), param="tf", sp_fixed=sp)
    sc = sh.sc
    tf = sc.tf
    dur = abs(sc.tf - sc.t0)
    z = np.array(z, dtype=float).copy()
    p0 = sh.final_state(z, tf)[D.I_PT]
    pts = [(tf, p0, z.copy())]
    direction = -1.0 if p0 > 0 else 1.0
    sgn = (1.0 if p0 >= 0 else -1.0) if knee_sign is None else float(knee_sign)
    stop_at_roots = knee_sign is None

    def key(p):
        """What the knee minimises: |p_t| while p_t keeps its sign, knee_sign * p_t otherwise."""
        return sgn * p
    h, hmax, hmin = step_frac * dur, max_step_frac * dur, min_step_frac * dur
    n = 0
    kind = None

    def tangent(z, tf):
        """dz/dt_f of the fixed-epoch family at (z, tf), or None where the Jacobian is singular."""
        _, J, ftf = sh.jacobian(z, tf, with_tau=True, dsp=1.0)
        try:
            return SH.factorize(J)(-ftf)
        except np.linalg.LinAlgError:
            return None

    def step(z, tf, direction, h, dz=None):
        """One predictor-corrector step of the fixed-epoch family; (z, tf, h used, newton iterations) or None."""
        dz = tangent(z, tf) if dz is None else dz
        if dz is None:
            return None
        while h >= hmin:
            tn = tf + direction * h
            r = _newton(sh, z + direction * h * dz, tn, tol=tol, max_iter=12, stage="arrival time", history=hist)
            if r.success:
                return r.x, tn, h, r.nit
            h *= 0.5
        return None

    if nearest:
        # start at the nearest local minimum of |p_t|: probe both sides first
        side = []
        dz0 = tangent(z, tf)
        for d in (-1.0, 1.0):
            r = step(z, tf, d, h, dz0) if dz0 is not None else None
            if r is None:
                return z, tf * sc.tu, None, p0, f"arrival-time continuation stalled at t_f = {tf * sc.tu:.6g} s", n
            side.append((r[1], sh.final_state(r[0], r[1])[D.I_PT], r[0]))
        n += 2
        if stop_at_roots and any(p * p0 <= 0 for _, p, _ in side):
            b = side[0] if side[0][1] * p0 <= 0 else side[1]
            pts = sorted([pts[0], b], key=lambda q: q[0] * (1 if b[0] > tf else -1))
            kind = "free"
        elif key(side[0][1]) >= key(p0) and key(side[1][1]) >= key(p0):
            pts = [side[0], pts[0], side[1]]
            kind = "knee"
        else:
            direction = -1.0 if key(side[0][1]) < key(side[1][1]) else 1.0
            pts.append(side[0] if direction < 0 else side[1])
            tf, z = pts[-1][0], pts[-1][2]
    while kind is None and n < max_steps:
        n += 1
        r = step(z, tf, direction, h)
        if r is None:
            return z, tf * sc.tu, None, pts[-1][1], f"arrival-time continuation stalled at t_f = {tf * sc.tu:.6g} s", n
        z, tf, h, it = r
        pts.append((tf, sh.final_state(z, tf)[D.I_PT], z.copy()))
        if it <= 3:
            h = min(1.5 * h, hmax)
        p1, p2 = pts[-2][1], pts[-1][1]
        if stop_at_roots and p1 * p2 <= 0:
            kind = "free"
        elif len(pts) >= 3 and key(p2) > key(p1) and key(pts[-3][1]) > key(p1):
            kind = "knee"
    if kind is None:
        return z, tf * sc.tu, None, pts[-1][1], f"no free-arrival point in {max_steps} steps", n
    if kind == "free":
        (t1, p1, z1), (t2, p2, z2) = pts[-2], pts[-1]
        w = p1 / (p1 - p2)
        zf = (1 - w) * z1 + w * z2
        fine = Shooter(Problem(replace(leg, time_mode="free_tf", tf_s=0.0), mode=D.MODE_TMIN, rtol=rtol, atol=rtol), sp_fixed=sp)
        r = _newton(fine, zf, sp, tol=1e-10, stage="arrival time/free", history=hist)
        zf = r.x
        if not r.success:
            return z, tf * sc.tu, None, p2, f"free-arrival Newton failed (|f| = {r.residual_norm:.3g})", n
        yf = fine.final_state(zf, sp)
        return zf, float(yf[D.I_T] * sc.tu), "free", float(yf[D.I_PT]), "converged", n
    (ta, pa, _), (tb, pb, zb), (tc, pc, _) = pts[-3], pts[-2], pts[-1]
    # vertex of the parabola through (t, p_t) at the three points
    den = (ta - tb) * (ta - tc) * (tb - tc)
    A = (tc * (pb - pa) + tb * (pa - pc) + ta * (pc - pb)) / den
    B = (tc**2 * (pa - pb) + tb**2 * (pc - pa) + ta**2 * (pb - pc)) / den
    tk = -B / (2 * A) if A != 0 else tb
    tk = min(max(tk, min(ta, tc)), max(ta, tc))
    fine = Shooter(Problem(leg, mode=D.MODE_TMIN, rtol=rtol, atol=rtol), param="tf", sp_fixed=sp)
    _, J, ftf = fine.jacobian(zb, tb, with_tau=True, dsp=1.0)
    r = _newton(fine, zb - (tk - tb) * SH.factorize(J)(ftf), tk, tol=1e-10, stage="arrival time/knee", history=hist)
    zk = r.x
    if not r.success:
        return zb, tb * sc.tu, None, pb, f"Newton at the knee failed (|f| = {r.residual_norm:.3g})", n
    return zk, tk * sc.tu, "knee", float(fine.final_state(zk, tk)[D.I_PT]), "converged", n
