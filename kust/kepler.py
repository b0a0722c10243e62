"""Two-body (Kepler) propagation by universal variables, vectorised and numba-compiled.

Units are whatever the caller uses consistently (kust: km, km/s, s, km^3/s^2). Elliptic, parabolic and
hyperbolic orbits are handled by one formulation: the universal anomaly chi solves the universal Kepler
equation (Battin 1999, sec. 4.5; Goodyear 1965)

    sqrt(mu) dt = r0 U1(chi) + sigma0 U2(chi) + U3(chi),   sigma0 = r0.v0 / sqrt(mu),  alpha = 2/r0 - v0^2/mu

with the universal functions U_n(chi; alpha) = chi^n c_n(alpha chi^2) (c_n the Stumpff functions),
solved by the Laguerre-Conway iteration (Conway 1986), which converges from any start. The state follows
from the Lagrange coefficients f, g, fdot, gdot. Elliptic time steps longer than one period are reduced
modulo the period first (the state is periodic), which keeps the iteration short and accurate.

The 6x6 state-transition matrix d(r, v)(t) / d(r0, v0) comes from differentiating the Lagrange coefficients
through chi (implicitly, from the Kepler equation) and the scalars r0, sigma0, alpha; it uses the
unreduced anomaly so the secular growth along the orbit is kept.

Low level: ``propagate_kernel(r0, v0, dt, mu, r, v, status, iterations)`` fills preallocated (n, 3) arrays
and a per-element status (``KEPLER_OK``, ``KEPLER_NOT_CONVERGED``, ``KEPLER_BAD_INPUT``) and never raises.
Public: ``propagate``, ``propagate_stm`` and ``propagate_grid`` (every state at every time step) validate
shapes once and raise ValueError on bad arguments; rows that fail come back as NaN (``propagate_batch``
returns the status array with the reasons).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

KEPLER_OK = 0
"""Converged."""
KEPLER_NOT_CONVERGED = 1
"""The Laguerre-Conway iteration did not converge within ``MAX_ITER`` steps (outputs NaN)."""
KEPLER_BAD_INPUT = 2
"""Non-finite input, r0 = 0 or mu <= 0 (outputs NaN)."""

STATUS_MESSAGES = {
    KEPLER_OK: "converged",
    KEPLER_NOT_CONVERGED: "Kepler iteration did not converge",
    KEPLER_BAD_INPUT: "non-finite input, zero radius or mu <= 0",
}

MAX_ITER = 50
"""Iteration cap of the Laguerre-Conway solver (a few steps are typical)."""
PARALLEL_THRESHOLD = 2000
"""Batches at least this large are spread over all cores (numba prange); smaller ones run serially."""

_TWO_PI = 2.0 * math.pi
# Stumpff series c_n(z) = sum_k (-z)^k / (2k+n)!, k = 0..10, used for |z| <= 1 (truncation < 1e-19)
_SERIES_TERMS = 11
_INV_FACT = np.array([1.0 / math.factorial(k) for k in range(2 * _SERIES_TERMS + 6)])


@njit(cache=True)
def _stumpff(z):
    """Stumpff functions c2, c3, c4, c5 of z = alpha chi^2 (series near zero, closed form elsewhere)."""
    if z > 1.0:
        s = math.sqrt(z)
        h = math.sin(0.5 * s)
        c2 = 2.0 * h * h / z
        c3 = (s - math.sin(s)) / (z * s)
        return c2, c3, (0.5 - c2) / z, (1.0 / 6.0 - c3) / z
    if z < -1.0:
        s = math.sqrt(-z)
        h = math.sinh(0.5 * s)
        c2 = -2.0 * h * h / z
        c3 = (math.sinh(s) - s) / (-z * s)
        return c2, c3, (0.5 - c2) / z, (1.0 / 6.0 - c3) / z
    # series: c_n = sum_k (-z)^k / (2k+n)!, evaluated by Horner from the highest term
    c2 = 0.0
    c3 = 0.0
    c4 = 0.0
    c5 = 0.0
    for k in range(_SERIES_TERMS - 1, -1, -1):
        c2 = c2 * (-z) + _INV_FACT[2 * k + 2]
        c3 = c3 * (-z) + _INV_FACT[2 * k + 3]
        c4 = c4 * (-z) + _INV_FACT[2 * k + 4]
        c5 = c5 * (-z) + _INV_FACT[2 * k + 5]
    return c2, c3, c4, c5


@njit(cache=True)
def _solve_chi(r0n, sigma0, alpha, sqmu_dt):
    """Universal anomaly chi for sqrt(mu)*dt; returns (chi, iterations, converged)."""
    # initial guess
    if abs(alpha * r0n) < 1e-3:
        # near-parabolic: the exact parabolic anomaly, the real root of
        # chi^3 + 3 sigma0 chi^2 + 6 r0 chi - 6 sqrt(mu) dt = 0 (Cardano with chi = u - sigma0)
        p = 6.0 * r0n - 3.0 * sigma0 * sigma0
        q = 2.0 * sigma0 * sigma0 * sigma0 - 6.0 * r0n * sigma0 - 6.0 * sqmu_dt
        disc = 0.25 * q * q + p * p * p / 27.0
        if disc >= 0.0 and p > 0.0:
            w = (0.5 * abs(q) + math.sqrt(disc)) ** (1.0 / 3.0)
            if q > 0.0:
                w = -w
            chi = w - p / (3.0 * w) - sigma0 if w != 0.0 else -sigma0
        else:
            chi = sqmu_dt / r0n
    elif alpha * r0n > 0.0:  # ellipse
        chi = sqmu_dt * alpha
    else:  # hyperbola (Vallado 2013, alg. 8)
        a = 1.0 / alpha
        sgn = 1.0 if sqmu_dt >= 0.0 else -1.0
        den = sigma0 + sgn * math.sqrt(-a) * (1.0 - r0n * alpha)
        arg = -2.0 * alpha * sqmu_dt / den if den != 0.0 else -1.0
        if arg > 0.0:
            chi = sgn * math.sqrt(-a) * math.log(arg)
        else:
            chi = sqmu_dt / r0n
    one_m_ar = 1.0 - alpha * r0n
    prev = math.inf
    # the Kepler function is increasing in chi (its derivative is r > 0): keep a bracket of the root and
    # fall back to bisection when a Laguerre step leaves it (orbits grazing the centre, overflow)
    lo = -math.inf
    hi = math.inf
    for it in range(1, MAX_ITER + 1):
        z = alpha * chi * chi
        c2, c3, _, _ = _stumpff(z)
        u2 = chi * chi * c2
        u3 = chi * chi * chi * c3
        u1 = chi - alpha * u3
        u0 = 1.0 - alpha * u2
        f = r0n * u1 + sigma0 * u2 + u3 - sqmu_dt
        fp = r0n * u0 + sigma0 * u1 + u2
        fpp = sigma0 * u0 + one_m_ar * u1
        if f == 0.0:
            return chi, it, True
        finite = math.isfinite(f) and math.isfinite(fp) and math.isfinite(fpp)
        if (f > 0.0) if finite else (chi > 0.0):
            hi = chi
        else:
            lo = chi
        # Laguerre step with n = 5 (fp = r > 0)
        new = math.nan
        if finite:
            disc = abs(16.0 * fp * fp - 20.0 * f * fpp)
            den = fp + math.sqrt(disc)
            if den > 0.0:
                new = chi - 5.0 * f / den
                if abs(new - chi) <= 1e-13 * abs(chi) + 1e-300:
                    return new, it, True
        # bisect when the step leaves the bracket or stops halving (slow crawl in the exponential regime)
        slow = it > 4 and abs(new - chi) > 0.5 * abs(prev) and abs(new - chi) > 1e-8 * abs(chi)
        bisected = False
        if not (new > lo and new < hi) or (slow and math.isfinite(lo) and math.isfinite(hi)):
            bisected = True
            if math.isfinite(lo) and math.isfinite(hi):
                new = 0.5 * (lo + hi)
            elif math.isfinite(lo):
                new = lo + max(1.0, abs(lo))
            else:
                new = hi - max(1.0, abs(hi))
        delta = new - chi
        chi = new
        if abs(delta) <= 1e-13 * abs(chi) + 1e-300:
            return chi, it, True
        # steps no longer shrinking at a small size: the round-off floor of a badly conditioned case
        # (fast, nearly radial hyperbolae): chi is as good as the equation allows
        if not bisected and it > 3 and abs(delta) >= 0.5 * abs(prev) and abs(delta) <= 1e-8 * abs(chi):
            return chi, it, True
        prev = delta
    return chi, MAX_ITER, False


@njit(cache=True)
def _universal(chi, alpha):
    """U0..U5 of chi for alpha."""
    z = alpha * chi * chi
    c2, c3, c4, c5 = _stumpff(z)
    chi2 = chi * chi
    u2 = chi2 * c2
    u3 = chi2 * chi * c3
    u4 = chi2 * chi2 * c4
    u5 = chi2 * chi2 * chi * c5
    u1 = chi - alpha * u3
    u0 = 1.0 - alpha * u2
    return u0, u1, u2, u3, u4, u5


@njit(cache=True)
def _lagrange_g(r0n, sigma0, u1, u2, u3, sqmu_dt, sqmu):
    """g = (r0 U1 + sigma0 U2)/sqrt(mu) = dt - U3/sqrt(mu): the form with the smaller terms (less
    cancellation) is used."""
    a1 = r0n * u1
    a2 = sigma0 * u2
    if max(abs(a1), abs(a2)) <= max(abs(sqmu_dt), abs(u3)):
        return (a1 + a2) / sqmu
    return (sqmu_dt - u3) / sqmu


@njit(cache=True)
def _fg_step(r0, v0, r0n, sigma0, u0, u1, u2, u3, sqmu_dt, sqmu, r, v):
    """Lagrange coefficients from the universal functions; writes r = f r0 + g v0, v = fd r0 + gd v0 and
    returns (|r|, f, g, fd, gd)."""
    rn = r0n * u0 + sigma0 * u1 + u2
    f = 1.0 - u2 / r0n
    g = _lagrange_g(r0n, sigma0, u1, u2, u3, sqmu_dt, sqmu)
    fd = -sqmu * u1 / (rn * r0n)
    gd = 1.0 - u2 / rn
    for j in range(3):
        r[j] = f * r0[j] + g * v0[j]
        v[j] = fd * r0[j] + gd * v0[j]
    return rn, f, g, fd, gd


@njit(cache=True)
def _prepare(r0, v0, dt, mu):
    """Scalars of one propagation; returns (ok, r0n, sigma0, alpha, reduced sqrt(mu) dt, full sqrt(mu) dt,
    number of whole periods removed, chi per period)."""
    r0n = math.sqrt(r0[0] * r0[0] + r0[1] * r0[1] + r0[2] * r0[2])
    v0s = v0[0] * v0[0] + v0[1] * v0[1] + v0[2] * v0[2]
    sqmu = math.sqrt(mu) if mu > 0.0 else 0.0
    if not (mu > 0.0 and r0n > 0.0 and math.isfinite(r0n) and math.isfinite(v0s) and math.isfinite(dt)):
        return False, r0n, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    sigma0 = (r0[0] * v0[0] + r0[1] * v0[1] + r0[2] * v0[2]) / sqmu
    alpha = 2.0 / r0n - v0s / mu
    sqmu_dt = sqmu * dt
    k = 0.0
    chi_period = 0.0
    sqmu_dtr = sqmu_dt
    if alpha * r0n > 1e-6:
        period = _TWO_PI / (sqmu * alpha * math.sqrt(alpha))
        if abs(dt) > period:
            k = math.floor(dt / period + 0.5)
            chi_period = _TWO_PI / math.sqrt(alpha)
            sqmu_dtr = sqmu * (dt - k * period)
    return True, r0n, sigma0, alpha, sqmu_dtr, sqmu_dt, k, chi_period


@njit(cache=True)
def _propagate_one(r0, v0, dt, mu, r, v):
    """Propagate one state; writes r, v (3,) and returns (status, iterations)."""
    ok, r0n, sigma0, alpha, sqmu_dtr, _, _, _ = _prepare(r0, v0, dt, mu)
    if not ok:
        for j in range(3):
            r[j] = math.nan
            v[j] = math.nan
        return KEPLER_BAD_INPUT, 0
    if sqmu_dtr == 0.0:
        for j in range(3):
            r[j] = r0[j]
            v[j] = v0[j]
        return KEPLER_OK, 0
    chi, it, conv = _solve_chi(r0n, sigma0, alpha, sqmu_dtr)
    if not conv:
        for j in range(3):
            r[j] = math.nan
            v[j] = math.nan
        return KEPLER_NOT_CONVERGED, it
    sqmu = math.sqrt(mu)
    u0, u1, u2, u3, _, _ = _universal(chi, alpha)
    _fg_step(r0, v0, r0n, sigma0, u0, u1, u2, u3, sqmu_dtr, sqmu, r, v)
    return KEPLER_OK, it


@njit(cache=True)
def _propagate_stm_one(r0, v0, dt, mu, r, v, phi):
    """Propagate one state and its 6x6 state-transition matrix phi; returns (status, iterations)."""
    ok, r0n, sigma0, alpha, sqmu_dtr, sqmu_dtfull, kper, chi_period = _prepare(r0, v0, dt, mu)
    if not ok:
        for j in range(3):
            r[j] = math.nan
            v[j] = math.nan
        for i in range(6):
            for j in range(6):
                phi[i, j] = math.nan
        return KEPLER_BAD_INPUT, 0
    if sqmu_dtr == 0.0 and kper == 0.0:
        for j in range(3):
            r[j] = r0[j]
            v[j] = v0[j]
        for i in range(6):
            for j in range(6):
                phi[i, j] = 1.0 if i == j else 0.0
        return KEPLER_OK, 0
    it = 0
    chi = 0.0
    if sqmu_dtr != 0.0:
        chi, it, conv = _solve_chi(r0n, sigma0, alpha, sqmu_dtr)
        if not conv:
            for j in range(3):
                r[j] = math.nan
                v[j] = math.nan
            for i in range(6):
                for j in range(6):
                    phi[i, j] = math.nan
            return KEPLER_NOT_CONVERGED, it
    chi += kper * chi_period  # unreduced anomaly: keeps the secular terms of the STM
    sqmu = math.sqrt(mu)
    u0, u1, u2, u3, u4, u5 = _universal(chi, alpha)
    rn, f, g, fd, gd = _fg_step(r0, v0, r0n, sigma0, u0, u1, u2, u3, sqmu_dtfull, sqmu, r, v)
    # partial derivatives of U_n with respect to alpha at fixed chi: (n U_{n+2} - chi U_{n+1}) / 2
    u0a = -0.5 * chi * u1
    u1a = 0.5 * (u3 - chi * u2)
    u2a = 0.5 * (2.0 * u4 - chi * u3)
    u3a = 0.5 * (3.0 * u5 - chi * u4)
    ka = r0n * u1a + sigma0 * u2a + u3a
    for q in range(6):
        # gradients of the scalars with respect to component q of (r0, v0)
        if q < 3:
            d_r0n = r0[q] / r0n
            d_sig = v0[q] / sqmu
            d_alp = -2.0 * r0[q] / (r0n * r0n * r0n)
        else:
            d_r0n = 0.0
            d_sig = r0[q - 3] / sqmu
            d_alp = -2.0 * v0[q - 3] / mu
        d_chi = -(u1 * d_r0n + u2 * d_sig + ka * d_alp) / rn
        d_u0 = -alpha * u1 * d_chi + u0a * d_alp
        d_u1 = u0 * d_chi + u1a * d_alp
        d_u2 = u1 * d_chi + u2a * d_alp
        d_rn = u0 * d_r0n + r0n * d_u0 + u1 * d_sig + sigma0 * d_u1 + d_u2
        d_f = -d_u2 / r0n + u2 * d_r0n / (r0n * r0n)
        d_g = (u1 * d_r0n + r0n * d_u1 + u2 * d_sig + sigma0 * d_u2) / sqmu
        d_fd = -sqmu * d_u1 / (rn * r0n) + sqmu * u1 * (d_rn * r0n + rn * d_r0n) / (rn * r0n * rn * r0n)
        d_gd = -d_u2 / rn + u2 * d_rn / (rn * rn)
        for i in range(3):
            phi[i, q] = r0[i] * d_f + v0[i] * d_g
            phi[i + 3, q] = r0[i] * d_fd + v0[i] * d_gd
        if q < 3:
            phi[q, q] += f
            phi[q + 3, q] += fd
        else:
            phi[q - 3, q] += g
            phi[q, q] += gd
    return KEPLER_OK, it


@njit(cache=True)
def _kernel_serial(r0, v0, dt, mu, r, v, status, iterations):
    for k in range(r0.shape[0]):
        s, it = _propagate_one(r0[k], v0[k], dt[k], mu, r[k], v[k])
        status[k] = s
        iterations[k] = it


@njit(cache=True, parallel=True)
def _kernel_parallel(r0, v0, dt, mu, r, v, status, iterations):
    for k in prange(r0.shape[0]):
        s, it = _propagate_one(r0[k], v0[k], dt[k], mu, r[k], v[k])
        status[k] = s
        iterations[k] = it


@njit(cache=True)
def _stm_kernel_serial(r0, v0, dt, mu, r, v, phi, status, iterations):
    for k in range(r0.shape[0]):
        s, it = _propagate_stm_one(r0[k], v0[k], dt[k], mu, r[k], v[k], phi[k])
        status[k] = s
        iterations[k] = it


@njit(cache=True, parallel=True)
def _stm_kernel_parallel(r0, v0, dt, mu, r, v, phi, status, iterations):
    for k in prange(r0.shape[0]):
        s, it = _propagate_stm_one(r0[k], v0[k], dt[k], mu, r[k], v[k], phi[k])
        status[k] = s
        iterations[k] = it


def propagate_kernel(r0, v0, dt, mu, r, v, status, iterations, parallel=None):
    """Low-level batch propagation into preallocated arrays; never raises on numerical failure.

    r0, v0, r, v: C-contiguous float64 (n, 3); dt: float64 (n,); status, iterations: int64 (n,).
    ``parallel`` None chooses by ``PARALLEL_THRESHOLD``.
    """
    if parallel is None:
        parallel = r0.shape[0] >= PARALLEL_THRESHOLD
    (_kernel_parallel if parallel else _kernel_serial)(r0, v0, dt, float(mu), r, v, status, iterations)


@dataclass(frozen=True)
class KeplerResult:
    """Batch propagation result: ``r``, ``v`` (n, 3); ``stm`` (n, 6, 6) or None; ``status``,
    ``iterations`` (n,) int arrays (codes in ``STATUS_MESSAGES``)."""

    r: np.ndarray
    v: np.ndarray
    stm: np.ndarray | None
    status: np.ndarray
    iterations: np.ndarray

    @property
    def success(self) -> np.ndarray:
        return self.status == KEPLER_OK

    @property
    def message(self) -> str:
        bad = int(np.count_nonzero(self.status != KEPLER_OK))
        if bad == 0:
            return "all converged"
        codes = sorted(set(int(c) for c in np.unique(self.status)) - {KEPLER_OK})
        return f"{bad} of {self.status.size} failed: " + "; ".join(STATUS_MESSAGES[c] for c in codes)


def _own(a, shape):
    """``a`` as a C-contiguous, writable float64 array of ``shape`` (broadcast and copied only when needed;
    a read-only or strided view would cost the kernels a second compiled specialisation)."""
    if a.shape == shape and a.flags.c_contiguous and a.flags.writeable:
        return a
    out = np.empty(shape)
    out[...] = a
    return out


def _as_batch(a, b, s, names):
    """Two vector arguments ((n, 3) or (3,)) and one scalar argument ((n,) or scalar), named ``names``,
    broadcast to a common n and made kernel-ready with ``_own``; errors name the argument."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    for name, x in zip(names[:2], (a, b)):
        if x.ndim not in (1, 2) or x.shape[-1] != 3:
            raise ValueError(f"expected {name} of shape (n, 3) or (3,), got {x.shape}")
    if s.ndim > 1:
        raise ValueError(f"expected {names[2]} scalar or of shape (n,), got {s.shape}")
    ns = (a.shape[0] if a.ndim == 2 else 1, b.shape[0] if b.ndim == 2 else 1, s.shape[0] if s.ndim == 1 else 1)
    sizes = {k for k in ns if k != 1}
    if len(sizes) > 1:
        raise ValueError(f"expected {', '.join(names)} with a common n (or 1), got "
                         f"{names[0]} {a.shape}, {names[1]} {b.shape}, {names[2]} {s.shape}")
    n = sizes.pop() if sizes else 1
    return _own(a.reshape(-1, 3), (n, 3)), _own(b.reshape(-1, 3), (n, 3)), _own(s.reshape(-1), (n,))


def _as_states(r, v, dt):
    return _as_batch(r, v, dt, ("r", "v", "dt"))


def _check_mu(mu):
    mu = float(mu)
    if not (mu > 0.0 and math.isfinite(mu)):
        raise ValueError(f"expected mu > 0, got {mu!r}")
    return mu


def propagate_batch(r, v, dt, mu, stm=False, parallel=None) -> KeplerResult:
    """Propagate many states by ``dt`` seconds; failures are statuses in the result (never raises on them).

    r, v: (n, 3) or (3,); dt: (n,) or scalar (any sign); rows broadcast against each other (a single
    state with many dt, or many states with one dt). ``stm=True`` also returns the 6x6 state-transition
    matrices d(r, v)/d(r0, v0), shape (n, 6, 6).
    """
    r0, v0, dts = _as_states(r, v, dt)
    mu = _check_mu(mu)
    n = r0.shape[0]
    rr = np.empty((n, 3))
    vv = np.empty((n, 3))
    status = np.empty(n, dtype=np.int64)
    iterations = np.empty(n, dtype=np.int64)
    if parallel is None:
        parallel = n >= PARALLEL_THRESHOLD
    phi = None
    if stm:
        phi = np.empty((n, 6, 6))
        (_stm_kernel_parallel if parallel else _stm_kernel_serial)(r0, v0, dts, mu, rr, vv, phi, status, iterations)
    else:
        (_kernel_parallel if parallel else _kernel_serial)(r0, v0, dts, mu, rr, vv, status, iterations)
    return KeplerResult(rr, vv, phi, status, iterations)


def propagate(r, v, dt, mu):
    """Kepler-propagate states ``(r, v)`` by ``dt`` seconds under gravitational parameter ``mu``.

    r, v: arrays (n, 3) or (3,) in km, km/s; dt: scalar or (n,) in s (negative propagates backwards);
    mu in km^3/s^2; rows broadcast. Returns ``(r, v)``, arrays (n, 3). Raises ValueError on bad shapes or
    mu <= 0. A row that cannot be propagated (non-finite input, r = 0, or - practically never -
    non-convergence) comes back as NaN, like numpy arithmetic; ``propagate_batch`` says why (``status``).
    """
    res = propagate_batch(r, v, dt, mu)
    return res.r, res.v


def propagate_stm(r, v, dt, mu):
    """As ``propagate``, also returning the state-transition matrices: ``(r, v, stm)`` with stm (n, 6, 6),
    stm[k] = d(r_k(t), v_k(t)) / d(r_k(0), v_k(0)) (NaN for rows that failed)."""
    res = propagate_batch(r, v, dt, mu, stm=True)
    return res.r, res.v, res.stm


def propagate_grid(r, v, dts, mu):
    """Every state at every time step: r, v (n, 3) or (3,); dts (m,) s. Returns ``(r, v)`` of shape
    (n, m, 3), row k column j being state k propagated by dts[j] (NaN where it failed), e.g. sampling
    trajectories for a proximity search."""
    r0, v0, _ = _as_states(r, v, 0.0)
    dts = np.asarray(dts, dtype=np.float64)
    if dts.ndim != 1:
        raise ValueError(f"expected dts of shape (m,), got {dts.shape}")
    n, m = r0.shape[0], dts.shape[0]
    res = propagate_batch(np.repeat(r0, m, axis=0), np.repeat(v0, m, axis=0), np.tile(dts, n), mu)
    return res.r.reshape(n, m, 3), res.v.reshape(n, m, 3)

