"""The stage protocol: tasks and results as builtins, checks, order/partition independence, pruning."""

import json
import math
import random

import pytest

from kust.tour import stages as ST
from kust.tour.bush import Branch
from kust.tour.config import BushConfig
from kust.tour.evaluate import evaluate_tour
from kust.tour.prune import kept_digest

SMALL = {"stage1": {"launch_first_mjd": 59000.0, "launch_last_mjd": 59200.0, "launch_step_days": 20.0,
                    "chunk_bodies": 400},
         "prune": {"keep": 24, "max_stages": 3}, "expand": {"parents_per_task": 7},
         "finish": {"late_days": 3652.5, "n_targets": 4}}


@pytest.fixture(scope="module")
def cfg():
    return BushConfig().replace(**SMALL)


@pytest.fixture(scope="module")
def stage1(cfg):
    tasks = ST.Screen.make_tasks((), cfg)
    results = [ST.Screen.run_task(t) for t in tasks]
    assert all(ST.Screen.check_result(t, r) == [] for t, r in zip(tasks, results))
    kept, counts = ST.Screen.merge(results, cfg)
    assert len(tasks) > 1 and len(kept) == 24
    return kept


def _run(cfg, kept, stage, order_seed=None, per_task=None):
    if per_task:
        cfg = cfg.replace(expand={"parents_per_task": per_task})
    tasks = ST.Expand.make_tasks(kept, cfg, stage)
    order = list(range(len(tasks)))
    if order_seed is not None:
        random.Random(order_seed).shuffle(order)
    return ST.run_stage(ST.Expand, tasks, cfg, stage, order=order), len(tasks)


def test_tasks_and_results_are_plain_dicts(cfg, stage1):
    for kind, tasks in ((ST.Screen, ST.Screen.make_tasks((), cfg)[:1]), (ST.Expand, ST.Expand.make_tasks(stage1[:3], cfg, 2)),
                        (ST.Finish, ST.Finish.make_tasks(stage1[:2], cfg, 2))):
        for t in tasks:
            d = json.loads(json.dumps(t.as_dict()))
            assert ST.task_from_dict(d) == t
        r = kind.run_task(tasks[0])
        assert ST.result_from_dict(json.loads(json.dumps(r.as_dict()))) == r
    with pytest.raises(Exception, match="unknown kind"):
        ST.task_from_dict({"kind": "shoot"})


def test_kept_sets_do_not_depend_on_task_order_or_partition(cfg, stage1):
    (kept_a, counts_a), n_a = _run(cfg, stage1, 2)
    (kept_b, counts_b), n_b = _run(cfg, stage1, 2, order_seed=5, per_task=5)
    (kept_c, _), n_c = _run(cfg, list(reversed(stage1)), 2, order_seed=1, per_task=24)
    assert n_a != n_b != n_c
    assert kept_a == kept_b == kept_c and kept_digest(kept_a) == kept_digest(kept_b)
    assert counts_a["n_children"] == counts_b["n_children"]
    (k3a, _), _ = _run(cfg, kept_a, 3)
    (k3b, _), _ = _run(cfg, kept_b, 3, order_seed=9, per_task=3)
    assert k3a == k3b and len(k3a[0].bodies) == 3


def test_check_result_names_what_is_wrong(cfg, stage1):
    task = ST.Expand.make_tasks(stage1[:4], cfg, 2)[0]
    r = ST.Expand.run_task(task)
    assert r.items and ST.Expand.check_result(task, r) == []
    c = r.items[0]
    foreign = Branch(("2006TB7",) + c.bodies[1:], c.epochs, c.vinf_kms, c.dv_kms, c.v_arr_kms)
    moved = Branch(c.bodies, (c.epochs[0] - 1.0,) + c.epochs[1:], c.vinf_kms, c.dv_kms, c.v_arr_kms)
    long = Branch(c.bodies, c.epochs[:-1] + (c.epochs[0] + 4000.0,), c.vinf_kms, c.dv_kms, c.v_arr_kms)
    costly = Branch(c.bodies, c.epochs, c.vinf_kms, c.dv_kms[:-1] + (9.0,), c.v_arr_kms)
    for bad, words in ((foreign, "not those of a parent"), (moved, "not those of a parent"), (long, "not < 3652.5"),
                       (costly, "above 3.0 km/s")):
        probs = ST.Expand.check_result(task, ST.StageResult(task.task_id, "expand", 2, (bad,), {}))
        assert any(words in p for p in probs), probs
    assert ST.Expand.check_result(task, ST.StageResult("other", "expand", 2, (), {}))


def test_no_kept_branch_breaks_a_bound(cfg, stage1):
    (kept, counts), _ = _run(cfg, stage1, 2)
    shortest = counts["shortest_days"]
    for b in kept:
        assert b.duration_days <= shortest + cfg.prune.duration_slack_days
        assert b.mass_kg >= 1500.0 - 92.0 / 365.25 * b.duration_days
        assert b.duration_days < 3652.5
    assert counts["n_kept"] == len(kept) <= cfg.prune.keep


def test_grow_gives_complete_tours_that_evaluate_clean(cfg):
    seen = []
    res = ST.grow(cfg, progress=seen.append)
    assert [s.kind for s in seen][:2] == ["screen", "expand"] and any(s.kind == "finish" for s in seen)
    assert res.tours, "the final stage found no complete tour"
    best = res.best
    assert best.K >= 3 and best.final_mass_kg >= 500.0
    for t in res.tours[:3]:
        ev = evaluate_tour(t.to_tour(), max_revs=cfg.finish.max_revs)
        assert ev.feasible and ev.violations == ()
        assert ev.final_mass_kg >= t.final_mass_kg - 1e-6  # the evaluation may pick cheaper arcs, never dearer
        assert t.required_thrust_n(0.8) <= 0.135 + 1e-9
    again = ST.grow(cfg)
    assert again.tours == res.tours and [s.digest for s in again.summaries] == [s.digest for s in res.summaries]
    s = seen[1].as_dict()
    for k in ("n_parents", "n_children", "n_passing", "n_kept", "best_K", "best_mass_kg", "n_launch_dates", "wall_s", "digest"):
        assert k in s
    assert not math.isnan(s["best_mass_kg"])


def test_an_interrupted_grow_keeps_the_tours_found_so_far(cfg):
    def stop_after_first_tour(s):
        if s.kind == "finish" and s.n_kept:
            raise KeyboardInterrupt

    res = ST.grow(cfg.replace(prune={"max_stages": 40}), progress=stop_after_first_tour)
    assert res.interrupted and res.tours and res.summaries[-1].kind == "finish"
