"""The benchmark report: run benchmark sections by name and collect their tables.

A section is a module with ``run(quick=False) -> list of tables`` (``{title, columns, rows, notes}``:
``models.bench``, ``planner.bench``, ``service.bench``), named by the caller. A section that cannot be imported or
fails is reported as such, never estimated; :func:`planner.reports.text.format_bench_table` prints a table.
"""
from __future__ import annotations

import dataclasses
import importlib
import json
from typing import Any, Callable, Iterable, Mapping

__all__ = ["BenchReport", "run_sections", "report_sections"]


@dataclasses.dataclass(frozen=True)
class BenchReport:
    """What a run of sections gave: ``tables`` (each with its ``section``), the sections ``unavailable`` (not
    importable, or failed) and one ``notes`` line per such section."""

    tables: list[dict[str, Any]]
    unavailable: list[str]
    notes: list[str]

    def to_dict(self) -> dict[str, Any]:
        """``{"tables", "unavailable"}`` (the saved JSON)."""
        return {"tables": self.tables, "unavailable": self.unavailable}


def run_sections(sections: Mapping[str, str], names: Iterable[str] | None = None, *, quick: bool = False,
                 on_start: Callable[[str], None] | None = None,
                 on_tables: Callable[[list[dict[str, Any]]], None] | None = None) -> BenchReport:
    """Run the sections ``names`` (default all) of ``sections`` (name -> module) in that mapping's order.

    ``on_start(name)`` is called before a section runs, ``on_tables(tables)`` with its tables as it ends (so that a
    caller prints them as they come); one section failing does not stop the others.
    """
    wanted = set(sections if names is None else names)
    tables: list[dict[str, Any]] = []
    unavailable: list[str] = []
    notes: list[str] = []
    for name, module in sections.items():
        if name not in wanted:
            continue
        try:
            run = importlib.import_module(module).run
        except (ImportError, AttributeError) as exc:
            unavailable.append(name)
            notes.append(f"section {name} unavailable ({module}: {exc}); no figures for it")
            continue
        if on_start is not None:
            on_start(name)
        try:
            got = [{**t, "section": name} for t in run(quick=quick)]
        except Exception as exc:  # noqa: BLE001 - one section failing does not hide the others
            unavailable.append(name)
            notes.append(f"section {name} failed: {type(exc).__name__}: {exc}")
            continue
        tables += got
        if on_tables is not None:
            on_tables(got)
    return BenchReport(tables=tables, unavailable=unavailable, notes=notes)


def report_sections(sections: Mapping[str, str], names: Iterable[str] | None = None, *, quick: bool = False,
                    json_file: str | None = None, say: Callable[[str], None] = print,
                    show: Callable[[str], None] = print) -> BenchReport:
    """:func:`run_sections` as ``cli.py bench`` runs it: ``say`` (stderr) names each section as it starts and
    each note, ``show`` (stdout) prints each section's tables as they come
    (:func:`planner.reports.text.format_bench_table`); with ``json_file`` the tables are also written there as
    JSON (an OSError when it cannot be written, after the run)."""
    from .text import format_bench_table, jsonable

    done = run_sections(sections, names, quick=quick, on_start=lambda name: say(
        f"bench: running {name}{' (quick)' * quick} ..."), on_tables=lambda tables: show(
        "".join(format_bench_table(t) + "\n\n" for t in tables).rstrip("\n") + "\n"))
    for note in done.notes:
        say(f"bench: {note}")
    if json_file:
        with open(json_file, "w") as f:
            f.write(json.dumps(done.to_dict(), indent=1, default=jsonable) + "\n")
        say(f"bench: tables written to {json_file}")
    return done
