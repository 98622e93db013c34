"""Parameters of the docking manipulator: one frozen, validated object loaded from a file.

The names are those of the model conventions (models/MODEL.md) and of the request's ``model``
field. Bad values are refused at load with :class:`ParameterError` (a ``ValueError``) naming the
parameter, the value and the reason. When a check fails on a parameter that the overrides did
not set (e.g. a smaller ``cone`` puts the home pose outside the workspace), the error names the
override that makes it fail, not the parameter the check is about.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import tomllib
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["Params", "ParameterError", "DEFAULT_FILE", "load", "default", "describe", "parameter_table"]

log = logging.getLogger(__name__)

DEFAULT_FILE = Path(__file__).with_name("default.toml")


class ParameterError(ValueError):
    """A parameter is unknown, of the wrong type or shape, or physically impossible.

    ``name`` is the parameter's name (the dotted request path is ``model.<name>``); ``reason``
    the message without it; ``inputs`` the parameters the failed check reads (``(name,)`` for a
    check of one value).
    """

    def __init__(self, name: str, message: str, inputs: tuple[str, ...] = ()):
        super().__init__(f"{name}: {message}")
        self.name = name
        self.reason = message
        self.inputs = tuple(inputs) or (name,)


# Longest text of a refused value quoted in a message; longer ones are cut (a message names the
# value, it does not echo a request back). assumed.
_SHOWN_CHARS = 80


def describe(value: Any) -> str:
    """A short text of a user's value for a message: its repr, cut at 80 characters; an integer
    too long for ``repr`` (Python refuses int-to-text past 4300 digits) by its digit count."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an integer of about {int(value.bit_length() * math.log10(2)) + 1} digits"
    try:
        text = repr(value)
    except (ValueError, RecursionError):
        size = f" of {len(value)} items" if isinstance(value, (list, tuple, dict)) else ""
        return f"a {type(value).__name__}{size} too large to show"
    return text if len(text) <= _SHOWN_CHARS else text[:_SHOWN_CHARS - 3] + "..."


_VECTOR6 = ("beta", "rho")
_VECTOR3 = ("I_r", "g")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Params:
    """Model parameters, SI units, angles in radians (see models/default.toml for sources)."""

    r_b: float
    """Base Hooke joint circle radius [m]."""
    r_r: float
    """Ring Hooke joint circle radius [m]."""
    beta: tuple[float, ...]
    """Base joint angles of legs 1..6 [rad], shape (6,)."""
    rho: tuple[float, ...]
    """Ring joint angles of legs 1..6 [rad], shape (6,)."""
    h_0: float
    """Home extension: ring centre at (h_0, 0, 0) when alpha = 0 [m]."""
    x_retracted: float
    """Retracted pose (x_retracted, 0, 0, 0, 0, 0) [m]."""
    lead: float
    """Nut travel per turn of the input link [m]."""
    J_in: float
    """Input-link inertia about its axis, rotor and screw reflected [kg m^2]."""
    tau_max: float
    """Input-link torque limit [N m]."""
    tau_dot_max: float
    """Input-link torque rate limit (drive current slew) [N m/s]."""
    alpha_dot_max: float
    """Input-link speed limit [rad/s]."""
    L_min: float
    """Leg length lower stop [m]."""
    L_max: float
    """Leg length upper stop [m]."""
    cone: float
    """Hooke joint cone: max angle between a leg and the x axis at either joint [rad]."""
    m_r: float
    """Ring mass [kg]."""
    I_r: tuple[float, float, float]
    """Ring principal inertia about its centre, R axes [kg m^2]."""
    axial_max: float
    """Interface axial force limit [N]."""
    lateral_max: float
    """Interface lateral force limit [N]."""
    bending_max: float
    """Interface bending moment limit [N m]."""
    torsion_max: float
    """Interface torsion moment limit [N m]."""
    g: tuple[float, float, float]
    """Gravity in B [m/s^2]; zero in orbit."""
    singularity_margin: float
    """Keep-out: det(A) / det(A at home) may not fall below this [1]."""
    drive_damping: float
    """Back-EMF damping of a shorted drive at the input link, tau = -c alpha_dot [N m s/rad]."""
    brake_torque: float
    """Holding torque of a locked drive's brake at the input link [N m]."""

    def __post_init__(self) -> None:
        _validate(self)

    # -- derived quantities -------------------------------------------------------------
    @property
    def lam(self) -> float:
        """Transmission ratio lambda = lead / (2 pi) [m/rad]."""
        return self.lead / (2.0 * math.pi)

    @property
    def q_home(self) -> np.ndarray:
        """Home pose, shape (6,)."""
        return np.array([self.h_0, 0, 0, 0, 0, 0], dtype=float)

    @property
    def q_retracted(self) -> np.ndarray:
        """Retracted pose, shape (6,)."""
        return np.array([self.x_retracted, 0, 0, 0, 0, 0], dtype=float)

    def base_points(self) -> np.ndarray:
        """a_i in B, shape (6, 3) [m]."""
        b = np.asarray(self.beta)
        return np.stack([np.zeros(6), self.r_b * np.cos(b), self.r_b * np.sin(b)], axis=1)

    def ring_points(self) -> np.ndarray:
        """b_i in R, shape (6, 3) [m]."""
        r = np.asarray(self.rho)
        return np.stack([np.zeros(6), self.r_r * np.cos(r), self.r_r * np.sin(r)], axis=1)

    def home_leg_lengths(self) -> np.ndarray:
        """L0_i, shape (6,) [m]."""
        l = self.q_home[:3] + self.ring_points() - self.base_points()
        return np.linalg.norm(l, axis=1)

    # -- conversions --------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain data by the names of models/MODEL.md (lists for vectors)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the parameters (first 16 hex digits)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def replace(self, overrides: Mapping[str, Any] | None) -> "Params":
        """A copy with ``overrides`` (same names) applied and validated."""
        if not overrides:
            return self
        if not isinstance(overrides, Mapping):
            raise ParameterError("model", f"must be an object of parameter overrides, got {type(overrides).__name__}")
        data = self.to_dict()
        for name, value in overrides.items():
            if name not in data:
                raise ParameterError(describe(name) if not isinstance(name, str) else name,
                                     f"unknown parameter (known: {', '.join(sorted(data))})")
            data[name] = value
        try:
            return from_dict(data)
        except ParameterError as exc:
            raise _blame(exc, list(overrides)) from None


def _blame(exc: ParameterError, given: list[str]) -> ParameterError:
    """``exc`` named after the override(s) that make it fail: its own parameter when overridden,
    else the first override the failed check reads (or the only override given); the message
    names every override given that the check reads."""
    base = exc.name.split("[", 1)[0]
    involved = [n for n in given if n in exc.inputs]
    if base in given:
        name = exc.name
    elif involved:
        name = involved[0]
    elif len(given) == 1:
        name, involved = given[0], given
    else:
        return exc
    if name == exc.name and len(involved) <= 1:
        return exc
    together = f"the overrides {', '.join(involved)} together"
    if name == exc.name:
        return ParameterError(name, f"{exc.reason} (with {together})", exc.inputs)
    by = "this value" if len(involved) == 1 else together
    return ParameterError(name, f"with {by} the check of {exc.name} fails: {exc.reason}", exc.inputs)


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(name, f"must be a number, got {describe(value)}")
    try:
        v = float(value)
    except OverflowError:
        raise ParameterError(name, f"must be finite, got {describe(value)} (beyond the float range)") from None
    if not math.isfinite(v):
        raise ParameterError(name, f"must be finite, got {value!r}")
    return v


def _vector(name: str, value: Any, n: int) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ParameterError(name, f"must be a list of {n} numbers, got {describe(value)}")
    return tuple(_number(f"{name}[{i}]", v) for i, v in enumerate(value))


def from_dict(data: Mapping[str, Any]) -> Params:
    """Build :class:`Params` from plain data, checking names, types and shapes."""
    names = {f.name for f in dataclasses.fields(Params)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ParameterError(unknown[0], f"unknown parameter (known: {', '.join(sorted(names))})")
    missing = sorted(names - set(data))
    if missing:
        raise ParameterError(missing[0], "missing from the parameter file")
    kw: dict[str, Any] = {}
    for name in names:
        if name in _VECTOR6:
            kw[name] = _vector(name, data[name], 6)
        elif name in _VECTOR3:
            kw[name] = _vector(name, data[name], 3)
        else:
            kw[name] = _number(name, data[name])
    return Params(**kw)


# The parameters the coaxial workspace check of a pose reads (besides the pose's own).
_GEOMETRY = ("r_b", "r_r", "beta", "rho", "L_min", "L_max", "cone")


def _validate(p: Params) -> None:
    for name in ("r_b", "r_r", "h_0", "x_retracted", "lead", "J_in", "tau_max", "tau_dot_max", "alpha_dot_max",
                 "L_min", "L_max", "m_r", "axial_max", "lateral_max", "bending_max", "torsion_max",
                 "drive_damping", "brake_torque"):
        v = getattr(p, name)
        if not v > 0:
            raise ParameterError(name, f"must be positive, got {v!r}")
    if not 0 < p.cone < math.pi / 2:
        raise ParameterError("cone", f"must be in (0, pi/2) rad, got {p.cone!r}")
    if not 0 < p.singularity_margin < 1:
        raise ParameterError("singularity_margin", f"must be in (0, 1), got {p.singularity_margin!r}")
    if p.L_min >= p.L_max:
        raise ParameterError("L_min", f"must be below L_max ({p.L_max!r}), got {p.L_min!r}", ("L_min", "L_max"))
    check_inertia("I_r", np.diag(p.I_r))
    if p.x_retracted >= p.h_0:
        raise ParameterError("x_retracted", f"must be below h_0 ({p.h_0!r}), got {p.x_retracted!r}",
                             ("x_retracted", "h_0"))
    _check_pose_in_workspace(p, "h_0", p.h_0, "home")
    L0 = p.home_leg_lengths()
    u = (p.q_home[:3] + p.ring_points() - p.base_points()) / L0[:, None]
    A = np.hstack([u, np.cross(p.ring_points(), u)])
    try:
        s = np.linalg.svd(A, compute_uv=False) if np.all(np.isfinite(A)) else None
    except np.linalg.LinAlgError:
        s = None
    if s is None:
        raise ParameterError("rho", "the leg matrix at home is not finite (degenerate geometry); check r_b, r_r, "
                                    "beta and rho", ("r_b", "r_r", "beta", "rho", "h_0"))
    if s[-1] < 1e-6 * s[0]:
        raise ParameterError("rho", f"the geometry is singular at home (singular values of the leg "
                                    f"matrix {np.array2string(s, precision=3)}); check beta and rho",
                             ("r_b", "r_r", "beta", "rho", "h_0"))
    _check_pose_in_workspace(p, "x_retracted", p.x_retracted, "retracted")


def _check_pose_in_workspace(p: Params, name: str, x: float, what: str) -> None:
    """The coaxial pose (x, 0, 0, 0, 0, 0) must lie inside the stroke and the cone."""
    l = np.array([x, 0.0, 0.0]) + p.ring_points() - p.base_points()
    Ls = np.linalg.norm(l, axis=1)
    for i, L in enumerate(Ls):
        if not p.L_min <= L <= p.L_max:
            raise ParameterError(name, f"{what} leg {i + 1} length {L:.4f} m is outside the stroke "
                                       f"[{p.L_min}, {p.L_max}] m", (name, *_GEOMETRY))
    angles = np.arccos(np.clip(l[:, 0] / Ls, -1, 1))
    for i, a in enumerate(angles):
        if a > p.cone:
            raise ParameterError(name, f"{what} leg {i + 1} makes {math.degrees(a):.2f} deg with the x "
                                       f"axis, beyond the cone {math.degrees(p.cone):.2f} deg", (name, *_GEOMETRY))


def check_inertia(name: str, inertia: np.ndarray) -> None:
    """Refuse an inertia (3x3, kg m^2) that is not symmetric, positive or physical."""
    I = np.asarray(inertia, dtype=float)
    if I.shape != (3, 3) or not np.all(np.isfinite(I)):
        raise ParameterError(name, f"must be 3 finite principal moments or a 3x3 matrix, got {describe(inertia)}")
    if not np.allclose(I, I.T, rtol=1e-9, atol=1e-12 * max(1.0, float(np.abs(I).max()))):
        raise ParameterError(name, "inertia matrix must be symmetric")
    ev = np.linalg.eigvalsh(I)
    if ev[0] <= 0:
        raise ParameterError(name, f"principal moments must be positive, got {ev.tolist()}")
    e = ev / ev[2]  # relative to the largest: no overflow for moments near the float range
    if e[0] + e[1] < 1.0 - 1e-9 * e.sum():
        raise ParameterError(name, f"principal moments {ev.tolist()} break the triangle inequality "
                                   f"(I1 + I2 >= I3 for any rigid body)")


def load(path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> Params:
    """Load a parameter file (TOML, entries ``[name] value = ...``) and apply ``overrides``."""
    path = Path(path) if path is not None else DEFAULT_FILE
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(str(path), f"not a valid TOML parameter file: {exc}") from None
    data: dict[str, Any] = {}
    for name, entry in raw.items():
        if not isinstance(entry, dict) or "value" not in entry:
            raise ParameterError(name, "each entry needs a table with a 'value' (and 'unit', 'source')")
        if "source" not in entry:
            raise ParameterError(name, "each entry needs its 'source' (or 'assumed')")
        data[name] = entry["value"]
    p = from_dict(data)
    return p.replace(overrides)


# What a parameter file says of each parameter besides its value.
_NOTES = ("unit", "description", "source")


def parameter_table(path: str | Path | None = None) -> dict[str, dict[str, str]]:
    """What the parameter file says of each parameter besides its value: ``{name: {"unit",
    "description", "source"}}`` for every parameter, in the order of :class:`Params`' fields; what
    the file leaves out is taken from models/default.toml, which has them all.

    Raises
    ------
    ParameterError
        The file is not valid TOML (named by its path).
    OSError
        The file cannot be read.
    """
    def notes(file: Path) -> dict[str, dict[str, str]]:
        try:
            raw = tomllib.loads(file.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError(str(file), f"not a valid TOML parameter file: {exc}") from None
        return {k: {n: str(v[n]) for n in _NOTES if n in v} for k, v in raw.items() if isinstance(v, dict)}

    table = notes(DEFAULT_FILE)
    if path is not None and Path(path) != DEFAULT_FILE:
        for name, own in notes(Path(path)).items():
            table[name] = {**table.get(name, {}), **own}
    names = [f.name for f in dataclasses.fields(Params)]
    return {name: {n: table.get(name, {}).get(n, "") for n in _NOTES} for name in names}


_DEFAULT: Params | None = None


def default() -> Params:
    """The default parameters (models/default.toml), loaded once."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = load()
    return _DEFAULT
