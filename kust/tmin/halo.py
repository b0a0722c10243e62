"""Earth-Moon halo orbits of Ivanyukhin, Petukhov & Sung (2022) in the CR3BP, and their invariant manifolds.

The paper gives each orbit by its apolune state (x, 0, z, 0, v_y, 0) in the synodic barycentric frame
(``cr3bp``), with its period and Jacobi constant (km^2/s^2, C (L/TU)^2). ``correct`` restores exact
periodicity by differential correction of the symmetric half orbit: the state is propagated to the next
crossing of y = 0, where v_x = v_z = 0 is required; the 2 x 3 Jacobian in (x, z, v_y) (STM with the
crossing-time correction) is solved in the minimum-norm sense, so the published state moves as little
as possible (by ~1e-7). The monodromy matrix M (the STM over one period) gives the Floquet multipliers.

Manifolds: where M has a real multiplier |lambda| < 1 (L1NRHO: -0.188 and 0.496), its eigenvector v
at the apolune, carried to phase phi of the orbit by the STM, v(phi) = Phi(phi) v, is the linear stable
direction there: the state x(phi) + side eps v(phi)/|v(phi)| (eps in position-velocity norm, scaled)
propagated backwards in time lies on the stable manifold and approaches the orbit forwards in time.
Where every multiplier lies on the unit circle (L1HO and L2HO: "maximum Floquet multiplier 1",
orbitally stable) there is no stable manifold in the CR3BP; ``departure_direction`` then falls back to
the eigenvector of the non-trivial multiplier pair with the largest rotation (the fastest neighbouring
motion); a nearby trajectory then stays near the orbit. ``manifold_point_ephemeris`` runs the same backward
coast in the ephemeris model (Earth, DE421 Moon, Sun), where the CR3BP orbit is not periodic and the coast
leaves it (the module ``halo_transfer`` documents the choice).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import cr3bp as C

ORBITS = {
    "L1HO": {"state": (0.8730990324388, 0.0, 0.1906425182060, 0.0, 0.2354475477314, 0.0), "period_days": 9.677, "jacobi_kms2": 3.1086040,
             "floquet_max": 1.0},
    "L1NRHO": {"state": (0.9306744714248, 0.0, 0.2304688230602, 0.0, 0.1037746566261, 0.0), "period_days": 8.047,
               "jacobi_kms2": 3.1038796, "floquet_max": 5.32},
    "L2HO": {"state": (1.0806959653822, 0.0, 0.2023606276413, 0.0, -0.1986289716256, 0.0), "period_days": 10.265,
             "jacobi_kms2": 3.1266148, "floquet_max": 1.0},
}
"""The paper's data of the three halo orbits (apolune states, scaled; period, Jacobi constant, largest |Floquet multiplier|)."""

UNIT_TOL = 1e-3
"""Multipliers with | |lambda| - 1 | below this are on the unit circle."""


def _half_crossing(state, t_guess):
    """Propagate to the first crossing of y = 0 after t_guess/2 with the STM: (t, final state, STM)."""

    def ev(t, s, mu):
        return s[1]

    ev.terminal = False
    p = C.propagate(state, 1.5 * t_guess, stm=True, events=[ev])
    ts = [t for t in p.t_events[0] if t > 0.25 * t_guess]
    if not ts:
        raise RuntimeError("no y = 0 crossing")
    th = float(ts[0])
    q = C.propagate(state, th, stm=True)
    return th, q.state, q.stm


@dataclass(frozen=True)
class HaloOrbit:
    """A periodic halo orbit: status 0 converged (1 not), the corrected apolune state (scaled), period
    (scaled and days), Jacobi constant (scaled and km^2/s^2), monodromy and its eigen-decomposition,
    differential-correction iterations and the final half-period residual |(v_x, v_z)|."""

    status: int
    message: str
    name: str
    state: np.ndarray
    period: float
    period_days: float
    jacobi: float
    jacobi_kms2: float
    monodromy: np.ndarray
    multipliers: np.ndarray
    eigenvectors: np.ndarray
    iterations: int
    residual: float
    correction: float

    @property
    def floquet_max(self) -> float:
        return float(np.max(np.abs(self.multipliers)))

    @property
    def stable(self) -> bool:
        """Linearly stable: every multiplier on the unit circle."""
        return bool(np.all(np.abs(np.abs(self.multipliers) - 1.0) < UNIT_TOL))

    def summary(self):
        return {"orbit": self.name, "period_days": self.period_days, "jacobi_kms2": self.jacobi_kms2, "floquet_max": self.floquet_max,
                "multipliers": [[float(m.real), float(m.imag)] for m in self.multipliers], "iterations": self.iterations,
                "residual": self.residual, "correction": self.correction, "converged": self.status == 0}


def correct(state, name="halo", tol=1e-12, max_iter=12) -> HaloOrbit:
    """Differential correction of a symmetric halo orbit from the state (x, 0, z, 0, v_y, 0)."""
    s0 = np.array(state, dtype=float)
    s = s0.copy()
    # first guess of the period: the second crossing of y = 0
    t_half = None

    def ev(t, y, mu):
        return y[1]

    p = C.propagate(s, 6.0, events=[ev])
    ts = [t for t in p.t_events[0] if t > 1e-6]
    t_half = float(ts[0])
    it, res = 0, float("inf")
    status, msg = 1, f"no convergence in {max_iter} iterations"
    for it in range(1, max_iter + 1):
        th, sf, P = _half_crossing(s, 2 * t_half)
        t_half = th
        f = np.array([sf[3], sf[5]])
        res = float(np.max(np.abs(f)))
        if res < tol:
            status, msg = 0, "converged"
            break
        a = C.eom(sf)
        cols = [0, 2, 4]
        J = np.array([[P[3, j] - a[3] / sf[4] * P[1, j] for j in cols], [P[5, j] - a[5] / sf[4] * P[1, j] for j in cols]])
        d = -np.linalg.pinv(J) @ f
        s[cols] += d
    T = 2 * t_half
    M = C.propagate(s, T, stm=True).stm
    w, V = np.linalg.eig(M)
    order = np.argsort(-np.abs(w))
    return HaloOrbit(status, msg, name, s, T, C.synodic_days(T), float(C.jacobi(s)), float(C.jacobi_kms2(s)), M, w[order], V[:, order],
                     it, res, float(np.max(np.abs(s - s0))))


def halo(name: str) -> HaloOrbit:
    """One of the paper's orbits (``ORBITS``), corrected."""
    if name not in ORBITS:
        raise KeyError(name)
    return correct(ORBITS[name]["state"], name)


def stable_direction(orbit: HaloOrbit):
    """(multiplier, real eigenvector at the apolune) of the most contracting real multiplier |lambda| < 1,
    or None if the orbit has none (linearly stable orbit)."""
    best = None
    for lam, v in zip(orbit.multipliers, orbit.eigenvectors.T):
        if abs(lam.imag) < 1e-9 and abs(lam) < 1.0 - UNIT_TOL:
            if best is None or abs(lam) < abs(best[0]):
                best = (float(lam.real), np.real(v))
    return best


def departure_direction(orbit: HaloOrbit):
    """(kind, multiplier, real vector at the apolune): the stable eigenvector ("stable") where there is one;
    otherwise ("center") the real part of the eigenvector of the multiplier pair with the largest
    rotation angle (excluding the trivial pair at 1)."""
    st = stable_direction(orbit)
    if st is not None:
        return "stable", st[0], st[1] / np.linalg.norm(st[1])
    best = None
    for lam, v in zip(orbit.multipliers, orbit.eigenvectors.T):
        ang = abs(math.atan2(lam.imag, lam.real))
        if abs(lam - 1.0) > 0.05 and (best is None or ang > best[0]):
            best = (ang, lam, v)
    v = np.real(best[2])
    return "center", complex(best[1]), v / np.linalg.norm(v)


@dataclass(frozen=True)
class ManifoldPoint:
    """A state on the (stable) manifold: phase (fraction of the period from the apolune), side (+1/-1),
    offset eps, the point on the orbit, the offset state, and the state after the backward coast
    (scaled synodic), with the coast time (scaled, days), its Jacobi drift and the closest approaches
    (scaled) to the Earth and the Moon on the coast."""

    status: int
    message: str
    kind: str
    phase: float
    side: int
    eps: float
    on_orbit: np.ndarray
    start: np.ndarray
    entry: np.ndarray
    coast: float
    coast_days: float
    jacobi_drift: float
    min_r_earth: float
    min_r_moon: float
    n_eval: int
    model: str = "cr3bp"
    rv_entry: np.ndarray | None = None
    jd_entry: float = float("nan")


def orbit_state(orbit: HaloOrbit, phase: float):
    """(state, STM from the apolune) at a phase in [0, 1) of the period."""
    t = (phase % 1.0) * orbit.period
    if t == 0.0:
        return orbit.state.copy(), np.eye(6)
    p = C.propagate(orbit.state, t, stm=True)
    return p.state, p.stm


def manifold_point(orbit: HaloOrbit, phase: float, side: int, coast_days: float, eps: float = 1e-6, direction=None) -> ManifoldPoint:
    """The manifold state at ``coast_days`` before reaching the orbit near ``phase`` (backward propagation of
    x(phase) + side eps v(phase)/|v(phase)|)."""
    kind, _, v0 = direction if direction is not None else departure_direction(orbit)
    x, P = orbit_state(orbit, phase)
    v = P @ v0
    v = v / np.linalg.norm(v)
    s = x + side * eps * v
    T = coast_days * C.DAY / C.TU_S
    dense = C.propagate(s, -T, dense=True)
    ts = np.linspace(0.0, dense.t, 2000)
    Y = dense.sol(ts).T
    r1 = np.linalg.norm(Y[:, :3] - np.array([-C.MU, 0, 0]), axis=1)
    r2 = np.linalg.norm(Y[:, :3] - np.array([1 - C.MU, 0, 0]), axis=1)
    drift = float(abs(C.jacobi(dense.state) - C.jacobi(s)))
    ok = dense.status == 0
    return ManifoldPoint(0 if ok else 1, "ok" if ok else dense.message, kind, float(phase % 1.0), int(side), float(eps), x, s, dense.state,
                         float(T), float(coast_days), drift, float(r1.min()), float(r2.min()), dense.n_eval)


def manifold_point_ephemeris(orbit: HaloOrbit, phase: float, side: int, coast_days: float, jd_arrival: float, eps: float = 1e-6,
                             direction=None) -> ManifoldPoint:
    """The entry state of the coast in the ephemeris model (Earth, DE421 Moon and Sun, ``cr3bp.propagate_ephemeris``):
    the orbit state at ``phase`` offset by side eps v(phase) (as ``manifold_point``), placed in the ICRF at the
    arrival epoch ``jd_arrival`` (TDB JD; ``cr3bp.to_inertial``), and propagated backwards for ``coast_days``.
    Forwards in time the coast reaches that state at the arrival epoch. In this model the CR3BP orbit is not
    periodic, and the solar and lunar-eccentricity perturbations carry the backward coast away from it even
    where the orbit is linearly stable in the CR3BP. ``entry`` is the synodic state at the entry epoch (frame
    of that epoch), ``rv_entry`` the geocentric ICRF state (km, km/s); the distances are in units of L."""
    kind, _, v0 = direction if direction is not None else departure_direction(orbit)
    x, P = orbit_state(orbit, phase)
    v = P @ v0
    v = v / np.linalg.norm(v)
    s = x + side * eps * v
    rv = C.to_inertial(s, C.frame_at(jd_arrival))
    p = C.propagate_ephemeris(rv, jd_arrival, -coast_days, dense=True)
    ds = np.linspace(0.0, -coast_days, 2000)
    Y = p.sol(ds).T
    rm, _ = C.ephemeris.moon_geocentric(jd_arrival + ds)
    r1 = np.linalg.norm(Y[:, :3], axis=1) / C.L_KM
    r2 = np.linalg.norm(Y[:, :3] - rm, axis=1) / C.L_KM
    jd_e = jd_arrival - coast_days
    syn = C.from_inertial(p.state, C.frame_at(jd_e))
    ok = p.status == 0
    return ManifoldPoint(0 if ok else 1, "ok" if ok else p.message, kind, float(phase % 1.0), int(side), float(eps), x, s, syn,
                         float(coast_days * C.DAY / C.TU_S), float(coast_days), float("nan"), float(r1.min()), float(r2.min()), p.n_eval,
                         "ephemeris", p.state.copy(), float(jd_e))
