"""Batches of plan requests: locally on the service's worker pool, or on running services.

:func:`run_batch` plans every case of a CASES file (:func:`planner.analyses.cases.load_cases`) whose
result ``DIR/<name>.json`` does not exist yet, on a :class:`~service.pool.WorkerPool` of
``jobs`` worker processes (the pool of the service: one pipe per worker, so a crash or a hang
is charged to exactly the case that caused it), writing each reply atomically as it arrives;
:func:`run_remote_batch` does the same through a ``plan_many`` function (the Zenoh client
spreading the cases over running planner services). Both return a :class:`BatchResult`.
:class:`LocalPlanMany` is the local pool as a ``plan_many`` function (a list of requests in,
their replies out), for studies that decide their next requests from the last replies
(:mod:`planner.analyses.boundary`).

A case is validated before it is sent, as the service does (:func:`service.handler.prepare`):
a refused one is recorded as its ``invalid_request`` reply without a solve. A failing case (an
error reply, an exception in the plan function, a crashed or hung worker) is recorded as an
error reply and never stops the batch. Each case's budget and its ``kill_after`` hard limit
start when a ready worker takes it (never while a replaced worker still imports the planner).
KeyboardInterrupt (Ctrl-C) stops the workers, keeps every finished result (a second Ctrl-C
during that cleanup is ignored) and reports ``interrupted``; rerunning resumes.

Progress goes to stderr: a tqdm bar on a terminal (plain lines when tqdm is not installed),
one line per case otherwise (a log, a CI job).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import queue
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

from planner.analyses.cases import Case, prepare_request
from planner.errors import PlannerError, error_reply
from planner.reports.replyfiles import write_reply
from planner.reports.summary import status_counts, summary_row, write_summary

from . import protocol
from .handler import WorkerPlan, finish, plan_with_planner, prepare
from .pool import JobResult, PoolError, WorkerPool

__all__ = ["BatchResult", "run_batch", "run_remote_batch", "LocalPlanMany", "SUMMARY_FILE", "REQUESTS_DIR"]

log = logging.getLogger(__name__)

SUMMARY_FILE = "summary.csv"
REQUESTS_DIR = "requests"  # DIR/requests/<case>.json: each request as planned


@dataclasses.dataclass(frozen=True)
class BatchResult:
    """What a batch run did.

    Attributes
    ----------
    rows : list of dict
        One summary row per case that has a result (in CASES order), see
        :func:`planner.reports.summary.summary_row`.
    planned, skipped : list of str
        Names of the cases planned in this run / found done.
    missing : list of str
        Not done (interrupted, or the run stopped early).
    interrupted : bool
        Whether Ctrl-C stopped the run.
    summary : Path
        The summary.csv written.
    failure : str or None
        Why the run stopped early otherwise (the transport raised, the workers could not
        start), else None.
    """

    rows: list[dict[str, Any]]
    planned: list[str]
    skipped: list[str]
    missing: list[str]
    interrupted: bool
    summary: Path
    failure: str | None = None


class _Failed(Exception):
    """The run cannot go on (no transport, no worker): stop without recording the rest."""


class _Progress:
    """Progress on stderr: a tqdm bar on a terminal, else (or without tqdm) one line per case."""

    def __init__(self, total: int, done: int, mode: bool | None):
        self.total, self.done, self.bar = total, done, None
        self.enabled = mode is not False
        tty = sys.stderr.isatty()
        if self.enabled and (mode is True or tty):
            try:
                from tqdm import tqdm
            except ModuleNotFoundError as exc:
                if exc.name != "tqdm":
                    raise
            else:
                self.bar = tqdm(total=total, initial=done, unit="case", desc="batch", dynamic_ncols=True)

    def update(self, name: str, status: str, counts: Mapping[str, int]) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(counts, refresh=False)
        elif self.enabled:
            tally = ", ".join(f"{v} {k}" for k, v in counts.items())
            print(f"batch: {self.done}/{self.total} {name}: {status} ({tally})", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore Ctrl-C while the results of an interrupted run are kept (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


class _Run:
    """The bookkeeping shared by the local and the remote runner."""

    def __init__(self, cases: Sequence[Case], out_dir: str | os.PathLike, overrides: Mapping[str, Any],
                 retry_errors: bool, progress: bool | None):
        self.cases = cases
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.overrides = overrides
        self.replies: dict[str, dict] = {}
        self.todo: list[Case] = []
        self.skipped: list[str] = []
        self.planned: list[str] = []
        for c in cases:
            r = _read_result(self.out / f"{c.name}.json")
            if r is not None and retry_errors and r.get("status") == "error" and \
                    (r.get("error") or {}).get("code") != "invalid_request":
                r = None
            if r is None:
                self.todo.append(c)
            else:
                self.replies[c.name] = r
                self.skipped.append(c.name)
        self.progress = _Progress(len(cases), len(self.skipped), progress)

    def prep(self, case: Case) -> dict | str:
        """The request as planned, also kept as ``requests/<name>.json`` (for ``check
        --request`` and to reproduce the case)."""
        r = prepare_request(case, **self.overrides)
        req_dir = self.out / REQUESTS_DIR
        req_dir.mkdir(exist_ok=True)
        text = r if isinstance(r, str) else json.dumps(r, separators=(",", ":"))
        tmp = req_dir / f"{case.name}.json.part"
        tmp.write_text(text + "\n", encoding="utf-8")
        os.replace(tmp, req_dir / f"{case.name}.json")
        return r

    def record(self, case: Case, reply: dict) -> None:
        write_reply(reply, self.out / f"{case.name}.json")
        self.replies[case.name] = reply
        self.planned.append(case.name)
        self.progress.update(case.name, str(reply.get("status")),
                             status_counts({"status": r.get("status")} for r in self.replies.values()))

    def execute(self, body: Callable[[], None], cleanup: Callable[[], None] = lambda: None) -> BatchResult:
        """Run ``body`` (which plans and records), catching Ctrl-C and :class:`_Failed`; then,
        with a second Ctrl-C ignored, ``cleanup`` and the summary."""
        interrupted, failure = False, None
        try:
            body()
        except KeyboardInterrupt:
            interrupted = True
        except _Failed as exc:
            failure = str(exc)
        finally:
            with _sigint_ignored():
                cleanup()
                result = self._finish(interrupted, failure)
        return result

    def _finish(self, interrupted: bool, failure: str | None) -> BatchResult:
        self.progress.close()
        rows = [summary_row(c, self.replies[c.name], f"{c.name}.json") for c in self.cases if c.name in self.replies]
        missing = [c.name for c in self.cases if c.name not in self.replies]
        summary = write_summary(rows, self.out / SUMMARY_FILE)
        return BatchResult(rows=rows, planned=self.planned, skipped=self.skipped, missing=missing,
                           interrupted=interrupted, summary=summary, failure=failure)


def _read_result(path: Path) -> dict | None:
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return obj if isinstance(obj, dict) and "status" in obj else None


def _case_id(case: Case) -> str | None:
    rid = (case.request or {}).get("id")
    return rid if isinstance(rid, str) else None


def run_batch(cases: Sequence[Case], out_dir: str | os.PathLike, *, jobs: int | None = None,
              plan: WorkerPlan = plan_with_planner, kill_after: float | None = None,
              model: Mapping[str, Any] | None = None, model_base: Mapping[str, Any] | None = None,
              timeout: float | None = None, grid: Mapping[str, Any] | None = None,
              retry_errors: bool = False, progress: bool | None = None) -> BatchResult:
    """Plan every case not done yet on local worker processes; write ``<name>.json`` per case,
    ``summary.csv`` and ``requests/<name>.json`` (the request exactly as planned).

    Parameters
    ----------
    cases : sequence of Case
    out_dir : path
        Created if needed. A case is done when ``out_dir/<name>.json`` holds a reply (with
        ``retry_errors``: a reply other than an error; refusals as ``invalid_request`` stay done).
    jobs : int, optional
        Worker processes (default: the number of cores; never more than the cases to plan).
    plan : WorkerPlan
        The plan function, ``plan(job) -> Planned``, a module-level function (a spawned worker
        gets it by reference). Default :func:`service.handler.plan_with_planner`.
    kill_after : float, optional
        Hard wall-clock limit per case [s] from when a ready worker takes it: past it the worker
        is killed and replaced and the case recorded as a ``timeout`` error (default: the
        case's budget plus the pool's ``kill_grace``, service/settings.toml).
    model, model_base, timeout, grid
        Command-line overrides, see :func:`planner.analyses.cases.merge_overrides`; ``timeout`` [s] is
        the solve budget (a case without one gets the service's ``pool.default_timeout``).
    progress : bool or None
        Progress on stderr (None: a bar on a terminal, lines otherwise; False: none).

    Returns
    -------
    BatchResult
        Interrupted runs return normally with ``interrupted=True`` (KeyboardInterrupt is
        caught); the summary is written in every case.
    """
    run = _Run(cases, out_dir, dict(model=model, model_base=model_base, timeout=timeout, grid=grid),
               retry_errors, progress)
    outcomes: queue.Queue[tuple[Case, JobResult]] = queue.Queue()
    started: list[WorkerPool] = []

    def body() -> None:
        if not run.todo:
            return
        pool = WorkerPool(min(jobs or os.cpu_count() or 1, len(run.todo)), plan=plan, queue=0)
        try:
            pool.start()
        except PoolError as exc:
            raise _Failed(f"the workers could not start: {exc}") from None
        started.append(pool)
        _run_local(run, pool, outcomes, kill_after)

    def cleanup() -> None:
        for pool in started:
            pool.stop(grace=0.0)
        while not outcomes.empty():  # solves that finished before the stop are kept
            case, o = outcomes.get_nowait()
            if o.plan_time is not None and case.name not in run.replies:
                run.record(case, _reply(o, case))

    return run.execute(body, cleanup)


def _reply(outcome: JobResult, case: Case) -> dict:
    """The reply dict of an outcome's bodies (one body: no ``reply.max_bytes`` in a batch)."""
    try:
        return protocol.decode(finish(outcome)[0][1])
    except (IndexError, ValueError) as exc:
        return error_reply(PlannerError(f"the worker's reply could not be read: {exc}"), _case_id(case))


def _run_local(run: _Run, pool: WorkerPool, outcomes: queue.Queue, kill_after: float | None) -> None:
    pending = list(reversed(run.todo))
    in_flight = 0
    while pending or in_flight:
        while pending and in_flight < pool.size:
            case = pending.pop()
            text = run.prep(case)
            payload = (text if isinstance(text, str) else json.dumps(text)).encode("utf-8")
            try:
                job = dataclasses.replace(prepare(payload), max_bytes=None)
            except PlannerError as exc:  # refused as the service would: no solve
                run.record(case, error_reply(exc, _case_id(case)))
                continue
            except Exception as exc:  # noqa: BLE001 - a case never stops the batch
                log.exception("validating case %s failed", case.name)
                run.record(case, error_reply(exc, _case_id(case)))
                continue
            if not pool.submit(job, lambda o, c=case: outcomes.put((c, o)), from_start=True,
                               kill_after=kill_after):
                raise _Failed("the worker pool refused a case (stopping)")
            in_flight += 1
        if in_flight:
            case, o = outcomes.get()
            in_flight -= 1
            run.record(case, _reply(o, case))


def run_remote_batch(cases: Sequence[Case], out_dir: str | os.PathLike,
                     plan_many: Callable[[list], list], *, chunk: int,
                     model: Mapping[str, Any] | None = None, model_base: Mapping[str, Any] | None = None,
                     timeout: float | None = None, grid: Mapping[str, Any] | None = None,
                     retry_errors: bool = False, progress: bool | None = None) -> BatchResult:
    """Plan every case not done yet with ``plan_many(list of requests) -> list of replies``
    (e.g. :func:`service.client.plan_many` spreading over running services), called on
    chunks of ``chunk`` cases so that results are written as they come. If it raises (no
    service reachable), the run stops there: nothing is recorded for the cases not answered,
    ``failure`` says why, and a rerun sends them again. Files and other parameters as
    :func:`run_batch`.
    """
    if chunk < 1:
        raise ValueError(f"chunk must be at least 1, got {chunk}")
    run = _Run(cases, out_dir, dict(model=model, model_base=model_base, timeout=timeout, grid=grid),
               retry_errors, progress)

    def body() -> None:
        for i in range(0, len(run.todo), chunk):
            part = run.todo[i:i + chunk]
            reqs = [run.prep(c) for c in part]
            try:
                got = list(plan_many(reqs))
            except Exception as exc:  # noqa: BLE001 - any transport failure stops the run
                raise _Failed(f"{type(exc).__name__}: {exc}") from exc
            if len(got) != len(part):
                raise _Failed(f"plan_many returned {len(got)} replies for {len(part)} requests")
            for c, r in zip(part, got):
                if not isinstance(r, dict) or "status" not in r:
                    r = error_reply(PlannerError(f"not a reply: {type(r).__name__}"), _case_id(c))
                run.record(c, r)

    return run.execute(body)


class LocalPlanMany:
    """``plan_many(list of requests) -> list of replies`` on a local :class:`WorkerPool`, kept
    across calls (the workers keep their built solvers); a context manager.

    Each request is validated as the service does (a refused one answered ``invalid_request``
    without a solve); a failing request (error reply, crash, hang past ``kill_after``) gets its
    error reply, never an exception. KeyboardInterrupt propagates (``__exit__`` stops the
    workers).

    Parameters
    ----------
    jobs : int, optional
        Worker processes (default: the number of cores).
    plan : WorkerPlan
        As :func:`run_batch`.
    kill_after : float, optional
        Hard wall-clock limit per request [s], as :func:`run_batch`.
    """

    def __init__(self, jobs: int | None = None, *, plan: WorkerPlan = plan_with_planner,
                 kill_after: float | None = None):
        self.pool = WorkerPool(jobs or os.cpu_count() or 1, plan=plan, queue=0)
        self.kill_after = kill_after

    def __enter__(self) -> "LocalPlanMany":
        self.pool.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        with _sigint_ignored():
            self.pool.stop(grace=0.0)

    def __call__(self, requests: Sequence[Mapping[str, Any] | str], *,
                 on_reply: Callable[[int, dict], None] | None = None) -> list[dict[str, Any]]:
        """The replies of ``requests``, in order; ``on_reply(index, reply)`` is called as each
        arrives (so that a caller keeps what is done even when the call is interrupted)."""
        out: list[dict[str, Any] | None] = [None] * len(requests)

        def settle(i: int, reply: dict[str, Any]) -> None:
            out[i] = reply
            if on_reply is not None:
                on_reply(i, reply)

        outcomes: queue.Queue[tuple[int, JobResult]] = queue.Queue()
        pending = list(range(len(requests)))[::-1]
        in_flight = 0
        while pending or in_flight:
            while pending and in_flight < self.pool.size:
                i = pending.pop()
                r = requests[i]
                rid = r.get("id") if isinstance(r, Mapping) and isinstance(r.get("id"), str) else None
                text = r if isinstance(r, str) else json.dumps(r)
                try:
                    job = dataclasses.replace(prepare(text.encode("utf-8")), max_bytes=None)
                except PlannerError as exc:
                    settle(i, error_reply(exc, rid))
                    continue
                except Exception as exc:  # noqa: BLE001 - a request never stops the run
                    log.exception("validating request %d failed", i)
                    settle(i, error_reply(exc, rid))
                    continue
                if not self.pool.submit(job, lambda o, i=i: outcomes.put((i, o)), from_start=True,
                                        kill_after=self.kill_after):
                    raise PoolError("the worker pool refused a request (stopping)")
                in_flight += 1
            if in_flight:
                i, o = outcomes.get()
                in_flight -= 1
                try:
                    reply = protocol.decode(finish(o)[0][1])
                except (IndexError, ValueError) as exc:
                    reply = error_reply(PlannerError(f"the worker's reply could not be read: {exc}"), None)
                settle(i, reply)
        return [r for r in out if r is not None]
