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
