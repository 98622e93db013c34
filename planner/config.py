"""Settings files: one strict reader for every ``*.toml`` of settings, and the planner's own settings.

Every settings file of dockplan (planner/settings.toml, planner/analyses/studies.toml,
planner/flight/flight.toml, service/settings.toml) is read by :func:`read_settings` against a
:data:`Schema`: its sections, their keys, and what each value must be (a :class:`Number` with
its range, a :class:`Choice`, :class:`Text`, :class:`Flag`, :class:`Vector`, a nested
:class:`Table`), or a :class:`Derived` value that the file does not set because another setting
is its source. Unknown sections and keys, missing ones and impossible values are refused with a
:class:`SettingsError` naming ``file: section.key`` and the reason, so a typo in a settings file
is an error at start-up and not a silently ignored value.

The planner's settings (planner/settings.toml, :data:`PLANNER_SCHEMA`) load into a frozen,
read-only :class:`Settings`, passed to whatever needs it (the transcription, the simulator, the
planner); sections read as read-only mappings (``s["grid"]["method"]``) or attributes
(``s.grid["method"]``). Reading a settings file changes nothing outside the object it returns.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import tomllib
import types
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Union

__all__ = ["Settings", "SettingsError", "Number", "Choice", "Text", "Flag", "Vector", "Table", "Derived",
           "Rule", "Schema", "POSITIVE", "NON_NEGATIVE", "FRACTION", "read_settings", "check_settings",
           "load_settings", "default_settings", "PLANNER_SETTINGS_FILE", "PLANNER_SCHEMA"]

PLANNER_SETTINGS_FILE = Path(__file__).with_name("settings.toml")


class SettingsError(ValueError):
    """A settings file (or dict) with an unknown, missing or impossible section or key; the
    message names ``file: section.key`` and the reason."""


# Longest text of a refused value quoted in a message (a message names the value, it does not
# echo a file back); longer ones are cut. assumed.
_SHOWN_CHARS = 60


def _shown(value: Any) -> str:
    """A value as the settings file writes it (TOML's true/false, strings quoted), cut short."""
    if isinstance(value, bool):
        return "true" if value else "false"
    text = repr(value)
    return text if len(text) <= _SHOWN_CHARS else text[:_SHOWN_CHARS - 3] + "..."


# -- what a value must be ----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, kw_only=True)
class Number:
    """A number (an integer only when ``integer``), within [low, high] (``low_open`` /
    ``high_open``: that end excluded; None: unbounded). ``optional``: the key may be left out."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    optional: bool = False

    def check(self, value: Any, where: str) -> None:
        """Raise :class:`SettingsError` (``where: reason``) unless ``value`` is such a number."""
        kinds = (int,) if self.integer else (int, float)
        if isinstance(value, bool) or not isinstance(value, kinds):
            raise SettingsError(f"{where}: must be {'an integer' if self.integer else 'a number'}, got {_shown(value)}")
        if not math.isfinite(value):
            raise SettingsError(f"{where}: must be finite, got {_shown(value)}")
        below = self.low is not None and (value <= self.low if self.low_open else value < self.low)
        above = self.high is not None and (value >= self.high if self.high_open else value > self.high)
        if below or above:
            raise SettingsError(f"{where}: must be {self.describe()}, got {_shown(value)}")

    def describe(self) -> str:
        """The range in words: ``> 0``, ``>= 1``, ``in [0, 1)``."""
        if self.low is not None and self.high is not None:
            return (f"in {'(' if self.low_open else '['}{self.low:g}, "
                    f"{self.high:g}{')' if self.high_open else ']'}")
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {self.high:g}"
        return "a number"


POSITIVE = Number(low=0.0, low_open=True)
"""A number > 0."""
NON_NEGATIVE = Number(low=0.0)
"""A number >= 0."""
FRACTION = Number(low=0.0, high=1.0, high_open=True)
"""A share in [0, 1)."""


@dataclasses.dataclass(frozen=True)
class Choice:
    """One of ``options`` (compared with their type: ``true`` is not ``1``)."""

    options: tuple[Any, ...]
    optional: bool = dataclasses.field(default=False, kw_only=True)

    def check(self, value: Any, where: str) -> None:
        """Raise :class:`SettingsError` unless ``value`` is one of the options."""
        if not any(type(value) is type(o) and value == o for o in self.options):
            raise SettingsError(f"{where}: must be one of {', '.join(_shown(o) for o in self.options)}, "
                                f"got {_shown(value)}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Text:
    """A non-empty string."""

    optional: bool = False

    def check(self, value: Any, where: str) -> None:
        """Raise :class:`SettingsError` unless ``value`` is a non-empty string."""
        if not isinstance(value, str) or not value:
            raise SettingsError(f"{where}: must be a non-empty string, got {_shown(value)}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Flag:
    """``true`` or ``false``."""

    optional: bool = False

    def check(self, value: Any, where: str) -> None:
        """Raise :class:`SettingsError` unless ``value`` is a boolean."""
        if not isinstance(value, bool):
            raise SettingsError(f"{where}: must be true or false, got {_shown(value)}")


@dataclasses.dataclass(frozen=True)
class Vector:
    """A list whose items each follow ``item``; of exactly ``length`` items (None: at least one)."""

    item: "Rule"
    length: int | None = None
    optional: bool = dataclasses.field(default=False, kw_only=True)

    def check(self, value: Any, where: str) -> None:
        """Raise :class:`SettingsError` naming the list or its first bad item (``where[i]``)."""
        if not isinstance(value, (list, tuple)) or (len(value) != self.length if self.length else not value):
            size = f"{self.length} items" if self.length else "at least one item"
            raise SettingsError(f"{where}: must be a list of {size}, got {_shown(value)}")
        for i, v in enumerate(value):
            self.item.check(v, f"{where}[{i}]")


@dataclasses.dataclass(frozen=True)
class Table:
    """A table (inline ``{...}`` or a ``[section.key]`` sub-table) with exactly these keys."""

    keys: Mapping[str, "Rule"]
    optional: bool = dataclasses.field(default=False, kw_only=True)

    def check(self, value: Any, where: str) -> None:
        """Raise :class:`SettingsError` naming the first unknown, missing or bad key (``where.key``)."""
        self.check_table(value, where, {})

    def check_table(self, value: Any, where: str, whole: Mapping[str, Any], from_file: bool = False) -> None:
        """:meth:`check`, with ``whole`` (all the data) for derived values inside the table."""
        if not isinstance(value, Mapping):
            raise SettingsError(f"{where}: must be a table of {', '.join(self.keys)}, got {_shown(value)}")
        _check_keys(value, self.keys, where, whole, from_file)


@dataclasses.dataclass(frozen=True)
class Derived:
    """A value the file does not set: that of ``source`` (``"section.key"``), in the same file, or
    in the settings that ``of`` returns (e.g. :func:`default_settings`). Setting it in the file is
    refused, so that the two can never differ. It stands for a key of a section (not of a
    nested :class:`Table`)."""

    source: str
    of: Callable[[], Mapping[str, Any]] | None = None
    optional: bool = dataclasses.field(default=True, kw_only=True)

    def check(self, value: Any, where: str) -> None:
        """Always refuses: without the file's data there is nothing the value could equal."""
        raise SettingsError(f"{where}: not set here: it is {self.origin()}; set that one")

    def check_given(self, value: Any, where: str, whole: Mapping[str, Any], from_file: bool) -> None:
        """A derived value given anyway: refused in a file (``from_file``); in data loaded before
        (a round trip through ``to_dict``) it must equal its source's. ``whole``: all the data."""
        try:
            source = self.value(whole)
        except (KeyError, TypeError):
            source = None
        if from_file or source is None or _thaw(value) != _thaw(source):
            raise SettingsError(f"{where}: not set here: it is {self.origin()} ({_shown(source)}); set that one")

    def origin(self) -> str:
        """Where the value comes from, in words."""
        if self.of is None:
            return f"{self.source} of this file"
        return f"{self.source} of {getattr(self.of(), 'source', 'the planner settings')}"

    def value(self, data: Mapping[str, Any]) -> Any:
        """The source's value: in ``data`` (the file being read), or in ``of()``."""
        node: Any = data if self.of is None else self.of()
        for part in self.source.split("."):
            node = node[part]
        return node


Rule = Union[Number, Choice, Text, Flag, Vector, Table, Derived]
Schema = Mapping[str, Mapping[str, Rule]]
"""A settings file's sections, each a mapping of its keys to what their values must be."""


def _check_keys(data: Mapping[str, Any], rules: Mapping[str, Rule], where: str, whole: Mapping[str, Any],
                from_file: bool = False) -> None:
    """Unknown, missing and bad keys of one table; ``where``: ``file: section`` (dotted below it);
    ``whole``: all the data, for the sources of derived values; ``from_file``: a file's data,
    which sets no derived value."""
    for k in data:
        if k not in rules:
            raise SettingsError(f"{where}.{k}: unknown setting (known: {', '.join(sorted(rules))})")
    for k, rule in rules.items():
        if k not in data:
            if not rule.optional:
                raise SettingsError(f"{where}.{k}: missing")
        elif isinstance(rule, Derived):
            rule.check_given(data[k], f"{where}.{k}", whole, from_file)
        elif isinstance(rule, Table):
            rule.check_table(data[k], f"{where}.{k}", whole, from_file)
        else:
            rule.check(data[k], f"{where}.{k}")


def check_settings(data: Mapping[str, Any], schema: Schema, source: str = "<dict>", *,
                   from_file: bool = False) -> dict[str, Any]:
    """``data`` checked against ``schema``, with the :class:`Derived` values filled in.

    Parameters
    ----------
    data : mapping
        Sections (tables) of keys.
    schema : Schema
        The file's sections and what each key's value must be.
    source : str
        The file's name, for messages.
    from_file : bool
        ``data`` is a file's: a derived value in it is refused, even one equal to its source
        (otherwise, as in settings loaded before and passed on, it must equal its source).

    Returns
    -------
    dict
        A plain copy of ``data`` with every derived value set.

    Raises
    ------
    SettingsError
        An unknown or missing section or key, or an impossible value: ``source: section.key: reason``.
    """
    for section in data:
        if section not in schema:
            raise SettingsError(f"{source}: {section}: unknown section (known: {', '.join(schema)})")
    for section, rules in schema.items():
        if section not in data:
            raise SettingsError(f"{source}: {section}: section missing (known: {', '.join(schema)})")
        keys = data[section]
        if not isinstance(keys, Mapping):
            raise SettingsError(f"{source}: {section}: must be a table, got {_shown(keys)}")
        _check_keys(keys, rules, f"{source}: {section}", data, from_file)
    out = _thaw(data)  # a plain, independent copy
    for section, rules in schema.items():
        for k, rule in rules.items():
            if isinstance(rule, Derived):
                out[section][k] = _thaw(rule.value(out))
    return out


def read_settings(path: str | Path, schema: Schema) -> dict[str, Any]:
    """Read the TOML settings file ``path`` and check it against ``schema`` (:func:`check_settings`).

    Raises
    ------
    SettingsError
        The file cannot be read, is not TOML, or breaks the schema (``path: section.key: reason``).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SettingsError(f"{path}: cannot read the settings file: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"{path}: not a valid TOML settings file: {exc}") from None
    return check_settings(data, schema, str(path), from_file=True)


# -- the planner's settings --------------------------------------------------------------------
_COUNT = Number(low=1, integer=True)
_HORIZON_BOUNDS = Table({"min": POSITIVE, "max": POSITIVE})
_JIT = Choice((False, True, "background", "cached"))
_YES_NO = Choice(("yes", "no"), optional=True)
_IPOPT_PUSH = Number(low=0.0, low_open=True, optional=True)

PLANNER_SCHEMA: Schema = {
    "grid": {"method": Choice(("hermite-simpson", "legendre-gauss-radau")),  # planner.problem.METHODS
             "intervals": Number(low=2, integer=True), "degree": Number(low=1, high=9, integer=True),
             "max_intervals": Number(low=2, integer=True)},
    "duration": {"capture": _HORIZON_BOUNDS, "align": POSITIVE, "retract": POSITIVE, "max": POSITIVE,
                 "min": POSITIVE, "min_phase": POSITIVE},
    "scaling": {k: POSITIVE for k in ("position", "angle", "velocity", "angular_velocity", "acceleration",
                                      "angular_acceleration", "torque", "force", "moment", "horizon",
                                      "objective", "base_angle", "angular_momentum")},
    "solver": {"backend": Text(), "warm_start_multipliers": Flag()},
    # Ipopt's own options, passed through; one left out takes Ipopt's default.
    "ipopt": {"tol": _IPOPT_PUSH, "acceptable_tol": _IPOPT_PUSH,
              "max_iter": Number(low=0, integer=True, optional=True), "mu_strategy": Text(optional=True),
              "linear_solver": Text(optional=True), "print_level": Number(low=0, high=12, integer=True, optional=True),
              "sb": _YES_NO, "mumps_permuting_scaling": Number(low=0, high=7, integer=True, optional=True),
              "mumps_scaling": Number(low=-2, high=77, integer=True, optional=True),
              "mumps_pivot_order": Number(low=0, high=7, integer=True, optional=True),
              "warm_start_init_point": _YES_NO, "warm_start_bound_push": _IPOPT_PUSH,
              "warm_start_bound_frac": Number(low=0.0, high=0.5, low_open=True, optional=True),
              "warm_start_slack_bound_push": _IPOPT_PUSH,
              "warm_start_slack_bound_frac": Number(low=0.0, high=0.5, low_open=True, optional=True),
              "warm_start_mult_bound_push": _IPOPT_PUSH},
    "verification": {"pose_tolerance": POSITIVE, "angle_tolerance": POSITIVE, "limit_tolerance": NON_NEGATIVE,
                     "integrator": Choice(("rk4", "cvodes")), "integrator_reltol": POSITIVE,
                     "integrator_abstol": POSITIVE, "check_points_per_interval": _COUNT,
                     "max_refinements": Number(low=0, integer=True), "refine_factor": Number(low=2, integer=True),
                     "open_loop_growth": Number(low=1.0)},
    "margins": {"limit": FRACTION, "torque": FRACTION, "torque_rate": FRACTION, "speed": FRACTION,
                "stroke": NON_NEGATIVE, "cone": NON_NEGATIVE, "singularity": FRACTION, "interface": FRACTION,
                "recovery_time": NON_NEGATIVE, "base": FRACTION},
    "request": {"max_bytes": _COUNT},
    "precheck": {"axial_room_slack": NON_NEGATIVE},
    "guess": {"stroke_use": Number(low=0.0, high=1.0, low_open=True), "toppra_waypoints": Number(low=2, integer=True),
              "toppra_slack": Number(low=1.0)},
    "refinement": {"share": Number(low=0.0, high=1.0, low_open=True)},
    "nlp": {"pitch_bound": Number(low=0.0, high=math.pi / 2, low_open=True, high_open=True),
            "path_at_midpoints": Flag(), "map": Choice(("serial", "unroll", "inline", "thread", "openmp")),
            "jit": _JIT, "jit_flags": Vector(Text()), "cache_dir": Text()},
    "simulation": {"substeps": _COUNT, "max_substeps": _COUNT, "error_fraction": Number(low=0.0, high=1.0, low_open=True),
                   "jit": _JIT},
    "vehicle": {"reference_mass": POSITIVE, "reference_inertia": Vector(POSITIVE, 3), "com": Vector(Number(), 3)},
    "default_case": {"closing_speed": NON_NEGATIVE, "lateral_offset": Vector(Number(), 2),
                     "lateral_speed": Vector(Number(), 2), "misalignment": Vector(Number(), 3),
                     "rates": Vector(Number(), 3), "payload_mass": NON_NEGATIVE},
    "infeasibility": {"active_tolerance": POSITIVE, "report": _COUNT},
    "objective": {"min_time_regularization": NON_NEGATIVE},
    "separation": {"rate_max": POSITIVE, "push_stroke": POSITIVE, "push": _HORIZON_BOUNDS, "stop": POSITIVE},
    "feedback": {"position": POSITIVE, "angle": POSITIVE, "velocity": POSITIVE, "angular_velocity": POSITIVE,
                 "torque": POSITIVE, "substep": POSITIVE, "control_rate": POSITIVE, "pole_per_cycle": POSITIVE},
    "store": {"plans": _COUNT},
    "replan": {"min_interval": FRACTION, "min_hold": POSITIVE},
    "library": {"position": POSITIVE, "angle": POSITIVE, "velocity": POSITIVE, "angular_velocity": POSITIVE,
                "mass": POSITIVE, "max_distance": POSITIVE},
    "faults": {"still_rate": POSITIVE, "lock_tolerance": POSITIVE,
               "rank_tolerance": Number(low=0.0, high=1.0, low_open=True, high_open=True)},
}
"""planner/settings.toml: every section and key the planner reads, and what each value must be."""


def _freeze(v: Any) -> Any:
    if isinstance(v, dict):
        return types.MappingProxyType({k: _freeze(x) for k, x in v.items()})
    if isinstance(v, list):
        return tuple(_freeze(x) for x in v)
    return v


def _thaw(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {k: _thaw(x) for k, x in v.items()}
    if isinstance(v, (tuple, list)):
        return [_thaw(x) for x in v]
    return v


class Settings(Mapping[str, Mapping[str, Any]]):
    """Read-only settings checked against a schema (sections of read-only mappings; lists become
    tuples).

    Parameters
    ----------
    data : mapping
        The sections, as parsed from TOML.
    source : str
        Where they come from (a file name), for messages.
    schema : Schema, optional
        What they must hold (default :data:`PLANNER_SCHEMA`).
    """

    __slots__ = ("_data", "source", "schema", "_hash")

    def __init__(self, data: Mapping[str, Any], source: str = "<dict>", schema: Schema | None = None):
        schema = PLANNER_SCHEMA if schema is None else schema
        checked = check_settings(data, schema, source)
        object.__setattr__(self, "_data", _freeze(checked))
        object.__setattr__(self, "source", source)
        object.__setattr__(self, "schema", schema)
        object.__setattr__(self, "_hash", hash(json.dumps(checked, sort_keys=True)))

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
        return (_restore, (self.to_dict(), self.source, self.schema))


def _restore(data: dict[str, Any], source: str, schema: Schema) -> Settings:
    """Unpickle: the values were checked when the object was made; derived ones are already set."""
    s = Settings.__new__(Settings)
    object.__setattr__(s, "_data", _freeze(data))
    object.__setattr__(s, "source", source)
    object.__setattr__(s, "schema", schema)
    object.__setattr__(s, "_hash", hash(json.dumps(data, sort_keys=True)))
    return s


def load_settings(path: str | Path = PLANNER_SETTINGS_FILE, schema: Schema | None = None) -> Settings:
    """Read and check a settings file into :class:`Settings` (default: planner/settings.toml
    against :data:`PLANNER_SCHEMA`).

    Raises
    ------
    SettingsError
        ``path: section.key: reason`` for an unknown, missing or impossible setting.
    """
    schema = PLANNER_SCHEMA if schema is None else schema
    return Settings(read_settings(path, schema), str(path), schema)


@functools.cache
def default_settings() -> Settings:
    """planner/settings.toml, loaded once per process."""
    return load_settings(PLANNER_SETTINGS_FILE)
