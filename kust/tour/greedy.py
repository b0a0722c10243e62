"""A greedy impulsive tour builder: the simplest baseline, and how the shipped example tour was made.

Launch: the Earth -> asteroid transfer of least |v_inf| over a grid of launch epochs and flight times.
Then, one leg at a time, the not-yet-visited asteroid and flight time of least impulse at the current body
(the last leg also pays the rendezvous impulse). Zero-revolution prograde Lambert arcs throughout.
``python -m kust.tour.greedy OUT.json`` rebuilds the shipped example.
"""

from __future__ import annotations

import json
import sys

import numpy as np

from .. import bodies as B
from .. import constants as C
from ..lambert import izzo2015
from .model import Event, Tour


def _screen(table, idx_from, t_from, v_in, tofs_days, exclude, rendezvous, t_limit=np.inf):
    """Best (dv, body index, tof, arrival velocity) of a leg from row ``idx_from`` at ``t_from`` to any
    other row, arriving before ``t_limit`` (MJD); None when no leg fits."""
    n = len(table)
    tofs_days = [t for t in tofs_days if t_from + t < t_limit]
    if not tofs_days:
        return None
    cand = np.array([k for k in range(n) if k not in exclude], dtype=np.int64)
    bi, ti = np.meshgrid(cand, np.asarray(tofs_days, dtype=float), indexing="ij")
    bi, ti = bi.ravel(), ti.ravel()
    r0, v0 = table.state_at(np.array([idx_from]), np.array([t_from]))
    r1, v1 = table.state_at(bi, t_from + ti)
    lam = izzo2015(np.repeat(r0, len(bi), axis=0), r1, ti * C.DAY, C.MU_SUN)
    vdep, varr, ok = lam.v1[:, 0], lam.v2[:, 0], lam.ok[:, 0]
    ref = v0[0] if v_in is None else v_in
    dv = np.linalg.norm(vdep - ref, axis=1)
    if v_in is None:  # launch: the cost is the excess over 4 km/s, ties broken by |v_inf| itself
        dv = np.maximum(0.0, dv - C.GTOC4_VINF_MAX_KMS) * 1e3 + dv
    if rendezvous:
        dv = dv + np.linalg.norm(v1 - varr, axis=1)
    dv = np.where(ok, dv, np.inf)
    k = int(np.argmin(dv))
    return dv[k], int(bi[k]), float(ti[k]), varr[k]


def greedy_tour(n_events: int, launch_mjds, launch_tofs_days=(20, 30, 40, 50, 60), leg_tofs_days=tuple(range(30, 241, 15)),
                table: B.BodySet | None = None) -> Tour:
    """Build an ``n_events``-asteroid tour greedily (the last event a rendezvous)."""
    if n_events < 1:
        raise ValueError(f"n_events: expected >= 1, got {n_events}")
    table = table or B.gtoc4_with_earth()
    earth = table.index(B.EARTH)[0]
    best = None
    for t0 in launch_mjds:
        cand = _screen(table, earth, float(t0), None, launch_tofs_days, {earth}, rendezvous=n_events == 1)
        if best is None or cand[0] < best[0][0]:
            best = (cand, float(t0))
    (_, body, tof, v_arr), launch = best
    visited = {earth, body}
    t = launch + tof
    events = [(body, t)]
    t_limit = launch + C.GTOC4_MAX_DURATION_DAYS
    for k in range(1, n_events):
        found = _screen(table, body, t, v_arr, leg_tofs_days, visited, rendezvous=k == n_events - 1, t_limit=t_limit)
        if found is None:
            raise ValueError(f"greedy_tour: no leg {k + 1} fits in the {C.GTOC4_MAX_DURATION_DAYS}-day limit")
        _, body, tof, v_arr = found
        visited.add(body)
        t += tof
        events.append((body, t))
    evs = tuple(Event(table.names[b], round(tt, 6), "flyby") for b, tt in events[:-1])
    evs += (Event(table.names[events[-1][0]], round(events[-1][1], 6), "rendezvous"),)
    return Tour(round(launch, 6), evs, None, "gtoc4", "greedy")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m kust.tour.greedy OUT.json", file=sys.stderr)
        return 2
    tour = greedy_tour(6, np.arange(59000.0, 59400.0, 10.0))
    doc = tour.to_dict()
    doc["comment"] = "built by kust.tour.greedy.greedy_tour(6, launch 59000..59390 MJD every 10 d)"
    with open(argv[0], "w") as fh:
        json.dump(doc, fh, indent=2)
        fh.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
