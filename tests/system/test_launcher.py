"""The launcher reports children that die: at start (with their last log lines) and during a run."""

from __future__ import annotations

import io
import os
import signal
import threading
import uuid

import pytest

from launch_scripts.local_swarm import LocalSwarm, SwarmError

GRID = {"stage1": {"body_stride": 6, "chunk_bodies": 60, "tof_step_days": 2.5}, "retry_after_s": 0.05}  # 4 tasks


def test_a_worker_that_cannot_start_is_reported_with_its_log():
    swarm = LocalSwarm(f"l-{uuid.uuid4().hex[:6]}", workers={"screener": 1}, coordinator_options=GRID,
                       worker_options={"query_timeout_s": "soon"}, log_stream=None)
    with pytest.raises(SwarmError, match=r"screener-1 \(screener\) exited with status 2") as exc:
        with swarm:
            pass
    assert "query_timeout_s: expected a positive number, got 'soon'" in str(exc.value)  # the child's own last line
    assert all(c.returncode is not None for c in swarm.children.values())  # nothing left running


def test_a_worker_killed_by_someone_else_is_reported_and_the_run_still_completes():
    log = io.StringIO()
    swarm = LocalSwarm(f"l-{uuid.uuid4().hex[:6]}", workers={"screener": 2}, coordinator_options=GRID, log_stream=log)
    first = threading.Event()
    holder = []

    def tap(key, sample):
        if "/tasks/" in key and not first.is_set():
            holder.append(key.rsplit("/", 1)[-1])
            first.set()

    swarm.add_tap(tap)
    with swarm:
        assert first.wait(120)
        os.killpg(swarm.children[holder[0]].proc.pid, signal.SIGKILL)  # not through the launcher
        fin = swarm.wait_finished(240)
        assert fin is not None and fin.status == "ok" and fin.summary["n_reissued"] >= 1
    problems = swarm.stop()
    assert len(problems) == 1 and problems[0].startswith(f"{holder[0]} (screener) exited with status -9")
    assert f"[{holder[0]}]" in log.getvalue() and "[coordinator]" in log.getvalue()  # prefixed log lines


def test_a_run_shorter_than_the_start_of_the_last_worker_is_not_a_start_failure():
    # one tiny task: the first worker up may finish the run and leave before the second is up
    tiny = {"stage1": {"bodies": ["1580"], "launch_first_mjd": 59000.0, "launch_last_mjd": 59000.0}, "retry_after_s": 0.05}
    swarm = LocalSwarm(f"l-{uuid.uuid4().hex[:6]}", workers={"screener": 2}, coordinator_options=tiny, log_stream=None,
                       ready_timeout_s=60)
    with swarm:
        fin = swarm.wait_finished(120)
        assert fin is not None and fin.status == "ok"
    assert swarm.stop() == []
    assert all(swarm.children[w].returncode == 0 for w in ("screener-1", "screener-2"))


def test_a_second_run_into_the_same_folder_refuses_unless_forced(tmp_path):
    from kust.errors import InputError
    from launch_scripts.run_job import clear_outputs

    out = tmp_path / "out"
    (out / "solution").mkdir(parents=True)
    (out / "solution" / "summary.json").write_text("{}")
    (out / "run.mcap").write_bytes(b"x")
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match=r"holds the results of an earlier run \(run.mcap, solution\).*--force"):
        clear_outputs(out, False)
    assert (out / "run.mcap").exists()
    clear_outputs(out, True)
    assert not (out / "run.mcap").exists() and not (out / "solution").exists()
    assert (out / "notes.txt").read_text() == "mine"  # what the run did not write is left alone
    clear_outputs(out, False)  # nothing of a run left: no refusal
