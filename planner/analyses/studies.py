"""The settings of the envelope studies (:mod:`planner.analyses.boundary`, :mod:`planner.analyses.montecarlo`).

planner/analyses/studies.toml holds the defaults of ``cli.py boundary`` and ``cli.py montecarlo`` with
their reasoning; :func:`study_settings` reads it into a frozen :class:`StudySettings`, refusing
an unknown or missing key (naming it), so that a typo is an error and not a silently ignored
value. The object is passed to the study functions (configuration passed in).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from pathlib import Path
from typing import Any, Mapping

__all__ = ["AxisSettings", "StudySettings", "study_settings", "load_study_settings", "STUDIES_FILE", "AXES",
           "SAMPLERS"]

STUDIES_FILE = Path(__file__).with_name("studies.toml")

# The scalars a boundary can be searched along, and their units.
AXES: dict[str, str] = {"closing_speed": "m/s", "lateral_speed": "m/s", "rate": "rad/s",
                        "separation_speed": "m/s"}
# The designs of a dispersion study (scipy.stats.qmc): scrambled Sobol, Latin hypercube.
SAMPLERS = ("sobol", "lhs")


@dataclasses.dataclass(frozen=True, kw_only=True)
class AxisSettings:
    """Search range of one boundary axis, in the axis's unit (m/s or rad/s).

    min : smallest value probed; max : largest value probed; tol : bracket width to stop at.
    """

    min: float
    max: float
    tol: float

    def __post_init__(self) -> None:
        for k in ("min", "max", "tol"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{k} must be a finite number, got {v!r}")
        if self.min < 0:
            raise ValueError(f"min must be >= 0 (a magnitude), got {self.min!r}")
        if not self.max > self.min:
            raise ValueError(f"max must exceed min ({self.min!r}), got {self.max!r}")
        if not self.tol > 0:
            raise ValueError(f"tol must be positive, got {self.tol!r}")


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
    """

    retries: int
    axes: Mapping[str, AxisSettings]
    confidence: float
    percentiles: tuple[float, ...]
    histogram_bins: int
    worst: int


def _take(section: Mapping[str, Any], keys: set[str], where: str) -> None:
    unknown = set(section) - keys
    if unknown:
        raise ValueError(f"{where}: unknown setting {sorted(unknown)[0]!r} (known: {', '.join(sorted(keys))})")
    missing = keys - set(section)
    if missing:
        raise ValueError(f"{where}: setting {sorted(missing)[0]!r} is missing")


def load_study_settings(path: str | Path = STUDIES_FILE) -> StudySettings:
    """Read and check a studies settings file.

    Raises
    ------
    ValueError
        An unknown, missing or impossible setting (named).
    """
    path = Path(path)
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    _take(data, {"boundary", "montecarlo"}, str(path))
    b, m = data["boundary"], data["montecarlo"]
    _take(b, {"retries", *AXES}, f"{path} [boundary]")
    axes = {}
    for name in AXES:
        _take(b[name], {"min", "max", "tol"}, f"{path} [boundary.{name}]")
        try:
            axes[name] = AxisSettings(**b[name])
        except ValueError as exc:
            raise ValueError(f"{path} [boundary.{name}]: {exc}") from None
    _take(m, {"confidence", "percentiles", "histogram_bins", "worst"}, f"{path} [montecarlo]")
    out = StudySettings(retries=int(b["retries"]), axes=axes, confidence=float(m["confidence"]),
                        percentiles=tuple(float(x) for x in m["percentiles"]),
                        histogram_bins=int(m["histogram_bins"]), worst=int(m["worst"]))
    if out.retries < 0 or not 0 < out.confidence < 1 or out.histogram_bins < 1 or out.worst < 0 \
            or any(not 0 <= q <= 100 for q in out.percentiles):
        raise ValueError(f"{path}: retries >= 0, 0 < confidence < 1, histogram_bins >= 1, worst >= 0 and "
                         f"percentiles in [0, 100] are required")
    return out


@functools.cache
def study_settings() -> StudySettings:
    """planner/analyses/studies.toml, loaded once per process."""
    return load_study_settings(STUDIES_FILE)
