"""The reply of a plan: the service/API.md reply dict built from a typed :class:`~planner.results.Plan`.

:func:`reply_from_plan` is the one builder (solved, infeasible, timeout, solver failure);
:func:`reply_arrays` computes every array of a solved plan (on its own samples or resampled),
:func:`payload_object` the reply's ``payload``.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from models import default

from . import feedback as fb
from . import limits as lim_
from . import verify as ver
from .errors import SolverFailed, Timeout
from .problem import Problem
from .request import ARRAY_FIELDS, GAIN_FIELD, Request
from .results import Plan, Verification
from .solve import Planner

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


def reply_from_plan(req: Request, result: Plan, *, planner: Planner, plan_id: str | None = None,
                    warm_start: bool = False, note: str | None = None) -> dict[str, Any]:
    """The service/API.md reply of a plan (arrays only for solved plans).

    plan_id : the reply's ``plan_id`` (solved plans); warm_start : ``solver.warm_start``;
    note : why a ``continue`` was planned cold (into ``verification.note``).

    The arrays sent are the ones verified: with ``reply.samples`` the resampled arrays (torque
    linear between them, as the reply declares) are re-simulated; when they no longer reproduce
    the plan within the tolerances, the plan's own samples are sent instead and
    ``verification.note`` says so. ``verification.note`` also says when ``reply.fields`` leaves
    out an array a re-check needs (CHECK_FIELDS).
    """
    pl = planner
    pr = req.problem
    p = pr.params
    out: dict[str, Any] = {"id": req.id, "status": None, "reason": result.reason, "error": None,
                           "kind": pr.kind, "objective": result.objective, "model_digest": p.digest()}
    out["solver"] = result.solver.to_dict()
    out["solver"]["warm_start"] = bool(warm_start)
    if result.status == "infeasible":
        out["status"] = "infeasible"
    elif result.status == "timeout":
        out["status"] = "error"
        out["error"] = Timeout(result.reason or "the wall-clock budget ran out").to_dict()
    elif result.status == "solver_failed":
        out["status"] = "error"
        out["error"] = SolverFailed(result.reason or f"solver: {result.solver.status}").to_dict()
    else:
        out["status"] = "solved"
    if out["status"] != "solved":
        out["verification"] = _verification(result.verification, note)
        if out["id"] is None:
            out.pop("id")
        return out
    notes = [note] if note else []
    verification = result.verification
    sampled = None
    if req.samples:
        sampled = result.sample(np.linspace(0.0, float(result.t[-1]), req.samples))
        pl_s, push_s = ver.problem_samples(pr, sampled["phase"])
        check = ver.verify(p, sampled["t"], sampled["x"], sampled["tau"], pl_s, pr.constraints,
                           pl.settings, push=push_s).verification
        if check.passed:
            verification = check
        else:
            notes.append(f"reply.samples = {req.samples}: the torque linear between {req.samples} samples does not "
                         f"reproduce the plan (re-simulated pose error {check.max_pose_error * 1e3:.3f} mm, angle "
                         f"error {np.degrees(check.max_angle_error):.4f} deg, limit violation "
                         f"{check.max_limit_violation:.2e}); the plan's own {len(result.t)} samples are sent, as "
                         f"verified")
            sampled = None
    fields = req.fields if req.fields is not None else ARRAY_FIELDS
    left_out = [k for k in CHECK_FIELDS if k not in fields]
    if left_out:
        notes.append(f"reply.fields leaves out {', '.join(left_out)}: a re-check of this reply (cli.py check) "
                     f"needs {', '.join(CHECK_FIELDS)}")
    out["verification"] = _verification(verification, "; ".join(notes) or None)
    # What a re-check needs besides the arrays: the payload, the overrides and the limits on.
    out["payload"] = payload_object(pr.payload)
    base = default().to_dict()
    out["model_overrides"] = {k: v for k, v in p.to_dict().items() if v != base[k]}
    out["constraints"] = sorted(pr.constraints)
    arrays = reply_arrays(pr, result, pl, sampled)
    out["horizon"] = float(result.t[-1])
    out["phases"] = _phases(pr, result)
    rel = ver.release(pr, result.t, result.x, result.phase)
    if rel is not None:
        out["release"] = rel
    out["limits"] = lim_.reply_limits(p)
    out["peaks"] = lim_.peaks_from_arrays(arrays)
    for k in ARRAY_FIELDS:
        if k in fields:
            out[k] = arrays[k].tolist()
    if GAIN_FIELD in fields:
        out[GAIN_FIELD] = _gains(req, result, pl, sampled).tolist()
    if plan_id is not None:
        out["plan_id"] = plan_id
    if out["id"] is None:
        out.pop("id")
    return out


def _gains(req: Request, result: Plan, planner: Planner, sampled: dict[str, np.ndarray] | None) -> np.ndarray:
    """The feedback gains (N, 6, 12) at the reply's samples (:func:`planner.feedback.gains`)."""
    src = sampled if sampled is not None else {"t": result.t, "x": result.x, "a": result.a, "tau": result.tau,
                                               "phase": result.phase}
    w = fb.Weights.from_settings(planner.settings, req.feedback_q, req.feedback_r)
    pr = req.problem
    payload = ver.problem_samples(pr, src["phase"])[0]  # per sample: a separation drops it at release
    f = planner.settings["feedback"]
    return fb.gains(pr.params, payload, src["t"], src["x"], src["a"], src["tau"], w, f["substep"],
                    max_pole=f["pole_per_cycle"] * f["control_rate"])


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


def reply_arrays(pr: Problem, result: Plan, planner: Planner, sampled: dict[str, np.ndarray] | None = None
                 ) -> dict[str, np.ndarray]:
    """Every reply array of a solved plan, on its own samples or on ``sampled`` (:meth:`Plan.sample`)."""
    p = pr.params
    if sampled is not None:
        t, x, a, tau, phase = (sampled[k] for k in ("t", "x", "a", "tau", "phase"))
    else:
        t, x, a, tau, phase = result.t, result.x, result.a, result.tau, result.phase
    model = planner.model(p)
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
