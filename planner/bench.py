"""Planner benchmark: build and solve times per problem kind and mesh size, against a plain
CasADi Opti transcription of the same problem solved in the same run.

The "plain" transcription is written the way a typical user would: an Opti problem rebuilt for
every solve, Hermite-Simpson in compressed form with the forward dynamics (a linear solve
inside the dynamics), no scaling, no reuse, the start state as the initial guess. It solves
the same discretized problem (same objective, same tightened limits), so its objective must
agree with ours; the ratio of the medians is the speed-up of the design.

:func:`realtime` (full runs, or quick ones under DOCKPLAN_JIT) gives the real-time figures with
compiled code, end to end as a service's worker answers, each a median beside its target and as a
ratio to the plain Opti transcription measured in the same run: a cold capture, with its gains, a
first capture and a first sequence from a plan library, a replan 0.25 s along (continue,
start.hold, gains), the sequence; :func:`fixed_costs` where their milliseconds go; the infeasible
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
import orjson

from models import dynamics as dyn
from models import kinematics as kin

from .contact import default_request
from .config import Settings, default_settings
from .problem import Problem, Transcription
from .request import parse
from .solve import Planner
from . import limits as lim_
from .collocation import point_function

__all__ = ["run", "realtime", "fixed_costs", "two_bodies", "cases", "plain_opti", "continue_request",
           "library_neighbour"]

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


def _compiled_planner() -> Planner:
    """A planner whose element blocks, re-simulation, limit checks and gains run compiled (jit
    "wait": loaded from the cache, compiled on an empty one), through its own settings (the
    environment is left as it is)."""
    compiled = default_settings().to_dict()
    compiled["nlp"]["jit"] = compiled["simulation"]["jit"] = True
    return Planner(Settings(compiled, "planner/settings.toml, blocks compiled"))


_GAIN_FIELDS = ("t", "tau", "pose", "velocity", "alpha", "alpha_dot", "leg_length", "interface_load", "phase", "gain")


def realtime(*, quick: bool = False) -> list[dict[str, Any]]:
    """The real-time figures, end to end as the service's worker answers (parse, plan_validated,
    the reply encoded), in a warm process with compiled code, each a median and a ratio to the
    plain Opti transcription of the same capture measured in the same run: a cold capture, with
    its gains, a first capture started from a plan library, a replan 0.25 s along (continue,
    start.hold, gains), the sequence; then where the milliseconds of a cold capture with gains and
    of that replan go (:func:`fixed_costs`), the floating base beside the inertial one, and the
    infeasible verdicts."""
    from . import library as plan_library
    from .api import plan_request, plan_validated
    from .request import parse as parse_request
    from .store import StoredPlan

    encode = orjson.dumps  # the service's reply encoding (service.protocol.encode), which the planner does not import

    reps = 3 if quick else 9
    jp = _compiled_planner()
    cs = cases()
    rows: list[list[Any]] = []
    none = plan_library.PlanLibrary(plans=(), keys=np.zeros((0, 13)), ids=(), scales=plan_library._scales(jp.settings))

    def e2e(request: dict[str, Any], n: int = reps, continued: StoredPlan | None = None, library=none):
        """Median end-to-end [s] of the request (parse to encoded reply) and the last reply."""
        def once():
            reply = plan_validated(parse_request(request), planner=jp, continued=continued, library=library)[0]
            encode(reply)
            return reply
        once()  # builds the shape (and compiles or loads its code)
        return _median_call(once, n)

    cap = dict(cs["capture"], grid={"method": "hermite-simpson", "intervals": 40})
    rq = parse_request(cap)
    opti = [plain_opti(rq.problem, 40) for _ in range(1 if quick else 3)]
    t_opti = statistics.median(o[0] for o in opti)

    def row(what, target, med, reply, note=""):
        ms = med * 1e3
        v, sv = reply.get("verification") or {}, reply.get("solver") or {}
        rows.append([what, round(ms, 1), sv.get("iterations"), reply["status"],
                     None if reply.get("objective") is None else round(reply["objective"], 6), v.get("passed"),
                     round(t_opti * 1e3, 1), round(t_opti / med, 1), target, note])
        return ms

    med, cold = e2e(cap)
    gap = None if opti[-1][1] is None else abs(opti[-1][1] - cold["objective"]) / abs(opti[-1][1])
    cold_ms = row("capture HS40 cold", "< 30 ms", med, cold,
                  "" if gap is None else f"objective {gap * 100:.4f} % from plain Opti's optimum")
    gained = dict(cap, reply={"fields": list(_GAIN_FIELDS)})
    med, with_gain = e2e(gained)
    gain_ms = row("capture HS40 cold, with gains", "gains < 10 % of the solve", med, with_gain,
                  f"gains {med * 1e3 - cold_ms:.1f} ms = {(med * 1e3 - cold_ms) / cold_ms * 100:.0f} % of the cold capture")
    per_axis = 2 if quick else 3
    lib = plan_library.build(plan_library.grid_requests(per_axis), planner=jp)
    near = library_neighbour("capture")
    med_c, near_cold = e2e(near)
    med, first = e2e(near, library=lib)
    row(f"first capture, off the library's grid, from a plan library of {len(lib)}", None, med, first,
        f"distance {first['solver'].get('library_distance')}; cold {med_c * 1e3:.1f} ms, "
        f"{near_cold['solver']['iterations']} iterations; objective "
        f"{abs(first['objective'] - near_cold['objective']) / near_cold['objective'] * 100:.4f} % from cold")
    solved = plan_validated(parse_request(gained), planner=jp)[1]
    replan = continue_request(gained, solved, 0.25)
    replan["start"]["hold"] = 0.05
    med, rp = e2e(replan, continued=solved)
    row("replan 0.25 s along (continue, hold 0.05 s, gains)", "< 1/5 of the cold capture, <= 2 iterations", med, rp,
        f"{med * 1e3 / gain_ms:.2f} of the cold capture with gains")
    seq = dict(cs["sequence"], grid={"method": "hermite-simpson", "intervals": 40})
    med, sp = e2e(seq, n=max(3, reps // 3))
    row("sequence 3 x 40 cold", "< 100 ms", med, sp)
    seq_lib = plan_library.build(plan_library.grid_requests(per_axis, kind="sequence"), planner=jp)
    near_seq = library_neighbour("sequence")
    med_c, seq_cold = e2e(near_seq, n=max(3, reps // 3))
    med, seq_first = e2e(near_seq, n=max(3, reps // 3), library=seq_lib)
    row(f"first sequence 3 x 40, off the grid, from a library of {len(seq_lib)}", "< 100 ms", med, seq_first,
        f"distance {seq_first['solver'].get('library_distance')}; cold {med_c * 1e3:.1f} ms, "
        f"{seq_cold['solver']['iterations']} iterations; objective "
        f"{abs(seq_first['objective'] - seq_cold['objective']) / seq_cold['objective'] * 100:.4f} % from cold")
    out = [{
        "title": "planner: real time, end to end in a warm process (parse to encoded reply), compiled code",
        "columns": ["case", f"median of {reps} [ms]", "iterations", "status", "objective", "verified",
                    "plain Opti [ms]", "vs plain Opti", "target", "note"],
        "rows": rows,
        "notes": ("medians measured in one run on a shared machine (compare side by side, not across runs); "
                  "end to end = planner.api.plan_validated and service.protocol.encode, as a worker answers. "
                  "plain Opti: the same capture rebuilt per solve, forward dynamics, start state as guess."),
    }]
    out.append(fixed_costs(jp, gained, replan, solved, reps))
    out.append(two_bodies(lambda r, n: _plan_e2e(jp, r, n), reps))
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


def library_neighbour(kind: str) -> dict[str, Any]:
    """A first plan of ``kind`` between the points of a library's grid (planner.library.grid_requests):
    closing at 0.085 m/s, 0.06 m off the axis, a 9 t vehicle, the other conditions at the middle of
    the envelope as the library's are."""
    from .analyses.envelope import EnvelopeSweep, envelope_cases
    from .contact import contact_request

    env = EnvelopeSweep()

    def mid(v):
        return (0.5 * (min(v) + max(v)),)

    sweep = EnvelopeSweep(closing_speed=(0.085,), lateral_offset=(0.06,), payload_mass=(9000.0,), kind=kind,
                          lateral_speed=mid(env.lateral_speed), tilt=mid(env.tilt), roll=mid(env.roll), rate=mid(env.rate))
    return dict(envelope_cases(sweep, contact_request)[0], grid={"method": "hermite-simpson", "intervals": 40})


def _plan_e2e(jp: Planner, request: dict[str, Any], n: int):
    """Median [s] of n end-to-end solves (parse, solve, verification, reply dict) and the last plan."""
    from .reply import reply_from_plan
    from .request import parse as parse_request

    def once():
        r = parse_request(request)
        plan = jp.solve(r.problem, r.transcription)
        reply_from_plan(r, plan, sent=jp.resampled(plan, r.problem, r.samples), model=jp.model(r.problem.params),
                        settings=jp.settings)
        return plan
    once()
    return _median_call(once, n)


def continue_request(req: dict[str, Any], stored, at: float) -> dict[str, Any]:
    """A ``continue`` of the stored plan (:class:`~planner.store.StoredPlan`) ``at`` [s] in, from its
    own state there (linear between samples), the time left as duration (its ``plan_id`` is a
    placeholder: the bench hands the plan over itself)."""
    x = np.stack([np.interp(at, stored.t, stored.x[:, j]) for j in range(12)])
    return dict(req, id=f"{req.get('id', 'request')}-replan", start={"pose": x[:6].tolist(), "velocity": x[6:].tolist()},
                duration=float(np.sum(stored.horizons)) - at, **{"continue": {"id": "bench-1", "at": at}})


def fixed_costs(jp: Planner, request: dict[str, Any], replan: dict[str, Any], continued, reps: int
                ) -> dict[str, Any]:
    """Where the milliseconds of a cold capture with gains and of a replan (continue, hold, gains)
    go: each stage timed alone (medians of ``reps``) on the same plans, in the order a worker runs
    them. The Ipopt call's fixed cost is the call on its own optimum with its multipliers (it
    converges at once)."""
    from . import feedback as fb
    from . import verify as ver
    from .api import resume_of
    from .reply import reply_from_plan
    from .request import parse as parse_request
    from .solve import precheck, resume_multipliers, resumed_problem

    encode = orjson.dumps  # as service.protocol.encode

    def stages(req_dict: dict[str, Any], resume_from) -> dict[str, float]:
        r = parse_request(req_dict)
        resume = resume_of(r, resume_from)[0] if resume_from is not None else None
        plan = jp.solve(r.problem, r.transcription, resume=resume)
        pr = r.problem if resume is None else resumed_problem(r.problem, resume)
        nlp = jp.nlp(pr, r.transcription)[0]
        frac = plan.solver_state.frac
        model = jp.model(pr.params)
        S = jp.settings
        payload = ver.problem_samples(pr, plan.phase)[0]
        pts = np.linspace(0.0, float(plan.t[-1]), len(plan.t) + (len(plan.t) - 1) * S["verification"]["check_points_per_interval"])
        dense = plan.sample(pts)
        f = S["feedback"]
        w = fb.Weights.from_settings(S, r.feedback_q, r.feedback_r)
        A, B = fb.linearization(pr.params, payload, plan.x, plan.a, plan.tau, settings=S)
        q, rr = np.asarray(w.Q), np.asarray(w.R)
        c = 1.0 / math.sqrt(q.max() * rr.max())
        Q, R = np.diag(q * c), np.diag(rr * c)
        P_end = fb.stationary_cost(A[-1], B[-1], Q, R)
        reply = reply_from_plan(r, plan, model=model, settings=S)  # with its gains: what is encoded
        plain = parse_request({**req_dict, "reply": {"fields": [k for k in _GAIN_FIELDS if k != "gain"]}})
        if resume is None:
            guess = lambda: jp.guess(nlp, pr, frac)  # noqa: E731 - one stage each
        else:
            guess = lambda: (jp._guess_from_remainder(nlp, pr, frac, resume),  # noqa: E731
                             resume_multipliers(nlp, resume, frac, S))
        st = plan.solver_state
        timed = {
            "parse + schema": lambda: parse_request(req_dict),
            "precheck": lambda: precheck(pr, model, S),
            "guess (+ multipliers mapped)": guess,
            "verification": lambda: ver.verify(pr.params, plan.t, plan.x, plan.tau, payload, pr.constraints, S),
            "  limit checks (compiled, 401 points)": lambda: ver.limit_report(
                pr.params, dense["x"], dense["tau"], np.asarray(pr.payload), pr.constraints, pts, S),
            "reply dict (arrays, peaks; no gains)": lambda: reply_from_plan(plain, plan, model=model, settings=S),
            "gains": lambda: fb.gains(pr.params, payload, plan.t, plan.x, plan.a, plan.tau, w, f["substep"],
                                      max_pole=f["pole_per_cycle"] * f["control_rate"], settings=S),
            "  linearization (compiled)": lambda: fb.linearization(pr.params, payload, plan.x, plan.a, plan.tau,
                                                                   settings=S),
            "  one stationary design (ARE)": lambda: fb.stationary_cost(A[-1], B[-1], Q, R),
            "  Riccati sweep": lambda: fb.riccati(plan.t, A, B, Q, R, P_end, f["substep"]),
            "JSON encode (orjson)": lambda: encode(reply),
        }
        out = {k: _median_call(fn, reps)[0] * 1e3 for k, fn in timed.items()}
        runs = [jp.solve(r.problem, r.transcription, resume=resume).solver for _ in range(reps)]
        out["Ipopt call"] = statistics.median(s.solve_time for s in runs) * 1e3
        out["Ipopt iterations"] = statistics.median(s.iterations for s in runs)
        zero = [nlp.solve(pr, frac, st.x, lam_x=st.lam_x, lam_g=st.lam_g)[0] for _ in range(reps)]
        out["Ipopt fixed cost (on its optimum)"] = statistics.median(z.solve_time for z in zero) * 1e3
        out["  its iterations"] = statistics.median(z.iterations for z in zero)
        out["reply bytes [kB]"] = len(encode(reply)) / 1e3
        return out

    a, b = stages(request, None), stages(replan, continued)
    order = ["parse + schema", "precheck", "guess (+ multipliers mapped)", "Ipopt call", "Ipopt iterations",
             "Ipopt fixed cost (on its optimum)", "  its iterations", "verification",
             "  limit checks (compiled, 401 points)", "reply dict (arrays, peaks; no gains)", "gains",
             "  linearization (compiled)", "  one stationary design (ARE)", "  Riccati sweep", "JSON encode (orjson)",
             "reply bytes [kB]"]
    return {"title": "planner: where the milliseconds go, capture HS40 cold with gains and its replan 0.25 s along "
                     "(continue, hold 0.05 s, gains), compiled code",
            "columns": ["stage", "capture cold + gains [ms]", "replan [ms]"],
            "rows": [[k, round(a[k], 2), round(b[k], 2)] for k in order],
            "notes": (f"each stage timed alone, medians of {reps}, in one run on a shared machine; the gains' design "
                      "makes 3 to 6 stationary designs (the bandwidth check at the first, middle and last sample) "
                      "besides the sweep.")}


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
