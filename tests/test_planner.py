"""The planner: requests, transcriptions, solves, verification, retiming, replies."""
from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

import models
from planner import InvalidRequest, Planner, Transcription, check_reply, contact_request, default_request, loads, parse, plan_request
from planner.api import solve_request
from planner.reply import reply_from_plan
from planner.retime import retime
from planner.config import Settings, default_settings
from planner.collocation import CollocationNLP, Shape

DEG = math.pi / 180
CAPTURE = contact_request(0.08, (0.05, 0.02), (0.02, -0.01), (2 * DEG, 1 * DEG, -1 * DEG), (0.1 * DEG, 0, 0),
                          payload_mass=12000.0, id="capture")


# -- requests --------------------------------------------------------------------------
BAD = [
    (b"not json", None, "not valid JSON"),
    (b"[1, 2]", None, "must be a JSON object"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, NaN]}}', "start.pose[5]", "NaN"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, Infinity]}}', "start.pose[5]", "Infinity"),
    (b'{"kind": "dock", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}}', "kind", "is not one of"),
    (b'{"kind": "capture"}', "start", "required field 'start'"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0]}}', "start.pose", "too short"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, "a", 0]}}', "start.pose[4]", "not of type 'number'"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "colour": 1}', "colour", "unknown field"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "model": {"m_r": -1}}', "model.m_r", "must be positive"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "model": {"warp": 1}}', "model.warp", "unknown parameter"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "payload": {"mass": 10, "inertia": [1, 1, 5]}}',
     "payload.inertia", "triangle inequality"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "grid": {"intervals": 1}}', "grid.intervals", "minimum"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "grid": {"intervals": 100000}}', "grid.intervals", "integer in"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "duration": {"min": 5, "max": 2}}', "duration", "exceeds max"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "duration": -1}', "duration", None),
    (b'{"kind": "align", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "objective": "min_time"}', "duration", "free horizon"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "reply": {"fields": ["torque"]}}', "reply.fields[0]", None),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 1.6, 0]}}', "start.pose[4]", "pi/2"),
    (b'{"kind": "sequence", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "duration": [1, 2]}', "duration", "3 phase durations"),
    (b" " * 300000, None, "exceeds the limit"),
]


@pytest.mark.parametrize("text,field,message", BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_bad_requests_name_the_field(text, field, message):
    with pytest.raises(InvalidRequest) as exc:
        parse(loads(text))
    assert exc.value.field == field
    if message:
        assert message in str(exc.value)
    # The same over the one-shot API: an error reply, never an exception.
    reply = plan_request(text)
    assert reply["status"] == "error" and reply["error"]["code"] == "invalid_request"
    assert reply["error"]["field"] == field
    for k in ("reason", "objective", "verification", "solver"):
        assert k in reply


def test_id_is_echoed_and_defaults_are_documented():
    r = parse(CAPTURE)
    assert r.id == "capture" and r.transcription == Transcription(method="hermite-simpson", intervals=40, degree=3)
    ph = r.problem.phases[0]
    assert ph.duration_min == ph.duration_max > 0  # capture default: a fixed horizon
    assert np.all(np.isinf(ph.end_lb)) and np.all(np.isinf(ph.end_ub))  # ends anywhere allowed


# -- transcription -----------------------------------------------------------------------
@pytest.mark.parametrize("method", ["hermite-simpson", "legendre-gauss-radau"])
def test_torque_integral_is_exact_for_the_declared_interpolation(method):
    """The objective is the integral of tau^T tau of the torque linear between samples:
    compare with the closed form of an affine torque tau(t) = c0 + c1 t, int = sum over legs
    of (c0^2 T + c0 c1 T^2 + c1^2 T^3 / 3)."""
    req = parse(dict(CAPTURE, duration=3.0, grid={"method": method, "intervals": 5, "degree": 3}))
    nlp = CollocationNLP(req.problem.params, Shape.of(req.problem, req.transcription), default_settings())
    L = nlp.layout
    frac = np.full(5, 0.2)
    t = L.times(np.array([3.0]), frac)
    c0, c1 = np.linspace(-1, 1, 6), np.linspace(0.3, -0.2, 6)
    U = c0[None, :] + c1[None, :] * t[:, None]
    v = L.pack([3.0], np.zeros((L.n_points, 12)), np.zeros((L.n_points, 6)), L.knot_controls(U))
    T = 3.0
    exact = float(np.sum(c0 ** 2 * T + c0 * c1 * T ** 2 + c1 ** 2 * T ** 3 / 3))
    assert nlp.torque_integral(v, nlp.parameters(req.problem, frac)) == pytest.approx(exact, rel=1e-12)


@pytest.mark.slow
def test_shape_is_built_once_and_reused(planner):
    req = parse(CAPTURE)
    first = planner.solve(req.problem, req.transcription)
    second = planner.solve(req.problem, req.transcription)
    assert first.status == second.status == "solved"
    assert second.solver.cached and second.solver.build_time == 0.0
    assert second.objective == pytest.approx(first.objective, rel=1e-9)


@pytest.mark.slow
def test_hermite_simpson_and_radau_agree(planner):
    """Two transcriptions of the same problem converge to the same optimum (1 %). Both with
    the torque linear on 40 intervals: the torque-rate limit binds in the ramp from the start
    torque, where a coarser control grid alone costs more than 1 %."""
    hs = planner.solve(parse(CAPTURE).problem, Transcription(method="hermite-simpson", intervals=40))
    lgr = planner.solve(parse(CAPTURE).problem, Transcription(method="legendre-gauss-radau", intervals=40, degree=3))
    assert hs.status == lgr.status == "solved", (hs.reason, lgr.reason)
    assert lgr.verification.passed
    assert lgr.objective == pytest.approx(hs.objective, rel=0.01)


@pytest.mark.slow
def test_warm_start_from_a_neighbouring_plan(planner):
    req = parse(CAPTURE)
    base = planner.solve(req.problem, req.transcription)
    near = parse(dict(CAPTURE, start={"pose": CAPTURE["start"]["pose"],
                                      "velocity": [-0.082, *CAPTURE["start"]["velocity"][1:]]}))
    cold = planner.solve(near.problem, near.transcription)
    warm = planner.solve(near.problem, near.transcription, start_from=base)
    assert cold.status == warm.status == "solved"
    assert warm.objective == pytest.approx(cold.objective, rel=1e-6)
    assert warm.solver.iterations <= cold.solver.iterations


@pytest.mark.slow
def test_coarse_mesh_is_refined_until_verified(planner):
    """On 2 intervals the re-simulated motion departs from the plan by more than 0.5 mm (shown
    by a planner allowed no refinement), so the mesh is refined (intervals split where the
    error grows) and the plan solved again, then verified."""
    req = parse(dict(CAPTURE, grid={"intervals": 2}))
    s = default_settings().to_dict()
    s["verification"]["max_refinements"] = 0
    unrefined = Planner(Settings(s)).solve(req.problem, req.transcription)
    assert unrefined.status == "solver_failed" and "verification failed after 0 mesh refinements" in unrefined.reason
    assert unrefined.verification.max_pose_error > unrefined.verification.tolerances["pose"]
    plan = planner.solve(req.problem, req.transcription)
    assert plan.status == "solved", plan.reason
    assert plan.solver.refinements >= 1 and plan.solver.intervals[0] > 2
    assert plan.verification.passed and plan.verification.max_pose_error <= 0.5e-3


def test_timeout_is_an_error_reply():
    reply = plan_request(dict(CAPTURE, timeout=1e-4))
    assert reply["status"] == "error" and reply["error"]["code"] == "timeout"


@pytest.mark.parametrize("timeout", [1e-3, 5e-324])
def test_a_tiny_timeout_builds_nothing(timeout):
    """The deadline counts from the call and is looked at before every expensive step: a budget
    spent before the first NLP build answers timeout without building the (new) shape."""
    fresh = Planner()
    req = parse(dict(CAPTURE, grid={"intervals": 7}))
    plan = solve_request(req, timeout=timeout, start=time.monotonic() - 2 * timeout, planner=fresh)
    assert plan.status == "timeout" and plan.reason == "the wall-clock budget ran out"
    assert fresh.cached_shapes() == () and plan.solver.iterations == 0 and plan.solver.build_time == 0.0
    reply = reply_from_plan(req, plan, model=fresh.model(req.problem.params), settings=fresh.settings)
    assert reply["status"] == "error" and reply["error"]["code"] == "timeout"


@pytest.mark.parametrize("samples", [2, 5])
def test_too_few_samples_send_the_verified_plan(samples):
    """With few samples the torque linear between them is not the plan's torque: the reply then
    carries the plan's own (verified) samples, says so, and checks on its own."""
    reply = plan_request(dict(CAPTURE, reply={"samples": samples}))
    assert reply["status"] == "solved" and reply["verification"]["passed"]
    assert len(reply["t"]) > samples and f"reply.samples = {samples}" in reply["verification"]["note"]
    check = check_reply(reply)
    assert check["passed"] and check["max_pose_error"] == pytest.approx(reply["verification"]["max_pose_error"],
                                                                         rel=1e-6, abs=1e-12)


def test_resampled_reply_is_verified_as_sent():
    """Enough samples: the reply's own arrays are what was re-simulated (same figures). (60 no
    longer are: the torque's ramp from the start torque, 0.08 s long, falls between them.)"""
    reply = plan_request(dict(CAPTURE, reply={"samples": 120}))
    assert reply["status"] == "solved" and len(reply["t"]) == 120 and "note" not in reply["verification"]
    check = check_reply(reply)
    assert check["passed"] and check["max_pose_error"] == pytest.approx(reply["verification"]["max_pose_error"],
                                                                         rel=1e-6, abs=1e-12)


# -- objectives and retiming ---------------------------------------------------------------
@pytest.mark.slow
def test_min_time_retract_is_no_slower_than_toppra_on_the_straight_path(planner):
    """Collocation optimizes the path as well as its timing: its minimum time cannot exceed
    TOPP-RA's time-optimal traversal of the straight path under the same limits (interface off;
    torque and speed as tightened by their back-offs; the torque rate left unbinding by a large
    tau_dot_max) by more than the ramps TOPP-RA does without: the plan starts and ends on the
    holding torque, linear over its first and last interval, where TOPP-RA jumps to full torque,
    so at most one interval at each end besides the 1 %."""
    p = models.default()
    ms = default_settings()["margins"]
    req = parse({"kind": "retract", "start": {"pose": p.q_home.tolist()}, "objective": "min_time",
                 "duration": {"min": 0.2, "max": 10.0}, "constraints": {"interface": False},
                 "model": {"tau_dot_max": 1e4}})
    plan = planner.solve(req.problem, req.transcription)
    assert plan.status == "solved", plan.reason
    tight = p.replace({"tau_max": p.tau_max * (1 - ms["limit"] - ms["torque"]),
                       "alpha_dot_max": p.alpha_dot_max * (1 - ms["limit"] - ms["speed"])})
    path = np.linspace(p.q_home, p.q_retracted, 5)
    rt = retime(path, params=tight, interface=False)
    assert rt.duration is not None
    h = plan.horizons[0] / plan.solver.intervals[0]
    assert plan.horizons[0] <= rt.duration * 1.01 + 2 * h
    # Speed-limited: a leg runs at its tightened alpha_dot_max somewhere.
    ad = np.array(models.Model(p).functions["input_rates"].map(len(plan.t))(plan.x[:, :6].T, plan.x[:, 6:].T))
    assert np.abs(ad).max() == pytest.approx(tight.alpha_dot_max, rel=0.01)


@pytest.mark.slow
def test_toppra_retiming_respects_every_limit_and_is_time_optimal():
    p = models.default()
    payload = models.payload_from_request({"mass": 12000.0, "inertia": [24000, 48000, 48000], "com": [3, 0, 0]})
    path = np.linspace(p.q_home, p.q_retracted, 5)
    rt = retime(path, payload=payload, interface=False, samples=400)
    m = models.Model(p, payload)
    assert rt.duration > 0
    assert np.allclose(rt.alpha_dot[0], 0, atol=1e-7) and np.allclose(rt.alpha_dot[-1], 0, atol=1e-7)
    # Torques recomputed independently by Newton-Euler in pose space along the retimed motion.
    taus = []
    for q, a, ad, add in zip(rt.pose, rt.alpha, rt.alpha_dot, rt.alpha_ddot):
        qq, w, wd = m.pose_state(a, ad, add, q)
        taus.append(m.inverse_dynamics_pose(qq, w, wd))
    taus = np.array(taus)
    tol = 1e-3 * p.tau_max  # toppra's piecewise-constant acceleration between 200 grid points
    assert np.abs(taus).max() <= p.tau_max + tol
    assert np.abs(rt.alpha_dot).max() <= p.alpha_dot_max * (1 + 1e-7)
    # Time-optimal: 2 % faster along the same path breaks a limit (speed or torque).
    k = 1 / 0.98
    assert np.abs(rt.alpha_dot).max() * k > p.alpha_dot_max or np.abs(taus).max() * k ** 2 > p.tau_max


# -- replies -------------------------------------------------------------------------------
@pytest.mark.slow
def test_the_default_sequence_ends_retracted_at_rest_at_every_phase_boundary():
    req = default_request()
    reply = plan_request(req)
    assert reply["status"] == "solved", reply.get("reason")
    assert reply["id"] == "default" and [ph["kind"] for ph in reply["phases"]] == ["capture", "align", "retract"]
    t = np.asarray(reply["t"])
    assert t[0] == 0 and np.all(np.diff(t) > 0) and t[-1] == pytest.approx(reply["horizon"])
    pose, vel = np.asarray(reply["pose"]), np.asarray(reply["velocity"])
    p = models.default()
    assert np.allclose(pose[-1], p.q_retracted, atol=1e-9)
    for ph in reply["phases"]:  # at rest at every phase boundary
        k = int(np.argmin(np.abs(t - ph["t_end"])))
        assert np.allclose(vel[k], 0, atol=1e-9)
    align_end = int(np.argmin(np.abs(t - reply["phases"][1]["t_end"])))
    assert np.allclose(pose[align_end, 1:], 0, atol=1e-9)  # coaxial after alignment
    for k in ("alpha", "alpha_dot", "tau", "pose", "velocity", "leg_length"):
        assert np.asarray(reply[k]).shape == (len(t), 6)
    assert np.asarray(reply["interface_load"]).shape == (len(t), 4)
    assert reply["verification"]["max_state_error"] is not None
    json.dumps(reply)  # plain data


def test_reply_fields_and_samples_select_what_the_reply_carries():
    reply = plan_request(dict(CAPTURE, reply={"fields": ["t", "tau"], "samples": 120}))
    assert reply["status"] == "solved"
    assert "leaves out pose, velocity" in reply["verification"]["note"]  # cannot be re-checked alone
    assert len(reply["t"]) == 120 and np.allclose(np.diff(reply["t"]), reply["horizon"] / 119)
    assert np.asarray(reply["tau"]).shape == (120, 6)
    assert "pose" not in reply and "alpha" not in reply
    for k in ("status", "id", "objective", "verification", "solver"):
        assert k in reply


@pytest.mark.slow
def test_check_reply_catches_a_tampered_plan():
    reply = plan_request(CAPTURE)
    assert check_reply(reply, CAPTURE)["passed"]
    # The reply carries its payload, overrides and limits: it checks alone, to the same figures.
    alone = check_reply(reply)
    assert alone["passed"] and alone["max_state_error"] == check_reply(reply, CAPTURE)["max_state_error"]
    bad = dict(reply, tau=(np.asarray(reply["tau"]) * 1.2).tolist())
    check = check_reply(bad, CAPTURE)
    assert not check["passed"] and check["max_pose_error"] > 0.5e-3


@pytest.mark.slow
def test_replies_follow_the_published_reply_schema():
    import jsonschema

    from planner.request import SCHEMA_FILE

    schema = json.loads(SCHEMA_FILE.with_name("reply.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    for req in (CAPTURE, b"not json", contact_request(-0.05, id="separating")):
        jsonschema.validate(plan_request(req), schema)


# -- ground test stand -----------------------------------------------------------------------
STAND = {"g": [-9.81, 0.0, 0.0]}


@pytest.mark.slow
def test_ground_stand_plan_is_verified_segment_by_segment():
    """Under gravity the mechanism under constant torques is unstable (real eigenvalues of a few
    1/s): the open-loop re-simulation departs whatever the plan, so each segment is
    re-simulated from the planned state instead, and the open-loop departure is reported."""
    p = models.default().replace(STAND)
    m = models.Model(p)
    pl = models.payload_vector(100.0, None, [0, 0, 0])
    tau = m.inverse_dynamics_pose(p.q_home, np.zeros(6), np.zeros(6), payload=pl)
    assert np.all(tau > 0)  # the legs push the ring up against its weight
    reply = plan_request(contact_request(0.05, payload={"mass": 100.0}, model=STAND, id="stand"))
    assert reply["status"] == "solved", reply.get("reason")
    v = reply["verification"]
    assert v["mode"] == "segments" and v["passed"] and v["max_pose_error"] <= 0.5e-3
    assert v["open_loop"]["max_pose_error"] > v["max_pose_error"]
    # In orbit the same check is the plain open-loop re-simulation.
    assert plan_request(CAPTURE)["verification"]["mode"] == "open-loop"


def test_payload_too_heavy_for_the_stand_is_infeasible():
    reply = plan_request(contact_request(0.05, payload={"mass": 500.0}, model=STAND, id="heavy-stand"))
    assert reply["status"] == "infeasible" and "weight 4905 N" in reply["reason"]
