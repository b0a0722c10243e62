"""The figures: each function takes plain data (or a solution) and writes one PNG, returning its path.

matplotlib is imported here only, inside the functions, and only its object API with the Agg canvas is
used (no pyplot, no global state, no display needed). Units on every axis: AU, N, kg, days or years, MJD.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import constants as C

DPI = 110
STAGE_LABELS = {"relax": "impulsive tour", "eps": "energy-optimal (quadratic functional)", "eta": "launch v_inf on the primer",
                "vinf": "free launch velocity", "gamma": "arctan law", "s": "arctan law", "fuel": "arctan law, towards bang-bang"}


def _figure(width=10.0, height=6.5, rows=1, cols=1, sharex=False):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    return fig, axes


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=DPI)
    return path


def _time_axis(mjd, t0, unit):
    """x values and label: years or days from ``t0``, or MJD."""
    mjd = np.asarray(mjd, dtype=float)
    if unit == "mjd":
        return mjd, "epoch, MJD"
    if unit == "days":
        return mjd - t0, f"days from launch (MJD {t0:.1f})"
    return (mjd - t0) / 365.25, f"years from launch (MJD {t0:.1f})"


def _pick_unit(span_days, unit):
    if unit != "auto":
        return unit
    return "years" if span_days > 730 else "days"


def _sparse(n, most):
    """Indices of at most ``most`` of n items, evenly spread, the last one always included."""
    if n <= most:
        return list(range(n))
    idx = sorted(set(np.linspace(0, n - 1, most).round().astype(int).tolist()))
    return idx


# ---------------------------------------------------------------------------------------------- trajectory
def plot_trajectory(solution, path, *, arrows=60, labels=12, earth=None) -> Path:
    """The trajectory projected on the ecliptic (x-y, AU): Earth's orbit, the Sun, the launch, every asteroid
    visited (flybys as circles, the rendezvous as a star, at most ``labels`` names), and the thrust direction
    as arrows at about ``arrows`` rows (length proportional to |T|/Tmax). ``solution``: a
    :class:`kust.solution.Solution`; ``earth``: (n, 3) km positions of Earth's orbit (default: one GTOC4
    Earth year from the validator's ephemeris)."""
    rows = np.asarray(solution.rows, dtype=float)
    summ = solution.summary
    au = C.AU
    x, y = rows[:, 1] / au, rows[:, 2] / au
    if earth is None:
        from ..solution.ephemeris import gtoc4_lookup

        t = rows[0, 0] + np.linspace(0.0, 365.25, 241)
        earth, _ = gtoc4_lookup().states(["EARTH"] * len(t), t)
    earth = np.asarray(earth, dtype=float)
    fig, ax = _figure(8.5, 8.0)
    ax = ax[0, 0]
    ax.plot(earth[:, 0] / au, earth[:, 1] / au, color="tab:blue", lw=0.8, ls="--", label="Earth's orbit")
    ax.plot(x, y, color="0.25", lw=0.9, label="spacecraft")
    ax.plot([0], [0], marker="o", color="gold", ms=12, mec="darkorange", ls="none", label="Sun")
    ax.plot(x[:1], y[:1], marker="^", color="tab:green", ms=10, ls="none", label=f"launch MJD {rows[0, 0]:.1f}")
    T = rows[:, 8:11]
    tn = np.linalg.norm(T, axis=1)
    on = np.flatnonzero(tn > 1e-3 * C.GTOC4_TMAX_N)
    if len(on):
        sel = on[_sparse(len(on), arrows)]
        u = T[sel, 0] / C.GTOC4_TMAX_N
        v = T[sel, 1] / C.GTOC4_TMAX_N
        ax.quiver(x[sel], y[sel], u, v, color="tab:red", angles="xy", scale_units="xy", scale=8.0, width=0.003,
                  label="thrust direction (length ~ |T|/Tmax)")
    events = summ.get("events", [])
    t_rows = rows[:, 0]
    pts = []
    for ev in events:
        i = int(np.argmin(np.abs(t_rows - ev["mjd"])))
        pts.append((x[i], y[i], ev))
    fly = [(a, b) for a, b, ev in pts if ev["kind"] == "flyby"]
    if fly:
        ax.plot([p[0] for p in fly], [p[1] for p in fly], marker="o", mfc="white", mec="tab:purple", ms=6, ls="none",
                label=f"flybys ({len(fly)})")
    rv = [(a, b, ev) for a, b, ev in pts if ev["kind"] == "rendezvous"]
    for a, b, ev in rv:
        ax.plot([a], [b], marker="*", color="tab:orange", mec="k", ms=15, ls="none", label=f"rendezvous {ev['body']}")
    for k in _sparse(len(pts), labels):
        a, b, ev = pts[k]
        ax.annotate(f"{k + 1} {ev['body']}", (a, b), textcoords="offset points", xytext=(5, 4), fontsize=7, color="tab:purple")
    r_max = max(float(np.max(np.hypot(x, y))), float(np.max(np.hypot(earth[:, 0], earth[:, 1]) / au)))
    lim = 1.08 * r_max
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x, AU (J2000 heliocentric ecliptic)")
    ax.set_ylabel("y, AU")
    ax.set_title(f"Trajectory in the ecliptic plane: K = {summ.get('K', len(events))} asteroids, "
                 f"{(rows[-1, 0] - rows[0, 0]) / 365.25:.2f} years, final mass {rows[-1, 7]:.1f} kg")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------- thrust and mass
def plot_thrust_mass(solution, path, *, time="auto") -> Path:
    """Thrust magnitude (N) and mass (kg) against time, with the Tmax = 0.135 N and the 500 kg dry-mass
    lines and the event epochs. time: "auto" (years beyond two years, else days), "years", "days" or "mjd"."""
    rows = np.asarray(solution.rows, dtype=float)
    t0 = rows[0, 0]
    unit = _pick_unit(rows[-1, 0] - t0, time)
    tx, xlabel = _time_axis(rows[:, 0], t0, unit)
    tn = np.linalg.norm(rows[:, 8:11], axis=1)
    fig, axes = _figure(10.0, 6.5, rows=2, sharex=True)
    a1, a2 = axes[0, 0], axes[1, 0]
    a1.plot(tx, tn, color="tab:red", lw=0.9, label="|T|")
    a1.axhline(C.GTOC4_TMAX_N, color="k", ls="--", lw=1.0, label=f"Tmax = {C.GTOC4_TMAX_N} N")
    a1.set_ylabel("thrust magnitude, N")
    a1.set_ylim(0, 1.12 * max(C.GTOC4_TMAX_N, float(tn.max())))
    a2.plot(tx, rows[:, 7], color="tab:blue", lw=1.2, label="mass")
    a2.axhline(C.GTOC4_MDRY_KG, color="k", ls=":", lw=1.0, label=f"dry mass {C.GTOC4_MDRY_KG:g} kg")
    a2.set_ylabel("mass, kg")
    lo = min(C.GTOC4_MDRY_KG, float(rows[:, 7].min()))
    a2.set_ylim(lo - 0.05 * (1500 - lo), 1500 + 0.05 * (1500 - lo))
    ev_t, _ = _time_axis([e["mjd"] for e in solution.summary.get("events", [])], t0, unit)
    for k, t in enumerate(ev_t):
        for a in (a1, a2):
            a.axvline(t, color="tab:purple", lw=0.5, alpha=0.35, label="event epochs" if (k == 0 and a is a1) else None)
    a2.set_xlabel(xlabel)
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=8, framealpha=0.85)
    fig.suptitle(f"Thrust and mass: largest |T| {tn.max():.5f} N, final mass {rows[-1, 7]:.3f} kg")
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------- bush
def plot_bush(series, path, *, title="The bush, stage by stage") -> Path:
    """Per stage of the bush: children generated and kept (log scale), the best K (and the best complete
    tour of every finish stage), the distinct launch dates of the kept set. ``series``: :func:`bush_series`."""
    grow, finish = series["grow"], series["finish"]
    st = np.array([g["stage"] for g in grow], dtype=float)
    fig, axes = _figure(10.0, 8.0, rows=3, sharex=True)
    a1, a2, a3 = axes[:, 0]
    gen = np.array([g["generated"] for g in grow], dtype=float)
    kept = np.array([g["kept"] for g in grow], dtype=float)
    a1.semilogy(st, np.maximum(gen, 0.8), marker=".", color="tab:gray", label="children generated (stage 1: Lambert transfers)")
    a1.semilogy(st, np.maximum(kept, 0.8), marker=".", color="tab:green", label="kept after pruning")
    a1.set_ylabel("branches")
    a2.plot(st, [g["best_K"] for g in grow], marker=".", color="tab:blue", label="best K of the kept branches")
    if finish:
        a2.plot([f["stage"] for f in finish], [f["best_K"] for f in finish], marker="*", ls="none", ms=9, color="tab:orange",
                label="best complete tour (finish stage)")
    a2.set_ylabel("asteroids K")
    a3.plot(st, [g["launch_dates"] for g in grow], marker=".", color="tab:purple", label="distinct launch dates kept")
    a3.set_ylabel("launch dates")
    a3.set_xlabel("stage (asteroids added)")
    from matplotlib.ticker import MaxNLocator

    a3.xaxis.set_major_locator(MaxNLocator(integer=True))
    for a in (a1, a2, a3):
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=8, framealpha=0.85)
    best = max(finish, key=lambda f: (f["best_K"], f["best_mass_kg"] if math.isfinite(f["best_mass_kg"]) else -1), default=None)
    sub = f"; best tour K = {best['best_K']}, {best['best_mass_kg']:.1f} kg" if best and best["best_K"] else ""
    fig.suptitle(f"{title}: {len(grow)} stages{sub}")
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------- residuals
def _num(x):
    return math.nan if x is None else float(x)


def plot_residuals(steps, path, *, title="Shooting: residual norm per step") -> Path:
    """The residual 2-norm (log scale) of every recorded step, in order, coloured by continuation stage;
    diverged steps (inf or NaN) are marked at the top. ``steps``: dicts with stage, iteration,
    residual_norm (:func:`kust.plot.data.read_history`)."""
    r = np.array([_num(s["residual_norm"]) for s in steps])
    idx = np.arange(len(steps))
    fin = np.isfinite(r) & (r > 0)
    floor = float(r[fin].min()) / 10 if fin.any() else 1e-16
    top = float(r[fin].max()) * 10 if fin.any() else 1.0
    fig, ax = _figure(10.0, 5.5)
    ax = ax[0, 0]
    groups: dict = {}
    for k, s in enumerate(steps):
        groups.setdefault(str(s["stage"]).split("/")[0], []).append(k)
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    for c, (name, ks) in enumerate(groups.items()):
        ks = np.array(ks)
        ok = ks[fin[ks]]
        ax.semilogy(ok, np.where(r[ok] > 0, r[ok], floor), marker=".", ms=4, lw=0.0, color=cmap(c % 10),
                    label=f"{name} ({len(ks)} steps)")
        bad = ks[~np.isfinite(r[ks])]
        if len(bad):
            ax.semilogy(bad, np.full(len(bad), top), marker="x", ls="none", color=cmap(c % 10))
    ax.semilogy(idx, np.where(fin, r, np.nan), lw=0.5, color="0.6", zorder=0)
    n_bad = int((~np.isfinite(r)).sum())
    if n_bad:
        ax.plot([], [], marker="x", ls="none", color="k", label=f"diverged ({n_bad}), drawn at the top")
    ax.set_xlabel("step (Newton iterations and continuation steps, in order)")
    ax.set_ylabel("residual 2-norm (scaled units)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="best", fontsize=8, framealpha=0.85, ncol=2)
    last = r[fin][-1] if fin.any() else math.nan
    ax.set_title(f"{title}: {len(steps)} steps, last |f| = {last:.3g}")
    return _save(fig, path)


# ---------------------------------------------------------------------------------------------- stage thrust
def stage_label(p) -> str:
    """A legend label for one stage profile: the stage, its law and its parameters."""
    name = str(p.get("stage", "?"))
    law = p.get("law")
    if law == "quadratic":
        return f"{name}: quadratic functional"
    g, s = p.get("gamma"), p.get("s")
    gtxt = ""
    if isinstance(g, (int, float)) and math.isfinite(g):
        gtxt = "gamma = 2/pi" if abs(g - 2 / math.pi) < 1e-9 else f"gamma = {g:.4g}"
    parts = [x for x in (gtxt, f"s = {s:g}" if isinstance(s, (int, float)) else "") if x]
    return f"{name}: {law or 'law'} " + ", ".join(parts) if parts else f"{name}: {STAGE_LABELS.get(name, name)}"


def plot_stage_thrust(stages, path, *, time="auto", tmax_n=C.GTOC4_TMAX_N) -> Path:
    """Thrust magnitude against time at the end of each continuation stage, overlaid (quadratic functional,
    gamma = 2, gamma = 2/pi, s = 2.5, ...), with the Tmax line. ``stages``: profiles with stage, t_mjd,
    thrust_n and optionally law, gamma, s (:func:`kust.plot.data.flown_stages`)."""
    t0 = min(p["t_mjd"][0] for p in stages)
    t1 = max(p["t_mjd"][-1] for p in stages)
    unit = _pick_unit(t1 - t0, time)
    fig, ax = _figure(10.0, 5.5)
    ax = ax[0, 0]
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    n = len(stages)
    for k, p in enumerate(stages):
        tx, xlabel = _time_axis(p["t_mjd"], t0, unit)
        ax.plot(tx, p["thrust_n"], lw=1.0, color=cmap(k / max(n - 1, 1)), label=stage_label(p))
    ax.axhline(tmax_n, color="k", ls="--", lw=1.0, label=f"Tmax = {tmax_n} N")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("thrust magnitude, N")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    ax.set_title(f"Thrust at the end of each continuation stage ({n} stages)")
    return _save(fig, path)
