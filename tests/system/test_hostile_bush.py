"""The bush pipeline on the swarm against forged results, with real processes on loopback.

The attacker holds a worker's stolen credentials (its own environment, readable by the same user), or,
without authentication, is a fake worker of its own: it asks for work and answers every expansion or final-stage task it gets with a forged result (a
child that does not extend a parent of the task, a body visited twice, a leg beyond the engine, a tour
below 500 kg, a tour that ends no branch of the task), and tries another worker's result key (refused by
the access control). Without authentication, a shooting result is forged in the holder's name (a
trajectory that claims to be valid and does not validate, malformed rows). Each forged result must be
rejected, the run's bush.json and tours must equal `kust tour grow` in one process, and `kust replay
--verify` must say OK, with the rejected results as notes.
"""

from __future__ import annotations

import json
import time

import pytest
import zenoh

import messages as M
from nodes.runtime import close_session, session_config
from swarmproc import BUSH_PROFILE, KustRun, endpoint_and_run, environ, node_pids
from test_bush_swarm import _kust, _reference, _same_as_grow

TIMEOUT = 300
OTHER_BODIES = ("2000SZ162", "2006QV89", "2001GP2")


def _profile(tmp_path, until="bush", extra=""):
    p = tmp_path / "bush.toml"
    text = BUSH_PROFILE.format(name="bush-test", workers=2, until=until, keep=12, stages=3).replace("lease_s = 60.0", "lease_s = 60.0\n" + extra)
    text += "\n[coordinator.shoot]\ntop = 1\n"
    p.write_text(text)
    return p


def _client(endpoint, auth=None, within_s=60.0):
    """A client session, tried again while the coordinator does not listen yet (bounded)."""
    deadline = time.monotonic() + within_s
    while True:
        conf = session_config("client", connect=[endpoint])
        if auth is not None:
            conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": auth["user"], "password": auth["password"]}))
        try:
            return zenoh.open(conf)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _new_body(bodies):
    return next(b for b in OTHER_BODIES if b not in bodies)


def _child(p, leg_days=100.0, dv=0.5):
    """A child of parent ``p`` (a Branch dict) that passes every check except what a forgery then breaks."""
    return {"bodies": p["bodies"] + [_new_body(p["bodies"])], "epochs_mjd": p["epochs_mjd"] + [p["epochs_mjd"][-1] + leg_days],
            "vinf_kms": list(p["vinf_kms"]), "dv_kms": p["dv_kms"] + [dv], "v_arr_kms": p["v_arr_kms"] + [[0.0, 0.0, 0.0]]}


def _not_an_extension(params):
    c = _child(params["parents"][0])
    c["bodies"][0] = _new_body(c["bodies"])
    return [c], "its bodies and fixed epochs are not those of a parent"


def _visited_twice(params):
    c = _child(params["parents"][0])
    c["bodies"][-1] = c["bodies"][0]
    return [c], "visited twice"


def _beyond_the_impulse_limit(params):
    return [_child(params["parents"][0], dv=50.0)], "above"


def _beyond_the_engine(params):
    e = params["expand"]
    return [_child(params["parents"][0], leg_days=e["min_leg_days"], dv=e["max_leg_dv_kms"])], "beyond the engine's capacity"


def _below_500_kg(params):
    return [{"branch": params["branches"][0], "rendezvous_dv_kms": 40.0}], "below 500"


def _not_an_ending(params):
    b = json.loads(json.dumps(params["branches"][0]))
    b["bodies"][0] = _new_body(b["bodies"])
    return [{"branch": b, "rendezvous_dv_kms": 0.1}], "not an ending of a branch"


FORGERIES = {"expand": [_not_an_extension, _visited_twice, _beyond_the_impulse_limit, _beyond_the_engine],
             "finish": [_below_500_kg, _not_an_ending]}
_WHY = {"expand": ("its bodies and fixed epochs are not those of a parent", "visited twice", "above", "beyond the engine's capacity"),
        "finish": ("below 500", "not an ending of a branch")}


def _forged(seq, task, items, worker):
    data = {"task_id": task.task_id, "kind": task.kind, "stage": task.stage, "items": items, "counts": {}}
    return M.TaskResult(header=seq.header(task.id), task_id=task.task_id, kind=task.kind, attempt=task.attempt,
                        worker_id=worker, elapsed_s=0.1, data=data)


@pytest.mark.parametrize("auth", [True, False], ids=["stolen-identity", "no-auth-fake-worker"])
def test_forged_expansion_and_final_stage_results_change_nothing(tmp_path, auth):
    """With authentication, the attacker uses expander-1's own credentials (and cannot publish on
    expander-2's key); without, it is a fake expander `evil-1` with a liveliness token of its own."""
    # the attacker's strikes must not bar expander-1 here; a real expander holds one task at a time, so that
    # the attacker, asking every 20 ms, also gets some of a short final stage's tasks
    prof = _profile(tmp_path, extra="max_strikes = 20\nmax_held = 1")
    ref = _reference(prof)
    out = tmp_path / "out"
    run = KustRun(["--profile", str(prof), "--out", str(out), *([] if auth else ["--no-auth"])], cwd=tmp_path)
    sessions, sent = [], []
    try:
        deadline = time.monotonic() + 120
        while not {"coordinator", "expander-1"} <= set(node_pids(run.proc.pid)) and time.monotonic() < deadline:
            time.sleep(0.2)  # the launcher starts its nodes
        endpoint, run_id = endpoint_and_run(run.proc.pid)
        if auth:
            me = "expander-1"
            s = _client(endpoint, json.loads(environ(node_pids(run.proc.pid)[me])["KUST_AUTH"]))
        else:
            me = "evil-1"
            s = _client(endpoint)
        sessions.append(s)
        if not auth:
            token = s.liveliness().declare_token(f"kust/{run_id}/alive/expander/{me}")  # noqa: F841 (kept alive)
        seq = M.Sequencer(run_id, me, start=10**6)
        mine = s.declare_publisher(f"kust/{run_id}/results/{me}", congestion_control=zenoh.CongestionControl.BLOCK)
        other = s.declare_publisher(f"kust/{run_id}/results/expander-2", congestion_control=zenoh.CongestionControl.BLOCK)
        nxt = {k: 0 for k in FORGERIES}  # the next forgery of each kind (cycled)
        used = {k: set() for k in FORGERIES}
        deadline = time.monotonic() + TIMEOUT
        while any(len(used[k]) < len(v) for k, v in FORGERIES.items()) and run.proc.poll() is None and time.monotonic() < deadline:
            req = M.WorkRequest(header=seq.header(), worker_id=me, role="expander")
            for r in s.get(f"kust/{run_id}/work/expander", payload=M.encode(req), timeout=2.0):
                reply = M.decode(r.ok.payload.to_bytes()) if r.ok is not None else None
                if reply is None or reply.status != "task":
                    continue
                t = reply.task
                i = nxt[t.kind] % len(FORGERIES[t.kind])
                nxt[t.kind] += 1
                used[t.kind].add(i)
                items, why = FORGERIES[t.kind][i](t.params)
                if auth:  # another worker's result key first: the router refuses it
                    other.put(M.encode(_forged(M.Sequencer(run_id, "expander-2", start=10**6), t, items, "expander-2")))
                mine.put(M.encode(_forged(seq, t, items, me)))
                sent.append((t.task_id, why))
                time.sleep(0.1)  # the task goes back to the front of the queue: let a real expander take it
            time.sleep(0.02)  # the attacker's own pace
        rc = run.wait(TIMEOUT)
    finally:
        for x in sessions:
            close_session(x)
        run.kill_everything()
    assert rc == 0, run.output
    kinds = {k for k in FORGERIES for _, why in sent if why in _WHY[k]}
    assert kinds == set(FORGERIES), (sent, run.output)  # forged expansions and forged final stages
    _same_as_grow(out, ref)
    if auth:
        assert "results/expander-2" not in (out / "nodes.log").read_text(), "a result on another worker's key got through"
    rv = _kust("replay", str(out / "run.mcap"), "--verify", cwd=tmp_path)
    assert rv.returncode == 0 and "OK: every decision re-derives" in rv.stdout, rv.stdout + rv.stderr
    notes = [line for line in rv.stdout.splitlines() if "has invalid data" in line]
    assert len(notes) == len(sent), rv.stdout  # each forged result rejected, none accepted
    for why in {w for _, w in sent}:
        assert any(why in line for line in notes), (why, rv.stdout)


def _claims_valid(params):
    tour = params["tour"]
    bodies = [e["body"] for e in tour["events"]]
    rows = [[tour["launch"]["mjd"] + 10.0 * i] + [1.0e8] * 6 + [1500.0, 0.0, 0.0, 0.0] for i in range(3)]
    data = {"converged": True, "K": len(bodies), "rows": rows, "dropped": [], "validation": {"ok": True},
            "summary": {"format": "kust.solution/1", "K": len(bodies), "events": [{"body": b} for b in bodies]}}
    return data, "valid"


def _malformed_rows(params):
    data, _ = _claims_valid(params)
    data["rows"] = [[1.0, 2.0]]
    return data, "rows: expected a finite"


def test_forged_shooting_results_change_nothing(tmp_path):
    """Without authentication, anyone sees the Task messages: a shooting task is answered at once in its
    holder's name, first with a trajectory that claims to be valid and does not validate, then (its
    re-issue) with malformed rows. Both are rejected; the solution is the one of the real shooters."""
    prof = _profile(tmp_path, until="solution")
    ref = _reference(prof)
    out = tmp_path / "out"
    run = KustRun(["--profile", str(prof), "--out", str(out), "--no-auth"], cwd=tmp_path)
    sessions, sent = [], []
    forgeries = [_claims_valid, _malformed_rows]
    try:
        deadline = time.monotonic() + 120
        while "coordinator" not in node_pids(run.proc.pid) and time.monotonic() < deadline:
            time.sleep(0.2)  # the launcher starts its nodes
        endpoint, run_id = endpoint_and_run(run.proc.pid)
        s = _client(endpoint)
        sessions.append(s)

        def on_task(sample):
            try:
                t = M.decode(sample.payload.to_bytes(), M.Task)
            except M.MessageError:
                return
            if t.kind != "shoot" or not forgeries:
                return
            data, why = forgeries.pop(0)(t.params)
            seq = M.Sequencer(run_id, t.worker_id, start=10**6)
            s.put(f"kust/{run_id}/results/{t.worker_id}", M.encode(M.TaskResult(
                header=seq.header(t.id), task_id=t.task_id, kind=t.kind, attempt=t.attempt, worker_id=t.worker_id,
                elapsed_s=0.1, data=data)), congestion_control=zenoh.CongestionControl.BLOCK)
            sent.append((t.task_id, t.attempt, why))

        s.declare_subscriber(f"kust/{run_id}/tasks/*", on_task)
        rc = run.wait(TIMEOUT)
    finally:
        for x in sessions:
            close_session(x)
        run.kill_everything()
    assert rc == 0, run.output
    assert len(sent) >= 1, run.output
    _same_as_grow(out, ref)
    assert (out / "solution" / "summary.json").exists(), run.output
    val = _kust("validate", str(out / "solution"), cwd=tmp_path)
    assert val.returncode == 0, val.stdout + val.stderr
    rv = _kust("replay", str(out / "run.mcap"), "--verify", cwd=tmp_path)
    assert rv.returncode == 0 and "OK: every decision re-derives" in rv.stdout, rv.stdout + rv.stderr
    notes = [line for line in rv.stdout.splitlines() if "has invalid data" in line]
    assert len(notes) == len(sent), rv.stdout
    for _, _, why in sent:
        assert any(why in line for line in notes), (why, rv.stdout)


# ---------------------------------------------------------------------------------------------------------
# Forgeries only a re-solve catches: made-up impulses (zero, or negative), which would win their stage as the
# cheapest, and withheld children. The checks solve the last legs of every child and tour again and expand a
# deterministic sample of each task's parents again (kust.tour.recheck).


@pytest.fixture(scope="module")
def first_expansion(tmp_path_factory):
    """The run plan of the small profile with stage one done here, its first expansion task open."""
    from kust.pipeline import RunPlan
    from kust.tour.config import load_profile
    from kust.tour.stages import KINDS, task_from_dict

    plan = RunPlan(load_profile(str(_profile(tmp_path_factory.mktemp("plan")))).bush, None)
    step = plan.step
    values = {}
    for tid, params in step.tasks:
        res = KINDS[step.kind].run_task(task_from_dict(params))
        problems, values[tid] = plan.check(tid, json.loads(json.dumps(res.as_dict())))
        assert not problems, problems
    plan.complete(values)
    assert plan.step.kind == "expand"
    return plan


def test_a_child_with_made_up_zero_impulses_is_refused(first_expansion):
    plan = first_expansion
    tid, params = plan.step.tasks[0]
    c = _child(params["parents"][0], dv=0.0)
    c["dv_kms"] = [0.0] * len(c["dv_kms"])
    c["vinf_kms"] = [0.0, 0.0, 0.0]
    problems, _ = plan.check(tid, {"task_id": tid, "kind": "expand", "stage": plan.step.stage, "items": [c], "counts": {}})
    assert problems


def test_a_tour_with_a_negative_rendezvous_impulse_is_refused(first_expansion):
    from kust.tour.finish import CompleteTour
    from kust.tour.stages import KINDS, FinishTask, StageResult, task_from_dict

    tid, params = first_expansion.step.tasks[0]
    et = task_from_dict(params)
    task = FinishTask("s002-f0000", et.stage, et.parents, first_expansion.bush.cfg.finish, et.expand, et.capacity, True)
    tour = CompleteTour(et.parents[0], -5.0)
    assert tour.final_mass_kg > 1500.0  # more than the spacecraft's initial mass
    problems = KINDS["finish"].check_result(task, StageResult(task.task_id, "finish", task.stage, (tour,)))
    assert problems and "rendezvous impulse -5.0" in problems[0]


def test_a_result_withholding_children_is_refused_and_the_honest_one_accepted(first_expansion):
    from kust.tour.stages import KINDS, task_from_dict

    plan = first_expansion
    tid, params = plan.step.tasks[0]
    honest = KINDS["expand"].run_task(task_from_dict(params)).as_dict()
    assert honest["items"]
    problems, _ = plan.check(tid, json.loads(json.dumps(honest)))
    assert problems == []
    problems, _ = plan.check(tid, {**honest, "items": []})
    assert problems and "not in the result" in problems[0]
    shifted = json.loads(json.dumps(honest))
    shifted["items"][0]["dv_kms"][-1] *= 0.5  # a cheaper impulse than its arcs need
    problems, _ = plan.check(tid, shifted)
    assert problems and "its arcs need" in " ".join(problems)
