"""Every message type of the swarm (see /work/tmp/swarm_contract.md and the README of messages).

Units: km, km/s, kg, s; epochs in MJD. Lists of numbers are lists of floats on the wire (held as tuples).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional

from .core import Message, MessageError, register, spec


@register
@dataclass(frozen=True)
class RunConfig(Message):
    """The resolved configuration of a run, published first by the coordinator."""

    TYPE = "kust.RunConfig/1"
    TOPIC = "config"

    profile: str = spec(doc="profile name or file the config came from")
    config: dict = spec(json_only=True, doc="the resolved configuration (JSON values only)")
    versions: dict[str, str] = spec(doc="package name -> version")


@register
@dataclass(frozen=True)
class WorkRequest(Message):
    """An idle worker asking the coordinator for work (the payload of a query on kust/<run>/work/<role>)."""

    TYPE = "kust.WorkRequest/1"
    TOPIC = "work/{role}"

    worker_id: str = spec(ident=True, doc="node id of the worker")
    role: str = spec(ident=True, doc="the worker's role, e.g. 'screener'")


@register
@dataclass(frozen=True)
class Task(Message):
    """One unit of work assigned to one worker (published by the coordinator when it assigns).

    ``attempt`` counts issues of the same task id (a re-issue after a lost worker or a failure has a
    higher attempt). ``lease_s``: the worker must deliver (or renew) within this many seconds.
    """

    TYPE = "kust.Task/1"
    TOPIC = "tasks/{worker_id}"

    task_id: str = spec(ident=True, doc="task id, unique in the run")
    kind: str = spec(doc="what to do, e.g. 'screen'")
    stage: int = spec(ge=0, doc="bush stage the task belongs to")
    attempt: int = spec(ge=0, doc="issue number of this task id")
    worker_id: str = spec(ident=True, doc="node id of the worker the task is assigned to")
    lease_s: float = spec(gt=0.0, doc="lease, s")
    params: dict = spec(doc="the task's inputs")


@register
@dataclass(frozen=True)
class WorkReply(Message):
    """The coordinator's answer to a WorkRequest (a query reply; no key of its own).

    status: 'task' (then ``task`` is set), 'none_yet' (ask again after ``retry_after_s``), 'run_over',
    or 'wrong_run' (the request's run id is not this run's).
    """

    TYPE = "kust.WorkReply/1"
    TOPIC = None

    status: Literal["task", "none_yet", "run_over", "wrong_run"] = spec(doc="what the reply says")
    task: Optional[Task] = spec(None, doc="the task when status is 'task'")
    retry_after_s: float = spec(0.0, ge=0.0, doc="when to ask again, s")

    def _check(self):
        if (self.status == "task") != (self.task is not None):
            raise MessageError(self.TYPE, "task", f"expected a task exactly when status is 'task', got status {self.status!r} and task {'set' if self.task is not None else 'None'}")


@register
@dataclass(frozen=True)
class TaskResult(Message):
    """The result of a task (idempotent by task id). Stage one (screener): data = {"candidates": [LaunchCandidate bodies], "n_problems": int}."""

    TYPE = "kust.TaskResult/1"
    TOPIC = "results/{worker_id}"

    task_id: str = spec(ident=True, doc="task id")
    kind: str = spec(doc="task kind")
    attempt: int = spec(ge=0, doc="attempt of the task this answers")
    worker_id: str = spec(ident=True, doc="node id of the worker")
    elapsed_s: float = spec(ge=0.0, doc="compute time, s")
    data: dict = spec(doc="the result")


@register
@dataclass(frozen=True)
class TaskFailure(Message):
    """A task that raised: the error comes back as a value."""

    TYPE = "kust.TaskFailure/1"
    TOPIC = "failures/{worker_id}"

    task_id: str = spec(ident=True, doc="task id")
    kind: str = spec(doc="task kind")
    attempt: int = spec(ge=0, doc="attempt of the task")
    worker_id: str = spec(ident=True, doc="node id of the worker")
    error: str = spec(doc="the exception, one line")
    traceback: str = spec("", doc="the formatted traceback")


@register
@dataclass(frozen=True)
class LaunchCandidate(Message):
    """A kept stage-one transfer: Earth at launch to an asteroid. Epochs MJD, v_inf km/s (J2000 ecliptic)."""

    TYPE = "kust.LaunchCandidate/1"
    TOPIC = "candidates/launch"

    body: str = spec(doc="asteroid name")
    launch_mjd: float = spec(doc="launch epoch, MJD")
    arrival_mjd: float = spec(doc="arrival epoch, MJD")
    vinf_kms: tuple[float, ...] = spec(length=3, doc="launch hyperbolic excess velocity, km/s")
    vinf_norm_kms: float = spec(ge=0.0, doc="|v_inf|, km/s")

    def _check(self):
        if not self.arrival_mjd > self.launch_mjd:
            raise MessageError(self.TYPE, "arrival_mjd", f"expected an epoch after launch_mjd {self.launch_mjd!r}, got {self.arrival_mjd!r}")


@register
@dataclass(frozen=True)
class Branch(Message):
    """A node of the bush: an impulsive tour prefix after ``stage`` stages."""

    TYPE = "kust.Branch/1"
    TOPIC = "branches/{stage}"

    stage: int = spec(ge=0, doc="stage number")
    bodies: tuple[str, ...] = spec(doc="asteroids visited, in order")
    epochs_mjd: tuple[float, ...] = spec(doc="launch epoch then one epoch per body, MJD")
    launch_vinf_kms: tuple[float, ...] = spec(length=3, doc="launch v_inf, km/s")
    dv_kms: tuple[float, ...] = spec(ge=0.0, doc="delta-v per event, km/s")
    total_dv_kms: float = spec(ge=0.0, doc="total delta-v, km/s")
    mass_kg: float = spec(ge=0.0, doc="mass after the last event, kg")
    parent: str = spec(doc="id of the parent branch, or empty for a root")


@register
@dataclass(frozen=True)
class StageSummary(Message):
    """What a stage did and kept. ``digest``: sha256 of the kept set (kust.tour.screening.stage1_digest for a
    stage-one-only run, kust.tour.prune.kept_digest for the stages of a bush run). A bush stage publishes
    one summary per kind (an expansion and its final stage share the stage number)."""

    TYPE = "kust.StageSummary/1"
    TOPIC = "stages/{stage}"

    stage: int = spec(ge=0, doc="stage number")
    n_tasks: int = spec(ge=0, doc="distinct tasks of the stage")
    n_results: int = spec(ge=0, doc="accepted results")
    n_failures: int = spec(ge=0, doc="failure messages")
    n_reissued: int = spec(ge=0, doc="re-issued tasks")
    n_kept: int = spec(ge=0, doc="entries kept after pruning")
    digest: str = spec(doc="sha256 hex digest of the kept set")
    best: tuple[dict, ...] = spec((), doc="the best kept entries, small maps")
    kind: str = spec("", doc="stage kind of a bush run: 'screen', 'expand', 'finish' or 'shoot' ('' for a stage-one-only run)")
    detail: dict = spec({}, json_only=True, doc="the stage's full summary (kust.tour.stages.StageSummary, or the shooting merge)")


@register
@dataclass(frozen=True)
class ShootingStep(Message):
    """One Newton or continuation step of a shooting task. Residual fields may be NaN/inf on divergence."""

    TYPE = "kust.ShootingStep/1"
    TOPIC = "shooting/{task_id}/steps"

    task_id: str = spec(ident=True, doc="shooting task id")
    phase: str = spec(doc="e.g. 'newton', 'continuation'")
    parameter: float = spec(finite=False, doc="continuation parameter")
    iteration: int = spec(ge=0, doc="iteration number")
    residual_norm: float = spec(ge=0.0, finite=False, doc="2-norm of the residual")
    residual_max: float = spec(ge=0.0, finite=False, doc="max-norm of the residual")
    step_length: float = spec(finite=False, doc="step length (damping factor or parameter step)")
    unknowns: tuple[float, ...] = spec(finite=False, doc="the unknowns after the step")


@register
@dataclass(frozen=True)
class ShootingResult(Message):
    """The outcome of a shooting task (status/message as scipy's OptimizeResult)."""

    TYPE = "kust.ShootingResult/1"
    TOPIC = "shooting/{task_id}/result"

    task_id: str = spec(ident=True, doc="shooting task id")
    status: int = spec(doc="status code (0 = converged)")
    message: str = spec(doc="what happened")
    converged: bool = spec(doc="converged or not")
    iterations: int = spec(ge=0, doc="iterations done")
    data: dict = spec(doc="the solution")


@register
@dataclass(frozen=True)
class NodeStatus(Message):
    """A node's state (heartbeat)."""

    TYPE = "kust.NodeStatus/1"
    TOPIC = "status/{node_id}"

    node_id: str = spec(ident=True, doc="node id")
    role: str = spec(doc="role")
    state: Literal["starting", "idle", "busy", "stopping", "stopped"] = spec(doc="state")
    current_task: str = spec("", doc="task id being worked on, or empty")
    tasks_done: int = spec(0, ge=0, doc="tasks completed")
    uptime_s: float = spec(0.0, ge=0.0, doc="time since start, s")


@register
@dataclass(frozen=True)
class Rejected(Message):
    """A node telling that it rejected a payload it received (the first 256 bytes of it)."""

    TYPE = "kust.Rejected/1"
    TOPIC = "rejected/{node_id}"

    node_id: str = spec(ident=True, doc="node that rejected")
    key: str = spec(doc="key the payload arrived on")
    error: str = spec(doc="why (the MessageError text)")
    payload_size: int = spec(ge=0, doc="size of the payload, bytes")
    payload_head: bytes = spec(b"", max_length=256, doc="first 256 bytes of the payload")
    count: int = spec(1, ge=1, doc="payloads this message stands for (the same sender and key within one summary interval)")
    sender: str = spec("", doc="the sender the payload claimed in its header ('' when unreadable)")


@register
@dataclass(frozen=True)
class RunFinished(Message):
    """The last message of a run."""

    TYPE = "kust.RunFinished/1"
    TOPIC = "finished"

    status: str = spec(doc="e.g. 'ok', 'failed', 'stopped'")
    summary: dict = spec(doc="short summary")
    outputs: dict = spec(doc="name -> path of the outputs")


@register
@dataclass(frozen=True)
class LivelinessChange(Message):
    """A liveliness token appearing or disappearing (written by the recorder; not published on zenoh).

    The recorder records liveliness changes of kust/<run>/alive/** on the channel kust/<run>/alive; the
    header's sender is the recorder, its seq the recorder's own counter.
    """

    TYPE = "kust.LivelinessChange/1"
    TOPIC = "alive"

    token: str = spec(doc="the token's key, kust/<run>/alive/<role>/<node_id>")
    alive: bool = spec(doc="True when the token appeared, False when it went away")
    role: str = spec("", doc="role part of the token key")
    node_id: str = spec("", doc="node id part of the token key")


ALL_TYPES = (RunConfig, WorkRequest, WorkReply, Task, TaskResult, TaskFailure, LaunchCandidate, Branch,
             StageSummary, ShootingStep, ShootingResult, NodeStatus, Rejected, RunFinished, LivelinessChange)
