"""JSON schemas: snapshots of every type, and agreement between the schema and decode-time validation.

Snapshots live in tests/messages/snapshots/<Name>_v<N>.json. After an intended change of a message
definition, regenerate them with ``KUST_UPDATE_SNAPSHOTS=1 pytest tests/messages/test_schema.py`` and
review the diff (a change that is not an added defaulted field needs a version bump).
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import msgpack
import pytest

import messages as m
from message_examples import examples

SNAPSHOTS = Path(__file__).parent / "snapshots"
UPDATE = os.environ.get("KUST_UPDATE_SNAPSHOTS") == "1"


def snapshot_path(cls) -> Path:
    name, version = cls.TYPE.split(".", 1)[1].split("/")
    return SNAPSHOTS / f"{name}_v{version}.json"


@pytest.mark.parametrize("cls", m.ALL_TYPES, ids=lambda c: c.TYPE)
def test_schema_snapshot(cls):
    text = json.dumps(cls.json_schema(), indent=2, sort_keys=True) + "\n"
    path = snapshot_path(cls)
    if UPDATE:
        SNAPSHOTS.mkdir(exist_ok=True)
        path.write_text(text)
    assert path.exists(), f"no snapshot {path.name}: run with KUST_UPDATE_SNAPSHOTS=1 and commit it"
    assert path.read_text() == text, f"schema of {cls.TYPE} changed: review, bump the version if breaking, regenerate"


def test_no_orphan_snapshots():
    expected = {snapshot_path(cls).name for cls in m.ALL_TYPES}
    assert {p.name for p in SNAPSHOTS.glob("*.json")} == expected


@pytest.mark.parametrize("cls", m.ALL_TYPES, ids=lambda c: c.TYPE)
def test_schema_describes_the_dataclass(cls):
    import dataclasses
    schema = cls.json_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["title"] == cls.TYPE
    names = [f.name for f in dataclasses.fields(cls)]
    assert list(schema["properties"]) == ["_type"] + names
    required = [f.name for f in dataclasses.fields(cls)
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    assert schema["required"] == ["_type"] + required
    assert m.schema_bytes(cls) == json.dumps(schema, sort_keys=True, separators=(",", ":")).encode()


# A small validator for the subset of JSON Schema the generator emits: enough to check that what decode
# accepts conforms to the recorded schema and that out-of-range values violate it too.

def conforms(value, schema, root) -> bool:
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        return conforms(value, root["$defs"][name], root)
    if "allOf" in schema and not all(conforms(value, s, root) for s in schema["allOf"]):
        return False
    if "anyOf" in schema and not any(conforms(value, s, root) for s in schema["anyOf"]):
        return False
    if "const" in schema and value != schema["const"]:
        return False
    if "enum" in schema and value not in schema["enum"]:
        return False
    t = schema.get("type")
    checks = {"string": lambda v: isinstance(v, (str, bytes)) if schema.get("contentEncoding") else isinstance(v, str),
              "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
              "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
              "boolean": lambda v: isinstance(v, bool), "object": lambda v: isinstance(v, dict),
              "array": lambda v: isinstance(v, list), "null": lambda v: v is None}
    if t is not None and not checks[t](value):
        return False
    if t in ("integer", "number") and not (isinstance(value, float) and math.isnan(value)):
        if "minimum" in schema and value < schema["minimum"]:
            return False
        if "exclusiveMinimum" in schema and value <= schema["exclusiveMinimum"]:
            return False
    if t == "string" and isinstance(value, str):
        if "pattern" in schema and not re.search(schema["pattern"], value):
            return False
    if t == "string" and "maxLength" in schema and len(value) > schema["maxLength"]:
        return False
    if t == "array":
        if "minItems" in schema and len(value) < schema["minItems"]:
            return False
        if "maxItems" in schema and len(value) > schema["maxItems"]:
            return False
        if "items" in schema and not all(conforms(v, schema["items"], root) for v in value):
            return False
    if t == "object":
        for name in schema.get("required", []):
            if name not in value:
                return False
        add = schema.get("additionalProperties")
        for k, v in value.items():
            if k in schema.get("properties", {}):
                if not conforms(v, schema["properties"][k], root):
                    return False
            elif isinstance(add, dict) and not conforms(v, add, root):
                return False
    return True


@pytest.mark.parametrize("type_name", sorted(examples()))
def test_examples_conform_to_their_schema(type_name):
    msg = examples()[type_name]
    schema = type(msg).json_schema()
    wire = msgpack.unpackb(m.encode(msg), raw=False)
    assert conforms(wire, schema, schema)


@pytest.mark.parametrize("type_name,field,value", [
    ("kust.Task/1", "stage", -1), ("kust.Task/1", "lease_s", 0.0), ("kust.Task/1", "worker_id", "a/b"),
    ("kust.LaunchCandidate/1", "vinf_kms", [1.0, 2.0]), ("kust.NodeStatus/1", "state", "asleep"),
    ("kust.Rejected/1", "payload_head", b"x" * 300), ("kust.WorkReply/1", "status", "maybe"),
    ("kust.Branch/1", "dv_kms", [-1.0]), ("kust.RunConfig/1", "versions", {"a": 1}),
])
def test_schema_and_decode_reject_the_same_values(type_name, field, value):
    msg = examples()[type_name]
    schema = type(msg).json_schema()
    wire = msgpack.unpackb(m.encode(msg), raw=False)
    wire[field] = value
    assert not conforms(wire, schema, schema)
    with pytest.raises(m.MessageError) as err:
        m.decode(msgpack.packb(wire, use_bin_type=True))
    assert err.value.field.split("[")[0] == field
