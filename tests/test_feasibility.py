"""The feasibility suite: the IDSS contact envelope of models/MODEL.md, solved and verified.

Every in-envelope case must be solved by the planner and pass its own verification; each
solved plan is then re-checked independently of the solver: re-simulated by
planner.verify.check_reply from the reply alone, and its limits recomputed from the reply's
samples with the pure-numpy reference of tests/reference.py. Cases outside the envelope must
be answered infeasible, naming the limit.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import models
import reference as ref
from plant import Plant
from planner import check_reply, contact_request, plan_request
from planner.config import default_settings
from problems import envelope_cases, outside_cases

PARAMS = models.default()
MECH = ref.Mechanism.from_mapping(PARAMS.to_dict())
CASES = envelope_cases()


def test_the_suite_spans_the_envelope():
    """At least 30 in-envelope cases, with both closing speeds, both vehicle sizes, and lateral
    and angular motion both adding to and opposing the misalignment."""
    assert len(CASES) >= 30
    closing = {-c["start"]["velocity"][0] for c in CASES}
    masses = {c["payload"]["mass"] for c in CASES}
    assert {0.05, 0.10} <= closing and {5000.0, 25000.0} <= masses
    ids = " ".join(c["id"] for c in CASES)
    for word in ("latadd", "latopp", "angadd", "angopp", "interior"):
        assert word in ids


def _independent_limits(reply: dict, request: dict) -> dict[str, float]:
    """Peak of each limited quantity over the reply's samples, from the numpy reference."""
    pose, vel, tau = (np.asarray(reply[k]) for k in ("pose", "velocity", "tau"))
    payload = ref.payload_from_vector(models.payload_from_request(request.get("payload")))
    L = np.array([ref.leg_lengths(MECH, q) for q in pose])
    legs = np.array([ref.leg_vectors(MECH, q) for q in pose])  # (N, 6, 3)
    u = legs / np.linalg.norm(legs, axis=2, keepdims=True)
    x_ring = np.array([ref.rotation(q[3:6])[:, 0] for q in pose])
    base_angle = np.arccos(np.clip(u[:, :, 0], -1, 1))
    ring_angle = np.arccos(np.clip(np.einsum("nij,nj->ni", u, x_ring), -1, 1))
    ad = np.array([ref.leg_matrix(MECH, q) @ w / MECH.lam for q, w in zip(pose, vel)])
    # Twist rates from the reference Newton-Euler solved for them under the reply's torques at
    # the sampled states (the independent plant's dynamics; exact, where finite differences of
    # the twist smear the corners the torque-rate limit puts into the acceleration).
    plant = Plant(MECH, payload)
    wdot = np.array([plant.accel(np.concatenate([q, w]), u) for q, w, u in zip(pose, vel, tau)])
    loads = []
    for q, w, wd in zip(pose, vel, wdot):
        F, M = ref.interface_load(MECH, q, w, wd, payload)
        loads.append([abs(F[0]), math.hypot(F[1], F[2]), math.hypot(M[1], M[2]), abs(M[0])])
    loads = np.array(loads)
    return {"tau": np.abs(tau).max(), "alpha_dot": np.abs(ad).max(), "L_min": L.min(), "L_max": L.max(),
            "cone": max(base_angle.max(), ring_angle.max()), "axial": loads[:, 0].max(),
            "lateral": loads[:, 1].max(), "bending": loads[:, 2].max(), "torsion": loads[:, 3].max(),
            "_loads": loads}


@pytest.mark.slow
@pytest.mark.parametrize("request_", CASES, ids=[c["id"] for c in CASES])
def test_envelope_case_is_solved_and_verified(request_):
    reply = plan_request(request_)
    assert reply["status"] == "solved", (reply.get("reason"), reply.get("error"))
    v = reply["verification"]
    assert v["passed"] and v["max_limit_violation"] <= v["tolerances"]["limit"]
    assert v["max_pose_error"] <= 0.5e-3 and v["max_angle_error"] <= math.radians(0.05)
    # Brought to rest.
    assert np.allclose(reply["velocity"][-1], 0.0, atol=1e-9)
    # Re-simulated from the reply alone (no solver state).
    check = check_reply(reply, request_)
    assert check["passed"], check
    assert check["max_state_error"] == pytest.approx(v["max_state_error"], rel=1e-6, abs=1e-9)
    # Limits recomputed from the samples with the numpy reference. The NLP keeps a 0.2 %
    # margin and its back-offs; the loads keep the 2 % allowance they had with twist rates by
    # finite differences (now exact: the reference dynamics under the reply's torques).
    peaks = _independent_limits(reply, request_)
    p = PARAMS
    assert peaks["tau"] <= p.tau_max
    assert peaks["alpha_dot"] <= p.alpha_dot_max * (1 + 1e-9)
    assert p.L_min <= peaks["L_min"] and peaks["L_max"] <= p.L_max
    assert peaks["cone"] <= p.cone
    assert peaks["axial"] <= p.axial_max * 1.02
    assert peaks["lateral"] <= p.lateral_max * 1.02
    assert peaks["bending"] <= p.bending_max * 1.02
    assert peaks["torsion"] <= p.torsion_max * 1.02
    # The loop back-offs hold too: the torque (linear between its knots) exactly, the stroke
    # within the interpolation margin the NLP allows between its nodes.
    ms = default_settings()["margins"]
    assert peaks["tau"] <= p.tau_max * (1 - ms["limit"] - ms["torque"]) * (1 + 1e-6)
    span = ms["limit"] * (p.L_max - p.L_min)
    assert peaks["L_min"] >= p.L_min + ms["stroke"] and peaks["L_max"] <= p.L_max - ms["stroke"] + span
    # The reply's own interface loads agree with the reference's (same 2 % + 1 N allowance).
    mine = np.abs(np.asarray(reply["interface_load"]))
    scale = np.array([p.axial_max, p.lateral_max, p.bending_max, p.torsion_max])
    assert np.all(np.abs(mine - peaks["_loads"]) <= 0.02 * scale + 1.0)


@pytest.mark.parametrize("request_,limit", outside_cases(), ids=[c["id"] for c, _ in outside_cases()])
def test_outside_the_envelope_is_infeasible_naming_the_limit(request_, limit):
    reply = plan_request(request_)
    assert reply["status"] == "infeasible", reply.get("error")
    assert limit in reply["reason"]
    assert reply["error"] is None and "tau" not in reply


@pytest.mark.slow
def test_a_capture_state_moving_away_from_the_base_is_planned():
    """A state sensed in mid-capture may move away from the base (a rebound, v_x > 0): it is
    planned, brought to rest within every limit, and re-verified from the reply alone."""
    request_ = contact_request(-0.05, payload_mass=12000.0, id="rebound")
    assert request_["start"]["velocity"][0] == pytest.approx(0.05)
    reply = plan_request(request_)
    assert reply["status"] == "solved", (reply.get("reason"), reply.get("error"))
    assert np.allclose(reply["velocity"][-1], 0.0, atol=1e-9)
    assert max(np.asarray(reply["pose"])[:, 0]) > request_["start"]["pose"][0]  # it moved outwards first
    check = check_reply(reply, request_)
    assert check["passed"], check
    peaks = _independent_limits(reply, request_)
    assert PARAMS.L_min <= peaks["L_min"] and peaks["L_max"] <= PARAMS.L_max
    assert peaks["axial"] <= PARAMS.axial_max * 1.02
