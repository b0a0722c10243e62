"""Impulsive evaluation of a GTOC4 tour.

Each leg between consecutive bodies is a Lambert arc (Izzo 2015); at each body the impulse is the jump
between the arriving and the departing arc velocity; at launch the cost is dv_E = max(0, |v_inf| - 4 km/s);
at the last body the rendezvous impulse matches the body's velocity. Among the arcs of every leg (zero and
multi-revolution, both branches) the combination of lowest total dv is chosen exactly by dynamic
programming over the chain of legs, which also maximises the final mass (rocket equation, c = Isp g0).
When the tour gives ``launch.vinf_kms`` the first leg is propagated from Earth instead, and its miss
distance at the first body is checked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import bodies as B
from .. import constants as C
from ..kepler import propagate
from ..lambert import izzo2015
from .model import Tour


@dataclass(frozen=True)
class Violation:
    rule: str
    message: str


@dataclass(frozen=True)
class Arc:
    """The transfer arc flown into an event: revolutions, branch and end velocities (km/s)."""

    revs: int
    branch: str  # "single" (zero revolutions), "left", "right", or "propagated" (given launch v_inf)
    v_dep_kms: tuple
    v_arr_kms: tuple
    miss_km: float = 0.0


@dataclass(frozen=True)
class EventResult:
    body: str
    mjd: float
    kind: str
    arc: Arc | None
    dv_kms: float
    mass_kg: float


@dataclass(frozen=True)
class TourEvaluation:
    """The impulsive evaluation. ``status`` 0: evaluated; 1: evaluated, some leg has no arc;
    2: not evaluable (unknown bodies). ``violations`` lists every GTOC4 rule the tour breaks."""

    tour: Tour
    status: int
    message: str
    launch_vinf_kms: tuple | None
    launch_dv_kms: float
    launch_mass_kg: float
    events: tuple
    total_dv_kms: float
    final_mass_kg: float
    K: int
    flybys: int
    duration_days: float
    violations: tuple = ()
    warnings: tuple = ()
    max_revs: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        return self.status == 0 and not self.violations

    def to_dict(self) -> dict:
        """The tour document with per-event dv and mass, the arcs and the totals added (strict JSON:
        quantities that could not be computed are null)."""
        doc = self.tour.to_dict()
        if self.launch_vinf_kms is not None:
            doc["launch"]["vinf_kms"] = list(self.launch_vinf_kms)
            doc["launch"]["vinf_norm_kms"] = float(np.linalg.norm(self.launch_vinf_kms))
        doc["launch"]["dv_kms"] = self.launch_dv_kms
        doc["launch"]["mass_kg"] = self.launch_mass_kg
        for ev, res in zip(doc["events"], self.events):
            ev["dv_kms"] = res.dv_kms
            ev["mass_kg"] = res.mass_kg
            if res.arc is not None:
                ev["arc"] = {
                    "revs": res.arc.revs,
                    "branch": res.arc.branch,
                    "v_dep_kms": list(res.arc.v_dep_kms),
                    "v_arr_kms": list(res.arc.v_arr_kms),
                }
                if res.arc.branch == "propagated":
                    ev["arc"]["miss_km"] = res.arc.miss_km
        doc["totals"] = {
            "K": self.K,
            "flybys": self.flybys,
            "total_dv_kms": self.total_dv_kms,
            "final_mass_kg": self.final_mass_kg,
            "duration_days": self.duration_days,
            "max_revs": self.max_revs,
        }
        doc["violations"] = [{"rule": v.rule, "message": v.message} for v in self.violations]
        doc["warnings"] = list(self.warnings)
        doc["status"] = self.status
        return _nan_to_none(doc)


def _nan_to_none(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_nan_to_none(v) for v in x]
    return x


def _column_meta(max_revs):
    meta = [(0, "single")]
    for n in range(1, max_revs + 1):
        meta += [(n, "left"), (n, "right")]
    return meta


MAX_REVS = 20
"""Most revolutions per leg an evaluation considers (a GTOC4 leg of < 10 years around the Sun has fewer)."""


def rocket_mass(m0, dv_kms, c_kms=C.GTOC4_C_KMS):
    """Mass after an impulse dv (km/s) by the rocket equation."""
    return m0 * math.exp(-dv_kms / c_kms)


def chain_dv(v_earth, v_last, v_dep, v_arr, ok, rendezvous=True):
    """Least total impulse over the arc choices of a chain of legs, by dynamic programming.

    v_earth: (3,) Earth velocity at launch; v_last: (3,) velocity of the rendezvous body; v_dep, v_arr:
    (n_legs, ncol, 3) arc end velocities; ok: (n_legs, ncol). The launch costs max(0, |v_inf| - 4 km/s),
    each flyby the velocity jump, the rendezvous (when ``rendezvous``) the match to the body.
    Returns ``(total_dv, columns)``; total is inf when no chain of arcs exists.
    """
    n, ncol = ok.shape
    big = math.inf
    cost = np.maximum(0.0, np.linalg.norm(v_dep[0] - v_earth, axis=1) - C.GTOC4_VINF_MAX_KMS)
    cost = np.where(ok[0], cost, big)
    back = np.zeros((n, ncol), dtype=np.int64)
    with np.errstate(invalid="ignore"):
        for j in range(1, n):
            jump = np.linalg.norm(v_dep[j][None, :, :] - v_arr[j - 1][:, None, :], axis=2)  # (from, to)
            total = cost[:, None] + np.where(ok[j - 1][:, None] & ok[j][None, :], jump, big)
            total = np.where(np.isnan(total), big, total)
            back[j] = np.argmin(total, axis=0)
            cost = np.where(ok[j], total[back[j], np.arange(ncol)], big)
        arrive = np.linalg.norm(v_last[None, :] - v_arr[-1], axis=1) if rendezvous else np.zeros(ncol)
        final = cost + np.where(ok[-1], arrive, big)
    final = np.where(np.isnan(final), big, final)
    cols = np.zeros(n, dtype=np.int64)
    cols[-1] = int(np.argmin(final))
    for j in range(n - 1, 0, -1):
        cols[j - 1] = back[j, cols[j]]
    return float(final[cols[-1]]), cols


def leg_arcs(table, names, epochs, max_revs):
    """Lambert arcs of every leg of a body sequence at given epochs.

    Returns ``(r, v, v_dep, v_arr, ok)``: body states (n+1, 3) and the arcs (n, 1+2*max_revs, ...)."""
    epochs = np.asarray(epochs, dtype=float)
    tofs = np.diff(epochs)
    r, v = table.state_at(table.index(names), epochs)
    lam = izzo2015(r[:-1], r[1:], np.maximum(tofs, 0.0) * C.DAY, C.MU_SUN, max_revs=max_revs, prograde=True)
    ok = np.array(lam.ok, dtype=bool) & (tofs > 0)[:, None]
    return r, v, np.array(lam.v1, dtype=float), np.array(lam.v2, dtype=float), ok


def evaluate_tour(tour: Tour, max_revs: int = 2, table: B.BodySet | None = None) -> TourEvaluation:
    """Evaluate ``tour`` impulsively (see the module docstring). Never raises on a bad tour: the rules
    it breaks are listed in the result."""
    if not isinstance(max_revs, int) or not 0 <= max_revs <= MAX_REVS:
        raise ValueError(f"max_revs: expected an integer in [0, {MAX_REVS}], got {max_revs!r}")
    table = table or B.gtoc4_with_earth()
    violations: list[Violation] = []
    warnings: list[str] = []
    evs = tour.events
    n = len(evs)
    flybys = sum(1 for e in evs if e.kind == "flyby")
    duration = evs[-1].mjd - tour.launch_mjd

    # rules that need no dynamics
    if not C.GTOC4_LAUNCH_MIN_MJD < tour.launch_mjd < C.GTOC4_LAUNCH_MAX_MJD:
        violations.append(Violation("launch_window", f"launch MJD {tour.launch_mjd} is outside ({C.GTOC4_LAUNCH_MIN_MJD}, {C.GTOC4_LAUNCH_MAX_MJD})"))
    if not duration < C.GTOC4_MAX_DURATION_DAYS:
        violations.append(Violation("duration", f"tf - ts = {duration:.6f} d is not < {C.GTOC4_MAX_DURATION_DAYS} d"))
    seen = {}
    for k, e in enumerate(evs):
        if e.body in seen:
            violations.append(Violation("repeated_body", f"{e.body} appears at events {seen[e.body]} and {k}"))
        else:
            seen[e.body] = k
    for k, e in enumerate(evs[:-1]):
        if e.kind != "flyby":
            violations.append(Violation("event_kind", f"event {k} ({e.body}) is a {e.kind}; only the last event may be a rendezvous"))
    if evs[-1].kind != "rendezvous":
        violations.append(Violation("final_rendezvous", f"the last event ({evs[-1].body}) must be a rendezvous, got {evs[-1].kind}"))
    epochs = np.array(tour.epochs)
    tofs = np.diff(epochs)
    for k in np.flatnonzero(tofs <= 0):
        violations.append(Violation("time_order", f"event {k} ({evs[k].body}) at MJD {evs[k].mjd} is not after the previous epoch {epochs[k]}"))
    unknown = [e.body for e in evs if e.body not in table or e.body == B.EARTH]
    for name in unknown:
        violations.append(Violation("unknown_body", f"{name!r} is not a GTOC4 asteroid"))
    if unknown:
        return TourEvaluation(tour, 2, "not evaluable: unknown bodies", tour.launch_vinf_kms, math.nan, math.nan,
                              tuple(EventResult(e.body, e.mjd, e.kind, None, math.nan, math.nan) for e in evs),
                              math.nan, math.nan, n, flybys, duration, tuple(violations), (), max_revs)

    names = [B.EARTH] + [e.body for e in evs]
    meta = _column_meta(max_revs)
    r, v, v_dep, v_arr, ok = leg_arcs(table, names, epochs, max_revs)

    miss = 0.0
    propagated = tour.launch_vinf_kms is not None and tofs[0] > 0
    if propagated:
        v_launch = v[0] + np.asarray(tour.launch_vinf_kms)
        rp, vp = propagate(r[:1], v_launch[None, :], np.array([tofs[0] * C.DAY]), C.MU_SUN)
        miss = float(np.linalg.norm(rp[0] - r[1]))
        v_dep[0, :, :] = np.nan
        v_arr[0, :, :] = np.nan
        ok[0, :] = False
        v_dep[0, 0], v_arr[0, 0], ok[0, 0] = v_launch, vp[0], True
        if not miss <= C.GTOC4_POS_TOL_KM:  # NaN: the propagation failed
            violations.append(Violation("flyby_position", f"with the given launch v_inf the first leg misses {evs[0].body} by {miss:.1f} km (> {C.GTOC4_POS_TOL_KM} km)"))

    final_cost, cols = chain_dv(v[0], v[-1], v_dep, v_arr, ok)
    if not math.isfinite(final_cost):
        bad = [k for k in range(n) if not ok[k].any()]
        for k in bad:
            violations.append(Violation("no_arc", f"leg {k} ({names[k]} -> {names[k + 1]}) has no Lambert solution up to {max_revs} revolutions"))
        if not bad:
            violations.append(Violation("no_arc", "no sequence of arcs connects the tour"))
        return TourEvaluation(tour, 1, "no arc sequence", tour.launch_vinf_kms, math.nan, math.nan,
                              tuple(EventResult(e.body, e.mjd, e.kind, None, math.nan, math.nan) for e in evs),
                              math.nan, math.nan, n, flybys, duration, tuple(violations), (), max_revs)

    vinf_vec = v_dep[0, cols[0]] - v[0]
    vinf_norm = float(np.linalg.norm(vinf_vec))
    # the impulsive model charges a launch excess over 4 km/s as dv_E, whether v_inf is given or solved for
    dv_launch = max(0.0, vinf_norm - C.GTOC4_VINF_MAX_KMS)
    if vinf_norm > C.GTOC4_VINF_MAX_KMS:
        warnings.append(f"launch |v_inf| = {vinf_norm:.6f} km/s exceeds {C.GTOC4_VINF_MAX_KMS} km/s: the excess is charged as dv_E = {dv_launch:.6f} km/s")
    mass = rocket_mass(C.GTOC4_M0_KG, dv_launch)
    launch_mass = mass
    results = []
    total = dv_launch
    for j, e in enumerate(evs):
        c = cols[j]
        revs, branch = meta[c]
        if j == 0 and propagated:
            revs, branch = 0, "propagated"
        arc = Arc(revs, branch, tuple(map(float, v_dep[j, c])), tuple(map(float, v_arr[j, c])), miss if branch == "propagated" else 0.0)
        if j + 1 < n:
            dv = float(np.linalg.norm(v_dep[j + 1, cols[j + 1]] - v_arr[j, c]))
        else:
            dv = float(np.linalg.norm(v[-1] - v_arr[j, c]))
        mass = rocket_mass(mass, dv)
        total += dv
        results.append(EventResult(e.body, e.mjd, e.kind, arc, dv, mass))
    if mass < C.GTOC4_MDRY_KG:
        violations.append(Violation("final_mass", f"final mass {mass:.3f} kg is below {C.GTOC4_MDRY_KG} kg"))
    return TourEvaluation(tour, 0, "evaluated", tuple(map(float, vinf_vec)), dv_launch, launch_mass, tuple(results),
                          total, mass, n, flybys, duration, tuple(violations), tuple(warnings), max_revs)
