"""A floating base: the mechanism between two free bodies, as CasADi expressions (SX or MX).

The base B (the active vehicle, mass properties the 10-vector of :mod:`models.base`) and the
composite body (ring + latched payload, :func:`models.dynamics.composite_body`) are both free;
the legs act between them. The inertial frame I coincides with B at t = 0. The ring's pose q
and twist w = (v, omega) stay relative to B, in B axes (what the encoders measure); the base's
twist is nu = (V_B, Omega): the velocity of B's origin and B's angular velocity, in B axes;
nu_dot is the rate of nu's B components. Every vector here is in B axes. There is no gravity
(a free stack in orbit; models/MODEL.md "A floating base" says why ``g`` is refused with a
base) and no external load.

Two consistent forms, for two transcriptions (models/MODEL.md):

* the full form, twelve Newton-Euler equations of both bodies in (wdot, nu_dot), affine, no
  matrix inverted: :func:`two_body_residual`;
* the momentum form: nu eliminated by the conservation of the stack's momentum (given in B
  axes), nu_dot explicit from the base's Newton-Euler equations; six equations of the ring in
  wdot: :func:`momentum_form`. Its only inverses are closed-form 3x3 solves with inertia
  matrices (symmetric positive definite, never near singular), never with the leg matrix.
"""
from __future__ import annotations

import dataclasses

import casadi as ca

from . import dynamics as dyn
from . import kinematics as kin
from .params import Params

__all__ = [
    "base_body", "absolute_twist", "absolute_twist_rate", "leg_wrench", "two_body_residual",
    "base_acceleration", "two_body_forward_dynamics", "stack_centre_of_mass", "stack_momentum",
    "stack_kinetic_energy", "base_twist_from_momentum", "momentum_rate_in_base", "momentum_form",
    "momentum_form_forward_dynamics", "interface_load_absolute", "base_pose_rate",
]


def base_body(base):
    """(m_B [kg], c_B (3,) in B [m], I_B (3, 3) about c_B in B axes [kg m^2]) from the 10-vector."""
    return base[0], base[1:4], dyn._inertia_matrix(base[4:10])


def absolute_twist(q, w, nu):
    """The ring's absolute twist (velocity of the ring centre, angular velocity), B axes, (6,).

    V_abs = V_B + Omega x p + v, w_abs = Omega + omega (p the ring centre in B).
    """
    p, V, Om = q[0:3], nu[0:3], nu[3:6]
    return ca.vertcat(V + ca.cross(Om, p) + w[0:3], Om + w[3:6])


def absolute_twist_rate(q, w, wdot, nu, nu_dot):
    """The ring's absolute twist rate: inertial derivatives, expressed in B axes, (6,).

    A_abs = (dV_B/dt + Omega x V_B) + dOmega/dt x p + Omega x (Omega x p) + 2 Omega x v + dv/dt;
    alpha_abs = dOmega/dt + domega/dt + Omega x omega.
    """
    p, v, om = q[0:3], w[0:3], w[3:6]
    V, Om, Vd, Omd = nu[0:3], nu[3:6], nu_dot[0:3], nu_dot[3:6]
    a_origin = Vd + ca.cross(Om, V)  # absolute acceleration of B's origin
    a = (a_origin + ca.cross(Omd, p) + ca.cross(Om, ca.cross(Om, p)) + 2 * ca.cross(Om, v) + wdot[0:3])
    return ca.vertcat(a, Omd + wdot[3:6] + ca.cross(Om, om))


def leg_wrench(p: Params, q, w, wdot, tau):
    """The legs' wrench on the ring, A^T f: (F, M_c about the ring centre) in B axes, (6,).

    f_i = (tau_i - J_in alpha_ddot_i) / lambda, alpha_ddot from the relative leg acceleration
    (a length's second derivative does not depend on the frame). The base takes -F and, about
    its origin, -(M_c + p x F).
    """
    A = kin.leg_matrix(p, q)
    f = (tau - p.J_in * kin.leg_accelerations(p, q, w, wdot) / p.lam) / p.lam
    return ca.mtimes(A.T, f)


def _base_inertial(base, nu, nu_dot):
    """The base's rate of change of momentum: (force, moment about c_B), B axes, (3,), (3,)."""
    m_B, c_B, I_B = base_body(base)
    V, Om, Vd, Omd = nu[0:3], nu[3:6], nu_dot[0:3], nu_dot[3:6]
    a_com = Vd + ca.cross(Om, V) + ca.cross(Omd, c_B) + ca.cross(Om, ca.cross(Om, c_B))
    return m_B * a_com, ca.mtimes(I_B, Omd) + ca.cross(Om, ca.mtimes(I_B, Om))


def _ring_residual(p: Params, q, w, wdot, nu, nu_dot, W_legs, payload):
    """Newton-Euler of the composite body with absolute accelerations, (6,) [N, N m]."""
    w_abs = absolute_twist(q, w, nu)
    wdot_abs = absolute_twist_rate(q, w, wdot, nu, nu_dot)
    return W_legs - dyn.inertial_wrench(p, q, w_abs, wdot_abs, payload)


def two_body_residual(p: Params, q, w, wdot, nu, nu_dot, tau, payload, base):
    """Newton-Euler residual of both bodies, zero on a motion, (12,) [N, N m], B axes.

    Rows 0..5, the composite body: A^T f - dH/dt (force, moment about the ring centre);
    rows 6..11, the base: -F - m_B a_cB (force) and -(M_c + (p - c_B) x F) - (I_B dOmega/dt +
    Omega x I_B Omega) (moment about c_B). Affine in (wdot, nu_dot, tau); nothing inverted.
    """
    W = leg_wrench(p, q, w, wdot, tau)
    F, M_c = W[0:3], W[3:6]
    _, c_B, _ = base_body(base)
    force, moment = _base_inertial(base, nu, nu_dot)
    base_rows = ca.vertcat(-F - force, -(M_c + ca.cross(q[0:3] - c_B, F)) - moment)
    return ca.vertcat(_ring_residual(p, q, w, wdot, nu, nu_dot, W, payload), base_rows)


def _solve_spd3(M, b):
    """M^-1 b for a 3x3 symmetric positive definite M (an inertia), closed form (cofactors)."""
    c00 = M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1]
    c01 = M[1, 2] * M[2, 0] - M[1, 0] * M[2, 2]
    c02 = M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]
    c11 = M[0, 0] * M[2, 2] - M[0, 2] * M[2, 0]
    c12 = M[0, 1] * M[2, 0] - M[0, 0] * M[2, 1]
    c22 = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    det = M[0, 0] * c00 + M[0, 1] * c01 + M[0, 2] * c02
    # M symmetric: the cofactor matrix is symmetric, so adj(M) = C and M^-1 b = C b / det.
    x0 = c00 * b[0] + c01 * b[1] + c02 * b[2]
    x1 = c01 * b[0] + c11 * b[1] + c12 * b[2]
    x2 = c02 * b[0] + c12 * b[1] + c22 * b[2]
    return ca.vertcat(x0, x1, x2) / det


def base_acceleration(p: Params, q, w, wdot, nu, tau, base):
    """nu_dot (6,) from the base's Newton-Euler equations, explicit (the legs' forces known from
    tau and wdot): dOmega/dt = I_B^-1 (-(M_c + (p - c_B) x F) - Omega x I_B Omega),
    dV_B/dt = -F / m_B - dOmega/dt x c_B - Omega x (Omega x c_B) - Omega x V_B."""
    return _base_acceleration(q, nu, leg_wrench(p, q, w, wdot, tau), base)


def _base_acceleration(q, nu, W_legs, base):
    """:func:`base_acceleration` from the legs' wrench W_legs = (F, M_c) on the ring."""
    F, M_c = W_legs[0:3], W_legs[3:6]
    m_B, c_B, I_B = base_body(base)
    V, Om = nu[0:3], nu[3:6]
    Omd = _solve_spd3(I_B, -(M_c + ca.cross(q[0:3] - c_B, F)) - ca.cross(Om, ca.mtimes(I_B, Om)))
    Vd = -F / m_B - ca.cross(Omd, c_B) - ca.cross(Om, ca.cross(Om, c_B)) - ca.cross(Om, V)
    return ca.vertcat(Vd, Omd)


def _affine_solve(r, z):
    """The root of r, affine in the symbol z: z = -(dr/dz)^-1 r(0)."""
    return ca.solve(ca.jacobian(r, z), -ca.substitute(r, z, ca.DM.zeros(z.numel())))


def _symbol_like(x, n: int):
    return ca.SX.sym("z", n) if isinstance(x, ca.SX) else ca.MX.sym("z", n)


def two_body_forward_dynamics(p: Params, q, w, nu, tau, payload, base):
    """(wdot (6,), nu_dot (6,)) under torques tau: the twelve equations solved exactly.

    The base rows give nu_dot explicitly (:func:`base_acceleration`); substituted into the ring
    rows they leave six equations affine in wdot, solved as in forward_dynamics_pose.
    """
    z = _symbol_like(q, 6)
    W = leg_wrench(p, q, w, z, tau)
    nu_dot = _base_acceleration(q, nu, W, base)
    wdot = _affine_solve(_ring_residual(p, q, w, z, nu, nu_dot, W, payload), z)
    return wdot, ca.substitute(nu_dot, z, wdot)


def _bodies(p: Params, q, payload, base):
    """Mass properties and centres of mass (in B) of base and composite, and the stack's com."""
    m_B, c_B, I_B = base_body(base)
    m, c, I_c = dyn.composite_body(p, payload)
    R = kin.rotation(q[3:6])
    rc = ca.mtimes(R, c)  # ring centre -> composite centre of mass
    g_c = q[0:3] + rc
    s = (m_B * c_B + m * g_c) / (m_B + m)
    return m_B, c_B, I_B, m, rc, g_c, ca.mtimes([R, I_c, R.T]), s


def stack_centre_of_mass(p: Params, q, payload, base):
    """The stack's centre of mass (base + ring + payload) in B [m], (3,)."""
    return _bodies(p, q, payload, base)[7]


def stack_momentum(p: Params, q, w, nu, payload, base):
    """The stack's momentum (P [N s], H about the stack's centre of mass [N m s]), B axes, (6,).

    P = m_B v_cB + m v_c; H = I_B Omega + (c_B - s) x m_B v_cB + I_c,B w_abs + (g_c - s) x m v_c
    with v_cB, v_c the absolute velocities of the two centres of mass. Constant in I with no
    external load (in B axes it turns: :func:`momentum_rate_in_base`).
    """
    m_B, c_B, I_B, m, rc, g_c, I_cB, s = _bodies(p, q, payload, base)
    V, Om = nu[0:3], nu[3:6]
    w_abs = absolute_twist(q, w, nu)
    v_cB = V + ca.cross(Om, c_B)
    v_c = w_abs[0:3] + ca.cross(w_abs[3:6], rc)
    P = m_B * v_cB + m * v_c
    H = (ca.mtimes(I_B, Om) + ca.cross(c_B - s, m_B * v_cB) + ca.mtimes(I_cB, w_abs[3:6])
         + ca.cross(g_c - s, m * v_c))
    return ca.vertcat(P, H)


def stack_kinetic_energy(p: Params, q, w, nu, payload, base):
    """T of base, composite body and input links [J] (the links' spin relative to B)."""
    m_B, c_B, I_B, m, rc, _, I_cB, _ = _bodies(p, q, payload, base)
    V, Om = nu[0:3], nu[3:6]
    w_abs = absolute_twist(q, w, nu)
    v_cB = V + ca.cross(Om, c_B)
    v_c = w_abs[0:3] + ca.cross(w_abs[3:6], rc)
    ad = kin.input_rates(p, q, w)
    return 0.5 * (m_B * ca.dot(v_cB, v_cB) + ca.dot(Om, ca.mtimes(I_B, Om)) + m * ca.dot(v_c, v_c)
                  + ca.dot(w_abs[3:6], ca.mtimes(I_cB, w_abs[3:6])) + p.J_in * ca.dot(ad, ad))


def _point_inertia(mass, d):
    """mass (|d|^2 1 - d d^T): a point mass's inertia at offset d, (3, 3)."""
    return mass * (ca.dot(d, d) * ca.DM.eye(3) - ca.mtimes(d, d.T))


def base_twist_from_momentum(p: Params, q, w, momentum, payload, base):
    """nu (6,) from the stack's momentum (P, H) in B axes (:func:`stack_momentum`), q and w.

    The locked stack: H = I_lock Omega + I_c,B omega + m (g_c - s) x u_c, with I_lock the
    inertia of both bodies frozen together about s and u_c = v + omega x (R c) the composite
    centre of mass's velocity relative to B; P = (m_B + m)(V_B + Omega x s) + m u_c.
    """
    m_B, c_B, I_B, m, rc, g_c, I_cB, s = _bodies(p, q, payload, base)
    v, om = w[0:3], w[3:6]
    u_c = v + ca.cross(om, rc)
    I_lock = I_B + I_cB + _point_inertia(m_B, c_B - s) + _point_inertia(m, g_c - s)
    Om = _solve_spd3(I_lock, momentum[3:6] - ca.mtimes(I_cB, om) - ca.cross(g_c - s, m * u_c))
    V = (momentum[0:3] - m * u_c) / (m_B + m) - ca.cross(Om, s)
    return ca.vertcat(V, Om)


def momentum_rate_in_base(momentum, nu):
    """d/dt of the stack's momentum's B components, constant in I: (P x Omega, H x Omega), (6,)."""
    Om = nu[3:6]
    return ca.vertcat(ca.cross(momentum[0:3], Om), ca.cross(momentum[3:6], Om))


def momentum_form(p: Params, q, w, wdot, momentum, tau, payload, base):
    """The composite body's Newton-Euler residual with nu eliminated by the momentum, (6,) [N,
    N m], and the nu (6,) and nu_dot (6,) it implies, built once for all three.

    nu = :func:`base_twist_from_momentum`, nu_dot = :func:`base_acceleration` (linear in wdot
    and tau); on a motion the residual is zero exactly when :func:`two_body_residual` is, given
    the momentum the motion keeps (B components, turning as :func:`momentum_rate_in_base`).
    Affine in (wdot, tau).
    """
    nu = base_twist_from_momentum(p, q, w, momentum, payload, base)
    W = leg_wrench(p, q, w, wdot, tau)
    nu_dot = _base_acceleration(q, nu, W, base)
    return _ring_residual(p, q, w, wdot, nu, nu_dot, W, payload), nu, nu_dot


def momentum_form_forward_dynamics(p: Params, q, w, momentum, tau, payload, base):
    """(wdot (6,), nu (6,), nu_dot (6,)) of the momentum form under torques tau."""
    z = _symbol_like(q, 6)
    r, nu, nu_dot = momentum_form(p, q, w, z, momentum, tau, payload, base)
    wdot = _affine_solve(r, z)
    return wdot, nu, ca.substitute(nu_dot, z, wdot)


def interface_load_absolute(p: Params, q, w, wdot, nu, nu_dot, payload):
    """The wrench the ring applies to the payload with a floating base: the payload's rate of
    change of momentum in I, (force, moment about the ring centre) in R axes, (6,).

    :func:`models.dynamics.interface_load` fed the absolute twist and twist rate, no gravity.
    """
    orbit = p if not any(p.g) else dataclasses.replace(p, g=(0.0, 0.0, 0.0))
    return dyn.interface_load(orbit, q, absolute_twist(q, w, nu), absolute_twist_rate(q, w, wdot, nu, nu_dot),
                              payload)


def base_pose_rate(base_pose, nu):
    """d/dt of B's pose in I, (6,): base_pose = (position of B's origin in I [m], attitude
    (psi, theta, phi) with R_IB = Rz(phi) Ry(theta) Rx(psi) [rad]); rates R_IB V_B and
    E^-1 R_IB Omega (E of :func:`models.kinematics.euler_rate_matrix`, singular at theta = +-pi/2)."""
    R = kin.rotation(base_pose[3:6])
    return ca.vertcat(ca.mtimes(R, nu[0:3]),
                      ca.mtimes([kin.euler_rate_matrix_inv(base_pose[3:6]), R, nu[3:6]]))
