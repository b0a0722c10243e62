"""Continuation for any ``System``: the residual homotopy or natural-parameter continuation (Euler
predictor, chord corrector, adaptive step), and pseudo-arclength continuation through folds.

Residual homotopy (the "continuation method" of shooting, e.g. Ivanyukhin, Petukhov & Sung 2022):
    F(z, tau) = f(z, p(tau)) - (1 - tau) f(z0, p0),   p(tau) = p0 + (p1 - p0) tau,   tau: 0 -> 1,
which z0 solves at tau = 0 whatever f(z0, p0) is. Natural-parameter continuation follows f(z, p) = 0 from a
solution z0 at p0. Both use the Euler predictor dz/dtau = -J^-1 dF/dtau, a chord-Newton corrector with the
predictor's factorisation (refreshed when it contracts slowly), and a step in tau doubled after an easy
correction and halved after a failed one. Pseudo-arclength continuation (Keller 1977) parametrises the
family by its arclength in (z, p), so it passes turning points where p itself cannot be the parameter.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps

from .linalg import factorize
from .newton import System, _Counted, _norms, newton
from .results import (CONVERGED, MAX_ITERATIONS, NO_PROGRESS, NOT_INTEGRATED, POLISH_FAILED, SINGULAR, ContinuationResult,
                      Step)


class _Recorder:
    """Steps of one solver call: kept for its result and appended to the caller's history list."""

    def __init__(self, history):
        self.history = history
        self.steps = []

    def add(self, step):
        self.steps.append(step)
        if self.history is not None:
            self.history.append(step)

    def extend(self, steps):
        for s in steps:
            self.add(s)


def _polish(rec, counted, polish, z, param, tol, stage, record_as=None):
    """The final Newton at param on ``polish`` (or the continued system); its counts go to ``counted``."""
    res = newton(polish if polish is not None else counted.system, z, param, tol=tol, stage=stage, record_as=record_as)
    rec.extend(res.history)
    counted.nfev += res.nfev
    counted.njev += res.njev
    return res


def continuation(system: System, z0, param0, param1, *, homotopy=True, tol_path=1e-5, tol=1e-10, dstep0=0.1, dstep_min=1e-4,
                 dstep_max=0.5, chord_iter=10, max_refresh=3, stage="continuation", history=None, max_steps=400,
                 polish=None) -> ContinuationResult:
    """Follow the solutions of ``system`` from (z0, param0) to param1, then polish by Newton at param1.

    homotopy=True: the residual homotopy F(z, tau) = f(z, p(tau)) - (1 - tau) f(z0, p0) (module doc), from
    any z0 that integrates; homotopy=False: natural-parameter continuation of f(z, p(tau)) = 0 from a
    solution z0 at param0 (the tangent predictor dz/dtau = -J^-1 df/dp (param1 - param0)).

    Each path step: f, J and df/dp at the current point, predictor over dtau, chord corrector (at most
    ``chord_iter`` residual evaluations; the Jacobian refreshed at most ``max_refresh`` times when |F| falls
    by less than 0.3 per iteration) to |F| < tol_path max(1, |f(z0, p0)|) (2-norms). dtau starts at dstep0,
    is doubled (up to dstep_max) after a correction in <= 3 chord iterations without refresh and halved
    after a failed one; below dstep_min the continuation stops (status 2). The final Newton at param1 to
    max |f| < tol uses ``polish`` (a System of the same unknowns, e.g. a tighter integration) when given.

    Recorded steps: tau (homotopy) or p (natural parameter) of each corrector iterate, the step dtau (or the
    step in p), and the final Newton's steps (stage + "/polish")."""
    sys_ = _Counted(system)
    rec = _Recorder(history)
    z = np.asarray(z0, dtype=float).copy()
    dsp = param1 - param0
    tau = 0.0
    n = 0

    def param_at(t):
        return param0 + dsp * t

    def tag(t):
        return t if homotopy else param_at(t)

    def result(status, message, x=None, param=None):
        return ContinuationResult(z if x is None else x, status == CONVERGED, status, message, param_at(tau) if param is None else param,
                                  n, sys_.nfev, sys_.njev, tuple(rec.steps))

    b = sys_.residual(z, param0)
    if not np.all(np.isfinite(b)) or sys_.last_status:
        return result(NOT_INTEGRATED, "the starting point does not integrate")
    dtau = dstep0
    nrm_b = float(np.linalg.norm(b))
    thr = tol_path * max(1.0, nrm_b)
    rec.add(Step(stage, tag(0.0), 0, nrm_b, float(np.max(np.abs(b))), 0.0, tuple(z)))
    while tau < 1.0 and n < max_steps:
        n += 1
        f, J, fp = sys_.jacobian(z, param_at(tau), with_param=True)
        ftau = fp * dsp
        try:
            solve = factorize(J)
        except np.linalg.LinAlgError:
            return result(SINGULAR, f"singular Jacobian at tau = {tau:.6g}")
        dzdt = -solve(ftau + b) if homotopy else -solve(ftau)
        while True:
            dt = min(dtau, 1.0 - tau)
            tnew = tau + dt
            spn = param_at(tnew)
            zc = z + dt * dzdt
            ok = False
            prev = np.inf
            solve_c = solve
            refresh = 0
            for it in range(chord_iter):
                Fc = sys_.residual(zc, spn) - (1.0 - tnew) * b if homotopy else sys_.residual(zc, spn)
                nc, mc = _norms(Fc)
                rec.add(Step(stage, tag(tnew), it, nc, mc, dt if homotopy else dt * dsp, tuple(zc)))
                if not np.all(np.isfinite(Fc)) or sys_.last_status or nc > 2.0 * prev:
                    break
                if nc < thr:
                    ok = True
                    break
                if nc > 0.3 * prev:
                    # slow chord contraction: refresh the Jacobian at the corrected point (a full Newton step)
                    if refresh >= max_refresh:
                        break
                    refresh += 1
                    _, Jc, _ = sys_.jacobian(zc, spn)
                    try:
                        solve_c = factorize(Jc)
                    except np.linalg.LinAlgError:
                        break
                prev = nc
                zc = zc - solve_c(Fc)
            if ok:
                tau, z = tnew, zc
                dtau = min(dt * (2.0 if (it <= 3 and refresh == 0) else 1.0), dstep_max)
                break
            dtau = dt * 0.5
            if dtau < dstep_min:
                return result(NO_PROGRESS, f"continuation step fell below {dstep_min} at tau = {tau:.6g}")
    if tau < 1.0:
        return result(MAX_ITERATIONS, f"continuation did not reach tau = 1 in {max_steps} steps")
    pol = _polish(rec, sys_, polish, z, param1, tol, stage + "/polish", record_as=1.0 if homotopy else None)
    if pol.success:
        return result(CONVERGED, "converged", x=pol.x, param=param1)
    return result(POLISH_FAILED, f"final Newton did not converge (|f| = {pol.residual_norm:.3g})", x=pol.x, param=param1)


def _bordered(Jw, row):
    """[[Jw], [row]] for a dense or sparse Jw (n, n+1) and a dense row (n+1,)."""
    if sps.issparse(Jw):
        return sps.vstack([Jw, sps.csr_matrix(row[None, :])], format="csc")
    return np.vstack([Jw, row[None, :]])


def arclength(system: System, z0, param0, param1, *, tol_path=1e-7, tol=1e-10, ds0=0.05, ds_min=1e-5, ds_max=0.5, corrector_iter=8,
              stage="arclength", history=None, max_steps=300, polish=None, scale=None) -> ContinuationResult:
    """Pseudo-arclength continuation (Keller 1977) of f(z, p) = 0 from a solution z0 at param0 until p
    reaches param1, able to pass folds (turning points) of the family where natural-parameter
    continuation stalls; then Newton at p = param1 to max |f| < tol (on ``polish`` when given).

    In w = (z / scale, p) (scale: per-unknown weights of the arclength metric; default |z0| floored at
    1e-3 max |z0|): tangent t from the bordered system [[J diag(scale), df/dp], [t_prev]] t = e_{n+1}
    (oriented along t_prev, the first one towards param1), predictor w + ds t, Newton corrector on
    [f; t.(w - w_pred)] = 0 to max |f| < tol_path in at most ``corrector_iter`` iterations; ds halved on
    failure (status 2 below ds_min) and grown by 1.5 (up to ds_max) after a correction in <= 3 iterations.
    Dense or sparse Jacobians. Recorded steps: p, corrector iteration, ds."""
    sys_ = _Counted(system)
    rec = _Recorder(history)
    z = np.asarray(z0, dtype=float).copy()
    n = z.size
    if scale is None:
        scale = np.maximum(np.abs(z), 1e-3 * max(float(np.max(np.abs(z))), 1e-12))
    scale = np.asarray(scale, dtype=float) * np.ones(n)
    w = np.append(z / scale, param0)
    direction = np.sign(param1 - param0)
    t_prev = np.zeros(n + 1)
    t_prev[-1] = direction
    ds = ds0
    steps = 0

    def result(status, message, x=None, param=None):
        return ContinuationResult(w[:-1] * scale if x is None else x, status == CONVERGED, status, message,
                                  float(w[-1]) if param is None else param, steps, sys_.nfev, sys_.njev, tuple(rec.steps))

    def jac_w(wv):
        f, J, fs = sys_.jacobian(wv[:-1] * scale, wv[-1], with_param=True)
        if sps.issparse(J):
            return f, sps.hstack([J @ sps.diags(scale), sps.csr_matrix(np.asarray(fs, dtype=float)[:, None])], format="csr")
        return f, np.hstack([J * scale[None, :], fs[:, None]])

    f, Jw = jac_w(w)
    if not np.all(np.isfinite(f)) or sys_.last_status:
        return result(NOT_INTEGRATED, f"the starting point does not integrate (status {sys_.last_status})")
    while steps < max_steps:
        steps += 1
        rhs = np.zeros(n + 1)
        rhs[-1] = 1.0
        try:
            tan = factorize(_bordered(Jw, t_prev))(rhs)
        except np.linalg.LinAlgError:
            return result(SINGULAR, f"singular bordered Jacobian at p = {w[-1]:.6g}")
        tan /= np.linalg.norm(tan)
        if np.dot(tan, t_prev) < 0:
            tan = -tan
        while True:
            wp = w + ds * tan
            wc = wp.copy()
            ok = False
            for it in range(corrector_iter):
                fc, Jc = jac_w(wc)
                g = np.append(fc, np.dot(tan, wc - wp))
                nc = float(np.linalg.norm(fc))
                rec.add(Step(stage, float(wc[-1]), it, nc, float(np.max(np.abs(fc))), ds, tuple(wc[:-1] * scale)))
                if not np.all(np.isfinite(g)) or sys_.last_status:
                    break
                if np.max(np.abs(fc)) < tol_path:
                    ok = True
                    break
                try:
                    wc = wc - factorize(_bordered(Jc, tan))(g)
                except np.linalg.LinAlgError:
                    break
            if ok:
                break
            ds *= 0.5
            if ds < ds_min:
                return result(NO_PROGRESS, f"arclength step fell below {ds_min} at p = {w[-1]:.6g}")
        crossed = (wc[-1] - param1) * direction >= 0
        t_prev, w, f, Jw = tan, wc, fc, Jc
        ds = min(ds * (1.5 if it <= 3 else 1.0), ds_max)
        if crossed:
            # land exactly on param1 by Newton at fixed p from the crossing point
            pol = _polish(rec, sys_, polish, w[:-1] * scale, param1, tol, stage + "/polish")
            if pol.success:
                return result(CONVERGED, "converged", x=pol.x, param=param1)
            return result(POLISH_FAILED, f"polish at p = {param1:.6g} failed (|f| = {pol.residual_norm:.3g}): {pol.message}", x=pol.x,
                          param=param1)
    return result(MAX_ITERATIONS, f"no arrival at p = {param1:.6g} in {max_steps} steps")
