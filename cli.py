#!/usr/bin/env python3
"""dockplan command line: plan, batch, envelope, boundary, montecarlo, check, model, serve, query, fly, bench.

Run ``python cli.py --help`` (or ``dockplan --help`` once installed) and ``... COMMAND --help``.
Each command is a pair here: ``add_<command>(sub)``, its parser, right above
``cmd_<command>(args)``, its handler, a thin layer over a library function (planner.api,
planner.analyses.cases / replyfiles / summary / envelope / boundary / montecarlo, planner.verify, models, service.batch,
service.serve, service.client), imported only when the command runs, so ``--help`` and the
``model`` commands never build a solver.

Exit codes (what scripts can rely on):

===  ========================================================================================
0    solved (plan, query); done (batch, envelope, boundary, montecarlo, model, bench); the
     plan passed (check); the flight ended within its targets (fly)
2    invalid input: bad options or vectors, an unreadable file, an output that cannot be
     written, a request refused as ``invalid_request``, a parameter override refused, an
     address already in use (serve), an optional part not installed (``dockplan[plot]``)
3    infeasible (plan, query: no plan within the limits); check: the plan did not pass;
     fly: the flight missed a target
4    error: ``solver_failed``, ``timeout``, ``busy``, ``internal``, or no service answered
130  interrupted (Ctrl-C); a batch keeps every result finished before
===  ========================================================================================
"""
from __future__ import annotations

import argparse
import ast
import contextlib
import errno
import functools
import inspect
import json
import logging
import math
import os
import socket
import sys
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_INVALID", "EXIT_INFEASIBLE", "EXIT_ERROR",
           "EXIT_INTERRUPTED", "exit_code", "CLIError", "format_bench_table"]

log = logging.getLogger("dockplan.cli")

EXIT_OK = 0
EXIT_INVALID = 2
EXIT_INFEASIBLE = 3
EXIT_ERROR = 4
EXIT_INTERRUPTED = 130

EXIT_CODES_HELP = """exit codes:
  0    solved (plan, query); done (batch, envelope, boundary, montecarlo, model, bench);
       passed (check); within its targets (fly)
  2    invalid input: bad options or vectors, unreadable file, output not writable, request
       refused as invalid_request, parameter override refused, address in use (serve),
       optional part not installed (dockplan[plot])
  3    infeasible: no plan within the limits (plan, query); check: the plan did not pass;
       fly: the flight missed a target
  4    error: solver_failed, timeout, busy, internal, or no service answered
  130  interrupted (Ctrl-C); a batch keeps what is done and resumes on rerun
units: SI (m, s, kg, N, N m), angles in radians unless an option says deg; vectors in the
base frame B (x the docking axis towards the target); velocity is (v, omega), acceleration
(dv/dt, domega/dt)."""

# Vector options: name -> (count, units shown in help and errors).
_POSE_UNITS = "x_c, y_c, z_c [m], psi, theta, phi [rad]"
_VECTORS = {
    "--pose": (6, _POSE_UNITS),
    "--guess": (6, _POSE_UNITS),
    "--velocity": (6, "v_x, v_y, v_z [m/s], omega_x, omega_y, omega_z [rad/s], in B"),
    "--acceleration": (6, "dv/dt [m/s^2], domega/dt [rad/s^2], in B"),
    "--alpha": (6, "alpha_1..alpha_6 [rad]"),
    "--wrench": (6, "F_x, F_y, F_z [N], M_x, M_y, M_z [N m] about the ring centre, in B, applied by the target to the ring"),
}
# List options of the envelope sweep (any count >= 1).
_LISTS = ("--closing-speed", "--lateral-offset", "--lateral-speed", "--azimuth", "--tilt",
          "--tilt-azimuth", "--roll", "--rate", "--payload-mass")
# Formats of a plot (matplotlib's savefig by suffix).
_PLOT_FORMATS = (".png", ".svg", ".pdf")
_PLOT_EXTRA = "install dockplan[plot] (pip install 'dockplan[plot]') for plots"


class CLIError(Exception):
    """A refusal to print as ``dockplan CMD: error: MESSAGE`` with an exit code."""

    def __init__(self, message: str, code: int = EXIT_INVALID):
        super().__init__(message)
        self.code = code


def exit_code(reply: Mapping[str, Any]) -> int:
    """The exit code for a plan reply: 0 solved, 3 infeasible, 2 invalid_request, 4 other errors."""
    status = reply.get("status")
    if status == "solved":
        return EXIT_OK
    if status == "infeasible":
        return EXIT_INFEASIBLE
    err = reply.get("error") if isinstance(reply.get("error"), Mapping) else {}
    return EXIT_INVALID if err.get("code") == "invalid_request" else EXIT_ERROR


# --------------------------------------------------------------------------------------------
# Option types
# --------------------------------------------------------------------------------------------
def _numbers(text: str, what: str) -> list[float]:
    out = []
    for s in (s.strip() for s in text.split(",")):
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{s!r} is not a number (expected {what})") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{s!r} is not a finite number (expected {what})")
        out.append(v)
    return out


def _vector_type(option: str) -> Callable[[str], list[float]]:
    n, units = _VECTORS[option]

    def parse(text: str) -> list[float]:
        what = f"{n} comma-separated numbers: {units}"
        v = _numbers(text, what)
        if len(v) != n:
            raise argparse.ArgumentTypeError(f"expected {what}; got {len(v)} in {text!r}")
        return v

    parse.__name__ = option.lstrip("-")
    return parse


def _list_type(unit: str) -> Callable[[str], tuple[float, ...]]:
    def parse(text: str) -> tuple[float, ...]:
        return tuple(_numbers(text, f"comma-separated numbers [{unit}]"))

    parse.__name__ = "list"
    return parse


def _int_at_least(low: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {v}")
        return v

    parse.__name__ = "integer"
    return parse


_positive_int = _int_at_least(1)


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text!r}")
    return v


def _setting(text: str) -> tuple[str, Any]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected name=value (e.g. tau_max=5 or g=[0,0,-9.81]), got {text!r}")
    try:
        v = json.loads(value, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    except (ValueError, RecursionError):
        raise argparse.ArgumentTypeError(f"the value of {name.strip()!r} must be a JSON number or list, "
                                         f"got {value!r}") from None
    return name.strip(), v


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--pose -0.1,0,...`` -> ``--pose=-0.1,0,...`` (argparse takes a leading '-' for an option)."""
    out: list[str] = []
    i = 0
    names = set(_VECTORS) | set(_LISTS)
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if a in names and nxt is not None and len(nxt) > 1 and nxt[0] == "-" and (nxt[1].isdigit() or nxt[1] == "."):
            out.append(f"{a}={nxt}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


# --------------------------------------------------------------------------------------------
# Option groups shared by commands
# --------------------------------------------------------------------------------------------
class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog):
        super().__init__(prog, max_help_position=34)


@functools.cache
def _service_settings() -> dict[str, Any]:
    """service/settings.toml (the defaults the help texts state)."""
    from service.settings import settings
    return settings()


def _model_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model parameters")
    g.add_argument("--model-file", metavar="FILE", dest="model_file",
                   help="parameter file (TOML, the format of models/default.toml) instead of the default")
    g.add_argument("--set", metavar="NAME=VALUE", dest="set", action="append", type=_setting, default=[],
                   help="override one parameter by its name (models/MODEL.md, 'model info'), SI units / "
                        "rad, value as JSON (e.g. --set tau_max=5 --set g=[0,0,-9.81]); repeatable; wins "
                        "over the file and over a request's own 'model'")


def _transcription_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("transcription and budget (override the request's 'grid' and 'timeout')")
    g.add_argument("--intervals", type=_positive_int, metavar="N",
                   help="collocation intervals per phase")
    g.add_argument("--method", metavar="NAME",
                   help="transcription: hermite-simpson or legendre-gauss-radau (see the request schema)")
    g.add_argument("--timeout", type=_positive_float, metavar="S",
                   help="wall-clock budget of each solve [s] (replaces the request's 'timeout'; "
                        f"without either: {_service_settings()['pool']['default_timeout']:g} s on a service "
                        "and in a batch)")


def _zenoh_options(p: argparse.ArgumentParser, *, listen: bool, title: str = "Zenoh") -> argparse._ArgumentGroup:
    """--mode, --connect, --listen (where a session listens), --config, --prefix: the Zenoh
    session flags of every command that opens one, mapped onto the Zenoh config."""
    z = _service_settings()["zenoh"]
    g = p.add_argument_group(title)
    modes = ("peer", "client", "router") if listen else ("peer", "client")
    g.add_argument("--mode", choices=modes, default=None,
                   help="Zenoh session mode (default: " + (
                       "peer, or client when only --connect is given)" if listen else "client)"))
    g.add_argument("--connect", metavar="ENDPOINT", action="append", default=[],
                   help="endpoint of a planner or router to connect to, e.g. tcp/127.0.0.1:7447 "
                        "(repeatable; default " + (
                            "none)" if listen else f"{_service_settings()['client']['connect']}, the embedded service)"))
    if listen:
        g.add_argument("--listen", metavar="ENDPOINT", action="append", default=[],
                       help=f"endpoint to listen on (repeatable; default {z['default_listen']} when "
                            "neither --listen nor --connect is given)")
    g.add_argument("--config", metavar="FILE",
                   help="Zenoh configuration file (json5), passed through; the flags above go on top")
    g.add_argument("--prefix", metavar="KEY", default=None,
                   help=f"key prefix of the planner, e.g. dockplan/port1 (default {z['prefix']})")
    return g


def _zenoh_session_kwargs(args) -> dict[str, Any]:
    """The service.client session options given on the command line."""
    return {k: v for k, v in (("connect", args.connect), ("mode", args.mode), ("config", args.config)) if v}


# --------------------------------------------------------------------------------------------
# Helpers shared by commands
# --------------------------------------------------------------------------------------------
def _out(text: str = "") -> None:
    print(text, flush=True)


def _err(text: str) -> None:
    print(text, file=sys.stderr, flush=True)



def _draw(name: str, data: Any, path: str) -> None:
    """Draw ``data`` with ``planner.reports.plot.<name>`` into ``path`` (--plot); a figure that cannot be
    drawn or written is an error naming the file (exit 4)."""
    import planner.reports.plot

    try:
        out = getattr(planner.reports.plot, name)(data, path)
    except (OSError, ValueError) as exc:
        raise CLIError(f"--plot {path!r}: {exc}", EXIT_ERROR) from None
    _err(f"plot written to {out}")

def _params_and_overrides(args) -> tuple[Any, dict, dict]:
    """(Params, model_base, sets): the effective parameters, the model file's differences from
    the default (under a request's own overrides) and the --set values (over them)."""
    import models

    sets = dict(list(args.g_set) + list(getattr(args, "set", [])))
    model_file = getattr(args, "model_file", None) or args.g_model_file
    args.model_file = model_file
    try:
        base = models.load(model_file) if model_file else models.default()
    except FileNotFoundError:
        raise CLIError(f"--model-file {model_file!r}: no such file") from None
    except models.ParameterError as exc:
        raise CLIError(f"--model-file {model_file!r}: {exc}") from None
    try:
        params = base.replace(sets)
    except models.ParameterError as exc:
        raise CLIError(f"--set {exc}") from None
    default = models.default().to_dict()
    model_base = {k: v for k, v in base.to_dict().items() if default.get(k) != v}
    return params, model_base, sets


def _grid_overrides(args) -> dict:
    g = {}
    if args.intervals:
        g["intervals"] = args.intervals
    if args.method:
        g["method"] = args.method
    return g


def _read_request(arg: str | None) -> dict:
    """The request object from a file, stdin ('-') or the embedded default; any problem with
    the input is one line naming it (exit 2), never a traceback."""
    from planner import default_request
    from planner.errors import InvalidRequest
    from planner.request import loads

    if arg is None:
        return default_request()
    where = "(stdin)" if arg == "-" else repr(arg)
    try:
        data = sys.stdin.buffer.read() if arg == "-" else Path(arg).read_bytes()
    except OSError as exc:
        raise CLIError(f"cannot read the request {where}: {exc.strerror or exc}") from None
    try:
        return loads(data)
    except InvalidRequest as exc:
        field = f" [field {exc.field}]" if exc.field else ""
        raise CLIError(f"the request {where} is refused{field}: {exc.message}") from None
    except (ValueError, TypeError, RecursionError, MemoryError) as exc:  # whatever a file holds: not a traceback
        raise CLIError(f"the request {where} is not a readable JSON request ({type(exc).__name__}: "
                       f"{exc})") from None


def _require_plotting() -> None:
    """Refuse a plot before any work when matplotlib (the dockplan[plot] extra) is missing."""
    try:
        import matplotlib  # noqa: F401
    except ModuleNotFoundError as exc:
        if exc.name != "matplotlib":
            raise
        raise CLIError(f"--plot needs matplotlib: {_PLOT_EXTRA}") from None


def _check_outputs(args, *, output_formats: tuple[str, ...] | None = None) -> None:
    """Check every output file of the command before solving: format by suffix, folder
    writable; and that plotting is installed when --plot is given. ``output_formats``: the
    suffixes ``-o`` takes (None: ``-o`` is not a file, or not checked here)."""
    from planner.reports.replyfiles import check_output_path

    checks = []
    if output_formats is not None and getattr(args, "output", None):
        checks.append(("-o", args.output, output_formats))
    if getattr(args, "save_request", None):
        checks.append(("--save-request", args.save_request, (".json",)))
    if getattr(args, "plot", None):
        checks.append(("--plot", args.plot, _PLOT_FORMATS))
    for flag, path, formats in checks:
        try:
            check_output_path(path, formats)
        except ValueError as exc:
            raise CLIError(f"{flag} {str(path)!r}: {exc}") from None
    if getattr(args, "plot", None):
        _require_plotting()


@contextlib.contextmanager
def _native_stdout_to_stderr():
    """Send what native code (Ipopt's banner, solver messages) writes to file descriptor 1 to
    stderr while the solver runs, so that stdout carries only this program's output (a
    summary, or JSON for a pipe)."""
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
        try:
            sys.stdout.flush()
        except (OSError, ValueError):
            pass
        os.dup2(saved, 1)
        os.close(saved)


def _report_reply(reply: Mapping[str, Any], args) -> int:
    """Print, save and draw a reply; the exit code for its status (outputs checked before)."""
    from planner.reports.replyfiles import csv_meta_path, write_reply
    from planner.reports.summary import summarize_reply

    if args.json:
        _out(json.dumps(reply, separators=(",", ":")))
    else:
        for line in summarize_reply(reply):
            _out(line)
    code = exit_code(reply)
    if args.output:
        try:
            p = write_reply(reply, args.output)
        except (OSError, ValueError) as exc:
            raise CLIError(f"-o {args.output!r}: {exc}") from None
        extra = f" and {csv_meta_path(p)}" if p.suffix.lower() == ".csv" else ""
        _err(f"reply written to {p}{extra}")
    if args.plot:
        if isinstance(reply.get("t"), list) and len(reply["t"]) >= 2:
            _draw("plot_reply", reply, args.plot)
        else:
            _err(f"no plot: the reply (status {reply.get('status')}) has no trajectory to draw")
    return code


def _jsonable(x):
    import numpy as np
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serializable: {type(x).__name__}")


def _dumps_pretty(obj: Any, indent: str = "") -> str:
    """JSON with one object member per line and number vectors on one line (matrices one row
    per line): readable, and still plain JSON for jq or json.loads."""
    obj = json.loads(json.dumps(obj, default=_jsonable))
    inner = indent + "  "
    if isinstance(obj, dict) and obj:
        items = [f"{inner}{json.dumps(k)}: {_dumps_pretty(v, inner)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    if isinstance(obj, list) and obj and all(isinstance(r, list) for r in obj):
        rows = [inner + json.dumps(r) for r in obj]
        return "[\n" + ",\n".join(rows) + "\n" + indent + "]"
    return json.dumps(obj)


def _print_json(obj: Any) -> None:
    _out(_dumps_pretty(obj))


def _short(exc: BaseException) -> str:
    """An exception as one line, without the source location Zenoh appends to its errors."""
    text = str(exc).split(" at /", 1)[0].strip()
    return f"{type(exc).__name__}: {text}"


# --------------------------------------------------------------------------------------------
# plan
# --------------------------------------------------------------------------------------------
def add_plan(sub) -> None:
    p = _command(sub, "plan", "plan one request (default: the embedded IDSS-corner capture, align, retract)",
                 "Plan one request and print a short summary: status, horizon [s], peak torque per "
                 "leg [N m] against tau_max, peak interface loads (axial, lateral [N], bending, "
                 "torsion [N m]) against their limits, solve time [s], verification error. Outputs "
                 "(-o, --plot, --save-request) are checked before the solve.")
    p.add_argument("request", nargs="?", metavar="REQUEST.json",
                   help="the request (service/API.md), '-' for stdin; omitted: planner.default_request(), "
                        "an IDSS-corner capture of a 12 t vehicle, then align, then retract")
    p.add_argument("-o", "--output", metavar="FILE",
                   help="write the full reply: .json (as sent), .npz (arrays + reply_json) or .csv "
                        "(one row per sample, headers 'name [unit]', other fields in <stem>.meta.json)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="draw the plan: ring pose, leg lengths, input speeds and torques with their "
                        "limits, interface loads with theirs (.png, .svg or .pdf; needs dockplan[plot])")
    p.add_argument("--json", action="store_true", help="print the reply as JSON instead of the summary")
    p.add_argument("--save-request", metavar="FILE.json",
                   help="also write the request as planned (after the overrides below), e.g. for "
                        "'check --request' or to edit and plan again")
    p.add_argument("--request-only", action="store_true",
                   help="print the request as it would be planned (JSON) and stop, without solving")
    _transcription_options(p)
    _model_options(p)
    p.set_defaults(func=cmd_plan)


def cmd_plan(args) -> int:
    from planner.analyses.cases import merge_overrides
    from planner.reports.replyfiles import REPLY_FORMATS

    _, model_base, sets = _params_and_overrides(args)
    request = merge_overrides(_read_request(args.request), model=sets, model_base=model_base,
                              timeout=args.timeout, grid=_grid_overrides(args))
    if args.request_only:
        _out(_dumps_pretty(request))
        return EXIT_OK
    _check_outputs(args, output_formats=REPLY_FORMATS)
    if args.save_request:
        try:
            Path(args.save_request).write_text(_dumps_pretty(request) + "\n")
        except OSError as exc:
            raise CLIError(f"--save-request {args.save_request!r}: {exc.strerror or exc}") from None
        _err(f"request written to {args.save_request}")
    from planner.api import plan_request

    with _native_stdout_to_stderr():
        reply = plan_request(request)
    return _report_reply(reply, args)


# --------------------------------------------------------------------------------------------
# query
# --------------------------------------------------------------------------------------------
def add_query(sub) -> None:
    cs = _service_settings()["client"]
    p = _command(sub, "query", "send one request to a running planner service and print the reply",
                 "Send a request to <prefix>/plan over Zenoh (service.client.plan) and print the "
                 "summary of the reply, as 'plan' does. Outputs are checked before the request is sent.")
    p.add_argument("request", nargs="?", metavar="REQUEST.json",
                   help="the request, '-' for stdin; omitted: planner.default_request()")
    p.add_argument("-o", "--output", metavar="FILE", help="write the reply (.json, .npz, .csv)")
    p.add_argument("--plot", metavar="FILE.png", help="draw the plan (.png, .svg or .pdf; needs dockplan[plot])")
    p.add_argument("--json", action="store_true", help="print the reply as JSON instead of the summary")
    p.add_argument("--wait", type=_positive_float, metavar="S",
                   help=f"how long to wait for the reply [s] (default {cs['timeout']:g} s, service/settings.toml "
                        "client.timeout); the solve's own budget is --timeout")
    _transcription_options(p)
    _zenoh_options(p, listen=False)
    _model_options(p)
    p.set_defaults(func=cmd_query)


def cmd_query(args) -> int:
    from planner.analyses.cases import merge_overrides
    from planner.reports.replyfiles import REPLY_FORMATS

    _, model_base, sets = _params_and_overrides(args)
    request = merge_overrides(_read_request(args.request), model=sets, model_base=model_base,
                              timeout=args.timeout, grid=_grid_overrides(args))
    _check_outputs(args, output_formats=REPLY_FORMATS)
    from service import client

    try:
        reply = client.plan(request, timeout=args.wait, prefix=args.prefix, **_zenoh_session_kwargs(args))
    except client.ServiceError as exc:  # an error reply, or nobody answered: report it as a reply
        reply = exc.to_dict()
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types (no route, bad endpoint)
        raise CLIError(f"query failed: {_short(exc)}", EXIT_ERROR) from None
    rid = request.get("id")
    if isinstance(rid, str) and reply.get("id") is None:
        reply = {**reply, "id": rid}  # a refusal before the id was read: the request's own id
    return _report_reply(reply, args)


# --------------------------------------------------------------------------------------------
# fly
# --------------------------------------------------------------------------------------------
def _noise_type(text: str) -> list[float]:
    what = "4 comma-separated numbers >= 0: position [m], angle [deg], speed [m/s], rate [deg/s]"
    v = _numbers(text, what)
    if len(v) != 4 or min(v) < 0:
        raise argparse.ArgumentTypeError(f"expected {what}; got {text!r}")
    return v


def _mismatch_type(text: str):
    from planner.flight.plant import parse_mismatch

    try:
        return parse_mismatch(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _nonnegative_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return v


def add_fly(sub) -> None:
    from planner.flight.mockup import flight_settings

    fs = flight_settings()
    p = _command(sub, "fly", "fly a capture plan in closed loop on a simulated, mismatched vehicle",
                 "Fly a capture as the flight computer would (planner.flight.mockup.fly): sense the state "
                 "with noise, command tau - gain . e at "
                 f"{fs.control_rate:g} Hz, replan from the sensed state every 1/RATE s with the "
                 "time left, 'continue' and 'start.hold', on a plant that is the model carrying the "
                 "true vehicle (--mismatch) rather than the declared one. Prints the end state "
                 "(speed [mm/s], rate [deg/s]), the margins (peak torque against tau_max, closest "
                 "leg to a stop [mm], interface peaks against their limits) and the replans "
                 "(statuses, median and max time). Exit 0 when the flight ends within the targets "
                 f"(end speed < {fs.speed * 1e3:g} mm/s, rate < {math.degrees(fs.rate):g} deg/s, torque "
                 f"within {fs.torque:.0%} of tau_max, legs within {fs.stop * 1e3:g} mm of their stops: "
                 "planner/flight/flight.toml), 3 when not (naming the targets missed).")
    p.add_argument("request", nargs="?", metavar="REQUEST.json",
                   help="a capture request, '-' for stdin; omitted: the capture of planner.default_request()")
    p.add_argument("--mismatch", type=_mismatch_type, metavar="mass=F,inertia=F,com=D", default=None,
                   help="the true vehicle against the request's payload: mass and inertia factors, "
                        "centre of mass D [m] further from the ring centre (default: none, "
                        "e.g. mass=1.1,inertia=1.15,com=0.05)")
    p.add_argument("--noise", type=_noise_type, metavar="P,A,V,W", default=[0.0, 0.0, 0.0, 0.0],
                   help="sensor noise, standard deviations: position [m], angle [deg], speed [m/s], "
                        "rate [deg/s] (default none; e.g. 0.2e-3,0.01,0.2e-3,0.005)")
    p.add_argument("--seed", type=_int_at_least(0), default=0, metavar="N", help="seed of the sensor noise (default 0)")
    p.add_argument("--rate", type=_positive_float, metavar="HZ", default=None,
                   help=f"replans per second (default {fs.replan_rate:g}, planner/flight/flight.toml)")
    p.add_argument("--hold", type=_nonnegative_float, metavar="S", default=None,
                   help=f"start.hold: the time budgeted for a reply [s] (default {fs.hold:g})")
    p.add_argument("--open-loop", action="store_true", dest="open_loop",
                   help="fly the first plan's torques alone (no feedback, no replans), to compare")
    p.add_argument("--via", choices=("local", "zenoh"), default="local",
                   help="where the plans come from: this process (planner.api.plan_request) or a "
                        "planner service over Zenoh (service.client.plan)")
    p.add_argument("--wait", type=_positive_float, metavar="S",
                   help="--via zenoh: how long to wait for each reply [s] (default service/settings.toml client.timeout)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="draw planned against flown: pose, twist, torques and legs (.png, .svg or .pdf; "
                        "needs dockplan[plot])")
    _transcription_options(p)
    _zenoh_options(p, listen=False, title="--via zenoh")
    _model_options(p)
    p.set_defaults(func=cmd_fly)


def _fly_request(args) -> dict:
    from planner.analyses.cases import merge_overrides

    _, model_base, sets = _params_and_overrides(args)
    raw = _read_request(args.request)
    if args.request is None:
        raw = {**raw, "kind": "capture", "id": "default-capture"}
    if raw.get("kind") != "capture":
        raise CLIError(f"the request's kind is {raw.get('kind')!r}: fly flies a capture")
    return merge_overrides(raw, model=sets, model_base=model_base, timeout=args.timeout, grid=_grid_overrides(args))


def cmd_fly(args) -> int:
    import statistics

    import models
    from planner.flight import mockup as flight, plant

    if args.via == "local" and (args.connect or args.mode or args.config or args.prefix or args.wait):
        raise CLIError("--connect, --mode, --config, --prefix and --wait need --via zenoh")
    request = _fly_request(args)
    _check_outputs(args)
    try:
        settings = flight.flight_settings().replace(replan_rate=args.rate, hold=args.hold)
    except ValueError as exc:
        raise CLIError(f"--rate/--hold: {exc}") from None
    try:
        params = models.default().replace(request.get("model") or None)
        payload = plant.true_payload(request.get("payload"), args.mismatch or plant.Mismatch())
    except (models.ParameterError, ValueError) as exc:
        raise CLIError(f"the request is refused: {exc}") from None
    p, a, v, w = args.noise
    sensor = flight.Sensor(flight.Noise(p, math.radians(a), v, math.radians(w)), seed=args.seed)
    truth = plant.ModelPlant(params, payload)
    try:
        with contextlib.ExitStack() as stack:
            if args.via == "zenoh":  # one session for the whole flight
                from service import client
                session = stack.enter_context(client.open_session(**_zenoh_session_kwargs(args)))
                plan = flight.service_plan_function(session=session, timeout=args.wait, prefix=args.prefix)
            else:
                from planner.api import plan_request
                plan = plan_request
            with _native_stdout_to_stderr():
                f = flight.fly(request, plan, truth, sensor, settings=settings, closed_loop=not args.open_loop)
    except flight.FlightError as exc:
        raise CLIError(str(exc), exit_code(exc.reply) if exc.reply else EXIT_INVALID) from None
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types (no route, bad endpoint)
        raise CLIError(f"flight failed: {_short(exc)}", EXIT_ERROR) from None
    m = f.margins
    _out(f"flight: {'open loop (first plan only)' if args.open_loop else 'closed loop'}, "
         f"{f.t[-1]:.2f} s, true vehicle {_mismatch_text(args.mismatch)}")
    _out(f"end: speed {m.end_speed * 1e3:.3f} mm/s (target < {settings.speed * 1e3:g}), "
         f"rate {math.degrees(m.end_rate):.4f} deg/s (target < {math.degrees(settings.rate):g})")
    _out(f"peak torque: {m.peak_torque:.3f} N m (tau_max {m.tau_max:g}, {m.peak_torque / m.tau_max:.0%})")
    _out(f"closest stop: leg {m.closest_leg}, {m.closest_stop * 1e3:.2f} mm")
    units = {"axial": "N", "lateral": "N", "bending": "N m", "torsion": "N m"}
    _out("interface peaks: " + ", ".join(
        f"{k} {m.interface[k]:.0f}" + (f"/{m.interface_limits[k]:.0f}" if k in m.interface_limits else "")
        + f" {units[k]}" for k in units))
    if f.replans:
        times = [r.wall_time for r in f.replans]
        counts: dict[str, int] = {}
        for r in f.replans:
            counts[r.status] = counts.get(r.status, 0) + 1
        warm = sum(bool(r.warm_start) for r in f.replans)
        _out(f"replans: {len(f.replans)} (" + ", ".join(f"{n} {k}" for k, n in sorted(counts.items()))
             + f"), time median {statistics.median(times):.3f} s, max {max(times):.3f} s; "
             + f"{warm} warm-started; {sum(r.late for r in f.replans)} over hold")
        for r in f.replans:
            if not r.used:
                _out(f"  at {r.t:.2f} s: {r.status}: {r.detail} (the old plan flew on)")
    if args.plot:
        _draw("plot_flight", f, args.plot)
    if m.met:
        _out("within the targets")
        return EXIT_OK
    _out("missed: " + "; ".join(m.failures))
    return EXIT_INFEASIBLE


def _mismatch_text(m) -> str:
    if m is None:
        return "as declared"
    return f"mass x{m.mass:g}, inertia x{m.inertia:g}, centre of mass {m.com * 1e3:+g} mm"


# --------------------------------------------------------------------------------------------
# batch
# --------------------------------------------------------------------------------------------
def add_batch(sub) -> None:
    cs = _service_settings()["client"]
    p = _command(sub, "batch", "plan many requests in worker processes, resumable",
                 "Plan every case of CASES in local worker processes (--via local, the service's "
                 "worker pool) or on running planner services (--via zenoh). Writes DIR/<case>.json "
                 "per case, DIR/requests/<case>.json (the request as planned) and DIR/summary.csv "
                 "(status, horizon [s], peak torque [N m], peak interface loads [N, N m], solve time "
                 "[s], the contact conditions read from each request; every header with its unit), "
                 "and prints the table. Progress goes to stderr: a bar on a terminal, one line per "
                 "case otherwise. A failing case never stops the batch; rerunning skips the cases "
                 "whose result file exists; Ctrl-C stops cleanly, keeping what is done (exit 130). "
                 "Exit 0 when every case has a result, whatever its status (see summary.csv).")
    p.add_argument("cases", metavar="CASES", help="a JSON-lines file (one request per line) or a folder of *.json requests")
    p.add_argument("-o", "--output", metavar="DIR", required=True, help="folder for the results (created)")
    p.add_argument("--via", choices=("local", "zenoh"), default="local",
                   help="local worker processes (default) or running planner services over Zenoh")
    p.add_argument("--retry-errors", action="store_true",
                   help="plan again the cases whose result is an error (timeout, busy, solver_failed, "
                        "internal; not invalid_request), besides the missing ones")
    p.add_argument("--no-progress", action="store_true", help="no progress bar or progress lines on stderr")
    p.add_argument("--no-table", action="store_true", help="do not print the per-case table (counts only)")
    g = p.add_argument_group("--via local")
    g.add_argument("-j", "--jobs", type=_positive_int, default=None, metavar="N",
                   help="worker processes (default: the number of cores)")
    g.add_argument("--kill-after", type=_positive_float, metavar="S",
                   help="hard wall-clock limit per case [s], from when a ready worker takes it: a worker "
                        "still busy is killed and the case recorded as a timeout error (default: the "
                        f"case's budget plus {_service_settings()['pool']['kill_grace']:g} s; the budget, "
                        "--timeout, is what the planner stops itself at)")
    _transcription_options(p)
    _model_options(p)
    g = _zenoh_options(p, listen=False, title="--via zenoh")
    g.add_argument("--per-instance", type=_positive_int, metavar="N",
                   help="requests in flight per service instance (default: each instance's worker count)")
    g.add_argument("--wait", type=_positive_float, metavar="S",
                   help=f"how long to wait for each reply [s] (default {cs['timeout']:g} s, client.timeout)")
    p.set_defaults(func=cmd_batch)


_LOCAL_ONLY = ("jobs", "kill_after")
_ZENOH_ONLY = ("per_instance", "wait", "connect", "mode", "config", "prefix")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def cmd_batch(args) -> int:
    from planner.analyses.cases import load_cases
    from planner.reports.summary import format_table, status_counts

    _check_via(args)
    _, model_base, sets = _params_and_overrides(args)
    try:
        cases = load_cases(args.cases)
    except (OSError, ValueError) as exc:
        raise CLIError(str(exc)) from None
    _results_folder(args.output)
    options = dict(model=sets, model_base=model_base, timeout=args.timeout, grid=_grid_overrides(args),
                   progress=False if args.no_progress else None, retry_errors=args.retry_errors)
    _err(f"batch: {len(cases)} cases from {args.cases} -> {args.output}" + (" via zenoh" if args.via == "zenoh" else ""))
    with _batch_runner(args, options) as run:
        try:
            result = run(cases, args.output)
        except OSError as exc:  # a result that cannot be written (disk full, folder removed)
            raise CLIError(f"-o {args.output!r}: {exc.strerror or exc}; rerun to resume", EXIT_ERROR) from None
    if not args.no_table:
        _out(format_table(result.rows))
    else:
        counts = status_counts(result.rows)
        _out(f"{len(result.rows)} cases: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    _out(f"summary: {result.summary}  ({len(result.planned)} planned now, {len(result.skipped)} already done"
         + (f", {len(result.missing)} not done" if result.missing else "") + ")")
    if result.interrupted:
        _err(f"batch: interrupted; {len(result.missing)} cases not done; rerun the same command to resume")
        return EXIT_INTERRUPTED
    if result.failure:
        what = "the service did not take the batch" if args.via == "zenoh" else "the batch stopped"
        _err(f"dockplan batch: error: {what} ({result.failure}); "
             f"{len(result.missing)} cases not done; rerun to resume")
        return EXIT_ERROR
    return EXIT_OK


# Requests handed to plan_many at a time with --via zenoh: enough to keep a few instances'
# workers busy, few enough that results are written (and resumable) as they come. assumed.
_REMOTE_CHUNK = 16


# --------------------------------------------------------------------------------------------
# envelope
# --------------------------------------------------------------------------------------------
def add_envelope(sub) -> None:
    p = _command(sub, "envelope", "build the contact-envelope sweep as a CASES file, or plot its results",
                 "Build a full-factorial sweep of contact conditions (defaults: the IDSS envelope of models/MODEL.md, "
                 "192 cases) as a JSON-lines CASES file for 'batch', each request made by planner.contact."
                 "contact_request; or, with --plot, draw which cases of a batch's summary.csv were solved.")
    p.add_argument("-o", "--output", metavar="CASES.jsonl", help="write the cases here")
    p.add_argument("--plot", nargs=2, metavar=("SUMMARY.csv", "FILE.png"),
                   help="plot the feasible cases of a batch summary instead (needs dockplan[plot])")
    g = p.add_argument_group("sweep (comma-separated values; the sweep is every combination)")
    g.add_argument("--closing-speed", type=_list_type("m/s"), default=(0.05, 0.10), metavar="LIST",
                   help="closing speed at latching [m/s] (default 0.05,0.10)")
    g.add_argument("--lateral-offset", type=_list_type("m"), default=(0.0, 0.10), metavar="LIST",
                   help="lateral misalignment |(y_c, z_c)| [m] (default 0,0.10)")
    g.add_argument("--lateral-speed", type=_list_type("m/s"), default=(0.0, 0.04), metavar="LIST",
                   help="lateral speed along the offset direction [m/s], signed: + moves further out, "
                        "- back towards the axis (default 0,0.04)")
    g.add_argument("--azimuth", type=_list_type("deg"), default=(45.0,), metavar="LIST",
                   help="direction of the lateral offset and speed in the y-z plane [deg from +y to +z] (default 45)")
    g.add_argument("--tilt", type=_list_type("deg"), default=(0.0, 4.0), metavar="LIST",
                   help="combined pitch/yaw misalignment [deg] (default 0,4)")
    g.add_argument("--tilt-azimuth", type=_list_type("deg"), default=(45.0,), metavar="LIST",
                   help="split of the tilt: pitch = tilt cos(a), yaw = tilt sin(a) [deg] (default 45)")
    g.add_argument("--roll", type=_list_type("deg"), default=(0.0, 4.0), metavar="LIST",
                   help="roll misalignment [deg] (default 0,4)")
    g.add_argument("--rate", type=_list_type("deg/s"), default=(0.0, 0.2), metavar="LIST",
                   help="angular rate of the target [deg/s], signed: this roll rate about x and this "
                        "combined pitch/yaw rate split along --tilt-azimuth, so |omega| = sqrt(2) |rate| "
                        "(summary.csv: roll_rate_deg_s, tilt_rate_deg_s, and rate_deg_s = |omega|) "
                        "(default 0,0.2)")
    g.add_argument("--payload-mass", type=_list_type("kg"), default=(5000.0, 12000.0, 25000.0), metavar="LIST",
                   help="captured vehicle mass [kg] (default 5000,12000,25000)")
    g.add_argument("--kind", choices=("capture", "sequence"), default="capture",
                   help="capture only, or capture then align then retract (default capture)")
    _transcription_options(p)
    _model_options(p)
    p.set_defaults(func=cmd_envelope)


def cmd_envelope(args) -> int:
    from planner.reports.summary import read_summary, status_counts

    if args.plot:
        if args.output:
            raise CLIError("give either -o CASES.jsonl (build the sweep) or --plot SUMMARY.csv FILE.png")
        summary, png = args.plot
        from planner.reports.replyfiles import check_output_path
        try:
            check_output_path(png, _PLOT_FORMATS)
        except ValueError as exc:
            raise CLIError(f"--plot {png!r}: {exc}") from None
        _require_plotting()
        try:
            rows = read_summary(summary)
        except OSError as exc:
            raise CLIError(f"cannot read {summary!r}: {exc.strerror or exc}") from None
        except (UnicodeDecodeError, ValueError) as exc:
            raise CLIError(f"{summary!r} is not a summary.csv ({exc})") from None
        from planner.reports.plot import plot_envelope
        try:
            p = plot_envelope(rows, png)
        except ValueError as exc:
            raise CLIError(f"{summary}: {exc}") from None
        counts = status_counts(rows)
        _out(f"{len(rows)} cases: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
        _err(f"plot written to {p}")
        return EXIT_OK
    if not args.output:
        raise CLIError("-o CASES.jsonl is required (or --plot SUMMARY.csv FILE.png)")
    from planner.analyses.envelope import EnvelopeSweep, envelope_cases

    sweep = EnvelopeSweep(
        closing_speed=args.closing_speed, lateral_offset=args.lateral_offset,
        lateral_speed=args.lateral_speed, azimuth=args.azimuth, tilt=args.tilt,
        tilt_azimuth=args.tilt_azimuth, roll=args.roll, rate=args.rate,
        payload_mass=args.payload_mass, kind=args.kind)
    for name in ("closing_speed", "lateral_offset", "tilt", "payload_mass"):
        if any(v < 0 for v in getattr(sweep, name)):
            raise CLIError(f"{_flag(name)}: values must be >= 0 (a magnitude), got {list(getattr(sweep, name))}")
    from planner.analyses.cases import write_cases
    from planner.contact import contact_request
    from planner.errors import InvalidRequest

    params, model_base, sets = _params_and_overrides(args)
    # The start pose is at the home extension of the parameters in use (h_0 may be overridden).
    build = functools.partial(contact_request, params=params)
    try:
        reqs = envelope_cases(sweep, build, model={**model_base, **sets}, request_grid=_grid_overrides(args),
                              timeout=args.timeout)
    except InvalidRequest as exc:
        raise CLIError(f"the sweep gives an invalid request{f' [field {exc.field}]' if exc.field else ''}: "
                       f"{exc.message}") from None
    try:
        p = write_cases(reqs, args.output)
    except OSError as exc:
        raise CLIError(f"-o {args.output!r}: {exc.strerror or exc}") from None
    _out(f"{len(reqs)} cases written to {p}")
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# Envelope studies: boundary, montecarlo (their runner flags follow batch's rules)
# --------------------------------------------------------------------------------------------
def _study_runner_options(p: argparse.ArgumentParser) -> None:
    """--via, --jobs, --kill-after (local) and the Zenoh group with --per-instance, --wait:
    the runner flags of ``batch``, with its rules (checked by :func:`_check_via`)."""
    cs = _service_settings()["client"]
    p.add_argument("--via", choices=("local", "zenoh"), default="local",
                   help="local worker processes (default) or running planner services over Zenoh "
                        "(every live instance on the prefix)")
    p.add_argument("--no-progress", action="store_true", help="no progress on stderr")
    g = p.add_argument_group("--via local")
    g.add_argument("-j", "--jobs", type=_positive_int, default=None, metavar="N",
                   help="worker processes (default: the number of cores)")
    g.add_argument("--kill-after", type=_positive_float, metavar="S",
                   help="hard wall-clock limit per plan [s], from when a ready worker takes it (default: "
                        f"the plan's budget plus {_service_settings()['pool']['kill_grace']:g} s)")
    _transcription_options(p)
    _model_options(p)
    g = _zenoh_options(p, listen=False, title="--via zenoh")
    g.add_argument("--per-instance", type=_positive_int, metavar="N",
                   help="requests in flight per service instance (default: each instance's worker count)")
    g.add_argument("--wait", type=_positive_float, metavar="S",
                   help=f"how long to wait for each reply [s] (default {cs['timeout']:g} s, client.timeout)")


def _check_via(args) -> None:
    """The batch's rule: local flags need --via local, Zenoh flags --via zenoh."""
    wrong = [n for n in (_LOCAL_ONLY if args.via == "zenoh" else _ZENOH_ONLY) if getattr(args, n) not in (None, [])]
    if wrong:
        other = "local" if args.via == "zenoh" else "zenoh"
        raise CLIError(f"{', '.join(map(_flag, wrong))} need --via {other}"
                       + (" (with --via zenoh: --per-instance N for the requests in flight per service, "
                          "--wait S for the wait of each reply)" if args.via == "zenoh" else ""))


def _results_folder(path: str) -> Path:
    """The -o folder of a batch or study, made if needed; refused when it cannot be written."""
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"-o {path!r}: cannot make the results folder ({exc.strerror or exc})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise CLIError(f"-o {path!r}: the results folder is not writable")
    return Path(path)


def _remote_plan_many(args, session):
    """client.plan_many over every live instance with the --via zenoh flags."""
    from service import client

    def plan_many(requests):
        return client.plan_many(requests, session=session, prefix=args.prefix,
                                per_instance=args.per_instance, timeout=args.wait)

    return plan_many


@contextlib.contextmanager
def _batch_runner(args, options: Mapping[str, Any]):
    """run(cases, folder) of --via: the local worker pool (service.batch.run_batch) or every live
    Zenoh instance (run_remote_batch, in chunks so that results are written as they come)."""
    from service import batch

    if args.via == "zenoh":
        with _zenoh_session(args) as session:
            plan_many = _remote_plan_many(args, session)
            yield lambda cases, folder: batch.run_remote_batch(cases, folder, plan_many, chunk=_REMOTE_CHUNK,
                                                               **options)
    else:
        yield lambda cases, folder: batch.run_batch(cases, folder, jobs=args.jobs, kill_after=args.kill_after,
                                                    **options)


@contextlib.contextmanager
def _zenoh_session(args):
    from service import client

    try:
        cm = client.open_session(**_zenoh_session_kwargs(args))
        session = cm.__enter__()
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own error types
        raise CLIError(f"cannot open a Zenoh session ({_short(exc)})", EXIT_ERROR) from None
    try:
        yield session
    finally:
        cm.__exit__(None, None, None)


def _study_overrides(args) -> dict[str, Any]:
    _, model_base, sets = _params_and_overrides(args)
    return dict(model=sets, model_base=model_base, timeout=args.timeout, grid=_grid_overrides(args))


def add_boundary(sub) -> None:
    from planner.analyses.studies import AXES, study_settings

    ax = study_settings().axes
    p = _command(sub, "boundary", "the largest closing speed (lateral speed, rate) captured, per case",
                 "For each case of CASES (capture requests, as batch reads them), keep everything but one "
                 "scalar of the start twist (--axis: the closing speed -v_x [m/s] by default) and bracket "
                 "the largest value that is captured within every limit: a lower end solved and verified, "
                 "an upper end infeasible, at most --tol apart (the two ends probed first, then bisection). "
                 "A probe answered with an error or a timeout is retried once, then the case is reported "
                 "undetermined with the reason. Writes OUT.json ({\"rows\": [{id, status, max_<axis>, "
                 "bracket, binding, lo_request, hi_request, lo_reply_file, hi_reply_file, ...}]}) and the two "
                 "end replies of each case in OUT.replies/ (for 'check'); a rerun reuses the probes kept "
                 "in OUT.replies/probes/. The cases run in parallel, the bisection of each is sequential. "
                 "Exit 0 when every case has a row, whatever its status.")
    p.add_argument("cases", metavar="CASES", help="a JSON-lines file (one request per line) or a folder of *.json requests")
    p.add_argument("-o", "--output", metavar="OUT.json", required=True, help="the boundary file (JSON)")
    p.add_argument("--axis", choices=tuple(AXES), default="closing_speed",
                   help="the scalar searched: closing_speed (-v_x) [m/s], lateral_speed |(v_y, v_z)| [m/s] along "
                        "the case's lateral direction, rate |omega| [rad/s] along the case's own axis "
                        "(default closing_speed)")
    p.add_argument("--tol", type=_positive_float, metavar="X",
                   help="bracket width to reach, in the axis's unit (default: closing_speed "
                        f"{ax['closing_speed'].tol:g} m/s, lateral_speed {ax['lateral_speed'].tol:g} m/s, rate "
                        f"{ax['rate'].tol:g} rad/s; planner/analyses/studies.toml)")
    p.add_argument("--max", type=_positive_float, metavar="X",
                   help="largest value probed (default: closing_speed "
                        f"{ax['closing_speed'].max:g} m/s, lateral_speed {ax['lateral_speed'].max:g} m/s, rate "
                        f"{ax['rate'].max:g} rad/s)")
    p.add_argument("--min", type=float, metavar="X", help="smallest value probed (default 0)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="draw the boundary against vehicle mass per case family, marked by the binding limit")
    _study_runner_options(p)
    p.set_defaults(func=cmd_boundary)


@contextlib.contextmanager
def _plan_many(args):
    """The plan_many function of --via: a local worker pool or every live Zenoh instance."""
    if args.via == "zenoh":
        with _zenoh_session(args) as session:
            yield _remote_plan_many(args, session)
    else:
        from service.batch import LocalPlanMany
        from service.pool import PoolError

        try:
            runner = LocalPlanMany(args.jobs, kill_after=args.kill_after)
            runner.__enter__()
        except PoolError as exc:
            raise CLIError(f"the workers could not start: {exc}", EXIT_ERROR) from None
        try:
            yield runner
        finally:
            runner.__exit__(None, None, None)


def cmd_boundary(args) -> int:
    from planner.analyses.boundary import find_boundaries, write_boundaries
    from planner.analyses.cases import load_cases
    from planner.reports.replyfiles import check_output_path
    from planner.analyses.studies import AXES, AxisSettings, study_settings

    _check_via(args)
    try:
        check_output_path(args.output, (".json",))
    except ValueError as exc:
        raise CLIError(f"-o {args.output!r}: {exc}") from None
    _check_outputs(args)
    d = study_settings().axes[args.axis]
    try:
        rng = AxisSettings(min=d.min if args.min is None else args.min, max=d.max if args.max is None else args.max,
                           tol=d.tol if args.tol is None else args.tol)
    except ValueError as exc:
        raise CLIError(f"--min/--max/--tol: {exc}") from None
    overrides = _study_overrides(args)
    try:
        cases = load_cases(args.cases)
    except (OSError, ValueError) as exc:
        raise CLIError(str(exc)) from None
    out = Path(args.output)
    _err(f"boundary: {len(cases)} cases from {args.cases}, {args.axis} in [{rng.min:g}, {rng.max:g}] to "
         f"{rng.tol:g}" + (" via zenoh" if args.via == "zenoh" else ""))
    with _plan_many(args) as plan_many:
        try:
            rows = find_boundaries(cases, plan_many, axis=args.axis, lo=rng.min, hi=rng.max, tol=rng.tol,
                                   overrides=overrides, cache=out.with_name(out.stem + ".replies") / "probes",
                                   progress=not args.no_progress)
        except KeyboardInterrupt:
            _err("boundary: interrupted; the probes done are kept: rerun the same command to resume")
            return EXIT_INTERRUPTED
        except Exception as exc:  # noqa: BLE001 - the transport failed (no service reachable)
            if args.via != "zenoh":
                raise
            raise CLIError(f"the service did not take the probes ({_short(exc)}); rerun to resume",
                           EXIT_ERROR) from None
    try:
        p = write_boundaries(rows, out, settings={"axis": args.axis, "min": rng.min, "max": rng.max, "tol": rng.tol})
    except OSError as exc:
        raise CLIError(f"-o {args.output!r}: {exc.strerror or exc}") from None
    unit = AXES[args.axis]
    for r in rows:
        lo, hi = r.bracket
        span = f"[{'-' if lo is None else f'{lo:.4f}'}, {'-' if hi is None else f'{hi:.4f}'}] {unit}"
        note = (r.binding or "") if r.status in ("bracketed", "infeasible_at_min") else (r.reason or "")
        _out(f"{r.name:<32} {r.status:<18} {span:<26} {note}")
    _out(f"boundaries: {p}  ({len(rows)} cases)")
    if args.plot:
        _draw("plot_boundary", [r.to_dict() for r in rows], args.plot)
    return EXIT_OK


def add_montecarlo(sub) -> None:
    from planner.analyses.studies import SAMPLERS

    p = _command(sub, "montecarlo", "capture probability under dispersed contact states and vehicles",
                 "Draw N samples of the dispersions of DISPERSIONS (a JSON or TOML study: the nominal request "
                 "and per quantity a normal, uniform or truncated-normal distribution; format in the README, "
                 "example planner/examples/dispersion.toml) with a seeded Sobol or Latin-hypercube design "
                 "(scipy.stats.qmc), plan them through the batch runner (one DIR/sample-<k>.json per sample, "
                 "DIR/requests/, DIR/summary.csv; resumable; Ctrl-C safe) and write DIR/report.json: the "
                 "probability of a capture within every limit with its 95 % intervals (Wilson and "
                 "Clopper-Pearson), each limit's margin distribution, the worst samples with their "
                 "requests; --plot FILE.png draws the margins and the samples. Exit 0 when every sample has a "
                 "result.")
    p.add_argument("dispersions", metavar="DISPERSIONS", help="the study file (.toml, or JSON)")
    p.add_argument("-n", "--samples", type=_positive_int, required=True, metavar="N",
                   help="number of samples (a power of two balances a Sobol design)")
    p.add_argument("-o", "--output", metavar="DIR", required=True, help="folder for the results (created)")
    p.add_argument("--seed", type=_int_at_least(0), default=0, metavar="S", help="seed of the design (default 0)")
    p.add_argument("--sampler", choices=SAMPLERS, default="sobol", help="the design (default sobol)")
    p.add_argument("--plot", metavar="FILE.png", help="draw the margins and the samples (needs dockplan[plot])")
    p.add_argument("--retry-errors", action="store_true", help="plan again the samples whose result is an error")
    _study_runner_options(p)
    p.set_defaults(func=cmd_montecarlo)


def cmd_montecarlo(args) -> int:
    from planner.analyses.montecarlo import StudyError, format_report, load_study, run_study

    _check_via(args)
    _check_outputs(args)
    try:
        study = load_study(args.dispersions)
    except OSError as exc:
        raise CLIError(f"cannot read {args.dispersions!r}: {exc.strerror or exc}") from None
    except StudyError as exc:
        raise CLIError(str(exc)) from None
    overrides = _study_overrides(args)
    out = _results_folder(args.output)
    options = dict(overrides, progress=False if args.no_progress else None, retry_errors=args.retry_errors)
    _err(f"montecarlo: {args.samples} samples of {study.source} -> {out}" + (" via zenoh" if args.via == "zenoh" else ""))
    with _batch_runner(args, options) as run:
        try:
            done = run_study(study, args.samples, out, run, seed=args.seed, sampler=args.sampler, overrides=overrides)
        except StudyError as exc:
            raise CLIError(str(exc)) from None
        except OSError as exc:  # a result that cannot be written (disk full, folder removed)
            raise CLIError(f"-o {args.output!r}: {exc.strerror or exc}; rerun to resume", EXIT_ERROR) from None
    result = done.result
    _out(format_report(done.report))
    _out(f"report: {done.report_path}  ({len(result.planned)} planned now, {len(result.skipped)} already done"
         + (f", {len(result.missing)} not done" if result.missing else "") + ")")
    if args.plot:
        _draw("plot_dispersion", done.report, args.plot)
    if result.interrupted:
        _err(f"montecarlo: interrupted; {len(result.missing)} samples not done; rerun the same command to resume")
        return EXIT_INTERRUPTED
    if result.failure:
        _err(f"dockplan montecarlo: error: the run stopped ({result.failure}); {len(result.missing)} samples "
             "not done; rerun to resume")
        return EXIT_ERROR
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# check
# --------------------------------------------------------------------------------------------
def add_check(sub) -> None:
    p = _command(sub, "check", "re-verify a saved plan independently (re-simulation and limits)",
                 "Re-simulate a reply's plan from its start state under its own torques and re-check "
                 "every limit, independently of the solver that made it (planner.verify.check_reply). "
                 "Prints the state error (alpha [rad], alpha_dot [rad/s]), the pose error [m, rad] and "
                 "the largest limit violation, each violated limit with its value and bound in units. "
                 "Exit 0 when it passes, 3 when it does not.")
    p.add_argument("reply", metavar="REPLY",
                   help="a reply as plan -o writes it: .json, .npz, or .csv with its <stem>.meta.json")
    p.add_argument("--request", metavar="REQUEST.json",
                   help="the request it answers (payload, model overrides, limits), when the reply alone does not say")
    p.add_argument("--json", action="store_true", help="print the verification as JSON")
    _model_options(p)
    p.set_defaults(func=cmd_check)


def cmd_check(args) -> int:
    from planner.analyses.cases import merge_overrides
    from planner.errors import InvalidRequest
    from planner.reports.replyfiles import read_reply
    from planner.reports.summary import verification_line

    try:
        reply = read_reply(args.reply)
    except OSError as exc:
        raise CLIError(f"cannot read {args.reply!r}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    request = _read_request(args.request) if args.request else None
    _, model_base, sets = _params_and_overrides(args)
    if model_base or sets:
        request = merge_overrides(request or {}, model=sets, model_base=model_base)
    if not (isinstance(reply.get("t"), list) and reply["t"]):
        raise CLIError(f"{args.reply}: the reply (status {reply.get('status')}) holds no plan to check")
    if request is None and "payload" not in reply:
        _err("check: no --request given and the reply carries no payload: assuming no payload and the "
             "default model (a plan made with a payload or model overrides needs its request to check)")
    from planner.verify import check_reply

    try:
        with _native_stdout_to_stderr():
            ver = check_reply(reply, request)
    except InvalidRequest as exc:
        where = f" [field {exc.field}]" if exc.field else ""
        raise CLIError(f"{args.request or args.reply}: cannot check{where}: {exc.message}") from None
    except ValueError as exc:
        raise CLIError(f"{args.reply}: cannot check: {exc}") from None
    if args.json:
        _out(json.dumps(ver, separators=(",", ":"), default=_jsonable))
    else:
        _out(verification_line(ver))
        stored = reply.get("verification")
        if isinstance(stored, Mapping) and "passed" in stored:
            _out(f"(the reply itself says: {'passed' if stored['passed'] else 'FAILED'})")
    return EXIT_OK if ver.get("passed") else EXIT_INFEASIBLE


# --------------------------------------------------------------------------------------------
# model
# --------------------------------------------------------------------------------------------
def add_model(sub) -> None:
    p = _command(sub, "model", "the mechanism model: parameters, kinematics, dynamics (JSON output)",
                 "Evaluate the model of models/MODEL.md and print JSON. Poses are (x_c, y_c, z_c [m], "
                 "psi, theta, phi [rad]) with R_BR = Rz(phi) Ry(theta) Rx(psi); velocity (v [m/s], "
                 "omega [rad/s]) and acceleration (dv/dt [m/s^2], domega/dt [rad/s^2]) in B. Negative "
                 "numbers may follow the option directly (--pose -0.1,0,0,0,0,0). ik, fk and dynamics "
                 "check every limit that applies (stroke, cone, singularity margin; speed and torque "
                 "where rates are given) in 'within_limits', and name each one violated on stderr.")
    p.set_defaults(func=cmd_model)
    msub = p.add_subparsers(dest="model_command", metavar="SUBCOMMAND")

    def mcommand(name: str, help: str, func, description: str) -> argparse.ArgumentParser:
        q = msub.add_parser(name, help=help, description=description, formatter_class=_Formatter,
                            epilog=EXIT_CODES_HELP)
        _model_options(q)
        q.set_defaults(func=func)
        return q

    mcommand("info", "the parameters by their names, with units, descriptions and their digest", cmd_model_info,
             "Print the parameters (SI, rad) by the names of models/MODEL.md and of a request's "
             "'model', their units and one-line descriptions, the digest (models.Params.digest(), "
             "the reply's model_digest) and derived values: lambda = lead/(2 pi) [m/rad], the home "
             "and retracted poses, home leg lengths [m].")
    q = mcommand("ik", "inverse kinematics: pose -> input angles, leg lengths, joint angles", cmd_model_ik,
                 "Closed-form inverse kinematics at a pose: alpha [rad], leg lengths [m], leg unit "
                 "directions (B), Hooke joint angles from the x axes at base and ring [rad], whether "
                 "the stroke, cone and singularity-margin limits hold, and the distance from singularity.")
    q.add_argument("--pose", type=_vector_type("--pose"), required=True, metavar="x,y,z,psi,theta,phi",
                   help=f"ring pose: {_POSE_UNITS}")
    q = mcommand("fk", "forward kinematics: input angles -> pose (Newton from home or a guess)", cmd_model_fk,
                 "Forward kinematics by Newton's method from the home pose (or --guess): the pose "
                 "continuous with it, its leg lengths [m] and whether the stroke, cone and "
                 "singularity-margin limits hold there. Exit 2 when Newton does not converge (angles "
                 "out of reach).")
    q.add_argument("--alpha", type=_vector_type("--alpha"), required=True, metavar="a1,...,a6",
                   help="input-link angles alpha_1..alpha_6 [rad] (0 at home)")
    q.add_argument("--guess", type=_vector_type("--guess"), metavar="x,y,z,psi,theta,phi",
                   help=f"starting pose for Newton: {_POSE_UNITS} (default home)")
    q = mcommand("dynamics", "inverse dynamics at a pose-space state: alpha, alpha_dot, alpha_ddot, tau, M",
                 cmd_model_dynamics,
                 "Inverse dynamics (exact Lagrange-Euler form of models/MODEL.md) at a pose-space state: "
                 "the input-side state alpha [rad], alpha_dot [rad/s], alpha_ddot [rad/s^2], the torques "
                 "tau [N m] the drives must supply, the inertia matrix M [kg m^2] and the interface "
                 "load on the payload (axial, lateral [N], bending, torsion [N m]), each checked "
                 "against its limit.")
    q.add_argument("--pose", type=_vector_type("--pose"), required=True, metavar="x,y,z,psi,theta,phi",
                   help=f"ring pose: {_POSE_UNITS}")
    q.add_argument("--velocity", type=_vector_type("--velocity"), default=[0.0] * 6, metavar="v,omega",
                   help="(v [m/s], omega [rad/s]) in B (default zero)")
    q.add_argument("--acceleration", type=_vector_type("--acceleration"), default=[0.0] * 6, metavar="dv,domega",
                   help="(dv/dt [m/s^2], domega/dt [rad/s^2]) in B (default zero)")
    q.add_argument("--wrench", type=_vector_type("--wrench"), default=[0.0] * 6, metavar="F,M",
                   help="(F [N], M [N m] about the ring centre), in B, applied by the target to the ring (default zero)")
    q.add_argument("--payload", metavar="JSON|FILE",
                   help='captured body moving with the ring, the request\'s payload object: '
                        '{"mass": kg, "inertia": [3 principal moments] or 3x3 [kg m^2] about its centre '
                        'of mass in R axes, "com": [m] in R}; inline JSON or a file')


def cmd_model(args) -> int:
    raise CLIError("model: give a subcommand: info, ik, fk or dynamics (see dockplan model --help)")


def _model(args, payload=None):
    import models
    params, _, _ = _params_and_overrides(args)
    return models.Model(params, payload)


def _units(path) -> dict[str, str]:
    import tomllib
    import models
    try:
        raw = tomllib.loads(Path(path or models.DEFAULT_FILE).read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return {}
    return {k: v.get("unit", "") for k, v in raw.items() if isinstance(v, dict)}


@functools.cache
def _parameter_descriptions() -> dict[str, str]:
    """One line per parameter: the field documentation of :class:`models.Params`."""
    import models
    cls = ast.parse(inspect.getsource(models.Params)).body[0]
    out = {}
    for field, doc in zip(cls.body, cls.body[1:]):
        if isinstance(field, ast.AnnAssign) and isinstance(field.target, ast.Name) and \
                isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant) and isinstance(doc.value.value, str):
            out[field.target.id] = " ".join(doc.value.value.split())
    return out


def cmd_model_info(args) -> int:
    import models
    params, _, sets = _params_and_overrides(args)
    names = params.to_dict()
    descriptions = _parameter_descriptions()
    _print_json({
        "file": str(Path(args.model_file).resolve() if args.model_file else models.DEFAULT_FILE),
        "overrides": sets,
        "digest": params.digest(),
        "parameters": names,
        "units": _units(args.model_file),
        "descriptions": {k: descriptions.get(k, "") for k in names},
        "derived": {"lambda": params.lam, "q_home": params.q_home, "q_retracted": params.q_retracted,
                    "L0": params.home_leg_lengths()},
    })
    return EXIT_OK


def _limit_checks(m, q, *, alpha_dot=None, tau=None, interface=None) -> tuple[dict[str, bool], list[str]]:
    """Every limit that applies at pose q [m, rad] (and at the rates, torques [N m] and
    interface loads given): {name: holds}, and one line with units per violation."""
    import numpy as np
    p = m.params
    ik = m.ik(q)
    checks: dict[str, bool] = {}
    bad: list[str] = []

    def per_leg(name: str, values, low: float | None, high: float | None, unit: str, what: str) -> None:
        v = np.asarray(values, float)
        out_low = v < low if low is not None else np.zeros(v.shape, bool)
        out_high = v > high if high is not None else np.zeros(v.shape, bool)
        checks[name] = not bool(np.any(out_low | out_high))
        for i in np.flatnonzero(out_low):
            bad.append(f"{name}: leg {i + 1} {what} {v[i]:.4g} {unit} below {low:g} {unit}")
        for i in np.flatnonzero(out_high):
            bad.append(f"{name}: leg {i + 1} {what} {v[i]:.4g} {unit} above {high:g} {unit}")

    per_leg("stroke", ik["leg_length"], p.L_min, p.L_max, "m", "length")
    angles = np.maximum(ik["base_angle"], ik["ring_angle"])
    per_leg("cone", angles, None, p.cone, "rad", "joint angle")
    det = m.conditioning(q)["det_ratio"]
    checks["singularity"] = bool(det >= p.singularity_margin)
    if not checks["singularity"]:
        bad.append(f"singularity: det(A)/det(A at home) {det:.4g} below singularity_margin {p.singularity_margin:g}")
    if alpha_dot is not None:
        per_leg("speed", np.abs(alpha_dot), None, p.alpha_dot_max, "rad/s", "|alpha_dot|")
    if tau is not None:
        per_leg("torque", np.abs(tau), None, p.tau_max, "N m", "|tau|")
    if interface is not None:
        for k, unit in (("axial", "N"), ("lateral", "N"), ("bending", "N m"), ("torsion", "N m")):
            limit, v = getattr(p, f"{k}_max"), abs(float(interface[k]))
            checks[k] = bool(v <= limit)
            if not checks[k]:
                bad.append(f"{k}: {v:.4g} {unit} above {k}_max {limit:g} {unit}")
    return checks, bad


def _report_limits(name: str, bad: list[str]) -> None:
    for line in bad:
        _err(f"model {name}: outside the limits: {line}")


def cmd_model_ik(args) -> int:
    m = _model(args)
    ik = m.ik(args.pose)
    checks, bad = _limit_checks(m, args.pose)
    _print_json({
        "pose": args.pose, "alpha": ik["alpha"], "leg_length": ik["leg_length"],
        "leg_direction": ik["leg_direction"], "base_angle": ik["base_angle"], "ring_angle": ik["ring_angle"],
        "within_limits": checks, "conditioning": m.conditioning(args.pose),
    })
    _report_limits("ik", bad)
    return EXIT_OK


def cmd_model_fk(args) -> int:
    import models
    m = _model(args)
    try:
        q = m.fk(args.alpha, args.guess)
    except models.KinematicsError as exc:
        raise CLIError(f"--alpha: {exc}") from None
    checks, bad = _limit_checks(m, q)
    _print_json({"alpha": args.alpha, "pose": q, "leg_length": m.ik(q)["leg_length"], "within_limits": checks})
    _report_limits("fk", bad)
    return EXIT_OK


def _payload_arg(text: str | None):
    import models
    if text is None:
        return None, None
    src = text
    if not text.lstrip().startswith("{"):
        try:
            src = Path(text).read_text()
        except (OSError, UnicodeDecodeError) as exc:
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            raise CLIError(f"--payload: {text!r} is neither a JSON object nor a readable file ({why})") from None
    try:
        obj = json.loads(src, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(f"{c} is not a number")))
    except (ValueError, RecursionError) as exc:
        raise CLIError(f"--payload: not valid JSON ({exc})") from None
    try:
        return obj, models.payload_from_request(obj, "--payload")
    except models.ParameterError as exc:
        raise CLIError(str(exc)) from None


def cmd_model_dynamics(args) -> int:
    import numpy as np
    obj, payload = _payload_arg(args.payload)
    m = _model(args, payload)
    q, w, wd, W = (np.asarray(v, float) for v in (args.pose, args.velocity, args.acceleration, args.wrench))
    alpha, alpha_dot, alpha_ddot = m.alpha_state(q, w, wd)
    tau = m.inverse_dynamics_pose(q, w, wd, W)
    loads = m.interface_loads(q, w, wd)
    checks, bad = _limit_checks(m, q, alpha_dot=alpha_dot, tau=tau, interface=loads)
    _print_json({
        "pose": q, "velocity": w, "acceleration": wd, "wrench": W, "payload": obj,
        "alpha": alpha, "alpha_dot": alpha_dot, "alpha_ddot": alpha_ddot, "tau": tau,
        "M": m.mass_matrix(q), "interface_load": loads, "within_limits": checks,
    })
    _report_limits("dynamics", bad)
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# serve
# --------------------------------------------------------------------------------------------
def add_serve(sub) -> None:
    st = _service_settings()
    p = _command(sub, "serve", "run a planner service on Zenoh (GET <prefix>/plan, <prefix>/info)",
                 "Serve plans over Zenoh (service.serve.main). The embedded default needs no router "
                 f"and no file: a peer listening on {st['zenoh']['default_listen']}, prefix "
                 f"{st['zenoh']['prefix']}, one worker per core, a queue of {st['pool']['queue']}. A TCP "
                 "address already in use is refused before the service starts (exit 2).")
    _zenoh_options(p, listen=True)
    p.add_argument("--workers", type=_positive_int, metavar="N",
                   help=f"solver worker processes (default: the number of cores, {os.cpu_count()} here)")
    p.add_argument("--queue", type=_int_at_least(0), metavar="N",
                   help="requests that may wait for a worker; one more gets an immediate 'busy' "
                        f"(default {st['pool']['queue']}, service/settings.toml pool.queue)")
    p.set_defaults(func=cmd_serve)


_PORT_MAX = 65535


def _tcp_address(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a tcp/ or tls/ endpoint (TCP underneath), None for another protocol.

    Raises
    ------
    CLIError
        A tcp/ or tls/ endpoint without a valid HOST:PORT.
    """
    proto, sep, rest = endpoint.partition("/")
    if not sep or proto not in ("tcp", "tls"):
        return None
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    host, sep, port = addr.rpartition(":")
    if not sep or not host or not port.isdigit() or int(port) > _PORT_MAX:
        raise CLIError(f"--listen {endpoint}: not an endpoint {proto}/HOST:PORT (PORT 0-{_PORT_MAX})")
    return host.strip("[]"), int(port)


def _check_listen_free(endpoints: Sequence[str]) -> None:
    """Refuse, before the service starts, a TCP endpoint to listen on whose address is taken."""
    for e in endpoints:
        addr = _tcp_address(e)
        if addr is None or addr[1] == 0:
            continue
        try:
            infos = socket.getaddrinfo(addr[0] or None, addr[1], type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
        except socket.gaierror as exc:
            raise CLIError(f"--listen {e}: cannot resolve {addr[0]!r} ({exc.strerror})") from None
        family, kind, proto, _, sockaddr = infos[0]
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Zenoh: TIME_WAIT is no conflict
            try:
                s.bind(sockaddr)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise CLIError(f"cannot listen on {e}: the address is already in use (another planner "
                                   f"or Zenoh router?); choose another with --listen tcp/HOST:PORT") from None
                raise CLIError(f"cannot listen on {e}: {exc.strerror or exc}; choose another with --listen") from None


def cmd_serve(args) -> int:
    import zenoh
    from service import serve

    listen = list(args.listen)
    if not listen and not args.connect and not args.config and args.mode != "client":
        listen_check = [_service_settings()["zenoh"]["default_listen"]]  # what the service will listen on
    else:
        listen_check = listen
    _check_listen_free(listen_check)
    try:
        rc = serve.main(mode=args.mode, listen=listen or None, connect=list(args.connect) or None,
                        prefix=args.prefix, workers=args.workers, queue=args.queue, config=args.config)
    except zenoh.ZError as exc:  # Zenoh refused the configuration or could not open
        raise CLIError(f"cannot start the service: {_short(exc)} (check --listen, --connect, --mode, "
                       "--config)") from None
    except serve.ServeError as exc:  # Zenoh could not open: the message names the endpoint
        raise CLIError(f"{exc} (change the address with --listen, the peers with --connect)") from None
    except ValueError as exc:  # flags that do not make a session (e.g. a client that listens)
        raise CLIError(str(exc)) from None
    return int(rc or 0)


# --------------------------------------------------------------------------------------------
# bench
# --------------------------------------------------------------------------------------------
_BENCH_SECTIONS = (("models", "models.bench"), ("planner", "planner.bench"), ("service", "service.bench"))


def add_bench(sub) -> None:
    p = _command(sub, "bench", "benchmarks of the model, the planner and the service",
                 "Run the benchmarks of models/bench.py, planner/bench.py and service/bench.py and "
                 "print their tables (times in s or ms as each column says). A section whose module "
                 "is not available is named, never estimated; exit 4 if any selected section did not run.")
    p.add_argument("--quick", action="store_true", help="fewer repetitions and sizes (a smoke run)")
    p.add_argument("--only", choices=("models", "planner", "service"), action="append", default=None,
                   help="run only this section (repeatable)")
    p.add_argument("--json", metavar="FILE", dest="json_file", help="also save the tables as JSON")
    p.set_defaults(func=cmd_bench)


def format_bench_table(table: Mapping[str, Any]) -> str:
    """A bench table {title, columns, rows, notes} as aligned text."""
    cols = [str(c) for c in table.get("columns", [])]

    def cell(v):
        if isinstance(v, float):
            if not math.isfinite(v) or v == 0:
                return str(v)
            a = abs(v)
            if 1e3 <= a < 1e9:
                return f"{v:.0f}"  # whole units, no exponent, for times in us and the like
            return f"{v:.4g}" if a >= 1e-3 else f"{v:.3e}"
        return "-" if v is None else str(v)

    rows = [[cell(v) for v in r] for r in table.get("rows", [])]
    widths = [max([len(c)] + [len(r[i]) for r in rows if i < len(r)]) for i, c in enumerate(cols)]
    lines = [str(table.get("title", "")), "  ".join(c.ljust(w) for c, w in zip(cols, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.rjust(w) if i else v.ljust(w) for i, (v, w) in enumerate(zip(r, widths))) for r in rows]
    if table.get("notes"):
        lines.append(str(table["notes"]))
    return "\n".join(lines)


def cmd_bench(args) -> int:
    import importlib
    selected = args.only or [name for name, _ in _BENCH_SECTIONS]
    tables: list[dict] = []
    unavailable: list[str] = []
    for name, module in _BENCH_SECTIONS:
        if name not in selected:
            continue
        try:
            run = importlib.import_module(module).run
        except (ImportError, AttributeError) as exc:
            unavailable.append(name)
            _err(f"bench: section {name} unavailable ({module}: {exc}); no figures for it")
            continue
        _err(f"bench: running {name}{' (quick)' if args.quick else ''} ...")
        try:
            got = run(quick=args.quick)
        except Exception as exc:  # noqa: BLE001 - one section failing does not hide the others
            unavailable.append(name)
            _err(f"bench: section {name} failed: {type(exc).__name__}: {exc}")
            continue
        for t in got:
            t = {**t, "section": name}
            tables.append(t)
            _out(format_bench_table(t))
            _out()
    if args.json_file:
        try:
            Path(args.json_file).write_text(json.dumps({"tables": tables, "unavailable": unavailable},
                                                       indent=1, default=_jsonable) + "\n")
        except OSError as exc:
            raise CLIError(f"--json {args.json_file!r}: {exc.strerror or exc}") from None
        _err(f"bench: tables written to {args.json_file}")
    return EXIT_ERROR if unavailable else EXIT_OK


# --------------------------------------------------------------------------------------------
# Parser and entry point
# --------------------------------------------------------------------------------------------
def _command(sub, name: str, help: str, description: str) -> argparse.ArgumentParser:
    return sub.add_parser(name, help=help, description=description, formatter_class=_Formatter,
                          epilog=EXIT_CODES_HELP)


_COMMANDS = (add_plan, add_batch, add_envelope, add_boundary, add_montecarlo, add_check, add_model, add_serve,
             add_query, add_fly, add_bench)


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of every command."""
    top = argparse.ArgumentParser(
        prog="dockplan", formatter_class=_Formatter,
        description="Minimum-torque capture, alignment and retraction plans for the 6-RUPU "
                    "docking manipulator (CasADi + Ipopt), offline or as a Zenoh service.",
        epilog=EXIT_CODES_HELP)
    top.add_argument("-v", "--verbose", action="count", default=0, help="more log output on stderr (-vv: debug)")
    top.add_argument("--model-file", metavar="FILE", dest="g_model_file",
                     help="parameter file for every command that uses the model (also accepted after the command)")
    top.add_argument("--set", metavar="NAME=VALUE", dest="g_set", action="append", type=_setting, default=[],
                     help="parameter override, SI / rad, value as JSON, repeatable (also accepted after "
                          "the command, where it wins)")
    sub = top.add_subparsers(dest="command", metavar="COMMAND")
    for add in _COMMANDS:
        add(sub)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (see the module docstring)."""
    parser = build_parser()
    argv = _join_negative_values(list(sys.argv[1:] if argv is None else argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_INVALID
    logging.basicConfig(level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)],
                        format="%(levelname)s %(name)s: %(message)s")
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_INVALID
    name = args.command + (f" {args.model_command}" if getattr(args, "model_command", None) else "")
    if args.command in ("serve", "bench") and (args.g_set or args.g_model_file):
        _err(f"dockplan {name}: error: --set and --model-file do not apply to {args.command} "
             f"(a request's 'model' field sets the parameters of its plan)")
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
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
