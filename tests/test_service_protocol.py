"""The service's wire format and pure handler, without a network (service.protocol, service.handler)."""
from __future__ import annotations

import json

import pytest

from planner.request import Request
from planner import store as plan_ids
from planner.store import PlanStore
from service import handler, protocol
from service.testing import fake_plan, fake_reply, valid_request

FAKE = fake_plan


def test_sample_arrays_match_the_planner():
    from planner.request import REPLY_FIELDS

    assert protocol.SAMPLE_ARRAYS == tuple(REPLY_FIELDS)


@pytest.mark.parametrize("max_bytes", [1000, 1500, 4096, 20000])
def test_split_then_join_restores_the_reply(max_bytes):
    reply = fake_reply(valid_request(id="r1"), samples=57)
    parts = protocol.split(reply, max_bytes)
    bodies = [protocol.encode(p) for p in parts]
    assert all(len(b) <= max_bytes for b in bodies)
    decoded = [json.loads(b) for b in bodies]
    assert [p["part"] for p in decoded] == list(range(len(parts)))
    assert {p["parts"] for p in decoded} == {len(parts)}
    assert all(p["id"] == "r1" for p in decoded)
    # every part carries its slice of every array, at the same samples
    for p in decoded:
        n = len(p["t"])
        assert all(len(p[k]) == n for k in protocol.SAMPLE_ARRAYS if k in reply)
        assert p["t"] == reply["t"][p["first"]:p["first"] + n]
    # scalar fields in part 0 only
    assert "verification" in decoded[0] and all("verification" not in p for p in decoded[1:])
    # round trip through JSON is exact (floats are written with repr precision)
    assert protocol.join(reversed(decoded)) == json.loads(protocol.encode(reply))


def test_split_cuts_the_gains_by_sample():
    """gain (N x 6 x 12) is cut like every array: element i of a part is sample first + i."""
    reply = fake_reply(valid_request(id="g"), samples=23)
    reply["gain"] = [[[i + 0.01 * r + 0.0001 * c for c in range(12)] for r in range(6)] for i in range(23)]
    parts = protocol.split(reply, 6000)
    assert len(parts) > 2
    for p in parts:
        assert len(p["gain"]) == len(p["t"])
        assert all(row[0][0] == p["first"] + i for i, row in enumerate(p["gain"]))
        assert len(protocol.encode(p)) <= 6000
    assert protocol.join(parts)["gain"] == reply["gain"]


def test_split_packs_parts_nearly_full():
    """Greedy packing: every part but the last could not take one more sample."""
    reply = fake_reply(valid_request(), samples=200)
    parts = protocol.split(reply, 4096)
    for p, nxt in zip(parts[:-1], parts[1:]):
        grown = dict(p)
        for k in protocol.SAMPLE_ARRAYS:
            if k in reply:
                grown[k] = p[k] + nxt[k][:1]
        assert len(protocol.encode(grown)) > 4096


def test_split_of_a_reply_without_arrays_is_one_part():
    reply = {"status": "infeasible", "reason": "torque", "id": "x"}
    parts = protocol.split(reply, 512)
    assert parts == [{"id": "x", "part": 0, "parts": 1, "first": 0, "status": "infeasible", "reason": "torque"}]
    assert protocol.join(parts) == reply


def test_split_refuses_a_max_bytes_too_small_for_one_sample():
    from planner.errors import InvalidRequest

    reply = fake_reply(valid_request(), samples=10)
    with pytest.raises(InvalidRequest, match="one sample") as info:
        protocol.split({k: v for k, v in reply.items() if k in protocol.SAMPLE_ARRAYS or k == "status"}, 300)
    assert info.value.field == "reply.max_bytes"
    with pytest.raises(InvalidRequest, match="scalar fields") as info:
        protocol.split(reply, 300)
    assert info.value.field == "reply.max_bytes"


def test_join_refuses_missing_or_mixed_parts():
    parts = protocol.split(fake_reply(valid_request(id="a"), samples=60), 1500)
    assert len(parts) >= 3
    with pytest.raises(ValueError, match="do not make"):
        protocol.join(parts[:1] + parts[2:])
    other = dict(parts[1], id="b")
    with pytest.raises(ValueError, match="different replies"):
        protocol.join([parts[0], other] + parts[2:])


def test_encode_writes_non_finite_numbers_as_null():
    assert protocol.encode({"a": [1.0, float("nan"), float("inf")]}) == b'{"a":[1.0,null,null]}'


# ------------------------------------------------------------------------- pure handler
def _error(body: bytes) -> dict:
    d = json.loads(body)
    assert d["status"] == "error"
    return d["error"]


BAD_INPUTS = [
    (b"", None),
    (b"this is not json", None),
    (b"\xff\xfe\x00garbage", None),
    (b"[1, 2, 3]", None),
    (b'"a string"', None),
    (b'{"kind": "align", "start": {"pose": [NaN, 0, 0, 0, 0, 0]}}', "start.pose[0]"),
    (b'{"kind": "align", "start": {"pose": [0.5, Infinity, 0, 0, 0, 0]}}', "start.pose[1]"),
    (b'{"kind": "align", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "timeout": -Infinity}', "timeout"),
    (json.dumps({"kind": "align"}).encode(), "start"),
    (json.dumps({"start": {"pose": [0.5, 0, 0, 0, 0, 0]}}).encode(), "kind"),
    (json.dumps(valid_request(kind="dock")).encode(), "kind"),
    (json.dumps(valid_request(colour="red")).encode(), "colour"),
    (json.dumps(valid_request(start={"pose": [0.5, 0, 0]})).encode(), "start.pose"),
    (json.dumps(valid_request(start={"pose": [[0.5, 0, 0, 0, 0, 0]]})).encode(), "start.pose"),
    (json.dumps(valid_request(start={"pose": ["0.5", 0, 0, 0, 0, 0]})).encode(), "start.pose[0]"),
    (json.dumps(valid_request(timeout="soon")).encode(), "timeout"),
    (json.dumps(valid_request(id=7)).encode(), "id"),
    (json.dumps(valid_request(reply={"max_bytes": 10})).encode(), "reply.max_bytes"),
    (json.dumps(valid_request(reply={"samples": 10 ** 9})).encode(), "reply.samples"),
    (json.dumps(valid_request(reply={"fields": ["tau", "colour"]})).encode(), "reply.fields[1]"),
    (json.dumps(valid_request(grid={"intervals": 10 ** 7})).encode(), "grid.intervals"),
    (json.dumps(valid_request(duration=1e9)).encode(), "duration"),
]


@pytest.mark.parametrize("payload,field", BAD_INPUTS, ids=[f"{i}:{f}" for i, (_, f) in enumerate(BAD_INPUTS)])
def test_handle_refuses_bad_input_naming_the_field(payload, field):
    ok, body = handler.handle(payload, plan=FAKE)
    assert not ok
    err = _error(body)
    assert err["code"] == "invalid_request"
    assert err["field"] == field
    assert err["message"]


def test_handle_refuses_a_payload_of_several_megabytes_without_parsing_it():
    big = json.dumps(valid_request(id="x" * 10, grid={"note": "y" * (4 << 20)})).encode()
    ok, body = handler.handle(big, plan=FAKE)
    assert not ok
    err = _error(body)
    assert err["code"] == "invalid_request" and "exceeds the limit" in err["message"]


def test_prepare_caps_the_timeout_and_keeps_reply_options():
    from service.settings import settings

    cap = settings()["pool"]["max_timeout"]
    job = handler.prepare(json.dumps(valid_request(id="j", timeout=cap * 10, reply={"max_bytes": 4096})).encode())
    assert job.budget == cap and job.id == "j" and job.max_bytes == 4096
    job = handler.prepare(json.dumps(valid_request()).encode())
    assert job.budget == settings()["pool"]["default_timeout"] and job.id is None


def test_handle_answers_a_good_request_and_echoes_the_id():
    ok, body = handler.handle(json.dumps(valid_request(id="good")).encode(), plan=fake_plan)
    reply = json.loads(body)
    assert ok and reply["status"] == "solved" and reply["id"] == "good"


def test_handle_parts_splits_and_failures_become_error_bodies():
    bodies = handler.handle_parts(json.dumps(valid_request(id="p", reply={"max_bytes": 2048})).encode(), plan=FAKE)
    assert len(bodies) > 1 and all(ok for ok, _ in bodies) and all(len(b) <= 2048 for _, b in bodies)
    assert protocol.join(json.loads(b) for _, b in bodies)["id"] == "p"
    ok, body = handler.handle(json.dumps(valid_request(id="raise")).encode(), plan=FAKE)
    assert not ok and _error(body)["code"] == "internal" and "fake planner failure" in _error(body)["message"]
    ok, body = handler.handle(json.dumps(valid_request(id="infeasible")).encode(), plan=FAKE)
    assert ok and json.loads(body)["status"] == "infeasible"


# ------------------------------------------------------------------ the worker's contract
class Seen:
    """A plan function of the workers' contract that keeps the jobs it was given."""

    def __init__(self):
        self.jobs: list[handler.Job] = []

    def __call__(self, job: handler.Job) -> handler.Planned:
        self.jobs.append(job)
        return fake_plan(job)


def test_the_plan_function_gets_the_validated_request_not_bytes():
    seen = Seen()
    payload = json.dumps(valid_request(id="typed", timeout=5.0, reply={"samples": 7}, model={"tau_max": 5.0})).encode()
    ok, body = handler.handle(payload, plan=seen)
    (job,) = seen.jobs
    assert ok and isinstance(job, handler.Job) and isinstance(job.request, Request)
    assert job.request.id == "typed" and job.request.samples == 7 and job.request.problem.params.tau_max == 5.0
    assert job.budget == 5.0 and job.continued is None
    # the job and its request pickle (a spawned worker gets them through a pipe)
    import pickle

    again = pickle.loads(pickle.dumps(job))
    assert again.request.problem.params.digest() == job.request.problem.params.digest()
    assert again.request.transcription == job.request.transcription


def test_a_failed_request_uses_no_plan_id_and_a_solved_one_is_filed_under_its_reply_id():
    store = PlanStore(tag="t0")
    for rid in ("raise", "infeasible", "sleep:1"):  # an internal fault, infeasible, a timeout (budget 0.01 s)
        ok, body = handler.handle(json.dumps(valid_request(id=rid, timeout=0.01)).encode(), plan=FAKE, store=store)
        assert "plan_id" not in json.loads(body)
    ok, body = handler.handle(b"not json", plan=FAKE, store=store)
    assert not ok and len(store) == 0
    ok, body = handler.handle(json.dumps(valid_request(id="ok")).encode(), plan=FAKE, store=store)
    reply = json.loads(body)
    assert ok and reply["plan_id"] == "t0-1" and len(store) == 1  # the first id: none was drawn before
    assert store.get(reply["plan_id"]).t.tolist() == reply["t"]
    # a continue of it finds it there: the job carries the plan the serving process holds
    cont = valid_request(id="next", duration=4.0, **{"continue": {"id": reply["plan_id"], "at": 1.0}})
    job = handler.prepare(json.dumps(cont).encode(), store=store)
    assert job.continued is store.get(reply["plan_id"])
    assert handler.prepare(json.dumps({**cont, "continue": {"id": "t0-9", "at": 1.0}}).encode(),
                           store=store).continued is None


def test_the_plan_id_goes_into_part_0_of_a_split_reply_within_max_bytes():
    store = PlanStore(tag="f" * plan_ids.TAG_MAX)
    bodies = handler.handle_parts(json.dumps(valid_request(id="p", reply={"max_bytes": 1500})).encode(), plan=FAKE,
                                  store=store)
    assert len(bodies) > 2 and all(ok and len(b) <= 1500 for ok, b in bodies)
    parts = [json.loads(b) for _, b in bodies]
    assert parts[0]["plan_id"] == "f" * plan_ids.TAG_MAX + "-1" and all("plan_id" not in p for p in parts[1:])
    assert protocol.join(parts)["plan_id"] in store


def test_answer_never_raises_and_keeps_no_plan_of_a_failure():
    job = handler.prepare(json.dumps(valid_request(id="raise")).encode())
    done = handler.answer(job, FAKE)
    assert done.solved is None and len(done.bodies) == 1 and not done.bodies[0][0]
    assert _error(done.bodies[0][1])["code"] == "internal"
    done = handler.answer(job, lambda j: {"status": "solved"})  # not a Planned: a fault of the plan function
    assert done.solved is None and "not a Planned" in _error(done.bodies[0][1])["message"]
    done = handler.answer(handler.prepare(json.dumps(valid_request(id="ok")).encode()), FAKE)
    assert done.solved is not None and "plan_id" not in json.loads(done.bodies[0][1])


# ------------------------------------------------------------------------ keys and plan ids
def test_keys_are_built_in_one_place():
    k = protocol.keys("dockplan/port1", "abc")
    assert k == {"plan": "dockplan/port1/plan", "info": "dockplan/port1/info",
                 "planners": "dockplan/port1/planners/*", "leaders": "dockplan/port1/leader/*",
                 "own_plan": "dockplan/port1/planner/abc/plan", "own_info": "dockplan/port1/planner/abc/info",
                 "token": "dockplan/port1/planners/abc", "leader": "dockplan/port1/leader/abc"}
    assert protocol.query_key("p", "plan") == "p/plan" and protocol.query_key("p", "info", "z") == "p/planner/z/info"
    assert protocol.zid_of(k["token"]) == protocol.zid_of(k["leader"]) == "abc"
    with pytest.raises(ValueError, match="plan and info"):
        protocol.query_key("p", "other")


def test_plan_ids_are_built_and_read_back_in_one_place():
    pid = plan_ids.plan_id("abc", 12)
    assert pid == "abc-12" and plan_ids.instance_of(pid) == "abc"
    longest = plan_ids.plan_id("a" * plan_ids.TAG_MAX, 10 ** 20 - 1)
    assert len(longest) == plan_ids.PLAN_ID_MAX and plan_ids.instance_of(longest) == "a" * plan_ids.TAG_MAX
    for bad in ("a-b", "", "a" * (plan_ids.TAG_MAX + 1), "x/y", "x*"):
        with pytest.raises(ValueError, match="no '-'"):
            plan_ids.plan_id(bad, 1)
    for not_an_id in ("plain", "no-number-x", "a*b-3", "a/b-1", "-1", "abc-"):
        assert plan_ids.instance_of(not_an_id) is None


def test_with_plan_id_is_the_encoding_with_the_field_last():
    reply = fake_reply(valid_request(id="w"), samples=30)
    pid = plan_ids.plan_id("f" * plan_ids.TAG_MAX, 10 ** 20 - 1)
    assert protocol.with_plan_id(protocol.encode(reply), pid) == protocol.encode({**reply, "plan_id": pid})
    # part 0 of a split keeps the room: with the longest id it is still within max_bytes; without
    # the room, a part 0 packed full would not be (for some sizes)
    overflow = 0
    for max_bytes in range(1000, 4000, 37):
        parts = protocol.split(reply, max_bytes, room=protocol.PLAN_ID_ROOM)
        first = protocol.with_plan_id(protocol.encode(parts[0]), pid)
        assert len(first) <= max_bytes and protocol.join([json.loads(first)] + parts[1:])["plan_id"] == pid
        naive = protocol.with_plan_id(protocol.encode(protocol.split(reply, max_bytes)[0]), pid)
        overflow += len(naive) > max_bytes
    assert overflow > 0
    with pytest.raises(ValueError):
        protocol.with_plan_id(b"{}", pid)
