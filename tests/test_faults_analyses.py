"""Failed drives in the analyses: ``--faults`` lists, the fault cases of ``boundary`` and
``envelope``, the failed drive drawn by ``montecarlo``, and their refusals.

Independent computations: the locked leg's input rate of a start kept still, from the numpy
reference model (tests/reference.py: no CasADi, no planner code); the study digest of a study
without faults, by the formula main used before faults existed; the per-mode capture counts of
a report, counted here from the samples; the binding limit of a faulted reason, against the
registry's own message of that limit. The one end-to-end boundary uses a stand-in planner whose
answers are known exactly (feasible below a given closing speed).
"""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

import cli
import models
import reference as ref
from planner import limits
from planner.analyses import boundary, envelope, montecarlo
from planner.analyses.cases import Case
from planner.analyses.faults import FAULT_SEPARATOR, fault_name, parse_faults, single_faults, with_faults
from planner.analyses.studies import study_settings
from planner.bench import cases
from planner.contact import contact_request
from runners import ListRunner

EXAMPLES = Path(__file__).parents[1] / "planner" / "examples"
MODES = ("weak", "free", "shorted", "locked")


def capture(**extra) -> dict:
    return dict(cases()["capture"], id="idss", **extra)


def locked_rate(request: dict, leg: int) -> float:
    """The input-link rate [rad/s] of ``leg`` at the request's start, by the reference model."""
    mech = ref.Mechanism.from_mapping(models.default().to_dict())
    return float(ref.input_rates(mech, request["start"]["pose"], request["start"]["velocity"])[leg - 1])


# -- the lists ----------------------------------------------------------------------------------
def test_single_is_every_leg_and_mode_with_the_settings_scale():
    sets = parse_faults("single")
    assert sets == single_faults()
    assert [(s[0]["leg"], s[0]["mode"]) for s in sets] == [(leg, m) for leg in range(1, 7) for m in MODES]
    assert all(s[0]["torque_scale"] == study_settings().weak_scale for s in sets if s[0]["mode"] == "weak")
    assert parse_faults("2:free,5:weak:0.25") == [[{"leg": 2, "mode": "free"},
                                                   {"leg": 5, "mode": "weak", "torque_scale": 0.25}]]
    assert parse_faults("4:weak")[0][0]["torque_scale"] == study_settings().weak_scale
    assert fault_name(parse_faults("5:weak:0.25,2:free")[0]) == "leg2-free+leg5-weak0.25"


BAD = [("0:free", "leg 0"), ("7:free", "leg 7"), ("x:free", "not an integer"), ("2:jammed", "unknown mode 'jammed'"),
       ("2:weak:1.5", "must lie in (0, 1)"), ("2:weak:0", "must lie in (0, 1)"), ("2:free:0.5", "weak drive only"),
       ("2:free,2:locked", "leg 2 already has a fault"), ("", "give 'single'"), ("2", "not LEG:MODE")]


@pytest.mark.parametrize("text,match", BAD, ids=[f"bad{i}" for i in range(len(BAD))])
def test_a_bad_list_is_refused_naming_the_option(text, match, tmp_path, capsys):
    with pytest.raises(ValueError, match=f"--faults: .*{match}".replace("(", r"\(").replace(")", r"\)")):
        parse_faults(text)
    cases_file = tmp_path / "c.jsonl"
    cases_file.write_text(json.dumps(capture()) + "\n")
    for argv in (["boundary", str(cases_file), "-o", str(tmp_path / "b.json")],
                 ["envelope", "-o", str(tmp_path / "e.jsonl")]):
        assert cli.main([*argv, "--faults", text]) == 2
        err = capsys.readouterr().err
        assert "--faults" in err and match.split()[0] in err and "Traceback" not in err


# -- requests with faults -------------------------------------------------------------------------
def test_a_locked_leg_starts_still_and_the_others_keep_the_contact():
    r = capture()
    assert abs(locked_rate(r, 2)) > 1.0  # rad/s: the contact moves leg 2 (refused with it locked)
    locked = with_faults(r, [{"leg": 2, "mode": "locked"}])
    assert abs(locked_rate(locked, 2)) < 1e-9
    assert locked["faults"] == [{"leg": 2, "mode": "locked"}] and "faults" not in r
    free = with_faults(r, [{"leg": 2, "mode": "free"}])
    assert free["start"] == r["start"]  # only a lock changes the start
    assert "faults" not in with_faults(free, [])


def test_fault_cases_are_the_healthy_case_then_each_set():
    c = Case(name="idss", source="x", text="", request=capture())
    out = boundary.fault_cases([c, Case(name="raw", source="y", text="not json", request=None)], single_faults())
    assert len(out) == 1 + 24 + 1
    assert out[0].name == f"idss{FAULT_SEPARATOR}healthy" and "faults" not in out[0].request
    assert out[3].name == f"idss{FAULT_SEPARATOR}leg1-shorted" and out[3].request["id"] == out[3].name
    assert out[-1].request is None
    for o in out[1:-1]:
        assert json.loads(o.text) == o.request


def test_a_faulted_reason_names_the_limit_behind_the_fault():
    lim = next(x for x in limits.LIMITS if x.name == "speed")
    message = lim.message(models.default(), 0.5, 3, 0.1)
    name, _ = boundary.binding_limit(f"Ipopt: Infeasible; binding: with leg 1 free, {message}")
    assert name == "speed" == boundary.binding_limit(f"binding: {message}")[0]
    many = "leg 1 free, leg 2 shorted and leg 3 locked"  # the planner's words for three faults, commas inside
    assert boundary.binding_limit(f"binding: with {many}, {message}; with {many}, horizon: fixed")[0] == "speed"


def test_a_boundary_with_faults_brackets_each_case_and_tabulates_them(tmp_path):
    """A stand-in planner: captured below a closing speed that depends on the fault (the healthy
    0.2 m/s, a free leg 2 0.1 m/s, a locked leg 2 0.15 m/s, refused when its start moves it, as
    the planner does: every probe's start keeps it still); the rows, their table and the file
    follow from those alone."""
    limit = {"healthy": 0.2, "leg2-free": 0.1, "leg2-locked": 0.15}

    def plan(requests):
        out = []
        for r in requests:
            faults = r.get("faults") or []
            if any(f["mode"] == "locked" and abs(locked_rate(r, f["leg"])) > 1e-2 for f in faults):
                out.append({"status": "error", "error": {"code": "invalid_request", "field": "start.velocity",
                                                         "message": "a start that moves the locked leg"}})
                continue
            nominal = float(r["id"].rsplit("=", 1)[1])  # the probe's closing speed (a locked leg's start is projected)
            ok = nominal <= limit[fault_name(faults)]
            out.append({"status": "solved", "reason": None} if ok else
                       {"status": "infeasible", "reason": "binding: with leg 2 free, input-link speed limit: x"})
        return out

    cs = [Case(name="idss", source="x", text="", request=capture())]
    rng = boundary.axis_range("closing_speed", 0.0, 0.3, 0.01)
    study = boundary.run_boundaries(cs, ListRunner(plan), tmp_path / "b.json", rng,
                                    faults=parse_faults("2:free") + parse_faults("2:locked"), progress=False)
    rows = {r.name.split(FAULT_SEPARATOR)[1]: r for r in study.rows}
    for name, v in limit.items():
        assert rows[name].status == "bracketed" and rows[name].bracket[0] <= v < rows[name].bracket[1]
        assert rows[name].bracket[1] - rows[name].bracket[0] <= 0.01 + 1e-12
    assert rows["leg2-free"].faults == [{"leg": 2, "mode": "free"}] and rows["healthy"].faults is None
    text = study.write()
    assert f"healthy {rows['healthy'].max_value:.3f} speed" in text
    assert "leg  free" in text and f"2    {rows['leg2-free'].max_value:.3f} speed" in text
    doc = json.loads((tmp_path / "b.json").read_text())
    assert [r.get("faults") for r in doc["rows"]] == [None, [{"leg": 2, "mode": "free"}], [{"leg": 2, "mode": "locked"}]]


def test_the_envelope_gives_every_point_each_fault_set(tmp_path, capsys):
    sweep = envelope.EnvelopeSweep(closing_speed=(0.05, 0.1), lateral_offset=(0.0,), lateral_speed=(0.0,),
                                   tilt=(4.0,), roll=(0.0,), rate=(0.0,), payload_mass=(12000.0,))
    plain = envelope.envelope_cases(sweep, contact_request)
    sets = parse_faults("3:shorted") + parse_faults("2:locked")
    out = envelope.envelope_cases(sweep, contact_request, faults=sets)
    assert len(out) == len(plain) * len(sets)
    assert [r["id"] for r in out[:2]] == [f"{plain[0]['id']}{FAULT_SEPARATOR}leg3-shorted",
                                          f"{plain[0]['id']}{FAULT_SEPARATOR}leg2-locked"]
    assert abs(locked_rate(out[1], 2)) < 1e-9
    path = tmp_path / "e.jsonl"
    assert cli.main(["envelope", "-o", str(path), "--closing-speed", "0.05,0.1", "--lateral-offset", "0",
                     "--lateral-speed", "0", "--tilt", "4", "--roll", "0", "--rate", "0", "--payload-mass", "12000",
                     "--faults", "3:shorted"]) == 0
    capsys.readouterr()
    assert [json.loads(line)["faults"] for line in path.read_text().splitlines()] == [[{"leg": 3, "mode": "shorted"}]] * 2


# -- a drawn fault ------------------------------------------------------------------------------
def test_a_fault_draw_is_uniform_over_legs_then_weighted_over_modes():
    d = montecarlo.FaultDraw(probability=0.5, modes={"free": 3.0, "locked": 1.0}, torque_scale=0.5)
    assert d.pick(0.5) == [] and d.pick(0.99) == []  # u >= probability: healthy
    # u / p in [k/6, (k+1)/6) is leg k + 1; within it the first 3/4 free, the last 1/4 locked
    for k in range(6):
        assert d.pick(0.5 * (k + 0.7) / 6) == [{"leg": k + 1, "mode": "free"}]
        assert d.pick(0.5 * (k + 0.8) / 6) == [{"leg": k + 1, "mode": "locked"}]
    weak = montecarlo.FaultDraw(probability=1.0, modes={"weak": 1.0}, torque_scale=0.3)
    assert weak.pick(0.0) == [{"leg": 1, "mode": "weak", "torque_scale": 0.3}]


def test_the_faulted_example_draws_one_fault_per_sample_and_keeps_the_healthy_digest():
    healthy = montecarlo.load_study(EXAMPLES / "dispersion.toml")
    faulted = montecarlo.load_study(EXAMPLES / "dispersion_faults.toml")
    assert faulted.dispersions == healthy.dispersions and healthy.faults is None
    nominal = {k: v for k, v in faulted.nominal.items() if k != "id"}
    assert nominal == {k: v for k, v in healthy.nominal.items() if k != "id"}
    text = json.dumps({"nominal": healthy.nominal, "dispersions": [d.to_dict() for d in healthy.dispersions]},
                      sort_keys=True)  # main's digest, before faults existed
    assert healthy.digest == hashlib.sha1(text.encode()).hexdigest()[:16] != faulted.digest
    n = 64
    values = montecarlo.draw(faulted, n, seed=0)
    assert values.shape == (n, len(faulted.dispersions) + 1)
    requests = montecarlo.sample_requests(faulted, values)
    assert all(len(r["faults"]) == 1 for r in requests)
    legs = [r["faults"][0]["leg"] for r in requests]
    modes = [r["faults"][0]["mode"] for r in requests]
    # a scrambled Sobol design of 64 points: every leg and every mode drawn, none more than twice its share
    assert set(legs) == set(range(1, 7)) and max(legs.count(k) for k in range(1, 7)) <= 2 * n / 6
    assert set(modes) == set(MODES) and max(modes.count(m) for m in MODES) <= 2 * n / 4
    for r in requests:
        if r["faults"][0]["mode"] == "locked":
            assert abs(locked_rate(r, r["faults"][0]["leg"])) < 1e-9
    assert np.array_equal(montecarlo.draw(healthy, n, seed=0).shape, (n, len(healthy.dispersions)))


STUDY_BAD = [({"probability": 1.5, "modes": {"free": 1}}, "faults.probability"),
             ({"probability": 1.0, "modes": {"jammed": 1}}, "faults.modes.jammed"),
             ({"probability": 1.0, "modes": {"free": -1}}, "faults.modes.free"),
             ({"probability": 1.0, "modes": {"free": 0}}, "faults.modes"),
             ({"probability": 1.0, "modes": {"weak": 1}, "torque_scale": 1.0}, "faults.torque_scale"),
             ({"probability": 1.0}, "faults.modes"),
             ({"probability": 1.0, "modes": {"free": 1}, "leg": 2}, "faults.leg")]


@pytest.mark.parametrize("spec,field", STUDY_BAD, ids=[f"bad{i}" for i in range(len(STUDY_BAD))])
def test_a_bad_faults_table_is_refused_naming_its_key(spec, field, tmp_path, capsys):
    base = montecarlo.load_study(EXAMPLES / "dispersion.toml")
    data = {"nominal": base.nominal, "dispersions": {d.quantity: {k: v for k, v in d.to_dict().items()
                                                                  if k != "quantity"} for d in base.dispersions},
            "faults": spec}
    with pytest.raises(montecarlo.StudyError, match=field.replace(".", r"\.")):
        montecarlo.study_from_dict(data)
    path = tmp_path / "study.json"
    path.write_text(json.dumps(data))
    assert cli.main(["montecarlo", str(path), "-n", "2", "-o", str(tmp_path / "mc")]) == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err


def test_the_report_gives_the_capture_probability_per_mode():
    study = montecarlo.load_study(EXAMPLES / "dispersion_faults.toml")
    n = 32
    values = montecarlo.draw(study, n, seed=1)
    cs = montecarlo.sample_cases(study, values)
    rng = np.random.default_rng(0)
    replies = {c.name: {"status": "solved" if rng.random() < 0.7 else "infeasible", "reason": "binding: x"}
               for c in cs}
    report = montecarlo.dispersion_report(study, values, cs, replies, seed=1, sampler="sobol")
    by = report["by_fault"]
    for mode in MODES:
        mine = [c.name for c in cs if c.request["faults"][0]["mode"] == mode]
        k = sum(replies[name]["status"] == "solved" for name in mine)
        assert (by[mode]["n"], by[mode]["captured"], by[mode]["determined"]) == (len(mine), k, len(mine))
        lo, hi = montecarlo.wilson_interval(k, len(mine), 0.95)
        assert by[mode]["wilson"] == [lo, hi] and lo <= k / len(mine) <= hi
    assert "healthy" not in by  # probability 1: every sample has a failed drive
    assert sum(b["n"] for b in by.values()) == n
    text = montecarlo.format_report(report)
    assert all(f"{mode:<8} P = {by[mode]['probability']:.4f}" in text for mode in MODES)
    assert math.isclose(report["capture"]["probability"], sum(b["captured"] for b in by.values()) / n)
