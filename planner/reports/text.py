"""Plain data as text for people: readable JSON, the benchmarks' tables, and a clean stdout.

:func:`pretty_json` writes JSON with one object member per line and number vectors on one line
(matrices one row per line): readable, and still plain JSON for ``jq`` or ``json.loads``.
:func:`format_bench_table` aligns a benchmark table ``{title, columns, rows, notes}`` (what
``models.bench``, ``planner.bench`` and ``service.bench`` return). :func:`native_stdout_to_stderr`
keeps what native code (Ipopt, CasADi, a compiler) prints off standard output, so that a
program's stdout carries its own text only (a summary, or JSON for a pipe). :func:`plural`
counts in words ("1 case", "2 cases").
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import sys
from typing import Any, Iterator, Mapping

import numpy as np

__all__ = ["pretty_json", "format_bench_table", "jsonable", "native_stdout_to_stderr", "plural"]

# Magnitudes printed as whole numbers in a bench table (times in us and the like): below the
# upper one a float has no exponent and at least four significant digits.
_WHOLE = (1e3, 1e9)
_SMALL = 1e-3  # below this a bench figure is printed in exponent form


def plural(n: int, noun: str, nouns: str | None = None) -> str:
    """``"1 case"``, ``"2 cases"``: a count with its noun (``nouns``: an irregular plural)."""
    return f"{n} {noun if n == 1 else (nouns or noun + 's')}"


def jsonable(x: Any) -> Any:
    """``default=`` of :func:`json.dumps` for numpy arrays and scalars (lists and Python numbers).

    Raises
    ------
    TypeError
        Anything else (as json itself).
    """
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serializable: {type(x).__name__}")


def pretty_json(obj: Any, indent: str = "") -> str:
    """``obj`` (plain data, numpy arrays allowed) as JSON: one object member per line, a list of
    numbers on one line, a list of lists one row per line."""
    obj = json.loads(json.dumps(obj, default=jsonable))
    inner = indent + "  "
    if isinstance(obj, dict) and obj:
        items = [f"{inner}{json.dumps(k)}: {pretty_json(v, inner)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + indent + "}"
    if isinstance(obj, list) and obj and all(isinstance(r, list) for r in obj):
        rows = [inner + json.dumps(r) for r in obj]
        return "[\n" + ",\n".join(rows) + "\n" + indent + "]"
    return json.dumps(obj)


def _cell(v: Any) -> str:
    if isinstance(v, float):
        if not math.isfinite(v) or v == 0:
            return str(v)
        a = abs(v)
        if _WHOLE[0] <= a < _WHOLE[1]:
            return f"{v:.0f}"
        return f"{v:.4g}" if a >= _SMALL else f"{v:.3e}"
    return "-" if v is None else str(v)


def format_bench_table(table: Mapping[str, Any]) -> str:
    """A bench table ``{title, columns, rows, notes}`` as aligned text: the title, the header,
    a rule, one line per row (the first column left-aligned, the others right), the notes."""
    cols = [str(c) for c in table.get("columns", [])]
    rows = [[_cell(v) for v in r] for r in table.get("rows", [])]
    widths = [max([len(c)] + [len(r[i]) for r in rows if i < len(r)]) for i, c in enumerate(cols)]
    lines = [str(table.get("title", "")), "  ".join(c.ljust(w) for c, w in zip(cols, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.rjust(w) if i else v.ljust(w) for i, (v, w) in enumerate(zip(r, widths))) for r in rows]
    if table.get("notes"):
        lines.append(str(table["notes"]))
    return "\n".join(lines)


@contextlib.contextmanager
def native_stdout_to_stderr() -> Iterator[None]:
    """Within the block, what is written to file descriptor 1 (native code's prints) goes to stderr; Python's
    ``sys.stdout`` is flushed before and after. Without a real descriptor 1 (embedded use) nothing changes."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):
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
