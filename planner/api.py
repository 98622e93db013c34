"""Requests planned into replies: the Python API and the one way a validated request is planned.

* :func:`plan_request` (the library user's call): a request (dict or JSON) in, the service/API.md
  reply (dict) out; it never raises for a user's error: bad input, infeasibility, solver
  failure and timeouts are all replies (its one catch-all, the boundary of the library); its
  clock starts when it is called.
* :func:`plan_validated`: a validated :class:`~planner.request.Request` (and the plan its
  ``continue`` names, when held) to its reply and the solved plan to file. The service's
  workers run it (:func:`service.handler.plan_with_planner`), :func:`plan_request` does too.
* :func:`solve_request`: a parsed request to its typed :class:`~planner.results.Plan`, as solved.
* :func:`plan_reply` (the notebook user's call): :func:`plan_request` with the reply as a
  :class:`Reply`, the same fields typed, the arrays as numpy arrays, a ``sample`` and a ``plot``
  (the dict API stays as it is; ``Reply.of`` views any reply dict, one read from a file too).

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
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from models import Params, default

from . import library as plan_library
from .config import default_settings
from .errors import PlannerError, Timeout, error_reply
from .library import PlanLibrary
from .problem import CONSTRAINTS, KINDS, METHODS
from .reports.exits import hard_stop
from .reply import reply_from_plan
from .request import ARRAY_FIELDS, GAIN_FIELD, REPLY_FIELDS, Request, loads, parse
from .results import Plan
from .solve import Planner, Resume
from .store import PlanStore, StoredPlan, shared_store

__all__ = ["plan_request", "plan_validated", "solve_request", "planner_info", "shared_planner", "version",
           "resume_of", "library_start", "warm", "Reply", "plan_reply", "plan_in_process"]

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
    continue).

    The problem is the request's, started from the continued plan's torque at ``at`` (the drives
    hold it then: :func:`planner.solve.resumed_problem`); a ``continue`` planned cold (the plan not
    held where it lands) starts from the kind's rule. A floating base: its frame I is B at the sensing instant
    and the stack's momentum is that of its ``start`` (relative) with B's twist ``base.velocity``
    (the active vehicle's navigation gives it; omitted, zero as in any request); the stored plan
    gives the guess only: its remainder's relative states, torques and multipliers, with B's
    attitude integrated along them from that momentum. A plan of the other kind of base (floating
    or inertial) is no guess for it: planned cold, saying so.
    """
    c = req.continuation
    if c is None:
        return None, None
    pr = req.problem
    if continued is None:
        why = f"plan {c.plan_id!r} is not known here"
    elif continued.digest != pr.params.digest() or continued.kinds != tuple(ph.kind for ph in pr.phases):
        why = f"plan {c.plan_id!r} has other parameters or phases than this request"
    elif continued.floating != (pr.base is not None):
        why = (f"plan {c.plan_id!r} was planned {'with' if continued.floating else 'without'} a floating base, this "
               f"request has {'none' if continued.floating else 'one'}")
    elif c.at > float(continued.t[-1]):
        why = f"continue.at = {c.at:g} s is past the end of plan {c.plan_id!r} ({float(continued.t[-1]):g} s)"
    else:
        return Resume(stored=continued, at=c.at, hold=c.hold), None
    held = f"; start.hold = {c.hold:g} s not applied (the torque on [0, hold] is this plan's own)" if c.hold else ""
    return None, f"planned cold: {why}{held}"


def library_start(req: Request, libraries: Sequence[PlanLibrary], planner: Planner
                  ) -> tuple[Resume | None, float | None]:
    """The warm start of a first plan from the nearest plan of ``libraries`` (:mod:`planner.library`)
    and its scaled distance; (None, None) when the request continues a plan or no library has a
    plan near enough that fits it."""
    if not libraries or req.continuation is not None:
        return None, None
    hit = plan_library.nearest(libraries, req.problem, req.transcription, planner.settings)
    if hit is None:
        return None, None
    return Resume(stored=hit[0], at=0.0, guess_only=True), hit[1]


def plan_validated(req: Request, *, timeout: float | None = None, start: float | None = None,
                   continued: StoredPlan | None = None, planner: Planner | None = None,
                   library: PlanLibrary | Sequence[PlanLibrary] | None = None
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
    caller's boundary to answer. library : plans a first plan starts from, one library or several
    (:func:`library_start`; default the process's, :func:`planner.library.current`): the reply's
    ``solver.library_distance`` says it did. A plan slower than a warm process's compiled ones
    says why in ``solver.note`` (:meth:`~planner.solve.Planner.slow_note`).
    """
    pl = planner if planner is not None else shared_planner()
    resume, cold = resume_of(req, continued)
    distance = None
    if resume is None:
        libs = plan_library.current() if library is None else (library,) if isinstance(library, PlanLibrary) \
            else tuple(library)
        resume, distance = library_start(req, libs, pl)
    warm = resume is not None and not resume.guess_only
    t0 = time.monotonic() if start is None else start
    deadline = _deadline(t0, timeout, req.timeout)
    plan = pl.solve(req.problem, req.transcription, deadline=deadline, resume=resume)
    model = pl.model(req.problem.params)
    try:  # the reply's samples and gains are inside the budget too
        sent = pl.resampled(plan, req.problem, req.samples, deadline=deadline)
        reply = reply_from_plan(req, plan, sent=sent, model=model, settings=pl.settings,
                                warm_start=warm, note=cold, deadline=deadline)
        solved = StoredPlan.of(req.problem, plan) if plan.status == "solved" else None
    except Timeout as exc:
        late = dataclasses.replace(plan, status="timeout", reason=exc.message)
        reply = reply_from_plan(req, late, model=model, settings=pl.settings, warm_start=warm, note=cold)
        solved = None
    if distance is not None:
        reply["solver"]["library_distance"] = round(distance, 3)
    slow = pl.slow_note(req.problem, req.transcription, plan)
    if slow is not None:
        reply["solver"]["note"] = slow
    return reply, solved


def warm(kinds: tuple[str, ...] = ("capture", "sequence"), *, planner: Planner | None = None) -> dict[str, Any]:
    """Put the compiled code of the default shapes in the cache (``nlp.cache_dir``): the embedded
    default case planned as each of ``kinds`` with its gains, compiled code waited for (``jit``
    "wait": the element blocks, the re-simulation, the limit checks, the gains' linearization;
    a minute or two of gcc on an empty cache, then loaded in milliseconds by every process).
    ``python3 cli.py warm`` runs it; the service's workers do before they serve.

    planner : the planner to warm (default: the process's); its own jit mode is restored after.
    Returns {"kinds", "statuses", "seconds" [s]}.
    """
    from .contact import default_request

    pl = planner if planner is not None else shared_planner()
    t0 = time.perf_counter()
    before = pl.settings
    pl.use_jit("wait")
    try:
        statuses = [plan_validated(parse(dict(default_request(), kind=kind, id=f"warm-{kind}",
                                              reply={"fields": [*ARRAY_FIELDS, GAIN_FIELD]})), planner=pl)[0].get("status")
                    for kind in kinds]
    finally:
        pl.settings = before
    return {"kinds": list(kinds), "statuses": statuses, "seconds": time.perf_counter() - t0}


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


# The reply's per-sample arrays and their shapes per sample (service/API.md): () is one number.
_REPLY_ARRAYS = {"t": (), "alpha": (6,), "alpha_dot": (6,), "tau": (6,), "pose": (6,), "velocity": (6,),
                 "leg_length": (6,), "interface_load": (4,), "phase": (), "gain": (6, 12)}


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Reply:
    """A reply (service/API.md) as a Python user reads it: its fields typed, its arrays numpy.

    status : "solved", "infeasible" or "error"; id, plan_id, kind, reason : str or None;
    error : {code, message, field} or None; objective [N^2 m^2 s], horizon [s] : float or None;
    phases : [{kind, t_start, t_end}]; payload, verification, solver, release, limits, peaks :
    the reply's objects (dicts; None when absent). Arrays (None when the reply has none, e.g.
    not solved or left out by ``reply.fields``): t (N,) [s]; tau (N, 6) [N m]; pose (N, 6) [m,
    rad]; velocity (N, 6) [m/s, rad/s] (v, omega in B); alpha (N, 6) [rad]; alpha_dot (N, 6)
    [rad/s]; leg_length (N, 6) [m]; interface_load (N, 4) [N, N, N m, N m]; phase (N,) int;
    gain (N, 6, 12). ``data`` is the reply dict itself (what :func:`plan_request` returns).
    """

    data: Mapping[str, Any]
    status: str
    id: str | None = None
    plan_id: str | None = None
    kind: str | None = None
    reason: str | None = None
    error: dict[str, Any] | None = None
    objective: float | None = None
    horizon: float | None = None
    phases: tuple[dict[str, Any], ...] = ()
    payload: dict[str, Any] | None = None
    verification: dict[str, Any] | None = None
    solver: dict[str, Any] | None = None
    release: dict[str, Any] | None = None
    limits: dict[str, Any] | None = None
    peaks: dict[str, Any] | None = None
    t: np.ndarray | None = None
    tau: np.ndarray | None = None
    pose: np.ndarray | None = None
    velocity: np.ndarray | None = None
    alpha: np.ndarray | None = None
    alpha_dot: np.ndarray | None = None
    leg_length: np.ndarray | None = None
    interface_load: np.ndarray | None = None
    phase: np.ndarray | None = None
    gain: np.ndarray | None = None

    @classmethod
    def of(cls, reply: Mapping[str, Any]) -> "Reply":
        """The typed view of a reply dict (from :func:`plan_request`, the service, or a file:
        :func:`planner.reports.replyfiles.read_reply`).

        Raises
        ------
        ValueError
            Not a reply (no ``status``), or an array of another shape than service/API.md's.
        """
        if not isinstance(reply, Mapping) or reply.get("status") not in ("solved", "infeasible", "error"):
            raise ValueError("not a reply: a mapping whose status is solved, infeasible or error")
        arrays: dict[str, np.ndarray] = {}
        n = len(reply["t"]) if isinstance(reply.get("t"), list) else None
        for k, shape in _REPLY_ARRAYS.items():
            if reply.get(k) is None:
                continue
            a = np.asarray(reply[k], dtype=int if k == "phase" else float)
            if a.shape != (n, *shape):
                raise ValueError(f"{k}: shape {a.shape}, expected {(n, *shape)}")
            a.flags.writeable = False
            arrays[k] = a

        def obj(key: str) -> dict[str, Any] | None:
            v = reply.get(key)
            return dict(v) if isinstance(v, Mapping) else None

        def num(key: str) -> float | None:
            v = reply.get(key)
            return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None

        return cls(data=reply, status=reply["status"], id=reply.get("id"), plan_id=reply.get("plan_id"),
                   kind=reply.get("kind"), reason=reply.get("reason"), error=obj("error"), objective=num("objective"),
                   horizon=num("horizon"),
                   phases=tuple(dict(p) for p in reply.get("phases") or () if isinstance(p, Mapping)),
                   payload=obj("payload"), verification=obj("verification"), solver=obj("solver"),
                   release=obj("release"), limits=obj("limits"), peaks=obj("peaks"), **arrays)

    @property
    def solved(self) -> bool:
        """Whether the reply is a plan that passed its verification."""
        return self.status == "solved"

    def to_dict(self) -> dict[str, Any]:
        """The reply dict (a copy of ``data``)."""
        return dict(self.data)

    def sample(self, times: Any) -> dict[str, np.ndarray]:
        """The arrays at ``times`` (M,) [s] within [0, horizon], each linear between the reply's
        samples (the contract's interpolation of ``tau`` and ``gain``; of the states a first-order
        one): {"t": (M,), and every array the reply has but ``phase``: (M, ...)}.

        Raises
        ------
        ValueError
            The reply has no samples.
        """
        if self.t is None or len(self.t) < 2:
            raise ValueError(f"the reply (status {self.status}) has no samples to interpolate")
        ts = np.clip(np.atleast_1d(np.asarray(times, float)), float(self.t[0]), float(self.t[-1]))
        out = {"t": ts}
        for k in _REPLY_ARRAYS:
            a = getattr(self, k)
            if k in ("t", "phase") or a is None:
                continue
            flat = a.reshape(len(a), -1)
            out[k] = np.stack([np.interp(ts, self.t, flat[:, j]) for j in range(flat.shape[1])], axis=-1) \
                .reshape(len(ts), *a.shape[1:])
        return out

    def plot(self, path: Any = None, **kw: Any) -> Any:
        """The plan's figure (:func:`planner.reports.plot.plot_reply`, needs dockplan[plot]): a
        matplotlib Figure, shown inline in a notebook; written to ``path`` when given."""
        from .reports.plot import plot_reply

        return plot_reply(self.data, path, **kw)


def plan_reply(request: Mapping[str, Any] | bytes | str, *, timeout: float | None = None,
               store: PlanStore | None = None) -> Reply:
    """:func:`plan_request` with its reply as a :class:`Reply` (arrays as numpy arrays); like it,
    never raises for a user's error (see ``status`` and ``error``)."""
    return Reply.of(plan_request(request, timeout=timeout, store=store))


def plan_in_process(request: Mapping[str, Any], *, default_budget: float, grace: float,
                    report: Callable[[Mapping[str, Any]], int]) -> Mapping[str, Any]:
    """Plan ``request`` in this process (:func:`plan_request`) within its budget, as the
    service bounds a worker: the request's ``timeout`` [s] (else ``default_budget``), and ``grace``
    [s] past it the process ends with ``report(timeout error reply)``'s exit code, whatever the solve
    is doing. Returns the reply."""
    own = request.get("timeout")
    budget = float(own) if isinstance(own, (int, float)) and not isinstance(own, bool) and own > 0 else \
        float(default_budget)
    rid = request.get("id") if isinstance(request.get("id"), str) else None
    late = Timeout(f"no answer within the budget of {budget:g} s (+ {grace:g} s): the plan was stopped")
    with hard_stop(budget + grace, lambda: report(error_reply(late, rid))):
        return plan_request(request, timeout=budget)
