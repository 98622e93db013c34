"""The pure handler: request bytes in, reply bodies out, no network.

The service splits the work in two, so that nothing slow or fragile runs where queries are
taken off Zenoh:

* :func:`prepare`, in the serving process: parse and validate the request (cheap; no solve)
  into a :class:`Job`, or raise :class:`planner.errors.InvalidRequest` naming the field;
* :func:`solve`, in a worker process: run the plan function on the job's payload bytes and
  encode the reply into Zenoh reply bodies (split into parts for ``reply.max_bytes``). It
  never raises: every failure becomes a service/API.md error body.

Plans for ``continue``: the serving process keeps the plan store (:mod:`planner.store`). A job
carries the ``plan_id`` its plan gets and, for a ``continue`` the store holds, the stored plan;
a plan function that takes a ``store`` keyword (:func:`planner.api.plan_request` does) is given
a :class:`planner.store.JobStore` of the two, and :func:`solve_keeping` returns the plan it
filed, for the serving process's store.

:func:`handle` and :func:`handle_parts` chain the two in-process (tests, tools). A body is a
pair ``(ok, body)``: ``ok`` False means "send with ``query.reply_err``" (status "error").
"""
from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import logging
import time
from typing import Any, Callable

from planner.errors import InvalidRequest, PlannerError, error_reply
from planner.request import loads, parse, reply_floor
from planner.store import JobStore, StoredPlan

from . import protocol
from .settings import settings

__all__ = ["DEFAULT_PLAN", "Job", "Body", "resolve_plan", "prepare", "solve", "solve_keeping", "error_body",
           "handle", "handle_parts", "timed_solve"]

log = logging.getLogger(__name__)

DEFAULT_PLAN = "planner.api:plan_request"
Body = tuple[bool, bytes]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Job:
    """A validated request, as sent to a worker (picklable: no Zenoh object in it).

    Attributes
    ----------
    payload : bytes
        The request's JSON text, as received.
    id : str or None
        The request's ``id``.
    timeout : float
        The solve's wall-clock budget [s]: the request's ``timeout`` (or the service default),
        capped by the service's maximum.
    max_bytes : int or None
        ``reply.max_bytes``: split the reply into parts of at most this many bytes.
    continues : str or None
        The ``continue.id`` of the request (the plan it continues).
    plan_id : str or None
        The id the plan gets (None: the plan function's own store names it).
    warm : StoredPlan or None
        The continued plan, when the serving process's store holds it.
    """

    payload: bytes
    id: str | None
    timeout: float
    max_bytes: int | None = None
    continues: str | None = None
    plan_id: str | None = None
    warm: StoredPlan | None = None


def resolve_plan(spec: str | Callable[..., dict]) -> Callable[..., dict]:
    """The plan function named by ``"module:function"`` (or ``spec`` itself when callable)."""
    if callable(spec):
        return spec
    module, sep, name = str(spec).partition(":")
    if not sep or not module or not name:
        raise ValueError(f"plan function {spec!r} is not 'module:function'")
    fn = getattr(importlib.import_module(module), name, None)
    if not callable(fn):
        raise ValueError(f"{module} has no function {name!r}")
    return fn


def error_body(exc: BaseException, request_id: str | None = None) -> Body:
    """``(False, body)`` of the service/API.md error reply for ``exc`` (non-planner errors: internal)."""
    return False, protocol.encode(error_reply(exc, request_id))


def prepare(payload: bytes | bytearray | memoryview | str | None) -> Job:
    """Parse and validate a request (no solve) into a :class:`Job`.

    ``reply.max_bytes`` is checked against the floor of a solved reply to this request
    (:func:`planner.request.reply_floor`): a value that cannot carry it is refused now, not
    after the solve.

    Raises
    ------
    planner.errors.InvalidRequest
        Not JSON, numbers that are not finite floats, not an object, too large or too deeply
        nested, any field wrong (``field`` names it), or ``reply.max_bytes`` too small.
    """
    if payload is None or len(payload) == 0:
        raise InvalidRequest("the query has no payload: send the request as JSON in it", None)
    data = payload.encode("utf-8", "surrogatepass") if isinstance(payload, str) else bytes(payload)
    req = parse(loads(data))
    if req.max_bytes is not None:
        _check_max_bytes(req)
    pool = settings()["pool"]
    timeout = float(req.timeout) if req.timeout is not None else float(pool["default_timeout"])
    return Job(payload=data, id=req.id, timeout=min(timeout, float(pool["max_timeout"])),
               max_bytes=req.max_bytes, continues=None if req.continuation is None else req.continuation.plan_id)


def _check_max_bytes(req) -> None:
    """Refuse a ``reply.max_bytes`` that no solved reply to ``req`` can fit in."""
    head, one = protocol.least_max_bytes(reply_floor(req))
    need = max(head, one)
    if req.max_bytes < need:
        raise InvalidRequest(f"{req.max_bytes} bytes cannot carry this request's plan: part 0 needs at least {head} "
                             f"bytes for the reply's scalar fields and a part at least {one} bytes for one sample "
                             f"of the arrays asked for; ask for reply.max_bytes >= {need} (a lower bound: the "
                             f"solve's figures add more), or fewer arrays with reply.fields", "reply.max_bytes")


def _encode_reply(reply: dict[str, Any], job: Job) -> list[Body]:
    if job.id is not None:
        reply.setdefault("id", job.id)
    if reply.get("status") == "error":
        return [(False, protocol.encode(reply))]
    if job.max_bytes is None:
        return [(True, protocol.encode(reply))]
    try:
        parts = protocol.split(reply, job.max_bytes)
    except PlannerError as exc:
        return [error_body(exc, job.id)]
    return [(True, protocol.encode(p)) for p in parts]


@functools.lru_cache(maxsize=16)
def _takes_store(plan: Callable[..., dict]) -> bool:
    """Whether the plan function takes a ``store`` keyword."""
    try:
        params = inspect.signature(plan).parameters
    except (TypeError, ValueError):
        return False
    return "store" in params or any(p.kind is p.VAR_KEYWORD for p in params.values())


def solve_keeping(job: Job, plan: Callable[..., dict]) -> tuple[list[Body], StoredPlan | None]:
    """Plan ``job`` with ``plan(payload, timeout=...)`` and encode the reply; never raises.

    A plan function taking ``store`` gets the job's :class:`~planner.store.JobStore` (when the
    job has a ``plan_id``).

    Returns
    -------
    list of (ok, body)
        One body, or the parts of ``reply.max_bytes``; an error reply is one ``(False, body)``.
    StoredPlan or None
        The plan filed under ``job.plan_id`` (solved plans), for the serving process's store.
    """
    js = JobStore(job.plan_id, job.warm) if job.plan_id is not None else None
    try:
        kw = {"store": js} if js is not None and _takes_store(plan) else {}
        reply = plan(job.payload, timeout=job.timeout, **kw)
        if not isinstance(reply, dict) or "status" not in reply:
            raise TypeError(f"the plan function returned {type(reply).__name__}, not a reply")
        return _encode_reply(reply, job), (js.added if js is not None else None)
    except PlannerError as exc:
        return [error_body(exc, job.id)], None
    except Exception as exc:  # noqa: BLE001 - any failure of the planner is an internal error reply
        log.exception("plan function failed on request %r", job.id)
        return [error_body(exc, job.id)], None


def solve(job: Job, plan: Callable[..., dict]) -> list[Body]:
    """:func:`solve_keeping`'s reply bodies."""
    return solve_keeping(job, plan)[0]


def handle_parts(payload: bytes, *, plan: str | Callable[..., dict] = DEFAULT_PLAN) -> list[Body]:
    """Validate and plan one request in this process: the Zenoh reply bodies, in order."""
    try:
        job = prepare(payload)
    except PlannerError as exc:
        return [error_body(exc)]
    return solve(job, resolve_plan(plan))


def handle(payload: bytes, *, plan: str | Callable[..., dict] = DEFAULT_PLAN) -> Body:
    """Validate and plan one request in this process: ``(ok, body)`` of the whole reply.

    ``reply.max_bytes`` is not applied here (there is one body); see :func:`handle_parts`.
    """
    try:
        job = dataclasses.replace(prepare(payload), max_bytes=None)
    except PlannerError as exc:
        return error_body(exc)
    return solve(job, resolve_plan(plan))[0]


def timed_solve(job: Job, plan: Callable[..., dict]) -> tuple[list[Body], float, StoredPlan | None]:
    """:func:`solve_keeping` and its wall-clock time [s] (what a worker reports): the bodies,
    the time, the plan filed."""
    t0 = time.perf_counter()
    bodies, added = solve_keeping(job, plan)
    return bodies, time.perf_counter() - t0, added
