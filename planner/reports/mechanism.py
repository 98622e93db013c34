"""The model at a glance: its parameters, and its kinematics and dynamics at a state, as plain data.

What ``cli.py model info / ik / fk / dynamics`` print, for a Python user too. Each report at a
state carries ``within_limits``, the flags of the limit registry (:func:`planner.limits.within_limits`:
stroke, cone and singularity keep-out at the pose; input speed, torque and the interface loads
where rates are given), and comes with one line per violation (value and bound with units).

Units: SI and radians; poses q = (x_c, y_c, z_c [m], psi, theta, phi [rad]); twists
(v [m/s], omega [rad/s]) and their rates in B; per-leg arrays of shape (6,).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from models import DEFAULT_FILE, Params, payload_from_request
from models.params import parameter_table

from ..limits import within_limits

__all__ = ["info_report", "ik_report", "fk_report", "dynamics_report", "POSE_LIMITS", "MOTION_LIMITS"]

POSE_LIMITS = frozenset({"stroke", "cone", "singularity"})
"""The limits a pose alone is checked against."""
MOTION_LIMITS = POSE_LIMITS | {"speed", "torque", "interface"}
"""... and a state with its rates (input speed, torque, interface loads)."""

_INTERFACE = ("axial", "lateral", "bending", "torsion")  # the columns of an interface_load row


def info_report(params: Params, *, model_file: str | os.PathLike | None = None,
                overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The parameters: ``file`` (the parameter file, resolved), ``overrides``, ``digest``
    (:meth:`Params.digest`, a reply's ``model_digest``), ``parameters`` by name, their ``units`` and
    one-line ``descriptions`` (the file's, else models/default.toml's), and ``derived``: lambda
    [m/rad], the home and retracted poses, the home leg lengths L0 [m] (6,)."""
    table = parameter_table(model_file)
    names = params.to_dict()
    return {
        "file": str(Path(model_file).resolve() if model_file else DEFAULT_FILE),
        "overrides": dict(overrides or {}),
        "digest": params.digest(),
        "parameters": names,
        "units": {k: table[k]["unit"] for k in names},
        "descriptions": {k: table[k]["description"] for k in names},
        "derived": {"lambda": params.lam, "q_home": params.q_home, "q_retracted": params.q_retracted,
                    "L0": params.home_leg_lengths()},
    }


def _at_pose(model: Any, q: np.ndarray) -> dict[str, np.ndarray]:
    """The registry's sampled quantities of a pose (one sample): L, cone_base, cone_ring (1, 6), det (1,)."""
    ik = model.ik(q)
    return {"L": ik["leg_length"][None, :], "cone_base": ik["base_angle"][None, :],
            "cone_ring": ik["ring_angle"][None, :], "det": np.array([model.conditioning(q)["det_ratio"]])}


def ik_report(params: Params, pose: Sequence[float]) -> tuple[dict[str, Any], list[str]]:
    """Inverse kinematics at ``pose`` (6,): alpha [rad], leg lengths [m], leg unit directions
    (6, 3) in B, Hooke joint angles from the x axes at base and ring [rad], ``within_limits``
    and the conditioning of the leg matrix; and the violations, one line each."""
    from models import Model  # CasADi, which info_report does not need

    m = Model(params)
    q = np.asarray(pose, float)
    ik = m.ik(q)
    flags, bad = within_limits(_at_pose(m, q), params, POSE_LIMITS)
    return {"pose": q, "alpha": ik["alpha"], "leg_length": ik["leg_length"], "leg_direction": ik["leg_direction"],
            "base_angle": ik["base_angle"], "ring_angle": ik["ring_angle"], "within_limits": flags,
            "conditioning": m.conditioning(q)}, bad


def fk_report(params: Params, alpha: Sequence[float], guess: Sequence[float] | None = None
              ) -> tuple[dict[str, Any], list[str]]:
    """Forward kinematics of ``alpha`` (6,) [rad] by Newton from the home pose or ``guess``: the
    pose continuous with it, its leg lengths [m] and ``within_limits``; and the violations.

    Raises
    ------
    models.KinematicsError
        Newton does not converge (angles out of reach).
    """
    from models import Model

    m = Model(params)
    q = m.fk(alpha, guess)
    flags, bad = within_limits(_at_pose(m, q), params, POSE_LIMITS)
    return {"alpha": list(alpha), "pose": q, "leg_length": m.ik(q)["leg_length"], "within_limits": flags}, bad


def dynamics_report(params: Params, pose: Sequence[float], velocity: Sequence[float] = (0.0,) * 6,
                    acceleration: Sequence[float] = (0.0,) * 6, wrench: Sequence[float] = (0.0,) * 6,
                    payload: Mapping[str, Any] | None = None, payload_field: str = "payload"
                    ) -> tuple[dict[str, Any], list[str]]:
    """Inverse dynamics (the exact Lagrange-Euler form) at a pose-space state: the input-side
    state alpha [rad], alpha_dot [rad/s], alpha_ddot [rad/s^2], the torques tau [N m] the drives
    supply, the inertia matrix M (6, 6) [kg m^2], the interface load on the payload {axial,
    lateral [N], bending, torsion [N m]} and ``within_limits``; and the violations.

    ``wrench`` (F [N], M [N m] about the ring centre) in B is what the target applies to the
    ring; ``payload`` the request's payload object (None: none), its errors named below
    ``payload_field``.

    Raises
    ------
    models.ParameterError
        A bad payload (``name`` its dotted path).
    """
    from models import Model

    m = Model(params, payload_from_request(payload, payload_field))
    q, w, wd, W = (np.asarray(v, float) for v in (pose, velocity, acceleration, wrench))
    alpha, alpha_dot, alpha_ddot = m.alpha_state(q, w, wd)
    tau = m.inverse_dynamics_pose(q, w, wd, W)
    loads = m.interface_loads(q, w, wd)
    samples = {**_at_pose(m, q), "alpha_dot": np.asarray(alpha_dot)[None, :], "tau": np.asarray(tau)[None, :],
               "interface": np.array([[loads[k] for k in _INTERFACE]])}
    flags, bad = within_limits(samples, params, MOTION_LIMITS)
    return {"pose": q, "velocity": w, "acceleration": wd, "wrench": W, "payload": payload, "alpha": alpha,
            "alpha_dot": alpha_dot, "alpha_ddot": alpha_ddot, "tau": tau, "M": m.mass_matrix(q),
            "interface_load": loads, "within_limits": flags}, bad
