"""The independent plant (tests/plant.py) that closed-loop tests fly plans on.

It shares no code with models/: its forward dynamics must equal the model's to round-off, and
with zero torque and no gravity it must conserve the kinetic energy of the reference."""
import casadi as ca
import numpy as np
import pytest

import plant as plant_mod
import reference as ref
from models import default
from models import dynamics as dyn

PAYLOAD = ref.Payload(12000.0, (3.0, 0.1, -0.05), ((24000.0, 0, 0), (0, 48000.0, 0), (0, 0, 48000.0)))


def test_plant_accel_equals_the_model_forward_dynamics(mech):
    p = default()
    P = plant_mod.Plant(mech, PAYLOAD)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = np.array([0.5, 0, 0, 0, 0, 0]) + rng.uniform(-1, 1, 6) * [0.05, 0.05, 0.05, 0.05, 0.05, 0.05]
        w = rng.normal(size=6) * [0.05, 0.05, 0.05, 0.01, 0.01, 0.01]
        tau = rng.uniform(-4, 4, 6)
        a = P.accel(np.concatenate([q, w]), tau)
        a_model = np.array(ca.evalf(dyn.forward_dynamics_pose(
            p, ca.DM(q), ca.DM(w), ca.DM(tau), ca.DM.zeros(6), ca.DM(PAYLOAD.vector())))).ravel()
        # Both solve the same 6x6 system of O(1) entries: agreement to ~1e-12 of the largest term.
        assert np.max(np.abs(a - a_model)) <= 1e-10 * max(1.0, np.max(np.abs(a)))


def test_plant_conserves_energy_with_zero_torque(mech):
    P = plant_mod.Plant(mech, PAYLOAD)
    x0 = np.array([0.5, 0.02, -0.01, 0.02, 0.01, -0.01, -0.1, 0.02, 0.01, 0.003, -0.002, 0.001])
    x1 = P.fly(x0, lambda t: np.zeros(6), 0.0, 0.5)
    T0 = ref.kinetic_energy(mech, x0[:6], x0[6:], PAYLOAD)
    T1 = ref.kinetic_energy(mech, x1[:6], x1[6:], PAYLOAD)
    assert x1[0] < x0[0] - 0.01  # it moved
    # DOP853 at rtol 1e-10: the energy drifts by about that relative amount, not more.
    assert abs(T1 - T0) <= 1e-8 * T0


def test_mismatch_parsing_and_the_true_vehicle():
    m = plant_mod.parse_mismatch("mass=1.1,inertia=1.15,com=0.05")
    assert m == {"mass": 1.1, "inertia": 1.15, "com": 0.05}
    true = plant_mod.mismatched(ref.Payload(12000.0, (3.0, 0, 0), ((1.0, 0, 0), (0, 2.0, 0), (0, 0, 3.0))), **m)
    assert true.mass == pytest.approx(13200.0)
    assert true.c == pytest.approx([3.05, 0.0, 0.0])
    assert np.diag(true.I) == pytest.approx([1.15, 2.3, 3.45])
    with pytest.raises(ValueError, match="unknown mismatch 'density'"):
        plant_mod.parse_mismatch("density=2")
