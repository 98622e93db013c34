"""The pure handler: a request's way from its bytes to the reply bodies, no network.

Three steps, the same in the service and in one process:

1. :func:`prepare`, in the serving process: parse and validate the request, once (cheap; no
   solve), into a :class:`Job`: the typed :class:`~planner.request.Request`, the solve's budget,
   and the plan its ``continue`` names when the serving process's store holds it; or raise
   :class:`planner.errors.InvalidRequest` naming the field.
2. :func:`answer`, in a worker process: the plan function on the job (``plan(job) -> Planned``:
   :func:`plan_with_planner`, the planner's own, or a stand-in of the same contract in tests,
   :func:`service.testing.fake_plan`) and its reply encoded into Zenoh reply bodies (the parts of
   ``reply.max_bytes``). It never raises: it is the worker's one catch-all, every failure an
   error body. The :class:`Answer` goes back with the solved plan, unnamed.
3. :func:`finish`, in the serving process: a solved plan filed in the plan store under its new
   ``plan_id``, which is written into the encoded reply (:func:`service.protocol.with_plan_id`);
   no id is drawn for any other answer.

:func:`handle` and :func:`handle_parts` chain the three in this process (tests, tools). A body
is a pair ``(ok, body)``: ``ok`` False means "send with ``query.reply_err``" (status "error").
"""
from __future__ import annotations

import dataclasses
import logging
from typing import Any, Callable

from planner.errors import InvalidRequest, PlannerError, error_reply
from planner.request import Request, loads, parse, reply_floor
from planner.store import PlanStore, StoredPlan, shared_store

from . import protocol
from .settings import settings

__all__ = ["Job", "Planned", "Answer", "Body", "WorkerPlan", "plan_with_planner", "prepare", "answer", "finish",
           "error_body", "handle", "handle_parts"]

log = logging.getLogger(__name__)

Body = tuple[bool, bytes]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Job:
    """A validated request as a worker gets it (picklable: plain data, no Zenoh object).

    Attributes
    ----------
    request : Request
        The request, parsed and validated once, in the serving process.
    budget : float
        The solve's wall-clock budget [s]: the request's ``timeout`` (or the service default),
        capped by the service's maximum; the pool sends what is left of it.
    continued : StoredPlan or None
        The plan the request's ``continue`` names, when the serving process's store holds it.
    max_bytes : int or None
        Split the reply into parts of at most this many bytes (the request's
        ``reply.max_bytes``; None: one body).
    """

    request: Request
    budget: float
    continued: StoredPlan | None = None
    max_bytes: int | None = None

    @property
    def id(self) -> str | None:
        """The request's ``id``."""
        return self.request.id


@dataclasses.dataclass(frozen=True, kw_only=True)
class Planned:
    """What a plan function returns.

    reply : the service/API.md reply dict, without ``plan_id``; solved : the solved plan, to be
    filed under the ``plan_id`` :func:`finish` gives it (None unless the reply is solved).
    """

    reply: dict[str, Any]
    solved: StoredPlan | None = None


@dataclasses.dataclass(frozen=True, kw_only=True)
class Answer:
    """What a worker sends back.

    bodies : the Zenoh reply bodies ``(ok, body)`` in order (one, or the parts of
    ``reply.max_bytes``; an error reply is one ``(False, body)``); solved : the plan to file and
    name (:func:`finish`), None unless the reply is solved.
    """

    bodies: tuple[Body, ...]
    solved: StoredPlan | None = None


WorkerPlan = Callable[[Job], Planned]


def plan_with_planner(job: Job) -> Planned:
    """The planner's plan function: :func:`planner.api.plan_validated` on the job.

    planner.api is imported at the first call, in the worker: the serving process, which only
    validates, never loads CasADi.
    """
    from planner.api import plan_validated

    reply, solved = plan_validated(job.request, timeout=job.budget, continued=job.continued)
    return Planned(reply=reply, solved=solved)


def error_body(exc: BaseException, request_id: str | None = None) -> Body:
    """``(False, body)`` of the error reply of ``exc`` (:func:`planner.errors.error_reply`)."""
    return False, protocol.encode(error_reply(exc, request_id))


def prepare(payload: bytes | bytearray | memoryview | str | None, *, store: PlanStore | None = None) -> Job:
    """Parse and validate a request (no solve) into a :class:`Job`.

    store : where the plan a ``continue`` names is looked up (default: this process's own,
    :func:`planner.store.shared_store`; the service's is its instance's). ``reply.max_bytes`` is
    checked against the floor of a solved reply to this request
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
    st = store if store is not None else shared_store()
    continued = st.get(req.continuation.plan_id) if req.continuation is not None else None
    return Job(request=req, budget=min(timeout, float(pool["max_timeout"])), continued=continued,
               max_bytes=req.max_bytes)


def _check_max_bytes(req: Request) -> None:
    """Refuse a ``reply.max_bytes`` that no solved reply to ``req`` can fit in."""
    head, one = protocol.least_max_bytes(reply_floor(req))
    need = max(head, one)
    if req.max_bytes < need:
        raise InvalidRequest(f"{req.max_bytes} bytes cannot carry this request's plan: part 0 needs at least {head} "
                             f"bytes for the reply's scalar fields and a part at least {one} bytes for one sample "
                             f"of the arrays asked for; ask for reply.max_bytes >= {need} (a lower bound: the "
                             f"solve's figures add more), or fewer arrays with reply.fields", "reply.max_bytes")


def answer(job: Job, plan: WorkerPlan) -> Answer:
    """Plan ``job`` with ``plan`` and encode its reply; never raises (the worker's boundary).

    A solved reply is encoded without its ``plan_id`` and comes back with its plan (part 0 of a
    split reply keeps :data:`service.protocol.PLAN_ID_ROOM` bytes free for the id). Any failure
    (a :class:`~planner.errors.PlannerError`, a ``reply.max_bytes`` that the solved reply does
    not fit in, a fault of the plan function) is one error body, with no plan.
    """
    try:
        planned = plan(job)
        if not isinstance(planned, Planned) or not isinstance(planned.reply, dict) or "status" not in planned.reply:
            raise TypeError(f"the plan function returned {type(planned).__name__}, not a Planned reply")
        reply = planned.reply
        if job.id is not None:
            reply.setdefault("id", job.id)
        if reply["status"] == "error":
            return Answer(bodies=((False, protocol.encode(reply)),))
        solved = planned.solved if reply["status"] == "solved" else None
        if job.max_bytes is None:
            return Answer(bodies=((True, protocol.encode(reply)),), solved=solved)
        parts = protocol.split(reply, job.max_bytes, room=protocol.PLAN_ID_ROOM if solved is not None else 0)
        return Answer(bodies=tuple((True, protocol.encode(p)) for p in parts), solved=solved)
    except Exception as exc:  # noqa: BLE001 - the worker's boundary: every failure is an error reply
        if not isinstance(exc, PlannerError):
            log.exception("plan function failed on request %r", job.id)
        return Answer(bodies=(error_body(exc, job.id),))


def finish(done: Answer, store: PlanStore | None = None) -> list[Body]:
    """The bodies to send for a worker's answer: its solved plan filed in ``store`` (default: this
    process's own, :func:`planner.store.shared_store`) under the next ``plan_id``, which goes into
    the reply (its part 0). Any other answer is sent as it is, and uses no id."""
    bodies = list(done.bodies)
    if done.solved is not None:
        st = store if store is not None else shared_store()
        ok, first = bodies[0]
        bodies[0] = (ok, protocol.with_plan_id(first, st.add(done.solved)))
    return bodies


def handle_parts(payload: bytes, *, plan: WorkerPlan = plan_with_planner, store: PlanStore | None = None
                 ) -> list[Body]:
    """Validate, plan and name one request in this process: the Zenoh reply bodies, in order.

    store : where ``continue`` finds plans and the solved plan is filed (default: this
    process's own).
    """
    try:
        job = prepare(payload, store=store)
    except PlannerError as exc:
        return [error_body(exc)]
    return finish(answer(job, plan), store)


def handle(payload: bytes, *, plan: WorkerPlan = plan_with_planner, store: PlanStore | None = None) -> Body:
    """Validate, plan and name one request in this process: ``(ok, body)`` of the whole reply.

    ``reply.max_bytes`` is not applied here (there is one body); see :func:`handle_parts`.
    """
    try:
        job = dataclasses.replace(prepare(payload, store=store), max_bytes=None)
    except PlannerError as exc:
        return error_body(exc)
    return finish(answer(job, plan), store)[0]
