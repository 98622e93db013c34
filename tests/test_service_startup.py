"""Service start-up: a planner worker is ready only once warmed up, so the first plan is a steady one.

A fresh instance declares its liveliness token after its pool has started, and a pool worker of
the planner's own plan function (``warm_up=True``, the service's default) reports ready only
after :func:`service.pool.warm_up`: the NLPs of the default shapes built (compiled element
blocks loaded or compiled) and solved once. What is asserted is the behaviour that makes the
first plan as fast as the next, not a time: the first real request of a default shape finds its
NLP built (``solver.cached``, no build time). Times are printed for the record only (a busy
machine must not fail this test). Waits are bounded (``WAIT``).
"""
from __future__ import annotations

import json
import threading
import time

import pytest

from planner.contact import default_request
from service import client, handler
from service.pool import WARM_UP_KINDS, WorkerPool
from service.testing import fake_plan, serving

pytestmark = pytest.mark.slow

WAIT = 600.0  # s: bound of every wait (an empty compile cache costs a minute of gcc, more under load)
FAKE = fake_plan


def _wait_outcome(pool: WorkerPool, request: dict) -> dict:
    box: dict = {}
    done = threading.Event()

    def cb(outcome) -> None:
        box["outcome"] = outcome
        done.set()

    assert pool.submit(handler.prepare(json.dumps(request).encode()), cb)
    assert done.wait(WAIT), "no outcome"
    (ok, body), = box["outcome"].bodies
    return json.loads(body)


def test_a_warmed_worker_serves_its_first_default_plan_from_a_built_nlp():
    pool = WorkerPool(1, queue=0, warm_up=True)
    pool.start()
    try:
        warm, = pool.warm_ups()
        assert warm is not None and warm["kinds"] == list(WARM_UP_KINDS)
        assert warm["statuses"] == ["solved"] * len(WARM_UP_KINDS), warm
        for kind in WARM_UP_KINDS:
            t0 = time.perf_counter()
            reply = _wait_outcome(pool, dict(default_request(), kind=kind, id=f"first-{kind}"))
            print(f"{kind}: first plan {time.perf_counter() - t0:.3f} s after a warm-up of {warm['seconds']:.1f} s")
            assert reply["status"] == "solved", reply.get("error")
            assert reply["solver"]["cached"] is True and reply["solver"]["build_time"] == 0.0
    finally:
        pool.stop(0.0)


def test_no_warm_up_for_other_plan_functions_nor_by_default():
    for kw in ({"plan": FAKE, "warm_up": True}, {"plan": FAKE}):
        pool = WorkerPool(1, queue=0, **kw)
        pool.start()
        try:
            assert pool.warm_ups() == [None]
        finally:
            pool.stop(0.0)


def test_the_token_comes_after_the_warm_up_and_the_first_plan_finds_its_nlp():
    """The liveliness token is declared only by a started (warmed) service: once a client sees
    it, the first capture of the default shape is served from a built NLP."""
    with serving(wait=WAIT, info=False, workers=1, queue=1) as svc:
        s = svc["session"]
        end = time.monotonic() + WAIT
        while not client.discover(session=s, timeout=1.0):  # the planner token
            assert time.monotonic() < end, "no planner token"
        times, replies = [], []
        for i in range(3):
            req = dict(default_request(), kind="capture", id=f"after-token-{i}")
            while True:
                t0 = time.perf_counter()
                try:
                    reply = client.plan(req, session=s, timeout=WAIT)
                    break
                except client.NoReply:  # routes of the shared key still on their way
                    assert time.monotonic() < end, "no route to dockplan/plan"
                    time.sleep(0.05)
            times.append(time.perf_counter() - t0)
            replies.append(reply)
        print("round trips [s]:", [round(t, 3) for t in times])
        first = replies[0]
        assert first["status"] == "solved", first.get("error")
        assert first["solver"]["cached"] is True and first["solver"]["build_time"] == 0.0
        assert all(r["status"] == "solved" and r["solver"]["cached"] for r in replies)
