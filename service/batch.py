"""Where many plans come from: the two runners of :class:`planner.analyses.runner.PlanMany`.

* :class:`LocalPlanMany`: the service's :class:`~service.pool.WorkerPool` on this machine (one
  pipe per worker, so a crash or a hang is charged to exactly the request that caused it); each
  request is validated first as the service does (:func:`service.handler.prepare`), a refused
  one answered ``invalid_request`` without a worker; a request's budget and its ``kill_after``
  hard limit start when a ready worker takes it (never while a replaced worker still imports
  the planner). Replies come as each solve ends.
* :class:`ZenohPlanMany`: every live planner instance over Zenoh, through
  :func:`service.client.plan_many` (as many requests in flight per instance as it has workers,
  ``busy`` answers re-sent), in chunks so that replies come, and are kept, as they are answered.
* :func:`open_runner`: the one or the other by name (``--via local`` / ``--via zenoh``), opened
  and closed around a ``with`` block.
* :func:`zenoh_plan_function`: one plan at a time over Zenoh, errors as replies, and
  :func:`open_plan_function`, it or the planner in this process by name (the plan function of
  :func:`planner.flight.mockup.fly`).

The batch of a CASES file, the boundary search and the dispersion study take either runner
(:func:`planner.analyses.runner.run_batch`, :func:`planner.analyses.boundary.find_boundaries`,
:func:`planner.analyses.montecarlo.run_study`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import queue
from typing import Any, Callable, Iterator, Mapping, Sequence

from planner.analyses.runner import PlanMany, RequestData, RunnerFailed, sigint_ignored
from planner.errors import PlannerError, error_reply

from . import protocol
from .handler import Job, WorkerPlan, finish, plan_with_planner, prepare
from .pool import JobResult, PoolError, WorkerPool

__all__ = ["LocalPlanMany", "ZenohPlanMany", "open_runner", "open_plan_function", "zenoh_plan_function", "VIA"]

log = logging.getLogger(__name__)

VIA = ("local", "zenoh")
"""The runners :func:`open_runner` opens by name."""

# Requests handed to service.client.plan_many at a time: enough to keep a few instances' workers
# busy, few enough that replies are yielded (and a batch's results written, resumable) as they
# come. assumed; it belongs in service/settings.toml once that file's loader takes new keys.
_ZENOH_CHUNK = 16


def _request_id(request: RequestData) -> str | None:
    rid = request.get("id") if isinstance(request, Mapping) else None
    return rid if isinstance(rid, str) else None


def _job(request: RequestData) -> Job | dict[str, Any]:
    """The request validated into a job (one reply body: no ``reply.max_bytes`` here), or its
    error reply when it is refused."""
    text = request if isinstance(request, str) else json.dumps(request)
    try:
        return dataclasses.replace(prepare(text.encode("utf-8", "surrogatepass")), max_bytes=None)
    except PlannerError as exc:  # refused as the service would: no solve
        return error_reply(exc, _request_id(request))
    except Exception as exc:  # noqa: BLE001 - a request never stops the run
        log.exception("validating request %r failed", _request_id(request))
        return error_reply(exc, _request_id(request))


def _reply(outcome: JobResult) -> dict[str, Any]:
    """The reply dict of an outcome's body."""
    try:
        return protocol.decode(finish(outcome)[0][1])
    except (IndexError, ValueError) as exc:
        return error_reply(PlannerError(f"the worker's reply could not be read: {exc}"), None)


class LocalPlanMany:
    """:class:`~planner.analyses.runner.PlanMany` on a local :class:`WorkerPool`, kept across
    calls (the workers keep their built solvers); a context manager (its exit stops the workers).

    The pool starts with the first request that needs a worker, with ``jobs`` workers but never
    more than the requests of the call that starts it (a rerun with nothing to plan starts
    none); :meth:`stop` ends it, and the next call starts another. A failing request
    (error reply, crash, hang past ``kill_after``) gets its error reply.

    Parameters
    ----------
    jobs : int, optional
        Worker processes (default: the number of cores).
    plan : WorkerPlan
        The plan function, ``plan(job) -> Planned``, a module-level function (a spawned worker
        gets it by reference). Default :func:`service.handler.plan_with_planner`.
    kill_after : float, optional
        Hard wall-clock limit per request [s] from when a ready worker takes it: past it the
        worker is killed and replaced and the request answered ``timeout`` (default: the
        request's budget plus the pool's ``kill_grace``, service/settings.toml).

    Raises
    ------
    RunnerFailed
        From the iterator: the workers could not start (bad plan function, import failure).
    """

    def __init__(self, jobs: int | None = None, *, plan: WorkerPlan = plan_with_planner,
                 kill_after: float | None = None):
        if jobs is not None and jobs < 1:
            raise ValueError(f"jobs must be at least 1, got {jobs!r}")
        if kill_after is not None and not kill_after > 0:
            raise ValueError(f"kill_after must be positive, got {kill_after!r}")
        self.jobs = jobs or os.cpu_count() or 1
        self.plan = plan
        self.kill_after = kill_after
        self._pool: WorkerPool | None = None
        self._outcomes: queue.Queue[tuple[int, JobResult]] = queue.Queue()
        self._late: list[tuple[int, dict[str, Any]]] = []

    def __enter__(self) -> "LocalPlanMany":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def _started(self, wanted: int) -> WorkerPool:
        if self._pool is None:
            pool = WorkerPool(min(self.jobs, wanted), plan=self.plan, queue=0)
            try:
                pool.start()
            except PoolError as exc:
                raise RunnerFailed(f"the workers could not start: {exc}") from None
            self._pool = pool
        return self._pool

    def __call__(self, requests: Sequence[RequestData]) -> Iterator[tuple[int, dict[str, Any]]]:
        return self._replies(list(requests))

    def _replies(self, requests: list[RequestData]) -> Iterator[tuple[int, dict[str, Any]]]:
        outcomes: queue.Queue[tuple[int, JobResult]] = queue.Queue()
        self._outcomes, self._late = outcomes, []
        pending = list(range(len(requests)))[::-1]
        in_flight = 0
        try:
            while pending or in_flight:
                while pending and (self._pool is None or in_flight < self._pool.size):
                    i = pending.pop()
                    job = _job(requests[i])
                    if isinstance(job, dict):
                        yield i, job
                        continue
                    pool = self._started(len(pending) + 1)
                    if not pool.submit(job, lambda o, i=i: outcomes.put((i, o)), from_start=True,
                                       kill_after=self.kill_after):
                        raise RunnerFailed("the worker pool refused a request (it is stopping)")
                    in_flight += 1
                if in_flight:
                    i, o = outcomes.get()
                    in_flight -= 1
                    yield i, _reply(o)
        finally:
            # Left before its end (break, Ctrl-C): stop, keeping what finished, unless a later call took over.
            if in_flight and self._outcomes is outcomes:
                self._halt()

    def _halt(self) -> None:
        """Stop the workers now; the solves that finished but were not yielded go to ``_late``."""
        with sigint_ignored():
            pool, self._pool = self._pool, None
            if pool is not None:
                pool.stop(grace=0.0)
            while not self._outcomes.empty():
                i, o = self._outcomes.get_nowait()
                if o.plan_time is not None:  # a real solve, not the stop's refusal
                    self._late.append((i, _reply(o)))

    def stop(self) -> list[tuple[int, dict[str, Any]]]:
        """Stop the workers at once (a later call starts new ones); ``(index, reply)`` of the
        solves that finished but were not yielded."""
        self._halt()
        late, self._late = self._late, []
        return late


class ZenohPlanMany:
    """:class:`~planner.analyses.runner.PlanMany` over every live planner instance on ``prefix``
    (:func:`service.client.plan_many`), on an open Zenoh ``session``.

    The requests go in chunks of ``chunk``; each chunk's replies are yielded when it is answered.
    ``served`` lists, in the order the replies are yielded, the Zenoh id of the instance that
    answered each (None when none could).

    Parameters
    ----------
    session : zenoh.Session
    prefix : str, optional
        Key prefix of the planners (default service/settings.toml ``zenoh.prefix``).
    per_instance : int, optional
        Requests in flight per instance (default: each instance's worker count).
    wait : float, optional
        How long to wait for each reply [s] (default ``client.timeout``).
    chunk : int, optional
        Requests per call of :func:`service.client.plan_many`.

    Raises
    ------
    RunnerFailed
        From the iterator: no instance is live, the session failed.
    """

    def __init__(self, session: Any, *, prefix: str | None = None, per_instance: int | None = None,
                 wait: float | None = None, chunk: int | None = None):
        self.chunk = _ZENOH_CHUNK if chunk is None else int(chunk)
        if self.chunk < 1:
            raise ValueError(f"chunk must be at least 1, got {chunk!r}")
        self.session, self.prefix, self.per_instance, self.wait = session, prefix, per_instance, wait
        self.served: list[str | None] = []

    def __call__(self, requests: Sequence[RequestData]) -> Iterator[tuple[int, dict[str, Any]]]:
        return self._replies(list(requests))

    def _replies(self, requests: list[RequestData]) -> Iterator[tuple[int, dict[str, Any]]]:
        from . import client

        for start in range(0, len(requests), self.chunk):
            who: list[str | None] = []
            try:
                got = client.plan_many(requests[start:start + self.chunk], session=self.session, prefix=self.prefix,
                                       per_instance=self.per_instance, timeout=self.wait, served_by=who)
            except Exception as exc:  # noqa: BLE001 - any transport failure stops the run
                raise RunnerFailed(f"{type(exc).__name__}: {_one_line(exc)}") from exc
            for k, reply in enumerate(got):
                self.served.append(who[k] if k < len(who) else None)
                yield start + k, reply

    def stop(self) -> list[tuple[int, dict[str, Any]]]:
        """Nothing to drop: a chunk's replies are yielded as soon as they are all in."""
        return []


def _one_line(exc: BaseException) -> str:
    """A Zenoh error's text without the source location it appends."""
    return str(exc).split(" at /", 1)[0].strip()


@contextlib.contextmanager
def open_runner(via: str = "local", *, jobs: int | None = None, kill_after: float | None = None,
                plan: WorkerPlan = plan_with_planner, connect: Sequence[str] | None = None,
                mode: str | None = None, config: str | os.PathLike | None = None, prefix: str | None = None,
                per_instance: int | None = None, wait: float | None = None) -> Iterator[PlanMany]:
    """The runner ``via`` names, open for a ``with`` block and closed after.

    ``"local"``: :class:`LocalPlanMany` of ``jobs``, ``plan``, ``kill_after``. ``"zenoh"``: a
    Zenoh session of ``connect``, ``mode``, ``config`` (:func:`service.client.open_session`) and
    :class:`ZenohPlanMany` on it with ``prefix``, ``per_instance``, ``wait`` [s].

    Raises
    ------
    RunnerFailed
        The Zenoh session cannot be opened.
    ValueError
        ``via`` is neither.
    """
    if via == "local":
        with LocalPlanMany(jobs, plan=plan, kill_after=kill_after) as runner:
            yield runner
        return
    if via != "zenoh":
        raise ValueError(f"via must be one of {', '.join(VIA)}, got {via!r}")
    from . import client

    with contextlib.ExitStack() as stack:
        try:
            session = stack.enter_context(client.open_session(connect=connect, mode=mode, config=config))
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types
            raise RunnerFailed(f"cannot open a Zenoh session ({type(exc).__name__}: {_one_line(exc)})") from None
        yield ZenohPlanMany(session, prefix=prefix, per_instance=per_instance, wait=wait)


@contextlib.contextmanager
def open_plan_function(via: str = "local", *, connect: Sequence[str] | None = None, mode: str | None = None,
                       config: str | os.PathLike | None = None, prefix: str | None = None,
                       wait: float | None = None) -> Iterator[Callable[[Mapping[str, Any]], dict[str, Any]]]:
    """One plan at a time, errors as replies, for a ``with`` block: ``"local"``, :func:`planner.api.plan_request`
    in this process; ``"zenoh"``, :func:`zenoh_plan_function` on a session of ``connect``, ``mode``, ``config``
    opened for the block.

    Raises
    ------
    service.client.ConnectFailed
        The Zenoh session cannot be opened.
    """
    if via == "local":
        from planner.api import plan_request
        yield plan_request
        return
    if via != "zenoh":
        raise ValueError(f"via must be one of {', '.join(VIA)}, got {via!r}")
    from . import client

    with client.open_session(connect=connect, mode=mode, config=config) as session:
        yield zenoh_plan_function(session, prefix=prefix, wait=wait)


def zenoh_plan_function(session: Any, *, prefix: str | None = None,
                        wait: float | None = None) -> Callable[[Mapping[str, Any]], dict[str, Any]]:
    """One plan at a time over Zenoh (:func:`service.client.plan` on ``session``): a request in,
    its reply out; an error reply, or no answer within ``wait`` [s], comes back as its error
    reply (as :func:`planner.api.plan_request` does), never raised."""
    from . import client

    def plan(request: Mapping[str, Any]) -> dict[str, Any]:
        try:
            return client.plan(request, session=session, prefix=prefix, timeout=wait)
        except client.ServiceError as exc:
            return exc.to_dict()

    return plan
