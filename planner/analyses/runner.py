"""Many plans: the one runner protocol, and a resumable batch of cases on any runner.

:class:`PlanMany` is how the studies plan (``batch``, :mod:`~planner.analyses.boundary`,
:mod:`~planner.analyses.montecarlo`): requests in, replies out as they come, and a way to stop.
It is implemented twice, in :mod:`service.batch`: ``LocalPlanMany`` (the service's worker pool
on this machine) and ``ZenohPlanMany`` (every live planner instance over Zenoh). The analyses
depend on this protocol only, never on the service.

:func:`run_batch` plans every case of a CASES file (:func:`planner.analyses.cases.load_cases`)
whose result ``DIR/<name>.json`` does not exist yet through a ``PlanMany``, writing each reply
atomically as it arrives, ``DIR/requests/<name>.json`` (each request as planned) and
``DIR/summary.csv``; it returns a :class:`BatchResult`. A failing case (an error reply, a
crashed or hung worker) is recorded as its error reply and never stops the batch; a runner
that cannot go on (no worker starts, no service answers) stops it, recording nothing for the
cases not answered, and a rerun sends them again. KeyboardInterrupt (Ctrl-C) stops the runner,
keeps every finished result (a second Ctrl-C during that cleanup is ignored) and reports
``interrupted``; rerunning resumes.

Progress goes to stderr: a tqdm bar on a terminal (plain lines when tqdm is not installed),
one line per case otherwise (a log, a CI job).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any, Iterator, Mapping, Protocol, Sequence

from ..errors import PlannerError, error_reply
from ..reports.replyfiles import write_reply
from ..reports.summary import status_counts, summary_row, write_summary
from .cases import Case, prepare_request

__all__ = ["PlanMany", "RequestData", "RunnerFailed", "BatchResult", "run_batch", "sigint_ignored", "SUMMARY_FILE",
           "REQUESTS_DIR"]

SUMMARY_FILE = "summary.csv"
REQUESTS_DIR = "requests"  # DIR/requests/<case>.json: each request as planned

RequestData = Mapping[str, Any] | str
"""A service/API.md request: an object, or raw JSON text (which the planner's parser judges)."""


class PlanMany(Protocol):
    """Plans many requests: requests in, replies out as they come, and a way to stop.

    A call takes a sequence of requests and returns an iterator of ``(index, reply)`` pairs,
    one per request, in the order the replies arrive. A request that cannot be planned (refused,
    failed, timed out, its worker crashed) gets its service/API.md error reply; the iterator
    raises only when the runner itself cannot go on (:class:`RunnerFailed`: no worker starts, no
    service answers), the requests not yet yielded then having no reply. Leaving the iterator
    before its end (``break``, an exception) stops the runner as :meth:`stop` does.
    """

    def __call__(self, requests: Sequence[RequestData]) -> Iterator[tuple[int, dict[str, Any]]]:
        """Plan ``requests``; ``(index, reply)`` as each reply arrives."""

    def stop(self) -> list[tuple[int, dict[str, Any]]]:
        """Stop at once (Ctrl-C): drop what is in flight and return ``(index, reply)`` of the
        plans finished but not yet yielded, so that the caller keeps them. A later call plans
        again."""


class RunnerFailed(RuntimeError):
    """A :class:`PlanMany` cannot go on: its workers do not start, no service is reachable. The
    message says what failed and what to try."""


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """Ignore Ctrl-C while a stopped run keeps its results (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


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
        Why the runner stopped the run early (its workers did not start, no service answered),
        else None.
    """

    rows: list[dict[str, Any]]
    planned: list[str]
    skipped: list[str]
    missing: list[str]
    interrupted: bool
    summary: Path
    failure: str | None = None

    @property
    def tally(self) -> str:
        """``(<n> planned now, <n> already done[, <n> not done])``."""
        return (f"({len(self.planned)} planned now, {len(self.skipped)} already done"
                + (f", {len(self.missing)} not done" if self.missing else "") + ")")


class _Progress:
    """Progress on stderr: a tqdm bar on a terminal, else (or without tqdm) one line per case."""

    def __init__(self, total: int, done: int, mode: bool | None):
        self.total, self.done, self.bar = total, done, None
        self.enabled = mode is not False
        if self.enabled and (mode is True or sys.stderr.isatty()):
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


def _read_result(path: Path) -> dict | None:
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return obj if isinstance(obj, dict) and "status" in obj else None


def _case_id(case: Case) -> str | None:
    rid = (case.request or {}).get("id")
    return rid if isinstance(rid, str) else None


class _Run:
    """A results folder: the cases done, the ones to plan, what each becomes."""

    def __init__(self, cases: Sequence[Case], out_dir: str | os.PathLike, retry_errors: bool, progress: bool | None):
        self.cases = cases
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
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

    def keep_request(self, case: Case, request: dict | str) -> None:
        """``requests/<name>.json``: the request as planned (for ``check --request``, and to
        reproduce the case)."""
        folder = self.out / REQUESTS_DIR
        folder.mkdir(exist_ok=True)
        text = request if isinstance(request, str) else json.dumps(request, separators=(",", ":"))
        tmp = folder / f"{case.name}.json.part"
        tmp.write_text(text + "\n", encoding="utf-8")
        os.replace(tmp, folder / f"{case.name}.json")

    def record(self, case: Case, reply: Any) -> None:
        if not isinstance(reply, dict) or "status" not in reply:
            reply = error_reply(PlannerError(f"not a reply: {type(reply).__name__}"), _case_id(case))
        write_reply(reply, self.out / f"{case.name}.json")
        self.replies[case.name] = reply
        self.planned.append(case.name)
        self.progress.update(case.name, str(reply.get("status")),
                             status_counts({"status": r.get("status")} for r in self.replies.values()))

    def finish(self, interrupted: bool, failure: str | None) -> BatchResult:
        self.progress.close()
        rows = [summary_row(c, self.replies[c.name], f"{c.name}.json") for c in self.cases if c.name in self.replies]
        missing = [c.name for c in self.cases if c.name not in self.replies]
        summary = write_summary(rows, self.out / SUMMARY_FILE)
        return BatchResult(rows=rows, planned=self.planned, skipped=self.skipped, missing=missing,
                           interrupted=interrupted, summary=summary, failure=failure)


def _failure(exc: BaseException) -> str:
    return str(exc) if isinstance(exc, RunnerFailed) else f"{type(exc).__name__}: {exc}"


def run_batch(cases: Sequence[Case], out_dir: str | os.PathLike, plan_many: PlanMany, *,
              model: Mapping[str, Any] | None = None, model_base: Mapping[str, Any] | None = None,
              timeout: float | None = None, grid: Mapping[str, Any] | None = None,
              retry_errors: bool = False, progress: bool | None = None) -> BatchResult:
    """Plan every case not done yet through ``plan_many``; write ``<name>.json`` per case as its
    reply arrives, ``requests/<name>.json`` (the request exactly as planned) and ``summary.csv``.

    Parameters
    ----------
    cases : sequence of Case
    out_dir : path
        Created if needed. A case is done when ``out_dir/<name>.json`` holds a reply (with
        ``retry_errors``: a reply other than an error; refusals as ``invalid_request`` stay done).
    plan_many : PlanMany
        The runner (``service.batch.LocalPlanMany``, ``ZenohPlanMany``); not called when every
        case is done.
    model, model_base, timeout, grid
        Command-line overrides, see :func:`planner.analyses.cases.merge_overrides`; ``timeout``
        [s] is the solve budget (a case without one gets the runner's default).
    retry_errors : bool
        Plan again the cases whose result is an error other than ``invalid_request``.
    progress : bool or None
        Progress on stderr (None: a bar on a terminal, lines otherwise; False: none).

    Returns
    -------
    BatchResult
        Interrupted runs return normally with ``interrupted=True`` (KeyboardInterrupt is
        caught), runs the runner stopped with ``failure``; the summary is written in every case.

    Raises
    ------
    OSError
        A result cannot be written (disk full, folder removed); what is written is kept.
    """
    run = _Run(cases, out_dir, retry_errors, progress)
    overrides = dict(model=model, model_base=model_base, timeout=timeout, grid=grid)
    interrupted, failure, finished = False, None, not run.todo
    replies: Iterator[tuple[int, dict[str, Any]]] = iter(())
    try:
        if run.todo:
            requests = [prepare_request(c, **overrides) for c in run.todo]
            for c, r in zip(run.todo, requests):
                run.keep_request(c, r)
            replies = iter(plan_many(requests))
            while True:
                try:
                    i, reply = next(replies)
                except StopIteration:
                    break
                except Exception as exc:  # noqa: BLE001 - the runner cannot go on (no worker, no service)
                    failure = _failure(exc)
                    break
                run.record(run.todo[i], reply)
            finished = failure is None
    except KeyboardInterrupt:
        interrupted = True
    finally:
        with sigint_ignored():
            if not finished:
                for i, reply in plan_many.stop():  # plans finished before the stop are kept
                    if run.todo[i].name not in run.replies:
                        run.record(run.todo[i], reply)
            close = getattr(replies, "close", None)
            if close is not None:
                close()
            result = run.finish(interrupted, failure)
    return result
