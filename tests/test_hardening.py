"""Hardening: every input gets an answer of the contract, never an exception nor ``internal``.

First one plain regression test per class of input that escaped validation (numbers beyond the
float range, integers past Python's digit limit, nesting near the parser's depth limit, sequence
totals below their phases' minimum, model overrides blamed on a field the request lacks,
``reply.max_bytes`` refused only after a solve, a listen endpoint in use, the client's errors);
then property-based tests (hypothesis, derandomized, bounded examples, no deadline) of
:func:`service.handler.prepare` and of the pure handler with a plan function that records what
it was given (no solve); a few real solves last.
"""
from __future__ import annotations

import copy
import json
import re
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings as hsettings, strategies as st

import models
from models import ParameterError
from planner.errors import ERROR_CODES, InvalidRequest
from planner.json_input import size_limits
from planner.request import Request, parse, reply_floor
from service import client, handler, protocol
from service.serve import ServeError, main as serve_main
from service.settings import settings as service_settings
from service.testing import fake_plan, fake_reply, free_port, loopback_config, request_view, valid_request

ROOT = Path(__file__).resolve().parents[1]
FAKE = fake_plan
HUGE = "1" + "0" * 400    # an integer literal beyond the float range (about 1e400)
LONG = "7" * 4301         # one digit past Python's int-from-text limit (4300)
MARK = "__raw_json__"

# A request that sets every numeric field (single phase), and a sequence with per-phase lists.
FULL = valid_request(
    start={"pose": [0.5, 0.0, 0.0, 0.0, 0.0, 0.0], "velocity": [0.0] * 6},
    goal={"pose": [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]},
    duration={"min": 1.0, "max": 8.0}, timeout=30.0,
    payload={"mass": 100.0, "inertia": [[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]], "com": [0.1, 0.0, 0.0]},
    model={"m_r": 40.0, "beta": list(models.default().beta)},
    objective={"min_torque": 1.0, "min_time": 0.1}, grid={"intervals": 20, "degree": 3},
    reply={"samples": 50, "max_bytes": 4096}, id="full")
SEQ = {"kind": "sequence", "start": {"pose": [0.45, 0.0, 0.0, 0.0, 0.0, 0.0], "velocity": [-0.05, 0, 0, 0, 0, 0]},
       "duration": [5.0, {"min": 1.0, "max": 8.0}, 10.0], "grid": {"intervals": [10, 10, 10]},
       "payload": {"mass": 50.0, "inertia": [5.0, 4.0, 4.0]}}
BASES = [valid_request(), FULL, SEQ]
SEPARATE = json.loads((ROOT / "planner" / "examples" / "separate.json").read_text()) | {"grid": {"intervals": 10}}
# Requests that set every field added lately: feedback, continue with start.hold, a start
# velocity, a push-off (its separation), a sequence's phases ending in one, point-mass and 3x3
# payloads.
NEW_BASES = [
    dict(valid_request(kind="capture", start={"pose": [0.5, 0.02, 0.0, 0.0, 0.01, 0.0],
                                              "velocity": [-0.05, 0.01, 0.0, 0.0, 0.001, 0.0], "hold": 0.1}),
         duration=5.0, feedback={"Q": [1e4] * 3 + [1e6] * 3 + [1e5] * 3 + [1e6] * 3, "R": [1.0] * 6},
         payload={"mass": 12000.0, "inertia": [0.0, 0.0, 0.0], "com": [3.0, 0.0, 0.0]},
         reply={"fields": ["t", "tau", "gain"]}, **{"continue": {"id": "abc-1", "at": 0.25}}),
    dict(SEPARATE, separation={"speed": 0.1, "rate_max": 0.001}, duration=[2.0, 2.0]),
    {"kind": "sequence", "phases": ["retract", "separate"], "start": {"pose": [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]},
     "separation": {"speed": 0.05}, "payload": {"mass": 5000.0, "inertia": [[1e4, 0.0, 0.0], [0.0, 2e4, 0.0],
                                                                            [0.0, 0.0, 2e4]], "com": [2.0, 0.0, 0.0]}},
]

NUMERIC_FIELDS = [
    (FULL, "start.pose[0]"), (FULL, "start.velocity[2]"), (FULL, "goal.pose[1]"), (FULL, "duration.min"),
    (FULL, "duration.max"), (FULL, "timeout"), (FULL, "payload.mass"), (FULL, "payload.inertia[1][1]"),
    (FULL, "payload.com[2]"), (FULL, "model.m_r"), (FULL, "model.beta[3]"), (FULL, "objective.min_torque"),
    (FULL, "objective.min_time"), (FULL, "grid.intervals"), (FULL, "grid.degree"), (FULL, "reply.samples"),
    (FULL, "reply.max_bytes"), (valid_request(duration=8.0), "duration"),
    (valid_request(payload={"mass": 1.0, "inertia": [1.0, 1.0, 1.0]}), "payload.inertia[2]"),
    (SEQ, "duration[0]"), (SEQ, "duration[1].max"), (SEQ, "grid.intervals[1]"),
]


# ------------------------------------------------------------------------------ helpers
def _tokens(path: str) -> list[str | int]:
    return [int(t[1:-1]) if t.startswith("[") else t for t in re.findall(r"\[\d+\]|[^.\[\]]+", path)]


def _set(obj: Any, path: str, value: Any) -> None:
    *head, last = _tokens(path)
    for t in head:
        obj = obj[t]
    obj[last] = value


def with_raw(request: dict, path: str, raw: str) -> bytes:
    """The JSON text of ``request`` with the value at ``path`` replaced by the JSON text ``raw``."""
    obj = copy.deepcopy(request)
    _set(obj, path, MARK)
    return json.dumps(obj).replace(json.dumps(MARK), raw, 1).encode()


def _tolerant(payload: bytes) -> Any:
    """The request as the test reads it (numbers not converted, nesting up to 5000 levels, beyond
    what the decoder takes under pytest's stack), or None when it is no JSON."""
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, 20000))
    try:
        return json.loads(payload.decode("utf-8"), parse_int=lambda s: 0, parse_float=lambda s: 0.0,
                          parse_constant=lambda s: 0.0)
    except (ValueError, RecursionError):
        return None
    finally:
        sys.setrecursionlimit(old)


def _resolves(obj: Any, tokens: list[str | int]) -> bool:
    for t in tokens:
        if isinstance(t, int) and isinstance(obj, list) and t < len(obj):
            obj = obj[t]
        elif isinstance(t, str) and isinstance(obj, dict) and t in obj:
            obj = obj[t]
        else:
            return False
    return True


def assert_field_in_request(payload: bytes, err: dict) -> None:
    """``field`` is None or a dotted path of the request (the last key may be a missing one the
    request must give)."""
    field = err["field"]
    if field is None:
        return
    assert isinstance(field, str) and field, err
    obj = _tolerant(payload)
    assert obj is not None, f"field {field!r} named for a request that is no JSON: {err}"
    toks = _tokens(field)
    assert _resolves(obj, toks[:-1]), f"field {field!r} is not in the request: {err}"
    assert _resolves(obj, toks) or "missing" in err["message"], f"field {field!r} is not in the request: {err}"


def assert_contract_reply(payload: bytes, ok: bool, body: bytes) -> dict:
    """``body`` is a service/API.md reply; an error one carries a contract code (never internal) and a
    field of the request."""
    reply = json.loads(body)
    assert isinstance(reply, dict) and reply["status"] in ("solved", "infeasible", "error"), reply
    assert ok == (reply["status"] != "error")
    if reply["status"] == "error":
        err = reply["error"]
        assert err["code"] in ERROR_CODES and err["code"] != "internal", err
        assert isinstance(err["message"], str) and err["message"], err
        assert_field_in_request(payload, err)
    return reply


class Recorder:
    """A plan function of the workers' contract that records what it was given (the validated
    request and the budget) and answers a small valid reply."""

    def __init__(self):
        self.calls: list[tuple[Request, float]] = []

    def __call__(self, job: handler.Job) -> handler.Planned:
        self.calls.append((job.request, job.budget))
        return handler.Planned(reply=fake_reply(request_view(job.request), samples=5))


def refused(payload: bytes) -> dict:
    """The error object of a request the pure handler refuses before planning."""
    rec = Recorder()
    ok, body = handler.handle(payload, plan=rec)
    assert not rec.calls, "the plan function was called for a refused request"
    assert not ok
    reply = assert_contract_reply(payload, ok, body)
    assert reply["error"]["code"] == "invalid_request", reply
    return reply["error"]


def test_the_bases_are_valid():
    for base in BASES:
        rec = Recorder()
        ok, body = handler.handle(json.dumps(base).encode(), plan=rec)
        assert ok and json.loads(body)["status"] == "solved" and len(rec.calls) == 1, body


# ------------------------------------------------------- class 1, 2: numbers beyond floats
@pytest.mark.parametrize("base,path", NUMERIC_FIELDS, ids=[p for _, p in NUMERIC_FIELDS])
@pytest.mark.parametrize("raw", [HUGE, "-" + HUGE, LONG, "1e400", "-1e999", "NaN", "-Infinity"],
                         ids=["1e400-int", "-1e400-int", "4301-digits", "1e400", "-1e999", "NaN", "-Infinity"])
def test_a_number_beyond_the_float_range_is_refused_naming_its_field(base, path, raw):
    err = refused(with_raw(base, path, raw))
    assert err["field"] == path
    assert re.search(r"finite|float range", err["message"]), err


def test_a_top_level_integer_past_the_digit_limit_is_refused():
    for raw in (LONG.encode(), HUGE.encode()):
        err = refused(raw)
        assert err["field"] is None and "float range" in err["message"]


@pytest.mark.parametrize("value", [10 ** 400, -(10 ** 400), 10 ** 5000, float("inf"), float("nan")],
                         ids=["1e400", "-1e400", "1e5000", "inf", "nan"])
def test_the_python_api_refuses_numbers_beyond_floats_naming_the_field(value):
    for base, path in NUMERIC_FIELDS:
        req = copy.deepcopy(base)
        _set(req, path, value)
        with pytest.raises(InvalidRequest) as exc:
            parse(req)
        assert exc.value.field == path
    with pytest.raises(ParameterError) as exc:
        models.default().replace({"m_r": value})
    assert exc.value.name == "m_r" and "finite" in exc.value.reason
    with pytest.raises(ParameterError) as exc:
        models.default().replace({"g": [0.0, value, 0.0]})
    assert exc.value.name == "g[1]"
    with pytest.raises(ParameterError) as exc:
        models.payload_from_request({"mass": value})
    assert exc.value.name == "payload.mass"
    with pytest.raises(ParameterError) as exc:
        models.payload_from_request({"mass": 1.0, "inertia": [1.0, value, 1.0]})
    assert exc.value.name == "payload.inertia"


def test_a_payload_whose_inertia_about_the_ring_overflows_is_refused():
    """Finite inputs whose parallel-axis term m |c|^2 is no float: refused, not sent to Ipopt."""
    err = refused(json.dumps(valid_request(payload={"mass": 100.0, "com": [1e308, 0.0, 0.0]})).encode())
    assert err["field"] == "payload.com" and "overflows" in err["message"]
    assert models.payload_from_request({"mass": 1e6, "com": [1e100, 0.0, 0.0]})[1] == 1e100  # 1e206: finite


def test_the_triangle_inequality_holds_near_the_float_range():
    """Moments whose sum overflows are still compared (1 + 1e308 < 1.7e308: no rigid body)."""
    with pytest.raises(ParameterError, match="triangle inequality"):
        models.payload_from_request({"mass": 1.0, "inertia": [1.0, 1e308, 1.7e308]})
    assert models.payload_from_request({"mass": 1.0, "inertia": [1e308, 1e308, 1.7e308]})[6] == 1.7e308


def test_messages_never_echo_a_huge_value():
    """A value too long for repr is described by its size, and long values are cut."""
    with pytest.raises(ParameterError, match=r"m_r: must be finite, got an integer of about 5001 digits") as exc:
        models.default().replace({"m_r": 10 ** 5000})
    with pytest.raises(ParameterError, match=r"beta: must be a list of 6 numbers, got a list of 2 items too large") as exc:
        models.default().replace({"beta": [10 ** 5000] * 2})
    assert len(str(exc.value)) < 200
    with pytest.raises(ParameterError) as exc:
        models.default().replace({"beta": "x" * 10000})
    assert len(str(exc.value)) < 200


# ------------------------------------------------------------- class 3: nesting and sizes
@pytest.mark.parametrize("path", ["duration", "objective", "id", "timeout", "model.m_r", "reply.fields"])
@pytest.mark.parametrize("depth", [17, 984, 992])
def test_nesting_near_the_parser_limit_is_refused_naming_the_field(path, depth):
    for raw in ("[" * depth + "]" * depth, '{"a":' * depth + "1" + "}" * depth):
        err = refused(with_raw(FULL, path, raw))
        assert err["field"].startswith(path) and "nested more than 16 levels" in err["message"], err


def test_nesting_beyond_the_parser_limit_is_refused_naming_the_field():
    """Deeper than any decoder goes: found by the scan before decoding, the path still named."""
    payload = with_raw(valid_request(), "duration", "[" * 100000 + "]" * 100000)
    ok, body = handler.handle(payload, plan=Recorder())
    err = json.loads(body)["error"]
    assert not ok and err["code"] == "invalid_request"
    assert err["field"] == "duration" + "[0]" * 15 and "nested more than 16 levels" in err["message"]
    err = refused(b"[" * 100000 + b"]" * 100000)
    assert err["field"] is None and "nested too deeply" in err["message"]


def test_the_python_api_refuses_deep_and_cyclic_data():
    deep: Any = 1.0
    for _ in range(5000):
        deep = [deep]
    with pytest.raises(InvalidRequest, match="nested more than") as exc:
        parse(valid_request(duration=deep))
    assert exc.value.field.startswith("duration[0]")
    cyc = valid_request()
    cyc["model"] = {}
    cyc["model"]["self"] = cyc["model"]
    with pytest.raises(InvalidRequest, match="nested more than"):
        parse(cyc)
    with pytest.raises(InvalidRequest, match="field names must be strings") as exc:
        parse(valid_request(model={1: 2.0}))
    assert exc.value.field == "model"
    with pytest.raises(InvalidRequest, match="must be a real number") as exc:
        parse(valid_request(timeout=1j))
    assert exc.value.field == "timeout"
    with pytest.raises(InvalidRequest, match="not numpy arrays") as exc:
        parse(valid_request(start={"pose": np.zeros(6)}))
    assert exc.value.field == "start.pose"


def test_sizes_beyond_the_limits_are_refused_naming_the_field():
    lim = size_limits()
    assert lim == {"max_depth": 16, "max_string": 256, "max_items": 64, "max_keys": 64}
    cases = [
        (valid_request(id="x" * (lim["max_string"] + 1)), "id", "a string of 257 characters"),
        (valid_request(start={"pose": [0.0] * (lim["max_items"] + 1)}), "start.pose", "an array of 65 items"),
        (valid_request(model={f"p{i}": 1.0 for i in range(lim["max_keys"] + 1)}), "model", "an object of 65 fields"),
        (valid_request(model={"k" * 300: 1.0}), "model", "a field name of 300 characters"),
    ]
    for req, field, text in cases:
        err = refused(json.dumps(req).encode())
        assert err["field"] == field and text in err["message"], err
    # at the limits: the checks before the schema pass, the schema has the last word
    err = refused(json.dumps(valid_request(start={"pose": [0.0] * lim["max_items"]})).encode())
    assert err["field"] == "start.pose" and "too long" in err["message"]


# ---------------------------------------------------- class 4: lower bounds above upper ones
SHORT_TOTALS = [0.4, 1e-3, {"min": 0, "max": 0.4}, {"min": 0.2, "max": 1.0}, 1.4999]


@pytest.mark.parametrize("duration,objective", [(d, "min_torque") for d in SHORT_TOTALS]
                         + [(d, "min_time") for d in SHORT_TOTALS if isinstance(d, dict)])
def test_a_sequence_total_below_its_phases_minimum_is_refused_with_the_figures(duration, objective):
    req = dict(SEQ, duration=duration, objective=objective)
    err = refused(json.dumps(req).encode())
    hi = duration["max"] if isinstance(duration, dict) else duration
    assert err["field"] == "duration"
    assert f"at most {hi:g} s is below the 1.5 s its 3 phases need" in err["message"], err


def test_duration_bounds_out_of_order_are_refused():
    err = refused(json.dumps(valid_request(duration={"min": 5.0, "max": 1.0})).encode())
    assert err["field"] == "duration" and "exceeds max" in err["message"]
    err = refused(json.dumps(dict(SEQ, duration=[5.0, {"min": 9.0, "max": 8.0}, 10.0])).encode())
    assert err["field"] == "duration[1]" and "exceeds max" in err["message"]


def test_min_time_without_a_free_duration_names_the_duration_to_give():
    err = refused(json.dumps(valid_request(objective="min_time")).encode())
    assert err["field"] == "duration" and "free horizon: duration is missing" in err["message"]
    err = refused(json.dumps(valid_request(objective="min_time", duration=5.0)).encode())
    assert err["field"] == "duration" and "free horizon: duration is fixed" in err["message"]


# ------------------------------------------------------------ class 8: overrides blamed
@pytest.mark.parametrize("model,field,check", [
    ({"cone": 0.1}, "model.cone", "h_0"),
    ({"beta": [0.0] * 6}, "model.beta", "h_0"),
    ({"rho": [0.0] * 6}, "model.rho", "h_0"),
    ({"r_b": 2.0}, "model.r_b", "h_0"),
    ({"L_max": 0.5}, "model.L_max", "h_0"),
    ({"h_0": 0.15}, "model.h_0", "x_retracted"),
    ({"cone": 0.1, "m_r": 50.0}, "model.cone", "h_0"),  # m_r does not enter the failed check
])
def test_a_refused_override_is_named_not_the_check_it_fails(model, field, check):
    err = refused(json.dumps(valid_request(model=model)).encode())
    assert err["field"] == field
    assert err["message"].startswith(f"with this value the check of {check} fails: "), err


def test_several_overrides_entering_the_failed_check_are_all_named():
    err = refused(json.dumps(valid_request(model={"m_r": 50.0, "r_b": 2.0, "r_r": 1.9})).encode())
    assert err["field"] == "model.r_b"
    assert "with the overrides r_b, r_r together the check of h_0 fails" in err["message"]
    err = refused(json.dumps(valid_request(model={"h_0": 0.3, "cone": 0.5})).encode())
    assert err["field"] == "model.h_0" and err["message"].endswith("(with the overrides h_0, cone together)")


# ------------------------------------------------------ class 9: max_bytes before the solve
@pytest.mark.parametrize("max_bytes", [256, 300, 500, 1000])
def test_a_max_bytes_too_small_is_refused_before_the_solve(max_bytes):
    err = refused(json.dumps(valid_request(reply={"max_bytes": max_bytes})).encode())
    assert err["field"] == "reply.max_bytes"
    need = max(protocol.least_max_bytes(reply_floor(parse(valid_request()))))
    assert f"ask for reply.max_bytes >= {need}" in err["message"]


def test_the_max_bytes_floor_is_exact_on_the_floor_reply():
    """The refusal figure is the least max_bytes that split takes for the floor reply."""
    for req in (valid_request(id="r" * 200), dict(SEQ, reply={"fields": ["t", "tau"]})):
        floor = reply_floor(parse(req))
        need = max(protocol.least_max_bytes(floor))
        two = {**floor, **{k: floor[k] * 2 for k in protocol.SAMPLE_ARRAYS if k in floor}}
        assert len(protocol.split(two, need)) >= 1
        with pytest.raises(InvalidRequest):
            protocol.split(two, need - 1)
        body = json.dumps(dict(req, reply={**req.get("reply", {}), "max_bytes": need})).encode()
        handler.prepare(body)
        body = json.dumps(dict(req, reply={**req.get("reply", {}), "max_bytes": need - 1})).encode()
        with pytest.raises(InvalidRequest, match=f">= {need}"):
            handler.prepare(body)


@pytest.mark.parametrize("fields", [None, ["t", "tau"]])
def test_the_max_bytes_floor_never_exceeds_what_a_real_solved_reply_needs(fields):
    """The floor is a lower bound: a real solved reply (same request) needs at least as much in
    part 0 and per sample, so no max_bytes that could carry the plan is refused up front."""
    from planner.api import plan_request

    req = valid_request(grid={"intervals": 10}, **({"reply": {"fields": fields}} if fields else {}))
    reply = plan_request(req)
    assert reply["status"] == "solved"
    head, sample = protocol.least_max_bytes(reply_floor(parse(req)))
    real_head, real_sample = protocol.least_max_bytes(reply)
    assert head <= real_head and sample <= real_sample


# ----------------------------------------------------------------- class 10 and friction
def test_serve_on_an_endpoint_in_use_raises_serve_error_naming_it():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(loopback_config("peer", listen=[endpoint])):
        with pytest.raises(ServeError) as exc:
            serve_main(listen=[endpoint], workers=1, plan=FAKE, stop=threading.Event())
    assert isinstance(exc.value, RuntimeError)
    assert endpoint in str(exc.value) and "--listen" in str(exc.value)
    assert " at /" not in str(exc.value)  # no Rust source location


def test_serve_says_when_it_is_ready_and_when_it_stops(capsys):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ready, stop, out = threading.Event(), threading.Event(), {}
    t = threading.Thread(target=lambda: out.setdefault("rc", serve_main(
        listen=[endpoint], prefix="test/lines", workers=1, queue=0, plan=FAKE, ready=ready, stop=stop, grace=0.0)))
    t.start()
    try:
        assert ready.wait(120), "the service did not start"
        lines = capsys.readouterr()
        assert lines.out == ""
        (line,) = lines.err.strip().splitlines()
        assert line.startswith("dockplan serve: planner ") and " ready: peer, listening on " + endpoint in line
        assert "test/lines/plan" in line and "1 worker, queue 0" in line
    finally:
        stop.set()
        t.join(60)
    assert out["rc"] == 0
    lines = capsys.readouterr()
    assert lines.out == "" and re.fullmatch(r"dockplan serve: planner \S+ stopped \(test/lines\)\n", lines.err)


def test_the_client_says_no_planner_serves_the_key_at_once():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(loopback_config("peer", listen=[endpoint])):
        # A wait of 10 minutes: only an answer "at once" ends this test in time.
        with pytest.raises(client.NoPlanner) as exc:
            client.plan(valid_request(), prefix="dockplan/nope", connect=endpoint, timeout=600.0)
    msg = str(exc.value)
    assert "dockplan/nope/plan" in msg and endpoint in msg and "--prefix" in msg and "serve" in msg
    assert exc.value.code == "timeout" and isinstance(exc.value, client.NoReply)


@pytest.mark.slow
def test_the_client_says_no_answer_came_within_the_wait():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    held: list = []
    with zenoh.open(loopback_config("peer", listen=[endpoint])) as s:
        s.declare_queryable("test/held/plan", held.append)  # takes every query, answers none
        with pytest.raises(client.NoReply) as exc:
            client.plan(valid_request(), prefix="test/held", connect=endpoint, timeout=1.0)
        held.clear()
    assert not isinstance(exc.value, client.NoPlanner)
    assert "test/held/plan" in str(exc.value) and "within 1 s" in str(exc.value)


def test_the_client_says_it_cannot_connect():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(client.ConnectFailed) as exc:
        client.plan(valid_request(), connect=endpoint, timeout=1.0)
    assert isinstance(exc.value, ConnectionError) and isinstance(exc.value, zenoh.ZError)
    assert endpoint in str(exc.value) and "--connect" in str(exc.value) and "serve" in str(exc.value)


def test_request_validation_imports_without_casadi():
    code = ("import planner.errors, planner.request, service.handler, service.protocol, models; "
            "import sys; models.payload_from_request({'mass': 1.0}); "
            "assert 'casadi' not in sys.modules, 'casadi imported'")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def test_the_packages_list_their_names_and_load_them_lazily():
    import planner

    for pkg in (planner, models):
        for name in pkg.__all__:
            assert getattr(pkg, name) is not None, name
        with pytest.raises(AttributeError, match="no attribute 'nope'"):
            pkg.nope  # noqa: B018
    assert models.payload_from_request is models.model.payload_from_request
    assert planner.parse is parse


# ----------------------------------------------------------------------- property tests
def _paths(obj: Any, prefix: str = "") -> list[str]:
    out = []
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        p = f"{prefix}[{k}]" if isinstance(k, int) else (f"{prefix}.{k}" if prefix else k)
        out += [p] + _paths(v, p)
    return out


def _json_values():
    leaves = st.one_of(st.none(), st.booleans(), st.integers(-10 ** 20, 10 ** 20),
                       st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=12))
    return st.recursive(leaves, lambda c: st.lists(c, max_size=7) | st.dictionaries(st.text(max_size=8), c, max_size=5),
                        max_leaves=20).map(json.dumps)


RAW = st.one_of(
    st.sampled_from([HUGE, "-" + HUGE, LONG, "1e400", "-1e400", "1e308", "-1e308", "5e-324", "-0.0", "0", "1",
                     "2", "-1", "NaN", "Infinity", "true", "null", '""', "[]", "{}", '"min_time"', '"capture"']),
    st.integers(-10 ** 30, 10 ** 30).map(str),
    st.floats(allow_nan=False, allow_infinity=False).map(json.dumps),
    st.integers(1, 1000).map(lambda n: "[" * n + "]" * n),
    st.integers(1, 1000).map(lambda n: '{"a":' * n + "0" + "}" * n),
    st.integers(0, 100).map(lambda n: json.dumps([0.5] * n)),
    st.integers(0, 100).map(lambda n: json.dumps({f"k{i}": 0 for i in range(n)})),
    st.integers(0, 400).map(lambda n: json.dumps("s" * n)),
    _json_values(),
)


@st.composite
def mutated_requests(draw, bases: list | None = None) -> bytes:
    """A valid request with one to three mutations: a value replaced by any JSON text (huge,
    tiny, non-finite, of another type, deeply nested, long), a field removed, or an unknown
    field added."""
    req = copy.deepcopy(draw(st.sampled_from(bases or BASES)))
    raws: list[str] = []
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(req)
        op = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if op == "add" or not paths:
            where = draw(st.sampled_from([req] + [_get(req, p) for p in paths if isinstance(_get(req, p), dict)]))
            key = draw(st.text(st.characters(blacklist_characters=".[]"), min_size=1, max_size=6))
            where[key] = f"{MARK}{len(raws)}"
            raws.append(draw(RAW))
            continue
        _mutate_at(draw, req, draw(st.sampled_from(paths)), raws, delete=op == "delete")
    return _with_raws(req, raws).encode()


def _mutate_at(draw, obj: Any, path: str, raws: list[str], delete: bool) -> None:
    """Delete the value at ``path`` of ``obj``, or replace it by a marker whose JSON text (one of
    RAW) goes into ``raws``, for :func:`_with_raws`."""
    *head, last = _tokens(path)
    parent = _get(obj, "".join(f"[{t}]" if isinstance(t, int) else f".{t}" for t in head).lstrip("."))
    if delete and isinstance(parent, dict):
        del parent[last]
    else:
        parent[last] = f"{MARK}{len(raws)}"
        raws.append(draw(RAW))


def _with_raws(obj: Any, raws: list[str]) -> str:
    """The JSON text of ``obj`` with each marker replaced by its raw JSON text."""
    text = json.dumps(obj)
    for i, raw in enumerate(raws):
        text = text.replace(json.dumps(f"{MARK}{i}"), raw, 1)
    return text


EXTREME = st.one_of(st.sampled_from([1e308, -1e308, 5e-324, -5e-324, 1e-300, 0.0, -0.0, 1.0, 2, 10 ** 300,
                                     -(10 ** 300), 2 ** 63, 1.7976931348623157e308]),
                    st.floats(allow_nan=False, allow_infinity=False), st.integers(-10 ** 6, 10 ** 6))


@st.composite
def extreme_requests(draw, bases: list | None = None) -> bytes:
    """A valid request with one to four numbers replaced by extreme finite ones (the schema's
    types kept: many stay valid and reach the physics checks)."""
    req = copy.deepcopy(draw(st.sampled_from(bases or BASES)))
    numeric = [p for p in _paths(req) if isinstance(_get(req, p), (int, float)) and not isinstance(_get(req, p), bool)]
    for path in draw(st.lists(st.sampled_from(numeric), min_size=1, max_size=4, unique=True)):
        _set(req, path, draw(EXTREME))
    return json.dumps(req).encode()


def _get(obj: Any, path: str) -> Any:
    for t in _tokens(path):
        obj = obj[t]
    return obj


PROPERTY = hsettings(max_examples=300, derandomize=True, deadline=None, database=None,
                     suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@PROPERTY
@given(st.one_of(mutated_requests(), mutated_requests(NEW_BASES), extreme_requests(NEW_BASES)))
@pytest.mark.slow
def test_prepare_answers_every_mutated_request_with_a_job_or_invalid_request(payload):
    try:
        job = handler.prepare(payload)
    except InvalidRequest as exc:
        assert_field_in_request(payload, exc.to_dict())
        return
    cap = service_settings()["pool"]["max_timeout"]
    assert isinstance(job.request, Request) and 0 < job.budget <= cap


@PROPERTY
@given(st.one_of(mutated_requests(), mutated_requests(NEW_BASES), extreme_requests(NEW_BASES)))
@pytest.mark.slow
def test_the_handler_answers_every_mutated_request_within_the_contract(payload):
    rec = Recorder()
    bodies = handler.handle_parts(payload, plan=rec)
    assert len(rec.calls) <= 1
    if rec.calls:
        req, budget = rec.calls[0]
        assert isinstance(req, Request) and req.id == json.loads(payload).get("id")
        assert 0 < budget <= service_settings()["pool"]["max_timeout"]
    if len(bodies) > 1:
        parts = [json.loads(b) for ok, b in bodies]
        assert all(ok for ok, _ in bodies) and protocol.join(parts)["status"] == "solved"
        limit = json.loads(payload)["reply"]["max_bytes"]
        assert all(len(b) <= limit for _, b in bodies)
    else:
        (ok, body), = bodies
        reply = assert_contract_reply(payload, ok, body)
        assert (reply["status"] == "solved") == bool(rec.calls) or reply["status"] == "error"


@PROPERTY
@given(extreme_requests())
@pytest.mark.slow
def test_the_handler_answers_extreme_valid_numbers_within_the_contract(payload):
    rec = Recorder()
    ok, body = handler.handle(payload, plan=rec)
    reply = assert_contract_reply(payload, ok, body)
    assert ok == bool(rec.calls) and (reply["status"] == "solved") == ok


@hsettings(max_examples=200, derandomize=True, deadline=None, database=None)
@given(st.one_of(st.binary(max_size=512), _json_values().map(str.encode),
                 st.dictionaries(st.text(max_size=10), st.just(None), max_size=4).map(lambda d: json.dumps(d).encode())))
def test_the_handler_answers_any_bytes_within_the_contract(payload):
    rec = Recorder()
    ok, body = handler.handle(payload, plan=rec)
    assert_contract_reply(payload, ok, body)
    assert not ok  # none of these is a valid request (no kind and start)
    assert not rec.calls


# ---------------------------------------------------------------------------- real solves
GRID = {"intervals": 10}


@pytest.mark.slow
def test_a_real_solve_fits_the_max_bytes_floor():
    """The floor known before the solve is below what a real solved reply needs."""
    from planner.api import plan_request

    req = valid_request(id="floor", grid=GRID)
    reply = plan_request(req)
    assert reply["status"] == "solved", reply
    floor = reply_floor(parse(req))
    assert set(floor) <= set(reply)
    real_head, real_one = protocol.least_max_bytes(reply)
    head, one = protocol.least_max_bytes(floor)
    assert head <= real_head and one <= real_one


@pytest.mark.slow
@pytest.mark.parametrize("duration", [1.5, {"min": 0.0, "max": 1.6}])
def test_a_sequence_at_its_minimum_total_gets_a_contract_answer(duration):
    """The shortest total validation lets through reaches the NLP with consistent bounds."""
    from planner.api import plan_request

    payload = json.dumps(dict(SEQ, duration=duration, timeout=60.0, grid={"intervals": [6, 6, 6]})).encode()
    reply = plan_request(payload)
    assert_contract_reply(payload, reply["status"] != "error", protocol.encode(reply))


@pytest.mark.parametrize("duration", [5e-324, 1e-6, 0.001, [1.0, 1e-9, 2.0]])
def test_a_horizon_below_the_shortest_phase_is_refused_on_duration(duration):
    kind = {"kind": "sequence"} if isinstance(duration, list) else {}
    err = refused(json.dumps(valid_request(duration=duration, **kind)).encode())
    assert err["field"].startswith("duration") and "below the shortest the planner plans" in err["message"]


# =============================================================================================
# Second pass: the new surfaces (closed loop, feedback, separation, phases, start states and
# payloads; boundary, montecarlo, fly and check) under hostile input, one regression test per
# class of the fuzz campaign, then property tests of the new fields and of the commands' files.
# =============================================================================================
import dataclasses
import math
import time
import zlib

from helpers import run
import plant as plant_mod
import reference as ref
from planner import feedback as fb
from planner import verify as ver
from planner.analyses import boundary as bd
from planner.analyses import montecarlo as mc
from planner.analyses.cases import Case
from planner.api import Reply, plan_reply, plan_request, plan_validated, shared_planner
from planner.config import default_settings
from planner.contact import default_request
from planner.errors import Timeout
from planner.flight import mockup, plant as flight_plant
from planner.flight.settings import flight_settings
from planner.reports import replyfiles, summary
from planner.reports.exits import EXIT_ERROR, EXIT_INFEASIBLE, EXIT_INVALID, EXIT_OK
from planner.store import PlanStore
from runners import ListRunner

SMALL = {"intervals": 10}
CAPTURE = dict(default_request(), kind="capture", id="cap", grid=SMALL)
PARAMS = models.default()
MECH = ref.Mechanism.from_mapping(PARAMS.to_dict())


@pytest.fixture(scope="module")
def capture_reply() -> dict:
    """A real solved capture (12 t, IDSS corner) with its gains, on a small mesh."""
    reply = plan_request(dict(CAPTURE, reply={"fields": ["t", "tau", "pose", "velocity", "gain", "phase"]}))
    assert reply["status"] == "solved", reply
    return reply


@pytest.fixture(scope="module")
def separate_reply() -> dict:
    reply = plan_request(SEPARATE)
    assert reply["status"] == "solved", reply
    return reply


# --------------------------------------------- class 1: feedback weights, the filing of a plan
@pytest.mark.parametrize("feedback,field", [({"R": [1e-300] * 6}, "feedback.R"), ({"Q": [1e300] * 12}, "feedback.Q"),
                                            ({"Q": [0.0] * 12}, "feedback.Q"), ({"R": [1e7] * 6}, "feedback.R"),
                                            ({"Q": [1e4] * 3 + [0.0] + [1e6] * 2 + [1e5] * 6}, "feedback.Q[3]")])
def test_feedback_weights_outside_their_physical_range_are_refused_with_the_reason(feedback, field):
    err = refused(json.dumps(valid_request(feedback=feedback)).encode())
    assert err["field"].startswith(field), err
    assert "acceptable" in err["message"] and re.search(r"minimum|maximum", err["message"]), err
    if field == "feedback.Q[3]":  # a pose weight of 0: no stabilizing gains, and the reason says so
        assert "no stabilizing gains exist" in err["message"]


def test_the_gains_exist_and_stabilize_at_the_corners_of_the_weights_range(capture_reply):
    """Every corner of the schema's ranges gives finite gains that stabilize the end state, checked
    on the independent plant's finite-difference linearization (its error, about 1e-9 relative,
    is far below the closed loop's stability margin, the real part of its slowest pole)."""
    defs = parse_schema_defs()
    lo = [defs[k]["minimum"] for k in Q_KINDS]
    hi = [defs[k]["maximum"] for k in Q_KINDS]
    r_lo, r_hi = defs["torque_weight"]["minimum"], defs["torque_weight"]["maximum"]
    req = parse(dict(CAPTURE, reply={"fields": ["gain"]}))
    plan = shared_planner().solve(req.problem, req.transcription)
    payload = ref.payload_from_vector(np.asarray(req.problem.payload))
    P = plant_mod.Plant(MECH, payload)
    A, B = P.linearization(plan.x[-1], plan.tau[-1])
    s = default_settings()["feedback"]
    for q in (lo, hi):
        for r in (r_lo, r_hi):
            w = fb.Weights(Q=tuple(q), R=(r,) * 6)
            K = fb.gains(req.problem.params, np.asarray(req.problem.payload), plan.t, plan.x, plan.a, plan.tau, w,
                         s["substep"], max_pole=s["pole_per_cycle"] * s["control_rate"])
            assert np.all(np.isfinite(K))
            assert np.linalg.eigvals(A - B @ K[-1]).real.max() < 0, (q[0], r)


Q_KINDS = ["position_weight"] * 3 + ["angle_weight"] * 3 + ["velocity_weight"] * 3 + ["angular_velocity_weight"] * 3


def parse_schema_defs() -> dict:
    return json.loads((ROOT / "planner" / "request.schema.json").read_text())["$defs"]


def test_a_design_without_a_stabilizing_solution_is_refused_naming_feedback():
    """Q = 0 leaves the free vehicle's rigid modes unobserved (the schema refuses it; the design
    refuses it too when called directly): a refusal of the request's field, not an internal error."""
    A = np.zeros((1, 12, 12))
    A[0, :6, 6:] = np.eye(6)  # a free rigid body: a double integrator per coordinate
    B = np.zeros((1, 12, 6))
    B[0, 6:] = np.eye(6)
    with pytest.raises(fb.GainDesignError) as exc:
        fb._stationary(A[0], B[0], np.zeros((12, 12)), np.eye(6))
    assert exc.value.field == "feedback" and exc.value.code == "invalid_request"
    assert "no stabilizing feedback gains" in exc.value.message


def test_a_plan_whose_reply_fails_is_never_filed(monkeypatch):
    """The reply is built before the plan is filed: a failure of the gains files nothing (no id
    is drawn for a plan the client never hears of)."""
    def no_gains(*args, **kwargs):
        raise fb.GainDesignError("no stabilizing feedback gains exist (test)")

    monkeypatch.setattr(fb, "gains", no_gains)
    store = PlanStore(size=4)
    reply = plan_request(dict(CAPTURE, reply={"fields": ["t", "gain"]}), store=store)
    assert reply["status"] == "error" and reply["error"]["field"] == "feedback", reply
    assert len(store) == 0 and "plan_id" not in reply


# ------------------------------------------------------ class 2: separation speed, overflow
def test_a_separation_speed_beyond_its_range_is_refused_naming_it():
    for speed in (1e200, 10.5, 5e-324, 1e-5):
        err = refused(json.dumps(dict(SEPARATE, separation={"speed": speed})).encode())
        assert err["field"] == "separation.speed" and "push-off's speed lies between" in err["message"], err


def test_the_push_precheck_compares_speeds_and_never_overflows():
    """The heaviest vehicle the schema takes at the largest speed: infeasible before any solve,
    with the largest reachable speed of the energy bound computed here independently,
    sqrt(2 axial_max (stroke left + slack) / m)."""
    m = 1e300
    req = parse(dict(SEPARATE, separation={"speed": 10.0}, payload={"mass": m}))
    from planner.problem import x_max_coaxial
    from planner.solve import precheck

    reason = precheck(req.problem, shared_planner().model(req.problem.params), default_settings())
    room = x_max_coaxial(PARAMS) - SEPARATE["start"]["pose"][0]
    v_max = math.sqrt(2 * PARAMS.axial_max * (room + default_settings()["precheck"]["axial_room_slack"]) / m)
    assert reason is not None and f"below {v_max:.4g} m/s" in reason and "kinetic energy of 5e+301 J" in reason
    reason = precheck(parse(dict(SEPARATE, separation={"speed": 10.0}, payload={"mass": 1e308})).problem,
                      shared_planner().model(PARAMS), default_settings())
    assert "kinetic energy of inf J" in reason  # 1/2 m v^2 beyond floats: compared as speeds all the same


# ------------------------------------------------------------------ class 3: budgets are bounds
def test_the_resampled_verification_looks_at_the_deadline_and_agrees_with_one_run(capture_reply):
    """verify_chunked is the one open-loop re-simulation cut into chunks: the same figures as
    verify on the whole (to RK4's own error bound, the chunks being integrated separately), and a
    Timeout before any work past the deadline."""
    req = parse(CAPTURE)
    plan = shared_planner().solve(req.problem, req.transcription)
    s = plan.sample(np.linspace(0.0, float(plan.t[-1]), 400))
    payload, push = ver.problem_samples(req.problem, s["phase"])
    whole = ver.verify(req.problem.params, s["t"], s["x"], s["tau"], payload, req.problem.constraints).verification
    parts = ver.verify_chunked(req.problem.params, s["t"], s["x"], s["tau"], payload, req.problem.constraints,
                               push=push, chunk=64)
    assert parts.passed == whole.passed and parts.mode == whole.mode
    bound = max(whole.error_bound["position"], parts.error_bound["position"])
    assert abs(parts.max_pose_error - whole.max_pose_error) <= 2 * bound + 1e-12
    assert parts.limit_violations.keys() == whole.limit_violations.keys()
    for k, w in whole.worst.items():
        assert parts.worst[k]["value"] == pytest.approx(w["value"], rel=1e-6, abs=1e-9), k
    with pytest.raises(Timeout, match="re-simulating the reply's 400 samples"):
        ver.verify_chunked(req.problem.params, s["t"], s["x"], s["tau"], payload, None, chunk=64,
                           deadline=time.monotonic() - 1.0)


def test_the_gains_look_at_the_deadline(capture_reply):
    req = parse(CAPTURE)
    plan = shared_planner().solve(req.problem, req.transcription)
    w = fb.Weights.from_settings(default_settings())
    with pytest.raises(Timeout, match="feedback gains"):
        fb.gains(req.problem.params, np.asarray(req.problem.payload), plan.t, plan.x, plan.a, plan.tau, w,
                 deadline=time.monotonic() - 1.0)


def test_a_budget_spent_on_the_reply_is_a_timeout_reply_and_nothing_is_filed(monkeypatch):
    def late(self, plan, problem, samples, *, deadline=math.inf):
        raise Timeout("the wall-clock budget ran out while re-simulating the reply's samples (test)")

    monkeypatch.setattr(type(shared_planner()), "resampled", late)
    reply, solved = plan_validated(parse(dict(CAPTURE, reply={"samples": 100})))
    assert reply["status"] == "error" and reply["error"]["code"] == "timeout" and solved is None
    assert reply["solver"]["iterations"] > 0  # the solve's own figures come with it


def test_hard_stop_ends_the_process_with_the_report_at_its_bound():
    code = ("import sys, time; sys.path.insert(0, '.');"
            "from planner.reports.exits import hard_stop\n"
            "with hard_stop(0.2, lambda: (print('stopped at the bound'), 4)[1]):\n"
            "    time.sleep(600)\n"
            "print('never')")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == EXIT_ERROR and r.stdout.strip() == "stopped at the bound", r


def test_cli_plan_has_a_budget_by_default_and_honours_timeout(capsys):
    code, out, _ = run(capsys, "plan", "--timeout", "1e-9", "--intervals", "4")
    assert code == EXIT_ERROR and "error         timeout: the wall-clock budget ran out" in out


# -------------------------------------------------------- class 4: a hold past the plan's end
def test_a_hold_past_the_continued_plans_end_flies_its_holding_torque_exactly():
    """continue.at + hold beyond the continued plan's end: the new plan's torque on [0, hold] is
    the old plan's (linear between its samples, its last one after its end), to round-off, at
    every sample of the new plan there (both are linear between samples and share the knots)."""
    store = PlanStore(size=4)
    first = plan_request(CAPTURE, store=store)
    t0, tau0 = np.asarray(first["t"]), np.asarray(first["tau"])
    T = float(t0[-1])
    at, hold = T - 0.3, 0.6
    q = [float(np.interp(at, t0, np.asarray(first["pose"])[:, j])) for j in range(6)]
    w = [float(np.interp(at, t0, np.asarray(first["velocity"])[:, j])) for j in range(6)]
    again = plan_request(dict(CAPTURE, start={"pose": q, "velocity": w, "hold": hold}, duration=2.0,
                              **{"continue": {"id": first["plan_id"], "at": at}}), store=store)
    assert again["status"] == "solved" and again["solver"]["warm_start"], again
    t, tau = np.asarray(again["t"]), np.asarray(again["tau"])
    on = t <= hold * (1 + 1e-12)
    flown = np.stack([np.interp(np.minimum(at + t[on], T), t0, tau0[:, j]) for j in range(6)], axis=-1)
    assert np.abs(tau[on] - flown).max() <= 1e-9


# ---------------------------------------------------------- classes 5, 6: check of saved replies
def _mutations(reply: dict) -> dict[str, dict]:
    n = len(reply["t"])
    out = {
        "phase index out of range": dict(reply, phase=[7] * n),
        "negative phase": dict(reply, phase=[-1] * n),
        "push without t_end": dict({k: v for k, v in reply.items() if k != "phase"},
                                   phases=[{"kind": "push", "t_start": 0.0}, reply["phases"][1]]),
        "constraints a number": dict(reply, constraints=5),
        "constraints a string": dict(reply, constraints="torque"),
        "unknown constraint": dict(reply, constraints=["nope"]),
        "tau 1e308": dict(reply, tau=[[1e308] * 6] * n),
        "tau null": dict(reply, tau=[[None] * 6] * n),
        "t decreasing": dict(reply, t=reply["t"][::-1]),
        "t far beyond any horizon": dict(reply, t=[x * 1e300 for x in reply["t"]]),
        "phase kind unknown": dict(reply, phases=[dict(p, kind="nope") for p in reply["phases"]]),
        "t_end out of the samples": dict(reply, phases=[dict(reply["phases"][0], t_end=1e308), reply["phases"][1]]),
        "payload a string": dict(reply, payload="x"),
        "overrides a list": dict(reply, model_overrides=[1]),
        "override unknown": dict(reply, model_overrides={"nope": 1.0}),
        "status unknown": dict(reply, status=5),
        "a 401-digit torque": dict(reply, tau=[[10 ** 400] * 6] + reply["tau"][1:]),
    }
    return out


@pytest.mark.slow
def test_check_of_a_malformed_reply_is_one_line_naming_the_field_or_a_failed_check(separate_reply, tmp_path, capsys):
    """Every malformed file of the campaign's kinds, in every format plan -o writes: exit 2 with
    the field named, or (a motion beyond floats) exit 3, never a traceback, never passed."""
    for name, bad in _mutations(separate_reply).items():
        for ext in (".json", ".npz", ".csv"):
            f = tmp_path / f"{re.sub(r'[^a-z0-9]+', '_', name)}{ext}"
            try:
                replyfiles.write_reply(bad, f)
            except (TypeError, ValueError, OverflowError):
                continue  # a format that cannot hold it (the .npz and .csv carry numbers only)
            code, out, err = run(capsys, "check", f)
            assert code in (EXIT_INVALID, EXIT_INFEASIBLE), (name, ext, code, out, err)
            if code == EXIT_INVALID:
                assert "dockplan check: error:" in err and "Traceback" not in err, (name, ext, err)
            else:
                assert "FAILED" in out, (name, ext, out)


def test_check_names_the_unknown_limit_and_refuses_it(separate_reply, capture_reply, tmp_path, capsys):
    for cons, field in ((["torque", "nope"], "constraints[1]"), ("torque", "constraints"), (5, "constraints")):
        f = tmp_path / "r.json"
        f.write_text(json.dumps(dict(separate_reply, constraints=cons)))
        code, _, err = run(capsys, "check", f)
        assert code == EXIT_INVALID and f"[field {field}]" in err, err
    with pytest.raises(ver.ReplyError) as exc:
        ver.check_reply(dict(separate_reply, constraints=["nope"]))
    assert exc.value.field == "constraints[0]"
    f.write_text(json.dumps(dict(capture_reply, constraints=[])))  # every switch off (no push either): it says so
    code, out, _ = run(capsys, "check", f)
    assert "no limit checked (none is enabled)" in out and "limit excess" not in out


def test_damaged_reply_files_are_one_line(separate_reply, tmp_path, capsys):
    good = replyfiles.write_reply(separate_reply, tmp_path / "good.npz")
    raw = good.read_bytes()
    cases: dict[str, bytes | None] = {f"cut{k}.npz": raw[: len(raw) * k // 8] for k in range(1, 8)}
    for start in (0, 40, 200):
        for stride in (53, 97, 211, 1009):  # bytes flipped all through: headers, directory, data
            damaged = bytearray(raw)
            for i in range(start, len(damaged), stride):
                damaged[i] ^= 0xFF
            cases[f"flip{start}-{stride}.npz"] = bytes(damaged)
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
    np.savez(tmp_path / "deep.npz", reply_json=np.array("[" * 100000 + "]" * 100000))
    replyfiles.write_reply(separate_reply, tmp_path / "m.csv")
    meta = json.loads((tmp_path / "m.meta.json").read_text())
    for name, arrays in (("a", "x"), ("b", {"tau": {"ndim": 3, "shape": [7, 7]}}), ("c", {"tau": 5})):
        (tmp_path / f"{name}.csv").write_text((tmp_path / "m.csv").read_text())
        (tmp_path / f"{name}.meta.json").write_text(json.dumps(dict(meta, arrays=arrays)))
        cases[f"{name}.csv"] = None
    for name in cases:
        code, _, err = run(capsys, "check", tmp_path / name)
        assert code == EXIT_INVALID and "cannot read" in err, (name, err)
    assert zlib  # the decompression error of a damaged archive is one of these refusals


def test_a_reply_checks_alone_against_other_parameters(separate_reply, tmp_path, capsys):
    """check REPLY --set tau_max=X needs no --request: the reply's own payload and limits with
    the parameter changed. Below the plan's peak torque (read from its arrays here) it fails,
    naming the torque; above it passes."""
    f = tmp_path / "r.json"
    f.write_text(json.dumps(separate_reply))
    peak = float(np.max(np.abs(separate_reply["tau"])))
    code, out, _ = run(capsys, "check", f, "--set", f"tau_max={0.5 * peak}")
    assert code == EXIT_INFEASIBLE and "torque" in out and "FAILED" in out, out
    code, out, _ = run(capsys, "check", f, "--set", f"tau_max={2 * peak}")
    assert code == EXIT_OK and out.splitlines()[0].endswith(": passed"), out


# -------------------------------------------------------------------- class 7: boundary inputs
def _boundary_case(request: Any, name: str = "c") -> Case:
    return Case(name=name, source="test", text=json.dumps(request) if isinstance(request, dict) else str(request),
                request=request if isinstance(request, dict) else None)


def test_a_case_with_a_number_beyond_floats_is_invalid_naming_the_field():
    req = dict(CAPTURE, start={"pose": CAPTURE["start"]["pose"], "velocity": [-(10 ** 400), 0, 0, 0, 0, 0]})
    runner = ListRunner(lambda rs: pytest.fail("no probe is planned"))
    [row] = bd.find_boundaries([_boundary_case(req)], runner, progress=False)
    assert row.status == "invalid" and row.reason.startswith("start.velocity[0]: an integer of about 401 digits")


def test_a_push_off_case_on_a_twist_axis_is_refused_with_the_axis_to_use():
    for axis in ("closing_speed", "lateral_speed", "rate"):
        [row] = bd.find_boundaries([_boundary_case(SEPARATE)], ListRunner(lambda rs: []), axis=axis, progress=False)
        assert row.status == "invalid" and "--axis separation_speed" in row.reason, row


def test_the_tolerance_is_bounded_by_the_float_spacing_and_the_bisection_ends():
    with pytest.raises(ValueError, match="below the float resolution"):
        bd.axis_range("closing_speed", tol=1e-17)
    finest = 2 * float(np.spacing(0.5))
    edge = 0.1234567  # feasible up to here: solved below, infeasible above (a synthetic planner)
    runner = ListRunner(lambda rs: [{"status": "solved" if bd.axis_value(r, "closing_speed") <= edge else "infeasible",
                                     "reason": "torque limit: x"} for r in rs])
    [row] = bd.find_boundaries([_boundary_case(CAPTURE)], runner, tol=finest, progress=False)
    lo, hi = row.bracket
    assert row.status == "bracketed" and lo <= edge < hi and hi - lo <= finest
    assert len(runner.calls) <= 2 + math.ceil(math.log2(0.5 / finest))  # each round halves the bracket


def test_boundary_refuses_output_folders_it_cannot_make(tmp_path, capsys):
    cases = tmp_path / "c.jsonl"
    cases.write_text(json.dumps(CAPTURE) + "\n")
    (tmp_path / "out.replies").write_text("a file where the replies' folder goes")
    code, _, err = run(capsys, "boundary", cases, "-o", tmp_path / "out.json", "--no-progress")
    assert code == EXIT_INVALID and "-o" in err and "cannot make" in err, err


# ------------------------------------------------------------------ class 8: montecarlo inputs
@pytest.fixture()
def study_dict() -> dict:
    import tomllib

    return tomllib.loads((ROOT / "planner" / "examples" / "dispersion.toml").read_text())


def test_study_files_that_cannot_be_a_study_are_refused_naming_what(study_dict, tmp_path, capsys):
    src = (ROOT / "planner" / "examples" / "dispersion.toml").read_bytes()
    files = {"nonutf.toml": src + b"\n# \xff\xfe\n", "deep.json": ('{"nominal": ' + "[" * 5000 + "]" * 5000 + "}").encode()}
    big = copy.deepcopy(study_dict)
    big["dispersions"]["closing_speed"]["sigma"] = MARK
    files["big.json"] = json.dumps(big).replace(json.dumps(MARK), HUGE).encode()
    wide = copy.deepcopy(study_dict)
    wide["dispersions"]["payload_mass"] = {"distribution": "uniform", "low": -1e308, "high": 1e308}
    files["wide.json"] = json.dumps(wide).encode()
    normal = copy.deepcopy(study_dict)
    normal["dispersions"]["lateral_offset_z"]["sigma"] = 1e308
    files["normal.json"] = json.dumps(normal).encode()
    expected = {"nonutf.toml": "not UTF-8", "deep.json": "nested", "big.json": "dispersions.closing_speed.sigma: an "
                "integer of about 401 digits", "wide.json": "dispersions.payload_mass: draws values beyond the float "
                "range", "normal.json": "dispersions.lateral_offset_z: draws values beyond the float range"}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(mc.StudyError, match=re.escape(expected[name])):
            mc.load_study(tmp_path / name)
        code, _, err = run(capsys, "montecarlo", tmp_path / name, "-n", 4, "-o", tmp_path / f"out-{name}")
        assert code == EXIT_INVALID and expected[name] in err, err
        assert not (tmp_path / f"out-{name}").exists()


def test_the_number_of_samples_is_bounded_before_any_work(tmp_path, capsys):
    most = mc.study_settings().max_samples
    with pytest.raises(mc.StudyError, match=f"1 to {most}"):
        mc.sample_count(most + 1)
    assert mc.sample_count(most) == most
    code, _, err = run(capsys, "montecarlo", ROOT / "planner" / "examples" / "dispersion.toml", "-n", 10 ** 9, "-o",
                           tmp_path / "out")
    assert code == EXIT_INVALID and "-n: the number of samples must be 1 to" in err and not (tmp_path / "out").exists()


def test_a_uniform_over_the_float_range_draws_finite_values():
    d = mc.Dispersion(quantity="x_c", distribution="uniform", low=-1e308, high=1e308)
    u = np.array(mc._DESIGN_ENDS)
    assert np.all(np.isfinite(d.ppf(u))) and d.ppf(np.array([0.5]))[0] == 0.0


# ------------------------------------------------------------------------ class 9: fly inputs
@pytest.mark.parametrize("text,what", [("mass=1e308", "mismatch mass"), ("inertia=1e-300", "mismatch inertia"),
                                       ("com=1e6", "mismatch com"), ("mass=0", "mismatch mass")])
def test_a_mismatch_beyond_its_physical_range_is_refused(text, what, capsys):
    with pytest.raises(ValueError, match=what):
        flight_plant.parse_mismatch(text)
    code, _, err = run(capsys, "fly", "--mismatch", text)
    assert code == EXIT_INVALID and what in err


@pytest.mark.parametrize("text", ["1e308,0,0,0", "0,1e308,0,0", "0,0,1e308,0", "0,0,0,1e308", "-1,0,0,0"])
def test_sensor_noise_beyond_its_physical_range_is_refused(text):
    with pytest.raises(ValueError, match="noise"):
        mockup.parse_noise(text)


@pytest.mark.parametrize("rate,hold", [(1e-308, None), (1e6, None), (None, 5e-324)])
def test_replan_rates_and_holds_outside_what_can_be_flown_are_refused(rate, hold):
    with pytest.raises(ValueError, match="replan rate|hold"):
        flight_settings().replace(replan_rate=rate, hold=hold)


def test_a_nan_in_a_flight_is_a_failure_never_within_the_targets():
    s = flight_settings()
    X = np.zeros((3, 12))
    X[2, 6] = np.nan
    U, legs = np.zeros((2, 6)), np.full((3, 6), 0.6)
    reply = {"limits": {"tau_max": 4.0, "L_min": 0.4, "L_max": 0.86, "axial_max": 3000.0}}
    m = mockup._margins(X, U, legs, np.zeros((3, 4)), reply, s)
    assert not m.met and any("diverged" in f for f in m.failures) and any("end speed" in f for f in m.failures)


# ------------------------------------------------------------- class 10: infeasibility reasons
@pytest.mark.slow
def test_no_fixed_torque_nor_the_push_floor_is_named_as_a_limit_and_a_failed_restoration_says_so():
    """An align far too short for its misalignment: infeasible. Its reason names no torque at the
    fixed start value (0 N m: 0 % of tau_max); the same last iterate under Ipopt's
    Restoration_Failed (no certificate) names only violated limits, or says none was shown to bind."""
    pl = shared_planner()
    req = parse(valid_request(start={"pose": [0.68, 0.036, 0.094, 0.096, 0.036, 0.043]}, duration=0.8,
                              grid=SMALL, payload={"mass": 500.0, "inertia": [1000.0, 2000.0, 2000.0],
                                                   "com": [3.0, 0.0, 0.0]}))
    plan = pl.solve(req.problem, req.transcription)
    assert plan.status == "infeasible", plan.reason
    assert "+0.000 N m" not in plan.reason and "binding: " in plan.reason
    nlp, _ = pl.nlp(req.problem, req.transcription)
    frac = np.full(SMALL["intervals"], 1.0 / SMALL["intervals"])
    res, given = nlp.solve(req.problem, frac, pl.guess(nlp, req.problem, frac))
    failed = dataclasses.replace(res, status="Restoration_Failed")
    text = pl._infeasibility_reason(nlp, req.problem, failed, given, nlp.layout.times(nlp.layout.unpack(res.x)[0], frac))
    assert text.startswith("Ipopt: Restoration_Failed")
    if "binding: " in text:  # only what the last iterate violates
        assert "horizon" not in text
    else:
        assert "no limit was shown to bind at the last iterate" in text


@pytest.mark.slow
def test_the_push_floor_is_named_as_the_push_not_as_the_axial_limit():
    """A 500 kg push-off at 0.35 m/s from 0.25 m (a campaign case): Ipopt proves it infeasible
    with the push's floor of zero axial load binding; the reason names the push (the ring cannot
    pull), never "interface axial load: 0.0 N (axial_max = 3000 N)", a limit at 0 % of its value."""
    reply = plan_request({"kind": "separate", "grid": {"intervals": 16}, "start": {"pose": [0.2545828, 0, 0, 0, 0, 0]},
                          "separation": {"speed": 0.3513796}, "timeout": 120,
                          "payload": {"mass": 500, "inertia": [1000, 2000, 2000], "com": [3.0, 0, 0]}})
    assert reply["status"] == "infeasible", reply
    assert "push: the ring cannot pull the released vehicle" in reply["reason"], reply["reason"]
    assert not re.search(r"interface axial load: 0\.0 N", reply["reason"]), reply["reason"]


# -------------------------------------------------------------- class 11: point-mass payloads
@pytest.mark.slow
def test_a_point_mass_payload_is_planned_true_segment_by_segment():
    """12 t on the axis with no inertia of its own: the roll is the ring's 16 kg m^2 against the
    capture's leg loads, unstable in open loop (a state error grows > 500 times along the plan),
    so the plan is verified segment by segment. Checked independently: each segment flown on the
    numpy plant (DOP853) from its planned state under the reply's torques ends within the pose
    tolerance of the next planned state."""
    req = dict(kind="align", payload={"mass": 12000.0, "inertia": [0.0, 0.0, 0.0], "com": [3.0, 0.0, 0.0]},
               start={"pose": [0.5, 0.05, 0.0, 0.0, 0.03, 0.0]})
    reply = plan_request(req)
    v = reply["verification"]
    assert reply["status"] == "solved" and v["mode"] == "segments" and "unstable in open loop" in v["note"], reply
    assert v["open_loop"]["max_pose_error"] > v["tolerances"]["pose"]  # why: the open loop departs
    P = plant_mod.Plant(MECH, ref.payload_from_vector(models.payload_from_request(req["payload"])), rtol=1e-9,
                        atol=1e-11)
    t, tau = np.asarray(reply["t"]), np.asarray(reply["tau"])
    X = np.hstack([reply["pose"], reply["velocity"]])
    worst = 0.0
    for k in range(0, len(t) - 1, 8):  # every 8th segment: the check is the same for each
        law = lambda s, k=k: tau[k] + (s - t[k]) / (t[k + 1] - t[k]) * (tau[k + 1] - tau[k])  # noqa: E731
        x1 = P.fly(X[k], law, float(t[k]), float(t[k + 1]))
        worst = max(worst, float(np.abs(x1[0:3] - X[k + 1, 0:3]).max()))
    assert worst <= v["tolerances"]["pose"]


# ------------------------------------------------------------------- class 12: denormal holds
@pytest.mark.parametrize("hold", [5e-324, 1e-300, 1e-4])
def test_a_hold_below_the_shortest_is_refused_naming_start_hold(hold):
    req = valid_request(start={"pose": [0.5, 0, 0, 0, 0, 0], "hold": hold}, duration=5.0,
                        **{"continue": {"id": "p-1", "at": 0.1}})
    err = refused(json.dumps(req).encode())
    assert err["field"] == "start.hold" and "shortest hold" in err["message"]



# -------------------------------------------------- property tests of the new fields and files
FILE_PROPERTY = hsettings(max_examples=60, derandomize=True, deadline=None, database=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                                 HealthCheck.function_scoped_fixture])


def test_the_new_bases_are_valid():
    for base in NEW_BASES:
        job = handler.prepare(json.dumps(base).encode())
        assert isinstance(job.request, Request)


@pytest.fixture(scope="module")
def tiny_reply() -> dict:
    """A real push-off on the smallest mesh (17 samples): cheap to re-simulate many times."""
    reply = plan_request(dict(SEPARATE, grid={"intervals": 4}))
    assert reply["status"] == "solved", reply
    return reply


def _json_mutation(draw, obj: dict) -> str:
    """The JSON text of ``obj`` with one to three values replaced (by any JSON text of RAW) or
    fields removed."""
    obj = copy.deepcopy(obj)
    raws: list[str] = []
    for _ in range(draw(st.integers(1, 3))):
        _mutate_at(draw, obj, draw(st.sampled_from(_paths(obj))), raws, delete=draw(st.booleans()))
    return _with_raws(obj, raws)


@FILE_PROPERTY
@given(st.data())
@pytest.mark.slow
def test_check_answers_every_mutated_reply_file_with_a_verdict_or_one_line(tiny_reply, tmp_path, capsys, data):
    f = tmp_path / "r.json"
    f.write_text(_json_mutation(data.draw, tiny_reply))
    code, out, err = run(capsys, "check", f)
    assert code in (EXIT_OK, EXIT_INVALID, EXIT_INFEASIBLE), (code, out, err)
    if code == EXIT_INVALID:
        assert err.startswith("dockplan check: error:") and "Traceback" not in err, err
    else:  # the verdict is the first line's (a later line may quote the reply's own: "says: passed")
        verdict = out.splitlines()[0]
        assert verdict.startswith("verification  ") and verdict.endswith(": passed") == (code == EXIT_OK), out


@FILE_PROPERTY
@given(st.data())
def test_boundary_answers_every_mutated_case_with_a_row(data):
    """Case lines mutated anywhere: every case gets a row of the contract's statuses (probes
    answered by the pure handler with a fake plan: validation is real, no solve runs)."""
    text = _json_mutation(data.draw, data.draw(st.sampled_from([CAPTURE, SEPARATE] + NEW_BASES)))
    case = Case(name="c", source="test", text=text, request=_tolerant_object(text))
    runner = ListRunner(lambda rs: [json.loads(handler.handle(r if isinstance(r, str) else json.dumps(r).encode(),
                                                              plan=Recorder())[1]) for r in rs])
    axis = data.draw(st.sampled_from(list(studies_axes())))
    [row] = bd.find_boundaries([case], runner, axis=axis, progress=False)
    assert row.status in bd.ROW_STATUSES


def studies_axes():
    from planner.analyses.studies import AXES

    return AXES


def _tolerant_object(text: str) -> dict | None:
    try:
        obj = json.loads(text)
    except ValueError:
        return None
    return obj if isinstance(obj, dict) else None


@FILE_PROPERTY
@given(st.data())
def test_montecarlo_reads_every_mutated_study_file_or_refuses_it_in_one_line(study_dict, tmp_path, data):
    f = tmp_path / "study.json"
    f.write_text(_json_mutation(data.draw, study_dict))
    try:
        study = mc.load_study(f)
    except mc.StudyError as exc:
        assert str(exc) and "Traceback" not in str(exc)
        return
    values = mc.draw(study, 4, seed=1)
    assert np.all(np.isfinite(values))
    assert len(mc.sample_requests(study, values)) == 4


@FILE_PROPERTY
@given(st.text(max_size=40), st.text(max_size=40),
       st.one_of(st.none(), st.floats(allow_nan=True)), st.one_of(st.none(), st.floats(allow_nan=True)))
def test_fly_options_are_taken_or_refused_with_a_value_error(mismatch, noise, rate, hold):
    for parse_option, text in ((flight_plant.parse_mismatch, mismatch), (mockup.parse_noise, noise)):
        try:
            parse_option(text)
        except ValueError as exc:
            assert str(exc)
    try:
        s = flight_settings().replace(replan_rate=rate, hold=hold)
    except ValueError as exc:
        assert str(exc)
    else:
        assert s.replan_rate == 0 or 1 / s.replan_rate >= 1 / s.control_rate


# ------------------------------------------------------------- what a new user tripped over
def test_the_summary_states_the_payload_or_that_there_is_none(capture_reply):
    lines = summary.summarize_reply(capture_reply)
    assert lines[2] == ("payload       12000 kg, centre of mass (3.000, 0.000, 0.000) m, inertia (24000, 48000, "
                        "48000) kg m^2")
    empty = summary.summarize_reply(dict(capture_reply, payload={"mass": 0.0, "inertia": [[0.0] * 3] * 3,
                                                                 "com": [0.0] * 3}))
    assert "payload       none: the ring alone (the request gives no payload, or one of mass 0)" in empty
    point = summary.summarize_reply(dict(capture_reply, payload={"mass": 5.0, "inertia": [[0.0] * 3] * 3,
                                                                 "com": [1.0, 0.0, 0.0]}))
    assert any(ln.endswith("(a point mass)") for ln in point)


def test_a_replans_summary_says_it_was_planned_cold_and_its_hold_not_applied():
    reply = plan_request(dict(CAPTURE, start=dict(CAPTURE["start"], hold=0.1), duration=4.0,
                              **{"continue": {"id": "nobody-7", "at": 0.5}}))
    assert reply["status"] == "solved" and reply["solver"]["warm_start"] is False
    note = [ln for ln in summary.summarize_reply(reply) if ln.startswith("note          ")]
    assert note and "planned cold: plan 'nobody-7' is not known here" in note[0]
    assert "start.hold = 0.1 s not applied" in note[0]


def test_the_verification_line_gives_each_figure_against_its_tolerance_in_its_unit():
    ver = {"max_pose_error": 2.23e-5, "max_angle_error": math.radians(3.27e-4), "max_limit_violation": 0.0,
           "max_alpha_error": 1.39e-2, "max_alpha_dot_error": 4.99e-3, "mode": "open-loop", "integrator": "rk4",
           "tolerances": {"pose": 5e-4, "angle": math.radians(0.05), "limit": 1e-3}, "passed": True}
    assert summary.verification_line(ver) == (
        "verification  pose error 0.0223/0.5 mm, angle error 0.000327/0.05 deg, limit excess 0/0.1 %, input links "
        "1.39e-02 rad, 4.99e-03 rad/s; open-loop (rk4): passed")


def test_counts_and_flags_are_in_words(capsys):
    assert summary.format_counts([{"status": "solved"}]) == "1 case: 1 solved, 0 infeasible, 0 error"
    assert summary.format_counts([{"status": "solved"}, {"status": "error"}]).startswith("2 cases: ")
    code, _, err = run(capsys, "batch", ROOT / "README.md", "-o", "/nonexistent/x", "--connect", "tcp/127.0.0.1:1")
    assert code == EXIT_INVALID and "--connect needs --via zenoh" in err


def test_the_no_answer_hint_names_the_wait_flag():
    text = str(client.NoReply("dockplan/plan", 0.05))
    assert "a plan may need a longer wait (--wait)" in text and "--timeout" not in text


def test_a_typed_reply_has_numpy_arrays_a_sample_and_a_figure(capture_reply):
    r = Reply.of(capture_reply)
    n = len(capture_reply["t"])
    assert r.solved and r.t.shape == (n,) and r.tau.shape == (n, 6) and r.gain.shape == (n, 6, 12)
    assert r.alpha is None and r.phase.dtype.kind == "i"  # left out by reply.fields; the phase an index
    mid = 0.5 * (r.t[3] + r.t[4])
    s = r.sample([mid])
    assert np.allclose(s["tau"][0], 0.5 * (r.tau[3] + r.tau[4]), rtol=0, atol=1e-12)  # linear, as the contract
    assert np.allclose(s["gain"][0], 0.5 * (r.gain[3] + r.gain[4]), rtol=0, atol=1e-9)
    fig = r.plot()  # no file: a Figure for a notebook
    assert len(fig.axes) >= 8
    with pytest.raises(ValueError, match="tau: shape"):
        Reply.of(dict(capture_reply, tau=capture_reply["tau"][:-1]))
    refused_reply = plan_reply({"kind": "capture"})
    assert refused_reply.status == "error" and refused_reply.t is None and refused_reply.error["field"] == "start"


def _flight(late: bool) -> mockup.Flight:
    """A two-step flight at rest (plain data), with one replan that came later than the hold."""
    n = 3
    s = flight_settings()
    reply = {"limits": {"tau_max": 4.0, "L_min": 0.4, "L_max": 0.86}}
    X = np.zeros((n, 12))
    X[:, 0] = 0.5
    m = mockup._margins(X, np.zeros((n - 1, 6)), np.full((n, 6), 0.6), np.zeros((n, 4)), reply, s)
    rp = mockup.Replan(t=0.01, status="solved", detail=None, wall_time=0.3, used=True, late=late, warm_start=True)
    return mockup.Flight(t=np.array([0.0, 0.01, 0.02]), x=X, y=X[:-1], tau=np.zeros((n - 1, 6)),
                         tau_plan=np.zeros((n - 1, 6)), reference=X[:-1], legs=np.full((n, 6), 0.6),
                         interface=np.zeros((n, 4)), plans=(reply,), replans=(rp,), margins=m, closed_loop=True)


def test_fly_explains_replies_later_than_the_hold_and_its_plot_has_no_empty_panel():
    text = mockup.format_flight(_flight(late=True), flight_settings())
    hold = flight_settings().hold
    assert f"1 came later than the {hold:g} s hold (flown from the hold all the same" in text
    from planner.reports.plot import plot_flight

    fig = plot_flight(_flight(late=False))
    panels = [ax for ax in fig.axes if ax.get_ylabel()]
    assert len(panels) >= 6 and all(ax.lines for ax in panels)
