"""Minimum thrust of a heliocentric tour leg with given end velocities, reached from its Lambert arc.

A tour leg runs from body i at t_i to body i+1 at t_{i+1}. Its Lambert arc (r_i, v_dep) -> (r_{i+1}, v_arr)
is ballistic; the leg asked for here has other end velocities (v0 at the start, vf at the end), so the
engine must fly the difference. The problem is the fixed-epoch Tmin problem of ``kust.tmin.leg``
(Ivanyukhin, Petukhov & Sung 2022, no perturbations), but posed directly from far-off end velocities its
residual homotopy starts from the ballistic arc of (r_i, v0), which may escape or miss badly (the
"starting point does not integrate" of ``kust tmin leg`` between two rendezvous states). Here instead:

1. the family of legs with end velocities v0(u) = v_dep + u (v0 - v_dep), vf(u) = v_arr + u (vf - v_arr),
   u in [0, 1], is followed in u with the energy-optimal (OM) problem. At u = 0 the leg is the Lambert arc
   itself and its OM solution is known exactly (every costate zero, K_f = the arc's angular range), so the
   path starts on a solution; natural-parameter continuation (tangent predictor, chord corrector, adaptive
   step; ``kust.shooting.continuation``) carries it to u = 1;
2. at u = 1 the Tmin problem starts from the OM solution (``solve.solve_tmin`` with ``om=``: the costate
   mapping and the residual homotopy).

The angular range is the Lambert arc's: its transfer angle plus 2 pi revs. All scaled units of the family
share one length unit (that of the u = 0 leg), so the unknowns mean the same at every u.

Besides T_min, the OM solution brackets it (``OmBounds``): the OM acceleration a(t) minimises the integral
of |a|^2 over the leg among all trajectories near it with this angular range, so any thrust T that flies
the leg from mass m0 satisfies T >= m0 rms|a| / (1 + tau rms|a| / c) (the mass cannot fall below
m0 - T tau / c); and flying the OM trajectory itself needs at most m0 max|a| (the mass only falls). The
upper bound is a thrust of an actual trajectory, the lower one holds if the OM extremum is the least-energy
one of its revolution count.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .. import constants as C
from .. import shooting as SH
from . import dynamics as D
from .equinoctial import cartesian_to_mee
from .problem import LegSpec, Problem, Shooter
from .solve import _leg_result, solve_tmin

MAX_STEPS = 20000
"""Integration step budget per trajectory (as ``kust.tmin.leg``)."""
MAX_PATH_STEPS = 60
"""Most steps of the continuation in u; each is a predictor and at most ``CHORD_ITER`` corrector evaluations."""
CHORD_ITER = 10
RTOL_PATH = 1e-9
"""Integration tolerance of the continuation in u (the final OM and Tmin polish run at ``RTOL``)."""
RTOL = 1e-11
BALLISTIC_DV_KMS = 1e-9
"""End-velocity differences below this (km/s, at both ends) make the leg its own Lambert arc: T_min = 0."""

STATUS_CONVERGED = 0
STATUS_OM_FAILED = 1
STATUS_TMIN_FAILED = 2
STATUS_BALLISTIC = 3
STATUS_TEXT = {STATUS_CONVERGED: "converged", STATUS_OM_FAILED: "OM continuation failed", STATUS_TMIN_FAILED: "Tmin stage failed",
               STATUS_BALLISTIC: "ballistic (the Lambert arc itself)"}


@dataclass(frozen=True)
class OmBounds:
    """Bracket of T_min from the OM solution at u = 1 (module docstring), N; and the OM energy integral."""

    lower_n: float
    upper_n: float
    rms_accel_kms2: float
    max_accel_kms2: float
    upper_final_mass_kg: float
    """Mass at arrival when the OM trajectory itself is flown (thrust m(t) |a(t)|): m0 exp(-int |a| dt / c)."""


@dataclass(frozen=True)
class FlybyLegResult:
    """status: ``STATUS_*``; tmin_n the minimum thrust (N) when status is 0 or 3 (else nan); bounds the OM
    bracket (None when the OM stage failed or the leg is ballistic); counts for the cost of the solve."""

    status: int
    message: str
    tmin_n: float
    revs: int
    dL: float
    final_mass_kg: float
    bounds: OmBounds | None
    path_steps: int
    newton_iterations: int
    integrations: int
    seconds: float

    @property
    def success(self) -> bool:
        return self.status in (STATUS_CONVERGED, STATUS_BALLISTIC)


def _unwrap(angle, ref):
    """angle + 2 pi k nearest to ref."""
    return ref + (angle - ref + math.pi) % (2 * math.pi) - math.pi


class LegFamily:
    """The legs (r0, v0(u)) -> (rf, vf(u)) of the continuation, as ``LegSpec`` with one length unit."""

    def __init__(self, r0, rf, v_dep, v_arr, v0, vf, tof_s, revs, m0, c_kms, mu=C.MU_SUN):
        self.r0, self.rf = np.asarray(r0, float), np.asarray(rf, float)
        self.v_dep, self.v_arr = np.asarray(v_dep, float), np.asarray(v_arr, float)
        self.dv0, self.dvf = np.asarray(v0, float) - self.v_dep, np.asarray(vf, float) - self.v_arr
        self.tof_s, self.m0, self.c, self.mu = float(tof_s), float(m0), float(c_kms), mu
        x0 = cartesian_to_mee(self.r0, self.v_dep, mu)
        xf = cartesian_to_mee(self.rf, self.v_arr, mu)
        self.du = float(x0[0])
        self.L0_ref = float(x0[5])
        self.Lf_ref = self.L0_ref + (float(xf[5]) - self.L0_ref) % (2 * math.pi) + 2 * math.pi * revs
        self.revs = revs

    def leg(self, u) -> LegSpec:
        u = float(u)
        x0 = cartesian_to_mee(self.r0, self.v_dep + u * self.dv0, self.mu)
        xf = cartesian_to_mee(self.rf, self.v_arr + u * self.dvf, self.mu)
        L0 = _unwrap(float(x0[5]), self.L0_ref)
        Lf = _unwrap(float(xf[5]), self.Lf_ref)
        return LegSpec(mu=self.mu, x0=tuple(float(v) for v in x0[:5]), xf=tuple(float(v) for v in xf[:5]), L0=L0, Lf=Lf,
                       m0_kg=self.m0, c_kms=self.c, time_mode="fixed", t0_s=0.0, tf_s=self.tof_s, du_km=self.du,
                       name=f"tour leg u={u:.6g} N={self.revs}")


class FamilySystem:
    """The OM (or, with ``mode``, the Tmin) problem of ``LegFamily.leg(u)`` as a ``kust.shooting.System`` in (z, u): df/du by central
    differences (the end states are not analytic functions of u in the element conversion)."""

    H_U = 1e-6

    def __init__(self, family: LegFamily, rtol, max_steps, mode=D.MODE_OM):
        self.family, self.rtol, self.max_steps, self.mode = family, rtol, max_steps, mode
        self.last_status = 0
        self.n_integrations = 0
        self._cache = {}

    def shooter(self, u) -> Shooter:
        sh = self._cache.get(u)
        if sh is None:
            if len(self._cache) > 8:
                self._cache.clear()
            sh = Shooter(Problem(self.family.leg(u), mode=self.mode, rtol=self.rtol, atol=self.rtol, max_steps=self.max_steps))
            self._cache[u] = sh
        return sh

    def _run(self, u, fn):
        sh = self.shooter(u)
        n = sh.n_integrations
        out = fn(sh)
        self.n_integrations += sh.n_integrations - n
        self.last_status = sh.last_status
        return out

    def residual(self, z, u):
        return self._run(u, lambda sh: sh.residual(z, 0.0))

    def jacobian(self, z, u, with_param=False):
        f, J, _ = self._run(u, lambda sh: sh.jacobian(z, 0.0))
        status = self.last_status
        if not with_param:
            return f, J, None
        h = self.H_U
        fp = self.residual(z, u + h)
        st = self.last_status
        fm = self.residual(z, u - h)
        self.last_status = status or st or self.last_status
        return f, J, (fp - fm) / (2 * h)


N_SAMPLES = 129
"""Points along the leg (uniform in the angle K) at which the OM acceleration is sampled for ``om_bounds``."""


def om_profile(shooter: Shooter, z, n=N_SAMPLES):
    """(t, |a|) of the OM solution z at n points uniform in K, scaled units: the states at K_k = K_f k/(n-1)
    integrated from the start in parallel (the integrator's own points are too sparse on a short leg)."""
    Z = np.tile(np.asarray(z, dtype=complex), (n, 1))
    Y0, Kf, _, _ = shooter._initial(Z)
    K = Kf * np.linspace(0.0, 1.0, n)
    K[0] = 1e-12 * Kf[0]
    Yf = np.zeros_like(Y0)
    H0 = np.zeros(n, dtype=complex)
    Hf = np.zeros(n, dtype=complex)
    info = np.zeros((n, 3), dtype=np.int64)
    prob = shooter.prob
    D.shoot_batch(Y0, K.astype(complex), np.zeros(n, dtype=complex), shooter.par, shooter.sc.eph, prob.rtol, prob.atol, 1e-4,
                  prob.max_steps, Yf, H0, Hf, info)
    Y = Yf.real
    p, ex, ey, ix, iy, lk = (Y[:, j] for j in range(6))
    L = K.real + lk
    cl, sl = np.cos(L), np.sin(L)
    q = 1 + ex * cl + ey * sl
    s2 = 1 + ix**2 + iy**2
    xi = ix * sl - iy * cl
    pp, pex, pey, pix, piy, plk = (Y[:, 8 + j] for j in range(6))
    At = 2 * p * pp + ((q + 1) * cl + ex) * pex + ((q + 1) * sl + ey) * pey
    Ar = q * (sl * pex - cl * pey)
    An = xi * (-ey * pex + ex * pey + plk) + 0.5 * s2 * (cl * pix + sl * piy)
    return Y[:, D.I_T], np.sqrt(p) / q * np.sqrt(Ar**2 + At**2 + An**2)


def om_bounds(shooter: Shooter, z, m0, c_kms) -> OmBounds:
    """The OM bracket of T_min (module docstring) from an OM solution z of ``shooter``'s leg; the
    acceleration sampled at ``N_SAMPLES`` points (so the upper bound is as good as that sampling)."""
    t, a = om_profile(shooter, z)
    sc = shooter.sc
    accel_unit = sc.du / sc.tu**2  # km/s^2
    dt = float(t[-1] - t[0])
    rms = math.sqrt(float(np.trapezoid(a * a, t)) / dt) * accel_unit if dt > 0 else 0.0
    amax = float(np.max(a)) * accel_unit
    tau = dt * sc.tu
    lower = m0 * rms / (1.0 + tau * rms / c_kms) * 1000.0
    dv = float(np.trapezoid(a, t)) * sc.vu
    return OmBounds(lower, m0 * amax * 1000.0, rms, amax, m0 * math.exp(-dv / c_kms))


def solve_flyby_leg(r0, v0, rf, vf, tof_s, v_dep, v_arr, revs, m0=C.GTOC4_M0_KG, c_kms=C.GTOC4_C_KMS, mu=C.MU_SUN,
                    max_steps=MAX_STEPS, max_path_steps=MAX_PATH_STEPS) -> FlybyLegResult:
    """T_min (N) of the leg (r0, v0) -> (rf, vf) in tof_s seconds, from its Lambert arc (v_dep, v_arr) of
    ``revs`` whole revolutions (km, km/s, s, kg). The procedure is the module docstring's."""
    t_start = time.perf_counter()
    fam = LegFamily(r0, rf, v_dep, v_arr, v0, vf, tof_s, revs, m0, c_kms, mu)
    dL = fam.Lf_ref - fam.L0_ref
    if max(np.linalg.norm(fam.dv0), np.linalg.norm(fam.dvf)) < BALLISTIC_DV_KMS:
        return FlybyLegResult(STATUS_BALLISTIC, STATUS_TEXT[STATUS_BALLISTIC], 0.0, revs, dL, m0, None, 0, 0, 0,
                              time.perf_counter() - t_start)
    hist = []
    coarse = FamilySystem(fam, RTOL_PATH, max_steps)
    z0 = np.zeros(8)
    z0[-1] = dL
    path = SH.continuation(coarse, z0, 0.0, 1.0, homotopy=False, tol_path=1e-8, tol=1e-10, dstep0=0.25, dstep_max=1.0,
                           chord_iter=CHORD_ITER, stage="om/u", history=hist, max_steps=max_path_steps,
                           polish=FamilySystem(fam, RTOL, max_steps))
    n_int = coarse.n_integrations
    newton_its = sum(1 for h in hist if h.iteration > 0)

    def done(status, message, tmin=math.nan, mass=math.nan, bounds=None, extra_newton=0, extra_int=0):
        return FlybyLegResult(status, message, float(tmin), revs, dL, float(mass), bounds, path.n_steps, newton_its + extra_newton,
                              n_int + extra_int, time.perf_counter() - t_start)

    if not path.success:
        return done(STATUS_OM_FAILED, f"OM continuation in the end velocities: {path.message}")
    leg = fam.leg(1.0)
    sh_om = Shooter(Problem(leg, mode=D.MODE_OM, rtol=RTOL, atol=RTOL, max_steps=max_steps))
    bounds = om_bounds(sh_om, path.x, m0, c_kms)
    res = solve_tmin(leg, sp=0.0, rtol=RTOL, max_steps=max_steps, om=(path.x, ()))
    n_new, n_int2 = res.n_newton, res.n_integrations
    res_msg = res.message
    for target in [a for a in AMPLIFY_TO_N if not res.success and 0 < bounds.upper_n < a]:
        amp = _amplified(fam, path.x, target / bounds.upper_n, max_steps, max_path_steps)
        n_new += amp[2]
        n_int2 += amp[3]
        if amp[0] is not None:
            return done(STATUS_CONVERGED, f"converged (Tmin continued in u from u = {amp[1]:.4g})", amp[0].thrust_n, amp[0].final_mass_kg,
                        bounds, n_new, n_int2)
        res_msg += f"; from u = {amp[1]:.4g}: {amp[4]}"
    if not res.success:
        return done(STATUS_TMIN_FAILED, res_msg, bounds=bounds, extra_newton=n_new, extra_int=n_int2)
    return done(STATUS_CONVERGED, "converged", res.thrust_n, res.final_mass_kg, bounds, n_new, n_int2)


AMPLIFY_TO_N = (0.5, 2.0)
"""Thrusts (N, roughly: the OM upper bound) of the amplified legs the fallback of ``_amplified`` tries in turn."""


def _amplified(fam: LegFamily, z_om, k, max_steps, max_path_steps):
    """Fallback when the Tmin homotopy fails at u = 1 (seen on legs needing a few mN, whose Tmin residuals
    are small beside the path tolerances): the OM solution continued to u = k > 1 (end-velocity changes k
    times larger, T_min about k times larger), the Tmin problem solved there, and its solution continued in
    u back to 1. Returns (LegResult or None, k, Newton iterations, integrations, message)."""
    k = min(max(k, 2.0), 1e4)
    co = FamilySystem(fam, RTOL_PATH, max_steps)
    p = SH.continuation(co, z_om, 1.0, k, homotopy=False, tol_path=1e-8, tol=1e-10, dstep0=0.25, dstep_max=1.0, chord_iter=CHORD_ITER,
                        stage="om/u", max_steps=max_path_steps, polish=FamilySystem(fam, RTOL, max_steps))
    nn = sum(1 for h in p.history if h.iteration > 0)
    if not p.success:
        return None, k, nn, co.n_integrations, "OM continuation to the amplified leg: " + p.message
    r = solve_tmin(fam.leg(k), sp=0.0, rtol=RTOL, max_steps=max_steps, om=(p.x, ()))
    nn += r.n_newton
    ni = co.n_integrations + r.n_integrations
    if not r.success:
        return None, k, nn, ni, "Tmin at the amplified leg: " + r.message
    tco = FamilySystem(fam, RTOL_PATH, max_steps, D.MODE_TMIN)
    fine = FamilySystem(fam, RTOL, max_steps, D.MODE_TMIN)
    b = SH.continuation(tco, np.array(r.z), k, 1.0, homotopy=False, tol_path=1e-8, tol=1e-10, dstep0=0.25, dstep_max=1.0,
                        chord_iter=CHORD_ITER, stage="tmin/u", max_steps=max_path_steps, polish=fine)
    nn += sum(1 for h in b.history if h.iteration > 0)
    ni += tco.n_integrations + fine.n_integrations
    if not b.success:
        return None, k, nn, ni, "Tmin continuation back to u = 1: " + b.message
    sh = fine.shooter(1.0)
    return _leg_result(sh, b.x, 0, "converged", list(b.history), b.n_steps, 0.0), k, nn, ni, "converged"
