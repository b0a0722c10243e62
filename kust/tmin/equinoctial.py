"""Modified equinoctial elements (MEE) and their conversions.

MEE: p (km), e_x = e cos(w + W), e_y = e sin(w + W), i_x = tan(i/2) cos W, i_y = tan(i/2) sin W and the
true longitude L = nu + w + W (rad). The Tmin dynamics use the auxiliary longitude K with L = K + L_K
(docs/tmin_models.md). Prograde orbits only (i < 180 deg), as the elements require.

Cartesian conversion: Walker, Ireland & Owens (1985) form. The MEE -> Cartesian
direction is written with plain arithmetic so it also works on complex arrays (complex step).
"""

from __future__ import annotations

import numpy as np


def classical_to_mee(a, e, inc, raan, argp, nu):
    """MEE (p, e_x, e_y, i_x, i_y, L) from classical elements (km, radians). Returns a tuple of arrays."""
    a, e, inc, raan, argp, nu = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (a, e, inc, raan, argp, nu)))
    p = a * (1.0 - e * e)
    lp = argp + raan
    ti = np.tan(0.5 * inc)
    return p, e * np.cos(lp), e * np.sin(lp), ti * np.cos(raan), ti * np.sin(raan), np.mod(lp + nu, 2.0 * np.pi)


def mee_to_classical(p, ex, ey, ix, iy, L):
    """Classical (a, e, i, raan, argp, nu) from MEE; angles in [0, 2 pi), raan = 0 when equatorial,
    argp = 0 when circular (the angle carried into the next one)."""
    p, ex, ey, ix, iy, L = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (p, ex, ey, ix, iy, L)))
    e = np.hypot(ex, ey)
    a = p / (1.0 - e * e)
    ti = np.hypot(ix, iy)
    inc = 2.0 * np.arctan(ti)
    raan = np.where(ti > 0.0, np.arctan2(iy, ix), 0.0)
    lp = np.where(e > 0.0, np.arctan2(ey, ex), raan)
    tau = 2.0 * np.pi
    return a, e, inc, np.mod(raan, tau), np.mod(lp - raan, tau), np.mod(L - lp, tau)


def mee_to_cartesian(p, ex, ey, ix, iy, L, mu):
    """Cartesian ``(r, v)`` (shape (..., 3)) from MEE; works for real and complex inputs."""
    cl, sl = np.cos(L), np.sin(L)
    a2 = ix * ix - iy * iy
    s2 = 1.0 + ix * ix + iy * iy
    hk2 = 2.0 * ix * iy
    q = 1.0 + ex * cl + ey * sl
    r = p / q
    rs = r / s2
    rv = np.stack([rs * (cl + a2 * cl + hk2 * sl), rs * (sl - a2 * sl + hk2 * cl), rs * 2.0 * (ix * sl - iy * cl)], axis=-1)
    w = -np.sqrt(mu / p) / s2
    vv = np.stack(
        [
            w * (sl + a2 * sl - hk2 * cl + ey - hk2 * ex + a2 * ey),
            w * (-cl + a2 * cl + hk2 * sl - ex + hk2 * ey + a2 * ex),
            w * (-2.0) * (ix * cl + iy * sl + ex * ix + ey * iy),
        ],
        axis=-1,
    )
    return rv, vv


def cartesian_to_mee(r, v, mu):
    """MEE ``(p, e_x, e_y, i_x, i_y, L)`` of Cartesian states (r km, v km/s, shape (..., 3)); L in [0, 2 pi).

    Retrograde equatorial orbits (i = 180 deg) are singular in these elements and give inf.
    """
    r = np.asarray(r, dtype=float)
    v = np.asarray(v, dtype=float)
    h = np.cross(r, v)
    hn = np.linalg.norm(h, axis=-1)
    rn = np.linalg.norm(r, axis=-1)
    hh = h / hn[..., None]
    p = hn * hn / mu
    den = 1.0 + hh[..., 2]
    ix = -hh[..., 1] / den
    iy = hh[..., 0] / den
    s2 = 1.0 + ix * ix + iy * iy
    f = np.stack([1.0 + ix * ix - iy * iy, 2.0 * ix * iy, -2.0 * iy], axis=-1) / s2[..., None]
    g = np.stack([2.0 * ix * iy, 1.0 - ix * ix + iy * iy, 2.0 * ix], axis=-1) / s2[..., None]
    ev = np.cross(v, h) / mu - r / rn[..., None]
    ex = np.sum(ev * f, axis=-1)
    ey = np.sum(ev * g, axis=-1)
    L = np.mod(np.arctan2(np.sum(r * g, axis=-1), np.sum(r * f, axis=-1)), 2.0 * np.pi)
    return p, ex, ey, ix, iy, L
