"""Classical Keplerian elements <-> Cartesian states (vectorised, numba-compiled).

Elements are (a, e, i, lan, argp, M) with a in km, angles in radians, M the mean anomaly;
states are positions in km and velocities in km/s in the frame the elements refer to.
Elliptic orbits only for the mean-anomaly form (0 <= e < 1); ``state_to_elements`` also returns
the true anomaly so hyperbolic states convert without loss.
"""

import math

import numpy as np
from numba import njit, prange

_TWO_PI = 2.0 * math.pi


@njit(cache=True)
def _kepler_elliptic_sc(m, e):
    """(E, sin E, cos E) with E - e sin E = m; Halley iterations, the last sin/cos updated by Taylor."""
    m = m % _TWO_PI
    if m > math.pi:
        m -= _TWO_PI
    ea = m + e * math.sin(m) if e < 0.8 else (math.pi if m >= 0.0 else -math.pi)
    se, ce = math.sin(ea), math.cos(ea)
    for _ in range(50):
        f = ea - e * se - m
        fp = 1.0 - e * ce
        d = -f / fp
        d = -f / (fp + 0.5 * d * e * se)  # Halley: the error after this step is O(d^3)
        ea += d
        if abs(d) < 1e-6:
            d2 = 0.5 * d * d
            se, ce = se + ce * d - se * d2, ce - se * d - ce * d2
            break
        se, ce = math.sin(ea), math.cos(ea)
    return ea, se, ce


@njit(cache=True)
def solve_kepler_elliptic(m, e):
    """Eccentric anomaly E (radians, in (-pi, pi]) with E - e sin E = m."""
    return _kepler_elliptic_sc(m, e)[0]


def perifocal_basis(inc, lan, argp):
    """Unit vectors P (to periapsis) and Q (90 deg ahead in the orbit plane), arrays (n, 3)."""
    cO, sO = np.cos(lan), np.sin(lan)
    cw, sw = np.cos(argp), np.sin(argp)
    ci, si = np.cos(inc), np.sin(inc)
    p = np.stack([cO * cw - sO * sw * ci, sO * cw + cO * sw * ci, sw * si], axis=-1)
    q = np.stack([-cO * sw - sO * cw * ci, -sO * sw + cO * cw * ci, cw * si], axis=-1)
    return p, q


@njit(cache=True)
def state_from_basis(a, e, p, q, ma, mu, out_r, out_v):
    """State of an elliptic orbit from its perifocal basis P, Q (3,) and mean anomaly (rad)."""
    _, se, ce = _kepler_elliptic_sc(ma, e)
    b = a * math.sqrt(1.0 - e * e)
    xp = a * (ce - e)
    yp = b * se
    k = math.sqrt(mu / a) / (a * (1.0 - e * ce))
    vxp = -a * k * se
    vyp = b * k * ce
    for j in range(3):
        out_r[j] = p[j] * xp + q[j] * yp
        out_v[j] = p[j] * vxp + q[j] * vyp


@njit(cache=True)
def _states_serial(el, p, q, ma, mu, r, v):
    for k in range(el.shape[0]):
        state_from_basis(el[k, 0], el[k, 1], p[k], q[k], ma[k], mu, r[k], v[k])


@njit(cache=True, parallel=True)
def _states_parallel(el, p, q, ma, mu, r, v):
    for k in prange(el.shape[0]):
        state_from_basis(el[k, 0], el[k, 1], p[k], q[k], ma[k], mu, r[k], v[k])


PARALLEL_THRESHOLD = 1024
"""Batches at least this large use all cores (numba prange); smaller ones stay serial."""


def elements_to_state(elements, mean_anomaly, mu):
    """Cartesian states of elliptic orbits.

    elements: array (n, 5) of (a km, e, i, lan, argp) in radians; mean_anomaly: array (n,) radians.
    Returns ``(r, v)``, arrays (n, 3) in km and km/s.
    """
    el = np.ascontiguousarray(elements, dtype=np.float64)
    ma = np.ascontiguousarray(mean_anomaly, dtype=np.float64)
    if el.ndim != 2 or el.shape[1] != 5 or ma.shape != (el.shape[0],):
        raise ValueError(f"expected elements (n, 5) and mean_anomaly (n,), got {el.shape} and {ma.shape}")
    r = np.empty((el.shape[0], 3))
    v = np.empty((el.shape[0], 3))
    p, q = perifocal_basis(el[:, 2], el[:, 3], el[:, 4])
    kernel = _states_parallel if el.shape[0] >= PARALLEL_THRESHOLD else _states_serial
    kernel(el, np.ascontiguousarray(p), np.ascontiguousarray(q), ma, float(mu), r, v)
    return r, v


def state_to_elements(r, v, mu):
    """Classical elements of Cartesian states.

    r, v: arrays (n, 3) (or (3,)). Returns a dict of arrays: ``a`` (km, negative for hyperbolae),
    ``e``, ``i``, ``lan``, ``argp``, ``nu`` (true anomaly), all angles in radians in [0, 2 pi)
    (i in [0, pi]). Circular/equatorial degeneracies put the undefined angle at zero
    (lan = 0 when equatorial, argp = 0 when circular) and carry the angle into the next one.
    """
    r = np.atleast_2d(np.asarray(r, dtype=np.float64))
    v = np.atleast_2d(np.asarray(v, dtype=np.float64))
    h = np.cross(r, v)
    hn = np.linalg.norm(h, axis=1)
    rn = np.linalg.norm(r, axis=1)
    ev = np.cross(v, h) / mu - r / rn[:, None]
    e = np.linalg.norm(ev, axis=1)
    energy = 0.5 * np.einsum("ij,ij->i", v, v) - mu / rn
    a = -mu / (2.0 * energy)
    inc = np.arccos(np.clip(h[:, 2] / hn, -1.0, 1.0))
    node = np.stack([-h[:, 1], h[:, 0], np.zeros_like(hn)], axis=1)
    nn = np.linalg.norm(node, axis=1)
    tiny = 1e-11
    equatorial = nn < tiny * hn
    circular = e < tiny
    nhat = np.where(equatorial[:, None], np.array([1.0, 0.0, 0.0]), node / np.where(nn > 0, nn, 1.0)[:, None])
    lan = np.where(equatorial, 0.0, np.arctan2(nhat[:, 1], nhat[:, 0]))
    # in-plane basis: nhat and hhat x nhat
    hhat = h / hn[:, None]
    m_axis = np.cross(hhat, nhat)
    ehat = np.where(circular[:, None], nhat, ev / np.where(e > 0, e, 1.0)[:, None])
    argp = np.arctan2(np.einsum("ij,ij->i", ehat, m_axis), np.einsum("ij,ij->i", ehat, nhat))
    argp = np.where(circular, 0.0, argp)
    q_axis = np.cross(hhat, ehat)
    nu = np.arctan2(np.einsum("ij,ij->i", r, q_axis), np.einsum("ij,ij->i", r, ehat))
    return {
        "a": a,
        "e": e,
        "i": inc,
        "lan": np.mod(lan, 2 * np.pi),
        "argp": np.mod(argp, 2 * np.pi),
        "nu": np.mod(nu, 2 * np.pi),
    }
