"""The shooting core (kust.shooting) on small systems of known solution: Newton on a polynomial system
and on a sparse banded system of 200 unknowns, continuation along known curves (through a fold by
pseudo-arclength), singular and non-integrating systems. Iteration and evaluation counts are bounded."""

import dataclasses
import math

import numpy as np
import pytest
import scipy.sparse as sps

from kust import shooting as SH


class Poly3:
    """x^2 + y^2 + z^2 = 14, x y = 2, y z = 6 (a root at (1, 2, 3)); the parameter scales the right-hand sides."""

    last_status = 0

    def residual(self, z, param=1.0):
        x, y, w = z
        return np.array([x * x + y * y + w * w - 14.0 * param, x * y - 2.0 * param, y * w - 6.0 * param])

    def jacobian(self, z, param=1.0, with_param=False):
        x, y, w = z
        J = np.array([[2 * x, 2 * y, 2 * w], [y, x, 0.0], [0.0, w, y]])
        return self.residual(z, param), J, (np.array([-14.0, -2.0, -6.0]) if with_param else None)


class Banded:
    """(-u_{i-1} + 2 u_i - u_{i+1}) / h^2 + u_i^3 - g_i = 0 (i = 1..n, u_0 = u_{n+1} = 0), g such that
    u_i = param sin(pi x_i) solves it exactly; tridiagonal sparse (CSR) Jacobian."""

    def __init__(self, n=200):
        self.n = n
        self.h = 1.0 / (n + 1)
        self.x = self.h * np.arange(1, n + 1)
        self.L = sps.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1], format="csr") / self.h**2
        self.last_status = 0
        self.calls = 0

    def exact(self, param):
        return param * np.sin(math.pi * self.x)

    def g(self, param):
        u = self.exact(param)
        return self.L @ u + u**3

    def residual(self, z, param=1.0):
        self.calls += 1
        return self.L @ z + z**3 - self.g(param)

    def jacobian(self, z, param=1.0, with_param=False):
        J = (self.L + sps.diags(3 * z**2)).tocsr()
        fp = None
        if with_param:
            s = np.sin(math.pi * self.x)
            fp = -(self.L @ s + 3 * param**2 * s**3)
        return self.residual(z, param), J, fp


class Cubic:
    """z0^3 - z0 - p = 0 (an S-shaped curve with folds at z0 = -+1/sqrt(3)) and z1^2 - 4 = 0."""

    last_status = 0

    def residual(self, z, param):
        return np.array([z[0] ** 3 - z[0] - param, z[1] ** 2 - 4.0])

    def jacobian(self, z, param, with_param=False):
        J = np.array([[3 * z[0] ** 2 - 1.0, 0.0], [0.0, 2 * z[1]]])
        return self.residual(z, param), J, (np.array([-1.0, 0.0]) if with_param else None)


class Singular:
    """f = (z0^2, z1 - 1): J = diag(2 z0, 1) is singular at z0 = 0."""

    last_status = 0

    def residual(self, z, param=1.0):
        return np.array([z[0] ** 2, z[1] - 1.0])

    def jacobian(self, z, param=1.0, with_param=False):
        return self.residual(z), np.array([[2 * z[0], 0.0], [0.0, 1.0]]), (np.zeros(2) if with_param else None)


class Broken(Poly3):
    """Poly3 whose evaluation fails (like a trajectory that does not integrate) where x > 1.5."""

    def residual(self, z, param=1.0):
        self.last_status = 1 if z[0] > 1.5 else 0
        return super().residual(z, param)

    def jacobian(self, z, param=1.0, with_param=False):
        out = super().jacobian(z, param, with_param)
        self.last_status = 1 if z[0] > 1.5 else 0
        return out


def test_newton_solves_a_polynomial_system_with_bounded_counts():
    hist = []
    r = SH.newton(Poly3(), np.array([1.3, 1.7, 3.4]), 1.0, tol=1e-12, history=hist, stage="poly")
    assert r.success and r.status == 0 and r.message == "converged"
    np.testing.assert_allclose(r.x, [1.0, 2.0, 3.0], atol=1e-12)
    assert 2 <= r.nit <= 7 and r.njev == r.nit and r.nfev >= r.nit  # no Jacobian after the last step
    assert r.residual_max < 1e-12 and r.residual_norm >= r.residual_max
    # the list given is appended to, and the result carries the same steps: iteration 0 is the start
    assert tuple(hist) == r.history and len(r.history) == r.nit + 1
    assert [s.iteration for s in r.history] == list(range(r.nit + 1))
    assert all(s.stage == "poly" and s.tau == 1.0 for s in r.history)
    assert r.history[0].unknowns == (1.3, 1.7, 3.4) and r.history[-1].residual_max == r.residual_max
    norms = [s.residual_norm for s in r.history]
    assert all(b < a for a, b in zip(norms, norms[1:]))  # backtracking: |f| decreases at every accepted step
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.status = 3


def test_step_maps_onto_the_shooting_step_message_fields():
    s = SH.Step("newton", 0.5, 2, 1e-3, 5e-4, 0.25, (1.0, 2.0))
    assert (s.phase, s.parameter, s.step_length) == ("newton", 0.5, 0.25)
    assert s.as_dict() == {"stage": "newton", "tau": 0.5, "iteration": 2, "residual_norm": 1e-3, "residual_max": 5e-4,
                           "step": 0.25, "unknowns": [1.0, 2.0]}


def test_newton_with_max_step_and_scale():
    r = SH.newton(Poly3(), np.array([1.3, 1.7, 3.4]), 1.0, max_step=0.05, tol=1e-12)
    assert r.success and r.history[1].step < 1.0  # the first step was limited
    assert np.max(np.abs(np.subtract(r.history[1].unknowns, r.history[0].unknowns))) <= 0.05 + 1e-15
    # weights enter the norms and the tolerance test
    w = np.array([1e6, 1.0, 1.0])
    r2 = SH.newton(Poly3(), np.array([1.3, 1.7, 3.4]), 1.0, tol=1e-6, scale=w)
    f = Poly3().residual(r2.x)
    assert r2.success and r2.residual_max == pytest.approx(np.max(np.abs(w * f)))


def test_newton_on_a_sparse_banded_system_of_200_unknowns():
    sysb = Banded(200)
    z0 = 0.5 * sysb.exact(1.0) + 0.1 * sysb.x * (1 - sysb.x)
    r = SH.newton(sysb, z0, 1.0, tol=1e-9)
    assert r.success, r.message
    np.testing.assert_allclose(r.x, sysb.exact(1.0), atol=1e-11)
    assert r.nit <= 8 and r.njev <= 9
    # the same answer as through the dense Jacobian
    class Dense(Banded):
        def jacobian(self, z, param=1.0, with_param=False):
            f, J, fp = super().jacobian(z, param, with_param)
            return f, J.toarray(), fp
    rd = SH.newton(Dense(200), z0, 1.0, tol=1e-9)
    assert rd.nit == r.nit
    np.testing.assert_allclose(rd.x, r.x, atol=1e-12)


def test_factorize_dense_and_sparse_agree_and_equilibrate():
    rng = np.random.default_rng(7)
    n = 60
    A = sps.random(n, n, density=0.1, random_state=rng) + sps.eye(n) * 3
    # rows and columns over 24 decades: equilibration keeps the solve accurate
    D1, D2 = sps.diags(10.0 ** rng.uniform(-12, 12, n)), sps.diags(10.0 ** rng.uniform(-6, 6, n))
    J = (D1 @ A @ D2).tocsr()
    x = rng.standard_normal(n) / D2.diagonal()  # every unknown matters to b
    b = J @ x
    for M in (J, J.tocsc(), J.tocoo(), J.toarray()):
        np.testing.assert_allclose(SH.factorize(M)(b), x, rtol=1e-9)
    B = np.column_stack([b, 2 * b])
    np.testing.assert_allclose(SH.factorize(J)(B), np.column_stack([x, 2 * x]), rtol=1e-9)
    np.testing.assert_allclose(SH.factorize(J.toarray())(B), np.column_stack([x, 2 * x]), rtol=1e-9)
    for M in (np.array([[1.0, 2.0], [2.0, 4.0]]), sps.csr_matrix(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 1.0]]))):
        with pytest.raises(np.linalg.LinAlgError, match="singular"):
            SH.factorize(M)
    with pytest.raises(np.linalg.LinAlgError):
        SH.factorize(np.array([[1.0, np.nan], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="square"):
        SH.factorize(np.ones((2, 3)))


def test_singular_jacobian_is_a_status_with_a_clear_message():
    hist = []
    r = SH.newton(Singular(), np.array([0.0, 3.0]), history=hist)
    assert not r.success and r.status == SH.SINGULAR and "singular Jacobian" in r.message
    assert r.nit == 0 and r.njev == 1 and len(hist) == 1
    np.testing.assert_array_equal(r.x, [0.0, 3.0])
    c = SH.continuation(Singular(), np.array([0.0, 3.0]), 0.0, 1.0)
    assert not c.success and c.status == SH.SINGULAR and "singular Jacobian at tau = 0" in c.message


def test_failed_evaluation_and_no_root_are_statuses_not_exceptions():
    r = SH.newton(Broken(), np.array([1.6, 1.7, 3.4]))
    assert r.status == SH.NOT_INTEGRATED and not r.success and "did not integrate" in r.message
    c = SH.continuation(Broken(), np.array([1.6, 1.7, 3.4]), 1.0, 1.0)
    assert c.status == SH.NOT_INTEGRATED and c.n_steps == 0

    class NoRoot:
        last_status = 0

        def residual(self, z, param=1.0):
            return z**2 + 1.0

        def jacobian(self, z, param=1.0, with_param=False):
            return self.residual(z), np.diag(2 * z), None

    r = SH.newton(NoRoot(), np.array([0.7, -0.3]), max_iter=25)
    assert not r.success and r.status in (SH.NO_PROGRESS, SH.MAX_ITERATIONS) and r.nit <= 25 and r.njev <= 26


def test_newton_noise_floor_stop():
    class Noisy:
        """f(z) = z - 1 plus deterministic noise (an integration noise floor)."""

        last_status = 0

        def __init__(self, noise):
            self.noise = noise

        def residual(self, z, param=1.0):
            u = np.sin(z * 12.9898e3) * 43758.5453
            return z - 1.0 + self.noise * (2.0 * (u - np.floor(u)) - 1.0)

        def jacobian(self, z, param=1.0, with_param=False):
            return self.residual(z), np.eye(len(z)), None

    r = SH.newton(Noisy(1e-9), np.array([3.0, -2.0]), tol=1e-10)
    assert r.success and "noise floor" in r.message and r.nit <= 3
    assert not SH.newton(Noisy(1e-7), np.array([3.0, -2.0]), tol=1e-10).success


def test_residual_homotopy_reaches_the_root_from_a_poor_start():
    hist = []
    r = SH.continuation(Poly3(), np.array([2.0, 1.0, 2.0]), 1.0, 1.0, history=hist, stage="poly")
    assert r.success, r.message
    np.testing.assert_allclose(r.x, [1.0, 2.0, 3.0], atol=1e-10)
    assert r.param == 1.0 and 1 <= r.n_steps <= 40 and r.njev >= r.n_steps
    assert tuple(hist) == r.history
    assert hist[0].tau == 0.0 and hist[0].iteration == 0
    path = [s for s in hist if s.stage == "poly"]
    assert max(s.tau for s in path) == 1.0 and all(0.0 <= s.tau <= 1.0 for s in path)
    assert hist[-1].stage == "poly/polish" and hist[-1].tau == 1.0 and hist[-1].residual_max < 1e-10


def test_natural_parameter_continuation_follows_the_known_curve():
    """u = p sin(pi x) along p: 0.2 -> 1.5 on the banded sparse system; every accepted point is on the curve."""
    sysb = Banded(200)
    hist = []
    r = SH.continuation(sysb, sysb.exact(0.2), 0.2, 1.5, homotopy=False, history=hist, tol_path=1e-8)
    assert r.success, r.message
    np.testing.assert_allclose(r.x, sysb.exact(1.5), atol=1e-10)
    assert r.param == 1.5 and r.n_steps <= 20
    # natural-parameter steps record p itself; the converged corrector iterates lie on the curve
    ps = [s.tau for s in hist if s.stage == "continuation"]
    assert min(ps) == pytest.approx(0.2) and max(ps) == pytest.approx(1.5)
    for s in hist:
        if s.stage == "continuation" and s.residual_norm < 1e-8:
            amp = np.asarray(s.unknowns) / np.sin(math.pi * sysb.x)
            assert np.ptp(amp) < 1e-8 and amp[0] == pytest.approx(s.tau, abs=1e-8)
    # a polish system of the same unknowns is used for the final Newton
    polish = Banded(200)
    r2 = SH.continuation(sysb, sysb.exact(0.2), 0.2, 0.5, homotopy=False, polish=polish)
    assert r2.success and polish.calls > 0


def test_arclength_passes_the_fold_where_natural_parameter_continuation_stops():
    """z0^3 - z0 = p from z0 = -1.5 (p = -1.875) to p = 1: the curve turns back at p = 2/(3 sqrt 3) and
    again at -2/(3 sqrt 3); the root at p = 1 is the plastic number 1.324718."""
    z0 = np.array([-1.5, 2.0])
    nat = SH.continuation(Cubic(), z0, -1.875, 1.0, homotopy=False)
    assert not nat.success and nat.status != 0
    assert nat.param == pytest.approx(2 / (3 * math.sqrt(3)), abs=0.02)  # stalled at the fold
    hist = []
    r = SH.arclength(Cubic(), z0, -1.875, 1.0, history=hist, ds_max=0.3)
    assert r.success, r.message
    assert r.x[0] == pytest.approx(1.324717957244746, abs=1e-10) and r.x[1] == pytest.approx(2.0)
    assert r.param == 1.0 and r.n_steps <= 100
    ps = [s.tau for s in hist if s.stage == "arclength"]
    assert max(ps) > 0.38 and min(p for p in ps if p > -1.0) < -0.38  # both folds were passed
    # on the curve at every converged corrector point
    for s in hist:
        if s.residual_max < 1e-7:
            assert s.unknowns[0] ** 3 - s.unknowns[0] == pytest.approx(s.tau, abs=1e-6)


def test_arclength_with_a_sparse_jacobian():
    sysb = Banded(200)
    r = SH.arclength(sysb, sysb.exact(0.5), 0.5, 0.8, ds0=0.1)
    assert r.success, r.message
    np.testing.assert_allclose(r.x, sysb.exact(0.8), atol=1e-10)


def test_system_protocol_is_checkable():
    assert isinstance(Poly3(), SH.System) and isinstance(Banded(10), SH.System)


def test_the_tmin_shooter_is_a_system():
    """kust.tmin's Shooter: jacobian(z, sp, with_param=True) gives df/dsp, the older with_tau/dsp spelling df/dsp * dsp."""
    from kust.tmin import problem as P

    leg = P.LegSpec(mu=398600.4415, x0=(7000.0, 0.0, 0.0, 0.0, 0.0), xf=(7100.0, 0.0, 0.0, 0.0, 0.0), L0=0.0, Lf=2 * math.pi,
                    m0_kg=1000.0, c_kms=34.3, time_mode="free_tf")
    sh = P.Shooter(P.Problem(leg, mode=0), param="range")
    assert isinstance(sh, SH.System)
    z = np.array([1e-3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2 * math.pi])
    f, J, fp = sh.jacobian(z, 2 * math.pi, with_param=True)
    f2, J2, ft = sh.jacobian(z, 2 * math.pi, with_tau=True, dsp=0.5)
    np.testing.assert_array_equal(J, J2)
    np.testing.assert_array_equal(ft, 0.5 * fp)
    assert sh.jacobian(z, 2 * math.pi)[2] is None and np.max(np.abs(fp)) > 0
    r = SH.newton(sh, z, 2 * math.pi, tol=1e-9)
    assert r.success, r.message
