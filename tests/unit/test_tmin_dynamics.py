"""Canonical system of the Tmin/OM problems in K: consistency with H, closed forms, first integral, Kepler."""

import math

import numpy as np
import pytest

from kust.tmin import dynamics as D

from test_tmin_cdual import _fake_model  # noqa: E402  (same directory on sys.path under pytest's rootdir layout)

H = 1e-30


def _state(seed, tmin=True):
    rng = np.random.default_rng(seed)
    y = np.zeros(D.NY, dtype=complex)
    y[:8] = [rng.uniform(0.8, 1.5), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3),
             rng.uniform(-0.3, 0.3), rng.uniform(-1, 1), rng.uniform(0.8, 1.0), rng.uniform(5, 80)]
    y[8:16] = rng.normal(size=8) * 0.3
    y[D.I_PM] = -abs(y[D.I_PM])
    y[D.I_THR] = 0.03 if tmin else 0.0
    return y, rng.uniform(-3, 3)


@pytest.mark.parametrize("mode", [D.MODE_TMIN, D.MODE_OM])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_rhs_is_the_canonical_system_of_H(mode, seed):
    par, eph = _fake_model()
    par[2] = mode
    y, K = _state(seed, mode == D.MODE_TMIN)
    out = np.zeros(D.NY, dtype=complex)
    D.rhs(y, K, 1.0 + 0j, par, eph, out)
    for j in range(D.NY):
        yy = y.copy()
        yy[j] += 1j * H
        dH = D.hamiltonian(yy, complex(K), 1.0 + 0j, par, eph).imag / H
        if 8 <= j < 16:  # dx/dK = dH/dp
            assert out[j - 8].real == pytest.approx(dH, rel=1e-10, abs=1e-13), j
        elif j < 8:  # dp/dK = -dH/dx
            assert out[j + 8].real == pytest.approx(-dH, rel=1e-8, abs=1e-11), j
        elif j == D.I_THR and mode == D.MODE_TMIN:
            assert out[D.I_PTHR].real == pytest.approx(-dH, rel=1e-10, abs=1e-13)


@pytest.mark.parametrize("seed", [4, 5])
def test_closed_forms_of_the_seed(seed):
    """Seed eq. (8) for p_T, dp_m/dK = T k1 k2 A1/m^2 and dt/dK = k1."""
    par, eph = _fake_model()
    y, K = _state(seed)
    out = np.zeros(D.NY, dtype=complex)
    D.rhs(y, K, 1.0 + 0j, par, eph, out)
    yr = y.real
    p, ex, ey, ix, iy, lk, m = yr[:7]
    pp, pex, pey, pix, piy, plk, pm = yr[8:15]
    T = yr[D.I_THR]
    c = par[1]
    L = K + lk
    q = 1 + ex * math.cos(L) + ey * math.sin(L)
    s2 = 1 + ix * ix + iy * iy
    xi = ix * math.sin(L) - iy * math.cos(L)
    k1 = (p / q) ** 2 / math.sqrt(p)
    k2 = math.sqrt(p) / q
    At = 2 * p * pp + ((q + 1) * math.cos(L) + ex) * pex + ((q + 1) * math.sin(L) + ey) * pey
    Ar = q * (math.sin(L) * pex - math.cos(L) * pey)
    An1 = xi * (-ey * pex + ex * pey + plk - T * T / 2) + s2 / 2 * (math.cos(L) * pix + math.sin(L) * piy)
    A1 = math.sqrt(Ar**2 + At**2 + An1**2)
    a0, _, _ = D.perturbation_at(y, complex(K), par, eph)
    en = np.array([2 * iy, -2 * ix, 1 - ix * ix - iy * iy]) / s2
    apn = float(np.dot(en, a0.real))
    dpT = T + k1 * pm / c + k1 * k2 * ((-A1 + xi * T * T * An1 / A1) / m + xi * T * apn)
    assert out[D.I_PTHR].real == pytest.approx(dpT, rel=1e-10)
    assert out[D.I_PM].real == pytest.approx(T * k1 * k2 * A1 / m**2, rel=1e-10)
    assert out[D.I_T].real == pytest.approx(k1, rel=1e-14)
    assert out[D.I_M].real == pytest.approx(-k1 * T / c, rel=1e-14)


@pytest.mark.parametrize("mode", [D.MODE_TMIN, D.MODE_OM])
def test_H_plus_pLK_is_a_first_integral_with_perturbations(mode):
    par, eph = _fake_model()
    par[2] = mode
    y, _ = _state(7, mode == D.MODE_TMIN)
    y[8:16] *= 0.05 if mode == D.MODE_TMIN else 0.002
    y[D.I_PM] = -0.01
    kf = 4 * math.pi
    rec = np.zeros((20000, 1 + D.NY))
    yf, na, nr, st = D.integrate(y, complex(kf), 1.0 + 0j, par, eph, 1e-12, 1e-12, 1e-3, 200000, True, rec)
    assert st == 0 and na > 20
    vals = []
    for k in range(0, na + 1, max(1, na // 25)):
        yk = rec[k, 1:].astype(complex)
        vals.append(D.hamiltonian(yk, complex(kf * rec[k, 0]), 1.0 + 0j, par, eph).real + yk[D.I_PLK].real)
    vals = np.array(vals)
    assert np.ptp(vals) < 1e-9 * max(1.0, np.max(np.abs(vals)))
    # and it is not conserved trivially: H alone changes
    h_alone = [D.hamiltonian(rec[k, 1:].astype(complex), complex(kf * rec[k, 0]), 1.0 + 0j, par, eph).real for k in (0, na)]
    assert abs(h_alone[1] - h_alone[0]) > 1e-6


def test_unperturbed_ballistic_arc_is_kepler():
    """Zero thrust, no perturbations: elements constant, K = true longitude, t(K) = Kepler time."""
    par = np.array([1.0, 8.0, 0.0, 0.0, 0.0, 1.0, 0])
    eph = np.zeros((1, 2, 6))
    p, ex, ey = 1.2, 0.3, -0.1
    y = np.zeros(D.NY, dtype=complex)
    y[:8] = [p, ex, ey, 0.1, 0.2, 0.4, 1.0, 0.0]
    kf = 2 * math.pi * 3 + 1.0
    yf, na, nr, st = D.integrate(y, complex(kf), 0j, par, eph, 1e-12, 1e-12, 1e-3, 100000, False, np.zeros((1, 19)))
    assert st == 0
    np.testing.assert_allclose(yf[:7].real, y[:7].real, rtol=0, atol=1e-13)
    # Kepler time from true longitude 0.4 to 0.4 + kf
    e = math.hypot(ex, ey)
    a = p / (1 - e * e)
    lp = math.atan2(ey, ex)

    def mean_anomaly(L):
        nu = L - lp
        E = 2 * math.atan(math.sqrt((1 - e) / (1 + e)) * math.tan(nu / 2))
        M = E - e * math.sin(E)
        return M + 2 * math.pi * math.floor((nu + math.pi) / (2 * math.pi))

    dt = (mean_anomaly(0.4 + kf) - mean_anomaly(0.4)) * a**1.5
    assert yf[D.I_T].real == pytest.approx(dt, rel=1e-9)


def test_integration_stops_when_it_leaves_the_ephemeris_table():
    """Past the table's last epoch the perturbations would be an extrapolated cubic: status 4, at once."""
    par, eph = _fake_model()  # table epochs 0 .. 99.75
    par[2] = D.MODE_OM
    y = np.zeros(D.NY, dtype=complex)
    y[:8] = [1.0, 0.05, 0.0, 0.1, 0.0, 0.0, 1.0, 5.0]
    yf, na, nr, st = D.integrate(y, complex(40 * math.pi), 1.0 + 0j, par, eph, 1e-10, 1e-10, 1e-3, 100000, False, np.zeros((1, 19)))
    assert st == 4
    assert 99.75 < yf[D.I_T].real < 99.75 + 2.0  # stopped within a step of the table's end
    assert na < 1000
    # with the perturbations scaled to zero the table is not read, and the arc may leave it
    yf, na, nr, st = D.integrate(y, complex(40 * math.pi), 0j, par, eph, 1e-10, 1e-10, 1e-3, 100000, False, np.zeros((1, 19)))
    assert st == 0 and yf[D.I_T].real > 99.75
    # the same arc inside the table integrates to the end
    yf, na, nr, st = D.integrate(y, complex(4 * math.pi), 1.0 + 0j, par, eph, 1e-10, 1e-10, 1e-3, 100000, False, np.zeros((1, 19)))
    assert st == 0 and yf[D.I_T].real < 99.75


def test_integration_stops_on_an_escape_the_angle_cannot_follow():
    """A hyperbolic arc driven past its asymptote (q -> 0, dt/dK -> inf): status 5 after a few steps,
    not max_steps of ever smaller ones."""
    par = np.array([1.0, 8.0, 0.0, 0.0, 0.0, 1.0, 0])
    y = np.zeros(D.NY, dtype=complex)
    y[:8] = [1.0, 1.5, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]  # q = 0 at L = acos(-2/3) = 2.30 rad
    yf, na, nr, st = D.integrate(y, complex(3.0), 0j, par, np.zeros((1, 2, 6)), 1e-10, 1e-10, 1e-3, 100000, False, np.zeros((1, 19)))
    assert st == 5
    assert na + nr < 1000
    assert np.all(np.isfinite(yf.real))
