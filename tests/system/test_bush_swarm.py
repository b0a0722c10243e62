"""The bush on the swarm: `kust run` through real nodes (screeners, expanders, shooters, a recorder) on a
small grid gives the same stages, digests and tours as `kust tour grow` in one process, writes tours/,
bush.json and solution/, and its recording re-derives with `kust replay --verify`; a `kill -9` of an
expander mid-stage changes nothing in the result."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from swarmproc import KustRun, node_pids, write_bush_profile

from kust.tour.config import load_profile
from kust.tour.stages import grow

def _profile(tmp_path, until="solution", keep=12, stages=3) -> Path:
    return write_bush_profile(tmp_path / "bush.toml", until=until, keep=keep, stages=stages)


def _reference(profile: Path):
    return grow(load_profile(str(profile)).bush)


def _kust(*args, cwd):
    return subprocess.run([sys.executable, "-m", "kust", *args], capture_output=True, text=True, timeout=600, cwd=cwd)


def _same_as_grow(out: Path, ref) -> dict:
    doc = json.loads((out / "bush.json").read_text())
    assert doc["format"] == "kust.bush/1"
    assert [(s["kind"], s["stage"], s["digest"]) for s in doc["stages"]] == [(s.kind, s.stage, s.digest) for s in ref.summaries]
    assert [b["tour"] for b in doc["best"]] == [t.to_tour().to_dict() for t in ref.tours]
    files = sorted((out / "tours").glob("tour-*.json"))
    assert len(files) == len(ref.tours) and ref.tours
    assert json.loads(files[0].read_text()) == ref.tours[0].to_tour().to_dict()
    return doc


def test_kust_run_bush_and_shooting_equal_grow_and_verify(tmp_path):
    prof = _profile(tmp_path)
    ref = _reference(prof)
    out = tmp_path / "out"
    p = _kust("run", "--profile", str(prof), "--out", str(out), cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    _same_as_grow(out, ref)
    assert "stage   2 expand" in p.stdout and "low-thrust solution  K =" in p.stdout
    summary = json.loads((out / "solution" / "summary.json").read_text())
    assert summary["K"] >= 2
    ev = _kust("tour", "evaluate", str(sorted((out / "tours").glob("tour-*.json"))[0]), "--json", cwd=tmp_path)
    assert ev.returncode == 0, ev.stdout + ev.stderr
    val = _kust("validate", str(out / "solution"), cwd=tmp_path)
    assert val.returncode == 0, val.stdout + val.stderr
    rv = _kust("replay", str(out / "run.mcap"), "--verify", cwd=tmp_path)
    assert rv.returncode == 0 and "OK: every decision re-derives" in rv.stdout, rv.stdout + rv.stderr
    assert "stage 1000 shoot re-derived" in rv.stdout and "stage 4 finish re-derived" in rv.stdout


def test_kill_9_of_an_expander_mid_stage_changes_nothing(tmp_path):
    prof = _profile(tmp_path, until="bush", keep=30, stages=5)
    ref = _reference(prof)
    out = tmp_path / "out"
    run = KustRun(["--profile", str(prof), "--out", str(out)], cwd=tmp_path)
    try:
        assert run.wait_line(lambda line: "stage   2 expand" in line, timeout=300), run.output
        pid = node_pids(run.proc.pid)["expander-1"]
        os.kill(pid, signal.SIGKILL)
        rc = run.wait(600)
        assert rc == 0, run.output
    finally:
        run.kill_everything()
    _same_as_grow(out, ref)
    assert "expander-1" in run.output  # the loss (or its restart) is reported
    rv = _kust("replay", str(out / "run.mcap"), "--verify", cwd=tmp_path)
    assert rv.returncode == 0, rv.stdout + rv.stderr


def test_a_run_stopped_by_ctrl_c_resumes_from_its_recording(tmp_path):
    prof = _profile(tmp_path, until="bush", keep=30, stages=6)
    ref = _reference(prof)
    out = tmp_path / "out"
    run = KustRun(["--profile", str(prof), "--out", str(out)], cwd=tmp_path)
    try:
        assert run.wait_line(lambda line: "stage   3 expand" in line, timeout=300), run.output
        os.killpg(run.proc.pid, signal.SIGINT)
        assert run.wait(60) == 130, run.output
    finally:
        run.kill_everything()
    stopped = json.loads((out / "bush.json").read_text())  # what was complete is written
    assert stopped["interrupted"] and 2 <= len(stopped["stages"]) < len(ref.summaries)
    assert [s["digest"] for s in stopped["stages"]] == [s.digest for s in ref.summaries[: len(stopped["stages"])]]
    rv = _kust("replay", str(out / "run.mcap"), "--verify", cwd=tmp_path)
    assert rv.returncode == 0, rv.stdout + rv.stderr
    again = _kust("run", "--resume", str(out), cwd=tmp_path)
    assert again.returncode == 0, again.stdout + again.stderr
    resumed = tmp_path / "out-resumed"
    _same_as_grow(resumed, ref)
    rv = _kust("replay", str(resumed / "run.mcap"), "--verify", cwd=tmp_path)
    assert rv.returncode == 0 and "resumed from" in rv.stdout, rv.stdout + rv.stderr
    bad = _kust("run", "--resume", str(out), "--out", str(out), cwd=tmp_path)
    assert bad.returncode == 2 and "another folder" in bad.stderr
