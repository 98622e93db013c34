"""A floating base (models/two_body.py, models/base.py) against independent computations: the
numpy reference of three free bodies in the inertial frame (tests/reference_two_body.py), its
own RK4 integration, the conservation laws along simulated motions, and the two limits of
models/MODEL.md (an infinitely heavy base; pure axial motion with the reduced mass).

Tolerances: pointwise comparisons are round-off: relative 1e-11 of the largest value compared
(the residuals' terms reach 1e5 N and N m; the forward dynamics solve a 6x6 system whose
condition number is about 1e2 here, so round-off stays near 1e-14 relative, measured 1e-16).
Integrated comparisons take theirs from the integrator, see each test.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import models
import reference as ref
import reference_two_body as rt
from conftest import in_workspace, sample_twist
from models import Base, ParameterError, base_from_request

ROUND_OFF = 1e-11  # relative, of the largest value compared (module docstring)


def v(x) -> np.ndarray:
    return np.array(x, dtype=float).reshape(-1)


def close(a, b, rtol: float = ROUND_OFF, scale: float | None = None) -> bool:
    """|a - b| <= rtol * scale elementwise, scale defaulting to max(|b|, 1 unit)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    s = max(float(np.max(np.abs(b))), 1.0) if scale is None else scale
    return bool(np.all(np.abs(a - b) <= rtol * s))


def sample_base(rng: np.random.Generator, mass: float | None = None, velocity: bool = True) -> Base:
    """A vehicle of 5 to 60 t (or ``mass``), radii of gyration 1.5 to 3 m about axes turned at
    random (a full inertia, triangle inequality kept), its centre of mass 2 to 6 m behind B's
    origin and off the axis by up to 0.5 m, moving at up to 0.1 m/s and 0.02 rad/s."""
    m = rng.uniform(5e3, 6e4) if mass is None else mass
    d = np.sort(m * rng.uniform(1.5, 3.0, 3) ** 2)
    d[2] = min(d[2], d[0] + d[1])
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    I = Q @ np.diag(d) @ Q.T
    com = [-rng.uniform(2.0, 6.0), *rng.uniform(-0.5, 0.5, 2)]
    nu = sample_twist(rng, 0.1, 0.02) if velocity else np.zeros(6)
    return Base(mass=m, inertia=0.5 * (I + I.T), com=com, velocity=nu)


def free_body(base: Base) -> rt.FreeBody:
    return rt.FreeBody(base.mass, base.com, base.inertia)


@pytest.fixture(scope="module")
def cases(states):
    """The six seeded states of conftest with a base, its twist and rate, torques and a frame."""
    r = np.random.default_rng(20240612)
    out = []
    for q, w, wd, pl in states:
        base = sample_base(r)
        out.append({"q": q, "w": w, "wdot": wd, "payload": pl, "base": base, "nu": base.twist,
                    "nu_dot": sample_twist(r, 0.05, 0.01), "tau": r.uniform(-3.0, 3.0, 6),
                    "R_IB": ref.rotation(r.uniform(-1.0, 1.0, 3)), "r_B": r.normal(size=3)})
    return out


# -- the reference's own checks ----------------------------------------------------------------
def test_reference_converts_relative_to_absolute_and_back(cases):
    for c in cases:
        st = rt.absolute_state(c["q"], c["w"], c["nu"], c["R_IB"], c["r_B"])
        q, w, nu = rt.relative_state(st)
        assert close(q, c["q"]) and close(w, c["w"]) and close(nu, c["nu"])
        acc = rt.absolute_accelerations(c["q"], c["w"], c["wdot"], c["nu"], c["nu_dot"], c["R_IB"])
        wd, nud = rt.relative_accelerations(st, acc)
        assert close(wd, c["wdot"]) and close(nud, c["nu_dot"])


def test_reference_rk4_keeps_the_momentum_to_its_order(mech, cases):
    """The reference's own motion: its momentum drifts only by RK4's error, which falls by 2^4
    when the step is halved (8 allows for the next order), and is below 1e-9 of the momentum
    exchanged at h = 0.005 s (a missing force or moment would drift at O(1) of it)."""
    c = cases[2]
    pl = ref.payload_from_vector(c["payload"])
    st0 = rt.absolute_state(c["q"], c["w"], c["nu"])
    body = free_body(c["base"])
    P0, H0 = rt.momentum(mech, body, pl, st0)
    drifts, exchanged = [], []
    for steps in (10, 20):
        end = rt.simulate(mech, body, pl, st0, lambda t: c["tau"] * math.cos(3 * t), 0.1, steps)[-1]
        P1, H1 = rt.momentum(mech, body, pl, end)
        drifts.append(np.array([np.abs(P1 - P0).max(), np.abs(H1 - H0).max()]))
        v_B = end.v_O + np.cross(end.Om, end.R_IB @ body.c) - (st0.v_O + np.cross(st0.Om, st0.R_IB @ body.c))
        exchanged.append(body.mass * np.abs(v_B).max())
    assert exchanged[-1] > 10.0  # N s: the legs did push the bodies apart
    assert np.all(drifts[1] < drifts[0] / 8), drifts
    assert np.all(drifts[1] < 1e-9 * exchanged[-1] * np.array([1.0, 10.0])), drifts  # H: lever arms < 10 m


# -- pointwise against the reference -------------------------------------------------------------
def test_residual_matches_reference(model, mech, cases):
    """Both bodies' Newton-Euler residual at arbitrary (not dynamic) accelerations: the
    composite's moment about the ring centre, the base's about its centre of mass, B axes."""
    f = model["two_body_residual"]
    for c in cases:
        r = v(f(c["q"], c["w"], c["wdot"], c["nu"], c["nu_dot"], c["tau"], c["payload"], c["base"].vector()))
        r_ref = rt.residual(mech, free_body(c["base"]), ref.payload_from_vector(c["payload"]), c["q"], c["w"],
                            c["wdot"], c["nu"], c["nu_dot"], c["tau"])
        assert close(r, r_ref), (r, r_ref)


def test_forward_dynamics_matches_reference(model, mech, cases):
    """The reference solves its 12 inertial-frame equations in absolute accelerations, B turned
    and displaced in I (the relative dynamics must not depend on where B is)."""
    fd, res = model["two_body_forward_dynamics"], model["two_body_residual"]
    for c in cases:
        b = c["base"].vector()
        wd, nud = (v(x) for x in fd(c["q"], c["w"], c["nu"], c["tau"], c["payload"], b))
        st = rt.absolute_state(c["q"], c["w"], c["nu"], c["R_IB"], c["r_B"])
        acc = rt.forward_dynamics(mech, free_body(c["base"]), ref.payload_from_vector(c["payload"]), st, c["tau"])
        wd_ref, nud_ref = rt.relative_accelerations(st, acc)
        assert close(wd, wd_ref) and close(nud, nud_ref), (wd, wd_ref, nud, nud_ref)
        r = v(res(c["q"], c["w"], wd, c["nu"], nud, c["tau"], c["payload"], b))
        assert close(r, np.zeros(12), scale=1e5), r  # N, N m: the residual's terms' size
        assert close(v(model["base_acceleration"](c["q"], c["w"], wd, c["nu"], c["tau"], b)), nud)


def test_absolute_twist_and_rate_match_reference(model, cases):
    for c in cases:
        st = rt.absolute_state(c["q"], c["w"], c["nu"])
        acc = rt.absolute_accelerations(c["q"], c["w"], c["wdot"], c["nu"], c["nu_dot"])
        assert close(v(model["absolute_twist"](c["q"], c["w"], c["nu"])), np.concatenate([st.v_c, st.W]))
        assert close(v(model["absolute_twist_rate"](c["q"], c["w"], c["wdot"], c["nu"], c["nu_dot"])),
                     np.concatenate([acc.a_c, acc.W_dot]))


def test_momentum_energy_and_centre_of_mass_match_reference(model, mech, cases):
    """In B axes from models/, in I from the reference (B turned in I): R_IB maps one to the other."""
    for c in cases:
        b, body, pl = c["base"].vector(), free_body(c["base"]), ref.payload_from_vector(c["payload"])
        st = rt.absolute_state(c["q"], c["w"], c["nu"], c["R_IB"], c["r_B"])
        P, H = rt.momentum(mech, body, pl, st)
        h = v(model["stack_momentum"](c["q"], c["w"], c["nu"], c["payload"], b))
        R = c["R_IB"]
        assert close(R @ h[:3], P) and close(R @ h[3:], H), (h, P, H)
        T = float(model["stack_kinetic_energy"](c["q"], c["w"], c["nu"], c["payload"], b))
        assert T == pytest.approx(rt.kinetic_energy(mech, body, pl, st), rel=ROUND_OFF)
        s = v(model["stack_centre_of_mass"](c["q"], c["payload"], b))
        assert close(c["r_B"] + R @ s, rt.centre_of_mass(mech, body, pl, st))


def test_base_twist_from_momentum_inverts_the_momentum(model, cases):
    for c in cases:
        b = c["base"].vector()
        h = model["stack_momentum"](c["q"], c["w"], c["nu"], c["payload"], b)
        assert close(v(model["base_twist_from_momentum"](c["q"], c["w"], h, c["payload"], b)), c["nu"])


def test_momentum_form_at_a_state_equals_the_full_form(model, cases):
    """Given the momentum the state has, the reduced form's nu, nu_dot and wdot are the full
    form's, and the reduced residual vanishes at the full form's twist rate."""
    fd, rfd = model["two_body_forward_dynamics"], model["momentum_form_forward_dynamics"]
    for c in cases:
        b = c["base"].vector()
        h = model["stack_momentum"](c["q"], c["w"], c["nu"], c["payload"], b)
        wd, nud = (v(x) for x in fd(c["q"], c["w"], c["nu"], c["tau"], c["payload"], b))
        wd_r, nu_r, nud_r = (v(x) for x in rfd(c["q"], c["w"], h, c["tau"], c["payload"], b))
        assert close(wd_r, wd) and close(nu_r, c["nu"]) and close(nud_r, nud)
        r, nu_f, nud_f = (v(x) for x in model["momentum_form"](c["q"], c["w"], wd, h, c["tau"], c["payload"], b))
        assert close(r, np.zeros(6), scale=1e5), r
        assert close(nu_f, c["nu"]) and close(nud_f, nud)


def test_interface_load_absolute_matches_reference(model, cases):
    """The payload's momentum rate in I, in R axes; with B at rest and unaccelerated it is the
    fixed-base interface load."""
    for c in cases:
        pl = ref.payload_from_vector(c["payload"])
        st = rt.absolute_state(c["q"], c["w"], c["nu"], c["R_IB"], c["r_B"])
        acc = rt.absolute_accelerations(c["q"], c["w"], c["wdot"], c["nu"], c["nu_dot"], c["R_IB"])
        F_ref, M_ref = rt.payload_momentum_rate(pl, st, acc)
        F, M = (v(x) for x in model["interface_load_absolute"](c["q"], c["w"], c["wdot"], c["nu"], c["nu_dot"],
                                                                 c["payload"]))
        assert close(F, F_ref) and close(M, M_ref), (F, F_ref, M, M_ref)
        zero = np.zeros(6)
        F0, M0 = model["interface_load_absolute"](c["q"], c["w"], c["wdot"], zero, zero, c["payload"])
        F1, M1 = model["interface_load"](c["q"], c["w"], c["wdot"], c["payload"])
        assert close(v(F0), v(F1)) and close(v(M0), v(M1))


# -- the limits -----------------------------------------------------------------------------------
def test_base_at_rest_leaves_the_ring_equations_of_the_fixed_base(model, cases):
    """nu = nu_dot = 0: the ring rows are the fixed-base residual, whatever the base."""
    zero = np.zeros(6)
    for c in cases:
        r = v(model["two_body_residual"](c["q"], c["w"], c["wdot"], zero, zero, c["tau"], c["payload"],
                                         c["base"].vector()))
        r_fixed = v(model["dynamics_residual"](c["q"], c["w"], c["wdot"], c["tau"], zero, c["payload"]))
        assert close(r[:6], r_fixed, scale=1e5)


def test_infinitely_heavy_base_is_the_fixed_base(model, cases):
    """B at rest, m_B and I_B scaled up together: the twist rate tends to the fixed base's as
    1 / m_B (the base's reaction accelerations are F / m_B and M / I_B), so the gap at 1e9 kg
    is 1000 times the gap at 1e12 kg (to 1 %, the next order being 1e-3 smaller still), and at
    1e12 kg it is below 1e-6 of the twist rate. The base's own accelerations are those of the
    composite's momentum rate m a spread over m_B, with lever arms of up to 7 m over radii of
    gyration of at least 1.5 m: |nu_dot| <= 100 (m / m_B) |wdot|."""
    zero = np.zeros(6)
    fd, fixed = model["two_body_forward_dynamics"], model["forward_dynamics_pose"]
    for c in cases:
        wd_fixed = v(fixed(c["q"], c["w"], c["tau"], zero, c["payload"]))
        scale = np.abs(wd_fixed).max()
        m = model.params.m_r + c["payload"][0]
        gaps = []
        for mass in (1e9, 1e12):
            heavy = sample_base(np.random.default_rng(7), mass=mass, velocity=False)
            wd, nud = (v(x) for x in fd(c["q"], c["w"], zero, c["tau"], c["payload"], heavy.vector()))
            gaps.append(np.abs(wd - wd_fixed).max())
            assert np.abs(nud).max() < 100 * m / mass * scale
        assert gaps[1] < 1e-6 * scale, gaps
        assert gaps[0] / gaps[1] == pytest.approx(1e3, rel=1e-2), gaps


def test_pure_axial_motion_is_the_fixed_base_with_the_reduced_mass(model, mech):
    """Coaxial pose, axial velocities, equal torques, both centres of mass on the axis: by the
    mechanism's threefold and mirror symmetry the legs' wrench is a pure axial force, nothing
    turns, and the relative motion is the fixed base's with the moving mass m replaced by
    m_B m / (m_B + m) (ring and payload masses scaled alike, so c stays). Round-off."""
    p = model.params
    m_B, m_p = 26000.0, 12000.0
    base = Base(mass=m_B, inertia=[1.2e5, 1.6e5, 1.8e5], com=[-3.5, 0.0, 0.0])
    pl = models.payload_vector(m_p, [24000.0, 48000.0, 48000.0], [3.0, 0.0, 0.0])
    m = p.m_r + m_p
    k = m_B / (m_B + m)  # reduced mass / m
    reduced = models.Model(p.replace({"m_r": k * p.m_r}))
    pl_reduced = models.payload_vector(k * m_p, [24000.0, 48000.0, 48000.0], [3.0, 0.0, 0.0])
    zero = np.zeros(6)
    for x, v_x, V_x, tau in ((0.45, -0.08, 0.01, 1.5), (0.3, 0.05, -0.02, -0.7), (0.6, 0.0, 0.0, 2.0)):
        q = np.array([x, 0, 0, 0, 0, 0.0])
        w = np.array([v_x, 0, 0, 0, 0, 0.0])
        nu = np.array([V_x, 0, 0, 0, 0, 0.0])
        taus = np.full(6, tau)
        wd, nud = (v(y) for y in model["two_body_forward_dynamics"](q, w, nu, taus, pl, base.vector()))
        wd_fixed = v(reduced["forward_dynamics_pose"](q, w, taus, zero, pl_reduced))
        s = np.abs(wd_fixed).max()
        assert close(wd, wd_fixed, scale=s), (wd, wd_fixed)
        assert close(wd[1:], np.zeros(5), scale=s) and close(nud[1:], np.zeros(5), scale=s)
        # the base takes the legs' axial force: m_B a_B = -m a_ring (momentum), a_B = nud_x here
        a_ring = nud[0] + wd[0]
        assert m_B * nud[0] == pytest.approx(-m * a_ring, rel=1e-10)


# -- along simulated motions ---------------------------------------------------------------------
T_END = 2.0  # s
T_EVAL = np.linspace(0.0, T_END, 21)
RTOL, ATOL = 1e-11, 1e-13  # solve_ivp (DOP853) tolerances; the tests' bounds derive from them


def _tau_of(t: float) -> np.ndarray:
    """Arbitrary drive torques [N m]: sines out of phase, up to 1.5 N m (about 950 N of leg force)."""
    return 1.5 * np.sin(2 * np.pi * (t / 1.1 + np.arange(6) / 6)) + 0.3 * np.cos(5 * t + np.arange(6))


@pytest.fixture(scope="module")
def motion(model, mech):
    """The full form (q, w, nu and B's pose in I by base_pose_rate) integrated numpy-side from a
    moving start, 12 t offset payload, a 26 t base off the axis; with the drives' work."""
    p = model.params
    fd, bpr = model["two_body_forward_dynamics"], model["base_pose_rate"]
    pl = models.payload_vector(12000.0, [24000.0, 48000.0, 48000.0], [3.0, 0.1, -0.05])
    base = Base(mass=26000.0, inertia=[[1.1e5, 4e3, -2e3], [4e3, 1.6e5, 1e3], [-2e3, 1e3, 1.7e5]],
                com=[-4.0, 0.3, -0.2], velocity=[0.02, -0.01, 0.015, 0.004, -0.006, 0.008])
    b = base.vector()
    q0 = p.q_home + np.array([-0.02, 0.03, -0.02, 0.02, -0.015, 0.01])
    w0 = np.array([-0.05, 0.01, -0.01, 0.01, -0.02, 0.015])

    def rhs(t, y):
        q, w, nu, bp = y[0:6], y[6:12], y[12:18], y[18:24]
        tau = _tau_of(t)
        wd, nud = fd(q, w, nu, tau, pl, b)
        power = tau @ (ref.leg_matrix(mech, q) @ w) / mech.lam
        return np.concatenate([ref.pose_rate(q, w), v(wd), v(nud), v(bpr(bp, nu)), [power, abs(power)]])

    y0 = np.concatenate([q0, w0, base.twist, np.zeros(6), [0.0, 0.0]])
    sol = solve_ivp(rhs, (0.0, T_END), y0, method="DOP853", rtol=RTOL, atol=ATOL, t_eval=T_EVAL)
    assert sol.success, sol.message
    assert all(in_workspace(q) for q in sol.y[:6].T)
    return {"sol": sol, "payload": pl, "base": base, "q0": q0, "w0": w0}


def _absolute(y) -> rt.State:
    return rt.absolute_state(y[0:6], y[6:12], y[12:18], ref.rotation(y[21:24]), y[18:21])


@pytest.mark.slow
def test_motion_keeps_the_momentum_and_balances_the_energy(mech, motion):
    """P and H (about the stack's centre of mass) in I, by the reference, stay at their start
    values while the bodies exchange thousands of N s; T changes by the drives' work. DOP853 at
    rtol 1e-11 keeps the state to about 1e-10 relative over the run (measured: momentum 4e-13,
    energy 1e-11 of the exchanged): the bounds 1e-8 leave a margin of 100 and are far below a
    model error (a missing transport term shows at 1e-3 or more)."""
    sol, pl, base = motion["sol"], ref.payload_from_vector(motion["payload"]), free_body(motion["base"])
    states = [_absolute(y) for y in sol.y.T]
    P = np.array([rt.momentum(mech, base, pl, s)[0] for s in states])
    H = np.array([rt.momentum(mech, base, pl, s)[1] for s in states])
    s_com = np.array([rt.centre_of_mass(mech, base, pl, s) for s in states])
    P_base = np.array([base.mass * (s.v_O + np.cross(s.Om, s.R_IB @ base.c)) for s in states])
    H_base = np.array([s.R_IB @ base.I @ s.R_IB.T @ s.Om + np.cross(s.r_B + s.R_IB @ base.c - c, pb)
                       for s, c, pb in zip(states, s_com, P_base)])
    dP = np.abs(P_base - P_base[0]).max()
    dH = np.abs(H_base - H_base[0]).max()
    assert dP > 100.0 and dH > 500.0, (dP, dH)  # N s, N m s: a real exchange
    assert np.abs(P - P[0]).max() < 1e-8 * dP, np.abs(P - P[0]).max() / dP
    assert np.abs(H - H[0]).max() < 1e-8 * dH, np.abs(H - H[0]).max() / dH
    # the stack's centre of mass drifts at P / m_total
    m_total = base.mass + mech.m_r + pl.mass
    assert close(s_com - s_com[0], np.outer(sol.t, P[0] / m_total), 1e-8, scale=1.0)
    T = np.array([rt.kinetic_energy(mech, base, pl, s) for s in states])
    work, activity = sol.y[24], sol.y[25]
    assert np.abs(T - T[0]).max() > 0.1 * activity[-1]  # the motion really exchanges energy
    assert np.abs((T - T[0]) - work).max() < 1e-8 * activity[-1]
    # B did turn and move in I (what the active vehicle's attitude control would see)
    assert np.abs(sol.y[21:24, -1]).max() > 5e-3 and np.abs(sol.y[18:21, -1]).max() > 0.02


@pytest.mark.slow
def test_motion_matches_the_reference_rk4(mech, motion):
    """The reference integrates its inertial-frame equations (RK4, rotation matrices) over the
    first 0.5 s in 10 and 20 steps. RK4's error at the finer step is then about e = (fine -
    coarse) / 15 (fourth order; measured 6e-9), and Richardson's extrapolation fine + e removes
    it: the solve_ivp motion (error about 1e-10) must lie within 2 e of the fine one and within
    e / 10 + 1e-10 of the extrapolation (measured 4e-11): relative state, B's position and
    attitude matrix in I."""
    sol, pl, base = motion["sol"], ref.payload_from_vector(motion["payload"]), free_body(motion["base"])
    k = int(np.argmin(np.abs(sol.t - 0.5)))
    st0 = rt.absolute_state(motion["q0"], motion["w0"], motion["base"].twist)
    ends = [rt.simulate(mech, base, pl, st0, _tau_of, sol.t[k], n)[-1] for n in (10, 20)]

    def flat(st: rt.State) -> np.ndarray:
        return np.concatenate([*rt.relative_state(st), st.r_B, st.R_IB.ravel()])

    coarse, fine = flat(ends[0]), flat(ends[1])
    error = np.abs(fine - coarse).max() / 15
    ours = flat(_absolute(sol.y[:, k]))
    assert error > 0 and np.abs(ours - fine).max() <= 2 * error, (np.abs(ours - fine).max(), error)
    gap = np.abs(ours - (fine + (fine - coarse) / 15)).max()
    assert gap <= error / 10 + 1e-10, (gap, error)


def test_momentum_form_equals_the_full_form_along_the_motion(model, motion):
    """With the momentum the start gives (constant in I, turning in B as R_IB^T), the momentum
    form's nu and nu_dot are the integrated full form's at every sample, and the momentum form
    integrated on its own (q, w, and the momentum's B components, dH_B/dt = H_B x Omega) follows
    the same motion; both integrations at rtol 1e-11, so 1e-8 of each quantity's range bounds
    their gap with a margin of 100 (measured: nu 1e-13, nu_dot 2e-15)."""
    sol, pl, b = motion["sol"], motion["payload"], motion["base"].vector()
    fd, rfd = model["two_body_forward_dynamics"], model["momentum_form_forward_dynamics"]
    h0 = v(model["stack_momentum"](motion["q0"], motion["w0"], motion["base"].twist, pl, b))
    nu_gap, nud_gap, nud_range = 0.0, 0.0, 0.0
    for t, y in zip(sol.t, sol.y.T):
        R_IB = ref.rotation(y[21:24])
        h_B = np.concatenate([R_IB.T @ h0[:3], R_IB.T @ h0[3:]])
        q, w, nu = y[0:6], y[6:12], y[12:18]
        wd_r, nu_r, nud_r = (v(x) for x in rfd(q, w, h_B, _tau_of(t), pl, b))
        wd, nud = (v(x) for x in fd(q, w, nu, _tau_of(t), pl, b))
        nu_gap = max(nu_gap, np.abs(nu_r - nu).max())
        nud_gap = max(nud_gap, np.abs(nud_r - nud).max(), np.abs(wd_r - wd).max())
        nud_range = max(nud_range, np.abs(nud).max(), np.abs(wd).max())
    nu_range = np.abs(sol.y[12:18]).max()
    assert nu_gap < 1e-8 * nu_range and nud_gap < 1e-8 * nud_range, (nu_gap / nu_range, nud_gap / nud_range)

    mrate, bpr = model["momentum_rate_in_base"], model["base_pose_rate"]

    def rhs(t, y):
        q, w, h, bp = y[0:6], y[6:12], y[12:18], y[18:24]
        wd, nu, _ = rfd(q, w, h, _tau_of(t), pl, b)
        return np.concatenate([ref.pose_rate(q, w), v(wd), v(mrate(h, nu)), v(bpr(bp, nu))])

    y0 = np.concatenate([motion["q0"], motion["w0"], h0, np.zeros(6)])
    red = solve_ivp(rhs, (0.0, T_END), y0, method="DOP853", rtol=RTOL, atol=ATOL, t_eval=T_EVAL)
    assert red.success, red.message
    for rows_red, rows_full in ((slice(0, 12), slice(0, 12)), (slice(18, 24), slice(18, 24))):
        gap = np.abs(red.y[rows_red] - sol.y[rows_full]).max()
        assert gap < 1e-8 * np.abs(sol.y[rows_full]).max(), gap
    nu_red = np.array([v(rfd(y[0:6], y[6:12], y[12:18], _tau_of(t), pl, b)[1]) for t, y in zip(red.t, red.y.T)])
    assert np.abs(nu_red - sol.y[12:18].T).max() < 1e-8 * nu_range
    # |H_B| is kept (a rotation of a constant vector)
    assert close(np.linalg.norm(red.y[15:18], axis=0), np.full(len(red.t), np.linalg.norm(h0[3:])), 1e-9)


# -- the base as a request gives it ------------------------------------------------------------
def test_base_from_request_packs_the_vector():
    assert base_from_request(None) is None
    b = base_from_request({"mass": 26000, "inertia": [1e5, 2e5, 2e5], "com": [-4.0, 0.1, 0.0]})
    assert b.velocity == (0.0,) * 6
    assert np.array_equal(b.vector(), [26000.0, -4.0, 0.1, 0.0, 1e5, 2e5, 2e5, 0.0, 0.0, 0.0])
    assert b.vector().shape == (models.BASE_SIZE,)
    I = [[1e5, 3e3, -1e3], [3e3, 2e5, 2e3], [-1e3, 2e3, 2e5]]
    b = base_from_request({"mass": 1e4, "inertia": I, "com": [-3, 0, 0], "velocity": [0.1, 0, 0, 0, 0, 0.01]})
    assert np.array_equal(b.vector()[4:], [1e5, 2e5, 2e5, 3e3, -1e3, 2e3])
    assert np.array_equal(b.twist, [0.1, 0, 0, 0, 0, 0.01])
    assert hash(b) == hash(Base(mass=1e4, inertia=I, com=[-3, 0, 0], velocity=[0.1, 0, 0, 0, 0, 0.01]))


GOOD = {"mass": 26000.0, "inertia": [1e5, 2e5, 2e5], "com": [-4.0, 0.0, 0.0]}


@pytest.mark.parametrize("change, match", [
    ({"mass": 0.0}, r"base\.mass: must be a finite number > 0 kg, got 0\.0"),
    ({"mass": -26000.0}, r"base\.mass: must be a finite number > 0 kg"),
    ({"mass": math.nan}, r"base\.mass: must be a finite number"),
    ({"mass": math.inf}, r"base\.mass: must be a finite number"),
    ({"mass": "26 t"}, r"base\.mass: must be a finite number"),
    ({"mass": True}, r"base\.mass: must be a finite number"),
    ({"inertia": [1e5, 1e5, 5e5]}, r"base\.inertia: .*triangle inequality"),
    ({"inertia": [0.0, 1e5, 1e5]}, r"base\.inertia: principal moments must be positive"),
    ({"inertia": [-1e5, 1e5, 1e5]}, r"base\.inertia: principal moments must be positive"),
    ({"inertia": [[1e5, 5e4, 0], [0, 1e5, 0], [0, 0, 1e5]]}, r"base\.inertia: .*symmetric"),
    ({"inertia": [1e5, 1e5]}, r"base\.inertia: must be 3 principal moments or a 3x3"),
    ({"inertia": [1e5, math.nan, 1e5]}, r"base\.inertia: must be finite"),
    ({"inertia": [1e5, "x", 1e5]}, r"base\.inertia: must be numbers"),
    ({"com": [-4.0, 0.0]}, r"base\.com: must have shape \(3,\)"),
    ({"com": [-4.0, math.inf, 0.0]}, r"base\.com: must be finite"),
    ({"com": [1e200, 0.0, 0.0]}, r"base\.com: mass x distance\^2 .* overflows"),
    ({"velocity": [0.0] * 5}, r"base\.velocity: must have shape \(6,\)"),
    ({"velocity": [0.0, 0.0, math.nan, 0.0, 0.0, 0.0]}, r"base\.velocity: must be finite"),
    ({"centre": [0.0, 0.0, 0.0]}, r"base\.centre: unknown field"),
])
def test_bad_base_is_refused_naming_the_field(change, match):
    with pytest.raises(ParameterError, match=match):
        base_from_request({**GOOD, **change})


@pytest.mark.parametrize("missing", ["mass", "inertia", "com"])
def test_a_base_without_its_mass_properties_is_refused(missing):
    data = {k: x for k, x in GOOD.items() if k != missing}
    with pytest.raises(ParameterError, match=rf"base\.{missing}: missing") as exc:
        base_from_request(data)
    assert exc.value.name == f"base.{missing}"


def test_base_refusal_names_the_given_field_and_the_object():
    with pytest.raises(ParameterError, match=r"request\.base\.mass") as exc:
        base_from_request({**GOOD, "mass": -1}, field="request.base")
    assert exc.value.name == "request.base.mass"
    with pytest.raises(ParameterError, match=r"base: must be an object"):
        base_from_request([26000.0])
    with pytest.raises(ParameterError, match=r"base\.mass: must be a finite number > 0"):
        Base(mass=-1.0, inertia=[1, 1, 1], com=[0, 0, 0])  # the type checks itself too


def test_a_floating_base_refuses_gravity():
    """A free stack in orbit: g (a ground stand, whose base is held) is refused, naming both."""
    ground = models.default().replace({"g": [-9.81, 0.0, 0.0]})
    with pytest.raises(ParameterError, match=r"base: a floating base .* g must be zero") as exc:
        base_from_request(GOOD, params=ground)
    assert set(exc.value.inputs) == {"base", "g"}
    assert base_from_request(GOOD, params=models.default()) is not None


# -- the table -------------------------------------------------------------------------------------
def test_two_body_table_is_separate_and_complete(model):
    """The fixed-base table is today's (22 names, none of the base's); the base's are built on
    first use and reached through model[name]."""
    from models.model import _TWO_BODY_NAMES

    assert len(model.functions) == 22 and not set(model.functions) & _TWO_BODY_NAMES
    assert set(model.two_body_functions) == _TWO_BODY_NAMES
    assert model["stack_momentum"] is model.two_body_functions["stack_momentum"]
    with pytest.raises(KeyError, match="no Function 'nope'"):
        model["nope"]  # noqa: B018
