"""Stage one of the bush: Lambert screening Earth -> every asteroid over the launch window.

The first stage of Grigoriev & Zapletin (2009), docs/bush.md: launch every
``launch_step_days`` across the GTOC4 window, time of flight ``tof_min_days``..``tof_max_days`` in
``tof_step_days`` steps, zero-revolution prograde Lambert arcs from Earth's position at launch to the
asteroid's position at arrival (heliocentric two-body, mu_sun). For every (asteroid, launch epoch) the
shortest time of flight whose launch excess velocity ``|v_inf| = |v1 - v_Earth(t_launch)|`` does not
exceed ``vinf_max_kms`` (4.1 km/s) is kept.

Launch epochs are ``launch_first_mjd + k * launch_step_days`` up to ``launch_last_mjd``; the defaults
(57033 .. 61033 MJD, 401 epochs) lie strictly inside the open GTOC4 window 57023 < t < 61041.

Everything here is pure: a task is a JSON-able parameter dict, ``screen(params)`` is a function of it
alone, and ``merge_stage1`` orders and de-duplicates with explicit tie-breaks (body name, launch epoch,
time of flight, |v_inf|), so the kept set does not depend on how many workers ran or in which order their
results came back. Units: km, km/s, days and MJD (seconds only inside the Lambert call).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass

import numpy as np

from .. import bodies as _bodies
from .. import constants as C
from ..errors import InputError

FORMAT = "kust.stage1/1"
TASK_KIND = "stage1.screen"

GRID_DEFAULTS = {
    "launch_first_mjd": 57033.0,
    "launch_last_mjd": 61033.0,
    "launch_step_days": 10.0,
    "tof_min_days": 20.0,
    "tof_max_days": 60.0,
    "tof_step_days": 5.0,
    "vinf_max_kms": 4.1,
    "bodies": "all",
    "body_stride": 1,
    "max_bodies": 0,
    "chunk_bodies": 64,
    "chunk_launches": 0,
}
"""The full stage-one grid of the seed. ``bodies`` is "all" or a list of names (file order is kept);
``body_stride`` takes every k-th of them and ``max_bodies`` (0 = no limit) the first n after that;
a task covers ``chunk_bodies`` bodies x ``chunk_launches`` launch epochs (0 = all epochs)."""


@dataclass(frozen=True)
class Transfer:
    """One kept Earth -> asteroid transfer (km/s, MJD)."""

    body: str
    launch_mjd: float
    arrival_mjd: float
    vinf_kms: tuple
    vinf_norm_kms: float

    @property
    def tof_days(self) -> float:
        return self.arrival_mjd - self.launch_mjd

    def as_dict(self) -> dict:
        return {
            "body": self.body,
            "launch_mjd": self.launch_mjd,
            "arrival_mjd": self.arrival_mjd,
            "vinf_kms": list(self.vinf_kms),
            "vinf_norm_kms": self.vinf_norm_kms,
        }

    @classmethod
    def from_dict(cls, d) -> "Transfer":
        if isinstance(d, Transfer):
            return d
        try:
            vinf = tuple(float(x) for x in d["vinf_kms"])
            if len(vinf) != 3:
                raise InputError(f"vinf_kms: expected 3 numbers, got {len(vinf)}")
            return cls(str(d["body"]), float(d["launch_mjd"]), float(d["arrival_mjd"]), vinf, float(d["vinf_norm_kms"]))
        except KeyError as exc:
            raise InputError(f"transfer: missing field {exc.args[0]!r} (expected body, launch_mjd, arrival_mjd, vinf_kms, vinf_norm_kms)") from None
        except (TypeError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"transfer: expected numbers in launch_mjd, arrival_mjd, vinf_kms, vinf_norm_kms, got {d!r}") from None


@dataclass(frozen=True)
class ScreenResult:
    """What one screening task found: kept transfers in (body, launch) order, and how many Lambert
    problems were posed and solved."""

    candidates: tuple
    n_problems: int
    n_solved: int

    def as_dict(self) -> dict:
        return {"candidates": [t.as_dict() for t in self.candidates], "n_problems": self.n_problems, "n_solved": self.n_solved}


@dataclass(frozen=True)
class Stage1Task:
    task_id: str
    params: dict


# ------------------------------------------------------------------------------------------ the grid
def _number(d, key, *, positive=False, integer=False):
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"{key}: expected a finite number, got {v!r}")
    if integer and int(v) != v:
        raise InputError(f"{key}: expected an integer, got {v!r}")
    if positive and not v > 0:
        raise InputError(f"{key}: expected a positive number, got {v!r}")
    return int(v) if integer else float(v)


def resolve_grid(options: dict | None = None) -> dict:
    """The full grid settings: defaults overridden by ``options`` (a profile's [stage1] table).
    Raises InputError naming an unknown or bad key."""
    options = dict(options or {})
    unknown = set(options) - set(GRID_DEFAULTS)
    if unknown:
        raise InputError(f"stage1: unknown setting(s) {sorted(unknown)} (expected some of {sorted(GRID_DEFAULTS)})")
    g = {**GRID_DEFAULTS, **options}
    for k in ("launch_first_mjd", "launch_last_mjd", "tof_min_days", "tof_max_days"):
        g[k] = _number(g, k)
    for k in ("launch_step_days", "tof_step_days", "vinf_max_kms"):
        g[k] = _number(g, k, positive=True)
    for k in ("body_stride", "chunk_bodies"):
        g[k] = _number(g, k, positive=True, integer=True)
    for k in ("max_bodies", "chunk_launches"):
        g[k] = _number(g, k, integer=True)
        if g[k] < 0:
            raise InputError(f"{k}: expected >= 0, got {g[k]}")
    if g["launch_last_mjd"] < g["launch_first_mjd"]:
        raise InputError(f"launch_last_mjd: expected >= launch_first_mjd ({g['launch_first_mjd']}), got {g['launch_last_mjd']}")
    if not C.GTOC4_LAUNCH_MIN_MJD < g["launch_first_mjd"] or not g["launch_last_mjd"] < C.GTOC4_LAUNCH_MAX_MJD:
        raise InputError(f"launch epochs: expected inside the GTOC4 window ({C.GTOC4_LAUNCH_MIN_MJD}, {C.GTOC4_LAUNCH_MAX_MJD}) MJD, "
                         f"got {g['launch_first_mjd']}..{g['launch_last_mjd']}")
    if not 0 < g["tof_min_days"] <= g["tof_max_days"]:
        raise InputError(f"tof_min_days: expected 0 < tof_min_days <= tof_max_days ({g['tof_max_days']}), got {g['tof_min_days']}")
    b = g["bodies"]
    if b != "all":
        if not isinstance(b, (list, tuple)) or not b or not all(isinstance(x, str) for x in b):
            raise InputError(f"bodies: expected \"all\" or a non-empty list of asteroid names, got {b!r}")
        g["bodies"] = list(b)
    return g


def launch_epochs(first_mjd: float, step_days: float, count: int, start: int = 0) -> np.ndarray:
    """``first + k * step`` for k = start..start+count-1 (MJD), computed the same way everywhere, so a
    task's epochs are bit-identical to the same epochs of the whole grid."""
    return first_mjd + step_days * np.arange(int(start), int(start) + int(count), dtype=np.float64)


def _n_steps(first, last, step) -> int:
    return int(math.floor((last - first) / step + 1e-9)) + 1


def grid_bodies(grid: dict) -> list[str]:
    """The selected asteroid names, in file order."""
    table = _bodies.load_gtoc4()
    names = list(table.names) if grid["bodies"] == "all" else list(grid["bodies"])
    table.index(names)  # raises UnknownBodyError naming the first unknown body
    if len(set(names)) != len(names):
        raise InputError("bodies: expected distinct names, got duplicates")
    names = names[:: grid["body_stride"]]
    if grid["max_bodies"]:
        names = names[: grid["max_bodies"]]
    return names


def grid_tofs(grid: dict) -> list[float]:
    n = _n_steps(grid["tof_min_days"], grid["tof_max_days"], grid["tof_step_days"])
    return [grid["tof_min_days"] + k * grid["tof_step_days"] for k in range(n)]


def grid_size(grid: dict) -> dict:
    """Numbers of bodies, launch epochs, times of flight and Lambert problems of a resolved grid."""
    nb = len(grid_bodies(grid))
    nl = _n_steps(grid["launch_first_mjd"], grid["launch_last_mjd"], grid["launch_step_days"])
    nt = len(grid_tofs(grid))
    return {"n_bodies": nb, "n_launch": nl, "n_tof": nt, "n_problems": nb * nl * nt}


def make_tasks(grid: dict) -> list[Stage1Task]:
    """Split a resolved grid into screening tasks: body chunks x launch-epoch chunks, ids
    ``s1-b<chunk>-l<chunk>`` in a fixed order. Each task's params are self-contained."""
    names = grid_bodies(grid)
    nl = _n_steps(grid["launch_first_mjd"], grid["launch_last_mjd"], grid["launch_step_days"])
    cl = grid["chunk_launches"] or nl
    tofs = grid_tofs(grid)
    cb = grid["chunk_bodies"]
    tasks = []
    for ib, b0 in enumerate(range(0, len(names), cb)):
        for il, l0 in enumerate(range(0, nl, cl)):
            params = {
                "bodies": names[b0 : b0 + cb],
                "launch_first_mjd": grid["launch_first_mjd"],
                "launch_index0": l0,
                "launch_step_days": grid["launch_step_days"],
                "n_launch": min(cl, nl - l0),
                "tof_days": list(tofs),
                "vinf_max_kms": grid["vinf_max_kms"],
            }
            tasks.append(Stage1Task(f"s1-b{ib:04d}-l{il:04d}", params))
    return tasks


# ------------------------------------------------------------------------------------------ one task
_PARAM_KEYS = ("bodies", "launch_first_mjd", "launch_step_days", "n_launch", "tof_days", "vinf_max_kms")


def _check_params(params) -> tuple:
    if not isinstance(params, dict):
        raise InputError(f"screening params: expected a dict, got {type(params).__name__}")
    missing = [k for k in _PARAM_KEYS if k not in params]
    if missing:
        raise InputError(f"screening params: missing {missing} (expected {list(_PARAM_KEYS)})")
    names = params["bodies"]
    if not isinstance(names, (list, tuple)) or not all(isinstance(x, str) for x in names):
        raise InputError(f"bodies: expected a list of asteroid names, got {names!r}")
    first = _number(params, "launch_first_mjd")
    step = _number(params, "launch_step_days", positive=True)
    n_launch = _number(params, "n_launch", integer=True)
    if n_launch < 0:
        raise InputError(f"n_launch: expected >= 0, got {n_launch}")
    tofs = params["tof_days"]
    if not isinstance(tofs, (list, tuple)) or not all(isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) and t > 0 for t in tofs):
        raise InputError(f"tof_days: expected a list of positive numbers of days, got {tofs!r}")
    if list(tofs) != sorted(tofs):
        raise InputError(f"tof_days: expected increasing times of flight, got {tofs!r}")
    vmax = _number(params, "vinf_max_kms", positive=True)
    i0 = _number(params, "launch_index0", integer=True) if "launch_index0" in params else 0
    if i0 < 0:
        raise InputError(f"launch_index0: expected >= 0, got {i0}")
    return list(names), first, step, n_launch, np.asarray(tofs, dtype=np.float64), vmax, i0


def screen(params: dict) -> ScreenResult:
    """Solve every Lambert problem of one task and keep, per (body, launch epoch), the shortest time of
    flight with |v_inf| <= vinf_max_kms. Raises InputError on bad params (unknown body, bad numbers)."""
    from ..lambert import izzo2015  # imported here so the grid helpers work without compiling Lambert

    names, first, step, n_launch, tofs, vmax, i0 = _check_params(params)
    table = _bodies.load_gtoc4()
    idx = table.index(names) if names else np.empty(0, dtype=np.int64)
    m, nl, nt = len(names), n_launch, len(tofs)
    n = m * nl * nt
    if n == 0:
        return ScreenResult((), 0, 0)
    launch = launch_epochs(first, step, nl, i0)
    earth = _bodies.earth()
    r_e, v_e = earth.state_at(np.zeros(nl, dtype=np.int64), launch)

    arrival = (launch[:, None] + tofs[None, :])  # (nl, nt) MJD
    body_idx = np.repeat(idx, nl * nt)
    arr_mjd = np.tile(arrival.ravel(), m)
    r2, _ = table.state_at(body_idx, arr_mjd)
    r1 = np.ascontiguousarray(np.broadcast_to(r_e[None, :, None, :], (m, nl, nt, 3)).reshape(n, 3))
    tof_s = np.ascontiguousarray(np.broadcast_to(tofs[None, None, :] * C.DAY, (m, nl, nt)).reshape(n))
    sol = izzo2015(r1, r2, tof_s, C.MU_SUN, max_revs=0, prograde=True)
    v1 = np.asarray(sol.v1)[:, 0, :]
    ok = np.asarray(sol.ok)[:, 0].astype(bool)

    vinf = v1.reshape(m, nl, nt, 3) - v_e[None, :, None, :]
    norm = np.sqrt(vinf[..., 0] * vinf[..., 0] + vinf[..., 1] * vinf[..., 1] + vinf[..., 2] * vinf[..., 2])
    good = ok.reshape(m, nl, nt) & np.isfinite(norm) & (norm <= vmax)
    has = good.any(axis=2)
    first_ok = np.argmax(good, axis=2)  # tofs increase: the first good one is the shortest
    out = []
    for ib, il in zip(*np.nonzero(has)):
        it = first_ok[ib, il]
        vx, vy, vz = (float(x) for x in vinf[ib, il, it])
        out.append(Transfer(names[ib], float(launch[il]), float(arrival[il, it]), (vx, vy, vz), float(norm[ib, il, it])))
    return ScreenResult(tuple(out), n, int(ok.sum()))


SAMPLE_PAIRS = 3
"""(body, launch epoch) pairs of each task that a coordinator re-solves to check a worker's result."""


def check_result(params: dict, transfers, sample: int = SAMPLE_PAIRS) -> list:
    """Problems of a screening result (``transfers``) against its task's ``params``, as one-line strings
    (empty: accepted). Checked: every transfer's body is one of the task's, its launch epoch one of the task's
    grid, its time of flight one of the task's, |v_inf| within the bound, each (body, launch) at most once;
    then ``sample`` (body, launch) pairs of the task (chosen from the task) and ``sample`` of the reported
    entries (chosen from the result, by a hash) are screened again here and must give exactly what the
    result says for them (the transfer, or none): a fabricated, altered or withheld entry of a sampled pair
    is caught, so a result cannot be forged without risking detection, and ``kust replay --verify``
    re-checks the same pairs."""
    names, first, step, n_launch, tofs, vmax, i0 = _check_params(params)
    bodies = set(names)
    launches = launch_epochs(first, step, n_launch, i0)
    launch_set = set(launches.tolist())
    problems = []
    seen = {}
    for t in transfers:
        if t.body not in bodies:
            problems.append(f"transfer to {t.body}: not a body of the task")
        if t.launch_mjd not in launch_set:
            problems.append(f"transfer to {t.body}: launch MJD {t.launch_mjd} is not an epoch of the task")
        if not t.vinf_norm_kms <= vmax + 1e-12:
            problems.append(f"transfer to {t.body}: |v_inf| {t.vinf_norm_kms} above {vmax} km/s")
        if not any(abs(t.tof_days - x) < 1e-9 for x in tofs):
            problems.append(f"transfer to {t.body}: time of flight {t.tof_days} d is not one of the task's")
        if (t.body, t.launch_mjd) in seen:
            problems.append(f"transfer to {t.body} at {t.launch_mjd}: listed twice")
        seen[(t.body, t.launch_mjd)] = t
    if problems or not names or not n_launch or sample <= 0:
        return problems
    seed = int(hashlib.sha256(json.dumps([names, first, step, n_launch, i0], sort_keys=True).encode()).hexdigest()[:12], 16)
    rng = np.random.default_rng(seed)
    pairs = [divmod(int(k), n_launch) for k in rng.choice(len(names) * n_launch, size=min(sample, len(names) * n_launch), replace=False)]
    # and as many of the reported entries, chosen from the result itself (a fabricated entry risks being one)
    reported = sorted(seen, key=lambda bl: hashlib.sha256(f"{seed}:{bl[0]}:{bl[1]!r}".encode()).hexdigest())[:sample]
    index = {nm: k for k, nm in enumerate(names)}
    pairs += [(index[b], int(np.argmin(np.abs(launches - lm)))) for b, lm in reported]
    for ib, il in dict.fromkeys(pairs):
        redo = screen({**params, "bodies": [names[ib]], "launch_first_mjd": first, "n_launch": 1, "launch_index0": i0 + il})
        want = redo.candidates[0] if redo.candidates else None
        got = seen.get((names[ib], float(launches[il])))
        if (want is None) != (got is None) or (want is not None and (
                abs(want.tof_days - got.tof_days) > 1e-9 or max(abs(a - b) for a, b in zip(want.vinf_kms, got.vinf_kms)) > 1e-9)):
            problems.append(f"re-solved {names[ib]} at launch MJD {float(launches[il])}: expected "
                            f"{'no transfer' if want is None else f'tof {want.tof_days} d, |v_inf| {want.vinf_norm_kms:.9f} km/s'}, "
                            f"the result says {'none' if got is None else f'tof {got.tof_days} d, |v_inf| {got.vinf_norm_kms:.9f} km/s'}")
    return problems


# ------------------------------------------------------------------------------------------ merging
def _sort_key(t: Transfer):
    return (t.body, t.launch_mjd, t.tof_days, t.vinf_norm_kms, t.vinf_kms)


def merge_stage1(candidate_lists) -> list[Transfer]:
    """Merge the candidates of all tasks (an iterable of lists of Transfer or of their dicts) into the
    kept set: sorted by (body name, launch epoch, time of flight, |v_inf|, v_inf), one transfer per
    (body, launch epoch) — the first in that order, i.e. the shortest. The result does not depend on the
    order of the lists or of their elements."""
    allc = sorted((Transfer.from_dict(c) for lst in candidate_lists for c in lst), key=_sort_key)
    kept, last = [], None
    for t in allc:
        k = (t.body, t.launch_mjd)
        if k != last:
            kept.append(t)
            last = k
    return kept


BEST_COUNT = 10
"""How many transfers a stage summary lists as the best."""


def best_transfers(kept) -> list:
    """The ``BEST_COUNT`` kept transfers of lowest |v_inf| (ties: body, launch epoch)."""
    return sorted(kept, key=lambda t: (t.vinf_norm_kms, t.body, t.launch_mjd))[:BEST_COUNT]


def canonical_line(t: Transfer) -> str:
    """The encoding of one transfer in stage1.json (compact JSON, sorted keys; floats as shortest repr)."""
    return json.dumps(t.as_dict(), sort_keys=True, separators=(",", ":"), allow_nan=False)


DIGEST_DECIMALS = 6
"""The digest hashes floats rounded to this many decimals (MJD to 0.0864 s, km/s to 1 mm/s)."""


def digest_line(t: Transfer) -> str:
    """The canonical form of one transfer for the digest: :func:`canonical_line` with every float
    rounded to ``DIGEST_DECIMALS`` decimals, so the last bits of a float (which differ between machines
    and libm builds) do not change it."""
    d = t.as_dict()
    d = {k: ([round(x, DIGEST_DECIMALS) + 0.0 for x in v] if isinstance(v, list) else
             round(v, DIGEST_DECIMALS) + 0.0 if isinstance(v, float) else v) for k, v in d.items()}
    return json.dumps(d, sort_keys=True, separators=(",", ":"), allow_nan=False)


def stage1_digest(kept) -> str:
    """sha256 (hex) of the kept set: the :func:`digest_line` of each transfer joined by newlines, in the
    given order (floats rounded to ``DIGEST_DECIMALS`` decimals)."""
    h = hashlib.sha256()
    for t in kept:
        h.update(digest_line(Transfer.from_dict(t)).encode())
        h.update(b"\n")
    return h.hexdigest()


def stage1_document(kept, grid: dict, n_problems: int) -> str:
    """The text of stage1.json: byte-identical for the same kept set, grid and problem count (how the
    grid was split into tasks is left out: it does not change the outcome)."""
    kept = [Transfer.from_dict(t) for t in kept]
    head = {
        "format": FORMAT,
        "grid": {k: v for k, v in grid.items() if not k.startswith("chunk_")},  # the split changes nothing
        "n_problems": int(n_problems),
        "n_kept": len(kept),
        "n_bodies_reached": len({t.body for t in kept}),
        "digest": stage1_digest(kept),
    }
    lines = ["{"]
    for k, v in head.items():
        lines.append(f"  {json.dumps(k)}: {json.dumps(v, sort_keys=True, allow_nan=False)},")
    lines.append('  "transfers": [')
    body = [f"    {canonical_line(t)}" for t in kept]
    lines.append(",\n".join(body))
    lines.append("  ]")
    lines.append("}")
    return "\n".join(x for x in lines if x) + "\n"


def write_stage1(path, kept, grid: dict, n_problems: int) -> str:
    """Write stage1.json atomically (temp file + rename); returns the digest."""
    text = stage1_document(kept, grid, n_problems)
    path = os.fspath(path)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
    os.replace(tmp, path)
    return stage1_digest(kept)


def read_stage1(path) -> tuple[dict, list[Transfer]]:
    """Read stage1.json back: (header without transfers, transfers)."""
    with open(path, encoding="utf-8") as fh:
        doc = json.load(fh)
    if doc.get("format") != FORMAT:
        raise InputError(f"{path}: expected format {FORMAT!r}, got {doc.get('format')!r}")
    transfers = [Transfer.from_dict(d) for d in doc.pop("transfers")]
    return doc, transfers
