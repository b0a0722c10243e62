"""The Earth-Moon circular restricted three-body problem (CR3BP) and its tie to the ephemeris model.

Units (those that reproduce the halo-orbit periods and Jacobi constants of Ivanyukhin, Petukhov & Sung
(2022) to the printed digits): mass ratio mu = mu_M/(mu_E + mu_M) = 0.0121505839, length unit
L = 384400 km, time unit TU = sqrt(L^3/mu_E) with the Earth's GM alone (4.3694 d), velocity unit L/TU.
The Jacobi constant is C = 2 U - v^2 with U = (x^2 + y^2)/2 + (1 - mu)/r1 + mu/r2 and, in km^2/s^2,
C (L/TU)^2 (the paper's convention: 3.1086040 for its L1 halo orbit).

Synodic barycentric frame: x from the Earth to the Moon, z along the Moon's orbital angular momentum,
the Earth at (-mu, 0, 0) and the Moon at (1 - mu, 0, 0). Its tie to the ephemeris model's inertial
frame (ICRF axes, geocentric, ``to_inertial``/``from_inertial``) at an epoch is fixed by the Moon's DE421
state (r_M, v_M) there: axes x = r_M/|r_M|, z = r_M x v_M/|r_M x v_M|, y = z x x; the frame pulsates
with the instantaneous distance l = |r_M| and rotates with the instantaneous rate w = |r_M x v_M|/l^2,
so a synodic state (rho, rho') with geocentric position rho_E = rho + mu e_x maps to r = l A rho_E,
v = l' A rho_E + l w A (e_z x rho_E + rho') (synodic velocities in units of l w). That is the definition
of EML1 that reproduces the paper's Table 1 (``eml1``, definition A): a point at rest in this frame moves
with the same fraction of the Moon's geocentric state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.integrate import solve_ivp

from . import ephemeris
from .dynamics import ephem_eval6
from .model import DAY, MASS_RATIO, MU_EARTH

MU = MASS_RATIO
"""Earth-Moon mass ratio, 0.0121505839."""
L_KM = 384400.0
"""Length unit, km."""
TU_S = math.sqrt(L_KM**3 / MU_EARTH)
"""Time unit sqrt(L^3/mu_E), s (4.3694 d)."""
VU_KMS = L_KM / TU_S
"""Velocity unit, km/s."""
RTOL = 1e-12
ATOL = 1e-12


@nb.njit(cache=True)
def _accel(x, y, z, vx, vy, vz, mu):
    dx1, dx2 = x + mu, x - 1.0 + mu
    r1 = math.sqrt(dx1 * dx1 + y * y + z * z)
    r2 = math.sqrt(dx2 * dx2 + y * y + z * z)
    a1, a2 = (1.0 - mu) / r1**3, mu / r2**3
    ax = 2.0 * vy + x - a1 * dx1 - a2 * dx2
    ay = -2.0 * vx + y - a1 * y - a2 * y
    az = -a1 * z - a2 * z
    return ax, ay, az


@nb.njit(cache=True)
def _hessian(x, y, z, mu):
    """Second derivatives of U (symmetric 3x3)."""
    dx1, dx2 = x + mu, x - 1.0 + mu
    r1s = dx1 * dx1 + y * y + z * z
    r2s = dx2 * dx2 + y * y + z * z
    r1, r2 = math.sqrt(r1s), math.sqrt(r2s)
    b1, b2 = (1.0 - mu) / (r1 * r1s), mu / (r2 * r2s)
    c1, c2 = 3.0 * (1.0 - mu) / (r1s * r1s * r1), 3.0 * mu / (r2s * r2s * r2)
    H = np.empty((3, 3))
    H[0, 0] = 1.0 - b1 - b2 + c1 * dx1 * dx1 + c2 * dx2 * dx2
    H[1, 1] = 1.0 - b1 - b2 + (c1 + c2) * y * y
    H[2, 2] = -b1 - b2 + (c1 + c2) * z * z
    H[0, 1] = H[1, 0] = c1 * dx1 * y + c2 * dx2 * y
    H[0, 2] = H[2, 0] = c1 * dx1 * z + c2 * dx2 * z
    H[1, 2] = H[2, 1] = (c1 + c2) * y * z
    return H


@nb.njit(cache=True)
def _rhs(t, s, mu):
    out = np.empty_like(s)
    out[0:3] = s[3:6]
    out[3], out[4], out[5] = _accel(s[0], s[1], s[2], s[3], s[4], s[5], mu)
    return out


@nb.njit(cache=True)
def _rhs_stm(t, s, mu):
    """State (6) and the STM (36, row-major) d/dt Phi = A Phi."""
    out = np.empty_like(s)
    out[0:3] = s[3:6]
    out[3], out[4], out[5] = _accel(s[0], s[1], s[2], s[3], s[4], s[5], mu)
    H = _hessian(s[0], s[1], s[2], mu)
    P = s[6:42].reshape(6, 6)
    dP = np.empty((6, 6))
    for j in range(6):
        for i in range(3):
            dP[i, j] = P[3 + i, j]
        dP[3, j] = H[0, 0] * P[0, j] + H[0, 1] * P[1, j] + H[0, 2] * P[2, j] + 2.0 * P[4, j]
        dP[4, j] = H[1, 0] * P[0, j] + H[1, 1] * P[1, j] + H[1, 2] * P[2, j] - 2.0 * P[3, j]
        dP[5, j] = H[2, 0] * P[0, j] + H[2, 1] * P[1, j] + H[2, 2] * P[2, j]
    out[6:42] = dP.reshape(36)
    return out


def eom(state, mu=MU):
    """Time derivative of a synodic state (x, y, z, vx, vy, vz) (scaled units)."""
    return _rhs(0.0, np.asarray(state, dtype=float), mu)


def jacobi(state, mu=MU):
    """Jacobi constant C = 2U - v^2 of states (..., 6), dimensionless."""
    s = np.asarray(state, dtype=float)
    x, y, z = s[..., 0], s[..., 1], s[..., 2]
    r1 = np.sqrt((x + mu) ** 2 + y * y + z * z)
    r2 = np.sqrt((x - 1 + mu) ** 2 + y * y + z * z)
    U = 0.5 * (x * x + y * y) + (1 - mu) / r1 + mu / r2
    return 2 * U - np.sum(s[..., 3:6] ** 2, axis=-1)


def jacobi_kms2(state, mu=MU):
    """Jacobi constant in km^2/s^2: C (L/TU)^2 (the paper's convention)."""
    return jacobi(state, mu) * VU_KMS**2


@dataclass(frozen=True)
class Propagation:
    """A CR3BP propagation: status 0 ok (scipy's status otherwise), the final state, the STM if asked,
    dense output (callable of t, or None), and the right-hand-side evaluation count."""

    status: int
    message: str
    t: float
    state: np.ndarray
    stm: np.ndarray | None
    n_eval: int
    sol: object = None
    t_events: tuple = ()
    y_events: tuple = ()


def propagate(state, t, stm=False, mu=MU, rtol=RTOL, atol=ATOL, dense=False, events=None):
    """Propagate a synodic state for time t (scaled; negative = backward), DOP853 at rtol 1e-12, with the
    state transition matrix (variational equations) if ``stm``."""
    s0 = np.asarray(state, dtype=float)
    if stm:
        s0 = np.concatenate([s0, np.eye(6).ravel()])
        fun = _rhs_stm
    else:
        fun = _rhs
    sol = solve_ivp(fun, (0.0, float(t)), s0, method="DOP853", rtol=rtol, atol=atol, args=(mu,), dense_output=dense, events=events)
    y = sol.y[:, -1]
    return Propagation(int(sol.status), sol.message, float(sol.t[-1]), y[:6].copy(), y[6:42].reshape(6, 6).copy() if stm else None,
                       int(sol.nfev), sol.sol if dense else None,
                       tuple(sol.t_events) if events is not None else (), tuple(sol.y_events) if events is not None else ())


# --- the synodic frame in the ephemeris model ----------------------------------------------------

@dataclass(frozen=True)
class SynodicFrame:
    """The pulsating-rotating Earth-Moon frame at one epoch: axes (rows of ``A``: x, y, z in ICRF),
    distance l (km), its rate l' (km/s), the angular rate w (rad/s)."""

    jd_tdb: float
    A: np.ndarray
    l_km: float
    ldot_kms: float
    w_rads: float


def frame_from_moon(r_moon, v_moon, jd_tdb=float("nan")) -> SynodicFrame:
    """The synodic frame of a geocentric Moon state (km, km/s)."""
    r, v = np.asarray(r_moon, dtype=float), np.asarray(v_moon, dtype=float)
    l = float(np.linalg.norm(r))
    h = np.cross(r, v)
    ex = r / l
    ez = h / np.linalg.norm(h)
    ey = np.cross(ez, ex)
    return SynodicFrame(float(jd_tdb), np.array([ex, ey, ez]), l, float(np.dot(r, v)) / l, float(np.linalg.norm(h)) / l**2)


def frame_at(jd_tdb: float) -> SynodicFrame:
    """The synodic frame at a TDB Julian date, from the DE421 Moon."""
    rm, vm = ephemeris.moon_geocentric(jd_tdb)
    return frame_from_moon(rm[0], vm[0], jd_tdb)


def to_inertial(state, frame: SynodicFrame, mu=MU):
    """Synodic barycentric state(s) (..., 6; scaled: positions in l, velocities in l w) -> geocentric
    ICRF (r km, v km/s) as one (..., 6) array."""
    s = np.asarray(state, dtype=float)
    rho = s[..., 0:3] + np.array([mu, 0.0, 0.0])
    om = np.stack([-rho[..., 1], rho[..., 0], np.zeros_like(rho[..., 0])], axis=-1)  # e_z x rho (geocentric)
    vs = om + s[..., 3:6]
    A = frame.A
    r = frame.l_km * rho @ A
    v = frame.ldot_kms * rho @ A + frame.l_km * frame.w_rads * vs @ A
    return np.concatenate([r, v], axis=-1)


def from_inertial(rv, frame: SynodicFrame, mu=MU):
    """Geocentric ICRF (..., 6) km, km/s -> synodic barycentric (..., 6) scaled (inverse of ``to_inertial``)."""
    x = np.asarray(rv, dtype=float)
    A = frame.A
    rho = (x[..., 0:3] @ A.T) / frame.l_km
    vs = ((x[..., 3:6] @ A.T) - frame.ldot_kms * rho) / (frame.l_km * frame.w_rads)
    om = np.stack([-rho[..., 1], rho[..., 0], np.zeros_like(rho[..., 0])], axis=-1)
    return np.concatenate([rho - np.array([mu, 0.0, 0.0]), vs - om], axis=-1)


def synodic_days(t_scaled: float) -> float:
    """Scaled CR3BP time -> days."""
    return t_scaled * TU_S / DAY


# --- the ephemeris model (Earth, DE421 Moon and Sun point masses) ---------------------------------

@nb.njit(cache=True)
def _rhs_ephem(t, s, eph, t0, h, mu_e, mu_m, mu_s):
    """Geocentric ICRF state (km, km/s) under the Earth, Moon and Sun point masses (with the indirect
    terms of the accelerated geocentric frame); t in s from the table's reference epoch."""
    out = np.empty(6)
    out[0], out[1], out[2] = s[3], s[4], s[5]
    r3 = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]) ** 1.5
    ax, ay, az = -mu_e * s[0] / r3, -mu_e * s[1] / r3, -mu_e * s[2] / r3
    for b in range(2):
        mu = mu_m if b == 0 else mu_s
        px, py, pz, _, _, _ = ephem_eval6(eph, b, t, t0, h)
        dx, dy, dz = px - s[0], py - s[1], pz - s[2]
        d3 = (dx * dx + dy * dy + dz * dz) ** 1.5
        p3 = (px * px + py * py + pz * pz) ** 1.5
        ax += mu * (dx / d3 - px / p3)
        ay += mu * (dy / d3 - py / p3)
        az += mu * (dz / d3 - pz / p3)
    out[3], out[4], out[5] = ax, ay, az
    return out


@dataclass(frozen=True)
class EphemerisPropagation:
    """A propagation in the ephemeris model: status 0 ok, the final geocentric ICRF state (km, km/s) at
    jd_tdb + days, dense output (callable of days from jd_tdb), and the right-hand-side evaluation count."""

    status: int
    message: str
    jd_tdb: float
    days: float
    state: np.ndarray
    n_eval: int
    sol: object = None


def propagate_ephemeris(rv, jd_tdb, days, rtol=1e-12, atol=1e-9, dense=False):
    """Propagate a geocentric ICRF state (km, km/s) from the TDB Julian date ``jd_tdb`` for ``days``
    (negative = backward) under the Earth, the DE421 Moon and the Sun (point masses), DOP853."""
    from .model import MU_MOON, MU_SUN

    lo, hi = min(jd_tdb, jd_tdb + days) - 1.0, max(jd_tdb, jd_tdb + days) + 1.0
    j0, hd, rm, vm, rs, vs = ephemeris.table(lo, hi, 0.05)
    eph = np.stack([np.hstack([rm, vm]), np.hstack([rs, vs])])
    t0 = (j0 - jd_tdb) * DAY
    sol = solve_ivp(_rhs_ephem, (0.0, days * DAY), np.asarray(rv, dtype=float), method="DOP853", rtol=rtol, atol=atol,
                    args=(eph, t0, hd * DAY, MU_EARTH, MU_MOON, MU_SUN), dense_output=dense)
    f = None
    if dense:
        s = sol.sol

        def f(d, _s=s):
            return _s(np.asarray(d) * DAY)
    return EphemerisPropagation(int(sol.status), sol.message, float(jd_tdb), float(days), sol.y[:, -1].copy(), int(sol.nfev), f)
