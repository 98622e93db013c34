"""The reply of a plan: the service/API.md reply dict formatted from a typed :class:`~planner.results.Plan`.

:func:`reply_from_plan` is the one builder (solved, infeasible, timeout, solver failure). It only
formats: the plan comes as it will be sent (:meth:`planner.solve.Planner.resampled` has resampled
and verified it for ``reply.samples``), and what the arrays and gains need is passed in (the
model's functions, the settings' ``[feedback]``). :func:`reply_arrays` computes every array of a
solved plan on its samples, :func:`payload_object` the reply's ``payload``. The ``plan_id`` is
not the reply's to give: whoever files the plan adds it (:mod:`planner.store`).

An optional part of a request that changes what a solved reply carries is an :class:`Addition`
(:data:`REPLY_ADDITIONS`): a floating base (``base``) adds B's arrays and overrides the interface loads
with the payload's absolute ones, echoes ``base`` (what a re-check needs) and adds ``stack``; its
gains are designed on the two-body linearization. Failed drives (``faults``) echo the request's
list, normalized (sorted by leg, a weak drive's ``torque_scale``): what a re-check needs to
re-simulate with the faults; their arrays are the plan's own (``tau`` is already what each drive
gives) and their gains come from ``faults`` itself. A reply without any addition is what it was
before additions existed, byte for byte.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Mapping

import numpy as np

from models import Base, Model, default

from . import feedback as fb
from . import limits as lim_
from . import verify as ver
from .config import Settings
from .errors import SolverFailed, Timeout
from .problem import Problem
from .request import GAIN_FIELD, REPLY_FIELDS, Request, sent_fields
from .results import Plan, Verification

__all__ = ["CHECK_FIELDS", "Addition", "REPLY_ADDITIONS", "reply_from_plan", "reply_arrays", "payload_object",
           "base_object", "stack_object"]

# The arrays a re-check of a reply (planner.verify.check_reply, cli.py check) needs.
CHECK_FIELDS = ("t", "tau", "pose", "velocity")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Addition:
    """What an optional part of a request adds to its solved reply.

    name : the request field (and the reply field that echoes it); present(problem) : whether the
    problem has it; check_fields : arrays a re-check needs besides :data:`CHECK_FIELDS`; echo(problem)
    : the echoed object (plain data, a valid request field: what a re-check needs); objects(problem,
    plan) : its other non-array fields; arrays(problem, plan, model, arrays) : the arrays it adds or
    overrides (N, ...), given the others; gain_args(problem, plan) : keyword arguments of
    :func:`planner.feedback.gains` for its dynamics.
    """

    name: str
    present: Callable[[Problem], bool]
    check_fields: tuple[str, ...]
    echo: Callable[[Problem], Any]
    objects: Callable[[Problem, Plan], dict[str, Any]]
    arrays: Callable[[Problem, Plan, Model, Mapping[str, np.ndarray]], dict[str, np.ndarray]]
    gain_args: Callable[[Problem, Plan], dict[str, Any]]


def base_object(b: Base) -> dict[str, Any]:
    """The reply's ``base``: the request's floating base as planned {mass [kg], inertia (3x3, B
    axes) [kg m^2], com [m, in B], velocity (6,) [m/s, rad/s, B axes at t = 0], and rate_max
    [rad/s], angle_max [rad] when limited}: a valid request ``base``."""
    out: dict[str, Any] = {"mass": b.mass, "inertia": [list(row) for row in b.inertia], "com": list(b.com),
                           "velocity": list(b.velocity)}
    out.update({k: getattr(b, k) for k in ("rate_max", "angle_max") if getattr(b, k) is not None})
    return out


def stack_object(pr: Problem, plan: Plan) -> dict[str, Any]:
    """The reply's ``stack`` of a floating plan: its :class:`~planner.results.Stack` (momenta in I at
    the end and per phase, B's peak rate and attitude change) and how the stack drifts after the
    plan: ``drift_velocity`` (3,) [m/s, in I], the velocity of the centre of mass of what stays
    (P / M), and ``end_rate`` (3,) [rad/s, in I], B's angular velocity at the end (at relative rest,
    the rate the locked stack turns at: a torque-free rigid body from there). ``phase_momentum``
    only when a release changes the momenta (else every phase's is the end's, and the reply stays
    shorter for a client's small buffer)."""
    st = plan.stack
    carried = pr.phases[-1].payload  # a separation's stop carries no payload
    mass = pr.base.mass + pr.params.m_r + (float(pr.payload[0]) if carried else 0.0)
    out = st.to_dict()
    if all(tuple(m) == st.phase_momentum[-1] for m in st.phase_momentum):
        out.pop("phase_momentum")
    out["drift_velocity"] = [float(v) / mass for v in st.linear_momentum]
    out["end_rate"] = [float(v) for v in plan.base_velocity[-1, 3:6]]
    return out


def _base_arrays(pr: Problem, plan: Plan, model: Model, arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """B's pose and twist in I (N, 6), and the interface loads from the payload's absolute motion (N, 4)."""
    payload = ver.problem_samples(pr, plan.phase)[0]
    loads = ver.two_body_interface(pr.params, pr.base, plan.x, plan.a, plan.tau, plan.base_pose[:, 3:6],
                                   plan.base_momentum(), payload)
    return {"base_pose": plan.base_pose, "base_velocity": plan.base_velocity, "interface_load": loads}


REPLY_ADDITIONS: tuple[Addition, ...] = (
    Addition(name="base", present=lambda pr: pr.base is not None, check_fields=("base_pose",),
             echo=lambda pr: base_object(pr.base), objects=lambda pr, plan: {"stack": stack_object(pr, plan)},
             arrays=_base_arrays,
             gain_args=lambda pr, plan: {"base": pr.base.vector(), "attitude": plan.base_pose[:, 3:6],
                                         "momentum": plan.base_momentum()}),
    Addition(name="faults", present=lambda pr: bool(pr.faults), check_fields=(),
             echo=lambda pr: pr.faults.to_list(), objects=lambda pr, plan: {},
             arrays=lambda pr, plan, model, arrays: {}, gain_args=lambda pr, plan: {}),
)
"""The optional parts of a request that change its solved reply, in the order their fields come."""


def _additions(pr: Problem) -> tuple[Addition, ...]:
    return tuple(a for a in REPLY_ADDITIONS if a.present(pr))


# Significant digits of the reply's diagnostic floats (the verification's errors and its worst
# values and times, the solver's times, the peaks): a figure held against a tolerance means two or three;
# six keep every reader's comparison with a re-check to 1e-5 relative, and part 0 of a reply of
# a floating base with a failed drive (about 100 such floats, and the first plan's solver note)
# within zenoh-pico's 4096 bytes (at seven it measured 4117). The plan's arrays,
# the limits and the tolerances (parameter values) are never rounded.
_DIAGNOSTIC_DIGITS = 6
_EXACT = frozenset(("limit", "tolerances"))


def _compact(value: Any) -> Any:
    """``value`` with its floats rounded to :data:`_DIAGNOSTIC_DIGITS` significant digits (not
    under the keys of :data:`_EXACT`)."""
    if isinstance(value, float):
        return float(f"{value:.{_DIAGNOSTIC_DIGITS}g}") if math.isfinite(value) else value
    if isinstance(value, dict):
        return {k: (v if k in _EXACT else _compact(v)) for k, v in value.items()}
    if isinstance(value, list):
        return [_compact(v) for v in value]
    return value


def _verification(v: Verification | None, note: str | None = None) -> dict[str, Any]:
    if v is None:
        out: dict[str, Any] = {"max_state_error": None, "max_limit_violation": None}
        if note:
            out["note"] = note
        return out
    return _compact((dataclasses.replace(v, note=note) if note else v).to_dict())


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
    out["solver"] = _compact(plan.solver.to_dict())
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
    fields = sent_fields(req)
    added = _additions(pr)
    needed = CHECK_FIELDS + tuple(k for a in added for k in a.check_fields)
    left_out = [k for k in needed if k not in fields]
    if left_out:
        notes.append(f"reply.fields leaves out {', '.join(left_out)}: a re-check of this reply (cli.py check) "
                     f"needs {', '.join(needed)}")
    out["verification"] = _verification(sent.verification, "; ".join(notes) or None)
    # What a re-check needs besides the arrays: the payload, the overrides, the limits on, the additions.
    out["payload"] = payload_object(pr.payload)
    base = default().to_dict()
    out["model_overrides"] = {k: v for k, v in p.to_dict().items() if v != base[k]}
    out["constraints"] = sorted(pr.constraints)
    for a in added:
        out[a.name] = a.echo(pr)
    arrays = reply_arrays(pr, sent, model)
    out["horizon"] = float(plan.t[-1])
    out["phases"] = _phases(pr, plan)
    rel = ver.release(pr, plan.t, plan.x, plan.phase)
    if rel is not None:
        out["release"] = rel
    out["limits"] = lim_.reply_limits(p)
    out["peaks"] = _compact(lim_.peaks_from_arrays(arrays))
    for a in added:
        out.update(a.objects(pr, sent))
    for k in REPLY_FIELDS:
        if k in fields and k in arrays:
            out[k] = arrays[k].tolist()
    if GAIN_FIELD in fields:
        out[GAIN_FIELD] = _gains(req, sent, settings, deadline).tolist()
    if out["id"] is None:
        out.pop("id")
    return out


def _gains(req: Request, plan: Plan, settings: Settings, deadline: float = math.inf) -> np.ndarray:
    """The feedback gains (N, 6, 12) at the plan's samples (:func:`planner.feedback.gains`; a
    floating base's on the two-body linearization, :attr:`Addition.gain_args`; with failed drives
    on the drives left, the terminal cost on the controllable subspace)."""
    w = fb.Weights.from_settings(settings, req.feedback_q, req.feedback_r)
    pr = req.problem
    payload = ver.problem_samples(pr, plan.phase)[0]  # per sample: a separation drops it at release
    f = settings["feedback"]
    extra = {k: v for a in _additions(pr) for k, v in a.gain_args(pr, plan).items()}
    return fb.gains(pr.params, payload, plan.t, plan.x, plan.a, plan.tau, w, f["substep"],
                    max_pole=f["pole_per_cycle"] * f["control_rate"], faults=pr.faults,
                    rank_tolerance=settings["faults"]["rank_tolerance"], deadline=deadline, settings=settings, **extra)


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
    (N, 6), interface_load (N, 4), phase (N,); and what the problem's additions add or override
    (a floating base: base_pose, base_velocity (N, 6), interface_load from the absolute motion)."""
    t, x, a, tau, phase = plan.t, plan.x, plan.a, plan.tau, plan.phase
    F = model.functions
    n = len(t)
    q, w = x[:, 0:6].T, x[:, 6:12].T
    ik = F["inverse_kinematics"].map(n)(q)
    payload = ver.problem_samples(pr, phase)[0]  # per sample: a separation drops it at release
    out = {
        "t": t, "pose": x[:, 0:6], "velocity": x[:, 6:12], "tau": tau, "phase": phase.astype(int),
        "alpha": np.array(ik[0]).T, "leg_length": np.array(ik[1]).T,
        "alpha_dot": np.array(F["input_rates"].map(n)(q, w)).T,
        "interface_load": ver.interface_from_accel(model, x, a, payload),
    }
    for extra in _additions(pr):
        out.update(extra.arrays(pr, plan, model, out))
    return out
