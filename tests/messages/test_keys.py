"""Key expressions: one pattern per type, ids validated, a message checked against its key."""

from __future__ import annotations

import dataclasses

import pytest

import messages as m
from message_examples import examples


def test_keys_of_the_contract():
    assert m.key(m.RunConfig, "r1") == "kust/r1/config"
    assert m.key(m.WorkRequest, "r1", role="screener") == "kust/r1/work/screener"
    assert m.key(m.Task, "r1", worker_id="w1") == "kust/r1/tasks/w1"
    assert m.key(m.TaskResult, "r1", worker_id="w1") == "kust/r1/results/w1"
    assert m.key(m.TaskFailure, "r1", worker_id="w1") == "kust/r1/failures/w1"
    assert m.key(m.LaunchCandidate, "r1") == "kust/r1/candidates/launch"
    assert m.key(m.Branch, "r1", stage=3) == "kust/r1/branches/3"
    assert m.key(m.StageSummary, "r1", stage=1) == "kust/r1/stages/1"
    assert m.key(m.ShootingStep, "r1", task_id="t9") == "kust/r1/shooting/t9/steps"
    assert m.key(m.ShootingResult, "r1", task_id="t9") == "kust/r1/shooting/t9/result"
    assert m.key(m.NodeStatus, "r1", node_id="n") == "kust/r1/status/n"
    assert m.key(m.Rejected, "r1", node_id="n") == "kust/r1/rejected/n"
    assert m.key(m.RunFinished, "r1") == "kust/r1/finished"
    assert m.key(m.LivelinessChange, "r1") == "kust/r1/alive"
    assert m.alive_key("r1", "screener", "s1") == "kust/r1/alive/screener/s1"
    assert m.alive_pattern("r1") == "kust/r1/alive/**" and m.run_key("r1") == "kust/r1/**"


@pytest.mark.parametrize("key", ["kust/r1/alive/screener/s1", "kust/r1/nothing", "other/r1/config", "kust/r1",
                                 "kust/r1/shooting/t/other", "kust/r1/results/a/b", "kust/r*/config", "kust//config"])
def test_non_message_keys(key):
    assert m.type_for_key(key) is None


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "a$", "a?", "a#", "a b"])
def test_ids_are_one_key_chunk(bad):
    with pytest.raises(m.MessageError):
        m.key(m.Task, "r1", worker_id=bad)
    with pytest.raises(m.MessageError):
        m.key(m.RunConfig, bad)
    with pytest.raises(m.MessageError):
        m.alive_key("r1", "screener", bad)


def test_key_detail_must_match_the_pattern():
    with pytest.raises(m.MessageError, match="worker_id"):
        m.key(m.Task, "r1")
    with pytest.raises(m.MessageError, match="stage"):
        m.key(m.RunConfig, "r1", stage=1)


def test_check_key_refuses_mismatches():
    ex = examples()
    res = ex["kust.TaskResult/1"]
    m.check_key("kust/r1/results/screener-a", res)
    with pytest.raises(m.MessageError) as err:
        m.check_key("kust/r1/results/screener-b", res)
    assert err.value.field == "worker_id"
    with pytest.raises(m.MessageError) as err:
        m.check_key("kust/r2/results/screener-a", res)
    assert err.value.field == "header.run_id"
    with pytest.raises(m.MessageError) as err:
        m.check_key("kust/r1/tasks/screener-a", res)
    assert err.value.field == "_type"
    with pytest.raises(m.MessageError):
        m.check_key("kust/r1/unknown", res)


def test_register_refuses_bad_definitions():
    @dataclasses.dataclass(frozen=True)
    class Overlapping(m.Message):
        TYPE = "kust.Overlapping/1"
        TOPIC = "results/{worker_id}"
        worker_id: str = m.spec(ident=True)

    with pytest.raises(TypeError, match="overlaps"):
        m.register(Overlapping)

    @dataclasses.dataclass(frozen=True)
    class Unnamed(m.Message):
        TYPE = "Unnamed"
        TOPIC = "unnamed"

    with pytest.raises(TypeError, match="TYPE"):
        m.register(Unnamed)

    @dataclasses.dataclass(frozen=True)
    class Again(m.Message):
        TYPE = "kust.Task/1"
        TOPIC = "again"

    with pytest.raises(TypeError, match="already registered"):
        m.register(Again)

    @dataclasses.dataclass(frozen=True)
    class BadDetail(m.Message):
        TYPE = "kust.BadDetail/1"
        TOPIC = "bad/{nothing}"

    with pytest.raises(TypeError, match="not a field"):
        m.register(BadDetail)
    assert "kust.Overlapping/1" not in m.REGISTRY and "kust.BadDetail/1" not in m.REGISTRY
