"""Independent numpy reference of the mechanism between two free bodies (no casadi, no models/).

Written from first principles in the inertial frame I, to check models/two_body.py against:
three rigid bodies (the base B, the ring, the payload latched to the ring: no composite body),
each with its Newton-Euler equations about its own centre of mass, with rotation matrices
R_IB and R_IR; the six legs are two-force members between their joint points (base joint
a_i on B, ring joint b_i on the ring), their axial force from the screw's power balance,
f_i = (tau_i - J_in alpha_ddot_i) / lambda, with alpha_ddot_i = Lddot_i / lambda and Lddot_i
from the joint points' absolute accelerations.

models/ works in relative coordinates (the ring's pose q and twist w relative to B, B's twist
nu, all in B axes). Here they are converted to and from the absolute state by matrix calculus
on R_IR = R_IB R_BR (first and second derivatives of the matrices, angular velocities and
accelerations read off the skew parts), not by the vector transport formulas that models/
uses, so the two also check each other.

Geometry and rotations come from tests/reference.py (itself independent of models/).
"""
from __future__ import annotations

import dataclasses

import numpy as np

import reference as ref
from reference import Mechanism, Payload, cross, skew


@dataclasses.dataclass(frozen=True)
class FreeBody:
    """A rigid body: mass [kg], centre of mass in its own frame [m], inertia about it in its axes [kg m^2]."""

    mass: float
    com: tuple
    inertia: tuple

    @property
    def c(self) -> np.ndarray:
        return np.asarray(self.com, float)

    @property
    def I(self) -> np.ndarray:
        I = np.asarray(self.inertia, float)
        return np.diag(I) if I.shape == (3,) else I


@dataclasses.dataclass(frozen=True)
class State:
    """The absolute state, everything in I: B's origin r_B, R_IB, its velocity v_O and B's
    angular velocity Om; the ring centre r_c, R_IR, its velocity v_c and angular velocity W."""

    r_B: np.ndarray
    R_IB: np.ndarray
    v_O: np.ndarray
    Om: np.ndarray
    r_c: np.ndarray
    R_IR: np.ndarray
    v_c: np.ndarray
    W: np.ndarray


@dataclasses.dataclass(frozen=True)
class Accel:
    """Absolute accelerations in I: of B's origin, of B's angular velocity, of the ring centre,
    of the ring's angular velocity."""

    a_O: np.ndarray
    Om_dot: np.ndarray
    a_c: np.ndarray
    W_dot: np.ndarray

    def vector(self) -> np.ndarray:
        return np.concatenate([self.a_O, self.Om_dot, self.a_c, self.W_dot])

    @classmethod
    def of(cls, x) -> "Accel":
        x = np.asarray(x, float)
        return cls(x[0:3], x[3:6], x[6:9], x[9:12])


def vee(S: np.ndarray) -> np.ndarray:
    """The vector of the skew part of S: vee([a]x) = a."""
    A = 0.5 * (S - S.T)
    return np.array([A[2, 1], A[0, 2], A[1, 0]])


# -- relative <-> absolute, by matrix calculus ----------------------------------------------
def absolute_state(q, w, nu, R_IB=None, r_B=None) -> State:
    """The absolute state from the relative one of models/ (q, w = (v, omega) in B, nu = (V_B,
    Omega) in B axes), B at (r_B, R_IB) (default: I = B)."""
    q, w, nu = (np.asarray(x, float) for x in (q, w, nu))
    R_IB = np.eye(3) if R_IB is None else np.asarray(R_IB, float)
    r_B = np.zeros(3) if r_B is None else np.asarray(r_B, float)
    R_BR = ref.rotation(q[3:])
    dR_IB = R_IB @ skew(nu[3:])          # Omega in body axes
    dR_BR = skew(w[3:]) @ R_BR           # omega in B axes
    R_IR = R_IB @ R_BR
    dR_IR = dR_IB @ R_BR + R_IB @ dR_BR
    p = q[:3]
    return State(r_B=r_B, R_IB=R_IB, v_O=R_IB @ nu[:3], Om=vee(dR_IB @ R_IB.T),
                 r_c=r_B + R_IB @ p, R_IR=R_IR, v_c=R_IB @ nu[:3] + dR_IB @ p + R_IB @ w[:3],
                 W=vee(dR_IR @ R_IR.T))


def absolute_accelerations(q, w, wdot, nu, nu_dot, R_IB=None) -> Accel:
    """Absolute accelerations in I from the relative ones (wdot = (dv/dt, domega/dt) and
    nu_dot = d(V_B, Omega)/dt, rates of B components), by second derivatives of the matrices."""
    q, w, wdot, nu, nu_dot = (np.asarray(x, float) for x in (q, w, wdot, nu, nu_dot))
    R_IB = np.eye(3) if R_IB is None else np.asarray(R_IB, float)
    R_BR = ref.rotation(q[3:])
    S_Om, S_om = skew(nu[3:]), skew(w[3:])
    dR_IB = R_IB @ S_Om
    ddR_IB = R_IB @ (skew(nu_dot[3:]) + S_Om @ S_Om)
    dR_BR = S_om @ R_BR
    ddR_BR = (skew(wdot[3:]) + S_om @ S_om) @ R_BR
    R_IR = R_IB @ R_BR
    ddR_IR = ddR_IB @ R_BR + 2 * dR_IB @ dR_BR + R_IB @ ddR_BR
    p, v, a = q[:3], w[:3], wdot[:3]
    a_O = dR_IB @ nu[:3] + R_IB @ nu_dot[:3]
    return Accel(a_O=a_O, Om_dot=vee(ddR_IB @ R_IB.T),
                 a_c=a_O + ddR_IB @ p + 2 * dR_IB @ v + R_IB @ a, W_dot=vee(ddR_IR @ R_IR.T))


def relative_state(st: State) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, w, nu) of models/ from the absolute state."""
    R = st.R_IB
    dR_IB = skew(st.Om) @ R
    dR_IR = skew(st.W) @ st.R_IR
    R_BR = R.T @ st.R_IR
    dR_BR = dR_IB.T @ st.R_IR + R.T @ dR_IR
    d = st.r_c - st.r_B
    q = np.concatenate([R.T @ d, ref.angles_from_rotation(R_BR)])
    w = np.concatenate([dR_IB.T @ d + R.T @ (st.v_c - st.v_O), vee(dR_BR @ R_BR.T)])
    nu = np.concatenate([R.T @ st.v_O, vee(R.T @ dR_IB)])
    return q, w, nu


def relative_accelerations(st: State, acc: Accel) -> tuple[np.ndarray, np.ndarray]:
    """(wdot, nu_dot) of models/ from the absolute state and accelerations."""
    R = st.R_IB
    S_Om, S_W = skew(st.Om), skew(st.W)
    dR_IB = S_Om @ R
    ddR_IB = (skew(acc.Om_dot) + S_Om @ S_Om) @ R
    dR_IR = S_W @ st.R_IR
    ddR_IR = (skew(acc.W_dot) + S_W @ S_W) @ st.R_IR
    R_BR = R.T @ st.R_IR
    ddR_BR = ddR_IB.T @ st.R_IR + 2 * dR_IB.T @ dR_IR + R.T @ ddR_IR
    d, dd = st.r_c - st.r_B, st.v_c - st.v_O
    a_rel = ddR_IB.T @ d + 2 * dR_IB.T @ dd + R.T @ (acc.a_c - acc.a_O)
    wdot = np.concatenate([a_rel, vee(ddR_BR @ R_BR.T)])
    nu_dot = np.concatenate([dR_IB.T @ st.v_O + R.T @ acc.a_O, vee(dR_IB.T @ dR_IB + R.T @ ddR_IB)])
    return wdot, nu_dot


# -- the bodies and the legs -------------------------------------------------------------------
def _ring_bodies(mech: Mechanism, payload: Payload) -> list[FreeBody]:
    out = [FreeBody(mech.m_r, (0.0, 0.0, 0.0), tuple(mech.I_r))]
    if payload.mass > 0:
        out.append(FreeBody(payload.mass, tuple(payload.c), tuple(map(tuple, payload.I))))
    return out


def _point_acceleration(a_origin, ang_acc, ang_vel, r):
    return a_origin + cross(ang_acc, r) + cross(ang_vel, cross(ang_vel, r))


def legs(mech: Mechanism, st: State, acc: Accel | None = None):
    """Per leg (rows): unit vector u (6, 3), length L, rate Ldot and (given acc) Lddot, and the
    joint points P_i (base) and Q_i (ring) in I (6, 3)."""
    rP = mech.a @ st.R_IB.T
    rQ = mech.b @ st.R_IR.T
    P, Q = st.r_B + rP, st.r_c + rQ
    l = Q - P
    L = np.linalg.norm(l, axis=1)
    u = l / L[:, None]
    ld = (st.v_c + cross(st.W, rQ)) - (st.v_O + cross(st.Om, rP))
    Ld = np.einsum("ij,ij->i", u, ld)
    Ldd = None
    if acc is not None:
        ldd = (_point_acceleration(acc.a_c, acc.W_dot, st.W, rQ)
               - _point_acceleration(acc.a_O, acc.Om_dot, st.Om, rP))
        Ldd = np.einsum("ij,ij->i", u, ldd) + (np.einsum("ij,ij->i", ld, ld) - Ld * Ld) / L
    return u, L, Ld, Ldd, P, Q


def unbalance(mech: Mechanism, base: FreeBody, payload: Payload, st: State, acc: Accel, tau) -> np.ndarray:
    """Newton-Euler of both sides, applied minus inertial, (12,) in B axes: the ring and payload
    together (force; moment about the ring centre), then the base (force; moment about its
    centre of mass). Zero on a motion."""
    u, L, Ld, Ldd, P, Q = legs(mech, st, acc)
    f = (np.asarray(tau, float) - mech.J_in * Ldd / mech.lam) / mech.lam
    F_legs = f[:, None] * u                                   # on the ring; the base takes -F_legs
    ring_F, ring_M = F_legs.sum(axis=0), cross(Q - st.r_c, F_legs).sum(axis=0)
    for body in _ring_bodies(mech, payload):
        rho = st.R_IR @ body.c
        a_G = _point_acceleration(acc.a_c, acc.W_dot, st.W, rho)
        I_I = st.R_IR @ body.I @ st.R_IR.T
        ring_F = ring_F - body.mass * a_G
        ring_M = ring_M - (I_I @ acc.W_dot + cross(st.W, I_I @ st.W) + cross(rho, body.mass * a_G))
    rho_B = st.R_IB @ base.c
    a_GB = _point_acceleration(acc.a_O, acc.Om_dot, st.Om, rho_B)
    I_BI = st.R_IB @ base.I @ st.R_IB.T
    base_F = -F_legs.sum(axis=0) - base.mass * a_GB
    base_M = (cross(P - (st.r_B + rho_B), -F_legs).sum(axis=0)
              - (I_BI @ acc.Om_dot + cross(st.Om, I_BI @ st.Om)))
    RT = st.R_IB.T
    return np.concatenate([RT @ ring_F, RT @ ring_M, RT @ base_F, RT @ base_M])


def residual(mech: Mechanism, base: FreeBody, payload: Payload, q, w, wdot, nu, nu_dot, tau) -> np.ndarray:
    """:func:`unbalance` at the relative state and accelerations of models/ (B = I), (12,)."""
    st = absolute_state(q, w, nu)
    return unbalance(mech, base, payload, st, absolute_accelerations(q, w, wdot, nu, nu_dot), tau)


def forward_dynamics(mech: Mechanism, base: FreeBody, payload: Payload, st: State, tau) -> Accel:
    """The absolute accelerations under the torques tau: :func:`unbalance` is affine in them,
    its matrix taken column by column and solved (12 x 12)."""
    def r(x):
        return unbalance(mech, base, payload, st, Accel.of(x), tau)

    r0 = r(np.zeros(12))
    M = np.stack([r(e) - r0 for e in np.eye(12)], axis=1)
    return Accel.of(np.linalg.solve(M, -r0))


def payload_momentum_rate(payload: Payload, st: State, acc: Accel) -> tuple[np.ndarray, np.ndarray]:
    """The payload's rate of change of momentum in I: (m_p a_p, and about the ring centre
    I_p W_dot + W x I_p W + rho x m_p a_p), in R axes: the wrench the ring applies to it."""
    rho = st.R_IR @ payload.c
    F = payload.mass * _point_acceleration(acc.a_c, acc.W_dot, st.W, rho)
    I_I = st.R_IR @ payload.I @ st.R_IR.T
    M = I_I @ acc.W_dot + cross(st.W, I_I @ st.W) + cross(rho, F)
    return st.R_IR.T @ F, st.R_IR.T @ M


# -- invariants ------------------------------------------------------------------------------
def _velocities(mech: Mechanism, base: FreeBody, payload: Payload, st: State):
    """(mass, position of com, velocity of com, inertia in I, angular velocity) of each body."""
    out = []
    rho_B = st.R_IB @ base.c
    out.append((base.mass, st.r_B + rho_B, st.v_O + cross(st.Om, rho_B),
                st.R_IB @ base.I @ st.R_IB.T, st.Om))
    for body in _ring_bodies(mech, payload):
        rho = st.R_IR @ body.c
        out.append((body.mass, st.r_c + rho, st.v_c + cross(st.W, rho),
                    st.R_IR @ body.I @ st.R_IR.T, st.W))
    return out


def centre_of_mass(mech: Mechanism, base: FreeBody, payload: Payload, st: State) -> np.ndarray:
    """The stack's centre of mass in I [m]."""
    bodies = _velocities(mech, base, payload, st)
    return sum(m * r for m, r, *_ in bodies) / sum(b[0] for b in bodies)


def momentum(mech: Mechanism, base: FreeBody, payload: Payload, st: State) -> tuple[np.ndarray, np.ndarray]:
    """(linear momentum, angular momentum about the stack's centre of mass), both in I."""
    bodies = _velocities(mech, base, payload, st)
    s = centre_of_mass(mech, base, payload, st)
    P = sum(m * v for m, _, v, _, _ in bodies)
    H = sum(I @ om + cross(r - s, m * v) for m, r, v, I, om in bodies)
    return P, H


def kinetic_energy(mech: Mechanism, base: FreeBody, payload: Payload, st: State) -> float:
    """T of the three bodies plus the input links' spin 1/2 J_in (Ldot / lambda)^2 [J]."""
    bodies = _velocities(mech, base, payload, st)
    Ld = legs(mech, st)[2]
    T = sum(0.5 * m * (v @ v) + 0.5 * om @ I @ om for m, _, v, I, om in bodies)
    return float(T + 0.5 * mech.J_in * np.sum((Ld / mech.lam) ** 2))


# -- integration -----------------------------------------------------------------------------
def _pack(st: State) -> np.ndarray:
    return np.concatenate([st.r_B, st.R_IB.ravel(), st.v_O, st.Om, st.r_c, st.R_IR.ravel(), st.v_c, st.W])


def _unpack(y) -> State:
    y = np.asarray(y, float)
    return State(y[0:3], y[3:12].reshape(3, 3), y[12:15], y[15:18], y[18:21], y[21:30].reshape(3, 3),
                 y[30:33], y[33:36])


def simulate(mech: Mechanism, base: FreeBody, payload: Payload, st0: State, tau_of, t_end: float,
             steps: int) -> list[State]:
    """Classical RK4 on the absolute state (positions, rotation matrices, velocities in I) under
    tau_of(t) (6,), ``steps`` equal steps; the states at every step, the start first."""
    def rhs(t, y):
        st = _unpack(y)
        acc = forward_dynamics(mech, base, payload, st, tau_of(t))
        return _pack(State(st.v_O, skew(st.Om) @ st.R_IB, acc.a_O, acc.Om_dot,
                           st.v_c, skew(st.W) @ st.R_IR, acc.a_c, acc.W_dot))

    h = t_end / steps
    y = _pack(st0)
    out = [st0]
    for k in range(steps):
        t = k * h
        k1 = rhs(t, y)
        k2 = rhs(t + h / 2, y + h / 2 * k1)
        k3 = rhs(t + h / 2, y + h / 2 * k2)
        k4 = rhs(t + h, y + h * k3)
        y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(_unpack(y))
    return out
