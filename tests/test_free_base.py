"""A floating base in the planner (the active vehicle as a free body) against independent
computations: mostly the numpy reference of three free bodies in the inertial frame
(tests/reference_two_body.py, written without casadi or models/), and the exact limits of
models/MODEL.md "A floating base" (a heavy base; pure axial motion with the reduced mass).

The vehicles: an Orion-class active vehicle of 26 t, a uniform cylinder 5 m across and 8 m long
(I = m r^2 / 2 about the axis, m (3 r^2 + L^2) / 12 across) whose centre of mass is 4 m behind B,
capturing a Gateway-class 40 t vehicle, and the IDSS-corner capture of a 12 t vehicle (the
embedded default's first phase), both at the IDSS corner of planner/settings.toml [default_case].

Tolerances: quantities the plan carries exactly (the momenta, which the NLP eliminates by and the
reconstruction of B's motion adds back) are held to round-off, 1e-11 of the momentum exchanged
between the bodies (as tests/test_two_body.py); quantities that follow from the collocation's
accuracy (the energy balance, a re-simulation) to the accuracy the verification itself certifies
(0.5 mm, 0.05 deg), or tighter where the measured figure is far below it, each said at the test.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import models
import reference as ref
import reference_two_body as rt
from planner import InvalidRequest, contact_request, default_request, parse, plan_request
from planner import feedback as fb
from planner import limits as lim_
from planner.collocation import CollocationNLP, Shape, floating_point_function
from planner.config import Settings, default_settings
from planner.simulate import simulator
from planner.solve import Planner

L_B, R_B = 8.0, 2.5  # m: the 26 t active vehicle's length and radius (module docstring)
M_B = 26000.0
BASE = {"mass": M_B, "inertia": [M_B * R_B ** 2 / 2, M_B * (3 * R_B ** 2 + L_B ** 2) / 12,
                                 M_B * (3 * R_B ** 2 + L_B ** 2) / 12], "com": [-4.0, 0.0, 0.0]}
ROUND_OFF = 1e-11  # of the momentum exchanged (module docstring)
POSE_TOL, ANGLE_TOL = 0.5e-3, math.radians(0.05)  # m, rad: what a plan must keep to be flown (API.md)


def corner(mass: float, **extra) -> dict:
    """The IDSS-corner capture (settings [default_case]) of a vehicle of ``mass`` kg."""
    c = default_settings()["default_case"]
    return contact_request(c["closing_speed"], c["lateral_offset"], c["lateral_speed"], c["misalignment"],
                           c["rates"], payload_mass=mass, **extra)


def heavy(mass: float) -> dict:
    """The base scaled to ``mass`` kg with the same radii of gyration and centre of mass."""
    k = mass / M_B
    return {**BASE, "mass": mass, "inertia": [i * k for i in BASE["inertia"]]}


@pytest.fixture(scope="module")
def exact() -> Planner:
    """A planner solving to a tight optimality tolerance, for the identities that hold exactly (the
    planner's own Ipopt tol, 1e-5 scaled, leaves equalities such as a release's momentum link met
    to about 1e-10 relative, and the objectives of two equal problems about 1e-6 apart)."""
    tight = default_settings().to_dict()
    tight["ipopt"]["tol"] = 1e-10
    return Planner(Settings(tight, "planner/settings.toml, ipopt.tol 1e-10"))


def solved(planner: Planner, request: dict):
    r = parse(request)
    plan = planner.solve(r.problem, r.transcription)
    assert plan.status == "solved", plan.reason
    return r, plan


@pytest.fixture(scope="module")
def capture40(planner):
    """The 26 t / 40 t capture with its floating base, and the same request on an inertial base."""
    req = corner(40000.0)
    return solved(planner, dict(req, base=BASE)), solved(planner, req)


@pytest.fixture(scope="module")
def capture12(planner):
    return solved(planner, dict(corner(12000.0), base=BASE))


def body(base: models.Base) -> rt.FreeBody:
    return rt.FreeBody(base.mass, base.com, base.inertia)


def states(plan, k) -> rt.State:
    """The absolute state of the three bodies at sample k, from the plan alone: the relative
    state, B's pose and twist in I (which carry the stack's drift)."""
    R = ref.rotation(plan.base_pose[k, 3:6])
    nu = np.concatenate([R.T @ plan.base_velocity[k, 0:3], R.T @ plan.base_velocity[k, 3:6]])  # B axes
    return rt.absolute_state(plan.x[k, 0:6], plan.x[k, 6:12], nu, R, plan.base_pose[k, 0:3])


# -- the request -----------------------------------------------------------------------------------
@pytest.mark.parametrize("change, field", [
    ({"mass": 0}, "base.mass"), ({"mass": -26000.0}, "base.mass"),
    ({"inertia": [1.0, 1.0, 3.0]}, "base.inertia"), ({"inertia": [1.0, 2.0]}, "base.inertia"),
    ({"inertia": [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "base.inertia"),
    ({"com": [0.0, 0.0]}, "base.com"), ({"velocity": [0.0] * 5}, "base.velocity"),
    ({"rate_max": 0.0}, "base.rate_max"), ({"angle_max": 4.0}, "base.angle_max"), ({"angle_max": -0.1}, "base.angle_max"),
    ({"spin": 1.0}, "base.spin"),
])
def test_bad_base_is_refused_naming_the_field(change, field):
    with pytest.raises(InvalidRequest) as exc:
        parse(dict(corner(12000.0), base={**BASE, **change}))
    assert exc.value.field == field or exc.value.field.startswith(f"{field}["), exc.value  # or an item of it
    reply = plan_request(dict(corner(12000.0), base={**BASE, **change}))
    assert reply["status"] == "error" and reply["error"]["code"] == "invalid_request"
    assert reply["error"]["field"] == exc.value.field


@pytest.mark.parametrize("missing", ["mass", "inertia", "com"])
def test_a_base_without_its_mass_properties_is_refused(missing):
    base = {k: v for k, v in BASE.items() if k != missing}
    with pytest.raises(InvalidRequest) as exc:
        parse(dict(corner(12000.0), base=base))
    assert exc.value.field == f"base.{missing}"


def test_a_base_on_a_ground_stand_is_refused():
    """g describes a stand, whose base is held: a free base with gravity is refused, on base."""
    with pytest.raises(InvalidRequest, match="g must be zero") as exc:
        parse(dict(corner(12000.0), base=BASE, model={"g": [0.0, 0.0, -9.81]}))
    assert exc.value.field == "base"


def test_the_base_is_plain_data_in_the_problem():
    r = parse(dict(corner(12000.0), base={**BASE, "velocity": [0.01, 0, 0, 0, 0.001, 0], "angle_max": 0.02}))
    b = r.problem.base
    assert isinstance(b, models.Base) and b.mass == M_B and b.angle_max == 0.02 and b.rate_max is None
    assert b.inertia_matrix == pytest.approx(np.diag(BASE["inertia"])) and b.twist[4] == 0.001
    assert parse(corner(12000.0)).problem.base is None


# -- no base: today's NLP and plans ----------------------------------------------------------------
# A 12 t capture at 16 intervals, planned on main before the floating base (its objective, the sum
# of its torques and of |x|): bit-identical on the development machine. The tolerance only admits
# another machine's round-off (its BLAS and MUMPS); any change of the NLP moves these far more.
TODAY = {"objective": 0.2794715392586432, "iterations": 4, "tau_sum": 11.279592171163394, "x_sum": 19.176579114799104}


def test_without_a_base_the_nlp_and_the_plan_are_todays(planner):
    req = dict(contact_request(0.08, (0.05, 0.02), (0.01, 0.0), (0.02, 0.01, 0.0), (0.001, 0.0, 0.0),
                               payload_mass=12000.0), grid={"intervals": 16})
    r, plan = solved(planner, req)
    shape = Shape.of(r.problem, r.transcription)
    assert shape.base is None and shape == Shape(shape.digest, 1, "hermite-simpson", 3, (16,))
    nlp, _ = planner.nlp(r.problem, r.transcription)
    assert nlp.layout.nx == 12 and nlp.layout.nh == 0 and not nlp.layout.floating
    assert plan.base_pose is None and plan.stack is None and plan.verification.base_error is None
    assert plan.solver.iterations == TODAY["iterations"]
    for key, value in (("objective", plan.objective), ("tau_sum", np.sum(plan.tau)), ("x_sum", np.sum(np.abs(plan.x)))):
        assert value == pytest.approx(TODAY[key], rel=1e-9), key


# -- a planned capture against the reference ----------------------------------------------------------
@pytest.mark.parametrize("case", ["capture40", "capture12"])
@pytest.mark.slow
def test_the_stack_keeps_its_momentum_along_a_planned_capture(request, mech, case):
    """Both bodies rebuilt from the plan (relative state, B's pose and twist in I) and their
    momenta computed by the reference: constant to round-off, and the plan's own figures. The
    scale: the momentum the legs exchange between the bodies (B's momentum change)."""
    r, plan = request.getfixturevalue(case)[0] if case == "capture40" else request.getfixturevalue(case)
    b, pl = r.problem.base, ref.payload_from_vector(r.problem.payload)
    PH = np.array([np.concatenate(rt.momentum(mech, body(b), pl, states(plan, k))) for k in range(len(plan.t))])
    exchanged = b.mass * np.abs(plan.base_velocity[:, 0:3] - plan.base_velocity[0, 0:3]).max()
    assert exchanged > 100.0  # N s: the base did give way
    assert np.abs(PH - PH[0]).max() <= ROUND_OFF * exchanged
    assert np.abs(PH[0] - np.concatenate([plan.stack.linear_momentum, plan.stack.angular_momentum])).max() \
        <= ROUND_OFF * exchanged
    # ... and it is the momentum of the start: the base's twist base.velocity (zero) and the relative start
    st0 = rt.absolute_state(r.problem.start_pose, r.problem.start_velocity, b.twist)
    assert np.abs(np.concatenate(rt.momentum(mech, body(b), pl, st0)) - PH[0]).max() <= ROUND_OFF * exchanged
    assert plan.base_pose[0] == pytest.approx(np.zeros(6), abs=1e-15)  # I is B at t = 0


def test_the_energy_follows_the_drives_work(capture40, mech):
    """T of the three bodies and the input links (the reference) changes by the drives' work,
    the integral of tau . alpha_dot (alpha_dot = dL/dt / lambda of the reference's legs), Simpson
    on each Hermite-Simpson interval. Measured 5e-7 of the energy exchanged: the plan is the
    collocation solution, exact to its truncation error; 1e-5 leaves room for other cases and
    machines, while the base's kinetic energy left out would miss by tens of percent."""
    (r, plan), _ = capture40
    b, pl = r.problem.base, ref.payload_from_vector(r.problem.payload)
    T = np.array([rt.kinetic_energy(mech, body(b), pl, states(plan, k)) for k in range(len(plan.t))])
    power = np.array([plan.tau[k] @ rt.legs(mech, states(plan, k))[2] / mech.lam for k in range(len(plan.t))])
    t = plan.t
    knots = np.arange(0, len(t), 2)
    W = np.concatenate([[0.0], np.cumsum([(t[i + 2] - t[i]) / 6 * (power[i] + 4 * power[i + 1] + power[i + 2])
                                          for i in knots[:-1]])])
    exchanged = np.ptp(T)
    assert exchanged > 10.0  # J: the capture does take energy out
    assert np.abs((T[knots] - T[0]) - W).max() <= 1e-5 * exchanged


@pytest.mark.slow
def test_the_reference_flies_the_plan_to_relative_rest(capture40, mech):
    """The reference integrates the three bodies in I under the plan's torques (linear between
    samples) by RK4 on 4 steps per interval (its own error: 3e-9 m against 8 steps, measured):
    the relative pose within the tolerances a plan must keep, B's pose as the plan says, and the
    relative twist at the end below 1e-4 of the closing speed (measured 5e-8 m/s)."""
    (r, plan), _ = capture40
    b, pl = r.problem.base, ref.payload_from_vector(r.problem.payload)
    tk = plan.t
    n = r.transcription.per_phase(1)[0]

    def tau_of(s):
        return np.array([np.interp(s, tk, plan.tau[:, j]) for j in range(6)])

    st0 = rt.absolute_state(r.problem.start_pose, r.problem.start_velocity, b.twist)
    traj = rt.simulate(mech, body(b), pl, st0, tau_of, float(tk[-1]), 4 * n)[::2]  # at the plan's samples
    q = np.array([rt.relative_state(s)[0] for s in traj])
    assert np.abs(q[:, 0:3] - plan.x[:, 0:3]).max() <= POSE_TOL
    assert np.abs(q[:, 3:6] - plan.x[:, 3:6]).max() <= ANGLE_TOL
    assert np.abs(np.array([s.r_B for s in traj]) - plan.base_pose[:, 0:3]).max() <= POSE_TOL
    assert np.abs(np.array([ref.angles_from_rotation(s.R_IB) for s in traj]) - plan.base_pose[:, 3:6]).max() <= ANGLE_TOL
    w_end = rt.relative_state(traj[-1])[1]
    assert np.abs(w_end).max() <= 1e-4 * abs(r.problem.start_velocity[0])


def test_the_floating_plan_against_the_inertial_one(capture40):
    """The same request on an inertial base: the floating plan needs far less torque (the base
    gives way, the relative motion is stopped through the reduced mass), moves B, and every plan
    passes its own re-simulation of both bodies."""
    (r, free), (_, fixed) = capture40
    assert free.objective < 0.5 * fixed.objective
    assert np.abs(free.tau).max() < np.abs(fixed.tau).max()
    assert free.stack.base_peak_angle > 0 and free.stack.base_peak_rate > 0
    v = free.verification
    assert v.passed and v.base_error["position"] <= POSE_TOL and v.base_error["angle"] <= ANGLE_TOL
    assert free.x.shape == fixed.x.shape and free.base_pose.shape == free.base_velocity.shape == (len(free.t), 6)


# -- the limits of models/MODEL.md ----------------------------------------------------------------------
@pytest.mark.slow
def test_a_heavy_base_plans_todays_plan(planner):
    """B as heavy as 1e9 kg (its shape kept: the same radii of gyration): the objective leaves
    today's to first order in the base's mobility, as 1/m_B (the gap times m_B the same at 1e9
    and 1e10 kg within 2 %); at 1e12 kg within 1e-6. (At 1e9 kg the gap is 1.9e-4, not
    1e-6: a 12 t payload 7.5 m from B's centre of mass turns B by about 9 times what it moves it,
    and the torque needed falls by about twice that mobility times the payload's mass, the first
    order of the physics, not an error.)"""
    req = dict(corner(12000.0), kind="capture")
    today = solved(planner, req)[1].objective
    gap = {m: solved(planner, dict(req, base=heavy(m)))[1].objective / today - 1 for m in (1e9, 1e10, 1e12)}
    assert gap[1e9] * 1e9 == pytest.approx(gap[1e10] * 1e10, rel=0.02)
    assert abs(gap[1e12]) <= 1e-6


@pytest.mark.slow
def test_pure_axial_motion_is_the_fixed_base_with_the_reduced_mass(exact):
    """Coaxial start, closing along the axis, both centres of mass on it: nothing turns, the
    relative motion is the fixed base's with the moving mass m = m_r + m_p replaced by
    m m_B / (m + m_B). The fixed-base case: ring and payload scaled by k = m_B / (m + m_B) (model
    m_r and I_r, payload mass and inertia), so that its moving mass is the reduced mass and its
    interface load, k m_p times the relative acceleration, the floating payload's m_p times its
    absolute one. Both NLPs converge to one optimum (measured 5e-14 apart)."""
    p = models.default()
    m_p = 40000.0
    k = M_B / (M_B + p.m_r + m_p)
    start = {"pose": [0.5, 0.0, 0.0, 0.0, 0.0, 0.0], "velocity": [-0.1, 0.0, 0.0, 0.0, 0.0, 0.0]}
    inertia = [80000.0, 160000.0, 160000.0]
    free = {"kind": "capture", "start": start, "payload": {"mass": m_p, "inertia": inertia, "com": [3.0, 0, 0]},
            "base": BASE}
    fixed = {"kind": "capture", "start": start,
             "payload": {"mass": m_p * k, "inertia": [i * k for i in inertia], "com": [3.0, 0, 0]},
             "model": {"m_r": p.m_r * k, "I_r": [i * k for i in p.I_r]}}
    (_, a), (_, b) = solved(exact, free), solved(exact, fixed)
    assert a.objective == pytest.approx(b.objective, rel=1e-8)
    assert np.abs(a.tau - b.tau).max() <= 1e-7  # N m, of 0.24
    assert np.abs(a.x - b.x).max() <= 1e-8
    assert a.stack.base_peak_angle <= 1e-12  # nothing turns


# -- every kind ----------------------------------------------------------------------------------
PAYLOAD = {"mass": 12000.0, "inertia": [24000.0, 48000.0, 48000.0], "com": [3.0, 0.1, 0.0]}
MOVING = {**BASE, "velocity": [0.01, 0.0, -0.005, 0.0, 0.001, 0.0]}  # B drifting and turning at t = 0
KINDS = {
    "capture": dict(default_request(), kind="capture", grid={"intervals": 16}),
    "align": {"kind": "align", "start": {"pose": [0.4, 0.05, -0.03, 0.02, 0.03, -0.02]}, "payload": PAYLOAD,
              "grid": {"intervals": 16}},
    "retract": {"kind": "retract", "start": {"pose": [0.45, 0.0, 0.0, 0.0, 0.0, 0.0]}, "payload": PAYLOAD,
                "grid": {"intervals": 16}},
    "separate": {"kind": "separate", "start": {"pose": [0.2, 0.0, 0.0, 0.0, 0.0, 0.0]}, "payload": PAYLOAD,
                 "separation": {"speed": 0.1}, "grid": {"intervals": 16}},
    "sequence": dict(default_request(), grid={"intervals": 16}),
    "retract-separate": {"kind": "sequence", "phases": ["retract", "separate"], "payload": PAYLOAD,
                         "start": {"pose": [0.45, 0.0, 0.0, 0.0, 0.0, 0.0]}, "separation": {"speed": 0.1},
                         "grid": {"intervals": 16}},
}


@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.slow
def test_every_kind_with_a_base_solves_and_verifies(planner, kind):
    """With B drifting and turning at t = 0: solved, both bodies re-simulated within the
    tolerances, every phase end at relative rest, and B's motion starting where I is and as fast
    as base.velocity says (the drift added back)."""
    r, plan = solved(planner, dict(KINDS[kind], base=MOVING))
    v = plan.verification
    assert v.passed and v.base_error["position"] <= POSE_TOL and v.base_error["angle"] <= ANGLE_TOL
    assert plan.base_pose[0] == pytest.approx(np.zeros(6), abs=1e-15)
    assert plan.base_velocity[0] == pytest.approx(MOVING["velocity"], abs=1e-12)
    nlp, _ = planner.nlp(r.problem, r.transcription)
    for k, e in enumerate(nlp.layout.phase_end_points()):
        if r.problem.phases[k].kind != "push":  # a push ends at the release speed
            assert np.abs(plan.x[e, 6:12]).max() <= 1e-9 and np.abs(plan.a[e]).max() <= 1e-9


@pytest.mark.parametrize("kind", ["separate", "retract-separate"])
@pytest.mark.slow
def test_a_release_leaves_what_stays_with_its_own_momentum(exact, mech, kind):
    """Up to the release the three bodies keep the start's momentum; after it the base and the
    ring alone keep theirs (the reference on the plan's states, ring only), which the plan's
    last phase carries; the payload left with the difference, its own momentum at the release."""
    r, plan = solved(exact, dict(KINDS[kind], base=MOVING))
    b, pl = r.problem.base, ref.payload_from_vector(r.problem.payload)
    stop = len(r.problem.phases) - 1
    after = np.flatnonzero(plan.phase == stop)
    before = np.arange(after[0])  # the release sample (the push's last) included
    full = np.array([np.concatenate(rt.momentum(mech, body(b), pl, states(plan, k))) for k in before])
    rest = np.array([np.concatenate(rt.momentum(mech, body(b), ref.Payload(), states(plan, k)))
                     for k in np.concatenate([[before[-1]], after])])
    exchanged = b.mass * np.abs(plan.base_velocity[:, 0:3] - plan.base_velocity[0, 0:3]).max()
    assert np.abs(full - full[0]).max() <= ROUND_OFF * exchanged
    assert np.abs(rest - rest[0]).max() <= ROUND_OFF * exchanged
    carried = np.concatenate([plan.stack.linear_momentum, plan.stack.angular_momentum])
    assert np.abs(rest[0] - carried).max() <= ROUND_OFF * exchanged
    assert np.abs(rest[0, 0:3] - full[0, 0:3]).max() > 10.0  # N s: the payload did take momentum away


# -- the active vehicle's limits ---------------------------------------------------------------------
@pytest.mark.slow
def test_the_attitude_change_limit_holds_and_an_off_limit_costs_nothing(planner, capture12):
    """angle_max below the free plan's attitude change: the plan keeps to it (the back-off
    inside), verified on the re-simulation, at more torque. Without the field no row exists."""
    r0, free = capture12
    nlp, _ = planner.nlp(r0.problem, r0.transcription)
    assert nlp.shape.base.limits == () and nlp.layout.n_c0 == 6 + lim_.N_PATH
    limit = 0.3 * free.stack.base_peak_angle
    r, plan = solved(planner, dict(corner(12000.0), base={**BASE, "angle_max": limit}))
    assert plan.stack.base_peak_angle <= limit
    assert plan.verification.limit_violations["base_angle"] <= plan.verification.tolerances["limit"]
    assert plan.objective > free.objective
    nlp2, _ = planner.nlp(r.problem, r.transcription)
    assert nlp2.shape.base.limits == ("base_angle",) and nlp2.layout.n_c0 == 7 + lim_.N_PATH


def test_a_rate_limit_below_what_the_momentum_leaves_is_infeasible_naming_it(planner, capture12):
    """At relative rest the stack turns with its angular momentum, whatever the plan: a rate
    limit below that rate cannot hold at the end, and the reason names the limit with figures."""
    r0, free = capture12
    end_rate = float(np.linalg.norm(free.base_velocity[-1, 3:6]))
    r = parse(dict(corner(12000.0), base={**BASE, "rate_max": 0.5 * end_rate}, grid={"intervals": 12}))
    plan = planner.solve(r.problem, r.transcription)
    assert plan.status == "infeasible"
    assert "active vehicle's angular rate" in plan.reason and "base.rate_max" in plan.reason


def test_the_base_limits_nlp_rows_agree_with_their_checks():
    """The scaled rows of the point function against the verification's figures of the same
    state, computed apart (|Omega| from the momentum form's twist; the angle of R_IB)."""
    p = models.default()
    f = floating_point_function(p, default_settings(), ("base_rate", "base_angle"))
    base = models.Base(**{**BASE, "rate_max": 0.004, "angle_max": 0.03})
    rng = np.random.default_rng(7)
    for _ in range(4):
        att = rng.uniform(-0.05, 0.05, 3)
        x = np.concatenate([p.q_home + rng.uniform(-0.02, 0.02, 6), rng.uniform(-0.05, 0.05, 6), att])
        bp = np.concatenate([base.vector(), [base.rate_max, base.angle_max]])
        out = f(x, rng.uniform(-0.1, 0.1, 6), rng.uniform(-1, 1, 6), models.payload_vector(12000.0, None, [3, 0, 0]),
                rng.uniform(-3000, 3000, 3), bp)
        rows = np.array(out[2]).ravel()[lim_.N_PATH:]
        nu = np.array(out[3]).ravel()
        R = ref.rotation(att)
        angle = math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1))
        assert rows[0] == pytest.approx((np.linalg.norm(nu[3:6]) / base.rate_max) ** 2, rel=1e-12)
        assert rows[1] == pytest.approx(math.sin(angle / 2) ** 2 / math.sin(base.angle_max / 2) ** 2, rel=1e-9)


# -- the prechecks -----------------------------------------------------------------------------------
def test_a_capture_the_fixed_base_refuses_is_possible_between_two_free_bodies(planner):
    """500 t closing at 0.1 m/s: 2.5 kJ, which the axial limit cannot absorb in the stroke on an
    inertial base; on a 26 t base the relative motion's energy is 1/2 mu v^2 with mu the reduced
    mass, a twentieth: the precheck lets it through (the solve decides)."""
    req = contact_request(0.10, payload_mass=500000.0)
    fixed = parse(req)
    assert "interface axial load" in planner.solve(fixed.problem, fixed.transcription).reason
    from planner.solve import precheck
    free = parse(dict(req, base=BASE))
    assert precheck(free.problem, planner.model(free.problem.params), planner.settings) is None


@pytest.mark.parametrize("what, request_, words", [
    ("energy", dict(contact_request(0.10, payload_mass=500000.0), base=heavy(1e6)), "kinetic energy"),
    ("impulse", dict(corner(40000.0, duration=0.1), base=BASE), "momentum"),
])
def test_prechecks_name_the_two_body_figures(planner, what, request_, words):
    """Infeasible before any solve, the reason naming the reduced mass mu = m_p m_B / (m_p + m_r
    + m_B) (the base's centre of mass on the axis: its axial effective mass is m_B), computed here
    from the masses."""
    r = parse(request_)
    plan = planner.solve(r.problem, r.transcription)
    assert plan.status == "infeasible" and plan.solver.status == "not_run"
    assert words in plan.reason and "reduced mass" in plan.reason
    m_p, m_B, m_r = r.problem.payload[0], r.problem.base.mass, r.problem.params.m_r
    if what == "energy":
        mu = m_p * m_B / (m_p + m_r + m_B)
        assert f"reduced mass {mu:.0f} kg" in plan.reason
        e = 0.5 * mu * r.problem.start_velocity[0] ** 2
        assert f"{e:.1f} J" in plan.reason


# -- the gains ----------------------------------------------------------------------------------
def test_the_two_body_linearization_matches_finite_differences_of_the_reference(capture12, mech):
    """A and B on the relative state at the plan's momentum and B's attitude, against central
    differences of the reference's forward dynamics: B's twist from the momentum by solving the
    reference's momentum (linear in it) for it, the relative twist rate from its accelerations.
    Step 1e-6 of each coordinate's scale: truncation and round-off both near 1e-9 relative; 1e-6."""
    r, plan = capture12
    b = r.problem.base
    pl = ref.payload_from_vector(r.problem.payload)
    H_all = plan.base_momentum()
    k = len(plan.t) // 3
    x, tau, att, H_I = plan.x[k], plan.tau[k], plan.base_pose[k, 3:6], H_all[k]
    R = ref.rotation(att)

    def f(xx, uu):
        q, w = xx[0:6], xx[6:12]

        def mom(nu):
            P, H = rt.momentum(mech, body(b), pl, rt.absolute_state(q, w, nu, R))
            return np.concatenate([P, H])

        m0 = mom(np.zeros(6))
        Mm = np.stack([mom(e) - m0 for e in np.eye(6)], axis=1)
        nu = np.linalg.solve(Mm, np.concatenate([np.zeros(3), H_I]) - m0)
        st = rt.absolute_state(q, w, nu, R)
        wd, _ = rt.relative_accelerations(st, rt.forward_dynamics(mech, body(b), pl, st, uu))
        return np.concatenate([ref.pose_rate(q, w), wd])

    A, B = fb.linearization(r.problem.params, np.asarray(r.problem.payload), x[None], plan.a[k][None], tau[None],
                            b.vector(), att[None], H_I[None])
    scale = np.array([0.1] * 3 + [0.1] * 3 + [0.1] * 3 + [0.01] * 3)
    for j in range(12):
        e = np.zeros(12)
        e[j] = 1e-6 * scale[j]
        col = (f(x + e, tau) - f(x - e, tau)) / (2 * e[j])
        assert np.abs(A[0][:, j] - col).max() <= 1e-6 * max(np.abs(col).max(), 1.0), j
    for j in range(6):
        e = np.zeros(6)
        e[j] = 1e-6
        col = (f(x, tau + e) - f(x, tau - e)) / 2e-6
        assert np.abs(B[0][:, j] - col).max() <= 1e-6 * np.abs(col).max(), j


def test_the_gains_hold_the_relative_state_on_the_two_body_plant(capture12):
    """The gains (on the 12 relative coordinates) stabilize the two-body linearization at the
    plan's end: every closed-loop pole in the left half plane, none faster than the loop allows."""
    r, plan = capture12
    b = r.problem.base
    s = default_settings()["feedback"]
    w = fb.Weights.from_settings(default_settings())
    args = (b.vector(), plan.base_pose[:, 3:6], plan.base_momentum())
    K = fb.gains(r.problem.params, np.asarray(r.problem.payload), plan.t, plan.x, plan.a, plan.tau, w, s["substep"],
                 s["pole_per_cycle"] * s["control_rate"], *args)
    assert K.shape == (len(plan.t), 6, 12)
    A, B = fb.linearization(r.problem.params, np.asarray(r.problem.payload), plan.x[-1:], plan.a[-1:],
                            plan.tau[-1:], b.vector(), plan.base_pose[-1:, 3:6], plan.base_momentum()[-1:])
    poles = np.linalg.eigvals(A[0] - B[0] @ K[-1])
    assert np.all(poles.real < 0)
    assert np.abs(poles).max() <= s["pole_per_cycle"] * s["control_rate"] * 1.01


# -- the typed plan ----------------------------------------------------------------------------------
def test_the_plan_samples_b_between_its_samples(capture12):
    """Plan.sample at the samples is the plan; between them (the re-simulation's check points, 4
    per sample interval) B's pose by cubic Hermite with its own rates against the compiled
    re-simulation of both bodies (the full two-body dynamics, independent of the plan's
    reconstruction) within the pose and angle a plan keeps, B's velocity (linear between samples)
    within 1e-4 m/s and rad/s (an interval's length squared over 8 times B's accelerations, a few
    1e-2 m/s^2: measured 3e-6)."""
    r, plan = capture12
    s = plan.sample(plan.t)
    assert np.array_equal(s["base_pose"], plan.base_pose) and np.array_equal(s["base_velocity"], plan.base_velocity)
    b = r.problem.base
    x0 = np.concatenate([plan.x[0], b.twist, np.zeros(6)])
    sim = simulator(r.problem.params, default_settings(), two_body=True).run(
        plan.t, plan.tau, x0, np.asarray(r.problem.payload), base=b.vector())
    between = plan.sample(sim.sub_t)
    d = np.abs(between["base_pose"] - sim.sub_x[:, 18:24])
    assert d[:, 0:3].max() <= POSE_TOL and d[:, 3:6].max() <= ANGLE_TOL
    R = np.array([ref.rotation(a) for a in sim.sub_x[:, 21:24]])
    v_sim = np.hstack([np.einsum("nij,nj->ni", R, sim.sub_x[:, 12:15]), np.einsum("nij,nj->ni", R, sim.sub_x[:, 15:18])])
    assert np.abs(between["base_velocity"] - v_sim).max() <= 1e-4
    d = plan.stack.to_dict()
    assert set(d) == {"linear_momentum", "angular_momentum", "phase_momentum", "base_peak_rate", "base_peak_angle"}
    assert all(isinstance(x, float) for x in d["linear_momentum"])


def test_a_warm_start_from_a_floating_plan_resolves_it(planner, capture12):
    """The same problem warm-started from its own plan (same shape and mesh, with multipliers):
    a few iterations (measured 2), the same plan: its objective within what Ipopt's tolerance
    lets a converged solve move (measured 4e-7 relative; 1e-5)."""
    r, plan = capture12
    again = planner.solve(r.problem, r.transcription, start_from=plan)
    assert again.status == "solved" and again.solver.iterations <= 3
    assert again.objective == pytest.approx(plan.objective, rel=1e-5)


@pytest.mark.slow
def test_the_floating_nlp_is_its_own_shape(capture12):
    r, _ = capture12
    shape = Shape.of(r.problem, r.transcription)
    fixed = Shape.of(parse(corner(12000.0)).problem, r.transcription)
    assert shape != fixed and shape.base is not None and fixed.base is None
    nlp = CollocationNLP(r.problem.params, shape, default_settings())
    L = nlp.layout
    assert L.nx == 15 and L.nh == 3 and len(L.momentum_link_intervals) == 0 and len(L.release_intervals) == 0


def test_the_plans_interface_loads_are_the_payloads_absolute_momentum_rate(capture40, mech):
    """The loads the plan's dynamics give (planner.verify.two_body_interface, for the reply)
    against the reference: at each sample the three bodies in I under the plan's torque, their
    accelerations from the reference's own equations, the payload's rate of momentum in R axes.
    The plan satisfies the dynamics at its points to Ipopt's tolerance (1e-6 of the 100 N force
    scale): 1e-3 N and N m of loads of a kN (measured 1e-5)."""
    from planner.verify import problem_samples, two_body_interface

    (r, plan), _ = capture40
    b, pl = r.problem.base, ref.payload_from_vector(r.problem.payload)
    payload = problem_samples(r.problem, plan.phase)[0]
    loads = two_body_interface(r.problem.params, b, plan.x, plan.a, plan.tau, plan.base_pose[:, 3:6],
                               plan.base_momentum(), payload)
    for k in range(0, len(plan.t), 7):
        st = states(plan, k)
        F, M = rt.payload_momentum_rate(pl, st, rt.forward_dynamics(mech, body(b), pl, st, plan.tau[k]))
        expect = [F[0], math.hypot(F[1], F[2]), math.hypot(M[1], M[2]), M[0]]
        assert loads[k] == pytest.approx(expect, abs=1e-3), k
    assert np.abs(loads[:, 0]).max() > 100.0  # N: the capture does load the interface
