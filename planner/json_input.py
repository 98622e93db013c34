"""JSON input: text decoded strictly, and a request checked as plain data before the schema.

:func:`strict_loads` parses JSON text so that a number no float can hold (NaN, Infinity, 1e400, an
integer beyond the float range or past Python's 4300-digit conversion limit) becomes a
placeholder whose field :func:`check_plain` names, and refuses nesting deeper than the limit by
a scan before the (recursive) decoder runs. :func:`check_plain` refuses, without recursion, what
the JSON Schema cannot check safely: numbers that are no finite float, keys that are not
strings, nesting, strings, arrays and objects beyond :func:`size_limits` (the request schema's
``x-limits``, each with its reasoning). Both raise :class:`planner.errors.InvalidRequest` with
the dotted path of the value. :func:`read_json` reads a JSON file's text (cases, replies,
studies) refusing NaN and Infinity, with ``ValueError``.
"""
from __future__ import annotations

import functools
import json
import math
import numbers
import re
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .errors import InvalidRequest

__all__ = ["SCHEMA_FILE", "size_limits", "strict_loads", "check_plain", "join_path", "read_json", "finite_number"]

SCHEMA_FILE = Path(__file__).with_name("request.schema.json")


@functools.cache
def size_limits() -> dict[str, int]:
    """The size limits of a request (the schema's ``x-limits``, each with its reasoning there):
    ``max_depth`` (containers nested), ``max_string`` (characters of a string or key),
    ``max_items`` (of an array), ``max_keys`` (of an object)."""
    raw = json.loads(SCHEMA_FILE.read_text())["x-limits"]
    return {k: int(v["value"]) for k, v in raw.items() if isinstance(v, dict)}


class _BadNumber:
    """Placeholder for a number of the JSON text that is no finite float (NaN, Infinity, 1e400,
    an integer beyond the float range or too long to convert), so that its field can be named."""

    def __init__(self, text: str, why: str):
        self.text = text
        self.why = why


def _parse_constant(text: str) -> _BadNumber:
    return _BadNumber(text, f"{text} is not a number JSON allows (numbers must be finite)")


def _parse_float(text: str) -> float | _BadNumber:
    v = float(text)
    return v if math.isfinite(v) else _BadNumber(text, f"{_short(text)} is beyond the float range "
                                                       f"(numbers must be finite)")


# Digits of the largest float (1.8e308): a longer integer literal is beyond the float range, and
# is never converted (Python refuses int-from-text past 4300 digits).
_INT_DIGITS_MAX = 309


def _parse_int(text: str) -> int | _BadNumber:
    digits = len(text.lstrip("-"))
    if digits <= _INT_DIGITS_MAX:
        v = int(text)
        if _float_ok(v):
            return v
    return _BadNumber(text, f"an integer of {digits} digits is beyond the float range (numbers must be finite)")


def _float_ok(v: Any) -> bool:
    """Whether the number ``v`` converts to a finite float."""
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def finite_number(v: Any) -> bool:
    """Whether ``v`` is a number (not a bool) that is a finite float (an integer within the float
    range): what a file's number must be wherever the planner reads one."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and _float_ok(v)


def _short(text: str) -> str:
    return text if len(text) <= 24 else f"{text[:20]}..."


def join_path(path: str, key: Any) -> str:
    """``path`` extended by an index (``a[0]``) or a key (``a.b``); a key a dotted path cannot
    spell (empty, or with ``.``, ``[`` or ``]`` in it) leaves the path at its object."""
    if isinstance(key, int) and not isinstance(key, bool):
        return f"{path}[{key}]"
    if not isinstance(key, str) or not key or any(c in key for c in ".[]"):
        return path
    return f"{path}.{key}" if path else key


def check_plain(value: Any) -> None:
    """Refuse what the schema cannot check safely, naming the path: a number that is not a
    finite float (or an integer beyond the float range), a key that is not a string, nesting,
    strings, arrays and objects beyond :func:`limits`. Iterative: any depth, even a cycle, is
    refused without recursion.

    Raises
    ------
    InvalidRequest
        ``field`` the dotted path of the offending value (None for the request itself).
    """
    lim = size_limits()
    stack: list[tuple[Any, str, int]] = [(value, "", 0)]
    while stack:
        v, path, depth = stack.pop()
        field = path or None
        if isinstance(v, _BadNumber):
            raise InvalidRequest(v.why, field)
        if isinstance(v, bool) or v is None:
            continue
        if isinstance(v, numbers.Number):
            if not isinstance(v, numbers.Real):
                raise InvalidRequest(f"must be a real number, got {type(v).__name__}", field)
            if not _float_ok(v):
                raise InvalidRequest("must be finite" if not isinstance(v, numbers.Integral) else
                                     f"an integer of about {int(int(v).bit_length() * math.log10(2)) + 1} digits "
                                     f"is beyond the float range (numbers must be finite)", field)
        elif isinstance(v, str):
            if len(v) > lim["max_string"]:
                raise InvalidRequest(f"a string of {len(v)} characters exceeds the limit of {lim['max_string']}",
                                     field)
        elif isinstance(v, (Mapping, list, tuple)):
            if depth >= lim["max_depth"]:
                raise InvalidRequest(f"nested more than {lim['max_depth']} levels deep", field)
            if isinstance(v, Mapping):
                if len(v) > lim["max_keys"]:
                    raise InvalidRequest(f"an object of {len(v)} fields exceeds the limit of {lim['max_keys']}",
                                         field)
                for k in v:
                    if not isinstance(k, str):
                        raise InvalidRequest(f"field names must be strings, got {type(k).__name__}", field)
                    if len(k) > lim["max_string"]:
                        raise InvalidRequest(f"a field name of {len(k)} characters exceeds the limit of "
                                             f"{lim['max_string']}", field)
                stack.extend((x, join_path(path, k), depth + 1) for k, x in v.items())
            else:
                if len(v) > lim["max_items"]:
                    raise InvalidRequest(f"an array of {len(v)} items exceeds the limit of {lim['max_items']}", field)
                stack.extend((x, join_path(path, i), depth + 1) for i, x in enumerate(v))
        elif isinstance(v, np.ndarray):
            raise InvalidRequest("must be plain data (lists, not numpy arrays)", field)


_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{},:]')


def _check_depth(text: str) -> None:
    """Refuse JSON text nested deeper than ``max_depth``, naming the path of the first container
    too deep, before the decoder (which recurses, and fails at a depth that depends on the
    caller's stack) sees it. Invalid JSON is left to the decoder."""
    most = size_limits()["max_depth"]
    if text.count("[") + text.count("{") <= most or not text.lstrip().startswith("{"):
        return  # shallow, or no object (refused as such; a path has to start at a field)
    stack: list[list[Any]] = []  # per open container: [is_object, key or index, expecting a key]
    for m in _TOKEN.finditer(text):
        tok = m.group()
        if tok in "[{":
            if len(stack) >= most:
                path = ""
                for _, key, _ in stack:
                    path = join_path(path, key)
                raise InvalidRequest(f"nested more than {most} levels deep", path or None)
            stack.append([tok == "{", 0 if tok == "[" else None, tok == "{"])
        elif tok in "]}":
            if not stack:
                return
            stack.pop()
        elif tok == ",":
            if stack:
                top = stack[-1]
                if top[0]:
                    top[2] = True
                else:
                    top[1] += 1
        elif tok == ":":
            if stack:
                stack[-1][2] = False
        elif stack and stack[-1][0] and stack[-1][2]:  # a key
            try:
                stack[-1][1] = json.loads(tok)
            except ValueError:
                return




def strict_loads(text: str) -> Any:
    """The JSON value of ``text``; numbers no float can hold become placeholders (named by
    :func:`check_plain`).

    Raises
    ------
    InvalidRequest
        Not JSON, nested deeper than ``max_depth`` (the path named), or a bare number that is
        no finite float (field None).
    """
    _check_depth(text)
    try:
        obj = json.loads(text, parse_constant=_parse_constant, parse_float=_parse_float, parse_int=_parse_int)
    except json.JSONDecodeError as exc:
        raise InvalidRequest(f"request is not valid JSON: {exc}", None) from None
    except RecursionError:
        raise InvalidRequest(f"request is nested too deeply (at most {size_limits()['max_depth']} levels)", None) from None
    except ValueError as exc:  # any other refusal of the decoder
        raise InvalidRequest(f"request is not valid JSON: {exc}", None) from None
    if isinstance(obj, _BadNumber):
        raise InvalidRequest(obj.why, None)
    return obj


def read_json(text: str | bytes) -> Any:
    """``json.loads`` refusing NaN and Infinity (as JSON itself does).

    Raises
    ------
    ValueError
        Not JSON, a NaN/Infinity token, or nested deeper than the decoder goes.
    """
    def refuse(token: str) -> Any:
        raise ValueError(f"{token} is not a JSON number")
    try:
        return json.loads(text, parse_constant=refuse)
    except RecursionError:
        raise ValueError("nested too deeply for a JSON decoder") from None
