"""An independent plant of two free bodies: the mechanism between a floating base and a (mismatched)
vehicle, simulated with numpy (tests/reference_two_body.py: three rigid bodies in the inertial
frame, rotation matrices, no casadi and no ``models/``).

It follows the flight mockup's Plant protocol with a floating base (planner/flight/mockup.py):
state x (24,) = (q, w relative to B, in B; nu = (V_B, Omega) B's twist in B axes; B's pose in I:
the position of its origin [m] and its angles (psi, theta, phi) [rad], R_IB = Rz Ry Rx). Each
control cycle converts that state to the absolute one (reference_two_body.absolute_state), takes
``substeps`` classical RK4 steps of the absolute equations under the constant torque (positions,
rotation matrices and velocities in I), and converts back (reference_two_body.relative_state;
B's angles read off R_IB by reference.angles_from_rotation).
"""
from __future__ import annotations

import dataclasses

import numpy as np

import reference as ref
import reference_two_body as rt


@dataclasses.dataclass(frozen=True)
class TwoBodyPlant:
    """The mechanism ``mech`` between the base ``base`` and the vehicle ``payload`` (the true ones)."""

    mech: ref.Mechanism
    base: rt.FreeBody
    payload: ref.Payload
    substeps: int = 1

    def absolute(self, x: np.ndarray) -> rt.State:
        """The absolute state of the three bodies at the plant state x (24,)."""
        x = np.asarray(x, float)
        return rt.absolute_state(x[0:6], x[6:12], x[12:18], ref.rotation(x[21:24]), x[18:21])

    def relative(self, st: rt.State) -> np.ndarray:
        """The plant state (24,) of an absolute state."""
        q, w, nu = rt.relative_state(st)
        return np.concatenate([q, w, nu, st.r_B, ref.angles_from_rotation(st.R_IB)])

    def _rate(self, y: np.ndarray, tau: np.ndarray) -> np.ndarray:
        st = rt._unpack(y)
        acc = rt.forward_dynamics(self.mech, self.base, self.payload, st, tau)
        return rt._pack(rt.State(st.v_O, ref.skew(st.Om) @ st.R_IB, acc.a_O, acc.Om_dot,
                                 st.v_c, ref.skew(st.W) @ st.R_IR, acc.a_c, acc.W_dot))

    def step(self, x: np.ndarray, tau: np.ndarray, h: float) -> np.ndarray:
        """The state (24,) after h [s] under the constant torques tau (6,) [N m]."""
        tau = np.asarray(tau, float)
        y = rt._pack(self.absolute(x))
        dt = h / self.substeps
        for _ in range(self.substeps):
            k1 = self._rate(y, tau)
            k2 = self._rate(y + 0.5 * dt * k1, tau)
            k3 = self._rate(y + 0.5 * dt * k2, tau)
            k4 = self._rate(y + dt * k3, tau)
            y = y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return self.relative(rt._unpack(y))

    def leg_lengths(self, x: np.ndarray) -> np.ndarray:
        """Leg lengths (6,) [m]: a distance, the same in either frame."""
        return ref.leg_lengths(self.mech, np.asarray(x, float)[0:6])

    def interface_wrench(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """The ring's wrench on the payload (its absolute momentum rate: F, M about the ring centre)
        in R axes (6,) under tau."""
        st = self.absolute(x)
        F, M = rt.payload_momentum_rate(self.payload, st, rt.forward_dynamics(self.mech, self.base, self.payload,
                                                                               st, np.asarray(tau, float)))
        return np.concatenate([F, M])

    def momentum(self, x: np.ndarray) -> np.ndarray:
        """(P [N s], H [N m s]) of the stack in I at x (6,): constant along a flight."""
        return np.concatenate(rt.momentum(self.mech, self.base, self.payload, self.absolute(x)))
