"""The final stage of the bush: the rendezvous (Grigoriev & Zapletin 2009, step 5; ``docs/bush.md``).

For every branch handed to :func:`finish_batch` two endings are tried:

- at its own last body: the last ``window`` epochs re-optimised for the total impulse with the
  rendezvous impulse |v_body - v_arrival| counted (the intermediate stages left the arrival free);
- at one more body, on a long final leg: the asteroids within ``radius_au`` of the coasted arrival arc
  over ``horizon_days``, every time of flight ``tof_min_days``..``tof_max_days`` (``tof_step_days``
  apart) with 0..``max_revs`` revolutions (both branches), scored by departure plus rendezvous impulse;
  the best ``n_targets`` then get the window optimisation with the revolution count of their final leg
  held.

A :class:`CompleteTour` is kept when its final mass is at least 500 kg, it lasts less than 3652.5 d and
(with the check on) every impulse, the launch excess and the rendezvous impulse included, fits the
engine (:mod:`kust.tour.capacity`). The best tours are ordered by most asteroids, then highest final
mass, then bodies and epochs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .. import bodies as B
from .. import constants as C
from ..errors import InputError
from ..lambert import izzo2015
from .bush import Branch
from .capacity import branch_excess, leg_capacity, required_thrust
from .config import CapacityConfig, ExpandConfig, FinishConfig
from .evaluate import rocket_mass
from .expand import apply_windows, close_approaches_batch, make_windows, optimize_windows


@dataclass(frozen=True)
class CompleteTour:
    """A tour ending with a rendezvous at ``branch``'s last body; ``rendezvous_dv_kms`` the impulse there."""

    branch: Branch
    rendezvous_dv_kms: float

    @property
    def K(self) -> int:
        return len(self.branch.bodies)

    @property
    def total_dv_kms(self) -> float:
        return self.branch.total_dv_kms + self.rendezvous_dv_kms

    @property
    def final_mass_kg(self) -> float:
        return rocket_mass(C.GTOC4_M0_KG, self.total_dv_kms)

    @property
    def sort_key(self) -> tuple:
        return (-self.K, -self.final_mass_kg, self.branch.bodies, self.branch.epochs)

    def to_tour(self):
        return self.branch.to_tour()

    def as_dict(self) -> dict:
        return {"branch": self.branch.as_dict(), "rendezvous_dv_kms": self.rendezvous_dv_kms}

    @classmethod
    def from_dict(cls, d) -> "CompleteTour":
        try:
            return cls(Branch.from_dict(d["branch"]), float(d["rendezvous_dv_kms"]))
        except KeyError as exc:
            raise InputError(f"complete tour: missing field {exc.args[0]!r}") from None
        except (TypeError, ValueError):
            raise InputError(f"complete tour: expected a branch and a number, got {d!r}") from None

    def required_thrust_n(self, duty: float) -> float:
        """The least thrust (N) with which every impulse fits its legs at this duty."""
        return required_thrust(self.branch, duty, self.rendezvous_dv_kms)


def _rendezvous_dv(branches):
    table = B.load_gtoc4()
    _, v = table.state_at(table.index([b.bodies[-1] for b in branches]), [b.epochs[-1] for b in branches])
    return np.linalg.norm(v - np.array([b.v_arr_kms[-1] for b in branches]), axis=1)


def _keep(cands, cap: CapacityConfig):
    """The complete tours among ``cands`` that keep 500 kg, end in time and fit the engine."""
    if not cands:
        return []
    rdv = _rendezvous_dv(cands)
    excess = branch_excess(cands, cap.thrust_n, cap.duty, rdv) if cap.enabled else np.zeros(len(cands))
    out = []
    for b, dv, ex in zip(cands, rdv, excess):
        t = CompleteTour(b, float(dv))
        if t.final_mass_kg >= C.GTOC4_MDRY_KG and b.duration_days < C.GTOC4_MAX_DURATION_DAYS and ex <= 1e-9:
            out.append(t)
    return out


def _optimize_ending(branches, fcfg: FinishConfig, ecfg: ExpandConfig, cap: CapacityConfig, cols=None):
    if not branches:
        return []
    out = []
    by_len: dict = {}
    for i, b in enumerate(branches):
        by_len.setdefault(len(b.bodies), []).append(i)
    for rows in by_len.values():
        group = [branches[i] for i in rows]
        W = min(fcfg.window, len(group[0].bodies))
        gcols = None
        if cols is not None:
            gcols = np.zeros((len(group), W), dtype=np.int64)
            gcols[:, -1] = [cols[i] for i in rows]
        win = make_windows(group, W, cap, rendezvous=True, cols=gcols)
        y, ev, _ = optimize_windows(win, replace(ecfg, step_days=fcfg.step_days, max_shift_days=fcfg.max_shift_days), cap)
        out += apply_windows(group, win, y, ev)
    return out


def finish_batch(branches, fcfg: FinishConfig, ecfg: ExpandConfig, cap: CapacityConfig, add_body=True):
    """Complete tours from ``branches`` (see the module docstring), best first, and counts.
    ``add_body`` False tries only the rendezvous at each branch's own last body."""
    branches = list(branches)
    counts = {"n_branches": len(branches), "n_targets": 0, "lambert": 0}
    own = _optimize_ending(branches, fcfg, ecfg, cap)
    extra = []
    if add_body and fcfg.n_targets > 0 and branches:
        extra, counts["n_targets"], counts["lambert"] = _new_endings(branches, fcfg, ecfg, cap)
    tours = _keep(own, cap) + _keep(extra, cap)
    tours.sort(key=lambda t: t.sort_key)
    counts["n_tours"] = len(tours)
    return tours, counts


def _new_endings(branches, fcfg: FinishConfig, ecfg: ExpandConfig, cap: CapacityConfig):
    ast = B.load_gtoc4()
    n = len(branches)
    t_k = np.array([b.epochs[-1] for b in branches])
    r_k, _ = ast.state_at(ast.index([b.bodies[-1] for b in branches]), t_k)
    v_k = np.array([b.v_arr_kms[-1] for b in branches], dtype=float)
    t_limit = np.array([b.epochs[0] for b in branches]) + C.GTOC4_MAX_DURATION_DAYS - 1e-6
    horizon = float(min(fcfg.horizon_days, max(t_limit.max() - t_k.min(), ecfg.sample_days * 3)))
    d, _ = close_approaches_batch(r_k, v_k, t_k, horizon, ecfg.sample_days)
    close = d < fcfg.radius_au * C.AU
    for i, b in enumerate(branches):
        close[i, ast.index(b.bodies)] = False
    pi, bi = np.nonzero(close)
    tofs = np.arange(fcfg.tof_min_days, fcfg.tof_max_days + 1e-9, fcfg.tof_step_days)
    pj = np.repeat(pi, len(tofs))
    bj = np.repeat(bi, len(tofs))
    tj = np.tile(tofs, len(pi))
    ok = t_k[pj] + tj <= t_limit[pj]
    pj, bj, tj = pj[ok], bj[ok], tj[ok]
    if len(pj) == 0:
        return [], 0, 0
    r2, v2b = ast.state_at(bj, t_k[pj] + tj)
    lam = izzo2015(r_k[pj], r2, tj * C.DAY, C.MU_SUN, max_revs=fcfg.max_revs)
    cost = (np.linalg.norm(lam.v1 - v_k[pj][:, None, :], axis=2) + np.linalg.norm(lam.v2 - v2b[:, None, :], axis=2))
    if cap.enabled:  # the rendezvous impulse must fit on the final leg: score what does not
        mass = np.array([b.mass_kg for b in branches])[pj]
        room = leg_capacity(tj, mass, cap.thrust_n, cap.duty)[:, None]
        cost = cost + ecfg.capacity_penalty * np.maximum(0.0, np.linalg.norm(lam.v2 - v2b[:, None, :], axis=2) - room)
    cost = np.where(lam.ok, cost, np.inf)
    col = np.argmin(cost, axis=1)
    best = cost[np.arange(len(pj)), col]
    # best (tof, column) per (branch, body), then the best n_targets bodies per branch
    pair = pj * len(ast) + bj
    order = np.lexsort((tj, best, pair))
    first = np.ones(len(order), dtype=bool)
    first[1:] = pair[order][1:] != pair[order][:-1]
    sel = order[first & np.isfinite(best[order])]
    sel = sel[np.lexsort((bj[sel], best[sel], pj[sel]))]
    taken = np.zeros(n, dtype=np.int64)
    cands, cols = [], []
    for j in sel:
        b = branches[pj[j]]
        if taken[pj[j]] >= fcfg.n_targets:
            continue
        taken[pj[j]] += 1
        c = int(col[j])
        dv_dep = float(np.linalg.norm(lam.v1[j, c] - v_k[pj[j]]))
        cands.append(Branch(b.bodies + (ast.names[bj[j]],), b.epochs + (float(t_k[pj[j]] + tj[j]),), b.vinf_kms,
                            b.dv_kms + (dv_dep,), b.v_arr_kms + (tuple(float(x) for x in lam.v2[j, c]),)))
        cols.append(c)
    out = _optimize_ending(cands, fcfg, ecfg, cap, cols)
    return out, len(cands), int(lam.ok.size)


def best_tours(tours, n: int) -> list:
    """The best ``n`` distinct complete tours (one per body sequence): most asteroids, then mass."""
    seen, out = set(), []
    for t in sorted(tours, key=lambda t: t.sort_key):
        if t.branch.bodies in seen:
            continue
        seen.add(t.branch.bodies)
        out.append(t)
        if len(out) >= n:
            break
    return out


def max_required_thrust(tours, duty: float) -> float:
    return max((t.required_thrust_n(duty) for t in tours), default=math.nan)
