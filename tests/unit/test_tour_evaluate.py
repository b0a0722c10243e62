"""Impulsive tour evaluation: the file format, the arcs, the dv/mass bookkeeping and the GTOC4 rules."""

import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from kust import bodies, constants as C
from kust.errors import InputError
from kust.kepler import propagate
from kust.lambert import izzo2015
from kust.tour.evaluate import evaluate_tour, rocket_mass
from kust.tour.model import read_tour, tour_from_dict


def _tour(launch, events, **launch_extra):
    evs = [{"body": b, "mjd": t, "kind": "flyby"} for b, t in events]
    evs[-1]["kind"] = "rendezvous"
    return tour_from_dict({"format": "kust.tour/1", "problem": "gtoc4", "launch": {"mjd": launch, **launch_extra}, "events": evs})


SHORT = _tour(59000.0, [("1580", 59150.0), ("1620", 59400.0), ("1943", 59700.0)])


def test_arcs_hit_the_bodies_and_the_bookkeeping_adds_up():
    res = evaluate_tour(SHORT, max_revs=1)
    assert res.status == 0
    epochs = np.array(SHORT.epochs)
    names = ["EARTH", "1580", "1620", "1943"]
    r, v = bodies.state(names, epochs)
    # each arc, propagated from its departure body with its departure velocity, reaches the next body
    for k, ev in enumerate(res.events):
        rp, vp = propagate(r[k : k + 1], np.array([ev.arc.v_dep_kms]), (epochs[k + 1] - epochs[k]) * C.DAY, C.MU_SUN)
        assert np.linalg.norm(rp[0] - r[k + 1]) < 1e-9 * np.linalg.norm(r[k + 1])
        np.testing.assert_allclose(vp[0], ev.arc.v_arr_kms, rtol=1e-7)
    # dv at each flyby is the velocity jump between arcs; rendezvous matches the body
    for k in range(2):
        jump = np.linalg.norm(np.subtract(res.events[k + 1].arc.v_dep_kms, res.events[k].arc.v_arr_kms))
        assert res.events[k].dv_kms == pytest.approx(jump, rel=1e-12)
    assert res.events[-1].dv_kms == pytest.approx(np.linalg.norm(v[-1] - res.events[-1].arc.v_arr_kms), rel=1e-12)
    vinf = np.linalg.norm(np.subtract(res.events[0].arc.v_dep_kms, v[0]))
    assert res.launch_dv_kms == pytest.approx(max(0.0, vinf - 4.0), abs=1e-12)
    total = res.launch_dv_kms + sum(e.dv_kms for e in res.events)
    assert res.total_dv_kms == pytest.approx(total, rel=1e-12)
    assert res.final_mass_kg == pytest.approx(1500.0 * math.exp(-total / (3000.0 * 9.80665e-3)), rel=1e-12)
    assert res.events[0].mass_kg == pytest.approx(rocket_mass(res.launch_mass_kg, res.events[0].dv_kms))
    assert res.K == 3 and res.flybys == 2


def test_arc_choice_is_the_exact_minimum_over_all_revolution_combinations():
    tour = _tour(58000.0, [("1580", 58500.0), ("1620", 59200.0), ("1943", 59900.0)])
    res = evaluate_tour(tour, max_revs=1)
    epochs = np.array(tour.epochs)
    r, v = bodies.state(["EARTH", "1580", "1620", "1943"], epochs)
    lam = izzo2015(r[:-1], r[1:], np.diff(epochs) * C.DAY, C.MU_SUN, max_revs=1)
    best = math.inf
    for cols in itertools.product(range(3), repeat=3):
        if not all(lam.ok[j, c] for j, c in enumerate(cols)):
            continue
        dv = max(0.0, np.linalg.norm(lam.v1[0, cols[0]] - v[0]) - 4.0)
        dv += sum(np.linalg.norm(lam.v1[j + 1, cols[j + 1]] - lam.v2[j, cols[j]]) for j in range(2))
        dv += np.linalg.norm(v[3] - lam.v2[2, cols[2]])
        best = min(best, dv)
    assert math.isfinite(best)
    assert res.total_dv_kms == pytest.approx(best, rel=1e-12)
    # more revolutions never makes it worse
    assert evaluate_tour(tour, max_revs=0).total_dv_kms >= res.total_dv_kms - 1e-12


def test_given_launch_vinf_is_propagated_and_its_miss_checked():
    base = evaluate_tour(SHORT, max_revs=0)
    vinf = list(base.launch_vinf_kms)
    same = evaluate_tour(_tour(59000.0, [("1580", 59150.0), ("1620", 59400.0), ("1943", 59700.0)], vinf_kms=vinf), max_revs=0)
    assert same.events[0].arc.branch == "propagated" and same.events[0].arc.miss_km < 1.0
    assert same.total_dv_kms == pytest.approx(base.total_dv_kms, abs=1e-6)  # the excess is charged either way
    off = evaluate_tour(_tour(59000.0, [("1580", 59150.0), ("1620", 59400.0), ("1943", 59700.0)], vinf_kms=[vinf[0] + 0.01, vinf[1], vinf[2]]))
    assert any(v.rule == "flyby_position" for v in off.violations)


@pytest.mark.parametrize(
    "launch, events, rule",
    [
        (57000.0, [("1580", 57200.0)], "launch_window"),
        (57100.0, [("1580", 58000.0), ("1620", 60760.0)], "duration"),
        (59000.0, [("1580", 59100.0), ("1580", 59300.0)], "repeated_body"),
        (59000.0, [("1580", 59100.0), ("NOPE", 59300.0)], "unknown_body"),
        (59000.0, [("1580", 59100.0), ("1620", 59050.0)], "time_order"),
        (59000.0, [("1580", 59010.0), ("1620", 59020.0), ("1943", 59030.0)], "final_mass"),
    ],
)
def test_each_broken_rule_is_reported(launch, events, rule):
    res = evaluate_tour(_tour(launch, events))
    assert rule in {v.rule for v in res.violations}, res.violations


@pytest.mark.parametrize(
    "launch, last, broken",
    [(57023.0, 57400.0, {"launch_window"}), (61041.0, 61300.0, {"launch_window"}), (57023.000001, 57400.0, set()),
     (57100.0, 57100.0 + 3652.5, {"duration"}), (57100.0, 57100.0 + 3652.4, set())],
)
def test_rule_boundaries_are_strict(launch, last, broken):
    res = evaluate_tour(_tour(launch, [("1580", launch + 200.0), ("1620", last)]), max_revs=0)
    assert {v.rule for v in res.violations} & {"launch_window", "duration"} == broken


def test_evaluated_output_round_trips_even_with_a_launch_excess(tmp_path):
    # a hard first leg: |v_inf| > 4 km/s, charged as dv_E; the written file (with launch.vinf_kms) scores the same
    res = evaluate_tour(_tour(59000.0, [("1580", 59030.0), ("1620", 59400.0)]), max_revs=0)
    vin = np.linalg.norm(res.launch_vinf_kms)
    assert vin > 4.0 and res.launch_dv_kms == pytest.approx(vin - 4.0) and res.warnings
    out = tmp_path / "round.json"
    out.write_text(json.dumps(res.to_dict()))
    again = evaluate_tour(read_tour(out), max_revs=0)
    assert again.events[0].arc.branch == "propagated" and again.events[0].arc.miss_km < 1.0
    assert again.launch_dv_kms == pytest.approx(res.launch_dv_kms, abs=1e-9)
    assert again.total_dv_kms == pytest.approx(res.total_dv_kms, abs=1e-6)
    assert {v.rule for v in again.violations} == {v.rule for v in res.violations}


def test_unevaluable_tour_writes_strict_json():
    res = evaluate_tour(_tour(59000.0, [("NOPE", 59100.0)]))
    text = json.dumps(res.to_dict(), allow_nan=False)  # raises on NaN
    assert json.loads(text)["totals"]["final_mass_kg"] is None


def test_max_revs_is_bounded():
    with pytest.raises(ValueError, match=r"max_revs: expected an integer in \[0, 20\]"):
        evaluate_tour(SHORT, max_revs=5000)


def test_huge_integers_are_input_errors(tmp_path):
    with pytest.raises(InputError, match=r"launch\.mjd'?: expected a finite number"):
        tour_from_dict({"format": "kust.tour/1", "launch": {"mjd": 10**400}, "events": [{"body": "a", "mjd": 2.0}]})
    p = tmp_path / "big.json"
    p.write_text('{"format": "kust.tour/1", "launch": {"mjd": 1' + "0" * 5000 + "}}")
    with pytest.raises(InputError, match="big.json: not valid JSON"):
        read_tour(p)


def test_last_event_must_be_a_rendezvous():
    t = tour_from_dict({"format": "kust.tour/1", "launch": {"mjd": 59000.0},
                        "events": [{"body": "1580", "mjd": 59100.0, "kind": "rendezvous"}, {"body": "1620", "mjd": 59300.0, "kind": "flyby"}]})
    rules = {v.rule for v in evaluate_tour(t).violations}
    assert {"event_kind", "final_rendezvous"} <= rules


@pytest.mark.parametrize(
    "doc, match",
    [
        ({"format": "kust.tour/2", "launch": {"mjd": 1.0}, "events": [{"body": "a", "mjd": 2.0}]}, "field 'format'"),
        ({"format": "kust.tour/1", "events": [{"body": "a", "mjd": 2.0}]}, "field 'launch'"),
        ({"format": "kust.tour/1", "launch": {"mjd": "x"}, "events": [{"body": "a", "mjd": 2.0}]}, r"field 'launch\.mjd'"),
        ({"format": "kust.tour/1", "launch": {"mjd": 1.0}, "events": []}, "field 'events'"),
        ({"format": "kust.tour/1", "launch": {"mjd": 1.0}, "events": [{"body": "a", "mjd": 2.0, "kind": "orbit"}]}, r"events\[0\]\.kind"),
        ({"format": "kust.tour/1", "launch": {"mjd": 1.0, "vinf_kms": [1, 2]}, "events": [{"body": "a", "mjd": 2.0}]}, "vinf_kms"),
    ],
)
def test_malformed_tour_documents(doc, match):
    with pytest.raises(InputError, match=match):
        tour_from_dict(doc, "t.json")


def test_bad_json_names_file_line_and_column(tmp_path):
    p = tmp_path / "t.json"
    p.write_text('{"format": "kust.tour/1",\n "launch": {"mjd": 1.0,}}')
    with pytest.raises(InputError, match=r"t\.json:2:\d+: not valid JSON"):
        read_tour(p)


def _kust(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "kust", *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def test_cli_example_and_out(tmp_path):
    out = tmp_path / "evaluated.json"
    res = _kust("tour", "evaluate", "--example", "--out", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "every GTOC4 rule checked here passes" in res.stdout
    doc = json.loads(out.read_text())
    assert doc["format"] == "kust.tour/1" and doc["violations"] == []
    assert doc["totals"]["final_mass_kg"] >= 500.0
    assert all("dv_kms" in e and "mass_kg" in e and "arc" in e for e in doc["events"])
    again = evaluate_tour(read_tour(out))  # the output is itself a valid input
    assert again.final_mass_kg == pytest.approx(doc["totals"]["final_mass_kg"], rel=1e-12)


def test_cli_errors_are_clear(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    res = _kust("tour", "evaluate", str(bad))
    assert res.returncode == 2 and "bad.json:1:2: not valid JSON" in res.stderr and "Traceback" not in res.stderr
    unknown = tmp_path / "unknown.json"
    unknown.write_text(json.dumps({"format": "kust.tour/1", "launch": {"mjd": 59000.0}, "events": [{"body": "NOPE", "mjd": 59100.0, "kind": "rendezvous"}]}))
    res = _kust("tour", "evaluate", str(unknown))
    assert res.returncode == 2 and "events[0].body: expected one of the 1436 GTOC4 asteroids, got 'NOPE'" in res.stderr
    assert "unknown.json" in res.stderr and "Traceback" not in res.stderr
    res = _kust("tour", "evaluate", str(tmp_path / "missing.json"))
    assert res.returncode == 2 and "missing.json" in res.stderr and "Traceback" not in res.stderr
    res = _kust("tour", "evaluate", str(bad / "x.json"))  # a path through a file
    assert res.returncode == 2 and "x.json" in res.stderr and "Traceback" not in res.stderr
    res = _kust("tour", "evaluate", "--example", "--max-revs", "5000")
    assert res.returncode == 2 and "--max-revs: expected an integer in [0, 20]" in res.stderr


def test_shipped_example_is_rebuilt_by_the_greedy_builder(tmp_path):
    from kust.tour.cli import example_tours
    from kust.tour.greedy import main

    out = tmp_path / "rebuilt.json"
    assert main([str(out)]) == 0
    assert json.loads(out.read_text()) == json.loads(example_tours()["example"].read_text())
    res = evaluate_tour(read_tour(out))
    assert res.feasible and res.K == 6
