"""Lambert's problem (Izzo 2015): re-propagation on thousands of seeded problems, an independent solver,
multi-revolution branches, retrograde transfers, failure statuses, best_dv."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from kust import kepler, lambert
from kust.constants import AU, DAY, MU_SUN
from kust.elements import state_to_elements

MU = MU_SUN


@pytest.fixture(scope="session", autouse=True)
def warm_jit():
    """Compile the serial and parallel kernels (and Kepler's) once for the whole session."""
    r1 = np.array([[AU, 0.0, 0.0]])
    r2 = np.array([[0.0, AU, 0.0]])
    for par in (False, True):
        lambert.izzo2015(r1, r2, 100 * DAY, MU, max_revs=1, parallel=par)
        kepler.propagate_batch(r1, np.array([[0.0, 30.0, 0.0]]), DAY, MU, parallel=par)


def random_problems(rng, n, tof_days, rmin=0.8, rmax=1.3, flat=False):
    """Positions |r| in [rmin, rmax] AU (random directions, or near the ecliptic when flat)."""
    out = []
    for _ in range(2):
        d = rng.normal(size=(n, 3))
        if flat:
            d[:, 2] *= 0.05
        d /= np.linalg.norm(d, axis=1)[:, None]
        out.append(d * rng.uniform(rmin, rmax, n)[:, None] * AU)
    return out[0], out[1], rng.uniform(*tof_days, n) * DAY


def reach_error(r1, r2, v1, tof):
    r, v = kepler.propagate(r1, v1, tof, MU)
    return np.linalg.norm(r - r2, axis=1) / np.linalg.norm(r2, axis=1), v


# ---------------------------------------------------------------- an independent single-revolution solver
def _stumpff_cs(z):
    """Stumpff C(z), S(z) in plain numpy (series for |z| < 1)."""
    z = np.asarray(z, dtype=float)
    c = np.empty_like(z)
    s = np.empty_like(z)
    pos, neg, small = z > 1, z < -1, np.abs(z) <= 1
    sq = np.sqrt(z[pos])
    c[pos] = 2 * np.sin(sq / 2) ** 2 / z[pos]
    s[pos] = (sq - np.sin(sq)) / sq**3
    sq = np.sqrt(-z[neg])
    c[neg] = 2 * np.sinh(sq / 2) ** 2 / -z[neg]
    s[neg] = (np.sinh(sq) - sq) / sq**3
    zs = z[small]
    cs = np.zeros_like(zs)
    ss = np.zeros_like(zs)
    for k in range(12, -1, -1):
        cs = cs * -zs + 1 / math.factorial(2 * k + 2)
        ss = ss * -zs + 1 / math.factorial(2 * k + 3)
    c[small], s[small] = cs, ss
    return c, s


def bisection_lambert(r1, r2, tof, mu, prograde=True):
    """Zero-revolution Lambert by bisection on the universal variable z (Bate, Mueller & White; Curtis
    alg. 5.2), vectorised numpy. Returns v1, v2 and a mask of problems whose bracket was valid."""
    r1n, r2n = np.linalg.norm(r1, axis=1), np.linalg.norm(r2, axis=1)
    cos_t = np.clip(np.einsum("ij,ij->i", r1, r2) / (r1n * r2n), -1, 1)
    hz = np.cross(r1, r2)[:, 2]
    short = hz >= 0 if prograde else hz < 0
    theta = np.where(short, np.arccos(cos_t), 2 * np.pi - np.arccos(cos_t))
    a = np.sin(theta) * np.sqrt(r1n * r2n / (1 - np.cos(theta)))

    def y_of(z):
        c, s = _stumpff_cs(z)
        return r1n + r2n + a * (z * s - 1) / np.sqrt(c), c, s

    def f_of(z):
        y, c, s = y_of(z)
        yp = np.maximum(y, 0)
        f = (yp / c) ** 1.5 * s + a * np.sqrt(yp) - np.sqrt(mu) * tof
        return np.where(y < 0, -np.inf, f)  # y < 0: below the feasible z, time too short

    lo = np.full(r1n.shape, -4 * np.pi**2)
    for _ in range(40):  # widen the bracket downwards (fast hyperbolic transfers)
        grow = f_of(lo) > 0
        if not grow.any():
            break
        lo = np.where(grow, 4 * lo, lo)
    hi = np.full(r1n.shape, 4 * np.pi**2 * (1 - 1e-9))
    valid = (f_of(lo) <= 0) & (f_of(hi) >= 0)
    for _ in range(120):
        mid = 0.5 * (lo + hi)
        up = f_of(mid) < 0
        lo = np.where(up, mid, lo)
        hi = np.where(up, hi, mid)
    z = 0.5 * (lo + hi)
    y, _, _ = y_of(z)
    f = 1 - y / r1n
    g = a * np.sqrt(y / mu)
    gd = 1 - y / r2n
    v1 = (r2 - f[:, None] * r1) / g[:, None]
    v2 = (gd[:, None] * r2 - r1) / g[:, None]
    return v1, v2, valid


# ---------------------------------------------------------------- tests
def test_textbook_case_curtis_example_5_2():
    """Curtis, Orbital Mechanics for Engineering Students, example 5.2 (Earth, mu = 398600 km^3/s^2)."""
    res = lambert.izzo2015([5000.0, 10000.0, 2100.0], [-14600.0, 2500.0, 7000.0], 3600.0, 398600.0)
    assert res.v1.shape == (1, 1, 3) and res.ok.tolist() == [[True]]
    np.testing.assert_allclose(res.v1[0, 0], [-5.9925, 1.9254, 3.2456], atol=2e-4)
    np.testing.assert_allclose(res.v2[0, 0], [-3.3125, -4.1966, -0.38529], atol=2e-4)


@pytest.mark.parametrize("prograde", [True, False])
def test_single_rev_reaches_r2_on_thousands_of_random_problems(prograde):
    rng = np.random.default_rng(21 if prograde else 22)
    r1, r2, tof = random_problems(rng, 4000, (20.0, 200.0))
    res = lambert.izzo2015(r1, r2, tof, MU, prograde=prograde)
    assert res.ok.shape == (4000, 1) and res.ok.all(), res.message
    err, v_end = reach_error(r1, r2, res.v1[:, 0], tof)
    assert err.max() < 1e-10
    rel_v2 = np.linalg.norm(v_end - res.v2[:, 0], axis=1) / np.linalg.norm(res.v2[:, 0], axis=1)
    assert rel_v2.max() < 1e-9
    assert res.iterations.max() <= 5  # Householder from Izzo's guesses: 2-3 steps typically
    # the direction of motion is what was asked for
    hz = np.cross(r1, res.v1[:, 0])[:, 2]
    assert np.all(hz > 0) if prograde else np.all(hz < 0)


@pytest.mark.parametrize("prograde", [True, False])
def test_single_rev_agrees_with_independent_bisection_solver(prograde):
    rng = np.random.default_rng(23 if prograde else 24)
    r1, r2, tof = random_problems(rng, 3000, (20.0, 200.0), flat=prograde)
    res = lambert.izzo2015(r1, r2, tof, MU, prograde=prograde)
    v1_ref, v2_ref, valid = bisection_lambert(r1, r2, tof, MU, prograde=prograde)
    assert valid.sum() > 2900  # the reference bracketed (nearly) every problem
    assert res.ok[valid, 0].all()
    d1 = np.linalg.norm(res.v1[valid, 0] - v1_ref[valid], axis=1) / np.linalg.norm(v1_ref[valid], axis=1)
    d2 = np.linalg.norm(res.v2[valid, 0] - v2_ref[valid], axis=1) / np.linalg.norm(v2_ref[valid], axis=1)
    assert d1.max() < 1e-8 and d2.max() < 1e-8


def test_hyperbolic_and_near_parabolic_zero_rev_transfers():
    """Short times of flight (hyperbolic, x > 1) and times around the parabolic one (x ~ 1, Battin)."""
    rng = np.random.default_rng(25)
    r1, r2, _ = random_problems(rng, 2000, (1.0, 2.0))
    # fast (up to ~400 km/s) but not absurd: faster, nearly radial hyperbolae make the single-step Kepler
    # check itself ill-conditioned (the Lambert solution still agrees with the bisection solver there)
    tof = rng.uniform(10.0, 60.0, 2000) * DAY
    res = lambert.izzo2015(r1, r2, tof, MU)
    assert res.ok.all()
    err, _ = reach_error(r1, r2, res.v1[:, 0], tof)
    assert err.max() < 1e-10
    energy = 0.5 * np.sum(res.v1[:, 0] ** 2, axis=1) - MU / np.linalg.norm(r1, axis=1)
    assert (energy > 0).sum() > 300 and (energy < 0).sum() > 100
    # around the parabolic time of flight: (Euler/Lambert) t_p = sqrt(2/mu)/3 (s^1.5 -+ (s - c)^1.5)
    r1n, r2n = np.linalg.norm(r1, axis=1), np.linalg.norm(r2, axis=1)
    c = np.linalg.norm(r2 - r1, axis=1)
    s = 0.5 * (r1n + r2n + c)
    short = np.cross(r1, r2)[:, 2] >= 0
    t_par = np.sqrt(2 / MU) / 3 * (s**1.5 - np.where(short, 1, -1) * (s - c) ** 1.5)
    for f in (1 - 1e-3, 1 - 1e-8, 1.0, 1 + 1e-8, 1 + 1e-3):
        res = lambert.izzo2015(r1, r2, f * t_par, MU)
        assert res.ok.all()
        err, _ = reach_error(r1, r2, res.v1[:, 0], f * t_par)
        assert err.max() < 1e-10
        if f == 1.0:
            energy = 0.5 * np.sum(res.v1[:, 0] ** 2, axis=1) - MU / r1n
            assert np.max(np.abs(energy) / (MU / r1n)) < 1e-8


def _mean_anomaly(r, v):
    el = state_to_elements(r, v, MU)
    e, nu = el["e"], el["nu"]
    ea = 2 * np.arctan2(np.sqrt(1 - e) * np.sin(nu / 2), np.sqrt(1 + e) * np.cos(nu / 2))
    return ea - e * np.sin(ea), np.sqrt(MU / el["a"] ** 3)


def _revolutions(r1, v1, tof):
    """Whole revolutions of the ellipse from (r1, v1) over tof, from its elements (independent of Izzo)."""
    m1, n = _mean_anomaly(r1, v1)
    m2, _ = _mean_anomaly(*kepler.propagate(r1, v1, tof, MU))
    return (n * tof - np.mod(m2 - m1, 2 * np.pi)) / (2 * np.pi)


@pytest.mark.parametrize("prograde", [True, False])
def test_multi_rev_all_solutions_reach_r2_with_the_right_revolution_count(prograde):
    rng = np.random.default_rng(26)
    n = 3000
    r1, r2, tof = random_problems(rng, n, (300.0, 700.0), flat=True)
    res = lambert.izzo2015(r1, r2, tof, MU, max_revs=2, prograde=prograde)
    assert res.v1.shape == (n, 5, 3) and res.ok.shape == (n, 5) and res.status.shape == (n, 5)
    assert res.revs.tolist() == [0, 1, 1, 2, 2]
    assert res.ok[:, 0].all()
    # both branches of M revolutions exist together; M revolutions possible implies M - 1 possible
    np.testing.assert_array_equal(res.ok[:, 1], res.ok[:, 2])
    np.testing.assert_array_equal(res.ok[:, 3], res.ok[:, 4])
    assert not np.any(res.ok[:, 3] & ~res.ok[:, 1])
    assert res.ok[:, 1].sum() > 500 and res.ok[:, 3].sum() > 100  # the branches are really exercised
    missing = ~res.ok
    assert np.all(res.status[missing] == lambert.NO_SOLUTION)
    assert np.all(np.isnan(res.v1[missing])) and np.all(np.isnan(res.v2[missing]))
    for j in range(5):
        m = res.ok[:, j]
        err, v_end = reach_error(r1[m], r2[m], res.v1[m, j], tof[m])
        assert err.max() < 1e-10, j
        np.testing.assert_allclose(v_end, res.v2[m, j], rtol=0, atol=1e-9 * np.abs(res.v2[m, j]).max())
        revs = _revolutions(r1[m], res.v1[m, j], tof[m])
        np.testing.assert_allclose(revs, res.revs[j], atol=1e-6)
    # left and right branches are different transfers (away from T_min where they merge)
    for j in (1, 3):
        m = res.ok[:, j]
        d = np.linalg.norm(res.v1[m, j] - res.v1[m, j + 1], axis=1)
        assert np.median(d) > 0.1
    assert res.iterations[res.ok].max() <= 10
    hz = np.cross(r1[:, None, :], np.nan_to_num(res.v1))[..., 2][res.ok]
    assert np.all(hz > 0) if prograde else np.all(hz < 0)


def _izzo_x(r1, r2, v1, tof):
    """Izzo's x of an elliptic transfer rebuilt from its orbit alone (Lagrange's form):
    x = cos(alpha / 2), alpha = dE + beta, sin(beta / 2) = +-sqrt((s - c) / 2a) (minus the long way)."""
    el1 = state_to_elements(r1, v1, MU)
    a, e = el1["a"], el1["e"]
    ecc = lambda nu: 2 * np.arctan2(np.sqrt(1 - e) * np.sin(nu / 2), np.sqrt(1 + e) * np.cos(nu / 2))
    el2 = state_to_elements(*kepler.propagate(r1, v1, tof, MU), MU)
    de = np.mod(ecc(el2["nu"]) - ecc(el1["nu"]), 2 * np.pi)
    r1n, r2n = np.linalg.norm(r1, axis=1), np.linalg.norm(r2, axis=1)
    c = np.linalg.norm(r2 - r1, axis=1)
    s = 0.5 * (r1n + r2n + c)
    long_way = np.einsum("ij,ij->i", np.cross(r1, r2), np.cross(r1, v1)) < 0
    beta = 2 * np.arcsin(np.sqrt((s - c) / (2 * a))) * np.where(long_way, -1, 1)
    return np.cos((de + beta) / 2), a, s


def test_multi_rev_branch_order_left_has_the_smaller_x():
    """Columns 2M-1 / 2M are the left / right branch: x (rebuilt from each orbit) is smaller on the left."""
    rng = np.random.default_rng(27)
    r1, r2, tof = random_problems(rng, 1500, (400.0, 700.0), flat=True)
    res = lambert.izzo2015(r1, r2, tof, MU, max_revs=2)
    for j in (1, 3):
        m = res.ok[:, j]
        assert m.sum() > 200
        xl, a, s = _izzo_x(r1[m], r2[m], res.v1[m, j], tof[m])
        xr, _, _ = _izzo_x(r1[m], r2[m], res.v1[m, j + 1], tof[m])
        np.testing.assert_allclose(a, s / 2 / (1 - xl**2), rtol=1e-9)  # the rebuilt x is Izzo's x
        assert np.all(xl < xr) and np.all(np.abs(xl) < 1) and np.all(np.abs(xr) < 1)


@pytest.mark.skipif(np.finfo(np.longdouble).eps > 1e-18, reason="needs x87 extended precision as the reference")
def test_time_of_flight_function_accurate_across_the_battin_switch():
    """T(x) near the parabola (Battin's series inside BATTIN_BAND, Lancaster's form outside) against
    Lancaster's form in extended precision, on both sides of the switch."""
    ld = np.longdouble
    rng = np.random.default_rng(32)
    worst = 0.0
    for _ in range(3000):
        lam = rng.uniform(-1.0, 0.95)
        x = 1.0 + rng.choice([0.02, 0.05, 0.099, 0.101, 0.2]) * rng.choice([-1.0, 1.0])
        xl, ll = ld(x), ld(lam)
        omx2 = 1 - xl * xl
        y = np.sqrt(1 - ll * ll * omx2)
        if omx2 > 0:
            psi = np.arctan2((y - xl * ll) * np.sqrt(omx2), xl * y + ll * omx2)
            ref = (psi / np.sqrt(omx2) - xl + ll * y) / omx2
        else:
            sq = np.sqrt(-omx2)
            ref = (np.arcsinh((y - xl * ll) * sq) / sq - xl + ll * y) / omx2
        worst = max(worst, float(abs(ld(lambert._tof(x, lam, 0)) - ref) / ref))
    assert worst < 1e-13


@pytest.mark.parametrize("revs", [1, 2])
def test_multi_rev_at_the_minimum_time_of_flight(revs):
    """Just below T_min(M): NO_SOLUTION; just above: both branches, distinct and accurate. T_min is the
    minimum of T(x) over a dense scan."""
    rng = np.random.default_rng(33)
    r1, r2, _ = random_problems(rng, 200, (1.0, 2.0), flat=True)
    r1n, r2n = np.linalg.norm(r1, axis=1), np.linalg.norm(r2, axis=1)
    c = np.linalg.norm(r2 - r1, axis=1)
    s = 0.5 * (r1n + r2n + c)
    lam = np.sqrt(1 - c / s) * np.where(np.cross(r1, r2)[:, 2] < 0, -1, 1)
    t_min = np.empty(200)
    grid = np.linspace(-0.999, 0.999, 4001)
    for k, lk in enumerate(lam):
        t_min[k] = lambert._tmin(lk, revs, math.acos(lk) + lk * math.sqrt(1 - lk * lk))[1]
        scan = min(lambert._tof(x, lk, revs) for x in grid[::8])
        assert t_min[k] <= scan * (1 + 1e-12) and t_min[k] >= scan * (1 - 1e-3)
    tof_min = t_min / np.sqrt(2 * MU / s**3)
    cols = [2 * revs - 1, 2 * revs]
    below = lambert.izzo2015(r1, r2, tof_min * (1 - 1e-7), MU, max_revs=revs)
    assert np.all(below.status[:, cols] == lambert.NO_SOLUTION) and below.ok[:, 0].all()
    for f in (1 + 1e-9, 1 + 1e-6, 1 + 1e-3):
        res = lambert.izzo2015(r1, r2, tof_min * f, MU, max_revs=revs)
        assert res.ok.all()
        for j in cols:
            err, _ = reach_error(r1, r2, res.v1[:, j], tof_min * f)
            assert err.max() < 1e-10
        assert np.all(np.linalg.norm(res.v1[:, cols[0]] - res.v1[:, cols[1]], axis=1) > 1e-5)
        assert res.iterations[:, cols].max() <= 12


def test_multi_rev_too_short_tof_has_no_solution_status():
    """tof below T_min(N) for N revolutions: NO_SOLUTION for those columns, the others still solve."""
    r1 = np.array([AU, 0.0, 0.0])
    r2 = np.array([0.0, 1.1 * AU, 0.0])
    tofs = np.array([60.0, 400.0, 600.0, 1000.0, 1500.0]) * DAY
    res = lambert.izzo2015(r1, r2, tofs, MU, max_revs=3)
    ok, no = lambert.OK, lambert.NO_SOLUTION
    assert res.status.tolist() == [
        [ok] + [no] * 6,
        [ok] + [no] * 6,  # 400 d is below the one-revolution minimum for this geometry
        [ok] * 3 + [no] * 4,
        [ok] * 5 + [no] * 2,
        [ok] * 7,
    ]
    m = res.ok
    err, _ = reach_error(np.tile(r1, (m.sum(), 1)), np.tile(r2, (m.sum(), 1)), res.v1[m],
                         np.repeat(tofs, m.sum(axis=1)))
    assert err.max() < 1e-10


@pytest.mark.parametrize("angle", [math.pi, 0.0])
@pytest.mark.parametrize("eps", [1e-3, 1e-6, 1e-9])
def test_nearly_collinear_geometry_still_accurate(angle, eps):
    """Transfer angles within eps of 180 or 0 degrees (but above DEGENERATE_SIN) keep full accuracy."""
    rng = np.random.default_rng(31)
    n = 300
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    w = np.cross(u, rng.normal(size=(n, 3)))
    w /= np.linalg.norm(w, axis=1)[:, None]
    theta = angle + (eps if angle == 0.0 else -eps)
    r1 = u * rng.uniform(0.8, 1.3, n)[:, None] * AU
    r2 = (u * np.cos(theta) + w * np.sin(theta)) * rng.uniform(0.8, 1.3, n)[:, None] * AU
    tof = rng.uniform(100.0, 700.0, n) * DAY
    res = lambert.izzo2015(r1, r2, tof, MU, max_revs=1)
    assert res.ok[:, 0].all() and res.ok[:, 1:].any()
    for j in range(3):
        m = res.ok[:, j]
        err, _ = reach_error(r1[m], r2[m], res.v1[m, j], tof[m])
        assert err.max() < 1e-10, j


def test_degenerate_and_invalid_problems_are_statuses_not_exceptions():
    r1 = np.array([AU, 0.0, 0.0])
    r2 = np.array(
        [
            [0.0, 1.2 * AU, 0.0],  # fine
            [-1.2 * AU, 0.0, 0.0],  # 180 degrees: plane undefined
            [2.0 * AU, 0.0, 0.0],  # 0 degrees
            [0.0, 1.2 * AU, 0.0],  # tof <= 0
            [0.0, 1.2 * AU, 0.0],  # tof NaN
            [0.0, 0.0, 0.0],  # zero position
            [np.nan, 1.0, 0.0],  # non-finite position
        ]
    )
    tof = np.array([100.0, 100.0, 100.0, -5.0, np.nan, 100.0, 100.0]) * DAY
    res = lambert.izzo2015(r1, r2, tof, MU, max_revs=1)
    expected = [lambert.OK, lambert.DEGENERATE, lambert.DEGENERATE, lambert.BAD_TOF, lambert.BAD_TOF,
                lambert.BAD_INPUT, lambert.BAD_INPUT]
    assert res.status[:, 0].tolist() == expected
    assert res.ok[0, 0] and not res.ok[1:].any()
    assert np.all(np.isnan(res.v1[1:])) and np.all(np.isnan(res.v2[1:]))
    assert "r1 and r2 collinear" in res.message
    zero = lambert.izzo2015(r1, r2[0], 0.0, MU)
    assert zero.status.tolist() == [[lambert.BAD_TOF]]


def test_broadcasting_shapes_and_bad_arguments():
    rng = np.random.default_rng(28)
    r1, r2, tof = random_problems(rng, 50, (30.0, 90.0))
    full = lambert.izzo2015(np.tile(r1[0], (50, 1)), r2, np.full(50, tof[0]), MU)
    b = lambert.izzo2015(r1[0], r2, tof[0], MU)
    np.testing.assert_array_equal(full.v1, b.v1)
    one = lambert.izzo2015(r1[0], r2[0], tof[0], MU, max_revs=2)
    assert one.v1.shape == (1, 5, 3) and one.iterations.shape == (1, 5)
    with pytest.raises(ValueError, match="expected r1 of shape"):
        lambert.izzo2015(np.ones((5, 2)), r2[:5], tof[:5], MU)
    with pytest.raises(ValueError, match="common n"):
        lambert.izzo2015(r1[:5], r2[:6], tof[:5], MU)
    with pytest.raises(ValueError, match="expected tof scalar"):
        lambert.izzo2015(r1[:5], r2[:5], np.ones((5, 1)), MU)
    with pytest.raises(ValueError, match="expected mu > 0"):
        lambert.izzo2015(r1, r2, tof, 0.0)
    with pytest.raises(ValueError, match="expected max_revs"):
        lambert.izzo2015(r1, r2, tof, MU, max_revs=-1)


def test_serial_and_parallel_kernels_agree_bitwise():
    rng = np.random.default_rng(29)
    r1, r2, tof = random_problems(rng, 3000, (100.0, 700.0))
    a = lambert.izzo2015(r1, r2, tof, MU, max_revs=2, parallel=False)
    b = lambert.izzo2015(r1, r2, tof, MU, max_revs=2, parallel=True)
    np.testing.assert_array_equal(a.v1, b.v1)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)


def test_runs_without_jit_and_matches_compiled():
    code = (
        "import numpy as np\n"
        "from kust import lambert\n"
        "r1 = np.array([[1.5e8, 0.0, 0.0], [1.2e8, 3e7, 1e6]]); r2 = np.array([[0.0, 1.6e8, 1e6], [-1e8, 1.1e8, 0.0]])\n"
        "res = lambert.izzo2015(r1, r2, np.array([1e7, 4e7]), 1.32712440018e11, max_revs=1)\n"
        "print(repr(res.v1.tolist())); print(repr(res.status.tolist()))\n"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    v1_txt, st_txt = out.stdout.strip().splitlines()
    r1 = np.array([[1.5e8, 0.0, 0.0], [1.2e8, 3e7, 1e6]])
    r2 = np.array([[0.0, 1.6e8, 1e6], [-1e8, 1.1e8, 0.0]])
    res = lambert.izzo2015(r1, r2, np.array([1e7, 4e7]), MU, max_revs=1)
    assert eval(st_txt) == res.status.tolist()
    np.testing.assert_allclose(np.array(eval(v1_txt.replace("nan", "float('nan')"))), res.v1, rtol=1e-12)


def test_best_dv_picks_the_lowest_cost_column():
    rng = np.random.default_rng(30)
    r1, r2, tof = random_problems(rng, 400, (400.0, 700.0), flat=True)
    r2[0] = -r1[0]  # one problem with no solution at all (180 degrees)
    res = lambert.izzo2015(r1, r2, tof, MU, max_revs=2)
    # references: velocities of circular orbits at r1, r2 (like a body's state)
    def circ(r):
        rn = np.linalg.norm(r, axis=1)
        t = np.cross([0.0, 0.0, 1.0], r)
        return t / np.linalg.norm(t, axis=1)[:, None] * np.sqrt(MU / rn)[:, None]
    vd, va = circ(r1), circ(r2)
    ch = lambert.best_dv(res, vd, va)
    cost = np.linalg.norm(res.v1 - vd[:, None], axis=2) + np.linalg.norm(res.v2 - va[:, None], axis=2)
    cost = np.where(res.ok, cost, np.inf)
    assert ch.column[0] == -1 and not ch.ok[0] and np.isinf(ch.dv[0]) and np.all(np.isnan(ch.v1[0]))
    good = np.arange(1, 400)
    np.testing.assert_array_equal(ch.column[good], np.argmin(cost[good], axis=1))
    np.testing.assert_allclose(ch.dv[good], cost[good].min(axis=1), rtol=1e-14)
    np.testing.assert_array_equal(ch.revs[good], res.revs[ch.column[good]])
    np.testing.assert_array_equal(ch.v1[good], res.v1[good, ch.column[good]])
    assert len(set(ch.column[good].tolist())) > 1  # the choice really varies
    # a reference equal to one solution's velocities makes that column cost zero
    target = res.v1[5, 0][None], res.v2[5, 0][None]
    one = lambert.best_dv(lambert.LambertResult(res.v1[5:6], res.v2[5:6], res.ok[5:6], res.status[5:6],
                                                res.iterations[5:6], res.revs), *target)
    assert one.column.tolist() == [0] and one.dv[0] == 0.0
    # a free departure excess (GTOC4 launch: 4 km/s) is subtracted and floored at zero
    dep_only = lambert.best_dv(res, v_dep_ref=vd, dep_free=4.0)
    raw = np.where(res.ok, np.linalg.norm(res.v1 - vd[:, None], axis=2), np.inf)
    np.testing.assert_allclose(dep_only.dv[good], np.maximum(0, raw[good].min(axis=1) - 4.0), rtol=1e-14)
    with pytest.raises(ValueError, match="expected v_dep_ref or v_arr_ref"):
        lambert.best_dv(res)
