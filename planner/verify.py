"""Verification of a plan: re-simulate the dynamics under its torques and re-check every limit.

The re-simulation integrates the forward dynamics of the model (``forward_dynamics_pose``: the
twist rate solved from the equations of motion, not the planner's collocation equations) from
the plan's start state, under the torque the reply declares: linear interpolation between the
samples. The integrator is settings ``verification.integrator``: ``"rk4"``, the compiled
fixed-step RK4 of :mod:`planner.simulate` with its step-doubling error bound (a plan passes only
when its error plus that bound is within the tolerance; when the bound cannot be made small
enough, CVODES takes over), or ``"cvodes"`` at tight tolerances (:class:`Simulator`). Limits are re-evaluated on the simulated motion (at
the samples and between them) against the parameter values themselves, not the tightened ones
the NLP used. The same code checks a reply received from anywhere (:func:`check_reply`).

:func:`verify` returns a :class:`Verified`: the typed :class:`~planner.results.Verification`
(the reply's ``verification``) and the diagnostics mesh refinement needs. The limits checked are
those of the registry :mod:`planner.limits`.

With failed drives (``faults``) the re-simulation is the motion the faults make
(:func:`planner.simulate.fault_dynamics`): the commands of the drives left, linear between the
samples, a free drive's zero, a shorted drive's -drive_damping alpha_dot of the simulated state,
a locked leg held with its reaction solved from the constraint at every step. The limits are
checked on the torque each drive gives along that motion: a weak drive's within its scaled
limits, the drives that give no command outside the drive limits, a locked drive's reaction
within ``brake_torque`` (the ``brake`` check).
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Mapping, Sequence

import casadi as ca
import numpy as np

from models import PAYLOAD_SIZE, Model, Params, default, payload_from_request
from models import dynamics as dyn
from models import kinematics as kin

from . import simulate as rk
from .config import Settings, default_settings
from .limits import LIMITS
from .limits import check as check_limits
from .problem import Faults
from .results import Verification

__all__ = ["Simulator", "Verified", "verify", "check_reply", "limit_report", "interface_from_accel", "state_errors",
           "torque_rates", "phase_samples", "problem_samples", "release"]


class Simulator:
    """Forward simulation of the mechanism under piecewise-linear torques, for one parameter set."""

    def __init__(self, params: Params, settings: Settings | None = None):
        self.params = params
        self.model = Model(params)
        v = (settings if settings is not None else default_settings())["verification"]
        n = int(v["check_points_per_interval"])
        x = ca.SX.sym("x", 12)
        u0, u1 = ca.SX.sym("u0", 6), ca.SX.sym("u1", 6)
        h = ca.SX.sym("h")
        pl = ca.SX.sym("payload", PAYLOAD_SIZE)
        s = ca.SX.sym("s")
        q, w = x[0:6], x[6:12]
        tau = u0 + s * (u1 - u0)
        a = dyn.forward_dynamics_pose(params, q, w, tau, ca.DM.zeros(6), pl)
        ode = h * ca.vertcat(kin.pose_rate(q, w), a)
        dae = {"x": x, "t": s, "p": ca.vertcat(u0, u1, h, pl), "ode": ode}
        grid = list(np.linspace(0.0, 1.0, n + 1)[1:])
        opts = {"reltol": v["integrator_reltol"], "abstol": v["integrator_abstol"], "max_num_steps": 100000}
        self.n_sub = n
        self.integrator = ca.integrator("resim", "cvodes", dae, 0.0, grid, opts)
        self.accel = _limit_model(params).accel
        # With failed drives (built on first use): the same with the drives' damping and locks.
        dl = ca.SX.sym("drives", rk.N_DRIVES)
        a_f = rk.fault_dynamics(params, x, tau, dl[0:6], dl[6:12], pl)[0]
        self._fault_dae = {"x": x, "t": s, "p": ca.vertcat(u0, u1, h, pl, dl),
                           "ode": h * ca.vertcat(kin.pose_rate(q, w), a_f)}
        self._grid, self._opts, self._fault_integrator = grid, opts, None

    def simulate(self, t: np.ndarray, tau: np.ndarray, x0: np.ndarray, payload: np.ndarray,
                 restart: np.ndarray | None = None, drives: tuple[np.ndarray, np.ndarray] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Integrate from x0 (12,) under tau (N, 6) linear between times t (N,).

        Returns the states at the samples (N, 12), and the states, torques and times at the
        sub-sample check points (M, 12), (M, 6), (M,). With ``restart`` (N, 12), every
        segment starts from restart[k] instead of where the previous one ended (segment-wise
        re-simulation, for dynamics that are unstable in open loop). ``payload`` : (10,), or
        (N, 10) per sample, the segment from t[k] to t[k + 1] carrying payload[k + 1] (that of
        the phase it belongs to: a release drops the payload after its sample). ``drives`` :
        with failed drives, (damping (6,), lock flags (6,)), as :meth:`planner.simulate.RKSimulator.run`.
        """
        per = _per_sample(payload, N := len(t))
        integrator, extra = self.integrator, np.zeros(0)
        if drives is not None:
            if self._fault_integrator is None:
                self._fault_integrator = ca.integrator("resim_faults", "cvodes", self._fault_dae, 0.0, self._grid,
                                                       self._opts)
            integrator, extra = self._fault_integrator, np.concatenate([np.asarray(v, float) for v in drives])
        X = np.empty((N, 12))
        X[0] = x0
        sub_x, sub_u, sub_t = [], [], []
        x = np.asarray(x0, float)
        fr = np.linspace(0.0, 1.0, self.n_sub + 1)[1:]
        for k in range(N - 1):
            if restart is not None:
                x = np.asarray(restart[k], float)
            h = float(t[k + 1] - t[k])
            if h <= 0:
                raise ValueError(f"sample times must increase (t[{k}] = {t[k]}, t[{k + 1}] = {t[k + 1]})")
            pvec = np.concatenate([tau[k], tau[k + 1], [h], per[k + 1], extra])
            out = np.array(integrator(x0=x, p=pvec)["xf"])  # (12, n_sub)
            sub_x.append(out.T)
            sub_u.append(tau[k][None, :] + fr[:, None] * (tau[k + 1] - tau[k])[None, :])
            sub_t.append(t[k] + fr * h)
            x = out[:, -1]
            X[k + 1] = x
        return X, np.vstack(sub_x), np.vstack(sub_u), np.concatenate(sub_t)


def _per_sample(payload: np.ndarray, n: int) -> np.ndarray:
    """A payload (10,) or per-sample payloads (n, 10) as (n, 10)."""
    pl = np.asarray(payload, float)
    return np.tile(pl, (n, 1)) if pl.ndim == 1 else pl


@functools.lru_cache(maxsize=8)
def _simulator(params: Params, settings: Settings) -> Simulator:
    return Simulator(params, settings)


@dataclasses.dataclass(frozen=True)
class _LimitModel:
    """What the limit checks evaluate, for one parameter set: the model's functions and the
    twist rate (forward dynamics) at a state under a torque, accel(x (12), tau (6), payload) -> (6,);
    the torque each drive gives with failed drives, drive_torques(x (12), u (6), payload, damping
    (6), lock (6)) -> (6,) (:func:`planner.simulate.fault_dynamics`)."""

    model: Model
    accel: ca.Function
    drive_torques: ca.Function


@functools.lru_cache(maxsize=8)
def _limit_model(params: Params) -> _LimitModel:
    xs, us, pl = ca.SX.sym("x", 12), ca.SX.sym("tau", 6), ca.SX.sym("payload", PAYLOAD_SIZE)
    a_s = dyn.forward_dynamics_pose(params, xs[0:6], xs[6:12], us, ca.DM.zeros(6), pl)
    dm, lk = ca.SX.sym("damping", 6), ca.SX.sym("lock", 6)
    tau_f = rk.fault_dynamics(params, xs, us, dm, lk, pl)[1]
    return _LimitModel(Model(params), ca.Function("accel", [xs, us, pl], [a_s]),
                       ca.Function("drive_torques", [xs, us, pl, dm, lk], [tau_f]))


def torque_rates(t: np.ndarray | None, U: np.ndarray) -> np.ndarray:
    """Rate [N m/s] of the torque linear between samples, (M, 6): at each sample (in any order,
    times t (M,)) the rate over the segment from the sample before it in time; 0 at the first
    sample, at repeated times and without times."""
    U = np.asarray(U, float)
    out = np.zeros_like(U)
    if t is None or len(U) < 2:
        return out
    t = np.asarray(t, float)
    order = np.argsort(t, kind="stable")
    ts, Us = t[order], U[order]
    dt = np.diff(ts)
    rate = np.zeros_like(Us)
    ok = dt > 0
    rate[1:][ok] = (Us[1:][ok] - Us[:-1][ok]) / dt[ok][:, None]
    out[order] = rate
    return out


class _Samples(Mapping[str, np.ndarray]):
    """What the limit checks read at sampled states X (M, 12) under torques U (M, 6) at times t
    (M,) (or None), computed on first use: tau, tau_rate (:func:`torque_rates`), L, alpha_dot,
    cone_base, cone_ring [rad], det, interface (M, 4); drive_scale (6,), each drive's limit
    factor, when given (failed drives)."""

    def __init__(self, sim: "_LimitModel", X: np.ndarray, U: np.ndarray, payload: np.ndarray,
                 t: np.ndarray | None = None, drive_scale: np.ndarray | None = None):
        self.sim, self.X, self.U, self.payload, self.t = sim, X, U, payload, t
        self._cache: dict[str, np.ndarray] = {"tau": U}
        if drive_scale is not None:
            self._cache["drive_scale"] = np.asarray(drive_scale, float)

    def _ik(self) -> None:
        ik = self.sim.model.functions["inverse_kinematics"].map(len(self.X))(self.X[:, 0:6].T)
        self._cache.update(L=np.array(ik[1]).T, cone_base=np.array(ik[3]).T, cone_ring=np.array(ik[4]).T)

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._cache:
            F, M, q, w = self.sim.model.functions, len(self.X), self.X[:, 0:6].T, self.X[:, 6:12].T
            if key in ("L", "cone_base", "cone_ring"):
                self._ik()
            elif key == "alpha_dot":
                self._cache[key] = np.array(F["input_rates"].map(M)(q, w)).T
            elif key == "det":
                self._cache[key] = np.array(F["singularity"].map(M)(q)).ravel()
            elif key == "interface":
                self._cache[key] = _interface_loads(self.sim, self.X, self.U, self.payload)
            elif key == "tau_rate":
                self._cache[key] = torque_rates(self.t, self.U)
            else:
                raise KeyError(key)
        return self._cache[key]

    def __iter__(self):
        return iter(("tau", "tau_rate", "L", "alpha_dot", "cone_base", "cone_ring", "det", "interface"))

    def __len__(self) -> int:
        return 8


def limit_report(params: Params, X: np.ndarray, U: np.ndarray, payload: np.ndarray,
                 enabled: frozenset[str] | None = None, t: np.ndarray | None = None,
                 settings: Settings | None = None, drive_scale: np.ndarray | None = None) -> dict[str, Any]:
    """Relative violations of every enabled limit (0 where it holds) on states X (M, 12) under
    torques U (M, 6), the checks of :mod:`planner.limits`; ``drive_scale`` (6,) each drive's
    limit factor (``Faults.limit_scale``; None: 1).

    Returns {"violations": {key: relative excess}, "worst": {key: {value, limit, leg, t}}}.
    The twist rate at each state comes from the forward dynamics (for the interface loads).
    """
    enabled = enabled if enabled is not None else frozenset(lim.switch for lim in LIMITS)
    viol, worst = check_limits(_Samples(_limit_model(params), X, U, payload, t, drive_scale), params, enabled, t)
    return {"violations": viol, "worst": worst}


def _interface_loads(sim: _LimitModel, X: np.ndarray, U: np.ndarray, payload: np.ndarray) -> np.ndarray:
    M = len(X)
    A = np.array(sim.accel.map(M)(X.T, U.T, _per_sample(payload, M).T)).T
    return interface_from_accel(sim.model, X, A, payload)


def interface_from_accel(model: Model, X: np.ndarray, A: np.ndarray, payload: np.ndarray) -> np.ndarray:
    """(axial, lateral, bending, torsion) [N, N, N m, N m] from states X (M, 12) and twist rates
    A (M, 6), for a payload (10,) or one per state (M, 10)."""
    F = model.functions["interface_load"]
    M = len(X)
    f, m = F.map(M)(X[:, 0:6].T, X[:, 6:12].T, A.T, _per_sample(payload, M).T)
    f, m = np.array(f).T, np.array(m).T
    return np.stack([f[:, 0], np.hypot(f[:, 1], f[:, 2]), np.hypot(m[:, 1], m[:, 2]), m[:, 0]], axis=1)


def state_errors(model: Model, X_plan: np.ndarray, X_sim: np.ndarray) -> dict[str, float]:
    """Deviation of the re-simulated states from the plan's at the samples."""
    F = model.functions
    M = len(X_plan)

    def alpha(X):
        a = np.array(F["inverse_kinematics"].map(M)(X[:, 0:6].T)[0]).T
        ad = np.array(F["input_rates"].map(M)(X[:, 0:6].T, X[:, 6:12].T)).T
        return a, ad

    a0, ad0 = alpha(X_plan)
    a1, ad1 = alpha(X_sim)
    dq = np.abs(X_plan[:, 0:6] - X_sim[:, 0:6])
    return {"max_alpha_error": float(np.max(np.abs(a0 - a1))), "max_alpha_dot_error": float(np.max(np.abs(ad0 - ad1))),
            "max_pose_error": float(np.max(dq[:, 0:3])), "max_angle_error": float(np.max(dq[:, 3:6]))}


@dataclasses.dataclass(frozen=True)
class Verified:
    """A verification and its diagnostics: the per-sample error (N,) as a fraction of the
    pose/angle tolerance (for mesh refinement) and the re-simulated states (N, 12)."""

    verification: Verification
    sample_error: np.ndarray
    x_sim: np.ndarray


def _resimulate(params: Params, settings: Settings, t: np.ndarray, X: np.ndarray, U: np.ndarray,
                payload: np.ndarray, restart: bool, refine: bool = True,
                drives: tuple[np.ndarray, np.ndarray] | None = None
                ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], dict[str, float] | None]:
    """Re-simulate with the configured integrator: ((X (N, 12), sub_x, sub_u, sub_t), error bound).

    The bound ({position [m], angle [rad], velocity [m/s], angular_velocity [rad/s]}) is RK4's
    (None: CVODES, whose error at its tolerances is far below the thresholds). An RK4 run whose
    bound stays above its allowance is redone by CVODES; ``refine`` False takes RK4's first
    answer whatever its bound (a diagnostic only: the open-loop departure under gravity).
    ``drives`` : with failed drives (damping, lock flags); U is then the commands.
    """
    if settings["verification"].get("integrator", "rk4") == "rk4":
        r = rk.simulator(params, settings).run(t, U, X[0], payload, restart=X if restart else None,
                                               refine=refine, drives=drives)
        if r.resolved or not refine:
            Xs = r.x.copy()
            Xs[0] = X[0]
            return (Xs, r.sub_x, r.sub_u, r.sub_t), r.max_error_bound()
    return _simulator(params, settings).simulate(t, U, X[0], payload, restart=X if restart else None,
                                                 drives=drives), None


def verify(params: Params, t: np.ndarray, X: np.ndarray, U: np.ndarray, payload: np.ndarray,
           enabled: frozenset[str] | None = None, settings: Settings | None = None,
           push: np.ndarray | None = None, faults: Faults = Faults()) -> Verified:
    """Re-simulate a plan (times t (N,), states X (N, 12), torques U (N, 6) linear between the
    samples) and check every enabled limit on the re-simulated motion.

    payload : (10,), or (N, 10) per sample (see :meth:`Simulator.simulate`: a separation's
    payload is carried up to its release sample). push : (N,) bool, the samples (and the
    segments ending at them) where the latches are open and the ring can only push: their
    axial interface load must be >= 0 (the ``push`` check, relative to axial_max).

    With RK4 (settings ``verification.integrator``) the pose and angle errors must stay within
    the tolerances with the integration error bound added (reported as ``error_bound``). Under
    gravity and with a free or shorted drive (whose direction no command holds) the motion is
    unstable in open loop, and the plan is re-simulated segment by segment (``mode``
    "segments"), its open-loop departure reported in ``open_loop``.

    faults : the failed drives (module docstring): U is then the torque each drive gives (the
    commands of the drives left; the others' are re-computed along the re-simulation and
    compared, ``faults.torque_error`` [N m]; a locked leg's length change is ``faults.lock_drift``
    [m]), and a locked leg's reaction is checked against ``brake_torque`` (``brake``).
    """
    settings = settings if settings is not None else default_settings()
    vs = settings["verification"]
    model = _limit_model(params).model
    gravity = any(params.g)
    payload = _per_sample(payload, len(t))
    U_plan, drives = U, None
    if faults:  # the commands; the other drives' torque comes from their faults' laws
        U = np.where(faults.commanded[None, :], U_plan, 0.0)
        drives = (faults.damping(params), faults.locked.astype(float))
    # A free or shorted drive leaves a direction no command holds: the motion is unstable in
    # open loop along a plan (real eigenvalues up to 0.8 1/s measured along a sequence with a
    # shorted drive), like the mechanism under gravity.
    unstable = gravity or bool(np.any(~faults.commanded & ~faults.locked))
    # Then the open-loop run is a diagnostic only (see below): RK4's first answer.
    (Xs, sub_x, sub_u, sub_t), bound = _resimulate(params, settings, t, X, U, payload, False, refine=not unstable,
                                                   drives=drives)
    err = open_loop = state_errors(model, X, Xs)
    mode = "open-loop"
    if unstable:
        # Under gravity the mechanism at rest under constant torques is unstable (real
        # eigenvalues of a few 1/s on the default stand): an open-loop re-simulation grows
        # any round-off by e^(lambda t), whatever the plan. Each segment is then re-simulated
        # from the planned state: the plan is certified dynamically consistent segment by
        # segment, and the open-loop departure is reported as well.
        mode = "segments"
        (Xs, sub_x, sub_u, sub_t), bound = _resimulate(params, settings, t, X, U, payload, True, drives=drives)
        err = state_errors(model, X, Xs)
    n_sub = len(sub_t) // max(len(t) - 1, 1)
    rows_pl = np.vstack([payload, np.repeat(payload[1:], n_sub, axis=0)])  # the samples, then each segment's points
    X_all, U_all, t_all = np.vstack([Xs, sub_x]), np.vstack([U, sub_u]), np.concatenate([t, sub_t])
    fault_report = None
    if faults:  # the torque each drive gives along the re-simulated motion
        M = len(X_all)
        U_all = np.array(_limit_model(params).drive_torques.map(M)(
            X_all.T, U_all.T, rows_pl.T, np.tile(drives[0][:, None], (1, M)), np.tile(drives[1][:, None], (1, M)))).T
        off, lk = ~faults.commanded, faults.locked
        L_sim = np.array(model.functions["inverse_kinematics"].map(M)(X_all[:, 0:6].T)[1]).T
        fault_report = {"torque_error": float(np.max(np.abs(U_all[:len(t), off] - U_plan[:, off]), initial=0.0)),
                        "lock_drift": float(np.max(np.abs(L_sim[:, lk] - L_sim[0, lk]), initial=0.0))}
    lim = limit_report(params, X_all, U_all, rows_pl, enabled, t_all, settings,
                       drive_scale=faults.limit_scale if faults else None)
    if faults.locked.any():  # a locked drive's brake holds up to brake_torque (physics, whatever the switches)
        legs = np.flatnonzero(faults.locked)
        r = np.abs(U_all[:, legs])
        i, j = np.unravel_index(int(np.argmax(r)), r.shape)
        lim["violations"]["brake"] = float(max(0.0, r[i, j] / params.brake_torque - 1.0))
        lim["worst"]["brake"] = {"value": float(U_all[i, legs[j]]), "limit": float(params.brake_torque),
                                 "leg": int(legs[j]) + 1, "t": float(t_all[i])}
    if push is not None and np.any(push):  # open latches: physics, checked whatever the switches
        mask = np.concatenate([push, np.repeat(np.asarray(push)[1:], n_sub)])
        Xr, Ur, tr = X_all[mask], U_all[mask], t_all[mask]
        axial = _interface_loads(_limit_model(params), Xr, Ur, rows_pl[mask])[:, 0]
        k = int(np.argmin(axial))
        lim["violations"]["push"] = float(max(0.0, -axial[k] / params.axial_max))
        lim["worst"]["push"] = {"value": float(axial[k]), "limit": 0.0, "leg": None, "t": float(tr[k])}
    maxviol = max(lim["violations"].values(), default=0.0)
    b_pos, b_ang = (bound["position"], bound["angle"]) if bound is not None else (0.0, 0.0)
    passed = (err["max_pose_error"] + b_pos <= vs["pose_tolerance"]
              and err["max_angle_error"] + b_ang <= vs["angle_tolerance"]
              and maxviol <= vs["limit_tolerance"])
    pose_err = np.max(np.abs(X[:, 0:3] - Xs[:, 0:3]), axis=1) / vs["pose_tolerance"]
    ang_err = np.max(np.abs(X[:, 3:6] - Xs[:, 3:6]), axis=1) / vs["angle_tolerance"]
    v = Verification(max_state_error=max(err["max_alpha_error"], err["max_alpha_dot_error"]), **err, mode=mode,
                     open_loop=dict(open_loop), max_limit_violation=maxviol, limit_violations=lim["violations"],
                     worst=lim["worst"], tolerances={"pose": vs["pose_tolerance"], "angle": vs["angle_tolerance"],
                                                     "limit": vs["limit_tolerance"]}, passed=bool(passed),
                     integrator="rk4" if bound is not None else "cvodes", error_bound=bound, faults=fault_report)
    return Verified(v, np.maximum(pose_err, ang_err), Xs)


def phase_samples(payload: np.ndarray, carried: Sequence[bool], push_only: Sequence[bool], phase: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per sample, from the phase index of each sample (N,) (a boundary sample belongs to the
    phase it ends): the payload carried (N, 10) (zero in phases that do not carry it, e.g. a
    separation's stop) and whether the ring can only push there (N,) bool."""
    ph = np.asarray(phase, int)
    pl = np.asarray(payload, float)
    on = np.asarray(carried, bool)[ph]
    return np.where(on[:, None], pl[None, :], 0.0), np.asarray(push_only, bool)[ph]


def problem_samples(problem, phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`phase_samples` of a :class:`~planner.problem.Problem`'s phases at samples whose phase
    index is ``phase`` (N,): payloads (N, 10) and push-only flags (N,)."""
    return phase_samples(np.asarray(problem.payload), [ph.payload for ph in problem.phases],
                         [ph.push_only for ph in problem.phases], phase)


def release(problem, t: np.ndarray, x: np.ndarray, phase: np.ndarray) -> dict[str, Any] | None:
    """The reply's ``release`` of a separation: {"t" [s], "velocity" (v, omega) in B of the
    vehicle as it leaves (6,)} at the end of its push phase (the last sample of that phase; the
    vehicle moves with the ring there), or None when the plan has no push."""
    push = [k for k, ph in enumerate(problem.phases) if ph.kind == "push"]
    if not push:
        return None
    k = int(np.flatnonzero(np.asarray(phase) == push[0])[-1])
    return {"t": float(t[k]), "velocity": [float(v) for v in np.asarray(x)[k, 6:12]]}


# The phases of a reply that change what the ring carries: (carries the payload, can only push).
_REPLY_PHASES = {"push": (True, True), "stop": (False, False)}


def check_reply(reply: Mapping[str, Any], request: Mapping[str, Any] | None = None,
                params: Params | None = None) -> dict[str, Any]:
    """Re-verify a saved reply independently of the solver: re-simulation and every limit.

    The reply must carry ``t``, ``tau``, ``pose`` and ``velocity``. Payload, model overrides and
    enabled limits come from ``request`` when given, else from the reply's ``payload``,
    ``model_overrides`` and ``constraints`` (which this planner's replies carry), else none; the
    failed drives likewise from the request's or the reply's ``faults``.
    """
    for k in ("t", "tau", "pose", "velocity"):
        if k not in reply:
            raise ValueError(f"reply has no {k!r}: checking needs t, tau, pose and velocity")
    p = params if params is not None else default()
    payload = np.zeros(PAYLOAD_SIZE)
    enabled = None
    faults = Faults.from_request(reply.get("faults")) if request is None else Faults()
    if request is None and "payload" in reply:
        # A reply of this planner carries what the check needs besides its arrays.
        p = p.replace(reply.get("model_overrides") or None)
        payload = payload_from_request(reply["payload"])
        enabled = frozenset(reply.get("constraints", ())) or None
    if request is not None:
        from .request import parse  # local: request imports this module's package
        r = parse(request, p)
        p = r.problem.params
        payload = np.asarray(r.problem.payload)
        enabled = r.problem.constraints
        faults = r.problem.faults
    t = np.asarray(reply["t"], float)
    U = np.asarray(reply["tau"], float)
    X = np.hstack([np.asarray(reply["pose"], float), np.asarray(reply["velocity"], float)])
    if not (t.ndim == 1 and U.shape == (len(t), 6) and X.shape == (len(t), 12)):
        raise ValueError(f"reply arrays disagree in shape: t {t.shape}, tau {U.shape}, pose+velocity {X.shape}")
    # A separation's phases: the payload is carried up to the release, the ring only pushes.
    kinds = [ph.get("kind") for ph in reply.get("phases") or () if isinstance(ph, Mapping)]
    push = None
    if any(k in _REPLY_PHASES for k in kinds):
        if "phase" in reply:
            phase = np.asarray(reply["phase"], int)
        else:  # from the phase times: a boundary sample belongs to the phase it ends
            ends = np.array([float(ph["t_end"]) for ph in reply["phases"]])
            phase = np.minimum(np.searchsorted(ends, t, side="left"), len(ends) - 1)
        flags = [_REPLY_PHASES.get(k, (True, False)) for k in kinds]
        payload, push = phase_samples(payload, [f[0] for f in flags], [f[1] for f in flags], phase)
    return verify(p, t, X, U, payload, enabled, push=push, faults=faults).verification.to_dict()
