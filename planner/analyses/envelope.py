"""The contact-envelope sweep: a full factorial set of capture requests over contact conditions.

:class:`EnvelopeSweep` holds the values of each condition (the sweep is every combination;
"grid" is kept for a request's transcription), :func:`envelope_cases` builds one request per
combination with :func:`planner.contact.contact_request`, each with an ``id`` naming its point.

Optional parts of a request are swept the same way, as conditions whose empty value list means
"none" (:data:`SWEPT_ADDITIONS`): a floating base by ``base_mass`` (the reference base of
planner/analyses/studies.toml ``[base]`` scaled to that mass, its shape kept) and
``base_inertia`` (a factor on that base's inertia); without ``base_mass`` B is inertial.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any, Callable, Mapping, Sequence

from .faults import FAULT_SEPARATOR, fault_name, with_faults

__all__ = ["EnvelopeSweep", "envelope_cases", "CONDITIONS", "SWEPT_ADDITIONS", "base_of_mass", "default_text"]

CONDITIONS: dict[str, tuple[str, bool, str]] = {
    "closing_speed": ("m/s", True, "closing speed at latching"),
    "lateral_offset": ("m", True, "lateral misalignment |(y_c, z_c)|"),
    "lateral_speed": ("m/s", False, "lateral speed along the offset, + further out"),
    "azimuth": ("deg", False, "direction of the offset and the lateral speed in y-z, from +y to +z"),
    "tilt": ("deg", True, "combined pitch/yaw misalignment"),
    "tilt_azimuth": ("deg", False, "split of the tilt: pitch = tilt cos(a), yaw = tilt sin(a)"),
    "roll": ("deg", False, "roll misalignment"),
    "rate": ("deg/s", False, "roll rate, and pitch/yaw rate split as the tilt, signed (|omega| = sqrt(2) |rate|)"),
    "payload_mass": ("kg", True, "captured vehicle mass"),
    "base_mass": ("kg", True, "a floating base: the active vehicle's mass, the reference base (studies.toml [base]) "
                              "scaled to it; none: an inertial base"),
    "base_inertia": ("1", True, "a floating base's inertia as a factor on its reference shape's (with base_mass)"),
}
"""The swept conditions, in the order of :meth:`EnvelopeSweep.axes`: unit, whether the values are magnitudes
(>= 0), what they are."""

SWEPT_ADDITIONS: dict[str, tuple[str, ...]] = {"base": ("base_mass", "base_inertia")}
"""The optional parts of a request the sweep can add, by request field: the conditions that set it,
the first of which, left empty, leaves the part out (failed drives slot in the same way)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class EnvelopeSweep:
    """The values of each contact condition; the sweep is every combination.

    Units: closing_speed, lateral_speed m/s (lateral_speed signed along the offset direction:
    positive moves further out); lateral_offset m; azimuth deg (direction of the lateral
    offset and speed in the y-z plane, from +y towards +z); tilt deg (combined pitch/yaw
    misalignment, split along tilt_azimuth deg: pitch = tilt cos, yaw = tilt sin); roll deg;
    rate deg/s (signed: the roll rate omega_x, and the combined pitch/yaw rate split like
    the tilt, omega_y = rate cos, omega_z = rate sin, so that a positive rate adds to the
    misalignment; |omega| is then sqrt(2) |rate|); payload_mass kg.
    Defaults span the IDSS contact envelope of models/MODEL.md.
    """

    closing_speed: tuple[float, ...] = (0.05, 0.10)
    lateral_offset: tuple[float, ...] = (0.0, 0.10)
    lateral_speed: tuple[float, ...] = (0.0, 0.04)
    azimuth: tuple[float, ...] = (45.0,)
    tilt: tuple[float, ...] = (0.0, 4.0)
    tilt_azimuth: tuple[float, ...] = (45.0,)
    roll: tuple[float, ...] = (0.0, 4.0)
    rate: tuple[float, ...] = (0.0, 0.2)
    payload_mass: tuple[float, ...] = (5000.0, 12000.0, 25000.0)
    base_mass: tuple[float, ...] = ()
    base_inertia: tuple[float, ...] = (1.0,)
    kind: str = "capture"

    def __post_init__(self) -> None:
        for name, (unit, magnitude, _) in CONDITIONS.items():
            if magnitude and min(getattr(self, name), default=0.0) < 0:
                raise ValueError(f"{name}: values must be >= 0 {unit} (a magnitude), got {list(getattr(self, name))}")
        for first, *rest in SWEPT_ADDITIONS.values():
            if getattr(self, first) and min(getattr(self, first)) <= 0:
                raise ValueError(f"{first}: values must be > 0, got {list(getattr(self, first))}")
            for name in rest:
                values = getattr(self, name)
                if not getattr(self, first) and values != getattr(EnvelopeSweep, name):
                    raise ValueError(f"{name} needs {first} (without it the request has no such part)")
                if min(values, default=1.0) <= 0:
                    raise ValueError(f"{name}: values must be > 0, got {list(values)}")

    def axes(self) -> tuple[tuple[float | None, ...], ...]:
        """The value tuples in the order of :func:`envelope_cases`' product (an addition left out:
        (None,) on each of its conditions)."""
        off = {name for first, *rest in SWEPT_ADDITIONS.values() if not getattr(self, first) for name in (first, *rest)}
        return tuple((None,) if name in off else getattr(self, name) for name in CONDITIONS)

    def size(self) -> int:
        """Number of combinations (cases)."""
        return math.prod(len(v) for v in self.axes())


def default_text(name: str) -> str:
    """A condition's default values as text (``0.05,0.1``; ``none``: an addition left out)."""
    return ",".join(map(str, getattr(EnvelopeSweep(), name))) or "none"


def base_of_mass(mass: float, inertia_factor: float = 1.0, reference: Mapping[str, Any] | None = None
                 ) -> dict[str, Any]:
    """A request's ``base`` of ``mass`` [kg]: the reference base (``reference``, default
    planner/analyses/studies.toml ``[base]``: {reference_mass [kg], reference_inertia (3,) [kg m^2],
    com (3,) [m, in B]}) with its inertia scaled by mass / reference_mass (the same shape) and
    ``inertia_factor``, its centre of mass kept."""
    if reference is None:
        from .studies import study_settings
        reference = study_settings().base
    k = float(mass) / float(reference["reference_mass"]) * float(inertia_factor)
    return {"mass": float(mass), "inertia": [float(i) * k for i in reference["reference_inertia"]],
            "com": [float(c) for c in reference["com"]]}


def envelope_cases(sweep: EnvelopeSweep, contact_request: Callable[..., dict], *,
                   model: Mapping[str, Any] | None = None,
                   request_grid: Mapping[str, Any] | None = None,
                   timeout: float | None = None, base_reference: Mapping[str, Any] | None = None,
                   faults: Sequence[Sequence[Mapping[str, Any]]] | None = None) -> list[dict]:
    """The sweep's requests, built with ``contact_request`` (planner.contact.contact_request),
    each with an ``id`` naming its point; ``model`` overrides, ``request_grid`` (the
    transcription) and ``timeout`` [s] added to each; a floating base of each ``base_mass``
    (:func:`base_of_mass` of ``base_reference``) when the sweep has one. With ``faults``
    (fault sets, :func:`planner.analyses.faults.parse_faults`) every point once per set, its id
    suffixed ``__<set>`` (``__leg2-free``, :data:`~planner.analyses.faults.FAULT_SEPARATOR`), a locked drive's start kept still
    (:func:`planner.analyses.faults.with_faults`)."""
    out = []
    for n, (s, d, u, az, tl, taz, rl, rt, m, mb, ib) in enumerate(itertools.product(*sweep.axes()), start=1):
        a, ta = math.radians(az), math.radians(taz)
        offset = (d * math.cos(a), d * math.sin(a))
        lat_v = (u * math.cos(a), u * math.sin(a))
        mis = (math.radians(rl), math.radians(tl) * math.cos(ta), math.radians(tl) * math.sin(ta))
        rates = (math.radians(rt), math.radians(rt) * math.cos(ta), math.radians(rt) * math.sin(ta))
        req = dict(contact_request(s, lateral_offset=offset, lateral_speed=lat_v, misalignment=mis,
                                   rates=rates, payload_mass=m, kind=sweep.kind))
        req["id"] = (f"env{n:04d}_v{s:g}_d{d:g}_u{u:g}_az{az:g}_tilt{tl:g}_taz{taz:g}_roll{rl:g}"
                     f"_rate{rt:g}_m{m:g}")
        if mb is not None:
            req["base"] = base_of_mass(mb, ib, base_reference)
            req["id"] += f"_mb{mb:g}" + (f"_ib{ib:g}" if ib != 1.0 else "")
        if model:
            req["model"] = {**(req.get("model") or {}), **model}
        if request_grid:
            req["grid"] = {**(req.get("grid") or {}), **request_grid}
        if timeout is not None:
            req.setdefault("timeout", timeout)
        out.append(req)
    if faults:
        out = [{**with_faults(r, fs), "id": f"{r['id']}{FAULT_SEPARATOR}{fault_name(fs)}"} for r in out for fs in faults]
    return out
