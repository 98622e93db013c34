"""Failed drives (the request's ``faults``) against independent computations.

* Requests: a bad fault is refused naming its field; a start that moves a locked leg is refused
  naming the leg and its speed.
* The plans re-simulated by a numpy integration of the reference model (tests/reference.py: no
  CasADi, no planner code; scipy's DOP853 at tight tolerances, segment by segment between the
  samples) under the commanded drives' torques, linear between the samples, with each fault's
  law: a free drive's zero, a shorted drive's -c alpha_dot of the integrated state, a locked leg
  held (its reaction solved from Lddot_i = 0 at every evaluation).
* A weak drive within its scaled limits; prechecks that decide without an NLP; every kind with
  each mode solved and verified, or infeasible with a reason naming the fault; the healthy plan
  equal to main's; the gains of a plan with failed drives.

``python3 tests/test_faults.py`` prints the measurements quoted in models/MODEL.md ("Failed
drives"): the precheck times, the two transcriptions of a lock, and the IDSS-corner capture with
each single fault (speed is measured there, never in a test).
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import models
import reference as ref
from planner import InvalidRequest, Planner, loads, parse, plan_request
from planner.bench import cases
from planner.config import default_settings
from planner.problem import drive_rates
from planner.verify import ReplyError, check_reply

SEPARATE = json.loads((Path(__file__).parents[1] / "planner" / "examples" / "separate.json").read_text())
LEG = 2  # the failed drive of the single-fault cases
INTERVALS = 20  # enough for every capture here to pass verification without refinement


@pytest.fixture(scope="module")
def solved(planner):
    """``solved(request)``: (problem, plan) of a request, solved once for the module (several
    claims below read the same plan: a mode's capture, the healthy one)."""
    plans: dict[str, tuple] = {}

    def get(request: dict):
        key = json.dumps(request, sort_keys=True)
        if key not in plans:
            plans[key] = solve(planner, request)
        return plans[key]
    return get


def capture(faults, **extra) -> dict:
    """The IDSS-corner capture of a 12 t vehicle (the benchmark's) on INTERVALS intervals."""
    return dict(cases()["capture"], grid={"intervals": INTERVALS}, faults=faults, **extra)


def still(request: dict, leg: int) -> dict:
    """``request`` with its start twist projected so that ``leg``'s input link is still (its
    component along the leg's row A_i of the leg matrix removed): a start a locked leg allows."""
    mech = ref.Mechanism.from_mapping(models.default().to_dict())
    pose = np.asarray(request["start"]["pose"], float)
    w = np.asarray(request["start"].get("velocity", [0.0] * 6), float)
    ai = ref.leg_matrix(mech, pose)[leg - 1]
    w = w - ai * (ai @ w) / (ai @ ai)
    return dict(request, start=dict(request["start"], velocity=w.tolist()))


def solve(planner, request):
    req = parse(request)
    return req.problem, planner.solve(req.problem, req.transcription)


def resimulate(problem, plan, rtol: float = 1e-11, atol: float = 1e-13):
    """The plan flown open loop on the reference model with its faults: states (N, 12) at the
    plan's samples and the torque each drive gives there (N, 6)."""
    p = problem.params
    mech = ref.Mechanism.from_mapping(p.to_dict())
    payload = ref.payload_from_vector(problem.payload)
    F = problem.faults
    U = np.where(F.commanded[None, :], plan.tau, 0.0)  # the commands; the rest is the faults' laws
    damping, locked = F.damping(p), F.locked

    def rhs_on(k):
        h = plan.t[k + 1] - plan.t[k]

        def rhs(t, x):
            u = U[k] + (t - plan.t[k]) / h * (U[k + 1] - U[k])
            a, _ = ref.fault_forward_dynamics(mech, x[0:6], x[6:12], u, damping, locked, payload)
            return np.concatenate([ref.pose_rate(x[0:6], x[6:12]), a])
        return rhs

    X = np.empty_like(plan.x)
    X[0] = plan.x[0]
    for k in range(len(plan.t) - 1):
        sol = solve_ivp(rhs_on(k), (plan.t[k], plan.t[k + 1]), X[k], method="DOP853", rtol=rtol, atol=atol)
        X[k + 1] = sol.y[:, -1]
    tau = np.stack([ref.fault_forward_dynamics(mech, x[0:6], x[6:12], u, damping, locked, payload)[1]
                    for x, u in zip(X, U)])
    return X, tau


def lock_bound(v) -> float:
    """How far the planner's RK4 re-simulation may move a locked leg [m]: the constraint holds
    exactly in the dynamics it integrates, so only by its integration error, whose bound it
    reports: |dL| <= |dp| + |d(R b)| <= position + 3 r_r angle (each of the three angles turning
    R b by at most r_r times its error)."""
    return v.error_bound["position"] + 3 * models.default().r_r * v.error_bound["angle"]


def leg_lengths(X: np.ndarray) -> np.ndarray:
    mech = ref.Mechanism.from_mapping(models.default().to_dict())
    return np.stack([ref.leg_lengths(mech, x[0:6]) for x in X])


# -- requests ----------------------------------------------------------------------------
BASE = {"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0], "velocity": [-0.1, 0, 0, 0, 0, 0]}}
BAD = [
    ([{"leg": 2, "mode": "weak"}], "faults[0].torque_scale", "needs its torque_scale"),
    ([{"leg": 2, "mode": "weak", "torque_scale": 1.0}], "faults[0].torque_scale", "maximum of 1"),
    ([{"leg": 2, "mode": "weak", "torque_scale": 0}], "faults[0].torque_scale", "minimum of 0"),
    ([{"leg": 1, "mode": "free"}, {"leg": 2, "mode": "free", "torque_scale": 0.5}], "faults[1].torque_scale",
     "weak drive only"),
    ([{"leg": 3, "mode": "free"}, {"leg": 3, "mode": "shorted"}], "faults[1].leg", "at most one per leg"),
    ([{"leg": 0, "mode": "free"}], "faults[0].leg", "minimum of 1"),
    ([{"leg": 2.5, "mode": "free"}], "faults[0].leg", "not of type 'integer'"),
    ([{"leg": 2, "mode": "jammed"}], "faults[0].mode", "is not one of"),
    ([{"leg": 2}], "faults[0].mode", "required field 'mode'"),
    ([{"leg": 2, "mode": "free", "when": 1.0}], "faults[0].when", "unknown field"),
    ({"leg": 2, "mode": "free"}, "faults", "not of type 'array'"),
]


@pytest.mark.parametrize("faults,field,message", BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_bad_faults_are_refused_naming_the_field(faults, field, message):
    with pytest.raises(InvalidRequest, match=message) as exc:
        parse(dict(BASE, faults=faults))
    assert exc.value.field == field
    reply = plan_request(json.dumps(dict(BASE, faults=faults)))
    assert reply["status"] == "error" and reply["error"]["code"] == "invalid_request"
    assert reply["error"]["field"] == field


def test_a_start_that_moves_a_locked_leg_is_refused_naming_the_leg_and_its_speed():
    """Closing at 0.1 m/s from home every leg shortens at 0.1 x 0.5 / 0.648 / lambda = 48.45
    rad/s (the reference's leg matrix); a locked leg cannot."""
    mech = ref.Mechanism.from_mapping(models.default().to_dict())
    rate = ref.input_rates(mech, BASE["start"]["pose"], BASE["start"]["velocity"])[3]
    with pytest.raises(InvalidRequest, match=rf"leg 4 is locked.* {rate:+.4g} rad/s") as exc:
        parse(dict(BASE, faults=[{"leg": 4, "mode": "locked"}]))
    assert exc.value.field == "start.velocity"
    moved = still(BASE, 4)  # the same start with leg 4 still is planned
    assert abs(drive_rates(models.default(), moved["start"]["pose"], moved["start"]["velocity"])[3]) < 1e-12
    assert parse(dict(moved, faults=[{"leg": 4, "mode": "locked"}])).problem.faults.locked[3]
    # A sensed rate within [faults] still_rate is the sensor's: the start is taken still.
    still_rate = default_settings()["faults"]["still_rate"]
    ai = ref.leg_matrix(mech, BASE["start"]["pose"])[3]
    noisy = np.asarray(moved["start"]["velocity"]) + 0.5 * still_rate * mech.lam * ai / (ai @ ai)
    assert ref.input_rates(mech, BASE["start"]["pose"], noisy)[3] == pytest.approx(0.5 * still_rate)
    pr = parse(dict(BASE, start=dict(BASE["start"], velocity=noisy.tolist()),
                    faults=[{"leg": 4, "mode": "locked"}])).problem
    assert abs(ref.input_rates(mech, pr.start_pose, pr.start_velocity)[3]) < 1e-12
    assert np.allclose(pr.start_velocity, moved["start"]["velocity"], atol=1e-15)


def test_faults_travel_as_plain_frozen_data():
    r = parse(loads(json.dumps(dict(BASE, faults=[{"leg": 5, "mode": "weak", "torque_scale": 0.25},
                                                  {"leg": 1, "mode": "shorted"}]))))
    F = r.problem.faults
    assert F.to_list() == [{"leg": 1, "mode": "shorted"}, {"leg": 5, "mode": "weak", "torque_scale": 0.25}]
    assert F.commanded.tolist() == [False, True, True, True, True, True]
    assert F.limit_scale.tolist() == [math.inf, 1.0, 1.0, 1.0, 0.25, 1.0]
    assert F.damping(r.problem.params).tolist() == [r.problem.params.drive_damping, 0, 0, 0, 0, 0]
    assert F.describe() == "leg 1 shorted and leg 5 weak (torque_scale 0.25)"
    assert hash(r.problem.faults) == hash(parse(dict(BASE, faults=F.to_list())).problem.faults)
    assert not parse(BASE).problem.faults


# -- each mode against the reference -----------------------------------------------------
@pytest.mark.slow
def test_a_locked_leg_is_held_and_its_reaction_is_the_plans(solved):
    """Re-simulated with the five other drives' torques, leg 2's length stays constant to 1e-9 m
    (the integration's own error is below 1e-11 m at rtol 1e-11), and the brake's reaction the
    re-simulation needs equals the plan's torque of leg 2 within 1 % of brake_torque (the
    resolution that matters for whether the brake holds; the two differ by the collocation's
    error, measured 0.1 % of brake_torque at 20 intervals). The brake holds: within brake_torque."""
    problem, plan = solved(still(capture([{"leg": LEG, "mode": "locked"}]), LEG))
    assert plan.status == "solved", plan.reason
    assert plan.faults == problem.faults
    X, tau = resimulate(problem, plan)
    L = leg_lengths(X)[:, LEG - 1]
    assert np.max(np.abs(L - L[0])) <= 1e-9
    p = problem.params
    assert np.max(np.abs(tau[:, LEG - 1] - plan.tau[:, LEG - 1])) <= 0.01 * p.brake_torque
    assert np.max(np.abs(plan.tau[:, LEG - 1])) > 0.1  # a reaction there is to compare
    assert np.max(np.abs(plan.tau[:, LEG - 1])) <= p.brake_torque
    assert np.max(np.abs(X[:, 0:3] - plan.x[:, 0:3])) <= 0.5e-3
    v = plan.verification
    assert v.passed and v.limit_violations["brake"] == 0.0 and v.worst["brake"]["leg"] == LEG
    assert v.faults["lock_drift"] <= lock_bound(v)  # the planner's RK4 re-simulation holds it too
    mech = ref.Mechanism.from_mapping(p.to_dict())
    rates = np.array([ref.input_rates(mech, x[0:6], x[6:12])[LEG - 1] for x in plan.x])
    assert np.max(np.abs(rates)) <= 1e-6 * p.alpha_dot_max  # the plan's: Ipopt's tolerance on the lock rows


@pytest.mark.slow
def test_a_free_drive_gives_no_torque_and_the_plan_flies(solved):
    """Leg 2's torque is zero at every sample (a fixed control, exactly), and the plan flown on
    the reference model with the other five torques stays within the 0.5 mm the verification
    demands."""
    problem, plan = solved(capture([{"leg": LEG, "mode": "free"}]))
    assert plan.status == "solved", plan.reason
    assert np.all(plan.tau[:, LEG - 1] == 0.0)
    X, tau = resimulate(problem, plan)
    assert np.all(tau[:, LEG - 1] == 0.0)
    assert np.max(np.abs(X[:, 0:3] - plan.x[:, 0:3])) <= 0.5e-3
    assert np.max(np.abs(X[:, 3:6] - plan.x[:, 3:6])) <= default_settings()["verification"]["angle_tolerance"]


@pytest.mark.slow
def test_a_shorted_drive_gives_its_back_emf_torque(solved):
    """Leg 2's torque is -c alpha_dot at every sample of the plan, alpha_dot from the plan's
    states by the reference kinematics (the same number computed twice: to round-off, 1e-12 of
    the peak); flown on the reference model under that law, the plan stays within 0.5 mm; and
    the law is what the plan is made of: the damping dissipates energy, so the capture costs
    the five drives left less than the six healthy ones (2.99 against 3.69 N^2 m^2 s here)."""
    problem, plan = solved(capture([{"leg": LEG, "mode": "shorted"}]))
    assert plan.status == "solved", plan.reason
    p = problem.params
    mech = ref.Mechanism.from_mapping(p.to_dict())
    law = np.array([-p.drive_damping * ref.input_rates(mech, x[0:6], x[6:12])[LEG - 1] for x in plan.x])
    peak = np.max(np.abs(law))
    assert peak > 1.0  # about 40 rad/s at latching: 2 N m
    assert np.max(np.abs(plan.tau[:, LEG - 1] - law)) <= 1e-12 * peak
    X, tau = resimulate(problem, plan)
    assert np.max(np.abs(X[:, 0:3] - plan.x[:, 0:3])) <= 0.5e-3
    _, healthy = solved(capture([]))
    assert plan.objective < healthy.objective


@pytest.mark.slow
def test_a_weak_drive_stays_within_its_scaled_limits(solved):
    """Leg 1 at 20 % (0.8 N m, 4 N m/s): the healthy plan's leg 1 peaks at 1.01 N m, so the
    scaled bound binds (at its tightened value, 0.8 x (1 - 0.002 - 0.10)), the other legs keep
    the full limits, and the verification checks leg 1 against 0.8 N m."""
    scale = 0.2
    problem, plan = solved(capture([{"leg": 1, "mode": "weak", "torque_scale": scale}]))
    assert plan.status == "solved", plan.reason
    p = problem.params
    ms = default_settings()["margins"]
    tight = scale * p.tau_max * (1 - ms["limit"] - ms["torque"])
    _, healthy = solved(capture([]))
    assert np.max(np.abs(healthy.tau[:, 0])) > tight
    peak = np.max(np.abs(plan.tau[:, 0]))
    assert tight * (1 - 1e-3) <= peak <= tight * (1 + 1e-6)
    rate = np.max(np.abs(np.diff(plan.tau[:, 0]) / np.diff(plan.t)))
    assert rate <= scale * p.tau_dot_max * (1 - ms["limit"] - ms["torque_rate"]) * (1 + 1e-6)
    assert np.max(np.abs(plan.tau[:, 1:])) > tight * (1 + 1e-3)  # the others are not held to it
    v = plan.verification
    assert v.passed and v.worst["torque"]["leg"] == 1 and v.worst["torque"]["limit"] == scale * p.tau_max
    assert plan.objective > healthy.objective


# -- prechecks ---------------------------------------------------------------------------
PRECHECKED = [
    ({"kind": "retract", "start": {"pose": [0.3, 0, 0, 0, 0, 0]}, "faults": [{"leg": 2, "mode": "locked"}]},
     "with leg 2 locked, the retracted pose needs leg 2 at 0.4587 m, it is held at 0.5103 m"),
    ({"kind": "align", "start": {"pose": [0.3, 0.0, 0.0, 0.0, 0.0, 0.0]}, "goal": {"pose": [0.25, 0, 0, 0, 0, 0]},
      "faults": [{"leg": 6, "mode": "locked"}]}, "with leg 6 locked, the end pose of phase 0 (align) needs leg 6"),
    (dict(cases()["capture"], faults=[{"leg": 1, "mode": "free"}] + [
        {"leg": j, "mode": "weak", "torque_scale": 0.005} for j in range(2, 7)]),
     "the drives left can push, at most 63 N"),
    (dict(SEPARATE, faults=[{"leg": 2, "mode": "locked"}]),
     "with leg 2 locked, the push cannot fade out at the release at 0.1 m/s: leg 2's ring joint runs on a "
     "sphere of 0.4587 m about its base joint, which takes 0.0213 m/s^2 towards it"),
]
PRECHECK_IDS = ["retract-locked", "goal-locked", "energy", "release-locked"]


@pytest.mark.parametrize("request_,reason", PRECHECKED, ids=PRECHECK_IDS)
def test_a_precheck_decides_without_an_nlp(request_, reason):
    """The retracted pose needs every leg at 0.4587 m (the reference: sqrt(0.2^2 + 0.4128^2)),
    a leg locked at 0.3 m coaxial is at 0.5103 m; the drives left (one free, five at 0.5 % of
    4 N m) push at most 5 x 0.02 / lambda = 63 N, which cannot stop 12 t at 0.1 m/s in the
    stroke left; a push-off released at 0.1 m/s with the twist rate zero would need the
    locked leg's ring joint, on its sphere of 0.4587 m, to turn without acceleration towards
    the centre, (0.1 - sqrt(3) 0.001 x 0.6)^2 / 0.4587 = 0.0213 m/s^2 against the rates'
    3 x 0.001^2 x 0.6. The planner answers without building an NLP."""
    pl = Planner()
    req = parse(request_)
    plan = pl.solve(req.problem, req.transcription)
    assert plan.status == "infeasible" and reason in plan.reason
    assert plan.solver.status == "not_run" and plan.solver.iterations == 0 and pl.cached_shapes() == ()
    mech = ref.Mechanism.from_mapping(req.problem.params.to_dict())
    if request_["kind"] == "retract":
        assert ref.leg_lengths(mech, [0.2, 0, 0, 0, 0, 0])[1] == pytest.approx(0.4587, abs=5e-5)
        assert ref.leg_lengths(mech, [0.3, 0, 0, 0, 0, 0])[1] == pytest.approx(0.5103, abs=5e-5)


@pytest.mark.slow
def test_an_align_with_a_locked_leg_ends_where_the_leg_allows(solved):
    """An align has a coaxial end at any x_c: with leg 6 locked there is exactly one, where leg
    6 keeps its length (x_c = sqrt(L^2 - d^2), d its lateral span); the plan ends there."""
    start = [0.3, 0.06, 0.04, 0.03, -0.02, 0.02]
    problem, plan = solved({"kind": "align", "start": {"pose": start}, "payload": cases()["align"]["payload"],
                                    "grid": {"intervals": INTERVALS}, "faults": [{"leg": 6, "mode": "locked"}]})
    assert plan.status == "solved", plan.reason
    mech = ref.Mechanism.from_mapping(problem.params.to_dict())
    held = ref.leg_lengths(mech, start)[5]
    d = np.linalg.norm((mech.b - mech.a)[5, 1:])
    assert plan.x[-1, 0] == pytest.approx(math.sqrt(held ** 2 - d ** 2), abs=1e-6)
    assert np.allclose(plan.x[-1, 1:6], 0.0, atol=1e-8)


# -- every kind, each mode ---------------------------------------------------------------
def _kind_request(kind: str, mode: str) -> dict:
    fault = {"leg": LEG, "mode": mode, **({"torque_scale": 0.5} if mode == "weak" else {})}
    base = SEPARATE if kind == "separate" else cases()[kind]
    req = dict(base, grid={"intervals": INTERVALS}, faults=[fault])
    return still(req, LEG) if mode == "locked" else req


MATRIX = [(k, m) for k in ("capture", "align", "retract", "separate", "sequence")
          for m in ("weak", "free", "shorted", "locked")]


@pytest.mark.parametrize("kind,mode", MATRIX, ids=[f"{k}-{m}" for k, m in MATRIX])
@pytest.mark.slow
def test_every_kind_with_each_mode_solves_and_verifies_or_names_the_fault(solved, kind, mode):
    problem, plan = solved(_kind_request(kind, mode))
    if plan.status == "infeasible":
        assert f"with leg {LEG} {mode}" in plan.reason
        return
    assert plan.status == "solved", plan.reason
    v = plan.verification
    assert v.passed and v.max_limit_violation <= v.tolerances["limit"]
    assert plan.faults == problem.faults
    if mode in ("free", "shorted"):
        assert np.all(problem.faults.limit_scale[LEG - 1] == math.inf)
    if mode == "free":
        assert np.all(plan.tau[:, LEG - 1] == 0.0)
    if mode == "locked":
        assert v.faults["lock_drift"] <= lock_bound(v) and v.limit_violations["brake"] == 0.0


# -- the healthy plan --------------------------------------------------------------------
# Main's plan of the benchmark capture on 20 intervals (commit 6da4a45, before failed drives):
# objective [N^2 m^2 s], horizon [s], the end state and the column sums of its torques.
MAIN_CAPTURE_20 = {
    "objective": 3.6915931314580233, "nv": 884, "ng": 1475, "t_end": 4.870929471949507,
    "x_end": [0.3609682873871995, 0.2593177993033171, -0.12480766744069821, 0.08341807164554553,
              -0.006892652025702727, 0.029258838984606617, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    "tau_sum": [16.431990870944496, 18.256778615348367, 9.580442590440835, -6.464444924920489,
                -16.470070856654864, -1.2774743622891587],
    "x_sum": [16.115920469150605, 7.319711565108505, -0.6408797618041622, 3.1974813338253982, 0.912195060357109,
              1.6372031080278513, -1.1917226031563102, 1.562985338853405, -1.5914456365981058, 0.13158059496830535,
              -0.4556276237093242, -0.16718544573949234],
}


@pytest.mark.slow
def test_the_healthy_plan_is_mains(planner, solved):
    """Failed drives change nothing of a healthy NLP but its parameters: the same size, and the
    same optimum (main's figures, to round-off: the derivative blocks are now built from merged
    subexpressions, which reorders sums; measured 2.4e-16 relative on the objective and 3e-15
    of each array's range, so 1e-12 and 1e-9 leave room for another machine's arithmetic and
    still catch any change of the problem)."""
    problem, plan = solved(capture([]))
    req = parse(capture([]))
    nlp, _ = planner.nlp(req.problem, req.transcription)
    assert (nlp.layout.nv, nlp.layout.ng) == (MAIN_CAPTURE_20["nv"], MAIN_CAPTURE_20["ng"])
    assert plan.objective == pytest.approx(MAIN_CAPTURE_20["objective"], rel=1e-12)
    for key in ("t_end", "x_end", "tau_sum", "x_sum"):
        got = {"t_end": plan.t[-1], "x_end": plan.x[-1], "tau_sum": plan.tau.sum(axis=0),
               "x_sum": plan.x.sum(axis=0)}[key]
        assert np.allclose(got, MAIN_CAPTURE_20[key], rtol=1e-9, atol=1e-12), key


# -- gains -------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["free", "shorted", "locked"])
@pytest.mark.slow
def test_the_gains_use_only_the_drives_left(solved, mode):
    """The failed drive's row of every gain is zero; the linearization the gains are designed
    on is the reference's fault dynamics differentiated by central differences (step 1e-6 of
    each coordinate's scale: truncation 1e-12 relative, round-off 1e-10; 1e-6 of the largest
    entry bounds both); the gains are finite and hold the end (the closed loop at the end has
    no pole right of zero beyond round-off)."""
    from planner import feedback as fb
    from planner import verify as ver

    req = capture([{"leg": LEG, "mode": mode}])
    problem, plan = solved(still(req, LEG) if mode == "locked" else req)
    assert plan.status == "solved", plan.reason
    S = default_settings()
    f = S["feedback"]
    payload = ver.problem_samples(problem, plan.phase)[0]
    K = fb.gains(problem.params, payload, plan.t, plan.x, plan.a, plan.tau, fb.Weights.from_settings(S),
                 f["substep"], max_pole=f["pole_per_cycle"] * f["control_rate"], faults=problem.faults,
                 rank_tolerance=S["faults"]["rank_tolerance"])
    assert np.all(np.isfinite(K)) and np.all(K[:, LEG - 1, :] == 0.0) and np.abs(K).max() > 0
    A, B = fb.linearization(problem.params, payload, plan.x, plan.a, plan.tau, faults=problem.faults)
    assert np.all(B[:, :, LEG - 1] == 0.0)
    mech = ref.Mechanism.from_mapping(problem.params.to_dict())
    pl = ref.payload_from_vector(problem.payload)
    F = problem.faults
    scale = np.array([0.1] * 3 + [0.1] * 3 + [0.1] * 3 + [0.01] * 3)
    for k in (len(plan.t) // 3, len(plan.t) - 1):
        u = np.where(F.commanded, plan.tau[k], 0.0)

        def f_of(x, u):
            a, _ = ref.fault_forward_dynamics(mech, x[0:6], x[6:12], u, F.damping(problem.params), F.locked, pl)
            return np.concatenate([ref.pose_rate(x[0:6], x[6:12]), a])

        Afd = np.stack([(f_of(plan.x[k] + e, u) - f_of(plan.x[k] - e, u)) / (2 * e[i])
                        for i, e in enumerate(np.diag(1e-6 * scale))], axis=1)
        Bfd = np.stack([(f_of(plan.x[k], u + e) - f_of(plan.x[k], u - e)) / 2e-6 for e in np.eye(6) * 1e-6], axis=1)
        Bfd[:, ~F.commanded] = 0.0
        assert np.abs(A[k] - Afd).max() <= 1e-6 * np.abs(Afd).max()
        assert np.abs(B[k] - Bfd).max() <= 1e-6 * np.abs(Bfd).max()
    poles = np.linalg.eigvals(A[-1] - B[-1] @ K[-1])
    assert poles.real.max() <= 1e-6


# -- a reply's re-check ------------------------------------------------------------------
def test_check_reply_reverifies_a_plan_with_its_faults(solved):
    """A reply carrying its faults re-checks on its own: the shorted drive's torque comes from
    the law along the re-simulation (without the faults the same arrays are a plan of six
    commanded drives, which the re-check also passes: the law's samples reproduce it)."""
    problem, plan = solved(capture([{"leg": LEG, "mode": "shorted"}]))
    reply = {"t": plan.t.tolist(), "tau": plan.tau.tolist(), "pose": plan.x[:, 0:6].tolist(),
             "velocity": plan.x[:, 6:12].tolist(), "faults": problem.faults.to_list(),
             "payload": {"mass": problem.payload[0], "com": list(problem.payload[1:4]),
                         "inertia": [problem.payload[4], problem.payload[5], problem.payload[6]]},
             "constraints": sorted(problem.constraints)}
    v = check_reply(reply)
    assert v["passed"] and v["faults"]["torque_error"] == pytest.approx(plan.verification.faults["torque_error"])
    assert v["worst"]["torque"]["leg"] != LEG  # the shorted drive's torque is no command: no torque limit



@pytest.mark.parametrize("faults,field", [
    ("x", "faults"), ([{"leg": 7, "mode": "free"}], "faults[0].leg"), ([{"leg": 2, "mode": "jammed"}], "faults[0].mode"),
    ([{"leg": 2, "mode": "weak"}], "faults[0].torque_scale"),
    ([{"leg": 2, "mode": "free"}, {"leg": 2, "mode": "locked"}], "faults[1].leg"),
])
def test_a_reply_whose_faults_echo_is_garbage_is_refused_naming_it(faults, field):
    """The echo is read as a request's ``faults`` is: by the request schema, then the Faults rules."""
    n = 3
    reply = {"t": [0.0, 0.5, 1.0], "tau": [[0.0] * 6] * n, "pose": [[0.0] * 6] * n, "velocity": [[0.0] * 6] * n,
             "faults": faults}
    with pytest.raises(ReplyError) as exc:
        check_reply(reply)
    assert exc.value.field == field

# -- measurements (python3 tests/test_faults.py) -----------------------------------------
def bench(out=print) -> dict:
    """The figures of models/MODEL.md "Failed drives": precheck times (median of 21 calls, the
    model built) and the IDSS-corner capture of a 12 t vehicle (40 intervals) with each single
    fault: objective, peak torque, iterations, time, status (a locked leg's: refused, the start
    moves every leg; "locked-still": the same start with that leg's input link still)."""
    from planner.solve import precheck

    res: dict = {"precheck_ms": {}, "single": {}}
    pl = Planner()
    for (request_, _), name in zip(PRECHECKED, PRECHECK_IDS):
        req = parse(request_)
        model = pl.model(req.problem.params)
        times = []
        for _ in range(21):
            t0 = time.perf_counter()
            precheck(req.problem, model, pl.settings)
            times.append(time.perf_counter() - t0)
        res["precheck_ms"][name] = 1e3 * float(np.median(times))
    out(f"precheck [ms]: {res['precheck_ms']}")
    base = dict(cases()["capture"], grid={"intervals": 40})
    for leg in range(1, 7):
        for mode in ("healthy", "weak", "free", "shorted", "locked", "locked-still"):
            if mode == "healthy" and leg > 1:
                continue
            kind = mode.split("-")[0]
            faults = [] if mode == "healthy" else [{"leg": leg, "mode": kind, **({"torque_scale": 0.5} if kind == "weak" else {})}]
            request_ = dict(base, faults=faults)
            try:
                req = parse(still(request_, leg) if mode == "locked-still" else request_)
            except InvalidRequest as exc:
                res["single"][f"{mode} {leg}"] = {"status": "invalid_request", "reason": str(exc)}
                out(f"{mode:8s} leg {leg}: refused: {exc}")
                continue
            t0 = time.perf_counter()
            plan = pl.solve(req.problem, req.transcription)
            row = {"status": plan.status, "objective": plan.objective, "iterations": plan.solver.iterations,
                   "time_s": time.perf_counter() - t0,
                   "peak_tau": None if plan.tau is None else np.abs(plan.tau).max(axis=0).round(3).tolist(),
                   "reason": plan.reason}
            res["single"][f"{mode} {leg}"] = row
            out(f"{mode:8s} leg {leg}: {row}")
    return res


if __name__ == "__main__":
    bench()
