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

__all__ = ["ModelPlant", "Mismatch", "parse_mismatch", "true_payload", "true_base", "mismatched_plant",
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
        from .mockup import flight_settings  # the physical ranges of a flight's inputs (flight.toml [ranges])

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

    z, dt = x, h / substeps
    for _ in range(substeps):
        k1 = rate(z)
        k2 = rate(z + 0.5 * dt * k1)
        k3 = rate(z + 0.5 * dt * k2)
        k4 = rate(z + dt * k3)
        z = z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("step", [x, tau, pl, h], [z])
    wdot, nu_dot = accel(x)
    if floating:  # the payload's absolute momentum rate
        load = tb.interface_load_absolute(params, x[0:6], x[6:12], wdot, x[12:18], nu_dot, pl[0:PAYLOAD_SIZE])
    else:
        load = dyn.interface_load(params, x[0:6], x[6:12], wdot, pl)
    iface = ca.Function("interface", [x, tau, pl], [load])
    legs = ca.Function("legs", [x], [kin.leg_lengths(params, x[0:6])])
    return step, iface, legs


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

    def step(self, x: np.ndarray, tau: np.ndarray, h: float) -> np.ndarray:
        return np.array(self._step(x, tau, self._bodies, h), float).ravel()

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
