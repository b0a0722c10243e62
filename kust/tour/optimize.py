"""Optimisation of a tour's epochs (the seed's step 3).

    min over t_E, t_1 .. t_K of  dV_E + dV_1 + ... + dV_K,
    dV_E = max(0, |v(t_E) - v_E(t_E)| - 4 km/s),  dV_k = |v(t_k+) - v(t_k-)|,  dV_K the rendezvous impulse,

with the body sequence fixed, subject to the GTOC4 launch window, tf - ts < 3652.5 d and every leg at least
``min_leg_days`` long. The arcs of each leg (revolution count, branch) are re-chosen at every evaluation by
the exact dynamic programme of :func:`kust.tour.evaluate.chain_dv`, so the objective is the same number that
``evaluate_tour`` reports. SLSQP with finite-difference gradients; a few restarts from the best point.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import minimize

from .. import bodies as B
from .. import constants as C
from .evaluate import TourEvaluation, chain_dv, evaluate_tour, leg_arcs
from .model import Event, Tour

_MARGIN = 1e-6  # days inside the open bounds of the rules


@dataclass(frozen=True)
class EpochOptimization:
    """Result of :func:`optimize_epochs` (scipy's OptimizeResult habit)."""

    tour: Tour
    evaluation: TourEvaluation
    initial_dv_kms: float
    total_dv_kms: float
    success: bool
    status: int
    message: str
    nit: int
    nfev: int


def optimize_epochs(tour: Tour, max_revs: int = 2, min_leg_days: float = 1.0, max_shift_days: float | None = None,
                    rounds: int = 3, table: B.BodySet | None = None) -> EpochOptimization:
    """Re-time ``tour`` for least total dv (see the module docstring).

    max_shift_days bounds how far each epoch may move from its initial value (None: only the rules bound it).
    The launch v_inf of the input, if any, is ignored: it is an output of the optimisation.
    """
    table = table or B.gtoc4_with_earth()
    names = [B.EARTH] + list(tour.bodies)
    x0 = np.array(tour.epochs, dtype=float)
    n = len(x0)
    if any(nm not in table for nm in names):
        ev = evaluate_tour(tour, max_revs, table)
        return EpochOptimization(tour, ev, ev.total_dv_kms, ev.total_dv_kms, False, 2, "unknown bodies", 0, 0)
    nfev = 0

    def objective(x):
        nonlocal nfev
        nfev += 1
        _, v, v_dep, v_arr, ok = leg_arcs(table, names, x, max_revs)
        total, _ = chain_dv(v[0], v[-1], v_dep, v_arr, ok)
        return total if np.isfinite(total) else 1e3

    lo = np.full(n, -np.inf)
    hi = np.full(n, np.inf)
    lo[0], hi[0] = C.GTOC4_LAUNCH_MIN_MJD + _MARGIN, C.GTOC4_LAUNCH_MAX_MJD - _MARGIN
    if max_shift_days is not None:
        lo = np.maximum(lo, x0 - max_shift_days)
        hi = np.minimum(hi, x0 + max_shift_days)
    # linear constraints A x >= b: each leg >= min_leg_days, and t_K - t_E <= max duration
    rows, rhs = [], []
    for k in range(n - 1):
        a = np.zeros(n)
        a[k + 1], a[k] = 1.0, -1.0
        rows.append(a)
        rhs.append(min_leg_days)
    a = np.zeros(n)
    a[0], a[-1] = 1.0, -1.0
    rows.append(a)
    rhs.append(-(C.GTOC4_MAX_DURATION_DAYS - _MARGIN))
    A, b = np.array(rows), np.array(rhs)
    cons = [{"type": "ineq", "fun": lambda x: A @ x - b, "jac": lambda x: A}]
    start = np.clip(x0, np.where(np.isfinite(lo), lo, x0), np.where(np.isfinite(hi), hi, x0))
    start_tour = replace(tour, launch_vinf_kms=None)  # v_inf is an output here: score the input the same way
    start_eval = evaluate_tour(start_tour, max_revs, table)
    initial = start_eval.total_dv_kms
    best_x, best_f = start, objective(start)
    best_ok = bool(np.all(A @ start - b >= -1e-7))
    nit, status, message, success = 0, 0, "", False
    for _ in range(max(1, rounds)):
        res = minimize(objective, best_x, method="SLSQP", bounds=list(zip(lo, hi)), constraints=cons,
                       options={"maxiter": 200, "ftol": 1e-10, "eps": 1e-4})
        nit += int(res.nit)
        feasible = np.all(A @ res.x - b >= -1e-7) and np.all(res.x >= lo - 1e-9) and np.all(res.x <= hi + 1e-9)
        # a point inside the rules beats any point outside them, whatever its dv
        improved = feasible and (not best_ok or res.fun < best_f - 1e-9)
        if improved:
            best_x, best_f, best_ok = res.x, float(res.fun), True
        status, message, success = int(res.status), str(res.message), bool(res.success) or success
        if not improved:
            break
    out = Tour(float(best_x[0]), tuple(Event(e.body, float(t), e.kind) for e, t in zip(tour.events, best_x[1:])), None,
               tour.problem, tour.source)
    ev = evaluate_tour(out, max_revs, table)
    # never hand back something worse than the input: fewer broken rules first, then less dv
    if (len(start_eval.violations), start_eval.total_dv_kms) < (len(ev.violations), ev.total_dv_kms):
        out, ev, success, message = start_tour, start_eval, False, f"kept the input ({message})"
    return EpochOptimization(out, ev, float(initial), float(ev.total_dv_kms), success, status, message, nit, nfev)
