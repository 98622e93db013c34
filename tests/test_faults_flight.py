"""Drives failing in flight: ``fly --fault LEG:MODE@T`` and ``--dropout T:D``.

Independent computations: the plant's step with failed drives against scipy's DOP853 on the
numpy reference model with each fault's law (tests/reference.py ``fault_forward_dynamics``: no
CasADi, no planner code); the jam of a drive locking in flight against the reference's kinetic
energy (a plastic impact changes the twist by the least kinetic energy among the changes that
keep the jammed leg still: so that energy's gradient along every such twist is zero there, by
finite differences, and the energy lost is the energy of the change); the loop's requests and the torques the
drives gave, read back from what the loop sent and recorded. The flights are the IDSS-corner
capture of a 12 t vehicle (the benchmark's) on 20 intervals, on the declared vehicle.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import cli
import models
import reference as ref
from planner import plan_request
from planner.bench import cases
from planner.flight import events as ev
from planner.flight import mockup, plant
from planner.flight.settings import flight_settings

P = models.default()
MECH = ref.Mechanism.from_mapping(P.to_dict())
INTERVALS = 20  # as tests/test_faults.py
SETTINGS = flight_settings()


def request() -> dict:
    return dict(cases()["capture"], id="fly", grid={"intervals": INTERVALS})


def truth() -> plant.ModelPlant:
    return plant.mismatched_plant(request())


class Recorder:
    """plan_request, keeping every request the loop sent."""

    def __init__(self):
        self.requests: list[dict] = []

    def __call__(self, req):
        self.requests.append(req)
        return plan_request(req)


# -- the options -----------------------------------------------------------------------------------
def test_events_parse():
    f = ev.parse_fault_event("5:weak:0.5@0.8")
    assert (f.t, dict(f.fault)) == (0.8, {"leg": 5, "mode": "weak", "torque_scale": 0.5})
    assert dict(ev.parse_fault_event(" 3:free @ 1.2 ").fault) == {"leg": 3, "mode": "free"}
    d = ev.parse_dropout("1.0:0.15")
    assert (d.t, d.duration, d.end) == (1.0, 0.15, 1.15)


BAD = [("--fault", "0:free@1", "leg 0"), ("--fault", "7:free@1", "leg 7"), ("--fault", "3:jammed@1", "unknown mode"),
       ("--fault", "3:free", "the time @T is missing"), ("--fault", "3:free@-1", "a time >= 0 s"),
       ("--fault", "3:free@abc", "not a number"), ("--fault", "3:weak:1.5@1", "must lie in (0, 1)"),
       ("--fault", "3:weak:0@1", "must lie in (0, 1)"), ("--fault", "3:shorted:0.5@1", "weak drive only"),
       ("--dropout", "1.0", "is not T:D"), ("--dropout", "-1:0.1", "a time >= 0 s"),
       ("--dropout", "1:0", "must be > 0 s"), ("--dropout", "1:-0.1", "a time >= 0 s")]


@pytest.mark.parametrize("flag,value,match", BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_a_bad_event_is_refused_naming_the_option(flag, value, match, capsys):
    assert cli.main(["fly", flag, value]) == 2
    err = capsys.readouterr().err
    assert f"argument {flag}:" in err and match in err and "Traceback" not in err


def test_events_the_plan_cannot_have_are_refused_before_flying(tmp_path, capsys):
    """A second fault on a leg (before any plan); past the plan's end, a dropout longer than what
    is left, a leg the request already declares failed (after the first plan, which gives the end)."""
    assert cli.main(["fly", "--fault", "3:free@1", "--fault", "3:locked@2"]) == 2
    assert "--fault: leg 3 fails 2 times" in capsys.readouterr().err
    path = tmp_path / "r.json"
    import json
    path.write_text(json.dumps({**request(), "faults": [{"leg": 3, "mode": "shorted"}]}))
    for argv, match in ((["--fault", "2:free@100"], "at or past the plan's end"),
                        (["--dropout", "4.8:0.5"], "ends past the plan's end"),
                        ([str(path), "--fault", "3:free@1"], "leg 3 already has a fault")):
        assert cli.main(["fly", "--intervals", str(INTERVALS), *argv]) == 2
        err = capsys.readouterr().err
        assert match in err and "Traceback" not in err


# -- the plant -------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["free", "shorted", "weak"])
def test_the_plant_with_a_failed_drive_follows_the_reference(mode):
    """One control cycle (10 ms) from the capture's start under constant commands, the plant's RK4
    (2 substeps) against DOP853 at 1e-12 on the reference's fault law: RK4's local error over the
    cycle is O(h^5) of the motion's scale, measured below 1e-9 of the state (the tolerance 1e-7
    leaves room; a wrong law, e.g. the shorted drive's damping missing, is off by 1e-4)."""
    r = request()
    x0 = np.concatenate([r["start"]["pose"], r["start"]["velocity"]])
    fault = {"leg": 2, "mode": mode, **({"torque_scale": 0.25} if mode == "weak" else {})}
    drives = ev.InFlight([ev.DriveFault(t=0.0, fault=fault)]).drives(0.0, P)
    tau = np.array([1.5, -2.0, 0.5, 1.0, -0.5, 0.8])  # N m: the weak drive's 2 N m beyond its 1 N m
    h = 1.0 / SETTINGS.control_rate
    pl = truth()
    got = pl.step(x0, tau, h, drives)
    u = drives.commands(tau)
    assert u[1] == (-0.25 * P.tau_max if mode == "weak" else 0.0)
    payload = ref.payload_from_vector(pl.payload)

    def rhs(t, x):
        a, _ = ref.fault_forward_dynamics(MECH, x[0:6], x[6:12], u, drives.damping, drives.locked, payload)
        return np.concatenate([ref.pose_rate(x[0:6], x[6:12]), a])

    want = solve_ivp(rhs, (0.0, h), x0, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
    assert np.abs(got - want).max() <= 1e-7 * np.abs(x0).max()
    given = pl.given(x0, tau, drives)
    law = ref.fault_forward_dynamics(MECH, x0[0:6], x0[6:12], u, drives.damping, drives.locked, payload)[1]
    assert np.allclose(given, law, rtol=1e-9, atol=1e-12)


def test_a_jam_stops_the_leg_at_least_kinetic_energy():
    r = request()
    x = np.concatenate([r["start"]["pose"], r["start"]["velocity"]])
    legs = np.zeros(6, bool)
    legs[1] = True
    pl = truth()
    after, impulse, before = pl.jam(x, legs)
    rates = ref.input_rates(MECH, x[0:6], x[6:12])
    assert np.allclose(before, rates, rtol=1e-9) and abs(rates[1]) > 1.0
    q, w = after[0:6], after[6:12]
    assert np.array_equal(q, x[0:6]) and abs(ref.input_rates(MECH, q, w)[1]) < 1e-9
    assert impulse[1] != 0 and np.abs(impulse[~legs]).max() <= 1e-12 * abs(impulse[1])  # the others: round-off
    payload = ref.payload_from_vector(pl.payload)

    def energy(w_):
        return ref.kinetic_energy(MECH, q, w_, payload)

    w0 = x[6:12]
    # A plastic impact: the twist change is the least in the kinetic metric among those that keep
    # the leg still, so the energy of the change has a zero gradient along every twist that keeps
    # it still, and the energy lost is exactly the energy of the change (the cross term vanishes).
    assert energy(w) < energy(w0)
    assert energy(w0) == pytest.approx(energy(w) + energy(w0 - w), rel=1e-9)
    a = ref.leg_matrix(MECH, q)[1]
    basis = np.linalg.svd(a[None, :])[2][1:]  # the 5 twists that keep leg 2 still
    eps = 1e-6 * np.abs(w0).max()
    scale = 2 * energy(w0 - w) / np.abs(w0 - w).max()  # J per unit twist: the gradient's scale
    for d in basis:
        grad = (energy(w - w0 + eps * d) - energy(w - w0 - eps * d)) / (2 * eps)
        assert abs(grad) <= 1e-6 * scale  # central differences: exact for a quadratic, up to round-off


# -- the loop -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def free_flight():
    rec = Recorder()
    events = ev.InFlight([ev.parse_fault_event("3:free@1.2")])
    f = mockup.fly(request(), rec, truth(), mockup.Sensor(mockup.Noise()), events=events)
    return f, rec


def test_a_free_drive_is_flown_through_and_replanned_with(free_flight):
    f, rec = free_flight
    T, known = 1.2, 1.2 + SETTINGS.detection_delay
    tc = f.t[:-1]
    assert np.all(f.given[tc >= T - 1e-9, 2] == 0)  # the free drive gives nothing from T
    assert np.abs(f.given[tc < T - 1e-9, 2]).max() > 0  # and gave its command before
    assert np.all(f.tau[tc >= known - 1e-9, 2] == 0)  # the loop stops commanding it once it knows
    assert np.abs(f.tau[(tc >= T - 1e-9) & (tc < known - 1e-9), 2]).max() > 0  # not before
    first = next(r for r in f.replans if r.cause == "fault")
    assert abs(first.t - known) <= 0.5 / SETTINGS.control_rate
    replans = rec.requests[1:]
    assert len(replans) == len(f.replans)
    for req, rp in zip(replans, f.replans):
        assert req.get("faults", []) == ([{"leg": 3, "mode": "free"}] if rp.t >= known - 1e-9 else [])
    pytest.importorskip("matplotlib")
    from planner.reports.plot import plot_flight
    ax = next(a for a in plot_flight(f).axes if a.get_title().startswith("commanded"))
    (given,) = [ln for ln in ax.get_lines() if ln.get_label() == "leg 3 given (free from 1.2 s)"]
    assert np.all(given.get_ydata()[given.get_xdata() >= T + 1.0 / SETTINGS.control_rate] == 0)
    text = mockup.format_flight(f, SETTINGS)
    assert f"fault: leg 3 free at 1.200 s, known at {known:.3f} s, then gave at most 0.000 N m; replanned at" in text
    assert text.splitlines()[-1] == ("within the targets" if f.margins.met else "missed: " + "; ".join(f.margins.failures))


def test_a_dropout_gives_nothing_and_is_followed_by_a_replan_without_faults():
    rec = Recorder()
    d = ev.parse_dropout("1.0:0.15")
    f = mockup.fly(request(), rec, truth(), mockup.Sensor(mockup.Noise()), events=ev.InFlight((), [d]))
    tc = f.t[:-1]
    inside = (tc >= d.t - 1e-9) & (tc < d.end - 1e-9)
    assert inside.sum() == round(d.duration * SETTINGS.control_rate)
    assert np.all(f.given[inside] == 0) and np.abs(f.tau[inside]).max() > 0  # commanded, not given
    assert np.allclose(f.given[~inside], f.tau[~inside])
    after = next(r for r in f.replans if r.cause == "dropout")
    assert abs(after.t - d.end) <= 1.0 / SETTINGS.control_rate
    assert all("faults" not in r for r in rec.requests)
    assert "dropout: every drive gave zero from 1.000 s for 150 ms; replanned at" in mockup.format_flight(f, SETTINGS)


def test_a_drive_locked_in_flight_jams_and_its_leg_stays(capsys):
    """Leg 2 locks at 1.0 s: jammed there, its length constant to the RK4 error of the exact lock
    (1e-9 m measured in models/MODEL.md; 1e-6 m allowed), every replan after it carries the lock
    and a start that keeps the leg still (the planner refuses one that moves it)."""
    rec = Recorder()
    f = mockup.fly(request(), rec, truth(), mockup.Sensor(mockup.Noise()),
                   events=ev.InFlight([ev.parse_fault_event("2:locked@1.0")]))
    (t, leg, rate, impulse), = f.jams
    assert (t, leg) == (1.0, 2) and abs(rate) > 0 and impulse != 0
    k = int(np.argmin(np.abs(f.t - 1.0)))
    assert np.abs(f.legs[k:, 1] - f.legs[k, 1]).max() <= 1e-6
    with_lock = [r for r in rec.requests[1:] if r.get("faults")]
    assert with_lock and all(r["faults"] == [{"leg": 2, "mode": "locked"}] for r in with_lock)
    for r in with_lock:
        assert abs(ref.input_rates(MECH, r["start"]["pose"], r["start"]["velocity"])[1]) < 1e-9
    assert any(rp.cause == "fault" and rp.status == "solved" for rp in f.replans)
    assert f"jam: leg 2 at 1.000 s, its input link stopped from {rate:.2f} rad/s" in mockup.format_flight(f, SETTINGS)
