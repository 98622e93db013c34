"""The planner's exceptions and the one constructor of an error reply (:func:`error_reply`).

Tree::

    PlannerError                      code "internal"
    +-- InvalidRequest (ValueError)   code "invalid_request"; .field the dotted request path
    +-- SolverFailed                  code "solver_failed"
    +-- Timeout (TimeoutError)        code "timeout"
    +-- Busy                          code "busy" (raised by the service, never by the planner)

An infeasible problem is not an exception: it is a reply with status "infeasible".

Every error reply built from an exception, wherever it is built (the planner's Python API, the
service's handler, its worker pool and serving process, the Python client), comes from
:func:`error_reply`: one shape, the fields every reply carries (service/API.md, "Reply").
"""
from __future__ import annotations

from typing import Any

__all__ = ["PlannerError", "InvalidRequest", "SolverFailed", "Timeout", "Busy", "error_reply", "ERROR_CODES"]

ERROR_CODES = ("invalid_request", "timeout", "busy", "solver_failed", "internal")


class PlannerError(Exception):
    """Base of the planner's errors; ``code`` is the service/API.md error code."""

    code = "internal"

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.message = message
        self.field = field

    def to_dict(self) -> dict[str, Any]:
        """The service/API.md error object {code, message, field}."""
        return {"code": self.code, "message": self.message, "field": self.field}


class InvalidRequest(PlannerError, ValueError):
    """The request is malformed or asks for something impossible; ``field`` names it."""

    code = "invalid_request"


class SolverFailed(PlannerError):
    """Ipopt (or the verification loop) failed without proving infeasibility."""

    code = "solver_failed"


class Timeout(PlannerError, TimeoutError):
    """The request's wall-clock budget ran out."""

    code = "timeout"


class Busy(PlannerError):
    """The service's queue is full."""

    code = "busy"


def error_reply(exc: BaseException, request_id: str | None = None) -> dict[str, Any]:
    """The reply of status "error" for ``exc`` (an exception that is no :class:`PlannerError` is
    "internal", its type and text the message).

    ``{"status": "error", "error": {code, message, field}, "id"}`` (``id`` when known) with the
    fields every reply carries at their "nothing was solved" values: ``reason`` and
    ``objective`` null, ``verification`` {max_state_error, max_limit_violation: null},
    ``solver`` {status: null, iterations: 0, solve_time: 0}.
    """
    if isinstance(exc, PlannerError):
        err = exc.to_dict()
    else:
        err = {"code": "internal", "message": f"{type(exc).__name__}: {exc}", "field": None}
    out: dict[str, Any] = {"status": "error", "reason": None, "error": err, "objective": None,
                           "verification": {"max_state_error": None, "max_limit_violation": None},
                           "solver": {"status": None, "iterations": 0, "solve_time": 0.0}}
    if request_id is not None:
        out["id"] = request_id
    return out
