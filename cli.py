#!/usr/bin/env python3
"""dockplan command line: plan, batch, envelope, boundary, montecarlo, check, model, serve, query, fly, bench.

``dockplan --help``, ``dockplan COMMAND --help``. Each command is a parser ``add_<command>`` above its handler
``cmd_<command>``, which checks the options, calls one library function and prints what it returns; what loads
CasADi, jsonschema, Zenoh's client or matplotlib is imported when a command needs it. The exit codes are the
table of :mod:`planner.reports.exits`.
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
from typing import Any, Callable, Mapping, Sequence

from planner.analyses import cases, envelope, runner, studies
from planner.flight import mockup, plant
from planner.reports import plot, replyfiles, summary, text
from planner.reports.exits import EXIT_ERROR, EXIT_INFEASIBLE, EXIT_INTERRUPTED, EXIT_INVALID, EXIT_OK, exit_code
from planner.reports.exits import exit_codes_help, run_exit_code
from service.settings import settings  # the service's defaults, which the help texts state

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_INVALID", "EXIT_INFEASIBLE", "EXIT_ERROR", "EXIT_INTERRUPTED",
           "exit_code", "CLIError"]

EPILOG = exit_codes_help() + """
units: SI (m, s, kg, N, N m), angles in radians unless an option says deg; vectors in the base frame B (x the
docking axis towards the target); velocity is (v, omega), acceleration (dv/dt, domega/dt)."""
_POSE = "x_c, y_c, z_c [m], psi, theta, phi [rad]"
_SWEEP = {"--" + name.replace("_", "-"): name for name in envelope.CONDITIONS}
_VIA_ONLY = {"zenoh": ("jobs", "kill_after"), "local": ("per_instance", "wait", "connect", "mode", "config", "prefix")}
_BENCH = {"models": "models.bench", "planner": "planner.bench", "service": "service.bench"}


class CLIError(Exception):
    """A refusal to print as ``dockplan CMD: error: MESSAGE`` with an exit code."""

    def __init__(self, message: str, code: int = EXIT_INVALID):
        super().__init__(message)
        self.code = code


# -- option types (an ArgumentTypeError is a usage error naming the option: exit 2) --------------------------------
def _numbers(text: str, what: str, n: int | None = None, low: float = -math.inf) -> list[float]:
    out = []
    for s in (s.strip() for s in text.split(",")):
        try:
            out.append(float(s))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{s!r} is not a number (expected {what})") from None
        if not math.isfinite(out[-1]):
            raise argparse.ArgumentTypeError(f"{s!r} is not a finite number (expected {what})")
    if n is not None and len(out) != n:
        raise argparse.ArgumentTypeError(f"expected {what}; got {len(out)} in {text!r}")
    if min(out) < low:
        raise argparse.ArgumentTypeError(f"values must be >= {low:g} (a magnitude), got {out}")
    return out


def _sweep_list(name: str) -> Callable[[str], tuple[float, ...]]:
    unit, magnitude, _ = envelope.CONDITIONS[name]
    return lambda t: tuple(_numbers(t, f"numbers [{unit}]", low=0.0 if magnitude else -math.inf))


def _at_least(low: float, integer: bool = False, inclusive: bool = True) -> Callable[[str], Any]:
    def parse(text: str) -> float | int:
        if integer and not text.strip().lstrip("-").isdigit():
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer")
        v = int(text) if integer else _numbers(text, "a number", 1)[0]
        if v < low or (v == low and not inclusive):
            raise argparse.ArgumentTypeError(f"must be at least {low:g}, got {v}" if integer else
                                             f"must be a finite number {'>=' if inclusive else '>'} {low:g}, got {text!r}")
        return v
    return parse


_positive_int, _positive, _nonnegative, _count = (_at_least(1, True), _at_least(0, inclusive=False), _at_least(0),
                                                  _at_least(0, True))


def _json(text: str, what: str) -> Any:
    """JSON (no NaN or Infinity), inline or, when ``what`` is a file and ``text`` no object, a file's."""
    try:
        src = text if what != "file" or text.lstrip().startswith("{") else Path(text).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise argparse.ArgumentTypeError(f"{text!r} is neither a JSON object nor a readable file ({why})") from None
    try:
        return json.loads(src, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(f"{c} is not a number")))
    except (ValueError, RecursionError) as exc:
        raise argparse.ArgumentTypeError(f"not valid JSON ({exc})" if what == "file" else what) from None


def _setting(text: str) -> tuple[str, Any]:
    name, sep, value = (s.strip() for s in text.partition("="))
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected name=value (e.g. tau_max=5 or g=[0,0,-9.81]), got {text!r}")
    return name, _json(value, f"the value of {name!r} must be a JSON number or list, got {value!r}")


def _noise(text: str) -> mockup.Noise:
    p, a, v, w = _numbers(text, "4 comma-separated numbers >= 0: position [m], angle [deg], speed [m/s], rate "
                                "[deg/s]", 4, low=0.0)
    return mockup.Noise(p, math.radians(a), v, math.radians(w))


def _mismatch(text: str) -> plant.Mismatch:
    try:
        return plant.parse_mismatch(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--pose -0.1,0,...`` -> ``--pose=-0.1,0,...`` (argparse takes a leading '-' for an option)."""
    out, i = [], 0
    while i < len(argv):
        a, nxt = argv[i], argv[i + 1] if i + 1 < len(argv) else ""
        joined = a.startswith("--") and "=" not in a and len(nxt) > 1 and nxt[0] == "-" and nxt[1] in "0123456789."
        out.append(f"{a}={nxt}" if joined else a)
        i += 2 if joined else 1
    return out


# -- option groups -------------------------------------------------------------------------------------------------
def _model_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model parameters")
    g.add_argument("--model-file", metavar="FILE", help="parameter file (TOML, the format of models/default.toml)")
    g.add_argument("--set", metavar="NAME=VALUE", action="append", type=_setting, default=[],
                   help="override a parameter by name ('model info'), SI / rad, value as JSON (e.g. tau_max=5, "
                        "g=[0,0,-9.81]); repeatable; wins over the file and a request's 'model'")


def _transcription_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("transcription and budget (override the request's 'grid' and 'timeout')")
    g.add_argument("--intervals", type=_positive_int, metavar="N", help="collocation intervals per phase")
    g.add_argument("--method", metavar="NAME", help="transcription: hermite-simpson or legendre-gauss-radau")
    g.add_argument("--timeout", type=_positive, metavar="S", help="wall-clock budget of each solve [s] (without it "
                   f"or the request's: {settings()['pool']['default_timeout']:g} s on a service and in a batch)")


def _zenoh_options(p: argparse.ArgumentParser, *, serve: bool = False, title: str = "Zenoh", wait: str = "") -> Any:
    """--mode, --connect, --listen (serve), --config, --prefix, --wait (``wait``: of what): onto the Zenoh config."""
    z, cs, g = settings()["zenoh"], settings()["client"], p.add_argument_group(title)
    g.add_argument("--mode", choices=("peer", "client", "router")[:3 if serve else 2], help="Zenoh session mode "
                   "(default: " + ("peer, or client when only --connect is given)" if serve else "client)"))
    g.add_argument("--connect", metavar="ENDPOINT", action="append", default=[], help="endpoint of a planner or "
                   f"router, e.g. tcp/127.0.0.1:7447 (repeatable; default {'none' if serve else cs['connect']})")
    if serve:
        g.add_argument("--listen", metavar="ENDPOINT", action="append", default=[],
                       help=f"endpoint to listen on (repeatable; default {z['default_listen']} without --connect)")
    g.add_argument("--config", metavar="FILE", help="Zenoh configuration file (json5); the flags above go on top")
    g.add_argument("--prefix", metavar="KEY", help=f"key prefix of the planner (default {z['prefix']})")
    if wait:
        g.add_argument("--wait", type=_positive, metavar="S", help=f"how long to wait for {wait} [s] (default "
                       f"{cs['timeout']:g} s, service/settings.toml client.timeout)")
    return g


def _runner_options(p: argparse.ArgumentParser, unit: str) -> None:
    """The runner flags of batch, boundary and montecarlo (their rule: :func:`_check_via`)."""
    p.add_argument("--via", choices=("local", "zenoh"), default="local",
                   help="local worker processes (default) or every live planner service on the prefix (Zenoh)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar or progress lines on stderr")
    g = p.add_argument_group("--via local")
    g.add_argument("-j", "--jobs", type=_positive_int, metavar="N", help="worker processes (default: the cores)")
    g.add_argument("--kill-after", type=_positive, metavar="S", help=f"hard limit per {unit} [s] from when a worker "
                   f"takes it (default: its budget + {settings()['pool']['kill_grace']:g} s), then a timeout")
    _transcription_options(p)
    _model_options(p)
    _zenoh_options(p, title="--via zenoh", wait="each reply").add_argument(
        "--per-instance", type=_positive_int, metavar="N", help="requests in flight per instance (default: its workers)")


def _reply_options(p: argparse.ArgumentParser) -> None:
    """The request and the outputs of a command that plans one (plan, query)."""
    p.add_argument("request", nargs="?", metavar="REQUEST.json", help="the request (service/API.md), '-' stdin; "
                   "omitted: planner.default_request(), a 12 t IDSS-corner capture, align, retract")
    p.add_argument("-o", "--output", metavar="FILE", help="write the reply: .json (as sent), .npz (arrays + "
                   "reply_json) or .csv (a row per sample, headers 'name [unit]', the rest in <stem>.meta.json)")
    p.add_argument("--plot", metavar="FILE.png", help="draw pose, legs, speeds, torques and interface loads with "
                   "their limits (.png, .svg, .pdf; needs dockplan[plot])")
    p.add_argument("--json", action="store_true", help="print the reply as JSON instead of the summary")
    _transcription_options(p)


# -- helpers -------------------------------------------------------------------------------------------------------
def _out(line: str = "") -> None:
    print(line, flush=True)


def _err(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _short(exc: BaseException) -> str:
    """An exception as one line, without the source location Zenoh appends to its errors."""
    return f"{type(exc).__name__}: {str(exc).split(' at /', 1)[0].strip()}"


def _call(what: str, fn: Callable[..., Any], *args: Any, code: int = EXIT_INVALID, **kw: Any) -> Any:
    """``fn(*args, **kw)``; its ValueError or OSError one line after ``what`` (exit ``code``)."""
    try:
        return fn(*args, **kw)
    except (OSError, ValueError) as exc:
        field = f"[field {exc.field}] " if getattr(exc, "field", None) else ""  # a refused request names it
        raise CLIError(f"{what}{field}{exc.strerror if isinstance(exc, OSError) and exc.strerror else exc}",
                       code) from None


def _overrides(args) -> dict[str, Any]:
    """The request overrides of --set (the global ones first), --model-file, --timeout, --intervals, --method;
    ``args.params``: the parameters they make (planner.analyses.cases.load_overrides)."""
    args.model_file = getattr(args, "model_file", None) or args.g_model_file
    args.params, overrides = _call("", cases.load_overrides, args.model_file, dict(args.g_set + getattr(args, "set", [])),
                                   timeout=getattr(args, "timeout", None),
                                   grid={k: getattr(args, k) for k in ("intervals", "method") if getattr(args, k, None)})
    return overrides


def _request(args, default_changes: Mapping[str, Any] | None = None) -> dict:
    """The request of ``args.request`` (a file, '-', or the default with ``default_changes``), overrides applied."""
    overrides, raw = _overrides(args), _call("", cases.read_request, args.request)
    return cases.merge_overrides({**raw, **(default_changes or {})} if args.request is None else raw, **overrides)


def _check_outputs(args, reply_formats: bool = False, plot_file: str | None = None) -> None:
    """Refuse, before any work, an output that cannot be written, and a plot without matplotlib."""
    plot_file = plot_file or getattr(args, "plot", None)
    for flag, path, formats in (("-o", args.output if reply_formats else None, replyfiles.REPLY_FORMATS),
                                ("--save-request", getattr(args, "save_request", None), (".json",)),
                                ("--plot", plot_file, plot.PLOT_FORMATS)):
        if path:
            _call(f"{flag} {str(path)!r}: ", replyfiles.check_output_path, path, formats)
    if plot_file and (why := plot.plotting_missing()):
        raise CLIError(f"--plot needs matplotlib: {why}")


def _draw(name: str, data: Any, path: str) -> None:
    """Draw ``data`` with ``planner.reports.plot.<name>`` into ``path`` (a failure: exit 4, naming the file)."""
    _err(f"plot written to {_call(f'--plot {path!r}: ', getattr(plot, name), data, path, code=EXIT_ERROR)}")


def _report_reply(reply: Mapping[str, Any], args) -> int:
    """Print, save and draw a reply; the exit code of its status."""
    _out(json.dumps(reply, separators=(",", ":")) if args.json else "\n".join(summary.summarize_reply(reply)))
    if args.output:
        p = _call(f"-o {args.output!r}: ", replyfiles.write_reply, reply, args.output)
        _err(f"reply written to {p}" + (f" and {replyfiles.csv_meta_path(p)}" if p.suffix.lower() == ".csv" else ""))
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
        raise CLIError(f"{', '.join('--' + n.replace('_', '-') for n in wrong)} need --via "
                       + ("local (with --via zenoh: --per-instance N for the requests in flight per service, --wait S "
                          "for the wait of each reply)" if args.via == "zenoh" else "zenoh"))


def _runner(args) -> contextlib.AbstractContextManager[runner.PlanMany]:
    """The runner of the --via flags (service.batch.open_runner); no Zenoh session is a RunnerFailed (exit 4)."""
    from service.batch import open_runner
    return open_runner(args.via, jobs=args.jobs, kill_after=args.kill_after, wait=args.wait, prefix=args.prefix,
                       per_instance=args.per_instance, **_session(args))


def _ended(command: str, result: runner.BatchResult, head: str, noun: str, failed: str) -> int:
    """Print how a batch ended (``head``, its tally); its exit code (planner.reports.exits.run_exit_code)."""
    _out(f"{head}  {result.tally}")
    if result.interrupted:
        _err(f"{command}: interrupted; {len(result.missing)} {noun} not done; rerun the same command to resume")
    elif result.failure:
        _err(f"dockplan {command}: error: {failed} ({result.failure}); {len(result.missing)} {noun} not done; "
             "rerun to resume")
    return run_exit_code(result.interrupted, result.failure)


# -- the commands: each handler registered with its parser's options ----------------------------------------------
_COMMANDS: dict[str, tuple[str, str, tuple, Callable[[Any], int]]] = {}


def _command(name: str, help: str, *options: Any, description: str = "") -> Callable:
    """Register the decorated handler as command ``name`` (``"model ik"``: a subcommand of ``model``) with the
    options of its parser: ``_arg(flags, keywords)`` of :meth:`~argparse.ArgumentParser.add_argument`, or a
    function adding a group of them; its --help says ``description`` (default ``help``)."""
    def register(handler: Callable[[Any], int]) -> Callable[[Any], int]:
        _COMMANDS[name] = (help, description or help[0].upper() + help[1:] + ".", options, handler)
        return handler
    return register


def _arg(*flags: str, **keywords: Any) -> tuple[tuple[str, ...], dict[str, Any]]:
    return flags, keywords


@_command("plan", "plan one request (default: the embedded IDSS-corner capture, align, retract)",
          _reply_options, _arg("--save-request", metavar="FILE.json", help="also write the request as planned"),
          _arg("--request-only", action="store_true", help="print the request as planned (JSON) and stop"),
          _model_options, description="Plan one request and print its summary: status, horizon [s], peak torques "
          "[N m], interface loads [N, N m] against their limits, solve time [s], verification.")
def cmd_plan(args) -> int:
    request = _request(args)
    if args.request_only:
        _out(text.pretty_json(request))
        return EXIT_OK
    _check_outputs(args, reply_formats=True)
    if args.save_request:
        _call(f"--save-request {args.save_request!r}: ", Path(args.save_request).write_text,
              text.pretty_json(request) + "\n")
        _err(f"request written to {args.save_request}")
    from planner.api import plan_request
    with text.native_stdout_to_stderr():
        reply = plan_request(request)
    return _report_reply(reply, args)


@_command("query", "send one request to a running planner service (service.client.plan) and print the reply",
          _reply_options, lambda p: _zenoh_options(p, wait="the reply (the solve's budget is --timeout)"),
          _model_options)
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


_FLIGHT = mockup.flight_settings()


@_command("fly", "fly a capture plan in closed loop on a simulated, mismatched vehicle",
          _arg("request", nargs="?", metavar="REQUEST.json", help="a capture request, '-' for stdin (default: the "
               "capture of planner.default_request())"),
          _arg("--mismatch", type=_mismatch, metavar="mass=F,inertia=F,com=D", help="the true vehicle: mass and "
               "inertia factors, centre of mass D [m] further out (default none)"),
          _arg("--noise", type=_noise, metavar="P,A,V,W", default=mockup.Noise(), help="sensor noise, standard "
               "deviations: position [m], angle [deg], speed [m/s], rate [deg/s] (default none)"),
          _arg("--seed", type=_count, default=0, metavar="N", help="seed of the sensor noise (default 0)"),
          _arg("--rate", type=_positive, metavar="HZ", help=f"replans per s (default {_FLIGHT.replan_rate:g})"),
          _arg("--hold", type=_nonnegative, metavar="S", help=f"start.hold [s] (default {_FLIGHT.hold:g})"),
          _arg("--open-loop", action="store_true", help="fly the first plan's torques alone, to compare"),
          _arg("--via", choices=("local", "zenoh"), default="local", help="plans from this process or over Zenoh"),
          _arg("--plot", metavar="FILE.png", help="draw planned against flown (needs dockplan[plot])"),
          _transcription_options, lambda p: _zenoh_options(p, title="--via zenoh", wait="each reply"), _model_options,
          description=f"Fly a capture as a flight computer would (tau - gain . e at {_FLIGHT.control_rate:g} Hz, "
          "replans with 'continue' and 'start.hold') on the model carrying the true vehicle. Exit 0 within the "
          f"targets (< {_FLIGHT.speed * 1e3:g} mm/s, < {math.degrees(_FLIGHT.rate):g} deg/s, torque within "
          f"{_FLIGHT.torque:.0%} of tau_max, legs within {_FLIGHT.stop * 1e3:g} mm of a stop), 3 naming the misses.")
def cmd_fly(args) -> int:
    if args.via == "local" and (args.connect or args.mode or args.config or args.prefix or args.wait):
        raise CLIError("--connect, --mode, --config, --prefix and --wait need --via zenoh")
    request = _request(args, {"kind": "capture", "id": "default-capture"})
    if request.get("kind") != "capture":
        raise CLIError(f"the request's kind is {request.get('kind')!r}: fly flies a capture")
    _check_outputs(args)
    settings = _call("--rate/--hold: ", _FLIGHT.replace, replan_rate=args.rate, hold=args.hold)
    truth = _call("the request is refused: ", plant.mismatched_plant, request, args.mismatch)
    from service.batch import open_plan_function
    try:  # over Zenoh: one session for the whole flight
        with open_plan_function(args.via, prefix=args.prefix, wait=args.wait, **_session(args)) as plan, \
                text.native_stdout_to_stderr():
            f = mockup.fly(request, plan, truth, mockup.Sensor(args.noise, seed=args.seed), settings=settings,
                           closed_loop=not args.open_loop)
    except mockup.FlightError as exc:
        raise CLIError(str(exc), exit_code(exc.reply) if exc.reply else EXIT_INVALID) from None
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types (no route, bad endpoint)
        raise CLIError(f"flight failed: {_short(exc)}", EXIT_ERROR) from None
    _out(mockup.format_flight(f, settings, plant.mismatch_text(args.mismatch)))
    if args.plot:
        _draw("plot_flight", f, args.plot)
    return EXIT_OK if f.margins.met else EXIT_INFEASIBLE


_CASES = _arg("cases", metavar="CASES", help="a JSON-lines file (a request per line) or a folder of *.json")


@_command("batch", "plan many requests in worker processes, resumable", _CASES,
          _arg("-o", "--output", metavar="DIR", required=True, help="folder for the results (created)"),
          _arg("--retry-errors", action="store_true", help="plan the cases answered with an error again (timeout, "
               "busy, solver_failed, internal; not invalid_request)"),
          _arg("--no-table", action="store_true", help="do not print the per-case table (counts only)"),
          lambda p: _runner_options(p, "case"), description="Plan every case of CASES; write DIR/<case>.json, "
          "DIR/requests/ (each request as planned) and DIR/summary.csv (units in its headers). A rerun skips the "
          "cases done.")
def cmd_batch(args) -> int:
    _check_via(args)
    overrides, todo = _overrides(args), _call("", cases.load_cases, args.cases)
    _call(f"-o {args.output!r}: ", replyfiles.make_output_folder, args.output)
    _err(f"batch: {len(todo)} cases from {args.cases} -> {args.output}" + " via zenoh" * (args.via == "zenoh"))
    with _runner(args) as plan_many:
        result = _call(f"-o {args.output!r}: ", runner.run_batch, todo, args.output, plan_many, **overrides,
                       retry_errors=args.retry_errors, progress=False if args.no_progress else None, code=EXIT_ERROR)
    _out(summary.format_counts(result.rows) if args.no_table else summary.format_table(result.rows))
    return _ended("batch", result, f"summary: {result.summary}", "cases",
                  "the service did not take the batch" if args.via == "zenoh" else "the batch stopped")


def _sweep_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("sweep (comma-separated values; the sweep is every combination)")
    for flag, name in _SWEEP.items():
        (unit, _, what), default = envelope.CONDITIONS[name], getattr(envelope.EnvelopeSweep(), name)
        g.add_argument(flag, type=_sweep_list(name), default=default, metavar="LIST",
                       help=f"{what} [{unit}] (default {','.join(f'{v:g}' for v in default)})")
    g.add_argument("--kind", choices=("capture", "sequence"), default="capture", help="capture, or the sequence")


@_command("envelope", "build the contact-envelope sweep (default: the IDSS envelope) as CASES, or plot its results",
          _arg("-o", "--output", metavar="CASES.jsonl", help="write the cases here"),
          _arg("--plot", nargs=2, metavar=("SUMMARY.csv", "FILE.png"), help="plot a batch summary instead"),
          _sweep_options, _transcription_options, _model_options)
def cmd_envelope(args) -> int:
    if bool(args.plot) == bool(args.output):
        raise CLIError("give either -o CASES.jsonl (build the sweep) or --plot SUMMARY.csv FILE.png" if args.plot
                       else "-o CASES.jsonl is required (or --plot SUMMARY.csv FILE.png)")
    if args.plot:
        _check_outputs(args, plot_file=args.plot[1])
        rows = _call(f"{args.plot[0]!r}: ", summary.read_summary, args.plot[0])
        _err(f"plot written to {_call(f'{args.plot[0]}: ', plot.plot_envelope, rows, args.plot[1])}")
        _out(summary.format_counts(rows))
        return EXIT_OK
    from planner.contact import contact_request
    o = _overrides(args)  # the start pose: at the home extension of the parameters in use
    sweep = envelope.EnvelopeSweep(kind=args.kind, **{name: getattr(args, name) for name in _SWEEP.values()})
    reqs = _call("the sweep gives an invalid request: ", envelope.envelope_cases, sweep,
                 functools.partial(contact_request, params=args.params), model={**o["model_base"], **o["model"]},
                 request_grid=o["grid"], timeout=args.timeout)
    _out(f"{len(reqs)} cases written to {_call(f'-o {args.output!r}: ', cases.write_cases, reqs, args.output)}")
    return EXIT_OK


_AXES = studies.study_settings().axes


@_command("boundary", "the largest closing speed (lateral speed, rate) captured, per case, and what binds", _CASES,
          _arg("-o", "--output", metavar="OUT.json", required=True, help="the boundary file (JSON; the end replies "
               "in OUT.replies/, the probes kept for a rerun in OUT.replies/probes/)"),
          _arg("--axis", choices=tuple(studies.AXES), default="closing_speed", help="closing_speed (-v_x) [m/s], "
               "lateral_speed [m/s], rate |omega| [rad/s], separation_speed [m/s] (default closing_speed)"),
          *(_arg(f"--{key}", type=_positive, metavar="X", help=f"{what} (default: " + ", ".join(
              f"{a} {getattr(_AXES[a], key):g} {u}" for a, u in studies.AXES.items()) + ")")
            for key, what in (("tol", "bracket width to reach"), ("max", "largest value probed"))),
          _arg("--min", type=float, metavar="X", help="smallest value probed (default 0)"),
          _arg("--plot", metavar="FILE.png", help="draw the boundary against vehicle mass, by binding limit"),
          lambda p: _runner_options(p, "plan"))
def cmd_boundary(args) -> int:
    from planner.analyses import boundary
    _check_via(args)
    _call(f"-o {args.output!r}: ", replyfiles.check_output_path, args.output, (".json",))
    _check_outputs(args)
    rng = _call("--min/--max/--tol: ", boundary.axis_range, args.axis, args.min, args.max, args.tol)
    overrides, todo, out = _overrides(args), _call("", cases.load_cases, args.cases), Path(args.output)
    _err(f"boundary: {len(todo)} cases from {args.cases}, {args.axis} in [{rng.min:g}, {rng.max:g}] to {rng.tol:g}"
         + " via zenoh" * (args.via == "zenoh"))
    with _runner(args) as plan_many:  # Ctrl-C or a runner that fails: the probes done are kept for a rerun
        rows = boundary.find_boundaries(todo, plan_many, axis=args.axis, lo=rng.min, hi=rng.max, tol=rng.tol,
                                        overrides=overrides, cache=out.with_name(out.stem + ".replies") / "probes",
                                        progress=not args.no_progress)
    p = _call(f"-o {args.output!r}: ", boundary.write_boundaries, rows, out, settings={"axis": args.axis, **vars(rng)})
    _out(boundary.format_boundaries(rows) + f"\nboundaries: {p}  ({len(rows)} cases)")
    if args.plot:
        _draw("plot_boundary", [r.to_dict() for r in rows], args.plot)
    return EXIT_OK


@_command("montecarlo", "capture probability under dispersed contact states and vehicles",
          _arg("dispersions", metavar="DISPERSIONS", help="the study (.toml or JSON: planner/examples/dispersion.toml)"),
          _arg("-n", "--samples", type=_positive_int, required=True, metavar="N", help="number of samples"),
          _arg("-o", "--output", metavar="DIR", required=True, help="folder for the results (created)"),
          _arg("--seed", type=_count, default=0, metavar="S", help="seed of the design (default 0)"),
          _arg("--sampler", choices=studies.SAMPLERS, default="sobol", help="the design (default sobol)"),
          _arg("--plot", metavar="FILE.png", help="draw the margins and the samples (needs dockplan[plot])"),
          _arg("--retry-errors", action="store_true", help="plan the samples answered with an error again"),
          lambda p: _runner_options(p, "sample"), description="Plan N samples of the study's dispersions as a "
          "resumable batch; write DIR/report.json: the capture probability with its 95 % intervals, each limit's "
          "margins, the worst samples.")
def cmd_montecarlo(args) -> int:
    from planner.analyses.montecarlo import format_report, load_study, run_study
    _check_via(args)
    _check_outputs(args)
    study = _call(f"cannot read {args.dispersions!r}: ", load_study, args.dispersions)
    overrides, out = _overrides(args), _call(f"-o {args.output!r}: ", replyfiles.make_output_folder, args.output)
    _err(f"montecarlo: {args.samples} samples of {study.source} -> {out}" + " via zenoh" * (args.via == "zenoh"))
    with _runner(args) as plan_many:
        try:
            done = run_study(study, args.samples, out, plan_many, seed=args.seed, sampler=args.sampler,
                             overrides=overrides, retry_errors=args.retry_errors,
                             progress=False if args.no_progress else None)
        except OSError as exc:  # a result that cannot be written (disk full, folder removed)
            raise CLIError(f"-o {args.output!r}: {exc.strerror or exc}; rerun to resume", EXIT_ERROR) from None
        except ValueError as exc:  # the folder holds another study
            raise CLIError(str(exc)) from None
    _out(format_report(done.report))
    if args.plot:
        _draw("plot_dispersion", done.report, args.plot)
    return _ended("montecarlo", done.result, f"report: {done.report_path}", "samples", "the run stopped")


@_command("check", "re-verify a saved plan independently (re-simulation and limits)",
          _arg("reply", metavar="REPLY", help="a reply as plan -o writes it: .json, .npz, or .csv and .meta.json"),
          _arg("--request", metavar="REQUEST.json", help="the request it answers, when the reply does not say"),
          _arg("--json", action="store_true", help="print the verification as JSON"), _model_options,
          description="Re-simulate a reply's plan under its torques and re-check every limit (planner.verify): state "
          "error (alpha [rad], alpha_dot [rad/s]), pose error [m, rad], each violation with its bound in units.")
def cmd_check(args) -> int:
    reply = _call(f"cannot read {args.reply!r}: ", replyfiles.read_reply, args.reply)
    request, o = _call("", cases.read_request, args.request) if args.request else None, _overrides(args)
    if o["model_base"] or o["model"]:
        request = cases.merge_overrides(request or {}, model=o["model"], model_base=o["model_base"])
    if not (isinstance(reply.get("t"), list) and reply["t"]):
        raise CLIError(f"{args.reply}: the reply (status {reply.get('status')}) holds no plan to check")
    if request is None and "payload" not in reply:
        _err("check: no --request given and the reply carries no payload: assuming no payload and the default model")
    from planner.verify import check_reply
    with text.native_stdout_to_stderr():  # a refused request is a ValueError
        ver = _call(f"{args.request or args.reply}: cannot check: ", check_reply, reply, request)
    said = reply.get("verification") if isinstance(reply.get("verification"), Mapping) else {}
    _out(json.dumps(ver, separators=(",", ":"), default=text.jsonable) if args.json else summary.verification_line(ver)
         + (f"\n(the reply itself says: {'passed' if said['passed'] else 'FAILED'})" if "passed" in said else ""))
    return EXIT_OK if ver.get("passed") else EXIT_INFEASIBLE


@_command("model", "the mechanism model: parameters, kinematics, dynamics (JSON output)", description="The model "
          "of models/MODEL.md as JSON; ik, fk and dynamics flag each limit in 'within_limits', violations on stderr.")
def cmd_model(args) -> int:
    raise CLIError("model: give a subcommand: info, ik, fk or dynamics (see dockplan model --help)")


def _state(flag: str, metavar: str, units: str, what: str = "", required: bool = False) -> tuple:
    """A vector option of 6 numbers in ``units`` (named in its help and its errors); zeros unless ``required``."""
    return _arg(flag, type=lambda t: _numbers(t, f"6 comma-separated numbers: {units}", 6), required=required,
                metavar=metavar, help=what + units, default=None if required or flag == "--guess" else [0.0] * 6)


_POSE_ARG = _state("--pose", "x,y,z,psi,theta,phi", _POSE, "ring pose: ", True)


@_command("model info", "the parameters with units [SI, rad], descriptions, digest and derived values", _model_options)
@_command("model ik", "inverse kinematics: alpha [rad], leg lengths [m], joint angles [rad], limits, conditioning",
          _POSE_ARG, _model_options)
@_command("model fk", "forward kinematics by Newton: the pose of alpha [rad] (exit 2 out of reach)",
          _state("--alpha", "a1,...,a6", "alpha_1..alpha_6 [rad] (0 at home)", "input-link angles: ", True),
          _state("--guess", "x,y,z,psi,theta,phi", _POSE, "starting pose for Newton (default home): "), _model_options)
@_command("model dynamics", "inverse dynamics: tau [N m], M [kg m^2], rates [rad/s, rad/s^2], interface load [N, N m]",
          _POSE_ARG, _state("--velocity", "v,omega", "v_x, v_y, v_z [m/s], omega_x, omega_y, omega_z [rad/s], in B"),
          _state("--acceleration", "dv,domega", "dv/dt [m/s^2], domega/dt [rad/s^2], in B"),
          _state("--wrench", "F,M", "F [N], M [N m] about the ring centre, in B, applied by the target"),
          _arg("--payload", type=lambda t: _json(t, "file"), metavar="JSON|FILE", help="the captured body, a request's "
               'payload {"mass" [kg], "inertia" [kg m^2], "com" [m]}: inline JSON or a file'), _model_options)
def cmd_model_report(args) -> int:
    import models
    from planner.reports import mechanism
    sets, p, name = _overrides(args)["model"], args.params, args.model_command
    try:
        doc, bad = (mechanism.info_report(p, model_file=args.model_file, overrides=sets), []) if name == "info" else \
            mechanism.ik_report(p, args.pose) if name == "ik" else mechanism.fk_report(p, args.alpha, args.guess) \
            if name == "fk" else mechanism.dynamics_report(p, args.pose, args.velocity, args.acceleration, args.wrench,
                                                           args.payload, payload_field="--payload")
    except models.KinematicsError as exc:
        raise CLIError(f"--alpha: {exc}") from None
    except models.ParameterError as exc:
        raise CLIError(str(exc)) from None
    _out(text.pretty_json(doc))
    for line in bad:
        _err(f"model {name}: outside the limits: {line}")
    return EXIT_OK


_ST = settings()


@_command("serve", "run a planner service on Zenoh (GET <prefix>/plan, <prefix>/info)",
          lambda p: _zenoh_options(p, serve=True),
          _arg("--workers", type=_positive_int, metavar="N", help=f"worker processes (default: {os.cpu_count()})"),
          _arg("--queue", type=_count, metavar="N", help="requests that may wait for a worker, one more is answered "
               f"busy (default {_ST['pool']['queue']}, service/settings.toml pool.queue)"),
          description=f"Serve plans over Zenoh (service.serve.main); the embedded default needs no router and no "
          f"file: a peer listening on {_ST['zenoh']['default_listen']}, prefix {_ST['zenoh']['prefix']}, one worker "
          f"per core, a queue of {_ST['pool']['queue']}. An address in use is refused before it starts (exit 2).")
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


@_command("bench", "benchmarks of the model, the planner and the service (a section not available: exit 4)",
          _arg("--quick", action="store_true", help="fewer repetitions and sizes (a smoke run)"),
          _arg("--only", choices=tuple(_BENCH), action="append", help="run only this section (repeatable)"),
          _arg("--json", metavar="FILE", dest="json_file", help="also save the tables as JSON"))
def cmd_bench(args) -> int:
    import importlib
    tables, unavailable = [], []
    for name in [n for n in _BENCH if n in (args.only or _BENCH)]:
        try:
            run = importlib.import_module(_BENCH[name]).run
        except (ImportError, AttributeError) as exc:
            unavailable.append(name)
            _err(f"bench: section {name} unavailable ({_BENCH[name]}: {exc}); no figures for it")
            continue
        _err(f"bench: running {name}{' (quick)' if args.quick else ''} ...")
        try:
            got = [{**t, "section": name} for t in run(quick=args.quick)]
        except Exception as exc:  # noqa: BLE001 - one section failing does not hide the others
            unavailable.append(name)
            _err(f"bench: section {name} failed: {_short(exc)}")
            continue
        tables += got
        _out("".join(text.format_bench_table(t) + "\n\n" for t in got).rstrip("\n") + "\n")
    if args.json_file:
        _call(f"--json {args.json_file!r}: ", Path(args.json_file).write_text,
              json.dumps({"tables": tables, "unavailable": unavailable}, indent=1, default=text.jsonable) + "\n")
        _err(f"bench: tables written to {args.json_file}")
    return EXIT_ERROR if unavailable else EXIT_OK


# -- parser and entry point ----------------------------------------------------------------------------------------
_VERBOSE = ("verbose", "verbose_cmd", "verbose_sub")  # -v before the command, after it, after model's subcommand
_RESUMABLE, _RESUME = ("batch", "boundary", "montecarlo"), "; what is done is kept: rerun the same command to resume"


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of every command."""
    top = argparse.ArgumentParser(prog="dockplan", formatter_class=argparse.RawDescriptionHelpFormatter,
                                  epilog=EPILOG, description="Minimum-torque capture, alignment and retraction plans "
                                  "for the 6-RUPU docking manipulator (CasADi + Ipopt), offline or as a Zenoh service.")
    top.add_argument("-v", "--verbose", action="count", default=0, help="more log output on stderr (-vv: debug)")
    top.add_argument("--model-file", metavar="FILE", dest="g_model_file", help="parameter file of every command "
                     "that uses the model (also after the command)")
    top.add_argument("--set", metavar="NAME=VALUE", dest="g_set", action="append", type=_setting, default=[],
                     help="parameter override, SI / rad, JSON value (also after the command, where it wins)")
    subs = {"": top.add_subparsers(dest="command", metavar="COMMAND")}
    for name, (help, description, options, handler) in _COMMANDS.items():
        parent, _, leaf = name.rpartition(" ")
        p = subs[parent].add_parser(leaf, help=help, description=description, epilog=EPILOG, formatter_class=lambda
                                    prog: argparse.RawDescriptionHelpFormatter(prog, max_help_position=34))
        p.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS, dest=_VERBOSE[1 + bool(parent)],
                       help="more log output on stderr (-vv: debug), anywhere on the line")
        p.set_defaults(func=handler, command_parser=p)
        for option in options:
            option(p) if callable(option) else p.add_argument(*option[0], **option[1])
        if name == "model":
            subs[name] = p.add_subparsers(dest="model_command", metavar="SUBCOMMAND")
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
    verbosity = min(sum(getattr(args, d, 0) for d in _VERBOSE), 2)
    logging.basicConfig(level=(logging.WARNING, logging.INFO, logging.DEBUG)[verbosity],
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
    except runner.RunnerFailed as exc:  # no worker starts, no service answers
        _err(f"dockplan {name}: error: {exc}" + _RESUME * (args.command in _RESUMABLE))
        return EXIT_ERROR
    except KeyboardInterrupt:
        _err(f"dockplan {name}: interrupted" + _RESUME * (args.command in _RESUMABLE))
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. piped into head
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
