"""The pull loop every worker role shares: ask for work, run the pure function, publish the result.

``serve(cfg, stop, role, kinds)`` — ``kinds`` maps a task kind to a function ``params -> dict`` (the
TaskResult data); a function with the attribute ``publishes = True`` is called as ``fn(params, send)`` and
may publish messages of its own while it computes (``send(cls, **fields)``). The loop:

1. query ``kust/<run>/work/<role>`` with a WorkRequest (bounded timeout);
2. no reply (no coordinator for this run yet, or none at all) -> back off and ask again;
   ``none_yet`` -> wait ``retry_after_s``; ``run_over`` or a RunFinished seen -> exit 0;
   ``wrong_run`` -> log and exit 2;
3. ``task`` -> run the function; publish TaskResult, or TaskFailure with the traceback when it raised.

A malformed reply or task is rejected (logged, published as Rejected) and the loop goes on: a worker never
dies on bad input. While computing, the heartbeat thread reports ``busy`` with the task id, which renews
the lease at the coordinator.

With ``prefetch`` (default on) the worker asks for its next task as soon as it has one, so the query
round trip overlaps the computation instead of adding to it; it then holds at most two tasks (the
coordinator renews the lease of the task a heartbeat names as being computed; a prefetched task's lease runs
from its issue, so ``lease_s`` must exceed one task's duration — and both are re-issued if the worker dies).

Options: ``query_timeout_s`` (default 2), ``max_backoff_s`` (default 1), ``heartbeat_s`` (default 1),
``coordinator_timeout_s`` (default 600: with no coordinator answering for this long, the worker gives
up with exit status 3 and says so),
``prefetch`` (default true; a role with long tasks, the shooter, defaults to false so that a second
task goes to another idle worker instead of waiting behind the first).
"""

from __future__ import annotations

import threading
import time
import traceback

import messages as M
import zenoh

from .runtime import Node, NodeConfig, open_session

_MATCH_TIMEOUT_S = 5.0


def serve(cfg: NodeConfig, stop: threading.Event, role: str, kinds: dict, warmup=None, prefetch_default=True) -> int:
    opts = cfg.options
    query_timeout = float(opts.get("query_timeout_s", 2.0))
    max_backoff = float(opts.get("max_backoff_s", 1.0))
    prefetch = bool(opts.get("prefetch", prefetch_default))
    give_up_s = float(opts.get("coordinator_timeout_s", 600.0))
    session = _open(cfg, stop, give_up_s)
    if session is None:
        return 3 if not stop.is_set() else 0
    with Node(cfg, stop, session=session) as node:
        log = node.log
        node.subscribe(node.key(M.RunFinished), "finished")
        if warmup is not None:
            t0 = time.perf_counter()
            warmup()
            log.info("warm-up %.2f s", time.perf_counter() - t0)
        node.declare_alive()
        node.set_state("idle")
        node.start_heartbeats()
        work_key = node.run_key(f"work/{role}")
        result_key = node.key(M.TaskResult, worker_id=cfg.node_id)
        failure_key = node.key(M.TaskFailure, worker_id=cfg.node_id)
        backoff = 0.05
        silent_since = None
        last_answer = time.monotonic()
        finished_seen = False
        rc = 0
        pending = None  # the reply handler of a query in flight
        t_first = None
        compute = [0.0]

        def ask():
            req = node.make_query(M.WorkRequest, worker_id=cfg.node_id, role=role)
            # every queryable on the key answers, unconsolidated: a rogue one cannot hide the coordinator
            return node.session.get(work_key, payload=M.encode(req), timeout=query_timeout,
                                    target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE)

        while not stop.is_set():
            item = node.inbox.get(0)
            if item is not None and item[0] == "finished":
                # a RunFinished is only a hint (without access control anyone may publish one): the
                # worker leaves when the work queue says run_over, or when nobody answers any more
                if node.decode_sample(item[1], M.RunFinished) is not None:
                    finished_seen = True
                continue
            reply = _first_reply(node, pending if pending is not None else ask(), work_key)
            pending = None
            if reply is None and finished_seen:
                log.info("run finished: leaving")
                break
            if reply is None:
                if time.monotonic() - last_answer > give_up_s:
                    log.error("no coordinator answered on %s for %.0f s (coordinator_timeout_s): giving up", work_key, give_up_s)
                    rc = 3
                    break
                if silent_since is None:
                    silent_since = time.monotonic()
                    log.info("no coordinator answers on %s yet", work_key)
                elif time.monotonic() - silent_since > 30:
                    log.info("still no coordinator on %s", work_key)
                    silent_since = time.monotonic()
                stop.wait(backoff)
                backoff = min(max_backoff, backoff * 2)
                continue
            silent_since = None
            last_answer = time.monotonic()
            backoff = 0.05
            if reply.status == "none_yet":
                stop.wait(reply.retry_after_s)
                continue
            if reply.status == "run_over":
                log.info("run over: leaving")
                break
            if reply.status == "wrong_run":
                log.error("coordinator says %s is the wrong run", cfg.run_id)
                rc = 2
                break
            task = reply.task
            if task.worker_id != cfg.node_id:
                node.reject(work_key, M.encode(reply), f"WorkReply: field 'task.worker_id': expected {cfg.node_id!r}, got {task.worker_id!r}")
                continue
            if prefetch:
                pending = ask()  # the next task travels while this one computes
            if t_first is None:
                t_first = time.perf_counter()
            _do_task(node, task, kinds, result_key, failure_key, compute)
            t_last = time.perf_counter()
        if t_first is not None and node.tasks_done:
            span = t_last - t_first
            log.info("%d task(s): compute %.3f s of %.3f s from first task to last result (%.2f ms per task outside compute)",
                     node.tasks_done, compute[0], span, 1e3 * (span - compute[0]) / node.tasks_done)
        node.set_state("stopping")
        return rc


def _open(cfg: NodeConfig, stop: threading.Event, give_up_s: float):
    """The worker's session; in client mode zenoh refuses to open while nothing listens at the endpoint,
    so try again (backing off to 1 s) until ``give_up_s``. None when it gave up (said so) or was stopped."""
    import logging

    import zenoh

    log = logging.getLogger(f"kust.{cfg.role}")
    deadline = time.monotonic() + give_up_s
    wait = 0.05
    said = False
    while True:
        try:
            return open_session(cfg)
        except zenoh.ZError as exc:
            if time.monotonic() + wait > deadline:
                log.error("no coordinator answered at %s for %.0f s (coordinator_timeout_s): giving up (%s)",
                          list(cfg.connect), give_up_s, str(exc).split(" at ")[0])
                return None
            if not said:
                log.info("cannot connect to %s yet (%s); trying again", list(cfg.connect), str(exc).split(" at ")[0])
                said = True
        if stop.wait(wait):
            return None
        wait = min(1.0, wait * 2)


def _first_reply(node: Node, replies, work_key: str):
    """The answer of a query (waits for the query to end; bounded by its timeout). Only the coordinator
    should answer; when several replies come (without access control anyone can declare a queryable on
    the work key), a task wins, and 'run_over' or 'wrong_run' counts only when no reply says otherwise:
    a rogue answering 'run_over' cannot send the workers home while the coordinator hands out work."""
    valid = []
    for r in replies:
        if r.ok is None:
            node.log.warning("error reply on %s: %s", work_key, r.err.payload.to_bytes()[:200] if r.err else "?")
            continue
        msg = node.decode_payload(work_key, r.ok.payload.to_bytes(), M.WorkReply)
        if msg is not None:
            valid.append(msg)
    if not valid:
        return None
    for status in ("task", "none_yet"):
        for msg in valid:
            if msg.status == status:
                return msg
    if len({m.status for m in valid}) > 1:
        return node.make_query(M.WorkReply, status="none_yet", retry_after_s=0.2)
    return valid[0]


def _do_task(node: Node, task, kinds: dict, result_key: str, failure_key: str, compute=None) -> None:
    node.set_state("busy", task.task_id)
    t0 = time.perf_counter()
    try:
        fn = kinds.get(task.kind)
        if fn is None:
            raise ValueError(f"task kind: expected one of {sorted(kinds)}, got {task.kind!r}")
        if getattr(fn, "publishes", False):
            # a task that reports as it goes (a shooting task's every step): fn(params, send) with
            # send(cls, **fields) publishing a message whose header points at the Task
            data = fn(dict(task.params), lambda cls, **fields: node.send(cls, task.id, **fields))
        else:
            data = fn(dict(task.params))
        elapsed = time.perf_counter() - t0
        if compute is not None:
            compute[0] += elapsed
        msg = node.make(M.TaskResult, task.id, task_id=task.task_id, kind=task.kind, attempt=task.attempt,
                        worker_id=node.cfg.node_id, elapsed_s=elapsed, data=data)
        payload = M.encode(msg)
        key = result_key
    except Exception as exc:
        node.log.warning("task %s attempt %d raised %s: %s", task.task_id, task.attempt, type(exc).__name__, exc)
        msg = node.make(M.TaskFailure, task.id, task_id=task.task_id, kind=task.kind, attempt=task.attempt,
                        worker_id=node.cfg.node_id, error=f"{type(exc).__name__}: {exc}"[:2000],
                        traceback=traceback.format_exc()[-8000:])
        payload = M.encode(msg)
        key = failure_key
    if not node.wait_matching(key, _MATCH_TIMEOUT_S):
        node.log.warning("nobody subscribes to %s; publishing anyway", key)
    node.publisher(key).put(payload)
    node.tasks_done += 1
    node.set_state("idle")
