"""`kust replay --verify` of a bush or shooting run: the recording drives kust.pipeline.RunPlan again.

The run's RunConfig gives the plan (the bush's settings, the shooting settings and tours). Walking the file
in order with the work queue's rules (nodes.verify.history), every Task must be a task of the plan's open
step with the step's params; the first acceptable result of each task (RunPlan.check, the coordinator's
own check) is its value; a Task of a task the open step does not have closes the step (every task of it
must have been accepted) with RunPlan.complete, and the summary the plan derives must equal the
coordinator's StageSummary of that step (kind, stage, tasks, kept count, digest, best). At the end the
last step is closed the same way and RunFinished must agree (status, digest, best tour, best solution).
"""

from __future__ import annotations

import messages as M

from .verify import _normal, check_duplicates, history, record_history_facts


def verify_plan(rec, v, cfg: dict, finished_entries) -> None:
    from kust.pipeline import RunPlan
    from kust.tour.config import BushConfig

    try:
        bush = BushConfig.from_dict(cfg["bush"]) if cfg.get("bush") is not None else None
        shoot = cfg.get("shoot")
        settings = {k: x for k, x in shoot.items() if k != "tours"} if shoot is not None else None
        plan = RunPlan(bush, settings, (shoot or {}).get("tours") if bush is None else None)
    except Exception as exc:
        v.differ(f"RunConfig.config does not give a run plan: {exc}")
        return
    coordinator = rec.of(M.RunConfig)[0].msg.header.sender
    recorded = [e.msg for e in rec.of(M.StageSummary) if e.msg.header.sender == coordinator]
    end_index = finished_entries[0].index if finished_entries else len(rec.entries)
    values: dict = {}
    derived: list = []
    state = {"closed_ok": True}
    resumed = cfg.get("resumed_from")
    if resumed:  # the stages an earlier run's recording closed, re-derived the way the coordinator did
        from .resume import load_recording, recorded_steps

        try:
            derived += recorded_steps(plan, load_recording(resumed["recording"]))
        except Exception as exc:
            v.differ(f"RunConfig.config.resumed_from: the earlier recording cannot be re-derived: {exc}")
            return
        if [s["digest"] for s in derived] != list(resumed.get("digests", [])):
            v.differ(f"the stages re-derived from {resumed['recording']} do not give the digests the resumed run recorded")
        v.notes.append(f"resumed from {resumed['recording']} (run {resumed.get('run_id')}): {len(derived)} stage(s) re-derived from it")

    def close_step() -> bool:
        step = plan.step
        missing = [tid for tid, _ in step.tasks if tid not in values]
        if missing:
            return False
        s = plan.complete({tid: values[tid] for tid, _ in step.tasks})
        derived.append(s)
        return True

    def on_issue(msg, accepted) -> None:
        if plan.step is None:
            v.differ(f"task {msg.task_id}: issued after the run's last stage closed")
            return
        params = dict(plan.step.tasks)
        if msg.task_id not in params and msg.task_id not in accepted:
            if not close_step():
                v.differ(f"task {msg.task_id}: issued while {plan.step.kind} stage {plan.step.stage} still had tasks without a result")
                state["closed_ok"] = False
                return
            if plan.step is None or msg.task_id not in dict(plan.step.tasks):
                v.differ(f"task {msg.task_id}: not a task of the next stage the plan derives")
                return
            params = dict(plan.step.tasks)
        if msg.task_id in params and _normal(msg.params) != _normal(params[msg.task_id]):
            v.differ(f"task {msg.task_id} attempt {msg.attempt}: params differ from the plan's")

    def data_ok(msg, tries):
        if plan.step is None or msg.task_id not in dict(plan.step.tasks):
            return False, f"task {msg.task_id} is not a task of the open stage"
        try:
            problems, value = plan.check(msg.task_id, msg.data)
        except Exception as exc:
            return False, f"{type(exc).__name__}: {exc}"
        if problems:
            return False, "; ".join(problems[:3])
        values[msg.task_id] = value
        return True, ""

    h = history(rec, v, end_index, data_ok, on_issue)
    record_history_facts(v, h)
    check_duplicates(v, h)
    if plan.step is not None and state["closed_ok"]:
        close_step()
    stopped = bool(finished_entries) and finished_entries[0].msg.status in ("stopped", "failed")
    for tid, tries in h.issues.items():
        if tid not in h.accepted:
            (v.notes.append if stopped else v.differ)(f"task {tid}: no accepted result (issued {len(tries)} time(s))"
                                                      + (" when the run was stopped" if stopped else ""))

    v.facts["stages"] = [{k: s[k] for k in ("kind", "stage", "n_kept", "digest")} for s in derived]
    if len(recorded) < len(derived):
        v.differ(f"{len(derived)} stage(s) re-derived, the coordinator published {len(recorded)} StageSummary message(s)")
    for i, (s, r) in enumerate(zip(derived, recorded)):
        for name in ("kind", "stage", "n_tasks", "n_kept", "digest"):
            if getattr(r, name) != s[name]:
                v.differ(f"StageSummary #{i + 1} ({s['kind']} stage {s['stage']}): {name} is {getattr(r, name)!r}, re-derived {s[name]!r}")
        if _normal(list(r.best)) != _normal(s["best"]):
            v.differ(f"StageSummary #{i + 1} ({s['kind']} stage {s['stage']}): best entries differ from the re-derived ones")
    if len(recorded) > len(derived):
        v.differ(f"the coordinator published {len(recorded)} StageSummary messages, {len(derived)} stage(s) re-derive")

    for e in finished_entries[:1]:
        fin = e.msg
        if fin.status == "ok" and not plan.done:
            v.differ(f"RunFinished says 'ok' but the plan still has {plan.step.kind} stage {plan.step.stage} open")
        if plan.done and fin.status != "ok":
            v.differ(f"RunFinished says {fin.status!r} but every stage of the plan closed")
        if fin.status != "ok":
            continue
        want = {"digest": derived[-1]["digest"] if derived else "", "n_stages": len(derived)}
        if plan.bush is not None:
            tours = plan.tours
            want["best_tour_K"] = tours[0].K if tours else None
        m = plan.shoot_merged
        if m is not None:
            want.update({"best": m["best"], "K": m.get("K"), "final_mass_kg": m.get("final_mass_kg")})
        for name, x in want.items():
            if fin.summary.get(name) != x:
                v.differ(f"RunFinished.summary.{name} is {fin.summary.get(name)!r}, re-derived {x!r}")
        if m is not None:
            v.facts.update({"best": m["best"], "kept": m["n_valid"], "digest": derived[-1]["digest"]})
