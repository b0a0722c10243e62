"""The options every role accepts (the profile's ``[coordinator]``, ``[screener]``, ``[shooter]``,
``[recorder]`` tables and ``--set key=value``), with what each must be: checked once, before any process
starts, so a typo or a bad value is one line naming the file, the key and the expectation (exit 2).

A role that gains an option adds it here (``ROLE_OPTIONS``); the coordinator's scalar options are the
fields of kust.tour.config.CoordinatorConfig (one definition for profiles and nodes). Pure: no zenoh.
"""

from __future__ import annotations

import math


def _num(positive=True, allow_zero=False):
    def check(v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return False
        return v > 0 if positive and not allow_zero else v >= 0 if allow_zero else True
    check.expect = "a positive number" if positive and not allow_zero else "a number >= 0"
    return check


def _int(minimum=0):
    def check(v):
        return not isinstance(v, bool) and isinstance(v, int) and v >= minimum
    check.expect = f"an integer >= {minimum}"
    return check


def _bool(v):
    return isinstance(v, bool)


_bool.expect = "true or false"


def _str(v):
    return isinstance(v, str)


_str.expect = "a string"


def _table(v):
    return isinstance(v, dict)


_table.expect = "a table"


_WORKER = {
    "query_timeout_s": _num(), "max_backoff_s": _num(), "heartbeat_s": _num(), "prefetch": _bool,
    "coordinator_timeout_s": _num(), "log_rejections_s": _num(),
}

ROLE_OPTIONS = {
    "coordinator": {"stage1": _table, "bush": _table, "shoot": _table},  # and CoordinatorConfig's scalars
    "screener": dict(_WORKER),
    "shooter": dict(_WORKER),
    "expander": dict(_WORKER),
    "recorder": {
        "out": _str, "chunk_size": _int(1024), "flush_interval_s": _num(), "queue": _int(1), "drain_s": _num(allow_zero=True),
        "exit_on_finished": _bool, "writer_process": _bool, "continues": _str, "part": _int(0),
    },
}


def check_options(role: str, options: dict, where: str) -> None:
    """Raise ValueError (one line: ``where``, key, expectation, value) on an unknown key or a bad value.
    A role without a table here accepts anything."""
    known = ROLE_OPTIONS.get(role)
    if known is None:
        return
    for key, value in options.items():
        check = known.get(key)
        if check is None and role == "coordinator":
            from kust.errors import InputError
            from kust.tour.config import CoordinatorConfig, check_field

            try:
                check_field(CoordinatorConfig, key, value)
                continue
            except InputError as exc:
                text = str(exc)
                if "unknown key" in text:
                    text = f"{key}: unknown key (expected one of {', '.join(sorted(set(known) | _scalars()))})"
                raise ValueError(f"{where} {text}") from None
        if check is None:
            raise ValueError(f"{where} {key}: unknown key (expected one of {', '.join(sorted(known))})")
        if not check(value):
            raise ValueError(f"{where} {key}: expected {check.expect}, got {value!r}")


def _scalars() -> set:
    from dataclasses import fields

    from kust.tour.config import CoordinatorConfig

    return {f.name for f in fields(CoordinatorConfig)}


from kust.tour.config import nesting_depth  # noqa: E402,F401  (re-exported: one definition)
