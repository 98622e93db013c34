"""cli.py with the real planner: plan, check, batch, envelope, through the runner (in-process
cli.main, and a subprocess where a signal or a clean interpreter matters).

Requests are small (captures at 20 Hermite-Simpson intervals, about 4 s to build and 0.3 s to
solve on this machine) so that the whole file stays around a minute. What each test checks is
computed independently of the code under test where it can be: statuses from the planner's own
replies, files by re-reading them, PNGs by their signature and IHDR header, resumption by the
result files' modification times.
"""
from __future__ import annotations

import io
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import cli
from helpers import interrupt, png_size, run
from planner.reports import replyfiles, summary
from planner.contact import contact_request
from planner.request import parse

ROOT = Path(__file__).resolve().parents[1]
GRID = {"intervals": 20}


def feasible(rid: str, speed: float = 0.08, intervals: int = GRID["intervals"]) -> dict:
    """An in-envelope capture of a 12 t vehicle (planner.contact builds it)."""
    return contact_request(speed, (0.05, 0.0), (0.01, 0.0), (0.0, 0.02, 0.0), payload_mass=12000.0,
                           kind="capture", id=rid, grid={"intervals": intervals})


def too_fast(rid: str) -> dict:
    """0.5 m/s closing: five times the envelope; the drives' speed limit cannot follow."""
    return contact_request(0.5, payload_mass=25000.0, kind="capture", id=rid, grid=dict(GRID))


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """One real plan through the CLI: request file, -o .json, --plot, --save-request."""
    d = tmp_path_factory.mktemp("plan")
    req = d / "req.json"
    req.write_text(json.dumps(feasible("cli-1")))
    argv = ["plan", req, "-o", d / "reply.json", "--plot", d / "plan.png", "--save-request", d / "saved.json"]
    code = cli.main([str(a) for a in argv])
    return d, code


@pytest.mark.slow
def test_plan_solves_and_writes_the_reply_and_plot(solved, capsys):
    d, code = solved
    assert code == 0
    reply = json.loads((d / "reply.json").read_text())
    assert reply["status"] == "solved" and reply["id"] == "cli-1"
    n = len(reply["t"])
    for k, cols in (("alpha", 6), ("tau", 6), ("pose", 6), ("velocity", 6), ("leg_length", 6), ("interface_load", 4)):
        assert np.asarray(reply[k]).shape == (n, cols), k
    w, h = png_size(d / "plan.png")
    assert (w, h) == (1800, 2175) and (d / "plan.png").stat().st_size > 60_000
    assert parse(json.loads((d / "saved.json").read_text())).id == "cli-1"


def test_plan_summary_lines_give_the_replys_figures(capsys, tmp_path):
    req = tmp_path / "req.json"
    req.write_text(json.dumps(feasible("cli-2", speed=0.07)))
    code, out, err = run(capsys, "plan", req, "-o", tmp_path / "r.npz")
    assert code == 0, err
    lines = out.splitlines()
    reply = replyfiles.read_reply(tmp_path / "r.npz")
    assert lines[0] == "status        solved   (id cli-2)"
    assert lines[1].startswith(f"horizon       {reply['horizon']:.3f} s   capture")
    assert lines[2] == "payload       12000 kg, centre of mass (3.000, 0.000, 0.000) m, inertia (24000, 48000, 48000) kg m^2"
    peaks = " ".join(f"{x:.3f}" for x in reply["peaks"]["tau"]).replace(" ", "  ")
    assert lines[3].startswith(f"peak |tau|    legs 1-6: {peaks} N m   limit 4 N m (")
    assert lines[5].startswith(f"peak loads    axial {reply['peaks']['interface']['axial']:.1f}/3000 N")
    assert lines[6].startswith(f"solve time    {reply['solver']['solve_time']:.3f} s")
    assert lines[7].startswith("verification  pose error") and lines[7].endswith(": passed")
    assert "reply written to" in err


def test_plan_infeasible_exits_3_with_the_reason(capsys, tmp_path):
    req = tmp_path / "fast.json"
    req.write_text(json.dumps(too_fast("fast")))
    code, out, _ = run(capsys, "plan", req, "-o", tmp_path / "fast.json.out.json", "--plot", tmp_path / "no.png")
    assert code == cli.EXIT_INFEASIBLE
    assert out.startswith("status        infeasible")
    assert "reason        input-link speed limit" in out and "alpha_dot_max" in out
    assert json.loads((tmp_path / "fast.json.out.json").read_text())["status"] == "infeasible"
    assert not (tmp_path / "no.png").exists()


@pytest.mark.parametrize("text, field", [
    ('{"kind": "capture"}', "start"),
    ('{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0]}}', "start.pose"),
    ('{"kind": "dock", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}}', "kind"),
])
def test_plan_refused_request_exits_2_naming_the_field(capsys, tmp_path, text, field):
    req = tmp_path / "bad.json"
    req.write_text(text)
    code, out, _ = run(capsys, "plan", req)
    assert code == cli.EXIT_INVALID
    assert out.splitlines()[1].startswith(f"error         invalid_request [field {field}]")


@pytest.mark.parametrize("text, match", [("{not json", "is refused"), ('{"a": NaN}', "NaN"), ("[1, 2]", "refused")])
def test_plan_unparsable_request_exits_2(capsys, tmp_path, text, match):
    req = tmp_path / "bad.json"
    req.write_text(text)
    code, out, err = run(capsys, "plan", req)
    assert code == cli.EXIT_INVALID and out == ""
    assert "dockplan plan: error:" in err and match in err


def test_plan_missing_file_exits_2(capsys, tmp_path):
    code, _, err = run(capsys, "plan", tmp_path / "nope.json")
    assert code == 2 and "cannot read the request" in err


@pytest.mark.parametrize("content", [
    b'{"kind": "capture", "timeout": ' + b"1" * 4301 + b"}",   # past Python's int-conversion limit
    b"\xff\xfe\x00{\x00",                                     # not UTF-8
    b"[" * 100_000 + b"]" * 100_000,                           # nesting deeper than any parser's recursion
    b"",
], ids=["huge integer", "not utf-8", "deep nesting", "empty"])
def test_plan_never_prints_a_traceback_for_a_bad_file(capsys, tmp_path, content):
    req = tmp_path / "bad.json"
    req.write_bytes(content)
    code, out, err = run(capsys, "plan", req)
    assert code == cli.EXIT_INVALID and out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"dockplan plan: error: the request {str(req)!r}")


@pytest.fixture
def no_solve(monkeypatch):
    """Fail the test if a solve starts: outputs must be refused before."""
    import planner.api

    monkeypatch.setattr(planner.api, "plan_request", lambda *a, **k: pytest.fail("solved before checking outputs"))


@pytest.mark.parametrize("flag, name, match", [
    ("-o", "r.txt", "unknown format '.txt': use .json, .npz, .csv"),
    ("--plot", "p.jpgx", "unknown format '.jpgx': use .png, .svg, .pdf"),
    ("--save-request", "s.yaml", "unknown format '.yaml': use .json"),
    ("-o", "afile/r.json", "is not a folder"),
])
def test_plan_checks_its_outputs_before_solving(capsys, tmp_path, no_solve, flag, name, match):
    (tmp_path / "afile").write_text("")
    code, out, err = run(capsys, "plan", flag, tmp_path / name)
    assert code == cli.EXIT_INVALID and out == ""
    assert f"dockplan plan: error: {flag} " in err and match in err


def test_plot_without_matplotlib_is_refused_before_solving(capsys, tmp_path, no_solve, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ModuleNotFoundError
    code, _, err = run(capsys, "plan", "--plot", tmp_path / "p.png")
    assert code == cli.EXIT_INVALID and "install dockplan[plot]" in err
    code, _, err = run(capsys, "envelope", "--plot", tmp_path / "summary.csv", tmp_path / "e.png")
    assert code == cli.EXIT_INVALID and "install dockplan[plot]" in err
    code, _, err = run(capsys, "plan", "-o", tmp_path / "r.json", "--request-only")
    assert code == 0  # nothing to draw: matplotlib not needed


def test_plan_reads_stdin_and_applies_overrides(capsys, monkeypatch):
    """'-' reads stdin; --set tau_max=1 makes the capture infeasible or binds the torque."""
    data = json.dumps(feasible("stdin")).encode()
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(data)))
    code, out, _ = run(capsys, "plan", "-", "--request-only", "--set", "tau_max=1", "--intervals", "21")
    assert code == 0
    req = json.loads(out)
    assert req["model"] == {"tau_max": 1} and req["grid"]["intervals"] == 21 and req["id"] == "stdin"
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(data)))
    code, out, _ = run(capsys, "plan", "-", "--json")
    assert code == 0
    assert json.loads(out)["id"] == "stdin"


@pytest.mark.slow
def test_plan_stdout_carries_only_the_json(tmp_path):
    """In a fresh process Ipopt prints its banner on file descriptor 1: it must not reach stdout."""
    req = tmp_path / "r.json"
    req.write_text(json.dumps(feasible("pipe")))
    r = subprocess.run([sys.executable, str(ROOT / "cli.py"), "plan", str(req), "--json"], capture_output=True,
                       text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["id"] == "pipe"


@pytest.mark.slow
def test_plan_default_request_is_the_idss_corner_sequence(capsys):
    """The main job on the embedded default (at 20 intervals per phase to keep the suite short)."""
    code, out, err = run(capsys, "plan", "--intervals", "20")
    assert code == 0, out + err
    assert out.startswith("status        solved   (id default)")
    assert "sequence: capture 0.00-" in out and "align" in out and "retract" in out
    code, out, _ = run(capsys, "plan", "--request-only")
    req = json.loads(out)
    assert req["kind"] == "sequence" and req["payload"]["mass"] == 12000.0


# -- check -----------------------------------------------------------------------------------
def test_check_passes_a_saved_plan_and_fails_a_tampered_one(solved, capsys, tmp_path):
    d, _ = solved
    code, out, _ = run(capsys, "check", d / "reply.json", "--request", d / "saved.json")
    assert code == 0
    assert out.startswith("verification  pose error") and ": passed" in out
    reply = json.loads((d / "reply.json").read_text())
    reply["tau"] = (1.5 * np.asarray(reply["tau"])).tolist()  # torques no longer match the motion
    (tmp_path / "tampered.json").write_text(json.dumps(reply))
    code, out, _ = run(capsys, "check", tmp_path / "tampered.json", "--request", d / "saved.json", "--json")
    assert code == cli.EXIT_INFEASIBLE
    ver = json.loads(out)
    assert ver["passed"] is False and ver["max_state_error"] > 1e-2


def test_check_refuses_what_it_cannot_check(capsys, tmp_path):
    (tmp_path / "inf.json").write_text(json.dumps({"status": "infeasible", "reason": "x"}))
    code, _, err = run(capsys, "check", tmp_path / "inf.json")
    assert code == 2 and "holds no plan to check" in err
    (tmp_path / "junk.json").write_text("{")
    code, _, err = run(capsys, "check", tmp_path / "junk.json")
    assert code == 2 and "not valid JSON" in err
    code, _, err = run(capsys, "check", tmp_path / "missing.json")
    assert code == 2 and "cannot read" in err
    (tmp_path / "r.txt").write_text("t,alpha_1\n")
    code, _, err = run(capsys, "check", tmp_path / "r.txt")
    assert code == 2 and "a reply is read from .json, .npz, or .csv with its .meta.json" in err


def test_check_reads_every_format_plan_writes(solved, capsys, tmp_path):
    d, _ = solved
    reply = replyfiles.read_reply(d / "reply.json")
    for ext in ("npz", "csv"):
        p = replyfiles.write_reply(reply, tmp_path / f"r.{ext}")
        code, out, err = run(capsys, "check", p, "--request", d / "saved.json")
        assert code == 0, err
        assert out.startswith("verification  pose error") and ": passed" in out


# -- batch -----------------------------------------------------------------------------------
@pytest.mark.slow
def test_batch_of_mixed_cases_and_resume(capsys, tmp_path):
    cases = tmp_path / "cases.jsonl"
    lines = [json.dumps(feasible("ok-a")), json.dumps(too_fast("fast")),
             json.dumps(contact_request(-0.10, payload_mass=500000.0, kind="capture", id="separating", grid=GRID)),
             "{this is not json", json.dumps({"kind": "capture", "id": "no-start"}),
             json.dumps(feasible("ok-b", speed=0.06))]
    cases.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    code, stdout, err = run(capsys, "batch", cases, "-o", out, "--jobs", "2", "--no-progress")
    assert code == 0, err
    rows = {r["case"]: r for r in summary.read_summary(out / "summary.csv")}
    assert list(rows) == ["ok-a", "fast", "separating", "line-0004", "no-start", "ok-b"]
    assert rows["ok-a"]["status"] == rows["ok-b"]["status"] == "solved"
    assert rows["fast"]["status"] == rows["separating"]["status"] == "infeasible"
    assert "alpha_dot_max" in rows["fast"]["detail"] and "towards full extension" in rows["separating"]["detail"]
    assert rows["line-0004"]["status"] == rows["no-start"]["status"] == "error"
    assert rows["line-0004"]["code"] == rows["no-start"]["code"] == "invalid_request"
    assert rows["no-start"]["detail"].startswith("start:")
    assert rows["ok-a"]["closing_speed"] == pytest.approx(0.08) and rows["ok-a"]["payload_mass"] == 12000.0
    for name, r in rows.items():
        assert json.loads((out / f"{name}.json").read_text())["status"] == r["status"]
    # The request as planned is kept; check re-verifies a case from it.
    assert (out / "requests" / "line-0004.json").read_text() == "{this is not json\n"
    code, text, _ = run(capsys, "check", out / "ok-a.json", "--request", out / "requests" / "ok-a.json")
    assert code == 0 and "passed" in text
    assert "6 cases: 2 solved, 2 infeasible, 2 error" in stdout
    assert "(6 planned now, 0 already done)" in stdout
    # Resume: remove one result; only that case is planned again.
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.glob("*.json")}
    (out / "ok-b.json").unlink()
    time.sleep(0.01)
    code, stdout, _ = run(capsys, "batch", cases, "-o", out, "--jobs", "2", "--no-progress")
    assert code == 0 and "(1 planned now, 5 already done)" in stdout
    after = {p.name: p.stat().st_mtime_ns for p in out.glob("*.json")}
    assert set(after) == set(mtimes)
    assert [n for n in after if after[n] != mtimes.get(n)] == ["ok-b.json"]
    assert summary.read_summary(out / "summary.csv")[-1]["status"] == "solved"


def test_batch_refuses_bad_cases_and_options(capsys, tmp_path):
    code, _, err = run(capsys, "batch", tmp_path / "none.jsonl", "-o", tmp_path / "o")
    assert code == 2 and "no such file" in err
    (tmp_path / "c.jsonl").write_text("{}\n")
    code, _, err = run(capsys, "batch", tmp_path / "c.jsonl", "-o", tmp_path / "o", "--connect", "tcp/127.0.0.1:1")
    assert code == 2 and "--connect needs --via zenoh" in err
    code, _, err = run(capsys, "batch", tmp_path / "c.jsonl", "-o", tmp_path / "o", "--jobs", "0")
    assert code == 2 and "--jobs" in err
    (tmp_path / "afile").write_text("")
    code, _, err = run(capsys, "batch", tmp_path / "c.jsonl", "-o", tmp_path / "afile")
    assert code == 2 and "cannot make the results folder" in err and "Traceback" not in err


@pytest.mark.slow
def test_ctrl_c_on_a_cli_batch_keeps_what_is_done(tmp_path):
    """SIGINT to the process group (as Ctrl-C in a terminal) while the worker builds a new shape."""
    cases = tmp_path / "cases.jsonl"
    # Different interval counts are different NLP shapes: each after the first costs a new build
    # and a solve of growing size (seconds at 80 intervals and more), so the signal lands while
    # the worker is busy.
    reqs = [feasible(f"c{n}", intervals=n) for n in (20, 80, 120, 160)]
    cases.write_text("".join(json.dumps(r) + "\n" for r in reqs))
    out = tmp_path / "out"
    code, stdout, stderr = interrupt([sys.executable, ROOT / "cli.py", "batch", cases, "-o", out, "--jobs", "1"],
                                     lambda: (out / "c20.json").exists(), "the first case's result")
    assert code == cli.EXIT_INTERRUPTED, stderr
    assert "Ipopt" not in stdout and stdout.splitlines()[0].split()[:2] == ["case", "status"]
    assert "interrupted" in stderr and "rerun the same command to resume" in stderr
    assert "Traceback" not in stderr
    done = sorted(p.stem for p in out.glob("*.json"))
    assert "c20" in done and len(done) < 4
    rows = summary.read_summary(out / "summary.csv")
    assert [r["case"] for r in rows] == done and all(r["status"] == "solved" for r in rows)
    assert f"{len(done)} planned now, 0 already done, {4 - len(done)} not done" in stdout


# -- envelope --------------------------------------------------------------------------------
def test_envelope_default_grid_is_the_idss_envelope(capsys, tmp_path):
    code, out, _ = run(capsys, "envelope", "-o", tmp_path / "env.jsonl")
    assert code == 0 and out.strip().startswith("192 cases written")
    reqs = [json.loads(line) for line in (tmp_path / "env.jsonl").read_text().splitlines()]
    assert len(reqs) == 192 and len({r["id"] for r in reqs}) == 192
    v = np.array([r["start"]["velocity"] for r in reqs])
    q = np.array([r["start"]["pose"] for r in reqs])
    assert set(np.round(-v[:, 0], 12)) == {0.05, 0.10}
    assert np.max(np.hypot(q[:, 1], q[:, 2])) == pytest.approx(0.10)
    assert np.max(np.hypot(v[:, 1], v[:, 2])) == pytest.approx(0.04)
    assert np.degrees(np.max(np.hypot(q[:, 4], q[:, 5]))) == pytest.approx(4.0)
    assert np.degrees(np.max(np.abs(q[:, 3]))) == pytest.approx(4.0)
    assert np.degrees(np.max(np.abs(v[:, 3]))) == pytest.approx(0.2)
    assert np.degrees(np.max(np.hypot(v[:, 4], v[:, 5]))) == pytest.approx(0.2)
    assert {r["payload"]["mass"] for r in reqs} == {5000.0, 12000.0, 25000.0}
    for r in reqs[::17]:
        parse(r)  # every request is one the planner accepts


@pytest.mark.slow
def test_envelope_sweep_batch_and_plot(capsys, tmp_path):
    cases, out = tmp_path / "env.jsonl", tmp_path / "out"
    code, _, _ = run(capsys, "envelope", "-o", cases, "--closing-speed", "0.05,0.5", "--lateral-offset", "0",
                     "--lateral-speed", "0", "--tilt", "0", "--roll", "0", "--rate", "0",
                     "--payload-mass", "5000,25000", "--intervals", "20")
    assert code == 0
    code, _, err = run(capsys, "batch", cases, "-o", out, "--jobs", "2", "--no-progress", "--no-table")
    assert code == 0, err
    rows = summary.read_summary(out / "summary.csv")
    status = {(r["closing_speed"], r["payload_mass"]): r["status"] for r in rows}
    assert status[(0.05, 5000.0)] == status[(0.05, 25000.0)] == "solved"
    assert status[(0.5, 25000.0)] == "infeasible"
    code, out_text, _ = run(capsys, "envelope", "--plot", out / "summary.csv", tmp_path / "env.png")
    assert code == 0 and out_text.startswith("4 cases:")
    assert png_size(tmp_path / "env.png") == (1800, 1350)


@pytest.mark.parametrize("argv, match", [
    (["envelope"], "-o CASES.jsonl is required"),
    (["envelope", "-o", "x.jsonl", "--closing-speed", "0.05,abc"], "'abc' is not a number"),
    (["envelope", "-o", "x.jsonl", "--payload-mass", "-5"], "--payload-mass: values must be >= 0"),
])
def test_envelope_bad_options_exit_2_naming_the_option(capsys, tmp_path, argv, match):
    code, _, err = run(capsys, *argv)
    assert code == 2 and match in err
