"""A run across two hosts: `kust run --listen tcp/10.231.0.1:PORT --workers-per-role expander=0
--remote-workers expander=1` on this host, and the expander it plans started, with the command it prints,
on a second host — a network namespace joined to this one by a veth pair (10.231.0.1/30 here,
10.231.0.2/30 there). The run ends with exit 0 and the tours of `kust tour grow`, and every expansion and
final-stage result in the recording comes from the remote expander. Skipped where `ip netns` is not
permitted (it needs root)."""

from __future__ import annotations

import json
import os
import shlex
import socket
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from swarmproc import KustRun, descendants, write_bush_profile

import messages as M
from kust.tour.config import load_profile
from kust.tour.stages import grow
from nodes.tools import load

HOST_ADDR, NS_ADDR = "10.231.0.1", "10.231.0.2"
WAIT_S = 150



def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


@pytest.fixture
def second_host():
    """A network namespace (the second host) and a veth pair: HOST_ADDR here, NS_ADDR there. Removed after."""
    tag = uuid.uuid4().hex[:6]
    ns, here, there = f"kust-xh-{tag}", f"kxh{tag}a", f"kxh{tag}b"
    try:
        probe = _ip("netns", "add", ns, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"ip netns is not usable here: {exc}")
    if probe.returncode != 0:
        pytest.skip(f"ip netns add is not permitted here (root needed): {probe.stderr.strip()}")
    try:
        if HOST_ADDR in _ip("-4", "-o", "addr", "show").stdout:
            pytest.skip(f"{HOST_ADDR} is already configured on this host (another run of this test?)")
        _ip("link", "add", here, "type", "veth", "peer", "name", there)
        _ip("link", "set", there, "netns", ns)
        _ip("addr", "add", f"{HOST_ADDR}/30", "dev", here)
        _ip("link", "set", here, "up")
        _ip("netns", "exec", ns, "ip", "addr", "add", f"{NS_ADDR}/30", "dev", there)
        _ip("netns", "exec", ns, "ip", "link", "set", there, "up")
        _ip("netns", "exec", ns, "ip", "link", "set", "lo", "up")
        yield ns
    finally:
        _ip("netns", "del", ns, check=False)  # takes its end of the pair, and with it the pair
        _ip("link", "del", here, check=False)


def _free_port(addr: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((addr, 0))
        return s.getsockname()[1]


def test_a_run_with_its_expander_on_another_host(tmp_path, second_host):
    prof = write_bush_profile(tmp_path / "cross.toml", name="cross-host-test", until="bush", workers=1, top=None)
    ref = grow(load_profile(str(prof)).bush)
    out = tmp_path / "out"
    endpoint = f"tcp/{HOST_ADDR}:{_free_port(HOST_ADDR)}"
    run = KustRun(["--profile", str(prof), "--out", str(out), "--listen", endpoint, "--workers-per-role", "expander=0",
                   "--remote-workers", "expander=1"], cwd=tmp_path)
    remote = None
    try:
        assert run.wait_line(lambda line: line.strip().startswith("kust node expander "), timeout=60), run.output
        printed = next(line.strip() for line in run.lines if line.strip().startswith("kust node expander "))
        argv = shlex.split(printed)
        assert argv[argv.index("--connect") + 1] == endpoint and argv[argv.index("--id") + 1] == "remote-expander-1"
        auth = Path(argv[argv.index("--auth") + 1])
        assert auth.parent == out / "remote" and oct(auth.stat().st_mode & 0o777) == "0o600"
        assert json.loads(auth.read_text())["user"] == "remote-expander-1" and "identities" not in json.loads(auth.read_text())
        # the printed command, on the other host (its only way to the coordinator is the veth pair)
        remote = subprocess.Popen(["ip", "netns", "exec", second_host, sys.executable, "-m", "kust", *argv[1:]], cwd=tmp_path,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                                  env={**os.environ, "NUMBA_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"})
        rc = run.wait(WAIT_S)
        remote_out = remote.communicate(timeout=60)[0]
        assert rc == 0, run.output + "\n--- remote expander ---\n" + remote_out
        assert remote.returncode == 0, remote_out
    finally:
        if remote is not None and remote.poll() is None:
            for p in descendants(remote.pid) | {remote.pid}:
                try:
                    os.kill(p, 9)
                except OSError:
                    pass
            remote.wait(10)
        run.kill_everything()
    # the tours of kust tour grow
    doc = json.loads((out / "bush.json").read_text())
    assert [(s["kind"], s["stage"], s["digest"]) for s in doc["stages"]] == [(s.kind, s.stage, s.digest) for s in ref.summaries]
    assert [b["tour"] for b in doc["best"]] == [t.to_tour().to_dict() for t in ref.tours] and ref.tours
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] and summary["workers"]["expander"] == 0 and summary["listen"] == [endpoint]
    assert summary["remote_workers"] == {"remote-expander-1": "expander"}
    # every expansion and final-stage result in the recording came from the other host
    rec = load(out / "run.mcap")
    by_kind = {}
    for t in rec.messages(M.Task):
        by_kind.setdefault(t.kind, set()).add(t.worker_id)
    assert by_kind["expand"] == {"remote-expander-1"} and by_kind["finish"] == {"remote-expander-1"}, by_kind
    results = [r for r in rec.messages(M.TaskResult) if r.worker_id == "remote-expander-1"]
    assert len(results) == sum(s.n_tasks for s in ref.summaries if s.kind != "screen"), len(results)
    assert any(c.node_id == "remote-expander-1" and c.alive for c in rec.messages(M.LivelinessChange))
