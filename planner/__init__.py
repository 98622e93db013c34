"""planner: direct-collocation docking trajectories (capture, align, retract) solved by Ipopt.

Layers, kept apart: :mod:`planner.problem` (what to plan: plain data), :mod:`planner.request`
(JSON requests validated into problems), :mod:`planner.transcription` (the collocation NLP of a
problem shape, built once), :mod:`planner.solve` (the planner: guesses, Ipopt, mesh
refinement, verdicts), :mod:`planner.verify` (re-simulation and limit checks),
:mod:`planner.retime` (TOPP-RA), :mod:`planner.contact` (contact conditions) and
:mod:`planner.api` (request in, reply out).

Names are imported on first use (PEP 562): the errors, problems and request validation need
numpy and jsonschema only; CasADi is loaded by the first use of the planner itself (``plan``,
``Planner``, ``check_reply``, ...), so that a serving process validating requests does not pay
for it.
"""
from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "plan_request", "plan", "info", "contact_request", "default_request", "vehicle_payload",
    "PlannerError", "InvalidRequest", "SolverFailed", "Timeout", "Busy", "error_reply",
    "Phase", "Problem", "Transcription", "ARRAY_FIELDS", "Request", "loads", "parse",
    "Plan", "Planner", "check_reply",
]

# name -> the submodule that defines it
_WHERE = {
    "plan_request": "api", "plan": "api", "info": "api",
    "contact_request": "contact", "default_request": "contact", "vehicle_payload": "contact",
    "PlannerError": "errors", "InvalidRequest": "errors", "SolverFailed": "errors", "Timeout": "errors",
    "Busy": "errors", "error_reply": "errors",
    "Phase": "problem", "Problem": "problem", "Transcription": "problem",
    "ARRAY_FIELDS": "request", "Request": "request", "loads": "request", "parse": "request",
    "Plan": "solve", "Planner": "solve",
    "check_reply": "verify",
}


def __getattr__(name: str) -> Any:
    where = _WHERE.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{where}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
