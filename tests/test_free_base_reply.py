"""A floating base above the plan: the reply (arrays, stack, echo, gains, parts), its re-check, the
summary and the figure, a continue, and the analyses (envelope, dispersions, boundaries).

Numbers are checked against independent computations: the numpy reference of three free bodies
in the inertial frame (tests/reference_two_body.py, no casadi, no models/) for the momenta and
the interface loads; the published reply schema (planner/reply.schema.json) for the shape of a
reply; a reply recorded before the floating base existed (tests/data/reply_without_base.json,
written by main's planner) for the reply without a base. The vehicles are those of
tests/test_free_base.py: a Gateway-class 40 t vehicle captured by an Orion-class 26 t one (the
reference base of planner/analyses/studies.toml [base]) at the IDSS corner, on 16 intervals.
"""
from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest

import cli
import models
import reference as ref
import reference_two_body as rt
from helpers import png_size
from planner import contact_request, parse, plan_request, solve_request
from planner import feedback as fb
from planner.analyses import boundary, envelope, montecarlo
from planner.analyses.studies import study_settings
from planner.config import default_settings
from planner.reports import plot, replyfiles, summary
from planner.request import ARRAY_FIELDS, BASE_FIELDS, reply_floor
from planner.verify import check_reply, problem_samples
from service import protocol

DATA = Path(__file__).with_name("data")
REPLY_SCHEMA = json.loads((Path(__file__).parents[1] / "planner" / "reply.schema.json").read_text())
BASE = envelope.base_of_mass(26000.0)  # the 26 t reference base: 5 m x 8 m cylinder, centre of mass 4 m behind B
LIMITS = {"rate_max": 0.02, "angle_max": 0.1}  # rad/s, rad: set (so they are echoed and summarized), not binding
GRID = {"intervals": 16}
ALL = list(ARRAY_FIELDS) + list(BASE_FIELDS) + ["gain"]
ROUND_OFF = 1e-11  # of the momentum the legs exchange between the bodies (as tests/test_free_base.py)
TIMING = ("solve_time", "build_time", "wall_time", "cached")  # the solver's figures a rerun changes


def corner(mass: float, **extra) -> dict:
    c = default_settings()["default_case"]
    return contact_request(c["closing_speed"], c["lateral_offset"], c["lateral_speed"], c["misalignment"],
                           c["rates"], payload_mass=mass, grid=dict(GRID), **extra)


def free_request(**extra) -> dict:
    return {**corner(40000.0), "id": "free", "base": {**BASE, **LIMITS}, **extra}


@pytest.fixture(scope="module")
def free() -> dict:
    """The floating 26 t / 40 t capture's reply, every array and the gains."""
    reply = plan_request(free_request(reply={"fields": ALL}))
    assert reply["status"] == "solved", reply.get("reason") or reply.get("error")
    return reply


def body(b: dict) -> rt.FreeBody:
    return rt.FreeBody(b["mass"], tuple(b["com"]), tuple(map(tuple, b["inertia"])))


def absolute(reply: dict, k: int) -> rt.State:
    """The three bodies in I at sample k, from the reply's arrays alone."""
    R = ref.rotation(reply["base_pose"][k][3:6])
    v = np.asarray(reply["base_velocity"][k], float)
    nu = np.concatenate([R.T @ v[0:3], R.T @ v[3:6]])  # B axes
    return rt.absolute_state(reply["pose"][k], reply["velocity"][k], nu, R, reply["base_pose"][k][0:3])


# -- the reply without a base ------------------------------------------------------------------------
def _same(a, b, path="reply"):
    """The same JSON value: keys in the same order, strings, ints and booleans equal, floats equal
    to 1e-9 relative (another machine's BLAS and MUMPS round-off; on the development machine the
    reply is identical to the bit, measured with cmp)."""
    assert type(a) is type(b) or {type(a), type(b)} <= {int, float}, path
    if isinstance(a, dict):
        assert list(a) == list(b), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        # the diagnostics are sent at 6 significant digits (service/API.md), the recording has them whole
        rel = 5e-6 if path.startswith(("reply.verification", "reply.peaks")) else 1e-9
        assert a == pytest.approx(b, rel=rel, abs=1e-12), path
    else:
        assert a == b, path


def test_without_a_base_the_reply_is_todays():
    """The reply of main's planner, recorded before the floating base (every array and the gains,
    its timing figures and plan id blanked), against this planner's for the same request."""
    golden = json.loads((DATA / "reply_without_base.json").read_text())
    reply = plan_request(golden["request"])
    assert isinstance(reply.pop("plan_id"), str)
    for k in TIMING:
        reply["solver"][k] = None
    reply["solver"].pop("note", None)  # whether this process had the compiled blocks cached: not the plan
    # The gains come from a backward Riccati sweep that amplifies the plan's round-off (its
    # Hamiltonian's condition, about 1e5): a plan equal to 1e-14 (another machine, or an NLP rebuilt
    # on compiled blocks in this process) leaves them equal to about 1e-9 of their largest entry.
    gain, gain0 = np.array(reply.pop("gain")), np.array(golden["reply"]["gain"])
    assert gain.shape == gain0.shape and np.abs(gain - gain0).max() <= 1e-8 * np.abs(gain0).max()
    _same(reply, {k: v for k, v in golden["reply"].items() if k != "gain"})
    assert not {"base", "stack", *BASE_FIELDS} & set(reply)


def test_base_arrays_need_a_base():
    reply = plan_request(dict(corner(12000.0), reply={"fields": ["t", "base_pose"]}))
    assert reply["status"] == "error" and reply["error"]["field"] == "reply.fields"
    assert "base_pose needs a base" in reply["error"]["message"]


# -- the reply with a base -----------------------------------------------------------------------------
@pytest.mark.slow
def test_the_floating_reply_follows_the_schema_and_carries_the_base(free):
    jsonschema.validate(free, REPLY_SCHEMA)
    assert free["base"] == {"mass": BASE["mass"], "inertia": [[BASE["inertia"][i] if i == j else 0.0 for j in range(3)]
                                                                for i in range(3)],
                            "com": BASE["com"], "velocity": [0.0] * 6, **LIMITS}
    n = len(free["t"])
    assert np.shape(free["base_pose"]) == np.shape(free["base_velocity"]) == (n, 6)
    assert np.shape(free["gain"]) == (n, 6, 12)
    assert free["base_pose"][0] == [0.0] * 6  # I is B at t = 0
    # by default (no reply.fields) the base's arrays come too, the gains do not
    default = plan_request(free_request())
    assert set(BASE_FIELDS) <= set(default) and "gain" not in default
    assert default["base_pose"] == free["base_pose"]
    # a solved reply with a base echoes it and carries the stack: the schema says so
    broken = {k: v for k, v in free.items() if k != "stack"}
    with pytest.raises(jsonschema.ValidationError, match="stack"):
        jsonschema.validate(broken, REPLY_SCHEMA)


def test_the_stack_keeps_the_momentum_the_reference_computes(free, mech):
    """The reply's momenta against the reference's at every sample (from the reply's arrays: the
    relative state and B's pose and twist in I); the drift is P over the stack's mass, the end rate
    B's angular velocity at the end."""
    b, pl = body(free["base"]), ref.payload_from_vector(models.payload_from_request(free["payload"]))
    PH = np.array([np.concatenate(rt.momentum(mech, b, pl, absolute(free, k))) for k in range(len(free["t"]))])
    exchanged = b.mass * np.ptp(np.asarray(free["base_velocity"])[:, 0:3], axis=0).max()
    assert exchanged > 100.0  # N s: the base gave way
    st = free["stack"]
    assert np.abs(PH - np.concatenate([st["linear_momentum"], st["angular_momentum"]])).max() <= ROUND_OFF * exchanged
    mass = b.mass + models.default().m_r + pl.mass
    assert st["drift_velocity"] == pytest.approx(list(PH[0, 0:3] / mass), rel=1e-12)
    assert st["end_rate"] == free["base_velocity"][-1][3:6]
    rates = np.linalg.norm(np.asarray(free["base_velocity"])[:, 3:6], axis=1)
    assert st["base_peak_rate"] == pytest.approx(rates.max(), rel=1e-12)
    assert st["base_peak_rate"] <= LIMITS["rate_max"] and st["base_peak_angle"] <= LIMITS["angle_max"]


def test_the_interface_loads_are_the_payloads_absolute_momentum_rate(free, mech):
    """The reply's interface_load against the reference's rate of the payload's momentum in I
    under the reply's torque (three bodies, their accelerations solved from the reference's own
    equations): 1e-3 N and N m, the plan's dynamics holding to Ipopt's tolerance at its points
    (as tests/test_free_base.py); the peaks are those of these loads."""
    b, pl = body(free["base"]), ref.payload_from_vector(models.payload_from_request(free["payload"]))
    loads = np.asarray(free["interface_load"])
    for k in range(0, len(free["t"]), 5):
        st = absolute(free, k)
        F, M = rt.payload_momentum_rate(pl, st, rt.forward_dynamics(mech, b, pl, st, free["tau"][k]))
        expect = [F[0], math.hypot(F[1], F[2]), math.hypot(M[1], M[2]), M[0]]
        assert loads[k] == pytest.approx(expect, abs=1e-3), k
    peaks = free["peaks"]["interface"]
    assert peaks["axial"] == pytest.approx(np.abs(loads[:, 0]).max()) and peaks["axial"] > 100.0


def test_the_gains_are_designed_on_the_two_body_dynamics(free):
    """The reply's gains are feedback.gains with the base, B's attitude and the stack's momentum
    (the two-body linearization), not the inertial design of the same states."""
    r = parse(free_request())
    plan = solve_request(r)  # the plan the reply sends (the same solve: deterministic)
    assert plan.t.tolist() == free["t"]
    s = default_settings()["feedback"]
    args = (r.problem.params, problem_samples(r.problem, plan.phase)[0], plan.t, plan.x)
    w = fb.Weights.from_settings(default_settings())
    H = plan.base_momentum()
    K = fb.gains(*args, plan.a, plan.tau, w, s["substep"], s["pole_per_cycle"] * s["control_rate"],
                 base=r.problem.base.vector(), attitude=plan.base_pose[:, 3:6], momentum=H)
    assert np.asarray(free["gain"]) == pytest.approx(K, rel=1e-6, abs=1e-9)
    K_fixed = fb.gains(*args, plan.a, plan.tau, w, s["substep"], s["pole_per_cycle"] * s["control_rate"])
    assert np.abs(K_fixed - K).max() > 0.05 * np.abs(K).max()


@pytest.mark.slow
def test_resampled_and_split_replies_carry_the_base(free):
    """reply.samples resamples B's arrays with the rest (verified again: both bodies re-simulated
    under the resampled torques), and reply.max_bytes cuts them like every array."""
    n = 2 * len(free["t"]) - 1  # every sample and the midpoints
    rs = plan_request(free_request(reply={"samples": n}))
    assert rs["status"] == "solved" and len(rs["t"]) == len(rs["base_pose"]) == n and "note" not in rs["verification"]
    assert rs["verification"]["base_error"]["position"] <= rs["verification"]["tolerances"]["pose"]
    assert np.abs(np.asarray(rs["base_pose"][::2]) - free["base_pose"]).max() <= 1e-12
    assert check_reply(rs)["passed"]
    parts = protocol.split(free, 8192)  # part 0's scalars alone are about 4.4 kB with a base (service/API.md)
    assert len(parts) > 2 and all(len(protocol.encode(p)) <= 8192 for p in parts)
    assert all(len(p["base_pose"]) == len(p["t"]) for p in parts)
    assert protocol.join(parts) == free
    # the floor the service checks max_bytes against (before a solve) counts the base
    head, one = protocol.least_max_bytes(reply_floor(parse(free_request())))
    head0, one0 = protocol.least_max_bytes(reply_floor(parse(corner(40000.0))))
    assert head > head0 and one > one0
    assert head <= len(protocol.encode({k: v for k, v in free.items() if k not in protocol.SAMPLE_ARRAYS}))


# -- the re-check -------------------------------------------------------------------------------------
def test_a_floating_reply_checks_alone_and_a_tampered_one_fails(free, tmp_path):
    v = check_reply(free)
    assert v["passed"] and v["base_error"]["position"] <= v["tolerances"]["pose"]
    assert set(v["limit_violations"]) >= {"base_rate", "base_angle"}
    moved = copy.deepcopy(free)
    moved["base_pose"][len(free["t"]) // 2][0] += 2 * v["tolerances"]["pose"]  # B's pose off by 1 mm
    bad = check_reply(moved)
    assert not bad["passed"] and bad["base_error"]["position"] == pytest.approx(2 * v["tolerances"]["pose"], rel=1e-2)
    heavier = copy.deepcopy(free)
    heavier["base"]["mass"] *= 0.5  # the same torques on a lighter base: another motion
    assert not check_reply(heavier)["passed"]
    # the request instead of the echo: the same verdict
    assert check_reply({k: v for k, v in free.items() if k != "base"}, free_request())["passed"]
    for suffix in (".json", ".npz", ".csv"):
        f = replyfiles.write_reply(free, tmp_path / f"free{suffix}")
        assert cli.main(["check", str(f)]) == cli.EXIT_OK, suffix
    f = replyfiles.write_reply(moved, tmp_path / "moved.json")
    assert cli.main(["check", str(f)]) == cli.EXIT_INFEASIBLE


# -- summary and figure -------------------------------------------------------------------------------
def test_the_summary_has_a_base_line(free):
    lines = summary.summarize_reply(free)
    (line,) = [ln for ln in lines if ln.startswith("base ")]
    st = free["stack"]
    assert f"{free['base']['mass']:.0f} kg" in line
    assert f"peak rate {st['base_peak_rate']:.3e} rad/s (limit {LIMITS['rate_max']:.3e}, " \
           f"{100 * st['base_peak_rate'] / LIMITS['rate_max']:.0f} %)" in line
    assert f"attitude change {st['base_peak_angle']:.3e} rad" in line
    assert f"drifts {np.linalg.norm(st['drift_velocity']):.4f} m/s" in line
    assert not [ln for ln in summary.summarize_reply({k: v for k, v in free.items() if k != "base"})
                if ln.startswith("base ")]
    be, tol = free["verification"]["base_error"], free["verification"]["tolerances"]
    assert f"B pose error {be['position'] * 1e3:.3g}/{tol['pose'] * 1e3:.3g} mm, " \
           f"{np.degrees(be['angle']):.3g}/{np.degrees(tol['angle']):.3g} deg" in \
        summary.verification_line(free["verification"])
    row = summary.summary_row(cli.cases.Case("free", "-", "", free_request()), free)
    assert row["base_mass"] == BASE["mass"] and row["base_peak_rate"] == st["base_peak_rate"]


@pytest.mark.slow
def test_the_figure_has_a_row_for_the_base(free, tmp_path):
    plot.plot_reply(free, tmp_path / "free.png")
    assert png_size(tmp_path / "free.png") == (1800, 2700)  # 12 x 18 in at 150 dpi
    plot.plot_reply({k: v for k, v in free.items() if k != "base"}, tmp_path / "fixed.png")
    assert png_size(tmp_path / "fixed.png") == (1800, 2175)


# -- continue -----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_a_continue_of_a_floating_plan_is_warm_and_plans_the_requests_problem(free):
    """From the plan's state 0.25 s in, B's twist then as base.velocity: warm-started from the
    plan's remainder in fewer iterations than the same request cold, to the same optimum (within
    what Ipopt's tolerance moves a converged solve: 1e-5 relative, as tests/test_free_base.py).
    A fixed-base request continuing it is planned cold, saying why."""
    at = 0.25
    t = np.asarray(free["t"])
    k = int(np.searchsorted(t, at))
    assert t[k] == pytest.approx(at, abs=0.2)  # a sample near 0.25 s: its state is the plan's
    R = ref.rotation(free["base_pose"][k][3:6])
    v = np.asarray(free["base_velocity"][k])
    nu = np.concatenate([R.T @ v[0:3], R.T @ v[3:6]]).tolist()
    req = dict(free_request(), start={"pose": free["pose"][k], "velocity": free["velocity"][k]},
               duration=free["horizon"] - t[k], base={**BASE, **LIMITS, "velocity": nu})
    warm = plan_request(dict(req, **{"continue": {"id": free["plan_id"], "at": t[k]}}))
    cold = plan_request(req)
    assert warm["status"] == cold["status"] == "solved"
    assert warm["solver"]["warm_start"] and not cold["solver"]["warm_start"]
    assert warm["solver"]["iterations"] < cold["solver"]["iterations"]
    assert np.abs(np.array(warm["tau"][0]) - free["tau"][k]).max() <= 1e-9 and not np.any(cold["tau"][0])  # held torque, no step
    inertial = plan_request(dict({k2: v2 for k2, v2 in req.items() if k2 != "base"},
                                 **{"continue": {"id": free["plan_id"], "at": t[k]}}))
    assert inertial["solver"]["warm_start"] is False
    assert "planned with a floating base, this request has none" in inertial["verification"]["note"]


# -- analyses -------------------------------------------------------------------------------------------
def test_the_envelope_sweeps_the_base():
    sweep = envelope.EnvelopeSweep(closing_speed=(0.1,), lateral_offset=(0.0,), lateral_speed=(0.0,), tilt=(0.0,),
                                   roll=(0.0,), rate=(0.0,), payload_mass=(40000.0,), base_mass=(26000.0, 52000.0),
                                   base_inertia=(1.0, 1.5))
    cases = envelope.envelope_cases(sweep, contact_request)
    assert len(cases) == sweep.size() == 4
    ref_base = study_settings().base
    for c in cases:
        b = c["base"]
        k = b["mass"] / ref_base["reference_mass"] * (1.5 if "_ib1.5" in c["id"] else 1.0)
        assert b["inertia"] == pytest.approx([k * i for i in ref_base["reference_inertia"]], rel=1e-12)
        assert parse(c).problem.base.mass == b["mass"]
    assert "base" not in envelope.envelope_cases(envelope.EnvelopeSweep(payload_mass=(12000.0,)), contact_request)[0]
    with pytest.raises(ValueError, match="base_inertia needs base_mass"):
        envelope.EnvelopeSweep(base_inertia=(2.0,))


def test_the_envelope_command_refuses_a_base_inertia_alone(tmp_path, capsys):
    assert cli.main(["envelope", "-o", str(tmp_path / "e.jsonl"), "--base-inertia", "2"]) == cli.EXIT_INVALID
    assert "base_inertia needs base_mass" in capsys.readouterr().err
    assert cli.main(["envelope", "-o", str(tmp_path / "e.jsonl"), "--base-mass", "26000", "--payload-mass",
                     "40000"]) == cli.EXIT_OK
    lines = (tmp_path / "e.jsonl").read_text().splitlines()
    assert all(json.loads(ln)["base"]["mass"] == 26000.0 for ln in lines)


def test_dispersions_of_the_base_reach_the_samples(free):
    """base_mass scales the inertia (the same shape), base_inertia multiplies it, whichever comes
    first; base_com_x moves the centre of mass; a nominal without a base is refused; the active
    vehicle's limits get margins like the mechanism's (from the re-simulation's worst value: the
    plan's peak rate to 1e-3, the two motions agreeing to the verification's accuracy)."""
    margins = montecarlo.limit_margins(free)
    assert margins["base_rate"] == pytest.approx(1 - free["stack"]["base_peak_rate"] / LIMITS["rate_max"], rel=1e-3)
    assert margins["base_angle"] == pytest.approx(1 - free["stack"]["base_peak_angle"] / LIMITS["angle_max"],
                                                  rel=1e-3)
    nominal = free_request()
    for order in (("base_mass", "base_inertia"), ("base_inertia", "base_mass")):
        spec = {"base_mass": {"distribution": "uniform", "low": 20000.0, "high": 30000.0},
                "base_inertia": {"distribution": "uniform", "low": 0.8, "high": 1.2},
                "base_com_x": {"distribution": "normal", "sigma": 0.2}}
        study = montecarlo.study_from_dict({"nominal": nominal, "dispersions": {q: spec[q] for q in
                                                                                (*order, "base_com_x")}})
        values = montecarlo.draw(study, 4, seed=3)
        for row, req in zip(values, montecarlo.sample_requests(study, values)):
            v = dict(zip(study.quantities, row))
            assert req["base"]["mass"] == v["base_mass"] and req["base"]["com"][0] == v["base_com_x"]
            k = v["base_mass"] / BASE["mass"] * v["base_inertia"]
            assert np.asarray(req["base"]["inertia"]) == pytest.approx(np.asarray(BASE["inertia"]) * k, rel=1e-12)
            parse(req)  # a valid request
    without = corner(40000.0)
    with pytest.raises(montecarlo.StudyError, match="no base to disperse"):
        montecarlo.study_from_dict({"nominal": without, "dispersions": {"base_mass": {"distribution": "normal",
                                                                                      "sigma": 100.0}}})


def test_boundaries_of_cases_with_a_base(free):
    """The axis is the start twist's, the base kept; the active vehicle's limits are named when they
    bind (here: a rate_max that the plans exceed above 0.06 m/s, from a stand-in planner)."""
    req = free_request()
    probe = boundary.with_axis_value(req, "closing_speed", 0.07)
    assert probe["base"] == req["base"] and probe["start"]["velocity"][0] == -0.07
    reason = ("Ipopt: Infeasible_Problem_Detected; binding: active vehicle's angular rate: 0.0213 rad/s "
              "(base.rate_max = 0.02 rad/s) at t = 2.100 s; interface axial load: 2990 N")
    assert boundary.binding_limit(reason)[0] == "base_rate"
    from runners import ListRunner

    def plan(requests):
        return [{"status": "solved" if -r["start"]["velocity"][0] <= 0.06 else "infeasible", "reason": reason,
                 "error": None} for r in requests]

    (row,) = boundary.find_boundaries([cli.cases.Case("free", "-", "", req)], ListRunner(plan), axis="closing_speed",
                                      lo=0.0, hi=0.2, tol=0.005, progress=False)
    assert row.status == "bracketed" and row.binding == "base_rate"
    assert row.bracket[0] <= 0.06 < row.bracket[1] and row.bracket[1] - row.bracket[0] <= 0.005


@pytest.mark.slow
def test_a_rate_limit_below_the_locked_stacks_rate_is_refused_before_any_solve(free):
    """At relative rest the stack turns with the start's angular momentum whatever the plan: a
    rate_max below the bound the precheck takes from the start state (|H| over the largest locked
    inertia any pose within the stroke allows) is infeasible at once, naming the limit; the bound
    is below the rate the planned stack does keep at its end (here 0.7 of it), so a rate_max above
    that rate is planned."""
    end_rate = float(np.linalg.norm(free["stack"]["end_rate"]))
    refused = plan_request(free_request(base={**BASE, "rate_max": 0.6 * end_rate}))
    assert refused["status"] == "infeasible" and refused["solver"]["status"] == "not_run"
    assert "active vehicle's angular rate" in refused["reason"] and "base.rate_max" in refused["reason"]
    bound = float(refused["reason"].split("angular rate: ")[1].split(" rad/s")[0])
    assert 0.6 * end_rate < bound < end_rate
    assert plan_request(free_request(base={**BASE, "rate_max": 1.2 * free["stack"]["base_peak_rate"] / 0.9}))[
        "status"] == "solved"
