"""The flight-software mockup flies a capture in closed loop (planner/flight/mockup.py, cli.py fly).

The flights run on the independent plant of tests/plant.py (numpy, tests/reference.py's
Newton-Euler dynamics, not the CasADi model) carrying a vehicle that is not the declared one
(10 % heavier, 15 % more inertia, centre of mass 5 cm further out), sensed with seeded noise
(0.2 mm, 0.01 deg, 0.2 mm/s, 0.005 deg/s), replanned at 4 Hz through a real planner service on
loopback Zenoh (one worker, the real planner), the gains applied at 100 Hz. The targets (end
speed, end rate, torque, stops) are checked here from the recorded true states, against the
reference kinematics; the same plant flown open loop must miss them, so the check can fail.

The loop's logic (replan instants, requests, hand-over at ``hold``, a refused replan) is
checked on a stand-in plant and plan function, which are exact and quick.
"""
from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

import cli
import models
from helpers import WAIT
import plant as plant_mod
import reference as ref
from planner import default_request
from planner.flight import mockup as flight
from planner.flight import plant as model_plant
from service.batch import zenoh_plan_function

GRID = {"intervals": 20}   # a smaller grid than the default 40 keeps the 17 replans quick
NOISE = flight.Noise(position=0.2e-3, angle=math.radians(0.01), speed=0.2e-3, rate=math.radians(0.005))
MISMATCH = {"mass": 1.1, "inertia": 1.15, "com": 0.05}
SEED = 20261216


def capture_request() -> dict:
    req = default_request()
    req.update(kind="capture", id="fly-test", grid=dict(GRID))
    return req


def true_plant(request: dict) -> plant_mod.Plant:
    pl = request["payload"]
    declared = ref.Payload(pl["mass"], tuple(pl["com"]), tuple(map(tuple, np.diag(pl["inertia"]))))
    mech = ref.Mechanism.from_mapping(models.default().to_dict())
    return plant_mod.Plant(mech, plant_mod.mismatched(declared, **MISMATCH))


# --------------------------------------------------------------------------------------------
# The plant's fixed-step integration, once against DOP853
# --------------------------------------------------------------------------------------------
def test_rk4_cycles_match_dop853():
    P = true_plant(capture_request())
    req = capture_request()
    x0 = np.concatenate([req["start"]["pose"], req["start"]["velocity"]])
    taus = np.random.default_rng(1).uniform(-1.0, 1.0, (10, 6))  # 10 cycles of 10 ms
    x_rk4, x_ref = x0.copy(), x0.copy()
    for k, tau in enumerate(taus):
        x_rk4 = P.step(x_rk4, tau, 0.01)
        # DOP853 at rtol 1e-10 over each cycle (the torque is smooth within it)
        x_ref = P.fly(x_ref, lambda t, tau=tau: tau, 0.01 * k, 0.01 * (k + 1))
    # RK4 with 10 ms steps on time constants of seconds errs by ~(h/T)^4 per unit state:
    # far below 1e-8 m (or rad, m/s, rad/s) after 10 cycles.
    assert np.max(np.abs(x_rk4 - x_ref)) <= 1e-8
    assert np.max(np.abs(x_rk4 - x0)) > 1e-3  # it moved


def test_model_plant_matches_the_independent_plant():
    """The CLI's plant (CasADi model, true payload) against tests/plant.py with the same vehicle."""
    req = capture_request()
    P = true_plant(req)
    true_vec = model_plant.true_payload(req["payload"], model_plant.Mismatch(**MISMATCH))
    np.testing.assert_allclose(true_vec, P.payload.vector(), rtol=1e-12)
    M = model_plant.ModelPlant(models.default(), true_vec, substeps=1)
    x = np.concatenate([req["start"]["pose"], req["start"]["velocity"]])
    tau = np.array([0.5, -0.3, 0.2, 0.1, -0.4, 0.3])
    np.testing.assert_allclose(M.step(x, tau, 0.01), P.step(x, tau, 0.01), rtol=0, atol=1e-12)
    np.testing.assert_allclose(M.leg_lengths(x), P.leg_lengths(x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(M.interface_wrench(x, tau), P.interface_wrench(x, tau), rtol=1e-9, atol=1e-7)


# --------------------------------------------------------------------------------------------
# The loop's logic on a stand-in plant and plan function
# --------------------------------------------------------------------------------------------
class Drift:
    """A stand-in plant: q_dot = w, w_dot = tau (a unit double integrator per coordinate),
    integrated exactly over a constant-torque cycle."""

    def step(self, x, tau, h):
        a = np.asarray(tau, float)
        return np.concatenate([x[:6] + h * x[6:] + 0.5 * h * h * a, x[6:] + h * a])

    def leg_lengths(self, x):
        return 0.6 + x[:6]

    def interface_wrench(self, x, tau):
        return np.array([1.0, 3.0, 4.0, 0.0, 6.0, 8.0])


def reply_for(request, *, horizon=None, tau=0.0, gain=0.0, plan_id=None):
    """A solved reply: N = 11 samples over the request's duration, constant tau, zero states."""
    T = float(horizon if horizon is not None else request.get("duration", 2.0))
    n = 11
    rep = {"status": "solved", "reason": None, "error": None, "t": list(np.linspace(0.0, T, n)),
           "tau": [[tau] * 6] * n, "pose": [list(request["start"]["pose"])] * n,
           "velocity": [[0.0] * 6] * n, "gain": (gain * np.ones((n, 6, 12))).tolist(),
           "limits": {"tau_max": 4.0, "L_min": 0.4, "L_max": 0.86, "axial_max": 3000.0,
                      "lateral_max": 1500.0, "bending_max": 2800.0, "torsion_max": 1000.0},
           "solver": {"status": "Solve_Succeeded"}}
    if plan_id is not None:
        rep["plan_id"] = plan_id
    return rep


def stand_in_request(duration=2.0):
    return {"kind": "capture", "id": "s", "duration": duration,
            "start": {"pose": [0.5, 0, 0, 0, 0, 0], "velocity": [0.0] * 6}}


def test_replans_hold_and_hand_over():
    sent = []

    def plan(request):
        sent.append(request)
        k = len(sent) - 1
        # each plan's torque names it: 0.1 * (its number + 1)
        return reply_for(request, tau=0.1 * (k + 1), plan_id=f"p{k}")

    s = flight.flight_settings()
    f = flight.fly(stand_in_request(2.0), plan, Drift(), flight.Sensor(flight.Noise()), settings=s)
    # Replans at k / 4 s while at least min_left is left: 0.25 ... 1.5 s (1.75 leaves 0.25 s).
    times = [r.t for r in f.replans]
    expected = [0.25 * k for k in range(1, 8) if 2.0 - 0.25 * k >= s.min_left - 1e-9]
    assert times == pytest.approx(expected)
    assert all(r.used and r.status == "solved" for r in f.replans)
    first = sent[0]
    assert first["reply"]["fields"] == list(s.fields) and "continue" not in first
    for k, (req, t) in enumerate(zip(sent[1:], times), start=1):
        assert req["kind"] == "capture" and req["duration"] == pytest.approx(2.0 - t)
        assert req["start"]["hold"] == s.hold
        # the plan flown when sensing: the previous one (plan p{k-1}, started at its own time)
        t_prev = 0.0 if k == 1 else times[k - 2]
        assert req["continue"] == {"id": f"p{k - 1}", "at": pytest.approx(t - t_prev)}
        assert req["id"] == f"s-r{k}"
    # The commanded torque names the plan in charge: plan k from t_k + hold on.
    tc = f.t[:-1]
    for k, t in enumerate(times, start=1):
        before = (tc >= t - 1e-9) & (tc < t + s.hold - 1e-9)
        after = (tc >= t + s.hold - 1e-9) & (tc < (times[k] if k < len(times) else 9.0) - 1e-9)
        np.testing.assert_allclose(f.tau[before], 0.1 * k, atol=1e-12)
        np.testing.assert_allclose(f.tau[after], 0.1 * (k + 1), atol=1e-12)
    # The state follows the commanded torques exactly (the stand-in plant integrates exactly).
    v = np.cumsum(f.tau * np.diff(f.t)[:, None], axis=0)
    np.testing.assert_allclose(f.x[1:, 6:], v, atol=1e-12)
    # Interface components: axial F_x, lateral |F_yz|, bending |M_yz|, torsion M_x.
    np.testing.assert_allclose(f.interface[0], [1.0, 5.0, 10.0, 0.0])


def test_a_refused_replan_leaves_the_old_plan_in_charge():
    calls = []

    def plan(request):
        calls.append(request)
        if len(calls) == 3:  # the second replan
            return {"status": "infeasible", "reason": "a stand-in refusal", "error": None}
        return reply_for(request, tau=0.1 * len(calls))

    f = flight.fly(stand_in_request(2.0), plan, Drift(), flight.Sensor(flight.Noise()))
    r1, r2, r3 = f.replans[:3]
    assert (r1.used, r2.used, r3.used) == (True, False, True)
    assert r2.status == "infeasible" and r2.detail == "a stand-in refusal"
    tc = f.t[:-1]
    # plan 2 (tau 0.2) from 0.35 s, through the refused replan at 0.5 s, until plan 4 at 0.85 s
    span = (tc >= 0.35 - 1e-9) & (tc < 0.85 - 1e-9)
    np.testing.assert_allclose(f.tau[span], 0.2, atol=1e-12)
    assert len(f.plans) == 1 + sum(r.used for r in f.replans)


def test_the_command_law_is_tau_minus_gain_times_error():
    req = stand_in_request(1.0)
    rep = reply_for(req, tau=0.3)
    K = np.random.default_rng(2).normal(size=(6, 12))
    rep["gain"] = [K.tolist()] * len(rep["t"])
    rep["pose"] = [[0.5 + 0.1 * t, 0, 0, 0, 0, 0] for t in rep["t"]]
    ref_ = flight.Reference(t0=0.0, t=np.asarray(rep["t"]), tau=np.asarray(rep["tau"]),
                            pose=np.asarray(rep["pose"]), velocity=np.asarray(rep["velocity"]),
                            gain=np.asarray(rep["gain"]), plan_id=None)
    y = np.random.default_rng(3).normal(size=12) * 1e-3
    y[0] += 0.5 + 0.1 * 0.37
    tau, r = ref_.command(0.37, y)
    e = y - np.concatenate([[0.5 + 0.1 * 0.37, 0, 0, 0, 0, 0], np.zeros(6)])
    np.testing.assert_allclose(r[0], 0.5 + 0.1 * 0.37, atol=1e-15)
    np.testing.assert_allclose(tau, 0.3 - K @ e, atol=1e-12)
    # past the end the last sample holds
    np.testing.assert_allclose(ref_.sample(5.0)[1], rep["pose"][-1], atol=0)


def test_flight_settings_are_checked_and_the_sensor_noise_is_seeded_with_its_sigma():
    s = flight.flight_settings()
    assert s.control_rate == 100.0 and s.replan_rate == 4.0 and s.hold == 0.1
    with pytest.raises(ValueError, match="hold"):
        s.replace(hold=0.3)  # longer than the replan period
    with pytest.raises(ValueError, match="noise speed"):
        flight.Noise(speed=-1.0)
    sensor = flight.Sensor(NOISE, seed=5)
    draws = np.array([sensor(np.zeros(12)) for _ in range(4000)])
    # sample standard deviations within 5 % of sigma (4000 draws: relative error ~1/sqrt(8000))
    np.testing.assert_allclose(draws.std(axis=0), NOISE.sigma, rtol=0.05)
    again = flight.Sensor(NOISE, seed=5)
    np.testing.assert_array_equal(again(np.zeros(12)), draws[0])
    with pytest.raises(flight.FlightError, match="capture"):
        flight.fly({"kind": "align", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}}, None, Drift(), sensor)


def test_a_mismatch_is_parsed_and_a_bad_name_or_factor_refused():
    m = model_plant.parse_mismatch("mass=1.1, inertia=1.15,com=0.05")
    assert m == model_plant.Mismatch(1.1, 1.15, 0.05)
    with pytest.raises(ValueError, match="NAME one of mass, inertia, com"):
        model_plant.parse_mismatch("density=2")
    with pytest.raises(ValueError, match="mass: a factor > 0"):
        model_plant.parse_mismatch("mass=0")


# --------------------------------------------------------------------------------------------
# The closed loop through a live service, and the same plant open loop
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def flights(live):
    req = capture_request()
    P = true_plant(req)
    sent = []
    service = zenoh_plan_function(live["session"], wait=WAIT)

    def plan(request):
        sent.append(request)
        return service(request)

    closed = flight.fly(req, plan, P, flight.Sensor(NOISE, seed=SEED))
    # Open loop there is no control law, only the plan's torques held over each cycle; 50 Hz
    # halves the plant's cost. The hold's lag changes the end speed by under 1 mm/s (10.6
    # against 11.4 mm/s at 100 Hz on this vehicle), against a miss of several times the target.
    open_ = flight.fly(req, plan, P, flight.Sensor(NOISE, seed=SEED), closed_loop=False,
                       settings=flight.flight_settings().replace(control_rate=50.0))
    return {"closed": closed, "open": open_, "sent": sent, "plant": P}


def flown_margins(f, P, limits):
    """The targets' figures from the recorded true states, by the reference kinematics."""
    legs = np.array([ref.leg_lengths(P.mech, x[:6]) for x in f.x])
    room = np.minimum(legs - limits["L_min"], limits["L_max"] - legs)
    return (np.linalg.norm(f.x[-1, 6:9]), np.linalg.norm(f.x[-1, 9:12]),
            np.max(np.abs(f.tau)), float(room.min()))


@pytest.mark.slow
def test_closed_loop_capture_meets_the_targets(flights, capsys):
    f, P = flights["closed"], flights["plant"]
    limits = f.plans[0]["limits"]
    speed, rate, peak, room = flown_margins(f, P, limits)
    times = [r.wall_time for r in f.replans]
    with capsys.disabled():
        print(f"\nclosed loop: end {speed * 1e3:.3f} mm/s, {math.degrees(rate):.4f} deg/s, peak torque "
              f"{peak:.3f} N m of {limits['tau_max']:g}, closest stop {room * 1e3:.2f} mm; {len(times)} replans "
              f"({sum(r.used for r in f.replans)} used, {sum(bool(r.warm_start) for r in f.replans)} warm), "
              f"replan time median "
              f"{statistics.median(times):.3f} s, max {max(times):.3f} s")
        for r in f.replans:
            if not r.used:
                print(f"  replan at {r.t:.2f} s not used: {r.status}: {r.detail}")
    assert f.closed_loop and f.t[-1] == pytest.approx(f.plans[0]["horizon"])
    assert speed < 2e-3              # m/s
    assert rate < math.radians(0.02)  # rad/s
    assert peak <= 1.05 * limits["tau_max"]
    assert room >= -0.5e-3           # m: no leg more than 0.5 mm past a stop
    # the flight's own figures agree with these (same states, the plant's own kinematics)
    m = f.margins
    assert m.met and m.end_speed == pytest.approx(speed) and m.closest_stop == pytest.approx(room, abs=1e-12)


@pytest.mark.slow
def test_the_replans_went_through_the_service_at_4_hz(flights):
    f, sent = flights["closed"], flights["sent"]
    T = f.plans[0]["horizon"]
    s = flight.flight_settings()
    expected = [k / s.replan_rate for k in range(1, 100) if T - k / s.replan_rate >= s.min_left - 1e-9]
    assert [r.t for r in f.replans] == pytest.approx(expected)
    # most replans were solved and flown (a few may be refused; the old plan then flies on)
    assert sum(r.used for r in f.replans) >= len(f.replans) - 2
    first_tries = {r["id"]: r for r in sent if r.get("id", "").startswith("fly-test-r")}
    assert len(first_tries) == len(f.replans)  # one request per replan
    ids = {p["plan_id"] for p in f.plans}
    for r, rp in zip(first_tries.values(), f.replans):
        assert r["start"]["hold"] == s.hold and r["duration"] == pytest.approx(T - rp.t)
        assert "gain" in r["reply"]["fields"]
        assert r["continue"]["id"] in ids and 0 < r["continue"]["at"] <= T  # it continues the plan it flies
    # the service found each continued plan: every solved replan was warm-started from it
    assert all(rp.warm_start is True for rp in f.replans if rp.status == "solved")
    # the sensed start: within 6 sigma of the true state at that instant
    idx = [int(round(rp.t * s.control_rate)) for rp in f.replans]
    for r, k in zip(first_tries.values(), idx):
        y = np.concatenate([r["start"]["pose"], r["start"]["velocity"]])
        assert np.all(np.abs(y - f.x[k]) <= 6 * NOISE.sigma)


@pytest.mark.slow
def test_the_same_plant_flown_open_loop_misses_the_targets(flights, capsys):
    f, P = flights["open"], flights["plant"]
    limits = f.plans[0]["limits"]
    speed, rate, peak, room = flown_margins(f, P, limits)
    with capsys.disabled():
        print(f"\nopen loop: end {speed * 1e3:.3f} mm/s, {math.degrees(rate):.4f} deg/s, peak torque "
              f"{peak:.3f} N m, closest stop {room * 1e3:.2f} mm")
    assert not f.replans and not f.closed_loop
    assert speed > 2e-3 and not f.margins.met
    assert any("end speed" in m for m in f.margins.failures)


# --------------------------------------------------------------------------------------------
# cli.py fly
# --------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_cli_fly_open_loop_exits_3_naming_the_target(capsys, tmp_path):
    code = cli.main(["fly", "--mismatch", "mass=1.1,inertia=1.15,com=0.05", "--noise", "0.2e-3,0.01,0.2e-3,0.005",
                     "--open-loop", "--intervals", "20", "--plot", str(tmp_path / "fly.png")])
    out = capsys.readouterr().out
    assert code == cli.EXIT_INFEASIBLE, out
    assert "missed: end speed" in out and "open loop" in out
    assert (tmp_path / "fly.png").stat().st_size > 10000


@pytest.mark.slow
def test_cli_fly_closed_loop_via_zenoh_exits_0(live, capsys):
    code = cli.main(["fly", "--mismatch", "mass=1.1,inertia=1.15,com=0.05", "--noise", "0.2e-3,0.01,0.2e-3,0.005",
                     "--intervals", "20", "--rate", "2", "--via", "zenoh", "--connect", live["endpoint"]])
    out = capsys.readouterr().out
    assert code == cli.EXIT_OK, out
    assert "within the targets" in out and "replans: " in out and "closest stop: leg" in out


def test_cli_fly_refuses_bad_options(capsys):
    assert cli.main(["fly", "--noise", "1,2,3"]) == cli.EXIT_INVALID
    assert "4 comma-separated numbers" in capsys.readouterr().err
    assert cli.main(["fly", "--mismatch", "density=2"]) == cli.EXIT_INVALID
    assert "mass, inertia, com" in capsys.readouterr().err
    assert cli.main(["fly", "--connect", "tcp/127.0.0.1:1"]) == cli.EXIT_INVALID
    assert "needs --via zenoh" in capsys.readouterr().err
    assert cli.main(["fly", "--hold", "0.5"]) == cli.EXIT_INVALID
    assert "hold" in capsys.readouterr().err
