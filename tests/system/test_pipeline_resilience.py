"""The whole pipeline (stage one, the bush, the low-thrust conversion) through real nodes survives losing a
node mid-run: a `kill -9` of the shooter converting the tour, or of the recorder during the bush, ends
with exit 0 and the same best solution and stage digests as an undisturbed run of the same profile; the
loss or restart is in the output; the recordings are readable (`kust replay --verify` on a complete one,
`kust inspect` on the parts a restarted recorder leaves)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from swarmproc import KustRun, node_pids, write_bush_profile

import messages as M
from nodes.tools import load


WORKERS = ["--workers", "1", "--workers-per-role", "shooter=2"]  # two shooters: one can take over the other's tour
WAIT_S = 150  # bound on any one wait; an undisturbed run takes ~15-40 s on 2 shared cores


def _kust(*args, cwd, timeout=WAIT_S):
    return subprocess.run([sys.executable, "-m", "kust", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd)


def _outcome(out: Path) -> dict:
    """What must not change: every stage's kind, number and digest (bush.json), the best solution's K and
    final mass (solution/summary.json), the run's digest."""
    bush = json.loads((out / "bush.json").read_text())
    sol = json.loads((out / "solution" / "summary.json").read_text())
    run = json.loads((out / "summary.json").read_text())
    return {"stages": [(s["kind"], s["stage"], s["digest"]) for s in bush["stages"]], "K": sol["K"],
            "final_mass_kg": sol["final_mass_kg"], "digest": run["summary"]["digest"],
            "shoot_digest": run["summary"]["shoot_digest"]}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """The profile and the outcome of an undisturbed run of it (the reference)."""
    d = tmp_path_factory.mktemp("resilience")
    prof = write_bush_profile(d / "resilience.toml", name="resilience-test", until="solution", workers=1, top=1)
    p = _kust("run", "--profile", prof, "--out", d / "reference", *WORKERS, cwd=d)
    assert p.returncode == 0, p.stdout + p.stderr
    ref = _outcome(d / "reference")
    assert ref["K"] >= 2 and len(ref["stages"]) >= 5, ref
    return prof, ref


def _run(tmp_path, prof, out):
    return KustRun(["--profile", str(prof), "--out", str(out), *WORKERS], cwd=tmp_path)


def test_kill_9_of_the_shooter_converting_a_tour_changes_nothing(tmp_path, setup):
    prof, ref = setup
    out = tmp_path / "out"
    run = _run(tmp_path, prof, out)
    try:
        started = re.compile(r"^shooting: (\S+) on (shooter-\d+) ")  # the first ShootingStep of a task
        assert run.wait_line(lambda line: started.match(line) is not None, timeout=WAIT_S), run.output
        task_id, victim = next(m.groups() for m in map(started.match, run.lines) if m)
        os.kill(node_pids(run.proc.pid)[victim], signal.SIGKILL)
        rc = run.wait(WAIT_S)
        assert rc == 0, run.output
    finally:
        run.kill_everything()
    assert _outcome(out) == ref
    text = run.output
    assert f"worker lost: {victim} (shooter) exited with status -9; restarted (1 of at most 3)" in text, text
    assert f"lost: {victim} (shooter) exited with status -9 (restarted)" in text, text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] and summary["summary"]["n_reissued"] >= 1, summary
    assert any(victim in r for r in summary["restarts"]), summary
    # the recording has the killed attempt and the one that counted, and re-derives
    rec = load(out / "run.mcap")
    attempts = [(t.attempt, t.worker_id) for t in rec.messages(M.Task) if t.task_id == task_id]
    assert attempts[0] == (1, victim) and len(attempts) >= 2, attempts
    results = [r.attempt for r in rec.messages(M.TaskResult) if r.task_id == task_id]
    assert results and min(results) >= 2, results  # the killed attempt never gave a result
    assert {s.header.sender for s in rec.messages(M.ShootingStep) if s.task_id == task_id} >= {victim}
    rv = _kust("replay", out / "run.mcap", "--verify", cwd=tmp_path)
    assert rv.returncode == 0 and "OK: every decision re-derives" in rv.stdout, rv.stdout + rv.stderr


def _contiguous_after_first(rec, sender: str) -> list:
    """The gaps in ``sender``'s header sequence numbers in a recording, from its first message there on."""
    seqs = sorted(e.msg.header.seq for e in rec.entries if e.msg is not None and e.msg.header.sender == sender
                  and not isinstance(e.msg, M.LivelinessChange))
    return [(a, b) for a, b in zip(seqs, seqs[1:]) if b != a + 1]


def test_a_recorder_killed_during_the_bush_is_replaced_on_a_new_file(tmp_path, setup):
    prof, ref = setup
    out = tmp_path / "out"
    run = _run(tmp_path, prof, out)
    try:
        assert run.wait_line(lambda line: line.startswith("stage   2 expand"), timeout=WAIT_S), run.output
        os.kill(node_pids(run.proc.pid)["recorder"], signal.SIGKILL)
        rc = run.wait(WAIT_S)
        assert rc == 0, run.output
    finally:
        run.kill_everything()
    assert _outcome(out) == ref
    first, second = out / "run.mcap", out / "run.1.mcap"
    text = run.output
    assert (f"recorder lost: recorder (recorder) exited with status -9; restarted (1 of at most 3), "
            f"recording from now on to {second}") in text, text
    assert f"recording 0       {first} (from the start until its recorder died (may be truncated))" in text, text
    assert f"recording 1       {second} (from its recorder's start to the end of the run)" in text, text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"], summary
    assert summary["recordings"] == [
        {"path": str(first), "part": 0, "lost": True, "continues": ""},
        {"path": str(second), "part": 1, "lost": False, "continues": str(first)}], summary["recordings"]

    # the first file: readable, with the run's start and no end
    ins = _kust("inspect", first, "--json", cwd=tmp_path)
    assert ins.returncode == 0, ins.stdout + ins.stderr
    rep1 = json.loads(ins.stdout)
    assert not rep1["finished"] and rep1["run_finished"] is None and rep1["messages"] > 0, rep1
    assert rep1["config"] is not None and rep1["config"]["source"] == "RunConfig message", rep1["config"]
    # the second: finished, from its recorder's start to RunFinished, naming the file it continues
    ins = _kust("inspect", second, "--json", cwd=tmp_path)
    assert ins.returncode == 0, ins.stdout + ins.stderr
    rep2 = json.loads(ins.stdout)
    assert rep2["finished"] and not rep2["truncated"], rep2
    assert rep2["run_finished"]["status"] == "ok" and rep2["run_finished"]["summary"]["digest"] == ref["digest"]
    assert rep2["recorder"]["continues"] == str(first) and rep2["recorder"]["part"] == "1", rep2["recorder"]
    assert rep2["config"]["source"] == "kust.run_config metadata", rep2["config"]  # copied from the first file
    assert rep2["counts"]["matches_file"], rep2["counts"]
    rec2 = load(second)
    assert not rec2.messages(M.RunConfig)
    assert rec2.messages(M.StageSummary)[-1].kind == "shoot"
    senders = {e.msg.header.sender for e in rec2.entries if e.msg is not None and not isinstance(e.msg, M.LivelinessChange)}
    assert "coordinator" in senders
    for sender in senders:  # every node's messages, from its first in the second file to its last: nothing missing
        assert _contiguous_after_first(rec2, sender) == [], sender
    # together the two files hold the run: every stage summary but at most one closed while no recorder was live
    rec1 = load(first)
    stages = {(s.kind, s.stage, s.digest) for s in rec1.messages(M.StageSummary) + rec2.messages(M.StageSummary)}
    assert len(set(ref["stages"]) - stages) <= 1, (ref["stages"], stages)
    assert rec2.messages(M.Task) and rec1.messages(M.Task)
    # meanwhile the coordinator held new work back, and handed it out again once the new recorder was live
    log = (out / "nodes.log").read_text()
    assert "no recorder is live: no new work until one is back" in log and "recorder recorder is back after" in log
