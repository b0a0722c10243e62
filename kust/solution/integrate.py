"""The validator's own propagator: every interval of a trajectory file at once, in plain numpy.

Each interval between consecutive rows i and i+1 is integrated from row i with the thrust linear in time
between the two rows' thrust vectors:

    r'' = -mu r/|r|^3 + T(t)/m(t),   m' = -|T(t)|/c,   T(t) = T_i + (T_{i+1} - T_i) s,  s = (t - t_i)/h,

with T/m in N/kg = m/s^2 converted to km/s^2 (factor 1e-3) and c = Isp g0 in m/s. The mass needs no
integration: its loss is the integral of the norm of a linear vector function, which has a closed form
(used wherever the thrust's smallest norm lies near the interval, so a thrust that reverses through
zero is integrated exactly) or is smooth enough for 8-point Gauss-Legendre quadrature (elsewhere).
Position and velocity go by classical fourth-order Runge-Kutta with a fixed number of substeps per
interval, chosen from the local orbital rate so that no substep sweeps more than ``theta`` radians of
a circular orbit at the interval's smaller radius; intervals with the same substep count (powers of
two) are integrated together as one array. None of this shares code with the solver's dynamics.
"""

from __future__ import annotations

import numpy as np

from .. import constants as C

THETA = 2.0e-3
"""Largest orbital angle (rad, circular orbit at the interval's smaller radius) swept by one RK4 substep."""
MIN_SUBSTEPS = 4
MAX_SUBSTEPS = 1 << 12
"""Enough for 2e-3 rad per substep down to about 3.5 solar radii with 1-day rows."""
C_MS = C.GTOC4_ISP_S * C.G0
"""Exhaust velocity c = Isp g0, m/s (so that |T| in N over c in m/s is a mass rate in kg/s)."""

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_GL_X = 0.5 * (_GL_X + 1.0)  # nodes and weights on [0, 1]
_GL_W = 0.5 * _GL_W


class _LinearThrust:
    """T(s) = A + B s on s in [0, 1] for n intervals, with the closed form of the integral of |T|."""

    def __init__(self, t0, t1):
        self.A = np.asarray(t0, dtype=float)
        self.B = np.asarray(t1, dtype=float) - self.A
        a = np.einsum("ij,ij->i", self.B, self.B)
        b = np.einsum("ij,ij->i", self.A, self.B)
        cross = np.cross(self.A, self.B)
        safe_a = np.where(a > 0.0, a, 1.0)
        self.s_min = np.where(a > 0.0, -b / safe_a, np.inf)  # where |T| is smallest
        self.k = np.sqrt(np.einsum("ij,ij->i", cross, cross)) / safe_a  # |T(s)| = sqrt(a) sqrt((s - s_min)^2 + k^2)
        self.sqrt_a = np.sqrt(a)
        # the closed form loses digits when the minimum is far away (nearly constant thrust); quadrature is exact enough there
        self.closed = (a > 0.0) & (self.s_min > -0.5) & (self.s_min < 1.5)

    def at(self, s):
        s = np.asarray(s, dtype=float)
        return self.A + self.B * (s[..., None] if s.ndim else s)

    def _antiderivative(self, u):
        k = self.k
        big = k > 1e-150
        kk = np.where(big, k, 1.0)
        tail = np.where(big, k * k * np.arcsinh(u / kk), 0.0)
        return 0.5 * self.sqrt_a * (u * np.sqrt(u * u + k * k) + tail)

    def norm_integral(self, s):
        """Integral of |T(sigma)| d sigma from 0 to s (N; s scalar or (n,))."""
        s = np.broadcast_to(np.asarray(s, dtype=float), self.s_min.shape)
        s_min = np.where(self.closed, self.s_min, 0.0)  # (the closed form is only used where it is accurate)
        closed = self._antiderivative(s - s_min) - self._antiderivative(-s_min)
        nodes = s[:, None] * _GL_X[None, :]  # (n, 8)
        vals = np.linalg.norm(self.A[:, None, :] + self.B[:, None, :] * nodes[..., None], axis=-1)
        quad = s * (vals @ _GL_W)
        return np.where(self.closed, closed, quad)


def substeps(rows, *, theta=THETA, refine=1) -> np.ndarray:
    """RK4 substeps per interval (n-1,): a power of two, zero for a zero-length interval, times ``refine``."""
    rows = np.asarray(rows, dtype=float)
    h = np.abs(np.diff(rows[:, 0])) * C.DAY
    rad = np.linalg.norm(rows[:, 1:4], axis=1)
    rmin = np.minimum(rad[:-1], rad[1:])
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        sweep = h * np.sqrt(C.MU_SUN / rmin ** 3) / theta
    sweep = np.where(np.isfinite(sweep), sweep, MAX_SUBSTEPS)
    n = np.maximum(np.ceil(np.minimum(sweep, MAX_SUBSTEPS)), MIN_SUBSTEPS)
    n = 2.0 ** np.ceil(np.log2(n))
    n = (n * int(refine)).astype(np.int64)
    return np.where(h > 0.0, n, 0)


def _accel(r, thrust_n, m_kg):
    rr = np.einsum("ij,ij->i", r, r)
    return -C.MU_SUN * r / (rr * np.sqrt(rr))[:, None] + 1e-3 * thrust_n / m_kg[:, None]


def _rk4(y0, m0, h_s, thrust: _LinearThrust, n: int):
    """Integrate (r, v) of a group of intervals over s in [0, 1] in n equal RK4 substeps."""
    r, v = y0[:, :3].copy(), y0[:, 3:6].copy()
    ds = 1.0 / n
    dt = h_s * ds
    rate = h_s / C_MS  # kg lost per N of mean thrust over the interval

    def mass(s):
        return m0 - rate * thrust.norm_integral(s)

    half_dt = 0.5 * dt
    m_a = m0
    for j in range(n):
        s0 = j * ds
        t_a, t_b, t_c = thrust.at(s0), thrust.at(s0 + 0.5 * ds), thrust.at(s0 + ds)
        m_b, m_c = mass(s0 + 0.5 * ds), mass(s0 + ds)
        k1r, k1v = v, _accel(r, t_a, m_a)
        k2r, k2v = v + half_dt[:, None] * k1v, _accel(r + half_dt[:, None] * k1r, t_b, m_b)
        k3r, k3v = v + half_dt[:, None] * k2v, _accel(r + half_dt[:, None] * k2r, t_b, m_b)
        k4r, k4v = v + dt[:, None] * k3v, _accel(r + dt[:, None] * k3r, t_c, m_c)
        r = r + (dt / 6.0)[:, None] * (k1r + 2.0 * (k2r + k3r) + k4r)
        v = v + (dt / 6.0)[:, None] * (k1v + 2.0 * (k2v + k3v) + k4v)
        m_a = m_c
    return np.column_stack([r, v, mass(1.0)])


def propagate_intervals(rows, *, theta=THETA, refine=1):
    """End states of every interval: ``(ends (n-1, 7) of r km, v km/s, m kg; substeps (n-1,))``.

    rows: array (n, 11) in the solution columns. Interval i starts from row i with the thrust linear
    between rows i and i+1; a zero-length interval (a thrust discontinuity) returns row i's state.
    ``refine`` multiplies every substep count (the step-halving check uses 2).
    """
    rows = np.asarray(rows, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != 11:
        raise ValueError(f"expected rows of shape (n, 11), got {rows.shape}")
    if len(rows) < 2:
        return np.empty((0, 7)), np.empty(0, dtype=np.int64)
    nsub = substeps(rows, theta=theta, refine=refine)
    ends = rows[:-1, 1:8].copy()
    h_s = np.diff(rows[:, 0]) * C.DAY
    with np.errstate(all="ignore"):  # a row at the Sun's centre or with no mass gives inf/nan, which fail the check
        for n in np.unique(nsub):
            if n == 0:
                continue
            sel = np.flatnonzero(nsub == n)
            thrust = _LinearThrust(rows[sel, 8:11], rows[sel + 1, 8:11])
            ends[sel] = _rk4(rows[sel, 1:7], rows[sel, 7], h_s[sel], thrust, int(n))
    return ends, nsub


def describe(theta=THETA) -> str:
    """One line on the method, for reports."""
    return (f"RK4, substeps per interval a power of two >= {MIN_SUBSTEPS} with at most {theta:g} rad of local circular "
            f"orbital motion each; mass loss in closed form")

