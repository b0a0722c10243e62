"""Kepler propagation by universal variables: invariants, closed forms, round trips, STM, statuses."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from kust import kepler
from kust.constants import AU, DAY, MU_SUN
from kust.elements import elements_to_state

MU = MU_SUN


@pytest.fixture(scope="session", autouse=True)
def warm_jit():
    """Compile the kernels once (serial, parallel, STM) so tests measure nothing but correctness."""
    r = np.array([[AU, 0.0, 0.0]])
    v = np.array([[0.0, 30.0, 0.0]])
    for par in (False, True):
        kepler.propagate_batch(r, v, 10 * DAY, MU, parallel=par)
        kepler.propagate_batch(r, v, 10 * DAY, MU, stm=True, parallel=par)


def random_ellipses(rng, n, e_max=0.95):
    el = np.column_stack(
        [
            rng.uniform(0.5, 5.0, n) * AU,
            rng.uniform(0.0, e_max, n),
            rng.uniform(0.0, math.pi, n),
            rng.uniform(0.0, 2 * math.pi, n),
            rng.uniform(0.0, 2 * math.pi, n),
        ]
    )
    m0 = rng.uniform(0.0, 2 * math.pi, n)
    return el, m0


def energy(r, v):
    return 0.5 * np.einsum("ij,ij->i", v, v) - MU / np.linalg.norm(r, axis=1)


def perifocal_state(p, e, nu, mu=MU):
    """State on a conic of semi-latus rectum p and eccentricity e at true anomaly nu (perifocal frame)."""
    rn = p / (1.0 + e * np.cos(nu))
    r = np.stack([rn * np.cos(nu), rn * np.sin(nu), np.zeros_like(nu)], axis=-1)
    v = np.sqrt(mu / p)[:, None] * np.stack([-np.sin(nu), e + np.cos(nu), np.zeros_like(nu)], axis=-1)
    return r, v


def rotate(x, rng):
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return x @ q.T, q


def test_agrees_with_closed_form_elliptic_solution():
    rng = np.random.default_rng(11)
    el, m0 = random_ellipses(rng, 3000)
    r0, v0 = elements_to_state(el, m0, MU)
    n_mot = np.sqrt(MU / el[:, 0] ** 3)
    dt = rng.uniform(-3000.0, 3000.0, el.shape[0]) * DAY  # up to many periods, both signs
    res = kepler.propagate_batch(r0, v0, dt, MU)
    assert np.all(res.status == kepler.KEPLER_OK)
    r_ref, v_ref = elements_to_state(el, np.mod(m0 + n_mot * dt, 2 * math.pi), MU)
    rel_r = np.linalg.norm(res.r - r_ref, axis=1) / np.linalg.norm(r_ref, axis=1)
    rel_v = np.linalg.norm(res.v - v_ref, axis=1) / np.linalg.norm(v_ref, axis=1)
    assert rel_r.max() < 1e-10
    assert rel_v.max() < 1e-10
    assert res.iterations.max() <= 12


def test_energy_and_angular_momentum_conserved_on_all_conics():
    rng = np.random.default_rng(12)
    n = 2000
    r_dir = rng.normal(size=(n, 3))
    r_dir /= np.linalg.norm(r_dir, axis=1)[:, None]
    r0 = r_dir * rng.uniform(0.3, 3.0, n)[:, None] * AU
    v_esc = np.sqrt(2 * MU / np.linalg.norm(r0, axis=1))
    v_dir = rng.normal(size=(n, 3))
    v_dir /= np.linalg.norm(v_dir, axis=1)[:, None]
    v0 = v_dir * (v_esc * rng.uniform(0.2, 1.8, n))[:, None]  # ellipses and hyperbolae
    dt = rng.uniform(-800.0, 800.0, n) * DAY
    res = kepler.propagate_batch(r0, v0, dt, MU)
    assert np.all(res.status == kepler.KEPLER_OK)
    e0, e1 = energy(r0, v0), energy(res.r, res.v)
    scale = 0.5 * np.einsum("ij,ij->i", v0, v0) + MU / np.linalg.norm(r0, axis=1)
    assert np.max(np.abs(e1 - e0) / scale) < 1e-11
    h0, h1 = np.cross(r0, v0), np.cross(res.r, res.v)
    assert np.max(np.linalg.norm(h1 - h0, axis=1) / np.linalg.norm(h0, axis=1)) < 1e-11
    assert (e0 > 0).sum() > 200 and (e0 < 0).sum() > 200  # both kinds really tested


def test_forward_backward_round_trip():
    rng = np.random.default_rng(13)
    el, m0 = random_ellipses(rng, 2000, e_max=0.99)
    r0, v0 = elements_to_state(el, m0, MU)
    dt = rng.uniform(1.0, 4000.0, el.shape[0]) * DAY
    r1, v1 = kepler.propagate(r0, v0, dt, MU)
    r2, v2 = kepler.propagate(r1, v1, -dt, MU)
    assert np.max(np.linalg.norm(r2 - r0, axis=1) / np.linalg.norm(r0, axis=1)) < 1e-10
    assert np.max(np.linalg.norm(v2 - v0, axis=1) / np.linalg.norm(v0, axis=1)) < 1e-10


def test_hyperbolic_against_hyperbolic_kepler_equation():
    rng = np.random.default_rng(14)
    n = 500
    e = rng.uniform(1.05, 5.0, n)
    a = -rng.uniform(0.2, 3.0, n) * AU
    p = a * (1 - e * e)
    h0 = rng.uniform(-2.0, 2.0, n)
    dt = rng.uniform(-300.0, 300.0, n) * DAY
    n_mot = np.sqrt(MU / (-a) ** 3)
    m1 = e * np.sinh(h0) - h0 + n_mot * dt
    h1 = np.arcsinh(m1 / e)  # Newton on e sinh H - H = M from a safe start
    for _ in range(100):
        h1 -= (e * np.sinh(h1) - h1 - m1) / (e * np.cosh(h1) - 1)
    nu = lambda hh: 2 * np.arctan(np.sqrt((e + 1) / (e - 1)) * np.tanh(hh / 2))
    r0, v0 = perifocal_state(p, e, nu(h0))
    r_ref, v_ref = perifocal_state(p, e, nu(h1))
    r0, q = rotate(r0, rng)
    v0 = v0 @ q.T
    r_ref, v_ref = r_ref @ q.T, v_ref @ q.T
    r1, v1 = kepler.propagate(r0, v0, dt, MU)
    assert np.max(np.linalg.norm(r1 - r_ref, axis=1) / np.linalg.norm(r_ref, axis=1)) < 1e-10
    assert np.max(np.linalg.norm(v1 - v_ref, axis=1) / np.linalg.norm(v_ref, axis=1)) < 1e-10


@pytest.mark.parametrize("de", [0.0, 1e-12, -1e-12, 1e-8, -1e-8, 1e-5, -1e-5])
def test_parabolic_and_near_parabolic(de):
    """Exactly and nearly parabolic orbits against Barker's equation (the parabola's closed form)."""
    rng = np.random.default_rng(15)
    n = 200
    q_peri = rng.uniform(0.3, 1.5, n) * AU
    p = 2 * q_peri
    d0 = rng.uniform(-3.0, 3.0, n)  # D = tan(nu/2)
    dt = rng.uniform(-200.0, 200.0, n) * DAY
    # Barker: sqrt(mu/p^3) * 2 t = D + D^3/3 -> solve the cubic for D1 (Cardano, one real root)
    t0 = (d0 + d0**3 / 3) / (2 * np.sqrt(MU / p**3))
    b = 3 * 2 * np.sqrt(MU / p**3) * (t0 + dt)
    w = np.cbrt(0.5 * b + np.sqrt(0.25 * b * b + 1.0))
    d1 = w - 1.0 / w
    r0, v0 = perifocal_state(p, 1.0, 2 * np.arctan(d0))
    r_ref, v_ref = perifocal_state(p, 1.0, 2 * np.arctan(d1))
    v0 = v0 * math.sqrt(1.0 + de)  # nudge the energy off zero: both sides of the parabola
    res = kepler.propagate_batch(r0, v0, dt, MU)
    assert np.all(res.status == kepler.KEPLER_OK)
    assert res.iterations.max() <= 8
    # energy and angular momentum hold to round-off on every side of the parabola
    h0, h1 = np.cross(r0, v0), np.cross(res.r, res.v)
    assert np.max(np.linalg.norm(h1 - h0, axis=1) / np.linalg.norm(h0, axis=1)) < 1e-11
    if de == 0.0:
        assert np.max(np.linalg.norm(res.r - r_ref, axis=1) / np.linalg.norm(r_ref, axis=1)) < 1e-10
        assert np.max(np.linalg.norm(res.v - v_ref, axis=1) / np.linalg.norm(v_ref, axis=1)) < 1e-10
    else:  # continuity across e = 1: the state moves by O(de), not more
        rel = np.linalg.norm(res.r - r_ref, axis=1) / np.linalg.norm(r_ref, axis=1)
        assert rel.max() < 1e-10 + 50 * abs(de)


def test_single_state_many_times_broadcasts_and_matches_loop():
    r0 = np.array([AU, 0.1 * AU, 0.0])
    v0 = np.array([1.0, 29.0, 1.5])
    dts = np.linspace(-500.0, 500.0, 41) * DAY
    r, v = kepler.propagate(r0, v0, dts, MU)
    assert r.shape == (41, 3) and v.shape == (41, 3)
    for k in (0, 7, 20, 40):
        rk, vk = kepler.propagate(r0[None], v0[None], dts[k], MU)
        np.testing.assert_array_equal(rk[0], r[k])
        np.testing.assert_array_equal(vk[0], v[k])
    np.testing.assert_array_equal(r[20], r0)  # dt = 0 is the identity


def test_grid_of_states_and_time_steps():
    rng = np.random.default_rng(18)
    el, m0 = random_ellipses(rng, 7)
    r0, v0 = elements_to_state(el, m0, MU)
    dts = np.linspace(0.0, 120.0, 13) * DAY
    r, v = kepler.propagate_grid(r0, v0, dts, MU)
    assert r.shape == (7, 13, 3) and v.shape == (7, 13, 3)
    for k in (0, 3, 6):
        rk, vk = kepler.propagate(r0[k], v0[k], dts, MU)
        np.testing.assert_array_equal(r[k], rk)
        np.testing.assert_array_equal(v[k], vk)
    np.testing.assert_array_equal(r[:, 0], r0)
    with pytest.raises(ValueError, match="expected dts of shape"):
        kepler.propagate_grid(r0, v0, np.ones((2, 2)), MU)


def test_serial_and_parallel_kernels_agree_bitwise():
    rng = np.random.default_rng(16)
    el, m0 = random_ellipses(rng, 5000)
    r0, v0 = elements_to_state(el, m0, MU)
    dt = rng.uniform(-400.0, 400.0, el.shape[0]) * DAY
    a = kepler.propagate_batch(r0, v0, dt, MU, parallel=False)
    b = kepler.propagate_batch(r0, v0, dt, MU, parallel=True)
    np.testing.assert_array_equal(a.r, b.r)
    np.testing.assert_array_equal(a.v, b.v)


def _fd_stm(r0, v0, dt):
    x0 = np.concatenate([r0, v0])
    jac = np.empty((6, 6))
    for q in range(6):
        h = 1e-7 * (np.linalg.norm(r0) if q < 3 else np.linalg.norm(v0))
        xp, xm = x0.copy(), x0.copy()
        xp[q] += h
        xm[q] -= h
        a = np.concatenate(kepler.propagate(xp[:3], xp[3:], dt, MU)).ravel()
        b = np.concatenate(kepler.propagate(xm[:3], xm[3:], dt, MU)).ravel()
        jac[:, q] = (a - b) / (2 * h)
    return jac


@pytest.mark.parametrize(
    "r0, v0, dt_days",
    [
        ([AU, 0.0, 0.0], [0.0, 29.0, 2.0], 100.0),  # ellipse, part of a revolution
        ([AU, 0.2 * AU, 0.1 * AU], [-3.0, 25.0, 4.0], 1500.0),  # several revolutions (secular terms)
        ([AU, 0.0, 0.0], [5.0, 40.0, 3.0], -200.0),  # hyperbola, backwards
        ([AU, 0.0, 0.0], [0.0, 42.12, 0.0], 150.0),  # close to parabolic
    ],
)
def test_stm_against_finite_differences_and_symplectic(r0, v0, dt_days):
    r0 = np.array(r0, dtype=float)
    v0 = np.array(v0, dtype=float)
    _, _, phi = kepler.propagate_stm(r0, v0, dt_days * DAY, MU)
    phi = phi[0]
    fd = _fd_stm(r0, v0, dt_days * DAY)
    # blocks in their own units: position/position, position/velocity, ...
    for rows in (slice(0, 3), slice(3, 6)):
        for cols in (slice(0, 3), slice(3, 6)):
            blk, ref = phi[rows, cols], fd[rows, cols]
            assert np.max(np.abs(blk - ref)) < 1e-6 * max(np.max(np.abs(ref)), 1e-30)
    j = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.eye(3), np.zeros((3, 3))]])
    s = phi.T @ j @ phi
    assert np.max(np.abs(s - j)) < 1e-9 * np.max(np.abs(phi)) ** 2


def test_stm_zero_dt_is_identity_and_state_matches_propagate():
    rng = np.random.default_rng(17)
    el, m0 = random_ellipses(rng, 50)
    r0, v0 = elements_to_state(el, m0, MU)
    dt = rng.uniform(-300.0, 300.0, 50) * DAY
    dt[0] = 0.0
    r, v, phi = kepler.propagate_stm(r0, v0, dt, MU)
    rr, vv = kepler.propagate(r0, v0, dt, MU)
    assert np.max(np.linalg.norm(r - rr, axis=1) / np.linalg.norm(rr, axis=1)) < 1e-13
    assert np.max(np.linalg.norm(v - vv, axis=1) / np.linalg.norm(vv, axis=1)) < 1e-13
    np.testing.assert_array_equal(phi[0], np.eye(6))


def test_per_element_failures_are_statuses_not_exceptions():
    r0 = np.array([[AU, 0.0, 0.0], [0.0, 0.0, 0.0], [AU, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    v0 = np.array([[0.0, 30.0, 0.0]] * 4)
    dt = np.array([DAY, DAY, np.inf, DAY])
    res = kepler.propagate_batch(r0, v0, dt, MU)
    assert res.status.tolist() == [kepler.KEPLER_OK, kepler.KEPLER_BAD_INPUT, kepler.KEPLER_BAD_INPUT, kepler.KEPLER_BAD_INPUT]
    assert np.all(np.isfinite(res.r[0])) and np.all(np.isnan(res.r[1:]))
    assert "3 of 4 failed" in res.message
    r, v = kepler.propagate(r0, v0, dt, MU)  # the plain wrapper: NaN rows, no exception
    np.testing.assert_array_equal(r, res.r)
    assert np.all(np.isnan(v[1:])) and np.all(np.isfinite(v[0]))
    _, _, phi = kepler.propagate_stm(r0, v0, dt, MU)
    assert np.all(np.isnan(phi[1:])) and np.all(np.isfinite(phi[0]))


def test_runs_without_jit_and_matches_compiled():
    code = (
        "import numpy as np\n"
        "from kust import kepler\n"
        "r = np.array([[1.5e8, 1e7, 0.0], [1.2e8, 3e7, 1e6]]); v = np.array([[1.0, 29.0, 0.5], [-5.0, 40.0, 2.0]])\n"
        "out = kepler.propagate_stm(r, v, np.array([3e7, -2e7]), 1.32712440018e11)\n"
        "print(repr([o.tolist() for o in out]))\n"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    got = [np.array(o) for o in eval(out.stdout)]
    r = np.array([[1.5e8, 1e7, 0.0], [1.2e8, 3e7, 1e6]])
    v = np.array([[1.0, 29.0, 0.5], [-5.0, 40.0, 2.0]])
    want = kepler.propagate_stm(r, v, np.array([3e7, -2e7]), MU)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12 * np.abs(w).max())


@pytest.mark.parametrize(
    "r, v, dt, mu, what",
    [
        (np.zeros((4, 2)), np.zeros((4, 3)), 1.0, MU, "expected r of shape"),
        (np.ones((4, 3)), np.ones((5, 3)), 1.0, MU, "expected r, v, dt with a common n"),
        (np.ones((4, 3)), np.ones((4, 3)), np.ones((4, 2)), MU, "expected dt scalar"),
        (np.ones((4, 3)), np.ones((4, 3)), 1.0, -1.0, "expected mu > 0"),
    ],
)
def test_bad_arguments_raise_value_error(r, v, dt, mu, what):
    with pytest.raises(ValueError, match=what):
        kepler.propagate(r, v, dt, mu)
