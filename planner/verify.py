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

With a floating base (``base``, a :class:`models.Base`) both bodies are re-simulated with the full
two-body forward dynamics (the twelve Newton-Euler equations, not the momentum elimination the
NLP used): the state (q, w, nu, B's pose in I) from (q0, w0, base.velocity, 0). The ring's
relative pose is held to the tolerances as without a base; the interface loads come from the
payload's absolute acceleration, the active vehicle's limits from B's simulated twist and attitude,
and B's pose is compared with the plan's (:func:`base_motion`, which also reconstructs it for the
reply: B's pose and twist in I with the stack's drift P_I / M added back).

:func:`verify` returns a :class:`Verified`: the typed :class:`~planner.results.Verification`
(the reply's ``verification``) and the diagnostics mesh refinement needs. The limits checked are
those of the registry :mod:`planner.limits`.

With failed drives (``faults``) the re-simulation is the motion the faults make
(:func:`planner.simulate.fault_dynamics`): the commands of the drives left, linear between the
samples, a free drive's zero, a shorted drive's -drive_damping alpha_dot of the simulated state,
a locked leg held with its reaction solved from the constraint at every step. The limits are
checked on the torque each drive gives along that motion: a weak drive's within its scaled
limits, the drives that give no command outside the drive limits, a locked drive's reaction
within ``brake_torque`` (the ``brake`` check). On a floating base the same, the reaction solved
with the two-body dynamics.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, Mapping, Sequence

import casadi as ca
import numpy as np
import scipy.linalg

from models import BASE_SIZE, PAYLOAD_SIZE, Base, Model, ParameterError, Params, base_from_request, default, payload_from_request
from models import dynamics as dyn
from models import kinematics as kin
from models import two_body as tb

from . import simulate as rk
from .config import Settings, default_settings
from .jit import Loaded, jit_mode
from .errors import InvalidRequest, Timeout
from .json_input import finite_number
from .limits import LIMITS, base_check, table
from .problem import CONSTRAINTS
from .limits import check as check_limits
from .problem import Faults
from .results import Stack, Verification

__all__ = ["Simulator", "Verified", "verify", "verify_chunked", "check_reply", "saved_plan", "SavedPlan", "ReplyError",
           "open_loop_growth", "limit_report", "interface_from_accel", "state_errors",
           "torque_rates", "phase_samples", "problem_samples", "release", "base_motion", "two_body_interface"]


class Simulator:
    """Forward simulation of the mechanism under piecewise-linear torques, for one parameter set
    (``two_body``: of both bodies, a floating base: state (q, w, nu, B's pose in I), the base's
    10-vector appended to the payload in :meth:`simulate`)."""

    def __init__(self, params: Params, settings: Settings | None = None, two_body: bool = False):
        self.params = params
        self.model = Model(params)
        v = (settings if settings is not None else default_settings())["verification"]
        n = int(v["check_points_per_interval"])
        x = ca.SX.sym("x", 24 if two_body else 12)
        u0, u1 = ca.SX.sym("u0", 6), ca.SX.sym("u1", 6)
        h = ca.SX.sym("h")
        pl = ca.SX.sym("payload", PAYLOAD_SIZE + (BASE_SIZE if two_body else 0))
        s = ca.SX.sym("s")
        q, w = x[0:6], x[6:12]
        tau = u0 + s * (u1 - u0)
        if two_body:
            wdot, nu_dot = tb.two_body_forward_dynamics(params, q, w, x[12:18], tau, pl[0:PAYLOAD_SIZE],
                                                        pl[PAYLOAD_SIZE:])
            ode = h * ca.vertcat(kin.pose_rate(q, w), wdot, nu_dot, tb.base_pose_rate(x[18:24], x[12:18]))
        else:
            a = dyn.forward_dynamics_pose(params, q, w, tau, ca.DM.zeros(6), pl)
            ode = h * ca.vertcat(kin.pose_rate(q, w), a)
        dae = {"x": x, "t": s, "p": ca.vertcat(u0, u1, h, pl), "ode": ode}
        grid = list(np.linspace(0.0, 1.0, n + 1)[1:])
        opts = {"reltol": v["integrator_reltol"], "abstol": v["integrator_abstol"], "max_num_steps": 100000}
        self.n_sub = n
        self.integrator = ca.integrator("resim", "cvodes", dae, 0.0, grid, opts)
        self.accel = _limit_model(params).accel
        self.two_body = two_body
        self._grid, self._opts, self._fault_integrator = grid, opts, None

    def fault_integrator(self) -> ca.Function:
        """The integrator with failed drives (built on first use): its parameters carry
        rk.N_DRIVES more, each drive's damping and lock flag (:func:`planner.simulate.fault_dynamics`)."""
        if self._fault_integrator is None:
            nx = 24 if self.two_body else 12
            x = ca.SX.sym("x", nx)
            u0, u1, h, s = ca.SX.sym("u0", 6), ca.SX.sym("u1", 6), ca.SX.sym("h"), ca.SX.sym("s")
            pl = ca.SX.sym("payload", PAYLOAD_SIZE + (BASE_SIZE if self.two_body else 0))
            dl = ca.SX.sym("drives", rk.N_DRIVES)
            q, w = x[0:6], x[6:12]
            tau = u0 + s * (u1 - u0)
            if self.two_body:
                nu = x[12:18]
                wdot, _, nu_dot = rk.fault_dynamics(self.params, x[0:12], tau, dl[0:6], dl[6:12], pl[0:PAYLOAD_SIZE],
                                                    nu, pl[PAYLOAD_SIZE:])
                ode = h * ca.vertcat(kin.pose_rate(q, w), wdot, nu_dot, tb.base_pose_rate(x[18:24], nu))
            else:
                a = rk.fault_dynamics(self.params, x, tau, dl[0:6], dl[6:12], pl)[0]
                ode = h * ca.vertcat(kin.pose_rate(q, w), a)
            dae = {"x": x, "t": s, "p": ca.vertcat(u0, u1, h, pl, dl), "ode": ode}
            self._fault_integrator = ca.integrator("resim_faults", "cvodes", dae, 0.0, self._grid, self._opts)
        return self._fault_integrator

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
            integrator, extra = self.fault_integrator(), np.concatenate([np.asarray(v, float) for v in drives])
        X = np.empty((N, len(x0)))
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
            out = np.array(integrator(x0=x, p=pvec)["xf"])  # (12 or 24, n_sub)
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
def _simulator(params: Params, settings: Settings, two_body: bool = False) -> Simulator:
    return Simulator(params, settings, two_body)


@dataclasses.dataclass(frozen=True)
class _LimitModel:
    """What the limit checks evaluate, for one parameter set: the model's functions and the
    twist rate (forward dynamics) at a state under a torque, accel(x (12), tau (6), payload) -> (6,)."""

    model: Model
    accel: ca.Function

    @functools.cached_property
    def drive_torques(self) -> ca.Function:
        """The torque each drive gives with failed drives, (x (12), u (6), payload, damping (6),
        lock (6)) -> (6,) (:func:`planner.simulate.fault_dynamics`)."""
        xs, us, pl = ca.SX.sym("x", 12), ca.SX.sym("tau", 6), ca.SX.sym("payload", PAYLOAD_SIZE)
        dm, lk = ca.SX.sym("damping", 6), ca.SX.sym("lock", 6)
        tau = rk.fault_dynamics(self.model.params, xs, us, dm, lk, pl)[1]
        return ca.Function("drive_torques", [xs, us, pl, dm, lk], [tau])

    @functools.cached_property
    def two_body_drive_torques(self) -> ca.Function:
        """:attr:`drive_torques` of both bodies (a floating base), (x (24) = (q, w, nu, B's pose),
        u (6), payload, base (10), damping (6), lock (6)) -> (6,): the locked legs' reactions
        from the two-body dynamics."""
        xs, us, pl = ca.SX.sym("x", 24), ca.SX.sym("tau", 6), ca.SX.sym("payload", PAYLOAD_SIZE)
        b, dm, lk = ca.SX.sym("base", BASE_SIZE), ca.SX.sym("damping", 6), ca.SX.sym("lock", 6)
        tau = rk.fault_dynamics(self.model.params, xs[0:12], us, dm, lk, pl, xs[12:18], b)[1]
        return ca.Function("two_body_drive_torques", [xs, us, pl, b, dm, lk], [tau])


@functools.lru_cache(maxsize=8)
def _limit_model(params: Params) -> _LimitModel:
    xs, us, pl = ca.SX.sym("x", 12), ca.SX.sym("tau", 6), ca.SX.sym("payload", PAYLOAD_SIZE)
    a_s = dyn.forward_dynamics_pose(params, xs[0:6], xs[6:12], us, ca.DM.zeros(6), pl)
    return _LimitModel(Model(params), ca.Function("accel", [xs, us, pl], [a_s]))


# The limit quantities' Functions as settings ``simulation.jit`` allows (the verification's
# compiled code: one C function of every quantity at a point, mapped over the check points).
_COMPILED = Loaded()


def _limit_point_function(params: Params, floating: bool) -> ca.Function:
    """What the limit checks evaluate at one point, in one Function: (x (12), tau (6), payload)
    -> (leg_length, cone_base, cone_ring [rad], alpha_dot [rad/s] (6 each), det (1), force_R [N],
    moment_R [N m] (3 each), the interface load from the forward dynamics' twist rate);
    ``floating``: the kinematic quantities only, (x (12)) -> the first five (a floating base's
    interface loads come from the two-body dynamics, :func:`_two_body_loads`)."""
    lm = _limit_model(params)
    F = lm.model.functions
    x = ca.SX.sym("x", 12)
    q, w = x[0:6], x[6:12]
    ik = F["inverse_kinematics"](q)
    kinematic = [ik[1], ik[3], ik[4], F["input_rates"](q, w), F["singularity"](q)]
    names = ["leg_length", "cone_base", "cone_ring", "alpha_dot", "det"]
    if floating:
        return ca.Function("limit_kinematics", [x], kinematic, ["x"], names)
    u, pl = ca.SX.sym("tau", 6), ca.SX.sym("payload", PAYLOAD_SIZE)
    f, m = F["interface_load"](q, w, lm.accel(x, u, pl), pl)
    return ca.Function("limit_quantities", [x, u, pl], kinematic + [f, m], ["x", "tau", "payload"],
                       names + ["force_R", "moment_R"])


def _limit_functions(params: Params, settings: Settings, floating: bool) -> ca.Function | None:
    """:func:`_limit_point_function` compiled (None when settings ``simulation.jit`` is off or
    its code is not in the cache yet: the checks then evaluate the model's Functions
    interpreted, with the same results to round-off)."""
    mode = jit_mode(settings["simulation"]["jit"])
    if mode == "off":
        return None
    key = ("limits", params, floating)
    f = _COMPILED.get(key, lambda: _limit_point_function(params, floating), settings, mode)
    return f if _COMPILED.compiled(key) else None


def _two_body_loads_loaded(params: Params, settings: Settings | None) -> ca.Function:
    """:func:`_two_body_loads`, compiled as settings ``simulation.jit`` allows."""
    mode = "off" if settings is None else jit_mode(settings["simulation"]["jit"])
    return _COMPILED.get(("two_body_loads", params), lambda: _two_body_loads(params),
                         settings if settings is not None else default_settings(), mode)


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

    def fill(self, f: ca.Function) -> None:
        """Every quantity at once from the compiled :func:`_limit_point_function` ``f`` (of a
        floating base: the kinematic ones)."""
        M = len(self.X)
        if f.n_in() == 1:
            out = f.map(M)(self.X[:, 0:12].T)
        else:
            out = f.map(M)(self.X[:, 0:12].T, self.U.T, _per_sample(self.payload, M).T)
        out = [np.array(o).T for o in out]
        self._cache.update(L=out[0], cone_base=out[1], cone_ring=out[2], alpha_dot=out[3], det=out[4].ravel())
        if len(out) > 5:
            self._cache["interface"] = _four_loads(out[5], out[6])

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


@functools.lru_cache(maxsize=8)
def _two_body_loads(params: Params) -> ca.Function:
    """A floating base: (x (24) = (q, w, nu, B's pose), tau, payload, base (10)) -> the interface
    load (force_R, moment_R) from the payload's absolute acceleration under the two-body forward
    dynamics, and B's attitude change [rad] (the angle of R_IB)."""
    x, u = ca.SX.sym("x", 24), ca.SX.sym("tau", 6)
    pl, b = ca.SX.sym("payload", PAYLOAD_SIZE), ca.SX.sym("base", BASE_SIZE)
    q, w, nu = x[0:6], x[6:12], x[12:18]
    wdot, nu_dot = tb.two_body_forward_dynamics(params, q, w, nu, u, pl, b)
    il = tb.interface_load_absolute(params, q, w, wdot, nu, nu_dot, pl)
    R = kin.rotation(x[21:24])
    sin_angle = 0.5 * ca.norm_2(ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]))
    angle = ca.atan2(sin_angle, 0.5 * (ca.trace(R) - 1.0))  # accurate at small and large angles alike
    return ca.Function("two_body_loads", [x, u, pl, b], [il[0:3], il[3:6], angle])


class _TwoBodySamples(_Samples):
    """:class:`_Samples` of both bodies (a floating base): states X (M, 24) = (q, w, nu, B's pose
    in I); the interface loads from the payload's absolute acceleration; base_rate (M,) |Omega|
    [rad/s] and base_angle (M,) B's attitude change [rad] for the active vehicle's limits."""

    def __init__(self, sim: "_LimitModel", X: np.ndarray, U: np.ndarray, payload: np.ndarray,
                 t: np.ndarray | None, base: Base, drive_scale: np.ndarray | None = None,
                 settings: Settings | None = None):
        super().__init__(sim, X, U, payload, t, drive_scale)
        self.base, self.settings = base, settings

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._cache and key in ("interface", "base_angle"):
            M = len(self.X)
            f, m, ang = _two_body_loads_loaded(self.sim.model.params, self.settings).map(M)(
                self.X.T, self.U.T, _per_sample(self.payload, M).T, np.tile(self.base.vector()[:, None], (1, M)))
            f, m = np.array(f).T, np.array(m).T
            self._cache["interface"] = _four_loads(f, m)
            self._cache["base_angle"] = np.array(ang).ravel()
        elif key == "base_rate" and key not in self._cache:
            self._cache[key] = np.linalg.norm(self.X[:, 15:18], axis=1)
        return super().__getitem__(key)

    def __iter__(self):
        return iter((*super().__iter__(), "base_rate", "base_angle"))

    def __len__(self) -> int:
        return super().__len__() + 2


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
    S = _Samples(_limit_model(params), X, U, payload, t, drive_scale)
    f = _limit_functions(params, settings if settings is not None else default_settings(), False)
    if f is not None:
        S.fill(f)
    viol, worst = check_limits(S, params, enabled, t)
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
    return _four_loads(f, m)


def _four_loads(f: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(axial, lateral, bending, torsion) (M, 4) of forces f and moments m (M, 3) in R axes."""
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
    pose/angle tolerance (for mesh refinement) and the re-simulated states (N, 12); with a
    floating base (N, 24): (q, w, nu, B's pose in I)."""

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


def _drives(params: Params, faults: Faults, U: np.ndarray) -> tuple[np.ndarray, tuple | None, bool]:
    """What a re-simulation with ``faults`` needs from the plan's torques U (N, 6), the torque each
    drive gives: the commands (zero for a drive that gives none), the drives' (damping, lock
    flags) (None without faults), and whether the motion is unstable in open loop (a free or
    shorted drive leaves a direction no command holds: real eigenvalues up to 0.8 1/s measured
    along a sequence with a shorted drive, like the mechanism under gravity)."""
    if not faults:
        return U, None, False
    return (np.where(faults.commanded[None, :], U, 0.0), (faults.damping(params), faults.locked.astype(float)),
            bool(np.any(~faults.commanded & ~faults.locked)))


def _fault_report(params: Params, model: Model, faults: Faults, lim: dict[str, Any], X_all: np.ndarray,
                  U_all: np.ndarray, U_plan: np.ndarray, t_all: np.ndarray) -> dict[str, float]:
    """With failed drives, what the verification reports of them, from the re-simulated states X_all
    (M, >= 12) (the samples first, U_plan (N, 6) the planned torques there) and the torque each
    drive gives there U_all (M, 6): {"torque_error" [N m]: the largest gap between the planned and
    the re-simulated torque of a drive that gives no command, "lock_drift" [m]: the largest change
    of a locked leg's length}; and a locked drive's brake holds up to brake_torque (physics,
    whatever the switches): the ``brake`` check into the limit report ``lim``."""
    M, N = len(X_all), len(U_plan)
    off, lk = ~faults.commanded, faults.locked
    L_sim = np.array(model.functions["inverse_kinematics"].map(M)(X_all[:, 0:6].T)[1]).T
    report = {"torque_error": float(np.max(np.abs(U_all[:N, off] - U_plan[:, off]), initial=0.0)),
              "lock_drift": float(np.max(np.abs(L_sim[:, lk] - L_sim[0, lk]), initial=0.0))}
    if lk.any():
        legs = np.flatnonzero(lk)
        r = np.abs(U_all[:, legs])
        i, j = np.unravel_index(int(np.argmax(r)), r.shape)
        lim["violations"]["brake"] = float(max(0.0, r[i, j] / params.brake_torque - 1.0))
        lim["worst"]["brake"] = {"value": float(U_all[i, legs[j]]), "limit": float(params.brake_torque),
                                 "leg": int(legs[j]) + 1, "t": float(t_all[i])}
    return report


def verify(params: Params, t: np.ndarray, X: np.ndarray, U: np.ndarray, payload: np.ndarray,
           enabled: frozenset[str] | None = None, settings: Settings | None = None,
           push: np.ndarray | None = None, base: Base | None = None,
           base_pose: np.ndarray | None = None, base_velocity: np.ndarray | None = None,
           faults: Faults = Faults()) -> Verified:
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

    base : a floating base (module docstring): both bodies re-simulated from its twist
    ``base.velocity``; base_pose (N, 6): the plan's pose of B in I (:func:`base_motion`),
    compared with the re-simulated one (``Verification.base_error``); base_velocity (N, 6): the
    plan's twist of B in I, what a segment-wise re-simulation of both bodies starts each segment
    from (without it such a plan is re-simulated in open loop only).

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
    if base is not None:
        return _verify_two_body(params, t, X, U, payload, enabled, settings, push, base, base_pose, base_velocity,
                                faults)
    U_plan = U
    U, drives, unstable = _drives(params, faults, U_plan)
    unstable = unstable or gravity
    # Then the open-loop run is a diagnostic only (see below): RK4's first answer.
    (Xs, sub_x, sub_u, sub_t), bound = _resimulate(params, settings, t, X, U, payload, False, refine=not unstable,
                                                   drives=drives)
    err = open_loop = state_errors(model, X, Xs)
    mode, note = "open-loop", None
    growth = (None if unstable or faults.locked.any() or _within(vs, err, bound)
              else open_loop_growth(params, t, X, U, payload, settings))
    if unstable or (growth is not None and growth > vs["open_loop_growth"]):
        # Under gravity the mechanism at rest under constant torques is unstable (real
        # eigenvalues of a few 1/s on the default stand), and so is it with a free or shorted
        # drive (whose direction no command holds): an open-loop re-simulation grows any
        # round-off by e^(lambda t), whatever the plan. So it does along a plan whose own
        # motion is unstable in open loop (a light ring's roll under the capture's leg loads
        # when the payload is a point mass: nothing but the ring's 16 kg m^2 resists it), where
        # a state error grows past what the tolerance allows over the solver's own accuracy
        # (settings verification.open_loop_growth). Each segment is then re-simulated from the
        # planned state: the plan is certified dynamically consistent segment by segment, and
        # the open-loop departure is reported as well.
        mode = "segments"
        (Xs, sub_x, sub_u, sub_t), bound = _resimulate(params, settings, t, X, U, payload, True, drives=drives)
        err = state_errors(model, X, Xs)
        if growth is not None:
            note = (f"the motion of this plan is unstable in open loop (a state error grows {growth:.3g} times "
                    f"along it, more than the {vs['open_loop_growth']:g} the tolerances allow over the solver's "
                    f"accuracy): verified segment by segment from the planned states; fly it with its gains")
    n_sub = len(sub_t) // max(len(t) - 1, 1)
    rows_pl = np.vstack([payload, np.repeat(payload[1:], n_sub, axis=0)])  # the samples, then each segment's points
    X_all, U_all, t_all = np.vstack([Xs, sub_x]), np.vstack([U, sub_u]), np.concatenate([t, sub_t])
    if faults:  # the torque each drive gives along the re-simulated motion
        M = len(X_all)
        U_all = np.array(_limit_model(params).drive_torques.map(M)(
            X_all.T, U_all.T, rows_pl.T, np.tile(drives[0][:, None], (1, M)), np.tile(drives[1][:, None], (1, M)))).T
    lim = limit_report(params, X_all, U_all, rows_pl, enabled, t_all, settings,
                       drive_scale=faults.limit_scale if faults else None)
    fault_report = _fault_report(params, model, faults, lim, X_all, U_all, U_plan, t_all) if faults else None
    if push is not None and np.any(push):  # open latches: physics, checked whatever the switches
        mask = np.concatenate([push, np.repeat(np.asarray(push)[1:], n_sub)])
        _push_check(lim, _interface_loads(_limit_model(params), X_all[mask], U_all[mask], rows_pl[mask])[:, 0],
                    t_all[mask], params)
    return _verdict(vs, t, X, Xs, err, open_loop, mode, lim, bound, faults=fault_report, note=note)


def _within(vs: Mapping[str, Any], err: Mapping[str, float], bound: Mapping[str, float] | None) -> bool:
    """Whether the pose and angle errors (with RK4's bound) are within the tolerances."""
    b_pos, b_ang = (bound["position"], bound["angle"]) if bound is not None else (0.0, 0.0)
    return (err["max_pose_error"] + b_pos <= vs["pose_tolerance"]
            and err["max_angle_error"] + b_ang <= vs["angle_tolerance"])


@functools.lru_cache(maxsize=8)
def _open_loop_jacobian(params: Params) -> ca.Function:
    """d(x_dot)/dx (12, 12) of the open-loop dynamics at (x (12), tau (6), payload)."""
    x, u, pl = ca.SX.sym("x", 12), ca.SX.sym("tau", 6), ca.SX.sym("payload", PAYLOAD_SIZE)
    f = ca.vertcat(kin.pose_rate(x[0:6], x[6:12]), dyn.forward_dynamics_pose(params, x[0:6], x[6:12], u,
                                                                              ca.DM.zeros(6), pl))
    return ca.Function("open_loop_jacobian", [x, u, pl], [ca.jacobian(f, x)])


def open_loop_growth(params: Params, t: np.ndarray, X: np.ndarray, U: np.ndarray, payload: np.ndarray,
                     settings: Settings | None = None) -> float:
    """How much a state error grows along a plan in open loop [1]: the largest norm of the
    linearized flow Phi(t_k, 0) (d(delta)/dt = A(t) delta, A the Jacobian of the forward dynamics
    at the plan's samples t (N,), X (N, 12), U (N, 6), payload (10,) or (N, 10); A taken at each
    segment's middle, exp(A h) per segment) in the NLP's scaled coordinates (settings
    ``[scaling]``: a position error of 0.1 m weighs as an angular rate error of 0.01 rad/s)."""
    s = (settings if settings is not None else default_settings())["scaling"]
    scale = np.repeat([s["position"], s["angle"], s["velocity"], s["angular_velocity"]], 3)
    n = len(t)
    J = np.array(_open_loop_jacobian(params).map(n)(np.asarray(X, float)[:, :12].T, np.asarray(U, float).T,
                                                    _per_sample(payload, n).T))
    A = J.reshape(12, n, 12).transpose(1, 0, 2) / scale[None, :, None] * scale[None, None, :]
    phi, most = np.eye(12), 1.0
    for k in range(n - 1):
        phi = scipy.linalg.expm(0.5 * (A[k] + A[k + 1]) * float(t[k + 1] - t[k])) @ phi
        most = max(most, float(np.linalg.norm(phi, 2)))
    return most


def verify_chunked(params: Params, t: np.ndarray, X: np.ndarray, U: np.ndarray, payload: np.ndarray,
                   enabled: frozenset[str] | None = None, settings: Settings | None = None,
                   push: np.ndarray | None = None, *, chunk: int, deadline: float = math.inf) -> Verification:
    """:func:`verify` of a long plan (an inertial base), ``chunk`` segments at a time: the same
    open-loop motion (each chunk's re-simulation starts where the previous one's ended), the
    same limits, the figures of all chunks merged (errors, violations and RK4 bounds: the
    largest; ``worst``: the closest to its limit; passed: every chunk's). Before each chunk the
    ``deadline`` (time.monotonic) is looked at: :class:`~planner.errors.Timeout` past it. So a
    plan of 100000 samples is re-simulated within its request's budget or not at all, never for
    a minute past it.
    """
    n = len(t)
    pl = _per_sample(payload, n)
    parts: list[Verification] = []
    x_start = np.asarray(X[0], float)
    for i0 in range(0, max(n - 1, 1), chunk):
        if time.monotonic() > deadline:
            raise Timeout(f"the wall-clock budget ran out while re-simulating the reply's {n} samples "
                          f"({i0} of {n - 1} segments done)")
        s = slice(i0, min(i0 + chunk, n - 1) + 1)
        Xc = np.array(X[s], float)
        Xc[0, :len(x_start)] = x_start  # the motion goes on from where the last chunk's ended
        done = verify(params, t[s], Xc, U[s], pl[s], enabled, settings, push=None if push is None else push[s])
        parts.append(done.verification)
        x_start = done.x_sim[-1, :12]
    return _merged(parts)


def _merged(parts: Sequence[Verification]) -> Verification:
    """One :class:`Verification` of consecutive chunks of a plan (:func:`verify_chunked`)."""
    if len(parts) == 1:
        return parts[0]
    below = {row["key"] for row in table() if row["below"]} | {"push"}

    def closer(key: str, a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:  # b came closer to its limit than a
        return b["value"] < a["value"] if key in below else abs(b["value"]) > abs(a["value"])

    errs = {k: max(getattr(v, k) for v in parts)
            for k in ("max_alpha_error", "max_alpha_dot_error", "max_pose_error", "max_angle_error")}
    viol: dict[str, float] = {}
    worst: dict[str, dict[str, Any]] = {}
    for v in parts:
        for k, x in v.limit_violations.items():
            w = v.worst.get(k)
            if k in viol and not (x > viol[k] or (x == viol[k] and w is not None and k in worst
                                                  and closer(k, worst[k], w))):
                continue
            viol[k] = x
            if w is not None:
                worst[k] = w
    rk4 = all(v.integrator == "rk4" and v.error_bound is not None for v in parts)
    bound = {k: max(v.error_bound[k] for v in parts) for k in parts[0].error_bound} if rk4 else None
    return dataclasses.replace(
        parts[0], max_state_error=max(errs["max_alpha_error"], errs["max_alpha_dot_error"]), **errs,
        open_loop={k: max(v.open_loop[k] for v in parts) for k in parts[0].open_loop},
        max_limit_violation=max(viol.values(), default=0.0), limit_violations=viol, worst=worst,
        passed=all(v.passed for v in parts), integrator="rk4" if rk4 else "cvodes", error_bound=bound)


def _push_check(lim: dict[str, Any], axial: np.ndarray, t: np.ndarray, params: Params) -> None:
    """The ``push`` check into the limit report ``lim``: the axial loads (M,) [N] at times t (M,)
    where the latches are open may not pull (excess below zero relative to axial_max)."""
    k = int(np.argmin(axial))
    lim["violations"]["push"] = float(max(0.0, -axial[k] / params.axial_max))
    lim["worst"]["push"] = {"value": float(axial[k]), "limit": 0.0, "leg": None, "t": float(t[k])}


def _verdict(vs, t: np.ndarray, X: np.ndarray, Xs: np.ndarray, err: dict[str, float], open_loop: dict[str, float],
             mode: str, lim: dict[str, Any], bound: dict[str, float] | None,
             base_error: dict[str, float] | None = None, faults: dict[str, float] | None = None,
             note: str | None = None) -> Verified:
    """The :class:`Verified` of a re-simulation: the ring's planned and simulated states X, Xs
    (N, >= 12), their errors, the limit report, RK4's error bound (None: CVODES), a floating
    base's B pose error and the failed drives' report (:func:`_fault_report`)."""
    maxviol = max(lim["violations"].values(), default=0.0)
    b_pos, b_ang = (bound["position"], bound["angle"]) if bound is not None else (0.0, 0.0)
    passed = (err["max_pose_error"] + b_pos <= vs["pose_tolerance"]
              and err["max_angle_error"] + b_ang <= vs["angle_tolerance"]
              and maxviol <= vs["limit_tolerance"])
    if base_error is not None:  # B's pose is held to the ring's tolerances (with RK4's bound on it)
        passed = passed and (base_error["position"] + base_error.get("bound_position", 0.0) <= vs["pose_tolerance"]
                             and base_error["angle"] + base_error.get("bound_angle", 0.0) <= vs["angle_tolerance"])
    pose_err = np.max(np.abs(X[:, 0:3] - Xs[:, 0:3]), axis=1) / vs["pose_tolerance"]
    ang_err = np.max(np.abs(X[:, 3:6] - Xs[:, 3:6]), axis=1) / vs["angle_tolerance"]
    v = Verification(max_state_error=max(err["max_alpha_error"], err["max_alpha_dot_error"]), **err, mode=mode,
                     open_loop=dict(open_loop), max_limit_violation=maxviol, limit_violations=lim["violations"],
                     worst=lim["worst"], tolerances={"pose": vs["pose_tolerance"], "angle": vs["angle_tolerance"],
                                                     "limit": vs["limit_tolerance"]}, passed=bool(passed),
                     integrator="rk4" if bound is not None else "cvodes", error_bound=bound, base_error=base_error,
                     faults=faults, note=note)
    return Verified(v, np.maximum(pose_err, ang_err), Xs)


def _two_body_resimulate(params: Params, settings: Settings, t: np.ndarray, U: np.ndarray, x0: np.ndarray,
                         payload: np.ndarray, bvec: np.ndarray, restart: np.ndarray | None, refine: bool,
                         drives: tuple | None):
    """Both bodies re-simulated (24 states) with the configured integrator, from x0 or, with
    ``restart`` (N, 24), segment by segment: (Xs, sub_x, sub_u, sub_t, RK4's bound on the ring's
    states and on B's pose, or None, None with CVODES)."""
    if settings["verification"].get("integrator", "rk4") == "rk4":
        r = rk.simulator(params, settings, two_body=True).run(t, U, x0, payload, restart=restart, refine=refine,
                                                              base=bvec, drives=drives)
        if r.resolved or not refine:
            return r.x, r.sub_x, r.sub_u, r.sub_t, r.max_error_bound(), r.max_base_error_bound()
    pb = np.hstack([payload, np.tile(bvec, (len(t), 1))])
    return (*_simulator(params, settings, True).simulate(t, U, x0, pb, restart=restart, drives=drives), None, None)


def _verify_two_body(params: Params, t: np.ndarray, X: np.ndarray, U: np.ndarray, payload: np.ndarray,
                     enabled: frozenset[str] | None, settings: Settings, push: np.ndarray | None, base: Base,
                     base_pose: np.ndarray | None, base_velocity: np.ndarray | None = None,
                     faults: Faults = Faults()) -> Verified:
    """:func:`verify` of a floating base: both bodies re-simulated from (X[0], base.velocity, B at
    the origin of I), the limits on that motion, B's pose against the plan's ``base_pose`` (N, 6);
    with a free or shorted drive segment by segment from the plan's states of both bodies (B's
    from ``base_pose`` and ``base_velocity``, given in I), when the plan gives them."""
    vs = settings["verification"]
    model = _limit_model(params).model
    x0 = np.concatenate([X[0, :12], base.twist, np.zeros(6)])
    bvec = base.vector()
    U_plan = U
    U, drives, unstable = _drives(params, faults, U_plan)
    unstable = unstable and base_pose is not None and base_velocity is not None
    Xs, sub_x, sub_u, sub_t, bound, base_bound = _two_body_resimulate(params, settings, t, U, x0, payload, bvec, None,
                                                                      not unstable, drives)
    Xs[0] = x0
    err = open_loop = state_errors(model, X[:, :12], Xs[:, :12])
    mode = "open-loop"
    if unstable:  # as the fixed base's (verify): each segment from the plan's state of both bodies
        mode = "segments"
        R = _rotations(np.asarray(base_pose, float)[:, 3:6])
        nu = np.einsum("nji,nkj->nki", R, np.asarray(base_velocity, float).reshape(-1, 2, 3)).reshape(-1, 6)
        restart = np.hstack([X[:, :12], nu, base_pose])
        Xs, sub_x, sub_u, sub_t, bound, base_bound = _two_body_resimulate(params, settings, t, U, x0, payload, bvec,
                                                                          restart, True, drives)
        Xs[0] = x0
        err = state_errors(model, X[:, :12], Xs[:, :12])
    n_sub = len(sub_t) // max(len(t) - 1, 1)
    rows_pl = np.vstack([payload, np.repeat(payload[1:], n_sub, axis=0)])
    times = np.concatenate([t, sub_t])
    X_all, U_all = np.vstack([Xs, sub_x]), np.vstack([U, sub_u])
    if faults:  # the torque each drive gives along the re-simulated motion of both bodies
        M = len(X_all)
        U_all = np.array(_limit_model(params).two_body_drive_torques.map(M)(
            X_all.T, U_all.T, rows_pl.T, np.tile(bvec[:, None], (1, M)), np.tile(drives[0][:, None], (1, M)),
            np.tile(drives[1][:, None], (1, M)))).T
    S = _TwoBodySamples(_limit_model(params), X_all, U_all, rows_pl, times, base,
                        faults.limit_scale if faults else None, settings)
    f = _limit_functions(params, settings, True)
    if f is not None:
        S.fill(f)
    enabled = enabled if enabled is not None else frozenset(lim.switch for lim in LIMITS)
    viol, worst = check_limits(S, params, enabled, times)
    bviol, bworst = base_check(S, base, times)
    lim = {"violations": {**viol, **bviol}, "worst": {**worst, **bworst}}
    fault_report = _fault_report(params, model, faults, lim, X_all, U_all, U_plan, times) if faults else None
    if push is not None and np.any(push):
        mask = np.concatenate([push, np.repeat(np.asarray(push)[1:], n_sub)])
        _push_check(lim, S["interface"][mask, 0], times[mask], params)
    base_error = None
    if base_pose is not None:
        d = np.abs(np.asarray(base_pose, float) - Xs[:, 18:24])
        base_error = {"position": float(d[:, 0:3].max()), "angle": float(d[:, 3:6].max())}
        if base_bound is not None:
            base_error["bound_position"], base_error["bound_angle"] = base_bound["position"], base_bound["angle"]
    return _verdict(vs, t, X, Xs, err, dict(open_loop), mode, lim, bound, base_error, fault_report)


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


def _rotations(angles: np.ndarray) -> np.ndarray:
    """R = Rz(phi) Ry(theta) Rx(psi) of angles (N, 3) (models/MODEL.md), (N, 3, 3)."""
    a = np.asarray(angles, float)
    cx, sx, cy, sy, cz, sz = (f(a[:, i]) for i in range(3) for f in (np.cos, np.sin))
    R = np.empty((len(a), 3, 3))
    R[:, 0] = np.stack([cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx], axis=1)
    R[:, 1] = np.stack([sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx], axis=1)
    R[:, 2] = np.stack([-sy, cy * sx, cy * cx], axis=1)
    return R


def base_motion(params: Params, base: Base, t: np.ndarray, x: np.ndarray, attitude: np.ndarray,
                momentum: np.ndarray, payload: np.ndarray, phase: np.ndarray) -> dict[str, Any]:
    """B's motion in I from a floating-base plan, exactly (models/MODEL.md "A floating base").

    t (N,) [s]; x (N, 12) the relative states; attitude (N, 3) B's angles in I (the plan's
    states); momentum (N, 3) the stack's angular momentum in I at each sample [N m s] (the plan's
    copy there); payload (N, 10) carried at each sample; phase (N,) (a boundary sample belongs to
    the phase it ends). B's twist follows from the momentum (in the centre-of-mass frame of what
    moves); what moves keeps its linear momentum P_I, so its centre of mass moves uniformly and
    B's position is that centre less R_IB times where it sits in B; the drift P_I / M is added to
    B's velocity. At t = 0 P_I is the base's, ring's and payload's momentum with B's twist
    ``base.velocity``; a release (the payload dropped between two phases) leaves what stays with
    its own momentum at the release sample.

    Returns {"base_pose" (N, 6): (r_B [m], angles [rad]) in I; "base_velocity" (N, 6): (v of B's
    origin [m/s], omega [rad/s]) in I; "stack": :class:`~planner.results.Stack`}.
    """
    F = _limit_model(params).model
    N = len(t)
    q, w, pl = np.asarray(x, float)[:, 0:6], np.asarray(x, float)[:, 6:12], np.asarray(payload, float)
    bv = np.tile(base.vector()[:, None], (1, N))
    R = _rotations(attitude)
    H_B = np.einsum("nji,nj->ni", R, np.asarray(momentum, float))  # R_IB^T H_I
    nu = np.array(F["base_twist_from_momentum"].map(N)(q.T, w.T, np.hstack([np.zeros((N, 3)), H_B]).T, pl.T, bv)).T
    com = np.array(F["stack_centre_of_mass"].map(N)(q.T, pl.T, bv)).T  # what moves, in B
    mass = base.mass + params.m_r + pl[:, 0]
    P0 = np.array(F["stack_momentum"](q[0], w[0], base.twist, pl[0], base.vector())).ravel()
    r_B, V, ph = np.empty((N, 3)), np.empty((N, 3)), np.asarray(phase, int)
    P, H, s0, t0, j0 = P0[0:3], P0[3:6], com[0], 0.0, 0
    phase_momentum = []
    for k in range(int(ph.max()) + 1):
        idx = np.flatnonzero(ph == k)
        if k > 0 and idx.size:
            j = idx[0] - 1  # the boundary sample, the previous phase's last
            s_prev = s0 + (t[j] - t0) * P / mass[j0]
            if pl[idx[0], 0] != pl[j, 0]:  # a release: what stays keeps its own momentum from here
                m_after = mass[idx[0]]
                p_after = np.array(F["stack_momentum"](q[j], w[j], nu[j], pl[idx[0]], base.vector())).ravel()[0:3]
                P = R[j] @ p_after + m_after * P / mass[j]
                s_prev = r_B[j] + R[j] @ np.array(F["stack_centre_of_mass"](q[j], pl[idx[0]], base.vector())).ravel()
            s0, t0, j0 = s_prev, t[j], idx[0]
        H = np.asarray(momentum, float)[idx[-1]]
        s_t = s0[None, :] + (t[idx] - t0)[:, None] * (P / mass[idx][:, None])
        r_B[idx] = s_t - np.einsum("nij,nj->ni", R[idx], com[idx])
        V[idx] = np.einsum("nij,nj->ni", R[idx], nu[idx, 0:3]) + P / mass[idx][:, None]
        phase_momentum.append(tuple(float(v) for v in np.concatenate([P, H])))
    Om = np.einsum("nij,nj->ni", R, nu[:, 3:6])
    angle = np.arctan2(0.5 * np.linalg.norm(np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0],
                                                      R[:, 1, 0] - R[:, 0, 1]], axis=1), axis=1),
                       0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0))
    last = phase_momentum[-1]
    stack = Stack(linear_momentum=last[0:3], angular_momentum=last[3:6], phase_momentum=tuple(phase_momentum),
                  base_peak_rate=float(np.max(np.linalg.norm(Om, axis=1))), base_peak_angle=float(np.max(angle)))
    return {"base_pose": np.hstack([r_B, np.asarray(attitude, float)]), "base_velocity": np.hstack([V, Om]),
            "stack": stack}


def two_body_interface(params: Params, base: Base, x: np.ndarray, a: np.ndarray, tau: np.ndarray,
                       attitude: np.ndarray, momentum: np.ndarray, payload: np.ndarray) -> np.ndarray:
    """A floating plan's interface loads (axial, lateral, bending, torsion) [N, N, N m, N m],
    (N, 4), from the payload's absolute acceleration as the plan's dynamics give it: B's twist
    from the momentum (in the centre-of-mass frame), its rate from its Newton-Euler equations
    under the legs' forces (tau (N, 6) and the relative twist rate a (N, 6)). x (N, 12) relative
    states, attitude (N, 3) B's angles in I, momentum (N, 3) the stack's angular momentum in I,
    payload (N, 10) (:meth:`~planner.results.Plan.base_momentum` gives a plan's momentum)."""
    F = _limit_model(params).model
    N = len(x)
    q, w = np.asarray(x, float)[:, 0:6].T, np.asarray(x, float)[:, 6:12].T
    bv = np.tile(base.vector()[:, None], (1, N))
    H_B = np.einsum("nji,nj->ni", _rotations(attitude), np.asarray(momentum, float))
    nu = F["base_twist_from_momentum"].map(N)(q, w, np.hstack([np.zeros((N, 3)), H_B]).T, np.asarray(payload).T, bv)
    nu_dot = F["base_acceleration"].map(N)(q, w, np.asarray(a, float).T, nu, np.asarray(tau, float).T, bv)
    f, m = F["interface_load_absolute"].map(N)(q, w, np.asarray(a, float).T, nu, nu_dot, np.asarray(payload).T)
    f, m = np.array(f).T, np.array(m).T
    return _four_loads(f, m)


# The phases of a reply that change what the ring carries: (carries the payload, can only push).
_REPLY_PHASES = {"push": (True, True), "stop": (False, False)}
# Every phase kind a reply names: the request's kinds and a separation's two phases.
_REPLY_KINDS = ("capture", "align", "retract", "push", "stop")


def _reply_faults(reply: Mapping[str, Any]) -> Faults:
    """A saved reply's ``faults`` echo, validated as a request's (:class:`ReplyError` naming it)."""
    data = reply.get("faults")
    if data is None:
        return Faults()
    from .request import schema  # local: request imports this module's package
    import jsonschema
    from jsonschema.exceptions import best_match
    err = best_match(jsonschema.Draft202012Validator(schema()["properties"]["faults"]).iter_errors(data))
    if err is not None:
        where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in err.absolute_path)
        raise ReplyError(f"not a faults list as a request gives it: {err.message[:200]}", f"faults{where}")
    try:
        return Faults.from_request(data)
    except InvalidRequest as exc:
        raise ReplyError(exc.message, exc.field) from None


class ReplyError(ValueError):
    """A saved reply that cannot be checked; ``field`` is the dotted path of what is wrong."""

    def __init__(self, message: str, field: str | None):
        super().__init__(message)
        self.field = field


@dataclasses.dataclass(frozen=True, kw_only=True)
class SavedPlan:
    """What a re-check reads of a saved reply, validated (:func:`saved_plan`).

    t (N,) [s]; x (N, 12) pose and twist; tau (N, 6) [N m]; phase (N,) indices into ``kinds``
    (None when the reply gives neither ``phase`` nor the phases' times and needs none); kinds:
    the phase kinds; payload (10,) or None (the reply gives none); overrides: the reply's
    ``model_overrides`` (None: not given); enabled: the limit switches of its ``constraints``
    (None: not given).
    """

    t: np.ndarray
    x: np.ndarray
    tau: np.ndarray
    phase: np.ndarray | None
    kinds: tuple[str, ...]
    payload: np.ndarray | None
    overrides: dict[str, Any] | None
    enabled: frozenset[str] | None


def _matrix(reply: Mapping[str, Any], key: str, n: int | None, cols: int | None) -> np.ndarray:
    """The reply's ``key`` as finite numbers: (n,) when ``cols`` is None, else (n, cols)."""
    v = reply.get(key)
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if not isinstance(v, list):
        raise ReplyError(f"must be a list of samples, got {type(v).__name__}", key)
    if n is not None and len(v) != n:
        raise ReplyError(f"has {len(v)} samples where t has {n}", key)
    for i, row in enumerate(v):
        items = [row] if cols is None else row
        if cols is not None and (not isinstance(row, list) or len(row) != cols):
            raise ReplyError(f"each sample must be {cols} numbers", f"{key}[{i}]")
        for j, x in enumerate(items):
            if not finite_number(x):
                where = f"{key}[{i}]" if cols is None else f"{key}[{i}][{j}]"
                raise ReplyError(f"must be a finite number, got {x!r}"[:120], where)
    return np.asarray(v, float).reshape((len(v),) if cols is None else (len(v), cols))


def saved_plan(reply: Mapping[str, Any]) -> SavedPlan:
    """Validate what a re-check reads of a saved reply (wherever it comes from: a file of
    ``plan -o``, a reply received from anywhere), once, with errors that name the field.

    ``t``: at least 2 finite, strictly increasing times from >= 0, no longer than the planner's
    longest horizon per phase (settings ``duration.max``); ``tau``, ``pose``, ``velocity``: one
    row of 6 finite numbers per sample; ``phases``: objects with a known ``kind`` (and numbers
    ``t_start``, ``t_end`` when given); ``phase``: an index into them per sample (or, for a
    separation, the phases' ``t_end`` to place the samples); ``payload`` and ``model_overrides``:
    objects; ``constraints``: a list of the request's limit switches.

    Raises
    ------
    ReplyError
        (a ValueError) naming the field.
    """
    if not isinstance(reply, Mapping):
        raise ReplyError(f"a reply is a JSON object, got {type(reply).__name__}", None)
    if "status" in reply and reply["status"] not in ("solved", "infeasible", "error"):
        raise ReplyError(f"a reply's status is solved, infeasible or error, got {reply['status']!r}"[:120], "status")
    for k in ("t", "tau", "pose", "velocity"):
        if k not in reply:
            raise ReplyError(f"reply has no {k!r}: checking needs t, tau, pose and velocity", k)
    t = _matrix(reply, "t", None, None)
    n = len(t)
    if n < 2:
        raise ReplyError(f"a plan has at least 2 samples, got {n}", "t")
    if t[0] < 0:
        raise ReplyError(f"times start at 0 or later, got {t[0]!r}", "t[0]")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise ReplyError(f"sample times must increase (t[{k - 1}] = {t[k - 1]!r}, t[{k}] = {t[k]!r})", f"t[{k}]")
    phases = reply.get("phases")
    if phases is not None and (not isinstance(phases, list) or not phases):
        raise ReplyError("must be a non-empty list of {kind, t_start, t_end}", "phases")
    kinds: list[str] = []
    for i, ph in enumerate(phases or ()):
        if not isinstance(ph, Mapping) or ph.get("kind") not in _REPLY_KINDS:
            what = ph.get("kind") if isinstance(ph, Mapping) else ph
            raise ReplyError(f"a phase is {{kind, t_start, t_end}} with kind one of {', '.join(_REPLY_KINDS)}, got "
                             f"{what!r}"[:160], f"phases[{i}]" + (".kind" if isinstance(ph, Mapping) else ""))
        for k in ("t_start", "t_end"):
            if k in ph and not finite_number(ph[k]):
                raise ReplyError(f"must be a finite number, got {ph[k]!r}"[:120], f"phases[{i}].{k}")
            slack = 1e-9 * (1.0 + abs(float(t[-1])))  # the phases' times are the samples' own
            if k in ph and not float(t[0]) - slack <= float(ph[k]) <= float(t[-1]) + slack:
                raise ReplyError(f"{float(ph[k]):.6g} s is outside the samples' times [{t[0]:.6g}, {t[-1]:.6g}] s",
                                 f"phases[{i}].{k}")
        if "t_start" in ph and "t_end" in ph and not float(ph["t_start"]) <= float(ph["t_end"]):
            raise ReplyError(f"a phase ends ({ph['t_end']:.6g} s) before it starts ({ph['t_start']:.6g} s)",
                             f"phases[{i}].t_end")
        kinds.append(ph["kind"])
    cap = default_settings()["duration"]["max"] * max(len(kinds), 1)
    if t[-1] - t[0] > cap:
        raise ReplyError(f"a horizon of {t[-1] - t[0]:.4g} s is beyond the planner's longest ({cap:g} s: "
                         f"{default_settings()['duration']['max']:g} s per phase)", "t")
    tau = _matrix(reply, "tau", n, 6)
    x = np.hstack([_matrix(reply, "pose", n, 6), _matrix(reply, "velocity", n, 6)])
    phase = None
    if "phase" in reply:
        raw = reply["phase"]
        raw = raw.tolist() if isinstance(raw, np.ndarray) else raw
        if not isinstance(raw, list) or len(raw) != n:
            raise ReplyError(f"must be one phase index per sample ({n})", "phase")
        for i, k in enumerate(raw):
            if isinstance(k, bool) or not isinstance(k, (int, float)) or k != int(k) or not 0 <= k < max(len(kinds), 1):
                raise ReplyError(f"must index the reply's {len(kinds)} phases (0 to {len(kinds) - 1}), got "
                                 f"{k!r}"[:120], f"phase[{i}]")
        phase = np.asarray(raw, int)
    elif any(k in _REPLY_PHASES for k in kinds):  # from the phase times: a boundary sample is the phase it ends
        missing = [i for i, ph in enumerate(phases) if "t_end" not in ph]
        if missing:
            raise ReplyError("a separation's reply places its samples by phase or by the phases' t_end",
                             f"phases[{missing[0]}].t_end")
        ends = np.array([float(ph["t_end"]) for ph in phases])
        phase = np.minimum(np.searchsorted(ends, t, side="left"), len(ends) - 1)
    payload = overrides = enabled = None
    if "payload" in reply:
        if not isinstance(reply["payload"], Mapping):
            raise ReplyError(f"must be an object {{mass, inertia, com}}, got {type(reply['payload']).__name__}",
                             "payload")
        try:
            payload = np.asarray(payload_from_request(reply["payload"]), float)
        except ParameterError as exc:
            raise ReplyError(exc.reason, exc.name) from None
    if reply.get("model_overrides") is not None:
        if not isinstance(reply["model_overrides"], Mapping):
            raise ReplyError(f"must be an object of parameter values, got {type(reply['model_overrides']).__name__}",
                             "model_overrides")
        overrides = dict(reply["model_overrides"])
    if "constraints" in reply:
        cons = reply["constraints"]
        if not isinstance(cons, list):
            raise ReplyError(f"must be a list of limit switches ({', '.join(CONSTRAINTS)}), got "
                             f"{type(cons).__name__}", "constraints")
        for i, c in enumerate(cons):
            if c not in CONSTRAINTS:
                raise ReplyError(f"unknown limit {c!r} (known: {', '.join(CONSTRAINTS)})"[:200], f"constraints[{i}]")
        enabled = frozenset(cons)
    return SavedPlan(t=t, x=x, tau=tau, phase=phase, kinds=tuple(kinds), payload=payload, overrides=overrides,
                     enabled=enabled)


def check_reply(reply: Mapping[str, Any], request: Mapping[str, Any] | None = None,
                params: Params | None = None, *, model: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Re-verify a saved reply independently of the solver: re-simulation and every limit.

    The reply is validated first (:func:`saved_plan`). Payload, model overrides and enabled
    limits come from ``request`` when given, else from the reply's ``payload``,
    ``model_overrides`` and ``constraints`` (which this planner's replies carry; a reply that
    lacks them is checked without payload, on the parameters, with every limit). ``model``:
    parameter overrides applied on top of either (a re-check against other parameters). A
    re-simulation that cannot be carried out (a motion that leaves the float range under
    absurd torques) is a failed check, with its ``note``. A floating base (the request's
    ``base``, else the reply's echo of it): both bodies re-simulated from B's twist
    ``base.velocity``, and B's pose compared with the reply's ``base_pose`` when it carries one
    (``base_error``). The failed drives likewise come from the request's or the reply's
    ``faults``.

    Raises
    ------
    ReplyError
        The reply cannot be checked (the field named); planner.errors.InvalidRequest, the
        ``request`` is refused; models.ParameterError, an override of ``model`` is.
    """
    plan = saved_plan(reply)
    p = params if params is not None else default()
    payload = np.zeros(PAYLOAD_SIZE)
    enabled = base = None
    faults = _reply_faults(reply) if request is None else Faults()
    if request is None:
        # A reply of this planner carries what the check needs besides its arrays.
        try:
            p = p.replace(plan.overrides or None)
        except ParameterError as exc:
            raise ReplyError(exc.reason, f"model_overrides.{exc.name}") from None
        payload = plan.payload if plan.payload is not None else payload
        enabled = plan.enabled
        if reply.get("base") is not None:  # a floating base, as planned
            try:
                base = base_from_request(reply["base"], params=p)
            except ParameterError as exc:
                raise ReplyError(exc.reason, exc.name) from None
    else:
        from .request import parse  # local: request imports this module's package
        r = parse(request, p)
        p = r.problem.params
        payload = np.asarray(r.problem.payload)
        enabled = r.problem.constraints
        base = r.problem.base
        faults = r.problem.faults
    if model:
        p = p.replace(model)
    push = None
    if plan.phase is not None and any(k in _REPLY_PHASES for k in plan.kinds):
        # A separation's phases: the payload is carried up to the release, the ring only pushes.
        flags = [_REPLY_PHASES.get(k, (True, False)) for k in plan.kinds]
        payload, push = phase_samples(payload, [f[0] for f in flags], [f[1] for f in flags], plan.phase)
    base_pose = None
    if base is not None and reply.get("base_pose") is not None:
        base_pose = _matrix(reply, "base_pose", len(plan.t), 6)
    try:
        with np.errstate(all="ignore"):
            return verify(p, plan.t, plan.x, plan.tau, payload, enabled, push=push, base=base,
                          base_pose=base_pose, faults=faults).verification.to_dict()
    except RuntimeError as exc:  # CasADi's integrators on a motion beyond the float range
        why = str(exc).strip().splitlines()[-1][:200] if str(exc).strip() else type(exc).__name__
        return {"max_state_error": None, "max_limit_violation": None, "passed": False,
                "note": f"the re-simulation under the reply's torques could not be carried out ({why}): the plan "
                        f"does not pass"}
