"""Resuming a bush or shooting run from its recording: the stages it closed are re-derived, not re-run.

:func:`recorded_steps` drives a fresh kust.pipeline.RunPlan (built from the recording's own RunConfig)
with the recorded results: for each step in order, every task needs a recorded TaskResult that answers
an attempt the recording shows was issued (a Task message to that worker) and that passes the plan's own
check; the first such result per task is taken, as the coordinator took it. Steps are closed while that
holds; the first step with a task lacking one is where the resumed run carries on. The coordinator of
the resumed run (nodes.plan_run) and ``kust replay --verify`` of its recording both call this, so both
re-derive the same kept sets and digests.
"""

from __future__ import annotations

import os
from collections import defaultdict

import messages as M


def load_recording(path: str):
    """The recording at ``path`` (a truncated file is read up to where it ends); ValueError naming it."""
    from .tools import load

    if not os.path.isfile(path):
        raise ValueError(f"{path}: no recording to resume from (expected the run.mcap of an earlier run)")
    return load(path)


def run_config(rec) -> dict:
    configs = rec.messages(M.RunConfig)
    if len(configs) != 1:
        raise ValueError(f"{rec.path}: expected one RunConfig message, got {len(configs)}")
    cfg = configs[0].config
    if cfg.get("bush") is None and cfg.get("shoot") is None:
        raise ValueError(f"{rec.path}: a stage-one-only run has nothing to resume (run it again)")
    return cfg


def recorded_steps(plan, rec) -> list:
    """Close every step of ``plan`` the recording completed (see the module docstring); returns their summaries."""
    issued = set()
    for t in rec.messages(M.Task):
        issued.add((t.task_id, t.worker_id, t.attempt))
    results = defaultdict(list)
    for r in rec.messages(M.TaskResult):
        if (r.task_id, r.worker_id, r.attempt) in issued:
            results[r.task_id].append(r)
    out = []
    while plan.step is not None:
        values = {}
        for tid, _ in plan.step.tasks:
            for r in results.get(tid, ()):
                try:
                    problems, value = plan.check(tid, r.data)
                except Exception:  # a result the plan cannot read is no result
                    continue
                if not problems:
                    values[tid] = value
                    break
            else:
                return out
        out.append(plan.complete(values))
    return out
