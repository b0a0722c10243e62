"""The whole run as one pure state machine: the bush's stages, then the low-thrust conversion of its best
tours.

:class:`RunPlan` composes :class:`kust.tour.plan.BushPlan` (screen, expand, finish) with the shooting
stage of :mod:`kust.indirect.stage` (stage number :data:`STAGE_SHOOT`). It speaks plain data, as tasks and
results travel between nodes:

- :attr:`RunPlan.step`: the current :class:`WireStep` (kind, stage, tasks as ``(task_id, params)``);
- :meth:`RunPlan.check`: ``(task_id, data) -> (problems, value)``; empty problems: the result may be
  accepted, ``value`` is what :meth:`complete` takes for it;
- :meth:`RunPlan.complete`: the values of every task of the step -> the step's summary (plain dict: kind,
  stage, n_kept, digest, best, detail); the plan moves on.

The swarm's coordinator and ``kust replay --verify`` both drive it (the coordinator with results as they
are accepted, verify with the recorded ones), so a recording re-derives every decision of the run with
the same code. Without a bush (``bush=None``) the plan is the conversion of the given ``tours`` alone.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import InputError
from .indirect import stage as shooting
from .tour.config import BushConfig
from .tour.plan import BushPlan
from .tour.stages import FINISH, result_from_dict, task_from_dict

SHOOT = shooting.TASK_KIND
STAGE_SHOOT = 1000
"""Stage number of the shooting stage (after every stage of the bush)."""
SHOOT_DEFAULTS = {"top": 2, **shooting.SETTINGS_DEFAULTS}
"""Shooting settings of a run: ``top`` best complete tours of the bush are converted (0: none)."""
BEST_COUNT = 5


@dataclass(frozen=True)
class WireStep:
    kind: str
    stage: int
    tasks: tuple  # of (task_id, params)


def resolve_shoot(options: dict | None) -> dict:
    """Shooting settings with defaults (``top`` and kust.indirect.stage's); InputError naming a bad one."""
    options = dict(options or {})
    top = options.pop("top", SHOOT_DEFAULTS["top"])
    if isinstance(top, bool) or not isinstance(top, int) or top < 0:
        raise InputError(f"shoot: top: expected an integer >= 0, got {top!r}")
    return {"top": top, **shooting.resolve_settings(options)}


def _best_maps(kind: str, kept) -> list:
    if kind == FINISH:
        return [{"K": t.K, "final_mass_kg": round(t.final_mass_kg, 6), "launch_mjd": t.branch.epochs[0],
                 "last": t.branch.bodies[-1]} for t in kept[:BEST_COUNT]]
    return [{"K": len(b.bodies), "mass_kg": round(b.mass_kg, 6), "launch_mjd": b.epochs[0], "last": b.bodies[-1]}
            for b in kept[:BEST_COUNT]]


class RunPlan:
    """A run: the bush of ``bush`` (a BushConfig, or None), then the conversion of its ``top`` best tours
    (``shoot`` settings, or None for no conversion); with no bush, the conversion of ``tours``
    (kust.tour/1 dicts)."""

    def __init__(self, bush: BushConfig | None, shoot: dict | None = None, tours=None, max_stages: int | None = None):
        self.shoot = resolve_shoot(shoot) if shoot is not None else None
        self.bush = BushPlan(bush, max_stages) if bush is not None else None
        self.shoot_tours: list = []  # the kust.tour/1 dicts converted
        self.shoot_merged = None  # kust.indirect.stage.merge of the shooting stage
        self.shoot_results: dict = {}
        self.summaries: list = []  # every step's summary dict, in order
        self._shoot_tasks = None
        if self.bush is None:
            if not tours:
                raise InputError("run: expected a bush configuration or at least one tour to convert")
            if self.shoot is None:
                self.shoot = resolve_shoot({})
            self._start_shoot(list(tours))
        self._refresh()

    # ------------------------------------------------------------------ state
    def _refresh(self) -> None:
        if self.bush is not None and self.bush.step is not None:
            s = self.bush.step
            self.step = WireStep(s.kind, s.stage, tuple((t.task_id, t.as_dict()) for t in s.tasks))
        elif self._shoot_tasks is not None and self.shoot_merged is None:
            self.step = WireStep(SHOOT, STAGE_SHOOT, tuple((t.task_id, t.params) for t in self._shoot_tasks))
        else:
            self.step = None

    @property
    def done(self) -> bool:
        return self.step is None

    @property
    def tours(self) -> list:
        """The bush's best complete tours (CompleteTour), best first."""
        return list(self.bush.tours) if self.bush is not None else []

    def _start_shoot(self, docs) -> None:
        self.shoot_tours = docs
        settings = {k: v for k, v in self.shoot.items() if k != "top"}
        self._shoot_tasks = shooting.make_tasks(docs, settings) if docs else None

    # ------------------------------------------------------------------ driving
    def check(self, task_id: str, data: dict) -> tuple[list, object]:
        """Problems of a result's data against the current step's task ``task_id``, and its value."""
        step = self.step
        if step is None:
            return ["the run has no open stage"], None
        params = dict(step.tasks).get(task_id)
        if params is None:
            return [f"task {task_id!r} is not a task of {step.kind} stage {step.stage}"], None
        if step.kind == SHOOT:
            valid, problems = shooting.check_result(params, data)
            return problems, (data, valid)
        result = result_from_dict(data)
        return self.bush.check(task_from_dict(params), result), result

    def complete(self, values: dict, wall_s: float = 0.0) -> dict:
        """Close the current step with the value of each of its tasks (from :meth:`check`); returns its summary."""
        step = self.step
        if step is None:
            raise RuntimeError("the run is complete: no stage to close")
        order = [tid for tid, _ in step.tasks]
        missing = [t for t in order if t not in values]
        if missing:
            raise ValueError(f"{step.kind} stage {step.stage}: no result for {len(missing)} task(s), e.g. {missing[0]}")
        if step.kind == SHOOT:
            self.shoot_results = {t: values[t][0] for t in order}
            valid = {t: bool(values[t][1]) for t in order}
            merged = shooting.merge(order, self.shoot_results, valid)
            self.shoot_merged = merged
            out = {"kind": SHOOT, "stage": STAGE_SHOOT, "n_tasks": len(order), "n_kept": merged["n_valid"],
                   "digest": shooting.digest(merged), "best": list(merged["tasks"]), "detail": merged, "wall_s": wall_s}
        else:
            s = self.bush.complete([values[t] for t in order], wall_s)
            out = {"kind": s.kind, "stage": s.stage, "n_tasks": s.n_tasks, "n_kept": s.n_kept, "digest": s.digest,
                   "best": _best_maps(s.kind, self.bush.last_kept), "detail": s.as_dict(), "wall_s": wall_s}
            if self.bush.step is None and self.shoot is not None and self.shoot["top"] > 0:
                self._start_shoot([t.to_tour().to_dict() for t in self.bush.tours[: self.shoot["top"]]])
        self.summaries.append(out)
        self._refresh()
        return out
