"""One valid example of every message type, shared by the messages tests (a plain module: the name
`conftest` is taken by other test directories when pytest collects them together)."""

from __future__ import annotations


import messages as m

RUN = "r1"


def examples() -> dict:
    """TYPE -> a valid message of that type (every field set, defaults overridden where they exist)."""
    seq = m.Sequencer(RUN, "coordinator-1")
    task = m.Task(header=seq.header(), task_id="s1-0003", kind="screen", stage=1, attempt=1,
                  worker_id="screener-a", lease_s=30.0, params={"bodies": ["2006QV89"], "mjd": [58676.0, 58686.0]})
    out = [
        m.RunConfig(header=seq.header(), profile="quick", config={"stage1": {"step_days": 10, "vinf_max_kms": 4.1}},
                    versions={"kust": "0.1.0", "eclipse-zenoh": "1.10.2"}),
        m.WorkRequest(header=seq.header(), worker_id="screener-a", role="screener"),
        m.WorkReply(header=seq.header(parent_id="screener-a:4"), status="task", task=task, retry_after_s=0.0),
        task,
        m.TaskResult(header=seq.header(parent_id=task.id), task_id="s1-0003", kind="screen", attempt=1,
                     worker_id="screener-a", elapsed_s=0.25,
                     data={"candidates": [{"body": "2006QV89", "launch_mjd": 58676.0, "arrival_mjd": 58711.0,
                                           "vinf_kms": [1.0, -2.0, 0.5], "vinf_norm_kms": 2.29128784747792}],
                           "n_problems": 9, "blob": b"\x00\x01"}),
        m.TaskFailure(header=seq.header(), task_id="s1-0004", kind="screen", attempt=2, worker_id="screener-b",
                      error="ValueError: expected tof > 0, got -1", traceback="Traceback (most recent call last): ..."),
        m.LaunchCandidate(header=seq.header(), body="2006QV89", launch_mjd=58676.0, arrival_mjd=58711.0,
                          vinf_kms=(1.0, -2.0, 0.5), vinf_norm_kms=2.29128784747792),
        m.Branch(header=seq.header(), stage=2, bodies=("2006QV89", "2000SZ162"), epochs_mjd=(58676.0, 58711.0, 58900.5),
                 launch_vinf_kms=(1.0, -2.0, 0.5), dv_kms=(0.0, 1.5), total_dv_kms=1.5, mass_kg=1400.0, parent="b1-17"),
        m.StageSummary(header=seq.header(), stage=1, n_tasks=12, n_results=12, n_failures=1, n_reissued=1, n_kept=340,
                       digest="0" * 64, best=({"body": "2006QV89", "vinf_norm_kms": 2.29},)),
        m.ShootingStep(header=seq.header(), task_id="shoot-1", phase="continuation", parameter=0.25, iteration=3,
                       residual_norm=1.5e-3, residual_max=1e-3, step_length=0.5, unknowns=(0.1, -0.2, float("inf"))),
        m.ShootingResult(header=seq.header(), task_id="shoot-1", status=0, message="converged", converged=True,
                         iterations=17, data={"final_mass_kg": 1200.5}),
        m.NodeStatus(header=seq.header(), node_id="screener-a", role="screener", state="busy", current_task="s1-0003",
                     tasks_done=4, uptime_s=12.5),
        m.Rejected(header=seq.header(), node_id="coordinator-1", key="kust/r1/results/screener-a",
                   error="kust.TaskResult/1: field 'attempt': expected int, got str 'x'", payload_size=1000,
                   payload_head=b"\x85\xa5_type"),
        m.RunFinished(header=seq.header(), status="ok", summary={"n_kept": 340}, outputs={"stage1": "out/stage1.json"}),
        m.LivelinessChange(header=seq.header(), token="kust/r1/alive/screener/screener-a", alive=False,
                           role="screener", node_id="screener-a"),
    ]
    return {msg.TYPE: msg for msg in out}


