"""Boundary-value problems of one leg (OM and Tmin), Newton and the continuation method.

A leg (``LegSpec``) goes from a fixed osculating orbit x0 = (p, e_x, e_y, i_x, i_y) at true longitude
L0 to a target orbit xf at Lf = L0 + dL, about one central body, with the time condition of the seed:
- ``free_t0``: departure time free (p_t(0) = 0), arrival time fixed (geocentric leg, seed eq. (11)-(12));
- ``free_tf``: departure time fixed, arrival free (p_t(Kf) = 0; selenocentric leg);
- ``fixed``: both epochs fixed (p_t(0) unknown; the heliocentric feasibility leg).

Unknowns z and residuals f (reference/tmin.md section 4.4), in the leg's scaled units:
    OM:   z = [p_x(0) (5), p_LK(0), tvar, Kf]               f = [x(Kf) - xf (5), p_LK(0) + H(0), ftime, L_K(Kf) + Kf - Lf]
    Tmin: z = [p_x(0) (5), p_LK(0), tvar, T, p_m(0), Kf]    f = [...same 7..., p_m(Kf), p_T(Kf), L_K(Kf) + Kf - Lf]
tvar is t(0) for free_t0 and p_t(0) otherwise; ftime is t(Kf) - tf for free_t0/fixed and p_t(Kf) for free_tf.
With ``fixed_thrust`` (the outer problem, seed eq. (14)), the T slot holds the angular range dL instead
and T is the given one.

The Jacobian df/dz (and df/dtau of the homotopy) is obtained by complex step through the whole
integration (the outer derivative of CDNAD), all columns integrated in parallel (``dynamics.shoot_batch``).
Continuation (reference/tmin.md 1.2): F(z, tau) = f(z, tau) - (1 - tau) f(z0, 0), followed along tau in
[0, 1] by Euler predictor dz/dtau = -J^-1 (df/dtau + f(z0, 0)) and Newton corrector steps, the step in
tau halved on failure and grown on easy success; tau may also scale the perturbations.

Everything here is a pure function of its inputs; results are frozen dataclasses that carry every
continuation and Newton step (``Step``) so a shooting node can publish them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import dynamics as D

TIME_MODES = ("free_t0", "free_tf", "fixed")
HSTEP = 1e-30


@dataclass(frozen=True)
class Step:
    """One recorded step: stage name, homotopy parameter, Newton iteration, residual norms, step length, unknowns."""

    stage: str
    tau: float
    iteration: int
    residual_norm: float
    residual_max: float
    step: float
    unknowns: tuple

    def as_dict(self):
        return {"stage": self.stage, "tau": self.tau, "iteration": self.iteration, "residual_norm": self.residual_norm,
                "residual_max": self.residual_max, "step": self.step, "unknowns": list(self.unknowns)}


@dataclass(frozen=True)
class LegSpec:
    """One leg in physical units (km, km/s, s, kg, N, rad). Epochs are seconds from ``epoch_ref``.

    x0, xf: (p km, e_x, e_y, i_x, i_y); L0, Lf: true longitudes (Lf - L0 is the angular range, full
    revolutions included); t0_s / tf_s: the fixed epoch(s) of the time mode; perturbation tables
    (``eph_km``: (nb, n, 6) km, km/s relative to the central body on the uniform grid ``eph_t0_s`` +
    k ``eph_h_s``) with the bodies' mu in ``eph_mu``; j2r2_km2 = J2 R^2 of the central body.
    """

    mu: float
    x0: tuple
    xf: tuple
    L0: float
    Lf: float
    m0_kg: float
    c_kms: float
    time_mode: str
    t0_s: float = 0.0
    tf_s: float = 0.0
    du_km: float = 0.0
    eph_km: np.ndarray | None = field(default=None, compare=False, repr=False)
    eph_t0_s: float = 0.0
    eph_h_s: float = 1.0
    eph_mu: tuple = ()
    j2r2_km2: float = 0.0
    name: str = "leg"
    mass_at_end: bool = False
    """Reversed legs (integrated from the arrival end, Lf < L0): the mass is known at the end of the
    integration (m(Kf) = m0_kg) and unknown at its start, where p_m = 0; the Tmin unknown in the p_m(0)
    slot is then m(0)/m0 and the residual in the p_m(Kf) slot is m(Kf)/m0 - 1."""

    def __post_init__(self):
        if self.time_mode not in TIME_MODES:
            raise ValueError(f"time_mode: expected one of {TIME_MODES}, got {self.time_mode!r}")


class Scaled:
    """Scaled-unit view of a leg: mu = 1, DU, TU = sqrt(DU^3/mu), mass unit m0, force unit m0 DU/TU^2 (kg km/s^2)."""

    def __init__(self, leg: LegSpec):
        self.leg = leg
        self.du = leg.du_km if leg.du_km > 0 else leg.x0[0]
        self.tu = math.sqrt(self.du**3 / leg.mu)
        self.vu = self.du / self.tu
        self.fu_n = leg.m0_kg * self.du / self.tu**2 * 1000.0  # newtons
        self.x0 = np.array([leg.x0[0] / self.du, *leg.x0[1:]], dtype=complex)
        self.xf = np.array([leg.xf[0] / self.du, *leg.xf[1:]], dtype=complex)
        self.t0 = leg.t0_s / self.tu
        self.tf = leg.tf_s / self.tu
        nb = len(leg.eph_mu)
        if nb:
            e = np.array(leg.eph_km, dtype=float)
            e[:, :, :3] /= self.du
            e[:, :, 3:] /= self.vu
            self.eph = np.ascontiguousarray(e)
        else:
            self.eph = np.zeros((1, 2, 6))
        par = [1.0, leg.c_kms / self.vu, 0.0, leg.j2r2_km2 / self.du**2, leg.eph_t0_s / self.tu, leg.eph_h_s / self.tu, nb]
        par += [m / leg.mu for m in leg.eph_mu]
        self.par = np.array(par, dtype=float)

    def params(self, mode):
        p = self.par.copy()
        p[2] = float(mode)
        return p


@dataclass(frozen=True)
class Problem:
    """A leg posed as OM or Tmin, optionally with fixed thrust (angular range unknown instead)."""

    leg: LegSpec
    mode: int = D.MODE_TMIN
    fixed_thrust_n: float = 0.0
    anchor: str = "final"  # with fixed thrust: which longitude stays fixed ("final": L0 = Lf - dL; "initial": Lf = L0 + dL)
    rtol: float = 1e-11
    atol: float = 1e-11
    max_steps: int = 400000

    @property
    def nz(self):
        return 10 if self.mode == D.MODE_TMIN else 8


class Shooter:
    """Evaluates residuals and complex-step Jacobians of a Problem (keeps the scaled model)."""

    def __init__(self, prob: Problem, param: str = "sp", sp_fixed: float = 1.0, start_of=None):
        """param: what the continuation parameter of ``residual``/``jacobian`` is: "sp", the perturbation
        scale; "thrust", the given thrust (scaled) of a fixed-thrust problem; "range", the angular
        range dL of a Tmin problem (about ``prob.anchor``); "tf", the arrival epoch (scaled) of a leg
        with both epochs fixed; or "start", a parameter u of the initial
        orbit, ``start_of(u)`` giving its (p km, e_x, e_y, i_x, i_y) as a (5, n) array for a complex
        array u (analytic in u, for the complex-step derivative). For all but "sp" the perturbation
        scale is sp_fixed."""
        if param not in ("sp", "thrust", "range", "start", "tf"):
            raise ValueError(f"param: expected 'sp', 'thrust', 'range', 'start' or 'tf', got {param!r}")
        if param == "tf" and prob.leg.time_mode != "fixed":
            raise ValueError(f"param 'tf' needs a leg with time_mode 'fixed', got {prob.leg.time_mode!r}")
        if (param == "start") != (start_of is not None):
            raise ValueError("start_of: needed exactly when param is 'start'")
        self.prob = prob
        self.param = param
        self.sp_fixed = sp_fixed
        self.start_of = start_of
        self.sc = Scaled(prob.leg)
        self.par = self.sc.params(prob.mode)
        self.n_integrations = 0
        self.n_steps = 0
        self.last_status = 0

    # --- layout ---------------------------------------------------------------------------------
    def _initial(self, Z, dL=None):
        """Initial states (ncol, 18), Kf (ncol,), and the longitudes (L0, Lf) per column (complex).
        dL (ncol,) overrides the leg's angular range (``param == "range"``), about the anchor."""
        prob, sc = self.prob, self.sc
        leg = prob.leg
        ncol = Z.shape[0]
        tmin = prob.mode == D.MODE_TMIN
        Y0 = np.zeros((ncol, D.NY), dtype=complex)
        Y0[:, 0:5] = sc.x0
        Y0[:, D.I_M] = 1.0
        Y0[:, 8:14] = Z[:, 0:6]
        if leg.time_mode == "free_t0":
            Y0[:, D.I_T] = Z[:, 6]
        else:
            Y0[:, D.I_T] = sc.t0
            Y0[:, D.I_PT] = Z[:, 6]
        L0 = np.full(ncol, leg.L0, dtype=complex)
        Lf = np.full(ncol, leg.Lf, dtype=complex)
        if tmin:
            if prob.fixed_thrust_n > 0:
                Y0[:, D.I_THR] = prob.fixed_thrust_n / sc.fu_n
                dL = Z[:, 7]
                if prob.anchor == "final":
                    L0 = Lf - dL
                else:
                    Lf = L0 + dL
            else:
                Y0[:, D.I_THR] = Z[:, 7]
            if leg.mass_at_end:
                Y0[:, D.I_M] = Z[:, 8]
            else:
                Y0[:, D.I_PM] = Z[:, 8]
        if dL is not None:
            if prob.anchor == "final":
                L0 = Lf - dL
            else:
                Lf = L0 + dL
        Y0[:, D.I_LK] = L0
        return Y0, Z[:, -1].copy(), L0, Lf

    def residual_cols(self, Z, sp):
        """Residual vectors for each row of Z (complex) and parameter values sp (ncol,): perturbation
        scales, or thrusts (scaled) when ``param == "thrust"``."""
        prob, sc = self.prob, self.sc
        ncol = Z.shape[0]
        sp = np.asarray(sp, dtype=complex) * np.ones(ncol)
        Y0, Kf, L0, Lf = self._initial(Z, sp if self.param == "range" else None)
        if self.param == "range":
            sp = np.full(ncol, self.sp_fixed, dtype=complex)
        if self.param == "thrust":
            Y0[:, D.I_THR] = sp
            sp = np.full(ncol, self.sp_fixed, dtype=complex)
        if self.param == "start":
            X = np.asarray(self.start_of(sp), dtype=complex)
            Y0[:, 0] = X[0] / sc.du
            Y0[:, 1:5] = X[1:5].T
            sp = np.full(ncol, self.sp_fixed, dtype=complex)
        tf = sc.tf
        if self.param == "tf":
            tf = sp
            sp = np.full(ncol, self.sp_fixed, dtype=complex)
        Yf = np.zeros_like(Y0)
        H0 = np.zeros(ncol, dtype=complex)
        Hf = np.zeros(ncol, dtype=complex)
        info = np.zeros((ncol, 3), dtype=np.int64)
        D.shoot_batch(Y0, Kf, np.asarray(sp, dtype=complex), self.par, sc.eph, prob.rtol, prob.atol, 1e-4, prob.max_steps, Yf, H0, Hf, info)
        self.n_integrations += ncol
        self.n_steps += int(info[0, 0] + info[0, 1])
        self.last_status = int(info[:, 2].max())
        tmin = prob.mode == D.MODE_TMIN
        F = np.zeros((ncol, prob.nz), dtype=complex)
        F[:, 0:5] = Yf[:, 0:5] - sc.xf
        F[:, 5] = Y0[:, D.I_PLK] + H0
        if prob.leg.time_mode == "free_tf":
            F[:, 6] = Yf[:, D.I_PT]
        else:
            F[:, 6] = Yf[:, D.I_T] - tf
        if tmin:
            F[:, 7] = Yf[:, D.I_M] - 1.0 if prob.leg.mass_at_end else Yf[:, D.I_PM]
            F[:, 8] = Yf[:, D.I_PTHR]
        F[:, -1] = Yf[:, D.I_LK] + Kf - Lf
        return F, Yf, H0, Hf

    def residual(self, z, sp=1.0):
        F, _, _, _ = self.residual_cols(np.asarray(z, dtype=complex)[None, :], np.array([sp]))
        return F[0].real

    def jacobian(self, z, sp=1.0, with_tau=False, dsp=0.0):
        """(f, J) at z, and df/dtau = df/dsp * dsp if with_tau (complex step on each unknown and on sp)."""
        n = self.prob.nz
        ncol = n + (1 if with_tau else 0)
        Z = np.tile(np.asarray(z, dtype=complex), (ncol, 1))
        spv = np.full(ncol, sp, dtype=complex)
        for j in range(n):
            Z[j, j] += 1j * HSTEP
        if with_tau:
            spv[n] += 1j * HSTEP
        F, _, _, _ = self.residual_cols(Z, spv)
        f = F[0].real.copy()
        J = (F[:n].imag / HSTEP).T.copy()
        ftau = (F[n].imag / HSTEP) * dsp if with_tau else None
        return f, J, ftau

    def final_state(self, z, sp=1.0):
        """The state and costates at the end of the integration (real, scaled units, ``dynamics`` layout)."""
        _, Yf, _, _ = self.residual_cols(np.asarray(z, dtype=complex)[None, :], np.array([complex(sp)]))
        return Yf[0].real.copy()

    def trajectory(self, z, sp=1.0, max_points=400000):
        """Accepted integration points of the nominal solution: (s, y (n, 18)) real, scaled units."""
        if self.param != "sp":
            raise ValueError("trajectory() needs a shooter whose parameter is the perturbation scale")
        Y0, Kf, L0, Lf = self._initial(np.asarray(z, dtype=complex)[None, :])
        rec = np.zeros((max_points, 1 + D.NY))
        yf, na, nr, st = D.integrate(Y0[0], Kf[0], complex(sp), self.par, self.sc.eph, self.prob.rtol, self.prob.atol, 1e-4,
                                     self.prob.max_steps, True, rec)
        k = min(na + 1, max_points)
        return rec[:k, 0], rec[:k, 1:], Kf[0].real


def _solve(J, rhs):
    """J x = rhs with row and column equilibration (the unknowns and residuals span many decades)."""
    J = np.asarray(J)
    rs = np.max(np.abs(J), axis=1)
    rs[rs == 0] = 1.0
    Jr = J / rs[:, None]
    cs = np.max(np.abs(Jr), axis=0)
    cs[cs == 0] = 1.0
    rhs = np.asarray(rhs)
    x = np.linalg.solve(Jr / cs[None, :], rhs / (rs if rhs.ndim == 1 else rs[:, None]))
    return x / (cs if rhs.ndim == 1 else cs[:, None])


def _inverse(J):
    return _solve(J, np.eye(J.shape[0]))


def _norms(f):
    return float(np.linalg.norm(f)), float(np.max(np.abs(f)))


def newton(shooter: Shooter, z, sp=1.0, tol=1e-10, max_iter=25, stage="newton", history=None, max_step=None, stall_factor=30.0):
    """Damped Newton on f(z, sp) = 0 (backtracking on |f|). Returns (z, converged, iterations, residual norm).

    Converged: max |f| < tol, or, once max |f| < stall_factor * tol (the integration noise floor of
    long legs), no further decrease possible or an accepted step that no longer halves |f|."""
    z = np.asarray(z, dtype=float).copy()
    hist = history if history is not None else []
    f, J, _ = shooter.jacobian(z, sp)
    nrm, mx = _norms(f)
    hist.append(Step(stage, 1.0, 0, nrm, mx, 0.0, tuple(z)))
    for it in range(1, max_iter + 1):
        if not np.all(np.isfinite(f)) or shooter.last_status:
            return z, False, it - 1, nrm
        if mx < tol:
            return z, True, it - 1, nrm
        try:
            dz = _solve(J, -f)
        except np.linalg.LinAlgError:
            return z, False, it - 1, nrm
        lam = 1.0
        if max_step is not None:
            big = float(np.max(np.abs(dz) / max_step))
            if big > 1.0:
                lam = 1.0 / big
        accepted = False
        for _ in range(12):
            zt = z + lam * dz
            ft = shooter.residual(zt, sp)
            nt, mt = _norms(ft)
            if np.all(np.isfinite(ft)) and shooter.last_status == 0 and nt < (1.0 - 1e-4 * lam) * nrm:
                accepted = True
                break
            lam *= 0.5
        if not accepted:
            # no decrease left: converged if that happens at the integration noise floor
            return z, mx < stall_factor * tol, it, nrm
        stagnant = nt > 0.5 * nrm
        z, nrm, mx = zt, nt, mt
        hist.append(Step(stage, 1.0, it, nrm, mx, lam, tuple(z)))
        if mx < tol or (stagnant and mx < stall_factor * tol):
            return z, True, it, nrm
        f, J, _ = shooter.jacobian(z, sp)
    return z, mx < tol, max_iter, nrm


def continuation(shooter: Shooter, z0, sp0=1.0, sp1=1.0, tol_path=1e-5, tol=1e-10, dtau0=0.1, dtau_min=1e-4,
                 chord_iter=10, max_refresh=3, stage="continuation", history=None, max_steps=400, polish_shooter=None):
    """Follow F(z, tau) = f(z, sp(tau)) - (1 - tau) f(z0, sp0) = 0 from tau = 0 (z = z0) to tau = 1, then polish.

    Each path step: Jacobian and df/dtau at the current point (complex step), Euler predictor
    dz/dtau = -J^-1 (df/dtau + f(z0, sp0)), chord-Newton corrector with that Jacobian (one integration per
    iteration) to |F| < tol_path max(1, |f(z0)|). The step is doubled after an easy correction and halved
    after a failed one. The final Newton polish at tau = 1 uses ``polish_shooter`` (a tighter integration)
    when given. Returns (z, converged, n_path_steps, message).
    """
    hist = history if history is not None else []
    z = np.asarray(z0, dtype=float).copy()
    dsp = sp1 - sp0
    b = shooter.residual(z, sp0)
    if not np.all(np.isfinite(b)) or shooter.last_status:
        return z, False, 0, "the starting point does not integrate"
    tau = 0.0
    dtau = dtau0
    n = 0
    nrm_b = float(np.linalg.norm(b))
    thr = tol_path * max(1.0, nrm_b)
    hist.append(Step(stage, 0.0, 0, nrm_b, float(np.max(np.abs(b))), 0.0, tuple(z)))
    while tau < 1.0 and n < max_steps:
        n += 1
        sp = sp0 + dsp * tau
        f, J, ftau = shooter.jacobian(z, sp, with_tau=True, dsp=dsp)
        try:
            lu = _inverse(J)
        except np.linalg.LinAlgError:
            return z, False, n, f"singular Jacobian at tau = {tau:.6g}"
        dzdt = -lu @ (ftau + b)
        while True:
            dt = min(dtau, 1.0 - tau)
            tnew = tau + dt
            spn = sp0 + dsp * tnew
            zc = z + dt * dzdt
            ok = False
            prev = np.inf
            lu_c = lu
            refresh = 0
            for it in range(chord_iter):
                Fc = shooter.residual(zc, spn) - (1.0 - tnew) * b
                nc, mc = _norms(Fc)
                hist.append(Step(stage, tnew, it, nc, mc, dt, tuple(zc)))
                if not np.all(np.isfinite(Fc)) or shooter.last_status or nc > 2.0 * prev:
                    break
                if nc < thr:
                    ok = True
                    break
                if nc > 0.3 * prev:
                    # slow chord contraction: refresh the Jacobian at the corrected point (a full Newton step)
                    if refresh >= max_refresh:
                        break
                    refresh += 1
                    _, Jc, _ = shooter.jacobian(zc, spn)
                    try:
                        lu_c = _inverse(Jc)
                    except np.linalg.LinAlgError:
                        break
                prev = nc
                zc = zc - lu_c @ Fc
            if ok:
                tau, z = tnew, zc
                dtau = min(dt * (2.0 if (it <= 3 and refresh == 0) else 1.0), 0.5)
                break
            dtau = dt * 0.5
            if dtau < dtau_min:
                return z, False, n, f"continuation step fell below {dtau_min} at tau = {tau:.6g}"
    if tau < 1.0:
        return z, False, n, f"continuation did not reach tau = 1 in {max_steps} steps"
    z, conv, _, nrm = newton(polish_shooter or shooter, z, sp1, tol=tol, stage=stage + "/polish", history=hist)
    return z, conv, n, "converged" if conv else f"final Newton did not converge (|f| = {nrm:.3g})"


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
    """Initial Tmin unknowns from an OM solution (reference/tmin.md 1.3 suggests the mapping; the fit is ours).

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
            d = _solve(J, -f)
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
    return LegResult(
        status=status, message=message, thrust_n=float(T), revs=dL / (2 * math.pi), dL=dL,
        t0_s=float(min(y0[D.I_T], yf[D.I_T]) * sc.tu), tf_s=float(max(y0[D.I_T], yf[D.I_T]) * sc.tu),
        final_mass_kg=float((y0 if prob.leg.mass_at_end else yf)[D.I_M] * prob.leg.m0_kg) if prob.mode == D.MODE_TMIN else float("nan"),
        z=tuple(float(v) for v in z), residual=tuple(float(v) for v in F[0].real),
        n_integrations=shooter.n_integrations, n_integration_steps=shooter.n_steps, n_path_steps=n_path,
        n_newton=_count_newton(hist), history=tuple(hist),
    )


OM_GUESS_TOL = 1e-6
"""Largest OM residual (max norm, scaled) accepted as the seed of the Tmin homotopy when the OM polish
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
    z, conv, n, msg = continuation(co, z0, sp0=0.0, sp1=0.0, stage="om", history=hist, polish_shooter=sh if sp == 0.0 else None,
                                   tol=1e-10 if sp == 0.0 else TOL_PATH)
    if conv and sp != 0.0:
        z, conv, n2, msg = continuation(co, z, sp0=0.0, sp1=sp, stage="om/perturbations", history=hist, polish_shooter=sh)
        n += n2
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
            hist.append(Step("om/accepted as guess", 1.0, 0, *_norms(f_om), 0.0, tuple(z_om)))
    if not conv:
        z = np.zeros(10)
        z[-1] = leg.Lf - leg.L0
        z[8] = 1.0 if leg.mass_at_end else 0.0
        return _leg_result(sh, z, 1, "OM stage: " + msg, hist, n, sp)
    zt, _ = tmin_guess_from_om(sh_om, z_om, co, history=hist, sp=sp)
    z, conv, n2, msg = continuation(co, zt, sp0=sp, sp1=sp, stage="tmin", history=hist, polish_shooter=sh)
    sh.n_integrations += co.n_integrations + sh_om.n_integrations
    return _leg_result(sh, z, 0 if conv else 2, ("Tmin: " + msg), hist, n + n2, sp)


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
        zn, conv, it, nrm = newton(co, zp, sp, tol=tol, max_iter=15, stage=f"{stage} u={un:.6g}", history=hist)
        if conv:
            z_prev, u_prev, z, u = z, u, zn, un
            if it <= 4:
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
            dzdL = _solve(J, -fL)
        except np.linalg.LinAlgError:
            return z, dL, False, f"singular Jacobian at dL = {dL:.6g}", n
        slope = dzdL[7]
        sgn = 1.0 if dL > 0 else -1.0  # reversed legs have dL < 0: T_min falls as |dL| grows
        step = (Tt - T) / slope if slope * sgn < 0 else sgn * (hmax if T > Tt else -hmax)
        while True:
            st = max(-hmax, min(hmax, step))
            zp = z + st * dzdL
            zn, conv, it, nrm = newton(sh, zp, dL + st, tol=tol, max_iter=12, stage="range/newton", history=hist)
            if conv:
                z, dL = zn, dL + st
                if it <= 4:
                    hmax = hmax * 1.5
                break
            hmax *= 0.5
            if hmax < hmin:
                return z, dL, False, f"range continuation stalled at {dL / (2 * math.pi):.5f} rev", n
    return z, dL, False, f"no convergence in {max_outer} range steps", n


def solve_range_for_thrust(leg: LegSpec, thrust_n, z_tmin, anchor="final", sp=1.0, rtol=1e-11, history=None, tol=1e-10,
                           max_step_rev=0.5, min_step_rev=1e-4, thrust_tol_n=1e-9, max_outer=200):
    """The outer problem (seed eq. (14)) for one leg: the angular range dL at which T_min(dL) = thrust_n.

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
        zc, conv, n, msg = continuation(co, z, sp0=dL, sp1=dL_est, stage="range/continuation", history=hist, tol=TOL_PATH, dtau0=0.1)
        if conv:
            z, dL = zc, dL_est
    hmax, hmin = 2 * math.pi * max_step_rev, 2 * math.pi * min_step_rev
    z, dL, ok, msg, n2 = _range_newton(co, z, dL, Tt, hist, TOL_PATH, THRUST_TOL_PATH_N / sh.sc.fu_n, hmax, hmin, max_outer)
    n += n2
    if ok:
        z, conv, _, _ = newton(sh, z, dL, tol=tol, stage="range/polish", history=hist)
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
    z, conv, n, msg = continuation(sh, z, sp0=T_start, sp1=T_end, stage="fixed-thrust", history=hist, tol=tol, dtau0=0.25)
    return _leg_result(sh, z, 0 if conv else 3, "converged" if conv else "fixed thrust: " + msg, hist, n, T_end)


def release_arrival_time(leg: LegSpec, z, sp=1.0, rtol=1e-11, history=None, tol=TOL_PATH, step_frac=0.01, max_step_frac=0.05,
                         min_step_frac=1e-5, max_steps=120, nearest=False, knee_sign=None):
    """Free the arrival epoch of a Tmin solution z of ``leg`` (time_mode "fixed", angular range fixed).

    The seed's free-arrival condition is p_t(Kf) = 0, i.e. dT_min/dt_f = 0. The family of fixed-epoch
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
            return _solve(J, -ftf)
        except np.linalg.LinAlgError:
            return None

    def step(z, tf, direction, h, dz=None):
        """One predictor-corrector step of the fixed-epoch family; (z, tf, h used, newton iterations) or None."""
        dz = tangent(z, tf) if dz is None else dz
        if dz is None:
            return None
        while h >= hmin:
            tn = tf + direction * h
            zn, conv, it, _ = newton(sh, z + direction * h * dz, tn, tol=tol, max_iter=12, stage="arrival time", history=hist)
            if conv:
                return zn, tn, h, it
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
        zf, conv, _, nrm = newton(fine, zf, sp, tol=1e-10, stage="arrival time/free", history=hist)
        if not conv:
            return z, tf * sc.tu, None, p2, f"free-arrival Newton failed (|f| = {nrm:.3g})", n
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
    zk, conv, _, nrm = newton(fine, zb - (tk - tb) * _solve(J, ftf), tk, tol=1e-10, stage="arrival time/knee", history=hist)
    if not conv:
        return zb, tb * sc.tu, None, pb, f"Newton at the knee failed (|f| = {nrm:.3g})", n
    return zk, tk * sc.tu, "knee", float(fine.final_state(zk, tk)[D.I_PT]), "converged", n


def arclength(shooter: Shooter, z0, sp0, sp1, history=None, ds0=0.05, ds_min=1e-5, ds_max=0.5, max_steps=300, tol=TOL_PATH,
              stage="arclength", polish_shooter=None, polish_tol=1e-10):
    """Pseudo-arclength continuation of f(z, sp) = 0 from a solution z0 at sp0 until sp reaches sp1, able to
    pass folds (turning points) of the family where natural-parameter continuation stalls.

    Unknowns are scaled by |z0| (floored) so that the arclength mixes them sensibly; tangent from the
    bordered Jacobian [[J, f_sp], [t_prev]], Newton corrector on [f; t.(w - w_pred)] = 0, step adapted.
    Returns (z, sp, converged, n_steps, message)."""
    hist = history if history is not None else []
    z = np.asarray(z0, dtype=float).copy()
    n = z.size
    scale = np.maximum(np.abs(z), 1e-3 * max(np.max(np.abs(z[:-1])), 1e-12))
    scale = np.append(scale, 1.0)
    w = np.append(z / scale[:-1], sp0)
    direction = np.sign(sp1 - sp0)
    t_prev = np.zeros(n + 1)
    t_prev[-1] = direction
    ds = ds0
    steps = 0

    def jac_w(wv):
        f, J, fs = shooter.jacobian(wv[:-1] * scale[:-1], wv[-1], with_tau=True, dsp=1.0)
        return f, np.hstack([J * scale[None, :-1], fs[:, None]])

    f, Jw = jac_w(w)
    while steps < max_steps:
        steps += 1
        A = np.vstack([Jw, t_prev[None, :]])
        rhs = np.zeros(n + 1)
        rhs[-1] = 1.0
        try:
            tan = _solve(A, rhs)
        except np.linalg.LinAlgError:
            return w[:-1] * scale[:-1], w[-1], False, steps, "singular bordered Jacobian"
        tan /= np.linalg.norm(tan)
        if np.dot(tan, t_prev) < 0:
            tan = -tan
        while True:
            wp = w + ds * tan
            wc = wp.copy()
            ok = False
            for it in range(8):
                fc, Jc = jac_w(wc)
                g = np.append(fc, np.dot(tan, wc - wp))
                nc = float(np.linalg.norm(fc))
                hist.append(Step(stage, float(wc[-1]), it, nc, float(np.max(np.abs(fc))), ds, tuple(wc[:-1] * scale[:-1])))
                if not np.all(np.isfinite(g)) or shooter.last_status:
                    break
                if np.max(np.abs(fc)) < tol:
                    ok = True
                    break
                try:
                    wc = wc - _solve(np.vstack([Jc, tan[None, :]]), g)
                except np.linalg.LinAlgError:
                    break
            if ok:
                break
            ds *= 0.5
            if ds < ds_min:
                return w[:-1] * scale[:-1], w[-1], False, steps, f"arclength step fell below {ds_min} at sp = {w[-1]:.6g}"
        crossed = (wc[-1] - sp1) * direction >= 0
        t_prev, w, f, Jw = tan, wc, fc, Jc
        ds = min(ds * (1.5 if it <= 3 else 1.0), ds_max)
        if crossed:
            # land exactly on sp1 by Newton at fixed sp from the crossing point
            z_end, conv, _, nrm = newton(polish_shooter or shooter, w[:-1] * scale[:-1], sp1, tol=polish_tol if polish_shooter else tol,
                                         stage=stage + "/polish", history=hist)
            return z_end, sp1, conv, steps, "converged" if conv else f"polish at sp1 failed (|f| = {nrm:.3g})"
    return w[:-1] * scale[:-1], w[-1], False, steps, f"no arrival at sp1 in {max_steps} steps"
