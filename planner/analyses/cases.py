"""Cases of a batch: reading a CASES file or one request, the command line's request overrides,
writing CASES.

A CASES file is a JSON-lines file (one request per line) or a folder of ``*.json`` request
files. :func:`load_cases` reads it into :class:`Case` objects with unique, file-safe names
(the result of a case is ``<name>.json``); :func:`read_request` reads one request (a file,
stdin, or the embedded default); :func:`load_overrides` makes the command line's
``--set``/``--model-file``/``--timeout``/``--intervals``/``--method`` into request overrides and
:func:`merge_overrides` applies them to a request, and
:func:`write_cases` writes requests as a CASES file (the envelope sweep's output).
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, Iterable, Mapping

from ..json_input import read_json

if TYPE_CHECKING:  # numpy and the parameters are loaded by the functions that need them
    from models import Params

__all__ = ["Case", "load_cases", "read_request", "load_overrides", "merge_overrides", "prepare_request", "write_cases",
           "RESERVED_NAMES", "STDIN"]

STDIN = "-"
"""The request source that means standard input."""

_SAFE = re.compile(r"[^A-Za-z0-9._-]+")
# Longest case name used as a file name (the rest of a long id is cut; uniqueness is kept by
# a numeric suffix). 100 characters stays well inside every file system's 255-byte limit.
_MAX_NAME = 100
# Names a case may not take in its results folder: "summary" (summary.csv's stem).
RESERVED_NAMES = frozenset({"summary"})


@dataclasses.dataclass(frozen=True)
class Case:
    """One request of a batch.

    Attributes
    ----------
    name : str
        Unique, file-safe name; the result file is ``<name>.json``.
    source : str
        Where it came from (``file:line`` or the request file).
    text : str
        The request as read (raw JSON text).
    request : dict or None
        The parsed JSON object, or None when the text is not a JSON object (the planner's own
        parser then names the problem).
    """

    name: str
    source: str
    text: str
    request: dict | None


def _case_from_text(text: str, source: str, fallback: str, used: set[str]) -> Case:
    try:
        obj = read_json(text)
        request = obj if isinstance(obj, dict) else None
    except (ValueError, RecursionError):
        request = None
    rid = request.get("id") if request is not None else None
    base = _SAFE.sub("_", rid).strip("._")[:_MAX_NAME] if isinstance(rid, str) else ""
    base = base or fallback
    name, k = base, 1
    while name.lower() in used or name.lower() in RESERVED_NAMES:
        k += 1
        name = f"{base}-{k}"
    used.add(name.lower())
    return Case(name=name, source=source, text=text, request=request)


def load_cases(path: str | os.PathLike) -> list[Case]:
    """Read CASES: a JSON-lines file (blank lines skipped) or a folder of ``*.json`` files.

    Every non-blank line (every file) becomes a case, even when it is not valid JSON: the
    batch then records the planner's refusal for it rather than dropping it silently.
    Names come from the request's ``id`` (made file-safe and unique), else ``line-<n>`` or
    the file's stem.

    Raises
    ------
    FileNotFoundError, ValueError
        When CASES does not exist or holds no case.
    """
    p = Path(path)
    used: set[str] = set()
    cases: list[Case] = []
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() == ".json" and f.is_file())
        for f in files:
            cases.append(_case_from_text(f.read_text(encoding="utf-8", errors="replace"), str(f),
                                         _SAFE.sub("_", f.stem) or "case", used))
    elif p.is_file():
        with p.open(encoding="utf-8", errors="replace") as fh:
            for n, line in enumerate(fh, start=1):
                if not line.strip():
                    continue
                cases.append(_case_from_text(line.strip(), f"{p}:{n}", f"line-{n:04d}", used))
    else:
        raise FileNotFoundError(f"CASES {str(p)!r}: no such file or folder")
    if not cases:
        raise ValueError(f"CASES {str(p)!r} holds no request (a JSON-lines file or a folder of *.json)")
    return cases


def read_request(source: str | os.PathLike | None, stdin: BinaryIO | None = None) -> dict[str, Any]:
    """The request object of a file, of standard input (``source`` ``"-"``: ``stdin``, default
    ``sys.stdin``'s bytes) or the embedded default (``source`` None: :func:`planner.default_request`).

    The request is checked as JSON of the request's sizes (:func:`planner.request.loads`), not
    validated: the planner names a bad field in its reply.

    Raises
    ------
    ValueError
        One line naming the input: it cannot be read, it is refused (its field named), or it is
        no JSON request at all (whatever the bytes hold: never another exception).
    """
    from ..contact import default_request
    from ..errors import InvalidRequest
    from ..request import loads

    if source is None:
        return default_request()
    where = "(stdin)" if source == STDIN else repr(str(source))
    try:
        data = (stdin or sys.stdin.buffer).read() if source == STDIN else Path(source).read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read the request {where}: {exc.strerror or exc}") from None
    try:
        return loads(data)
    except InvalidRequest as exc:
        field = f" [field {exc.field}]" if exc.field else ""
        raise ValueError(f"the request {where} is refused{field}: {exc.message}") from None
    except (ValueError, TypeError, RecursionError, MemoryError) as exc:  # whatever a file holds: not a traceback
        raise ValueError(f"the request {where} is not a readable JSON request ({type(exc).__name__}: "
                         f"{exc})") from None


def load_overrides(model_file: str | os.PathLike | None = None, sets: Mapping[str, Any] | None = None, *,
                   timeout: float | None = None, grid: Mapping[str, Any] | None = None) -> tuple[Params, dict[str, Any]]:
    """The parameters a command plans with, and its request overrides (the keywords of :func:`merge_overrides`).

    ``model_file`` (a parameter file, default models/default.toml) is read and ``sets`` (overrides by name)
    applied on it; ``model_base`` is what the file changes from the default, ``model`` the ``sets``.

    Returns
    -------
    (models.Params, dict)
        The parameters; ``{"model", "model_base", "timeout", "grid"}``.

    Raises
    ------
    ValueError
        The file does not exist or is refused (named, with the parameter at fault), or an override is refused.
    """
    import models

    if model_file is not None and not Path(model_file).exists():
        raise ValueError(f"the parameter file {str(model_file)!r}: no such file")
    try:
        base = models.load(model_file) if model_file is not None else models.default()
    except (OSError, models.ParameterError) as exc:
        raise ValueError(f"the parameter file {str(model_file)!r}: {exc}") from None
    sets = dict(sets or {})
    try:
        params = base.replace(sets)
    except models.ParameterError as exc:
        raise ValueError(f"the override {exc}") from None
    default = models.default().to_dict()
    return params, {"model": sets, "model_base": {k: v for k, v in base.to_dict().items() if default.get(k) != v},
                    "timeout": timeout, "grid": dict(grid or {})}


def merge_overrides(request: Mapping[str, Any], *, model: Mapping[str, Any] | None = None,
                    model_base: Mapping[str, Any] | None = None, timeout: float | None = None,
                    grid: Mapping[str, Any] | None = None) -> dict:
    """A copy of ``request`` with command-line overrides applied (the command line wins).

    ``model_base`` (the values of another parameter file that differ from the default) goes
    under the request's own ``model`` overrides, ``model`` (``--set``) over them; ``timeout``
    [s] replaces the request's; ``grid`` entries replace the request's grid entries.
    A field of the wrong type in the request is left as it is, for the planner to refuse.
    """
    req = dict(request)
    if model or model_base:
        own = req.get("model", {})
        if isinstance(own, Mapping):
            req["model"] = {**(model_base or {}), **own, **(model or {})}
    if timeout is not None:
        req["timeout"] = timeout
    if grid:
        own = req.get("grid", {})
        if isinstance(own, Mapping):
            req["grid"] = {**own, **grid}
    return req


def prepare_request(case: Case, model: Mapping[str, Any] | None = None,
                    timeout: float | None = None, grid: Mapping[str, Any] | None = None,
                    model_base: Mapping[str, Any] | None = None) -> dict | str:
    """The request to plan: the case's object with :func:`merge_overrides` applied, or its raw
    text when it is not a JSON object (so that the planner's parser names the problem)."""
    if case.request is None:
        return case.text
    return merge_overrides(case.request, model=model, model_base=model_base, timeout=timeout, grid=grid)


def write_cases(requests: Iterable[Mapping[str, Any]], path: str | os.PathLike) -> Path:
    """Write requests as a JSON-lines CASES file (one compact JSON object per line).

    Raises
    ------
    ValueError
        A request holds NaN or Infinity (not JSON).
    """
    p = Path(path)
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".part")
    try:
        with tmp.open("w", encoding="utf-8") as fh:
            for r in requests:
                fh.write(json.dumps(r, separators=(",", ":"), allow_nan=False) + "\n")
    except ValueError:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, p)
    return p
