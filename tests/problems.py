"""Ready-made planning problems for the tests (as rockit's tests/problems.py): the IDSS contact
envelope of models/MODEL.md as plan requests, and cases outside it."""
from __future__ import annotations

import itertools
import math

from planner import contact_request

DEG = math.pi / 180.0

# The IDSS envelope (models/MODEL.md): closing 0.05-0.10 m/s, lateral speed <= 0.04 m/s, lateral
# misalignment <= 0.10 m, pitch/yaw <= 4 deg combined, roll <= 4 deg, rates <= 0.2 deg/s,
# vehicles of about 5 t to 25 t.
S_MIN, S_MAX = 0.05, 0.10
LAT, LAT_V = 0.10, 0.04
ROLL, TILT, RATE = 4 * DEG, 4 * DEG, 0.2 * DEG
M_LIGHT, M_HEAVY = 5000.0, 25000.0


def _unit(angle_deg: float) -> tuple[float, float]:
    return math.cos(angle_deg * DEG), math.sin(angle_deg * DEG)


def corner(closing: float, direction: float, lateral_sign: int, angular_sign: int, mass: float, name: str) -> dict:
    """A corner: lateral offset 0.10 m at ``direction`` deg, lateral speed 0.04 m/s along
    ``lateral_sign`` times the offset (+1 adds, -1 opposes), full roll and combined tilt with
    rates of ``angular_sign`` relative to the misalignment."""
    cy, cz = _unit(direction)
    off = (LAT * cy, LAT * cz)
    vel = (lateral_sign * LAT_V * cy, lateral_sign * LAT_V * cz)
    tilt = (TILT * cy, TILT * cz)  # pitch, yaw
    mis = (ROLL, tilt[0], tilt[1])
    rates = tuple(angular_sign * RATE * m / max(abs(m), 1e-12) * (abs(m) / max(ROLL, TILT)) for m in mis)
    return contact_request(closing, off, vel, mis, rates, payload_mass=mass, id=name)


def envelope_cases() -> list[dict]:
    """At least 30 in-envelope capture requests: interior points, every corner of (closing
    speed, lateral direction, lateral speed adding/opposing, angular rates adding/opposing,
    light/heavy vehicle), ids naming them."""
    cases = [
        contact_request(0.075, (0.0, 0.0), (0.0, 0.0), (0, 0, 0), (0, 0, 0), payload_mass=12000.0, id="interior-centre"),
        contact_request(0.075, (0.05, 0.0), (0.02, 0.0), (2 * DEG, 2 * DEG, 0), (0.1 * DEG, 0, 0.1 * DEG),
                        payload_mass=12000.0, id="interior-half"),
        contact_request(0.06, (0.0, -0.05), (0.0, 0.01), (0, -1 * DEG, 2 * DEG), (0, 0.05 * DEG, 0),
                        payload_mass=8000.0, id="interior-light"),
        contact_request(0.09, (-0.03, 0.04), (-0.01, -0.02), (-2 * DEG, 1 * DEG, -1 * DEG), (-0.1 * DEG, 0, 0),
                        payload_mass=20000.0, id="interior-heavy"),
    ]
    for s, direction, ls, an, m in itertools.product((S_MIN, S_MAX), (0.0, 135.0), (1, -1), (1, -1),
                                                      (M_LIGHT, M_HEAVY)):
        name = f"corner-s{s:.2f}-dir{direction:.0f}-lat{'add' if ls > 0 else 'opp'}-ang{'add' if an > 0 else 'opp'}-{m / 1000:.0f}t"
        cases.append(corner(s, direction, ls, an, m, name))
    return cases


def outside_cases() -> list[tuple[dict, str]]:
    """Requests outside the envelope and the limit each must be reported against."""
    return [
        (contact_request(0.30, payload_mass=12000.0, id="too-fast"), "input-link speed limit"),
        (contact_request(0.10, payload_mass=500000.0, id="too-heavy"), "interface axial load"),
        # moving away from the base (a rebound): 2.5 kJ against at most 0.9 kJ in the 0.25 m left to full extension
        (contact_request(-0.10, payload_mass=500000.0, id="rebound-too-heavy"), "towards full extension"),
        (contact_request(0.10, payload_mass=12000.0, id="too-short", duration=0.3), "interface axial"),
    ]
