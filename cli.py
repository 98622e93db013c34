#!/usr/bin/env python3
"""dockplan command line: plan, batch, envelope, boundary, montecarlo, check, model, serve, query, fly, bench.

Run ``python cli.py --help`` (or ``dockplan --help`` once installed) and ``... COMMAND --help``. Each command
is a pair: ``add_<command>(sub)``, its parser, above ``cmd_<command>(args)``, its handler, which checks the
options, calls one library function (planner.api, planner.analyses, planner.reports, planner.flight,
service.batch, service.serve, service.client), imported only when the command runs, and prints what it
returns. The exit codes are the table of :mod:`planner.reports.exits`.
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import json
import logging
import math
import os
import sys
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

from planner.reports.exits import (EXIT_ERROR, EXIT_INFEASIBLE, EXIT_INTERRUPTED, EXIT_INVALID, EXIT_OK, exit_code,
                                   exit_codes_help)

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_INVALID", "EXIT_INFEASIBLE", "EXIT_ERROR", "EXIT_INTERRUPTED",
           "exit_code", "CLIError"]

EPILOG = exit_codes_help() + """
units: SI (m, s, kg, N, N m), angles in radians unless an option says deg; vectors in the base frame B (x the
docking axis towards the target); velocity is (v, omega), acceleration (dv/dt, domega/dt)."""

_POSE = "x_c, y_c, z_c [m], psi, theta, phi [rad]"
_VECTORS = {"--pose": _POSE, "--guess": _POSE, "--alpha": "alpha_1..alpha_6 [rad]",
            "--velocity": "v_x, v_y, v_z [m/s], omega_x, omega_y, omega_z [rad/s], in B",
            "--acceleration": "dv/dt [m/s^2], domega/dt [rad/s^2], in B",
            "--wrench": "F_x, F_y, F_z [N], M_x, M_y, M_z [N m] about the ring centre, in B, applied by the target "
                        "to the ring"}  # 6 numbers each
_LISTS = ("--closing-speed", "--lateral-offset", "--lateral-speed", "--azimuth", "--tilt", "--tilt-azimuth", "--roll",
          "--rate", "--payload-mass")  # the envelope's lists
_VIA_ONLY = {"zenoh": ("jobs", "kill_after"), "local": ("per_instance", "wait", "connect", "mode", "config", "prefix")}


class CLIError(Exception):
    """A refusal to print as ``dockplan CMD: error: MESSAGE`` with an exit code."""

    def __init__(self, message: str, code: int = EXIT_INVALID):
        super().__init__(message)
        self.code = code


# -- option types ----------------------------------------------------------------------------------------------------
def _typed(name: str, parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """``parse`` as an argparse type named ``name`` (in its messages); a ValueError is a usage error."""
    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    convert.__name__ = name
    return convert


def _numbers(text: str, what: str, n: int | None = None, low: float = -math.inf) -> list[float]:
    out = []
    for s in (s.strip() for s in text.split(",")):
        try:
            v = float(s)
        except ValueError:
            raise ValueError(f"{s!r} is not a number (expected {what})") from None
        if not math.isfinite(v):
            raise ValueError(f"{s!r} is not a finite number (expected {what})")
        out.append(v)
    if n is not None and len(out) != n:
        raise ValueError(f"expected {what}; got {len(out)} in {text!r}")
    if min(out) < low:
        raise ValueError(f"values must be >= {low:g} (a magnitude), got {out}")
    return out


def _vector(option: str) -> Callable[[str], list[float]]:
    return _typed(option.lstrip("-"), lambda t: _numbers(t, f"6 comma-separated numbers: {_VECTORS[option]}", 6))


def _list(unit: str, magnitude: bool = False) -> Callable[[str], tuple[float, ...]]:
    return _typed("list", lambda t: tuple(_numbers(t, f"comma-separated numbers [{unit}]",
                                                   low=0.0 if magnitude else -math.inf)))


def _int_at_least(low: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        if not text.strip().lstrip("-").isdigit():
            raise ValueError(f"{text!r} is not an integer")
        if int(text) < low:
            raise ValueError(f"must be at least {low}, got {int(text)}")
        return int(text)
    return _typed("integer", parse)


def _float_above(low: float, inclusive: bool) -> Callable[[str], float]:
    def parse(text: str) -> float:
        v = _numbers(text, "a number", 1)[0]
        if v < low or (v == low and not inclusive):
            raise ValueError(f"must be a finite number {'>=' if inclusive else '>'} {low:g}, got {text!r}")
        return v
    return _typed("number", parse)


_positive_int, _positive_float, _nonnegative_float = _int_at_least(1), _float_above(0, False), _float_above(0, True)


def _json(text: str) -> Any:
    return json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(f"{c} is not a number")))


def _setting(text: str) -> tuple[str, Any]:
    name, sep, value = (s.strip() for s in text.partition("="))
    if not sep or not name:
        raise ValueError(f"expected name=value (e.g. tau_max=5 or g=[0,0,-9.81]), got {text!r}")
    try:
        return name, _json(value)
    except (ValueError, RecursionError):
        raise ValueError(f"the value of {name!r} must be a JSON number or list, got {value!r}") from None


def _json_object(text: str) -> Any:
    """Inline JSON, or the JSON text of a file."""
    try:
        src = text if text.lstrip().startswith("{") else Path(text).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise ValueError(f"{text!r} is neither a JSON object nor a readable file ({why})") from None
    try:
        return _json(src)
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"not valid JSON ({exc})") from None


def _noise(text: str):
    from planner.flight.mockup import Noise

    p, a, v, w = _numbers(text, "4 comma-separated numbers >= 0: position [m], angle [deg], speed [m/s], rate "
                                "[deg/s]", 4, low=0.0)
    return Noise(p, math.radians(a), v, math.radians(w))


def _mismatch(text: str):
    from planner.flight.plant import parse_mismatch
    return parse_mismatch(text)


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--pose -0.1,0,...`` -> ``--pose=-0.1,0,...`` (argparse takes a leading '-' for an option)."""
    out, i = [], 0
    while i < len(argv):
        a, nxt = argv[i], argv[i + 1] if i + 1 < len(argv) else ""
        joined = a in (*_VECTORS, *_LISTS) and len(nxt) > 1 and nxt[0] == "-" and (nxt[1].isdigit() or nxt[1] == ".")
        out.append(f"{a}={nxt}" if joined else a)
        i += 2 if joined else 1
    return out


# -- option groups ---------------------------------------------------------------------------------------------------
@functools.cache
def _settings() -> dict[str, Any]:
    """service/settings.toml (the defaults the help texts state)."""
    from service.settings import settings
    return settings()


def _model_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model parameters")
    g.add_argument("--model-file", metavar="FILE", help="parameter file (TOML, the format of models/default.toml)")
    g.add_argument("--set", metavar="NAME=VALUE", action="append", type=_typed("setting", _setting), default=[],
                   help="override one parameter by its name ('model info'), SI / rad, value as JSON (e.g. --set "
                        "tau_max=5 --set g=[0,0,-9.81]); repeatable; wins over the file and a request's 'model'")


def _transcription_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("transcription and budget (override the request's 'grid' and 'timeout')")
    g.add_argument("--intervals", type=_positive_int, metavar="N", help="collocation intervals per phase")
    g.add_argument("--method", metavar="NAME", help="transcription: hermite-simpson or legendre-gauss-radau")
    g.add_argument("--timeout", type=_positive_float, metavar="S",
                   help="wall-clock budget of each solve [s] (without it or the request's: "
                        f"{_settings()['pool']['default_timeout']:g} s on a service and in a batch)")


def _zenoh_options(p: argparse.ArgumentParser, *, listen: bool = False, title: str = "Zenoh") -> Any:
    """--mode, --connect, --listen (serve), --config, --prefix: the Zenoh session flags, onto the Zenoh config."""
    z = _settings()["zenoh"]
    g = p.add_argument_group(title)
    g.add_argument("--mode", choices=("peer", "client", "router")[:3 if listen else 2],
                   help="Zenoh session mode (default: " + ("peer, or client when only --connect is given)" if listen
                                                           else "client)"))
    g.add_argument("--connect", metavar="ENDPOINT", action="append", default=[],
                   help="endpoint of a planner or router, e.g. tcp/127.0.0.1:7447 (repeatable; default "
                        + ("none)" if listen else f"{_settings()['client']['connect']}, the embedded service)"))
    if listen:
        g.add_argument("--listen", metavar="ENDPOINT", action="append", default=[],
                       help=f"endpoint to listen on (repeatable; default {z['default_listen']} without --connect)")
    g.add_argument("--config", metavar="FILE", help="Zenoh configuration file (json5); the flags above go on top")
    g.add_argument("--prefix", metavar="KEY", help=f"key prefix of the planner (default {z['prefix']})")
    return g


def _wait_option(g: Any, what: str = "each reply") -> None:
    g.add_argument("--wait", type=_positive_float, metavar="S", help=f"how long to wait for {what} [s] (default "
                   f"{_settings()['client']['timeout']:g} s, service/settings.toml client.timeout)")


def _runner_options(p: argparse.ArgumentParser, unit: str) -> None:
    """The runner flags of batch, boundary and montecarlo (their rule: :func:`_check_via`)."""
    p.add_argument("--via", choices=("local", "zenoh"), default="local",
                   help="local worker processes (default) or every live planner service on the prefix over Zenoh")
    p.add_argument("--no-progress", action="store_true", help="no progress bar or progress lines on stderr")
    g = p.add_argument_group("--via local")
    g.add_argument("-j", "--jobs", type=_positive_int, metavar="N", help="worker processes (default: the cores)")
    g.add_argument("--kill-after", type=_positive_float, metavar="S",
                   help=f"hard limit per {unit} [s] from when a ready worker takes it: its worker is killed and it "
                        f"is recorded as a timeout (default: its budget plus {_settings()['pool']['kill_grace']:g} s)")
    _transcription_options(p)
    _model_options(p)
    g = _zenoh_options(p, title="--via zenoh")
    g.add_argument("--per-instance", type=_positive_int, metavar="N",
                   help="requests in flight per instance (default: its worker count)")
    _wait_option(g)


def _reply_options(p: argparse.ArgumentParser) -> None:
    """The request argument and the outputs of a command that plans one request (plan, query)."""
    p.add_argument("request", nargs="?", metavar="REQUEST.json",
                   help="the request (service/API.md), '-' for stdin; omitted: planner.default_request(), an "
                        "IDSS-corner capture of a 12 t vehicle, then align, then retract")
    p.add_argument("-o", "--output", metavar="FILE", help="write the reply: .json (as sent), .npz (arrays + "
                   "reply_json) or .csv (a row per sample, headers 'name [unit]', the rest in <stem>.meta.json)")
    p.add_argument("--plot", metavar="FILE.png", help="draw the plan: pose, legs, speeds, torques and interface "
                   "loads with their limits (.png, .svg or .pdf; needs dockplan[plot])")
    p.add_argument("--json", action="store_true", help="print the reply as JSON instead of the summary")
    _transcription_options(p)


# -- helpers ---------------------------------------------------------------------------------------------------------
def _out(text: str = "") -> None:
    print(text, flush=True)


def _err(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _short(exc: BaseException) -> str:
    """An exception as one line, without the source location Zenoh appends to its errors."""
    return f"{type(exc).__name__}: {str(exc).split(' at /', 1)[0].strip()}"


def _call(what: str, fn: Callable[..., Any], *args: Any, code: int = EXIT_INVALID, **kw: Any) -> Any:
    """``fn(*args, **kw)``; its ValueError or OSError one line after ``what`` (exit ``code``)."""
    try:
        return fn(*args, **kw)
    except (OSError, ValueError) as exc:
        raise CLIError(f"{what}{exc.strerror if isinstance(exc, OSError) and exc.strerror else exc}", code) from None


def _overrides(args) -> dict[str, Any]:
    """The request overrides of the command line (planner.analyses.cases.merge_overrides): ``model`` (--set, the
    global ones first), ``model_base`` (the --model-file's differences from the default), ``timeout``, ``grid``;
    ``args.params`` becomes the parameters they make."""
    import models

    sets = dict(list(args.g_set) + list(getattr(args, "set", [])))
    args.model_file = getattr(args, "model_file", None) or args.g_model_file
    if args.model_file and not Path(args.model_file).is_file():
        raise CLIError(f"--model-file {args.model_file!r}: no such file")
    base = _call(f"--model-file {args.model_file!r}: ", models.load, args.model_file) if args.model_file \
        else models.default()
    args.params = _call("--set ", base.replace, sets)
    default = models.default().to_dict()
    return dict(model=sets, model_base={k: v for k, v in base.to_dict().items() if default.get(k) != v},
                timeout=getattr(args, "timeout", None),
                grid={k: getattr(args, k) for k in ("intervals", "method") if getattr(args, k, None)})


def _request(args, default_changes: Mapping[str, Any] | None = None) -> dict:
    """The request of ``args.request`` (a file, '-' stdin, or the embedded default with ``default_changes``) with
    the command line's overrides."""
    from planner.analyses.cases import merge_overrides, read_request

    overrides = _overrides(args)
    raw = _call("", read_request, args.request)
    return merge_overrides({**raw, **(default_changes or {})} if args.request is None else raw, **overrides)


def _check_outputs(args, reply_formats: bool = False, plot: str | None = None) -> None:
    """Refuse, before any work, an output of the command that cannot be written, and a plot without matplotlib."""
    from planner.reports.plot import PLOT_FORMATS, plotting_missing
    from planner.reports.replyfiles import REPLY_FORMATS, check_output_path

    plot = plot or getattr(args, "plot", None)
    for flag, path, formats in (("-o", getattr(args, "output", None) if reply_formats else None, REPLY_FORMATS),
                                ("--save-request", getattr(args, "save_request", None), (".json",)),
                                ("--plot", plot, PLOT_FORMATS)):
        if path:
            _call(f"{flag} {str(path)!r}: ", check_output_path, path, formats)
    if plot and (why := plotting_missing()):
        raise CLIError(f"--plot needs matplotlib: {why}")


def _draw(name: str, data: Any, path: str) -> None:
    """Draw ``data`` with ``planner.reports.plot.<name>`` into ``path`` (a failure: exit 4, naming the file)."""
    import planner.reports.plot

    _err(f"plot written to {_call(f'--plot {path!r}: ', getattr(planner.reports.plot, name), data, path, code=EXIT_ERROR)}")


@contextlib.contextmanager
def _native_stdout_to_stderr() -> Iterator[None]:
    """Send what native code (Ipopt's banner) writes to file descriptor 1 to stderr while the solver runs, so that
    stdout carries only this program's output."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):  # no real fd 1 (embedded use): leave it
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        with contextlib.suppress(OSError, ValueError):
            sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _report_reply(reply: Mapping[str, Any], args) -> int:
    """Print, save and draw a reply; the exit code of its status."""
    from planner.reports.replyfiles import csv_meta_path, write_reply
    from planner.reports.summary import summarize_reply

    _out(json.dumps(reply, separators=(",", ":")) if args.json else "\n".join(summarize_reply(reply)))
    if args.output:
        p = _call(f"-o {args.output!r}: ", write_reply, reply, args.output)
        _err(f"reply written to {p}" + (f" and {csv_meta_path(p)}" if p.suffix.lower() == ".csv" else ""))
    if args.plot and isinstance(reply.get("t"), list) and len(reply["t"]) >= 2:
        _draw("plot_reply", reply, args.plot)
    elif args.plot:
        _err(f"no plot: the reply (status {reply.get('status')}) has no trajectory to draw")
    return exit_code(reply)


def _session(args) -> dict[str, Any]:
    """The Zenoh session options given (service.client.open_session)."""
    return {k: getattr(args, k) for k in ("connect", "mode", "config") if getattr(args, k)}


def _check_via(args) -> None:
    """The runners' rule: the local flags need --via local, the Zenoh flags --via zenoh."""
    if wrong := [n for n in _VIA_ONLY[args.via] if getattr(args, n) not in (None, [])]:
        other = "local" if args.via == "zenoh" else "zenoh"
        raise CLIError(f"{', '.join('--' + n.replace('_', '-') for n in wrong)} need --via {other}" + (
            " (with --via zenoh: --per-instance N for the requests in flight per service, --wait S for the wait "
            "of each reply)" if args.via == "zenoh" else ""))


@contextlib.contextmanager
def _runner(args) -> Iterator[Any]:
    """The runner (planner.analyses.runner.PlanMany) of the --via flags, open for the block."""
    from planner.analyses.runner import RunnerFailed
    from service.batch import open_runner

    with contextlib.ExitStack() as stack:
        try:
            runner = stack.enter_context(open_runner(args.via, jobs=args.jobs, kill_after=args.kill_after,
                                                     prefix=args.prefix, per_instance=args.per_instance,
                                                     wait=args.wait, **_session(args)))
        except RunnerFailed as exc:
            raise CLIError(str(exc), EXIT_ERROR) from None
        yield runner


def _ended(command: str, result: Any, head: str, noun: str, failed: str) -> int:
    """Print how a batch ended (``head``, its tally); the exit code: 130 interrupted, 4 stopped by its runner."""
    _out(f"{head}  ({len(result.planned)} planned now, {len(result.skipped)} already done"
         + (f", {len(result.missing)} not done" if result.missing else "") + ")")
    if result.interrupted:
        _err(f"{command}: interrupted; {len(result.missing)} {noun} not done; rerun the same command to resume")
    elif result.failure:
        _err(f"dockplan {command}: error: {failed} ({result.failure}); {len(result.missing)} {noun} not done; "
             "rerun to resume")
    return EXIT_INTERRUPTED if result.interrupted else EXIT_ERROR if result.failure else EXIT_OK


def _via(args) -> str:
    return " via zenoh" if args.via == "zenoh" else ""


# -- plan, query, fly ------------------------------------------------------------------------------------------------
def add_plan(sub) -> None:
    p = _command(sub, "plan", "plan one request (default: the embedded IDSS-corner capture, align, retract)",
                 "Plan one request and print a summary: status, horizon [s], peak torque per leg [N m] against "
                 "tau_max, peak interface loads (axial, lateral [N], bending, torsion [N m]) against their limits, "
                 "solve time [s], verification. Outputs (-o, --plot, --save-request) are checked before the solve.")
    _reply_options(p)
    p.add_argument("--save-request", metavar="FILE.json", help="also write the request as planned (after the "
                   "overrides), e.g. for 'check --request' or to edit and plan again")
    p.add_argument("--request-only", action="store_true", help="print the request as planned (JSON) and stop")
    _model_options(p)


def cmd_plan(args) -> int:
    from planner.reports.text import pretty_json

    request = _request(args)
    if args.request_only:
        _out(pretty_json(request))
        return EXIT_OK
    _check_outputs(args, reply_formats=True)
    if args.save_request:
        _call(f"--save-request {args.save_request!r}: ", Path(args.save_request).write_text, pretty_json(request) + "\n")
        _err(f"request written to {args.save_request}")
    from planner.api import plan_request

    with _native_stdout_to_stderr():
        reply = plan_request(request)
    return _report_reply(reply, args)


def add_query(sub) -> None:
    p = _command(sub, "query", "send one request to a running planner service and print the reply",
                 "Send a request to <prefix>/plan over Zenoh (service.client.plan) and print the reply's summary "
                 "as 'plan' does. Outputs are checked before the request is sent.")
    _reply_options(p)
    _wait_option(_zenoh_options(p), "the reply (the solve's own budget is --timeout)")
    _model_options(p)


def cmd_query(args) -> int:
    request = _request(args)
    _check_outputs(args, reply_formats=True)
    from service import client

    try:
        reply = client.plan(request, timeout=args.wait, prefix=args.prefix, **_session(args))
    except client.ServiceError as exc:  # an error reply, or nobody answered: reported as a reply
        reply = exc.to_dict()
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types (no route, bad endpoint)
        raise CLIError(f"query failed: {_short(exc)}", EXIT_ERROR) from None
    if isinstance(request.get("id"), str) and reply.get("id") is None:
        reply = {**reply, "id": request["id"]}  # refused before its id was read: the request's own id
    return _report_reply(reply, args)


def add_fly(sub) -> None:
    from planner.flight.mockup import Noise, flight_settings

    fs = flight_settings()
    p = _command(sub, "fly", "fly a capture plan in closed loop on a simulated, mismatched vehicle",
                 f"Fly a capture as the flight computer would (planner.flight.mockup.fly): command tau - gain . e at "
                 f"{fs.control_rate:g} Hz from the sensed state, replan every 1/RATE s with the time left, 'continue' "
                 "and 'start.hold', on the model carrying the true vehicle (--mismatch). Prints the end speed [mm/s] "
                 "and rate [deg/s], the peak torque against tau_max, the leg closest to a stop [mm], the interface "
                 f"peaks and the replans. Exit 0 within the targets (end speed < {fs.speed * 1e3:g} mm/s, rate < "
                 f"{math.degrees(fs.rate):g} deg/s, torque within {fs.torque:.0%} of tau_max, legs within "
                 f"{fs.stop * 1e3:g} mm of their stops: planner/flight/flight.toml), 3 when not, naming the misses.")
    p.add_argument("request", nargs="?", metavar="REQUEST.json",
                   help="a capture request, '-' for stdin; omitted: the capture of planner.default_request()")
    p.add_argument("--mismatch", type=_typed("mismatch", _mismatch), metavar="mass=F,inertia=F,com=D",
                   help="the true vehicle against the request's payload: mass and inertia factors, centre of mass "
                        "D [m] further out (default: none; e.g. mass=1.1,inertia=1.15,com=0.05)")
    p.add_argument("--noise", type=_typed("noise", _noise), metavar="P,A,V,W", default=Noise(),
                   help="sensor noise standard deviations: position [m], angle [deg], speed [m/s], rate [deg/s] "
                        "(default none; e.g. 0.2e-3,0.01,0.2e-3,0.005)")
    p.add_argument("--seed", type=_int_at_least(0), default=0, metavar="N", help="seed of the sensor noise")
    p.add_argument("--rate", type=_positive_float, metavar="HZ", help=f"replans per second (default {fs.replan_rate:g})")
    p.add_argument("--hold", type=_nonnegative_float, metavar="S",
                   help=f"start.hold: the time budgeted for a reply [s] (default {fs.hold:g})")
    p.add_argument("--open-loop", action="store_true", help="fly the first plan's torques alone, to compare")
    p.add_argument("--via", choices=("local", "zenoh"), default="local",
                   help="plans from this process (planner.api.plan_request) or a planner service over Zenoh")
    p.add_argument("--plot", metavar="FILE.png", help="draw planned against flown: pose, twist, torques and legs "
                   "(.png, .svg or .pdf; needs dockplan[plot])")
    _transcription_options(p)
    _wait_option(_zenoh_options(p, title="--via zenoh"))
    _model_options(p)


def cmd_fly(args) -> int:
    from planner.flight import mockup as flight, plant

    if args.via == "local" and (args.connect or args.mode or args.config or args.prefix or args.wait):
        raise CLIError("--connect, --mode, --config, --prefix and --wait need --via zenoh")
    request = _request(args, {"kind": "capture", "id": "default-capture"})
    if request.get("kind") != "capture":
        raise CLIError(f"the request's kind is {request.get('kind')!r}: fly flies a capture")
    _check_outputs(args)
    settings = _call("--rate/--hold: ", flight.flight_settings().replace, replan_rate=args.rate, hold=args.hold)
    truth = _call("the request is refused: ", plant.mismatched_plant, request, args.mismatch)
    try:
        with contextlib.ExitStack() as stack:
            if args.via == "zenoh":  # one session for the whole flight
                from service import batch, client
                plan = batch.zenoh_plan_function(stack.enter_context(client.open_session(**_session(args))),
                                                 prefix=args.prefix, wait=args.wait)
            else:
                from planner.api import plan_request as plan
            with _native_stdout_to_stderr():
                f = flight.fly(request, plan, truth, flight.Sensor(args.noise, seed=args.seed), settings=settings,
                               closed_loop=not args.open_loop)
    except flight.FlightError as exc:
        raise CLIError(str(exc), exit_code(exc.reply) if exc.reply else EXIT_INVALID) from None
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types (no route, bad endpoint)
        raise CLIError(f"flight failed: {_short(exc)}", EXIT_ERROR) from None
    _out(flight.format_flight(f, settings, plant.mismatch_text(args.mismatch)))
    if args.plot:
        _draw("plot_flight", f, args.plot)
    return EXIT_OK if f.margins.met else EXIT_INFEASIBLE


# -- batch, envelope, boundary, montecarlo ---------------------------------------------------------------------------
def add_batch(sub) -> None:
    p = _command(sub, "batch", "plan many requests in worker processes, resumable",
                 "Plan every case of CASES on local worker processes (--via local, the service's pool) or on running "
                 "planner services (--via zenoh). Writes DIR/<case>.json per case, DIR/requests/<case>.json (the "
                 "request as planned) and DIR/summary.csv (status, horizon [s], peak torque [N m], peak interface "
                 "loads [N, N m], solve time [s], the contact conditions; every header with its unit), and prints the "
                 "table; progress on stderr (a bar on a terminal, else a line per case). A failing case never stops "
                 "the batch; a rerun skips the cases done; Ctrl-C stops cleanly, keeping what is done (exit 130). "
                 "Exit 0 when every case has a result, whatever its status.")
    p.add_argument("cases", metavar="CASES", help="a JSON-lines file (a request per line) or a folder of *.json")
    p.add_argument("-o", "--output", metavar="DIR", required=True, help="folder for the results (created)")
    p.add_argument("--retry-errors", action="store_true", help="plan again the cases whose result is an error "
                   "(timeout, busy, solver_failed, internal; not invalid_request)")
    p.add_argument("--no-table", action="store_true", help="do not print the per-case table (counts only)")
    _runner_options(p, "case")


def cmd_batch(args) -> int:
    from planner.analyses.cases import load_cases
    from planner.analyses.runner import run_batch
    from planner.reports.replyfiles import make_output_folder
    from planner.reports.summary import format_counts, format_table

    _check_via(args)
    overrides = _overrides(args)
    cases = _call("", load_cases, args.cases)
    _call(f"-o {args.output!r}: ", make_output_folder, args.output)
    _err(f"batch: {len(cases)} cases from {args.cases} -> {args.output}{_via(args)}")
    with _runner(args) as runner:
        result = _call(f"-o {args.output!r}: ", run_batch, cases, args.output, runner, **overrides, code=EXIT_ERROR,
                       retry_errors=args.retry_errors, progress=False if args.no_progress else None)
    _out(format_counts(result.rows) if args.no_table else format_table(result.rows))
    return _ended("batch", result, f"summary: {result.summary}", "cases",
                  "the service did not take the batch" if args.via == "zenoh" else "the batch stopped")


_SWEEP = (("closing_speed", "m/s", (0.05, 0.10), True, "closing speed at latching [m/s]"),
          ("lateral_offset", "m", (0.0, 0.10), True, "lateral misalignment |(y_c, z_c)| [m]"),
          ("lateral_speed", "m/s", (0.0, 0.04), False, "lateral speed along the offset [m/s], + further out"),
          ("azimuth", "deg", (45.0,), False, "direction of the offset and speed in the y-z plane [deg from +y to +z]"),
          ("tilt", "deg", (0.0, 4.0), True, "combined pitch/yaw misalignment [deg]"),
          ("tilt_azimuth", "deg", (45.0,), False, "split of the tilt: pitch = tilt cos(a), yaw = tilt sin(a) [deg]"),
          ("roll", "deg", (0.0, 4.0), False, "roll misalignment [deg]"),
          ("rate", "deg/s", (0.0, 0.2), False, "the target's roll rate and its combined pitch/yaw rate along "
                                               "--tilt-azimuth [deg/s], signed (|omega| = sqrt(2) |rate|)"),
          ("payload_mass", "kg", (5000.0, 12000.0, 25000.0), True, "captured vehicle mass [kg]"))


def add_envelope(sub) -> None:
    p = _command(sub, "envelope", "build the contact-envelope sweep as a CASES file, or plot its results",
                 "Build a full-factorial sweep of contact conditions (default: the IDSS envelope of models/MODEL.md, "
                 "192 cases) as a JSON-lines CASES file for 'batch' (planner.contact.contact_request); or, with "
                 "--plot, draw which cases of a batch's summary.csv were solved.")
    p.add_argument("-o", "--output", metavar="CASES.jsonl", help="write the cases here")
    p.add_argument("--plot", nargs=2, metavar=("SUMMARY.csv", "FILE.png"),
                   help="plot the feasible cases of a batch summary instead (needs dockplan[plot])")
    g = p.add_argument_group("sweep (comma-separated values; the sweep is every combination)")
    for name, unit, default, magnitude, text in _SWEEP:
        g.add_argument("--" + name.replace("_", "-"), type=_list(unit, magnitude), default=default, metavar="LIST",
                       help=f"{text} (default {','.join(f'{v:g}' for v in default)})")
    g.add_argument("--kind", choices=("capture", "sequence"), default="capture",
                   help="capture only, or capture then align then retract (default capture)")
    _transcription_options(p)
    _model_options(p)


def cmd_envelope(args) -> int:
    from planner.reports.summary import format_counts, read_summary

    if args.plot and args.output:
        raise CLIError("give either -o CASES.jsonl (build the sweep) or --plot SUMMARY.csv FILE.png")
    if args.plot:
        summary, png = args.plot
        _check_outputs(args, plot=png)
        from planner.reports.plot import plot_envelope

        rows = _call(f"{summary!r}: ", read_summary, summary)
        _err(f"plot written to {_call(f'{summary}: ', plot_envelope, rows, png)}")
        _out(format_counts(rows))
        return EXIT_OK
    if not args.output:
        raise CLIError("-o CASES.jsonl is required (or --plot SUMMARY.csv FILE.png)")
    from planner.analyses.cases import write_cases
    from planner.analyses.envelope import EnvelopeSweep, envelope_cases
    from planner.contact import contact_request

    o = _overrides(args)  # the start pose: at the home extension of the parameters in use (h_0 may be overridden)
    sweep = EnvelopeSweep(kind=args.kind, **{name: getattr(args, name) for name, *_ in _SWEEP})
    reqs = _call("the sweep gives an invalid request: ", envelope_cases, sweep,
                 functools.partial(contact_request, params=args.params), model={**o["model_base"], **o["model"]},
                 request_grid=o["grid"], timeout=args.timeout)
    _out(f"{len(reqs)} cases written to {_call(f'-o {args.output!r}: ', write_cases, reqs, args.output)}")
    return EXIT_OK


def add_boundary(sub) -> None:
    from planner.analyses.studies import AXES, study_settings

    ax = study_settings().axes
    p = _command(sub, "boundary", "the largest closing speed (lateral speed, rate) captured, per case",
                 "For each case of CASES keep everything but one scalar of the start twist (--axis) and bracket the "
                 "largest value captured within every limit: a lower end solved and verified, an upper end "
                 "infeasible, at most --tol apart (both ends first, then bisection; a probe that errs is retried "
                 "once, then the case is undetermined). Writes OUT.json ({\"rows\": [{id, status, max_<axis>, "
                 "bracket, binding, lo_request, hi_request, lo_reply_file, hi_reply_file, ...}]}) and the end replies "
                 "in OUT.replies/ (for 'check'); a rerun reuses the probes in OUT.replies/probes/. Exit 0 when every "
                 "case has a row, whatever its status.")
    p.add_argument("cases", metavar="CASES", help="a JSON-lines file (a request per line) or a folder of *.json")
    p.add_argument("-o", "--output", metavar="OUT.json", required=True, help="the boundary file (JSON)")
    p.add_argument("--axis", choices=tuple(AXES), default="closing_speed",
                   help="closing_speed (-v_x) [m/s], lateral_speed |(v_y, v_z)| [m/s] along the case's direction, "
                        "rate |omega| [rad/s] along its axis, separation_speed [m/s] (default closing_speed)")
    for key, what in (("tol", "bracket width to reach"), ("max", "largest value probed")):
        p.add_argument(f"--{key}", type=_positive_float, metavar="X", help=f"{what}, in the axis's unit (default: "
                       + ", ".join(f"{a} {getattr(ax[a], key):g} {AXES[a]}" for a in AXES) + "; studies.toml)")
    p.add_argument("--min", type=float, metavar="X", help="smallest value probed (default 0)")
    p.add_argument("--plot", metavar="FILE.png", help="draw the boundary against vehicle mass, by binding limit")
    _runner_options(p, "plan")


def cmd_boundary(args) -> int:
    from planner.analyses.boundary import find_boundaries, format_boundaries, write_boundaries
    from planner.analyses.cases import load_cases
    from planner.analyses.runner import RunnerFailed
    from planner.analyses.studies import AxisSettings, study_settings
    from planner.reports.replyfiles import check_output_path

    _check_via(args)
    _call(f"-o {args.output!r}: ", check_output_path, args.output, (".json",))
    _check_outputs(args)
    d = study_settings().axes[args.axis]
    rng = _call("--min/--max/--tol: ", AxisSettings, **{k: getattr(d, k) if getattr(args, k) is None
                                                         else getattr(args, k) for k in ("min", "max", "tol")})
    overrides, cases, out = _overrides(args), _call("", load_cases, args.cases), Path(args.output)
    _err(f"boundary: {len(cases)} cases from {args.cases}, {args.axis} in [{rng.min:g}, {rng.max:g}] to {rng.tol:g}"
         f"{_via(args)}")
    with _runner(args) as runner:
        try:
            rows = find_boundaries(cases, runner, axis=args.axis, lo=rng.min, hi=rng.max, tol=rng.tol,
                                   overrides=overrides, cache=out.with_name(out.stem + ".replies") / "probes",
                                   progress=not args.no_progress)
        except KeyboardInterrupt:
            _err("boundary: interrupted; the probes done are kept: rerun the same command to resume")
            return EXIT_INTERRUPTED
        except RunnerFailed as exc:
            what = "the service did not take the probes" if args.via == "zenoh" else "the probes stopped"
            raise CLIError(f"{what} ({exc}); rerun to resume", EXIT_ERROR) from None
    p = _call(f"-o {args.output!r}: ", write_boundaries, rows, out, settings={"axis": args.axis, **vars(rng)})
    _out(format_boundaries(rows) + f"\nboundaries: {p}  ({len(rows)} cases)")
    if args.plot:
        _draw("plot_boundary", [r.to_dict() for r in rows], args.plot)
    return EXIT_OK


def add_montecarlo(sub) -> None:
    from planner.analyses.studies import SAMPLERS

    p = _command(sub, "montecarlo", "capture probability under dispersed contact states and vehicles",
                 "Draw N samples of the dispersions of DISPERSIONS (the nominal request and per quantity a normal, "
                 "uniform or truncated-normal distribution: planner/examples/dispersion.toml) with a seeded Sobol or "
                 "Latin-hypercube design, plan them as a batch (DIR/sample-<k>.json, DIR/requests/, DIR/summary.csv; "
                 "resumable, Ctrl-C safe) and write DIR/report.json: the capture probability within every limit with "
                 "its 95 % intervals (Wilson, Clopper-Pearson), each limit's margins, the worst samples. Exit 0 when "
                 "every sample has a result.")
    p.add_argument("dispersions", metavar="DISPERSIONS", help="the study file (.toml, or JSON)")
    p.add_argument("-n", "--samples", type=_positive_int, required=True, metavar="N",
                   help="number of samples (a power of two balances a Sobol design)")
    p.add_argument("-o", "--output", metavar="DIR", required=True, help="folder for the results (created)")
    p.add_argument("--seed", type=_int_at_least(0), default=0, metavar="S", help="seed of the design (default 0)")
    p.add_argument("--sampler", choices=SAMPLERS, default="sobol", help="the design (default sobol)")
    p.add_argument("--plot", metavar="FILE.png", help="draw the margins and the samples (needs dockplan[plot])")
    p.add_argument("--retry-errors", action="store_true", help="plan again the samples whose result is an error")
    _runner_options(p, "sample")


def cmd_montecarlo(args) -> int:
    from planner.analyses.montecarlo import format_report, load_study, run_study
    from planner.reports.replyfiles import make_output_folder

    _check_via(args)
    _check_outputs(args)
    study = _call(f"cannot read {args.dispersions!r}: ", load_study, args.dispersions)
    overrides, out = _overrides(args), _call(f"-o {args.output!r}: ", make_output_folder, args.output)
    _err(f"montecarlo: {args.samples} samples of {study.source} -> {out}{_via(args)}")
    with _runner(args) as runner:
        try:
            done = run_study(study, args.samples, out, runner, seed=args.seed, sampler=args.sampler,
                             overrides=overrides, retry_errors=args.retry_errors,
                             progress=False if args.no_progress else None)
        except OSError as exc:  # a result that cannot be written (disk full, folder removed)
            raise CLIError(f"-o {args.output!r}: {exc.strerror or exc}; rerun to resume", EXIT_ERROR) from None
        except ValueError as exc:  # StudyError: the folder holds another study
            raise CLIError(str(exc)) from None
    _out(format_report(done.report))
    if args.plot:
        _draw("plot_dispersion", done.report, args.plot)
    return _ended("montecarlo", done.result, f"report: {done.report_path}", "samples", "the run stopped")


# -- check, model ----------------------------------------------------------------------------------------------------
def add_check(sub) -> None:
    p = _command(sub, "check", "re-verify a saved plan independently (re-simulation and limits)",
                 "Re-simulate a reply's plan under its own torques and re-check every limit, independently of the "
                 "solver (planner.verify.check_reply): the state error (alpha [rad], alpha_dot [rad/s]), the pose "
                 "error [m, rad], the largest violation, each limit violated with its value and bound in units. Exit "
                 "0 when it passes, 3 when not.")
    p.add_argument("reply", metavar="REPLY", help="a reply as plan -o writes it: .json, .npz, or .csv and .meta.json")
    p.add_argument("--request", metavar="REQUEST.json",
                   help="the request it answers (payload, model overrides, limits), when the reply alone does not say")
    p.add_argument("--json", action="store_true", help="print the verification as JSON")
    _model_options(p)


def cmd_check(args) -> int:
    from planner.analyses.cases import merge_overrides, read_request
    from planner.reports.replyfiles import read_reply
    from planner.reports.summary import verification_line
    from planner.reports.text import jsonable

    reply = _call(f"cannot read {args.reply!r}: ", read_reply, args.reply)
    request = _call("", read_request, args.request) if args.request else None
    o = _overrides(args)
    if o["model_base"] or o["model"]:
        request = merge_overrides(request or {}, model=o["model"], model_base=o["model_base"])
    if not (isinstance(reply.get("t"), list) and reply["t"]):
        raise CLIError(f"{args.reply}: the reply (status {reply.get('status')}) holds no plan to check")
    if request is None and "payload" not in reply:
        _err("check: no --request given and the reply carries no payload: assuming no payload and the default model "
             "(a plan made with a payload or model overrides needs its request to check)")
    from planner.verify import check_reply

    with _native_stdout_to_stderr():  # InvalidRequest is a ValueError
        ver = _call(f"{args.request or args.reply}: cannot check: ", check_reply, reply, request)
    said = reply.get("verification") if isinstance(reply.get("verification"), Mapping) else {}
    _out(json.dumps(ver, separators=(",", ":"), default=jsonable) if args.json else verification_line(ver)
         + (f"\n(the reply itself says: {'passed' if said['passed'] else 'FAILED'})" if "passed" in said else ""))
    return EXIT_OK if ver.get("passed") else EXIT_INFEASIBLE


def add_model(sub) -> None:
    p = _command(sub, "model", "the mechanism model: parameters, kinematics, dynamics (JSON output)",
                 "Evaluate the model of models/MODEL.md and print JSON. Poses (x_c, y_c, z_c [m], psi, theta, phi "
                 "[rad]) with R_BR = Rz(phi) Ry(theta) Rx(psi); velocity (v [m/s], omega [rad/s]) and acceleration "
                 "(dv/dt [m/s^2], domega/dt [rad/s^2]) in B; negative numbers may follow the option (--pose "
                 "-0.1,0,0,0,0,0). ik, fk and dynamics flag every limit that applies in 'within_limits' (stroke, cone, "
                 "singularity; speed, torque, interface loads with rates) and name each violation on stderr.")
    msub = p.add_subparsers(dest="model_command", metavar="SUBCOMMAND")
    commands = {}
    for name, text, description in (
            ("info", "the parameters with units, descriptions and their digest",
             "The parameters (SI, rad) by the names of models/MODEL.md and a request's 'model', their units and "
             "descriptions, the digest (a reply's model_digest), lambda = lead/(2 pi) [m/rad], the home and "
             "retracted poses and the home leg lengths [m]."),
            ("ik", "inverse kinematics: pose -> input angles, leg lengths, joint angles",
             "Closed-form inverse kinematics at a pose: alpha [rad], leg lengths [m], leg directions (B), Hooke "
             "joint angles from the x axes at base and ring [rad], the limits and the distance from singularity."),
            ("fk", "forward kinematics: input angles -> pose (Newton from home or a guess)",
             "Forward kinematics by Newton from the home pose (or --guess): the pose, its leg lengths [m] and the "
             "limits there. Exit 2 when Newton does not converge (angles out of reach)."),
            ("dynamics", "inverse dynamics at a pose-space state: alpha, alpha_dot, alpha_ddot, tau, M",
             "Inverse dynamics (the exact Lagrange-Euler form) at a state: alpha [rad], alpha_dot [rad/s], alpha_ddot "
             "[rad/s^2], the drives' torques tau [N m], the inertia matrix M [kg m^2] and the interface load (axial, "
             "lateral [N], bending, torsion [N m]), each checked against its limit.")):
        commands[name] = q = _command(msub, name, text, description, verbose_dest="verbose_sub", func=cmd_model_report)
        _model_options(q)
    for name, flag, metavar, text in (
            ("ik", "--pose", "x,y,z,psi,theta,phi", f"ring pose: {_POSE}"), ("fk", "--alpha", "a1,...,a6",
                                                                            "input-link angles [rad] (0 at home)"),
            ("fk", "--guess", "x,y,z,psi,theta,phi", f"starting pose for Newton: {_POSE} (default home)"),
            ("dynamics", "--pose", "x,y,z,psi,theta,phi", f"ring pose: {_POSE}"),
            ("dynamics", "--velocity", "v,omega", "(v [m/s], omega [rad/s]) in B (default zero)"),
            ("dynamics", "--acceleration", "dv,domega", "(dv/dt [m/s^2], domega/dt [rad/s^2]) in B (default zero)"),
            ("dynamics", "--wrench", "F,M", "(F [N], M [N m] about the ring centre) in B, applied by the target to "
                                            "the ring (default zero)")):
        commands[name].add_argument(flag, type=_vector(flag), required=flag in ("--pose", "--alpha"), metavar=metavar,
                                    default=None if flag in ("--pose", "--alpha", "--guess") else [0.0] * 6, help=text)
    commands["dynamics"].add_argument("--payload", type=_typed("payload", _json_object), metavar="JSON|FILE",
                                      help='the captured body, the request\'s payload object {"mass": kg, "inertia": '
                                           '[3 principal moments] or 3x3 [kg m^2] about its centre of mass in R axes, '
                                           '"com": [m] in R}; inline JSON or a file')


def cmd_model(args) -> int:
    raise CLIError("model: give a subcommand: info, ik, fk or dynamics (see dockplan model --help)")


def cmd_model_report(args) -> int:
    """The report of planner.reports.mechanism as JSON on stdout; each limit violated on stderr."""
    import models
    from planner.reports import mechanism
    from planner.reports.text import pretty_json

    sets, p, bad = _overrides(args)["model"], args.params, []
    try:
        if args.model_command == "info":
            doc = mechanism.info_report(p, model_file=args.model_file, overrides=sets)
        elif args.model_command == "ik":
            doc, bad = mechanism.ik_report(p, args.pose)
        elif args.model_command == "fk":
            doc, bad = mechanism.fk_report(p, args.alpha, args.guess)
        else:
            doc, bad = mechanism.dynamics_report(p, args.pose, args.velocity, args.acceleration, args.wrench,
                                                 args.payload, payload_field="--payload")
    except models.KinematicsError as exc:
        raise CLIError(f"--alpha: {exc}") from None
    except models.ParameterError as exc:
        raise CLIError(str(exc)) from None
    _out(pretty_json(doc))
    for line in bad:
        _err(f"model {args.model_command}: outside the limits: {line}")
    return EXIT_OK


# -- serve, bench ----------------------------------------------------------------------------------------------------
def add_serve(sub) -> None:
    st = _settings()
    p = _command(sub, "serve", "run a planner service on Zenoh (GET <prefix>/plan, <prefix>/info)",
                 "Serve plans over Zenoh (service.serve.main). The embedded default needs no router and no file: a "
                 f"peer listening on {st['zenoh']['default_listen']}, prefix {st['zenoh']['prefix']}, one worker per "
                 f"core, a queue of {st['pool']['queue']}. A TCP address in use is refused before the service starts "
                 "(exit 2).")
    _zenoh_options(p, listen=True)
    p.add_argument("--workers", type=_positive_int, metavar="N",
                   help=f"solver worker processes (default: the number of cores, {os.cpu_count()} here)")
    p.add_argument("--queue", type=_int_at_least(0), metavar="N", help="requests that may wait for a worker; one "
                   f"more gets an immediate 'busy' (default {st['pool']['queue']}, service/settings.toml pool.queue)")


def cmd_serve(args) -> int:
    import zenoh
    from service import serve

    session = dict(mode=args.mode, listen=args.listen or None, connect=args.connect or None, config=args.config)
    try:
        serve.check_listen(**session)
        return int(serve.main(**session, prefix=args.prefix, workers=args.workers, queue=args.queue) or 0)
    except zenoh.ZError as exc:  # Zenoh refused the configuration or could not open
        raise CLIError(f"cannot start the service: {_short(exc)} (check --listen, --connect, --mode, --config)") from None
    except serve.ServeError as exc:  # the address is taken, or Zenoh could not open: the message names it
        raise CLIError(f"{exc} (change the address with --listen, the peers with --connect)") from None
    except ValueError as exc:  # flags that make no session (a client that listens), a malformed endpoint
        raise CLIError(str(exc)) from None


_BENCH_SECTIONS = {"models": "models.bench", "planner": "planner.bench", "service": "service.bench"}


def add_bench(sub) -> None:
    p = _command(sub, "bench", "benchmarks of the model, the planner and the service",
                 "Run the benchmarks of models/bench.py, planner/bench.py and service/bench.py and print their "
                 "tables (times in the unit each column says). A section that is not available is named, never "
                 "estimated; exit 4 if any selected section did not run.")
    p.add_argument("--quick", action="store_true", help="fewer repetitions and sizes (a smoke run)")
    p.add_argument("--only", choices=tuple(_BENCH_SECTIONS), action="append", help="run only this section (repeatable)")
    p.add_argument("--json", metavar="FILE", dest="json_file", help="also save the tables as JSON")


def cmd_bench(args) -> int:
    import importlib

    from planner.reports.text import format_bench_table, jsonable

    tables, unavailable = [], []
    for name in args.only and [n for n in _BENCH_SECTIONS if n in args.only] or _BENCH_SECTIONS:
        try:
            run = importlib.import_module(_BENCH_SECTIONS[name]).run
        except (ImportError, AttributeError) as exc:
            unavailable.append(name)
            _err(f"bench: section {name} unavailable ({_BENCH_SECTIONS[name]}: {exc}); no figures for it")
            continue
        _err(f"bench: running {name}{' (quick)' if args.quick else ''} ...")
        try:
            got = [{**t, "section": name} for t in run(quick=args.quick)]
        except Exception as exc:  # noqa: BLE001 - one section failing does not hide the others
            unavailable.append(name)
            _err(f"bench: section {name} failed: {_short(exc)}")
            continue
        tables += got
        _out("".join(format_bench_table(t) + "\n\n" for t in got).rstrip("\n") + "\n")
    if args.json_file:
        _call(f"--json {args.json_file!r}: ", Path(args.json_file).write_text,
              json.dumps({"tables": tables, "unavailable": unavailable}, indent=1, default=jsonable) + "\n")
        _err(f"bench: tables written to {args.json_file}")
    return EXIT_ERROR if unavailable else EXIT_OK


# -- parser and entry point ------------------------------------------------------------------------------------------
_VERBOSE = ("verbose", "verbose_cmd", "verbose_sub")  # -v before the command, after it, after model's subcommand
_COMMANDS = (add_plan, add_batch, add_envelope, add_boundary, add_montecarlo, add_check, add_model, add_serve,
             add_query, add_fly, add_bench)


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog: str):
        super().__init__(prog, max_help_position=34)


def _command(sub, name: str, help: str, description: str, verbose_dest: str = "verbose_cmd",
             func: Callable[[Any], int] | None = None) -> argparse.ArgumentParser:
    """A command's parser, handled by ``func`` (default ``cmd_<name>``), with -v and the exit codes' epilog."""
    p = sub.add_parser(name, help=help, description=description, formatter_class=_Formatter, epilog=EPILOG)
    p.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS, dest=verbose_dest,
                   help="more log output on stderr (-vv: debug), anywhere on the line")
    p.set_defaults(func=func or globals()[f"cmd_{name}"], command_parser=p)
    return p


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of every command."""
    top = argparse.ArgumentParser(prog="dockplan", formatter_class=_Formatter, epilog=EPILOG,
                                  description="Minimum-torque capture, alignment and retraction plans for the 6-RUPU "
                                              "docking manipulator (CasADi + Ipopt), offline or as a Zenoh service.")
    top.add_argument("-v", "--verbose", action="count", default=0, help="more log output on stderr (-vv: debug)")
    top.add_argument("--model-file", metavar="FILE", dest="g_model_file",
                     help="parameter file for every command that uses the model (also accepted after the command)")
    top.add_argument("--set", metavar="NAME=VALUE", dest="g_set", action="append", type=_typed("setting", _setting),
                     default=[], help="parameter override, SI / rad, value as JSON, repeatable (also after the "
                                      "command, where it wins)")
    sub = top.add_subparsers(dest="command", metavar="COMMAND")
    for add in _COMMANDS:
        add(sub)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (planner.reports.exits)."""
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(_join_negative_values(list(sys.argv[1:] if argv is None else argv)))
        if extra:  # named by the usage of the command they were given to
            getattr(args, "command_parser", parser).error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_INVALID
    level = min(sum(getattr(args, d, 0) for d in _VERBOSE), 2)
    logging.basicConfig(level=(logging.WARNING, logging.INFO, logging.DEBUG)[level],
                        format="%(levelname)s %(name)s: %(message)s")
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_INVALID
    name = args.command + (f" {args.model_command}" if getattr(args, "model_command", None) else "")
    if args.command in ("serve", "bench") and (args.g_set or args.g_model_file):
        _err(f"dockplan {name}: error: --set and --model-file do not apply to {args.command} (a request's 'model' "
             "field sets the parameters of its plan)")
        return EXIT_INVALID
    try:
        return args.func(args)
    except CLIError as exc:
        _err(f"dockplan {name}: error: {exc}")
        return exc.code
    except KeyboardInterrupt:
        _err(f"dockplan {name}: interrupted")
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. piped into head
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
