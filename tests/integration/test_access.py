"""zenoh's own authentication and access control as nodes.access configures them, on real sessions on
loopback: who can connect, what each identity may publish, declare and see.

Waiting is on matching status, replies and liveliness with bounded timeouts; a message that must NOT
arrive is checked after a message sent later on the same path did arrive (zenoh keeps order per link).
"""

from __future__ import annotations

import json
import threading
import time

import pytest
import zenoh

from nodes import access
from nodes.runtime import close_session, free_port, session_config

RUN = "acl-run"


class Box:
    def __init__(self):
        self.keys = []
        self.cv = threading.Condition()

    def __call__(self, sample):
        with self.cv:
            self.keys.append(str(sample.key_expr))
            self.cv.notify_all()

    def wait(self, pred, timeout=10.0):
        deadline = time.monotonic() + timeout
        with self.cv:
            while not pred(self.keys):
                if time.monotonic() > deadline:
                    return False
                self.cv.wait(0.05)
        return True


@pytest.fixture
def swarm():
    """A router with the run's credentials and rules, and a helper that opens authenticated clients."""
    creds = access.make_credentials(RUN, {"coordinator": "coordinator", "w1": "screener", "w2": "screener",
                                          "recorder": "recorder", "launcher": "launcher"})
    ep = f"tcp/127.0.0.1:{free_port()}"
    conf = session_config("router", listen=[ep])
    router_auth = access.RouterAuth(json.loads(access.env_value(creds, "coordinator")))
    router_auth.apply(conf)
    router = zenoh.open(conf)
    router_auth.cleanup()  # the dictionary file is gone once the session is open
    opened = [router]

    def client(user=None, password=None):
        c = session_config("client", connect=[ep])
        if user is not None:
            c.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password or creds.user(user).password}))
        s = zenoh.open(c)
        opened.append(s)
        return s

    yield creds, router, client
    for s in reversed(opened):
        close_session(s)


def _matched(pub, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not pub.matching_status.matching:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def test_no_credentials_or_wrong_ones_cannot_connect(swarm):
    creds, router, client = swarm
    for user, password in ((None, None), ("w1", "not-the-password"), ("intruder", "x"), ("coordinator", creds.user("coordinator").password)):
        with pytest.raises(zenoh.ZError):
            client(user, password)


def test_a_worker_publishes_only_on_its_own_keys_and_sees_only_runfinished(swarm):
    creds, router, client = swarm
    at_router = Box()
    router.declare_subscriber(f"kust/{RUN}/**", at_router)
    rec = client("recorder")
    at_recorder = Box()
    rec.declare_subscriber(f"kust/{RUN}/**", at_recorder)
    w2 = client("w2")
    seen_by_w2 = Box()
    w2.declare_subscriber(f"kust/{RUN}/**", seen_by_w2)  # asks for everything
    w2.declare_subscriber(f"kust/{RUN}/finished", seen_by_w2)
    w1 = client("w1")
    own = w1.declare_publisher(f"kust/{RUN}/results/w1", congestion_control=zenoh.CongestionControl.BLOCK)
    assert _matched(own)
    for forged in ("results/w2", "tasks/w1", "finished", "config", "candidates/launch", "status/coordinator", "stages/1"):
        w1.put(f"kust/{RUN}/{forged}", b"forged", congestion_control=zenoh.CongestionControl.BLOCK)
    own.put(b"mine")
    assert at_router.wait(lambda k: f"kust/{RUN}/results/w1" in k)
    assert at_recorder.wait(lambda k: f"kust/{RUN}/results/w1" in k)
    assert at_router.keys == [f"kust/{RUN}/results/w1"], at_router.keys  # nothing forged got through
    assert f"kust/{RUN}/results/w2" not in at_recorder.keys and f"kust/{RUN}/finished" not in at_recorder.keys
    # the router publishes a task and RunFinished; another worker gets only the latter (not w1's result)
    router.put(f"kust/{RUN}/tasks/w2", b"task")
    router.put(f"kust/{RUN}/finished", b"fin")
    assert seen_by_w2.wait(lambda k: f"kust/{RUN}/finished" in k)
    assert set(seen_by_w2.keys) == {f"kust/{RUN}/finished"}, seen_by_w2.keys


def test_only_the_coordinator_answers_the_work_queue(swarm):
    creds, router, client = swarm
    router.declare_queryable(f"kust/{RUN}/work/*", lambda q: q.reply(q.key_expr, b"from-coordinator"))
    w2 = client("w2")
    w2.declare_queryable(f"kust/{RUN}/work/screener", lambda q: q.reply(q.key_expr, b"from-w2"))  # a rogue queue
    w1 = client("w1")
    answers = []
    for _ in range(3):
        answers += [r.ok.payload.to_bytes() for r in w1.get(f"kust/{RUN}/work/screener", timeout=2.0) if r.ok is not None]
    assert answers and set(answers) == {b"from-coordinator"}
    assert [r for r in w1.get(f"kust/{RUN}/work/shooter", timeout=1.0) if r.ok is not None] == []  # not its role's queue


def test_liveliness_tokens_only_under_a_nodes_own_name(swarm):
    creds, router, client = swarm
    alive = Box()
    router.liveliness().declare_subscriber(f"kust/{RUN}/alive/**", alive, history=True)
    w1 = client("w1")
    w1.liveliness().declare_token(f"kust/{RUN}/alive/coordinator/coordinator")
    w1.liveliness().declare_token(f"kust/{RUN}/alive/screener/w2")
    w1.liveliness().declare_token(f"kust/{RUN}/alive/screener/w1")
    assert alive.wait(lambda k: f"kust/{RUN}/alive/screener/w1" in k)
    assert set(alive.keys) == {f"kust/{RUN}/alive/screener/w1"}, alive.keys


def test_the_rules_name_every_identity_but_the_coordinator():
    creds = access.make_credentials("r1", {"coordinator": "coordinator", "s-1": "screener", "sh-1": "shooter", "recorder": "recorder"})
    acl = access.acl_config("r1", json.loads(access.env_value(creds, "coordinator"))["identities"])
    assert acl["default_permission"] == "deny"
    users = {u for s in acl["subjects"] for u in s.get("usernames", [])}
    assert users == {"s-1", "sh-1", "recorder"}
    text = access.dictionary_text(json.loads(access.env_value(creds, "coordinator"))["identities"])
    assert "coordinator:" not in text and text.count("\n") == 3
    say = {r["id"]: r["key_exprs"] for r in acl["rules"]}
    assert say["s-1-say"] == ["kust/r1/results/s-1", "kust/r1/failures/s-1", "kust/r1/status/s-1", "kust/r1/rejected/s-1"]
    assert "kust/r1/shooting/**" in say["sh-1-say"]
