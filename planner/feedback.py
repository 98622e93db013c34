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

Weights (Bryson's rule: 1 / (acceptable excursion)^2 per coordinate) come from the settings'
``[feedback]`` table (:meth:`Weights.from_settings`) and per request (``feedback``: ``Q`` 12
numbers, ``R`` 6 numbers). :func:`gains` gives the reply's ``gain`` (N, 6, 12) at a plan's
samples.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import casadi as ca
import numpy as np
import scipy.linalg

from models import PAYLOAD_SIZE, Params
from models import dynamics as dyn
from models import kinematics as kin

from .config import Settings

__all__ = ["Weights", "linearization", "gains", "riccati"]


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


def linearization(params: Params, payload: np.ndarray, x: np.ndarray, a: np.ndarray,
                  tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A (N, 12, 12) and B (N, 12, 6) of x_dot = f(x, tau) at the samples x (N, 12), twist
    rates a (N, 6) and torques tau (N, 6)."""
    n = len(x)
    F = _linear_parts(params).map(n)
    out = F(x.T, a.T, tau.T, np.tile(np.asarray(payload, float)[:, None], (1, n)))
    Jq, H, Rx, Rt = (np.array(o) for o in out[:4])
    A = np.empty((n, 12, 12))
    B = np.zeros((n, 12, 6))
    for k in range(n):
        Hk = H[:, 6 * k:6 * k + 6]
        A[k, 0:6] = Jq[:, 12 * k:12 * k + 12]
        A[k, 6:12] = -np.linalg.solve(Hk, Rx[:, 12 * k:12 * k + 12])
        B[k, 6:12] = -np.linalg.solve(Hk, Rt[:, 6 * k:6 * k + 6])
    return A, B


def _riccati_rate(P, A, B, Rinv, Q):
    PB = P @ B
    return -(A.T @ P + P @ A - PB @ Rinv @ PB.T + Q)


def _steps(h: float, A: np.ndarray, B: np.ndarray, Rinv: np.ndarray, P: np.ndarray, Q: np.ndarray,
           step: float) -> int:
    """RK4 substeps for an interval of length h [s]: the fastest rate of the Riccati equation
    (the open-loop rates, the closed loop's at P, and sqrt(|Q| |B R^-1 B^T|), its rate from
    P = 0) times a substep at most ``step``."""
    BRB = B @ Rinv @ B.T
    scale = np.linalg.norm(A, 2) + np.linalg.norm(BRB @ P, 2) + math.sqrt(np.linalg.norm(Q, 2) * np.linalg.norm(BRB, 2))
    return max(1, math.ceil(h * scale / step))


def gains(params: Params, payload: np.ndarray, t: np.ndarray, x: np.ndarray, a: np.ndarray,
          tau: np.ndarray, weights: Weights, step: float = 0.25) -> np.ndarray:
    """Gains K (N, 6, 12) at the sample times t (N,) of a plan (states x (N, 12), twist rates a
    (N, 6), torques tau (N, 6)) [N m per unit of state error]; ``step``: RK4 substep times the
    fastest rate (settings ``[feedback] rk4_step``)."""
    A, B = linearization(params, payload, x, a, tau)
    Q = np.diag(np.asarray(weights.Q, float))
    R = np.diag(np.asarray(weights.R, float))
    # Terminal cost: the stationary solution at the end (the gain that holds it at rest).
    P_end = scipy.linalg.solve_continuous_are(A[-1], B[-1], Q, R)
    return riccati(np.asarray(t, float), A, B, Q, R, P_end, step)


def riccati(t: np.ndarray, A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
            P_end: np.ndarray, step: float = 0.25) -> np.ndarray:
    """Gains K = R^-1 B^T P (N, 6, 12) of the Riccati equation integrated backwards from
    P(t[-1]) = P_end (12, 12), with A (N, 12, 12) and B (N, 12, 6) linear between the samples
    t (N,) [s] (RK4, each substep at most ``step`` over the fastest rate)."""
    Rinv = np.linalg.inv(R)
    P = np.asarray(P_end, float)
    K = np.empty((len(t), B.shape[2], A.shape[1]))
    K[-1] = Rinv @ B[-1].T @ P
    for k in range(len(t) - 2, -1, -1):
        P = _rk4_backward(P, A[k + 1], B[k + 1], A[k], B[k], Rinv, Q, float(t[k + 1] - t[k]), step)
        K[k] = Rinv @ B[k].T @ P
    return K


def _rk4_backward(P, A1, B1, A0, B0, Rinv, Q, h, step):
    """P at the start of an interval of length h from P at its end, A and B linear in between."""
    if h <= 0:
        return P
    n = _steps(h, 0.5 * (A0 + A1), 0.5 * (B0 + B1), Rinv, P, Q, step)
    dt = h / n
    for i in range(n):
        s1 = 1.0 - i / n  # interval fraction at the substep's end (integrating backwards)

        def AB(s):
            return A0 + s * (A1 - A0), B0 + s * (B1 - B0)

        Aa, Ba = AB(s1)
        Am, Bm = AB(s1 - 0.5 / n)
        Ae, Be = AB(s1 - 1.0 / n)
        k1 = _riccati_rate(P, Aa, Ba, Rinv, Q)
        k2 = _riccati_rate(P - 0.5 * dt * k1, Am, Bm, Rinv, Q)
        k3 = _riccati_rate(P - 0.5 * dt * k2, Am, Bm, Rinv, Q)
        k4 = _riccati_rate(P - dt * k3, Ae, Be, Rinv, Q)
        P = P - dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        P = 0.5 * (P + P.T)
    return P
