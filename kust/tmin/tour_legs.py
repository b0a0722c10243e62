"""The minimum-thrust test of a complete tour, leg by leg (`kust tmin tour`).

Boundary velocities. A kust.tour/1 tour fixes the bodies and epochs; its impulsive evaluation
(``kust.tour.evaluate``) fixes one Lambert arc per leg, arriving at body i with v_arr(i-1) and leaving it
with v_dep(i), so the impulse there is dv(i) = v_dep(i) - v_arr(i-1). The low-thrust spacecraft passes
body i with a velocity w(i) of our choosing; here

    w(i) = v_arr(i-1) + share dv(i)          (flyby bodies i = 1 .. n-1)
    w(0) = v_Earth + v_inf, |v_inf| capped at 4 km/s (the tour's launch v_inf, or the evaluation's)
    w(n) = v_body(n)                          (the final rendezvous)

and leg i (body i -> body i+1) is the fixed-epoch minimum-thrust problem from (r(i), w(i)) to
(r(i+1), w(i+1)) (``flyby_leg``). share = 0 (the default) charges each flyby impulse entirely to the leg
after it; share = 1 to the leg before it; share = 0.5 splits it in halves. A launch excess over 4 km/s is
always flown on the first leg, the rendezvous impulse on the last.

What it guarantees. Consecutive legs meet with the same position and velocity, so the legs solved put
together are one continuous trajectory that launches with |v_inf| <= 4 km/s, passes every body at its
epoch and ends in the rendezvous, flying leg i at the constant thrust T_min(i). Hence, in the two-body
model of the problem statement: if every leg converged and the largest T_min (at the mass the spacecraft
has when flying the earlier legs at their own T_min, "chained") is at most 0.135 N and the final mass is
at least the dry mass, the tour is flyable. This holds whatever local optimum each solve found (each is a
trajectory). The test is sufficient, not necessary: the true problem lets each pass velocity w(i) free,
and the real minimum over them can be far lower (a leg above 0.135 N here does not make the tour
infeasible). The necessary side is the bush's capacity check (``kust.tour.capacity``), where every
impulse may be spread over both legs beside it. T_min scales exactly with the starting mass (the
acceleration T/m along the leg is unchanged when T and m are scaled together), so each leg is solved at
the reference mass m0 independently (a task of its own, ``leg_task``) and the chained figures follow.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import bodies as B
from .. import constants as C
from ..errors import InputError
from ..lambert import izzo2015
from .flyby_leg import STATUS_TEXT, solve_flyby_leg

TASK_KIND = "kust.tmin.tour_leg/1"


def _vec3(params, key):
    a = np.asarray(params.get(key), dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"leg task: field {key!r}: expected 3 finite numbers, got {params.get(key)!r}")
    return a


def _lambert(r0, r1, tof_s, revs, branch):
    """End velocities of the Lambert arc of ``revs`` revolutions on ``branch`` ("single", "left", "right")."""
    lam = izzo2015(r0[None, :], r1[None, :], np.array([tof_s]), C.MU_SUN, max_revs=max(revs, 0), prograde=True)
    col = 0 if revs == 0 else (2 * revs - 1 if branch == "left" else 2 * revs)
    if not bool(np.asarray(lam.ok)[0, col]):
        return None
    return np.asarray(lam.v1, dtype=float)[0, col], np.asarray(lam.v2, dtype=float)[0, col]


def leg_task(params: dict) -> dict:
    """One leg's minimum-thrust test from plain inputs to a plain result (JSON-compatible both ways).

    params: ``r0``, ``v0``, ``rf``, ``vf`` (km, km/s; the boundary states), ``mjd0``, ``mjdf``, ``arcs``: a
    list of reference Lambert arcs {``revs``, ``branch``, ``v_dep``, ``v_arr``} to start from (each solved,
    the least T_min kept), and optional ``m0_kg``, ``c_kms``, ``tmax_n``; other keys (``index``, ``bodies``)
    are copied to the result. Returns {``tmin_n``, ``status`` (0 converged, 1 OM stage failed, 2 Tmin stage
    failed, 3 ballistic), ``message``, ``revs``, ``branch``, ``final_mass_kg``, ``om_lower_n``,
    ``om_upper_n``, ``thrust_n`` with ``thrust_final_mass_kg`` and ``thrust_source`` (the thrust the leg is
    shown to fly with: T_min, or when only the OM stage converged the OM upper bound, "om", its maximum
    acceleration sampled at ``flyby_leg.N_SAMPLES`` points), ``m0_kg``, ``seconds``, ``newton_iterations`` (all tries), ``tries`` (one entry per arc)}."""
    t0 = time.perf_counter()
    r0, v0, rf, vf = (_vec3(params, k) for k in ("r0", "v0", "rf", "vf"))
    mjd0, mjdf = float(params["mjd0"]), float(params["mjdf"])
    if not (math.isfinite(mjd0) and math.isfinite(mjdf) and mjdf > mjd0):
        raise InputError(f"leg task: fields 'mjd0', 'mjdf': expected finite mjd0 < mjdf, got {mjd0} and {mjdf}")
    m0 = float(params.get("m0_kg", C.GTOC4_M0_KG))
    c = float(params.get("c_kms", C.GTOC4_C_KMS))
    arcs = params.get("arcs") or []
    if not arcs:
        raise InputError("leg task: field 'arcs': expected at least one reference arc")
    tries = []
    best = None
    for arc in arcs:
        res = solve_flyby_leg(r0, v0, rf, vf, (mjdf - mjd0) * C.DAY, _vec3(arc, "v_dep"), _vec3(arc, "v_arr"), int(arc["revs"]), m0, c)
        tries.append({"revs": res.revs, "branch": arc.get("branch", ""), "status": res.status, "message": res.message,
                      "tmin_n": res.tmin_n if res.success else None, "seconds": res.seconds, "newton_iterations": res.newton_iterations,
                      "path_steps": res.path_steps, "result": res})
        if res.success and (best is None or res.tmin_n < best[0].tmin_n):
            best = (res, arc)
    out = {k: params[k] for k in ("index", "bodies", "mjd0", "mjdf") if k in params}
    if best is None:
        first = tries[0]
        res = first.pop("result")
        b = res.bounds
        out.update({"tmin_n": None, "status": first["status"], "message": "; ".join(t["message"] for t in tries), "revs": first["revs"],
                    "branch": first["branch"], "final_mass_kg": None,
                    "om_lower_n": b.lower_n if b else None, "om_upper_n": b.upper_n if b else None,
                    "thrust_n": b.upper_n if b else None, "thrust_final_mass_kg": b.upper_final_mass_kg if b else None,
                    "thrust_source": "om" if b else None})
    else:
        res, arc = best
        b = res.bounds
        out.update({"tmin_n": res.tmin_n, "status": res.status, "message": res.message, "revs": res.revs, "branch": arc.get("branch", ""),
                    "final_mass_kg": res.final_mass_kg, "om_lower_n": b.lower_n if b else None, "om_upper_n": b.upper_n if b else None,
                    "thrust_n": res.tmin_n, "thrust_final_mass_kg": res.final_mass_kg, "thrust_source": "tmin"})
    for t in tries:
        t.pop("result", None)
    out.update({"m0_kg": m0, "seconds": time.perf_counter() - t0, "tries": tries,
                "newton_iterations": sum(t["newton_iterations"] for t in tries)})
    return out


def _evaluated(tour, max_revs, table):
    """The impulsive evaluation of ``tour``; a tour it cannot evaluate is bad input (one line naming the field)."""
    from ..tour.evaluate import evaluate_tour

    ev = evaluate_tour(tour, max_revs=max_revs, table=table)
    src = tour.source or "tour"
    for k, e in enumerate(tour.events):
        if e.body not in table or e.body == B.EARTH:
            raise InputError(f"{src}: field 'events[{k}].body': expected a GTOC4 asteroid, got {e.body!r}")
    epochs = tour.epochs
    for k in range(len(tour.events)):
        if not epochs[k + 1] > epochs[k]:
            raise InputError(f"{src}: field 'events[{k}].mjd': expected an epoch after {epochs[k]}, got {epochs[k + 1]}")
    if ev.status != 0:
        raise InputError(f"{src}: field 'events': no Lambert arc sequence up to {max_revs} revolutions ({ev.message})")
    return ev


def tour_leg_params(tour, share=0.0, m0=None, isp=None, tmax=None, max_revs=2, all_arcs=False, table=None) -> list:
    """The ``leg_task`` inputs of every leg of ``tour`` (a ``kust.tour.model.Tour``), in order (module docstring).

    share: the fraction of each flyby impulse flown on the leg before the body (0: all on the leg after).
    all_arcs: start every leg also from its other Lambert arcs up to ``max_revs`` revolutions (both
    branches), keeping the least T_min; otherwise only from the arc of the impulsive evaluation."""
    if not (isinstance(share, (int, float)) and 0.0 <= share <= 1.0):
        raise InputError(f"share: expected a fraction in [0, 1], got {share!r}")
    m0 = C.GTOC4_M0_KG if m0 is None else float(m0)
    isp = C.GTOC4_ISP_S if isp is None else float(isp)
    tmax = C.GTOC4_TMAX_N if tmax is None else float(tmax)
    if not (m0 > 0 and isp > 0 and tmax > 0):
        raise InputError(f"m0, isp, tmax: expected positive numbers, got {m0}, {isp}, {tmax}")
    table = table or B.gtoc4_with_earth()
    ev = _evaluated(tour, max_revs, table)
    names = [B.EARTH] + list(tour.bodies)
    epochs = np.array(tour.epochs, dtype=float)
    r, v = table.state_at(table.index(names), epochs)
    n = len(tour.events)
    arcs = [e.arc for e in ev.events]
    v_arr = [np.array(a.v_arr_kms) for a in arcs]
    v_dep = [np.array(a.v_dep_kms) for a in arcs]
    vinf = np.array(ev.launch_vinf_kms, dtype=float)
    vn = float(np.linalg.norm(vinf))
    w = [v[0] + vinf * min(1.0, C.GTOC4_VINF_MAX_KMS / vn) if vn > 0 else v[0].copy()]
    for i in range(1, n):
        w.append(v_arr[i - 1] + share * (v_dep[i] - v_arr[i - 1]))
    w.append(v[n].copy())
    out = []
    for i in range(n):
        tof = (epochs[i + 1] - epochs[i]) * C.DAY
        a = arcs[i]
        if a.branch == "propagated":  # the given launch v_inf: start from the Lambert arc, which meets the body exactly
            ref = _lambert(r[i], r[i + 1], tof, 0, "single")
            refs = [{"revs": 0, "branch": "single", "v_dep": ref[0].tolist(), "v_arr": ref[1].tolist()}] if ref else []
        else:
            refs = [{"revs": a.revs, "branch": a.branch, "v_dep": list(a.v_dep_kms), "v_arr": list(a.v_arr_kms)}]
        if all_arcs or not refs:
            for nrev in range(0, max_revs + 1):
                for br in (("single",) if nrev == 0 else ("left", "right")):
                    if any(x["revs"] == nrev and x["branch"] == br for x in refs):
                        continue
                    ref = _lambert(r[i], r[i + 1], tof, nrev, br)
                    if ref is not None:
                        refs.append({"revs": nrev, "branch": br, "v_dep": ref[0].tolist(), "v_arr": ref[1].tolist()})
        out.append({"kind": TASK_KIND, "index": i, "bodies": [names[i], names[i + 1]], "mjd0": float(epochs[i]), "mjdf": float(epochs[i + 1]),
                    "r0": r[i].tolist(), "v0": w[i].tolist(), "rf": r[i + 1].tolist(), "vf": w[i + 1].tolist(),
                    "impulse_kms": float(np.linalg.norm(w[i] - np.array(refs[0]["v_dep"]))) if refs else None,
                    "arcs": refs, "m0_kg": m0, "c_kms": isp * C.G0 / 1000.0, "tmax_n": tmax})
    return out


@dataclass(frozen=True)
class TourTmin:
    """Per-leg results (``leg_task`` dicts, with ``tmin_chained_n`` and ``mass0_kg`` added) and the verdict.

    max_tmin_n: the largest chained T_min over the legs (nan if some leg did not converge); feasible: every
    leg has a thrust it is shown to fly with (T_min, or the OM bound where only OM converged), the largest
    chained one (``extra["max_thrust_shown_N"]``) <= tmax_n, and the final chained mass >= the dry mass
    (then the tour is flyable: module docstring); share: the impulse split used."""

    source: str
    share: float
    tmax_n: float
    legs: tuple
    max_tmin_n: float
    max_tmin_ref_n: float
    final_mass_kg: float
    converged: bool
    feasible: bool
    seconds: float
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        def clean(x):
            if isinstance(x, float) and not math.isfinite(x):
                return None
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            if isinstance(x, (list, tuple)):
                return [clean(v) for v in x]
            return x

        worst = max((lg for lg in self.legs if lg["tmin_chained_n"] is not None), key=lambda lg: lg["tmin_chained_n"], default=None)
        return clean({"tour": self.source, "share": self.share, "tmax_N": self.tmax_n, "converged": self.converged,
                      "feasible": self.feasible, "max_tmin_N": self.max_tmin_n, "max_tmin_ref_N": self.max_tmin_ref_n,
                      "worst_leg": worst["index"] if worst else None, "final_mass_kg": self.final_mass_kg,
                      "max_thrust_shown_N": self.extra.get("max_thrust_shown_N"),
                      "below_dry_mass_from_leg": next((lg["index"] for lg in self.legs if lg["mass0_kg"] < C.GTOC4_MDRY_KG), None),
                      "legs_above": [lg["index"] for lg in self.legs if lg["tmin_chained_n"] is not None and lg["tmin_chained_n"] > self.tmax_n],
                      "seconds": self.seconds, "legs": [{k: v for k, v in lg.items() if k not in ("r0", "v0", "rf", "vf", "arcs")} for lg in self.legs]})


def chain_masses(results, m0_kg) -> list:
    """Add ``mass0_kg``, ``tmin_chained_n`` and ``thrust_chained_n`` to ``leg_task`` results (in leg
    order): each leg flown at its own ``thrust_n`` (T_min, or the OM bound) from the mass the earlier legs left (T_min and the mass used scale with the starting
    mass). After a leg without a result the mass is carried on unchanged (an upper bound, so later
    chained figures stay sufficient). Returns new dicts."""
    m = float(m0_kg)
    out = []
    for res in results:
        d = dict(res)
        d["mass0_kg"] = m
        k = m / float(res["m0_kg"])
        d["tmin_chained_n"] = res["tmin_n"] * k if res["tmin_n"] is not None else None
        if res.get("thrust_n") is not None:
            d["thrust_chained_n"] = res["thrust_n"] * k
            m = res["thrust_final_mass_kg"] * k
        else:
            d["thrust_chained_n"] = None
        out.append(d)
    return out


def tour_leg_tmin(tour, share=0.0, legs=None, m0=None, isp=None, tmax=None, max_revs=2, all_arcs=False, table=None,
                  run=None) -> TourTmin:
    """The minimum-thrust test of every leg of ``tour`` (module docstring). legs: indices to solve (None:
    all; the chained masses then assume the legs not solved take no propellant, which keeps the chained
    figures sufficient). run: maps a list of ``leg_task`` inputs to their results (default: in this
    process, in order), so the legs can go to workers."""
    t0 = time.perf_counter()
    params = tour_leg_params(tour, share, m0, isp, tmax, max_revs, all_arcs, table)
    if legs is not None:
        bad = [i for i in legs if not (isinstance(i, int) and 0 <= i < len(params))]
        if bad:
            raise InputError(f"legs: expected indices in 0..{len(params) - 1}, got {bad}")
        params = [params[i] for i in sorted(set(legs))]
    results = list(run(params)) if run is not None else [leg_task(p) for p in params]
    return summarise_legs(tour.source, share, params, results, legs is None, time.perf_counter() - t0)


def summarise_legs(source, share, params, results, complete, seconds) -> TourTmin:
    """The ``TourTmin`` of ``leg_task`` results (in leg order) for their inputs ``params``: chained masses
    and the verdict (a verdict of feasibility needs ``complete``, every leg of the tour solved)."""
    m0v = params[0]["m0_kg"] if params else C.GTOC4_M0_KG
    tmaxv = params[0]["tmax_n"] if params else C.GTOC4_TMAX_N
    chained = chain_masses(results, m0v)
    conv = all(r["tmin_n"] is not None for r in chained)
    mx = max((r["tmin_chained_n"] for r in chained), default=0.0) if conv else math.nan
    mx_ref = max((r["tmin_n"] for r in chained), default=0.0) if conv else math.nan
    shown = all(r["thrust_chained_n"] is not None for r in chained)
    mx_shown = max((r["thrust_chained_n"] for r in chained), default=0.0) if shown else math.nan
    last = chained[-1] if chained else None
    mf = last["thrust_final_mass_kg"] * last["mass0_kg"] / last["m0_kg"] if shown and last else math.nan
    feasible = bool(shown and complete and mx_shown <= tmaxv and mf >= C.GTOC4_MDRY_KG)
    return TourTmin(source, float(share), tmaxv, tuple(chained), mx, mx_ref, mf, conv, feasible, seconds,
                    {"max_thrust_shown_N": mx_shown})
