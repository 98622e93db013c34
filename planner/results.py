"""Typed results of the planner: a :class:`Plan`, its :class:`SolverStats` and :class:`Verification`.

Plain frozen data; the reply dict (service/API.md) is built from them at the edge
(:mod:`planner.api`). ``Plan.status`` words map one to one onto the reply:

===============  ============================================
Plan.status      reply
===============  ============================================
solved           status "solved"
infeasible       status "infeasible" (reason: the binding limits)
timeout          status "error", error.code "timeout"
solver_failed    status "error", error.code "solver_failed"
===============  ============================================
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any

import casadi as ca
import numpy as np

from models import kinematics as kin

from .problem import Faults

__all__ = ["PLAN_STATUSES", "SolverStats", "Verification", "Stack", "SolverState", "Plan"]

PLAN_STATUSES = ("solved", "infeasible", "timeout", "solver_failed")


@dataclasses.dataclass(frozen=True, kw_only=True)
class SolverStats:
    """How a plan was solved: the backend's own status word (Ipopt's return status; "not_run"
    before any solve), iterations and solve time [s] summed over the mesh refinements, NLP build
    time [s] (0 when every shape came from the cache), the final transcription, the number of
    refinements, whether every NLP was cached, the wall time of the whole solve [s]."""

    status: str = "not_run"
    iterations: int = 0
    solve_time: float = 0.0
    build_time: float = 0.0
    method: str
    intervals: tuple[int, ...]
    degree: int | None
    refinements: int = 0
    cached: bool = True
    wall_time: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """The reply's ``solver`` object."""
        d = dataclasses.asdict(self)
        d["intervals"] = list(self.intervals)
        return d


@dataclasses.dataclass(frozen=True, kw_only=True)
class Verification:
    """A re-simulation check (see :func:`planner.verify.verify`).

    max_state_error : max of the alpha [rad] and alpha_dot [rad/s] deviations, plan vs
    re-simulation; max_alpha_error [rad], max_alpha_dot_error [rad/s], max_pose_error [m],
    max_angle_error [rad]; mode "open-loop" or "segments" (each segment from the planned
    state); open_loop : the open-loop figures (same keys); max_limit_violation : largest
    relative excess (0 when every limit holds); limit_violations and worst per check of
    :mod:`planner.limits`; tolerances {pose [m], angle [rad], limit [relative]}; passed.
    integrator : "rk4" (planner/simulate.py) or "cvodes"; error_bound : RK4's bound on its own
    integration error {position [m], angle [rad], velocity [m/s], angular_velocity [rad/s]}
    (None with CVODES); the pose and angle errors pass only with it added.
    note : what the reply's arrays are, when not the plan itself (reply.samples, reply.fields).
    base_error : a floating base: B's pose in I, plan against re-simulation, {position [m],
    angle [rad]} (with RK4 also its bound, bound_position, bound_angle); None without a base.
    faults : with failed drives, {"torque_error" [N m]: the largest gap between the planned and
    the re-simulated torque of a drive that gives no command (its law's, its brake's reaction),
    "lock_drift" [m]: the largest change of a locked leg's length along the re-simulation};
    None without.
    """

    max_state_error: float
    max_alpha_error: float
    max_alpha_dot_error: float
    max_pose_error: float
    max_angle_error: float
    mode: str
    open_loop: dict[str, float]
    max_limit_violation: float
    limit_violations: dict[str, float]
    worst: dict[str, dict[str, Any]]
    tolerances: dict[str, float]
    passed: bool
    integrator: str = "cvodes"
    error_bound: dict[str, float] | None = None
    note: str | None = None
    base_error: dict[str, float] | None = None
    faults: dict[str, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The reply's ``verification`` object (plain data; ``note``, ``base_error`` and ``faults``
        only when there are)."""
        d = dataclasses.asdict(self)
        for k in ("note", "base_error", "faults"):
            if d[k] is None:
                d.pop(k)
        return d


@dataclasses.dataclass(frozen=True, kw_only=True)
class Stack:
    """A floating base: what the stack keeps and what the active vehicle feels (service/API.md
    "Two free bodies"), plain data.

    linear_momentum (3,) [N s] and angular_momentum (3,) [N m s, about the centre of mass of what
    moves], both in I: the constants of the motion at the plan's end (after a release, those of
    what stays); phase_momentum (P, 6): (P, H) in I of each phase (a release changes them);
    base_peak_rate [rad/s]: the largest |Omega| of B; base_peak_angle [rad]: its largest attitude
    change (the angle of R_IB).
    """

    linear_momentum: tuple[float, float, float]
    angular_momentum: tuple[float, float, float]
    phase_momentum: tuple[tuple[float, ...], ...]
    base_peak_rate: float
    base_peak_angle: float

    def to_dict(self) -> dict[str, Any]:
        """Plain (JSON-able) data: lists of floats."""
        d = dataclasses.asdict(self)
        return {k: (list(map(list, v)) if k == "phase_momentum" else list(v) if isinstance(v, tuple) else v)
                for k, v in d.items()}


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class SolverState:
    """The backend's last point of a solve, to warm-start a later solve of the same NLP.

    shape : the NLP shape it belongs to (:class:`planner.collocation.Shape`, any hashable);
    frac : (Ni,) the mesh's interval fractions; x : (nv,) the decision vector (scaled, the
    NLP's own order); lam_x : (nv,) bound multipliers; lam_g : (ng,) constraint multipliers.
    Multipliers transfer only to an NLP of the same shape and mesh.
    """

    shape: Any
    frac: np.ndarray
    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray

    def fits(self, shape: Any, frac: np.ndarray) -> bool:
        """Whether this state belongs to an NLP of ``shape`` on the mesh ``frac`` (Ni,)."""
        f = np.asarray(frac)
        return self.shape == shape and self.frac.shape == f.shape and bool(np.array_equal(self.frac, f))


@functools.cache
def _pose_rate() -> ca.Function:
    q, w = ca.SX.sym("q", 6), ca.SX.sym("w", 6)
    return ca.Function("pose_rate", [q, w], [kin.pose_rate(q, w)])


@dataclasses.dataclass(frozen=True, kw_only=True)
class Plan:
    """A solve's outcome.

    status : one of PLAN_STATUSES (see the module docstring); reason : why, when not solved.
    t : (N,) sample times [s]; x : (N, 12) states (q, w); a : (N, 6) twist rates; tau : (N, 6)
    the torque each drive gives [N m] (a commanded drive's command; with ``faults``, zero for a
    free drive, -drive_damping alpha_dot at the sample's state for a shorted one, the brake's
    reaction for a locked one); horizons : (P,) phase horizons [s]; phase : (N,) phase index of each sample
    (None, all of them, when no iterate exists). objective : weights times (integral of
    tau^T tau, horizon); torque_integral [N^2 m^2 s]; verification : the re-simulation check
    (None when not verified); solver : how it was solved; solver_state : the backend's last
    point and multipliers (None without a solve), which a warm start of the same shape reuses.

    A floating base (None without one): base_pose (N, 6), B in I (the position of its origin [m],
    its attitude (psi, theta, phi) [rad], R_IB = Rz Ry Rx); base_velocity (N, 6), B's (v of its
    origin [m/s], omega [rad/s]) in I; stack, the momenta and the active vehicle's peaks
    (:class:`Stack`). x, a and the other arrays stay relative to B.
    faults : the failed drives planned with (none: six healthy drives).
    """

    status: str
    solver: SolverStats
    reason: str | None = None
    t: np.ndarray | None = None
    x: np.ndarray | None = None
    a: np.ndarray | None = None
    tau: np.ndarray | None = None
    horizons: np.ndarray | None = None
    phase: np.ndarray | None = None
    objective: float | None = None
    torque_integral: float | None = None
    verification: Verification | None = None
    solver_state: SolverState | None = dataclasses.field(default=None, repr=False)
    base_pose: np.ndarray | None = None
    base_velocity: np.ndarray | None = None
    stack: Stack | None = None
    faults: Faults = Faults()

    def __post_init__(self) -> None:
        if self.status not in PLAN_STATUSES:
            raise ValueError(f"plan status {self.status!r} is not one of {PLAN_STATUSES}")

    def base_momentum(self) -> np.ndarray:
        """A floating base: the stack's angular momentum in I at each sample (N, 3) [N m s] (its
        phase's: a release changes it), as the plan's dynamics took it."""
        if self.stack is None or self.phase is None:
            raise ValueError("a plan without a floating base (or without an iterate) has no stack momentum")
        return np.asarray(self.stack.phase_momentum, float)[np.asarray(self.phase, int), 3:6]

    def sample(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """The plan at times t (M,) [s] within [0, t[-1]]: states x (M, 12) by piecewise cubic
        Hermite interpolation with the plan's own derivatives (dq/dt from the twist, dw/dt = a),
        twist rates a (M, 6) and torques tau (M, 6) linearly (the declared control; a failed
        drive's torque too, which its law reproduces between samples to the collocation's
        accuracy), phase (M,); with a floating base also base_pose (M, 6) by cubic Hermite with
        its rates (B's velocity and the angle rates of its angular velocity) and base_velocity
        (M, 6) linearly."""
        if self.t is None:
            raise ValueError(f"a {self.status} plan without an iterate has nothing to sample")
        t = np.asarray(t, float)
        T, X = self.t, self.x
        M = len(T)
        qdot = np.array(_pose_rate().map(M)(X[:, 0:6].T, X[:, 6:12].T)).T
        xd = np.hstack([qdot, self.a])
        k = np.clip(np.searchsorted(T, t, side="right") - 1, 0, M - 2)
        h = (T[k + 1] - T[k])[:, None]
        s = ((t - T[k]) / h[:, 0])[:, None]
        h00, h10, h01, h11 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s, -2 * s ** 3 + 3 * s ** 2, s ** 3 - s ** 2
        x = h00 * X[k] + h10 * h * xd[k] + h01 * X[k + 1] + h11 * h * xd[k + 1]

        def lin(Y):
            return Y[k] + s * (Y[k + 1] - Y[k])

        phase = self.phase[np.clip(np.searchsorted(T, t, side="left"), 0, M - 1)]
        out = {"t": t, "x": x, "a": lin(self.a), "tau": lin(self.tau), "phase": phase}
        if self.base_pose is not None:
            V = self.base_velocity
            bd = np.hstack([V[:, 0:3], np.array(_angle_rate().map(M)(self.base_pose[:, 3:6].T, V[:, 3:6].T)).T])
            B = self.base_pose
            out["base_pose"] = h00 * B[k] + h10 * h * bd[k] + h01 * B[k + 1] + h11 * h * bd[k + 1]
            out["base_velocity"] = lin(V)
        return out


@functools.cache
def _angle_rate() -> ca.Function:
    """(angles (3,), angular velocity (3,) in the outer frame) -> the angle rates E^-1 omega."""
    a, om = ca.SX.sym("angles", 3), ca.SX.sym("omega", 3)
    return ca.Function("angle_rate", [a, om], [ca.mtimes(kin.euler_rate_matrix_inv(a), om)])
