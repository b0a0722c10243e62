"""Low-thrust conversion on the swarm: coordinator + two shooters + recorder as real processes on loopback.

Proofs: each tour goes to a shooter (both work at once), every Newton and continuation step of every task is
in the recording, the kept solution is the best validated one and `kust replay --verify` re-derives it; a
shooter killed with SIGKILL mid-conversion has its task re-issued and the run ends with the same solution.
"""

from __future__ import annotations

import threading
import uuid
from pathlib import Path

import pytest

import messages as M
from kust.solution import validate_solution
from kust.tour.cli import example_tours
from kust.tour.model import Event, Tour, read_tour
from launch_scripts.local_swarm import LocalSwarm
from nodes.tools import load, verify

from test_stage1_swarm import of_type, read_mcap  # same directory on sys.path (rootdir layout)

TIMEOUT = 240.0
STRAINED = Tour(59207.70656821053, (Event("2006KY67", 59341.355019034556, "flyby"), Event("163364", 59377.905414098386, "flyby"),
                                    Event("2004JN1", 59599.19593598942, "rendezvous")))


def _tours():
    return [read_tour(example_tours()["lowthrust"]).to_dict(), STRAINED.to_dict()]


def run_shooting(tmp: Path, tours, kill_first_holder=False):
    tmp.mkdir(parents=True, exist_ok=True)
    run_id = f"shoot-{uuid.uuid4().hex[:8]}"
    mcap = tmp / "run.mcap"
    opts = {"profile": "test", "out_dir": str(tmp), "require_recorder": True, "shoot": {"tours": tours}}
    stepping = threading.Event()
    holder = []

    def tap(key, sample):
        if "/tasks/" in key and not holder:
            holder.append(key.rsplit("/", 1)[-1])
        if key.endswith("/steps") and holder:
            stepping.set()

    log = open(tmp / "nodes.log", "w")
    swarm = LocalSwarm(run_id, workers={"shooter": 2}, coordinator_options=opts, recorder_out=mcap, log_stream=log)
    swarm.add_tap(tap)
    killed = None
    try:
        with swarm:
            if kill_first_holder:
                assert stepping.wait(TIMEOUT), "no shooting step was ever published"
                killed = holder[0]
                swarm.kill(killed)  # SIGKILL while it converts
            fin = swarm.wait_finished(TIMEOUT)
            assert fin is not None, "the run did not finish"
        problems = swarm.stop()
    finally:
        swarm.stop(wait_s=0)
        log.close()
    if killed is None:
        assert problems == [], problems
    return fin, mcap, killed


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("shoot")
    fin, mcap, _ = run_shooting(tmp, _tours())
    return tmp, fin, mcap


def test_each_tour_is_converted_and_the_best_validated_solution_is_kept(undisturbed):
    tmp, fin, mcap = undisturbed
    assert fin.status == "ok", fin.summary
    s = fin.summary
    assert s["n_valid"] == 2 and s["K"] == 2
    rows = {t["task_id"]: t for t in s["tasks"]}
    strained = next(t for t in rows.values() if t["K_before"] == 3)
    assert strained["dropped"] == ["2006KY67"] and strained["valid"]
    report = validate_solution(tmp / "solution")
    assert report.ok, report.format()
    assert fin.outputs["solution"] == str(tmp / "solution")


def test_every_step_is_recorded_and_verify_re_derives_the_choice(undisturbed):
    _, fin, mcap = undisturbed
    by_topic = read_mcap(mcap)
    tasks = of_type(by_topic, M.Task)
    # one tour per shooter, at once, when both were up before the first task went out (a shooter still
    # compiling its kernels on a fresh machine may find the other has taken both)
    rec = load(str(mcap))
    first_task = min(e.index for e in rec.entries if isinstance(e.msg, M.Task))
    up = {e.msg.node_id for e in rec.entries if isinstance(e.msg, M.LivelinessChange) and e.msg.alive
          and e.msg.role == "shooter" and e.index < first_task}
    if len(up) == 2:
        assert len({t.worker_id for t in tasks}) == 2
    for t in {t.task_id for t in tasks}:
        steps = [m for m in of_type(by_topic, M.ShootingStep) if m.task_id == t]
        result = [m for m in of_type(by_topic, M.TaskResult) if m.task_id == t][0]
        assert steps, f"no steps of {t}"
        assert {s.phase for s in steps} >= {"eps", "gamma", "s"}
        # every Newton iteration of the result's count was published as a step
        assert sum(1 for s in steps if s.iteration > 0) == result.data["newton_iterations"]
        assert [m for m in of_type(by_topic, M.ShootingResult) if m.task_id == t][0].converged
    v = verify(load(str(mcap)))
    assert v.ok, v.differences
    assert v.facts["best"] == fin.summary["best"]


def test_a_shooter_killed_mid_conversion_changes_nothing(undisturbed, tmp_path):
    tmp0, fin0, _ = undisturbed
    fin, mcap, killed = run_shooting(tmp_path, _tours(), kill_first_holder=True)
    assert killed is not None
    assert fin.status == "ok", fin.summary
    assert fin.summary["digest"] == fin0.summary["digest"]
    assert (tmp_path / "solution" / "trajectory.csv").read_bytes() == (tmp0 / "solution" / "trajectory.csv").read_bytes()
    rec = load(str(mcap))
    v = verify(rec)
    assert v.ok, v.differences
    assert any(c == "worker lost" for items in v.facts["reissued"].values() for c in [i["cause"] for i in items])
