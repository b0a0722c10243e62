"""From an impulsive tour to a bounded-thrust trajectory (Grigoriev & Zapletin 2009, second half).

The stages, each a continuation of the multipoint boundary-value problem (:mod:`kust.indirect.bvp`) with
adaptive steps, every Newton and continuation step recorded:

1. ``relax``: eps = 0, the impulsive tour itself (exact; :mod:`kust.indirect.guess`);
2. ``eps``: eps 0 -> 1 under the quadratic functional: the impulses become energy-optimal thrust, the flyby
   epochs free;
3. ``eta``: the launch v_inf turned onto the primer (the transversality condition of |v_inf| = its bound);
   or, when the primer opposes v_inf (the bound is not active), ``vinf``: the launch velocity freed (three more
   unknowns) and moved to the transversality condition p_v(t_s) = 0, kept if it stays within the bound;
4. ``gamma``: the control law T = Tmax gamma arctan(chi/gamma), continued in beta = 1/gamma from 0 (the
   quadratic law) to pi/2 (gamma = 2/pi, T < Tmax everywhere);
5. ``s``: T = Tmax gamma arctan(chi^s/gamma), s 1 -> 2.5 (closer to bang-bang, less propellant);
6. ``fuel``: s 2.5 -> 6, towards the bang-bang control of least propellant (kept only if it converges).

A flyby the bounded law cannot pass (the ``gamma`` stage stops short) is found from the thrust demand: the
leg whose largest chi is highest at the last solution reached is saturated; of the flybys at its ends the
one whose removal costs the impulsive tour least (:func:`kust.tour.evaluate.evaluate_tour` at the remaining
epochs) is dropped, with the reason recorded, and the conversion starts again from the reduced tour (likewise when the
trajectory is flown but ends below the 500 kg dry mass: the most strained flyby costs the most propellant),
re-timed by :func:`kust.tour.optimize.optimize_epochs` when it is short (``RETIME_MAX_EVENTS``); on a long
tour (where that costs a minute) only the two epochs next to the dropped flyby are re-timed (Nelder-Mead).

Units: km, km/s, kg, N, MJD in the results; the scaled units of ``dynamics`` inside.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .. import bodies as Bd
from .. import constants as C
from ..shooting import POLISH_FAILED, ContinuationResult, Step, continuation, newton
from ..tour.model import Event, Tour
from ..tour.evaluate import evaluate_tour
from ..tour.optimize import optimize_epochs
from . import bvp
from . import dynamics as D
from .guess import MAX_ARC_DAYS, tour_spec

BETA_BOUNDED = math.pi / 2.0
"""beta = 1/gamma at gamma = 2/pi, where the arctan law guarantees T < Tmax."""
S_FINAL = 2.5
S_FUEL = 6.0
"""The fuel stage's exponent: on the 47-asteroid bush tour s = 2.5 -> 6 recovers 10.4 kg of propellant
(580.2 -> 590.7 kg), s = 1 would leave 548.9 kg."""
RETIME_MAX_EVENTS = 12
"""A reduced tour of at most this many events is re-timed for least impulsive dv before it is converted again
(seconds); a longer one keeps its epochs (a re-timing costs a minute there, and the boundary-value problem
frees the flyby epochs itself)."""
POLISH_RTOL = 1e-12
SHARPEN_TRIES = 4
RETRY_FROM = 0.75
"""A stage that stops after this fraction of its path is continued with finer steps before it is called failed."""
GAMMA_DSTEP_MIN = 0.01
"""Smallest step of the gamma continuation (in its path parameter, 0..1): a stage that needs smaller steps
is stopped by a saturated leg, and finding that out sooner leaves more time for the reduced tour."""
ROW_DAYS = 0.25
"""Spacing of the rows of a written trajectory (the thrust is linear between rows)."""
THRUST_INTERP_TOL_N = 3e-5
"""Where the thrust at an interval's midpoint departs from the straight line by more than this, the interval is
halved: a thrust error dT over 0.25 d moves the velocity by about dT/m * 21600 s, 1.3e-6 km/s at 500 kg, a
tenth of the file's velocity tolerance."""
ROW_REFINE_LEVELS = 3
PROFILE_POINTS_PER_ARC = 24
"""Samples per arc of a stage's thrust profile (``convert_tour(stage_profiles=True)``)."""


@dataclass(frozen=True)
class StageOutcome:
    """One stage of a conversion: the parameter's path, how far it got, and its cost."""

    name: str
    param: str
    start: float
    target: float
    reached: float
    success: bool
    n_steps: int
    nit: int
    nfev: int
    njev: int
    message: str
    wall_s: float


@dataclass(frozen=True)
class Drop:
    """A flyby dropped by the conversion, and why."""

    body: str
    mjd: float
    reason: str


@dataclass(frozen=True)
class Conversion:
    """Result of :func:`convert_tour` (scipy's OptimizeResult habit: failure is a result, not an exception).

    ``tour`` is the tour actually converted (the input less the dropped flybys), ``events`` its events at
    the converged epochs. ``z``, ``spec`` and ``settings`` reproduce the trajectory (:func:`solution_rows`)."""

    success: bool
    status: int
    message: str
    tour: Tour
    K_before: int
    K: int
    events: tuple
    launch_mjd: float
    vinf_kms: tuple
    final_mass_kg: float
    impulsive_mass_kg: float
    dropped: tuple
    stages: tuple
    history: tuple = field(repr=False)
    nit: int = 0
    nfev: int = 0
    njev: int = 0
    wall_s: float = 0.0
    integration_s: float = 0.0
    max_thrust_n: float = math.nan
    z: np.ndarray | None = field(default=None, repr=False, compare=False)
    spec: bvp.TourSpec | None = field(default=None, repr=False, compare=False)
    settings: bvp.Settings | None = field(default=None, repr=False, compare=False)
    stage_profiles: tuple = field(default=(), repr=False, compare=False)
    """With ``convert_tour(stage_profiles=True)``: the thrust magnitude sampled at the end of every completed
    stage, dicts of :func:`thrust_profile` with ``attempt`` (the number of flybys dropped before it)."""

    @property
    def flybys(self) -> int:
        return self.K - 1


class _Progress:
    """Counts over all stages, the optional step callback and the optional per-stage thrust profiles."""

    def __init__(self, on_step, history, profiles=None):
        self.on_step = on_step
        self.history = history
        self.integration_s = 0.0
        self.profiles = profiles  # a list to append thrust profiles to, or None
        self.attempt = 0

    def append(self, step):
        """Called by the solvers for every step as it is taken (the solvers' ``history``)."""
        self.history.append(step)
        if self.on_step is not None:
            self.on_step(step)

    def absorb(self, problem=None):
        if problem is not None:
            self.integration_s += problem.time_integration
            problem.time_integration = 0.0


def _run_stage(name, problem, z, p0, p1, progress, tol, **kw):
    """One continuation stage p0 -> p1, its final Newton on a tighter integration (rtol 1e-12: the noise floor
    of a 10-year multipoint problem), and two rescues before it is called failed: a stage that got at least
    RETRY_FROM of the way is continued from where it stopped with steps a hundred times smaller, and a path
    that arrived but whose polish stalled is polished again with more iterations."""
    t0 = time.perf_counter()
    polish = bvp.MultipointProblem(problem.spec, replace(problem.settings, rtol=POLISH_RTOL, atol=POLISH_RTOL * 0.1))
    res = continuation(problem, z, p0, p1, homotopy=False, tol=tol, stage=name, history=progress, polish=polish, **kw)
    counts = [res.n_steps, res.nfev, res.njev]
    hist = list(res.history)
    frac = (float(res.param) - p0) / (p1 - p0) if p1 != p0 else 1.0
    if not res.success and res.status == POLISH_FAILED:
        pol = newton(polish, res.x, p1, tol=tol, max_iter=40, stage=name + "/polish", history=progress)
        hist += pol.history
        counts[1] += pol.nfev
        counts[2] += pol.njev
        if pol.success:
            res = ContinuationResult(pol.x, True, 0, "converged (second polish)", p1, res.n_steps, res.nfev + pol.nfev,
                                     res.njev + pol.njev, tuple(hist))
        else:
            best = pol.x if pol.residual_max <= res_max(polish, res.x, p1) else res.x
            f = polish.residual(best, p1)
            if polish.last_status == 0 and np.all(np.abs(f) <= polish.layout.row_tolerances()):
                res = ContinuationResult(best, True, 0, f"converged to the solution file's tolerances (max |f| = "
                                         f"{float(np.max(np.abs(f))):.3g})", p1, res.n_steps, res.nfev + pol.nfev,
                                         res.njev + pol.njev, tuple(hist))
    elif not res.success and frac >= RETRY_FROM:
        kw2 = {**kw, "dstep0": 0.02, "dstep_min": kw.get("dstep_min", 1e-4) / 100.0}
        again = continuation(problem, res.x, float(res.param), p1, homotopy=False, tol=tol, stage=name + "/retry",
                             history=progress, polish=polish, **kw2)
        hist += again.history
        counts = [counts[0] + again.n_steps, counts[1] + again.nfev, counts[2] + again.njev]
        if again.success or float(again.param) > float(res.param):
            res = again
    if res.success and progress.profiles is not None:
        progress.profiles.append({**thrust_profile(problem, res.x, p1, name), "attempt": progress.attempt})
    progress.absorb(problem)
    progress.absorb(polish)
    out = StageOutcome(name, problem.settings.param, p0, p1, float(res.param), bool(res.success), int(counts[0]),
                       sum(1 for s in hist if s.iteration > 0), int(counts[1]), int(counts[2]), res.message,
                       time.perf_counter() - t0)
    return res, out


def thrust_profile(problem: bvp.MultipointProblem, z, param: float, stage: str = "", n_per_arc=PROFILE_POINTS_PER_ARC) -> dict:
    """The thrust magnitude along the trajectory of ``z`` with the continuation parameter at ``param``:
    {"stage", "param", "tau" (its value), "law", "gamma" (None for the quadratic law), "s", "t_mjd" [],
    "thrust_n" []}, ``n_per_arc`` samples per arc (each arc's last sample is the next one's first)."""
    st = problem.settings.with_param(param)
    saved = problem.settings
    problem.settings = st
    try:
        ts, tn = [], []
        for j in range(len(problem.layout.nodes)):
            ta, _ = problem.node_time(z, j)
            tb, _ = problem.arc_end_time(z, j)
            t = np.linspace(float(ta), float(tb), n_per_arc)
            y = _arc_rows(problem, z, j, t)
            ts.append(problem.spec.t_ref_mjd + t * D.TU_DAYS)
            tn.append(np.linalg.norm(D.thrust_newtons(y, st.law, st.beta, st.s), axis=1))
    finally:
        problem.settings = saved
    law = {D.LAW_ARCTAN: "arctan", D.LAW_LOGCOS: "logcos"}.get(st.law, "quadratic")
    return {"stage": stage, "param": st.param, "tau": float(param), "law": law,
            "gamma": 1.0 / st.beta if law != "quadratic" and st.beta else None, "s": float(st.s),
            "t_mjd": [float(x) for x in np.concatenate(ts)], "thrust_n": [float(x) for x in np.concatenate(tn)]}


def res_max(problem, z, param):
    f = problem.residual(z, param)
    return float(np.max(np.abs(f))) if problem.last_status == 0 and np.all(np.isfinite(f)) else math.inf


def leg_demand(problem: bvp.MultipointProblem, z, n_per_arc=40):
    """Largest chi = |p_v| m / m0 on each leg (K,) at the point z: where the thrust law is pushed hardest."""
    L = problem.layout
    st = problem.settings
    K = problem.spec.K
    out = np.zeros(K)
    for j, (kind, k, frac, e) in enumerate(L.nodes):
        y = _arc_samples(problem, z, j, n_per_arc)
        chi = np.linalg.norm(y[:, 10:13], axis=1) * y[:, 6]
        out[k - 1] = max(out[k - 1], float(np.max(chi)))
    return out


def _arc_samples(problem, z, j, n):
    ta, _ = problem.node_time(z, j)
    tb, _ = problem.arc_end_time(z, j)
    return _arc_rows(problem, z, j, np.linspace(float(ta), float(tb), n))


def _arc_rows(problem, z, j, ts):
    st = problem.settings
    cst = problem._settings_cols(st, 1, -1)
    u = z[problem.layout.u_slices[j]]
    Y0 = problem.start_state(j, u[None, :].astype(complex), np.array([ts[0]], dtype=complex), cst)[0]
    out = np.zeros((len(ts), D.NY))
    status = D.sample(Y0, np.asarray(ts, dtype=float), st.law, complex(st.beta), complex(st.s), st.rtol, st.atol,
                      st.max_steps, out)
    if status:
        raise RuntimeError(f"arc {j} did not integrate (status {status})")
    return out


def _final_state(problem, z):
    L = problem.layout
    j = len(L.nodes) - 1
    ta, _ = problem.node_time(z, j)
    tb, _ = problem.arc_end_time(z, j)
    return _arc_rows(problem, z, j, np.array([float(ta), float(tb)]))[-1]


def _with_free_vinf(spec, z):
    """z of ``spec`` with the launch v_inf appended to the launch node's unknowns (the free-v_inf layout)."""
    L = bvp.Layout(spec)
    k = L.u_slices[0].stop
    return np.concatenate([z[:k], spec.vinf, z[k:]])


def _retime_local(tour: Tour, i: int, table, ev0):
    """Re-time the two events next to a dropped flyby (i: the index, in ``tour.events``, of the event after it)
    for least total impulsive dv, the other epochs fixed (Nelder-Mead on at most two epochs; each evaluation is
    the whole tour's, ~50 ms). Returns the evaluation of the better tour."""
    from scipy.optimize import minimize

    evs = list(tour.events)
    idx = [k for k in (i - 1, i) if 0 <= k < len(evs)]
    epochs = [tour.launch_mjd] + [e.mjd for e in evs]
    limit = tour.launch_mjd + C.GTOC4_MAX_DURATION_DAYS - 1e-3

    def build(x):
        new = list(evs)
        for k, dx in zip(idx, x):
            new[k] = Event(evs[k].body, evs[k].mjd + float(dx), evs[k].kind)
        return Tour(tour.launch_mjd, tuple(new), tour.launch_vinf_kms)

    def cost(x):
        ep = list(epochs)
        for k, dx in zip(idx, x):
            ep[k + 1] = epochs[k + 1] + float(dx)
        if np.any(np.diff(ep) < 5.0) or ep[-1] > limit:
            return 1e3
        ev = evaluate_tour(build(x), table=table)
        return ev.total_dv_kms if ev.status == 0 and math.isfinite(ev.total_dv_kms) else 1e3

    res = minimize(cost, np.zeros(len(idx)), method="Nelder-Mead",
                   options={"initial_simplex": None if not idx else np.vstack([np.zeros(len(idx)), 10.0 * np.eye(len(idx))]),
                            "xatol": 0.1, "fatol": 1e-4, "maxfev": 80})
    if idx and res.fun < ev0.total_dv_kms:
        ev = evaluate_tour(build(res.x), table=table)
        if ev.status == 0:
            return ev
    return ev0


def _drop_candidates(tour: Tour, leg: int):
    """Flyby events (indices into tour.events) at the ends of leg ``leg`` (1-based)."""
    cand = []
    for e in (leg - 1, leg):  # event indices 1..K in the problem's numbering
        if 1 <= e <= len(tour.events) - 1:
            cand.append(e - 1)
    return cand


def _without(tour: Tour, i: int) -> Tour:
    events = tuple(ev for k, ev in enumerate(tour.events) if k != i)
    return Tour(tour.launch_mjd, events, None)


def convert_tour(tour: Tour, *, law="arctan", s_final=S_FINAL, s_fuel=S_FUEL, max_drops=8, max_arc_days=MAX_ARC_DAYS, tol=1e-9,
                 free_launch_direction=True, on_step=None, table=None, max_steps=200, stage_profiles=False) -> Conversion:
    """Convert ``tour`` to a bounded-thrust trajectory (module docstring). Never raises on a tour that cannot
    be flown: the result says how far it got.

    law: "arctan" (T = Tmax gamma arctan(chi^s/gamma), gamma -> 2/pi, then s -> ``s_final``) or "logcos"
    (the optimal law of the log-cos functional: acceleration Tmax/m0 gamma arctan(rho/gamma), gamma -> 2/pi;
    no s stage; T <= Tmax m/m0, so it keeps more margin than needed once propellant is spent).
    s_fuel: after s_final, a ``fuel`` stage continues s further (None: none); the law approaches the
    bang-bang control of least propellant, and a fuel stage that fails keeps the solution at s_final.
    stage_profiles: keep the thrust magnitude sampled at the end of every completed stage
    (``Conversion.stage_profiles``; a few integrations per stage)."""
    if law not in ("arctan", "logcos"):
        raise ValueError(f"law: expected 'arctan' or 'logcos', got {law!r}")
    bounded = D.LAW_ARCTAN if law == "arctan" else D.LAW_LOGCOS
    if law == "logcos":
        s_final, s_fuel = 1.0, None
    t_start = time.perf_counter()
    table = table or Bd.gtoc4_with_earth()
    history: list[Step] = []
    profiles: list[dict] | None = [] if stage_profiles else None
    progress = _Progress(on_step, history, profiles)
    stages: list[StageOutcome] = []
    dropped: list[Drop] = []
    K_before = len(tour.events)
    current = tour

    def finish(success, status, message, problem=None, z=None, spec=None, imp_mass=math.nan):
        nfev = sum(s.nfev for s in stages)
        njev = sum(s.njev for s in stages)
        nit = sum(s.nit for s in stages)
        events, launch_mjd, vinf, mass, tmax = (), current.launch_mjd, (math.nan,) * 3, math.nan, math.nan
        if problem is not None and z is not None:
            events, launch_mjd, vinf = _events_at(problem, z, current)
            mass = float(_final_state(problem, z)[6] * D.M0_KG)
            tmax = max_thrust(problem, z)
        return Conversion(success, status, message, current, K_before, len(current.events), events, launch_mjd, vinf, mass,
                          imp_mass, tuple(dropped), tuple(stages), tuple(history), nit, nfev, njev,
                          time.perf_counter() - t_start, progress.integration_s, tmax, z, spec,
                          problem.settings if problem is not None else None, tuple(profiles or ()))

    while True:
        spec, z, ev = tour_spec(current, max_arc_days=max_arc_days, table=table)
        imp_mass = ev.final_mass_kg
        prob = bvp.MultipointProblem(spec, bvp.Settings(law=D.LAW_QUADRATIC, eps=0.0, param="eps"))
        t0 = time.perf_counter()
        res = newton(prob, z, 0.0, tol=tol, stage="relax", history=progress)
        progress.absorb(prob)
        stages.append(StageOutcome("relax", "eps", 0.0, 0.0, 0.0, res.success, 0, res.nit, res.nfev, res.njev, res.message,
                                   time.perf_counter() - t0))
        if not res.success:
            return finish(False, 2, f"the impulsive tour does not solve the relaxed problem: {res.message}", imp_mass=imp_mass)
        z = res.x
        res, out = _run_stage("eps", prob, z, 0.0, 1.0, progress, tol, max_steps=max_steps)
        stages.append(out)
        if not res.success:
            return finish(False, 3, f"the energy-optimal problem did not converge: {res.message}", prob, z, spec, imp_mass)
        z = res.x
        eta = 0.0
        pv0 = z[prob.layout.u_slices[0]][3:6]
        if free_launch_direction and float(pv0 @ spec.vinf) <= 0.0:
            # the primer opposes the launch v_inf: the |v_inf| bound is not active; free the launch velocity
            # (3 more unknowns, p_v(t_s) -> 0) and keep it if it stays within the bound
            spec_f = replace(spec, free_vinf=True)
            z_f = _with_free_vinf(spec, z)
            prob_f = bvp.MultipointProblem(spec_f, bvp.Settings(law=D.LAW_QUADRATIC, eps=1.0, eta=0.0, param="eta"))
            res, out = _run_stage("vinf", prob_f, z_f, 0.0, 1.0, progress, tol, max_steps=max_steps)
            w = res.x[prob_f.layout.u_slices[0]][6:9] if res.success else None
            if res.success and float(np.linalg.norm(w)) <= spec.vinf_max:
                spec, z, eta = spec_f, res.x, 1.0
            elif res.success:
                if profiles:
                    profiles.pop()  # the stage's solution is not kept
                out = replace(out, success=False, message=f"the free launch |v_inf| {np.linalg.norm(w) * D.VU_KMS:.4f} km/s "
                                                          f"exceeds the bound: the tour's v_inf is kept")
            stages.append(out)
        elif free_launch_direction:
            prob = bvp.MultipointProblem(spec, bvp.Settings(law=D.LAW_QUADRATIC, eps=1.0, eta=0.0, param="eta"))
            res, out = _run_stage("eta", prob, z, 0.0, 1.0, progress, tol, max_steps=max_steps)
            stages.append(out)
            if res.success:  # else keep the tour's launch direction
                z, eta = res.x, 1.0
        prob = bvp.MultipointProblem(spec, bvp.Settings(law=bounded, eps=1.0, eta=eta, beta=0.0, s=1.0, param="beta"))
        res, out = _run_stage("gamma", prob, z, 0.0, BETA_BOUNDED, progress, tol, max_steps=max_steps, dstep0=0.2, dstep_min=GAMMA_DSTEP_MIN)
        stages.append(out)
        if res.success:
            z = res.x
            prob.settings = prob.settings.with_param(BETA_BOUNDED)
            prob, z, message = _sharpen(spec, prob, z, eta, s_final, s_fuel, progress, tol, max_steps, stages)
            mass = float(_final_state(prob, z)[6] * D.M0_KG)
            if mass >= C.GTOC4_MDRY_KG:
                return finish(True, 0, message, prob, z, spec, imp_mass)
            # flown, but below the dry mass: the most strained flyby costs the most propellant
            why = f"the final mass {mass:.3f} kg is below {C.GTOC4_MDRY_KG:g} kg"
            status, probr, zr = 6, prob, z
        else:
            # a strained flyby: find the saturated leg at the last point reached and drop a flyby next to it
            reached = float(res.param)
            why = f"the gamma continuation stopped at gamma = {1 / max(reached, 1e-300):.4g}"
            status, zr = 4, res.x
            probr = bvp.MultipointProblem(spec, bvp.Settings(law=bounded, eps=1.0, eta=eta, beta=reached, s=1.0, param="beta"))
        choice, demand = _choose_drop(current, probr, zr, table)
        if choice is None or len(dropped) >= max_drops:
            left = "no flyby left to drop" if choice is None else f"{max_drops} flybys dropped already"
            return finish(False, status, f"{why} and {left}", probr, zr, spec, imp_mass)
        leg, (i, opt) = choice
        if len(opt.tour.events) <= RETIME_MAX_EVENTS:
            opt = optimize_epochs(opt.tour).evaluation
        else:
            opt = _retime_local(opt.tour, i, table, opt)
        names = (Bd.EARTH,) + current.bodies
        ev_drop = current.events[i]
        dropped.append(Drop(ev_drop.body, ev_drop.mjd,
                            f"{why}: leg {leg} ({names[leg - 1]} -> {names[leg]}) saturated (largest chi "
                            f"{demand[leg - 1]:.3g}); dropping {ev_drop.body} costs the impulsive tour least (total dv "
                            f"{opt.total_dv_kms:.4f} km/s)"))
        current = opt.tour
        progress.attempt = len(dropped)


def _sharpen(spec, prob, z, eta, s_final, s_fuel, progress, tol, max_steps, stages):
    """The s and fuel stages from the bounded law at s = 1; a stage that fails is tried again to half its
    target, and from there to the target again (SHARPEN_TRIES attempts in all). Returns (problem at the last s
    reached, z, message)."""
    message = "converged"
    s_now = 1.0
    for name, s_to in (("s", s_final), ("fuel", s_fuel)):
        if s_to is None or s_to <= s_now:
            continue
        target, tag = s_to, name
        for _ in range(SHARPEN_TRIES):
            prob_s = bvp.MultipointProblem(spec, bvp.Settings(law=D.LAW_ARCTAN, eps=1.0, eta=eta, beta=BETA_BOUNDED, s=s_now,
                                                              param="s"))
            res, out = _run_stage(tag, prob_s, z, s_now, target, progress, tol, max_steps=max_steps)
            stages.append(out)
            if res.success:
                z, s_now, prob = res.x, target, prob_s
                prob.settings = prob.settings.with_param(target)
                if s_now >= s_to:
                    break
                target, tag = s_to, name  # from the halfway point, the whole way again
            else:
                target, tag = 0.5 * (s_now + target), name + "/half"
        if s_now < s_to:  # keep the last law reached
            message = f"converged at s = {s_now:g} (the {name} stage to s = {s_to:g} did not converge)"
            break
    return prob, z, message


def _choose_drop(current, probr, zr, table):
    """(leg, (event index, evaluation of the reduced tour)) of the flyby to drop, and the legs' demand: of the
    flybys at the ends of the most saturated leg (then the next), the one whose removal costs least."""
    try:
        demand = leg_demand(probr, zr)
    except RuntimeError:
        demand = np.zeros(probr.spec.K)
    for leg in np.argsort(-demand)[:2] + 1:
        best = None
        for i in _drop_candidates(current, int(leg)):
            ev_c = evaluate_tour(_without(current, i), table=table)
            if ev_c.status == 0 and (best is None or ev_c.total_dv_kms < best[1].total_dv_kms):
                best = (i, ev_c)
        if best is not None:
            return (int(leg), best), demand
    return None, demand


def _events_at(problem, z, tour: Tour):
    L = problem.layout
    spec = problem.spec
    events = []
    for e in range(1, spec.K + 1):
        t = float(L.event_time(z, e, problem.t0))
        ev = tour.events[e - 1]
        events.append(Event(ev.body, spec.t_ref_mjd + t * D.TU_DAYS, ev.kind))
    y0 = _arc_rows(problem, z, 0, np.array([float(problem.t0[0]), float(problem.t0[0])]))[0]
    _, vE = problem.table.state_at(problem.idx[:1], np.array([spec.t_ref_mjd + problem.t0[0] * D.TU_DAYS]))
    vinf = y0[3:6] * D.VU_KMS - vE[0]
    return tuple(events), spec.t_ref_mjd + float(problem.t0[0]) * D.TU_DAYS, tuple(map(float, vinf))


def max_thrust(problem, z, n_per_arc=60):
    st = problem.settings
    worst = 0.0
    for j in range(len(problem.layout.nodes)):
        y = _arc_samples(problem, z, j, n_per_arc)
        worst = max(worst, float(np.max(np.linalg.norm(D.thrust_newtons(y, st.law, st.beta, st.s), axis=1))))
    return worst


def solution_rows(conv: Conversion, row_days=ROW_DAYS) -> np.ndarray:
    """The trajectory as rows (mjd, r km, v km/s, m kg, T N): every arc sampled at most ``row_days`` apart,
    a row at launch and at every event epoch (the arcs start and end there)."""
    if conv.z is None:
        raise ValueError("the conversion has no trajectory")
    problem = bvp.MultipointProblem(conv.spec, conv.settings)
    z = conv.z
    st = problem.settings
    parts = []
    n_nodes = len(problem.layout.nodes)
    for j in range(n_nodes):
        ta, _ = problem.node_time(z, j)
        tb, _ = problem.arc_end_time(z, j)
        ta, tb = float(ta), float(tb)
        n = max(1, int(math.ceil((tb - ta) * D.TU_DAYS / row_days - 1e-9)))
        ts = ta + (tb - ta) * np.arange(n + 1) / n
        ts, y = _refined_rows(problem, z, j, ts, st)
        if j + 1 < n_nodes:
            ts, y = ts[:-1], y[:-1]  # the next arc starts here
        T = D.thrust_newtons(y, st.law, st.beta, st.s)
        rows = np.column_stack([conv.spec.t_ref_mjd + ts * D.TU_DAYS, y[:, 0:3] * D.DU_KM, y[:, 3:6] * D.VU_KMS,
                                y[:, 6] * D.M0_KG, T])
        parts.append(rows)
    return np.vstack(parts)


def _refined_rows(problem, z, j, ts, st, levels=ROW_REFINE_LEVELS):
    """Rows of arc j at the epochs ts, with a midpoint added wherever the thrust there departs from the
    straight line between its neighbours by more than THRUST_INTERP_TOL_N (the file's thrust is linear between
    rows), halving such intervals up to ``levels`` times."""
    y = _arc_rows(problem, z, j, ts)
    for _ in range(levels):
        mids = 0.5 * (ts[:-1] + ts[1:])
        both = np.empty(2 * len(ts) - 1)
        both[0::2] = ts
        both[1::2] = mids
        yb = _arc_rows(problem, z, j, both)
        T = D.thrust_newtons(yb, st.law, st.beta, st.s)
        dev = np.linalg.norm(T[1::2] - 0.5 * (T[0:-1:2] + T[2::2]), axis=1)
        keep = dev > THRUST_INTERP_TOL_N
        if not keep.any():
            break
        sel = np.ones(len(both), dtype=bool)
        sel[1::2] = keep
        ts, y = both[sel], yb[sel]
    return ts, y


def solution_summary(conv: Conversion) -> dict:
    """The ``kust.solution/1`` summary of a conversion (without the validation, added by the writer's caller)."""
    return {
        "format": "kust.solution/1",
        "problem": "gtoc4",
        "K": conv.K,
        "flybys": conv.K - 1,
        "final_mass_kg": conv.final_mass_kg,
        "launch": {"mjd": conv.launch_mjd, "vinf_kms": list(conv.vinf_kms)},
        "events": [{"body": e.body, "mjd": e.mjd, "kind": e.kind} for e in conv.events],
        "dropped": [{"body": d.body, "mjd": d.mjd, "reason": d.reason} for d in conv.dropped],
        "conversion": {
            "K_before": conv.K_before,
            "impulsive_final_mass_kg": conv.impulsive_mass_kg,
            "max_thrust_N": conv.max_thrust_n,
            "law": {"kind": {D.LAW_ARCTAN: "arctan", D.LAW_LOGCOS: "logcos"}.get(conv.settings.law, "quadratic") if conv.settings else None,
                    "gamma": 1.0 / conv.settings.beta if conv.settings and conv.settings.beta else None,
                    "s": conv.settings.s if conv.settings else None},
            "stages": [s.__dict__ for s in conv.stages],
            "newton_iterations": conv.nit,
            "residual_evaluations": conv.nfev,
            "jacobian_evaluations": conv.njev,
            "wall_s": conv.wall_s,
            "integration_s": conv.integration_s,
        },
    }
