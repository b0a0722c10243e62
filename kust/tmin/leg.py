"""Minimum thrust of an unperturbed heliocentric leg between fixed states at fixed epochs.

The feasibility test for the low-thrust conversion of GTOC4 tour legs: the leg from (r0, v0) at mjd0 to
(rf, vf) at mjdf is flyable with thrust Tmax only if Tmax >= T_min. In the K formulation the angular
range is fixed, so the whole revolutions N are a choice: T_min is computed for each N tried and the
smallest is reported. Same machinery as the lunar legs (``problem``, ``solve``), time mode "fixed", no perturbations,
mu = kust.constants.MU_SUN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import constants as C
from ..errors import InputError
from .problem import LegSpec
from .solve import LegResult, solve_tmin
from .equinoctial import cartesian_to_mee


MAX_STEPS = 20000
"""Integration step budget per trajectory: a leg needing more is far from feasible for an ion engine."""


@dataclass(frozen=True)
class HelioLegResult:
    """status 0: some revolution count converged (``best`` is the smallest T_min); 1: none did."""

    status: int
    message: str
    best: LegResult | None
    candidates: tuple = field(repr=False, default=())
    revs_tried: tuple = ()
    tmax_n: float = C.GTOC4_TMAX_N

    @property
    def success(self):
        return self.status == 0

    def summary(self):
        cands = []
        for n, r in zip(self.revs_tried, self.candidates):
            cands.append({"revs": n, "converged": r.success, "thrust_N": r.thrust_n if r.success else None,
                          "angle_revs": r.revs, "message": r.message, "newton_iterations": r.n_newton})
        b = self.best
        return {
            "converged": self.success,
            "thrust_N": b.thrust_n if b is not None else None,
            "revs": self.revs_tried[self.candidates.index(b)] if b is not None else None,
            "final_mass_kg": b.final_mass_kg if b is not None else None,
            "tmax_N": self.tmax_n,
            "feasible": bool(b is not None and b.thrust_n <= self.tmax_n),
            "candidates": cands,
        }


def _vec(name, x):
    a = np.asarray(x, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"{name}: expected 3 finite numbers, got {x!r}")
    return a


def helio_leg_spec(r0, v0, rf, vf, mjd0, mjdf, revs, m0, c_kms, mu=C.MU_SUN) -> LegSpec:
    """The LegSpec of a heliocentric leg with ``revs`` whole revolutions added to the angle L(rf) - L(r0) mod 2 pi."""
    x0 = cartesian_to_mee(r0, v0, mu)
    xf = cartesian_to_mee(rf, vf, mu)
    L0 = float(x0[5])
    dL = (float(xf[5]) - L0) % (2 * math.pi) + 2 * math.pi * revs
    return LegSpec(mu=mu, x0=tuple(float(v) for v in x0[:5]), xf=tuple(float(v) for v in xf[:5]), L0=L0, Lf=L0 + dL,
                     m0_kg=m0, c_kms=c_kms, time_mode="fixed", t0_s=0.0, tf_s=(mjdf - mjd0) * C.DAY, name=f"helio N={revs}")


def default_revs(r0, v0, rf, vf, mjd0, mjdf, mu=C.MU_SUN):
    """Whole revolutions worth trying: those whose angular range is within a factor 2 of the angle swept
    in the leg's time on the mean of the two orbits (at most three counts, nearest first)."""
    a = []
    for r, v in ((r0, v0), (rf, vf)):
        en = 0.5 * float(np.dot(v, v)) - mu / float(np.linalg.norm(r))
        a.append(-mu / (2 * en) if en < 0 else float(np.linalg.norm(r)))
    am = 0.5 * (a[0] + a[1])
    sweep = (mjdf - mjd0) * C.DAY * math.sqrt(mu / am**3)
    base = (float(cartesian_to_mee(rf, vf, mu)[5]) - float(cartesian_to_mee(r0, v0, mu)[5])) % (2 * math.pi)
    n_best = max(0, round((sweep - base) / (2 * math.pi)))
    out = [n for n in sorted({n_best, n_best - 1, n_best + 1}, key=lambda n: abs(n - n_best))
           if n >= 0 and 0.5 * sweep <= base + 2 * math.pi * n <= 2.0 * sweep]
    return tuple(out) if out else (n_best,)


def solve_helio_leg(r0, v0, rf, vf, mjd0, mjdf, revs=None, m0=None, isp=None, tmax=None, mu=C.MU_SUN) -> HelioLegResult:
    """T_min of the leg (km, km/s, MJD, kg, s, N); revs None tries the counts of ``default_revs``."""
    r0, v0, rf, vf = _vec("r0", r0), _vec("v0", v0), _vec("rf", rf), _vec("vf", vf)
    if not (math.isfinite(mjd0) and math.isfinite(mjdf) and mjdf > mjd0):
        raise InputError(f"epochs: expected finite mjd0 < mjdf, got {mjd0} and {mjdf}")
    m0 = C.GTOC4_M0_KG if m0 is None else float(m0)
    isp = C.GTOC4_ISP_S if isp is None else float(isp)
    tmax = C.GTOC4_TMAX_N if tmax is None else float(tmax)
    if not (m0 > 0 and isp > 0 and tmax > 0):
        raise InputError(f"m0, isp, tmax: expected positive numbers, got {m0}, {isp}, {tmax}")
    if revs is not None and revs < 0:
        raise InputError(f"revs: expected a non-negative integer, got {revs}")
    for name, r, v in (("initial", r0, v0), ("final", rf, vf)):
        h = np.cross(r, v)
        if h[2] <= -0.999 * np.linalg.norm(h):
            raise InputError(f"{name} state: retrograde equatorial orbits are singular in equinoctial elements")
    c = isp * C.G0 / 1000.0
    tried = (revs,) if revs is not None else default_revs(r0, v0, rf, vf, mjd0, mjdf, mu)
    cands = []
    for n in tried:
        cands.append(solve_tmin(helio_leg_spec(r0, v0, rf, vf, mjd0, mjdf, n, m0, c, mu), sp=0.0, max_steps=MAX_STEPS))
    ok = [r for r in cands if r.success]
    best = min(ok, key=lambda r: r.thrust_n) if ok else None
    msg = "converged" if ok else "no revolution count converged: " + "; ".join(r.message for r in cands)
    return HelioLegResult(0 if ok else 1, msg, best, tuple(cands), tried, tmax)
