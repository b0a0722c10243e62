"""Figures of the solved Tmin transfers: the legs sampled again from their solved unknowns (kust.tmin.path), the
drawing functions (kust.plot.tmin) on known shapes, and `kust tmin lunar|halo --plot DIR`."""

import dataclasses
import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kust.tmin import dynamics as D
from kust.tmin import path as P
from kust.tmin import solver as S
from kust.tmin.equinoctial import mee_to_cartesian

MU = 398600.4415
C = 3500 * 9.80665 / 1000


def png_size(path):
    """(width, height) of a PNG file, checking its signature and IHDR chunk."""
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path}: not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


# ------------------------------------------------------------------------------------------ sampling
def test_sampled_path_obeys_the_dynamics_with_the_primer_direction():
    """An unperturbed leg integrated from arbitrary unknowns: at the integrator's own points the Cartesian
    acceleration dv/dt is gravity plus (T/m) u, u the sampled thrust direction (the primer vector); |u| = 1,
    T is constant and the mass falls as T/c."""
    leg = S.LegSpec(mu=MU, x0=(20000.0, 0.01, 0.0, 0.05, 0.0), xf=(25000.0, 0, 0, 0.05, 0), L0=0.3, Lf=0.3 + 4 * math.pi, m0_kg=1000.0,
                    c_kms=30.0, time_mode="fixed", t0_s=0.0, tf_s=1e5)
    z = np.array([0.3, 0.1, -0.2, 0.05, 0.02, -0.01, 0.4, 0.02, -0.1, 4 * math.pi])
    lp = P.sample(leg, z, 0.0, per_rev=4000)
    assert lp.K[-1] - lp.K[0] == pytest.approx(4 * math.pi, rel=1e-12)
    assert lp.revs == pytest.approx(2.0, rel=1e-4)  # L = K + L_K: not a solution, so not exactly the leg's range
    assert np.all(np.diff(lp.t_s) > 0)
    assert np.allclose(np.linalg.norm(lp.u, axis=1), 1.0, atol=1e-12)
    assert np.ptp(lp.thrust_n) < 1e-12 * lp.thrust_n[0] and lp.thrust_n[0] > 1.0
    dm = lp.mass_kg[0] - lp.mass_kg[-1]
    assert lp.mass_kg[0] == pytest.approx(1000.0) and dm == pytest.approx(lp.thrust_n[0] / 1000 * (lp.t_s[-1] - lp.t_s[0]) / 30.0, rel=1e-9)
    r0, _ = mee_to_cartesian(20000.0, 0.01, 0.0, 0.05, 0.0, 0.3, MU)
    assert np.linalg.norm(lp.r_km[0] - r0) < 1e-6
    sh = S.Shooter(S.Problem(leg, mode=D.MODE_TMIN))
    s, _, kf = sh.trajectory(z, 0.0)
    nodes = np.flatnonzero(np.isin(lp.K, s * kf))
    nodes = nodes[(nodes > 2) & (nodes < len(lp.K) - 3)]
    assert len(nodes) > 20
    dvdt = np.gradient(lp.v_kms, lp.t_s, axis=0)
    grav = -MU * lp.r_km / np.linalg.norm(lp.r_km, axis=1)[:, None] ** 3
    thrust = (lp.thrust_n / lp.mass_kg / 1000.0)[:, None] * lp.u
    err = np.linalg.norm((dvdt - grav - thrust)[nodes], axis=1)
    assert err.max() < 1e-4 * np.abs(thrust).max()
    # and the direction is not a trivial one: it turns along the leg
    assert np.ptp(lp.alpha_deg) > 10.0 and np.ptp(lp.beta_deg) > 1.0


@pytest.fixture(scope="module")
def legs():
    """A 3-D Keplerian leg of 10 revolutions solved directly, and the same thrust reached from 9 revolutions by the
    two outer-problem solves, whose unknowns have the range (fixed thrust) or a shifted longitude (range) in them."""
    leg10 = S.LegSpec(mu=MU, x0=(7000.0, 0.01, 0.0, 0.02, 0.0), xf=(7700.0, 0.0, 0.02, 0.0, 0.01), L0=0.3, Lf=0.3 + 2 * math.pi * 10,
                      m0_kg=1000.0, c_kms=C, time_mode="free_tf")
    sol10 = S.solve_tmin(leg10)
    leg9 = dataclasses.replace(leg10, Lf=leg10.L0 + 2 * math.pi * 9)
    sol9 = S.solve_tmin(leg9)
    fixed = S.solve_fixed_thrust(leg9, sol10.thrust_n, sol9.z, anchor="initial")
    rng = S.solve_range_for_thrust(leg9, sol10.thrust_n, sol9.z, anchor="initial")
    return leg10, sol10, fixed, rng


def test_results_carry_the_leg_they_were_solved_with(legs):
    leg10, sol10, fixed, rng = legs
    assert sol10.success and fixed.success and rng.success
    assert sol10.leg == leg10 and sol10.z_leg == sol10.z and sol10.sp == 1.0
    for r in (fixed, rng):
        assert r.leg.L0 == leg10.L0 and r.leg.Lf == pytest.approx(leg10.Lf, rel=1e-8)  # not the 9-revolution leg they started from
        assert r.z_leg[7] * S.Scaled(r.leg).fu_n == pytest.approx(r.thrust_n, rel=1e-12)  # the thrust, not the range, in the T slot
        f = S.Shooter(S.Problem(r.leg, mode=D.MODE_TMIN)).residual(np.array(r.z_leg))
        assert np.max(np.abs(f)) < 1e-8
    assert fixed.z[7] == pytest.approx(fixed.dL)  # the result's own unknowns are unchanged


def test_sampled_outer_problem_solutions_are_the_directly_solved_leg(legs):
    leg10, sol10, fixed, rng = legs
    ref = P.sample_leg(sol10)
    xf_r, _ = mee_to_cartesian(*leg10.xf, leg10.Lf, MU)
    assert np.linalg.norm(ref.r_km[-1] - xf_r) < 1e-4
    assert ref.t_s[-1] - ref.t_s[0] == pytest.approx(sol10.duration_s, rel=1e-9)
    assert ref.mass_kg[-1] == pytest.approx(sol10.final_mass_kg, rel=1e-9)
    for r in (fixed, rng):
        lp = P.sample_leg(r)
        assert lp.revs == pytest.approx(10.0, rel=1e-8)
        assert np.linalg.norm(lp.r_km[-1] - xf_r) < 1e-3
        assert lp.t_s[-1] == pytest.approx(ref.t_s[-1], rel=1e-6)
        # the same extremal: thrust directions agree along the whole leg
        u = np.array([np.interp(ref.t_s, lp.t_s, lp.u[:, k]) for k in range(3)]).T
        assert np.min(np.sum(u * ref.u, axis=1)) > 0.999


def test_a_result_without_its_leg_is_refused():
    r = S.LegResult(0, "converged", 0.1, 1.0, 2 * math.pi, 0.0, 1.0, 900.0, tuple(np.zeros(10)), (), 0, 0, 0, 0)
    with pytest.raises(ValueError, match="LegResult.leg"):
        P.sample_leg(r)


# ------------------------------------------------------------------------------------------ drawing
def test_plane_plot_of_a_circle(tmp_path):
    """A circle of radius R (inclined a little) with tangential thrust: the limits contain it (and not much
    more), the PNG is valid and of a sensible size, and an empty figure is refused."""
    from kust.plot.tmin import plane_limits, plot_tmin_history, plot_tmin_plane

    R = 42164.0
    th = np.linspace(0.0, 4 * np.pi, 801)
    r = np.column_stack([R * np.cos(th), R * np.sin(th), 0.1 * R * np.sin(th)])
    u = np.column_stack([-np.sin(th), np.cos(th), np.zeros_like(th)])
    days = th / (2 * np.pi)
    lim = plane_limits([r], ("xy", "xz"), scale_km=1000.0)
    (x0, x1, y0, y1), (_, _, z0, z1) = lim
    assert x0 < -R / 1000 < R / 1000 < x1 and y0 < -R / 1000 < R / 1000 < y1 and z0 < -0.1 * R / 1000 < 0.1 * R / 1000 < z1
    assert x1 - x0 < 1.2 * 2 * R / 1000
    p = plot_tmin_plane([{"label": "circle", "r": r, "u": u, "days": days}], tmp_path / "circle.png",
                        bodies=[{"label": "Earth", "r": np.zeros(3), "radius_km": 6378.0}], title="A circle of radius 42164 km")
    w, h = png_size(p)
    assert 700 <= w <= 1600 and 700 <= h <= 1600 and p.stat().st_size > 30_000
    q = plot_tmin_history([{"label": "circle", "days": days, "thrust_n": np.full(801, 0.3), "mass_kg": 1000 - days, "alpha_deg": 0 * days,
                            "beta_deg": 0 * days, "r_km": r}], tmp_path / "circle_history.png", title="circle")
    w, h = png_size(q)
    assert 700 <= w <= 1600 and 500 <= h <= 1600
    with pytest.raises(ValueError, match="nothing to draw"):
        plot_tmin_plane([], tmp_path / "empty.png")


def test_halo_figures_of_a_short_leg_to_a_cr3bp_manifold_entry(tmp_path):
    """The figures of a halo transfer, on a 4-revolution leg from a 150000 km orbit to an L1NRHO stable-manifold
    entry (both epochs fixed, 30 d; the CR3BP coast of 103.8 d), made into a HaloTransferResult: the coast ends
    on the halo orbit and the thrust arc on the entry state."""
    from kust.plot.tmin import plot_halo
    from kust.tmin import halo as H
    from kust.tmin import halo_transfer as HT

    prob = HT.HaloTransferProblem(orbit="L1NRHO", revs=4.0, r0_km=150000.0, phase=0.3125, side=1, model="cr3bp")
    o = H.halo("L1NRHO")
    (e,) = HT.choose_entry(prob, o)
    hu = np.cross(e.rv[:3], e.rv[3:])
    raan = HT.best_raan(math.radians(51.8), hu / np.linalg.norm(hu))
    leg = dataclasses.replace(HT.transfer_leg(prob, e, raan), time_mode="fixed", t0_s=-30.0 * 86400, tf_s=0.0)
    r = S.solve_tmin(leg)
    assert r.success, r.message
    res = HT.HaloTransferResult(0, "converged", prob, o, e, r, math.degrees(raan))
    d = P.halo_paths(res)
    assert np.linalg.norm(d["leg"].r_km[-1] - e.rv[:3]) < 1e-2
    assert np.linalg.norm(d["coast_rv"][0, :3] - e.rv[:3]) < 1.0  # the coast starts at the entry (the CR3BP state put in the ICRF)
    assert np.linalg.norm(d["coast_syn"][-1, :3] - e.point.on_orbit[:3]) * 384400.0 < 5.0  # ... and ends on the halo orbit
    gap = np.min(np.linalg.norm(d["halo_syn"][:, :3] - e.point.on_orbit[:3], axis=1)) * 384400.0
    assert gap < 500.0  # which is drawn through that point (600 samples a period)
    paths = plot_halo(res, tmp_path)
    assert [p.name for p in paths] == ["halo_L1NRHO_geocentric.png", "halo_L1NRHO_synodic.png", "halo_L1NRHO_arrival.png",
                                          "halo_L1NRHO_thrust.png"]
    for p in paths:
        w, h = png_size(p)
        assert 700 <= w <= 1800 and 500 <= h <= 1800 and p.stat().st_size > 30_000, (p, w, h)


# ------------------------------------------------------------------------------------------ the CLI
def test_cli_plot_into_a_file_is_one_line_exit_2(tmp_path, capsys):
    f = tmp_path / "not_a_dir"
    f.write_text("x")
    for cmd in (["tmin", "lunar", "--plot", str(f)], ["tmin", "halo", "--orbit", "L1NRHO", "--plot", str(f)]):
        out = subprocess.run([sys.executable, "-m", "kust", *cmd], capture_output=True, text=True, timeout=120)
        assert out.returncode == 2
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and "--plot" in lines[0] and "not_a_dir" in lines[0], out.stderr


@pytest.fixture(scope="module")
def lunar_plot(tmp_path_factory):
    """`kust tmin lunar --thrust 0.7 --target elliptic --json --plot DIR` (the fastest full example: Table 2 at 0.7 N)."""
    d = tmp_path_factory.mktemp("lunar_plots")
    out = subprocess.run([sys.executable, "-m", "kust", "tmin", "lunar", "--thrust", "0.7", "--target", "elliptic", "--json",
                          "--plot", str(d)], capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr
    return d, json.loads(out.stdout)


@pytest.mark.slow
def test_cli_lunar_plot_writes_the_three_figures(lunar_plot):
    d, data = lunar_plot
    assert data["converged"]
    assert [Path(p).name for p in data["plots"]] == ["lunar_geocentric.png", "lunar_selenocentric.png", "lunar_thrust.png"]
    for p in data["plots"]:
        assert Path(p).parent == d
        w, h = png_size(p)
        assert 700 <= w <= 1800 and 500 <= h <= 1800 and Path(p).stat().st_size > 50_000, (p, w, h)


@pytest.mark.slow
def test_cli_halo_plot_writes_the_three_figures(tmp_path):
    out = subprocess.run([sys.executable, "-m", "kust", "tmin", "halo", "--orbit", "L1NRHO", "--plot", str(tmp_path)],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr
    printed = [Path(p) for p in out.stdout.split() if p.endswith(".png")]
    assert [p.name for p in printed] == ["halo_L1NRHO_geocentric.png", "halo_L1NRHO_synodic.png", "halo_L1NRHO_arrival.png",
                                          "halo_L1NRHO_thrust.png"]
    for p in printed:
        w, h = png_size(p)
        assert 700 <= w <= 1800 and 500 <= h <= 1800 and p.stat().st_size > 50_000, (p, w, h)
