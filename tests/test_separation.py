"""The push-off at separation (kind "separate"), against independent computations.

The plan is flown by the independent plant of tests/plant.py (the reference Newton-Euler,
scipy's DOP853): the vehicle on the ring up to the release, the ring alone after it; the
vehicle's momentum at release against the integral of the interface force (the reference's
interface load, in B, trapezoid over the push); the push never pulls; the separation speed
within the energy the stroke allows; a speed beyond it refused before any solve.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import models
import reference as ref
from plant import Plant
from planner import InvalidRequest, Planner, check_reply, parse, plan_request
from planner import verify as ver
from planner.config import default_settings
from planner.feedback import Weights
from planner.problem import x_max_coaxial
from planner.reports.summary import summarize_reply

P = models.default()
MECH = ref.Mechanism.from_mapping(P.to_dict())
EXAMPLE = json.loads((Path(__file__).parents[1] / "planner" / "examples" / "separate.json").read_text())


@pytest.fixture(scope="module")
def separation():
    req = parse(EXAMPLE)
    plan = Planner().solve(req.problem, req.transcription)
    assert plan.status == "solved", plan.reason
    return req, plan


def _release_index(plan) -> int:
    return int(np.flatnonzero(plan.phase == 0)[-1])


def _fly(plant: Plant, x0, t, tau):
    """The plant from x0 over the samples t under the torque linear between them, segment by
    segment (each segment's torque smooth): the states at the samples (N, 12)."""
    out = [np.asarray(x0, float)]
    for k in range(len(t) - 1):
        t0, t1, u0, u1 = t[k], t[k + 1], tau[k], tau[k + 1]
        out.append(plant.fly(out[-1], lambda s: u0 + (s - t0) / (t1 - t0) * (u1 - u0), t0, t1))
    return np.array(out)


@pytest.mark.slow
def test_the_example_is_a_push_then_a_stop(separation):
    req, plan = separation
    assert req.problem.kind == "separate" and [ph.kind for ph in req.problem.phases] == ["push", "stop"]
    assert [ph.payload for ph in req.problem.phases] == [True, False] and req.problem.phases[0].push_only
    assert plan.verification.passed and plan.verification.limit_violations["push"] == 0.0
    k = _release_index(plan)
    v = plan.x[k, 6:12]
    assert v[0] == pytest.approx(0.1, abs=1e-9)  # the separation speed along the docking axis
    assert np.all(np.abs(v[3:6]) <= 0.001 + 1e-9)  # rates within rate_max
    assert np.allclose(plan.x[-1, 6:12], 0.0, atol=1e-12) and np.abs(plan.a[-1]).max() <= 1e-9  # the ring at rest
    assert P.L_min <= ver.limit_report(P, plan.x, plan.tau, np.zeros(10))["worst"]["stroke_min"]["value"]


@pytest.mark.slow
def test_re_simulated_across_the_release_by_the_independent_plant(separation):
    """Vehicle on the ring to the release, the ring alone from the plant's own release state
    to the end: both within the verification's 0.5 mm and 0.05 deg of the plan, and the ring
    at rest at the end (the vehicle gone: with it still on, the same torques do not stop it)."""
    req, plan = separation
    k = _release_index(plan)
    payload = ref.payload_from_vector(req.problem.payload)
    push = _fly(Plant(MECH, payload), plan.x[0], plan.t[:k + 1], plan.tau[:k + 1])
    stop = _fly(Plant(MECH), push[-1], plan.t[k:], plan.tau[k:])
    flown = np.vstack([push, stop[1:]])
    assert np.abs(flown[:, 0:3] - plan.x[:, 0:3]).max() <= 0.5e-3
    assert np.abs(flown[:, 3:6] - plan.x[:, 3:6]).max() <= math.radians(0.05)
    assert np.abs(flown[-1, 6:9]).max() <= 1e-4  # at rest: 0.1 mm/s of 0.1 m/s
    still_on = _fly(Plant(MECH, payload), push[-1], plan.t[k:], plan.tau[k:])
    assert abs(still_on[-1, 6]) > 0.05  # pushed by nothing, the vehicle would carry the ring on


def test_momentum_at_release_is_the_integral_of_the_push(separation):
    """m_p times the vehicle's centre-of-mass velocity at release (it starts at rest) against
    the trapezoid over the push samples of the interface force in B (the reference's load on
    the vehicle under the plant's twist rates). The force is smooth over ~0.05 s spacings:
    the trapezoid error, T h^2 / 12 max|F''|, stays below 0.5 % (measured far below)."""
    req, plan = separation
    k = _release_index(plan)
    payload = ref.payload_from_vector(req.problem.payload)
    plant = Plant(MECH, payload)
    forces = []
    for x, u in zip(plan.x[:k + 1], plan.tau[:k + 1]):
        F_R, _ = ref.interface_load(MECH, x[0:6], x[6:12], plant.accel(x, u), payload)
        forces.append(ref.rotation(x[3:6]) @ F_R)
    forces = np.array(forces)
    impulse = np.trapezoid(forces, plan.t[:k + 1], axis=0)
    x = plan.x[k]
    v_com = x[6:9] + np.cross(x[9:12], ref.rotation(x[3:6]) @ np.asarray(payload.c))
    momentum = payload.mass * v_com
    assert momentum[0] == pytest.approx(payload.mass * 0.1, rel=1e-6)
    assert np.abs(impulse - momentum).max() <= 5e-3 * abs(momentum[0])
    # The push never pulls: axial load on the vehicle >= 0 (to the verification's 1e-3 of axial_max).
    assert forces[:, 0].min() >= -1e-3 * P.axial_max


def test_the_separation_speed_is_within_the_energy_bound(separation):
    """The vehicle's kinetic energy at release is the work of the push: at most axial_max over
    the axial travel of the push (and far from it here)."""
    req, plan = separation
    k = _release_index(plan)
    m = req.problem.payload[0]
    work_bound = P.axial_max * (plan.x[k, 0] - plan.x[0, 0])
    assert 0.5 * m * plan.x[k, 6] ** 2 <= work_bound


def test_a_speed_beyond_the_stroke_is_refused_naming_the_reachable_speed():
    """1 m/s for 12 t from the retracted pose: 6 kJ, more than axial_max over the stroke left;
    the reason gives the bound sqrt(2 axial_max (room + slack) / m), no solve runs."""
    reply = plan_request(dict(EXAMPLE, separation={"speed": 1.0}))
    assert reply["status"] == "infeasible" and reply["solver"]["status"] == "not_run"
    room = x_max_coaxial(P) - 0.2 + default_settings()["precheck"]["axial_room_slack"]
    v_max = math.sqrt(2 * P.axial_max * room / 12000.0)
    assert "interface axial load" in reply["reason"] and f"below {v_max:.4f} m/s" in reply["reason"]


@pytest.mark.slow
def test_check_reply_knows_the_release():
    """A separation reply re-checks alone (its phases say where the payload goes); checked as
    if the vehicle stayed on, the same reply fails."""
    reply = plan_request(EXAMPLE)
    assert reply["status"] == "solved" and [p["kind"] for p in reply["phases"]] == ["push", "stop"]
    check = check_reply(reply)
    assert check["passed"] and check["limit_violations"]["push"] == 0.0
    kept = dict(reply, phases=[dict(p, kind="retract") for p in reply["phases"]])
    assert not check_reply(kept)["passed"]


def test_summary_prints_the_release(separation):
    req, plan = separation
    rel = ver.release(req.problem, plan.t, plan.x, plan.phase)
    assert rel["t"] == pytest.approx(float(plan.horizons[0])) and rel["velocity"][0] == pytest.approx(0.1)
    lines = summarize_reply({"status": "solved", "kind": "separate", "horizon": float(plan.t[-1]), "release": rel})
    assert any(line.startswith("release       t ") and "v (0.1000" in line for line in lines)


@pytest.mark.slow
def test_a_sequence_can_end_with_a_separation():
    req = parse({"kind": "sequence", "phases": ["retract", "separate"], "start": {"pose": [0.3, 0, 0, 0, 0, 0]},
                 "payload": EXAMPLE["payload"], "separation": {"speed": 0.05}})
    assert [ph.kind for ph in req.problem.phases] == ["retract", "push", "stop"]
    assert [ph.payload for ph in req.problem.phases] == [True, True, False]
    plan = Planner().solve(req.problem, req.transcription)
    assert plan.status == "solved", plan.reason
    assert np.allclose(plan.x[int(np.flatnonzero(plan.phase == 0)[-1]), 0:6], P.q_retracted, atol=1e-9)


@pytest.mark.parametrize("request_,field", [
    ({"kind": "separate", "start": {"pose": [0.2, 0, 0, 0, 0, 0]}, "payload": {"mass": 1000}}, "separation"),
    ({"kind": "separate", "start": {"pose": [0.2, 0, 0, 0, 0, 0]}, "separation": {"speed": 0.1}}, "payload"),
    ({"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "separation": {"speed": 0.1}}, "separation"),
    ({"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "phases": ["capture"]}, "phases"),
    ({"kind": "sequence", "start": {"pose": [0.2, 0, 0, 0, 0, 0]}, "phases": ["separate", "retract"],
      "separation": {"speed": 0.1}, "payload": {"mass": 1000}}, "phases"),
    ({"kind": "separate", "start": {"pose": [0.2, 0, 0, 0, 0, 0]}, "separation": {"speed": 0},
      "payload": {"mass": 1000}}, "separation.speed"),
])
def test_separation_requests_are_refused_naming_the_field(request_, field):
    with pytest.raises(InvalidRequest) as exc:
        parse(request_)
    assert exc.value.field == field


@pytest.mark.slow
def test_the_push_never_pulls_even_with_the_interface_limits_off():
    """Open latches are physics, not a limit to switch off: with constraints.interface false
    the push still keeps the axial load >= 0 and the verification still checks it."""
    req = parse(dict(EXAMPLE, constraints={"interface": False}))
    plan = Planner().solve(req.problem, req.transcription)
    assert plan.status == "solved", plan.reason
    assert "axial" not in plan.verification.limit_violations
    assert plan.verification.limit_violations["push"] == 0.0
    assert plan.verification.worst["push"]["value"] >= -1e-3 * P.axial_max


@pytest.mark.slow
def test_the_reply_carries_the_release_and_the_ring_alone_after_it():
    """The reply as sent: ``release`` is the vehicle's motion at the last push sample, the
    interface carries nothing once the vehicle has left (the stop phase), the reply follows the
    published schema, and the gains after the release are designed for the ring alone (the
    stationary LQR of the empty ring at rest, by scipy, on the independent plant's linearization)."""
    import jsonschema
    import scipy.linalg
    import scipy.optimize

    reply = plan_request(dict(EXAMPLE, reply={"fields": ["t", "pose", "velocity", "tau", "phase",
                                                         "interface_load", "gain"]}))
    assert reply["status"] == "solved", reply
    schema = json.loads((Path(__file__).parents[1] / "planner" / "reply.schema.json").read_text())
    jsonschema.Draft202012Validator(schema).validate(reply)
    phase = np.asarray(reply["phase"])
    k = int(np.flatnonzero(phase == 0)[-1])
    assert reply["release"]["t"] == pytest.approx(reply["t"][k])
    assert reply["release"]["velocity"] == pytest.approx(reply["velocity"][k], abs=1e-12)
    loads = np.asarray(reply["interface_load"])
    assert np.all(loads[phase == 1] == 0.0) and np.abs(loads[phase == 0]).max() > 100.0
    # The last gain: the ring alone held at rest at the end pose.
    plant = Plant(MECH)  # no payload
    x_end = np.concatenate([reply["pose"][-1], np.zeros(6)])
    tau_end = np.asarray(reply["tau"][-1])
    A, B = plant.linearization(x_end, tau_end)  # central differences of the independent plant
    w = Weights.from_settings(default_settings(), None, None)
    Q, R = np.diag(w.Q), np.diag(w.R)
    f = default_settings()["feedback"]
    bound = f["pole_per_cycle"] * f["control_rate"]

    def design(c):  # the stationary LQR with the torque weight raised by c (the bandwidth rule)
        return np.linalg.solve(c * R, B.T @ scipy.linalg.solve_continuous_are(A, B, Q, c * R))

    K_got = np.asarray(reply["gain"][-1])
    # The ring alone is light: the default weights would make its loop far faster than the
    # 100 Hz bound, so R was raised; find by how much, and require the same design.
    fit = scipy.optimize.minimize_scalar(lambda lc: np.abs(design(np.exp(lc)) - K_got).max(),
                                         bounds=(0.0, 30.0), method="bounded", options={"xatol": 1e-10})
    K = design(np.exp(fit.x))
    assert np.exp(fit.x) > 1.0  # it was rescaled
    # Central differences of O(1) rates with eps 1e-6: ~1e-9 relative; the CARE amplifies it mildly.
    assert K_got == pytest.approx(K, rel=1e-4, abs=1e-4 * np.abs(K).max())
    assert np.abs(np.linalg.eigvals(A - B @ K_got)).max() <= 1.01 * bound
