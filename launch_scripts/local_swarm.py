"""Start a local kust swarm as processes, watch it, stop it cleanly.

>>> with LocalSwarm("r1", workers={"screener": 2}, recorder_out="run.mcap",
...                 coordinator_options={"stage1": {"max_bodies": 20}}) as swarm:   # doctest: +SKIP
...     finished = swarm.wait_finished(timeout=300)

Topology: the coordinator is a zenoh router listening on ``tcp/127.0.0.1:<free port>``; the recorder,
the workers and this launcher's own observer session are clients connecting to it, so every message
passes through one process that routes it to every subscriber (nothing else listens on any socket).
Multicast scouting is off everywhere. Each child runs ``python -m kust node ROLE ...`` in its own
process group (its own session); its stdout/stderr lines are streamed with a ``[node-id]`` prefix.
Readiness is the child's liveliness token (``kust/<run>/alive/<role>/<node_id>``), never a sleep.
``stop()`` lets the run end in order (workers, coordinator, then the recorder so it records everything),
sends SIGTERM to whatever is still running, SIGKILL after ``grace_s``, and reports every child that died
on its own with a non-zero status.

Trust: the launcher believes only the coordinator. A RunFinished counts only when it decodes, belongs to
this run and its header names the coordinator (with authentication on, zenoh's access control also
refuses that key to every other identity); anything else on any key is counted in ``untrusted`` and
never raises. ``max_restarts``: a local worker or the recorder that dies while the run is on is started
again (same id), at most this many times in all (``restarts`` lists them). A new recorder writes a new
file next to the first (``run.mcap``, then ``run.1.mcap``, ``run.2.mcap``: ``recordings`` lists them in
order) and names the file it continues in its ``kust.recording`` metadata; the coordinator hands out no
new work while no recorder is live (for at most its ``recorder_timeout_s``), so the gap between the two
files holds only what was already under way. ``auth``: per-run credentials and access control
(nodes.access), handed to the children in the environment, never on a command line.

Across machines: ``listen`` adds endpoints the coordinator listens on besides its 127.0.0.1 one (the
launcher's own nodes keep using that one); ``remote_workers`` (role -> count) plans identities
``remote-<role>-<k>`` for workers started elsewhere (``kust node ROLE --connect ...``), which the
coordinator's access-control rules admit; the launcher does not wait for them.
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

import zenoh

import messages as M
from nodes import access
from nodes.runtime import close_session, free_port, session_config


class Interrupted(BaseException):
    """SIGINT or SIGTERM reached the launcher (raised in the main thread by ``install_signal_handlers``)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


_DIGEST_CHARS = set("0123456789abcdef")


def validate_finished(msg) -> str:
    """'' when a RunFinished's content is what a coordinator sends, else what is wrong (one line)."""
    if msg.status not in ("ok", "failed", "stopped"):
        return f"status: expected ok, failed or stopped, got {msg.status!r}"
    for name, value in msg.outputs.items():
        if not isinstance(value, str) or not value:
            return f"outputs.{name}: expected a path, got {value!r}"
    if msg.status != "ok":
        return ""
    s = msg.summary
    digest = s.get("digest")
    if not isinstance(digest, str) or len(digest) != 64 or not set(digest) <= _DIGEST_CHARS:
        return f"summary.digest: expected 64 hex digits, got {digest!r}"
    for name in ("n_tasks", "n_kept", "n_problems", "n_reissued", "n_failures", "n_duplicates", "n_valid"):
        v = s.get(name, 0)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            return f"summary.{name}: expected an integer >= 0, got {v!r}"
    return ""


class SwarmError(RuntimeError):
    """The swarm could not start, or a child died; the message carries the child's last log lines."""


@dataclass
class Child:
    role: str
    node_id: str
    argv: list
    proc: subprocess.Popen
    lines: collections.deque = field(default_factory=lambda: collections.deque(maxlen=400))
    reader: threading.Thread | None = None
    signalled: bool = False
    """True once the launcher itself sent a signal (so its death is not reported as a crash)."""
    restarts: int = 0
    """How many earlier incarnations of this node id died and were replaced."""
    lost: list = field(default_factory=list)
    """Exit statuses of earlier incarnations (replaced by a restart)."""

    @property
    def returncode(self):
        return self.proc.poll()

    def tail(self, n: int = 30) -> str:
        return "\n".join(list(self.lines)[-n:])


class LocalSwarm:
    """A coordinator, a recorder (when ``recorder_out`` is given) and ``workers`` (role -> count) as
    subprocesses of this one. ``coordinator_options``/``worker_options``/``recorder_options`` become
    ``--set key=<json>`` flags (with ``per_role_options``, ``worker_options`` maps each role to its own). ``log_stream``: where child log lines go (None: kept in memory only).
    ``env``: extra environment for the children (workers default to NUMBA_NUM_THREADS=1, one core each).
    """

    def __init__(self, run_id: str, *, workers=None, coordinator_options=None, worker_options=None,
                 recorder_out=None, recorder_options=None, log_stream=sys.stderr, env=None,
                 python: str = sys.executable, grace_s: float = 10.0, ready_timeout_s: float = 120.0,
                 max_restarts: int = 0, auth: bool = False, per_role_options: bool = False, listen=(),
                 remote_workers=None):
        M.Header(run_id=run_id, seq=0, sender="launcher", send_time_ns=0)  # validates the run id
        self.run_id = run_id
        self.workers = dict(workers if workers is not None else {"screener": 2})
        self.coordinator_options = dict(coordinator_options or {})
        self.worker_options = dict(worker_options or {})
        self.per_role_options = per_role_options
        self.recorder_out = os.fspath(recorder_out) if recorder_out is not None else None
        self.recorder_options = dict(recorder_options or {})
        self.recordings: list[str] = [self.recorder_out] if self.recorder_out is not None else []
        """Every file a recorder of this run was started on, in order (a restarted recorder writes a new one)."""
        self.listen = tuple(listen)
        self.remote_workers = {r: int(n) for r, n in dict(remote_workers or {}).items() if int(n) > 0}
        self.log_stream = log_stream
        self.env = dict(env or {})
        self.python = python
        self.grace_s = grace_s
        self.ready_timeout_s = ready_timeout_s
        self.children: dict[str, Child] = {}
        self.endpoint = ""
        self.session = None
        self._cv = threading.Condition()
        self.alive: set[str] = set()
        self.ever_alive: set[str] = set()  # readiness: a short run's worker may come up and finish before the others
        self.alive_history: list = []  # (node_id, True/False) in arrival order
        self.counts: collections.Counter = collections.Counter()
        self.finished_payload: bytes | None = None
        self._finished_msg = None
        self._candidates: list = []  # RunFinished messages that look like the coordinator's, in arrival order
        self._judged: dict = {}  # message id -> believed?
        self.verify = None
        """``verify(RunFinished) -> ''|problem``: an 'ok' RunFinished is believed only when its result files
        check out (run_job sets it); a 'failed' or 'stopped' one only once the coordinator has exited."""
        self.last_status: dict[str, bytes] = {}
        self._taps: list = []
        self._log_lock = threading.Lock()
        self._decls: list = []
        self.stopped = False
        self._starting = False
        self.untrusted: collections.Counter = collections.Counter()  # (key, why) -> count
        self.max_restarts = int(max_restarts)
        self.restarts: list[str] = []
        self.auth = bool(auth)
        self.credentials = None
        self._critical = 0
        self._deferred: list[int] = []
        self.signals: list[int] = []

    # ------------------------------------------------------------------ signals
    def install_signal_handlers(self):
        """SIGINT/SIGTERM raise ``Interrupted`` in the main thread, except while a child is being spawned
        (deferred until it is registered, so no child escapes) and once ``stop()`` runs (then they are only
        noted: a second Ctrl-C cannot break the shutdown). Returns the previous handlers."""

        def handler(signum, _frame):
            self.signals.append(signum)
            if self.stopped:
                if len(self.signals) >= 3:  # the user insists: no more grace for anyone
                    self.kill_all()
                return
            if self._critical:
                self._deferred.append(signum)
                return
            raise Interrupted(signum)

        return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}

    @contextlib.contextmanager
    def _no_interrupt(self):
        self._critical += 1
        try:
            yield
        finally:
            self._critical -= 1
            if not self._critical and self._deferred and not self.stopped:
                raise Interrupted(self._deferred.pop(0))

    # ------------------------------------------------------------------ children
    def _spawn(self, role: str, node_id: str, args: list, options: dict, extra_env=None, argv=None) -> Child:
        if argv is None:
            argv = [self.python, "-m", "kust", "node", role, "--run", self.run_id, "--id", node_id,
                    "--no-multicast-scouting", *args]
            for k, v in options.items():
                argv += ["--set", f"{k}={json.dumps(v)}"]
        env = {**os.environ, **self.env, **(extra_env or {})}
        env.pop(access.ENV_VAR, None)
        if self.credentials is not None:
            env[access.ENV_VAR] = access.env_value(self.credentials, node_id)
        env.setdefault("PYTHONUNBUFFERED", "1")
        with self._no_interrupt():
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    env=env, start_new_session=True, text=True, bufsize=1)
            child = Child(role, node_id, argv, proc)
            prev = self.children.get(node_id)
            if prev is not None:
                child.restarts = prev.restarts + 1
            self.children[node_id] = child
            child.reader = threading.Thread(target=self._pump, args=(child,), daemon=True, name=f"log-{node_id}")
            child.reader.start()
        return child

    def _pump(self, child: Child) -> None:
        for line in child.proc.stdout:
            line = line.rstrip("\n")
            child.lines.append(line)
            if self.log_stream is not None:
                with self._log_lock:
                    try:
                        self.log_stream.write(f"[{child.node_id}] {line}\n")
                        self.log_stream.flush()
                    except ValueError:  # stream closed
                        pass
        child.proc.stdout.close()

    def _check_children(self) -> None:
        """While starting, any child that exits non-zero on its own aborts the start. Once running, a
        dead worker is the work queue's business (its tasks are re-issued) and is reported by stop()."""
        if not self._starting:
            return
        for c in self.children.values():
            rc = c.returncode
            if rc is not None and not c.signalled and rc != 0:
                raise SwarmError(f"{c.node_id} ({c.role}) exited with status {rc} while starting:\n{c.tail()}")

    # ------------------------------------------------------------------ observation
    def _on_alive(self, sample) -> None:
        node_id = str(sample.key_expr).rsplit("/", 1)[-1]
        up = sample.kind == zenoh.SampleKind.PUT
        with self._cv:
            (self.alive.add if up else self.alive.discard)(node_id)
            if up:
                self.ever_alive.add(node_id)
            self.alive_history.append((node_id, up))
            self._cv.notify_all()

    def _trusted_finished(self, key: str, payload: bytes):
        """The RunFinished in ``payload`` if it is one from this run's coordinator, else None (counted)."""
        try:
            msg = M.decode(payload, M.RunFinished)
            M.check_key(key, msg)
        except M.MessageError as exc:
            self.untrusted[(key, str(exc)[:120])] += 1
            return None
        if msg.header.sender != self.coordinator_id:
            self.untrusted[(key, f"RunFinished from {msg.header.sender!r}, not the coordinator")] += 1
            return None
        problem = validate_finished(msg)
        if problem:
            self.untrusted[(key, f"RunFinished: {problem}")] += 1
            return None
        return msg

    def _on_sample(self, sample) -> None:
        try:
            key = str(sample.key_expr)
            topic = key.split("/", 3)[2] if key.count("/") >= 2 else key
            payload = sample.payload.to_bytes()
            fin = self._trusted_finished(key, payload) if topic == "finished" else None
            with self._cv:
                self.counts[topic] += 1
                if fin is not None and len(self._candidates) < 100:
                    self._candidates.append(fin)
                elif topic == "status" and key.rsplit("/", 1)[-1] == self.coordinator_id:
                    self.last_status[self.coordinator_id] = payload
                self._cv.notify_all()
            for tap in self._taps:
                tap(key, sample)
        except Exception as exc:  # nothing that arrives may break the observer
            self.untrusted[("?", f"{type(exc).__name__}: {exc}"[:120])] += 1

    def add_tap(self, fn) -> None:
        """Call ``fn(key, sample)`` for every message of the run (keep it light: it runs on zenoh's thread)."""
        self._taps.append(fn)

    def wait_for(self, predicate, timeout: float, what: str = "condition") -> bool:
        """Wait (bounded) until ``predicate()`` holds (while starting: checking that no child died)."""
        deadline = time.monotonic() + timeout
        with self._cv:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(min(left, 0.1))
                self._check_children()
        return True

    def _came_up(self, node_id) -> bool:
        """Declared its liveliness token (it may have left since), or already finished cleanly: a node of a
        short run can find the run over and leave before its token is ever seen."""
        c = self.children.get(node_id)
        return node_id in self.ever_alive or (c is not None and c.returncode == 0)

    def wait_alive(self, node_ids, timeout: float | None = None) -> None:
        """Wait until every node has come up (see ``_came_up``)."""
        ids = [node_ids] if isinstance(node_ids, str) else list(node_ids)
        if not self.wait_for(lambda: all(self._came_up(i) for i in ids), timeout or self.ready_timeout_s):
            missing = [i for i in ids if not self._came_up(i)]
            raise SwarmError(f"not alive within {timeout or self.ready_timeout_s:.0f} s: {missing}\n" +
                             "\n".join(self.children[i].tail(10) for i in missing if i in self.children))

    def _connect_observer(self) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        last = None
        while time.monotonic() < deadline:
            self._check_children()
            try:
                conf = session_config("client", connect=[self.endpoint])
                if self.credentials is not None:
                    access.apply_client_auth(conf, self.credentials.user("launcher"))
                self.session = zenoh.open(conf)
                return
            except zenoh.ZError as exc:  # the coordinator is not listening yet
                last = exc
                with self._cv:
                    self._cv.wait(0.05)
        raise SwarmError(f"could not connect to the coordinator at {self.endpoint}: {last}")

    # ------------------------------------------------------------------ lifecycle
    @property
    def coordinator_id(self) -> str:
        return "coordinator"

    @property
    def recorder_id(self) -> str:
        return "recorder"

    def worker_ids(self, role: str | None = None) -> list[str]:
        return [c.node_id for c in self.children.values() if c.role not in ("coordinator", "recorder") and (role is None or c.role == role)]

    def start(self) -> "LocalSwarm":
        self._starting = True
        try:
            return self._start()
        finally:
            self._starting = False

    def planned_nodes(self) -> dict:
        """node id -> role of every node this swarm starts (the identities of its credentials)."""
        nodes = {self.coordinator_id: "coordinator", "launcher": "launcher"}
        if self.recorder_out is not None:
            nodes[self.recorder_id] = "recorder"
        for role, n in self.workers.items():
            for k in range(int(n)):
                nodes[f"{role}-{k + 1}"] = role
        nodes.update(self.remote_ids())
        return nodes

    def remote_ids(self) -> dict:
        """node id -> role of the planned remote workers (``remote-<role>-<k>``)."""
        return {f"remote-{role}-{k + 1}": role for role, n in self.remote_workers.items() for k in range(n)}

    def _start(self) -> "LocalSwarm":
        zenoh.init_log_from_env_or(os.environ.get("KUST_ZENOH_LOG", "error"))
        if self.auth and self.credentials is None:
            self.credentials = access.make_credentials(self.run_id, self.planned_nodes())
        for attempt in range(3):
            self.endpoint = f"tcp/127.0.0.1:{free_port()}"
            extra = [a for e in self.listen for a in ("--listen", e)]
            co = self._spawn("coordinator", self.coordinator_id, ["--mode", "router", "--listen", self.endpoint, *extra],
                             self.coordinator_options)
            try:
                self._connect_observer()
                break
            except SwarmError:
                if co.returncode is None or attempt == 2:
                    raise
                del self.children[co.node_id]  # lost the port race: try another port
        s = self.session
        self._decls.append(s.liveliness().declare_subscriber(M.alive_pattern(self.run_id), self._on_alive, history=True))
        self._decls.append(s.declare_subscriber(f"kust/{self.run_id}/**", self._on_sample))
        self.wait_alive(self.coordinator_id)
        client = ["--mode", "client", "--connect", self.endpoint]
        if self.recorder_out is not None:
            self._spawn("recorder", self.recorder_id, client, {**self.recorder_options, "out": self.recorder_out})
            self.wait_alive(self.recorder_id)
        ids = []
        for role, n in self.workers.items():
            for k in range(int(n)):
                node_id = f"{role}-{k + 1}"
                opts = self.worker_options.get(role, {}) if self.per_role_options else self.worker_options
                self._spawn(role, node_id, client, opts, {"NUMBA_NUM_THREADS": "1"})
                ids.append(node_id)
        self.wait_alive(ids)
        return self

    def _believe(self, msg) -> bool:
        if msg.status == "ok":
            if msg.id not in self._judged:
                problem = self.verify(msg) if self.verify is not None else ""
                if problem:
                    self.untrusted[("finished", f"RunFinished ok whose results do not check out: {problem}")] += 1
                self._judged[msg.id] = not problem
            return self._judged[msg.id]
        co = self.children.get(self.coordinator_id)
        return co is None or co.returncode is not None

    def finished(self):
        """The run's RunFinished once believed (see ``verify``), else None. Without authentication anyone
        can publish one that claims the coordinator as sender: a forgery whose results do not check out,
        or a 'failed' one while the coordinator still runs, is ignored and the launcher waits on."""
        if self._finished_msg is None:
            with self._cv:
                candidates = list(self._candidates)
            for msg in candidates:
                if self._believe(msg):
                    self._finished_msg = msg
                    self.finished_payload = M.encode(msg)
                    break
        return self._finished_msg

    def wait_finished(self, timeout: float):
        """Wait (bounded) for RunFinished; returns it, or None on timeout. Raises SwarmError if the
        coordinator died first."""

        def done():
            co = self.children[self.coordinator_id]
            if self.finished() is None and co.returncode is not None:
                raise SwarmError(f"coordinator exited with status {co.returncode} before the run finished:\n{co.tail()}")
            return self.finished_payload is not None

        if not self.wait_for(done, timeout, "RunFinished"):
            return None
        return self.finished()

    def next_recording(self) -> str:
        """Where the next recorder writes: ``run.mcap`` -> ``run.1.mcap``, ``run.2.mcap``, ... (a name not taken)."""
        base, ext = os.path.splitext(self.recordings[0])
        k = len(self.recordings)
        while os.path.exists(f"{base}.{k}{ext}"):
            k += 1
        return f"{base}.{k}{ext}"

    def restart_dead(self) -> list[str]:
        """Start again every local worker, and the recorder, that died on its own (non-zero status, not
        signalled by the launcher) while the run is on, within ``max_restarts`` in all. A worker gets its
        own command line again; a recorder a new file (``next_recording``) that names the one it continues.
        Returns what was done, one line each."""
        done = []
        if self.stopped or self.finished_payload is not None:
            return done
        ids = self.worker_ids() + ([self.recorder_id] if self.recorder_id in self.children else [])
        for node_id in ids:
            c = self.children[node_id]
            rc = c.returncode
            if rc is None or rc == 0 or c.signalled or len(self.restarts) >= self.max_restarts:
                continue
            lost = [*c.lost, rc]
            n = f"{len(self.restarts) + 1} of at most {self.max_restarts}"
            if c.role == "recorder":
                out = self.next_recording()
                opts = {**self.recorder_options, "out": out, "continues": self.recordings[-1], "part": len(self.recordings)}
                new = self._spawn("recorder", node_id, ["--mode", "client", "--connect", self.endpoint], opts)
                self.recordings.append(out)
                line = f"{node_id} ({c.role}) exited with status {rc}; restarted ({n}), recording from now on to {out}"
            else:
                new = self._spawn(c.role, node_id, [], {}, {"NUMBA_NUM_THREADS": "1"}, argv=c.argv)
                line = f"{node_id} ({c.role}) exited with status {rc}; restarted ({n})"
            new.lost = lost
            self.restarts.append(line)
            done.append(line)
        return done

    restart_dead_workers = restart_dead  # the name before the recorder was restarted too

    def kill_all(self) -> None:
        """SIGKILL every child's process group that may still be running (the last resort; idempotent)."""
        for c in list(self.children.values()):
            if c.proc.poll() is None:
                self.kill(c.node_id, signal.SIGKILL)

    def kill(self, node_id: str, sig=signal.SIGKILL) -> None:
        """Send ``sig`` (default SIGKILL) to a child's process group."""
        c = self.children[node_id]
        c.signalled = True
        try:
            os.killpg(c.proc.pid, sig)
        except ProcessLookupError:
            pass

    def wait_exit(self, node_id: str, timeout: float):
        c = self.children[node_id]
        try:
            return c.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def _terminate(self, node_ids) -> None:
        running = [self.children[i] for i in node_ids if self.children[i].returncode is None]
        for c in running:
            self.kill(c.node_id, signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        for c in running:
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.kill(c.node_id, signal.SIGKILL)
                c.proc.wait()

    def stop(self, wait_s: float = 15.0, grace_s: float | None = None) -> list[str]:
        """Let the run end in order (workers and coordinator leave by themselves after RunFinished),
        SIGTERM/SIGKILL what is left (after ``grace_s``, default the swarm's); the recorder goes last so
        that it finishes its file. Returns the problems found: children that exited non-zero without
        being signalled by the launcher. Signals that arrive meanwhile do not interrupt it."""
        if self.stopped:
            return self.problems()
        self.stopped = True
        if grace_s is not None:
            self.grace_s = grace_s
        try:
            workers = self.worker_ids()
            finished = self.finished_payload is not None
            if finished:
                deadline = time.monotonic() + wait_s
                for i in [*workers, self.coordinator_id]:
                    if i in self.children:
                        self.wait_exit(i, max(0.0, deadline - time.monotonic()))
            self._terminate(workers)
            if self.coordinator_id in self.children:
                self._terminate([self.coordinator_id])
            if self.recorder_id in self.children:
                self._terminate([self.recorder_id])
        finally:
            self.kill_all()
            try:
                close_session(self.session, self._decls)
            except Exception:
                pass
            self.session = None
            self._decls = []
            for c in self.children.values():
                if c.reader is not None:
                    c.reader.join(timeout=2)
        return self.problems()

    def losses(self) -> list[str]:
        """Workers and the recorder that died on their own (the run may still be complete without them)."""
        out = []
        for c in self.children.values():
            if c.role == "coordinator":
                continue
            for rc in c.lost:
                out.append(f"{c.node_id} ({c.role}) exited with status {rc} (restarted)")
            rc = c.returncode
            if rc not in (None, 0) and not c.signalled:
                out.append(f"{c.node_id} ({c.role}) exited with status {rc}")
        return out

    def problems(self) -> list[str]:
        out = []
        for c in self.children.values():
            rc = c.returncode
            if rc not in (None, 0) and not c.signalled:
                out.append(f"{c.node_id} ({c.role}) exited with status {rc}; last lines:\n{c.tail(15)}")
            elif c.signalled and rc not in (None, 0, -signal.SIGTERM, -signal.SIGKILL):
                out.append(f"{c.node_id} ({c.role}) exited with status {rc} after a signal; last lines:\n{c.tail(15)}")
        return out

    def __enter__(self):
        try:
            return self.start()
        except BaseException:
            self.stop(wait_s=0, grace_s=min(self.grace_s, 3.0))
            raise

    def __exit__(self, exc_type, exc, tb):
        if exc_type is Interrupted:  # the user wants out: a short grace, the recorder still finishes
            self.stop(wait_s=0, grace_s=min(self.grace_s, 3.0))
        else:
            self.stop()
        return False
