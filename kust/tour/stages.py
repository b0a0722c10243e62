"""The stage protocol of the bush: the same small set of pure functions for every stage kind.

Kinds: ``screen`` (stage one: Lambert screening Earth -> asteroids), ``expand`` (one more asteroid per
branch) and ``finish`` (the rendezvous). For each kind ``K = KINDS[kind]``:

- ``K.make_tasks(kept, cfg, stage)``: the tasks of a stage from the kept set (the screen stage takes
  none) and the :class:`~kust.tour.config.BushConfig`, ids in a fixed order;
- ``K.run_task(task)``: one task -> a :class:`StageResult` (pure: a function of the task alone);
- ``K.check_result(task, result)``: the problems of a result against its task (bodies, epochs, limits),
  a list of one-line strings (empty: accepted);
- ``K.merge(results, cfg, stage)``: the next kept set and the counts, in a deterministic total order
  that does not depend on the order the results arrived in or how the work was split into tasks.

:func:`summarise` turns the counts into a :class:`StageSummary`. Tasks and results are frozen dataclasses
of builtins, tuples and :class:`~kust.tour.bush.Branch` values, with ``as_dict`` / ``from_dict``
(:func:`task_from_dict`, :func:`result_from_dict`) so they travel as plain dicts. :func:`grow` runs a
whole bush with these functions in one process; a swarm runs the same functions on workers.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import constants as C
from ..errors import InputError
from . import recheck, screening
from .bush import Branch, branch_from_transfer
from .capacity import branch_excess
from .config import BushConfig, CapacityConfig, ExpandConfig, FinishConfig
from .expand import expand_batch
from .finish import CompleteTour, best_tours, finish_batch
from .prune import kept_digest, prune, rank_key

SCREEN, EXPAND, FINISH = "screen", "expand", "finish"


# ------------------------------------------------------------------------------------------ tasks
@dataclass(frozen=True)
class ScreenTask:
    task_id: str
    stage: int
    params: dict  # kust.tour.screening.make_tasks params of one chunk
    kind: str = SCREEN

    def as_dict(self) -> dict:
        return {"task_id": self.task_id, "kind": self.kind, "stage": self.stage, "params": dict(self.params)}

    @classmethod
    def from_dict(cls, d):
        return cls(str(d["task_id"]), int(d["stage"]), dict(d["params"]))


@dataclass(frozen=True)
class ExpandTask:
    task_id: str
    stage: int
    parents: tuple  # of Branch
    expand: ExpandConfig
    capacity: CapacityConfig
    rank_kg_per_year: float
    kind: str = EXPAND

    def as_dict(self) -> dict:
        return {"task_id": self.task_id, "kind": self.kind, "stage": self.stage, "parents": [p.as_dict() for p in self.parents],
                "expand": self.expand.as_dict(), "capacity": self.capacity.as_dict(), "rank_kg_per_year": self.rank_kg_per_year}

    @classmethod
    def from_dict(cls, d):
        return cls(str(d["task_id"]), int(d["stage"]), tuple(Branch.from_dict(p) for p in d["parents"]),
                   ExpandConfig.from_dict(d["expand"]), CapacityConfig.from_dict(d["capacity"]), float(d["rank_kg_per_year"]))


@dataclass(frozen=True)
class FinishTask:
    task_id: str
    stage: int
    branches: tuple  # of Branch
    finish: FinishConfig
    expand: ExpandConfig
    capacity: CapacityConfig
    add_body: bool = True
    kind: str = FINISH

    def as_dict(self) -> dict:
        return {"task_id": self.task_id, "kind": self.kind, "stage": self.stage, "branches": [b.as_dict() for b in self.branches],
                "finish": self.finish.as_dict(), "expand": self.expand.as_dict(), "capacity": self.capacity.as_dict(),
                "add_body": self.add_body}

    @classmethod
    def from_dict(cls, d):
        return cls(str(d["task_id"]), int(d["stage"]), tuple(Branch.from_dict(b) for b in d["branches"]),
                   FinishConfig.from_dict(d["finish"]), ExpandConfig.from_dict(d["expand"]),
                   CapacityConfig.from_dict(d["capacity"]), bool(d["add_body"]))


_TASKS = {SCREEN: ScreenTask, EXPAND: ExpandTask, FINISH: FinishTask}


def task_from_dict(d: dict):
    """A task from its ``as_dict()`` form; InputError naming what is wrong."""
    try:
        return _TASKS[d["kind"]].from_dict(d)
    except KeyError as exc:
        raise InputError(f"task: missing field or unknown kind {exc.args[0]!r} (expected kinds {sorted(_TASKS)})") from None
    except (TypeError, ValueError) as exc:
        raise InputError(f"task: {exc}") from None


# ------------------------------------------------------------------------------------------ results
_ITEM = {SCREEN: screening.Transfer, EXPAND: Branch, FINISH: CompleteTour}


@dataclass(frozen=True)
class StageResult:
    """What one task produced: ``items`` (transfers, child branches or complete tours, by kind) and
    integer ``counts`` of the work done."""

    task_id: str
    kind: str
    stage: int
    items: tuple
    counts: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"task_id": self.task_id, "kind": self.kind, "stage": self.stage, "items": [i.as_dict() for i in self.items],
                "counts": dict(self.counts)}


def result_from_dict(d: dict) -> StageResult:
    try:
        kind = d["kind"]
        item = _ITEM[kind]
        return StageResult(str(d["task_id"]), kind, int(d["stage"]), tuple(item.from_dict(x) for x in d["items"]),
                           {str(k): int(v) for k, v in d.get("counts", {}).items()})
    except KeyError as exc:
        raise InputError(f"result: missing field or unknown kind {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise InputError(f"result: {exc}") from None


def _chunks(items, size):
    return [tuple(items[i : i + size]) for i in range(0, len(items), size)]


# ------------------------------------------------------------------------------------------ screen
class Screen:
    """Stage one: the Lambert screening of :mod:`kust.tour.screening`; its kept set is the first-stage
    branches pruned like any later stage."""

    kind = SCREEN

    @staticmethod
    def make_tasks(kept, cfg: BushConfig, stage: int = 1):
        return [ScreenTask(t.task_id, stage, t.params) for t in screening.make_tasks(cfg.stage1)]

    @staticmethod
    def run_task(task: ScreenTask) -> StageResult:
        r = screening.screen(task.params)
        return StageResult(task.task_id, SCREEN, task.stage, r.candidates, {"n_problems": r.n_problems, "n_solved": r.n_solved})

    @staticmethod
    def check_result(task: ScreenTask, result: StageResult) -> list:
        return _check_ids(task, result) + screening.check_result(task.params, result.items)

    @staticmethod
    def merge(results, cfg: BushConfig, stage: int = 1):
        results = sorted(results, key=lambda r: r.task_id)
        transfers = screening.merge_stage1(r.items for r in results)
        return first_stage(transfers, cfg)


def first_stage(transfers, cfg: BushConfig):
    """The stage-one kept set from stage-one transfers: each a first-stage branch, pruned."""
    branches = [branch_from_transfer(t) for t in transfers]
    kept, counts = prune(branches, cfg.prune)
    counts["n_transfers"] = len(transfers)
    counts["n_parents"] = 0
    return kept, counts


# ------------------------------------------------------------------------------------------ expand
class Expand:
    """One more asteroid per branch (:func:`kust.tour.expand.expand_batch`), pruned (:func:`kust.tour.prune.prune`)."""

    kind = EXPAND

    @staticmethod
    def make_tasks(kept, cfg: BushConfig, stage: int):
        ordered = sorted(kept, key=lambda b: rank_key(b, cfg.prune.rank_kg_per_year))
        return [ExpandTask(f"s{stage:03d}-e{i:04d}", stage, chunk, cfg.expand, cfg.capacity, cfg.prune.rank_kg_per_year)
                for i, chunk in enumerate(_chunks(ordered, cfg.expand.parents_per_task))]

    @staticmethod
    def run_task(task: ExpandTask) -> StageResult:
        rate = task.rank_kg_per_year
        per_parent, st = expand_batch(list(task.parents), task.expand, task.capacity,
                                      rank=lambda lst: [rank_key(c, rate) for c in lst])
        items = tuple(c for lst in per_parent for c in lst)
        return StageResult(task.task_id, EXPAND, task.stage, items, st.as_dict())

    @staticmethod
    def check_result(task: ExpandTask, result: StageResult) -> list:
        problems = _check_ids(task, result)
        ecfg = task.expand
        W = ecfg.window
        by_prefix: dict = {}
        n_par: dict = {}  # parents may share bodies and fixed epochs (they differ in the free ones)
        for p in task.parents:
            s = len(p.bodies) + 1 - min(W, len(p.bodies) + 1)
            key = (p.bodies, p.epochs[: s + 1])
            by_prefix[key] = p
            n_par[key] = n_par.get(key, 0) + 1
        per: dict = {}
        for c in result.items:
            s = len(c.bodies) - min(W, len(c.bodies))
            key = (c.bodies[:-1], c.epochs[: s + 1])
            p = by_prefix.get(key)
            where = f"child {'-'.join(c.bodies[-3:])}"
            if p is None:
                problems.append(f"{where}: its bodies and fixed epochs are not those of a parent of the task")
                continue
            per[key] = per.get(key, 0) + 1
            if c.bodies[-1] in p.bodies:
                problems.append(f"{where}: {c.bodies[-1]} visited twice")
            legs = np.diff(c.epochs)
            if not np.all(legs >= ecfg.min_leg_days - 1e-6):
                problems.append(f"{where}: a leg shorter than {ecfg.min_leg_days} d")
            if not c.duration_days < C.GTOC4_MAX_DURATION_DAYS:
                problems.append(f"{where}: duration {c.duration_days} d not < {C.GTOC4_MAX_DURATION_DAYS} d")
            if not (all(math.isfinite(x) and x >= 0 for x in c.dv_kms) and c.dv_kms[-1] <= ecfg.max_leg_dv_kms + 1e-9):
                problems.append(f"{where}: impulses not finite or above {ecfg.max_leg_dv_kms} km/s at the last body")
        if task.capacity.enabled and result.items:
            ex = branch_excess(list(result.items), task.capacity.thrust_n, task.capacity.duty)
            problems += [f"child {'-'.join(c.bodies[-3:])}: {e:.3g} km/s of impulse beyond the engine's capacity"
                         for c, e in zip(result.items, ex) if e > 1e-6]
        problems += [f"parent ...{k[0][-1]}: {n} children (more than {ecfg.max_children} each)" for k, n in per.items()
                     if n > ecfg.max_children * n_par[k]]
        if problems:
            return problems
        problems += recheck.impulse_problems(result.items, ecfg.window + 1)
        return problems + Expand.sample_problems(task, result, n_par)

    SAMPLE = 2
    """Parents of a task whose expansion is computed again by :meth:`check_result`."""

    @staticmethod
    def sample_problems(task: ExpandTask, result: StageResult, n_par: dict) -> list:
        """Expand a deterministic sample of the task's parents again, one by one: every child each gives
        must be in the result, and a parent no other parent shares its bodies and fixed epochs with must have
        exactly those children (nothing withheld, nothing added)."""
        problems = []
        W = task.expand.window
        have = [c.as_dict() for c in result.items]
        for i in recheck.sample_indices(task.task_id, len(task.parents), Expand.SAMPLE):
            p = task.parents[i]
            again = Expand.run_task(ExpandTask(task.task_id, task.stage, (p,), task.expand, task.capacity, task.rank_kg_per_year))
            want = [c.as_dict() for c in again.items]
            missing = [c for c in want if c not in have]
            if missing:
                problems.append(f"parent ...{p.bodies[-1]}: {len(missing)} of its {len(want)} children are not in the result "
                                f"(expanded again here)")
                continue
            s = len(p.bodies) + 1 - min(W, len(p.bodies) + 1)
            key = (p.bodies, p.epochs[: s + 1])
            if n_par.get(key) == 1:
                mine = [c.as_dict() for c in result.items if c.bodies[:-1] == p.bodies
                        and c.epochs[: s + 1] == p.epochs[: s + 1]]
                if mine != want:
                    problems.append(f"parent ...{p.bodies[-1]}: the result has {len(mine)} children for it, "
                                    f"expanded again here it has {len(want)}")
        return problems

    @staticmethod
    def merge(results, cfg: BushConfig, stage: int):
        results = sorted(results, key=lambda r: r.task_id)
        kept, counts = prune((c for r in results for c in r.items), cfg.prune)
        for k in ("n_parents", "n_close", "n_starts", "n_optimized", "n_below_dv", "n_fit_capacity", "lambert"):
            counts[k] = sum(int(r.counts.get(k, 0)) for r in results)
        counts["n_generated"] = counts["n_optimized"]
        return kept, counts


# ------------------------------------------------------------------------------------------ finish
class Finish:
    """The rendezvous on late branches (:func:`kust.tour.finish.finish_batch`); merge keeps the best
    ``keep_tours`` distinct complete tours (most asteroids, then highest final mass)."""

    kind = FINISH

    @staticmethod
    def late(kept, cfg: BushConfig, last: bool) -> list:
        """The branches of a kept set the final stage is tried on: all of the last stage, else those
        within ``late_days`` of the duration limit."""
        if last:
            return list(kept)
        return [b for b in kept if b.duration_days >= C.GTOC4_MAX_DURATION_DAYS - cfg.finish.late_days]

    @staticmethod
    def make_tasks(branches, cfg: BushConfig, stage: int, add_body: bool = True):
        ordered = sorted(branches, key=lambda b: rank_key(b, cfg.prune.rank_kg_per_year))
        return [FinishTask(f"s{stage:03d}-f{i:04d}", stage, chunk, cfg.finish, cfg.expand, cfg.capacity, add_body)
                for i, chunk in enumerate(_chunks(ordered, cfg.expand.parents_per_task))]

    @staticmethod
    def run_task(task: FinishTask) -> StageResult:
        tours, counts = finish_batch(task.branches, task.finish, task.expand, task.capacity, task.add_body)
        return StageResult(task.task_id, FINISH, task.stage, tuple(best_tours(tours, len(tours))), counts)

    @staticmethod
    def check_result(task: FinishTask, result: StageResult) -> list:
        problems = _check_ids(task, result)
        prefixes = {b.bodies for b in task.branches}
        for t in result.items:
            b = t.branch
            where = f"tour {'-'.join(b.bodies[-3:])}"
            if b.bodies not in prefixes and (b.bodies[:-1] not in prefixes or not task.add_body):
                problems.append(f"{where}: not an ending of a branch of the task")
            if len(set(b.bodies)) != len(b.bodies):
                problems.append(f"{where}: an asteroid visited twice")
            if not t.final_mass_kg >= C.GTOC4_MDRY_KG:
                problems.append(f"{where}: final mass {t.final_mass_kg:.3f} kg below {C.GTOC4_MDRY_KG} kg")
            if not b.duration_days < C.GTOC4_MAX_DURATION_DAYS:
                problems.append(f"{where}: duration {b.duration_days} d not < {C.GTOC4_MAX_DURATION_DAYS} d")
        problems += recheck.rendezvous_problems(result.items)
        if problems:
            return problems
        if task.capacity.enabled and result.items:
            ex = branch_excess([t.branch for t in result.items], task.capacity.thrust_n, task.capacity.duty,
                               np.array([t.rendezvous_dv_kms for t in result.items]))
            problems += [f"tour {'-'.join(t.branch.bodies[-3:])}: beyond the engine's capacity by {e:.3g} km/s"
                         for t, e in zip(result.items, ex) if e > 1e-6]
        problems += recheck.impulse_problems([t.branch for t in result.items], max(task.finish.window, task.expand.window) + 1)
        return problems + Finish.sample_problems(task, result)

    SAMPLE = 1
    """Branches of a task whose final stage is computed again by :meth:`check_result`."""

    @staticmethod
    def sample_problems(task: FinishTask, result: StageResult) -> list:
        """The final stage of a deterministic sample of the task's branches again: for every tour it gives,
        the result must hold a tour of the same asteroids at least as good (the merge keeps one tour per
        asteroid sequence, the best)."""
        best = {t.branch.bodies: t for t in result.items}
        problems = []
        for i in recheck.sample_indices(task.task_id, len(task.branches), Finish.SAMPLE):
            b = task.branches[i]
            again = Finish.run_task(FinishTask(task.task_id, task.stage, (b,), task.finish, task.expand, task.capacity, task.add_body))
            for t in again.items:
                got = best.get(t.branch.bodies)
                if got is None or got.sort_key > t.sort_key:
                    problems.append(f"branch ...{b.bodies[-1]}: its tour ending {'-'.join(t.branch.bodies[-2:])} "
                                    f"(final mass {t.final_mass_kg:.3f} kg, computed again here) is "
                                    + ("missing from the result" if got is None else f"reported worse ({got.final_mass_kg:.3f} kg)"))
        return problems

    @staticmethod
    def merge(results, cfg: BushConfig, stage: int, previous=()):
        results = sorted(results, key=lambda r: r.task_id)
        tours = best_tours(list(previous) + [t for r in results for t in r.items], cfg.finish.keep_tours)
        counts = {"n_parents": sum(int(r.counts.get("n_branches", 0)) for r in results),
                  "n_children": sum(len(r.items) for r in results), "n_kept": len(tours),
                  "lambert": sum(int(r.counts.get("lambert", 0)) for r in results)}
        return tours, counts


KINDS = {SCREEN: Screen, EXPAND: Expand, FINISH: Finish}


def _check_ids(task, result) -> list:
    out = []
    if result.task_id != task.task_id:
        out.append(f"result for task {result.task_id!r}, expected {task.task_id!r}")
    if result.kind != task.kind or result.stage != task.stage:
        out.append(f"result of kind {result.kind!r} stage {result.stage}, expected {task.kind!r} stage {task.stage}")
    return out


# ------------------------------------------------------------------------------------------ summaries
@dataclass(frozen=True)
class StageSummary:
    """Per stage: parents, children generated, passing each bound, kept, best K and mass, distinct
    launch dates, wall time, the work done and the kept set's digest."""

    stage: int
    kind: str
    n_tasks: int
    n_parents: int
    n_children: int
    n_passing: dict
    n_kept: int
    best_K: int
    best_mass_kg: float
    n_launch_dates: int
    wall_s: float
    lambert: int
    digest: str

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def summarise(stage: int, kind: str, kept, counts: dict, n_tasks: int, wall_s: float) -> StageSummary:
    passing = {k: int(counts[k]) for k in ("n_close", "n_optimized", "n_below_dv", "n_fit_capacity", "n_distinct",
                                            "n_pass_duration", "n_pass_mass", "n_pass_limit", "n_transfers") if k in counts}
    if kind == FINISH:
        best_k = kept[0].K if kept else 0
        best_m = kept[0].final_mass_kg if kept else math.nan
        launches = len({t.branch.epochs[0] for t in kept})
    else:
        best_k = len(kept[0].bodies) if kept else 0
        best_m = max((b.mass_kg for b in kept), default=math.nan)
        launches = len({b.epochs[0] for b in kept})
    return StageSummary(stage, kind, n_tasks, int(counts.get("n_parents", 0)), int(counts.get("n_children", 0)), passing, len(kept),
                        best_k, float(best_m), launches, float(wall_s), int(counts.get("lambert", 0)), kept_digest(kept))


def run_stage(kind_cls, tasks, cfg, stage, order=None, pool=None, **merge_kw):
    """Run every task of a stage (in ``order``, a permutation, when given; on ``pool``, a
    :class:`TaskPool`, when given), check each result against its task (:func:`run_tasks`) and merge."""
    todo = [tasks[i] for i in (order if order is not None else range(len(tasks)))]
    return kind_cls.merge(run_tasks(todo, pool), cfg, stage, **merge_kw)


def _worker_init():
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the pool


class TaskPool:
    """``workers`` processes running stage tasks (spawned, one numba thread each). The tasks are pure,
    so the results, merged in their total order, are those of one process."""

    def __init__(self, workers: int):
        import multiprocessing as mp
        import os

        old = os.environ.get("NUMBA_NUM_THREADS")
        os.environ["NUMBA_NUM_THREADS"] = "1"
        try:
            self._pool = mp.get_context("spawn").Pool(workers, initializer=_worker_init)
        finally:
            if old is None:
                os.environ.pop("NUMBA_NUM_THREADS", None)
            else:
                os.environ["NUMBA_NUM_THREADS"] = old

    def map(self, fn, tasks):
        return self._pool.map(fn, tasks, chunksize=1)

    def close(self, terminate=False):
        (self._pool.terminate if terminate else self._pool.close)()
        self._pool.join()


# ------------------------------------------------------------------------------------------ one process
@dataclass
class GrowResult:
    summaries: list
    tours: list  # best complete tours, best first
    kept: list  # the last stage's kept set
    interrupted: bool = False

    @property
    def best(self):
        return self.tours[0] if self.tours else None


def grow(cfg: BushConfig, transfers=None, progress=None, max_stages: int | None = None, workers: int = 1) -> GrowResult:
    """Grow a bush in this process: the stages of :class:`kust.tour.plan.BushPlan` (stage one screened
    here unless ``transfers`` are given, expansion stages up to ``max_stages`` more asteroids, default
    ``cfg.prune.max_stages``, the final stage on late branches after every stage and on the last kept
    set; it may add one more asteroid on a long final leg: at most max_stages + 2 in all), each task run
    with its kind's ``run_task`` and checked with ``check_result``. ``progress(summary)`` is called after
    each stage. Ctrl-C (KeyboardInterrupt) stops the growth and returns what was found so far with
    ``interrupted`` set. ``workers`` > 1 runs the tasks of every stage on that many processes
    (:class:`TaskPool`): the same result, sooner."""
    from .plan import BushPlan

    report = progress or (lambda s: None)
    pool = TaskPool(workers) if workers > 1 else None
    plan = None
    interrupted = False
    try:
        plan = BushPlan(cfg, max_stages, transfers)
        if plan.summaries:
            report(plan.summaries[-1])
        while plan.step is not None:
            t0 = time.perf_counter()
            results = run_tasks(plan.step.tasks, pool)
            report(plan.complete(results, time.perf_counter() - t0))
    except KeyboardInterrupt:
        interrupted = True
        if pool is not None:
            pool.close(terminate=True)
            pool = None
    finally:
        if pool is not None:
            pool.close()
    if plan is None:
        return GrowResult([], [], [], interrupted)
    return GrowResult(plan.summaries, plan.tours, plan.kept, interrupted)


def run_tasks(tasks, pool=None) -> list:
    """Run tasks of one kind (on ``pool`` when given) and check each result against its task; raises
    RuntimeError listing the problems of a failing result."""
    tasks = list(tasks)
    if not tasks:
        return []
    kind_cls = KINDS[tasks[0].kind]
    outs = pool.map(kind_cls.run_task, tasks) if pool is not None and len(tasks) > 1 else [kind_cls.run_task(t) for t in tasks]
    for t, r in zip(tasks, outs):
        problems = kind_cls.check_result(t, r)
        if problems:
            raise RuntimeError(f"task {t.task_id}: " + "; ".join(problems[:5]))
    return outs
