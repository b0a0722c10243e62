"""The pieces of a run spread over machines and of a recorder restart, without a swarm: the planned remote
identities and their rules, the credentials files and the command `kust run --listen` prints, the checks
on the new flags, and the file a replacement recorder writes (it names the file it continues and carries
that file's run config)."""

from __future__ import annotations

import io
import json
import os
import stat
import subprocess
import sys

import pytest

import messages as M
from kust.errors import InputError
from launch_scripts.local_swarm import LocalSwarm
from launch_scripts.run_job import recording_lines, recordings_doc, remote_commands
from nodes import access
from nodes.cli import role_counts
from nodes.recorder import RecordingScan, RunRecorder, scan_recording


def test_role_counts():
    assert role_counts("expander=2, shooter=1", "--remote-workers") == {"expander": 2, "shooter": 1}
    assert role_counts("", "--x") == {}
    for bad in ("expander", "expander=-1", "coordinator=1", "recorder=1", "digger=2", "expander=two"):
        with pytest.raises(InputError, match="--remote-workers: expected ROLE=N"):
            role_counts(bad, "--remote-workers")


def test_remote_identities_are_planned_and_admitted_by_the_rules(tmp_path):
    swarm = LocalSwarm("r1", workers={"screener": 1, "expander": 0}, listen=("tcp/10.231.0.1:7447",),
                       remote_workers={"expander": 2, "shooter": 1}, auth=True, log_stream=None)
    nodes = swarm.planned_nodes()
    assert {k: v for k, v in nodes.items() if k.startswith("remote-")} == {
        "remote-expander-1": "expander", "remote-expander-2": "expander", "remote-shooter-1": "shooter"}
    assert "expander-1" not in nodes and "screener-1" in nodes
    creds = access.make_credentials("r1", nodes)
    acl = access.acl_config("r1", access.auth_doc(creds, "coordinator")["identities"])
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["remote-expander-2-ask"]["key_exprs"] == ["kust/r1/work/expander"]
    assert rules["remote-shooter-1-say"]["key_exprs"][0] == "kust/r1/results/remote-shooter-1"
    assert {"id": "s-remote-expander-1", "usernames": ["remote-expander-1"]} in acl["subjects"]

    stream = io.StringIO()
    cmds = remote_commands(swarm, tmp_path, stream, quiet=False)
    d = tmp_path / "remote"
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    assert sorted(p.name for p in d.iterdir()) == [f"{n}.auth.json" for n in ("remote-expander-1", "remote-expander-2", "remote-shooter-1")]
    for p in d.iterdir():
        doc = json.loads(p.read_text())
        assert stat.S_IMODE(p.stat().st_mode) == 0o600 and "identities" not in doc  # its own identity only
        assert doc["password"] == swarm.credentials.user(doc["user"]).password and doc["run_id"] == "r1"
    assert cmds[0] == (f"kust node expander --run r1 --id remote-expander-1 --mode client --connect tcp/10.231.0.1:7447 "
                       f"--auth {d / 'remote-expander-1.auth.json'}")
    assert "coordinator also listens on tcp/10.231.0.1:7447" in stream.getvalue() and cmds[2] in stream.getvalue()
    # the coordinator's dictionary holds the remote identities with the passwords in their files
    coord = access.auth_doc(swarm.credentials, "coordinator")["identities"]
    assert coord["remote-shooter-1"]["password"] == json.loads((d / "remote-shooter-1.auth.json").read_text())["password"]


def _kust(*args, cwd):
    return subprocess.run([sys.executable, "-m", "kust", *map(str, args)], capture_output=True, text=True, timeout=120, cwd=cwd)


def test_flags_are_checked_before_anything_starts(tmp_path):
    cases = [
        (["run", "--remote-workers", "expander=1"], "--remote-workers: expected --listen tcp/ADDR:PORT too"),
        (["run", "--listen", "tls/10.231.0.1:7447"], "--listen tls/10.231.0.1:7447: expected tcp/ADDR:PORT"),
        (["run", "--listen", "tcp/10.231.0.1:0"], "expected tcp/ADDR:PORT with a port"),
        (["run", "--workers-per-role", "expander=x"], "--workers-per-role: expected ROLE=N"),
        (["run", "--until", "stage1", "--workers-per-role", "shooter=1"], "--workers-per-role shooter=1: expected a role of this run"),
    ]
    for args, text in cases:
        p = _kust(*args, "--out", tmp_path / "o", cwd=tmp_path)
        assert p.returncode == 2 and text in p.stderr, (args, p.stdout, p.stderr)
    assert not (tmp_path / "o" / "nodes.log").exists()


def test_a_node_takes_its_id_from_its_credentials_and_refuses_another_roles(tmp_path):
    creds = access.make_credentials("r1", {"coordinator": "coordinator", "remote-expander-1": "expander"})
    path = access.write_auth_files(creds, str(tmp_path / "remote"), only=["remote-expander-1"])["remote-expander-1"]
    p = _kust("node", "shooter", "--run", "r1", "--connect", "tcp/127.0.0.1:9", "--auth", path, cwd=tmp_path)
    assert p.returncode == 2 and "expected credentials for shooter 'remote-expander-1', got expander 'remote-expander-1'" in p.stderr, p.stderr
    p = _kust("node", "expander", "--run", "r1", "--id", "expander-9", "--connect", "tcp/127.0.0.1:9", "--auth", path, cwd=tmp_path)
    assert p.returncode == 2 and "expected credentials for expander 'expander-9'" in p.stderr, p.stderr


def test_a_replacement_recorder_names_the_file_it_continues_and_copies_its_config(tmp_path):
    first, second = tmp_path / "run.mcap", tmp_path / "run.1.mcap"
    seq = M.Sequencer("r1", "coordinator")
    rec = RunRecorder(str(first), "r1", flush_interval_s=None)
    cfg = M.RunConfig(header=seq.header(), profile="p", config={"stage1": {"body_stride": 3}}, versions={"kust": "x"})
    assert rec.write(M.key(M.RunConfig, "r1"), M.encode(cfg))
    rec.flush()  # and then the recorder dies: no footer, no counts
    rec2 = RunRecorder(str(second), "r1", continues=str(first), part=1)
    rec2.close()
    scan = RecordingScan(str(second))
    list(scan_recording(str(second), scan))
    meta = scan.metadata_named("kust.recording")
    assert meta["part"] == "1" and meta["continues"] == str(first)
    copied = scan.metadata_named("kust.run_config")
    assert copied["copied_from"] == str(first) and json.loads(copied["config"]) == cfg.config and copied["message_id"] == cfg.id
    # a continuation of a file that is not there has no copy, and still records
    rec3 = RunRecorder(str(tmp_path / "run.2.mcap"), "r1", continues=str(tmp_path / "gone.mcap"), part=2)
    rec3.close()
    scan = RecordingScan(str(tmp_path / "run.2.mcap"))
    list(scan_recording(scan.path, scan))
    assert scan.finished and scan.metadata_named("kust.run_config") is None


def test_the_summary_names_every_recording(tmp_path):
    swarm = LocalSwarm("r1", recorder_out=tmp_path / "run.mcap", log_stream=None)
    assert swarm.next_recording() == str(tmp_path / "run.1.mcap")
    (tmp_path / "run.1.mcap").write_bytes(b"")  # a name already taken is skipped
    assert swarm.next_recording() == str(tmp_path / "run.2.mcap")
    assert recording_lines(swarm) == [f"  recording         {tmp_path / 'run.mcap'}"]
    swarm.recordings.append(str(tmp_path / "run.2.mcap"))
    docs = recordings_doc(swarm)
    assert [(d["part"], d["lost"], os.path.basename(d["continues"])) for d in docs] == [(0, True, ""), (1, False, "run.mcap")]
    assert recording_lines(swarm)[1].endswith("run.2.mcap (from its recorder's start to the end of the run)")
