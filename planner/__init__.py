"""planner: direct-collocation docking trajectories (capture, align, retract) solved by Ipopt.

Layers, kept apart:

* what to plan: :mod:`planner.problem` (plain data), :mod:`planner.json_input` and
  :mod:`planner.request` (JSON checked, then validated into problems), :mod:`planner.config`
  (the settings, loaded once and passed in);
* how: :mod:`planner.limits` (every limit one object), :mod:`planner.layout` (the NLP's
  variables and rows, stage by stage), :mod:`planner.collocation` (the collocation NLP of a
  problem shape, built once), :mod:`planner.backends` (the NLP solver behind four outcomes),
  :mod:`planner.solve` (guesses, mesh refinement, verdicts), :mod:`planner.library` (plans
  precomputed over the envelope whose nearest starts a first plan), :mod:`planner.jit` (the cache
  of compiled code every caller uses when it is there);
* the result: :mod:`planner.results` (typed plans), :mod:`planner.verify` (re-simulation and
  limit checks), :mod:`planner.feedback` (gains for the closed loop), :mod:`planner.retime`
  (TOPP-RA);
* at the edge: :mod:`planner.api` (request in, reply out: a dict, or a typed :class:`~planner.api.Reply`
  with numpy arrays), :mod:`planner.contact` (contact
  conditions), :mod:`planner.analyses.cases`, :mod:`planner.reports.replyfiles`, :mod:`planner.reports.summary`,
  :mod:`planner.analyses.envelope` and :mod:`planner.reports.plot` (files, text and figures for the CLI).

Names are imported on first use (PEP 562): the errors, problems and request validation need
numpy and jsonschema only; CasADi is loaded by the first use of the planner itself (``solve_request``,
``Planner``, ``check_reply``, ...), so that a serving process validating requests does not pay
for it.
"""
from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "plan_request", "plan_reply", "Reply", "solve_request", "planner_info", "contact_request", "default_request",
    "vehicle_payload",
    "PlannerError", "InvalidRequest", "SolverFailed", "Timeout", "Busy", "error_reply",
    "Phase", "Problem", "Transcription", "ARRAY_FIELDS", "Request", "loads", "parse",
    "Plan", "Planner", "check_reply",
]

# name -> the submodule that defines it
_WHERE = {
    "plan_request": "api", "plan_reply": "api", "Reply": "api", "solve_request": "api", "planner_info": "api",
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
