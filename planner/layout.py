"""The layout of the collocation NLP: where every variable and constraint sits, in stage order.

One :class:`Layout` per problem shape holds the index arithmetic that the transcription, the
guesses, the solution reading and the infeasibility diagnosis share: offsets, pack/unpack,
the variables of each element, the constraint rows of each kind and which rows are equalities.

Order, stage by stage (as rockit orders an OCP for a stagewise solver such as fatrop):

* first the phase horizons T (P,), the only variables shared between stages;
* then per interval i (stage i) its points' states x = (q, w), then their algebraic twist rates
  a, then its control (the torque at its knot); the last stage holds the final point and the
  final knot's torque;
* constraints: the start point's (dynamics residual and limits at t = 0), then per interval its
  collocation defects, its dynamics residuals and its limits, then the total-duration row.

The phase horizons are kept as global variables rather than per-stage copies with equality
links: with the default fixed horizons, copies would add one variable and one link row per
interval that Ipopt then has to carry (changing its iterates) for no benefit to the solver in
use. A strictly stagewise solver (fatrop) needs them per stage; that change is local to
:meth:`Layout.horizon_index` and the element index of this module.

The point layout: Hermite-Simpson knot, midpoint, knot, ... (d = 2 points per interval after its
start); Legendre-Gauss-Radau start, then the d Radau points of each interval. Torques are decision
values at the knots, linear on each interval.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

__all__ = ["Layout", "Scales"]

NX, NA, NU = 12, 6, 6  # state (q, w), twist rate a, torque tau per point / knot


@dataclasses.dataclass(frozen=True)
class Scales:
    """Nominal magnitudes of the decision variables: x (12,), a (6,), tau (6,) and horizon [SI]."""

    x: np.ndarray
    a: np.ndarray
    u: np.ndarray
    horizon: float

    @classmethod
    def from_settings(cls, scaling) -> "Scales":
        """From the settings' ``scaling`` section."""
        s = scaling
        return cls(np.array([s["position"]] * 3 + [s["angle"]] * 3 + [s["velocity"]] * 3 + [s["angular_velocity"]] * 3),
                   np.array([s["acceleration"]] * 3 + [s["angular_acceleration"]] * 3),
                   np.full(NU, s["torque"]), float(s["horizon"]))


class Layout:
    """Indices of the NLP of one shape.

    Parameters
    ----------
    intervals : intervals per phase.
    taus : (d + 1,) local times of an interval's points in [0, 1] (start included).
    n_def : collocation defect rows per interval.
    n_path : limit rows per path point.
    own_path : local indices (1..d) of an interval's points that carry the limits.
    scales : variable scales (pack/unpack are to and from scaled vectors).
    """

    def __init__(self, intervals: Sequence[int], taus: np.ndarray, n_def: int, n_path: int,
                 own_path: Sequence[int], scales: Scales):
        self.intervals = tuple(int(n) for n in intervals)
        self.n_phases = P = len(self.intervals)
        self.n_int = Ni = sum(self.intervals)
        self.taus = np.asarray(taus, float)
        self.points_per_interval = d = len(self.taus) - 1
        self.n_points = Np = Ni * d + 1
        self.phase_of_interval = np.repeat(np.arange(P), self.intervals)
        self.u_points = np.arange(0, Np, d)  # the knots: where the torque is a decision value
        self.scales = scales
        # -- variables, stage by stage --
        stage_size = np.array([(NX + NA) * d + NU] * Ni + [NX + NA + NU])
        self.stage_start = P + np.concatenate([[0], np.cumsum(stage_size)])  # (Ni + 2,)
        self.nv = int(self.stage_start[-1])
        k = np.arange(Np)
        stage, j = np.minimum(k // d, Ni), np.where(k // d < Ni, k % d, 0)
        n_here = np.where(stage < Ni, d, 1)  # points in the point's stage
        base = self.stage_start[stage]
        self.x_index = (base + NX * j)[:, None] + np.arange(NX)
        self.a_index = (base + NX * n_here + NA * j)[:, None] + np.arange(NA)
        ks = np.arange(Ni + 1)
        self.u_index = (self.stage_start[ks] + (NX + NA) * np.where(ks < Ni, d, 1))[:, None] + np.arange(NU)
        self.T_index = np.arange(P)
        # Element variables: T of its phase, x and a at its d + 1 points, its two knot torques.
        self.element_index = np.stack([
            np.concatenate([[self.T_index[self.phase_of_interval[i]]],
                            self.x_index[i * d:i * d + d + 1].ravel(), self.a_index[i * d:i * d + d + 1].ravel(),
                            self.u_index[[i, i + 1]].ravel()]) for i in range(Ni)], axis=1)
        self.start_index = np.concatenate([self.x_index[0], self.a_index[0], self.u_index[0]])
        # -- constraint rows, stage by stage --
        own_path = list(own_path)
        self.path_points = np.array([0] + [i * d + jj for i in range(Ni) for jj in own_path])
        self.n_c0 = NA + n_path
        self.n_c = n_def + NA * d + n_path * len(own_path)
        self.ng = self.n_c0 + Ni * self.n_c + 1
        self.total_row = self.ng - 1
        rows = [NA + np.arange(n_path)]
        dyn = [np.arange(NA)]
        for i in range(Ni):
            b = self.n_c0 + i * self.n_c
            dyn.append(b + np.arange(n_def + NA * d))
            for m in range(len(own_path)):
                rows.append(b + n_def + NA * d + n_path * m + np.arange(n_path))
        self.g_path_index = np.stack(rows)  # (len(path_points), n_path)
        self.g_dynamics_index = np.concatenate(dyn)
        self.equality = np.zeros(self.ng, dtype=bool)  # defects and residuals; limits are inequalities
        self.equality[self.g_dynamics_index] = True

    # -- packing ------------------------------------------------------------------------
    def pack(self, T, X, A, U) -> np.ndarray:
        """Scaled decision vector (nv,) from physical T (P,), X (Np, 12), A (Np, 6), knot torques U (Nu, 6)."""
        s = self.scales
        v = np.empty(self.nv)
        v[self.T_index] = np.asarray(T, float) / s.horizon
        v[self.x_index] = np.asarray(X, float) / s.x
        v[self.a_index] = np.asarray(A, float) / s.a
        v[self.u_index] = np.asarray(U, float) / s.u
        return v

    def unpack(self, v) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Physical (T (P,), X (Np, 12), A (Np, 6), torques at every point (Np, 6)) from the vector."""
        v = np.asarray(v, float).ravel()
        s = self.scales
        Uk = v[self.u_index] * s.u
        d = self.points_per_interval
        U = np.empty((self.n_points, NU))
        U[0::d] = Uk
        for j in range(1, d):
            U[j::d] = Uk[:-1] + self.taus[j] * (Uk[1:] - Uk[:-1])
        return v[self.T_index] * s.horizon, v[self.x_index] * s.x, v[self.a_index] * s.a, U

    def knot_controls(self, U_points: np.ndarray) -> np.ndarray:
        """The control decision values (Nu, 6) from torques at all points (Np, 6)."""
        return np.asarray(U_points)[self.u_points]

    def horizon_index(self, interval: int) -> int:
        """Variable index of the horizon an interval's element uses."""
        return int(self.T_index[self.phase_of_interval[interval]])

    # -- time and phases ----------------------------------------------------------------
    def phase_end_points(self) -> np.ndarray:
        """Point index of the end of each phase, (P,)."""
        return np.cumsum(self.intervals) * self.points_per_interval

    def times(self, T: np.ndarray, frac: np.ndarray) -> np.ndarray:
        """Sample times (Np,) [s] for phase horizons T (P,) and mesh fractions (Ni,)."""
        h = np.asarray(T)[self.phase_of_interval] * frac
        t0 = np.concatenate([[0.0], np.cumsum(h)])
        d = self.points_per_interval
        t = np.empty(self.n_points)
        for i in range(self.n_int):
            t[i * d:i * d + d + 1] = t0[i] + h[i] * self.taus
        return t

    def point_phase(self) -> np.ndarray:
        """Phase index of each point (a boundary point belongs to the phase it ends), (Np,)."""
        d = self.points_per_interval
        ph = np.empty(self.n_points, dtype=int)
        ph[0] = 0
        for i in range(self.n_int):
            ph[i * d + 1:i * d + d + 1] = self.phase_of_interval[i]
        return ph

    def path_values(self, g: np.ndarray) -> np.ndarray:
        """Rows of g at the path points, (len(path_points), n_path)."""
        return np.asarray(g).ravel()[self.g_path_index]
