"""Drives failing in flight: ``cli.py fly --fault LEG:MODE@T`` and ``--dropout T:D``.

A :class:`DriveFault` fails one drive at time ``t`` for the rest of the flight (weak, free,
shorted, locked: service/API.md "Faults"); a :class:`Dropout` makes every drive give zero torque
for ``duration`` seconds (the drive electronics switching over), the faults in force staying so.
:class:`InFlight` holds them and answers what the loop and the plant need at each control instant:
what the drives give (:class:`planner.flight.plant.Drives`), which faults the flight computer
knows (``detection_delay`` after each), which drives lock then (a lock in flight is a jam: the
plant stops the input link by an impulse, :meth:`planner.flight.plant.ModelPlant.jam`).

Events take effect at the first control instant at or after their time (the loop holds each
command over a control cycle).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

import numpy as np

from ..analyses.faults import parse_fault
from ..problem import N_LEGS
from .plant import Drives

__all__ = ["DriveFault", "Dropout", "InFlight", "parse_fault_event", "parse_dropout"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class DriveFault:
    """One drive failing at ``t`` [s] of the flight: ``fault`` in a request's form {leg, mode,
    torque_scale (weak)}."""

    t: float
    fault: Mapping[str, Any]

    def describe(self) -> str:
        scale = f" (torque_scale {self.fault['torque_scale']:g})" if self.fault["mode"] == "weak" else ""
        return f"leg {self.fault['leg']} {self.fault['mode']}{scale} at {self.t:.3f} s"


@dataclasses.dataclass(frozen=True, kw_only=True)
class Dropout:
    """Every drive giving zero torque from ``t`` [s] for ``duration`` [s]."""

    t: float
    duration: float

    @property
    def end(self) -> float:
        return self.t + self.duration

    def describe(self) -> str:
        return f"every drive gave zero from {self.t:.3f} s for {self.duration * 1e3:.0f} ms"


def _time(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{what}: {text.strip()!r} is not a number of seconds") from None
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{what}: a time >= 0 s expected, got {text.strip()!r}")
    return v


def parse_fault_event(text: str) -> DriveFault:
    """``LEG:MODE@T`` or ``LEG:weak:SCALE@T`` (``3:free@1.2``, ``5:weak:0.5@0.8``) -> DriveFault.

    Raises
    ------
    ValueError
        Saying what is wrong: no ``@T``, a leg outside 1..6, an unknown mode, a scale outside (0, 1),
        a negative or non-numeric T.
    """
    what, at, when = text.partition("@")
    if not at:
        raise ValueError(f"{text!r} is not LEG:MODE@T (e.g. 3:free@1.2, 5:weak:0.5@0.8): the time @T is missing")
    return DriveFault(t=_time(when, f"the time of {text!r}"), fault=parse_fault(what, option=""))


def parse_dropout(text: str) -> Dropout:
    """``T:D`` (``1.0:0.15``: from 1.0 s for 150 ms) -> Dropout; D > 0.

    Raises
    ------
    ValueError
        Not two numbers, T negative, D not positive.
    """
    t, colon, d = text.partition(":")
    if not colon:
        raise ValueError(f"{text!r} is not T:D (from T [s] for D [s], e.g. 1.0:0.15)")
    start, duration = _time(t, f"the start of {text!r}"), _time(d, f"the duration of {text!r}")
    if not duration > 0:
        raise ValueError(f"the duration of {text!r} must be > 0 s")
    return Dropout(t=start, duration=duration)


@dataclasses.dataclass(frozen=True)
class InFlight:
    """The drives' events of a flight: ``faults`` (at most one per leg) and ``dropouts``."""

    faults: tuple[DriveFault, ...] = ()
    dropouts: tuple[Dropout, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "faults", tuple(self.faults))  # lists accepted, kept as tuples
        object.__setattr__(self, "dropouts", tuple(self.dropouts))
        legs = [f.fault["leg"] for f in self.faults]
        for leg in sorted(set(legs)):
            if legs.count(leg) > 1:
                raise ValueError(f"--fault: leg {leg} fails {legs.count(leg)} times: at most one fault per leg")

    def __bool__(self) -> bool:
        return bool(self.faults or self.dropouts)

    def check(self, horizon: float, declared: Sequence[Mapping[str, Any]] = ()) -> None:
        """Refuse events the flight of a plan of ``horizon`` [s] cannot have: one at or past its end,
        a dropout longer than what is left of it, a fault on a leg the request already declares failed.

        Raises
        ------
        ValueError
            Naming the option (``--fault``, ``--dropout``) and the figures.
        """
        for f in self.faults:
            if f.t >= horizon:
                raise ValueError(f"--fault: {f.describe()} is at or past the plan's end ({horizon:.3f} s)")
            if any(d.get("leg") == f.fault["leg"] for d in declared):
                raise ValueError(f"--fault: leg {f.fault['leg']} already has a fault in the request's faults")
        for d in self.dropouts:
            if d.t >= horizon or d.end > horizon:
                raise ValueError(f"--dropout: {d.duration:g} s from {d.t:g} s ends past the plan's end "
                                 f"({horizon:.3f} s)")

    def in_force(self, t: float) -> list[Mapping[str, Any]]:
        """The faults in force at t [s] (request form)."""
        return [f.fault for f in self.faults if f.t <= t + 1e-12]

    def known(self, t: float, delay: float) -> list[Mapping[str, Any]]:
        """The faults the flight computer knows at t [s]: those at least ``delay`` [s] old."""
        return [f.fault for f in self.faults if f.t + delay <= t + 1e-12]

    def dropout(self, t: float) -> bool:
        """Whether every drive gives zero at t [s]."""
        return any(d.t <= t + 1e-12 < d.end for d in self.dropouts)

    def dropout_ended(self, t0: float, t1: float) -> bool:
        """Whether a dropout ends in (t0, t1] [s]: the loop replans then."""
        return any(t0 < d.end <= t1 + 1e-12 for d in self.dropouts)

    def locking(self, t0: float, t1: float) -> np.ndarray:
        """(6,) bool: the drives that lock in (t0, t1] [s] (t0 < 0: from the start)."""
        out = np.zeros(N_LEGS, bool)
        for f in self.faults:
            if f.fault["mode"] == "locked" and t0 < f.t <= t1 + 1e-12:
                out[f.fault["leg"] - 1] = True
        return out

    def drives(self, t: float, params: Any, declared: Sequence[Mapping[str, Any]] = ()) -> Drives | None:
        """What the drives give at t [s] (the request's own ``declared`` faults with those in force),
        None while every drive is healthy."""
        faults = [*declared, *self.in_force(t)]
        off = self.dropout(t)
        if not faults and not off:
            return None
        commanded, limit = np.ones(N_LEGS, bool), np.full(N_LEGS, np.inf)
        damping, locked = np.zeros(N_LEGS), np.zeros(N_LEGS, bool)
        for f in faults:
            j = f["leg"] - 1
            if f["mode"] == "weak":
                limit[j] = f["torque_scale"] * params.tau_max
            else:
                commanded[j] = False
            damping[j] = params.drive_damping if f["mode"] == "shorted" else 0.0
            locked[j] = f["mode"] == "locked"
        if off:
            commanded[:] = False
        return Drives(commanded=commanded, limit=limit, damping=damping, locked=locked)
