"""The cache of compiled CasADi Functions: C code generated, compiled by gcc, loaded, kept on disk.

Element blocks of the collocation NLP (:mod:`planner.collocation`) and the re-simulation of
:mod:`planner.simulate` are compiled once per machine, parameter set and function, and loaded
from ``nlp.cache_dir`` (settings; ``DOCKPLAN_CACHE`` overrides) by every later process. How
compiled code is used is a mode (:data:`JIT_MODES`): ``"off"`` (interpreted), ``"wait"``
(compile now when not cached), ``"background"`` (use what is cached; otherwise evaluate
interpreted and compile in a detached process for later) or ``"cached"`` (use what is cached;
otherwise evaluate interpreted and compile nothing: the library's default, so that a Python
user's plan never starts gcc behind their back; ``python3 cli.py warm`` fills the cache).
:func:`loaded` gives a Function compiled as its mode allows (else the Function itself), which is
how the verification's limit checks and the gains' linearization use the cache too.
"""
from __future__ import annotations

import logging
from typing import Any, Callable

import casadi as ca

from .config import Settings

__all__ = ["JIT_MODES", "jit_mode", "jit_enabled", "compiled", "compiled_path", "loaded", "is_cached", "Loaded"]

log = logging.getLogger(__name__)


JIT_MODES = ("off", "wait", "background", "cached")


def jit_mode(value: bool | str) -> str:
    """How compiled code is used: "off", "wait" (compile now when not cached), "background"
    (use what is cached; otherwise evaluate interpreted now and compile for later) or "cached"
    (use what is cached, compile nothing), from a settings value (true = "wait", false = "off",
    or a mode's name); DOCKPLAN_JIT=0|1|background|cached overrides it."""
    import os

    env = os.environ.get("DOCKPLAN_JIT")
    if env is not None:
        e = env.strip().lower()
        value = e if e in JIT_MODES else e not in ("", "0", "false", "no")
    if value is True:
        return "wait"
    if value is False:
        return "off"
    if value not in JIT_MODES:
        raise ValueError(f"jit must be true, false or one of {', '.join(JIT_MODES)}, got {value!r}")
    return str(value)


def jit_enabled(settings: Settings) -> bool:
    """Whether element functions are compiled at all: settings nlp.jit, or DOCKPLAN_JIT."""
    return jit_mode(settings["nlp"]["jit"]) != "off"


_BUILDING: set[str] = set()  # shared objects this process has started compiling in the background


def compiled(f: ca.Function, settings: Settings, *, mode: str = "wait") -> ca.Function | None:
    """``f`` compiled to C (gcc, ``nlp.jit_flags``) and loaded, with the shared object cached
    under ``nlp.cache_dir`` by a hash of the function. The element functions do not depend on
    the mesh: one compilation per machine, parameter set and method serves every shape.

    mode : what to do when the shared object is not cached (:data:`JIT_MODES` but "off"):
    "wait" compiles it now; "background" starts its compilation in a detached process, which
    outlives this one, and returns None (the caller evaluates ``f`` interpreted meanwhile);
    "cached" returns None. Concurrent compilations of the same function (workers of a pool,
    several processes) serialize on a lock file: the first compiles, the others load its result.
    """
    import fcntl
    import os
    import shlex
    import subprocess

    cfg = settings["nlp"]
    so = compiled_path(f, settings)
    cache, name = so.parent, so.stem
    cache.mkdir(parents=True, exist_ok=True)
    if so.exists():
        return ca.external(f.name(), str(so))
    if mode == "cached":
        return None
    src = cache / f"{name}_{os.getpid()}.c"  # CasADi takes the file name for an identifier
    tmp = cache / f"{name}.{os.getpid()}.so.part"  # renamed once complete: a *.so is always whole
    gcc = ["gcc", *cfg["jit_flags"], "-fPIC", "-shared", str(src), "-o", str(tmp)]
    if mode == "background":
        if name in _BUILDING:
            return None
        _BUILDING.add(name)
        _generate(f, cache, src.name)
        lock = shlex.quote(str(cache / f"{name}.lock"))
        cmd = (f"exec 9>{lock}; flock -n 9 || exit 0; [ -e {shlex.quote(str(so))} ] || "
               f"{{ {shlex.join(gcc)} && mv -f {shlex.quote(str(tmp))} {shlex.quote(str(so))}; }}; "
               f"rm -f {shlex.quote(str(src))} {shlex.quote(str(tmp))}")
        subprocess.Popen(["sh", "-c", cmd], start_new_session=True, stdin=subprocess.DEVNULL,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        log.info("compiling %s in the background (%s); interpreted until then", f.name(), so)
        return None
    with open(cache / f"{name}.lock", "w") as lk:
        fcntl.flock(lk, fcntl.LOCK_EX)  # another process compiling it: wait for its result
        if not so.exists():
            try:
                _generate(f, cache, src.name)
                subprocess.run(gcc, check=True, capture_output=True)
                os.replace(tmp, so)
            finally:
                for leftover in (src, tmp):
                    leftover.unlink(missing_ok=True)
    return ca.external(f.name(), str(so))


def is_cached(f: ca.Function, settings: Settings) -> bool:
    """Whether the compiled code of ``f`` is in the cache (:func:`compiled_path` exists)."""
    return compiled_path(f, settings).exists()


def loaded(f: ca.Function, settings: Settings, mode: str) -> ca.Function:
    """``f`` as ``mode`` (:data:`JIT_MODES`) allows: its compiled code (:func:`compiled`), else ``f``
    itself, evaluated interpreted (mode "off", not cached yet, or no compiler on the machine:
    logged, never raised; the results are the same to round-off)."""
    import subprocess

    if mode == "off":
        return f
    try:
        out = compiled(f, settings, mode=mode)
    except (OSError, RuntimeError, subprocess.CalledProcessError) as exc:
        log.warning("%s not compiled (%s); evaluating it interpreted", f.name(), exc)
        return f
    return f if out is None else out


class Loaded:
    """Functions kept per key as a mode allows (:func:`loaded`): built once, compiled or
    interpreted; an interpreted one ("background", "cached": not in the cache yet) is looked up
    again on each :meth:`get`, one file test, and swapped for its compiled code once that lands
    (a background compilation, or ``python3 cli.py warm`` in another process)."""

    def __init__(self) -> None:
        self._fns: dict[Any, tuple[ca.Function, ca.Function, Any]] = {}

    def get(self, key: Any, build: Callable[[], ca.Function], settings: Settings, mode: str) -> ca.Function:
        """The Function of ``key`` (``build()`` makes it on the first call) as ``mode`` allows."""
        hit = self._fns.get(key)
        if hit is not None and (hit[2] is None or not hit[2].exists()):
            return hit[0]
        f = build() if hit is None else hit[1]
        out = loaded(f, settings, mode)
        self._fns[key] = (out, f, compiled_path(f, settings) if out is f and mode != "off" else None)
        return out

    def compiled(self, key: Any) -> bool:
        """Whether the Function of ``key`` is held compiled."""
        hit = self._fns.get(key)
        return hit is not None and hit[0] is not hit[1]


def compiled_path(f: ca.Function, settings: Settings):
    """Where the shared object of ``f`` is cached (a pathlib.Path; it need not exist): under
    ``nlp.cache_dir`` (DOCKPLAN_CACHE overrides), named by f's name and a hash of f and the flags."""
    import hashlib
    import os
    from pathlib import Path

    cfg = settings["nlp"]
    cache = Path(os.path.expanduser(os.environ.get("DOCKPLAN_CACHE", cfg["cache_dir"])))
    key = hashlib.sha256((f.serialize() + " ".join(cfg["jit_flags"])).encode()).hexdigest()[:20]
    return cache / f"{f.name()}_{key}.so"


def _generate(f: ca.Function, directory, filename: str) -> None:
    """Write f's C code to directory/filename (the code generator is given the folder, so the
    process's working directory is never changed: other threads keep theirs)."""
    import os

    gen = ca.CodeGenerator(filename, {"with_header": False})
    gen.add(f)
    gen.generate(os.path.join(str(directory), ""))
