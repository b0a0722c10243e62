"""Damped Newton on f(z, param) = 0 for any ``System`` (dense or sparse Jacobian)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .linalg import factorize
from .results import CONVERGED, MAX_ITERATIONS, NO_PROGRESS, NOT_INTEGRATED, SINGULAR, NewtonResult, Step


@runtime_checkable
class System(Protocol):
    """A square nonlinear system f(z, param) = 0 in the unknowns z (n,) with one scalar parameter.

    ``last_status`` is nonzero after a ``residual`` or ``jacobian`` call whose evaluation failed (for a
    shooting problem: a trajectory that did not integrate); the solvers then treat the point as failed.
    ``jacobian`` returns (f, J, f_param): f = f(z, param), J = df/dz as a dense array or any
    ``scipy.sparse`` matrix, and f_param = df/dparam when ``with_param`` (else None)."""

    last_status: int

    def residual(self, z: np.ndarray, param: float) -> np.ndarray: ...

    def jacobian(self, z: np.ndarray, param: float, with_param: bool = False) -> tuple: ...


def _norms(f, scale=None):
    if scale is not None:
        f = f * scale
    return float(np.linalg.norm(f)), float(np.max(np.abs(f)))


class _Counted:
    """Counts the residual and Jacobian evaluations of a system on its way through a solver."""

    def __init__(self, system):
        self.system = system
        self.nfev = 0
        self.njev = 0

    @property
    def last_status(self):
        return self.system.last_status

    def residual(self, z, param):
        self.nfev += 1
        return self.system.residual(z, param)

    def jacobian(self, z, param, with_param=False):
        self.njev += 1
        if with_param:
            return self.system.jacobian(z, param, with_param=True)
        return self.system.jacobian(z, param)


def newton(system: System, z, param=1.0, *, tol=1e-10, max_iter=25, stage="newton", history=None, max_step=None,
           stall_factor=30.0, scale=None, record_as=None) -> NewtonResult:
    """Damped Newton on f(z, param) = 0: Newton step dz = -J^-1 f (``factorize``), limited so that
    |dz_i| <= max_step (scalar or per unknown) when given, then halved (at most 11 times) until the
    2-norm of f decreases by the factor 1 - 1e-4 lambda (Armijo backtracking).

    Converged (status 0): max |f| < tol, or, once max |f| < stall_factor * tol (the integration noise
    floor of long shooting arcs), no further decrease possible or an accepted step that no longer halves
    |f|. ``scale`` (n,) weights the residuals in both norms and in the tolerance test (None: unweighted).
    Every accepted iterate (iteration 0: the start) is appended to ``history`` (a list) when given, and
    also returned in the result's own ``history``; its ``tau`` is ``record_as`` when given (a continuation
    polishing at the end of its homotopy records tau = 1), else param."""
    sys_ = _Counted(system)
    z = np.asarray(z, dtype=float).copy()
    steps = []
    tag = float(param if record_as is None else record_as)

    def record(it, nrm, mx, lam):
        s = Step(stage, tag, it, nrm, mx, lam, tuple(z))
        steps.append(s)
        if history is not None:
            history.append(s)

    def result(status, nit, message):
        return NewtonResult(z, status == CONVERGED, status, message, nit, sys_.nfev, sys_.njev, nrm, mx, tuple(steps))

    f, J, _ = sys_.jacobian(z, param)
    nrm, mx = _norms(f, scale)
    record(0, nrm, mx, 0.0)
    for it in range(1, max_iter + 1):
        if not np.all(np.isfinite(f)) or sys_.last_status:
            return result(NOT_INTEGRATED, it - 1, f"the residual at iteration {it - 1} is not finite or did not integrate "
                                                  f"(status {sys_.last_status})")
        if mx < tol:
            return result(CONVERGED, it - 1, "converged")
        try:
            dz = factorize(J)(-f)
        except np.linalg.LinAlgError as exc:
            return result(SINGULAR, it - 1, f"singular Jacobian at iteration {it - 1}: {exc}")
        lam = 1.0
        if max_step is not None:
            big = float(np.max(np.abs(dz) / max_step))
            if big > 1.0:
                lam = 1.0 / big
        accepted = False
        for _ in range(12):
            zt = z + lam * dz
            ft = sys_.residual(zt, param)
            nt, mt = _norms(ft, scale)
            if np.all(np.isfinite(ft)) and sys_.last_status == 0 and nt < (1.0 - 1e-4 * lam) * nrm:
                accepted = True
                break
            lam *= 0.5
        if not accepted:
            # no decrease left: converged if that happens at the integration noise floor
            if mx < stall_factor * tol:
                return result(CONVERGED, it, f"converged at the noise floor (max |f| = {mx:.3g} < {stall_factor:g} tol, no decrease left)")
            return result(NO_PROGRESS, it, f"no decrease of |f| along the Newton step at iteration {it} (max |f| = {mx:.3g})")
        stagnant = nt > 0.5 * nrm
        z, nrm, mx = zt, nt, mt
        record(it, nrm, mx, lam)
        if mx < tol:
            return result(CONVERGED, it, "converged")
        if stagnant and mx < stall_factor * tol:
            return result(CONVERGED, it, f"converged at the noise floor (max |f| = {mx:.3g} < {stall_factor:g} tol, |f| no longer halving)")
        f, J, _ = sys_.jacobian(z, param)
    if mx < tol:
        return result(CONVERGED, max_iter, "converged")
    return result(MAX_ITERATIONS, max_iter, f"no convergence in {max_iter} iterations (max |f| = {mx:.3g})")
