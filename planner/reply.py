"""The reply of a plan: the service/API.md reply dict formatted from a typed :class:`~planner.results.Plan`.

:func:`reply_from_plan` is the one builder (solved, infeasible, timeout, solver failure). It only
formats: the plan comes as it will be sent (:meth:`planner.solve.Planner.resampled` has resampled
and verified it for ``reply.samples``), and what the arrays and gains need is passed in (the
model's functions, the settings' ``[feedback]``). :func:`reply_arrays` computes every array of a
solved plan on its samples, :func:`payload_object` the reply's ``payload``. The ``plan_id`` is
not the reply's to give: whoever files the plan adds it (:mod:`planner.store`).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from models import Model, default

from . import feedback as fb
from . import limits as lim_
from . import verify as ver
from .config import Settings
from .errors import SolverFailed, Timeout
from .problem import Problem
from .request import ARRAY_FIELDS, GAIN_FIELD, Request
from .results import Plan, Verification

__all__ = ["CHECK_FIELDS", "reply_from_plan", "reply_arrays", "payload_object"]

# The arrays a re-check of a reply (planner.verify.check_reply, cli.py check) needs.
CHECK_FIELDS = ("t", "tau", "pose", "velocity")


def _verification(v: Verification | None, note: str | None = None) -> dict[str, Any]:
    if v is None:
        out: dict[str, Any] = {"max_state_error": None, "max_limit_violation": None}
        if note:
            out["note"] = note
        return out
    return (dataclasses.replace(v, note=note) if note else v).to_dict()


def reply_from_plan(req: Request, plan: Plan, *, model: Model, settings: Settings, sent: Plan | None = None,
                    warm_start: bool = False, note: str | None = None, deadline: float = math.inf) -> dict[str, Any]:
    """The service/API.md reply of a plan (arrays only for solved plans), without ``plan_id``.

    plan : the plan as solved (its status, figures, phases and a separation's release);
    model : the :class:`~models.Model` of the request's parameters (the reply arrays);
    settings : the planner settings (``[feedback]``: the gains of ``reply.fields``);
    sent : the plan as sent (:meth:`planner.solve.Planner.resampled`; default ``plan``): the
    arrays, gains, peaks and ``verification`` are its own; warm_start : ``solver.warm_start``;
    note : why a ``continue`` was planned cold (into ``verification.note``, before the sent
    plan's own note and the one saying that ``reply.fields`` leaves out an array a re-check
    needs, CHECK_FIELDS); deadline : time.monotonic() past which the gains' design stops with
    :class:`~planner.errors.Timeout`.
    """
    pr = req.problem
    p = pr.params
    out: dict[str, Any] = {"id": req.id, "status": None, "reason": plan.reason, "error": None,
                           "kind": pr.kind, "objective": plan.objective, "model_digest": p.digest()}
    out["solver"] = plan.solver.to_dict()
    out["solver"]["warm_start"] = bool(warm_start)
    if plan.status == "infeasible":
        out["status"] = "infeasible"
    elif plan.status == "timeout":
        out["status"] = "error"
        out["error"] = Timeout(plan.reason or "the wall-clock budget ran out").to_dict()
    elif plan.status == "solver_failed":
        out["status"] = "error"
        out["error"] = SolverFailed(plan.reason or f"solver: {plan.solver.status}").to_dict()
    else:
        out["status"] = "solved"
    if out["status"] != "solved":
        out["verification"] = _verification(plan.verification, note)
        if out["id"] is None:
            out.pop("id")
        return out
    sent = plan if sent is None else sent
    notes = [n for n in (note, sent.verification.note) if n]
    fields = req.fields if req.fields is not None else ARRAY_FIELDS
    left_out = [k for k in CHECK_FIELDS if k not in fields]
    if left_out:
        notes.append(f"reply.fields leaves out {', '.join(left_out)}: a re-check of this reply (cli.py check) "
                     f"needs {', '.join(CHECK_FIELDS)}")
    out["verification"] = _verification(sent.verification, "; ".join(notes) or None)
    # What a re-check needs besides the arrays: the payload, the overrides and the limits on.
    out["payload"] = payload_object(pr.payload)
    base = default().to_dict()
    out["model_overrides"] = {k: v for k, v in p.to_dict().items() if v != base[k]}
    out["constraints"] = sorted(pr.constraints)
    arrays = reply_arrays(pr, sent, model)
    out["horizon"] = float(plan.t[-1])
    out["phases"] = _phases(pr, plan)
    rel = ver.release(pr, plan.t, plan.x, plan.phase)
    if rel is not None:
        out["release"] = rel
    out["limits"] = lim_.reply_limits(p)
    out["peaks"] = lim_.peaks_from_arrays(arrays)
    for k in ARRAY_FIELDS:
        if k in fields:
            out[k] = arrays[k].tolist()
    if GAIN_FIELD in fields:
        out[GAIN_FIELD] = _gains(req, sent, settings, deadline).tolist()
    if out["id"] is None:
        out.pop("id")
    return out


def _gains(req: Request, plan: Plan, settings: Settings, deadline: float = math.inf) -> np.ndarray:
    """The feedback gains (N, 6, 12) at the plan's samples (:func:`planner.feedback.gains`)."""
    w = fb.Weights.from_settings(settings, req.feedback_q, req.feedback_r)
    pr = req.problem
    payload = ver.problem_samples(pr, plan.phase)[0]  # per sample: a separation drops it at release
    f = settings["feedback"]
    return fb.gains(pr.params, payload, plan.t, plan.x, plan.a, plan.tau, w, f["substep"],
                    max_pole=f["pole_per_cycle"] * f["control_rate"], deadline=deadline)


def payload_object(v) -> dict[str, Any]:
    """The service/API.md payload object {mass, inertia (3x3), com} of a payload 10-vector."""
    v = [float(x) for x in v]
    I = [[v[4], v[7], v[8]], [v[7], v[5], v[9]], [v[8], v[9], v[6]]]
    return {"mass": v[0], "inertia": I, "com": v[1:4]}


def _phases(pr: Problem, result: Plan) -> list[dict[str, Any]]:
    out, t0 = [], 0.0
    for k, ph in enumerate(pr.phases):
        t1 = t0 + float(result.horizons[k])
        out.append({"kind": ph.kind, "t_start": t0, "t_end": t1})
        t0 = t1
    return out


def reply_arrays(pr: Problem, plan: Plan, model: Model) -> dict[str, np.ndarray]:
    """Every reply array of a solved plan of ``pr`` on its samples (N), with ``model``'s functions
    (the model of ``pr.params``): t (N,) [s], pose, velocity, tau, alpha, alpha_dot, leg_length
    (N, 6), interface_load (N, 4), phase (N,)."""
    t, x, a, tau, phase = plan.t, plan.x, plan.a, plan.tau, plan.phase
    F = model.functions
    n = len(t)
    q, w = x[:, 0:6].T, x[:, 6:12].T
    ik = F["inverse_kinematics"].map(n)(q)
    payload = ver.problem_samples(pr, phase)[0]  # per sample: a separation drops it at release
    return {
        "t": t, "pose": x[:, 0:6], "velocity": x[:, 6:12], "tau": tau, "phase": phase.astype(int),
        "alpha": np.array(ik[0]).T, "leg_length": np.array(ik[1]).T,
        "alpha_dot": np.array(F["input_rates"].map(n)(q, w)).T,
        "interface_load": ver.interface_from_accel(model, x, a, payload),
    }
