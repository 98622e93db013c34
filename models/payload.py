"""The payload: the captured body moving with the ring, as the request gives it and as the
10-vector the dynamics take. Plain numpy (no CasADi), so that request validation stays light.

The 10-vector is ``(m_p [kg], c_p (3,) [m, in R], I_p (xx, yy, zz, xy, xz, yz) [kg m^2] about the
payload's own centre of mass, R axes)``; zeros mean no payload.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from .params import ParameterError, check_inertia, describe

__all__ = ["PAYLOAD_SIZE", "payload_vector", "payload_from_request"]

PAYLOAD_SIZE = 10


def payload_vector(mass: float = 0.0, inertia=None, com=None) -> np.ndarray:
    """Pack a payload into the 10-vector (kg, m, kg m^2). ``inertia``: 3 principal moments or 3x3."""
    I = np.zeros((3, 3)) if inertia is None else np.asarray(inertia, dtype=float)
    if I.shape == (3,):
        I = np.diag(I)
    c = np.zeros(3) if com is None else np.asarray(com, dtype=float)
    return np.array([mass, *c, I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]], dtype=float)


def _finite_number(value: Any) -> float | None:
    """``value`` as a finite float, or None when it is not a number or not float-representable."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return None
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the float range
        return None
    return v if math.isfinite(v) else None


def payload_from_request(payload: Mapping[str, Any] | None, field: str = "payload") -> np.ndarray:
    """The service/API.md payload object ``{"mass", "inertia", "com"}`` as the 10-vector, validated.

    Raises
    ------
    ParameterError
        ``name`` the dotted path below ``field`` (e.g. ``payload.inertia``) and the reason.
    """
    if payload is None:
        return np.zeros(PAYLOAD_SIZE)
    if not isinstance(payload, Mapping):
        raise ParameterError(field, "must be an object with mass, inertia, com")
    unknown = sorted(set(payload) - {"mass", "inertia", "com"}, key=str)
    if unknown:
        raise ParameterError(f"{field}.{unknown[0]}", "unknown field (known: mass, inertia, com)")
    mass = payload.get("mass", 0.0)
    m = _finite_number(mass)
    if m is None or m < 0:
        raise ParameterError(f"{field}.mass", f"must be a finite number >= 0 kg, got {describe(mass)}")
    com_a = _finite_array(f"{field}.com", payload.get("com", [0.0, 0.0, 0.0]), (3,))
    inertia = payload.get("inertia", [0.0, 0.0, 0.0])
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
    with np.errstate(over="ignore"):
        offset = m * float(np.dot(com_a, com_a))  # the parallel-axis term about the ring centre
    if not np.isfinite(offset):
        raise ParameterError(f"{field}.com", f"mass x distance^2 of the centre of mass ({describe(m)} kg at "
                                             f"{describe(com_a.tolist())} m) overflows: the payload's inertia about "
                                             f"the ring is no finite number")
    if m > 0 and np.any(I != 0):
        check_inertia(f"{field}.inertia", I)  # all zeros: a point mass, which is physical
    elif np.any(I != 0):
        raise ParameterError(f"{field}.inertia", "a payload of zero mass has zero inertia")
    return payload_vector(m, I, com_a)


def _finite_array(field: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of ``shape`` with finite entries, else ParameterError."""
    try:
        a = np.asarray(value, dtype=float)
    except OverflowError:
        raise ParameterError(field, "must be finite numbers (an integer beyond the float range)") from None
    except (TypeError, ValueError):
        raise ParameterError(field, f"must be numbers of shape {shape}, got {describe(value)}") from None
    if a.shape != shape:
        raise ParameterError(field, f"must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(field, "must be finite numbers")
    return a
