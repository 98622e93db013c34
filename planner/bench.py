"""Planner benchmark: build and solve times per problem kind and mesh size, against a plain
CasADi Opti transcription of the same problem solved in the same run.

The "plain" transcription is written the way a typical user would: an Opti problem rebuilt for
every solve, Hermite-Simpson in compressed form with the forward dynamics (a linear solve
inside the dynamics), no scaling, no reuse, the start state as the initial guess. It solves
the same discretized problem (same objective, same tightened limits), so its objective must
agree with ours; the ratio of the medians is the speed-up of the design.

:func:`realtime` (full runs, or quick ones under DOCKPLAN_JIT) gives the real-time figures
with compiled element blocks, each beside its target: a capture end to end in a warm process
(cold, warm-started from its plan, from a neighbour), a re-plan from the state 0.25 s along a
plan (:func:`shifted_request`), the sequence, the scaling with the mesh and the infeasible
verdicts of the feasibility suite's outside cases; :func:`two_bodies` the capture of a 40 t
vehicle by a 26 t one on a floating base beside the same capture on an inertial base.
"""
from __future__ import annotations

import math
import os
import statistics
import time
from typing import Any

import casadi as ca
import numpy as np

from models import dynamics as dyn
from models import kinematics as kin

from .contact import default_request
from .config import Settings, default_settings
from .problem import Problem, Transcription
from .request import parse
from .solve import Planner
from . import limits as lim_
from .collocation import point_function

__all__ = ["run", "realtime", "two_bodies", "cases", "plain_opti", "shifted_request", "req_dict_near"]

DEG = math.pi / 180


def cases() -> dict[str, dict[str, Any]]:
    """The benchmark problems: an IDSS-corner capture of a 12 t vehicle (closing 0.10 m/s,
    lateral 0.10 m and 0.04 m/s, 4 deg roll and tilt, 0.2 deg/s), alignment from the capture's
    typical end, retraction, and the default sequence."""
    c = default_request()
    capture = dict(c, kind="capture", id="bench-capture")
    payload = c["payload"]
    align = {"kind": "align", "id": "bench-align", "payload": payload,
             "start": {"pose": [0.30, 0.06, 0.04, 2 * DEG, -1.5 * DEG, 1.5 * DEG]}}
    retract = {"kind": "retract", "id": "bench-retract", "payload": payload, "start": {"pose": [0.30, 0, 0, 0, 0, 0]}}
    return {"capture": capture, "align": align, "retract": retract, "sequence": dict(c, id="bench-sequence")}


def _median_solve(planner: Planner, problem: Problem, tr: Transcription, n: int):
    times, plan = [], None
    for _ in range(n):
        plan = planner.solve(problem, tr)
        times.append(plan.solver.solve_time)
    return statistics.median(times), plan


def plain_opti(problem: Problem, intervals: int, settings: Settings | None = None
               ) -> tuple[float, float | None, int, str]:
    """Build and solve the problem as a plain Opti transcription (single-phase problems):
    compressed Hermite-Simpson, forward dynamics, unscaled, rebuilt from scratch, with what a
    plan must also keep: the end at rest an equilibrium (twist rate zero), the start torque the
    drives hold, the knot torques' rate within tau_dot_max, every limit tightened by its loop
    back-off as well as the interpolation margin. The same discretized problem as the
    planner's NLP, so the optima agree.

    Returns (wall time of build + solve [s], objective, iterations, Ipopt status).
    """
    t0 = time.perf_counter()
    settings = settings if settings is not None else default_settings()
    p = problem.params
    ms = settings["margins"]
    ph = problem.phases[0]
    N = intervals
    h = ph.duration_max / N
    opti = ca.Opti()
    X, U = opti.variable(12, N + 1), opti.variable(6, N + 1)
    pl = ca.DM(problem.payload)
    x, u = ca.MX.sym("x", 12), ca.MX.sym("u", 6)
    acc = dyn.forward_dynamics_pose(p, x[0:6], x[6:12], u, ca.MX.zeros(6), pl)
    f = ca.Function("f", [x, u], [ca.vertcat(kin.pose_rate(x[0:6], x[6:12]), acc)])
    acc_f = ca.Function("acc", [x, u], [acc])
    path = point_function(p, settings)[1]
    lb, ub = lim_.path_bounds(p, problem.constraints, settings["margins"])
    rate = p.tau_dot_max * (1 - ms["limit"] - ms["torque_rate"]) * h
    cost = 0
    for k in range(N):
        xk, xk1, uk, uk1 = X[:, k], X[:, k + 1], U[:, k], U[:, k + 1]
        fk, fk1 = f(xk, uk), f(xk1, uk1)
        xm = 0.5 * (xk + xk1) + h / 8 * (fk - fk1)
        opti.subject_to(xk1 - xk == h / 6 * (fk + 4 * f(xm, 0.5 * (uk + uk1)) + fk1))
        cost += h / 3 * (ca.sumsqr(uk) + ca.dot(uk, uk1) + ca.sumsqr(uk1))
        if "torque_rate" in problem.constraints:
            opti.subject_to(opti.bounded(-rate, uk1 - uk, rate))
        g = path(xk1, acc_f(xk1, uk1), pl)
        for i in range(g.numel()):
            if np.isfinite(lb[i]):
                opti.subject_to(g[i] >= lb[i])
            if np.isfinite(ub[i]):
                opti.subject_to(g[i] <= ub[i])
    opti.subject_to(X[:, 0] == ca.DM(problem.x0))
    if problem.start_torque is not None:
        opti.subject_to(U[:, 0] == ca.DM(problem.start_torque))
    opti.subject_to(X[6:12, N] == 0)
    opti.subject_to(acc_f(X[:, N], U[:, N]) == 0)
    for i in range(6):
        if ph.end_lb[i] == ph.end_ub[i]:
            opti.subject_to(X[i, N] == ph.end_lb[i])
    if "torque" in problem.constraints:
        tb = p.tau_max * (1 - ms["limit"] - ms["torque"])
        opti.subject_to(opti.bounded(-tb, ca.vec(U), tb))
    opti.minimize(problem.weight_torque * cost)
    opti.set_initial(X, ca.repmat(ca.DM(problem.x0), 1, N + 1))
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": settings["ipopt"]["tol"],
                                                 "max_iter": settings["ipopt"]["max_iter"]})
    try:
        sol = opti.solve()
        obj, st = float(sol.value(opti.f)), sol.stats()
    except RuntimeError:
        st = opti.stats()
        obj = None
    return time.perf_counter() - t0, obj, int(st.get("iter_count", 0)), str(st.get("return_status"))


def run(*, quick: bool = False) -> list[dict[str, Any]]:
    """The planner tables (bench contract of the project): solves per kind and mesh size."""
    reps = 3 if quick else 5
    meshes = (40,) if quick else (20, 40, 80)
    kinds = ("capture",) if quick else ("capture", "align", "retract", "sequence")
    rows = []
    planner = Planner()
    cs = cases()
    for kind in kinds:
        for n in meshes:
            req = parse(dict(cs[kind], grid={"method": "hermite-simpson", "intervals": n}))
            first = planner.solve(req.problem, req.transcription)  # builds the shape
            med, plan = _median_solve(planner, req.problem, req.transcription, reps)
            row = [kind, n, round(first.solver.build_time, 3), round(med * 1e3, 1), plan.solver.iterations,
                   plan.status, round(plan.objective, 6) if plan.objective is not None else None]
            if kind != "sequence" and (not quick or n == 40):
                opti_runs = [plain_opti(req.problem, n) for _ in range(1 if quick else 2)]
                t_opti = statistics.median(r[0] for r in opti_runs)
                obj_o = opti_runs[-1][1]
                ratio = t_opti / med
                agree = None if obj_o is None or plan.objective is None else abs(obj_o - plan.objective) / abs(plan.objective)
                row += [round(t_opti * 1e3, 1), opti_runs[-1][2], round(obj_o, 6) if obj_o is not None else None,
                        None if agree is None else f"{agree * 100:.3f} %", round(ratio, 1)]
            else:
                row += [None, None, None, None, None]
            rows.append(row)
    tables = [{
        "title": "planner: solve per problem kind and mesh (Hermite-Simpson), vs a plain Opti transcription",
        "columns": ["kind", "intervals", "build [s]", f"solve median of {reps} [ms]", "iterations", "status",
                    "objective", "plain Opti build+solve [ms]", "plain iterations", "plain objective",
                    "objective gap", "speed-up"],
        "rows": rows,
        "notes": ("solve: Ipopt wall time on a built (cached) NLP from the cheap guess, the plan then verified by "
                  "re-simulation (not included). plain Opti: rebuilt per solve, no scaling, start state as guess. "
                  "Medians measured in one run on a shared machine."),
    }]
    if not quick or os.environ.get("DOCKPLAN_JIT"):
        tables.extend(realtime(quick=quick))
    return tables


def _median_call(f, n: int) -> tuple[float, Any]:
    """Median wall time [s] of n calls of f() and its last result."""
    times, out = [], None
    for _ in range(n):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def shifted_request(req: dict[str, Any], plan, at: float) -> dict[str, Any]:
    """The request re-planned from the plan's state ``at`` [s] in, with the time left as its
    (fixed) duration: what a flight computer asks ``at`` seconds into the plan."""
    x = plan.sample(np.array([at]))["x"][0]
    left = float(np.sum(plan.horizons)) - at
    return dict(req, id=f"{req.get('id', 'request')}-replan", start={"pose": x[:6].tolist(), "velocity": x[6:].tolist()},
                duration=left)


def realtime(*, quick: bool = False) -> list[dict[str, Any]]:
    """The real-time figures with the element blocks compiled (nlp.jit, simulation.jit true): end-to-end
    request to reply in a warm process (parse, precheck, guess, solve, verification, reply),
    cold (the cheap guess) and warm-started from a plan (same shape: its multipliers too), a
    re-plan from the state 0.25 s along a plan, the sequence, the infeasible verdicts and the
    scaling with the mesh, side by side with plain Opti in the same run."""
    from .api import plan_request
    from .request import parse as parse_request

    reps = 3 if quick else 9
    # Compiled blocks through this planner's own settings (the environment is left as it is).
    compiled = default_settings().to_dict()
    compiled["nlp"]["jit"] = compiled["simulation"]["jit"] = True
    jp = Planner(Settings(compiled, "planner/settings.toml, blocks compiled"))
    cs = cases()
    rows: list[list[Any]] = []

    def e2e(request: dict[str, Any], n: int = reps, start_from=None):
        """Median end-to-end [ms] of the request (parse to reply dict) and the plan of the last call."""
        def once():
            r = parse_request(request)
            plan = jp.solve(r.problem, r.transcription, start_from=start_from)
            reply_from_plan(r, plan, sent=jp.resampled(plan, r.problem, r.samples),
                            model=jp.model(r.problem.params), settings=jp.settings)
            return plan
        once()  # builds the shape (and compiles or loads its blocks)
        return _median_call(once, n)

    from .reply import reply_from_plan

    def row(what, target_ms, med, plan, opti_ms=None, note=""):
        ms = med * 1e3
        met = None if target_ms is None else ("met" if ms < target_ms else "NOT met")
        v = plan.verification
        rows.append([what, round(ms, 1), plan.solver.iterations, plan.status,
                     None if plan.objective is None else round(plan.objective, 6),
                     None if v is None else bool(v.passed), target_ms, met,
                     None if opti_ms is None else round(opti_ms, 1),
                     None if opti_ms is None else round(opti_ms / ms, 1), note])

    cap = dict(cs["capture"], grid={"method": "hermite-simpson", "intervals": 40})
    med, cold = e2e(cap)
    rq = parse_request(cap)
    opti = [plain_opti(rq.problem, 40) for _ in range(1 if quick else 3)]
    t_opti = statistics.median(o[0] for o in opti)
    gap = None if opti[-1][1] is None or cold.objective is None else abs(opti[-1][1] - cold.objective) / abs(opti[-1][1])
    row("capture HS40 cold (cheap guess)", 30.0, med, cold, t_opti * 1e3,
        "" if gap is None else f"objective {gap * 100:.4f} % from plain Opti's exact-Hessian optimum")
    med, same = e2e(cap, start_from=cold)
    row("capture HS40 same problem, warm (multipliers)", None, med, same)
    near = parse_request(req_dict_near(cap, 0.004))
    med_n, near_plan = _median_call(lambda: jp.solve(near.problem, near.transcription, start_from=cold), reps)
    row("capture HS40 neighbour (+4 mm/s), warm", None, med_n, near_plan, note="solve only (no parse/reply)")
    rep = shifted_request(cap, cold, 0.25)
    med, replan = e2e(rep, start_from=cold)
    row("replan 0.25 s in, time left, warm", 10.0, med, replan)
    med, replan_cold = e2e(rep)
    row("replan 0.25 s in, time left, cold", None, med, replan_cold)
    seq = dict(cs["sequence"], grid={"method": "hermite-simpson", "intervals": 40})
    med, sp = e2e(seq, n=max(3, reps // 3))
    row("sequence 3 x 40 cold", 100.0, med, sp)
    for n in (20, 40, 80):
        med, pn = e2e(dict(cap, grid={"method": "hermite-simpson", "intervals": n}), n=max(3, reps // 3))
        row(f"capture HS{n} cold (scaling)", None, med, pn, note=f"{med * 1e3 / n:.2f} ms per interval")
    out = [{
        "title": "planner: real time, end to end in a warm process (parse to reply), element blocks compiled",
        "columns": ["case", f"median of {reps} [ms]", "iterations", "status", "objective", "verified",
                    "target [ms]", "target", "plain Opti [ms]", "vs plain", "note"],
        "rows": rows,
        "notes": ("medians measured in one run on a shared machine (compare side by side, not across runs). "
                  "warm: Planner.solve(start_from=plan) with the plan's states and, for the same NLP shape, its "
                  "multipliers. plain Opti: rebuilt per solve, forward dynamics, start state as guess."),
    }]
    out.append(two_bodies(e2e, reps))
    # Infeasible verdicts: the outside cases of the feasibility suite (the reason each names).
    inf_rows = []
    for rid, body in _outside_cases():
        t0 = time.perf_counter()
        reply = plan_request(body)
        dt = (time.perf_counter() - t0) * 1e3
        inf_rows.append([rid, round(dt, 1), reply["status"], (reply.get("reason") or "")[:60],
                         100.0, "met" if dt < 100.0 and reply["status"] == "infeasible" else "NOT met"])
    out.append({"title": "planner: infeasible verdicts (first 60 characters of the reason)",
                "columns": ["case", "end to end [ms]", "status", "reason", "target [ms]", "target"],
                "rows": inf_rows, "notes": "the shared process planner (plan_request); its NLPs built by then."})
    return out


# The two-body case: a Gateway-class 40 t vehicle captured by an Orion-class 26 t one (the
# reference base of planner/analyses/studies.toml [base]) at the IDSS corner, 40 HS intervals.
_TWO_BODY_PAYLOAD, _TWO_BODY_BASE = 40000.0, 26000.0


def two_bodies(e2e, reps: int) -> dict[str, Any]:
    """The two-body table: the 26 t / 40 t capture (40 HS intervals, cold) end to end on a
    floating base and on an inertial one, in the same run, and the ratio of the medians (target
    at most 1.5x). ``e2e(request, n)``: median [s] of n end-to-end calls and the last plan. The
    two are timed in turn, one call each per round over ``reps`` rounds, so that a shared
    machine's load falls on both alike."""
    from .analyses.envelope import base_of_mass
    from .contact import contact_request

    c = default_settings()["default_case"]
    req = contact_request(c["closing_speed"], c["lateral_offset"], c["lateral_speed"], c["misalignment"], c["rates"],
                          payload_mass=_TWO_BODY_PAYLOAD, grid={"method": "hermite-simpson", "intervals": 40})
    both = (dict(req, id="bench-26t-40t-inertial"),
            dict(req, id="bench-26t-40t-floating", base=base_of_mass(_TWO_BODY_BASE)))
    times: tuple[list[float], list[float]] = ([], [])
    plans = [None, None]
    for _ in range(reps):
        for k, r in enumerate(both):
            t, plans[k] = e2e(r, 1)
            times[k].append(t)
    (fixed_t, free_t), (fixed, free) = (statistics.median(ts) for ts in times), plans
    ratio = free_t / fixed_t
    rows = [[name, round(t * 1e3, 1), p.solver.iterations, round(p.solver.solve_time * 1e3, 1), p.status,
             round(p.objective, 6) if p.objective is not None else None, None if p.verification is None else
             bool(p.verification.passed)] for name, t, p in (("inertial base", fixed_t, fixed),
                                                               ("floating base (26 t)", free_t, free))]
    rows[1] += [round(ratio, 2), "met" if ratio <= 1.5 else "NOT met"]
    rows[0] += [None, None]
    return {"title": "planner: two free bodies, a 40 t vehicle captured by a 26 t one (IDSS corner, HS40, cold), "
                     "end to end, element blocks compiled",
            "columns": ["base", f"median of {reps} [ms]", "iterations", "Ipopt [ms]", "status", "objective", "verified",
                        "floating / inertial", "target (<= 1.5x)"],
            "rows": rows,
            "notes": "the same request on both bases, the same run and process; Ipopt: the last call's solve time."}


def _outside_cases() -> list[tuple[str, dict[str, Any]]]:
    """Requests outside the envelope (the feasibility suite's): too fast, too heavy, a rebound too
    heavy for the stroke left towards full extension, too short."""
    from .contact import contact_request

    return [(c["id"], c) for c in (contact_request(0.30, payload_mass=12000.0, id="too-fast"),
                                   contact_request(0.10, payload_mass=500000.0, id="too-heavy"),
                                   contact_request(-0.10, payload_mass=500000.0, id="rebound-too-heavy"),
                                   contact_request(0.10, payload_mass=12000.0, id="too-short", duration=0.3))]


def req_dict_near(req: dict[str, Any], dv: float) -> dict[str, Any]:
    """The request with its closing speed changed by dv [m/s] (a neighbouring contact)."""
    v = list(req["start"]["velocity"])
    v[0] -= dv
    return dict(req, start={"pose": req["start"]["pose"], "velocity": v})
