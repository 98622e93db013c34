"""The service over Zenoh on loopback: an in-process router, two instances, clients.

Everything on explicit ``tcp/127.0.0.1:<free port>`` endpoints with multicast scouting off.
The instances plan with the fake plan function (service.testing.fake_plan), so that these
tests exercise the Zenoh shell, the election, the pool and the client, not the solver
(tests/test_service_e2e.py does that). Replies and errors are counted exactly; every wait is
bounded.
"""
from __future__ import annotations

import json
import threading

import pytest
import zenoh

from helpers import wait_until
from service import client, protocol, testing
from service.protocol import keys
from service.serve import Service, make_config
from service.testing import fake_plan, free_port, loopback_config, valid_request

FAKE = fake_plan
WAIT = 60.0  # s: bound of every wait for Zenoh to propagate a declaration or a token
NONE = zenoh.ConsolidationMode.NONE


def get_all(session, key, payload=None, *, target=zenoh.QueryTarget.BEST_MATCHING, encoding=None, timeout=10.0):
    """Every reply to one query: list of (ok, decoded body, encoding str, replier zid)."""
    out = []
    kw = {} if encoding is None else {"encoding": encoding}
    for r in session.get(key, payload=payload, consolidation=NONE, target=target, timeout=timeout, **kw):
        who = str(r.replier_id.zid) if r.replier_id is not None else None
        if r.ok is not None:
            out.append((True, json.loads(r.ok.payload.to_bytes()), str(r.ok.encoding), who))
        else:
            raw = r.err.payload.to_bytes()
            try:
                body = json.loads(raw)
            except ValueError:  # not the service's: Zenoh's own error (e.g. a closed session)
                body = {"zenoh_error": raw.decode(errors="replace")}
            out.append((False, body, str(r.err.encoding), who))
    return out


def start_all(configs, prefix, **kw) -> list[Service]:
    """Start one Service per config concurrently, with the stand-in plan."""
    return testing.start_all(configs, prefix, plan=FAKE, **kw)


def settled(svcs: list[Service]) -> bool:
    """Every instance sees all the others, and exactly one (the smallest id) leads."""
    zids = {s.zid for s in svcs}
    return all(s.planners() >= zids for s in svcs) and [s.is_leader for s in svcs].count(True) == 1 \
        and next(s for s in svcs if s.is_leader).zid == min(zids)


@pytest.fixture(scope="module")
def router():
    ep = f"tcp/127.0.0.1:{free_port()}"
    r = zenoh.open(loopback_config("router", listen=[ep]))
    yield ep
    r.close()


@pytest.fixture(scope="module")
def pair(router):
    """Two instances behind the router, each 1 worker and a queue of 1."""
    svcs = start_all([make_config(connect=[router]) for _ in range(2)], "test/pair", workers=1, queue=1,
                     kill_grace=0.2)
    wait_until(lambda: settled(svcs), "the two instances to elect one leader")
    yield svcs
    for s in svcs:
        s.close(grace=0.0)


@pytest.fixture(scope="module")
def session(router):
    s = zenoh.open(client.session_config(connect=router))
    yield s
    s.close()


def steady(session, key: str) -> None:
    """Wait until the router's routes follow the election (bounded)."""
    payload = json.dumps(valid_request(id="probe")).encode()
    seen: list = []

    def one() -> bool:
        seen.append([(ok, who, None if ok else b) for ok, b, _, who in get_all(session, key, payload)])
        return len([x for x in seen[-1] if not (x[2] and "zenoh_error" in x[2])]) == 1

    wait_until(one, lambda: f"one answer on {key} (last answers: {seen[-3:]})")


@pytest.mark.slow
def test_exactly_one_instance_answers_the_shared_key_whatever_the_target(pair, session):
    key = keys("test/pair")["plan"]
    steady(session, key)
    leader = next(s for s in pair if s.is_leader)
    payload = json.dumps(valid_request(id="one")).encode()
    for target in (zenoh.QueryTarget.BEST_MATCHING, zenoh.QueryTarget.ALL):
        for _ in range(5):
            got = get_all(session, key, payload, target=target)
            assert len(got) == 1, got
            ok, body, enc, who = got[0]
            assert ok and body["status"] == "solved" and body["id"] == "one"
            assert enc == "application/json" and who == leader.zid
    got = get_all(session, keys("test/pair")["info"])
    assert len(got) == 1 and got[0][1]["instance"]["zid"] == leader.zid and got[0][1]["kinds"]
    assert got[0][1]["instance"]["leader"] is True and set(got[0][1]["instance"]["planners"]) == {s.zid for s in pair}


def test_each_instance_answers_its_own_key_and_is_discovered(pair, session):
    zids = sorted(s.zid for s in pair)
    wait_until(lambda: client.discover(session=session, prefix="test/pair") == zids, "both tokens")
    for s in pair:
        got = get_all(session, keys("test/pair", s.zid)["own_plan"], json.dumps(valid_request(id="own")).encode())
        assert [(ok, who) for ok, _, _, who in got] == [(True, s.zid)]
        assert client.service_info(session=session, prefix="test/pair", instance=s.zid)["instance"]["workers"] == 1


@pytest.mark.slow
def test_plan_many_spreads_a_batch_over_both_instances(pair, session):
    reqs = [valid_request(id=f"sleep:0.4#{i}") for i in range(6)]
    served: list = []
    replies = client.plan_many(reqs, session=session, prefix="test/pair", timeout=30, served_by=served)
    assert [r["status"] for r in replies] == ["solved"] * 6
    assert [r["id"] for r in replies] == [r["id"] for r in reqs]
    assert set(served) == {s.zid for s in pair}


def test_parts_fit_the_buffer_any_payload_encoding_is_accepted(pair, session):
    key = keys("test/pair")["plan"]
    steady(session, key)
    req = valid_request(id="parts", reply={"max_bytes": 4096, "samples": 150})
    for enc in (None, zenoh.Encoding.ZENOH_BYTES, zenoh.Encoding.TEXT_PLAIN, zenoh.Encoding.APPLICATION_JSON):
        raw = [r for r in session.get(key, payload=json.dumps(req).encode(), consolidation=NONE, timeout=10,
                                      **({} if enc is None else {"encoding": enc}))]
        assert all(r.ok is not None for r in raw)
        bodies = [r.ok.payload.to_bytes() for r in raw]
        assert len(bodies) >= 3 and all(len(b) <= 4096 for b in bodies)
        assert all(str(r.ok.encoding) == "application/json" for r in raw)
        parts = [json.loads(b) for b in bodies]
        assert sorted(p["part"] for p in parts) == list(range(len(parts)))
        assert len(protocol.join(parts)["t"]) == 150
    whole = client.plan(req, session=session, prefix="test/pair", timeout=10)
    assert whole["id"] == "parts" and len(whole["tau"]) == 150 and whole["verification"]["passed"]


def test_errors_are_error_replies_with_the_json_body_and_the_service_goes_on(pair, session):
    key = keys("test/pair")["plan"]
    steady(session, key)
    cases = [(b"{not json", None), (json.dumps({"kind": "align"}).encode(), "start"),
             (json.dumps(valid_request(reply={"max_bytes": 300})).encode(), "reply.max_bytes"),
             (b'{"kind":"align","start":{"pose":[0.5,0,0,0,0,NaN]}}', "start.pose[5]"), (None, None)]
    for payload, field in cases:
        got = get_all(session, key, payload)
        assert len(got) == 1, got
        ok, body, enc, _ = got[0]
        assert not ok and enc == "application/json"
        assert body["status"] == "error" and body["error"]["code"] == "invalid_request"
        assert body["error"]["field"] == field
    with pytest.raises(client.PlanError) as info:
        client.plan(valid_request(id="crash"), session=session, prefix="test/pair", timeout=30)
    assert info.value.code == "internal" and info.value.reply["id"] == "crash"
    assert client.plan(valid_request(id="fine"), session=session, prefix="test/pair", timeout=30)["status"] == "solved"


@pytest.mark.slow
def test_concurrent_clients_beyond_the_queue_get_busy_and_one_reply_each(pair, router):
    target = pair[0]
    key = keys("test/pair", target.zid)["own_plan"]
    sessions = [zenoh.open(client.session_config(connect=router)) for _ in range(3)]
    try:
        handlers = [sessions[i % 3].get(key, payload=json.dumps(valid_request(id=f"sleep:1.0#{i}")).encode(),
                                        consolidation=NONE, timeout=30) for i in range(6)]
        replies = [list(h) for h in handlers]
    finally:
        for s in sessions:
            s.close()
    assert [len(r) for r in replies] == [1] * 6
    codes = []
    for (r,) in replies:
        body = json.loads((r.ok or r.err).payload.to_bytes())
        codes.append("solved" if r.ok is not None else body["error"]["code"])
    assert codes.count("solved") == target.pool.capacity == 2
    assert codes.count("busy") == 4


def test_a_full_inbox_is_answered_busy_by_the_callback_itself(router, session):
    """inbox_max=0: every query finds the inbox full, and the callback answers busy itself."""
    (svc,) = start_all([make_config(connect=[router])], "test/inbox", workers=1, queue=0, inbox_max=0)
    try:
        key = keys("test/inbox", svc.zid)["own_plan"]
        wait_until(lambda: get_all(session, key, b"{}", timeout=2.0), "the instance's own key to be routed")
        got = get_all(session, key, json.dumps(valid_request(id="flood")).encode())
    finally:
        svc.close(grace=0.0)
    assert [(ok, b["error"]["code"]) for ok, b, _, _ in got] == [(False, "busy")]
    assert "inbox is full" in got[0][1]["error"]["message"]


def test_the_inbox_bound_is_a_setting_and_a_constructor_argument():
    from service.settings import settings

    cfg = make_config(listen=[f"tcp/127.0.0.1:{free_port()}"])
    assert Service(cfg, plan=FAKE, workers=1).inbox_max == settings()["zenoh"]["inbox_max"]
    assert Service(cfg, plan=FAKE, workers=1, inbox_max=3).inbox_max == 3
    with pytest.raises(ValueError, match="inbox_max must be >= 0"):
        Service(cfg, plan=FAKE, workers=1, inbox_max=-1)


@pytest.mark.slow
def test_the_next_instance_takes_over_when_the_leader_stops(router, session):
    svcs = start_all([make_config(connect=[router]) for _ in range(2)], "test/failover", workers=1, queue=0)
    try:
        wait_until(lambda: settled(svcs), "an election")
        key = keys("test/failover")["plan"]
        steady(session, key)
        leader = next(s for s in svcs if s.is_leader)
        other = next(s for s in svcs if s is not leader)
        leader.close(grace=0.0)
        wait_until(lambda: other.is_leader, "the successor to lead")
        steady(session, key)
        for _ in range(3):
            got = get_all(session, key, json.dumps(valid_request(id="after")).encode())
            assert [(ok, who) for ok, _, _, who in got] == [(True, other.zid)]
    finally:
        for s in svcs:
            s.close(grace=0.0)


@pytest.mark.slow
def test_shutdown_while_busy_answers_or_refuses_every_query(router, session):
    """One worker, a queue of one: two long solves fill the pool; a third query is refused at
    once (the queue is full); the instance then shuts down (grace 0.5 s) and refuses the two it
    holds (shutting down). Every query gets exactly one answer, busy, that says why. The
    arrivals are ordered (the third is sent once the pool holds two, and the shutdown begins
    once it is answered), so that which refusal each gets does not depend on timing."""
    (svc,) = start_all([make_config(connect=[router])], "test/shutdown", workers=1, queue=1)
    closed = False

    def ask(i: int):
        return session.get(key, payload=json.dumps(valid_request(id=f"sleep:30#{i}", timeout=60)).encode(),
                           consolidation=NONE, timeout=60)

    try:
        key = keys("test/shutdown")["plan"]
        steady(session, key)
        held = [ask(0), ask(1)]
        wait_until(lambda: svc.pool.in_flight == 2, "two requests in the pool")
        refused_at_once = list(ask(2))
        svc.close(grace=0.5)
        closed = True
        replies = [list(h) for h in held] + [refused_at_once]
    finally:
        if not closed:
            svc.close(grace=0.0)
    assert [len(r) for r in replies] == [1, 1, 1]
    bodies = [json.loads(r.err.payload.to_bytes()) for (r,) in replies if r.err is not None]
    assert len(bodies) == 3 and [b["error"]["code"] for b in bodies] == ["busy"] * 3
    assert [b["id"] for b in bodies] == ["sleep:30#0", "sleep:30#1", "sleep:30#2"]
    held_msgs, queue_msg = [b["error"]["message"] for b in bodies[:2]], bodies[2]["error"]["message"]
    assert all("shutting down" in m for m in held_msgs), held_msgs
    assert "queue" in queue_msg and "full" in queue_msg, queue_msg


def test_make_config_defaults_to_a_loopback_peer_without_multicast():
    cfg = make_config()
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    cfg = make_config(connect=["tcp/127.0.0.1:9"])
    assert json.loads(cfg.get_json("mode")) == "client" and json.loads(cfg.get_json("listen/endpoints")) == []
    with pytest.raises(ValueError, match="does not listen"):
        make_config(mode="client", listen=["tcp/127.0.0.1:9"], connect=["tcp/127.0.0.1:9"])


def test_make_config_passes_a_file_through_with_flags_on_top(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "router", // a comment\n listen: { endpoints: ["tcp/127.0.0.1:7999"] },'
                 ' scouting: { multicast: { enabled: false } }, queries_default_timeout: 1234 }')
    cfg = make_config(config=f, mode="peer")
    assert json.loads(cfg.get_json("mode")) == "peer"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    assert json.loads(cfg.get_json("queries_default_timeout")) == 1234


@pytest.mark.slow
def test_takeovers_never_leave_the_shared_key_unanswered(router, session):
    """A newcomer with a smaller id takes over, then leaves, then the old leader leaves: a client
    querying all along gets one reply per query, two for a moment of a takeover, never none."""
    def cfg(zid):
        c = make_config(connect=[router])
        c.insert_json5("id", json.dumps(zid))  # fixed Zenoh ids: the election's order is known
        return c

    a, b = start_all([cfg("a1"), cfg("b2")], "test/takeover", workers=1, queue=4)
    c = None
    counts: list[int] = []
    stop = threading.Event()
    key = keys("test/takeover")["plan"]
    payload = json.dumps(valid_request(id="loop")).encode()

    zenoh_errors: list = []

    def loop():
        while not stop.is_set() and len(counts) < 5000:  # bounded
            got = get_all(session, key, payload, timeout=2.0)  # fake solves are instant
            zenoh_errors.extend(b for ok, b, _, who in got if not ok and "zenoh_error" in b)
            counts.append(sum(1 for ok, b, _, who in got if "zenoh_error" not in b))

    try:
        wait_until(lambda: settled([a, b]), "a1 to lead")
        steady(session, key)
        th = threading.Thread(target=loop)
        th.start()
        (c,) = start_all([cfg("1")], "test/takeover", workers=1, queue=4)
        wait_until(lambda: c.is_leader and not a.is_leader, "the newcomer 1 to take over")
        c.close(grace=WAIT)  # what it took during the handover, it answers (instant fake solves)
        wait_until(lambda: a.is_leader, "a1 to lead again")
        a.close(grace=WAIT)
        wait_until(lambda: b.is_leader, "b2 to lead")
        n = len(counts)
        wait_until(lambda: len(counts) > n + 2, "queries after the last takeover")
        stop.set()
        th.join(WAIT)
    finally:
        stop.set()
        for s in (a, b, c):
            if s is not None:
                s.close(grace=0.0)
    # no error from Zenoh itself either: a "Timeout" would mean a router still routes queries
    # to an instance that has gone (zenoh 1.10 does, after an explicit undeclare then close)
    assert not zenoh_errors, zenoh_errors[:3]
    assert counts and 0 not in counts, {k: counts.count(k) for k in set(counts)}
    assert set(counts) <= {1, 2} and counts[-1] == 1
