"""The layout of the collocation NLP: where every variable and constraint sits, in stage order.

One :class:`Layout` per problem shape holds the index arithmetic that the transcription, the
guesses, the solution reading and the infeasibility diagnosis share: offsets, pack/unpack,
the variables of each element, the constraint rows of each kind and which rows are equalities.

Order, stage by stage (as rockit orders an OCP for a stagewise solver such as fatrop):

* variables: per interval i (stage i) the horizon T_i of its phase, its points' states
  x = (q, w), their algebraic twist rates a, and its control (the torque at its knot); the last
  stage holds the final point and the final knot's torque;
* constraints: per stage the rows at its knot (dynamics residual and limits; the start point's
  for stage 0), then those of its interval's inner points, its collocation defects and the link
  T_{i+1} = T_i when the next interval is of the same phase; last the total-duration row (the
  sum of the phase horizons, bounded only when a request gives a total).

The horizons are per-stage variables with equality links (the way rockit hands a free time to
fatrop), not globals: no stage then refers to a variable of a stage other than its neighbour,
but the total-duration row. A phase's bounds sit on its first interval's copy (the links carry
them to the others, and with a fixed horizon no link row is left without a free variable, which
would make the constraint Jacobian rank deficient); :attr:`Layout.T_index` names those copies.

The point layout: Hermite-Simpson knot, midpoint, knot, ... (d = 2 points per interval after its
start); Legendre-Gauss-Radau start, then the d Radau points of each interval. Torques are decision
values at the knots, linear on each interval.

A floating base (``released`` given) adds B's attitude in I to the state (``nx`` = 15 per point)
and, per stage after its horizon copy, a copy H_i (3) of the stack's angular momentum in I (about
its centre of mass; the momentum elimination of models/MODEL.md needs it at every point). Where
the momentum is known (from the start) its copies are fixed by their bounds (the solver drops
them). In a phase that starts at a release (``released``: the payload leaves with its own
momentum, so what stays keeps another, which depends on the motion at the release) the copies are
decision values linked as the horizons are, H_{i+1} - H_i = 0 inside the phase, and at the
release knot by the equality H_{i+1} = (momentum of what stays at the end state of interval i),
a row with the knot's state and both copies (:attr:`Layout.release_index`), placed with the
links of its stage.

Locked drives (a problem shape with ``n_lock`` > 0 locked legs): each element carries
``n_lock`` more rows at each of its points 1..d (the locked legs' input rates, held at zero), and
the brake reactions are ``n_lock`` decision values at every point, placed after the stages
(:attr:`Layout.r_index`; in the elements as their x and a are).
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

__all__ = ["Layout", "Scales"]

NX, NA, NU = 12, 6, 6  # state (q, w), twist rate a, torque tau per point / knot
NB = 3  # a floating base: its attitude (3 more states per point), the stack's angular momentum (3 per stage)


@dataclasses.dataclass(frozen=True)
class Scales:
    """Nominal magnitudes of the decision variables: x (12,) (15 with a floating base: its
    attitude), a (6,), tau (6,), horizon and (floating base) h (3,), the angular momentum [SI]."""

    x: np.ndarray
    a: np.ndarray
    u: np.ndarray
    horizon: float
    h: np.ndarray | None = None

    @classmethod
    def from_settings(cls, scaling, floating: bool = False) -> "Scales":
        """From the settings' ``scaling`` section; ``floating``: with a floating base's states."""
        s = scaling
        x = [s["position"]] * 3 + [s["angle"]] * 3 + [s["velocity"]] * 3 + [s["angular_velocity"]] * 3
        return cls(np.array(x + [s["base_angle"]] * NB if floating else x),
                   np.array([s["acceleration"]] * 3 + [s["angular_acceleration"]] * 3),
                   np.full(NU, s["torque"]), float(s["horizon"]),
                   np.full(NB, s["angular_momentum"]) if floating else None)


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
    n_interval : rows of the interval limits (on an interval's knot torques) per interval.
    released : a floating base (None: B inertial): the phases that start at a release, whose
        momentum copies are decision values (module docstring); the state then has NX + NB entries.
    n_lock : locked legs: rows per point 1..d of an element holding their input rates at zero,
        and their brake reactions, decision values at every point after the stages.
    """

    def __init__(self, intervals: Sequence[int], taus: np.ndarray, n_def: int, n_path: int,
                 own_path: Sequence[int], scales: Scales, n_interval: int = 0,
                 released: Sequence[int] | None = None, n_lock: int = 0):
        self.intervals = tuple(int(n) for n in intervals)
        self.n_phases = P = len(self.intervals)
        self.n_int = Ni = sum(self.intervals)
        self.taus = np.asarray(taus, float)
        self.points_per_interval = d = len(self.taus) - 1
        self.n_points = Np = Ni * d + 1
        self.phase_of_interval = np.repeat(np.arange(P), self.intervals)
        self.u_points = np.arange(0, Np, d)  # the knots: where the torque is a decision value
        self.scales = scales
        self.floating = released is not None
        self.released = tuple(int(k) for k in released) if self.floating else ()
        self.nx = nx = NX + NB if self.floating else NX
        self.nh = nh = NB if self.floating else 0
        # -- variables, stage by stage: [T_i, (H_i,) x at its points, a at its points, its knot torque] --
        stage_size = np.array([1 + nh + (nx + NA) * d + NU] * Ni + [nx + NA + NU])
        self.stage_start = np.concatenate([[0], np.cumsum(stage_size)])  # (Ni + 2,)
        self.nv = int(self.stage_start[-1])
        # The reactions of the locked legs at every point, after the stages: (Np, n_lock).
        self.n_lock = int(n_lock)
        self.r_index = self.nv + np.arange(Np * self.n_lock).reshape(Np, self.n_lock)
        self.nv += Np * self.n_lock
        k = np.arange(Np)
        stage, j = np.minimum(k // d, Ni), np.where(k // d < Ni, k % d, 0)
        lead = np.where(stage < Ni, 1 + nh, 0)  # the stage's horizon (and momentum) copy comes first
        n_here = np.where(stage < Ni, d, 1)  # points in the point's stage
        base = self.stage_start[stage] + lead
        self.x_index = (base + nx * j)[:, None] + np.arange(nx)
        self.a_index = (base + nx * n_here + NA * j)[:, None] + np.arange(NA)
        ks = np.arange(Ni + 1)
        self.u_index = (self.stage_start[ks] + np.where(ks < Ni, 1 + nh + (nx + NA) * d, nx + NA))[:, None] + np.arange(NU)
        self.interval_T_index = self.stage_start[:Ni].copy()  # (Ni,): each element's horizon copy
        self.h_index = (self.stage_start[:Ni] + 1)[:, None] + np.arange(nh)  # (Ni, nh): its momentum copy
        first = np.concatenate([[0], np.cumsum(self.intervals)[:-1]])
        self.T_index = self.interval_T_index[first]  # (P,): the copy carrying each phase's bounds
        # Element variables: its horizon copy, (its momentum copy,) x and a at its d + 1 points,
        # its two knot torques(, the locked legs' reactions at its d + 1 points).
        self.element_index = np.stack([
            np.concatenate([[self.interval_T_index[i]], self.h_index[i],
                            self.x_index[i * d:i * d + d + 1].ravel(), self.a_index[i * d:i * d + d + 1].ravel(),
                            self.u_index[[i, i + 1]].ravel(),
                            self.r_index[i * d:i * d + d + 1].ravel()]) for i in range(Ni)], axis=1)
        self.start_index = np.concatenate([self.x_index[0], self.a_index[0], self.u_index[0], self.h_index[0],
                                           self.r_index[0]])
        # -- constraint rows, stage by stage --
        # The NLP is assembled in "raw" order: the start point's rows, each element's block
        # (defects, residuals at its points 1..d, limits at its own path points, interval limits), the links
        # T_{i+1} - T_i = 0 (interval i + 1 of the same phase), the total duration. raw_rows
        # maps each raw row to its stagewise row: per stage s, the rows at its knot (the start
        # point's, or element s - 1's at its end point), then element s's other rows (at its
        # inner points, then its defects), then its link; the total last.
        ph = self.phase_of_interval
        self.link_intervals = np.array([i for i in range(Ni - 1) if ph[i + 1] == ph[i]], dtype=int)
        # A floating base: the momentum links inside the phases after a release, and the releases.
        self.momentum_link_intervals = np.array([i for i in self.link_intervals if ph[i] in self.released], dtype=int)
        self.release_intervals = np.array([i for i in range(Ni - 1) if ph[i + 1] != ph[i] and ph[i + 1] in self.released],
                                          dtype=int)
        own_path = list(own_path)
        self.path_points = np.array([0] + [i * d + jj for i in range(Ni) for jj in own_path])
        self.n_c0 = NA + n_path
        self.n_c = n_def + NA * d + n_path * len(own_path) + n_interval + self.n_lock * d
        n_link = len(self.link_intervals)
        n_hl, n_rel = len(self.momentum_link_intervals), len(self.release_intervals)
        self.ng = self.n_c0 + Ni * self.n_c + n_link + nh * (n_hl + n_rel) + 1
        # Element-local rows: which belong to its end point (the next stage's knot).
        local_point = np.concatenate([np.full(n_def, -1), np.repeat(np.arange(1, d + 1), NA),
                                      np.repeat(own_path, n_path), np.full(n_interval, -1),
                                      np.repeat(np.arange(1, d + 1), self.n_lock)])
        at_end = local_point == d
        inner = np.concatenate([np.flatnonzero(~at_end & (local_point >= 0)), np.flatnonzero(local_point < 0)])
        end = np.flatnonzero(at_end)
        raw_link = self.n_c0 + Ni * self.n_c + np.arange(n_link)
        link_of = dict(zip(self.link_intervals.tolist(), raw_link.tolist()))
        # A floating base's momentum links and releases, nh rows each, after the horizon links.
        raw_hlink = (self.n_c0 + Ni * self.n_c + n_link + nh * np.arange(n_hl))[:, None] + np.arange(nh)
        raw_release = (self.n_c0 + Ni * self.n_c + n_link + nh * (n_hl + np.arange(n_rel)))[:, None] + np.arange(nh)
        hlink_of = {**dict(zip(self.momentum_link_intervals.tolist(), raw_hlink.tolist())),
                    **dict(zip(self.release_intervals.tolist(), raw_release.tolist()))}
        order = list(range(self.n_c0))  # stage 0's knot: the start point
        for i in range(Ni):
            b = self.n_c0 + i * self.n_c
            order.extend((b + inner).tolist())
            if i in link_of:
                order.append(link_of[i])
            order.extend(hlink_of.get(i, []))
            order.extend((b + end).tolist())  # the next stage's knot
        order.append(self.ng - 1)
        self.raw_rows = np.empty(self.ng, dtype=int)
        self.raw_rows[np.array(order)] = np.arange(self.ng)
        self.total_row = self.ng - 1
        self.raw_link = raw_link
        self.link_row = self.raw_rows[raw_link]
        path_raw = [NA + np.arange(n_path)]
        dyn_raw = [np.arange(NA)]
        for i in range(Ni):
            b = self.n_c0 + i * self.n_c
            dyn_raw.append(b + np.arange(n_def + NA * d))
            for m in range(len(own_path)):
                path_raw.append(b + n_def + NA * d + n_path * m + np.arange(n_path))
        self.g_path_index = self.raw_rows[np.stack(path_raw)]  # (len(path_points), n_path)
        n_after = self.n_lock * d  # the lock rows follow the interval limits
        self.g_interval_index = self.raw_rows[(self.n_c0 + np.arange(Ni) * self.n_c + self.n_c - n_after - n_interval)
                                              [:, None] + np.arange(n_interval)]  # (Ni, n_interval)
        # (Ni d, n_lock): the lock rows at points 1..d of each element, in point order.
        self.g_lock_index = self.raw_rows[(self.n_c0 + np.arange(Ni) * self.n_c + self.n_c - n_after)[:, None]
                                          + np.arange(n_after)].reshape(Ni * d, self.n_lock)
        self.g_dynamics_index = self.raw_rows[np.concatenate(dyn_raw)]
        self.raw_hlink, self.raw_release = raw_hlink, raw_release
        self.hlink_row = self.raw_rows[raw_hlink] if n_hl else np.zeros((0, nh), dtype=int)
        self.release_row = self.raw_rows[raw_release] if n_rel else np.zeros((0, nh), dtype=int)
        # The release rows' variables: the state at the release knot, the momentum copies either side.
        self.release_index = np.array([np.concatenate([self.x_index[(i + 1) * d], self.h_index[i], self.h_index[i + 1]])
                                       for i in self.release_intervals], dtype=int).reshape(n_rel, nx + 2 * nh)
        self.equality = np.zeros(self.ng, dtype=bool)  # defects, residuals, links; limits are inequalities
        self.equality[self.g_dynamics_index] = True
        self.equality[self.link_row] = True
        self.equality[self.hlink_row.ravel()] = True
        self.equality[self.release_row.ravel()] = True
        self.equality[self.g_lock_index] = True

    # -- packing ------------------------------------------------------------------------
    def pack(self, T, X, A, U, H=None, R=None) -> np.ndarray:
        """Scaled decision vector (nv,) from physical T (P,), X (Np, nx), A (Np, 6), knot torques U
        (Nu, 6), with a floating base the momentum copies H (Ni, 3) [N m s], and the locked legs'
        reactions R (Np, n_lock) [N m] (None: zero)."""
        s = self.scales
        v = np.empty(self.nv)
        v[self.interval_T_index] = np.asarray(T, float)[self.phase_of_interval] / s.horizon
        v[self.x_index] = np.asarray(X, float) / s.x
        v[self.a_index] = np.asarray(A, float) / s.a
        v[self.u_index] = np.asarray(U, float) / s.u
        if self.nh:
            v[self.h_index] = np.asarray(H, float) / s.h
        v[self.r_index] = 0.0 if R is None else np.asarray(R, float) / s.u[0]
        return v

    def momentum(self, v) -> np.ndarray:
        """A floating base's momentum copies (Ni, 3) [N m s] from the decision vector."""
        return np.asarray(v, float).ravel()[self.h_index] * self.scales.h

    def reactions(self, v) -> np.ndarray:
        """The locked legs' reactions (Np, n_lock) [N m] of the decision vector."""
        return np.asarray(v, float).ravel()[self.r_index] * self.scales.u[0]

    def unpack(self, v) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Physical (T (P,), X (Np, nx), A (Np, 6), torques at every point (Np, 6)) from the vector."""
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
