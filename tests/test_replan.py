"""Replanning: ``plan_id``, ``continue`` (warm starts from a stored plan), ``start.hold``, the plan
store, the serving process's part (the job carries the continued plan, the answer the solved one,
named when filed), and a ``continue`` over Zenoh reaching the instance that made the plan.

The torque on [0, hold] is checked against the continued plan's own reply (linear between its
samples), evaluated independently with numpy on a fine grid.
"""
from __future__ import annotations

import time

import numpy as np
import pytest
import zenoh

from planner import contact_request
from planner.api import plan_request
from planner.store import PlanStore, StoredPlan, instance_of, shared_store
from service import client, handler
from service.serve import make_config
from service.testing import free_port, loopback_config, start_all

CORNER = dict(lateral_offset=(0.0707, 0.0707), lateral_speed=(0.0283, 0.0283),
              misalignment=(0.0698, 0.0494, 0.0494), rates=(0.0035, 0.0025, 0.0025))
WAIT = 120.0  # s: bound of every wait (worker start-up and NLP builds on a loaded machine)


def first_request(**extra) -> dict:
    return contact_request(0.10, **CORNER, payload_mass=12000.0, **extra)


def _lin(t, T, Y):
    """Y (N, m) linear between the times T (N,), at t (M,)."""
    return np.stack([np.interp(t, T, Y[:, j]) for j in range(Y.shape[1])], axis=-1)


def sensed(reply: dict, at: float, error=(1e-3, 0, 0, 0, 0, 0, 2e-3, 0, 0, 0, 0, 0)) -> np.ndarray:
    """The reply's state at ``at`` (pose and twist linear between samples) plus an error (12,)."""
    T = np.array(reply["t"])
    x = np.hstack([reply["pose"], reply["velocity"]])
    return _lin(np.array([at]), T, x)[0] + np.asarray(error)


def continuation(base: dict, reply: dict, at: float, hold: float | None = None, plan_id: str | None = None) -> dict:
    x = sensed(reply, at)
    start = {"pose": list(x[:6]), "velocity": list(x[6:])}
    if hold is not None:
        start["hold"] = hold
    return {**base, "start": start, "duration": reply["horizon"] - at,
            "continue": {"id": plan_id or reply["plan_id"], "at": at}}


@pytest.fixture(scope="module")
def first():
    req = first_request()
    reply = plan_request(req)
    assert reply["status"] == "solved", reply
    return req, reply


def test_solved_replies_carry_unique_plan_ids(first):
    req, reply = first
    again = plan_request(req)
    assert reply["plan_id"] != again["plan_id"]
    assert instance_of(reply["plan_id"]) == instance_of(again["plan_id"]) is not None
    assert reply["solver"]["warm_start"] is False
    refused = plan_request({**req, "kind": "nope"})
    assert refused["status"] == "error" and "plan_id" not in refused


def test_a_continue_warm_starts_from_the_plan_and_needs_fewer_iterations(first):
    req, reply = first
    cont = continuation(req, reply, 0.25)
    warm = plan_request(cont)
    cold = plan_request({**cont, "continue": {"id": "unknown-1", "at": 0.25}})
    assert warm["status"] == cold["status"] == "solved", (warm, cold)
    assert warm["solver"]["warm_start"] is True and cold["solver"]["warm_start"] is False
    assert "not known here" in cold["verification"]["note"]
    assert warm["solver"]["iterations"] < cold["solver"]["iterations"], (warm["solver"], cold["solver"])
    # held here, it starts from the torque the drives hold (no step); planned cold, from the capture's rule (zero)
    assert np.abs(np.array(warm["tau"][0]) - _lin(np.array([0.25]), np.array(reply["t"]), np.array(reply["tau"]))[0]).max() <= 1e-9 and not np.any(cold["tau"][0])
    # a replan is a plan of its own: it starts at the sensed state and names a new plan
    assert np.allclose(warm["pose"][0] + warm["velocity"][0], cont["start"]["pose"] + cont["start"]["velocity"])
    assert warm["plan_id"] not in (reply["plan_id"], cold["plan_id"])


NOISE_SIGMA = np.repeat([0.2e-3, np.radians(0.01), 0.2e-3, np.radians(0.005)], 3)  # the flight's sensor


@pytest.mark.parametrize("at, hold, draws", [(0.25, 0.1, 0), (0.25, 0.1, 4), (1.0, 0.05, 4)])
@pytest.mark.slow
def test_a_continue_from_the_plans_own_state_is_warm(first, monkeypatch, at, hold, draws):
    """A replan from the plan's state (exact, or sensed with the flight's noise: ``draws``
    draws) starts from the plan's remainder and its multipliers (the store keeps them): 2 Ipopt
    iterations (a draw may take a third), against 3 or more without the multipliers, and the
    optimum of the same problem from the cheap guess within 0.5 %."""
    import planner.solve as solve

    req, reply = first
    rng = np.random.default_rng(17)
    errors = [NOISE_SIGMA * rng.standard_normal(12) for _ in range(draws)] or [np.zeros(12)]
    conts = []
    for err in errors:
        cont = continuation(req, reply, at, hold)
        x = sensed(reply, at, err)
        conts.append({**cont, "start": {**cont["start"], "pose": list(x[:6]), "velocity": list(x[6:])}})
    warm = [plan_request(c) for c in conts]
    for w in warm:
        assert w["status"] == "solved" and w["verification"]["passed"] and w["solver"]["warm_start"], w
    its = [w["solver"]["iterations"] for w in warm]
    assert sorted(its)[(len(its) - 1) // 2] <= 2 and max(its) <= 3, its
    # the same problems (the hold applied) from the cheap guess, without the earlier multipliers
    monkeypatch.setattr(solve, "resume_multipliers", lambda *a, **k: {})
    monkeypatch.setattr(solve.Planner, "_guess_from_remainder",
                        lambda self, nlp, problem, frac, resume: self.guess(nlp, problem, frac))
    for c, w, n in zip(conts, warm, its):
        cold = plan_request(c)
        assert cold["status"] == "solved" and cold["solver"]["iterations"] > n, cold["solver"]
        assert w["objective"] == pytest.approx(cold["objective"], rel=5e-3)


@pytest.mark.parametrize("at, hold", [(0.25, 0.1), (0.1, 0.1), (1.0, 0.25)])
def test_hold_keeps_the_continued_torque_exactly(first, at, hold):
    req, reply = first
    new = plan_request(continuation(req, reply, at, hold))
    assert new["status"] == "solved" and new["solver"]["warm_start"] is True, new
    t_new, tau_new = np.array(new["t"]), np.array(new["tau"])
    assert np.any(np.isclose(t_new, hold, rtol=0, atol=1e-12)), "a sample at hold"
    fine = np.linspace(0.0, hold, 401)
    old = _lin(at + fine, np.array(reply["t"]), np.array(reply["tau"]))
    got = _lin(fine, t_new, tau_new)
    # both linear between samples, the new mesh's knots at the old kinks: equal to round-off
    assert np.abs(got - old).max() <= 1e-9 * max(1.0, np.abs(old).max())
    # and the plan takes over after hold: the torque is free there
    assert not np.allclose(_lin(np.array([hold + 0.3]), t_new, tau_new),
                           _lin(np.array([at + hold + 0.3]), np.array(reply["t"]), np.array(reply["tau"])),
                           rtol=0, atol=1e-6)


def test_hold_without_a_known_plan_is_planned_cold_and_says_so(first):
    req, reply = first
    new = plan_request(continuation(req, reply, 0.25, 0.1, plan_id="gone-7"))
    assert new["status"] == "solved" and new["solver"]["warm_start"] is False
    assert "start.hold" in new["verification"]["note"] and "not applied" in new["verification"]["note"]


@pytest.mark.parametrize("change, field, words", [
    (lambda r: {**r, "start": {**r["start"], "hold": 0.1}}, "start.hold", "needs continue"),
    (lambda r: {**r, "start": {**r["start"], "hold": 0.1}, "continue": {"id": "a-1", "at": 0.2},
                "duration": {"min": 1.0, "max": 5.0}}, "start.hold", "fixed horizon"),
    (lambda r: {**r, "start": {**r["start"], "hold": 5.0}, "continue": {"id": "a-1", "at": 0.2},
                "duration": 4.0}, "start.hold", "shorter"),
    (lambda r: {**r, "start": {**r["start"], "hold": -0.1}, "continue": {"id": "a-1", "at": 0.2}}, "start.hold", ""),
    (lambda r: {**r, "continue": {"id": "a-1"}}, "continue.at", "missing"),
    (lambda r: {**r, "continue": {"id": "a-1", "at": -1.0}}, "continue.at", ""),
    (lambda r: {**r, "continue": {"at": 1.0}}, "continue.id", "missing"),
    (lambda r: {**r, "continue": {"id": "a-1", "at": 1.0, "when": 2}}, "continue.when", "unknown"),
])
def test_malformed_replans_are_refused_naming_the_field(change, field, words):
    reply = plan_request(change(first_request()))
    assert reply["status"] == "error" and reply["error"]["code"] == "invalid_request", reply
    assert reply["error"]["field"] == field and words in reply["error"]["message"], reply["error"]


@pytest.mark.slow
def test_a_continue_past_the_plan_or_of_another_model_is_planned_cold(first):
    req, reply = first
    late = plan_request({**continuation(req, reply, 0.25), "continue": {"id": reply["plan_id"], "at": 99.0}})
    assert late["status"] == "solved" and late["solver"]["warm_start"] is False
    assert "past the end" in late["verification"]["note"]
    other = plan_request({**continuation(req, reply, 0.25), "model": {"tau_max": 5.0}})
    assert other["status"] == "solved" and other["solver"]["warm_start"] is False
    assert "other parameters" in other["verification"]["note"]


def _stored() -> StoredPlan:
    t = np.linspace(0.0, 1.0, 5)
    return StoredPlan(digest="0" * 16, kinds=("capture",), t=t, x=np.zeros((5, 12)), a=np.zeros((5, 6)),
                      tau=np.outer(t, np.ones(6)), horizons=np.array([1.0]), phase=np.zeros(5, int),
                      method="hermite-simpson", intervals=(2,), degree=None)


def test_the_store_names_what_it_files_and_keeps_the_most_recently_used_plans():
    st = PlanStore(tag="abc", size=2)
    plans = [_stored() for _ in range(3)]
    ids = [st.add(plans[0]), st.add(plans[1])]
    assert ids == ["abc-1", "abc-2"] and all(instance_of(i) == "abc" for i in ids)
    assert st.get(ids[0]) is plans[0]  # now the most recently used
    ids.append(st.add(plans[2]))
    assert ids[2] == "abc-3" and len(st) == 2 and ids[1] not in st and ids[0] in st and ids[2] in st
    assert st.get("abc-99") is None
    with pytest.raises(ValueError, match="at least 1"):
        PlanStore(size=0)
    with pytest.raises(ValueError, match="no '-'"):
        PlanStore(tag="a-b")
    assert instance_of("no-number-x") is None and instance_of("plain") is None


def test_the_serving_process_hands_the_continued_plan_and_names_the_new_one(first):
    """prepare takes the plan a continue names from the store; the worker's answer carries the
    new plan unnamed; finish files it and writes its id into the reply."""
    import json

    req, reply = first
    store = PlanStore(tag="zid0")
    held = shared_store().get(reply["plan_id"])
    payload = json.dumps({**continuation(req, reply, 0.25), "continue": {"id": "zid0-1", "at": 0.25}}).encode()
    assert handler.prepare(payload, store=store).continued is None  # not filed there yet
    assert store.add(held) == "zid0-1"
    job = handler.prepare(payload, store=store)
    assert job.continued is held
    done = handler.answer(job, handler.plan_with_planner)
    body = json.loads(done.bodies[0][1])
    assert body["solver"]["warm_start"] is True and "plan_id" not in body and done.solved is not None
    (ok, named), = handler.finish(done, store)
    body = json.loads(named)
    assert ok and body["plan_id"] == "zid0-2" and store.get("zid0-2") is done.solved
    assert done.solved.t[-1] == pytest.approx(body["horizon"])


# ------------------------------------------------------------------------------- over Zenoh
@pytest.fixture(scope="module")
def two():
    """Two instances (1 worker each, the real planner) behind a loopback router."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(loopback_config("router", listen=[ep]))
    svcs = start_all([make_config(connect=[ep]) for _ in range(2)], "test/replan", workers=1, queue=2)
    session = zenoh.open(client.session_config(connect=ep))
    end = time.monotonic() + WAIT
    zids = sorted(s.zid for s in svcs)
    while client.discover(session=session, prefix="test/replan") != zids or \
            [s.is_leader for s in svcs].count(True) != 1:
        assert time.monotonic() < end, "the two instances did not settle"
        time.sleep(0.05)
    yield svcs, session
    session.close()
    for s in svcs:
        s.close(grace=0.0)
    router.close()


def _ask(session, request, **kw):
    end = time.monotonic() + WAIT
    while True:
        try:
            return client.plan(request, session=session, prefix="test/replan", timeout=WAIT, **kw)
        except client.NoPlanner:  # the routes may not have reached the client yet
            assert time.monotonic() < end
            time.sleep(0.05)


@pytest.mark.slow
def test_a_continue_reaches_the_instance_that_made_the_plan(two):
    svcs, session = two
    follower = next(s for s in svcs if not s.is_leader)
    req = first_request(grid={"intervals": 20})
    reply = _ask(session, req, instance=follower.zid)
    assert reply["status"] == "solved" and instance_of(reply["plan_id"]) == follower.zid
    assert reply["plan_id"] in follower.store
    # the shared key is the leader's, which does not hold the plan: the client routes by the id
    new = _ask(session, continuation(req, reply, 0.25, 0.1))
    assert new["status"] == "solved" and new["solver"]["warm_start"] is True, new["solver"]
    assert instance_of(new["plan_id"]) == follower.zid
    fine = np.linspace(0.0, 0.1, 101)
    assert np.abs(_lin(fine, np.array(new["t"]), np.array(new["tau"]))
                  - _lin(0.25 + fine, np.array(reply["t"]), np.array(reply["tau"]))).max() <= 1e-9
    # asked of the leader directly, the same continue is planned cold and says so
    leader = next(s for s in svcs if s.is_leader)
    cold = _ask(session, continuation(req, reply, 0.25), instance=leader.zid)
    assert cold["solver"]["warm_start"] is False and instance_of(cold["plan_id"]) == leader.zid


@pytest.mark.slow
def test_a_continue_whose_instance_is_gone_is_planned_cold(two):
    svcs, session = two
    follower = next(s for s in svcs if not s.is_leader)
    leader = next(s for s in svcs if s.is_leader)
    req = first_request(grid={"intervals": 20})
    reply = _ask(session, req, instance=follower.zid)
    assert instance_of(reply["plan_id"]) == follower.zid
    follower.close(grace=0.0)
    end = time.monotonic() + WAIT
    while client.discover(session=session, prefix="test/replan") != [leader.zid]:
        assert time.monotonic() < end, "the follower's token did not go"
        time.sleep(0.05)
    new = _ask(session, continuation(req, reply, 0.25))
    assert new["status"] == "solved" and new["solver"]["warm_start"] is False
    assert instance_of(new["plan_id"]) == leader.zid and "not known here" in new["verification"]["note"]
