"""Service benchmarks: overhead of a round trip on loopback, throughput with 1 and 2 workers.

``run(quick=False)`` starts planner instances in this process (peers listening on a free
loopback port, multicast scouting off), a Zenoh client session connected to them, and
returns its tables ({title, columns, rows, notes}, as every section of ``cli.py bench``):

* **start-up** (full run only; :func:`startup`): a fresh instance's time to ready (its workers
  warmed up before its token) and its first plan's round trip against the steady one (target:
  at most 2x).

* **overhead**: round-trip time of ``GET dockplan/plan`` from the client, and the same minus
  the time the plan function took in the worker (reported by the service in the reply's
  attachment): what the service adds (Zenoh both ways, validation, the hand-off to the worker
  process, encoding). Measured with an instant stand-in plan function
  (service.testing.fake_plan, a reply of real size) and with the real planner on a small
  problem; one request at a time, after warm-up.
* **throughput**: plans per second of a batch of real captures sent with
  :func:`service.client.plan_many` to one instance with 1 and with 2 workers.
"""
from __future__ import annotations

import contextlib
import json
import multiprocessing
import time
from typing import Any, Iterator

import numpy as np
import zenoh

from planner.contact import contact_request, default_request

from . import client, protocol
from .handler import WorkerPlan
from .serve import Service, make_config
from .testing import fake_plan, free_port

__all__ = ["run", "startup"]

# A small real problem for the overhead: a retract on 10 intervals (milliseconds of Ipopt).
SMALL = {"kind": "retract", "start": {"pose": [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]}, "grid": {"intervals": 10}}


def _capture(i: int) -> dict[str, Any]:
    """Distinct captures of the same shape (one NLP build per worker), 20 intervals."""
    req = contact_request(0.04 + 0.002 * (i % 10), lateral_offset=(0.01 * (i % 3), -0.005 * (i % 2)),
                          misalignment=(0.005 * (i % 4), 0.0, -0.004), id=f"bench-{i}")
    req["grid"] = {"intervals": 20}
    return req


def _serve(endpoint: str, workers: int, plan: WorkerPlan | None, ready, stop) -> None:
    """A planner instance in a process of its own (the client's GIL stays out of the figures)."""
    kw = {} if plan is None else {"plan": plan}
    svc = Service(make_config(listen=[endpoint]), prefix="bench", workers=workers, queue=workers, **kw).start()
    try:
        ready.set()
        stop.wait()
    finally:
        svc.close(grace=0.0)


@contextlib.contextmanager
def _instance(workers: int, plan: WorkerPlan | None = None) -> Iterator[zenoh.Session]:
    """A client session to a fresh instance with ``workers`` workers, in its own process."""
    ctx = multiprocessing.get_context("spawn")
    ep = f"tcp/127.0.0.1:{free_port()}"
    ready, stop = ctx.Event(), ctx.Event()
    proc = ctx.Process(target=_serve, args=(ep, workers, plan, ready, stop))  # not daemonic: it has workers
    proc.start()
    try:
        end = time.monotonic() + 300.0
        while not ready.wait(0.1):
            if not proc.is_alive() or time.monotonic() > end:
                raise RuntimeError(f"the bench's planner instance did not start (exit code {proc.exitcode})")
        with client.open_session(connect=ep) as s:
            end = time.monotonic() + 60.0
            while not client.discover(session=s, prefix="bench", timeout=1.0):
                if time.monotonic() > end:
                    raise RuntimeError("the bench's planner instance is not reachable")
            yield s
    finally:
        stop.set()
        proc.join(60.0)
        if proc.is_alive():
            proc.kill()


def _pct(x: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(x), q))


def _one(session: zenoh.Session, payload: bytes) -> tuple[float, bytes, dict[str, Any]]:
    """Time to the reply's bytes [s], the bytes and the attachment of one request."""
    t0 = time.perf_counter()
    for reply in session.get("bench/plan", payload=payload, encoding=zenoh.Encoding.APPLICATION_JSON,
                             consolidation=zenoh.ConsolidationMode.NONE, timeout=60.0):
        dt = time.perf_counter() - t0
        if reply.ok is None:
            raise RuntimeError(f"bench request failed: {reply.err.payload.to_bytes()[:200]!r}")
        return dt, reply.ok.payload.to_bytes(), protocol.decode(reply.ok.attachment.to_bytes())
    raise RuntimeError("no reply to a bench request")


def _round_trips(session: zenoh.Session, request: dict[str, Any], n: int) -> dict[str, Any]:
    payload = json.dumps(request).encode()
    for _ in range(max(3, n // 20)):  # warm-up: routes, the worker's solver build, caches
        _one(session, payload)
    rtt, plan, dec, svc, size = [], [], [], [], 0
    for _ in range(n):
        dt, body, att = _one(session, payload)
        t0 = time.perf_counter()
        protocol.decode(body)
        dec.append(time.perf_counter() - t0)
        rtt.append(dt)
        plan.append(float(att["plan_time"]))
        svc.append(float(att["service_time"]))
        size = len(body)
    over = [r - p for r, p in zip(rtt, plan)]
    ms = 1e3
    return {"n": n, "bytes": size, "rtt50": _pct(rtt, 50) * ms, "rtt99": _pct(rtt, 99) * ms,
            "plan50": _pct(plan, 50) * ms, "over50": _pct(over, 50) * ms, "over99": _pct(over, 99) * ms,
            "dec50": _pct(dec, 50) * ms,
            "in50": _pct([a - p for a, p in zip(svc, plan)], 50) * ms}


def _overhead(quick: bool) -> dict[str, Any]:
    rows = []
    for label, plan, request, n in (
            ("stand-in plan (instant), 81 samples", fake_plan, {"kind": "align", "id": "o",
             "start": {"pose": [0.5, 0, 0, 0, 0, 0]}}, 50 if quick else 500),
            ("real planner: retract, 10 intervals", None, SMALL, 20 if quick else 200)):
        with _instance(1, plan) as s:
            r = _round_trips(s, request, n)
        rows.append([label, r["n"], r["bytes"], round(r["rtt50"], 3), round(r["rtt99"], 3), round(r["plan50"], 3),
                     round(r["over50"], 3), round(r["over99"], 3), round(r["in50"], 3), round(r["dec50"], 3)])
    return {"title": "service: round trip on loopback, one request at a time",
            "columns": ["case", "requests", "reply bytes", "RTT p50 [ms]", "RTT p99 [ms]", "plan p50 [ms]",
                        "overhead p50 [ms]", "overhead p99 [ms]", "of which in service p50 [ms]",
                        "client decode p50 [ms]"],
            "rows": rows,
            "notes": "RTT: from the query to the reply's bytes at the client; overhead = RTT minus the time of the "
                     "plan function and the reply's encoding in the worker (from the reply's attachment): Zenoh "
                     "both ways, request validation, the pipe to and from the worker process (\"in service\": from "
                     "the query's arrival in the serving process to its reply, less the plan). Target: under "
                     "2 ms p50. The client's JSON decoding of the reply comes on top (last column). One "
                     "instance with 1 worker in its own process; the client connected to it on tcp/127.0.0.1."}


def _throughput(quick: bool) -> dict[str, Any]:
    per = 3 if quick else 10
    rows, base = [], None
    for workers in (1, 2):
        with _instance(workers) as s:
            client.plan_many([_capture(10_000 + i) for i in range(workers)], session=s, prefix="bench",
                             per_instance=workers)  # warm-up: one NLP build per worker
            reqs = [_capture(i) for i in range(per * workers)]
            t0 = time.perf_counter()
            replies = client.plan_many(reqs, session=s, prefix="bench", per_instance=workers)
            wall = time.perf_counter() - t0
        solved = sum(r.get("status") == "solved" for r in replies)
        solve = [r["solver"]["solve_time"] for r in replies if isinstance(r.get("solver"), dict)
                 and r["solver"].get("solve_time") is not None]
        rate = len(reqs) / wall
        base = base or rate
        rows.append([workers, len(reqs), solved, round(wall, 3), round(rate, 3),
                     round(float(np.median(solve)), 4) if solve else None, round(rate / base, 2)])
    return {"title": "service: throughput of a batch of captures (plan_many, one instance)",
            "columns": ["workers", "requests", "solved", "wall [s]", "plans/s", "Ipopt solve p50 [s]", "speed-up"],
            "rows": rows,
            "notes": "captures of one shape (20 intervals, contact conditions varied), after one warm-up request "
                     "per worker; as many requests in flight as workers. On 2 cores the 2-worker speed-up is "
                     "bounded by 2 and by whatever else runs on the machine (the service's own process, Zenoh)."}


def startup(quick: bool = False) -> dict[str, Any]:
    """A fresh instance (1 worker, warm-up on): time to ready, its first capture of the default
    shape against the steady round trip of the same request."""

    n = 3 if quick else 9
    payload = json.dumps(dict(default_request(), kind="capture", id="startup")).encode()
    t0 = time.perf_counter()
    with _instance(1) as s:
        ready = time.perf_counter() - t0
        first, _, att = _one(s, payload)
        steady = [_one(s, payload)[0] for _ in range(n)]
    med = float(np.median(steady))
    ratio = first / med
    return {"title": "service: start-up of a fresh instance and its first plan (default capture, 40 intervals)",
            "columns": ["ready after [s]", "first plan RTT [ms]", f"steady RTT median of {n} [ms]", "first / steady",
                        "target", "first plan_time [ms]"],
            "rows": [[round(ready, 2), round(first * 1e3, 1), round(med * 1e3, 1), round(ratio, 2),
                      "met (<= 2)" if ratio <= 2 else "NOT met (<= 2)", round(float(att["plan_time"]) * 1e3, 1)]],
            "notes": "ready: process start to the liveliness token reaching the client, the worker's warm-up included "
                     "(default shapes built with compiled blocks from ~/.cache/dockplan, or compiled on an empty "
                     "cache, and solved once)."}


def run(*, quick: bool = False) -> list[dict[str, Any]]:
    """The service's bench tables: overhead and throughput, and (not in a quick run) start-up."""
    return [_overhead(quick), _throughput(quick)] + ([] if quick else [startup(quick)])
