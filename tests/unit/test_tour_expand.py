"""Batched expansion: a known close approach, the time optimisation's properties, bookkeeping."""

import numpy as np
import pytest

from kust import bodies, constants as C
from kust.kepler import propagate
from kust.tour import bush, expand as X, screening as S
from kust.tour.capacity import branch_excess
from kust.tour.config import CapacityConfig, ExpandConfig
from kust.tour.evaluate import evaluate_tour

OFF = CapacityConfig(enabled=False)


@pytest.fixture(scope="module")
def parents():
    g = S.resolve_grid({"launch_first_mjd": 59000.0, "launch_last_mjd": 59100.0, "launch_step_days": 20.0, "body_stride": 2})
    kept = S.merge_stage1([S.screen(t.params).candidates for t in S.make_tasks(g)])
    return [bush.branch_from_transfer(t) for t in kept[:24]]


def test_a_known_close_approach_is_found_at_its_epoch():
    ast = bodies.load_gtoc4()
    a = ast.index("2006TB7")[0]
    t1 = 59150.3
    r1, v1 = ast.state_at(a, t1)
    # a spacecraft that passes through the asteroid at t1 with 1 km/s relative velocity, started 70 days earlier
    r0, v0 = propagate(r1, v1 + np.array([[0.6, -0.8, 0.0]]), -70.0 * C.DAY, C.MU_SUN)
    d, t_close = X.close_approaches_batch(r0, v0, np.array([t1 - 70.0]), 120.0, 4.0)
    assert d[0, a] < 0.002 * C.AU  # sampled every 4 d at 1 km/s relative: the parabola through the samples
    assert t_close[0, a] == pytest.approx(t1, abs=0.5)
    assert np.argmin(d[0]) == a


def test_children_are_consistent_and_evaluate_as_booked(parents):
    per_parent, st = X.expand_batch(parents[:8], ExpandConfig(), CapacityConfig())
    assert st.n_parents == 8 and st.n_children == sum(map(len, per_parent)) > 0 and st.sweeps <= ExpandConfig().max_iter
    for p, kids in zip(parents, per_parent):
        assert len(kids) <= ExpandConfig().max_children
        for c in kids:
            assert c.bodies[:-1] == p.bodies and c.bodies[-1] not in p.bodies and c.epochs[0] == p.epochs[0]
            assert np.all(np.diff(c.epochs) >= ExpandConfig().min_leg_days - 1e-9)
            dv_r, mass = bush.finalize(c)
            ev = evaluate_tour(c.to_tour(), max_revs=0)
            assert ev.total_dv_kms == pytest.approx(c.total_dv_kms + dv_r, rel=1e-9)
    kids = [c for lst in per_parent for c in lst]
    assert np.all(branch_excess(kids, 0.135, 0.8) == 0.0)  # every child kept fits the engine


def test_time_optimisation_never_raises_dv(parents):
    raw = ExpandConfig(window=0, max_children=50, max_leg_dv_kms=50.0)
    per_parent, _ = X.expand_batch(parents, raw, OFF)
    kids = [c for lst in per_parent for c in lst]
    stage3, _ = X.expand_batch(kids[:40], raw, OFF)
    for group in ([c for lst in per_parent for c in lst], [c for lst in stage3 for c in lst]):
        for W in (1, 2, 3):
            cfg = ExpandConfig(window=W, max_iter=25)
            win = X.make_windows(group, W, OFF)
            y, ev, st = X.optimize_windows(win, cfg, OFF)
            better = X.apply_windows(group, win, y, ev)
            before = np.array([c.total_dv_kms for c in group])
            after = np.array([c.total_dv_kms for c in better])
            assert np.all(after <= before + 1e-12)
            assert np.mean(before - after) > 0.01  # and it is worth something
            assert st["sweeps"] <= 25


def test_with_the_capacity_penalty_a_fitting_branch_only_gets_cheaper(parents):
    raw = ExpandConfig(window=0, max_children=50, max_leg_dv_kms=50.0)
    kids = [c for lst in X.expand_batch(parents, raw, OFF)[0] for c in lst]
    cap = CapacityConfig()
    fits = branch_excess(kids, cap.thrust_n, cap.duty) == 0.0
    assert fits.any() and (~fits).any()
    win = X.make_windows(kids, 2, cap)
    y, ev, _ = X.optimize_windows(win, ExpandConfig(max_iter=25), cap)
    better = X.apply_windows(kids, win, y, ev)
    ex_after = branch_excess(better, cap.thrust_n, cap.duty)
    ex_before = branch_excess(kids, cap.thrust_n, cap.duty)
    w = ExpandConfig().capacity_penalty
    before = np.array([c.total_dv_kms for c in kids]) + w * ex_before
    after = np.array([c.total_dv_kms for c in better]) + w * ex_after
    assert np.all(after <= before + 1e-9)  # the objective never rises
    assert np.sum(ex_after) < 0.8 * np.sum(ex_before)  # and the branches that do not fit move towards fitting
    for c, b, f in zip(kids, better, fits):
        if f:  # a fitting branch stays fitting and only gets cheaper
            assert b.total_dv_kms <= c.total_dv_kms + 1e-12 and branch_excess([b], cap.thrust_n, cap.duty)[0] == 0.0
    assert np.allclose(ev.excess, ex_after, atol=1e-9)  # the window's bookkeeping is the whole branch's


def test_pattern_search_matches_the_scalar_optimiser(parents):
    """The batched search against SLSQP (bush.optimize_tail) on the same children and window."""
    raw = ExpandConfig(window=0, max_children=3, max_leg_dv_kms=50.0)
    kids = [c for lst in X.expand_batch(parents[:6], raw, OFF)[0] for c in lst][:8]
    cfg = ExpandConfig(max_iter=40, max_shift_days=60.0)
    win = X.make_windows(kids, 2, OFF)
    y, ev, _ = X.optimize_windows(win, cfg, OFF)
    ours = [c.total_dv_kms for c in X.apply_windows(kids, win, y, ev)]
    theirs = [bush.optimize_tail(c, 2, cfg.min_leg_days).total_dv_kms for c in kids]
    # a local search each: on average ours is at least as good within 20 m/s
    assert np.mean(ours) <= np.mean(theirs) + 0.02


def test_partition_does_not_change_children(parents):
    a, _ = X.expand_batch(parents[:10], ExpandConfig(), CapacityConfig())
    b1, _ = X.expand_batch(parents[:4], ExpandConfig(), CapacityConfig())
    b2, _ = X.expand_batch(parents[4:10], ExpandConfig(), CapacityConfig())
    assert a == b1 + b2


def test_the_compiled_objective_is_the_reference_one(parents):
    """window_costs (the search's compiled kernel) against evaluate_windows (numpy), with the capacity
    pass, a rendezvous and multi-revolution final legs."""
    raw = ExpandConfig(window=0, max_children=50, max_leg_dv_kms=50.0)
    kids = [c for lst in X.expand_batch(parents[:12], raw, OFF)[0] for c in lst]
    rng = np.random.default_rng(7)
    for cap in (CapacityConfig(), OFF):
        for W, rv, revs in ((2, False, False), (3, False, False), (3, True, False), (2, True, True)):
            cols = None
            if revs:
                cols = np.zeros((len(kids), W), dtype=np.int64)
                cols[:, -1] = rng.integers(0, 3, len(kids))  # 0, or one revolution on either branch
            win = X.make_windows(kids, W, cap, rendezvous=rv, cols=cols)
            if revs:  # long final legs, so that one-revolution arcs exist
                win.y0[:, -1] += 400.0
                win.t_limit[:] = win.y0[:, -1] + 100.0
            rows = np.arange(len(kids))
            y = win.y0 + rng.normal(0.0, 3.0, win.y0.shape)
            ref = X.evaluate_windows(win, rows, y, ExpandConfig(), cap).cost
            got = X.window_costs(win, rows, y, ExpandConfig(), cap)
            fin = np.isfinite(ref)
            assert fin.sum() > len(kids) // 2
            assert np.array_equal(np.isfinite(got), fin)
            np.testing.assert_allclose(got[fin], ref[fin], rtol=1e-12, atol=1e-12)
