"""The main job behind `kust run`: the bush and the low-thrust conversion on a local swarm, with progress,
a summary and DIR/summary.json.

Profiles are TOML files: ``quick`` and ``full`` ship in kust/data/profiles/, any other path is read as
a file. Tables: ``[run]`` (name, workers, description), ``[coordinator]`` (the coordinator's options,
with the grid in ``[coordinator.stage1]``), optionally ``[screener]`` and ``[recorder]``.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import sys
import time
import uuid
from pathlib import Path

import messages as M
from kust.errors import InputError
from kust.tour import screening
from kust.tour.config import load_profile as load_run_profile

from nodes.options import check_options
from nodes.runtime import check_endpoint

from .local_swarm import Interrupted, LocalSwarm, SwarmError
from .progress import Progress

EXIT_SIGNAL = {signal.SIGINT: 130, signal.SIGTERM: 143}
NODE_TABLES = ("screener", "expander", "shooter", "recorder")


def load_profile(profile: str, until: str | None = None) -> dict:
    """Read and check a profile with kust.tour.config (the one reader: run keys, the bush's typed tables,
    the coordinator's scalars) and the node tables with nodes.options; returns the launcher's view of it."""
    prof = load_run_profile(profile)
    if until is not None:
        prof = dataclasses.replace(prof, until=until)
    path = prof.path
    for table in NODE_TABLES:
        try:
            check_options(table, prof.nodes.get(table, {}), f"{path}: [{table}]")
        except ValueError as exc:
            raise InputError(str(exc)) from None
    coord = {**prof.coordinator_given, "stage1": prof.bush.stage1}
    if prof.until != "stage1":
        coord["bush"] = {k: v for k, v in prof.bush.as_dict().items() if k != "stage1"}
    if prof.until == "solution":
        coord["shoot"] = dict(prof.shoot)
    return {"path": path, "name": prof.name, "workers": prof.workers, "coordinator": coord, "until": prof.until,
            **{t: dict(prof.nodes.get(t, {})) for t in NODE_TABLES}, "max_restarts": prof.max_restarts, "auth": prof.auth}


def run_job(profile: str = "quick", workers: int | None = None, out=None, record=None, run_id: str | None = None,
            quiet: bool = False, verbose: bool = False, stream=None, timeout_s: float = 3600.0, tours=None,
            auth: bool | None = None, until: str | None = None, force: bool = False, resume=None, listen=(),
            workers_per_role=None, remote_workers=None) -> int:
    """Run the profile's pipeline on a local swarm (``until``: stage1, bush or solution, default the
    profile's) — or, with ``tours``, the low-thrust conversion of those tour files on shooter nodes; returns the exit code: 0 the run finished and its result files match the recorded
    digest (lost workers or a lost recorder are reported, not fatal), 1 the run failed, 130/143 stopped by
    SIGINT/SIGTERM (every process of the run stopped, the recording finished).

    ``auth`` (default: the profile's ``[run] auth``, true): per-run credentials and zenoh access control.
    ``resume``: an earlier bush run's folder (or its run.mcap): its settings are taken from its recording,
    the stages it closed are re-derived from it (nodes.resume), the rest runs; ``out`` defaults to
    ``<folder>-resumed`` and may not be the earlier folder.
    ``listen``: endpoints the coordinator listens on as well (``tcp/ADDR:PORT``, for workers on other
    machines); ``workers_per_role``: role -> local worker count, overriding ``workers`` (0: none here);
    ``remote_workers``: role -> how many workers join from elsewhere (identities ``remote-<role>-<k>``, each
    with a 0600 credentials file in DIR/remote/ and the command that starts it printed)."""
    stream = stream or sys.stdout
    prof = load_profile(profile, until)
    if resume is not None:
        prof, out = resumed_profile(prof, Path(resume), out)
    n_workers = int(workers or prof["workers"])
    run_id = run_id or f"run-{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:4]}"
    try:
        M.Header(run_id=run_id, seq=0, sender="kust-run", send_time_ns=0)
    except M.MessageError:
        raise InputError(f"--run: expected an id without '/', '*', '$', '?', '#' or spaces, got {run_id!r}") from None
    out = Path(out) if out else Path("recordings") / run_id
    clear_outputs(out, force, record)
    out.mkdir(parents=True, exist_ok=True)
    record = Path(record) if record else out / "run.mcap"
    record.parent.mkdir(parents=True, exist_ok=True)
    grid = prof["coordinator"]["stage1"]
    size = screening.grid_size(grid)
    n_tasks = len(screening.make_tasks(grid))
    coord_opts = {**prof["coordinator"], "profile": prof["name"], "out_dir": str(out), "require_recorder": True}
    log_path = out / "nodes.log"
    mode = prof["until"]
    roles = {"stage1": ("screener",), "bush": ("screener", "expander"), "solution": ("screener", "expander", "shooter"),
             "tours": ("shooter",)}[mode]
    if tours:
        from kust.tour.model import read_tour

        docs = []
        for p in tours:
            try:
                docs.append(read_tour(p).to_dict())
            except RecursionError:
                raise InputError(f"{p}: expected JSON nested at most a few levels deep") from None
        coord_opts.pop("bush", None)
        coord_opts["shoot"] = {**{k: v for k, v in coord_opts.get("shoot", {}).items() if k != "top"}, "tours": docs}
        mode, roles, n_tasks, size = "tours", ("shooter",), len(docs), None
        if not quiet:
            stream.write(f"kust run {run_id}: low-thrust conversion of {len(docs)} tour(s) on {n_workers} shooter(s)\n")
            stream.flush()
    elif resume is not None and not quiet:
        stream.write(f"kust run {run_id}: resuming the run recorded in {prof['coordinator']['resume_from']} "
                     f"(profile {prof['name']}; its closed stages are re-derived from the recording)\n"
                     f"  {n_workers} worker(s) of each role: {', '.join(roles)}\n")
        stream.flush()
    elif not quiet:
        stream.write(f"kust run {run_id}: profile {prof['name']} ({prof['path']})\n"
                     f"  stage 1: {size['n_problems']} Lambert problems ({size['n_bodies']} asteroids x "
                     f"{size['n_launch']} launch epochs x {size['n_tof']} times of flight) in {n_tasks} tasks\n")
        if mode != "stage1":
            b = prof["coordinator"]["bush"]
            stream.write(f"  then the bush: beam B = {b['prune']['keep']}, up to {b['prune']['max_stages']} stages"
                         + (f"; then the low-thrust conversion of the best {prof['coordinator']['shoot']['top']} tour(s)"
                            if mode == "solution" else "") + "\n")
        per = _local_workers(roles, n_workers, workers_per_role)
        if len(set(per.values())) == 1:
            stream.write(f"  {n_workers} worker(s) of each role: {', '.join(roles)}\n")
        else:
            stream.write(f"  local workers: {', '.join(f'{n} {r}(s)' for r, n in per.items())}\n")
        stream.flush()
    local = _local_workers(roles, n_workers, workers_per_role)
    remote = dict(remote_workers or {})
    for r in remote:
        if r not in roles:
            raise InputError(f"--remote-workers {r}: expected a role of this run ({', '.join(roles)}), got {r!r}")
    for e in listen:
        try:
            check_endpoint("--listen", e)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        if not str(e).startswith("tcp/") or str(e).rsplit(":", 1)[-1] == "0":
            raise InputError(f"--listen {e}: expected tcp/ADDR:PORT with a port the workers can be told "
                             "(TLS across machines: docs/security.md)")
    for r in roles:
        if local[r] == 0 and not remote.get(r):
            _say(stream, quiet, f"  no local {r}: the run waits for {r}s joining from elsewhere (stall_s bounds the wait)")
    role = roles[0] if len(roles) == 1 else "bush"
    what = {"screener": "stage 1", "shooter": "shooting"}.get(role, "bush")
    if mode == "tours":
        size = None
    max_stages = prof["coordinator"]["bush"]["prune"]["max_stages"] if role == "bush" else 0
    progress = Progress(stream, n_tasks, not quiet, what, max_stages)
    t0 = time.monotonic()
    finished = None
    problems: list[str] = []
    interrupted = None
    use_auth = prof["auth"] if auth is None else bool(auth)
    with open(log_path, "w", encoding="utf-8") as log_fh:
        tee = _Tee(log_fh, sys.stderr if verbose else None)
        swarm = LocalSwarm(run_id, workers=local, coordinator_options=coord_opts,
                           worker_options={r: prof[r] for r in roles}, per_role_options=True, recorder_out=record,
                           recorder_options=prof["recorder"], log_stream=tee, max_restarts=prof["max_restarts"], auth=use_auth,
                           listen=tuple(listen), remote_workers=remote)
        if listen:
            remote_commands(swarm, out, stream, quiet)
        swarm.verify = lambda fin: verify_outputs(fin, out, role)
        progress.coordinator_id = swarm.coordinator_id
        swarm.add_tap(progress.on_sample)
        previous = swarm.install_signal_handlers()
        try:
            try:
                with swarm:
                    deadline = time.monotonic() + timeout_s
                    while finished is None and time.monotonic() < deadline:
                        finished = swarm.wait_finished(timeout=0.5)
                        for line in swarm.restart_dead():
                            who = "recorder" if line.startswith(swarm.recorder_id + " ") else "worker"
                            progress.stage_lines.append(f"{who} lost: {line}")
                        progress.show(swarm, t0)
                    progress.show(swarm, t0, final=True)
            except SwarmError as exc:
                problems.append(str(exc))
            except Interrupted as exc:
                interrupted = exc.signum
                swarm.stop(wait_s=0, grace_s=3.0)
            problems += [p for p in swarm.stop() if p not in problems]
        finally:
            progress.close()
            swarm.kill_all()  # whatever happened above, nothing of this run outlives it
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    elapsed = time.monotonic() - t0
    if interrupted is not None:
        name = signal.Signals(interrupted).name
        stream.write(f"\nkust run {run_id}: interrupted by {name} after {elapsed:.1f} s; every process of the run stopped"
                     + "".join(f"\n  recording         {r}" for r in swarm.recordings) + f"\n  node logs         {log_path}\n")
        stream.flush()
        return EXIT_SIGNAL[interrupted]
    losses = swarm.losses()
    problems = [p for p in problems if not any(p.startswith(f"{c.node_id} ({c.role}) exited") for c in swarm.children.values()
                                               if c.role != "coordinator")]
    if swarm.untrusted:
        n = sum(swarm.untrusted.values())
        (key, why), _ = swarm.untrusted.most_common(1)[0]
        _say(stream, quiet, f"ignored {n} message(s) the coordinator did not send (e.g. on {key}: {why})")
    if finished is not None and finished.status == "ok" and not problems:
        problem = verify_outputs(finished, out, role)
        if problem:
            problems.append(problem)
    write_run_summary(out / "summary.json", run_id, prof, mode, finished, problems, elapsed, n_workers, roles, swarm, losses)
    recordings = recording_lines(swarm)
    made = []
    if finished is not None and mode != "stage1":
        more, made = write_plots_and_report(out)
        made += [f"warning: {m}" for m in more]  # the results stand; only their pictures are missing
    rc = _summary(stream, quiet, run_id, finished, problems, elapsed, n_workers, size, recordings, log_path, losses, swarm.restarts)
    for line in made:
        _say(stream, quiet, line)
    return rc


def resumed_profile(prof: dict, resume: Path, out):
    """The launcher's profile for resuming the run recorded in ``resume`` (a folder or its run.mcap)."""
    from nodes.resume import load_recording, run_config

    path = resume if resume.suffix == ".mcap" else resume / "run.mcap"
    try:
        old = run_config(load_recording(str(path)))
    except ValueError as exc:
        raise InputError(f"--resume: {exc}") from None
    out = Path(out) if out else path.parent.with_name(path.parent.name + "-resumed")
    if out.resolve() == path.parent.resolve():
        raise InputError(f"--out: expected another folder than the one resumed from ({out}): its recording is read, not replaced")
    opts = {k: v for k, v in old["node"]["options"].items() if k not in ("out_dir", "resume_from", "require_recorder")}
    opts["resume_from"] = str(path.resolve())
    until = "solution" if old.get("bush") is not None and old.get("shoot") is not None else "bush" if old.get("bush") is not None else "tours"
    return {**prof, "coordinator": opts, "until": until, "name": str(opts.get("profile", prof["name"]))}, out


RUN_OUTPUTS = ("run.mcap", "summary.json", "bush.json", "stage1.json", "report.html", "nodes.log", "solution", "tours", "plots")
"""What a run writes into its folder: a second run into the same folder refuses unless forced."""


def clear_outputs(out: Path, force: bool, record=None) -> None:
    """Refuse (InputError naming the folder and what is there) to run into a folder holding an earlier
    run's results; with ``force``, remove those results first (nothing else in the folder is touched)."""
    import shutil

    there = [n for n in RUN_OUTPUTS if (out / n).exists()]
    if record is not None and Path(record).exists() and Path(record).name not in there:
        there.append(str(record))
    if not there:
        return
    if not force:
        raise InputError(f"{out}: holds the results of an earlier run ({', '.join(there)}); "
                         f"choose another --out or add --force to replace them")
    for n in there:
        p = out / n if "/" not in n else Path(n)
        shutil.rmtree(p) if p.is_dir() else p.unlink()


def write_plots_and_report(out: Path) -> tuple:
    """DIR/plots/*.png and DIR/report.html of a finished run (nodes.plotting, kust.report); returns
    (problems, lines to print). A problem making them is one line and does not touch the run's results."""
    from kust.errors import InputError
    from kust.report import write_report

    from nodes.plotting import plot_run_dir

    try:
        paths = plot_run_dir(out)
        page = write_report(out, plots=False)
    except (InputError, OSError, ValueError) as exc:
        return [f"plots and report not written: {exc}"], []
    return [], [f"  plots             {len(paths)} in {out / 'plots'}", f"  report            {page}"]


def write_run_summary(path: Path, run_id, prof, mode, finished, problems, elapsed, n_workers, roles, swarm, losses) -> None:
    """DIR/summary.json: what the run did (the coordinator's RunFinished summary and outputs), how long it
    took, the messages seen per topic, lost and restarted workers, problems, the workers per role (local
    and planned remote ones) and the recordings (``recordings``: every file in order, see recordings_doc)."""
    doc = {"format": "kust.run/1", "run_id": run_id, "profile": prof["name"], "profile_path": prof["path"], "until": mode,
           "status": finished.status if finished is not None else "did not finish",
           "ok": finished is not None and finished.status == "ok" and not problems, "elapsed_s": round(elapsed, 3),
           "workers_per_role": n_workers, "roles": list(roles), "summary": finished.summary if finished is not None else {},
           "outputs": finished.outputs if finished is not None else {}, "message_counts": dict(sorted(swarm.counts.items())),
           "losses": list(losses), "restarts": list(swarm.restarts), "problems": list(problems),
           "workers": {r: int(n) for r, n in swarm.workers.items()}, "remote_workers": swarm.remote_ids(),
           "listen": list(swarm.listen), "recordings": recordings_doc(swarm)}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=str) + "\n")
    tmp.replace(path)


def _local_workers(roles, n_workers: int, per_role) -> dict:
    """role -> local worker count: ``n_workers`` each, except where ``per_role`` says otherwise."""
    local = {r: n_workers for r in roles}
    for r, n in dict(per_role or {}).items():
        if r not in local:
            raise InputError(f"--workers-per-role {r}={n}: expected a role of this run ({', '.join(roles)}), got {r!r}")
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise InputError(f"--workers-per-role {r}={n}: expected a count >= 0")
        local[r] = n
    return local


def remote_commands(swarm: LocalSwarm, out: Path, stream, quiet: bool) -> list:
    """Credentials for the planned remote workers (DIR/remote/<id>.auth.json, 0600, each its own identity
    only) and the command that starts each of them on another machine; printed, and returned."""
    from nodes import access

    ids = swarm.remote_ids()
    paths = {}
    if swarm.auth:
        if swarm.credentials is None:
            swarm.credentials = access.make_credentials(swarm.run_id, swarm.planned_nodes())
        paths = access.write_auth_files(swarm.credentials, str(out / "remote"), only=ids)
    endpoint = swarm.listen[0]
    cmds = []
    for nid, role in ids.items():
        auth = f" --auth {paths[nid]}" if nid in paths else ""
        cmds.append(f"kust node {role} --run {swarm.run_id} --id {nid} --mode client --connect {endpoint}{auth}")
    _say(stream, quiet, f"  coordinator also listens on {', '.join(swarm.listen)}")
    if cmds:
        _say(stream, quiet, "  remote workers join with (copy each credentials file to its machine only, mode 0600):")
        for c in cmds:
            _say(stream, quiet, f"    {c}")
    elif not quiet:
        _say(stream, quiet, "  no remote workers planned (--remote-workers ROLE=N): with authentication on, none can join")
    return cmds


def recordings_doc(swarm: LocalSwarm) -> list:
    """The recordings of the run in order: path, part (0 the first), whether it ends with the run, and
    the recorder incarnation that wrote it died (``lost``: the file may be truncated)."""
    files = list(swarm.recordings)
    out = []
    for k, path in enumerate(files):
        out.append({"path": str(path), "part": k, "lost": k < len(files) - 1, "continues": str(files[k - 1]) if k else ""})
    if out:
        rec = swarm.children.get(swarm.recorder_id)
        last_lost = rec is not None and rec.returncode not in (None, 0) and not rec.signalled
        out[-1]["lost"] = last_lost
    return out


def recording_lines(swarm: LocalSwarm) -> list:
    """What the summary prints about the recordings, one line each."""
    docs = recordings_doc(swarm)
    if len(docs) == 1:
        return [f"  recording         {docs[0]['path']}" + (" (incomplete: its recorder died)" if docs[0]["lost"] else "")]
    lines = []
    for d in docs:
        what = "from the start" if d["part"] == 0 else "from its recorder's start"
        what += " until its recorder died (may be truncated)" if d["lost"] else " to the end of the run"
        lines.append(f"  recording {d['part']:<7} {d['path']} ({what})")
    return lines


def _say(stream, quiet, line):
    if not quiet:
        stream.write(line + "\n")
        stream.flush()


def verify_outputs(finished, out: Path, role: str) -> str:
    """'' when the run's result files are where this launcher expects them and match the digest the
    coordinator published (and the recorder recorded); else the problem, one line."""
    s = finished.summary
    if role == "screener":
        path = out / "stage1.json"
        if finished.outputs.get("stage1") != str(path):
            return f"RunFinished names {finished.outputs.get('stage1')!r} as stage1, expected {str(path)!r}"
        try:
            head, kept = screening.read_stage1(path)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            return f"{path}: cannot be read back ({exc})"
        digest = screening.stage1_digest(kept)
        if digest != head.get("digest") or digest != s.get("digest"):
            return f"{path}: digest {digest} does not match the recorded digest {s.get('digest')}"
        return ""
    if role == "bush":
        path = out / "bush.json"
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            return f"{path}: cannot be read back ({exc})"
        if finished.outputs.get("bush") != str(path) or len(doc.get("stages", [])) + ("shoot_digest" in s) != s.get("n_stages"):
            return f"{path}: does not hold the {s.get('n_stages')} stage(s) the coordinator reported"
        if s.get("best_tour_K") and not list((out / "tours").glob("tour-*.json")):
            return f"{out / 'tours'}: the coordinator reported complete tours, none is there"
        if "shoot_digest" not in s:
            return ""
    if s.get("best") is None:
        return ""
    path = out / "solution"
    if finished.outputs.get("solution") != str(path) or not (path / "summary.json").is_file():
        return f"{path}: the solution the coordinator reported is not there"
    try:
        json.loads((path / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        return f"{path}/summary.json: cannot be read back ({exc})"
    return ""


def _write_outputs(w, finished) -> None:
    for name, path in sorted(finished.outputs.items()):
        w(f"  {name:<17} {path}\n")


def _write_end(w, stream, recordings, log_path, losses, problems, ok) -> int:
    """The recordings, losses and problems that end every summary; the exit code."""
    _write_recordings(w, recordings, log_path, losses)
    for p in problems:
        w(f"problem: {p}\n")
    stream.flush()
    return 0 if ok else 1


def _shoot_lines(s: dict, best_line: str) -> str:
    """One line per converted tour of a summary, then ``best_line`` (or that none validated)."""
    out = ""
    for t in s["tasks"]:
        drops = f", dropped {', '.join(t['dropped'])}" if t["dropped"] else ""
        mass = f"{t['final_mass_kg']:.3f} kg" if t["final_mass_kg"] is not None else "-"
        out += f"  {t['task_id']}  K {t['K_before']} -> {t['K']}  {mass}  {'valid' if t['valid'] else 'NOT valid'}{drops}\n"
    return out + (best_line or "  no tour gave a validated solution\n")


def _write_bush_summary(stream, run_id, finished, problems, elapsed, n_workers, recordings, log_path, losses, ok) -> int:
    w = stream.write
    s = finished.summary
    w(f"kust run {run_id}: {finished.status} in {elapsed:.1f} s with {n_workers} worker(s) per role, {s['n_stages']} stages\n")
    if s.get("best_tour_K"):
        w(f"  best impulsive tour  K = {s['best_tour_K']}, final mass {s['best_tour_mass_kg']:.3f} kg ({s['n_tours']} tours kept)\n")
    else:
        w("  no complete tour (none kept 500 kg, ended in time and fitted the engine)\n")
    if "shoot_digest" in s:
        w(_shoot_lines(s, f"  low-thrust solution  K = {s['K']}, final mass {s['final_mass_kg']:.3f} kg (validated)\n"
                       if s["best"] is not None else ""))
    w(f"  tasks             {s['n_tasks']} ({s['n_reissued']} re-issued, {s['n_failures']} failures, {s['n_duplicates']} duplicate results)\n")
    w(f"  digest            {s['digest']}\n")
    _write_outputs(w, finished)
    return _write_end(w, stream, recordings, log_path, losses, problems, ok)


def _write_recordings(w, recordings, log_path, losses) -> None:
    for line in recordings:
        w(line + "\n")
    w(f"  node logs         {log_path}\n")
    for p in losses:
        w(f"lost: {p}\n")
    if len(recordings) > 1:
        w(f"note: the recorder was restarted; the run's recording is the {len(recordings)} files above, in order "
          "(what was sent while no recorder was live is in none of them)\n")
    elif any(p.startswith("recorder ") for p in losses):
        w("lost: the recording is incomplete (its recorder died); the result files are complete\n")


class _Tee:
    def __init__(self, *streams):
        self.streams = [s for s in streams if s is not None]

    def write(self, text):
        for s in self.streams:
            s.write(text)

    def flush(self):
        for s in self.streams:
            s.flush()


def _summary(stream, quiet, run_id, finished, problems, elapsed, n_workers, size, recordings, log_path, losses=(), restarts=()) -> int:
    ok = finished is not None and finished.status == "ok" and not problems
    try:
        return _write_summary(stream, quiet, run_id, finished, problems, elapsed, n_workers, size, recordings, log_path, losses, ok)
    except (KeyError, TypeError, ValueError) as exc:  # a summary we cannot print is not a crash
        stream.write(f"kust run {run_id}: {finished.status if finished else 'no result'}; summary not printable ({exc})\n")
        return 0 if ok else 1


def _write_summary(stream, quiet, run_id, finished, problems, elapsed, n_workers, size, recordings, log_path, losses, ok) -> int:
    if quiet and ok:
        return 0
    w = stream.write
    if finished is None:
        w(f"kust run {run_id}: did not finish ({elapsed:.1f} s)\n")
    else:
        s = finished.summary
        if "n_stages" in s and "stages" in s and finished.status == "ok":
            return _write_bush_summary(stream, run_id, finished, problems, elapsed, n_workers, recordings, log_path, losses, ok)
        shooting = size is None
        what, who = ("shooting", "shooter") if shooting else ("stage 1", "screener")
        w(f"kust run {run_id}: {what} {finished.status} in {elapsed:.1f} s with {n_workers} {who}(s)\n")
        if finished.status == "ok" and shooting:
            w(_shoot_lines(s, f"  best              {s['best']}: K = {s['K']}, final mass {s['final_mass_kg']:.3f} kg (validated)\n"
                           if s["best"] is not None else ""))
            w(f"  digest            {s['digest']}\n")
        elif finished.status == "ok":
            w(f"  Lambert problems  {s['n_problems']} ({size['n_bodies']} asteroids x {size['n_launch']} launch epochs x {size['n_tof']} tofs)\n")
            w(f"  kept transfers    {s['n_kept']} (shortest tof with |v_inf| <= 4.1 km/s per asteroid and launch epoch; "
              f"{s['n_bodies_reached']} asteroids reached)\n")
            w(f"  tasks             {s['n_tasks']} ({s['n_reissued']} re-issued, {s['n_failures']} failures, {s['n_duplicates']} duplicate results)\n")
            w(f"  digest            {s['digest']}\n")
        elif "error" in s:
            w(f"  {s['error']}\n")
        else:
            w(f"  {s}\n")
        _write_outputs(w, finished)
    return _write_end(w, stream, recordings, log_path, losses, problems, ok)
