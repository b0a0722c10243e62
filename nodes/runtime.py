"""The node runtime shared by every role: configuration, the Zenoh session, and the role contract.

A role is a module with ``run(cfg: NodeConfig, stop: threading.Event) -> int``; the runtime builds the
config (TOML file, then CLI overrides named like zenoh's own flags), opens the session and hands over.
Network defaults are safe for tests: peer mode, multicast scouting off.
"""

from __future__ import annotations

import argparse
import json
import os
import tomllib
import uuid
from dataclasses import dataclass, field, fields, replace

import zenoh


@dataclass(frozen=True)
class NodeConfig:
    """Resolved configuration of one node (recorded in the run's MCAP metadata)."""

    role: str
    run_id: str
    node_id: str
    mode: str = "peer"
    connect: tuple = ()
    listen: tuple = ()
    multicast_scouting: bool = False
    log_level: str = "info"
    options: dict = field(default_factory=dict)
    """Role-specific settings (the TOML table named like the role, plus ``--set key=value`` overrides)."""

    def as_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}


_VALID_MODES = ("peer", "client", "router")


def add_node_args(parser: argparse.ArgumentParser) -> None:
    """The flags every node accepts (zenoh's own names where zenoh has one)."""
    parser.add_argument("--config", metavar="FILE.toml", help="node configuration file")
    parser.add_argument("--run", dest="run_id", help="run id (keys are kust/<run>/...)")
    parser.add_argument("--id", dest="node_id", help="node id (default: <role>-<random>)")
    parser.add_argument("--mode", choices=_VALID_MODES, help="zenoh session mode (default peer)")
    parser.add_argument("-e", "--connect", action="append", metavar="ENDPOINT", help="endpoint to connect to, e.g. tcp/127.0.0.1:7447")
    parser.add_argument("-l", "--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on")
    parser.add_argument("--no-multicast-scouting", action="store_true", help="disable multicast scouting (the default; kept for zenoh compatibility)")
    parser.add_argument("--multicast-scouting", action="store_true", help="enable multicast scouting")
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="role option override (VALUE parsed as JSON when it can be)")


def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def config_from_args(role: str, args: argparse.Namespace) -> NodeConfig:
    """TOML (``--config``) first, then CLI overrides. Raises ValueError naming the bad field."""
    data: dict = {}
    if getattr(args, "config", None):
        path = args.config
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: not valid TOML: {exc}") from None
    node = dict(data.get("node", {}))
    options = dict(data.get(role, {}))
    for item in getattr(args, "set", []) or []:
        if "=" not in item:
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        options[k.strip()] = _parse_value(v)
    for key in ("run_id", "node_id", "mode", "log_level"):
        if getattr(args, key, None):
            node[key] = getattr(args, key)
    if getattr(args, "connect", None):
        node["connect"] = args.connect
    if getattr(args, "listen", None):
        node["listen"] = args.listen
    if getattr(args, "multicast_scouting", False):
        node["multicast_scouting"] = True
    if getattr(args, "no_multicast_scouting", False):
        node["multicast_scouting"] = False
    known = {f.name for f in fields(NodeConfig)} - {"role", "options"}
    unknown = set(node) - known
    if unknown:
        raise ValueError(f"[node]: unknown field(s) {sorted(unknown)} (expected some of {sorted(known)})")
    if not node.get("run_id"):
        raise ValueError("run id: expected --run RUN_ID or [node] run_id, got nothing")
    node.setdefault("node_id", f"{role}-{uuid.uuid4().hex[:8]}")
    for key in ("run_id", "node_id"):
        validate_key_chunk(key, node[key])
    if node.get("mode", "peer") not in _VALID_MODES:
        raise ValueError(f"mode: expected one of {_VALID_MODES}, got {node['mode']!r}")
    for key in ("connect", "listen"):
        if key in node:
            node[key] = tuple(str(e) for e in node[key])
    return NodeConfig(role=role, options=options, **node)


def validate_key_chunk(what: str, text: str) -> None:
    """A run or node id must be one key-expression chunk: non-empty, no '/', '*', '$', '?', '#'."""
    if not isinstance(text, str) or not text or any(c in text for c in "/*$?# "):
        raise ValueError(f"{what}: expected a non-empty id without '/', '*', '$', '?', '#' or spaces, got {text!r}")


def zenoh_config(cfg: NodeConfig) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(cfg.multicast_scouting)))
    if cfg.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    return conf


def open_session(cfg: NodeConfig) -> zenoh.Session:
    zenoh.init_log_from_env_or(os.environ.get("KUST_ZENOH_LOG", "error"))
    return zenoh.open(zenoh_config(cfg))


def with_overrides(cfg: NodeConfig, **changes) -> NodeConfig:
    return replace(cfg, **changes)
