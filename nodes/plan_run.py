"""The coordinator's side of a bush or shooting run: kust.pipeline.RunPlan on the work queue.

Each step of the plan (stage one's screening, an expansion, a final stage, the shooting stage) opens as
tasks in the coordinator's WorkQueue for the role that computes it (screener, expander, shooter). A
result is accepted only after :meth:`kust.pipeline.RunPlan.check` (its content against its task) and the
queue (the current attempt of a live holder); when every task of the step is done the plan closes it: the
StageSummary is published (the step's kept-set digest and its full summary) and the next step opens. At the
end the best complete tours go to ``<out>/tours/``, the per-stage summary to ``<out>/bush.json`` and the
best validated low-thrust solution to ``<out>/solution/``, and RunFinished names them.
"""

from __future__ import annotations

import os
import time

import messages as M
from kust.errors import InputError
from kust.pipeline import SHOOT, RunPlan
from kust.tour.config import BushConfig
from kust.tour.stages import EXPAND, FINISH, SCREEN

from .workqueue import TaskSpec

ROLE_OF_KIND = {SCREEN: "screener", EXPAND: "expander", FINISH: "expander", SHOOT: "shooter"}


class PlanRun:
    def __init__(self, co, opts: dict):
        self.co = co
        self.log = co.log
        bush_opts = opts.get("bush")
        shoot = opts.get("shoot")
        if bush_opts is not None and not isinstance(bush_opts, dict):
            raise InputError(f"coordinator option bush: expected a table, got {type(bush_opts).__name__}")
        if shoot is not None and not isinstance(shoot, dict):
            raise InputError(f"coordinator option shoot: expected a table, got {type(shoot).__name__}")
        self.bush_cfg = None
        if bush_opts is not None:
            self.bush_cfg = BushConfig.from_dict({**bush_opts, "stage1": opts.get("stage1", {})}, "coordinator option bush")
        settings = {k: v for k, v in (shoot or {}).items() if k != "tours"} if shoot is not None else None
        tours = list((shoot or {}).get("tours", [])) if self.bush_cfg is None else None
        if self.bush_cfg is None and not tours:
            raise InputError("coordinator option shoot.tours: expected at least one tour")
        self.plan = RunPlan(self.bush_cfg, settings, tours)
        self.values: dict = {}
        self.n_failures_seen = 0
        self.n_reissued_seen = 0
        self.t_step = time.monotonic()
        self.resumed = None  # {"recording", "run_id", "summaries"} of a resumed run
        self._outputs: dict = {}  # name -> path of what _write wrote last
        if opts.get("resume_from"):
            self._resume(str(opts["resume_from"]))
        if self.plan.step is not None:
            self._open()

    # ------------------------------------------------------------------ state
    @property
    def role(self) -> str:
        return ROLE_OF_KIND[self.plan.step.kind] if self.plan.step is not None else ""

    def resolved_config(self, cfg: dict) -> dict:
        """RunConfig.config of the run: everything verify needs to re-derive it."""
        out = {"node": cfg, "stage1": self.co.grid}
        if self.bush_cfg is not None:
            out["bush"] = self.bush_cfg.as_dict()
            cfg["options"]["bush"] = {k: v for k, v in out["bush"].items() if k != "stage1"}
        if self.plan.shoot is not None:
            shoot = dict(self.plan.shoot)
            if self.bush_cfg is None:
                shoot["tours"] = list(self.plan.shoot_tours)
            out["shoot"] = shoot
            cfg["options"]["shoot"] = shoot
        if getattr(self, "resumed", None):
            out["resumed_from"] = {"recording": self.resumed["recording"], "run_id": self.resumed["run_id"],
                                   "n_stages": len(self.resumed["summaries"]),
                                   "digests": [s["digest"] for s in self.resumed["summaries"]]}
        return out

    def _resume(self, path: str) -> None:
        """Close the steps the earlier run's recording completed (nodes.resume), before any task is issued."""
        from .resume import load_recording, recorded_steps, run_config

        try:
            rec = load_recording(path)
            old = run_config(rec)
        except ValueError as exc:
            raise InputError(f"coordinator option resume_from: {exc}") from None
        mine = self.resolved_config({"options": {}})
        for key in ("bush", "shoot"):
            if _strip(old.get(key)) != _strip(mine.get(key)):
                raise InputError(f"coordinator option resume_from: {path} was recorded with other {key} settings than this run's")
        summaries = recorded_steps(self.plan, rec)
        self.resumed = {"recording": os.path.abspath(path), "run_id": rec.run_id, "summaries": summaries}
        self.log.info("resumed from %s (run %s): %d stage(s) re-derived from the recording, next: %s", path, rec.run_id,
                      len(summaries), f"{self.plan.step.kind} stage {self.plan.step.stage}" if self.plan.step else "nothing")

    def begin(self) -> None:
        """After RunConfig: the summaries of the stages a resumed run re-derived, as the coordinator's own."""
        for s in (self.resumed or {}).get("summaries", ()):
            self._publish(s)

    def _publish(self, s: dict) -> None:
        co, q = self.co, self.co.queue
        co.node.send(M.StageSummary, stage=s["stage"], kind=s["kind"], n_tasks=s["n_tasks"], n_results=s["n_tasks"],
                     n_failures=co.n_failure_msgs - self.n_failures_seen, n_reissued=q.n_reissued - self.n_reissued_seen,
                     n_kept=s["n_kept"], digest=s["digest"], best=tuple(s["best"]), detail=_plain(s["detail"]))
        self.n_failures_seen, self.n_reissued_seen = co.n_failure_msgs, q.n_reissued

    def _open(self) -> None:
        step = self.plan.step
        for tid, params in step.tasks:
            self.co.queue.add(TaskSpec(tid, step.kind, step.stage, params))
        self.t_step = time.monotonic()
        self.log.info("stage %d %s: %d task(s) for the %ss", step.stage, step.kind, len(step.tasks), self.role)

    # ------------------------------------------------------------------ events
    def on_result(self, sample, msg) -> None:
        co, node = self.co, self.co.node
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        if msg.task_id not in co.queue:
            node.reject(key, payload, f"TaskResult: field 'task_id': unknown task {msg.task_id!r}")
            return
        if co.queue.state(msg.task_id) == "done":
            co.queue.complete(msg.task_id, msg.worker_id, msg.attempt)  # counted as a duplicate
            return
        try:
            problems, value = self.plan.check(msg.task_id, msg.data)
        except Exception as exc:  # whatever is wrong with it, it is an invalid result, not a crash
            problems, value = [f"{type(exc).__name__}: {exc}"], None
        if problems:
            why = "; ".join(problems[:3]) + (f" (and {len(problems) - 3} more)" if len(problems) > 3 else "")
            node.reject(key, payload, f"TaskResult: field 'data': {why}")
            co.queue.invalid(msg.task_id, msg.worker_id, msg.attempt, f"invalid result: {why}")
            return
        o = co.queue.complete(msg.task_id, msg.worker_id, msg.attempt)
        if o.status == "accepted":
            self.values[msg.task_id] = value
            node.tasks_done += 1
            self.log.debug("result %s from %s accepted", msg.task_id, msg.worker_id)
        elif o.status != "duplicate":
            node.reject(key, payload, f"TaskResult: field 'task_id': {o.detail}")

    # ------------------------------------------------------------------ stage ends
    def step_done(self) -> None:
        """Every task of the open step is done or given up: close it and open the next, or end the run."""
        co = self.co
        step = self.plan.step
        if step is None:  # a resumed run whose recording held every stage
            summary = self.run_summary()
            self._write(summary)
            co._finished("ok", summary, self._outputs)
            return
        if not co.queue.complete_ok:
            failed = co.queue.failed_tasks()
            self.log.error("stage %d %s failed: %d task(s) given up: %s", step.stage, step.kind, len(failed), failed[:10])
            summary = {"failed_tasks": failed, "errors": {t: co.queue.errors(t)[-3:] for t in failed[:20]},
                       "stage": step.stage, "kind": step.kind, **co.queue.summary()}
            co._finished("failed", summary, self.write_partial(summary))
            return
        values = {tid: self.values.pop(tid) for tid, _ in step.tasks}
        co.queue.release([tid for tid, _ in step.tasks])
        s = self.plan.complete(values, time.monotonic() - self.t_step)
        self._publish(s)
        self.log.info("stage %d %s done: %d kept, digest %s (%.1f s)", s["stage"], s["kind"], s["n_kept"], s["digest"][:16], s["wall_s"])
        if self.plan.step is not None:
            self._open()
            return
        summary = self.run_summary()
        self._write(summary)
        self.log.info("run done: %s", {k: summary.get(k) for k in ("best_tour_K", "K", "final_mass_kg")})
        co._finished("ok", summary, self._outputs)

    def run_summary(self) -> dict:
        co = self.co
        p = self.plan
        out = {"n_stages": len(p.summaries), "stages": [{k: s[k] for k in ("kind", "stage", "n_tasks", "n_kept", "digest", "wall_s")}
                                                         for s in p.summaries],
               "digest": p.summaries[-1]["digest"] if p.summaries else "", "elapsed_s": round(time.monotonic() - co.t_start, 3),
               **co.queue.summary()}
        if p.bush is not None:
            tours = p.tours
            out["n_tours"] = len(tours)
            out["best_tour_K"] = tours[0].K if tours else None
            out["best_tour_mass_kg"] = tours[0].final_mass_kg if tours else None
        m = p.shoot_merged
        if m is not None:
            out.update({"best": m["best"], "n_valid": m["n_valid"], "K": m.get("K"), "final_mass_kg": m.get("final_mass_kg"),
                        "tasks": m["tasks"], "shoot_digest": p.summaries[-1]["digest"]})
        return out

    # ------------------------------------------------------------------ outputs
    def write_partial(self, summary: dict) -> dict:
        """Write what the run completed so far (a stop or a failure); returns the outputs written."""
        self._write(summary, partial=True)
        return self._outputs

    def _write(self, summary: dict, partial: bool = False) -> None:
        """tours/, bush.json and solution/ of what the run has (on a failure, what it completed)."""
        out_dir = self.co.out_dir
        self._outputs = {}
        if not out_dir:
            return
        from kust.tour.grow_cli import bush_document, write_tours

        p = self.plan
        os.makedirs(out_dir, exist_ok=True)
        if p.bush is not None:
            path = os.path.join(out_dir, "bush.json")
            doc = bush_document(self.co.profile, self.bush_cfg, p.bush.summaries, p.tours, partial,
                                time.monotonic() - self.co.t_start, len(self.co.workers))
            _write_json(path, doc)
            self._outputs["bush"] = path
            if p.tours:
                self._outputs["tours"] = write_tours(os.path.join(out_dir, "tours"), p.tours)
        m = p.shoot_merged
        if m is not None and m["best"] is not None:
            from kust.solution import write_solution

            data = p.shoot_results[m["best"]]
            path = os.path.join(out_dir, "solution")
            write_solution(path, data["rows"], data["summary"])
            self._outputs["solution"] = path
            if data.get("stage_profiles"):
                from kust.indirect.cli import write_stage_profiles

                write_stage_profiles(os.path.join(path, "stages.json"), data["stage_profiles"])


def _write_json(path: str, doc: dict) -> None:
    import json

    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")
    os.replace(tmp, path)


def _strip(section):
    """A config section as compared between runs (plain JSON values; the tours of a bush run are derived)."""
    import json

    return None if section is None else json.loads(json.dumps(section))


def _plain(value):
    """JSON values only (tuples as lists, non-finite floats as None) for a json_only message field."""
    import math

    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value
