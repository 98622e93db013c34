"""The planner settings: planner/settings.toml loaded once into a frozen, read-only object.

:func:`load` refuses a key this planner does not know (naming it, ``section.key``), so a typo in
a settings file is an error at start-up and not a silently ignored value. The object is passed
to whatever needs it (the transcription, the simulator, the planner); sections read as
read-only mappings (``s["grid"]["method"]``) or attributes (``s.grid["method"]``).
"""
from __future__ import annotations

import functools
import json
import tomllib
import types
from pathlib import Path
from typing import Any, Iterator, Mapping

__all__ = ["Settings", "SettingsError", "load", "default_settings", "SETTINGS_FILE"]

SETTINGS_FILE = Path(__file__).with_name("settings.toml")

# Every section and key the planner reads.
KNOWN: dict[str, frozenset[str]] = {
    "grid": frozenset({"method", "intervals", "degree", "max_intervals"}),
    "duration": frozenset({"capture", "align", "retract", "max", "min", "min_phase"}),
    "scaling": frozenset({"position", "angle", "velocity", "angular_velocity", "acceleration",
                          "angular_acceleration", "torque", "force", "moment", "horizon", "objective"}),
    "solver": frozenset({"backend", "warm_start_multipliers"}),
    "ipopt": frozenset({"tol", "acceptable_tol", "max_iter", "mu_strategy", "linear_solver", "print_level", "sb",
                        "mumps_permuting_scaling", "mumps_scaling", "mumps_pivot_order", "warm_start_init_point",
                        "warm_start_bound_push", "warm_start_bound_frac", "warm_start_slack_bound_push",
                        "warm_start_slack_bound_frac", "warm_start_mult_bound_push"}),
    "verification": frozenset({"pose_tolerance", "angle_tolerance", "limit_tolerance", "integrator",
                               "integrator_reltol", "integrator_abstol", "check_points_per_interval",
                               "max_refinements", "refine_factor"}),
    "margins": frozenset({"limit", "torque", "torque_rate", "speed", "stroke", "cone", "singularity", "interface",
                          "recovery_time"}),
    "request": frozenset({"max_bytes"}),
    "precheck": frozenset({"axial_room_slack"}),
    "guess": frozenset({"stroke_use", "toppra_waypoints", "toppra_slack"}),
    "refinement": frozenset({"share"}),
    "nlp": frozenset({"pitch_bound", "path_at_midpoints", "map", "jit", "jit_flags", "cache_dir"}),
    "simulation": frozenset({"substeps", "max_substeps", "error_fraction", "jit"}),
    "vehicle": frozenset({"reference_mass", "reference_inertia", "com"}),
    "default_case": frozenset({"closing_speed", "lateral_offset", "lateral_speed", "misalignment", "rates",
                               "payload_mass"}),
    "infeasibility": frozenset({"active_tolerance", "report"}),
    "objective": frozenset({"min_time_regularization"}),
    "separation": frozenset({"rate_max", "push_stroke", "push", "stop"}),
    "feedback": frozenset({"position", "angle", "velocity", "angular_velocity", "torque", "substep",
                           "control_rate", "pole_per_cycle"}),
    "store": frozenset({"plans"}),
    "replan": frozenset({"min_interval"}),
    "faults": frozenset({"still_rate", "lock_tolerance", "rank_tolerance"}),
}


class SettingsError(ValueError):
    """A settings file with a key the planner does not know, or a section missing."""


def _freeze(v: Any) -> Any:
    if isinstance(v, dict):
        return types.MappingProxyType({k: _freeze(x) for k, x in v.items()})
    if isinstance(v, list):
        return tuple(_freeze(x) for x in v)
    return v


def _thaw(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {k: _thaw(x) for k, x in v.items()}
    if isinstance(v, tuple):
        return [_thaw(x) for x in v]
    return v


class Settings(Mapping[str, Mapping[str, Any]]):
    """Read-only planner settings (sections of read-only mappings; lists become tuples)."""

    __slots__ = ("_data", "source", "_hash")

    def __init__(self, data: Mapping[str, Any], source: str = "<dict>"):
        for section, keys in data.items():
            if section not in KNOWN:
                raise SettingsError(f"{source}: unknown settings section {section!r} (known: {', '.join(KNOWN)})")
            if not isinstance(keys, Mapping):
                raise SettingsError(f"{source}: settings section {section!r} must be a table")
            for k in keys:
                if k not in KNOWN[section]:
                    raise SettingsError(f"{source}: unknown setting {section}.{k} "
                                        f"(known in [{section}]: {', '.join(sorted(KNOWN[section]))})")
        missing = [s for s in KNOWN if s not in data]
        if missing:
            raise SettingsError(f"{source}: settings section [{missing[0]}] is missing")
        object.__setattr__(self, "_data", _freeze(dict(data)))
        object.__setattr__(self, "source", source)
        object.__setattr__(self, "_hash", hash(json.dumps(_thaw(self._data), sort_keys=True)))

    def __setattr__(self, name, value):
        raise AttributeError("Settings are read-only")

    def __getitem__(self, section: str) -> Mapping[str, Any]:
        return self._data[section]

    def __getattr__(self, section: str) -> Mapping[str, Any]:
        if section.startswith("_"):
            raise AttributeError(section)
        try:
            return self._data[section]
        except KeyError:
            raise AttributeError(section) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Settings) and self.to_dict() == other.to_dict()

    def to_dict(self) -> dict[str, Any]:
        """Plain (JSON-able) nested dicts and lists."""
        return _thaw(self._data)

    def __reduce__(self):
        return (Settings, (self.to_dict(), self.source))


def load(path: str | Path = SETTINGS_FILE) -> Settings:
    """Read and check a settings file."""
    path = Path(path)
    return Settings(tomllib.loads(path.read_text()), str(path))


@functools.cache
def default_settings() -> Settings:
    """planner/settings.toml, loaded once per process."""
    return load(SETTINGS_FILE)
