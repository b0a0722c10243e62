"""Batched expansion of the bush: close approaches, Lambert legs and the time optimisation of every
child of many parents at once (Grigoriev & Zapletin 2009, steps 2-3; ``docs/bush.md``).

1. :func:`close_approaches_batch`: each parent's arrival arc is coasted over the horizon at the epochs of
   a global grid (``sample_days`` apart), and every asteroid's distance to it is measured there from a
   cached table of asteroid positions on the same grid (:func:`position_grid`); the closest sample is
   refined by a parabola through its neighbours.
2. Lambert legs from the parent's last body to each candidate at the offsets about the closest approach;
   the best offset per candidate is the child's start.
3. :func:`optimize_windows`: the last ``window`` epochs of every child are optimised together by a
   batched pattern (compass) search: each sweep evaluates, for every child still searching, the moves
   +-h along each epoch and along all epochs at once, in one vectorised Lambert call; a child takes its
   best improving move or halves h. The objective is the impulse at the bodies the window touches plus
   ``capacity_penalty`` times the capacity excess (:mod:`kust.tour.capacity`), so a child that fits the
   engine only moves to points that fit it with less dv, and one that does not fit first moves towards
   fitting. A move is taken only when it lowers the objective: the time optimisation never raises a
   fitting branch's dv.

Arcs are zero-revolution prograde Lambert arcs except where a window is given revolution columns (the
final stage's long legs). Units: km, km/s, kg, days, MJD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit, prange

from .. import bodies as B
from .. import constants as C
from ..kepler import propagate_batch
from ..elements import state_from_basis
from ..lambert import _izzo_one, izzo2015
from .bush import Branch
from .capacity import C_KMS, chain_excess
from .config import CapacityConfig, ExpandConfig

GRID_T0_MJD = C.GTOC4_LAUNCH_MIN_MJD - 30.0
GRID_T1_MJD = C.GTOC4_LAUNCH_MAX_MJD + C.GTOC4_MAX_DURATION_DAYS + 700.0
"""The span of the cached asteroid position grid (launch window plus the longest mission and a final leg)."""
_TOL = 1e-9


@lru_cache(maxsize=2)
def position_grid(step_days: float):
    """Epochs (n_t,) MJD and asteroid positions (n_t, 1436, 3) km (float32) every ``step_days`` over
    [GRID_T0_MJD, GRID_T1_MJD]; ~33 MB at 4 days, computed once per process."""
    table = B.load_gtoc4()
    n_t = int(math.ceil((GRID_T1_MJD - GRID_T0_MJD) / step_days)) + 1
    epochs = GRID_T0_MJD + step_days * np.arange(n_t, dtype=np.float64)
    nb = len(table)
    out = np.empty((n_t, nb, 3), dtype=np.float32)
    idx = np.arange(nb)
    for j0 in range(0, n_t, 256):
        ep = epochs[j0 : j0 + 256]
        r, _ = table.state_at(np.tile(idx, len(ep)), np.repeat(ep, nb))
        out[j0 : j0 + len(ep)] = r.reshape(len(ep), nb, 3)
    return epochs, out


@njit(cache=True)
def _closest_kernel(P, j0, sc, d_out, t_out):
    """Per parent p and asteroid b: the least distance of P[j0[p] + i, b] to sc[p, i] over samples i,
    refined by a parabola in d^2 through the closest sample and its neighbours; t_out in samples."""
    n_p, n_s = sc.shape[0], sc.shape[1]
    n_b = P.shape[1]
    d2 = np.empty((n_s, n_b))
    for p in range(n_p):
        for i in range(n_s):
            j = j0[p] + i
            sx, sy, sz = sc[p, i, 0], sc[p, i, 1], sc[p, i, 2]
            for b in range(n_b):
                dx = P[j, b, 0] - sx
                dy = P[j, b, 1] - sy
                dz = P[j, b, 2] - sz
                d2[i, b] = dx * dx + dy * dy + dz * dz
        for b in range(n_b):
            best = d2[0, b]
            ib = 0
            for i in range(1, n_s):
                if d2[i, b] < best:
                    best = d2[i, b]
                    ib = i
            frac = 0.0
            if 0 < ib < n_s - 1:
                dm, dp = d2[ib - 1, b], d2[ib + 1, b]
                den = dm - 2.0 * best + dp
                if den > 0.0:
                    frac = 0.5 * (dm - dp) / den
                    best = best - 0.25 * (dm - dp) * frac
            d_out[p, b] = math.sqrt(max(best, 0.0))
            t_out[p, b] = ib + frac


def close_approaches_batch(r0, v0, t0, horizon_days, sample_days):
    """Distances (n, 1436) km and epochs (n, 1436) MJD of every asteroid's closest approach to the arcs
    coasted from states (r0, v0) (n, 3) at epochs t0 (n,) over ``horizon_days``."""
    epochs, P = position_grid(float(sample_days))
    t0 = np.asarray(t0, dtype=float)
    n = len(t0)
    j0 = np.searchsorted(epochs, t0, side="right").astype(np.int64)
    n_s = max(3, int(round(horizon_days / sample_days)))
    j0 = np.minimum(j0, len(epochs) - n_s)
    dts = epochs[j0[:, None] + np.arange(n_s)[None, :]] - t0[:, None]
    res = propagate_batch(np.repeat(r0, n_s, axis=0), np.repeat(v0, n_s, axis=0), dts.ravel() * C.DAY, C.MU_SUN, parallel=False)
    sc = np.ascontiguousarray(res.r.reshape(n, n_s, 3))
    d = np.empty((n, P.shape[1]))
    ts = np.empty((n, P.shape[1]))
    _closest_kernel(P, j0, sc, d, ts)
    t_close = epochs[j0][:, None] + ts * sample_days
    return d, t_close


# ----------------------------------------------------------------------------------- the window search
@dataclass
class Windows:
    """The free tails of a batch of branches, ready for :func:`optimize_windows`.

    Row c: bodies ``seg[c]`` (rows of :func:`kust.bodies.gtoc4_with_earth`) at epochs (t_s[c], y[c]);
    the first is fixed, the last ``W`` epochs ``y`` (C, W) are free. ``v_in`` (C, 3): the velocity arriving
    at the fixed body (Earth's own at launch, where the impulse is the launch excess); ``cols`` (C, W):
    the Lambert column of each leg (0: zero revolutions); ``rendezvous``: add the rendezvous impulse at
    the last body; capacity state at the fixed body: ``rem0`` (C,) left on the leg before it, ``m_s``
    (C,) the mass before its impulse; ``t_limit`` (C,) the latest last epoch; ``y0`` the start."""

    seg: np.ndarray
    t_s: np.ndarray
    r_s: np.ndarray
    v_in: np.ndarray
    y0: np.ndarray
    cols: np.ndarray
    t_limit: np.ndarray
    rem0: np.ndarray
    m_s: np.ndarray
    launch: bool
    rendezvous: bool


@dataclass
class WindowEval:
    cost: np.ndarray  # (M,) objective
    dv: np.ndarray  # (M,) impulse total of the window
    excess: np.ndarray  # (M,) capacity excess
    imp: np.ndarray  # (M, W [+1]) impulses: at the fixed body, the inner bodies [, the rendezvous]
    v1: np.ndarray  # (M, W, 3) departure velocities of the legs
    v2: np.ndarray  # (M, W, 3) arrival velocities


def evaluate_windows(win: Windows, rows, y, ecfg: ExpandConfig, cap: CapacityConfig) -> WindowEval:
    """The objective at epochs ``y`` (M, W) of window rows ``rows`` (M,) (inf where a leg is shorter
    than ``min_leg_days``, the last epoch beyond ``t_limit`` or an arc missing)."""
    table = B.gtoc4_with_earth()
    M, W = y.shape
    seg = win.seg[rows]
    t_s = win.t_s[rows]
    ep = np.concatenate([t_s[:, None], y], axis=1)
    tof = np.diff(ep, axis=1)
    valid = np.all(tof >= ecfg.min_leg_days - 1e-9, axis=1) & (y[:, -1] <= win.t_limit[rows])
    r, vb = table.state_at(seg[:, 1:].ravel(), y.ravel())
    r = r.reshape(M, W, 3)
    r_from = np.concatenate([win.r_s[rows][:, None, :], r[:, :-1]], axis=1)
    pick = win.cols[rows].ravel()
    v1, v2 = _arcs(r_from.reshape(-1, 3), r.reshape(-1, 3), np.where(tof > 0, tof, 1.0).ravel(), pick)
    v1 = v1.reshape(M, W, 3)
    v2 = v2.reshape(M, W, 3)
    d0 = np.linalg.norm(v1[:, 0] - win.v_in[rows], axis=1)
    if win.launch:
        d0 = np.maximum(0.0, d0 - C.GTOC4_VINF_MAX_KMS)
    parts = [d0[:, None], np.linalg.norm(v1[:, 1:] - v2[:, :-1], axis=2)]
    last = None
    if win.rendezvous:
        last = np.linalg.norm(vb.reshape(M, W, 3)[:, -1] - v2[:, -1], axis=1)
        parts.append(last[:, None])
    imp = np.concatenate(parts, axis=1)
    dv = imp.sum(axis=1)
    if cap.enabled:
        excess, _ = chain_excess(d0, imp[:, 1:W], tof, win.m_s[rows], cap.thrust_n, cap.duty, win.rem0[rows], last)
    else:
        excess = np.zeros(M)
    cost = dv + ecfg.capacity_penalty * excess
    cost = np.where(valid & np.isfinite(cost), cost, np.inf)
    return WindowEval(cost, dv, excess, imp, v1, v2)


def _arcs(r1, r2, tof_days, cols):
    """Lambert arcs (v1, v2) (n, 3) in the given columns: zero-revolution problems in one call, the
    multi-revolution ones (col > 0) in another, so only these pay for the extra columns."""
    n = len(cols)
    v1 = np.empty((n, 3))
    v2 = np.empty((n, 3))
    multi = cols > 0
    for sel, revs in ((~multi, 0), (multi, int((cols.max() + 1) // 2) if n else 0)):
        idx = np.flatnonzero(sel)
        if len(idx) == 0:
            continue
        lam = izzo2015(r1[idx], r2[idx], tof_days[idx] * C.DAY, C.MU_SUN, max_revs=revs, parallel=False if len(idx) < 4000 else None)
        v1[idx] = lam.v1[np.arange(len(idx)), cols[idx]]
        v2[idx] = lam.v2[np.arange(len(idx)), cols[idx]]
    return v1, v2


@njit(cache=True, parallel=True)
def _window_kernel(el, bp, bq, m0, nday, epoch, mu, seg, t_s, r_s, v_in, rows, Y, cols, t_limit, rem0, m_s, launch, rendezvous,
                   min_leg, vinf_free, thrust, duty, c_kms, penalty, cost):
    """The objective of :func:`evaluate_windows` for trial epochs Y (M, W) of window rows ``rows``, in one
    compiled loop (body states, Lambert arcs, impulses and the greedy capacity pass of
    :func:`kust.tour.capacity.chain_excess`); inf where a leg is too short, the end too late or an arc
    missing."""
    M, W = Y.shape
    ncol = 1
    for c in range(cols.shape[0]):
        for j in range(cols.shape[1]):
            ncol = max(ncol, cols[c, j] + 1)
    nrev_max = ncol // 2
    ncol = 1 + 2 * nrev_max
    mdot = thrust / (c_kms * 1000.0)
    for i in prange(M):
        v1 = np.empty((ncol, 3))
        v2 = np.empty((ncol, 3))
        st = np.empty(ncol, dtype=np.int64)
        it = np.empty(ncol, dtype=np.int64)
        r = np.empty(3)
        vb = np.empty(3)
        r_prev = np.empty(3)
        v_arr = np.empty(3)
        c = rows[i]
        ok = Y[i, W - 1] <= t_limit[c]
        t_prev = t_s[c]
        for k in range(3):
            r_prev[k] = r_s[c, k]
            v_arr[k] = v_in[c, k]
        rem = rem0[c]
        spent = 0.0
        ex = 0.0
        total = 0.0
        for j in range(W):
            if not ok:
                break
            t = Y[i, j]
            tof = t - t_prev
            if tof < min_leg - 1e-9:
                ok = False
                break
            b = seg[c, j + 1]
            state_from_basis(el[b, 0], el[b, 1], bp[b], bq[b], m0[b] + nday[b] * (t - epoch[b]), mu, r, vb)
            col = cols[c, j]
            nr = (col + 1) // 2
            m = 1 + 2 * nr
            _izzo_one(r_prev, r, tof * 86400.0, mu, nr, True, v1[:m], v2[:m], st[:m], it[:m])
            if st[col] != 0:
                ok = False
                break
            d = math.sqrt((v1[col, 0] - v_arr[0]) ** 2 + (v1[col, 1] - v_arr[1]) ** 2 + (v1[col, 2] - v_arr[2]) ** 2)
            if j == 0 and launch:
                d = max(0.0, d - vinf_free)
            total += d
            spent += d
            use = min(rem, d)
            rest = d - use
            mass = m_s[c] * math.exp(-spent / c_kms)
            burnt = mdot * duty * tof * 86400.0
            cap = c_kms * math.log(mass / (mass - burnt)) if burnt < mass else math.inf
            rem = cap - rest
            if rem < 0.0:
                ex -= rem
                rem = 0.0
            for k in range(3):
                v_arr[k] = v2[col, k]
                r_prev[k] = r[k]
            t_prev = t
        if ok and rendezvous:
            d = math.sqrt((vb[0] - v_arr[0]) ** 2 + (vb[1] - v_arr[1]) ** 2 + (vb[2] - v_arr[2]) ** 2)
            total += d
            ex += max(0.0, d - rem)
        f = total + penalty * ex
        cost[i] = f if ok and math.isfinite(f) else math.inf


def window_costs(win: Windows, rows, y, ecfg: ExpandConfig, cap: CapacityConfig) -> np.ndarray:
    """The objective of :func:`evaluate_windows` alone, by the compiled kernel (the search's inner loop)."""
    t = B.gtoc4_with_earth()
    cost = np.empty(len(rows))
    thrust = cap.thrust_n if cap.enabled else 1e30
    _window_kernel(t.elements, t._p, t._q, t.m0, t._n_rad_day, t.epoch_mjd, t.mu, win.seg, win.t_s, win.r_s, win.v_in,
                   np.ascontiguousarray(rows, dtype=np.int64), np.ascontiguousarray(y, dtype=np.float64), win.cols, win.t_limit,
                   win.rem0, win.m_s, bool(win.launch), bool(win.rendezvous), float(ecfg.min_leg_days), C.GTOC4_VINF_MAX_KMS,
                   float(thrust), float(cap.duty), C_KMS, float(ecfg.capacity_penalty if cap.enabled else 0.0), cost)
    return cost


def _directions(W):
    eye = np.eye(W)
    d = [eye, -eye]
    if W > 1:
        d += [np.ones((1, W)), -np.ones((1, W))]
    return np.concatenate(d, axis=0)


def optimize_windows(win: Windows, ecfg: ExpandConfig, cap: CapacityConfig, step_days=None, max_iter=None):
    """Batched pattern search on every row of ``win`` (see the module docstring). Returns
    ``(y, eval_at_y, stats)``: the optimised epochs (C, W), their :class:`WindowEval` and counts
    (``sweeps``, ``evaluations`` of a window, ``lambert`` problems solved)."""
    C_, W = win.y0.shape
    y = win.y0.copy()
    rows = np.arange(C_)
    cur = evaluate_windows(win, rows, y, ecfg, cap)
    f = cur.cost.copy()
    h = np.full(C_, float(step_days if step_days is not None else ecfg.step_days))
    if W == 0 or C_ == 0:
        return y, cur, {"sweeps": 0, "evaluations": C_, "lambert": C_ * W}
    D = _directions(W)
    nd = len(D)
    lo = win.y0 - ecfg.max_shift_days
    hi = win.y0 + ecfg.max_shift_days
    active = np.isfinite(f) & (h >= ecfg.min_step_days)
    n_eval, sweeps = C_, 0
    for _ in range(int(ecfg.max_iter if max_iter is None else max_iter)):
        A = np.flatnonzero(active)
        if len(A) == 0:
            break
        sweeps += 1
        trial = y[A][:, None, :] + h[A][:, None, None] * D[None, :, :]
        inside = np.all((trial >= lo[A][:, None, :] - _TOL) & (trial <= hi[A][:, None, :] + _TOL), axis=2)
        costs = window_costs(win, np.repeat(A, nd), trial.reshape(-1, W), ecfg, cap)
        n_eval += len(A) * nd
        cost = np.where(inside.ravel(), costs, np.inf).reshape(len(A), nd)
        jb = np.argmin(cost, axis=1)
        fb = cost[np.arange(len(A)), jb]
        better = fb < f[A] - _TOL
        mv = A[better]
        y[mv] = trial[better, jb[better]]
        f[mv] = fb[better]
        h[A[~better]] *= 0.5
        active[A] = h[A] >= ecfg.min_step_days
    final = evaluate_windows(win, rows, y, ecfg, cap)
    n_eval += C_
    return y, final, {"sweeps": sweeps, "evaluations": n_eval, "lambert": n_eval * W}


# ----------------------------------------------------------------------------------- expansion
@dataclass(frozen=True)
class ExpandStats:
    """Counts of one batch expansion: parents, candidate asteroids within the radius, Lambert starts
    solved, children optimised, children below max_leg_dv, children fitting the engine, children kept,
    and the work of the window search."""

    n_parents: int = 0
    n_close: int = 0
    n_starts: int = 0
    n_optimized: int = 0
    n_below_dv: int = 0
    n_fit_capacity: int = 0
    n_children: int = 0
    lambert: int = 0
    sweeps: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def prefix_capacity(parents, s: int, cap: CapacityConfig):
    """Capacity state of branches at their body s (0 = Earth): (what the leg ending there has left,
    mass before the impulse there) — the greedy pass of :mod:`kust.tour.capacity` over the fixed part."""
    n = len(parents)
    if s == 0:
        return np.zeros(n), np.full(n, C.GTOC4_M0_KG)
    if not cap.enabled:
        return np.zeros(n), _mass_before(parents, s)
    vinf = np.array([p.vinf_kms for p in parents])
    first = np.maximum(0.0, np.linalg.norm(vinf, axis=1) - C.GTOC4_VINF_MAX_KMS)
    dvs = np.array([p.dv_kms[: s - 1] for p in parents]).reshape(n, s - 1)
    legs = np.diff(np.array([p.epochs[: s + 1] for p in parents]), axis=1)
    _, rem = chain_excess(first, dvs, legs, np.full(n, C.GTOC4_M0_KG), cap.thrust_n, cap.duty)
    return rem, _mass_before(parents, s)


def _mass_before(parents, s):
    tot = np.array([p.launch_dv_kms + math.fsum(p.dv_kms[: s - 1]) if s > 0 else 0.0 for p in parents])
    return C.GTOC4_M0_KG * np.exp(-tot / C_KMS)


def make_windows(branches, W: int, cap: CapacityConfig, rendezvous=False, cols=None) -> Windows:
    """The last ``W`` epochs of branches of equal length as a :class:`Windows` batch (W is cut to the
    number of bodies: the launch epoch stays fixed)."""
    table = B.gtoc4_with_earth()
    n = len(branches)
    k = len(branches[0].bodies)
    W = min(W, k)
    s = k - W
    seg = np.array([table.index(((B.EARTH,) + b.bodies)[s:]) for b in branches], dtype=np.int64).reshape(n, W + 1)
    ep = np.array([b.epochs for b in branches], dtype=float)
    t_s = ep[:, s].copy()
    r_s, v_s = table.state_at(seg[:, 0], t_s)
    if s == 0:
        v_in = v_s
    else:
        v_in = np.array([b.v_arr_kms[s - 1] for b in branches], dtype=float)
    rem0, m_s = prefix_capacity(branches, s, cap)
    t_limit = ep[:, 0] + C.GTOC4_MAX_DURATION_DAYS - 1e-6
    cols = np.zeros((n, W), dtype=np.int64) if cols is None else np.asarray(cols, dtype=np.int64).reshape(n, W)
    return Windows(seg, t_s, r_s, v_in, ep[:, s + 1:].copy(), cols, t_limit, rem0, m_s, s == 0, rendezvous)


def apply_windows(branches, win: Windows, y, ev: WindowEval):
    """The branches with their last W epochs replaced by ``y`` and impulses / arrival velocities
    re-derived from ``ev`` (the rendezvous impulse, if any, is not part of a branch)."""
    out = []
    W = y.shape[1]
    for c, b in enumerate(branches):
        k = len(b.bodies)
        s = k - W
        epochs = b.epochs[: s + 1] + tuple(float(t) for t in y[c])
        imp = [float(x) for x in ev.imp[c, :W]]
        varr = b.v_arr_kms[:s] + tuple(tuple(float(x) for x in v) for v in ev.v2[c])
        if s == 0:
            vinf = tuple(float(x) for x in ev.v1[c, 0] - win.v_in[c])
            dvs = tuple(imp[1:])
        else:
            vinf = b.vinf_kms
            dvs = b.dv_kms[: s - 1] + tuple(imp)
        out.append(Branch(b.bodies, epochs, vinf, dvs, varr))
    return out


def expand_batch(parents, ecfg: ExpandConfig, cap: CapacityConfig, rank=None):
    """Children of every parent (all with the same number of bodies): a list (per parent) of lists of
    :class:`Branch`, and :class:`ExpandStats`. ``rank(branches) -> keys`` orders a parent's children
    (smaller first; default: total dv); the best ``max_children`` that pass are kept."""
    if not parents:
        return [], ExpandStats()
    table = B.gtoc4_with_earth()
    ast = B.load_gtoc4()
    n = len(parents)
    last_idx = ast.index([p.bodies[-1] for p in parents])
    t_k = np.array([p.epochs[-1] for p in parents])
    r_k, _ = ast.state_at(last_idx, t_k)
    v_k = np.array([p.v_arr_kms[-1] for p in parents], dtype=float)
    d, t_close = close_approaches_batch(r_k, v_k, t_k, ecfg.horizon_days, ecfg.sample_days)
    close = d < ecfg.radius_au * C.AU
    for i, p in enumerate(parents):
        close[i, ast.index(p.bodies)] = False
    pi, bi = np.nonzero(close)
    n_close = len(pi)
    offsets = np.asarray(ecfg.tof_offsets_days, dtype=float)
    tof = (t_close[pi, bi] - t_k[pi])[:, None] + offsets[None, :]
    t_limit = np.array([p.epochs[0] for p in parents]) + C.GTOC4_MAX_DURATION_DAYS - 1e-6
    ok = (tof >= ecfg.min_leg_days) & (tof <= ecfg.max_leg_days) & (t_k[pi][:, None] + tof <= t_limit[pi][:, None])
    ci, oi = np.nonzero(ok)
    tofs = tof[ci, oi]
    r2, _ = ast.state_at(bi[ci], t_k[pi[ci]] + tofs)
    lam = izzo2015(r_k[pi[ci]], r2, tofs * C.DAY, C.MU_SUN, parallel=False if len(ci) < 4000 else None)
    dv = np.linalg.norm(lam.v1[:, 0] - v_k[pi[ci]], axis=1)
    dv = np.where(lam.ok[:, 0] & np.isfinite(dv), dv, np.inf)
    n_starts = int(np.isfinite(dv).sum())
    # best offset per candidate (ties: the shorter leg), then the best n_optimize candidates per parent
    best_dv = np.full(n_close, np.inf)
    best_tof = np.zeros(n_close)
    best_v2 = np.zeros((n_close, 3))
    order = np.lexsort((tofs, dv, ci))
    first = np.ones(len(order), dtype=bool)
    first[1:] = ci[order][1:] != ci[order][:-1]
    sel = order[first]
    best_dv[ci[sel]] = dv[sel]
    best_tof[ci[sel]] = tofs[sel]
    best_v2[ci[sel]] = lam.v2[sel, 0]
    good = np.flatnonzero(best_dv <= ecfg.max_raw_dv_kms)
    good = good[np.lexsort((bi[good], best_dv[good], pi[good]))]
    picked = []
    count = np.zeros(n, dtype=np.int64)
    for c in good:
        if count[pi[c]] < ecfg.n_optimize:
            count[pi[c]] += 1
            picked.append(c)
    children = []
    for c in picked:
        p = parents[pi[c]]
        children.append(Branch(p.bodies + (ast.names[bi[c]],), p.epochs + (float(t_k[pi[c]] + best_tof[c]),), p.vinf_kms,
                               p.dv_kms + (float(best_dv[c]),), p.v_arr_kms + (tuple(float(x) for x in best_v2[c]),)))
    owner = pi[np.array(picked, dtype=np.int64)] if picked else np.zeros(0, dtype=np.int64)
    lam_count = len(ci)
    sweeps = 0
    if children and ecfg.window > 0:
        win = make_windows(children, ecfg.window, cap)
        y, ev, st = optimize_windows(win, ecfg, cap)
        children = apply_windows(children, win, y, ev)
        excess = ev.excess
        lam_count += st["lambert"]
        sweeps = st["sweeps"]
    elif children:
        from .capacity import branch_excess
        excess = branch_excess(children, cap.thrust_n, cap.duty) if cap.enabled else np.zeros(len(children))
    else:
        excess = np.zeros(0)
    last_dv = np.array([c.dv_kms[-1] for c in children])
    below = last_dv <= ecfg.max_leg_dv_kms
    fits = below & (excess <= 1e-9 if cap.enabled else True)
    per_parent = [[] for _ in range(n)]
    for j in np.flatnonzero(fits):
        per_parent[owner[j]].append(children[j])
    for i, lst in enumerate(per_parent):
        if len(lst) > 1:
            keys = rank(lst) if rank is not None else [(c.total_dv_kms, c.bodies, c.epochs) for c in lst]
            lst = [c for _, c in sorted(zip(keys, lst), key=lambda kc: kc[0])]
        per_parent[i] = lst[: ecfg.max_children]
    stats = ExpandStats(n, n_close, n_starts, len(children), int(below.sum()), int(fits.sum()),
                        sum(len(x) for x in per_parent), lam_count, sweeps)
    return per_parent, stats
