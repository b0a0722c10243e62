"""kust.indirect.bvp and guess: the multipoint problem of a tour, its exact start and its exact Jacobian."""

import numpy as np
import pytest

from kust import constants as C
from kust.indirect import bvp, guess
from kust.indirect import dynamics as D
from kust.kepler import propagate_stm
from kust.shooting import newton
from kust.tour.cli import example_tours
from kust.tour.model import Event, Tour, read_tour


@pytest.fixture(scope="module")
def lowthrust():
    return read_tour(example_tours()["lowthrust"])


def test_layout_balances_unknowns_and_residuals(lowthrust):
    spec, z, _ = guess.tour_spec(lowthrust, max_arc_days=40.0)
    L = bvp.Layout(spec)
    n_int = sum(1 for n in L.nodes if n[0] == bvp.KIND_INTERIOR)
    assert L.nz == L.nf == 6 + 13 * n_int + 11 * (spec.K - 1)
    assert n_int == sum(spec.n_arcs) - spec.K


def test_the_tour_solves_the_relaxed_problem_exactly(lowthrust):
    spec, z, ev = guess.tour_spec(lowthrust)
    prob = bvp.MultipointProblem(spec, bvp.Settings(eps=0.0))
    f = prob.residual(z, 0.0)
    assert prob.last_status == 0
    assert np.abs(f).max() < 1e-9  # Lambert arcs, zero costates: nothing to correct
    # and at eps = 1 the same point misses by the tour's impulses (velocity rows)
    f1 = prob.residual(z, 1.0)
    assert np.abs(f1).max() == pytest.approx(np.abs(spec.dv).max(), rel=1e-6)


@pytest.mark.parametrize("law,param,value", [(D.LAW_QUADRATIC, "eps", 0.6), (D.LAW_ARCTAN, "beta", 0.9), (D.LAW_ARCTAN, "s", 1.7),
                                             (D.LAW_QUADRATIC, "eta", 0.4)])
def test_jacobian_matches_central_differences(lowthrust, law, param, value):
    spec, z, _ = guess.tour_spec(lowthrust, max_arc_days=50.0)
    rng = np.random.default_rng(1)
    z = z + 1e-3 * rng.standard_normal(z.size)  # costates away from zero, so the laws are exercised
    st = bvp.Settings(law=law, eps=1.0, beta=0.9, s=1.7, eta=0.4, param=param)
    prob = bvp.MultipointProblem(spec, st)
    f, J, fp = prob.jacobian(z, value, with_param=True)
    J = J.toarray()
    scale = max(1.0, np.abs(J).max())
    for c in range(z.size):
        e = np.zeros(z.size)
        e[c] = 1e-6
        d = (prob.residual(z + e, value) - prob.residual(z - e, value)) / 2e-6
        assert np.abs(d - J[:, c]).max() < 1e-5 * scale, f"column {c}"
    d = (prob.residual(z, value + 1e-6) - prob.residual(z, value - 1e-6)) / 2e-6
    assert np.abs(d - fp).max() < 1e-5 * max(1.0, np.abs(d).max())


def test_jacobian_is_block_sparse():
    tour = read_tour(example_tours()["example"])
    spec, z, _ = guess.tour_spec(tour)
    _, J, _ = bvp.MultipointProblem(spec, bvp.Settings(eps=0.0)).jacobian(z, 0.0)
    assert J.nnz < 0.15 * J.shape[0] * J.shape[1]


def _direct_energy(r0, v0, rf, vf, T, n):
    """Least sum |dv_i|^2 / dt of n impulses at the segment midpoints (Kepler arcs between, exact STMs)
    reaching (rf, vf): a direct transcription of the energy-optimal problem, independent of kust.indirect."""
    dt = T / n
    dv = np.zeros((n, 3))
    for _ in range(30):
        r, v = r0[None, :], v0[None, :]
        phis = []
        for i in range(n):
            r, v, ph = propagate_stm(r, v, np.array([dt / 2]), C.MU_SUN)
            v = v + dv[i]
            r, v, ph2 = propagate_stm(r, v, np.array([dt / 2]), C.MU_SUN)
            phis.append((ph[0], ph2[0]))
        g = np.concatenate([r[0] - rf, v[0] - vf])
        # sensitivity of the final state to dv_i: Phi(tf, t_i) [:, 3:6]
        A = np.zeros((6, 3 * n))
        P = np.eye(6)
        for i in range(n - 1, -1, -1):
            P2 = P @ phis[i][1]
            A[:, 3 * i:3 * i + 3] = P2[:, 3:6]
            P = P2 @ phis[i][0]
        x = dv.ravel()
        lam = np.linalg.solve(A @ A.T, A @ x - g)
        x_new = A.T @ lam
        step = np.abs(x_new - x).max()
        dv = x_new.reshape(n, 3)
        if step < 1e-13 and np.abs(g).max() < 1e-6:
            break
    return float(np.sum(dv**2) / dt)


def test_energy_optimal_leg_matches_an_independent_direct_solution():
    # one leg: Earth -> rendezvous with 2004JN1 in 300 d, launch v_inf fixed (the tour's)
    tour = Tour(59200.0, (Event("2004JN1", 59500.0, "rendezvous"),))
    spec, z, _ = guess.tour_spec(tour)
    prob = bvp.MultipointProblem(spec, bvp.Settings(law=D.LAW_QUADRATIC, eps=0.0, param="eps"))
    from kust.shooting import continuation

    res = continuation(prob, z, 0.0, 1.0, homotopy=False, tol=1e-10)
    assert res.success and res.n_steps < 30
    zs = res.x
    # J = int |a|^2 dt along the indirect solution, in km^2/s^3
    from kust.indirect.convert import _arc_rows

    prob.settings = prob.settings.with_param(1.0)
    J = 0.0
    for j in range(len(prob.layout.nodes)):
        ta, _ = prob.node_time(zs, j)
        tb, _ = prob.arc_end_time(zs, j)
        ts = np.linspace(float(ta), float(tb), 401)
        y = _arc_rows(prob, zs, j, ts)
        a2 = (D.AMAX * np.linalg.norm(y[:, 10:13], axis=1) * D.ACC_KMS2) ** 2
        h = (ts[1] - ts[0]) * D.TU_S
        J += h / 3 * (a2[0] + a2[-1] + 4 * a2[1:-1:2].sum() + 2 * a2[2:-1:2].sum())
    y0 = _arc_rows(prob, zs, 0, np.array([float(prob.t0[0]), float(prob.t0[0])]))[0]
    from kust import bodies as B

    rf, vf = B.state(["2004JN1"], 59500.0)
    Jd = _direct_energy(y0[0:3] * D.DU_KM, y0[3:6] * D.VU_KMS, rf[0], vf[0], 300.0 * C.DAY, 150)
    # the indirect solution is optimal: no feasible direct solution is cheaper, and the direct one converges to it
    assert Jd > J * (1 - 1e-4)
    assert Jd < J * (1 + 2e-3)


def test_a_leg_that_does_not_integrate_is_reported_not_raised(lowthrust):
    spec, z, _ = guess.tour_spec(lowthrust)
    prob = bvp.MultipointProblem(spec, bvp.Settings(eps=1.0))
    zb = z.copy()
    L = prob.layout
    zb[L.t_index[1]] = -1.0  # flyby before launch: an arc of negative duration
    f = prob.residual(zb, 1.0)
    assert prob.last_status != 0 and not np.all(np.isfinite(f))
    res = newton(prob, zb, 1.0)
    assert not res.success and "integrate" in res.message


def test_free_launch_velocity_layout_and_jacobian(lowthrust):
    from dataclasses import replace

    from kust.indirect.convert import _with_free_vinf

    spec, z, _ = guess.tour_spec(lowthrust, max_arc_days=50.0)
    spec_f = replace(spec, free_vinf=True)
    zf = _with_free_vinf(spec, z)
    L = bvp.Layout(spec_f)
    assert L.nz == L.nf == bvp.Layout(spec).nz + 3
    prob = bvp.MultipointProblem(spec_f, bvp.Settings(law=D.LAW_QUADRATIC, eps=0.0, eta=0.0, param="eta"))
    assert np.abs(prob.residual(zf, 0.0)).max() < 1e-9  # the tour's v_inf is the free velocity's start
    rng = np.random.default_rng(2)
    zf = zf + 1e-3 * rng.standard_normal(zf.size)
    f, J, fp = prob.jacobian(zf, 0.5, with_param=True)
    J = J.toarray()
    for c in range(zf.size):
        e = np.zeros(zf.size)
        e[c] = 1e-6
        d = (prob.residual(zf + e, 0.5) - prob.residual(zf - e, 0.5)) / 2e-6
        assert np.abs(d - J[:, c]).max() < 1e-5 * max(1.0, np.abs(J).max()), f"column {c}"
    d = (prob.residual(zf, 0.5 + 1e-6) - prob.residual(zf, 0.5 - 1e-6)) / 2e-6
    assert np.abs(d - fp).max() < 1e-6
