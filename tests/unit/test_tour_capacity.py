"""The thrust capacity check: hand-checkable chains, a leg built to fail it, the required thrust."""

import math

import numpy as np
import pytest

from kust import constants as C
from kust.tour import capacity as K
from kust.tour.bush import Branch


def test_leg_capacity_is_the_rocket_equation_at_constant_thrust():
    # 0.135 N for 0.8 * 100 days from 1000 kg: m_dot = T / c, dv = c ln(m0 / (m0 - m_dot t))
    t = 0.8 * 100 * C.DAY
    burnt = 0.135 / (C.GTOC4_C_KMS * 1000.0) * t
    want = C.GTOC4_C_KMS * math.log(1000.0 / (1000.0 - burnt))
    assert K.leg_capacity(100.0, 1000.0, 0.135, 0.8) == pytest.approx(want, rel=1e-12)
    assert want == pytest.approx(0.135 * t / 1000.0 / 1000.0, rel=0.02)  # ~0.93 km/s, nearly linear
    assert np.isinf(K.leg_capacity(1e6, 1000.0, 0.135, 1.0))  # the propellant runs out first


def test_greedy_sharing_of_impulses_over_neighbouring_legs():
    # a leg of ~0.1 km/s: the impulses below change the mass by < 1 %, so capacities stay within 1 %
    cap = float(K.leg_capacity(50.0, 1000.0, 0.023, 1.0))
    assert 0.09 < cap < 0.11
    # two legs, one inner impulse of 1.5 leg capacities: half goes before, half after -> fits
    ex, _ = K.chain_excess(np.zeros(1), np.array([[1.5 * cap]]), np.array([[50.0, 50.0]]), np.array([1000.0]), 0.023, 1.0)
    assert ex[0] == 0.0
    # 2.5 leg capacities cannot fit on two legs
    ex, _ = K.chain_excess(np.zeros(1), np.array([[2.5 * cap]]), np.array([[50.0, 50.0]]), np.array([1000.0]), 0.023, 1.0)
    assert ex[0] == pytest.approx(0.5 * cap, rel=0.03)
    # the launch excess only fits on the first leg: 1.2 capacities there fail even with an empty second leg
    ex, _ = K.chain_excess(np.array([1.2 * cap]), np.array([[0.0]]), np.array([[50.0, 50.0]]), np.array([1000.0]), 0.023, 1.0)
    assert ex[0] == pytest.approx(0.2 * cap, rel=0.03)
    # the rendezvous impulse only on the last leg
    ex, _ = K.chain_excess(np.zeros(1), np.array([[0.0]]), np.array([[50.0, 50.0]]), np.array([1000.0]), 0.023, 1.0, last_dv=np.array([1.1 * cap]))
    assert ex[0] == pytest.approx(0.1 * cap, rel=0.03)


def _branch(legs, dvs, vinf=3.0):
    epochs = tuple(59000.0 + np.concatenate([[0.0], np.cumsum(legs)]))
    k = len(legs)
    return Branch(tuple(f"B{i}" for i in range(k)), epochs, (vinf, 0.0, 0.0), tuple(dvs), tuple((0.0, 0.0, 0.0) for _ in range(k)))


def test_a_leg_built_to_fail_the_check():
    # 2.5 km/s at a flyby between two 45-day legs: a 0.135 N engine at 80 % delivers ~0.33 km/s per such leg
    bad = _branch([40.0, 45.0, 45.0], [0.1, 2.5])
    good = _branch([40.0, 45.0, 45.0], [0.1, 0.4])
    ex = K.branch_excess([bad, good], 0.135, 0.8)
    assert ex[0] > 1.5 and ex[1] == 0.0
    # the same impulse between two 400-day legs fits
    assert K.branch_excess([_branch([40.0, 400.0, 400.0], [0.1, 2.5])], 0.135, 0.8)[0] == 0.0
    t_req = K.required_thrust(bad, 0.8)
    assert t_req > 0.135 * 3
    assert K.branch_excess([bad], t_req * 1.001, 0.8)[0] == 0.0 and K.branch_excess([bad], t_req * 0.99, 0.8)[0] > 0.0
    assert K.required_thrust(good, 0.8) < 0.135
