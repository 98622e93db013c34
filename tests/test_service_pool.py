"""The worker pool (service.pool) with the fake plan function: busy, deadlines, crashes, shutdown.

No network here; the fake plan (service.testing.fake_plan) sleeps, hangs or crashes on demand
and logs each call it starts (``$DOCKPLAN_FAKE_LOG``), so that a test knows when a job is in a
worker. Waits are bounded (``WAIT``) and poll a condition, never asserted on.
"""
from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest

from helpers import WAIT, fake_calls, wait_until
from service import handler
from service.pool import JobResult, PoolError, WorkerPool
from service.testing import FAKE_LOG_ENV, fake_plan, valid_request

FAKE = fake_plan


class Recorder:
    """Collects the outcomes of ``done`` callbacks, by request id."""

    def __init__(self):
        self.lock = threading.Lock()
        self.calls: dict[str, list[JobResult]] = {}
        self.cond = threading.Condition(self.lock)

    def done(self, rid: str):
        def cb(outcome: JobResult) -> None:
            with self.cond:
                self.calls.setdefault(rid, []).append(outcome)
                self.cond.notify_all()
        return cb

    def wait(self, *rids: str) -> dict[str, JobResult]:
        end = time.monotonic() + WAIT
        with self.cond:
            while not all(r in self.calls for r in rids):
                assert self.cond.wait(timeout=max(0.0, end - time.monotonic())), f"no outcome for {rids}"
        return {r: self.calls[r][0] for r in rids}


def job(rid: str, **fields) -> handler.Job:
    return handler.prepare(json.dumps(valid_request(id=rid, **fields)).encode())


def reply_of(outcome: JobResult) -> tuple[bool, dict]:
    assert len(outcome.bodies) == 1
    ok, body = outcome.bodies[0]
    return ok, json.loads(body)


def submit(pool: WorkerPool, rec: Recorder, rid: str, **fields) -> bool:
    return pool.submit(job(rid, **fields), rec.done(rid))


@pytest.fixture(scope="module")
def calls_log(tmp_path_factory):
    """The fake's call log of the module's pool (its workers, replacements included, inherit it)."""
    log = tmp_path_factory.mktemp("pool") / "calls.log"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(FAKE_LOG_ENV, str(log))
        yield log


@pytest.fixture(scope="module")
def pool(calls_log):
    """One worker and a queue of one (capacity 2), kill_grace 0.2 s."""
    p = WorkerPool(1, plan=FAKE, queue=1, kill_grace=0.2)
    p.start()
    yield p
    p.stop(grace=0.0)


@pytest.mark.slow
def test_full_pool_refuses_at_once_and_every_accepted_request_gets_one_outcome(pool):
    rec = Recorder()
    assert pool.capacity == 2
    accepted = [submit(pool, rec, f"sleep:0.3#{i}") for i in range(2)]
    refused = [submit(pool, rec, f"extra{i}") for i in range(3)]
    assert accepted == [True, True] and refused == [False, False, False]
    got = rec.wait("sleep:0.3#0", "sleep:0.3#1")
    assert all(reply_of(o)[1]["status"] == "solved" for o in got.values())
    wait_until(lambda: pool.in_flight == 0, "the pool to drain")
    assert submit(pool, rec, "after") and reply_of(rec.wait("after")["after"])[0]
    # The one runner settles its jobs in order: once "after" is answered, a second outcome of
    # an earlier job would be here.
    assert sorted(rec.calls) == ["after", "sleep:0.3#0", "sleep:0.3#1"] and all(len(v) == 1 for v in rec.calls.values())


@pytest.mark.slow
def test_a_hung_solve_is_killed_at_its_deadline_and_the_worker_replaced(pool):
    rec = Recorder()
    before, pid = pool.restarts, pool.pids()[0]
    assert submit(pool, rec, "hang", timeout=0.3)
    ok, body = reply_of(rec.wait("hang")["hang"])
    assert not ok and body["error"]["code"] == "timeout" and body["id"] == "hang"
    assert "0.3 s" in body["error"]["message"]
    assert submit(pool, rec, "next")
    ok, body = reply_of(rec.wait("next")["next"])
    assert ok and body["status"] == "solved"
    assert pool.restarts == before + 1 and pool.pids()[0] != pid


def test_a_crashing_worker_is_replaced_and_its_request_answered(pool):
    rec = Recorder()
    assert submit(pool, rec, "crash")
    ok, body = reply_of(rec.wait("crash")["crash"])
    assert not ok and body["error"]["code"] == "internal" and "exited with code 70" in body["error"]["message"]
    assert submit(pool, rec, "next")
    assert reply_of(rec.wait("next")["next"])[1]["status"] == "solved"


def test_a_worker_killed_mid_solve_fails_its_request_and_the_next_is_served(pool, calls_log):
    rec = Recorder()
    assert submit(pool, rec, "sleep:30#killed", timeout=60)
    wait_until(lambda: "sleep:30#killed" in fake_calls(calls_log), "the solve to start in the worker")
    os.kill(pool.pids()[0], signal.SIGKILL)
    ok, body = reply_of(rec.wait("sleep:30#killed")["sleep:30#killed"])
    assert not ok and body["error"]["code"] == "internal" and "signal 9" in body["error"]["message"]
    assert submit(pool, rec, "next")
    assert reply_of(rec.wait("next")["next"])[1]["status"] == "solved"


@pytest.mark.slow
def test_a_request_that_outwaits_its_timeout_in_the_queue_is_not_solved(pool):
    rec = Recorder()
    assert submit(pool, rec, "sleep:1.0", timeout=10)
    assert submit(pool, rec, "late", timeout=0.2)
    got = rec.wait("sleep:1.0", "late")
    ok, body = reply_of(got["late"])
    assert not ok and body["error"]["code"] == "timeout" and "waited" in body["error"]["message"]
    assert got["late"].plan_time is None
    assert reply_of(got["sleep:1.0"])[0]


@pytest.mark.slow
def test_shutdown_while_busy_refuses_every_request_in_flight():
    rec = Recorder()
    p = WorkerPool(1, plan=FAKE, queue=2)
    p.start()
    assert all(submit(p, rec, f"sleep:30#{i}", timeout=60) for i in range(3))
    wait_until(lambda: len(p._pending) == 2, "one solve to start")
    p.stop(grace=0.3)
    got = rec.wait(*(f"sleep:30#{i}" for i in range(3)))
    for o in got.values():
        ok, body = reply_of(o)
        assert not ok and body["error"]["code"] == "busy" and "shutting down" in body["error"]["message"]
    assert all(len(v) == 1 for v in rec.calls.values())
    assert not submit(p, rec, "after-stop")
    assert all(w is None or not w.alive() for w in p._workers)


@pytest.mark.slow
def test_shutdown_lets_a_solve_under_way_finish_within_the_grace():
    rec = Recorder()
    p = WorkerPool(1, plan=FAKE, queue=0)
    p.start()
    assert submit(p, rec, "sleep:0.5")
    wait_until(lambda: not p._pending, "the solve to start")
    p.stop(grace=20.0)
    ok, body = reply_of(rec.wait("sleep:0.5")["sleep:0.5"])
    assert ok and body["status"] == "solved"


def test_a_plan_function_that_a_worker_cannot_get_by_reference_is_refused():
    def local(job):
        return fake_plan(job)

    for plan in (local, lambda job: fake_plan(job), "service.testing:fake_plan"):
        with pytest.raises(PoolError, match="module-level function"):
            WorkerPool(1, plan=plan).start()


def test_a_solved_result_carries_its_plan_unnamed_and_a_failure_none(pool):
    """The worker sends the plan back with the reply; naming it is the caller's (handler.finish)."""
    from planner.store import PlanStore

    rec = Recorder()
    got = {}
    for rid in ("solved", "raise", "infeasible"):  # one at a time: the pool holds two
        assert submit(pool, rec, rid)
        got.update(rec.wait(rid))
    assert got["solved"].solved is not None and "plan_id" not in reply_of(got["solved"])[1]
    assert got["raise"].solved is None and got["infeasible"].solved is None
    store = PlanStore(tag="pool")
    (ok, body), = handler.finish(got["solved"], store)
    assert ok and json.loads(body)["plan_id"] == "pool-1" and store.get("pool-1") is got["solved"].solved
    assert handler.finish(got["raise"], store) == list(got["raise"].bodies) and len(store) == 1


@pytest.mark.slow
def test_a_batch_job_is_clocked_from_when_a_ready_worker_takes_it(pool):
    """from_start: the budget runs from the start of the solve, not from the arrival; a
    service request with the same budget times out in the queue instead (test above)."""
    rec = Recorder()
    assert submit(pool, rec, "sleep:1.0", timeout=10)
    assert pool.submit(job("echo", timeout=0.3), rec.done("echo"), from_start=True)
    got = rec.wait("sleep:1.0", "echo")
    ok, body = reply_of(got["echo"])
    assert ok and body["status"] == "solved"
    assert got["echo"].wait_time >= 0.3  # it did wait longer than its budget for the worker
    assert body["budget"] == pytest.approx(0.3, abs=1e-9)  # and still got all of it


@pytest.mark.slow
def test_kill_after_is_a_hard_limit_from_the_start_of_the_solve(pool):
    """A hung job is killed at kill_after; the next one, queued while the hung one runs and the
    replacement worker starts, is not charged that wait: it waited longer than its own
    kill_after and was still solved (a 0.1 s solve within 1 s: room for a loaded machine)."""
    rec = Recorder()
    assert pool.submit(job("hang", timeout=60), rec.done("hang"), from_start=True, kill_after=1.0)
    assert pool.submit(job("sleep:0.1", timeout=60), rec.done("sleep:0.1"), from_start=True, kill_after=1.0)
    got = rec.wait("hang", "sleep:0.1")
    ok, body = reply_of(got["hang"])
    assert not ok and body["error"]["code"] == "timeout"
    assert "hard limit of 1 s" in body["error"]["message"] and body["id"] == "hang"
    ok, body = reply_of(got["sleep:0.1"])
    assert ok and body["status"] == "solved"
    assert got["sleep:0.1"].wait_time > 1.0  # it waited out the hung job's kill_after first
    with pytest.raises(ValueError, match="kill_after must be positive"):
        pool.submit(job("x"), rec.done("x"), kill_after=0.0)


@pytest.mark.slow
def test_the_error_shape_is_the_same_from_planner_handler_pool_and_client(pool):
    """Every error reply made from an exception, wherever (the planner's Python API, the pure
    handler, the pool, the client), has the same fields: those of planner.errors.error_reply
    (``id`` when known: a request the handler refuses, or a reply the client never got, has none)."""
    from planner.api import plan_request
    from planner.errors import error_reply
    from service import client

    shape = set(error_reply(RuntimeError("x"), "id"))
    assert shape == {"status", "id", "reason", "error", "objective", "verification", "solver"}
    got = {"planner": plan_request(b'{"kind": "align", "id": "p"}')}  # refused: start missing
    ok, body = handler.handle(json.dumps(valid_request(id="h", colour=1)).encode(), plan=FAKE)
    got["handler refusal"] = json.loads(body)
    got["handler fault"] = json.loads(handler.handle(json.dumps(valid_request(id="raise")).encode(), plan=FAKE)[1])
    rec = Recorder()
    assert submit(pool, rec, "sleep:1.0", timeout=10)
    assert submit(pool, rec, "late", timeout=0.2)  # the pool's own: timed out in the queue
    got["pool"] = reply_of(rec.wait("sleep:1.0", "late")["late"])[1]
    got["client"] = client.NoReply("dockplan/plan", 1.0).reply
    for where, reply in got.items():
        assert set(reply) | {"id"} == shape and reply["status"] == "error", (where, reply)
        assert set(reply["error"]) == {"code", "message", "field"} and reply["error"]["message"], (where, reply)
        assert reply["solver"] == {"status": None, "iterations": 0, "solve_time": 0.0}, where
    assert [got[w]["error"]["code"] for w in got] == ["invalid_request", "invalid_request", "internal", "timeout",
                                                      "timeout"]
    assert [w for w in got if "id" in got[w]] == ["planner", "handler fault", "pool"]
