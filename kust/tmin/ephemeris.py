"""Geocentric Moon and Sun from DE421 (PyPI ``jplephem`` + ``de421``; offline, nothing downloaded).

States are in the ICRF (EME2000) axes, km and km/s, at TDB Julian dates. The ``de421`` package ships the
ephemeris as Chebyshev arrays read by the (deprecated but working) ``jplephem.ephem.Ephemeris``; its
velocities come in km/day and are converted here. Earth = EMB - Moon/(1 + EMRAT).

``table`` samples states on a uniform grid for the compiled integrator, which interpolates them by cubic
Hermite polynomials (``dynamics.ephem_eval``); with a 0.05 day spacing the interpolation error of the
lunar position is below 1 m.
"""

from __future__ import annotations

import warnings
from functools import lru_cache

import numpy as np

from .model import DAY


@lru_cache(maxsize=1)
def _ephemeris():
    import de421
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from jplephem.ephem import Ephemeris
        return Ephemeris(de421)


def _pv(name, jd):
    pos, vel = _ephemeris().position_and_velocity(name, np.atleast_1d(np.asarray(jd, dtype=float)))
    return pos.T, vel.T / DAY


def moon_geocentric(jd_tdb):
    """Geocentric Moon ``(r, v)``, arrays (n, 3), km and km/s."""
    return _pv("moon", jd_tdb)


def sun_geocentric(jd_tdb):
    """Geocentric Sun ``(r, v)``, arrays (n, 3), km and km/s."""
    emrat = _ephemeris().EMRAT
    rs, vs = _pv("sun", jd_tdb)
    re, ve = _pv("earthmoon", jd_tdb)
    rm, vm = _pv("moon", jd_tdb)
    fac = 1.0 / (1.0 + emrat)
    return rs - (re - fac * rm), vs - (ve - fac * vm)


def table(jd_start, jd_stop, step_days=0.05):
    """Uniform samples for interpolation: ``(jd0, h_days, r_moon, v_moon, r_sun, v_sun)`` (geocentric)."""
    n = int(np.ceil((jd_stop - jd_start) / step_days)) + 1
    jd = jd_start + step_days * np.arange(n)
    rm, vm = moon_geocentric(jd)
    rs, vs = sun_geocentric(jd)
    return jd_start, step_days, rm, vm, rs, vs
