"""`kust tmin leg`: the heliocentric leg feasibility test (unperturbed, fixed end states and epochs)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from kust import constants as C
from kust.elements import elements_to_state
from kust.errors import InputError
from kust.tmin import analytic
from kust.tmin.leg import solve_helio_leg

AU = C.AU


def _circle(r_au, angle):
    r = r_au * AU
    v = math.sqrt(C.MU_SUN / r)
    return [r * math.cos(angle), r * math.sin(angle), 0.0], [-v * math.sin(angle), v * math.cos(angle), 0.0]


def test_coplanar_spiral_leg_matches_analytic():
    """Circle 1.0 AU -> 1.05 AU, epochs fixed from the analytic spiral of 3 revolutions: T_min must agree."""
    m0, c = 1500.0, C.GTOC4_C_KMS
    dL = 2 * math.pi * 3 + 1.0
    t_ref = analytic.spiral_tmin(C.MU_SUN, AU, 1.05 * AU, dL, m0, c)
    # duration of that spiral
    v0, vf = math.sqrt(C.MU_SUN / AU), math.sqrt(C.MU_SUN / (1.05 * AU))
    tf = m0 * c / (t_ref / 1000) * (1 - math.exp(-(v0 - vf) / c))
    r0, v0v = _circle(1.0, 0.0)
    rf, vfv = _circle(1.05, 1.0)
    res = solve_helio_leg(r0, v0v, rf, vfv, 60000.0, 60000.0 + tf / C.DAY, revs=3, m0=m0)
    assert res.success, res.message
    # the fixed-time optimum is not exactly tangential but close to it in this quasi-circular case
    assert res.best.thrust_n == pytest.approx(t_ref, rel=2e-2)
    assert res.best.revs == pytest.approx(dL / (2 * math.pi), rel=1e-12)
    s = res.summary()
    assert s["revs"] == 3 and s["feasible"] == (s["thrust_N"] <= C.GTOC4_TMAX_N)


def test_bad_input_raises_input_error():
    r0, v0 = _circle(1.0, 0.0)
    with pytest.raises(InputError):
        solve_helio_leg(r0, v0, r0, v0, 60010.0, 60000.0)
    with pytest.raises(InputError):
        solve_helio_leg(r0[:2], v0, r0, v0, 60000.0, 60100.0)


def test_cli_leg_json():
    el = np.array([[1.2 * AU, 0.1, 0.05, 0.3, 1.0]])
    rf, vf = elements_to_state(el, np.array([2.5]), C.MU_SUN)
    r0, v0 = _circle(1.0, 0.0)
    args = [sys.executable, "-m", "kust", "tmin", "leg", "--r0", *map(str, r0), "--v0", *map(str, v0), "--rf", *map(str, rf[0]),
            "--vf", *map(str, vf[0]), "--mjd0", "60000", "--mjdf", "60400", "--json"]
    out = subprocess.run(args, capture_output=True, text=True)
    data = json.loads(out.stdout)
    assert out.returncode == (0 if data["converged"] else 1)
    assert data["converged"] and data["thrust_N"] > 0
    assert {"thrust_N", "revs", "feasible", "tmax_N", "candidates", "final_mass_kg"} <= set(data)


def test_cli_leg_between_gtoc4_bodies_equals_the_explicit_states():
    from kust import bodies

    named = subprocess.run([sys.executable, "-m", "kust", "tmin", "leg", "--from", "EARTH", "--to", "2006TB7", "--mjd0", "59060",
                            "--mjdf", "59120", "--json"], capture_output=True, text=True, timeout=300)
    r, v = bodies.state(["EARTH", "2006TB7"], [59060.0, 59120.0])
    explicit = subprocess.run([sys.executable, "-m", "kust", "tmin", "leg", "--r0", *(repr(float(x)) for x in r[0]), "--v0", *(repr(float(x)) for x in v[0]),
                               "--rf", *(repr(float(x)) for x in r[1]), "--vf", *(repr(float(x)) for x in v[1]), "--mjd0", "59060", "--mjdf", "59120", "--json"],
                              capture_output=True, text=True, timeout=300)
    a, b = json.loads(named.stdout), json.loads(explicit.stdout)
    assert a["converged"] and a["thrust_N"] == b["thrust_N"] and a["thrust_N"] > 0.135 and a["feasible"] is False
    bad = subprocess.run([sys.executable, "-m", "kust", "tmin", "leg", "--from", "EARTH", "--r0", "1", "2", "3", "--to", "1580",
                          "--mjd0", "59060", "--mjdf", "59120"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--from: expected either --from or --r0/--v0, got both" in bad.stderr
    unknown = subprocess.run([sys.executable, "-m", "kust", "tmin", "leg", "--from", "NOPE", "--to", "1580", "--mjd0", "59060",
                              "--mjdf", "59120"], capture_output=True, text=True, timeout=120)
    assert unknown.returncode == 2 and "unknown body 'NOPE'" in unknown.stderr


# --- tour legs with the end velocities the tour implies (kust.tmin.flyby_leg, kust.tmin.tour_legs) -----------------

from kust.tmin import flyby_leg as FL  # noqa: E402
from kust.tmin import tour_legs as TL  # noqa: E402
from kust.tour.model import read_tour, tour_from_dict  # noqa: E402

EXAMPLE = "kust/data/tours/example.json"


def _short_leg(days=20.0):
    """A 20-day prograde arc from a 1 AU circle to 1.1 AU, 0.4 rad further: its Lambert velocities."""
    r0, _ = _circle(1.0, 0.0)
    r1, _ = _circle(1.1, 0.4)
    r0, r1 = np.array(r0), np.array(r1)
    tof = days * C.DAY
    vd, va = TL._lambert(r0, r1, tof, 0, "single")
    return r0, r1, tof, vd, va


def test_lambert_arc_itself_needs_no_thrust():
    r0, r1, tof, vd, va = _short_leg()
    res = FL.solve_flyby_leg(r0, vd, r1, va, tof, vd, va, 0)
    assert res.status == FL.STATUS_BALLISTIC and res.tmin_n == 0.0 and res.success


@pytest.mark.parametrize("dv_kms", [1e-3, 0.3])
def test_short_leg_matches_the_double_integrator(dv_kms):
    """On a 20-day leg gravity gradients hardly matter: starting dv off the Lambert velocity (radially) and
    arriving on it, the spacecraft must cancel dv and the position drift dv*tau; with a constant acceleration
    of free direction the least is a = dv / ((sqrt 2 - 1) tau) (reverse at tau/sqrt 2), T = m a."""
    r0, r1, tof, vd, va = _short_leg()
    e = r0 / np.linalg.norm(r0)
    res = FL.solve_flyby_leg(r0, vd + dv_kms * e, r1, va, tof, vd, va, 0)
    assert res.status == FL.STATUS_CONVERGED, res.message
    flat = 1500.0 * dv_kms * 1000.0 / ((math.sqrt(2) - 1) * tof)
    assert res.tmin_n == pytest.approx(flat, rel=0.03)
    assert res.bounds.lower_n <= res.tmin_n <= res.bounds.upper_n
    assert res.path_steps <= FL.MAX_PATH_STEPS and res.newton_iterations < 150


def test_leg_built_to_need_more_than_tmax():
    """1 km/s to cancel in 60 days: about 2.4 m dv / tau = 0.70 N, far above 0.135 N."""
    r0, r1, tof, vd, va = _short_leg(60.0)
    e = vd / np.linalg.norm(vd)
    res = FL.solve_flyby_leg(r0, vd + 1.0 * e, r1, va, tof, vd, va, 0)
    assert res.status == FL.STATUS_CONVERGED, res.message
    assert res.tmin_n > C.GTOC4_TMAX_N and res.tmin_n == pytest.approx(1500.0 * 1000.0 / ((math.sqrt(2) - 1) * tof), rel=0.05)
    assert res.final_mass_kg == pytest.approx(1500.0 - res.tmin_n * tof / (C.GTOC4_C_KMS * 1000.0), rel=1e-6)


def test_tour_legs_join_up_and_charge_the_impulse_after_the_body():
    tour = read_tour(EXAMPLE)
    for share in (0.0, 0.5, 1.0):
        ps = TL.tour_leg_params(tour, share=share)
        assert len(ps) == len(tour.events)
        for a, b in zip(ps, ps[1:]):
            assert a["vf"] == b["v0"] and a["rf"] == b["r0"] and a["mjdf"] == b["mjd0"]
        for p in ps[1:]:
            arc = p["arcs"][0]
            if share == 1.0:  # the whole impulse on the leg before: the leg starts on its own Lambert arc
                assert np.allclose(p["v0"], arc["v_dep"], atol=1e-12)
    from kust import bodies

    last = ps[-1]
    _, v = bodies.state([last["bodies"][1]], [last["mjdf"]])
    assert np.allclose(last["vf"], v[0], atol=1e-12)  # the final rendezvous


def test_leg_task_is_plain_and_scales_with_mass():
    """leg_task takes and returns JSON; T_min is proportional to the starting mass (T/m is what flies the leg)."""
    p = TL.tour_leg_params(read_tour(EXAMPLE))[1]
    assert p["bodies"] == ["2006TB7", "2003LW2"]
    out = TL.leg_task(json.loads(json.dumps(p)))
    json.dumps(out)
    assert out["status"] == 0 and out["tmin_n"] == pytest.approx(0.0404, abs=5e-4)
    assert out["om_lower_n"] <= out["tmin_n"] <= out["om_upper_n"]
    assert out["newton_iterations"] < 100 and out["tries"][0]["path_steps"] <= FL.MAX_PATH_STEPS
    half = TL.leg_task(dict(p, m0_kg=750.0))
    assert half["tmin_n"] == pytest.approx(out["tmin_n"] / 2, rel=1e-7)
    assert half["final_mass_kg"] == pytest.approx(out["final_mass_kg"] / 2, rel=1e-7)


def test_earth_to_2003lw2_leg_converges():
    """EARTH 59120 -> 2003LW2 59360 as a one-leg tour: launched on the Lambert v_inf (0.78 km/s), the engine
    flies the 7.2 km/s rendezvous; that impulse dominates as in the leg from the Earth's own velocity
    (``kust tmin leg --from EARTH``: 0.858 N), so T_min is near it, and within the OM bracket."""
    tour = tour_from_dict({"format": "kust.tour/1", "launch": {"mjd": 59120.0},
                           "events": [{"body": "2003LW2", "mjd": 59360.0, "kind": "rendezvous"}]}, "one-leg")
    res = TL.tour_leg_tmin(tour)
    (leg,) = res.legs
    assert res.converged and leg["status"] == 0, leg["message"]
    assert leg["om_lower_n"] <= leg["tmin_n"] <= leg["om_upper_n"]
    assert 0.75 < leg["tmin_n"] < 1.0 and leg["newton_iterations"] < 100
    assert res.feasible == (leg["tmin_n"] <= C.GTOC4_TMAX_N)


def test_example_tour_legs_converge_and_leg_5_is_above_tmax():
    res = TL.tour_leg_tmin(read_tour(EXAMPLE))
    assert res.converged and [lg["status"] for lg in res.legs] == [3, 0, 0, 0, 0, 0]
    assert all(lg["newton_iterations"] < 100 for lg in res.legs)
    d = res.to_dict()
    assert d["worst_leg"] == 5 and d["legs_above"] == [5] and not res.feasible
    assert res.max_tmin_n == max(lg["tmin_chained_n"] for lg in res.legs) > C.GTOC4_TMAX_N
    # chained masses: each leg starts with what the one before left
    for a, b in zip(res.legs, res.legs[1:]):
        assert b["mass0_kg"] == pytest.approx(a["final_mass_kg"] * a["mass0_kg"] / a["m0_kg"], rel=1e-12)


def test_cli_tour_exit_codes(tmp_path):
    run = lambda *a: subprocess.run([sys.executable, "-m", "kust", "tmin", "tour", *a], capture_output=True, text=True, timeout=300)
    ok = run(EXAMPLE, "--legs", "1,2", "--json")
    data = json.loads(ok.stdout)
    assert ok.returncode == 0 and [lg["index"] for lg in data["legs"]] == [1, 2] and data["max_tmin_N"] < 0.135
    above = run(EXAMPLE, "--legs", "5")
    assert above.returncode == 1 and "> Tmax" in above.stdout
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "kust.tour/1", "launch": {"mjd": 59120.0}, "events": [{"body": "NOPE", "mjd": 59360.0}]}))
    out = run(str(bad))
    assert out.returncode == 2 and "events[0].body" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert run(EXAMPLE, "--legs", "9").returncode == 2
