"""The planner: cached NLPs per problem shape, initial guesses, mesh refinement, verdicts.

:class:`Planner` is built once (per process, with its settings and the mode of its compiled
code) and solves many problems; :meth:`Planner.solve` returns a :class:`~planner.results.Plan`
whatever happens (solved, infeasible, timeout, solver_failed), with the last iterate when there
is one, and :meth:`Planner.resampled` makes a solved plan the plan as a reply sends it
(``reply.samples``: resampled and verified again). It sees the
solver only through the four outcomes of :mod:`planner.backends`, the NLP's variables only
through its :class:`~planner.layout.Layout`, and the limits through :mod:`planner.limits`. The
deadline (time.monotonic) is looked at before every expensive step: the a-priori checks, an NLP
build, the guess, the solve (which the backend also stops) and the verification.

A floating base (a problem's ``base``) changes what the a-priori checks decelerate (the relative
motion, through the reduced mass of payload and base), completes the guesses with B's attitude,
the momentum copies and the momentum form's torques, and gives the plan B's motion in I
(:func:`planner.verify.base_motion`) and a re-simulation of both bodies.
"""
from __future__ import annotations

import collections
import dataclasses
import functools
import logging
import math
import time
from typing import Any, Callable

import casadi as ca
import numpy as np

from models import PAYLOAD_SIZE, Model, Params
from models import kinematics as kin

from . import limits as lim_
from . import verify as ver
from .backends import BackendResult, Outcome
from .config import Settings, default_settings
from .errors import Timeout
from .jit import JIT_MODES, jit_mode
from .problem import Problem, Transcription, capture_horizon, held_twist, stop_time, x_max_coaxial, x_min_coaxial
from .results import Plan, SolverState, SolverStats
from .store import StoredPlan
from .collocation import BASE_PARAMETERS, CollocationNLP, Shape, base_parameters, floating_point_function

__all__ = ["Plan", "Planner", "Resume", "resumed_problem", "precheck", "fault_precheck", "onto_locks", "hold_mesh", "resume_multipliers",
           "warm_multipliers"]

log = logging.getLogger(__name__)

_OUT_OF_TIME = "the wall-clock budget ran out"
# Segments of a resampled plan re-simulated at once between two looks at the deadline: one
# compiled mapaccum of this size serves every chunk, about 0.3 s of a busy core. assumed.
_RESAMPLE_CHUNK = 2048


def precheck(problem: Problem, model: Model, settings: Settings) -> str | None:
    """Cheap a-priori feasibility checks; the reason when the problem is certainly infeasible.

    With failed drives also (:func:`fault_precheck`): a locked leg's length at every fixed end,
    and the axial energy the drives left can absorb; those reasons name the faults."""
    p = problem.params
    x0 = problem.x0
    payload = np.asarray(problem.payload)
    cons = problem.constraints
    # The start (and a fixed goal) must lie inside the workspace, the start rate within limits:
    # the hard limits (a start inside a back-off is planned, the back-off relaxed near it).
    zero_u = np.zeros((1, 6))
    lim = ver.limit_report(p, x0[None, :], zero_u, payload, cons - {"interface", "torque", "torque_rate"},
                           np.zeros(1), settings)
    for name, v in lim["violations"].items():
        if v > 0:
            return lim_.limit_message(name, lim["worst"][name], "at the start state")
    if problem.start_torque is not None:
        tau0 = np.asarray(problem.start_torque, float)
        scale = problem.faults.limit_scale  # a commanded drive's (inf: no command, no limit)
        bound = lim_.knot_bound(p, cons, None) * scale
        j = int(np.argmax(np.abs(tau0) / bound))
        if abs(tau0[j]) > bound[j]:
            limit = f"tau_max = {p.tau_max} N m" if scale[j] == 1 else f"tau_max x {scale[j]:g} = {bound[j]:g} N m"
            return (f"torque limit: the start torque of leg {j + 1} is {tau0[j]:+.3f} N m, beyond "
                    f"{limit} (the torque the drives hold at t = 0)")
    if problem.faults:
        reason = fault_precheck(problem, model, settings)
        if reason is not None:
            return reason
    last = problem.phases[-1]
    if np.all(np.array(last.end_lb) == np.array(last.end_ub)):
        goal = np.concatenate([last.end_ub, np.zeros(6)])
        lim = ver.limit_report(p, goal[None, :], zero_u, payload, cons & {"stroke", "cone", "singularity"}, None,
                               settings)
        for name, v in lim["violations"].items():
            if v > 0:
                return lim_.limit_message(name, lim["worst"][name], "at the goal pose")
    m_p = float(payload[0])
    if problem.base is not None:
        reason = _base_start_check(problem) or _locked_rate_check(problem, model)
        if reason is not None:
            return reason
    weight = m_p * float(np.linalg.norm(p.g))
    if "interface" in cons and weight > 0:
        # At rest the interface carries the payload's whole weight, in whatever orientation.
        cap = math.hypot(p.axial_max, p.lateral_max)
        if weight > cap:
            return (f"interface axial load: at rest the interface carries the payload's weight {weight:.0f} N, "
                    f"more than any orientation allows (axial_max {p.axial_max:.0f} N with lateral_max "
                    f"{p.lateral_max:.0f} N: at most {cap:.0f} N)")
    push = [k for k, ph in enumerate(problem.phases) if ph.kind == "push"]
    if push and "interface" in cons and m_p > 0:
        # The push must bring the payload to the separation speed within the stroke left: its
        # kinetic energy is at most axial_max times the axial travel left before the stops.
        k = push[0]
        ph = problem.phases[k]
        speed = float(ph.end_velocity_lb[0])
        x_start = problem.start_pose[0] if k == 0 else problem.phases[k - 1].end_lb[0]
        if not math.isfinite(x_start):
            x_start = problem.start_pose[0]
        room = max(x_max_coaxial(p) - x_start, 0.0)
        mu, of = _relative_mass(problem, m_p, axial=True)
        e_avail = p.axial_max * (room + settings["precheck"]["axial_room_slack"])
        v_max = _energy_speed(e_avail, mu)
        if speed > v_max:  # 1/2 mu v^2 > e_avail, compared as speeds: no square of a huge speed
            return (f"interface axial load: pushing the payload to {speed:.4f} m/s{of} takes a kinetic energy of "
                    f"{_figure(_energy(mu, speed), 1)} J, more than axial_max = {p.axial_max:.0f} N over the stroke "
                    f"left ({room:.3f} m) gives (at most {e_avail:.1f} J); the largest separation speed reachable "
                    f"is below {_figure(v_max, 4)} m/s")
    if problem.phases[0].kind == "capture":
        vp = _payload_velocity(problem)
        if "interface" in cons and m_p > 0:
            # A sensed state in mid-capture may move either way along the axis (a closing contact
            # at latching has v_x < 0; a rebound, v_x > 0): the stroke left is towards the
            # retracted end or towards full extension accordingly.
            closing = vp[0] <= 0
            room = (problem.start_pose[0] - x_min_coaxial(p)) if closing else (x_max_coaxial(p) - problem.start_pose[0])
            mu, of = _relative_mass(problem, m_p, axial=True)
            e_avail = p.axial_max * (max(room, 0.0) + settings["precheck"]["axial_room_slack"])
            if abs(float(vp[0])) > _energy_speed(e_avail, mu):  # 1/2 mu v^2 > e_avail, as speeds
                toward = "" if closing else " towards full extension (the payload moves away from the base)"
                return (f"interface axial load: stopping the payload's axial kinetic energy "
                        f"{_figure(_energy(mu, float(vp[0])), 1)} J{of} "
                        f"within the stroke left{toward} ({room:.3f} m) needs more than axial_max = "
                        f"{p.axial_max:.0f} N (at most {e_avail:.1f} J)")
            # Then the time: the momentum within the horizon (a too-short capture).
            return _impulse_check(problem, vp, *_relative_mass(problem, m_p, axial=False, vp=vp), settings)
    return None


def fault_precheck(problem: Problem, model: Model, settings: Settings) -> str | None:
    """What failed drives make certainly infeasible, before any NLP (the reason names them).

    * A locked leg keeps the length it has at the start: every phase end that fixes the pose
      (the retracted pose, a goal) must have it there (within ``[faults] lock_tolerance``), and
      an align's coaxial end is where it does, x_c = sqrt(L^2 - d^2) (d the leg's lateral
      span on the axis), with the other limits held there.
    * A push-off's release with a locked leg: the push fades out there (twist rate zero), but
      the leg's ring joint, moving at the release speed, runs on a sphere about its base joint
      and needs |ldot|^2 / L of acceleration towards it; with the twist rate zero only the
      rates' centripetal term is left, at most 3 rate_max^2 r_r, while |ldot| >= speed -
      sqrt(3) rate_max r_r.
    * A capture's axial kinetic energy: stopping it takes an axial force on the payload the
      drives left can give, at most the sum of their torque capacities through the screw
      (tau_max times a weak drive's torque_scale, drive_damping alpha_dot_max for a shorted one,
      nothing from a free or locked one), over at most the stroke left (plus the slack of
      ``[precheck]``), as the interface limit's check does (a necessary condition only).
    """
    p, F = problem.params, problem.faults
    x0 = problem.x0
    tol = settings["faults"]["lock_tolerance"]
    lk = np.flatnonzero(F.locked)
    ik = model.functions["inverse_kinematics"]
    if lk.size:
        held = np.array(ik(x0[0:6])[1]).ravel()
        for k, ph in enumerate(problem.phases):
            lb, ub = np.array(ph.end_lb), np.array(ph.end_ub)
            fixed = np.isfinite(lb) & (lb == ub)
            if fixed.all():
                where = ("the retracted pose" if ph.kind == "retract" and np.allclose(lb, p.q_retracted)
                         else f"the end pose of phase {k} ({ph.kind})")
                need = np.array(ik(lb)[1]).ravel()
            elif fixed[1:].all() and not fixed[0] and np.all(lb[1:] == 0):
                # Coaxial at any x: L_i(x)^2 = x^2 + d_i^2, d_i the leg's lateral span.
                d = np.linalg.norm((p.ring_points() - p.base_points())[:, 1:], axis=1)
                x = np.sqrt(np.maximum(held[lk] ** 2 - d[lk] ** 2, 0.0))
                j = int(np.argmin(held[lk] - d[lk]))
                if held[lk[j]] < d[lk[j]]:
                    return (f"with {F.describe()}, no coaxial pose keeps leg {lk[j] + 1} at its {held[lk[j]]:.4f} m: "
                            f"coaxial, it is at least {d[lk[j]]:.4f} m long (the end of phase {k}, {ph.kind})")
                goal = np.array([float(x[0]), 0.0, 0.0, 0.0, 0.0, 0.0])
                where = f"the coaxial end of phase {k} ({ph.kind}) at x_c = {goal[0]:.4f} m"
                need = np.array(ik(goal)[1]).ravel()
                lim = ver.limit_report(p, np.concatenate([goal, np.zeros(6)])[None, :], np.zeros((1, 6)),
                                       np.asarray(problem.payload), problem.constraints & {"stroke", "cone", "singularity"},
                                       None, settings)
                for name, v in lim["violations"].items():
                    if v > 0:
                        return f"with {F.describe()}, " + lim_.limit_message(name, lim["worst"][name], f"at {where}")
            else:
                continue
            gap = np.abs(need[lk] - held[lk])
            j = int(np.argmax(gap))
            if gap[j] > tol:
                return (f"with {F.describe()}, {where} needs leg {lk[j] + 1} at {need[lk[j]]:.4f} m, "
                        f"it is held at {held[lk[j]]:.4f} m")
        for ph in problem.phases:
            if ph.kind != "push":
                continue
            speed, rate = float(ph.end_velocity_lb[0]), float(ph.end_velocity_ub[3])
            joint = max(speed - math.sqrt(3) * rate * p.r_r, 0.0)  # the locked legs' ring joints' speed, at least
            need, give = joint ** 2 / held[lk], 3 * rate ** 2 * p.r_r
            j = int(np.argmax(need))
            if need[j] > give:
                return (f"with {F.describe()}, the push cannot fade out at the release at {speed:g} m/s: leg "
                        f"{lk[j] + 1}'s ring joint runs on a sphere of {held[lk[j]]:.4f} m about its base joint, "
                        f"which takes {need[j]:.3g} m/s^2 towards it, and with the twist rate zero and the rates "
                        f"within {rate:g} rad/s at most {give:.3g} m/s^2 is left")
    m_p = float(problem.payload[0])
    if problem.phases[0].kind == "capture" and "interface" in problem.constraints and m_p > 0:
        cap = np.where(F.commanded, p.tau_max * np.minimum(F.limit_scale, 1.0), 0.0)
        cap = cap + F.damping(p) * p.alpha_dot_max  # a shorted drive's largest back-EMF torque
        force = float(np.sum(cap)) / p.lam
        if force < p.axial_max:
            vp = _payload_velocity(problem)
            closing = vp[0] <= 0
            room = (problem.start_pose[0] - x_min_coaxial(p)) if closing else (x_max_coaxial(p) - problem.start_pose[0])
            mu, of = _relative_mass(problem, m_p, axial=True)
            e_axial = 0.5 * mu * vp[0] ** 2
            e_avail = force * (max(room, 0.0) + settings["precheck"]["axial_room_slack"])
            if e_axial > e_avail:
                return (f"with {F.describe()}, interface axial load: stopping the payload's axial kinetic energy "
                        f"{e_axial:.1f} J{of} within the stroke left ({room:.3f} m) needs more than the drives left "
                        f"can push, at most {force:.0f} N through their screws (at most {e_avail:.1f} J)")
    return None


def onto_locks(model: Model, X: np.ndarray, locked: np.ndarray, tolerance: float) -> np.ndarray:
    """States X (M, 12) moved onto the set the locked legs (6,) bool allow: each pose by
    minimum-norm Gauss-Newton steps until the locked legs have their lengths of X[0] (within
    ``tolerance`` [m], or until a step no longer halves the gap), each twist projected onto
    A_i w = 0 (the locked legs' input rates zero)."""
    F = model.functions
    X = np.array(X, float)
    M, lk = len(X), np.asarray(locked, bool)
    held = np.array(F["inverse_kinematics"](X[0, 0:6])[1]).ravel()[lk]
    gap = np.inf
    while True:
        Lq = np.array(F["inverse_kinematics"].map(M)(X[:, 0:6].T)[1]).T[:, lk] - held  # (M, k)
        A = np.array(F["leg_matrix"].map(M)(X[:, 0:6].T)).reshape(6, M, 6).transpose(1, 0, 2)[:, lk]  # (M, k, 6)
        worst = float(np.max(np.abs(Lq)))
        if worst <= tolerance or worst > 0.5 * gap:
            break
        gap = worst
        for m in range(M):
            # dL = A (dp, E d(angles)): the pose's Jacobian of the locked lengths.
            E = np.array(kin.euler_rate_matrix(ca.DM(X[m, 3:6])))
            J = np.hstack([A[m][:, 0:3], A[m][:, 3:6] @ E])
            X[m, 0:6] -= J.T @ np.linalg.solve(J @ J.T, Lq[m])
    for m in range(M):
        X[m, 6:12] = held_twist(model.params, X[m, 0:6], X[m, 6:12], lk)
    return X


def _payload_velocity(problem: Problem) -> np.ndarray:
    """The velocity (3,) [m/s] in B of the payload's centre of mass at the start."""
    v = np.asarray(problem.start_velocity)
    R = np.array(kin.rotation(ca.DM(problem.start_pose[3:6])))
    return v[0:3] + np.cross(v[3:6], R @ np.asarray(problem.payload)[1:4])


def _impulse_check(problem: Problem, vp: np.ndarray, m_p: float, of: str, settings: Settings) -> str | None:
    """The capture must bring the payload's momentum m_p vp [N s] to rest within the phase's
    longest horizon T: only the interface force acts on the vehicle (and its weight), so
    m_p |vp| <= T (|F|max + m_p |g|), with |F| at most hypot(axial_max, lateral_max) (times the
    verification's limit tolerance). A necessary condition: the reason when it fails. With a
    floating base m_p is the reduced mass of :func:`_relative_mass` (``of`` names it in the
    reason) and vp the payload's velocity relative to B (g is zero there)."""
    p = problem.params
    T = float(problem.phases[0].duration_max)
    speed = float(np.linalg.norm(vp))
    cap = math.hypot(p.axial_max, p.lateral_max) * (1 + settings["verification"]["limit_tolerance"])
    # m_p |vp| <= T (cap + m_p |g|), divided by m_p (> 0): no product of a huge mass and speed
    if speed <= T * (cap / m_p + float(np.linalg.norm(p.g))):
        return None
    impulse = m_p * speed  # inf at worst (a float product overflows to inf, never raises)
    return (f"interface axial load: stopping the payload's momentum {impulse:.0f} N s{of} within the capture's "
            f"{T:.3f} s needs an average interface force of {impulse / T:.0f} N, more than the interface "
            f"carries (axial_max {p.axial_max:.0f} N with lateral_max {p.lateral_max:.0f} N: at most "
            f"{math.hypot(p.axial_max, p.lateral_max):.0f} N)")


def _energy_speed(energy: float, mass: float) -> float:
    """The speed [m/s] at which ``mass`` [kg] carries the kinetic ``energy`` [J], sqrt(2 E / m)."""
    return math.sqrt(2.0 * energy / mass)


def _figure(x: float, decimals: int) -> str:
    """``x`` with ``decimals`` decimals where that reads (10^-decimals .. 10^9), else 4 significant
    digits (a kinetic energy of 5e301 J is not printed with 300 digits, nor 1e-152 m/s as 0.0000)."""
    return f"{x:.{decimals}f}" if 10.0 ** -decimals <= abs(x) < 1e9 or x == 0 else f"{x:.4g}"


def _energy(mass: float, speed: float) -> float:
    """1/2 m v^2 [J], inf (never an OverflowError) beyond the float range."""
    return 0.5 * mass * abs(speed) * abs(speed)


def _relative_mass(problem: Problem, m_p: float, axial: bool, vp: np.ndarray | None = None) -> tuple[float, str]:
    """The mass through which the interface force decelerates the payload's motion relative to
    B, and the words a reason names it with ("" with an inertial base: the payload's m_p).

    With a floating base the relative acceleration of the payload's centre of mass is
    (1/m_p + (m/m_p) M_B^-1) F for the interface force F on the payload: a_p = F / m_p, the legs
    push ring and payload together (m = m_r + m_p) with F m/m_p, and the base's point at the ring
    centre gives way under the reaction with the mobility M_B^-1 = 1/m_B + [r]x' I_B^-1 [r]x
    (3 x 3, B axes; r = p - c_B, the ring centre from B's centre of mass: its translation and its
    rotation). Along the docking axis (``axial``, the energy bound) the mass is mu = 1 / (that
    matrix)_xx, which with the base's centre of mass on the axis is the reduced mass
    m_p m_B / (m_p + m_r + m_B): the ring belongs to the sum (it rides with the payload and loads
    the base), not to the product (the interface does not carry it). Else (the impulse bound)
    the mass along the payload's relative velocity ``vp`` (3,): |M_rel vp| / |vp|, M_rel the
    inverse of the matrix, the momentum the interface must take out. Rotations of ring and
    payload are neglected, as the bounds neglect them with an inertial base."""
    b = problem.base
    if b is None:
        return m_p, ""
    r = np.asarray(problem.start_pose[0:3], float) - np.asarray(b.com, float)
    S = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    mobility = np.eye(3) / b.mass + S.T @ np.linalg.solve(b.inertia_matrix, S)  # B's point at the ring centre
    m = problem.params.m_r + m_p
    relative = np.eye(3) / m_p + (m / m_p) * mobility
    if axial:
        mu = 1.0 / relative[0, 0]
    else:
        v = np.asarray(vp, float)
        speed = float(np.linalg.norm(v))
        mu = float(np.linalg.norm(np.linalg.solve(relative, v))) / speed if speed > 0 else 1.0 / relative[0, 0]
    along = "along the axis" if axial else "along its relative velocity"
    return mu, (f" relative to the floating base (reduced mass {mu:.0f} kg {along}: payload {m_p:.0f} kg, ring "
                f"{problem.params.m_r:.0f} kg, base {b.mass:.0f} kg)")


def _base_start_check(problem: Problem) -> str | None:
    """A floating base's rate beyond its limit at the start (the attitude change is zero there)."""
    b = problem.base
    if b.rate_max is None:
        return None
    rate = float(np.linalg.norm(b.twist[3:6]))
    if rate <= b.rate_max:
        return None
    return lim_.limit_message("base_rate", {"value": rate, "limit": b.rate_max, "leg": None}, "at the start state")


def _locked_rate_check(problem: Problem, model: Model) -> str | None:
    """A floating base's ``rate_max`` below the rate the locked stack keeps. At relative rest (every
    phase's end) the stack turns as one rigid body with the start's angular momentum H (no release
    before: a release changes it), so |Omega| = |I_lock^-1 H| >= |H| / lambda_max(I_lock), and over
    any pose of the ring lambda_max(I_lock) <= lambda_max(I_B) + lambda_max(I_c) + mu d^2, with
    I_c the ring and payload about their centre of mass, mu = m_B m / (m_B + m) and d the largest
    distance between the two centres of mass (|c_B| + r_b + L_max + r_r + |c|: a leg's reach): a
    bound from the start alone, before any solve (Ipopt proves such a case only after hundreds of
    iterations)."""
    b, p = problem.base, problem.params
    if b.rate_max is None or "stroke" not in problem.constraints or any(ph.kind in ("push", "stop")
                                                                        for ph in problem.phases):
        return None  # the reach needs the stroke limit; a release changes the momentum
    pl = np.asarray(problem.payload, float)
    momentum = model.two_body_functions["stack_momentum"]
    H = np.array(momentum(problem.start_pose, problem.start_velocity, b.twist, pl, b.vector())).ravel()[3:6]
    m_p, c_p = float(pl[0]), pl[1:4]
    I_p = np.array([[pl[4], pl[7], pl[8]], [pl[7], pl[5], pl[9]], [pl[8], pl[9], pl[6]]])
    m = p.m_r + m_p
    c = m_p * c_p / m  # the composite's centre of mass in R (the ring's at the ring centre)

    def shifted(mass: float, r: np.ndarray) -> np.ndarray:  # a point mass's inertia about a point r away
        return mass * (float(r @ r) * np.eye(3) - np.outer(r, r))

    I_c = np.diag(p.I_r) + shifted(p.m_r, c) + I_p + shifted(m_p, c_p - c)
    d = float(np.linalg.norm(b.com)) + p.r_b + p.L_max + p.r_r + float(np.linalg.norm(c))
    lam = np.linalg.eigvalsh(b.inertia_matrix)[-1] + np.linalg.eigvalsh(I_c)[-1] + b.mass * m / (b.mass + m) * d * d
    rate = float(np.linalg.norm(H)) / lam
    if rate <= b.rate_max:
        return None
    return lim_.limit_message("base_rate", {"value": rate, "limit": b.rate_max, "leg": None},
                              "at least, at every relative rest: the locked stack turns with the start's angular "
                              f"momentum {np.linalg.norm(H):.4g} N m s whatever the plan")


def warm_multipliers(nlp: CollocationNLP, frac: np.ndarray, start_from: Plan | None, settings: Settings
                     ) -> dict[str, np.ndarray]:
    """The bound and constraint multipliers of a previous solve for this NLP's backend
    ({"lam_x": (nv,), "lam_g": (ng,)}), when ``start_from`` holds the backend's state of the
    same shape and mesh (and settings ``solver.warm_start_multipliers`` is on); else {} (a start
    from the primal guess alone). With them a re-plan of the same or a neighbouring problem
    takes 1-4 iterations where a cold one takes 10-12."""
    st = start_from.solver_state if start_from is not None else None
    if st is None or not settings["solver"].get("warm_start_multipliers", True) or not st.fits(nlp.shape, frac):
        return {}
    return {"lam_x": st.lam_x, "lam_g": st.lam_g}


@dataclasses.dataclass(frozen=True, kw_only=True)
class Resume:
    """A warm start from an earlier plan's remainder (a request's ``continue``).

    stored : the earlier plan (same parameters and phase kinds as the problem); at : the time
    [s] into it at which the problem's start state was sensed; hold : the time [s] from the
    start on which the new plan's torque is the earlier plan's (its torque at ``at + t``);
    guess_only : the earlier plan is a guess and nothing more (a plan library's neighbour,
    :mod:`planner.library`): the problem is the request's own, its start torque the kind's rule
    (a continue's starts from the earlier plan's torque at ``at``, :func:`resumed_problem`).
    """

    stored: StoredPlan
    at: float
    hold: float = 0.0
    guess_only: bool = False


def hold_mesh(resume: Resume, intervals: int, horizon: float, settings: Settings) -> np.ndarray:
    """Mesh fractions (intervals,) of a first phase of ``horizon`` [s] whose first intervals end
    at the earlier plan's knots inside (0, hold) and exactly at ``hold``, the rest uniform.

    The earlier torque is linear between its knots and constant after its end (its last
    sample, the holding torque the client flies on), so on these intervals a linear torque can
    be exactly it: the earlier plan's end, when ``at + hold`` passes it, is a knot like the
    others. Knots closer than ``[replan] min_interval`` of a uniform interval to a kept
    boundary are left out (there the new torque leaves the earlier one by at most the change
    of slope times that distance); at most ``intervals - 1`` boundaries are kept.
    """
    hold = float(resume.hold)
    gap = settings["replan"]["min_interval"] * horizon / intervals
    kinks = np.append(resume.stored.knots(), float(resume.stored.t[-1])) - resume.at
    breaks: list[float] = []
    for k in np.sort(kinks[(kinks > 0) & (kinks < hold)]):
        if k - (breaks[-1] if breaks else 0.0) >= gap and hold - k >= gap:
            breaks.append(float(k))
    breaks = breaks[:max(intervals - 2, 0)] + [hold]
    rest = intervals - len(breaks)
    h = np.diff(np.concatenate([[0.0], breaks]))
    return np.concatenate([h, np.full(rest, (horizon - hold) / rest)]) / horizon


def resumed_problem(problem: Problem, resume: Resume) -> Problem:
    """``problem`` started from the torque the drives hold at the sensing instant: the earlier
    plan's at ``resume.at`` (linear between its samples), as its start torque.

    A drive cannot step its torque (the ``torque_rate`` limit holds at t = 0 too), and at the
    sensing instant the drives give the continued plan's torque, not the torque of the kind's
    rule (a capture's is the one that held the ring before latching: zero in orbit, while 0.25 s
    into a capture the drives hold up to 0.7 N m). With ``start.hold`` the held knots on [0,
    hold] begin with that same torque; without, the first knot is fixed to it. Measured on the
    IDSS-corner capture 0.25 s in: the replan's optimum then depends on its mesh by 0.0004 %
    against 0.49 % from the rule's zero. A drive that gives no command (failed) keeps its fault's
    law, as with any start torque."""
    tau0 = resume.stored.torque(np.array([resume.at]))[0]
    return dataclasses.replace(problem, start_torque=tuple(float(v) for v in tau0))


def _remainder_spans(resume: Resume, n_phases: int) -> tuple[np.ndarray, np.ndarray]:
    """Where each new phase starts and ends in the earlier plan's time [s], (P,) each: the
    earlier phase k from ``at`` (or from its start, when that is later) to its end."""
    H = np.asarray(resume.stored.horizons, float)[:n_phases]
    ends = np.cumsum(H)
    return np.clip(resume.at, ends - H, ends), ends


def resume_multipliers(nlp: CollocationNLP, resume: Resume, frac: np.ndarray, settings: Settings
                       ) -> dict[str, np.ndarray]:
    """The earlier plan's constraint multipliers on this NLP's mesh ({"lam_x", "lam_g"}), for a
    start from its remainder (:meth:`Planner._guess_from_remainder`, whose time map this
    follows); {} when the stored plan keeps none, is of another NLP shape, or settings
    ``solver.warm_start_multipliers`` is off.

    Each interval takes the multipliers of the earlier interval holding its middle (in the
    earlier plan's time): the collocation defects' as they are (they carry the costate: the
    Simpson rows of Hermite-Simpson, every Radau defect), the other rows (Hermite midpoint
    defects, dynamics residuals, limits: each weighted by its interval's length) in proportion
    to the length ratio; each link's (the
    sum of the horizon derivatives of the intervals after it, each h / T times its derivative
    in h) interpolated at its time and scaled by the earlier phase horizon over the new one;
    the start point's and the bounds' zero. Without them a replan's start has the earlier
    states but no duals: 3 iterations where these give 2 (IDSS corner, 40 intervals, sensed
    with noise 0.25 s in).
    """
    old = resume.stored
    L = nlp.layout
    sh = nlp.shape
    if (old.lam_g is None or not settings["solver"].get("warm_start_multipliers", True)
            or tuple(old.intervals) != L.intervals or old.method != sh.method
            or (sh.method != "hermite-simpson" and old.degree != sh.degree) or len(old.lam_g) != L.ng):
        return {}
    kt = old.mesh_knots()
    s_old, ends = _remainder_spans(resume, L.n_phases)
    if np.any(ends - s_old <= 0):
        return {}
    lo, hi = np.empty(L.n_int), np.empty(L.n_int)
    i0 = 0
    for k, n in enumerate(L.intervals):
        b = s_old[k] + np.concatenate([[0.0], np.cumsum(frac[i0:i0 + n])]) * (ends[k] - s_old[k])
        lo[i0:i0 + n], hi[i0:i0 + n] = b[:-1], b[1:]
        i0 += n
    j = np.clip(np.searchsorted(kt, 0.5 * (lo + hi)) - 1, 0, L.n_int - 1)
    scale = np.repeat(((hi - lo) / (kt[j + 1] - kt[j]))[:, None], L.n_c, axis=1)
    scale[:, :12 if sh.method == "hermite-simpson" else 12 * L.points_per_interval] = 1.0
    rr, local = L.raw_rows, np.arange(L.n_c)
    lam_g = np.zeros(L.ng)
    lam_g[rr[L.n_c0 + np.arange(L.n_int)[:, None] * L.n_c + local]] = \
        old.lam_g[rr[L.n_c0 + j[:, None] * L.n_c + local]] * scale
    li, H = L.link_intervals, np.asarray(old.horizons, float)
    for k in range(L.n_phases):
        sel = L.phase_of_interval[li] == k
        if sel.any():
            lam_g[L.link_row[sel]] = np.interp(hi[li[sel]], kt[li[sel] + 1], old.lam_g[L.link_row[sel]]) \
                * H[k] / (ends[k] - s_old[k])
    lam_g[L.total_row] = old.lam_g[L.total_row]
    return {"lam_x": np.zeros(L.nv), "lam_g": lam_g}


class Planner:
    """Builds NLPs per shape (kept in an LRU cache) and solves problems with verification.

    Parameters
    ----------
    settings : the planner settings (default: planner/settings.toml).
    cache_size : number of built NLPs kept (each a few MB).
    jit : how the NLPs it builds and its re-simulations use compiled code, one of
        :data:`planner.jit.JIT_MODES` (default: the settings' ``nlp.jit`` and
        ``simulation.jit``); DOCKPLAN_JIT, when set, still overrides it (:func:`planner.jit.jit_mode`).
    """

    def __init__(self, settings: Settings | None = None, cache_size: int = 16, *, jit: str | None = None):
        self.settings = settings if settings is not None else default_settings()
        if jit is not None:
            self.use_jit(jit)
        self._nlps: collections.OrderedDict[Shape, CollocationNLP] = collections.OrderedDict()
        self._models: dict[str, Model] = {}
        self.cache_size = cache_size
        self._guess_fn = _guess_function()

    def use_jit(self, mode: str) -> None:
        """From now on build NLPs and re-simulate with compiled code in ``mode`` ("off", "wait":
        compile what is not cached now, "background": interpreted until a background compilation
        lands, "cached": what is cached, nothing compiled); the NLPs built so far are kept as they
        are (one built on interpreted blocks is rebuilt once their compiled code is cached)."""
        if mode not in JIT_MODES:
            raise ValueError(f"jit must be one of {', '.join(JIT_MODES)}, got {mode!r}")
        s = self.settings.to_dict()
        # as the settings files write it (planner.jit.jit_mode reads it back): true waits, false is off
        s["nlp"]["jit"] = s["simulation"]["jit"] = {"off": False, "wait": True}.get(mode, mode)
        self.settings = Settings(s, self.settings.source)

    def model(self, params: Params) -> Model:
        """The model of a parameter set (built once)."""
        key = params.digest()
        if key not in self._models:
            self._models[key] = Model(params)
        return self._models[key]

    def nlp(self, problem: Problem, tr: Transcription) -> tuple[CollocationNLP, bool]:
        """The built NLP of the problem's shape, and whether it came from the cache."""
        shape = Shape.of(problem, tr)
        if shape in self._nlps and not self._nlps[shape].compiled_since():
            self._nlps.move_to_end(shape)
            return self._nlps[shape], True
        # Not built yet, or built on interpreted blocks whose compilation (in the background)
        # has landed since: (re)build it, now on the compiled blocks.
        nlp = CollocationNLP(problem.params, shape, self.settings)
        self._nlps[shape] = nlp
        while len(self._nlps) > self.cache_size:
            self._nlps.popitem(last=False)
        return nlp, False

    def slow_note(self, problem: Problem, tr: Transcription, plan: Plan) -> str | None:
        """Why ``plan`` (of ``problem`` with ``tr``) took longer than a warm process's compiled
        plans, when it did (the reply's ``solver.note``): its NLP evaluated interpreted blocks
        although compiled code is asked for (nlp.jit not off) but not in the cache yet, and
        whether its NLP was built for it (the first plan of its shape in this process); else None."""
        parts = []
        nlp = self._nlps.get(Shape.of(problem, dataclasses.replace(tr, intervals=tuple(plan.solver.intervals))))
        mode = jit_mode(self.settings["nlp"]["jit"])
        if nlp is not None and nlp.interpreted_blocks and mode != "off":  # short: it travels in part 0
            later = ", compiling" if mode == "background" else ", run `python3 cli.py warm`"
            parts.append(f"interpreted, about 3x slower: compiled blocks not cached{later}")
        if not plan.solver.cached:
            parts.append(f"NLP built for this plan ({plan.solver.build_time:.3f} s)")
        return "; ".join(parts) or None

    def cached_shapes(self) -> tuple[Shape, ...]:
        """The shapes whose NLP is built, oldest first."""
        return tuple(self._nlps)

    # -- guesses ------------------------------------------------------------------------
    def guess(self, nlp: CollocationNLP, problem: Problem, frac: np.ndarray) -> np.ndarray:
        """A cheap physical guess: per phase a cubic Hermite pose path from the phase's start
        state to its end at rest (capture: to where constant deceleration stops), torques by
        inverse dynamics along it (with locked legs, the states first moved onto the set they
        allow, :func:`onto_locks`; the inverse dynamics' torque of a locked leg is its reaction)."""
        p = problem.params
        P = len(problem.phases)
        T = np.empty(P)
        q0, w0 = np.asarray(problem.start_pose, float), np.asarray(problem.start_velocity, float)
        X_all, A_all = [], []
        L = nlp.layout
        ends = L.phase_end_points()
        starts = np.concatenate([[0], ends[:-1]])
        d = L.points_per_interval
        for k, ph in enumerate(problem.phases):
            lo, hi = ph.duration_min, ph.duration_max
            qdot0 = np.array(ca.DM(self._guess_fn["pose_rate"](q0, w0))).ravel()
            if lo == hi:
                Tk = lo
            elif ph.kind == "capture":
                Tk = capture_horizon(p, q0, w0, self.settings)
            elif problem.weight_time > 0:
                Tk = self._toppra_horizon(problem, q0, ph) or math.sqrt(max(lo, 1e-3) * hi)
            else:
                Tk = math.sqrt(max(lo, 1e-3) * hi)
            Tk = float(np.clip(Tk, lo, hi))
            T[k] = Tk
            lb, ub = np.array(ph.end_lb), np.array(ph.end_ub)
            # Capture: come to rest within stroke_use of the axial room, then hold.
            Ts = min(Tk, stop_time(p, q0, w0, self.settings)) if ph.kind == "capture" else Tk
            stop = q0 + 0.5 * Ts * qdot0
            qg = np.where(np.isfinite(lb) & (lb == ub), lb, np.clip(stop, lb, ub))
            # Local times of this phase's points.
            i0, i1 = starts[k] // d, ends[k] // d
            fr = frac[i0:i1]
            tl = np.concatenate([[0.0], np.cumsum(fr)]) * Tk
            pts = [0.0]
            for i in range(len(fr)):
                pts.extend(tl[i] + (tl[i + 1] - tl[i]) * L.taus[1:])
            pts = np.array(pts)
            if ph.kind in ("push", "stop"):
                X, A, qg, w_end = _separation_guess(ph, q0, w0, Tk, pts, self._still_at_release(problem))
            else:
                out = self._guess_fn["path"].map(len(pts))(q0, qdot0, qg, Ts, ca.DM(np.minimum(pts, Ts)).T)
                X = np.array(out[0]).T
                A = np.array(out[1]).T
                A[pts > Ts] = 0.0
                w_end = np.zeros(6)
            if k > 0:
                X, A = X[1:], A[1:]
            X_all.append(X)
            A_all.append(A)
            q0, w0 = qg, w_end
        X = np.vstack(X_all)
        A = np.vstack(A_all)
        model = self.model(p)
        if problem.faults.locked.any():
            X = onto_locks(model, X, problem.faults.locked, self.settings["faults"]["lock_tolerance"])
        if problem.base is not None:
            return self._floating_guess(nlp, problem, frac, T, X, A)
        n = len(X)
        pl_phase = nlp.parameters(problem, frac)[0:PAYLOAD_SIZE * P].reshape(P, PAYLOAD_SIZE)
        U = np.array(model.functions["inverse_dynamics_pose"].map(n)(
            X[:, 0:6].T, X[:, 6:12].T, A.T, np.zeros((6, n)), pl_phase[L.point_phase()].T)).T
        return nlp.pack(problem, T, X, A, U)

    def _still_at_release(self, problem: Problem) -> Callable[[np.ndarray], np.ndarray] | None:
        """The rows (k, 6) of the leg matrix at a pose (6,) of the legs a push-off's release must
        find still, or None when there are none: the shorted drives. The push fades out at the
        release (the twist rate zero), where every leg's force is then only the velocity terms
        (the six leg lines span the wrenches, so none can balance another); a shorted drive's
        back-EMF torque -c alpha_dot_i is such a force only where its input rate is zero. A
        guess that releases along x (every leg moving) leaves Ipopt to find that: 596
        iterations on the 12 t push-off of planner/examples/separate.json at 20 intervals with
        leg 2 shorted (objective 32.6 N^2 m^2 s, at Ipopt's acceptable level), 53 from this
        release (25.7, converged)."""
        F = problem.faults
        shorted = ~F.commanded & ~F.locked & (F.damping(problem.params) > 0)
        if not shorted.any() or not any(ph.push_only for ph in problem.phases):
            return None
        A = self.model(problem.params).functions["leg_matrix"]
        return lambda q: np.array(A(q))[shorted]

    def _toppra_horizon(self, problem: Problem, q0: np.ndarray, ph) -> float | None:
        """TOPP-RA's time-optimal traversal of the straight pose path of a rest-to-rest phase
        (the guess of a free horizon under a time objective), or None when it has none."""
        from .retime import retime

        lb, ub = np.array(ph.end_lb), np.array(ph.end_ub)
        goal = np.where(lb == ub, lb, np.clip(q0, lb, ub))
        if np.allclose(goal, q0):
            return None
        g = self.settings["guess"]
        path = np.linspace(q0, goal, g["toppra_waypoints"])
        rt = retime(path, params=problem.params, payload=np.asarray(problem.payload),
                    interface="interface" in problem.constraints, samples=2)
        return None if rt.duration is None else rt.duration * g["toppra_slack"]

    # -- solve --------------------------------------------------------------------------
    def solve(self, problem: Problem, tr: Transcription, *, deadline: float = math.inf,
              start_from: Plan | None = None, resume: Resume | None = None) -> Plan:
        """Solve, verify by re-simulation, refine the mesh where the error is, and decide.

        deadline : time.monotonic() past which the answer is a timeout (with the last verified
        iterate when there is one). start_from : a plan of the same phases whose states and
        torques (and, of the same NLP shape, multipliers) start the solve. resume :
        start from an earlier plan's remainder (the guess), with its torque held on [0, hold]
        (the first intervals end at hold, :func:`hold_mesh`; their knot torques fixed to it).
        """
        t_start = time.perf_counter()
        S = self.settings
        vs = S["verification"]
        intervals = list(tr.per_phase(len(problem.phases)))
        stats = SolverStats(method=tr.method, intervals=tuple(intervals),
                            degree=tr.degree if tr.method == "legendre-gauss-radau" else None)

        def done(**kw: Any) -> SolverStats:
            return dataclasses.replace(stats, wall_time=time.perf_counter() - t_start, **kw)

        def out_of_time() -> bool:
            return time.monotonic() > deadline

        if out_of_time():
            return _timeout(None, done())
        if resume is not None and not resume.guess_only:
            problem = resumed_problem(problem, resume)
        model = self.model(problem.params)
        reason = precheck(problem, model, S)
        if reason is not None:
            return Plan(status="infeasible", reason=reason, solver=done())
        fracs = [np.full(n, 1.0 / n) for n in intervals]
        if resume is not None and resume.hold > 0:
            fracs[0] = hold_mesh(resume, intervals[0], problem.phases[0].duration_max, S)
        guess_plan = start_from
        last: Plan | None = None
        for attempt in range(int(vs["max_refinements"]) + 1):
            tr_k = dataclasses.replace(tr, intervals=tuple(intervals))
            if out_of_time():
                return _timeout(last, done())
            nlp, cached = self.nlp(problem, tr_k)
            if not cached:
                stats = dataclasses.replace(stats, build_time=stats.build_time + nlp.build_time, cached=False)
            frac = np.concatenate(fracs)
            if out_of_time():
                return _timeout(last, done())
            mult = warm_multipliers(nlp, frac, guess_plan, S)
            if guess_plan is not None and guess_plan.t is not None:
                v0 = self._guess_from_plan(nlp, problem, frac, guess_plan)
            elif resume is not None:
                v0 = self._guess_from_remainder(nlp, problem, frac, resume)
                mult = resume_multipliers(nlp, resume, frac, S)
            else:
                v0 = self.guess(nlp, problem, frac)
            if out_of_time():
                return _timeout(last, done())
            res, given = nlp.solve(problem, frac, v0, deadline=deadline,
                                   fixed_knots=_held_torques(nlp, problem, frac, resume), **mult)
            stats = dataclasses.replace(stats, status=res.status, iterations=stats.iterations + res.iterations,
                                        solve_time=stats.solve_time + res.solve_time, intervals=tuple(intervals))
            L = nlp.layout
            T, X, A, U = L.unpack(res.x)
            U = nlp.drive_torques(problem, res.x)  # what each drive gives (the command, or its fault's law)
            t = L.times(T, frac)
            J = nlp.torque_integral(res.x, given["p"])
            obj = problem.weight_torque * J + problem.weight_time * float(np.sum(T))
            iterate = dict(t=t, x=X, a=A, tau=U, horizons=T, phase=L.point_phase(), objective=obj, torque_integral=J,
                           faults=problem.faults,
                           solver_state=SolverState(shape=nlp.shape, frac=frac, x=res.x, lam_x=res.lam_x,
                                                    lam_g=res.lam_g))
            if problem.base is not None:  # the relative states, and B's motion in I
                iterate.update(_base_fields(nlp, problem, res.x, t, X))
            if res.outcome is Outcome.TIMEOUT:
                return _timeout(Plan(status="timeout", solver=stats, **iterate), done())
            if res.outcome is Outcome.INFEASIBLE:
                reason = self._infeasibility_reason(nlp, problem, res, given, t)
                return Plan(status="infeasible", reason=reason, solver=done(), **iterate)
            if res.outcome is Outcome.FAILED:
                return Plan(status="solver_failed", solver=done(), **iterate,
                            reason=f"{_backend_label(nlp.backend_name)} stopped with {res.status} after {res.iterations} iterations")
            if out_of_time():
                return _timeout(last, done())
            pl_s, push_s = ver.phase_samples(np.asarray(problem.payload), [ph.payload for ph in problem.phases],
                                             [ph.push_only for ph in problem.phases], L.point_phase())
            both = {} if problem.base is None else {"base": problem.base, "base_pose": iterate["base_pose"],
                                                    "base_velocity": iterate["base_velocity"]}
            checked = ver.verify(problem.params, t, iterate["x"], U, pl_s, problem.constraints, S, push=push_s,
                                 faults=problem.faults, **both)
            v = checked.verification
            last = Plan(status="solved" if v.passed else "solver_failed", verification=v, solver=stats, **iterate)
            if v.passed:
                break
            if v.max_limit_violation > vs["limit_tolerance"] and \
                    v.max_pose_error <= vs["pose_tolerance"] and v.max_angle_error <= vs["angle_tolerance"]:
                # The motion is accurate but a limit is crossed between nodes: where the limit
                # binds is not localized here; refine uniformly.
                bad = np.ones(L.n_int, dtype=bool)
            else:
                # Localize: intervals whose end sample's error grew past a share of the largest growth.
                d = L.points_per_interval
                e = checked.sample_error[d::d]
                growth = np.diff(np.concatenate([[0.0], e]))
                bad = growth > S["refinement"]["share"] * max(growth.max(), 1e-300)
            if attempt == int(vs["max_refinements"]):
                break
            stats = dataclasses.replace(stats, refinements=stats.refinements + 1)
            intervals, fracs = _refine(intervals, fracs, bad, int(vs["refine_factor"]), S["grid"]["max_intervals"])
            guess_plan = last
        assert last is not None
        if last.status != "solved":
            v = last.verification
            reason = (f"verification failed after {stats.refinements} mesh refinements: pose error "
                      f"{v.max_pose_error * 1e3:.3f} mm, angle error {math.degrees(v.max_angle_error):.4f} deg, "
                      f"limit violation {v.max_limit_violation:.2e}")
            return dataclasses.replace(last, reason=reason, solver=done())
        return dataclasses.replace(last, solver=done())

    def resampled(self, plan: Plan, problem: Problem, samples: int | None, *, deadline: float = math.inf) -> Plan:
        """The plan as a reply sends it (``reply.samples``).

        A solved plan resampled onto ``samples`` evenly spaced times from 0 to its end
        (:meth:`Plan.sample`: states by cubic Hermite, torques linearly) and re-simulated with
        the torque linear between the new samples, as the reply declares it: that plan with its
        own verification when it passes; when it does not reproduce the plan within the
        tolerances, ``plan`` itself with ``verification.note`` saying so. ``plan`` as it is
        without ``samples`` or when it is not solved.

        Raises
        ------
        planner.errors.Timeout
            Past ``deadline`` (time.monotonic), looked at before the sampling and before each
            chunk of the re-simulation (:func:`planner.verify.verify_chunked`).
        """
        if not samples or plan.status != "solved":
            return plan
        if time.monotonic() > deadline:
            raise Timeout(f"the wall-clock budget ran out before the plan was resampled (reply.samples = {samples})")
        s = plan.sample(np.linspace(0.0, float(plan.t[-1]), samples))
        payload, push = ver.problem_samples(problem, s["phase"])
        if problem.base is None and not problem.faults:
            check = ver.verify_chunked(problem.params, s["t"], s["x"], s["tau"], payload, problem.constraints,
                                       self.settings, push=push, chunk=_RESAMPLE_CHUNK, deadline=deadline)
        else:  # both bodies, or the failed drives' laws, re-simulated at once (the chunks carry the ring's state only)
            both = {} if problem.base is None else {"base": problem.base, "base_pose": s["base_pose"],
                                                    "base_velocity": s["base_velocity"]}
            check = ver.verify(problem.params, s["t"], s["x"], s["tau"], payload, problem.constraints, self.settings,
                               push=push, faults=problem.faults, **both).verification
        if check.passed:  # a floating base's pose and twist resampled with the rest (its stack is the plan's)
            return dataclasses.replace(plan, t=s["t"], x=s["x"], a=s["a"], tau=s["tau"], phase=s["phase"],
                                       verification=check, **{k: s[k] for k in ("base_pose", "base_velocity") if k in s})
        note = (f"reply.samples = {samples}: the torque linear between {samples} samples does not reproduce the "
                f"plan (re-simulated pose error {check.max_pose_error * 1e3:.3f} mm, angle error "
                f"{np.degrees(check.max_angle_error):.4f} deg, limit violation {check.max_limit_violation:.2e}); "
                f"the plan's own {len(plan.t)} samples are sent, as verified")
        return dataclasses.replace(plan, verification=dataclasses.replace(plan.verification, note=note))

    def _guess_from_plan(self, nlp: CollocationNLP, problem: Problem, frac: np.ndarray, plan: Plan) -> np.ndarray:
        """A previous plan (same phases) on this NLP's points: states by cubic Hermite with the
        plan's derivatives, twist rates and torques linearly (:meth:`Plan.sample`)."""
        T = np.asarray(plan.horizons, float)
        L = nlp.layout
        if len(T) != L.n_phases:
            return self.guess(nlp, problem, frac)
        s = plan.sample(np.clip(L.times(T, frac), 0.0, plan.t[-1]))
        X = s["x"]
        X[0] = problem.x0
        if problem.base is not None:
            att = s["base_pose"][:, 3:6] if "base_pose" in s else None
            return self._floating_guess(nlp, problem, frac, T, X, s["a"], s["tau"], att)
        return nlp.pack(problem, T, X, s["a"], s["tau"])

    def _guess_from_remainder(self, nlp: CollocationNLP, problem: Problem, frac: np.ndarray,
                              resume: Resume) -> np.ndarray:
        """The earlier plan's remainder from ``at`` on this NLP's points (its phase k's rest
        stretched onto the new phase k's horizon), with the difference between the sensed start
        and the earlier plan's state at ``at`` fading out linearly over the first phase."""
        old = resume.stored.as_plan()
        L = nlp.layout
        s_old, ends = _remainder_spans(resume, L.n_phases)  # where each new phase starts in the old time
        T = np.empty(L.n_phases)
        for k, ph in enumerate(problem.phases):
            T[k] = float(np.clip(ends[k] - s_old[k], max(ph.duration_min, 1e-3), ph.duration_max))
        t = L.times(T, frac)
        ph = L.point_phase()
        t0 = np.concatenate([[0.0], np.cumsum(T)[:-1]])
        local = t - t0[ph]
        t_old = s_old[ph] + local / T[ph] * (ends[ph] - s_old[ph])
        smp = old.sample(np.clip(t_old, 0.0, float(old.t[-1])))
        X = smp["x"]
        fade = np.where(ph == 0, np.clip(1.0 - local / T[0], 0.0, 1.0), 0.0)[:, None]
        X = X + fade * (problem.x0 - X[0])
        if problem.base is not None:
            return self._floating_guess(nlp, problem, frac, T, X, smp["a"], smp["tau"])
        return nlp.pack(problem, T, X, smp["a"], smp["tau"])

    def _floating_guess(self, nlp: CollocationNLP, problem: Problem, frac: np.ndarray, T: np.ndarray,
                        X: np.ndarray, A: np.ndarray, tau: np.ndarray | None = None,
                        attitude: np.ndarray | None = None) -> np.ndarray:
        """A floating base's guess from the relative states X (Np, 12) and twist rates A (Np, 6)
        at the NLP's points: B's attitude (Np, 3) integrated along them phase by phase (unless
        given), the momentum copies (the start's; after a release what stays keeps at the
        guess's release state), and the torques of the momentum form's inverse dynamics (unless
        given, (Np, 6))."""
        L = nlp.layout
        d, P, Np = L.points_per_interval, len(problem.phases), L.n_points
        t = L.times(T, frac)
        pl = nlp.parameters(problem, frac)[0:PAYLOAD_SIZE * P].reshape(P, PAYLOAD_SIZE)[L.point_phase()]
        bp = base_parameters(problem)
        F = _floating_guess_function(problem.params, self.settings)
        att = np.zeros((Np, 3)) if attitude is None else np.array(attitude, float)
        att[0] = 0.0
        H = np.empty((Np, 3))
        Hk = nlp.start_momentum(problem)[3:6]
        ends = L.phase_end_points()
        for k, (i0, i1) in enumerate(zip(np.concatenate([[0], ends[:-1]]), ends)):
            if k in L.released:
                Hk = nlp.momentum_after(problem, np.concatenate([X[i0], att[i0]]), Hk, k)
            H[(i0 + 1 if k else 0):i1 + 1] = Hk  # a boundary point is the phase's it ends
            if attitude is None:  # dq_B/dt from B's twist, trapezoids, twice (the rate depends on q_B a little)
                seg = slice(i0, i1 + 1)
                n = i1 + 1 - i0
                for _ in range(2):
                    rate = np.array(F.map(n)(np.hstack([X[seg], att[seg]]).T, A[seg].T, pl[seg].T, H[seg].T,
                                             np.tile(bp[:, None], (1, n)))[0]).T
                    steps = 0.5 * (rate[1:] + rate[:-1]) * np.diff(t[seg])[:, None]
                    att[i0 + 1:i1 + 1] = att[i0] + np.cumsum(steps, axis=0)
        Xf = np.hstack([X, att])
        if tau is None:
            tau = np.array(F.map(Np)(Xf.T, A.T, pl.T, H.T, np.tile(bp[:, None], (1, Np)))[1]).T
        return nlp.pack(problem, T, Xf, A, tau, H[1::d])

    def _infeasibility_reason(self, nlp: CollocationNLP, problem: Problem, res: BackendResult,
                              given: dict[str, np.ndarray], t: np.ndarray) -> str:
        """Name the limits that bind at the last iterate, with figures; never one that does not.

        A limit binds where its constraint is violated, or sits at the limit's own bound with a
        nonzero multiplier (the infeasibility certificate's answer to "which limits keep the
        motion from being feasible"); violated limits are named first. Not a limit, and never
        named as one: a knot torque fixed by the request (the start torque, a held torque), and
        the push's floor of zero axial load (named as the push, which cannot pull). After
        Ipopt's ``Restoration_Failed`` the multipliers are the restoration problem's, no
        certificate: only violated limits are named, and when none is, the reason says that no
        limit was shown to bind (and what the last iterate does violate).
        With failed drives every message is prefixed by them ("with leg 3 free, ..."); a drive that
        gives no command has no torque limit to bind, a locked one's brake has its holding torque.
        """
        p = problem.params
        L = nlp.layout
        inf_s = self.settings["infeasibility"]
        tol = inf_s["active_tolerance"]
        certified = res.status not in ("Restoration_Failed",)
        g, lbg, ubg, lam = res.g, given["lbg"], given["ubg"], res.lam_g
        with np.errstate(invalid="ignore"):
            viol = np.maximum(lbg - g, g - ubg)
        viol = np.where(np.isfinite(viol), viol, 0.0)
        gap = np.minimum(np.abs(g - lbg), np.abs(ubg - g))
        weight = np.abs(lam) if certified else np.zeros_like(lam)
        active = np.where(viol > 0, np.abs(lam), np.where(gap <= tol, weight, 0.0))
        path_v, path_a, path_g = L.path_values(viol), L.path_values(active), L.path_values(g)
        tp = t[L.path_points]
        found = []
        # The push's floor (axial load >= 0 where the latches are open) is physics, not the axial limit.
        ax = lim_.path_layout()["axial"].start
        push = np.array([problem.phases[k].push_only for k in L.point_phase()[L.path_points]], dtype=bool)
        low = L.path_values(lbg)[:, ax]
        floor = push & (path_g[:, ax] <= low + tol) & (low >= 0.0)
        if floor.any():
            score = np.where(floor, np.where(path_v[:, ax] > 1e-6, 1e6 + path_v[:, ax], path_a[:, ax]), 0.0)
            if score.max() > 1e-9:
                k = int(np.argmax(score))
                found.append((float(score[k]), f"push: the ring cannot pull the released vehicle (axial interface "
                                               f"load at its floor, {path_g[k, ax] * p.axial_max:.1f} N) at "
                                               f"t = {tp[k]:.3f} s"))
            path_v, path_a = path_v.copy(), path_a.copy()
            path_v[floor, ax] = path_a[floor, ax] = 0.0
        columns = [(lim, sl, p) for lim, sl in zip(lim_.POINT_LIMITS, lim_.path_layout().values())]
        if problem.base is not None:  # the active vehicle's limits follow the mechanism's, with its values
            columns += [(lim, slice(lim_.N_PATH + i, lim_.N_PATH + i + 1), problem.base)
                        for i, lim in enumerate(lim_.base_limits_on(problem.base))]
        for lim, sl, owner in columns:
            score_v, score_a = path_v[:, sl], path_a[:, sl]
            score = np.where(score_v > 1e-6, 1e6 + score_v, score_a)
            if score.size and score.max() > 1e-9:
                k, j = np.unravel_index(int(np.argmax(score)), score.shape)
                found.append((float(score[k, j]), lim.message(owner, float(path_g[k, sl][j]), int(j), float(tp[k]))))
        T, X, A, U = L.unpack(res.x)
        Uk = L.knot_controls(U)
        F = problem.faults
        xu, lo, hi = res.x[L.u_index], given["lbx"][L.u_index], given["ubx"][L.u_index]
        # a knot torque at its limit: at (or beyond) a bound that is not a value fixed by the request
        # or by a fault (a drive that gives no command)
        at_bound = (lo < hi) & ((np.abs(xu - lo) <= tol) | (np.abs(hi - xu) <= tol) | (xu < lo) | (xu > hi))
        at_bound = at_bound & F.commanded[None, :]
        for lim in lim_.LIMITS:
            if lim.where != "knot" or lim.switch not in problem.constraints:
                continue
            lamU = np.where(at_bound, np.abs(res.lam_x[L.u_index]) if certified else 0.0, 0.0)
            lamU = np.where(at_bound & ((xu < lo - tol) | (xu > hi + tol)), 1e6 + lamU, lamU)
            if lamU.max() > 1e-9:
                k, j = np.unravel_index(int(np.argmax(lamU)), lamU.shape)
                found.append((float(lamU[k, j]), lim.message(p, float(Uk[k, j]), int(j), float(t[L.u_points[k]]))))
        brake = np.abs(res.lam_x[L.r_index]) if certified else np.zeros(0)  # (Np, k): locked legs' reactions at bounds
        if brake.size and brake.max() > 1e-9:
            m, j = np.unravel_index(int(np.argmax(brake)), brake.shape)
            leg = int(np.flatnonzero(F.locked)[j])
            found.append((float(brake[m, j]), f"brake holding torque: leg {leg + 1} reaction at "
                                              f"{float(L.reactions(res.x)[m, j]):+.3f} N m (brake_torque = "
                                              f"{p.brake_torque} N m) at t = {float(t[m]):.3f} s"))
        for k, ph in enumerate(problem.phases):
            lamT = abs(res.lam_x[L.T_index[k]]) if certified else 0.0
            if lamT > 1e-9 and T[k] >= ph.duration_max * (1 - 1e-6):
                what = "fixed at" if ph.duration_min == ph.duration_max else "at its maximum"
                found.append((float(lamT), f"horizon: phase {k} ({ph.kind}) {what} {ph.duration_max:.3f} s"))
        found.sort(key=lambda f: -f[0])
        parts = [msg for _, msg in found[:inf_s["report"]]]
        label = f"{_backend_label(nlp.backend_name)}: {res.status}"
        if parts:
            return f"{label}; binding: " + "; ".join(f"with {F.describe()}, {m}" if F else m for m in parts)
        if F:
            label = f"{label}; with {F.describe()}"
        worst = float(viol.max(initial=0.0))
        limits_v = float(L.path_values(viol).max(initial=0.0))
        what = (f"; its largest violation is of the dynamics (the collocation equations, {worst:.2e} scaled)"
                if worst > max(limits_v, tol) else "")
        why = " (the restoration phase found no feasible point near the last iterate)" if not certified else ""
        return f"{label}{why}; no limit was shown to bind at the last iterate{what}"


def _held_torques(nlp: CollocationNLP, problem: Problem, frac: np.ndarray, resume: Resume | None
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """The knots on [0, hold] (indices) and the earlier plan's torque there (K, 6) [N m]."""
    if resume is None or resume.hold <= 0:
        return None
    n0 = nlp.layout.intervals[0]
    tk = np.concatenate([[0.0], np.cumsum(frac[:n0])]) * problem.phases[0].duration_max
    idx = np.flatnonzero(tk <= resume.hold * (1.0 + 1e-9))
    return idx, resume.stored.torque(resume.at + tk[idx])


def _backend_label(name: str) -> str:
    return {"ipopt": "Ipopt"}.get(name, name)


def _timeout(last: Plan | None, stats: SolverStats) -> Plan:
    if last is None:
        return Plan(status="timeout", reason=_OUT_OF_TIME, solver=stats)
    return dataclasses.replace(last, status="timeout", reason=_OUT_OF_TIME, solver=stats)


def _refine(intervals: list[int], fracs: list[np.ndarray], bad: np.ndarray, factor: int, cap: int
            ) -> tuple[list[int], list[np.ndarray]]:
    """Split the flagged intervals into ``factor`` equal parts (per phase, up to ``cap``)."""
    out_n, out_f = [], []
    i = 0
    for n, f in zip(intervals, fracs):
        b = bad[i:i + n]
        i += n
        nf = []
        for fi, bi in zip(f, b):
            nf.extend([fi / factor] * factor if bi else [fi])
        if len(nf) > cap:
            nf = list(f)
        out_n.append(len(nf))
        out_f.append(np.array(nf))
    return out_n, out_f


def _separation_guess(ph, q0: np.ndarray, w0: np.ndarray, T: float, pts: np.ndarray,
                      still: Callable[[np.ndarray], np.ndarray] | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A push (from rest to the release speed along x) or a stop (from the release twist to
    rest) at constant acceleration over T at local times pts: states (M, 12), twist rates (M,
    6), the end pose and end twist. ``still`` : the rows (k, 6) of the leg matrix at a pose of
    the legs that must be still at the release (a shorted drive's: its back-EMF torque would
    keep the push from fading out there, see :meth:`Planner._still_at_release`), or None: the
    push releases at the nearest twist that keeps them still by a lateral velocity (the
    release leaves v_y, v_z free), else along x."""
    v0 = np.asarray(w0[0:3], float)
    v1 = np.zeros(3)
    if ph.end_velocity_lb is not None:
        v1[0] = float(ph.end_velocity_lb[0])
        for _ in range(3 if still is not None else 0):  # the end pose moves with the lateral velocity
            rows = still(np.concatenate([q0[0:3] + 0.5 * (v0 + v1) * T, q0[3:6]]))[:, 0:3]
            v1[1:3] = np.linalg.lstsq(rows[:, 1:3], -rows[:, 0] * v1[0], rcond=None)[0]
    acc = (v1 - v0) / T
    X = np.zeros((len(pts), 12))
    X[:, 0:6] = q0
    X[:, 0:3] = q0[0:3] + v0 * pts[:, None] + 0.5 * acc * pts[:, None] ** 2
    X[:, 6:9] = v0 + acc * pts[:, None]
    A = np.zeros((len(pts), 6))
    A[:, 0:3] = acc
    q_end = q0.copy()
    q_end[0:3] = q0[0:3] + v0 * T + 0.5 * acc * T ** 2
    return X, A, q_end, np.concatenate([v1, np.zeros(3)])


def _guess_function() -> dict[str, ca.Function]:
    """Cubic Hermite pose path from (q0, qdot0) to (qg, 0) over T: states and twist rates."""
    q0, qd0, qg = ca.SX.sym("q0", 6), ca.SX.sym("qd0", 6), ca.SX.sym("qg", 6)
    T, t = ca.SX.sym("T"), ca.SX.sym("t")
    s = t / T
    h00, h10, h01 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s, -2 * s ** 3 + 3 * s ** 2
    q = h00 * q0 + h10 * T * qd0 + h01 * qg
    qd = ca.jacobian(q, t)
    qdd = ca.jacobian(qd, t)
    E = kin.euler_rate_matrix(q[3:6])
    om = ca.mtimes(E, qd[3:6])
    om_d = ca.jacobian(om, t)
    x = ca.vertcat(q, qd[0:3], om)
    a = ca.vertcat(qdd[0:3], om_d)
    f = ca.Function("guess_path", [q0, qd0, qg, T, t], [x, a])
    w = ca.SX.sym("w", 6)
    qq = ca.SX.sym("q", 6)
    return {"path": f, "pose_rate": ca.Function("pose_rate", [qq, w], [kin.pose_rate(qq, w)])}


def _base_fields(nlp: CollocationNLP, problem: Problem, v: np.ndarray, t: np.ndarray, X: np.ndarray
                 ) -> dict[str, Any]:
    """A floating base's part of a plan from the decision vector v: the relative states x (Np,
    12), B's pose and twist in I and the stack's figures (:func:`planner.verify.base_motion`)."""
    L = nlp.layout
    d = L.points_per_interval
    H = L.momentum(v)[np.maximum(np.arange(L.n_points) - 1, 0) // d]  # each point's interval's copy
    payload = ver.problem_samples(problem, L.point_phase())[0]
    out = ver.base_motion(problem.params, problem.base, t, X[:, :12], X[:, 12:15], H, payload, L.point_phase())
    return {"x": X[:, :12], **out}


@functools.lru_cache(maxsize=8)
def _floating_guess_function(params: Params, settings: Settings) -> ca.Function:
    """A floating base's guess at a point: (x (15), a, payload, momentum (3), base parameters)
    -> (the rate of B's attitude (3,), the torques (6,) of the momentum form's inverse dynamics:
    its residual is affine in them)."""
    x, a, tau = ca.SX.sym("x", 15), ca.SX.sym("a", 6), ca.SX.sym("tau", 6)
    pl, hm, bp = ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("momentum", 3), ca.SX.sym("base", BASE_PARAMETERS)
    xdot, r, _, _ = floating_point_function(params, settings, ())(x, a, tau, pl, hm, bp)
    torque = ca.solve(ca.jacobian(r, tau), -ca.substitute(r, tau, ca.DM.zeros(6)))
    return ca.Function("floating_guess", [x, a, pl, hm, bp], [xdot[12:15], ca.substitute(torque, tau, ca.DM.zeros(6))])
