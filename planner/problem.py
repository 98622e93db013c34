"""Problems and transcriptions: plain, frozen data (no CasADi here).

A :class:`Problem` says what to plan (phases, start state, goal, payload, limits, objective,
optionally a floating base: the active vehicle as a free body, :class:`models.Base`, and the
failed drives: :class:`Faults`);
a :class:`Transcription` says how to discretize it (method, intervals per phase, degree). The
two are kept apart, as rockit and python-control do: the same problem can be solved on any
grid, and a problem *shape* (:meth:`Problem.shape` plus the transcription) is built once.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Mapping

import numpy as np

from models import Base, Params

from .config import Settings, default_settings
from .errors import InvalidRequest

__all__ = [
    "KINDS", "PHASE_KINDS", "METHODS", "CONSTRAINTS", "FAULT_MODES", "Transcription", "Phase", "Problem",
    "Fault", "Faults", "drive_rates", "held_twist",
    "x_min_coaxial", "x_max_coaxial", "separation_phases", "push_horizon", "stop_time", "capture_horizon", "phase_goal", "holding_torque", "start_torque",
    "release_phases",
]

KINDS = ("capture", "align", "retract", "separate", "sequence")
# The kinds a sequence's ``phases`` names (separate plans two NLP phases: push, then stop).
PHASE_KINDS = ("capture", "align", "retract", "separate")
METHODS = ("hermite-simpson", "legendre-gauss-radau")
# The request's limit switches (each enables the limits of planner.limits with that switch).
CONSTRAINTS = ("torque", "torque_rate", "speed", "stroke", "cone", "singularity", "interface")
# What a failed drive does (service/API.md "Faults", models/MODEL.md "Failed drives").
FAULT_MODES = ("weak", "free", "shorted", "locked")
N_LEGS = 6


@dataclasses.dataclass(frozen=True, kw_only=True)
class Transcription:
    """How a problem is discretized.

    method : "hermite-simpson" (separated form, control linear on each interval) or
        "legendre-gauss-radau" (orthogonal collocation of ``degree``, control linear between
        collocation points).
    intervals : intervals per phase (a tuple, one per phase, or an int for all).
    degree : LGR polynomial degree (ignored by Hermite-Simpson).
    """

    method: str = "hermite-simpson"
    intervals: int | tuple[int, ...] = 40
    degree: int = 3

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InvalidRequest(f"unknown method {self.method!r} (known: {', '.join(METHODS)})", "grid.method")
        cap = default_settings()["grid"]["max_intervals"]
        ints = self.intervals if isinstance(self.intervals, tuple) else (self.intervals,)
        for n in ints:
            if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= cap:
                raise InvalidRequest(f"intervals must be an integer in [2, {cap}], got {n!r}", "grid.intervals")
        if isinstance(self.degree, bool) or not isinstance(self.degree, int) or not 1 <= self.degree <= 9:
            raise InvalidRequest(f"degree must be an integer in [1, 9], got {self.degree!r}", "grid.degree")

    def per_phase(self, n_phases: int) -> tuple[int, ...]:
        """Intervals of each phase."""
        if isinstance(self.intervals, tuple):
            if len(self.intervals) != n_phases:
                raise InvalidRequest(f"{len(self.intervals)} interval counts for {n_phases} phases", "grid.intervals")
            return self.intervals
        return (self.intervals,) * n_phases

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> "Transcription":
        """From the request's ``grid`` object; unknown keys are refused."""
        g = default_settings()["grid"]
        if data is None:
            return cls(method=g["method"], intervals=g["intervals"], degree=g["degree"])
        unknown = sorted(set(data) - {"method", "intervals", "degree"})
        if unknown:
            raise InvalidRequest(f"unknown grid option {unknown[0]!r} (known: method, intervals, degree)",
                                 f"grid.{unknown[0]}")
        ints = data.get("intervals", g["intervals"])
        if isinstance(ints, list):
            ints = tuple(ints)
        return cls(method=data.get("method", g["method"]), intervals=ints, degree=data.get("degree", g["degree"]))


@dataclasses.dataclass(frozen=True, kw_only=True)
class Phase:
    """One phase: its horizon within [duration_min, duration_max] [s]; its end pose within
    [end_lb, end_ub] (shape (6,); equal bounds fix a component); its end twist within
    [end_velocity_lb, end_velocity_ub] (6,) [m/s, rad/s] (None: at rest, zero); its end is an
    equilibrium of the twist rate (zero) either way.

    payload : whether the payload is carried (False: the ring alone, e.g. after a release);
    push_only : the latches are open, the ring can only push: axial interface load >= 0.
    kind : capture, align, retract, or push and stop (the two phases of a separation).
    """

    kind: str
    duration_min: float
    duration_max: float
    end_lb: tuple[float, ...]
    end_ub: tuple[float, ...]
    end_velocity_lb: tuple[float, ...] | None = None
    end_velocity_ub: tuple[float, ...] | None = None
    payload: bool = True
    push_only: bool = False


@dataclasses.dataclass(frozen=True, kw_only=True)
class Fault:
    """One failed drive, in force from t = 0.

    leg : 1..6; mode : one of FAULT_MODES; torque_scale : for ``weak`` the fraction of tau_max
    and tau_dot_max the drive still gives, in (0, 1) (1 for the other modes, which give no
    command at all).
    """

    leg: int
    mode: str
    torque_scale: float = 1.0

    def __post_init__(self) -> None:
        if isinstance(self.leg, bool) or not isinstance(self.leg, int) or not 1 <= self.leg <= N_LEGS:
            raise InvalidRequest(f"a fault's leg must be an integer in [1, {N_LEGS}], got {self.leg!r}", "faults")
        if self.mode not in FAULT_MODES:
            raise InvalidRequest(f"unknown fault mode {self.mode!r} (known: {', '.join(FAULT_MODES)})", "faults")
        if self.mode == "weak" and not 0 < self.torque_scale < 1:
            raise InvalidRequest(f"a weak drive's torque_scale must lie in (0, 1), got {self.torque_scale!r}", "faults")
        if self.mode != "weak" and self.torque_scale != 1.0:
            raise InvalidRequest(f"torque_scale applies to a weak drive only, not to a {self.mode} one", "faults")

    def describe(self) -> str:
        """'leg 3 free', 'leg 2 weak (torque_scale 0.5)'."""
        extra = f" (torque_scale {self.torque_scale:g})" if self.mode == "weak" else ""
        return f"leg {self.leg} {self.mode}{extra}"

    def to_dict(self) -> dict[str, Any]:
        """The request's form: {"leg", "mode"} (and "torque_scale" for a weak drive)."""
        out: dict[str, Any] = {"leg": self.leg, "mode": self.mode}
        if self.mode == "weak":
            out["torque_scale"] = self.torque_scale
        return out


@dataclasses.dataclass(frozen=True)
class Faults:
    """The failed drives of a problem (at most one fault per leg, sorted by leg) and what they
    make of each drive's torque tau_i (models/MODEL.md, "Failed drives"):

    * weak: a command within torque_scale times tau_max and tau_dot_max;
    * free: tau_i = 0 (no command; the rotor's inertia stays);
    * shorted: tau_i = -drive_damping alpha_dot_i (no command: the back-EMF's law);
    * locked: alpha_dot_i = 0 throughout, tau_i the brake's reaction, |tau_i| <= brake_torque.

    Empty (the default): six healthy drives. Per-leg arrays are (6,), legs in order.
    """

    items: tuple[Fault, ...] = ()

    def __post_init__(self) -> None:
        legs = [f.leg for f in self.items]
        for leg in sorted(set(legs)):
            if legs.count(leg) > 1:
                raise InvalidRequest(f"leg {leg} has {legs.count(leg)} faults: at most one per leg", "faults")
        object.__setattr__(self, "items", tuple(sorted(self.items, key=lambda f: f.leg)))

    def __bool__(self) -> bool:
        return bool(self.items)

    def __iter__(self):
        return iter(self.items)

    def __len__(self) -> int:
        return len(self.items)

    def _mask(self, *modes: str) -> np.ndarray:
        m = np.zeros(N_LEGS, dtype=bool)
        for f in self.items:
            if f.mode in modes:
                m[f.leg - 1] = True
        return m

    def mode(self, j: int) -> str:
        """The mode of the drive of leg index j (0-based), "healthy" when it has no fault."""
        return next((f.mode for f in self.items if f.leg == j + 1), "healthy")

    @property
    def commanded(self) -> np.ndarray:
        """(6,) bool: the drives that follow a command (healthy and weak)."""
        return ~self._mask("free", "shorted", "locked")

    @property
    def locked(self) -> np.ndarray:
        """(6,) bool: the locked drives."""
        return self._mask("locked")

    @property
    def limit_scale(self) -> np.ndarray:
        """(6,): the factor on each drive's torque and torque-rate limits: 1 healthy, its
        torque_scale weak, inf for a drive that gives no command (its torque is physics, not
        a command: the drive limits do not apply to it; a locked drive's has the brake's)."""
        out = np.where(self.commanded, 1.0, math.inf)
        for f in self.items:
            if f.mode == "weak":
                out[f.leg - 1] = f.torque_scale
        return out

    def damping(self, p: Params) -> np.ndarray:
        """(6,) [N m s/rad]: each drive's back-EMF damping, ``drive_damping`` where shorted."""
        return np.where(self._mask("shorted"), p.drive_damping, 0.0)

    def describe(self) -> str:
        """The faults in words: 'leg 3 free', 'leg 1 weak (torque_scale 0.5) and leg 4 locked'."""
        parts = [f.describe() for f in self.items]
        return " and ".join(parts) if len(parts) < 3 else ", ".join(parts[:-1]) + " and " + parts[-1]

    def to_list(self) -> list[dict[str, Any]]:
        """The request's ``faults`` (plain data)."""
        return [f.to_dict() for f in self.items]

    @classmethod
    def from_request(cls, data: Any) -> "Faults":
        """The request's ``faults`` list (already checked against the schema), refused by its
        dotted field (``faults[1].torque_scale``) where a value is impossible."""
        if data is None:
            return cls()
        items, seen = [], {}
        for i, d in enumerate(data):
            where = f"faults[{i}]"
            leg, mode = d["leg"], d["mode"]
            if leg in seen:
                raise InvalidRequest(f"leg {leg} already has a fault ({seen[leg]}): at most one per leg", f"{where}.leg")
            seen[leg] = where
            if mode == "weak" and "torque_scale" not in d:
                raise InvalidRequest("a weak drive needs its torque_scale, in (0, 1)", f"{where}.torque_scale")
            if mode != "weak" and "torque_scale" in d:
                raise InvalidRequest(f"torque_scale applies to a weak drive only, not to a {mode} one",
                                     f"{where}.torque_scale")
            try:
                items.append(Fault(leg=leg, mode=mode, torque_scale=float(d.get("torque_scale", 1.0))))
            except InvalidRequest as exc:
                raise InvalidRequest(str(exc), where) from None
        return cls(tuple(items))


@dataclasses.dataclass(frozen=True, kw_only=True)
class Problem:
    """What to plan.

    start_pose (6,) [m, rad]; start_velocity (6,) = (v, omega) in B [m/s, rad/s];
    payload (10,) (see models.dynamics.payload_vector); objective weights on the integral of
    tau^T tau [1/(N^2 m^2 s)] and on the horizon [1/s]; ``constraints`` the enabled limits;
    ``total_duration`` an optional (min, max) on the sum of the phase horizons [s];
    ``start_torque`` (6,) [N m] the torque the drives hold at t = 0 (the first knot's torque is
    fixed to it, so that the plan continues it without a step), or None: free (see
    :func:`start_torque` for the rule a request follows; it applies to the drives that follow a
    command). ``base`` : the active vehicle as a free rigid body (models/MODEL.md "A floating
    base"), or None: B is inertial. With a base the start state, the goal and every rest stay
    relative to B (what the encoders measure). ``faults`` the failed drives (:class:`Faults`,
    none by default).
    """

    kind: str
    phases: tuple[Phase, ...]
    start_pose: tuple[float, ...]
    start_velocity: tuple[float, ...]
    payload: tuple[float, ...]
    params: Params
    weight_torque: float = 1.0
    weight_time: float = 0.0
    constraints: frozenset[str] = frozenset(CONSTRAINTS)
    total_duration: tuple[float, float] | None = None
    start_torque: tuple[float, ...] | None = None
    base: Base | None = None
    faults: Faults = Faults()

    @property
    def x0(self) -> np.ndarray:
        """Start state (q, w), shape (12,)."""
        return np.concatenate([self.start_pose, self.start_velocity])


@functools.lru_cache(maxsize=32)
def x_min_coaxial(p: Params) -> float:
    """Smallest ring x on the coaxial line inside the stroke and the cone (bisection) [m].

    Cached per parameter set: the bisection (1-2 ms) ran twice per capture request."""
    a, b = p.base_points(), p.ring_points()

    def ok(x: float) -> bool:
        l = np.array([x, 0.0, 0.0]) + b - a
        L = np.linalg.norm(l, axis=1)
        return bool(np.all(L >= p.L_min) and np.all(np.arccos(np.clip(l[:, 0] / L, -1, 1)) <= p.cone))

    lo, hi = 0.0, p.h_0
    if ok(lo):
        return lo
    for _ in range(60):  # 2^-60 of h_0: round-off
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


def stop_time(p: Params, pose: np.ndarray, velocity: np.ndarray, settings: Settings | None = None) -> float:
    """Time to rest under constant deceleration over ``guess.stroke_use`` of the axial room
    left, at the linear speed of ``velocity`` [s] (inf when at rest or out of room)."""
    room = max(float(pose[0]) - x_min_coaxial(p), 0.0)
    speed = float(np.linalg.norm(velocity[0:3]))
    if speed <= 0 or room <= 0:
        return math.inf
    s = settings if settings is not None else default_settings()
    return 2 * s["guess"]["stroke_use"] * room / speed


def capture_horizon(p: Params, pose: np.ndarray, velocity: np.ndarray, settings: Settings | None = None) -> float:
    """Default capture horizon [s]: :func:`stop_time` within the settings' capture bounds.
    (With a free horizon the min-torque optimum is flat past the stop: holding at rest costs
    no torque.)"""
    s = settings if settings is not None else default_settings()
    d = s["duration"]["capture"]
    return float(np.clip(stop_time(p, pose, velocity, s), d["min"], d["max"]))


def phase_goal(kind: str, params: Params, goal: np.ndarray | None, last: bool) -> tuple[np.ndarray, np.ndarray]:
    """End-pose bounds (lb, ub) of a phase of ``kind`` (goal applies to the last phase only)."""
    inf = math.inf
    if goal is not None and last:
        return goal.copy(), goal.copy()
    if kind in ("capture", "push", "stop"):
        return np.full(6, -inf), np.full(6, inf)
    if kind == "align":
        lb = np.zeros(6)
        ub = np.zeros(6)
        lb[0], ub[0] = -inf, inf
        return lb, ub
    q = params.q_retracted
    return q.copy(), q.copy()


def _rotation(angles) -> np.ndarray:
    """R_BR = Rz(phi) Ry(theta) Rx(psi) (models/MODEL.md), numpy, (3, 3)."""
    psi, theta, phi = (float(a) for a in angles)
    cx, sx, cy, sy, cz, sz = math.cos(psi), math.sin(psi), math.cos(theta), math.sin(theta), math.cos(phi), math.sin(phi)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _leg_matrix(p: Params, pose: np.ndarray) -> np.ndarray:
    """A (6, 6) with dL/dt = A (v, omega): rows (u_i, (R b_i) x u_i) (models/MODEL.md), numpy."""
    Rb = p.ring_points() @ _rotation(pose[3:6]).T  # (6, 3): R b_i
    l = pose[0:3] + Rb - p.base_points()
    u = l / np.linalg.norm(l, axis=1, keepdims=True)
    return np.hstack([u, np.cross(Rb, u)])


def drive_rates(p: Params, pose, velocity) -> np.ndarray:
    """alpha_dot (6,) [rad/s] of the input links at ``pose`` (6,) moving with the twist
    ``velocity`` (6,) = (v, omega) in B: A w / lambda (numpy)."""
    return _leg_matrix(p, np.asarray(pose, float)) @ np.asarray(velocity, float) / p.lam


def held_twist(p: Params, pose, velocity, legs: np.ndarray) -> np.ndarray:
    """The twist (6,) nearest to ``velocity`` (6,) (v, omega) in B at ``pose`` (6,) that keeps
    the input links of ``legs`` ((6,) bool) still: the projection onto A_i w = 0 (numpy)."""
    w = np.asarray(velocity, float)
    legs = np.asarray(legs, bool)
    if not legs.any():
        return w.copy()
    A = _leg_matrix(p, np.asarray(pose, float))[legs]
    return w - A.T @ np.linalg.solve(A @ A.T, A @ w)


def holding_torque(p: Params, pose, payload) -> np.ndarray:
    """The torques (6,) [N m] that hold the ring (with ``payload``, the 10-vector) still at
    ``pose`` (6,): zero twist and twist rate, so the legs carry the weight alone,
    A^T tau / lambda = -(m g, (R c) x m g) (models/MODEL.md, Dynamics). Zero in orbit."""
    pose = np.asarray(pose, float)
    pl = np.asarray(payload, float)
    g = np.asarray(p.g, float)
    if not np.any(g):
        return np.zeros(6)
    R = _rotation(pose[3:6])
    A = _leg_matrix(p, pose)
    m = p.m_r + pl[0]
    rc = R @ (pl[0] * pl[1:4] / m)
    G = np.concatenate([m * g, np.cross(rc, m * g)])
    return p.lam * np.linalg.solve(A.T, -G)


def start_torque(kind: str, p: Params, pose, velocity, payload) -> np.ndarray | None:
    """The torque a plan of ``kind`` starts from (the :attr:`Problem.start_torque` rule), (6,) [N m].

    The drives hold their torque through t = 0, so that no plan starts with a step:

    * capture (its first phase): the torque the drives held before latching, the ring alone
      at rest at the start pose (its holding torque: zero in orbit);
    * align, retract, separate, a sequence not starting with a capture: from rest (zero start velocity),
      the holding torque of the ring with its payload at the start pose; from a moving start the
      torque held is not known here: None (free).
    """
    if kind == "capture":
        return holding_torque(p, pose, np.zeros_like(np.asarray(payload, float)))
    # separate: the vehicle latched and still at the start: from rest like align and retract.
    if np.any(np.asarray(velocity, float) != 0):
        return None
    return holding_torque(p, pose, payload)


def x_max_coaxial(p: Params) -> float:
    """Largest ring x on the coaxial line inside the stroke and the cone (bisection) [m]."""
    a, b = p.base_points(), p.ring_points()

    def ok(x: float) -> bool:
        l = np.array([x, 0.0, 0.0]) + b - a
        L = np.linalg.norm(l, axis=1)
        return bool(np.all(L <= p.L_max) and np.all(np.arccos(np.clip(l[:, 0] / L, -1, 1)) <= p.cone))

    lo, hi = p.h_0, p.L_max + p.h_0
    for _ in range(60):  # 2^-60 of the bracket: round-off
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def separation_phases(p: Params, pose, speed: float, rate_max: float, spans: tuple[tuple[float, float], ...]
                      ) -> tuple[Phase, Phase]:
    """The two phases of a push-off from ``pose`` (6,): ``push`` (payload on, latches open: the
    ring only pushes) ending at release, where the vehicle moves along the docking axis at
    ``speed`` [m/s] with rates within ``rate_max`` [rad/s]; ``stop`` (the ring alone) ending at
    rest. ``spans`` : ((min, max) of push, (min, max) of stop) [s]."""
    inf = math.inf
    free = np.full(6, -inf), np.full(6, inf)
    vlb = (speed, -inf, -inf, -rate_max, -rate_max, -rate_max)
    vub = (speed, inf, inf, rate_max, rate_max, rate_max)
    push = Phase(kind="push", duration_min=spans[0][0], duration_max=spans[0][1], end_lb=tuple(free[0]),
                 end_ub=tuple(free[1]), end_velocity_lb=vlb, end_velocity_ub=vub, push_only=True)
    stop = Phase(kind="stop", duration_min=spans[1][0], duration_max=spans[1][1], end_lb=tuple(free[0]),
                 end_ub=tuple(free[1]), payload=False)
    return push, stop


def push_horizon(p: Params, pose, speed: float, settings: Settings | None = None) -> float:
    """Default push horizon [s]: constant acceleration to ``speed`` over ``separation.push_stroke``
    of axial travel (within the stroke left), 2 d / speed, within the settings' push bounds."""
    s = settings if settings is not None else default_settings()
    sep = s["separation"]
    d = min(sep["push_stroke"], max(x_max_coaxial(p) - float(pose[0]), 0.0) * s["guess"]["stroke_use"])
    T = 2 * d / speed if speed > 0 and d > 0 else sep["push"]["max"]
    return float(np.clip(T, sep["push"]["min"], sep["push"]["max"]))


def release_phases(phases: tuple[Phase, ...]) -> tuple[int, ...]:
    """Indices k of the phases that start where the payload is let go (carried in phase k - 1,
    not in phase k: a separation's stop). With a floating base the momentum of what stays
    changes there: the payload leaves with its own, which depends on the motion at release."""
    return tuple(k for k in range(1, len(phases)) if phases[k - 1].payload and not phases[k].payload)
