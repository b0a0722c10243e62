"""nodes.plotting: the shooting steps of a recording plotted through kust.plot (`kust plot FILE.mcap`)."""

import json
import struct
from pathlib import Path

import pytest

import messages as m
from kust.cli import main
from nodes.plotting import plot_recording, plot_run_dir, shooting_steps
from nodes.recorder import RunRecorder
from nodes.tools import load

RUN = "plotrun"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A real step history (kust shoot --history) published as ShootingStep messages of two tasks and recorded."""
    d = tmp_path_factory.mktemp("rec")
    assert main(["shoot", "--example", "lowthrust", "--out", str(d / "solution"), "--history", str(d / "h.jsonl")]) == 0
    steps = [json.loads(ln) for ln in (d / "h.jsonl").read_text().splitlines()]
    seq = m.Sequencer(RUN, "shooter-1")
    with RunRecorder(str(d / "run.mcap"), RUN) as rec:
        for task, part in (("shoot-a", steps), ("shoot-b", steps[:20])):
            for s in part:
                msg = m.ShootingStep(header=seq.header(), task_id=task, phase=s["stage"], parameter=s["tau"], iteration=s["iteration"],
                                     residual_norm=s["residual_norm"], residual_max=s["residual_max"], step_length=s["step"],
                                     unknowns=(0.0,))
                rec.write(m.key_for(msg), m.encode(msg))
    (d / "h.jsonl").rename(d / "solution" / "history.jsonl")
    return d, steps


def test_steps_of_the_recording_are_those_published(recorded):
    d, steps = recorded
    got = shooting_steps(load(d / "run.mcap"))
    assert sorted(got) == ["shoot-a", "shoot-b"]
    assert got["shoot-a"] == steps and got["shoot-b"] == steps[:20]


def test_plot_of_a_recording(recorded, tmp_path, capsys):
    d, _ = recorded
    paths = plot_recording(d / "run.mcap", tmp_path)
    assert [p.name for p in paths] == ["residuals_shoot-a.png", "residuals_shoot-b.png"]
    assert main(["plot", str(d / "run.mcap"), "--out", str(tmp_path / "cli")]) == 0
    printed = [Path(p) for p in capsys.readouterr().out.split()]
    assert [p.name for p in printed] == ["residuals_shoot-a.png", "residuals_shoot-b.png"]
    for p in printed:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", data[16:24])[0] >= 600


def test_run_dir_plots_include_the_recording(recorded, capsys):
    d, _ = recorded
    names = [p.name for p in plot_run_dir(d)]
    assert names[:2] == ["trajectory.png", "thrust_mass.png"] and names[-2:] == ["residuals_shoot-a.png", "residuals_shoot-b.png"]
    assert "residuals.png" in names  # the history beside the solution
    assert main(["plot", str(d)]) == 0
    assert [Path(p).name for p in capsys.readouterr().out.split()] == names


def test_not_a_recording(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not mcap at all")
    assert main(["plot", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "x.mcap: expected an MCAP file" in err


def test_the_parts_of_a_recording_are_listed_in_order(tmp_path):
    from nodes.plotting import recording_parts

    for name in ("run.mcap", "run.10.mcap", "run.2.mcap", "run.1.mcap", "other.mcap", "run.x.mcap"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in recording_parts(tmp_path)] == ["run.mcap", "run.1.mcap", "run.2.mcap", "run.10.mcap"]
