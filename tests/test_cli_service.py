"""cli.py serve / query / batch --via zenoh / bench through the runner.

query and batch --via zenoh talk to a real service instance (service.serve.main in a thread,
with the service's own stand-in planner service.testing.fake_plan in its worker process) on
loopback with multicast scouting off: the Zenoh path is real, only the solve is not. One slow
test runs ``cli.py serve`` as a subprocess with the real planner and stops it with SIGINT.
bench is tested with stand-in sections (sys.modules), so that it neither depends on which
bench modules exist yet nor runs a real benchmark here.
"""
from __future__ import annotations

import json
import socket
import sys
import threading
import types
from pathlib import Path

import pytest

import cli
from helpers import interrupt, run, run_cli
from planner.reports import summary

import zenoh  # noqa: E402

from service import client  # noqa: E402
from service.testing import fake_plan, free_port, valid_request  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def service():
    """One planner instance on a free loopback port, planning with the service's fake."""
    from service import serve

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    ready, stop = threading.Event(), threading.Event()
    errors: list[BaseException] = []

    def target():
        try:
            serve.main(listen=[endpoint], workers=1, plan=fake_plan, ready=ready, stop=stop)
        except BaseException as exc:  # noqa: BLE001 - reported by the fixture
            errors.append(exc)
            ready.set()

    th = threading.Thread(target=target, daemon=True)
    th.start()
    assert ready.wait(120), "the service did not start"
    assert not errors, errors
    yield endpoint
    stop.set()
    th.join(60)


def write(path: Path, obj) -> Path:
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return path


def test_query_prints_the_summary_and_saves_the_reply(service, capsys, tmp_path):
    req = write(tmp_path / "r.json", valid_request(id="q-1"))
    code, out, err = run(capsys, "query", req, "--connect", service, "-o", tmp_path / "reply.json", "--wait", "30")
    assert code == 0, err
    assert out.startswith("status        solved   (id q-1)")
    assert "peak |tau|" in out and "verification" in out
    assert json.loads((tmp_path / "reply.json").read_text())["id"] == "q-1"
    code, out, _ = run(capsys, "query", req, "--connect", service, "--json")
    assert code == 0 and json.loads(out)["status"] == "solved"


@pytest.mark.slow
def test_query_timeout_is_the_solve_budget_and_wait_the_reply_wait(service, capsys, tmp_path):
    """--timeout goes into the request (the solve's budget, as in plan and batch); --wait is how
    long the client waits. The fake echoes the request it got and the budget it was given."""
    req = write(tmp_path / "e.json", valid_request(id="echo"))
    code, out, err = run(capsys, "query", req, "--connect", service, "--timeout", "7", "--wait", "30", "--json")
    assert code == 0, err
    reply = json.loads(out)
    assert reply["echo"]["timeout"] == 7.0 and 0 < reply["budget"] <= 7.0
    # A solve longer than --wait: the client stops waiting (exit 4), whatever the budget.
    slow = write(tmp_path / "s.json", valid_request(id="sleep:3"))
    code, out, _ = run(capsys, "query", slow, "--connect", service, "--timeout", "10", "--wait", "0.5")
    assert code == cli.EXIT_ERROR and out.startswith("status        error   (id sleep:3)")
    # The next tests find the single worker free: a request queued behind the slow one is
    # answered once it is done.
    assert client.plan(valid_request(id="drain"), connect=service, timeout=60)["status"] == "solved"


def test_query_keeps_the_id_of_an_error(service, capsys, tmp_path):
    bad = write(tmp_path / "b.json", {"kind": "dock", "id": "bad-1", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}})
    code, out, _ = run(capsys, "query", bad, "--connect", service)
    assert code == cli.EXIT_INVALID
    assert out.splitlines()[0] == "status        error   (id bad-1)"
    assert out.splitlines()[1].startswith("error         invalid_request [field kind]")


def test_query_exit_codes_follow_the_reply(service, capsys, tmp_path):
    code, out, _ = run(capsys, "query", write(tmp_path / "i.json", valid_request(id="infeasible")), "--connect", service)
    assert code == cli.EXIT_INFEASIBLE and "reason        fake: the torque limit is too low" in out
    # Refused by the service's validation (the real planner.request.parse): exit 2, field named.
    bad = write(tmp_path / "b.json", {"kind": "dock", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}})
    code, out, _ = run(capsys, "query", bad, "--connect", service)
    assert code == cli.EXIT_INVALID and "error         invalid_request [field kind]" in out
    code, out, _ = run(capsys, "query", write(tmp_path / "x.json", valid_request(id="raise")), "--connect", service)
    assert code == cli.EXIT_ERROR and out.splitlines()[1].startswith("error         internal")


def test_query_without_a_service_is_an_error(capsys, tmp_path):
    req = write(tmp_path / "r.json", valid_request())
    # Nothing listening: the session cannot open.
    code, out, err = run(capsys, "query", req, "--connect", f"tcp/127.0.0.1:{free_port()}", "--wait", "1")
    assert code == cli.EXIT_ERROR and out == ""
    assert "dockplan query: error: query failed" in err and "Unable to connect" in err
    # A Zenoh peer without a planner: the query goes out and nobody answers.
    import zenoh
    from service.testing import loopback_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(loopback_config("peer", listen=[endpoint])):
        code, out, _ = run(capsys, "query", req, "--connect", endpoint, "--wait", "1")
    assert code == cli.EXIT_ERROR
    assert "error         timeout" in out and "no planner answered" in out


def test_batch_via_zenoh_files_every_case_with_its_status_and_code(service, capsys, tmp_path):
    cases = tmp_path / "cases.jsonl"
    cases.write_text("\n".join([json.dumps(valid_request(id="a")), json.dumps(valid_request(id="infeasible")),
                                "{not json", json.dumps(valid_request(id="raise")),
                                json.dumps(valid_request(id="b"))]) + "\n")
    out = tmp_path / "out"
    code, stdout, err = run(capsys, "batch", cases, "-o", out, "--via", "zenoh", "--connect", service, "--no-progress")
    assert code == 0, err
    rows = {r["case"]: r for r in summary.read_summary(out / "summary.csv")}
    assert {k: r["status"] for k, r in rows.items()} == {
        "a": "solved", "infeasible": "infeasible", "line-0003": "error", "raise": "error", "b": "solved"}
    assert rows["line-0003"]["code"] == "invalid_request" and rows["raise"]["code"] == "internal"
    assert "5 cases: 2 solved, 1 infeasible, 2 error" in stdout
    (out / "b.json").unlink()
    code, stdout, _ = run(capsys, "batch", cases, "-o", out, "--via", "zenoh", "--connect", service, "--no-progress")
    assert code == 0 and "(1 planned now, 4 already done)" in stdout


def test_batch_via_zenoh_without_a_service_records_nothing(capsys, tmp_path):
    cases = write(tmp_path / "c.jsonl", json.dumps(valid_request(id="a")) + "\n")
    out = tmp_path / "out"
    code, _, err = run(capsys, "batch", cases, "-o", out, "--via", "zenoh", "--connect",
                       f"tcp/127.0.0.1:{free_port()}", "--no-progress")
    assert code == cli.EXIT_ERROR and "cannot open a Zenoh session" in err
    assert not (out / "a.json").exists()
    # Reachable, but no planner on the prefix: nothing recorded, so that a rerun sends again.
    import zenoh
    from service.testing import loopback_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(loopback_config("peer", listen=[endpoint])):
        code, _, err = run(capsys, "batch", cases, "-o", out, "--via", "zenoh", "--connect", endpoint, "--no-progress")
    assert code == cli.EXIT_ERROR and "the service did not take the batch" in err and "no live instance" in err
    assert not (out / "a.json").exists() and "1 cases not done" in err


def test_serve_passes_its_flags_to_the_service(capsys, monkeypatch):
    """serve calls service.serve.main with keyword arguments the real main accepts."""
    import inspect

    from service import serve

    real = inspect.signature(serve.main)
    seen = []
    monkeypatch.setattr(serve, "main", lambda **kw: seen.append(kw) or 0)
    port = free_port()
    code, _, err = run(capsys, "serve", "--mode", "router", "--listen", f"tcp/127.0.0.1:{port}", "--listen",
                       "tls/127.0.0.1:7448", "--connect", "tcp/10.0.0.1:7447", "--prefix", "dockplan/port1",
                       "--workers", "2", "--queue", "0", "--config", "z.json5")
    assert code == 0, err
    assert seen == [dict(mode="router", listen=[f"tcp/127.0.0.1:{port}", "tls/127.0.0.1:7448"],
                         connect=["tcp/10.0.0.1:7447"], prefix="dockplan/port1", workers=2, queue=0,
                         config="z.json5")]
    real.bind(**seen[0])  # every keyword is one of service.serve.main's
    code, _, err = run(capsys, "serve", "--queue", "-1")
    assert code == 2 and "--queue" in err and "at least 0" in err


def test_serve_refuses_an_address_in_use_before_starting(capsys, monkeypatch):
    from service import serve

    monkeypatch.setattr(serve, "main", lambda **kw: pytest.fail("the service must not start"))
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        code, out, err = run(capsys, "serve", "--listen", endpoint)
    assert code == cli.EXIT_INVALID and out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"cannot listen on {endpoint}: the address is already in use" in err and "--listen" in err


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:", "tcp/127.0.0.1:http", "tcp/:7447", "tls/127.0.0.1:70000"])
def test_serve_refuses_a_malformed_listen_endpoint(capsys, monkeypatch, endpoint):
    from service import serve

    monkeypatch.setattr(serve, "main", lambda **kw: pytest.fail("the service must not start"))
    code, _, err = run(capsys, "serve", "--listen", endpoint)
    assert code == cli.EXIT_INVALID and err.count("\n") == 1
    assert f"--listen {endpoint}: not an endpoint" in err and "HOST:PORT" in err


def test_serve_reports_a_zenoh_error_in_one_line(capsys, monkeypatch):
    from service import serve

    def fail(**kw):
        raise zenoh.ZError("invalid locator at /root/.cargo/zenoh/src/lib.rs:62.")

    monkeypatch.setattr(serve, "main", fail)
    code, _, err = run(capsys, "serve", "--listen", "udp/127.0.0.1:7447")
    assert code == cli.EXIT_INVALID and err.count("\n") == 1 and "Traceback" not in err
    assert "cannot start the service: ZError: invalid locator (check --listen" in err


def test_serve_reports_a_service_that_cannot_open(capsys, monkeypatch):
    """service.serve.main raises ServeError (a RuntimeError naming the endpoint) when Zenoh cannot open."""
    from service import serve

    def fail(**kw):
        raise serve.ServeError("cannot open the Zenoh session on tcp/127.0.0.1:9: Address already in use")

    monkeypatch.setattr(serve, "main", fail)
    code, _, err = run(capsys, "serve", "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert code == cli.EXIT_INVALID and "Traceback" not in err and err.count("\n") == 1
    assert "tcp/127.0.0.1:9: Address already in use" in err and "--listen" in err


def test_serve_help_states_the_defaults(capsys):
    from service.settings import settings

    code, out, _ = run(capsys, "serve", "--help")
    st = settings()
    text = " ".join(out.split())
    assert code == 0 and st["zenoh"]["default_listen"] in text and f"a queue of {st['pool']['queue']}" in text
    code, out, _ = run(capsys, "query", "--help")
    assert f"default {st['client']['timeout']:g} s" in " ".join(out.split())


def test_batch_flags_mean_one_thing_per_mode(capsys, tmp_path):
    cases = write(tmp_path / "c.jsonl", json.dumps(valid_request(id="a")) + "\n")
    for flag, value in (("--jobs", "2"), ("--kill-after", "5")):
        code, _, err = run(capsys, "batch", cases, "-o", tmp_path / "o", "--via", "zenoh", flag, value)
        assert code == 2 and f"{flag} needs --via local" in err and "--per-instance" in err
    for flag, value in (("--per-instance", "2"), ("--wait", "5"), ("--prefix", "x")):
        code, _, err = run(capsys, "batch", cases, "-o", tmp_path / "o", flag, value)
        assert code == 2 and f"{flag} needs --via zenoh" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_cli_serve_subprocess_with_the_real_planner(tmp_path):
    """`cli.py serve` on loopback, queried by `cli.py query` once it answers, then stopped by
    SIGINT (exit 0)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    req = write(tmp_path / "align.json", {"kind": "align", "id": "e2e", "start": {"pose": [0.45, 0.03, 0, 0, 0.02, 0]},
                                          "grid": {"intervals": 20}})
    queried: list = []

    def served() -> bool:  # up (it answers its info query), then queried once
        try:
            client.service_info(connect=endpoint, timeout=1.0)
        except (client.ServiceError, zenoh.ZError):  # not answering yet / not listening yet
            return False
        queried.append(run_cli("query", req, "--connect", endpoint, "--wait", "90"))
        return True

    code, _, stderr = interrupt([sys.executable, ROOT / "cli.py", "serve", "--listen", endpoint, "--workers", "1"],
                                served, "the service to come up and answer the query")
    (r,) = queried
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("status        solved   (id e2e)")
    assert code == 0, stderr


# -- bench -----------------------------------------------------------------------------------
def test_bench_prints_tables_and_names_missing_sections(capsys, monkeypatch, tmp_path):
    table = {"title": "models: cost of one call", "columns": ["quantity", "time [us]"],
             "rows": [["inverse_dynamics", 12.5], ["build", 310.0]], "notes": "median of 1000"}
    calls = []
    fake = types.ModuleType("models.bench")
    fake.run = lambda *, quick=False: calls.append(quick) or [table]
    monkeypatch.setitem(sys.modules, "models.bench", fake)
    monkeypatch.setitem(sys.modules, "service.bench", None)  # import fails: section unavailable
    code, out, err = run(capsys, "bench", "--quick", "--only", "models", "--only", "service", "--json", tmp_path / "b.json")
    assert calls == [True]
    assert code == cli.EXIT_ERROR  # a selected section did not run
    assert "models: cost of one call" in out and "inverse_dynamics" in out and "12.5" in out and "median of 1000" in out
    assert "section service unavailable" in err and "no figures for it" in err
    assert "planner" not in out
    saved = json.loads((tmp_path / "b.json").read_text())
    assert saved["unavailable"] == ["service"] and saved["tables"][0]["rows"][0] == ["inverse_dynamics", 12.5]
    code, out, _ = run(capsys, "bench", "--only", "models")
    assert code == 0 and calls == [True, False]


def test_bench_section_that_fails_is_reported(capsys, monkeypatch):
    fake = types.ModuleType("planner.bench")

    def boom(*, quick=False):
        raise RuntimeError("no solver")

    fake.run = boom
    monkeypatch.setitem(sys.modules, "planner.bench", fake)
    code, out, err = run(capsys, "bench", "--only", "planner")
    assert code == cli.EXIT_ERROR and out == "" and "section planner failed: RuntimeError: no solver" in err
