"""The flight mockup on two free bodies (planner/flight/mockup.py with a request's ``base``).

The plant is independent of the planner: tests/plant_two_body.py integrates the three bodies of
tests/reference_two_body.py in the inertial frame (numpy, rotation matrices), carrying a vehicle
and a base that are not the declared ones (the vehicle 10 % heavier, 15 % more inertia, centre
of mass 5 cm further out; the base 10 % heavier with 15 % more inertia), sensed with the noise of
tests/test_closed_loop.py, replanned at 4 Hz by this process's planner, the gains at 100 Hz. The
case: a Gateway-class 40 t vehicle captured at the IDSS corner by an Orion-class 26 t one (the
reference base of planner/analyses/studies.toml [base]), on 20 intervals as test_closed_loop.py.
The targets are checked from the recorded true states by the reference's kinematics; the same
plant flown open loop must miss them, so the check can fail.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import models
import reference as ref
import reference_two_body as rt
from plant_two_body import TwoBodyPlant
from planner import contact_request, plan_request
from planner.analyses.envelope import base_of_mass
from planner.config import default_settings
from planner.flight import mockup as flight
from planner.flight import plant as model_plant

MISMATCH = model_plant.Mismatch(mass=1.1, inertia=1.15, com=0.05, base_mass=1.1, base_inertia=1.15)
NOISE = flight.Noise(position=0.2e-3, angle=math.radians(0.01), speed=0.2e-3, rate=math.radians(0.005))
SEED = 20261216


def capture_request() -> dict:
    c = default_settings()["default_case"]
    req = contact_request(c["closing_speed"], c["lateral_offset"], c["lateral_speed"], c["misalignment"], c["rates"],
                          payload_mass=40000.0, grid={"intervals": 20})
    return dict(req, id="fly-free", base=base_of_mass(26000.0))


def true_plant(request: dict) -> TwoBodyPlant:
    """The reference plant with the true vehicle and base (the mismatch applied by hand here)."""
    pl, b = request["payload"], request["base"]
    declared = ref.Payload(pl["mass"], tuple(pl["com"]), tuple(map(tuple, np.diag(pl["inertia"]))))
    c = declared.c
    vehicle = ref.Payload(declared.mass * MISMATCH.mass, tuple(c + MISMATCH.com * c / np.linalg.norm(c)),
                          tuple(map(tuple, declared.I * MISMATCH.inertia)))
    base = rt.FreeBody(b["mass"] * MISMATCH.base_mass, tuple(b["com"]),
                       tuple(map(tuple, np.diag(b["inertia"]) * MISMATCH.base_inertia)))
    return TwoBodyPlant(ref.Mechanism.from_mapping(models.default().to_dict()), base, vehicle)


def test_the_model_plant_floats_as_the_reference():
    """cli.py fly's plant (the two-body CasADi model with the true bodies) against the reference
    plant, one 10 ms cycle from a state with B drifting, turning and turned: to round-off (the
    cycle moves the state by 1e-3; RK4's error over 10 ms is far below 1e-12 at these rates)."""
    req = capture_request()
    P = true_plant(req)
    M = model_plant.mismatched_plant(req, MISMATCH)
    assert np.allclose(M.base, np.concatenate([[P.base.mass], P.base.c, np.diag(P.base.I), np.zeros(3)]), rtol=1e-12)
    x = np.concatenate([req["start"]["pose"], req["start"]["velocity"], [0.01, 0.0, 0.002, 0.001, -0.002, 0.003],
                        [0.1, 0.2, -0.1, 0.05, -0.03, 0.02]])
    tau = np.array([0.5, -0.3, 0.2, 0.1, -0.4, 0.3])
    moved = P.step(x, tau, 0.01)
    assert np.abs(moved - x).max() > 1e-4
    assert np.abs(M.step(x, tau, 0.01) - moved).max() <= 1e-12
    assert np.abs(M.interface_wrench(x, tau) - P.interface_wrench(x, tau)).max() <= 1e-9 * np.abs(
        P.interface_wrench(x, tau)).max()


def test_the_sensor_and_the_replan_request_carry_b():
    """B's twist is sensed with the speed and rate noise, its pose with the position and angle
    noise; a replan sends the sensed twist as base.velocity, the declared mass properties kept."""
    sensor = flight.Sensor(NOISE, seed=5)
    draws = np.array([sensor(np.zeros(flight.BASE_STATE)) for _ in range(4000)])
    s = NOISE.sigma
    # sample standard deviations within 5 % of sigma (4000 draws: relative error ~1/sqrt(8000))
    np.testing.assert_allclose(draws.std(axis=0), np.concatenate([s, s[6:12], s[0:6]]), rtol=0.05)
    req = capture_request()
    y = np.arange(24.0) * 1e-3
    r = flight.replan_request(req, y, 2.0, "p0", 0.5, 0.1, ["t", "gain"], 1)
    assert r["base"]["velocity"] == pytest.approx(list(y[12:18]))
    assert {k: v for k, v in r["base"].items() if k != "velocity"} == req["base"]
    assert r["start"]["velocity"] == pytest.approx(list(y[6:12]))
    assert np.array_equal(flight._state0(req)[12:], np.zeros(12))


class Spinning:
    """A stand-in two-body plant: the relative state at rest, B turning about z at a constant
    OMEGA [rad/s] (its angle phi = OMEGA t), integrated exactly."""

    OMEGA = 0.02

    def step(self, x, tau, h):
        y = np.asarray(x, float).copy()
        y[17], y[23] = self.OMEGA, y[23] + self.OMEGA * h
        return y

    def leg_lengths(self, x):
        return np.full(6, 0.6)

    def interface_wrench(self, x, tau):
        return np.zeros(6)


def test_the_active_vehicles_limits_judge_a_flight():
    """B's peak rate and attitude change come from the flown states and fail the flight only past
    the request's base.rate_max (angle_max) by more than flight.toml targets.base."""
    T = 2.0
    n = 11
    reply = {"status": "solved", "t": list(np.linspace(0.0, T, n)), "tau": [[0.0] * 6] * n,
             "pose": [[0.5, 0, 0, 0, 0, 0]] * n, "velocity": [[0.0] * 6] * n, "gain": np.zeros((n, 6, 12)).tolist(),
             "limits": {"tau_max": 4.0, "L_min": 0.4, "L_max": 0.86}}
    s = flight.flight_settings().replace(replan_rate=0.0)
    for rate_max, angle_max, failed in ((0.01, 1.0, ["base rate"]), (1.0, 0.01, ["base attitude change"]),
                                        (0.02, 0.04, [])):
        req = {"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]},
               "base": {**base_of_mass(26000.0), "rate_max": rate_max, "angle_max": angle_max}}
        f = flight.fly(req, lambda r: reply, Spinning(), flight.Sensor(flight.Noise()), settings=s)
        m = f.margins
        assert m.base_peak_rate == pytest.approx(Spinning.OMEGA) and m.base_peak_angle == pytest.approx(Spinning.OMEGA * T)
        assert [x.split(" above")[0].rsplit(" ", 2)[0] for x in m.failures] == failed, m.failures
        assert "base: peak rate 0.02 rad/s" in flight.format_flight(f, s)


@pytest.fixture(scope="module")
def flights():
    req = capture_request()
    P = true_plant(req)
    sent = []

    def plan(request):
        sent.append(request)
        return plan_request(request)

    closed = flight.fly(req, plan, P, flight.Sensor(NOISE, seed=SEED))
    open_ = flight.fly(req, plan, P, flight.Sensor(NOISE, seed=SEED), closed_loop=False)
    return {"closed": closed, "open": open_, "sent": sent, "plant": P}


def flown(f, P, limits):
    """The targets' figures from the recorded true states by the reference kinematics: end speed
    [m/s], end rate [rad/s], peak torque [N m], closest stop [m], B's peak rate [rad/s]."""
    legs = np.array([ref.leg_lengths(P.mech, x[:6]) for x in f.x])
    room = np.minimum(legs - limits["L_min"], limits["L_max"] - legs)
    return (np.linalg.norm(f.x[-1, 6:9]), np.linalg.norm(f.x[-1, 9:12]), np.max(np.abs(f.tau)), float(room.min()),
            float(np.max([np.linalg.norm(P.absolute(x).Om) for x in f.x])))


@pytest.mark.slow
def test_the_closed_loop_on_a_floating_base_stops_the_vehicle(flights, capsys):
    """Below 2 mm/s at the end, torque within tau_max + 5 %, no leg past a stop; every replan
    warm-started and flown; the stack's momentum kept by the plant to round-off (the drives'
    forces are internal: 1e-12 of the momentum it holds, the reference's own integration)."""
    f, P = flights["closed"], flights["plant"]
    limits = f.plans[0]["limits"]
    speed, rate, peak, room, base_rate = flown(f, P, limits)
    err = np.abs(f.x[:-1, :6] - f.reference[:, :6])
    with capsys.disabled():
        print(f"\nfloating closed loop: end {speed * 1e3:.3f} mm/s, {math.degrees(rate):.4f} deg/s, peak torque "
              f"{peak:.3f} N m, closest stop {room * 1e3:.2f} mm, from the plan in charge at most "
              f"{err[:, :3].max() * 1e3:.2f} mm and {math.degrees(err[:, 3:].max()):.4f} deg, B's peak rate "
              f"{base_rate:.5f} rad/s; {len(f.replans)} replans")
    assert speed < 2e-3
    assert peak <= 1.05 * limits["tau_max"] and room >= -0.5e-3
    assert all(r.used and r.warm_start for r in f.replans) and len(f.replans) >= 15
    m = f.margins
    assert m.end_speed == pytest.approx(speed) and m.end_rate == pytest.approx(rate)
    assert m.base_peak_rate == pytest.approx(base_rate, rel=1e-9)
    H = np.array([P.momentum(x) for x in f.x])
    assert np.abs(H - H[0]).max() <= 1e-12 * np.abs(H[0]).max() * len(f.x)


@pytest.mark.slow
def test_each_replan_sends_bs_sensed_twist(flights):
    """The replans' base.velocity is B's twist as sensed then (within 6 sigma of the true one)."""
    f, sent = flights["closed"], flights["sent"]
    s = flight.flight_settings()
    replans = [r for r in sent if r.get("id", "").startswith("fly-free-r")][:len(f.replans)]
    sigma = NOISE.sigma[6:12]
    for r, rp in zip(replans, f.replans):
        k = int(round(rp.t * s.control_rate))
        assert np.all(np.abs(np.asarray(r["base"]["velocity"]) - f.x[k, 12:18]) <= 6 * sigma + 1e-15)
        assert r["base"]["mass"] == capture_request()["base"]["mass"]  # declared, not true


@pytest.mark.slow
def test_the_same_plant_flown_open_loop_misses(flights, capsys):
    f, P = flights["open"], flights["plant"]
    speed, rate, peak, room, _ = flown(f, P, f.plans[0]["limits"])
    with capsys.disabled():
        print(f"\nfloating open loop: end {speed * 1e3:.3f} mm/s, {math.degrees(rate):.4f} deg/s, closest stop "
              f"{room * 1e3:.2f} mm")
    assert not f.replans and speed > 2e-3 and not f.margins.met
