"""Failed drives in the reply, its re-check, its summary and its figure.

Checked against independent computations: the published reply schema (planner/reply.schema.json)
for the reply's shape; the reply's own arrays (numpy maxima of ``tau``) for the summary's peaks;
the model's parameters (models/default.toml) for the bounds the summary and the figure name; the
re-check (planner.verify.check_reply) re-simulates the saved arrays with the echoed faults, so a
wrong or missing echo must fail it. The plans are the IDSS-corner capture of a 12 t vehicle (the
benchmark's) on 20 intervals, as in tests/test_faults.py.
"""
from __future__ import annotations

import copy
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest

import cli
import models
from planner import plan_request
from planner.bench import cases
from planner.problem import held_twist
from planner.reports import plot, summary
from planner.verify import check_reply

REPLY_SCHEMA = json.loads((Path(__file__).parents[1] / "planner" / "reply.schema.json").read_text())
INTERVALS = 20  # as tests/test_faults.py: every capture here passes verification without refinement
SHORTED, WEAK, LOCKED = 1, 5, 2  # the failed legs of the two plans
SCALE = 0.5  # the weak drive's torque_scale (one of two windings lost)


def capture(faults: list[dict], still: int | None = None) -> dict:
    """The benchmark's capture with ``faults``; ``still``: that leg's input rate removed from the
    start twist (a start a locked leg allows)."""
    r = dict(cases()["capture"], grid={"intervals": INTERVALS}, faults=faults)
    if still is not None:
        legs = np.zeros(6, bool)
        legs[still - 1] = True
        w = held_twist(models.default(), r["start"]["pose"], r["start"]["velocity"], legs)
        r["start"] = dict(r["start"], velocity=w.tolist())
    return r


@pytest.fixture(scope="module")
def shorted() -> dict:
    """A capture with leg 1 shorted and leg 5 weak, the faults given out of leg order."""
    reply = plan_request(capture([{"leg": WEAK, "mode": "weak", "torque_scale": SCALE},
                                  {"leg": SHORTED, "mode": "shorted"}]))
    assert reply["status"] == "solved", reply.get("reason") or reply.get("error")
    return reply


@pytest.fixture(scope="module")
def locked() -> dict:
    """A capture with leg 2 locked, from a start that keeps it still."""
    reply = plan_request(capture([{"leg": LOCKED, "mode": "locked"}], still=LOCKED))
    assert reply["status"] == "solved", reply.get("reason") or reply.get("error")
    return reply


def test_the_reply_echoes_the_faults_normalized_and_follows_the_schema(shorted, locked):
    assert shorted["faults"] == [{"leg": SHORTED, "mode": "shorted"},
                                 {"leg": WEAK, "mode": "weak", "torque_scale": SCALE}]  # sorted by leg
    assert locked["faults"] == [{"leg": LOCKED, "mode": "locked"}]
    for reply in (shorted, locked):
        jsonschema.validate(reply, REPLY_SCHEMA)
        assert set(reply["verification"]["faults"]) == {"torque_error", "lock_drift"}
    bad = dict(shorted, faults=[{"leg": 7, "mode": "free"}])
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, REPLY_SCHEMA)


def test_a_healthy_reply_has_no_faults_field():
    reply = plan_request(dict(cases()["capture"], grid={"intervals": INTERVALS}))
    assert reply["status"] == "solved" and "faults" not in reply


def test_a_faulted_reply_checks_alone_and_needs_its_echo(shorted, locked, tmp_path, capsys):
    """The echo is what the re-check re-simulates with: the reply passes alone; without its echo
    (six commanded drives) or with another mode for the shorted drive (free: zero torque where
    the law gave up to 3.6 N m) the same arrays fail."""
    for reply in (shorted, locked):
        v = check_reply(reply)
        assert v["passed"], v
        # the reply's diagnostics are rounded to 6 significant digits (service/API.md): 5e-6 relative
        assert v["faults"]["torque_error"] == pytest.approx(reply["verification"]["faults"]["torque_error"],
                                                            rel=5e-6, abs=1e-9)
    assert check_reply(locked)["worst"]["brake"]["leg"] == LOCKED
    no_echo = {k: v for k, v in shorted.items() if k != "faults"}
    assert not check_reply(no_echo)["passed"]
    other = copy.deepcopy(shorted)
    other["faults"][0]["mode"] = "free"
    assert not check_reply(other)["passed"]
    path = tmp_path / "shorted.json"
    path.write_text(json.dumps(shorted))
    assert cli.main(["check", str(path)]) == 0, capsys.readouterr().err
    capsys.readouterr()
    path.write_text(json.dumps(other))
    assert cli.main(["check", str(path)]) == 3
    capsys.readouterr()


@pytest.mark.parametrize("echo,field", [
    ([{"leg": 0, "mode": "free"}], "faults[0].leg"),
    ([{"leg": 7, "mode": "free"}], "faults[0].leg"),
    ([{"leg": 2, "mode": "broken"}], "faults[0].mode"),
    ([{"leg": 2, "mode": "weak", "torque_scale": 1.5}], "faults[0].torque_scale"),
    ([{"leg": 2, "mode": "free"}, {"leg": 2, "mode": "shorted"}], "faults[1].leg"),
], ids=["leg0", "leg7", "mode", "scale", "twice"])
def test_a_malformed_echo_is_refused_naming_it(shorted, tmp_path, capsys, echo, field):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(dict(shorted, faults=echo)))
    assert cli.main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert field in err and "Traceback" not in err


def test_the_summary_names_each_fault_and_its_bound(shorted, locked):
    p = models.default()
    peaks = np.abs(np.asarray(shorted["tau"])).max(axis=0)
    lines = summary.summarize_reply(shorted)
    (line,) = [ln for ln in lines if ln.startswith("faults")]
    weak_bound = SCALE * p.tau_max
    assert f"leg {SHORTED} shorted (back-EMF torque, peak {peaks[SHORTED - 1]:.3f} N m)" in line
    assert (f"leg {WEAK} weak (torque_scale {SCALE:g}, peak {peaks[WEAK - 1]:.3f}/{weak_bound:g} N m "
            f"({100 * peaks[WEAK - 1] / weak_bound:.0f} %))") in line
    (tau_line,) = [ln for ln in lines if ln.startswith("peak |tau|")]
    assert f"{peaks[SHORTED - 1]:.3f}[shorted]" in tau_line and f"{peaks[WEAK - 1]:.3f}[weak]" in tau_line
    commanded = max(peaks[j] for j in range(6) if j != SHORTED - 1)  # the shorted drive's torque is physics
    assert f"({100 * commanded / p.tau_max:.0f} % of the drives commanded)" in tau_line
    reaction = np.abs(np.asarray(locked["tau"])[:, LOCKED - 1]).max()
    (line,) = [ln for ln in summary.summarize_reply(locked) if ln.startswith("faults")]
    assert line.endswith(f"leg {LOCKED} locked (brake reaction {reaction:.3f}/{p.brake_torque:g} N m "
                         f"({100 * reaction / p.brake_torque:.0f} %))")
    assert summary.drive_limits(locked)[LOCKED - 1] == ("locked", p.brake_torque)
    healthy = {k: v for k, v in locked.items() if k != "faults"}
    assert not any(ln.startswith("faults") for ln in summary.summarize_reply(healthy))
    assert "[" not in next(ln for ln in summary.summarize_reply(healthy) if ln.startswith("peak |tau|"))


def test_the_figure_marks_the_failed_drive_and_its_brake(locked, shorted):
    pytest.importorskip("matplotlib")
    p = models.default()

    def torque_axes(fig):
        return next(ax for ax in fig.axes if ax.get_title() == "input-link torques and limit")

    ax = torque_axes(plot.plot_reply(locked))
    by_label = {ln.get_label(): ln for ln in ax.get_lines()}
    curve = by_label[f"leg {LOCKED} (locked)"]
    assert curve.get_linestyle() != by_label["leg 1"].get_linestyle()
    np.testing.assert_allclose(curve.get_ydata(), np.asarray(locked["tau"])[:, LOCKED - 1])
    brake = by_label[f"leg {LOCKED} brake_torque {p.brake_torque:g} N m"]
    assert set(brake.get_ydata()) == {p.brake_torque}
    assert {-p.brake_torque} in [set(ln.get_ydata()) for ln in ax.get_lines()]
    labels = {ln.get_label() for ln in torque_axes(plot.plot_reply(shorted)).get_lines()}
    assert {f"leg {SHORTED} (shorted)", f"leg {WEAK} (weak)", f"leg {WEAK} scaled tau_max {SCALE * p.tau_max:g} N m"} <= labels
