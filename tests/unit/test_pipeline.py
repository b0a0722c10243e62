"""The run's state machine (kust.pipeline.RunPlan over kust.tour.plan.BushPlan): driven with plain-data
tasks and results, as the swarm's coordinator and `kust replay --verify` drive it, it gives the same
stages, digests and tours as `kust tour grow` in one process; bad results and wrong task ids are refused."""

import json
import random

import pytest

from kust import pipeline as P
from kust.errors import InputError
from kust.tour import stages as ST
from kust.tour.config import BushConfig
from kust.tour.plan import BushPlan

TINY = {"stage1": {"launch_first_mjd": 59000.0, "launch_last_mjd": 59120.0, "launch_step_days": 20.0,
                   "body_stride": 3, "chunk_bodies": 200},
        "prune": {"keep": 12, "max_stages": 3}, "expand": {"parents_per_task": 5},
        "finish": {"late_days": 3652.5, "n_targets": 3}}


@pytest.fixture(scope="module")
def cfg():
    return BushConfig().replace(**TINY)


@pytest.fixture(scope="module")
def grown(cfg):
    return ST.grow(cfg)


def _drive(plan, seed=None):
    """Run every step's tasks as a worker would (dict in, dict out, through JSON), in a shuffled order."""
    rng = random.Random(seed)
    while plan.step is not None:
        tasks = list(plan.step.tasks)
        rng.shuffle(tasks)
        values = {}
        for tid, params in tasks:
            params = json.loads(json.dumps(params))
            task = ST.task_from_dict(params)
            data = json.loads(json.dumps(ST.KINDS[task.kind].run_task(task).as_dict()))
            problems, value = plan.check(tid, data)
            assert problems == []
            values[tid] = value
        plan.complete(values)
    return plan


def test_plan_through_plain_data_equals_grow(cfg, grown):
    plan = _drive(P.RunPlan(cfg, None), seed=3)
    assert plan.done and plan.shoot_merged is None
    assert [s["digest"] for s in plan.summaries] == [s.digest for s in grown.summaries]
    assert [(s["kind"], s["stage"]) for s in plan.summaries] == [(s.kind, s.stage) for s in grown.summaries]
    assert [t.as_dict() for t in plan.tours] == [t.as_dict() for t in grown.tours]
    assert grown.tours and grown.summaries[0].kind == ST.SCREEN and {s.kind for s in grown.summaries} >= {ST.EXPAND, ST.FINISH}
    # every expansion stage up to max_stages + 1 ran, each followed by a final stage on the late branches
    assert [s.stage for s in grown.summaries if s.kind == ST.EXPAND] == [2, 3, 4]


def test_a_forged_result_is_refused_and_the_step_stays_open(cfg):
    plan = P.RunPlan(cfg, None)
    tid, params = plan.step.tasks[0]
    task = ST.task_from_dict(params)
    good = ST.KINDS[task.kind].run_task(task).as_dict()
    assert good["items"]
    forged = json.loads(json.dumps(good))
    forged["items"][0]["arrival_mjd"] += 0.37  # off the task's time-of-flight grid
    problems, _ = plan.check(tid, forged)
    assert problems
    problems, _ = plan.check("s999-e0000", good)
    assert problems and "not a task" in problems[0]
    with pytest.raises(ValueError, match="no result"):
        plan.complete({})
    assert plan.step.kind == ST.SCREEN


def test_bush_plan_closing_with_wrong_results_raises(cfg):
    plan = BushPlan(cfg, max_stages=1)
    with pytest.raises(ValueError, match="expected one for each"):
        plan.complete([])


def test_shooting_plan_without_a_bush_needs_tours_and_checks_settings():
    with pytest.raises(InputError, match="at least one tour"):
        P.RunPlan(None, None, tours=[])
    with pytest.raises(InputError, match="top"):
        P.resolve_shoot({"top": -1})
    with pytest.raises(InputError, match="unknown setting"):
        P.resolve_shoot({"sfinal": 2.0})
