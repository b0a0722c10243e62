"""The bush ("куст"): impulsive GTOC4 tours grown one asteroid per stage, and pruned (seed steps 2-5).

This module holds the :class:`Branch` type and the scalar reference implementation of one stage
(SLSQP per child, no thrust check). ``kust tour grow`` runs the batched, thrust-aware stages instead:
:mod:`kust.tour.expand` (expansion and the window search), :mod:`kust.tour.prune`,
:mod:`kust.tour.finish` and the stage protocol :mod:`kust.tour.stages` (``docs/bush.md``).

A :class:`Branch` is an ordered set of asteroids with its epochs, launch v_inf, the impulses at the bodies
passed so far and the velocity arriving at its last body. One stage:

1. :func:`expand` continues the arrival trajectory ballistically for ``horizon_days``, finds the asteroids
   that come within ``radius_au`` of it and when, and solves Lambert problems from the last body to each
   of them for times of flight around the close approach; the impulse at the last body is
   ``|v1 - v_arrival|``. The best ``max_children`` children below ``max_leg_dv_kms`` are kept, each with
   its last ``window`` epochs re-optimised (:func:`optimize_tail`, the seed's branch time optimisation).
2. :func:`select` prunes a stage's children: one branch per distinct body sequence and arrival epoch
   (arrivals at the last body in the same ``distinct_days`` bucket are the same branch), duration at most the
   stage's shortest plus ``duration_slack_days``, mass above the line m = 1500 kg - 92 kg/yr * T, then the
   ``keep`` best by (total dv, duration, bodies) — a total order, so the outcome does not depend on the
   order children arrive in.
3. :func:`finalize` adds the rendezvous impulse at the last body; :func:`best_final` picks the tour with the
   most asteroids, then the highest final mass.

Everything is pure and deterministic: a stage's tasks are functions of their inputs, ties are explicit.
Arcs in the bush are zero-revolution prograde; the final tour is re-evaluated with multi-revolution arcs by
:func:`kust.tour.evaluate.evaluate_tour`. Units: km, km/s, kg, days, MJD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from .. import bodies as B
from .. import constants as C
from ..errors import InputError
from ..kepler import propagate_grid
from ..lambert import izzo2015
from .evaluate import leg_arcs, rocket_mass
from .model import Event, Tour

EXPAND_DEFAULTS = {
    "horizon_days": 120.0,
    "sample_days": 2.0,
    "radius_au": 0.1,
    "tof_offsets_days": [-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0],
    "min_leg_days": 10.0,
    "max_leg_days": 250.0,
    "max_leg_dv_kms": 3.0,
    "max_children": 8,
    "window": 2,
}
SELECT_DEFAULTS = {"keep": 1000, "duration_slack_days": 325.0, "mass_slope_kg_per_year": 92.0, "distinct_days": 30.0}


def _resolve(defaults, options, what):
    options = dict(options or {})
    unknown = set(options) - set(defaults)
    if unknown:
        raise InputError(f"{what}: unknown setting(s) {sorted(unknown)} (expected some of {sorted(defaults)})")
    return {**defaults, **options}


@dataclass(frozen=True)
class Branch:
    """One node of the bush.

    bodies: asteroid names in order; epochs: (t_launch, t_1, ..., t_k) MJD; vinf_kms: launch v_inf (3);
    dv_kms: impulses at bodies 1..k-1; v_arr_kms: ((3,) per leg) velocities arriving at each body — the
    last one is the state the next leg starts from (its impulse is not known until the next body is).
    """

    bodies: tuple
    epochs: tuple
    vinf_kms: tuple
    dv_kms: tuple
    v_arr_kms: tuple

    @property
    def launch_dv_kms(self) -> float:
        return max(0.0, math.sqrt(sum(x * x for x in self.vinf_kms)) - C.GTOC4_VINF_MAX_KMS)

    @property
    def total_dv_kms(self) -> float:
        return self.launch_dv_kms + math.fsum(self.dv_kms)

    @property
    def mass_kg(self) -> float:
        return rocket_mass(C.GTOC4_M0_KG, self.total_dv_kms)

    @property
    def duration_days(self) -> float:
        return self.epochs[-1] - self.epochs[0]

    @property
    def sort_key(self) -> tuple:
        return (round(self.total_dv_kms, 12), round(self.duration_days, 9), self.bodies, self.epochs)

    def as_dict(self) -> dict:
        return {"bodies": list(self.bodies), "epochs_mjd": list(self.epochs), "vinf_kms": list(self.vinf_kms),
                "dv_kms": list(self.dv_kms), "v_arr_kms": [list(v) for v in self.v_arr_kms]}

    @classmethod
    def from_dict(cls, d) -> "Branch":
        try:
            bodies = tuple(str(b) for b in d["bodies"])
            epochs = tuple(float(t) for t in d["epochs_mjd"])
            vinf = tuple(float(x) for x in d["vinf_kms"])
            dv = tuple(float(x) for x in d["dv_kms"])
            varr = tuple(tuple(float(x) for x in v) for v in d["v_arr_kms"])
        except KeyError as exc:
            raise InputError(f"branch: missing field {exc.args[0]!r}") from None
        except (TypeError, ValueError):
            raise InputError(f"branch: expected names and numbers, got {d!r}") from None
        k = len(bodies)
        if k < 1 or len(epochs) != k + 1 or len(vinf) != 3 or len(dv) != k - 1 or len(varr) != k or any(len(v) != 3 for v in varr):
            raise InputError(f"branch: inconsistent lengths (bodies {k}, epochs {len(epochs)}, dv {len(dv)}, v_arr {len(varr)})")
        return cls(bodies, epochs, vinf, dv, varr)

    def to_tour(self) -> Tour:
        """The branch as a tour whose last body is the rendezvous."""
        evs = tuple(Event(b, t, "flyby") for b, t in zip(self.bodies[:-1], self.epochs[1:-1]))
        evs += (Event(self.bodies[-1], self.epochs[-1], "rendezvous"),)
        return Tour(self.epochs[0], evs, None, "gtoc4", "bush")


def branch_from_transfer(transfer) -> Branch:
    """A first-stage branch from a kept stage-one transfer (:class:`kust.tour.screening.Transfer`)."""
    table = B.gtoc4_with_earth()
    r, v = table.state_at(table.index([B.EARTH, transfer.body]), [transfer.launch_mjd, transfer.arrival_mjd])
    lam = izzo2015(r[0], r[1], (transfer.arrival_mjd - transfer.launch_mjd) * C.DAY, C.MU_SUN)
    if not lam.ok[0, 0]:
        raise InputError(f"transfer to {transfer.body} at {transfer.launch_mjd}: no Lambert arc")
    vinf = lam.v1[0, 0] - v[0]
    return Branch((transfer.body,), (transfer.launch_mjd, transfer.arrival_mjd), tuple(map(float, vinf)), (),
                  (tuple(map(float, lam.v2[0, 0])),))


def close_approaches(branch: Branch, opts: dict, table: B.BodySet | None = None):
    """Asteroids (not yet visited) that come within ``radius_au`` of the ballistic continuation of the
    arrival trajectory over ``horizon_days``: ``(row indices, times after arrival in days)`` of the closest
    sample, in table order."""
    table = table or B.load_gtoc4()
    t_k = branch.epochs[-1]
    dts = np.arange(opts["sample_days"], opts["horizon_days"] + 1e-9, opts["sample_days"])
    r_k, _ = table.state_at(table.index(branch.bodies[-1]), t_k)
    rs = propagate_grid(r_k, np.array([branch.v_arr_kms[-1]]), dts * C.DAY, C.MU_SUN)[0][0]
    n = len(table)
    ra, _ = table.state_at(np.repeat(np.arange(n), len(dts)), np.tile(t_k + dts, n))
    d = np.linalg.norm(ra.reshape(n, len(dts), 3) - rs[None, :, :], axis=2)
    jmin = np.argmin(d, axis=1)
    dmin = d[np.arange(n), jmin]
    close = dmin < opts["radius_au"] * C.AU
    for b in branch.bodies:
        close[table.index(b)[0]] = False
    rows = np.flatnonzero(close)
    return rows, dts[jmin[rows]]


def optimize_tail(branch: Branch, window: int, min_leg_days: float, table: B.BodySet | None = None) -> Branch:
    """Re-optimise the last ``window`` epochs of a branch (the earlier ones fixed) for least total impulse
    at the bodies they touch (launch cost included when the window reaches it). The arrival at the last
    body is left free, as in the seed's intermediate stages. Returns the better of the input and the result."""
    table = table or B.gtoc4_with_earth()
    k = len(branch.bodies)
    m = min(window, k)
    if m < 1:
        return branch
    names = [B.EARTH, *branch.bodies]
    x_fixed = np.array(branch.epochs[: k + 1 - m])
    s = k - m  # index of the last fixed epoch: legs s+1..k are re-solved
    t_s = x_fixed[-1]
    v_in = table.state_at(table.index(names[s]), t_s)[1][0] if s == 0 else np.array(branch.v_arr_kms[s - 1])
    seg_names = names[s:]
    t_max = branch.epochs[0] + C.GTOC4_MAX_DURATION_DAYS - 1e-6

    def parts(y):
        _, _, v_dep, v_arr, ok = leg_arcs(table, seg_names, np.concatenate([[t_s], y]), 0)
        v_dep, v_arr, ok = v_dep[:, 0], v_arr[:, 0], ok[:, 0]
        if not ok.all():
            return None
        dv = [float(np.linalg.norm(v_dep[0] - v_in))]
        dv += [float(np.linalg.norm(v_dep[j + 1] - v_arr[j])) for j in range(m - 1)]
        return dv, v_dep, v_arr

    def cost(y):
        p = parts(y)
        if p is None:
            return 1e3
        dv = p[0]
        first = max(0.0, dv[0] - C.GTOC4_VINF_MAX_KMS) if s == 0 else dv[0]
        return first + math.fsum(dv[1:])

    y0 = np.array(branch.epochs[k + 1 - m :])
    A = np.zeros((m, m))
    b = np.full(m, min_leg_days)
    for j in range(m):
        A[j, j] = 1.0
        if j:
            A[j, j - 1] = -1.0
    b[0] += t_s
    cons = [{"type": "ineq", "fun": lambda y: A @ y - b, "jac": lambda y: A},
            {"type": "ineq", "fun": lambda y: t_max - y[-1]}]
    f0 = cost(y0)
    res = minimize(cost, y0, method="SLSQP", constraints=cons, options={"maxiter": 60, "ftol": 1e-9, "eps": 1e-4})
    y = res.x
    if not (np.all(A @ y - b >= -1e-7) and y[-1] <= t_max + 1e-9) or not res.fun < f0 - 1e-9:
        return branch
    p = parts(y)
    if p is None:
        return branch
    dv, v_dep, v_arr = p
    epochs = tuple(branch.epochs[: k + 1 - m]) + tuple(float(t) for t in y)
    if s == 0:
        vinf = tuple(float(x) for x in v_dep[0] - v_in)
        dvs = tuple(dv[1:])
    else:
        vinf = branch.vinf_kms
        dvs = tuple(branch.dv_kms[: s - 1]) + tuple(dv)
    varr = tuple(branch.v_arr_kms[:s]) + tuple(tuple(map(float, v)) for v in v_arr)
    return Branch(branch.bodies, epochs, vinf, dvs, varr)


def expand(branch: Branch, options: dict | None = None) -> list[Branch]:
    """The children of a branch: one more GTOC4 asteroid each (see the module docstring)."""
    opts = _resolve(EXPAND_DEFAULTS, options, "expand")
    full = B.gtoc4_with_earth()
    asteroids = B.load_gtoc4()
    rows, t_close = close_approaches(branch, opts, asteroids)
    if len(rows) == 0:
        return []
    offsets = np.asarray(opts["tof_offsets_days"], dtype=float)
    tof = (t_close[:, None] + offsets[None, :]).ravel()
    cand = np.repeat(rows, len(offsets))
    t_k = branch.epochs[-1]
    t_limit = branch.epochs[0] + C.GTOC4_MAX_DURATION_DAYS - 1e-6
    keep = (tof >= opts["min_leg_days"]) & (tof <= opts["max_leg_days"]) & (t_k + tof < t_limit)
    tof, cand = tof[keep], cand[keep]
    if len(tof) == 0:
        return []
    r_k, _ = asteroids.state_at(asteroids.index(branch.bodies[-1]), t_k)
    r2, v2b = asteroids.state_at(cand, t_k + tof)
    lam = izzo2015(np.repeat(r_k, len(tof), axis=0), r2, tof * C.DAY, C.MU_SUN)
    v_in = np.array(branch.v_arr_kms[-1])
    dv = np.where(lam.ok[:, 0], np.linalg.norm(lam.v1[:, 0] - v_in, axis=1), np.inf)
    # best time of flight per candidate asteroid (ties: shorter flight)
    order = np.lexsort((tof, dv, cand))
    first = np.ones(len(order), dtype=bool)
    first[1:] = cand[order][1:] != cand[order][:-1]
    best = order[first]
    best = best[np.isfinite(dv[best]) & (dv[best] <= opts["max_leg_dv_kms"])]
    best = best[np.lexsort((cand[best], dv[best]))][: int(opts["max_children"])]
    children = []
    for j in best:
        child = Branch(branch.bodies + (asteroids.names[cand[j]],), branch.epochs + (float(t_k + tof[j]),), branch.vinf_kms,
                       branch.dv_kms + (float(dv[j]),), branch.v_arr_kms + (tuple(map(float, lam.v2[j, 0])),))
        if opts["window"] > 0:
            child = optimize_tail(child, int(opts["window"]), float(opts["min_leg_days"]), full)
        children.append(child)
    return children


def select(children, options: dict | None = None) -> list[Branch]:
    """Prune one stage's children (see the module docstring). Deterministic: a total order on branches."""
    opts = _resolve(SELECT_DEFAULTS, options, "select")
    best: dict = {}
    for c in children:
        c = c if isinstance(c, Branch) else Branch.from_dict(c)
        key = (c.bodies, math.floor(c.epochs[-1] / opts["distinct_days"]))
        old = best.get(key)
        if old is None or c.sort_key < old.sort_key:
            best[key] = c
    pool = list(best.values())
    if not pool:
        return []
    shortest = min(c.duration_days for c in pool)
    slope = opts["mass_slope_kg_per_year"] / C.YEAR
    pool = [c for c in pool if c.duration_days <= shortest + opts["duration_slack_days"]
            and c.mass_kg >= C.GTOC4_M0_KG - slope * c.duration_days]
    pool.sort(key=lambda c: c.sort_key)
    return pool[: int(opts["keep"])]


def finalize(branch: Branch, table: B.BodySet | None = None) -> tuple[float, float]:
    """(rendezvous impulse at the last body, final mass) of a branch ended there."""
    table = table or B.load_gtoc4()
    _, v = table.state_at(table.index(branch.bodies[-1]), branch.epochs[-1])
    dv = float(np.linalg.norm(v[0] - np.array(branch.v_arr_kms[-1])))
    return dv, rocket_mass(C.GTOC4_M0_KG, branch.total_dv_kms + dv)


def best_final(branches, table: B.BodySet | None = None):
    """The branch to end with: most asteroids, then highest final mass (>= 500 kg), then the sort key.
    Returns ``(branch, rendezvous_dv, final_mass)`` or None when no branch keeps 500 kg."""
    scored = []
    for b in branches:
        dv, m = finalize(b, table)
        if m >= C.GTOC4_MDRY_KG and b.duration_days < C.GTOC4_MAX_DURATION_DAYS:
            scored.append((-len(b.bodies), -m, b.sort_key, b, dv, m))
    if not scored:
        return None
    scored.sort(key=lambda s: s[:3])
    _, _, _, b, dv, m = scored[0]
    return b, dv, m


@dataclass(frozen=True)
class BushResult:
    stages: tuple  # per stage: dict(stage, n_parents, n_children, n_kept, best_dv_kms, shortest_days)
    final: Branch | None
    rendezvous_dv_kms: float
    final_mass_kg: float
    survivors: tuple

    @property
    def K(self) -> int:
        return len(self.final.bodies) if self.final else 0


def grow(first_stage, n_stages: int, expand_options: dict | None = None, select_options: dict | None = None) -> BushResult:
    """Grow a bush in one process: ``first_stage`` branches (or stage-one transfers), ``n_stages`` more
    asteroids, pruning after each stage. The swarm runs the same functions as distributed tasks."""
    branches = [b if isinstance(b, Branch) else branch_from_transfer(b) for b in first_stage]
    branches = select(branches, select_options)
    stages = []
    finals = list(branches)
    for stage in range(2, n_stages + 2):
        children = [c for b in branches for c in expand(b, expand_options)]
        kept = select(children, select_options)
        stages.append({"stage": stage, "n_parents": len(branches), "n_children": len(children), "n_kept": len(kept),
                       "best_dv_kms": kept[0].total_dv_kms if kept else math.nan,
                       "shortest_days": min((c.duration_days for c in kept), default=math.nan)})
        if not kept:
            break
        branches = kept
        finals.extend(kept)
    pick = best_final(finals)
    if pick is None:
        return BushResult(tuple(stages), None, math.nan, math.nan, tuple(branches))
    b, dv, m = pick
    return BushResult(tuple(stages), b, dv, m, tuple(branches))
