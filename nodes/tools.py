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
from .verify import STAGE1, Verification, _jsonable, format_verify, verify  # noqa: F401  (re-exported)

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


def _stage_of_tasks(rec: Recording) -> dict:
    """task id -> (stage, kind): an expansion and its final stage share a stage number."""
    return {t.task_id: (t.stage, t.kind) for t in rec.messages(M.Task)}


_KIND_ORDER = {"screen": 0, "stage1.screen": 0, "expand": 1, "finish": 2, "shoot": 3}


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
        s = stages[(t.stage, t.kind)]
        s["tasks_issued"] += 1
        s["task_ids"].add(t.task_id)
    for r in rec.messages(M.TaskResult):
        s = stages[stage_of.get(r.task_id, (-1, ""))]
        s["results"] += 1
        s["result_ids"].add(r.task_id)
    for f in rec.messages(M.TaskFailure):
        stages[stage_of.get(f.task_id, (-1, ""))]["failures"] += 1
    for ss in rec.messages(M.StageSummary):
        kind = ss.kind or next((k for (st, k) in stages if st == ss.stage), "")
        stages[(ss.stage, kind)]["summary"] = {"n_tasks": ss.n_tasks, "n_results": ss.n_results, "n_failures": ss.n_failures,
                                       "n_reissued": ss.n_reissued, "n_kept": ss.n_kept, "digest": ss.digest,
                                       "best": list(ss.best)}
    stage_rows = []
    for stage, kind in sorted(stages, key=lambda sk: (sk[0], _KIND_ORDER.get(sk[1], 9), sk[1])):
        s = stages[(stage, kind)]
        stage_rows.append({"stage": stage, "kind": kind, "tasks": len(s["task_ids"]), "task_messages": s["tasks_issued"],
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
        shown_kind = s.get("kind") if s.get("kind") not in ("", "stage1.screen") else ""
        label = (f"stage {s['stage']}" + (f" {shown_kind}" if shown_kind else "")) if s["stage"] >= 0 else "unknown stage"
        out.append(f"  {label}: {s['tasks']} tasks ({s['reissues']} re-issues), {s['tasks_with_result']} with a result "
                   f"({s['result_messages']} result messages), {s['failure_messages']} failures")
        if s["summary"]:
            ss = s["summary"]
            out.append(f"    summary: n_tasks {ss['n_tasks']}, n_results {ss['n_results']}, n_failures {ss['n_failures']}, "
                       f"n_reissued {ss['n_reissued']}, n_kept {ss['n_kept']}, digest {ss['digest'][:16]}...")
    out.append("")
    finals = [s for s in rep["stages"] if s.get("kind") == "finish" and s["summary"]]
    if finals:
        out.append(f"best complete tours (after stage {finals[-1]['stage']}):")
        for b in finals[-1]["summary"]["best"]:
            out.append(f"  K {b.get('K')}  final mass {b.get('final_mass_kg')} kg  launch MJD {b.get('launch_mjd')}  last {b.get('last')}")
    if rep["n_candidates"] or not finals:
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
