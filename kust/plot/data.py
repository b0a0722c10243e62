"""Reading the inputs of the plots as plain data, with one-line errors naming the file and the field.

- ``bush.json`` (``kust.bush/1``, written by ``kust tour grow --bush``): per stage the children generated,
  kept, the best K and the distinct launch dates (:func:`read_bush`, :func:`bush_series`);
- a step history (JSON Lines, ``kust shoot --history``): one object per Newton or continuation step with
  ``stage``, ``tau``, ``iteration``, ``residual_norm``, ``residual_max``, ``step`` (:func:`read_history`);
- ``stages.json`` (``kust.stages/1``, written by ``kust shoot``): the thrust magnitude sampled at the end
  of every continuation stage (:func:`read_stages`).

Every reader raises :class:`kust.errors.InputError` on a malformed file; the plot functions take the plain
data these return, so a recording (``nodes.plotting``) can feed them the same structures.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import InputError

BUSH_FORMAT = "kust.bush/1"
STAGES_FORMAT = "kust.stages/1"
STEP_FIELDS = ("stage", "tau", "iteration", "residual_norm", "residual_max", "step")


def _is_num(x, finite=True) -> bool:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    return math.isfinite(x) or not finite


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _load_json(path: Path):
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: expected UTF-8 text, got byte {exc.object[exc.start]:#04x} at offset {exc.start}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}:{exc.lineno}: expected JSON, got a syntax error ({exc.msg}, column {exc.colno})") from None


def _need(path, cond, field, expected, got):
    if not cond:
        raise InputError(f"{path}: field {field!r}: expected {expected}, got {got!r}")


# ---------------------------------------------------------------------------------------------------- bush
def check_bush(doc, path="bush.json") -> dict:
    """Structural check of a ``kust.bush/1`` document (the fields the plots and the report use)."""
    _need(path, isinstance(doc, dict), "(top level)", "a JSON object", type(doc).__name__)
    _need(path, doc.get("format") == BUSH_FORMAT, "format", f"the string {BUSH_FORMAT!r}", doc.get("format"))
    stages = doc.get("stages")
    _need(path, isinstance(stages, list), "stages", "a list of stage summaries", stages)
    for k, s in enumerate(stages):
        where = f"stages[{k}]"
        _need(path, isinstance(s, dict), where, "an object", s)
        for key, ok, expected in (("stage", _is_int, "an integer"), ("kind", lambda x: isinstance(x, str), "a string"),
                                  ("n_children", _is_int, "an integer"), ("n_kept", _is_int, "an integer"),
                                  ("best_K", _is_int, "an integer"), ("n_launch_dates", _is_int, "an integer"),
                                  ("n_passing", lambda x: isinstance(x, dict), "an object of counts")):
            _need(path, key in s and ok(s[key]), f"{where}.{key}", expected, s.get(key, "(missing)"))
        if "best_mass_kg" in s:
            _need(path, _is_num(s["best_mass_kg"], finite=False) or s["best_mass_kg"] is None, f"{where}.best_mass_kg",
                  "a number", s["best_mass_kg"])
    return doc


def read_bush(path) -> dict:
    """Read and check a ``bush.json``."""
    path = Path(path)
    return check_bush(_load_json(path), path)


def bush_series(doc) -> dict:
    """Per-stage series of a bush document: {"grow": [...], "finish": [...]}. A ``grow`` entry (screen and
    expand stages) has stage, kind, generated (Lambert transfers of the screen, optimised children of an
    expansion), kept, best_K, best_mass_kg, launch_dates; a ``finish`` entry has stage, tours, best_K,
    best_mass_kg."""
    grow, finish = [], []
    for s in doc["stages"]:
        p = s.get("n_passing") or {}
        mass = s.get("best_mass_kg")
        mass = float(mass) if _is_num(mass) else math.nan
        if s["kind"] == "finish":
            finish.append({"stage": s["stage"], "tours": s["n_kept"], "best_K": s["best_K"], "best_mass_kg": mass})
        else:
            gen = p.get("n_transfers") if s["kind"] == "screen" else p.get("n_optimized")
            grow.append({"stage": s["stage"], "kind": s["kind"], "generated": int(gen if _is_int(gen) else s["n_children"]),
                         "kept": s["n_kept"], "best_K": s["best_K"], "best_mass_kg": mass, "launch_dates": s["n_launch_dates"]})
    return {"grow": grow, "finish": finish}


# ---------------------------------------------------------------------------------------------------- history
def check_steps(steps, where="steps") -> list:
    """Check a list of step dicts (the fields of :data:`STEP_FIELDS`; residuals may be NaN or inf, or None
    when a JSON writer could not carry them). Returns the list."""
    for k, s in enumerate(steps):
        _step_problem(s, f"{where}[{k}]")
    return list(steps)


def _step_problem(s, where, path=None):
    prefix = f"{path}:{where}" if path is not None else where
    if not isinstance(s, dict):
        raise InputError(f"{prefix}: expected a JSON object with {', '.join(STEP_FIELDS)}, got {type(s).__name__}")
    for key, ok, expected in (("stage", lambda x: isinstance(x, str), "a string"),
                              ("iteration", lambda x: _is_int(x) and x >= 0, "a non-negative integer"),
                              ("residual_norm", lambda x: x is None or _is_num(x, finite=False), "a number"),
                              ("residual_max", lambda x: x is None or _is_num(x, finite=False), "a number"),
                              ("tau", lambda x: x is None or _is_num(x, finite=False), "a number")):
        if key not in s or not ok(s[key]):
            raise InputError(f"{prefix}: field {key!r}: expected {expected}, got {s.get(key, '(missing)')!r}")


def read_history(path) -> list:
    """Read a step history (JSON Lines: one object per step, blank lines ignored); errors name file:line."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: expected UTF-8 text, got byte {exc.object[exc.start]:#04x} at offset {exc.start}") from None
    steps = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            s = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}:{n}: expected one JSON object per line, got a syntax error ({exc.msg}, column {exc.colno})") from None
        _step_problem(s, str(n), path)
        steps.append(s)
    if not steps:
        raise InputError(f"{path}: expected at least one step (one JSON object per line), got none")
    return steps


# ---------------------------------------------------------------------------------------------------- stages
def check_stages(doc, path="stages.json") -> dict:
    """Structural check of a ``kust.stages/1`` document."""
    _need(path, isinstance(doc, dict), "(top level)", "a JSON object", type(doc).__name__)
    _need(path, doc.get("format") == STAGES_FORMAT, "format", f"the string {STAGES_FORMAT!r}", doc.get("format"))
    stages = doc.get("stages")
    _need(path, isinstance(stages, list), "stages", "a list of thrust profiles", stages)
    for k, s in enumerate(stages):
        where = f"stages[{k}]"
        _need(path, isinstance(s, dict), where, "an object", s)
        _need(path, isinstance(s.get("stage"), str), f"{where}.stage", "a string", s.get("stage", "(missing)"))
        for key in ("t_mjd", "thrust_n"):
            v = s.get(key)
            _need(path, isinstance(v, list) and all(_is_num(x) for x in v), f"{where}.{key}", "a list of finite numbers",
                  v if not isinstance(v, list) else next((x for x in v if not _is_num(x)), "(list)"))
        _need(path, len(s["t_mjd"]) == len(s["thrust_n"]) and len(s["t_mjd"]) > 0, f"{where}.thrust_n",
              f"as many values as t_mjd ({len(s['t_mjd'])})", f"{len(s['thrust_n'])} values")
    return doc


def read_stages(path) -> dict:
    """Read and check a ``stages.json``."""
    path = Path(path)
    return check_stages(_load_json(path), path)


def flown_stages(doc) -> list:
    """The profiles of the attempt that was flown (the last one: earlier attempts ended in a dropped flyby)."""
    stages = doc["stages"]
    if not stages:
        return []
    last = max(int(s.get("attempt", 0) or 0) for s in stages)
    return [s for s in stages if int(s.get("attempt", 0) or 0) == last]
