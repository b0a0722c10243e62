"""The validator's own ephemerides of the GTOC4 bodies: Kepler's equation solved here, in plain numpy.

Only problem data comes from elsewhere (the asteroid elements parsed by :func:`kust.bodies.load_gtoc4`,
Earth's elements from :mod:`kust.constants`); the anomaly solution and the element -> state rotation are
written afresh so that a mistake in the solver's ephemeris cannot hide itself in the check.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from .. import constants as C

EARTH = "EARTH"


def eccentric_anomaly(mean_anomaly, e, *, tol=1e-15, max_iter=60):
    """E with E - e sin E = M, elementwise (Newton's method from a starting guess that converges for e < 1).

    mean_anomaly and e broadcast together; the result lies in [-pi, pi).
    """
    m = np.remainder(np.asarray(mean_anomaly, dtype=float) + math.pi, 2.0 * math.pi) - math.pi
    e = np.broadcast_to(np.asarray(e, dtype=float), m.shape)
    ea = np.where(e < 0.8, m + e * np.sin(m), np.where(m >= 0.0, math.pi, -math.pi))
    for _ in range(max_iter):
        f = ea - e * np.sin(ea) - m
        d = f / (1.0 - e * np.cos(ea))
        ea = ea - d
        if np.all(np.abs(d) <= tol * (1.0 + np.abs(ea))):
            break
    return ea


def kepler_states(a_km, e, i_rad, lan_rad, argp_rad, mean_anomaly, mu=C.MU_SUN):
    """Heliocentric states (r km, v km/s), arrays (n, 3), of elliptic orbits at the given mean anomalies."""
    a, e, i, lan, argp, ma = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, dtype=float))
                                                   for x in (a_km, e, i_rad, lan_rad, argp_rad, mean_anomaly)))
    ea = eccentric_anomaly(ma, e)
    cE, sE = np.cos(ea), np.sin(ea)
    root = np.sqrt(1.0 - e * e)
    # position and velocity in the orbit plane (x to periapsis)
    x = a * (cE - e)
    y = a * root * sE
    rate = np.sqrt(mu / a) / (1.0 - e * cE)  # a * dE/dt
    vx = -rate * sE
    vy = rate * root * cE
    # rotation R3(-lan) R1(-i) R3(-argp): columns are the in-plane unit vectors
    cO, sO, ci, si, cw, sw = np.cos(lan), np.sin(lan), np.cos(i), np.sin(i), np.cos(argp), np.sin(argp)
    ux = np.stack([cO * cw - sO * sw * ci, sO * cw + cO * sw * ci, sw * si], axis=-1)
    uy = np.stack([-cO * sw - sO * cw * ci, -sO * sw + cO * cw * ci, cw * si], axis=-1)
    r = x[:, None] * ux + y[:, None] * uy
    v = vx[:, None] * ux + vy[:, None] * uy
    return r, v


class Gtoc4Ephemeris:
    """Earth and the 1436 GTOC4 asteroids: ``lookup(name, mjd) -> (r_km (3,), v_kms (3,))``.

    asteroid_file: an asteroid file in the GTOC4 format to use instead of the shipped one (Earth is
    always the GTOC4 Earth). Unknown names raise KeyError. ``states(names, mjds)`` is the vectorised form.
    """

    def __init__(self, asteroid_file=None):
        from ..bodies import load_gtoc4, parse_asteroid_file  # the problem data (a file parser), not its ephemeris code

        ast = load_gtoc4() if asteroid_file is None else parse_asteroid_file(asteroid_file)
        self.source = Path(ast.source).name if ast.source else "the asteroid file"
        deg = math.pi / 180.0
        E = C.EARTH_ELEMENTS
        earth = [E["a_au"] * C.AU, E["e"], E["i_deg"] * deg, E["lan_deg"] * deg, E["argp_deg"] * deg]
        self.names = (EARTH,) + tuple(ast.names)
        self.index = {nm: k for k, nm in enumerate(self.names)}
        self.elements = np.vstack([np.array(earth), np.asarray(ast.elements, dtype=float)])  # a km, e, i, lan, argp (rad)
        self.epoch_mjd = np.concatenate([[E["epoch_mjd"]], np.asarray(ast.epoch_mjd, dtype=float)])
        self.m0 = np.concatenate([[E["m_deg"] * deg], np.asarray(ast.m0, dtype=float)])

    def states(self, names, mjds):
        idx = np.array([self.index[nm] for nm in names], dtype=np.int64)
        mjds = np.asarray(mjds, dtype=float)
        el = self.elements[idx]
        n_rad_s = np.sqrt(C.MU_SUN / el[:, 0] ** 3)
        ma = self.m0[idx] + n_rad_s * (mjds - self.epoch_mjd[idx]) * C.DAY
        return kepler_states(el[:, 0], el[:, 1], el[:, 2], el[:, 3], el[:, 4], ma)

    def __call__(self, name, mjd):
        if name not in self.index:
            raise KeyError(f"unknown body {name!r} (expected EARTH or one of the {len(self.names) - 1} asteroids of {self.source})")
        r, v = self.states([name], [mjd])
        return r[0], v[0]


@lru_cache(maxsize=1)
def gtoc4_lookup() -> Gtoc4Ephemeris:
    """The default body lookup of the validator (built once)."""
    return Gtoc4Ephemeris()
