"""An independent plant: the mechanism and a (mismatched) vehicle, simulated with numpy/scipy.

Used to fly plans the way a flight computer would, on a vehicle that is not the model: no
casadi and no ``models/`` here; the dynamics are :mod:`tests.reference`'s Newton-Euler inverse
dynamics, solved for the twist rate (it is affine in it), integrated by scipy's DOP853 at
tight tolerances (:meth:`Plant.fly`) or, for a flight computer's constant-torque cycles, by a
fixed-step RK4 (:meth:`Plant.step`). A :class:`Sensor` adds white noise to what the flight computer sees.

Shapes: state x = (q (6), w (6)), pose q = (x, y, z, psi, theta, phi) [m, rad], twist
w = (v, omega) in B [m/s, rad/s]; torques tau (6,) [N m].
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np
from scipy.integrate import solve_ivp

import reference as ref

__all__ = ["Plant", "Sensor", "mismatched", "parse_mismatch"]


@dataclasses.dataclass(frozen=True)
class Plant:
    """The mechanism ``mech`` carrying the vehicle ``payload`` (the true one, not the declared)."""

    mech: ref.Mechanism
    payload: ref.Payload = ref.Payload()
    rtol: float = 1e-10
    atol: float = 1e-12
    substeps: int = 1
    # the twist rate at the start of the last step, for interface_wrench at that state
    _last: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)

    def accel(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Twist rate (6,) under torques tau (6,) at state x (12,): tau = tau0 + B wdot solved."""
        q, w = x[0:6], x[6:12]
        tau0 = ref.inverse_dynamics_pose(self.mech, q, w, np.zeros(6), payload=self.payload)
        B = np.empty((6, 6))
        for j in range(6):
            e = np.zeros(6)
            e[j] = 1.0
            B[:, j] = ref.inverse_dynamics_pose(self.mech, q, w, e, payload=self.payload) - tau0
        return np.linalg.solve(B, np.asarray(tau, float) - tau0)

    def rate(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """dx/dt (12,)."""
        return np.concatenate([ref.pose_rate(x[0:6], x[6:12]), self.accel(x, tau)])

    def linearization(self, x: np.ndarray, tau: np.ndarray, h: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """A (12, 12) = d rate / dx and B (12, 6) = d rate / dtau at (x, tau), by central
        differences of step h (error O(h^2) plus rounding over h: about 1e-9 relative at 1e-6)."""
        A = np.column_stack([(self.rate(x + h * e, tau) - self.rate(x - h * e, tau)) / (2 * h) for e in np.eye(12)])
        B = np.column_stack([(self.rate(x, tau + h * e) - self.rate(x, tau - h * e)) / (2 * h) for e in np.eye(6)])
        return A, B

    def fly(self, x0: np.ndarray, tau: Callable[[float], np.ndarray], t0: float, t1: float) -> np.ndarray:
        """The state at t1 from x0 at t0 under the torque law ``tau(t)`` (12,)."""
        sol = solve_ivp(lambda t, x: self.rate(x, tau(t)), (t0, t1), np.asarray(x0, float),
                        method="DOP853", rtol=self.rtol, atol=self.atol)
        if not sol.success:
            raise RuntimeError(f"plant integration failed at t = {sol.t[-1]:.3f} s: {sol.message}")
        return sol.y[:, -1]

    def step(self, x: np.ndarray, tau: np.ndarray, h: float) -> np.ndarray:
        """The state after h [s] under constant torques tau: ``substeps`` classical RK4 steps
        (a flight computer's 10 ms cycle is far shorter than the vehicle's time constants)."""
        x = np.asarray(x, float)
        tau = np.asarray(tau, float)
        dt = h / self.substeps
        for i in range(self.substeps):
            k1 = self.rate(x, tau)
            if i == 0:
                self._last.clear()
                self._last[(x.tobytes(), tau.tobytes())] = k1[6:12]
            k2 = self.rate(x + 0.5 * dt * k1, tau)
            k3 = self.rate(x + 0.5 * dt * k2, tau)
            k4 = self.rate(x + dt * k3, tau)
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def leg_lengths(self, x: np.ndarray) -> np.ndarray:
        return ref.leg_lengths(self.mech, x[0:6])

    def interface_wrench(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """The ring's wrench on the payload (F, M about the ring centre) in R axes (6,) under tau."""
        x, tau = np.asarray(x, float), np.asarray(tau, float)
        a = self._last.get((x.tobytes(), tau.tobytes()))
        F, M = ref.interface_load(self.mech, x[0:6], x[6:12], self.accel(x, tau) if a is None else a,
                                  self.payload)
        return np.concatenate([F, M])

    def input_rates(self, x: np.ndarray) -> np.ndarray:
        return ref.leg_matrix(self.mech, x[0:6]) @ x[6:12] / self.mech.lam


@dataclasses.dataclass
class Sensor:
    """White noise of standard deviation ``sigma`` (12,) on the state, seeded."""

    sigma: np.ndarray
    seed: int = 0

    def __post_init__(self) -> None:
        self.sigma = np.asarray(self.sigma, float)
        self._rng = np.random.default_rng(self.seed)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, float) + self.sigma * self._rng.standard_normal(12)


def parse_mismatch(text: str) -> dict[str, float]:
    """``"mass=1.1,inertia=1.15,com=0.05"`` -> {"mass": 1.1, "inertia": 1.15, "com": 0.05}."""
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        k, _, v = item.partition("=")
        if k not in ("mass", "inertia", "com"):
            raise ValueError(f"unknown mismatch {k!r} (known: mass, inertia, com)")
        out[k] = float(v)
    return out


def mismatched(declared: ref.Payload, *, mass: float = 1.0, inertia: float = 1.0, com: float = 0.0) -> ref.Payload:
    """The true vehicle: mass and inertia scaled, centre of mass moved ``com`` [m] further
    along its own direction from the ring centre (along x_R when the declared one is at it)."""
    c = declared.c
    n = float(np.linalg.norm(c))
    u = c / n if n > 0 else np.array([1.0, 0.0, 0.0])
    return ref.Payload(declared.mass * mass, tuple(c + com * u), tuple(map(tuple, declared.I * inertia)))
