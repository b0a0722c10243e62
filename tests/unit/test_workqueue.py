"""The work queue state machine: leases, retries, idempotent completion, re-issue on loss."""

import random

import pytest

from nodes.workqueue import ASSIGNED, DONE, FAILED, PENDING, TaskSpec, WorkQueue


def _specs(n):
    return [TaskSpec(f"t{k:03d}", "screen", 1, {"k": k}) for k in range(n)]


def test_assign_in_order_then_none():
    q = WorkQueue(_specs(3), lease_s=10)
    got = [q.assign("w1", 0.0).task_id for _ in range(3)]
    assert got == ["t000", "t001", "t002"]
    assert q.assign("w1", 0.0) is None
    assert q.n_assigned == 3 and not q.finished


def test_assignment_carries_spec_and_lease():
    q = WorkQueue(_specs(1), lease_s=7.5)
    a = q.assign("w1", 100.0)
    assert (a.kind, a.stage, a.attempt, a.worker_id, a.params) == ("screen", 1, 1, "w1", {"k": 0})
    assert a.lease_s == 7.5 and a.expires_at == 107.5
    assert q.holder("t000") == "w1" and q.held_by("w1") == ["t000"]


def test_complete_is_idempotent():
    q = WorkQueue(_specs(1))
    a = q.assign("w1", 0.0)
    assert q.complete(a.task_id, "w1", a.attempt).status == "accepted"
    assert q.complete(a.task_id, "w1", a.attempt).status == "duplicate"
    assert q.complete(a.task_id, "w2", 2).status == "duplicate"
    assert q.n_duplicates == 2 and q.n_done == 1 and q.finished and q.complete_ok


def test_unknown_task_is_reported_not_counted():
    q = WorkQueue(_specs(1))
    assert q.complete("nope", "w1", 1).status == "unknown"
    assert q.fail("nope", "w1", 1, "x").status == "unknown"
    assert q.n_done == 0 and q.n_pending == 1


def test_worker_lost_reissues_to_front_with_next_attempt():
    q = WorkQueue(_specs(3))
    a = q.assign("w1", 0.0)
    q.assign("w2", 0.0)
    out = q.worker_lost("w1")
    assert [(o.status, o.task_id) for o in out] == [("reissue", "t000")]
    assert q.state("t000") == PENDING and q.n_reissued == 1
    b = q.assign("w3", 1.0)
    assert b.task_id == "t000" and b.attempt == a.attempt + 1
    assert q.worker_lost("nobody") == []


def test_late_result_from_lost_worker_is_accepted_once():
    q = WorkQueue(_specs(1))
    a = q.assign("w1", 0.0)
    q.worker_lost("w1")
    b = q.assign("w2", 0.0)
    assert q.complete("t000", "w1", a.attempt).status == "accepted"  # the old attempt's result arrives late
    assert q.complete("t000", "w2", b.attempt).status == "duplicate"
    assert q.n_done == 1 and q.finished


def test_result_for_requeued_task_removes_it_from_pending():
    q = WorkQueue(_specs(2))
    a = q.assign("w1", 0.0)
    q.worker_lost("w1")
    assert q.n_pending == 2
    assert q.complete("t000", "w1", a.attempt).status == "accepted"
    assert q.n_pending == 1
    assert q.assign("w2", 0.0).task_id == "t001"
    assert q.assign("w2", 0.0) is None
    assert q.n_pending == 0 and q.n_assigned == 1 and not q.finished


def test_lease_expiry_and_renewal():
    q = WorkQueue(_specs(2), lease_s=10)
    q.assign("w1", 0.0)
    q.assign("w2", 0.0)
    assert q.renew("t000", "w1", 8.0)
    assert not q.renew("t000", "w2", 8.0)  # not the holder
    assert q.next_expiry() == 10.0
    out = q.expire(10.0)
    assert [o.task_id for o in out] == ["t001"] and out[0].status == "reissue"
    assert q.state("t000") == ASSIGNED and q.state("t001") == PENDING
    assert q.expire(17.9) == []
    assert [o.task_id for o in q.expire(18.0)] == ["t000"]


def test_failure_retried_then_given_up():
    q = WorkQueue(_specs(1), max_failures=3)
    for k in range(1, 4):
        a = q.assign(f"w{k}", 0.0)
        assert a.attempt == k
        o = q.fail("t000", f"w{k}", a.attempt, f"boom {k}")
        assert o.status == ("retry" if k < 3 else "gave_up")
    assert q.state("t000") == FAILED and q.failed_tasks() == ["t000"]
    assert q.finished and not q.complete_ok
    assert q.assign("w9", 0.0) is None
    assert len(q.errors("t000")) == 3 and "boom 2" in q.errors("t000")[1]


def test_stale_failure_is_ignored():
    q = WorkQueue(_specs(1), max_failures=1)
    a = q.assign("w1", 0.0)
    q.worker_lost("w1")
    b = q.assign("w2", 0.0)
    assert q.fail("t000", "w1", a.attempt, "late boom").status == "stale"
    assert q.state("t000") == ASSIGNED and q.holder("t000") == "w2"
    assert q.complete("t000", "w2", b.attempt).status == "accepted"
    assert q.fail("t000", "w2", b.attempt, "after").status == "duplicate"


def test_reissues_are_bounded():
    q = WorkQueue(_specs(1), max_reissues=2)
    statuses = []
    for k in range(3):
        q.assign(f"w{k}", 0.0)
        statuses += [o.status for o in q.worker_lost(f"w{k}")]
    assert statuses == ["reissue", "reissue", "gave_up"]
    assert q.state("t000") == FAILED and q.n_reissued == 2


def test_result_after_giving_up_still_completes():
    q = WorkQueue(_specs(1), max_failures=1)
    a = q.assign("w1", 0.0)
    q.fail("t000", "w1", a.attempt, "boom")
    assert q.state("t000") == FAILED
    o = q.complete("t000", "w1", a.attempt)
    assert o.status == "accepted" and o.detail == "late"
    assert q.state("t000") == DONE and q.complete_ok


def test_bad_arguments():
    with pytest.raises(ValueError, match="lease_s"):
        WorkQueue(lease_s=0)
    with pytest.raises(ValueError, match="max_failures"):
        WorkQueue(max_failures=0)
    q = WorkQueue(_specs(1))
    with pytest.raises(ValueError, match="already in the queue"):
        q.add(TaskSpec("t000", "screen"))
    with pytest.raises(TypeError):
        q.add({"task_id": "x"})
    with pytest.raises(ValueError, match="worker_id"):
        q.assign("", 0.0)


@pytest.mark.parametrize("seed", range(40))
def test_random_schedules_lose_nothing_and_count_nothing_twice(seed):
    """Random interleavings of assign / result / failure / loss / expiry: every task ends done exactly
    once (failures are transient here, so retries suffice), and the accepted set equals the task set."""
    rng = random.Random(seed)
    n = rng.randint(1, 30)
    q = WorkQueue(_specs(n), lease_s=5.0, max_failures=1000, max_reissues=1000)
    workers = [f"w{k}" for k in range(rng.randint(1, 4))]
    held: dict[str, list] = {w: [] for w in workers}  # what each worker believes it holds
    accepted = []
    now = 0.0
    for _ in range(20000):
        if q.finished:
            break
        now += rng.random()
        w = rng.choice(workers)
        r = rng.random()
        if r < 0.35:
            a = q.assign(w, now)
            if a is not None:
                held[w].append(a)
        elif r < 0.75 and held[w]:
            a = held[w].pop(rng.randrange(len(held[w])))
            o = q.complete(a.task_id, w, a.attempt)
            if o.status == "accepted":
                accepted.append(a.task_id)
        elif r < 0.85 and held[w]:
            a = held[w].pop(rng.randrange(len(held[w])))
            q.fail(a.task_id, w, a.attempt, "transient")
        elif r < 0.9:
            q.worker_lost(w)
            if rng.random() < 0.5:  # it really died: its work is gone
                held[w].clear()
        else:
            q.expire(now)
        # the counters agree with a scan of every task's state
        assert q.n_pending == q.count(PENDING) and q.n_assigned == sum(q.state(s.task_id) == ASSIGNED for s in _specs(n))
    # drain: a well-behaved worker finishes everything that is left
    while not q.finished:
        a = q.assign("final", now)
        if a is None:
            q.expire(now + 1e9)
            continue
        if q.complete(a.task_id, "final", a.attempt).status == "accepted":
            accepted.append(a.task_id)
    assert sorted(accepted) == [s.task_id for s in _specs(n)]
    assert q.complete_ok and q.n_done == n and q.n_pending == 0 and q.n_assigned == 0


def test_a_result_for_an_attempt_never_issued_is_not_accepted():
    q = WorkQueue(_specs(2))
    a = q.assign("w1", 0.0)
    assert q.complete(a.task_id, "w1", a.attempt + 5).status == "unknown"
    assert q.complete(a.task_id, "w9", a.attempt).status == "unknown"
    assert q.complete("t001", "w9", 1).status == "unknown"  # pending, never issued
    assert q.state("t001") == PENDING and q.state(a.task_id) == ASSIGNED
    assert q.complete(a.task_id, "w1", a.attempt).status == "accepted"


def test_release_drops_the_params_of_done_tasks_only():
    q = WorkQueue([TaskSpec("a", "k", 2, {"parents": [1, 2, 3]}), TaskSpec("b", "k", 2, {"parents": [4]})])
    q.worker_alive("w1", 0.0)
    a = q.assign("w1", 0.0)
    assert q.complete(a.task_id, "w1", a.attempt).status == "accepted"
    q.release(["a", "b"])
    assert q.spec("a").params == {} and q.spec("a").kind == "k" and q.state("a") == "done"
    assert q.spec("b").params == {"parents": [4]}  # not done: kept
