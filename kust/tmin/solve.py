"""The leg solves: OM, the OM -> Tmin continuation, families of legs, and the outer problem.

- ``solve_om``: the energy-optimal (OM) problem by the residual homotopy from the ballistic arc, then
  continuation in the scale of the perturbations;
- ``solve_tmin``: T_min at a fixed angular range from the OM solution (``tmin_guess_from_om``) by the
  residual homotopy (Ivanyukhin, Petukhov & Sung 2022: OM first, then the minimum-thrust problem);
- ``continue_family``: natural-parameter continuation along a family of legs;
- ``solve_range_for_thrust`` / ``solve_fixed_thrust``: the outer problem, the angular range at which
  T_min equals a given thrust (their eq. (14)).
Newton and continuation are those of ``kust.shooting`` on a ``problem.Shooter``; every step is recorded
(``Step``, Newton steps at tau = 1) and returned in the ``LegResult``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .. import shooting as SH
from ..shooting import Step
from . import dynamics as D
from .problem import HSTEP, LegSpec, Problem, Shooter


def _newton(sh, z, sp, **kw):
    """``kust.shooting.newton`` with its steps recorded at tau = 1, as every Newton step of a leg is (the
    end of a homotopy)."""
    return SH.newton(sh, z, sp, record_as=1.0, **kw)


def om_costate_profile(shooter: Shooter, z, sp=1.0):
    """Along the OM solution: (K, t, |a|) in scaled units (a = k2 |A|, the optimal OM acceleration)."""
    s, Y, Kf = shooter.trajectory(z, sp)
    K = s * Kf
    p, ex, ey, ix, iy, lk = (Y[:, j] for j in range(6))
    L = K + lk
    cl, sl = np.cos(L), np.sin(L)
    q = 1 + ex * cl + ey * sl
    s2 = 1 + ix**2 + iy**2
    xi = ix * sl - iy * cl
    pp, pex, pey, pix, piy, plk = (Y[:, 8 + j] for j in range(6))
    At = 2 * p * pp + ((q + 1) * cl + ex) * pex + ((q + 1) * sl + ey) * pey
    Ar = q * (sl * pex - cl * pey)
    An = xi * (-ey * pex + ex * pey + plk) + 0.5 * s2 * (cl * pix + sl * piy)
    k2 = np.sqrt(p) / q
    return K, Y[:, D.I_T], k2 * np.sqrt(Ar**2 + At**2 + An**2)


def tmin_guess_from_om(shooter_om: Shooter, z_om, shooter_tmin: Shooter | None = None, history=None, sp=1.0):
    """Initial Tmin unknowns from an OM solution (the costate mapping of the OM -> Tmin continuation; the fit of the scalars is ours).

    The costates keep the OM direction, scaled by lambda = Kf/dt (from p_T(Kf) = 0 to first order);
    T0 = m0 * rms OM acceleration, p_m(0) = -T0^2 Kf. If ``shooter_tmin`` is given, the scalars
    (lambda, T, p_m(0), Kf and t(0) when the departure time is free) are then fitted by a small damped
    Newton to the residuals they control most (final p, p_m, p_T, longitude, and the time), so the
    residual homotopy that follows starts close to its end. Returns (z, T0)."""
    K, t, a = om_costate_profile(shooter_om, z_om, sp)
    dt = t[-1] - t[0]
    kf = float(z_om[-1])
    T0 = float(np.sqrt(np.trapezoid(a * a, t) / dt)) if dt > 0 else 0.0
    lam = kf / dt
    free_t0 = shooter_om.prob.leg.time_mode == "free_t0"
    z = np.zeros(10)
    z[0:6] = lam * np.asarray(z_om[0:6])
    z[6] = z_om[6] * (1.0 if free_t0 else lam)
    z[7] = T0
    z[8] = 1.0 - T0 * abs(dt) / shooter_om.sc.par[1] if shooter_om.prob.leg.mass_at_end else -T0 * T0 * kf
    z[9] = kf
    if shooter_tmin is None or shooter_tmin.prob.fixed_thrust_n > 0:
        return z, T0
    return _fit_scalars(shooter_tmin, z, free_t0, history, sp=sp), T0


def _fit_scalars(sh: Shooter, z, free_t0, history=None, iters=12, sp=1.0):
    base = z.copy()
    rows = [0, 7, 8, 9] + ([6] if free_t0 else [])
    th = np.array([1.0, z[7], z[8], z[9]] + ([z[6]] if free_t0 else []))

    def build(T):
        Z = np.tile(base.astype(complex), (T.shape[0], 1))
        for k in range(T.shape[0]):
            lam = T[k, 0]
            Z[k, 0:6] = lam * base[0:6]
            if not free_t0:
                Z[k, 6] = lam * base[6]
            Z[k, 7], Z[k, 8], Z[k, 9] = T[k, 1], T[k, 2], T[k, 3]
            if free_t0:
                Z[k, 6] = T[k, 4]
        return Z

    def evaluate(th, jac):
        n = len(th)
        T = np.tile(th.astype(complex), (n + 1 if jac else 1, 1))
        if jac:
            for j in range(n):
                T[1 + j, j] += 1j * HSTEP
        F, _, _, _ = sh.residual_cols(build(T), np.full(T.shape[0], sp, dtype=complex))
        f = F[0].real[rows]
        J = (F[1:, rows].imag / HSTEP).T if jac else None
        return f, J

    f, J = evaluate(th, True)
    nrm = float(np.linalg.norm(f))
    if history is not None:
        history.append(Step("tmin/fit", 0.0, 0, nrm, float(np.max(np.abs(f))), 0.0, tuple(build(th[None, :])[0].real)))
    for it in range(1, iters + 1):
        if not np.all(np.isfinite(f)):
            break
        try:
            d = SH.factorize(J)(-f)
        except np.linalg.LinAlgError:
            break
        lam = 1.0
        ok = False
        for _ in range(10):
            tt = th + lam * d
            ft, _ = evaluate(tt, False)
            nt = float(np.linalg.norm(ft))
            if np.all(np.isfinite(ft)) and sh.last_status == 0 and nt < nrm:
                ok = True
                break
            lam *= 0.5
        if not ok:
            break
        th, nrm = tt, nt
        if history is not None:
            history.append(Step("tmin/fit", 0.0, it, nrm, float(np.max(np.abs(ft))), lam, tuple(build(th[None, :])[0].real)))
        if nrm < 1e-10:
            break
        f, J = evaluate(th, True)
    return build(th[None, :])[0].real


@dataclass(frozen=True)
class LegResult:
    """Outcome of one leg's Tmin problem (scipy-style: non-convergence is a result, not an exception).

    status: 0 converged, 1 the OM stage failed, 2 the Tmin stage failed, 3 the fixed-thrust stage failed.
    thrust_n: the minimum thrust (or the given one with fixed thrust); revs: the angular range in revolutions;
    t0_s, tf_s: epochs of departure and arrival (s from the leg's reference); final_mass_kg: at arrival
    (for reversed legs, ``LegSpec.mass_at_end``, that is the start of the integration; dL < 0 there).
    z: unknowns in scaled units (see module doc); history: every continuation / Newton step.
    leg, z_leg, sp: the leg as it was finally solved (the range, epochs and start that the continuation,
    release and fixed-thrust stages arrived at), its Tmin unknowns (z with the thrust, scaled, in the T slot
    where the solve had the range there) and the perturbation scale: the plain Tmin problem of ``leg``
    (``Problem(leg)``, ``Shooter(..., param="sp")``) integrated from ``z_leg`` at ``sp`` is the solution
    (``kust.tmin.path.sample_leg``). None / () where the result was built without them.
    """

    status: int
    message: str
    thrust_n: float
    revs: float
    dL: float
    t0_s: float
    tf_s: float
    final_mass_kg: float
    z: tuple
    residual: tuple
    n_integrations: int
    n_integration_steps: int
    n_path_steps: int
    n_newton: int
    history: tuple = field(repr=False, default=())
    leg: LegSpec | None = field(repr=False, compare=False, default=None)
    z_leg: tuple = field(repr=False, compare=False, default=())
    sp: float = field(repr=False, compare=False, default=1.0)

    @property
    def success(self) -> bool:
        return self.status == 0

    @property
    def duration_s(self) -> float:
        return self.tf_s - self.t0_s


def _count_newton(hist):
    return sum(1 for h in hist if h.iteration > 0)


def _leg_result(shooter: Shooter, z, status, message, hist, n_path, sp=1.0):
    prob = shooter.prob
    sc = shooter.sc
    F, Yf, _, _ = shooter.residual_cols(np.asarray(z, dtype=complex)[None, :], np.array([complex(sp)]))
    Y0, Kf, L0, Lf = shooter._initial(np.asarray(z, dtype=complex)[None, :], np.array([complex(sp)]) if shooter.param == "range" else None)
    if shooter.param == "thrust":
        Y0[:, D.I_THR] = sp
    y0, yf = Y0[0].real, Yf[0].real
    dL = float((Lf - L0)[0].real)
    T = y0[D.I_THR] * sc.fu_n if prob.mode == D.MODE_TMIN else float("nan")
    solved, z_leg, scale = solved_leg(shooter, z, sp, L0[0].real, Lf[0].real, y0)
    return LegResult(
        status=status, message=message, thrust_n=float(T), revs=dL / (2 * math.pi), dL=dL,
        t0_s=float(min(y0[D.I_T], yf[D.I_T]) * sc.tu), tf_s=float(max(y0[D.I_T], yf[D.I_T]) * sc.tu),
        final_mass_kg=float((y0 if prob.leg.mass_at_end else yf)[D.I_M] * prob.leg.m0_kg) if prob.mode == D.MODE_TMIN else float("nan"),
        z=tuple(float(v) for v in z), residual=tuple(float(v) for v in F[0].real),
        n_integrations=shooter.n_integrations, n_integration_steps=shooter.n_steps, n_path_steps=n_path,
        n_newton=_count_newton(hist), history=tuple(hist), leg=solved, z_leg=z_leg, sp=scale,
    )


def solved_leg(shooter: Shooter, z, sp, L0, Lf, y0):
    """(LegSpec, Tmin unknowns, perturbation scale) of the plain Tmin problem equal to ``shooter``'s at
    (z, sp): its continuation parameter put into the leg (the range about the anchor, the given thrust in the
    T slot, the arrival epoch, the start orbit), the longitudes L0, Lf and the initial state y0 (real,
    scaled) being those ``shooter`` integrates from."""
    prob, sc = shooter.prob, shooter.sc
    leg = replace(prob.leg, L0=float(L0), Lf=float(Lf))
    zl = [float(v) for v in np.real(z)]
    scale = float(np.real(sp))
    if shooter.param != "sp":
        scale = float(shooter.sp_fixed)
    if shooter.param == "tf":
        leg = replace(leg, tf_s=float(np.real(sp)) * sc.tu)
    elif shooter.param == "start":
        leg = replace(leg, x0=(float(y0[0]) * sc.du, *(float(v) for v in y0[1:5])), du_km=sc.du)
    if prob.mode == D.MODE_TMIN and (prob.fixed_thrust_n > 0 or shooter.param == "thrust"):
        zl[7] = float(y0[D.I_THR])
    return leg, tuple(zl), scale


OM_GUESS_TOL = 1e-6
"""Largest OM residual (max norm, scaled) accepted as the start of the Tmin homotopy when the OM polish
stops short of its tolerance."""
RTOL_PATH = 1e-9
"""Integration tolerance of the intermediate stages (continuation paths, range marching); the final
Newton polish of every stage runs at the problem's own (tighter) tolerance."""
TOL_PATH = 1e-7
THRUST_TOL_PATH_N = 1e-7


def _shooters(leg, mode, rtol, max_steps, anchor="final", param="sp", sp_fixed=1.0):
    """(coarse, fine) shooters of one problem: path tolerance and the leg's own tolerance."""
    rp = max(rtol, RTOL_PATH)
    return tuple(Shooter(Problem(leg, mode=mode, rtol=r, atol=r, max_steps=max_steps, anchor=anchor), param=param, sp_fixed=sp_fixed)
                 for r in (rp, rtol))


def solve_om(leg: LegSpec, sp=1.0, history=None, rtol=1e-11, max_steps=400000):
    """Energy-optimal (OM) solution of a leg: residual homotopy from the ballistic arc z = 0 with the
    perturbations off, then (if sp > 0) continuation of the perturbation scale 0 -> sp.
    Returns (shooter, z, converged, message, n_path_steps)."""
    hist = history if history is not None else []
    co, sh = _shooters(leg, D.MODE_OM, rtol, max_steps)
    z0 = np.zeros(8)
    z0[-1] = leg.Lf - leg.L0
    if leg.time_mode == "free_t0":
        # start the ballistic arc so that its time residual is small: t(Kf) - t(0) of the unthrusted orbit
        f0 = co.residual(z0, 0.0)
        z0[6] = -f0[6]
    r = SH.continuation(co, z0, 0.0, 0.0, stage="om", history=hist, polish=sh if sp == 0.0 else None, tol=1e-10 if sp == 0.0 else TOL_PATH)
    z, conv, n, msg = r.x, r.success, r.n_steps, r.message
    if conv and sp != 0.0:
        r = SH.continuation(co, z, 0.0, sp, stage="om/perturbations", history=hist, polish=sh)
        z, conv, msg = r.x, r.success, r.message
        n += r.n_steps
    sh.n_integrations += co.n_integrations
    return sh, z, conv, msg, n


def solve_tmin(leg: LegSpec, sp=1.0, rtol=1e-11, max_steps=400000, om=None) -> LegResult:
    """T_min of a leg with fixed angular range: OM first (``solve_om``, or ``om`` = (z_om, history) of an
    OM solution of this leg found otherwise), then the Tmin problem by the residual homotopy from the
    OM-based guess (``tmin_guess_from_om``)."""
    hist = []
    if om is None:
        sh_om, z_om, conv, msg, n = solve_om(leg, sp, history=hist, rtol=rtol, max_steps=max_steps)
    else:
        z_om, h_om = om
        hist += list(h_om)
        sh_om = Shooter(Problem(leg, mode=D.MODE_OM, rtol=rtol, atol=rtol, max_steps=max_steps))
        conv, msg, n = True, "given", 0
    co, sh = _shooters(leg, D.MODE_TMIN, rtol, max_steps)
    if not conv and np.all(np.isfinite(z_om)):
        # the OM solution only seeds the Tmin homotopy: a polish stopped by the integration noise of a long
        # leg (|f| ~ 1e-8 at 20 revolutions) is good enough for that
        f_om = sh_om.residual(z_om, sp)
        if sh_om.last_status == 0 and np.max(np.abs(f_om)) < OM_GUESS_TOL:
            conv = True
            hist.append(Step("om/accepted as guess", 1.0, 0, float(np.linalg.norm(f_om)), float(np.max(np.abs(f_om))), 0.0, tuple(z_om)))
    if not conv:
        z = np.zeros(10)
        z[-1] = leg.Lf - leg.L0
        z[8] = 1.0 if leg.mass_at_end else 0.0
        return _leg_result(sh, z, 1, "OM stage: " + msg, hist, n, sp)
    zt, _ = tmin_guess_from_om(sh_om, z_om, co, history=hist, sp=sp)
    r = SH.continuation(co, zt, sp, sp, stage="tmin", history=hist, polish=sh)
    sh.n_integrations += co.n_integrations + sh_om.n_integrations
    return _leg_result(sh, r.x, 0 if r.success else 2, ("Tmin: " + r.message), hist, n + r.n_steps, sp)


def continue_family(make_leg, u0, u1, z, mode=D.MODE_OM, sp=1.0, rtol=1e-11, history=None, du0=None, du_min=None,
                    stage="family", tol=TOL_PATH):
    """Natural-parameter continuation of a solution z of ``make_leg(u0)`` to ``make_leg(u1)`` (a family of
    legs, e.g. with a moving initial state): secant predictor, damped Newton corrector at each u, the
    step halved on failure. Returns (z, converged, steps, message)."""
    hist = history if history is not None else []
    du = (u1 - u0) / 8 if du0 is None else du0
    du_min = abs(u1 - u0) * 1e-4 if du_min is None else du_min
    u, z_prev, u_prev = u0, None, None
    n = 0
    while (u1 - u) * np.sign(u1 - u0) > 0:
        n += 1
        step = du if abs(du) < abs(u1 - u) else (u1 - u)
        un = u + step
        zp = z if z_prev is None else z + (z - z_prev) * (step / (u - u_prev))
        co, _ = _shooters(make_leg(un), mode, rtol, 400000)
        co.param, co.sp_fixed = "sp", sp
        r = _newton(co, zp, sp, tol=tol, max_iter=15, stage=f"{stage} u={un:.6g}", history=hist)
        if r.success:
            z_prev, u_prev, z, u = z, u, r.x, un
            if r.nit <= 4:
                du *= 1.5
        else:
            du *= 0.5
            if abs(du) < du_min:
                return z, False, n, f"family continuation stalled at u = {u:.6g}"
    return z, True, n, "converged"


def _range_newton(sh, z, dL, Tt, hist, tol, thrust_tol, hmax, hmin, max_outer):
    """Scalar Newton on T_min(dL) = Tt (see ``solve_range_for_thrust``). Returns (z, dL, ok, message, n)."""
    n = 0
    while n < max_outer:
        n += 1
        f, J, fL = sh.jacobian(z, dL, with_tau=True, dsp=1.0)
        T = z[7]
        hist.append(Step("range", dL, 0, float(np.linalg.norm(f)), float(np.max(np.abs(f))), 0.0, tuple(z)))
        if abs(T - Tt) < thrust_tol:
            return z, dL, True, "converged", n
        try:
            dzdL = SH.factorize(J)(-fL)
        except np.linalg.LinAlgError:
            return z, dL, False, f"singular Jacobian at dL = {dL:.6g}", n
        slope = dzdL[7]
        sgn = 1.0 if dL > 0 else -1.0  # reversed legs have dL < 0: T_min falls as |dL| grows
        step = (Tt - T) / slope if slope * sgn < 0 else sgn * (hmax if T > Tt else -hmax)
        while True:
            st = max(-hmax, min(hmax, step))
            zp = z + st * dzdL
            r = _newton(sh, zp, dL + st, tol=tol, max_iter=12, stage="range/newton", history=hist)
            if r.success:
                z, dL = r.x, dL + st
                if r.nit <= 4:
                    hmax = hmax * 1.5
                break
            hmax *= 0.5
            if hmax < hmin:
                return z, dL, False, f"range continuation stalled at {dL / (2 * math.pi):.5f} rev", n
    return z, dL, False, f"no convergence in {max_outer} range steps", n


def solve_range_for_thrust(leg: LegSpec, thrust_n, z_tmin, anchor="final", sp=1.0, rtol=1e-11, history=None, tol=1e-10,
                           max_step_rev=0.5, min_step_rev=1e-4, thrust_tol_n=1e-9, max_outer=200):
    """The outer problem (Ivanyukhin, Petukhov & Sung 2022, eq. (14)) for one leg: the angular range dL at which T_min(dL) = thrust_n.

    1. continuation of the Tmin solution in dL (Euler tangent predictor, chord corrector) from the
       range of z_tmin to the estimate dL T_min/T* (T_min roughly proportional to 1/dL);
    2. Newton on the scalar equation T_min(dL) = T* with the exact slope dT_min/d(dL) from the tangent
       of the Tmin family, dz/d(dL) = -J^-1 df/d(dL) (complex step on dL); steps limited to
       max_step_rev (halved on failure; marching toward larger ranges where the slope is not negative),
       each a tangent predictor and a Newton corrector of the Tmin problem at the new range;
    1-2 run at the path tolerance, then 2 is repeated at the leg's own tolerance.
    Returns a LegResult (``dL``, ``revs``: the range found)."""
    hist = history if history is not None else []
    co, sh = _shooters(leg, D.MODE_TMIN, rtol, 400000, anchor=anchor, param="range", sp_fixed=sp)
    Tt = float(thrust_n) / sh.sc.fu_n
    dL = leg.Lf - leg.L0
    z = np.array(z_tmin, dtype=float).copy()
    T0 = z[7]
    n = 0
    if abs(T0 - Tt) > 0.01 * Tt:
        dL_est = dL * T0 / Tt
        r = SH.continuation(co, z, dL, dL_est, stage="range/continuation", history=hist, tol=TOL_PATH, dstep0=0.1)
        n = r.n_steps
        if r.success:
            z, dL = r.x, dL_est
    hmax, hmin = 2 * math.pi * max_step_rev, 2 * math.pi * min_step_rev
    z, dL, ok, msg, n2 = _range_newton(co, z, dL, Tt, hist, TOL_PATH, THRUST_TOL_PATH_N / sh.sc.fu_n, hmax, hmin, max_outer)
    n += n2
    if ok:
        z = _newton(sh, z, dL, tol=tol, stage="range/polish", history=hist).x
        z, dL, ok, msg, n3 = _range_newton(sh, z, dL, Tt, hist, tol, thrust_tol_n / sh.sc.fu_n, 2 * math.pi * 0.01, hmin, 20)
        n += n3
    sh.n_integrations += co.n_integrations
    return _leg_result(sh, z, 0 if ok else 3, msg, hist, n, dL)


def solve_fixed_thrust(leg: LegSpec, thrust_n, z_tmin, anchor="final", sp=1.0, rtol=1e-11, history=None, tol=1e-10):
    """The outer problem solved directly with the thrust given and the range unknown (dL in the T slot),
    by continuation in the thrust from T_min(z_tmin) to thrust_n. Works where T_min(dL) is strictly
    monotone along the way; ``solve_range_for_thrust`` is the robust alternative."""
    hist = history if history is not None else []
    prob = Problem(leg, mode=D.MODE_TMIN, fixed_thrust_n=float(thrust_n), anchor=anchor, rtol=rtol, atol=rtol)
    sh = Shooter(prob, param="thrust", sp_fixed=sp)
    T_start = float(z_tmin[7])
    z = np.array(z_tmin, dtype=float).copy()
    z[7] = leg.Lf - leg.L0
    T_end = float(thrust_n) / sh.sc.fu_n
    r = SH.continuation(sh, z, T_start, T_end, stage="fixed-thrust", history=hist, tol=tol, dstep0=0.25)
    return _leg_result(sh, r.x, 0 if r.success else 3, "converged" if r.success else "fixed thrust: " + r.message, hist, r.n_steps, T_end)
