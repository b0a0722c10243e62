"""Figures of the solved minimum-thrust Earth-Moon transfers (`kust tmin lunar --plot DIR`, `kust tmin halo --plot DIR`).

Two drawing functions take plain arrays: ``plot_tmin_plane`` (legs, reference orbits, points and bodies
projected on the x-y and x-z planes of one frame, the thrust direction as arrows along each leg) and
``plot_tmin_history`` (thrust magnitude, mass, steering angles and distance against time). ``plot_lunar``
and ``plot_halo`` turn a ``kust.tmin.lunar.LunarResult`` / ``kust.tmin.halo_transfer.HaloTransferResult``
into those figures through ``kust.tmin.path`` (the legs integrated again from their solved unknowns).

matplotlib is imported inside the functions only (the Agg canvas of ``figures._figure``), as in the rest of
``kust.plot``.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .figures import _figure, _save, _sparse

R_EARTH_KM = 6378.137
R_MOON_KM = 1737.4
LEG_CMAPS = ("viridis", "plasma", "cividis")
TAIL_REVS = 2.0
"""Revolutions of the end of the thrust arc drawn in the rotating frame (the whole spiral there is a rosette about the Earth)."""
ARRIVAL_DAYS = 12.0
"""Days of the coast before the arrival drawn in the close-up of the halo orbit."""


AXES_OF = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}


def plane_limits(arrays, planes=("xy", "xz"), scale_km=1000.0, pad_frac=0.05):
    """Axis limits (x0, x1, y0, y1) per plane of ``planes`` holding every point of ``arrays`` ((n, 3) or (3,) km),
    in units of ``scale_km``, padded by ``pad_frac`` of the largest extent in any plane (the same padding in
    all, so the panels share one scale)."""
    pts = np.vstack([np.atleast_2d(np.asarray(a, dtype=float)) for a in arrays if a is not None and np.size(a)]) / scale_km
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = max(max(hi[i] - lo[i], hi[j] - lo[j]) for i, j in (AXES_OF[p] for p in planes))
    pad = pad_frac * (span if span > 0 else 1.0)
    return [(lo[i] - pad, hi[i] + pad, lo[j] - pad, hi[j] + pad) for i, j in (AXES_OF[p] for p in planes)]


def plot_tmin_plane(legs, path, *, refs=(), points=(), bodies=(), arrows=48, title="", frame="", scale_km=1000.0,
                    unit="10^3 km", planes=("xy", "xz"), arrow_frac=0.045, limits_of=None, side_by_side=False) -> Path:
    """Legs and reference curves projected on the planes of ``planes`` ("xy", "xz", "yz"), one panel each, equal
    aspect, in ``unit`` (positions divided by ``scale_km``).

    legs: dicts with "label", "r" (n, 3) km, optionally "days" (n,) (the path is then coloured by time, with a
    colour bar) and "u" (n, 3) unit thrust directions (about ``arrows`` arrows along the leg, of a fixed length
    ``arrow_frac`` of the panel: the projection of the direction, so a short arrow points out of the plane);
    refs: dicts with "label", "r" (n, 3) km, optional "color", "ls", "lw", "marker", "zorder" (3: over the legs); points: "label", "r" (3,) km, optional
    "marker", "color"; bodies: "label", "r" (3,) km, "radius_km", "color" (a disc of the body's radius, at
    least a few points wide); limits_of: the (n, 3) km arrays the axis limits are fitted to (default: everything
    drawn; what lies outside is clipped, for a close-up); side_by_side: the panels in one row instead of one column."""
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle

    if not legs and not refs:
        raise ValueError("plot_tmin_plane: nothing to draw (no legs, no reference curves)")
    names = "xyz"
    allr = [lg["r"] for lg in legs] + [rf["r"] for rf in refs] + [p["r"] for p in points] + [b["r"] for b in bodies]
    lims = plane_limits(allr if limits_of is None else limits_of, planes, scale_km)
    widths = [x1 - x0 for x0, x1, _, _ in lims]
    heights = [max(y1 - y0, 0.25 * (x1 - x0)) for x0, x1, y0, y1 in lims]
    if side_by_side:
        fig, ax = _figure(4.5 * len(planes) + 1.5, 7.0, cols=len(planes))
        ax[0, 0].get_gridspec().set_width_ratios([w / h for h, w in zip(heights, widths)])
        ax = ax.T
    else:
        fig, ax = _figure(9.5, 10.5 if len(planes) > 1 else 8.5, rows=len(planes))
        ax[0, 0].get_gridspec().set_height_ratios([h / w for h, w in zip(heights, widths)])
    span_all = max(max(widths), max(heights))
    cbar_done = False
    for k, plane in enumerate(planes):
        a = ax[k, 0]
        i, j = AXES_OF[plane]
        for rf in refs:
            r = np.asarray(rf["r"], dtype=float) / scale_km
            a.plot(r[:, i], r[:, j], color=rf.get("color", "0.45"), ls=rf.get("ls", "--"), lw=rf.get("lw", 1.0), marker=rf.get("marker"),
                   zorder=rf.get("zorder", 2), label=rf["label"])
        for n, lg in enumerate(legs):
            r = np.asarray(lg["r"], dtype=float) / scale_km
            days = lg.get("days")
            if days is not None:
                seg = np.stack([np.column_stack([r[:-1, i], r[:-1, j]]), np.column_stack([r[1:, i], r[1:, j]])], axis=1)
                lc = LineCollection(seg, cmap=lg.get("cmap", LEG_CMAPS[n % len(LEG_CMAPS)]), lw=lg.get("lw", 0.7))
                lc.set_array(0.5 * (np.asarray(days)[:-1] + np.asarray(days)[1:]))
                a.add_collection(lc)
                a.plot([], [], color=lc.cmap(0.6), lw=1.5, label=lg["label"])
                if not cbar_done:
                    cb = fig.colorbar(lc, ax=ax[:, 0].tolist(), shrink=0.6, pad=0.01)
                    cb.set_label(lg.get("days_label", "days"))
                    cbar_done = True
            else:
                a.plot(r[:, i], r[:, j], color=lg.get("color", "tab:blue"), lw=lg.get("lw", 0.8), label=lg["label"])
            u = lg.get("u")
            if u is not None and arrows > 0:
                sel = _arrow_points(len(r), arrows, days)
                uu = np.asarray(u, dtype=float)[sel] * (arrow_frac * span_all)
                a.quiver(r[sel, i], r[sel, j], uu[:, i], uu[:, j], color=lg.get("arrow_color", "tab:red"), angles="xy", scale_units="xy",
                         scale=1.0, width=0.0025, headwidth=4, zorder=4, label="thrust direction" if (n == 0) else None)
        for b in bodies:
            c = np.asarray(b["r"], dtype=float) / scale_km
            rad = max(b["radius_km"] / scale_km, 0.006 * span_all)
            a.add_patch(Circle((c[i], c[j]), rad, color=b.get("color", "tab:blue"), zorder=5, label=b["label"]))
        for p in points:
            c = np.asarray(p["r"], dtype=float) / scale_km
            a.plot([c[i]], [c[j]], marker=p.get("marker", "o"), color=p.get("color", "k"), ms=p.get("ms", 8), ls="none", zorder=6,
                   mec="k", label=p["label"])
        x0, x1, y0, y1 = lims[k]
        if y1 - y0 < heights[k]:  # a flat projection: centred in a panel at least a quarter as high as wide
            yc = 0.5 * (y0 + y1)
            y0, y1 = yc - 0.5 * heights[k], yc + 0.5 * heights[k]
        a.set_xlim(x0, x1)
        a.set_ylim(y0, y1)
        a.set_aspect("equal", adjustable="box")
        a.grid(alpha=0.3)
        a.set_xlabel(f"{names[i]}, {unit}")
        a.set_ylabel(f"{names[j]}, {unit}")
        a.set_title(f"{names[i]}-{names[j]} plane", fontsize=10)
    handles, labels = ax[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8, framealpha=0.9)
    fig.suptitle(title + (f"\n{frame}" if frame else ""))
    return _save(fig, path)


def plot_tmin_history(series, path, *, title="", time_label="days") -> Path:
    """Thrust magnitude (N), mass (kg), the steering angles (deg: in-plane from the transversal direction
    towards the radial one, and out of the orbit plane) and the distance from each leg's central body
    (10^3 km) against time. series: dicts with "label", "days", "thrust_n", "mass_kg", and optionally
    "alpha_deg", "beta_deg", "r_km", "color", "center" (the central body's name, for the distance label)."""
    if not series:
        raise ValueError("plot_tmin_history: no series")
    ang = any("alpha_deg" in s for s in series)
    dist = any("r_km" in s for s in series)
    rows = 2 + int(ang) + int(dist)
    fig, ax = _figure(10.0, 2.4 * rows + 1.0, rows=rows, sharex=True)
    a_t, a_m = ax[0, 0], ax[1, 0]
    colors = ("tab:red", "tab:blue", "tab:green", "tab:purple")
    tmax = amax = 0.0
    a_acc = a_t.twinx()
    for n, s in enumerate(series):
        c = s.get("color", colors[n % len(colors)])
        d = np.asarray(s["days"], dtype=float)
        T = np.asarray(s["thrust_n"], dtype=float)
        tmax = max(tmax, float(np.nanmax(T)))
        a_t.plot(d, T, color=c, lw=1.4, label=f"{s['label']}: |T| = {np.nanmean(T):.5g} N")
        acc = T / np.asarray(s["mass_kg"], dtype=float) * 1000.0
        a_acc.plot(d, acc, color=c, lw=0.9, ls="--", label=f"{s['label']}: T/m")
        amax = max(amax, float(np.nanmax(acc)))
        a_m.plot(d, s["mass_kg"], color=c, lw=1.4, label=f"{s['label']}: {s['mass_kg'][0]:.2f} -> {s['mass_kg'][-1]:.2f} kg")
        row = 2
        if ang:
            aa = ax[row, 0]
            if "alpha_deg" in s:
                aa.plot(d, _break_wraps(s["alpha_deg"]), color=c, lw=0.6, label=f"{s['label']}: in-plane angle from the transversal (+ radial)")
                aa.plot(d, s["beta_deg"], color=c, lw=1.0, ls="--", alpha=0.8,
                        label=f"{s['label']}: out-of-plane angle (+ along the angular momentum)")
            row += 1
        if dist and "r_km" in s:
            ad = ax[row, 0]
            ad.plot(d, np.linalg.norm(np.asarray(s["r_km"], dtype=float), axis=1) / 1000.0, color=c, lw=0.6,
                    label=f"{s['label']}: from the {s.get('center', 'central body')}")
    a_t.set_ylim(0.0, 1.35 * tmax if tmax > 0 else 1.0)
    a_t.set_ylabel("thrust magnitude, N (solid)")
    a_acc.set_ylim(0.0, 1.35 * amax if amax > 0 else 1.0)
    a_acc.set_ylabel("T/m, mm/s^2 (dashed)")
    a_m.set_ylabel("mass, kg")
    row = 2
    if ang:
        ax[row, 0].set_ylabel("thrust angles, deg")
        ax[row, 0].set_ylim(-185, 185)
        ax[row, 0].set_yticks([-180, -90, 0, 90, 180])
        row += 1
    if dist:
        ax[row, 0].set_ylabel("distance, 10^3 km")
    ax[-1, 0].set_xlabel(time_label)
    for a in ax[:, 0]:
        a.grid(alpha=0.3)
    h1, l1 = a_t.get_legend_handles_labels()
    h2, l2 = a_acc.get_legend_handles_labels()
    a_t.legend(h1 + h2, l1 + l2, loc="lower right", fontsize=7, framealpha=0.85, ncol=2)
    for a in ax[1:, 0]:
        a.legend(loc="best", fontsize=7, framealpha=0.85)
    fig.suptitle(title)
    return _save(fig, path)


def _arrow_points(n, most, days=None):
    """Indices of about ``most`` of n samples for the thrust arrows: evenly spread in time where the times are
    given (a spiral's tight inner revolutions, quick to fly, get few), else in the sample index."""
    if days is None or n <= most:
        return _sparse(n, most)
    d = np.asarray(days, dtype=float)
    return sorted(set(np.searchsorted(d, np.linspace(d[0], d[-1], most)).clip(0, n - 1).tolist()))


def _break_wraps(deg):
    """An angle in degrees with NaN just after each wrap from +180 to -180 (no vertical line across the panel)."""
    a = np.array(deg, dtype=float)
    a[np.flatnonzero(np.abs(np.diff(a)) > 180.0) + 1] = np.nan
    return a


def _history(lp, label, center, color=None):
    d = {"label": label, "days": lp.days, "thrust_n": lp.thrust_n, "mass_kg": lp.mass_kg, "alpha_deg": lp.alpha_deg, "beta_deg": lp.beta_deg,
         "r_km": lp.r_km, "center": center}
    if color:
        d["color"] = color
    return d


def plot_lunar(result, out_dir, *, arrows=48) -> list[Path]:
    """The figures of a ``kust.tmin.lunar.LunarResult`` in ``out_dir``: lunar_geocentric.png (the geocentric leg
    from the initial orbit to EML1 with the Moon's orbit), lunar_selenocentric.png (from EML1 to the lunar
    orbit, Moon-centred), lunar_thrust.png (thrust, mass, steering and distance against days from the
    EML1 epoch). A leg that did not converge is left out; nothing converged raises ValueError."""
    from ..tmin.path import lunar_paths

    out = Path(out_dir)
    d = lunar_paths(result)
    geo, sel = d["geocentric"], d["selenocentric"]
    if geo is None and sel is None:
        raise ValueError("lunar transfer: no leg converged, nothing to plot")
    T = d["thrust_n"]
    paths = []
    dl = "days from the EML1 epoch (2021-09-18 12:00 UTC)"
    if geo is not None:
        refs = [{"label": "Moon's orbit (DE421) during the leg", "r": d["moon_geo"][d["moon_days"] <= 0.0], "color": "tab:gray", "ls": "--"},
                {"label": "initial orbit (hp 4500 km, ha 50000 km, i 28 deg)", "r": d["initial"], "color": "tab:green", "ls": "-", "lw": 1.6,
                 "zorder": 3}]
        pts = [{"label": f"departure ({-geo.days[0]:.2f} d before EML1)", "r": geo.r_km[0], "marker": "^", "color": "tab:green"},
               {"label": "EML1 at arrival", "r": geo.r_km[-1], "marker": "D", "color": "gold"}]
        bodies = [{"label": "Earth", "r": np.zeros(3), "radius_km": R_EARTH_KM, "color": "tab:blue"},
                  {"label": "Moon at the EML1 epoch", "r": d["moon_at_eml1"], "radius_km": R_MOON_KM, "color": "0.5"}]
        legs = [{"label": f"geocentric leg, {geo.revs:.2f} rev", "r": geo.r_km, "u": geo.u, "days": geo.days, "days_label": dl}]
        paths.append(plot_tmin_plane(legs, out / "lunar_geocentric.png", refs=refs, points=pts, bodies=bodies, arrows=arrows,
                                     frame="geocentric, ICRF axes",
                                     title=f"Geocentric leg to EML1 at T = {T:g} N: {geo.revs:.3f} rev, {geo.days[-1] - geo.days[0]:.2f} d, "
                                           f"{geo.mass_kg[0]:.1f} -> {geo.mass_kg[-1]:.2f} kg"))
    if sel is not None:
        refs = [{"label": f"target lunar orbit ({d['target_name']})", "r": d["target"], "color": "tab:green", "ls": "-", "lw": 1.4}]
        pts = [{"label": "EML1 (start)", "r": sel.r_km[0], "marker": "D", "color": "gold"},
               {"label": f"arrival ({sel.days[-1]:.2f} d after EML1)", "r": sel.r_km[-1], "marker": "*", "color": "tab:orange", "ms": 12}]
        bodies = [{"label": "Moon", "r": np.zeros(3), "radius_km": R_MOON_KM, "color": "0.5"}]
        legs = [{"label": f"selenocentric leg, {sel.revs:.2f} rev", "r": sel.r_km, "u": sel.u, "days": sel.days, "days_label": dl}]
        kind = {"knee": ", arrival epoch at the knee of T_min(t_f)", "free": ", arrival time free"}.get(result.arrival, "")
        paths.append(plot_tmin_plane(legs, out / "lunar_selenocentric.png", refs=refs, points=pts, bodies=bodies, arrows=arrows,
                                     frame="Moon-centred, ICRF axes",
                                     title=f"Selenocentric leg from EML1 at T = {T:g} N: {sel.revs:.3f} rev, {sel.days[-1]:.2f} d, "
                                           f"final mass {sel.mass_kg[-1]:.2f} kg{kind}"))
    series = ([_history(geo, "geocentric leg", "Earth", "tab:blue")] if geo is not None else []) + \
             ([_history(sel, "selenocentric leg", "Moon", "tab:red")] if sel is not None else [])
    paths.append(plot_tmin_history(series, out / "lunar_thrust.png", time_label=dl,
                                   title=f"Earth -> EML1 -> {d['target_name']} lunar orbit at T = {T:g} N: thrust, mass and steering"))
    return paths


def plot_halo(result, out_dir, *, arrows=48) -> list[Path]:
    """The figures of a ``kust.tmin.halo_transfer.HaloTransferResult`` in ``out_dir`` (NAME the orbit):
    halo_NAME_geocentric.png (the thrust arc from the 42164 km circular orbit, the manifold coast and the
    halo orbit at arrival, with the Moon's orbit; geocentric ICRF), halo_NAME_synodic.png (the end of the
    thrust arc, the coast and the halo orbit in the Earth-Moon rotating frame, 10^3 km from the barycentre),
    halo_NAME_arrival.png (a close-up of the coast's last days onto the orbit, x-y, x-z and y-z), halo_NAME_thrust.png (thrust, mass, steering and distance against days from the entry epoch)."""
    from ..tmin import cr3bp as C
    from ..tmin.path import collinear_points, halo_paths

    if result.leg is None or not result.leg.success:
        raise ValueError(f"halo transfer to {result.problem.orbit}: the Tmin leg did not converge, nothing to plot")
    out = Path(out_dir)
    d = halo_paths(result)
    lp, name = d["leg"], d["orbit"]
    T = d["thrust_n"]
    coast = d["coast_days"][-1]
    dl = f"days from the manifold entry (arrival at the orbit {coast:.1f} d later)"
    paths = []
    legs = [{"label": f"thrust arc (Tmin), {lp.revs:.2f} rev", "r": lp.r_km, "u": lp.u, "days": lp.days, "days_label": dl}]
    refs = [{"label": "Moon's orbit (DE421) during the transfer", "r": d["moon_geo"], "color": "tab:gray", "ls": "--"},
            {"label": f"manifold coast, {coast:.1f} d ({d['coast_model']} model)", "r": d["coast_rv"][:, :3], "color": "tab:orange",
             "ls": "-", "lw": 1.3},
            {"label": f"{name} at arrival", "r": d["halo_geo"][:, :3], "color": "k", "ls": "-", "lw": 1.3}]
    pts = [{"label": "manifold entry (end of thrust)", "r": lp.r_km[-1], "marker": "o", "color": "tab:orange"},
           {"label": "arrival on the halo orbit", "r": d["coast_rv"][-1, :3], "marker": "*", "color": "gold", "ms": 12}]
    bodies = [{"label": "Earth", "r": np.zeros(3), "radius_km": R_EARTH_KM, "color": "tab:blue"},
              {"label": "Moon at arrival", "r": d["moon_at_arrival"], "radius_km": R_MOON_KM, "color": "0.5"}]
    paths.append(plot_tmin_plane(legs, out / f"halo_{name}_geocentric.png", refs=refs, points=pts, bodies=bodies, arrows=arrows,
                                 frame="geocentric, ICRF axes",
                                 title=f"Transfer to {name}: thrust arc at T = {T:.5f} N ({lp.days[-1] - lp.days[0]:.2f} d), "
                                       f"then {coast:.1f} d on the manifold"))
    # the rotating frame: km from the barycentre (the synodic unit taken as 384400 km)
    L = C.L_KM
    tail = lp.L >= lp.L[-1] - 2 * math.pi * TAIL_REVS
    from ..tmin.ephemeris import moon_geocentric

    rm, vm = moon_geocentric(d["jd_entry"] + lp.days[tail])
    u_tail = np.array([C.frame_from_moon(rm[k], vm[k]).A @ lp.u[tail][k] for k in range(len(rm))])  # ICRF -> rotating axes
    legs = [{"label": f"thrust arc, its last {TAIL_REVS:g} revolutions", "r": d["leg_syn"][tail, :3] * L, "u": u_tail, "days": lp.days[tail],
             "days_label": dl}]
    coast_syn = d["coast_syn"][:, :3] * L
    halo = d["halo_syn"][:, :3] * L
    refs = [{"label": f"manifold coast, {coast:.1f} d ({d['coast_model']} model)", "r": coast_syn, "color": "tab:orange", "ls": "-", "lw": 1.3},
            {"label": f"{name} (CR3BP, period {result.orbit.period_days:.3f} d)", "r": halo, "color": "k", "ls": "-", "lw": 1.5}]
    pts = [{"label": "manifold entry (end of thrust)", "r": coast_syn[0], "marker": "o", "color": "tab:orange"},
           {"label": "arrival on the halo orbit", "r": coast_syn[-1], "marker": "*", "color": "gold", "ms": 12}]
    moon = {"label": "Moon", "r": np.array([1 - C.MU, 0, 0]) * L, "radius_km": R_MOON_KM, "color": "0.5"}
    earth = {"label": "Earth", "r": np.array([-C.MU, 0, 0]) * L, "radius_km": R_EARTH_KM, "color": "tab:blue"}
    l1 = {"label": "L1, L2 (CR3BP)", "r": np.array([[x, 0, 0] for x in collinear_points(C.MU)]) * L, "color": "tab:purple", "ls": "none",
          "marker": "x"}
    frame = "Earth-Moon rotating frame, barycentric: x Earth to Moon, z along the Moon's orbital angular momentum"
    paths.append(plot_tmin_plane(legs, out / f"halo_{name}_synodic.png", refs=refs + [l1], points=pts, bodies=[earth, moon], arrows=24, frame=frame,
                                 title=f"Onto {name} in the Earth-Moon rotating frame: the end of the thrust arc and the manifold coast"))
    # a close-up of the arrival: the halo orbit and the coast's last days
    near = d["coast_days"] >= coast - ARRIVAL_DAYS
    refs_zoom = [{"label": f"manifold coast, last {ARRIVAL_DAYS:g} d", "r": coast_syn[near], "color": "tab:orange", "ls": "-", "lw": 3.0},
                 dict(refs[1], ls="--", lw=1.2)]
    paths.append(plot_tmin_plane([], out / f"halo_{name}_arrival.png", refs=refs_zoom, points=pts[1:], bodies=[moon], arrows=0, frame=frame,
                                 limits_of=[halo, coast_syn[near]], planes=("xy", "xz", "yz"), side_by_side=True,
                                 title=f"Arrival on {name}: the last {ARRIVAL_DAYS:g} d of the coast (rotating frame)"))
    paths.append(plot_tmin_history([_history(lp, "thrust arc", "Earth", "tab:blue")], out / f"halo_{name}_thrust.png", time_label=dl,
                                   title=f"Transfer to {name}: thrust, mass and steering on the thrust arc (m0 {result.problem.m0_kg:g} kg)"))
    return paths
