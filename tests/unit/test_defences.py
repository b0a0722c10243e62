"""The pure pieces that defend a run: work-queue rules against grabbers and stalls, rejection summaries,
option and endpoint checks (no processes, no zenoh sessions)."""

from __future__ import annotations

import pytest

from nodes.options import check_options, nesting_depth
from nodes.runtime import RejectionSummary, check_endpoint, claimed_sender
from nodes.workqueue import TaskSpec, WorkQueue


def _queue(n=3, **kw):
    return WorkQueue([TaskSpec(f"t{i}", "k") for i in range(n)], lease_s=10.0, **kw)


def test_only_live_workers_below_the_cap_get_work():
    q = _queue(4, require_live=True, max_held=2)
    assert q.assign("w1", 0.0) is None  # no token seen
    q.worker_alive("w1", 0.0)
    assert q.assign("w1", 0.0).task_id == "t0"
    assert q.assign("w1", 0.0).task_id == "t1"
    assert q.assign("w1", 0.0) is None  # holds two already
    q.worker_lost("w1")
    assert q.assign("w1", 1.0) is None  # its token is gone
    assert q.n_pending == 4


def test_a_grabber_cannot_exhaust_a_tasks_reissue_budget_and_is_barred():
    q = _queue(1, require_live=True, max_reissues=1, max_strikes=3)
    q.worker_alive("grabber", 0.0)
    q.worker_alive("honest", 0.0)
    now = 0.0
    for k in range(3):  # grab, let the lease expire, again
        a = q.assign("grabber", now)
        assert a is not None and a.attempt == k + 1
        now += 11.0
        assert [o.status for o in q.expire(now)] == ["reissue"]
    assert q.barred("grabber") and q.assign("grabber", now) is None
    a = q.assign("honest", now)
    assert a is not None  # the budget (1) was charged once, by the grabber: the task is still alive
    assert q.complete(a.task_id, "honest", a.attempt).status == "accepted"
    assert q.complete_ok


def test_distinct_workers_losing_a_task_still_give_it_up():
    q = _queue(1, max_reissues=1)
    a = q.assign("w1", 0.0)
    assert q.worker_lost("w1")[0].status == "reissue"
    a = q.assign("w2", 0.0)
    assert q.worker_lost("w2")[0].status == "gave_up"


def test_stalled_is_a_pure_query_on_live_workers():
    q = _queue(2, require_live=True)
    assert not q.stalled(0.0, 5.0)  # the clock starts
    assert not q.stalled(4.9, 5.0)
    assert q.stalled(5.0, 5.0)  # nobody ever came
    q.worker_alive("w1", 6.0)
    assert not q.stalled(100.0, 5.0)  # a live worker
    q.worker_lost("w1")
    assert not q.stalled(104.0, 5.0) and q.stalled(105.0, 5.0)
    for t in ("t0", "t1"):
        q.worker_alive("w2", 106.0)
        a = q.assign("w2", 106.0)
        q.complete(a.task_id, "w2", a.attempt)
    q.worker_lost("w2")
    assert not q.stalled(1000.0, 5.0)  # nothing left to do


def test_a_barred_worker_does_not_count_as_live_for_the_stall():
    q = _queue(1, require_live=True, max_strikes=1, max_reissues=5)
    q.worker_alive("w1", 0.0)
    q.assign("w1", 0.0)
    assert not q.stalled(10.0, 5.0)  # polled while w1 works (as the coordinator's loop does)
    q.expire(11.0)
    assert q.barred("w1")
    assert not q.stalled(11.0, 5.0) and q.stalled(16.0, 5.0)


def test_rejections_are_summarised_per_sender_and_key_per_interval():
    r = RejectionSummary(2.0)
    firsts = sum(r.add("evil", "kust/r/results/evil", f"bad {i}", 10, b"x", 0.001 * i) for i in range(20000))
    assert firsts == 1  # one reported at once
    assert r.due(1.0) == []  # the interval is not over
    (due,) = r.due(2.5)
    assert due[:4] == ("evil", "kust/r/results/evil", 19999, "bad 19999")
    assert r.due(2.6) == [] and r.total == 20000
    assert r.add("other", "kust/r/results/evil", "x", 1, b"", 3.0)  # another sender is another pair


def test_a_flood_of_new_pairs_is_bounded():
    r = RejectionSummary(1.0)
    n_first = sum(r.add(f"id{i}", f"k{i}", "x", 1, b"", 0.0) for i in range(3 * RejectionSummary.MAX_PAIRS))
    assert n_first == RejectionSummary.MAX_PAIRS + 1  # then everything goes under ('*', '*')
    assert len(r.due(5.0)) == 1


def test_claimed_sender_is_read_cheaply_or_empty():
    import messages as M

    msg = M.NodeStatus(header=M.Sequencer("r", "w-7").header(), node_id="w-7", role="screener", state="idle")
    assert claimed_sender(M.encode(msg)) == "w-7"
    assert claimed_sender(b"\x00\x01") == "" and claimed_sender(b"\xa6sender\xc1") == ""


@pytest.mark.parametrize("value, ok", [(1.0, True), (0, False), ("often", False), (True, False), (float("nan"), False)])
def test_option_values_are_checked(value, ok):
    if ok:
        check_options("screener", {"heartbeat_s": value}, "p.toml: [screener]")
    else:
        with pytest.raises(ValueError, match=r"p.toml: \[screener\] heartbeat_s: expected a positive number"):
            check_options("screener", {"heartbeat_s": value}, "p.toml: [screener]")


def test_unknown_option_names_the_key_and_the_known_ones():
    with pytest.raises(ValueError, match=r"\[coordinator\] lease_sec: unknown key \(expected one of .*lease_s"):
        check_options("coordinator", {"lease_sec": 30}, "p.toml: [coordinator]")


def test_nesting_depth_without_recursion():
    deep = []
    for _ in range(100000):
        deep = [deep]
    assert nesting_depth(deep) == 33  # stops counting past the limit
    assert nesting_depth({"a": [1, {"b": 2}]}) == 3


@pytest.mark.parametrize("ep, ok", [("tcp/127.0.0.1:7447", True), ("tls/[::1]:7447", True), ("tcp/host.example:1#iface=lo", True),
                                    ("tcp/127.0.0.1", False), ("127.0.0.1:7447", False), ("tcp/:7447", False),
                                    ("tcp/127.0.0.1:99999", False), ("smoke/1.2.3.4:5", False), (7447, False)])
def test_endpoints_are_parsed(ep, ok):
    if ok:
        check_endpoint("--connect", ep)
    else:
        with pytest.raises(ValueError, match="--connect: expected"):
            check_endpoint("--connect", ep)


def test_a_stage_stalls_when_no_worker_of_its_role_is_live_whatever_other_roles_are():
    """A live expander does not keep a shooting stage alive: the coordinator's stall check is per role."""
    import logging
    from types import SimpleNamespace

    from kust.tour.cli import example_tours
    from kust.tour.model import read_tour
    from nodes.coordinator import Coordinator

    tour = read_tour(example_tours()["lowthrust"]).to_dict()
    node = SimpleNamespace(cfg=SimpleNamespace(options={"shoot": {"tours": [tour]}, "stall_s": 5.0}, run_id="r1", node_id="coordinator"),
                           log=logging.getLogger("test"))
    co = Coordinator(node)
    assert co.role == "shooter"
    co.workers = {"expander-1"}
    co.worker_roles = {"expander-1": "expander"}
    assert not co.stalled(0.0) and not co.stalled(4.0) and co.stalled(5.5)
    co.workers.add("shooter-1")
    co.worker_roles["shooter-1"] = "shooter"
    assert not co.stalled(100.0) and not co.stalled(104.0)
    co.workers.discard("shooter-1")
    assert not co.stalled(108.5) and co.stalled(109.5)
