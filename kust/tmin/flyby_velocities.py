"""The leg test of a tour with free flyby velocities (`kust tmin tour --free-flyby`).

``tour_legs`` fixes the velocity w(i) with which the spacecraft passes each flyby body from the tour's
impulsive evaluation, so every flyby impulse is flown on one leg (or split by a fixed share). A flyby
fixes only the position and the epoch: w(i) is free, and so is the launch v_inf within |v_inf| <= 4 km/s.
Here w(1) .. w(n-1) (and the launch v_inf) are chosen to make the largest per-leg minimum thrust small;
the legs are then solved exactly as in ``tour_legs`` at those velocities. Consecutive legs still meet in
position and velocity, so the verdict stays sufficient: every leg <= Tmax (chained masses) and a final
mass >= the dry mass show the tour flyable, whatever velocities the optimisation chose.

Surrogate. About its Lambert arc (r_i, v_dep) -> (r_{i+1}, v_arr) of duration tau the leg is linearised
(two-body state-transition matrices Phi, ``kust.kepler``): the engine must produce the terminal deviation

    d = (0, w(i+1) - v_arr) - Phi(tau, 0) (0, w(i) - v_dep),

and the least control energy doing so is d^T G^-1 d with the controllability Gramian
G = int_0^tau Phi(tau, t) B B^T Phi(tau, t)^T dt, B = (0, I) (the minimum-energy control of a linear
system; Kalman's result, as used for low-thrust rendezvous by e.g. Clohessy-Wiltshire-type guidance).
The thrust proxy P_i = m0 sqrt(d^T G^-1 d / tau) is the rms acceleration of that energy-optimal leg at
the reference mass; it is the norm of an affine function of (w(i), w(i+1)), so the minimax problem

    min over w of max_i k_i P_i(w(i), w(i+1)),   |v_inf| <= 4 km/s,

is convex (a second-order cone program): solved here in epigraph form by SLSQP (each constraint touches
only the velocities at the two ends of its leg, so the Jacobian is banded), started from the weighted
least-squares solution. The weights k_i calibrate the proxy to the exact T_min: after each exact pass
k_i = T_min,i / P_i at the velocities just solved (for a flat-space leg cancelling a velocity error
T_min / P = 1 / (2 (sqrt 2 - 1)) = 1.21), and the minimax is solved again, at most ``passes`` times. Every
exact pass is a valid test of its own; the best one (all legs shown, then the smallest largest thrust)
is kept, and the fixed-velocity test itself is a candidate, so the result is never worse than it.

The default objective is the verdict's: the thrust at the mass each leg starts with (chained), the masses
those of the proxies (fixed-point solves). When a pass's minimax is below ``CAP_MARGIN`` under Tmax the
velocities are then chosen for the least propellant (sum of tau_i k_i P_i) with every chained proxy under
that cap, since the final mass must stay above the dry mass too; when no pass is feasible a last solve
minimises the squared excess over the cap (``_Surrogate.exceedance``), as many legs under it as can be.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from .. import bodies as B
from .. import constants as C
from ..errors import InputError
from ..kepler import propagate, propagate_stm
from .tour_legs import TourTmin, leg_task, summarise_legs, tour_leg_params

SAMPLES_PER_REV = 96
"""Quadrature points of the Gramian per revolution of the arc (Simpson's rule; at least 65 per leg)."""
SLSQP_MAXITER = 300
PASSES = 3
"""Surrogate solves after the first (each followed by an exact pass), by default."""
MASS_ITER = 4
"""Most minimax solves per pass while the mass ratios of the chained objective settle (to ``MASS_TOL``)."""
MASS_TOL = 2e-3
TIE_BREAK = 1e-2
"""Weight of the mean squared proxy added to the largest one: among velocities with (nearly) the same
largest proxy, those lowering the other legs too (less propellant, margin) are preferred."""
SMOOTH_N = 1e-4
"""Smoothing of the proxy norms in the propellant objective (N)."""
CAP_MARGIN = 0.03
"""The propellant step caps each chained proxy this fraction below Tmax (the calibration is not exact)."""
PROXY_FLOOR_N = 1e-6
"""Below this proxy (N) a leg is practically ballistic and its calibration weight is left as it was."""


@dataclass(frozen=True)
class LinearLeg:
    """The linearised leg: its thrust proxy (N, at m0) is |A0 w0 + Af wf + c| for end velocities w0, wf (km/s)."""

    A0: np.ndarray
    Af: np.ndarray
    c: np.ndarray
    tau_s: float

    def proxy_n(self, w0, wf) -> float:
        return float(np.linalg.norm(self.A0 @ np.asarray(w0, float) + self.Af @ np.asarray(wf, float) + self.c))


def linear_leg(r0, r1, tof_s, v_dep, v_arr, revs=0, m0=C.GTOC4_M0_KG, mu=C.MU_SUN) -> LinearLeg:
    """The surrogate of one leg about its Lambert arc (module docstring), km, km/s, s, kg."""
    r0, v_dep, v_arr = (np.asarray(x, dtype=float) for x in (r0, v_dep, v_arr))
    tau = float(tof_s)
    n = max(65, SAMPLES_PER_REV * (int(revs) + 1) + 1)
    n += 1 - n % 2
    t = np.linspace(0.0, tau, n)
    rk, vk = propagate(np.repeat(r0[None, :], n, axis=0), np.repeat(v_dep[None, :], n, axis=0), t, mu)
    _, _, phi = propagate_stm(rk, vk, tau - t, mu)
    if not np.all(np.isfinite(phi)):
        raise InputError("leg surrogate: the Lambert arc could not be propagated")
    w = np.full(n, 2.0)
    w[1:-1:2] = 4.0
    w[0] = w[-1] = 1.0
    w *= (t[1] - t[0]) / 3.0
    Pb = phi[:, :, 3:]  # Phi(tau, t) B
    scale = np.concatenate([np.full(3, tau**-1.5), np.full(3, tau**-0.5)])
    Gs = np.einsum("k,kij,klj->il", w, Pb, Pb) * np.outer(scale, scale)
    L = np.linalg.cholesky(0.5 * (Gs + Gs.T))
    M = np.linalg.solve(L, np.diag(scale)) * (m0 * 1000.0 / math.sqrt(tau))
    P = phi[0][:, 3:]  # Phi(tau, 0) acting on the start velocity
    E = np.vstack([np.zeros((3, 3)), np.eye(3)])
    return LinearLeg(-M @ P, M @ E, M @ (P @ v_dep - E @ v_arr), tau)


@dataclass(frozen=True)
class FreeFlybyResult:
    """fixed: the test at the tour's own velocities (``tour_legs``; None when not asked for); best: the
    test at the chosen velocities (its legs carry ``v0``/``vf``); velocities: w(0) .. w(n) (km/s) of best;
    launch_vinf_kms: w(0) - v_Earth; free: indices of the bodies whose velocity was free (0 = launch);
    passes: one dict per surrogate solve and exact pass; seconds: the whole run."""

    fixed: TourTmin | None
    best: TourTmin
    velocities: tuple
    launch_vinf_kms: tuple
    free: tuple
    passes: tuple
    seconds: float
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        out = self.best.to_dict()
        keep = ("index", "bodies", "mjd0", "mjdf", "v0", "vf", "proxy_n", "weight")
        for lg, d in zip(self.best.legs, out["legs"]):
            d.update({k: lg[k] for k in keep if k in lg})
        out.update({"free_flyby": True, "free_bodies": list(self.free), "launch_vinf_kms": list(self.launch_vinf_kms),
                    "launch_vinf_norm_kms": float(np.linalg.norm(self.launch_vinf_kms)),
                    "velocities_kms": [list(map(float, w)) for w in self.velocities], "passes": list(self.passes),
                    "seconds": self.seconds})
        if self.fixed is not None:
            fd = self.fixed.to_dict()
            out["fixed"] = {k: fd[k] for k in ("share", "max_tmin_N", "max_tmin_ref_N", "worst_leg", "legs_above", "final_mass_kg",
                                               "feasible", "converged", "max_thrust_shown_N", "seconds")}
            out["fixed"]["legs"] = [{"index": lg["index"], "tmin_n": lg["tmin_n"], "tmin_chained_n": lg["tmin_chained_n"]}
                                    for lg in fd["legs"]]
        return out


class _Surrogate:
    """The proxies of the solved legs as affine maps of the free velocities x (3 entries a slot, offsets
    from the starting velocities): proxy_i = |Gs[i] x + hs[i]| (N at m0), and the launch cap.

    models[i]: ``LinearLeg``; idx0/idxf: the slot of each leg's start/end velocity or -1; fixed0/fixedf:
    the starting velocities at its ends; launch_slot: the slot of the launch v_inf (or -1), whose start is
    vinf0."""

    def __init__(self, models, idx0, idxf, fixed0, fixedf, nx, launch_slot, vinf0):
        self.m, self.nx, self.launch_slot, self.vinf0 = len(models), nx, launch_slot, vinf0
        self.Gs = np.zeros((self.m, 6, nx))
        self.hs = np.zeros((self.m, 6))
        for i, lm in enumerate(models):
            self.hs[i] = lm.A0 @ fixed0[i] + lm.Af @ fixedf[i] + lm.c
            if idx0[i] >= 0:
                self.Gs[i, :, 3 * idx0[i]:3 * idx0[i] + 3] += lm.A0
            if idxf[i] >= 0:
                self.Gs[i, :, 3 * idxf[i]:3 * idxf[i] + 3] += lm.Af

    def ys(self, x):
        return np.einsum("ijk,k->ij", self.Gs, x) + self.hs

    def proxies(self, x):
        return np.linalg.norm(self.ys(x), axis=1)

    def _launch(self, nz):
        if self.launch_slot < 0:
            return []
        s = slice(3 * self.launch_slot, 3 * self.launch_slot + 3)

        def fun(z):
            return np.array([1.0 - float(np.sum((z[s] + self.vinf0) ** 2)) / C.GTOC4_VINF_MAX_KMS**2])

        def jac(z):
            J = np.zeros((1, nz))
            J[0, s] = -2.0 * (z[s] + self.vinf0) / C.GTOC4_VINF_MAX_KMS**2
            return J

        return [{"type": "ineq", "fun": fun, "jac": jac}]

    def _cap_launch(self, x):
        """A hair outside the launch cap after the solve's tolerance: back onto it."""
        if self.launch_slot >= 0:
            s = slice(3 * self.launch_slot, 3 * self.launch_slot + 3)
            vn = float(np.linalg.norm(x[s] + self.vinf0))
            if vn > C.GTOC4_VINF_MAX_KMS:
                x[s] = (x[s] + self.vinf0) * (C.GTOC4_VINF_MAX_KMS / vn) - self.vinf0
        return x

    def minimax(self, weights, x0, maxiter):
        """min over x of max_i (weights_i proxy_i)^2, plus ``TIE_BREAK`` times the mean; epigraph form.
        Returns (x, SLSQP iterations, message)."""
        Gs, hs, nx, m = self.Gs * weights[:, None, None], self.hs * weights[:, None], self.nx, self.m

        def ys(x):
            return np.einsum("ijk,k->ij", Gs, x) + hs

        cons = [{"type": "ineq", "fun": lambda z: z[-1] - np.sum(ys(z[:-1]) ** 2, axis=1),
                 "jac": lambda z: np.hstack([-2.0 * np.einsum("ij,ijk->ik", ys(z[:-1]), Gs), np.ones((m, 1))])}]
        cons += self._launch(nx + 1)
        y = ys(x0)
        z0 = np.append(x0, float(np.max(np.sum(y * y, axis=1))) * 1.0001 + 1e-12)
        eps = TIE_BREAK / m

        def obj(z):
            return z[-1] + eps * float(np.sum(ys(z[:-1]) ** 2))

        def grad(z):
            g = np.zeros(nx + 1)
            g[:-1] = 2.0 * eps * np.einsum("ij,ijk->k", ys(z[:-1]), Gs)
            g[-1] = 1.0
            return g

        res = minimize(obj, z0, jac=grad, constraints=cons, method="SLSQP", options={"maxiter": maxiter, "ftol": 1e-12})
        z = res.x if np.all(np.isfinite(res.x)) else z0
        return self._cap_launch(z[:-1]), int(res.nit), str(res.message)

    def exceedance(self, weights, taus, ratios, cap_n, x0, maxiter):
        """min over x of sum_i (max(0, weights_i ratios_i proxy_i - cap_n) / cap_n)^2 plus ``TIE_BREAK``
        times the propellant term of ``propellant``: as many legs as can be under the cap, the others as
        little above it as the coupling allows. Returns (x, SLSQP iterations, message)."""
        Gs, hs = self.Gs * weights[:, None, None], self.hs * weights[:, None]
        c = TIE_BREAK * taus / float(np.sum(taus))

        def parts(x):
            y = np.einsum("ijk,k->ij", Gs, x) + hs
            nrm = np.sqrt(np.sum(y * y, axis=1) + SMOOTH_N**2)
            return y, nrm, np.maximum(0.0, ratios * nrm - cap_n) / cap_n

        def obj(x):
            _, nrm, e = parts(x)
            return float(np.sum(e * e) + np.sum(c * nrm) / cap_n)

        def grad(x):
            y, nrm, e = parts(x)
            coef = (2.0 * e * ratios / cap_n + c / cap_n) / nrm
            return np.einsum("i,ij,ijk->k", coef, y, Gs)

        res = minimize(obj, x0, jac=grad, constraints=self._launch(self.nx), method="SLSQP",
                       options={"maxiter": maxiter, "ftol": 1e-14})
        x = res.x if np.all(np.isfinite(res.x)) else x0
        return self._cap_launch(x), int(res.nit), str(res.message)

    def propellant(self, weights, taus, ratios, cap_n, x0, maxiter):
        """min over x of sum_i tau_i weights_i proxy_i (the propellant of flying every leg at constant
        thrust, to first order) subject to weights_i ratios_i proxy_i <= cap_n (the chained thrust cap)
        and the launch cap; the norms smoothed by ``SMOOTH_N``. Returns (x, SLSQP iterations, message)."""
        Gs, hs = self.Gs * weights[:, None, None], self.hs * weights[:, None]
        c = taus / float(np.sum(taus))
        q = (ratios / cap_n) ** 2

        def ys(x):
            return np.einsum("ijk,k->ij", Gs, x) + hs

        def obj(x):
            return float(np.sum(c * np.sqrt(np.sum(ys(x) ** 2, axis=1) + SMOOTH_N**2)))

        def grad(x):
            y = ys(x)
            return np.einsum("i,ij,ijk->k", c / np.sqrt(np.sum(y * y, axis=1) + SMOOTH_N**2), y, Gs)

        cons = [{"type": "ineq", "fun": lambda x: 1.0 - q * np.sum(ys(x) ** 2, axis=1),
                 "jac": lambda x: -2.0 * q[:, None] * np.einsum("ij,ijk->ik", ys(x), Gs)}]
        cons += self._launch(self.nx)
        res = minimize(obj, x0, jac=grad, constraints=cons, method="SLSQP", options={"maxiter": maxiter, "ftol": 1e-12})
        x = res.x if np.all(np.isfinite(res.x)) else x0
        return self._cap_launch(x), int(res.nit), str(res.message)


def _least_squares_start(models, idx0, idxf, fixed0, fixedf, nx, weights):
    """The weighted least-squares velocities (sum of squared proxies): a starting point for the minimax."""
    A = np.zeros((6 * len(models), nx))
    b = np.zeros(6 * len(models))
    for i, lm in enumerate(models):
        r = slice(6 * i, 6 * i + 6)
        b[r] = -weights[i] * (lm.A0 @ fixed0[i] + lm.Af @ fixedf[i] + lm.c)
        if idx0[i] >= 0:
            A[r, 3 * idx0[i]:3 * idx0[i] + 3] += weights[i] * lm.A0
        if idxf[i] >= 0:
            A[r, 3 * idxf[i]:3 * idxf[i] + 3] += weights[i] * lm.Af
    return np.linalg.lstsq(A, b, rcond=None)[0] if nx else np.zeros(0)


def _score(t: TourTmin, objective):
    """Order of the exact passes: every leg shown flown first; then, for the chained objective, the
    worse of (largest chained thrust / Tmax) and (dry mass / final mass), below 1 when feasible; for the
    reference one the largest thrust at the reference mass."""
    key = "thrust_chained_n" if objective == "chained" else "thrust_n"
    thr = [lg[key] for lg in t.legs]
    if any(x is None for x in thr):
        return (1, sum(x is None for x in thr), math.inf)
    if objective == "chained":
        mf = t.final_mass_kg if t.final_mass_kg > 0 else 1e-9
        return (0, 0, max(max(thr, default=0.0) / t.tmax_n, C.GTOC4_MDRY_KG / mf))
    return (0, 0, max(thr, default=0.0))


def optimise_flyby_velocities(tour, share=0.0, legs=None, free_launch=True, passes=PASSES, fixed=True, objective="chained", m0=None,
                              isp=None, tmax=None, max_revs=2, all_arcs=False, table=None, run=None,
                              maxiter=SLSQP_MAXITER, fewest_above=True) -> FreeFlybyResult:
    """The leg test of ``tour`` with free flyby velocities (module docstring).

    share: the impulse split of the starting (fixed-velocity) test; legs: indices to solve (None: all).
    Only the velocities of bodies between two solved legs are freed (and the launch v_inf when leg 0 is
    solved and ``free_launch``); the others keep the fixed test's, so the solved legs still join the rest
    of that trajectory. passes: surrogate solves after the first (calibrated by the exact pass before);
    fixed: also solve the legs at the fixed velocities (the comparison, and a candidate). run: as in
    ``tour_legs.tour_leg_tmin``. maxiter bounds each SLSQP solve. objective: "chained" (the default) minimises
    the largest thrust at the mass each leg starts with (the verdict's figure; the masses of the proxies
    found by at most ``MASS_ITER`` fixed-point solves, then those of the last exact pass), "reference" the
    largest thrust at the initial mass. fewest_above: when the best pass is not feasible, one more
    surrogate solve (``_Surrogate.exceedance``) and exact pass that puts as many legs as it can under Tmax
    (its legs in ``passes``, the pass itself kept if it scores better)."""
    t_start = time.perf_counter()
    if objective not in ("chained", "reference"):
        raise InputError(f"objective: expected 'chained' or 'reference', got {objective!r}")
    if not (isinstance(passes, int) and 0 <= passes <= 20):
        raise InputError(f"passes: expected an integer in [0, 20], got {passes!r}")
    table = table or B.gtoc4_with_earth()
    params = tour_leg_params(tour, share, m0, isp, tmax, max_revs, all_arcs, table)
    n = len(params)
    sel = list(range(n)) if legs is None else sorted(set(legs))
    bad = [i for i in sel if not (isinstance(i, int) and 0 <= i < n)]
    if bad:
        raise InputError(f"legs: expected indices in 0..{n - 1}, got {bad}")
    m0v = params[0]["m0_kg"]
    runner = run if run is not None else (lambda ps: [leg_task(p) for p in ps])

    w_start = [np.array(params[0]["v0"])] + [np.array(p["vf"]) for p in params]
    chosen = set(sel)
    free = [k for k in range(1, n) if k - 1 in chosen and k in chosen]
    launch = bool(free_launch and 0 in chosen)
    v_earth = table.state_at(table.index([B.EARTH]), np.array([float(params[0]["mjd0"])]))[1][0]
    vinf0 = w_start[0] - v_earth
    slot = {k: j for j, k in enumerate(free)}
    if launch:
        slot[0] = len(free)
    nx = 3 * len(slot)
    models = []
    for i in sel:
        p = params[i]
        arc = p["arcs"][0]
        models.append(linear_leg(p["r0"], p["rf"], (p["mjdf"] - p["mjd0"]) * C.DAY, arc["v_dep"], arc["v_arr"], arc["revs"], m0v))
    idx0 = [slot.get(i, -1) for i in sel]
    idxf = [slot.get(i + 1, -1) for i in sel]
    f0 = [w_start[i] for i in sel]
    ff = [w_start[i + 1] for i in sel]

    def velocities(x):
        w = [v.copy() for v in w_start]
        for k, j in slot.items():
            w[k] = w_start[k] + x[3 * j:3 * j + 3]
        return w

    def exact(w, weights):
        ps = []
        for i in sel:
            p = dict(params[i])
            p["v0"], p["vf"] = w[i].tolist(), w[i + 1].tolist()
            ps.append(p)
        t0 = time.perf_counter()
        res = list(runner(ps))
        for j, (r, p) in enumerate(zip(res, ps)):
            r.update({"v0": p["v0"], "vf": p["vf"], "proxy_n": models[j].proxy_n(w[p["index"]], w[p["index"] + 1]), "weight": weights[j]})
        return summarise_legs(tour.source, share, ps, res, legs is None, time.perf_counter() - t0)

    history = []
    candidates = []
    fixed_res = None
    weights = np.ones(len(sel))
    if fixed:
        fixed_res = exact(w_start, weights)
        candidates.append((fixed_res, w_start))
        history.append({"pass": "fixed", "max_proxy_n": max((lm.proxy_n(a, b) for lm, a, b in zip(models, f0, ff)), default=0.0),
                        "max_tmin_ref_n": fixed_res.max_tmin_ref_n, "seconds": fixed_res.seconds})
    taus = np.array([lm.tau_s for lm in models])
    c_kms = float(params[0]["c_kms"])

    def mass_ratios(est_n):
        """m_i / m0 at the start of each solved leg, each flown at constant thrust est_n (N at m0) for its duration."""
        burn = np.clip(1.0 - est_n * taus / (m0v * c_kms * 1000.0), C.GTOC4_MDRY_KG / m0v, 1.0)
        return np.maximum(np.concatenate([[1.0], np.cumprod(burn)[:-1]]), C.GTOC4_MDRY_KG / m0v)

    sur = _Surrogate(models, idx0, idxf, f0, ff, nx, slot.get(0, -1), vinf0)
    cap = float(params[0]["tmax_n"]) * (1.0 - CAP_MARGIN)
    chained = objective == "chained"

    def settle(solve, x, ratios):
        """Solve with the mass ratios, update them from the proxies found, at most MASS_ITER times."""
        nit, msg = 0, ""
        for _ in range(MASS_ITER if chained else 1):
            x, it, msg = solve(x, ratios)
            nit += it
            if not chained:
                break
            new = mass_ratios(weights * sur.proxies(x))
            done = float(np.max(np.abs(new - ratios))) < MASS_TOL
            ratios = new
            if done:
                break
        return x, ratios, nit, msg

    x = _least_squares_start(models, idx0, idxf, f0, ff, nx, weights)
    ratios = np.ones(len(sel))
    for k in range(passes + 1):
        t0 = time.perf_counter()
        x, ratios, nit, msg = settle(lambda x, r: sur.minimax(weights * r, x, maxiter), x, ratios)
        stage = "minimax"
        if chained and float(np.max(weights * sur.proxies(x) * ratios)) <= cap:
            xp, rp, n2, m2 = settle(lambda x, r: sur.propellant(weights, taus, r, cap, x, maxiter), x, ratios)
            nit += n2
            if float(np.max(weights * sur.proxies(xp) * rp)) <= cap * (1.0 + MASS_TOL) and np.all(np.isfinite(xp)):
                x, ratios, msg, stage = xp, rp, m2, "propellant"
        proxies = sur.proxies(x)
        w = velocities(x)
        t_sur = time.perf_counter() - t0
        cur = exact(w, weights.copy())
        candidates.append((cur, w))
        history.append({"pass": k, "stage": stage, "slsqp_iterations": nit, "slsqp_message": msg,
                        "max_weighted_proxy_n": float(np.max(weights * proxies)),
                        "max_chained_proxy_n": float(np.max(weights * proxies * ratios)),
                        "final_mass_proxy_kg": float(m0v * ratios[-1] * (1.0 - weights[-1] * proxies[-1] * taus[-1] / (m0v * c_kms * 1000.0))),
                        "max_tmin_ref_n": cur.max_tmin_ref_n, "max_thrust_shown_n": max((lg["thrust_n"] or math.inf for lg in cur.legs), default=0.0),
                        "max_thrust_chained_n": max((lg["thrust_chained_n"] or math.inf for lg in cur.legs), default=0.0),
                        "final_mass_kg": cur.final_mass_kg, "surrogate_seconds": t_sur, "seconds": cur.seconds})
        if k == passes:
            break
        for j, lg in enumerate(cur.legs):
            if lg["thrust_n"] is not None and proxies[j] > PROXY_FLOOR_N:
                weights[j] = lg["thrust_n"] / proxies[j]
        if chained:
            ratios = np.array([lg["mass0_kg"] / m0v for lg in cur.legs])
    best, w_best = min(candidates, key=lambda c: _score(c[0], objective))
    fewest = None
    if chained and fewest_above and not best.feasible and passes > 0:
        t0 = time.perf_counter()
        xe, ratios, nit, msg = settle(lambda x, r: sur.exceedance(weights, taus, r, cap, x, maxiter), x, ratios)
        we = velocities(xe)
        t_sur = time.perf_counter() - t0
        fewest = exact(we, weights.copy())
        history.append({"pass": "fewest_above", "stage": "exceedance", "slsqp_iterations": nit, "slsqp_message": msg,
                        "max_chained_proxy_n": float(np.max(weights * sur.proxies(xe) * ratios)),
                        "max_thrust_chained_n": max((lg["thrust_chained_n"] or math.inf for lg in fewest.legs), default=0.0),
                        "legs_above": [lg["index"] for lg in fewest.legs if lg["thrust_chained_n"] is None or lg["thrust_chained_n"] > fewest.tmax_n],
                        "final_mass_kg": fewest.final_mass_kg, "surrogate_seconds": t_sur, "seconds": fewest.seconds})
        if _score(fewest, objective) < _score(best, objective):
            best, w_best = fewest, we
    return FreeFlybyResult(fixed_res, best, tuple(tuple(float(a) for a in v) for v in w_best),
                           tuple(float(a) for a in (w_best[0] - v_earth)), tuple(sorted(slot)), tuple(history),
                           time.perf_counter() - t_start)
