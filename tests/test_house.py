"""House rules of the code base, read from the source (no import of the product is needed).

* One meaning per public name: no public top-level name is defined in two product modules
  (planner/, service/, models/, cli.py); only ``main``, ``run`` and ``log`` may repeat.
* The planner does not import the service (the service builds on the planner, never back).
* Library code changes nothing process-wide: it does not write the environment nor change the
  working directory.

Each rule has an allowlist of what is known and being mended now; the lead empties them. A test
fails on anything else, and lists every offence it finds.
"""
from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PRODUCT = ("planner", "service", "models")
# Names every module may define for itself: entry points and loggers.
MAY_REPEAT = frozenset({"main", "run", "log"})


def _modules(packages=PRODUCT, extra=("cli.py",)) -> list[Path]:
    files = sorted(p for d in packages for p in (ROOT / d).rglob("*.py"))
    return files + [ROOT / e for e in extra]


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _top_level_statements(body: list[ast.stmt]):
    """The module's own statements, also inside top-level if/try blocks (still module level)."""
    for node in body:
        yield node
        if isinstance(node, ast.If):
            yield from _top_level_statements(node.body + node.orelse)
        elif isinstance(node, ast.Try):
            yield from _top_level_statements(node.body + node.orelse + node.finalbody
                                             + [s for h in node.handlers for s in h.body])


def _targets(node: ast.expr):
    if isinstance(node, ast.Name):
        yield node.id
    elif isinstance(node, (ast.Tuple, ast.List)):
        for elt in node.elts:
            yield from _targets(elt)


def defined_names(path: Path) -> set[str]:
    """Public names a module defines at its top level (functions, classes, assignments; imports
    are not definitions)."""
    names: set[str] = set()
    for node in _top_level_statements(ast.parse(path.read_text(), str(path)).body):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            for t in node.targets:
                names.update(_targets(t))
        elif isinstance(node, (ast.AnnAssign, ast.AugAssign)):
            names.update(_targets(node.target))
    return {n for n in names if not n.startswith("_")}


def duplicate_names() -> dict[str, list[str]]:
    """Public names defined in more than one product module, with the modules."""
    where: dict[str, list[str]] = defaultdict(list)
    for path in _modules():
        for name in defined_names(path):
            where[name].append(_rel(path))
    return {n: sorted(ms) for n, ms in sorted(where.items()) if len(ms) > 1 and n not in MAY_REPEAT}


def test_the_check_sees_definitions_and_not_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\nfrom x import y\nA = 1\nb: int = 2\nc, (d, _e) = 1, (2, 3)\n"
                 "def f(): pass\nclass K: pass\nif True:\n    G = 1\ntry:\n    H = 1\nexcept ImportError:\n"
                 "    I = 2\n_private = 3\n")
    assert defined_names(f) == {"A", "b", "c", "d", "f", "K", "G", "H", "I"}


def test_no_public_name_is_defined_in_two_product_modules():
    unexpected = duplicate_names()
    assert not unexpected, "public names defined in two product modules:\n" + "\n".join(
        f"  {n}: {', '.join(ms)}" for n, ms in unexpected.items())


def _imports_service(path: Path) -> list[str]:
    """Lines (``line: statement``) where the module imports the service package, anywhere in it."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            mods = [node.module]
        else:
            continue
        if any(m == "service" or m.startswith("service.") for m in mods):
            out.append(f"{node.lineno}: {ast.unparse(node)}")
    return out


def test_the_planner_does_not_import_the_service():
    unexpected = {_rel(p): lines for p in _modules(("planner",), ()) if (lines := _imports_service(p))}
    assert not unexpected, "planner modules importing service/:\n" + "\n".join(
        f"  {m} {line}" for m, ls in unexpected.items() for line in ls)


_ENV_WRITERS = {"pop", "update", "setdefault", "clear", "popitem"}
_OS_WRITERS = {"putenv", "unsetenv", "chdir", "fchdir"}


def _process_wide_writes(path: Path) -> list[str]:
    """Where a module writes os.environ or changes the working directory."""
    def is_environ(e: ast.expr) -> bool:
        return isinstance(e, ast.Attribute) and e.attr == "environ" and isinstance(e.value, ast.Name) \
            and e.value.id == "os"

    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        hit = False
        if isinstance(node, (ast.Assign, ast.AugAssign, ast.Delete)):
            targets = node.targets if isinstance(node, (ast.Assign, ast.Delete)) else [node.target]
            hit = any(isinstance(t, ast.Subscript) and is_environ(t.value) for t in targets)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            f = node.func
            hit = (f.attr in _ENV_WRITERS and is_environ(f.value)) or \
                  (f.attr in _OS_WRITERS and isinstance(f.value, ast.Name) and f.value.id == "os")
        if hit:
            out.append(f"{node.lineno}: {ast.unparse(node)[:80]}")
    return out


def test_the_process_wide_check_sees_writes(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\nos.environ['A'] = '1'\nos.environ.pop('A')\nos.chdir('/')\nx = os.environ.get('A')\n")
    assert [line.split(":")[0] for line in _process_wide_writes(f)] == ["2", "3", "4"]


def test_library_code_changes_nothing_process_wide():
    unexpected = {_rel(p): lines for p in _modules(extra=()) if (lines := _process_wide_writes(p))}
    assert not unexpected, "library code writing the environment or the working directory:\n" + "\n".join(
        f"  {m} {line}" for m, ls in unexpected.items() for line in ls)
