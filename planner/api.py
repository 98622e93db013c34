"""The one entry point: a request (dict or JSON) in, the service/API.md reply (dict) out.

:func:`plan_request` never raises for a user's error: bad input, infeasibility, solver failure
and timeouts are all replies; its clock starts when it is called. The process keeps one
:class:`~planner.solve.Planner` (:func:`shared_planner`), so problems of the same shape reuse their
built NLP. The reply is built here, at the edge, from the typed :class:`~planner.results.Plan`
(:func:`planner.reply.reply_from_plan`); :func:`solve_request` is the Python API (parsed request -> Plan).

Every solved plan is filed in a plan store (:mod:`planner.store`; the process's own unless
one is given) under the reply's ``plan_id``; a request's ``continue`` names one, and the solve
starts from its remainder (:class:`~planner.solve.Resume`), or cold when the store does not
hold it (``solver.warm_start`` says which). ``gain`` (:mod:`planner.feedback`) is computed
only when ``reply.fields`` asks for it.
"""
from __future__ import annotations

import importlib.metadata
import logging
import math
import time
from typing import Any, Mapping

from models import Params, default

from .config import default_settings
from .errors import PlannerError, error_reply
from .problem import CONSTRAINTS, KINDS, METHODS
from .reply import reply_from_plan
from .request import REPLY_FIELDS, Request, loads, parse
from .results import Plan
from .solve import Planner, Resume
from .store import Store, StoredPlan, shared_store

__all__ = ["plan_request", "solve_request", "info", "shared_planner", "version", "resume_of", "store_plan"]

log = logging.getLogger(__name__)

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
        return reply_from_plan(req, result, planner=shared_planner(), plan_id=pid, warm_start=resume is not None, note=cold)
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
