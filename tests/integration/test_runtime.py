"""The node runtime as a process: `kust node` arguments, sockets only on loopback, clean exits."""

import os
import signal
import subprocess
import sys

import messages as M


def _listening_addresses(pid: int) -> list[str]:
    """Local addresses of the LISTEN TCP sockets the process holds (from /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for table in ("tcp", "tcp6"):
        try:
            rows = open(f"/proc/{pid}/net/{table}").read().splitlines()[1:]
        except FileNotFoundError:
            continue
        for row in rows:
            cols = row.split()
            if cols[3] == "0A" and cols[9] in inodes:  # state LISTEN
                out.append(f"{table}:{cols[1]}")
    return out


def _hex_ip(addr: str) -> str:
    ip = addr.split(":")[1]
    return ".".join(str(int(ip[i:i + 2], 16)) for i in (6, 4, 2, 0)) if len(ip) == 8 else ip


def test_nodes_listen_only_where_told(harness):
    h = harness
    co = h.node("coordinator", "--mode", "router", "--listen", h.endpoint, node_id="coordinator",
                options={"stage1": {"max_bodies": 2}})
    h.open("client", connect=[h.endpoint], proc=co)
    alive = h.collect_alive()
    assert alive.wait_for(lambda it: "coordinator" in h.alive_ids(it), 30, co), co.log
    scr = h.node("screener", "--mode", "client", "--connect", h.endpoint, node_id="scr-1",
                 env={"NUMBA_NUM_THREADS": "1"})
    assert alive.wait_for(lambda it: "scr-1" in h.alive_ids(it), 120, scr), scr.log
    listening = _listening_addresses(co.proc.pid)
    assert listening and all(a.startswith("tcp:") and _hex_ip(a) == "127.0.0.1" for a in listening), listening
    assert int(listening[0].split(":")[2], 16) == h.port
    assert _listening_addresses(scr.proc.pid) == []  # a client opens no listening socket at all


def test_peer_without_listen_opens_no_listening_socket(harness):
    h = harness
    h.open("router", listen=[h.endpoint])
    p = h.node("screener", "--connect", h.endpoint, node_id="peer-1", env={"NUMBA_NUM_THREADS": "1"})  # mode peer
    alive = h.collect_alive()
    assert alive.wait_for(lambda it: "peer-1" in h.alive_ids(it), 120, p), p.log
    assert _listening_addresses(p.proc.pid) == []


def test_kust_node_rejects_bad_arguments(tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "kust", "node", *args], capture_output=True, text=True, timeout=60)

    r = run("screener")
    assert r.returncode == 2 and "run id" in r.stderr
    r = run("screener", "--run", "a/b")
    assert r.returncode == 2 and "run_id" in r.stderr
    r = run("nosuchrole", "--run", "r1")
    assert r.returncode == 2 and "invalid choice" in r.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[node]\ncolour = 1\n")
    r = run("screener", "--run", "r1", "--config", str(bad))
    assert r.returncode == 2 and "colour" in r.stderr
    r = run("coordinator", "--run", "r1", "--set", 'stage1={"vinf_max_kms": -1}', "--listen", "tcp/127.0.0.1:0")
    assert r.returncode == 1 and "vinf_max_kms" in r.stderr  # the role refuses its config and says why


def test_sigint_is_a_clean_shutdown_with_a_last_status(harness):
    h = harness
    h.open("router", listen=[h.endpoint])
    status = h.collect(f"kust/{h.run_id}/status/*")
    alive = h.collect_alive()
    p = h.node("screener", "--mode", "client", "--connect", h.endpoint, node_id="scr-int", env={"NUMBA_NUM_THREADS": "1"})
    assert alive.wait_for(lambda it: "scr-int" in h.alive_ids(it), 120, p), p.log
    p.signal(signal.SIGINT)
    assert p.wait(30) == 0, p.log
    assert alive.wait_for(lambda it: "scr-int" not in h.alive_ids(it), 10)
    assert status.wait_for(lambda it: any(M.decode(x[2]).state == "stopped" for x in it), 10)
    assert p.wait_log(lambda log: "[scr-int]" in log and "signal SIGINT" in log), p.log
