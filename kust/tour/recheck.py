"""Checks of bush results that re-solve what a worker reported, so a result is not taken on its word.

- :func:`impulse_problems`: the last legs of every branch solved again (Lambert arcs, all revolution
  counts the expansion may use): the reported arrival velocity must be one of the arcs of its leg, and the
  reported impulse at the leg's first body (the launch excess for the first leg) must be what that arc
  needs. A child with made-up impulses, or arrival velocities no arc gives, fails.
- :func:`rendezvous_problems`: a complete tour's rendezvous impulse must be finite, >= 0 and the one its
  last arc needs to match the body's velocity.
- :func:`sample_indices`: a deterministic sample of a task's inputs (from the task id) whose output is
  computed again in full and compared: the stage kinds are pure and per-input, so the sample's output must
  be exactly what the result holds for it (nothing withheld, nothing invented).

Tolerances are far above the arithmetic's noise (1e-9 km/s against 1e-6) and far below anything that
changes a decision.
"""

from __future__ import annotations

import hashlib

import numpy as np

from .. import bodies as B
from .. import constants as C
from ..lambert import izzo2015

TOL_KMS = 1e-6
MAX_REVS = 3
"""Revolution counts tried when matching an arc (the expansion and the final stage use at most 2)."""


def sample_indices(task_id: str, n: int, k: int) -> list[int]:
    """``k`` distinct indices in ``range(n)`` chosen from the task id (the same on every machine)."""
    if n <= k:
        return list(range(n))
    out: list[int] = []
    i = 0
    while len(out) < k:
        h = int.from_bytes(hashlib.sha256(f"{task_id}/{i}".encode()).digest()[:8], "big") % n
        if h not in out:
            out.append(h)
        i += 1
    return sorted(out)


def _label(b) -> str:
    return "child " + "-".join(b.bodies[-3:])


def impulse_problems(branches, n_legs: int, table: B.BodySet | None = None, limit: int = 5) -> list[str]:
    """Problems of the last ``n_legs`` legs of each branch (see the module docstring)."""
    branches = list(branches)
    if not branches:
        return []
    table = table or B.gtoc4_with_earth()
    rows = [(bi, j) for bi, b in enumerate(branches) for j in range(max(0, len(b.bodies) - n_legs), len(b.bodies))]
    names1 = [B.EARTH if j == 0 else branches[bi].bodies[j - 1] for bi, j in rows]
    names2 = [branches[bi].bodies[j] for bi, j in rows]
    t1 = np.array([branches[bi].epochs[j] for bi, j in rows])
    t2 = np.array([branches[bi].epochs[j + 1] for bi, j in rows])
    r1, vb1 = table.state_at(table.index(names1), t1)
    r2, _ = table.state_at(table.index(names2), t2)
    tof = np.maximum(t2 - t1, 1e-9) * C.DAY
    lam = izzo2015(r1, r2, tof, C.MU_SUN, max_revs=MAX_REVS, prograde=True)
    ok = np.asarray(lam.ok, dtype=bool)
    v1 = np.asarray(lam.v1, dtype=float)
    v2 = np.asarray(lam.v2, dtype=float)
    problems = []
    for n, (bi, j) in enumerate(rows):
        b = branches[bi]
        arr = np.asarray(b.v_arr_kms[j])
        err = np.where(ok[n], np.linalg.norm(v2[n] - arr, axis=1), np.inf)
        col = int(np.argmin(err))
        if not err[col] <= TOL_KMS * max(1.0, float(np.linalg.norm(arr))):
            problems.append(f"{_label(b)}: the velocity arriving at {b.bodies[j]} is not that of any arc of its leg "
                            f"(nearest off by {err[col]:.3g} km/s)")
            continue
        if j == 0:
            off = float(np.linalg.norm(v1[n, col] - vb1[n] - np.asarray(b.vinf_kms)))
            if off > TOL_KMS * 10:
                problems.append(f"{_label(b)}: the launch v_inf is not that of its first arc (off by {off:.3g} km/s)")
            continue
        need = float(np.linalg.norm(v1[n, col] - np.asarray(b.v_arr_kms[j - 1])))
        if not abs(need - b.dv_kms[j - 1]) <= TOL_KMS * max(1.0, need):
            problems.append(f"{_label(b)}: the impulse at {b.bodies[j - 1]} is reported {b.dv_kms[j - 1]:.6g} km/s, "
                            f"its arcs need {need:.6g} km/s")
    if len(problems) > limit:
        problems = problems[:limit] + [f"... and {len(problems) - limit} more"]
    return problems


def rendezvous_problems(tours, table: B.BodySet | None = None) -> list[str]:
    """Problems of each complete tour's rendezvous impulse (see the module docstring)."""
    tours = list(tours)
    if not tours:
        return []
    table = table or B.gtoc4_with_earth()
    _, vb = table.state_at(table.index([t.branch.bodies[-1] for t in tours]), np.array([t.branch.epochs[-1] for t in tours]))
    problems = []
    for t, v in zip(tours, vb):
        d = t.rendezvous_dv_kms
        need = float(np.linalg.norm(v - np.asarray(t.branch.v_arr_kms[-1])))
        if not (np.isfinite(d) and d >= 0 and abs(d - need) <= TOL_KMS * max(1.0, need)):
            problems.append(f"tour {'-'.join(t.branch.bodies[-3:])}: rendezvous impulse {d!r} km/s, "
                            f"its last arc needs {need:.6g} km/s")
    return problems
