"""The seed's lunar example: boundary data, the arrival-epoch release, Table 2 at 0.7 N end to end, and the full
T* = 0.2 N example (slow)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from kust.tmin import lunar as LU


def test_boundary_data_of_the_first_example():
    """The paper's initial orbit (MEE) and the EML1 true longitudes of both legs."""
    prob = LU.LunarProblem()
    x0, a0 = LU.initial_orbit_mee(prob)
    assert a0 == pytest.approx(33628.137, abs=1e-3)
    assert x0[0] == pytest.approx(18237.380, abs=1e-3)
    assert x0[1:] == pytest.approx((-0.246944, 0.629836, 0.245540, 0.043295), abs=1e-6)
    gc = LU.geocentric_leg(prob, 2 * math.pi * 70)
    sc = LU.selenocentric_leg(prob, 2 * math.pi * 20, 930.0)
    assert math.degrees(gc.Lf) % 360 == pytest.approx(325.991, abs=1e-2)  # 325.997 at TDB, 325.991 from Table 1
    assert math.degrees(sc.L0) % 360 == pytest.approx(145.991, abs=1e-2)
    assert gc.Lf - gc.L0 == pytest.approx(2 * math.pi * 70)
    assert sc.time_mode == "free_tf" and gc.time_mode == "free_t0"
    # the perturbation tables: the Moon about the Earth ~ 384 000 km, the Earth about the Moon the same
    assert np.linalg.norm(gc.eph_km[0, 0, :3]) == pytest.approx(3.8e5, rel=0.08)
    assert np.linalg.norm(sc.eph_km[0, 0, :3]) == pytest.approx(3.8e5, rel=0.08)
    xt, at = LU.target_orbit_mee(prob)
    assert at == pytest.approx(6737.4) and xt[1] == 0.0 and xt[2] == 0.0
    xe, ae = LU.target_orbit_mee(LU.LunarProblem(target="elliptic"))
    assert ae == pytest.approx(9737.4) and math.hypot(xe[1], xe[2]) == pytest.approx(0.205394, abs=1e-6)


@pytest.mark.slow
def test_geocentric_leg_of_the_first_example():
    """Earth -> EML1 with T* = 0.2 N: the paper's 74.09908 revolutions (DE421 Moon and Sun, J2)."""
    prob = LU.LunarProblem(thrust_n=0.2)
    eml = LU.eml1_state(prob.epoch_utc, prob.time_scale)
    x0, a0 = LU.initial_orbit_mee(prob)
    dL = LU.spiral_range_guess(LU.MU_EARTH, a0, eml.geocentric["a"], prob.m0_kg, prob.thrust_n)
    g0, g1 = LU.solve_leg_at_thrust(lambda d: LU.geocentric_leg(prob, d, eml), dL, prob.thrust_n, "final")
    assert g0.success and g1 is not None and g1.success, (g0.message, g1 and g1.message)
    assert g1.thrust_n == pytest.approx(0.2, abs=1e-9)
    assert g1.revs == pytest.approx(74.09908, rel=5e-3)
    # constant thrust on the leg: m(EML1) = m0 - T dt / c
    assert g1.final_mass_kg == pytest.approx(1000.0 - 0.2 * g1.duration_s / (3500 * 9.80665), rel=1e-9)
    assert max(abs(v) for v in g1.residual) < 1e-8


def test_table2_example_at_0p7_to_the_elliptic_orbit_end_to_end():
    """Table 2, T* = 0.7 N to the elliptic lunar orbit (orientation assumed: i 35, RAAN 10, argp 0 deg), both
    legs and the outer problem from scratch through the CLI. The geocentric range is the paper's 21.13 rev
    within 0.5 %; the selenocentric one depends on the orientation the paper omits (2.774 rev there).
    The selenocentric leg goes through the fixed arrival epoch and its knee (``solve_selenocentric_timed``):
    the free-arrival extremal found before took 10.70 d instead of the paper's 7.93 (49.668 d in all)."""
    out = subprocess.run([sys.executable, "-m", "kust", "tmin", "lunar", "--thrust", "0.7", "--target", "elliptic", "--json"],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["converged"], data
    assert data["revs_geocentric"] == pytest.approx(21.13, rel=5e-3)
    assert data["revs_selenocentric"] == pytest.approx(2.774, rel=0.1)
    # constant 0.7 N on both legs: the final mass follows from the total duration alone
    assert data["final_mass_kg"] == pytest.approx(1000.0 - 0.7 * data["duration_days"] * 86400 / (3500 * 9.80665), rel=1e-9)
    assert data["arrival_condition"] == "knee"
    assert data["duration_days"] == pytest.approx(46.903, rel=0.01)
    assert data["final_mass_kg"] == pytest.approx(917.355, abs=1.0)
    assert 0.0 <= data["nu0_deg"] < 360.0 and 0.0 <= data["nuf_deg"] < 360.0


@pytest.mark.slow
def test_first_example_against_the_paper():
    """The issue's targets: duration and revolutions within 0.5 %, final mass within 0.5 kg (~200 s)."""
    out = subprocess.run([sys.executable, "-m", "kust", "tmin", "lunar", "--thrust", "0.2", "--json"], capture_output=True, text=True)
    data = json.loads(out.stdout)
    assert set(data) == {"thrust_N", "duration_days", "final_mass_kg", "revs_geocentric", "revs_selenocentric", "nu0_deg", "nuf_deg",
                         "converged", "arrival_condition"}
    assert data["converged"], out.stderr
    assert data["arrival_condition"] == "knee"
    assert data["duration_days"] == pytest.approx(164.587, rel=5e-3)
    assert data["final_mass_kg"] == pytest.approx(917.113, abs=0.5)
    assert data["revs_geocentric"] == pytest.approx(74.09908, rel=5e-3)
    assert data["revs_selenocentric"] == pytest.approx(20.02767, rel=5e-3)


def test_selenocentric_start_is_the_scaled_eml1_state_and_analytic():
    from kust.tmin.equinoctial import cartesian_to_mee
    from kust.tmin.model import MU_MOON

    eml = LU.eml1_state()
    for g in (0.09, 0.13, eml.gamma):
        k = g / eml.gamma
        ref = cartesian_to_mee(k * eml.r_sel, k * eml.v_sel, MU_MOON)
        np.testing.assert_allclose(LU.selenocentric_start(eml, g)[:, 0], np.array(ref[:5], dtype=float), rtol=1e-12, atol=1e-14)
        leg = LU.selenocentric_leg(LU.LunarProblem(), 2 * math.pi * 5, 930.0, eml, gamma=g)
        np.testing.assert_allclose(LU.selenocentric_start(eml, g)[:, 0], leg.x0, rtol=1e-12, atol=1e-14)
    # complex step through it equals a central difference
    h = 1e-30
    d_cs = LU.selenocentric_start(eml, 0.13 + 1j * h)[:, 0].imag / h
    d_fd = (LU.selenocentric_start(eml, 0.13 + 1e-6)[:, 0] - LU.selenocentric_start(eml, 0.13 - 1e-6)[:, 0]) / 2e-6
    np.testing.assert_allclose(d_cs, d_fd, rtol=1e-7, atol=1e-9)
    assert abs(d_cs[0]) > 1e4  # p changes fast with gamma: the derivative is not trivially zero


@pytest.fixture(scope="module")
def timed_elliptic():
    """Tmin from EML1 to the elliptic orbit with both epochs fixed (2.774 rev, arrival 7.93 d after
    EML1, 931.331 kg at EML1): converges directly from the OM solution, unlike the free-arrival problem."""
    from dataclasses import replace

    from kust.tmin import solver as S
    from kust.tmin.model import DAY

    prob = LU.LunarProblem(thrust_n=0.7, target="elliptic")
    eml = LU.eml1_state()
    leg = replace(LU.selenocentric_leg(prob, 2 * math.pi * 2.774, 931.331, eml), time_mode="fixed", tf_s=7.93 * DAY)
    r = S.solve_tmin(leg, rtol=1e-10)
    assert r.success, r.message
    return leg, r


def test_arrival_epoch_parameter_gives_the_derivative_of_the_residual(timed_elliptic):
    from dataclasses import replace

    from kust.tmin import dynamics as D
    from kust.tmin import solver as S

    leg, r = timed_elliptic
    sh = S.Shooter(S.Problem(leg, mode=D.MODE_TMIN, rtol=1e-11, atol=1e-11), param="tf")
    tf = sh.sc.tf
    f, J, ftf = sh.jacobian(np.array(r.z), tf, with_tau=True, dsp=1.0)
    assert np.max(np.abs(f)) < 1e-8  # the parameter reproduces the leg's own epoch
    h = 1e-5 * tf
    fd = (sh.residual(np.array(r.z), tf + h) - sh.residual(np.array(r.z), tf - h)) / (2 * h)
    np.testing.assert_allclose(ftf, fd, rtol=1e-5, atol=1e-9)
    assert abs(ftf[6]) == pytest.approx(1.0)  # d(t(Kf) - tf)/dtf = -1, the other rows through nothing else
    with pytest.raises(ValueError, match="time_mode 'fixed'"):
        S.Shooter(S.Problem(replace(leg, time_mode="free_tf")), param="tf")


def test_release_of_the_arrival_epoch_finds_the_knee_and_the_free_arrival_point(timed_elliptic):
    """From 7.93 d the fixed-epoch family, followed towards later arrival (T_min falls), first passes a
    local minimum of |p_t(Kf)| (the knee, ~8.4 d), and beyond it p_t(Kf) = 0 (the free-arrival optimum of
    this range, ~10.9 d, with the lower T_min of a long stay near L1)."""
    from dataclasses import replace

    from kust.tmin import dynamics as D
    from kust.tmin import solver as S
    from kust.tmin.model import DAY

    leg, r = timed_elliptic
    zk, tk, kind, pk, msg, n = S.release_arrival_time(leg, r.z, rtol=1e-10)
    assert kind == "knee", msg
    assert 8.0 * DAY < tk < 9.0 * DAY and n < 40
    at_knee = replace(leg, tf_s=tk)
    sh = S.Shooter(S.Problem(at_knee, mode=D.MODE_TMIN, rtol=1e-10, atol=1e-10), param="tf")
    assert np.max(np.abs(sh.residual(zk, sh.sc.tf))) < 1e-9
    assert zk[7] < r.z[7]  # later arrival, lower minimum thrust
    # |p_t| is locally smallest there: larger a quarter of a day on either side
    for d in (-0.25 * DAY, 0.25 * DAY):
        zn, ok, _, _ = S.newton(sh, zk, (tk + d) / sh.sc.tu, tol=1e-9)
        assert ok
        assert abs(sh.final_state(zn, (tk + d) / sh.sc.tu)[D.I_PT]) > abs(pk)
    # from beyond the knee the march reaches p_t(Kf) = 0: a solution of the free-arrival problem
    zb, ok, _, _ = S.newton(sh, zk, 9.5 * DAY / sh.sc.tu, tol=1e-9, max_iter=30)
    assert ok
    zf, tf, kind, pf, msg, n = S.release_arrival_time(replace(leg, tf_s=9.5 * DAY), zb, rtol=1e-10)
    assert kind == "free", msg
    free = S.Shooter(S.Problem(replace(leg, time_mode="free_tf"), rtol=1e-10, atol=1e-10))
    assert np.max(np.abs(free.residual(zf))) < 1e-9 and pf == pytest.approx(0.0, abs=1e-9)
    assert 10.0 * DAY < tf < 12.0 * DAY and zf[7] < zk[7]
    # and with nearest=True from the knee itself it stays there
    zk2, tk2, kind2, _, _, _ = S.release_arrival_time(at_knee, zk, rtol=1e-10, nearest=True)
    assert kind2 == "knee" and tk2 == pytest.approx(tk, abs=0.02 * DAY)


def test_transfer_time_guess_is_edelbaum_with_the_rocket_equation():
    # coplanar: dv = v0 - vf; at small dv the duration is m0 dv / T
    t = LU.transfer_time_guess(4902.8, 20000.0, 10000.0, 0.0, 1000.0, 1.0, 1e6)
    dv = math.sqrt(4902.8 / 10000.0) - math.sqrt(4902.8 / 20000.0)
    assert t == pytest.approx(1000.0 * dv * 1000.0, rel=1e-6)
    # a plane change adds to it
    assert LU.transfer_time_guess(4902.8, 20000.0, 10000.0, 0.2, 1000.0, 1.0, 34.3) > LU.transfer_time_guess(4902.8, 20000.0, 10000.0, 0.0, 1000.0, 1.0, 34.3)


def test_selenocentric_leg_of_the_first_example_from_eml1():
    """EML1 -> circular lunar orbit at T* = 0.2 N from the geocentric leg's mass at EML1 (933.4148 kg,
    ``test_geocentric_leg_of_the_first_example``): the paper's 20.02767 revolutions within 0.5 % (~60 s)."""
    from kust.tmin import dynamics as D
    from kust.tmin import solver as S
    from kust.tmin.model import DAY, MU_MOON

    prob = LU.LunarProblem(thrust_n=0.2)
    eml = LU.eml1_state()
    m_l1 = 933.4147572304522
    dL = LU.spiral_range_guess(MU_MOON, eml.selenocentric["a"], LU.target_orbit_mee(prob)[1], m_l1, 0.2)
    hist = []
    r0, r1, kind, pt = LU.solve_selenocentric_timed(prob, m_l1, dL, eml, history=hist)
    assert r1 is not None and r1.success, (r0.message, r1 and r1.message)
    assert kind == "knee" and abs(pt) < 1e-4
    assert r1.thrust_n == pytest.approx(0.2, abs=1e-9)
    assert r1.revs == pytest.approx(20.02767, rel=5e-3)
    # the paper's total 164.587 d less this geocentric leg's 132.258 d
    assert r1.duration_s / DAY == pytest.approx(164.587 - 132.258, rel=0.02)
    assert r1.final_mass_kg == pytest.approx(m_l1 - 0.2 * r1.duration_s / (3500 * 9.80665), rel=1e-9)
    leg = LU.selenocentric_leg(prob, r1.dL, m_l1, eml)
    from dataclasses import replace

    sh = S.Shooter(S.Problem(replace(leg, time_mode="fixed", tf_s=r1.tf_s), mode=D.MODE_TMIN, rtol=prob.rtol, atol=prob.rtol))
    assert np.max(np.abs(sh.residual(np.array(r1.z)))) < 1e-8
    # every stage is in the history (for the recording)
    stages = {h.stage.split(":")[0] for h in hist}
    assert {"selenocentric/timed", "selenocentric/arrival time", "selenocentric/range"} <= stages


def test_knee_followed_through_a_root_pair_that_folds_away():
    """Elliptic orbit with periselene at argp 270 deg, 0.7 N: on the secant towards T* a pair of
    free-arrival roots appears beside the knee, and the free-arrival range continuation folds before T*
    (2.8083 rev). The knee is then followed through the roots (``release_arrival_time(knee_sign=...)``)
    and the leg solves (~20 s)."""
    from kust.tmin.model import DAY, MU_MOON

    prob = LU.LunarProblem(thrust_n=0.7, target="elliptic", elliptic=(6000.0, 10000.0, 35.0, 10.0, 270.0))
    eml = LU.eml1_state()
    m_l1 = 931.3309390998417
    dL = LU.spiral_range_guess(MU_MOON, eml.selenocentric["a"], LU.target_orbit_mee(prob)[1], m_l1, 0.7)
    lines = []
    r0, r1, kind, pt = LU.solve_selenocentric_timed(prob, m_l1, dL, eml, log=lines.append)
    assert any("arrival free" in m for m in lines)  # the root pair was met on the way
    assert r1 is not None and r1.success and kind == "knee", lines
    assert r1.thrust_n == pytest.approx(0.7, abs=1e-9)
    assert 2.7 < r1.revs < 2.9 and 8.0 < r1.duration_s / DAY < 9.5
