"""The coordinator: owns a run's config and work queue, hands out tasks on request, merges results.

Options (the ``[coordinator]`` table of a profile, or ``--set key=value``):

- ``profile`` (str): the profile name recorded in RunConfig;
- ``stage1`` (table): the stage-one grid (kust.tour.screening.GRID_DEFAULTS);
- ``bush`` (table): run the whole bush (``expand``, ``capacity``, ``prune``, ``finish`` tables of
  kust.tour.config; the grid is ``stage1``) stage by stage: screeners for stage one, expanders for the
  later stages and the final stage; the best complete tours go to ``<out_dir>/tours/``, the per-stage
  summary to ``<out_dir>/bush.json`` (nodes.plan_run);
- ``shoot`` (table): convert tours to low thrust on shooter nodes: after the bush its ``top`` best tours,
  without a bush the ``tours`` given (kust.tour/1 documents); ``s_final``, ``s_fuel``, ``max_drops``
  (kust.indirect.stage); the best validated solution goes to ``<out_dir>/solution/``;
- ``out_dir`` (str): where stage1.json (or solution/) is written (nothing is written when empty);
- ``require_recorder`` (bool, default false): hand out no work until a recorder's liveliness token is
  seen (then everything from RunConfig on is recorded); ``recorder_timeout_s`` (default 60); with it,
  while the run is on and no recorder is live (it died; the launcher starts another), no new task is
  handed out for up to ``recorder_timeout_s``, so little goes unrecorded; then the run goes on without;
- ``lease_s`` (default 60), ``max_failures`` (default 3), ``max_reissues`` (default 5),
  ``retry_after_s`` (the none_yet back-off told to workers, default 0.2);
- ``linger_s`` (default 5): after RunFinished keep answering ``run_over`` until every worker token
  is gone or this many seconds passed;
- ``stall_s`` (default 120): fail the run when tasks remain and no live worker was seen for this long;
  ``max_held`` (default 2: a task and a prefetched one) tasks at once per worker; ``max_strikes``
  (default 5) lost tasks after which a worker gets no more work (nodes.workqueue).

The node only moves data: the queue is nodes.workqueue.WorkQueue (pure); the tasks, the checks, the merges
and the digests come from kust.tour.screening (a stage-one-only run) or the run's state machine
kust.pipeline.RunPlan (a bush run, a shooting run), which ``kust replay --verify`` drives too.
"""

from __future__ import annotations

import threading
import time

import messages as M
import zenoh
from kust.errors import InputError
from kust.tour import screening

from .plan_run import PlanRun
from .runtime import Node, NodeConfig, versions
from .workqueue import TaskSpec, WorkQueue

STAGE = 1


def _float_opt(opts, name, default, positive=True):
    v = opts.get(name, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (positive and not v > 0):
        raise InputError(f"coordinator option {name}: expected a positive number, got {v!r}")
    return float(v)


class Coordinator:
    """The coordinator's state and event handlers (one thread: the node's receive loop)."""

    def __init__(self, node: Node):
        self.node = node
        self.log = node.log
        opts = node.cfg.options
        self.profile = str(opts.get("profile", ""))
        self.grid = screening.resolve_grid(opts.get("stage1", {}))
        self.out_dir = str(opts.get("out_dir", "") or "")
        self.require_recorder = bool(opts.get("require_recorder", False))
        self.recorder_timeout_s = _float_opt(opts, "recorder_timeout_s", 60.0)
        self.retry_after_s = _float_opt(opts, "retry_after_s", 0.2)
        self.linger_s = _float_opt(opts, "linger_s", 5.0)
        self.queue = WorkQueue(
            lease_s=_float_opt(opts, "lease_s", 60.0),
            max_failures=int(opts.get("max_failures", 3)),
            max_reissues=int(opts.get("max_reissues", 5)),
            require_live=True, max_held=int(opts.get("max_held", 2)), max_strikes=int(opts.get("max_strikes", 5)),
        )
        self.stall_s = _float_opt(opts, "stall_s", 120.0)
        self.plan = None
        self.kind, self.stage_no = screening.TASK_KIND, STAGE
        if opts.get("bush") is not None or opts.get("shoot") is not None:
            self.plan = PlanRun(self, opts)
        else:
            self.tasks = screening.make_tasks(self.grid)
            for t in self.tasks:
                self.queue.add(TaskSpec(t.task_id, self.kind, self.stage_no, t.params))
        self.results: dict[str, dict] = {}
        self.valid: dict[str, bool] = {}
        self._check_header = M.Header(run_id=node.cfg.run_id, seq=0, sender=node.cfg.node_id, send_time_ns=0)
        self.assigned_msg: dict[str, str] = {}  # task id -> id of the Task message of the current attempt
        self.workers: set[str] = set()
        self.worker_roles: dict[str, str] = {}  # node id -> role, from its liveliness token
        self._role_seen_at = None  # last time a live worker of the open stage's role was known
        self.recorders: set[str] = set()
        self.phase = "waiting_recorder" if self.require_recorder else "starting"
        self.n_failure_msgs = 0
        self.finished_status = ""
        self.finished_at = 0.0
        self.t_start = time.monotonic()
        self.t_recorder_wait = time.monotonic()
        self.t_recorder_lost = None  # when the last live recorder went away while the run was on
        if self.plan is not None:
            return
        size = screening.grid_size(self.grid)
        self.log.info("stage 1: %d tasks, %d bodies x %d launch epochs x %d tofs = %d Lambert problems",
                      len(self.tasks), size["n_bodies"], size["n_launch"], size["n_tof"], size["n_problems"])

    # ------------------------------------------------------------------ start
    @property
    def role(self) -> str:
        """The worker role the open stage needs ('' when none is open)."""
        if self.plan is None:
            return "screener"
        return self.plan.role

    def resolved_config(self) -> dict:
        cfg = self.node.cfg.as_dict()
        cfg["options"] = {**cfg["options"], "stage1": self.grid}
        if self.plan is not None:
            return self.plan.resolved_config(cfg)
        return {"node": cfg, "stage1": self.grid, "n_tasks": len(self.tasks)}

    def begin(self) -> None:
        """Publish RunConfig and open the queue."""
        key = self.node.key(M.RunConfig)
        if self.require_recorder and not self.node.wait_matching(key, timeout=10.0):
            self.log.warning("no subscriber matched %s; publishing anyway", key)
        self.node.send(M.RunConfig, profile=self.profile, config=self.resolved_config(), versions=versions())
        if self.plan is not None:
            self.plan.begin()
        self.phase = "running"
        self.log.info("run %s open: %d tasks", self.node.cfg.run_id, len(self.queue))

    # ------------------------------------------------------------------ events
    def on_query(self, query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            reply = self._answer(str(query.key_expr), payload)
            if reply is not None:
                query.reply(query.key_expr, M.encode(reply))
        except Exception as exc:  # a broken query must not take the coordinator down
            self.log.error("query on %s: %s", query.key_expr, exc)
        finally:
            query.drop()

    def _answer(self, key: str, payload: bytes):
        node = self.node
        try:
            req = M.decode(payload, M.WorkRequest)
        except M.MessageError as exc:
            node.reject(key, payload, str(exc))
            return None
        if req.header.run_id != node.cfg.run_id:
            self.log.warning("work request from %s for run %r answered wrong_run", req.worker_id, req.header.run_id)
            return node.make_query(M.WorkReply, req.id, status="wrong_run")
        role_in_key = key.rsplit("/", 1)[-1]
        if req.role != role_in_key or req.header.sender != req.worker_id:
            node.reject(key, payload, f"WorkRequest: role {req.role!r} / worker {req.worker_id!r} do not match key role {role_in_key!r} / sender {req.header.sender!r}")
            return None
        if self.phase in ("finished",):
            return node.make_query(M.WorkReply, req.id, status="run_over")
        if self.phase != "running" or req.role != self.role or self._holding_for_recorder():
            return node.make_query(M.WorkReply, req.id, status="none_yet", retry_after_s=self.retry_after_s)
        a = self.queue.assign(req.worker_id, time.monotonic())
        if a is None:
            return node.make_query(M.WorkReply, req.id, status="none_yet", retry_after_s=self.retry_after_s)
        task = node.make(M.Task, req.id, task_id=a.task_id, kind=a.kind, stage=a.stage, attempt=a.attempt,
                         worker_id=a.worker_id, lease_s=a.lease_s, params=a.params)
        node.publish(task)  # the assignment is on record before the worker has it
        self.assigned_msg[a.task_id] = task.id
        if a.attempt > 1:
            self.log.info("re-issued %s (attempt %d) to %s", a.task_id, a.attempt, a.worker_id)
        return node.make_query(M.WorkReply, req.id, status="task", task=task)

    def _holding_for_recorder(self) -> bool:
        """True while new work waits for a recorder: one was required, the last one went away while the
        run was on, and less than ``recorder_timeout_s`` has passed since."""
        if not self.require_recorder or self.recorders or self.t_recorder_lost is None:
            return False
        if time.monotonic() - self.t_recorder_lost < self.recorder_timeout_s:
            return True
        self.log.warning("no recorder for %.0f s: handing out work again, unrecorded", self.recorder_timeout_s)
        self.t_recorder_lost = None
        return False

    def on_result(self, sample) -> None:
        msg = self.node.decode_sample(sample, M.TaskResult)
        if msg is None:
            return
        if self.plan is not None:
            return self.plan.on_result(sample, msg)
        try:
            cands, n_problems = self._check_result(msg)
        except Exception as exc:  # whatever is wrong with it, it is an invalid result, not a crash
            self.node.reject(str(sample.key_expr), sample.payload.to_bytes(), f"TaskResult: field 'data': {exc}")
            self.queue.invalid(msg.task_id, msg.worker_id, msg.attempt, f"invalid result: {exc}")
            return
        o = self.queue.complete(msg.task_id, msg.worker_id, msg.attempt)
        if o.status == "accepted":
            self.results[msg.task_id] = {"candidates": cands, "n_problems": n_problems}
            self.node.tasks_done += 1
            self.log.debug("result %s from %s: %d candidates", msg.task_id, msg.worker_id, len(cands))
        elif o.status == "duplicate":
            self.log.info("duplicate result for %s from %s ignored (%s)", msg.task_id, msg.worker_id, o.detail)
        else:
            why = o.detail or f"unknown task {msg.task_id!r}"
            self.node.reject(str(sample.key_expr), sample.payload.to_bytes(), f"TaskResult: field 'task_id': {why}")

    def _check_result(self, msg):
        """The candidates and problem count of a screening result, each candidate checked as the
        LaunchCandidate it will be published as, and for a body of the task. Raises on anything else."""
        data = msg.data
        n_problems = data["n_problems"]
        if isinstance(n_problems, bool) or not isinstance(n_problems, int) or n_problems < 0:
            raise ValueError(f"n_problems: expected an integer >= 0, got {n_problems!r}")
        spec = self.queue.spec(msg.task_id) if msg.task_id in self.queue else None
        allowed = set(spec.params.get("bodies", ())) if spec is not None else set()
        cands = []
        for c in data["candidates"]:
            t = screening.Transfer.from_dict(c)
            if t.body not in allowed:
                raise ValueError(f"candidate body {t.body!r} is not a body of task {msg.task_id}")
            M.LaunchCandidate(header=self._check_header, **t.as_dict())  # validates ranges, finiteness, arrival > launch
            cands.append(t)
        if spec is not None:  # on the task's grid, and a sample of its pairs re-solved here
            problems = screening.check_result(spec.params, cands)
            if problems:
                raise ValueError("; ".join(problems[:3]) + (f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""))
        return cands, n_problems

    def on_failure(self, sample) -> None:
        msg = self.node.decode_sample(sample, M.TaskFailure)
        if msg is None:
            return
        self.n_failure_msgs += 1
        o = self.queue.fail(msg.task_id, msg.worker_id, msg.attempt, msg.error)
        self.log.warning("task %s attempt %d failed on %s: %s -> %s", msg.task_id, msg.attempt, msg.worker_id, msg.error, o.status)

    def on_status(self, sample) -> None:
        """A heartbeat renews the lease of the task its worker says it computes, and only that one: an
        assignment whose reply never reached the worker (its query timed out), or one held by an earlier
        incarnation of a worker with the same id, is not renewed and expires."""
        msg = self.node.decode_sample(sample, M.NodeStatus)
        if msg is not None and msg.state == "busy" and msg.current_task:
            self.queue.renew(msg.current_task, msg.node_id, time.monotonic())

    def on_alive(self, sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) != 5:
            return
        role, node_id = parts[3], parts[4]
        alive = sample.kind == zenoh.SampleKind.PUT
        group = self.recorders if role == "recorder" else self.workers if role != "coordinator" else None
        if group is None:
            return
        if alive:
            group.add(node_id)
            if group is self.workers:
                self.worker_roles[node_id] = role
                self.queue.worker_alive(node_id, time.monotonic())
            elif self.t_recorder_lost is not None:
                self.log.info("recorder %s is back after %.1f s: handing out work again", node_id, time.monotonic() - self.t_recorder_lost)
                self.t_recorder_lost = None
            self.log.info("%s %s is alive", role, node_id)
        else:
            group.discard(node_id)
            if group is self.recorders and not group and self.require_recorder and self.phase == "running":
                self.t_recorder_lost = time.monotonic()
                self.log.warning("no recorder is live: no new work until one is back (at most %.0f s)", self.recorder_timeout_s)
            outs = self.queue.worker_lost(node_id)
            self.log.info("%s %s is gone%s", role, node_id,
                          f"; re-queued {[o.task_id for o in outs]}" if outs else "")

    def stalled(self, now: float) -> bool:
        """Tasks remain and no live worker of the role the open stage needs (and not barred) was known for
        ``stall_s``: a live expander does not keep a shooting stage alive."""
        if self.plan is None:
            return self.queue.stalled(now, self.stall_s)
        if self.queue.finished:
            self._role_seen_at = now
            return False
        if any(self.worker_roles.get(w) == self.role and not self.queue.barred(w) for w in self.workers):
            self._role_seen_at = now
            return False
        if self._role_seen_at is None:
            self._role_seen_at = now
        return now - self._role_seen_at > self.stall_s

    def expire(self) -> None:
        for o in self.queue.expire(time.monotonic()):
            self.log.warning("lease of %s (attempt %d) expired -> %s", o.task_id, o.attempt, o.status)

    # ------------------------------------------------------------------ the end
    def finish(self) -> None:
        node = self.node
        s = self.queue.summary()
        outputs = {}
        if self.plan is not None:
            return self.plan.step_done()
        if self.queue.complete_ok:
            kept = screening.merge_stage1(self.results[t.task_id]["candidates"] for t in self.tasks)
            n_problems = sum(self.results[t.task_id]["n_problems"] for t in self.tasks)
            digest = screening.stage1_digest(kept)
            for t in kept:
                node.send(M.LaunchCandidate, **t.as_dict())
            best = [t.as_dict() for t in screening.best_transfers(kept)]
            node.send(M.StageSummary, stage=STAGE, n_tasks=len(self.tasks), n_results=len(self.results),
                      n_failures=self.n_failure_msgs, n_reissued=self.queue.n_reissued, n_kept=len(kept),
                      digest=digest, best=tuple(best))
            if self.out_dir:
                import os

                os.makedirs(self.out_dir, exist_ok=True)
                path = os.path.join(self.out_dir, "stage1.json")
                screening.write_stage1(path, kept, self.grid, n_problems)
                outputs["stage1"] = path
            status = "ok"
            summary = {"n_tasks": len(self.tasks), "n_problems": n_problems, "n_kept": len(kept),
                       "n_bodies_reached": len({t.body for t in kept}), "digest": digest,
                       "elapsed_s": round(time.monotonic() - self.t_start, 3), **s}
            self.log.info("stage 1 done: %d problems, %d kept (%d bodies), digest %s", n_problems, len(kept),
                          summary["n_bodies_reached"], digest[:16])
        else:
            status = "failed"
            failed = self.queue.failed_tasks()
            summary = {"failed_tasks": failed, "errors": {t: self.queue.errors(t)[-3:] for t in failed[:20]}, **s}
            self.log.error("stage 1 failed: %d task(s) given up: %s", len(failed), failed[:10])
        self._finished(status, summary, outputs)

    def _finished(self, status: str, summary: dict, outputs: dict) -> None:
        self.node.send(M.RunFinished, status=status, summary=summary, outputs=outputs)
        self.finished_status = status
        self.phase = "finished"
        self.finished_at = time.monotonic()

    def stopped(self) -> None:
        """The node is stopping (SIGINT/SIGTERM): a run not finished says so; a bush run first writes
        what it completed (the closed stages' bush.json and the best complete tours so far)."""
        if self.phase != "finished":
            summary = {**self.queue.summary(), "phase": self.phase}
            outputs = {}
            if self.plan is not None:
                try:
                    summary.update(self.plan.run_summary())
                    outputs = self.plan.write_partial(summary)
                except Exception:  # writing what is complete must not keep the node from stopping
                    self.log.exception("could not write the completed stages")
            self._finished("stopped", summary, outputs)


def run(cfg: NodeConfig, stop: threading.Event) -> int:
    """The coordinator role: ``kust node coordinator --run ID --listen tcp/127.0.0.1:PORT``."""
    with Node(cfg, stop) as node:
        co = Coordinator(node)
        node.subscribe(node.run_key("results/*"), "result")
        node.subscribe(node.run_key("failures/*"), "failure")
        node.subscribe(node.run_key("status/*"), "status")
        node.subscribe_liveliness(M.alive_pattern(cfg.run_id), "alive")
        node.queryable(node.run_key("work/*"), "query")
        node.declare_alive()
        node.set_state("idle")
        node.start_heartbeats()
        handlers = {"query": co.on_query, "result": co.on_result, "failure": co.on_failure,
                    "status": co.on_status, "alive": co.on_alive}
        if co.phase == "starting":
            co.begin()
        while not stop.is_set():
            now = time.monotonic()
            if co.phase == "waiting_recorder":
                if co.recorders:
                    co.begin()
                elif now - co.t_recorder_wait > co.recorder_timeout_s:
                    co.log.error("no recorder appeared within %.0f s", co.recorder_timeout_s)
                    co._finished("failed", {"error": "no recorder"}, {})
            if co.phase == "running":
                co.expire()
                if co.queue.finished:
                    co.finish()
                elif co.stalled(now):
                    why = (f"stalled: {co.queue.n_pending + co.queue.n_assigned} task(s) left and no live {co.role} that may get work "
                           f"for {co.stall_s:g} s (barred after losing tasks: {sorted(w for w in co.queue.strikes if co.queue.barred(w)) or 'none'})")
                    co.log.error("%s", why)
                    co._finished("failed", {"error": why, **co.queue.summary()}, {})
            if co.phase == "finished" and (not co.workers or now - co.finished_at > co.linger_s):
                break
            nxt = co.queue.next_expiry() if co.phase == "running" else None
            timeout = 0.25 if nxt is None else min(0.25, max(0.0, nxt - now))
            item = node.inbox.get(timeout)
            while item is not None:
                tag, obj = item
                try:
                    handlers[tag](obj)
                except Exception:  # a bug or a hostile message must not take the run down
                    co.log.exception("%s handler failed; the event is dropped", tag)
                item = node.inbox.get(0) if len(node.inbox) else None
        co.stopped()
        node.set_state("stopping")
        return 0 if co.finished_status in ("ok", "stopped") else 1
