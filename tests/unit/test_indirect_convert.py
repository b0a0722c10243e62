"""kust.indirect.convert and `kust shoot`: tours converted end to end and validated independently."""

import json

import numpy as np
import pytest

from kust.cli import main
from kust.indirect.convert import convert_tour, solution_rows, solution_summary
from kust.solution import read_solution, validate_solution, write_solution
from kust.tour.cli import example_tours
from kust.tour.evaluate import evaluate_tour
from kust.tour.model import Event, Tour, read_tour


@pytest.fixture(scope="module")
def converted():
    tour = read_tour(example_tours()["lowthrust"])
    steps = []
    conv = convert_tour(tour, on_step=steps.append)
    return tour, conv, steps


def test_lowthrust_example_converts_through_every_stage(converted):
    tour, conv, steps = converted
    assert conv.success, conv.message
    assert [s.name for s in conv.stages] == ["relax", "eps", "eta", "gamma", "s", "fuel"]
    assert all(s.success for s in conv.stages)
    assert conv.K == conv.K_before == 2 and not conv.dropped
    assert conv.settings.s == 6.0 and conv.settings.beta == pytest.approx(np.pi / 2)
    assert conv.nit < 200 and conv.njev < 150  # bounded work, not wall time
    assert 0 < conv.max_thrust_n < 0.135
    # the conversion costs propellant over the impulsive tour, but not much
    assert conv.final_mass_kg < conv.impulsive_mass_kg
    assert conv.impulsive_mass_kg - conv.final_mass_kg < 0.2 * (1500 - conv.impulsive_mass_kg)
    assert steps and {s.stage for s in steps} >= {"eps", "gamma", "s", "fuel"}
    assert len(conv.history) == len(steps)


def test_solution_passes_the_independent_validator(converted, tmp_path):
    _, conv, _ = converted
    rows = solution_rows(conv)
    write_solution(tmp_path, rows, solution_summary(conv))
    report = validate_solution(tmp_path)
    assert report.ok, report.format()
    sol = read_solution(tmp_path)
    assert sol.summary["K"] == 2 and sol.summary["final_mass_kg"] == pytest.approx(rows[-1, 7])
    assert np.diff(rows[:, 0]).max() <= 1.0


def test_strained_flyby_is_dropped_with_its_reason():
    # a flyby of 2006KY67 36.5 d before 163364 needs a 1.12 km/s impulse: more than 0.135 N can give there
    tour = Tour(59207.70656821053, (Event("2006KY67", 59341.355019034556, "flyby"), Event("163364", 59377.905414098386, "flyby"),
                                    Event("2004JN1", 59599.19593598942, "rendezvous")))
    assert evaluate_tour(tour).status == 0
    conv = convert_tour(tour)
    assert conv.success, conv.message
    assert [d.body for d in conv.dropped] == ["2006KY67"]
    assert "saturated" in conv.dropped[0].reason and "gamma" in conv.dropped[0].reason
    assert conv.K == 2 and conv.K_before == 3
    gamma_stages = [s for s in conv.stages if s.name == "gamma"]
    assert not gamma_stages[0].success and gamma_stages[-1].success


def test_a_tour_without_flybys_to_drop_fails_as_a_result():
    tour = read_tour(example_tours()["example"])
    conv = convert_tour(tour, max_drops=0)
    assert not conv.success and conv.status == 4
    assert "gamma" in conv.message


def test_kust_shoot_writes_a_validated_solution(tmp_path, capsys):
    out = tmp_path / "sol"
    hist = tmp_path / "steps.jsonl"
    rc = main(["shoot", "--example", "--out", str(out), "--history", str(hist), "--json"])
    assert rc == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert json.loads(printed[printed.index("{"):]) == summary
    assert summary["format"] == "kust.solution/1" and summary["K"] == 2
    assert summary["validation"]["ok"] is True
    lines = hist.read_text().splitlines()
    assert lines and {json.loads(x)["stage"] for x in lines} >= {"eps", "gamma", "s"}
    assert main(["validate", str(out)]) == 0
    # a second run into the same directory refuses
    assert main(["shoot", "--example", "--out", str(out)]) == 2


def test_kust_shoot_bad_input(tmp_path, capsys):
    assert main(["shoot", str(tmp_path / "missing.json"), "--out", str(tmp_path / "o")]) == 2
    assert "missing.json" in capsys.readouterr().err
    assert main(["shoot", "--example", "nosuch", "--out", str(tmp_path / "o")]) == 2
    assert main(["shoot", "--example", "--s-final", "9", "--out", str(tmp_path / "o")]) == 2


def test_logcos_law_converts_and_validates(tmp_path):
    conv = convert_tour(read_tour(example_tours()["lowthrust"]), law="logcos")
    assert conv.success, conv.message
    assert [s.name for s in conv.stages][-1] == "gamma" and conv.settings.law == 2
    rows = solution_rows(conv)
    # the log-cos law bounds the acceleration: T <= Tmax m / m0 at every row
    assert np.all(np.linalg.norm(rows[:, 8:11], axis=1) <= 0.135 * rows[:, 7] / 1500 * (1 + 1e-9))
    write_solution(tmp_path, rows, solution_summary(conv))
    assert validate_solution(tmp_path).ok


def test_stage_profiles_follow_the_continuation(converted):
    tour, plain, _ = converted
    assert plain.stage_profiles == ()  # off by default
    conv = convert_tour(tour, stage_profiles=True)
    assert conv.success, conv.message
    prof = conv.stage_profiles
    assert [p["stage"] for p in prof] == [s.name for s in conv.stages if s.success and s.name != "relax"]
    assert {p["attempt"] for p in prof} == {0}
    eps, last = prof[0], prof[-1]
    assert eps["law"] == "quadratic" and eps["gamma"] is None
    assert last["law"] == "arctan" and last["gamma"] == pytest.approx(2 / np.pi) and last["s"] == conv.settings.s
    for p in prof:
        t = np.asarray(p["t_mjd"])
        assert len(t) == len(p["thrust_n"]) > 10 and np.all(np.diff(t) >= 0)
        assert t[0] == pytest.approx(conv.launch_mjd) and t[-1] == pytest.approx(conv.events[-1].mjd)
    # the last stage's profile is the written trajectory's thrust: its peak is the conversion's largest thrust
    assert max(last["thrust_n"]) == pytest.approx(conv.max_thrust_n, rel=2e-2)
    assert max(last["thrust_n"]) < 0.135
    # the bounded stages stay below Tmax; the profiles differ from stage to stage
    assert all(max(p["thrust_n"]) < 0.135 for p in prof if p["law"] == "arctan")
    assert len({round(max(p["thrust_n"]), 6) for p in prof}) == len(prof)


def test_shoot_writes_history_and_stages_into_a_new_directory(tmp_path):
    out = tmp_path / "run"
    assert main(["shoot", "--example", "lowthrust", "--out", str(out), "--history", str(out / "history.jsonl")]) == 0
    doc = json.loads((out / "stages.json").read_text())
    assert doc["format"] == "kust.stages/1" and doc["tmax_n"] == 0.135
    assert [s["stage"] for s in doc["stages"]][-1] == "fuel"
    steps = [json.loads(ln) for ln in (out / "history.jsonl").read_text().splitlines()]
    assert steps and {"stage", "tau", "iteration", "residual_norm", "residual_max", "step"} <= set(steps[0])
