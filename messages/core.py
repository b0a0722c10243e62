"""The machinery behind every message type: one frozen dataclass gives codec, validation, schema and key.

A message type is a frozen dataclass deriving from :class:`Message`, with two class attributes:

- ``TYPE``: the versioned type name, e.g. ``"kust.TaskResult/1"`` (a breaking change bumps the number),
- ``TOPIC``: the key suffix pattern after ``kust/<run_id>/``, e.g. ``"results/{worker_id}"``; each
  ``{name}`` is one key chunk filled from ``key(cls, run_id, name=...)``. ``None`` means the type travels
  only as a query reply (:class:`messages.types.WorkReply`) and has no key of its own.

Its first field is ``header: Header``. Field constraints (ranges, choices, lengths) are declared with
:func:`spec` in the dataclass and are the single source for construction-time validation, decode-time
validation and the JSON schema. Messages evolve by adding fields with defaults.

Wire format: a msgpack map ``{"_type": TYPE, "header": {...}, <field>: <value>, ...}``; lists travel as
msgpack arrays (held as tuples in the dataclass), ``bytes`` as msgpack bin, a nested message as its own
map (with ``_type``). Unknown keys in a map are ignored on decode (a newer sender may have added a
defaulted field); missing required fields, wrong types and out-of-range values are errors.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import threading
import time
import types
import typing
from typing import Any, ClassVar, Literal, Optional, Union

import msgpack

MAX_PAYLOAD = 4 * 1024 * 1024
"""Largest payload (bytes) that :func:`encode` produces and :func:`decode` accepts by default."""

KEY_PREFIX = "kust"
_ID_FORBIDDEN = set("/*$?# ")
_INT_MIN, _INT_MAX = -(2**63), 2**64 - 1
_MAX_DEPTH = 32


class MessageError(ValueError):
    """A message that cannot be encoded or decoded; the text names the type and the field.

    ``type_name`` is the message type (or ``"?"`` when unknown), ``field`` the dotted field path
    (or ``""`` for the payload as a whole).
    """

    def __init__(self, type_name: str, field: str, problem: str):
        self.type_name = type_name
        self.field = field
        self.problem = problem
        where = f"{type_name}: field {field!r}" if field else f"{type_name}"
        super().__init__(f"{where}: {problem}")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _kind(value: Any) -> str:
    return type(value).__name__


def spec(default: Any = dataclasses.MISSING, *, ge=None, gt=None, le=None, lt=None, choices=None,
         length=None, max_length=None, finite=True, ident=False, json_only=False, doc: str = ""):
    """A dataclass field with constraints used by validation and the JSON schema.

    ge/gt/le/lt: numeric bounds (for lists of numbers: every element); choices: allowed values;
    length/max_length: exact/maximum length of a list, str or bytes; finite: floats must be finite
    (NaN and inf rejected); ident: the string is an id that may appear in a key (one key chunk);
    json_only: a dict field must hold JSON values only (no bytes); doc: the schema description.
    """
    meta = {"ge": ge, "gt": gt, "le": le, "lt": lt, "choices": tuple(choices) if choices else None,
            "length": length, "max_length": max_length, "finite": finite, "ident": ident,
            "json_only": json_only, "doc": doc}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (dict, list)):
        factory = (lambda d=default: type(d)(d))
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def is_ident(text: Any) -> bool:
    """True if ``text`` can be used as one key chunk (run, node and task ids)."""
    return isinstance(text, str) and bool(text) and not (_ID_FORBIDDEN & set(text))


# ----------------------------------------------------------------------------------------------------
# Field descriptions: a small tree built once per class from the type hints.

@dataclasses.dataclass(frozen=True)
class _Kind:
    tag: str  # "str" "int" "float" "bool" "bytes" "dict" "list" "message" "optional" "literal"
    item: Optional["_Kind"] = None
    cls: Optional[type] = None
    values: tuple = ()


def _kind_of(hint) -> _Kind:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is str:
        return _Kind("str")
    if hint is bool:
        return _Kind("bool")
    if hint is int:
        return _Kind("int")
    if hint is float:
        return _Kind("float")
    if hint is bytes:
        return _Kind("bytes")
    if hint is dict or origin is dict:
        if args and args[1] is str:
            return _Kind("dict", item=_Kind("str"))
        return _Kind("dict")
    if origin in (tuple, list):
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            raise TypeError(f"message fields use tuple[X, ...] for lists, got {hint}")
        return _Kind("list", item=_kind_of(args[0]))
    if origin is Literal:
        return _Kind("literal", values=tuple(args))
    if origin in (Union, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1 and len(args) == 2:
            return _Kind("optional", item=_kind_of(rest[0]))
    if isinstance(hint, type) and (issubclass(hint, Message) or hint is Header):
        return _Kind("message", cls=hint)
    raise TypeError(f"unsupported message field type {hint!r}")


@dataclasses.dataclass(frozen=True)
class _Field:
    name: str
    kind: _Kind
    required: bool
    meta: dict
    default: Any = None
    factory: Any = None


def _fields_of(cls) -> tuple:
    cached = cls.__dict__.get("_kust_fields")
    if cached is not None:
        return cached
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        meta = dict(f.metadata) if f.metadata else {}
        factory = None if f.default_factory is dataclasses.MISSING else f.default_factory
        default = None if f.default is dataclasses.MISSING else f.default
        out.append(_Field(f.name, _kind_of(hints[f.name]), required, meta, default, factory))
    out = tuple(out)
    setattr(cls, "_kust_fields", out)
    return out


# ----------------------------------------------------------------------------------------------------
# Validation (used at construction; decode constructs, so the same code checks the wire).

def _check_json_value(tname: str, path: str, value: Any, json_only: bool, depth: int = 0):
    """Validate and normalise a free-form value (dict fields): tuples become lists."""
    if depth > _MAX_DEPTH:
        raise MessageError(tname, path, f"expected nesting depth <= {_MAX_DEPTH}")
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        if not _INT_MIN <= value <= _INT_MAX:
            raise MessageError(tname, path, f"expected an integer that fits 64 bits, got {_short(value)}")
        return value
    if isinstance(value, float):
        return value
    if isinstance(value, bytes) and not json_only:
        return value
    if isinstance(value, (list, tuple)):
        return [_check_json_value(tname, f"{path}[{i}]", v, json_only, depth + 1) for i, v in enumerate(value)]
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise MessageError(tname, path, f"expected str keys, got key {_short(k)} ({_kind(k)})")
            out[k] = _check_json_value(tname, f"{path}.{k}", v, json_only, depth + 1)
        return out
    what = "a JSON value" if json_only else "a JSON value or bytes"
    # numpy scalars and the like: say so plainly.
    raise MessageError(tname, path, f"expected {what}, got {_kind(value)} {_short(value)}")


def _check_bounds(tname: str, path: str, value, meta: dict):
    ge, gt, le, lt = meta.get("ge"), meta.get("gt"), meta.get("le"), meta.get("lt")
    if ge is not None and not value >= ge:
        raise MessageError(tname, path, f"expected a value >= {ge}, got {_short(value)}")
    if gt is not None and not value > gt:
        raise MessageError(tname, path, f"expected a value > {gt}, got {_short(value)}")
    if le is not None and not value <= le:
        raise MessageError(tname, path, f"expected a value <= {le}, got {_short(value)}")
    if lt is not None and not value < lt:
        raise MessageError(tname, path, f"expected a value < {lt}, got {_short(value)}")


def _check_value(tname: str, path: str, kind: _Kind, value: Any, meta: dict):
    tag = kind.tag
    if tag == "str":
        if not isinstance(value, str):
            raise MessageError(tname, path, f"expected str, got {_kind(value)} {_short(value)}")
        if meta.get("ident") and not is_ident(value):
            raise MessageError(tname, path, f"expected a non-empty id without '/', '*', '$', '?', '#' or spaces, got {_short(value)}")
    elif tag == "bool":
        if not isinstance(value, bool):
            raise MessageError(tname, path, f"expected bool, got {_kind(value)} {_short(value)}")
    elif tag == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageError(tname, path, f"expected int, got {_kind(value)} {_short(value)}")
        if not _INT_MIN <= value <= _INT_MAX:
            raise MessageError(tname, path, f"expected an integer that fits 64 bits, got {_short(value)}")
        _check_bounds(tname, path, value, meta)
    elif tag == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise MessageError(tname, path, f"expected float, got {_kind(value)} {_short(value)}")
        value = float(value)
        if meta.get("finite", True) and not math.isfinite(value):
            raise MessageError(tname, path, f"expected a finite float, got {value!r}")
        if not math.isnan(value):
            _check_bounds(tname, path, value, meta)
    elif tag == "bytes":
        if isinstance(value, (bytearray, memoryview)):
            value = bytes(value)
        if not isinstance(value, bytes):
            raise MessageError(tname, path, f"expected bytes, got {_kind(value)} {_short(value)}")
    elif tag == "dict":
        if not isinstance(value, dict):
            raise MessageError(tname, path, f"expected a map (dict), got {_kind(value)} {_short(value)}")
        if kind.item is not None:
            for k, v in value.items():
                if not isinstance(k, str) or not isinstance(v, str):
                    raise MessageError(tname, path, f"expected a map of str to str, got entry {_short(k)}: {_short(v)}")
            value = dict(value)
        else:
            value = _check_json_value(tname, path, value, meta.get("json_only", False))
    elif tag == "list":
        if not isinstance(value, (list, tuple)):
            raise MessageError(tname, path, f"expected a list, got {_kind(value)} {_short(value)}")
        item_meta = {k: meta.get(k) for k in ("ge", "gt", "le", "lt", "finite", "ident", "choices", "json_only")}
        value = tuple(_check_value(tname, f"{path}[{i}]", kind.item, v, item_meta) for i, v in enumerate(value))
    elif tag == "literal":
        if value not in kind.values or type(value) is not type(kind.values[0]):
            raise MessageError(tname, path, f"expected one of {list(kind.values)}, got {_short(value)}")
    elif tag == "optional":
        if value is not None:
            value = _check_value(tname, path, kind.item, value, meta)
    elif tag == "message":
        if isinstance(value, dict):
            try:
                value = _from_map(kind.cls, value)
            except MessageError as exc:
                inner = "" if kind.cls is Header else f" (in {exc.type_name})"
                field = f"{path}.{exc.field}" if exc.field else path
                raise MessageError(tname, field, exc.problem + inner) from None
        elif not isinstance(value, kind.cls):
            raise MessageError(tname, path, f"expected {_type_name(kind.cls)}, got {_kind(value)} {_short(value)}")
    if tag in ("str", "bytes", "list"):
        length, max_length = meta.get("length"), meta.get("max_length")
        if length is not None and len(value) != length:
            raise MessageError(tname, path, f"expected length {length}, got length {len(value)}")
        if max_length is not None and len(value) > max_length:
            raise MessageError(tname, path, f"expected length <= {max_length}, got length {len(value)}")
    choices = meta.get("choices")
    if choices and tag in ("str", "int", "float") and value not in choices:
        raise MessageError(tname, path, f"expected one of {list(choices)}, got {_short(value)}")
    return value


def _type_name(cls) -> str:
    return getattr(cls, "TYPE", cls.__name__)


class _Fallback(Exception):
    """Raised by a fast checker: take the precise (slow) path, which coerces or names the error."""


def _fast_json(value, depth=0, allow_bytes=True):
    t = type(value)
    if t is str or t is float or t is bool or value is None or (t is bytes and allow_bytes):
        return
    if t is int:
        if not _INT_MIN <= value <= _INT_MAX:
            raise _Fallback
        return
    if depth > _MAX_DEPTH:
        raise _Fallback
    if t is list:
        for v in value:
            _fast_json(v, depth + 1, allow_bytes)
        return
    if t is dict:
        for k, v in value.items():
            if type(k) is not str:
                raise _Fallback
            _fast_json(v, depth + 1, allow_bytes)
        return
    raise _Fallback


def _fast_checker(kind: _Kind, meta: dict):
    """A quick checker for the common case (returns the value unchanged or raises _Fallback), or None."""
    tag = kind.tag
    ge, gt, le, lt = meta.get("ge"), meta.get("gt"), meta.get("le"), meta.get("lt")
    bounded = any(b is not None for b in (ge, gt, le, lt))
    length, max_length = meta.get("length"), meta.get("max_length")
    if meta.get("choices") or (length is not None and tag != "list") or (max_length is not None and tag != "list"):
        return None
    if tag == "str":
        if meta.get("ident"):
            def check(v):
                if type(v) is not str or not v or not _ID_FORBIDDEN.isdisjoint(v):
                    raise _Fallback
                return v
        else:
            def check(v):
                if type(v) is not str:
                    raise _Fallback
                return v
        return check
    if tag == "bool":
        def check(v):
            if type(v) is not bool:
                raise _Fallback
            return v
        return check
    if tag in ("int", "float"):
        want = int if tag == "int" else float
        finite = tag == "float" and meta.get("finite", True)
        lo = ge if ge is not None else gt
        strict_lo = ge is None and gt is not None
        hi = le if le is not None else lt
        strict_hi = le is None and lt is not None

        def check(v):
            if type(v) is not want:
                raise _Fallback
            if want is int and not _INT_MIN <= v <= _INT_MAX:
                raise _Fallback
            if finite and not math.isfinite(v):
                raise _Fallback
            if bounded and v == v:
                if lo is not None and (v <= lo if strict_lo else v < lo):
                    raise _Fallback
                if hi is not None and (v >= hi if strict_hi else v > hi):
                    raise _Fallback
            return v
        return check
    if tag == "dict":
        if kind.item is not None:  # dict[str, str]
            def check(v):
                if type(v) is not dict:
                    raise _Fallback
                for k, x in v.items():
                    if type(k) is not str or type(x) is not str:
                        raise _Fallback
                return v
            return check
        allow_bytes = not meta.get("json_only")

        def check(v):
            if type(v) is not dict:
                raise _Fallback
            _fast_json(v, 0, allow_bytes)
            return v
        return check
    if tag == "list":
        item_meta = {k: meta.get(k) for k in ("ge", "gt", "le", "lt", "finite", "ident")}
        item_tag = kind.item.tag
        if item_tag in ("float", "str") and not (item_tag == "str" and meta.get("ident")):
            # whole-list checks at C speed (map/set/min/max); anything unusual takes the precise path
            want = float if item_tag == "float" else str
            finite = item_tag == "float" and meta.get("finite", True)
            if bounded and not finite:
                want = None  # NaN defeats min/max: check item by item
            if want is not None:
                def check(v):
                    if type(v) is list:
                        v = tuple(v)
                    elif type(v) is not tuple:
                        raise _Fallback
                    if (length is not None and len(v) != length) or (max_length is not None and len(v) > max_length):
                        raise _Fallback
                    if not v:
                        return v
                    types_ = set(map(type, v))
                    if len(types_) != 1 or want not in types_:
                        raise _Fallback
                    if finite and not all(map(math.isfinite, v)):
                        raise _Fallback
                    if bounded:
                        lo, hi = min(v), max(v)
                        if (ge is not None and lo < ge) or (gt is not None and lo <= gt) or \
                                (le is not None and hi > le) or (lt is not None and hi >= lt):
                            raise _Fallback
                    return v
                return check
        item = _fast_checker(kind.item, item_meta)
        if item is None:
            return None

        def check(v):
            if type(v) is list:
                v = tuple(v)
            elif type(v) is not tuple:
                raise _Fallback
            if (length is not None and len(v) != length) or (max_length is not None and len(v) > max_length):
                raise _Fallback
            for x in v:
                item(x)
            return v
        return check
    if tag == "literal":
        values = kind.values

        def check(v):
            if type(v) is not str or v not in values:
                raise _Fallback
            return v
        return check if all(type(x) is str for x in values) else None
    if tag == "message":
        cls = kind.cls

        def check(v):
            if type(v) is dict:
                try:
                    return _from_map(cls, v)
                except MessageError:
                    raise _Fallback from None
            if type(v) is not cls:
                raise _Fallback
            return v
        return check
    return None


def _checkers_of(cls) -> tuple:
    cached = cls.__dict__.get("_kust_checkers")
    if cached is not None:
        return cached
    out = tuple((f.name, _fast_checker(f.kind, f.meta), f) for f in _fields_of(cls))
    setattr(cls, "_kust_checkers", out)
    return out


def _validate(obj) -> None:
    cls = type(obj)
    values = obj.__dict__
    for name, fast, f in _checkers_of(cls):
        value = values[name]
        if fast is not None:
            try:
                checked = fast(value)
                if checked is not value:
                    object.__setattr__(obj, name, checked)
                continue
            except _Fallback:
                pass
        checked = _check_value(_type_name(cls), name, f.kind, value, f.meta)
        if checked is not value:
            object.__setattr__(obj, name, checked)
    obj._check()


class _Validated:
    def __post_init__(self):
        _validate(self)

    def _check(self) -> None:
        """Cross-field checks (override); raise MessageError(self.TYPE, field, problem)."""


# ----------------------------------------------------------------------------------------------------
# Header and Message.

@dataclasses.dataclass(frozen=True)
class Header(_Validated):
    """Who sent a message, when, and what caused it.

    ``run_id``/``sender`` are ids (one key chunk); ``seq`` is the sender's monotonic sequence number;
    ``send_time_ns`` is the sender's wall clock (ns since the Unix epoch); ``parent_id`` is the id
    (``"<sender>:<seq>"``) of the message this one answers or derives from, or "".
    """

    TYPE: ClassVar[str] = "kust.Header"

    run_id: str = spec(ident=True, doc="run id")
    seq: int = spec(ge=0, doc="sender's sequence number")
    sender: str = spec(ident=True, doc="node id of the sender")
    send_time_ns: int = spec(ge=0, doc="send time, ns since the Unix epoch")
    parent_id: str = spec("", doc="id of the message this one derives from, or empty")

    @property
    def id(self) -> str:
        return f"{self.sender}:{self.seq}"


@dataclasses.dataclass(frozen=True)
class Message(_Validated):
    """Base of every message type (see the module docstring)."""

    TYPE: ClassVar[str] = ""
    TOPIC: ClassVar[Optional[str]] = None

    header: Header

    @property
    def id(self) -> str:
        """The message id, ``"<sender>:<seq>"``."""
        return self.header.id

    def fields_map(self) -> dict:
        """The fields other than the header, as a plain map (lists as lists, nested messages as maps).

        E.g. the LaunchCandidate maps inside a stage-one TaskResult's data. Inverse: :meth:`from_body`.
        """
        return body_of(self)

    @classmethod
    def from_body(cls, header: Header, body: dict):
        """Build (and validate) a message from a header and a map of its other fields."""
        data = dict(body)
        data["header"] = header
        return _from_map(cls, data, with_type=False)

    @classmethod
    def json_schema(cls) -> dict:
        """The JSON Schema (draft 2020-12) of this type's msgpack map."""
        from .schema import json_schema
        return json_schema(cls)


def body_of(msg: Message) -> dict:
    """The fields of a message other than the header, as a plain map (see Message.fields_map)."""
    return {f.name: _to_wire(getattr(msg, f.name)) for f in _fields_of(type(msg)) if f.name != "header"}


def _to_wire(value):
    if isinstance(value, (Message, Header)):
        out = {"_type": value.TYPE} if isinstance(value, Message) else {}
        for f in _fields_of(type(value)):
            out[f.name] = _to_wire(getattr(value, f.name))
        return out
    if isinstance(value, tuple):
        return [_to_wire(v) for v in value]
    return value


_MISSING = object()


def _plan_of(cls) -> tuple:
    """What _from_map needs, computed once per class."""
    plan = cls.__dict__.get("_kust_plan")
    if plan is None:
        rows = tuple((name, fast, f.required, f.default, f.factory, f) for name, fast, f in _checkers_of(cls))
        has_check = getattr(cls, "_check") is not _Validated._check
        plan = (_type_name(cls), issubclass(cls, Message), getattr(cls, "TYPE", ""), rows, has_check)
        setattr(cls, "_kust_plan", plan)
    return plan


def _compiled_of(cls):
    """A generated function map -> message for the common case (raises _Fallback on anything unusual).

    It performs exactly the checks of the fast checkers, inlined (no per-field calls for scalars), and is
    always backed by :func:`_from_map`, which re-does a payload it refuses and names the problem.
    """
    fn = cls.__dict__.get("_kust_compiled")
    if fn is not None:
        return fn
    tname, is_message, type_name, rows, has_check = _plan_of(cls)
    ns = {"F": _Fallback, "MISSING": _MISSING, "FORB": _ID_FORBIDDEN, "IMIN": _INT_MIN, "IMAX": _INT_MAX,
          "isfinite": math.isfinite, "new": object.__new__, "CLS": cls}
    lines = ["def compiled(data):", "    if type(data) is not dict:", "        raise F", "    get = data.get"]
    if is_message:
        ns["TYPE"] = type_name
        lines += ["    if get('_type') != TYPE:", "        raise F"]
    lines.append("    out = {}")
    for i, (name, fast, required, default, factory, f) in enumerate(rows):
        kind, meta = f.kind, f.meta
        lines.append(f"    v = get({name!r}, MISSING)")
        lines.append("    if v is MISSING:")
        if required:
            lines.append("        raise F")
        elif factory is not None:
            ns[f"FACT{i}"] = factory
            lines.append(f"        v = FACT{i}()")
        else:
            ns[f"DEF{i}"] = default
            lines.append(f"        v = DEF{i}")
        lines.append("    else:")
        body = _inline_check(kind, meta, fast, i, ns)
        lines += ["        " + b for b in body] if body else ["        pass"]
        lines.append(f"    out[{name!r}] = v")
    lines += ["    obj = new(CLS)", "    obj.__dict__.update(out)"]
    if has_check:
        lines.append("    obj._check()")
    lines.append("    return obj")
    exec("\n".join(lines), ns)  # noqa: S102 - source built above from the class's own field table
    fn = ns["compiled"]
    setattr(cls, "_kust_compiled", fn)
    return fn


def _inline_check(kind: _Kind, meta: dict, fast, i: int, ns: dict) -> list:
    """Source lines checking ``v`` (may rebind it); raise F when the precise path must decide."""
    tag = kind.tag
    ge, gt, le, lt = meta.get("ge"), meta.get("gt"), meta.get("le"), meta.get("lt")
    out = []
    simple = not meta.get("choices") and meta.get("length") is None and meta.get("max_length") is None
    if tag == "str" and simple:
        if meta.get("ident"):
            return ["if type(v) is not str or not v or not FORB.isdisjoint(v):", "    raise F"]
        return ["if type(v) is not str:", "    raise F"]
    if tag == "bool":
        return ["if type(v) is not bool:", "    raise F"]
    if tag in ("int", "float") and simple:
        want = tag
        out = [f"if type(v) is not {want}:", "    raise F"]
        if tag == "int":
            out += ["if v < IMIN or v > IMAX:", "    raise F"]
        finite = tag == "float" and meta.get("finite", True)
        if finite:
            out += ["if not isfinite(v):", "    raise F"]
        conds = []
        for bound, op in ((ge, "<"), (gt, "<="), (le, ">"), (lt, ">=")):
            if bound is not None:
                ns[f"B{i}_{len(conds)}"] = bound
                conds.append(f"v {op} B{i}_{len(conds)}")
        if conds:
            test = " or ".join(conds)
            out += [f"if {test}:" if finite or tag == "int" else f"if v == v and ({test}):", "    raise F"]
        return out
    if tag == "literal" and all(type(x) is str for x in kind.values):
        ns[f"VALS{i}"] = frozenset(kind.values)
        return [f"if type(v) is not str or v not in VALS{i}:", "    raise F"]
    if tag == "optional":
        inner = _inline_check(kind.item, meta, _fast_checker(kind.item, meta), i, ns)
        return ["if v is not None:"] + ["    " + line for line in inner]
    if tag == "message":
        ns[f"SUB{i}"] = _compiled_of(kind.cls)
        ns[f"SUBCLS{i}"] = kind.cls
        return ["if type(v) is dict:", f"    v = SUB{i}(v)", f"elif type(v) is not SUBCLS{i}:", "    raise F"]
    if fast is not None:
        ns[f"FAST{i}"] = fast
        return [f"v = FAST{i}(v)"]
    return ["raise F"]


def _from_map(cls, data: dict, with_type: bool = True):
    if with_type:
        try:
            return _compiled_of(cls)(data)
        except _Fallback:
            pass
    return _from_map_precise(cls, data, with_type)


def _from_map_precise(cls, data: dict, with_type: bool = True):
    tname, is_message, type_name, rows, has_check = _plan_of(cls)
    if type(data) is not dict:
        raise MessageError(tname, "", f"expected a map, got {_kind(data)}")
    if with_type and is_message:
        got = data.get("_type")
        if got != type_name:
            raise MessageError(tname, "_type", f"expected {type_name!r}, got {_short(got)}")
    # Same checks as construction (__post_init__), without the cost of the frozen dataclass __init__.
    values = {}
    get = data.get
    for name, fast, required, default, factory, f in rows:
        value = get(name, _MISSING)
        if value is _MISSING:
            if required:
                raise MessageError(tname, name, "required field is missing")
            values[name] = factory() if factory is not None else default
            continue
        if fast is not None:
            try:
                values[name] = fast(value)
                continue
            except _Fallback:
                pass
        values[name] = _check_value(tname, name, f.kind, value, f.meta)
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    if has_check:
        obj._check()
    return obj


# ----------------------------------------------------------------------------------------------------
# Registry, keys.

REGISTRY: dict = {}
"""TYPE name -> message class."""

_TOPIC_PATTERNS: list = []  # (compiled regex of the suffix, cls, detail names)


def _compile_topic(topic: str):
    names = re.findall(r"\{(\w+)\}", topic)
    pattern = "^" + re.sub(r"\\\{(\w+)\\\}", r"(?P<\1>[^/]+)", re.escape(topic)) + "$"
    return re.compile(pattern), tuple(names)


def register(cls):
    """Class decorator: validate a message type's definition and add it to REGISTRY and the key table."""
    if not dataclasses.is_dataclass(cls) or not cls.__dataclass_params__.frozen:
        raise TypeError(f"{cls.__name__}: expected a frozen dataclass")
    if not re.fullmatch(r"kust\.[A-Za-z]\w*/\d+", cls.TYPE or ""):
        raise TypeError(f"{cls.__name__}: TYPE must look like 'kust.Name/1', got {cls.TYPE!r}")
    if cls.TYPE in REGISTRY:
        raise TypeError(f"{cls.__name__}: TYPE {cls.TYPE!r} already registered")
    fields = _fields_of(cls)
    if fields[0].name != "header" or fields[0].kind.cls is not Header:
        raise TypeError(f"{cls.__name__}: the first field must be header: Header")
    reserved = {name for name in dir(Message) if not name.startswith("__")} | {"_type"}
    clash = [f.name for f in fields[1:] if f.name in reserved]
    if clash:
        raise TypeError(f"{cls.__name__}: field name(s) {clash} clash with Message attributes")
    if cls.TOPIC is not None:
        regex, names = _compile_topic(cls.TOPIC)
        known = {f.name for f in fields}
        for name in names:
            if name not in known:
                raise TypeError(f"{cls.__name__}: TOPIC {cls.TOPIC!r} names {name!r}, which is not a field")
        for other_regex, other, _ in _TOPIC_PATTERNS:
            sample = re.sub(r"\{\w+\}", "x", cls.TOPIC)
            other_sample = re.sub(r"\{\w+\}", "x", other.TOPIC)
            if other_regex.match(sample) or regex.match(other_sample):
                raise TypeError(f"{cls.__name__}: TOPIC {cls.TOPIC!r} overlaps {other.__name__}'s {other.TOPIC!r}")
        _TOPIC_PATTERNS.append((regex, cls, names))
    REGISTRY[cls.TYPE] = cls
    return cls


def key(cls, run_id: str, **detail) -> str:
    """``kust/<run_id>/<TOPIC filled with detail>``; every detail value must be one key chunk."""
    if cls.TOPIC is None:
        raise MessageError(_type_name(cls), "", "this type has no key of its own (it travels as a query reply)")
    if not is_ident(run_id):
        raise MessageError(_type_name(cls), "run_id", f"expected an id without '/', '*', '$', '?', '#' or spaces, got {_short(run_id)}")
    _, names = _compile_topic(cls.TOPIC)
    missing = [n for n in names if n not in detail]
    extra = [n for n in detail if n not in names]
    if missing or extra:
        raise MessageError(_type_name(cls), ",".join(missing or extra),
                           f"key {cls.TOPIC!r} expects detail {list(names)}, got {sorted(detail)}")
    values = {}
    for n in names:
        v = detail[n]
        text = str(v) if isinstance(v, int) and not isinstance(v, bool) else v
        if not is_ident(text):
            raise MessageError(_type_name(cls), n, f"expected a key chunk without '/', '*', '$', '?', '#' or spaces, got {_short(v)}")
        values[n] = text
    return f"{KEY_PREFIX}/{run_id}/" + cls.TOPIC.format(**values)


def run_key(run_id: str) -> str:
    """The key expression of everything of a run: ``kust/<run_id>/**``."""
    return f"{KEY_PREFIX}/{run_id}/**"


@functools.lru_cache(maxsize=8192)
def _parse_key_cached(key_text: str, n_types: int):
    parts = key_text.split("/", 2)
    if len(parts) != 3 or parts[0] != KEY_PREFIX or not is_ident(parts[1]):
        return None
    for regex, cls, _names in _TOPIC_PATTERNS:
        m = regex.match(parts[2])
        if m:
            return cls, parts[1], tuple(m.groupdict().items())
    return None


def parse_key(key_text: str):
    """``(cls, run_id, detail)`` for a concrete key, or None if it is no message key."""
    parsed = _parse_key_cached(str(key_text), len(_TOPIC_PATTERNS))
    if parsed is None:
        return None
    return parsed[0], parsed[1], dict(parsed[2])


def type_for_key(key_text: str):
    """The message class whose key pattern matches this concrete key, or None."""
    parsed = _parse_key_cached(str(key_text), len(_TOPIC_PATTERNS))
    return parsed[0] if parsed else None


def key_for(msg: Message) -> str:
    """The key a message travels on, filled from its own fields and header run id."""
    cls = type(msg)
    _, names = _compile_topic(cls.TOPIC) if cls.TOPIC else (None, ())
    return key(cls, msg.header.run_id, **{n: getattr(msg, n) for n in names})


def check_key(key_text: str, msg: Message) -> None:
    """Raise MessageError unless ``msg`` belongs on ``key_text`` (type, run id and key detail agree)."""
    tname = msg.TYPE
    parsed = _parse_key_cached(str(key_text), len(_TOPIC_PATTERNS))
    if parsed is None:
        raise MessageError(tname, "", f"key {key_text!r} is not a message key")
    cls, run_id, detail = parsed
    if cls is not type(msg):
        raise MessageError(tname, "_type", f"key {key_text!r} carries {cls.TYPE}, got {tname}")
    if msg.header.run_id != run_id:
        raise MessageError(tname, "header.run_id", f"expected {run_id!r} (from the key), got {msg.header.run_id!r}")
    for name, text in detail:
        value = getattr(msg, name)
        if value != text and str(value) != text:
            raise MessageError(tname, name, f"expected {text!r} (from the key {key_text!r}), got {_short(value)}")


# ----------------------------------------------------------------------------------------------------
# Codec.

def encode(msg: Message) -> bytes:
    """The msgpack bytes of a message (validated at construction); raises MessageError if too large."""
    if not isinstance(msg, Message) or type(msg).TYPE not in REGISTRY:
        raise MessageError(getattr(msg, "TYPE", "?"), "", f"expected a registered message, got {_kind(msg)}")
    data = msgpack.packb(_to_wire(msg), use_bin_type=True)
    if len(data) > MAX_PAYLOAD:
        raise MessageError(msg.TYPE, "", f"expected a payload of at most {MAX_PAYLOAD} bytes (MAX_PAYLOAD), got {len(data)}")
    return data


def decode(payload, expected: type | None = None, max_size: int | None = None) -> Message:
    """Validate and decode a msgpack payload into its message; raises MessageError naming type and field.

    ``expected``: the class the payload must be (another type is an error). ``max_size``: the size limit
    in bytes (default MAX_PAYLOAD).
    """
    if type(payload) is not bytes:
        if isinstance(payload, (bytearray, memoryview)):
            payload = bytes(payload)
        else:
            raise MessageError(_type_name(expected) if expected is not None else "?", "", f"expected payload bytes, got {_kind(payload)}")
    if len(payload) > (MAX_PAYLOAD if max_size is None else max_size):
        raise MessageError(_want(expected, payload), "", f"expected a payload of at most {MAX_PAYLOAD if max_size is None else max_size} bytes, got {len(payload)}")
    try:
        data = _unpackb(payload, raw=False, strict_map_key=False)
    except msgpack.ExtraData:
        raise MessageError(_want(expected, payload), "", "expected one msgpack object, got trailing bytes") from None
    except Exception as exc:  # truncated, invalid UTF-8, invalid msgpack: msgpack raises several kinds
        raise MessageError(_want(expected, payload), "", f"expected valid msgpack, got an undecodable payload ({type(exc).__name__}: {exc})") from None
    if type(data) is not dict:
        raise MessageError(_want(expected, payload), "", f"expected a msgpack map, got {_kind(data)}")
    tname = data.get("_type")
    cls = REGISTRY.get(tname) if type(tname) is str else None
    if cls is None:
        raise MessageError(_want(expected, payload), "_type", f"expected a known type name (one of the {len(REGISTRY)} in messages.REGISTRY, e.g. 'kust.Task/1'), got {_short(tname)}")
    if expected is not None and cls is not expected:
        raise MessageError(_type_name(expected), "_type", f"expected {_type_name(expected)!r}, got {tname!r}")
    compiled = cls.__dict__.get("_kust_compiled") or _compiled_of(cls)
    try:
        return compiled(data)
    except _Fallback:
        return _from_map_precise(cls, data)


_unpackb = msgpack.unpackb


def _want(expected, payload: bytes) -> str:
    return _type_name(expected) if expected is not None else _peek_type(payload)


def _peek_type(payload: bytes) -> str:
    """The type name of a payload that cannot be decoded whole ("?" if it cannot be seen)."""
    i = payload.find(b"\xa5_type", 0, 16)
    if i < 0:
        return "?"
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(payload[i + 6:i + 6 + 64])
    try:
        name = unpacker.unpack()
    except Exception:
        return "?"
    return name if isinstance(name, str) and name in REGISTRY else "?"


class Sequencer:
    """Headers for one sender: monotonic sequence numbers (from 0) and wall-clock send times. Thread-safe."""

    def __init__(self, run_id: str, sender: str, start: int = 0):
        Header(run_id=run_id, seq=0, sender=sender, send_time_ns=0)  # validates the ids
        self.run_id = run_id
        self.sender = sender
        self._next = start
        self._lock = threading.Lock()

    def header(self, parent_id: str = "") -> Header:
        with self._lock:
            seq = self._next
            self._next += 1
        return Header(run_id=self.run_id, seq=seq, sender=self.sender, send_time_ns=time.time_ns(), parent_id=parent_id)

    @property
    def next_seq(self) -> int:
        return self._next
