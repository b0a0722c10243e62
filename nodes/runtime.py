"""The node runtime shared by every role: configuration, the Zenoh session, and the role contract.

A role is a module with ``run(cfg: NodeConfig, stop: threading.Event) -> int``; the runtime builds the
config (TOML file, then CLI overrides named like zenoh's own flags), opens the session and hands over.
Network defaults are safe for tests: peer mode, multicast scouting off.
"""

from __future__ import annotations

import argparse
import importlib.metadata as _md
import json
import logging
import os
import socket
import platform
import queue
import signal
import sys
import threading
import time
import tomllib
import uuid
from dataclasses import dataclass, field, fields, replace

import zenoh

from . import options as options_mod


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
    auth_file: str = ""
    """A kust.auth/1 credentials file (nodes.access); without it, ``$KUST_AUTH`` if set; else no auth."""
    tls_dir: str = ""
    """A directory made by ``kust certs`` (ca.pem, <node id>.pem, <node id>.key): TLS with client
    certificates on every endpoint (which must all be ``tls/``); see nodes.access.tls_fields."""
    zenoh: dict = field(default_factory=dict)
    """Extra zenoh settings (the ``[zenoh]`` table): config path -> value, e.g. ``"transport/link/tls"``."""
    options: dict = field(default_factory=dict)
    """Role-specific settings (the TOML table named like the role, plus ``--set key=value`` overrides)."""

    def as_dict(self) -> dict:
        out = {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}
        out["zenoh"] = _redact(out["zenoh"])
        return out


def _redact(value):
    """A copy with every password-like value replaced (what goes into a recording)."""
    if isinstance(value, dict):
        return {k: ("<redacted>" if any(w in str(k).lower() for w in ("password", "private_key", "secret")) else _redact(v))
                for k, v in value.items()}
    if isinstance(value, list):
        return [_redact(v) for v in value]
    return value


_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")


def check_endpoint(what: str, text) -> str:
    """An endpoint ``proto/host:port`` (zenoh's locator syntax, optional ``?``/``#`` suffixes); raises
    ValueError with one line otherwise."""
    if not isinstance(text, str) or "/" not in text:
        raise ValueError(f"{what}: expected an endpoint like tcp/127.0.0.1:7447, got {text!r}")
    proto, _, rest = text.partition("/")
    if proto not in _PROTOCOLS:
        raise ValueError(f"{what}: expected a protocol among {', '.join(_PROTOCOLS)}, got {text!r}")
    if proto == "unixsock-stream":
        return proto
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    host, sep, port = addr.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535 or any(c in host for c in " /"):
        raise ValueError(f"{what}: expected HOST:PORT after {proto}/ (a port 0..65535), got {text!r}")
    if host.startswith("[") != host.endswith("]"):
        raise ValueError(f"{what}: expected [IPv6]:PORT, got {text!r}")
    return proto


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
    parser.add_argument("--auth", dest="auth_file", metavar="FILE", help="credentials file (kust.auth/1, mode 0600; python -m nodes.access writes them); default $KUST_AUTH")
    parser.add_argument("--tls", dest="tls_dir", metavar="DIR", help="TLS with client certificates: the directory kust certs made (ca.pem, <id>.pem, <id>.key); every endpoint tls/HOST:PORT")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="role option override (VALUE parsed as JSON when it can be)")


def _parse_value(text: str):
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        return text
    except RecursionError:
        raise ValueError(f"--set: expected a value nested at most 32 deep, got {text[:40]!r}...") from None
    if options_mod.nesting_depth(value) > 32:
        raise ValueError(f"--set: expected a value nested at most 32 deep, got {text[:40]!r}...")
    return value


def read_toml(path: str) -> dict:
    """A TOML file, or ValueError with one line (unreadable, not TOML, nested too deep): kust.tour.config.read_toml."""
    from kust.errors import InputError
    from kust.tour.config import read_toml as read

    try:
        return read(path)
    except InputError as exc:
        raise ValueError(str(exc)) from None


def config_from_args(role: str, args: argparse.Namespace) -> NodeConfig:
    """TOML (``--config``) first, then CLI overrides. Raises ValueError naming the bad field."""
    data: dict = {}
    where = "--set"
    if getattr(args, "config", None):
        path = args.config
        data = read_toml(path)
        where = f"{path}: [{role}] (or --set)"
        for table in ("node", "zenoh", role):
            if table in data and not isinstance(data[table], dict):
                raise ValueError(f"{path}: [{table}]: expected a table, got {data[table]!r}")
    node = dict(data.get("node", {}))
    if "zenoh" in data:
        node["zenoh"] = dict(data["zenoh"])
    options = dict(data.get(role, {}))
    for item in getattr(args, "set", []) or []:
        if "=" not in item:
            raise ValueError(f"--set: expected KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        options[k.strip()] = _parse_value(v)
    for key in ("run_id", "node_id", "mode", "log_level", "auth_file", "tls_dir"):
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
            value = [node[key]] if isinstance(node[key], str) else node[key]  # `listen = "tcp/..."` is one endpoint
            if not isinstance(value, (list, tuple)):
                raise ValueError(f"{key}: expected an endpoint or a list of endpoints, got {value!r}")
            node[key] = tuple(value)
            for e in value:
                check_endpoint(f"--{key}", e)
    from . import access

    access.check_node_tls(node.get("tls_dir", ""), node["node_id"], node.get("zenoh", {}), node.get("listen", ()),
                          node.get("connect", ()), getattr(args, "config", None) or "the node config")
    options_mod.check_options(role, options, where)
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
    # Always explicit: zenoh's own default would listen on every interface (tcp/[::]:0 or :7447).
    conf.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    return conf


def session_config(mode: str, connect=(), listen=()) -> zenoh.Config:
    """A zenoh config for a plain session (a launcher's observer, a test's peer): multicast off, endpoints explicit."""
    return zenoh_config(NodeConfig(role="session", run_id="-", node_id="-", mode=mode, connect=tuple(connect), listen=tuple(listen)))


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def close_session(session, declarations=()) -> list:
    """Undeclare every declaration (token, subscriber, queryable, publisher), then close the session
    (if any). A declaration that fails to undeclare does not stop the others; the errors are returned."""
    errors = []
    for d in declarations:
        try:
            d.undeclare()
        except Exception as exc:
            errors.append(exc)
    if session is not None:
        session.close()
    return errors


def load_auth(cfg: NodeConfig) -> dict | None:
    """The node's credentials: ``cfg.auth_file``, else ``$KUST_AUTH`` (removed from this process's
    environment once read, so that nothing this node starts inherits it), else None. Raises ValueError
    when they are for another run."""
    from . import access

    doc = access.auth_from_file(cfg.auth_file) if cfg.auth_file else access.auth_from_env()
    os.environ.pop(access.ENV_VAR, None)
    if doc is None:
        return None
    if doc["run_id"] != cfg.run_id:
        raise ValueError(f"credentials: expected run {cfg.run_id!r}, got credentials for run {doc['run_id']!r}")
    return doc


def open_session(cfg: NodeConfig) -> zenoh.Session:
    """The node's zenoh session: the config of ``zenoh_config``, the ``[zenoh]`` settings, and the node's
    credentials (a coordinator with every identity becomes the authenticating, access-controlling router)."""
    from . import access

    zenoh.init_log_from_env_or(os.environ.get("KUST_ZENOH_LOG", "error"))
    conf = zenoh_config(cfg)
    for path, value in cfg.zenoh.items():
        conf.insert_json5(str(path).strip("/"), json.dumps(value))
    tls = access.tls_fields(cfg.tls_dir, cfg.node_id) if cfg.tls_dir else access.tls_passthrough(cfg.zenoh, "[zenoh]")
    if cfg.tls_dir:
        for name, value in tls.items():
            conf.insert_json5(f"{access.TLS_PATH}/{name}", json.dumps(value))
    by_cert = bool(tls.get("enable_mtls"))  # client certificates required: the rules name them too
    doc = load_auth(cfg)
    router = None
    if doc is not None and doc.get("identities") is not None:
        router = access.RouterAuth(doc, by_cert=by_cert)
        router.apply(conf)
    elif doc is None and cfg.tls_dir and cfg.role == "coordinator":  # certificates without passwords
        conf.insert_json5("access_control", json.dumps(access.tls_acl(cfg.run_id, access.read_certs_index(cfg.tls_dir))))
    elif doc is not None:
        access.apply_client_auth(conf, doc)
    try:
        return zenoh.open(conf)
    finally:
        if router is not None:
            router.cleanup()


def with_overrides(cfg: NodeConfig, **changes) -> NodeConfig:
    return replace(cfg, **changes)


# ------------------------------------------------------------------------------------------------ logging
class _NodeIdFilter(logging.Filter):
    def __init__(self, node_id: str):
        super().__init__()
        self.node_id = node_id

    def filter(self, record):
        record.node_id = self.node_id
        return True


def setup_logging(cfg: NodeConfig, stream=None) -> logging.Logger:
    """Log to stderr, every line tagged with the node id: ``time level [node-id] logger: message``."""
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.addFilter(_NodeIdFilter(cfg.node_id))
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s [%(node_id)s] %(name)s: %(message)s"))
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(cfg.log_level.upper())
    return logging.getLogger(f"kust.{cfg.role}")


def install_signal_handlers(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop`` (the role's loop then shuts down cleanly)."""

    def _handler(signum, _frame):
        logging.getLogger("kust.node").info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)


def versions() -> dict:
    """Versions of the packages that decide a run's numbers and transport (recorded in RunConfig)."""
    out = {"python": platform.python_version()}
    for dist in ("kust", "eclipse-zenoh", "numpy", "numba", "scipy", "msgpack", "mcap"):
        try:
            out[dist] = _md.version(dist)
        except _md.PackageNotFoundError:
            pass
    return out


# ------------------------------------------------------------------------------------------------ the inbox
class Inbox:
    """The receive loop's single channel: zenoh callbacks only enqueue ``(tag, object)`` (no decoding,
    no zenoh calls, no locks held); the role's own loop takes items with ``get(timeout)`` and does the
    work. Bounded like zenoh's FifoChannel: a full inbox blocks the sender (back-pressure, nothing lost).
    """

    def __init__(self, maxsize: int = 65536):
        self._q: queue.Queue = queue.Queue(maxsize)

    def callback(self, tag: str):
        put = self._q.put
        return lambda obj: put((tag, obj))

    def get(self, timeout: float | None = None):
        """The next ``(tag, object)``, or None when nothing arrived within ``timeout`` seconds."""
        try:
            return self._q.get(timeout=None if timeout is None else max(0.0, timeout))
        except queue.Empty:
            return None

    def put(self, tag: str, obj) -> None:
        self._q.put((tag, obj))

    def __len__(self):
        return self._q.qsize()


# ------------------------------------------------------------------------------------------------ the node
def wait_until(predicate, timeout: float, stop: threading.Event | None = None, poll_s: float = 0.002) -> bool:
    """Wait (bounded) for ``predicate()`` to become true; False on timeout or when ``stop`` is set."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline or (stop is not None and stop.is_set()):
            return False
        time.sleep(poll_s)


def claimed_sender(payload: bytes) -> str:
    """The ``header.sender`` a payload claims, if it can be seen cheaply ('' otherwise): rejections are
    counted per claimed sender and key (the claim is not trusted; it only groups)."""
    i = payload.find(b"\xa6sender", 0, 200)
    if i < 0:
        return ""
    j = i + 7
    if j < len(payload) and 0xA0 <= payload[j] <= 0xBF:
        n = payload[j] - 0xA0
        try:
            return payload[j + 1:j + 1 + n].decode("utf-8")
        except UnicodeDecodeError:
            return ""
    return ""


class RejectionSummary:
    """Rejections counted per (claimed sender, key). Pure: time is passed in.

    ``add`` returns True for the first rejection of a pair (report it now); later ones are summed, and
    ``due(now)`` returns, once per ``interval_s`` and pair, ``(sender, key, count, last error, last size,
    last head, span_s)`` for the ones summed since the last report."""

    MAX_PAIRS = 32
    """Pairs remembered (each reported at once on its first rejection); beyond that, rejections are summed
    under ('*', '*') (a flood of new claimed ids: 20 000 junk payloads each claiming another sender were
    20 000 log lines and Rejected messages per node with 4096)."""

    def __init__(self, interval_s: float = 2.0):
        if not interval_s > 0:
            raise ValueError(f"interval_s: expected a positive number, got {interval_s!r}")
        self.interval_s = float(interval_s)
        self._pairs: dict = {}  # (sender, key) -> [pending, window_start, error, size, head]
        self.total = 0

    def add(self, sender: str, key: str, error: str, size: int, head: bytes, now: float) -> bool:
        self.total += 1
        pair = (sender, key)
        e = self._pairs.get(pair)
        if e is None:
            if len(self._pairs) >= self.MAX_PAIRS:
                pair = ("*", "*")
                e = self._pairs.get(pair)
            if e is None:
                self._pairs[pair] = [0, now, error, size, head]
                return True
        e[0] += 1
        e[2], e[3], e[4] = error, size, head
        return False

    def due(self, now: float, force: bool = False) -> list:
        out = []
        for (sender, key), e in self._pairs.items():
            if e[0] and (force or now - e[1] >= self.interval_s):
                out.append((sender, key, e[0], e[2], e[3], e[4], now - e[1]))
                e[0], e[1] = 0, now
        return out


QUERY_SEQ_BASE = 2**40
"""First sequence number of a node's query traffic (WorkRequest payloads, WorkReply replies)."""


class Node:
    """What every kust role shares: the session, a sequencer for headers, publishers with BLOCK
    congestion control (one per key, created on first use), the liveliness token, NodeStatus heartbeats
    and the handling of rejected payloads. Use as a context manager; leaving it publishes a last
    'stopped' status, undeclares the token and closes the session.
    """

    def __init__(self, cfg: NodeConfig, stop: threading.Event | None = None, session=None):
        import messages  # the transport layer's own import; kust/ never does this

        self.M = messages
        self.cfg = cfg
        self.stop = stop or threading.Event()
        self.log = logging.getLogger(f"kust.{cfg.role}")
        self.seq = messages.Sequencer(cfg.run_id, cfg.node_id)
        self.qseq = messages.Sequencer(cfg.run_id, cfg.node_id, start=QUERY_SEQ_BASE)
        self.session = session if session is not None else open_session(cfg)
        self.inbox = Inbox()
        self.started = time.monotonic()
        self.state = "starting"
        self.current_task = ""
        self.tasks_done = 0
        self.n_rejected = 0
        self.rejections = RejectionSummary(float(cfg.options.get("log_rejections_s", 2.0)))
        self._rlock = threading.Lock()
        self._pubs: dict = {}
        self._matched: set = set()
        self._plock = threading.Lock()
        self._decls: list = []
        self._token = None
        self._hb_stop = threading.Event()
        self._hb_thread = None
        self._closed = False

    # keys ---------------------------------------------------------------------------------------------
    def key(self, cls, **detail) -> str:
        return self.M.key(cls, self.cfg.run_id, **detail)

    def run_key(self, suffix: str) -> str:
        return f"kust/{self.cfg.run_id}/{suffix}"

    # publishing ---------------------------------------------------------------------------------------
    def publisher(self, key: str):
        with self._plock:
            pub = self._pubs.get(key)
            if pub is None:
                pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
                self._pubs[key] = pub
            return pub

    def wait_matching(self, key: str, timeout: float = 5.0) -> bool:
        """Wait (bounded) until someone subscribes to ``key``; True when matched. Checked until the
        first match only: later publications on the key do not wait again."""
        if key in self._matched:
            return True
        pub = self.publisher(key)
        ok = wait_until(lambda: pub.matching_status.matching, timeout, self.stop)
        if ok:
            self._matched.add(key)
        return ok

    def make(self, cls, parent_id: str = "", **fields_):
        """A message to publish (its header from the published sequence)."""
        return cls(header=self.seq.header(parent_id), **fields_)

    def make_query(self, cls, parent_id: str = "", **fields_):
        """A query payload or reply (never published, never recorded): its header comes from the
        separate range at QUERY_SEQ_BASE, so the published sequence 0, 1, 2, ... has no holes and a
        recording can show that nothing a node published was lost."""
        return cls(header=self.qseq.header(parent_id), **fields_)

    def publish(self, msg) -> str:
        """Encode and publish a message on its own key (BLOCK); returns the key."""
        key = self.M.key_for(msg)
        self.publisher(key).put(self.M.encode(msg))
        return key

    def send(self, cls, parent_id: str = "", **fields_):
        msg = self.make(cls, parent_id, **fields_)
        self.publish(msg)
        return msg

    # receiving ----------------------------------------------------------------------------------------
    def subscribe(self, key_expr: str, tag: str):
        sub = self.session.declare_subscriber(key_expr, self.inbox.callback(tag))
        self._decls.append(sub)
        return sub

    def subscribe_liveliness(self, key_expr: str, tag: str, history: bool = True):
        sub = self.session.liveliness().declare_subscriber(key_expr, self.inbox.callback(tag), history=history)
        self._decls.append(sub)
        return sub

    def queryable(self, key_expr: str, tag: str):
        q = self.session.declare_queryable(key_expr, self.inbox.callback(tag))
        self._decls.append(q)
        return q

    def decode_sample(self, sample, expected=None):
        """Decode a sample's payload and check that it belongs on its key; a bad payload is rejected
        (logged and published as Rejected) and None is returned."""
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        return self.decode_payload(key, payload, expected)

    def decode_payload(self, key: str, payload: bytes, expected=None):
        try:
            msg = self.M.decode(payload, expected)
            if msg.TOPIC is not None:
                self.M.check_key(key, msg)
            elif msg.header.run_id != self.cfg.run_id:
                raise self.M.MessageError(msg.TYPE, "header.run_id", f"expected {self.cfg.run_id!r}, got {msg.header.run_id!r}")
            return msg
        except self.M.MessageError as exc:
            self.reject(key, payload, str(exc))
            return None

    def reject(self, key: str, payload: bytes, error: str) -> None:
        """Count a rejected payload (never raises). The first one per claimed sender and key is logged and
        published as a Rejected message at once; the others in the same interval (option
        ``log_rejections_s``, default 2 s) are summed into one log line and one Rejected (``count``) when
        the interval ends: a flood costs counting, not a message per payload."""
        self.n_rejected += 1
        sender = claimed_sender(payload)
        with self._rlock:
            first = self.rejections.add(sender, key, error, len(payload), bytes(payload[:256]), time.monotonic())
        if first:
            self._report_rejection(sender, key, 1, error, len(payload), bytes(payload[:256]), 0.0)

    def flush_rejections(self, force: bool = False) -> None:
        """Report the rejections summed since the last report of their sender and key (called from the
        heartbeat thread and at close)."""
        with self._rlock:
            due = self.rejections.due(time.monotonic(), force)
        for d in due:
            self._report_rejection(*d)

    def _report_rejection(self, sender, key, count, error, size, head, span_s) -> None:
        if count == 1 and not span_s:
            self.log.warning("rejected %d bytes on %s (sender %s): %s", size, key, sender or "?", error)
        else:
            self.log.warning("rejected %d more payloads on %s (sender %s) in %.1f s; the last: %s", count, key, sender or "?", span_s, error)
        try:
            self.send(self.M.Rejected, node_id=self.cfg.node_id, key=key, error=error[:2000], payload_size=size,
                      payload_head=head, count=count, sender=sender[:200])
        except Exception as exc:  # a Rejected that cannot be sent must not take the node down
            self.log.error("could not publish Rejected: %s", exc)

    # liveliness and status ----------------------------------------------------------------------------
    def declare_alive(self):
        """Declare this node's liveliness token kust/<run>/alive/<role>/<node_id>."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.M.alive_key(self.cfg.run_id, self.cfg.role, self.cfg.node_id))
        return self._token

    def set_state(self, state: str, current_task: str = "") -> None:
        """Change the state reported by the next heartbeat (no message of its own: a worker flips
        between busy and idle once per task, and the periodic NodeStatus is what renews leases)."""
        self.state, self.current_task = state, current_task

    def heartbeat(self) -> None:
        try:
            self.send(self.M.NodeStatus, node_id=self.cfg.node_id, role=self.cfg.role, state=self.state,
                      current_task=self.current_task, tasks_done=self.tasks_done,
                      uptime_s=max(0.0, time.monotonic() - self.started))
        except Exception as exc:
            self.log.error("heartbeat failed: %s", exc)

    def start_heartbeats(self, interval_s: float | None = None) -> None:
        """Publish NodeStatus every ``interval_s`` (option ``heartbeat_s``, default 1 s) from a thread."""
        if self._hb_thread is not None:
            return
        interval = float(interval_s if interval_s is not None else self.cfg.options.get("heartbeat_s", 1.0))

        def loop():
            while not self._hb_stop.wait(interval):
                self.heartbeat()
                self.flush_rejections()

        self._hb_thread = threading.Thread(target=loop, name="heartbeat", daemon=True)
        self._hb_thread.start()
        self.heartbeat()

    # shutdown -----------------------------------------------------------------------------------------
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._hb_stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=5)
        self.flush_rejections(force=True)
        if self._hb_thread is not None:
            self.state, self.current_task = "stopped", ""
            self.heartbeat()
        decls = ([self._token] if self._token is not None else []) + list(self._decls) + list(self._pubs.values())
        for exc in close_session(self.session, decls):
            self.log.debug("undeclare: %s", exc)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


# ------------------------------------------------------------------------------------------------ roles
ROLES = {
    "coordinator": "nodes.coordinator",
    "screener": "nodes.screener",
    "expander": "nodes.expander",
    "shooter": "nodes.shooter",
    "recorder": "nodes.recorder",
}
"""Role name -> module with ``run(cfg, stop) -> int``."""


def run_node(cfg: NodeConfig, stop: threading.Event | None = None) -> int:
    """Start one node in this process: logging, signals, then the role's ``run``. Returns its exit code;
    an exception escaping the role is logged and gives 1."""
    import importlib

    if cfg.role not in ROLES:
        raise ValueError(f"role: expected one of {sorted(ROLES)}, got {cfg.role!r}")
    log = setup_logging(cfg)
    stop = stop or threading.Event()
    install_signal_handlers(stop)
    module = importlib.import_module(ROLES[cfg.role])
    log.info("starting %s for run %s (mode %s, connect %s, listen %s)", cfg.role, cfg.run_id, cfg.mode,
             list(cfg.connect), list(cfg.listen))
    try:
        rc = module.run(cfg, stop)
    except Exception:
        log.exception("%s crashed", cfg.role)
        return 1
    log.info("%s stopped (exit %s)", cfg.role, rc)
    return int(rc or 0)
