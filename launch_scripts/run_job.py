"""The main job behind `kust run`: stage one of the bush on a local swarm, with progress and a summary.

Profiles are TOML files: ``quick`` and ``full`` ship in kust/data/profiles/, any other path is read as
a file. Tables: ``[run]`` (name, workers, description), ``[coordinator]`` (the coordinator's options,
with the grid in ``[coordinator.stage1]``), optionally ``[screener]`` and ``[recorder]``.
"""

from __future__ import annotations

import sys
import time
import tomllib
import uuid
from importlib import resources
from pathlib import Path

import messages as M
from kust.errors import InputError
from kust.tour import screening

from .local_swarm import LocalSwarm, SwarmError

PROFILE_TABLES = {"run", "coordinator", "screener", "recorder"}
RUN_KEYS = {"name", "workers", "description"}


def profile_path(profile: str) -> Path:
    if profile in ("quick", "full"):
        return Path(str(resources.files("kust") / "data" / "profiles" / f"{profile}.toml"))
    p = Path(profile)
    if not p.is_file():
        raise InputError(f"--profile: expected quick, full or a TOML file, got {profile!r} (no such file)")
    return p


def load_profile(profile: str) -> dict:
    """Read and check a profile; returns its tables (the grid resolved with defaults)."""
    path = profile_path(profile)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML: {exc}") from None
    unknown = set(data) - PROFILE_TABLES
    if unknown:
        raise InputError(f"{path}: unknown table(s) {sorted(unknown)} (expected some of {sorted(PROFILE_TABLES)})")
    run = dict(data.get("run", {}))
    if set(run) - RUN_KEYS:
        raise InputError(f"{path}: [run]: unknown key(s) {sorted(set(run) - RUN_KEYS)} (expected some of {sorted(RUN_KEYS)})")
    workers = run.get("workers", 2)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"{path}: [run] workers: expected an integer >= 1, got {workers!r}")
    coord = dict(data.get("coordinator", {}))
    try:
        coord["stage1"] = screening.resolve_grid(coord.get("stage1", {}))
    except InputError as exc:
        raise InputError(f"{path}: [coordinator.stage1]: {exc}") from None
    return {"path": str(path), "name": str(run.get("name", path.stem)), "workers": workers, "coordinator": coord,
            "screener": dict(data.get("screener", {})), "recorder": dict(data.get("recorder", {}))}


class _Progress:
    """One line of progress from the coordinator's heartbeats (tasks done) and the run's messages."""

    def __init__(self, stream, n_tasks: int, enabled: bool, role: str = "screener"):
        self.role = role
        self.stream = stream
        self.n_tasks = n_tasks
        self.enabled = enabled
        self.tty = enabled and hasattr(stream, "isatty") and stream.isatty()
        self.last = None
        self.last_t = 0.0

    def show(self, swarm: LocalSwarm, t0: float, final: bool = False) -> None:
        if not self.enabled:
            return
        payload = swarm.last_status.get(swarm.coordinator_id)
        done = 0
        if payload is not None:
            try:
                done = M.decode(payload, M.NodeStatus).tasks_done
            except M.MessageError:
                pass
        fin = swarm.finished()
        if fin is not None and "done" in fin.summary:
            done = fin.summary["done"]
        alive = sum(1 for i in swarm.worker_ids() if i in swarm.alive)
        what = "stage 1" if self.role == "screener" else "shooting"
        line = f"{what}: {done}/{self.n_tasks} tasks done, {alive} {self.role}(s) alive, {time.monotonic() - t0:.1f} s"
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + line.ljust(72) + ("\n" if final else ""))
            self.stream.flush()
        elif final or (done != self.last and now - self.last_t >= 2.0):
            self.stream.write(line + "\n")
            self.stream.flush()
            self.last_t = now
        self.last = done


def run_job(profile: str = "full", workers: int | None = None, out=None, record=None, run_id: str | None = None,
            quiet: bool = False, verbose: bool = False, stream=None, timeout_s: float = 3600.0, tours=None) -> int:
    """Run stage one on a local swarm (or, with ``tours``, the low-thrust conversion of those tour files on
    shooter nodes); returns the exit code (0: ok, 1: the run failed or a node died)."""
    stream = stream or sys.stdout
    prof = load_profile(profile)
    n_workers = int(workers or prof["workers"])
    run_id = run_id or f"run-{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:4]}"
    try:
        M.Header(run_id=run_id, seq=0, sender="kust-run", send_time_ns=0)
    except M.MessageError:
        raise InputError(f"--run: expected an id without '/', '*', '$', '?', '#' or spaces, got {run_id!r}") from None
    out = Path(out) if out else Path("recordings") / run_id
    out.mkdir(parents=True, exist_ok=True)
    record = Path(record) if record else out / "run.mcap"
    record.parent.mkdir(parents=True, exist_ok=True)
    grid = prof["coordinator"]["stage1"]
    size = screening.grid_size(grid)
    n_tasks = len(screening.make_tasks(grid))
    coord_opts = {**prof["coordinator"], "profile": prof["name"], "out_dir": str(out), "require_recorder": True}
    log_path = out / "nodes.log"
    role = "screener"
    if tours:
        from kust.tour.model import read_tour

        docs = [read_tour(p).to_dict() for p in tours]
        coord_opts["shoot"] = {"tours": docs}
        role, n_tasks, size = "shooter", len(docs), None
        if not quiet:
            stream.write(f"kust run {run_id}: low-thrust conversion of {len(docs)} tour(s) on {n_workers} shooter(s)\n")
            stream.flush()
    elif not quiet:
        stream.write(f"kust run {run_id}: profile {prof['name']} ({prof['path']})\n"
                     f"  stage 1: {size['n_problems']} Lambert problems ({size['n_bodies']} asteroids x "
                     f"{size['n_launch']} launch epochs x {size['n_tof']} times of flight) in {n_tasks} tasks, "
                     f"{n_workers} screener(s)\n")
        stream.flush()
    progress = _Progress(stream, n_tasks, not quiet, role)
    t0 = time.monotonic()
    finished = None
    problems: list[str] = []
    with open(log_path, "w", encoding="utf-8") as log_fh:
        tee = _Tee(log_fh, sys.stderr if verbose else None)
        swarm = LocalSwarm(run_id, workers={role: n_workers}, coordinator_options=coord_opts,
                           worker_options=prof["screener"] if role == "screener" else {}, recorder_out=record, recorder_options=prof["recorder"],
                           log_stream=tee)
        try:
            with swarm:
                deadline = time.monotonic() + timeout_s
                while finished is None and time.monotonic() < deadline:
                    finished = swarm.wait_finished(timeout=0.5)
                    progress.show(swarm, t0)
                progress.show(swarm, t0, final=True)
        except SwarmError as exc:
            problems.append(str(exc))
        except KeyboardInterrupt:
            swarm.stop(wait_s=0)
            stream.write("\ninterrupted\n")
            return 130
        problems += [p for p in swarm.stop() if p not in problems]
    elapsed = time.monotonic() - t0
    return _summary(stream, quiet, run_id, finished, problems, elapsed, n_workers, size, record, log_path)


class _Tee:
    def __init__(self, *streams):
        self.streams = [s for s in streams if s is not None]

    def write(self, text):
        for s in self.streams:
            s.write(text)

    def flush(self):
        for s in self.streams:
            s.flush()


def _summary(stream, quiet, run_id, finished, problems, elapsed, n_workers, size, record, log_path) -> int:
    ok = finished is not None and finished.status == "ok" and not problems
    if quiet and ok:
        return 0
    w = stream.write
    if finished is None:
        w(f"kust run {run_id}: did not finish ({elapsed:.1f} s)\n")
    else:
        s = finished.summary
        shooting = size is None
        what, who = ("shooting", "shooter") if shooting else ("stage 1", "screener")
        w(f"kust run {run_id}: {what} {finished.status} in {elapsed:.1f} s with {n_workers} {who}(s)\n")
        if finished.status == "ok" and shooting:
            for t in s["tasks"]:
                drops = f", dropped {', '.join(t['dropped'])}" if t["dropped"] else ""
                mass = f"{t['final_mass_kg']:.3f} kg" if t["final_mass_kg"] is not None else "-"
                w(f"  {t['task_id']}  K {t['K_before']} -> {t['K']}  {mass}  {'valid' if t['valid'] else 'NOT valid'}{drops}\n")
            if s["best"] is None:
                w("  no tour gave a validated solution\n")
            else:
                w(f"  best              {s['best']}: K = {s['K']}, final mass {s['final_mass_kg']:.3f} kg (validated)\n")
            w(f"  digest            {s['digest']}\n")
        elif finished.status == "ok":
            w(f"  Lambert problems  {s['n_problems']} ({size['n_bodies']} asteroids x {size['n_launch']} launch epochs x {size['n_tof']} tofs)\n")
            w(f"  kept transfers    {s['n_kept']} (shortest tof with |v_inf| <= 4.1 km/s per asteroid and launch epoch; "
              f"{s['n_bodies_reached']} asteroids reached)\n")
            w(f"  tasks             {s['n_tasks']} ({s['n_reissued']} re-issued, {s['n_failures']} failures, {s['n_duplicates']} duplicate results)\n")
            w(f"  digest            {s['digest']}\n")
        else:
            w(f"  {s}\n")
        for name, path in sorted(finished.outputs.items()):
            w(f"  {name:<17} {path}\n")
    w(f"  recording         {record}\n  node logs         {log_path}\n")
    for p in problems:
        w(f"problem: {p}\n")
    stream.flush()
    return 0 if ok else 1
