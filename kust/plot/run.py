"""Every plot a run folder has data for: :func:`plot_run`.

A run folder holds any of: a solution (``solution/`` or the folder itself, ``trajectory.csv`` +
``summary.json``), ``bush.json``, step histories (``*.jsonl``), ``stages.json``; each input is looked for
in the folder and in its ``solution/``. The plots go to ``DIR/plots`` unless told otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputError
from . import data as Dt
from . import figures as F

PLOTS = "plots"
FILES = {"trajectory": "trajectory.png", "thrust_mass": "thrust_mass.png", "bush": "bush.png",
         "residuals": "residuals.png", "stage_thrust": "stage_thrust.png"}
"""The file name of each plot :func:`plot_run` writes (residuals of several histories: residuals_<stem>.png)."""


@dataclass
class RunInputs:
    """The inputs found in a run folder (None or empty where absent)."""

    run_dir: Path
    solution_dir: Path | None = None
    bush: Path | None = None
    histories: list = field(default_factory=list)
    stages: Path | None = None
    run_summary: Path | None = None

    @property
    def empty(self) -> bool:
        return self.solution_dir is None and self.bush is None and not self.histories and self.stages is None


def _is_solution_dir(d: Path) -> bool:
    return (d / "trajectory.csv").is_file() and (d / "summary.json").is_file()


def find_inputs(run_dir) -> RunInputs:
    """Look for the plot inputs in ``run_dir`` and in ``run_dir/solution``."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: expected a run folder (holding solution/, bush.json, *.jsonl or stages.json), "
                         f"got {'a file' if run_dir.exists() else 'nothing there'}")
    found = RunInputs(run_dir)
    if _is_solution_dir(run_dir):
        found.solution_dir = run_dir
    elif _is_solution_dir(run_dir / "solution"):
        found.solution_dir = run_dir / "solution"
        found.run_summary = run_dir / "summary.json" if (run_dir / "summary.json").is_file() else None
    elif (run_dir / "summary.json").is_file():
        found.run_summary = run_dir / "summary.json"
    places = [run_dir] + ([found.solution_dir] if found.solution_dir not in (None, run_dir) else [])
    for d in places:
        if found.bush is None and (d / "bush.json").is_file():
            found.bush = d / "bush.json"
        if found.stages is None and (d / "stages.json").is_file():
            found.stages = d / "stages.json"
        found.histories += sorted(p for p in d.glob("*.jsonl") if p.is_file())
    return found


def plot_run(run_dir, out_dir=None, *, require=True) -> list:
    """Write every plot ``run_dir`` has data for into ``out_dir`` (default ``run_dir/plots``); return the
    paths in a stable order (trajectory, thrust and mass, stage thrust, residuals, bush). A malformed input
    raises :class:`kust.errors.InputError` naming the file and the field; a folder with no input at all
    raises it too unless ``require`` is False (then the list is empty)."""
    found = find_inputs(run_dir)
    if found.empty:
        if require:
            raise InputError(f"{found.run_dir}: no plot inputs found (expected solution/ with trajectory.csv and summary.json, "
                             f"bush.json, a *.jsonl step history or stages.json)")
        return []
    out = Path(out_dir) if out_dir is not None else found.run_dir / PLOTS
    written = []
    if found.solution_dir is not None:
        from ..solution import read_solution

        sol = read_solution(found.solution_dir)
        written.append(F.plot_trajectory(sol, out / FILES["trajectory"]))
        written.append(F.plot_thrust_mass(sol, out / FILES["thrust_mass"]))
    if found.stages is not None:
        doc = Dt.read_stages(found.stages)
        flown = Dt.flown_stages(doc)
        if flown:
            written.append(F.plot_stage_thrust(flown, out / FILES["stage_thrust"], tmax_n=float(doc.get("tmax_n", 0.135))))
    for h in found.histories:
        steps = Dt.read_history(h)
        name = FILES["residuals"] if len(found.histories) == 1 else f"residuals_{h.stem}.png"
        written.append(F.plot_residuals(steps, out / name, title=f"Shooting residuals ({h.name})"))
    if found.bush is not None:
        written.append(F.plot_bush(Dt.bush_series(Dt.read_bush(found.bush)), out / FILES["bush"]))
    return written
