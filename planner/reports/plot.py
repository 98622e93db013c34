"""Figures of plans, of envelope sweeps, of flights and of envelope studies (boundaries,
dispersions) (PNG, SVG or PDF by the file's extension).

matplotlib is imported only inside the plotting functions, so that a headless service that
imports the planner never pays for it, and only its object-oriented API is used (no pyplot,
no global backend switch): plotting from a script with an interactive backend is unaffected.
Every function returns its matplotlib Figure (a notebook shows it inline) and writes it to a
file only when given a path.
"""
from __future__ import annotations

import importlib
import logging
import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..limits import LIMITS, Limit, attitude_change
from .summary import drive_limits
from .text import plural

__all__ = ["plot_reply", "plot_envelope", "envelope_figure", "plot_flight", "plot_boundary", "plot_dispersion", "PLOT_FORMATS",
           "plotting_missing"]

log = logging.getLogger(__name__)

PLOT_FORMATS = (".png", ".svg", ".pdf")
"""The figure formats, by the file's suffix (matplotlib's savefig)."""


def plotting_missing() -> str | None:
    """Why no figure can be drawn here (matplotlib, the ``plot`` extra, is not installed), with
    what to do; None when it can."""
    try:
        importlib.import_module("matplotlib")
    except ModuleNotFoundError as exc:
        if exc.name != "matplotlib":
            raise
        return "install dockplan[plot] (pip install 'dockplan[plot]') for plots"
    return None

# Figure geometry: a plan's 8 panels in 4 rows of 2 at 150 dpi gives 1800 x 2175 px, legible on a
# README page and in a report; each row an optional part of the request adds (a floating base)
# makes it _EXTRA_ROW_IN taller (1800 x 2700 px with a base).
_REPLY_SIZE_IN = (12.0, 14.5)
_EXTRA_ROW_IN = 3.5
_FLIGHT_SIZE_IN = (12.0, 11.0)  # three rows of the reply's four
_ENVELOPE_SIZE_IN = (12.0, 9.0)
_DPI = 150
_LIMIT_STYLE = {"color": "0.25", "linestyle": "--", "linewidth": 1.0}
# A failed drive's torque (dash-dot, so it reads apart from the dashed limits) and its own bound
# (a weak drive's scaled tau_max, a locked drive's brake_torque: dotted, in the drive's colour).
_FAILED_STYLE = {"linestyle": "-.", "linewidth": 1.6}
_DRIVE_LIMIT_STYLE = {"linestyle": ":", "linewidth": 1.0}

def _limits_on(array: str) -> list[Limit]:
    """The registry's limits drawn on a reply array, in registry order."""
    return [lim for lim in LIMITS if lim.reply_array == array]


def _arr(reply: Mapping[str, Any], name: str, cols: int) -> np.ndarray | None:
    v = reply.get(name)
    if not isinstance(v, list) or not v:
        return None
    a = np.asarray(v, dtype=float)
    if a.ndim != 2 or a.shape[1] != cols:
        return None
    return a


def _limit(limits: Mapping[str, Any], name: str) -> float | None:
    v = limits.get(name)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _phases(ax, reply: Mapping[str, Any], label: bool = False) -> None:
    phases = reply.get("phases")
    if not isinstance(phases, list):
        return
    for i, p in enumerate(phases):
        if not isinstance(p, Mapping):
            continue
        t0, t1 = p.get("t_start"), p.get("t_end")
        if i > 0 and isinstance(t0, (int, float)):
            ax.axvline(float(t0), color="0.6", linewidth=0.8, linestyle=":")
        if label and isinstance(t0, (int, float)) and isinstance(t1, (int, float)):
            ax.text(0.5 * (t0 + t1), 1.0, str(p.get("kind", "")), transform=ax.get_xaxis_transform(),
                    ha="center", va="bottom", fontsize="small", color="0.35")
    rel = reply.get("release")
    if isinstance(rel, Mapping) and isinstance(rel.get("t"), (int, float)) and not isinstance(rel.get("t"), bool):
        # The separation's release: the vehicle leaves the ring here.
        ax.axvline(float(rel["t"]), color="tab:red", linewidth=1.0, linestyle="--")
        if label:
            ax.text(float(rel["t"]), 0.92, " release", transform=ax.get_xaxis_transform(), ha="left", va="top",
                    fontsize="small", color="tab:red")


def _save(fig, path: str | os.PathLike | None) -> Any:
    """The Figure, on a canvas (so that a notebook shows it inline), written to ``path`` when given."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    if path is not None:
        p = Path(path)
        if p.parent and not p.parent.exists():
            p.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(p, dpi=_DPI)
    return fig


def plot_reply(reply: Mapping[str, Any], path: str | os.PathLike | None = None, *,
               title: str | None = None) -> Any:
    """Draw a plan reply: ring pose, leg lengths, input speeds and torques with their limits,
    interface loads with theirs; with a floating base (the reply's ``base``) a fifth row: B's
    attitude and angular rate in I against base.angle_max and base.rate_max.

    Panels: ring centre [mm] against time; ring angles psi, theta, phi [deg]; leg lengths [m]
    with the stops L_min, L_max; input-link speeds [rad/s] with +-alpha_dot_max; torques [N m]
    with +-tau_max; interface loads as a percentage of their limits (axial, lateral, bending,
    torsion; the limits in the legend); each leg's Hooke joint angle [deg] with the cone; the
    singularity measure with its keep-out. Phase boundaries are dotted vertical lines. Limits come
    from the reply's ``limits``; a missing array leaves its panel empty with a note.

    Parameters
    ----------
    reply : dict
        A reply of service/API.md (status "solved" or with arrays; at least ``t``).
    path : path, optional
        Output file; the format follows its extension (.png, .svg, .pdf). None: none written.
    title : str, optional
        Defaults to the reply's kind, status, horizon and id.

    Raises
    ------
    ValueError
        When the reply has no samples (``t``) to draw.
    """
    from matplotlib.figure import Figure

    t = reply.get("t")
    if not isinstance(t, list) or len(t) < 2:
        raise ValueError(f"the reply has no trajectory to draw (status {reply.get('status')!r}, "
                         f"{'no t' if not isinstance(t, list) else f'{len(t)} samples'})")
    t = np.asarray(t, dtype=float)
    limits = reply.get("limits") if isinstance(reply.get("limits"), Mapping) else {}
    extra = [draw for present, draw in _EXTRA_ROWS if present(reply)]
    fig = Figure(figsize=(_REPLY_SIZE_IN[0], _REPLY_SIZE_IN[1] + _EXTRA_ROW_IN * len(extra)), layout="constrained")
    axes = fig.subplots(4 + len(extra), 2, sharex=True)
    legs = [f"leg {i}" for i in range(1, 7)]

    def missing(ax, what):
        ax.text(0.5, 0.5, f"no {what} in the reply", ha="center", va="center", transform=ax.transAxes)

    pose = _arr(reply, "pose", 6)
    ax = axes[0, 0]
    if pose is not None:
        # x_c spans the stroke (hundreds of mm), y_c and z_c a few: lateral on a twin axis.
        h1 = ax.plot(t, 1e3 * pose[:, 0], color="C0", label="x_c (left)")
        ax2 = ax.twinx()
        h2 = ax2.plot(t, 1e3 * pose[:, 1], color="C1", label="y_c (right)")
        h3 = ax2.plot(t, 1e3 * pose[:, 2], color="C2", label="z_c (right)")
        ax2.set_ylabel("lateral y_c, z_c [mm]")
        ax.legend(handles=h1 + h2 + h3, loc="best", fontsize="small")
    else:
        missing(ax, "pose")
    ax.set_ylabel("axial x_c [mm]")
    ax.set_title("ring centre (B)", pad=14)
    ax = axes[0, 1]
    if pose is not None:
        for k, lab in zip(range(3, 6), ("psi (roll)", "theta (pitch)", "phi (yaw)")):
            ax.plot(t, np.degrees(pose[:, k]), label=lab)
        ax.legend(loc="best", fontsize="small")
    else:
        missing(ax, "pose")
    ax.set_ylabel("ring angle [deg]")
    ax.set_title("ring orientation", pad=14)

    ax = axes[1, 0]
    L = _arr(reply, "leg_length", 6)
    if L is not None:
        ax.plot(t, L, label=legs)
        for name in (n for lim in _limits_on("leg_length") for n in lim.parameters):
            v = _limit(limits, name)
            if v is not None:
                ax.axhline(v, **_LIMIT_STYLE, label=f"{name} {v:g} m")
        ax.legend(loc="best", fontsize="x-small", ncol=2)
    else:
        missing(ax, "leg_length")
    ax.set_ylabel("leg length [m]")
    ax.set_title("leg lengths and stops")

    for ax, name, label in ((axes[1, 1], "alpha_dot", "input-link speed"), (axes[2, 0], "tau", "input-link torque")):
        (lim,) = _limits_on(name)
        lim_name, unit = lim.parameters[0], lim.checks[0].unit
        a = _arr(reply, name, 6)
        if a is not None:
            if name == "tau":
                _torque_curves(ax, reply, t, a)
            else:
                ax.plot(t, a, label=legs)
            v = _limit(limits, lim_name)
            if v is not None:
                ax.axhline(v, **_LIMIT_STYLE, label=f"+-{lim_name} {v:g} {unit}")
                ax.axhline(-v, **_LIMIT_STYLE)
            ax.legend(loc="best", fontsize="x-small", ncol=2)
        else:
            missing(ax, name)
        ax.set_ylabel(f"{label} [{unit}]")
        ax.set_title(f"{label}s and limit")

    ax = axes[2, 1]
    il = _arr(reply, "interface_load", 4)
    if il is not None:
        loads = _limits_on("interface_load")
        for lim in loads:
            name, unit, k = lim.name, lim.checks[0].unit, lim.column
            v = _limit(limits, lim.parameters[0])
            if v:
                ax.plot(t, 100 * np.abs(il[:, k]) / v, label=f"{name} (limit {v:g} {unit})")
            else:
                ax.plot(t, np.abs(il[:, k]), label=f"{name} [{unit}] (no limit given)")
        if any(_limit(limits, lim.parameters[0]) for lim in loads):
            ax.axhline(100.0, **_LIMIT_STYLE)
        ax.legend(loc="best", fontsize="x-small")
    else:
        missing(ax, "interface_load")
    ax.set_ylabel("|interface load| [% of limit]")
    ax.set_title("interface loads on the target (R axes)")

    _joint_panels(axes[3, 0], axes[3, 1], reply, t, pose, limits, legs, missing)
    for row, draw in enumerate(extra, start=4):
        draw(axes[row, 0], axes[row, 1], reply, t, missing)

    for k, ax in enumerate(axes.flat):
        _phases(ax, reply, label=k == 0)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    if title is None:
        bits = [str(reply.get("kind", "plan")), str(reply.get("status", ""))]
        if isinstance(reply.get("horizon"), (int, float)):
            bits.append(f"horizon {reply['horizon']:.2f} s")
        if reply.get("id") is not None:
            bits.append(f"id {reply['id']}")
        title = "dockplan: " + ", ".join(b for b in bits if b)
    fig.suptitle(title)
    return _save(fig, path)


def _torque_curves(ax, reply: Mapping[str, Any], t: np.ndarray, tau: np.ndarray) -> None:
    """Each drive's torque (N, 6) [N m]; a failed drive's dashed and labelled with its mode, a weak
    drive's scaled bound and a locked drive's brake bound (brake_torque) drawn in its colour."""
    for j, (mode, bound) in enumerate(drive_limits(reply)):
        color = f"C{j}"
        if mode == "healthy":
            ax.plot(t, tau[:, j], color=color, label=f"leg {j + 1}")
            continue
        ax.plot(t, tau[:, j], color=color, **_FAILED_STYLE, label=f"leg {j + 1} ({mode})")
        if bound is not None:
            what = "brake_torque" if mode == "locked" else "scaled tau_max"
            ax.axhline(bound, color=color, **_DRIVE_LIMIT_STYLE, label=f"leg {j + 1} {what} {bound:g} N m")
            ax.axhline(-bound, color=color, **_DRIVE_LIMIT_STYLE)


def _joint_panels(ax_cone, ax_det, reply: Mapping[str, Any], t: np.ndarray, pose: np.ndarray | None,
                  limits: Mapping[str, Any], legs: list[str], missing) -> None:
    """The limits no reply array carries, from the pose by the model the reply was planned
    with (its ``model_overrides``): the larger of each leg's two Hooke joint angles (base, ring)
    [deg] against ``cone``, and the singularity measure det(A)/det(A_home) against
    ``singularity_margin``."""
    import models

    if pose is None:
        missing(ax_cone, "pose")
        missing(ax_det, "pose")
    else:
        try:
            params = models.default().replace(reply.get("model_overrides") or None)
        except (ValueError, TypeError):  # overrides this planner would refuse: the default model
            params = models.default()
        F = models.Model(params).functions
        n = len(t)
        ik = F["inverse_kinematics"].map(n)(pose.T)
        angle = np.maximum(np.array(ik[3]).T, np.array(ik[4]).T)
        ax_cone.plot(t, np.degrees(angle), label=legs)
        v = _limit(limits, "cone")
        if v is not None:
            ax_cone.axhline(np.degrees(v), **_LIMIT_STYLE, label=f"cone {np.degrees(v):.0f} deg")
        ax_cone.legend(loc="best", fontsize="x-small", ncol=2)
        ax_det.plot(t, np.array(F["singularity"].map(n)(pose.T)).ravel(), color="C0", label="det(A) / det(A_home)")
        v = _limit(limits, "singularity_margin")
        if v is not None:
            ax_det.axhline(v, **_LIMIT_STYLE, label=f"singularity_margin {v:g}")
        ax_det.legend(loc="best", fontsize="x-small")
    ax_cone.set_ylabel("Hooke joint angle [deg]")
    ax_cone.set_title("leg angle to the axis (larger of base and ring joint) and cone")
    ax_det.set_ylabel("det ratio [-]")
    ax_det.set_title("singularity measure and keep-out")


def _base_panel(ax, t: np.ndarray, series: np.ndarray | None, labels: tuple[str, ...], total: tuple[str, np.ndarray],
                limit: tuple[str, float | None], unit: str, missing, what: str) -> None:
    """One panel of the base's row: three components [deg or deg/s] of ``series`` (N, 3, in rad
    or rad/s), their ``total`` (label, (N,)) in black and ``limit`` (name, value) dashed."""
    if series is None:
        missing(ax, what)
        return
    for k, lab in enumerate(labels):
        ax.plot(t, np.degrees(series[:, k]), label=lab)
    ax.plot(t, np.degrees(total[1]), color="k", label=total[0])
    if limit[1] is not None:
        ax.axhline(np.degrees(limit[1]), **_LIMIT_STYLE, label=f"{limit[0]} {np.degrees(limit[1]):.3g} {unit}")
    ax.legend(loc="best", fontsize="x-small")


def _base_row(ax_angle, ax_rate, reply: Mapping[str, Any], t: np.ndarray, missing) -> None:
    """A floating base's row: B's attitude in I [deg] (its three angles and the attitude change,
    the angle of R_IB, against ``base.angle_max``) and B's angular velocity [deg/s] (components
    in I and |omega| against ``base.rate_max``)."""
    base = reply.get("base") if isinstance(reply.get("base"), Mapping) else {}
    pose, vel = _arr(reply, "base_pose", 6), _arr(reply, "base_velocity", 6)
    _base_panel(ax_angle, t, None if pose is None else pose[:, 3:6], ("psi_B (roll)", "theta_B (pitch)", "phi_B (yaw)"),
                ("attitude change", attitude_change(pose[:, 3:6]) if pose is not None else None),
                ("angle_max", _limit(base, "angle_max")), "deg", missing, "base_pose")
    ax_angle.set_ylabel("B attitude in I [deg]")
    ax_angle.set_title("the active vehicle's attitude (I = B at t = 0)")
    _base_panel(ax_rate, t, None if vel is None else vel[:, 3:6], ("omega_x", "omega_y", "omega_z"),
                ("|omega|", np.linalg.norm(vel[:, 3:6], axis=1) if vel is not None else None),
                ("rate_max", _limit(base, "rate_max")), "deg/s", missing, "base_velocity")
    ax_rate.set_ylabel("B angular velocity in I [deg/s]")
    ax_rate.set_title("the active vehicle's rate")


# The rows an optional part of a request adds to a plan's figure, below the mechanism's four (a floating base;
# failed drives the same way): (whether the reply has the part, draw(left axes, right axes, reply, t, missing)).
_EXTRA_ROWS = ((lambda reply: isinstance(reply.get("base"), Mapping), _base_row),)


# Envelope panels: pairs of summary columns (x, y) whose cells show the fraction solved.
_ENVELOPE_PANELS = (
    ("closing_speed", "payload_mass", "closing speed [m/s]", "payload mass [t]"),
    ("lateral_offset", "lateral_speed", "lateral offset [m]", "lateral speed [m/s]"),
    ("tilt_deg", "roll_deg", "pitch/yaw misalignment [deg]", "roll misalignment [deg]"),
    ("rate_deg_s", "payload_mass", "angular rate |omega| [deg/s]", "payload mass [t]"),
)


def envelope_figure(summary_csv: str | os.PathLike, path: str | os.PathLike) -> str:
    """``cli.py envelope --plot SUMMARY.csv FILE.png``: a batch's ``summary.csv`` drawn by
    :func:`plot_envelope` into ``path``; returns its counts line (:func:`planner.reports.summary.format_counts`).

    Raises
    ------
    ValueError, OSError
        The summary cannot be read, or the figure not drawn (the summary named).
    """
    from .summary import format_counts, read_summary

    try:
        rows = read_summary(summary_csv)
    except (OSError, ValueError) as exc:
        raise type(exc)(f"{str(summary_csv)!r}: {exc.strerror if isinstance(exc, OSError) and exc.strerror else exc}") \
            from None
    try:
        plot_envelope(rows, path)
    except ValueError as exc:
        raise ValueError(f"{summary_csv}: {exc}") from None
    return format_counts(rows)


def plot_envelope(rows: Sequence[Mapping[str, Any]], path: str | os.PathLike | None = None, *,
                  title: str | None = None) -> Any:
    """Which cases of an envelope sweep are feasible: four panels over pairs of contact
    conditions (closing speed and payload mass, lateral offset and speed, misalignments,
    angular rate and payload mass); each grid point is coloured by the fraction of the cases
    at it (over all other conditions) that were solved, and labelled "solved/total".

    Parameters
    ----------
    rows : sequence of dict
        Summary rows (:func:`planner.reports.summary.read_summary` of a batch's summary.csv).
    path : path, optional
        Output file (.png, .svg, .pdf). None: none written.

    Raises
    ------
    ValueError
        When no row carries the contact columns.
    """
    from matplotlib.figure import Figure

    rows = [r for r in rows if r.get("closing_speed") is not None]
    if not rows:
        raise ValueError("no case in the summary has contact conditions (closing_speed ...): "
                         "is it the summary.csv of an envelope batch?")
    fig = Figure(figsize=_ENVELOPE_SIZE_IN, layout="constrained")
    axes = fig.subplots(2, 2)
    sc = None
    for ax, (xk, yk, xl, yl) in zip(axes.flat, _ENVELOPE_PANELS):
        cells: dict[tuple[float, float], list[int]] = {}
        for r in rows:
            x, y = r.get(xk), r.get(yk)
            if x is None or y is None:
                continue
            x, y = round(float(x), 6), round(float(y), 6)
            if yk == "payload_mass":
                y = round(y / 1000.0, 6)
            c = cells.setdefault((x, y), [0, 0])
            c[0] += r.get("status") == "solved"
            c[1] += 1
        if not cells:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
            continue
        xs = np.array([k[0] for k in cells])
        ys = np.array([k[1] for k in cells])
        frac = np.array([v[0] / v[1] for v in cells.values()])
        sc = ax.scatter(xs, ys, c=frac, cmap="RdYlGn", vmin=0.0, vmax=1.0, s=600, marker="s",
                        edgecolors="0.3")
        cmap = sc.get_cmap()
        for (x, y), (ok, n) in cells.items():
            r, g, b, _ = cmap(ok / n)
            dark = 0.2126 * r + 0.7152 * g + 0.0722 * b < 0.5  # relative luminance of the cell
            ax.annotate(f"{ok}/{n}", (x, y), ha="center", va="center", fontsize="small",
                        color="white" if dark else "black")
        for axis, vals in ((ax.set_xticks, xs), (ax.set_yticks, ys)):
            u = np.unique(vals)
            if len(u) <= 8:
                axis(u)
        ax.margins(0.25)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.grid(True, alpha=0.3)
    if sc is not None:
        fig.colorbar(sc, ax=axes, shrink=0.6, label="fraction of cases solved")
    n_ok = sum(r.get("status") == "solved" for r in rows)
    n_inf = sum(r.get("status") == "infeasible" for r in rows)
    fig.suptitle(title or f"dockplan envelope: {n_ok} solved, {n_inf} infeasible, "
                          f"{len(rows) - n_ok - n_inf} error, of {plural(len(rows), 'case')}")
    return _save(fig, path)


def plot_flight(flight: Any, path: str | os.PathLike | None = None, *,
                title: str | None = None) -> Any:
    """Draw a flight (:class:`planner.flight.mockup.Flight`): planned against flown.

    Panels: ring centre [mm] (x_c left, y_c and z_c on a twin axis); ring angles [deg]; linear
    velocity [mm/s]; angular velocity [deg/s]; commanded torques [N m] with +-tau_max (a drive
    failed in flight: also what it gave, dash-dot); leg lengths [m] with the stops. Flown (true) states and commanded torques are solid, the plan
    in charge at each instant dashed (it jumps where a replan takes over). Replans are marked
    at the bottom of each panel: grey when the new plan was used, red when not.

    Parameters
    ----------
    flight : planner.flight.mockup.Flight
    path : path, optional
        Output file; the format follows its extension (.png, .svg, .pdf). None: none written.
    title : str, optional
        Defaults to closed/open loop, the end speed and rate and the verdict.

    Raises
    ------
    ValueError
        When the flight has fewer than two instants.
    """
    from matplotlib.figure import Figure

    t = np.asarray(flight.t, float)
    if len(t) < 2:
        raise ValueError(f"the flight has no trajectory to draw ({len(t)} instants)")
    tc = t[:-1]  # control instants (the commanded torque holds from each to the next)
    X, ref, U, Up = (np.asarray(a, float) for a in (flight.x, flight.reference, flight.tau, flight.tau_plan))
    limits = flight.plans[0].get("limits") or {} if flight.plans else {}
    fig = Figure(figsize=_FLIGHT_SIZE_IN, layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    dashed = {"linestyle": "--", "linewidth": 1.0}

    def pair(ax, k, scale, color, label):
        ax.plot(t, scale * X[:, k], color=color, label=f"{label} flown")
        ax.plot(tc, scale * ref[:, k], color=color, **dashed, label=f"{label} planned")

    ax = axes[0, 0]
    pair(ax, 0, 1e3, "C0", "x_c")
    ax2 = ax.twinx()
    pair(ax2, 1, 1e3, "C1", "y_c")
    pair(ax2, 2, 1e3, "C2", "z_c")
    ax2.set_ylabel("lateral y_c, z_c [mm]")
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="best", fontsize="x-small", ncol=2)
    ax.set_ylabel("axial x_c [mm]")
    ax.set_title("ring centre (B)")
    for ax, ks, scale, unit, names, what in (
            (axes[0, 1], range(3, 6), 180.0 / math.pi, "deg", ("psi", "theta", "phi"), "ring angles"),
            (axes[1, 0], range(6, 9), 1e3, "mm/s", ("v_x", "v_y", "v_z"), "linear velocity (B)"),
            (axes[1, 1], range(9, 12), 180.0 / math.pi, "deg/s", ("omega_x", "omega_y", "omega_z"),
             "angular velocity (B)")):
        for c, (k, name) in enumerate(zip(ks, names)):
            pair(ax, k, scale, f"C{c}", name)
        ax.legend(loc="best", fontsize="x-small", ncol=2)
        ax.set_ylabel(f"{what.split(' (')[0]} [{unit}]")
        ax.set_title(what)

    ax = axes[2, 0]
    for j in range(6):
        ax.step(tc, U[:, j], where="post", color=f"C{j}", linewidth=0.8, label=f"leg {j + 1}")
        ax.plot(tc, Up[:, j], color=f"C{j}", **dashed)
    for d in (flight.events.faults if getattr(flight, "events", None) else ()):  # what a failed drive gave
        j = d.fault["leg"] - 1
        ax.step(tc, np.asarray(flight.given, float)[:, j], where="post", color=f"C{j}", **_FAILED_STYLE,
                label=f"leg {j + 1} given ({d.fault['mode']} from {d.t:g} s)")
    v = _limit(limits, "tau_max")
    if v is not None:
        ax.axhline(v, **_LIMIT_STYLE, label=f"+-tau_max {v:g} N m")
        ax.axhline(-v, **_LIMIT_STYLE)
    ax.legend(loc="best", fontsize="x-small", ncol=2)
    ax.set_ylabel("torque [N m]")
    ax.set_title("commanded (solid) and planned (dashed) torques")

    ax = axes[2, 1]
    L = np.asarray(flight.legs, float)
    ax.plot(t, L, label=[f"leg {i}" for i in range(1, 7)])
    for name in ("L_min", "L_max"):
        v = _limit(limits, name)
        if v is not None:
            ax.axhline(v, **_LIMIT_STYLE, label=f"{name} {v:g} m")
    ax.legend(loc="best", fontsize="x-small", ncol=2)
    ax.set_ylabel("leg length [m]")
    ax.set_title("leg lengths and stops")

    for ax in axes.flat:
        for r in flight.replans:
            ax.axvline(r.t, ymax=0.04, color="0.5" if r.used else "red", linewidth=1.0)
        ax.grid(True, alpha=0.3)
    for ax in axes[2]:
        ax.set_xlabel("t [s]")
    if title is None:
        m = flight.margins
        title = (f"dockplan flight, {'closed' if flight.closed_loop else 'open'} loop: end speed "
                 f"{m.end_speed * 1e3:.2f} mm/s, rate {math.degrees(m.end_rate):.4f} deg/s, "
                 + ("within the targets" if m.met else "missed: " + "; ".join(m.failures)))
    fig.suptitle(title, fontsize="medium")
    return _save(fig, path)


# -- envelope studies (planner.analyses.boundary, planner.analyses.montecarlo) -----------------------------------
_STUDY_SIZE_IN = (12.0, 6.0)
# One marker per binding limit (cycled in this order over the names met in a figure).
_BINDING_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "h")
_AXIS_LABELS = {"closing_speed": "max closing speed [m/s]", "lateral_speed": "max lateral speed [m/s]",
                "rate": "max angular rate |omega| [rad/s]"}


def _family_label(request: Mapping[str, Any] | None, axis: str) -> str:
    """The contact conditions of a case family, shortly: lateral offset, tilt, roll, and the
    other twist components than the axis."""
    start = (request or {}).get("start") or {}
    try:
        q = np.asarray(start.get("pose"), dtype=float)
        w = np.asarray(start.get("velocity", [0.0] * 6), dtype=float)
        assert q.shape == (6,) and w.shape == (6,)
    except (TypeError, ValueError, AssertionError):
        return "?"
    parts = [f"d {math.hypot(q[1], q[2]):.2f} m", f"tilt {math.degrees(math.hypot(q[4], q[5])):.1f} deg",
             f"roll {math.degrees(abs(q[3])):.1f} deg"]
    if axis != "closing_speed":
        parts.append(f"v {-w[0]:.3f} m/s")
    if axis != "lateral_speed":
        parts.append(f"lat {math.hypot(w[1], w[2]):.3f} m/s")
    if axis != "rate":
        parts.append(f"rate {math.degrees(np.linalg.norm(w[3:])):.2f} deg/s")
    base = (request or {}).get("base")
    if isinstance(base, Mapping) and isinstance(base.get("mass"), (int, float)):
        parts.append(f"base {base['mass'] / 1000:g} t")
    if isinstance((request or {}).get("model"), Mapping) and request["model"]:
        parts.append(", ".join(f"{k}={v}" for k, v in request["model"].items()))
    return ", ".join(parts)


def plot_boundary(rows: Sequence[Mapping[str, Any]], path: str | os.PathLike | None = None, *,
                  title: str | None = None) -> Any:
    """The boundary of each case against the vehicle mass, one line per case family, each
    point marked by the limit that binds at its upper end; the bracket [lo, hi] as an error
    bar. A case still solved at the largest value probed is drawn there with an up-arrow; one
    infeasible already at the smallest, at it with a cross; an undetermined one (a probe kept
    failing) as an open circle at the bracket it had reached.

    Parameters
    ----------
    rows : sequence of dict
        The rows of a ``boundary -o`` file (:meth:`planner.analyses.boundary.BoundaryRow.to_dict`).
    path : path, optional
        Output file (.png, .svg, .pdf). None: none written.

    Raises
    ------
    ValueError
        No row has a bracket end.
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    rows = [r for r in rows if r.get("bracket") and any(v is not None for v in r["bracket"])]
    if not rows:
        raise ValueError("no case has a bracket to draw (all undetermined or invalid)")
    axis = rows[0].get("axis", "closing_speed")
    fig = Figure(figsize=_STUDY_SIZE_IN, layout="constrained")
    ax = fig.subplots()
    families: dict[str, list[Mapping[str, Any]]] = {}
    for r in rows:
        families.setdefault(str(r.get("family", "")), []).append(r)
    bindings = sorted({str(r.get("binding")) for r in rows if r.get("binding") and r.get("status") == "bracketed"})
    marker = {b: _BINDING_MARKERS[i % len(_BINDING_MARKERS)] for i, b in enumerate(bindings)}
    colors = [f"C{i % 10}" for i in range(len(families))]
    for color, (fam, rs) in zip(colors, families.items()):
        rs = sorted(rs, key=lambda r: float(r.get("payload_mass") or 0.0))
        xs, ys = [], []
        for r in rs:
            m = float(r.get("payload_mass") or 0.0) / 1000.0
            lo, hi = r["bracket"]
            if r.get("status") == "solved_at_max":
                ax.plot([m], [lo], marker="^", color=color, markersize=10, linestyle="none")
                y = lo
            elif r.get("status") == "infeasible_at_min":
                ax.plot([m], [hi], marker="x", color=color, markersize=10, linestyle="none")
                y = hi
            elif r.get("status") == "undetermined":  # the bracket reached before a probe kept failing
                if lo is None or hi is None:
                    continue
                y = lo
                ax.errorbar([m], [lo], yerr=[[0.0], [hi - lo]], color=color, capsize=3, linestyle="none")
                ax.plot([m], [lo], marker="o", markerfacecolor="none", color=color, markersize=9, linestyle="none")
            else:
                y = lo
                ax.errorbar([m], [lo], yerr=[[0.0], [hi - lo]], color=color, capsize=3, linestyle="none")
                ax.plot([m], [lo], marker=marker.get(str(r.get("binding")), "o"), color=color, markersize=8,
                        linestyle="none", markeredgecolor="0.2")
            xs.append(m)
            ys.append(y)
        src = rs[0].get("lo_request") or rs[0].get("hi_request")
        ax.plot(xs, ys, color=color, linewidth=1.2, label=_family_label(src, axis))
    handles = [Line2D([], [], marker=marker[b], color="0.4", linestyle="none", markersize=8, label=f"binding: {b}")
               for b in bindings]
    handles += [Line2D([], [], marker="^", color="0.4", linestyle="none", markersize=8, label="solved at --max"),
                Line2D([], [], marker="x", color="0.4", linestyle="none", markersize=8, label="infeasible at --min"),
                Line2D([], [], marker="o", markerfacecolor="none", color="0.4", linestyle="none", markersize=8,
                       label="undetermined (bracket so far)")]
    leg = ax.legend(loc="lower right", fontsize="small", title="case family")
    ax.add_artist(leg)
    ax.legend(handles=handles, loc="lower left", fontsize="small")
    ax.set_xlabel("vehicle mass [t]")
    ax.set_ylabel(_AXIS_LABELS.get(axis, axis))
    ax.grid(True, alpha=0.3)
    ax.set_ylim(bottom=0.0)
    fig.suptitle(title or f"dockplan capture boundary: {plural(len(rows), 'case')}, "
                          f"{plural(len(families), 'family', 'families')} (bar: the bracket, solved below, infeasible "
                          "on top)")
    return _save(fig, path)


def plot_dispersion(report: Mapping[str, Any], path: str | os.PathLike | None = None, *,
                    title: str | None = None) -> Any:
    """A dispersion study: left, each check's margin over the solved samples (bar from the 5th
    to the 95th percentile, dot at the median, tick at the minimum); right, the samples over
    the first two dispersed quantities, captured ones coloured by their least margin,
    infeasible ones as red crosses, errors as grey squares.

    Parameters
    ----------
    report : dict
        :func:`planner.analyses.montecarlo.dispersion_report`'s (``report.json``).
    path : path, optional
        Output file (.png, .svg, .pdf). None: none written.

    Raises
    ------
    ValueError
        No sample has a result.
    """
    from matplotlib.figure import Figure

    samples = [s for s in report.get("samples", []) if s.get("status") != "missing"]
    if not samples:
        raise ValueError("no sample has a result yet")
    fig = Figure(figsize=_STUDY_SIZE_IN, layout="constrained")
    ax1, ax2 = fig.subplots(1, 2, width_ratios=(1.0, 1.2))
    margins = report.get("margins") or {}
    keys = sorted(margins, key=lambda k: margins[k]["percentiles"].get("50", 0.0), reverse=True)
    for i, k in enumerate(keys):
        p = margins[k]["percentiles"]
        lo, hi = p.get("5", p.get("0")), p.get("95", p.get("100"))
        ax1.plot([lo, hi], [i, i], color="C0", linewidth=6, solid_capstyle="butt", alpha=0.6)
        ax1.plot([p.get("50")], [i], "o", color="C0")
        ax1.plot([p.get("0")], [i], "|", color="C3", markersize=14, markeredgewidth=2)
        if p.get("0", 0.0) > 1.0:  # off the axis (the singularity keep-out's ratio can exceed 2)
            ax1.annotate(f"min {p['0']:.2f} >", (1.03, i), ha="right", va="center", fontsize="small", color="0.3")
    ax1.set_yticks(range(len(keys)), keys)
    ax1.axvline(0.0, color="C3", linewidth=1.0)
    ax1.set_xlim(-0.05, 1.05)
    ax1.set_xlabel("margin: fraction of the limit left (re-simulated)")
    ax1.set_title("margins of the captured samples (p5-p95, median, min)", fontsize="medium")
    ax1.grid(True, axis="x", alpha=0.3)
    qs = [d["quantity"] for d in report["study"]["dispersions"]]
    units = {d["quantity"]: d.get("unit", "") for d in report["study"]["dispersions"]}
    qx = "closing_speed" if "closing_speed" in qs else qs[0]
    qy = "payload_mass" if "payload_mass" in qs and qx != "payload_mass" else ([q for q in qs if q != qx] or [qx])[0]
    solved = [s for s in samples if s["status"] == "solved"]
    sc = None
    if solved:
        sc = ax2.scatter([s["values"][qx] for s in solved], [s["values"][qy] for s in solved],
                         c=[s["min_margin"] if s["min_margin"] is not None else np.nan for s in solved],
                         cmap="viridis", vmin=0.0, vmax=max(0.3, max((s["min_margin"] or 0.0) for s in solved)),
                         s=30, edgecolors="0.3", linewidths=0.4)
        fig.colorbar(sc, ax=ax2, label="least margin of a captured sample")
    for status, mk, col, lab in (("infeasible", "x", "C3", "infeasible"), ("error", "s", "0.5", "error")):
        ss = [s for s in samples if s["status"] == status]
        if ss:
            ax2.scatter([s["values"][qx] for s in ss], [s["values"][qy] for s in ss], marker=mk, color=col,
                        s=40, label=f"{lab} ({len(ss)})")
    if any(s["status"] != "solved" for s in samples):
        ax2.legend(loc="best", fontsize="small")
    ax2.set_xlabel(f"{qx} [{units.get(qx, '')}]")
    ax2.set_ylabel(f"{qy} [{units.get(qy, '')}]")
    ax2.grid(True, alpha=0.3)
    cap = report.get("capture") or {}
    if cap.get("probability") is not None:
        head = (f"P(capture within every limit) = {cap['probability']:.3f} ({cap['captured']}/{cap['determined']}), "
                f"{int(round(100 * cap['confidence']))} % Wilson [{cap['wilson'][0]:.3f}, {cap['wilson'][1]:.3f}]")
    else:
        head = "no sample determined"
    s = report["study"]
    fig.suptitle(title or f"dockplan dispersion study, {s['n']} samples ({s['sampler']}, seed {s['seed']}): {head}")
    return _save(fig, path)
