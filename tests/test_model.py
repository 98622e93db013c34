"""models.Model against independent computations (tests/reference.py, finite differences,
automatic differentiation of a separately written T, closed-form statics, simulation).

Tolerances: "round-off" comparisons use a relative 1e-9 (the computations involve a 6x6
solve with the leg matrix, condition number about 10 in the sampled box, and metre / radian
scales; double-precision round-off stays below 1e-12 relative). Finite differences derive
theirs from the step, see each test.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import models
import reference as ref
from conftest import POSE_BOX, in_workspace, sample_payload, sample_pose, sample_twist

RTOL = 1e-9  # round-off agreement, relative (see module docstring)
# Threefold symmetry: rotating the mechanism by +120 deg about x maps base and ring joint i to
# those of leg SIGMA[i] (beta: -12 -> 108, 12 -> 132, ...; rho: -48 -> 72, 48 -> 168, ...).
SIGMA = np.array([2, 3, 4, 5, 0, 1])


def v(x) -> np.ndarray:
    return np.array(x, dtype=float).reshape(-1)


def close(a, b, rtol=RTOL, scale=None) -> bool:
    """|a - b| <= rtol * scale elementwise, scale defaulting to max(|b|, 1 unit)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    s = max(float(np.max(np.abs(b))), 1.0) if scale is None else scale
    return bool(np.all(np.abs(a - b) <= rtol * s))


@pytest.fixture(scope="module")
def ground() -> models.Model:
    """A ground test stand: the docking axis vertical, gravity towards the base."""
    return models.Model(models.default().replace({"g": [-9.81, 0.0, 0.0]}))


# -- the reference and the sampling box ---------------------------------------------------
def test_reference_composite_equals_bodies(mech, states):
    """The composite body (parallel axis) and the body-by-body T agree: the reference's own check."""
    for q, w, _, pl in states:
        P = ref.payload_from_vector(pl)
        T1, T2 = ref.kinetic_energy(mech, q, w, P), ref.kinetic_energy_bodies(mech, q, w, P)
        assert T1 == pytest.approx(T2, rel=1e-12)


def test_sampling_box_is_mostly_inside_the_workspace(model):
    """The box around home is 99 % workspace; its central 60 % (all 64 corners) entirely."""
    p = model.params
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * 6)).reshape(6, -1).T
    assert all(in_workspace(p.q_home + 0.6 * c * POSE_BOX) for c in corners)
    r = np.random.default_rng(0)
    inside = [in_workspace(p.q_home + r.uniform(-1, 1, 6) * POSE_BOX) for _ in range(1000)]
    assert np.mean(inside) > 0.95
    assert not in_workspace(p.q_home + np.array([-0.15, -0.1, -0.1, -0.1, 0.1, -0.1]))


# -- kinematics ---------------------------------------------------------------------------
def test_home_pose_is_alpha_zero(model, mech):
    out = model.ik(model.params.q_home)
    assert close(out["alpha"], np.zeros(6), 1e-12)  # (L - L0) / lambda: round-off of L only
    assert close(out["leg_length"], mech.L0, 1e-14)


def test_ik_matches_reference(model, mech, poses):
    for q in poses:
        out = model.ik(q)
        # alpha = dL / lambda: leg lengths are exact to ~1e-16 m, so alpha to ~1e-13 rad.
        assert close(out["alpha"], ref.ik(mech, q), scale=1.0), q
        L = ref.leg_lengths(mech, q)
        assert close(out["leg_length"], L, 1e-14), q
        u = ref.leg_vectors(mech, q) / L[:, None]
        assert close(out["leg_direction"], u, 1e-14), q
        x_R = ref.rotation(q[3:]) @ ref.E_X
        assert close(out["base_angle"], np.arccos(u[:, 0]), 1e-12), q
        assert close(out["ring_angle"], np.arccos(u @ x_R), 1e-12), q


def test_leg_matrix_and_angle_rates_match_reference(model, mech, poses, rng):
    for q in poses:
        w = sample_twist(rng)
        assert close(v(model["pose_rate"](q, w)), ref.pose_rate(q, w), 1e-12)
        assert close(model["leg_matrix"](q), ref.leg_matrix(mech, q), 1e-12)


def test_fk_inverts_ik(model, mech, poses):
    for q in poses:
        alpha = ref.ik(mech, q)
        q_fk = model.fk(alpha)
        # FK stops at a leg-length residual of 1e-12 m; the pose error is that times the
        # conditioning of A (about 10 here): 1e-10 in m and rad.
        assert close(q_fk, q, 1e-10, scale=1.0), (q, q_fk)
        assert close(ref.ik(mech, q_fk), alpha, 1e-12 / mech.lam * 10, scale=1.0)


def test_fk_warm_start_follows_a_path(model, mech, poses):
    """FK from the previous pose along a path (the spec's continuation) finds each pose."""
    q_prev = model.params.q_home
    for s in np.linspace(0.0, 1.0, 6):
        q = model.params.q_home + s * (poses[3] - model.params.q_home)
        q_prev = model.fk(ref.ik(mech, q), q_prev)
        assert close(q_prev, q, 1e-10, scale=1.0)


@pytest.mark.parametrize("alpha, match", [
    ([1e4, -1e4, 0, 0, 0, 0], "did not converge"),          # a negative leg length: no pose
    ([-500.0, 0, 0, 0, 0, 0], "did not converge"),          # L = 0.648 - 0.796 m < 0
    ([math.nan, 0, 0, 0, 0, 0], "6 finite numbers"),
    ([math.inf, 0, 0, 0, 0, 0], "6 finite numbers"),
    ([0, 0, 0, 0, 0], "6 finite numbers"),
])
def test_fk_refuses_unreachable_angles(model, alpha, match):
    with pytest.raises(models.KinematicsError, match=match):
        model.fk(alpha)


def test_jacobian_against_finite_differences(model, mech, poses, rng):
    """K^-1 w equals d alpha / dt when the ring moves with the constant twist w.

    The pose moves exactly: p(t) = p + t v, R(t) = exp(t [omega]x) R. Central differences of
    the leg lengths err by h^2 / 6 |L'''| + eps L / h; with |v| <= 1 m/s, |omega| <= 1 rad/s
    and metre-scale legs, |L'''| / 6 stays below about 3 m/s^3 (measured 1.2), so the bound
    10 h^2 m/s holds with margin, while roundoff is 1e-16 / h. Richardson extrapolation
    (O(h^4)) must then close the gap to round-off: a wrong K fails both.
    """
    h = 1e-4
    for q in poses:
        w = sample_twist(rng, 1.0, 1.0)
        R0 = ref.rotation(q[3:])

        def L_at(t):
            return ref.ik_pr(mech, q[:3] + t * w[:3], ref.exp_rotation(w[3:], t) @ R0) * mech.lam

        def cd(step):
            return (L_at(step) - L_at(-step)) / (2 * step)

        K = np.array(model["jacobian"](q))
        Ldot = np.linalg.solve(K, w) * mech.lam  # alpha_dot = K^-1 w, in leg rates [m/s]
        assert np.max(np.abs(cd(h) - Ldot)) < 10 * h**2, q
        rich = (4 * cd(h) - cd(2 * h)) / 3
        assert np.max(np.abs(rich - Ldot)) < 1e-10, q
        # and K = lambda A^-1 with the reference's A (dL/dt = A w)
        assert close(K, mech.lam * np.linalg.inv(ref.leg_matrix(mech, q)), 1e-12, scale=float(np.abs(K).max()))


def test_input_rates_and_accelerations_match_reference(model, mech, states):
    for q, w, wd, _ in states:
        a, ad, add = model.alpha_state(q, w, wd)
        assert close(ad, ref.leg_matrix(mech, q) @ w / mech.lam, 1e-12)
        assert close(add, ref.leg_accelerations(mech, q, w, wd) / mech.lam, 1e-12)


def test_pose_state_inverts_alpha_state(model, states):
    for q, w, wd, _ in states:
        a, ad, add = model.alpha_state(q, w, wd)
        q2, w2, wd2 = model.pose_state(a, ad, add)
        assert close(q2, q, 1e-10, scale=1.0)
        assert close(w2, w, 1e-9)
        assert close(wd2, wd, 1e-9)


def test_threefold_symmetry(model, poses):
    """Rotating a pose by 120 deg about x permutes the legs: alpha'[SIGMA[i]] = alpha[i]."""
    p = model.params
    beta, rho = np.degrees(p.beta), np.degrees(p.rho)
    # the permutation follows from the tables
    assert np.allclose((beta + 120 - beta[SIGMA] + 180) % 360 - 180, 0, atol=1e-9)
    assert np.allclose((rho + 120 - rho[SIGMA] + 180) % 360 - 180, 0, atol=1e-9)
    Rx = ref.rot_x(2 * math.pi / 3)
    for q in poses:
        R = ref.rotation(q[3:])
        q_rot = np.concatenate([Rx @ q[:3], ref.angles_from_rotation(Rx @ R @ Rx.T)])
        a, a_rot = model.ik(q)["alpha"], model.ik(q_rot)["alpha"]
        assert close(a_rot[SIGMA], a, 1e-9, scale=max(1.0, np.abs(a).max())), q


# -- mass matrix and energy ---------------------------------------------------------------
def test_mass_matrix_is_spd_and_gives_the_kinetic_energy(model, mech, states, rng):
    J_in = model.params.J_in
    for q, _, _, pl in states:
        M = model.mass_matrix(q, pl)
        assert np.allclose(M, M.T, rtol=0, atol=1e-13 * np.abs(M).max())
        # M = J_in 1 + K^T M_b K with M_b positive semi-definite: every eigenvalue >= J_in.
        assert np.linalg.eigvalsh(M).min() >= J_in * (1 - 1e-9)
        for _ in range(3):
            ad = rng.uniform(-50, 50, 6)  # rad/s (0.08 m/s of leg rate)
            w = np.array(model["jacobian"](q)) @ ad
            T_ref = ref.kinetic_energy(mech, q, w, ref.payload_from_vector(pl))
            assert 0.5 * ad @ M @ ad == pytest.approx(T_ref, rel=1e-10)
            assert model.kinetic_energy(q, w, pl) == pytest.approx(T_ref, rel=1e-12)


def test_mass_matrix_sampled_widely_is_spd(model, rng):
    """SPD all over the sampling box, with and without a heavy offset payload."""
    for k in range(40):
        pl = sample_payload(rng, 12000.0) if k % 2 else np.zeros(models.PAYLOAD_SIZE)
        M = model.mass_matrix(sample_pose(rng), pl)
        assert np.allclose(M, M.T, rtol=0, atol=1e-13 * np.abs(M).max())
        assert np.linalg.eigvalsh(M).min() >= model.params.J_in * (1 - 1e-9)


# -- dynamics -----------------------------------------------------------------------------
def test_newton_euler_matches_reference(model, mech, states, rng):
    for q, w, wd, pl in states:
        W = np.concatenate([rng.uniform(-500, 500, 3), rng.uniform(-200, 200, 3)])
        tau = model.inverse_dynamics_pose(q, w, wd, W, pl)
        tau_ref = ref.inverse_dynamics_pose(mech, q, w, wd, W, ref.payload_from_vector(pl))
        assert close(tau, tau_ref), (tau, tau_ref)


def test_newton_euler_equals_lagrange_euler(model, states, rng):
    """The pose-space Newton-Euler and the alpha-space Christoffel form give the same tau."""
    for q, w, wd, pl in states:
        W = np.concatenate([rng.uniform(-500, 500, 3), rng.uniform(-200, 200, 3)])
        _, ad, add = model.alpha_state(q, w, wd)
        tau_ne = model.inverse_dynamics_pose(q, w, wd, W, pl)
        tau_le = v(model["inverse_dynamics"](q, ad, add, W, pl))
        assert close(tau_le, tau_ne), (tau_le, tau_ne)


def test_alpha_wrapper_uses_fk(model, mech, states):
    """Model.inverse_dynamics(alpha, ...) finds the pose by FK and agrees with the pose form."""
    q, w, wd, pl = states[2]
    a, ad, add = model.alpha_state(q, w, wd)
    tau = model.inverse_dynamics(a, ad, add, None, pl)
    assert close(tau, ref.inverse_dynamics_pose(mech, q, w, wd, None, ref.payload_from_vector(pl)), 1e-8)


def test_inverse_and_forward_dynamics_invert_each_other(model, states, rng):
    for q, w, wd, pl in states:
        W = np.concatenate([rng.uniform(-500, 500, 3), rng.uniform(-200, 200, 3)])
        _, ad, add = model.alpha_state(q, w, wd)
        tau = v(model["inverse_dynamics"](q, ad, add, W, pl))
        assert close(v(model["forward_dynamics"](q, ad, tau, W, pl)), add), "alpha-space"
        tau_p = v(model["inverse_dynamics_pose"](q, w, wd, W, pl))
        assert close(v(model["forward_dynamics_pose"](q, w, tau_p, W, pl)), wd), "pose-space"
        # and across: alpha-space torques drive the pose-space forward dynamics
        assert close(v(model["forward_dynamics_pose"](q, w, tau, W, pl)), wd, 1e-8), "crossed"
        assert close(v(model["dynamics_residual"](q, w, wd, tau_p, W, pl)), np.zeros(6), scale=1.0 + np.abs(W).max())


def _lagrangian_tau(mech: ref.Mechanism, payload: ref.Payload) -> ca.Function:
    """(q, qd, qdd) -> (alpha, alpha_dot, alpha_ddot, d/dt(dT/d alpha_dot) - dT/d alpha, M).

    Written here from model.md, independently of models/: T(q, qd) in the pose coordinates
    (angle rates qd, omega from them), alpha(q) in closed form; CasADi differentiates T. The
    pose coordinates are valid generalized coordinates, and the Euler-Lagrange expression is a
    covector: E_alpha = (d alpha / d q)^-T E_q.
    """
    q, qd, qdd = ca.SX.sym("q", 6), ca.SX.sym("qd", 6), ca.SX.sym("qdd", 6)
    psi, th, ph = q[3], q[4], q[5]

    def rx(a):
        return ca.blockcat([[1, 0, 0], [0, ca.cos(a), -ca.sin(a)], [0, ca.sin(a), ca.cos(a)]])

    def ry(a):
        return ca.blockcat([[ca.cos(a), 0, ca.sin(a)], [0, 1, 0], [-ca.sin(a), 0, ca.cos(a)]])

    def rz(a):
        return ca.blockcat([[ca.cos(a), -ca.sin(a), 0], [ca.sin(a), ca.cos(a), 0], [0, 0, 1]])

    R = rz(ph) @ ry(th) @ rx(psi)
    omega = (rz(ph) @ ry(th))[:, 0] * qd[3] + rz(ph)[:, 1] * qd[4] + ca.DM([0, 0, 1]) * qd[5]
    v_ = qd[0:3]
    alpha = ca.vertcat(*[
        (ca.norm_2(q[0:3] + R @ ca.DM(mech.b[i]) - ca.DM(mech.a[i])) - mech.L0[i]) / mech.lam
        for i in range(6)])
    J = ca.jacobian(alpha, q)
    ad = J @ qd
    m, c, I_c = ref.composite(mech, payload)
    vc = v_ + ca.cross(omega, R @ ca.DM(c))
    om_R = R.T @ omega
    T = 0.5 * mech.J_in * ca.dot(ad, ad) + 0.5 * m * ca.dot(vc, vc) + 0.5 * ca.dot(om_R, ca.DM(I_c) @ om_R)
    p_ = ca.gradient(T, qd)
    E_q = ca.jacobian(p_, q) @ qd + ca.jacobian(p_, qd) @ qdd - ca.gradient(T, q)
    E_alpha = ca.solve(J.T, E_q)
    add = J @ qdd + ca.jacobian(ad, q) @ qd
    Jinv = ca.inv(J)
    M = Jinv.T @ ca.hessian(T, qd)[0] @ Jinv
    return ca.Function("lagrange", [q, qd, qdd], [alpha, ad, add, E_alpha, M])


def test_christoffel_form_equals_autodiff_of_T(model, mech, states):
    """inverse_dynamics (M alpha_ddot + C alpha_dot, no load) = d/dt(dT/d alpha_dot) - dT/d alpha."""
    for q, w, wd, pl in states:
        f = _lagrangian_tau(mech, ref.payload_from_vector(pl))
        qd = ref.pose_rate(q, w)
        qdd = np.random.default_rng(7).uniform(-0.5, 0.5, 6)
        alpha, ad, add, E_alpha, M = (np.array(x) for x in f(q, qd, qdd))
        ad, add, E_alpha = v(ad), v(add), v(E_alpha)
        assert close(v(model.ik(q)["alpha"]), v(alpha), scale=1.0)
        assert close(model.mass_matrix(q, pl), M, 1e-10, scale=float(np.abs(M).max()))
        tau = v(model["inverse_dynamics"](q, ad, add, np.zeros(6), pl))
        assert close(tau, E_alpha), (tau, E_alpha)
        # the velocity terms alone (alpha_ddot = 0): C alpha_dot
        h = v(model["coriolis"](q, ad, pl))
        h_ad = E_alpha - M @ add
        assert close(h, h_ad, scale=float(np.abs(E_alpha).max())), (h, h_ad)


def test_christoffel_form_equals_autodiff_through_the_fk_rootfinder(model, states):
    """Second route: T(alpha, alpha_dot) in MX through Model.in_alpha (FK rootfinder, its
    derivatives by the implicit function theorem); CasADi forms the Euler-Lagrange expression."""
    a, ad, add, pl = (ca.MX.sym(n, k) for n, k in (("a", 6), ("ad", 6), ("add", 6), ("pl", 10)))
    T = model.in_alpha("kinetic_energy")(a, model.in_alpha("jacobian")(a) @ ad, pl)
    p_ = ca.gradient(T, ad)
    E = ca.Function("E", [a, ad, add, pl],
                    [ca.jacobian(p_, a) @ ad + ca.jacobian(p_, ad) @ add - ca.gradient(T, a)])
    rng = np.random.default_rng(11)
    for q, w, _, plv in states[:3]:
        alpha = model.ik(q)["alpha"]
        adv, addv = rng.uniform(-50, 50, 6), rng.uniform(-50, 50, 6)
        tau = v(model["inverse_dynamics"](q, adv, addv, np.zeros(6), plv))
        assert close(v(E(alpha, adv, addv, plv)), tau, scale=float(np.abs(tau).max())), q


def test_in_alpha_and_rootfinder_agree_with_fk(model, poses):
    mm = model.in_alpha("mass_matrix")
    pl = models.payload_vector(500.0, [50.0, 60.0, 70.0], [0.5, 0.1, 0.0])
    for q in poses[1:4]:
        alpha = model.ik(q)["alpha"]
        q_rf = v(model["forward_kinematics_rootfinder"](model.params.q_home, alpha))
        assert close(q_rf, q, 1e-10, scale=1.0)
        assert close(np.array(mm(alpha, pl)), model.mass_matrix(q, pl), 1e-9)


def test_uniform_extension_is_axial(model, mech):
    """Equal angles: by symmetry the ring moves along the axis, x = sqrt(L^2 - d^2)."""
    d2 = mech.L0[0] ** 2 - mech.h_0 ** 2  # squared lateral span of a leg (same for all six)
    for a in (-40.0, 60.0, 120.0):
        L = mech.L0[0] + mech.lam * a
        q = model.fk(np.full(6, a))
        assert close(q, [math.sqrt(L * L - d2), 0, 0, 0, 0, 0], 1e-10, scale=1.0)


def test_singularity_measure_and_conditioning_match_reference(model, mech, poses):
    det_home = np.linalg.det(ref.leg_matrix(mech, mech.q_home))
    for q in poses:
        A = ref.leg_matrix(mech, q)
        ratio = np.linalg.det(A) / det_home
        assert float(model["singularity"](q)) == pytest.approx(ratio, rel=1e-10)
        c = model.conditioning(q)
        s = np.linalg.svd(A, compute_uv=False)
        assert c["det_ratio"] == pytest.approx(ratio, rel=1e-10)
        assert c["sigma_min"] == pytest.approx(s[-1], rel=1e-10)
        assert c["condition"] == pytest.approx(s[0] / s[-1], rel=1e-10)


def test_default_payload_of_the_model_is_used(mech, states):
    q, w, wd, pl = states[1]
    m = models.Model(payload=pl)
    tau_ref = ref.inverse_dynamics_pose(mech, q, w, wd, None, ref.payload_from_vector(pl))
    assert close(m.inverse_dynamics_pose(q, w, wd), tau_ref)
    assert m.kinetic_energy(q, w) == pytest.approx(ref.kinetic_energy(mech, q, w, ref.payload_from_vector(pl)), rel=1e-12)


def _fd_dM(model, q, pl, i, h=1e-2):
    """dM/d alpha_i by central differences through FK, error O(h^2)."""
    alpha = model.ik(q)["alpha"]
    e = np.zeros(6)
    e[i] = h
    Mp = model.mass_matrix(model.fk(alpha + e, q), pl)
    Mm = model.mass_matrix(model.fk(alpha - e, q), pl)
    return (Mp - Mm) / (2 * h)


def test_paper_terms_are_the_literal_formula(model, states):
    """coriolis_paper is (3.14) as printed: sum_k dJ_ki/da_i (a'_k^2 - 1/2 a'_k a'_i).

    dJ/d alpha_i by central differences with h = 0.01 rad (16 um of leg): M varies on the
    scale of the leg length (~0.6 m = 400 rad), so the O(h^2) error is ~ (h / 400 rad)^2 ~ 1e-9
    relative; 1e-6 leaves margin for round-off (eps |M| / h).
    """
    q, w, wd, pl = states[1]
    _, ad, _ = model.alpha_state(q, w, wd)
    h_paper = v(model["coriolis_paper"](q, ad, pl))
    expected = np.zeros(6)
    for i in range(6):
        col = _fd_dM(model, q, pl, i)[:, i]
        expected[i] = col @ ad**2 - 0.5 * (col @ ad) * ad[i]
    assert close(h_paper, expected, 1e-6, scale=float(np.abs(expected).max())), (h_paper, expected)
    # and the literal inverse dynamics is M alpha_ddot + those terms - the literal (3.13) load
    W = np.array([100.0, -50.0, 30.0, 10.0, -5.0, 8.0])
    add = np.linspace(-20, 20, 6)
    tau_paper = v(model["inverse_dynamics_paper"](q, ad, add, W, pl))
    expected_tau = model.mass_matrix(q, pl) @ add + h_paper - v(model["generalized_load_paper"](q, W))
    assert close(tau_paper, expected_tau)


def test_generalized_load_is_virtual_work(model, mech, states, rng):
    """Q . alpha_dot = W . w for every motion (Q = K^T W); the paper's (3.13) uses angle rates."""
    for q, w, _, _ in states:
        W = np.concatenate([rng.uniform(-500, 500, 3), rng.uniform(-200, 200, 3)])
        ad = ref.leg_matrix(mech, q) @ w / mech.lam
        Q = v(model["generalized_load"](q, W))
        assert Q @ ad == pytest.approx(W @ w, rel=1e-10, abs=1e-9)
        Q_paper = v(model["generalized_load_paper"](q, W))
        assert Q_paper @ ad == pytest.approx(W[:3] @ w[:3] + W[3:] @ ref.pose_rate(q, w)[3:], rel=1e-10, abs=1e-9)


def test_power_balance_along_a_simulated_motion(model, mech, rng):
    """T(t1) - T(t0) = int (tau + Q) . alpha_dot dt on a driven, loaded motion (solve_ivp).

    The integrator's tolerance (rtol 1e-10) bounds the error; 1e-7 of the work done is
    three orders above it and far below any model error (a wrong term shows at O(1)).
    """
    pl = sample_payload(rng, 500.0)
    P = ref.payload_from_vector(pl)
    fd, J = model["forward_dynamics_pose"], model["generalized_load"]

    def tau_of(t):
        return 0.05 * np.sin(2 * np.pi * (t / 1.3 + np.arange(6) / 6))

    def wrench_of(t):
        return np.array([-20 * np.cos(3 * t), 10.0, 5 * t, 4.0, -3 * np.sin(2 * t), 2.0])

    def rhs(t, y):
        q, w = y[:6], y[6:12]
        tau, W = tau_of(t), wrench_of(t)
        ad = ref.leg_matrix(mech, q) @ w / mech.lam
        power = (tau + v(J(q, W))) @ ad
        return np.concatenate([ref.pose_rate(q, w), v(fd(q, w, tau, W, pl)), [power], [abs(power)]])

    q0 = model.params.q_home + np.array([0.02, 0.01, -0.01, 0.02, 0.01, -0.02])
    w0 = np.array([0.01, -0.02, 0.01, 0.05, -0.04, 0.03])
    sol = solve_ivp(rhs, (0.0, 1.0), np.concatenate([q0, w0, [0.0, 0.0]]), method="DOP853",
                    rtol=1e-10, atol=1e-12)
    assert sol.success
    qe, we, work, activity = sol.y[:6, -1], sol.y[6:12, -1], sol.y[12, -1], sol.y[13, -1]
    assert np.max(np.abs(qe - q0)) < 0.1  # stayed well inside the box
    dT = ref.kinetic_energy(mech, qe, we, P) - ref.kinetic_energy(mech, q0, w0, P)
    assert abs(dT) > 0.1 * activity  # the motion really exchanges energy
    assert dT == pytest.approx(work, abs=1e-7 * activity), (dT, work)


def _free_motion(model, mech, name, y0, t_end, pl):
    fd = model[name]
    zero = np.zeros(6)

    def rhs(t, y):
        q, ad = y[:6], y[6:]
        w = mech.lam * np.linalg.solve(ref.leg_matrix(mech, q), ad)
        return np.concatenate([ref.pose_rate(q, w), v(fd(q, ad, zero, zero, pl))])

    sol = solve_ivp(rhs, (0.0, t_end), y0, method="DOP853", rtol=1e-12, atol=1e-14, dense_output=False,
                    t_eval=np.linspace(0.0, t_end, 21))
    assert sol.success, sol.message
    T = [0.5 * y[6:] @ model.mass_matrix(y[:6], pl) @ y[6:] for y in sol.y.T]
    return sol, np.array(T)


@pytest.mark.parametrize("pl", [
    np.zeros(models.PAYLOAD_SIZE),
    models.payload_vector(2000.0, [400.0, 900.0, 900.0], [1.0, 0.05, -0.05]),
], ids=["no payload", "2 t offset payload"])
def test_free_motion_conserves_energy_and_paper_form_does_not(model, mech, pl):
    """tau = 0, no load: the exact form conserves T over 2 s; the literal (3.14) does not.

    rtol 1e-12 in the integrator keeps the numerical drift near 1e-12; 1e-8 is the spec's
    tolerance. The ring spins at 0.04-0.05 rad/s about all three axes (0.1 rad in 2 s, staying
    in the workspace) so that the cross terms the paper drops are of the order of the kept
    ones: the literal form's drift is then a few 1e-3 (its relative drift grows linearly with
    the speed at a fixed duration).
    """
    q0 = model.params.q_home + np.array([0.01, 0.005, -0.005, 0.01, -0.01, 0.005])
    w0 = np.array([0.005, 0.005, -0.005, 0.05, -0.0375, 0.0375])
    ad0 = ref.leg_matrix(mech, q0) @ w0 / mech.lam
    y0 = np.concatenate([q0, ad0])
    sol, T = _free_motion(model, mech, "forward_dynamics", y0, 2.0, pl)
    assert np.max(np.abs(sol.y[3:6] - q0[3:, None])) > 0.05  # a real rotation
    assert all(in_workspace(q) for q in sol.y[:6].T)
    drift = float(np.max(np.abs(T / T[0] - 1)))
    assert drift < 1e-8, f"exact form: relative drift of T {drift:.3g} over 2 s"
    # the same energy, from the reference, at the end
    w_end = mech.lam * np.linalg.solve(ref.leg_matrix(mech, sol.y[:6, -1]), sol.y[6:, -1])
    T_end = ref.kinetic_energy(mech, sol.y[:6, -1], w_end, ref.payload_from_vector(pl))
    assert T_end == pytest.approx(T[0], rel=1e-8)
    _, T_paper = _free_motion(model, mech, "forward_dynamics_paper", y0, 2.0, pl)
    drift_paper = float(np.max(np.abs(T_paper / T_paper[0] - 1)))
    msg = f"the literal (3.14) drifts {drift_paper:.3g} relative over 2 s, the exact form {drift:.3g}"
    assert drift_paper > 1e-4, msg
    assert drift_paper > 1e4 * max(drift, 1e-12), msg


# -- statics ------------------------------------------------------------------------------
def test_axial_force_at_home_is_shared_equally(model, mech):
    """F = (-Fx, 0, 0) at the ring centre, at rest at home: each leg carries f = Fx / (6 u_x),
    tau = lambda f (the legs push back, tau > 0 extends them) and tau = -Q."""
    Fx = 1000.0
    W = np.array([-Fx, 0, 0, 0, 0, 0])
    q = model.params.q_home
    u_x = mech.h_0 / mech.L0[0]
    tau_expected = np.full(6, mech.lam * Fx / (6 * u_x))
    Q = v(model["generalized_load"](q, W))
    assert close(-Q, tau_expected, 1e-12, scale=tau_expected[0])
    zero = np.zeros(6)
    tau = v(model["inverse_dynamics"](q, zero, zero, W, np.zeros(models.PAYLOAD_SIZE)))
    assert close(tau, tau_expected, 1e-12, scale=tau_expected[0])
    assert close(model.inverse_dynamics_pose(q, zero, zero, W), tau_expected, 1e-12, scale=tau_expected[0])
    assert close(model.inverse_dynamics(zero, zero, zero, W), tau_expected, 1e-12, scale=tau_expected[0])


def test_ground_stand_torques_hold_the_weight(ground, mech):
    """g = (-9.81, 0, 0): at rest at home, with a payload on the axis, each leg carries
    m g / (6 u_x); the interface load is the payload's weight, axial."""
    m_p = 300.0
    pl = models.payload_vector(m_p, [30.0, 20.0, 20.0], [0.4, 0.0, 0.0])
    q, zero = ground.params.q_home, np.zeros(6)
    u_x = mech.h_0 / mech.L0[0]
    tau_expected = np.full(6, mech.lam * (mech.m_r + m_p) * 9.81 / (6 * u_x))
    s = tau_expected[0]
    assert close(v(ground["inverse_dynamics"](q, zero, zero, zero, pl)), tau_expected, 1e-12, scale=s)
    assert close(ground.inverse_dynamics_pose(q, zero, zero, None, pl), tau_expected, 1e-12, scale=s)
    loads = ground.interface_loads(q, zero, zero, pl)
    assert loads["axial"] == pytest.approx(m_p * 9.81, rel=1e-12)
    assert loads["lateral"] == pytest.approx(0.0, abs=1e-9)
    assert loads["bending"] == pytest.approx(0.0, abs=1e-9)


def test_ground_stand_dynamics_match_reference(ground, states, rng):
    mech_g = ref.Mechanism.from_mapping(ground.params.to_dict())
    assert mech_g.g == (-9.81, 0.0, 0.0)
    for q, w, wd, pl in states:
        tau = ground.inverse_dynamics_pose(q, w, wd, None, pl)
        tau_ref = ref.inverse_dynamics_pose(mech_g, q, w, wd, None, ref.payload_from_vector(pl))
        assert close(tau, tau_ref), (tau, tau_ref)
        _, ad, add = ground.alpha_state(q, w, wd)
        assert close(v(ground["inverse_dynamics"](q, ad, add, np.zeros(6), pl)), tau_ref)


# -- interface load -----------------------------------------------------------------------
def test_interface_load_matches_payload_momentum_rate(model, mech, states):
    for q, w, wd, pl in states:
        P = ref.payload_from_vector(pl)
        F, M = model["interface_load"](q, w, wd, pl)
        F_ref, M_ref = ref.interface_load(mech, q, w, wd, P)
        assert close(v(F), F_ref, scale=max(1.0, np.abs(F_ref).max()))
        assert close(v(M), M_ref, scale=max(1.0, np.abs(M_ref).max()))
        loads = model.interface_loads(q, w, wd, pl)
        assert loads["axial"] == pytest.approx(F_ref[0], rel=1e-9, abs=1e-9)
        assert loads["lateral"] == pytest.approx(math.hypot(F_ref[1], F_ref[2]), rel=1e-9, abs=1e-9)
        assert loads["bending"] == pytest.approx(math.hypot(M_ref[1], M_ref[2]), rel=1e-9, abs=1e-9)
        assert loads["torsion"] == pytest.approx(M_ref[0], rel=1e-9, abs=1e-9)


def test_interface_load_closes_the_ring_balance(model, mech, states):
    """Ring alone: legs + the payload's reaction = the ring's momentum rate (Newton's third law)."""
    q, w, wd, pl = states[2]
    P = ref.payload_from_vector(pl)
    assert P.mass > 0
    F_R, M_R = (v(x) for x in model["interface_load"](q, w, wd, pl))
    R = ref.rotation(q[3:])
    reaction = -np.concatenate([R @ F_R, R @ M_R])  # the payload pushes back on the ring
    tau_ring_only = ref.inverse_dynamics_pose(mech, q, w, wd, reaction, ref.Payload())
    assert close(model.inverse_dynamics_pose(q, w, wd, None, pl), tau_ring_only)
