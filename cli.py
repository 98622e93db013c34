#!/usr/bin/env python3
"""dockplan command line: each handler ``cmd_<command>`` is registered with its parser's options (:func:`_command`),
checks them, calls one library function and prints what it returns. CasADi, jsonschema, Zenoh's client and
matplotlib are imported by the commands that need them only. Exit codes: :mod:`planner.reports.exits`."""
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

from planner.analyses import cases, envelope, faults, runner, studies
from planner.flight import events, mockup, plant
from planner.flight.settings import flight_settings
from planner.reports import plot, replyfiles, summary, text
from planner.reports.exits import (EXIT_ERROR, EXIT_INFEASIBLE, EXIT_INTERRUPTED, EXIT_INVALID, EXIT_OK, exit_code,
                                   exit_codes_help, run_exit_code)
from planner.reports.options import json_value as _json, numbers as _numbers, setting as _setting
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
_RESUMABLE, _RESUME = ("batch", "boundary", "montecarlo"), "; what is done is kept: rerun the same command to resume"
_VERBOSE = ("verbose", "verbose_cmd", "verbose_sub")  # -v before the command, after it, after model's subcommand
_ST, _FLIGHT, _AXES = settings(), flight_settings(), studies.study_settings().axes


class CLIError(Exception):
    """A refusal to print as ``dockplan CMD: error: MESSAGE`` with an exit code."""

    def __init__(self, message: str, code: int = EXIT_INVALID):
        super().__init__(message)
        self.code = code


def _typed(parse: Callable[[str], Any]) -> Callable[[str], Any]:  # ValueError: a usage error naming the option
    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return convert


def _at_least(low: float, cast: type = float, strict: bool = False) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        try:
            v = cast(text)
        except ValueError:
            raise ValueError(f"{text!r} is not {'an integer' if cast is int else 'a number'}") from None
        if not math.isfinite(v) or v < low or (strict and v == low):
            raise ValueError(f"must be {'more than' if strict else 'at least'} {low:g}, got {text!r}")
        return v
    return _typed(parse)


_positive_int, _count, _positive, _nonnegative = _at_least(1, int), _at_least(0, int), _at_least(0, strict=True), \
    _at_least(0)


def _join_negative_values(argv: list[str]) -> list[str]:  # --pose -0.1,0,.. -> --pose=-0.1,0,.. (not an option)
    out, i = [], 0
    while i < len(argv):
        a, nxt = argv[i], argv[i + 1] if i + 1 < len(argv) else ""
        joined = a.startswith("--") and "=" not in a and len(nxt) > 1 and nxt[0] == "-" and nxt[1] in "0123456789."
        out.append(f"{a}={nxt}" if joined else a)
        i += 2 if joined else 1
    return out


def _arg(*flags: str, **keywords: Any) -> tuple[tuple[str, ...], dict[str, Any]]:  # an option: add_argument's
    return flags, keywords


def _add(parser: Any, options: Sequence[Any]) -> Any:  # options: _arg()s, or functions adding some
    for option in options:
        option(parser) if callable(option) else parser.add_argument(*option[0], **option[1])
    return parser


def _group(title: str, *options: Any) -> Callable[[argparse.ArgumentParser], Any]:
    return lambda p: _add(p.add_argument_group(title), options)


_MODEL = _group("model parameters", _arg("--model-file", metavar="FILE", help="parameter file (TOML, as default.toml)"),
                _arg("--set", metavar="NAME=VALUE", action="append", type=_typed(_setting), default=[],
                     help="a parameter by name, SI / rad, JSON value (e.g. tau_max=5, g=[0,0,-9.81]); repeatable"))
_TRANSCRIPTION = _group("transcription and budget (override the request's 'grid' and 'timeout')",
                        _arg("--intervals", type=_positive_int, metavar="N", help="collocation intervals per phase"),
                        _arg("--method", metavar="NAME", help="hermite-simpson or legendre-gauss-radau"),
                        _arg("--timeout", type=_positive, metavar="S", help="budget of each answer [s] (default: the "
                             f"request's, else {_ST['pool']['default_timeout']:g} s)"))
_REPLY = (_arg("request", nargs="?", metavar="REQUEST.json", help="the request, '-' stdin (default: the embedded one)"),
          _arg("-o", "--output", metavar="FILE", help="write the reply: .json, .npz, or .csv (+ <stem>.meta.json)"),
          _arg("--plot", metavar="FILE.png", help="draw the plan and its limits (.png, .svg, .pdf; dockplan[plot])"),
          _arg("--json", action="store_true", help="print the reply as JSON instead of the summary"), _TRANSCRIPTION)


def _zenoh(title: str = "Zenoh", wait: str = "", serve: bool = False) -> Callable[[argparse.ArgumentParser], Any]:
    """--mode, --connect, --listen (serve), --config, --prefix, --wait (``wait``: of what), onto the Zenoh config."""
    z, cs = _ST["zenoh"], _ST["client"]
    return _group(title, _arg("--mode", choices=("peer", "client", "router")[:3 if serve else 2], help="session "
                              "mode (default " + ("peer, client with only --connect)" if serve else "client)")),
                  _arg("--connect", metavar="ENDPOINT", action="append", default=[], help="endpoint of a planner or "
                       f"router, e.g. tcp/127.0.0.1:7447 (repeatable; default {'none' if serve else cs['connect']})"),
                  *[_arg("--listen", metavar="ENDPOINT", action="append", default=[], help="endpoint to listen on "
                         f"(repeatable; default {z['default_listen']} without --connect)")][:serve],
                  _arg("--config", metavar="FILE", help="Zenoh configuration file (json5); the flags above go on top"),
                  _arg("--prefix", metavar="KEY", help=f"key prefix of the planner (default {z['prefix']})"),
                  *[_arg("--wait", type=_positive, metavar="S", help=f"how long to wait for {wait} [s] (default "
                         f"{cs['timeout']:g} s, service/settings.toml client.timeout)")][:bool(wait)])


_RUNNER = (_arg("--via", choices=("local", "zenoh"), default="local", help="worker processes, or every live service"),
           _arg("--no-progress", action="store_true", help="no progress bar or progress lines on stderr"),
           _group("--via local", _arg("-j", "--jobs", type=_positive_int, metavar="N", help="workers (default: cores)"),
                  _arg("--kill-after", type=_positive, metavar="S", help="hard limit per request [s] from when a "
                       f"worker takes it (default: its budget + {_ST['pool']['kill_grace']:g} s), then a timeout")),
           _TRANSCRIPTION, _MODEL,
           lambda p: _zenoh("--via zenoh", "each reply")(p).add_argument(
               "--per-instance", type=_positive_int, metavar="N", help="requests in flight per instance (its workers)"))


def _out(line: str = "", err: bool = False) -> None:
    print(line, file=sys.stderr if err else sys.stdout, flush=True)


_err = functools.partial(_out, err=True)


def _short(exc: BaseException) -> str:  # one line, without the source location Zenoh appends to its errors
    return f"{type(exc).__name__}: {str(exc).split(' at /', 1)[0].strip()}"


def _call(what: str, fn: Callable[..., Any], *args: Any, code: int = EXIT_INVALID, os_code: int | None = None, **kw):
    """``fn(*args, **kw)``; its ValueError (exit ``code``) or OSError (``os_code``, default ``code``) one line."""
    try:
        return fn(*args, **kw)
    except (OSError, ValueError) as exc:
        field = f"[field {exc.field}] " if getattr(exc, "field", None) else ""  # a refused request names it
        oserror = isinstance(exc, OSError)
        raise CLIError(f"{what}{field}{exc.strerror if oserror and exc.strerror else exc}",
                       os_code if oserror and os_code is not None else code) from None


def _overrides(args) -> dict[str, Any]:  # of --set, --model-file, --timeout, --intervals, --method; args.params too
    args.model_file = getattr(args, "model_file", None) or args.g_model_file
    grid = {k: getattr(args, k) for k in ("intervals", "method") if getattr(args, k, None)}
    args.params, overrides = _call("", cases.load_overrides, args.model_file, dict(args.g_set + getattr(
        args, "set", [])), timeout=getattr(args, "timeout", None), grid=grid)
    return overrides


def _check_outputs(args, reply_formats: bool = False, plot_file: str | None = None) -> None:  # before any work
    plot_file = plot_file or getattr(args, "plot", None)
    for flag, path, formats in (("-o", args.output if reply_formats else None, replyfiles.REPLY_FORMATS),
                                ("--save-request", getattr(args, "save_request", None), (".json",)),
                                ("--plot", plot_file, plot.PLOT_FORMATS)):
        if path:
            _call(f"{flag} {str(path)!r}: ", replyfiles.check_output_path, path, formats)
    if plot_file and (why := plot.plotting_missing()):
        raise CLIError(f"--plot needs matplotlib: {why}")


def _draw(name: str, data: Any, path: str) -> None:  # planner.reports.plot.<name>; a failure is exit 4
    _call(f"--plot {path!r}: ", getattr(plot, name), data, path, code=EXIT_ERROR)
    _err(f"plot written to {path}")


def _report_reply(reply: Mapping[str, Any], args) -> int:  # print, save and draw a reply; the exit code of its status.
    _out(json.dumps(reply, separators=(",", ":")) if args.json else "\n".join(summary.summarize_reply(reply)))
    if args.output:
        p = _call(f"-o {args.output!r}: ", replyfiles.write_reply, reply, args.output)
        _err(f"reply written to {p}" + (f" and {replyfiles.csv_meta_path(p)}" if p.suffix.lower() == ".csv" else ""))
    if args.plot and isinstance(reply.get("t"), list) and len(reply["t"]) >= 2:
        _draw("plot_reply", reply, args.plot)
    elif args.plot:
        _err(f"no plot: the reply (status {reply.get('status')}) has no trajectory to draw")
    return exit_code(reply)


def _check_via(args) -> None:  # the runners' rule: the local flags need --via local, the Zenoh flags --via zenoh.
    if wrong := [n for n in _VIA_ONLY[args.via] if getattr(args, n, None) not in (None, [])]:
        verb = "needs" if len(wrong) == 1 else "need"
        raise CLIError(f"{', '.join('--' + n.replace('_', '-') for n in wrong)} {verb} --via "
                       + ("local (with --via zenoh: --per-instance N for the requests in flight per service, --wait S "
                          "for the wait of each reply)" if args.via == "zenoh" else "zenoh"))


def _runner(args) -> contextlib.AbstractContextManager[runner.PlanMany]:  # of --via; no session: RunnerFailed
    from service.batch import open_runner
    return open_runner(args.via, jobs=args.jobs, kill_after=args.kill_after, wait=args.wait, prefix=args.prefix,
                       per_instance=args.per_instance, connect=args.connect, mode=args.mode, config=args.config)


def _ended(command: str, result: runner.BatchResult, head: str, noun: str, failed: str) -> int:  # and its exit code
    _out(f"{head}  {result.tally}")
    if result.interrupted or result.failure:
        _err(f"{command}: interrupted; {len(result.missing)} {noun} not done; rerun the same command to resume"
             if result.interrupted else f"dockplan {command}: error: {failed} ({result.failure}); "
             f"{len(result.missing)} {noun} not done; rerun to resume")
    return run_exit_code(result.interrupted, result.failure)


_COMMANDS: dict[str, tuple[str, str, tuple, Callable[[Any], int] | None]] = {}


def _command(name: str, help: str, *options: Any, description: str = "") -> Callable:
    """Register a handler as command ``name`` (``"model ik"``: of ``model``) with its parser's ``options``."""
    def register(handler: Callable[[Any], int] | None) -> Callable[[Any], int] | None:
        _COMMANDS[name] = (help, description or (help[0].upper() + help[1:] + ".").replace("%%", "%"), options, handler)
        return handler
    return register


@_command("plan", "plan one request; print its summary (horizon [s], peaks [N m], loads [N, N m] against limits)",
          *_REPLY, _arg("--save-request", metavar="FILE.json", help="also write the request as planned"),
          _arg("--request-only", action="store_true", help="print the request as planned (JSON) and stop"), _MODEL)
@_command("query", "send one request to a running planner service (service.client.plan) and print the reply",
          *_REPLY, _zenoh(wait="the reply (the solve's budget is --timeout)"), _MODEL)
def cmd_plan(args) -> int:
    request = cases.merge_overrides(_call("", cases.read_request, args.request), **_overrides(args))
    if getattr(args, "request_only", False):
        _out(text.pretty_json(request))
        return EXIT_OK
    _check_outputs(args, reply_formats=True)
    if getattr(args, "save_request", None):
        _call(f"--save-request {args.save_request!r}: ", Path(args.save_request).write_text,
              text.pretty_json(request) + "\n")
        _err(f"request written to {args.save_request}")
    if args.command == "plan":
        from planner.api import plan_in_process
        with text.native_stdout_to_stderr():
            reply = plan_in_process(request, default_budget=_ST["pool"]["default_timeout"],
                                    grace=_ST["pool"]["kill_grace"], report=lambda r: _report_reply(r, args))
        return _report_reply(reply, args)
    from service import client
    try:
        reply = client.plan(request, timeout=args.wait, prefix=args.prefix, connect=args.connect, mode=args.mode,
                            config=args.config)
    except client.ServiceError as exc:  # an error reply, or nobody answered: reported as a reply
        reply = exc.to_dict()
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types (no route, bad endpoint)
        raise CLIError(f"query failed: {_short(exc)}", EXIT_ERROR) from None
    if isinstance(request.get("id"), str) and reply.get("id") is None:
        reply = {**reply, "id": request["id"]}  # refused before its id was read: the request's own id
    return _report_reply(reply, args)


@_command("fly", "fly a capture plan in closed loop on a simulated, mismatched vehicle",
          _arg("request", nargs="?", metavar="REQUEST.json", help="a capture, '-' stdin (default: the default's)"),
          _arg("--mismatch", type=_typed(plant.parse_mismatch), metavar="NAME=X,...", help="true vehicle: mass=F,"
               "inertia=F,com=D [m]; a floating base's too: base_mass=F,base_inertia=F"),
          _arg("--noise", type=_typed(mockup.parse_noise), metavar="P,A,V,W", default=mockup.Noise(),
               help="sensor noise: position [m], angle [deg], speed [m/s], rate [deg/s]"),
          _arg("--seed", type=_count, default=0, metavar="N", help="seed of the sensor noise (default 0)"),
          _arg("--rate", type=_positive, metavar="HZ", help=f"replans per s (default {_FLIGHT.replan_rate:g})"),
          _arg("--hold", type=_nonnegative, metavar="S", help=f"start.hold [s] (default {_FLIGHT.hold:g})"),
          _arg("--fault", type=_typed(events.parse_fault_event), action="append", default=[], metavar="LEG:MODE@T",
               help="a drive fails at T [s]: weak[:SCALE], free, shorted, locked (e.g. 3:free@1.2); repeatable"),
          _arg("--dropout", type=_typed(events.parse_dropout), action="append", default=[], metavar="T:D",
               help="every drive gives zero from T [s] for D [s] (e.g. 1.0:0.15); repeatable"),
          _arg("--open-loop", action="store_true", help="fly the first plan's torques alone, to compare"),
          _arg("--via", choices=("local", "zenoh"), default="local", help="plans from this process or over Zenoh"),
          _arg("--plot", metavar="FILE.png", help="draw planned against flown (needs dockplan[plot])"),
          _TRANSCRIPTION, _zenoh("--via zenoh", "each reply"), _MODEL,
          description=f"Fly a capture on the true vehicle; exit 0 within the targets (< {_FLIGHT.speed * 1e3:g} mm/s, "
          f"< {math.degrees(_FLIGHT.rate):g} deg/s, planner/flight/flight.toml), 3 naming the misses.")
def cmd_fly(args) -> int:
    _check_via(args)
    request = mockup.flight_request(_call("", cases.read_request, args.request), args.request is None, _overrides(args))
    _check_outputs(args)
    settings = _call("--rate/--hold: ", _FLIGHT.replace, replan_rate=args.rate, hold=args.hold)
    truth = _call("the request is refused: ", plant.mismatched_plant, request, args.mismatch)
    from service.batch import open_plan_function
    try:  # over Zenoh: one session for the whole flight
        f = mockup.fly_through(functools.partial(open_plan_function, args.via, prefix=args.prefix, wait=args.wait,
                               connect=args.connect, mode=args.mode, config=args.config), request, truth,
                               mockup.Sensor(args.noise, seed=args.seed), settings=settings, closed_loop=not
                               args.open_loop, events=_call("", events.InFlight, args.fault, args.dropout))
    except mockup.FlightError as exc:
        raise CLIError(str(exc), exc.code) from None
    _out(mockup.format_flight(f, settings, plant.mismatch_text(args.mismatch)))
    if args.plot:
        _draw("plot_flight", f, args.plot)
    return EXIT_OK if f.margins.met else EXIT_INFEASIBLE


_CASES = _arg("cases", metavar="CASES", help="a JSON-lines file (a request per line) or a folder of *.json")
_FAULTS = _arg("--faults", type=_typed(functools.partial(faults.parse_faults, option="")), metavar="single|LEG:MODE,..",
               help="failed drives: 'single' every single fault in turn, or a list (e.g. 2:free,5:weak:0.5) at once")


@_command("batch", "plan every case into DIR/<case>.json, DIR/requests/, DIR/summary.csv; a rerun resumes", _CASES,
          _arg("-o", "--output", metavar="DIR", required=True, help="folder for the results (created)"),
          _arg("--retry-errors", action="store_true", help="plan again the cases answered with an error"),
          _arg("--no-table", action="store_true", help="do not print the per-case table (counts only)"), *_RUNNER)
def cmd_batch(args) -> int:
    _check_via(args)
    overrides, todo = _overrides(args), _call("", cases.load_cases, args.cases)
    _call(f"-o {args.output!r}: ", replyfiles.make_output_folder, args.output)
    _err(f"batch: {text.plural(len(todo), 'case')} from {args.cases} -> {args.output}"
         + " via zenoh" * (args.via == "zenoh"))
    with _runner(args) as plan_many:
        result = _call(f"-o {args.output!r}: ", runner.run_batch, todo, args.output, plan_many, **overrides,
                       retry_errors=args.retry_errors, progress=False if args.no_progress else None, code=EXIT_ERROR)
    _out(summary.format_counts(result.rows) if args.no_table else summary.format_table(result.rows))
    return _ended("batch", result, f"summary: {result.summary}", "cases",
                  "the service did not take the batch" if args.via == "zenoh" else "the batch stopped")


def _sweep_arg(flag: str) -> tuple:  # a swept condition's option (planner.analyses.envelope.CONDITIONS)
    (unit, magnitude, what), default = envelope.CONDITIONS[n := _SWEEP[flag]], getattr(envelope.EnvelopeSweep(), n)
    return _arg(flag, metavar="LIST", default=default, help=f"{what} [{unit}] (default {envelope.default_text(n)})",
                type=_typed(lambda t: tuple(_numbers(t, f"numbers [{unit}]", low=0.0 if magnitude else -math.inf))))


@_command("envelope", "build the contact-envelope sweep (default: the IDSS envelope) as CASES, or plot its results",
          _arg("-o", "--output", metavar="CASES.jsonl", help="write the cases here"),
          _arg("--plot", nargs=2, metavar=("SUMMARY.csv", "FILE.png"), help="plot a batch summary instead"),
          _group("sweep (comma-separated values; the sweep is every combination)", *map(_sweep_arg, _SWEEP),
                 _arg("--kind", choices=("capture", "sequence"), default="capture", help="capture, or the sequence")),
          _FAULTS, _TRANSCRIPTION, _MODEL)
def cmd_envelope(args) -> int:
    if bool(args.plot) == bool(args.output):
        raise CLIError("give either -o CASES.jsonl (build the sweep) or --plot SUMMARY.csv FILE.png" if args.plot
                       else "-o CASES.jsonl is required (or --plot SUMMARY.csv FILE.png)")
    if args.plot:
        _check_outputs(args, plot_file=args.plot[1])
        counts = _call("", plot.envelope_figure, *args.plot)
        _err(f"plot written to {args.plot[1]}")
        _out(counts)
        return EXIT_OK
    from planner.contact import contact_request
    o = _overrides(args)  # the start pose: at the home extension of the parameters in use
    sweep = _call("", envelope.EnvelopeSweep, kind=args.kind, **{name: getattr(args, name) for name in _SWEEP.values()})
    reqs = _call("the sweep gives an invalid request: ", envelope.envelope_cases, sweep,
                 functools.partial(contact_request, params=args.params), model={**o["model_base"], **o["model"]},
                 request_grid=o["grid"], timeout=args.timeout, faults=args.faults)
    written = _call(f"-o {args.output!r}: ", cases.write_cases, reqs, args.output)
    _out(f"{text.plural(len(reqs), 'case')} written to {written}")
    return EXIT_OK


@_command("boundary", "the largest closing speed (lateral speed, rate) captured, per case, and what binds", _CASES,
          _arg("-o", "--output", metavar="OUT.json", required=True, help="the file (replies in OUT.replies/)"),
          _arg("--axis", choices=tuple(studies.AXES), default="closing_speed", help="the scalar searched: a speed "
               "[m/s], or the rate |omega| [rad/s]"),
          *(_arg(f"--{key}", type=_positive, metavar="X", help=f"{what} (default: " + ", ".join(
              f"{a} {getattr(_AXES[a], key):g} {u}" for a, u in studies.AXES.items()) + ")")
            for key, what in (("tol", "bracket width to reach"), ("max", "largest value probed"))),
          _arg("--min", type=float, metavar="X", help="smallest value probed (default 0)"), _FAULTS,
          _arg("--plot", metavar="FILE.png", help="draw the boundary against vehicle mass, by binding limit"), *_RUNNER)
def cmd_boundary(args) -> int:
    from planner.analyses import boundary
    _check_via(args)
    _call(f"-o {args.output!r}: ", replyfiles.check_output_path, args.output, (".json",))
    _check_outputs(args)
    rng = _call("--min/--max/--tol: ", boundary.axis_range, args.axis, args.min, args.max, args.tol)
    overrides, todo = _overrides(args), _call("", cases.load_cases, args.cases)
    probes = _call(f"-o {args.output!r}: ", boundary.probes_folder, args.output)
    with _runner(args) as plan_many:  # Ctrl-C or a runner that fails: the probes done are kept for a rerun
        study = boundary.run_boundaries(todo, plan_many, args.output, rng, axis=args.axis, faults=args.faults,
                                        overrides=overrides, cache=probes, progress=not args.no_progress,
                                        via=args.via, source=args.cases)
    _out(_call(f"-o {args.output!r}: ", study.write))
    if args.plot:
        _draw("plot_boundary", [r.to_dict() for r in study.rows], args.plot)
    return EXIT_OK


@_command("montecarlo", "capture probability (95 %% intervals), margins and worst samples under dispersions",
          _arg("dispersions", metavar="DISPERSIONS", help="the study (.toml or JSON; planner/examples/)"),
          _arg("-n", "--samples", type=_positive_int, required=True, metavar="N", help="number of samples"),
          _arg("-o", "--output", metavar="DIR", required=True, help="folder for the results (created)"),
          _arg("--seed", type=_count, default=0, metavar="S", help="seed of the design (default 0)"),
          _arg("--sampler", choices=studies.SAMPLERS, default="sobol", help="the design (default sobol)"),
          _arg("--plot", metavar="FILE.png", help="draw the margins and the samples (needs dockplan[plot])"),
          _arg("--retry-errors", action="store_true", help="plan again the samples answered with an error"), *_RUNNER)
def cmd_montecarlo(args) -> int:
    from planner.analyses.montecarlo import format_report, load_study, run_study, sample_count
    _check_via(args)
    _call("-n: ", sample_count, args.samples)
    _check_outputs(args)
    study = _call(f"cannot read {args.dispersions!r}: ", load_study, args.dispersions)
    overrides, out = _overrides(args), _call(f"-o {args.output!r}: ", replyfiles.make_output_folder, args.output)
    _err(f"montecarlo: {text.plural(args.samples, 'sample')} of {study.source} -> {out}"
         + " via zenoh" * (args.via == "zenoh"))
    with _runner(args) as plan_many:  # a folder of another study: exit 2; a result not written: exit 4
        done = _call(f"-o {args.output!r}: ", run_study, study, args.samples, out, plan_many, seed=args.seed,
                     sampler=args.sampler, overrides=overrides, retry_errors=args.retry_errors,
                     progress=False if args.no_progress else None, os_code=EXIT_ERROR)
    _out(format_report(done.report))
    if args.plot:
        _draw("plot_dispersion", done.report, args.plot)
    return _ended("montecarlo", done.result, f"report: {done.report_path}", "samples", "the run stopped")


@_command("check", "re-verify a saved plan: errors (alpha [rad], alpha_dot [rad/s], pose [m, rad]), every limit",
          _arg("reply", metavar="REPLY", help="a reply as plan -o writes it: .json, .npz, or .csv and .meta.json"),
          _arg("--request", metavar="REQUEST.json", help="the request it answers, when the reply does not say"),
          _arg("--json", action="store_true", help="print the verification as JSON"), _MODEL)
def cmd_check(args) -> int:
    reply = _call(f"cannot read {args.reply!r}: ", replyfiles.read_reply, args.reply)
    request, o = _call("", cases.read_request, args.request) if args.request else None, _overrides(args)
    model = {**(o["model_base"] or {}), **(o["model"] or {})}  # --model-file, then --set, over the reply's own
    ver = _call("", summary.check_saved, reply, request, model, reply_file=args.reply, request_file=args.request,
                note=_err)
    _out(json.dumps(ver, separators=(",", ":"), default=text.jsonable) if args.json else
         summary.format_check(ver, reply))
    return EXIT_OK if ver.get("passed") else EXIT_INFEASIBLE


def _state(flag: str, metavar: str, units: str, what: str = "", required: bool = False) -> tuple:  # 6 numbers
    return _arg(flag, type=_typed(lambda t: _numbers(t, f"6 comma-separated numbers: {units}", 6)), required=required,
                metavar=metavar, help=what + units, default=None if required or flag == "--guess" else [0.0] * 6)


_POSE_ARG = _state("--pose", "x,y,z,psi,theta,phi", _POSE, "ring pose: ", True)
_command("model", "the model as JSON; ik, fk, dynamics flag each limit in 'within_limits', violations on stderr")(None)


@_command("model info", "the parameters with units [SI, rad], descriptions, digest and derived values", _MODEL)
@_command("model ik", "inverse kinematics: alpha [rad], leg lengths [m], joint angles [rad], limits, conditioning",
          _POSE_ARG, _MODEL)
@_command("model fk", "forward kinematics by Newton: the pose of alpha [rad] (exit 2 out of reach)",
          _state("--alpha", "a1,...,a6", "alpha_1..alpha_6 [rad] (0 at home)", "input-link angles: ", True),
          _state("--guess", "x,y,z,psi,theta,phi", _POSE, "starting pose for Newton (default home): "), _MODEL)
@_command("model dynamics", "inverse dynamics: tau [N m], M [kg m^2], rates [rad/s, rad/s^2], interface load [N, N m]",
          _POSE_ARG, _state("--velocity", "v,omega", "v_x, v_y, v_z [m/s], omega_x, omega_y, omega_z [rad/s], in B"),
          _state("--acceleration", "dv,domega", "dv/dt [m/s^2], domega/dt [rad/s^2], in B"),
          _state("--wrench", "F,M", "F [N], M [N m] about the ring centre, in B, applied by the target"),
          _arg("--payload", type=_typed(functools.partial(_json, from_file=True)), metavar="JSON|FILE", help="the "
               'captured body, a request\'s payload {"mass" [kg], "inertia" [kg m^2], "com" [m]}: JSON or a file'),
          _MODEL)
def cmd_model_report(args) -> int:
    from planner.reports import mechanism
    sets, p, name = _overrides(args)["model"], args.params, args.model_command
    report = {"info": lambda: (mechanism.info_report(p, model_file=args.model_file, overrides=sets), []),
              "ik": lambda: mechanism.ik_report(p, args.pose),
              "fk": lambda: mechanism.fk_report(p, args.alpha, args.guess),
              "dynamics": lambda: mechanism.dynamics_report(p, args.pose, args.velocity, args.acceleration, args.wrench,
                                                            args.payload, payload_field="--payload")}[name]
    doc, bad = _call("--alpha: " if name == "fk" else "", report)  # out of reach, a bad payload: exit 2
    _out(text.pretty_json(doc))
    for line in bad:
        _err(f"model {name}: outside the limits: {line}")
    return EXIT_OK


@_command("serve", "run a planner service on Zenoh (GET <prefix>/plan, <prefix>/info)", _zenoh(serve=True),
          _arg("--workers", type=_positive_int, metavar="N", help=f"worker processes (default: {os.cpu_count()})"),
          _arg("--queue", type=_count, metavar="N", help="requests that may wait for a worker, one more is answered "
               f"busy (default {_ST['pool']['queue']}, service/settings.toml pool.queue)"),
          description=f"Serve plans (the default: a peer on {_ST['zenoh']['default_listen']}, prefix "
          f"{_ST['zenoh']['prefix']}, a worker per core, a queue of {_ST['pool']['queue']}); address in use: exit 2.")
def cmd_serve(args) -> int:
    import zenoh
    from service import serve
    session = dict(mode=args.mode, listen=args.listen or None, connect=args.connect or None, config=args.config)
    try:
        serve.check_listen(**session)
        return int(serve.main(**session, prefix=args.prefix, workers=args.workers, queue=args.queue) or 0)
    except zenoh.ZError as exc:  # Zenoh refused the configuration or could not open
        raise CLIError(f"cannot start the service: {_short(exc)} (check --listen, --connect, --mode, --config)") \
            from None
    except serve.ServeError as exc:  # the address is taken, or Zenoh could not open: the message names it
        raise CLIError(f"{exc} (change the address with --listen, the peers with --connect)") from None
    except ValueError as exc:  # flags that make no session (a client that listens), a malformed endpoint
        raise CLIError(str(exc)) from None


@_command("warm", "compile the planner's code into the cache (~/.cache/dockplan, a minute or two of gcc once): from "
          "then on every plan of the default shapes, from Python, the command line or a service, runs compiled")
def cmd_warm(args) -> int:
    from planner.api import warm
    with text.native_stdout_to_stderr():
        _out(text.pretty_json(warm()))
    return EXIT_OK


@_command("library", "build a plan library: plans over the envelope whose nearest starts a first plan of its kind "
          "(service/settings.toml pool.library)", _arg("-o", "--output", metavar="FILE.npz", required=True),
          _arg("--per-axis", type=_positive_int, default=3, metavar="N", help="plans per axis of closing speed, "
               "lateral offset and mass: N^3 plans (default 3)"),
          _arg("--intervals", type=_positive_int, metavar="N", help="collocation intervals (default the settings')"),
          _arg("--kind", choices=("capture", "sequence"), default="capture", help="the plans' kind (default capture)"))
def cmd_library(args) -> int:
    from planner import library
    from planner.api import shared_planner
    _call(f"-o {args.output!r}: ", replyfiles.check_output_path, args.output, (".npz",))
    with text.native_stdout_to_stderr():
        done = _call(f"-o {args.output!r}: ", library.build_file, args.output, args.per_axis, args.intervals,
                     planner=shared_planner(), kind=args.kind, progress=lambda i, n: _err(f"library: {i}/{n} planned"))
    _out(text.pretty_json(done))
    return EXIT_OK


@_command("bench", "benchmarks of the model, the planner and the service (a section not available: exit 4)",
          _arg("--quick", action="store_true", help="fewer repetitions and sizes (a smoke run)"),
          _arg("--only", choices=tuple(_BENCH), action="append", help="run only this section (repeatable)"),
          _arg("--json", metavar="FILE", dest="json_file", help="also save the tables as JSON"))
def cmd_bench(args) -> int:
    from planner.reports.bench import report_sections
    if args.json_file:  # before any work, as every output path
        _call(f"--json {args.json_file!r}: ", replyfiles.check_output_path, args.json_file, (".json",))
    done = _call(f"--json {args.json_file!r}: ", report_sections, _BENCH, args.only, quick=args.quick,
                 json_file=args.json_file, say=_err, show=_out)
    return EXIT_ERROR if done.unavailable else EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command."""
    top = argparse.ArgumentParser(prog="dockplan", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG,
                                  description="Minimum-torque plans for the 6-RUPU docking manipulator, or a service.")
    _add(top, (_arg("-v", "--verbose", action="count", default=0, help="more log output on stderr (-vv: debug)"),
               _arg("--model-file", metavar="FILE", dest="g_model_file", help="parameter file of every command that "
                    "uses the model (also after the command)"),
               _arg("--set", metavar="NAME=VALUE", dest="g_set", action="append", type=_typed(_setting), default=[],
                    help="parameter override, SI / rad, JSON value (also after the command, where it wins)")))
    subs = {"": top.add_subparsers(dest="command", metavar="COMMAND")}
    for name, (help, description, options, handler) in _COMMANDS.items():
        parent, _, leaf = name.rpartition(" ")
        p = subs[parent].add_parser(leaf, help=help, description=description, epilog=EPILOG, formatter_class=lambda
                                    prog: argparse.RawDescriptionHelpFormatter(prog, max_help_position=34))
        p.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS, dest=_VERBOSE[1 + bool(parent)],
                       help="more log output on stderr (-vv: debug), anywhere on the line")
        p.set_defaults(func=handler, command_parser=p)
        _add(p, options)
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
    logging.basicConfig(level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(2, sum(
        getattr(args, d, 0) for d in _VERBOSE))], format="%(levelname)s %(name)s: %(message)s")
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_INVALID
    name = args.command + (f" {args.model_command}" if getattr(args, "model_command", None) else "")
    resume = _RESUME * (args.command in _RESUMABLE)
    try:
        if args.command in ("serve", "bench") and (args.g_set or args.g_model_file):
            raise CLIError(f"--set and --model-file do not apply to {args.command} (a request's 'model' field sets "
                           "the parameters of its plan)")
        if args.func is None:
            raise CLIError("model: give a subcommand: info, ik, fk or dynamics (see dockplan model --help)")
        return args.func(args)
    except (CLIError, runner.RunnerFailed) as exc:  # a refusal; no worker starts or no service answers: exit 4
        _err(f"dockplan {name}: error: {exc}" + ("" if isinstance(exc, CLIError) else resume))
        return exc.code if isinstance(exc, CLIError) else EXIT_ERROR
    except KeyboardInterrupt:
        _err(f"dockplan {name}: interrupted{resume}")
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # e.g. piped into head
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
