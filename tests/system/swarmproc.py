"""Helpers for system tests that run `kust run` as a process: its output line by line, the processes it
started (its descendants, from /proc), signals to it."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def write_profile(path: Path, extra: str = "", stride: int = 6, tof_step: float = 2.5, chunk: int = 60, workers: int = 2) -> Path:
    path.write_text(f"""[run]
name = "test"
workers = {workers}
until = "stage1"

[coordinator]
retry_after_s = 0.05
{extra}

[coordinator.stage1]
body_stride = {stride}
chunk_bodies = {chunk}
tof_step_days = {tof_step}
""")
    return path


def descendants(pid: int) -> set[int]:
    """Every live process whose chain of parents reaches ``pid`` (zombies excluded)."""
    parent, state = {}, {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                text = fh.read()
        except OSError:
            continue
        rest = text[text.rindex(")") + 2:].split()
        state[int(d)], parent[int(d)] = rest[0], int(rest[1])
    out = set()
    for p in parent:
        q = p
        for _ in range(64):
            q = parent.get(q, 0)
            if q == pid:
                if state[p] != "Z":
                    out.add(p)
                break
            if q <= 1:
                break
    return out


def alive(pids) -> set[int]:
    left = set()
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as fh:
                if fh.read().rsplit(")", 1)[1].split()[0] != "Z":
                    left.add(p)
        except OSError:
            pass
    return left


BUSH_PROFILE = """[run]
name = "{name}"
workers = {workers}
until = "{until}"

[coordinator]
lease_s = 60.0
retry_after_s = 0.05

[coordinator.stage1]
launch_first_mjd = 59000.0
launch_last_mjd = 59120.0
launch_step_days = 20.0
body_stride = 3
chunk_bodies = 100

[coordinator.prune]
keep = {keep}
max_stages = {stages}

[coordinator.expand]
parents_per_task = 3

[coordinator.finish]
late_days = 3652.5
n_targets = 3
"""


def write_bush_profile(path: Path, name: str = "bush-test", until: str = "solution", workers: int = 2, keep: int = 12,
                       stages: int = 3, top: int | None = 1) -> Path:
    """A small bush profile (every 3rd asteroid, 7 launch dates, B = ``keep``, ``stages`` expansions) for
    system tests of the whole pipeline; ``top`` tours converted when ``until`` is "solution"."""
    text = BUSH_PROFILE.format(name=name, until=until, workers=workers, keep=keep, stages=stages)
    if top is not None:
        text += f"\n[coordinator.shoot]\ntop = {top}\n"
    path.write_text(text)
    return path


class KustRun:
    """`python -m kust run ARGS` in its own process group; stdout lines in a queue."""

    def __init__(self, args, cwd, env=None):
        self.proc = subprocess.Popen([sys.executable, "-m", "kust", "run", *args], cwd=cwd, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1, start_new_session=True,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
        self.lines: list[str] = []
        self._q: queue.Queue = queue.Queue()
        self._t = threading.Thread(target=self._pump, daemon=True)
        self._t.start()

    def _pump(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            self._q.put(line)

    def wait_line(self, predicate, timeout=120.0) -> bool:
        deadline = time.monotonic() + timeout
        if any(predicate(line) for line in self.lines):
            return True
        while time.monotonic() < deadline:
            try:
                line = self._q.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None and self._q.empty():
                    return any(predicate(x) for x in self.lines)
                continue
            if predicate(line):
                return True
        return False

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def wait(self, timeout):
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def kill_everything(self):
        """Test clean-up: SIGKILL the launcher and whatever it left (each child has its own group)."""
        for p in descendants(self.proc.pid) | {self.proc.pid}:
            try:
                os.kill(p, 9)
            except OSError:
                pass
        self.wait(10)


def cmdline(pid: int) -> list[str]:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return [a.decode() for a in fh.read().split(b"\0") if a]
    except OSError:
        return []


def environ(pid: int) -> dict:
    try:
        with open(f"/proc/{pid}/environ", "rb") as fh:
            items = [a.decode(errors="replace") for a in fh.read().split(b"\0") if a]
    except OSError:
        return {}
    return dict(i.split("=", 1) for i in items if "=" in i)


def node_pids(launcher_pid: int) -> dict:
    """node id -> pid of every `kust node` the launcher started (what `ps` shows anyone on the host)."""
    out = {}
    for p in descendants(launcher_pid):
        argv = cmdline(p)
        if "node" in argv and "--id" in argv:
            out[argv[argv.index("--id") + 1]] = p
    return out


def endpoint_and_run(launcher_pid: int):
    """The coordinator's endpoint and the run id, read from its command line as any local user can."""
    argv = cmdline(node_pids(launcher_pid)["coordinator"])
    return argv[argv.index("--listen") + 1], argv[argv.index("--run") + 1]


def result_line(output: str, name: str) -> str:
    for line in output.splitlines():
        if line.strip().startswith(name):
            return line.split()[-1]
    return ""
