"""The shipped GTOC4 data, its loader, and the ephemerides."""

import math
import subprocess
import sys

import numpy as np
import pytest

from kust import bodies, constants as C
from kust.elements import elements_to_state, solve_kepler_elliptic, state_to_elements

ROW = "'1580'         54800.000000   2.19680337539e+00   4.8768310678e-01   5.2090793903e+01   6.2324795115e+01   1.5953983855e+02   3.5216868177e+00\n"


def test_shipped_file_has_all_bodies():
    ast = bodies.load_gtoc4()
    assert len(ast) == 1436
    assert len(set(ast.names)) == 1436
    assert ast.elements.shape == (1436, 5) and ast.m0.shape == (1436,)
    # every row's own epoch: 1435 at 54800, one (2008TC3) at 54745.918153
    odd = [nm for nm, ep in zip(ast.names, ast.epoch_mjd) if ep != 54800.0]
    assert odd == ["2008TC3"]
    assert ast.epoch_mjd[ast.index("2008TC3")[0]] == pytest.approx(54745.918153, abs=1e-9)
    assert np.all(ast.elements[:, 1] < 1) and np.all(ast.elements[:, 0] > 0.5 * C.AU)


def test_state_at_own_epoch_is_the_closed_form_and_round_trips():
    ast = bodies.load_gtoc4()
    r, v = ast.state_at(np.arange(len(ast)), ast.epoch_mjd)
    r2, v2 = elements_to_state(ast.elements, ast.m0, C.MU_SUN)
    np.testing.assert_allclose(r, r2, rtol=0, atol=1e-5)
    np.testing.assert_allclose(v, v2, rtol=0, atol=1e-11)
    el = state_to_elements(r, v, C.MU_SUN)
    np.testing.assert_allclose(el["a"], ast.elements[:, 0], rtol=1e-11)
    np.testing.assert_allclose(el["e"], ast.elements[:, 1], atol=1e-11)
    np.testing.assert_allclose(el["i"], ast.elements[:, 2], atol=1e-10)
    wrap = lambda x: (x + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    np.testing.assert_allclose(wrap(el["lan"] - ast.elements[:, 3]), 0, atol=1e-8)
    np.testing.assert_allclose(wrap(el["argp"] - ast.elements[:, 4]), 0, atol=1e-8)
    # mean anomaly from the true anomaly
    e = el["e"]
    ea = 2 * np.arctan(np.sqrt((1 - e) / (1 + e)) * np.tan(el["nu"] / 2))
    np.testing.assert_allclose(wrap(ea - e * np.sin(ea) - ast.m0), 0, atol=1e-8)


def test_energy_and_period():
    ast = bodies.load_gtoc4()
    idx = np.arange(0, 1436, 7)
    a = ast.elements[idx, 0]
    period_days = 2 * np.pi * np.sqrt(a**3 / C.MU_SUN) / C.DAY
    t0 = 59000.0
    r0, v0 = ast.state_at(idx, t0)
    r1, v1 = ast.state_at(idx, t0 + period_days)
    np.testing.assert_allclose(r1, r0, rtol=0, atol=1e-4 * C.AU * 1e-3)
    energy = 0.5 * np.sum(v0**2, axis=1) - C.MU_SUN / np.linalg.norm(r0, axis=1)
    np.testing.assert_allclose(energy, -C.MU_SUN / (2 * a), rtol=1e-12)


def test_ephemeris_moves_forward_in_time_like_kepler_propagation():
    from kust.kepler import propagate

    ast = bodies.load_gtoc4()
    idx = np.arange(0, 1436, 3)
    for t0, dt in ((57100.0, 37.25), (59000.0, -400.0), (60500.0, 3000.0)):
        r0, v0 = ast.state_at(idx, t0)
        r1, v1 = ast.state_at(idx, t0 + dt)
        rp, vp = propagate(r0, v0, dt * C.DAY, C.MU_SUN)
        np.testing.assert_allclose(r1, rp, rtol=0, atol=1e-3)
        np.testing.assert_allclose(v1, vp, rtol=0, atol=1e-9)


def test_earth_a_quarter_year_later_by_hand():
    # Earth's mean motion is ~0.9856 deg/day; near-circular: true longitude advances ~90 deg in ~91.3 days
    t0 = C.EARTH_ELEMENTS["epoch_mjd"]
    (r0, r1), _ = bodies.state("EARTH", [t0, t0 + C.YEAR / 4])
    ang = math.degrees(math.atan2(np.cross(r0, r1)[2], np.dot(r0, r1)))
    assert 88.0 < ang < 92.0


def test_kepler_equation_solver_high_eccentricity():
    rng = np.random.default_rng(7)
    for e in (0.0, 0.3, 0.9, 0.999):
        for m in rng.uniform(-20, 20, 300):
            ea = solve_kepler_elliptic(m, e)
            assert abs(ea - e * math.sin(ea) - math.remainder(m, 2 * math.pi)) < 1e-14


def test_earth_from_official_elements():
    r, v = bodies.state("EARTH", C.EARTH_ELEMENTS["epoch_mjd"])
    E = C.EARTH_ELEMENTS
    ea = solve_kepler_elliptic(math.radians(E["m_deg"]), E["e"])
    a = E["a_au"] * C.AU
    assert np.linalg.norm(r) == pytest.approx(a * (1 - E["e"] * math.cos(ea)), rel=1e-13)
    assert np.linalg.norm(v) == pytest.approx(math.sqrt(C.MU_SUN * (2 / np.linalg.norm(r) - 1 / a)), rel=1e-12)
    assert abs(r[0, 2]) < 1e3  # i = 0.00088 deg: Earth stays near the ecliptic


def test_state_broadcasts_names_and_epochs():
    r, v = bodies.state(["EARTH", "2008TC3", "1580"], 59000.0)
    assert r.shape == v.shape == (3, 3)
    r1, _ = bodies.state("1580", [59000.0, 59100.0, 59200.0])
    assert r1.shape == (3, 3)
    np.testing.assert_allclose(r1[0], r[2])
    rb, _ = bodies.state(["1580", "1620"], [59000.0, 59010.0])
    rs, _ = bodies.state("1620", 59010.0)
    np.testing.assert_allclose(rb[1], rs[0])
    with pytest.raises(ValueError, match="broadcast"):
        bodies.state(["1580", "1620"], [59000.0, 59010.0, 59020.0])


def test_unknown_name_is_a_clear_error():
    with pytest.raises(KeyError, match="unknown body 'NOPE'"):
        bodies.state(["1580", "NOPE"], 59000.0)


@pytest.mark.parametrize(
    "text, expect",
    [
        (ROW.replace("4.8768310678e-01", "0.48x"), r"bad\.txt:3: field 'e': expected a number, got '0.48x'"),
        (ROW.rsplit(maxsplit=1)[0] + "\n", r"bad\.txt:3: expected 8 fields .* got 7 \(1 missing\)"),
        (ROW + ROW, r"bad\.txt:4: field 'name': '1580' is duplicate of line 3"),
        (ROW.replace("4.8768310678e-01", "1.5"), r"bad\.txt:3: field 'e': expected 0 <= e < 1, got 1\.5"),
        (ROW.replace("2.19680337539e+00", "nan"), r"bad\.txt:3: field 'a_au': expected a finite number"),
        ("", r"bad\.txt: no bodies found"),
    ],
)
def test_malformed_file_names_file_line_and_field(tmp_path, text, expect):
    path = tmp_path / "bad.txt"
    path.write_text("# header\n# columns\n" + text)
    with pytest.raises(bodies.BodyFileError, match=expect):
        bodies.parse_asteroid_file(path)


def test_non_utf8_file_names_line(tmp_path):
    path = tmp_path / "bin.txt"
    path.write_bytes(b"# header\n" + ROW.encode() + b"'x\xff'  54800 1 0.1 1 1 1 1\n")
    with pytest.raises(bodies.BodyFileError, match=r"bin\.txt:3: expected UTF-8 text"):
        bodies.parse_asteroid_file(path)


def _kust(*args):
    return subprocess.run([sys.executable, "-m", "kust", *args], capture_output=True, text=True, timeout=120)


def test_ephem_command():
    res = _kust("ephem", "EARTH", "54000", "--json")
    assert res.returncode == 0, res.stderr
    import json

    out = json.loads(res.stdout)
    r, v = bodies.state("EARTH", 54000.0)
    np.testing.assert_allclose(out["r_km"], r[0], rtol=1e-15)
    np.testing.assert_allclose(out["v_kms"], v[0], rtol=1e-15)
    bad = _kust("ephem", "NOPE", "54000")
    assert bad.returncode == 2
    assert "unknown body 'NOPE'" in bad.stderr and "Traceback" not in bad.stderr
