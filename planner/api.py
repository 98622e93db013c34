"""The one entry point: a request (dict or JSON) in, the service/API.md reply (dict) out.

:func:`plan_request` never raises for a user's error: bad input, infeasibility, solver failure
and timeouts are all replies; its clock starts when it is called. The process keeps one
:class:`~planner.solve.Planner` (:func:`shared_planner`), so problems of the same shape reuse their
built NLP. The reply is built here, at the edge, from the typed :class:`~planner.results.Plan`
(:func:`reply_from_plan`); :func:`solve_request` is the Python API (parsed request -> Plan).

Every solved plan is filed in a plan store (:mod:`planner.store`; the process's own unless
one is given) under the reply's ``plan_id``; a request's ``continue`` names one, and the solve
starts from its remainder (:class:`~planner.solve.Resume`), or cold when the store does not
hold it (``solver.warm_start`` says which). ``gain`` (:mod:`planner.feedback`) is computed
only when ``reply.fields`` asks for it.
"""
from __future__ import annotations

import dataclasses
import importlib.metadata
import logging
import math
import time
from typing import Any, Mapping

import numpy as np

from models import Params, default

from . import feedback as fb
from . import limits as lim_
from . import verify as ver
from .config import default_settings
from .errors import PlannerError, SolverFailed, Timeout, error_reply
from .problem import CONSTRAINTS, KINDS, METHODS, Problem
from .request import ARRAY_FIELDS, GAIN_FIELD, REPLY_FIELDS, Request, loads, parse
from .results import Plan, Verification
from .solve import Planner, Resume
from .store import Store, StoredPlan, shared_store

__all__ = ["plan_request", "solve_request", "reply_from_plan", "reply_arrays", "info", "shared_planner",
           "payload_object", "version", "CHECK_FIELDS", "resume_of", "store_plan"]

log = logging.getLogger(__name__)

# The arrays a re-check of a reply (planner.verify.check_reply, cli.py check) needs.
CHECK_FIELDS = ("t", "tau", "pose", "velocity")

_PLANNER: Planner | None = None


def shared_planner() -> Planner:
    """This process's planner (built NLPs are cached in it), on the default settings."""
    global _PLANNER
    if _PLANNER is None:
        _PLANNER = Planner()
    return _PLANNER


def version() -> str:
    """The installed dockplan version."""
    try:
        return importlib.metadata.version("dockplan")
    except importlib.metadata.PackageNotFoundError:
        return "0+unknown"


def _deadline(start: float, *budgets: float | None) -> float:
    given = [b for b in budgets if b is not None]
    return start + min(given) if given else math.inf


def solve_request(req: Request, *, timeout: float | None = None, start: float | None = None,
                  planner: Planner | None = None, resume: Resume | None = None) -> Plan:
    """Solve a parsed request (Python API); returns the :class:`Plan` whatever its status.

    timeout [s] (and the request's own) count from ``start`` (time.monotonic(), default now);
    resume : warm start from an earlier plan (:func:`resume_of`).
    """
    t0 = time.monotonic() if start is None else start
    pl = planner if planner is not None else shared_planner()
    return pl.solve(req.problem, req.transcription, deadline=_deadline(t0, timeout, req.timeout), resume=resume)


def resume_of(req: Request, store: Store) -> tuple[Resume | None, str | None]:
    """The warm start of a request's ``continue`` from ``store``, and why there is none (None
    when there is one or when the request does not continue)."""
    c = req.continuation
    if c is None:
        return None, None
    stored = store.get(c.plan_id)
    pr = req.problem
    if stored is None:
        why = f"plan {c.plan_id!r} is not known here"
    elif stored.digest != pr.params.digest() or stored.kinds != tuple(ph.kind for ph in pr.phases):
        why = f"plan {c.plan_id!r} has other parameters or phases than this request"
    elif c.at > float(stored.t[-1]):
        why = f"continue.at = {c.at:g} s is past the end of plan {c.plan_id!r} ({float(stored.t[-1]):g} s)"
    else:
        return Resume(stored=stored, at=c.at, hold=c.hold), None
    held = f"; start.hold = {c.hold:g} s not applied (the torque on [0, hold] is this plan's own)" if c.hold else ""
    return None, f"planned cold: {why}{held}"


def store_plan(req: Request, result: Plan, store: Store) -> str:
    """File a solved plan in ``store``; its new plan_id."""
    pid = store.new_id()
    store.put(StoredPlan.of(pid, req.problem.params.digest(), tuple(ph.kind for ph in req.problem.phases), result))
    return pid


def plan_request(request: Mapping[str, Any] | bytes | str, *, timeout: float | None = None,
                 store: Store | None = None) -> dict[str, Any]:
    """Plan one request; the reply dict of service/API.md (status solved, infeasible or error).

    store : where ``continue`` finds earlier plans and the solved plan is filed (default: the
    process's own, :func:`planner.store.shared_store`).
    """
    start = time.monotonic()
    rid = None
    st = store if store is not None else shared_store()
    try:
        data = loads(request) if isinstance(request, (bytes, bytearray, memoryview, str)) else request
        rid = data.get("id") if isinstance(data, Mapping) and isinstance(data.get("id"), str) else None
        req = parse(data)
        resume, cold = resume_of(req, st)
        result = solve_request(req, timeout=timeout, start=start, resume=resume)
        pid = store_plan(req, result, st) if result.status == "solved" else None
        return reply_from_plan(req, result, plan_id=pid, warm_start=resume is not None, note=cold)
    except PlannerError as exc:
        return _with_always_fields(error_reply(exc, rid))
    except Exception as exc:  # an internal fault is still an answer
        log.exception("internal error while planning")
        return _with_always_fields(error_reply(exc, rid))


def _with_always_fields(reply: dict[str, Any]) -> dict[str, Any]:
    reply.setdefault("reason", None)
    reply.setdefault("error", None)
    reply.setdefault("objective", None)
    reply.setdefault("verification", {"max_state_error": None, "max_limit_violation": None})
    reply.setdefault("solver", {"status": None, "iterations": 0, "solve_time": 0.0})
    return reply


def _verification(v: Verification | None, note: str | None = None) -> dict[str, Any]:
    if v is None:
        out: dict[str, Any] = {"max_state_error": None, "max_limit_violation": None}
        if note:
            out["note"] = note
        return out
    return (dataclasses.replace(v, note=note) if note else v).to_dict()


def reply_from_plan(req: Request, result: Plan, *, planner: Planner | None = None, plan_id: str | None = None,
                    warm_start: bool = False, note: str | None = None) -> dict[str, Any]:
    """The service/API.md reply of a plan (arrays only for solved plans).

    plan_id : the reply's ``plan_id`` (solved plans); warm_start : ``solver.warm_start``;
    note : why a ``continue`` was planned cold (into ``verification.note``).

    The arrays sent are the ones verified: with ``reply.samples`` the resampled arrays (torque
    linear between them, as the reply declares) are re-simulated; when they no longer reproduce
    the plan within the tolerances, the plan's own samples are sent instead and
    ``verification.note`` says so. ``verification.note`` also says when ``reply.fields`` leaves
    out an array a re-check needs (CHECK_FIELDS).
    """
    pl = planner if planner is not None else shared_planner()
    pr = req.problem
    p = pr.params
    out: dict[str, Any] = {"id": req.id, "status": None, "reason": result.reason, "error": None,
                           "kind": pr.kind, "objective": result.objective, "model_digest": p.digest()}
    out["solver"] = result.solver.to_dict()
    out["solver"]["warm_start"] = bool(warm_start)
    if result.status == "infeasible":
        out["status"] = "infeasible"
    elif result.status == "timeout":
        out["status"] = "error"
        out["error"] = Timeout(result.reason or "the wall-clock budget ran out").to_dict()
    elif result.status == "solver_failed":
        out["status"] = "error"
        out["error"] = SolverFailed(result.reason or f"solver: {result.solver.status}").to_dict()
    else:
        out["status"] = "solved"
    if out["status"] != "solved":
        out["verification"] = _verification(result.verification, note)
        if out["id"] is None:
            out.pop("id")
        return out
    notes = [note] if note else []
    verification = result.verification
    sampled = None
    if req.samples:
        sampled = result.sample(np.linspace(0.0, float(result.t[-1]), req.samples))
        pl_s, push_s = ver.problem_samples(pr, sampled["phase"])
        check = ver.verify(p, sampled["t"], sampled["x"], sampled["tau"], pl_s, pr.constraints,
                           pl.settings, push=push_s).verification
        if check.passed:
            verification = check
        else:
            notes.append(f"reply.samples = {req.samples}: the torque linear between {req.samples} samples does not "
                         f"reproduce the plan (re-simulated pose error {check.max_pose_error * 1e3:.3f} mm, angle "
                         f"error {np.degrees(check.max_angle_error):.4f} deg, limit violation "
                         f"{check.max_limit_violation:.2e}); the plan's own {len(result.t)} samples are sent, as "
                         f"verified")
            sampled = None
    fields = req.fields if req.fields is not None else ARRAY_FIELDS
    left_out = [k for k in CHECK_FIELDS if k not in fields]
    if left_out:
        notes.append(f"reply.fields leaves out {', '.join(left_out)}: a re-check of this reply (cli.py check) "
                     f"needs {', '.join(CHECK_FIELDS)}")
    out["verification"] = _verification(verification, "; ".join(notes) or None)
    # What a re-check needs besides the arrays: the payload, the overrides and the limits on.
    out["payload"] = payload_object(pr.payload)
    base = default().to_dict()
    out["model_overrides"] = {k: v for k, v in p.to_dict().items() if v != base[k]}
    out["constraints"] = sorted(pr.constraints)
    arrays = reply_arrays(pr, result, pl, sampled)
    out["horizon"] = float(result.t[-1])
    out["phases"] = _phases(pr, result)
    rel = ver.release(pr, result.t, result.x, result.phase)
    if rel is not None:
        out["release"] = rel
    out["limits"] = lim_.reply_limits(p)
    out["peaks"] = lim_.reply_peaks(arrays)
    for k in ARRAY_FIELDS:
        if k in fields:
            out[k] = arrays[k].tolist()
    if GAIN_FIELD in fields:
        out[GAIN_FIELD] = _gains(req, result, pl, sampled).tolist()
    if plan_id is not None:
        out["plan_id"] = plan_id
    if out["id"] is None:
        out.pop("id")
    return out


def _gains(req: Request, result: Plan, planner: Planner, sampled: dict[str, np.ndarray] | None) -> np.ndarray:
    """The feedback gains (N, 6, 12) at the reply's samples (:func:`planner.feedback.gains`)."""
    src = sampled if sampled is not None else {"t": result.t, "x": result.x, "a": result.a, "tau": result.tau,
                                               "phase": result.phase}
    w = fb.Weights.from_settings(planner.settings, req.feedback_q, req.feedback_r)
    pr = req.problem
    payload = ver.problem_samples(pr, src["phase"])[0]  # per sample: a separation drops it at release
    f = planner.settings["feedback"]
    return fb.gains(pr.params, payload, src["t"], src["x"], src["a"], src["tau"], w, f["substep"],
                    max_pole=f["pole_per_cycle"] * f["control_rate"])


def payload_object(v) -> dict[str, Any]:
    """The service/API.md payload object {mass, inertia (3x3), com} of a payload 10-vector."""
    v = [float(x) for x in v]
    I = [[v[4], v[7], v[8]], [v[7], v[5], v[9]], [v[8], v[9], v[6]]]
    return {"mass": v[0], "inertia": I, "com": v[1:4]}


def _phases(pr: Problem, result: Plan) -> list[dict[str, Any]]:
    out, t0 = [], 0.0
    for k, ph in enumerate(pr.phases):
        t1 = t0 + float(result.horizons[k])
        out.append({"kind": ph.kind, "t_start": t0, "t_end": t1})
        t0 = t1
    return out


def reply_arrays(pr: Problem, result: Plan, planner: Planner, sampled: dict[str, np.ndarray] | None = None
                 ) -> dict[str, np.ndarray]:
    """Every reply array of a solved plan, on its own samples or on ``sampled`` (:meth:`Plan.sample`)."""
    p = pr.params
    if sampled is not None:
        t, x, a, tau, phase = (sampled[k] for k in ("t", "x", "a", "tau", "phase"))
    else:
        t, x, a, tau, phase = result.t, result.x, result.a, result.tau, result.phase
    model = planner.model(p)
    F = model.functions
    n = len(t)
    q, w = x[:, 0:6].T, x[:, 6:12].T
    ik = F["inverse_kinematics"].map(n)(q)
    payload = ver.problem_samples(pr, phase)[0]  # per sample: a separation drops it at release
    return {
        "t": t, "pose": x[:, 0:6], "velocity": x[:, 6:12], "tau": tau, "phase": phase.astype(int),
        "alpha": np.array(ik[0]).T, "leg_length": np.array(ik[1]).T,
        "alpha_dot": np.array(F["input_rates"].map(n)(q, w)).T,
        "interface_load": ver.interface_from_accel(model, x, a, payload),
    }


def info(params: Params | None = None) -> dict[str, Any]:
    """What this planner is and can plan: version, parameters and their digest, capabilities."""
    p = params if params is not None else default()
    s = default_settings().to_dict()
    return {
        "service": "dockplan",
        "version": version(),
        "model": p.to_dict(),
        "digest": p.digest(),
        "kinds": list(KINDS),
        "methods": list(METHODS),
        "objectives": ["min_torque", "min_time", "weighted {min_torque, min_time}"],
        "constraints": list(CONSTRAINTS),
        "array_fields": list(REPLY_FIELDS),
        "defaults": {"grid": s["grid"], "duration": s["duration"]},
        "units": "SI; angles in radians; vectors in the base frame B",
        "schema": "planner/request.schema.json",
    }
