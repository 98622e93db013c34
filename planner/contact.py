"""Contact conditions at latching (models/MODEL.md, the IDSS envelope) as plan requests.

A closing speed s means the target pushes the ring towards the base: v_x = -s at latching.
Lateral misalignment is (y_c, z_c) and angular misalignment (psi, theta, phi) at the home
extension; rates are the components of the relative angular velocity in B.
"""
from __future__ import annotations

from typing import Any, Sequence

from models import Params, default

from .config import Settings, default_settings

__all__ = ["contact_request", "vehicle_payload", "default_request"]


def vehicle_payload(mass: float, settings: Settings | None = None) -> dict[str, Any]:
    """The service/API.md payload of a vehicle of ``mass`` kg (the settings' reference shape,
    scaled; default settings: planner/settings.toml)."""
    v = (settings if settings is not None else default_settings())["vehicle"]
    scale = mass / v["reference_mass"]
    return {"mass": float(mass), "inertia": [float(i * scale) for i in v["reference_inertia"]],
            "com": [float(c) for c in v["com"]]}


def contact_request(closing_speed: float, lateral_offset: Sequence[float] = (0.0, 0.0),
                    lateral_speed: Sequence[float] = (0.0, 0.0), misalignment: Sequence[float] = (0.0, 0.0, 0.0),
                    rates: Sequence[float] = (0.0, 0.0, 0.0), payload_mass: float | None = None,
                    payload: dict[str, Any] | None = None, kind: str = "capture",
                    params: Params | None = None, **extra: Any) -> dict[str, Any]:
    """A plan request from contact conditions.

    closing_speed [m/s] (positive closes); lateral_offset (y, z) [m]; lateral_speed (vy, vz)
    [m/s]; misalignment (roll psi, pitch theta, yaw phi) [rad]; rates (omega_x, omega_y,
    omega_z) in B [rad/s]; payload_mass [kg] (a vehicle of the reference shape) or an explicit
    service/API.md ``payload``; ``extra`` fields (id, duration, grid, ...) are copied into the request.
    """
    p = params if params is not None else default()
    pose = [p.h_0, float(lateral_offset[0]), float(lateral_offset[1]), *map(float, misalignment)]
    vel = [-float(closing_speed), float(lateral_speed[0]), float(lateral_speed[1]), *map(float, rates)]
    req: dict[str, Any] = {"kind": kind, "start": {"pose": pose, "velocity": vel}}
    if payload is not None:
        req["payload"] = payload
    elif payload_mass:
        req["payload"] = vehicle_payload(payload_mass)
    req.update(extra)
    return req


def default_request(settings: Settings | None = None) -> dict[str, Any]:
    """The embedded default: an IDSS-corner capture of a 12 t vehicle, then align and retract
    (the settings' ``default_case``; default settings: planner/settings.toml)."""
    c = (settings if settings is not None else default_settings())["default_case"]
    return contact_request(c["closing_speed"], c["lateral_offset"], c["lateral_speed"], c["misalignment"],
                           c["rates"], payload=vehicle_payload(c["payload_mass"], settings), kind="sequence",
                           id="default")
