"""Stage one through the launcher: coordinator + screeners + recorder as real processes on loopback.

Proofs: every result arrives once and the MCAP holds every message; `kust inspect --json` reads the
file back and its counts match stage1.json; `kust replay --verify` re-derives the kept set; a worker
killed with SIGKILL while it holds a task changes nothing in stage1.json and the recording shows the
re-issued task; 1 and 2 workers give byte-identical stage1.json.
"""

from __future__ import annotations

import collections
import json
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import pytest

import messages as M
from kust.tour import screening
from launch_scripts.local_swarm import LocalSwarm
from launch_scripts.run_job import load_profile
from nodes.recorder import scan_recording

ROOT = Path(__file__).resolve().parents[2]
PROFILE = ROOT / "launch_scripts" / "stage1_reduced.toml"
TIMEOUT = 240.0


def _options(out_dir):
    prof = load_profile(str(PROFILE))
    return prof, {**prof["coordinator"], "profile": prof["name"], "out_dir": str(out_dir), "require_recorder": True}


def inject_garbage(swarm: LocalSwarm) -> int:
    """Publish malformed and misplaced payloads on the run's keys from the launcher's session;
    returns how many."""
    import zenoh

    run = swarm.run_id
    seq = M.Sequencer(run, "intruder")
    bogus_result = M.TaskResult(header=seq.header(), task_id="no-such-task", kind="stage1.screen", attempt=1,
                                worker_id="intruder", elapsed_s=0.0, data={"candidates": [], "n_problems": 0})
    wrong_place = M.NodeStatus(header=seq.header(), node_id="intruder", role="screener", state="idle")
    items = [
        (f"kust/{run}/results/intruder", b"\x00\x01garbage"),
        (f"kust/{run}/results/intruder", M.encode(wrong_place)),  # a valid message on the wrong key
        (f"kust/{run}/results/intruder", M.encode(bogus_result)),  # well-formed, unknown task
        (f"kust/{run}/failures/intruder", b"\xc1" * 64),
        (f"kust/{run}/status/intruder", b"\x81\xa5_type\xa3bad"),
    ]
    for key, payload in items:
        swarm.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    return len(items)


def run_swarm(tmp: Path, workers: int, kill_first_holder: bool = False, inject: bool = False):
    """One stage-one run; returns (stage1.json bytes, mcap path, the launcher, killed node id)."""
    tmp.mkdir(parents=True, exist_ok=True)
    prof, opts = _options(tmp)
    run_id = f"sys-{uuid.uuid4().hex[:8]}"
    mcap = tmp / "run.mcap"
    first_task = threading.Event()
    holder = []

    def tap(key, sample):
        if not first_task.is_set() and "/tasks/" in key:
            holder.append(key.rsplit("/", 1)[-1])
            first_task.set()

    log = open(tmp / "nodes.log", "w")
    swarm = LocalSwarm(run_id, workers={"screener": workers}, coordinator_options=opts,
                       worker_options=prof["screener"], recorder_out=mcap, log_stream=log)
    killed = None
    swarm.add_tap(tap)  # before start: workers pull tasks as soon as they are alive
    try:
        with swarm:
            if inject:
                inject_garbage(swarm)
            if kill_first_holder:
                assert first_task.wait(TIMEOUT), "no task was ever assigned"
                killed = holder[0]
                swarm.kill(killed)  # SIGKILL while it computes its first task (each takes ~0.5 s)
            fin = swarm.wait_finished(TIMEOUT)
            assert fin is not None, "the run did not finish"
            assert fin.status == "ok", fin.summary
        problems = swarm.stop()
    finally:
        swarm.stop(wait_s=0)
        log.close()
    assert problems == [], problems
    return (tmp / "stage1.json").read_bytes(), mcap, swarm, killed


def read_mcap(path):
    """(topic -> [decoded message]) for every valid message in the file, in file order."""
    by_topic = collections.defaultdict(list)
    for channel, message in scan_recording(str(path)):
        if channel.message_encoding != "msgpack":
            by_topic[channel.topic].append(None)  # a raw rejected payload
            continue
        by_topic[channel.topic].append(M.decode(message.data))
    return by_topic


def of_type(by_topic, cls):
    return [m for msgs in by_topic.values() for m in msgs if isinstance(m, cls)]


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory):
    return run_swarm(tmp_path_factory.mktemp("two-workers"), workers=2)


def test_every_result_arrives_once_and_the_mcap_holds_every_message(undisturbed):
    data, mcap, swarm, _ = undisturbed
    head = json.loads(data)
    tasks_expected = screening.make_tasks(load_profile(str(PROFILE))["coordinator"]["stage1"])
    by_topic = read_mcap(mcap)

    tasks = of_type(by_topic, M.Task)
    results = of_type(by_topic, M.TaskResult)
    assert sorted(t.task_id for t in tasks) == sorted(t.task_id for t in tasks_expected)  # one issue each
    assert sorted(r.task_id for r in results) == sorted(t.task_id for t in tasks_expected)  # one result each
    assert len({r.worker_id for r in results}) == 2  # both screeners worked
    # the launcher's observer saw each topic's messages; the recorder wrote the same number
    for topic in ("config", "tasks", "results", "candidates", "stages", "finished"):
        recorded = sum(len(v) for k, v in by_topic.items() if k.split("/")[2] == topic)
        assert recorded == swarm.counts[topic], topic
    # no sender has a gap in its sequence numbers between its first and last recorded message
    seqs = collections.defaultdict(list)
    for msgs in by_topic.values():
        for m in msgs:
            if m is not None and not isinstance(m, M.LivelinessChange):
                seqs[m.header.sender].append(m.header.seq)
    assert set(seqs) >= {"coordinator", "screener-1", "screener-2"}
    for sender, s in seqs.items():
        s.sort()
        assert s == list(range(s[0], s[-1] + 1)), sender
    # workers start after the recorder: everything they published is there, from their first message
    assert seqs["screener-1"][0] == 0 and seqs["screener-2"][0] == 0
    config = of_type(by_topic, M.RunConfig)[0]
    assert seqs["coordinator"][0] <= config.header.seq  # the coordinator's record starts by RunConfig

    cands = of_type(by_topic, M.LaunchCandidate)
    assert len(cands) == head["n_kept"] == len(head["transfers"])
    assert [c.fields_map() for c in cands] == head["transfers"]
    summary = of_type(by_topic, M.StageSummary)[0]
    assert summary.digest == head["digest"] and summary.n_reissued == 0 and summary.n_results == len(tasks_expected)
    assert not any(k.split("/")[2] == "rejected" for k in by_topic)


def test_kust_inspect_reads_it_back_and_agrees_with_stage1_json(undisturbed):
    data, mcap, _, _ = undisturbed
    head = json.loads(data)
    out = subprocess.run([sys.executable, "-m", "kust", "inspect", "--json", str(mcap)], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    assert rep["finished"] and not rep["truncated"] and rep["rejected"] == 0
    assert rep["n_candidates"] == head["n_kept"]
    stage = rep["stages"][0]
    assert stage["summary"]["digest"] == head["digest"] and stage["summary"]["n_kept"] == head["n_kept"]
    assert stage["tasks"] == stage["tasks_with_result"] == stage["result_messages"]
    assert rep["run_finished"]["summary"]["n_problems"] == head["n_problems"]
    assert rep["counts"]["matches_file"]
    transfers = {json.dumps(t, sort_keys=True) for t in head["transfers"]}
    assert all(json.dumps(b, sort_keys=True) in transfers for b in rep["best_candidates"])
    verify = subprocess.run([sys.executable, "-m", "kust", "replay", "--verify", str(mcap)], capture_output=True,
                            text=True, timeout=120)
    assert verify.returncode == 0, verify.stdout + verify.stderr


def test_one_worker_and_injected_garbage_give_the_same_bytes(undisturbed, tmp_path):
    data, *_ = undisturbed
    data1, mcap, _, _ = run_swarm(tmp_path / "one", workers=1, inject=True)
    assert data1 == data
    by_topic = read_mcap(mcap)
    # the coordinator rejected (and said so) all 5 payloads, which are on keys it reads; the recorder
    # kept the raw bytes of the 4 that are not valid messages for their key on its rejected/raw channels
    rejected = of_type(by_topic, M.Rejected)
    assert len([r for r in rejected if r.node_id == "coordinator"]) == 5, [r.error for r in rejected]
    assert {r.key.rsplit("/", 2)[-2] for r in rejected} == {"results", "failures", "status"}
    raw = [k for k, v in by_topic.items() if "/rejected/raw/" in k for _ in v]
    assert len(raw) == 4  # garbage, wrong type for its key, the \xc1 bytes, the broken map
    assert of_type(by_topic, M.StageSummary)[0].n_results == len(of_type(by_topic, M.Task))


def test_kill_9_of_a_worker_holding_a_task_changes_nothing(undisturbed, tmp_path):
    data, *_ = undisturbed
    data_k, mcap, swarm, killed = run_swarm(tmp_path / "killed", workers=2, kill_first_holder=True)
    assert data_k == data  # byte-identical stage1.json
    by_topic = read_mcap(mcap)
    tasks = of_type(by_topic, M.Task)
    lost = [t for t in tasks if t.worker_id == killed]
    assert lost and lost[0].attempt == 1
    again = [t for t in tasks if t.task_id == lost[0].task_id and t.attempt == 2]
    assert len(again) == 1 and again[0].worker_id != killed  # the re-issue is on record
    results = of_type(by_topic, M.TaskResult)
    assert not any(r.worker_id == killed for r in results)
    assert collections.Counter(r.task_id for r in results) == collections.Counter(t.task_id for t in tasks if t.attempt == 1)
    assert of_type(by_topic, M.StageSummary)[0].n_reissued >= 1
    gone = [c for c in of_type(by_topic, M.LivelinessChange) if c.node_id == killed and not c.alive]
    assert gone, "the recording shows the worker's token going away"


def test_kust_run_with_a_profile_file(tmp_path):
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "kust", "run", "--profile", str(PROFILE), "--workers", "2",
                        "--out", str(out)], capture_output=True, text=True, timeout=TIMEOUT, cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    head, kept = screening.read_stage1(out / "stage1.json")
    assert (out / "run.mcap").stat().st_size > 0 and (out / "nodes.log").stat().st_size > 0
    assert f"kept transfers    {head['n_kept']}" in p.stdout
    assert head["digest"] in p.stdout and "stage 1 ok" in p.stdout


def test_kust_run_rejects_a_bad_profile(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[coordinator.stage1]\nvinf_max_kms = -1\n")
    p = subprocess.run([sys.executable, "-m", "kust", "run", "--profile", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "vinf_max_kms" in p.stderr


@pytest.mark.slow
def test_kust_run_full_grid_stage_one(tmp_path):
    """Stage one of the full profile: the whole grid with the default 2 screeners."""
    out = tmp_path / "full"
    p = subprocess.run([sys.executable, "-m", "kust", "run", "--profile", "full", "--until", "stage1", "--out", str(out)],
                       capture_output=True, text=True, timeout=1800, cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    head, kept = screening.read_stage1(out / "stage1.json")
    assert head["n_problems"] == 1436 * 401 * 9
    assert head["n_kept"] == len(kept) > 0


@pytest.mark.slow
def test_the_readme_main_job_ends_with_a_validated_low_thrust_solution(tmp_path):
    """`kust run --out out` on the shipped defaults: the bush, the conversion of its best tours, a solution
    every GTOC4 rule passes, plots, the report, and a recording that re-derives."""
    import json

    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "kust", "run", "--out", str(out)], capture_output=True, text=True,
                       timeout=1800, cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    summary = json.loads((out / "solution" / "summary.json").read_text())
    assert summary["K"] >= 47
    for name in ("bush.json", "report.html", "summary.json", "plots/trajectory.png", "plots/stage_thrust.png"):
        assert (out / name).is_file(), name
    assert sorted((out / "tours").glob("tour-*.json"))
    v = subprocess.run([sys.executable, "-m", "kust", "validate", str(out / "solution")], capture_output=True, text=True, timeout=600)
    assert v.returncode == 0, v.stdout + v.stderr
    r = subprocess.run([sys.executable, "-m", "kust", "replay", "--verify", str(out / "run.mcap")], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0 and "OK: every decision re-derives" in r.stdout, r.stdout + r.stderr