"""Time-varying LQR gains along a plan, for flying it in closed loop.

The flight computer commands ``tau_cmd(t) = tau(t) - K(t) e(t)`` with ``e = (q_meas - q(t),
w_meas - w(t))`` (12,): the 6 pose coordinates differenced one by one [m, rad], then the twist
(v, omega) in B [m/s, rad/s]. ``K`` (6, 12) comes from the backward Riccati equation

    -dP/dt = A^T P + P A - P B R^-1 B^T P + Q,     K = R^-1 B^T P,

on the model's linearization about the plan, x_dot = f(x, tau), A = df/dx, B = df/dtau. The
linearization uses the implicit Newton-Euler residual r(q, w, w_dot, tau) = 0 of
:func:`models.dynamics.dynamics_residual` (no symbolic matrix inverse): with H = dr/dw_dot,
dw_dot = -H^-1 (r_x dx + r_tau dtau). The terminal cost is the stationary solution at the
plan's end (the algebraic Riccati equation of the end linearization, by scipy), so the last
gain is the one that holds the vehicle at rest after the plan ends.

With a floating base the gains stay on the relative state e (12,) (what the encoders measure)
and are designed on the two-body linearization: the residual is the momentum form's
(:func:`models.two_body.momentum_form`), B's twist implied by the stack's angular momentum, which
the drives' corrections (internal forces) cannot change; so a state error is taken at the plan's
momentum, with B's attitude (which only turns that momentum into B axes) at the plan's.

Weights (Bryson's rule: 1 / (acceptable excursion)^2 per coordinate) come from the settings'
``[feedback]`` table (:meth:`Weights.from_settings`) and per request (``feedback``: ``Q`` 12
numbers, ``R`` 6 numbers, within the request schema's physical ranges). :func:`gains` gives the
reply's ``gain`` (N, 6, 12) at a plan's samples. The design depends on the ratio of Q to R
only, so both are scaled by one factor to order one before any Riccati solve; a stationary
design that does not exist or does not stabilize (scipy's solver failing, a closed loop with
a pole in the right half-plane) is :class:`GainDesignError`, an
:class:`~planner.errors.InvalidRequest` naming ``feedback``. ``deadline`` (time.monotonic) stops
the design with :class:`~planner.errors.Timeout` between its chunks of work.

With failed drives (``faults``) the inputs are the drives left: B's column of a free, shorted or
locked drive is zero, so its row of every gain is zero; the faults' laws are in the dynamics
(a shorted drive's -drive_damping alpha_dot_i in A; a locked leg's reaction solved with the
twist rate from the equations of motion and Lddot_i = 0, as :func:`planner.simulate.fault_dynamics`
does). At rest such a linearization has modes no drive left reaches (the free or shorted
leg's own motion, the locked leg's held direction: exactly uncontrollable, a double
integrator at zero), where the algebraic Riccati equation has no stabilizing solution: it is
solved on the controllable subspace (:func:`stationary_cost`; A-invariant, so the reduced
equation is exact), the uncontrollable directions left unweighted in the terminal cost. On a
floating base the faults' laws enter the momentum form's residual as they enter the fixed base's.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time

import casadi as ca
import numpy as np
import scipy.linalg
import scipy.linalg.lapack

from models import BASE_SIZE, PAYLOAD_SIZE, Params
from models import dynamics as dyn
from models import kinematics as kin
from models import two_body as tb

from .collocation import drive_torque
from .config import Settings
from .errors import InvalidRequest, Timeout
from .jit import Loaded, jit_mode
from .problem import Faults

__all__ = ["Weights", "GainDesignError", "linearization", "gains", "riccati", "stationary_cost"]

# Substeps (or samples) of the Riccati integration and of the linearization computed at once
# between two looks at the deadline: a few MB of 24 x 24 matrices, tens of milliseconds.
_CHUNK = 2048
# The linearization's Functions as settings ``simulation.jit`` allows (compiled, mapped over the samples).
_COMPILED = Loaded()
# A Schur basis of the stable subspace whose first block has a condition number above this is
# left to scipy's solver (balanced QZ): 1/sqrt(eps), where the basis' P loses half its digits.
_SCHUR_CONDITION = 1.0 / math.sqrt(np.finfo(float).eps)
# LAPACK's dgesv called directly: a twelfth of numpy.linalg.solve's call overhead, in a loop of a
# few hundred 12 x 12 solves.
_gesv = scipy.linalg.lapack.dgesv


def _loaded(key: tuple, build, settings: Settings | None) -> ca.Function:
    """The Function ``build()`` of ``key``, compiled as settings ``simulation.jit`` allows
    (interpreted without settings)."""
    if settings is None:
        return build()
    return _COMPILED.get(key, build, settings, jit_mode(settings["simulation"]["jit"]))


class GainDesignError(InvalidRequest):
    """No stabilizing gains exist for the weights on this plan (``field`` "feedback")."""

    def __init__(self, message: str):
        super().__init__(message, "feedback")


def _check_deadline(deadline: float, what: str) -> None:
    if time.monotonic() > deadline:
        raise Timeout(f"the wall-clock budget ran out while designing the feedback gains ({what})")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Weights:
    """LQR weights: Q (12,) on the state error [1/m^2, 1/rad^2, 1/(m/s)^2, 1/(rad/s)^2],
    R (6,) on the torque correction [1/(N m)^2]."""

    Q: tuple[float, ...]
    R: tuple[float, ...]

    def __post_init__(self) -> None:
        for name, v, n in (("Q", self.Q, 12), ("R", self.R, 6)):
            a = np.asarray(v, float)
            if a.shape != (n,) or not np.all(np.isfinite(a)):
                raise ValueError(f"feedback.{name}: {n} finite numbers expected, got {v!r}")
        if np.any(np.asarray(self.Q) < 0) or np.any(np.asarray(self.R) <= 0):
            raise ValueError("feedback weights: Q must be >= 0 and R > 0")

    @classmethod
    def from_settings(cls, settings: Settings, Q=None, R=None) -> "Weights":
        """Bryson's weights of the settings' ``[feedback]`` acceptable errors, with a request's
        ``Q`` (12,) and ``R`` (6,) replacing them where given."""
        f = settings["feedback"]
        err = [f["position"]] * 3 + [f["angle"]] * 3 + [f["velocity"]] * 3 + [f["angular_velocity"]] * 3
        q = tuple(1.0 / e ** 2 for e in err) if Q is None else tuple(float(v) for v in Q)
        r = (1.0 / f["torque"] ** 2,) * 6 if R is None else tuple(float(v) for v in R)
        return cls(Q=q, R=r)


@functools.lru_cache(maxsize=8)
def _linear_parts(params: Params) -> ca.Function:
    x, a, tau = ca.SX.sym("x", 12), ca.SX.sym("a", 6), ca.SX.sym("tau", 6)
    pl = ca.SX.sym("payload", PAYLOAD_SIZE)
    q, w = x[0:6], x[6:12]
    r = dyn.dynamics_residual(params, q, w, a, tau, ca.DM.zeros(6), pl)
    qd = kin.pose_rate(q, w)
    return ca.Function("linear_parts", [x, a, tau, pl],
                       [ca.jacobian(qd, x), ca.jacobian(r, a), ca.jacobian(r, x), ca.jacobian(r, tau), r],
                       ["x", "a", "tau", "payload"], ["dqd_dx", "H", "r_x", "r_tau", "r"])


@functools.lru_cache(maxsize=8)
def _two_body_linear_parts(params: Params) -> ca.Function:
    """:func:`_linear_parts` of the momentum form (a floating base), at B's attitude and the
    stack's angular momentum in I, both held."""
    x, a, tau = ca.SX.sym("x", 12), ca.SX.sym("a", 6), ca.SX.sym("tau", 6)
    pl, att, hm, b = (ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("attitude", 3), ca.SX.sym("momentum", 3),
                      ca.SX.sym("base", BASE_SIZE))
    q, w = x[0:6], x[6:12]
    h = ca.vertcat(ca.DM.zeros(3), ca.mtimes(kin.rotation(att).T, hm))
    r = tb.momentum_form(params, q, w, a, h, tau, pl, b)[0]
    qd = kin.pose_rate(q, w)
    return ca.Function("two_body_linear_parts", [x, a, tau, pl, att, hm, b],
                       [ca.jacobian(qd, x), ca.jacobian(r, a), ca.jacobian(r, x), ca.jacobian(r, tau), r],
                       ["x", "a", "tau", "payload", "attitude", "momentum", "base"],
                       ["dqd_dx", "H", "r_x", "r_tau", "r"])


@functools.lru_cache(maxsize=8)
def _fault_parts(params: Params, floating: bool = False) -> ca.Function:
    """The implicit equations e(x, z, u) = 0 of the motion with failed drives, z = (a, r): the
    Newton-Euler residual under :func:`drive_torque` (reactions lock * r) and, per leg,
    lock Lddot / lambda + (1 - lock) r; their Jacobians in x, z and the commands u. ``floating``:
    the residual is the momentum form's (a floating base, as :func:`_two_body_linear_parts`, three
    more inputs: attitude, momentum, base); the lock rows are the same relative kinematics."""
    x, a, u, r = ca.SX.sym("x", 12), ca.SX.sym("a", 6), ca.SX.sym("u", 6), ca.SX.sym("r", 6)
    pl, damping, lock = ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("damping", 6), ca.SX.sym("lock", 6)
    q, w = x[0:6], x[6:12]
    tau = drive_torque(params, x, u, damping, lock * r)
    if floating:
        extra = [ca.SX.sym("attitude", 3), ca.SX.sym("momentum", 3), ca.SX.sym("base", BASE_SIZE)]
        h = ca.vertcat(ca.DM.zeros(3), ca.mtimes(kin.rotation(extra[0]).T, extra[1]))
        res = tb.momentum_form(params, q, w, a, h, tau, pl, extra[2])[0]
    else:
        extra = []
        res = dyn.dynamics_residual(params, q, w, a, tau, ca.DM.zeros(6), pl)
    e = ca.vertcat(res, lock * kin.leg_accelerations(params, q, w, a) / params.lam + (1 - lock) * r)
    z = ca.vertcat(a, r)
    return ca.Function("fault_parts", [x, a, u, r, pl, damping, lock, *extra],
                       [ca.jacobian(kin.pose_rate(q, w), x), ca.jacobian(e, z), ca.jacobian(e, x), ca.jacobian(e, u), e],
                       ["x", "a", "u", "r", "payload", "damping", "lock", *(["attitude", "momentum", "base"] if floating else [])],
                       ["dqd_dx", "e_z", "e_x", "e_u", "e"])


def _fault_linearization(params: Params, payload: np.ndarray, x: np.ndarray, a: np.ndarray, tau: np.ndarray,
                         faults: Faults, base_args: list, settings: Settings | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`linearization` with failed drives: tau (N, 6) the torque each drive gives (the
    commands of the drives left, a locked drive's reaction); ``base_args`` a floating base's
    inputs (attitude (3, N), momentum (3, N), base (10, N); empty: B inertial). The twist rate
    and the reactions are those the equations give at each sample (one exact Newton step from
    the plan's: e is affine in them), so that this is the linearization of the motion with the
    faults at the plan's states, whatever the collocation's own error in a."""
    n = len(x)
    pl = np.asarray(payload, float)
    cmd, lock = faults.commanded, faults.locked
    u = np.where(cmd[None, :], tau, 0.0)
    r = np.where(lock[None, :], tau, 0.0)
    rep = (lambda v: np.tile(np.asarray(v, float)[:, None], (1, n)))
    floating = bool(base_args)
    F = _loaded(("fault_parts", params, floating), lambda: _fault_parts(params, floating), settings).map(n)
    fixed = (pl.T if pl.ndim == 2 else rep(pl), rep(faults.damping(params)), rep(lock.astype(float)), *base_args)
    out = F(x.T, a.T, u.T, r.T, *fixed)
    Ez, e = np.array(out[1]), np.array(out[4])
    z = np.stack([np.concatenate([a[k], r[k]]) - np.linalg.solve(Ez[:, 12 * k:12 * k + 12], e[:, k])
                  for k in range(n)])
    Jq, Ez, Ex, Eu, _ = (np.array(o) for o in F(x.T, z[:, 0:6].T, u.T, z[:, 6:12].T, *fixed))
    A = np.empty((n, 12, 12))
    B = np.zeros((n, 12, 6))
    for k in range(n):
        Ezk = Ez[:, 12 * k:12 * k + 12]
        A[k, 0:6] = Jq[:, 12 * k:12 * k + 12]
        A[k, 6:12] = -np.linalg.solve(Ezk, Ex[:, 12 * k:12 * k + 12])[0:6]
        B[k, 6:12] = -np.linalg.solve(Ezk, Eu[:, 6 * k:6 * k + 6])[0:6] * cmd[None, :]
    return A, B


def linearization(params: Params, payload: np.ndarray, x: np.ndarray, a: np.ndarray,
                  tau: np.ndarray, base: np.ndarray | None = None, attitude: np.ndarray | None = None,
                  momentum: np.ndarray | None = None, faults: Faults = Faults(),
                  deadline: float = math.inf, settings: Settings | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A (N, 12, 12) and B (N, 12, 6) of x_dot = f(x, tau) at the samples x (N, 12), twist
    rates a (N, 6) and torques tau (N, 6), for a payload (10,) or one per sample (N, 10) (a
    separation carries it in its push phase only).

    A floating base (module docstring): ``base`` its 10-vector (:meth:`models.Base.vector`),
    ``attitude`` (N, 3) B's angles in I and ``momentum`` (N, 3) the stack's angular momentum in I
    [N m s] at the samples (a plan's ``base_pose[:, 3:6]`` and :meth:`Plan.base_momentum`). With
    ``faults`` the inputs are the drives left (B's other columns zero) and the faults' laws are
    in f (module docstring), with or without a base.
    ``deadline`` (time.monotonic): :class:`~planner.errors.Timeout` past it, between chunks.
    ``settings``: the Functions are compiled as its ``simulation.jit`` allows (None: interpreted;
    the same figures to round-off)."""
    n = len(x)
    base_args = [] if base is None else [np.asarray(attitude, float).T, np.asarray(momentum, float).T,
                                         np.tile(np.asarray(base, float)[:, None], (1, n))]
    if faults:
        return _fault_linearization(params, payload, x, a, tau, faults, base_args, settings)
    pl = np.asarray(payload, float)
    pl = pl if pl.ndim == 2 else np.tile(pl[None, :], (n, 1))
    A = np.empty((n, 12, 12))
    B = np.zeros((n, 12, 6))
    for i0 in range(0, n, _CHUNK):
        _check_deadline(deadline, "the linearization")
        s = slice(i0, min(i0 + _CHUNK, n))
        m = s.stop - s.start
        args = [x[s].T, a[s].T, tau[s].T, pl[s].T]
        if base is None:
            F = _loaded(("linear_parts", params), lambda: _linear_parts(params), settings).map(m)
        else:
            F = _loaded(("two_body_linear_parts", params), lambda: _two_body_linear_parts(params), settings).map(m)
            args += [np.asarray(attitude, float)[s].T, np.asarray(momentum, float)[s].T,
                     np.tile(np.asarray(base, float)[:, None], (1, m))]
        Jq, H, Rx, Rt = (np.array(o) for o in F(*args)[:4])

        def per_sample(M: np.ndarray, cols: int) -> np.ndarray:  # (6 or 12, m cols) -> (m, rows, cols)
            return M.reshape(M.shape[0], m, cols).transpose(1, 0, 2)

        Hk = per_sample(H, 6)
        A[s, 0:6] = per_sample(Jq, 12)
        A[s, 6:12] = -np.linalg.solve(Hk, per_sample(Rx, 12))
        B[s, 6:12] = -np.linalg.solve(Hk, per_sample(Rt, 6))
    return A, B


def gains(params: Params, payload: np.ndarray, t: np.ndarray, x: np.ndarray, a: np.ndarray,
          tau: np.ndarray, weights: Weights, step: float = 4.0, max_pole: float = math.inf,
          base: np.ndarray | None = None, attitude: np.ndarray | None = None,
          momentum: np.ndarray | None = None, faults: Faults = Faults(), rank_tolerance: float = 0.0,
          deadline: float = math.inf, settings: Settings | None = None) -> np.ndarray:
    """Gains K (N, 6, 12) at the sample times t (N,) of a plan (states x (N, 12), twist rates a
    (N, 6), torques tau (N, 6); payload (10,) or (N, 10)) [N m per unit of state error];
    ``step``: the time constants a substep of the Riccati integration spans at most (settings
    ``[feedback] substep``).

    ``max_pole`` [rad/s]: the fastest closed-loop pole the gains may give (the loop's bandwidth,
    bounded by the rate the flight computer applies them at). The stationary designs at the
    plan's first, middle and last samples are checked against it, and where one is faster the
    torque weight R is raised by (fastest / max_pole)^2 (a pole of the LQR goes about as
    R^-1/2), then checked again; so a light vehicle does not get a bandwidth its loop rate
    cannot hold, whatever the weights. ``base``, ``attitude``, ``momentum``: a floating base, as
    for :func:`linearization` (the gains still act on the relative state).

    faults : the failed drives (their rows of K zero, their laws in the dynamics);
    ``rank_tolerance`` : with faults, the stationary designs are :func:`stationary_cost`'s on
    the controllable subspace (settings ``[faults] rank_tolerance``; 0: the plain algebraic
    Riccati equation). ``settings``: the linearization compiled as its ``simulation.jit``
    allows (:func:`linearization`).

    Raises
    ------
    GainDesignError
        A stationary design that does not exist or does not stabilize (module docstring).
    planner.errors.Timeout
        Past ``deadline`` (time.monotonic), checked between chunks of the work.
    """
    A, B = linearization(params, payload, x, a, tau, base, attitude, momentum, faults, deadline=deadline,
                         settings=settings)
    rank_tolerance = rank_tolerance if faults else 0.0  # six healthy drives reach every mode
    q, r = np.asarray(weights.Q, float), np.asarray(weights.R, float)
    # Only Q relative to R shapes the gains (P scales with both, R^-1 B^T P not): scale both to
    # order one so that the Riccati solvers see no weight near the float range's ends.
    c = 1.0 / math.sqrt(max(float(q.max()), np.finfo(float).tiny) * float(r.max()))
    Q, R = np.diag(q * c), np.diag(r * c)
    probes = sorted({0, len(t) // 2, len(t) - 1})
    P_end = None
    for _ in range(3):
        _check_deadline(deadline, "the bandwidth check")
        designs = {k: _stationary(A[k], B[k], Q, R, rank_tolerance) for k in probes}
        fastest = max(d[1] for d in designs.values())
        if fastest <= max_pole * (1 + 1e-3):
            P_end = designs[len(t) - 1][0]  # the last probe's, with this R: the terminal cost
            break
        R = R * (fastest / max_pole) ** 2
    # Terminal cost: the stationary solution at the end (the gain that holds it at rest).
    if P_end is None:
        P_end = _stationary(A[-1], B[-1], Q, R, rank_tolerance)[0]
    return riccati(np.asarray(t, float), A, B, Q, R, P_end, step, deadline=deadline)


def stationary_cost(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, rank_tolerance: float = 0.0
                    ) -> np.ndarray:
    """P (12, 12) of the algebraic Riccati equation of (A, B, Q, R) on the controllable subspace
    (:func:`_stationary`'s P)."""
    return _stationary(A, B, Q, R, rank_tolerance)[0]


def _controllable_basis(A: np.ndarray, B: np.ndarray, rank_tolerance: float) -> np.ndarray | None:
    """An orthonormal basis T (12, r) of the controllable subspace of (A, B): the left singular
    vectors of [B, Ab B, ..., Ab^11 B] (Ab = A / |A|, so that round-off stays relative) whose
    singular values exceed ``rank_tolerance`` times the largest; None when it is everything."""
    Ab = A / max(np.linalg.norm(A, 2), np.finfo(float).tiny)
    blocks, M = [], B
    for _ in range(len(A)):
        blocks.append(M)
        M = Ab @ M
    U, sv, _ = np.linalg.svd(np.hstack(blocks))
    T = U[:, sv > rank_tolerance * sv[0]]
    return None if T.shape[1] == len(A) else T


def _stationary(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, rank_tolerance: float = 0.0
                ) -> tuple[np.ndarray, float]:
    """The stabilizing solution P (12, 12) of the algebraic Riccati equation of (A, B) with Q, R
    and the |largest closed-loop eigenvalue| [rad/s] of its LQR; :class:`GainDesignError` when
    none exists (scipy's solver fails, or its answer leaves a pole in the right half-plane).

    With ``rank_tolerance`` > 0 (failed drives) the equation is solved on the controllable
    subspace T (:func:`_controllable_basis`; A-invariant, so P = T P_c T^T with P_c the solution
    for (T^T A T, T^T B, T^T Q T) is exact there) and zero on the directions no input reaches
    (whose cost the gains cannot change); the poles are the controllable ones (the others no
    gain moves)."""
    T = _controllable_basis(A, B, rank_tolerance) if rank_tolerance > 0 else None
    Ar, Br, Qr = (A, B, Q) if T is None else (T.T @ A @ T, T.T @ B, T.T @ Q @ T)
    try:
        P = _schur_care(Ar, Br, Qr, R)
        if P is None:
            P = scipy.linalg.solve_continuous_are(Ar, Br, Qr, R)
        ev = np.linalg.eigvals(Ar - Br @ np.linalg.solve(R, Br.T @ P))
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise GainDesignError(f"no stabilizing feedback gains exist for these weights on this plan (the "
                              f"Riccati equation has no stabilizing solution: {exc})") from None
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(ev)) and float(ev.real.max()) < 0):
        raise GainDesignError("no stabilizing feedback gains exist for these weights on this plan (the Riccati "
                              "solution leaves the closed loop unstable)")
    return (P if T is None else T @ P @ T.T), float(np.max(np.abs(ev)))


def _schur_care(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray | None:
    """The stabilizing solution P (n, n) of the algebraic Riccati equation from the ordered real
    Schur form of its Hamiltonian (Laub's method: P = U21 U11^-1 of the stable invariant
    subspace [U11; U21]), a fifth of the time of scipy's balanced QZ on these 24 x 24 systems and
    equal to it to about 1e-11 relative; None (scipy's solver decides) when the Hamiltonian has
    not n stable eigenvalues or the basis is ill-conditioned (:data:`_SCHUR_CONDITION`)."""
    n = len(A)
    H = np.block([[A, -B @ np.linalg.solve(R, B.T)], [-Q, -A.T]])
    if not np.all(np.isfinite(H)):
        return None
    _, Z, stable = scipy.linalg.schur(H, sort="lhp")
    U11, U21 = Z[:n, :n], Z[n:, :n]
    if stable != n or np.linalg.cond(U11) > _SCHUR_CONDITION:
        return None
    P = np.linalg.solve(U11.T, U21.T).T
    return 0.5 * (P + P.T)


def riccati(t: np.ndarray, A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
            P_end: np.ndarray, step: float = 4.0, *, deadline: float = math.inf) -> np.ndarray:
    """Gains K = R^-1 B^T P (N, 6, 12) of the Riccati equation integrated backwards from
    P(t[-1]) = P_end (12, 12), with A (N, 12, 12) and B (N, 12, 6) linear between the samples
    t (N,) [s].

    Each interval is cut into substeps spanning at most ``step`` time constants of the fastest
    mode of the Hamiltonian H = [[A, -S], [-Q, -A^T]] (S = B R^-1 B^T) at its middle, A and B
    taken at each substep's middle; over a substep of length d the Riccati solution is exact
    for those A, B: [X; Y] = expm(-H d) [I; P], P <- Y X^-1 (Radon's lemma). Fast closed-loop
    modes (heavy weights) cost no more substeps than ``step`` allows: no stiffness limit.
    The substeps' exponentials are computed a chunk at a time, backwards, with a look at
    ``deadline`` (time.monotonic; :class:`~planner.errors.Timeout` past it) before each chunk.
    """
    t = np.asarray(t, float)
    Rinv = np.linalg.inv(R)
    n = A.shape[1]
    h = np.diff(t)
    rate = np.empty(len(h))
    for i0 in range(0, len(h), _CHUNK):
        _check_deadline(deadline, "the Riccati substeps")
        s = slice(i0, min(i0 + _CHUNK, len(h)))
        Am, Bm = 0.5 * (A[s] + A[s.start + 1:s.stop + 1]), 0.5 * (B[s] + B[s.start + 1:s.stop + 1])
        rate[s] = np.abs(np.linalg.eigvals(_hamiltonian(Am, Bm, Rinv, Q))).max(axis=1)
    m = np.where(h > 0, np.maximum(1, np.ceil(h * rate / step)), 0).astype(int)
    k_of = np.repeat(np.arange(len(h)), m)  # the interval of each substep, in time order
    i_of = np.concatenate([np.arange(mk) for mk in m]) if m.sum() else np.zeros(0, int)
    P = np.asarray(P_end, float)
    K = np.empty((len(t), B.shape[2], n))
    K[-1] = Rinv @ B[-1].T @ P
    ends = np.cumsum(m)  # substeps of intervals 0..k end at ends[k]
    j = len(k_of)
    M, first = np.zeros((0, 2 * n, 2 * n)), j  # the exponentials of substeps first .. first + len(M) - 1
    for k in range(len(h) - 1, -1, -1):
        while j > ends[k] - m[k]:  # this interval's substeps, backwards
            j -= 1
            if j < first:  # the next chunk of exponentials, backwards from j
                _check_deadline(deadline, "the Riccati integration")
                first = max(0, j + 1 - _CHUNK)
                kk, ii = k_of[first:j + 1], i_of[first:j + 1]
                frac = ((ii + 0.5) / np.maximum(m[kk], 1))[:, None, None]
                As = A[kk] + frac * (A[kk + 1] - A[kk])
                Bs = B[kk] + frac * (B[kk + 1] - B[kk])
                M = _expm(-_hamiltonian(As, Bs, Rinv, Q) * (h[kk] / np.maximum(m[kk], 1))[:, None, None])
            Mj = M[j - first]
            W = Mj[:, :n] + Mj[:, n:] @ P  # [X; Y], one product
            _, _, P, info = _gesv(W[:n].T, W[n:].T)  # (Y X^-1)^T = Y X^-1: P is symmetric
            if info != 0:
                raise np.linalg.LinAlgError(f"the Riccati substep's X is singular (LAPACK gesv info {info})")
            P = 0.5 * (P + P.T)
        K[k] = Rinv @ B[k].T @ P
    return K


def _hamiltonian(A: np.ndarray, B: np.ndarray, Rinv: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """[[A, -B R^-1 B^T], [-Q, -A^T]] (..., 24, 24) of A (..., 12, 12), B (..., 12, 6)."""
    S = B @ Rinv @ np.swapaxes(B, -1, -2)
    Qb = np.broadcast_to(Q, A.shape)
    return np.concatenate([np.concatenate([A, -S], axis=-1),
                           np.concatenate([-Qb, -np.swapaxes(A, -1, -2)], axis=-1)], axis=-2)


# 1/k! for k = 0..12: the Taylor coefficients of :func:`_expm`.
_TAYLOR = tuple(1.0 / math.factorial(k) for k in range(13))


def _expm(Ms: np.ndarray) -> np.ndarray:
    """Matrix exponentials of a stack (K, n, n): scaling and squaring with a degree-12 Taylor
    polynomial of the matrices scaled to 1-norm <= 1/2 (truncation 0.5^13 / 13! < 2e-14),
    evaluated by Paterson-Stockmeyer in powers of X^4: 5 stacked products where term by term
    takes 12 (the same polynomial; the sums differ in round-off only)."""
    if len(Ms) == 0:
        return Ms.copy()
    norm = np.abs(Ms).sum(axis=-2).max()
    sq = max(0, math.ceil(math.log2(max(norm, 1e-300) / 0.5)))
    X = Ms / 2.0 ** sq
    I = np.eye(Ms.shape[-1])
    X2 = X @ X
    X3 = X2 @ X
    X4 = X2 @ X2
    c = _TAYLOR

    def block(j: int) -> np.ndarray:  # c[4j] I + c[4j+1] X + c[4j+2] X^2 + c[4j+3] X^3
        return c[4 * j] * I + c[4 * j + 1] * X + c[4 * j + 2] * X2 + c[4 * j + 3] * X3

    E = block(0) + X4 @ (block(1) + X4 @ (block(2) + c[12] * X4))
    for _ in range(sq):
        E = E @ E
    return E
