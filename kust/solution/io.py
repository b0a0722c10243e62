"""Low-thrust solution directories (format ``kust.solution/1``): ``trajectory.csv`` and ``summary.json``.

``trajectory.csv`` holds one row per epoch with the columns of :data:`COLUMNS` (MJD; position km and
velocity km/s, J2000 heliocentric ecliptic; mass kg; thrust vector N in the same frame). Numbers are
written with Python's shortest round-trip repr, so reading a file back gives the very same floats.
``summary.json`` holds the counts, the launch and the events (see docs/solution_format.md).

Reading checks the structure only (columns, numbers, keys and their types); whether the content obeys
the GTOC4 rules and the counts agree is the validator's business (:mod:`kust.solution.validate`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

FORMAT = "kust.solution/1"
COLUMNS = ("mjd", "x_km", "y_km", "z_km", "vx_kms", "vy_kms", "vz_kms", "m_kg", "tx_N", "ty_N", "tz_N")
TRAJECTORY = "trajectory.csv"
SUMMARY = "summary.json"
EVENT_KINDS = ("flyby", "rendezvous")


@dataclass(frozen=True, eq=False)
class Solution:
    """A low-thrust solution: ``rows`` float array (n, 11) in :data:`COLUMNS` order, the ``summary`` dict,
    and the ``directory`` it was read from (None when built in memory)."""

    rows: np.ndarray
    summary: dict
    directory: Path | None = None

    @property
    def mjd(self) -> np.ndarray:
        return self.rows[:, 0]

    @property
    def events(self) -> list:
        return list(self.summary.get("events", []))


# ---------------------------------------------------------------------------------------------- summary


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def summary_problems(summary) -> str | None:
    """The first structural problem of a summary dict as ``"field 'X': expected Y, got Z"``, or None."""

    def bad(field, expected, got=None, missing=False):
        return f"field {field!r}: missing (expected {expected})" if missing else f"field {field!r}: expected {expected}, got {got!r}"

    if not isinstance(summary, dict):
        return f"expected a JSON object, got {type(summary).__name__}"
    checks = (("format", f"the string {FORMAT!r}", lambda x: x == FORMAT),
              ("K", "an integer", _is_int),
              ("flybys", "an integer", _is_int),
              ("final_mass_kg", "a finite number", _is_number),
              ("launch", "an object with 'mjd' and 'vinf_kms'", lambda x: isinstance(x, dict)),
              ("events", "a list of events", lambda x: isinstance(x, list)),
              ("dropped", "a list (empty when nothing was dropped)", lambda x: isinstance(x, list)))
    for key, expected, ok in checks:
        if key not in summary:
            return bad(key, expected, missing=True)
        if not ok(summary[key]):
            return bad(key, expected, summary[key])
    launch = summary["launch"]
    if "mjd" not in launch:
        return bad("launch.mjd", "a finite number (MJD)", missing=True)
    if not _is_number(launch["mjd"]):
        return bad("launch.mjd", "a finite number (MJD)", launch["mjd"])
    if "vinf_kms" not in launch:
        return bad("launch.vinf_kms", "a list of 3 finite numbers (km/s)", missing=True)
    vinf = launch["vinf_kms"]
    if not (isinstance(vinf, list) and len(vinf) == 3 and all(_is_number(x) for x in vinf)):
        return bad("launch.vinf_kms", "a list of 3 finite numbers (km/s)", vinf)
    for k, ev in enumerate(summary["events"]):
        where = f"events[{k}]"
        if not isinstance(ev, dict):
            return bad(where, "an object with 'body', 'mjd' and 'kind'", ev)
        for key, expected, ok in (("body", "a non-empty string", lambda x: isinstance(x, str) and x != ""),
                                  ("mjd", "a finite number (MJD)", _is_number),
                                  ("kind", "'flyby' or 'rendezvous'", lambda x: x in EVENT_KINDS)):
            if key not in ev:
                return bad(f"{where}.{key}", expected, missing=True)
            if not ok(ev[key]):
                return bad(f"{where}.{key}", expected, ev[key])
    if "validation" in summary and not isinstance(summary["validation"], dict):
        return bad("validation", "an object", summary["validation"])
    return None


def _json_default(x):
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"expected JSON-serialisable summary values, got {type(x).__name__}")


def _plain(summary: dict) -> dict:
    """The summary with numpy scalars and arrays turned into Python numbers and lists."""
    return json.loads(json.dumps(summary, default=_json_default, allow_nan=False))


# ---------------------------------------------------------------------------------------------- write


def write_solution(directory, rows, summary) -> Path:
    """Write ``trajectory.csv`` and ``summary.json`` into ``directory`` (created if needed); return it.

    rows: array-like (n, 11), n >= 1, finite, in :data:`COLUMNS` order. summary: a dict in the
    ``kust.solution/1`` layout ("validation" optional, extra keys kept). Raises ValueError on a wrong
    shape, a non-finite value or a malformed summary; nothing is written then.
    """
    arr = np.asarray(rows, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != len(COLUMNS) or arr.shape[0] < 1:
        raise ValueError(f"rows: expected an array of shape (n >= 1, {len(COLUMNS)}) in columns {','.join(COLUMNS)}, "
                         f"got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = (int(x) for x in np.argwhere(bad)[0])
        raise ValueError(f"rows: expected finite numbers, got {arr[i, j]} at row {i} column {COLUMNS[j]!r}")
    try:
        plain = _plain(summary)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"summary: {exc}") from None
    problem = summary_problems(plain)
    if problem:
        raise ValueError(f"summary: {problem}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    lines = [",".join(COLUMNS)]
    lines += [",".join(map(repr, row)) for row in arr.tolist()]
    (directory / TRAJECTORY).write_text("\n".join(lines) + "\n")
    (directory / SUMMARY).write_text(json.dumps(plain, indent=2) + "\n")
    return directory


# ---------------------------------------------------------------------------------------------- read


def _read_text(path: Path) -> str:
    if not path.is_file():
        raise InputError(f"{path}: no such file (expected a kust solution directory holding {TRAJECTORY} and {SUMMARY})")
    raw = path.read_bytes()
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise InputError(f"{path}:{line}: expected UTF-8 text, got byte {raw[exc.start]:#04x}") from None


def read_trajectory(path) -> np.ndarray:
    """Parse a ``trajectory.csv``: float array (n, 11). Raises InputError naming file, line and field."""
    path = Path(path)
    lines = _read_text(path).split("\n")
    if lines and lines[-1] == "":
        lines.pop()  # the final newline
    lines = [ln.rstrip("\r") for ln in lines]
    if not lines:
        raise InputError(f"{path}:1: header: expected the columns {','.join(COLUMNS)}, got an empty file")
    header = [h.strip() for h in lines[0].split(",")]
    if tuple(header) != COLUMNS:
        missing = [c for c in COLUMNS if c not in header]
        extra = [h for h in header if h not in COLUMNS]
        if missing:
            what = f"column {missing[0]!r} missing"
        elif extra:
            what = f"unexpected column {extra[0]!r}"
        else:
            what = "columns out of order"
        raise InputError(f"{path}:1: header: expected the columns {','.join(COLUMNS)}, got {lines[0]!r} ({what})")
    if len(lines) < 2:
        raise InputError(f"{path}:2: expected at least one row after the header, got none")
    out = np.empty((len(lines) - 1, len(COLUMNS)))
    ncol = len(COLUMNS)
    for k, line in enumerate(lines[1:]):
        lineno = k + 2
        parts = line.split(",")
        if len(parts) != ncol:
            if line.strip() == "":
                raise InputError(f"{path}:{lineno}: expected {ncol} fields ({','.join(COLUMNS)}), got an empty line")
            what = f"field {COLUMNS[len(parts)]!r} missing" if len(parts) < ncol else f"{len(parts) - ncol} extra field(s) after {COLUMNS[-1]!r}"
            raise InputError(f"{path}:{lineno}: expected {ncol} fields ({','.join(COLUMNS)}), got {len(parts)} ({what})")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            vals = None
        if vals is None or not all(map(math.isfinite, vals)):
            for p, name in zip(parts, COLUMNS):
                try:
                    x = float(p)
                except ValueError:
                    x = None
                if x is None or not math.isfinite(x):
                    raise InputError(f"{path}:{lineno}: field {name!r}: expected a finite number, got {p!r}")
        out[k] = vals
    return out


def read_summary(path) -> dict:
    """Parse and structurally check a ``summary.json``. Raises InputError naming file, line/field and expectation."""
    path = Path(path)
    text = _read_text(path)
    try:
        summary = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}:{exc.lineno}: expected JSON, got a syntax error ({exc.msg}, column {exc.colno})") from None
    problem = summary_problems(summary)
    if problem:
        raise InputError(f"{path}: {problem}")
    return summary


def read_solution(directory) -> Solution:
    """Read a solution directory. Malformed content raises :class:`kust.errors.InputError` with one line
    naming the file, the line (1-based, the header is line 1) and the field, and what was expected."""
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(f"{directory}: expected a solution directory (holding {TRAJECTORY} and {SUMMARY}), "
                         f"got {'a file' if directory.exists() else 'nothing there'}")
    summary = read_summary(directory / SUMMARY)
    rows = read_trajectory(directory / TRAJECTORY)
    return Solution(rows, summary, directory)
