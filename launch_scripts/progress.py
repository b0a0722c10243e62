"""Progress of a `kust run` on the terminal: a line per closed stage, and a status line with the open
stage, branches kept, the best tour and mass so far, workers alive and busy, tasks per second, the
continuation parameter of each shooting task, elapsed and estimated time left.

On a terminal the status line is redrawn in place by rich (``rich.live``); otherwise (a pipe, a log file)
it is a plain line at most every few seconds when something changed. ``enabled=False`` (``--quiet``)
prints nothing. The numbers come from the run's own messages, seen by the launcher's observer session:
the coordinator's StageSummary and NodeStatus, the workers' NodeStatus and the shooters' ShootingStep.
"""

from __future__ import annotations

import time
from collections import deque

import messages as M

PLAIN_EVERY_S = 5.0


def format_stage(msg) -> str:
    """One line for a closed stage of a bush run (its StageSummary)."""
    d = msg.detail
    mass = d.get("best_mass_kg") or 0.0
    if msg.kind == "shoot":
        return f"shooting: {msg.n_kept} of {msg.n_tasks} tour(s) converted and validated"
    if msg.kind == "finish":
        best = f"best tour K {d.get('best_K')}, {mass:.1f} kg" if msg.n_kept else "no complete tour yet"
        return f"stage {msg.stage:3d} finish: {d.get('n_parents', 0):5d} late branches -> {d.get('n_children', 0):5d} tours; {best}"
    if msg.kind == "screen":
        return f"stage   1 screen: {msg.n_kept} first-stage branches kept, {d.get('n_launch_dates')} launch dates"
    n_children = d.get("n_passing", {}).get("n_optimized", 0)
    return (f"stage {msg.stage:3d} expand: {d.get('n_parents', 0):5d} parents -> {n_children:6d} children -> "
            f"{msg.n_kept:5d} kept; K {d.get('best_K')}, best mass {mass:.1f} kg, "
            f"{d.get('n_launch_dates')} launch dates")


class Progress:
    """Fed by :meth:`on_sample` (a tap on the run's messages, zenoh's thread) and drawn by :meth:`show`
    (the launcher's loop). ``what``: 'stage 1', 'shooting' or 'bush'; ``n_tasks``: the tasks of a
    single-stage run; ``max_stages``: the bush's expansion stages at most (for the estimate)."""

    def __init__(self, stream, n_tasks: int, enabled: bool, what: str = "stage 1", max_stages: int = 0):
        self.stream = stream
        self.n_tasks = n_tasks
        self.enabled = enabled
        self.what = what
        self.max_stages = max_stages
        self.tty = enabled and hasattr(stream, "isatty") and stream.isatty()
        self.coordinator_id = ""
        self.stage_lines: deque = deque()  # lines of closed stages, not yet printed
        self.shooting: dict = {}  # task id -> (continuation stage, parameter)
        self.shooters: dict = {}  # task id -> the shooter whose steps were seen last
        self.busy: dict = {}  # node id -> current task ('' when idle)
        self.open_stage = ""
        self.kept = None
        self.best = ""
        self.expansions_done = 0
        self.t_bush_end = None
        self.rate: deque = deque(maxlen=40)  # (time, tasks done)
        self.last_line = ""
        self.last_t = 0.0
        self._live = None

    # ------------------------------------------------------------------ messages
    def on_sample(self, key: str, sample) -> None:
        topic = key.split("/")[2] if key.count("/") >= 2 else ""
        if topic not in ("stages", "shooting", "status"):
            return
        try:
            payload = sample.payload.to_bytes()
            if topic == "status":
                msg = M.decode(payload, M.NodeStatus)
                if msg.node_id != self.coordinator_id and msg.role not in ("recorder", "launcher"):
                    self.busy[msg.node_id] = msg.current_task if msg.state == "busy" else ""
            elif topic == "stages":
                msg = M.decode(payload, M.StageSummary)
                if msg.header.sender == self.coordinator_id and msg.detail:
                    self._stage_closed(msg)
            elif key.endswith("/steps"):
                msg = M.decode(payload, M.ShootingStep)
                self.shooting[msg.task_id] = (msg.phase, msg.parameter)
                if self.shooters.get(msg.task_id) != msg.header.sender:  # a task starts, or starts again elsewhere
                    self.shooters[msg.task_id] = msg.header.sender
                    self.stage_lines.append(f"shooting: {msg.task_id} on {msg.header.sender} ({msg.phase} {msg.parameter:.3g})")
        except (M.MessageError, TypeError, ValueError, KeyError):  # progress only: what we cannot read is skipped
            pass

    def _stage_closed(self, msg) -> None:
        self.stage_lines.append(format_stage(msg))
        d = msg.detail
        self.kept = msg.n_kept
        if msg.kind == "expand":
            self.expansions_done += 1
            self.open_stage = f"stage {msg.stage} finish / {msg.stage + 1} expand"
        elif msg.kind == "finish":
            if msg.n_kept:
                self.best = f"best tour K {d.get('best_K')} {d.get('best_mass_kg') or 0:.1f} kg"
            self.open_stage = f"stage {msg.stage + 1} expand"
        elif msg.kind == "screen":
            self.open_stage = "stage 2 expand"
        elif msg.kind == "shoot":
            self.open_stage = "done"

    # ------------------------------------------------------------------ drawing
    def status_line(self, swarm, t0: float) -> tuple[str, int]:
        payload = swarm.last_status.get(swarm.coordinator_id)
        done = 0
        if payload is not None:
            try:
                done = M.decode(payload, M.NodeStatus).tasks_done
            except M.MessageError:
                pass
        now = time.monotonic()
        self.rate.append((now, done))
        (ta, da), (tb, db) = self.rate[0], self.rate[-1]
        per_s = (db - da) / (tb - ta) if tb > ta else 0.0
        alive = sum(1 for i in [*swarm.worker_ids(), *swarm.remote_ids()] if i in swarm.alive)
        busy = sum(1 for i, t in self.busy.items() if t and i in swarm.alive)
        elapsed = now - t0
        parts = []
        if self.what == "bush":
            if self.shooting:
                parts.append("shooting " + ", ".join(f"{t[:9]} {ph} {par:.3g}" for t, (ph, par) in sorted(self.shooting.items())))
                if self.t_bush_end is None:
                    self.t_bush_end = elapsed
            else:
                parts.append(self.open_stage or "stage 1 screen")
                if self.kept is not None:
                    parts.append(f"{self.kept} kept")
            if self.best:
                parts.append(self.best)
        else:
            parts.append(f"{self.what}: {done}/{self.n_tasks} tasks done")
        parts.append(f"{alive} workers alive, {busy} busy")
        parts.append(f"{done} tasks, {per_s:.1f}/s")
        left = self._estimate(elapsed, done)
        parts.append(f"{elapsed:.0f} s" + (f", ~{left:.0f} s left" if left is not None else ""))
        return " | ".join(parts), done

    def _estimate(self, elapsed: float, done: int):
        """Time left: of a single-stage run from its task rate; of the bush from the expansion stages
        left at the pace so far (an upper bound: the bush may end sooner); none while shooting."""
        if self.what != "bush":
            return elapsed * (self.n_tasks - done) / done if done else None
        if self.shooting or not self.expansions_done or not self.max_stages:
            return None
        return elapsed / self.expansions_done * max(0, self.max_stages - self.expansions_done)

    def show(self, swarm, t0: float, final: bool = False) -> None:
        if not self.enabled:
            return
        line, _ = self.status_line(swarm, t0)
        if self.tty:
            self._show_live(line, final)
            return
        while self.stage_lines:
            self.stream.write(self.stage_lines.popleft() + "\n")
        now = time.monotonic()
        if final or (line.split(" | ")[:-2] != self.last_line.split(" | ")[:-2] and now - self.last_t >= PLAIN_EVERY_S):
            self.stream.write(line + "\n")
            self.last_t = now
            self.last_line = line
        self.stream.flush()

    def _show_live(self, line: str, final: bool) -> None:
        from rich.console import Console
        from rich.live import Live
        from rich.text import Text

        if self._live is None:
            self._live = Live(Text(line), console=Console(file=self.stream), refresh_per_second=4, transient=False)
            self._live.start()
        while self.stage_lines:
            self._live.console.print(self.stage_lines.popleft(), highlight=False)
        self._live.update(Text(line))
        if final:
            self._live.stop()
            self._live = None

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None
