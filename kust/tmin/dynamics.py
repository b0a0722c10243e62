"""Compiled core: perturbations, the Tmin / OM Hamiltonians in K, the canonical system, DOP853.

Everything here works in the scaled units of one leg (mu = 1, length unit DU, time unit
TU = sqrt(DU^3/mu)); ``solver`` does the scaling. Arrays are complex128 throughout so that the whole
integration can be run with complex-step perturbed inputs (the outer derivative of CDNAD); step-size
control uses real parts only, so every perturbed copy takes the same steps as the nominal one.

State vector y (18):
    0 p, 1 e_x, 2 e_y, 3 i_x, 4 i_y, 5 L_K, 6 m, 7 t,
    8..15 their costates (p_p, p_ex, p_ey, p_ix, p_iy, p_LK, p_m, p_t), 16 T, 17 p_T.
The independent variable of the integrator is s in [0, 1], K = K_f s (so K_f may be complex too).

Parameter vector ``par`` (float64):
    0 mu, 1 c (exhaust velocity), 2 mode (0 = OM energy-optimal, 1 = Tmin), 3 J2 R^2 of the central
    body (0 = none), 4 first epoch of the ephemeris table, 5 its spacing, 6 number of third bodies nb,
    7..7+nb their mu.
``eph`` (nb, n, 6): third-body position and velocity relative to the central body at the table epochs.

Equations: Ivanyukhin, Petukhov & Sung (2022), eq. (1), (5)-(10) (their typos fixed); OM
Hamiltonian of section 1.3. Costate right-hand sides -dH/dx come from dual-number passes through H
(the perturbing acceleration's own derivatives from ``accel_dual``, i.e. CDNAD).
"""

from __future__ import annotations

import cmath
import math

import numpy as np
from numba import njit, prange

from .. import dop853 as _dp

NY = 18
I_P, I_EX, I_EY, I_IX, I_IY, I_LK, I_M, I_T = range(8)
I_PP, I_PEX, I_PEY, I_PIX, I_PIY, I_PLK, I_PM, I_PT = range(8, 16)
I_THR, I_PTHR = 16, 17
MODE_OM, MODE_TMIN = 0, 1

_SEED_IDX_TMIN = np.array([I_P, I_EX, I_EY, I_IX, I_IY, I_LK, I_M, I_T, I_THR])
_SEED_IDX_OM = np.array([I_P, I_EX, I_EY, I_IX, I_IY, I_LK, I_T])


def _seeds(idx):
    out = np.zeros((len(idx), NY), dtype=np.complex128)
    for j, k in enumerate(idx):
        out[j, k] = 1.0
    return out


_SEEDS_TMIN = _seeds(_SEED_IDX_TMIN)
_SEEDS_OM = _seeds(_SEED_IDX_OM)


# --------------------------------------------------------------------------------------------------
# ephemeris interpolation and perturbing accelerations


@njit(cache=True, error_model="numpy")
def ephem_eval(eph, b, t, t0, h):
    """Cubic Hermite interpolation of body b at (complex) time t: position and its time derivative (arrays)."""
    px, py, pz, vx, vy, vz = ephem_eval6(eph, b, t, t0, h)
    pos = np.empty(3, dtype=np.complex128)
    vel = np.empty(3, dtype=np.complex128)
    pos[0], pos[1], pos[2] = px, py, pz
    vel[0], vel[1], vel[2] = vx, vy, vz
    return pos, vel


@njit(cache=True, error_model="numpy")
def ephem_eval6(eph, b, t, t0, h):
    """As ``ephem_eval``, six scalars (no allocation)."""
    n = eph.shape[1]
    u = (t.real - t0) / h
    k = int(math.floor(u))
    if k < 0:
        k = 0
    if k > n - 2:
        k = n - 2
    s = (t - (t0 + k * h)) / h
    s2 = s * s
    s3 = s2 * s
    h00 = 2 * s3 - 3 * s2 + 1
    h10 = (s3 - 2 * s2 + s) * h
    h01 = -2 * s3 + 3 * s2
    h11 = (s3 - s2) * h
    g00 = (6 * s2 - 6 * s) / h
    g10 = 3 * s2 - 4 * s + 1
    g01 = (-6 * s2 + 6 * s) / h
    g11 = 3 * s2 - 2 * s
    e0 = eph[b, k]
    e1 = eph[b, k + 1]
    px = h00 * e0[0] + h10 * e0[3] + h01 * e1[0] + h11 * e1[3]
    py = h00 * e0[1] + h10 * e0[4] + h01 * e1[1] + h11 * e1[4]
    pz = h00 * e0[2] + h10 * e0[5] + h01 * e1[2] + h11 * e1[5]
    vx = g00 * e0[0] + g10 * e0[3] + g01 * e1[0] + g11 * e1[3]
    vy = g00 * e0[1] + g10 * e0[4] + g01 * e1[1] + g11 * e1[4]
    vz = g00 * e0[2] + g10 * e0[5] + g01 * e1[2] + g11 * e1[5]
    return px, py, pz, vx, vy, vz


@njit(cache=True, error_model="numpy")
def accel_dual(rv, rd, tv, td, par, eph):
    """Perturbing acceleration a(r, t) in complex-dual arithmetic: returns (a, da) for the direction (rd, td).

    Third bodies as point masses, a = mu_b [(r_b - r)/|r_b - r|^3 - r_b/|r_b|^3], and the central body's
    J2, a = -(3/2) J2 mu R^2/r^4 [(1 - 5z^2/r^2) x/r, (1 - 5z^2/r^2) y/r, (3 - 5z^2/r^2) z/r].
    """
    av = np.zeros(3, dtype=np.complex128)
    ad = np.zeros(3, dtype=np.complex128)
    nb = int(par[6])
    for b in range(nb):
        mub = par[7 + b]
        pb, vb = ephem_eval(eph, b, tv, par[4], par[5])
        dv0 = pb[0] - rv[0]
        dv1 = pb[1] - rv[1]
        dv2 = pb[2] - rv[2]
        dd0 = vb[0] * td - rd[0]
        dd1 = vb[1] * td - rd[1]
        dd2 = vb[2] * td - rd[2]
        n2 = dv0 * dv0 + dv1 * dv1 + dv2 * dv2
        n2d = 2.0 * (dv0 * dd0 + dv1 * dd1 + dv2 * dd2)
        w = n2 ** (-1.5)
        wd = -1.5 * w / n2 * n2d
        b2 = pb[0] * pb[0] + pb[1] * pb[1] + pb[2] * pb[2]
        b2d = 2.0 * td * (pb[0] * vb[0] + pb[1] * vb[1] + pb[2] * vb[2])
        wb = b2 ** (-1.5)
        wbd = -1.5 * wb / b2 * b2d
        av[0] += mub * (dv0 * w - pb[0] * wb)
        av[1] += mub * (dv1 * w - pb[1] * wb)
        av[2] += mub * (dv2 * w - pb[2] * wb)
        ad[0] += mub * (dd0 * w + dv0 * wd - vb[0] * td * wb - pb[0] * wbd)
        ad[1] += mub * (dd1 * w + dv1 * wd - vb[1] * td * wb - pb[1] * wbd)
        ad[2] += mub * (dd2 * w + dv2 * wd - vb[2] * td * wb - pb[2] * wbd)
    j2r2 = par[3]
    if j2r2 != 0.0:
        x, y, z = rv[0], rv[1], rv[2]
        xd, yd, zd = rd[0], rd[1], rd[2]
        r2 = x * x + y * y + z * z
        r2d = 2.0 * (x * xd + y * yd + z * zd)
        # f = -1.5 J2 R^2 mu / r^5
        f = -1.5 * j2r2 * par[0] * r2 ** (-2.5)
        fd = -2.5 * f / r2 * r2d
        u = 5.0 * z * z / r2
        ud = (10.0 * z * zd - u * r2d) / r2
        av[0] += f * (1.0 - u) * x
        av[1] += f * (1.0 - u) * y
        av[2] += f * (3.0 - u) * z
        ad[0] += fd * (1.0 - u) * x - f * ud * x + f * (1.0 - u) * xd
        ad[1] += fd * (1.0 - u) * y - f * ud * y + f * (1.0 - u) * yd
        ad[2] += fd * (3.0 - u) * z - f * ud * z + f * (3.0 - u) * zd
    return av, ad


@njit(cache=True, error_model="numpy")
def accel_jacobian(rv, tv, par, eph):
    """a(r, t), da/dr (3x3) and da/dt: the dual-number rules of ``accel_dual`` applied to the four seeds
    (x, y, z, t) at once, the values computed once (vector dual numbers)."""
    a0 = np.zeros(3, dtype=np.complex128)
    G = np.zeros((3, 3), dtype=np.complex128)
    at = np.zeros(3, dtype=np.complex128)
    nb = int(par[6])
    for b in range(nb):
        mub = par[7 + b]
        pbx, pby, pbz, vbx, vby, vbz = ephem_eval6(eph, b, tv, par[4], par[5])
        pb = (pbx, pby, pbz)
        vb = (vbx, vby, vbz)
        d0 = pb[0] - rv[0]
        d1 = pb[1] - rv[1]
        d2 = pb[2] - rv[2]
        n2 = d0 * d0 + d1 * d1 + d2 * d2
        w = 1.0 / (n2 * cmath.sqrt(n2))
        w5 = 3.0 * w / n2
        b2 = pb[0] * pb[0] + pb[1] * pb[1] + pb[2] * pb[2]
        wb = 1.0 / (b2 * cmath.sqrt(b2))
        wb5 = 3.0 * wb / b2
        dv = (d0, d1, d2)
        a0[0] += mub * (d0 * w - pb[0] * wb)
        a0[1] += mub * (d1 * w - pb[1] * wb)
        a0[2] += mub * (d2 * w - pb[2] * wb)
        # r-seeds: dd = -e_j, so da_i/dr_j = mub (-delta_ij w + 3 d_i d_j w/n2)
        for i in range(3):
            for j in range(3):
                G[i, j] += mub * (w5 * dv[i] * dv[j] - (w if i == j else 0.0))
        # t-seed: dd = v_b, db = v_b
        dvb = d0 * vb[0] + d1 * vb[1] + d2 * vb[2]
        bvb = pb[0] * vb[0] + pb[1] * vb[1] + pb[2] * vb[2]
        for i in range(3):
            at[i] += mub * (vb[i] * w - w5 * dv[i] * dvb - vb[i] * wb + wb5 * pb[i] * bvb)
    j2r2 = par[3]
    if j2r2 != 0.0:
        x = (rv[0], rv[1], rv[2])
        r2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
        f = -1.5 * j2r2 * par[0] / (r2 * r2 * cmath.sqrt(r2))
        z = x[2]
        u = 5.0 * z * z / r2
        cz = (1.0, 1.0, 3.0)
        for i in range(3):
            a0[i] += f * (cz[i] - u) * x[i]
        for j in range(3):
            r2d = 2.0 * x[j]
            fd = -2.5 * f / r2 * r2d
            ud = ((10.0 * z if j == 2 else 0.0) - u * r2d) / r2
            for i in range(3):
                G[i, j] += fd * (cz[i] - u) * x[i] - f * ud * x[i] + (f * (cz[i] - u) if i == j else 0.0)
    return a0, G, at


# --------------------------------------------------------------------------------------------------
# MEE geometry


@njit(cache=True, error_model="numpy", inline="always")
def rtn_basis(ix, iy, cl, sl, s2, xi):
    """Radial, transversal and normal unit vectors (Cartesian components) of the orbit with
    inclination elements (i_x, i_y) at true longitude L (cl = cos L, sl = sin L), s2 = 1 + i_x^2 + i_y^2,
    xi = i_x sin L - i_y cos L: (er0, er1, er2, et0, et1, et2, en0, en1, en2)."""
    a2 = ix * ix - iy * iy
    hk2 = 2.0 * ix * iy
    return ((cl + a2 * cl + hk2 * sl) / s2, (sl - a2 * sl + hk2 * cl) / s2, 2.0 * xi / s2,
            (-sl - a2 * sl + hk2 * cl) / s2, (cl - a2 * cl - hk2 * sl) / s2, 2.0 * (ix * cl + iy * sl) / s2,
            2.0 * iy / s2, -2.0 * ix / s2, (2.0 - s2) / s2)


@njit(cache=True, error_model="numpy")
def mee_position(p, ex, ey, ix, iy, L):
    """Cartesian position from MEE (Walker-Ireland-Owens): r = (p/q) e_r."""
    cl = cmath.cos(L)
    sl = cmath.sin(L)
    er0, er1, er2, _, _, _, _, _, _ = rtn_basis(ix, iy, cl, sl, 1.0 + ix * ix + iy * iy, ix * sl - iy * cl)
    rn = p / (1.0 + ex * cl + ey * sl)
    r = np.empty(3, dtype=np.complex128)
    r[0] = rn * er0
    r[1] = rn * er1
    r[2] = rn * er2
    return r


# --------------------------------------------------------------------------------------------------
# Hamiltonian in dual arithmetic


@njit(cache=True, error_model="numpy")
def ham_dual_multi(y, YD, K, sp, a0, G, at, par, Hd):
    """H at y and its derivatives Hd[j] along each seed direction YD[j] (K not varied): one evaluation
    of the values, then the dual parts of every seed (vector dual numbers). Returns H.

    a0, G, at: perturbing acceleration (Cartesian), its r- and t-derivatives at the nominal point;
    sp: scale of the perturbations (homotopy parameter; 1 = full model).
    Tmin (Ivanyukhin, Petukhov & Sung 2022): H = -T^2/2 + T k1 (k2 A1/m - p_m/c) + k1 k2 (A_r a_pr + A_t a_pt + A_n1 a_pn) + k1 p_t.
    OM (section 1.3):            H = k1 [k2^2 (A_r^2 + A_t^2 + A_n^2)/2 + k2 A.a_p + p_t].
    """
    mu = par[0]
    c = par[1]
    tmin = par[2] > 0.5
    p, ex, ey, ix, iy, lk, m, t = y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7]
    pp, pex, pey, pix, piy, plk, pm, pt = y[8], y[9], y[10], y[11], y[12], y[13], y[14], y[15]
    T = y[16]
    L = K + lk
    cl = cmath.cos(L)
    sl = cmath.sin(L)
    q = 1.0 + ex * cl + ey * sl
    s2 = 1.0 + ix * ix + iy * iy
    xi = ix * sl - iy * cl
    sq = cmath.sqrt(p / mu)
    k2 = sq / q
    k1 = p * k2 / q
    At = 2.0 * p * pp + ((q + 1.0) * cl + ex) * pex + ((q + 1.0) * sl + ey) * pey
    g = sl * pex - cl * pey
    Ar = q * g
    w = -ey * pex + ex * pey + plk
    v = cl * pix + sl * piy
    An = xi * w + 0.5 * s2 * v
    if tmin:
        An1 = An - 0.5 * xi * T * T
    else:
        An1 = An
    a2 = ix * ix - iy * iy
    hk2 = 2.0 * ix * iy
    er0, er1, er2, et0, et1, et2, en0, en1, en2 = rtn_basis(ix, iy, cl, sl, s2, xi)
    r = p / q
    ac0 = sp * a0[0]
    ac1 = sp * a0[1]
    ac2 = sp * a0[2]
    apr = er0 * ac0 + er1 * ac1 + er2 * ac2
    apt = et0 * ac0 + et1 * ac1 + et2 * ac2
    apn = en0 * ac0 + en1 * ac1 + en2 * ac2
    kk = k1 * k2
    B = Ar * apr + At * apt + An1 * apn
    H = kk * B + k1 * pt
    if tmin:
        A1 = cmath.sqrt(Ar * Ar + At * At + An1 * An1)
        if A1 == 0.0:
            A1 = 1e-300  # zero costates: the thrust direction is undefined; keep the arithmetic finite
        S = k2 * A1 / m - pm / c
        H += -0.5 * T * T + T * k1 * S
    else:
        Q = Ar * Ar + At * At + An * An
        H += 0.5 * k1 * k2 * k2 * Q
    for j in range(YD.shape[0]):
        yd = YD[j]
        pd, exd, eyd, ixd, iyd, lkd, md, td = yd[0], yd[1], yd[2], yd[3], yd[4], yd[5], yd[6], yd[7]
        ppd, pexd, peyd, pixd, piyd, plkd, pmd, ptd = yd[8], yd[9], yd[10], yd[11], yd[12], yd[13], yd[14], yd[15]
        Td = yd[16]
        Ld = lkd
        cld = -sl * Ld
        sld = cl * Ld
        qd = exd * cl + ex * cld + eyd * sl + ey * sld
        s2d = 2.0 * (ix * ixd + iy * iyd)
        xid = ixd * sl + ix * sld - iyd * cl - iy * cld
        sqd = 0.5 / sq * pd / mu
        k2d = (sqd - k2 * qd) / q
        k1d = (pd * k2 + p * k2d - k1 * qd) / q
        Atd = (2.0 * (pd * pp + p * ppd)
               + (qd * cl + (q + 1.0) * cld + exd) * pex + ((q + 1.0) * cl + ex) * pexd
               + (qd * sl + (q + 1.0) * sld + eyd) * pey + ((q + 1.0) * sl + ey) * peyd)
        gd = sld * pex + sl * pexd - cld * pey - cl * peyd
        Ard = qd * g + q * gd
        wd = -eyd * pex - ey * pexd + exd * pey + ex * peyd + plkd
        vd = cld * pix + cl * pixd + sld * piy + sl * piyd
        And = xid * w + xi * wd + 0.5 * (s2d * v + s2 * vd)
        if tmin:
            An1d = And - 0.5 * (xid * T * T + 2.0 * xi * T * Td)
        else:
            An1d = And
        a2d = 2.0 * (ix * ixd - iy * iyd)
        hk2d = 2.0 * (ixd * iy + ix * iyd)
        er0d = (cld + a2d * cl + a2 * cld + hk2d * sl + hk2 * sld - er0 * s2d) / s2
        er1d = (sld - a2d * sl - a2 * sld + hk2d * cl + hk2 * cld - er1 * s2d) / s2
        er2d = (2.0 * xid - er2 * s2d) / s2
        et0d = (-sld - a2d * sl - a2 * sld + hk2d * cl + hk2 * cld - et0 * s2d) / s2
        et1d = (cld - a2d * cl - a2 * cld - hk2d * sl - hk2 * sld - et1 * s2d) / s2
        et2d = (2.0 * (ixd * cl + ix * cld + iyd * sl + iy * sld) - et2 * s2d) / s2
        en0d = (2.0 * iyd - en0 * s2d) / s2
        en1d = (-2.0 * ixd - en1 * s2d) / s2
        en2d = (-s2d - en2 * s2d) / s2
        rd = (pd - r * qd) / q
        dr0 = rd * er0 + r * er0d
        dr1 = rd * er1 + r * er1d
        dr2 = rd * er2 + r * er2d
        acd0 = sp * (G[0, 0] * dr0 + G[0, 1] * dr1 + G[0, 2] * dr2 + at[0] * td)
        acd1 = sp * (G[1, 0] * dr0 + G[1, 1] * dr1 + G[1, 2] * dr2 + at[1] * td)
        acd2 = sp * (G[2, 0] * dr0 + G[2, 1] * dr1 + G[2, 2] * dr2 + at[2] * td)
        aprd = er0d * ac0 + er1d * ac1 + er2d * ac2 + er0 * acd0 + er1 * acd1 + er2 * acd2
        aptd = et0d * ac0 + et1d * ac1 + et2d * ac2 + et0 * acd0 + et1 * acd1 + et2 * acd2
        apnd = en0d * ac0 + en1d * ac1 + en2d * ac2 + en0 * acd0 + en1 * acd1 + en2 * acd2
        kkd = k1d * k2 + k1 * k2d
        Bd = Ard * apr + Ar * aprd + Atd * apt + At * aptd + An1d * apn + An1 * apnd
        hd = kkd * B + kk * Bd + k1d * pt + k1 * ptd
        if tmin:
            A1d = (Ar * Ard + At * Atd + An1 * An1d) / A1
            Sd = (k2d * A1 + k2 * A1d) / m - k2 * A1 * md / (m * m) - pmd / c
            hd += -T * Td + Td * k1 * S + T * k1d * S + T * k1 * Sd
        else:
            Qd = 2.0 * (Ar * Ard + At * Atd + An * And)
            hd += 0.5 * (k1d * k2 * k2 * Q + 2.0 * k1 * k2 * k2d * Q + k1 * k2 * k2 * Qd)
        Hd[j] = hd
    return H


@njit(cache=True, error_model="numpy")
def ham_dual(y, yd, K, sp, a0, G, at, par):
    """H and its derivative along the direction yd (K not varied): complex-dual evaluation of H."""
    YD = np.empty((1, NY), dtype=np.complex128)
    YD[0] = yd
    Hd = np.empty(1, dtype=np.complex128)
    H = ham_dual_multi(y, YD, K, sp, a0, G, at, par, Hd)
    return H, Hd[0]


@njit(cache=True, error_model="numpy")
def perturbation_at(y, K, par, eph):
    """(a0, G, at) at the state y (Cartesian perturbing acceleration and its derivatives), unscaled."""
    r = mee_position(y[0], y[1], y[2], y[3], y[4], K + y[5])
    return accel_jacobian(r, y[7], par, eph)


@njit(cache=True, error_model="numpy")
def hamiltonian(y, K, sp, par, eph):
    a0, G, at = perturbation_at(y, K, par, eph)
    YD = np.empty((0, NY), dtype=np.complex128)
    Hd = np.empty(0, dtype=np.complex128)
    return ham_dual_multi(y, YD, K, sp, a0, G, at, par, Hd)


@njit(cache=True, error_model="numpy")
def rhs(y, K, sp, par, eph, out):
    """dy/dK of the canonical system (10): explicit dynamics with the optimal control, dual-pass costates."""
    mu = par[0]
    c = par[1]
    tmin = par[2] > 0.5
    a0, G, at = perturbation_at(y, K, par, eph)
    p, ex, ey, ix, iy, lk, m = y[0], y[1], y[2], y[3], y[4], y[5], y[6]
    pp, pex, pey, pix, piy, plk = y[8], y[9], y[10], y[11], y[12], y[13]
    T = y[16]
    L = K + lk
    cl = cmath.cos(L)
    sl = cmath.sin(L)
    q = 1.0 + ex * cl + ey * sl
    s2 = 1.0 + ix * ix + iy * iy
    xi = ix * sl - iy * cl
    k2 = cmath.sqrt(p / mu) / q
    k1 = p * k2 / q
    kk = k1 * k2
    At = 2.0 * p * pp + ((q + 1.0) * cl + ex) * pex + ((q + 1.0) * sl + ey) * pey
    Ar = q * (sl * pex - cl * pey)
    An = xi * (-ey * pex + ex * pey + plk) + 0.5 * s2 * (cl * pix + sl * piy)
    # perturbation in RTN
    er0, er1, er2, et0, et1, et2, en0, en1, en2 = rtn_basis(ix, iy, cl, sl, s2, xi)
    apr = sp * (er0 * a0[0] + er1 * a0[1] + er2 * a0[2])
    apt = sp * (et0 * a0[0] + et1 * a0[1] + et2 * a0[2])
    apn = sp * (en0 * a0[0] + en1 * a0[1] + en2 * a0[2])
    if tmin:
        An1 = An - 0.5 * xi * T * T
        A1 = cmath.sqrt(Ar * Ar + At * At + An1 * An1)
        if A1 == 0.0:
            A1 = 1e-300
        f = T / (m * A1)
        ar = f * Ar + apr
        atn = f * At + apt
        an = f * An1 + apn
        out[I_M] = -k1 * T / c
    else:
        ar = k2 * Ar + apr
        atn = k2 * At + apt
        an = k2 * An + apn
        out[I_M] = 0.0
    out[I_P] = kk * 2.0 * p * atn
    out[I_EX] = kk * (q * sl * ar + ((q + 1.0) * cl + ex) * atn - ey * xi * an)
    out[I_EY] = kk * (-q * cl * ar + ((q + 1.0) * sl + ey) * atn + ex * xi * an)
    out[I_IX] = kk * 0.5 * s2 * cl * an
    out[I_IY] = kk * 0.5 * s2 * sl * an
    out[I_LK] = kk * xi * an
    out[I_T] = k1
    out[I_THR] = 0.0
    # costates: -dH/dx by one vector-dual evaluation of H (seeds: the 8 states and T)
    YD = _SEEDS_TMIN if tmin else _SEEDS_OM
    Hd = np.empty(YD.shape[0], dtype=np.complex128)
    ham_dual_multi(y, YD, K, sp, a0, G, at, par, Hd)
    for j in range(8):
        out[8 + j] = 0.0
    out[I_PTHR] = 0.0
    for j in range(YD.shape[0]):
        k = _SEED_IDX_TMIN[j] if tmin else _SEED_IDX_OM[j]
        if k == I_THR:
            out[I_PTHR] = -Hd[j]
        else:
            out[8 + k] = -Hd[j]


# --------------------------------------------------------------------------------------------------
# DOP853 (Hairer's 8(5,3) pair; coefficients from scipy), over s in [0, 1] with K = Kf s

_A, _B, _C, _E3, _E5 = _dp.A, _dp.B, _dp.C, _dp.E3, _dp.E5
NSTAGE = _dp.N_STAGES
MAX_STEP_K = 0.5
"""Largest integration step in the angle K, rad (at least ~13 steps per revolution)."""
Q_MIN = 1e-3
"""Smallest q = p/r the integration follows (status 5 below it)."""


@njit(cache=True, error_model="numpy")
def _srhs(y, s, Kf, sp, par, eph, out):
    rhs(y, Kf * s, sp, par, eph, out)
    for i in range(NY):
        out[i] *= Kf


@njit(cache=True, error_model="numpy")
def integrate(y0, Kf, sp, par, eph, rtol, atol, h0, max_steps, record, rec):
    """Integrate the canonical system from K = 0 to K = Kf (complex allowed).

    Returns (y_f, n_accepted, n_rejected, status): status 0 ok, 1 too many steps, 2 step underflow,
    3 non-finite state, 4 the time left the ephemeris table (its cubic would be extrapolated; not checked
    when sp = 0, where the table is not read), 5 the orbit degenerated (p <= 0, or q <= Q_MIN: r = p/q
    beyond 1000 p, an escape the angle K cannot follow). 4 and 5 stop at once instead of spending
    max_steps on an escaping arc, whose K hardly advances.
    If record, accepted points are written to rec[k] = (s, y...) (real parts).
    """
    A, B, C, E3, E5 = _A, _B, _C, _E3, _E5
    n = NY
    y = y0.copy()
    Kst = np.empty((NSTAGE + 1, n), dtype=np.complex128)
    ytmp = np.empty(n, dtype=np.complex128)
    ynew = np.empty(n, dtype=np.complex128)
    f = np.empty(n, dtype=np.complex128)
    _srhs(y, 0.0 + 0.0j, Kf, sp, par, eph, f)
    s = 0.0
    # a cap on the step in K: the step control sees real parts only, so without it a nearly unperturbed
    # arc (elements constant) would take huge steps and leave the complex-step derivatives unresolved
    hmax = MAX_STEP_K / max(abs(Kf.real), 1e-300)
    h = min(h0, hmax)
    nacc = 0
    nrej = 0
    status = 0
    use_table = int(par[6]) > 0 and sp != 0.0  # with the perturbations scaled to zero the table is not read
    t_lo = par[4]
    t_hi = par[4] + (eph.shape[1] - 1) * par[5]
    if record:
        rec[0, 0] = 0.0
        for i in range(n):
            rec[0, 1 + i] = y[i].real
    while s < 1.0:
        if nacc + nrej >= max_steps:
            status = 1
            break
        if h < 1e-14:
            status = 2
            break
        last = False
        if s + h >= 1.0:
            h = 1.0 - s
            last = True
        for i in range(n):
            Kst[0, i] = f[i]
        for st in range(1, NSTAGE):
            for i in range(n):
                acc = 0.0 + 0.0j
                for j in range(st):
                    acc += A[st, j] * Kst[j, i]
                ytmp[i] = y[i] + h * acc
            _srhs(ytmp, complex(s + C[st] * h), Kf, sp, par, eph, Kst[st])
        for i in range(n):
            acc = 0.0 + 0.0j
            for j in range(NSTAGE):
                acc += B[j] * Kst[j, i]
            ynew[i] = y[i] + h * acc
        _srhs(ynew, complex(s + h), Kf, sp, par, eph, Kst[NSTAGE])
        e5 = 0.0
        e3 = 0.0
        finite = True
        for i in range(n):
            sc = atol + rtol * max(abs(y[i].real), abs(ynew[i].real))
            a5 = 0.0
            a3 = 0.0
            for j in range(NSTAGE + 1):
                a5 += E5[j] * Kst[j, i].real
                a3 += E3[j] * Kst[j, i].real
            e5 += (a5 / sc) ** 2
            e3 += (a3 / sc) ** 2
            if not math.isfinite(ynew[i].real):
                finite = False
        if not finite:
            h *= 0.2
            nrej += 1
            if h < 1e-14:
                status = 3
                break
            continue
        if e5 == 0.0 and e3 == 0.0:
            err = 0.0
        else:
            err = h * e5 / math.sqrt((e5 + 0.01 * e3) * n)
        if err <= 1.0:
            s = 1.0 if last else s + h
            for i in range(n):
                y[i] = ynew[i]
                f[i] = Kst[NSTAGE, i]
            nacc += 1
            if record and nacc < rec.shape[0]:
                rec[nacc, 0] = s
                for i in range(n):
                    rec[nacc, 1 + i] = y[i].real
            if use_table and (y[I_T].real < t_lo or y[I_T].real > t_hi):
                status = 4
                break
            if y[I_P].real <= 0.0 or 1.0 + y[I_EX].real * math.cos((Kf * s + y[I_LK]).real) + y[I_EY].real * math.sin((Kf * s + y[I_LK]).real) <= Q_MIN:
                status = 5
                break
            fac = 10.0 if err == 0.0 else min(10.0, 0.9 * err ** (-1.0 / 8.0))
            if not last:
                h = min(h * fac, hmax)
        else:
            nrej += 1
            h *= max(0.2, 0.9 * err ** (-1.0 / 8.0))
    return y, nacc, nrej, status


@njit(cache=True, parallel=True, error_model="numpy")
def shoot_batch(Y0, Kf, sp, par, eph, rtol, atol, h0, max_steps, Yf, H0, Hf, info):
    """Integrate ncol copies (rows of Y0 with their own Kf and perturbation scale) in parallel.

    Yf[c] final state, H0[c] = H at K = 0, Hf[c] = H at K = Kf; info[c] = (accepted, rejected, status).
    """
    ncol = Y0.shape[0]
    rec = np.zeros((1, 1 + NY))
    for c in prange(ncol):
        y0 = Y0[c].copy()
        H0[c] = hamiltonian(y0, 0.0 + 0.0j, sp[c], par, eph)
        yf, na, nr, stt = integrate(y0, Kf[c], sp[c], par, eph, rtol, atol, h0, max_steps, False, rec)
        for i in range(NY):
            Yf[c, i] = yf[i]
        Hf[c] = hamiltonian(yf, Kf[c], sp[c], par, eph)
        info[c, 0] = na
        info[c, 1] = nr
        info[c, 2] = stt
