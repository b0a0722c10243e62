"""Results of the shooting core: one recorded ``Step``, and the outcomes of Newton and of continuation.

Non-convergence is a result, not an exception (scipy's ``OptimizeResult`` habit): every result carries
``success``, an integer ``status`` (0 = converged; the codes below), a ``message`` saying what happened,
the iteration and evaluation counts, and the steps it recorded.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# status codes shared by Newton and continuation results
CONVERGED = 0
MAX_ITERATIONS = 1
"""Newton: max_iter iterations without convergence; continuation: max_steps path steps without reaching param1."""
NO_PROGRESS = 2
"""Newton: the line search found no decrease of |f| above the noise floor; continuation: the step fell below its minimum."""
SINGULAR = 3
"""The Jacobian (or the bordered Jacobian of arclength) is singular."""
NOT_INTEGRATED = 4
"""The residual is not finite, or the system reported ``last_status != 0`` (its trajectory did not integrate)."""
POLISH_FAILED = 5
"""Continuation: the path reached param1 but the final Newton did not converge."""


@dataclass(frozen=True)
class Step:
    """One recorded step: stage name, parameter, Newton iteration, residual norms, step length, unknowns.

    The fields map one to one onto the ``ShootingStep`` message a shooting node publishes: stage -> phase,
    tau -> parameter, iteration, residual_norm, residual_max, step -> step_length, unknowns (the properties
    ``phase``, ``parameter`` and ``step_length`` give the message's names). ``tau`` is the homotopy
    parameter in [0, 1] for the residual homotopy (``continuation(homotopy=True)``), the parameter value
    itself for natural-parameter and pseudo-arclength continuation and for Newton. ``step`` is the damping
    factor of a Newton step, the parameter step (homotopy: in tau) of a continuation corrector, the
    arclength step of ``arclength``. residual_norm is the 2-norm, residual_max the max-norm (both of the
    weighted residual when Newton is given ``scale``; NaN or inf on divergence)."""

    stage: str
    tau: float
    iteration: int
    residual_norm: float
    residual_max: float
    step: float
    unknowns: tuple

    @property
    def phase(self) -> str:
        return self.stage

    @property
    def parameter(self) -> float:
        return self.tau

    @property
    def step_length(self) -> float:
        return self.step

    def as_dict(self):
        return {"stage": self.stage, "tau": self.tau, "iteration": self.iteration, "residual_norm": self.residual_norm,
                "residual_max": self.residual_max, "step": self.step, "unknowns": list(self.unknowns)}


@dataclass(frozen=True)
class NewtonResult:
    """Outcome of ``newton``. x: the last accepted unknowns; nit: Newton iterations (accepted steps, or
    attempted ones where the iteration stopped); nfev: ``system.residual`` calls (the line search);
    njev: ``system.jacobian`` calls (each also evaluates f); residual_norm / residual_max: 2- and
    max-norm of f (weighted by ``scale`` when given) at x; history: the steps of this call."""

    x: np.ndarray = field(compare=False)
    success: bool
    status: int
    message: str
    nit: int
    nfev: int
    njev: int
    residual_norm: float
    residual_max: float
    history: tuple[Step, ...] = field(default=(), repr=False)


@dataclass(frozen=True)
class ContinuationResult:
    """Outcome of ``continuation`` / ``arclength``. x: the unknowns at ``param`` (the parameter value
    reached: param1 on success, the last accepted point otherwise); n_steps: path (predictor) steps;
    nfev / njev: residual and Jacobian evaluations, the final Newton included; history: the steps of this call."""

    x: np.ndarray = field(compare=False)
    success: bool
    status: int
    message: str
    param: float
    n_steps: int
    nfev: int
    njev: int
    history: tuple[Step, ...] = field(default=(), repr=False)
