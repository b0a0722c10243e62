"""Tmin boundary-value problems: the analytic spiral, a reduced-revolution 3-D problem, the outer problem.

Iteration counts are bounded, never wall time.
"""

import dataclasses
import math

import numpy as np
import pytest

from kust.tmin import analytic
from kust.tmin import dynamics as D
from kust.tmin import solver as S

MU = 398600.4415
C = 3500 * 9.80665 / 1000


def test_spiral_matches_analytic_tmin():
    r0, rf, revs = 7000.0, 7700.0, 20
    leg = S.LegSpec(mu=MU, x0=(r0, 0, 0, 0, 0), xf=(rf, 0, 0, 0, 0), L0=0.0, Lf=2 * math.pi * revs, m0_kg=1000.0, c_kms=C,
                    time_mode="free_t0")
    res = S.solve_tmin(leg)
    assert res.success, res.message
    ref = analytic.spiral_tmin(MU, r0, rf, leg.Lf, 1000.0, C)
    assert res.thrust_n == pytest.approx(ref, rel=5e-5)
    # the c -> inf limit is a different number: the test can tell the mass flow apart
    inf = 1000 * ((MU / r0) ** 2 - (MU / rf) ** 2) / (4 * MU * leg.Lf) * 1000
    assert abs(res.thrust_n - inf) / inf > 2e-3
    # constant thrust: m_f = m0 - T dt / c
    assert res.final_mass_kg == pytest.approx(1000.0 - res.thrust_n / 1000 * res.duration_s / C, rel=1e-9)


@pytest.fixture(scope="module")
def leg3d():
    return S.LegSpec(mu=MU, x0=(7000.0, 0.01, 0.0, 0.02, 0.0), xf=(7700.0, 0.0, 0.02, 0.0, 0.01), L0=0.3, Lf=0.3 + 2 * math.pi * 10,
                     m0_kg=1000.0, c_kms=C, time_mode="free_tf")


@pytest.fixture(scope="module")
def sol3d(leg3d):
    return S.solve_tmin(leg3d)


def test_reduced_revolution_tmin_converges_with_bounded_iterations(sol3d):
    res = sol3d
    assert res.success, res.message
    assert max(abs(v) for v in res.residual) < 1e-10
    assert res.n_newton <= 40
    assert res.n_path_steps <= 30
    assert res.n_integrations <= 400
    assert 1.0 < res.thrust_n < 100.0
    # the history records every step, with the final residual last
    assert len(res.history) >= res.n_newton
    assert res.history[-1].residual_max < 1e-10
    assert {h.stage.split("/")[0] for h in res.history} >= {"om", "tmin"}
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.status = 5


def test_time_modes_agree_and_first_integral_holds(leg3d, sol3d):
    for mode in ("fixed", "free_t0"):
        leg = dataclasses.replace(leg3d, time_mode=mode, t0_s=sol3d.t0_s, tf_s=sol3d.tf_s)
        res = S.solve_tmin(leg)
        assert res.success, (mode, res.message)
        assert res.thrust_n == pytest.approx(sol3d.thrust_n, rel=1e-8)
    sh = S.Shooter(S.Problem(leg3d, mode=D.MODE_TMIN))
    s, Y, kf = sh.trajectory(sol3d.z)
    vals = [D.hamiltonian(Y[k].astype(complex), complex(kf * s[k]), 1.0 + 0j, sh.par, sh.sc.eph).real + Y[k, D.I_PLK]
            for k in range(0, len(s), max(1, len(s) // 40))]
    assert np.ptp(vals) < 1e-9
    assert abs(vals[0]) < 1e-10  # the transversality condition H + p_LK = 0 holds all along
    # no coast arcs: the switching function is positive (p_m <= 0)
    assert np.all(Y[:, D.I_PM] <= 1e-14)


def test_outer_problem_recovers_the_angular_range(leg3d, sol3d):
    """Tmin(dL1) = T1; from a solution at another range, the fixed-thrust problem with T1 returns dL1."""
    leg2 = dataclasses.replace(leg3d, Lf=leg3d.L0 + 2 * math.pi * 9)
    sol2 = S.solve_tmin(leg2)
    assert sol2.success
    assert sol2.thrust_n > sol3d.thrust_n  # T_min decreases with the angular range
    res = S.solve_fixed_thrust(leg2, sol3d.thrust_n, sol2.z, anchor="initial")
    assert res.success, res.message
    assert res.dL == pytest.approx(leg3d.Lf - leg3d.L0, rel=1e-8)


def test_range_for_thrust_matches_tmin_of_that_range(leg3d, sol3d):
    """The outer problem by Newton on T_min(dL): from the 9-revolution solution to the thrust of the 10-revolution one."""
    leg2 = dataclasses.replace(leg3d, Lf=leg3d.L0 + 2 * math.pi * 9)
    sol2 = S.solve_tmin(leg2)
    res = S.solve_range_for_thrust(leg2, sol3d.thrust_n, sol2.z, anchor="initial")
    assert res.success, res.message
    assert res.dL == pytest.approx(leg3d.Lf - leg3d.L0, rel=1e-8)
    assert res.thrust_n == pytest.approx(sol3d.thrust_n, rel=1e-9)
    assert 0 < res.n_path_steps <= 40


def test_reversed_leg_gives_the_same_tmin(leg3d, sol3d):
    """The same leg integrated from its arrival end (mass known at the end, p_m = 0 at the start)."""
    rev = S.LegSpec(mu=leg3d.mu, x0=leg3d.xf, xf=leg3d.x0, L0=leg3d.Lf, Lf=leg3d.L0, m0_kg=leg3d.m0_kg, c_kms=leg3d.c_kms,
                    time_mode="free_t0", tf_s=leg3d.t0_s, mass_at_end=True, du_km=leg3d.x0[0])
    res = S.solve_tmin(rev)
    assert res.success, res.message
    assert res.thrust_n == pytest.approx(sol3d.thrust_n, rel=1e-8)
    assert res.final_mass_kg == pytest.approx(sol3d.final_mass_kg, rel=1e-9)
    assert res.duration_s == pytest.approx(sol3d.duration_s, rel=1e-9)
    assert res.revs == pytest.approx(-sol3d.revs, rel=1e-12)



def test_start_parameter_moves_the_initial_orbit_and_continues_the_family(leg3d, sol3d):
    """param="start": the initial orbit as an analytic function of u (here p0 = 7000 u km). At u = 1 the
    residual is the plain problem's; df/du by complex step equals a central difference; and the
    family continues from u = 1 to u = 1.02 (p0 = 7140 km), where Newton on the plain problem agrees."""
    def start_of(u):
        u = np.atleast_1d(u)
        one = np.ones_like(u)
        return np.stack([7000.0 * u, 0.01 * one, 0.0 * one, 0.02 * one, 0.0 * one])

    z = np.array(sol3d.z)
    sh = S.Shooter(S.Problem(leg3d), param="start", start_of=start_of)
    plain = S.Shooter(S.Problem(leg3d))
    np.testing.assert_allclose(sh.residual(z, 1.0), plain.residual(z), rtol=0, atol=1e-14)
    f, J, fu = sh.jacobian(z, 1.0, with_tau=True, dsp=1.0)
    fd = (sh.residual(z, 1.0 + 1e-7) - sh.residual(z, 1.0 - 1e-7)) / 2e-7
    np.testing.assert_allclose(fu, fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd)))
    assert np.max(np.abs(fu)) > 1e-3
    z2, ok, n, msg = S.continuation(sh, z, sp0=1.0, sp1=1.02, tol=1e-10)
    assert ok, msg
    moved = dataclasses.replace(leg3d, x0=(7140.0, 0.01, 0.0, 0.02, 0.0), du_km=7000.0)
    zn, ok, it, nrm = S.newton(S.Shooter(S.Problem(moved)), z2, tol=1e-10)
    assert ok and it <= 1 and np.max(np.abs(zn - z2)) < 1e-7 * np.max(np.abs(z2))
    with pytest.raises(ValueError, match="start_of"):
        S.Shooter(S.Problem(leg3d), param="start")

class _NoisyLine:
    """f(z) = z - 1 plus deterministic pseudo-random noise of amplitude `noise` (an integration noise floor)."""

    def __init__(self, noise):
        self.noise = noise
        self.last_status = 0
        self.jacobians = 0

    def residual(self, z, sp=1.0):
        z = np.asarray(z, dtype=float)
        u = np.sin(z * 12.9898e3) * 43758.5453
        return z - 1.0 + self.noise * (2.0 * (u - np.floor(u)) - 1.0)

    def jacobian(self, z, sp=1.0, with_tau=False, dsp=0.0):
        self.jacobians += 1
        return self.residual(z), np.eye(len(z)), None


def test_newton_stops_at_the_noise_floor_instead_of_iterating_on():
    sh = _NoisyLine(noise=1e-9)  # below stall_factor * tol = 3e-9: accepted once steps stop halving |f|
    z, ok, it, nrm = S.newton(sh, np.array([3.0, -2.0]), tol=1e-10, max_iter=25)
    assert ok and it <= 3 and sh.jacobians <= 3  # iterating on to the backtracking failure took 6
    assert np.max(np.abs(z - 1.0)) < 5e-9
    # a floor above stall_factor * tol is not convergence
    sh = _NoisyLine(noise=1e-7)
    z, ok, it, nrm = S.newton(sh, np.array([3.0, -2.0]), tol=1e-10, max_iter=25)
    assert not ok
