"""The command line's option values parsed: lists of numbers, JSON values, ``name=value`` parameter overrides.

Each parser raises ValueError with a message naming what was expected (``cli.py`` turns it into a usage error of
the option, exit 2).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

__all__ = ["numbers", "json_value", "setting"]


def numbers(text: str, what: str, n: int | None = None, low: float = -math.inf) -> list[float]:
    """Comma-separated finite numbers (``n`` of them when given, each >= ``low``)."""
    out = []
    for s in (s.strip() for s in text.split(",")):
        try:
            out.append(float(s))
        except ValueError:
            raise ValueError(f"{s!r} is not a number (expected {what})") from None
        if not math.isfinite(out[-1]):
            raise ValueError(f"{s!r} is not a finite number (expected {what})")
    if n is not None and len(out) != n:
        raise ValueError(f"expected {what}; got {len(out)} in {text!r}")
    if min(out) < low:
        raise ValueError(f"values must be >= {low:g} (a magnitude), got {out}")
    return out


def json_value(text: str, from_file: bool = False) -> Any:
    """A JSON value (no NaN); ``from_file``: or the JSON of the file named."""
    try:
        src = Path(text).read_text() if from_file and not text.lstrip().startswith("{") else text
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise ValueError(f"{text!r} is neither a JSON object nor a readable file ({why})") from None
    try:
        return json.loads(src, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(f"{c} is not a number")))
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"not valid JSON ({exc})") from None


def setting(text: str) -> tuple[str, Any]:
    """``name=value`` (the value JSON): a parameter override of ``--set``."""
    name, sep, value = (s.strip() for s in text.partition("="))
    if not sep or not name:
        raise ValueError(f"expected name=value (e.g. tau_max=5 or g=[0,0,-9.81]), got {text!r}")
    try:
        return name, json_value(value)
    except ValueError:
        raise ValueError(f"the value of {name!r} must be a JSON number or list, got {value!r}") from None
