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
def mutated_requests(draw) -> bytes:
    """A valid request with one to three mutations: a value replaced by any JSON text (huge,
    tiny, non-finite, of another type, deeply nested, long), a field removed, or an unknown
    field added."""
    req = copy.deepcopy(draw(st.sampled_from(BASES)))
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
        path = draw(st.sampled_from(paths))
        *head, last = _tokens(path)
        parent = _get(req, "".join(f"[{t}]" if isinstance(t, int) else f".{t}" for t in head).lstrip("."))
        if op == "delete":
            del parent[last]
        else:
            parent[last] = f"{MARK}{len(raws)}"
            raws.append(draw(RAW))
    text = json.dumps(req)
    for i, raw in enumerate(raws):
        text = text.replace(json.dumps(f"{MARK}{i}"), raw, 1)
    return text.encode()


EXTREME = st.one_of(st.sampled_from([1e308, -1e308, 5e-324, -5e-324, 1e-300, 0.0, -0.0, 1.0, 2, 10 ** 300,
                                     -(10 ** 300), 2 ** 63, 1.7976931348623157e308]),
                    st.floats(allow_nan=False, allow_infinity=False), st.integers(-10 ** 6, 10 ** 6))


@st.composite
def extreme_requests(draw) -> bytes:
    """A valid request with one to four numbers replaced by extreme finite ones (the schema's
    types kept: many stay valid and reach the physics checks)."""
    req = copy.deepcopy(draw(st.sampled_from(BASES)))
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
@given(mutated_requests())
def test_prepare_answers_every_mutated_request_with_a_job_or_invalid_request(payload):
    try:
        job = handler.prepare(payload)
    except InvalidRequest as exc:
        assert_field_in_request(payload, exc.to_dict())
        return
    cap = service_settings()["pool"]["max_timeout"]
    assert isinstance(job.request, Request) and 0 < job.budget <= cap


@PROPERTY
@given(mutated_requests())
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
