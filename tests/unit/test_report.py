"""kust.report on a real run: every number on the page is in its JSON block, and equals the files."""

import html
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from kust.cli import main
from kust.report import fmt, lookup_pointer, write_report
from kust.solution import read_solution, validate_solution

RUN_SUMMARY = {"run_id": "run-test", "wall_s": 42.25, "timings": {"stage1_s": 6.3, "shoot_s": 21.5},
               "messages": {"kust.Task/1": 45, "kust.ShootingStep/1": 146}, "workers": 2, "ok": True, "notes": ["a", "b"]}


class _Cells(HTMLParser):
    """Elements with data-key: (key, data-value, text shown); and every <img> src."""

    def __init__(self):
        super().__init__()
        self.cells, self.imgs, self._open = [], [], None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a.get("src"))
        if "data-key" in a:
            self._open = [a["data-key"], a.get("data-value"), a.get("data-unit"), ""]

    def handle_data(self, data):
        if self._open is not None:
            self._open[3] += data

    def handle_endtag(self, tag):
        if self._open is not None:
            self.cells.append(tuple(self._open))
            self._open = None


def summary_block(text):
    m = re.search(r'<script type="application/json" id="kust-summary">(.*?)</script>', text, re.S)
    assert m, "no kust-summary block"
    return json.loads(m.group(1))


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    assert main(["shoot", "--example", "lowthrust", "--out", str(d / "solution"), "--history", str(d / "history.jsonl")]) == 0
    (d / "summary.json").write_text(json.dumps(RUN_SUMMARY))
    path = write_report(d)
    text = path.read_text()
    parser = _Cells()
    parser.feed(text)
    return d, path, text, summary_block(text), parser


def test_report_is_written_with_its_plots(report):
    d, path, text, data, parser = report
    assert path == d / "report.html" and text.startswith("<!DOCTYPE html>")
    assert parser.imgs == data["plots"] and len(parser.imgs) == 4
    for src in parser.imgs:
        assert not src.startswith("/") and (d / src).is_file()
    assert "<script src" not in text  # no scripts but the data block


def test_every_number_shown_is_in_the_json_block(report):
    _, _, _, data, parser = report
    assert len(parser.cells) > 60
    for key, raw, unit, shown in parser.cells:
        value = lookup_pointer(data, key)
        if key == "/validation/ok":
            assert raw == str(value).lower()
            continue
        if value is None:
            assert raw == "" and shown == "n/a", key
            continue
        assert raw == (repr(value) if isinstance(value, float) else str(value)), key
        assert html.unescape(shown) == fmt(value, unit), key


def test_numbers_equal_the_solution_files(report):
    d, _, _, data, _ = report
    summ = json.loads((d / "solution" / "summary.json").read_text())
    sol = read_solution(d / "solution")
    s = data["summary"]
    assert s["K"] == summ["K"] and s["flybys"] == summ["flybys"]
    assert s["final_mass_kg"] == summ["final_mass_kg"]
    assert s["launch_mjd"] == summ["launch"]["mjd"]
    assert s["launch_vinf_kms"] == pytest.approx(np.linalg.norm(summ["launch"]["vinf_kms"]), rel=1e-15)
    assert s["max_thrust_n"] == pytest.approx(np.linalg.norm(sol.rows[:, 8:11], axis=1).max(), rel=1e-15)
    assert s["conversion_wall_s"] == summ["conversion"]["wall_s"]
    assert s["run_wall_s"] == RUN_SUMMARY["wall_s"]
    events = data["events"]
    assert [e["body"] for e in events] == ["EARTH"] + [e["body"] for e in summ["events"]]
    assert [e["mjd"] for e in events[1:]] == [e["mjd"] for e in summ["events"]]
    # masses are the rows' (the summary's final mass agrees with the last row within the format's 1e-6 kg)
    assert events[-1]["mass_kg"] == sol.rows[-1, 7] and events[-1]["mass_kg"] == pytest.approx(summ["final_mass_kg"], abs=1e-6)
    assert all(e["miss_km"] < 1.0 for e in events[1:])  # the validator says 1000 km; the shooting hits to ~1e-6 km
    assert events[-1]["rel_speed_kms"] < 1e-3  # rendezvous
    assert all(0 < e["thrust_margin_n"] < 0.135 for e in events[1:])
    assert min(e["thrust_margin_n"] for e in events[1:]) == pytest.approx(0.135 - s["max_thrust_n"], abs=1e-12)
    rules = validate_solution(d / "solution").as_dict()["rules"]
    assert [r["name"] for r in data["validation"]["rules"]] == [r["name"] for r in rules]
    assert [r["worst"] for r in data["validation"]["rules"]] == [r["worst"] for r in rules]
    assert data["validation"]["ok"] is True
    assert [st["nit"] for st in data["stages"]] == [st["nit"] for st in summ["conversion"]["stages"]]


def test_run_summary_is_shown_whatever_it_holds(report):
    _, _, text, data, _ = report
    assert data["run"]["timings"] == RUN_SUMMARY["timings"]
    assert data["run"]["messages"] == RUN_SUMMARY["messages"]  # keys with dots and slashes survive
    assert "run-test" in text and "a, b" in text


def test_report_command_and_bad_input(tmp_path, capsys, report):
    d = report[0]
    out = tmp_path / "r.html"
    assert main(["report", str(d), "--no-plots", "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert summary_block(out.read_text())["summary"] == report[3]["summary"]
    assert main(["report", str(tmp_path / "empty")]) == 2
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "summary.json").write_text("{oops")
    assert main(["report", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "summary.json:1: expected JSON" in err[-1]


def test_a_failing_rule_is_shown_as_failing(tmp_path, report):
    d = report[0]
    sol = read_solution(d / "solution")
    from kust.solution import write_solution

    rows = sol.rows.copy()
    rows[10, 8:11] *= 0.135 * 1.5 / np.linalg.norm(rows[10, 8:11])  # 0.2 N at one row
    summ = {k: v for k, v in sol.summary.items() if k != "validation"}
    write_solution(tmp_path / "solution", rows, summ)
    data = summary_block(write_report(tmp_path, plots=False).read_text())
    assert data["validation"]["ok"] is False
    thrust = next(r for r in data["validation"]["rules"] if r["name"] == "thrust")
    assert thrust["ok"] is False and thrust["worst"] == pytest.approx(0.2025)
