"""Malformed and oversized payloads are rejected with an error naming the type and the field."""

from __future__ import annotations

import msgpack
import pytest

import messages as m
from message_examples import examples

EX = examples()


def wire(type_name: str) -> dict:
    return msgpack.unpackb(m.encode(EX[type_name]), raw=False)


def pack(data) -> bytes:
    return msgpack.packb(data, use_bin_type=True)


def mutate(type_name, path, value=None, delete=False) -> bytes:
    data = wire(type_name)
    node = data
    parts = path.split(".")
    for p in parts[:-1]:
        node = node[int(p)] if isinstance(node, list) else node[p]
    if delete:
        del node[parts[-1]]
    elif isinstance(node, list):
        node[int(parts[-1])] = value
    else:
        node[parts[-1]] = value
    return pack(data)


CASES = [
    # (type, field path to change, new value, expected error field, words in the problem)
    ("kust.Task/1", "stage", "one", "stage", "expected int"),
    ("kust.Task/1", "stage", True, "stage", "expected int"),
    ("kust.Task/1", "stage", -1, "stage", ">= 0"),
    ("kust.Task/1", "lease_s", 0.0, "lease_s", "> 0.0"),
    ("kust.Task/1", "lease_s", float("nan"), "lease_s", "finite"),
    ("kust.Task/1", "worker_id", "a/b", "worker_id", "id without"),
    ("kust.Task/1", "params", [1, 2], "params", "map"),
    ("kust.TaskResult/1", "elapsed_s", -0.5, "elapsed_s", ">= 0.0"),
    ("kust.TaskResult/1", "elapsed_s", "fast", "elapsed_s", "expected float"),
    ("kust.TaskFailure/1", "error", 3, "error", "expected str"),
    ("kust.LaunchCandidate/1", "vinf_kms", [1.0, 2.0], "vinf_kms", "length 3"),
    ("kust.LaunchCandidate/1", "vinf_kms", [1.0, 2.0, "z"], "vinf_kms[2]", "expected float"),
    ("kust.LaunchCandidate/1", "vinf_kms", 5.0, "vinf_kms", "expected a list"),
    ("kust.LaunchCandidate/1", "vinf_norm_kms", -1.0, "vinf_norm_kms", ">= 0.0"),
    ("kust.LaunchCandidate/1", "arrival_mjd", 58000.0, "arrival_mjd", "after launch_mjd"),
    ("kust.Branch/1", "dv_kms", [0.5, -1.0], "dv_kms[1]", ">= 0.0"),
    ("kust.Branch/1", "bodies", ["a", 1], "bodies[1]", "expected str"),
    ("kust.StageSummary/1", "n_kept", -3, "n_kept", ">= 0"),
    ("kust.StageSummary/1", "best", [{"a": 1}, 7], "best[1]", "map"),
    ("kust.ShootingStep/1", "residual_norm", -1.0, "residual_norm", ">= 0.0"),
    ("kust.ShootingStep/1", "iteration", 1.5, "iteration", "expected int"),
    ("kust.ShootingResult/1", "converged", 1, "converged", "expected bool"),
    ("kust.NodeStatus/1", "state", "sleeping", "state", "one of"),
    ("kust.WorkReply/1", "status", "maybe", "status", "one of"),
    ("kust.WorkReply/1", "retry_after_s", -1.0, "retry_after_s", ">= 0.0"),
    ("kust.WorkReply/1", "task.lease_s", -2.0, "task.lease_s", "kust.Task/1"),
    ("kust.WorkReply/1", "task._type", "kust.TaskResult/1", "task._type", "kust.Task/1"),
    ("kust.WorkReply/1", "task", "a task", "task", "expected kust.Task/1"),
    ("kust.Rejected/1", "payload_head", b"x" * 257, "payload_head", "<= 256"),
    ("kust.Rejected/1", "payload_head", "text", "payload_head", "expected bytes"),
    ("kust.RunConfig/1", "versions", {"kust": 1}, "versions", "str to str"),
    ("kust.RunConfig/1", "config", {"a": {"b": b"bin"}}, "config.a.b", "JSON value"),
    ("kust.TaskResult/1", "data", {1: "int key"}, "data", "str keys"),
    ("kust.RunFinished/1", "header.seq", -1, "header.seq", ">= 0"),
    ("kust.RunFinished/1", "header.run_id", "r 1", "header.run_id", "id without"),
    ("kust.RunFinished/1", "header", "h", "header", "expected kust.Header"),
    ("kust.LivelinessChange/1", "alive", "yes", "alive", "expected bool"),
]


@pytest.mark.parametrize("type_name,path,value,field,words", CASES, ids=[f"{c[0]}:{c[1]}" for c in CASES])
def test_bad_field_is_named(type_name, path, value, field, words):
    payload = mutate(type_name, path, value)
    with pytest.raises(m.MessageError) as err:
        m.decode(payload)
    assert err.value.type_name == type_name
    assert err.value.field == field
    assert words in err.value.problem
    assert type_name in str(err.value) and repr(field) in str(err.value)


@pytest.mark.parametrize("type_name,path", [("kust.Task/1", "task_id"), ("kust.Task/1", "params"),
                                             ("kust.TaskResult/1", "header"), ("kust.RunFinished/1", "header.sender"),
                                             ("kust.WorkReply/1", "task.worker_id"), ("kust.Task/1", "_type")])
def test_missing_field_is_named(type_name, path):
    payload = mutate(type_name, path, delete=True)
    with pytest.raises(m.MessageError) as err:
        m.decode(payload)
    if path == "_type":
        assert err.value.field == "_type" and "known type name" in err.value.problem
    else:
        assert (err.value.type_name, err.value.field) == (type_name, path)
        assert "missing" in err.value.problem


def test_missing_defaulted_field_takes_its_default():
    payload = mutate("kust.TaskFailure/1", "traceback", delete=True)
    assert m.decode(payload).traceback == ""


def test_unknown_fields_are_ignored():
    data = wire("kust.NodeStatus/1")
    data["added_in_a_later_version"] = [1, 2, 3]
    assert m.decode(pack(data)) == EX["kust.NodeStatus/1"]


@pytest.mark.parametrize("bad_type", ["kust.Task/2", "Task", 7, None])
def test_bad_type_name(bad_type):
    payload = mutate("kust.Task/1", "_type", bad_type)
    with pytest.raises(m.MessageError) as err:
        m.decode(payload)
    assert err.value.field == "_type" and "known type name" in err.value.problem


def test_expected_type_mismatch():
    with pytest.raises(m.MessageError) as err:
        m.decode(m.encode(EX["kust.Task/1"]), expected=m.TaskResult)
    assert err.value.type_name == "kust.TaskResult/1" and err.value.field == "_type"
    assert "kust.Task/1" in err.value.problem


@pytest.mark.parametrize("cut", [1, 10, -1, -7])
def test_truncated_msgpack(cut):
    payload = m.encode(EX["kust.TaskResult/1"])
    with pytest.raises(m.MessageError) as err:
        m.decode(payload[:cut])
    assert "valid msgpack" in err.value.problem
    if cut > 10 or cut < 0:  # the type name is at the front: still named
        assert err.value.type_name == "kust.TaskResult/1"
    with pytest.raises(m.MessageError) as err:
        m.decode(payload[:cut], expected=m.TaskResult)
    assert err.value.type_name == "kust.TaskResult/1"


@pytest.mark.parametrize("payload", [pack([1, 2]), pack("text"), pack(3), pack(None), b"\xc1", b""])
def test_not_a_map(payload):
    with pytest.raises(m.MessageError) as err:
        m.decode(payload, expected=m.Task)
    assert err.value.type_name == "kust.Task/1"
    assert "map" in err.value.problem or "msgpack" in err.value.problem


def test_trailing_bytes_and_bad_utf8():
    payload = m.encode(EX["kust.Task/1"])
    with pytest.raises(m.MessageError, match="trailing"):
        m.decode(payload + b"\x00")
    with pytest.raises(m.MessageError, match="valid msgpack"):
        m.decode(payload.replace(b"screen", b"scree\xff"))
    with pytest.raises(m.MessageError, match="payload bytes"):
        m.decode("a string")


def test_oversized_payload():
    seq = m.Sequencer("r1", "w")
    big = m.TaskResult(header=seq.header(), task_id="t", kind="k", attempt=1, worker_id="w", elapsed_s=1.0,
                       data={"blob": b"\x00" * (m.MAX_PAYLOAD + 10)})
    with pytest.raises(m.MessageError) as err:
        m.encode(big)
    assert err.value.type_name == "kust.TaskResult/1" and str(m.MAX_PAYLOAD) in err.value.problem
    payload = msgpack.packb(m.core._to_wire(big), use_bin_type=True)
    with pytest.raises(m.MessageError) as err:
        m.decode(payload)
    assert err.value.type_name == "kust.TaskResult/1" and "at most" in err.value.problem
    small = m.encode(EX["kust.TaskResult/1"])
    with pytest.raises(m.MessageError, match="at most 50 bytes"):
        m.decode(small, max_size=50)
    assert m.decode(small, max_size=len(small)) == EX["kust.TaskResult/1"]


def test_encode_refuses_non_messages():
    with pytest.raises(m.MessageError):
        m.encode({"_type": "kust.Task/1"})


# The generated fast decoders must accept exactly what the precise path accepts (they may only defer).
POOL = [None, True, False, 0, -1, 7, 2**63, 1.5, -2.5, 0.0, float("nan"), float("inf"), "", "x", "a/b", "task",
        "idle", [], [1.0, 2.0, 3.0], [1, 2, 3], [1.0, "a", 2.0], ["s", "t"], [{"a": 1}], {}, {"a": 1}, {"a": b"b"},
        {1: 2}, b"", b"x" * 300]


@pytest.mark.parametrize("type_name", sorted(EX))
def test_fast_decoder_agrees_with_the_precise_path(type_name):
    from messages.core import _compiled_of, _Fallback, _from_map_precise

    cls = type(EX[type_name])
    base = wire(type_name)
    variants = []
    for field in list(base) + ["header.run_id", "header.seq", "header.send_time_ns", "header.parent_id"]:
        for value in POOL:
            d = msgpack.unpackb(pack(base), raw=False, strict_map_key=False)
            if field.startswith("header."):
                d["header"][field.split(".", 1)[1]] = value
            else:
                d[field] = value
            variants.append(d)
        d = msgpack.unpackb(pack(base), raw=False, strict_map_key=False)
        if not field.startswith("header.") and field != "_type":
            del d[field]
            variants.append(d)
    n_fast = 0
    for d in variants:
        fast_error = False
        try:
            fast = _compiled_of(cls)(d)
        except _Fallback:
            fast = None
        except m.MessageError:  # a cross-field check: the precise path must refuse it too
            fast, fast_error = None, True
        try:
            precise = _from_map_precise(cls, d)
        except m.MessageError:
            precise = None
        if fast_error:
            assert precise is None, d
        if fast is not None:
            n_fast += 1
            assert precise is not None, d
            assert m.encode(fast) == m.encode(precise)
    assert n_fast > 0
