"""A run spread over separately started `kust node` processes (as on several machines, here on
loopback), configured by launch_scripts/multi_machine.toml; and the shipped quick profile."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import zenoh

from kust.tour import screening
from launch_scripts.local_swarm import free_port

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "launch_scripts" / "multi_machine.toml"


class Proc:
    def __init__(self, argv):
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  start_new_session=True, env={**os.environ, "NUMBA_NUM_THREADS": "1"})
        self.lines = []
        threading.Thread(target=lambda: self.lines.extend(self.p.stdout), daemon=True).start()

    def stop(self):
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGTERM)
            try:
                self.p.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait()


def _client_config(endpoint, auth_file=None):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("listen/endpoints", "[]")
    if auth_file is not None:
        doc = json.loads(Path(auth_file).read_text())
        c.insert_json5("transport/auth/usrpwd", json.dumps({"user": doc["user"], "password": doc["password"]}))
    return c


def _alive(endpoint, run_id, want, timeout=120.0, procs=(), auth_file=None):
    c = _client_config(endpoint, auth_file)
    deadline = time.monotonic() + timeout
    while True:
        try:
            s = zenoh.open(c)
            break
        except zenoh.ZError:
            assert time.monotonic() < deadline and all(p.p.poll() is None for p in procs), [p.lines for p in procs]
            time.sleep(0.05)
    try:
        while time.monotonic() < deadline:
            ids = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in s.liveliness().get(f"kust/{run_id}/alive/**", timeout=2) if r.ok}
            if want <= ids:
                return True
            assert all(p.p.poll() is None for p in procs), [p.lines for p in procs]
        return False
    finally:
        s.close()


def test_a_run_from_separately_started_nodes(tmp_path):
    """As docs/security.md shows it: credentials made by `python -m nodes.access`, one 0600 file per node."""
    run_id = f"hand-{uuid.uuid4().hex[:6]}"
    ep = f"tcp/127.0.0.1:{free_port()}"
    creds = tmp_path / "creds"
    made = subprocess.run([sys.executable, "-m", "nodes.access", "--run", run_id, "--node", "co=coordinator", "--node", "rec=recorder",
                           "--node", "w1=screener", "--node", "w2=screener", "--node", "watcher=launcher", "--out", str(creds)],
                          capture_output=True, text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    assert all((p.stat().st_mode & 0o077) == 0 for p in creds.iterdir()) and (creds.stat().st_mode & 0o077) == 0
    auth = lambda nid: ["--auth", str(creds / f"{nid}.auth.json")]
    base = [sys.executable, "-m", "kust", "node"]
    common = ["--config", str(CONFIG), "--run", run_id, "--no-multicast-scouting"]
    grid = json.dumps({"max_bodies": 48, "chunk_bodies": 16})
    procs = []
    try:
        co = Proc(base + ["coordinator", *common, "--id", "co", "--mode", "router", "--listen", ep, *auth("co"),
                          "--set", f"out_dir={tmp_path}", "--set", f"stage1={grid}"])
        procs.append(co)
        assert _alive(ep, run_id, {"co"}, procs=procs, auth_file=creds / "watcher.auth.json")
        try:
            zenoh.open(_client_config(ep)).close()
            raise AssertionError("a session without credentials connected")
        except zenoh.ZError:
            pass
        rec = Proc(base + ["recorder", *common, "--id", "rec", "--mode", "client", "--connect", ep, *auth("rec"),
                           "--set", f"out={tmp_path / 'run.mcap'}"])
        procs.append(rec)
        workers = [Proc(base + ["screener", *common, "--id", f"w{k}", "--mode", "client", "--connect", ep, *auth(f"w{k}")])
                   for k in (1, 2)]
        procs += workers
        assert co.p.wait(240) == 0, "".join(co.lines)  # it ends by itself once the workers have left
        for w in workers:
            assert w.p.wait(60) == 0, "".join(w.lines)
    finally:
        for p in reversed(procs):
            p.stop()
    head, kept = screening.read_stage1(tmp_path / "stage1.json")
    assert head["n_problems"] == 48 * 401 * 9
    expected = screening.merge_stage1(screening.screen(t.params).candidates
                                      for t in screening.make_tasks(screening.resolve_grid({"max_bodies": 48})))
    assert kept == expected
    out = subprocess.run([sys.executable, "-m", "kust", "inspect", "--json", str(tmp_path / "run.mcap")],
                         capture_output=True, text=True, timeout=120)
    rep = json.loads(out.stdout)
    assert rep["n_candidates"] == head["n_kept"] and rep["config"]["profile"] == "multi-machine"


def test_kust_run_quick_profile(tmp_path):
    p = subprocess.run([sys.executable, "-m", "kust", "run", "--profile", "quick", "--until", "stage1", "--workers", "1",
                        "--out", str(tmp_path / "q")], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    head, kept = screening.read_stage1(tmp_path / "q" / "stage1.json")
    assert head["n_problems"] == 180 * 401 * 9 and head["n_kept"] == len(kept)
    assert "profile quick" in p.stdout
