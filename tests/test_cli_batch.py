"""The offline machinery (planner.analyses.cases, planner.analyses.runner, planner.reports.replyfiles,
planner.reports.summary, planner.analyses.envelope, the runners of service.batch) and planner.reports.plot,
with the service's fake plan function
(service.testing.fake_plan), so that every path (solved, infeasible, refused, raising,
crashing, hanging, interrupted) is exercised deterministically and fast. The same machinery
with the real planner is tested in tests/test_cli_plan.py.

The fake appends one line per call to the file named by $DOCKPLAN_FAKE_LOG, so that the tests
count the solves the workers really ran, independently of what the runner reports. Its
behaviour is chosen by the request id ("hang", "crash", "raise", "infeasible", "echo";
"#..." tells cases apart).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import alive, fake_calls, fake_pids, interrupt, png_size, wait_until
from planner.analyses import cases as cases_mod
from planner.analyses import envelope
from planner.analyses.runner import run_batch
from planner.reports import replyfiles, summary
from planner.reports.plot import plot_envelope, plot_reply
from planner.request import parse
from service import batch
from service.testing import fake_plan, fake_plan_reply, request_view

ROOT = Path(__file__).resolve().parents[1]
FAKE = fake_plan
N_SAMPLES = 21
LIMITS = {"tau_max": 4.0, "alpha_dot_max": 100.0, "L_min": 0.4, "L_max": 0.86, "cone": 1.22,
          "axial_max": 3000.0, "lateral_max": 1500.0, "bending_max": 2800.0, "torsion_max": 1000.0}


def fake_reply(rid: str | None = None, n: int = N_SAMPLES, horizon: float = 6.0) -> dict:
    """A solved reply with every field of the reply contract, of smooth made-up trajectories."""
    t = np.linspace(0.0, horizon, n)
    s = np.sin(np.pi * t / horizon)
    k = np.arange(1, 7)
    tau = np.outer(s, 0.5 + 0.1 * k)
    alpha_dot = np.outer(np.cos(np.pi * t / horizon), -20.0 - k)
    alpha = np.cumsum(alpha_dot, axis=0) * (t[1] - t[0])
    pose = np.column_stack([0.5 - 0.1 * s, 0.01 * s, -0.01 * s, 0.001 * s, 0.002 * s, -0.001 * s])
    vel = np.gradient(pose, t, axis=0)
    L = 0.64 + 0.05 * np.outer(s, np.ones(6))
    il = np.column_stack([-1200.0 * s, 300.0 * s, 150.0 * s, 20.0 * s])
    phase = (t > horizon / 2).astype(int)
    r = {
        "status": "solved", "kind": "sequence", "horizon": horizon,
        "phases": [{"kind": "capture", "t_start": 0.0, "t_end": horizon / 2},
                   {"kind": "align", "t_start": horizon / 2, "t_end": horizon}],
        "t": t.tolist(), "alpha": alpha.tolist(), "alpha_dot": alpha_dot.tolist(), "tau": tau.tolist(),
        "pose": pose.tolist(), "velocity": vel.tolist(), "leg_length": L.tolist(),
        "interface_load": il.tolist(), "phase": phase.tolist(), "objective": 1.25,
        "verification": {"max_state_error": 1e-7, "max_pose_error": 2e-6, "max_angle_error": 1e-6,
                         "max_limit_violation": 0.0, "limit_violations": {"torque": 0.0}, "passed": True},
        "solver": {"status": "Solve_Succeeded", "iterations": 17, "solve_time": 0.042, "build_time": 0.8,
                   "method": "hermite-simpson", "intervals": 20, "refinements": 0},
        "peaks": {"tau": np.max(np.abs(tau), axis=0).tolist(), "alpha_dot": np.max(np.abs(alpha_dot), axis=0).tolist(),
                  "interface": {"axial": 1200.0, "lateral": 300.0, "bending": 150.0, "torsion": 20.0}},
        "limits": dict(LIMITS), "model_digest": "0123456789abcdef",
    }
    if rid is not None:
        r["id"] = rid
    return r


def write_jsonl(path: Path, lines: list) -> Path:
    path.write_text("\n".join(x if isinstance(x, str) else json.dumps(x) for x in lines) + "\n")
    return path


def run_local(cases, out, *, jobs: int = 1, plan: str = FAKE, kill_after: float | None = None, **options):
    """The batch of ``cases`` into ``out`` on a local worker pool of ``jobs`` workers."""
    with batch.LocalPlanMany(jobs, plan=plan, kill_after=kill_after) as runner:
        return run_batch(cases, out, runner, **options)


def req(rid: str, **extra) -> dict:
    r = {"kind": "capture", "id": rid, "start": {"pose": [0.5, 0.05, 0.0, 0.0, 0.0, 0.0],
                                                 "velocity": [-0.08, 0.03, 0.0, 0.0, 0.0, 0.0]},
         "payload": {"mass": 12000.0, "inertia": [2e4, 3e4, 3e4], "com": [1.5, 0, 0]}}
    r.update(extra)
    return r


# -- cases ---------------------------------------------------------------------------------------
def test_load_cases_from_jsonl_keeps_every_line_with_unique_names(tmp_path):
    f = write_jsonl(tmp_path / "c.jsonl", [req("a"), "", req("a"), "{not json", "[1, 2]",
                                            req("we/ird id"), {"kind": "align"}, req("summary")])
    cases = cases_mod.load_cases(f)
    names = [c.name for c in cases]
    assert names == ["a", "a-2", "line-0004", "line-0005", "we_ird_id", "line-0007", "summary-2"]
    assert len(set(n.lower() for n in names)) == len(names)
    assert cases[2].request is None and cases[2].text == "{not json"
    assert cases[3].request is None  # a JSON array is not a request object
    assert cases[0].source.endswith("c.jsonl:1") and cases[2].source.endswith(":4")


def test_load_cases_from_a_folder(tmp_path):
    d = tmp_path / "cases"
    d.mkdir()
    (d / "b.json").write_text(json.dumps(req("beta")))
    (d / "a.json").write_text(json.dumps({"kind": "align"}))
    (d / "notes.txt").write_text("ignored")
    cases = cases_mod.load_cases(d)
    assert [c.name for c in cases] == ["a", "beta"]


def test_load_cases_refuses_missing_or_empty(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        cases_mod.load_cases(tmp_path / "nope.jsonl")
    (tmp_path / "empty.jsonl").write_text("\n\n")
    with pytest.raises(ValueError, match="holds no request"):
        cases_mod.load_cases(tmp_path / "empty.jsonl")


def test_nan_in_a_case_is_left_to_the_planner(tmp_path):
    f = write_jsonl(tmp_path / "c.jsonl", ['{"kind": "capture", "duration": NaN}'])
    (case,) = cases_mod.load_cases(f)
    assert case.request is None
    assert cases_mod.prepare_request(case, model={"tau_max": 5}) == case.text


def test_overrides_the_command_line_wins():
    own = {"kind": "capture", "model": {"tau_max": 3.0, "m_r": 50.0}, "grid": {"intervals": 40, "method": "x"},
           "timeout": 9.0}
    r = cases_mod.merge_overrides(own, model={"tau_max": 5.0}, model_base={"tau_max": 4.5, "J_in": 1e-3, "m_r": 45.0},
                                timeout=2.0, grid={"intervals": 20})
    assert r["model"] == {"tau_max": 5.0, "m_r": 50.0, "J_in": 1e-3}  # file < request < --set
    assert r["grid"] == {"intervals": 20, "method": "x"} and r["timeout"] == 2.0
    assert own["model"] == {"tau_max": 3.0, "m_r": 50.0}  # not mutated
    assert cases_mod.merge_overrides({"kind": "align", "model": "bad"}, model={"a": 1})["model"] == "bad"


# -- batch ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_batch_of_mixed_cases_records_every_status(tmp_path, fake_log):
    f = write_jsonl(tmp_path / "cases.jsonl", [req("ok#1"), req("infeasible#1"), "{broken", req("raise#1"),
                                                req("crash#1"), req("ok#2")])
    cases = cases_mod.load_cases(f)
    assert [c.name for c in cases] == ["ok_1", "infeasible_1", "line-0003", "raise_1", "crash_1", "ok_2"]
    out = tmp_path / "out"
    res = run_local(cases, out, jobs=2, plan=FAKE, progress=False)
    assert not res.interrupted and res.missing == [] and res.skipped == [] and res.failure is None
    assert sorted(res.planned) == sorted(c.name for c in cases)
    by = {r["case"]: r for r in res.rows}
    assert [r["case"] for r in res.rows] == [c.name for c in cases]  # CASES order
    assert by["ok_1"]["status"] == by["ok_2"]["status"] == "solved"
    assert by["infeasible_1"]["status"] == "infeasible" and "torque limit" in by["infeasible_1"]["detail"]
    assert by["line-0003"]["status"] == "error" and by["line-0003"]["code"] == "invalid_request"
    assert by["raise_1"]["code"] == "internal" and "RuntimeError: fake planner failure" in by["raise_1"]["detail"]
    assert by["crash_1"]["code"] == "internal"
    assert "worker process solving this request exited with code 70" in by["crash_1"]["detail"]
    # One result file per case, each a reply; the summary CSV has them all, units in the headers.
    for c in cases:
        reply = json.loads((out / f"{c.name}.json").read_text())
        assert reply["status"] == by[c.name]["status"]
    with (out / "summary.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["case"] for r in rows] == [c.name for c in cases]
    solved = fake_plan_reply(req("ok#1"))
    fake_log.write_text("".join(line + "\n" for line in fake_log.read_text().splitlines()[:-1]))  # not a worker's
    assert float(rows[0]["horizon [s]"]) == solved["horizon"]
    assert float(rows[0]["tau_peak [N m]"]) == max(solved["peaks"]["tau"])
    assert float(rows[0]["closing_speed [m/s]"]) == pytest.approx(0.08)
    assert float(rows[0]["payload_mass [kg]"]) == 12000.0
    assert not list(out.glob("*.part"))
    # Every case that passed validation reached a worker exactly once (the crash too); the
    # broken line was refused without a solve, as the service refuses it.
    assert sorted(fake_calls(fake_log)) == sorted(["ok#1", "infeasible#1", "raise#1", "crash#1", "ok#2"])
    table = summary.format_table(res.rows)
    assert "6 cases: 2 solved, 1 infeasible, 3 error" in table
    assert table.splitlines()[0].split()[:3] == ["case", "status", "horizon"]


@pytest.mark.slow
def test_batch_resumes_recomputing_only_what_is_missing(tmp_path, fake_log):
    f = write_jsonl(tmp_path / "cases.jsonl", [req(f"ok#{i}") for i in range(5)])
    cases = cases_mod.load_cases(f)
    out = tmp_path / "out"
    run_local(cases, out, jobs=2, plan=FAKE, progress=False)
    assert len(fake_calls(fake_log)) == 5
    (out / "ok_3.json").unlink()
    (out / "ok_1.json").write_text('{"status": "solv')  # a torn file counts as not done
    fake_log.unlink()
    res = run_local(cases, out, jobs=2, plan=FAKE, progress=False)
    assert sorted(fake_calls(fake_log)) == ["ok#1", "ok#3"]
    assert sorted(res.planned) == ["ok_1", "ok_3"] and sorted(res.skipped) == ["ok_0", "ok_2", "ok_4"]
    assert [r["status"] for r in res.rows] == ["solved"] * 5
    fake_log.unlink()
    res = run_local(cases, out, jobs=2, plan=FAKE, progress=False)
    assert fake_calls(fake_log) == [] and res.planned == []


@pytest.mark.slow
def test_kill_after_replaces_a_hung_worker(tmp_path, fake_log):
    """A hung case is killed at --kill-after; the cases after it, on the replaced worker, are
    not charged the new worker's start (on a loaded machine it takes seconds, far more than the
    1 s limit): their clock starts when the worker is ready."""
    lines = [req("hang#1"), req("ok#1"), req("hang#2"), req("ok#2"), req("ok#3")]
    cases = cases_mod.load_cases(write_jsonl(tmp_path / "c.jsonl", lines))
    res = run_local(cases, tmp_path / "out", jobs=1, plan=FAKE, kill_after=1.0, progress=False)
    by = {r["case"]: r for r in res.rows}
    for name in ("hang_1", "hang_2"):
        assert by[name]["status"] == "error" and by[name]["code"] == "timeout"
        assert "hard limit of 1 s" in by[name]["detail"]
    assert [by[n]["status"] for n in ("ok_1", "ok_2", "ok_3")] == ["solved"] * 3
    # Three worker processes: the first, and one replacement per hung case.
    assert len(fake_pids(fake_log)) == 3


@pytest.mark.slow
def test_overrides_reach_the_plan_function(tmp_path, fake_log):
    cases = cases_mod.load_cases(write_jsonl(tmp_path / "c.jsonl", [req("echo", model={"m_r": 50.0})]))
    res = run_local(cases, tmp_path / "out", jobs=1, plan=FAKE, model={"tau_max": 5.0},
                          timeout=3.0, grid={"intervals": 20}, progress=False)
    reply = json.loads((tmp_path / "out" / "echo.json").read_text())
    echo = reply["echo"]  # the validated request the worker got (service.testing.request_view)
    assert echo["model"] == {"m_r": 50.0, "tau_max": 5.0}
    assert echo["timeout"] == 3.0 and echo["grid"]["intervals"] == 20
    assert 0 < reply["budget"] <= 3.0  # the solve's budget is the request's timeout
    assert res.rows[0]["status"] == "solved"
    kept = json.loads((tmp_path / "out" / "requests" / "echo.json").read_text())
    # the request as planned is kept beside its result: it is the one the worker got
    assert request_view(parse(kept)) == echo


@pytest.mark.slow
def test_progress_lines_off_a_terminal(tmp_path, fake_log, capsys):
    cases = cases_mod.load_cases(write_jsonl(tmp_path / "c.jsonl", [req("ok#1"), req("infeasible#1")]))
    run_local(cases, tmp_path / "out", jobs=1, plan=FAKE)  # stderr is not a terminal here
    err = capsys.readouterr().err.splitlines()
    assert err == ["batch: 1/2 ok_1: solved (1 solved, 0 infeasible, 0 error)",
                   "batch: 2/2 infeasible_1: infeasible (1 solved, 1 infeasible, 0 error)"]
    run_local(cases, tmp_path / "out2", jobs=1, plan=FAKE, progress=False)
    assert capsys.readouterr().err == ""


def test_progress_without_tqdm_prints_lines_even_when_asked_for_a_bar(tmp_path, fake_log, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm -> ModuleNotFoundError
    cases = cases_mod.load_cases(write_jsonl(tmp_path / "c.jsonl", [req("ok#1")]))
    run_local(cases, tmp_path / "out", jobs=1, plan=FAKE, progress=True)
    assert capsys.readouterr().err.splitlines() == ["batch: 1/1 ok_1: solved (1 solved, 0 infeasible, 0 error)"]


def test_a_plan_function_that_cannot_start_fails_the_run_without_recording(tmp_path):
    cases = cases_mod.load_cases(write_jsonl(tmp_path / "c.jsonl", [req("ok#1")]))
    res = run_local(cases, tmp_path / "out", jobs=1, plan="service.testing:no_such_plan", progress=False)
    assert res.failure and "no_such_plan" in res.failure and res.missing == ["ok_1"] and res.rows == []
    assert not (tmp_path / "out" / "ok_1.json").exists()


def test_remote_batch_goes_through_plan_many_in_chunks(tmp_path, monkeypatch):
    """ZenohPlanMany hands service.client.plan_many (here a stand-in) chunks of requests and yields their replies
    as each chunk is answered; the batch records them."""
    from service import client

    seen = []

    def plan_many(requests, **options):
        seen.append(len(requests))
        options["served_by"][:] = ["zid-a"] * len(requests)
        return [fake_plan_reply(r) if not str(r.get("id")).startswith(("raise", "crash"))
                else {"status": "error", "error": {"code": "busy", "message": "full", "field": None}}
                for r in requests]

    monkeypatch.setattr(client, "plan_many", plan_many)
    cases = cases_mod.load_cases(write_jsonl(tmp_path / "c.jsonl", [req(f"ok#{i}") for i in range(5)] + [req("raise")]))
    runner = batch.ZenohPlanMany(session=None, chunk=2)
    res = run_batch(cases, tmp_path / "out", runner, progress=False)
    assert seen == [2, 2, 2] and runner.served == ["zid-a"] * 6
    assert [r["status"] for r in res.rows] == ["solved"] * 5 + ["error"]
    assert res.rows[-1]["code"] == "busy"

    # A transport that fails stops the run without recording anything more: a rerun sends again.
    calls_seen = []

    def broken(requests, **options):
        calls_seen.append(len(requests))
        if len(calls_seen) == 2:
            raise ConnectionError("no router")
        return [fake_plan_reply(r) for r in requests]

    monkeypatch.setattr(client, "plan_many", broken)
    more = cases_mod.load_cases(write_jsonl(tmp_path / "d.jsonl", [req(f"ok#{i}") for i in range(5)]))
    res = run_batch(more, tmp_path / "out2", batch.ZenohPlanMany(session=None, chunk=2), progress=False)
    assert res.failure == "ConnectionError: no router" and not res.interrupted
    assert [r["case"] for r in res.rows] == ["ok_0", "ok_1"] and res.missing == ["ok_2", "ok_3", "ok_4"]
    assert sorted(p.name for p in (tmp_path / "out2").glob("ok_*.json")) == ["ok_0.json", "ok_1.json"]


@pytest.mark.slow
def test_the_local_runner_yields_replies_as_they_come_and_stops(fake_log):
    """A reply that is ready comes before one still being solved; stop() kills the worker of the hung one, and
    the next call starts new workers."""
    with batch.LocalPlanMany(2, plan=FAKE) as runner:
        replies = runner([req("hang#1"), req("ok#1"), "{broken"])
        first = [next(replies), next(replies)]
        assert sorted(i for i, _ in first) == [1, 2]  # the refusal comes without a worker, ok#1 while hang#1 hangs
        assert {i: r["status"] for i, r in first} == {1: "solved", 2: "error"}
        wait_until(lambda: len(fake_pids(fake_log)) == 2, "both workers to take a case")
        pids = fake_pids(fake_log)
        assert len(pids) == 2 and runner.stop() == []  # nothing had finished unyielded
        assert not any(alive(p) for p in pids)
        assert [r["status"] for _, r in runner([req("ok#2")])] == ["solved"]
    assert sorted(fake_calls(fake_log)) == ["hang#1", "ok#1", "ok#2"]


@pytest.mark.slow
def test_retry_errors_replans_failures_but_not_refusals(tmp_path, fake_log):
    cases = cases_mod.load_cases(write_jsonl(tmp_path / "c.jsonl", [req("ok#1"), req("raise#1"), "{bad"]))
    out = tmp_path / "out"
    run_local(cases, out, jobs=1, plan=FAKE, progress=False)
    fake_log.unlink()
    run_local(cases, out, jobs=1, plan=FAKE, progress=False)
    assert fake_calls(fake_log) == []
    res = run_local(cases, out, jobs=1, plan=FAKE, progress=False, retry_errors=True)
    assert fake_calls(fake_log) == ["raise#1"] and res.planned == ["raise_1"]


_INTERRUPTIBLE = """
import signal, sys
sys.path[:0] = [{root!r}]
from planner.analyses.cases import load_cases
from planner.analyses.runner import run_batch
from service.batch import LocalPlanMany
from service.testing import fake_plan
cases = load_cases({cases!r})
with LocalPlanMany(2, plan=fake_plan) as runner:
    res = run_batch(cases, {out!r}, runner, progress=False)
signal.signal(signal.SIGINT, signal.SIG_IGN)  # a press after the batch returned is not the batch's
print("INTERRUPTED" if res.interrupted else "DONE", len(res.rows), len(res.missing), flush=True)
sys.exit(130 if res.interrupted else 0)
"""


@pytest.mark.parametrize("presses", [1, 2], ids=["one Ctrl-C", "two Ctrl-C"])
@pytest.mark.slow
def test_ctrl_c_stops_cleanly_keeping_what_is_done_and_rerun_resumes(tmp_path, fake_log, presses):
    """SIGINT to the whole process group, as a terminal's Ctrl-C does, while two workers hang;
    a second press right after the first must not lose what is done either."""
    lines = [req("ok#1"), req("ok#2"), req("hang#1"), req("hang#2"), req("ok#3")]
    f = write_jsonl(tmp_path / "cases.jsonl", lines)
    out = tmp_path / "out"
    script = _INTERRUPTIBLE.format(root=str(ROOT), cases=str(f), out=str(out))
    # Interrupted once both workers are inside a hung case: ok#1, ok#2 done, hang#1, hang#2 taken.
    code, stdout, stderr = interrupt(
        [sys.executable, "-c", script], lambda: sorted(fake_calls(fake_log)) == ["hang#1", "hang#2", "ok#1", "ok#2"],
        "both workers inside a hung case", presses=presses)
    assert code == 130, stderr
    assert stdout.split() == ["INTERRUPTED", "2", "3"]
    assert "Traceback" not in stderr  # workers ignore SIGINT; the parent handles it
    assert sorted(p.name for p in out.glob("*.json")) == ["ok_1.json", "ok_2.json"]
    assert not list(out.glob("*.part"))
    rows = summary.read_summary(out / "summary.csv")
    assert [r["case"] for r in rows] == ["ok_1", "ok_2"]
    # No worker survived the interruption (both were inside a hang).
    pids = fake_pids(fake_log)
    assert len(pids) == 2 and not any(alive(p) for p in pids)
    # Rerun: only the three missing cases are planned (the hung ones stopped by --kill-after).
    fake_log.unlink()
    res = run_local(cases_mod.load_cases(f), out, jobs=2, plan=FAKE, kill_after=1.0, progress=False)
    assert sorted(fake_calls(fake_log)) == ["hang#1", "hang#2", "ok#3"]
    assert [r["case"] for r in res.rows] == ["ok_1", "ok_2", "hang_1", "hang_2", "ok_3"]
    assert [r["status"] for r in res.rows] == ["solved", "solved", "error", "error", "solved"]


# -- reply files ---------------------------------------------------------------------------------
def test_reply_round_trips_through_json_npz_and_csv(tmp_path):
    r = fake_reply("rt")
    for ext in ("json", "npz"):
        p = replyfiles.write_reply(r, tmp_path / f"r.{ext}")
        back = replyfiles.read_reply(p)
        assert back == json.loads(json.dumps(r)), ext
    p = replyfiles.write_reply(r, tmp_path / "r.csv")
    with p.open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert len(rows) == 1 + N_SAMPLES and rows[0][:2] == ["t [s]", "alpha_1 [rad]"]
    assert len(rows[0]) == 1 + 6 * 6 + 4 + 1
    # Every header carries its unit.
    assert {"tau_1 [N m]", "alpha_dot_6 [rad/s]", "x_c [m]", "psi [rad]", "v_x [m/s]", "omega_z [rad/s]",
            "leg_length_3 [m]", "axial [N]", "lateral [N]", "bending [N m]", "torsion [N m]", "phase [-]"} <= set(rows[0])
    col = {h: i for i, h in enumerate(rows[0])}
    data = np.array(rows[1:], dtype=float)
    np.testing.assert_array_equal(data[:, col["t [s]"]], r["t"])  # repr() of floats: exact round trip
    np.testing.assert_array_equal(data[:, col["tau_3 [N m]"]], np.asarray(r["tau"])[:, 2])
    np.testing.assert_array_equal(data[:, col["theta [rad]"]], np.asarray(r["pose"])[:, 4])
    np.testing.assert_array_equal(data[:, col["torsion [N m]"]], np.asarray(r["interface_load"])[:, 3])
    np.testing.assert_array_equal(data[:, col["phase [-]"]], r["phase"])
    meta = json.loads((tmp_path / "r.meta.json").read_text())
    assert meta["status"] == "solved" and meta["verification"] == r["verification"]
    assert [f"{c} [{meta['units'][c]}]" for c in meta["columns"]] == rows[0]
    assert meta["units"]["tau_1"] == "N m" and meta["units"]["psi"] == "rad"
    assert "tau" not in meta
    # The .csv reads back, with its .meta.json, to the same reply.
    assert replyfiles.read_reply(p) == json.loads(json.dumps(r))
    with pytest.raises(ValueError, match="unknown output extension"):
        replyfiles.write_reply(r, tmp_path / "r.txt")


def test_read_reply_of_a_csv_needs_its_meta_and_reads_the_unitless_headers_of_old_files(tmp_path):
    r = fake_reply("old")
    p = replyfiles.write_reply(r, tmp_path / "r.csv")
    lines = p.read_text().splitlines()
    header = [h.split(" [", 1)[0] for h in lines[0].split(",")]
    p.write_text("\n".join([",".join(header)] + lines[1:]) + "\n")  # as written before the units
    meta = json.loads((tmp_path / "r.meta.json").read_text())
    del meta["arrays"]
    (tmp_path / "r.meta.json").write_text(json.dumps(meta))
    assert replyfiles.read_reply(p) == json.loads(json.dumps(r))
    (tmp_path / "r.meta.json").unlink()
    with pytest.raises(ValueError, match="needs its r.meta.json"):
        replyfiles.read_reply(p)


def test_output_paths_are_checked_before_any_work(tmp_path):
    assert replyfiles.check_output_path(tmp_path / "new" / "r.npz") == tmp_path / "new" / "r.npz"
    with pytest.raises(ValueError, match=r"unknown format '\.txt': use \.json, \.npz, \.csv"):
        replyfiles.check_output_path(tmp_path / "r.txt")
    with pytest.raises(ValueError, match="is a folder"):
        replyfiles.check_output_path(tmp_path)
    (tmp_path / "plain").write_text("a file, not a folder")
    with pytest.raises(ValueError, match="is not a folder"):  # refused whoever runs it, root too
        replyfiles.check_output_path(tmp_path / "plain" / "sub" / "r.json")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a folder without write permission")
def test_output_paths_in_read_only_folders_are_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(ValueError, match="not writable"):
            replyfiles.check_output_path(ro / "r.json")
    finally:
        ro.chmod(0o700)


def test_read_reply_refuses_what_is_not_a_reply(tmp_path):
    (tmp_path / "a.json").write_text('{"t": [0, 1]}')
    (tmp_path / "b.json").write_text('{"status": "solved", "objective": NaN}')
    (tmp_path / "c.json").write_bytes(b"\x89PNG\r\n")
    (tmp_path / "d.txt").write_text("t,alpha_1\n0,1\n")
    (tmp_path / "e.npz").write_bytes(b"not a zip")
    for name, match in (("a.json", "not a reply"), ("b.json", "not valid JSON"), ("c.json", "not"),
                        ("d.txt", r"read from \.json, \.npz, or \.csv"), ("e.npz", "not a readable .npz")):
        with pytest.raises(ValueError, match=match):
            replyfiles.read_reply(tmp_path / name)


def test_summary_lines_of_each_status():
    lines = summary.summarize_reply(fake_reply("s1"))
    text = "\n".join(lines)
    assert lines[0] == "status        solved   (id s1)"
    assert "horizon       6.000 s   sequence: capture 0.00-3.00 s, align 3.00-6.00 s" in text
    assert "peak |tau|    legs 1-6: 0.600  0.700  0.800  0.900  1.000  1.100 N m   limit 4 N m (28 %)" in text
    assert "axial 1200.0/3000 N (40 %)" in text and "torsion 20.0/1000 N m (2 %)" in text
    assert "solve time    0.042 s, build 0.800 s, 17 iterations, hermite-simpson, 20 intervals" in text
    assert "verification  pose error 0.002 mm, angle error 5.73e-05 deg, limit excess 0 %, input links 1.00e-07 " \
           "(rad or rad/s): passed" in text and text.endswith("passed")
    inf = summary.summarize_reply(fake_plan_reply({"id": "infeasible"}))
    assert inf[0].startswith("status        infeasible") and "reason        fake: the torque limit" in inf[1]
    # A refused request: what the planner's reply carries (no solve ran, nothing verified),
    # and only the lines that apply.
    err = summary.summarize_reply({"status": "error", "id": "r7", "reason": None, "objective": None,
                                   "error": {"code": "invalid_request", "message": "must be 6 numbers",
                                             "field": "start.pose"},
                                   "verification": {"max_state_error": None, "max_limit_violation": None},
                                   "solver": {"status": None, "iterations": 0, "solve_time": 0.0}})
    assert err == ["status        error   (id r7)",
                   "error         invalid_request [field start.pose]: must be 6 numbers"]


def test_violations_print_with_their_units():
    ver = {"max_state_error": 1e-7, "max_limit_violation": 0.05, "passed": False,
           "limit_violations": {"torque": 0.05, "speed": 0.0, "stroke_min": 0.01, "singularity": 0.2},
           "worst": {"torque": {"value": 4.2, "limit": 4.0, "leg": 3, "t": 1.25},
                     "speed": {"value": 1.0, "limit": 2.0, "leg": 1, "t": 0.0},
                     "stroke_min": {"value": 0.396, "limit": 0.4, "leg": 2, "t": 3.0},
                     "singularity": {"value": 0.08, "limit": 0.1, "leg": None, "t": 2.5}}}
    line = summary.verification_line(ver)
    assert "limit excess 5 %" in line
    assert "torque 4.2 N m > 4 N m (+5 %, leg 3, t 1.25 s)" in line
    assert "stroke_min 0.396 m < 0.4 m (-1 %, leg 2, t 3.00 s)" in line
    assert "singularity 0.08 det ratio < 0.1 det ratio (-20 %, t 2.50 s)" in line
    assert "speed" not in line and line.endswith("FAILED")


def test_summary_csv_headers_carry_units_and_old_files_read_back(tmp_path):
    rows = [summary.summary_row(cases_mod.Case("c1", "x", "{}", req("c1", start={
        "pose": [0.5, 0.0, 0.0, 0.0, 0.0, 0.0],
        "velocity": [-0.1, 0.0, 0.0, math.radians(0.2), math.radians(0.2) / math.sqrt(2),
                     math.radians(0.2) / math.sqrt(2)]})), fake_reply("c1"))]
    p = summary.write_summary(rows, tmp_path / "summary.csv")
    with p.open(newline="") as fh:
        header = next(csv.reader(fh))
    assert header[:2] == ["case", "status"] and "horizon [s]" in header and "tau_peak [N m]" in header
    assert {"roll_rate_deg_s [deg/s]", "tilt_rate_deg_s [deg/s]", "omega_norm [deg/s]"} <= set(header)
    assert all("[" in h for h in header if h not in ("case", "status", "code", "detail", "kind",
                                                     "iterations", "passed", "file"))
    back = summary.read_summary(p)
    assert back[0]["horizon"] == 6.0 and back[0]["case"] == "c1"
    # An --rate of 0.2 deg/s: 0.2 about x and 0.2 combined about y, z; |omega| is 0.2 sqrt 2.
    assert back[0]["roll_rate_deg_s"] == pytest.approx(0.2) and back[0]["tilt_rate_deg_s"] == pytest.approx(0.2)
    assert back[0]["rate_deg_s"] == pytest.approx(0.2 * math.sqrt(2))
    old = tmp_path / "old.csv"
    old.write_text("case,status,horizon,tau_peak,closing_speed\nc1,solved,6.0,1.1,0.1\n")
    assert summary.read_summary(old) == [{"case": "c1", "status": "solved", "horizon": 6.0, "tau_peak": 1.1,
                                         "closing_speed": 0.1}]


def test_peaks_fall_back_to_the_arrays():
    r = fake_reply()
    del r["peaks"]
    p = summary.summary_peaks(r)
    np.testing.assert_allclose(p["tau"], np.max(np.abs(r["tau"]), axis=0))
    assert p["interface"]["axial"] == pytest.approx(1200.0)


# -- plots ---------------------------------------------------------------------------------------

@pytest.mark.slow
def test_plot_reply_writes_a_png_of_the_plan(tmp_path):
    p = tmp_path / "sub" / "plan.png"
    fig = plot_reply(fake_reply("fig"), p)
    assert len(fig.axes) >= 8  # the Figure comes back too (a notebook shows it inline)
    w, h = png_size(p)
    assert (w, h) == (1800, 2175)  # 12 x 14.5 in at 150 dpi
    # Eight panels of curves: far more than a blank canvas (which compresses to a few kB).
    assert p.stat().st_size > 60_000


def test_plot_reply_refuses_a_reply_without_samples(tmp_path):
    with pytest.raises(ValueError, match="no trajectory"):
        plot_reply({"status": "infeasible", "reason": "x"}, tmp_path / "x.png")


def test_plot_envelope_from_a_summary(tmp_path):
    rows = []
    for i, (v, m) in enumerate([(0.05, 5000), (0.05, 25000), (0.1, 5000), (0.1, 25000)] * 2):
        rows.append({"case": f"c{i}", "status": "solved" if (v, m) != (0.1, 25000) else "infeasible",
                     "closing_speed": v, "payload_mass": float(m), "lateral_offset": 0.1 * (i % 2),
                     "lateral_speed": 0.04, "tilt_deg": 4.0 * (i % 2), "roll_deg": 0.0, "rate_deg_s": 0.2})
    summary.write_summary(rows, tmp_path / "summary.csv")
    p = tmp_path / "env.png"
    plot_envelope(summary.read_summary(tmp_path / "summary.csv"), p)
    assert png_size(p) == (1800, 1350)
    with pytest.raises(ValueError, match="contact conditions"):
        plot_envelope([{"case": "x", "status": "solved"}], tmp_path / "y.png")


def test_matplotlib_is_not_imported_by_the_offline_machinery():
    code = ("import sys, planner.analyses.cases, planner.reports.replyfiles, planner.reports.summary, planner.analyses.envelope, service.batch, "
            "planner.reports.plot; print('matplotlib' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.stdout.strip() == "False", r.stderr


# -- envelope grid -------------------------------------------------------------------------------
def test_envelope_grid_spans_every_combination():
    got = []

    def contact_request(closing_speed, lateral_offset=(0, 0), lateral_speed=(0, 0), misalignment=(0, 0, 0),
                        rates=(0, 0, 0), payload_mass=0.0, kind="capture"):
        got.append((closing_speed, lateral_offset, lateral_speed, misalignment, rates, payload_mass, kind))
        return {"kind": kind, "start": {"pose": [0.5, *lateral_offset, *misalignment]}}

    grid = envelope.EnvelopeSweep(azimuth=(0.0, 90.0))
    reqs = envelope.envelope_cases(grid, contact_request, model={"tau_max": 5.0}, request_grid={"intervals": 20})
    assert grid.size() == 2 * 2 * 2 * 2 * 2 * 2 * 2 * 3 == len(reqs) == 384
    assert len({r["id"] for r in reqs}) == len(reqs)
    assert all(r["model"] == {"tau_max": 5.0} and r["grid"] == {"intervals": 20} for r in reqs)
    assert {g[0] for g in got} == {0.05, 0.10} and {g[5] for g in got} == {5000.0, 12000.0, 25000.0}
    # Offset along the azimuth, tilt split along 45 deg: pitch = yaw = tilt / sqrt 2.
    (s, off, lat, mis, rates, m, kind) = next(g for g in got if g[1][1] > 0.09 and g[2][1] > 0 and g[3][1] > 0)
    assert off == pytest.approx((0.0, 0.10), abs=1e-15) and lat == pytest.approx((0.0, 0.04), abs=1e-15)
    assert mis[1] == pytest.approx(math.radians(4.0) / math.sqrt(2)) == pytest.approx(mis[2])
    combined = math.degrees(math.hypot(mis[1], mis[2]))
    assert combined == pytest.approx(4.0)
    # Rates: roll 0.2 deg/s, and 0.2 deg/s combined pitch/yaw along the tilt's direction.
    rate = next(g[4] for g in got if g[4][0] > 0)
    r = math.radians(0.2)
    assert rate == pytest.approx((r, r / math.sqrt(2), r / math.sqrt(2)))


def test_write_cases_is_json_lines(tmp_path):
    p = cases_mod.write_cases([{"kind": "capture", "id": "a"}, {"kind": "align"}], tmp_path / "c.jsonl")
    assert [c.name for c in cases_mod.load_cases(p)] == ["a", "line-0002"]
    with pytest.raises(ValueError):
        cases_mod.write_cases([{"x": float("nan")}], tmp_path / "d.jsonl")


def test_a_sweep_of_negative_magnitudes_is_refused_naming_the_condition():
    assert set(envelope.CONDITIONS) == {f.name for f in dataclasses.fields(envelope.EnvelopeSweep)} - {"kind"}
    for name, (unit, magnitude, _) in envelope.CONDITIONS.items():
        if magnitude:
            with pytest.raises(ValueError, match=f"{name}: values must be >= 0 {unit}"):
                envelope.EnvelopeSweep(**{name: (0.1, -0.1)})
        else:
            assert getattr(envelope.EnvelopeSweep(**{name: (-1.0,)}), name) == (-1.0,)  # signed: allowed


def test_pretty_json_is_plain_json_with_vectors_on_one_line():
    from planner.reports.text import pretty_json

    obj = {"pose": np.array([0.5, 0.0, -0.02]), "M": np.eye(2), "n": np.int64(3), "empty": {}, "s": "x"}
    text = pretty_json(obj)
    assert json.loads(text) == {"pose": [0.5, 0.0, -0.02], "M": [[1.0, 0.0], [0.0, 1.0]], "n": 3, "empty": {}, "s": "x"}
    assert '  "pose": [0.5, 0.0, -0.02],' in text.splitlines() and "    [1.0, 0.0]," in text.splitlines()
