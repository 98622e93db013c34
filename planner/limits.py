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
``limits`` and ``peaks``, the plots and the flags of the model commands (:func:`within_limits`)
all iterate over :data:`LIMITS`.

Margins. The NLP keeps every limit tightened by two amounts (settings ``[margins]``): ``limit``,
a fraction of the limit that covers the interpolation error between the points where the
constraint is imposed; and the limit's own loop back-off (the key :attr:`Limit.backoff`, in the
unit its ``bounds`` take: a fraction of the limit, metres of stroke, radians of cone), the room a
flight computer's corrections (tau - K e on top of the plan) need. ``bounds(p, m, b)`` and
``knot_bounds(p, m, b)`` take both; ``(p, 0, 0)`` gives the hard limit, which the verification
checks.

To add a limit: one :class:`Limit` in :data:`LIMITS` (the bound from a model parameter, the
expression scaled to order one without squaring a parameter, the numeric check in SI units, its
back-off key in ``[margins]`` of planner/settings.toml and ``planner.config.PLANNER_SCHEMA``) and, if it
has a new switch, the switch in ``planner.problem.CONSTRAINTS`` and the request schema. A point
limit needs nothing else. A ``"knot"`` limit is a bound on the knot torques (``knot_bounds``,
variable bounds). An ``"interval"`` limit constrains each interval's two knot torques and its
length: its ``expression`` reads ``Q["u0"]``, ``Q["u1"]`` (N m, (6,)) and ``Q["h"]`` (s), e.g.
the torque rate (u1 - u0) / h / tau_dot_max within +-(1 - m - b) (the torque is linear on an
interval, so this is its exact rate); its check reads the sampled torques (``tau_rate``: the
rate of the torque linear between consecutive samples).

The active vehicle's limits. With a floating base (a request's ``base``) the vehicle carrying the
mechanism turns in reaction to the legs; what its attitude control can absorb is two more
limits, :data:`BASE_LIMITS` (``where`` ``"base"``): its angular rate |Omega| and its attitude
change over the plan (the angle of R_IB). Their values are fields of the request's ``base``
(``rate_max``, ``angle_max``: :class:`models.Base`), not model parameters, and a limit is on
exactly when its field is given: an off limit has no row in the NLP. They are kept out of
:data:`LIMITS` (whose limits are the model's, switched by ``constraints``), and take the
:class:`~models.Base` where the mechanism's limits take the :class:`~models.Params`: their
``bounds(base, m, b)``, ``checks[..].evaluate(S, base)`` and ``message(base, ...)``. Their NLP
expressions read the point quantities ``Q["Omega"]`` (B's angular velocity, (3,) in B axes
[rad/s]), ``Q["R_IB"]`` (B's attitude in I, (3, 3)) and the limit values as NLP parameters
``Q["rate_max"]``, ``Q["angle_max"]`` (so that a new value is a new bound, not a new NLP).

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
           "path_bounds", "interval_limits", "interval_expression", "interval_bounds", "check", "within_limits",
           "table", "reply_limits", "peaks_from_arrays", "limit_message", "knot_bound",
           "BASE_LIMITS", "base_limits_on", "base_path_expression", "base_path_bounds", "base_check", "attitude_change"]


@dataclasses.dataclass(frozen=True)
class Check:
    """One verified quantity of a limit (a key of the verification's ``limit_violations``).

    evaluate(S, p) -> (values (M,) or (M, 6) in ``unit``, limit value, relative excess of the
    same shape: > 0 where violated). ``below`` : the limit is a lower bound. ``symbol`` : the
    checked value as a violation's line names it (e.g. ``|tau|``; empty where its flag says it).
    """

    key: str
    label: str
    parameter: str
    unit: str
    evaluate: Callable[[Any, Params], tuple[np.ndarray, float, np.ndarray]]
    below: bool = False
    symbol: str = ""


@dataclasses.dataclass(frozen=True)
class Limit:
    """One limit of the mechanism (see the module docstring)."""

    name: str
    switch: str
    where: str  # "point" | "knot" | "interval" | "base" (the active vehicle's: BASE_LIMITS)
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
               symbol: str = "", drive: bool = False) -> Check:
    def ev(S, p):
        v = np.abs(S[quantity] if column is None else S[quantity][:, column])
        lim = getattr(p, param)
        if drive and S.get("drive_scale") is not None:
            lim = lim * np.asarray(S["drive_scale"], float)  # one per leg (inf: no command)
        return v, lim, _ratio(v, lim)

    return Check(key, label, param, unit, ev, symbol=symbol)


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

    return Limit(key, "cone", "point", 6, (Check(key, f"Hooke joint cone at the {where}", "cone", "rad", ev,
                                                 symbol=f"joint angle at the {where}"),),
                 ("cone",), _cone_message(where), lambda p, Q: Q[f"cos_{where}"],
                 lambda p, m, b: (math.cos(max(p.cone * (1 - m) - b, 0.0)), math.inf), backoff="cone")


def _stroke_min(S, p):
    return S["L"], p.L_min, (p.L_min - S["L"]) / p.L_min


def _stroke_max(S, p):
    return S["L"], p.L_max, (S["L"] - p.L_max) / p.L_max


def _singularity(S, p):
    return S["det"], p.singularity_margin, (p.singularity_margin - S["det"]) / p.singularity_margin


LIMITS: tuple[Limit, ...] = (
    Limit("torque", "torque", "knot", 6, (_abs_check("torque", "torque limit", "tau_max", "N m", "tau",
                                                     symbol="|tau|", drive=True),),
          ("tau_max",),
          lambda p, val, j, t: f"torque limit:{_leg(j)} at {val:+.3f} N m (tau_max = {p.tau_max} N m) {_t(t)}",
          knot_bounds=lambda p, m, b: p.tau_max * (1 - m - b), reply_array="tau", peak=("tau",), backoff="torque",
          drive=True),
    Limit("torque_rate", "torque_rate", "interval", 6,
          (_abs_check("torque_rate", "torque rate limit", "tau_dot_max", "N m/s", "tau_rate", symbol="|d tau/dt|",
                      drive=True),),
          ("tau_dot_max",),
          lambda p, val, j, t: (f"torque rate limit:{_leg(j)} {val * p.tau_dot_max:+.2f} N m/s "
                                f"(tau_dot_max = {p.tau_dot_max} N m/s) {_t(t)}"),
          lambda p, Q: (Q["u1"] - Q["u0"]) / Q["h"] / p.tau_dot_max, lambda p, m, b: (-(1 - m - b), 1 - m - b),
          backoff="torque_rate", drive=True),
    Limit("speed", "speed", "point", 6,
          (_abs_check("speed", "input-link speed limit", "alpha_dot_max", "rad/s", "alpha_dot", symbol="|alpha_dot|"),),
          ("alpha_dot_max",),
          lambda p, val, j, t: (f"input-link speed limit:{_leg(j)} {val * p.alpha_dot_max:.2f} rad/s "
                                f"(alpha_dot_max = {p.alpha_dot_max}) {_t(t)}"),
          lambda p, Q: Q["alpha_dot"] / p.alpha_dot_max, lambda p, m, b: (-(1 - m - b), 1 - m - b),
          reply_array="alpha_dot", peak=("alpha_dot",), backoff="speed"),
    Limit("stroke", "stroke", "point", 6,
          (Check("stroke_min", "leg length stroke", "L_min", "m", _stroke_min, below=True, symbol="length"),
           Check("stroke_max", "leg length stroke", "L_max", "m", _stroke_max, symbol="length")),
          ("L_min", "L_max"), _stroke_message, lambda p, Q: Q["L"],
          lambda p, m, b: (p.L_min + m * (p.L_max - p.L_min) + b, p.L_max - m * (p.L_max - p.L_min) - b),
          reply_array="leg_length", backoff="stroke"),
    _cone("base"),
    _cone("ring"),
    Limit("singularity", "singularity", "point", 1,
          (Check("singularity", "singularity keep-out (det ratio)", "singularity_margin", "", _singularity, below=True,
                 symbol="det(A)/det(A at home)"),),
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


def attitude_change(angles: np.ndarray) -> np.ndarray:
    """The angle [rad] (N,) of the rotations Rz(phi) Ry(theta) Rx(psi) of angles (N, 3) [rad]:
    2 acos |w|, w the scalar part of each one's quaternion (accurate at small angles too)."""
    h = 0.5 * np.asarray(angles, float)
    c, s = np.cos(h), np.sin(h)
    w = c[:, 0] * c[:, 1] * c[:, 2] + s[:, 0] * s[:, 1] * s[:, 2]
    v = np.stack([s[:, 0] * c[:, 1] * c[:, 2] - c[:, 0] * s[:, 1] * s[:, 2],
                  c[:, 0] * s[:, 1] * c[:, 2] + s[:, 0] * c[:, 1] * s[:, 2],
                  c[:, 0] * c[:, 1] * s[:, 2] - s[:, 0] * s[:, 1] * c[:, 2]], axis=1)
    return 2.0 * np.arctan2(np.linalg.norm(v, axis=1), np.abs(w))


# -- the active vehicle's limits (a floating base) ------------------------------------------------
def _base_rate(S, base):
    v = S["base_rate"]
    return v, base.rate_max, _ratio(v, base.rate_max)


def _base_angle(S, base):
    v = S["base_angle"]
    return v, base.angle_max, _ratio(v, base.angle_max)


def _base_rate_expression(b, Q):
    """(|Omega| / rate_max)^2, the rate limit's value as a parameter (scaled before squaring)."""
    import casadi as ca

    r = Q["Omega"] / Q["rate_max"]
    return ca.dot(r, r)


def _base_angle_expression(b, Q):
    """sin^2(angle / 2) / sin^2(angle_max / 2) with the attitude change's angle from the trace:
    3 - tr R_IB = 4 sin^2(angle / 2) (a smooth function of the attitude, no arccos)."""
    import casadi as ca

    return (3.0 - ca.trace(Q["R_IB"])) / (4.0 * ca.sin(0.5 * Q["angle_max"]) ** 2)


def _base_angle_bounds(b, m, bo):
    k = max(1.0 - m - bo, 0.0)
    return -math.inf, (math.sin(0.5 * k * b.angle_max) / math.sin(0.5 * b.angle_max)) ** 2


BASE_LIMITS: tuple[Limit, ...] = (
    Limit("base_rate", "base", "base", 1,
          (Check("base_rate", "active vehicle's angular rate", "base.rate_max", "rad/s", _base_rate),), ("rate_max",),
          lambda b, val, j, t: (f"active vehicle's angular rate: {math.sqrt(max(val, 0.0)) * b.rate_max:.4g} rad/s "
                                f"(base.rate_max = {b.rate_max:.4g} rad/s) {_t(t)}"),
          _base_rate_expression, lambda b, m, bo: (-math.inf, max(1.0 - m - bo, 0.0) ** 2), backoff="base"),
    Limit("base_angle", "base", "base", 1,
          (Check("base_angle", "active vehicle's attitude change", "base.angle_max", "rad", _base_angle),),
          ("angle_max",),
          lambda b, val, j, t: (f"active vehicle's attitude change: "
                                f"{2 * math.asin(min(1.0, math.sqrt(max(val, 0.0)) * math.sin(0.5 * b.angle_max))):.4g} "
                                f"rad (base.angle_max = {b.angle_max:.4g} rad) {_t(t)}"),
          _base_angle_expression, _base_angle_bounds, backoff="base"),
)
_CHECKS.update({c.key: (lim, c) for lim in BASE_LIMITS for c in lim.checks})


def base_limits_on(base) -> tuple[Limit, ...]:
    """The active vehicle's limits a :class:`models.Base` gives values for (none for None)."""
    if base is None:
        return ()
    return tuple(lim for lim in BASE_LIMITS if getattr(base, lim.parameters[0]) is not None)


def base_path_expression(names, Q: Mapping[str, Any]):
    """The scaled base limits ``names`` (of :data:`BASE_LIMITS`, in that order) at one point, stacked."""
    import casadi as ca

    lims = [lim for lim in BASE_LIMITS if lim.name in names]
    return ca.vertcat(*[lim.expression(None, Q) for lim in lims]) if lims else ca.SX(0, 1)


def base_path_bounds(base, names, margins: Mapping[str, float] | None) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the scaled base limits ``names`` at one point for the :class:`models.Base`,
    tightened by the settings' ``margins`` (None: the hard limits)."""
    lims = [lim for lim in BASE_LIMITS if lim.name in names]
    lb, ub = np.full(len(lims), -math.inf), np.full(len(lims), math.inf)
    for i, lim in enumerate(lims):
        lb[i], ub[i] = lim.bounds(base, *(lim.margin(margins) if margins is not None else (0.0, 0.0)))
    return lb, ub


def base_check(S: Mapping[str, np.ndarray], base, t: np.ndarray | None = None
               ) -> tuple[dict[str, float], dict[str, dict[str, Any]]]:
    """:func:`check` of the active vehicle's limits that ``base`` gives values for, on sampled
    ``S["base_rate"]`` (|Omega| [rad/s]) and ``S["base_angle"]`` (attitude change [rad])."""
    viol: dict[str, float] = {}
    worst: dict[str, dict[str, Any]] = {}
    for lim in base_limits_on(base):
        for c in lim.checks:
            values, limit, rel = c.evaluate(S, base)
            k = int(np.argmax(rel))
            viol[c.key] = float(max(0.0, rel[k]))
            worst[c.key] = {"value": float(values[k]), "limit": float(limit), "leg": None,
                            "t": None if t is None else float(t[k])}
    return viol, worst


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


def _flag(lim: Limit) -> str:
    """The flag of a limit in :func:`within_limits`: its switch, or its own name where the switch
    covers limits of different parameters (the interface: axial, lateral, bending, torsion)."""
    same_switch = {other.parameters for other in LIMITS if other.switch == lim.switch}
    return lim.switch if len(same_switch) == 1 else lim.name


def _violation_line(flag: str, c: Check, value: float, limit: float, leg: int | None) -> str:
    side = "below" if c.below else "above"
    unit = f" {c.unit}" if c.unit else ""
    what = f" {c.symbol}" if c.symbol else ""
    if leg is not None:
        return f"{flag}: leg {leg}{what} {value:.4g}{unit} {side} {limit:g}{unit}"
    return f"{flag}:{what} {value:.4g}{unit} {side} {c.parameter} {limit:g}{unit}"


def within_limits(S: Mapping[str, np.ndarray], p: Params, enabled: frozenset[str]
                  ) -> tuple[dict[str, bool], list[str]]:
    """Whether every enabled limit holds at every sample of ``S`` (the registry's checks against
    the parameter values themselves, as :func:`check`), and a line per violation.

    Parameters
    ----------
    S : mapping
        The sampled quantities the enabled checks read (:func:`check`'s), e.g. for one pose
        ``L``, ``cone_base``, ``cone_ring`` (1, 6) and ``det`` (1,).
    p : Params
    enabled : frozenset of str
        The switches to check (``constraints`` names).

    Returns
    -------
    dict
        ``{flag: holds}`` in registry order; the flag is the limit's switch (``stroke``,
        ``cone``, ``singularity``, ``speed``, ``torque``), or its name where one switch covers
        several loads (``axial``, ``lateral``, ``bending``, ``torsion``).
    list of str
        One line per violated check, leg and sample: the flag, the leg, the value and the bound
        with their unit (e.g. ``stroke: leg 1 length 0.9 m above 0.86 m``).
    """
    flags: dict[str, bool] = {}
    lines: list[str] = []
    for lim in LIMITS:
        if lim.switch not in enabled:
            continue
        flag = _flag(lim)
        holds = flags.get(flag, True)
        for c in lim.checks:
            values, limit, rel = c.evaluate(S, p)
            bad = np.asarray(rel) > 0
            holds = holds and not bool(np.any(bad))
            for idx in zip(*np.nonzero(bad)):
                leg = int(idx[1]) + 1 if bad.ndim == 2 else None
                lines.append(_violation_line(flag, c, float(np.asarray(values)[idx]), float(limit), leg))
        flags[flag] = holds
    return flags, lines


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


def peaks_from_arrays(arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The reply's ``peaks``, computed from the plan's arrays: max |value| of each limit that has one,
    per leg (a list of 6) or one number."""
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
