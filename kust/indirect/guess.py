"""The starting point of a conversion: the impulsive tour itself, exact for the relaxed problem at eps = 0.

The tour's Lambert arcs (:func:`kust.tour.evaluate.evaluate_tour`, the least-dv arcs over revolution counts)
give every node's state; the costates are zero (no thrust) and the mass is m0. With each velocity condition
relaxed by the tour's own impulse there (``bvp``), this point solves the boundary-value problem exactly at
eps = 0. Continuation in eps then spreads each impulse into thrust along the energy-optimal primer: the
costates grow out of zero, so no primer-vector mapping of the impulses has to be guessed.
"""

from __future__ import annotations

import numpy as np

from .. import bodies as Bd
from .. import constants as C
from ..errors import InputError
from ..kepler import propagate
from ..tour.evaluate import evaluate_tour
from ..tour.model import Tour
from . import bvp
from . import dynamics as D

MAX_ARC_DAYS = 60.0
"""Legs longer than this are cut into equal arcs (multiple shooting)."""
VINF_MARGIN_KMS = 1e-4
"""The launch |v_inf| used stays this far below the 4 km/s bound."""


def tour_spec(tour: Tour, max_arc_days=MAX_ARC_DAYS, max_revs=2, table=None):
    """(TourSpec, z0, evaluation) of an impulsive tour: the relaxed problem and its exact solution at eps = 0."""
    table = table or Bd.gtoc4_with_earth()
    ev = evaluate_tour(tour, max_revs=max_revs, table=table)
    if ev.status != 0:
        raise InputError(f"tour: cannot be converted: {ev.message}; " + "; ".join(v.message for v in ev.violations))
    names = (Bd.EARTH,) + tour.bodies
    mjd = np.array(tour.epochs, dtype=float)
    K = len(tour.events)
    r_b, v_b = table.state_at(table.index(list(names)), mjd)
    v_dep = np.array([e.arc.v_dep_kms for e in ev.events])  # departure velocity of leg k (from body k-1)
    v_arr = np.array([e.arc.v_arr_kms for e in ev.events])
    vinf = v_dep[0] - v_b[0]
    vmax = C.GTOC4_VINF_MAX_KMS - VINF_MARGIN_KMS
    nv = float(np.linalg.norm(vinf))
    vinf_used = vinf * (vmax / nv) if nv > vmax else vinf.copy()
    dv = np.empty((K, 3))
    for k in range(1, K):
        dv[k - 1] = v_dep[k] - v_arr[k - 1]
    dv[K - 1] = v_b[K] - v_arr[K - 1]
    n_arcs = bvp.arc_counts(mjd, max_arc_days)
    spec = bvp.TourSpec(names, tuple(map(float, mjd)), float(mjd[0]), vinf_used / D.VU_KMS,
                        (vinf - vinf_used) / D.VU_KMS, dv / D.VU_KMS, n_arcs, vmax / D.VU_KMS, table)
    layout = bvp.Layout(spec)
    z = np.zeros(layout.nz)
    t0 = (mjd - mjd[0]) / D.TU_DAYS
    for j, (kind, k, frac, e) in enumerate(layout.nodes):
        us = layout.u_slices[j]
        if kind == bvp.KIND_LAUNCH:
            continue  # costates zero
        if kind == bvp.KIND_FLYBY:
            z[us.start:us.start + 3] = v_dep[k - 1] / D.VU_KMS
            z[us.start + 3] = 1.0
            z[layout.t_index[e]] = t0[e]
            continue
        dt = frac * (mjd[k] - mjd[k - 1]) * C.DAY
        r, v = propagate(r_b[k - 1][None, :], v_dep[k - 1][None, :], np.array([dt]), C.MU_SUN)
        z[us.start:us.start + 3] = r[0] / D.DU_KM
        z[us.start + 3:us.start + 6] = v[0] / D.VU_KMS
        z[us.start + 6] = 1.0
    return spec, z, ev
