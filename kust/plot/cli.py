"""`kust plot (DIR | FILE.mcap) [--out PLOTS_DIR]`: every plot the input has data for, as PNG files.

A recording is read by the reader registered under the entry-point group ``kust.plot_readers`` with the
name ``mcap`` (``nodes.plotting``), so that kust/ itself never reads MCAP."""

from __future__ import annotations

from importlib.metadata import entry_points
from pathlib import Path

from ..errors import InputError

READERS = "kust.plot_readers"


def recording_plotter():
    """The function ``(path, out_dir) -> [paths]`` that plots a recording, or None when none is installed."""
    eps = [ep for ep in entry_points(group=READERS) if ep.name == "mcap"]
    return eps[0].load() if eps else None


def register(parser):
    """Plot a run: the trajectory in the ecliptic plane, thrust and mass against time, the thrust at the end
    of every continuation stage, the residual history of the shooting, the bush stage by stage. DIR is a
    run folder holding any of solution/ (or the solution files themselves), bush.json, *.jsonl step
    histories (kust shoot --history), stages.json, run.mcap; FILE.mcap a recording (its shooting steps).
    Writes DIR/plots/*.png (or --out) and prints the paths; exit 2 on a malformed input."""
    parser.add_argument("source", metavar="DIR|FILE.mcap", help="run folder or recording")
    parser.add_argument("--out", metavar="PLOTS_DIR", help="where to write the PNG files (default DIR/plots, or plots/ beside the recording)")
    parser.set_defaults(func=_plot)


def _plot(args) -> int:
    from .run import PLOTS, plot_run

    src = Path(args.source)
    if src.suffix == ".mcap":
        if not src.is_file():
            raise InputError(f"{src}: no such recording")
        plotter = recording_plotter()
        if plotter is None:
            raise InputError(f"{src}: no MCAP reader installed (entry point {READERS}:mcap)")
        out = Path(args.out) if args.out else src.parent / PLOTS
        paths = plotter(src, out)
        if not paths:
            raise InputError(f"{src}: the recording holds nothing to plot (no shooting steps)")
    else:
        mcap = src / "run.mcap"
        paths = plot_run(src, args.out, require=not mcap.is_file())
        plotter = recording_plotter() if mcap.is_file() else None
        if plotter is not None:
            out = Path(args.out) if args.out else src / PLOTS
            paths += plotter(mcap, out)
        if not paths:
            raise InputError(f"{src}: no plot inputs found (expected solution/, bush.json, a *.jsonl step history, stages.json "
                             f"or a run.mcap with shooting steps)")
    for p in paths:
        print(p)
    return 0
