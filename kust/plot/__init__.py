"""Plots of kust's results as PNG files a person reads without the code.

Each figure function takes plain data (or a :class:`kust.solution.Solution`) and a path, writes one PNG
and returns the path (:mod:`kust.plot.figures`): :func:`plot_trajectory` (the ecliptic projection in AU
with Earth's orbit, the asteroids visited and the thrust direction), :func:`plot_thrust_mass` (|T| in N
and mass in kg against time, with Tmax = 0.135 N and the 500 kg dry mass), :func:`plot_bush` (per stage
of the bush: children, kept, best K, launch dates), :func:`plot_residuals` (the residual norm of every
shooting step) and :func:`plot_stage_thrust` (the thrust at the end of every continuation stage).
:func:`plot_run` writes every plot a run folder has data for; the readers of :mod:`kust.plot.data` check
the files and raise :class:`kust.errors.InputError` naming file and field.

matplotlib is imported inside the figure functions only (the Agg canvas, no pyplot), so importing
this package, or anything that imports it, does not load matplotlib.
"""

from .data import bush_series, flown_stages, read_bush, read_history, read_stages
from .figures import plot_bush, plot_residuals, plot_stage_thrust, plot_thrust_mass, plot_trajectory
from .run import FILES, PLOTS, find_inputs, plot_run

__all__ = ["plot_trajectory", "plot_thrust_mass", "plot_bush", "plot_residuals", "plot_stage_thrust", "plot_run", "find_inputs",
           "read_bush", "read_history", "read_stages", "bush_series", "flown_stages", "FILES", "PLOTS"]
