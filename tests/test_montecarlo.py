"""Dispersion studies (planner.analyses.montecarlo, ``cli.py montecarlo``).

The design is checked against the distributions themselves (Kolmogorov-Smirnov distance of
the drawn values from each target CDF), the intervals against closed forms and their defining
equations, the report against the per-sample reply files read back independently, and the
run's interruption and resumption as tests/test_cli_batch.py checks the batch's: with a plan
function of this module (:func:`study_plan`, run in the batch's worker processes) whose answer
is chosen by the sample, so that every path is deterministic and fast.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from helpers import fake_calls, interrupt, run_cli, wait_until
from planner.analyses import montecarlo as mc
from planner.limits import LIMITS
from planner.reports.summary import read_summary
from service import batch
from service.handler import Job, Planned
from service.testing import FAKE_LOG_ENV, fake_reply, fake_stored, request_view

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "planner" / "examples" / "dispersion.toml"
LIMIT_VALUES = {"tau_max": 4.0, "alpha_dot_max": 100.0, "axial_max": 3000.0}

NOMINAL = {"kind": "capture", "id": "mc",
           "start": {"pose": [0.5, 0.0, 0.0, 0.0, 0.0, 0.0], "velocity": [-0.1, 0.0, 0.0, 0.0, 0.0, 0.0]},
           "payload": {"mass": 12000.0, "inertia": [24000.0, 48000.0, 48000.0], "com": [3.0, 0.0, 0.0]}}


def study(**dispersions) -> mc.Study:
    return mc.study_from_dict({"nominal": NOMINAL, "dispersions": dispersions or {
        "closing_speed": {"distribution": "uniform", "low": 0.05, "high": 0.2},
        "payload_mass": {"distribution": "truncnormal", "sigma": 2000.0, "low": 8000.0, "high": 16000.0}}})


def study_plan(job: Job) -> Planned:
    """The test plan function (the workers' contract): an id ending in a sample number listed in
    $HANG hangs; otherwise infeasible above 0.16 m/s of closing speed; else solved, with the
    torque, speed and axial load at fixed fractions of their limits set by the closing speed v
    [m/s]: torque 20 v, speed 5 v, axial 4 v (fractions of 4 N m, 100 rad/s, 3000 N)."""
    rid = str(job.request.id or "")
    log = os.environ.get(FAKE_LOG_ENV)
    if log:
        with open(log, "a", encoding="utf-8") as fh:
            fh.write(f"{rid} {os.getpid()}\n")
    tail = rid.rsplit("-", 1)[-1]
    if tail.isdigit() and str(int(tail)) in os.environ.get("HANG", "").split(","):
        while True:
            time.sleep(3600)
    v = -job.request.problem.start_velocity[0]
    if v > 0.16:
        return Planned(reply={"status": "infeasible", "id": rid, "reason": "Ipopt: Infeasible_Problem_Detected; "
                              "binding: interface axial load: 3001.0 N (axial_max = 3000 N) at t = 1.0 s"})
    r = fake_reply(request_view(job.request))
    r["verification"]["worst"] = {
        "torque": {"value": 4.0 * 20 * v, "limit": 4.0, "leg": 1, "t": 0.0},
        "speed": {"value": 100.0 * 5 * v, "limit": 100.0, "leg": 2, "t": 0.0},
        "axial": {"value": 3000.0 * 4 * v, "limit": 3000.0, "leg": None, "t": 0.1},
        "stroke_min": {"value": 0.44, "limit": 0.4, "leg": 3, "t": 1.0}}
    return Planned(reply=r, solved=fake_stored(r))


PLAN = study_plan


@pytest.fixture
def log(fake_log, monkeypatch):
    """The call log of :func:`study_plan` (conftest's fake_log), no sample hanging."""
    monkeypatch.setenv("HANG", "")
    monkeypatch.syspath_prepend(str(ROOT / "tests"))  # the workers import this module
    return fake_log


# -- the study file ------------------------------------------------------------------------------
def test_the_example_study_reads():
    s = mc.load_study(EXAMPLE)
    assert "closing_speed" in s.quantities and "payload_mass" in s.quantities
    assert s.nominal["kind"] == "capture"
    # The truncated normal of the closing speed takes the nominal's 0.14 m/s as its mean.
    d = {x.quantity: x for x in s.dispersions}["closing_speed"]
    assert d.mean == pytest.approx(0.14)


@pytest.mark.parametrize("disp,match", [
    ({"spin": {"distribution": "normal", "sigma": 1}}, r"dispersions.spin: unknown quantity"),
    ({"closing_speed": {"distribution": "cauchy"}}, r"dispersions.closing_speed.distribution"),
    ({"closing_speed": {"distribution": "normal"}}, r"dispersions.closing_speed.sigma: missing"),
    ({"closing_speed": {"distribution": "normal", "sigma": 0}}, r"sigma: must be positive"),
    ({"closing_speed": {"distribution": "uniform", "low": 1, "high": 1}}, r"high \(1.0\) must exceed low"),
    ({"closing_speed": {"distribution": "uniform", "low": 0, "high": 1, "mean": 0.5}},
     r"closing_speed.mean: not a parameter of a uniform"),
    ({"closing_speed": {"distribution": "truncnormal", "sigma": 0.1, "low": 0.2, "high": 0.3}},
     r"mean: 0.1 is outside"),
    ({"omega_x": {"distribution": "normal", "sigma": "a"}}, r"omega_x.sigma: must be a finite number"),
])
def test_bad_dispersions_are_refused_naming_the_field(disp, match):
    with pytest.raises(mc.StudyError, match=match):
        mc.study_from_dict({"nominal": NOMINAL, "dispersions": disp})


def test_bad_nominal_and_files_are_refused(tmp_path):
    with pytest.raises(mc.StudyError, match=r"nominal.start.pose"):
        mc.study_from_dict({"nominal": {"kind": "capture", "start": {"pose": [1, 2]}},
                            "dispersions": {"closing_speed": {"distribution": "normal", "sigma": 0.1}}})
    with pytest.raises(mc.StudyError, match="unknown field 'dispersion'"):
        mc.study_from_dict({"nominal": NOMINAL, "dispersion": {}})
    f = tmp_path / "s.toml"
    f.write_text("[nominal\n")
    with pytest.raises(mc.StudyError, match="not TOML"):
        mc.load_study(f)


# -- the design ----------------------------------------------------------------------------------
@pytest.mark.parametrize("sampler", mc.SAMPLERS)
def test_the_design_follows_each_distribution(sampler):
    s = study(closing_speed={"distribution": "uniform", "low": 0.05, "high": 0.2},
              pitch={"distribution": "normal", "mean": 0.01, "sigma": 0.02},
              payload_mass={"distribution": "truncnormal", "sigma": 3000.0, "low": 9000.0, "high": 14000.0})
    n = 256
    v = mc.draw(s, n, seed=7, sampler=sampler)
    assert v.shape == (n, 3) and np.all(np.isfinite(v))
    targets = [stats.uniform(0.05, 0.15).cdf, stats.norm(0.01, 0.02).cdf,
               stats.truncnorm((9000 - 12000) / 3000, (14000 - 12000) / 3000, loc=12000, scale=3000).cdf]
    for j, cdf in enumerate(targets):
        # A random sample of 256 has a KS distance of about 0.05-0.08; a space-filling design
        # lands much closer: 0.02 fails a design that is not the distribution.
        assert stats.kstest(v[:, j], cdf).statistic < 0.02, j
    assert 0.05 <= v[:, 0].min() and v[:, 0].max() <= 0.2 and 9000 <= v[:, 2].min() and v[:, 2].max() <= 14000
    assert np.array_equal(v, mc.draw(s, n, seed=7, sampler=sampler))  # seeded
    assert not np.array_equal(v, mc.draw(s, n, seed=8, sampler=sampler))


def test_sample_requests_put_each_quantity_in_its_field():
    s = study(closing_speed={"distribution": "uniform", "low": 0.05, "high": 0.2},
              pitch={"distribution": "normal", "sigma": 0.02},
              payload_mass={"distribution": "uniform", "low": 6000.0, "high": 24000.0},
              **{"model.tau_max": {"distribution": "uniform", "low": 3.0, "high": 5.0}})
    values = np.array([[0.12, -0.01, 24000.0, 4.5]])
    [r] = mc.sample_requests(s, values)
    assert r["start"]["velocity"][0] == -0.12 and r["start"]["pose"][4] == -0.01
    assert r["payload"]["mass"] == 24000.0 and r["payload"]["inertia"] == [48000.0, 96000.0, 96000.0]
    assert r["model"] == {"tau_max": 4.5} and r["id"] == "mc-00001"
    assert NOMINAL["start"]["velocity"][0] == -0.1  # the nominal is not modified


# -- the intervals -------------------------------------------------------------------------------
def test_clopper_pearson_matches_its_closed_forms():
    n, a = 10, 0.05
    assert mc.clopper_pearson_interval(0, n, 0.95) == (0.0, pytest.approx(1 - (a / 2) ** (1 / n), rel=1e-10))
    assert mc.clopper_pearson_interval(n, n, 0.95) == (pytest.approx((a / 2) ** (1 / n), rel=1e-10), 1.0)
    lo, hi = mc.clopper_pearson_interval(7, 20, 0.95)
    # The defining tail probabilities: P(X >= 7 | lo) = P(X <= 7 | hi) = 2.5 %.
    assert stats.binom.sf(6, 20, lo) == pytest.approx(0.025, rel=1e-8)
    assert stats.binom.cdf(7, 20, hi) == pytest.approx(0.025, rel=1e-8)


@pytest.mark.parametrize("k,n", [(15, 16), (0, 8), (40, 100), (64, 64)])
def test_wilson_endpoints_solve_the_score_equation(k, n):
    z = stats.norm.ppf(0.975)
    lo, hi = mc.wilson_interval(k, n, 0.95)
    for p in (lo, hi):
        assert (k / n - p) ** 2 == pytest.approx(z * z * p * (1 - p) / n, abs=1e-12)
    assert lo <= k / n <= hi


# -- a run: the report equals the per-sample results ----------------------------------------------
def run_local(study, n, out, *, jobs=2, kill_after=None, **options):
    """The study on a local worker pool of ``jobs`` workers planning with :func:`study_plan`."""
    with batch.LocalPlanMany(jobs, plan=PLAN, kill_after=kill_after) as runner:
        return mc.run_study(study, n, out, runner, progress=False, **options)


@pytest.mark.slow
def test_the_report_equals_the_per_sample_results_and_a_rerun_skips_them(tmp_path, log):
    s = study()
    out = tmp_path / "mc"
    done = run_local(s, 16, out, seed=3)
    rep = done.report
    values = mc.draw(s, 16, seed=3)
    # Read back independently: the reply files and the batch's summary.csv.
    status = {f.stem: json.loads(f.read_text())["status"] for f in out.glob("sample-*.json")}
    assert len(status) == 16 and sorted(fake_calls(log)) == sorted(f"mc-{k:05d}" for k in range(1, 17))
    solved = sum(v == "solved" for v in status.values())
    infeasible = sum(v == "infeasible" for v in status.values())
    assert solved == int(np.sum(values[:, 0] <= 0.16)) and solved + infeasible == 16
    assert rep["capture"]["probability"] == solved / 16 and rep["capture"]["captured"] == solved
    assert rep["counts"] == {"solved": solved, "infeasible": infeasible, "error": 0, "missing": 0}
    assert {r["case"]: r["status"] for r in read_summary(out / "summary.csv")} == status
    assert json.loads((out / "report.json").read_text()) == json.loads(json.dumps(rep))
    # Margins of the solved samples: 1 - 20 v, 1 - 5 v, 1 - 4 v, and 0.1 for L_min (0.44 against 0.4).
    v_ok = np.sort(values[values[:, 0] <= 0.16, 0])
    for key, slope in (("torque", 20), ("speed", 5), ("axial", 4)):
        m = rep["margins"][key]
        assert m["n"] == solved and sum(m["histogram"]["counts"]) == solved
        assert m["percentiles"]["0"] == pytest.approx(1 - slope * v_ok[-1], abs=1e-12)
        assert m["percentiles"]["100"] == pytest.approx(1 - slope * v_ok[0], abs=1e-12)
    assert rep["margins"]["stroke_min"]["percentiles"]["50"] == pytest.approx(0.1)
    # The worst: the infeasible samples first, then the least torque margin, each with its request.
    worst = rep["worst"]
    n_inf = min(infeasible, len(worst))
    assert all(w["status"] == "infeasible" for w in worst[:n_inf])
    assert all(w["request"]["id"] == w["name"].replace("sample", "mc") for w in worst)
    if len(worst) > n_inf:
        assert worst[n_inf]["min_margin_check"] == "torque"
        assert worst[n_inf]["values"]["closing_speed"] == pytest.approx(v_ok[-1])
    # A rerun plans nothing; another design in the same folder is refused.
    log.unlink()
    again = run_local(s, 16, out, seed=3)
    assert fake_calls(log) == [] and again.result.planned == [] and again.report["capture"] == rep["capture"]
    with pytest.raises(mc.StudyError, match="holds another study or design"):
        run_local(s, 16, out, seed=4)


def test_every_limit_check_is_a_margin_key():
    worst = {c.key: {"value": 1.0, "limit": 2.0} for lim in LIMITS for c in lim.checks}
    m = mc.limit_margins({"verification": {"worst": worst}})
    below = {c.key for lim in LIMITS for c in lim.checks if c.below}
    assert set(m) == set(worst) and below == {"stroke_min", "singularity"}
    assert all(m[k] == (-0.5 if k in below else 0.5) for k in m)


_INTERRUPTIBLE = """
import signal, sys
sys.path[:0] = [{root!r}, {tests!r}]
from planner.analyses import montecarlo as mc
from service.batch import LocalPlanMany
from test_montecarlo import study_plan
s = mc.study_from_dict({study!r})
with LocalPlanMany(2, plan=study_plan) as runner:
    done = mc.run_study(s, 5, {out!r}, runner, seed=1, progress=False)
signal.signal(signal.SIGINT, signal.SIG_IGN)
r = done.result
print("INTERRUPTED" if r.interrupted else "DONE", len(r.rows), len(r.missing), done.report["counts"]["missing"], flush=True)
sys.exit(130 if r.interrupted else 0)
"""


@pytest.mark.slow
def test_ctrl_c_keeps_the_samples_done_and_a_rerun_resumes(tmp_path, log, monkeypatch):
    """SIGINT to the process group while both workers hang in samples 3 and 4, as
    tests/test_cli_batch.py does for a batch: samples 1 and 2 are kept, the report counts 3
    missing, and a rerun plans only those three."""
    monkeypatch.setenv("HANG", "3,4")
    s = study()
    out = tmp_path / "mc"
    data = {"nominal": NOMINAL, "dispersions": {d.quantity: {k: v for k, v in d.to_dict().items() if k != "quantity"}
                                                for d in s.dispersions}}
    script = _INTERRUPTIBLE.format(root=str(ROOT), tests=str(ROOT / "tests"), study=data, out=str(out))
    want = ["mc-00001", "mc-00002", "mc-00003", "mc-00004"]
    code, stdout, stderr = interrupt([sys.executable, "-c", script], lambda: sorted(fake_calls(log)) == want,
                                     "both workers inside a hung sample")
    assert code == 130, stderr
    assert stdout.split() == ["INTERRUPTED", "2", "3", "3"]
    assert "Traceback" not in stderr
    assert sorted(p.name for p in out.glob("sample-*.json")) == ["sample-00001.json", "sample-00002.json"]
    assert json.loads((out / "report.json").read_text())["counts"]["missing"] == 3
    # Rerun: only the three missing samples; the hung ones are stopped by kill_after and charged to
    # their samples as errors, excluded from the probability and said so.
    log.unlink()
    done = run_local(s, 5, out, kill_after=1.0, seed=1)
    assert sorted(fake_calls(log)) == ["mc-00003", "mc-00004", "mc-00005"]
    c = done.report["capture"]
    assert done.report["counts"]["error"] == 2 and c["errors"] == 2 and c["determined"] == 3
    assert {x["name"]: x["status"] for x in done.report["samples"]}["sample-00003"] == "error"
    assert c["if_errors"] == [c["captured"] / 5, (c["captured"] + 2) / 5]


# -- the command line ----------------------------------------------------------------------------
@pytest.mark.slow
def test_cli_montecarlo_with_the_real_planner(tmp_path):
    out = tmp_path / "mc"
    args = ["montecarlo", EXAMPLE, "-n", "4", "-o", out, "--jobs", "2", "--intervals", "10", "--no-progress",
            "--plot", tmp_path / "mc.png"]
    r = run_cli(*args)
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "report.json").read_text())
    status = {f.stem: json.loads(f.read_text())["status"] for f in out.glob("sample-*.json")}
    k = sum(v == "solved" for v in status.values())
    m = k + sum(v == "infeasible" for v in status.values())
    assert len(status) == 4 and rep["capture"]["captured"] == k and rep["capture"]["determined"] == m
    assert rep["capture"]["probability"] == (k / m if m else None)
    assert f"({k}/{m})" in r.stdout and "Wilson" in r.stdout and (tmp_path / "mc.png").stat().st_size > 10_000
    # Each sample was planned as its request says, with the command line's grid on top.
    req = json.loads((out / "requests" / "sample-00001.json").read_text())
    assert req["grid"]["intervals"] == 10
    r2 = run_cli(*args)
    assert r2.returncode == 0 and "0 planned now, 4 already done" in r2.stdout
    r3 = run_cli(*args[:-2], "--seed", "5")
    assert r3.returncode == 2 and "holds another study or design" in r3.stderr


@pytest.mark.slow
def test_cli_montecarlo_refuses_bad_input(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"nominal": NOMINAL, "dispersions": {"closing_speed": {"distribution": "normal"}}}))
    r = run_cli("montecarlo", bad, "-n", "4", "-o", tmp_path / "o")
    assert r.returncode == 2 and "dispersions.closing_speed.sigma: missing" in r.stderr
    r = run_cli("montecarlo", EXAMPLE, "-n", "4", "-o", tmp_path / "o", "--via", "zenoh", "--jobs", "2")
    assert r.returncode == 2 and "--jobs needs --via local" in r.stderr
    r = run_cli("montecarlo", tmp_path / "none.toml", "-n", "4", "-o", tmp_path / "o")
    assert r.returncode == 2 and "cannot read" in r.stderr


# -- over Zenoh: every live instance behind a router -----------------------------------------------
@pytest.mark.slow
def test_both_studies_spread_over_two_instances_behind_a_router(tmp_path, log):
    """A zenoh-python router-mode session as the router (no zenohd), two planner instances of
    one worker each planning with :func:`study_plan`; the dispersion study through the batch's
    Zenoh runner (service.batch.ZenohPlanMany) and the boundary through the same runner: both instances serve,
    and the results
    are those of the same study run locally."""
    import zenoh

    from planner.analyses.boundary import find_boundaries
    from planner.analyses.cases import Case
    from service import client
    from service.serve import Service, make_config
    from service.testing import free_port, loopback_config

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(loopback_config("router", listen=[ep]))
    svcs = [Service(make_config(connect=[ep]), prefix="test/studies", workers=1, queue=1, plan=PLAN) for _ in range(2)]
    try:
        for s in svcs:
            s.start()
        with client.open_session(connect=ep) as session:
            wait_until(lambda: len(client.discover(session=session, prefix="test/studies")) == 2,
                       "both instances to be discovered")
            runner = batch.ZenohPlanMany(session, prefix="test/studies", wait=30)
            s = study()
            done = mc.run_study(s, 16, tmp_path / "remote", runner, seed=3, progress=False)
            assert len(runner.served) == 16 and set(runner.served) == {x.zid for x in svcs}
            local = run_local(s, 16, tmp_path / "local", jobs=1, seed=3)
            assert done.report["capture"] == local.report["capture"] and done.report["margins"] == local.report["margins"]
            runner.served.clear()
            cases = [Case(name=f"b{k}", source="t", text="", request=dict(NOMINAL, id=f"b{k}")) for k in range(2)]
            rows = find_boundaries(cases, runner, tol=0.001, progress=False)
            for r in rows:  # study_plan: infeasible above 0.16 m/s
                assert r.status == "bracketed" and r.bracket[0] <= 0.16 < r.bracket[1] and r.binding == "axial"
            assert set(runner.served) == {x.zid for x in svcs}
    finally:
        for x in svcs:
            x.close(grace=0.0)
        router.close()


@pytest.mark.slow
def test_cli_studies_without_a_reachable_service_exit_4(tmp_path):
    from planner.analyses.cases import write_cases
    from service.testing import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    cases = write_cases([NOMINAL], tmp_path / "c.jsonl")
    for args in (["boundary", cases, "-o", tmp_path / "b.json"], ["montecarlo", EXAMPLE, "-n", "2", "-o", tmp_path / "m"]):
        r = run_cli(*args, "--via", "zenoh", "--connect", ep, "--no-progress")
        assert r.returncode == 4 and "cannot open a Zenoh session" in r.stderr and "Traceback" not in r.stderr
