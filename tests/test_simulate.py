"""The compiled RK4 re-simulation (planner/simulate.py) against CVODES, and its error bound.

The reference is planner.verify.Simulator (CVODES, BDF with its own error control) run at
rtol 1e-12 / atol 1e-14: an independent integrator whose error on these motions is about
1e-10 (it moves by that much between rtol 1e-10 and 1e-12). The motions are open-loop
torque profiles from the IDSS contact state of a 12 t vehicle (no solver involved), so the
test does not depend on the planner.
"""
from __future__ import annotations

import shutil

import numpy as np
import pytest

import models
from helpers import DeferredCompiles
from planner.config import Settings, default_settings
from planner import verify as ver
from planner.contact import contact_request
from planner.request import parse
from planner.simulate import RKSimulator, SimulationConfig

CVODES_FLOOR = 1e-9  # m, rad, m/s, rad/s: 10x CVODES' own error at rtol 1e-12 on these motions
STAND = {"g": [-9.81, 0.0, 0.0]}


def _motion(mass: float = 12000.0, model: dict | None = None):
    """Params, start state, payload, uneven sample times (16, 1.5 s) and smooth torques (16, 6) [N m]."""
    extra = {"model": model} if model else {}
    r = parse(contact_request(0.1, (0.05, 0.05), (0.02, 0.02), (0.05, 0.03, 0.03), (0.003, 0.002, 0.002),
                              payload_mass=mass, kind="capture", **extra))
    t = np.cumsum(np.r_[0.0, np.linspace(0.05, 0.15, 15)])
    tau = 0.5 * np.sin(np.outer(t, np.arange(1, 7)) * 1.3)
    return r.problem.params, np.asarray(r.problem.x0), np.asarray(r.problem.payload), t, tau


@pytest.fixture()
def tight_cvodes():
    """CVODES at rtol 1e-12, atol 1e-14 (settings of its own, the defaults otherwise)."""
    d = default_settings().to_dict()
    d["verification"].update(integrator_reltol=1e-12, integrator_abstol=1e-14)
    tight = Settings(d, "tight CVODES")

    def run(p, t, tau, x0, pl, restart=None):
        return ver.Simulator(p, tight).simulate(t, tau, x0, pl, restart=restart)
    return run


def _rk(p, **kw) -> RKSimulator:
    return RKSimulator(p, SimulationConfig.from_settings(**{"jit": False, **kw}))


def test_agrees_with_cvodes_at_samples_and_check_points(tight_cvodes):
    p, x0, pl, t, tau = _motion()
    X_ref, sub_ref, subu_ref, subt_ref = tight_cvodes(p, t, tau, x0, pl)
    sim = _rk(p).run(t, tau, x0, pl)
    assert sim.resolved and sim.substeps == default_settings()["simulation"]["substeps"]
    # The difference is CVODES' error plus RK's, which the bound covers.
    assert np.all(np.abs(sim.x - X_ref) <= sim.error_bound + CVODES_FLOOR)
    assert np.all(np.abs(sim.sub_x - sub_ref) <= sim.sub_error_bound + CVODES_FLOOR)
    # The bound itself is below 1 % of the verification tolerances.
    vs = default_settings()["verification"]
    b = sim.max_error_bound()
    assert b["position"] <= 1e-2 * vs["pose_tolerance"] and b["angle"] <= 1e-2 * vs["angle_tolerance"]
    # Same check points and torques as the CVODES simulator.
    assert np.array_equal(sim.sub_t, subt_ref) and np.allclose(sim.sub_u, subu_ref, rtol=0, atol=1e-15)
    X, sub_x, sub_u, sub_t = _rk(p).simulate(t, tau, x0, pl)
    assert X.shape == X_ref.shape and sub_x.shape == sub_ref.shape and np.array_equal(X[0], x0)


def test_error_estimate_matches_the_true_error_and_grows_when_coarsened(tight_cvodes):
    """Coarse enough that RK's error (1e-8 .. 1e-10) stands well above CVODES' (1e-10 ..)."""
    p, x0, pl, t, tau = _motion()
    X_ref = tight_cvodes(p, t, tau, x0, pl)[0]
    est, true = {}, {}
    for c in (1, 2):
        sim = _rk(p, check_points=c, substeps=2, max_substeps=2).run(t, tau, x0, pl)
        est[c] = float(sim.error_estimate.max())
        true[c] = float(np.abs(sim.x - X_ref).max())
        # Richardson's estimate of RK4 is within a factor 2 of the error; the bound is above it.
        assert 0.5 <= est[c] / true[c] <= 2.0, (c, est[c], true[c])
        assert np.all(np.abs(sim.x - X_ref) <= sim.error_bound + CVODES_FLOOR)
    # Halving the step divides a fourth-order error by about 16.
    assert 8.0 <= est[1] / est[2] <= 32.0, est


@pytest.mark.slow
def test_segment_restart_agrees_with_cvodes_on_the_ground_stand(tight_cvodes):
    """Under gravity every segment restarts from the planned state (here: a reference path)."""
    p, x0, pl, t, tau = _motion(100.0, STAND)
    assert any(p.g)
    m = models.Model(p)
    hold = m.inverse_dynamics_pose(p.q_home, np.zeros(6), np.zeros(6), payload=pl)
    tau = np.asarray(hold)[None, :] + 0.05 * tau
    X_open = tight_cvodes(p, t, tau, x0, pl)[0]
    restart = X_open + 1e-4 * np.sin(np.arange(X_open.size)).reshape(X_open.shape)  # off the open-loop path
    X_ref, sub_ref, _, _ = tight_cvodes(p, t, tau, x0, pl, restart)
    sim = _rk(p).run(t, tau, x0, pl, restart)
    assert sim.resolved
    assert np.all(np.abs(sim.x[1:] - X_ref[1:]) <= sim.error_bound[1:] + CVODES_FLOOR)
    assert np.all(np.abs(sim.sub_x - sub_ref) <= sim.sub_error_bound + CVODES_FLOOR)
    assert np.abs(sim.x[1:] - X_open[1:]).max() > 1e-5  # the restarts were used


def test_steps_are_doubled_until_the_bound_meets_the_allowance():
    p, x0, pl, t, tau = _motion(500.0)
    loose = _rk(p, check_points=1, substeps=2, max_substeps=2).run(t, tau, x0, pl)
    scale = SimulationConfig.from_settings(check_points=1, jit=False).error_scale()
    assert not loose.resolved and np.any(loose.error_bound > scale)
    sim = _rk(p, check_points=1, substeps=2, max_substeps=64).run(t, tau, x0, pl)
    assert sim.resolved and sim.substeps > 2 and np.all(sim.error_bound <= scale)
    # An allowance no step count can meet is reported, not hidden.
    hard = _rk(p, check_points=1, substeps=2, max_substeps=8, error_fraction=1e-12).run(t, tau, x0, pl)
    assert not hard.resolved and hard.substeps == 8


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler")
@pytest.mark.slow
def test_compiled_equals_interpreted(tmp_path, monkeypatch):
    monkeypatch.setenv("DOCKPLAN_CACHE", str(tmp_path))
    p, x0, pl, t, tau = _motion()
    a = _rk(p, jit=False).run(t, tau, x0, pl)
    b = _rk(p, jit=True).run(t, tau, x0, pl)
    assert list(tmp_path.glob("*.so"))
    assert np.allclose(a.x, b.x, rtol=0, atol=1e-12) and np.allclose(a.error_bound, b.error_bound, rtol=0, atol=1e-12)


def test_bad_inputs_and_settings_are_named():
    p, x0, pl, t, tau = _motion()
    rk = _rk(p)
    t_bad = t.copy()
    t_bad[3] = t_bad[2]
    with pytest.raises(ValueError, match=r"sample times must increase \(t\[2\]"):
        rk.run(t_bad, tau, x0, pl)
    with pytest.raises(ValueError, match="tau"):
        rk.run(t, tau[:-1], x0, pl)
    with pytest.raises(ValueError, match="substeps must be even"):
        SimulationConfig.from_settings(substeps=3)
    with pytest.raises(TypeError, match="unknown simulation settings"):
        SimulationConfig.from_settings(steps=4)


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("flock") is None, reason="no gcc or flock")
@pytest.mark.slow
def test_background_mode_is_interpreted_until_the_compiled_code_lands(tmp_path, monkeypatch):
    """The background compilation is held (helpers.DeferredCompiles) and landed when the test
    says: interpreted for every run before, compiled for the first run after, same numbers."""
    monkeypatch.setenv("DOCKPLAN_CACHE", str(tmp_path))
    monkeypatch.delenv("DOCKPLAN_JIT", raising=False)
    compiles = DeferredCompiles(monkeypatch)
    p, x0, pl, t, tau = _motion()
    rk = RKSimulator(p, SimulationConfig.from_settings(jit="background"))
    n = rk.config.substeps
    a = rk.run(t, tau, x0, pl)
    assert len(compiles.commands) == 1  # one compilation started, in the background
    assert rk.segment(n).class_name() != "External"  # interpreted meanwhile
    rk.run(t, tau, x0, pl)
    assert rk.segment(n).class_name() != "External" and len(compiles.commands) == 1  # still, not restarted
    compiles.land()
    assert len(list(tmp_path.glob("*.so"))) == 1
    b = rk.run(t, tau, x0, pl)
    assert rk.segment(n).class_name() == "External"  # swapped in once it landed
    assert np.allclose(a.x, b.x, rtol=0, atol=1e-12) and np.allclose(a.error_bound, b.error_bound, rtol=0, atol=1e-12)
