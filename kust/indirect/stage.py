"""The shooting stage: the same small set of pure functions as every stage of a run.

- :func:`make_tasks` — one task per tour to convert (a pure function of the tours and the settings);
- :func:`run_task` — convert one tour (:func:`kust.indirect.convert.convert_tour`), write nothing, validate
  the trajectory with the independent validator, return plain data (rows, summary, validation);
- :func:`check_result` — what a coordinator accepts: the result answers its task (its bodies are the
  tour's, in order, less dropped flybys; the launch epoch is the tour's), its arrays are well formed, and
  its trajectory passes the validator *again* (re-run on the received rows: a claimed "valid" is never
  trusted);
- :func:`merge` — the kept solution: among the results that validate, the most asteroids, then the highest
  final mass, then the task order (a total order, independent of arrival order).

The swarm's shooter node runs :func:`run_task`; the coordinator and ``kust replay --verify`` call
:func:`check_result` and :func:`merge`; ``kust shoot`` is the same conversion in one process.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..solution import Solution, validate_solution
from ..tour.model import Tour, tour_from_dict
from .convert import S_FINAL, S_FUEL, convert_tour, solution_rows, solution_summary

TASK_KIND = "shoot"
SETTINGS_DEFAULTS = {"s_final": S_FINAL, "s_fuel": S_FUEL, "max_drops": 8}


@dataclass(frozen=True)
class ShootTask:
    task_id: str
    params: dict


def resolve_settings(options: dict | None) -> dict:
    """The shooting settings with defaults; unknown keys or bad values raise InputError naming them."""
    options = dict(options or {})
    unknown = set(options) - set(SETTINGS_DEFAULTS) - {"tours"}
    if unknown:
        raise InputError(f"shoot: unknown setting(s) {sorted(unknown)} (expected some of {sorted(SETTINGS_DEFAULTS) + ['tours']})")
    out = {k: options.get(k, v) for k, v in SETTINGS_DEFAULTS.items()}
    s = out["s_final"]
    if isinstance(s, bool) or not isinstance(s, (int, float)) or not 1.0 <= s <= 8.0:
        raise InputError(f"shoot: s_final: expected a number in [1, 8], got {s!r}")
    d = out["max_drops"]
    if isinstance(d, bool) or not isinstance(d, int) or d < 0:
        raise InputError(f"shoot: max_drops: expected an integer >= 0, got {d!r}")
    out["s_final"] = float(s)
    f = out["s_fuel"]
    if f is not None and (isinstance(f, bool) or not isinstance(f, (int, float)) or not 1.0 <= f <= 8.0):
        raise InputError(f"shoot: s_fuel: expected a number in [1, 8] (at most s_final: no fuel stage), got {f!r}")
    out["s_fuel"] = None if f is None else float(f)
    return out


def _tour_digest(doc: dict) -> str:
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:10]


def make_tasks(tours, settings: dict | None = None) -> list[ShootTask]:
    """One task per tour (Tour objects or kust.tour/1 dicts), ids ``shoot-<index>-<digest of the tour>``."""
    st = resolve_settings(settings)
    tasks = []
    for i, t in enumerate(tours):
        tour = t if isinstance(t, Tour) else tour_from_dict(t, source=f"shoot tour {i}")
        doc = Tour(tour.launch_mjd, tour.events, tour.launch_vinf_kms).to_dict()
        tid = f"shoot-{i:03d}-{_tour_digest(doc)}"
        tasks.append(ShootTask(tid, {"task_id": tid, "tour": doc, "s_final": st["s_final"], "s_fuel": st["s_fuel"],
                                     "max_drops": st["max_drops"]}))
    return tasks


def run_task(params: dict, on_step=None) -> dict:
    """Convert the task's tour; returns the TaskResult data (plain JSON/msgpack values).

    ``converged`` says whether a trajectory came out; ``rows`` (n x 11) and ``summary`` are its solution
    files' contents; ``validation`` the independent validator's report on them; ``stage_profiles`` the
    thrust sampled at the end of each continuation stage (``kust.stages/1``, for the plots)."""
    tour = tour_from_dict(params["tour"], source="shoot task")
    s_fuel = params.get("s_fuel", S_FUEL)
    conv = convert_tour(tour, s_final=float(params.get("s_final", S_FINAL)), s_fuel=None if s_fuel is None else float(s_fuel),
                        max_drops=int(params.get("max_drops", 8)), on_step=on_step, stage_profiles=True)
    data = {"converged": bool(conv.success), "status": int(conv.status), "message": conv.message, "K": int(conv.K),
            "K_before": int(conv.K_before), "final_mass_kg": _num(conv.final_mass_kg),
            "dropped": [{"body": d.body, "mjd": d.mjd, "reason": d.reason} for d in conv.dropped],
            "stages": [{k: _num(v) if isinstance(v, float) else v for k, v in s.__dict__.items()} for s in conv.stages],
            "newton_iterations": int(conv.nit), "wall_s": float(conv.wall_s), "rows": [], "summary": {}, "validation": {},
            "stage_profiles": _plain(_flown_profiles(conv.stage_profiles))}
    if conv.success:
        rows = solution_rows(conv)
        summary = solution_summary(conv)
        report = validate_solution(Solution(rows, summary))
        summary["validation"] = report.as_dict()
        data.update(rows=rows.tolist(), summary=_plain(summary), validation=_plain(report.as_dict()))
    return data


def _flown_profiles(profiles) -> list:
    """The per-stage thrust profiles of the tour that was flown (the last attempt, after any drops)."""
    last = max((p.get("attempt", 0) for p in profiles), default=0)
    return [p for p in profiles if p.get("attempt", 0) == last]


def _num(x):
    return float(x) if x is not None and math.isfinite(x) else None


def _plain(x):
    """JSON-safe copy (non-finite floats -> None)."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return _plain(x.item())
    return x


def check_result(params: dict, data: dict) -> tuple[bool, list[str]]:
    """(valid, problems) of a shooting result for its task. ``valid``: a trajectory that passes every rule
    when validated here; problems: why the result is malformed or does not answer the task (a result with
    problems must be rejected). A well-formed, honest "did not converge" has no problems and is not valid."""
    problems = []
    tour = tour_from_dict(params["tour"], source="shoot task")
    for key in ("converged", "K", "rows", "summary"):
        if key not in data:
            return False, [f"missing field {key!r}"]
    if not data["converged"]:
        if data["rows"]:
            problems.append("a result that did not converge carries a trajectory")
        return False, problems
    try:
        rows = np.asarray(data["rows"], dtype=float)
    except (TypeError, ValueError) as exc:
        return False, [f"rows: expected an (n, 11) array of numbers ({exc})"]
    if rows.ndim != 2 or rows.shape[1] != 11 or len(rows) < 2 or not np.all(np.isfinite(rows)):
        return False, [f"rows: expected a finite (n >= 2, 11) array, got shape {rows.shape}"]
    summary = data["summary"]
    if not isinstance(summary, dict) or not isinstance(summary.get("events"), list):
        return False, ["summary: expected a kust.solution/1 summary with events"]
    bodies = [e.get("body") if isinstance(e, dict) else None for e in summary["events"]]
    tour_bodies = list(tour.bodies)
    it = iter(tour_bodies)
    if not all(b in it for b in bodies) or not bodies or bodies[-1] != tour_bodies[-1]:
        problems.append(f"events {bodies} are not the task's tour {tour_bodies} less some flybys")
    if data["K"] != len(bodies) or summary.get("K") != len(bodies):
        problems.append(f"K {data['K']} does not count the {len(bodies)} events")
    dropped = len(tour_bodies) - len(bodies)
    if dropped != len(data.get("dropped", [])):
        problems.append(f"{dropped} flyby(s) missing from the tour but {len(data.get('dropped', []))} reported dropped")
    if not dropped and abs(float(rows[0, 0]) - tour.launch_mjd) > 1e-6:
        # the launch epoch is the tour's (a tour with dropped flybys is re-timed, launch included)
        problems.append(f"launch at MJD {rows[0, 0]} is not the tour's {tour.launch_mjd}")
    if problems:
        return False, problems
    try:
        report = validate_solution(Solution(rows, summary))
    except (InputError, ValueError, KeyError, TypeError) as exc:
        return False, [f"the trajectory cannot be validated: {exc}"]
    claimed = bool(data.get("validation", {}).get("ok", False))
    if claimed and not report.ok:
        failed = [r.name for r in report.rules if not r.ok]
        problems.append(f"claims to be valid but fails {failed} when validated again")
    return report.ok, problems


def merge(task_order, results: dict, valid: dict) -> dict:
    """The kept solution over the accepted results (task id -> data; valid: task id -> bool):
    most asteroids, then highest final mass, then task order. Returns a summary with the ``best`` task id
    (None when nothing validated) and one line per task."""
    ranked = []
    table = []
    for i, tid in enumerate(task_order):
        d = results.get(tid)
        if d is None:
            continue
        ok = bool(valid.get(tid))
        table.append({"task_id": tid, "converged": bool(d.get("converged")), "valid": ok, "K": d.get("K"),
                      "K_before": d.get("K_before"), "final_mass_kg": d.get("final_mass_kg"),
                      "dropped": [x.get("body") for x in d.get("dropped", [])]})
        if ok:
            ranked.append((-int(d["K"]), -float(d["final_mass_kg"]), i, tid))
    ranked.sort()
    best = ranked[0][3] if ranked else None
    out = {"best": best, "n_valid": len(ranked), "tasks": table}
    if best is not None:
        out["K"] = int(results[best]["K"])
        out["final_mass_kg"] = float(results[best]["final_mass_kg"])
    return out


def digest(merged: dict) -> str:
    """sha256 of the shooting stage's outcome in a canonical form: the task table (ids, converged, valid,
    K, dropped bodies, final mass rounded to 1e-6 kg) and the best task id, as sorted-key JSON."""
    def canon(row):
        m = row.get("final_mass_kg")
        return {**row, "final_mass_kg": None if m is None else round(float(m), 6)}

    doc = {"best": merged["best"], "tasks": [canon(r) for r in merged["tasks"]]}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()
