"""One-page HTML report of a run: ``write_report(run_dir) -> Path`` and ``kust report DIR``.

The page (``DIR/report.html``) shows the summary (K, final mass, launch, duration, largest thrust, wall
time when known), the plots of ``DIR/plots`` (made by :func:`kust.plot.plot_run` unless told not to), the
event table (body, epoch, mass, miss distance, relative speed, thrust margin on the leg before the
event), the independent validation rule by rule (:func:`kust.solution.validate_solution`), the
conversion's stages, the bush and whatever a run summary (``DIR/summary.json`` beside ``solution/``) holds:
timings, message counts, and so on.

Every number shown is in the JSON block ``<script type="application/json" id="kust-summary">`` and on its
element as ``data-key`` / ``data-value`` (the value unrounded), so a test or a script can compare the page
with the files. Plain HTML and a little CSS; the images are relative links to ``plots/*.png``.
"""

from __future__ import annotations

import html
import json
import math
import re
from pathlib import Path

import numpy as np

from . import constants as C
from .errors import InputError

REPORT = "report.html"
FORMATS = {"kg": "{:.3f}", "mjd": "{:.4f}", "days": "{:.3f}", "N": "{:.5f}", "km": "{:.4g}", "km/s": "{:.4f}",
           "s": "{:.2f}", "count": "{:d}"}
"""How each kind of number is written on the page (always the same way for the same unit)."""
PLOT_CAPTIONS = {
    "trajectory.png": "Trajectory in the ecliptic plane (AU) with Earth's orbit, the asteroids visited and the thrust direction",
    "thrust_mass.png": "Thrust magnitude (N) and mass (kg) against time; Tmax = 0.135 N and the 500 kg dry mass",
    "stage_thrust.png": "Thrust at the end of each continuation stage",
    "residuals.png": "Residual norm of every Newton and continuation step",
    "bush.png": "The bush per stage: children generated and kept, best K, distinct launch dates",
}
MAX_RUN_ROWS = 300

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 1.5em auto; max-width: 1150px; color: #222; padding: 0 1em; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; } h2 { font-size: 1.15em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
th, td { border: 1px solid #ddd; padding: 0.2em 0.6em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; } td.num { text-align: right; font-variant-numeric: tabular-nums; font-family: ui-monospace, monospace; }
.pass { color: #17692c; font-weight: 600; } .fail { color: #b00020; font-weight: 600; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; } figcaption { font-size: 0.85em; color: #555; }
.muted { color: #777; font-size: 0.85em; }
"""


def fmt(value, unit) -> str:
    """A number as the page writes it (:data:`FORMATS`); None, NaN and inf as words."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if unit == "count":
        return FORMATS["count"].format(int(value))
    f = FORMATS.get(unit)
    if f is None:
        return f"{value:.6g}" if isinstance(value, float) else str(value)
    return f.format(float(value))


class _Page:
    """Collects HTML and the numbers shown, keyed as in the JSON block."""

    def __init__(self):
        self.parts: list[str] = []
        self.values: dict = {}

    def num(self, key, value, unit, cls="num", tag="td") -> str:
        """An element showing ``value``, with its key and unrounded value as data attributes."""
        shown = fmt(value, unit)
        raw = "" if value is None else (repr(float(value)) if isinstance(value, float) else str(value))
        self.set(key, value)
        return (f'<{tag} class="{cls}" data-key="{html.escape(key)}" data-value="{html.escape(raw)}" '
                f'data-unit="{html.escape(unit)}">{html.escape(shown)}</{tag}>')

    def add(self, text: str):
        self.parts.append(text)

    def set(self, key: str, value):
        """Store ``value`` at the JSON pointer ``key`` (RFC 6901, "/events/1/mjd") of the JSON block; containers
        that do not exist yet are made (a list where the next token is a number); non-finite numbers become strings."""
        if isinstance(value, float) and not math.isfinite(value):
            value = str(value)
        toks = [t.replace("~1", "/").replace("~0", "~") for t in key.split("/")[1:]]
        node = self.values
        for n, tok in enumerate(toks):
            last = n == len(toks) - 1
            if isinstance(node, list):
                i = int(tok)
                while len(node) <= i:
                    node.append(None)
                if last:
                    node[i] = value
                else:
                    if node[i] is None:
                        node[i] = [] if toks[n + 1].isdigit() else {}
                    node = node[i]
            elif last:
                node[tok] = value
            else:
                node = node.setdefault(tok, [] if toks[n + 1].isdigit() else {})


def pointer(*tokens) -> str:
    """The JSON pointer of a path of keys and indices."""
    return "".join("/" + str(t).replace("~", "~0").replace("/", "~1") for t in tokens)


def lookup_pointer(doc, key: str):
    """The value at a JSON pointer of the page's JSON block (for readers of the page)."""
    for tok in key.split("/")[1:]:
        tok = tok.replace("~1", "/").replace("~0", "~")
        doc = doc[int(tok)] if isinstance(doc, list) else doc[tok]
    return doc


def _e(x) -> str:
    return html.escape(str(x))


# ---------------------------------------------------------------------------------------------- content
def event_table(sol, lookup=None) -> list:
    """Per event of a solution: index, body, kind, epoch, days from launch, mass at the event row, the miss
    distance and relative speed to the body (the validator's ephemeris), and the thrust margin
    Tmax - max |T| over the leg ending there. The launch comes first (body EARTH, its |v_inf|)."""
    from .solution.ephemeris import gtoc4_lookup

    lookup = lookup or gtoc4_lookup()
    rows = np.asarray(sol.rows, dtype=float)
    t = rows[:, 0]
    tn = np.linalg.norm(rows[:, 8:11], axis=1)
    launch = sol.summary["launch"]
    out = [{"index": 0, "body": "EARTH", "kind": "launch", "mjd": float(rows[0, 0]), "days": 0.0, "mass_kg": float(rows[0, 7]),
            "vinf_kms": float(np.linalg.norm(launch["vinf_kms"])), "miss_km": None, "rel_speed_kms": None, "thrust_margin_n": None}]
    prev = 0
    for k, ev in enumerate(sol.summary["events"]):
        i = int(np.argmin(np.abs(t - ev["mjd"])))
        try:
            r_b, v_b = lookup(ev["body"], ev["mjd"])
            miss = float(np.linalg.norm(rows[i, 1:4] - np.asarray(r_b)))
            rel = float(np.linalg.norm(rows[i, 4:7] - np.asarray(v_b)))
        except KeyError:
            miss = rel = None
        leg = tn[prev:i + 1]
        out.append({"index": k + 1, "body": ev["body"], "kind": ev["kind"], "mjd": float(ev["mjd"]), "days": float(ev["mjd"] - rows[0, 0]),
                    "mass_kg": float(rows[i, 7]), "vinf_kms": None, "miss_km": miss, "rel_speed_kms": rel,
                    "thrust_margin_n": float(C.GTOC4_TMAX_N - leg.max()) if len(leg) else None})
        prev = i
    return out


def _flatten(obj, path=(), out=None, depth=0):
    """(path of keys and indices, scalar) pairs of a JSON value; long lists are counted, not expanded."""
    out = [] if out is None else out
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(v, path + (str(k),), out, depth + 1)
    elif isinstance(obj, list):
        if all(not isinstance(x, (dict, list)) for x in obj):
            out.append((path, ", ".join(str(x) for x in obj) if len(obj) <= 12 else f"[{len(obj)} values]"))
        elif len(obj) <= 20 and depth < 4:
            for i, x in enumerate(obj):
                _flatten(x, path + (i,), out, depth + 1)
        else:
            out.append((path, f"[{len(obj)} items]"))
    else:
        out.append((path, obj))
    return out


def _label(path) -> str:
    return "".join(f"[{t}]" if isinstance(t, int) else (f".{t}" if n else t) for n, t in enumerate(path))


def _unit_of(key: str) -> str:
    k = key.lower()
    for suffix, unit in (("_kg", "kg"), ("_s", "s"), ("_n", "N"), ("mjd", "mjd"), ("_days", "days"), ("_kms", "km/s"), ("_km", "km")):
        if k.endswith(suffix):
            return unit
    return ""


def _section_summary(p, sol, inputs, run_summary, bush):
    s = sol.summary if sol is not None else {}
    conv = s.get("conversion", {}) if isinstance(s.get("conversion"), dict) else {}
    rows = [] if sol is None else np.asarray(sol.rows, dtype=float)
    p.add("<h2>Summary</h2><table>")
    if sol is not None:
        tn = float(np.linalg.norm(rows[:, 8:11], axis=1).max())
        items = [("K (asteroids visited, the rendezvous included)", "/summary/K", s["K"], "count"),
                 ("flybys", "/summary/flybys", s["flybys"], "count"),
                 ("final mass, kg", "/summary/final_mass_kg", s["final_mass_kg"], "kg"),
                 ("launch, MJD", "/summary/launch_mjd", s["launch"]["mjd"], "mjd"),
                 ("launch |v_inf|, km/s", "/summary/launch_vinf_kms", float(np.linalg.norm(s["launch"]["vinf_kms"])), "km/s"),
                 ("duration, days", "/summary/duration_days", float(rows[-1, 0] - rows[0, 0]), "days"),
                 ("largest |T| over the rows, N", "/summary/max_thrust_n", tn, "N"),
                 ("trajectory rows", "/summary/rows", len(rows), "count"),
                 ("flybys dropped by the conversion", "/summary/dropped", len(s.get("dropped", [])), "count")]
        if "K_before" in conv:
            items.insert(2, ("asteroids in the impulsive tour", "/summary/K_before", conv["K_before"], "count"))
        if isinstance(conv.get("impulsive_final_mass_kg"), (int, float)):
            items.insert(4, ("final mass of the impulsive tour, kg", "/summary/impulsive_final_mass_kg", conv["impulsive_final_mass_kg"], "kg"))
        if isinstance(conv.get("wall_s"), (int, float)):
            items.append(("conversion wall time, s", "/summary/conversion_wall_s", conv["wall_s"], "s"))
    else:
        items = []
    if bush is not None and isinstance(bush.get("wall_s"), (int, float)):
        items.append(("bush wall time, s", "/summary/bush_wall_s", bush["wall_s"], "s"))
    if isinstance(run_summary, dict):
        for key in ("wall_s", "elapsed_s", "wall_time_s"):
            if isinstance(run_summary.get(key), (int, float)) and not isinstance(run_summary.get(key), bool):
                items.append(("run wall time, s", "/summary/run_wall_s", run_summary[key], "s"))
                break
    if not items:
        p.add('<tr><td>no solution in this run folder</td></tr>')
    for label, key, value, unit in items:
        p.add(f"<tr><th>{_e(label)}</th>{p.num(key, value, unit)}</tr>")
    p.add("</table>")
    for d in s.get("dropped", []) if sol is not None else []:
        p.add(f'<p class="muted">dropped {_e(d.get("body"))} (MJD {_e(fmt(d.get("mjd"), "mjd"))}): {_e(d.get("reason", ""))}</p>')


def _section_plots(p, plots_dir: Path, run_dir: Path):
    pngs = sorted(plots_dir.glob("*.png")) if plots_dir.is_dir() else []
    if not pngs:
        return
    order = list(PLOT_CAPTIONS)
    pngs.sort(key=lambda q: (order.index(q.name) if q.name in order else len(order), q.name))
    p.add("<h2>Plots</h2>")
    for n, q in enumerate(pngs):
        rel = q.relative_to(run_dir).as_posix() if q.is_relative_to(run_dir) else q.as_uri()
        cap = PLOT_CAPTIONS.get(q.name) or (f"Residuals of shooting task {q.stem[len('residuals_'):]}" if q.stem.startswith("residuals_") else q.stem)
        p.set(f"/plots/{n}", rel)
        p.add(f'<figure><img src="{_e(rel)}" alt="{_e(cap)}"><figcaption>{_e(cap)}</figcaption></figure>')


def _section_events(p, events):
    p.add("<h2>Events</h2><table><tr><th>#</th><th>body</th><th>kind</th><th>epoch, MJD</th><th>days from launch</th>"
          "<th>mass, kg</th><th>miss distance, km</th><th>relative speed, km/s</th><th>launch |v_inf|, km/s</th>"
          "<th>thrust margin on the leg, N</th></tr>")
    for ev in events:
        k = ev["index"]
        pre = f"/events/{k}"
        cells = [p.num(f"{pre}/index", k, "count"), f"<td>{_e(ev['body'])}</td>", f"<td>{_e(ev['kind'])}</td>",
                 p.num(f"{pre}/mjd", ev["mjd"], "mjd"), p.num(f"{pre}/days", ev["days"], "days"),
                 p.num(f"{pre}/mass_kg", ev["mass_kg"], "kg"), p.num(f"{pre}/miss_km", ev["miss_km"], "km"),
                 p.num(f"{pre}/rel_speed_kms", ev["rel_speed_kms"], "km/s"), p.num(f"{pre}/vinf_kms", ev["vinf_kms"], "km/s"),
                 p.num(f"{pre}/thrust_margin_n", ev["thrust_margin_n"], "N")]
        p.set(f"{pre}/body", ev["body"])
        p.set(f"{pre}/kind", ev["kind"])
        p.add("<tr>" + "".join(cells) + "</tr>")
    p.add("</table>")


def _section_validation(p, report):
    verdict = "every rule passes" if report.ok else f"{len(report.failed)} rule(s) fail: {', '.join(report.failed)}"
    p.set("/validation/ok", bool(report.ok))
    p.add(f'<h2>Validation</h2><p class="{"pass" if report.ok else "fail"}" data-key="/validation/ok" '
          f'data-value="{str(report.ok).lower()}">{_e(verdict)}</p>')
    p.add("<table><tr><th>rule</th><th>result</th><th>worst</th><th>limit</th><th>unit</th><th>where</th></tr>")
    for i, r in enumerate(report.rules):
        d = r.as_dict()
        pre = f"/validation/rules/{i}"
        for key in ("name", "ok", "unit", "detail"):
            p.set(f"{pre}/{key}", d.get(key))
        worst = d["worst"] if isinstance(d["worst"], (int, float)) else None
        limit = d["limit"] if isinstance(d["limit"], (int, float)) else None
        p.add(f'<tr><td>{_e(r.name)}</td><td class="{"pass" if r.ok else "fail"}">{"PASS" if r.ok else "FAIL"}</td>'
              f'{p.num(pre + "/worst", worst, "g")}{p.num(pre + "/limit", limit, "g")}'
              f'<td>{_e(d.get("unit", ""))}</td><td class="muted">{_e(d.get("detail", ""))}</td></tr>')
    p.add("</table>")


def _section_stages(p, conv):
    stages = conv.get("stages") if isinstance(conv, dict) else None
    if not isinstance(stages, list) or not stages:
        return
    p.add("<h2>Conversion stages</h2><table><tr><th>stage</th><th>parameter</th><th>start</th><th>reached</th><th>target</th>"
          "<th>result</th><th>steps</th><th>Newton iterations</th><th>wall, s</th><th>message</th></tr>")
    for k, s in enumerate(stages):
        if not isinstance(s, dict):
            continue
        pre = f"/stages/{k}"
        ok = bool(s.get("success"))
        p.add(f'<tr><td>{_e(s.get("name", ""))}</td><td>{_e(s.get("param", ""))}</td>{p.num(pre + "/start", s.get("start"), "g")}'
              f'{p.num(pre + "/reached", s.get("reached"), "g")}{p.num(pre + "/target", s.get("target"), "g")}'
              f'<td class="{"pass" if ok else "fail"}">{"ok" if ok else "stopped"}</td>{p.num(pre + "/n_steps", s.get("n_steps"), "count")}'
              f'{p.num(pre + "/nit", s.get("nit"), "count")}{p.num(pre + "/wall_s", s.get("wall_s"), "s")}'
              f'<td class="muted">{_e(s.get("message", ""))}</td></tr>')
    p.add("</table>")


def _section_bush(p, bush):
    if bush is None:
        return
    from .plot.data import bush_series

    ser = bush_series(bush)
    best = bush.get("best") or []
    p.add("<h2>Bush</h2><table>")
    p.add(f'<tr><th>profile</th><td>{_e(bush.get("profile", ""))}</td></tr>')
    p.add(f"<tr><th>stages</th>{p.num('/bush/stages', len(ser['grow']), 'count')}</tr>")
    if ser["grow"]:
        p.add(f"<tr><th>best K of the kept branches at the last stage</th>{p.num('/bush/last_best_K', ser['grow'][-1]['best_K'], 'count')}</tr>")
    if best and isinstance(best[0], dict) and "K" in best[0]:
        p.add(f"<tr><th>best complete tour: K</th>{p.num('/bush/best_K', best[0]['K'], 'count')}</tr>")
        if isinstance(best[0].get("final_mass_kg"), (int, float)):
            p.add(f"<tr><th>best complete tour: final mass, kg (impulsive)</th>{p.num('/bush/best_mass_kg', best[0]['final_mass_kg'], 'kg')}</tr>")
    p.add("</table>")


def _section_run(p, run_summary, path):
    if run_summary is None:
        return
    p.add(f'<h2>Run summary</h2><p class="muted">from {_e(path.name)}</p><table><tr><th>key</th><th>value</th></tr>')
    if not isinstance(run_summary, dict):
        run_summary = {"value": run_summary}
    pairs = _flatten(run_summary)
    for path, value in pairs[:MAX_RUN_ROWS]:
        key = _label(path)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            unit = _unit_of(str(path[-1]) if path else "") or ("count" if isinstance(value, int) else "g")
            p.add(f"<tr><td>{_e(key)}</td>{p.num(pointer('run', *path), value, unit)}</tr>")
        else:
            shown = fmt(value, "") if isinstance(value, bool) or value is None else value
            p.add(f"<tr><td>{_e(key)}</td><td>{_e(shown)}</td></tr>")
    if len(pairs) > MAX_RUN_ROWS:
        p.add(f'<tr><td colspan="2" class="muted">{len(pairs) - MAX_RUN_ROWS} more entries in {_e(path.name)}</td></tr>')
    p.add("</table>")


# ---------------------------------------------------------------------------------------------- the page
def _read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}:{exc.lineno}: expected JSON, got a syntax error ({exc.msg}, column {exc.colno})") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: expected UTF-8 text, got byte {exc.object[exc.start]:#04x}") from None


def write_report(run_dir, *, out=None, plots=True, body_lookup=None) -> Path:
    """Write ``run_dir/report.html`` (or ``out``) for the run folder ``run_dir`` and return its path.

    run_dir holds any of: ``solution/`` (or the solution files themselves), ``bush.json``, ``*.jsonl``
    step histories, ``stages.json``, ``summary.json`` of the run, ``plots/``. With ``plots`` (default) the
    figures are drawn first (:func:`kust.plot.plot_run`, into run_dir/plots); PNGs already in
    run_dir/plots (a recording's, say) are shown too. The solution is validated again here
    (``body_lookup`` as :func:`kust.solution.validate_solution`). Malformed inputs raise InputError."""
    from .plot.data import read_bush
    from .plot.run import PLOTS, find_inputs, plot_run

    run_dir = Path(run_dir)
    inputs = find_inputs(run_dir)
    if plots:
        plot_run(run_dir, run_dir / PLOTS, require=False)
    sol = report = None
    if inputs.solution_dir is not None:
        from .solution import read_solution, validate_solution

        sol = read_solution(inputs.solution_dir)
        report = validate_solution(sol, body_lookup=body_lookup)
    bush = read_bush(inputs.bush) if inputs.bush is not None else None
    run_summary = _read_json(inputs.run_summary) if inputs.run_summary is not None else None
    if sol is None and bush is None and run_summary is None and not (run_dir / PLOTS).is_dir():
        raise InputError(f"{run_dir}: nothing to report (expected solution/, bush.json, summary.json or plots/)")

    p = _Page()
    title = f"kust run {run_dir.resolve().name}"
    if sol is not None:
        title += f": K = {sol.summary['K']}, final mass {fmt(sol.summary['final_mass_kg'], 'kg')} kg"
    p.add(f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title><style>{CSS}</style></head><body>')
    p.add(f"<h1>{_e(title)}</h1>")
    verdict = "" if report is None else ("every GTOC4 rule passes" if report.ok else "some GTOC4 rules FAIL")
    p.add(f'<p class="muted">{_e(run_dir.resolve())}{" — " + _e(verdict) if verdict else ""}</p>')
    _section_summary(p, sol, inputs, run_summary, bush)
    _section_plots(p, run_dir / PLOTS, run_dir)
    if sol is not None:
        _section_events(p, event_table(sol, body_lookup))
        _section_validation(p, report)
        _section_stages(p, sol.summary.get("conversion"))
    _section_bush(p, bush)
    if inputs.run_summary is not None:
        _section_run(p, run_summary, inputs.run_summary)
    data = json.dumps(p.values, default=_json_default, allow_nan=False, indent=1).replace("</", "<\\/")
    p.add(f'<script type="application/json" id="kust-summary">\n{data}\n</script>')
    p.add("</body></html>\n")
    target = Path(out) if out is not None else run_dir / REPORT
    target.write_text("\n".join(p.parts), encoding="utf-8")
    return target


def _json_default(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    return str(x)


# ---------------------------------------------------------------------------------------------- command
def register(parser):
    """Write a one-page HTML report of a run folder (DIR/report.html): the summary, the plots, the events, the
    validation rule by rule, the conversion stages, the bush and the run summary. Every number shown is also
    in the page's JSON block (id kust-summary). Exit 2 on a malformed input."""
    parser.add_argument("run_dir", metavar="DIR", help="run folder (solution/, bush.json, *.jsonl, stages.json, summary.json)")
    parser.add_argument("--out", metavar="FILE.html", help="where to write the page (default DIR/report.html)")
    parser.add_argument("--no-plots", action="store_true", help="do not draw the plots first (show those already in DIR/plots)")
    parser.set_defaults(func=_report)


def _report(args) -> int:
    path = write_report(args.run_dir, out=args.out, plots=not args.no_plots)
    print(path)
    return 0
