"""The exit codes of the command line, in one table: what scripts can rely on.

:data:`EXIT_CODES` is the table (code, name, meaning); :func:`exit_code` maps a plan reply to
its code and :func:`run_exit_code` a batch or study run; :func:`exit_codes_help` is the table as
the help texts print it; :func:`hard_stop` ends a process that outlives its budget. The command
line, its tests and the README take the codes from here.
"""
from __future__ import annotations

import contextlib
import os
import textwrap
import threading
from typing import Any, Callable, Iterator, Mapping, NamedTuple

__all__ = ["ExitCode", "EXIT_CODES", "EXIT_OK", "EXIT_INVALID", "EXIT_INFEASIBLE", "EXIT_ERROR", "EXIT_INTERRUPTED",
           "exit_code", "run_exit_code", "exit_codes_help", "hard_stop"]


class ExitCode(NamedTuple):
    """One exit code: its number, the constant's name, and what it means."""

    code: int
    name: str
    meaning: str


EXIT_CODES: tuple[ExitCode, ...] = (
    ExitCode(0, "EXIT_OK", "solved (plan, query); done (batch: every case has a result, whatever its status; "
                           "envelope, boundary, montecarlo, model, bench); the plan passed (check); the flight "
                           "ended within its targets (fly)"),
    ExitCode(2, "EXIT_INVALID", "invalid input: bad options or vectors, an unreadable file, an output that cannot "
                                "be written, a request refused as invalid_request, a refused parameter override, "
                                "forward kinematics out of reach, an address in use (serve), an optional part not "
                                "installed (dockplan[plot])"),
    ExitCode(3, "EXIT_INFEASIBLE", "infeasible: no plan within the limits (plan, query); check: the plan did not "
                                   "pass; fly: the flight missed a target"),
    ExitCode(4, "EXIT_ERROR", "error: solver_failed, timeout, busy, internal, no service reachable, a benchmark "
                              "section not available"),
    ExitCode(130, "EXIT_INTERRUPTED", "interrupted (Ctrl-C); a batch or study keeps what is done and resumes on "
                                      "rerun"),
)

EXIT_OK, EXIT_INVALID, EXIT_INFEASIBLE, EXIT_ERROR, EXIT_INTERRUPTED = (c.code for c in EXIT_CODES)

_HELP_WIDTH = 96  # characters of a help line: the width of the command line's help texts


def exit_code(reply: Mapping[str, Any]) -> int:
    """The exit code of a plan reply: 0 solved, 3 infeasible, 2 refused as ``invalid_request``,
    4 any other error (or a status that is none of these)."""
    status = reply.get("status")
    if status == "solved":
        return EXIT_OK
    if status == "infeasible":
        return EXIT_INFEASIBLE
    err = reply.get("error") if isinstance(reply.get("error"), Mapping) else {}
    return EXIT_INVALID if err.get("code") == "invalid_request" else EXIT_ERROR


def run_exit_code(interrupted: bool, failure: str | None) -> int:
    """The exit code of a batch or study run: 130 interrupted, 4 stopped by its runner (``failure``), else 0
    (every case has a result, whatever its status)."""
    return EXIT_INTERRUPTED if interrupted else EXIT_ERROR if failure else EXIT_OK


def exit_codes_help() -> str:
    """The table as the help texts end: ``exit codes:`` then one wrapped entry per code."""
    lines = ["exit codes:"]
    for c in EXIT_CODES:
        head = f"  {c.code:<4} "
        lines += textwrap.wrap(c.meaning, _HELP_WIDTH, initial_indent=head, subsequent_indent=" " * len(head))
    return "\n".join(lines)


@contextlib.contextmanager
def hard_stop(after: float, report: Callable[[], int]) -> Iterator[None]:
    """Bound what runs inside by ``after`` seconds, as the service's pool bounds a worker: past it
    ``report()`` runs (on a timer thread; it says what happened and returns the exit code) and the
    process ends with that code, whatever the main thread is doing (a native call that never
    looks at a deadline included). Leaving the block in time disarms it."""
    def stop() -> None:
        code = EXIT_ERROR
        with contextlib.suppress(Exception):
            code = report()
        os._exit(code)

    timer = threading.Timer(after, stop)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
