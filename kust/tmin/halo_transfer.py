"""Minimum-thrust transfers from a high circular Earth orbit to the manifolds of Earth-Moon halo orbits
(the Table 3 problem of Ivanyukhin, Petukhov & Sung (2022)).

The trajectory: a thrust arc (the Tmin leg) from the circular orbit r = 42164 km, i = 51.8 deg
(Isp = 1770 s) to a manifold entry state, then a coast of Delta t_c on the manifold to the halo orbit,
reached at 2026-04-12 00:00 UTC. The angular range of the thrust arc is the paper's N_rev (fixed range,
free departure time, arrival at the entry epoch fixed; the geocentric Tmin machinery of ``solver``
with the Moon and Sun (DE421) and the Earth's J2, as on the geocentric leg of ``lunar``).

Model and choices (the paper states none of them):
- manifold coast (``MANIFOLD_MODEL``): by default in the ephemeris model (Earth, DE421 Moon, Sun;
  ``halo.manifold_point_ephemeris``): the orbit state at a phase, offset by ``eps`` = 1e-6 (scaled,
  position-velocity norm) along the departure direction, placed in the ICRF at the arrival epoch and
  propagated backwards for Delta t_c. There the CR3BP orbit is not periodic and the coast leaves it, also for
  L1HO and L2HO, which are linearly stable in the CR3BP (every Floquet multiplier on the unit circle: no
  stable manifold there). With ``model="cr3bp"``: the CR3BP stable manifold (L1NRHO) or centre direction
  (``halo.departure_direction``), the entry put into the ICRF at the entry epoch (``cr3bp.to_inertial``);
- initial orbit's node: the paper does not give it; ``raan_deg=None`` takes the node whose plane is
  closest to the entry state's osculating plane (the smallest plane change for the given inclination);
- initial mass: Table 3 omits it; T, Delta t_m and mu_k of its Tmin rows imply m0 = T Delta t_m /
  (c (1 - mu_k)) = 1122.7, 1127.0, 1126.4 kg; the default ``M0_KG`` = 1125 kg is their mean (the
  dynamics fix T/m0; mu_k does not depend on m0);
- entry phase and side: ``ENTRY_CHOICE`` (chosen by T_min among the proxy's best entries); with ``search``,
  ``choose_entry`` scans phases of the orbit and both sides and ranks the entry
  states by the Edelbaum velocity change from the initial circular orbit to a circular orbit of the
  entry state's semi-major axis across the plane change (a proxy of the minimum thrust at fixed
  range, T ~ m0 dv / Delta t); the Tmin problem is then solved for the best ``n_candidates`` of them and
  the one with the lowest T_min is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import cr3bp as C
from . import dynamics as D
from . import ephemeris
from . import halo as H
from .. import shooting as SH
from . import solver as S
from .equinoctial import cartesian_to_mee, classical_to_mee
from .model import DAY, G0, J2_EARTH, MU_EARTH, MU_MOON, MU_SUN, R_EARTH
from .timescale import epoch_jd

ARRIVAL_UTC = "2026-04-12T00:00:00"
M0_KG = 1125.0
ISP_S = 1770.0
R0_KM = 42164.0
INC0_DEG = 51.8

TABLE3 = {
    "L1HO": {"coast_days": 96.3, "total_days": 188.391, "thrust_days": 92.091, "revs": 36.25603, "thrust_N": 0.2678, "mu_k": 0.89066},
    "L1NRHO": {"coast_days": 103.8, "total_days": 198.614, "thrust_days": 94.814, "revs": 36.325873, "thrust_N": 0.2688, "mu_k": 0.88744},
    "L2HO": {"coast_days": 21.3, "total_days": 115.177, "thrust_days": 93.877, "revs": 35.79731, "thrust_N": 0.2711, "mu_k": 0.88753},
}
"""Table 3 of the paper, Tmin rows (for the inputs Delta t_c and N_rev, and for comparison)."""

EPS_STABLE = 1e-6
EPS_CENTER = 1e-6
MANIFOLD_MODEL = {"L1HO": "ephemeris", "L1NRHO": "ephemeris", "L2HO": "ephemeris"}
"""Model of the manifold coast per orbit (``make_entry``): the ephemeris model (Earth, DE421 Moon, Sun) for all
three. In the CR3BP, L1HO and L2HO are linearly stable (no stable manifold; a centre offset stays on the
orbit), and the CR3BP entry of L1NRHO costs 1.4 % more thrust than the ephemeris one (docs/tmin_halo.md)."""
ENTRY_CHOICE = {"L1HO": (0.25, 1), "L1NRHO": (0.28125, 1), "L2HO": (0.0, 1)}
"""Entry (phase, side) per orbit, chosen by T_min itself among the proxy's best entries of the ephemeris coast
(docs/tmin_halo.md lists the candidates solved; L2HO: the entry tried most, whose leg does not converge);
the side does not matter there (the coast's departure
from the orbit is driven by the model, not by the 1e-6 offset). ``search`` ranks all of them by the proxy instead."""


@dataclass(frozen=True)
class HaloTransferProblem:
    orbit: str = "L1NRHO"
    coast_days: float | None = None  # default: Table 3
    revs: float | None = None  # default: Table 3
    m0_kg: float = M0_KG
    isp_s: float = ISP_S
    r0_km: float = R0_KM
    inc0_deg: float = INC0_DEG
    raan_deg: float | None = None  # None: closest to the entry plane
    arrival_utc: str = ARRIVAL_UTC
    phase: float | None = None  # None: chosen (choose_entry)
    side: int | None = None
    eps: float | None = None
    model: str | None = None  # manifold coast model: "cr3bp" or "ephemeris" (None: MANIFOLD_MODEL)
    n_phases: int = 64
    n_candidates: int = 1
    search: bool = False  # True: rank phases x sides by the proxy (choose_entry); False: ENTRY_CHOICE where given
    kepler_first: bool = True  # try solve_leg_kepler_first where solve_leg fails (L2HO)
    rtol: float = 1e-11

    def table(self):
        return TABLE3[self.orbit]

    @property
    def coast(self):
        return self.table()["coast_days"] if self.coast_days is None else self.coast_days

    @property
    def n_rev(self):
        return self.table()["revs"] if self.revs is None else self.revs


@dataclass(frozen=True)
class Entry:
    """A manifold entry state: the manifold point (scaled, synodic), its geocentric ICRF state (km, km/s)
    and MEE at the entry epoch (TDB JD), and the proxy dv (km/s) of ``choose_entry``."""

    point: H.ManifoldPoint
    jd_tdb: float
    rv: np.ndarray
    mee: tuple
    a_km: float
    inc_deg: float
    proxy_dv_kms: float


@dataclass(frozen=True)
class HaloTransferResult:
    status: int
    message: str
    problem: HaloTransferProblem
    orbit: H.HaloOrbit
    entry: Entry | None
    leg: S.LegResult | None
    raan_deg: float
    candidates: tuple = ()
    history: tuple = field(repr=False, default=())

    @property
    def success(self):
        return self.status == 0

    def summary(self):
        ok = self.leg is not None and self.leg.success
        tm = self.leg.duration_s / DAY if ok else None
        m0 = self.problem.m0_kg
        return {
            "orbit": self.problem.orbit,
            "thrust_N": self.leg.thrust_n if ok else None,
            "mu_k": self.leg.final_mass_kg / m0 if ok else None,
            "thrust_days": tm,
            "coast_days": self.problem.coast,
            "total_days": tm + self.problem.coast if ok else None,
            "revs": self.leg.revs if ok else self.problem.n_rev,
            "converged": ok,
            "m0_kg": m0,
            "accel_mm_s2": self.leg.thrust_n / m0 * 1e3 if ok else None,
            "entry_phase": self.entry.point.phase if self.entry else None,
            "entry_side": self.entry.point.side if self.entry else None,
            "entry_kind": self.entry.point.kind if self.entry else None,
            "manifold_model": self.entry.point.model if self.entry else None,
            "entry_a_km": self.entry.a_km if self.entry else None,
            "entry_inc_deg": self.entry.inc_deg if self.entry else None,
            "raan0_deg": self.raan_deg if math.isfinite(self.raan_deg) else None,
            "period_days": self.orbit.period_days,
            "jacobi_kms2": self.orbit.jacobi_kms2,
            "floquet_max": self.orbit.floquet_max,
            "n_newton": self.leg.n_newton if self.leg else None,
            "n_integrations": self.leg.n_integrations if self.leg else None,
        }

    def history_dict(self):
        return {"summary": self.summary(), "message": self.message, "steps": [h.as_dict() for h in self.history]}


def _edelbaum(mu, a0, af, di):
    v0 = math.sqrt(mu / a0)
    vf = math.sqrt(mu / af) if af > 0 else 0.0
    return math.sqrt(max(v0 * v0 + vf * vf - 2 * v0 * vf * math.cos(0.5 * math.pi * di), 0.0))


def best_raan(inc_rad, h_unit):
    """Node of a plane of inclination inc closest to the plane with unit normal h_unit: the normal
    (sin i sin W, -sin i cos W, cos i) is nearest to h_unit when W = atan2(h_x, -h_y)."""
    return math.atan2(h_unit[0], -h_unit[1]) % (2 * math.pi)


def _plane_angle(inc, raan, h_unit):
    n = np.array([math.sin(inc) * math.sin(raan), -math.sin(inc) * math.cos(raan), math.cos(inc)])
    return math.acos(max(-1.0, min(1.0, float(np.dot(n, h_unit)))))


def entry_epoch_jd(prob: HaloTransferProblem) -> float:
    return epoch_jd(prob.arrival_utc, "tdb") - prob.coast


def make_entry(prob: HaloTransferProblem, orbit: H.HaloOrbit, phase, side, direction=None, frame=None) -> Entry:
    jd = entry_epoch_jd(prob)
    frame = frame or C.frame_at(jd)
    d = direction or H.departure_direction(orbit)
    eps = prob.eps if prob.eps is not None else (EPS_STABLE if d[0] == "stable" else EPS_CENTER)
    model = prob.model or MANIFOLD_MODEL[prob.orbit]
    if model == "ephemeris":
        pt = H.manifold_point_ephemeris(orbit, phase, side, prob.coast, jd + prob.coast, eps=eps, direction=d)
        rv = pt.rv_entry
    else:
        pt = H.manifold_point(orbit, phase, side, prob.coast, eps=eps, direction=d)
        rv = C.to_inertial(pt.entry, frame)
    r, v = rv[:3], rv[3:]
    h = np.cross(r, v)
    hu = h / np.linalg.norm(h)
    eng = 0.5 * v @ v - MU_EARTH / np.linalg.norm(r)
    a = -MU_EARTH / (2 * eng)
    inc0 = math.radians(prob.inc0_deg)
    raan = best_raan(inc0, hu) if prob.raan_deg is None else math.radians(prob.raan_deg)
    di = _plane_angle(inc0, raan, hu)
    dv = _edelbaum(MU_EARTH, prob.r0_km, a, di) if a > 0 else float("inf")
    mee = tuple(float(x) for x in cartesian_to_mee(r, v, MU_EARTH))
    return Entry(pt, jd, rv, mee, float(a), math.degrees(math.acos(hu[2])), float(dv))


def choose_entry(prob: HaloTransferProblem, orbit: H.HaloOrbit):
    """Entry candidates over ``n_phases`` phases and both sides, sorted by the proxy dv (km/s); trajectories
    that pass within 1.2 Earth radii of the Earth on the coast are dropped."""
    jd = entry_epoch_jd(prob)
    frame = C.frame_at(jd)
    d = H.departure_direction(orbit)
    phase, side = prob.phase, prob.side
    if phase is None and not prob.search and prob.orbit in ENTRY_CHOICE and (prob.model or MANIFOLD_MODEL[prob.orbit]) == MANIFOLD_MODEL[prob.orbit]:
        phase, side = ENTRY_CHOICE[prob.orbit]
    phases = [phase] if phase is not None else list(np.arange(prob.n_phases) / prob.n_phases)
    sides = [side] if side is not None else [1, -1]
    out = []
    for ph in phases:
        for sd in sides:
            e = make_entry(prob, orbit, ph, sd, d, frame)
            if e.point.status != 0 or e.point.min_r_earth * C.L_KM < 1.2 * R_EARTH:
                continue
            out.append(e)
    out.sort(key=lambda e: e.proxy_dv_kms)
    return out


def transfer_leg(prob: HaloTransferProblem, entry: Entry, raan_rad: float) -> S.LegSpec:
    """The Tmin leg: circular orbit (r0, i0, node) -> the entry state's osculating orbit at the entry epoch,
    range N_rev revolutions ending at the entry's true longitude, departure time free. Epochs in s from
    the entry epoch; Moon and Sun from DE421, the Earth's J2."""
    x0 = tuple(float(v) for v in classical_to_mee(prob.r0_km, 0.0, math.radians(prob.inc0_deg), raan_rad, 0.0, 0.0)[:5])
    dL = 2 * math.pi * prob.n_rev
    jd0 = entry.jd_tdb - EPH_SPAN_DAYS
    _, h, rm, vm, rs, vs = ephemeris.table(jd0, entry.jd_tdb + 2.0, 0.05)
    eph = np.stack([np.hstack([rm, vm]), np.hstack([rs, vs])])
    xf = entry.mee
    return S.LegSpec(mu=MU_EARTH, x0=x0, xf=tuple(xf[:5]), L0=xf[5] - dL, Lf=xf[5], m0_kg=prob.m0_kg, c_kms=prob.isp_s * G0 / 1000,
                     time_mode="free_t0", tf_s=0.0, eph_km=eph, eph_t0_s=(jd0 - entry.jd_tdb) * DAY, eph_h_s=h * DAY,
                     eph_mu=(MU_MOON, MU_SUN), j2r2_km2=J2_EARTH * R_EARTH**2, name="halo transfer")


def _prefix(hist, name):
    return [S.Step(f"{name}:{h.stage}", h.tau, h.iteration, h.residual_norm, h.residual_max, h.step, h.unknowns) for h in hist]


EPH_SPAN_DAYS = 400.0
"""Days before the entry epoch covered by the Moon and Sun tables of the leg: the Keplerian first stage of the OM
homotopy may run far longer than the final leg (221 d to an L2HO entry), and beyond the table the
interpolation would extrapolate."""

FREE_NEWTON_FIRST_ITER = 8
"""Newton iterations on the free-departure problem straight from the fixed-duration solution before
``release_departure`` is used instead."""

FIXED_TIME_FACTORS = (0.92, 1.0, 0.85)
"""Multiples of the OM duration tried, in this order, as the fixed duration of the first Tmin stage of
``solve_leg`` (the first that converges is used)."""


def solve_leg(leg: S.LegSpec, rtol=1e-11, log=None):
    """T_min of the halo-transfer leg (free departure time, fixed range and arrival), in three stages:
    1. OM with the departure time free (``solver.solve_om``): its duration D_OM;
    2. Tmin with both epochs fixed, the duration a multiple of D_OM (``FIXED_TIME_FACTORS``): from the
       OM costates the residual homotopy converges there, where the free-departure homotopy folds
       (at 36 revolutions to an eccentric, inclined entry orbit it stalls at tau ~ 0.9);
    3. Newton on the free-departure problem (p_t(0) = 0, t(0) unknown) from that solution, at most
       ``FREE_NEWTON_FIRST_ITER`` iterations (it converges where T_min(t_0) is flat: L1HO);
    4. otherwise ``release_departure`` (the fixed-epoch family followed in the duration to p_t(0) = 0:
       L1NRHO, 106.7 -> 98.1 d) and Newton on the free-departure problem from there;
    then polished at ``rtol``. Returns (LegResult, history)."""
    hist = []
    sh_om, z_om, conv, msg, n = S.solve_om(leg, 1.0, history=hist, rtol=rtol)
    if not conv or not np.all(np.isfinite(z_om)):
        if log:
            log(f"  OM: {msg}")
        return None, hist
    d_om = -float(z_om[6]) * sh_om.sc.tu
    if log:
        log(f"  OM: {msg}, duration {d_om / DAY:.3f} d")
    rp = max(rtol, S.RTOL_PATH)
    co = S.Shooter(S.Problem(leg, mode=D.MODE_TMIN, rtol=rp, atol=rp))
    sh = S.Shooter(S.Problem(leg, mode=D.MODE_TMIN, rtol=rtol, atol=rtol))
    last = None
    for fac in FIXED_TIME_FACTORS:
        lf = replace(leg, time_mode="fixed", t0_s=-fac * d_om, tf_s=0.0)
        r = S.solve_tmin(lf, rtol=rtol)
        hist += _prefix(r.history, f"fixed duration {fac * d_om / DAY:.3f} d")
        if log:
            log(f"  Tmin, duration fixed at {fac * d_om / DAY:.3f} d: {r.thrust_n:.6f} N [{r.message}]")
        if not r.success:
            last = r
            continue
        steps = []
        z = np.array(r.z, dtype=float)
        z[6] = -fac * d_om / co.sc.tu
        z, ok, it, nrm = S.newton(co, z, 1.0, tol=S.TOL_PATH, max_iter=FREE_NEWTON_FIRST_ITER, stage="free departure", history=steps)
        if not ok:
            # T_min(t_0) is not flat enough there: follow the fixed-epoch family to p_t(0) = 0 first
            z, d_rel, ok_rel, n_rel = release_departure(lf, r.z, fac * d_om, rtol=rtol, history=steps, log=log)
            if log:
                log(f"  departure released: {d_rel / DAY:.3f} d [{'ok' if ok_rel else 'stopped'} after {n_rel} steps]")
            z, ok, it, nrm = S.newton(co, z, 1.0, tol=S.TOL_PATH, max_iter=25, stage="free departure", history=steps)
        if ok:
            z, ok, it2, nrm = S.newton(sh, z, 1.0, tol=1e-10, max_iter=12, stage="free departure/polish", history=steps)
        hist += steps
        if log:
            log(f"  Tmin, departure free: {z[7] * sh.sc.fu_n:.6f} N, {-z[6] * sh.sc.tu / DAY:.3f} d [{'converged' if ok else f'|f| = {nrm:.3g}'}]")
        res = _leg_result(sh, z, 0 if ok else 4, "converged" if ok else f"free departure: Newton stopped at |f| = {nrm:.3g}", hist,
                          co.n_integrations + r.n_integrations + sh_om.n_integrations)
        if ok:
            return res, hist
        last = res
    return last, hist


RELEASE_MAX_STEP = 0.06
"""Largest change of the fixed thrust-phase duration per step of ``release_departure`` (fraction of the
starting duration)."""


def release_departure(leg: S.LegSpec, z, dur_s, rtol=1e-11, history=None, max_steps=24, log=None):
    """From a Tmin solution z with both epochs fixed (duration ``dur_s``, arrival at t = 0) to the free-departure
    point p_t(0) = 0 (dT_min/dt_0 = 0). The fixed-epoch family is followed in the duration, each point by
    Newton from the previous ones (secant predictor), in the direction in which T_min decreases: a secant
    step on p_t(0) (the unknown z[6] of the fixed-epoch problem) where it points that way, otherwise a step
    of 1-6 % of the duration (grown on success, halved on failure), until p_t(0) changes sign; then regula
    falsi in that bracket. Returns (z with z[6] = t(0) scaled, duration s, converged, steps)."""
    hist = history if history is not None else []
    rp = max(rtol, S.RTOL_PATH)
    tu, fu = S.Scaled(leg).tu, S.Scaled(leg).fu_n

    def solve_at(d, zg):
        lf = replace(leg, time_mode="fixed", t0_s=-d, tf_s=0.0)
        co = S.Shooter(S.Problem(lf, mode=D.MODE_TMIN, rtol=rp, atol=rp))
        zz, ok, it, nrm = S.newton(co, zg, 1.0, tol=S.TOL_PATH, max_iter=25, stage=f"release departure {d / DAY:.3f} d", history=hist)
        return np.array(zz, dtype=float), ok

    def as_free(zz, d):
        zz = np.array(zz, dtype=float)
        zz[6] = -d / tu
        return zz

    pts = [(float(dur_s), np.array(z, dtype=float))]
    z1, ok = None, False
    for frac in (0.005, 0.0015, 0.0005):
        d1 = dur_s * (1 - frac)
        z1, ok = solve_at(d1, pts[0][1])
        if ok:
            break
    if not ok:
        return as_free(pts[0][1], dur_s), dur_s, False, 1
    pts.append((d1, z1))
    down = 1.0 if z1[7] > pts[0][1][7] else -1.0  # the duration direction of decreasing T_min
    step = 0.01 * dur_s
    n = 1
    bracket = None
    logged = 0
    while n < max_steps:
        n += 1
        (da, za), (db, zb) = pts[-2], pts[-1]
        pa, pb = za[6], zb[6]
        if log and len(pts) > logged:
            logged = len(pts)
            log(f"    release: duration {db / DAY:.3f} d, p_t(0) {pb:.3e}, T {zb[7] * fu:.6f} N")
        if bracket is None and pa * pb <= 0.0:
            bracket = ((da, za), (db, zb))
        if bracket is not None:
            (d0, z0), (d1_, z1_) = bracket
            if abs(d1_ - d0) < 1e-5 * dur_s:
                break
            dn = d1_ - z1_[6] * (d1_ - d0) / (z1_[6] - z0[6])
            zn, ok = solve_at(dn, z0 + (z1_ - z0) * ((dn - d0) / (d1_ - d0)))
            if not ok:
                return as_free(zb, db), db, False, n
            pts.append((dn, zn))
            bracket = ((d0, z0), (dn, zn)) if z0[6] * zn[6] < 0 else ((dn, zn), (d1_, z1_))
            if abs(zn[6]) < 1e-3 * abs(pts[0][1][6]) or abs(dn - pts[-2][0]) < 1e-5 * dur_s:
                break
            continue
        dn = db - pb * (db - da) / (pb - pa) if pb != pa else db + down * step
        if (dn - db) * down <= 0 or abs(dn - db) > step:
            dn = db + down * step
        zn, ok = solve_at(dn, zb + (zb - za) * ((dn - db) / (db - da)))
        if not ok:
            step *= 0.5
            if step < 0.002 * dur_s:
                return as_free(zb, db), db, False, n
            continue
        pts.append((dn, zn))
        step = min(1.5 * step, RELEASE_MAX_STEP * dur_s)
    d, zf = pts[-1]
    return as_free(zf, d), d, True, n


KEPLER_ROUTE_DAYS = 120.0
"""Duration (d) at which ``solve_leg_kepler_first`` turns the perturbations on: a waypoint of the continuation
(the release then finds the free-departure duration itself). Measured on the L2HO leg (Keplerian OM duration
158 d): at 120 d the perturbations go on with T_min almost unchanged (0.27296 -> 0.27292 N) and the free
departure is 0.4 d away; at 95 d they raise T_min from 0.29291 to 0.33452 N and the fixed-epoch family
folds 0.3 d further on."""


def solve_leg_kepler_first(leg: S.LegSpec, rtol=1e-11, log=None, route_days=KEPLER_ROUTE_DAYS):
    """T_min of the leg by a route that keeps the perturbations off until the duration is right (used where
    ``solve_leg`` fails, e.g. to the L2HO entry beyond the Moon, where the OM continuation in the
    perturbations folds at tau = 0.04 from the Keplerian free-departure solution):
    1. OM with the perturbations off, departure free: its duration D_K;
    2. Tmin with the perturbations off, both epochs fixed at 0.92 D_K;
    3. the fixed-epoch Tmin family in the duration to ``route_days`` (perturbations off, ``continue_family``);
    4. the perturbations on (residual continuation in their scale, 0 -> 1) at that duration;
    5. ``release_departure`` and Newton on the free-departure problem.
    Returns (LegResult or None, history)."""
    from .solve import continue_family

    hist = []
    sh0, z0, conv, msg, n = S.solve_om(leg, 0.0, history=hist, rtol=rtol)
    if not conv:
        return None, hist
    tu = sh0.sc.tu
    d_k = -float(z0[6]) * tu / DAY
    if log:
        log(f"  Keplerian OM: duration {d_k:.3f} d")

    def fixed(d):
        return replace(leg, time_mode="fixed", t0_s=-d * DAY, tf_s=0.0)

    d1 = 0.92 * d_k
    r0 = S.solve_tmin(fixed(d1), sp=0.0, rtol=rtol)
    hist += _prefix(r0.history, f"keplerian fixed {d1:.3f} d")
    if log:
        log(f"  Keplerian Tmin at {d1:.3f} d: {r0.thrust_n:.6f} N [{r0.message}]")
    if not r0.success:
        return None, hist
    steps = []
    z, ok, n, msg = continue_family(fixed, d1, route_days, np.array(r0.z), mode=D.MODE_TMIN, sp=0.0, stage="keplerian duration",
                                    history=steps)
    hist += steps
    if log:
        log(f"  Keplerian Tmin family to {route_days:.3f} d: {msg}")
    if not ok:
        return None, hist
    lf = fixed(route_days)
    rp = max(rtol, S.RTOL_PATH)
    co = S.Shooter(S.Problem(lf, mode=D.MODE_TMIN, rtol=rp, atol=rp))
    shf = S.Shooter(S.Problem(lf, mode=D.MODE_TMIN, rtol=rtol, atol=rtol))
    steps = []
    r = SH.continuation(co, z, 0.0, 1.0, stage="tmin/perturbations", history=steps, polish=shf)
    hist += steps
    if log:
        log(f"  Tmin at {route_days:.3f} d, perturbations on: {r.x[7] * co.sc.fu_n:.6f} N [{r.message}]")
    if not r.success:
        return None, hist
    steps = []
    z, d_rel, ok_rel, n_rel = release_departure(lf, r.x, route_days * DAY, rtol=rtol, history=steps, log=log)
    if log:
        log(f"  departure released: {d_rel / DAY:.3f} d [{'ok' if ok_rel else 'stopped'} after {n_rel} steps]")
    cf = S.Shooter(S.Problem(leg, mode=D.MODE_TMIN, rtol=rp, atol=rp))
    sh = S.Shooter(S.Problem(leg, mode=D.MODE_TMIN, rtol=rtol, atol=rtol))
    z, ok, it, nrm = S.newton(cf, z, 1.0, tol=S.TOL_PATH, max_iter=25, stage="free departure", history=steps)
    if ok:
        z, ok, it2, nrm = S.newton(sh, z, 1.0, tol=1e-10, max_iter=12, stage="free departure/polish", history=steps)
    hist += steps
    res = _leg_result(sh, z, 0 if ok else 4, "converged (Keplerian-first route)" if ok else f"free departure: Newton stopped at |f| = {nrm:.3g}",
                      hist, co.n_integrations + shf.n_integrations + cf.n_integrations + r0.n_integrations + sh0.n_integrations)
    return res, hist


def _leg_result(sh, z, status, message, hist, n_int):
    """A LegResult of the free-departure leg from its unknowns z (scaled)."""
    sc = sh.sc
    yf = sh.final_state(z)
    F = sh.residual(z)
    return S.LegResult(status=status, message=message, thrust_n=float(z[7] * sc.fu_n), revs=(sh.prob.leg.Lf - sh.prob.leg.L0) / (2 * math.pi),
                       dL=sh.prob.leg.Lf - sh.prob.leg.L0, t0_s=float(z[6] * sc.tu), tf_s=float(yf[D.I_T] * sc.tu),
                       final_mass_kg=float(yf[D.I_M] * sh.prob.leg.m0_kg), z=tuple(float(v) for v in z), residual=tuple(float(v) for v in F),
                       n_integrations=int(n_int + sh.n_integrations), n_integration_steps=int(sh.n_steps), n_path_steps=0,
                       n_newton=sum(1 for h in hist if h.iteration > 0), history=tuple(hist),
                       leg=sh.prob.leg, z_leg=tuple(float(v) for v in z), sp=1.0)


def solve_halo_transfer(prob: HaloTransferProblem, log=None) -> HaloTransferResult:
    """The halo orbit, the entry choice, and the Tmin leg (``solve_leg``) for each of the best
    ``n_candidates`` entries; the converged one with the lowest T_min is returned."""
    if prob.orbit not in H.ORBITS:
        raise KeyError(prob.orbit)
    orbit = H.halo(prob.orbit)
    if orbit.status != 0:
        return HaloTransferResult(1, "halo orbit: " + orbit.message, prob, orbit, None, None, float("nan"))
    cands = choose_entry(prob, orbit)
    if not cands:
        return HaloTransferResult(2, "no admissible manifold entry state", prob, orbit, None, None, float("nan"))
    hist, tried = [], []
    best, r = None, None
    for e in cands[: max(1, prob.n_candidates)]:
        hu = np.cross(e.rv[:3], e.rv[3:])
        hu /= np.linalg.norm(hu)
        raan = best_raan(math.radians(prob.inc0_deg), hu) if prob.raan_deg is None else math.radians(prob.raan_deg)
        if log:
            log(f"{prob.orbit}: entry phase {e.point.phase:.4f} side {e.point.side:+d} (a {e.a_km:.0f} km, i {e.inc_deg:.2f} deg, "
                f"proxy dv {e.proxy_dv_kms:.4f} km/s), initial node {math.degrees(raan):.3f} deg")
        leg = transfer_leg(prob, e, raan)
        r, h = solve_leg(leg, rtol=prob.rtol, log=log)
        if (r is None or not r.success) and prob.kepler_first:
            if log:
                log("  the direct route failed: Keplerian-first route")
            r2, h2 = solve_leg_kepler_first(leg, rtol=prob.rtol, log=log)
            h = list(h) + _prefix(h2, "keplerian-first")
            if r2 is not None:
                r = r2
        hist += _prefix(h, f"phase {e.point.phase:.4f} side {e.point.side:+d}")
        ok = r is not None and r.success
        tried.append({"phase": e.point.phase, "side": e.point.side, "proxy_dv_kms": e.proxy_dv_kms, "thrust_N": r.thrust_n if ok else None,
                      "thrust_days": r.duration_s / DAY if ok else None, "message": r.message if r is not None else "OM failed"})
        if ok and (best is None or r.thrust_n < best[1].thrust_n):
            best = (e, r, raan)
    if best is None:
        return HaloTransferResult(3, "Tmin leg: " + tried[-1]["message"], prob, orbit, cands[0], r, float("nan"), tuple(tried), tuple(hist))
    e, r, raan = best
    return HaloTransferResult(0, "converged", prob, orbit, e, r, math.degrees(raan), tuple(tried), tuple(hist))
