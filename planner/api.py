"""Requests planned into replies: the Python API and the one way a validated request is planned.

* :func:`plan_request` (the library user's call): a request (dict or JSON) in, the service/API.md
  reply (dict) out; it never raises for a user's error: bad input, infeasibility, solver
  failure and timeouts are all replies (its one catch-all, the boundary of the library); its
  clock starts when it is called.
* :func:`plan_validated`: a validated :class:`~planner.request.Request` (and the plan its
  ``continue`` names, when held) to its reply and the solved plan to file. The service's
  workers run it (:func:`service.handler.plan_with_planner`), :func:`plan_request` does too.
* :func:`solve_request`: a parsed request to its typed :class:`~planner.results.Plan`, as solved.

The way of a request: :func:`resume_of` (the warm start of a ``continue``), then
:meth:`Planner.solve <planner.solve.Planner.solve>` and :meth:`Planner.resampled
<planner.solve.Planner.resampled>` (the plan as sent, verified), then
:func:`planner.reply.reply_from_plan` (formatting only). The plan is named where it is filed:
:func:`plan_request` files it in the process's store (:func:`planner.store.shared_store`, or the
one given) and adds its ``plan_id``; the service's serving process does the same with the plans
its workers return. The process keeps one :class:`~planner.solve.Planner`
(:func:`shared_planner`), so problems of the same shape reuse their built NLP. ``gain``
(:mod:`planner.feedback`) is computed only when ``reply.fields`` asks for it.
"""
from __future__ import annotations

import dataclasses
import importlib.metadata
import logging
import math
import time
from typing import Any, Mapping

from models import Params, default

from .config import default_settings
from .errors import PlannerError, Timeout, error_reply
from .problem import CONSTRAINTS, KINDS, METHODS
from .reply import reply_from_plan
from .request import REPLY_FIELDS, Request, loads, parse
from .results import Plan
from .solve import Planner, Resume
from .store import PlanStore, StoredPlan, shared_store

__all__ = ["plan_request", "plan_validated", "solve_request", "planner_info", "shared_planner", "version",
           "resume_of"]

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
    """Solve a parsed request (Python API); the :class:`Plan` as solved, whatever its status.

    timeout [s] (and the request's own) count from ``start`` (time.monotonic(), default now);
    resume : warm start from an earlier plan (:func:`resume_of`). ``planner.resampled(plan,
    req.problem, req.samples)`` gives the plan as a reply sends it.
    """
    t0 = time.monotonic() if start is None else start
    pl = planner if planner is not None else shared_planner()
    return pl.solve(req.problem, req.transcription, deadline=_deadline(t0, timeout, req.timeout), resume=resume)


def resume_of(req: Request, continued: StoredPlan | None) -> tuple[Resume | None, str | None]:
    """The warm start of a request's ``continue`` from ``continued`` (the plan it names, None when
    not held here), and why there is none (None when there is one or when the request does not
    continue)."""
    c = req.continuation
    if c is None:
        return None, None
    pr = req.problem
    if continued is None:
        why = f"plan {c.plan_id!r} is not known here"
    elif continued.digest != pr.params.digest() or continued.kinds != tuple(ph.kind for ph in pr.phases):
        why = f"plan {c.plan_id!r} has other parameters or phases than this request"
    elif c.at > float(continued.t[-1]):
        why = f"continue.at = {c.at:g} s is past the end of plan {c.plan_id!r} ({float(continued.t[-1]):g} s)"
    else:
        return Resume(stored=continued, at=c.at, hold=c.hold), None
    held = f"; start.hold = {c.hold:g} s not applied (the torque on [0, hold] is this plan's own)" if c.hold else ""
    return None, f"planned cold: {why}{held}"


def plan_validated(req: Request, *, timeout: float | None = None, start: float | None = None,
                   continued: StoredPlan | None = None, planner: Planner | None = None
                   ) -> tuple[dict[str, Any], StoredPlan | None]:
    """Plan a validated request: its service/API.md reply, without ``plan_id`` (whoever files the
    plan names it), and the solved plan to file (on its own mesh, as a ``continue`` maps it; None
    unless solved).

    timeout [s] (and the request's own) count from ``start`` (time.monotonic(), default now), and
    bound the whole answer: the solve, its refinements and verifications, the resampling of
    ``reply.samples`` and the gains (past the budget: a ``timeout`` reply, nothing to file);
    continued : the plan the request's ``continue`` names, when the caller holds it (a warm
    start; else planned cold, and ``verification.note`` says why). A solve's failure (timeout,
    solver failure) is a reply; an exception is a fault (:class:`PlannerError` or a bug) for the
    caller's boundary to answer.
    """
    pl = planner if planner is not None else shared_planner()
    resume, cold = resume_of(req, continued)
    t0 = time.monotonic() if start is None else start
    deadline = _deadline(t0, timeout, req.timeout)
    plan = pl.solve(req.problem, req.transcription, deadline=deadline, resume=resume)
    model = pl.model(req.problem.params)
    try:  # the reply's samples and gains are inside the budget too
        sent = pl.resampled(plan, req.problem, req.samples, deadline=deadline)
        reply = reply_from_plan(req, plan, sent=sent, model=model, settings=pl.settings,
                                warm_start=resume is not None, note=cold, deadline=deadline)
    except Timeout as exc:
        late = dataclasses.replace(plan, status="timeout", reason=exc.message)
        return reply_from_plan(req, late, model=model, settings=pl.settings, warm_start=resume is not None,
                               note=cold), None
    return reply, (StoredPlan.of(req.problem, plan) if plan.status == "solved" else None)


def plan_request(request: Mapping[str, Any] | bytes | str, *, timeout: float | None = None,
                 store: PlanStore | None = None) -> dict[str, Any]:
    """Plan one request; the reply dict of service/API.md (status solved, infeasible or error).

    store : where ``continue`` finds earlier plans and the solved plan is filed under the
    reply's ``plan_id`` (default: the process's own, :func:`planner.store.shared_store`).
    """
    start = time.monotonic()
    rid = None
    st = store if store is not None else shared_store()
    try:
        data = loads(request) if isinstance(request, (bytes, bytearray, memoryview, str)) else request
        rid = data.get("id") if isinstance(data, Mapping) and isinstance(data.get("id"), str) else None
        req = parse(data)
        continued = st.get(req.continuation.plan_id) if req.continuation is not None else None
        reply, solved = plan_validated(req, timeout=timeout, start=start, continued=continued)
        if solved is not None:
            reply["plan_id"] = st.add(solved)
        return reply
    except Exception as exc:  # noqa: BLE001 - the library's boundary: every failure is an answer
        if not isinstance(exc, PlannerError):
            log.exception("internal error while planning")
        return error_reply(exc, rid)


def planner_info(params: Params | None = None) -> dict[str, Any]:
    """What this planner is and can plan: version, parameters and their digest, capabilities
    (the planner's part of the service's ``<prefix>/info`` document)."""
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
