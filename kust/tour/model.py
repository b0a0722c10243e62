"""The tour file format ``kust.tour/1`` (DESIGN.md): parsing with validation, and writing.

A tour is a launch epoch from Earth and a list of events (body, epoch MJD, kind); every event is a
flyby except the last, a rendezvous. ``launch.vinf_kms`` (3 floats, km/s) is optional.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from ..errors import InputError

FORMAT = "kust.tour/1"
KINDS = ("flyby", "rendezvous")


@dataclass(frozen=True)
class Event:
    body: str
    mjd: float
    kind: str


@dataclass(frozen=True)
class Tour:
    launch_mjd: float
    events: tuple
    launch_vinf_kms: tuple | None = None
    problem: str = "gtoc4"
    source: str = ""

    @property
    def bodies(self) -> tuple:
        return tuple(e.body for e in self.events)

    @property
    def epochs(self) -> tuple:
        return (self.launch_mjd,) + tuple(e.mjd for e in self.events)

    def to_dict(self) -> dict:
        launch = {"mjd": self.launch_mjd}
        if self.launch_vinf_kms is not None:
            launch["vinf_kms"] = list(self.launch_vinf_kms)
        return {
            "format": FORMAT,
            "problem": self.problem,
            "launch": launch,
            "events": [{"body": e.body, "mjd": e.mjd, "kind": e.kind} for e in self.events],
        }


def _number(value, where):
    try:
        ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(float(value))
    except OverflowError:  # an integer too large for a float
        ok = False
    if not ok:
        text = repr(value)
        raise InputError(f"{where}: expected a finite number, got {text if len(text) < 40 else text[:37] + '...'}")
    return float(value)


def tour_from_dict(data, source: str = "tour") -> Tour:
    """Validate a decoded tour document; errors name the source and the field."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a JSON object, got {type(data).__name__}")
    fmt = data.get("format")
    if fmt != FORMAT:
        raise InputError(f"{source}: field 'format': expected {FORMAT!r}, got {fmt!r}")
    problem = data.get("problem", "gtoc4")
    if problem != "gtoc4":
        raise InputError(f"{source}: field 'problem': expected 'gtoc4', got {problem!r}")
    launch = data.get("launch")
    if not isinstance(launch, dict) or "mjd" not in launch:
        raise InputError(f"{source}: field 'launch': expected an object with 'mjd', got {launch!r}")
    launch_mjd = _number(launch["mjd"], f"{source}: field 'launch.mjd'")
    vinf = launch.get("vinf_kms")
    if vinf is not None:
        if not isinstance(vinf, list) or len(vinf) != 3:
            raise InputError(f"{source}: field 'launch.vinf_kms': expected 3 numbers, got {vinf!r}")
        vinf = tuple(_number(x, f"{source}: field 'launch.vinf_kms[{k}]'") for k, x in enumerate(vinf))
    events = data.get("events")
    if not isinstance(events, list) or not events:
        raise InputError(f"{source}: field 'events': expected a non-empty list, got {events!r}")
    out = []
    for k, ev in enumerate(events):
        where = f"{source}: field 'events[{k}]"
        if not isinstance(ev, dict):
            raise InputError(f"{where}': expected an object, got {ev!r}")
        body = ev.get("body")
        if not isinstance(body, str) or not body:
            raise InputError(f"{where}.body': expected a body name, got {body!r}")
        mjd = _number(ev.get("mjd"), f"{where}.mjd'")
        kind = ev.get("kind", "rendezvous" if k == len(events) - 1 else "flyby")
        if kind not in KINDS:
            raise InputError(f"{where}.kind': expected one of {KINDS}, got {kind!r}")
        out.append(Event(body, mjd, kind))
    return Tour(launch_mjd, tuple(out), vinf, problem, source)


def read_tour(path) -> Tour:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: expected UTF-8 JSON text ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}:{exc.lineno}:{exc.colno}: not valid JSON: {exc.msg}") from None
    except ValueError as exc:  # e.g. an integer literal beyond Python's digit limit
        raise InputError(f"{path}: not valid JSON: {exc}") from None
    return tour_from_dict(data, str(path))
