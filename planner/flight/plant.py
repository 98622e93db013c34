"""The command line's plant: the planner's model carrying the true (mismatched) vehicle.

``cli.py fly`` flies plans on this plant: the CasADi forward dynamics of :mod:`models.dynamics`
with the *true* payload (not the declared one the plans are made for), integrated by classical
RK4 over each constant-torque control cycle. With a floating base (a request's ``base``) the
plant is the two-body model (:mod:`models.two_body`) carrying the true vehicle and the true
base (their mass and inertia scaled by the mismatch). The test suite flies on independent plants
instead (tests/plant.py, tests/plant_two_body.py, numpy only), so that a model error cannot hide
itself there.

Shapes: state x = (q (6), w (6)) [m, rad, m/s, rad/s], relative to B; with a floating base
x (24,) = (q, w, nu, B's pose in I): nu = (V_B [m/s], Omega [rad/s]) B's twist in B axes, B's
pose (position of its origin [m], attitude (psi, theta, phi) [rad]) in I, the frame B occupied at
the flight's start; torques (6,) [N m].
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Mapping

import numpy as np

__all__ = ["ModelPlant", "Drives", "Mismatch", "parse_mismatch", "true_payload", "true_base", "mismatched_plant",
           "mismatch_text", "MISMATCH_NAMES"]

MISMATCH_NAMES = ("mass", "inertia", "com", "base_mass", "base_inertia")
"""What a mismatch names: the vehicle's mass and inertia factors and its centre-of-mass shift, and
a floating base's mass and inertia factors."""


@dataclasses.dataclass(frozen=True)
class Mismatch:
    """The true vehicle against the declared one: mass and inertia factors [1], and the centre
    of mass ``com`` [m] further from the ring centre along its own direction (along x_R when the
    declared one is at the centre); a floating base's mass and inertia factors ``base_mass``,
    ``base_inertia`` [1] (its centre of mass as declared)."""

    mass: float = 1.0
    inertia: float = 1.0
    com: float = 0.0
    base_mass: float = 1.0
    base_inertia: float = 1.0

    def __post_init__(self) -> None:
        from .settings import flight_settings  # the physical ranges of a flight's inputs (flight.toml [ranges])

        s = flight_settings()
        lo, hi = s.mismatch_factor
        for name in ("mass", "inertia", "base_mass", "base_inertia"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"mismatch {name}: a factor > 0 expected, got {v!r}")
            if not lo <= v <= hi:
                raise ValueError(f"mismatch {name}: a factor of {v:g} is beyond the physical range [{lo:g}, {hi:g}] "
                                 f"(planner/flight/flight.toml ranges.mismatch_factor: a vehicle known worse is "
                                 f"another vehicle)")
        if not math.isfinite(self.com):
            raise ValueError(f"mismatch com: a finite distance [m] expected, got {self.com!r}")
        if abs(self.com) > s.mismatch_com:
            raise ValueError(f"mismatch com: a shift of {self.com:g} m is beyond the physical range of +-"
                             f"{s.mismatch_com:g} m (planner/flight/flight.toml ranges.mismatch_com)")


def parse_mismatch(text: str) -> Mismatch:
    """``"mass=1.1,inertia=1.15,com=0.05,base_mass=1.1"`` -> Mismatch; a wrong item raises
    ValueError naming it."""
    out: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        k, eq, v = item.partition("=")
        k = k.strip()
        if k not in MISMATCH_NAMES or not eq:
            raise ValueError(f"{item!r}: expected NAME=VALUE with NAME one of {', '.join(MISMATCH_NAMES)}")
        try:
            out[k] = float(v)
        except ValueError:
            raise ValueError(f"{k}: {v.strip()!r} is not a number") from None
    return Mismatch(**out)


def mismatch_text(mismatch: Mismatch | None) -> str:
    """The true vehicle in words: ``as declared``, or its factors and centre-of-mass shift [mm]."""
    if mismatch is None:
        return "as declared"
    text = f"mass x{mismatch.mass:g}, inertia x{mismatch.inertia:g}, centre of mass {mismatch.com * 1e3:+g} mm"
    if (mismatch.base_mass, mismatch.base_inertia) != (1.0, 1.0):
        text += f"; base mass x{mismatch.base_mass:g}, base inertia x{mismatch.base_inertia:g}"
    return text


def true_payload(declared: Mapping[str, Any] | None, mismatch: Mismatch) -> np.ndarray:
    """The true payload 10-vector (models.payload) from the declared service/API.md payload."""
    from models import payload_from_request

    v = np.array(payload_from_request(declared), float)
    c = v[1:4]
    n = float(np.linalg.norm(c))
    u = c / n if n > 0 else np.array([1.0, 0.0, 0.0])
    v[0] *= mismatch.mass
    v[1:4] = c + mismatch.com * u
    v[4:10] *= mismatch.inertia
    return v


def true_base(declared: Mapping[str, Any], mismatch: Mismatch) -> np.ndarray:
    """The true base's mass-property 10-vector (:meth:`models.Base.vector`) from the declared
    service/API.md ``base``: mass and inertia scaled, centre of mass as declared."""
    from models import base_from_request

    v = base_from_request(declared).vector()
    v[0] *= mismatch.base_mass
    v[4:10] *= mismatch.base_inertia
    return v


def _rk4(rate: Any, x: Any, h: Any, substeps: int) -> Any:
    """x after h by ``substeps`` classical RK4 steps of dx/dt = rate(x) (CasADi expressions)."""
    z, dt = x, h / substeps
    for _ in range(substeps):
        k1 = rate(z)
        k2 = rate(z + 0.5 * dt * k1)
        k3 = rate(z + 0.5 * dt * k2)
        k4 = rate(z + dt * k3)
        z = z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


@functools.lru_cache(maxsize=8)
def _functions(params: Any, substeps: int, floating: bool = False):
    """(step, interface, legs): x (12, or 24 with a floating base) after h under tau, the
    interface wrench (6,) at x under tau, the leg lengths (6,) at x."""
    import casadi as ca

    from models import BASE_SIZE, PAYLOAD_SIZE
    from models import dynamics as dyn
    from models import kinematics as kin
    from models import two_body as tb

    x, tau, h = ca.SX.sym("x", 24 if floating else 12), ca.SX.sym("tau", 6), ca.SX.sym("h")
    pl = ca.SX.sym("payload", PAYLOAD_SIZE + (BASE_SIZE if floating else 0))  # the base's appended

    def accel(z):
        if floating:
            return tb.two_body_forward_dynamics(params, z[0:6], z[6:12], z[12:18], tau, pl[0:PAYLOAD_SIZE],
                                                pl[PAYLOAD_SIZE:])
        return dyn.forward_dynamics_pose(params, z[0:6], z[6:12], tau, ca.DM.zeros(6), pl), None

    def rate(z):
        a, nu_dot = accel(z)
        if floating:
            return ca.vertcat(kin.pose_rate(z[0:6], z[6:12]), a, nu_dot, tb.base_pose_rate(z[18:24], z[12:18]))
        return ca.vertcat(kin.pose_rate(z[0:6], z[6:12]), a)

    z = _rk4(rate, x, h, substeps)
    step = ca.Function("step", [x, tau, pl, h], [z])
    wdot, nu_dot = accel(x)
    if floating:  # the payload's absolute momentum rate
        load = tb.interface_load_absolute(params, x[0:6], x[6:12], wdot, x[12:18], nu_dot, pl[0:PAYLOAD_SIZE])
    else:
        load = dyn.interface_load(params, x[0:6], x[6:12], wdot, pl)
    iface = ca.Function("interface", [x, tau, pl], [load])
    legs = ca.Function("legs", [x], [kin.leg_lengths(params, x[0:6])])
    return step, iface, legs


@functools.lru_cache(maxsize=8)
def _fault_functions(params: Any, substeps: int):
    """(step, given, jam) of the mechanism with failed drives (:func:`planner.simulate.fault_dynamics`):
    x (12) after h under the commands u (6) with each drive's damping (6) and lock flags (6); the
    torque each drive gives (6) at x; the twist just after the legs of ``lock`` are jammed at x
    (a plastic impact: the impulse along those drives that stops their input links), that
    impulse (6) [N m s] and the input rates (6) [rad/s] before it."""
    import casadi as ca

    from models import PAYLOAD_SIZE
    from models import dynamics as dyn
    from models import kinematics as kin

    from ..simulate import fault_dynamics

    x, u, h = ca.SX.sym("x", 12), ca.SX.sym("u", 6), ca.SX.sym("h")
    c, lock, pl = ca.SX.sym("damping", 6), ca.SX.sym("lock", 6), ca.SX.sym("payload", PAYLOAD_SIZE)

    def rate(z):
        a = fault_dynamics(params, z, u, c, lock, pl)[0]
        return ca.vertcat(kin.pose_rate(z[0:6], z[6:12]), a)

    z = _rk4(rate, x, h, substeps)
    step = ca.Function("fault_step", [x, u, c, lock, pl, h], [z])
    given = ca.Function("given", [x, u, c, lock, pl], [fault_dynamics(params, x, u, c, lock, pl)[1]])
    # The jam: M dw = B rho (an impulse rho per drive, entering as a torque does) with the jammed
    # drives' input rates zero after it, C (w + dw) = 0 on those rows, rho zero on the others.
    q, w, a, tau = x[0:6], x[6:12], ca.SX.sym("a", 6), ca.SX.sym("tau", 6)
    res = dyn.dynamics_residual(params, q, w, a, tau, ca.DM.zeros(6), pl)
    M, B = ca.jacobian(res, a), -ca.jacobian(res, tau)
    C = ca.jacobian(kin.input_rates(params, q, w), w)
    L = ca.diag(lock)
    rho = ca.SX.sym("rho", 6)
    e = ca.vertcat(L @ (C @ (w + ca.solve(M, B @ rho))) + (ca.DM.eye(6) - L) @ rho)
    rho_sol = ca.solve(ca.jacobian(e, rho), -ca.substitute(e, rho, ca.DM.zeros(6)))
    w_after = w + ca.solve(M, B @ rho_sol)
    jam = ca.Function("jam", [x, lock, pl], [ca.vertcat(q, w_after), rho_sol, C @ w])
    return step, given, jam


@dataclasses.dataclass(frozen=True)
class Drives:
    """What the drives give in flight (:meth:`ModelPlant.step`): ``commanded`` (6,) bool, the
    drives that follow the command (a weak one within ``limit`` (6,) [N m]); ``damping`` (6,)
    [N m s/rad] a shorted drive's back-EMF; ``locked`` (6,) bool the jammed or braked drives. A
    drive neither commanded nor locked nor shorted gives zero (free, or every drive in a dropout)."""

    commanded: np.ndarray
    limit: np.ndarray
    damping: np.ndarray
    locked: np.ndarray

    def commands(self, tau: np.ndarray) -> np.ndarray:
        """The commands (6,) [N m] the drives follow of the torques asked ``tau`` (6,)."""
        return np.where(self.commanded, np.clip(tau, -self.limit, self.limit), 0.0)


class ModelPlant:
    """The model's mechanism carrying ``payload`` (10-vector, the true vehicle), integrated by
    ``substeps`` RK4 steps per control cycle (planner.flight.mockup.Plant); with ``base`` (the
    true base's 10-vector) the two-body model, state (24,) (module docstring)."""

    def __init__(self, params: Any, payload: np.ndarray, substeps: int = 2, base: np.ndarray | None = None):
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps!r}")
        self.params = params
        self.payload = np.asarray(payload, float)
        self.base = None if base is None else np.asarray(base, float)
        # what the Functions take: the payload, with a floating base's vector appended
        self._bodies = self.payload if self.base is None else np.concatenate([self.payload, self.base])
        self._step, self._iface, self._legs = _functions(params, int(substeps), self.base is not None)
        self._substeps = int(substeps)

    def step(self, x: np.ndarray, tau: np.ndarray, h: float, drives: Drives | None = None) -> np.ndarray:
        """The state after h [s] under the torques tau (6,) [N m]; with ``drives`` (failed drives,
        a dropout) under what they give of it (:func:`planner.simulate.fault_dynamics`)."""
        if drives is None:
            return np.array(self._step(x, tau, self._bodies, h), float).ravel()
        step = self._faulty()[0]
        return np.array(step(x, drives.commands(tau), drives.damping, drives.locked.astype(float), self.payload, h),
                        float).ravel()

    def given(self, x: np.ndarray, tau: np.ndarray, drives: Drives) -> np.ndarray:
        """The torque (6,) [N m] each drive gives at x of the torques asked ``tau``: a command, zero,
        the back-EMF law's, a locked drive's reaction."""
        return np.array(self._faulty()[1](x, drives.commands(tau), drives.damping, drives.locked.astype(float),
                                          self.payload), float).ravel()

    def jam(self, x: np.ndarray, legs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(state (12,) just after the drives ``legs`` (6,) bool lock at x, the impulse (6,) [N m s]
        each locked drive took to stop its input link, the input rates (6,) [rad/s] just before)."""
        out = self._faulty()[2](x, np.asarray(legs, float), self.payload)
        return tuple(np.array(o, float).ravel() for o in out)

    def _faulty(self):
        if self.base is not None:
            raise ValueError("failed drives in flight are modelled on an inertial base only (the request has a base)")
        return _fault_functions(self.params, self._substeps)

    def leg_lengths(self, x: np.ndarray) -> np.ndarray:
        return np.array(self._legs(x), float).ravel()

    def interface_wrench(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        return np.array(self._iface(x, tau, self._bodies), float).ravel()


def mismatched_plant(request: Mapping[str, Any], mismatch: Mismatch | None = None) -> ModelPlant:
    """The plant a capture ``request`` is flown on: the model of its parameters (``model``
    overrides on the default) carrying the true vehicle, its ``payload`` with ``mismatch``; with
    a ``base``, the two-body model with the true base too.

    Raises
    ------
    ValueError
        The request's ``model``, ``payload`` or ``base`` is refused (``models.ParameterError``,
        naming it).
    """
    from models import default

    m = mismatch or Mismatch()
    params = default().replace(request.get("model") or None)
    base = request.get("base")
    return ModelPlant(params, true_payload(request.get("payload"), m),
                      base=None if base is None else true_base(base, m))
