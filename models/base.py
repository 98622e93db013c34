"""The floating base: the active vehicle that carries the mechanism, as a free rigid body.

Plain numpy (no CasADi), like :mod:`models.payload`, so that request validation stays light.
A request's ``base`` object (``{"mass", "inertia", "com", "velocity"}``, and optionally what its
attitude control absorbs, ``"rate_max"`` and ``"angle_max"``; models/MODEL.md "A floating base")
becomes a frozen, validated :class:`Base`; the dynamics take its mass properties as the
10-vector :meth:`Base.vector`,
``(m_B [kg], c_B (3,) [m, in B], I_B (xx, yy, zz, xy, xz, yz) [kg m^2] about c_B, B axes)``,
packed as the payload's. No base (``None``) means an inertial B: the fixed-base model.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

from .params import ParameterError, Params, check_inertia, describe
from .payload import _finite_array, _finite_number  # the payload's checks of numbers, shared

__all__ = ["BASE_SIZE", "Base", "base_from_request"]

BASE_SIZE = 10
"""Length of the base's mass-property vector (:meth:`Base.vector`)."""

_FIELDS = ("mass", "inertia", "com", "velocity", "rate_max", "angle_max")
_REQUIRED = ("mass", "inertia", "com")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Base:
    """The active vehicle as a free rigid body, SI units.

    Constructed with ``inertia`` as 3 principal moments or a symmetric 3x3 (stored 3x3) and
    ``velocity`` optional (zeros); every field is checked, a bad one refused with
    :class:`~models.params.ParameterError` named ``base.<field>``.
    """

    mass: float
    """m_B [kg], > 0."""
    inertia: tuple[tuple[float, float, float], ...]
    """I_B about the base's own centre of mass, B axes [kg m^2], 3x3 symmetric positive definite."""
    com: tuple[float, float, float]
    """c_B, the base's centre of mass in B [m], shape (3,)."""
    velocity: tuple[float, ...] = (0.0,) * 6
    """nu(0) = (V_B, Omega) at t = 0: velocity of B's origin [m/s] and angular velocity of B
    [rad/s], both in B axes (= I axes at t = 0), shape (6,)."""
    rate_max: float | None = None
    """The largest angular rate |Omega| of B its attitude control absorbs [rad/s], > 0; None: not
    limited."""
    angle_max: float | None = None
    """The largest attitude change of B over a plan (the angle of the rotation R_IB from its
    attitude at t = 0) its attitude control absorbs [rad], in (0, pi); None: not limited."""

    def __post_init__(self) -> None:
        m, I, c, nu = _checked("base", self.mass, self.inertia, self.com, self.velocity)
        object.__setattr__(self, "mass", m)
        object.__setattr__(self, "inertia", tuple(tuple(float(x) for x in row) for row in I))
        object.__setattr__(self, "com", tuple(float(x) for x in c))
        object.__setattr__(self, "velocity", tuple(float(x) for x in nu))
        rate, angle = _checked_limits("base", self.rate_max, self.angle_max)
        object.__setattr__(self, "rate_max", rate)
        object.__setattr__(self, "angle_max", angle)

    @property
    def inertia_matrix(self) -> np.ndarray:
        """I_B, shape (3, 3) [kg m^2]."""
        return np.array(self.inertia, dtype=float)

    @property
    def twist(self) -> np.ndarray:
        """nu(0), shape (6,) [m/s, rad/s]."""
        return np.array(self.velocity, dtype=float)

    def vector(self) -> np.ndarray:
        """The mass properties as the 10-vector the dynamics take (module docstring)."""
        I = self.inertia_matrix
        return np.array([self.mass, *self.com, I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]], dtype=float)


def base_from_request(base: Mapping[str, Any] | None, field: str = "base",
                      params: Params | None = None) -> Base | None:
    """The request's ``base`` object as a validated :class:`Base`, or None when absent.

    ``params``, when given, is the model the base flies with: a floating base is a free body in
    orbit, so a non-zero gravity ``g`` (a ground stand, where the base is held) is refused.

    Raises
    ------
    ParameterError
        ``name`` the dotted path below ``field`` (e.g. ``base.inertia``) and the reason.
    """
    if base is None:
        return None
    if not isinstance(base, Mapping):
        raise ParameterError(field, f"must be an object with {', '.join(_FIELDS)}, got {describe(base)}")
    unknown = sorted(set(base) - set(_FIELDS), key=str)
    if unknown:
        raise ParameterError(f"{field}.{unknown[0]}", f"unknown field (known: {', '.join(_FIELDS)})")
    for name in _REQUIRED:
        if name not in base:
            raise ParameterError(f"{field}.{name}",
                                 "missing (a free base needs its mass, inertia and centre of mass)")
    m, I, c, nu = _checked(field, base["mass"], base["inertia"], base["com"], base.get("velocity", [0.0] * 6))
    rate, angle = _checked_limits(field, base.get("rate_max"), base.get("angle_max"))
    if params is not None and any(x != 0.0 for x in params.g):
        raise ParameterError(field, f"a floating base is a free body in orbit: the model's g must be zero, got "
                                    f"{list(params.g)} m/s^2 (g describes a ground stand, whose base is held)",
                             (field, "g"))
    return Base(mass=m, inertia=I, com=c, velocity=nu, rate_max=rate, angle_max=angle)


def _checked(field: str, mass: Any, inertia: Any, com: Any, velocity: Any
             ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """(m_B, I_B (3, 3), c_B (3,), nu (6,)) checked, errors named ``<field>.<name>``."""
    m = _finite_number(mass)
    if m is None or not m > 0:
        raise ParameterError(f"{field}.mass", f"must be a finite number > 0 kg, got {describe(mass)}")
    try:
        shape = np.shape(np.asarray(inertia, dtype=object))
    except ValueError:  # ragged nesting
        shape = ()
    if shape == (3,):
        I = np.diag(_finite_array(f"{field}.inertia", inertia, (3,)))
    elif shape == (3, 3):
        I = _finite_array(f"{field}.inertia", inertia, (3, 3))
    else:
        raise ParameterError(f"{field}.inertia", f"must be 3 principal moments or a 3x3 matrix, got shape {shape}")
    check_inertia(f"{field}.inertia", I)  # symmetric, positive, triangle inequality
    c = _finite_array(f"{field}.com", com, (3,))
    with np.errstate(over="ignore"):
        offset = m * float(np.dot(c, c))  # the parallel-axis term about B's origin
    if not math.isfinite(offset):
        raise ParameterError(f"{field}.com", f"mass x distance^2 of the centre of mass ({describe(m)} kg at "
                                             f"{describe(c.tolist())} m) overflows: no finite inertia about B")
    nu = _finite_array(f"{field}.velocity", velocity, (6,))
    return m, I, c, nu


def _checked_limits(field: str, rate_max: Any, angle_max: Any) -> tuple[float | None, float | None]:
    """(rate_max [rad/s], angle_max [rad]) checked (None: not limited), errors named ``<field>.<name>``."""
    out = []
    for name, value, upper in (("rate_max", rate_max, math.inf), ("angle_max", angle_max, math.pi)):
        if value is None:
            out.append(None)
            continue
        x = _finite_number(value)
        if x is None or not 0 < x < upper:
            bound = "a finite number > 0 rad/s" if upper == math.inf else "a number in (0, pi) rad"
            raise ParameterError(f"{field}.{name}", f"must be {bound}, got {describe(value)}")
        out.append(x)
    return out[0], out[1]
