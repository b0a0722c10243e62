"""kust.plot and `kust plot` on a real run: a converted tour (kust shoot) and a short bush (kust tour grow)."""

import ast
import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from kust.cli import main
from kust.errors import InputError
from kust.plot import (FILES, bush_series, find_inputs, flown_stages, plot_residuals, plot_run, plot_stage_thrust, read_bush,
                       read_history, read_stages)
from kust.solution import read_solution

ROOT = Path(__file__).resolve().parents[2]


def png_size(path):
    """(width, height) of a PNG file, checking its signature and IHDR chunk."""
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path}: not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run folder as a person makes it: solution/ with history and stages from kust shoot, bush.json."""
    d = tmp_path_factory.mktemp("run")
    sol = d / "solution"
    assert main(["shoot", "--example", "lowthrust", "--out", str(sol), "--history", str(d / "history.jsonl")]) == 0
    assert main(["tour", "grow", "--profile", "quick", "--stages", "3", "--keep", "20", "--quiet", "--out", str(d / "best.json"),
                 "--bush", str(d / "bush.json")]) in (0, 1)
    return d


def test_plot_command_writes_every_plot(run_dir, capsys):
    assert main(["plot", str(run_dir)]) == 0
    printed = capsys.readouterr().out.split()
    want = [run_dir / "plots" / FILES[k] for k in ("trajectory", "thrust_mass", "stage_thrust", "residuals", "bush")]
    assert [Path(p) for p in printed] == want
    for p in want:
        w, h = png_size(p)
        assert 600 <= w <= 2000 and 400 <= h <= 2000, (p, w, h)
        assert p.stat().st_size > 20_000  # drawn, not blank


def test_inputs_found_in_the_run_folder_and_in_a_solution_folder(run_dir):
    found = find_inputs(run_dir)
    assert found.solution_dir == run_dir / "solution" and found.bush == run_dir / "bush.json"
    assert found.stages == run_dir / "solution" / "stages.json" and found.histories == [run_dir / "history.jsonl"]
    only = find_inputs(run_dir / "solution")  # the solution folder itself is a run folder too
    assert only.solution_dir == run_dir / "solution" and only.bush is None


def test_plot_data_matches_the_files(run_dir):
    steps = read_history(run_dir / "history.jsonl")
    lines = (run_dir / "history.jsonl").read_text().splitlines()
    assert len(steps) == len(lines) and steps[-1]["stage"].split("/")[0] == "fuel"
    summ = read_solution(run_dir / "solution").summary
    assert sum(1 for s in steps if s["iteration"] > 0) == summ["conversion"]["newton_iterations"]
    doc = read_stages(run_dir / "solution" / "stages.json")
    flown = flown_stages(doc)
    assert [s["stage"] for s in flown] == [s["name"] for s in summ["conversion"]["stages"] if s["success"] and s["name"] != "relax"]
    assert max(flown[-1]["thrust_n"]) == pytest.approx(summ["conversion"]["max_thrust_N"], rel=2e-2)
    ser = bush_series(read_bush(run_dir / "bush.json"))
    bush = json.loads((run_dir / "bush.json").read_text())
    assert [g["kept"] for g in ser["grow"]] == [s["n_kept"] for s in bush["stages"] if s["kind"] != "finish"]
    assert ser["grow"][0]["generated"] == bush["stages"][0]["n_passing"]["n_transfers"]


def test_out_option_and_single_inputs(run_dir, tmp_path):
    out = tmp_path / "elsewhere"
    assert main(["plot", str(run_dir / "solution"), "--out", str(out)]) == 0
    # the history is beside solution/, not in it
    assert sorted(p.name for p in out.glob("*.png")) == ["stage_thrust.png", "thrust_mass.png", "trajectory.png"]
    steps = read_history(run_dir / "history.jsonl")
    diverged = steps[:5] + [dict(steps[5], residual_norm=float("inf"))] + steps[6:]
    p = plot_residuals(diverged, tmp_path / "r.png")
    assert png_size(p)[0] > 600
    doc = read_stages(run_dir / "solution" / "stages.json")
    assert png_size(plot_stage_thrust(flown_stages(doc)[:1], tmp_path / "s.png", time="mjd"))[0] > 600


@pytest.mark.parametrize("name, text, where", [
    ("history.jsonl", '{"stage": "eps", "tau": 0.1, "iteration": 0, "residual_norm": 1e-3, "residual_max": 1e-3, "step": 0.1}\n'
                      '{"stage": "eps", "tau": 0.2, "iteration": -1, "residual_norm": 1e-3, "residual_max": 1e-3}\n',
     "history.jsonl:2: field 'iteration'"),
    ("history.jsonl", "{not json\n", "history.jsonl:1: expected one JSON object per line"),
    ("bush.json", '{"format": "kust.bush/1", "stages": [{"stage": 1, "kind": "screen"}]}', "bush.json: field 'stages[0].n_children'"),
    ("bush.json", '{"format": "kust.tour/1", "stages": []}', "bush.json: field 'format'"),
    ("stages.json", '{"format": "kust.stages/1", "stages": [{"stage": "eps", "t_mjd": [1, 2], "thrust_n": [0.1]}]}',
     "stages.json: field 'stages[0].thrust_n'"),
])
def test_malformed_input_is_one_line_naming_file_and_field(tmp_path, capsys, name, text, where):
    (tmp_path / name).write_text(text)
    assert main(["plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and where in err and str(tmp_path) in err, err


def test_empty_folder_and_missing_recording(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 2
    assert "no plot inputs found" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "none.mcap")]) == 2
    assert "none.mcap" in capsys.readouterr().err
    with pytest.raises(InputError):
        plot_run(tmp_path)
    assert plot_run(tmp_path, require=False) == []


def test_matplotlib_stays_inside_kust_plot():
    """No module of kust outside kust/plot imports matplotlib; importing kust.plot and kust.report does not load it."""
    bad = []
    for path in sorted((ROOT / "kust").rglob("*.py")):
        if "plot" in path.relative_to(ROOT / "kust").parts[:1]:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            bad += [f"{path.relative_to(ROOT)}:{node.lineno}" for n in names if n.split(".")[0] == "matplotlib"]
    assert not bad, bad
    code = "import sys, kust.plot, kust.report, kust.plot.cli; print('matplotlib' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "False"
