"""The thrust capacity check: does every impulse of an impulsive tour fit what the engine can deliver
on the legs beside it? (``docs/bush.md``, "The capacity check".)

Model. A GTOC4 engine of thrust T (0.135 N) and exhaust velocity c = Isp g0 that thrusts a fraction
``duty`` of a leg of tau days, starting from mass m, delivers at most

    cap(tau, m) = c ln(m / (m - (T / c) duty tau))        (rocket equation at constant thrust)

The impulse at a flyby body is flown on the two legs beside it (before and after the flyby); the launch
excess max(0, |v_inf| - 4 km/s) only on the first leg (after launch); the rendezvous impulse only on the
last leg (before the arrival). A chain of impulses fits when the impulses can be shared out this way with
no leg loaded beyond its capacity. On a chain this is decided exactly by a greedy pass: each impulse
takes what the leg before it has left, the rest goes onto the leg after it (an impulse can use no later
leg, so leaving capacity behind never helps). The mass of a leg is the impulsive mass after the impulses
at and before its first body — at most the mass the low-thrust spacecraft has there, so the capacity is
not underestimated on that account.

What it guarantees: a branch that fails cannot be flown by an engine of T that distributes each impulse
over its neighbouring legs (thrusting at most ``duty`` of the time); it is a necessary condition of the
impulsive-to-low-thrust conversion used by the project, not a sufficient one (a leg's own geometry can
need more). ``required_thrust`` gives the least T for which a chain passes (bisection; the check is
monotone in T).

Everything is vectorised over rows of equal length. Units: km/s, days, kg, N.
"""

from __future__ import annotations

import numpy as np

from .. import constants as C

C_KMS = C.GTOC4_C_KMS


def leg_capacity(tau_days, mass_kg, thrust_n, duty):
    """cap(tau, m) in km/s (arrays broadcast); infinite when the propellant would run out first."""
    mdot = thrust_n / (C_KMS * 1000.0)  # kg/s
    burnt = mdot * duty * np.asarray(tau_days, dtype=float) * C.DAY
    m = np.asarray(mass_kg, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = C_KMS * np.log(m / (m - burnt))
    return np.where(burnt < m, cap, np.inf)


def chain_excess(first_dv, dvs, legs_days, mass0_kg, thrust_n, duty, rem0=None, last_dv=None):
    """Greedy share-out of a chain of impulses over its legs (see the module docstring).

    first_dv (n,): the impulse at the chain's first body (the launch excess when the chain starts at
    Earth); dvs (n, L-1): impulses at the inner bodies; legs_days (n, L) the legs' durations; mass0_kg
    (n,): the mass before ``first_dv``; rem0 (n,): what the leg ending at the first body has left for
    ``first_dv`` (0 at launch); last_dv (n,) or None: a rendezvous impulse that must fit on the last leg.
    Returns ``(excess, rem)``: the total dv (km/s) that found no room (0: the chain fits) and what the
    last leg has left after its share (before ``last_dv``)."""
    first_dv = np.asarray(first_dv, dtype=float)
    n = first_dv.shape[0]
    dvs = np.asarray(dvs, dtype=float).reshape(n, -1)
    legs = np.asarray(legs_days, dtype=float).reshape(n, -1)
    L = legs.shape[1]
    rem = np.zeros(n) if rem0 is None else np.asarray(rem0, dtype=float).copy()
    spent = np.zeros(n)
    excess = np.zeros(n)
    m0 = np.asarray(mass0_kg, dtype=float)
    for j in range(L):
        d = first_dv if j == 0 else dvs[:, j - 1]
        spent = spent + d
        use = np.minimum(rem, d)
        rest = d - use
        cap = leg_capacity(legs[:, j], m0 * np.exp(-spent / C_KMS), thrust_n, duty)
        rem = cap - rest
        excess += np.maximum(0.0, -rem)
        rem = np.maximum(rem, 0.0)
    if last_dv is not None:
        last = np.asarray(last_dv, dtype=float)
        excess += np.maximum(0.0, last - rem)
        rem = np.maximum(rem - last, 0.0)
    return excess, rem


def branch_arrays(branches):
    """(launch excess (n,), impulses (n, k-1), legs (n, k)) of branches with the same number of bodies."""
    vinf = np.array([b.vinf_kms for b in branches], dtype=float).reshape(-1, 3)
    first = np.maximum(0.0, np.linalg.norm(vinf, axis=1) - C.GTOC4_VINF_MAX_KMS)
    k = len(branches[0].bodies) if branches else 1
    dvs = np.array([b.dv_kms for b in branches], dtype=float).reshape(len(branches), k - 1)
    legs = np.diff(np.array([b.epochs for b in branches], dtype=float).reshape(len(branches), k + 1), axis=1)
    return first, dvs, legs


def branch_excess(branches, thrust_n, duty, rendezvous_dv=None):
    """:func:`chain_excess` of whole branches (from launch; ``rendezvous_dv`` (n,) at the last body for
    complete tours). Branches of different lengths are grouped by length."""
    out = np.zeros(len(branches))
    by_len: dict = {}
    for i, b in enumerate(branches):
        by_len.setdefault(len(b.bodies), []).append(i)
    for rows in by_len.values():
        first, dvs, legs = branch_arrays([branches[i] for i in rows])
        last = None if rendezvous_dv is None else np.asarray(rendezvous_dv, dtype=float)[rows]
        ex, _ = chain_excess(first, dvs, legs, np.full(len(rows), C.GTOC4_M0_KG), thrust_n, duty, None, last)
        out[rows] = ex
    return out


def required_thrust(branch, duty, rendezvous_dv=None, lo=1e-4, hi=10.0, iters=50) -> float:
    """The least thrust (N) for which ``branch`` (a complete tour when ``rendezvous_dv`` is given) passes
    the check at this duty: bisection on T (the check is monotone in it)."""
    rv = None if rendezvous_dv is None else np.array([rendezvous_dv])
    if branch_excess([branch], hi, duty, rv)[0] > 1e-12:
        return float("inf")
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if branch_excess([branch], mid, duty, rv)[0] > 1e-12:
            lo = mid
        else:
            hi = mid
    return hi
