"""Independent numpy reference of the model of models/MODEL.md (no casadi, no models/ code).

Written from the conventions document only, to check models/ against: rotation R_BR = Rz(phi) Ry(theta)
Rx(psi), leg vectors and lengths, inverse kinematics alpha = (L - L0) / lambda, the leg matrix
(dL/dt = A (v, omega)), the ring twist from the angle rates, the kinetic energy T of (3.2),
Newton-Euler inverse dynamics of the ring and the interface load on the payload.

The moving body is treated here as two separate rigid bodies (ring, payload) wherever that is
the more direct route (momentum rates), and as the composite body of MODEL.md (parallel axis) for T,
so that the two treatments also check each other (tests/test_model.py).

Conventions: pose q = (x_c, y_c, z_c, psi, theta, phi); twist w = (v, omega) in B; wrench
(F, M_c) in B about the ring centre, applied by the target to the ring; a payload is a
:class:`Payload` (mass, centre of mass in R, inertia about its own centre of mass in R axes).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

E_X, E_Y, E_Z = np.eye(3)


# -- rotations --------------------------------------------------------------------------
def cross(a, b) -> np.ndarray:
    """a x b for 3-vectors or rows of (n, 3) arrays (np.cross's arithmetic without its axis
    handling, which cost most of the reference dynamics' time in the re-simulations)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.ndim == 1 and b.ndim == 1:
        a0, a1, a2 = a.tolist()
        b0, b1, b2 = b.tolist()
        return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    a0, a1, a2, b0, b1, b2 = a[..., 0], a[..., 1], a[..., 2], b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast(a, b).shape)
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation(angles) -> np.ndarray:
    """R_BR = Rz(phi) Ry(theta) Rx(psi) for angles = (psi, theta, phi), (3, 3)."""
    psi, theta, phi = (float(x) for x in angles)
    return rot_z(phi) @ rot_y(theta) @ rot_x(psi)


def angles_from_rotation(R: np.ndarray) -> np.ndarray:
    """(psi, theta, phi) with rotation(angles) = R, for |theta| < pi/2."""
    theta = -math.asin(float(np.clip(R[2, 0], -1.0, 1.0)))
    psi = math.atan2(R[2, 1], R[2, 2])
    phi = math.atan2(R[1, 0], R[0, 0])
    return np.array([psi, theta, phi])


def skew(v) -> np.ndarray:
    """[v]x with skew(a) @ b = a x b."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def exp_rotation(omega, t: float) -> np.ndarray:
    """exp(t [omega]x) by Rodrigues: the rotation of a constant angular velocity over t."""
    omega = np.asarray(omega, float)
    n = float(np.linalg.norm(omega))
    if n * abs(t) < 1e-300:
        return np.eye(3)
    k = skew(omega / n)
    a = n * t
    return np.eye(3) + math.sin(a) * k + (1.0 - math.cos(a)) * (k @ k)


def angular_velocity(angles, rates) -> np.ndarray:
    """omega in B from the angle rates: psi_dot Rz Ry e_x + theta_dot Rz e_y + phi_dot e_z."""
    psi, theta, phi = (float(x) for x in angles)
    cols = np.stack([rot_z(phi) @ rot_y(theta) @ E_X, rot_z(phi) @ E_Y, E_Z], axis=1)
    return cols @ np.asarray(rates, float)


def angle_rates(angles, omega) -> np.ndarray:
    """The inverse of :func:`angular_velocity` (solved, not closed form)."""
    psi, theta, phi = (float(x) for x in angles)
    cols = np.stack([rot_z(phi) @ rot_y(theta) @ E_X, rot_z(phi) @ E_Y, E_Z], axis=1)
    return np.linalg.solve(cols, np.asarray(omega, float))


def pose_rate(q, w) -> np.ndarray:
    """dq/dt from the twist (v, omega)."""
    q, w = np.asarray(q, float), np.asarray(w, float)
    return np.concatenate([w[:3], angle_rates(q[3:], w[3:])])


# -- geometry ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Mechanism:
    """The numbers of MODEL.md's geometry and mass tables, SI, angles in radians."""

    r_b: float
    r_r: float
    beta: tuple
    rho: tuple
    h_0: float
    lead: float
    J_in: float
    m_r: float
    I_r: tuple
    g: tuple = (0.0, 0.0, 0.0)

    @classmethod
    def from_mapping(cls, d) -> "Mechanism":
        """From any mapping with MODEL.md's parameter names (e.g. Params.to_dict())."""
        names = [f.name for f in dataclasses.fields(cls)]
        return cls(**{n: (tuple(d[n]) if isinstance(d[n], (list, tuple)) else float(d[n]))
                      for n in names if n in d})

    @property
    def lam(self) -> float:
        """lambda = lead / (2 pi) [m/rad]."""
        return self.lead / (2.0 * math.pi)

    @property
    def a(self) -> np.ndarray:
        """Base joint centres a_i in B, (6, 3)."""
        return np.array([[0.0, self.r_b * math.cos(t), self.r_b * math.sin(t)] for t in self.beta])

    @property
    def b(self) -> np.ndarray:
        """Ring joint centres b_i in R, (6, 3)."""
        return np.array([[0.0, self.r_r * math.cos(t), self.r_r * math.sin(t)] for t in self.rho])

    @property
    def q_home(self) -> np.ndarray:
        return np.array([self.h_0, 0.0, 0.0, 0.0, 0.0, 0.0])

    @property
    def L0(self) -> np.ndarray:
        return leg_lengths(self, self.q_home)


def _pose(q):
    q = np.asarray(q, float)
    return q[:3], rotation(q[3:])


def leg_vectors_pr(mech: Mechanism, p, R) -> np.ndarray:
    """l_i = p + R b_i - a_i, rows, (6, 3), from the position and the rotation matrix."""
    return np.asarray(p, float)[None, :] + mech.b @ np.asarray(R).T - mech.a


def leg_vectors(mech: Mechanism, q) -> np.ndarray:
    p, R = _pose(q)
    return leg_vectors_pr(mech, p, R)


def leg_lengths(mech: Mechanism, q) -> np.ndarray:
    return np.linalg.norm(leg_vectors(mech, q), axis=1)


def ik(mech: Mechanism, q) -> np.ndarray:
    """alpha_i = (L_i - L0_i) / lambda, (6,) [rad]."""
    return (leg_lengths(mech, q) - mech.L0) / mech.lam


def ik_pr(mech: Mechanism, p, R) -> np.ndarray:
    """IK from position and rotation matrix."""
    return (np.linalg.norm(leg_vectors_pr(mech, p, R), axis=1) - mech.L0) / mech.lam


def leg_matrix(mech: Mechanism, q) -> np.ndarray:
    """A with dL/dt = A (v, omega): dL_i/dt = u_i . (v + omega x R b_i), (6, 6)."""
    p, R = _pose(q)
    l = leg_vectors_pr(mech, p, R)
    u = l / np.linalg.norm(l, axis=1)[:, None]
    Rb = mech.b @ R.T
    # u . (omega x r) = omega . (r x u)
    return np.hstack([u, cross(Rb, u)])


def leg_accelerations(mech: Mechanism, q, w, wdot) -> np.ndarray:
    """d^2 L_i / dt^2, (6,) [m/s^2], from L^2 = l.l differentiated twice."""
    p, R = _pose(q)
    v, om, a, al = (np.asarray(x, float) for x in (w[:3], w[3:], wdot[:3], wdot[3:]))
    r = mech.b @ R.T  # (6, 3): the ring points in the base frame, one leg a row
    l = p + r - mech.a
    ld = v + cross(om, r)
    ldd = a + cross(al, r) + cross(om, cross(om, r))
    L = np.linalg.norm(l, axis=1)
    Ld = np.einsum("ij,ij->i", l, ld) / L
    return (np.einsum("ij,ij->i", ld, ld) + np.einsum("ij,ij->i", l, ldd) - Ld * Ld) / L


# -- mass properties --------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Payload:
    mass: float = 0.0
    com: tuple = (0.0, 0.0, 0.0)
    inertia: tuple = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    @property
    def I(self) -> np.ndarray:
        return np.asarray(self.inertia, float)

    @property
    def c(self) -> np.ndarray:
        return np.asarray(self.com, float)

    def vector(self) -> np.ndarray:
        """The 10-vector of models.dynamics: (m, c (3), Ixx, Iyy, Izz, Ixy, Ixz, Iyz)."""
        I = self.I
        return np.array([self.mass, *self.c, I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


def _bodies(mech: Mechanism, payload: Payload):
    """(mass, centre of mass in R, inertia about own com in R axes) of ring and payload."""
    out = [(mech.m_r, np.zeros(3), np.diag(mech.I_r))]
    if payload.mass > 0:
        out.append((payload.mass, payload.c, payload.I))
    return out


def composite(mech: Mechanism, payload: Payload):
    """Composite mass m, centre c (R) and inertia I_c about c (R axes), by the parallel axis."""
    bodies = _bodies(mech, payload)
    m = sum(b[0] for b in bodies)
    c = sum(b[0] * b[1] for b in bodies) / m
    I_c = np.zeros((3, 3))
    for mk, ck, Ik in bodies:
        d = ck - c
        I_c += Ik + mk * ((d @ d) * np.eye(3) - np.outer(d, d))
    return m, c, I_c


def kinetic_energy(mech: Mechanism, q, w, payload: Payload = Payload()) -> float:
    """T (3.2) of MODEL.md: input links plus the composite body [J]."""
    p, R = _pose(q)
    v, om = np.asarray(w[:3], float), np.asarray(w[3:], float)
    ad = leg_matrix(mech, q) @ np.asarray(w, float) / mech.lam
    m, c, I_c = composite(mech, payload)
    vc = v + cross(om, R @ c)
    om_R = R.T @ om
    return 0.5 * mech.J_in * (ad @ ad) + 0.5 * m * (vc @ vc) + 0.5 * om_R @ I_c @ om_R


def kinetic_energy_bodies(mech: Mechanism, q, w, payload: Payload = Payload()) -> float:
    """T again, body by body (no composite): a check of the composite's parallel axis."""
    p, R = _pose(q)
    v, om = np.asarray(w[:3], float), np.asarray(w[3:], float)
    ad = leg_matrix(mech, q) @ np.asarray(w, float) / mech.lam
    T = 0.5 * mech.J_in * (ad @ ad)
    for mk, ck, Ik in _bodies(mech, payload):
        vk = v + cross(om, R @ ck)
        T += 0.5 * mk * (vk @ vk) + 0.5 * om @ (R @ Ik @ R.T) @ om
    return float(T)


def _momentum_rate(mk, ck, Ik, R, w, wdot):
    """(F, M about the ring centre) in B that body k needs: m a_k, dH_k/dt + r_k x m a_k."""
    om, a, al = (np.asarray(x, float) for x in (w[3:], wdot[:3], wdot[3:]))
    r = R @ ck
    ak = a + cross(al, r) + cross(om, cross(om, r))
    IB = R @ Ik @ R.T
    F = mk * ak
    return F, IB @ al + cross(om, IB @ om) + cross(r, F)


def inverse_dynamics_pose(mech: Mechanism, q, w, wdot, wrench=None,
                          payload: Payload = Payload()) -> np.ndarray:
    """Drive torques tau (6,) [N m] by Newton-Euler of the ring plus payload.

    Leg i pushes the ring with force f_i u_i at R b_i (an ideal screw: the motor's torque goes
    into the input link's inertia and the nut, tau_i = J_in alpha_ddot_i + lambda f_i).
    Newton-Euler of the moving bodies: sum_i f_i (u_i, R b_i x u_i) + W + W_gravity = the rate
    of change of momentum (about the ring centre), summed body by body.
    """
    p, R = _pose(q)
    W = np.zeros(6) if wrench is None else np.asarray(wrench, float)
    g = np.asarray(mech.g, float)
    F_need, M_need = np.zeros(3), np.zeros(3)
    F_g, M_g = np.zeros(3), np.zeros(3)
    for mk, ck, Ik in _bodies(mech, payload):
        F, M = _momentum_rate(mk, ck, Ik, R, w, wdot)
        F_need += F
        M_need += M
        F_g += mk * g
        M_g += cross(R @ ck, mk * g)
    A = leg_matrix(mech, q)
    f = np.linalg.solve(A.T, np.concatenate([F_need, M_need]) - W - np.concatenate([F_g, M_g]))
    addot = leg_accelerations(mech, q, w, wdot) / mech.lam
    return mech.J_in * addot + mech.lam * f


def interface_load(mech: Mechanism, q, w, wdot, payload: Payload):
    """Wrench the ring applies to the payload: (F, M about the ring centre) in R axes.

    The payload's momentum rate minus gravity: F = m_p (a_p - g), M = dH_p/dt + r_p x F.
    """
    p, R = _pose(q)
    F, M = _momentum_rate(payload.mass, payload.c, payload.I, R, w, wdot)
    Fg = payload.mass * np.asarray(mech.g, float)
    F = F - Fg
    M = M - cross(R @ payload.c, Fg)
    return R.T @ F, R.T @ M


def payload_from_vector(v) -> Payload:
    """The reference Payload from models' 10-vector (m, c (3), Ixx, Iyy, Izz, Ixy, Ixz, Iyz)."""
    v = np.asarray(v, float)
    I = np.array([[v[4], v[7], v[8]], [v[7], v[5], v[9]], [v[8], v[9], v[6]]])
    return Payload(float(v[0]), tuple(v[1:4]), tuple(map(tuple, I)))


# -- failed drives (models/MODEL.md "Failed drives") -------------------------------------------
def input_rates(mech: Mechanism, q, w) -> np.ndarray:
    """alpha_dot = A (v, omega) / lambda, (6,) [rad/s]."""
    return leg_matrix(mech, q) @ np.asarray(w, float) / mech.lam


def _affine(f, n: int = 6):
    """(M, b) with f(z) = M z + b for an affine f of z (n,): its columns probed at the unit
    vectors (exact for an affine map, up to round-off)."""
    b = np.asarray(f(np.zeros(n)), float)
    M = np.stack([np.asarray(f(e), float) - b for e in np.eye(n)], axis=1)
    return M, b


def fault_forward_dynamics(mech: Mechanism, q, w, u, damping, locked, payload: Payload = Payload()):
    """Twist rate (6,) and the torque each drive gives (6,) [N m] with failed drives.

    u (6,): the commands (zero for a drive that gives none); damping (6,) [N m s/rad]: a shorted
    drive's tau_i = -c alpha_dot_i; locked (6,) bool: the leg's input link is held (alpha_dot_i
    = 0), its torque whatever keeps Lddot_i = 0. The inverse dynamics are affine in the twist
    rate (tau = M wdot + b) and so is Lddot (= G wdot + h): with k locked legs, M wdot - S^T r
    = tau_known - b and S G wdot = -S h, k + 6 equations in (wdot, r).
    """
    locked = np.asarray(locked, bool)
    tau_known = np.asarray(u, float) - np.asarray(damping, float) * input_rates(mech, q, w)
    M, b = _affine(lambda z: inverse_dynamics_pose(mech, q, w, z, payload=payload))
    legs = np.flatnonzero(locked)
    k = len(legs)
    if k == 0:  # no lock row: the drives' torques give the twist rate
        return np.linalg.solve(M, tau_known - b), tau_known
    G, h = _affine(lambda z: leg_accelerations(mech, q, w, z))
    S = np.eye(6)[legs]  # (k, 6)
    K = np.block([[M, -S.T], [S @ G, np.zeros((k, k))]])
    rhs = np.concatenate([np.where(locked, 0.0, tau_known) - b, -S @ h])
    sol = np.linalg.solve(K, rhs)
    tau = np.where(locked, 0.0, tau_known)
    tau[legs] = sol[6:]
    return sol[:6], tau
