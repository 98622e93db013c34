"""A pool of solver worker processes with a bounded queue, deadlines and crash recovery.

Ipopt with MUMPS is not safe in parallel threads of one process, so parallel solves are
processes: ``size`` workers (default the number of cores), each a spawned interpreter that gets
the plan function by reference (a module-level function, :data:`~service.handler.WorkerPlan`)
and keeps it (and so the planner's cache of built solvers) across requests. A worker's loop
(:func:`_worker_main`) is: take a :class:`~service.handler.Job`, send back
:func:`service.handler.answer` of it (the worker's one catch-all). Each worker has its own pipe
and its own runner thread in the serving process (whose catch-all is :meth:`WorkerPool._run_slot`),
so a crash or a hang is charged to exactly the request that caused it.

* :meth:`WorkerPool.submit` takes a :class:`~service.handler.Job` and a ``done`` callback, or
  returns False at once when ``size + queue`` requests are already in flight (the caller
  answers ``busy``).
* A request's budget runs from its arrival: a request still queued at its deadline is answered
  ``timeout`` without a solve; a solve still running ``kill_grace`` past it is killed, the
  worker replaced and the request answered ``timeout``. A batch's job (``submit(...,
  from_start=True)``) has its clocks start only when a ready worker takes it, so that time
  spent waiting, or waiting for a replaced worker to import the planner, is never charged to
  it; its ``kill_after`` is a hard limit counted from there.
* A worker that dies mid-solve is replaced and its request answered ``internal``.
* Each worker's numpy and scipy run on ``pool.blas_threads`` BLAS threads (threadpoolctl, in the
  worker only): workers are one per core and Ipopt keeps each core busy.
* Workers ignore SIGINT from their first instruction (they are started with it blocked), so
  a terminal's Ctrl-C reaches only the process that owns the pool.
* :meth:`WorkerPool.stop` takes no new request and goes on solving those in flight for a grace
  period; then it kills the solves under way and refuses them, and whatever is still queued,
  with ``busy`` ("shutting down").

``done`` is called exactly once per accepted request, on a runner thread, with a
:class:`JobResult`: the worker's :class:`~service.handler.Answer` (reply bodies, the solved plan
unnamed: the caller files and names it, :func:`service.handler.finish`) or the pool's own error
body, and the times.
"""
from __future__ import annotations

import collections
import dataclasses
import importlib
import logging
import multiprocessing
import os
import signal
import socket
import sys
import threading
import time
from multiprocessing.connection import wait as mp_wait
from typing import Any, Callable

import threadpoolctl

from planner.contact import default_request
from planner.errors import Busy, PlannerError, Timeout
from planner.request import parse

from .handler import Answer, Job, WorkerPlan, answer, error_body, plan_with_planner
from .settings import settings

__all__ = ["WorkerPool", "JobResult", "PoolError", "warm_up", "load_library", "WARM_UP_KINDS", "SHUTTING_DOWN"]

log = logging.getLogger(__name__)


class PoolError(RuntimeError):
    """The pool could not start its workers (a plan function a worker cannot get, a failed start, a time-out)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class JobResult(Answer):
    """What became of one request: the worker's answer (``bodies``, ``solved``) or the pool's
    own error body (busy, timeout, a crashed worker), and

    plan_time : wall-clock time of the plan function and the encoding in the worker [s] (None:
        not solved); wait_time : time from arrival to the start of the solve [s]; pid : the
        worker's process id (None: not solved).
    """

    plan_time: float | None = None
    wait_time: float
    pid: int | None = None


WARM_UP_KINDS = ("capture", "sequence")  # the default shapes a planner worker builds before it is ready
# The busy message of a request refused because the instance stops (the pool's and the service's).
SHUTTING_DOWN = "the service is shutting down; retry on another instance"


def warm_up() -> dict[str, Any]:
    """Make a worker of the planner's own plan function ready to serve at full speed.

    Plans the default shapes (a capture and the sequence of the embedded default case, the
    default grid) twice on the worker's planner (:func:`planner.api.shared_planner`): first with
    compiled element blocks, re-simulation, limit checks and gains waited for
    (:func:`planner.api.warm`, ``jit`` "wait": loaded from the cache, ``~/.cache/dockplan``, or
    compiled now, a minute of gcc once per machine, before the service declares its liveliness
    token), then as it will serve (``jit`` "background": NLPs of other
    parameter sets use compiled blocks when cached and are otherwise evaluated interpreted while
    their blocks compile in the background, so no request waits on gcc), which also pays each
    NLP's solver set-up. The mode is the planner's own (:meth:`planner.solve.Planner.use_jit`);
    DOCKPLAN_JIT, when set, overrides both. Nothing process-wide is changed.

    Returns {"kinds", "statuses", "seconds" [s]} (what the worker reports with ``ready``).
    """
    from planner.api import plan_validated, shared_planner, warm  # CasADi: in the worker only

    t0 = time.perf_counter()
    planner = shared_planner()
    warm(WARM_UP_KINDS, planner=planner)  # jit "wait", with the gains: every compiled Function a plan uses
    planner.use_jit("background")
    requests = [parse(dict(default_request(), kind=kind, id=f"warm-up-{kind}")) for kind in WARM_UP_KINDS]
    statuses = [plan_validated(r, planner=planner)[0].get("status") for r in requests]
    return {"kinds": list(WARM_UP_KINDS), "statuses": statuses, "seconds": time.perf_counter() - t0}


def load_library() -> dict[str, Any] | None:
    """Load the plan libraries of settings ``pool.library`` (if set: a list of files) as this
    worker's (:func:`planner.library.use`); {"plans", "bytes", "seconds"} of them, None without.

    Raises
    ------
    planner.library.LibraryError
        A file cannot be read as a plan library (the worker then fails to start, naming it).
    """
    paths = settings()["pool"].get("library")
    if not paths:
        return None
    from planner import library

    t0 = time.perf_counter()
    libs = [library.PlanLibrary.load(p) for p in paths]
    library.use(*libs)
    return {"plans": sum(len(lib) for lib in libs), "bytes": sum(lib.nbytes for lib in libs),
            "seconds": time.perf_counter() - t0}


def _worker_main(conn, plan: WorkerPlan, warm: bool = False) -> None:
    """A worker process: answer jobs from ``conn`` until it closes or sends None."""
    # Ctrl-C is the pool owner's to handle. The worker was started with SIGINT blocked (see
    # _blocked_sigint), so a Ctrl-C during the interpreter's start stayed pending: ignore it
    # from now on, then unblock (a pending SIGINT is dropped).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    try:
        os.dup2(2, 1)  # native prints (Ipopt's banner) go to stderr: the service's stdout stays clean
    except OSError:
        pass
    # One BLAS thread per worker (settings pool.blas_threads): this process's numpy and scipy
    # only, kept for its life; the owner's environment and threads are not touched.
    threadpoolctl.threadpool_limits(limits=int(settings()["pool"]["blas_threads"]))
    info = None
    if plan is plan_with_planner:
        try:
            # What the planner's plan function imports on its first call (CasADi: seconds on a
            # loaded machine) is imported now, before the worker reports ready, so that no
            # request's budget or hard limit pays for it.
            importlib.import_module("planner.api")
            lib = load_library()
            if warm:
                conn.send(("warming", os.getpid()))  # the pool waits for it beyond start_timeout
                info = warm_up()
            if lib is not None:
                info = {**(info or {}), "library": lib}
        except Exception as exc:  # noqa: BLE001 - the worker's start: reported to the pool, which fails to start
            conn.send(("failed", f"{type(exc).__name__}: {exc}"))
            return
    conn.send(("ready", os.getpid(), info))
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        t0 = time.perf_counter()
        done = answer(job, plan)
        conn.send(("done", done, time.perf_counter() - t0))


class _blocked_sigint:
    """Block SIGINT in this thread while a worker starts: the child inherits the mask and so
    never gets a KeyboardInterrupt before :func:`_worker_main` ignores SIGINT."""

    def __enter__(self) -> None:
        self._old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})

    def __exit__(self, *exc: Any) -> None:
        signal.pthread_sigmask(signal.SIG_SETMASK, self._old)


class _Worker:
    def __init__(self, ctx, plan: WorkerPlan, warm: bool = False):
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child, plan, warm), daemon=True,
                                name="dockplan-worker")
        with _blocked_sigint():
            self.proc.start()
        child.close()
        self.pid: int | None = None
        self.warm_up: dict[str, Any] | None = None

    def wait_ready(self, timeout: float | None) -> None:
        ready = mp_wait([self.conn, self.proc.sentinel], timeout=timeout)
        if self.conn in ready:
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                msg = ("failed", f"worker exited with code {self.proc.exitcode} while starting")
            if msg[0] == "warming":
                # Imported: the warm-up (NLP builds, a compilation on an empty cache) is bounded
                # by its own work, not by start_timeout; a worker that dies is still seen.
                return self.wait_ready(None)
            if msg[0] == "ready":
                self.pid, self.warm_up = msg[1], msg[2]
                return
            self.kill()
            raise PoolError(f"worker failed to start: {msg[1]}")
        self.kill()
        if ready:
            raise PoolError(f"worker exited with code {self.proc.exitcode} while starting")
        raise PoolError(f"worker not ready within {timeout} s")

    def alive(self) -> bool:
        return self.proc.is_alive()

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(timeout=5.0)
        self.conn.close()

    def close(self, timeout: float) -> None:
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.proc.join(timeout=timeout)
        self.kill()


@dataclasses.dataclass
class _Item:
    job: Job
    done: Callable[[JobResult], None]
    received: float
    from_start: bool = False
    kill_after: float | None = None
    settled: bool = False


class WorkerPool:
    """Worker processes solving :class:`~service.handler.Job` s; see the module docstring.

    Parameters
    ----------
    size : int, optional
        Worker processes (default ``os.cpu_count()``).
    plan : WorkerPlan
        The plan function, ``plan(job) -> Planned`` (default
        :func:`service.handler.plan_with_planner`, the planner's own): a module-level function,
        which a spawned worker gets by reference.
    queue : int, optional
        Requests that may wait beyond the ``size`` being solved (default: settings ``pool.queue``).
    start_method : str
        multiprocessing start method; "spawn" (default) keeps CasADi/Ipopt and Zenoh's threads
        out of the children.
    kill_grace : float, optional
        Seconds past a request's budget before its worker is killed (default settings).
    warm_up : bool
        Each worker of the planner's own plan function runs :func:`warm_up` before it reports
        ready (the service: its token comes only after; a batch need not).

    Raises
    ------
    ValueError
        ``size`` below 1 or ``queue`` below 0.
    """

    def __init__(self, size: int | None = None, *, plan: WorkerPlan = plan_with_planner,
                 queue: int | None = None, start_method: str = "spawn", kill_grace: float | None = None,
                 warm_up: bool = False):
        cfg = settings()["pool"]
        self.size = int(size) if size is not None else (os.cpu_count() or 1)
        self.queue = int(queue) if queue is not None else int(cfg["queue"])
        if self.size < 1:
            raise ValueError(f"workers must be at least 1, got {self.size}")
        if self.queue < 0:
            raise ValueError(f"queue must be at least 0, got {self.queue}")
        self._plan = plan
        self._warm = bool(warm_up)
        self._ctx = multiprocessing.get_context(start_method)
        self._kill_grace = float(cfg["kill_grace"] if kill_grace is None else kill_grace)
        self._start_timeout = float(cfg["start_timeout"])
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._pending: collections.deque[_Item] = collections.deque()
        self._in_flight = 0
        self._stopping = False
        self._stop_at: float | None = None
        self._wake_r, self._wake_w = socket.socketpair()
        self._workers: list[_Worker | None] = []
        self._threads: list[threading.Thread] = []
        self.restarts = 0
        self.served = 0

    # ---------------------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Spawn the workers and wait until each is ready.

        Raises
        ------
        PoolError
            A plan function that is no module-level function (a spawned worker gets it by
            reference), a worker that fails to start or is not ready within ``start_timeout``.
        """
        module = sys.modules.get(getattr(self._plan, "__module__", None) or "")
        if getattr(module, getattr(self._plan, "__qualname__", ""), None) is not self._plan:
            raise PoolError(f"the plan function must be a module-level function (a spawned worker gets it by "
                            f"reference), got {self._plan!r}")
        spawned = [_Worker(self._ctx, self._plan, self._warm) for _ in range(self.size)]
        try:
            for w in spawned:
                w.wait_ready(self._start_timeout)
        except PoolError:
            for w in spawned:
                w.kill()
            raise
        self._workers = list(spawned)
        for i in range(self.size):
            t = threading.Thread(target=self._run_slot, args=(i,), name=f"dockplan-runner-{i}", daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self, grace: float | None = None) -> None:
        """Take no new request; solve what is in flight for ``grace`` seconds; then kill the
        solves under way and refuse them and whatever is still queued with ``busy``.

        Every request accepted by :meth:`submit` has had its ``done`` call when this returns.
        """
        grace = float(settings()["pool"]["shutdown_grace"]) if grace is None else float(grace)
        with self._lock:
            if self._stopping:
                return
            self._stopping = True
            self._stop_at = time.monotonic() + grace
            self._cond.notify_all()
        self._wake_w.send(b"x")
        for t in self._threads:
            t.join(timeout=grace + self._kill_grace + 10.0)
        for w in self._workers:
            if w is not None:
                w.close(timeout=2.0)
        self._wake_r.close()
        self._wake_w.close()

    def __enter__(self) -> "WorkerPool":
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    # ------------------------------------------------------------------------------- intake
    @property
    def capacity(self) -> int:
        """Requests that can be in flight at once (being solved or waiting)."""
        return self.size + self.queue

    @property
    def in_flight(self) -> int:
        with self._lock:
            return self._in_flight

    def warm_ups(self) -> list[dict[str, Any] | None]:
        """What each current worker's :func:`warm_up` reported (None: none was run)."""
        return [w.warm_up if w is not None else None for w in self._workers]

    def pids(self) -> list[int | None]:
        """Process ids of the current workers (None while one is being replaced)."""
        return [w.pid if w is not None else None for w in self._workers]

    def submit(self, job: Job, done: Callable[[JobResult], None], *, from_start: bool = False,
               kill_after: float | None = None) -> bool:
        """Queue ``job``; False (and no ``done`` call) when the pool is full or stopping.

        Parameters
        ----------
        from_start : bool
            Start the job's budget (``job.budget`` [s]) when a ready worker takes it rather
            than at its arrival, and never time it out while it waits (a batch's case).
        kill_after : float, optional
            Hard limit [s] on the solve, counted from when a ready worker takes it: past it
            the worker is killed and replaced and the job answered ``timeout`` (default: the
            budget's end plus ``kill_grace``).
        """
        if kill_after is not None and not kill_after > 0:
            raise ValueError(f"kill_after must be positive, got {kill_after!r}")
        with self._lock:
            if self._stopping or self._in_flight >= self.capacity:
                return False
            self._in_flight += 1
            self._pending.append(_Item(job, done, time.monotonic(), from_start, kill_after))
            self._cond.notify()
        return True

    # ------------------------------------------------------------------------------ runners
    def _take(self) -> _Item | None:
        with self._lock:
            while not self._pending and not self._stopping:
                self._cond.wait()
            return self._pending.popleft() if self._pending else None

    def _settle(self, item: _Item, result: JobResult) -> None:
        """Count the request out and call its ``done`` (a failure of ``done`` is the runner's to
        log: :meth:`_run_slot`)."""
        if item.settled:
            return
        item.settled = True
        with self._lock:
            self._in_flight -= 1
            self.served += 1
        item.done(result)

    def _refuse(self, item: _Item, exc: PlannerError, waited: float, pid: int | None = None) -> None:
        """Settle ``item`` with the error reply of ``exc``, unsolved."""
        self._settle(item, JobResult(bodies=(error_body(exc, item.job.id),), wait_time=waited, pid=pid))

    def _retire(self, slot: int) -> None:
        """Kill the slot's worker (if any); the slot is empty until :meth:`_replace`."""
        old = self._workers[slot]
        self._workers[slot] = None
        if old is not None:
            old.kill()

    def _replace(self, slot: int) -> _Worker | None:
        """A fresh worker in ``slot`` (None when stopping or when it cannot start)."""
        self._retire(slot)
        if self._stopping:
            return None
        try:
            w = _Worker(self._ctx, self._plan, self._warm)
            w.wait_ready(self._start_timeout)
        except PoolError:
            log.exception("could not replace worker %d", slot)
            return None
        self.restarts += 1
        self._workers[slot] = w
        return w

    def _run_slot(self, slot: int) -> None:
        """A runner thread: serve the slot's requests, one at a time; the serving process's
        catch-all of the pool (whatever goes wrong here, the request gets its error reply)."""
        # Workers this thread replaces inherit its signal mask: SIGINT blocked (see _Worker).
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        while True:
            item = self._take()
            if item is None:
                return
            try:
                self._serve(slot, item)
            except Exception as exc:  # noqa: BLE001 - the runner's boundary: answer, whatever went wrong
                log.exception("runner %d failed on request %r", slot, item.job.id)
                self._settle(item, JobResult(bodies=(error_body(exc, item.job.id),),
                                             wait_time=time.monotonic() - item.received))

    def _serve(self, slot: int, item: _Item) -> None:
        job = item.job
        start = time.monotonic()
        waited = start - item.received
        deadline = item.received + job.budget
        if self._stop_at is not None and start >= self._stop_at:
            self._refuse(item, Busy(SHUTTING_DOWN), waited)
            return
        if start >= deadline and not item.from_start:
            self._refuse(item, Timeout(f"the request waited {waited:.3f} s for a worker, beyond its timeout of "
                                       f"{job.budget:g} s"), waited)
            return
        w = self._workers[slot]
        if (w is None or not w.alive()) and self._stopping:
            self._refuse(item, Busy(SHUTTING_DOWN), waited)
            return
        if w is None or not w.alive():
            w = self._replace(slot)
            if w is None:
                self._refuse(item, PlannerError("no worker process could be started for this request"), waited)
                return
        began = time.monotonic()  # a ready worker takes the job
        if item.from_start:
            deadline = began + job.budget
        try:
            w.conn.send(dataclasses.replace(job, budget=deadline - began))
        except (OSError, ValueError):
            self._crashed(slot, w, item, waited)
            return
        hard = deadline + self._kill_grace if item.kill_after is None else began + item.kill_after
        watch = [w.conn, w.proc.sentinel, self._wake_r]
        while True:
            limit = hard if self._stop_at is None else min(hard, self._stop_at)
            ready = mp_wait(watch, timeout=max(0.0, limit - time.monotonic()))
            if w.conn in ready:
                try:
                    _, done, dt = w.conn.recv()
                except (EOFError, OSError):
                    self._crashed(slot, w, item, waited)
                    return
                self._settle(item, JobResult(bodies=done.bodies, solved=done.solved, plan_time=dt, wait_time=waited,
                                             pid=w.pid))
                return
            if w.proc.sentinel in ready:
                self._crashed(slot, w, item, waited)
                return
            if self._wake_r in ready:
                watch.remove(self._wake_r)  # the stop deadline is known from now on
                continue
            if self._stop_at is not None and time.monotonic() >= self._stop_at and time.monotonic() < hard:
                log.warning("stopping: killing worker %d solving request %r", w.pid, job.id)
                self._retire(slot)
                self._refuse(item, Busy("the service is shutting down: the solve was stopped; retry on another "
                                        "instance"), waited, w.pid)
                return
            if item.kill_after is not None:
                why = f"the solve gave no reply within its hard limit of {item.kill_after:g} s"
            else:
                why = f"the solve exceeded the request's timeout of {job.budget:g} s"
            log.warning("request %r: %s: killing worker %d", job.id, why, w.pid)
            self._retire(slot)  # answer first, then pay for the new worker's start
            self._refuse(item, Timeout(f"{why}; its worker was stopped and replaced"), waited, w.pid)
            self._replace(slot)
            return

    def _crashed(self, slot: int, w: _Worker, item: _Item, waited: float) -> None:
        w.proc.join(timeout=5.0)
        code = w.proc.exitcode
        how = f"was killed by signal {-code}" if code is not None and code < 0 else f"exited with code {code}"
        log.error("worker %s %s while solving request %r", w.pid, how, item.job.id)
        self._retire(slot)
        self._refuse(item, PlannerError(f"the worker process solving this request {how}; it was replaced"), waited,
                     w.pid)
        self._replace(slot)

