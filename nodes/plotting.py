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
    """One residual plot per shooting task of the recording at ``path``: ``out_dir/residuals_<task id>.png``.
    Returns the paths (empty when the recording has no shooting steps); a file that is not MCAP raises
    kust.errors.InputError."""
    rec = load(path)
    out = Path(out_dir)
    written = []
    for task_id, steps in shooting_steps(rec).items():
        written.append(plot_residuals(steps, out / f"residuals_{_safe(task_id)}.png",
                                      title=f"Shooting residuals, task {task_id} ({Path(path).name})"))
    return written


def plot_run_dir(run_dir, out_dir=None) -> list:
    """Every plot of a run folder (solution/, bush.json, *.jsonl, stages.json) and of its run.mcap, into
    ``out_dir`` (default run_dir/plots). Returns the paths."""
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / PLOTS
    paths = plot_run(run_dir, out, require=False)
    if (run_dir / RECORDING).is_file():
        paths += plot_recording(run_dir / RECORDING, out)
    return paths
