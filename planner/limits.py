"""The limits of the mechanism, one object each: the single registry :data:`LIMITS`.

Each :class:`Limit` owns its name, the request switch that enables it (``constraints`` of a
request: torque, torque_rate, speed, stroke, cone, singularity, interface), where it applies
(``"point"``: at the samples, a function of the state, the twist rate and the payload;
``"knot"``: on the torque decision values at the knots; ``"interval"``: on an interval's two knot
torques and its length), its size (1, or 6 for one per leg), its scaled symbolic expression and
bounds for the NLP (tightened by the margins), its numeric checks for the verification (the
reply's ``limit_violations`` / ``worst`` keys, against the parameter values themselves), its
infeasibility message, the parameters the reply's ``limits`` carries, and how to read the
reply's peak and plot it. The transcription, the verification, the reasons, the reply's
``limits`` and ``peaks`` and the plots all iterate over :data:`LIMITS`.

Margins. The NLP keeps every limit tightened by two amounts (settings ``[margins]``): ``limit``,
a fraction of the limit that covers the interpolation error between the points where the
constraint is imposed; and the limit's own loop back-off (the key :attr:`Limit.backoff`, in the
unit its ``bounds`` take: a fraction of the limit, metres of stroke, radians of cone), the room a
flight computer's corrections (tau - K e on top of the plan) need. ``bounds(p, m, b)`` and
``knot_bounds(p, m, b)`` take both; ``(p, 0, 0)`` gives the hard limit, which the verification
checks.

To add a limit: one :class:`Limit` in :data:`LIMITS` (the bound from a model parameter, the
expression scaled to order one without squaring a parameter, the numeric check in SI units, its
back-off key in ``[margins]`` of planner/settings.toml and ``planner.config.KNOWN``) and, if it
has a new switch, the switch in ``planner.problem.CONSTRAINTS`` and the request schema. A point
limit needs nothing else. A ``"knot"`` limit is a bound on the knot torques (``knot_bounds``,
variable bounds). An ``"interval"`` limit constrains each interval's two knot torques and its
length: its ``expression`` reads ``Q["u0"]``, ``Q["u1"]`` (N m, (6,)) and ``Q["h"]`` (s), e.g.
the torque rate (u1 - u0) / h / tau_dot_max within +-(1 - m - b) (the torque is linear on an
interval, so this is its exact rate); its check reads the sampled torques (``tau_rate``: the
rate of the torque linear between consecutive samples).

Failed drives (request ``faults``). A limit with ``drive`` set bounds a drive's command (the
torque and its rate): it scales per drive by ``Faults.limit_scale`` (a weak drive's
torque_scale; inf, no bound, for a drive that gives no command, whose torque is physics: zero,
the back-EMF's or the brake's reaction). The checks read that scale as ``S["drive_scale"]``
(6,) when the sampled quantities carry it, so a check's limit may be one per leg.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Mapping

import numpy as np

from models import Params

__all__ = ["Check", "Limit", "LIMITS", "POINT_LIMITS", "N_PATH", "path_layout", "path_expression",
           "path_bounds", "interval_limits", "interval_expression", "interval_bounds", "check", "table",
           "reply_limits", "reply_peaks", "limit_message", "knot_bound"]


@dataclasses.dataclass(frozen=True)
class Check:
    """One verified quantity of a limit (a key of the verification's ``limit_violations``).

    evaluate(S, p) -> (values (M,) or (M, 6) in ``unit``, limit value, relative excess of the
    same shape: > 0 where violated). ``below`` : the limit is a lower bound.
    """

    key: str
    label: str
    parameter: str
    unit: str
    evaluate: Callable[[Any, Params], tuple[np.ndarray, float, np.ndarray]]
    below: bool = False


@dataclasses.dataclass(frozen=True)
class Limit:
    """One limit of the mechanism (see the module docstring)."""

    name: str
    switch: str
    where: str  # "point" | "knot" | "interval"
    size: int
    checks: tuple[Check, ...]
    parameters: tuple[str, ...]
    message: Callable[[Params, float, int, float], str]
    expression: Callable[[Params, Mapping[str, Any]], Any] | None = None  # scaled, (size,)
    # Of the expression, for the interpolation margin m and the loop back-off b (module docstring).
    bounds: Callable[[Params, float, float], tuple[float, float]] | None = None
    knot_bounds: Callable[[Params, float, float], float] | None = None  # knot limits: |u| <= this
    backoff: str | None = None  # its loop back-off: a key of the settings' [margins]
    reply_array: str | None = None  # the reply array holding the quantity
    column: int | None = None  # its column there (None: every column, one per leg)
    peak: tuple[str, ...] | None = None  # where the reply's peaks carry its maximum
    drive: bool = False  # bounds a drive's command: scaled per drive under faults (module docstring)

    @property
    def per_leg(self) -> bool:
        return self.size == 6

    def margin(self, margins: Mapping[str, float]) -> tuple[float, float]:
        """(interpolation margin m, loop back-off b) of this limit from the settings' ``margins``."""
        return float(margins["limit"]), float(margins[self.backoff]) if self.backoff else 0.0


def _t(t: float) -> str:
    return f"at t = {t:.3f} s"


def _leg(j: int) -> str:
    return f" leg {j + 1}"


def _ratio(values: np.ndarray, limit: float) -> np.ndarray:
    return values / limit - 1


def _abs_check(key: str, label: str, param: str, unit: str, quantity: str, column: int | None = None,
               drive: bool = False) -> Check:
    def ev(S, p):
        v = np.abs(S[quantity] if column is None else S[quantity][:, column])
        lim = getattr(p, param)
        if drive and S.get("drive_scale") is not None:
            lim = lim * np.asarray(S["drive_scale"], float)  # one per leg (inf: no command)
        return v, lim, _ratio(v, lim)

    return Check(key, label, param, unit, ev)


def _interface(name: str, col: int, unit: str, label: str, squared: bool, force: bool) -> Limit:
    param = f"{name}_max"
    comp = (1, 2) if squared else 0

    def expr(p, Q):
        v = Q["force" if force else "moment"]
        lim = getattr(p, param)
        if squared:
            # Scale before squaring: lim ** 2 overflows for limits >= 1e155.
            return (v[comp[0]] / lim) ** 2 + (v[comp[1]] / lim) ** 2
        return v[comp] / lim

    def bounds(p, m, b):
        k = 1 - m - b
        return (-math.inf, k ** 2) if squared else (-k, k)

    def message(p, val, j, t):
        lim = getattr(p, param)
        value = math.sqrt(max(val, 0)) * lim if squared else val * lim
        return f"interface {name} load: {abs(value):.1f} {unit} ({param} = {lim:.0f} {unit}) {_t(t)}"

    return Limit(name, "interface", "point", 1, (_abs_check(name, label, param, unit, "interface", col),), (param,),
                 message, expr, bounds, reply_array="interface_load", column=col, peak=("interface", name),
                 backoff="interface")


def _stroke_message(p, val, j, t):
    return f"leg length stroke:{_leg(j)} {val:.4f} m outside [{p.L_min}, {p.L_max}] m {_t(t)}"


def _cone_message(where: str):
    def message(p, val, j, t):
        return (f"Hooke joint cone at the {where}:{_leg(j)} {math.degrees(math.acos(min(1, max(-1, val)))):.2f} deg "
                f"(cone = {math.degrees(p.cone):.2f} deg) {_t(t)}")
    return message


def _cone(where: str) -> Limit:
    key = f"cone_{where}"

    def ev(S, p):
        v = S[key]
        return v, p.cone, _ratio(v, p.cone)

    return Limit(key, "cone", "point", 6, (Check(key, f"Hooke joint cone at the {where}", "cone", "rad", ev),),
                 ("cone",), _cone_message(where), lambda p, Q: Q[f"cos_{where}"],
                 lambda p, m, b: (math.cos(max(p.cone * (1 - m) - b, 0.0)), math.inf), backoff="cone")


def _stroke_min(S, p):
    return S["L"], p.L_min, (p.L_min - S["L"]) / p.L_min


def _stroke_max(S, p):
    return S["L"], p.L_max, (S["L"] - p.L_max) / p.L_max


def _singularity(S, p):
    return S["det"], p.singularity_margin, (p.singularity_margin - S["det"]) / p.singularity_margin


LIMITS: tuple[Limit, ...] = (
    Limit("torque", "torque", "knot", 6, (_abs_check("torque", "torque limit", "tau_max", "N m", "tau", drive=True),),
          ("tau_max",),
          lambda p, val, j, t: f"torque limit:{_leg(j)} at {val:+.3f} N m (tau_max = {p.tau_max} N m) {_t(t)}",
          knot_bounds=lambda p, m, b: p.tau_max * (1 - m - b), reply_array="tau", peak=("tau",), backoff="torque",
          drive=True),
    Limit("torque_rate", "torque_rate", "interval", 6,
          (_abs_check("torque_rate", "torque rate limit", "tau_dot_max", "N m/s", "tau_rate", drive=True),),
          ("tau_dot_max",),
          lambda p, val, j, t: (f"torque rate limit:{_leg(j)} {val * p.tau_dot_max:+.2f} N m/s "
                                f"(tau_dot_max = {p.tau_dot_max} N m/s) {_t(t)}"),
          lambda p, Q: (Q["u1"] - Q["u0"]) / Q["h"] / p.tau_dot_max, lambda p, m, b: (-(1 - m - b), 1 - m - b),
          backoff="torque_rate", drive=True),
    Limit("speed", "speed", "point", 6,
          (_abs_check("speed", "input-link speed limit", "alpha_dot_max", "rad/s", "alpha_dot"),), ("alpha_dot_max",),
          lambda p, val, j, t: (f"input-link speed limit:{_leg(j)} {val * p.alpha_dot_max:.2f} rad/s "
                                f"(alpha_dot_max = {p.alpha_dot_max}) {_t(t)}"),
          lambda p, Q: Q["alpha_dot"] / p.alpha_dot_max, lambda p, m, b: (-(1 - m - b), 1 - m - b),
          reply_array="alpha_dot", peak=("alpha_dot",), backoff="speed"),
    Limit("stroke", "stroke", "point", 6,
          (Check("stroke_min", "leg length stroke", "L_min", "m", _stroke_min, below=True),
           Check("stroke_max", "leg length stroke", "L_max", "m", _stroke_max)),
          ("L_min", "L_max"), _stroke_message, lambda p, Q: Q["L"],
          lambda p, m, b: (p.L_min + m * (p.L_max - p.L_min) + b, p.L_max - m * (p.L_max - p.L_min) - b),
          reply_array="leg_length", backoff="stroke"),
    _cone("base"),
    _cone("ring"),
    Limit("singularity", "singularity", "point", 1,
          (Check("singularity", "singularity keep-out (det ratio)", "singularity_margin", "", _singularity, below=True),),
          ("singularity_margin",),
          lambda p, val, j, t: (f"singularity keep-out: det ratio {val:.3f} "
                                f"(singularity_margin = {p.singularity_margin}) {_t(t)}"),
          lambda p, Q: Q["det"], lambda p, m, b: (p.singularity_margin * (1 + m) + b, math.inf),
          backoff="singularity"),
    _interface("axial", 0, "N", "interface axial load", squared=False, force=True),
    _interface("lateral", 1, "N", "interface lateral load", squared=True, force=True),
    _interface("bending", 2, "N m", "interface bending moment", squared=True, force=False),
    _interface("torsion", 3, "N m", "interface torsion moment", squared=False, force=False),
)

POINT_LIMITS = tuple(lim for lim in LIMITS if lim.where == "point")
N_PATH = sum(lim.size for lim in POINT_LIMITS)
_CHECKS = {c.key: (lim, c) for lim in LIMITS for c in lim.checks}


def path_layout() -> dict[str, slice]:
    """Slices of the path vector (the point limits at one point) per limit name."""
    out, i = {}, 0
    for lim in POINT_LIMITS:
        out[lim.name] = slice(i, i + lim.size)
        i += lim.size
    return out


def path_expression(p: Params, Q: Mapping[str, Any]):
    """The scaled point limits, stacked (N_PATH,), from the symbolic point quantities ``Q``."""
    import casadi as ca

    return ca.vertcat(*[lim.expression(p, Q) for lim in POINT_LIMITS])


def path_bounds(p: Params, enabled: frozenset[str], margins: Mapping[str, float] | None
                ) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (N_PATH,) of the scaled point limits at one point, tightened by the settings'
    ``margins`` (None: the hard limits); the limits whose switch is not in ``enabled`` are free."""
    lb, ub = np.full(N_PATH, -math.inf), np.full(N_PATH, math.inf)
    for lim, sl in zip(POINT_LIMITS, path_layout().values()):
        if lim.switch in enabled:
            lb[sl], ub[sl] = lim.bounds(p, *(lim.margin(margins) if margins is not None else (0.0, 0.0)))
    return lb, ub


def knot_bound(p: Params, enabled: frozenset[str], margins: Mapping[str, float] | None) -> float:
    """|u| <= this on every knot torque [N m]: the tightest enabled knot limit under the settings'
    ``margins`` (None: the hard limits); inf when none is enabled."""
    out = math.inf
    for lim in LIMITS:
        if lim.where == "knot" and lim.switch in enabled:
            out = min(out, lim.knot_bounds(p, *(lim.margin(margins) if margins is not None else (0.0, 0.0))))
    return out


def interval_limits() -> tuple[Limit, ...]:
    """The limits imposed per interval, in registry order."""
    return tuple(lim for lim in LIMITS if lim.where == "interval")


def interval_expression(p: Params, Q: Mapping[str, Any]):
    """The scaled interval limits of one interval, stacked, from its knot torques and length ``Q``."""
    import casadi as ca

    return ca.vertcat(*[lim.expression(p, Q) for lim in interval_limits()])


def interval_bounds(p: Params, enabled: frozenset[str], margins: Mapping[str, float],
                    drive_scale: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the scaled interval limits of one interval, tightened by the settings'
    ``margins`` (free when switched off); a drive limit's scaled by ``drive_scale`` (6,), one
    factor per drive (``Faults.limit_scale``; None: 1)."""
    lims = interval_limits()
    n = sum(lim.size for lim in lims)
    lb, ub = np.full(n, -math.inf), np.full(n, math.inf)
    i = 0
    for lim in lims:
        if lim.switch in enabled:
            lo, hi = lim.bounds(p, *lim.margin(margins))
            k = np.asarray(drive_scale, float) if lim.drive and drive_scale is not None else 1.0
            lb[i:i + lim.size], ub[i:i + lim.size] = lo * k, hi * k
        i += lim.size
    return lb, ub


def check(S: Mapping[str, np.ndarray], p: Params, enabled: frozenset[str], t: np.ndarray | None = None
          ) -> tuple[dict[str, float], dict[str, dict[str, Any]]]:
    """Relative violations (0 where a check holds) and worst points of every enabled check, on
    sampled quantities ``S`` (a mapping that computes what a check reads on demand)."""
    viol: dict[str, float] = {}
    worst: dict[str, dict[str, Any]] = {}
    for lim in LIMITS:
        if lim.switch not in enabled:
            continue
        for c in lim.checks:
            values, limit, rel = c.evaluate(S, p)
            idx = np.unravel_index(int(np.argmax(rel)), rel.shape)
            viol[c.key] = float(max(0.0, rel[idx]))
            if np.ndim(limit):  # one per leg
                limit = np.asarray(limit)[idx[-1]]
            worst[c.key] = {"value": float(values[idx]), "limit": float(limit),
                            "leg": int(idx[1]) + 1 if rel.ndim == 2 else None,
                            "t": None if t is None else float(t[idx[0]])}
    return viol, worst


def limit_message(key: str, worst: Mapping[str, Any], where: str) -> str:
    """A check's violation in words: '<label>: [leg j] <value> <unit> against <param> = <limit> <where>'."""
    _, c = _CHECKS[key]
    leg = f" leg {worst['leg']}" if worst.get("leg") else ""
    return (f"{c.label}:{leg} {worst['value']:.4g} {c.unit} against {c.parameter} = {worst['limit']:.4g} {c.unit} "
            f"{where}").replace("  ", " ").strip()


def table() -> list[dict[str, Any]]:
    """Every check as plain data, for summaries: key, label, unit, parameter (of the reply's
    ``limits``), switch (of the request's ``constraints``), below (the limit is a floor), peak
    (the keys leading to its maximum in the reply's ``peaks``, or None; a per-leg peak is a
    list of 6), and the reply array and column the peak is the maximum |value| of (column None:
    every column, one per leg)."""
    return [{"key": c.key, "label": c.label, "unit": c.unit, "parameter": c.parameter, "switch": lim.switch,
             "below": c.below, "peak": None if lim.peak is None else list(lim.peak),
             "array": lim.reply_array, "column": lim.column} for lim in LIMITS for c in lim.checks]


def reply_limits(p: Params) -> dict[str, float]:
    """The reply's ``limits``: every limit's parameter values."""
    return {name: float(getattr(p, name)) for lim in LIMITS for name in lim.parameters}


def reply_peaks(arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The reply's ``peaks``: max |value| of each limit that has one, per leg or one number."""
    out: dict[str, Any] = {}
    for lim in LIMITS:
        if lim.peak is None:
            continue
        a = np.abs(np.asarray(arrays[lim.reply_array]))
        node = out
        for k in lim.peak[:-1]:
            node = node.setdefault(k, {})
        node[lim.peak[-1]] = np.max(a, axis=0).tolist() if lim.column is None else float(np.max(a[:, lim.column]))
    return out
