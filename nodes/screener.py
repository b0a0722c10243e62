"""The screener: stage-one Lambert screening tasks (kust.tour.screening.screen) on the pull loop: kind
``stage1.screen`` of a stage-one-only run, kind ``screen`` (kust.tour.stages.Screen) of a bush run.

``kust node screener --run ID --connect tcp/127.0.0.1:PORT``. The numba kernels are compiled (or loaded
from the cache) once at start, before the node declares itself alive, so no task pays for it.
"""

from __future__ import annotations

import threading

from kust.tour import screening, stages

from .runtime import NodeConfig
from .worker import serve


def screen_task(params: dict) -> dict:
    """Task kind ``stage1.screen``: params -> TaskResult data ({"candidates": [...], "n_problems": n})."""
    return screening.screen(params).as_dict()


def bush_screen_task(params: dict) -> dict:
    """Task kind ``screen`` of a bush run: params (a kust.tour.stages.ScreenTask as_dict) -> its StageResult as a dict."""
    task = stages.task_from_dict(params)
    return stages.Screen.run_task(task).as_dict()


def warmup() -> None:
    """Compile (or load from numba's cache) the serial and the parallel ephemeris and Lambert kernels:
    a one-problem task, then one above the kernels' parallel threshold (~20 000 problems)."""
    name = screening.grid_bodies(screening.resolve_grid({"max_bodies": 1}))[0]
    for n_launch, tofs in ((1, [30.0]), (401, [20.0 + 0.8 * k for k in range(51)])):
        screening.screen({"bodies": [name], "launch_first_mjd": 57033.0, "launch_step_days": 10.0,
                          "n_launch": n_launch, "tof_days": tofs, "vinf_max_kms": 4.1})


def run(cfg: NodeConfig, stop: threading.Event) -> int:
    return serve(cfg, stop, "screener", {screening.TASK_KIND: screen_task, stages.SCREEN: bush_screen_task}, warmup=warmup)
