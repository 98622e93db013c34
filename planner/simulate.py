"""Compiled re-simulation of a plan: fixed-step Runge-Kutta with a step-doubling error bound.

The same motion as :class:`planner.verify.Simulator` (the forward dynamics of the model,
``forward_dynamics_pose``, under the torque linear between the samples, from the start state
or, with ``restart``, segment by segment from the planned states), integrated by the classical
fourth-order Runge-Kutta scheme with a fixed number of steps between check points instead of
CVODES. The whole plan is one CasADi Function (a ``mapaccum`` over the segments of a step
``mapaccum`` inside each), optionally compiled with gcc and cached like the planner's element
functions, so a re-simulation is one call instead of one integrator call per segment.

With a floating base (``two_body``) both bodies are re-simulated: the state is (q, w, nu, B's pose
in I) (24), integrated under the full two-body forward dynamics
(:func:`models.two_body.two_body_forward_dynamics`: the twelve Newton-Euler equations of both
bodies, not the momentum elimination the planner's NLP uses) and ``base_pose_rate``, with the
base's mass properties appended to each segment's parameters.

The certificate is the integration error itself. Every plan is integrated twice in the same
call, with ``n`` and ``n / 2`` steps per check interval. For RK4 the global error of the
coarse solution is about 16 times that of the fine one, so

    |x_fine - x_coarse| / 15   estimates the error of the fine solution, and
    |x_fine - x_coarse|        bounds it (15 times the estimate, valid once the coarse
                               solution is in the asymptotic regime, i.e. once the estimate is
                               small, which the acceptance below enforces).

A simulation is accepted when that bound is below ``error_fraction`` of the verification
tolerances (pose, angle; the twist against ``limit_tolerance`` times the nominal speeds); if
not, the number of steps is doubled, up to ``max_substeps``. The fine solution is returned.

With failed drives (``drives`` of :meth:`RKSimulator.run`: each drive's back-EMF damping and
which are locked) the motion is the one the faults make, :func:`fault_dynamics`: the commands
of the drives left, linear between the samples, a shorted drive's -drive_damping alpha_dot of
the simulated state, and each locked leg held: its reaction solved, with the twist rate, from
the equations of motion and the leg's acceleration-level constraint Lddot_i = 0 at every RK
stage (the start being at alpha_dot_i = 0, its length then stays what it was up to the
integration error, which the same step-doubling bound covers). On a floating base the same
faults enter the two-body dynamics: the reaction is solved with the twist rate from the ring's
rows of the two-body equations, B's acceleration given by its own rows (affine in both).
"""
from __future__ import annotations

import dataclasses
import functools
import logging
import subprocess
from typing import Any, Mapping

import casadi as ca
import numpy as np

from models import BASE_SIZE, PAYLOAD_SIZE, Params
from models import dynamics as dyn
from models import kinematics as kin
from models import two_body as tb

from .collocation import drive_torque
from .config import Settings, default_settings
from .jit import JIT_MODES, compiled, compiled_path, jit_mode

__all__ = ["SimulationConfig", "Simulation", "RKSimulator", "simulator", "fault_dynamics"]

log = logging.getLogger(__name__)

N_STATE = 12
N_PARAM = 6 + 6 + 1 + PAYLOAD_SIZE  # u0, u1, h, payload of one segment
N_STATE_TWO_BODY = N_STATE + 12  # a floating base: (q, w), then nu and B's pose in I
N_PARAM_TWO_BODY = N_PARAM + BASE_SIZE  # and the base's mass properties
N_DRIVES = 6 + 6  # with failed drives, after those: each drive's damping and lock flag
PLAN_FUNCTIONS_KEPT = 64  # per-mesh-size wrappers (a few kB each) kept per simulator


@dataclasses.dataclass(frozen=True, kw_only=True)
class SimulationConfig:
    """Settings of the compiled re-simulation (``[simulation]`` and ``[verification]`` of
    planner/settings.toml).

    check_points : states checked per segment (the end of the segment is the last one).
    substeps : RK4 steps of the fine solution per check interval (even; the coarse one takes half).
    max_substeps : the most steps per check interval before the simulation is declared unresolved.
    error_fraction : accepted error bound as a fraction of the verification tolerances.
    pose_tolerance [m], angle_tolerance [rad], limit_tolerance (relative), velocity_scale [m/s],
    angular_velocity_scale [rad/s]: what the error bound is measured against.
    jit : compile the segment function with gcc (cached under ``nlp.cache_dir``): "off", "wait"
    (compile now when not cached), "background" (interpreted until a background compilation
    lands); true/false stand for "wait"/"off"; DOCKPLAN_JIT overrides the settings' value.
    """

    check_points: int
    substeps: int
    max_substeps: int
    error_fraction: float
    pose_tolerance: float
    angle_tolerance: float
    limit_tolerance: float
    velocity_scale: float
    angular_velocity_scale: float
    jit: bool | str

    def __post_init__(self):
        if isinstance(self.jit, bool):
            object.__setattr__(self, "jit", "wait" if self.jit else "off")
        if self.jit not in JIT_MODES:
            raise ValueError(f"jit must be true, false or one of {', '.join(JIT_MODES)}, got {self.jit!r}")
        if self.check_points < 1:
            raise ValueError(f"check_points must be at least 1, got {self.check_points}")
        if self.substeps < 2 or self.substeps % 2:
            raise ValueError(f"substeps must be even and at least 2, got {self.substeps}")
        if self.max_substeps < self.substeps:
            raise ValueError(f"max_substeps ({self.max_substeps}) must be at least substeps ({self.substeps})")
        if not 0 < self.error_fraction < 1:
            raise ValueError(f"error_fraction must lie in (0, 1), got {self.error_fraction}")

    @classmethod
    def from_settings(cls, s: Mapping[str, Any] | None = None, **overrides: Any) -> "SimulationConfig":
        """From the planner settings (default: planner/settings.toml), fields overridable by keyword."""
        s = default_settings() if s is None else s
        sim, v, sc = s["simulation"], s["verification"], s["scaling"]
        jit = jit_mode(sim["jit"])  # the planner's switch DOCKPLAN_JIT, when set, applies here too
        fields = dict(check_points=int(v["check_points_per_interval"]), substeps=int(sim["substeps"]),
                      max_substeps=int(sim["max_substeps"]), error_fraction=float(sim["error_fraction"]),
                      pose_tolerance=float(v["pose_tolerance"]), angle_tolerance=float(v["angle_tolerance"]),
                      limit_tolerance=float(v["limit_tolerance"]), velocity_scale=float(sc["velocity"]),
                      angular_velocity_scale=float(sc["angular_velocity"]), jit=jit)
        unknown = set(overrides) - set(fields)
        if unknown:
            raise TypeError(f"unknown simulation settings: {sorted(unknown)}")
        fields.update(overrides)
        return cls(**fields)

    def error_scale(self) -> np.ndarray:
        """Per-state allowance of the integration error bound, (12,) in the state's units."""
        f = self.error_fraction
        return f * np.array([self.pose_tolerance] * 3 + [self.angle_tolerance] * 3
                            + [self.limit_tolerance * self.velocity_scale] * 3
                            + [self.limit_tolerance * self.angular_velocity_scale] * 3)


@dataclasses.dataclass(frozen=True)
class Simulation:
    """A re-simulated plan with its integration error.

    x : (N, 12) states at the samples; sub_x (M, 12), sub_u (M, 6) [N m], sub_t (M,) [s]: the
    states, torques and times at the check points (M = (N - 1) check_points, the segment ends
    included, as :meth:`planner.verify.Simulator.simulate`). error_estimate : (N, 12) estimated
    error of ``x`` (coarse/fine difference / 15); error_bound : (N, 12) its bound (the
    difference itself); sub_error_bound : (M, 12) the bound at the check points. substeps :
    RK4 steps per check interval used; resolved : whether the bound met the allowance.
    """

    x: np.ndarray
    sub_x: np.ndarray
    sub_u: np.ndarray
    sub_t: np.ndarray
    error_estimate: np.ndarray
    error_bound: np.ndarray
    sub_error_bound: np.ndarray
    substeps: int
    resolved: bool

    def max_error_bound(self) -> dict[str, float]:
        """Largest bound over samples and check points: position [m], angle [rad], v [m/s], omega [rad/s]."""
        b = np.vstack([self.error_bound, self.sub_error_bound])
        return {"position": float(b[:, 0:3].max()), "angle": float(b[:, 3:6].max()),
                "velocity": float(b[:, 6:9].max()), "angular_velocity": float(b[:, 9:12].max())}

    def max_base_error_bound(self) -> dict[str, float]:
        """A floating base (24 states): the largest bound on B's pose in I, position [m] and angle [rad]."""
        b = np.vstack([self.error_bound, self.sub_error_bound])
        return {"position": float(b[:, 18:21].max()), "angle": float(b[:, 21:24].max())}


def fault_dynamics(params: Params, x, u, damping, lock, payload, nu=None, base=None):
    """The twist rate dw/dt (6,), the torque each drive gives (6,) [N m] and, on a floating
    base, B's nu_dot (6,) (else None) at x = (q, w) (12,) under the commands u (6,) [N m] with
    failed drives: ``damping`` (6,) [N m s/rad] each drive's back-EMF damping (a shorted
    drive's), ``lock`` (6,) 1 for a locked drive, else 0; ``nu`` (6,) B's twist and ``base``
    its 10-vector for a floating base (None: B inertial).

    The torques are :func:`planner.collocation.drive_torque` with the locked legs' reactions r;
    (dw/dt, r) solve the equations of motion (the Newton-Euler residual, affine in both) with
    Lddot_i = 0 for each locked leg i and r_i = 0 for the others: one linear system of 12, no
    approximation (the reaction is a leg force along u_i, the constraint's normal, so it
    enters as a torque does). On a floating base the residual is the composite's rows of the
    two-body equations with B's acceleration from its own rows
    (:func:`models.two_body.base_acceleration`, affine in dw/dt and the torques), so the system
    stays one of 12; Lddot_i is relative kinematics, the same. CasADi expressions (SX or MX)."""
    q, w = x[0:6], x[6:12]
    z = ca.SX.sym("z", 12) if isinstance(x, ca.SX) else ca.MX.sym("z", 12)
    a, r = z[0:6], z[6:12]
    tau = drive_torque(params, x, u, damping, lock * r)
    if base is None:
        nu_dot = None
        res = dyn.dynamics_residual(params, q, w, a, tau, ca.DM.zeros(6), payload)
    else:
        nu_dot = tb.base_acceleration(params, q, w, a, nu, tau, base)
        res = tb.two_body_residual(params, q, w, a, nu, nu_dot, tau, payload, base)[0:6]
    held = lock * kin.leg_accelerations(params, q, w, a) / params.lam + (1 - lock) * r
    e = ca.vertcat(res, held)
    sol = ca.solve(ca.jacobian(e, z), -ca.substitute(e, z, ca.DM.zeros(12)))
    out = drive_torque(params, x, u, damping, lock * sol[6:12])
    return sol[0:6], out, None if nu_dot is None else ca.substitute(nu_dot, z, sol)


def _rk4_step(params: Params, faults: bool = False) -> ca.Function:
    """One RK4 step in normalized segment time: (x (12), s, ds, p (23)) -> x after ds.

    On a segment of length h [s] with torque u0 + s (u1 - u0), s in [0, 1], dx/ds = h f(x, tau(s)).
    faults : p carries N_DRIVES more (damping (6), lock flags (6)) and f is :func:`fault_dynamics`.
    """
    x, s, ds = ca.SX.sym("x", N_STATE), ca.SX.sym("s"), ca.SX.sym("ds")
    p = ca.SX.sym("p", N_PARAM + (N_DRIVES if faults else 0))
    u0, u1, h, pl = p[0:6], p[6:12], p[12], p[13:N_PARAM]

    xq, tq = ca.SX.sym("xq", N_STATE), ca.SX.sym("tq")
    tau = u0 + tq * (u1 - u0)
    q, w = xq[0:6], xq[6:12]
    if faults:
        acc = fault_dynamics(params, xq, tau, p[N_PARAM:N_PARAM + 6], p[N_PARAM + 6:], pl)[0]
    else:
        acc = dyn.forward_dynamics_pose(params, q, w, tau, ca.DM.zeros(6), pl)
    f = ca.Function("rhs", [xq, tq, p], [h * ca.vertcat(kin.pose_rate(q, w), acc)])
    return _rk4(f, x, s, ds, p)


def _rk4(f: ca.Function, x, s, ds, p) -> ca.Function:
    """The classical RK4 step of dx/ds = f(x, s, p) from x over ds, as the Function rk4_step."""
    k1 = f(x, s, p)
    k2 = f(x + 0.5 * ds * k1, s + 0.5 * ds, p)
    k3 = f(x + 0.5 * ds * k2, s + 0.5 * ds, p)
    k4 = f(x + ds * k3, s + ds, p)
    xn = x + ds / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4_step", [x, s, ds, p], [xn], ["x", "s", "ds", "p"], ["x_next"])


def _rk4_step_two_body(params: Params, faults: bool = False) -> ca.Function:
    """:func:`_rk4_step` of both bodies (a floating base): (x (24) = (q, w, nu, B's pose in I),
    s, ds, p (33) = (u0, u1, h, payload, base)), the full two-body forward dynamics; faults: p
    carries N_DRIVES more and the motion is :func:`fault_dynamics` on the two bodies."""
    x, s, ds = ca.SX.sym("x", N_STATE_TWO_BODY), ca.SX.sym("s"), ca.SX.sym("ds")
    p = ca.SX.sym("p", N_PARAM_TWO_BODY + (N_DRIVES if faults else 0))
    u0, u1, h, pl, b = p[0:6], p[6:12], p[12], p[13:N_PARAM], p[N_PARAM:N_PARAM_TWO_BODY]

    xq, tq = ca.SX.sym("xq", N_STATE_TWO_BODY), ca.SX.sym("tq")
    tau = u0 + tq * (u1 - u0)
    q, w, nu, pose = xq[0:6], xq[6:12], xq[12:18], xq[18:24]
    if faults:
        dl = p[N_PARAM_TWO_BODY:]
        wdot, _, nu_dot = fault_dynamics(params, xq[0:12], tau, dl[0:6], dl[6:12], pl, nu, b)
    else:
        wdot, nu_dot = tb.two_body_forward_dynamics(params, q, w, nu, tau, pl, b)
    rate = ca.vertcat(kin.pose_rate(q, w), wdot, nu_dot, tb.base_pose_rate(pose, nu))
    f = ca.Function("rhs", [xq, tq, p], [h * rate])
    return _rk4(f, x, s, ds, p)


def _segment_function(params: Params, check_points: int, substeps: int, two_body: bool = False,
                      faults: bool = False) -> ca.Function:
    """One segment, fine and coarse: (xf (n), xc (n), p) -> (x_end (2 n), checks (2 n, c)), n = 12
    (24 for ``two_body``: a floating base, both bodies), p (23) (33: the base's appended; N_DRIVES
    more with ``faults``: failed drives, :func:`_rk4_step`).

    ``checks`` holds the fine states (rows 0..n-1) and coarse states (rows n..2n-1) at the c
    check points s = 1/c, ..., 1; the fine solution takes ``substeps`` steps per check
    interval, the coarse one half as many.
    """
    step = _rk4_step_two_body(params, faults) if two_body else _rk4_step(params, faults)
    ns = N_STATE_TWO_BODY if two_body else N_STATE
    x = ca.MX.sym("x", 2 * ns)
    p = ca.MX.sym("p", (N_PARAM_TWO_BODY if two_body else N_PARAM) + (N_DRIVES if faults else 0))
    outs = []
    for j, n in enumerate((substeps, substeps // 2)):
        k = check_points * n
        ds = 1.0 / k
        s = ca.DM(np.arange(k) * ds).T
        traj = step.mapaccum("steps", k)(x[j * ns:(j + 1) * ns], s, ca.DM.ones(1, k) * ds,
                                          ca.repmat(p, 1, k))
        outs.append(traj[:, n - 1::n])  # (n, c) at the check points
    checks = ca.vertcat(*outs)
    name = (f"segment{'_faults' if faults else ''}_c{check_points}_n{substeps}"
            + ("_two_body" if two_body else ""))
    return ca.Function(name, [x, p], [checks[:, -1], checks], ["x", "p"], ["x_end", "checks"])


class RKSimulator:
    """Re-simulation of plans for one parameter set by compiled fixed-step RK4 with an error bound.

    Parameters
    ----------
    params : the mechanism's parameters.
    config : the simulation settings (default: :meth:`SimulationConfig.from_settings` of ``settings``).
    settings : the planner settings (default: planner/settings.toml): where compiled code is cached.
    two_body : a floating base: both bodies (24 states, the base's 10-vector given to :meth:`run`).
    """

    def __init__(self, params: Params, config: SimulationConfig | None = None, settings: Settings | None = None,
                 two_body: bool = False):
        self.params = params
        self.two_body = two_body
        self.n_state = N_STATE_TWO_BODY if two_body else N_STATE
        self.settings = settings if settings is not None else default_settings()
        self.config = config if config is not None else SimulationConfig.from_settings(self.settings)
        self._segments: dict[tuple[int, bool], ca.Function] = {}
        self._pending: dict[tuple[int, bool], Any] = {}  # (substeps, faults) -> the shared object being compiled (a Path)
        self._plans: dict[tuple[int, int, bool, bool], ca.Function] = {}

    def segment(self, substeps: int, faults: bool = False) -> ca.Function:
        """The (compiled when configured) segment function with ``substeps`` fine steps per check
        interval (``faults``: with failed drives); in "background" mode interpreted until its
        compiled code is in the cache."""
        key = (substeps, faults)
        landed = key in self._pending and self._pending[key].exists()
        if key not in self._segments or landed:
            f = _segment_function(self.params, self.config.check_points, substeps, self.two_body, faults)
            out = None
            if self.config.jit != "off":
                try:
                    out = compiled(f, self.settings, mode=self.config.jit)
                except (OSError, RuntimeError, subprocess.CalledProcessError) as exc:  # no compiler: interpret
                    log.warning("re-simulation not compiled (%s); evaluating it interpreted", exc)
            if out is None and self.config.jit in ("background", "cached"):
                self._pending[key] = compiled_path(f, self.settings)
            else:
                self._pending.pop(key, None)
            self._segments[key] = out if out is not None else f
            self._plans = {k: v for k, v in self._plans.items() if (k[1], k[3]) != key}
        return self._segments[key]

    def _plan_function(self, n_seg: int, substeps: int, restart: bool, faults: bool = False) -> ca.Function:
        key = (n_seg, substeps, restart, faults)
        seg = self.segment(substeps, faults)  # first: it drops the plans of a segment whose compiled code landed
        if key not in self._plans:
            # Open loop: the end state of each segment starts the next; restart: each segment
            # starts from its own given state.
            self._plans[key] = seg.map(n_seg) if restart else seg.mapaccum(n_seg)
            if len(self._plans) > PLAN_FUNCTIONS_KEPT:
                self._plans.pop(next(iter(self._plans)))
        return self._plans[key]

    def run(self, t: np.ndarray, tau: np.ndarray, x0: np.ndarray, payload: np.ndarray,
            restart: np.ndarray | None = None, refine: bool = True, base: np.ndarray | None = None,
            drives: tuple[np.ndarray, np.ndarray] | None = None) -> Simulation:
        """Integrate from x0 (12,) under tau (N, 6) [N m] linear between times t (N,) [s], with a
        payload (10,), or (N, 10) per sample: the segment from t[k] to t[k + 1] carries
        payload[k + 1] (that of the phase it belongs to: a release drops the payload after its
        sample), as :meth:`planner.verify.Simulator.simulate`.

        With ``restart`` (N, 12) every segment starts from restart[k] (segment-wise
        re-simulation). Returns a :class:`Simulation` with the error bound. ``refine`` False:
        the first step count's answer, resolved or not (no doubling). ``base`` (10,): the base's
        mass properties, for a two-body simulator (x0 then (24,): (q, w, nu, B's pose in I));
        its twist and pose are bounded like the ring's (nu as w, the pose as q). ``drives`` :
        with failed drives, (damping (6,) [N m s/rad], lock flags (6,)) (:func:`fault_dynamics`);
        ``tau`` is then the commands (zero for a drive that gives none) and ``sub_u`` too.
        """
        t = np.asarray(t, float)
        tau = np.asarray(tau, float)
        N = len(t)
        if t.ndim != 1 or N < 2 or tau.shape != (N, 6):
            raise ValueError(f"t must be (N,) with N >= 2 and tau (N, 6): got t {t.shape}, tau {tau.shape}")
        h = np.diff(t)
        if np.any(h <= 0):
            k = int(np.argmax(h <= 0))
            raise ValueError(f"sample times must increase (t[{k}] = {t[k]}, t[{k + 1}] = {t[k + 1]})")
        payload = np.asarray(payload, float)
        c = self.config.check_points
        n_seg = N - 1
        if payload.shape == (N, PAYLOAD_SIZE):  # per sample: segment k carries payload[k + 1] (its phase's)
            seg_payload = payload[1:].T
        else:
            seg_payload = np.tile(payload.reshape(PAYLOAD_SIZE)[:, None], (1, n_seg))
        P = np.vstack([tau[:-1].T, tau[1:].T, h[None, :], seg_payload])
        scale = self.config.error_scale()
        if self.two_body:
            P = np.vstack([P, np.tile(np.asarray(base, float).reshape(BASE_SIZE, 1), (1, n_seg))])
            scale = np.concatenate([scale, scale[6:12], scale[0:6]])
        faults = drives is not None
        if faults:
            P = np.vstack([P, np.tile(np.concatenate([np.asarray(v, float) for v in drives])[:, None], (1, n_seg))])
        n = self.config.substeps
        while True:
            if restart is None:
                x_in = np.concatenate([x0, x0]).astype(float)
            else:
                r = np.asarray(restart, float)[:-1].T
                x_in = np.vstack([r, r])
            _, checks = self._plan_function(n_seg, n, restart is not None, faults)(x_in, P)
            checks = np.array(checks)  # (2 n_state, n_seg c)
            fine, coarse = checks[:self.n_state].T, checks[self.n_state:].T
            bound = np.abs(fine - coarse)
            resolved = bool(np.all(bound <= scale[None, :]))
            if resolved or not refine or 2 * n > self.config.max_substeps:
                break
            n *= 2
        if not resolved and refine:
            log.warning("re-simulation unresolved at %d steps per check interval: error bound %s", n,
                        np.max(bound / scale[None, :]))
        X = np.empty((N, self.n_state))
        X[0] = x0 if restart is None else np.asarray(restart, float)[0]
        X[1:] = fine[c - 1::c]
        B = np.zeros((N, self.n_state))
        B[1:] = bound[c - 1::c]
        fr = np.arange(1, c + 1) / c
        sub_t = (t[:-1, None] + fr[None, :] * h[:, None]).ravel()
        sub_u = (tau[:-1, None, :] + fr[None, :, None] * (tau[1:] - tau[:-1])[:, None, :]).reshape(-1, 6)
        return Simulation(x=X, sub_x=fine, sub_u=sub_u, sub_t=sub_t, error_estimate=B / 15.0, error_bound=B,
                          sub_error_bound=bound, substeps=n, resolved=resolved)

    def simulate(self, t: np.ndarray, tau: np.ndarray, x0: np.ndarray, payload: np.ndarray,
                 restart: np.ndarray | None = None, drives: tuple[np.ndarray, np.ndarray] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`planner.verify.Simulator.simulate`: (X (N, 12), sub_x (M, 12), sub_u (M, 6), sub_t (M,)).

        X[0] is x0, also with ``restart`` (as the CVODES simulator's); :meth:`run` gives the
        error bound as well.
        """
        sim = self.run(t, tau, x0, payload, restart, drives=drives)
        X = sim.x.copy()
        X[0] = x0
        return X, sim.sub_x, sim.sub_u, sim.sub_t


@functools.lru_cache(maxsize=8)
def simulator(params: Params, settings: Settings | None = None, two_body: bool = False) -> RKSimulator:
    """The process's RK simulator of a parameter set (settings default: planner/settings.toml);
    ``two_body``: of both bodies, a floating base."""
    return RKSimulator(params, settings=settings, two_body=two_body)
