"""Plans made to be flown in closed loop: rest is an equilibrium, no torque steps, margins.

Checked against independent computations: the holding torque from the numpy Newton-Euler of
tests/reference.py at the end pose (zero twist and twist rate); the plan's end held under its
last torque, flown by the independent plant of tests/plant.py; the sampled torque rate; a start
inside the stroke back-off planned and verified, one beyond the stop refused before any solve.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import models
import reference as ref
from plant import Plant
from planner import Planner, contact_request, default_request, parse, plan_request
from planner.config import Settings, default_settings
from planner.problem import holding_torque

P = models.default()
MARGINS = default_settings()["margins"]
STAND = {"g": [-9.81, 0.0, 0.0]}
VEHICLE = {"mass": 12000.0, "inertia": [24000.0, 48000.0, 48000.0], "com": [3.0, 0.0, 0.0]}


@pytest.fixture(scope="module")
def sequence():
    reply = plan_request(default_request())
    assert reply["status"] == "solved", reply.get("reason")
    return reply


def _ends(reply):
    t = np.asarray(reply["t"])
    return [int(np.argmin(np.abs(t - ph["t_end"]))) for ph in reply["phases"]]


def test_holding_torque_matches_the_reference_newton_euler(rng):
    """planner.problem.holding_torque (numpy, no CasADi) against the reference inverse dynamics
    at zero twist and twist rate, on a ground stand, at seeded poses and payloads: both solve
    the same 6x6 statics, so they agree to round-off (1e-9 relative)."""
    from conftest import sample_payload, sample_pose

    p = P.replace(STAND)
    mech = ref.Mechanism.from_mapping(p.to_dict())
    for _ in range(5):
        q, pl = sample_pose(rng, p), sample_payload(rng)
        expect = ref.inverse_dynamics_pose(mech, q, np.zeros(6), np.zeros(6), payload=ref.payload_from_vector(pl))
        got = holding_torque(p, q, pl)
        assert np.abs(expect).max() > 0.01
        assert np.allclose(got, expect, rtol=1e-9, atol=1e-12)
    assert np.all(holding_torque(P, P.q_home, sample_payload(rng)) == 0)  # in orbit: nothing to hold


@pytest.mark.slow
def test_every_rest_of_the_sequence_is_an_equilibrium(sequence):
    """At each phase end: twist zero and (the twist rate being zero there) the torque is the
    holding torque, zero in orbit. The dynamics residual holds to Ipopt's tolerance, 1e-6 of
    its 100 N scale: 1e-4 N of leg force, 1.6e-7 N m through the screw; 1e-6 N m bounds it
    (before: 0.13-0.145 N m on every leg at the retracted pose)."""
    tau, vel = np.asarray(sequence["tau"]), np.asarray(sequence["velocity"])
    for k in _ends(sequence):
        assert np.allclose(vel[k], 0.0, atol=1e-12)
        assert np.abs(tau[k]).max() <= 1e-6
    assert np.abs(tau[0]).max() == 0.0  # the ring held nothing before latching (in orbit)


def test_the_end_held_under_its_last_torque_stays_put(sequence):
    """The plan's end flown by the independent plant under its last torque for 2 s: the
    residual twist rate there is at most Ipopt's tolerance on the 100 N-scaled residual,
    1e-4 N on 12 t, 1e-8 m/s^2, 2e-8 m in 2 s; 1 um and 1 urad bound that with room (before:
    38 mm)."""
    mech = ref.Mechanism.from_mapping(P.to_dict())
    payload = ref.payload_from_vector(models.payload_from_request(sequence["payload"]))
    plant = Plant(mech, payload)
    x_end = np.concatenate([sequence["pose"][-1], sequence["velocity"][-1]])
    tau_end = np.asarray(sequence["tau"][-1])
    x = plant.fly(x_end, lambda t: tau_end, 0.0, 2.0)
    assert np.abs(x[0:3] - x_end[0:3]).max() <= 1e-6
    assert np.abs(x[3:6] - x_end[3:6]).max() <= 1e-6


def test_the_default_sequence_has_no_torque_step(sequence):
    """The torque rate between samples (the torque is linear between them), at t = 0 from the
    torque held before latching (zero) and at the phase joins, within the tightened
    tau_dot_max; the verification reports the same peak against tau_dot_max itself."""
    t, tau = np.asarray(sequence["t"]), np.asarray(sequence["tau"])
    rate = np.abs(np.diff(tau, axis=0)) / np.diff(t)[:, None]
    tight = P.tau_dot_max * (1 - MARGINS["limit"] - MARGINS["torque_rate"])
    assert rate.max() <= tight * (1 + 1e-6)
    v = sequence["verification"]
    assert v["worst"]["torque_rate"]["value"] == pytest.approx(rate.max(), rel=5e-6)  # sent at 6 significant digits (service/API.md)
    assert v["worst"]["torque_rate"]["limit"] == P.tau_dot_max and v["limit_violations"]["torque_rate"] == 0.0
    assert "torque_rate" in sequence["constraints"] and sequence["limits"]["tau_dot_max"] == P.tau_dot_max


def test_plans_keep_their_back_offs(sequence):
    """Torque, speed, stroke and interface loads stay inside their loop back-offs (the
    interpolation margin of the verification allowed between nodes)."""
    m = MARGINS["limit"]
    tau, ad, L = (np.abs(np.asarray(sequence[k])) for k in ("tau", "alpha_dot", "leg_length"))
    assert tau.max() <= P.tau_max * (1 - MARGINS["torque"]) * (1 + 1e-9)
    assert ad.max() <= P.alpha_dot_max * (1 - MARGINS["speed"])
    span = P.L_max - P.L_min
    assert L.min() >= P.L_min + MARGINS["stroke"] and L.max() <= P.L_max - MARGINS["stroke"] + m * span
    il = np.abs(np.asarray(sequence["interface_load"]))
    lim = np.array([P.axial_max, P.lateral_max, P.bending_max, P.torsion_max])
    assert np.all(il.max(axis=0) <= lim * (1 - MARGINS["interface"] + m))


@pytest.mark.slow
def test_a_stand_plan_starts_and_ends_on_the_holding_torques():
    """On a ground stand: a capture starts from the torque holding the ring alone at the start
    pose (what the drives held before latching) and ends at rest on the torque holding ring and
    payload at the end pose; both from the reference Newton-Euler (1e-6 N m: Ipopt's tolerance
    on the residual, as in orbit, the start exact)."""
    p = P.replace(STAND)
    mech = ref.Mechanism.from_mapping(p.to_dict())
    request = contact_request(0.05, payload={"mass": 100.0}, model=STAND, id="stand")
    reply = plan_request(request)
    assert reply["status"] == "solved", reply.get("reason")
    pose, tau = np.asarray(reply["pose"]), np.asarray(reply["tau"])
    start = ref.inverse_dynamics_pose(mech, pose[0], np.zeros(6), np.zeros(6))
    payload = ref.payload_from_vector(models.payload_from_request(reply["payload"]))
    end = ref.inverse_dynamics_pose(mech, pose[-1], np.zeros(6), np.zeros(6), payload=payload)
    assert np.abs(start).min() > 0.01 and np.abs(end - start).max() > 0.01  # the payload's weight shows
    assert np.allclose(tau[0], start, rtol=1e-9, atol=1e-12)
    assert np.abs(tau[-1] - end).max() <= 1e-6
    assert reply["verification"]["passed"]


def test_an_align_from_rest_starts_on_its_holding_torque():
    req = parse({"kind": "align", "start": {"pose": [0.30, 0.02, 0.0, 0.0, 0.0, 0.0]}, "payload": VEHICLE,
                 "model": STAND})
    assert np.allclose(req.problem.start_torque, holding_torque(req.problem.params, req.problem.start_pose,
                                                                req.problem.payload))
    moving = parse({"kind": "align", "start": {"pose": [0.30, 0.02, 0.0, 0.0, 0.0, 0.0],
                                               "velocity": [0.0, 0.001, 0.0, 0.0, 0.0, 0.0]}})
    assert moving.problem.start_torque is None  # the torque held is not known: free


def _pose_with_leg1_at(L1: float, x: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """A pose at axial x [m] shifted laterally so that leg 1 is L1 long (bisection on the
    reference leg lengths), and a twist shortening leg 1 at 3 mm/s."""
    mech = ref.Mechanism.from_mapping(P.to_dict())
    d = P.base_points()[0] - P.ring_points()[0]
    d[0] = 0.0
    d /= np.linalg.norm(d)
    lo, hi = 0.0, 0.3
    for _ in range(80):
        s = 0.5 * (lo + hi)
        q = np.array([x, s * d[1], s * d[2], 0.0, 0.0, 0.0])
        lo, hi = (s, hi) if ref.leg_lengths(mech, q)[0] > L1 else (lo, s)
    u = ref.leg_vectors(mech, q)[0]
    w = np.concatenate([-0.003 * u / np.linalg.norm(u), np.zeros(3)])
    return q, w


def _capture_from(q, w):
    return {"kind": "capture", "id": "replan", "start": {"pose": q.tolist(), "velocity": w.tolist()},
            "payload": VEHICLE, "duration": 3.0}


@pytest.mark.slow
def test_a_start_inside_the_stroke_back_off_is_planned_and_recovers():
    """Leg 1 at 0.4006 m (inside the 3 mm stroke back-off, within L_min = 0.4 m) shortening at
    3 mm/s: planned and verified against the hard stop; the back-off is back once the recovery
    time has passed. Without the relaxation (recovery time 0) the same start is infeasible."""
    q, w = _pose_with_leg1_at(0.4006)
    mech = ref.Mechanism.from_mapping(P.to_dict())
    L0 = ref.leg_lengths(mech, q)
    assert L0[0] == pytest.approx(0.4006, abs=1e-9) and (ref.leg_matrix(mech, q) @ w)[0] == pytest.approx(-0.003)
    reply = plan_request(_capture_from(q, w))
    assert reply["status"] == "solved", reply.get("reason")
    assert reply["verification"]["passed"]
    t, L = np.asarray(reply["t"]), np.asarray(reply["leg_length"])
    assert L[:, 0].min() >= P.L_min and L[:, 0].min() < 0.4006  # it went on toward the stop, then back
    tight = P.L_min + MARGINS["limit"] * (P.L_max - P.L_min) + MARGINS["stroke"]
    late = t >= MARGINS["recovery_time"]
    assert L[late].min() >= tight - 1e-6  # Ipopt's feasibility tolerance on the row (in metres)
    s = default_settings().to_dict()
    s["margins"]["recovery_time"] = 0.0
    req = parse(_capture_from(q, w))
    strict = Planner(Settings(s)).solve(req.problem, req.transcription)
    assert strict.status == "infeasible"


def test_a_start_beyond_the_stop_is_refused_before_any_solve():
    q, w = _pose_with_leg1_at(0.3995)
    reply = plan_request(_capture_from(q, w))
    assert reply["status"] == "infeasible"
    assert "leg 1 0.3995 m against L_min = 0.4 m at the start state" in reply["reason"]
    assert reply["solver"]["status"] == "not_run" and reply["solver"]["iterations"] == 0


def test_a_start_torque_beyond_tau_max_is_refused_before_any_solve():
    req = parse(contact_request(0.05, payload={"mass": 100.0}, model=STAND))
    problem = dataclasses.replace(req.problem, start_torque=(P.tau_max * 1.01, 0, 0, 0, 0, 0))
    plan = Planner().solve(problem, req.transcription)
    assert plan.status == "infeasible" and "start torque of leg 1" in plan.reason and "tau_max = 4.0" in plan.reason
    assert plan.solver.iterations == 0 and plan.solver.status == "not_run"
