"""Time-optimal retiming of a given path with TOPP-RA (toppra), through the model's dynamics.

The path is a list of poses (or of input angles alpha) traversed in order; TOPP-RA finds the
fastest traversal from rest to rest (or between given path speeds) under the input-link speed
limit, the torque limit (through :meth:`models.Model.inverse_dynamics`, the same dynamics the
collocation uses) and, optionally, the interface loads (axial and torsion exactly; lateral and
bending through the inscribed box |F_y|, |F_z| <= lateral_max / sqrt(2), which is
conservative). Used as a cheap plan and as the minimum-time reference of a fixed path.
"""
from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import toppra
import toppra.algorithm as algo
import toppra.constraint as constraint

from models import Model, Params, default

__all__ = ["Retimed", "retime"]

log = logging.getLogger(__name__)
logging.getLogger("toppra").setLevel(logging.WARNING)


@dataclasses.dataclass(frozen=True)
class Retimed:
    """A retimed path: duration [s] (None when no parametrization exists), samples t (N,),
    alpha, alpha_dot, alpha_ddot, tau (N, 6) and the poses q (N, 6) by forward kinematics."""

    duration: float | None
    t: np.ndarray | None
    alpha: np.ndarray | None
    alpha_dot: np.ndarray | None
    alpha_ddot: np.ndarray | None
    tau: np.ndarray | None
    pose: np.ndarray | None
    reason: str | None = None


class _FKWarmStart:
    """toppra's ``inv_dyn(alpha, alpha_dot, alpha_ddot)`` along a path, FK warm-started from the
    pose of the previous call (``q``; None: from home). TOPP-RA evaluates the grid in order, so
    each FK starts next to its answer."""

    def __init__(self, model: Model):
        self.model, self.q = model, None

    def inverse_dynamics(self, alpha, alpha_dot, alpha_ddot) -> np.ndarray:
        self.q = self.model.fk(alpha, self.q)
        return self.model.inverse_dynamics(alpha, alpha_dot, alpha_ddot, guess=self.q)


def retime(path: np.ndarray, *, params: Params | None = None, payload: np.ndarray | None = None,
           kind: str = "pose", gridpoints: int = 200, samples: int = 200, interface: bool = True,
           sd_start: float = 0.0, sd_end: float = 0.0) -> Retimed:
    """Time-optimal parametrization of ``path`` (M, 6) of poses (``kind="pose"``) or alpha.

    sd_start, sd_end : path speeds at the ends (0: rest to rest), in units of the path
    parameter (the alpha-space chord length, rad) per second.
    """
    p = params if params is not None else default()
    model = Model(p, payload)
    way = np.asarray(path, float)
    if way.ndim != 2 or way.shape[1] != 6 or len(way) < 2:
        raise ValueError(f"path must be (M >= 2, 6) waypoints, got shape {way.shape}")
    alpha = np.array([model.ik(q)["alpha"] for q in way]) if kind == "pose" else way
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(alpha, axis=0), axis=1))])
    if chord[-1] <= 0:
        raise ValueError("path has zero length")
    spline = toppra.SplineInterpolator(chord, alpha, bc_type="natural")
    vlim = np.tile([-p.alpha_dot_max, p.alpha_dot_max], (6, 1))
    warm = _FKWarmStart(model)
    cons = [constraint.JointVelocityConstraint(vlim),
            constraint.JointTorqueConstraint(warm.inverse_dynamics, np.tile([-p.tau_max, p.tau_max], (6, 1)),
                                             np.zeros(6), discretization_scheme=constraint.DiscretizationType.Interpolation)]
    if interface:
        lat = p.lateral_max / math.sqrt(2)
        bend = p.bending_max / math.sqrt(2)
        lim = np.array([p.axial_max, lat, lat, p.torsion_max, bend, bend])
        F = np.vstack([np.eye(6), -np.eye(6)])
        g = np.concatenate([lim, lim])

        def loads(a, ad, add, *_):
            q, w, wdot = model.pose_state(a, ad, add, warm.q)
            f, m = model.functions["interface_load"](q, w, wdot, model.payload)
            return np.concatenate([np.array(f).ravel(), np.array(m).ravel()])

        cons.append(constraint.SecondOrderConstraint(loads, lambda q, *_: F, lambda q, *_: g, dof=6,
                                                     discretization_scheme=constraint.DiscretizationType.Interpolation))
    grid = np.linspace(0.0, chord[-1], gridpoints + 1)
    inst = algo.TOPPRA(cons, spline, gridpoints=grid, parametrizer="ParametrizeConstAccel")
    traj = inst.compute_trajectory(sd_start, sd_end)
    if traj is None:
        return Retimed(None, None, None, None, None, None, None,
                       reason="TOPP-RA found no parametrization within the speed, torque and load limits")
    T = float(traj.duration)
    t = np.linspace(0.0, T, samples)
    a, ad, add = traj(t), traj(t, 1), traj(t, 2)
    poses, taus = [], []
    guess = None
    for k in range(samples):
        q = model.fk(a[k], guess)
        guess = q
        poses.append(q)
    warm = _FKWarmStart(model)
    taus = np.array([warm.inverse_dynamics(a[k], ad[k], add[k]) for k in range(samples)])
    return Retimed(T, t, a, ad, add, taus, np.array(poses))
