"""Epoch optimisation of a fixed body sequence (seed step 3)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from kust import constants as C
from kust.tour.cli import example_tours
from kust.tour.evaluate import evaluate_tour
from kust.tour.model import Event, Tour, read_tour
from kust.tour.optimize import optimize_epochs


@pytest.fixture(scope="module")
def example():
    return read_tour(example_tours()["example"])


def test_optimum_is_better_feasible_and_locally_minimal(example):
    opt = optimize_epochs(example, max_revs=0)
    assert opt.total_dv_kms < opt.initial_dv_kms - 1e-3
    assert opt.evaluation.feasible
    assert opt.total_dv_kms == pytest.approx(opt.evaluation.total_dv_kms, rel=1e-12)
    assert opt.nfev < 20000
    x = np.array(opt.tour.epochs)
    assert np.all(np.diff(x) >= 1.0 - 1e-6)
    assert C.GTOC4_LAUNCH_MIN_MJD < x[0] < C.GTOC4_LAUNCH_MAX_MJD
    # no single-epoch move of half a day does better (a local minimum, to the optimiser's tolerance)
    for k in range(len(x)):
        for h in (-0.5, 0.5):
            y = x.copy()
            y[k] += h
            t = Tour(y[0], tuple(Event(e.body, t, e.kind) for e, t in zip(opt.tour.events, y[1:])))
            assert evaluate_tour(t, max_revs=0).total_dv_kms >= opt.total_dv_kms - 1e-6


def test_bounded_shift_and_rules_respected(example):
    opt = optimize_epochs(example, max_revs=0, max_shift_days=5.0)
    shift = np.abs(np.array(opt.tour.epochs) - np.array(example.epochs))
    assert shift.max() <= 5.0 + 1e-9
    assert opt.total_dv_kms <= opt.initial_dv_kms


def _stretch_wanted():
    """A tour at the duration limit whose dv falls if its rendezvous is moved later (so the limit binds)."""
    for body in ("1620", "1943", "2008TC3", "1580"):
        for t1 in (58000.0, 58200.0, 58400.0):
            t = Tour(57100.0, (Event("2006QV89", t1, "flyby"), Event(body, 57100.0 + 3652.0, "rendezvous")))
            later = Tour(57100.0, (Event("2006QV89", t1, "flyby"), Event(body, 57100.0 + 3662.0, "rendezvous")))
            # the later tour breaks the duration rule but is cheaper: an unconstrained optimiser would go there
            if evaluate_tour(later, max_revs=0).total_dv_kms < evaluate_tour(t, max_revs=0).total_dv_kms - 1e-3:
                return t
    raise AssertionError("no test tour found whose dv decreases beyond the duration limit")


def test_duration_rule_is_an_active_constraint():
    t = _stretch_wanted()
    opt = optimize_epochs(t, max_revs=0, max_shift_days=30.0)
    x = opt.tour.epochs
    assert x[-1] - x[0] < C.GTOC4_MAX_DURATION_DAYS
    assert x[-1] - x[0] > C.GTOC4_MAX_DURATION_DAYS - 1.0  # pressed against the limit
    assert "duration" not in {v.rule for v in opt.evaluation.violations}
    assert opt.total_dv_kms < opt.initial_dv_kms


def test_a_tour_outside_the_launch_window_is_repaired():
    t = Tour(56900.0, (Event("1580", 57200.0, "flyby"), Event("1620", 57600.0, "rendezvous")))
    assert "launch_window" in {v.rule for v in evaluate_tour(t).violations}
    opt = optimize_epochs(t, max_revs=0)
    assert C.GTOC4_LAUNCH_MIN_MJD < opt.tour.launch_mjd < C.GTOC4_LAUNCH_MAX_MJD
    assert "launch_window" not in {v.rule for v in opt.evaluation.violations}


def test_cli_optimize(tmp_path):
    out = tmp_path / "opt.json"
    res = subprocess.run([sys.executable, "-m", "kust", "tour", "optimize", "--example", "--max-revs", "0", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    doc = json.loads(out.read_text())
    assert doc["optimization"]["total_dv_kms"] < doc["optimization"]["initial_dv_kms"]
    assert doc["violations"] == [] and "optimised epochs" in res.stdout
