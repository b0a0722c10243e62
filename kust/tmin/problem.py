"""One leg posed as a boundary-value problem (OM or Tmin) and its shooting function.

A leg (``LegSpec``) goes from a fixed osculating orbit x0 = (p, e_x, e_y, i_x, i_y) at true longitude
L0 to a target orbit xf at Lf = L0 + dL, about one central body, with the time condition of
Ivanyukhin, Petukhov & Sung (2022):
- ``free_t0``: departure time free (p_t(0) = 0), arrival time fixed (the geocentric leg, their eq. (11)-(12));
- ``free_tf``: departure time fixed, arrival free (p_t(Kf) = 0; the selenocentric leg);
- ``fixed``: both epochs fixed (p_t(0) unknown; the heliocentric feasibility leg).

Unknowns z and residuals f, in the leg's scaled units:
    OM:   z = [p_x(0) (5), p_LK(0), tvar, Kf]               f = [x(Kf) - xf (5), p_LK(0) + H(0), ftime, L_K(Kf) + Kf - Lf]
    Tmin: z = [p_x(0) (5), p_LK(0), tvar, T, p_m(0), Kf]    f = [...same 7..., p_m(Kf), p_T(Kf), L_K(Kf) + Kf - Lf]
tvar is t(0) for free_t0 and p_t(0) otherwise; ftime is t(Kf) - tf for free_t0/fixed and p_t(Kf) for free_tf.
With ``fixed_thrust`` (the outer problem, their eq. (14)), the T slot holds the angular range dL instead
and T is the given one.

``Shooter`` is a ``kust.shooting.System``: its residual and its Jacobian df/dz (and df/dparam of its
continuation parameter) are obtained by complex step through the whole integration (the outer
derivative of CDNAD), all columns integrated in parallel (``dynamics.shoot_batch``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import dynamics as D

TIME_MODES = ("free_t0", "free_tf", "fixed")
HSTEP = 1e-30
"""Complex-step size (scaled units): the derivative is Im f(z + i h) / h, exact to rounding for any h this small."""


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
    """Evaluates residuals and complex-step Jacobians of a Problem (keeps the scaled model); a
    ``kust.shooting.System`` in the unknowns z with the parameter sp chosen by ``param``."""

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

    def jacobian(self, z, sp=1.0, with_param=False, *, with_tau=False, dsp=0.0):
        """(f, J, f_param) at z (complex step on each unknown and on sp): f_param = df/dsp with
        ``with_param`` (the ``kust.shooting.System`` form), df/dtau = df/dsp * dsp with ``with_tau``
        (a homotopy parameter tau with sp = sp0 + dsp tau), else None."""
        if with_param:
            with_tau, dsp = True, 1.0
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
