"""JSON Schema (draft 2020-12) of a message type, derived from its dataclass fields.

This is the schema recorded in MCAP (schema encoding ``"jsonschema"``) for the msgpack map of the type.
msgpack ``bin`` has no JSON counterpart: a bytes field is described as a base64 string
(``contentEncoding: base64``), as JSON tools render it.
"""

from __future__ import annotations

import json

from .core import Header, _fields_of, _Kind

DRAFT = "https://json-schema.org/draft/2020-12/schema"


def _ref(cls) -> str:
    return "#/$defs/" + cls.TYPE.split("/")[0].split(".")[-1]


def _numeric(meta: dict, out: dict) -> dict:
    for name, word in (("ge", "minimum"), ("gt", "exclusiveMinimum"), ("le", "maximum"), ("lt", "exclusiveMaximum")):
        if meta.get(name) is not None:
            out[word] = meta[name]
    return out


def _kind_schema(kind: _Kind, meta: dict, defs: dict) -> dict:
    tag = kind.tag
    if tag == "str":
        out = {"type": "string"}
        if meta.get("ident"):
            out["pattern"] = "^[^/*$?# ]+$"
    elif tag == "bool":
        out = {"type": "boolean"}
    elif tag == "int":
        out = _numeric(meta, {"type": "integer"})
    elif tag == "float":
        out = _numeric(meta, {"type": "number"})
        if not meta.get("finite", True):
            out["description"] = "may be NaN or infinite (msgpack float64)"
    elif tag == "bytes":
        out = {"type": "string", "contentEncoding": "base64", "description": "msgpack bin"}
    elif tag == "dict":
        out = {"type": "object"}
        if kind.item is not None:
            out["additionalProperties"] = {"type": "string"}
    elif tag == "list":
        item_meta = {k: meta.get(k) for k in ("ge", "gt", "le", "lt", "finite", "ident", "choices")}
        out = {"type": "array", "items": _kind_schema(kind.item, item_meta, defs)}
        if meta.get("length") is not None:
            out["minItems"] = out["maxItems"] = meta["length"]
        if meta.get("max_length") is not None:
            out["maxItems"] = meta["max_length"]
        return out
    elif tag == "literal":
        out = {"enum": list(kind.values)}
    elif tag == "optional":
        inner = _kind_schema(kind.item, meta, defs)
        return {"anyOf": [inner, {"type": "null"}]}
    elif tag == "message":
        _define(kind.cls, defs)
        return {"$ref": _ref(kind.cls)}
    else:  # pragma: no cover - _kind_of admits nothing else
        raise TypeError(tag)
    if tag in ("str", "bytes"):
        if meta.get("length") is not None:
            out["minLength"] = out["maxLength"] = meta["length"]
        if meta.get("max_length") is not None:
            out["maxLength"] = meta["max_length"]
    if meta.get("choices"):
        out["enum"] = list(meta["choices"])
    return out


def _object_schema(cls, defs: dict) -> dict:
    props, required = {}, []
    if cls is not Header:
        props["_type"] = {"const": cls.TYPE}
        required.append("_type")
    for f in _fields_of(cls):
        schema = _kind_schema(f.kind, f.meta, defs)
        if f.meta.get("doc"):
            schema = {**schema, "description": f.meta["doc"]} if "$ref" not in schema else {"allOf": [schema], "description": f.meta["doc"]}
        props[f.name] = schema
        if f.required:
            required.append(f.name)
    doc = (cls.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")
    out = {"type": "object", "title": cls.TYPE, "description": doc, "properties": props, "required": required}
    return out


def _define(cls, defs: dict) -> None:
    name = _ref(cls).rsplit("/", 1)[1]
    if name not in defs:
        defs[name] = {}  # placeholder against recursion
        defs[name] = _object_schema(cls, defs)


def json_schema(cls) -> dict:
    """The JSON Schema document of ``cls`` (a dict; deterministic for a given definition)."""
    defs: dict = {}
    top = _object_schema(cls, defs)
    doc = {"$schema": DRAFT, "$id": f"urn:kust:{cls.TYPE}"}
    doc.update(top)
    if defs:
        doc["$defs"] = {k: defs[k] for k in sorted(defs)}
    return doc


def schema_bytes(cls) -> bytes:
    """The schema as canonical JSON bytes (sorted keys, compact): what goes into an MCAP schema record."""
    return json.dumps(json_schema(cls), sort_keys=True, separators=(",", ":")).encode()
