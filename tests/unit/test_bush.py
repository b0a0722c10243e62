"""The bush: branches, expansion by close approaches, tail time optimisation, pruning, the final choice."""

import random

import numpy as np
import pytest

from kust import bodies, constants as C
from kust.errors import InputError
from kust.kepler import propagate
from kust.tour import bush, screening as S
from kust.tour.evaluate import evaluate_tour


@pytest.fixture(scope="module")
def first_stage():
    g = S.resolve_grid({"launch_first_mjd": 59000.0, "launch_last_mjd": 59200.0, "launch_step_days": 20.0})
    kept = S.merge_stage1([S.screen(t.params).candidates for t in S.make_tasks(g)])
    assert len(kept) > 10
    return kept


def _bookkeeping_matches_evaluation(branch):
    dv_r, mass = bush.finalize(branch)
    ev = evaluate_tour(branch.to_tour(), max_revs=0)
    assert ev.status == 0
    assert ev.total_dv_kms == pytest.approx(branch.total_dv_kms + dv_r, rel=1e-9, abs=1e-9)
    assert ev.final_mass_kg == pytest.approx(mass, rel=1e-9)


def test_first_stage_branch_reaches_its_body(first_stage):
    t = first_stage[0]
    b = bush.branch_from_transfer(t)
    np.testing.assert_allclose(b.vinf_kms, t.vinf_kms, rtol=1e-9, atol=1e-9)
    r, v = bodies.state(["EARTH", t.body], [t.launch_mjd, t.arrival_mjd])
    rp, vp = propagate(r[:1], v[:1] + np.array([b.vinf_kms]), (t.arrival_mjd - t.launch_mjd) * C.DAY, C.MU_SUN)
    assert np.linalg.norm(rp[0] - r[1]) < 1.0
    np.testing.assert_allclose(vp[0], b.v_arr_kms[0], rtol=1e-8)
    _bookkeeping_matches_evaluation(b)


def test_children_are_close_unvisited_and_consistent(first_stage):
    parent = bush.branch_from_transfer(first_stage[3])
    opts = {"max_children": 4}
    children = bush.expand(parent, opts)
    assert children, "a near-Earth asteroid always has neighbours within 0.1 AU over 120 days"
    assert len(children) <= 4
    rows, t_close = bush.close_approaches(parent, bush.EXPAND_DEFAULTS)
    close_names = {bodies.load_gtoc4().names[r] for r in rows}
    for c in children:
        assert c.bodies[:-1] == parent.bodies and c.bodies[-1] not in parent.bodies
        assert c.bodies[-1] in close_names
        assert c.dv_kms[-1] <= bush.EXPAND_DEFAULTS["max_leg_dv_kms"] + 1e-12
        assert np.all(np.diff(c.epochs) >= bush.EXPAND_DEFAULTS["min_leg_days"] - 1e-6)
        _bookkeeping_matches_evaluation(c)


def test_tail_optimisation_never_worsens(first_stage):
    parent = bush.branch_from_transfer(first_stage[5])
    raw = bush.expand(parent, {"window": 0, "max_children": 3})
    for c in raw:
        better = bush.optimize_tail(c, 2, 10.0)
        assert better.total_dv_kms <= c.total_dv_kms + 1e-12
        assert better.bodies == c.bodies
        _bookkeeping_matches_evaluation(better)
    assert any(bush.optimize_tail(c, 2, 10.0).total_dv_kms < c.total_dv_kms - 1e-6 for c in raw)


def _fake(bodies_, epochs, dv):
    return bush.Branch(tuple(bodies_), tuple(epochs), (1.0, 0.0, 0.0), tuple(dv), tuple((0.0, 0.0, 0.0) for _ in bodies_))


def test_select_prunes_by_duration_mass_and_keeps_distinct_sequences():
    a = _fake(["A", "B"], [59000, 59050, 59100], [0.1])
    a_worse = _fake(["A", "B"], [59000, 59060, 59110], [0.2])
    slow = _fake(["A", "C"], [59000, 59050, 59100 + 400], [0.1])  # beyond shortest + 325 d
    heavy = _fake(["A", "D"], [59000, 59050, 59100], [0.8])  # below the mass line 1500 - 92 kg/yr * T
    ok = _fake(["A", "E"], [59000, 59050, 59120], [0.15])
    kept = bush.select([a, a_worse, slow, heavy, ok], {"keep": 10})
    assert kept == [a, ok]
    assert bush.select([a, a_worse, slow, heavy, ok], {"keep": 1}) == [a]
    with pytest.raises(InputError, match="unknown setting"):
        bush.select([a], {"kep": 3})


def test_grow_is_deterministic_and_its_final_tour_is_valid(first_stage):
    expand_opts = {"max_children": 3}
    res = bush.grow(first_stage, 2, expand_opts, {"keep": 8})
    assert [s["stage"] for s in res.stages] == [2, 3]
    assert res.K == 3
    ev = evaluate_tour(res.final.to_tour(), max_revs=0)
    assert ev.feasible and ev.final_mass_kg == pytest.approx(res.final_mass_kg, rel=1e-9)
    shuffled = list(first_stage)
    random.Random(3).shuffle(shuffled)
    again = bush.grow(shuffled, 2, expand_opts, {"keep": 8})
    assert again.final == res.final and again.survivors == res.survivors


def test_branch_dict_round_trip_and_errors(first_stage):
    b = bush.branch_from_transfer(first_stage[0])
    assert bush.Branch.from_dict(b.as_dict()) == b
    d = b.as_dict()
    d["dv_kms"] = [1.0]
    with pytest.raises(InputError, match="inconsistent lengths"):
        bush.Branch.from_dict(d)
    with pytest.raises(InputError, match="missing field 'bodies'"):
        bush.Branch.from_dict({})


SMALL_PROFILE = """
[run]
name = "small"
[coordinator.stage1]
launch_first_mjd = 59000.0
launch_last_mjd = 59200.0
launch_step_days = 20.0
chunk_bodies = 400
[coordinator.prune]
keep = 24
max_stages = 3
[coordinator.finish]
late_days = 3652.5
n_targets = 4
"""


def test_cli_grow_writes_a_tour_that_evaluate_accepts(tmp_path):
    import json
    import subprocess
    import sys

    prof = tmp_path / "small.toml"
    prof.write_text(SMALL_PROFILE)
    out, summary = tmp_path / "best.json", tmp_path / "bush.json"
    res = subprocess.run([sys.executable, "-m", "kust", "tour", "grow", "--profile", str(prof), "--out", str(out), "--bush", str(summary)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    doc = json.loads(out.read_text())
    assert doc["totals"]["K"] >= 3 and doc["violations"] == [] and doc["bush"]["required_thrust_n"] <= 0.135
    assert "stage   4 expand" in res.stdout and "finish" in res.stdout and "best tour: K =" in res.stdout
    bush_doc = json.loads(summary.read_text())
    assert bush_doc["format"] == "kust.bush/1" and bush_doc["best"][0]["K"] == doc["totals"]["K"]
    assert [s["stage"] for s in bush_doc["stages"] if s["kind"] != "finish"] == [1, 2, 3, 4]
    ev = subprocess.run([sys.executable, "-m", "kust", "tour", "evaluate", str(out)], capture_output=True, text=True, timeout=120)
    assert ev.returncode == 0 and "every GTOC4 rule checked here passes" in ev.stdout
    # Ctrl-C as soon as a complete tour exists: the run stops and keeps it
    import signal

    prof.write_text(SMALL_PROFILE.replace("max_stages = 3", "max_stages = 40"))
    out.unlink()
    proc = subprocess.Popen([sys.executable, "-m", "kust", "tour", "grow", "--profile", str(prof), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if "best tour K" in line:
            proc.send_signal(signal.SIGINT)
            break
    rest, err = proc.communicate(timeout=120)
    text = "".join(lines) + rest
    assert proc.returncode == 0, text + err
    assert "interrupted: keeping the best complete tour found so far" in text
    assert json.loads(out.read_text())["violations"] == []
    bad = subprocess.run([sys.executable, "-m", "kust", "tour", "grow", "--launch", "59000-59040"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--launch: expected MJD0:MJD1" in bad.stderr
    prof.write_text("[coordinator.prune]\nkep = 3\n")
    bad = subprocess.run([sys.executable, "-m", "kust", "tour", "grow", "--profile", str(prof)], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and f"{prof}: [coordinator.prune] unknown key 'kep'" in bad.stderr
