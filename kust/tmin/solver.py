"""The Tmin legs under their first module name: re-exports of ``problem`` (the leg and its shooting
function), ``solve`` (the leg solves and the outer problem) and ``arrival`` (the release of the arrival
epoch), and Newton / continuation / arclength with the tuple returns they had here.

New code imports from those modules and uses ``kust.shooting`` (frozen results) directly; the three
functions below are thin adapters over it:
- ``newton(shooter, z, sp, ...)`` -> (z, converged, iterations, |f|);
- ``continuation(shooter, z0, sp0, sp1, ...)`` -> (z, converged, n_path_steps, message), the residual homotopy;
- ``arclength(shooter, z0, sp0, sp1, ...)`` -> (z, sp, converged, n_steps, message).
"""

from __future__ import annotations

import numpy as np

from .. import shooting as SH
from ..shooting import Step
from .arrival import release_arrival_time
from .problem import HSTEP, TIME_MODES, LegSpec, Problem, Scaled, Shooter
from .solve import (OM_GUESS_TOL, RTOL_PATH, THRUST_TOL_PATH_N, TOL_PATH, LegResult, continue_family, om_costate_profile,
                    solve_fixed_thrust, solve_om, solve_range_for_thrust, solve_tmin, tmin_guess_from_om)
from .solve import _leg_result, _shooters  # noqa: F401  (helpers other tmin code built on)

__all__ = ["Step", "TIME_MODES", "HSTEP", "LegSpec", "Scaled", "Problem", "Shooter", "LegResult", "OM_GUESS_TOL", "RTOL_PATH",
           "TOL_PATH", "THRUST_TOL_PATH_N", "om_costate_profile", "tmin_guess_from_om", "solve_om", "solve_tmin", "continue_family",
           "solve_range_for_thrust", "solve_fixed_thrust", "release_arrival_time", "newton", "continuation", "arclength"]


def _solve(J, rhs):
    """J x = rhs with row and column equilibration (``kust.shooting.factorize``)."""
    return SH.factorize(J)(rhs)


def newton(shooter: Shooter, z, sp=1.0, tol=1e-10, max_iter=25, stage="newton", history=None, max_step=None, stall_factor=30.0):
    """``kust.shooting.newton`` (steps recorded at tau = 1). Returns (z, converged, iterations, residual 2-norm)."""
    r = SH.newton(shooter, z, sp, tol=tol, max_iter=max_iter, stage=stage, history=history, max_step=max_step,
                  stall_factor=stall_factor, record_as=1.0)
    return r.x, r.success, r.nit, r.residual_norm


def continuation(shooter: Shooter, z0, sp0=1.0, sp1=1.0, tol_path=1e-5, tol=1e-10, dtau0=0.1, dtau_min=1e-4,
                 chord_iter=10, max_refresh=3, stage="continuation", history=None, max_steps=400, polish_shooter=None):
    """``kust.shooting.continuation`` with the residual homotopy F(z, tau) = f(z, sp(tau)) - (1 - tau) f(z0, sp0).
    Returns (z, converged, n_path_steps, message)."""
    r = SH.continuation(shooter, z0, sp0, sp1, homotopy=True, tol_path=tol_path, tol=tol, dstep0=dtau0, dstep_min=dtau_min,
                        chord_iter=chord_iter, max_refresh=max_refresh, stage=stage, history=history, max_steps=max_steps,
                        polish=polish_shooter)
    return r.x, r.success, r.n_steps, r.message


def arclength(shooter: Shooter, z0, sp0, sp1, history=None, ds0=0.05, ds_min=1e-5, ds_max=0.5, max_steps=300, tol=TOL_PATH,
              stage="arclength", polish_shooter=None, polish_tol=1e-10):
    """``kust.shooting.arclength``, the unknowns weighted by |z0| floored at 1e-3 of the largest costate-side
    entry (all but Kf), corrector to ``tol``, the final Newton on ``polish_shooter`` to polish_tol (or on the
    same shooter to tol). Returns (z, sp, converged, n_steps, message)."""
    z = np.asarray(z0, dtype=float)
    scale = np.maximum(np.abs(z), 1e-3 * max(np.max(np.abs(z[:-1])), 1e-12))
    r = SH.arclength(shooter, z, sp0, sp1, tol_path=tol, tol=polish_tol if polish_shooter is not None else tol, ds0=ds0, ds_min=ds_min,
                     ds_max=ds_max, stage=stage, history=history, max_steps=max_steps, polish=polish_shooter, scale=scale)
    return r.x, r.param, r.success, r.n_steps, r.message
