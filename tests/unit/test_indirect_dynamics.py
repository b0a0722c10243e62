"""kust.indirect.dynamics: the state-costate equations, the control laws and the complex-step DOP853."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from kust.indirect import dynamics as D

Y0 = np.array([1.0, 0.1, 0.01, -0.05, 1.0, 0.02, 1.0, 0.3, -0.2, 0.1, 0.5, 0.4, -0.3])
H = 1e-30


def _f(law, beta, s):
    def f(t, y):
        out = np.zeros(D.NY, complex)
        D.rhs(y.astype(complex), law, complex(beta), complex(s), out)
        return out.real
    return f


def _ref(law, beta, s, y0, T):
    return solve_ivp(_f(law, beta, s), (0, T), y0, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]


def _flow_columns(law, beta, s, T, y0=Y0):
    Y = np.tile(y0.astype(complex), (D.NY + 2, 1))
    for c in range(D.NY):
        Y[c + 1, c] += 1j * H
    b = np.full(D.NY + 2, complex(beta))
    b[-1] += 1j * H
    sv = np.full(D.NY + 2, complex(s))
    Yf = np.empty_like(Y)
    na, nr, st = D.flow(Y, T, law, b, sv, 1e-12, 1e-13, 100000, Yf)
    assert st == 0 and na < 200
    return Yf


@pytest.mark.parametrize("law,beta,s", [(D.LAW_QUADRATIC, 0.0, 1.0), (D.LAW_ARCTAN, 1.2, 1.5), (D.LAW_LOGCOS, 0.9, 1.0)])
def test_flow_matches_an_independent_integration(law, beta, s):
    Yf = _flow_columns(law, beta, s, 2.0)
    assert np.abs(Yf[0].real - _ref(law, beta, s, Y0, 2.0)).max() < 1e-9


@pytest.mark.parametrize("law,beta,s", [(D.LAW_QUADRATIC, 0.0, 1.0), (D.LAW_ARCTAN, 1.2, 1.5), (D.LAW_LOGCOS, 0.9, 1.0)])
def test_complex_step_stm_and_parameter_derivative_match_central_differences(law, beta, s):
    T = 1.5
    Yf = _flow_columns(law, beta, s, T)
    phi = (Yf[1:D.NY + 1].imag / H).T
    dp = Yf[D.NY + 1].imag / H
    eps = 1e-6
    fd = np.empty((D.NY, D.NY))
    for c in range(D.NY):
        e = np.zeros(D.NY)
        e[c] = eps
        fd[:, c] = (_ref(law, beta, s, Y0 + e, T) - _ref(law, beta, s, Y0 - e, T)) / (2 * eps)
    assert np.abs(phi - fd).max() < 1e-6 * np.abs(fd).max()
    if law != D.LAW_QUADRATIC:
        fdp = (_ref(law, beta + eps, s, Y0, T) - _ref(law, beta - eps, s, Y0, T)) / (2 * eps)
        assert np.abs(dp - fdp).max() < 1e-6 * max(1.0, np.abs(fdp).max())
    else:
        assert np.all(dp == 0.0)  # the quadratic law has no beta


def test_backward_flow_returns_to_the_start():
    Yf = _flow_columns(D.LAW_ARCTAN, 1.0, 2.0, 1.0)
    back = np.empty((1, D.NY), complex)
    D.flow(Yf[:1].copy(), -1.0, D.LAW_ARCTAN, np.array([1.0 + 0j]), np.array([2.0 + 0j]), 1e-12, 1e-13, 100000, back)
    assert np.abs(back[0].real - Y0).max() < 1e-9


def test_bounded_law_never_exceeds_tmax_and_quadratic_is_its_limit():
    rng = np.random.default_rng(3)
    for _ in range(200):
        pv = rng.standard_normal(3) * 10 ** rng.uniform(-3, 4)
        m = rng.uniform(0.3, 1.0)
        tau, _ = D.throttle(*[complex(x) for x in pv], complex(m), D.LAW_ARCTAN, complex(np.pi / 2), complex(rng.uniform(1, 2.5)))
        assert 0.0 <= tau.real < 1.0
        taul, k = D.throttle(*[complex(x) for x in pv], complex(m), D.LAW_LOGCOS, complex(np.pi / 2), 1.0 + 0j)
        assert taul.real < m  # log-cos bounds the acceleration: T < Tmax m / m0
    # beta -> 0, s = 1: the arctan law is the quadratic law (same right-hand side)
    a = np.zeros(D.NY, complex)
    b = np.zeros(D.NY, complex)
    D.rhs(Y0.astype(complex), D.LAW_ARCTAN, 0j, 1.0 + 0j, a)
    D.rhs(Y0.astype(complex), D.LAW_QUADRATIC, 0j, 1.0 + 0j, b)
    assert np.allclose(a, b, rtol=1e-14, atol=0)


def test_thrust_newtons_units():
    y = Y0.copy()[None, :]
    T = D.thrust_newtons(y, D.LAW_QUADRATIC, 0.0, 1.0)
    rho = np.linalg.norm(Y0[10:13])
    assert np.linalg.norm(T) == pytest.approx(0.135 * rho * Y0[6], rel=1e-12)
    assert np.allclose(T[0] / np.linalg.norm(T[0]), Y0[10:13] / rho)
