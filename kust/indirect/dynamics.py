"""Heliocentric two-body motion with thrust, its costates, the control laws, and a compiled DOP853.

Scaled units (every unknown of the boundary-value problem is O(1)): length DU = 1 AU, time
TU = sqrt(AU^3 / mu_sun) (58.13 d), velocity DU/TU (29.78 km/s), mass m0 = 1500 kg. In these units
mu = 1, the engine's largest acceleration at m0 is ``AMAX`` and the mass flow at full thrust is ``KMDOT``.

The state y (13) is (r, v, m, p_r, p_v). With the primer p_v, rho = |p_v| and chi = rho m / m0
(Grigoriev & Zapletin 2009), the throttle tau = T / Tmax of each law is

- ``LAW_QUADRATIC``: tau = chi (the energy-optimal law of the quadratic functional, int T^2/m^2 dt,
  normalised so that the acceleration is AMAX p_v whatever the mass);
- ``LAW_ARCTAN``: tau = arctan(beta chi^s) / beta with beta = 1/gamma. beta -> 0, s = 1 is the quadratic
  law; beta = pi/2 (gamma = 2/pi) guarantees tau < 1, i.e. T < Tmax; s from 1 to 2.5 sharpens it towards
  bang-bang;
- ``LAW_LOGCOS``: the acceleration AMAX arctan(beta rho) / beta, the optimal law of the log-cos functional
  int -ln cos(T m0 / (m Tmax gamma)) dt of the same authors' later work: bounded acceleration (T <= Tmax m/m0).

Thrust points along p_v, the mass flows at m' = -KMDOT tau, and the costates follow
p_r' = p_v / r^3 - 3 r (r . p_v) / r^5, p_v' = -p_r (the gravity part of the Hamiltonian; the thrust term
depends on neither r nor v, so these equations hold for every law).

``flow`` integrates a batch of complex columns of the same arc with one step-size sequence, decided on the
real part of column 0: column c of the result is then the exact derivative of the discrete solution along
the complex perturbation of column c (complex step, no truncation error), which gives the arc's state
transition matrix and the derivative in the continuation parameter in one integration.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import constants as C
from .. import dop853 as _dp

DU_KM = C.AU
TU_S = math.sqrt(C.AU**3 / C.MU_SUN)
VU_KMS = DU_KM / TU_S
TU_DAYS = TU_S / C.DAY
ACC_KMS2 = DU_KM / TU_S**2
M0_KG = C.GTOC4_M0_KG
AMAX = C.GTOC4_TMAX_N / M0_KG * 1e-3 / ACC_KMS2
"""Largest thrust acceleration at m0, scaled."""
KMDOT = C.GTOC4_TMAX_N * TU_S / (M0_KG * C.GTOC4_C_KMS * 1e3)
"""Mass flow at full thrust, scaled (m0 per TU)."""

NY = 13
LAW_QUADRATIC, LAW_ARCTAN, LAW_LOGCOS = 0, 1, 2
LAWS = {"quadratic": LAW_QUADRATIC, "arctan": LAW_ARCTAN, "logcos": LAW_LOGCOS}

_A, _B, _C, _E3, _E5 = _dp.A, _dp.B, _dp.C, _dp.E3, _dp.E5
NSTAGE = _dp.N_STAGES


@njit(cache=True, error_model="numpy")
def throttle(pv0, pv1, pv2, m, law, beta, s):
    """(tau, k) with tau = T/Tmax and the thrust acceleration k p_v (complex allowed)."""
    rho2 = pv0 * pv0 + pv1 * pv1 + pv2 * pv2
    if law == LAW_QUADRATIC:
        rho = np.sqrt(rho2)
        return rho * m, AMAX + 0.0 * m
    rho = np.sqrt(rho2)
    if rho == 0.0:  # no primer: no thrust (the limit of each law; k only scales a zero vector)
        return 0.0 * m, AMAX + 0.0 * m
    if law == LAW_ARCTAN:
        chi = rho * m
        x = chi if s == 1.0 else np.exp(s * np.log(chi))
        bx = beta * x
        if abs(beta) < 1e-8:
            tau = x * (1.0 - bx * bx / 3.0)
        else:
            tau = np.arctan(bx) / beta
        return tau, AMAX * tau / (m * rho)
    # log-cos: bounded acceleration AMAX atan(beta rho)/beta
    br = beta * rho
    if abs(beta) < 1e-8:
        acc = rho * (1.0 - br * br / 3.0)
    else:
        acc = np.arctan(br) / beta
    return acc * m, AMAX * acc / rho


@njit(cache=True, error_model="numpy")
def rhs(y, law, beta, s, out):
    """dy/dt of the state and costates (13, complex allowed)."""
    x, yy, z = y[0], y[1], y[2]
    r2 = x * x + yy * yy + z * z
    rn = np.sqrt(r2)
    r3 = r2 * rn
    r5 = r3 * r2
    pv0, pv1, pv2 = y[10], y[11], y[12]
    tau, k = throttle(pv0, pv1, pv2, y[6], law, beta, s)
    out[0] = y[3]
    out[1] = y[4]
    out[2] = y[5]
    out[3] = -x / r3 + k * pv0
    out[4] = -yy / r3 + k * pv1
    out[5] = -z / r3 + k * pv2
    out[6] = -KMDOT * tau
    rp = 3.0 * (x * pv0 + yy * pv1 + z * pv2) / r5
    out[7] = pv0 / r3 - x * rp
    out[8] = pv1 / r3 - yy * rp
    out[9] = pv2 / r3 - z * rp
    out[10] = -y[7]
    out[11] = -y[8]
    out[12] = -y[9]


@njit(cache=True, error_model="numpy")
def flow(Y0, dt, law, beta, s, rtol, atol, max_steps, Yf):
    """Integrate columns Y0 (ncol, 13) complex over a duration dt (scaled, > 0 or < 0) with one step sequence.

    beta, s: (ncol,) complex law parameters of each column. Yf receives the final columns. Returns
    (n_accepted, n_rejected, status): 0 ok, 1 too many steps, 2 step underflow, 3 non-finite state.
    """
    A, B, Cc, E3, E5 = _A, _B, _C, _E3, _E5
    ncol = Y0.shape[0]
    n = NY
    y = Y0.copy()
    K = np.empty((NSTAGE + 1, ncol, n), dtype=np.complex128)
    ytmp = np.empty(n, dtype=np.complex128)
    ynew = np.empty((ncol, n), dtype=np.complex128)
    for c in range(ncol):
        rhs(y[c], law, beta[c], s[c], K[0, c])
    if dt == 0.0:
        for c in range(ncol):
            for i in range(n):
                Yf[c, i] = y[c, i]
        return 0, 0, 0
    sign = 1.0 if dt > 0 else -1.0
    T = abs(dt)
    t = 0.0
    h = min(0.05, T)
    nacc = 0
    nrej = 0
    status = 0
    f0 = K[0].copy()
    while t < T:
        if nacc + nrej >= max_steps:
            status = 1
            break
        if h < 1e-13 * max(1.0, T):
            status = 2
            break
        last = False
        if t + h >= T:
            h = T - t
            last = True
        hs = h * sign
        for c in range(ncol):
            for i in range(n):
                K[0, c, i] = f0[c, i]
        for st in range(1, NSTAGE):
            for c in range(ncol):
                for i in range(n):
                    acc = 0.0 + 0.0j
                    for j in range(st):
                        acc += A[st, j] * K[j, c, i]
                    ytmp[i] = y[c, i] + hs * acc
                rhs(ytmp, law, beta[c], s[c], K[st, c])
        for c in range(ncol):
            for i in range(n):
                acc = 0.0 + 0.0j
                for j in range(NSTAGE):
                    acc += B[j] * K[j, c, i]
                ynew[c, i] = y[c, i] + hs * acc
            rhs(ynew[c], law, beta[c], s[c], K[NSTAGE, c])
        e5 = 0.0
        e3 = 0.0
        finite = True
        for i in range(n):
            sc = atol + rtol * max(abs(y[0, i].real), abs(ynew[0, i].real))
            a5 = 0.0
            a3 = 0.0
            for j in range(NSTAGE + 1):
                a5 += E5[j] * K[j, 0, i].real
                a3 += E3[j] * K[j, 0, i].real
            e5 += (a5 / sc) ** 2
            e3 += (a3 / sc) ** 2
            if not math.isfinite(ynew[0, i].real):
                finite = False
        if not finite:
            h *= 0.2
            nrej += 1
            continue
        if e5 == 0.0 and e3 == 0.0:
            err = 0.0
        else:
            err = h * e5 / math.sqrt((e5 + 0.01 * e3) * n)
        if err <= 1.0:
            t = T if last else t + h
            for c in range(ncol):
                for i in range(n):
                    y[c, i] = ynew[c, i]
                    f0[c, i] = K[NSTAGE, c, i]
            nacc += 1
            fac = 10.0 if err == 0.0 else min(10.0, 0.9 * err ** (-1.0 / 8.0))
            if not last:
                h = min(h * fac, 0.5)
        else:
            nrej += 1
            h *= max(0.2, 0.9 * err ** (-1.0 / 8.0))
    for c in range(ncol):
        for i in range(n):
            Yf[c, i] = y[c, i]
    return nacc, nrej, status


@njit(cache=True, error_model="numpy")
def sample(y0, ts, law, beta, s, rtol, atol, max_steps, out):
    """Real trajectory from y0 at ts[0] through the increasing epochs ts (scaled): out[k] = y(ts[k]).

    Integrates from one epoch to the next (each piece with the same tolerances). Returns the status of the
    first failing piece, or 0."""
    Y = np.empty((1, NY), dtype=np.complex128)
    Yf = np.empty((1, NY), dtype=np.complex128)
    b = np.empty(1, dtype=np.complex128)
    sv = np.empty(1, dtype=np.complex128)
    b[0] = beta
    sv[0] = s
    for i in range(NY):
        Y[0, i] = y0[i]
        out[0, i] = y0[i].real
    for k in range(1, ts.shape[0]):
        _, _, st = flow(Y, ts[k] - ts[k - 1], law, b, sv, rtol, atol, max_steps, Yf)
        if st != 0:
            return st
        for i in range(NY):
            Y[0, i] = Yf[0, i]
            out[k, i] = Yf[0, i].real
    return 0


def thrust_newtons(y, law, beta, s):
    """Thrust vector (n, 3) in newtons along the rows y (n, 13) of a sampled trajectory (real)."""
    y = np.asarray(y, dtype=float)
    pv = y[:, 10:13]
    rho = np.linalg.norm(pv, axis=1)
    tau = np.empty(len(y))
    for k in range(len(y)):
        tau[k] = throttle(complex(pv[k, 0]), complex(pv[k, 1]), complex(pv[k, 2]), complex(y[k, 6]), law,
                          complex(beta), complex(s))[0].real
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where(rho[:, None] > 0, pv / rho[:, None], 0.0)
    return C.GTOC4_TMAX_N * tau[:, None] * e
