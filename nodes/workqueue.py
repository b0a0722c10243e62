"""The coordinator's work queue: a pure state machine (no zenoh, no clock of its own).

Every task is in one of four states::

    pending --assign--> assigned --complete--> done
       ^                   |  \\--fail (retries left)--> pending
       |                   |   \\-fail (no retries)----> failed
       +--worker lost / lease expired (re-issues left)-+-> failed (when none are left)

Rules that make "nothing counted twice, nothing lost" hold:

- A task id is completed at most once. The first result for a task id wins, whichever attempt or worker
  sent it (tasks are pure functions of their parameters, so every attempt gives the same result); later
  results for it are reported as duplicates and must be ignored by the caller.
- A result is accepted even from a worker whose lease was withdrawn (it was slow, not wrong), and even for a
  task that was given up: the work is done, so the task is done.
- A failure (the worker raised) counts only if it comes from the attempt that currently holds the task;
  a failure from an older attempt is stale and changes nothing.
- A task goes back to the queue when its holder's liveliness disappears or its lease expires, at most
  ``max_reissues`` times; it is retried after a failure at most ``max_failures - 1`` times.
- ``finished`` is true when no task is pending or assigned; ``complete_ok`` when every task is done.

Defences against a worker that takes work and never delivers (all optional, off by default here; the
coordinator turns them on):

- ``require_live``: work goes only to a worker whose liveliness token is known (``worker_alive``);
- ``max_held``: a worker holds at most this many tasks at once;
- a task's re-issue budget is charged at most once per worker: one worker losing the same task again
  and again (a grabber, or a worker that crashes on it) cannot use up the budget meant for distinct
  failures; each loss is a strike against the worker, and after ``max_strikes`` it gets no more work;
- a result that fails the content checks (``invalid``) is a strike against its worker, not a failure
  of the task: junk answers cannot give a task up;
- ``stalled(now, after_s)``: tasks remain and no worker that may get work has been live for ``after_s``.

Time is passed in by the caller (seconds on any monotonic clock), so the machine is deterministic and
testable without waiting.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import dataclass, field

PENDING = "pending"
ASSIGNED = "assigned"
DONE = "done"
FAILED = "failed"


@dataclass(frozen=True)
class TaskSpec:
    """What to compute: a pure function of ``params``, identified by ``task_id``."""

    task_id: str
    kind: str
    stage: int = 0
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Assignment:
    """One attempt at a task, given to one worker until ``expires_at`` (unless renewed)."""

    task_id: str
    kind: str
    stage: int
    attempt: int
    worker_id: str
    lease_s: float
    params: dict
    expires_at: float


@dataclass
class _Entry:
    spec: TaskSpec
    state: str = PENDING
    attempt: int = 0
    """Number of assignments so far (the current attempt's number while assigned)."""
    worker_id: str = ""
    expires_at: float = 0.0
    failures: int = 0
    reissues: int = 0
    errors: list = field(default_factory=list)
    done_by: str = ""
    done_attempt: int = 0
    issued: set = field(default_factory=set)
    """(worker_id, attempt) of every assignment made: only those may complete the task."""
    charged: set = field(default_factory=set)
    """Workers whose loss of this task has been charged to its re-issue budget."""


@dataclass(frozen=True)
class Outcome:
    """What an event did. ``status`` is one of the strings documented on each method."""

    status: str
    task_id: str
    attempt: int = 0
    detail: str = ""


class WorkQueue:
    """Pending/assigned/done bookkeeping for one set of tasks.

    lease_s: how long an assignment stays valid without renewal (seconds);
    max_failures: how many worker exceptions a task may produce before it is given up (>= 1);
    max_reissues: how many times a task may be re-queued because its worker vanished or its lease
    expired before it is given up (>= 0).
    """

    def __init__(self, specs=(), *, lease_s: float = 60.0, max_failures: int = 3, max_reissues: int = 5,
                 require_live: bool = False, max_held: int | None = None, max_strikes: int | None = None):
        if not lease_s > 0:
            raise ValueError(f"lease_s: expected a positive number of seconds, got {lease_s!r}")
        if int(max_failures) < 1:
            raise ValueError(f"max_failures: expected >= 1, got {max_failures!r}")
        if int(max_reissues) < 0:
            raise ValueError(f"max_reissues: expected >= 0, got {max_reissues!r}")
        self.lease_s = float(lease_s)
        self.max_failures = int(max_failures)
        self.max_reissues = int(max_reissues)
        self._tasks: OrderedDict[str, _Entry] = OrderedDict()
        self._pending: deque[str] = deque()
        self._assigned: dict[str, _Entry] = {}  # task id -> entry, for every task in state ASSIGNED
        self._n_pending = 0  # tasks in state PENDING (the deque may also hold ids completed meanwhile)
        self.n_reissued = 0
        self.n_failures = 0
        self.n_duplicates = 0
        self.n_stale = 0
        if max_held is not None and int(max_held) < 1:
            raise ValueError(f"max_held: expected >= 1, got {max_held!r}")
        if max_strikes is not None and int(max_strikes) < 1:
            raise ValueError(f"max_strikes: expected >= 1, got {max_strikes!r}")
        self.require_live = bool(require_live)
        self.max_held = None if max_held is None else int(max_held)
        self.max_strikes = None if max_strikes is None else int(max_strikes)
        self.live: set[str] = set()
        self.strikes: dict[str, int] = {}
        self._last_live_at = None
        for spec in specs:
            self.add(spec)

    # ---------------------------------------------------------------- building
    def add(self, spec: TaskSpec) -> None:
        """Add a task (pending). Raises ValueError on a task id that is already known."""
        if not isinstance(spec, TaskSpec):
            raise TypeError(f"expected a TaskSpec, got {type(spec).__name__}")
        if not spec.task_id:
            raise ValueError("task_id: expected a non-empty id, got ''")
        if spec.task_id in self._tasks:
            raise ValueError(f"task_id: {spec.task_id!r} is already in the queue")
        self._tasks[spec.task_id] = _Entry(spec)
        self._pending.append(spec.task_id)
        self._n_pending += 1

    def release(self, task_ids) -> None:
        """Drop the params of done tasks (a closed stage's inputs, no longer needed): a long run's queue
        then holds ids and states, not every stage's branches."""
        for tid in task_ids:
            e = self._tasks.get(tid)
            if e is not None and e.state == DONE and e.spec.params:
                e.spec = TaskSpec(e.spec.task_id, e.spec.kind, e.spec.stage, {})

    # ---------------------------------------------------------------- queries
    def __len__(self) -> int:
        return len(self._tasks)

    def __contains__(self, task_id) -> bool:
        return task_id in self._tasks

    def spec(self, task_id: str) -> TaskSpec:
        return self._tasks[task_id].spec

    def state(self, task_id: str) -> str:
        return self._tasks[task_id].state

    def holder(self, task_id: str) -> str:
        """The worker holding an assigned task ('' when it is not assigned)."""
        e = self._tasks[task_id]
        return e.worker_id if e.state == ASSIGNED else ""

    def barred(self, worker_id: str) -> bool:
        """True when the worker has lost ``max_strikes`` tasks and gets no more work."""
        return self.max_strikes is not None and self.strikes.get(worker_id, 0) >= self.max_strikes

    def eligible(self, worker_id: str) -> bool:
        """May this worker be given a task now (live when required, not barred, below ``max_held``)?"""
        if self.require_live and worker_id not in self.live:
            return False
        if self.barred(worker_id):
            return False
        return self.max_held is None or len(self.held_by(worker_id)) < self.max_held

    def stalled(self, now: float, after_s: float) -> bool:
        """Tasks remain, and for ``after_s`` seconds no live worker that may get work was known (the clock
        starts at the first call). Pure query; the caller decides to fail the run."""
        if self.finished:
            self._last_live_at = now
            return False
        if any(not self.barred(w) for w in self.live) or self._last_live_at is None:
            self._last_live_at = now
            return False
        return now - self._last_live_at >= after_s

    def worker_alive(self, worker_id: str, now: float | None = None) -> None:
        """The worker's liveliness token appeared."""
        self.live.add(worker_id)
        if now is not None and not self.barred(worker_id):
            self._last_live_at = now

    def held_by(self, worker_id: str) -> list[str]:
        return [tid for tid, e in self._assigned.items() if e.worker_id == worker_id]

    def count(self, state: str) -> int:
        if state == ASSIGNED:
            return len(self._assigned)
        return sum(1 for e in self._tasks.values() if e.state == state)

    @property
    def n_pending(self) -> int:
        return self._n_pending

    @property
    def n_assigned(self) -> int:
        return self.count(ASSIGNED)

    @property
    def n_done(self) -> int:
        return self.count(DONE)

    @property
    def n_failed(self) -> int:
        return self.count(FAILED)

    @property
    def finished(self) -> bool:
        """No task is pending or assigned: nothing more will happen."""
        return not self._assigned and self._n_pending == 0

    @property
    def complete_ok(self) -> bool:
        """Every task is done."""
        return all(e.state == DONE for e in self._tasks.values())

    def errors(self, task_id: str) -> list:
        return list(self._tasks[task_id].errors)

    def failed_tasks(self) -> list[str]:
        return [tid for tid, e in self._tasks.items() if e.state == FAILED]

    def next_expiry(self):
        """The earliest lease expiry among assigned tasks (None when nothing is assigned)."""
        return min((e.expires_at for e in self._assigned.values()), default=None)

    def summary(self) -> dict:
        return {
            "n_tasks": len(self._tasks),
            "pending": self.n_pending,
            "assigned": self.n_assigned,
            "done": self.n_done,
            "failed": self.n_failed,
            "n_reissued": self.n_reissued,
            "n_failures": self.n_failures,
            "n_duplicates": self.n_duplicates,
            "n_stale": self.n_stale,
        }

    # ---------------------------------------------------------------- events
    def assign(self, worker_id: str, now: float, lease_s: float | None = None) -> Assignment | None:
        """Give the next pending task to ``worker_id``; None when nothing is pending."""
        if not worker_id:
            raise ValueError("worker_id: expected a non-empty id, got ''")
        if not self.eligible(worker_id):
            return None
        while self._pending:
            tid = self._pending.popleft()
            e = self._tasks[tid]
            if e.state != PENDING:  # completed by a late result while it waited
                continue
            lease = self.lease_s if lease_s is None else float(lease_s)
            e.state = ASSIGNED
            self._n_pending -= 1
            self._assigned[tid] = e
            e.attempt += 1
            e.worker_id = worker_id
            e.issued.add((worker_id, e.attempt))
            e.expires_at = now + lease
            s = e.spec
            return Assignment(s.task_id, s.kind, s.stage, e.attempt, worker_id, lease, s.params, e.expires_at)
        return None

    def renew(self, task_id: str, worker_id: str, now: float) -> bool:
        """Extend the lease of ``task_id`` if ``worker_id`` holds it (a heartbeat). True when renewed."""
        e = self._tasks.get(task_id)
        if e is None or e.state != ASSIGNED or e.worker_id != worker_id:
            return False
        e.expires_at = now + self.lease_s
        return True

    def complete(self, task_id: str, worker_id: str, attempt: int) -> Outcome:
        """A result arrived. Status: 'accepted' (count it), 'duplicate' (already done: ignore it),
        'unknown' (no such task, or an attempt never issued to that worker: ignore it)."""
        e = self._tasks.get(task_id)
        if e is None:
            return Outcome("unknown", task_id, attempt)
        if e.state == DONE:
            self.n_duplicates += 1
            return Outcome("duplicate", task_id, attempt, f"already done by {e.done_by} (attempt {e.done_attempt})")
        if (worker_id, attempt) not in e.issued:
            return Outcome("unknown", task_id, attempt, f"attempt {attempt} was never issued to {worker_id}")
        late = e.state != ASSIGNED or e.worker_id != worker_id or e.attempt != attempt
        self._assigned.pop(task_id, None)
        if e.state == PENDING:
            self._n_pending -= 1
        e.state = DONE
        e.done_by = worker_id
        e.done_attempt = int(attempt)
        e.worker_id = ""
        return Outcome("accepted", task_id, attempt, "late" if late else "")

    def _current_attempt(self, task_id: str, worker_id: str, attempt: int):
        """(entry, None) when ``attempt`` by ``worker_id`` is the task's current one; else (entry or None,
        the 'unknown' / 'duplicate' / 'stale' outcome), counted."""
        e = self._tasks.get(task_id)
        if e is None:
            return None, Outcome("unknown", task_id, attempt)
        if e.state == DONE:
            self.n_duplicates += 1
            return e, Outcome("duplicate", task_id, attempt)
        if e.state != ASSIGNED or e.worker_id != worker_id or e.attempt != attempt:
            self.n_stale += 1
            return e, Outcome("stale", task_id, attempt, f"current attempt is {e.attempt} held by {e.worker_id or 'nobody'}")
        return e, None

    def fail(self, task_id: str, worker_id: str, attempt: int, error: str = "") -> Outcome:
        """The worker raised. Status: 'retry' (back in the queue), 'gave_up' (failed for good),
        'stale' (not the current attempt: ignored), 'duplicate' (already done), 'unknown'."""
        e, early = self._current_attempt(task_id, worker_id, attempt)
        if early is not None:
            return early
        self.n_failures += 1
        self._assigned.pop(task_id, None)
        e.failures += 1
        e.errors.append(f"attempt {attempt} on {worker_id}: {error}")
        e.worker_id = ""
        if e.failures >= self.max_failures:
            e.state = FAILED
            return Outcome("gave_up", task_id, attempt, f"{e.failures} failure(s)")
        e.state = PENDING
        self._n_pending += 1
        self._pending.appendleft(task_id)
        return Outcome("retry", task_id, attempt, f"{e.failures} failure(s)")

    def invalid(self, task_id: str, worker_id: str, attempt: int, error: str = "") -> Outcome:
        """The worker's result failed the content checks. The task goes back to the queue ('retry') without
        charging its failure budget, and the worker gets a strike: otherwise a fake worker answering with
        junk (without authentication anyone may, under any id) would get the same task back at once and
        give it up after ``max_failures`` answers. 'stale', 'duplicate', 'unknown' as for :meth:`fail`."""
        e, early = self._current_attempt(task_id, worker_id, attempt)
        if early is not None:
            return early
        self._assigned.pop(task_id, None)
        e.errors.append(f"attempt {attempt} on {worker_id}: {error}")
        e.worker_id = ""
        self.strikes[worker_id] = self.strikes.get(worker_id, 0) + 1
        e.state = PENDING
        self._n_pending += 1
        self._pending.appendleft(task_id)
        return Outcome("retry", task_id, attempt, "invalid result")

    def _withdraw(self, e: _Entry, why: str) -> Outcome:
        tid = e.spec.task_id
        attempt = e.attempt
        worker = e.worker_id
        self._assigned.pop(tid, None)
        e.errors.append(f"attempt {attempt} on {worker}: {why}")
        e.worker_id = ""
        self.strikes[worker] = self.strikes.get(worker, 0) + 1
        charge = worker not in e.charged
        if charge and e.reissues >= self.max_reissues:
            e.state = FAILED
            return Outcome("gave_up", tid, attempt, why)
        if charge:
            e.charged.add(worker)
            e.reissues += 1
        self.n_reissued += 1
        e.state = PENDING
        self._n_pending += 1
        self._pending.appendleft(tid)
        return Outcome("reissue", tid, attempt, why)

    def worker_lost(self, worker_id: str) -> list[Outcome]:
        """The worker's liveliness disappeared: its tasks go back to the queue ('reissue') or, out of
        re-issues, are given up ('gave_up')."""
        self.live.discard(worker_id)
        return [self._withdraw(self._tasks[tid], "worker lost") for tid in self.held_by(worker_id)]

    def expire(self, now: float) -> list[Outcome]:
        """Withdraw every assignment whose lease has expired by ``now``."""
        return [self._withdraw(e, "lease expired") for e in list(self._assigned.values()) if e.expires_at <= now]
