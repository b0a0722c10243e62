"""`kust inspect FILE.mcap` and `kust replay FILE.mcap [--verify]`: reading back a run's recording.

All three read the file chunk by chunk without its index (nodes.recorder.scan_recording), so they work on
a file whose recorder was killed; they say when a file is truncated.

- inspect: channels, counts, time span, the run config, per-stage summaries, the best candidates, the
  nodes seen, rejected payloads; ``--task ID`` adds one task's history (issues, results, failures) and
  the residual history of a shooting task; ``--json`` prints the same as one JSON document.
- replay: re-publishes the recorded messages (and the raw rejected payloads, on their original keys)
  on a live session, in file order, at the recorded pace or ``--speed N`` (0: as fast as possible);
  ``--run NEW_ID`` rewrites the keys (payload bytes unchanged unless ``--rewrite-headers``). The
  recorder's own liveliness channel (kust/<run>/alive) is not re-published: it records token changes,
  not publications.
- replay --verify: re-derives the coordinator's decisions from the file alone (see :func:`verify`)
  and exits 1 on any difference.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Optional

import msgpack

import messages as M
from kust.errors import InputError

from .recorder import RAW_ENCODING, RecordingScan, scan_recording

STAGE1 = 1
STAGE_SHOOT = 1000


# ------------------------------------------------------------------------------------------------ loading
@dataclass
class Entry:
    """One recorded message: its channel, times, bytes and (when it decodes) the message."""

    index: int
    topic: str
    log_time: int
    publish_time: int
    data: bytes
    msg: Optional[M.Message] = None
    error: str = ""  # why a typed payload does not decode (a damaged or tampered file)
    rejected: bool = False  # a raw payload the recorder rejected (topic kust/<run>/rejected/raw/<key>)
    original_key: str = ""  # the key it was published on


@dataclass
class Recording:
    path: str
    scan: RecordingScan
    entries: list = field(default_factory=list)

    @property
    def run_id(self) -> str:
        meta = self.scan.metadata_named("kust.recording") or {}
        if meta.get("run_id"):
            return meta["run_id"]
        for e in self.entries:
            parts = e.original_key.split("/")
            if len(parts) > 2 and parts[0] == "kust":
                return parts[1]
        return ""

    def of(self, cls) -> list:
        return [e for e in self.entries if e.msg is not None and type(e.msg) is cls]

    def messages(self, cls) -> list:
        return [e.msg for e in self.of(cls)]


def load(path) -> Recording:
    """Read every message of a recording, decoding those on message channels."""
    path = str(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except IsADirectoryError:
        raise InputError(f"{path}: expected an MCAP file, got a directory") from None
    if head != b"\x89MCAP0\r\n":
        raise InputError(f"{path}: expected an MCAP file (magic \\x89MCAP0), got {head[:8]!r}")
    scan = RecordingScan(path)
    rec = Recording(path, scan)
    for i, (channel, msg) in enumerate(scan_recording(path, scan)):
        data = bytes(msg.data)
        entry = Entry(i, channel.topic, msg.log_time, msg.publish_time, data, original_key=channel.topic)
        if channel.message_encoding == RAW_ENCODING:
            entry.rejected = True
            entry.original_key = channel.metadata.get("original_key", channel.topic)
        else:
            schema = scan.schemas.get(channel.schema_id)
            cls = M.REGISTRY.get(schema.name) if schema is not None else None
            if cls is None or channel.message_encoding != "msgpack":
                entry.error = f"channel {channel.topic}: unknown schema or encoding"
            else:
                try:
                    entry.msg = M.decode(data, expected=cls)
                    if cls.TOPIC is not None:
                        M.check_key(channel.topic, entry.msg)
                except M.MessageError as exc:
                    entry.msg = None
                    entry.error = str(exc)
        rec.entries.append(entry)
    return rec


# ------------------------------------------------------------------------------------------------ inspect
def _utc(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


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


def _stage_of_tasks(rec: Recording) -> dict:
    return {t.task_id: t.stage for t in rec.messages(M.Task)}


def task_history(rec: Recording, task_id: str) -> dict:
    """Everything recorded about one task id: issues, results, failures, shooting steps and result."""
    issues = [{"attempt": t.attempt, "worker_id": t.worker_id, "kind": t.kind, "stage": t.stage, "lease_s": t.lease_s,
               "time": _utc(e.log_time), "message_id": t.id}
              for e in rec.of(M.Task) if (t := e.msg).task_id == task_id]
    results = [{"attempt": r.attempt, "worker_id": r.worker_id, "elapsed_s": r.elapsed_s, "time": _utc(e.log_time),
                "data_keys": sorted(r.data), "n_candidates": len(r.data.get("candidates", []) or [])}
               for e in rec.of(M.TaskResult) if (r := e.msg).task_id == task_id]
    failures = [{"attempt": f.attempt, "worker_id": f.worker_id, "error": f.error, "time": _utc(e.log_time)}
                for e in rec.of(M.TaskFailure) if (f := e.msg).task_id == task_id]
    steps = [{"phase": s.phase, "parameter": s.parameter, "iteration": s.iteration, "residual_norm": s.residual_norm,
              "residual_max": s.residual_max, "step_length": s.step_length, "n_unknowns": len(s.unknowns),
              "time": _utc(e.log_time)}
             for e in rec.of(M.ShootingStep) if (s := e.msg).task_id == task_id]
    shoot = [{"status": r.status, "message": r.message, "converged": r.converged, "iterations": r.iterations,
              "time": _utc(e.log_time)} for e in rec.of(M.ShootingResult) if (r := e.msg).task_id == task_id]
    return {"task_id": task_id, "issues": issues, "results": results, "failures": failures,
            "residual_history": steps, "shooting_result": shoot[-1] if shoot else None}


def inspect_report(rec: Recording, top: int = 10, task: Optional[str] = None) -> dict:
    """The content of `kust inspect` as a dict (what --json prints)."""
    scan = rec.scan
    entries = rec.entries
    per_topic: dict = {}
    for e in entries:
        row = per_topic.get(e.topic)
        if row is None:
            kind = "rejected (raw)" if e.rejected else (e.msg.TYPE if e.msg is not None else "?")
            row = per_topic[e.topic] = {"topic": e.topic, "type": kind, "count": 0, "bytes": 0, "undecodable": 0}
        if row["type"] == "?" and e.msg is not None:
            row["type"] = e.msg.TYPE
        row["count"] += 1
        row["bytes"] += len(e.data)
        row["undecodable"] += bool(e.error)
    times = [e.log_time for e in entries]
    span = None
    if times:
        t0, t1 = min(times), max(times)
        span = {"start": _utc(t0), "end": _utc(t1), "duration_s": round((t1 - t0) / 1e9, 6), "start_ns": t0, "end_ns": t1}

    configs = rec.messages(M.RunConfig)
    meta_cfg = scan.metadata_named("kust.run_config")
    config = None
    if configs:
        c = configs[-1]
        config = {"profile": c.profile, "config": c.config, "versions": c.versions, "source": "RunConfig message"}
    elif meta_cfg:
        config = {"profile": meta_cfg.get("profile", ""), "config": json.loads(meta_cfg.get("config", "null")),
                  "versions": json.loads(meta_cfg.get("versions", "{}")), "source": "kust.run_config metadata"}

    stage_of = _stage_of_tasks(rec)
    stages: dict = defaultdict(lambda: {"tasks_issued": 0, "task_ids": set(), "results": 0, "result_ids": set(),
                                        "failures": 0, "summary": None})
    for t in rec.messages(M.Task):
        s = stages[t.stage]
        s["tasks_issued"] += 1
        s["task_ids"].add(t.task_id)
    for r in rec.messages(M.TaskResult):
        s = stages[stage_of.get(r.task_id, -1)]
        s["results"] += 1
        s["result_ids"].add(r.task_id)
    for f in rec.messages(M.TaskFailure):
        stages[stage_of.get(f.task_id, -1)]["failures"] += 1
    for ss in rec.messages(M.StageSummary):
        stages[ss.stage]["summary"] = {"n_tasks": ss.n_tasks, "n_results": ss.n_results, "n_failures": ss.n_failures,
                                       "n_reissued": ss.n_reissued, "n_kept": ss.n_kept, "digest": ss.digest,
                                       "best": list(ss.best)}
    stage_rows = []
    for stage in sorted(stages):
        s = stages[stage]
        stage_rows.append({"stage": stage, "tasks": len(s["task_ids"]), "task_messages": s["tasks_issued"],
                           "reissues": s["tasks_issued"] - len(s["task_ids"]), "result_messages": s["results"],
                           "tasks_with_result": len(s["result_ids"]), "failure_messages": s["failures"],
                           "summary": s["summary"]})

    cands = sorted(rec.messages(M.LaunchCandidate), key=lambda c: (c.vinf_norm_kms, c.body, c.launch_mjd))
    best_candidates = [c.fields_map() for c in cands[:top]]
    branches = defaultdict(list)
    for b in rec.messages(M.Branch):
        branches[b.stage].append(b)
    best_branches = {str(st): [b.fields_map() for b in sorted(bs, key=lambda b: (-b.mass_kg, b.total_dv_kms, b.bodies))[:top]]
                     for st, bs in sorted(branches.items())}

    nodes: dict = {}
    for e in rec.of(M.LivelinessChange):
        lc = e.msg
        n = nodes.setdefault(lc.token, {"role": lc.role, "node_id": lc.node_id, "appeared": None, "gone": None})
        if lc.alive and n["appeared"] is None:
            n["appeared"] = _utc(e.log_time)
        if not lc.alive:
            n["gone"] = _utc(e.log_time)

    rejected: dict = {}
    for e in entries:
        if e.rejected:
            r = rejected.setdefault(e.original_key, {"key": e.original_key, "count": 0, "error": ""})
            r["count"] += 1
    first_errors = {}
    counts_meta = scan.metadata_named("kust.counts")
    if counts_meta:
        first_errors = json.loads(counts_meta.get("first_errors", "{}"))
    for k, r in rejected.items():
        r["error"] = first_errors.get(k, "")
    rejections_by_nodes = [{"node_id": r.node_id, "key": r.key, "error": r.error, "payload_size": r.payload_size,
                            "count": r.count, "sender": r.sender}
                           for r in rec.messages(M.Rejected)]

    counts_check = None
    if counts_meta:
        written = json.loads(counts_meta.get("written", "{}"))
        in_file = Counter(e.topic for e in entries if not e.rejected and e.topic != M.key(M.LivelinessChange, rec.run_id))
        counts_check = {"recorder_written": int(counts_meta.get("total_written", 0)),
                        "recorder_rejected": int(counts_meta.get("total_rejected", 0)),
                        "matches_file": dict(in_file) == written}

    finished = rec.messages(M.RunFinished)
    report = {
        "file": rec.path, "size_bytes": scan.file_size, "finished": scan.finished, "truncated": scan.truncated,
        "problem": scan.problem, "run_id": rec.run_id,
        "library": scan.header.library if scan.header else "", "profile": scan.header.profile if scan.header else "",
        "messages": len(entries), "valid": sum(e.msg is not None for e in entries),
        "rejected": sum(e.rejected for e in entries), "undecodable": sum(bool(e.error) for e in entries),
        "time_span": span, "channels": sorted(per_topic.values(), key=lambda r: r["topic"]),
        "config": config, "recorder": scan.metadata_named("kust.recording"), "counts": counts_check,
        "stages": stage_rows, "best_candidates": best_candidates, "n_candidates": len(cands),
        "best_branches": best_branches, "nodes": sorted(nodes.values(), key=lambda n: (n["role"], n["node_id"])),
        "rejected_payloads": sorted(rejected.values(), key=lambda r: r["key"]), "rejected_by_nodes": rejections_by_nodes,
        "run_finished": ({"status": finished[-1].status, "summary": finished[-1].summary, "outputs": finished[-1].outputs}
                         if finished else None),
    }
    if task is not None:
        hist = task_history(rec, task)
        if not (hist["issues"] or hist["results"] or hist["failures"] or hist["residual_history"] or hist["shooting_result"]):
            known = sorted({t.task_id for t in rec.messages(M.Task)} | {s.task_id for s in rec.messages(M.ShootingStep)})
            raise InputError(f"--task: no task {task!r} in {rec.path} (tasks: {', '.join(known[:10]) or 'none'}"
                             f"{', ...' if len(known) > 10 else ''})")
        report["task"] = hist
    return report


def _fmt_num(x, spec=".6g") -> str:
    return format(x, spec) if isinstance(x, (int, float)) and not isinstance(x, bool) else str(x)


def format_inspect(rep: dict) -> str:
    out = []
    state = "finished" if rep["finished"] else ("TRUNCATED: " + rep["problem"] if rep["truncated"] else "not finished")
    out.append(f"{rep['file']}: {rep['size_bytes']} bytes, run {rep['run_id'] or '?'} ({state})")
    out.append(f"messages: {rep['messages']} ({rep['valid']} valid, {rep['rejected']} rejected raw, {rep['undecodable']} undecodable)")
    if rep["time_span"]:
        ts = rep["time_span"]
        out.append(f"time span: {ts['start']} .. {ts['end']} ({ts['duration_s']:.3f} s)")
    if rep["counts"] is not None:
        c = rep["counts"]
        out.append(f"recorder counts: {c['recorder_written']} written, {c['recorder_rejected']} rejected; "
                   f"{'match the file' if c['matches_file'] else 'DO NOT match the file'}")
    else:
        out.append("recorder counts: none (the recorder did not finish this file)")
    out.append("")
    out.append("channels:")
    width = max([len(r["topic"]) for r in rep["channels"]] + [5])
    for r in rep["channels"]:
        bad = f"  ({r['undecodable']} undecodable)" if r["undecodable"] else ""
        out.append(f"  {r['topic']:<{width}}  {r['type']:<24} {r['count']:>8}  {r['bytes']:>10} B{bad}")
    out.append("")
    if rep["config"]:
        c = rep["config"]
        out.append(f"run config ({c['source']}): profile {c['profile']!r}")
        out.append("  " + json.dumps(c["config"], sort_keys=True))
        out.append("  versions: " + ", ".join(f"{k} {v}" for k, v in sorted(c["versions"].items())))
    else:
        out.append("run config: none recorded")
    out.append("")
    out.append("stages:")
    if not rep["stages"]:
        out.append("  none")
    for s in rep["stages"]:
        label = f"stage {s['stage']}" if s["stage"] >= 0 else "unknown stage"
        out.append(f"  {label}: {s['tasks']} tasks ({s['reissues']} re-issues), {s['tasks_with_result']} with a result "
                   f"({s['result_messages']} result messages), {s['failure_messages']} failures")
        if s["summary"]:
            ss = s["summary"]
            out.append(f"    summary: n_tasks {ss['n_tasks']}, n_results {ss['n_results']}, n_failures {ss['n_failures']}, "
                       f"n_reissued {ss['n_reissued']}, n_kept {ss['n_kept']}, digest {ss['digest'][:16]}...")
    out.append("")
    out.append(f"best launch candidates ({len(rep['best_candidates'])} of {rep['n_candidates']}, lowest |v_inf|):")
    for c in rep["best_candidates"]:
        out.append(f"  {c['body']:<12} launch {c['launch_mjd']:.2f}  arrival {c['arrival_mjd']:.2f}  "
                   f"|v_inf| {c['vinf_norm_kms']:.4f} km/s")
    for st, bs in rep["best_branches"].items():
        out.append(f"best branches of stage {st} (highest mass):")
        for b in bs:
            out.append(f"  {'-'.join(b['bodies'])}: mass {b['mass_kg']:.2f} kg, total dv {b['total_dv_kms']:.4f} km/s")
    if rep["nodes"]:
        out.append("")
        out.append("nodes (liveliness):")
        for n in rep["nodes"]:
            out.append(f"  {n['role']:<12} {n['node_id']:<24} appeared {n['appeared'] or '-'}  gone {n['gone'] or '-'}")
    if rep["rejected_payloads"] or rep["rejected_by_nodes"]:
        out.append("")
        out.append("rejected:")
        for r in rep["rejected_payloads"]:
            out.append(f"  {r['count']} payload(s) on {r['key']}: {r['error']}")
        for r in rep["rejected_by_nodes"]:
            many = f"{r['count']} payloads (the last {r['payload_size']} B)" if r.get("count", 1) > 1 else f"{r['payload_size']} B"
            out.append(f"  {r['node_id']} rejected {many} on {r['key']}: {r['error']}")
    out.append("")
    if rep["run_finished"]:
        f = rep["run_finished"]
        out.append(f"run finished: {f['status']}  " + json.dumps(_jsonable(f["summary"]), sort_keys=True))
    else:
        out.append("run finished: no RunFinished message")
    if "task" in rep:
        t = rep["task"]
        out.append("")
        out.append(f"task {t['task_id']}:")
        for i in t["issues"]:
            out.append(f"  issued attempt {i['attempt']} to {i['worker_id']} at {i['time']} (stage {i['stage']}, {i['kind']})")
        for r in t["results"]:
            out.append(f"  result attempt {r['attempt']} from {r['worker_id']} at {r['time']} ({r['elapsed_s']:.3f} s)")
        for f in t["failures"]:
            out.append(f"  failure attempt {f['attempt']} on {f['worker_id']} at {f['time']}: {f['error']}")
        if t["residual_history"]:
            out.append("  residual history:")
            out.append(f"    {'phase':<14} {'parameter':>12} {'iter':>5} {'|r|':>12} {'max|r|':>12} {'step':>10}")
            for s in t["residual_history"]:
                out.append(f"    {s['phase']:<14} {_fmt_num(s['parameter']):>12} {s['iteration']:>5} "
                           f"{_fmt_num(s['residual_norm'], '.4e'):>12} {_fmt_num(s['residual_max'], '.4e'):>12} "
                           f"{_fmt_num(s['step_length'], '.4g'):>10}")
        if t["shooting_result"]:
            r = t["shooting_result"]
            out.append(f"  shooting result: status {r['status']} ({r['message']}), converged {r['converged']}, "
                       f"{r['iterations']} iterations")
    return "\n".join(out)


def _inspect(args) -> int:
    rec = load(args.file)
    rep = inspect_report(rec, top=args.top, task=args.task)
    if args.json:
        print(json.dumps(_jsonable(rep), indent=2, sort_keys=False))
    else:
        print(format_inspect(rep))
    return 0


def register_inspect(parser):
    """Show what a recording holds: channels, counts, time span, run config, stages, best candidates."""
    parser.add_argument("file", metavar="FILE.mcap", help="a recording (finished or truncated)")
    parser.add_argument("--task", metavar="ID", help="also show one task's history and residuals")
    parser.add_argument("--top", type=int, default=10, metavar="N", help="how many best candidates (default 10)")
    parser.add_argument("--json", action="store_true", help="print one JSON document instead of text")
    parser.set_defaults(func=_inspect)


# ------------------------------------------------------------------------------------------------ verify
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


def _normal(value):
    """Plain-data form for comparisons (tuples as lists, as after a msgpack round trip)."""
    return msgpack.unpackb(msgpack.packb(value, use_bin_type=True), raw=False)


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
    shoot_cfg = cfg.get("shoot")
    stage_no = STAGE_SHOOT if shoot_cfg is not None else STAGE1
    finished_entries = rec.of(M.RunFinished)
    summary_entries = [e for e in rec.of(M.StageSummary) if e.msg.stage == stage_no]
    # what came after the coordinator closed the stage decided nothing (late duplicates, stale failures)
    if summary_entries:
        end_index = summary_entries[0].index
    elif finished_entries:
        end_index = finished_entries[0].index
    else:
        end_index = len(rec.entries)
    if len(finished_entries) > 1:
        v.differ(f"expected one RunFinished message, got {len(finished_entries)}")
    if not finished_entries:
        v.differ("no RunFinished message: the run did not end in the recording")

    # the tasks the config implies
    grid = cfg.get("stage1")
    expected_tasks = None
    if shoot_cfg is not None:
        from kust.indirect import stage as shooting

        try:
            expected_tasks = shooting.make_tasks(shoot_cfg.get("tours", []), {k: x for k, x in shoot_cfg.items() if k != "tours"})
        except Exception as exc:
            v.differ(f"RunConfig.config.shoot does not give a task list: {exc}")
    elif grid is None:
        v.differ("RunConfig.config has no 'stage1' grid: the stage-one tasks cannot be re-derived")
    else:
        try:
            expected_tasks = screening.make_tasks(screening.resolve_grid(grid))
        except Exception as exc:
            v.differ(f"RunConfig.config.stage1 does not give a task list: {exc}")
        if expected_tasks is not None and "n_tasks" in cfg and cfg["n_tasks"] != len(expected_tasks):
            v.differ(f"RunConfig.config.n_tasks is {cfg['n_tasks']}, the grid gives {len(expected_tasks)} tasks")

    # issue history, in file order (the recorder writes in arrival order)
    events = []
    for e in rec.entries:
        if e.msg is None:
            continue
        t = type(e.msg)
        if t in (M.Task, M.TaskResult, M.TaskFailure, M.LivelinessChange):
            events.append(e)
    shoot_valid = {}  # task id -> the trajectory validates (shooting runs)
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
    for e in events:
        msg = e.msg
        if e.index > end_index:
            if isinstance(msg, (M.TaskResult, M.TaskFailure)):
                v.notes.append(f"{type(msg).__name__} for {msg.task_id} from {msg.worker_id} arrived after the stage closed (ignored)")
            elif isinstance(msg, M.Task):
                v.differ(f"task {msg.task_id}: issued (attempt {msg.attempt}) after the stage closed")
            continue
        if isinstance(msg, M.Task):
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
                v.differ(f"result for {msg.task_id} attempt {msg.attempt} from {msg.worker_id}: that attempt was not issued to that worker")
            if msg.task_id in accepted:
                duplicates[msg.task_id].append(e)
                continue
            ok, why = _result_data_ok(msg, screening) if shoot_cfg is None else _shoot_data_ok(msg, expected_tasks, shoot_valid)
            if not ok:
                v.notes.append(f"result for {msg.task_id} from {msg.worker_id} has invalid data ({why}): counted as a failure")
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

    issued_ids = list(issues)
    v.facts["tasks_issued"] = len(issued_ids)
    v.facts["task_messages"] = sum(len(x) for x in issues.values())
    v.facts["reissued"] = reissued_tasks
    v.facts["reissue_causes"] = dict(reissue_causes)
    v.facts["accepted_results"] = len(accepted)
    v.facts["duplicate_results"] = {k: len(x) for k, x in duplicates.items()}
    v.facts["failure_messages"] = failure_msgs
    v.facts["counted_failures"] = counted_failures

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
    for tid, dups in duplicates.items():
        first = accepted[tid].msg
        for d in dups:
            if _normal(d.msg.data) != _normal(first.data):
                v.differ(f"task {tid}: duplicate result from {d.msg.worker_id} (attempt {d.msg.attempt}) carries different data "
                         f"than the accepted one from {first.worker_id} (attempt {first.attempt})")

    if shoot_cfg is not None:
        _verify_shoot(rec, v, order, accepted, shoot_valid, expected_tasks, finished_entries, failure_msgs, n_withdrawals)
        return v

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


def _shoot_data_ok(msg, expected_tasks, valid) -> tuple:
    """A shooting result as the coordinator accepts it (kust.indirect.stage.check_result, validated again)."""
    from kust.indirect import stage as shooting

    params = next((t.params for t in expected_tasks or () if t.task_id == msg.task_id), None)
    if params is None:
        return False, f"task {msg.task_id} is not a task of the recorded tours"
    try:
        ok, problems = shooting.check_result(params, msg.data)
    except Exception as exc:
        return False, f"{type(exc).__name__}: {exc}"
    if problems:
        return False, "; ".join(problems)
    valid[msg.task_id] = ok
    return True, ""


def _verify_shoot(rec, v, order, accepted, valid, expected_tasks, finished_entries, failure_msgs, n_withdrawals) -> None:
    """The shooting stage re-derived: the kept solution is the best validated result (kust.indirect.stage.merge),
    and the StageSummary and RunFinished say so."""
    from kust.indirect import stage as shooting

    results = {tid: accepted[tid].msg.data for tid in order if tid in accepted}
    merged = shooting.merge(order, results, valid)
    digest = shooting.digest(merged)
    v.facts["kept"] = merged["n_valid"]
    v.facts["digest"] = digest
    v.facts["best"] = merged["best"]
    summaries = [s for s in rec.messages(M.StageSummary) if s.stage == STAGE_SHOOT]
    if len(summaries) != 1:
        v.differ(f"expected one StageSummary for the shooting stage {STAGE_SHOOT}, got {len(summaries)}")
    for ss in summaries[:1]:
        derived = {"digest": digest, "n_kept": merged["n_valid"], "n_tasks": len(order), "n_results": len(accepted),
                   "n_failures": failure_msgs, "n_reissued": n_withdrawals}
        for name, want in derived.items():
            if getattr(ss, name) != want:
                v.differ(f"StageSummary stage {STAGE_SHOOT}: {name} is {getattr(ss, name)!r}, re-derived {want!r}")
        if [_normal(dict(b)) for b in ss.best] != _normal(merged["tasks"]):
            v.differ("StageSummary.best does not list the re-derived task outcomes")
    for e in finished_entries[:1]:
        fin = e.msg
        complete = expected_tasks is not None and all(t.task_id in accepted for t in expected_tasks)
        if fin.status == "ok" and not complete:
            v.differ("RunFinished says 'ok' but not every task has an accepted result")
        if complete and fin.status != "ok":
            v.differ(f"RunFinished says {fin.status!r} but every task has an accepted result")
        for name, want in (("best", merged["best"]), ("digest", digest), ("K", merged.get("K")),
                           ("final_mass_kg", merged.get("final_mass_kg"))):
            if fin.status == "ok" and fin.summary.get(name) != want:
                v.differ(f"RunFinished.summary.{name} is {fin.summary.get(name)!r}, re-derived {want!r} (the best validated solution)")


def _result_data_ok(msg, screening) -> tuple:
    try:
        cands = msg.data["candidates"]
        int(msg.data["n_problems"])
        for c in cands:
            screening.Transfer.from_dict(c)
    except Exception as exc:
        return False, f"{type(exc).__name__}: {exc}"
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


# ------------------------------------------------------------------------------------------------ replay
def _rewrite(key: str, old_run: str, new_run: Optional[str]) -> str:
    if not new_run or new_run == old_run:
        return key
    prefix = f"kust/{old_run}/"
    return f"kust/{new_run}/" + key[len(prefix):] if key.startswith(prefix) else key


def replay_items(rec: Recording, new_run: Optional[str] = None, rewrite_headers: bool = False,
                 include_rejected: bool = True) -> list:
    """``(log_time_ns, key, payload)`` to publish, in file order."""
    old = rec.run_id
    alive_topic = f"kust/{old}/alive"
    out = []
    for e in rec.entries:
        if e.topic == alive_topic and isinstance(e.msg, M.LivelinessChange):
            continue
        if e.rejected and not include_rejected:
            continue
        payload = e.data
        if rewrite_headers and new_run and e.msg is not None:
            import dataclasses

            payload = M.encode(dataclasses.replace(e.msg, header=dataclasses.replace(e.msg.header, run_id=new_run)))
        out.append((e.log_time, _rewrite(e.original_key, old, new_run), payload))
    return out


def replay(rec: Recording, session, *, new_run: Optional[str] = None, speed: float = 1.0, rewrite_headers: bool = False,
           include_rejected: bool = True, wait_s: float = 5.0, progress=None) -> dict:
    """Publish the recording on ``session`` (BLOCK congestion control), paced by the recorded log times.

    ``speed``: 1 = recorded pace, N = N times faster, 0 = as fast as possible. Waits up to ``wait_s``
    for a subscriber to match the first key before starting. Returns counts.
    """
    import zenoh

    items = replay_items(rec, new_run, rewrite_headers, include_rejected)
    pubs: dict = {}

    def pub(key):
        p = pubs.get(key)
        if p is None:
            p = pubs[key] = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                      reliability=zenoh.Reliability.RELIABLE)
        return p

    matched = True
    if items and wait_s > 0:
        first = pub(items[0][1])
        deadline = time.monotonic() + wait_s
        while not first.matching_status.matching:
            if time.monotonic() > deadline:
                matched = False
                break
            time.sleep(0.005)
    t_wall0 = time.monotonic()
    t_log0 = items[0][0] if items else 0
    for log_time, key, payload in items:
        if speed > 0:
            due = t_wall0 + (log_time - t_log0) / 1e9 / speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        pub(key).put(payload)
    elapsed = time.monotonic() - t_wall0
    for p in pubs.values():
        p.undeclare()
    return {"published": len(items), "keys": len(pubs), "elapsed_s": elapsed, "subscriber_matched": matched}


def _replay(args) -> int:
    rec = load(args.file)
    if args.verify:
        v = verify(rec)
        if args.json:
            print(json.dumps(v.as_dict(), indent=2))
        else:
            print(format_verify(rec, v))
        return 0 if v.ok else 1
    if args.speed < 0 or not math.isfinite(args.speed):
        raise InputError(f"--speed: expected a number >= 0 (0 = as fast as possible), got {args.speed}")
    from .runtime import config_from_args, open_session

    old_run = rec.run_id
    if not old_run:
        raise InputError(f"{args.file}: no run id in the recording")
    new_run = args.run_id
    if new_run is None:
        args.run_id = old_run
    try:
        cfg = config_from_args("replay", args)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if rec.scan.truncated:
        print(f"kust replay: note: {args.file} is truncated ({rec.scan.problem}); replaying what it holds", file=sys.stderr)
    with open_session(cfg) as session:
        res = replay(rec, session, new_run=new_run, speed=args.speed, rewrite_headers=args.rewrite_headers,
                     include_rejected=not args.skip_rejected, wait_s=args.wait_s)
    if not res["subscriber_matched"]:
        print(f"kust replay: note: no subscriber matched within {args.wait_s} s; published anyway", file=sys.stderr)
    target = cfg.run_id
    print(f"replayed {res['published']} messages on {res['keys']} keys of run {target} in {res['elapsed_s']:.3f} s")
    return 0


def register_replay(parser):
    """Re-publish a recording on a live session, or (--verify) re-derive the run's decisions from it."""
    from .runtime import add_node_args

    parser.add_argument("file", metavar="FILE.mcap", help="a recording")
    parser.add_argument("--verify", action="store_true",
                        help="re-derive the coordinator's decisions from the file alone; exit 1 on any difference")
    parser.add_argument("--json", action="store_true", help="with --verify: print the findings as JSON")
    parser.add_argument("--speed", type=float, default=1.0, metavar="N",
                        help="N times the recorded pace (default 1; 0 = as fast as possible)")
    parser.add_argument("--rewrite-headers", action="store_true",
                        help="with --run NEW_ID: also rewrite the run id in each message header (re-encodes)")
    parser.add_argument("--skip-rejected", action="store_true", help="do not re-publish the payloads the recorder rejected")
    parser.add_argument("--wait-s", type=float, default=5.0, metavar="S",
                        help="wait up to S seconds for a subscriber before publishing (default 5)")
    add_node_args(parser)
    parser.set_defaults(func=_replay)
