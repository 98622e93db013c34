"""The flight-software mockup: a capture plan flown in closed loop on a plant, as a flight computer would.

The flight computer senses the state (:class:`Sensor`: white noise on the true state), commands
``tau_cmd = tau(s) - gain(s) . e`` at ``control_rate`` (held constant over each cycle), with
``e = (pose_meas - pose(s), velocity_meas - velocity(s))`` (12,), every array linear between
samples, and every ``1 / replan_rate`` seconds sends a replan request through the plan function
its caller gives (:data:`PlanFunction`: :func:`planner.api.plan_request` in this process, or a
planner service's over Zenoh, ``service.batch.zenoh_plan_function``): a capture from the sensed
state with the time left as
``duration``, ``continue`` = the plan it flies and the time into it, ``start.hold`` = the time it
budgets for the reply. It flies the old plan on until ``hold``, then the new plan (at its own
time ``hold``). A reply that is not solved leaves the old plan in charge (and is recorded).
Past a plan's end its last sample holds (the last gain holds the vehicle at rest).

The simulated clock waits for the planner: a reply that took longer than ``hold`` of wall time is
still used at ``hold`` (it is flagged ``late``), so a flight is reproducible on a loaded machine.

The gains are the reply's (``"gain"`` in ``reply.fields``), designed by the planner for this
control rate (service/API.md, "Closed loop"); a reply without them cannot be flown in closed
loop and is not used.

:func:`format_flight` is the printed account of a flight (end state, margins, replans).

With a floating base (the request's ``base``) the plant carries two free bodies and its state is
(24,): the relative state, B's twist nu = (V_B, Omega) in B axes and B's pose in I (the frame B
occupied at the flight's start). The flight computer senses all of it (the encoders the relative
state, the active vehicle's navigation B's twist and attitude), commands on the relative state
alone (the gains act on it), and replans with the base as it knows it: the declared mass
properties, with B's sensed twist as ``base.velocity`` (each replan's frame I is B at its
sensing). The flight is judged as without a base, plus B's peak rate and attitude change against
the request's ``base.rate_max`` and ``base.angle_max`` when it sets them.

Shapes: state x = (q (6), w (6)), pose q = (x, y, z, psi, theta, phi) [m, rad], twist
w = (v, omega) in B [m/s, rad/s] (a floating base: (24,), above); torques (6,) [N m]; gains (6, 12).
"""
from __future__ import annotations

import copy
import dataclasses
import math
import time
from typing import Any, Callable, Mapping, Protocol, Sequence

import numpy as np

from ..limits import attitude_change
from .settings import FlightSettings, flight_settings

__all__ = ["Plant", "Noise", "parse_noise", "Sensor", "Reference",
           "Replan", "Margins", "Flight", "FlightError", "PlanFunction", "fly", "replan_request",
           "interface_components", "format_flight", "BASE_STATE", "fly_through", "flight_request"]

BASE_STATE = 24
"""The plant's state length with a floating base: (q, w, nu, B's pose in I) (module docstring)."""

PlanFunction = Callable[[Mapping[str, Any]], dict]
"""A request (dict) in, the service/API.md reply (dict) out; never raises for a refusal."""

class FlightError(ValueError):
    """A flight that cannot start: the request is no capture, or its first plan was not solved
    (``reply``: that reply; None for a request that is no capture); or, ``failed``, the plan
    function itself failed (no route to a service, a bad endpoint)."""

    def __init__(self, message: str, reply: Mapping[str, Any] | None = None, failed: bool = False):
        super().__init__(message)
        self.reply = reply
        self.failed = failed

    @property
    def code(self) -> int:
        """The command line's exit code (:mod:`planner.reports.exits`): the first reply's, 4 when the
        plan function failed, else 2 (an input refused)."""
        from ..reports.exits import EXIT_ERROR, EXIT_INVALID, exit_code

        return exit_code(self.reply) if self.reply else (EXIT_ERROR if self.failed else EXIT_INVALID)


class Plant(Protocol):
    """What the loop flies: the true vehicle on the mechanism (not the planner's model); with a
    floating base both bodies, state (24,) (module docstring)."""

    def step(self, x: np.ndarray, tau: np.ndarray, h: float) -> np.ndarray:
        """The state (12,) (or (24,)) after h [s] from x under the constant torques tau (6,) [N m]."""

    def leg_lengths(self, x: np.ndarray) -> np.ndarray:
        """Leg lengths (6,) [m] at x."""

    def interface_wrench(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """The ring's wrench on the payload (F [N], M about the ring centre [N m]) in R, (6,)."""


@dataclasses.dataclass(frozen=True)
class Noise:
    """Standard deviations of the sensed state: position [m], angle [rad], speed [m/s], rate [rad/s]."""

    position: float = 0.0
    angle: float = 0.0
    speed: float = 0.0
    rate: float = 0.0

    def __post_init__(self) -> None:
        units = {"position": (1.0, "m"), "angle": (math.degrees(1.0), "deg"), "speed": (1.0, "m/s"),
                 "rate": (math.degrees(1.0), "deg/s")}
        for name, most in zip(("position", "angle", "speed", "rate"), flight_settings().noise):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"noise {name}: a finite number >= 0 expected, got {v!r}")
            if v > most:
                k, unit = units[name]
                raise ValueError(f"noise {name}: {v * k:g} {unit} is beyond the sensors' physical range (at most "
                                 f"{most * k:g} {unit}, planner/flight/flight.toml ranges.noise)")

    @property
    def sigma(self) -> np.ndarray:
        """(12,): per state coordinate."""
        return np.repeat([self.position, self.angle, self.speed, self.rate], 3).astype(float)


def parse_noise(text: str) -> Noise:
    """``"P,A,V,W"``: the standard deviations of position [m], angle [deg], speed [m/s] and rate [deg/s] (the
    command line's degrees) -> Noise (radians); a wrong text raises ValueError saying what is expected."""
    what = "4 comma-separated numbers >= 0: position [m], angle [deg], speed [m/s], rate [deg/s]"
    try:
        p, a, v, w = (float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"expected {what}, got {text!r}") from None
    return Noise(p, math.radians(a), v, math.radians(w))  # its own refusal names the value out of range


class Sensor:
    """The sensed state: the true state plus white Gaussian noise of :class:`Noise`, seeded. A
    floating base's state (24,) is sensed the same way: B's twist with the speed and rate
    deviations, B's pose with the position and angle ones."""

    def __init__(self, noise: Noise, seed: int = 0):
        self.noise = noise
        self._sigma = noise.sigma
        self._rng = np.random.default_rng(seed)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        sigma = self._sigma if len(x) == 12 else np.concatenate([self._sigma, self._sigma[6:12], self._sigma[0:6]])
        return x + sigma * self._rng.standard_normal(len(x))


@dataclasses.dataclass(frozen=True, eq=False)
class Reference:
    """A plan as the flight computer flies it, started at absolute time ``t0`` [s].

    t (N,) [s]; tau (N, 6) [N m]; pose, velocity (N, 6); gain (N, 6, 12); plan_id (or None).
    """

    t0: float
    t: np.ndarray
    tau: np.ndarray
    pose: np.ndarray
    velocity: np.ndarray
    gain: np.ndarray
    plan_id: str | None

    @property
    def end(self) -> float:
        """The absolute time of the plan's end [s]."""
        return self.t0 + float(self.t[-1])

    def sample(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(tau (6,), pose (6,), velocity (6,), gain (6, 12)) at plan time s [s], linear between
        samples; the first/last sample outside [0, horizon]."""
        t = self.t
        if s <= t[0]:
            i, w = 0, 0.0
        elif s >= t[-1]:
            i, w = len(t) - 2, 1.0
        else:
            i = int(np.searchsorted(t, s, side="right")) - 1
            w = (s - t[i]) / (t[i + 1] - t[i])

        def lin(a):
            return (1.0 - w) * a[i] + w * a[i + 1]

        return lin(self.tau), lin(self.pose), lin(self.velocity), lin(self.gain)

    def command(self, s: float, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tau_cmd (6,), reference state (12,)) at plan time s for the sensed state y (12,)."""
        tau, q, w, K = self.sample(s)
        ref = np.concatenate([q, w])
        return tau - K @ (np.asarray(y, float) - ref), ref


@dataclasses.dataclass(frozen=True, kw_only=True)
class Replan:
    """One replan: sensed at ``t`` [s] (flight time), the reply's status (and error code or
    reason), the wall time of the call [s], whether it was used (from ``t + hold``), late (ready
    later than hold) and warm (``solver.warm_start`` when the reply says); ``cause``: "schedule" (every
    1 / replan_rate), "fault" (a failed drive just known), "dropout" (a dropout just over)."""

    t: float
    status: str
    detail: str | None
    wall_time: float
    used: bool
    late: bool
    warm_start: bool | None
    cause: str = "schedule"


@dataclasses.dataclass(frozen=True, kw_only=True)
class Margins:
    """How a flight ended against its targets.

    end_speed [m/s] and end_rate [rad/s]: |v| and |omega| of the true state at the end;
    peak_torque [N m] (largest commanded |tau_i|) against tau_max [N m]; closest_stop [m]: the
    smallest distance of a leg to a stop over the flight (negative: past it) and its leg (1-6);
    interface: peak magnitudes {axial, lateral [N], bending, torsion [N m]} and their limits;
    failures: the targets missed, as sentences (empty: met). A floating base: base_peak_rate
    [rad/s] (B's largest |Omega|) and base_peak_angle [rad] (its largest attitude change, from B
    at the flight's start), and base_limits {rate_max [rad/s], angle_max [rad]} (those the
    request sets); None and {} without a base.
    """

    end_speed: float
    end_rate: float
    peak_torque: float
    tau_max: float
    closest_stop: float
    closest_leg: int
    interface: dict[str, float]
    interface_limits: dict[str, float]
    failures: tuple[str, ...]
    base_peak_rate: float | None = None
    base_peak_angle: float | None = None
    base_limits: dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def met(self) -> bool:
        return not self.failures


@dataclasses.dataclass(frozen=True, kw_only=True)
class Flight:
    """What happened in a flight.

    t (M+1,) [s] control instants and the end; x (M+1, 12) true states; y (M, 12) sensed
    states (a floating base: (M+1, 24) and (M, 24)); tau (M, 6) commanded torques [N m] (each held over [t_k, t_k+1]); tau_plan (M, 6)
    the planned torque flown then; reference (M, 12) the planned state flown then; legs (M+1, 6)
    [m]; interface (M+1, 4) axial, lateral [N], bending, torsion [N m] (under the torque that
    follows, the last under the last torque); plans: the first reply and each used replan's;
    replans; margins; closed_loop (False: the first plan's torques alone). With drives failing in
    flight (or the request's own ``faults``): events (:class:`planner.flight.events.InFlight`),
    given (M, 6) the torque each drive gave [N m], jams: per drive locked in flight (t [s], leg,
    its input rate just before [rad/s], the impulse that stopped it [N m s]).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    tau: np.ndarray
    tau_plan: np.ndarray
    reference: np.ndarray
    legs: np.ndarray
    interface: np.ndarray
    plans: tuple[dict, ...]
    replans: tuple[Replan, ...]
    margins: Margins
    closed_loop: bool
    events: Any = None
    given: np.ndarray | None = None
    jams: tuple[tuple[float, int, float, float], ...] = ()


def interface_components(wrench: np.ndarray) -> np.ndarray:
    """(axial, lateral [N], bending, torsion [N m]) of a wrench (F, M) in R axes (6,), as the
    reply's ``interface_load``."""
    F, M = wrench[0:3], wrench[3:6]
    return np.array([F[0], math.hypot(F[1], F[2]), math.hypot(M[1], M[2]), M[0]])


def replan_request(request: Mapping[str, Any], sensed: np.ndarray, left: float, plan_id: str | None,
                   at: float, hold: float, fields: Sequence[str], number: int) -> dict[str, Any]:
    """The replan request: ``request`` (a capture) from the sensed state ``sensed`` (12,) with
    ``duration`` = left [s], ``continue`` = {plan_id, at [s]} (when the plan has an id),
    ``start.hold`` = hold [s], ``reply.fields`` = fields, and ``id`` suffixed ``-r<number>``.
    A floating base (``sensed`` (24,)): ``base.velocity`` = B's sensed twist (B axes), its mass
    properties as the request declares them."""
    req = copy.deepcopy(dict(request))
    start = dict(req.get("start", {}))
    start["pose"] = [float(v) for v in sensed[0:6]]
    start["velocity"] = [float(v) for v in sensed[6:12]]
    start["hold"] = float(hold)
    req["start"] = start
    if len(sensed) == BASE_STATE and isinstance(req.get("base"), Mapping):
        req["base"] = {**req["base"], "velocity": [float(v) for v in sensed[12:18]]}
    req["duration"] = float(left)
    if plan_id is not None:
        req["continue"] = {"id": plan_id, "at": float(at)}
    if fields:
        req["reply"] = {**req.get("reply", {}), "fields": list(fields)}
    req["id"] = f"{request.get('id', 'flight')}-r{number}"
    return req


def _detail(reply: Mapping[str, Any]) -> str | None:
    if reply.get("status") == "error":
        err = reply.get("error") or {}
        return f"{err.get('code')}: {err.get('message')}"
    return reply.get("reason")


def _ask(plan: PlanFunction, request: dict[str, Any], t0: float) -> tuple[dict, Reference | None, float]:
    """Send ``request``; (reply, its Reference started at t0, or None when it is not solved or
    carries no gains, wall time of the call [s])."""
    start = time.monotonic()
    reply = plan(request)
    wall = time.monotonic() - start
    if reply.get("status") != "solved" or reply.get("gain") is None:
        return reply, None, wall
    ref = Reference(t0=t0, t=np.asarray(reply["t"], float), tau=np.asarray(reply["tau"], float),
                    pose=np.asarray(reply["pose"], float), velocity=np.asarray(reply["velocity"], float),
                    gain=np.asarray(reply["gain"], float), plan_id=reply.get("plan_id"))
    return reply, ref, wall


def _state0(request: Mapping[str, Any]) -> np.ndarray:
    """The true state at t = 0 of the request (12,); a floating base (24,): B with its twist
    ``base.velocity`` at the origin of I."""
    start = request.get("start") or {}
    x = np.concatenate([np.asarray(start.get("pose"), float), np.asarray(start.get("velocity", [0.0] * 6), float)])
    base = request.get("base")
    if not isinstance(base, Mapping):
        return x
    return np.concatenate([x, np.asarray(base.get("velocity", [0.0] * 6), float), np.zeros(6)])


def fly(request: Mapping[str, Any], plan: PlanFunction, plant: Plant, sensor: Sensor, *,
        settings: FlightSettings | None = None, closed_loop: bool = True,
        x0: np.ndarray | None = None, events: Any = None) -> Flight:
    """Fly the capture ``request`` on ``plant``.

    Parameters
    ----------
    request : dict
        A service/API.md capture request (what the vehicle is declared to be: ``payload``).
    plan : PlanFunction
        Request in, reply out, never raising for a refusal (:func:`planner.api.plan_request`,
        or a service's over Zenoh: ``service.batch.zenoh_plan_function``).
    plant, sensor
        The true vehicle and what the flight computer sees of it.
    settings : FlightSettings, optional
        Default :func:`flight_settings`.
    closed_loop : bool
        False: fly the first plan's torques alone (no feedback, no replans), to compare.
    x0 : (12,), optional
        The true state at t = 0 (default: the request's start).
    events : planner.flight.events.InFlight, optional
        Drives failing in flight and dropouts: the plant gives what the failed drives give (it must
        take ``drives``: :class:`planner.flight.plant.ModelPlant`); ``detection_delay`` after a fault
        the loop stops commanding that drive (a weak one it commands still) and replans at once with
        the request's ``faults`` (a locked leg's sensed rate projected out); after a dropout it
        replans at once. The request's own ``faults`` are the plant's from t = 0.

    Raises
    ------
    FlightError
        Not a capture, the first plan is not solved (its reply's status and detail), or an event the
        plan cannot have (:meth:`planner.flight.events.InFlight.check`: at or past its end).
    """
    s = settings if settings is not None else flight_settings()
    if request.get("kind") != "capture":
        raise FlightError(f"kind: a flight flies a capture, got {request.get('kind')!r}")
    first = copy.deepcopy(dict(request))
    if s.fields:
        first["reply"] = {**first.get("reply", {}), "fields": list(s.fields)}
    reply0, ref, _ = _ask(plan, first, 0.0)
    if ref is None:
        raise FlightError(f"the first plan was not solved: {reply0.get('status')}: {_detail(reply0)}", reply0)
    T = ref.end
    declared = list(request.get("faults") or [])
    if (events or declared) and request.get("base") is not None:
        raise FlightError("base: failed drives in flight are modelled on an inertial base only (the request has a "
                          "base)")
    if events:
        try:
            events.check(T, declared)
        except ValueError as exc:
            raise FlightError(str(exc)) from None
    watch = _Watch(events, declared, s.detection_delay, plant) if (events or declared) else None
    dt = 1.0 / s.control_rate
    n_steps = max(1, math.ceil(T / dt - 1e-9))
    times = np.minimum(np.arange(n_steps + 1) * dt, T)
    replan_every = round(s.control_rate / s.replan_rate) if (closed_loop and s.replan_rate > 0) else 0

    x = _state0(request) if x0 is None else np.asarray(x0, float)
    xs, ys, taus, tplan, refs, iface = [x], [], [], [], [], []
    plans, replans = [reply0], []
    pending: tuple[float, Reference] | None = None
    number = 0
    for k in range(n_steps):
        t, h = float(times[k]), float(times[k + 1] - times[k])
        if pending is not None and t >= pending[0] - 1e-9:
            ref, pending = pending[1], None
        cause = watch.advance(k, times) if watch is not None else None
        if cause == "jam":
            x, cause = watch.jam(x, t), watch.advance(k, times, again=True)
            xs[-1] = x
        y = sensor(x)
        scheduled = replan_every and k > 0 and k % replan_every == 0
        if closed_loop and (scheduled or cause) and T - t >= s.min_left:
            number += 1
            req = replan_request(request, y, T - t, ref.plan_id, t - ref.t0, s.hold, s.fields, number)
            if watch is not None:
                req = watch.request(req, t)
            reply, new, wall = _ask(plan, req, t)
            warm = (reply.get("solver") or {}).get("warm_start")
            replans.append(Replan(t=t, status=str(reply.get("status")), detail=_detail(reply), wall_time=wall,
                                  used=new is not None, late=wall > s.hold, warm_start=warm,
                                  cause=cause or "schedule"))
            if new is not None:
                pending = (t + s.hold, new)
                plans.append(reply)
        if closed_loop:  # on the relative state (a floating base's twist and pose are the replans')
            tau, r = ref.command(t - ref.t0, y[:12])
        else:
            tau_p, q, w, _ = ref.sample(t - ref.t0)
            tau, r = tau_p, np.concatenate([q, w])
        tau_p = ref.sample(t - ref.t0)[0]
        drives = None
        if watch is not None:
            tau, drives = watch.command(tau, t)
        with np.errstate(all="ignore"):
            x_next = plant.step(x, tau, h) if drives is None else plant.step(x, tau, h, drives)
        given = tau if drives is None else plant.given(x, tau, drives)
        if watch is not None:
            watch.given.append(given)
        # after the step: a plant may keep the twist rate of its step's start for this
        iface.append(interface_components(plant.interface_wrench(x, given)))
        x = x_next
        xs.append(x)
        ys.append(y)
        taus.append(tau)
        tplan.append(tau_p)
        refs.append(r)
        if not np.all(np.isfinite(x)):  # diverged: nothing further is a flight (judged a failure)
            times = times[:k + 2]
            break
    X, U = np.array(xs), np.array(taus)
    legs = np.array([plant.leg_lengths(xi) for xi in X])
    G = np.array(watch.given) if watch is not None else U
    iface.append(interface_components(plant.interface_wrench(X[-1], G[-1])))
    iface = np.array(iface)
    margins = _margins(X, U, legs, iface, reply0, s, request.get("base"))
    return Flight(t=times, x=X, y=np.array(ys), tau=U, tau_plan=np.array(tplan), reference=np.array(refs),
                  legs=legs, interface=iface, plans=tuple(plans), replans=tuple(replans), margins=margins,
                  closed_loop=closed_loop, events=events, given=G if watch is not None else None,
                  jams=tuple(watch.jams) if watch is not None else ())


class _Watch:
    """The drives' side of a flight with failed drives (:func:`fly`): what the plant's drives give,
    which faults the flight computer knows, the jams of drives locking in flight."""

    def __init__(self, events: Any, declared: list, delay: float, plant: Plant):
        from .events import InFlight

        self.events = events if events else InFlight()
        self.declared, self.delay, self.plant = declared, delay, plant
        self.params = plant.params
        self.known: list = []
        self.given: list = []
        self.jams: list[tuple[float, int, float, float]] = []
        self._locking = np.zeros(6, bool)

    def advance(self, k: int, times: np.ndarray, again: bool = False) -> str | None:
        """At control instant k: "jam" when a drive locks now (then called ``again`` after the jam),
        "fault" when a fault becomes known now, "dropout" when a dropout just ended, else None."""
        t, t_prev = float(times[k]), float(times[k - 1]) if k > 0 else -1.0
        if not again:
            self._locking = self.events.locking(t_prev, t)
            if self._locking.any():
                return "jam"
        known = self.events.known(t, self.delay)
        cause = "fault" if len(known) > len(self.known) else None
        self.known = known
        if cause is None and k > 0 and self.events.dropout_ended(t_prev, t):
            cause = "dropout"
        return cause

    def jam(self, x: np.ndarray, t: float) -> np.ndarray:
        """The state just after the drives locking now jam (a plastic impact), the jam recorded."""
        x_after, impulse, rates = self.plant.jam(x, self._locking)
        for j in np.flatnonzero(self._locking):
            self.jams.append((t, int(j) + 1, float(rates[j]), float(impulse[j])))
        return x_after

    def request(self, req: dict, t: float) -> dict:
        """A replan request with the faults known (the request's own and those detected), a locked
        leg's sensed input rate projected out (:func:`planner.analyses.faults.still_start`)."""
        from ..analyses.faults import still_start

        faults = [*self.declared, *self.known]
        if not faults:
            return req
        return still_start({**req, "faults": [dict(f) for f in faults]})

    def command(self, tau: np.ndarray, t: float) -> tuple[np.ndarray, Any]:
        """(the commands sent: zero to a drive known to give none, the plant's drives at t or None)."""
        off = [f["leg"] - 1 for f in [*self.declared, *self.known] if f["mode"] != "weak"]
        tau = np.array(tau, float)
        tau[off] = 0.0
        return tau, self.events.drives(t, self.params, self.declared)


def flight_request(request: Mapping[str, Any], default: bool, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The capture ``cli.py fly`` flies: ``request`` (``default``: the embedded default's, made a
    capture named ``default-capture``) with the command line's ``overrides``
    (:func:`planner.analyses.cases.merge_overrides`)."""
    from ..analyses.cases import merge_overrides

    return merge_overrides({**request, "kind": "capture", "id": "default-capture"} if default else request, **overrides)


def fly_through(open_plan: Callable[[], Any], request: Mapping[str, Any], plant: Plant, sensor: Sensor,
                **options: Any) -> Flight:
    """:func:`fly` (its keyword ``options``) with the plan function of the context manager
    ``open_plan()`` returns (``service.batch.open_plan_function``: this process's planner, or one
    Zenoh session for the whole flight), native output kept off stdout.

    Raises
    ------
    FlightError
        As :func:`fly`; or ``failed``: the plan function failed (a session that cannot open, no route).
    """
    from ..reports.text import native_stdout_to_stderr

    try:
        with open_plan() as plan, native_stdout_to_stderr():
            return fly(request, plan, plant, sensor, **options)
    except FlightError:
        raise
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types (no route, bad endpoint)
        raise FlightError(f"flight failed: {type(exc).__name__}: {str(exc).split(' at /', 1)[0].strip()}",
                          failed=True) from None


def _margins(X: np.ndarray, U: np.ndarray, legs: np.ndarray, iface: np.ndarray, reply: Mapping[str, Any],
             s: FlightSettings, base: Mapping[str, Any] | None = None) -> Margins:
    lim = reply["limits"]
    tau_max, L_min, L_max = float(lim["tau_max"]), float(lim["L_min"]), float(lim["L_max"])
    end_speed = float(np.linalg.norm(X[-1, 6:9]))
    end_rate = float(np.linalg.norm(X[-1, 9:12]))
    peak = float(np.max(np.abs(U)))
    room = np.minimum(legs - L_min, L_max - legs)
    k, j = np.unravel_index(int(np.argmin(np.where(np.isnan(room), -np.inf, room))), room.shape)
    closest = float(room[k, j])
    names = ("axial", "lateral", "bending", "torsion")
    peaks = {n: float(np.max(np.abs(iface[:, i]))) for i, n in enumerate(names)}
    ilim = {n: float(lim[f"{n}_max"]) for n in names if lim.get(f"{n}_max") is not None}
    failures = []
    bad = ~np.all(np.isfinite(X), axis=1)
    if bad.any() or not np.all(np.isfinite(U)):  # a NaN is never within a target
        k_bad = int(np.argmax(bad)) if bad.any() else len(X) - 1
        failures.append(f"the flight diverged: the state left the float range at control step {k_bad}")
    # each target as "not within" it: a NaN figure fails it
    if not end_speed <= s.speed:
        failures.append(f"end speed {end_speed * 1e3:.3f} mm/s above {s.speed * 1e3:g} mm/s")
    if not end_rate <= s.rate:
        failures.append(f"end rate {math.degrees(end_rate):.4f} deg/s above {math.degrees(s.rate):g} deg/s")
    if not peak <= tau_max * (1 + s.torque):
        failures.append(f"peak torque {peak:.3f} N m above tau_max {tau_max:g} N m + {s.torque:.0%}")
    if not closest >= -s.stop:
        failures.append(f"leg {j + 1} {-closest * 1e3:.3f} mm past its stop (allowed {s.stop * 1e3:g} mm)")
    floating = {}
    if X.shape[1] == BASE_STATE:
        floating = {"base_peak_rate": float(np.max(np.linalg.norm(X[:, 15:18], axis=1))),
                    "base_peak_angle": float(np.max(attitude_change(X[:, 21:24]))),
                    "base_limits": {k: float(base[k]) for k in ("rate_max", "angle_max")
                                    if isinstance(base, Mapping) and base.get(k) is not None}}
        for key, name, unit, most in (("rate_max", "base rate", "rad/s", floating["base_peak_rate"]),
                                      ("angle_max", "base attitude change", "rad", floating["base_peak_angle"])):
            limit = floating["base_limits"].get(key)
            if limit is not None and most > limit * (1 + s.base):
                failures.append(f"{name} {most:.4g} {unit} above base.{key} {limit:g} {unit} + {s.base:.0%}")
    return Margins(end_speed=end_speed, end_rate=end_rate, peak_torque=peak, tau_max=tau_max,
                   closest_stop=closest, closest_leg=int(j) + 1, interface=peaks, interface_limits=ilim,
                   failures=tuple(failures), **floating)


def _event_lines(f: Flight, settings: FlightSettings) -> list[str]:
    """What the drives' events did: each fault (when it struck, when the loop knew, the replan
    with it), each jam (the input rate it stopped, its impulse), each dropout (the replan after
    it), and the peak torque each failed drive gave; none without events."""
    ev, lines = f.events, []
    if not ev and not f.jams:
        return lines

    def replan(t: float, cause: str) -> str:
        r = next((r for r in f.replans if r.cause == cause and r.t >= t - 1e-9), None)
        if r is None:
            return "no replan (less than min_left was left)"
        return f"replanned at {r.t:.3f} s: {r.status}" + ("" if r.used else f" ({r.detail}; the old plan flew on)")

    for d in (ev.faults if ev else ()):
        known = d.t + settings.detection_delay
        leg = d.fault["leg"]
        after = f.given[f.t[:-1] >= d.t - 1e-9, leg - 1] if f.given is not None else np.zeros(0)
        gave = f", then gave at most {np.max(np.abs(after)):.3f} N m" if after.size else ""
        lines.append(f"fault: {d.describe()}, known at {known:.3f} s{gave}; {replan(known, 'fault')}")
    for t, leg, rate, impulse in f.jams:
        lines.append(f"jam: leg {leg} at {t:.3f} s, its input link stopped from {rate:.2f} rad/s by an impulse of "
                     f"{abs(impulse):.3g} N m s (a lock in flight is a jam: the brake's torque is not modelled there)")
    for d in (ev.dropouts if ev else ()):
        lines.append(f"dropout: {d.describe()}; {replan(d.end, 'dropout')}")
    return lines


_LOAD_UNITS = {"axial": "N", "lateral": "N", "bending": "N m", "torsion": "N m"}


def format_flight(f: Flight, settings: FlightSettings, vehicle: str = "as declared") -> str:
    """The printed account of a flight: how it flew (``vehicle``: the true vehicle in words), the
    end speed [mm/s] and rate [deg/s] against the targets of ``settings``, the peak torque against
    tau_max, the leg closest to a stop [mm], the interface peaks against their limits, the
    replans (statuses, median and max time [s], warm starts, replies later than hold, each one
    not used), and the verdict: ``within the targets`` or ``missed: ...``."""
    import statistics

    m = f.margins
    lines = [f"flight: {'closed loop' if f.closed_loop else 'open loop (first plan only)'}, {f.t[-1]:.2f} s, "
             f"true vehicle {vehicle}",
             f"end: speed {m.end_speed * 1e3:.3f} mm/s (target < {settings.speed * 1e3:g}), "
             f"rate {math.degrees(m.end_rate):.4f} deg/s (target < {math.degrees(settings.rate):g})",
             f"peak torque: {m.peak_torque:.3f} N m (tau_max {m.tau_max:g}, {m.peak_torque / m.tau_max:.0%})",
             f"closest stop: leg {m.closest_leg}, {m.closest_stop * 1e3:.2f} mm",
             "interface peaks: " + ", ".join(
                 f"{k} {m.interface[k]:.0f}" + (f"/{m.interface_limits[k]:.0f}" if k in m.interface_limits else "")
                 + f" {u}" for k, u in _LOAD_UNITS.items())]
    if m.base_peak_rate is not None:
        lim = m.base_limits
        lines.append(f"base: peak rate {m.base_peak_rate:.4g} rad/s"
                     + (f" (rate_max {lim['rate_max']:g})" if "rate_max" in lim else "")
                     + f", attitude change {m.base_peak_angle:.4g} rad"
                     + (f" (angle_max {lim['angle_max']:g})" if "angle_max" in lim else ""))
    lines += _event_lines(f, settings)
    if f.replans:
        times = [r.wall_time for r in f.replans]
        counts: dict[str, int] = {}
        for r in f.replans:
            counts[r.status] = counts.get(r.status, 0) + 1
        lines.append(f"replans: {len(f.replans)} (" + ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))
                     + f"), time median {statistics.median(times):.3f} s, max {max(times):.3f} s; "
                     + f"{sum(bool(r.warm_start) for r in f.replans)} warm-started; "
                     + f"{sum(r.late for r in f.replans)} came later than the {settings.hold:g} s hold (flown from "
                     + "the hold all the same: the simulated clock waits for the planner)")
        lines += [f"  at {r.t:.2f} s ({r.cause}): {r.status}: {r.detail} (the old plan flew on)"
                  for r in f.replans if not r.used]
    lines.append("within the targets" if m.met else "missed: " + "; ".join(m.failures))
    return "\n".join(lines)
