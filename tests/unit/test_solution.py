"""Solution files and the independent validator (kust.solution).

The trajectories here are real: launched from Earth, integrated by scipy's DOP853 at rtol 1e-12 with the
thrust linear in time between rows, sampled at most a day apart. Real asteroids will not be hit by them,
so the events are on synthetic bodies placed near the trajectory (injected through ``body_lookup``, or
written as an asteroid file for the command line).
"""

import json
import math
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from kust import bodies
from kust import constants as C
from kust.cli import main as kust_main
from kust.elements import state_to_elements
from kust.errors import InputError
from kust.solution import COLUMNS, Solution, read_solution, validate_solution, write_solution
from kust.solution.ephemeris import EARTH, Gtoc4Ephemeris, eccentric_anomaly, gtoc4_lookup
from kust.solution.integrate import _LinearThrust, propagate_intervals

C_MS = C.GTOC4_ISP_S * C.G0
ALL_RULES = ("format", "launch_window", "launch_position", "launch_mass", "launch_vinf", "launch_vinf_summary", "thrust",
             "mass", "spacing", "flyby_position", "rendezvous_position", "rendezvous_velocity", "duration", "sequence",
             "dynamics_position", "dynamics_velocity", "dynamics_mass")

# ---------------------------------------------------------------------------------------------- building trajectories


def _rhs(t, y, t0, dt, h):
    thrust = t0 + dt * (t / h)
    r = y[:3]
    rn = math.sqrt(r @ r)
    acc = -C.MU_SUN * r / rn ** 3 + 1e-3 * thrust / y[6]
    return np.concatenate([y[3:6], acc, [-math.sqrt(thrust @ thrust) / C_MS]])


def _segment(y0, thrust0, thrust1, days, step):
    n = max(1, math.ceil(days / step - 1e-9))
    ts = np.linspace(0.0, days * C.DAY, n + 1)
    t0, t1 = np.asarray(thrust0, float), np.asarray(thrust1, float)
    sol = solve_ivp(_rhs, (0.0, ts[-1]), y0, method="DOP853", t_eval=ts, rtol=1e-12, atol=[1e-6] * 3 + [1e-12] * 3 + [1e-9],
                    args=(t0, t1 - t0, ts[-1]))
    assert sol.success, sol.message
    s = (ts / ts[-1])[:, None]
    return ts / C.DAY, sol.y.T, t0 + (t1 - t0) * s


@dataclass
class Built:
    rows: np.ndarray
    summary: dict
    bodies: dict  # name -> list of (mjd, r, v): the synthetic bodies at their events

    def lookup(self):
        default = gtoc4_lookup()
        table = self.bodies

        def lookup(name, mjd):
            if name in table:
                ref, r, v = min(table[name], key=lambda b: abs(b[0] - mjd))
                return r + v * (mjd - ref) * C.DAY, v  # only ever asked at the event epoch
            return default(name, mjd)

        return lookup

    def solution(self):
        return Solution(self.rows.copy(), json.loads(json.dumps(self.summary)))

    def validate(self, **kw):
        return validate_solution(self.solution(), body_lookup=self.lookup(), **kw)


TA, TB, TC = (0.06, -0.08, 0.02), (-0.05, 0.09, -0.03), (0.10, 0.05, 0.0)
EVENTS = ((12.0, "SYN-A", "flyby", 300.0, 0.0), (30.0, "SYN-B", "flyby", 500.0, 2e-3), (60.0, "SYN-C", "rendezvous", 200.0, 4e-4))


def build(mjd0=59000.0, vinf=(1.2, -0.6, 0.3), m0=1500.0, dr0=(0.0, 0.0, 0.0), segments=((30.0, TA, TA), (30.0, TB, TC)),
          step=0.5, events=EVENTS) -> Built:
    """Launch from Earth, fly the thrust segments (days, T_start, T_end) or (days, f(y) -> (T_start, T_end)),
    and put a synthetic body at each event (day, name, kind, position offset km, velocity offset km/s)."""
    r_e, v_e = (x[0] for x in bodies.state(EARTH, mjd0))
    y = np.concatenate([r_e + np.asarray(dr0), v_e + np.asarray(vinf), [m0]])
    parts, t = [], mjd0
    for days, *thrust in segments:
        t0, t1 = thrust[0](y) if callable(thrust[0]) else thrust
        d, states, tn = _segment(y, t0, t1, days, step)
        parts.append(np.column_stack([t + d, states, tn]))
        y, t = states[-1], t + d[-1]
    rows = np.vstack(parts)  # each segment boundary is two rows: same epoch and state, the thrust jumps
    table, evs = {}, []
    rng = np.random.default_rng(7)
    for day, name, kind, dpos, dvel in events:
        i = int(np.argmin(np.abs(rows[:, 0] - (mjd0 + day))))
        u = rng.normal(size=(2, 3))
        u /= np.linalg.norm(u, axis=1)[:, None]
        table.setdefault(name, []).append((rows[i, 0], rows[i, 1:4] + dpos * u[0], rows[i, 4:7] + dvel * u[1]))
        evs.append({"body": name, "mjd": float(rows[i, 0]), "kind": kind})
    summary = {"format": "kust.solution/1", "K": len(evs), "flybys": len(evs) - 1, "final_mass_kg": float(rows[-1, 7]),
               "launch": {"mjd": mjd0, "vinf_kms": (rows[0, 4:7] - v_e).tolist()}, "events": evs, "dropped": []}
    return Built(rows, summary, table)


def failed(report):
    return set(report.failed)


@pytest.fixture(scope="module")
def short():
    return build()


def _along_velocity(thrust_n, sign):
    return lambda y: (sign * thrust_n * y[3:6] / np.linalg.norm(y[3:6]),) * 2


@pytest.fixture(scope="module")
def long_burn():
    """Ten years (3600 d), 15 000 rows, 0.1 N along or against the velocity in 100-day segments: the mass
    falls below 500 kg and every other rule holds."""
    segs = tuple((100.0, _along_velocity(0.1, 1.0 if k % 2 == 0 else -1.0)) for k in range(36))
    ev = ((500.0, "SYN-L1", "flyby", 100.0, 0.0), (1500.0, "SYN-L2", "flyby", 100.0, 0.0), (3600.0, "SYN-L3", "rendezvous", 100.0, 1e-4))
    return build(segments=segs, step=100.0 / 417, events=ev)


# ---------------------------------------------------------------------------------------------- the valid trajectory


def test_a_real_trajectory_passes_every_rule_with_margins(short):
    rep = short.validate()
    assert rep.ok, rep.format()
    assert tuple(r.name for r in rep.rules) == ALL_RULES
    r = {x.name: x for x in rep.rules}
    assert r["dynamics_position"].worst < 1e-3 and r["dynamics_velocity"].worst < 1e-10 and r["dynamics_mass"].worst < 1e-7
    assert r["launch_position"].worst < 1e-3  # the validator's Earth vs kust.bodies' Earth
    assert abs(r["rendezvous_position"].worst - 200.0) < 1e-6 and abs(r["rendezvous_velocity"].worst - 4e-4) < 1e-12
    assert abs(r["flyby_position"].worst - 500.0) < 1e-6 and "SYN-B" in r["flyby_position"].detail
    assert r["spacing"].worst == pytest.approx(0.5)
    assert math.isclose(r["thrust"].worst, np.linalg.norm(TC)) and "line" in r["thrust"].detail
    assert rep.info["rows"] == len(short.rows) == 122
    text = rep.format()
    assert len(text.splitlines()) == len(ALL_RULES) + 2 and text.endswith(f"all {len(ALL_RULES)} rules pass")


# ---------------------------------------------------------------------------------------------- each rule, broken alone


def _tampered(short, fn):
    b = Built(short.rows.copy(), json.loads(json.dumps(short.summary)), {k: list(v) for k, v in short.bodies.items()})
    fn(b)
    return b


def _set(path, value):
    def fn(b):
        d = b.summary
        for key in path[:-1]:
            d = d[key]
        d[path[-1]] = value(d[path[-1]]) if callable(value) else value
    return fn


def _drop_rows(*idx):
    def fn(b):
        b.rows = np.delete(b.rows, idx, axis=0)
    return fn


def _extended(rows, days=0.5):
    d, states, tn = _segment(rows[-1, 1:8], rows[-1, 8:11], rows[-1, 8:11], days, days)
    return np.vstack([rows, np.column_stack([rows[-1, 0] + d, states, tn])[1:]])


def _bump(i, col, by):
    def fn(b):
        b.rows[i, col] += by
    return fn


def _move_body(name, dpos=0.0, dvel=0.0):
    def fn(b):
        (ref, r, v), = b.bodies[name]
        b.bodies[name] = [(ref, r + np.array([dpos, 0.0, 0.0]), v + np.array([0.0, dvel, 0.0]))]
    return fn


def _rename(k, new):
    def fn(b):
        old = b.summary["events"][k]["body"]
        b.summary["events"][k]["body"] = new
        b.bodies.setdefault(new, []).extend(b.bodies.pop(old))
    return fn


TAMPER = {
    "format: K": (_set(("K",), 4), {"format"}),
    "format: flybys": (_set(("flybys",), 1), {"format"}),
    "format: final mass": (_set(("final_mass_kg",), lambda m: m + 0.01), {"format"}),
    "format: last event a flyby": (_set(("events", 2, "kind"), "flyby"), {"format", "rendezvous_position", "rendezvous_velocity"}),
    "format: launch epoch": (_set(("launch", "mjd"), lambda t: t - 0.25), {"format"}),
    "format: event off the rows": (_set(("events", 0, "mjd"), lambda t: t + 0.1), {"format", "flyby_position"}),
    "format: rows after the rendezvous": (lambda b: setattr(b, "rows", _extended(b.rows)), {"format"}),
    "launch_vinf_summary": (_set(("launch", "vinf_kms", 1), lambda x: x + 1e-4), {"launch_vinf_summary"}),
    "spacing": (_drop_rows(5, 6), {"spacing"}),
    "flyby_position": (_move_body("SYN-A", dpos=1500.0), {"flyby_position"}),
    "rendezvous_position": (_move_body("SYN-C", dpos=1500.0), {"rendezvous_position"}),
    "rendezvous_velocity": (_move_body("SYN-C", dvel=1.5e-3), {"rendezvous_velocity"}),
    "sequence: repeat": (_rename(1, "SYN-A"), {"sequence"}),
    "sequence: EARTH": (lambda b: b.summary["events"][1].update(body="EARTH"), {"sequence", "flyby_position"}),
    "sequence: unknown": (lambda b: b.summary["events"][1].update(body="NOT-A-BODY"), {"sequence", "flyby_position"}),
    "dynamics_position": (_bump(40, 1, 1.5), {"dynamics_position"}),
    "dynamics_velocity": (_bump(40, 5, 1.5e-5), {"dynamics_velocity"}),
    "dynamics_mass": (_bump(40, 7, 2e-3), {"dynamics_mass"}),
    "dynamics at a thrust jump": (_bump(61, 2, 5.0), {"dynamics_position"}),
}


@pytest.mark.parametrize("case", sorted(TAMPER))
def test_tampering_one_value_breaks_that_rule_only(short, case):
    fn, expected = TAMPER[case]
    rep = _tampered(short, fn).validate()
    assert failed(rep) == expected, rep.format()
    assert not rep.ok


BUILT_BREAKS = {
    "launch_window": (dict(mjd0=57000.0), "launch_window"),
    "launch_position": (dict(dr0=(1200.0, 0.0, 0.0)), "launch_position"),
    "launch_mass": (dict(m0=1490.0), "launch_mass"),
    "launch_vinf": (dict(vinf=(3.5, -1.8, 0.9)), "launch_vinf"),
    "thrust": (dict(segments=((30.0, TA, TA), (30.0, TB, (0.135, 0.0015, 0.0)))), "thrust"),
}


@pytest.mark.parametrize("case", sorted(BUILT_BREAKS))
def test_a_trajectory_built_to_break_one_launch_or_thrust_rule_breaks_it_alone(case):
    kw, rule = BUILT_BREAKS[case]
    rep = build(**kw).validate()
    assert failed(rep) == {rule}, rep.format()
    r = rep.rule(rule)
    assert r.worst > r.limit or rule == "launch_window"
    assert r.unit and r.detail


def test_the_mass_rule_on_a_ten_year_15000_row_trajectory_validated_in_seconds(long_burn):
    assert len(long_burn.rows) >= 15000 and long_burn.rows[-1, 0] - long_burn.rows[0, 0] == pytest.approx(3600.0)
    t = time.perf_counter()
    rep = long_burn.validate()
    elapsed = time.perf_counter() - t
    assert failed(rep) == {"mass"}, rep.format()
    assert rep.rule("mass").worst < 500.0 and rep.rule("dynamics_position").worst < 1e-2
    assert rep.info["rk4_substeps"] <= 8 * rep.info["intervals"]  # the work is bounded: a few RK4 substeps per row
    assert elapsed < 10.0, elapsed


def test_the_duration_rule():
    segs = tuple((100.0, _along_velocity(0.03, 1.0 if k % 2 == 0 else -1.0)) for k in range(36)) + ((53.0, (0.0,) * 3, (0.0,) * 3),)
    ev = ((1000.0, "SYN-D1", "flyby", 10.0, 0.0), (3653.0, "SYN-D2", "rendezvous", 10.0, 0.0))
    rep = build(segments=segs, step=1.0, events=ev).validate()
    assert failed(rep) == {"duration"}, rep.format()
    assert rep.rule("duration").worst == pytest.approx(3653.0)


# ---------------------------------------------------------------------------------------------- the integrator


def _close_to_the_sun():
    """0.3 AU perihelion, 1-day rows, thrust ramping through a sign change of two components."""
    rp = 0.3 * C.AU
    v0 = np.array([0.0, math.sqrt(C.MU_SUN * (2 / rp - 1 / (0.8 * C.AU))), 0.5])
    y0 = np.concatenate([[rp, 0.0, 0.0], v0, [1200.0]])
    d, states, tn = _segment(y0, (0.05, 0.1, -0.02), (-0.1, 0.02, 0.05), 6.0, 1.0)
    return np.column_stack([59000.0 + d, states, tn])


def test_halving_the_step_changes_the_result_far_below_the_tolerances(short):
    tol = np.array([1.0] * 3 + [1e-5] * 3 + [1e-3])
    for rows in (short.rows, _close_to_the_sun()):
        one, n1 = propagate_intervals(rows)
        two, n2 = propagate_intervals(rows, refine=2)
        assert (n2 == 2 * n1).all()
        assert (np.abs(one - two) / tol).max() < 1e-3
        assert (np.abs(one - rows[1:, 1:8]) / tol).max() < 1e-2  # and both agree with DOP853


def test_the_integrator_takes_more_substeps_close_to_the_sun():
    rows = _close_to_the_sun()
    ends, n = propagate_intervals(rows)
    assert n.min() >= 32 and propagate_intervals(build().rows)[1].max() <= 16
    miss = np.abs(ends - rows[1:, 1:8])
    assert miss[:, :3].max() < 1e-2 and miss[:, 3:6].max() < 1e-9 and miss[:, 6].max() < 1e-7


def test_mass_loss_is_exact_when_the_thrust_reverses_through_zero():
    thrust = _LinearThrust(np.array([[0.1, 0.0, 0.0], [0.03, 0.04, 0.0]]), np.array([[-0.1, 0.0, 0.0], [0.03, 0.04, 0.0]]))
    assert np.allclose(thrust.norm_integral(1.0), [0.05, 0.05], rtol=1e-14, atol=0)
    assert np.allclose(thrust.norm_integral(0.5), [0.025, 0.025], rtol=1e-14, atol=0)


def test_a_zero_length_interval_carries_the_state_over(short):
    ends, n = propagate_intervals(short.rows)
    jump = int(np.flatnonzero(np.diff(short.rows[:, 0]) == 0)[0])
    assert n[jump] == 0 and (ends[jump] == short.rows[jump, 1:8]).all()


# ---------------------------------------------------------------------------------------------- the ephemerides


def test_the_validators_kepler_solution_agrees_with_kust_bodies_to_a_metre():
    eph = gtoc4_lookup()
    names = list(eph.names)
    for mjd in (54000.0, 57023.0, 59500.25, 61041.0, 64693.5):
        r, v = eph.states(names, np.full(len(names), mjd))
        r_ref, v_ref = bodies.state(names, mjd)
        assert np.abs(r - r_ref).max() < 1e-3 and np.abs(v - v_ref).max() < 1e-9
    r, v = eph(EARTH, 59000.0)
    assert r.shape == v.shape == (3,)
    with pytest.raises(KeyError, match="unknown body"):
        eph("NOT-A-BODY", 59000.0)


def test_keplers_equation_to_machine_precision_up_to_e_0_999():
    rng = np.random.default_rng(3)
    m = rng.uniform(-20, 20, 20000)
    e = np.concatenate([rng.uniform(0, 0.999, 19990), np.full(10, 0.999)])
    ea = eccentric_anomaly(m, e)
    resid = np.remainder(ea - e * np.sin(ea) - m + math.pi, 2 * math.pi) - math.pi
    assert np.abs(resid).max() < 1e-13


# ---------------------------------------------------------------------------------------------- files


def test_write_read_round_trip_is_exact(short, tmp_path):
    rows = short.rows.copy()
    rows[3, 8], rows[4, 9], rows[5, 10] = -0.0, 1e-300, 0.1 + 0.2
    out = write_solution(tmp_path / "odd", rows, short.summary)
    sol = read_solution(out)
    assert sol.directory == out and (sol.rows == rows).all() and np.array_equal(np.signbit(sol.rows), np.signbit(rows))
    assert sol.summary == short.summary
    assert (out / "trajectory.csv").read_text().splitlines()[0] == ",".join(COLUMNS)

    out = write_solution(tmp_path / "sol", short.rows, short.summary)
    rep = validate_solution(out, body_lookup=short.lookup())
    assert rep.ok and rep.source == str(out)
    doc = dict(short.summary, validation=rep.as_dict(), extra={"kept": True})
    write_solution(out, short.rows, doc)
    again = read_solution(out)
    assert again.summary["validation"]["ok"] is True and again.summary["extra"] == {"kept": True}
    assert again.summary["validation"]["rules"][0]["name"] == "format"


@pytest.mark.parametrize("rows, summary, match", [
    (np.zeros((3, 10)), None, "shape"),
    (np.zeros((0, 11)), None, "shape"),
    (np.full((3, 11), np.nan), None, "finite"),
    (None, lambda s: s.pop("events"), "'events': missing"),
    (None, lambda s: s["launch"].update(vinf_kms=[1.0, 2.0]), "launch.vinf_kms"),
    (None, lambda s: s.update(K=3.0), "'K'"),
])
def test_write_rejects_bad_input(short, tmp_path, rows, summary, match):
    s = json.loads(json.dumps(short.summary))
    if summary:
        summary(s)
    with pytest.raises(ValueError, match=match):
        write_solution(tmp_path / "sol", short.rows if rows is None else rows, s)
    assert not (tmp_path / "sol").exists()


def test_write_accepts_numpy_scalars_in_the_summary(short, tmp_path):
    s = dict(short.summary, K=np.int64(3), final_mass_kg=np.float64(short.summary["final_mass_kg"]))
    assert read_solution(write_solution(tmp_path / "s", short.rows, s)).summary == short.summary


@pytest.fixture
def written(short, tmp_path):
    return write_solution(tmp_path / "sol", short.rows, short.summary)


def _edit_line(path, lineno, fn):
    lines = path.read_text().split("\n")
    lines[lineno - 1] = fn(lines[lineno - 1])
    path.write_text("\n".join(lines))


def _fields(i, new):
    def fn(line):
        parts = line.split(",")
        parts[i] = new
        return ",".join(parts)
    return fn


MALFORMED = {
    "bad number": ("trajectory.csv", lambda p: _edit_line(p, 7, _fields(2, "1.2.3")), r"trajectory\.csv:7: field 'y_km': expected a finite number, got '1\.2\.3'"),
    "nan": ("trajectory.csv", lambda p: _edit_line(p, 9, _fields(7, "nan")), r"trajectory\.csv:9: field 'm_kg': expected a finite number"),
    "missing column": ("trajectory.csv", lambda p: _edit_line(p, 1, lambda h: h.replace(",m_kg", "")), r"trajectory\.csv:1: header: .*column 'm_kg' missing"),
    "wrong column count": ("trajectory.csv", lambda p: _edit_line(p, 12, lambda ln: ln.rsplit(",", 1)[0]), r"trajectory\.csv:12: expected 11 fields .* got 10 \(field 'tz_N' missing\)"),
    "extra field": ("trajectory.csv", lambda p: _edit_line(p, 5, lambda ln: ln + ",1.0"), r"trajectory\.csv:5: expected 11 fields .* got 12"),
    "blank line": ("trajectory.csv", lambda p: _edit_line(p, 20, lambda ln: ""), r"trajectory\.csv:20: .*empty line"),
    "missing summary key": ("summary.json", lambda p: p.write_text(json.dumps({k: v for k, v in json.loads(p.read_text()).items() if k != "final_mass_kg"})),
                            r"summary\.json: field 'final_mass_kg': missing \(expected a finite number\)"),
    "bad event kind": ("summary.json", lambda p: p.write_text(p.read_text().replace('"rendezvous"', '"landing"')),
                       r"summary\.json: field 'events\[2\]\.kind': expected 'flyby' or 'rendezvous', got 'landing'"),
    "wrong format": ("summary.json", lambda p: p.write_text(p.read_text().replace("kust.solution/1", "kust.tour/1")), r"summary\.json: field 'format'"),
    "json syntax": ("summary.json", lambda p: p.write_text(p.read_text().replace('"K":', '"K"')), r"summary\.json:\d+: expected JSON"),
    "missing file": ("trajectory.csv", lambda p: p.unlink(), r"trajectory\.csv: no such file"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_input_is_one_line_naming_file_line_and_field(written, case):
    name, spoil, pattern = MALFORMED[case]
    spoil(written / name)
    with pytest.raises(InputError, match=pattern) as exc:
        read_solution(written)
    assert "\n" not in str(exc.value)


def test_an_in_memory_solution_with_a_broken_summary(short):
    with pytest.raises(InputError, match="summary: field 'launch': missing"):
        validate_solution(Solution(short.rows, {k: v for k, v in short.summary.items() if k != "launch"}))


def test_not_a_directory(tmp_path):
    with pytest.raises(InputError, match="expected a solution directory"):
        read_solution(tmp_path / "nowhere")


# ---------------------------------------------------------------------------------------------- the command


def _asteroid_file(built, path):
    """The synthetic bodies as a GTOC4-format asteroid file (osculating elements at their event epochs)."""
    lines = []
    deg = 180.0 / math.pi
    for name, entries in built.bodies.items():
        (mjd, r, v), = entries
        el = state_to_elements(r, v, C.MU_SUN)
        e, nu = el["e"][0], el["nu"][0]
        ea = 2.0 * math.atan2(math.sqrt(1 - e) * math.sin(nu / 2), math.sqrt(1 + e) * math.cos(nu / 2))
        vals = (mjd, el["a"][0] / C.AU, e, el["i"][0] * deg, el["lan"][0] * deg, el["argp"][0] * deg, (ea - e * math.sin(ea)) * deg)
        lines.append(f"'{name}' " + " ".join(repr(float(x)) for x in vals))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_cli_exit_codes_and_json(short, tmp_path, capsys):
    good = write_solution(tmp_path / "good", short.rows, short.summary)
    ast = _asteroid_file(short, tmp_path / "synthetic.txt")
    assert kust_main(["validate", str(good), "--bodies", str(ast)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 1 + len(ALL_RULES) + 1 and out[-1] == f"all {len(ALL_RULES)} rules pass"
    assert all(f" {name} " in line and " PASS " in line for name, line in zip(ALL_RULES, out[1:]))

    assert kust_main(["validate", str(good), "--bodies", str(ast), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is True and [r["name"] for r in doc["rules"]] == list(ALL_RULES)
    assert all(set(r) == {"name", "ok", "worst", "limit", "unit", "detail"} for r in doc["rules"])

    # the shipped asteroids do not hold the synthetic bodies: the sequence and event rules fail, exit 1
    assert kust_main(["validate", str(good)]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "rules fail: " in out.splitlines()[-1] and "sequence" in out.splitlines()[-1]

    bad = shutil.copytree(good, tmp_path / "bad")
    _edit_line(bad / "trajectory.csv", 30, _fields(7, "1500.0"))
    assert kust_main(["validate", str(bad), "--bodies", str(ast), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is False and doc["failed"] == ["dynamics_mass"]

    _edit_line(bad / "trajectory.csv", 30, _fields(1, "x"))
    assert kust_main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "trajectory.csv:30: field 'x_km': expected a finite number, got 'x'" in err


def test_cli_as_a_process(short, tmp_path):
    good = write_solution(tmp_path / "good", short.rows, short.summary)
    ast = _asteroid_file(short, tmp_path / "synthetic.txt")
    res = subprocess.run([sys.executable, "-m", "kust", "validate", str(good), "--bodies", str(ast)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    res = subprocess.run([sys.executable, "-m", "kust", "validate", str(tmp_path / "nowhere")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "expected a solution directory" in res.stderr
