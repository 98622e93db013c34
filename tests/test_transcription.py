"""The collocation NLP against independent computations.

* The hand-assembled exact derivatives (element Jacobian and Hessian blocks placed and summed by
  index arithmetic) against CasADi's own automatic differentiation of the whole NLP, at random
  points near the guess and random multipliers, for both transcriptions and more than one phase.
* The optimum against a plain Opti transcription (that of :mod:`planner.bench`, rebuilt from
  scratch, compressed Hermite-Simpson, forward dynamics, no scaling, with the rest equilibrium,
  start torque, torque rate and back-offs written out): the same discretized problem written
  another way must have the same optimal objective.
* The stagewise layout, the torque-rate limit (an interval limit on knot-torque differences), the Ipopt backend's four
  outcomes on a two-variable NLP, and settings passed in rather than read globally.
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from planner import Planner, parse
from planner.bench import cases, plain_opti
from planner.config import Settings, default_settings
from planner.collocation import CollocationNLP, Shape

GRIDS = [("hermite-simpson", 3, 3), ("legendre-gauss-radau", 3, 2), ("legendre-gauss-radau", 2, 3)]


def _nlp(kind: str, method: str, intervals: int, degree: int):
    base = cases()["sequence" if kind == "sequence" else "capture"]
    req = parse(dict(base, grid={"method": method, "intervals": intervals, "degree": degree}))
    return req, CollocationNLP(req.problem.params, Shape.of(req.problem, req.transcription), Planner(jit="off").settings)  # AD needs SX blocks


@pytest.mark.parametrize("kind", ["capture", "sequence"])
@pytest.mark.parametrize("method,intervals,degree", GRIDS)
@pytest.mark.slow
def test_hand_assembled_derivatives_equal_casadi_ad(planner, kind, method, intervals, degree):
    """Jacobian of g, gradient of f and the upper triangle of the Lagrangian Hessian, entry by
    entry (structural zeros included) against AD of f and g as one expression. Both are exact:
    they differ by round-off only, so 1e-9 of the largest entry (plus 1e-12) bounds it."""
    req, nlp = _nlp(kind, method, intervals, degree)
    n_int = nlp.layout.n_int
    frac = np.random.default_rng(1).dirichlet(np.full(n_int, 5.0))  # a non-uniform mesh
    v0 = planner.guess(nlp, req.problem, frac)
    pvec = nlp.parameters(req.problem, frac)
    pvec[-1] = 0.3  # a time weight too, so the horizon terms are exercised
    _assert_derivatives_exact(nlp, v0, pvec)


def _assert_derivatives_exact(nlp, v0: np.ndarray, pvec: np.ndarray) -> None:
    fd = nlp.derivatives
    V, P = ca.MX.sym("V", len(v0)), ca.MX.sym("P", len(pvec))
    f, g = fd["f_g"](V, P)
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", g.numel())
    ad = ca.Function("ad", [V, P, lam_f, lam_g],
                     [ca.gradient(f, V), ca.jacobian(g, V), ca.triu(ca.hessian(lam_f * f + ca.dot(lam_g, g), V)[0])])
    rng = np.random.default_rng(7)
    for _ in range(3):
        v = v0 + 0.05 * rng.standard_normal(len(v0))
        lf, lg = rng.uniform(0.5, 2.0), rng.standard_normal(g.numel())
        grad_ad, jac_ad, hess_ad = (np.array(ca.densify(m)) for m in ad(v, pvec, lf, lg))
        grad = np.array(fd["grad_f"](v, pvec)[1]).ravel()
        jac = np.array(ca.densify(fd["jac_g"](v, pvec)[1]))
        hess = np.array(ca.densify(fd["hess_lag"](v, pvec, lf, lg)))
        for mine, ref in ((grad, grad_ad.ravel()), (jac, jac_ad), (hess, hess_ad)):
            assert np.all(np.isfinite(ref)) and np.abs(ref).max() > 0
            assert np.abs(mine - ref).max() <= 1e-9 * np.abs(ref).max() + 1e-12


@pytest.mark.slow
def test_optimum_equals_the_plain_opti_transcription(planner):
    """The IDSS-corner capture on 6 intervals: our NLP (separated Hermite-Simpson, implicit
    dynamics, scaled) and a plain Opti one (compressed form, forward dynamics, unscaled) are
    the same discretized problem. Both stop at Ipopt tol 1e-6 on an objective of order one, so
    the optima agree to well within 1e-5 relative."""
    req = parse(dict(cases()["capture"], grid={"intervals": 6}))
    assert req.problem.start_torque == (0.0,) * 6 and {"torque", "torque_rate"} <= req.problem.constraints
    plan = planner.solve(req.problem, req.transcription)
    assert plan.status == "solved" and plan.solver.refinements == 0  # the 6-interval optimum itself
    _, obj, _, status = plain_opti(req.problem, 6, default_settings())
    assert status == "Solve_Succeeded"
    assert plan.objective == pytest.approx(obj, rel=1e-5)


def test_layout_is_stagewise():
    """Every element and every link row touches only its own stage and the next one's first
    point; the horizons are per-stage copies linked within a phase; rows follow stage order."""
    _, nlp = _nlp("sequence", "hermite-simpson", 3, 3)
    L = nlp.layout
    stage_of = np.searchsorted(L.stage_start, np.arange(L.nv), side="right") - 1
    for i in range(L.n_int):
        stages = set(stage_of[L.element_index[:, i]])
        assert stages <= {i, i + 1} and stage_of[L.interval_T_index[i]] == i
    jac = nlp.derivatives["jac_g"].sparsity_out(1)
    rows, cols = (np.array(v) for v in jac.get_triplet())
    body = rows != L.total_row
    first_stage_of_row = np.full(L.ng, L.n_int + 1)
    np.minimum.at(first_stage_of_row, rows[body], stage_of[cols[body]])
    assert np.all(np.diff(first_stage_of_row[:L.total_row]) >= 0)  # constraints in stage order
    assert len(L.link_intervals) == L.n_int - L.n_phases and np.all(L.equality[L.link_row])
    v = L.pack([2.0, 3.0, 4.0], np.zeros((L.n_points, 12)), np.zeros((L.n_points, 6)), np.zeros((L.n_int + 1, 6)))
    T, *_ = L.unpack(v)
    assert np.allclose(T, [2.0, 3.0, 4.0])
    assert np.allclose(v[L.interval_T_index] * L.scales.horizon, np.repeat([2.0, 3.0, 4.0], 3))


@pytest.mark.slow
def test_the_torque_rate_limit_is_imposed_and_binds():
    """The torque-rate limit, an "interval" limit of the registry: rows in every element with
    exact derivatives; with tau_dot_max at half the peak knot rate of the plan made without it,
    the knot torques change no faster than its tightened value, which binds, and the verification
    reports the sampled rate against tau_dot_max itself."""
    base = dict(cases()["capture"], grid={"intervals": 10})
    planner = Planner(jit="off")  # interpreted blocks: the derivatives are checked against AD through them
    free = planner.solve(parse(dict(base, constraints={"torque_rate": False})).problem,
                         parse(base).transcription)
    assert free.status == "solved", free.reason
    d = 2  # Hermite-Simpson: knots at every other point
    peak = float(np.max(np.abs(np.diff(free.tau[::d], axis=0)) / np.diff(free.t[::d])[:, None]))
    ms = default_settings()["margins"]
    k = 1 - ms["limit"] - ms["torque_rate"]
    req = parse(dict(base, model={"tau_dot_max": 0.5 * peak / k}))
    rate = req.problem.params.tau_dot_max * k
    nlp, _ = planner.nlp(req.problem, req.transcription)
    assert nlp.layout.g_interval_index.shape == (10, 6)
    frac = np.full(10, 0.1)
    _assert_derivatives_exact(nlp, planner.guess(nlp, req.problem, frac), nlp.parameters(req.problem, frac))
    plan = planner.solve(req.problem, req.transcription)
    assert plan.status == "solved", plan.reason
    knots = np.abs(np.diff(plan.tau[::d], axis=0)) / np.diff(plan.t[::d])[:, None]
    assert knots.max() <= rate * (1 + 1e-6)  # Ipopt's feasibility tolerance, relative
    assert knots.max() >= rate * (1 - 1e-3)  # it binds
    assert plan.objective > free.objective
    worst = plan.verification.worst["torque_rate"]
    samples = np.abs(np.diff(plan.tau, axis=0)) / np.diff(plan.t)[:, None]
    assert worst["value"] == pytest.approx(samples.max(), rel=1e-9) and worst["limit"] == req.problem.params.tau_dot_max
    assert plan.verification.limit_violations["torque_rate"] == 0.0


def _tiny_nlp():
    """min (x - 2)^2 s.t. x0 + x1 >= 1 on two variables, with its exact derivatives."""
    x, p = ca.MX.sym("x", 2), ca.MX.sym("p", 1)
    f = (x[0] - 2) ** 2 + (x[1] - p) ** 2
    g = x[0] + x[1]
    lf, lg = ca.MX.sym("lf"), ca.MX.sym("lg", 1)
    der = {"grad_f": ca.Function("gf", [x, p], [f, ca.gradient(f, x)], ["x", "p"], ["f", "grad_f_x"]),
           "jac_g": ca.Function("jg", [x, p], [g, ca.jacobian(g, x)], ["x", "p"], ["g", "jac_g_x"]),
           "hess_lag": ca.Function("hl", [x, p, lf, lg], [ca.triu(ca.hessian(lf * f + lg * g, x)[0])],
                                   ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])}
    return {"x": x, "p": p, "f": f, "g": g}, der


@pytest.mark.parametrize("case,outcome", [("feasible", "solved"), ("infeasible", "infeasible"),
                                          ("past_deadline", "timeout"), ("one_iteration", "failed")])
def test_ipopt_backend_maps_its_statuses_to_four_outcomes(case, outcome):
    import math
    import time

    from planner.backends import Outcome, backend

    nlp, der = _tiny_nlp()
    opts = dict(default_settings()["ipopt"])
    if case == "one_iteration":
        opts["max_iter"] = 1
    solve = backend("ipopt").build(nlp, der, opts)
    ub = 0.0 if case == "infeasible" else 10.0  # infeasible: x0 + x1 >= 1 with x0, x1 <= 0
    deadline = time.monotonic() - 1.0 if case == "past_deadline" else math.inf
    res = solve(x0=[0.0, 0.0], p=[0.5], lbx=[-10, -10], ubx=[ub, ub], lbg=[1.0], ubg=[math.inf], deadline=deadline)
    assert res.outcome is Outcome(outcome), res.status
    if case == "feasible":
        assert np.allclose(res.x, [2.0, 0.5], atol=1e-6) and res.iterations > 0


@pytest.mark.slow
def test_the_planner_uses_the_settings_it_is_given():
    """Settings are passed in, not read globally: a planner on a tighter pose tolerance reports
    and applies it, the default planner is unaffected."""
    s = default_settings().to_dict()
    s["verification"]["pose_tolerance"] = 1e-9  # beyond any 6-interval plan
    s["verification"]["max_refinements"] = 0
    req = parse(dict(cases()["capture"], grid={"intervals": 6}))
    strict = Planner(Settings(s)).solve(req.problem, req.transcription)
    assert strict.verification.tolerances["pose"] == 1e-9 and strict.status == "solver_failed"
    plain = Planner().solve(req.problem, req.transcription)
    assert plain.verification.tolerances["pose"] == 0.5e-3 and plain.status == "solved"
