"""Solved Tmin legs as sampled trajectories: Cartesian position, velocity, mass and thrust direction in time.

``sample(leg, z, sp)`` integrates the plain Tmin problem of a leg (``problem.Shooter``, the perturbation
scale as its parameter) from the unknowns z, records the integrator's accepted points and interpolates
the slowly varying equinoctial elements and costates between them (cubic splines in the auxiliary
longitude K, with the derivatives of the canonical system at those points; the integrator steps at most
0.5 rad in K) onto a fine grid, so the drawn spiral is smooth.
Each sample is converted to Cartesian (km, km/s, the axes of the leg's central body: ICRF) with the
true longitude L = K + L_K; the thrust direction is the optimal one of the minimum-thrust Hamiltonian,
the primer vector (A_r, A_t, A_n1)/|A| in the radial-transversal-normal frame (``dynamics.rhs``), turned
into the same Cartesian axes. The thrust magnitude is the state T (constant on a Tmin leg).

``sample_leg(result)`` does this for a ``solve.LegResult``, which carries the leg as finally solved
(``LegResult.leg``, ``z_leg``, ``sp``). ``lunar_paths`` and ``halo_paths`` assemble everything the
figures of ``kust tmin lunar --plot`` and ``kust tmin halo --plot`` draw (``kust.plot.tmin``): the legs,
the Moon's orbit, EML1, the initial and target orbits, the manifold coast and the halo orbit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import dynamics as D
from .equinoctial import mee_to_cartesian
from .model import DAY
from .problem import LegSpec, Problem, Shooter

PER_REV = 240
"""Samples per revolution of the fine grid of ``sample``."""


@dataclass(frozen=True)
class LegPath:
    """A sampled leg (n points, in increasing time): t_s seconds from the leg's reference epoch; r_km, v_kms
    (n, 3) about the central body (gravitational parameter mu, km^3/s^2); mass_kg, thrust_n (n,); u (n, 3)
    the unit thrust direction in the same axes; alpha_deg (in-plane angle of the thrust from the
    transversal direction towards the radial one) and beta_deg (out of the osculating plane, towards the
    angular momentum); K (n,) the auxiliary longitude and L (n,) the true longitude, rad (unwrapped)."""

    name: str
    mu: float
    t_s: np.ndarray
    r_km: np.ndarray
    v_kms: np.ndarray
    mass_kg: np.ndarray
    thrust_n: np.ndarray
    u: np.ndarray
    alpha_deg: np.ndarray
    beta_deg: np.ndarray
    K: np.ndarray
    L: np.ndarray

    @property
    def days(self) -> np.ndarray:
        return self.t_s / DAY

    @property
    def revs(self) -> float:
        """The angular range, revolutions of the true longitude."""
        return abs(float(self.L[-1] - self.L[0])) / (2 * math.pi)


def rtn(ix, iy, L):
    """Radial, transversal and normal unit vectors (each (n, 3), Cartesian) of the orbit plane (i_x, i_y) at true longitude L."""
    cl, sl = np.cos(L), np.sin(L)
    a2 = ix * ix - iy * iy
    hk2 = 2.0 * ix * iy
    s2 = 1.0 + ix * ix + iy * iy
    xi = ix * sl - iy * cl
    er = np.stack([cl + a2 * cl + hk2 * sl, sl - a2 * sl + hk2 * cl, 2.0 * xi], axis=-1) / s2[..., None]
    et = np.stack([-sl - a2 * sl + hk2 * cl, cl - a2 * cl - hk2 * sl, 2.0 * (ix * cl + iy * sl)], axis=-1) / s2[..., None]
    en = np.stack([2.0 * iy, -2.0 * ix, 2.0 - s2], axis=-1) / s2[..., None]
    return er, et, en


def primer_rtn(Y, K):
    """The thrust direction components (A_r, A_t, A_n1) of Tmin states Y (n, 18; scaled) at K (n,): the primer
    vector of ``dynamics.rhs`` (not normalised)."""
    p, ex, ey, ix, iy, lk = (Y[:, j] for j in range(6))
    pp, pex, pey, pix, piy, plk = (Y[:, 8 + j] for j in range(6))
    T = Y[:, D.I_THR]
    L = K + lk
    cl, sl = np.cos(L), np.sin(L)
    q = 1.0 + ex * cl + ey * sl
    s2 = 1.0 + ix * ix + iy * iy
    xi = ix * sl - iy * cl
    At = 2.0 * p * pp + ((q + 1.0) * cl + ex) * pex + ((q + 1.0) * sl + ey) * pey
    Ar = q * (sl * pex - cl * pey)
    An = xi * (-ey * pex + ex * pey + plk) + 0.5 * s2 * (cl * pix + sl * piy)
    return Ar, At, An - 0.5 * xi * T * T


def sample(leg: LegSpec, z, sp=1.0, rtol=1e-11, per_rev=PER_REV, name=None) -> LegPath:
    """The Tmin trajectory of ``leg`` from the unknowns z (scaled, ``problem`` layout) at perturbation scale sp,
    on a grid of ``per_rev`` points per revolution (at least the integrator's own points)."""
    from scipy.interpolate import CubicHermiteSpline

    sh = Shooter(Problem(leg, mode=D.MODE_TMIN, rtol=rtol, atol=rtol))
    s, Y, Kf = sh.trajectory(np.asarray(z, dtype=float), sp)
    keep = np.concatenate([[True], np.diff(s) > 0])
    s, Y = s[keep], Y[keep]
    if len(s) < 2 or not np.all(np.isfinite(Y)):
        raise ValueError(f"{leg.name}: the integration from these unknowns failed ({len(s)} point(s) recorded)")
    sc = sh.sc
    dY = np.empty_like(Y)
    out = np.empty(D.NY, dtype=complex)
    for k in range(len(s)):
        D.rhs(Y[k].astype(complex), complex(s[k] * Kf), complex(sp), sh.par, sc.eph, out)
        dY[k] = out.real * Kf
    n = max(len(s), int(math.ceil(per_rev * abs(Kf) / (2 * math.pi))) + 1)
    sf = np.union1d(np.linspace(0.0, s[-1], n), s)
    Yf = CubicHermiteSpline(s, Y, dY, axis=0)(sf)
    K = sf * Kf
    L = K + Yf[:, D.I_LK]
    p = Yf[:, 0] * sc.du
    r, v = mee_to_cartesian(p, Yf[:, 1], Yf[:, 2], Yf[:, 3], Yf[:, 4], L, leg.mu)
    Ar, At, An1 = primer_rtn(Yf, K)
    A = np.sqrt(Ar * Ar + At * At + An1 * An1)
    A = np.where(A > 0, A, 1.0)
    er, et, en = rtn(Yf[:, 3], Yf[:, 4], L)
    u = (Ar / A)[:, None] * er + (At / A)[:, None] * et + (An1 / A)[:, None] * en
    alpha = np.degrees(np.arctan2(Ar, At))
    beta = np.degrees(np.arcsin(np.clip(An1 / A, -1.0, 1.0)))
    t = Yf[:, D.I_T] * sc.tu
    order = np.argsort(t, kind="stable")
    return LegPath(name or leg.name, float(leg.mu), t[order], r[order], v[order], Yf[order, D.I_M] * leg.m0_kg, Yf[order, D.I_THR] * sc.fu_n,
                   u[order], alpha[order], beta[order], K[order], L[order])


def sample_leg(result, rtol=1e-11, per_rev=PER_REV, name=None) -> LegPath:
    """``sample`` of a solved leg (``solve.LegResult`` with the leg it was solved with)."""
    if result is None or result.leg is None or not result.z_leg:
        raise ValueError("the leg result does not carry the leg it was solved with (LegResult.leg)")
    return sample(result.leg, result.z_leg, result.sp, rtol=rtol, per_rev=per_rev, name=name)


def conic(x5, mu, n=361):
    """Positions (n, 3) km of the osculating conic of MEE (p km, e_x, e_y, i_x, i_y) over one revolution of L
    (an ellipse; the bound part only, r < 50 p, for a hyperbola)."""
    p, ex, ey, ix, iy = (float(v) for v in x5[:5])
    L = np.linspace(0.0, 2 * math.pi, n)
    q = 1.0 + ex * np.cos(L) + ey * np.sin(L)
    L = L[q > 0.02]
    r, _ = mee_to_cartesian(np.full(L.shape, p), ex, ey, ix, iy, L, mu)
    return r


def _moon_track(jd0, jd1, n=721):
    from .ephemeris import moon_geocentric

    jd = np.linspace(jd0, jd1, n)
    rm, _ = moon_geocentric(jd)
    return jd, rm


def lunar_paths(result, per_rev=PER_REV) -> dict:
    """What the figures of a solved ``lunar.LunarResult`` draw, in km and days from the EML1 epoch:
    "geocentric" and "selenocentric" (LegPath or None), "eml1" (the ``eml1.EML1State``), "jd_eml1",
    "moon_geo" (the Moon's geocentric track over the geocentric leg, (n, 3)) and "moon_at_eml1",
    "initial" / "target" (the initial geocentric and the target selenocentric orbits, (n, 3)),
    "thrust_n", "target_name"."""
    from .eml1 import eml1_state
    from .lunar import initial_orbit_mee, target_orbit_mee
    from .model import MU_EARTH, MU_MOON

    prob = result.problem
    eml = eml1_state(prob.epoch_utc, prob.time_scale)
    g = result.geocentric if (result.geocentric is not None and result.geocentric.success) else None
    s = result.selenocentric if (result.selenocentric is not None and result.selenocentric.success) else None
    geo = sample_leg(g, rtol=prob.rtol, per_rev=per_rev, name="geocentric leg") if g is not None else None
    sel = sample_leg(s, rtol=prob.rtol, per_rev=per_rev, name="selenocentric leg") if s is not None else None
    d0 = geo.days[0] if geo is not None else -30.0
    jd, rm = _moon_track(eml.jd_tdb + min(d0, -27.4), eml.jd_tdb + (sel.days[-1] if sel is not None else 0.0))
    x0, _ = initial_orbit_mee(prob)
    xt, _ = target_orbit_mee(prob)
    return {"geocentric": geo, "selenocentric": sel, "eml1": eml, "jd_eml1": eml.jd_tdb, "moon_geo": rm, "moon_days": jd - eml.jd_tdb,
            "moon_at_eml1": np.asarray(eml.r_geo - eml.r_sel, dtype=float),
            "initial": conic(x0, MU_EARTH), "target": conic(xt, MU_MOON), "thrust_n": prob.thrust_n, "target_name": prob.target}


def halo_paths(result, per_rev=PER_REV, n_coast=2000) -> dict:
    """What the figures of a solved ``halo_transfer.HaloTransferResult`` draw, in km and days from the entry epoch:
    "leg" (LegPath of the thrust arc, geocentric ICRF), "coast_days" (m,) and "coast_rv" (m, 6) the manifold
    coast from the entry to the arrival (geocentric ICRF), "coast_syn" / "leg_syn" (synodic barycentric,
    scaled: the coast and the thrust arc in the Earth-Moon rotating frame of each epoch), "halo_syn" (one period of
    the halo orbit, synodic, scaled), "halo_geo" (that orbit placed in the ICRF at the arrival epoch, km),
    "moon_geo" (the Moon's track over the transfer, km), "moon_days", "moon_at_arrival", "jd_entry", "orbit",
    "coast_model"."""
    from . import cr3bp as C

    prob = result.problem
    if result.entry is None or result.leg is None:
        raise ValueError("the halo transfer has no solved leg to sample")
    leg = sample_leg(result.leg, rtol=prob.rtol, per_rev=per_rev, name="thrust arc (Tmin)")
    pt = result.entry.point
    jd_e = result.entry.jd_tdb
    coast = float(pt.coast_days)
    days = np.linspace(0.0, coast, n_coast)
    if pt.model == "ephemeris":
        jd_a = jd_e + coast
        rv_a = C.to_inertial(pt.start, C.frame_at(jd_a))
        prop = C.propagate_ephemeris(rv_a, jd_a, -coast, dense=True)
        rv = np.asarray(prop.sol(days - coast)).T
        syn = _to_synodic(rv, jd_e + days)
    else:
        prop = C.propagate(pt.start, -pt.coast, dense=True)
        syn = np.asarray(prop.sol((days - coast) * DAY / C.TU_S)).T
        rv = np.array([C.to_inertial(syn[k], C.frame_at(jd_e + days[k])) for k in range(0, len(days))])
    orbit = result.orbit
    per = C.propagate(orbit.state, orbit.period, dense=True)
    halo = np.asarray(per.sol(np.linspace(0.0, orbit.period, 600))).T
    jd_arr = jd_e + coast
    halo_geo = C.to_inertial(halo, C.frame_at(jd_arr))
    leg_syn = _to_synodic(np.hstack([leg.r_km, leg.v_kms]), jd_e + leg.days)
    jd, rm = _moon_track(jd_e + leg.days[0], jd_arr)
    return {"leg": leg, "coast_days": days, "coast_rv": rv, "coast_syn": syn, "leg_syn": leg_syn, "halo_syn": halo, "halo_geo": halo_geo,
            "moon_geo": rm, "moon_days": jd - jd_e, "moon_at_arrival": rm[-1], "jd_entry": jd_e, "orbit": prob.orbit, "coast_model": pt.model,
            "thrust_n": result.leg.thrust_n}


def collinear_points(mu):
    """x of L1 and L2 in the synodic barycentric frame of the CR3BP with mass ratio mu (scaled): the Moon at
    1 - mu, L1 and L2 at distances gamma from it, the roots in (0, 1) of Lagrange's quintics
    gamma^5 -+ (3 - mu) gamma^4 + (3 - 2 mu) gamma^3 - mu gamma^2 +- 2 mu gamma - mu = 0 (upper signs L1)."""
    out = []
    for s in (-1.0, 1.0):  # L1 (s = -1, between the primaries) and L2 (s = +1, beyond the Moon)
        roots = np.roots([1.0, s * (3.0 - mu), 3.0 - 2.0 * mu, -mu, -s * 2.0 * mu, -mu])
        g = min(float(r.real) for r in roots if abs(r.imag) < 1e-12 and 0.0 < r.real < 1.0)
        out.append(1.0 - mu + s * g)
    return tuple(out)


def _to_synodic(rv, jd):
    """Geocentric ICRF states (n, 6) at TDB Julian dates jd (n,) -> synodic barycentric states (scaled) in the frame of each epoch."""
    from . import cr3bp as C
    from .ephemeris import moon_geocentric

    rm, vm = moon_geocentric(np.asarray(jd, dtype=float))
    out = np.empty_like(np.asarray(rv, dtype=float))
    for k in range(len(out)):
        out[k] = C.from_inertial(rv[k], C.frame_from_moon(rm[k], vm[k]))
    return out
