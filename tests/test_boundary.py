"""Capture boundaries (planner.analyses.boundary, ``cli.py boundary``).

The bracketing logic is exercised with a synthetic plan function whose boundary is known
exactly (solved up to a threshold, infeasible above it, errors and refusals where asked). The
brackets of the real planner are then checked independently of it: the lower end re-checked by
planner.verify.check_reply and re-flown on the numpy/scipy plant of tests/plant.py (dynamics
of tests/reference.py, no CasADi), with the limit that binds recomputed by the reference; the
upper end planned again with another transcription (Legendre-Gauss-Radau) and a finer mesh,
infeasible there too, naming the same limit.
"""
from __future__ import annotations

import copy
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import models
import plant as plant_mod
import reference as ref
from helpers import alive, fake_calls, fake_pids, interrupt, run_cli
from runners import ListRunner
from planner import check_reply, plan_request
from planner.analyses.boundary import ROW_STATUSES, axis_value, binding_limit, case_family, find_boundaries, \
    read_boundaries, with_axis_value, write_boundaries
from planner.analyses.cases import Case, load_cases, write_cases
from planner.contact import contact_request
from planner.limits import LIMITS
from planner.reports.replyfiles import read_reply
from planner.analyses.studies import AxisSettings, load_study_settings, study_settings

ROOT = Path(__file__).resolve().parents[1]
PARAMS = models.default()
MECH = ref.Mechanism.from_mapping(PARAMS.to_dict())
TILT = math.radians(4.0) / math.sqrt(2.0)  # 4 deg combined pitch/yaw, split evenly


def case(rid: str = "c", **kw) -> Case:
    r = contact_request(kw.pop("closing_speed", 0.1), **kw)
    r["id"] = rid
    return Case(name=rid, source="test", text=json.dumps(r), request=r)


# -- the axes ------------------------------------------------------------------------------------
def test_axis_values_change_only_their_scalar_keeping_directions():
    r = contact_request(0.08, lateral_offset=(0.03, 0.04), lateral_speed=(0.006, 0.008),
                        misalignment=(0.0, 0.02, 0.0), rates=(0.0, 0.003, 0.004), payload_mass=12000)
    for axis, value in (("closing_speed", 0.2), ("lateral_speed", 0.05), ("rate", 0.01)):
        out = with_axis_value(r, axis, value)
        assert axis_value(out, axis) == pytest.approx(value, rel=1e-12)
        v0, v1 = np.array(r["start"]["velocity"]), np.array(out["start"]["velocity"])
        keep = {"closing_speed": [1, 2, 3, 4, 5], "lateral_speed": [0, 3, 4, 5], "rate": [0, 1, 2]}[axis]
        assert np.array_equal(v0[keep], v1[keep])
        assert out["start"]["pose"] == r["start"]["pose"] and out["payload"] == r["payload"]
    # Directions: the case's own, scaled (3-4-5 triangles).
    assert with_axis_value(r, "lateral_speed", 0.05)["start"]["velocity"][1:3] == pytest.approx([0.03, 0.04])
    assert with_axis_value(r, "rate", 0.01)["start"]["velocity"][3:6] == pytest.approx([0.0, 0.006, 0.008])
    # Without a lateral speed: along the lateral offset (moving further out); without either, +y.
    r0 = contact_request(0.08, lateral_offset=(0.03, -0.04))
    assert with_axis_value(r0, "lateral_speed", 0.05)["start"]["velocity"][1:3] == pytest.approx([0.03, -0.04])
    assert with_axis_value(contact_request(0.08), "lateral_speed", 0.05)["start"]["velocity"][1:3] == [0.05, 0.0]
    # Without a rate: along the angular misalignment, else roll.
    r1 = contact_request(0.08, misalignment=(0.0, 0.03, 0.04))
    assert with_axis_value(r1, "rate", 0.01)["start"]["velocity"][3:6] == pytest.approx([0.0, 0.006, 0.008])
    assert r["start"]["velocity"][0] == -0.08  # the input is not modified


def test_axis_errors_name_the_field():
    with pytest.raises(ValueError, match="start.velocity"):
        axis_value({"kind": "capture", "start": {"pose": [0.5] + [0.0] * 5, "velocity": [1, 2]}}, "closing_speed")
    with pytest.raises(ValueError, match="axis 'spin'"):
        axis_value(contact_request(0.1), "spin")


def test_binding_limit_recognises_every_limit_of_the_registry():
    for lim in LIMITS:
        msg = lim.message(PARAMS, 0.7, 2, 1.25)
        name, text = binding_limit(f"Ipopt: Infeasible_Problem_Detected; binding: {msg}; horizon: phase 0 fixed")
        assert name == lim.name, msg
        assert text.startswith(msg)
    # A fixed horizon listed first is a condition of the problem: the first limit is named.
    name, _ = binding_limit("Ipopt: x; binding: horizon: phase 0 (capture) fixed at 2.8 s; "
                            "interface axial load: 1497.0 N (axial_max = 1500 N) at t = 1.0 s")
    assert name == "axial"
    assert binding_limit("Ipopt: x; binding: horizon: phase 0 (capture) fixed at 2.8 s")[0] == "horizon"
    assert binding_limit(None) == (None, None)


def test_case_family_ignores_id_payload_and_the_axis_only():
    a = contact_request(0.1, lateral_offset=(0.1, 0.0), payload_mass=5000)
    b = dict(contact_request(0.3, lateral_offset=(0.1, 0.0), payload_mass=25000), id="other")
    c = contact_request(0.1, lateral_offset=(0.0, 0.1), payload_mass=5000)
    assert case_family(a, "closing_speed") == case_family(b, "closing_speed") != case_family(c, "closing_speed")
    assert case_family(a, "lateral_speed") != case_family(b, "lateral_speed")  # the closing speed differs


def test_settings_file_is_checked():
    st = study_settings()
    assert st.axes["closing_speed"] == AxisSettings(min=0.0, max=0.5, tol=0.001)
    with pytest.raises(ValueError, match=r"tol: must be > 0, got 0.0"):
        AxisSettings(min=0.0, max=1.0, tol=0.0)
    with pytest.raises(ValueError, match="max must exceed min"):
        AxisSettings(min=0.5, max=0.5, tol=0.1)


def test_settings_file_refuses_unknown_keys(tmp_path):
    text = (ROOT / "planner" / "analyses" / "studies.toml").read_text().replace("retries = 1", "retries = 1\nretires = 2")
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=r"s.toml: boundary.retires: unknown setting"):
        load_study_settings(f)


# -- the bracketing, on a plan function with a known boundary ------------------------------------
class Synthetic(ListRunner):
    """A runner solving up to ``edge`` [m/s] of closing speed, infeasible (axial load binding)
    above; the values listed in ``errors`` answer a timeout that many times; ``refuse`` answers
    invalid_request. ``probed`` lists the values planned."""

    def __init__(self, edge: float, errors: dict[float, int] | None = None, refuse: bool = False,
                 below: float = -1.0):
        super().__init__(self.answer)
        self.edge, self.errors, self.refuse, self.below = edge, dict(errors or {}), refuse, below
        self.probed: list[float] = []

    def answer(self, requests):
        out = []
        for r in requests:
            v = axis_value(r, "closing_speed")
            self.probed.append(v)
            key = round(v, 9)
            if self.refuse:
                out.append({"status": "error", "id": r.get("id"),
                            "error": {"code": "invalid_request", "field": "payload.mass", "message": "negative"}})
            elif self.errors.get(key, 0) > 0:
                self.errors[key] -= 1
                out.append({"status": "error", "error": {"code": "timeout", "field": None,
                                                         "message": "the wall-clock budget ran out"}})
            elif self.below < v <= self.edge:
                out.append({"status": "solved", "id": r.get("id")})
            else:
                out.append({"status": "infeasible", "id": r.get("id"),
                            "reason": "Ipopt: Infeasible_Problem_Detected; binding: interface axial load: "
                                      "3001.0 N (axial_max = 3000 N) at t = 0.5 s"})
        return out


def test_bracket_holds_the_known_boundary_to_tol_in_the_fewest_probes():
    fake = Synthetic(edge=0.2371)
    [row] = find_boundaries([case("a")], fake, lo=0.0, hi=0.5, tol=0.001, progress=False)
    lo, hi = row.bracket
    assert row.status == "bracketed" and lo <= 0.2371 < hi and hi - lo <= 0.001
    assert row.max_value == lo and row.binding == "axial"
    assert axis_value(row.lo_request, "closing_speed") == lo and axis_value(row.hi_request, "closing_speed") == hi
    # Both ends, then halvings of 0.5 down to <= 0.001: ceil(log2(500)) = 9.
    assert len(fake.probed) == 2 + 9 == row.probes
    assert row.lo_request["id"].startswith("a@closing_speed=")


def test_cases_run_in_parallel_rounds_one_probe_each():
    fake = Synthetic(edge=0.3)
    rows = find_boundaries([case(f"c{k}") for k in range(4)], fake, lo=0.0, hi=0.5, tol=0.01, progress=False)
    assert all(r.status == "bracketed" for r in rows)
    rounds = fake.calls  # requests per call of the runner
    assert rounds[0] == 8 and set(rounds[1:]) == {4}  # both ends of each case first, then one probe per case


def test_an_error_is_retried_once_then_the_case_is_undetermined():
    # 0.25 (the first midpoint) fails once: retried, the bracket is the same.
    fake = Synthetic(edge=0.2371, errors={0.25: 1})
    [row] = find_boundaries([case()], fake, lo=0.0, hi=0.5, tol=0.001, progress=False)
    assert row.status == "bracketed" and row.bracket[0] <= 0.2371 < row.bracket[1]
    assert fake.probed.count(0.25) == 2
    # Failing twice: undetermined with the reason, no maximum claimed, never guessed.
    fake = Synthetic(edge=0.2371, errors={0.25: 2})
    [row] = find_boundaries([case()], fake, lo=0.0, hi=0.5, tol=0.001, progress=False)
    assert row.status == "undetermined" and row.max_value is None
    assert "closing_speed = 0.25 failed 2 times" in row.reason and "timeout" in row.reason
    assert fake.probed.count(0.25) == 2 and len(fake.probed) == 4


def test_ends_of_the_range_say_so():
    [row] = find_boundaries([case()], Synthetic(edge=1.0), lo=0.0, hi=0.5, tol=0.001, progress=False)
    assert row.status == "solved_at_max" and row.max_value == 0.5 and row.bracket == (0.5, None)
    [row] = find_boundaries([case()], Synthetic(edge=0.01), lo=0.05, hi=0.5, tol=0.001, progress=False)
    assert row.status == "infeasible_at_min" and row.max_value is None and row.bracket == (None, 0.05)
    assert row.binding == "axial" and row.hi_request is not None
    # Infeasible at min yet solved at max: said, not bisected.
    [row] = find_boundaries([case()], Synthetic(edge=1.0, below=0.1), lo=0.05, hi=0.5, tol=0.001, progress=False)
    assert row.status == "infeasible_at_min" and "not monotone" in row.reason


def test_refused_and_unreadable_cases_are_invalid_rows():
    [row] = find_boundaries([case()], Synthetic(edge=0.2, refuse=True), tol=0.01, progress=False)
    assert row.status == "invalid" and "invalid_request [field payload.mass]" in row.reason
    bad = Case(name="bad", source="x", text="[1, 2]", request=None)
    nostart = Case(name="ns", source="x", text="{}", request={"kind": "capture"})
    fake = Synthetic(edge=0.2)
    rows = find_boundaries([bad, nostart], fake, tol=0.01, progress=False)
    assert [r.status for r in rows] == ["invalid", "invalid"] and fake.probed == []
    assert "start" in rows[1].reason
    assert set(r.status for r in rows) <= set(ROW_STATUSES)


def test_a_rerun_reuses_the_probes_kept(tmp_path):
    fake = Synthetic(edge=0.2371)
    first = find_boundaries([case()], fake, tol=0.001, cache=tmp_path / "probes", progress=False)
    n = len(fake.probed)
    again = find_boundaries([case()], fake, tol=0.001, cache=tmp_path / "probes", progress=False)
    assert len(fake.probed) == n and again[0].bracket == first[0].bracket and again[0].probes == 0
    # The case's own closing speed is the axis: the same probes, all reused.
    find_boundaries([case(closing_speed=0.3)], fake, tol=0.001, cache=tmp_path / "probes", progress=False)
    assert len(fake.probed) == n
    # A case that differs otherwise is not served from the cache.
    other = find_boundaries([case(payload_mass=5000)], fake, tol=0.001, cache=tmp_path / "probes", progress=False)
    assert other[0].probes == 11


def test_each_probe_is_kept_as_its_reply_comes(tmp_path):
    """A round interrupted after its first reply keeps that probe; the rerun plans only the other."""
    class Interrupted(Synthetic):
        def __call__(self, requests):
            yield 0, self.answer(requests)[0]
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        find_boundaries([case()], Interrupted(edge=0.2371), tol=0.001, cache=tmp_path / "probes", progress=False)
    assert len(list((tmp_path / "probes").glob("*.json"))) == 1
    again = Synthetic(edge=0.2371)
    [row] = find_boundaries([case()], again, tol=0.001, cache=tmp_path / "probes", progress=False)
    assert again.calls[0] == 1 and again.probed[0] == 0.5  # the lower end (0.0) was kept
    assert row.status == "bracketed" and row.probes == 2 + 9 - 1


# -- the real planner, checked independently ------------------------------------------------------
def plan_many_inline() -> ListRunner:
    """The real planner in this process, one request after the other."""
    return ListRunner(lambda requests: [plan_request(r) for r in requests])


def start_input_speed(request: dict) -> float:
    """Peak input-link speed at the start state [rad/s], from the numpy reference kinematics."""
    q, w = np.array(request["start"]["pose"]), np.array(request["start"]["velocity"])
    return float(np.max(np.abs(ref.leg_matrix(MECH, q) @ w / MECH.lam)))


def fly(reply: dict, request: dict) -> np.ndarray:
    """The plan flown on the independent plant under the reply's torques (linear between
    samples); the state at the end (12,)."""
    payload = ref.payload_from_vector(models.payload_from_request(request.get("payload")))
    P = plant_mod.Plant(MECH, payload, rtol=1e-8, atol=1e-10)  # ample for a 0.5 mm check
    t, tau = np.asarray(reply["t"]), np.asarray(reply["tau"])
    x0 = np.concatenate([request["start"]["pose"], request["start"]["velocity"]])
    law = lambda s: np.array([np.interp(s, t, tau[:, j]) for j in range(6)])  # noqa: E731
    return P.fly(x0, law, 0.0, float(t[-1]))


@pytest.mark.slow
def test_speed_bound_boundary_of_a_25t_vehicle_4deg_misaligned_checked_independently():
    """The analyst's question: up to what closing speed is a 25 t vehicle arriving 4 deg
    misaligned captured, and which limit stops it? (On the default unit the input-link speed
    at latching binds: the ring must follow the vehicle at first.)"""
    tol = 0.002
    c = case("v25", misalignment=(0.0, TILT, TILT), payload_mass=25000, grid={"intervals": 12})
    [row] = find_boundaries([c], plan_many_inline(), lo=0.1, hi=0.3, tol=tol, progress=False)
    lo, hi = row.bracket
    assert row.status == "bracketed" and 0 < hi - lo <= tol * (1 + 1e-9)
    assert row.binding == "speed"
    # Independent: the reference kinematics put the start's input speed on either side of the limit.
    assert start_input_speed(row.lo_request) <= PARAMS.alpha_dot_max < start_input_speed(row.hi_request)
    # The lower end passes the re-check from the reply alone and flies on the independent plant.
    assert row.lo_reply["status"] == "solved" and check_reply(row.lo_reply)["passed"]
    x_end = fly(row.lo_reply, row.lo_request)
    assert np.linalg.norm(x_end[0:3] - np.asarray(row.lo_reply["pose"][-1][0:3])) <= 0.5e-3
    assert np.max(np.abs(x_end[6:12])) <= 5e-3  # brought to rest (m/s, rad/s), up to the 0.5 mm drift
    # The upper end, planned again with another transcription and a finer mesh: infeasible, same limit.
    for grid in ({"method": "legendre-gauss-radau", "intervals": 12}, {"intervals": 24}):
        again = plan_request({**copy.deepcopy(row.hi_request), "grid": grid})
        assert again["status"] == "infeasible" and binding_limit(again["reason"])[0] == "speed", grid


@pytest.mark.slow
def test_nlp_bound_boundary_checked_with_lgr_and_a_finer_mesh():
    """A unit with half the axial load capacity: the boundary is an NLP infeasibility inside the
    capture (not a check at the start); the upper end is infeasible for Legendre-Gauss-Radau and
    for twice the intervals too, naming the same limit; the lower end keeps the reduced axial
    capacity by the reference's own interface loads."""
    tol = 0.03  # coarse: probes near the boundary are the slowest solves
    c = case("ax", misalignment=(0.0, TILT, TILT), payload_mass=25000, grid={"intervals": 12},
             model={"axial_max": 1500.0})
    [row] = find_boundaries([c], plan_many_inline(), lo=0.1, hi=0.3, tol=tol, progress=False)
    lo, hi = row.bracket
    assert row.status == "bracketed" and hi - lo <= tol, row.reason
    assert "Infeasible_Problem_Detected" in row.hi_reply["reason"]
    assert row.binding in {lim.name for lim in LIMITS}
    assert check_reply(row.lo_reply)["passed"]
    # Interface axial load along the lower end's plan, recomputed by the reference from its samples.
    rep = row.lo_reply
    t, pose, vel = (np.asarray(rep[k]) for k in ("t", "pose", "velocity"))
    wdot = np.gradient(vel, t, axis=0, edge_order=2)
    payload = ref.payload_from_vector(models.payload_from_request(row.lo_request["payload"]))
    axial = max(abs(ref.interface_load(MECH, q, w, wd, payload)[0][0]) for q, w, wd in zip(pose, vel, wdot))
    assert axial <= 1500.0 * 1.02  # finite-difference twist rates: 2 %, as in test_feasibility
    for grid in ({"method": "legendre-gauss-radau", "intervals": 12}, {"intervals": 24}):
        again = plan_request({**copy.deepcopy(row.hi_request), "grid": grid})
        assert again["status"] == "infeasible" and binding_limit(again["reason"])[0] == row.binding, grid


# -- files and the command line -------------------------------------------------------------------
def test_boundary_file_keeps_end_requests_and_reply_files(tmp_path):
    fake = Synthetic(edge=0.2371)
    rows = find_boundaries([case("a")], fake, tol=0.001, progress=False)
    rows = [r.__class__(**{**r.__dict__, "lo_reply": {"status": "solved", "id": "x", "t": [0.0, 1.0]},
                           "hi_reply": {"status": "infeasible", "id": "y", "reason": "r"}}) for r in rows]
    p = write_boundaries(rows, tmp_path / "out.json")
    doc = read_boundaries(p)
    [r] = doc["rows"]
    assert doc["axis"] == "closing_speed" and doc["unit"] == "m/s"
    assert r["max_closing_speed"] == r["bracket"][0] and r["lo_request"] == rows[0].lo_request
    assert read_reply(tmp_path / r["lo_reply_file"])["id"] == "x"
    assert read_reply(tmp_path / r["hi_reply_file"])["status"] == "infeasible"
    with pytest.raises(ValueError, match="not a boundary file"):
        (tmp_path / "x.json").write_text("{}")
        read_boundaries(tmp_path / "x.json")


@pytest.mark.slow
def test_cli_boundary_end_to_end_with_check_and_plan_on_the_ends(tmp_path):
    c = contact_request(0.1, misalignment=(0.0, TILT, TILT), payload_mass=25000, grid={"intervals": 10})
    cases = write_cases([{**c, "id": "v25"}], tmp_path / "cases.jsonl")
    out = tmp_path / "b.json"
    args = ["boundary", cases, "-o", out, "--jobs", "1", "--min", "0.1", "--max", "0.3", "--tol", "0.01",
            "--plot", tmp_path / "b.png"]
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    [row] = read_boundaries(out)["rows"]
    assert row["status"] == "bracketed" and row["binding"] == "speed"
    assert row["bracket"][1] - row["bracket"][0] <= 0.01 and (tmp_path / "b.png").stat().st_size > 10_000
    # The lower end re-verifies alone; the upper end's request re-plans infeasible (exit 3).
    assert run_cli("check", tmp_path / row["lo_reply_file"]).returncode == 0
    (tmp_path / "hi.json").write_text(json.dumps(row["hi_request"]))
    assert run_cli("plan", tmp_path / "hi.json").returncode == 3
    # A rerun plans nothing: every probe is reused.
    r2 = run_cli(*args)
    assert r2.returncode == 0 and "round 1: 0 planned, 2 reused" in r2.stderr
    assert read_boundaries(out)["rows"][0]["bracket"] == row["bracket"]


@pytest.mark.slow
def test_cli_boundary_refuses_flags_of_the_other_runner(tmp_path):
    f = write_cases([contact_request(0.1)], tmp_path / "c.jsonl")
    r = run_cli("boundary", f, "-o", tmp_path / "b.json", "--via", "zenoh", "--jobs", "2")
    assert r.returncode == 2 and "--jobs needs --via local" in r.stderr
    r = run_cli("boundary", f, "-o", tmp_path / "b.json", "--wait", "3")
    assert r.returncode == 2 and "--wait needs --via zenoh" in r.stderr
    r = run_cli("boundary", f, "-o", tmp_path / "b.csv")
    assert r.returncode == 2 and "unknown format" in r.stderr
    r = run_cli("boundary", f, "-o", tmp_path / "b.json", "--min", "0.4", "--max", "0.3")
    assert r.returncode == 2 and "max must exceed min" in r.stderr


@pytest.mark.parametrize("command,units", [("boundary", ("[m/s]", "[rad/s]")), ("montecarlo", ("[s]",))])
def test_study_commands_have_help_with_units_and_exit_codes(command, units):
    r = run_cli(command, "--help")
    assert r.returncode == 0 and "exit codes:" in r.stdout and f"usage: dockplan {command}" in r.stdout
    assert all(u in r.stdout for u in units)


_INTERRUPTIBLE = """
import json, signal, sys
sys.path[:0] = [{root!r}]
from planner.analyses.cases import load_cases
from planner.analyses.boundary import find_boundaries
from service.batch import LocalPlanMany
from service.testing import fake_plan
try:
    with LocalPlanMany(2, plan=fake_plan) as pm:
        rows = find_boundaries(load_cases({cases!r}), pm, tol=0.01, cache={cache!r}, progress=False)
except KeyboardInterrupt:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print("INTERRUPTED", flush=True)
    sys.exit(130)
print("DONE", flush=True)
"""


@pytest.mark.slow
def test_ctrl_c_stops_the_workers_and_a_rerun_reuses_the_probes_done(tmp_path, fake_log):
    """SIGINT to the process group while a worker hangs in a probe (service.testing.fake_plan:
    an id "hang#..." hangs, any other is solved): the run stops without a traceback, no worker
    survives, the probes done are kept and a rerun plans only what is missing."""
    from service.batch import LocalPlanMany
    from service.testing import fake_plan

    ok, hang = contact_request(0.1, id="ok#1"), contact_request(0.1, id="hang#1")
    f = write_cases([ok, hang], tmp_path / "cases.jsonl")
    cache = tmp_path / "probes"
    script = _INTERRUPTIBLE.format(root=str(ROOT), cases=str(f), cache=str(cache))
    # Round 1: four probes on two workers; the ok case's two are answered, then both hang.
    code, stdout, stderr = interrupt([sys.executable, "-c", script],
                                     lambda: sum(c.startswith("hang") for c in fake_calls(fake_log)) == 2,
                                     "both workers inside a hung probe")
    assert code == 130 and stdout.split() == ["INTERRUPTED"], stderr
    assert "Traceback" not in stderr
    pids = fake_pids(fake_log)
    assert len(pids) == 2 and not any(alive(p) for p in pids)
    assert len(list(cache.glob("*.json"))) == 2  # the ok case's two ends
    # Rerun: the ok case is served from the kept probes; the hung one times out twice per end
    # (kill_after) and is reported undetermined, not guessed.
    fake_log.unlink()
    with LocalPlanMany(2, plan=fake_plan, kill_after=1.0) as pm:
        rows = find_boundaries(load_cases(f), pm, tol=0.01, cache=cache, progress=False)
    assert [r.status for r in rows] == ["solved_at_max", "undetermined"]
    assert rows[0].probes == 0 and all(c.startswith("hang") for c in fake_calls(fake_log))
    assert "timeout" in rows[1].reason


@pytest.mark.slow
def test_largest_separation_speed_of_a_12t_push_off_checked_independently():
    """The push-off's question: the largest separation speed a 12 t vehicle can be given from the
    retracted pose (its default push horizon). The bracket holds to tol; the lower end passes the
    re-check from the reply alone and its release speed is within the energy the stroke allows
    (1/2 m v^2 <= axial_max x stroke to full extension); the upper end is infeasible for
    Legendre-Gauss-Radau too."""
    from planner.problem import x_max_coaxial

    example = json.loads((ROOT / "planner" / "examples" / "separate.json").read_text())
    example["grid"] = {"intervals": 12}
    c = Case(name="sep", source="test", text=json.dumps(example), request=example)
    tol = 0.01
    [row] = find_boundaries([c], plan_many_inline(), axis="separation_speed", lo=0.05, hi=1.0, tol=tol, progress=False)
    lo, hi = row.bracket
    assert row.status == "bracketed" and 0 < hi - lo <= tol * (1 + 1e-9), row.reason
    assert axis_value(row.lo_request, "separation_speed") == pytest.approx(lo)
    rep = row.lo_reply
    assert rep["status"] == "solved" and check_reply(rep)["passed"]
    m = example["payload"]["mass"]
    stroke = x_max_coaxial(PARAMS) - example["start"]["pose"][0]
    assert 0.5 * m * rep["release"]["velocity"][0] ** 2 <= PARAMS.axial_max * stroke
    assert rep["release"]["velocity"][0] == pytest.approx(lo, abs=1e-6)
    again = plan_request({**copy.deepcopy(row.hi_request), "grid": {"method": "legendre-gauss-radau", "intervals": 12}})
    assert again["status"] == "infeasible"
