"""The Earth -> EML1 -> lunar orbit minimum-thrust example of Ivanyukhin, Petukhov & Sung (2022), their section 4.

Two legs joined at EML1 at the fixed epoch 2021-09-18 12:00 UTC (definition A, ``eml1``):
- geocentric: the initial orbit (hp 4500 km, ha 50000 km, i 28 deg, argp 101.409 deg, RAAN 10 deg) ->
  the geocentric osculating orbit of EML1, arrival at L_f = its true longitude at t_L1, departure time
  free; perturbations: Moon and Sun point masses (DE421) and the Earth's J2;
- selenocentric: EML1's selenocentric osculating orbit at t_L1 -> the lunar orbit, arrival time free;
  perturbations: Earth and Sun point masses. The Earth's J2 is not applied there (its differential
  effect across the Earth-Moon distance is negligible; the paper does not say).
The outer problem (their eq. (14)): each leg's angular range such that its T_min equals T*.

Decisions where the paper is silent or inconsistent, all explicit here:
- the selenocentric leg starts with the mass the geocentric leg ends with (the paper writes m(0) = m0);
- p_m(Kf) = 0 on both legs (the legs are optimised independently, as the paper's residuals say);
- Earth radius 6378.137 km, Moon radius 1737.4 km, J2 = 1.08262668e-3 (``model``);
- elliptic lunar orbit (hp 6000 km, ha 10000 km): the paper gives no orientation; assumed i = 35 deg,
  RAAN = 10 deg (those of the circular orbit) and argument of periselene 0 deg;
- true anomalies on the circular orbit are reported with argp = 0 (nu = argument of latitude);
- angular-range guesses come from the circle-to-circle spiral formula at the orbits' semi-major axes,
  nothing from the paper's answers.

Status: both legs converge at every thrust of the paper, to both lunar orbits. The geocentric leg: OM ->
perturbations -> Tmin -> range for T*. The selenocentric leg (``solve_selenocentric_timed``): from EML1
the free-arrival problem folds on every continuation path tried (below), but with the arrival epoch
held fixed the OM -> Tmin homotopy converges directly, also at ~20 revolutions. The epoch is then
released along the fixed-epoch family (``arrival.release_arrival_time``). On that family, to the
circular orbit at 0.2 N, T_min keeps falling with later arrival: p_t(Kf) has no root before the first
inflection of T_min(t_f) (the "knee", |p_t| smallest, ~2e-5 scaled against ~6e-4 at the Edelbaum
epoch), and beyond it T_min falls faster again towards extremals that linger near L1 for days (those
are what the free-arrival condition found before, e.g. Table 2 at 0.7 N: 10.70 d instead of the
paper's 7.93). The paper's numbers are the knee: at the paper's own range and duration (20.02767 rev,
32.33 d) the fixed-epoch T_min is 0.19951 N. So where p_t(Kf) has no root before the knee, the arrival
epoch is the knee (reported as ``arrival == "knee"`` with its p_t), and the range is found by a secant
on T_min at the knee. Kept as fallback: the free-arrival attempts from the spiral range and from
``SC_START_REVS``.

Free-arrival paths tried before, all of which turn back before reaching the real problem:
- from EML1 to the circular orbit the OM continuation fails at 2.5-5 rev; at 1-2 rev OM solves but the
  OM -> Tmin homotopy does not. From the elliptic solution at 6.25 rev the target blends to the
  circular orbit (T_min 0.627 N), but the range continuation towards 0.2 N folds at 15.41 rev
  (0.2549 N); blending the target at fixed 0.2 N from the elliptic solution (9.58 rev) folds at 77 %
  of the way (16.56 rev); a costate-jump homotopy from the elliptic 0.2 N solution followed by a spiral
  to the circular orbit snakes at 6 % of the way;
- in the scale of the perturbations from the Keplerian problem, the OM family folds at ~0.92 of the
  Earth's pull (~0.84 for Tmin), for every range tried (18.5-22.5 rev), integrated forward or backward
  (``selenocentric_leg_reversed``);
- moving the start point along the Moon-Earth line towards L1 (``gamma``): the Tmin families fold at
  gamma = 0.1447 (0.2 N), 0.14297 (0.5 N), 0.14340 (0.7 N), 0.14308 (0.7 N, elliptic) of 0.15093
  (``benchmarks/tmin_selenocentric_family.py``), also with the Earth on a circular orbit and with a
  smoothed control.
Those free-arrival extremals start by thrusting outward and drift away from the Moon for ~3 days
(first periselene 8.7 d after EML1 at 0.2 N to the elliptic orbit); the knee extremal to the circular
orbit starts falling within a day (first periselene at 6.2 d).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import dynamics as D
from . import ephemeris
from ..shooting import Step, continuation
from .arrival import release_arrival_time
from .problem import LegSpec, Problem, Scaled, Shooter
from .solve import RTOL_PATH, TOL_PATH, LegResult, solve_range_for_thrust, solve_tmin
from .eml1 import eml1_state
from ..elements import perifocal_basis
from .equinoctial import cartesian_to_mee, classical_to_mee, mee_to_classical
from .model import DAY, G0, J2_EARTH, MU_EARTH, MU_MOON, MU_SUN, R_EARTH, R_MOON

EPOCH_UTC = "2021-09-18T12:00:00"


@dataclass(frozen=True)
class LunarProblem:
    thrust_n: float = 0.2
    target: str = "circular"
    time_scale: str = "tdb"
    m0_kg: float = 1000.0
    isp_s: float = 3500.0
    epoch_utc: str = EPOCH_UTC
    initial: tuple = (4500.0, 50000.0, 28.0, 10.0, 101.409)  # hp, ha km; i, RAAN, argp deg
    circular: tuple = (5000.0, 35.0, 10.0)  # h km; i, RAAN deg
    elliptic: tuple = (6000.0, 10000.0, 35.0, 10.0, 0.0)  # hp, ha km; i, RAAN, argp deg (orientation assumed)
    rtol: float = 1e-11


@dataclass(frozen=True)
class LunarResult:
    status: int
    message: str
    problem: LunarProblem
    geocentric: LegResult | None
    selenocentric: LegResult | None
    nu0_deg: float
    nuf_deg: float
    history: tuple = field(repr=False, default=())
    arrival: str | None = None
    """How the selenocentric arrival epoch was fixed: "free" (p_t(Kf) = 0, the paper's condition) or "knee"
    (p_t(Kf) has no root on the family: the inflection of T_min(t_f), where |p_t(Kf)| is smallest)."""
    arrival_pt: float = float("nan")
    """p_t(Kf) of the selenocentric leg (scaled units; 0 for "free")."""

    @property
    def success(self):
        return self.status == 0

    def summary(self):
        """The JSON keys of `kust tmin lunar --json`; a quantity that was not reached is None."""
        g = self.geocentric if (self.geocentric is not None and self.geocentric.success) else None
        s = self.selenocentric if (self.selenocentric is not None and self.selenocentric.success) else None

        def val(x):
            return None if x is None or not math.isfinite(x) else float(x)

        return {
            "thrust_N": self.problem.thrust_n,
            "duration_days": val((s.tf_s - g.t0_s) / DAY) if (g and s) else None,
            "final_mass_kg": val(s.final_mass_kg) if s else None,
            "revs_geocentric": val(g.revs) if g else None,
            "revs_selenocentric": val(abs(s.revs)) if s else None,
            "nu0_deg": val(self.nu0_deg) if g else None,
            "nuf_deg": val(self.nuf_deg) if s else None,
            "converged": self.success,
            "arrival_condition": self.arrival if s else None,
        }

    def geocentric_summary(self):
        """What the geocentric leg alone gives (also when the selenocentric leg fails)."""
        g = self.geocentric
        if g is None or not g.success:
            return None
        return {"revs": g.revs, "duration_days": g.duration_s / DAY, "mass_at_eml1_kg": g.final_mass_kg,
                "departure_days_before_eml1": -g.t0_s / DAY, "nu0_deg": self.nu0_deg, "thrust_N": g.thrust_n}

    def history_dict(self):
        return {"summary": self.summary(), "message": self.message, "steps": [h.as_dict() for h in self.history]}


def _orbit_hp_ha(hp, ha, r_body):
    rp, ra = r_body + hp, r_body + ha
    return 0.5 * (rp + ra), (ra - rp) / (ra + rp)


def initial_orbit_mee(prob: LunarProblem):
    hp, ha, i, raan, argp = prob.initial
    a, e = _orbit_hp_ha(hp, ha, R_EARTH)
    m = classical_to_mee(a, e, math.radians(i), math.radians(raan), math.radians(argp), 0.0)
    return tuple(float(v) for v in m[:5]), a


def target_orbit_mee(prob: LunarProblem):
    if prob.target == "circular":
        h, i, raan = prob.circular
        a, e, argp = R_MOON + h, 0.0, 0.0
    elif prob.target == "elliptic":
        hp, ha, i, raan, argp = prob.elliptic
        a, e = _orbit_hp_ha(hp, ha, R_MOON)
    else:
        raise ValueError(f"target: expected 'circular' or 'elliptic', got {prob.target!r}")
    m = classical_to_mee(a, e, math.radians(i), math.radians(raan), math.radians(argp), 0.0)
    return tuple(float(v) for v in m[:5]), a


def _tables(jd_ref, days_before, days_after, central):
    jd0 = jd_ref - days_before
    _, h, rm, vm, rs, vs = ephemeris.table(jd0, jd_ref + days_after, 0.05)
    if central == "earth":
        eph = np.stack([np.hstack([rm, vm]), np.hstack([rs, vs])])
        mus = (MU_MOON, MU_SUN)
    else:
        eph = np.stack([np.hstack([-rm, -vm]), np.hstack([rs - rm, vs - vm])])
        mus = (MU_EARTH, MU_SUN)
    return eph, (jd0 - jd_ref) * DAY, h * DAY, mus


def spiral_range_guess(mu, a0, af, m0, thrust_n):
    """Angular range (rad) of the c -> inf circle-to-circle spiral between radii a0 and af at thrust T."""
    v0, vf = math.sqrt(mu / a0), math.sqrt(mu / af)
    return m0 * abs(v0**4 - vf**4) / (4.0 * mu * thrust_n / 1000.0)


def geocentric_leg(prob: LunarProblem, dL: float, eml=None) -> LegSpec:
    eml = eml or eml1_state(prob.epoch_utc, prob.time_scale)
    x0, _ = initial_orbit_mee(prob)
    xf = eml.mee_geo
    eph, t0, h, mus = _tables(eml.jd_tdb, 400.0, 5.0, "earth")
    return LegSpec(mu=MU_EARTH, x0=x0, xf=tuple(xf[:5]), L0=xf[5] - dL, Lf=xf[5], m0_kg=prob.m0_kg, c_kms=prob.isp_s * G0 / 1000,
                     time_mode="free_t0", tf_s=0.0, eph_km=eph, eph_t0_s=t0, eph_h_s=h, eph_mu=mus,
                     j2r2_km2=J2_EARTH * R_EARTH**2, name="geocentric")


def selenocentric_leg_reversed(prob: LunarProblem, dL: float, m_l1_kg: float, eml=None) -> LegSpec:
    """The selenocentric leg integrated backward, from the lunar orbit (arrival, time free, p_t = 0,
    p_m = 0, mass unknown) to EML1 (t_L1, mass m_l1_kg): the same boundary-value problem as
    ``selenocentric_leg`` with the roles of the ends swapped, so that, like the geocentric leg, the
    strongly perturbed neighbourhood of L1 is at the end of the integration. dL < 0 is the range."""
    eml = eml or eml1_state(prob.epoch_utc, prob.time_scale)
    x_l1 = eml.mee_sel
    xt, _ = target_orbit_mee(prob)
    eph, t0, h, mus = _tables(eml.jd_tdb, 5.0, 200.0, "moon")
    return LegSpec(mu=MU_MOON, x0=xt, xf=tuple(x_l1[:5]), L0=x_l1[5] - dL, Lf=x_l1[5], m0_kg=m_l1_kg, c_kms=prob.isp_s * G0 / 1000,
                     time_mode="free_t0", tf_s=0.0, eph_km=eph, eph_t0_s=t0, eph_h_s=h, eph_mu=mus, j2r2_km2=0.0,
                     name="selenocentric (reversed)", mass_at_end=True)


def selenocentric_leg(prob: LunarProblem, dL: float, m0_kg: float, eml=None, gamma=None) -> LegSpec:
    """The selenocentric leg from EML1 (or, with ``gamma``, from the point -gamma r_M moving with
    -gamma v_M on the same Moon-Earth line: gamma < gamma1 is on the Moon's side of L1; used to reach
    the L1 start by continuation)."""
    eml = eml or eml1_state(prob.epoch_utc, prob.time_scale)
    if gamma is None:
        x0 = eml.mee_sel
    else:
        k = gamma / eml.gamma
        x0 = tuple(float(v) for v in cartesian_to_mee(k * eml.r_sel, k * eml.v_sel, MU_MOON))
    xf, _ = target_orbit_mee(prob)
    eph, t0, h, mus = _tables(eml.jd_tdb, 5.0, 200.0, "moon")
    return LegSpec(mu=MU_MOON, x0=tuple(x0[:5]), xf=xf, L0=x0[5], Lf=x0[5] + dL, m0_kg=m0_kg, c_kms=prob.isp_s * G0 / 1000,
                     time_mode="free_tf", t0_s=0.0, eph_km=eph, eph_t0_s=t0, eph_h_s=h, eph_mu=mus, j2r2_km2=0.0,
                     du_km=x0[0], name="selenocentric")


def selenocentric_start(eml, gamma):
    """MEE (p km, e_x, e_y, i_x, i_y), shape (5, n), of the start -gamma r_M moving with -gamma v_M on the
    Moon-Earth line (``selenocentric_leg(gamma=...)``) for an array of gamma, analytic in gamma (complex
    gamma gives the complex-step derivative): the state is EML1's scaled by k = gamma/gamma1, so h scales
    as k^2, p as k^4 and the eccentricity vector (v x h)/mu - r/|r| as k^3 (v x h)/mu - (cos L, sin L) in
    the equinoctial frame; the plane and the true longitude L stay those of EML1."""
    p1, ex1, ey1, ix, iy, L = (float(x) for x in cartesian_to_mee(eml.r_sel, eml.v_sel, MU_MOON))
    k = np.atleast_1d(np.asarray(gamma)) / eml.gamma
    one = np.ones_like(k)
    cl, sl = math.cos(L), math.sin(L)
    return np.stack([k**4 * p1, k**3 * (ex1 + cl) - cl, k**3 * (ey1 + sl) - sl, ix * one, iy * one])


def _plane_normal(x):
    """Unit normal of the orbit plane of MEE (p, e_x, e_y, i_x, i_y): P x Q of the perifocal basis."""
    _, _, inc, raan, argp, _ = mee_to_classical(*x[:5], 0.0)
    P, Q = perifocal_basis(np.atleast_1d(inc), np.atleast_1d(raan), np.atleast_1d(argp))
    return np.cross(P[0], Q[0])


def transfer_time_guess(mu, a0, af, di_rad, m0, thrust_n, c_kms):
    """Duration (s) of a constant-thrust transfer between circular orbits of radii a0, af whose planes are
    di apart: Edelbaum's dv = sqrt(v0^2 + vf^2 - 2 v0 vf cos(pi di / 2)) and the rocket equation."""
    v0, vf = math.sqrt(mu / a0), math.sqrt(mu / af)
    dv = math.sqrt(max(v0 * v0 + vf * vf - 2 * v0 * vf * math.cos(0.5 * math.pi * di_rad), 0.0))
    return m0 * c_kms * 1000.0 / thrust_n * (1.0 - math.exp(-dv / c_kms))


SC_TIME_FACTORS = (1.0, 1.1, 1.2, 1.05, 1.3)
"""Multiples of the Edelbaum duration tried, in this order, as the fixed arrival epoch of stage 1 of
``solve_selenocentric_timed`` (the OM -> Tmin homotopy from EML1 does not converge from every epoch:
at 0.2 N to the circular orbit it fails at 0.95 and 1.0 and converges at 1.05 and 1.1)."""
SC_KNEE_ITER = 8
"""Secant steps on T_min at the knee as a function of the range (``solve_selenocentric_timed``)."""


def final_pt(leg, z_tmin, rtol):
    """p_t(Kf) (scaled) of a Tmin solution of a leg (0 where the arrival time is free and solved)."""
    return float(Shooter(Problem(leg, mode=D.MODE_TMIN, rtol=rtol, atol=rtol)).final_state(z_tmin)[D.I_PT])


def solve_selenocentric_timed(prob: LunarProblem, m_l1_kg: float, dL_guess: float, eml=None, log=None, history=None):
    """The selenocentric leg from EML1 reached through the arrival epoch held fixed first.

    1. Tmin with both epochs fixed at the spiral-formula range and the Edelbaum duration
       (``transfer_time_guess``): from EML1 this converges where the free-arrival OM problem does not
       (the free arrival time lets the extremals linger near L1, where the continuation folds);
    2. ``arrival.release_arrival_time``: the arrival epoch is moved to where p_t(Kf) = 0 ("free": then the
       outer problem in the range, ``solve_range_for_thrust``), or, where T_min(t_f) has no stationary
       point before its inflection, to that inflection ("knee": then a secant on T_min at the knee as a
       function of the range, each step moving the range at the epoch of the last knee and finding the
       knee again nearby, until T_min is within 1e-4 of T*; last, the range for T* exactly at the epoch
       of the last knee). Where a pair of free-arrival roots appears beside the knee on the way and
       its range continuation folds before T*, the knee is followed through the roots (``knee_sign``).
    Returns (tmin result of stage 1, result with T = T* or None, kind, p_t(Kf) scaled)."""
    eml = eml or eml1_state(prob.epoch_utc, prob.time_scale)
    hist = history if history is not None else []
    c = prob.isp_s * G0 / 1000
    xt, at = target_orbit_mee(prob)
    di = math.acos(max(-1.0, min(1.0, float(np.dot(_plane_normal(eml.mee_sel), _plane_normal(xt))))))
    tf = transfer_time_guess(MU_MOON, eml.selenocentric["a"], at, di, m_l1_kg, prob.thrust_n, c)

    def timed(dL, tf_s):
        return replace(selenocentric_leg(prob, dL, m_l1_kg, eml), time_mode="fixed", tf_s=tf_s)

    tf0 = tf
    for fac in SC_TIME_FACTORS:
        tf = fac * tf0
        r0 = solve_tmin(timed(dL_guess, tf), rtol=prob.rtol)
        hist += _prefix(r0.history, "selenocentric/timed")
        if log:
            log(f"selenocentric, arrival fixed at {tf / DAY:.3f} d: T_min({dL_guess / (2 * math.pi):.4f} rev) = {r0.thrust_n:.6f} N [{r0.message}]")
        if r0.success:
            break
    if not r0.success:
        return r0, None, None, float("nan")
    steps = []

    def knee(dL, tf, z, nearest=False, knee_sign=None):
        z, tf_new, kind, pt, msg, _ = release_arrival_time(timed(dL, tf), z, rtol=prob.rtol, history=steps, nearest=nearest,
                                                             knee_sign=knee_sign)
        hist.extend(_prefix(steps, "selenocentric/arrival time"))
        steps.clear()
        if log:
            log(f"selenocentric, {dL / (2 * math.pi):.5f} rev: arrival {kind or 'not found'} at {tf_new / DAY:.4f} d (p_t = {pt:.3g}) [{msg}]")
        return z, tf_new, kind, pt

    def fixed_thrust_free(dL, z):
        r1 = solve_range_for_thrust(selenocentric_leg(prob, dL, m_l1_kg, eml), prob.thrust_n, z, anchor="initial", rtol=prob.rtol)
        hist.extend(_prefix(r1.history, "selenocentric/range"))
        return r0, r1, "free", final_pt(selenocentric_leg(prob, r1.dL, m_l1_kg, eml), r1.z, prob.rtol)

    dL = dL_guess
    z, tf, kind, pt = knee(dL, tf, np.array(r0.z))
    if kind is None:
        return r0, None, None, pt
    if kind == "free":
        return fixed_thrust_free(dL, z)
    # secant on T_knee(dL) = T* (T dL ~ const for the first step), the range moved at the fixed epoch of
    # the last knee and the knee then found again
    fu = Scaled(timed(dL, tf)).fu_n
    Tt = prob.thrust_n / fu
    pts = [(dL, z[7])]
    knee_sign = None  # set once a free-arrival root near the knee has failed to carry the range to T*
    first_sign = 1.0 if pt >= 0 else -1.0
    for _ in range(SC_KNEE_ITER):
        (d1, T1) = pts[-1]
        if abs(T1 - Tt) < 1e-4 * Tt:
            break
        dn = d1 * T1 / Tt if len(pts) == 1 else d1 + (Tt - T1) * (d1 - pts[-2][0]) / (T1 - pts[-2][1])
        sh = Shooter(Problem(timed(d1, tf), mode=D.MODE_TMIN, rtol=RTOL_PATH, atol=RTOL_PATH, anchor="initial"), param="range")
        rc = continuation(sh, z, d1, dn, stage="range/continuation", history=steps, tol=TOL_PATH, dstep0=0.25)
        hist.extend(_prefix(steps, "selenocentric/range"))
        steps.clear()
        if not rc.success:
            return r0, None, None, pt
        zc = rc.x
        zk, tfk, kind, ptk = knee(dn, tf, zc, nearest=True, knee_sign=knee_sign)
        if kind == "free":
            res = fixed_thrust_free(dn, zk)
            if res[1].success:
                return res
            # a root pair beside the knee that folds away before T*: follow the knee through it
            knee_sign = first_sign
            zk, tfk, kind, ptk = knee(dn, tf, zc, nearest=True, knee_sign=knee_sign)
        if kind is None:
            return r0, None, None, ptk
        z, tf, pt = zk, tfk, ptk
        pts.append((dn, z[7]))
    dL = pts[-1][0]
    r1 = solve_range_for_thrust(timed(dL, tf), prob.thrust_n, z, anchor="initial", rtol=prob.rtol, max_step_rev=0.05)
    hist += _prefix(r1.history, "selenocentric/range")
    if log:
        log(f"selenocentric, arrival at the knee, {tf / DAY:.4f} d: range for {prob.thrust_n} N = {r1.revs:.5f} rev [{r1.message}]")
    if not r1.success:
        return r0, r1, None, pt
    return r0, r1, "knee", final_pt(timed(r1.dL, tf), r1.z, prob.rtol)


def _prefix(hist, name):
    return [Step(f"{name}:{h.stage}", h.tau, h.iteration, h.residual_norm, h.residual_max, h.step, h.unknowns) for h in hist]


def solve_leg_at_thrust(leg_at, dL0, thrust_n, anchor, sp=1.0, rtol=1e-11, log=None):
    """T_min at the guessed range dL0 (OM -> Tmin), then the range at which T_min = thrust_n.
    leg_at(dL) builds the leg. Returns (tmin result at dL0, fixed-thrust result)."""
    leg = leg_at(dL0)
    r0 = solve_tmin(leg, sp=sp, rtol=rtol)
    if log:
        log(f"{leg.name}: T_min({dL0 / (2 * math.pi):.4f} rev) = {r0.thrust_n:.6f} N [{r0.message}]")
    if not r0.success:
        return r0, None
    r1 = solve_range_for_thrust(leg, thrust_n, r0.z, anchor=anchor, sp=sp, rtol=rtol)
    if log:
        log(f"{leg.name}: range for {thrust_n} N = {r1.revs:.5f} rev [{r1.message}]")
    return r0, r1


SC_START_REVS = (3.0, 4.0, 2.5, 5.0, 2.0, 6.0)
"""Short selenocentric ranges (rev) tried, in this order, when the spiral-formula range does not solve:
from EML1 the OM family, continued in the perturbations, reaches the full model only for short ranges
(up to ~5 rev; see the module doc), and the outer problem then moves the range to T*."""


def solve_selenocentric(prob: LunarProblem, m_l1_kg: float, dL_guess: float, eml=None, log=None, history=None):
    """The selenocentric leg from EML1 with T_min = T*: first through the fixed arrival epoch
    (``solve_selenocentric_timed``), then, if that fails, with the arrival free from the spiral-formula
    range dL_guess and from each of ``SC_START_REVS`` until one solves. Returns (tmin result, fixed-thrust
    result or None, arrival condition "free"/"knee"/None, p_t(Kf) scaled) of the last attempt; every
    attempt's steps go to ``history``."""
    eml = eml or eml1_state(prob.epoch_utc, prob.time_scale)
    hist = history if history is not None else []
    s0, s1, kind, pt = solve_selenocentric_timed(prob, m_l1_kg, dL_guess, eml, log=log, history=hist)
    if s1 is not None and s1.success:
        return s0, s1, kind, pt

    def leg_at(dL):
        return selenocentric_leg(prob, dL, m_l1_kg, eml)

    for dL in (dL_guess, *(2 * math.pi * r for r in SC_START_REVS)):
        s0, s1 = solve_leg_at_thrust(leg_at, dL, prob.thrust_n, "initial", rtol=prob.rtol, log=log)
        hist += _prefix(s0.history, "selenocentric")
        if s1 is not None:
            hist += _prefix(s1.history, "selenocentric")
            if s1.success:
                return s0, s1, "free", final_pt(leg_at(s1.dL), s1.z, prob.rtol)
    return s0, s1, None, float("nan")


def solve_lunar(prob: LunarProblem, log=None) -> LunarResult:
    """The two legs and the outer problem; a pure function of ``prob``."""
    eml = eml1_state(prob.epoch_utc, prob.time_scale)
    x0, a0 = initial_orbit_mee(prob)
    xt, at = target_orbit_mee(prob)
    hist = []
    dL_gc = spiral_range_guess(MU_EARTH, a0, eml.geocentric["a"], prob.m0_kg, prob.thrust_n)
    g0, g1 = solve_leg_at_thrust(lambda dL: geocentric_leg(prob, dL, eml), dL_gc, prob.thrust_n, "final", rtol=prob.rtol, log=log)
    hist += _prefix(g0.history, "geocentric")
    nan = float("nan")
    if g1 is None or not g1.success:
        if g1 is not None:
            hist += _prefix(g1.history, "geocentric")
        return LunarResult(2, "geocentric leg: " + (g1.message if g1 else g0.message), prob, g1 or g0, None, nan, nan, tuple(hist))
    if log:
        log(f"geocentric leg: {g1.revs:.5f} rev, {g1.duration_s / DAY:.3f} d, {g1.final_mass_kg:.3f} kg at EML1")
    hist += _prefix(g1.history, "geocentric")
    L0 = eml.mee_geo[5] - g1.dL
    nu0 = math.degrees((L0 - math.atan2(x0[2], x0[1])) % (2 * math.pi))
    m_l1 = g1.final_mass_kg
    dL_sc = spiral_range_guess(MU_MOON, eml.selenocentric["a"], at, m_l1, prob.thrust_n)
    s0, s1, arrival, pt = solve_selenocentric(prob, m_l1, dL_sc, eml, log=log, history=hist)
    Lf = eml.mee_sel[5] + abs(s1.dL if s1 is not None else s0.dL)
    lp_t = math.atan2(xt[2], xt[1]) if math.hypot(xt[1], xt[2]) > 0 else math.atan2(xt[4], xt[3])
    nuf = math.degrees((Lf - lp_t) % (2 * math.pi))
    if s1 is None or not s1.success:
        return LunarResult(3, "selenocentric leg: " + (s1.message if s1 else s0.message), prob, g1, s1 or s0, nu0, nuf, tuple(hist))
    return LunarResult(0, "converged", prob, g1, s1, nu0, nuf, tuple(hist), arrival, pt)


def solve_geocentric(prob: LunarProblem, log=None):
    """Only the geocentric leg of the example (initial orbit -> EML1) with T_min = T*: a dict of its
    range (rev), duration, mass at EML1, departure epoch and true anomaly, and the LegResult."""
    eml = eml1_state(prob.epoch_utc, prob.time_scale)
    x0, a0 = initial_orbit_mee(prob)
    dL = spiral_range_guess(MU_EARTH, a0, eml.geocentric["a"], prob.m0_kg, prob.thrust_n)
    g0, g1 = solve_leg_at_thrust(lambda d: geocentric_leg(prob, d, eml), dL, prob.thrust_n, "final", rtol=prob.rtol, log=log)
    res = g1 if g1 is not None else g0
    ok = g1 is not None and g1.success
    out = {"thrust_N": prob.thrust_n, "converged": ok, "message": res.message,
           "revs_geocentric": res.revs if ok else None, "duration_days": res.duration_s / DAY if ok else None,
           "mass_at_eml1_kg": res.final_mass_kg if ok else None,
           "departure_days_before_eml1": -res.t0_s / DAY if ok else None,
           "nu0_deg": math.degrees((eml.mee_geo[5] - res.dL - math.atan2(x0[2], x0[1])) % (2 * math.pi)) if ok else None}
    return out, res
