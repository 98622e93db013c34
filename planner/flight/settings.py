"""The flight settings (planner/flight/flight.toml): how the flight-software mockup flies a plan,
the targets a flight is judged by, the physical ranges of a flight's inputs and the fault
detection delay, read through the strict reader of :mod:`planner.config`.

:class:`FlightSettings` holds them checked; :func:`flight_settings` reads a file
(:data:`FLIGHT_SCHEMA`); the plant (:mod:`planner.flight.plant`) and the loop
(:mod:`planner.flight.mockup`) both read them from here.
"""
from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any

from ..config import NON_NEGATIVE, POSITIVE, Derived, Schema, SettingsError, Text, Vector, default_settings, read_settings

__all__ = ["FLIGHT_FILE", "FLIGHT_SCHEMA", "FlightSettings", "flight_settings"]

FLIGHT_FILE = Path(__file__).with_name("flight.toml")


@dataclasses.dataclass(frozen=True, kw_only=True)
class FlightSettings:
    """How the loop flies (planner/flight/flight.toml).

    control_rate [Hz], replan_rate [Hz] (0: open-loop flights use none), hold [s], min_left [s]
    (no replan with less time left), fields (reply.fields asked for: "gain" among them);
    targets: speed [m/s], rate [rad/s], torque
    (fraction over tau_max), stop [m] (allowed excursion past a leg stop), base (fraction over a
    floating base's rate_max and angle_max); ranges of the flight's inputs: mismatch_factor (low,
    high) [1] of mass and inertia, mismatch_com [m] the largest centre-of-mass shift, noise (4,) the
    largest sensor noise (position [m], angle [rad], speed [m/s], rate [rad/s]); detection_delay
    [s]: how long after a drive fails in flight the loop knows of it.
    """

    control_rate: float
    replan_rate: float
    hold: float
    min_left: float
    fields: tuple[str, ...]
    speed: float
    rate: float
    torque: float
    stop: float
    base: float
    mismatch_factor: tuple[float, float]
    mismatch_com: float
    noise: tuple[float, float, float, float]
    detection_delay: float

    def __post_init__(self) -> None:
        if not self.control_rate > 0:
            raise ValueError(f"control_rate must be > 0 Hz, got {self.control_rate!r}")
        # A replan period longer than the longest plan never replans; more than one per control cycle
        # cannot be flown.
        slowest = 1.0 / default_settings()["duration"]["max"]
        if not (self.replan_rate == 0 or slowest <= self.replan_rate <= self.control_rate):
            raise ValueError(f"replan rate must be 0 (no replans) or within [{slowest:g}, {self.control_rate:g}] Hz "
                             f"(one per longest plan, {default_settings()['duration']['max']:g} s, to one per control "
                             f"cycle), got {self.replan_rate!r}")
        least = default_settings()["replan"]["min_hold"]
        if not (self.hold == 0 or self.hold >= least):
            raise ValueError(f"hold must be 0 or at least {least:g} s (the planner's shortest start.hold), "
                             f"got {self.hold!r}")
        if self.replan_rate > 0 and self.hold >= 1.0 / self.replan_rate:
            raise ValueError(f"hold ({self.hold} s) must be shorter than the replan period "
                             f"({1.0 / self.replan_rate} s)")
        if "gain" not in self.fields:
            raise ValueError(f"fields must ask for 'gain' (the closed loop flies the reply's gains), got {self.fields!r}")
        if not self.min_left >= self.hold:
            raise ValueError(f"min_left ({self.min_left} s) must be at least hold ({self.hold} s)")

    def replace(self, **changes: Any) -> "FlightSettings":
        """A copy with ``changes`` (field names) applied and checked."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})


FLIGHT_SCHEMA: Schema = {
    "loop": {"control_rate": Derived("feedback.control_rate", default_settings), "replan_rate": NON_NEGATIVE,
             "hold": NON_NEGATIVE, "min_left": NON_NEGATIVE, "fields": Vector(Text())},
    "targets": {"speed": POSITIVE, "rate": POSITIVE, "torque": NON_NEGATIVE, "stop": NON_NEGATIVE,
                "base": NON_NEGATIVE},
    "ranges": {"mismatch_factor": Vector(POSITIVE, 2), "mismatch_com": POSITIVE, "noise": Vector(NON_NEGATIVE, 4)},
    "faults": {"detection_delay": NON_NEGATIVE},
}
"""planner/flight/flight.toml: its sections, keys and what each value must be; the loop's
``control_rate`` is the rate the planner designs its gains for (planner/settings.toml
``feedback.control_rate``), never a second number."""


@functools.cache
def flight_settings(path: str | Path = FLIGHT_FILE) -> FlightSettings:
    """The flight settings of ``path`` (default planner/flight/flight.toml), read through the strict
    reader of :mod:`planner.config` (:data:`FLIGHT_SCHEMA`).

    Raises
    ------
    SettingsError
        (a ValueError) an unknown, missing or impossible setting: ``path: section.key: reason``.
    """
    raw = read_settings(path, FLIGHT_SCHEMA)
    lp, tg = raw["loop"], raw["targets"]
    try:
        rg = raw["ranges"]
        return FlightSettings(control_rate=float(lp["control_rate"]), replan_rate=float(lp["replan_rate"]),
                              hold=float(lp["hold"]), min_left=float(lp["min_left"]), fields=tuple(lp["fields"]),
                              speed=float(tg["speed"]), rate=float(tg["rate"]), torque=float(tg["torque"]),
                              stop=float(tg["stop"]), base=float(tg["base"]),
                              mismatch_factor=tuple(float(x) for x in rg["mismatch_factor"]),
                              mismatch_com=float(rg["mismatch_com"]), noise=tuple(float(x) for x in rg["noise"]),
                              detection_delay=float(raw["faults"]["detection_delay"]))
    except ValueError as exc:
        raise SettingsError(f"{path}: loop: {exc}") from None
