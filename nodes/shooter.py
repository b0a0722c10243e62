"""The shooter: low-thrust conversion tasks (kust.indirect.stage.run_task) on the pull loop.

``kust node shooter --run ID --connect tcp/127.0.0.1:PORT``. Every Newton and continuation step of a task
is published as a ShootingStep on ``kust/<run>/shooting/<task id>/steps`` as it happens, the outcome as a
ShootingResult, then the TaskResult (the trajectory, its summary and its validation) for the coordinator.
The numba kernels are compiled (or loaded from the cache) before the node declares itself alive.
"""

from __future__ import annotations

import threading

import messages as M
from kust.indirect import stage

from .runtime import NodeConfig
from .worker import serve


def shoot_task(params: dict, send) -> dict:
    """Task kind ``shoot``: params {"tour", "s_final", "max_drops"} -> TaskResult data (stage.run_task)."""
    task_id = str(params.get("task_id", ""))

    def on_step(step):
        send(M.ShootingStep, task_id=task_id, phase=step.stage, parameter=float(step.tau), iteration=int(step.iteration),
             residual_norm=float(step.residual_norm), residual_max=float(step.residual_max), step_length=float(step.step),
             unknowns=tuple(float(x) for x in step.unknowns))

    data = stage.run_task(params, on_step=on_step)
    send(M.ShootingResult, task_id=task_id, status=data["status"], message=data["message"][:2000],
         converged=data["converged"], iterations=data["newton_iterations"],
         data={"K": data["K"], "K_before": data["K_before"], "final_mass_kg": data["final_mass_kg"], "dropped": data["dropped"],
               "valid": bool(data["validation"].get("ok", False)), "stages": data["stages"]})
    return data


shoot_task.publishes = True


def warmup() -> None:
    """Compile the integrator and the conversion on the shipped two-asteroid example."""
    from kust.tour.cli import example_tours
    from kust.tour.model import read_tour

    task = stage.make_tasks([read_tour(example_tours()["lowthrust"])], {"s_final": 1.0, "s_fuel": None})[0]
    stage.run_task(task.params)


def run(cfg: NodeConfig, stop: threading.Event) -> int:
    return serve(cfg, stop, "shooter", {stage.TASK_KIND: shoot_task}, warmup=warmup, prefetch_default=False)
