"""`kust tmin tour --free-flyby`: the leg test with free flyby velocities (kust.tmin.flyby_velocities)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from kust import constants as C
from kust.tmin import flyby_velocities as FV
from kust.tmin import tour_legs as TL
from kust.tour.model import read_tour, tour_from_dict

AU = C.AU
BUSH48 = "kust/data/tours/bush48.json"


def _circle(r_au, angle):
    r = r_au * AU
    v = math.sqrt(C.MU_SUN / r)
    return np.array([r * math.cos(angle), r * math.sin(angle), 0.0]), np.array([-v * math.sin(angle), v * math.cos(angle), 0.0])


def test_linear_leg_matches_the_double_integrator():
    """On a 20-day leg the proxy is the flat-space least-energy rms acceleration: starting dv off the
    Lambert velocity and arriving on it, int |a|^2 = 4 dv^2 / tau, so m0 rms = 2 m0 dv / tau; zero on the
    Lambert arc itself, and linear in dv."""
    r0, _ = _circle(1.0, 0.0)
    r1, _ = _circle(1.1, 0.4)
    tof = 20 * C.DAY
    vd, va = TL._lambert(r0, r1, tof, 0, "single")
    lm = FV.linear_leg(r0, r1, tof, vd, va)
    assert lm.proxy_n(vd, va) < 1e-10
    e = r0 / np.linalg.norm(r0)
    for dv in (1e-3, 0.3):
        assert lm.proxy_n(vd + dv * e, va) == pytest.approx(2 * 1500.0 * dv * 1000.0 / tof, rel=0.02)
    assert lm.proxy_n(vd + 0.3 * e, va) == pytest.approx(300 * lm.proxy_n(vd + 1e-3 * e, va), rel=1e-9)


def _two_leg_tour():
    """EARTH -> 2006TB7 (flyby) -> 2003LW2 (rendezvous) of the example tour's epochs, as its own tour."""
    ex = read_tour("kust/data/tours/example.json")
    e = ex.to_dict()
    return tour_from_dict({"format": "kust.tour/1", "launch": e["launch"],
                           "events": [dict(e["events"][0], kind="flyby"), dict(e["events"][1], kind="rendezvous")]}, "two-leg")


def test_split_impulse_equalises_two_legs():
    """EARTH -> 2006TB7 -> 2003LW2 with the launch and the rendezvous fixed and the flyby velocity free
    (started 1 km/s off the first arc's arrival): the minimax splits the flyby impulse so that both legs
    need the same proxy, below either one-sided choice (the whole impulse on one leg)."""
    ps = TL.tour_leg_params(_two_leg_tour())
    a0, a1 = ps[0]["arcs"][0], ps[1]["arcs"][0]
    m = [FV.linear_leg(p["r0"], p["rf"], (p["mjdf"] - p["mjd0"]) * C.DAY, p["arcs"][0]["v_dep"], p["arcs"][0]["v_arr"]) for p in ps]
    start = np.array(a0["v_arr"]) + [1.0, 0.0, 0.0]
    sur = FV._Surrogate(m, [-1, 0], [0, -1], [np.array(a0["v_dep"]), start], [start, np.array(a1["v_arr"])], 3, -1, None)
    x, nit, _ = sur.minimax(np.ones(2), np.zeros(3), FV.SLSQP_MAXITER)
    p = sur.proxies(x)
    assert p[0] == pytest.approx(p[1], rel=1e-3) and 0 < nit <= FV.SLSQP_MAXITER
    assert np.linalg.norm(np.array(a1["v_dep"]) - np.array(a0["v_arr"])) > 0.1  # a real impulse to share
    for w in (np.array(a0["v_arr"]), np.array(a1["v_dep"])):
        one_sided = max(m[0].proxy_n(a0["v_dep"], w), m[1].proxy_n(w, a1["v_arr"]))
        assert np.max(p) < one_sided


def test_ballistic_flyby_gives_zero_thrust_exactly():
    """A tour whose middle velocity is where the two Lambert arcs meet (built: the flyby body's epoch is
    on the first leg's Lambert arc propagated on, so the second leg is its continuation): the optimiser,
    started 0.5 km/s off, finds T_min = 0 to the proxy's precision on both legs."""
    from kust.kepler import propagate

    r0, v0 = _circle(1.0, 0.0)
    r1, _ = _circle(1.15, 1.0)
    t1, t2 = 120 * C.DAY, 100 * C.DAY
    vd, va = TL._lambert(r0, r1, t1, 0, "single")
    r2, v2 = propagate(r1, va, t2, C.MU_SUN)
    r2, v2 = r2[0], v2[0]
    m = [FV.linear_leg(r0, r1, t1, vd, va), FV.linear_leg(r1, r2, t2, va, v2)]
    sur = FV._Surrogate(m, [-1, 0], [0, -1], [vd, va + 0.5], [va + 0.5, v2], 3, -1, None)
    x, _, _ = sur.minimax(np.ones(2), np.zeros(3), FV.SLSQP_MAXITER)
    assert np.max(sur.proxies(x)) < 1e-5 * (1500.0 * 0.5 * 1000 / t1)
    assert np.allclose(x, -0.5, atol=1e-6)


def test_bush48_legs_free_flyby_beat_the_fixed_ones_and_still_meet():
    """Legs 2-4 of bush48 (bodies 3 and 4 free, the outer ends kept): the largest exact T_min is no worse
    than with the fixed velocities (0.382 -> 0.320 N: with both outer ends fixed the freedom is small), the solved legs meet in position and velocity and
    keep the fixed test's velocities at the outer ends, every pass bounded."""
    tour = read_tour(BUSH48)
    res = FV.optimise_flyby_velocities(tour, legs=[2, 3, 4], passes=1, fewest_above=False)
    assert res.free == (3, 4)
    best, fixed = res.best, res.fixed
    assert [lg["index"] for lg in best.legs] == [2, 3, 4] and best.converged and fixed.converged
    assert best.max_tmin_ref_n <= fixed.max_tmin_ref_n and best.max_tmin_ref_n < 0.9 * fixed.max_tmin_ref_n  # 0.320 vs 0.382 N
    for a, b in zip(best.legs, best.legs[1:]):
        assert a["vf"] == b["v0"] and a["bodies"][1] == b["bodies"][0] and a["mjdf"] == b["mjd0"]
    ps = TL.tour_leg_params(tour)
    assert best.legs[0]["v0"] == ps[2]["v0"] and best.legs[-1]["vf"] == ps[4]["vf"]
    assert len(res.passes) == 1 + 2 and all(h["slsqp_iterations"] <= FV.MASS_ITER * 2 * FV.SLSQP_MAXITER for h in res.passes[1:])
    assert all(lg["newton_iterations"] < 150 for lg in best.legs)
    # the velocities reported are those the legs were solved with
    assert [list(w) for w in res.velocities[2:6]] == [best.legs[0]["v0"], best.legs[1]["v0"], best.legs[2]["v0"], best.legs[2]["vf"]]


def test_free_launch_stays_within_the_cap():
    tour = read_tour(BUSH48)
    res = FV.optimise_flyby_velocities(tour, legs=[0, 1], passes=0, fixed=False)
    assert 0 in res.free and 1 in res.free
    assert np.linalg.norm(res.launch_vinf_kms) <= C.GTOC4_VINF_MAX_KMS * (1 + 1e-12)
    kept = FV.optimise_flyby_velocities(tour, legs=[0, 1], passes=0, fixed=False, free_launch=False)
    assert kept.free == (1,) and np.allclose(kept.launch_vinf_kms, tour.launch_vinf_kms, atol=1e-9)


def test_cli_free_flyby_json_and_exit_code():
    out = subprocess.run([sys.executable, "-m", "kust", "tmin", "tour", BUSH48, "--legs", "5,6,7", "--free-flyby", "--passes", "1",
                          "--json"], capture_output=True, text=True, timeout=300)
    data = json.loads(out.stdout)
    assert data["free_flyby"] and data["free_bodies"] == [6, 7] and [lg["index"] for lg in data["legs"]] == [5, 6, 7]
    ok = all(lg["thrust_chained_n"] is not None and lg["thrust_chained_n"] <= data["tmax_N"] for lg in data["legs"])
    assert out.returncode == (0 if ok else 1)
    assert data["max_tmin_ref_N"] <= data["fixed"]["max_tmin_ref_N"]
    bad = subprocess.run([sys.executable, "-m", "kust", "tmin", "tour", BUSH48, "--free-flyby", "--passes", "99"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--passes" in bad.stderr
