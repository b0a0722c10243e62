"""The independent validator of low-thrust GTOC4 solutions.

``validate_solution`` checks a solution (a directory or a :class:`Solution`) against every GTOC4 rule
and against its own dynamics, from the file alone: each interval between rows is re-integrated by the
validator's own propagator (:mod:`kust.solution.integrate`), and the bodies' states come from its own
Kepler solution (:mod:`kust.solution.ephemeris`). Every rule reports the worst value it saw, the bound,
and where that value occurred, so a user sees how close each rule is, not only whether it holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import constants as C
from . import integrate
from .ephemeris import EARTH, gtoc4_lookup
from ..errors import InputError
from .io import Solution, read_solution, summary_problems

EPOCH_TOL_DAYS = 1e-8
"""Two epochs closer than this (about 1 ms) are the same epoch (an event's row, the launch row)."""
THRUST_REL_TOL = 1e-9
"""|T| may exceed Tmax by this fraction (rounding of the written digits)."""
SPACING_TOL_DAYS = 1e-9
MASS_MATCH_TOL_KG = 1e-6
"""final_mass_kg vs the last row, and the first row vs 1500 kg."""
VINF_MATCH_TOL_KMS = 1e-6
"""The summary's launch.vinf_kms vs the first row's velocity relative to Earth."""
DYN_POS_TOL_KM = 1.0
DYN_VEL_TOL_KMS = 1e-5
DYN_MASS_TOL_KG = 1e-3


@dataclass(frozen=True)
class RuleResult:
    """One rule: ``worst`` value seen, the bound ``limit`` (both in ``unit``), and where (``detail``)."""

    name: str
    ok: bool
    worst: float
    limit: float
    unit: str
    detail: str

    def as_dict(self) -> dict:
        def num(x):
            return float(x) if math.isfinite(x) else None  # JSON has no inf/nan

        return {"name": self.name, "ok": bool(self.ok), "worst": num(self.worst), "limit": num(self.limit),
                "unit": self.unit, "detail": self.detail}


@dataclass(frozen=True)
class ValidationReport:
    """All rules of one solution; ``ok`` when every rule passes. ``source`` names what was checked and
    ``info`` holds counts and the integrator used."""

    ok: bool
    rules: tuple
    source: str = ""
    info: dict = field(default_factory=dict, compare=False)

    def rule(self, name) -> RuleResult:
        for r in self.rules:
            if r.name == name:
                return r
        raise KeyError(f"no rule {name!r} (expected one of {[r.name for r in self.rules]})")

    @property
    def failed(self) -> tuple:
        return tuple(r.name for r in self.rules if not r.ok)

    def as_dict(self) -> dict:
        return {"format": "kust.validation/1", "ok": bool(self.ok), "source": self.source,
                "failed": list(self.failed), "rules": [r.as_dict() for r in self.rules], "info": dict(self.info)}

    def format(self) -> str:
        """One line per rule (name, PASS/FAIL, worst, limit, unit, where), then the verdict."""
        lines = []
        if self.source or self.info:
            i = self.info
            head = f"solution {self.source or '(in memory)'}"
            if {"K", "flybys", "rows", "final_mass_kg"} <= set(i):
                head += f": K = {i['K']} ({i['flybys']} flybys + rendezvous), {i['rows']} rows, final mass {i['final_mass_kg']:.3f} kg"
            lines.append(head)
        width = max(len(r.name) for r in self.rules) if self.rules else 0
        for r in self.rules:
            lines.append(f"  {r.name:<{width}}  {'PASS' if r.ok else 'FAIL'}  worst {_g(r.worst):>12} {r.unit:<8} "
                         f"limit {_g(r.limit):>12} {r.unit:<8} {r.detail}")
        n = len(self.rules)
        bad = self.failed
        lines.append(f"all {n} rules pass" if not bad else f"{len(bad)} of {n} rules fail: {', '.join(bad)}")
        return "\n".join(lines)


def _g(x) -> str:
    if not math.isfinite(x):
        return str(x)
    return f"{x:.6g}" if x == 0 or 1e-3 <= abs(x) < 1e7 else f"{x:.4e}"


def _why(exc) -> str:
    return str(exc.args[0]) if exc.args else type(exc).__name__


def _line(i) -> str:
    """Where row i (0-based) is in the file: line i + 2 (the header is line 1)."""
    return f"line {int(i) + 2}"


def _rule(name, ok, worst, limit, unit, detail) -> RuleResult:
    return RuleResult(name, bool(ok), float(worst), float(limit), unit, detail)


# ---------------------------------------------------------------------------------------------- rules


def _format_rule(rows, summary, events, event_rows):
    t = rows[:, 0]
    problems = []
    K = summary["K"]
    if K != len(events):
        problems.append(f"K = {K} but {len(events)} events")
    if summary["flybys"] != len(events) - 1:
        problems.append(f"flybys = {summary['flybys']}, expected K - 1 = {len(events) - 1}")
    if not events:
        problems.append("no events (expected flybys then one rendezvous)")
    else:
        if events[-1]["kind"] != "rendezvous":
            problems.append(f"the last event (events[{len(events) - 1}]) is a {events[-1]['kind']}, expected the rendezvous")
        early = [k for k, ev in enumerate(events[:-1]) if ev["kind"] != "flyby"]
        if early:
            problems.append(f"events[{early[0]}] is a {events[early[0]]['kind']} before the last event, expected a flyby")
    dm = abs(summary["final_mass_kg"] - rows[-1, 7])
    if dm > MASS_MATCH_TOL_KG:
        problems.append(f"final_mass_kg {summary['final_mass_kg']!r} differs from the last row's mass {float(rows[-1, 7])!r} by {dm:.3g} kg")
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        problems.append(f"rows not sorted in time: {_line(back[0] + 1)} (MJD {float(t[back[0] + 1])!r}) comes after MJD {float(t[back[0]])!r}")
    launch = summary["launch"]["mjd"]
    if abs(t[0] - launch) > EPOCH_TOL_DAYS:
        problems.append(f"first row at MJD {float(t[0])!r}, expected the launch epoch {launch!r}")
    ev_t = [ev["mjd"] for ev in events]
    for k in range(len(ev_t)):
        prev = launch if k == 0 else ev_t[k - 1]
        if not ev_t[k] > prev:
            problems.append(f"events[{k}] at MJD {ev_t[k]!r} is not after {'the launch' if k == 0 else f'events[{k - 1}]'} (MJD {prev!r})")
            break
    for k, i in enumerate(event_rows):
        if i is None:
            problems.append(f"events[{k}] ({events[k]['body']}, MJD {ev_t[k]!r}) has no row at its epoch")
    if ev_t and abs(t[-1] - ev_t[-1]) > EPOCH_TOL_DAYS:
        problems.append(f"last row at MJD {float(t[-1])!r}, expected the rendezvous epoch {ev_t[-1]!r}")
    detail = "; ".join(problems[:3]) + (f"; and {len(problems) - 3} more" if len(problems) > 3 else "")
    if not problems:
        detail = f"K {K}, {summary['flybys']} flybys + rendezvous, {len(rows)} rows, epochs in order, every event on a row"
    return _rule("format", not problems, len(problems), 0, "problems", detail)


def _launch_rules(rows, summary, lookup):
    t0 = rows[0, 0]
    lo, hi = C.GTOC4_LAUNCH_MIN_MJD, C.GTOC4_LAUNCH_MAX_MJD
    near = lo if t0 - lo < hi - t0 else hi
    out = [_rule("launch_window", lo < t0 < hi, t0, near, "MJD",
                 f"launch at MJD {t0:.6f}, window ({lo}, {hi}) exclusive, {min(t0 - lo, hi - t0):.3f} d from its nearer end")]
    try:
        r_e, v_e = (np.asarray(x, dtype=float).reshape(3) for x in lookup(EARTH, t0))
    except KeyError as exc:
        why = f"no EARTH state from the body lookup: {_why(exc)}"
        return out + [_rule(n, False, math.inf, lim, u, why) for n, lim, u in
                      (("launch_position", C.GTOC4_POS_TOL_KM, "km"), ("launch_vinf", C.GTOC4_VINF_MAX_KMS, "km/s"),
                       ("launch_vinf_summary", VINF_MATCH_TOL_KMS, "km/s"))] + [_launch_mass(rows)]
    dr = float(np.linalg.norm(rows[0, 1:4] - r_e))
    vinf = rows[0, 4:7] - v_e
    vmag = float(np.linalg.norm(vinf))
    where = f"{_line(0)}, MJD {t0:.6f}, EARTH"
    out.append(_rule("launch_position", dr <= C.GTOC4_POS_TOL_KM, dr, C.GTOC4_POS_TOL_KM, "km", where))
    out.append(_launch_mass(rows))
    out.append(_rule("launch_vinf", vmag <= C.GTOC4_VINF_MAX_KMS, vmag, C.GTOC4_VINF_MAX_KMS, "km/s", where))
    dv = float(np.linalg.norm(np.asarray(summary["launch"]["vinf_kms"], dtype=float) - vinf))
    out.append(_rule("launch_vinf_summary", dv <= VINF_MATCH_TOL_KMS, dv, VINF_MATCH_TOL_KMS, "km/s",
                     f"summary launch.vinf_kms vs v - v_Earth of {_line(0)}: ({', '.join(f'{x:.9f}' for x in vinf)}) km/s"))
    return out


def _launch_mass(rows):
    dm = abs(rows[0, 7] - C.GTOC4_M0_KG)
    return _rule("launch_mass", dm <= MASS_MATCH_TOL_KG, dm, MASS_MATCH_TOL_KG, "kg",
                 f"|m - {C.GTOC4_M0_KG:g} kg| at {_line(0)} (m = {float(rows[0, 7])!r} kg)")


def _row_rules(rows):
    t = rows[:, 0]
    tn = np.linalg.norm(rows[:, 8:11], axis=1)
    i = int(np.argmax(tn))
    lim = C.GTOC4_TMAX_N
    out = [_rule("thrust", tn[i] <= lim * (1.0 + THRUST_REL_TOL), tn[i], lim, "N",
                 f"largest |T| at {_line(i)}, MJD {t[i]:.6f} (relative tolerance {THRUST_REL_TOL:g})")]
    j = int(np.argmin(rows[:, 7]))
    out.append(_rule("mass", rows[j, 7] >= C.GTOC4_MDRY_KG, rows[j, 7], C.GTOC4_MDRY_KG, "kg",
                     f"least mass at {_line(j)}, MJD {t[j]:.6f} (must stay >= the limit)"))
    if len(rows) > 1:
        d = np.diff(t)
        k = int(np.argmax(d))
        out.append(_rule("spacing", d[k] <= 1.0 + SPACING_TOL_DAYS, d[k], 1.0, "d",
                         f"widest gap {_line(k)} -> {_line(k + 1)}, MJD {t[k]:.6f} -> {t[k + 1]:.6f} (tolerance {SPACING_TOL_DAYS:g} d)"))
    else:
        out.append(_rule("spacing", True, 0.0, 1.0, "d", "a single row"))
    return out


def _event_rules(rows, events, event_rows, lookup):
    fly = [(0.0, "no flybys")]
    rv_pos, rv_vel = (math.inf, "no rendezvous event"), (math.inf, "no rendezvous event")
    for k, (ev, i) in enumerate(zip(events, event_rows)):
        where = f"events[{k}] {ev['kind']} {ev['body']} at MJD {ev['mjd']:.6f}"
        if i is None:
            res = [(math.inf, f"{where}: no row at the event epoch")] * 2
        else:
            try:
                r_b, v_b = (np.asarray(x, dtype=float).reshape(3) for x in lookup(ev["body"], ev["mjd"]))
            except KeyError as exc:
                res = [(math.inf, f"{where}: {_why(exc)}")] * 2
            else:
                where = f"{where}, {_line(i)}"
                res = [(float(np.linalg.norm(rows[i, 1:4] - r_b)), where), (float(np.linalg.norm(rows[i, 4:7] - v_b)), where)]
        if k == len(events) - 1 and ev["kind"] == "rendezvous":
            rv_pos, rv_vel = res
        else:
            fly.append(res[0])
    worst_fly = max(fly[1:], key=lambda x: x[0]) if len(fly) > 1 else fly[0]
    n_fly = len(fly) - 1
    ptol, vtol = C.GTOC4_POS_TOL_KM, C.GTOC4_VEL_TOL_KMS
    return [_rule("flyby_position", worst_fly[0] <= ptol, worst_fly[0], ptol, "km",
                  f"farthest of {n_fly} flybys: {worst_fly[1]}" if n_fly else worst_fly[1]),
            _rule("rendezvous_position", rv_pos[0] <= ptol, rv_pos[0], ptol, "km", rv_pos[1]),
            _rule("rendezvous_velocity", rv_vel[0] <= vtol, rv_vel[0], vtol, "km/s", rv_vel[1])]


def _sequence_rules(rows, summary, events, lookup):
    t0 = rows[0, 0]
    if events:
        dur = events[-1]["mjd"] - t0
        dur_rule = _rule("duration", dur < C.GTOC4_MAX_DURATION_DAYS, dur, C.GTOC4_MAX_DURATION_DAYS, "d",
                         f"rendezvous MJD {events[-1]['mjd']:.6f} - launch MJD {t0:.6f} (must be below the limit)")
    else:
        dur_rule = _rule("duration", False, math.inf, C.GTOC4_MAX_DURATION_DAYS, "d", "no events")
    problems, seen = [], {}
    for k, ev in enumerate(events):
        body = ev["body"]
        if body.upper() == EARTH:
            problems.append(f"events[{k}] is EARTH, expected an asteroid")
        elif body in seen:
            problems.append(f"events[{k}] {body} repeats events[{seen[body]}]")
        else:
            seen[body] = k
            try:
                lookup(body, ev["mjd"])
            except KeyError as exc:
                problems.append(f"events[{k}]: {_why(exc)}")
    detail = "; ".join(problems[:3]) + (f"; and {len(problems) - 3} more" if len(problems) > 3 else "")
    return [dur_rule, _rule("sequence", not problems, len(problems), 0, "problems",
                            detail or f"{len(seen)} distinct asteroids, none twice, no EARTH")]


def _dynamics_rules(rows, info):
    names = (("dynamics_position", slice(0, 3), DYN_POS_TOL_KM, "km"),
             ("dynamics_velocity", slice(3, 6), DYN_VEL_TOL_KMS, "km/s"),
             ("dynamics_mass", slice(6, 7), DYN_MASS_TOL_KG, "kg"))
    if len(rows) < 2:
        return [_rule(n, True, 0.0, tol, u, "a single row: no interval") for n, _, tol, u in names]
    ends, nsub = integrate.propagate_intervals(rows)
    info["intervals"] = len(ends)
    info["rk4_substeps"] = int(nsub.sum())
    info["integrator"] = integrate.describe()
    miss = ends - rows[1:, 1:8]
    t = rows[:, 0]
    out = []
    for name, cols, tol, unit in names:
        err = np.linalg.norm(miss[:, cols], axis=1)
        k = int(np.argmax(err))
        out.append(_rule(name, err[k] <= tol, err[k], tol, unit,
                         f"interval {_line(k)} -> {_line(k + 1)}, MJD {t[k]:.6f} -> {t[k + 1]:.6f} ({nsub[k]} RK4 substeps)"))
    return out


# ---------------------------------------------------------------------------------------------- entry


def _event_rows(t, events):
    """For each event, the index of the first row at its epoch (within EPOCH_TOL_DAYS), or None."""
    out = []
    for ev in events:
        d = np.abs(t - ev["mjd"])
        i = int(np.argmax(d <= EPOCH_TOL_DAYS)) if len(t) else 0
        out.append(i if len(t) and d[i] <= EPOCH_TOL_DAYS else None)
    return out


def validate_solution(solution_or_directory, *, body_lookup=None) -> ValidationReport:
    """Check a solution against every GTOC4 rule and against its own dynamics.

    solution_or_directory: a :class:`Solution` or a directory path (read with :func:`read_solution`,
    which raises InputError on a malformed file). body_lookup: ``callable(name, mjd) -> (r_km (3,),
    v_kms (3,))`` raising KeyError for an unknown name; default: the GTOC4 asteroids and Earth from
    the validator's own Kepler solution. Returns a :class:`ValidationReport` (never raises on a rule;
    a summary without the keys of the format raises InputError).
    """
    sol = solution_or_directory
    if not isinstance(sol, Solution):
        sol = read_solution(Path(sol))
    lookup = gtoc4_lookup() if body_lookup is None else body_lookup
    rows = np.asarray(sol.rows, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != 11 or len(rows) < 1:
        raise ValueError(f"solution rows: expected shape (n >= 1, 11), got {rows.shape}")
    summary = sol.summary
    problem = summary_problems(summary)
    if problem:
        raise InputError(f"summary: {problem}")
    events = list(summary["events"])
    event_rows = _event_rows(rows[:, 0], events)
    info = {"K": len(events), "flybys": max(len(events) - 1, 0), "rows": len(rows), "final_mass_kg": float(rows[-1, 7])}
    rules = [_format_rule(rows, summary, events, event_rows)]
    rules += _launch_rules(rows, summary, lookup)
    rules += _row_rules(rows)
    rules += _event_rules(rows, events, event_rows, lookup)
    rules += _sequence_rules(rows, summary, events, lookup)
    rules += _dynamics_rules(rows, info)
    source = str(sol.directory) if sol.directory is not None else ""
    return ValidationReport(all(r.ok for r in rules), tuple(rules), source, info)
