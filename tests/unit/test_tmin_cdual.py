"""The complex-dual number type (CDNAD) and the dual-number perturbation derivatives."""

import cmath
import math

import numpy as np
import pytest

from kust.tmin import cdual as cd
from kust.tmin import dynamics as D
from kust.tmin.cdual import CDual


def f_scalar(x):
    return cd.sin(x) * cd.exp(x / 3.0) + cd.sqrt(1.0 + x * x) / (2.0 + cd.cos(x)) - x**3 + cd.log(2.0 + x)


def f_ref(x):
    return math.sin(x) * math.exp(x / 3) + math.sqrt(1 + x * x) / (2 + math.cos(x)) - x**3 + math.log(2 + x)


def test_arithmetic_rules():
    a, b = CDual(2.0, 3.0), CDual(5.0, -1.0)
    assert (a + b).a == 7 and (a + b).b == 2
    assert (a - b).a == -3 and (a - b).b == 4
    assert (a * b).a == 10 and (a * b).b == 2 * -1 + 3 * 5
    q = a / b
    assert q.a == pytest.approx(0.4) and q.b == pytest.approx((3 * 5 - 2 * -1) / 25)
    assert (2.0 - a).a == 0 and (2.0 - a).b == -3
    assert (1.0 / a).b == pytest.approx(-3 / 4)
    assert (a**2).b == pytest.approx(12.0)
    assert (-a).b == -3


@pytest.mark.parametrize("x", [-0.7, 0.3, 1.9])
def test_first_derivative_vs_finite_difference_and_complex_step(x):
    d_dual = cd.derivative(f_scalar, x)
    h = 1e-6
    d_fd = (f_ref(x + h) - f_ref(x - h)) / (2 * h)
    d_cs = f_scalar(complex(x, 1e-30)).imag / 1e-30
    assert d_dual.real == pytest.approx(d_fd, rel=1e-8)
    assert d_dual.real == pytest.approx(d_cs, rel=1e-13)
    assert abs(d_dual.imag) == 0.0


@pytest.mark.parametrize("x", [-0.7, 0.3, 1.9])
def test_second_derivative_mixed_complex_dual(x):
    d2 = cd.second_derivative(f_scalar, x)
    h = 1e-4
    d2_fd = (f_ref(x + h) - 2 * f_ref(x) + f_ref(x - h)) / h**2
    assert d2 == pytest.approx(d2_fd, rel=1e-5)
    # and against the complex step of the dual derivative taken by finite differences
    h1 = 1e-6
    d2_fd2 = (cd.derivative(f_scalar, x + h1) - cd.derivative(f_scalar, x - h1)).real / (2 * h1)
    assert d2 == pytest.approx(d2_fd2, rel=1e-7)


def test_numba_pair_functions_agree_with_class():
    x = 0.37 + 0.0j
    v1, d1 = cd.d_mul(*cd.d_sin(x, 1.0 + 0j), *cd.d_sqrt(x + 1.0, 1.0 + 0j))
    ref = cd.sin(CDual(x, 1.0)) * cd.sqrt(CDual(x, 1.0) + 1.0)
    assert v1 == pytest.approx(ref.a) and d1 == pytest.approx(ref.b)
    v2, d2 = cd.d_div(*cd.d_cos(x, 1.0 + 0j), *cd.d_pow(x, 1.0 + 0j, 1.5))
    ref2 = cd.cos(CDual(x, 1.0)) / CDual(x, 1.0) ** 1.5
    assert v2 == pytest.approx(ref2.a) and d2 == pytest.approx(ref2.b)


def _fake_model():
    n = 400
    eph = np.zeros((2, n, 6))
    tt = np.arange(n) * 0.25
    eph[0, :, 0] = 60 * np.cos(0.02 * tt)
    eph[0, :, 1] = 60 * np.sin(0.02 * tt)
    eph[0, :, 2] = 5.0
    eph[0, :, 3] = -1.2 * np.sin(0.02 * tt)
    eph[0, :, 4] = 1.2 * np.cos(0.02 * tt)
    eph[1, :, 0] = 2000.0
    eph[1, :, 1] = 300.0 + 0.1 * tt
    eph[1, :, 4] = 0.1
    par = np.array([1.0, 8.0, 1.0, 2e-3, 0.0, 0.25, 2, 0.012, 300.0])
    return par, eph


def test_perturbation_derivatives_by_dual_numbers_vs_fd_and_complex_step():
    par, eph = _fake_model()
    r = np.array([1.3, -0.4, 0.25], dtype=complex)
    t = 17.3 + 0j
    a0, G, at = D.accel_jacobian(r, t, par, eph)
    h = 1e-30
    for j in range(3):
        rr = r.copy()
        rr[j] += 1j * h
        a_cs, _ = D.accel_dual(rr, np.zeros(3, complex), t, 0j, par, eph)
        np.testing.assert_allclose(G[:, j].real, a_cs.imag / h, rtol=1e-12, atol=1e-15)
        d = 1e-6
        rp, rm = r.copy(), r.copy()
        rp[j] += d
        rm[j] -= d
        ap, _ = D.accel_dual(rp, np.zeros(3, complex), t, 0j, par, eph)
        am, _ = D.accel_dual(rm, np.zeros(3, complex), t, 0j, par, eph)
        np.testing.assert_allclose(G[:, j].real, ((ap - am) / (2 * d)).real, rtol=1e-6, atol=1e-10)
    a_cs, _ = D.accel_dual(r, np.zeros(3, complex), t + 1j * h, 0j, par, eph)
    np.testing.assert_allclose(at.real, a_cs.imag / h, rtol=1e-12, atol=1e-18)
    # the Jacobian of a sum of point-mass and J2 fields is symmetric (a potential's Hessian)
    np.testing.assert_allclose(G.real, G.real.T, rtol=1e-12, atol=1e-15)
