"""The limit registry (planner/limits.py); the settings object is tested in tests/test_settings.py.

The registry is checked against independent computations: its scaled NLP expressions against
its own numeric checks on the same state (two separate formulations: CasADi SX expressions of
models.dynamics vs the model's numeric functions with the twist rate from the forward
dynamics), its coverage of the request's switches and of the reply, and its behaviour for
limits so large that their square overflows.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import models
from planner import contact_request, parse, plan_request
from planner import limits as L
from planner.config import default_settings
from planner.problem import CONSTRAINTS
from planner.collocation import point_function
from planner.verify import limit_report


def test_the_registry_covers_every_switch_and_the_path_vector():
    assert {lim.switch for lim in L.LIMITS} == set(CONSTRAINTS)
    keys = [c["key"] for c in L.table()]
    assert len(keys) == len(set(keys))
    assert set(keys) == {"torque", "torque_rate", "speed", "stroke_min", "stroke_max", "cone_base", "cone_ring",
                         "singularity", "axial", "lateral", "bending", "torsion"}
    _, path = point_function(models.default(), default_settings())
    assert path.size1_out(0) == L.N_PATH == sum(s.stop - s.start for s in L.path_layout().values())


def test_nlp_expressions_agree_with_the_numeric_checks(states):
    """At seeded states, each scaled path expression (SX, twist rate a given) against the
    verification's check of the same limit (numeric, twist rate from the forward dynamics
    under the inverse-dynamics torque of a): round-off apart (1e-7 relative)."""
    p = models.default()
    m = models.Model(p)
    _, path = point_function(p, default_settings())
    sl = L.path_layout()
    for q, w, wd, pl in states:
        x = np.concatenate([q, w])
        tau = m.inverse_dynamics_pose(q, w, wd, payload=pl)
        g = np.array(path(x, wd, pl)).ravel()
        rep = limit_report(p, x[None, :], tau[None, :], pl, frozenset(CONSTRAINTS), np.zeros(1))
        worst = {k: v["value"] for k, v in rep["worst"].items()}
        expect = {
            "torque": np.abs(tau).max(),
            "speed": np.abs(g[sl["speed"]]).max() * p.alpha_dot_max,
            "stroke_min": g[sl["stroke"]].min(), "stroke_max": g[sl["stroke"]].max(),
            "cone_base": math.acos(g[sl["cone_base"]].min()), "cone_ring": math.acos(g[sl["cone_ring"]].min()),
            "singularity": g[sl["singularity"]][0],
            "axial": abs(g[sl["axial"]][0]) * p.axial_max, "lateral": math.sqrt(g[sl["lateral"]][0]) * p.lateral_max,
            "bending": math.sqrt(g[sl["bending"]][0]) * p.bending_max, "torsion": abs(g[sl["torsion"]][0]) * p.torsion_max,
        }
        for k, v in expect.items():
            assert worst[k] == pytest.approx(v, rel=1e-7, abs=1e-9), k


def test_disabled_limits_are_free_and_enabled_ones_tightened():
    """Tightened by the interpolation margin and the limit's own loop back-off (a fraction of
    alpha_dot_max for the speed, metres at either stop for the stroke); hard without margins."""
    p = models.default()
    ms = default_settings()["margins"]
    m, b = ms["limit"], ms["speed"]
    assert b > 0 and ms["stroke"] > 0
    lb, ub = L.path_bounds(p, frozenset({"speed"}), default_settings()["margins"])
    sp = L.path_layout()["speed"]
    assert np.all(ub[sp] == pytest.approx(1 - m - b, rel=1e-15)) and np.all(lb[sp] == pytest.approx(-(1 - m - b)))
    st = L.path_layout()["stroke"]
    lb2, ub2 = L.path_bounds(p, frozenset({"stroke"}), ms)
    span = p.L_max - p.L_min
    assert np.allclose(lb2[st], p.L_min + m * span + ms["stroke"], rtol=0, atol=1e-15)
    assert np.allclose(ub2[st], p.L_max - m * span - ms["stroke"], rtol=0, atol=1e-15)
    hl, hu = L.path_bounds(p, frozenset({"stroke"}), None)
    assert np.all(hl[st] == p.L_min) and np.all(hu[st] == p.L_max)
    assert L.knot_bound(p, frozenset({"torque"}), ms) == pytest.approx(p.tau_max * (1 - m - ms["torque"]))
    assert L.knot_bound(p, frozenset({"torque"}), None) == p.tau_max
    assert L.knot_bound(p, frozenset({"speed"}), ms) == math.inf
    rest = np.ones(L.N_PATH, dtype=bool)
    rest[sp] = False
    assert np.all(np.isinf(lb[rest])) and np.all(np.isinf(ub[rest]))


@pytest.mark.slow
def test_huge_limits_do_not_overflow():
    """lateral_max, bending_max >= 1e160: their square overflows a double. The constraint is
    scaled before squaring: finite values and bounds, and a capture plans as without the limit."""
    big = {"lateral_max": 1e200, "bending_max": 1e300}
    p = models.default().replace(big)
    _, path = point_function(p, default_settings())
    x = np.concatenate([p.q_home, [0.01, 0.02, 0.0, 0.0, 0.001, 0.0]])
    pl = models.payload_vector(1000.0, None, [1.0, 0.2, 0.0])
    g = np.array(path(x, np.full(6, 0.1), pl)).ravel()
    assert np.all(np.isfinite(g))
    sl = L.path_layout()
    assert 0 <= g[sl["lateral"]][0] <= 1e-300  # (|F| / 1e200)^2 of loads of a few N
    reply = plan_request(contact_request(0.08, (0.05, 0.02), payload_mass=12000.0, model=big, id="big"))
    assert reply["status"] == "solved", (reply.get("reason"), reply.get("error"))
    assert reply["verification"]["passed"] and reply["limits"]["lateral_max"] == 1e200


def test_reply_limits_and_peaks_come_from_the_registry():
    reply = plan_request(contact_request(0.08, (0.05, 0.02), payload_mass=12000.0, id="peaks"))
    assert reply["status"] == "solved"
    p = models.default()
    assert reply["limits"] == {k: getattr(p, k) for k in (
        "tau_max", "tau_dot_max", "alpha_dot_max", "L_min", "L_max", "cone", "axial_max", "lateral_max", "bending_max",
        "torsion_max", "singularity_margin")}
    tau, il = np.abs(reply["tau"]), np.abs(reply["interface_load"])
    assert reply["peaks"]["tau"] == [float(f"{v:.6g}") for v in tau.max(axis=0)]  # a diagnostic: 6 significant digits (service/API.md)
    assert reply["peaks"]["alpha_dot"] == [float(f"{v:.6g}") for v in np.abs(reply["alpha_dot"]).max(axis=0)]
    assert reply["peaks"]["interface"] == dict(zip(("axial", "lateral", "bending", "torsion"), [float(f"{v:.6g}") for v in il.max(axis=0)]))
    for row in L.table():  # every listed peak can be read from the reply, with its parameter
        assert row["parameter"] in reply["limits"] and row["key"] in reply["verification"]["limit_violations"]
        if row["peak"] is not None:
            node = reply["peaks"]
            for k in row["peak"]:
                node = node[k]
            assert np.max(node) > 0


def test_request_switch_off_frees_its_limits():
    """constraints {interface: false}: the interface checks are neither imposed nor reported."""
    req = parse(dict(contact_request(0.08, payload_mass=12000.0), constraints={"interface": False}))
    assert "interface" not in req.problem.constraints
    reply = plan_request(dict(contact_request(0.08, payload_mass=12000.0), constraints={"interface": False}))
    assert reply["status"] == "solved"
    assert not {"axial", "lateral", "bending", "torsion"} & set(reply["verification"]["limit_violations"])


def test_within_limits_flags_each_limit_and_names_every_violation_with_its_unit():
    """One sample of hand-made quantities against the default parameters: which limits hold follows
    from the numbers alone (each value is a parameter plus or minus a margin), and each violation
    is one line, leg by leg, the value and the bound in the check's unit."""
    p = models.default()
    S = {"L": np.array([[p.L_min - 0.01, 0.6, 0.6, 0.6, 0.6, p.L_max + 0.02]]),
         "cone_base": np.full((1, 6), 0.1), "cone_ring": np.array([[0.1, 0.1, p.cone + 0.05, 0.1, 0.1, 0.1]]),
         "det": np.array([p.singularity_margin / 2]), "alpha_dot": np.full((1, 6), p.alpha_dot_max / 2),
         "tau": np.array([[0.0, 0.0, 0.0, 0.0, -1.5 * p.tau_max, 0.0]]),
         "interface": np.array([[2 * p.axial_max, 0.0, 0.0, -1.1 * p.torsion_max]])}
    flags, lines = L.within_limits(S, p, frozenset({"stroke", "cone", "singularity", "speed", "torque", "interface"}))
    assert flags == {"torque": False, "speed": True, "stroke": False, "cone": False, "singularity": False,
                     "axial": False, "lateral": True, "bending": True, "torsion": False}
    assert lines == [
        f"torque: leg 5 |tau| {1.5 * p.tau_max:.4g} N m above {p.tau_max:g} N m",
        f"stroke: leg 1 length {p.L_min - 0.01:.4g} m below {p.L_min:g} m",
        f"stroke: leg 6 length {p.L_max + 0.02:.4g} m above {p.L_max:g} m",
        f"cone: leg 3 joint angle at the ring {p.cone + 0.05:.4g} rad above {p.cone:g} rad",
        f"singularity: det(A)/det(A at home) {p.singularity_margin / 2:.4g} below singularity_margin "
        f"{p.singularity_margin:g}",
        f"axial: {2 * p.axial_max:.4g} N above axial_max {p.axial_max:g} N",
        f"torsion: {1.1 * p.torsion_max:.4g} N m above torsion_max {p.torsion_max:g} N m"]
    # A pose alone: the limits of the rates are not checked, nor flagged.
    flags, _ = L.within_limits(S, p, frozenset({"stroke", "cone", "singularity"}))
    assert flags == {"stroke": False, "cone": False, "singularity": False}
