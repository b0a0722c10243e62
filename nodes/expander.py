"""The expander: the bush's later stages (expansion and final-stage tasks of kust.tour.stages) on the pull loop.

``kust node expander --run ID --connect tcp/127.0.0.1:PORT``. A task's params are the task's ``as_dict()``
form, its TaskResult data the StageResult's (every child branch or complete tour of the task, so the
recording holds them all, batched per task). The numba kernels are compiled (or loaded from the cache) once
at start, before the node declares itself alive, so no task pays for it.
"""

from __future__ import annotations

import threading

from kust.tour import stages

from .runtime import NodeConfig
from .worker import serve


def stage_task(params: dict) -> dict:
    """Task kinds ``expand`` and ``finish``: params (a task's as_dict) -> its StageResult as a dict."""
    task = stages.task_from_dict(params)
    return stages.KINDS[task.kind].run_task(task).as_dict()


def warmup() -> None:
    """Compile the expansion and final-stage kernels on one first-stage branch of a one-asteroid screen."""
    from kust.tour.bush import branch_from_transfer
    from kust.tour.config import BushConfig
    from kust.tour import screening

    cfg = BushConfig().replace(stage1={"launch_first_mjd": 59000.0, "launch_last_mjd": 59060.0, "body_stride": 40})
    transfers = [t for task in screening.make_tasks(cfg.stage1) for t in screening.screen(task.params).candidates]
    parents = tuple(branch_from_transfer(t) for t in transfers[:2])
    if parents:
        stages.Expand.run_task(stages.ExpandTask("warmup-e", 2, parents, cfg.expand, cfg.capacity, cfg.prune.rank_kg_per_year))
        stages.Finish.run_task(stages.FinishTask("warmup-f", 2, parents[:1], cfg.finish, cfg.expand, cfg.capacity))


def run(cfg: NodeConfig, stop: threading.Event) -> int:
    return serve(cfg, stop, "expander", {stages.EXPAND: stage_task, stages.FINISH: stage_task}, warmup=warmup)
