"""TLS with client certificates as ``kust certs`` and ``kust node --tls DIR`` set it up, on real zenoh
sessions on loopback (tls/127.0.0.1, ports chosen at run time, multicast scouting off): who can connect,
and what a node's certificate lets it say when the coordinator's access-control rules name certificate
common names (alone, or together with the run's passwords).

Waiting is on matching status, replies and liveliness with bounded timeouts; a message that must NOT
arrive is checked after a message sent later by the same session did arrive (zenoh keeps order per link).
"""

from __future__ import annotations

import json
import threading
import time

import pytest
import zenoh

from nodes import access
from nodes.runtime import NodeConfig, close_session, free_port, open_session, session_config

RUN = "tls-run"
NODES = {"coordinator": "coordinator", "w1": "screener", "w2": "screener", "recorder": "recorder"}
CONNECT_TIMEOUT = {"connect/timeout_ms": 3000}  # a refused client gives up within seconds


class Box:
    def __init__(self):
        self.items = []
        self.cv = threading.Condition()

    def __call__(self, sample):
        with self.cv:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self.cv.notify_all()

    @property
    def keys(self):
        return [k for k, _ in self.items]

    def wait(self, pred, timeout=10.0):
        deadline = time.monotonic() + timeout
        with self.cv:
            while not pred(self.items):
                if time.monotonic() > deadline:
                    return False
                self.cv.wait(0.05)
        return True


def _matched(pub, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not pub.matching_status.matching:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    """The run's certificates, and a second set from another CA with the same node names."""
    good = tmp_path_factory.mktemp("certs")
    other = tmp_path_factory.mktemp("other-ca")
    access.make_certificates(str(good), NODES, hosts=["127.0.0.1"], days=1)
    access.make_certificates(str(other), NODES, hosts=["127.0.0.1"], days=1)
    return str(good), str(other)


@pytest.fixture
def tls_swarm(certs, monkeypatch, tmp_path):
    """A coordinator session opened by the runtime (``open_session``) listening on tls/127.0.0.1 with
    ``--tls DIR``, and a helper that opens the runtime's client sessions. ``auth=True``: the run's
    passwords as well (the coordinator gets every identity, each client its own auth file)."""
    monkeypatch.delenv(access.ENV_VAR, raising=False)
    good, _ = certs
    ep = f"tls/127.0.0.1:{free_port()}"
    opened = []
    state = {}

    def start(auth=False):
        files = {}
        if auth:
            creds = access.make_credentials(RUN, NODES)
            files = access.write_auth_files(creds, str(tmp_path / "auth"))
        cfg = NodeConfig(role="coordinator", run_id=RUN, node_id="coordinator", mode="router", listen=(ep,),
                         tls_dir=good, auth_file=files.get("coordinator", ""))
        router = open_session(cfg)
        opened.append(router)
        state["files"] = files
        return router

    def client(node_id, tls_dir=None, as_user=None, role="screener"):
        files = state.get("files", {})
        cfg = NodeConfig(role=role, run_id=RUN, node_id=node_id, mode="client", connect=(ep,), tls_dir=tls_dir or good,
                         auth_file=files.get(as_user or node_id, ""), zenoh=dict(CONNECT_TIMEOUT))
        s = open_session(cfg)
        opened.append(s)
        return s

    def raw_client(tls: dict, mode="client"):
        conf = session_config(mode, connect=[ep])
        conf.insert_json5("connect/timeout_ms", "3000")
        for k, v in tls.items():
            conf.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
        s = zenoh.open(conf)
        opened.append(s)
        return s

    yield start, client, raw_client, ep
    for s in reversed(opened):
        close_session(s)


def test_a_node_with_the_runs_certificate_connects_and_exchanges_messages(tls_swarm):
    start, client, _, _ = tls_swarm
    router = start()
    at_router = Box()
    router.declare_subscriber(f"kust/{RUN}/**", at_router)
    w1 = client("w1")
    at_w1 = Box()
    w1.declare_subscriber(f"kust/{RUN}/finished", at_w1)
    pub = w1.declare_publisher(f"kust/{RUN}/results/w1", congestion_control=zenoh.CongestionControl.BLOCK)
    assert _matched(pub)
    pub.put(b"result over tls")
    assert at_router.wait(lambda items: (f"kust/{RUN}/results/w1", b"result over tls") in items)
    # and the other way: the coordinator's RunFinished reaches the worker
    fin = router.declare_publisher(f"kust/{RUN}/finished", congestion_control=zenoh.CongestionControl.BLOCK)
    assert _matched(fin)
    fin.put(b"fin")
    assert at_w1.wait(lambda items: (f"kust/{RUN}/finished", b"fin") in items)


def test_no_certificate_or_one_from_another_ca_cannot_connect(tls_swarm, certs):
    start, client, raw_client, _ = tls_swarm
    good, other = certs
    router = start()
    ca = {"root_ca_certificate": f"{good}/ca.pem"}
    with pytest.raises(zenoh.ZError):
        raw_client(ca)  # trusts the coordinator, shows no certificate of its own
    with pytest.raises(zenoh.ZError):
        client("w1", tls_dir=other)  # another CA's w1: neither side trusts the other
    mixed = {**access.tls_fields(other, "w1"), "root_ca_certificate": f"{good}/ca.pem"}
    with pytest.raises(zenoh.ZError):
        raw_client(mixed)  # trusts the run's CA, but its own certificate is signed by another
    # a peer does not give up when its connection is refused: it must still receive nothing
    lurkers = [raw_client(ca, mode="peer"), raw_client(mixed, mode="peer")]
    seen = Box()
    for s in lurkers:
        s.declare_subscriber(f"kust/{RUN}/**", seen)
    w2 = client("w2")
    got = Box()
    w2.declare_subscriber(f"kust/{RUN}/finished", got)
    fin = router.declare_publisher(f"kust/{RUN}/finished", congestion_control=zenoh.CongestionControl.BLOCK)
    assert _matched(fin)
    for i in range(3):
        fin.put(b"fin-%d" % i)
    assert got.wait(lambda items: len(items) == 3)
    assert seen.items == []


def test_a_workers_certificate_cannot_act_as_the_coordinator(tls_swarm):
    """Certificates alone (no passwords): the coordinator's rules name each node's certificate."""
    start, client, _, _ = tls_swarm
    router = start()
    at_router = Box()
    router.declare_subscriber(f"kust/{RUN}/**", at_router)
    router.declare_queryable(f"kust/{RUN}/work/*", lambda q: q.reply(q.key_expr, b"from-coordinator"))
    rec = client("recorder", role="recorder")
    at_recorder = Box()
    rec.declare_subscriber(f"kust/{RUN}/**", at_recorder)
    w2 = client("w2")
    w2.declare_queryable(f"kust/{RUN}/work/screener", lambda q: q.reply(q.key_expr, b"from-w2"))  # a rogue queue
    w1 = client("w1")
    own = w1.declare_publisher(f"kust/{RUN}/results/w1", congestion_control=zenoh.CongestionControl.BLOCK)
    assert _matched(own)
    for forged in ("tasks/w2", "finished", "config", "candidates/launch", "stages/1", "results/w2", "status/coordinator"):
        w1.put(f"kust/{RUN}/{forged}", b"forged", congestion_control=zenoh.CongestionControl.BLOCK)
    own.put(b"mine")
    assert at_router.wait(lambda items: f"kust/{RUN}/results/w1" in [k for k, _ in items])
    assert at_recorder.wait(lambda items: f"kust/{RUN}/results/w1" in [k for k, _ in items])
    assert at_router.keys == [f"kust/{RUN}/results/w1"], at_router.keys
    assert at_recorder.keys == [f"kust/{RUN}/results/w1"], at_recorder.keys
    answers = []
    for _ in range(3):
        answers += [r.ok.payload.to_bytes() for r in w1.get(f"kust/{RUN}/work/screener", timeout=2.0) if r.ok is not None]
    assert answers and set(answers) == {b"from-coordinator"}


def test_with_passwords_too_a_certificate_and_a_login_must_be_the_same_node(tls_swarm):
    """mTLS and usrpwd together: a subject is the username AND the certificate's common name."""
    start, client, _, _ = tls_swarm
    router = start(auth=True)
    at_router = Box()
    router.declare_subscriber(f"kust/{RUN}/**", at_router)
    crossed = client("w1", as_user="w2")  # w1's certificate, w2's password: it connects, but no rule is its
    wrong = crossed.declare_publisher(f"kust/{RUN}/results/w2", congestion_control=zenoh.CongestionControl.BLOCK)
    w1 = client("w1")
    own = w1.declare_publisher(f"kust/{RUN}/results/w1", congestion_control=zenoh.CongestionControl.BLOCK)
    assert _matched(own)
    own.put(b"mine")
    assert at_router.wait(lambda items: f"kust/{RUN}/results/w1" in [k for k, _ in items])
    # the crossed session never learns of the coordinator's subscription, so it cannot send it anything
    assert not _matched(wrong, timeout=1.0)
    wrong.put(b"forged")
    crossed.put(f"kust/{RUN}/results/w1", b"forged", congestion_control=zenoh.CongestionControl.BLOCK)
    own.put(b"mine again")
    assert at_router.wait(lambda items: (f"kust/{RUN}/results/w1", b"mine again") in items)
    assert at_router.items == [(f"kust/{RUN}/results/w1", b"mine"), (f"kust/{RUN}/results/w1", b"mine again")]


def test_kust_node_with_tls_joins_the_run(tls_swarm, certs, harness):
    """The command line: ``kust node recorder --tls DIR --connect tls/...`` connects and holds its token."""
    start, _, _, ep = tls_swarm
    good, _ = certs
    router = start()
    alive = Box()
    router.liveliness().declare_subscriber(f"kust/{RUN}/alive/**", alive, history=True)
    proc = harness.node("recorder", "--id", "recorder", "--mode", "client", "--connect", ep, "--tls", good,
                        run_id=RUN, options={"out": str(harness.tmp_path / "tls.mcap")})
    assert alive.wait(lambda items: f"kust/{RUN}/alive/recorder/recorder" in [k for k, _ in items], timeout=60), proc.log
    proc.stop()


def test_a_stage_one_run_over_mutual_tls_with_passwords(tmp_path, harness, monkeypatch):
    """Coordinator and screener as ``kust node`` processes, as docs/security.md starts them across
    machines: certificates from ``kust certs``, passwords from ``nodes.access``, tls/127.0.0.1 only."""
    monkeypatch.delenv(access.ENV_VAR, raising=False)
    nodes = {"coordinator": "coordinator", "screener-1": "screener"}
    certs_dir, creds_dir = tmp_path / "certs", tmp_path / "creds"
    access.make_certificates(str(certs_dir), nodes, hosts=["127.0.0.1"], days=1)
    files = access.write_auth_files(access.make_credentials(harness.run_id, nodes), str(creds_dir))
    ep = f"tls/127.0.0.1:{harness.port}"
    grid = {"bodies": ["2007FS3", "2008CE119", "65733", "3361"], "chunk_bodies": 2}
    coord = harness.node("coordinator", "--mode", "router", "--listen", ep, "--tls", str(certs_dir), "--auth", files["coordinator"],
                         node_id="coordinator", options={"stage1": grid, "out_dir": str(tmp_path / "out"), "linger_s": 0.5})
    assert coord.wait_log(lambda log: f"run {harness.run_id} open" in log, 60), coord.log
    scr = harness.node("screener", "--mode", "client", "--connect", ep, "--tls", str(certs_dir), "--auth", files["screener-1"],
                       node_id="screener-1", env={"NUMBA_NUM_THREADS": "1"})
    assert scr.wait(120) == 0, scr.log
    assert coord.wait(60) == 0, coord.log
    assert "stage 1 done" in coord.log and (tmp_path / "out" / "stage1.json").is_file()
