"""The multipoint boundary-value problem of a tour: unknowns, residuals and the block-sparse Jacobian.

Events e = 0..K: the launch from Earth (e = 0), the flybys e = 1..K-1, the rendezvous e = K. Leg k runs from
event k-1 to event k and is cut into ``n_arcs[k-1]`` arcs of equal duration (multiple shooting). Every arc
starts at a node; the nodes and their unknowns (scaled units of :mod:`kust.indirect.dynamics`) are

- the launch node: p_r, p_v (6). The state is Earth's position, its velocity plus v_inf, and m0;
- a flyby node (event k): v, m, p_r, p_v (10) and the flyby epoch t_k; the position is the asteroid's;
- an interior node: the whole state and costate (13).

The residuals at the end of every arc:

- into an interior node: continuity of all 13 components;
- into flyby k: position on the asteroid (3), velocity (3), mass (1) and primer p_v (3) continuous, and the
  stationarity condition of the free flyby epoch, (p_r(t_k-) - p_r(t_k+)) . (v(t_k) - v_A(t_k)) = 0 (1): the
  Hamiltonian jumps by the multiplier of the interior position constraint times the asteroid's velocity
  (Bryson & Ho 1975, interior-point constraints). p_r itself jumps freely;
- into the rendezvous: position and velocity of the asteroid (6).

The unknowns and residuals balance: 6 + 13 n_interior + 11 (K-1) each. The launch and final epochs are fixed
(the tour's); the flyby epochs are free.

Homotopy parameters (``Settings``): ``eps`` relaxes every velocity condition by (1 - eps) times the tour's
impulse there, so that at eps = 0 the tour itself (Lambert arcs, zero costates, no thrust) solves the problem
exactly, and at eps = 1 the velocity is continuous; ``eta`` turns the launch v_inf (fixed magnitude) from the
tour's direction to the primer's, p_v(t_s) / |p_v(t_s)|, the launch transversality condition of an active
|v_inf| bound; ``beta`` and ``s`` are the control law's (``dynamics``).

Derivatives are exact: each arc's state transition matrix and its derivative in the continuation parameter
come from one complex-step integration (``dynamics.flow``); the small start and end maps of each arc are
differentiated by complex step too, and chained. The Jacobian has one block row per arc.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

from .. import bodies as Bd
from . import dynamics as D

HSTEP = 1e-30
KIND_LAUNCH, KIND_FLYBY, KIND_INTERIOR = 0, 1, 2
NU = {KIND_LAUNCH: 6, KIND_FLYBY: 10, KIND_INTERIOR: 13}
PARAMS = ("eps", "eta", "beta", "s")


@dataclass(frozen=True)
class Settings:
    """The homotopy and control-law parameters, and which one is the continuation parameter."""

    law: int = D.LAW_QUADRATIC
    eps: float = 1.0
    eta: float = 0.0
    beta: float = 0.0
    s: float = 1.0
    param: str = "eps"
    rtol: float = 1e-11
    atol: float = 1e-12
    max_steps: int = 200000

    def __post_init__(self):
        if self.param not in PARAMS:
            raise ValueError(f"param: expected one of {PARAMS}, got {self.param!r}")

    def with_param(self, value):
        return replace(self, **{self.param: value})


@dataclass(frozen=True)
class TourSpec:
    """A tour in scaled units, ready for the boundary-value problem.

    bodies: K+1 names (EARTH first); mjd0: the tour's event epochs (K+1); t_ref_mjd: the epoch of t = 0;
    vinf: the launch v_inf used (3, scaled; |vinf| <= the bound); dv_launch: the tour's launch velocity
    beyond it (3); dv: (K, 3) the tour's impulse at each event 1..K (departure minus arrival at a flyby,
    asteroid minus arrival at the rendezvous); n_arcs: arcs per leg (K).
    """

    bodies: tuple
    mjd0: tuple
    t_ref_mjd: float
    vinf: np.ndarray
    dv_launch: np.ndarray
    dv: np.ndarray
    n_arcs: tuple
    vinf_max: float
    table: object = field(default=None, compare=False, repr=False)
    free_vinf: bool = False
    """The launch v_inf is 3 more unknowns (the |v_inf| bound inactive): with ``eta`` they move from ``vinf``
    along the primer to the transversality condition p_v(t_s) = 0 of a free launch velocity."""

    @property
    def K(self) -> int:
        return len(self.bodies) - 1

    def body_index(self):
        table = self.table or Bd.gtoc4_with_earth()
        return table, table.index(list(self.bodies))


class Layout:
    """Index bookkeeping: nodes, arcs, the epochs, and where each unknown and residual lives."""

    def __init__(self, spec: TourSpec):
        self.spec = spec
        K = spec.K
        self.nodes = []  # (kind, leg k (1-based), fraction, event index or -1)
        for k in range(1, K + 1):
            n = int(spec.n_arcs[k - 1])
            for i in range(n):
                if i == 0:
                    kind = KIND_LAUNCH if k == 1 else KIND_FLYBY
                    self.nodes.append((kind, k, 0.0, k - 1))
                else:
                    self.nodes.append((KIND_INTERIOR, k, i / n, -1))
        # epoch unknowns: flybys 1..K-1
        self.t_index = {}
        off = 0
        self.u_slices = []
        for kind, k, frac, e in self.nodes:
            nu = NU[kind] + (3 if kind == KIND_LAUNCH and spec.free_vinf else 0)
            self.u_slices.append(slice(off, off + nu))
            off += nu
            if kind == KIND_FLYBY:
                self.t_index[e] = off
                off += 1
        self.nz = off
        # arcs: arc j starts at node j and ends at node j+1 (or at the rendezvous for the last)
        self.res_slices = []
        roff = 0
        for j in range(len(self.nodes)):
            nxt = self.nodes[j + 1] if j + 1 < len(self.nodes) else None
            nr = 6 if nxt is None else (11 if nxt[0] == KIND_FLYBY else 13)
            if j == 0 and spec.free_vinf:
                nr += 3  # the launch conditions (1 - eta)(w - vinf) - eta p_v(t_s) = 0
            self.res_slices.append(slice(roff, roff + nr))
            roff += nr
        self.nf = roff
        if self.nf != self.nz:
            raise AssertionError(f"unbalanced problem: {self.nz} unknowns, {self.nf} residuals")

    def row_tolerances(self):
        """Per-residual bounds (scaled) within which a point is a trajectory the solution file accepts: state
        continuity at interior nodes to ~0.15 km, 1e-6 km/s and 1.5e-4 kg (the file's per-interval tolerances
        are 1 km, 1e-5 km/s, 1e-3 kg), flyby and rendezvous positions to ~15 km (the rule is 1000 km), the
        rendezvous velocity to ~1 cm/s (the rule is 1 m/s); the costate conditions only shape the control,
        to 1e-3 (a thrust jump of ~0.1 % at a node, far inside the file's tolerances)."""
        R, V, Mm, P = 1e-9, 3e-8, 1e-7, 1e-3
        out = np.empty(self.nf)
        for j, rs in enumerate(self.res_slices):
            nxt = self.nodes[j + 1] if j + 1 < len(self.nodes) else None
            if nxt is None:
                tol = [100 * R] * 3 + [10 * V] * 3
            elif nxt[0] == KIND_FLYBY:
                tol = [100 * R] * 3 + [V] * 3 + [Mm] + [P] * 3 + [P]
            else:
                tol = [R] * 3 + [V] * 3 + [Mm] + [P] * 6
            tol += [P] * (rs.stop - rs.start - len(tol))  # the free launch velocity's conditions
            out[rs] = tol
        return out

    def event_time(self, z, e, t0):
        """Epoch of event e (scaled, complex allowed via z)."""
        if e in self.t_index:
            return z[self.t_index[e]]
        return t0[e]


class MultipointProblem:
    """The boundary-value problem of a tour as a ``System`` of the shooting core (residual, Jacobian)."""

    def __init__(self, spec: TourSpec, settings: Settings):
        self.spec = spec
        self.settings = settings
        self.layout = Layout(spec)
        self.table, self.idx = spec.body_index()
        self.t0 = np.array([(m - spec.t_ref_mjd) / D.TU_DAYS for m in spec.mjd0])
        self.last_status = 0
        self.nfev = 0
        self.njev = 0
        self.n_integrations = 0
        self.time_integration = 0.0
        self._cache = {}
        self._cols_cache = {}

    # ------------------------------------------------------------------ bodies
    def body(self, e, t):
        """(r, v, a) of event e's body at scaled epoch t (complex t: first-order exact by its derivatives)."""
        tr = float(np.real(t))
        key = (e, tr)
        got = self._cache.get(key)
        if got is None:
            r, v = self.table.state_at(self.idx[e:e + 1], np.array([self.spec.t_ref_mjd + tr * D.TU_DAYS]))
            r = r[0] / D.DU_KM
            v = v[0] / D.VU_KMS
            a = -r / np.linalg.norm(r) ** 3
            got = (r, v, a)
            if len(self._cache) > 4096:
                self._cache.clear()
            self._cache[key] = got
        r, v, a = got
        ti = np.imag(t)
        return r + 1j * ti * v, v + 1j * ti * a, a

    def body_cols(self, e, t):
        """(r, v) (ncol, 3) complex of event e's body at the columns' epochs t (ncol,): the real parts of a
        complex-step batch share one epoch, so one ephemeris evaluation serves every column."""
        t = np.asarray(t)
        r, v, a = self.body(e, float(np.real(t[0])))
        if np.any(np.real(t) != np.real(t[0])):
            raise AssertionError("columns of one arc must share the real epoch")
        ti = np.imag(t)[:, None]
        return r[None, :] + 1j * ti * v[None, :], v[None, :] + 1j * ti * a[None, :]

    # ------------------------------------------------------------------ node times
    def node_time(self, z, j):
        """Scaled epoch of node j, and its dependence (epoch event, weight) pairs."""
        kind, k, frac, e = self.layout.nodes[j]
        ta = self.layout.event_time(z, k - 1, self.t0)
        tb = self.layout.event_time(z, k, self.t0)
        return ta + frac * (tb - ta), ((k - 1, 1.0 - frac), (k, frac))

    def arc_end_time(self, z, j):
        nodes = self.layout.nodes
        if j + 1 < len(nodes) and nodes[j + 1][1] == nodes[j][1]:
            return self.node_time(z, j + 1)
        k = nodes[j][1]
        return self.layout.event_time(z, k, self.t0), ((k, 1.0),)

    # ------------------------------------------------------------------ start and end maps (column-vectorised)
    def start_state(self, j, u, t, st: Settings):
        """Arc j's initial 13-state from its node's unknowns u (ncol, nu) and epoch t (ncol,), complex."""
        kind, k, frac, e = self.layout.nodes[j]
        ncol = u.shape[0]
        Y = np.zeros((ncol, D.NY), dtype=complex)
        if kind == KIND_INTERIOR:
            Y[:] = u
            return Y
        rb, vb = self.body_cols(e, t)
        Y[:, 0:3] = rb
        if kind == KIND_LAUNCH:
            vinf = u[:, 6:9] if self.spec.free_vinf else self.launch_vinf(u[:, 3:6], st)
            Y[:, 3:6] = vb + vinf + (1.0 - st.eps_c)[:, None] * self.spec.dv_launch[None, :]
            Y[:, 6] = 1.0
            Y[:, 7:13] = u[:, 0:6]
        else:
            Y[:, 3:13] = u
        return Y

    def launch_residual(self, u, st):
        """The free launch velocity's conditions (3), columns complex: (1 - eta)(w - vinf) - eta p_v(t_s).

        Along the path w = vinf + eta/(1 - eta) p_v(t_s): the launch velocity moves along the primer, the
        direction in which added launch velocity lowers the cost, until p_v(t_s) = 0 at eta = 1."""
        eta = st.eta_c[:, None]
        return (1.0 - eta) * (u[:, 6:9] - self.spec.vinf[None, :]) - eta * u[:, 3:6]

    def launch_vinf(self, pv, st):
        spec = self.spec
        if spec.free_vinf:
            raise AssertionError("launch_vinf is the fixed-magnitude launch; a free launch velocity is an unknown")
        V = np.linalg.norm(spec.vinf)
        if np.all(np.real(st.eta_c) == 0.0) and np.all(np.imag(st.eta_c) == 0.0):
            return np.broadcast_to(spec.vinf, pv.shape).astype(complex)
        uhat = spec.vinf / V
        rho = np.sqrt(np.sum(pv * pv, axis=1))
        d = (1.0 - st.eta_c)[:, None] * uhat[None, :] + st.eta_c[:, None] * pv / rho[:, None]
        dn = np.sqrt(np.sum(d * d, axis=1))
        return V * d / dn[:, None]

    def end_residual(self, j, y, un, t, st: Settings):
        """Residuals at the end of arc j from its final state y (ncol, 13), the next node's unknowns un
        (ncol, nu_next) and the end epoch t (ncol,), complex."""
        nodes = self.layout.nodes
        ncol = y.shape[0]
        relax = (1.0 - st.eps_c)[:, None]
        nxt = nodes[j + 1] if j + 1 < len(nodes) else None
        if nxt is not None and nxt[0] == KIND_INTERIOR:
            return y - un
        e = nodes[j][1]  # the event this leg ends at
        rb, vb = self.body_cols(e, t)
        dv = self.spec.dv[e - 1][None, :]
        if nxt is None:  # rendezvous
            out = np.empty((ncol, 6), dtype=complex)
            out[:, 0:3] = y[:, 0:3] - rb
            out[:, 3:6] = y[:, 3:6] - vb + relax * dv
            return out
        out = np.empty((ncol, 11), dtype=complex)
        out[:, 0:3] = y[:, 0:3] - rb
        out[:, 3:6] = y[:, 3:6] - un[:, 0:3] + relax * dv
        out[:, 6] = y[:, 6] - un[:, 3]
        out[:, 7:10] = y[:, 10:13] - un[:, 7:10]
        out[:, 10] = np.sum((y[:, 7:10] - un[:, 4:7]) * (y[:, 3:6] - vb), axis=1)
        return out

    # ------------------------------------------------------------------ evaluation
    def _settings_cols(self, st, ncol, pcol):
        """Complex per-column law parameters; column pcol (or none if < 0) carries the parameter's step."""
        key = (st, ncol, pcol)
        got = self._cols_cache.get(key)
        if got is None:
            vals = {}
            for name in PARAMS:
                a = np.full(ncol, complex(getattr(st, name)))
                if name == st.param and 0 <= pcol < ncol:
                    a[pcol] += 1j * HSTEP
                vals[name] = a
            got = _Cols(st, vals)
            if len(self._cols_cache) > 64:
                self._cols_cache.clear()
            self._cols_cache[key] = got
        return got

    def _unknowns(self, z, j):
        return z[self.layout.u_slices[j]]

    def _next_unknowns(self, z, j):
        if j + 1 < len(self.layout.nodes):
            return z[self.layout.u_slices[j + 1]]
        return np.zeros(0)

    def evaluate(self, z, param=None, jacobian=False, with_param=False):
        st = self.settings if param is None else self.settings.with_param(float(param))
        z = np.asarray(z, dtype=float)
        L = self.layout
        f = np.empty(L.nf)
        rows, cols, vals = [], [], []
        dfdp = np.zeros(L.nf) if with_param else None
        self.last_status = 0
        for j in range(len(L.nodes)):
            rs = L.res_slices[j]
            u = self._unknowns(z, j)
            un = self._next_unknowns(z, j)
            ta, deps_a = self.node_time(z, j)
            tb, deps_b = self.arc_end_time(z, j)
            ta = float(ta)
            tb = float(tb)
            if not tb > ta:
                f[:] = np.nan
                self.last_status = 3
                return f, None, dfdp
            nu = u.size
            if not jacobian:
                cst = self._settings_cols(st, 1, -1)
                Y0 = self.start_state(j, u[None, :].astype(complex), np.array([ta], dtype=complex), cst)
                Yf = np.empty_like(Y0)
                t1 = time.perf_counter()
                _, _, status = D.flow(Y0, tb - ta, st.law, cst.beta, cst.s, st.rtol, st.atol, st.max_steps, Yf)
                self.time_integration += time.perf_counter() - t1
                self.n_integrations += 1
                if status:
                    self.last_status = int(status)
                g = self.end_residual(j, Yf, un[None, :].astype(complex), np.array([tb], dtype=complex), cst)
                if j == 0 and self.spec.free_vinf:
                    g = np.concatenate([g, self.launch_residual(u[None, :].astype(complex), cst)], axis=1)
                f[rs] = g[0].real
                continue
            # start map: columns = [base, u_0.., t_a, param]
            nS = nu + 2
            cS = self._settings_cols(st, nS + 1, nS)
            U = np.tile(u.astype(complex), (nS + 1, 1))
            T = np.full(nS + 1, ta, dtype=complex)
            for c in range(nu):
                U[c + 1, c] += 1j * HSTEP
            T[nu + 1] += 1j * HSTEP
            Ys = self.start_state(j, U, T, cS)
            Ya = Ys[0].real.copy()
            dS = Ys[1:].imag / HSTEP  # (nS, 13): rows u.., t_a, param
            # flow: 13 unit columns + the parameter column
            cF = self._settings_cols(st, D.NY + 2, D.NY + 1)
            YF = np.tile(Ya.astype(complex), (D.NY + 2, 1))
            for c in range(D.NY):
                YF[c + 1, c] += 1j * HSTEP
            Yf = np.empty_like(YF)
            t1 = time.perf_counter()
            _, _, status = D.flow(YF, tb - ta, st.law, cF.beta, cF.s, st.rtol, st.atol, st.max_steps, Yf)
            self.time_integration += time.perf_counter() - t1
            self.n_integrations += 1
            if status:
                self.last_status = int(status)
            yb = Yf[0].real.copy()
            Phi = (Yf[1:D.NY + 1].imag / HSTEP).T  # dy_b / dY_a
            dflow_dp = Yf[D.NY + 1].imag / HSTEP
            fb = np.empty(D.NY, dtype=complex)
            D.rhs(yb.astype(complex), st.law, complex(st.beta), complex(st.s), fb)
            fb = fb.real
            # dy_b / d(u, t_a, p)
            dyb = Phi @ dS.T  # (13, nS)
            dyb[:, nu] -= fb  # the duration shrinks as t_a grows
            dyb[:, nu + 1] += dflow_dp
            # end map: columns = [base, y_b.., un.., t_b, param]
            nun = un.size
            nG = D.NY + nun + 2
            cG = self._settings_cols(st, nG + 1, nG)
            Yg = np.tile(yb.astype(complex), (nG + 1, 1))
            Ug = np.tile(un.astype(complex), (nG + 1, 1))
            Tg = np.full(nG + 1, tb, dtype=complex)
            for c in range(D.NY):
                Yg[c + 1, c] += 1j * HSTEP
            for c in range(nun):
                Ug[D.NY + 1 + c, c] += 1j * HSTEP
            Tg[D.NY + nun + 1] += 1j * HSTEP
            G = self.end_residual(j, Yg, Ug, Tg, cG)
            dG = G[1:].imag / HSTEP  # (nG, nr)
            f[rs.start:rs.start + dG.shape[1]] = G[0].real
            Gy = dG[:D.NY].T
            Gu = dG[D.NY:D.NY + nun].T
            Gt = dG[D.NY + nun]
            Gp = dG[D.NY + nun + 1]
            r0 = rs.start
            nr = dG.shape[1]
            rr = np.arange(r0, r0 + nr)
            if j == 0 and self.spec.free_vinf:
                # the launch conditions, on the rows after the arc's end conditions
                cL = self._settings_cols(st, nu + 2, nu + 1)
                UL = np.tile(u.astype(complex), (nu + 2, 1))
                for c in range(nu):
                    UL[c + 1, c] += 1j * HSTEP
                gL = self.launch_residual(UL, cL)
                f[r0 + nr:rs.stop] = gL[0].real
                dL = gL[1:].imag / HSTEP  # rows: u.., param
                rrL = np.arange(r0 + nr, rs.stop)
                _add(rows, cols, vals, rrL, np.arange(L.u_slices[0].start, L.u_slices[0].stop), dL[:nu].T)
                if with_param:
                    dfdp[r0 + nr:rs.stop] = dL[nu]
            # d/du_a
            block = Gy @ dyb[:, :nu]
            us = L.u_slices[j]
            _add(rows, cols, vals, rr, np.arange(us.start, us.stop), block)
            # d/du_b
            if nun:
                un_s = L.u_slices[j + 1]
                _add(rows, cols, vals, rr, np.arange(un_s.start, un_s.stop), Gu)
            # epochs
            d_ta = Gy @ dyb[:, nu]
            d_tb = Gy @ fb + Gt
            for dep, d in ((deps_a, d_ta), (deps_b, d_tb)):
                for e, w in dep:
                    if e in L.t_index and w != 0.0:
                        _add(rows, cols, vals, rr, np.array([L.t_index[e]]), (w * d)[:, None])
            if with_param:
                dfdp[r0:r0 + nr] = Gy @ dyb[:, nu + 1] + Gp
        if not jacobian:
            self.nfev += 1
            return f, None, dfdp
        self.njev += 1
        J = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(L.nf, L.nz))
        return f, J, dfdp

    # ------------------------------------------------------------------ System protocol
    def residual(self, z, param=None):
        f, _, _ = self.evaluate(z, param)
        return f

    def jacobian(self, z, param=None, with_param=False):
        return self.evaluate(z, param, jacobian=True, with_param=with_param)


class _Cols:
    """Settings with per-column complex parameters (eps_c, eta_c, beta, s)."""

    def __init__(self, st, vals):
        self.st = st
        self.eps_c = vals["eps"]
        self.eta_c = vals["eta"]
        self.beta = vals["beta"]
        self.s = vals["s"]


def _add(rows, cols, vals, rr, cc, block):
    rows.append(np.repeat(rr, len(cc)))
    cols.append(np.tile(cc, len(rr)))
    vals.append(np.asarray(block, dtype=float).ravel())


def arc_counts(mjd, max_arc_days):
    """Arcs per leg: legs longer than ``max_arc_days`` are cut into equal arcs."""
    tofs = np.diff(np.asarray(mjd, dtype=float))
    return tuple(max(1, int(math.ceil(t / max_arc_days - 1e-9))) for t in tofs)
