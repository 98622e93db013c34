"""The planner: cached NLPs per problem shape, initial guesses, mesh refinement, verdicts.

:class:`Planner` is built once (per process, with its settings) and solves many problems;
:meth:`Planner.solve` returns a :class:`~planner.results.Plan` whatever happens (solved,
infeasible, timeout, solver_failed), with the last iterate when there is one. It sees the
solver only through the four outcomes of :mod:`planner.backends`, the NLP's variables only
through its :class:`~planner.layout.Layout`, and the limits through :mod:`planner.limits`. The
deadline (time.monotonic) is looked at before every expensive step: the a-priori checks, an NLP
build, the guess, the solve (which the backend also stops) and the verification.
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import math
import time
from typing import Any

import casadi as ca
import numpy as np

from models import Model, Params
from models import kinematics as kin

from . import limits as lim_
from . import verify as ver
from .backends import BackendResult, Outcome
from .config import Settings, default_settings
from .problem import Problem, Transcription, capture_horizon, stop_time, x_min_coaxial
from .results import Plan, SolverState, SolverStats
from .transcription import CollocationNLP, Shape

__all__ = ["Plan", "Planner", "precheck", "warm_multipliers"]

log = logging.getLogger(__name__)

_OUT_OF_TIME = "the wall-clock budget ran out"


def precheck(problem: Problem, model: Model, settings: Settings) -> str | None:
    """Cheap a-priori feasibility checks; the reason when the problem is certainly infeasible."""
    p = problem.params
    x0 = problem.x0
    payload = np.asarray(problem.payload)
    cons = problem.constraints
    # The start (and a fixed goal) must lie inside the workspace, the start rate within limits.
    zero_u = np.zeros((1, 6))
    lim = ver.limit_report(p, x0[None, :], zero_u, payload, cons - {"interface", "torque"}, np.zeros(1), settings)
    for name, v in lim["violations"].items():
        if v > 0:
            return lim_.limit_message(name, lim["worst"][name], "at the start state")
    last = problem.phases[-1]
    if np.all(np.array(last.end_lb) == np.array(last.end_ub)):
        goal = np.concatenate([last.end_ub, np.zeros(6)])
        lim = ver.limit_report(p, goal[None, :], zero_u, payload, cons & {"stroke", "cone", "singularity"}, None,
                               settings)
        for name, v in lim["violations"].items():
            if v > 0:
                return lim_.limit_message(name, lim["worst"][name], "at the goal pose")
    m_p = float(payload[0])
    weight = m_p * float(np.linalg.norm(p.g))
    if "interface" in cons and weight > 0:
        # At rest the interface carries the payload's whole weight, in whatever orientation.
        cap = math.hypot(p.axial_max, p.lateral_max)
        if weight > cap:
            return (f"interface axial load: at rest the interface carries the payload's weight {weight:.0f} N, "
                    f"more than any orientation allows (axial_max {p.axial_max:.0f} N with lateral_max "
                    f"{p.lateral_max:.0f} N: at most {cap:.0f} N)")
    if problem.phases[0].kind == "capture":
        v = np.asarray(problem.start_velocity)
        R = np.array(kin.rotation(ca.DM(problem.start_pose[3:6])))
        c_p = payload[1:4]
        vp = v[0:3] + np.cross(v[3:6], R @ c_p)
        if v[0] > 0:
            return (f"separating: the ring moves away from the base at latching (v_x = {v[0]:+.4f} m/s); "
                    f"capture needs a closing contact (v_x <= 0)")
        if "interface" in cons and m_p > 0:
            reason = _impulse_check(problem, vp, m_p, settings)
            if reason is not None:
                return reason
            room = problem.start_pose[0] - x_min_coaxial(p)
            e_axial = 0.5 * m_p * vp[0] ** 2
            e_avail = p.axial_max * (room + settings["precheck"]["axial_room_slack"])
            if e_axial > e_avail:
                return (f"interface axial load: stopping the payload's axial kinetic energy {e_axial:.1f} J within "
                        f"the stroke left ({room:.3f} m) needs more than axial_max = {p.axial_max:.0f} N "
                        f"(at most {e_avail:.1f} J)")
    return None


def _impulse_check(problem: Problem, vp: np.ndarray, m_p: float, settings: Settings) -> str | None:
    """The capture must bring the payload's momentum m_p vp [N s] to rest within the phase's
    longest horizon T: only the interface force acts on the vehicle (and its weight), so
    m_p |vp| <= T (|F|max + m_p |g|), with |F| at most hypot(axial_max, lateral_max) (times the
    verification's limit tolerance). A necessary condition: the reason when it fails."""
    p = problem.params
    T = float(problem.phases[0].duration_max)
    impulse = m_p * float(np.linalg.norm(vp))
    cap = math.hypot(p.axial_max, p.lateral_max) * (1 + settings["verification"]["limit_tolerance"])
    avail = T * (cap + m_p * float(np.linalg.norm(p.g)))
    if impulse <= avail:
        return None
    return (f"interface axial load: stopping the payload's momentum {impulse:.0f} N s within the capture's "
            f"{T:.3f} s needs an average interface force of {impulse / T:.0f} N, more than the interface "
            f"carries (axial_max {p.axial_max:.0f} N with lateral_max {p.lateral_max:.0f} N: at most "
            f"{math.hypot(p.axial_max, p.lateral_max):.0f} N)")


def warm_multipliers(nlp: CollocationNLP, frac: np.ndarray, warm: Plan | None, settings: Settings
                     ) -> dict[str, np.ndarray]:
    """The bound and constraint multipliers of a previous solve for this NLP's backend
    ({"lam_x": (nv,), "lam_g": (ng,)}), when ``warm`` holds the backend's state of the same
    shape and mesh (and settings ``solver.warm_start_multipliers`` is on); else {} (a start
    from the primal guess alone). With them a re-plan of the same or a neighbouring problem
    takes 1-4 iterations where a cold one takes 10-12."""
    st = warm.solver_state if warm is not None else None
    if st is None or not settings["solver"].get("warm_start_multipliers", True) or not st.fits(nlp.shape, frac):
        return {}
    return {"lam_x": st.lam_x, "lam_g": st.lam_g}


class Planner:
    """Builds NLPs per shape (kept in an LRU cache) and solves problems with verification.

    Parameters
    ----------
    settings : the planner settings (default: planner/settings.toml).
    cache_size : number of built NLPs kept (each a few MB).
    """

    def __init__(self, settings: Settings | None = None, cache_size: int = 16):
        self.settings = settings if settings is not None else default_settings()
        self._nlps: collections.OrderedDict[Shape, CollocationNLP] = collections.OrderedDict()
        self._models: dict[str, Model] = {}
        self.cache_size = cache_size
        self._guess_fn = _guess_function()

    def model(self, params: Params) -> Model:
        """The model of a parameter set (built once)."""
        key = params.digest()
        if key not in self._models:
            self._models[key] = Model(params)
        return self._models[key]

    def nlp(self, problem: Problem, tr: Transcription) -> tuple[CollocationNLP, bool]:
        """The built NLP of the problem's shape, and whether it came from the cache."""
        shape = Shape.of(problem, tr)
        if shape in self._nlps:
            self._nlps.move_to_end(shape)
            return self._nlps[shape], True
        nlp = CollocationNLP(problem.params, shape, self.settings)
        self._nlps[shape] = nlp
        while len(self._nlps) > self.cache_size:
            self._nlps.popitem(last=False)
        return nlp, False

    def cached_shapes(self) -> tuple[Shape, ...]:
        """The shapes whose NLP is built, oldest first."""
        return tuple(self._nlps)

    # -- guesses ------------------------------------------------------------------------
    def guess(self, nlp: CollocationNLP, problem: Problem, frac: np.ndarray) -> np.ndarray:
        """A cheap physical guess: per phase a cubic Hermite pose path from the phase's start
        state to its end at rest (capture: to where constant deceleration stops), torques by
        inverse dynamics along it."""
        p = problem.params
        P = len(problem.phases)
        T = np.empty(P)
        q0, w0 = np.asarray(problem.start_pose, float), np.asarray(problem.start_velocity, float)
        X_all, A_all = [], []
        L = nlp.layout
        ends = L.phase_end_points()
        starts = np.concatenate([[0], ends[:-1]])
        d = L.points_per_interval
        for k, ph in enumerate(problem.phases):
            lo, hi = ph.duration_min, ph.duration_max
            qdot0 = np.array(ca.DM(self._guess_fn["pose_rate"](q0, w0))).ravel()
            if lo == hi:
                Tk = lo
            elif ph.kind == "capture":
                Tk = capture_horizon(p, q0, w0, self.settings)
            elif problem.weight_time > 0:
                Tk = self._toppra_horizon(problem, q0, ph) or math.sqrt(max(lo, 1e-3) * hi)
            else:
                Tk = math.sqrt(max(lo, 1e-3) * hi)
            Tk = float(np.clip(Tk, lo, hi))
            T[k] = Tk
            lb, ub = np.array(ph.end_lb), np.array(ph.end_ub)
            # Capture: come to rest within stroke_use of the axial room, then hold.
            Ts = min(Tk, stop_time(p, q0, w0, self.settings)) if ph.kind == "capture" else Tk
            stop = q0 + 0.5 * Ts * qdot0
            qg = np.where(np.isfinite(lb) & (lb == ub), lb, np.clip(stop, lb, ub))
            # Local times of this phase's points.
            i0, i1 = starts[k] // d, ends[k] // d
            fr = frac[i0:i1]
            tl = np.concatenate([[0.0], np.cumsum(fr)]) * Tk
            pts = [0.0]
            for i in range(len(fr)):
                pts.extend(tl[i] + (tl[i + 1] - tl[i]) * L.taus[1:])
            pts = np.array(pts)
            out = self._guess_fn["path"].map(len(pts))(q0, qdot0, qg, Ts, ca.DM(np.minimum(pts, Ts)).T)
            X = np.array(out[0]).T
            A = np.array(out[1]).T
            A[pts > Ts] = 0.0
            if k > 0:
                X, A = X[1:], A[1:]
            X_all.append(X)
            A_all.append(A)
            q0, w0 = qg, np.zeros(6)
        X = np.vstack(X_all)
        A = np.vstack(A_all)
        model = self.model(p)
        n = len(X)
        U = np.array(model.functions["inverse_dynamics_pose"].map(n)(
            X[:, 0:6].T, X[:, 6:12].T, A.T, np.zeros((6, n)), np.tile(np.asarray(problem.payload)[:, None], (1, n)))).T
        return L.pack(T, X, A, L.knot_controls(U))

    def _toppra_horizon(self, problem: Problem, q0: np.ndarray, ph) -> float | None:
        """TOPP-RA's time-optimal traversal of the straight pose path of a rest-to-rest phase
        (the guess of a free horizon under a time objective), or None when it has none."""
        from .retime import retime

        lb, ub = np.array(ph.end_lb), np.array(ph.end_ub)
        goal = np.where(lb == ub, lb, np.clip(q0, lb, ub))
        if np.allclose(goal, q0):
            return None
        g = self.settings["guess"]
        path = np.linspace(q0, goal, g["toppra_waypoints"])
        rt = retime(path, params=problem.params, payload=np.asarray(problem.payload),
                    interface="interface" in problem.constraints, samples=2)
        return None if rt.duration is None else rt.duration * g["toppra_slack"]

    # -- solve --------------------------------------------------------------------------
    def solve(self, problem: Problem, tr: Transcription, *, deadline: float = math.inf,
              warm: Plan | None = None) -> Plan:
        """Solve, verify by re-simulation, refine the mesh where the error is, and decide.

        deadline : time.monotonic() past which the answer is a timeout (with the last verified
        iterate when there is one).
        """
        t_start = time.perf_counter()
        S = self.settings
        vs = S["verification"]
        intervals = list(tr.per_phase(len(problem.phases)))
        stats = SolverStats(method=tr.method, intervals=tuple(intervals),
                            degree=tr.degree if tr.method == "legendre-gauss-radau" else None)

        def done(**kw: Any) -> SolverStats:
            return dataclasses.replace(stats, wall_time=time.perf_counter() - t_start, **kw)

        def out_of_time() -> bool:
            return time.monotonic() > deadline

        if out_of_time():
            return _timeout(None, done())
        model = self.model(problem.params)
        reason = precheck(problem, model, S)
        if reason is not None:
            return Plan(status="infeasible", reason=reason, solver=done())
        fracs = [np.full(n, 1.0 / n) for n in intervals]
        guess_plan = warm
        last: Plan | None = None
        for attempt in range(int(vs["max_refinements"]) + 1):
            tr_k = dataclasses.replace(tr, intervals=tuple(intervals))
            if out_of_time():
                return _timeout(last, done())
            nlp, cached = self.nlp(problem, tr_k)
            if not cached:
                stats = dataclasses.replace(stats, build_time=stats.build_time + nlp.build_time, cached=False)
            frac = np.concatenate(fracs)
            if out_of_time():
                return _timeout(last, done())
            if guess_plan is not None and guess_plan.t is not None:
                v0 = self._guess_from_plan(nlp, problem, frac, guess_plan)
            else:
                v0 = self.guess(nlp, problem, frac)
            if out_of_time():
                return _timeout(last, done())
            res, given = nlp.solve(problem, frac, v0, deadline=deadline,
                                   **warm_multipliers(nlp, frac, guess_plan, S))
            stats = dataclasses.replace(stats, status=res.status, iterations=stats.iterations + res.iterations,
                                        solve_time=stats.solve_time + res.solve_time, intervals=tuple(intervals))
            L = nlp.layout
            T, X, A, U = L.unpack(res.x)
            t = L.times(T, frac)
            J = nlp.torque_integral(res.x, given["p"])
            obj = problem.weight_torque * J + problem.weight_time * float(np.sum(T))
            iterate = dict(t=t, x=X, a=A, tau=U, horizons=T, phase=L.point_phase(), objective=obj, torque_integral=J,
                           solver_state=SolverState(shape=nlp.shape, frac=frac, x=res.x, lam_x=res.lam_x,
                                                    lam_g=res.lam_g))
            if res.outcome is Outcome.TIMEOUT:
                return _timeout(Plan(status="timeout", solver=stats, **iterate), done())
            if res.outcome is Outcome.INFEASIBLE:
                reason = self._infeasibility_reason(nlp, problem, res, given, t)
                return Plan(status="infeasible", reason=reason, solver=done(), **iterate)
            if res.outcome is Outcome.FAILED:
                return Plan(status="solver_failed", solver=done(), **iterate,
                            reason=f"{_backend_label(nlp.backend_name)} stopped with {res.status} after {res.iterations} iterations")
            if out_of_time():
                return _timeout(last, done())
            checked = ver.verify(problem.params, t, X, U, np.asarray(problem.payload), problem.constraints, S)
            v = checked.verification
            last = Plan(status="solved" if v.passed else "solver_failed", verification=v, solver=stats, **iterate)
            if v.passed:
                break
            if v.max_limit_violation > vs["limit_tolerance"] and \
                    v.max_pose_error <= vs["pose_tolerance"] and v.max_angle_error <= vs["angle_tolerance"]:
                # The motion is accurate but a limit is crossed between nodes: where the limit
                # binds is not localized here; refine uniformly.
                bad = np.ones(L.n_int, dtype=bool)
            else:
                # Localize: intervals whose end sample's error grew past a share of the largest growth.
                d = L.points_per_interval
                e = checked.sample_error[d::d]
                growth = np.diff(np.concatenate([[0.0], e]))
                bad = growth > S["refinement"]["share"] * max(growth.max(), 1e-300)
            if attempt == int(vs["max_refinements"]):
                break
            stats = dataclasses.replace(stats, refinements=stats.refinements + 1)
            intervals, fracs = _refine(intervals, fracs, bad, int(vs["refine_factor"]), S["grid"]["max_intervals"])
            guess_plan = last
        assert last is not None
        if last.status != "solved":
            v = last.verification
            reason = (f"verification failed after {stats.refinements} mesh refinements: pose error "
                      f"{v.max_pose_error * 1e3:.3f} mm, angle error {math.degrees(v.max_angle_error):.4f} deg, "
                      f"limit violation {v.max_limit_violation:.2e}")
            return dataclasses.replace(last, reason=reason, solver=done())
        return dataclasses.replace(last, solver=done())

    def _guess_from_plan(self, nlp: CollocationNLP, problem: Problem, frac: np.ndarray, plan: Plan) -> np.ndarray:
        """A previous plan (same phases) on this NLP's points: states by cubic Hermite with the
        plan's derivatives, twist rates and torques linearly (:meth:`Plan.sample`)."""
        T = np.asarray(plan.horizons, float)
        L = nlp.layout
        if len(T) != L.n_phases:
            return self.guess(nlp, problem, frac)
        s = plan.sample(np.clip(L.times(T, frac), 0.0, plan.t[-1]))
        X = s["x"]
        X[0] = problem.x0
        return L.pack(T, X, s["a"], L.knot_controls(s["tau"]))

    def _infeasibility_reason(self, nlp: CollocationNLP, problem: Problem, res: BackendResult,
                              given: dict[str, np.ndarray], t: np.ndarray) -> str:
        """Name the limits that bind at the last iterate, with figures.

        A limit binds where its constraint sits at its bound with a nonzero multiplier (the
        restoration phase's answer to "which limits keep the motion from being feasible");
        violated limits are named first.
        """
        p = problem.params
        L = nlp.layout
        inf_s = self.settings["infeasibility"]
        g, lbg, ubg, lam = res.g, given["lbg"], given["ubg"], res.lam_g
        with np.errstate(invalid="ignore"):
            viol = np.maximum(lbg - g, g - ubg)
        viol = np.where(np.isfinite(viol), viol, 0.0)
        gap = np.minimum(np.abs(g - lbg), np.abs(ubg - g))
        active = np.where((gap <= inf_s["active_tolerance"]) | (viol > 0), np.abs(lam), 0.0)
        path_v, path_a, path_g = L.path_values(viol), L.path_values(active), L.path_values(g)
        tp = t[L.path_points]
        found = []
        for lim, sl in zip(lim_.POINT_LIMITS, lim_.path_layout().values()):
            score_v, score_a = path_v[:, sl], path_a[:, sl]
            score = np.where(score_v > 1e-6, 1e6 + score_v, score_a)
            if score.size and score.max() > 1e-9:
                k, j = np.unravel_index(int(np.argmax(score)), score.shape)
                found.append((float(score[k, j]), lim.message(p, float(path_g[k, sl][j]), int(j), float(tp[k]))))
        T, X, A, U = L.unpack(res.x)
        Uk = L.knot_controls(U)
        for lim in lim_.LIMITS:
            if lim.where != "knot" or lim.switch not in problem.constraints:
                continue
            lamU = np.abs(res.lam_x[L.u_index])
            if lamU.max() > 1e-9:
                k, j = np.unravel_index(int(np.argmax(lamU)), lamU.shape)
                found.append((float(lamU[k, j]), lim.message(p, float(Uk[k, j]), int(j), float(t[L.u_points[k]]))))
        for k, ph in enumerate(problem.phases):
            lamT = abs(res.lam_x[L.T_index[k]])
            if lamT > 1e-9 and T[k] >= ph.duration_max * (1 - 1e-6):
                what = "fixed at" if ph.duration_min == ph.duration_max else "at its maximum"
                found.append((float(lamT), f"horizon: phase {k} ({ph.kind}) {what} {ph.duration_max:.3f} s"))
        found.sort(key=lambda f: -f[0])
        parts = [msg for _, msg in found[:inf_s["report"]]]
        if not parts:
            parts.append("the motion cannot be brought to rest within the limits")
        return f"{_backend_label(nlp.backend_name)}: {res.status}; binding: " + "; ".join(parts)


def _backend_label(name: str) -> str:
    return {"ipopt": "Ipopt"}.get(name, name)


def _timeout(last: Plan | None, stats: SolverStats) -> Plan:
    if last is None:
        return Plan(status="timeout", reason=_OUT_OF_TIME, solver=stats)
    return dataclasses.replace(last, status="timeout", reason=_OUT_OF_TIME, solver=stats)


def _refine(intervals: list[int], fracs: list[np.ndarray], bad: np.ndarray, factor: int, cap: int
            ) -> tuple[list[int], list[np.ndarray]]:
    """Split the flagged intervals into ``factor`` equal parts (per phase, up to ``cap``)."""
    out_n, out_f = [], []
    i = 0
    for n, f in zip(intervals, fracs):
        b = bad[i:i + n]
        i += n
        nf = []
        for fi, bi in zip(f, b):
            nf.extend([fi / factor] * factor if bi else [fi])
        if len(nf) > cap:
            nf = list(f)
        out_n.append(len(nf))
        out_f.append(np.array(nf))
    return out_n, out_f


def _guess_function() -> dict[str, ca.Function]:
    """Cubic Hermite pose path from (q0, qdot0) to (qg, 0) over T: states and twist rates."""
    q0, qd0, qg = ca.SX.sym("q0", 6), ca.SX.sym("qd0", 6), ca.SX.sym("qg", 6)
    T, t = ca.SX.sym("T"), ca.SX.sym("t")
    s = t / T
    h00, h10, h01 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s, -2 * s ** 3 + 3 * s ** 2
    q = h00 * q0 + h10 * T * qd0 + h01 * qg
    qd = ca.jacobian(q, t)
    qdd = ca.jacobian(qd, t)
    E = kin.euler_rate_matrix(q[3:6])
    om = ca.mtimes(E, qd[3:6])
    om_d = ca.jacobian(om, t)
    x = ca.vertcat(q, qd[0:3], om)
    a = ca.vertcat(qdd[0:3], om_d)
    f = ca.Function("guess_path", [q0, qd0, qg, T, t], [x, a])
    w = ca.SX.sym("w", 6)
    qq = ca.SX.sym("q", 6)
    return {"path": f, "pose_rate": ca.Function("pose_rate", [qq, w], [kin.pose_rate(qq, w)])}
