"""Every message type survives encode -> decode unchanged, and travels on its own key."""

from __future__ import annotations

import math
import subprocess
import sys
import threading

import msgpack
import pytest

import messages as m
from message_examples import RUN, examples

EXAMPLES = examples()


def test_every_type_has_an_example_and_is_registered():
    assert set(EXAMPLES) == {cls.TYPE for cls in m.ALL_TYPES} == set(m.REGISTRY)


@pytest.mark.parametrize("type_name", sorted(EXAMPLES))
def test_round_trip(type_name):
    msg = EXAMPLES[type_name]
    payload = m.encode(msg)
    back = m.decode(payload)
    assert back == msg
    assert type(back) is type(msg)
    assert m.decode(payload, expected=type(msg)) == msg
    assert m.encode(back) == payload  # byte-stable
    wire = msgpack.unpackb(payload, raw=False)
    assert wire["_type"] == type_name
    assert next(iter(wire)) == "_type"  # first key: lets a broken payload still name its type


@pytest.mark.parametrize("type_name", sorted(EXAMPLES))
def test_key_round_trip(type_name):
    msg = EXAMPLES[type_name]
    cls = type(msg)
    if cls.TOPIC is None:
        with pytest.raises(m.MessageError, match="no key of its own"):
            m.key_for(msg)
        return
    k = m.key_for(msg)
    assert k.startswith(f"kust/{RUN}/")
    assert m.type_for_key(k) is cls
    parsed_cls, run_id, detail = m.parse_key(k)
    assert (parsed_cls, run_id) == (cls, RUN)
    assert m.key(cls, RUN, **detail) == k
    m.check_key(k, msg)


def test_body_and_from_body():
    cand = EXAMPLES["kust.LaunchCandidate/1"]
    body = cand.fields_map()
    assert m.body_of(cand) == body
    assert body == {"body": "2006QV89", "launch_mjd": 58676.0, "arrival_mjd": 58711.0,
                    "vinf_kms": [1.0, -2.0, 0.5], "vinf_norm_kms": 2.29128784747792}
    assert m.LaunchCandidate.from_body(cand.header, body) == cand
    with pytest.raises(m.MessageError) as err:
        m.LaunchCandidate.from_body(cand.header, {**body, "vinf_kms": [1.0, 2.0]})
    assert err.value.field == "vinf_kms"


def test_nan_and_inf_survive_where_allowed():
    step = EXAMPLES["kust.ShootingStep/1"]
    seq = m.Sequencer(RUN, "shooter-1")
    diverged = m.ShootingStep(header=seq.header(), task_id="t", phase="newton", parameter=1.0, iteration=9,
                              residual_norm=float("nan"), residual_max=float("inf"), step_length=0.0,
                              unknowns=[float("nan")])
    back = m.decode(m.encode(diverged))
    assert math.isnan(back.residual_norm) and back.residual_max == float("inf") and math.isnan(back.unknowns[0])
    assert step.unknowns[-1] == float("inf")


def test_construction_validates_and_normalises():
    seq = m.Sequencer(RUN, "c")
    cand = m.LaunchCandidate(header=seq.header(), body="X", launch_mjd=58000, arrival_mjd=58020,
                             vinf_kms=[1, 2, 3], vinf_norm_kms=3.7416573867739413)
    assert cand.vinf_kms == (1.0, 2.0, 3.0) and isinstance(cand.vinf_kms, tuple) and type(cand.launch_mjd) is float
    rc = m.RunConfig(header=seq.header(), profile="p", config={"grid": (1, 2)}, versions={})
    assert rc.config == {"grid": [1, 2]}
    with pytest.raises(m.MessageError) as err:
        m.RunConfig(header=seq.header(), profile="p", config={"raw": b"x"}, versions={})
    assert err.value.type_name == "kust.RunConfig/1" and err.value.field == "config.raw"
    with pytest.raises(m.MessageError) as err:
        m.WorkReply(header=seq.header(), status="task")
    assert err.value.field == "task"


def test_sequencer_is_monotonic_across_threads():
    seq = m.Sequencer(RUN, "w1")
    got: list = []

    def take():
        got.extend(seq.header().seq for _ in range(2000))

    threads = [threading.Thread(target=take) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(got) == list(range(8000))
    h = seq.header(parent_id="c:1")
    assert h.id == "w1:8000" and h.parent_id == "c:1" and h.send_time_ns > 0
    with pytest.raises(m.MessageError):
        m.Sequencer("bad/run", "w1")


def test_messages_imports_neither_kust_nor_zenoh():
    code = "import sys, messages; bad = [n for n in ('kust', 'zenoh', 'mcap', 'nodes') if n in sys.modules]; print(bad); sys.exit(1 if bad else 0)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
