"""Lambert's problem by Izzo's 2015 algorithm, vectorised over many problems and numba-compiled.

Reference: D. Izzo, "Revisiting Lambert's problem", Celestial Mechanics and Dynamical Astronomy 121
(2015) 1-15. The problem is reduced to one free parameter lambda (geometry) and the non-dimensional time
of flight T = sqrt(2 mu / s^3) tof, with s the semi-perimeter of the triangle (r1, r2, c). The unknown x
solves T(x) = T* with T(x) from Lancaster's form (eq. 18), Battin's hypergeometric series near the
parabola x = 1 (eq. 20), the initial guesses of eq. 30 (zero revolutions) and eq. 31 (multi-revolution,
both branches), and Householder's third-order iteration with the analytic derivatives of eq. 22. For M
revolutions the minimum T_min(M) comes from Halley's iteration on dT/dx = 0; T* < T_min(M) means no
M-revolution solution. Velocities follow from eq. 21.

Units are the caller's (kust: km, s, km^3/s^2 -> km/s). Results:

- column 0: the zero-revolution solution; columns 2M-1 and 2M (M = 1..max_revs): the M-revolution
  solutions on the left branch (the smaller x, i.e. the larger Lagrange angle alpha = 2 acos x) and the
  right branch (the larger x) of T(x) about its minimum; pykep orders them the same way.
- ``status`` per problem and column: ``OK`` (0), ``NO_SOLUTION`` (1: tof too short for that many
  revolutions), ``NOT_CONVERGED`` (2), ``DEGENERATE`` (3: r1 and r2 collinear, the transfer plane is
  undefined — 0 or 180 degrees within ``DEGENERATE_SIN``), ``BAD_TOF`` (4: tof <= 0 or not finite),
  ``BAD_INPUT`` (5: a zero or non-finite position). Failed columns have NaN velocities and ``ok`` False;
  nothing raises for a per-problem failure.

``izzo2015`` validates argument shapes once (ValueError "expected X, got Y") and dispatches to a serial
kernel, or to a numba ``prange`` kernel for batches of at least ``PARALLEL_THRESHOLD`` problems.
``best_dv`` picks, per problem, the column with the lowest impulse against reference velocities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit, prange

from .kepler import _as_batch  # the shared wrapper-side array normaliser

OK = 0
NO_SOLUTION = 1
NOT_CONVERGED = 2
DEGENERATE = 3
BAD_TOF = 4
BAD_INPUT = 5

STATUS_MESSAGES = {
    OK: "converged",
    NO_SOLUTION: "no solution: time of flight too short for this number of revolutions",
    NOT_CONVERGED: "Householder iteration did not converge",
    DEGENERATE: "r1 and r2 collinear (0 or 180 degrees): transfer plane undefined",
    BAD_TOF: "time of flight <= 0 or not finite",
    BAD_INPUT: "zero or non-finite position",
}

DEGENERATE_SIN = 1e-10
"""|r1^ x r2^| below this (sine of the transfer angle) is the degenerate collinear geometry."""
TOL_ZERO_REV = 1e-9
"""Householder stops when |dx| < this (zero revolutions; the next step would be below 1e-25)."""
TOL_MULTI_REV = 1e-11
"""Same for the multi-revolution branches (slower near T_min, where the two roots merge)."""
MAX_ITER_ZERO_REV = 15
MAX_ITER_MULTI_REV = 40
MAX_ITER_TMIN = 20
"""Iteration caps (Householder zero-rev / multi-rev, Halley for T_min)."""
PARALLEL_THRESHOLD = 2000
"""Batches with at least this many problems use all cores (numba prange); smaller ones run serially."""
BATTIN_BAND = 0.1
"""|x - 1| below this uses Battin's series for T(x) (zero revolutions): Lancaster's form loses digits to
cancellation towards the parabola (~2e-13 relative at |x - 1| = 0.01, 4e-14 at 0.1) where the series
stays at ~1e-14 (checked against extended precision)."""


@njit(cache=True)
def _hyp2f1b(z):
    """Gauss hypergeometric 2F1(3, 1; 5/2; z) by its series (|z| small near the parabola)."""
    if z >= 1.0:
        return math.inf
    res = 1.0
    term = 1.0
    for j in range(200):
        term *= (3.0 + j) * (1.0 + j) / (2.5 + j) * z / (j + 1.0)
        res += term
        if abs(term) <= 1e-17 * abs(res):
            break
    return res


@njit(cache=True)
def _tof(x, lam, m):
    """Non-dimensional time of flight T(x) for lambda and m revolutions (Izzo 2015, eqs. 18-20)."""
    omx2 = 1.0 - x * x
    y = math.sqrt(1.0 - lam * lam * omx2)
    if m == 0 and abs(x - 1.0) < BATTIN_BAND:
        eta = y - lam * x
        s1 = 0.5 * (1.0 - lam - x * eta)
        q = 4.0 / 3.0 * _hyp2f1b(s1)
        return 0.5 * (eta * eta * eta * q + 4.0 * lam * eta)
    if omx2 > 0.0:  # ellipse: cos psi = x y + lambda (1 - x^2), sin psi = (y - x lambda) sqrt(1 - x^2)
        sq = math.sqrt(omx2)
        psi = math.atan2((y - x * lam) * sq, x * y + lam * omx2)
        return ((psi + m * math.pi) / sq - x + lam * y) / omx2
    # hyperbola
    sq = math.sqrt(-omx2)
    psi = math.asinh((y - x * lam) * sq)
    return (psi / sq - x + lam * y) / omx2


@njit(cache=True)
def _dtof(x, t, lam):
    """dT/dx, d2T/dx2, d3T/dx3 at x where T(x) = t (Izzo 2015, eq. 22)."""
    l2 = lam * lam
    l3 = l2 * lam
    omx2 = 1.0 - x * x
    y = math.sqrt(1.0 - l2 * omx2)
    y2 = y * y
    y3 = y2 * y
    d1 = (3.0 * t * x - 2.0 + 2.0 * l3 * x / y) / omx2
    d2 = (3.0 * t + 5.0 * x * d1 + 2.0 * (1.0 - l2) * l3 / y3) / omx2
    d3 = (7.0 * x * d2 + 8.0 * d1 - 6.0 * (1.0 - l2) * l2 * l3 * x / (y3 * y2)) / omx2
    return d1, d2, d3


@njit(cache=True)
def _householder(t_star, x0, lam, m, tol, max_iter):
    """Solve T(x) = t_star from x0; returns (x, iterations, converged)."""
    x = x0
    for it in range(1, max_iter + 1):
        t = _tof(x, lam, m)
        if abs(x - 1.0) < 1e-9:
            # eq. 22 is 0/0 at the parabola x = 1: take the derivatives a little inside the ellipse
            # (a relative error of ~1e-6 in them only slows the last step)
            xe = x - 1e-6
            d1, d2, d3 = _dtof(xe, _tof(xe, lam, m), lam)
        else:
            d1, d2, d3 = _dtof(x, t, lam)
        delta = t - t_star
        d1s = d1 * d1
        den = d1 * (d1s - delta * d2) + d3 * delta * delta / 6.0
        if den == 0.0 or not math.isfinite(den):
            return x, it, False
        xn = x - delta * (d1s - 0.5 * delta * d2) / den
        if not math.isfinite(xn):
            return xn, it, False
        err = abs(xn - x)
        x = xn
        if err < tol:
            return x, it, True
    return x, max_iter, False


@njit(cache=True)
def _tmin(lam, m, t00):
    """Minimum T over x of the m-revolution curve (Halley on dT/dx = 0 from x = 0); returns (x, Tmin)."""
    x = 0.0
    t = t00 + m * math.pi
    for _ in range(MAX_ITER_TMIN):
        d1, d2, d3 = _dtof(x, t, lam)
        den = d2 * d2 - 0.5 * d1 * d3
        if d1 == 0.0 or den == 0.0:
            break
        xn = x - d1 * d2 / den
        if not (xn > -1.0 and xn < 1.0):
            break
        err = abs(xn - x)
        x = xn
        t = _tof(x, lam, m)
        if err < 1e-13:
            break
    return x, t


_SPLIT = 134217729.0  # 2^27 + 1, Dekker's splitting constant


@njit(cache=True)
def _two_product(a, b):
    """p, e with p = fl(a b) and a b = p + e exactly (Dekker 1971)."""
    p = a * b
    t = _SPLIT * a
    ah = t - (t - a)
    al = a - ah
    t = _SPLIT * b
    bh = t - (t - b)
    bl = b - bh
    e = ((ah * bh - p) + ah * bl + al * bh) + al * bl
    return p, e


@njit(cache=True)
def _diff_of_products(a, b, c, d):
    """a b - c d to nearly full relative precision, also when the two products nearly cancel."""
    p1, e1 = _two_product(a, b)
    p2, e2 = _two_product(c, d)
    return (p1 - p2) + (e1 - e2)


@njit(cache=True)
def _fail_columns(v1, v2, status, iters, j0, code):
    for j in range(j0, status.shape[0]):
        status[j] = code
        iters[j] = 0
        for i in range(3):
            v1[j, i] = math.nan
            v2[j, i] = math.nan


@njit(cache=True)
def _izzo_one(r1, r2, tof, mu, max_revs, prograde, v1, v2, status, iters):
    """One Lambert problem: fills v1, v2 (1+2*max_revs, 3), status and iters (1+2*max_revs,)."""
    r1n = math.sqrt(r1[0] * r1[0] + r1[1] * r1[1] + r1[2] * r1[2])
    r2n = math.sqrt(r2[0] * r2[0] + r2[1] * r2[1] + r2[2] * r2[2])
    if not (r1n > 0.0 and r2n > 0.0 and math.isfinite(r1n) and math.isfinite(r2n)):
        _fail_columns(v1, v2, status, iters, 0, BAD_INPUT)
        return
    if not (tof > 0.0 and math.isfinite(tof)):
        _fail_columns(v1, v2, status, iters, 0, BAD_TOF)
        return
    # geometry without cancellation near 0 and 180 degrees: with h = r1 x r2 (compensated products when
    # nearly collinear), D = r1 r2 - r1.r2 and S = r1 r2 + r1.r2, D S = |h|^2; one of them is free of
    # cancellation and gives the other; then c^2 = (r1 - r2)^2 + 2 D and lambda^2 = 1 - c/s = S / (2 s^2)
    hx = r1[1] * r2[2] - r1[2] * r2[1]
    hy = r1[2] * r2[0] - r1[0] * r2[2]
    hz = r1[0] * r2[1] - r1[1] * r2[0]
    rr = r1n * r2n
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    if hn < 1e-3 * rr:
        hx = _diff_of_products(r1[1], r2[2], r1[2], r2[1])
        hy = _diff_of_products(r1[2], r2[0], r1[0], r2[2])
        hz = _diff_of_products(r1[0], r2[1], r1[1], r2[0])
        hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    if not hn >= DEGENERATE_SIN * rr:
        _fail_columns(v1, v2, status, iters, 0, DEGENERATE)
        return
    dot = r1[0] * r2[0] + r1[1] * r2[1] + r1[2] * r2[2]
    if dot >= 0.0:
        s_plus = rr + dot
        d_minus = hn * hn / s_plus
    else:
        d_minus = rr - dot
        s_plus = hn * hn / d_minus
    dr = r1n - r2n
    cn = math.sqrt(dr * dr + 2.0 * d_minus)
    s = 0.5 * (r1n + r2n + cn)
    hx /= hn
    hy /= hn
    hz /= hn
    i1x, i1y, i1z = r1[0] / r1n, r1[1] / r1n, r1[2] / r1n
    i2x, i2y, i2z = r2[0] / r2n, r2[1] / r2n, r2[2] / r2n
    lam2 = s_plus / (2.0 * s * s)
    lam = math.sqrt(lam2)
    # orbit normal: +h for the short way; prograde motion wants a positive z component
    sgn = 1.0
    if hz < 0.0:
        sgn = -1.0
    if not prograde:
        sgn = -sgn
    if sgn < 0.0:
        lam = -lam
    # tangential unit vectors (n x i) with n = sgn * h
    t1x = sgn * (hy * i1z - hz * i1y)
    t1y = sgn * (hz * i1x - hx * i1z)
    t1z = sgn * (hx * i1y - hy * i1x)
    t2x = sgn * (hy * i2z - hz * i2y)
    t2y = sgn * (hz * i2x - hx * i2z)
    t2z = sgn * (hx * i2y - hy * i2x)

    t_star = math.sqrt(2.0 * mu / (s * s * s)) * tof
    gamma = math.sqrt(0.5 * mu * s)
    rho = dr / cn
    sigma = math.sqrt(2.0 * d_minus) / cn
    t00 = math.acos(lam) + lam * math.sqrt(max(0.0, 1.0 - lam * lam))
    t1 = 2.0 / 3.0 * (1.0 - lam * lam * lam)

    # highest revolution count with a solution
    m_max = int(math.floor(t_star / math.pi))
    if m_max > max_revs:
        m_max = max_revs
    elif m_max > 0 and t_star < t00 + m_max * math.pi:
        _, tm = _tmin(lam, m_max, t00)
        if tm > t_star:
            m_max -= 1

    ncol = 1 + 2 * m_max
    for j in range(ncol):
        if j == 0:
            if t_star >= t00:
                x0 = (t00 / t_star) ** (2.0 / 3.0) - 1.0
            elif t_star <= t1:
                x0 = 2.5 * t1 * (t1 - t_star) / (t_star * (1.0 - lam2 * lam2 * lam)) + 1.0
            else:
                x0 = (t_star / t00) ** (math.log(2.0) / math.log(t1 / t00)) - 1.0
            x, it, conv = _householder(t_star, x0, lam, 0, TOL_ZERO_REV, MAX_ITER_ZERO_REV)
        else:
            m = (j + 1) // 2
            if j % 2 == 1:  # left branch
                q = ((m * math.pi + math.pi) / (8.0 * t_star)) ** (2.0 / 3.0)
            else:  # right branch
                q = ((8.0 * t_star) / (m * math.pi)) ** (2.0 / 3.0)
            x0 = (q - 1.0) / (q + 1.0)
            x, it, conv = _householder(t_star, x0, lam, m, TOL_MULTI_REV, MAX_ITER_MULTI_REV)
        iters[j] = it
        if not conv or not (x > -1.0) or (j > 0 and not x < 1.0):
            status[j] = NOT_CONVERGED
            for i in range(3):
                v1[j, i] = math.nan
                v2[j, i] = math.nan
            continue
        y = math.sqrt(1.0 - lam2 * (1.0 - x * x))
        a = lam * y - x
        b = rho * (lam * y + x)
        vr1 = gamma * (a - b) / r1n
        vr2 = -gamma * (a + b) / r2n
        vt = gamma * sigma * (y + lam * x)
        vt1 = vt / r1n
        vt2 = vt / r2n
        v1[j, 0] = vr1 * i1x + vt1 * t1x
        v1[j, 1] = vr1 * i1y + vt1 * t1y
        v1[j, 2] = vr1 * i1z + vt1 * t1z
        v2[j, 0] = vr2 * i2x + vt2 * t2x
        v2[j, 1] = vr2 * i2y + vt2 * t2y
        v2[j, 2] = vr2 * i2z + vt2 * t2z
        status[j] = OK
    if ncol < status.shape[0]:
        _fail_columns(v1, v2, status, iters, ncol, NO_SOLUTION)


@njit(cache=True)
def _izzo_serial(r1, r2, tof, mu, max_revs, prograde, v1, v2, status, iters):
    for k in range(r1.shape[0]):
        _izzo_one(r1[k], r2[k], tof[k], mu, max_revs, prograde, v1[k], v2[k], status[k], iters[k])


@njit(cache=True, parallel=True)
def _izzo_parallel(r1, r2, tof, mu, max_revs, prograde, v1, v2, status, iters):
    for k in prange(r1.shape[0]):
        _izzo_one(r1[k], r2[k], tof[k], mu, max_revs, prograde, v1[k], v2[k], status[k], iters[k])


def izzo2015_kernel(r1, r2, tof, mu, max_revs, prograde, v1, v2, status, iters, parallel=None):
    """Low-level batch solve into preallocated arrays; no validation, never raises on failures.

    r1, r2: C-contiguous float64 (n, 3); tof: float64 (n,); v1, v2: float64 (n, 1+2*max_revs, 3);
    status, iters: int64 (n, 1+2*max_revs).
    """
    if parallel is None:
        parallel = r1.shape[0] >= PARALLEL_THRESHOLD
    kernel = _izzo_parallel if parallel else _izzo_serial
    kernel(r1, r2, tof, float(mu), int(max_revs), bool(prograde), v1, v2, status, iters)


@dataclass(frozen=True)
class LambertResult:
    """Solutions of n Lambert problems with ``1 + 2*max_revs`` columns each.

    v1, v2: (n, ncol, 3) departure and arrival velocities (NaN where no solution); ok: (n, ncol) bool;
    status, iterations: (n, ncol) int arrays (codes in ``STATUS_MESSAGES``); revs: (ncol,) the number of
    complete revolutions of each column (0, 1, 1, 2, 2, ...).
    """

    v1: np.ndarray
    v2: np.ndarray
    ok: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    revs: np.ndarray

    @property
    def success(self) -> bool:
        """True when every zero-revolution column converged."""
        return bool(np.all(self.ok[:, 0]))

    @property
    def message(self) -> str:
        if self.status.size == 0:
            return "no problems"
        counts = {int(c): int(k) for c, k in zip(*np.unique(self.status, return_counts=True))}
        return "; ".join(f"{k} {STATUS_MESSAGES[c]}" for c, k in sorted(counts.items()))


def _as_problems(r1, r2, tof):
    return _as_batch(r1, r2, tof, ("r1", "r2", "tof"))


@lru_cache(maxsize=64)
def _revs(max_revs):
    revs = np.concatenate([[0], np.repeat(np.arange(1, max_revs + 1), 2)]).astype(np.int64)
    revs.flags.writeable = False
    return revs


def izzo2015(r1, r2, tof, mu, max_revs=0, prograde=True, parallel=None) -> LambertResult:
    """Solve n Lambert problems (Izzo 2015): all solutions up to ``max_revs`` revolutions.

    r1, r2: (n, 3) or (3,) positions (km); tof: (n,) or scalar (s); mu (km^3/s^2); broadcast together.
    ``prograde`` True selects the transfer whose angular momentum has a positive z component (False the
    other). Returns a ``LambertResult`` with v1, v2 (n, 1+2*max_revs, 3) in km/s: column 0 zero
    revolutions, then per revolution count M = 1..max_revs the left (column 2M-1) and right (2M) branch.
    Per-problem failures are statuses (NaN velocities, ok False). Raises ValueError only for bad
    arguments (shapes, mu <= 0, max_revs < 0). ``parallel`` None picks by ``PARALLEL_THRESHOLD``.
    """
    r1, r2, tof = _as_problems(r1, r2, tof)
    mu = float(mu)
    if not (mu > 0.0 and math.isfinite(mu)):
        raise ValueError(f"expected mu > 0, got {mu!r}")
    if isinstance(max_revs, bool) or int(max_revs) != max_revs or max_revs < 0:
        raise ValueError(f"expected max_revs a non-negative integer, got {max_revs!r}")
    max_revs = int(max_revs)
    n = r1.shape[0]
    ncol = 1 + 2 * max_revs
    v1 = np.empty((n, ncol, 3))
    v2 = np.empty((n, ncol, 3))
    status = np.empty((n, ncol), dtype=np.int64)
    iters = np.empty((n, ncol), dtype=np.int64)
    izzo2015_kernel(r1, r2, tof, mu, max_revs, bool(prograde), v1, v2, status, iters, parallel)
    return LambertResult(v1, v2, status == OK, status, iters, _revs(max_revs))


@dataclass(frozen=True)
class LambertChoice:
    """Per-problem lowest-cost Lambert solution chosen by ``best_dv``.

    column: (n,) chosen column of the result (-1 when no column has a solution); revs: (n,) its
    revolution count (-1 if none); dv: (n,) total cost (inf if none); dv_dep, dv_arr: (n,) the two
    parts; v1, v2: (n, 3) the chosen velocities (NaN if none); ok: (n,) bool.
    """

    column: np.ndarray
    revs: np.ndarray
    dv: np.ndarray
    dv_dep: np.ndarray
    dv_arr: np.ndarray
    v1: np.ndarray
    v2: np.ndarray
    ok: np.ndarray


def best_dv(result: LambertResult, v_dep_ref=None, v_arr_ref=None, dep_free=0.0, arr_free=0.0) -> LambertChoice:
    """Pick, for each problem, the solution column of lowest impulse.

    The cost of column j is dv_dep + dv_arr with dv_dep = max(0, |v1_j - v_dep_ref| - dep_free) and
    dv_arr = max(0, |v2_j - v_arr_ref| - arr_free); a reference left None contributes 0 (at least one is
    required). References are (n, 3) or (3,) (km/s). ``dep_free`` models a free launch excess (GTOC4:
    4 km/s). Ties keep the lowest column (fewest revolutions). Problems with no solution get column -1.
    """
    if v_dep_ref is None and v_arr_ref is None:
        raise ValueError("expected v_dep_ref or v_arr_ref, got neither")
    n, ncol = result.ok.shape
    cost_dep = np.zeros((n, ncol))
    cost_arr = np.zeros((n, ncol))
    for name, ref, vv, free, out in (
        ("v_dep_ref", v_dep_ref, result.v1, dep_free, cost_dep),
        ("v_arr_ref", v_arr_ref, result.v2, arr_free, cost_arr),
    ):
        if ref is None:
            continue
        ref = np.asarray(ref, dtype=np.float64)
        if ref.shape not in ((3,), (n, 3)) and not (ref.ndim == 2 and ref.shape == (1, 3)):
            raise ValueError(f"expected {name} of shape ({n}, 3) or (3,), got {ref.shape}")
        d = np.linalg.norm(vv - ref.reshape(-1, 1, 3), axis=2)
        out[...] = np.maximum(0.0, d - float(free))
    cost = np.where(result.ok, cost_dep + cost_arr, np.inf)
    col = np.argmin(cost, axis=1)
    rows = np.arange(n)
    any_ok = result.ok.any(axis=1)
    col = np.where(any_ok, col, -1)
    safe = np.where(any_ok, col, 0)
    nan3 = np.full((n, 3), np.nan)
    return LambertChoice(
        column=col,
        revs=np.where(any_ok, result.revs[safe], -1),
        dv=np.where(any_ok, cost[rows, safe], np.inf),
        dv_dep=np.where(any_ok, cost_dep[rows, safe], np.inf),
        dv_arr=np.where(any_ok, cost_arr[rows, safe], np.inf),
        v1=np.where(any_ok[:, None], result.v1[rows, safe], nan3),
        v2=np.where(any_ok[:, None], result.v2[rows, safe], nan3),
        ok=any_ok,
    )
