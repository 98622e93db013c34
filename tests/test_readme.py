"""The README cannot drift: every command it shows with its output is run and compared.

* Every ``console`` block: each ``$ python3 cli.py ...`` line is run through the CLI's runner
  (cli.main in-process, from the repository root) and what it prints is compared with the lines
  under it, field by field (:func:`same_output`).
* Every ``python`` block is run, in order, in one namespace (a notebook session), in a scratch
  folder; a ``text`` block right after one is what it must print.
* The exit-code table is the CLI's own (the table ending every ``--help``), the command table
  lists exactly the CLI's commands, ``.ci/run`` runs exactly the README's test command, the
  README stays under 300 lines, and every relative link of the README and the package
  documents reaches a file (and a heading, for ``#anchors``).

How numbers are compared (the text around them must be equal, character for character):

* measured times (the numbers followed by `` s`` on a ``solve time`` line): only their presence
  and unit, since they depend on the machine and its load;
* integers (iterations, intervals, array shapes, legs): exactly; a percentage (an integer
  followed by `` %``) to one unit, since it is a ratio rounded independently of its operands;
* other numbers to their printed precision: within one unit of the last printed digit (values
  within half a unit print the same; one that sits on a rounding boundary may flip the last
  digit under round-off), printed in the same format;
* a round-off zero: a number the README shows in e-notation below ZERO_FLOOR must print below it
  too, whatever its digits. ZERO_FLOOR = 1e-7 is Ipopt's ``tol`` (1e-6, on constraints scaled to
  order one) times the smallest nominal scale of planner/settings.toml ``[scaling]`` that such a
  component carries (0.1 m, 0.1 m/s): the release's lateral and angular components of the
  symmetric push-off, zero by symmetry, and errors at machine precision are below it, while
  every figure the README states as a result is far above it.
"""
from __future__ import annotations

import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest

import cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCUMENTS = [README, ROOT / "models" / "MODEL.md", ROOT / "planner" / "BENCHMARKS.md",
             ROOT / "planner" / "analyses" / "STUDIES.md", ROOT / "planner" / "flight" / "FLIGHT.md",
             ROOT / "service" / "API.md", ROOT / "service" / "DEPLOY.md"]
MAX_LINES = 300
ZERO_FLOOR = 1e-7

NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def fenced_blocks(text: str) -> list[tuple[str, list[str]]]:
    """The fenced code blocks of a Markdown text: (language, lines), in order."""
    out, lang, body = [], None, []
    for line in text.splitlines():
        if line.startswith("```"):
            if lang is None:
                lang, body = line[3:].strip(), []
            else:
                out.append((lang, body))
                lang = None
        elif lang is not None:
            body.append(line)
    assert lang is None, "an unclosed code block"
    return out


def console_commands(text: str) -> list[tuple[str, list[str]]]:
    """(command, expected output lines) of every ``$ `` line of the console blocks."""
    out = []
    for lang, body in fenced_blocks(text):
        if lang != "console":
            continue
        for line in body:
            if line.startswith("$ "):
                out.append((line[2:], []))
            else:
                out[-1][1].append(line)
    return out


def _places(token: str) -> tuple[bool, int, int]:
    """(e-notation, decimals of the mantissa, exponent) of a printed number."""
    mant, _, exp = token.lower().partition("e")
    decimals = len(mant.partition(".")[2])
    return bool(exp), decimals, int(exp) if exp else 0


def same_number(expected: str, actual: str, *, time: bool, percent: bool) -> str | None:
    """Why ``actual`` does not match ``expected`` (None when it does), by the rules above."""
    if time:
        return None
    e_sci, e_dec, e_exp = _places(expected)
    a_sci, a_dec, _ = _places(actual)
    e, a = float(expected), float(actual)
    if e_sci and abs(e) < ZERO_FLOOR:
        return None if a_sci and abs(a) < ZERO_FLOOR else f"{actual} is no round-off zero (|x| < {ZERO_FLOOR:g})"
    if (e_sci, e_dec) != (a_sci, a_dec):
        return f"{actual} is not printed as {expected} is"
    if "." not in expected and not e_sci:
        return None if (abs(a - e) <= 1 if percent else a == e) else f"{actual} != {expected}"
    unit = 10.0 ** (e_exp - e_dec)
    return None if abs(a - e) <= unit * (1 + 1e-9) else f"{actual} differs from {expected} by more than {unit:g}"


def same_output(expected: list[str], actual: list[str]) -> list[str]:
    """What differs between the README's lines and the printed ones (empty when they match)."""
    if len(expected) != len(actual):
        return [f"{len(actual)} lines printed, the README shows {len(expected)}:\n" + "\n".join(actual)]
    problems = []
    for n, (e, a) in enumerate(zip(expected, actual), start=1):
        if NUMBER.sub("#", e) != NUMBER.sub("#", a):
            problems.append(f"line {n}: printed {a!r}, the README shows {e!r}")
            continue
        timed = e.startswith("solve time")
        for me, ma in zip(NUMBER.finditer(e), NUMBER.finditer(a)):
            rest = e[me.end():]
            why = same_number(me.group(), ma.group(), time=timed and rest.startswith(" s"),
                              percent=rest.startswith(" %"))
            if why:
                problems.append(f"line {n}: {why}\n  printed {a!r}\n  README  {e!r}")
    return problems


# -- the comparison itself, on made-up lines -------------------------------------------------------
def test_same_output_follows_its_rules():
    shown = ["solve time    0.713 s, 8 iterations, limit 4 N m (51 %)",
             "verification  pose error 2.23e-05 m, v (0.1000, 1.04e-10) m/s"]
    assert same_output(shown, ["solve time    9.999 s, 8 iterations, limit 4 N m (52 %)",
                               "verification  pose error 2.24e-05 m, v (0.1000, -3.00e-17) m/s"]) == []
    for bad in (["solve time    0.713 ms, 8 iterations, limit 4 N m (51 %)", shown[1]],   # unit
                ["solve time    0.713 s, 9 iterations, limit 4 N m (51 %)", shown[1]],    # iterations
                [shown[0], "verification  pose error 2.26e-05 m, v (0.1000, 1.04e-10) m/s"],  # precision
                [shown[0], "verification  pose error 2.23e-05 m, v (0.1000, 2.00e-06) m/s"],  # not a zero
                [shown[0], "verification  pose error 2.2e-05 m, v (0.1000, 1.04e-10) m/s"],   # format
                shown[:1]):                                                                    # a line lost
        assert same_output(shown, bad), bad


# -- the commands and their outputs ---------------------------------------------------------------
COMMANDS = console_commands(README.read_text())


def test_the_readme_shows_the_plan_and_the_push_off():
    shown = [c for c, _ in COMMANDS]
    assert "python3 cli.py plan" in shown and "python3 cli.py plan planner/examples/separate.json" in shown


@pytest.mark.slow  # each command solves a plan: seconds on a loaded machine without compiled blocks
@pytest.mark.parametrize("command, expected", COMMANDS, ids=[c for c, _ in COMMANDS])
def test_every_console_command_prints_what_the_readme_shows(command, expected, capsys, monkeypatch):
    argv = shlex.split(command)
    assert argv[:2] == ["python3", "cli.py"], f"{command!r}: only cli.py commands are shown in console blocks"
    monkeypatch.chdir(ROOT)
    code = cli.main(argv[2:])
    out, err = capsys.readouterr()
    assert code == 0, err
    problems = same_output(expected, out.splitlines())
    assert not problems, f"$ {command}\n" + "\n".join(problems)


@pytest.mark.slow  # two solves of the default sequence and a figure
def test_the_python_blocks_run_and_print_what_the_readme_shows(tmp_path, monkeypatch):
    blocks = fenced_blocks(README.read_text())
    assert any(lang == "python" for lang, _ in blocks)
    monkeypatch.chdir(tmp_path)  # the blocks may write files (a figure)
    namespace: dict = {}
    for i, (lang, body) in enumerate(blocks):
        if lang != "python":
            continue
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            exec(compile("\n".join(body), f"README python block {i}", "exec"), namespace)
        follows = blocks[i + 1] if i + 1 < len(blocks) else (None, [])
        expected = follows[1] if follows[0] == "text" else []
        problems = same_output(expected, printed.getvalue().splitlines())
        assert not problems, "\n".join(body) + "\n" + "\n".join(problems)


# -- tables that mirror the CLI --------------------------------------------------------------------
def _markdown_table_after(text: str, heading_text: str) -> list[list[str]]:
    """The rows (cells, stripped; not the header) of the first table from the line containing
    ``heading_text`` on."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if heading_text in line)
    rows, seen = [], False
    for line in lines[start:]:
        if line.startswith("|"):
            seen = True
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
            if not all(set(c) <= {"-", ":"} for c in cells):
                rows.append(cells)
        elif seen:
            break
    return rows[1:]  # without the header


def cli_exit_codes() -> dict[int, str]:
    """The CLI's own exit-code table (planner.reports.exits.EXIT_CODES), code -> meaning."""
    from planner.reports.exits import EXIT_CODES

    return {c.code: c.meaning for c in EXIT_CODES}


def test_the_exit_code_table_is_the_cli_s():
    rows = _markdown_table_after(README.read_text(), "Exit codes, for scripts")
    shown = {int(code): meaning for code, meaning in rows}
    assert shown == cli_exit_codes()
    assert set(shown) == {cli.EXIT_OK, cli.EXIT_INVALID, cli.EXIT_INFEASIBLE, cli.EXIT_ERROR, cli.EXIT_INTERRUPTED}


def test_the_command_table_lists_every_cli_command(capsys):
    assert cli.main(["--help"]) == 0
    help_text = capsys.readouterr().out
    listed = help_text.split("\n  COMMAND\n", 1)[1].split("\n\n")[0]
    commands = set(re.findall(r"^    (\w+)\s", listed, flags=re.M))
    assert len(commands) >= 10, help_text
    rows = _markdown_table_after(README.read_text(), "| command | what |")
    shown = {re.match(r"`(\w+)", row[0]).group(1) for row in rows}
    assert shown == commands


# -- the test command, length, links ------------------------------------------------------------------
def readme_test_command() -> str:
    lines = [line for lang, body in fenced_blocks(README.read_text()) if lang == "sh" for line in body
             if "pytest" in line]
    assert len(lines) == 1, lines
    return lines[0]


def test_ci_runs_exactly_the_readme_test_command():
    command = readme_test_command()
    assert "venv" in command and '".[test]"' in command
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert command in ci


def test_the_readme_is_short():
    assert len(README.read_text().splitlines()) < MAX_LINES


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"[`*_]", "", heading.strip().lstrip("#").strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    """The anchors of a Markdown file's headings (not of lines in code blocks)."""
    in_code = False
    out = set()
    for line in path.read_text().splitlines():
        if line.startswith("```"):
            in_code = not in_code
        elif not in_code and line.startswith("#"):
            out.add(_slug(line))
    return out


LINK = re.compile(r"\]\(([^)\s]+)\)")


@pytest.mark.parametrize("doc", DOCUMENTS, ids=[d.relative_to(ROOT).as_posix() for d in DOCUMENTS])
def test_every_relative_link_reaches_its_file_and_heading(doc):
    broken = []
    for target in LINK.findall(doc.read_text()):
        if re.match(r"^[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        path = (doc.parent / file).resolve() if file else doc
        if not path.exists():
            broken.append(f"{target}: no file {path}")
        elif anchor and path.suffix == ".md" and anchor not in _anchors(path):
            broken.append(f"{target}: no heading #{anchor} in {path.relative_to(ROOT)}")
    assert not broken, "\n".join(broken)
