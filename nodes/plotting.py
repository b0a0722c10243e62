"""Plots from a recording: the shooting steps of ``run.mcap`` turned into the plain data of kust.plot.

``kust plot FILE.mcap`` reaches :func:`plot_recording` through the entry point ``kust.plot_readers:mcap``
(kust/ never reads MCAP itself). :func:`plot_run_dir` is what a launcher calls at the end of a run: every
plot of the run folder (:func:`kust.plot.plot_run`) and those of its ``run.mcap``.
"""

from __future__ import annotations

import re
from pathlib import Path

import messages as M
from kust.plot import PLOTS, plot_residuals, plot_run

from .tools import load

RECORDING = "run.mcap"


def shooting_steps(rec) -> dict:
    """{task id: [step dicts in recorded order]} from the ShootingStep messages of a loaded recording, with the
    field names of ``kust shoot --history`` (stage, tau, iteration, residual_norm, residual_max, step)."""
    out: dict = {}
    for s in rec.messages(M.ShootingStep):
        out.setdefault(s.task_id, []).append({"stage": s.phase, "tau": float(s.parameter), "iteration": int(s.iteration),
                                              "residual_norm": float(s.residual_norm), "residual_max": float(s.residual_max),
                                              "step": float(s.step_length)})
    return out


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "task"


def plot_recording(path, out_dir) -> list:
    """One residual plot per shooting task of the recording at ``path`` (or of the recordings, a list of
    the parts of one run in order: a task's steps are joined across them): ``out_dir/residuals_<task id>.png``.
    Returns the paths (empty when there are no shooting steps); a file that is not MCAP raises
    kust.errors.InputError."""
    parts = [Path(p) for p in path] if isinstance(path, (list, tuple)) else [Path(path)]
    steps_by_task: dict = {}
    for part in parts:
        for task_id, steps in shooting_steps(load(part)).items():
            steps_by_task.setdefault(task_id, []).extend(steps)
    out = Path(out_dir)
    names = ", ".join(p.name for p in parts)
    return [plot_residuals(steps, out / f"residuals_{_safe(task_id)}.png", title=f"Shooting residuals, task {task_id} ({names})")
            for task_id, steps in steps_by_task.items()]


def recording_parts(run_dir) -> list:
    """The run's recording files in order: run.mcap, then run.1.mcap, run.2.mcap, ... of restarted recorders."""
    run_dir = Path(run_dir)
    first = run_dir / RECORDING
    more = sorted(run_dir.glob("run.*.mcap"), key=lambda p: int(p.name.split(".")[1]) if p.name.split(".")[1].isdigit() else -1)
    return ([first] if first.is_file() else []) + [p for p in more if p.name.split(".")[1].isdigit()]


def plot_run_dir(run_dir, out_dir=None) -> list:
    """Every plot of a run folder (solution/, bush.json, *.jsonl, stages.json) and of its run.mcap, into
    ``out_dir`` (default run_dir/plots). Returns the paths."""
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / PLOTS
    paths = plot_run(run_dir, out, require=False)
    parts = recording_parts(run_dir)  # a restarted recorder goes on in run.1.mcap, run.2.mcap, ...
    if parts:
        paths += plot_recording(parts, out)
    return paths
