"""Pruning a stage of the bush: distinct branches, the bounds of Grigoriev & Zapletin (2009, step 4),
a ranking that trades mass against time, and diversity quotas (``docs/bush.md``).

:func:`prune` takes every child of a stage (in any order) and returns the kept set and the counts:

1. distinct: one branch per body sequence and arrival bucket (``floor(t_k / distinct_days)``), the best
   by the ranking below;
2. bounds: duration <= the stage's shortest + ``duration_slack_days``; mass >= 1500 kg -
   ``mass_slope_kg_per_year`` * T; T < 3652.5 d;
3. ranking: score = m - ``rank_kg_per_year`` * T / 365.25 — a day spent is worth
   rank_kg_per_year / 365.25 kg of propellant — higher first; ties by duration, bodies, epochs (a total
   order, so the kept set does not depend on the order the children came in);
4. diversity: walking down the ranking, a branch is taken while its launch window (``launch_window_days``
   from the GTOC4 window's opening) holds fewer than ``ceil(launch_share * keep)`` kept branches and its
   prefix (first ``prefix_len`` bodies) fewer than ``ceil(prefix_share * keep)``; places still free after
   the walk go to the best branches the quotas held back.

:func:`kept_digest` hashes the canonical form of a kept set (every float rounded to
``DIGEST_DECIMALS`` decimals), so the same kept set gives the same digest on every machine.
"""

from __future__ import annotations

import hashlib
import json
import math

from .. import constants as C
from .config import PruneConfig

DIGEST_DECIMALS = 6
"""Floats in a digest are rounded to this many decimals: MJD to 0.0864 s, km/s to 1 mm/s, kg to 1 mg."""


def score(mass_kg: float, duration_days: float, rank_kg_per_year: float) -> float:
    """The ranking score (higher is better): m - rate * T."""
    return mass_kg - rank_kg_per_year * duration_days / C.YEAR


def rank_key(branch, rank_kg_per_year: float) -> tuple:
    """Sort key of the ranking (smaller first): a total order on branches."""
    return (-score(branch.mass_kg, branch.duration_days, rank_kg_per_year), branch.duration_days, branch.bodies, branch.epochs)


def launch_window(branch, cfg: PruneConfig) -> int:
    return int(math.floor((branch.epochs[0] - C.GTOC4_LAUNCH_MIN_MJD) / cfg.launch_window_days))


def prune(children, cfg: PruneConfig) -> tuple[list, dict]:
    """The kept set of a stage and the counts (see the module docstring)."""
    rate = cfg.rank_kg_per_year
    best: dict = {}
    n_in = 0
    for c in children:
        n_in += 1
        key = (c.bodies, math.floor(c.epochs[-1] / cfg.distinct_days))
        old = best.get(key)
        if old is None or rank_key(c, rate) < rank_key(old, rate):
            best[key] = c
    pool = list(best.values())
    counts = {"n_children": n_in, "n_distinct": len(pool)}
    shortest = min((c.duration_days for c in pool), default=math.nan)
    pool = [c for c in pool if c.duration_days <= shortest + cfg.duration_slack_days]
    counts["n_pass_duration"] = len(pool)
    slope = cfg.mass_slope_kg_per_year / C.YEAR
    pool = [c for c in pool if c.mass_kg >= C.GTOC4_M0_KG - slope * c.duration_days]
    counts["n_pass_mass"] = len(pool)
    pool = [c for c in pool if c.duration_days < C.GTOC4_MAX_DURATION_DAYS]
    counts["n_pass_limit"] = len(pool)
    pool.sort(key=lambda c: rank_key(c, rate))
    kept = diverse_top(pool, cfg)
    counts["n_kept"] = len(kept)
    counts["n_launch_dates"] = len({c.epochs[0] for c in kept})
    counts["shortest_days"] = shortest
    return kept, counts


def diverse_top(ranked, cfg: PruneConfig) -> list:
    """The best ``keep`` of ``ranked`` (already in ranking order) under the diversity quotas."""
    keep = cfg.keep
    cap_launch = max(1, math.ceil(cfg.launch_share * keep))
    cap_prefix = max(1, math.ceil(cfg.prefix_share * keep))
    n_launch: dict = {}
    n_prefix: dict = {}
    taken, held = [], []
    for c in ranked:
        if len(taken) >= keep:
            break
        w = launch_window(c, cfg)
        p = c.bodies[: cfg.prefix_len]
        if n_launch.get(w, 0) < cap_launch and n_prefix.get(p, 0) < cap_prefix:
            taken.append(c)
            n_launch[w] = n_launch.get(w, 0) + 1
            n_prefix[p] = n_prefix.get(p, 0) + 1
        else:
            held.append(c)
    if len(taken) < keep:
        taken += held[: keep - len(taken)]
        taken.sort(key=lambda c: rank_key(c, cfg.rank_kg_per_year))
    return taken


def _rounded(x):
    if isinstance(x, float):
        return round(x, DIGEST_DECIMALS) + 0.0  # + 0.0: -0.0 and 0.0 read the same
    if isinstance(x, (list, tuple)):
        return [_rounded(v) for v in x]
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    return x


def canonical_text(d: dict) -> str:
    """Compact JSON with sorted keys of a builtins dict whose floats are rounded to DIGEST_DECIMALS."""
    return json.dumps(_rounded(d), sort_keys=True, separators=(",", ":"), allow_nan=False)


def kept_digest(items) -> str:
    """sha256 (hex) of a kept set: the canonical text of each item's ``as_dict()``, one per line, in
    the given order."""
    h = hashlib.sha256()
    for it in items:
        h.update(canonical_text(it.as_dict()).encode())
        h.update(b"\n")
    return h.hexdigest()
