"""The bush's stage sequence as a pure state machine: which stage runs next, on which tasks, and what
its merged results decide.

:class:`BushPlan` is the one place that knows the order of the stages (``docs/bush.md``): stage one
(screening, unless its transfers are given), then for each later stage an expansion of the kept set,
followed by the final stage (the rendezvous) on the late branches of the new kept set (on every branch
when the expansion kept nothing or it is the last stage). A plan is driven by

- :attr:`BushPlan.step`: the :class:`Step` to run now (its tasks, from ``KINDS[kind].make_tasks``), or
  None when the bush is complete;
- :meth:`BushPlan.check`: the problems of one result against its task (``check_result`` of the kind);
- :meth:`BushPlan.complete`: the accepted results of every task of the step -> the merged kept set (or
  tours), the step's :class:`~kust.tour.stages.StageSummary`, and the next step.

``kust tour grow`` runs the tasks in this process (:func:`kust.tour.stages.grow`), the swarm's
coordinator hands them to expander nodes, and ``kust replay --verify`` feeds the recorded results back
in: all three drive this class, so the same settings give the same kept sets, digests and tours.
"""

from __future__ import annotations

from dataclasses import dataclass

from .config import BushConfig
from .stages import EXPAND, FINISH, KINDS, SCREEN, Finish, first_stage, result_from_dict, summarise


@dataclass(frozen=True)
class Step:
    """One stage of a plan: its kind (screen, expand, finish), stage number and tasks."""

    kind: str
    stage: int
    tasks: tuple

    @property
    def name(self) -> str:
        return f"stage {self.stage} {self.kind}"


class BushPlan:
    """The stage sequence of one bush (see the module docstring). ``max_stages``: expansion stages at
    most (default ``cfg.prune.max_stages``); ``transfers``: stage-one transfers already screened (then
    the plan starts with stage two)."""

    def __init__(self, cfg: BushConfig, max_stages: int | None = None, transfers=None):
        self.cfg = cfg
        self.n_stages = cfg.prune.max_stages if max_stages is None else int(max_stages)
        self.summaries: list = []
        self.tours: list = []  # best complete tours so far, best first
        self.kept: list = []  # the last expansion's (or stage one's) kept set
        self._children = None  # an expansion's kept set while its final stage runs
        self.last_kept: list = []  # what the step closed last kept (branches, or tours for a final stage)
        if transfers is None:
            self.step = Step(SCREEN, 1, tuple(KINDS[SCREEN].make_tasks((), cfg)))
        else:
            self.step = None
            kept, counts = first_stage(transfers, cfg)
            self._after_screen(kept, counts, 0, 0.0)

    # ------------------------------------------------------------------ driving
    @property
    def done(self) -> bool:
        return self.step is None

    def task(self, task_id: str):
        """The task of the current step with this id (KeyError when there is none)."""
        for t in self.step.tasks if self.step else ():
            if t.task_id == task_id:
                return t
        raise KeyError(task_id)

    def check(self, task, result) -> list:
        """Problems of ``result`` (a StageResult or its dict form) against ``task``; empty: accept it."""
        if isinstance(result, dict):
            result = result_from_dict(result)
        return KINDS[task.kind].check_result(task, result)

    def complete(self, results, wall_s: float = 0.0):
        """Close the current step with its accepted results (StageResults, any order, one per task);
        returns the step's StageSummary and moves :attr:`step` on."""
        step = self.step
        if step is None:
            raise RuntimeError("the bush is complete: no step to close")
        results = [result_from_dict(r) if isinstance(r, dict) else r for r in results]
        ids = sorted(r.task_id for r in results)
        want = sorted(t.task_id for t in step.tasks)
        if ids != want:
            raise ValueError(f"{step.name}: results for {len(ids)} task(s), expected one for each of {len(want)}")
        n = len(step.tasks)
        if step.kind == SCREEN:
            kept, counts = KINDS[SCREEN].merge(results, self.cfg, step.stage)
            return self._after_screen(kept, counts, n, wall_s)
        if step.kind == EXPAND:
            children, counts = KINDS[EXPAND].merge(results, self.cfg, step.stage)
            s = summarise(step.stage, EXPAND, children, counts, n, wall_s)
            self.summaries.append(s)
            self.last_kept = children
            last = not children or step.stage == self.n_stages + 1
            finish_on = Finish.late(children if children else self.kept, self.cfg, last)
            self._children = children
            if finish_on:
                self.step = Step(FINISH, step.stage, tuple(Finish.make_tasks(finish_on, self.cfg, step.stage, True)))
            else:
                self._next_expansion(step.stage)
            return s
        tours, counts = KINDS[FINISH].merge(results, self.cfg, step.stage, previous=self.tours)
        self.tours = self.last_kept = tours
        s = summarise(step.stage, FINISH, tours, counts, n, wall_s)
        self.summaries.append(s)
        self._next_expansion(step.stage)
        return s

    # ------------------------------------------------------------------ internals
    def _after_screen(self, kept, counts, n_tasks, wall_s):
        self.kept = self.last_kept = kept
        s = summarise(1, SCREEN, kept, counts, n_tasks, wall_s)
        self.summaries.append(s)
        self.step = self._expansion(2) if kept and self.n_stages >= 1 else None
        return s

    def _expansion(self, stage: int) -> Step:
        return Step(EXPAND, stage, tuple(KINDS[EXPAND].make_tasks(self.kept, self.cfg, stage)))

    def _next_expansion(self, stage: int) -> None:
        children, self._children = self._children, None
        if children:
            self.kept = children
        self.step = self._expansion(stage + 1) if children and stage < self.n_stages + 1 else None
