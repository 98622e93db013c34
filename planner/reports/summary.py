"""Text summaries of replies, the batch's summary rows and ``summary.csv``, the printed table.

:func:`summarize_reply` gives the lines ``cli.py plan``/``query`` print; :func:`summary_row`
flattens a case and its reply into one row (status, horizon, peaks, solve time, and the
contact conditions read back from the request), :func:`write_summary` writes
``summary.csv`` (every header carries its unit, ``horizon [s]``), :func:`read_summary`
reads it back (older files without the units too), :func:`format_table` the printed table and
:func:`format_counts` its last line.
"""
from __future__ import annotations

import csv
import math
import os
import re
from pathlib import Path
from typing import Any, Iterable, Mapping, Protocol, Sequence

import numpy as np

from .. import limits
from .text import plural


class NamedRequest(Protocol):
    """What a summary row reads of a case (:class:`planner.analyses.cases.Case` is one)."""

    name: str
    request: Mapping[str, Any]

__all__ = ["summary_peaks", "drive_limits", "summarize_reply", "verification_line", "format_check", "check_saved", "SUMMARY_COLUMNS", "SUMMARY_UNITS",
           "summary_row", "write_summary", "read_summary", "format_table", "format_counts", "status_counts",
           "LIMIT_UNITS"]

LIMIT_UNITS = {**{row["key"]: row["unit"] or "det ratio" for row in limits.table()},
               **{c.key: c.unit for lim in limits.BASE_LIMITS for c in lim.checks}}
"""Units of the limits a verification names (``verification.worst``): value and bound (a floating
base's active-vehicle limits too)."""

_LOWER_BOUNDS = tuple(row["key"] for row in limits.table() if row["below"])  # floors, not ceilings
_PEAK_ROWS = [row for row in limits.table() if row["peak"] is not None]
_PEAK_TITLES = {"tau": "|tau|", "alpha_dot": "speed", "interface": "loads"}  # the summary's words


def _num(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    return float(x)


def summary_peaks(reply: Mapping[str, Any]) -> dict[str, Any]:
    """The peaks a summary prints (its peak lines and summary rows), shaped as the reply's ``peaks``
    (:func:`planner.limits.peaks_from_arrays`): per-leg
    lists of 6 max |value| (``tau`` [N m], ``alpha_dot`` [rad/s]) and groups of single values
    (``interface`` {axial, lateral, bending, torsion} [N, N, N m, N m]), from ``peaks`` when
    the reply has them, else from the arrays; a group that can be read from neither is None."""
    given = reply.get("peaks") if isinstance(reply.get("peaks"), Mapping) else {}
    out: dict[str, Any] = {}
    for row in _PEAK_ROWS:
        group, leaf = row["peak"][0], row["peak"][-1]
        node: Any = given
        for k in row["peak"]:
            node = node.get(k) if isinstance(node, Mapping) else None
        array = reply.get(row["array"])
        if node is None and isinstance(array, list) and array:
            a = np.max(np.abs(np.asarray(array, dtype=float)), axis=0)
            node = a.tolist() if row["column"] is None else float(a[row["column"]])
        if len(row["peak"]) == 1:
            out[group] = [abs(float(x)) for x in node] if isinstance(node, list) and len(node) == 6 else None
        else:
            out.setdefault(group, {})
            if out[group] is not None:
                out[group][leaf] = _num(node)
    return {k: (None if isinstance(v, dict) and all(x is None for x in v.values()) else v) for k, v in out.items()}


def _peak_lines(reply: Mapping[str, Any]) -> list[str]:
    """The summary's peak lines, one per group of the registry's peaks, against the limits."""
    lims = reply.get("limits") if isinstance(reply.get("limits"), Mapping) else {}
    peaks = summary_peaks(reply)
    lines, parts_of = [], {}
    for row in _PEAK_ROWS:
        group = row["peak"][0]
        value, lim, unit = peaks.get(group), _num(lims.get(row["parameter"])), row["unit"]
        if value is None:
            continue
        title = f"peak {_PEAK_TITLES.get(group, group)}".ljust(13)
        if len(row["peak"]) == 1:
            marks = _drive_marks(reply) if row["array"] == "tau" else [""] * 6
            legs = "  ".join(f"{x:.3f}{m}" for x, m in zip(value, marks))
            share = _pct(_commanded_peak(value, marks), lim)
            if share and any(marks):
                share = share[:-1] + " of the drives commanded)"
            bound = f"   limit {lim:g} {unit}{share}" if lim else ""
            lines.append(f"{title} legs 1-6: {legs} {unit}{bound}")
        else:
            v = value.get(row["peak"][-1])
            if group not in parts_of:
                parts_of[group] = []
                lines.append((title, parts_of[group]))
            parts_of[group].append(f"{row['peak'][-1]} {_g(v, '.1f')}" + (f"/{lim:g}" if lim else "")
                                   + f" {unit}{_pct(v, lim)}")
    return [ln if isinstance(ln, str) else f"{ln[0]} " + ";  ".join(ln[1]) for ln in lines]


def _drive_marks(reply: Mapping[str, Any]) -> list[str]:
    """Per leg, the mark of a failed drive on the torque peaks ("[free]", ...), "" for a healthy one."""
    faults = _reply_faults(reply)
    return [f"[{faults[leg]['mode']}]" if leg in faults else "" for leg in range(1, 7)]


def _commanded_peak(value: Sequence[float], marks: Sequence[str]) -> float:
    """The largest peak of the drives that follow a command (healthy and weak; a weak drive's
    bound is on its own fault line), the share of tau_max the peak line gives."""
    kept = [x for x, m in zip(value, marks) if m in ("", "[weak]")]
    return max(kept) if kept else 0.0


def _vector(v: Any, n: int) -> list[float] | None:
    """``v`` as n floats, or None when it is not n numbers."""
    return [float(x) for x in v] if isinstance(v, list) and len(v) == n and all(_num(x) is not None for x in v) \
        else None


def _base_lines(reply: Mapping[str, Any]) -> list[str]:
    """A floating base's line: its mass, B's peak rate [rad/s] and attitude change [rad] against
    ``base.rate_max`` and ``base.angle_max`` when set, and what the stack keeps after the plan: the
    speed of its centre of mass [m/s] and its rate of turn [rad/s]; none without a base."""
    base, stack = reply.get("base"), reply.get("stack")
    if not isinstance(base, Mapping) or not isinstance(stack, Mapping):
        return []
    bits = [f"{_g(_num(base.get('mass')), '.0f')} kg"]
    for key, name, unit, lim in (("base_peak_rate", "peak rate", "rad/s", "rate_max"),
                                 ("base_peak_angle", "attitude change", "rad", "angle_max")):
        v, limit = _num(stack.get(key)), _num(base.get(lim))
        share = f", {100 * v / limit:.0f} %" if limit and v is not None else ""
        bits.append(f"{name} {_g(v, '.3e')} {unit}" + (f" (limit {limit:.3e}{share})" if limit else ""))
    drift, turn = _vector(stack.get("drift_velocity"), 3), _vector(stack.get("end_rate"), 3)
    after = []
    if drift is not None:
        after.append(f"drifts {math.hypot(*drift):.4f} m/s")
    if turn is not None:
        after.append(f"turns {math.hypot(*turn):.3e} rad/s")
    return ["base          " + ", ".join(bits) + ("; the stack then " + " and ".join(after) if after else "")]


def _reply_faults(reply: Mapping[str, Any]) -> dict[int, Mapping[str, Any]]:
    """The reply's ``faults`` echo by leg (1..6); empty without one (or when it is not a list of faults)."""
    data = reply.get("faults")
    if not isinstance(data, list):
        return {}
    return {f["leg"]: f for f in data if isinstance(f, Mapping) and isinstance(f.get("leg"), int)
            and isinstance(f.get("mode"), str)}


def _brake_torque(reply: Mapping[str, Any]) -> float:
    """The brake's holding torque [N m] the reply was planned with: its verification's ``brake``
    check's bound, else its ``model_overrides``, else the model's default."""
    ver = reply.get("verification") if isinstance(reply.get("verification"), Mapping) else {}
    worst = ver.get("worst") if isinstance(ver.get("worst"), Mapping) else {}
    brake = worst.get("brake") if isinstance(worst.get("brake"), Mapping) else {}
    over = reply.get("model_overrides") if isinstance(reply.get("model_overrides"), Mapping) else {}
    for v in (brake.get("limit"), over.get("brake_torque")):
        if _num(v) is not None:
            return float(v)
    from models import default  # local: the parameters' file is read only for a locked drive
    return default().brake_torque


def drive_limits(reply: Mapping[str, Any]) -> list[tuple[str, float | None]]:
    """Each drive's (mode, torque bound [N m]) of a reply, legs 1-6: ("healthy", tau_max),
    ("weak", torque_scale tau_max), ("free", None), ("shorted", None) (its torque is physics, not a
    command), ("locked", brake_torque) (the brake's reaction); the bound None when the reply gives
    no ``limits.tau_max``."""
    lims = reply.get("limits") if isinstance(reply.get("limits"), Mapping) else {}
    tau_max, faults = _num(lims.get("tau_max")), _reply_faults(reply)
    out: list[tuple[str, float | None]] = []
    for leg in range(1, 7):
        f = faults.get(leg, {"mode": "healthy"})
        mode, scale = f["mode"], _num(f.get("torque_scale"))
        if mode == "locked":
            out.append((mode, _brake_torque(reply)))
        elif mode in ("free", "shorted"):
            out.append((mode, None))
        else:
            out.append((mode, None if tau_max is None else tau_max * (scale if mode == "weak" and scale else 1.0)))
    return out


def _fault_lines(reply: Mapping[str, Any]) -> list[str]:
    """Failed drives' line: each with what it gives and its peak torque [N m] against its own bound
    (a weak drive's scaled tau_max, a locked drive's brake reaction against brake_torque); none
    without faults."""
    faults = _reply_faults(reply)
    if not faults:
        return []
    peaks = summary_peaks(reply).get("tau")
    bounds = drive_limits(reply)
    parts = []
    for leg, f in sorted(faults.items()):
        peak, (mode, bound) = (None if peaks is None else peaks[leg - 1]), bounds[leg - 1]
        against = "" if peak is None else (f"{peak:.3f}" + (f"/{bound:g} N m{_pct(peak, bound)}" if bound else " N m"))
        if mode == "free":
            what = "torque 0"
        elif mode == "shorted":
            what = "back-EMF torque" + (f", peak {against}" if against else "")
        elif mode == "weak":
            what = f"torque_scale {_g(_num(f.get('torque_scale')), 'g')}" + (f", peak {against}" if against else "")
        elif mode == "locked":
            what = "brake reaction" + (f" {against}" if against else "")
        else:
            what = "unknown mode"
        parts.append(f"leg {leg} {mode} ({what})")
    return ["faults        " + ", ".join(parts)]


# What an optional part of a request adds to the summary, one function per part (a floating base, failed
# drives): reply -> its lines, none when the reply lacks the part.
_ADDITION_LINES = (_base_lines, _fault_lines)


def _pct(value: float | None, limit: float | None) -> str:
    if value is None or limit is None or limit <= 0:
        return ""
    return f" ({100 * value / limit:.0f} %)"


def _g(x: float | None, fmt: str = ".4g") -> str:
    return "-" if x is None else format(x, fmt)


def summarize_reply(reply: Mapping[str, Any]) -> list[str]:
    """A short human summary of a reply: status, horizon, peaks against limits, solve time,
    verification (the lines ``cli.py plan`` and ``cli.py query`` print); only the lines that
    apply (a refused request has no solve and no verification)."""
    lines: list[str] = []
    status = reply.get("status", "?")
    head = f"status        {status}"
    if reply.get("id") is not None:
        head += f"   (id {reply['id']})"
    lines.append(head)
    if status == "error":
        err = reply.get("error") if isinstance(reply.get("error"), Mapping) else {}
        field = f" [field {err.get('field')}]" if err.get("field") else ""
        lines.append(f"error         {err.get('code', '?')}{field}: {err.get('message', '')}")
    if status == "infeasible" or reply.get("reason"):
        lines.append(f"reason        {reply.get('reason', '')}")
    kind, horizon = reply.get("kind"), _num(reply.get("horizon"))
    if horizon is None and isinstance(reply.get("t"), list) and reply["t"]:
        horizon = float(reply["t"][-1])
    if horizon is not None:
        phases = reply.get("phases") if isinstance(reply.get("phases"), list) else []
        ph = ", ".join(f"{p.get('kind')} {_num(p.get('t_start')) or 0:.2f}-{_num(p.get('t_end')) or 0:.2f} s"
                       for p in phases if isinstance(p, Mapping))
        lines.append(f"horizon       {horizon:.3f} s" + (f"   {kind}" if kind else "") + (f": {ph}" if ph else ""))
    payload = _payload_line(reply.get("payload"))
    if payload:
        lines.append(payload)
    rel = reply.get("release") if isinstance(reply.get("release"), Mapping) else None
    if rel is not None and _num(rel.get("t")) is not None and isinstance(rel.get("velocity"), list) \
            and len(rel["velocity"]) == 6 and all(_num(v) is not None for v in rel["velocity"]):
        v = [float(x) for x in rel["velocity"]]
        lines.append(f"release       t {rel['t']:.3f} s: v ({v[0]:.4f}, {v[1]:.2e}, {v[2]:.2e}) m/s, "
                     f"omega ({v[3]:.2e}, {v[4]:.2e}, {v[5]:.2e}) rad/s")
    lines.extend(_peak_lines(reply))
    for addition_lines in _ADDITION_LINES:
        lines.extend(addition_lines(reply))
    solver = reply.get("solver") if isinstance(reply.get("solver"), Mapping) else {}
    if solver.get("status") is not None or solver.get("iterations"):  # a solve ran
        bits = [f"{_num(solver.get('solve_time')):.3f} s" if _num(solver.get("solve_time")) is not None else "-"]
        if _num(solver.get("build_time")) is not None:
            bits.append(f"build {solver['build_time']:.3f} s")
        if solver.get("iterations") is not None:
            bits.append(f"{solver['iterations']} iterations")
        if solver.get("method"):
            n = solver.get("intervals", "?")
            n = "+".join(map(str, n)) if isinstance(n, (list, tuple)) else n
            bits.append(f"{solver['method']}, {n} intervals")
        if solver.get("refinements"):
            bits.append(f"{solver['refinements']} refinements")
        if solver.get("status"):
            bits.append(f"Ipopt: {solver['status']}")
        if solver.get("warm_start"):
            bits.append("warm start from the continued plan")
        lines.append("solve time    " + ", ".join(bits))
    ver = reply.get("verification") if isinstance(reply.get("verification"), Mapping) else {}
    if any(v is not None for k, v in ver.items() if not k.startswith("_") and k != "note"):
        lines.append(verification_line(ver))
    if isinstance(ver.get("note"), str) and ver["note"]:  # a cold start, a hold not applied, resampling, segments
        lines.append(f"note          {ver['note']}")
    return lines


def _payload_line(payload: Any) -> str | None:
    """The payload planned for: mass [kg], centre of mass [m] and principal inertia [kg m^2]
    (the diagonal of its 3x3; "not diagonal" when it has products), or the ring alone; None
    when the reply does not say (an error)."""
    if not isinstance(payload, Mapping):
        return None
    m = _num(payload.get("mass"))
    if m is None or m == 0:
        return "payload       none: the ring alone (the request gives no payload, or one of mass 0)"
    com = payload.get("com") if isinstance(payload.get("com"), list) else []
    I = payload.get("inertia") if isinstance(payload.get("inertia"), list) else []
    text = f"payload       {m:g} kg"
    if len(com) == 3 and all(_num(c) is not None for c in com):
        text += ", centre of mass (" + ", ".join(f"{float(c):.3f}" for c in com) + ") m"
    if len(I) == 3 and all(isinstance(r, list) and len(r) == 3 and all(_num(x) is not None for x in r) for r in I):
        diag = [float(I[i][i]) for i in range(3)]
        off = any(float(I[i][j]) != 0 for i in range(3) for j in range(3) if i != j)
        text += ", inertia (" + ", ".join(f"{x:g}" for x in diag) + ") kg m^2" + (" on the diagonal" if off else "")
        if not any(diag):
            text += " (a point mass)"
    return text


def _violation(name: str, rel: float, worst: Mapping[str, Any] | None) -> str:
    """One violated limit with units: ``torque 4.21 N m > 4 N m (+5.2 %, leg 3, t 1.20 s)``."""
    unit = LIMIT_UNITS.get(name, "")
    if not isinstance(worst, Mapping) or _num(worst.get("value")) is None or _num(worst.get("limit")) is None:
        return f"{name} by {100 * rel:.3g} % of its limit"
    op = "<" if name in _LOWER_BOUNDS else ">"
    where = [f"{'-' if op == '<' else '+'}{100 * rel:.3g} %"]
    if worst.get("leg") is not None:
        where.append(f"leg {worst['leg']}")
    if _num(worst.get("t")) is not None:
        where.append(f"t {worst['t']:.2f} s")
    return (f"{name} {worst['value']:.4g} {unit} {op} {worst['limit']:.4g} {unit}".replace("  ", " ")
            + f" ({', '.join(where)})")


def verification_line(ver: Mapping[str, Any]) -> str:
    """The verification as one line, each figure in its own unit against its tolerance, as the
    peak lines write a value against its limit (``value/tolerance unit``): the pose error [mm]
    and angle error [deg] of the re-simulated ring (and of B, a floating base), the largest limit excess [%] (each violated
    limit with its value and bound in units), the input links' angle [rad] and rate [rad/s]
    errors, how it was re-simulated (open-loop or segments, with rk4 or cvodes), and passed or
    FAILED."""
    tol = ver.get("tolerances") if isinstance(ver.get("tolerances"), Mapping) else {}
    bits = []
    pose, angle = _num(ver.get("max_pose_error")), _num(ver.get("max_angle_error"))
    if pose is not None:
        bits.append(f"pose error {_against(pose * 1e3, tol.get('pose'), 1e3)} mm")
    if angle is not None:
        bits.append(f"angle error {_against(math.degrees(angle), tol.get('angle'), math.degrees(1.0))} deg")
    be = ver.get("base_error") if isinstance(ver.get("base_error"), Mapping) else {}
    if _num(be.get("position")) is not None and _num(be.get("angle")) is not None:  # a floating base's pose
        bits.append(f"B pose error {_against(be['position'] * 1e3, tol.get('pose'), 1e3)} mm, "
                    f"{_against(math.degrees(be['angle']), tol.get('angle'), math.degrees(1.0))} deg")
    excess = _num(ver.get("max_limit_violation"))
    viol = ver.get("limit_violations")
    if isinstance(viol, Mapping) and not viol:  # a plan made with every limit switched off
        bits.append("no limit checked (none is enabled)")
    else:
        bits.append("limit excess " + ("-" if excess is None else f"{_against(100 * excess, tol.get('limit'), 100.0)} %"))
    worst = ver.get("worst") if isinstance(ver.get("worst"), Mapping) else {}
    if isinstance(viol, Mapping):
        bad = {k: v for k, v in viol.items() if _num(v) and v > 0}
        if bad:
            bits.append("violated: " + "; ".join(_violation(k, v, worst.get(k)) for k, v in bad.items()))
    a, ad = _num(ver.get("max_alpha_error")), _num(ver.get("max_alpha_dot_error"))
    if a is not None and ad is not None:
        bits.append(f"input links {a:.2e} rad, {ad:.2e} rad/s")
    elif _num(ver.get("max_state_error")) is not None:
        bits.append(f"input links {ver['max_state_error']:.2e} (rad or rad/s)")
    mode, integrator = (ver.get(k) if isinstance(ver.get(k), str) else None for k in ("mode", "integrator"))
    how = f"; {mode}" if mode else ""
    how += f" ({integrator})" if mode and integrator else (f"; {integrator}" if integrator else "")
    head = "verification  " + ", ".join(bits) + how
    if "passed" in ver:
        head += ": passed" if ver["passed"] else ": FAILED"
    return head


def _against(value: float, tolerance: Any, factor: float) -> str:
    """``value/tolerance`` (the tolerance in SI times ``factor``), or ``value`` when none is given."""
    v = _num(tolerance)
    return f"{value:.3g}" + ("" if v is None else f"/{v * factor:.3g}")


def format_check(ver: Mapping[str, Any], reply: Mapping[str, Any]) -> str:
    """A re-verification of ``reply`` (:func:`planner.verify.check_reply`'s ``ver``) as text: its
    :func:`verification_line`, and what the reply itself said when it carries a verdict."""
    said = reply.get("verification") if isinstance(reply.get("verification"), Mapping) else {}
    note = f"\nnote: {ver['note']}" if isinstance(ver.get("note"), str) and ver["note"] else ""
    own = f"\n(the reply itself says: {'passed' if said['passed'] else 'FAILED'})" if "passed" in said else ""
    return verification_line(ver) + note + own


def check_saved(reply: Mapping[str, Any], request: Mapping[str, Any] | None = None,
                model: Mapping[str, Any] | None = None, *, reply_file: str = "the reply",
                request_file: str | None = None, note: Any = None) -> dict[str, Any]:
    """``cli.py check``: a saved reply re-verified (:func:`planner.verify.check_reply`) with the
    ``request`` it answers when given and ``model`` overrides over its own; ``note`` (a callable)
    is told when neither the request nor the reply gives a payload.

    Raises
    ------
    ValueError
        Naming the file: the reply holds no plan, or it cannot be checked (the field at fault).
    """
    from ..verify import check_reply
    from .text import native_stdout_to_stderr

    if not (isinstance(reply.get("t"), list) and reply["t"]):
        raise ValueError(f"{reply_file}: the reply (status {reply.get('status')}) holds no plan to check")
    if request is None and "payload" not in reply and note is not None:
        note("check: no --request given and the reply carries no payload: assuming no payload and the default model")
    with native_stdout_to_stderr():  # a reply that cannot be checked, a refused request: a ValueError
        try:
            return check_reply(reply, request, model=model)
        except ValueError as exc:
            field = f"[field {exc.field}] " if getattr(exc, "field", None) else ""
            raise ValueError(f"{request_file or reply_file}: cannot check: {field}{exc}") from None


# --------------------------------------------------------------------------------------------
# Summary rows
# --------------------------------------------------------------------------------------------
SUMMARY_UNITS: dict[str, str] = {
    "case": "", "status": "", "code": "", "detail": "", "kind": "", "payload_mass": "kg",
    "closing_speed": "m/s", "lateral_offset": "m", "lateral_speed": "m/s", "tilt_deg": "deg",
    "roll_deg": "deg", "roll_rate_deg_s": "deg/s", "tilt_rate_deg_s": "deg/s", "rate_deg_s": "deg/s",
    "horizon": "s", "tau_peak": "N m", "tau_max": "N m", "alpha_dot_peak": "rad/s", "axial": "N",
    "lateral": "N", "bending": "N m", "torsion": "N m", "base_mass": "kg", "base_peak_rate": "rad/s",
    "base_peak_angle": "rad", "solve_time": "s", "iterations": "",
    "max_state_error": "rad or rad/s", "max_limit_violation": "relative", "passed": "", "file": "",
}
SUMMARY_COLUMNS = list(SUMMARY_UNITS)
"""Keys of a summary row, in the order of summary.csv's columns. The CSV header of each is
``key [unit]`` (:data:`SUMMARY_UNITS`; rate_deg_s is headed ``omega_norm [deg/s]``); text
columns have no unit. payload_mass kg;
closing_speed (= -v_x at the start), lateral_speed (|(v_y, v_z)|) m/s; lateral_offset
(|(y_c, z_c)|) m; tilt_deg (|(theta, phi)|), roll_deg (|psi|) deg; roll_rate_deg_s (|omega_x|),
tilt_rate_deg_s (|(omega_y, omega_z)|) and rate_deg_s (|omega|, both together) deg/s; horizon,
solve_time s; tau_peak, tau_max N m; alpha_dot_peak rad/s; axial, lateral N; bending, torsion
N m; a floating base's base_mass kg (from the request), base_peak_rate rad/s and
base_peak_angle rad (the reply's ``stack``), empty without one. The contact columns are read
back from the request's start state."""

# A header that names its column better than the row key: rate_deg_s is |omega|, the norm of
# the roll and pitch/yaw rates together (an envelope --rate r gives sqrt(2) r there).
_HEADER_NAMES = {"rate_deg_s": "omega_norm"}
_KEYS_OF_HEADERS = {v: k for k, v in _HEADER_NAMES.items()}
_TEXT_COLUMNS = ("case", "status", "code", "detail", "kind", "file", "passed")
_HEADER = re.compile(r"^(?P<key>[^\[\]]*?)\s*(\[[^\]]*\])?$")


def _header(key: str) -> str:
    unit, name = SUMMARY_UNITS.get(key, ""), _HEADER_NAMES.get(key, key)
    return f"{name} [{unit}]" if unit else name


def _contact_columns(request: Mapping[str, Any] | None) -> dict[str, Any]:
    keys = ("kind", "payload_mass", "closing_speed", "lateral_offset", "lateral_speed", "tilt_deg",
            "roll_deg", "roll_rate_deg_s", "tilt_rate_deg_s", "rate_deg_s")
    out: dict[str, Any] = {k: None for k in keys}
    if not isinstance(request, Mapping):
        return out
    out["kind"] = request.get("kind") if isinstance(request.get("kind"), str) else None
    pl = request.get("payload")
    out["payload_mass"] = _num(pl.get("mass")) if isinstance(pl, Mapping) else 0.0
    start = request.get("start") if isinstance(request.get("start"), Mapping) else {}
    try:
        q = np.asarray(start.get("pose"), dtype=float)
        if q.shape == (6,):
            out["lateral_offset"] = float(np.hypot(q[1], q[2]))
            out["roll_deg"] = float(abs(math.degrees(q[3])))
            out["tilt_deg"] = float(math.degrees(np.hypot(q[4], q[5])))
    except (TypeError, ValueError):
        pass
    try:
        w = np.asarray(start.get("velocity", [0.0] * 6), dtype=float)
        if w.shape == (6,):
            out["closing_speed"] = float(-w[0])
            out["lateral_speed"] = float(np.hypot(w[1], w[2]))
            out["roll_rate_deg_s"] = float(abs(math.degrees(w[3])))
            out["tilt_rate_deg_s"] = float(math.degrees(np.hypot(w[4], w[5])))
            out["rate_deg_s"] = float(math.degrees(np.linalg.norm(w[3:])))
    except (TypeError, ValueError):
        pass
    return out


def summary_row(case: NamedRequest, reply: Mapping[str, Any], file: str = "") -> dict[str, Any]:
    """One summary row (keys :data:`SUMMARY_COLUMNS`) for a case and its reply."""
    row: dict[str, Any] = {k: None for k in SUMMARY_COLUMNS}
    row.update(_contact_columns(case.request))
    row["case"], row["file"] = case.name, file
    status = reply.get("status")
    row["status"] = status if isinstance(status, str) else "error"
    err = reply.get("error") if isinstance(reply.get("error"), Mapping) else {}
    row["code"] = err.get("code")
    detail = err.get("message") if status == "error" else reply.get("reason")
    if status == "error" and err.get("field"):
        detail = f"{err['field']}: {detail}"
    row["detail"] = (str(detail)[:200] if detail else None)
    if isinstance(reply.get("kind"), str):
        row["kind"] = reply["kind"]
    row["horizon"] = _num(reply.get("horizon"))
    if row["horizon"] is None and isinstance(reply.get("t"), list) and reply["t"]:
        row["horizon"] = _num(reply["t"][-1])
    peaks = summary_peaks(reply)
    limits = reply.get("limits") if isinstance(reply.get("limits"), Mapping) else {}
    row["tau_peak"] = max(peaks["tau"]) if peaks["tau"] else None
    row["tau_max"] = _num(limits.get("tau_max"))
    row["alpha_dot_peak"] = max(peaks["alpha_dot"]) if peaks["alpha_dot"] else None
    if peaks["interface"]:
        for k in ("axial", "lateral", "bending", "torsion"):
            row[k] = peaks["interface"].get(k)
    base = (case.request or {}).get("base")
    row["base_mass"] = _num(base.get("mass")) if isinstance(base, Mapping) else None
    stack = reply.get("stack") if isinstance(reply.get("stack"), Mapping) else {}
    row["base_peak_rate"], row["base_peak_angle"] = _num(stack.get("base_peak_rate")), _num(stack.get("base_peak_angle"))
    solver = reply.get("solver") if isinstance(reply.get("solver"), Mapping) else {}
    row["solve_time"] = _num(solver.get("solve_time"))
    row["iterations"] = solver.get("iterations") if isinstance(solver.get("iterations"), int) else None
    ver = reply.get("verification") if isinstance(reply.get("verification"), Mapping) else {}
    row["max_state_error"] = _num(ver.get("max_state_error"))
    row["max_limit_violation"] = _num(ver.get("max_limit_violation"))
    row["passed"] = ver.get("passed") if isinstance(ver.get("passed"), bool) else None
    return row


def write_summary(rows: Sequence[Mapping[str, Any]], path: str | os.PathLike) -> Path:
    """Write summary rows as CSV (columns :data:`SUMMARY_COLUMNS`, headers ``key [unit]``;
    an empty cell is not known)."""
    p = Path(path)
    tmp = p.with_name(p.name + ".part")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow([_header(k) for k in SUMMARY_COLUMNS])
        for r in rows:
            w.writerow(["" if r.get(k) is None else r.get(k) for k in SUMMARY_COLUMNS])
    os.replace(tmp, p)
    return p


def read_summary(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read a summary.csv back into rows keyed as :data:`SUMMARY_COLUMNS` (the units of the
    headers dropped; files written before the headers had units read the same); numbers as
    float, empty cells as None."""
    rows = []
    with Path(path).open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, [])
        names = [_HEADER.match(h.strip()).group("key") for h in header]
        keys = [_KEYS_OF_HEADERS.get(n, n) for n in names]
        for cells in reader:
            out: dict[str, Any] = {}
            for k, v in zip(keys, cells):
                if v == "":
                    out[k] = None
                elif k in _TEXT_COLUMNS:
                    out[k] = v
                else:
                    try:
                        out[k] = float(v)
                    except ValueError:
                        out[k] = v
            rows.append(out)
    return rows


_TABLE = [("case", "case", "s"), ("status", "status", "s"), ("horizon", "horizon s", ".2f"),
          ("tau_peak", "tau N m", ".3f"), ("axial", "axial N", ".0f"), ("lateral", "lateral N", ".0f"),
          ("bending", "bend N m", ".0f"), ("torsion", "tors N m", ".0f"),
          ("solve_time", "solve s", ".3f"), ("detail", "detail", "s")]
# Widest detail text printed in the table (the CSV keeps 200 characters).
_DETAIL_WIDTH = 60


def status_counts(rows: Iterable[Mapping[str, Any]]) -> dict[str, int]:
    """{"solved": n, "infeasible": n, "error": n} (in that order, zeros kept)."""
    counts = {"solved": 0, "infeasible": 0, "error": 0}
    for r in rows:
        s = r.get("status") or "error"
        counts[s] = counts.get(s, 0) + 1
    return counts


def format_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The printed summary: one line per case and a count of statuses."""
    cells = [[h for _, h, _ in _TABLE]]
    for r in rows:
        line = []
        for k, _, fmt in _TABLE:
            v = r.get(k)
            if v is None:
                line.append("-")
            elif fmt == "s":
                s = str(v)
                line.append(s if len(s) <= _DETAIL_WIDTH else s[:_DETAIL_WIDTH - 3] + "...")
            else:
                line.append(format(float(v), fmt))
        cells.append(line)
    widths = [max(len(c[i]) for c in cells) for i in range(len(_TABLE))]
    out = []
    for j, c in enumerate(cells):
        out.append("  ".join(s.ljust(w) if i in (0, 1, len(c) - 1) else s.rjust(w)
                             for i, (s, w) in enumerate(zip(c, widths))).rstrip())
        if j == 0:
            out.append("  ".join("-" * w for w in widths))
    out.append(format_counts(rows))
    return "\n".join(out)


def format_counts(rows: Sequence[Mapping[str, Any]]) -> str:
    """``<n> cases: <k> solved, <k> infeasible, <k> error``: the statuses of summary rows."""
    return f"{plural(len(rows), 'case')}: " + ", ".join(f"{v} {k}" for k, v in status_counts(rows).items())
