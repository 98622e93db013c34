"""Failed drives in the studies: fault lists read from the command line, requests given faults.

* :func:`parse_faults` reads ``--faults``: ``single`` (every single fault in turn: each leg 1..6
  weak, free, shorted, locked) or an explicit list ``2:free,5:weak:0.5`` (those faults at once);
* :func:`parse_fault` reads one ``LEG:MODE[:SCALE]`` (the flight's ``--fault`` too);
* :func:`with_faults` gives a request its faults; with a locked drive the start twist is the
  nearest one that keeps the locked legs still (a brake that holds from latching:
  :func:`planner.problem.held_twist`), since a start that moves a locked leg is refused;
* :func:`fault_name` names a fault set in file names and tables (``leg2-free``).

Each fault is plain data, as a request's ``faults`` gives it, checked by
:meth:`planner.problem.Faults.from_request`, so a study refuses what the planner would, naming
its option.
"""
from __future__ import annotations

import copy
from typing import Any, Mapping, Sequence

import numpy as np

from models import default as default_params

from ..errors import InvalidRequest
from ..problem import FAULT_MODES, N_LEGS, Faults, held_twist
from .studies import StudySettings, study_settings

__all__ = ["SINGLE", "FAULT_SEPARATOR", "parse_fault", "parse_faults", "single_faults", "with_faults", "fault_name",
           "still_start"]

SINGLE = "single"
"""``--faults single``: every single fault in turn."""
FAULT_SEPARATOR = "__"
"""Between a case's name (or id) and its fault set's (``idss__leg2-free``) in the studies' cases."""


def _where(option: str) -> str:
    return f"{option}: " if option else ""


def parse_fault(text: str, option: str = "--faults", weak_scale: float | None = None) -> dict[str, Any]:
    """One fault ``LEG:MODE`` or ``LEG:weak:SCALE`` (``weak`` alone takes ``weak_scale``, default
    studies.toml ``[faults] weak_scale``) as a request's fault object.

    Raises
    ------
    ValueError
        Naming ``option``: a leg outside 1..6, an unknown mode, a scale outside (0, 1), a scale on
        another mode.
    """
    parts = [p.strip() for p in text.strip().split(":")]
    if len(parts) not in (2, 3) or not parts[0]:
        raise ValueError(f"{_where(option)}{text!r} is not LEG:MODE or LEG:weak:SCALE (e.g. 2:free, 5:weak:0.5)")
    try:
        leg = int(parts[0])
    except ValueError:
        raise ValueError(f"{_where(option)}the leg of {text!r} is not an integer in [1, {N_LEGS}]") from None
    if not 1 <= leg <= N_LEGS:
        raise ValueError(f"{_where(option)}leg {leg} of {text!r} is not in [1, {N_LEGS}]")
    mode = parts[1]
    if mode not in FAULT_MODES:
        raise ValueError(f"{_where(option)}unknown mode {mode!r} in {text!r} (known: {', '.join(FAULT_MODES)})")
    out: dict[str, Any] = {"leg": leg, "mode": mode}
    if len(parts) == 3:
        if mode != "weak":
            raise ValueError(f"{_where(option)}a scale applies to a weak drive only, not to {mode} ({text!r})")
        try:
            scale = float(parts[2])
        except ValueError:
            raise ValueError(f"{_where(option)}the torque_scale of {text!r} is not a number") from None
        out["torque_scale"] = scale
    elif mode == "weak":
        out["torque_scale"] = study_settings().weak_scale if weak_scale is None else weak_scale
    if mode == "weak" and not 0.0 < out["torque_scale"] < 1.0:
        raise ValueError(f"{_where(option)}a weak drive's torque_scale must lie in (0, 1), got {out['torque_scale']:g} "
                         f"({text!r})")
    return out


def single_faults(settings: StudySettings | None = None) -> list[list[dict[str, Any]]]:
    """Every single fault, legs 1..6 in order, each of weak (torque_scale ``[faults] weak_scale``),
    free, shorted, locked: 24 one-fault lists."""
    scale = (settings or study_settings()).weak_scale
    return [[{"leg": leg, "mode": mode, **({"torque_scale": scale} if mode == "weak" else {})}]
            for leg in range(1, N_LEGS + 1) for mode in FAULT_MODES]


def parse_faults(text: str, option: str = "--faults",
                 settings: StudySettings | None = None) -> list[list[dict[str, Any]]]:
    """``--faults``: ``single`` (:func:`single_faults`) or a comma-separated list of
    :func:`parse_fault` items, one fault set (at most one fault per leg).

    Raises
    ------
    ValueError
        Naming ``option`` and the item: an empty list, a bad item, a second fault on a leg.
    """
    text = text.strip()
    if text == SINGLE:
        return single_faults(settings)
    if not text:
        raise ValueError(f"{_where(option)}give {SINGLE!r} or a list LEG:MODE[,...] (e.g. 2:free,5:weak:0.5)")
    scale = (settings or study_settings()).weak_scale
    items = [parse_fault(t, option, scale) for t in text.split(",")]
    try:
        Faults.from_request(items)
    except InvalidRequest as exc:
        raise ValueError(f"{_where(option)}{exc.message}") from None
    return [items]


def fault_name(faults: Sequence[Mapping[str, Any]] | None) -> str:
    """A fault set's short name: ``healthy``, ``leg2-free``, ``leg5-weak0.5``, joined by ``+``."""
    if not faults:
        return "healthy"
    return "+".join(f"leg{f['leg']}-{f['mode']}" + (f"{f['torque_scale']:g}" if f["mode"] == "weak" else "")
                    for f in sorted(faults, key=lambda f: f["leg"]))


def still_start(request: Mapping[str, Any]) -> dict[str, Any]:
    """``request`` (a copy) whose start twist keeps its locked legs still (the projection of
    :func:`planner.problem.held_twist` with the request's model overrides), unchanged without a
    locked drive."""
    out = copy.deepcopy(dict(request))
    legs = np.zeros(N_LEGS, bool)
    for f in out.get("faults") or ():
        if isinstance(f, Mapping) and f.get("mode") == "locked" and isinstance(f.get("leg"), int) \
                and 1 <= f["leg"] <= N_LEGS:
            legs[f["leg"] - 1] = True
    start = out.get("start")
    if not legs.any() or not isinstance(start, Mapping) or "velocity" not in start:
        return out
    try:
        params = default_params().replace(out.get("model") or None)
        w = held_twist(params, start["pose"], start["velocity"], legs)
    except (ValueError, TypeError, IndexError, np.linalg.LinAlgError):
        return out  # a malformed request: the planner refuses it, naming the field
    out["start"] = {**start, "velocity": [float(x) for x in w]}
    return out


def with_faults(request: Mapping[str, Any], faults: Sequence[Mapping[str, Any]] | None) -> dict[str, Any]:
    """``request`` (a copy) with ``faults`` (none: its own faults removed) and, with a locked drive,
    the start twist that keeps it still (:func:`still_start`)."""
    out = {k: v for k, v in copy.deepcopy(dict(request)).items() if k != "faults"}
    if faults:
        out["faults"] = [dict(f) for f in faults]
    return still_start(out)
