"""Closed-form checks of the Tmin machinery (docs/tmin_models.md).

Quasi-circular coplanar spiral under tangential thrust, unperturbed, many revolutions: the speed obeys
dv/dt = -T/m (circular orbits, v = sqrt(mu/r)) and the longitude dL/dt = v^3/mu. With the mass flow
m = m0 - T t/c, v(t) = v0 + c ln(1 - T t/(m0 c)), so the angular range of the transfer from v0 to vf is
dL(T) = int_0^tf v^3/mu dt with v(tf) = vf; T_min is the T that gives the required dL.
"""

from __future__ import annotations

import math

from scipy.integrate import quad
from scipy.optimize import brentq


def spiral_range(thrust_n, mu, r0, rf, m0, c):
    """Angular range (rad) of the tangential-thrust circle-to-circle spiral r0 -> rf (km, km/s, kg, N)."""
    v0, vf = math.sqrt(mu / r0), math.sqrt(mu / rf)
    acc = thrust_n / 1000.0  # kg km/s^2
    tf = (m0 * c / acc) * (1.0 - math.exp(-(v0 - vf) / c)) if vf < v0 else (m0 * c / acc) * (1.0 - math.exp((vf - v0) / c))
    sgn = 1.0 if vf < v0 else -1.0

    def v(t):
        return v0 + sgn * c * math.log(1.0 - acc * t / (m0 * c))

    return quad(lambda t: v(t) ** 3 / mu, 0.0, tf, limit=200, epsabs=0.0, epsrel=1e-12)[0]


def spiral_tmin(mu, r0, rf, dL, m0, c):
    """T_min (N) of the spiral with angular range dL (rad); c -> inf gives m0 (v0^4 - vf^4)/(4 mu dL)."""
    v0, vf = math.sqrt(mu / r0), math.sqrt(mu / rf)
    t_inf = m0 * abs(v0**4 - vf**4) / (4.0 * mu * dL) * 1000.0
    return brentq(lambda T: spiral_range(T, mu, r0, rf, m0, c) - dL, 0.2 * t_inf, 5.0 * t_inf, xtol=1e-14, rtol=1e-13)
