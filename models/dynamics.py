"""Dynamics of the 6-RUPU manipulator as CasADi expressions: energy, Newton-Euler, Lagrange-Euler.

The moving body is the composite of the ring and a rigidly latched payload (model.md). A
payload is the 10-vector ``(m_p, c_p (3, in R, m), I_p (xx, yy, zz, xy, xz, yz) about its own
centre of mass in R axes)``; zeros mean no payload.

Two consistent routes to the drive torques are built here:

* Newton-Euler in pose space (closed form, no inversion in residual form), used by the planner:
  ``A^T (tau - J_in Lddot / lambda) / lambda = W_inertial - W_load - W_gravity``;
* Lagrange-Euler in the input angles, (3.14) of the paper in its exact form:
  ``M(alpha) alpha_ddot + C(alpha, alpha_dot) alpha_dot = tau + Q``, with M = J_in 1 + K^T M_b K
  and C from the Christoffel symbols of M. The paper's literal (3.14) and (3.13) are kept under
  their own names (``*_paper``).

Configuration-dependent quantities take the pose q (closed form); the alpha-side wrappers in
:mod:`models.model` obtain q from alpha by forward kinematics.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from . import kinematics as kin
from .params import Params
from .payload import PAYLOAD_SIZE, payload_vector

__all__ = [
    "PAYLOAD_SIZE", "payload_vector", "composite_body", "spatial_inertia", "kinetic_energy",
    "inertial_wrench", "gravity_wrench", "dynamics_residual", "inverse_dynamics_pose",
    "forward_dynamics_pose", "jacobian", "mass_matrix", "coriolis", "coriolis_paper",
    "generalized_load", "generalized_load_paper", "interface_load",
    "singularity_measure",
]

def _inertia_matrix(v):
    return ca.vertcat(ca.horzcat(v[0], v[3], v[4]), ca.horzcat(v[3], v[1], v[5]),
                      ca.horzcat(v[4], v[5], v[2]))


def composite_body(p: Params, payload):
    """Mass [kg], centre of mass c in R [m] (3,), inertia about c in R axes [kg m^2] (3, 3)."""
    m_p, c_p, I_p = payload[0], payload[1:4], _inertia_matrix(payload[4:10])
    m = p.m_r + m_p
    c = m_p * c_p / m
    I_r = ca.DM(np.diag(p.I_r))
    # Parallel-axis: the ring about c (its centre at -c) and the payload about c (at c_p - c).
    d_r, d_p = -c, c_p - c
    I_c = (I_r + p.m_r * (ca.dot(d_r, d_r) * ca.DM.eye(3) - ca.mtimes(d_r, d_r.T))
           + I_p + m_p * (ca.dot(d_p, d_p) * ca.DM.eye(3) - ca.mtimes(d_p, d_p.T)))
    return m, c, I_c


def spatial_inertia(p: Params, q, payload):
    """M_b with T_body = 1/2 w^T M_b w, w = (v, omega) in B, about the ring centre, (6, 6)."""
    m, c, I_c = composite_body(p, payload)
    R = kin.rotation(q[3:6])
    rc = ca.mtimes(R, c)
    S = kin.hat(rc)
    I_B = ca.mtimes([R, I_c, R.T])
    return ca.vertcat(ca.horzcat(m * ca.DM.eye(3), -m * S), ca.horzcat(m * S, I_B - m * ca.mtimes(S, S)))


def kinetic_energy(p: Params, q, w, payload):
    """T (3.2) from pose and twist [J]: input links plus the composite body."""
    m, c, I_c = composite_body(p, payload)
    R = kin.rotation(q[3:6])
    v, om = w[0:3], w[3:6]
    vc = v + ca.cross(om, ca.mtimes(R, c))
    om_R = ca.mtimes(R.T, om)
    ad = kin.input_rates(p, q, w)
    return 0.5 * p.J_in * ca.dot(ad, ad) + 0.5 * m * ca.dot(vc, vc) + 0.5 * ca.dot(om_R, ca.mtimes(I_c, om_R))


def inertial_wrench(p: Params, q, w, wdot, payload):
    """Rate of change of the composite body's momentum, (force, moment about ring centre) in B, (6,)."""
    m, c, I_c = composite_body(p, payload)
    R = kin.rotation(q[3:6])
    rc = ca.mtimes(R, c)
    om, a, al = w[3:6], wdot[0:3], wdot[3:6]
    I_B = ca.mtimes([R, I_c, R.T])
    ac = a + ca.cross(al, rc) + ca.cross(om, ca.cross(om, rc))
    F = m * ac
    Mc = ca.mtimes(I_B, al) + ca.cross(om, ca.mtimes(I_B, om)) + ca.cross(rc, F)
    return ca.vertcat(F, Mc)


def gravity_wrench(p: Params, q, payload):
    """Gravity on the composite body, (force, moment about ring centre) in B, (6,)."""
    m, c, _ = composite_body(p, payload)
    rc = ca.mtimes(kin.rotation(q[3:6]), c)
    F = m * ca.DM(p.g)
    return ca.vertcat(F, ca.cross(rc, F))


def dynamics_residual(p: Params, q, w, wdot, tau, wrench, payload):
    """Newton-Euler residual of the ring, zero on a motion of the mechanism [N, N m], (6,).

    Leg i is a two-force member with axial force f_i = (tau_i - J_in alpha_ddot_i) / lambda
    (an ideal screw: tau alpha_dot = f Ldot); the legs' wrench on the ring is A^T f.
    """
    A = kin.leg_matrix(p, q)
    addot = kin.leg_accelerations(p, q, w, wdot) / p.lam
    f = (tau - p.J_in * addot) / p.lam
    return (ca.mtimes(A.T, f) + wrench + gravity_wrench(p, q, payload)
            - inertial_wrench(p, q, w, wdot, payload))


def inverse_dynamics_pose(p: Params, q, w, wdot, wrench, payload):
    """tau [N m] (6,) from pose, twist and twist rate (Newton-Euler), W = (F, M_c) in B."""
    A = kin.leg_matrix(p, q)
    addot = kin.leg_accelerations(p, q, w, wdot) / p.lam
    W = inertial_wrench(p, q, w, wdot, payload) - wrench - gravity_wrench(p, q, payload)
    return p.J_in * addot + p.lam * ca.solve(A.T, W)


def forward_dynamics_pose(p: Params, q, w, tau, wrench, payload):
    """d w / dt (6,) under torques tau: the residual is affine in w_dot, solved exactly."""
    z = ca.SX.sym("z", 6) if isinstance(q, ca.SX) else ca.MX.sym("z", 6)
    r = dynamics_residual(p, q, w, z, tau, wrench, payload)
    H = ca.jacobian(r, z)
    r0 = ca.substitute(r, z, ca.DM.zeros(6))
    return ca.solve(H, -r0)


def jacobian(p: Params, q):
    """K with w = K alpha_dot (the paper's U of (3.5), angular rows through omega), (6, 6)."""
    return p.lam * ca.solve(kin.leg_matrix(p, q), ca.DM.eye(6))


def _alpha_to_pose_rate(p: Params, q):
    """G = d q / d alpha = P^-1 K, with dq/dt = P^-1 w, (6, 6)."""
    K = jacobian(p, q)
    Einv = kin.euler_rate_matrix_inv(q[3:6])
    return ca.vertcat(K[0:3, :], ca.mtimes(Einv, K[3:6, :]))


def mass_matrix(p: Params, q, payload):
    """The inertia matrix M(alpha) = J_in 1 + K^T M_b K (the paper's J_ki, (3.7)), (6, 6) [kg m^2]."""
    K = jacobian(p, q)
    return p.J_in * ca.DM.eye(6) + ca.mtimes([K.T, spatial_inertia(p, q, payload), K])


def coriolis(p: Params, q, alpha_dot, payload):
    """Exact C(alpha, alpha_dot) alpha_dot from the Christoffel symbols of M, (6,) [N m].

    h_i = sum_jk (dM_ij/dalpha_k - 1/2 dM_jk/dalpha_i) alpha_dot_j alpha_dot_k, with
    d/dalpha = G^T d/dq (G = dq/dalpha). q and alpha_dot must be symbols (SX or MX).
    """
    M = mass_matrix(p, q, payload)
    G = _alpha_to_pose_rate(p, q)
    qdot = ca.mtimes(G, alpha_dot)
    term1 = ca.mtimes(ca.jtimes(M, q, qdot), alpha_dot)
    # alpha_dot is held fixed in the gradient: differentiate through q only.
    s = ca.dot(alpha_dot, ca.mtimes(M, alpha_dot))
    term2 = 0.5 * ca.mtimes(G.T, ca.jacobian(s, q).T)
    return term1 - term2


def coriolis_paper(p: Params, q, alpha_dot, payload):
    """The paper's literal velocity terms of (3.14), as printed (not exact), (6,) [N m].

    h_i = sum_k (dJ_ki/dalpha_i) alpha_dot_k^2 - 1/2 sum_k (dJ_ki/dalpha_i) alpha_dot_k alpha_dot_i.
    """
    M = mass_matrix(p, q, payload)
    G = _alpha_to_pose_rate(p, q)
    out = []
    for i in range(6):
        dM_i = ca.jtimes(M, q, G[:, i])  # dM/dalpha_i, (6, 6)
        col = dM_i[:, i]  # dJ_ki/dalpha_i for k = 1..6
        out.append(ca.dot(col, alpha_dot * alpha_dot) - 0.5 * ca.dot(col, alpha_dot) * alpha_dot[i])
    return ca.vertcat(*out)


def generalized_load(p: Params, q, wrench):
    """Q = K^T (F, M_c) (2.6)-(2.8) through omega, (6,) [N m]."""
    return ca.mtimes(jacobian(p, q).T, wrench)


def generalized_load_paper(p: Params, q, wrench):
    """The paper's literal (3.13): Q = U^T (F, M) with U = dq/dalpha (angle rates as omega), (6,)."""
    return ca.mtimes(_alpha_to_pose_rate(p, q).T, wrench)


def interface_load(p: Params, q, w, wdot, payload):
    """Wrench the ring applies to the payload, (force, moment about ring centre) in R axes, (6,).

    F = m_p (a_p - g); M = dH_p/dt + (R c_p) x F, H_p about the payload's centre of mass.
    """
    m_p, c_p, I_p = payload[0], payload[1:4], _inertia_matrix(payload[4:10])
    R = kin.rotation(q[3:6])
    rc = ca.mtimes(R, c_p)
    om, a, al = w[3:6], wdot[0:3], wdot[3:6]
    I_B = ca.mtimes([R, I_p, R.T])
    ap = a + ca.cross(al, rc) + ca.cross(om, ca.cross(om, rc))
    F = m_p * (ap - ca.DM(p.g))
    M = ca.mtimes(I_B, al) + ca.cross(om, ca.mtimes(I_B, om)) + ca.cross(rc, F)
    return ca.vertcat(ca.mtimes(R.T, F), ca.mtimes(R.T, M))


def _det_static_pivot(A, perm: np.ndarray):
    """det(A) by Gaussian elimination in the fixed row order ``perm`` (chosen by partial
    pivoting at the home pose): O(n^3) operations instead of the n! of cofactor expansion, exact
    wherever no pivot of that order vanishes (everywhere near home)."""
    n = A.shape[0]
    rows = [A[int(i), :] for i in perm]
    sign = float(np.linalg.det(np.eye(n)[perm]))
    det = sign
    for k in range(n):
        piv = rows[k][k]
        det = det * piv
        for r in range(k + 1, n):
            f = rows[r][k] / piv
            rows[r] = rows[r] - f * rows[k]
    return det


def singularity_measure(p: Params, q):
    """det(A(q)) / det(A(q_home)): 1 at home, 0 on the singular surface [1]."""
    A_home = np.array(kin.leg_matrix(p, ca.DM(p.q_home)))  # casadi on numbers evaluates
    # Row order of partial pivoting at home.
    M = A_home.copy()
    perm = list(range(6))
    for k in range(6):
        r = k + int(np.argmax(np.abs(M[k:, k])))
        M[[k, r]] = M[[r, k]]
        perm[k], perm[r] = perm[r], perm[k]
        M[k + 1:] -= np.outer(M[k + 1:, k] / M[k, k], M[k])
    return _det_static_pivot(kin.leg_matrix(p, q), np.array(perm)) / float(np.linalg.det(A_home))
