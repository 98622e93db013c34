"""Capture boundaries: the largest closing speed (lateral speed, angular rate) captured within
every limit, per case, by bracketing.

For each case (a capture request), everything is kept but one scalar of the start twist, the
*axis*: ``closing_speed`` (the magnitude of -v_x), ``lateral_speed`` (the magnitude of (v_y,
v_z), along the case's own direction) or ``rate`` (the magnitude of omega, along the case's
own direction). :func:`find_boundaries` brackets the largest value that is captured: a lower
end whose plan was solved and verified, an upper end that is infeasible, at most ``tol``
apart. It probes the axis's ``min`` and ``max`` first, then bisects. The bracket is a fact
whatever the shape of the feasible set (a solved plan at ``lo``, an infeasible problem at
``hi``); "the" boundary is unique when feasibility is monotone along the axis.

A probe answered with an error (timeout, busy, solver_failed, internal) is neither feasible
nor infeasible: it is sent again ``retries`` times, then the case is reported
``undetermined`` with the reason (never guessed); a probe refused as ``invalid_request``
makes the case ``invalid``. The ``binding`` limit is the one the planner names first in the
infeasible reply at the upper end (the limit with the largest multiplier or violation), as
the name of its :data:`planner.limits.LIMITS` entry.

Probes of all cases still open are sent together, round by round, to a runner
(:class:`planner.analyses.runner.PlanMany`: a local worker pool, or every live instance over
Zenoh): the cases run in parallel, the bisection of one case is sequential. With a ``cache``
folder every determined probe is kept (request and reply) as its reply comes, and a rerun
reuses it: an interrupted study resumes.

Plain data in, plain data out: :func:`find_boundaries` returns :class:`BoundaryRow` objects,
:meth:`BoundaryRow.to_dict` the JSON rows of ``boundary -o OUT.json``, :func:`format_boundaries`
the printed lines.
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import logging
import math
import os
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from models import Base
from models import default as default_params

from ..errors import InvalidRequest
from ..json_input import check_plain, finite_number
from ..limits import BASE_LIMITS, LIMITS
from ..problem import FAULT_MODES
from ..reports.text import plural
from .cases import Case, prepare_request
from .faults import FAULT_SEPARATOR, fault_name, still_start, with_faults
from .runner import PlanMany
from .studies import AXES, AxisSettings, StudySettings, study_settings

__all__ = ["BoundaryRow", "ROW_STATUSES", "axis_value", "with_axis_value", "binding_limit", "find_boundaries",
           "write_boundaries", "read_boundaries", "case_family", "format_boundaries", "axis_range", "replies_folder",
           "fault_cases", "format_fault_table", "BoundaryStudy", "probes_folder", "run_boundaries"]

log = logging.getLogger(__name__)

# What became of a case:
ROW_STATUSES = (
    "bracketed",          # lo solved, hi infeasible, hi - lo <= tol
    "infeasible_at_min",  # already infeasible at the axis's smallest value
    "solved_at_max",      # still solved at the axis's largest value
    "undetermined",       # a probe kept failing (error twice): no bracket
    "invalid",            # the request is refused (invalid_request) or has no such axis
)

# Characters of a case id kept in its probes' ids (the probe's value is appended; the request
# schema allows 256).
_ID_KEEP = 200


# -- the axes ----------------------------------------------------------------------------------
def _velocity(request: Mapping[str, Any]) -> list[float]:
    start = request.get("start")
    if not isinstance(start, Mapping):
        raise ValueError("start: the request has no start state")
    v = start.get("velocity", [0.0] * 6)
    if not isinstance(v, list) or len(v) != 6 or not all(finite_number(x) for x in v):
        raise ValueError("start.velocity: not 6 finite numbers")
    return [float(x) for x in v]


def _pose(request: Mapping[str, Any]) -> list[float]:
    p = request.get("start", {}).get("pose")
    if not isinstance(p, list) or len(p) != 6 or not all(finite_number(x) for x in p):
        raise ValueError("start.pose: not 6 finite numbers")
    return [float(x) for x in p]


def _unit(v: Sequence[float], fallbacks: Sequence[Sequence[float]]) -> list[float]:
    for c in (v, *fallbacks):
        n = math.sqrt(sum(x * x for x in c))
        if n > 0:
            return [x / n for x in c]
    raise AssertionError("the last fallback is a unit vector")


def axis_value(request: Mapping[str, Any], axis: str) -> float:
    """The request's value along ``axis`` (m/s or rad/s): closing_speed = -v_x, lateral_speed
    = |(v_y, v_z)|, rate = |omega| of the start twist; separation_speed = a push-off's
    ``separation.speed``.

    Raises
    ------
    ValueError
        The request has no such start twist (the field named), or the axis is unknown.
    """
    if axis == "separation_speed":
        sep = request.get("separation") if isinstance(request.get("separation"), Mapping) else None
        if request.get("kind") != "separate" or sep is None or not isinstance(sep.get("speed"), (int, float)):
            raise ValueError("separation.speed: the separation_speed axis needs a kind 'separate' request with "
                             "separation.speed")
        return float(sep["speed"])
    if axis not in AXES:
        raise ValueError(f"axis {axis!r} is not one of {', '.join(AXES)}")
    kind = request.get("kind")
    first = (request.get("phases") or ["capture"])[0] if kind == "sequence" else kind
    if first != "capture":  # the start twist is a capture's contact state; every other plan starts at rest
        if kind == "separate":
            raise ValueError(f"kind: a push-off starts latched at rest, its boundary is along separation_speed "
                             f"(--axis separation_speed), not {axis}")
        raise ValueError(f"kind: the {axis} axis is the start twist of a capture; a {kind!r} plan"
                         f"{' whose first phase is ' + repr(first) if kind == 'sequence' else ''} starts at rest")
    v = _velocity(request)
    if axis == "closing_speed":
        return -v[0]
    if axis == "lateral_speed":
        return math.hypot(v[1], v[2])
    if axis == "rate":
        return math.sqrt(sum(x * x for x in v[3:6]))
    raise ValueError(f"axis {axis!r} is not one of {', '.join(AXES)}")


def with_axis_value(request: Mapping[str, Any], axis: str, value: float) -> dict[str, Any]:
    """A copy of ``request`` whose start twist has ``value`` along ``axis``, all else kept.

    closing_speed: v_x = -value. lateral_speed: (v_y, v_z) = value times the direction of the
    request's own lateral speed, else of its lateral offset (y_c, z_c) (moving further out),
    else +y. rate: omega = value times the direction of the request's own omega, else of its
    angular misalignment (psi, theta, phi) (adding to it), else +x (roll). separation_speed:
    ``separation.speed`` = value (a push-off's largest separation speed per vehicle).
    """
    req = copy.deepcopy(dict(request))
    if axis == "separation_speed":
        axis_value(req, axis)  # refuses a request that is no separation
        req["separation"] = {**req["separation"], "speed": float(value)}
        return req
    v = _velocity(req)
    if axis == "closing_speed":
        v[0] = -float(value)
    elif axis == "lateral_speed":
        q = _pose(req)
        d = _unit(v[1:3], (q[1:3], (1.0, 0.0)))
        v[1:3] = [float(value) * x for x in d]
    elif axis == "rate":
        q = _pose(req)
        d = _unit(v[3:6], (q[3:6], (1.0, 0.0, 0.0)))
        v[3:6] = [float(value) * x for x in d]
    else:
        raise ValueError(f"axis {axis!r} is not one of {', '.join(AXES)}")
    req["start"] = {**req["start"], "velocity": v}
    return req


# -- the binding limit -------------------------------------------------------------------------
def _limit_prefixes() -> list[tuple[str, str]]:
    """(message prefix, limit name) of every limit, the active vehicle's too (a floating base's):
    the text its infeasibility message starts with."""
    p = default_params()
    b = Base(mass=1.0, inertia=(1.0, 1.0, 1.0), com=(0.0, 0.0, 0.0), rate_max=1.0, angle_max=1.0)  # any: the words
    out = []
    for lim, owner in [*((lim, p) for lim in LIMITS), *((lim, b) for lim in BASE_LIMITS)]:
        text = lim.message(owner, 0.5, 0, 0.0)
        out.append((text.split(":")[0].strip(), lim.name))
    # Longest first: "interface axial load" before any shorter prefix of it.
    return sorted(out, key=lambda x: -len(x[0]))


_PREFIXES = _limit_prefixes()
# Reasons that are not a limit of the registry: the phase horizon, a separating contact, and a
# push-off's push, which cannot pull.
_OTHER = (("horizon", "horizon"), ("separating", "separating"), ("push", "push"))


def binding_limit(reason: str | None) -> tuple[str | None, str | None]:
    """(name, text) of the limit that binds according to an infeasible reply's ``reason``.

    The reason lists the binding items, strongest first ("...; binding: A; B; C"). The name
    is that of the first item that is a limit of :data:`planner.limits.LIMITS` or, with a floating
    base, of :data:`planner.limits.BASE_LIMITS` (``base_rate``, ``base_angle``) (a fixed
    horizon is a condition of the problem, not a limit of the mechanism: it is named only when
    nothing else is), else ``"horizon"`` or ``"separating"``; the text is the whole binding
    list. (None, reason) when nothing is recognised.
    """
    if not reason:
        return None, None
    text = reason.split("binding: ", 1)[1] if "binding: " in reason else reason
    found = []
    for part in text.split("; "):
        part = part.strip()
        if part.startswith("with "):  # failed drives name themselves first: "with leg 3 free, <the limit's message>"
            cuts = [i + 2 for i in range(len(part)) if part.startswith(", ", i)]
            tails = [part[i:] for i in cuts] or [part]
        else:
            tails = [part]
        for prefix, name in (*_PREFIXES, *_OTHER):
            if any(tail.startswith(prefix) for tail in tails):
                found.append(name)
                break
    limits = [n for n in found if n not in dict(_OTHER)]
    name = limits[0] if limits else (found[0] if found else None)
    return name, text.strip()


# -- rows --------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class BoundaryRow:
    """The boundary of one case along one axis.

    Attributes
    ----------
    id : str or None
        The case's request id. name : str, its file-safe name (the reply files' stem).
    axis : str
        ``closing_speed``, ``lateral_speed`` [m/s] or ``rate`` [rad/s].
    status : str
        One of :data:`ROW_STATUSES`.
    max_value : float or None
        The largest value found captured (= bracket[0]); None when none was.
    bracket : (float or None, float or None)
        (lo, hi): lo solved and verified, hi infeasible; None at an end not found.
    binding, binding_detail : str or None
        The limit binding at hi (a LIMITS name, "horizon", "separating") and the planner's text.
    lo_request, hi_request : dict or None
        The two end requests, whole (``plan`` and ``check`` re-examine them).
    lo_reply, hi_reply : dict or None
        Their replies (not in the JSON row; written as the reply files).
    probes : int
        Plans requested for this case (retries included; reused ones not).
    reason : str or None
        Why the row is undetermined or invalid, or a note.
    family : str
        The case family: everything but the payload and the axis (see :func:`case_family`).
    payload_mass : float
        The vehicle mass [kg] (0 without payload).
    faults : list or None
        The case's failed drives (the request's ``faults``), None for six healthy drives.
    """

    id: str | None
    name: str
    axis: str
    status: str
    max_value: float | None
    bracket: tuple[float | None, float | None]
    binding: str | None
    binding_detail: str | None
    lo_request: dict | None
    hi_request: dict | None
    lo_reply: dict | None = dataclasses.field(default=None, repr=False, compare=False)
    hi_reply: dict | None = dataclasses.field(default=None, repr=False, compare=False)
    probes: int = 0
    reason: str | None = None
    family: str = ""
    payload_mass: float = 0.0
    faults: list | None = None

    def to_dict(self, files: Mapping[str, str] | None = None) -> dict[str, Any]:
        """The JSON row: ``id``, ``name``, ``axis``, ``status``, ``max_<axis>``, ``bracket``,
        ``tol_met``, ``binding``, ``binding_detail``, ``lo_request``, ``hi_request``,
        ``lo_reply_file``, ``hi_reply_file`` (``files``), ``probes``, ``reason``, ``family``,
        ``payload_mass``, ``faults`` (with failed drives only)."""
        files = files or {}
        return {"id": self.id, "name": self.name, "axis": self.axis, "status": self.status,
                f"max_{self.axis}": self.max_value, "bracket": list(self.bracket),
                "binding": self.binding, "binding_detail": self.binding_detail,
                "lo_request": self.lo_request, "hi_request": self.hi_request,
                "lo_reply_file": files.get("lo"), "hi_reply_file": files.get("hi"),
                "probes": self.probes, "reason": self.reason, "family": self.family,
                "payload_mass": self.payload_mass, **({"faults": self.faults} if self.faults else {})}


def case_family(request: Mapping[str, Any] | None, axis: str) -> str:
    """A short digest naming the case's family: the request without ``id``, ``payload`` and
    its value along ``axis`` (so that cases differing only in the vehicle mass share it)."""
    if not isinstance(request, Mapping):
        return ""
    r = {k: v for k, v in request.items() if k not in ("id", "payload")}
    try:
        r = with_axis_value(r, axis, 0.0)
    except (ValueError, KeyError, TypeError):
        pass
    return hashlib.sha1(json.dumps(r, sort_keys=True, default=str).encode()).hexdigest()[:8]


def _mass(request: Mapping[str, Any] | None) -> float:
    pl = request.get("payload") if isinstance(request, Mapping) else None
    m = pl.get("mass") if isinstance(pl, Mapping) else 0.0
    return float(m) if finite_number(m) else 0.0


# -- the search --------------------------------------------------------------------------------
def _key(request: Mapping[str, Any]) -> str:
    return hashlib.sha1(json.dumps(request, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:20]


class _Cache:
    """Determined probes kept on disk (``<dir>/<digest>.json``: request and reply)."""

    def __init__(self, folder: Path | None):
        self.folder = folder
        if folder is not None:
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise ValueError(f"cannot make the probes' folder {str(folder)!r} ({exc.strerror or exc})") from None

    def get(self, request: Mapping[str, Any]) -> dict | None:
        if self.folder is None:
            return None
        try:
            obj = json.loads((self.folder / f"{_key(request)}.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if isinstance(obj, dict) and obj.get("request") == request and isinstance(obj.get("reply"), dict):
            return obj["reply"]
        return None

    def put(self, request: Mapping[str, Any], reply: Mapping[str, Any]) -> None:
        if self.folder is None:
            return
        p = self.folder / f"{_key(request)}.json"
        tmp = p.with_name(p.name + ".part")
        tmp.write_text(json.dumps({"request": request, "reply": reply}, separators=(",", ":")), encoding="utf-8")
        os.replace(tmp, p)


def _determined(reply: Mapping[str, Any]) -> bool:
    s = reply.get("status")
    return s in ("solved", "infeasible") or (
        s == "error" and (reply.get("error") or {}).get("code") == "invalid_request")


def _error_text(reply: Mapping[str, Any]) -> str:
    err = reply.get("error") if isinstance(reply.get("error"), Mapping) else {}
    field = f" [field {err['field']}]" if err.get("field") else ""
    return f"{err.get('code', reply.get('status'))}{field}: {err.get('message', reply.get('reason'))}"


class _Search:
    """The bracketing state of one case."""

    def __init__(self, case: Case, request: dict | str, axis: str, rng: AxisSettings, retries: int):
        self.case, self.axis, self.rng, self.retries = case, axis, rng, retries
        self.base = request if isinstance(request, dict) else None
        self.lo: tuple[float, dict, dict] | None = None  # value, request, reply
        self.hi: tuple[float, dict, dict] | None = None
        self.tries: dict[float, int] = {}
        self.queue: list[float] = []
        self.done: BoundaryRow | None = None
        self.probes = 0
        self.ends: dict[float, tuple[dict, dict]] = {}
        if self.base is None:
            self._finish("invalid", reason="the case is not a JSON object")
            return
        try:
            check_plain(self.base)  # numbers beyond floats, nesting, sizes: named as the planner names them
            axis_value(self.base, axis)
            with_axis_value(self.base, axis, rng.min)
        except InvalidRequest as exc:
            self._finish("invalid", reason=f"{exc.field + ': ' if exc.field else ''}{exc.message}")
            return
        except ValueError as exc:
            self._finish("invalid", reason=str(exc))
            return
        self.queue = [rng.min, rng.max]

    def request(self, value: float) -> dict:
        r = still_start(with_axis_value(self.base, self.axis, value))  # a locked leg: a start that keeps it still
        if isinstance(self.base.get("id"), str):
            r["id"] = f"{self.base['id'][:_ID_KEEP]}@{self.axis}={value:.6g}"
        return r

    def _finish(self, status: str, reason: str | None = None) -> None:
        lo, hi = (None if status == "infeasible_at_min" else self.lo), self.hi
        binding, detail = binding_limit(hi[2].get("reason")) if hi is not None else (None, None)
        rid = self.base.get("id") if isinstance(self.base, dict) else None
        self.done = BoundaryRow(
            id=rid if isinstance(rid, str) else None, name=self.case.name, axis=self.axis, status=status,
            max_value=lo[0] if lo is not None and status in ("bracketed", "solved_at_max") else None,
            bracket=(lo[0] if lo else None, hi[0] if hi else None), binding=binding, binding_detail=detail,
            lo_request=lo[1] if lo else None, hi_request=hi[1] if hi else None,
            lo_reply=lo[2] if lo else None, hi_reply=hi[2] if hi else None, probes=self.probes,
            reason=reason, family=case_family(self.base, self.axis), payload_mass=_mass(self.base),
            faults=(self.base.get("faults") or None) if isinstance(self.base, dict) else None)

    def take(self, probes: Sequence[tuple[float, dict, dict]]) -> None:
        """Record the replies of one round's probes (value, request, reply) and decide what
        comes next: a retry, the next bisection point, or the row."""
        for value, request, reply in probes:
            status = reply.get("status")
            if status == "error":
                if (reply.get("error") or {}).get("code") == "invalid_request":
                    self._finish("invalid", reason=f"probe at {self.axis} = {value:.6g}: {_error_text(reply)}")
                    return
                n = self.tries.get(value, 0) + 1
                self.tries[value] = n
                if n > self.retries:
                    self._finish("undetermined", reason=(f"probe at {self.axis} = {value:.6g} failed "
                                                         f"{n} times; last: {_error_text(reply)}"))
                    return
                self.queue.append(value)
            elif status == "solved":
                if self.lo is None or value > self.lo[0]:
                    self.lo = (value, request, reply)
            elif status == "infeasible":
                if self.hi is None or value < self.hi[0]:
                    self.hi = (value, request, reply)
            else:
                self._finish("undetermined", reason=f"probe at {self.axis} = {value:.6g}: reply status {status!r}")
                return
        if not self.queue:
            self._next()

    def _next(self) -> None:
        rng, lo, hi = self.rng, self.lo, self.hi
        if hi is not None and hi[0] <= rng.min:
            note = None
            if lo is not None:  # infeasible at min yet solved above: not one transition
                note = (f"solved at {self.axis} = {lo[0]:.6g} above the infeasible {hi[0]:.6g}: "
                        f"feasibility is not monotone along {self.axis}")
            self._finish("infeasible_at_min", reason=note)
        elif hi is None:
            self._finish("solved_at_max")
        elif hi[0] - lo[0] <= rng.tol * (1 + 1e-9):
            self._finish("bracketed")
        elif not lo[0] < 0.5 * (lo[0] + hi[0]) < hi[0]:  # no float between: as tight as a bracket gets
            self._finish("bracketed", reason=f"the bracket [{lo[0]!r}, {hi[0]!r}] holds no float between its ends")
        else:
            self.queue = [0.5 * (lo[0] + hi[0])]


def fault_cases(cases: Sequence[Case], faults: Sequence[Sequence[Mapping[str, Any]]]) -> list[Case]:
    """Each case healthy, then with each fault set of ``faults``
    (:func:`planner.analyses.faults.parse_faults`), named ``<name>__<fault set>`` (``idss__leg2-free``)
    and its id suffixed alike; with a locked drive every probe's start keeps that leg still
    (:func:`planner.analyses.faults.still_start`). A case that is no JSON object is kept once."""
    out = []
    for c in cases:
        if c.request is None:
            out.append(c)
            continue
        for fs in ([], *faults):
            r = with_faults(c.request, fs)
            if isinstance(r.get("id"), str):
                r["id"] = f"{r['id']}{FAULT_SEPARATOR}{fault_name(fs)}"
            out.append(Case(name=f"{c.name}{FAULT_SEPARATOR}{fault_name(fs)}", source=c.source,
                            text=json.dumps(r, separators=(",", ":")), request=r))
    return out


def _cell(row: BoundaryRow) -> str:
    """A row's boundary in a table cell: the value and what binds."""
    v = row.max_value
    if row.status == "bracketed":
        return f"{v:.3f} {row.binding or ''}".rstrip()
    if row.status == "solved_at_max":
        return f">={v:.3f}"
    if row.status == "infeasible_at_min":
        return f"none {row.binding or ''}".rstrip()
    return row.status


def format_fault_table(rows: Sequence[BoundaryRow]) -> str:
    """Rows of :func:`fault_cases` as one table per case: its healthy boundary, then per leg (1..6) the
    boundary with each single fault (the columns: the modes met, with a weak drive's scale), the
    limit binding above it; fault sets of several drives each on a line of their own."""
    cases: dict[str, dict[str, BoundaryRow]] = {}
    for r in rows:
        case, _, faults = r.name.rpartition(FAULT_SEPARATOR)
        cases.setdefault(case or r.name, {})[faults if case else "healthy"] = r
    lines = []
    for case, by in cases.items():
        healthy = by.get("healthy")
        unit = AXES.get(healthy.axis if healthy else rows[0].axis, "")
        lines.append(f"{case}: largest {rows[0].axis} [{unit}] captured, and the limit binding above it; "
                     f"healthy {_cell(healthy) if healthy else '-'}")
        single = {(r.faults[0]["leg"], fault_name(r.faults).split("-", 1)[1]): r
                  for r in by.values() if r.faults and len(r.faults) == 1}
        modes = sorted({m for _, m in single}, key=lambda m: FAULT_MODES.index(m.rstrip("0123456789.")))
        if single:
            width = max(18, *(len(_cell(r)) + 2 for r in single.values()))
            lines.append("leg  " + "".join(m.ljust(width) for m in modes).rstrip())
            for leg in sorted({leg for leg, _ in single}):
                lines.append(f"{leg:<5}" + "".join((_cell(single[(leg, m)]) if (leg, m) in single else "-").ljust(width)
                                                   for m in modes).rstrip())
        for name, r in by.items():
            if r.faults and len(r.faults) > 1:
                lines.append(f"{name}: {_cell(r)}")
    return "\n".join(lines)


def axis_range(axis: str, lo: float | None = None, hi: float | None = None, tol: float | None = None,
               settings: StudySettings | None = None) -> AxisSettings:
    """The search range of ``axis``: ``lo``, ``hi`` and ``tol`` in the axis's unit, each defaulting to
    planner/analyses/studies.toml ``[boundary.<axis>]`` (or ``settings``).

    Raises
    ------
    ValueError
        An unknown axis, or a range that is none (min below 0, max not above min, tol not positive).
    """
    if axis not in AXES:
        raise ValueError(f"axis {axis!r} is not one of {', '.join(AXES)}")
    d = (settings if settings is not None else study_settings()).axes[axis]
    out = AxisSettings(min=d.min if lo is None else lo, max=d.max if hi is None else hi,
                       tol=d.tol if tol is None else tol)
    # A bisection halves its bracket while a float lies between the ends: a width of two float
    # spacings at max is the finest any bracket of the range can reach.
    finest = 2.0 * float(np.spacing(out.max))
    if out.tol < finest:
        raise ValueError(f"tol {out.tol:g} is below the float resolution at max = {out.max:g} "
                         f"({finest:.3g}): no bisection gets that close")
    return out


def find_boundaries(cases: Sequence[Case], plan_many: PlanMany, *, axis: str = "closing_speed",
                    lo: float | None = None, hi: float | None = None, tol: float | None = None,
                    settings: StudySettings | None = None, overrides: Mapping[str, Any] | None = None,
                    cache: str | os.PathLike | None = None, progress: bool = True) -> list[BoundaryRow]:
    """Bracket each case's largest captured value along ``axis``.

    Parameters
    ----------
    cases : sequence of Case
        Capture requests (:func:`planner.analyses.cases.load_cases`).
    plan_many : PlanMany
        The runner (:class:`planner.analyses.runner.PlanMany`: ``service.batch.LocalPlanMany``
        or ``ZenohPlanMany``), called once per round with the probes of every open case; each
        determined probe is kept in ``cache`` as its reply comes.
    axis : str
        ``closing_speed``, ``lateral_speed`` (m/s) or ``rate`` (rad/s).
    lo, hi, tol : float, optional
        Smallest and largest value probed and the bracket width to reach, in the axis's unit
        (default: planner/analyses/studies.toml ``[boundary.<axis>]``).
    settings : StudySettings, optional
        Default: planner/analyses/studies.toml.
    overrides : dict, optional
        Command-line overrides (``model``, ``model_base``, ``timeout``, ``grid``) applied to
        every case first, see :func:`planner.analyses.cases.merge_overrides`.
    cache : path, optional
        Folder keeping every determined probe; a rerun reuses them (resume).
    progress : bool
        One line per round on stderr.

    Returns
    -------
    list of BoundaryRow
        In CASES order.

    Raises
    ------
    planner.analyses.runner.RunnerFailed
        The runner cannot go on (no worker starts, no service answers); the probes answered
        before are kept in ``cache``.
    """
    st = settings if settings is not None else study_settings()
    rng = axis_range(axis, lo, hi, tol, st)
    store = _Cache(Path(cache) if cache is not None else None)
    searches = [_Search(c, prepare_request(c, **(overrides or {})), axis, rng, st.retries) for c in cases]
    rnd = 0
    while True:
        open_ = [s for s in searches if s.done is None]
        if not open_:
            break
        rnd += 1
        batch: list[tuple[_Search, float, dict]] = []
        for s in open_:
            batch += [(s, v, s.request(v)) for v in s.queue]  # both ends in the first round
            s.queue = []
        cached = [store.get(r) for _, _, r in batch]
        todo = [i for i, c in enumerate(cached) if c is None]
        replies = list(cached)
        answered = 0
        for j, r in (plan_many([batch[i][2] for i in todo]) if todo else ()):
            i = todo[j]
            if not isinstance(r, dict):
                r = {"status": "error", "error": {"code": "internal", "field": None,
                                                  "message": f"not a reply: {type(r).__name__}"}}
            if replies[i] is None:
                answered += 1
                batch[i][0].probes += 1
            replies[i] = r
            if _determined(r):
                store.put(batch[i][2], r)  # as each reply comes: an interrupted round keeps it
        if answered != len(todo):
            raise RuntimeError(f"the runner answered {answered} of {len(todo)} requests")
        rounds: dict[int, list[tuple[float, dict, dict]]] = {}
        for (s, v, r), reply in zip(batch, replies):
            rounds.setdefault(id(s), []).append((v, r, reply))
        for s in open_:
            s.take(rounds[id(s)])
        if progress:
            n_done = sum(s.done is not None for s in searches)
            print(f"boundary: round {rnd}: {len(todo)} planned, {len(batch) - len(todo)} reused; "
                  f"{n_done} of {plural(len(searches), 'case')} done", file=sys.stderr, flush=True)
    return [s.done for s in searches]


@dataclasses.dataclass(frozen=True)
class BoundaryStudy:
    """A boundary study done (:func:`run_boundaries`): its rows, where they go, what was searched."""

    rows: list[BoundaryRow]
    path: Path
    settings: dict[str, Any]
    faults: bool = False

    def write(self) -> str:
        """Write the rows (:func:`write_boundaries`) and return the printed text: the rows, with
        faults their table (:func:`format_fault_table`) too, and the file written."""
        p = write_boundaries(self.rows, self.path, settings=self.settings)
        table = "\n\n" + format_fault_table(self.rows) if self.faults else ""
        return format_boundaries(self.rows) + table + f"\nboundaries: {p}  ({plural(len(self.rows), 'case')})"


def run_boundaries(cases: Sequence[Case], plan_many: PlanMany, path: str | os.PathLike, rng: AxisSettings, *,
                   axis: str = "closing_speed", faults: Sequence[Sequence[Mapping[str, Any]]] | None = None,
                   overrides: Mapping[str, Any] | None = None, cache: str | os.PathLike | None = None,
                   progress: bool = True, via: str = "local", source: str = "") -> BoundaryStudy:
    """``cli.py boundary``: each case (with ``faults``: healthy, then with each fault set,
    :func:`fault_cases`) bracketed along ``axis`` within ``rng`` (:func:`find_boundaries`); one
    line on stderr first. The rows are written by :meth:`BoundaryStudy.write`."""
    todo = fault_cases(cases, faults) if faults else list(cases)
    print(f"boundary: {plural(len(todo), 'case')} from {source or 'the cases'}"
          + (f" ({plural(len(cases), 'case')}, healthy and with {plural(len(faults), 'fault set')})" if faults else "")
          + f", {axis} in [{rng.min:g}, {rng.max:g}] to {rng.tol:g}" + " via zenoh" * (via == "zenoh"),
          file=sys.stderr, flush=True)
    rows = find_boundaries(todo, plan_many, axis=axis, lo=rng.min, hi=rng.max, tol=rng.tol, overrides=overrides,
                           cache=cache, progress=progress)
    return BoundaryStudy(rows=rows, path=Path(path), settings={"axis": axis, **vars(rng)}, faults=bool(faults))


# -- files -------------------------------------------------------------------------------------
def write_boundaries(rows: Sequence[BoundaryRow], path: str | os.PathLike, *,
                     settings: Mapping[str, Any] | None = None) -> Path:
    """Write ``{"axis", "unit", "settings", "rows": [...]}`` to ``path`` and each row's end
    replies to ``<path stem>.replies/<name>.lo.json`` / ``.hi.json`` (reply files ``check``
    reads; ``lo_reply_file``/``hi_reply_file`` are relative to the folder of ``path``)."""
    from ..reports.replyfiles import write_reply

    p = Path(path)
    folder = replies_folder(p)
    out = []
    for row in rows:
        files = {}
        for end, reply in (("lo", row.lo_reply), ("hi", row.hi_reply)):
            if reply is not None:
                f = write_reply(reply, folder / f"{row.name}.{end}.json")
                files[end] = os.path.relpath(f, p.parent)
        out.append(row.to_dict(files))
    axis = rows[0].axis if rows else None
    doc = {"axis": axis, "unit": AXES.get(axis or ""), "settings": dict(settings or {}), "rows": out}
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".part")
    tmp.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, p)
    return p


def probes_folder(path: str | os.PathLike) -> Path:
    """The probes' folder of a ``boundary -o OUT.json`` (``OUT.replies/probes/``), made.

    Raises
    ------
    ValueError
        It cannot be made (the reason said).
    """
    from ..reports.replyfiles import make_output_folder

    return make_output_folder(replies_folder(path) / "probes")


def replies_folder(path: str | os.PathLike) -> Path:
    """Where a ``boundary -o OUT.json`` keeps its replies: ``OUT.replies/`` (the probes in its
    ``probes/``)."""
    p = Path(path)
    return p.with_name(p.stem + ".replies")


def read_boundaries(path: str | os.PathLike) -> dict[str, Any]:
    """Read a ``boundary -o`` file.

    Raises
    ------
    ValueError
        Not such a file (no ``rows`` list).
    """
    obj = json.loads(Path(path).read_text(encoding="utf-8"))
    if not isinstance(obj, dict) or not isinstance(obj.get("rows"), list):
        raise ValueError(f"{path}: not a boundary file (no 'rows' list)")
    return obj


def format_boundaries(rows: Sequence[BoundaryRow]) -> str:
    """The printed table: one line per row, its name, status, bracket [lo, hi] in the axis's
    unit, and the binding limit (bracketed, infeasible at min) or the reason (otherwise)."""
    lines = []
    for r in rows:
        lo, hi = r.bracket
        span = f"[{'-' if lo is None else f'{lo:.4f}'}, {'-' if hi is None else f'{hi:.4f}'}] {AXES.get(r.axis, '')}"
        note = (r.binding or "") if r.status in ("bracketed", "infeasible_at_min") else (r.reason or "")
        lines.append(f"{r.name:<32} {r.status:<18} {span:<26} {note}".rstrip())
    return "\n".join(lines)
