"""Stage one of the bush: the grid, the task split, screening physics, merge order and the digest."""

import json
import math
import random

import numpy as np
import pytest

from kust import bodies, constants as C
from kust.errors import InputError
from kust.kepler import propagate
from kust.lambert import izzo2015
from kust.tour import screening as S

# Bodies that the full grid reaches often, mixed with ones it may not reach; the whole launch window.
SMALL = {"bodies": ["2007FS3", "2008CE119", "65733", "2004FG11", "3361", "2008ON10", "2007YF", "1994WR12"],
         "chunk_bodies": 3, "chunk_launches": 150}


@pytest.fixture(scope="module")
def small_run():
    grid = S.resolve_grid(SMALL)
    tasks = S.make_tasks(grid)
    results = [S.screen(t.params) for t in tasks]
    return grid, tasks, results


def test_full_grid_is_the_seeds_stage_one():
    g = S.resolve_grid({})
    size = S.grid_size(g)
    assert size == {"n_bodies": 1436, "n_launch": 401, "n_tof": 9, "n_problems": 1436 * 401 * 9}
    assert S.grid_tofs(g) == [20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0, 60.0]
    epochs = S.launch_epochs(g["launch_first_mjd"], g["launch_step_days"], size["n_launch"])
    assert C.GTOC4_LAUNCH_MIN_MJD < epochs[0] and epochs[-1] < C.GTOC4_LAUNCH_MAX_MJD
    assert np.all(np.diff(epochs) == 10.0)


def test_tasks_cover_every_problem_once_with_stable_ids():
    g = S.resolve_grid({"chunk_bodies": 100, "chunk_launches": 150})
    tasks = S.make_tasks(g)
    assert [t.task_id for t in tasks] == [t.task_id for t in S.make_tasks(g)]
    assert len({t.task_id for t in tasks}) == len(tasks)
    seen = set()
    for t in tasks:
        p = t.params
        for b in p["bodies"]:
            for k in range(p["n_launch"]):
                cell = (b, p["launch_first_mjd"] + (p["launch_index0"] + k) * p["launch_step_days"])
                assert cell not in seen
                seen.add(cell)
    assert len(seen) == 1436 * 401
    json.dumps([t.params for t in tasks])  # params are JSON-able (they travel in messages)


def test_kept_transfers_hit_the_asteroid_when_re_propagated(small_run):
    _, _, results = small_run
    kept = [c for r in results for c in r.candidates]
    assert len(kept) > 0
    names = [t.body for t in kept]
    launch = np.array([t.launch_mjd for t in kept])
    arrival = np.array([t.arrival_mjd for t in kept])
    r_e, v_e = bodies.state(["EARTH"] * len(kept), launch)
    r_a, _ = bodies.state(names, arrival)
    v1 = v_e + np.array([t.vinf_kms for t in kept])
    r2, _ = propagate(r_e, v1, (arrival - launch) * C.DAY, C.MU_SUN)
    miss = np.linalg.norm(r2 - r_a, axis=1)
    assert miss.max() < 1.0, miss.max()  # km, after 20-60 days
    for t in kept:
        assert t.vinf_norm_kms <= 4.1
        assert math.isclose(t.vinf_norm_kms, math.hypot(*t.vinf_kms), rel_tol=1e-12)
        assert 20.0 <= t.tof_days <= 60.0


def test_kept_transfer_is_the_shortest_feasible_one(small_run):
    grid, _, results = small_run
    tofs = S.grid_tofs(grid)
    kept = {(t.body, t.launch_mjd): t for r in results for t in r.candidates}
    names = S.grid_bodies(grid)
    n_l = S.grid_size(grid)["n_launch"]
    epochs = S.launch_epochs(grid["launch_first_mjd"], grid["launch_step_days"], n_l)
    # every (body, epoch, tof) problem solved one at a time, independently of the task split
    cells = [(b, float(L), tof) for b in names for L in epochs for tof in tofs]
    b_, L_, T_ = zip(*cells)
    L_ = np.array(L_)
    T_ = np.array(T_)
    r1, ve = bodies.state(["EARTH"] * len(cells), L_)
    r2, _ = bodies.state(list(b_), L_ + T_)
    sol = izzo2015(r1, r2, T_ * C.DAY, C.MU_SUN)
    vinf = np.linalg.norm(sol.v1[:, 0] - ve, axis=1)
    feasible = sol.ok[:, 0] & (vinf <= 4.1)
    best = {}
    for (b, L, tof), f in zip(cells, feasible):
        if f and (b, L) not in best:
            best[(b, L)] = tof
    assert set(best) == set(kept)
    for k, tof in best.items():
        assert kept[k].tof_days == tof


def test_screen_does_not_depend_on_the_task_split(small_run):
    grid, tasks, results = small_run
    merged = S.merge_stage1(r.candidates for r in results)
    assert len(tasks) == 3 * 3
    whole = S.make_tasks({**grid, "chunk_bodies": 1000, "chunk_launches": 0})
    assert len(whole) == 1
    one = S.screen(whole[0].params)
    assert S.merge_stage1([one.candidates]) == merged
    assert sum(r.n_problems for r in results) == S.grid_size(grid)["n_problems"] == one.n_problems


def test_merge_is_order_independent_and_keeps_the_shortest(small_run):
    _, _, results = small_run
    lists = [list(r.candidates) for r in results]
    ref = S.merge_stage1(lists)
    rng = random.Random(3)
    for _ in range(5):
        shuffled = [rng.sample(lst, len(lst)) for lst in lists]
        rng.shuffle(shuffled)
        assert S.merge_stage1(shuffled) == ref
    keys = [(t.body, t.launch_mjd) for t in ref]
    assert keys == sorted(keys) and len(set(keys)) == len(keys)
    # a longer duplicate of a kept cell, and a dict form, do not change the outcome
    t0 = ref[0]
    longer = S.Transfer(t0.body, t0.launch_mjd, t0.arrival_mjd + 5.0, t0.vinf_kms, t0.vinf_norm_kms * 0.5)
    assert S.merge_stage1([[longer.as_dict()], ref]) == ref


def test_merge_tie_breaks_are_explicit():
    a = S.Transfer("B", 58000.0, 58030.0, (1.0, 0.0, 0.0), 1.0)
    b = S.Transfer("A", 58010.0, 58030.0, (2.0, 0.0, 0.0), 2.0)
    c = S.Transfer("A", 58000.0, 58040.0, (3.0, 0.0, 0.0), 3.0)
    same_tof_lower_vinf = S.Transfer("A", 58000.0, 58040.0, (0.0, 2.5, 0.0), 2.5)
    got = S.merge_stage1([[a, c], [b, same_tof_lower_vinf]])
    assert got == [same_tof_lower_vinf, b, a]


def test_digest_and_document_are_canonical(tmp_path, small_run):
    grid, _, results = small_run
    kept = S.merge_stage1(r.candidates for r in results)
    d = S.stage1_digest(kept)
    assert d == S.stage1_digest([t.as_dict() for t in kept]) and len(d) == 64
    t0 = kept[0]
    # the digest hashes values rounded to DIGEST_DECIMALS: the last bit of a float does not change it, a mm/s does
    last_bit = S.Transfer(t0.body, t0.launch_mjd, t0.arrival_mjd, (math.nextafter(t0.vinf_kms[0], 9.0),) + t0.vinf_kms[1:], t0.vinf_norm_kms)
    assert S.stage1_digest([last_bit] + kept[1:]) == d
    nudged = S.Transfer(t0.body, t0.launch_mjd, t0.arrival_mjd, (t0.vinf_kms[0] + 1e-5,) + t0.vinf_kms[1:], t0.vinf_norm_kms)
    assert S.stage1_digest([nudged] + kept[1:]) != d
    n = S.grid_size(grid)["n_problems"]
    p1, p2 = tmp_path / "a.json", tmp_path / "b.json"
    assert S.write_stage1(p1, kept, grid, n) == d
    S.write_stage1(p2, list(reversed(S.merge_stage1([list(reversed(kept))]))) [::-1], grid, n)
    assert p1.read_bytes() == p2.read_bytes()
    head, back = S.read_stage1(p1)
    assert back == kept and head["digest"] == d and head["n_kept"] == len(kept) and head["n_problems"] == n
    doc = json.loads(p1.read_text())
    e = doc["transfers"][0]
    assert set(e) == {"body", "launch_mjd", "arrival_mjd", "vinf_kms", "vinf_norm_kms"}


def test_empty_kept_set_is_a_valid_document(tmp_path):
    grid = S.resolve_grid(SMALL)
    S.write_stage1(tmp_path / "e.json", [], grid, 0)
    head, back = S.read_stage1(tmp_path / "e.json")
    assert back == [] and head["n_kept"] == 0


@pytest.mark.parametrize("change, field", [
    ({"launch_first_mjd": 57023.0}, "launch epochs"),
    ({"launch_last_mjd": 61041.0}, "launch epochs"),
    ({"tof_min_days": -1.0}, "tof_min_days"),
    ({"chunk_bodies": 0}, "chunk_bodies"),
    ({"vinf_max_kms": float("nan")}, "vinf_max_kms"),
    ({"bodies": []}, "bodies"),
    ({"colour": "red"}, "unknown setting"),
])
def test_bad_grid_settings_name_the_field(change, field):
    with pytest.raises(InputError, match=field):
        S.resolve_grid(change)


@pytest.mark.parametrize("change, field", [
    ({"bodies": ["no-such-rock"]}, "no-such-rock"),
    ({"tof_days": [30.0, 20.0]}, "tof_days"),
    ({"n_launch": -2}, "n_launch"),
    ({"vinf_max_kms": "4.1"}, "vinf_max_kms"),
])
def test_bad_task_params_raise_input_error(change, field):
    params = S.make_tasks(S.resolve_grid(SMALL))[0].params
    with pytest.raises(InputError, match=field):
        S.screen({**params, **change})
    with pytest.raises(InputError, match="missing"):
        S.screen({"bodies": []})


def test_task_epochs_are_bit_identical_to_the_whole_grid_for_any_step():
    # 7.3 days is not exact in binary: first + l0*step + k*step != first + (l0+k)*step in the last bits
    grid = S.resolve_grid({"bodies": ["2007FS3"], "launch_first_mjd": 57033.0, "launch_last_mjd": 58033.0,
                           "launch_step_days": 7.3, "chunk_launches": 13})
    n = S.grid_size(grid)["n_launch"]
    whole = S.launch_epochs(grid["launch_first_mjd"], grid["launch_step_days"], n)
    pieces = [S.launch_epochs(t.params["launch_first_mjd"], t.params["launch_step_days"], t.params["n_launch"],
                              t.params["launch_index0"]) for t in S.make_tasks(grid)]
    assert np.array_equal(np.concatenate(pieces), whole)
    split = S.merge_stage1(S.screen(t.params).candidates for t in S.make_tasks(grid))
    one = S.merge_stage1([S.screen(S.make_tasks({**grid, "chunk_launches": 0})[0].params).candidates])
    assert S.stage1_digest(split) == S.stage1_digest(one)


def test_check_result_re_solves_a_sample_and_catches_forged_or_withheld_transfers():
    from kust.tour import screening
    from dataclasses import replace as _replace

    big = screening.make_tasks(screening.resolve_grid({"max_bodies": 32}))[0]
    t_any = screening.screen(big.params).candidates[0]
    i0 = round((t_any.launch_mjd - big.params["launch_first_mjd"]) / big.params["launch_step_days"]) + big.params.get("launch_index0", 0)
    params = {**big.params, "bodies": [t_any.body, big.params["bodies"][0]], "launch_index0": i0, "n_launch": 3}
    task = type("Task", (), {"params": params})
    honest = list(screening.screen(params).candidates)
    assert honest
    n_pairs = len(params["bodies"]) * params["n_launch"]
    assert screening.check_result(task.params, honest) == []
    assert screening.check_result(task.params, honest, sample=n_pairs) == []
    # an altered |v_inf| of a real pair, a withheld transfer and an invented one are all caught when re-solved
    t0 = honest[0]
    altered = [_replace(t0, vinf_kms=(t0.vinf_kms[0] + 1e-5,) + tuple(t0.vinf_kms[1:]))] + honest[1:]
    assert any("re-solved" in p for p in screening.check_result(task.params, altered, sample=n_pairs))
    assert any("re-solved" in p for p in screening.check_result(task.params, honest[1:], sample=n_pairs))
    # off the grid: a launch epoch the task does not have, a body it does not have
    off = [_replace(t0, launch_mjd=t0.launch_mjd + 0.5)] + honest[1:]
    assert any("not an epoch of the task" in p for p in screening.check_result(task.params, off))
    other = next(n for n in bodies.load_gtoc4().names if n not in params["bodies"])
    stranger = [_replace(t0, body=other)] + honest[1:]
    assert any("not a body of the task" in p for p in screening.check_result(task.params, stranger))
    # the default sample is a pure function of the task
    assert screening.check_result(task.params, honest[1:]) == screening.check_result(task.params, honest[1:])
