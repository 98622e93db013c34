"""The settings of the envelope studies (:mod:`planner.analyses.boundary`, :mod:`planner.analyses.montecarlo`,
the reference floating base of :mod:`planner.analyses.envelope` and the dispersions).

planner/analyses/studies.toml holds the defaults of ``cli.py boundary`` and ``cli.py montecarlo`` with
their reasoning; :func:`study_settings` reads it through the strict reader of
:mod:`planner.config` (:data:`STUDIES_SCHEMA`) into a frozen :class:`StudySettings`, refusing an
unknown, missing or impossible key (``file: section.key: reason``), so that a typo is an error
and not a silently ignored value. The object is passed to the study functions (configuration passed in).
"""
from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Mapping

from ..config import NON_NEGATIVE, POSITIVE, Number, Schema, SettingsError, Table, Vector, read_settings

__all__ = ["AxisSettings", "StudySettings", "study_settings", "load_study_settings", "STUDIES_FILE",
           "STUDIES_SCHEMA", "AXES", "SAMPLERS"]

STUDIES_FILE = Path(__file__).with_name("studies.toml")

# The scalars a boundary can be searched along, and their units.
AXES: dict[str, str] = {"closing_speed": "m/s", "lateral_speed": "m/s", "rate": "rad/s",
                        "separation_speed": "m/s"}
# The designs of a dispersion study (scipy.stats.qmc): scrambled Sobol, Latin hypercube.
SAMPLERS = ("sobol", "lhs")


_AXIS_KEYS: dict[str, Number] = {"min": NON_NEGATIVE, "max": POSITIVE, "tol": POSITIVE}

STUDIES_SCHEMA: Schema = {
    "boundary": {"retries": Number(low=0, integer=True), **{axis: Table(_AXIS_KEYS) for axis in AXES}},
    "montecarlo": {"confidence": Number(low=0.0, high=1.0, low_open=True, high_open=True),
                   "percentiles": Vector(Number(low=0.0, high=100.0)), "histogram_bins": Number(low=1, integer=True),
                   "worst": Number(low=0, integer=True), "max_samples": Number(low=1, integer=True)},
    "base": {"reference_mass": POSITIVE, "reference_inertia": Vector(POSITIVE), "com": Vector(Number())},
    "faults": {"weak_scale": Number(low=0.0, high=1.0, low_open=True, high_open=True)},
}
"""planner/analyses/studies.toml: its sections, keys and what each value must be."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class AxisSettings:
    """Search range of one boundary axis, in the axis's unit (m/s or rad/s).

    min : smallest value probed (>= 0, a magnitude); max : largest value probed (> min);
    tol : bracket width to stop at (> 0).

    Raises
    ------
    SettingsError
        (a ValueError) naming the value that breaks its range, or ``max`` not above ``min``.
    """

    min: float
    max: float
    tol: float

    def __post_init__(self) -> None:
        for k, rule in _AXIS_KEYS.items():
            rule.check(getattr(self, k), k)
        if not self.max > self.min:
            raise SettingsError(f"max must exceed min ({self.min!r}), got {self.max!r}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class StudySettings:
    """The studies' settings (planner/analyses/studies.toml).

    retries : int
        Extra attempts of a probe answered with an error before its case is undetermined.
    axes : dict of AxisSettings
        Per boundary axis (keys of :data:`AXES`).
    confidence : float
        Two-sided level of the capture probability's interval, in (0, 1).
    percentiles : tuple of float
        Margin percentiles reported [%].
    histogram_bins : int
        Bins of a margin histogram over [0, 1].
    worst : int
        Samples listed as the worst cases.
    base : dict
        The reference floating base a study scales to a given mass: reference_mass [kg],
        reference_inertia (3,) [kg m^2, about its centre of mass, B axes], com (3,) [m, in B].
    max_samples : int
        The most samples a study draws.
    weak_scale : float
        The torque_scale of a weak drive in a study of single faults (``boundary --faults single``,
        a ``weak`` drawn without its own scale), in (0, 1).
    """

    retries: int
    axes: Mapping[str, AxisSettings]
    confidence: float
    percentiles: tuple[float, ...]
    histogram_bins: int
    worst: int
    base: Mapping[str, object]
    max_samples: int
    weak_scale: float


def load_study_settings(path: str | Path = STUDIES_FILE) -> StudySettings:
    """Read and check a studies settings file (:data:`STUDIES_SCHEMA`).

    Raises
    ------
    SettingsError
        (a ValueError) an unknown, missing or impossible setting: ``path: section.key: reason``.
    """
    data = read_settings(path, STUDIES_SCHEMA)
    b, m, fb, ff = data["boundary"], data["montecarlo"], data["base"], data["faults"]
    for key, n in (("reference_inertia", 3), ("com", 3)):
        if len(fb[key]) != n:
            raise SettingsError(f"{path}: base.{key}: {n} numbers expected, got {fb[key]!r}")
    axes = {}
    for name in AXES:
        try:
            axes[name] = AxisSettings(**b[name])
        except SettingsError as exc:
            raise SettingsError(f"{path}: boundary.{name}: {exc}") from None
    return StudySettings(retries=b["retries"], axes=axes, confidence=float(m["confidence"]),
                         percentiles=tuple(float(x) for x in m["percentiles"]),
                         histogram_bins=m["histogram_bins"], worst=m["worst"], max_samples=m["max_samples"],
                         base={"reference_mass": float(fb["reference_mass"]),
                               "reference_inertia": tuple(float(x) for x in fb["reference_inertia"]),
                               "com": tuple(float(x) for x in fb["com"])},
                         weak_scale=float(ff["weak_scale"]))


@functools.cache
def study_settings() -> StudySettings:
    """planner/analyses/studies.toml, loaded once per process."""
    return load_study_settings(STUDIES_FILE)
