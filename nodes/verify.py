"""`kust replay --verify`: re-derive a run's decisions from its recording alone.

The coordinator's decisions — which tasks a run has, which results were accepted, every re-issue and its
cause, the kept set of stage one or the kept solution of a shooting run, the summaries and the final
RunFinished — are re-computed from the recorded messages with the same pure functions the coordinator used
(kust.tour.screening, kust.indirect.stage, nodes.workqueue's rules) and compared with what it published.
"""

from __future__ import annotations

import json
import math
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import msgpack

import messages as M

if TYPE_CHECKING:
    from .tools import Recording

STAGE1 = 1
"""Stage number of a stage-one-only run's single stage."""


@dataclass
class Verification:
    """What :func:`verify` found; ``differences`` empty means the file re-derives cleanly."""

    differences: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    facts: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.differences

    def differ(self, text: str) -> None:
        self.differences.append(text)

    def as_dict(self) -> dict:
        return {"ok": self.ok, "differences": self.differences, "notes": self.notes, "facts": _jsonable(self.facts)}


def _jsonable(value):
    """JSON-safe copy: non-finite floats become strings, bytes become their length and head."""
    if isinstance(value, float):
        return value if math.isfinite(value) else ("NaN" if math.isnan(value) else ("Infinity" if value > 0 else "-Infinity"))
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, bytes):
        return {"bytes": len(value), "head_hex": value[:32].hex()}
    return value


def _normal(value):
    """Plain-data form for comparisons (tuples as lists, as after a msgpack round trip)."""
    return msgpack.unpackb(msgpack.packb(value, use_bin_type=True), raw=False)


@dataclass
class History:
    """The work queue's history re-derived from the recorded Task, TaskResult, TaskFailure and liveliness
    messages (nodes.workqueue's rules): issues per task, the accepted result of each, duplicates, failures
    and the cause of every re-issue."""

    issues: dict
    accepted: dict
    duplicates: dict
    counted_failures: int
    failure_msgs: int
    reissue_causes: Counter
    reissued_tasks: dict
    n_withdrawals: int


def history(rec: Recording, v: Verification, end_index: int, data_ok, on_issue=None) -> History:
    """Walk the file in order (the recorder writes in arrival order). ``data_ok(TaskResult, issued Tasks)
    -> (ok, why)`` decides whether a first result is acceptable (else it counts as a failure);
    ``on_issue(Task, accepted)`` is called before each Task is taken in (a plan run closes its stages there)."""
    events = []
    for e in rec.entries:
        if e.msg is None:
            continue
        t = type(e.msg)
        if t in (M.Task, M.TaskResult, M.TaskFailure, M.LivelinessChange):
            events.append(e)
    issues = defaultdict(list)  # task id -> [Task]
    holder = {}  # task id -> (worker, attempt) of the current attempt, while assigned
    state = {}  # task id -> "assigned" | "pending" | "done" | "failed"
    accepted = {}  # task id -> TaskResult entry
    duplicates = defaultdict(list)
    counted_failures = 0
    failure_msgs = 0
    withdrawn = set()  # task ids whose current holder was lost (re-issue expected)
    reissue_causes = Counter()
    reissued_tasks = {}
    n_withdrawals = 0
    for e in _results_after_their_tasks(events):
        msg = e.msg
        if e.index > end_index:
            if isinstance(msg, (M.TaskResult, M.TaskFailure)):
                v.notes.append(f"{type(msg).__name__} for {msg.task_id} from {msg.worker_id} arrived after the stage closed (ignored)")
            elif isinstance(msg, M.Task):
                v.differ(f"task {msg.task_id}: issued (attempt {msg.attempt}) after the stage closed")
            continue
        if isinstance(msg, M.Task):
            if on_issue is not None:
                on_issue(msg, accepted)
            prev = issues[msg.task_id]
            want = len(prev) + 1
            if msg.attempt != want:
                v.differ(f"task {msg.task_id}: issue #{want} has attempt {msg.attempt} (expected {want})")
            if state.get(msg.task_id) == "done":
                v.differ(f"task {msg.task_id}: re-issued (attempt {msg.attempt}) after its result was accepted")
            if prev:
                if state.get(msg.task_id) == "pending" and msg.task_id not in withdrawn:
                    cause = "failure"
                elif msg.task_id in withdrawn:
                    cause = "worker lost"
                else:
                    cause = "lease expired"
                    n_withdrawals += 1
                reissue_causes[cause] += 1
                reissued_tasks.setdefault(msg.task_id, []).append({"attempt": msg.attempt, "worker_id": msg.worker_id,
                                                                    "cause": cause})
            withdrawn.discard(msg.task_id)
            prev.append(msg)
            holder[msg.task_id] = (msg.worker_id, msg.attempt)
            state[msg.task_id] = "assigned"
        elif isinstance(msg, M.TaskResult):
            tries = issues.get(msg.task_id)
            if not tries:
                v.differ(f"result for {msg.task_id} from {msg.worker_id}: no such task was issued")
                continue
            if not any(t.attempt == msg.attempt and t.worker_id == msg.worker_id for t in tries):
                # the work queue ignores it (WorkQueue.complete: 'unknown'); without authentication anyone can
                # send one in any worker's name, so it is hostile input, not a decision
                v.notes.append(f"result for {msg.task_id} attempt {msg.attempt} from {msg.worker_id}: that attempt was not issued "
                               "to that worker (ignored)")
                continue
            if msg.task_id in accepted:
                duplicates[msg.task_id].append(e)
                continue
            ok, why = data_ok(msg, tries)
            if not ok:
                v.notes.append(f"result for {msg.task_id} from {msg.worker_id} has invalid data ({why}): rejected, the task re-queued")
                if holder.get(msg.task_id) == (msg.worker_id, msg.attempt) and state.get(msg.task_id) == "assigned":
                    state[msg.task_id] = "pending"
                continue
            accepted[msg.task_id] = e
            state[msg.task_id] = "done"
            withdrawn.discard(msg.task_id)
        elif isinstance(msg, M.TaskFailure):
            failure_msgs += 1
            if state.get(msg.task_id) == "assigned" and holder.get(msg.task_id) == (msg.worker_id, msg.attempt):
                counted_failures += 1
                state[msg.task_id] = "pending"
        elif isinstance(msg, M.LivelinessChange) and not msg.alive and msg.role not in ("coordinator", "recorder"):
            for tid, (w, _a) in holder.items():
                if w == msg.node_id and state.get(tid) == "assigned":
                    state[tid] = "pending"
                    withdrawn.add(tid)
                    n_withdrawals += 1

    return History(issues, accepted, duplicates, counted_failures, failure_msgs, reissue_causes, reissued_tasks, n_withdrawals)


def _results_after_their_tasks(events: list) -> list:
    """The events with each TaskResult or TaskFailure recorded before the Task of its attempt (same task id,
    attempt and worker) moved to just after that Task. The coordinator publishes a Task before anyone can
    answer it, so it always sees the answer after; but an answer sent the instant the Task was seen (only
    a hostile sender is that fast: without authentication anyone sees the Task messages) can reach the
    recorder first (measured: 22 us before it)."""
    issued = {(e.msg.task_id, e.msg.attempt, e.msg.worker_id) for e in events if isinstance(e.msg, M.Task)}
    out, early, seen = [], defaultdict(list), set()
    for e in events:
        m = e.msg
        if isinstance(m, M.Task):
            k = (m.task_id, m.attempt, m.worker_id)
            seen.add(k)
            out.append(e)
            out.extend(early.pop(k, ()))
            continue
        if isinstance(m, (M.TaskResult, M.TaskFailure)):
            k = (m.task_id, m.attempt, m.worker_id)
            if k in issued and k not in seen:
                early[k].append(e)
                continue
        out.append(e)
    return out


def record_history_facts(v: Verification, h: History) -> None:
    v.facts["tasks_issued"] = len(h.issues)
    v.facts["task_messages"] = sum(len(x) for x in h.issues.values())
    v.facts["reissued"] = h.reissued_tasks
    v.facts["reissue_causes"] = dict(h.reissue_causes)
    v.facts["accepted_results"] = len(h.accepted)
    v.facts["duplicate_results"] = {k: len(x) for k, x in h.duplicates.items()}
    v.facts["failure_messages"] = h.failure_msgs
    v.facts["counted_failures"] = h.counted_failures


TIMINGS = ("wall_s", "integration_s")
"""Keys of a result's data that measure time (a shooting result's, at any depth): two honest computations of
a task differ there and nowhere else."""


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(x) for k, x in value.items() if k not in TIMINGS}
    if isinstance(value, list):
        return [_without_timings(x) for x in value]
    return value


def check_duplicates(v: Verification, h: History) -> None:
    for tid, dups in h.duplicates.items():
        first = h.accepted[tid].msg
        for d in dups:
            if _without_timings(_normal(d.msg.data)) != _without_timings(_normal(first.data)):
                v.differ(f"task {tid}: duplicate result from {d.msg.worker_id} (attempt {d.msg.attempt}) carries different data "
                         f"than the accepted one from {first.worker_id} (attempt {first.attempt})")


def verify(rec: Recording) -> Verification:
    """Re-derive from the recording alone what the coordinator decided, and compare with what it published.

    Checks: the file is complete; one RunConfig; the stage-one tasks are those of the recorded grid
    (kust.tour.screening.make_tasks) with the same params; attempts of a task are numbered 1, 2, ... and
    every re-issue has a cause in the file (a failure of the holder, the holder's liveliness token
    going away, else a lease expiry); every result answers an issued attempt; every task has exactly one
    accepted result (the first, as nodes.workqueue accepts it) and later duplicates carry the same data;
    the kept stage-one set recomputed with merge_stage1 equals the LaunchCandidate messages (same order,
    same values) and its stage1_digest, count, task/result/failure/re-issue numbers equal the
    StageSummary; its best entries are the lowest-|v_inf| of the kept set; RunFinished agrees.
    """
    from kust.tour import screening

    v = Verification()
    scan = rec.scan
    if scan.truncated:
        v.differ(f"file truncated ({scan.problem}): the run cannot be verified from an incomplete recording")
    undecodable = [e for e in rec.entries if e.error]
    for e in undecodable[:20]:
        v.differ(f"message #{e.index} on {e.topic} does not decode: {e.error}")
    if len(undecodable) > 20:
        v.differ(f"... and {len(undecodable) - 20} more undecodable messages")
    n_raw = sum(e.rejected for e in rec.entries)
    if n_raw:
        v.notes.append(f"{n_raw} payload(s) were rejected by the recorder (kept raw; they decide nothing)")

    configs = rec.of(M.RunConfig)
    if len(configs) != 1:
        v.differ(f"expected exactly one RunConfig message, got {len(configs)}")
        if not configs:
            return v
    cfg = configs[0].msg.config
    finished_entries = rec.of(M.RunFinished)
    if len(finished_entries) > 1:
        v.differ(f"expected one RunFinished message, got {len(finished_entries)}")
    if not finished_entries:
        v.differ("no RunFinished message: the run did not end in the recording")
    if cfg.get("bush") is not None or cfg.get("shoot") is not None:
        from .verify_plan import verify_plan

        verify_plan(rec, v, cfg, finished_entries)
        return v
    stage_no = STAGE1
    summary_entries = [e for e in rec.of(M.StageSummary) if e.msg.stage == stage_no]
    # what came after the coordinator closed the stage decided nothing (late duplicates, stale failures)
    if summary_entries:
        end_index = summary_entries[0].index
    elif finished_entries:
        end_index = finished_entries[0].index
    else:
        end_index = len(rec.entries)

    # the tasks the config implies
    grid = cfg.get("stage1")
    expected_tasks = None
    if grid is None:
        v.differ("RunConfig.config has no 'stage1' grid: the stage-one tasks cannot be re-derived")
    else:
        try:
            expected_tasks = screening.make_tasks(screening.resolve_grid(grid))
        except Exception as exc:
            v.differ(f"RunConfig.config.stage1 does not give a task list: {exc}")
        if expected_tasks is not None and "n_tasks" in cfg and cfg["n_tasks"] != len(expected_tasks):
            v.differ(f"RunConfig.config.n_tasks is {cfg['n_tasks']}, the grid gives {len(expected_tasks)} tasks")

    h = history(rec, v, end_index, lambda msg, tries: _result_data_ok(msg, screening, tries[0].params))
    issues, accepted, duplicates = h.issues, h.accepted, h.duplicates
    failure_msgs, n_withdrawals = h.failure_msgs, h.n_withdrawals
    issued_ids = list(issues)
    record_history_facts(v, h)

    stage1_tasks = [t for t in issued_ids if issues[t][0].stage == stage_no]
    if expected_tasks is not None:
        exp = {t.task_id: t.params for t in expected_tasks}
        missing = [t for t in exp if t not in issues]
        extra = [t for t in stage1_tasks if t not in exp]
        if missing:
            v.differ(f"{len(missing)} task(s) of the grid were never issued: {missing[:10]}")
        if extra:
            v.differ(f"{len(extra)} issued stage-one task(s) are not in the grid: {extra[:10]}")
        for tid, params in exp.items():
            for t in issues.get(tid, []):
                if _normal(t.params) != _normal(params):
                    v.differ(f"task {tid} attempt {t.attempt}: params differ from the grid's")
                    break
        order = [t.task_id for t in expected_tasks]
    else:
        order = stage1_tasks
    for tid in order:
        if tid in issues and tid not in accepted:
            v.differ(f"task {tid}: no accepted result (issued {len(issues[tid])} time(s))")
    check_duplicates(v, h)

    # the kept stage-one set
    lists = [accepted[tid].msg.data["candidates"] for tid in order if tid in accepted]
    kept = screening.merge_stage1(lists)
    digest = screening.stage1_digest(kept)
    kept_maps = [_normal(t.as_dict()) for t in kept]
    v.facts["kept"] = len(kept)
    v.facts["digest"] = digest
    recorded = [_normal(c.fields_map()) for c in rec.messages(M.LaunchCandidate)]
    if recorded != kept_maps:
        if len(recorded) != len(kept_maps):
            v.differ(f"LaunchCandidate messages: {len(recorded)} recorded, {len(kept_maps)} re-derived")
        rec_set = {json.dumps(c, sort_keys=True) for c in recorded}
        der_set = {json.dumps(c, sort_keys=True) for c in kept_maps}
        only_rec = sorted(rec_set - der_set)
        only_der = sorted(der_set - rec_set)
        if only_rec:
            v.differ(f"{len(only_rec)} recorded LaunchCandidate(s) are not in the re-derived kept set, e.g. {only_rec[0]}")
        if only_der:
            v.differ(f"{len(only_der)} re-derived kept transfer(s) were not published, e.g. {only_der[0]}")
        if not only_rec and not only_der:
            first = next(i for i, (a, b) in enumerate(zip(recorded, kept_maps)) if a != b)
            v.differ(f"LaunchCandidate messages are in a different order than the kept set (first at #{first})")

    summaries = [s for s in rec.messages(M.StageSummary) if s.stage == STAGE1]
    if len(summaries) != 1:
        v.differ(f"expected one StageSummary for stage {STAGE1}, got {len(summaries)}")
    for ss in summaries[:1]:
        derived = {"digest": digest, "n_kept": len(kept), "n_tasks": len(order), "n_results": len(accepted),
                   "n_failures": failure_msgs, "n_reissued": n_withdrawals}
        for name, want in derived.items():
            got = getattr(ss, name)
            if got != want:
                v.differ(f"StageSummary stage {STAGE1}: {name} is {got!r}, re-derived {want!r}")
        best = [_normal(dict(b)) for b in ss.best]
        kept_keys = {json.dumps(c, sort_keys=True) for c in kept_maps}
        strays = [b for b in best if json.dumps(b, sort_keys=True) not in kept_keys]
        if strays:
            v.differ(f"StageSummary.best holds {len(strays)} entr(ies) not in the kept set, e.g. {strays[0]}")
        if len(best) != min(screening.BEST_COUNT, len(kept)):
            v.differ(f"StageSummary.best holds {len(best)} entries, expected {min(screening.BEST_COUNT, len(kept))} (the lowest |v_inf|)")
        lowest = sorted(t.vinf_norm_kms for t in kept)[: len(best)]
        if not strays and sorted(b["vinf_norm_kms"] for b in best) != lowest:
            v.differ("StageSummary.best is not the lowest-|v_inf| part of the kept set")

    for e in finished_entries[:1]:
        fin = e.msg
        complete = expected_tasks is not None and all(t.task_id in accepted for t in expected_tasks)
        if fin.status == "ok" and not complete:
            v.differ("RunFinished says 'ok' but not every task has an accepted result")
        if complete and fin.status != "ok":
            v.differ(f"RunFinished says {fin.status!r} but every task has an accepted result")
        n_problems = sum(int(r.msg.data["n_problems"]) for r in accepted.values()) if complete else None
        for name, want in (("digest", digest), ("n_kept", len(kept)), ("n_problems", n_problems)):
            if fin.status == "ok" and name not in fin.summary:
                v.differ(f"RunFinished.summary has no {name!r} (re-derived {want!r})")
            elif name in fin.summary and want is not None and fin.summary[name] != want:
                v.differ(f"RunFinished.summary.{name} is {fin.summary[name]!r}, re-derived {want!r}")
    return v


def _result_data_ok(msg, screening, params) -> tuple:
    """A screening result as the coordinator accepts it: well formed, on its task's grid, and the same
    deterministic sample of pairs re-solved (kust.tour.screening.check_result)."""
    try:
        cands = msg.data["candidates"]
        int(msg.data["n_problems"])
        transfers = [screening.Transfer.from_dict(c) for c in cands]
        problems = screening.check_result(params, transfers)
    except Exception as exc:
        return False, f"{type(exc).__name__}: {exc}"
    if problems:
        return False, "; ".join(problems[:3])
    return True, ""


def format_verify(rec: Recording, v: Verification) -> str:
    out = [f"verify {rec.path} (run {rec.run_id or '?'}):"]
    f = v.facts
    if "tasks_issued" in f:
        out.append(f"  tasks issued: {f['tasks_issued']} ({f['task_messages']} Task messages); re-issued: "
                   f"{len(f['reissued'])} task(s) {dict(f['reissue_causes']) or ''}")
        for tid, items in sorted(f["reissued"].items()):
            out.append("    " + tid + ": " + ", ".join(f"attempt {i['attempt']} to {i['worker_id']} ({i['cause']})" for i in items))
        out.append(f"  results accepted: {f['accepted_results']}; duplicates: {sum(f['duplicate_results'].values())}; "
                   f"failure messages: {f['failure_messages']}")
    for st in f.get("stages", []):
        out.append(f"  stage {st['stage']} {st['kind']} re-derived: {st['n_kept']} kept, digest {st['digest'][:16]}")
    if "best" in f:
        out.append(f"  shooting re-derived: {f['kept']} validated solution(s), kept {f['best']}, digest {f['digest']}")
    elif "kept" in f:
        out.append(f"  kept stage-one set re-derived: {f['kept']} transfers, digest {f['digest']}")
    for n in v.notes:
        out.append(f"  note: {n}")
    if v.ok:
        out.append("OK: every decision re-derives from the file")
    else:
        out.append(f"DIFFERENCES ({len(v.differences)}):")
        for d in v.differences:
            out.append(f"  - {d}")
    return "\n".join(out)
