"""Helpers the test files share: the command line run in this process and as a subprocess,
bounded waits, PNG headers, process liveness and CPU time, Ctrl-C to a process group, the fake
planner's call log, and background compilations made deterministic.

Every wait here is bounded and polls a condition (never a sleep standing in for one): a busy
machine makes a test slower, never wrong.
"""
from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

ROOT = Path(__file__).resolve().parents[1]
WAIT = 120.0  # s: default bound of a wait (worker start-up and first NLP builds on a loaded 2-core machine)
POLL = 0.02   # s: period of a bounded wait's polling (the latency it adds, not a margin)
CLI_TIMEOUT = 600.0  # s: bound of one `cli.py` subprocess (real solves on a loaded machine)


def run(capsys: Any, *argv: Any) -> tuple[int, str, str]:
    """``cli.main`` in this process with ``argv`` (each str()-ed): (exit code, stdout, stderr),
    captured by pytest's ``capsys``; an exception escapes (a traceback is a failure)."""
    import cli  # here, not above: the files that only wait or read PNGs do not load the planner

    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def run_cli(*args: Any, timeout: float = CLI_TIMEOUT) -> subprocess.CompletedProcess:
    """``python3 cli.py ARGS`` as a subprocess from the repository root (a clean interpreter:
    exit codes and output as a shell sees them)."""
    return subprocess.run([sys.executable, str(ROOT / "cli.py"), *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


def wait_until(pred: Callable[[], bool], what: str | Callable[[], str], bound: float = WAIT) -> None:
    """Poll ``pred`` until true; fail after ``bound`` [s] (``what``: text, or a callable giving it)."""
    end = time.monotonic() + bound
    while not pred():
        assert time.monotonic() < end, f"timed out after {bound:g} s waiting for {what() if callable(what) else what}"
        time.sleep(POLL)


def png_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) [px] of a PNG file, read from its IHDR header; fails if it is no PNG."""
    data = Path(path).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def alive(pid: int) -> bool:
    """Whether pid is a live process (a zombie awaiting its reaping is dead already)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def cpu_seconds(pid: int) -> float:
    """CPU time [s] (user + system) process ``pid`` has used so far, from /proc/<pid>/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def fake_calls(log: str | os.PathLike) -> list[str]:
    """The ids the fake planner (service.testing.fake_plan, ``$DOCKPLAN_FAKE_LOG``) was called
    with, in call order."""
    f = Path(log)
    return [line.split()[0] for line in f.read_text().splitlines()] if f.exists() else []


def interrupt(argv: Sequence[Any], ready: Callable[[], bool], what: str, *, presses: int = 1,
              bound: float = WAIT, cwd: str | os.PathLike = ROOT) -> tuple[int, str, str]:
    """Start ``argv`` in a session of its own, wait (bounded) until ``ready()``, then send SIGINT
    to its whole process group ``presses`` times, as a terminal's Ctrl-C does, and wait for it to
    end: (exit code, stdout, stderr). The group is killed if anything fails on the way."""
    proc = subprocess.Popen([str(a) for a in argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=cwd, start_new_session=True)
    try:
        wait_until(lambda: ready() or proc.poll() is not None, what, bound)
        assert proc.poll() is None, f"it ended before {what}: {proc.communicate()[1]}"
        for k in range(presses):
            if k:
                time.sleep(POLL)  # presses a moment apart: separate signals, not one coalesced
            os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=bound)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, stdout, stderr


class DeferredCompiles:
    """The background compilations :func:`planner.jit.compiled` starts (``sh -c`` in a detached
    process), held instead of started: :meth:`land` runs them to their end, so that a test
    decides when the compiled code lands (no wait on a compiler racing a clock)."""

    def __init__(self, monkeypatch: Any):
        from planner import jit

        self.commands: list[list[str]] = []
        self._real = subprocess.Popen
        monkeypatch.setattr(jit, "_BUILDING", set())  # this process has started none yet
        monkeypatch.setattr(subprocess, "Popen", self._popen)

    def _popen(self, args: Any, *a: Any, **kw: Any) -> Any:
        if isinstance(args, list) and args[:2] == ["sh", "-c"] and kw.get("start_new_session"):
            self.commands.append(list(args))
            return None
        return self._real(args, *a, **kw)

    def land(self) -> None:
        """Run every held compilation now, to its end (its exit status checked)."""
        held, self.commands = self.commands, []
        for cmd in held:
            proc = self._real(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
            out, _ = proc.communicate()
            assert proc.returncode == 0, out


def fake_pids(log: str | os.PathLike) -> set[int]:
    """The process ids of the workers that ran the fake planner's calls logged in ``log``."""
    f = Path(log)
    return {int(line.split()[1]) for line in f.read_text().splitlines()} if f.exists() else set()
