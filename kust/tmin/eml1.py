"""The Earth-Moon L1 point as a state in the real ephemeris (docs/tmin_models.md, definition A).

Definition A ("pulsating-rotating" frame): EML1 sits at the CR3BP fraction of the instantaneous
Earth-Moon vector and moves with it, r_L1 = (1 - gamma1) r_M, v_L1 = (1 - gamma1) v_M (geocentric),
so r = -gamma1 r_M, v = -gamma1 v_M selenocentric; gamma1 is the CR3BP L1 root for the mass ratio
mu = mu_M/(mu_E + mu_M). Axes: ICRF/EME2000 (the DE421 frame). Geocentric elements use mu_E alone,
selenocentric ones mu_M, as the Table 1 of Ivanyukhin, Petukhov & Sung (2022) does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..elements import state_to_elements
from . import ephemeris
from .equinoctial import cartesian_to_mee
from .model import MASS_RATIO, MU_EARTH, MU_MOON
from .timescale import epoch_jd


def l1_gamma(mu: float = MASS_RATIO) -> float:
    """Distance of L1 from the smaller primary in units of the primaries' distance (CR3BP quintic)."""
    g = (mu / (3.0 * (1.0 - mu))) ** (1.0 / 3.0)
    for _ in range(100):
        f = g**5 - (3.0 - mu) * g**4 + (3.0 - 2.0 * mu) * g**3 - mu * g**2 + 2.0 * mu * g - mu
        fp = 5 * g**4 - 4 * (3.0 - mu) * g**3 + 3 * (3.0 - 2.0 * mu) * g**2 - 2 * mu * g + 2 * mu
        d = f / fp
        g -= d
        if abs(d) < 1e-16:
            break
    return g


@dataclass(frozen=True)
class EML1State:
    """EML1 at one epoch: states (km, km/s, ICRF), classical elements (km, rad) and MEE of both centres."""

    jd_tdb: float
    gamma: float
    r_geo: np.ndarray
    v_geo: np.ndarray
    r_sel: np.ndarray
    v_sel: np.ndarray
    geocentric: dict
    selenocentric: dict
    mee_geo: tuple
    mee_sel: tuple


def _elements(r, v, mu):
    el = state_to_elements(r, v, mu)
    return {k: float(np.asarray(val)[0]) for k, val in el.items()}


def eml1_state(utc: str = "2021-09-18T12:00:00", scale: str = "tdb", gamma: float | None = None) -> EML1State:
    """EML1 (definition A) at a UTC epoch, the ephemeris read at ``timescale.epoch_jd(utc, scale)``."""
    jd = epoch_jd(utc, scale)
    g = l1_gamma() if gamma is None else float(gamma)
    rm, vm = ephemeris.moon_geocentric(jd)
    rm, vm = rm[0], vm[0]
    r_geo, v_geo = (1.0 - g) * rm, (1.0 - g) * vm
    r_sel, v_sel = -g * rm, -g * vm
    return EML1State(
        jd_tdb=jd,
        gamma=g,
        r_geo=r_geo,
        v_geo=v_geo,
        r_sel=r_sel,
        v_sel=v_sel,
        geocentric=_elements(r_geo, v_geo, MU_EARTH),
        selenocentric=_elements(r_sel, v_sel, MU_MOON),
        mee_geo=tuple(float(x) for x in cartesian_to_mee(r_geo, v_geo, MU_EARTH)),
        mee_sel=tuple(float(x) for x in cartesian_to_mee(r_sel, v_sel, MU_MOON)),
    )


def elements_table(state: EML1State) -> dict:
    """The Table-1 quantities: ``{"geocentric": {a_km, e, i_deg, raan_deg, argp_deg, nu_deg}, "selenocentric": {...}}``."""
    out = {}
    for name, el in (("geocentric", state.geocentric), ("selenocentric", state.selenocentric)):
        out[name] = {
            "a_km": el["a"],
            "e": el["e"],
            "i_deg": math.degrees(el["i"]),
            "raan_deg": math.degrees(el["lan"]),
            "argp_deg": math.degrees(el["argp"]),
            "nu_deg": math.degrees(el["nu"]),
        }
    return out


PAPER_TABLE1 = {
    "geocentric": {"a_km": 235601.23, "e": 0.375785, "argp_deg": 138.970, "nu_deg": 176.638},
    "selenocentric": {"a_km": 33575.53, "e": 0.714726, "i_deg": 26.016, "raan_deg": 10.383, "argp_deg": 316.415, "nu_deg": 179.193},
}
"""The seed's Table 1 (for comparison and tests only; nothing in the solver reads it)."""
