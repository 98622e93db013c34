"""The real-time levers keep the answers: Ipopt's KKT and warm-start options, the multipliers of
a previous plan, the compiled RK4 verification, the impulse precheck, background compilation.

Each lever is compared with the plain path in the same test: the default settings against
settings with the levers off (Ipopt's default options, CVODES verification, no multipliers),
on cases of the feasibility suite (tests/problems.py). The optima are the same local optimum
of the same NLP reached from different starts and stopped at Ipopt's tol = 1e-6 (scaled), so
they agree to about 1e-5 relative (8e-6 measured over the IDSS envelope); 1e-4 is allowed.
"""
from __future__ import annotations

import math
import shutil
import time

import casadi as ca
import numpy as np
import pytest

from helpers import DeferredCompiles
from planner import verify as ver
from planner.config import Settings, default_settings
from planner.request import parse
from planner.solve import Planner, precheck, warm_multipliers
from planner.jit import compiled, compiled_path, jit_mode
from problems import envelope_cases, outside_cases

OBJ_RTOL = 1e-4
LEVER_KEYS = ("mumps_permuting_scaling", "mumps_scaling", "mumps_pivot_order", "warm_start_init_point",
              "warm_start_bound_push", "warm_start_bound_frac", "warm_start_slack_bound_push",
              "warm_start_slack_bound_frac", "warm_start_mult_bound_push")
GRID = {"method": "hermite-simpson", "intervals": 20}


def plain_settings() -> Settings:
    """The default settings with every lever off: Ipopt's own options, CVODES, no multipliers."""
    d = default_settings().to_dict()
    for k in LEVER_KEYS:
        d["ipopt"].pop(k)
    d["verification"]["integrator"] = "cvodes"
    d["solver"]["warm_start_multipliers"] = False
    return Settings(d, "levers off")


@pytest.fixture(scope="module")
def planners():
    return Planner(), Planner(plain_settings())


def _req(case: dict, **kw):
    return parse(dict(case, grid=GRID, **kw))


CASES = [c for c in envelope_cases() if c["id"].startswith("interior")] + \
        [c for c in envelope_cases() if c["id"] in ("corner-s0.10-dir0-latadd-angadd-25t",
                                                     "corner-s0.05-dir135-latopp-angopp-5t")]


@pytest.mark.parametrize("case", CASES, ids=[c["id"] for c in CASES])
@pytest.mark.slow
def test_levers_keep_the_status_and_the_optimum(planners, case):
    fast, plain = planners
    r = _req(case)
    a = fast.solve(r.problem, r.transcription)
    b = plain.solve(r.problem, r.transcription)
    assert a.status == b.status == "solved", (a.reason, b.reason)
    assert a.verification.integrator == "rk4" and b.verification.integrator == "cvodes"
    assert a.verification.passed and b.verification.passed
    assert a.objective == pytest.approx(b.objective, rel=OBJ_RTOL)


@pytest.mark.parametrize("case,limit", outside_cases(), ids=[c["id"] for c, _ in outside_cases()])
def test_levers_keep_the_infeasible_verdict(planners, case, limit):
    fast, plain = planners
    r = _req(case)
    a, b = fast.solve(r.problem, r.transcription), plain.solve(r.problem, r.transcription)
    assert a.status == b.status == "infeasible"
    assert limit in a.reason and limit in b.reason


def test_rk4_and_cvodes_verifications_agree(planners):
    fast, _ = planners
    r = _req(CASES[1])
    plan = fast.solve(r.problem, r.transcription)
    args = (r.problem.params, plan.t, plan.x, plan.tau, np.asarray(r.problem.payload), r.problem.constraints)
    a = ver.verify(*args, default_settings()).verification
    b = ver.verify(*args, plain_settings()).verification
    assert a.passed == b.passed
    # The two re-simulations differ by RK4's error (bounded) and CVODES' own global error at
    # the verification's rtol 1e-10 over a 5 s capture (5e-9 m measured here; against CVODES
    # at rtol 1e-12 RK4 stays within its bound: tests/test_simulate.py): they agree within
    # the bound plus CVODES_ERROR, 2.5e4 times below the 0.5 mm pose tolerance.
    CVODES_ERROR = 2e-8
    assert abs(a.max_pose_error - b.max_pose_error) <= a.error_bound["position"] + CVODES_ERROR
    assert abs(a.max_angle_error - b.max_angle_error) <= a.error_bound["angle"] + CVODES_ERROR
    assert a.error_bound["position"] <= 1e-2 * a.tolerances["pose"]
    for k, v in b.limit_violations.items():
        assert a.limit_violations[k] == pytest.approx(v, abs=1e-6)
    assert b.error_bound is None


def test_multipliers_of_the_same_shape_cut_the_iterations(planners):
    fast, _ = planners
    r = _req(CASES[1])
    cold = fast.solve(r.problem, r.transcription)
    same = fast.solve(r.problem, r.transcription, start_from=cold)
    assert same.status == "solved" and same.solver.iterations <= 2 < cold.solver.iterations
    assert same.objective == pytest.approx(cold.objective, rel=1e-6)
    v = list(CASES[1]["start"]["velocity"])
    v[0] -= 0.004  # a neighbouring contact: 4 mm/s faster
    near = _req(dict(CASES[1], start={"pose": CASES[1]["start"]["pose"], "velocity": v}))
    near_cold = fast.solve(near.problem, near.transcription)
    near_warm = fast.solve(near.problem, near.transcription, start_from=cold)
    assert near_warm.status == near_cold.status == "solved"
    assert near_warm.solver.iterations < near_cold.solver.iterations
    assert near_warm.objective == pytest.approx(near_cold.objective, rel=OBJ_RTOL)


def test_multipliers_only_for_the_same_shape_and_mesh(planners):
    fast, plain = planners
    r = _req(CASES[0])
    plan = fast.solve(r.problem, r.transcription)
    st = plan.solver_state
    nlp, _ = fast.nlp(r.problem, r.transcription)
    frac = np.full(GRID["intervals"], 1.0 / GRID["intervals"])
    got = warm_multipliers(nlp, frac, plan, fast.settings)
    assert got["lam_x"].shape == (nlp.layout.nv,) and got["lam_g"].shape == (nlp.layout.ng,)
    assert np.array_equal(got["lam_g"], st.lam_g) and st.x.shape == (nlp.layout.nv,)
    other = parse(dict(CASES[0], grid={"method": "hermite-simpson", "intervals": 10}))
    nlp10, _ = fast.nlp(other.problem, other.transcription)
    assert warm_multipliers(nlp10, np.full(10, 0.1), plan, fast.settings) == {}  # another shape
    uneven = frac.copy()
    uneven[:2] = [0.5 * frac[0], 1.5 * frac[0]]
    assert warm_multipliers(nlp, uneven, plan, fast.settings) == {}  # another mesh
    assert warm_multipliers(nlp, frac, plan, plain.settings) == {}  # switched off
    assert warm_multipliers(nlp, frac, None, fast.settings) == {}
    # Another shape still warm-starts from the plan's states: it solves to the same optimum.
    p10 = fast.solve(other.problem, other.transcription, start_from=plan)
    c10 = fast.solve(other.problem, other.transcription)
    assert p10.status == c10.status == "solved" and p10.objective == pytest.approx(c10.objective, rel=OBJ_RTOL)


def test_impulse_precheck_refuses_a_too_short_capture_without_a_solve(planners):
    fast, _ = planners
    case, limit = outside_cases()[-1]
    r = _req(case)
    plan = fast.solve(r.problem, r.transcription)
    assert plan.status == "infeasible" and limit in plan.reason and plan.solver.iterations == 0
    # Independently: the payload's momentum over the horizon against the largest interface force.
    p, pl = r.problem.params, np.asarray(r.problem.payload)
    R = np.eye(3)  # the case is coaxial and aligned at contact
    vp = np.asarray(r.problem.start_velocity)[0:3] + np.cross(r.problem.start_velocity[3:6], R @ pl[1:4])
    T = r.problem.phases[0].duration_max
    assert pl[0] * np.linalg.norm(vp) / T > math.hypot(p.axial_max, p.lateral_max)
    # A horizon that leaves the average force within the limit is not refused by it.
    T_ok = 1.05 * pl[0] * np.linalg.norm(vp) / math.hypot(p.axial_max, p.lateral_max)
    longer = _req(dict(case, duration=T_ok))
    reason = precheck(longer.problem, fast.model(longer.problem.params), fast.settings)
    assert reason is None or "momentum" not in reason


def test_jit_settings_map_to_a_mode_and_an_unknown_one_is_refused():
    assert jit_mode(True) == "wait" and jit_mode(False) == "off" and jit_mode("background") == "background"
    with pytest.raises(ValueError, match="jit must be"):
        jit_mode("sometimes")


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("flock") is None, reason="no gcc or flock")
def test_background_compilation_lands_in_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DOCKPLAN_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 3)
    f = ca.Function(f"bg_test_{time.time_ns()}", [x], [ca.sin(x) * ca.sumsqr(x)])
    s = default_settings()
    compiles = DeferredCompiles(monkeypatch)  # held, and run to its end below: no race with gcc
    assert compiled(f, s, mode="background") is None  # not cached: compiling in a detached process
    assert compiled(f, s, mode="background") is None  # not started twice
    assert len(compiles.commands) == 1
    so = compiled_path(f, s)
    assert not so.exists()
    compiles.land()
    assert so.exists()
    g = compiled(f, s, mode="background")
    assert g is not None
    v = np.array([0.3, -1.2, 2.0])
    assert np.allclose(np.array(g(v)).ravel(), np.array(f(v)).ravel(), rtol=0, atol=1e-14)
    assert not [p for p in tmp_path.iterdir() if p.suffix == ".c"]  # sources cleaned up


def test_an_nlp_built_while_its_blocks_compiled_is_rebuilt_once_they_land(monkeypatch):
    """A shape built on interpreted blocks (background compilation under way) is kept while the
    compilation runs and rebuilt, on the compiled blocks, once they are in the cache."""
    from planner.collocation import CollocationNLP

    req = parse({"kind": "align", "start": {"pose": [0.45, 0.02, 0, 0, 0, 0]}, "grid": {"intervals": 4}})
    pl = Planner()
    first, cached = pl.nlp(req.problem, req.transcription)
    assert not cached
    landed = {"now": False}
    monkeypatch.setattr(CollocationNLP, "compiled_since", lambda self: landed["now"] and self is first)
    again, cached = pl.nlp(req.problem, req.transcription)
    assert cached and again is first  # still compiling: the built NLP serves
    landed["now"] = True
    rebuilt, cached = pl.nlp(req.problem, req.transcription)
    assert not cached and rebuilt is not first and pl.cached_shapes().count(rebuilt.shape) == 1
    same, cached = pl.nlp(req.problem, req.transcription)
    assert cached and same is rebuilt


@pytest.mark.parametrize("fast", [True, False])
def test_a_failed_fast_solve_is_redone_with_ipopts_own_options(fast):
    """Stopped at max_iter the fast path fails; the backend then solves again from the same start
    with Ipopt's own options (the fallback), whose iterations are counted too. Without fast
    options there is nothing to fall back to."""
    from planner.backends import IpoptBackend, Outcome, backend
    from test_transcription import _tiny_nlp

    nlp, der = _tiny_nlp()
    opts = dict(default_settings()["ipopt"], max_iter=1)
    if not fast:
        opts = {k: v for k, v in opts.items() if k not in IpoptBackend.FAST_OPTIONS}
    solve = backend("ipopt").build(nlp, der, opts)
    res = solve(x0=[0.0, 0.0], p=[0.5], lbx=[-10, -10], ubx=[10, 10], lbg=[1.0], ubg=[math.inf])
    assert res.outcome is Outcome.FAILED and res.iterations == (2 if fast else 1)
    # Solvable: the fast path's answer stands, no second solve.
    solve = backend("ipopt").build(nlp, der, dict(default_settings()["ipopt"]))
    res = solve(x0=[0.0, 0.0], p=[0.5], lbx=[-10, -10], ubx=[10, 10], lbg=[1.0], ubg=[math.inf])
    assert res.outcome is Outcome.SOLVED and np.allclose(res.x, [2.0, 0.5], atol=1e-6)
