"""Plan requests: JSON in, a validated :class:`Request` out, with errors that name the field.

Validation has three layers: the plain data (:mod:`planner.json_input`: every number a finite
float, nesting, string, array and object sizes within the schema's ``x-limits``), checked
without recursion so that no input can exhaust the stack; the published
JSON Schema (planner/request.schema.json) for structure and types; then the physics (a payload
inertia that exists, model overrides, durations whose bounds are consistent; poses inside the
workspace are left to the planner's a-priori checks). Every refusal is
:class:`planner.errors.InvalidRequest` with ``field`` the dotted request path (None when the
request as a whole is at fault). No CasADi is imported here.
"""
from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path
from typing import Any, Mapping

import jsonschema
import numpy as np

from models import ParameterError, Params, base_from_request, default, payload_from_request

from . import limits as registry
from .config import default_settings
from .errors import InvalidRequest
from .json_input import SCHEMA_FILE, check_plain, join_path, strict_loads
from .problem import (CONSTRAINTS, Faults, Phase, Problem, Transcription, capture_horizon, drive_rates, held_twist,
                      phase_goal, push_horizon, separation_phases, start_torque)

__all__ = ["ARRAY_FIELDS", "BASE_FIELDS", "REPLY_FIELDS", "GAIN_FIELD", "sent_fields", "Continuation", "MAX_REQUEST_BYTES", "SCHEMA_FILE", "Request", "loads", "parse", "schema",
           "reply_floor"]

ARRAY_FIELDS = ("t", "alpha", "alpha_dot", "tau", "pose", "velocity", "leg_length", "interface_load", "phase")
# A floating base's arrays (B's pose and twist in I, N x 6): sent by default when the request has a base.
BASE_FIELDS = ("base_pose", "base_velocity")
# The feedback gains (N x 6 x 12): sent only when reply.fields asks for them.
GAIN_FIELD = "gain"
REPLY_FIELDS = ARRAY_FIELDS + BASE_FIELDS + (GAIN_FIELD,)  # what reply.fields may name
MAX_REQUEST_BYTES: int = default_settings()["request"]["max_bytes"]
REPLY_SCHEMA_FILE = Path(__file__).with_name("reply.schema.json")

_SEQUENCE = ("capture", "align", "retract")


@functools.cache
def schema() -> dict[str, Any]:
    """The published JSON Schema of a request."""
    return json.loads(SCHEMA_FILE.read_text())


@functools.cache
def _validator() -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(schema())


@dataclasses.dataclass(frozen=True, kw_only=True)
class Continuation:
    """A request's ``continue`` and ``start.hold``: its start state was sensed ``at`` [s] into
    the plan ``plan_id``, whose torque the client flies for ``hold`` [s] more."""

    plan_id: str
    at: float
    hold: float = 0.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class Request:
    """A validated request: the problem, its transcription and the reply options.

    continuation : ``continue`` and ``start.hold`` (None without ``continue``);
    feedback_q (12,), feedback_r (6,) : the request's gain weights (None: the settings').
    """

    problem: Problem
    transcription: Transcription
    id: str | None = None
    timeout: float | None = None
    fields: tuple[str, ...] | None = None
    samples: int | None = None
    max_bytes: int | None = None
    continuation: Continuation | None = None
    feedback_q: tuple[float, ...] | None = None
    feedback_r: tuple[float, ...] | None = None


def loads(data: bytes | bytearray | memoryview | str) -> dict[str, Any]:
    """Parse a request's JSON text; refuses non-JSON, numbers that are no finite float,
    non-objects, deep nesting and huge input (see :func:`check_plain`)."""
    if isinstance(data, (bytearray, memoryview)):
        data = bytes(data)
    if len(data) > MAX_REQUEST_BYTES:
        raise InvalidRequest(f"request of {len(data)} bytes exceeds the limit of {MAX_REQUEST_BYTES} bytes", None)
    if isinstance(data, bytes):
        try:
            data = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InvalidRequest(f"request is not UTF-8 text: {exc}", None) from None
    obj = strict_loads(data)
    if not isinstance(obj, dict):
        raise InvalidRequest(f"request must be a JSON object, got {type(obj).__name__}", None)
    check_plain(obj)
    return obj


def _path(parts) -> str | None:
    out = ""
    for p in parts:
        out = join_path(out, p)
    return out or None


def _schema_error(request: Mapping[str, Any]) -> None:
    errors = sorted(_validator().iter_errors(request), key=lambda e: (len(e.absolute_path), str(e.absolute_path)))
    if not errors:
        return
    err = jsonschema.exceptions.best_match(errors)
    # additionalProperties errors point at the parent: name the unknown key instead.
    path = list(err.absolute_path)
    if err.validator == "additionalProperties":
        extra = sorted(set(err.instance) - set(err.schema.get("properties", {})))
        if extra:
            path.append(extra[0])
            known = ", ".join(sorted(err.schema.get("properties", {})))
            raise InvalidRequest(f"unknown field {extra[0]!r} (known here: {known})", _path(path))
    if err.validator == "required":
        missing = [k for k in err.validator_value if k not in err.instance]
        if missing:
            path.append(missing[0])
            raise InvalidRequest(f"required field {missing[0]!r} is missing", _path(path))
    reason = err.schema.get("x-reason") if isinstance(err.schema, Mapping) else None  # a physical range's why
    raise InvalidRequest(f"{err.message}: {reason}" if reason else err.message, _path(path))


def _duration(field: str, value: Any, default: Any, *, least: float | None = None) -> tuple[float, float]:
    """(min, max) [s] of a horizon; ``least``: the shortest allowed (default: the settings'
    ``duration.min``, the shortest phase the planner plans)."""
    v = default if value is None else value
    if isinstance(v, Mapping):
        lo, hi = float(v["min"]), float(v["max"])
        if lo > hi:
            raise InvalidRequest(f"min {lo} s exceeds max {hi} s", field)
    else:
        lo = hi = float(v)
    cap = default_settings()["duration"]["max"]
    least = default_settings()["duration"]["min"] if least is None else least
    if hi > cap:
        raise InvalidRequest(f"horizon {hi} s exceeds the planner's limit of {cap} s", field)
    if hi <= 0:
        raise InvalidRequest("horizon must be positive", field)
    if hi < least:
        raise InvalidRequest(f"horizon {hi:.3g} s is below the shortest the planner plans ({least:g} s)", field)
    return max(lo, least), hi


def parse(request: Mapping[str, Any], params: Params | None = None) -> Request:
    """Validate a request (a dict from :func:`loads`) into a :class:`Request`.

    ``params`` is the service's parameter set (default: models/default.toml); the request's
    ``model`` overrides apply on top. Raises InvalidRequest naming the field.
    """
    if not isinstance(request, Mapping):
        raise InvalidRequest(f"request must be an object, got {type(request).__name__}", None)
    check_plain(request)
    _schema_error(request)
    base = params if params is not None else default()
    try:
        p = base.replace(request.get("model"))
    except ParameterError as exc:
        raise InvalidRequest(exc.reason, f"model.{exc.name}") from None
    try:
        payload = payload_from_request(request.get("payload"))
    except ParameterError as exc:
        raise InvalidRequest(exc.reason, exc.name) from None
    try:  # a floating base (None: B inertial); refused with gravity, which means a held base
        floating = base_from_request(request.get("base"), params=p)
    except ParameterError as exc:
        raise InvalidRequest(exc.reason, exc.name) from None

    kind = request["kind"]
    if "phases" in request and kind != "sequence":
        raise InvalidRequest(f"phases names the kinds of a sequence; a {kind} plan takes none", "phases")
    kinds = tuple(request.get("phases", _SEQUENCE)) if kind == "sequence" else (kind,)
    if "separate" in kinds[:-1]:
        raise InvalidRequest("separate must be the last phase: after the push-off the vehicle is gone", "phases")
    sep = request.get("separation")
    if "separate" in kinds:
        if sep is None:
            raise InvalidRequest("required field 'separation' is missing (a separate plan needs separation.speed)",
                                 "separation")
        if not payload[0] > 0:
            raise InvalidRequest("a separation pushes the vehicle off: give its payload (mass > 0)", "payload")
    elif sep is not None:
        raise InvalidRequest("separation applies to a separate plan (kind separate, or a sequence ending with it)",
                             "separation")
    # The NLP's phases: a separation is two, the push (payload on) and the stop (the ring alone).
    nlp_kinds = tuple(x for k in kinds for x in (("push", "stop") if k == "separate" else (k,)))
    start = request["start"]
    pose = np.asarray(start["pose"], float)
    vel = np.asarray(start.get("velocity", [0.0] * 6), float)
    goal = request.get("goal", {}).get("pose")
    goal = None if goal is None else np.asarray(goal, float)
    pb = default_settings()["nlp"]["pitch_bound"]
    for field, q in (("start.pose[4]", pose), ("goal.pose[4]", goal)):
        if q is not None and abs(q[4]) >= pb:
            raise InvalidRequest(f"pitch theta must stay within +-{pb} rad, away from +-pi/2 (the angle "
                                 f"convention's singularity)", field)

    defaults = default_settings()["duration"]
    sep_defaults = default_settings()["separation"]
    dur = request.get("duration")
    total = None
    n = len(nlp_kinds)
    what = "a sequence" if kind == "sequence" else f"a {kind} plan"
    if n > 1 and isinstance(dur, list):
        if len(dur) != n:
            raise InvalidRequest(f"{what} takes {n} phase durations, got {len(dur)}", "duration")
        spans = [_duration(f"duration[{i}]", d, None) for i, d in enumerate(dur)]
    elif isinstance(dur, list):
        if len(dur) != 1:
            raise InvalidRequest(f"a {kind} plan has one phase, got {len(dur)} durations", "duration")
        spans = [_duration("duration[0]", dur[0], None)]
    elif n > 1 and dur is not None:
        total = _duration("duration", dur, None, least=0.0)  # checked against the phases' needs below
        least = defaults["min_phase"] * n
        if total[1] < least:
            raise InvalidRequest(f"{what}'s total duration of at most {total[1]:g} s is below the {least:g} s its "
                                 f"{n} phases need at least ({defaults['min_phase']:g} s each when only the "
                                 f"total is given); ask for a total of at least {least:g} s, or give one duration "
                                 f"per phase", "duration")
        spans = [(defaults["min_phase"], total[1])] * n
    else:
        spans = []
        for i, k in enumerate(nlp_kinds):
            if k == "push":
                # From the pose the push starts at: the start, or the retracted pose after a retract.
                at = pose if i == 0 else np.asarray(phase_goal(nlp_kinds[i - 1], p, None, last=False)[0])
                at = at if np.all(np.isfinite(at)) else pose
                T = push_horizon(p, at, float(sep["speed"]))
                spans.append((T, T) if dur is None else _duration("duration", dur, None))
            elif k == "stop":
                spans.append(_duration("duration", None, sep_defaults["stop"]))
            else:
                spans.append(_duration("duration", dur, defaults[k]))
    if dur is None and nlp_kinds[0] == "capture":
        T = capture_horizon(p, pose, vel)
        spans[0] = (T, T)

    phases = []
    for i, k in enumerate(nlp_kinds):
        if k == "stop":
            continue  # made with its push
        if k == "push":
            rate_max = float(sep.get("rate_max", sep_defaults["rate_max"]))
            push, stop = separation_phases(p, pose, float(sep["speed"]), rate_max, (spans[i], spans[i + 1]))
            if goal is not None:  # the goal is where the ring comes to rest
                stop = dataclasses.replace(stop, end_lb=tuple(goal), end_ub=tuple(goal))
            phases.extend([push, stop])
            continue
        lb, ub = phase_goal(k, p, goal, last=(i == n - 1))
        phases.append(Phase(kind=k, duration_min=spans[i][0], duration_max=spans[i][1],
                            end_lb=tuple(lb), end_ub=tuple(ub)))

    obj = request.get("objective", "min_torque")
    if obj == "min_torque":
        wt, wT = 1.0, 0.0
    elif obj == "min_time":
        # A pure time objective leaves the torques free along singular arcs (Ipopt wanders);
        # a small torque weight picks the least-effort one of the fastest motions.
        wt, wT = default_settings()["objective"]["min_time_regularization"], 1.0
    else:
        wt, wT = float(obj.get("min_torque", 0.0)), float(obj.get("min_time", 0.0))
        if wt == 0 and wT == 0:
            raise InvalidRequest("at least one objective weight must be positive", "objective")
    if obj == "min_time" and all(ph.duration_min == ph.duration_max for ph in phases) and total is None:
        given = "is fixed" if "duration" in request else "is missing (the default is fixed)"
        raise InvalidRequest(f"min_time needs a free horizon: duration {given}; give it as {{min, max}}",
                             "duration")

    cons = request.get("constraints", {})
    enabled = frozenset(c for c in CONSTRAINTS if cons.get(c, True))
    try:
        grid = Transcription.from_dict(request.get("grid"))
        grid.per_phase(len(phases))
    except InvalidRequest:
        raise
    # No torque step at t = 0: the plan starts from the torque the drives hold (the rule of
    # planner.problem.start_torque); free only where that torque is not known.
    faults = _faults(request, p, pose, vel)
    vel = held_twist(p, pose, vel, faults.locked)  # a locked leg is still: its sensed rate is noise
    tau0 = start_torque(kinds[0], p, pose, vel, payload)
    problem = Problem(kind=kind, phases=tuple(phases), start_pose=tuple(pose), start_velocity=tuple(vel),
                      payload=tuple(payload), params=p, weight_torque=wt, weight_time=wT,
                      constraints=enabled, total_duration=total,
                      start_torque=None if tau0 is None else tuple(float(x) for x in tau0), base=floating,
                      faults=faults)
    reply = request.get("reply", {})
    fields = reply.get("fields")
    if floating is None and set(fields or ()) & set(BASE_FIELDS):  # B's motion exists only with a base
        raise InvalidRequest(f"reply.fields: {', '.join(k for k in BASE_FIELDS if k in fields)} needs a base "
                             "(the active vehicle as a free body); without one B is inertial", "reply.fields")
    fb = request.get("feedback", {})
    return Request(problem=problem, transcription=grid, id=request.get("id"), timeout=request.get("timeout"),
                   fields=None if fields is None else tuple(fields), samples=reply.get("samples"),
                   max_bytes=reply.get("max_bytes"), continuation=_continuation(request, phases),
                   feedback_q=None if "Q" not in fb else tuple(float(v) for v in fb["Q"]),
                   feedback_r=None if "R" not in fb else tuple(float(v) for v in fb["R"]))


def _faults(request: Mapping[str, Any], p: Params, pose: np.ndarray, velocity: np.ndarray) -> Faults:
    """The request's ``faults``, checked: a locked drive holds its input link still, so a start
    that moves it (beyond ``[faults] still_rate``) is refused, naming the leg and its speed; a
    rate within that is the sensor's, and the start twist is taken as the nearest that keeps
    the leg still (:func:`planner.problem.held_twist`)."""
    faults = Faults.from_request(request.get("faults"))
    if not faults.locked.any():
        return faults
    still = default_settings()["faults"]["still_rate"]
    rates = drive_rates(p, pose, velocity)
    for j in np.flatnonzero(faults.locked):
        if abs(rates[j]) > still:
            raise InvalidRequest(f"leg {j + 1} is locked, but the start moves it: its input link turns at "
                                 f"{rates[j]:+.4g} rad/s (a locked drive's is still, within {still:g} rad/s)",
                                 "start.velocity")
    return faults


def _continuation(request: Mapping[str, Any], phases: list[Phase]) -> Continuation | None:
    """``continue`` and ``start.hold``, checked: a hold needs a continued plan and a fixed first
    phase that it ends inside (the new mesh's first intervals end at ``hold``)."""
    hold = float(request["start"].get("hold", 0.0))
    cont = request.get("continue")
    if cont is None:
        if "hold" in request["start"]:
            raise InvalidRequest("start.hold needs continue: the torque held on [0, hold] is the continued "
                                 "plan's; give continue {id, at}, or leave start.hold out", "start.hold")
        return None
    least = default_settings()["replan"]["min_hold"]
    if 0 < hold < least:
        raise InvalidRequest(f"start.hold = {hold:.3g} s is below the shortest hold the planner plans ({least:g} s: no "
                             f"reply comes back sooner, and a first mesh interval that short is ill-scaled); give 0 "
                             f"(no hold) or at least {least:g} s", "start.hold")
    if hold > 0:
        first = phases[0]
        if first.duration_min != first.duration_max:
            raise InvalidRequest("start.hold needs a fixed horizon of the first phase (the mesh's first intervals "
                                 "end at hold): give duration as a number", "start.hold")
        if hold >= first.duration_min:
            raise InvalidRequest(f"start.hold = {hold:g} s must be shorter than the first phase's "
                                 f"{first.duration_min:g} s", "start.hold")
    return Continuation(plan_id=cont["id"], at=float(cont["at"]), hold=hold)


def sent_fields(req: Request) -> tuple[str, ...]:
    """The arrays a solved reply to ``req`` carries: its ``reply.fields``, else ARRAY_FIELDS and,
    with a floating base, BASE_FIELDS (gain only when listed)."""
    if req.fields is not None:
        return tuple(req.fields)
    return ARRAY_FIELDS + (BASE_FIELDS if req.problem.base is not None else ())


@functools.cache
def _reply_schema() -> dict[str, Any]:
    return json.loads(REPLY_SCHEMA_FILE.read_text())


def _least(prop: Mapping[str, Any]) -> Any:
    """The shortest JSON value a reply-schema property allows: numbers 0, strings "", objects
    with their required fields only, arrays of their minimum items, the shortest of an enum or
    of ``oneOf``/``anyOf`` alternatives; 0 (the shortest JSON text) when the schema says nothing."""
    if "enum" in prop:
        return min(prop["enum"], key=lambda v: len(json.dumps(v)))
    alternatives = prop.get("oneOf") or prop.get("anyOf")
    if alternatives:
        return min((_least(a) for a in alternatives), key=lambda v: len(json.dumps(v)))
    types = prop.get("type")
    types = [types] if isinstance(types, str) else list(types or [])
    if "object" in types:
        props = prop.get("properties", {})
        return {k: _least(props.get(k, {})) for k in prop.get("required", [])}
    if "array" in types:
        return [_least(prop.get("items", {}))] * int(prop.get("minItems", 0))
    if "string" in types:
        return ""
    if "null" in types and not {"number", "integer", "boolean"} & set(types):
        return None
    return 0


def reply_floor(req: Request) -> dict[str, Any]:
    """A reply no solved reply to ``req`` can be shorter than, field by field, with ONE sample of
    each array it asks for (what ``reply.max_bytes`` must carry at least).

    The fields the reply schema (planner/reply.schema.json) requires of a solved reply at their
    shortest (numbers 0), and those whose value the request fixes: ``id``, ``kind``,
    ``model_digest``, ``payload``, ``model_overrides``, ``constraints``, the ``phases`` (times
    0), the ``limits`` (the parameters of the limit registry), the ``peaks`` (zeros) and the
    verification's ``limit_violations`` (one per enabled check). Each array's sample is its schema row of
    zeros (6 numbers; 4 for ``interface_load``).
    """
    rs = _reply_schema()
    solved = next(part["then"] for part in rs.get("allOf", ()) if "then" in part)
    props = {k: dict(v) for k, v in rs["properties"].items()}
    for k, extra in solved.get("properties", {}).items():  # a solved reply's nested requirements
        props[k]["required"] = sorted(set(props[k].get("required", ())) | set(extra.get("required", ())))
    pr = req.problem
    p = pr.params
    out: dict[str, Any] = {k: _least(props.get(k, {})) for k in [*rs["required"], *solved["required"]]}
    rows = [row for row in registry.table() if row["switch"] in pr.constraints]
    out["verification"]["limit_violations"] = {row["key"]: 0 for row in rows}
    out["limits"] = registry.reply_limits(p)
    peaks: dict[str, Any] = {}
    for row in registry.table():
        if row["peak"] is not None:
            node = peaks
            for k in row["peak"][:-1]:
                node = node.setdefault(k, {})
            node[row["peak"][-1]] = [0] * 6 if row["column"] is None else 0
    out["peaks"] = peaks
    v = [float(x) for x in pr.payload]
    base = default().to_dict()
    out.update(status="solved", kind=pr.kind, model_digest=p.digest(),
               payload={"mass": v[0], "inertia": [[v[4], v[7], v[8]], [v[7], v[5], v[9]], [v[8], v[9], v[6]]],
                        "com": v[1:4]},
               model_overrides={k: x for k, x in p.to_dict().items() if x != base[k]},
               constraints=sorted(pr.constraints),
               phases=[{"kind": ph.kind, "t_start": 0, "t_end": 0} for ph in pr.phases], horizon=0)
    if req.id is not None:
        out["id"] = req.id
    if pr.base is not None:  # a floating base's echo and stack, at their shortest
        out.update(base=_least(props["base"]), stack=_least(props["stack"]))
    for k in sent_fields(req):
        item = props.get(k, {}).get("items", {})
        out[k] = [_least(item)]
    out["plan_id"] = _least(props.get("plan_id", {}))  # every solved reply names its plan
    return out
