"""Typed configuration of a bush run, resolved once: frozen dataclasses with the defaults in one place.

A run profile (``kust/data/profiles/quick.toml``, ``full.toml`` or any file of the same form) has the
tables ``[run]`` (name, workers, description, max_restarts, auth, until: :data:`UNTIL`),
``[coordinator]`` (the work queue's settings, :class:`CoordinatorConfig`) with the sub-tables
``[coordinator.shoot]`` (the low-thrust conversion of the best tours, kust.pipeline.resolve_shoot), ``[coordinator.stage1]`` (the stage-one grid, :data:`kust.tour.screening.GRID_DEFAULTS`),
``[coordinator.expand]`` (:class:`ExpandConfig`), ``[coordinator.prune]`` (:class:`PruneConfig`),
``[coordinator.finish]`` (:class:`FinishConfig`), and optionally ``[screener]``, ``[expander]``,
``[shooter]`` and ``[recorder]`` (node options, passed through and checked by the node layer). :func:`load_profile` reads a file and returns a
:class:`RunProfile`; an unknown table or key, or a value of the wrong kind, raises
:class:`kust.errors.InputError` with one line naming the file, the key and what was expected.

Every config converts to and from plain builtins (``as_dict`` / ``from_dict``), so it can be written
into a recording and read back. Units: days, MJD, km/s, kg, N, AU where the names say so.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path

from ..errors import InputError
from . import screening


def _check(cls, key, value, spec):
    """Validate one value against its field spec (kind, bounds); returns the normalised value."""
    kind = spec["kind"]
    if kind in ("float", "int"):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(f"{key}: expected a finite number, got {value!r}")
        if kind == "int":
            if int(value) != value:
                raise InputError(f"{key}: expected an integer, got {value!r}")
            value = int(value)
        else:
            value = float(value)
        lo, hi = spec.get("min"), spec.get("max")
        if lo is not None and (value < lo if spec.get("closed", True) else value <= lo):
            raise InputError(f"{key}: expected a number {'>=' if spec.get('closed', True) else '>'} {lo}, got {value!r}")
        if hi is not None and value > hi:
            raise InputError(f"{key}: expected a number <= {hi}, got {value!r}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise InputError(f"{key}: expected true or false, got {value!r}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise InputError(f"{key}: expected a string, got {value!r}")
        return value
    if kind == "floats":
        if not isinstance(value, (list, tuple)) or not value or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in value):
            raise InputError(f"{key}: expected a non-empty list of numbers, got {value!r}")
        return tuple(float(x) for x in value)
    raise AssertionError(kind)


def _spec(kind, default, **kw):
    return field(default=default, metadata={"kind": kind, **kw})


class _Config:
    """Shared conversion and validation of the config dataclasses."""

    @classmethod
    def from_dict(cls, d: dict | None, where: str = ""):
        d = dict(d or {})
        names = {f.name: f for f in fields(cls)}
        unknown = sorted(set(d) - set(names))
        prefix = f"{where} " if where else ""
        if unknown:
            raise InputError(f"{prefix}unknown key {unknown[0]!r} (expected some of {sorted(names)})")
        out = {}
        for name, f in names.items():
            if name not in d:
                continue
            try:
                out[name] = _check(cls, name, d[name], f.metadata)
            except InputError as exc:
                raise InputError(f"{prefix}{exc}") from None
        obj = cls(**out)
        try:
            obj.validate()
        except InputError as exc:
            raise InputError(f"{prefix}{exc}") from None
        return obj

    def validate(self) -> None:
        pass

    def as_dict(self) -> dict:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


@dataclass(frozen=True)
class ExpandConfig(_Config):
    """One expansion stage (Grigoriev & Zapletin 2009, steps 2-3; ``docs/bush.md``).

    The arrival arc of a branch is coasted ``horizon_days``, sampled every ``sample_days`` on a global
    epoch grid; asteroids closer than ``radius_au`` (closest approach refined by a parabola through the
    samples) are candidates; Lambert legs at ``tof_offsets_days`` about the closest approach (legs of
    ``min_leg_days``..``max_leg_days``) give each candidate a start; the best ``n_optimize`` candidates
    per parent with a departure impulse up to ``max_raw_dv_kms`` have their last ``window`` epochs
    optimised together by a batched pattern search (first step ``step_days``, stopping below
    ``min_step_days`` or after ``max_iter`` sweeps, epochs moving at most ``max_shift_days``); children
    whose impulse at the parent's last body stays above ``max_leg_dv_kms`` or that fail the thrust
    capacity check are dropped, and the best ``max_children`` per parent (by the prune ranking) are kept.
    ``parents_per_task``: how many parents one task expands.
    """

    horizon_days: float = _spec("float", 120.0, min=1.0)
    sample_days: float = _spec("float", 4.0, min=0.5)
    radius_au: float = _spec("float", 0.1, min=0.0, closed=False)
    tof_offsets_days: tuple = _spec("floats", (-20.0, -10.0, 0.0, 10.0, 20.0))
    min_leg_days: float = _spec("float", 10.0, min=1.0)
    max_leg_days: float = _spec("float", 250.0, min=1.0)
    max_raw_dv_kms: float = _spec("float", 4.0, min=0.0, closed=False)
    max_leg_dv_kms: float = _spec("float", 3.0, min=0.0, closed=False)
    n_optimize: int = _spec("int", 12, min=1)
    max_children: int = _spec("int", 6, min=1)
    window: int = _spec("int", 3, min=0, max=4)
    step_days: float = _spec("float", 8.0, min=0.0, closed=False)
    min_step_days: float = _spec("float", 0.25, min=0.0, closed=False)
    max_shift_days: float = _spec("float", 40.0, min=0.0)
    max_iter: int = _spec("int", 40, min=0)
    capacity_penalty: float = _spec("float", 10.0, min=0.0)
    parents_per_task: int = _spec("int", 64, min=1)

    def validate(self):
        if self.max_leg_days < self.min_leg_days:
            raise InputError(f"max_leg_days: expected >= min_leg_days ({self.min_leg_days}), got {self.max_leg_days}")
        if self.min_step_days > self.step_days:
            raise InputError(f"min_step_days: expected <= step_days ({self.step_days}), got {self.min_step_days}")


@dataclass(frozen=True)
class CapacityConfig(_Config):
    """The thrust capacity check (``docs/bush.md``): every impulse must fit what an engine of
    ``thrust_n`` (exhaust velocity Isp g0 of GTOC4) delivers on the legs beside it when it thrusts
    ``duty`` of the time; ``enabled`` false turns the check off (the impulsive rules of Grigoriev & Zapletin (2009) alone)."""

    enabled: bool = _spec("bool", True)
    thrust_n: float = _spec("float", 0.135, min=0.0, closed=False)
    duty: float = _spec("float", 0.8, min=0.0, max=1.0, closed=False)


@dataclass(frozen=True)
class PruneConfig(_Config):
    """Pruning after a stage (Grigoriev & Zapletin 2009, step 4, and the ranking of ``docs/bush.md``).

    Bounds: duration at most the stage's shortest plus ``duration_slack_days``; mass at least
    1500 kg - ``mass_slope_kg_per_year`` * T; T < 3652.5 d. Distinct: one branch per body sequence and
    arrival bucket of ``distinct_days``. Ranking: score = m - ``rank_kg_per_year`` * T / 365.25 (0: least
    dv). Diversity: at most ``launch_share`` of ``keep`` per launch window of ``launch_window_days`` and at
    most ``prefix_share`` per prefix of the first ``prefix_len`` bodies (shares of 1 turn a quota off);
    places left free by the quotas go to the best of the rest.
    """

    keep: int = _spec("int", 1000, min=1)
    duration_slack_days: float = _spec("float", 325.0, min=0.0)
    mass_slope_kg_per_year: float = _spec("float", 92.0, min=0.0)
    distinct_days: float = _spec("float", 30.0, min=0.0, closed=False)
    rank_kg_per_year: float = _spec("float", 300.0, min=0.0)
    launch_window_days: float = _spec("float", 120.0, min=0.0, closed=False)
    launch_share: float = _spec("float", 0.2, min=0.0, max=1.0, closed=False)
    prefix_len: int = _spec("int", 2, min=1)
    prefix_share: float = _spec("float", 0.1, min=0.0, max=1.0, closed=False)
    max_stages: int = _spec("int", 60, min=1)


@dataclass(frozen=True)
class FinishConfig(_Config):
    """The final stage (Grigoriev & Zapletin 2009, step 5): the rendezvous tried on every branch whose
    duration is within ``late_days`` of the 3652.5-day limit (and on every branch of the last stage):
    ending at the branch's last body, and adding one more body reached on a long final leg — the
    asteroids within ``radius_au`` of the coasted arrival arc over ``horizon_days``, times of flight
    ``tof_min_days``..``tof_max_days`` every ``tof_step_days`` with up to ``max_revs`` revolutions; then
    the last ``window`` epochs optimised for the total impulse with the rendezvous (first step
    ``step_days``, epochs moving at most ``max_shift_days``: the final leg may need to grow to carry the
    rendezvous impulse). ``keep_tours``: how
    many distinct complete tours are kept (most asteroids, then highest final mass)."""

    late_days: float = _spec("float", 700.0, min=0.0)
    horizon_days: float = _spec("float", 400.0, min=1.0)
    radius_au: float = _spec("float", 0.1, min=0.0, closed=False)
    tof_min_days: float = _spec("float", 30.0, min=1.0)
    tof_max_days: float = _spec("float", 600.0, min=1.0)
    tof_step_days: float = _spec("float", 40.0, min=1.0)
    max_revs: int = _spec("int", 2, min=0, max=5)
    n_targets: int = _spec("int", 4, min=0)
    window: int = _spec("int", 3, min=1, max=4)
    step_days: float = _spec("float", 16.0, min=0.0, closed=False)
    max_shift_days: float = _spec("float", 120.0, min=0.0)
    keep_tours: int = _spec("int", 10, min=1)

    def validate(self):
        if self.tof_max_days < self.tof_min_days:
            raise InputError(f"tof_max_days: expected >= tof_min_days ({self.tof_min_days}), got {self.tof_max_days}")


@dataclass(frozen=True)
class CoordinatorConfig(_Config):
    """The coordinator node's scalar options (the ``[coordinator]`` table; nodes/coordinator.py says what
    each does). The one definition: the node layer checks ``--set`` and profile values against it."""

    profile: str = _spec("str", "")
    out_dir: str = _spec("str", "")
    require_recorder: bool = _spec("bool", False)
    recorder_timeout_s: float = _spec("float", 60.0, min=0.0, closed=False)
    lease_s: float = _spec("float", 60.0, min=0.0, closed=False)
    max_failures: int = _spec("int", 3, min=1)
    max_reissues: int = _spec("int", 5, min=0)
    retry_after_s: float = _spec("float", 0.2, min=0.0)
    linger_s: float = _spec("float", 5.0, min=0.0, closed=False)
    heartbeat_s: float = _spec("float", 1.0, min=0.0, closed=False)
    stall_s: float = _spec("float", 120.0, min=0.0, closed=False)
    max_held: int = _spec("int", 2, min=1)
    max_strikes: int = _spec("int", 5, min=1)
    log_rejections_s: float = _spec("float", 2.0, min=0.0, closed=False)
    resume_from: str = _spec("str", "")


def check_field(cls, key: str, value):
    """Check one value against a config class's field (unknown key or bad value: InputError naming the key)."""
    names = {f.name: f for f in fields(cls)}
    if key not in names:
        raise InputError(f"{key}: unknown key (expected one of {', '.join(sorted(names))})")
    return _check(cls, key, value, names[key].metadata)


@dataclass(frozen=True)
class BushConfig:
    """Everything that decides a bush's outcome: the stage-one grid and the later stages."""

    stage1: dict = field(default_factory=lambda: screening.resolve_grid({}))
    expand: ExpandConfig = field(default_factory=ExpandConfig)
    capacity: CapacityConfig = field(default_factory=CapacityConfig)
    prune: PruneConfig = field(default_factory=PruneConfig)
    finish: FinishConfig = field(default_factory=FinishConfig)

    def as_dict(self) -> dict:
        return {"stage1": dict(self.stage1), "expand": self.expand.as_dict(), "capacity": self.capacity.as_dict(),
                "prune": self.prune.as_dict(), "finish": self.finish.as_dict()}

    @classmethod
    def from_dict(cls, d: dict | None, where: str = "", under: str = "") -> "BushConfig":
        """From builtins; errors read ``<where>: [<under><table>] key: expected ...``."""
        d = dict(d or {})
        unknown = sorted(set(d) - set(BUSH_TABLES))
        prefix = f"{where}: " if where else ""
        if unknown:
            raise InputError(f"{prefix}unknown table {unknown[0]!r} (expected some of {sorted(BUSH_TABLES)})")
        try:
            stage1 = screening.resolve_grid(d.get("stage1", {}))
        except InputError as exc:
            raise InputError(f"{prefix}[{under}stage1] {exc}") from None
        parts = {name: BUSH_TABLES[name].from_dict(d.get(name, {}), f"{prefix}[{under}{name}]")
                 for name in BUSH_TABLES if name != "stage1"}
        return cls(stage1=stage1, **parts)

    def replace(self, **tables) -> "BushConfig":
        """A copy with some settings changed: ``replace(prune={"keep": 300})`` (validated)."""
        d = self.as_dict()
        for name, over in tables.items():
            d.setdefault(name, {}).update(over)
        return BushConfig.from_dict(d)


BUSH_TABLES = {"stage1": None, "expand": ExpandConfig, "capacity": CapacityConfig, "prune": PruneConfig, "finish": FinishConfig}
PROFILE_TABLES = ("run", "coordinator", "screener", "expander", "shooter", "recorder")
RUN_KEYS = ("name", "workers", "description", "max_restarts", "auth", "until")
UNTIL = ("stage1", "bush", "solution")
"""How far ``kust run`` goes: stage one only, the whole bush, or the bush and the low-thrust conversion."""


@dataclass(frozen=True)
class RunProfile:
    """A resolved run profile: where it came from, the run's name and workers, the coordinator's queue
    settings, the bush, and the node tables passed through as given."""

    path: str
    name: str
    workers: int
    description: str
    coordinator: CoordinatorConfig
    bush: BushConfig
    nodes: dict = field(default_factory=dict)
    max_restarts: int = 3
    auth: bool = True
    until: str = "solution"
    shoot: dict = field(default_factory=dict)  # kust.pipeline.resolve_shoot of [coordinator.shoot]
    coordinator_given: dict = field(default_factory=dict)  # the [coordinator] scalars as written

    def as_dict(self) -> dict:
        return {"path": self.path, "name": self.name, "workers": self.workers, "description": self.description,
                "coordinator": self.coordinator.as_dict(), "bush": self.bush.as_dict(), "nodes": dict(self.nodes),
                "max_restarts": self.max_restarts, "auth": self.auth, "until": self.until, "shoot": dict(self.shoot)}


def profile_path(profile: str) -> Path:
    """The file of a profile: ``quick`` and ``full`` ship with kust; anything else is a path."""
    if profile in ("quick", "full"):
        return Path(str(resources.files("kust") / "data" / "profiles" / f"{profile}.toml"))
    p = Path(profile)
    if not p.is_file():
        raise InputError(f"--profile: expected quick, full or a TOML file, got {profile!r} (no such file)")
    return p


def profile_from_dict(data: dict, path: str = "profile") -> RunProfile:
    """Resolve the tables of a decoded profile (see the module docstring)."""
    unknown = sorted(set(data) - set(PROFILE_TABLES))
    if unknown:
        raise InputError(f"{path}: unknown table [{unknown[0]}] (expected some of {list(PROFILE_TABLES)})")
    for t in PROFILE_TABLES:
        if t in data and not isinstance(data[t], dict):
            raise InputError(f"{path}: [{t}]: expected a table, got {data[t]!r}")
    run = dict(data.get("run", {}))
    bad = sorted(set(run) - set(RUN_KEYS))
    if bad:
        raise InputError(f"{path}: [run] unknown key {bad[0]!r} (expected some of {list(RUN_KEYS)})")
    workers = run.get("workers", 2)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"{path}: [run] workers: expected an integer >= 1, got {workers!r}")
    for k in ("name", "description"):
        if k in run and not isinstance(run[k], str):
            raise InputError(f"{path}: [run] {k}: expected a string, got {run[k]!r}")
    max_restarts = run.get("max_restarts", 3)
    if isinstance(max_restarts, bool) or not isinstance(max_restarts, int) or max_restarts < 0:
        raise InputError(f"{path}: [run] max_restarts: expected an integer >= 0, got {max_restarts!r}")
    auth = run.get("auth", True)
    if not isinstance(auth, bool):
        raise InputError(f"{path}: [run] auth: expected true or false, got {auth!r}")
    until = run.get("until", "solution")
    if until not in UNTIL:
        raise InputError(f"{path}: [run] until: expected one of {', '.join(UNTIL)}, got {until!r}")
    coord = dict(data.get("coordinator", {}))
    shoot = coord.pop("shoot", {})
    if not isinstance(shoot, dict):
        raise InputError(f"{path}: [coordinator.shoot]: expected a table, got {shoot!r}")
    from ..pipeline import resolve_shoot

    try:
        shoot = resolve_shoot(shoot)
    except InputError as exc:
        raise InputError(f"{path}: [coordinator.shoot] {str(exc).removeprefix('shoot: ')}") from None
    tables = {k: coord.pop(k) for k in list(coord) if k in BUSH_TABLES}
    for k, v in tables.items():
        if not isinstance(v, dict):
            raise InputError(f"{path}: [coordinator.{k}]: expected a table, got {v!r}")
    queue = CoordinatorConfig.from_dict(coord, f"{path}: [coordinator]")
    bush = BushConfig.from_dict(tables, str(path), "coordinator.")
    name = run.get("name", Path(path).stem)
    nodes = {t: dict(data[t]) for t in ("screener", "expander", "shooter", "recorder") if t in data}
    return RunProfile(str(path), str(name), int(workers), str(run.get("description", "")), queue, bush, nodes,
                      max_restarts, auth, until, shoot, coord)


def nesting_depth(value, limit: int = 32) -> int:
    """Depth of nested lists/dicts, counted up to ``limit + 1`` (no recursion: safe on hostile input)."""
    depth, stack = 0, [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, (list, tuple, dict)):
            depth = max(depth, d)
            if depth > limit:
                return depth
            stack.extend((x, d + 1) for x in (v.values() if isinstance(v, dict) else v))
    return depth


def read_toml(path) -> dict:
    """A TOML file, or InputError with one line naming it (unreadable, not TOML, nested over 32 deep)."""
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise InputError(f"{path}: expected tables and values nested at most 32 deep") from None
    if nesting_depth(data) > 32:
        raise InputError(f"{path}: expected tables and values nested at most 32 deep")
    return data


def load_profile(profile: str) -> RunProfile:
    """Read and resolve a profile (``quick``, ``full`` or a TOML file)."""
    path = profile_path(profile)
    return profile_from_dict(read_toml(path), str(path))


def defaults() -> dict:
    """Every default, by table (for docs and ``--help``)."""
    return {name: {f.name: (f.default if f.default is not MISSING else None) for f in fields(cls)}
            for name, cls in BUSH_TABLES.items() if cls is not None}
