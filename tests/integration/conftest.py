"""Integration fixtures: one real node process at a time against a zenoh session of the test.

Everything is on tcp/127.0.0.1 with ports chosen at run time and multicast scouting off. Waiting is on
messages, replies and liveliness with bounded timeouts (``Collector.wait_for``), never on sleeps.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid

import pytest
import zenoh

import messages as M
from nodes.runtime import close_session, free_port, session_config  # noqa: F401 (free_port is used by the tests)


def zconf(mode: str, connect=(), listen=()) -> zenoh.Config:
    return session_config(mode, connect, listen)


class NodeProc:
    """A `python -m kust node ...` child in its own process group, its output collected."""

    def __init__(self, argv, env=None):
        self.argv = argv
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._pump, daemon=True)
        self._t.start()

    def _pump(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def log(self) -> str:
        return "\n".join(self.lines)

    def wait_log(self, predicate, timeout=10.0) -> bool:
        """Wait (bounded) until ``predicate(log_text)`` holds: log lines arrive through a pipe, later
        than the node's messages."""
        deadline = time.monotonic() + timeout
        while not predicate(self.log):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def signal(self, sig):
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass

    def wait(self, timeout):
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self):
        if self.proc.poll() is None:
            self.signal(signal.SIGTERM)
            if self.wait(10) is None:
                self.signal(signal.SIGKILL)
                self.proc.wait()
        self._t.join(timeout=5)


class Collector:
    """Samples of a key expression, gathered by a callback into a list (the test thread waits on them)."""

    def __init__(self):
        self.items: list = []
        self._cv = threading.Condition()

    def __call__(self, sample):
        item = (str(sample.key_expr), sample.kind, sample.payload.to_bytes())
        with self._cv:
            self.items.append(item)
            self._cv.notify_all()

    def wait_for(self, predicate, timeout=30.0, proc: NodeProc | None = None) -> bool:
        deadline = time.monotonic() + timeout
        with self._cv:
            while not predicate(self.items):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                if proc is not None and proc.proc.poll() is not None:
                    return predicate(self.items)
                self._cv.wait(min(left, 0.1))
        return True

    def decoded(self, cls=None):
        out = []
        for key, kind, payload in list(self.items):
            if kind == zenoh.SampleKind.PUT and payload:
                try:
                    out.append(M.decode(payload, cls))
                except M.MessageError:
                    pass
        return out


class Harness:
    """A test session plus helpers to start nodes of one run on loopback."""

    def __init__(self, tmp_path):
        self.tmp_path = tmp_path
        self.run_id = f"it-{uuid.uuid4().hex[:8]}"
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.procs: list[NodeProc] = []
        self.session = None
        self._decls = []
        self._tokens = {}

    def token(self, worker_id, role="screener"):
        """The liveliness token of a worker played by this session (declared once; the coordinator gives
        work only to workers with a live token)."""
        if worker_id not in self._tokens:
            self._tokens[worker_id] = self.session.liveliness().declare_token(f"kust/{self.run_id}/alive/{role}/{worker_id}")
            for p in self.procs:  # wait (bounded) until a coordinator of this harness has taken note of it
                if "coordinator" in p.argv and p.proc.poll() is None:
                    p.wait_log(lambda log: f"{role} {worker_id} is alive" in log, 10.0)
        return self._tokens[worker_id]

    def node(self, role, *args, run_id=None, node_id=None, options=None, env=None) -> NodeProc:
        argv = [sys.executable, "-m", "kust", "node", role, "--run", run_id or self.run_id, "--no-multicast-scouting"]
        if node_id:
            argv += ["--id", node_id]
        argv += list(args)
        for k, v in (options or {}).items():
            argv += ["--set", f"{k}={json.dumps(v)}"]
        p = NodeProc(argv, env)
        self.procs.append(p)
        return p

    def open(self, mode, connect=(), listen=(), timeout=30.0, proc: NodeProc | None = None):
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.session = zenoh.open(zconf(mode, connect, listen))
                return self.session
            except zenoh.ZError:
                if time.monotonic() > deadline or (proc is not None and proc.proc.poll() is not None):
                    raise
                time.sleep(0.05)  # the node is not listening yet: retry the connection (bounded)

    def collect(self, key_expr) -> Collector:
        c = Collector()
        self._decls.append(self.session.declare_subscriber(key_expr, c))
        return c

    def collect_alive(self, key_expr=None) -> Collector:
        c = Collector()
        self._decls.append(self.session.liveliness().declare_subscriber(key_expr or M.alive_pattern(self.run_id), c, history=True))
        return c

    def publisher(self, key):
        p = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        self._decls.append(p)
        return p

    def wait_matching(self, pub, timeout=10.0):
        deadline = time.monotonic() + timeout
        while not pub.matching_status.matching:
            assert time.monotonic() < deadline, "no subscriber matched"
            time.sleep(0.002)

    def request(self, worker_id, role="screener", run_id=None, header_run=None, timeout=5.0, raw=None, live=True):
        """One WorkRequest query (as a worker with a live token unless ``live`` is false); returns the
        decoded WorkReply (None when no reply came)."""
        if live:
            self.token(worker_id, role)
        seq = M.Sequencer(header_run or self.run_id, worker_id)
        req = M.WorkRequest(header=seq.header(), worker_id=worker_id, role=role)
        key = f"kust/{run_id or self.run_id}/work/{role}"
        payload = raw if raw is not None else M.encode(req)
        for r in self.session.get(key, payload=payload, timeout=timeout):
            if r.ok is not None:
                return M.decode(r.ok.payload.to_bytes(), M.WorkReply)
        return None

    alive_ids = staticmethod(lambda items: alive_ids(items))

    def close(self):
        for p in self.procs:
            p.stop()
        close_session(self.session, self._decls)


@pytest.fixture
def harness(tmp_path):
    h = Harness(tmp_path)
    yield h
    h.close()


def alive_ids(items):
    """Node ids whose liveliness token is currently up, from a Collector's items."""
    up = set()
    for key, kind, _ in items:
        nid = key.rsplit("/", 1)[-1]
        (up.add if kind == zenoh.SampleKind.PUT else up.discard)(nid)
    return up
