"""Feedback gains (planner.feedback, the reply's ``gain``) against independent computations.

* the linearization A, B of the model against central finite differences of the independent
  plant (tests/plant.py: tests/reference.py's Newton-Euler, no CasADi, no models/);
* the Riccati integration against the closed form of decoupled single integrators;
* the reply's last gain against scipy's CARE on the plant's finite-difference linearization;
* the closed loop at 100 Hz (zero-order hold of the correction): discrete spectral radius < 1
  at every sample of a plan;
* the request's ``feedback`` weights (scaling Q and R together leaves the gains unchanged) and
  their refusals.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import plant as plant_mod
import reference as ref
from planner import contact_request, feedback as fb
from planner.api import plan_request
from planner.config import default_settings
from planner.request import parse

DT = 0.01  # s: the flight computer's control period (100 Hz)
FIELDS = ["t", "tau", "pose", "velocity", "gain"]


@pytest.fixture(scope="module")
def capture():
    """A solved IDSS-corner capture of a 12 t vehicle with its gains, and its parsed request."""
    req = contact_request(0.10, (0.0707, 0.0707), (0.0283, 0.0283), (0.0698, 0.0494, 0.0494),
                          (0.0035, 0.0025, 0.0025), payload_mass=12000.0, reply={"fields": FIELDS})
    reply = plan_request(req)
    assert reply["status"] == "solved", reply
    return req, parse(req), reply


def _plant(problem) -> plant_mod.Plant:
    mech = ref.Mechanism.from_mapping(problem.params.to_dict())
    return plant_mod.Plant(mech, ref.payload_from_vector(problem.payload))


def _fd_linearization(P: plant_mod.Plant, x: np.ndarray, tau: np.ndarray):
    """A (12, 12), B (12, 6) of the independent plant by central differences."""
    return P.linearization(x, tau)


def test_the_linearization_matches_finite_differences_of_the_independent_plant(capture):
    _, req, reply = capture
    pr = req.problem
    P = _plant(pr)
    t = np.array(reply["t"])
    x = np.hstack([reply["pose"], reply["velocity"]])
    tau = np.array(reply["tau"])
    picks = [0, len(t) // 3, 2 * len(t) // 3, len(t) - 1]
    a = np.array([P.accel(x[k], tau[k]) for k in picks])
    A, B = fb.linearization(pr.params, np.asarray(pr.payload), x[picks], a, tau[picks])
    for i, k in enumerate(picks):
        Af, Bf = _fd_linearization(P, x[k], tau[k])
        # central differences with h = 1e-6 on O(1)-scaled rates: error ~ h^2 + rounding/h ~ 1e-9
        # relative to the largest entry
        assert np.abs(A[i] - Af).max() <= 1e-6 * max(1.0, np.abs(Af).max())
        assert np.abs(B[i] - Bf).max() <= 1e-6 * max(1e-3, np.abs(Bf).max())


def test_the_riccati_integration_matches_the_closed_form_of_single_integrators():
    """x_i' = u_i (i < 6), the other six states still: P_ii(t) = sqrt(q r) tanh(sqrt(q / r) (T - t))
    from P(T) = 0, so K_ii = sqrt(q / r) tanh(sqrt(q / r) (T - t))."""
    n = 41
    t = np.linspace(0.0, 2.0, n)
    A = np.zeros((n, 12, 12))
    B = np.zeros((n, 12, 6))
    B[:, 0:6, 0:6] = np.eye(6)
    q = np.array([1.0, 4.0, 9.0, 16.0, 25.0, 100.0])
    r = np.array([1.0, 1.0, 0.5, 2.0, 4.0, 1.0])
    Q = np.diag(np.concatenate([q, np.ones(6)]))
    step = default_settings()["feedback"]["substep"]
    K = fb.riccati(t, A, B, Q, np.diag(r), np.zeros((12, 12)), step)
    s = np.sqrt(q / r)
    expect = s[None, :] * np.tanh(s[None, :] * (t[-1] - t)[:, None])
    got = np.array([np.diag(K[k][:, 0:6]) for k in range(n)])
    # A, B constant: each substep is the exact solution, so only round-off remains
    assert np.abs(got - expect).max() <= 1e-9 * expect.max()
    off = K.copy()
    off[:, np.arange(6), np.arange(6)] = 0.0
    assert np.abs(off).max() <= 1e-9


GENTLE_R = [400.0] * 6  # 5 cm N m^-1 of torque correction: poles far below the 100 Hz bound


def test_the_last_gain_holds_the_end_as_scipy_care_on_the_plant(capture):
    """With weights whose poles stay far inside the bandwidth bound (nothing rescaled), the last
    gain is scipy's CARE on the independent plant's linearization at the end, with those weights."""
    req_dict, _, _ = capture
    req_dict = dict(req_dict, feedback={"R": GENTLE_R})
    reply = plan_request(req_dict)
    pr = parse(req_dict).problem
    P = _plant(pr)
    x = np.concatenate([reply["pose"][-1], reply["velocity"][-1]])
    A, B = _fd_linearization(P, x, np.array(reply["tau"][-1]))
    w = fb.Weights.from_settings(default_settings(), R=GENTLE_R)
    Q, R = np.diag(w.Q), np.diag(w.R)
    Pc = scipy.linalg.solve_continuous_are(A, B, Q, R)
    K_ref = np.linalg.solve(R, B.T @ Pc)
    f = default_settings()["feedback"]
    assert np.abs(np.linalg.eigvals(A - B @ K_ref)).max() < 0.5 * f["pole_per_cycle"] * f["control_rate"]
    K = np.array(reply["gain"][-1])
    # the CARE's sensitivity to the finite-difference error (1e-9 relative) stays far below 1e-4
    assert np.abs(K - K_ref).max() <= 1e-4 * np.abs(K_ref).max()


@pytest.mark.parametrize("mass", [5000.0, 25000.0])
@pytest.mark.slow
def test_the_bandwidth_stays_within_what_the_loop_rate_holds_for_any_vehicle(mass):
    """The default weights would give a light vehicle a faster loop than a heavy one (the poles go
    as 1 / mass); the gains' fastest closed-loop pole stays at most pole_per_cycle x control_rate
    along the plan (a few % over it between the samples the design checks), on the independent
    plant's linearization."""
    req = contact_request(0.08, (0.05, 0.02), payload_mass=mass, reply={"fields": FIELDS})
    reply = plan_request(req)
    assert reply["status"] == "solved", reply
    P = _plant(parse(req).problem)
    x = np.hstack([reply["pose"], reply["velocity"]])
    tau, K = np.array(reply["tau"]), np.array(reply["gain"])
    f = default_settings()["feedback"]
    bound = f["pole_per_cycle"] * f["control_rate"]
    poles = []
    for k in range(0, len(x), 8):
        A, B = _fd_linearization(P, x[k], tau[k])
        poles.append(np.abs(np.linalg.eigvals(A - B @ K[k])).max())
    assert max(poles) <= 1.1 * bound
    assert max(poles) >= 0.5 * bound or mass > 20000.0  # a light vehicle is held at the bound, not far below


def test_the_closed_loop_at_100_hz_is_stable_along_the_plan(capture):
    """Correction held over each 10 ms period: x+ = (Phi - Gamma K) x with Phi, Gamma of the
    exact zero-order-hold discretization; its spectral radius < 1 at every sample."""
    _, req, reply = capture
    pr = req.problem
    x = np.hstack([reply["pose"], reply["velocity"]])
    tau = np.array(reply["tau"])
    P = _plant(pr)
    a = np.array([P.accel(x[k], tau[k]) for k in range(len(x))])
    A, B = fb.linearization(pr.params, np.asarray(pr.payload), x, a, tau)
    K = np.array(reply["gain"])
    rho = []
    for k in range(len(x)):
        M = scipy.linalg.expm(np.block([[A[k], B[k]], [np.zeros((6, 18))]]) * DT)
        Phi, Gam = M[:12, :12], M[:12, 12:]
        rho.append(np.abs(np.linalg.eigvals(Phi - Gam @ K[k])).max())
        # and the continuous closed loop is stable too
        assert np.linalg.eigvals(A[k] - B[k] @ K[k]).real.max() < 0
    assert max(rho) < 1.0, max(rho)


@pytest.mark.slow
def test_gains_come_on_the_reply_samples_and_only_when_asked(capture):
    req, _, reply = capture
    assert np.shape(reply["gain"]) == (len(reply["t"]), 6, 12)
    plain = plan_request({**req, "reply": {"fields": ["t", "tau"]}})
    assert plain["status"] == "solved" and "gain" not in plain
    full = plan_request({k: v for k, v in req.items() if k != "reply"})
    assert "gain" not in full and "tau" in full
    sampled = plan_request({**req, "reply": {"fields": FIELDS, "samples": 241}})
    assert sampled["status"] == "solved" and np.shape(sampled["gain"]) == (241, 6, 12), sampled["verification"].get("note")
    # the resampled gains are the design on the resampled plan: its end is the same rest point
    assert np.abs(np.array(sampled["gain"][-1]) - np.array(reply["gain"][-1])).max() <= \
        1e-3 * np.abs(reply["gain"][-1]).max()


@pytest.mark.slow
def test_request_weights_replace_the_settings_and_scale_out(capture):
    req, _, reply = capture
    w = fb.Weights.from_settings(default_settings())
    c = 7.0
    scaled = plan_request({**req, "feedback": {"Q": [c * v for v in w.Q], "R": [c * v for v in w.R]}})
    # K = R^-1 B^T P and P scales with (Q, R): the same gains
    assert np.abs(np.array(scaled["gain"]) - np.array(reply["gain"])).max() <= 1e-6 * np.abs(reply["gain"]).max()
    soft = plan_request({**req, "feedback": {"R": [100 * v for v in w.R]}})
    assert np.abs(soft["gain"]).max() < 0.5 * np.abs(reply["gain"]).max()


@pytest.mark.parametrize("feedback, field", [
    ({"Q": [1.0] * 11}, "feedback.Q"),
    ({"Q": [1.0] * 11 + [-1.0]}, "feedback.Q[11]"),
    ({"R": [1.0] * 5 + [0.0]}, "feedback.R[5]"),
    ({"R": "big"}, "feedback.R"),
    ({"S": [1.0]}, "feedback.S"),
])
def test_malformed_feedback_is_refused_naming_the_field(feedback, field):
    reply = plan_request(contact_request(0.08, payload_mass=12000.0, feedback=feedback))
    assert reply["status"] == "error" and reply["error"]["code"] == "invalid_request", reply
    assert reply["error"]["field"] == field, reply["error"]
