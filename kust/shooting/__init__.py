"""The shooting core: damped Newton, continuation (residual homotopy, natural parameter, pseudo-arclength)
and equilibrated dense/sparse LU, for any square system f(z, param) = 0 (``System``).

Used by the minimum-thrust legs (``kust.tmin``) and the multipoint low-thrust shooting (``kust.indirect``).
A system evaluates its residual and Jacobian (dense or ``scipy.sparse``) and reports through
``last_status`` whether the evaluation worked (a trajectory that did not integrate); the solvers return
frozen results (``NewtonResult``, ``ContinuationResult``) with a status, a message, the counts and every
recorded ``Step`` (which maps onto the ``ShootingStep`` message a shooting node publishes).

Modules:
- ``results``       Step, NewtonResult, ContinuationResult and the status codes
- ``linalg``        factorize: row/column-equilibrated LU (dense LAPACK or sparse SuperLU)
- ``newton``        the System protocol and the damped Newton with its noise-floor stop
- ``continuation``  residual-homotopy / natural-parameter continuation and pseudo-arclength continuation
"""

from .continuation import arclength, continuation
from .linalg import factorize
from .newton import System, newton
from .results import (CONVERGED, MAX_ITERATIONS, NO_PROGRESS, NOT_INTEGRATED, POLISH_FAILED, SINGULAR, ContinuationResult,
                      NewtonResult, Step)

__all__ = ["System", "Step", "NewtonResult", "ContinuationResult", "factorize", "newton", "continuation", "arclength",
           "CONVERGED", "MAX_ITERATIONS", "NO_PROGRESS", "SINGULAR", "NOT_INTEGRATED", "POLISH_FAILED"]
