"""Modified equinoctial elements: Cartesian and classical round trips (seeded random cases)."""

import numpy as np
import pytest

from kust.elements import elements_to_state
from kust.tmin.equinoctial import cartesian_to_mee, classical_to_mee, mee_to_cartesian, mee_to_classical

MU = 398600.4415


def _random_classical(n, seed):
    rng = np.random.default_rng(seed)
    a = rng.uniform(7000.0, 400000.0, n)
    e = rng.uniform(0.0, 0.9, n)
    inc = rng.uniform(0.0, np.radians(170.0), n)
    raan = rng.uniform(0, 2 * np.pi, n)
    argp = rng.uniform(0, 2 * np.pi, n)
    nu = rng.uniform(0, 2 * np.pi, n)
    return a, e, inc, raan, argp, nu


def test_mee_to_cartesian_matches_classical_kepler():
    a, e, inc, raan, argp, nu = _random_classical(500, 1)
    ea = 2 * np.arctan(np.sqrt((1 - e) / (1 + e)) * np.tan(nu / 2))
    ma = ea - e * np.sin(ea)
    r_ref, v_ref = elements_to_state(np.stack([a, e, inc, raan, argp], axis=1), np.mod(ma, 2 * np.pi), MU)
    r, v = mee_to_cartesian(*classical_to_mee(a, e, inc, raan, argp, nu), MU)
    np.testing.assert_allclose(r, r_ref, rtol=0, atol=1e-7 * np.max(np.abs(r_ref)))
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-9 * np.max(np.abs(v_ref)))


def test_cartesian_round_trip():
    a, e, inc, raan, argp, nu = _random_classical(500, 2)
    mee = classical_to_mee(a, e, inc, raan, argp, nu)
    r, v = mee_to_cartesian(*mee, MU)
    back = cartesian_to_mee(r, v, MU)
    for x, y in zip(mee[:5], back[:5]):
        np.testing.assert_allclose(y, x, rtol=1e-10, atol=1e-11)
    np.testing.assert_allclose(np.angle(np.exp(1j * (back[5] - mee[5]))), 0.0, atol=1e-11)


def test_classical_round_trip():
    a, e, inc, raan, argp, nu = _random_classical(300, 3)
    back = mee_to_classical(*classical_to_mee(a, e, inc, raan, argp, nu))
    np.testing.assert_allclose(back[0], a, rtol=1e-12)
    np.testing.assert_allclose(back[1], e, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(back[2], inc, atol=1e-12)
    for x, y in zip((raan, argp, nu), back[3:]):
        np.testing.assert_allclose(np.angle(np.exp(1j * (y - x))), 0.0, atol=1e-9)


def test_circular_equatorial_degenerate_angles_are_carried():
    a, e, inc, raan, argp, nu = mee_to_classical(7000.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    assert (float(e), float(inc), float(raan), float(argp)) == (0.0, 0.0, 0.0, 0.0)
    assert float(nu) == pytest.approx(1.0)


def test_complex_step_through_cartesian_conversion():
    mee = np.array([12000.0, 0.1, -0.2, 0.05, 0.1, 2.0])
    h = 1e-30
    for j in range(6):
        z = mee.astype(complex)
        z[j] += 1j * h
        r, v = mee_to_cartesian(*z, MU)
        d = 1e-6 * max(1.0, abs(mee[j]))
        rp, vp = mee_to_cartesian(*(mee + d * np.eye(6)[j]), MU)
        rm, vm = mee_to_cartesian(*(mee - d * np.eye(6)[j]), MU)
        np.testing.assert_allclose(r.imag / h, (rp - rm) / (2 * d), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(v.imag / h, (vp - vm) / (2 * d), rtol=1e-6, atol=1e-9)
