"""Message definitions of the kust swarm: one definition per type gives its msgpack codec, validated
decoding, JSON schema and key expression.

>>> from messages import Sequencer, TaskResult, encode, decode, key
>>> seq = Sequencer("r1", "screener-1")
>>> msg = TaskResult(header=seq.header(), task_id="s1-0001", kind="screen", attempt=1,
...                  worker_id="screener-1", elapsed_s=0.5, data={"candidates": [], "n_problems": 0})
>>> decode(encode(msg)) == msg
True
>>> key(TaskResult, "r1", worker_id="screener-1")
'kust/r1/results/screener-1'

Keys are ``kust/<run_id>/<TOPIC>``; ``type_for_key`` maps a concrete key back to its type (one key pattern
per type). Liveliness tokens are ``kust/<run_id>/alive/<role>/<node_id>`` (:func:`alive_key`).
This package imports neither kust nor zenoh.
"""

from .core import (KEY_PREFIX, body_of, MAX_PAYLOAD, REGISTRY, Header, Message, MessageError, Sequencer, check_key,
                   decode, encode, is_ident, key, key_for, parse_key, register, run_key, spec, type_for_key)
from .schema import json_schema, schema_bytes
from .types import (ALL_TYPES, Branch, LaunchCandidate, LivelinessChange, NodeStatus, Rejected, RunConfig,
                    RunFinished, ShootingResult, ShootingStep, StageSummary, Task, TaskFailure, TaskResult,
                    WorkReply, WorkRequest)


def alive_key(run_id: str, role: str, node_id: str) -> str:
    """The liveliness token key of a node: ``kust/<run_id>/alive/<role>/<node_id>``."""
    for what, text in (("run_id", run_id), ("role", role), ("node_id", node_id)):
        if not is_ident(text):
            raise MessageError("liveliness", what, f"expected an id without '/', '*', '$', '?', '#' or spaces, got {text!r}")
    return f"{KEY_PREFIX}/{run_id}/alive/{role}/{node_id}"


def alive_pattern(run_id: str) -> str:
    """The key expression of every liveliness token of a run: ``kust/<run_id>/alive/**``."""
    return f"{KEY_PREFIX}/{run_id}/alive/**"


__all__ = ["KEY_PREFIX", "MAX_PAYLOAD", "REGISTRY", "ALL_TYPES", "Header", "Message", "MessageError", "Sequencer",
           "body_of", "check_key", "decode", "encode", "is_ident", "key", "key_for", "parse_key", "register", "run_key", "spec",
           "type_for_key", "json_schema", "schema_bytes", "alive_key", "alive_pattern",
           "Branch", "LaunchCandidate", "LivelinessChange", "NodeStatus", "Rejected", "RunConfig", "RunFinished",
           "ShootingResult", "ShootingStep", "StageSummary", "Task", "TaskFailure", "TaskResult", "WorkReply", "WorkRequest"]
