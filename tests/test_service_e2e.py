"""The service end to end with the real planner: a flight-software mockup, bad input, a killed worker.

One instance started as ``cli.py serve`` starts it (service.serve.main: a peer listening on a
free loopback port, multicast scouting off), one worker process with the real planner
(planner.api.plan_request), and a Zenoh client session connected to it. Problems are kept
small (10 collocation intervals per phase) so that the suite stays quick on 2 cores.
"""
from __future__ import annotations

import json
import os
import signal
import threading

import numpy as np
import pytest
import zenoh

from helpers import WAIT, cpu_seconds, wait_until
from service import client, protocol

pytestmark = pytest.mark.slow

GRID = {"intervals": 10}
# CPU time [s] a worker has spent on a request once it is surely working on it (its reply to the
# previous one sent, it waits for the next without using the CPU); the victim below takes seconds.
BUSY_CPU = 0.3
# Ring at rest / coaxial, as the planner verifies them: 0.5 mm and 0.05 deg (the accuracy a
# capture plan must keep to be flown), with a factor 2 for the re-sampled end point.
POS_TOL, ANG_TOL = 1e-3, 2 * 8.726646259971648e-4


def ask(live, request, timeout=WAIT):
    return client.plan(request, session=live["session"], timeout=timeout)


def check_limits(reply, info):
    """The plan within the model's torque limit and sampled from 0, increasing."""
    t = np.asarray(reply["t"])
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    assert np.max(np.abs(reply["tau"])) <= info["model"]["tau_max"] * (1 + 1e-3)  # 0.1 %: planner limit_tolerance


def test_info_names_the_model_and_the_instance(live):
    info = live["info"]
    assert set(info["kinds"]) >= {"capture", "align", "retract", "sequence"}
    assert info["digest"] and info["model"]["tau_max"] > 0
    assert info["instance"]["workers"] == 1 and info["instance"]["leader"] is True


def test_flight_software_mockup_capture_then_align_then_retract(live):
    """At contact: capture (in 4096-byte parts, as a zenoh-pico client takes them), then align,
    then retract, each from where the previous plan ended, each reply checked."""
    from planner.contact import contact_request
    from planner.verify import check_reply

    info = live["info"]
    capture = contact_request(0.05, lateral_offset=(0.02, -0.01), misalignment=(0.01, 0.02, -0.01),
                              payload_mass=2000.0, id="fsw-capture")
    capture.update(grid=GRID, timeout=60.0, reply={"max_bytes": 4096})
    raw = list(live["session"].get("dockplan/plan", payload=json.dumps(capture).encode(),
                                   consolidation=zenoh.ConsolidationMode.NONE, timeout=WAIT))
    assert raw and all(r.ok is not None for r in raw), [json.loads(r.err.payload.to_bytes()) for r in raw if r.err]
    assert all(len(r.ok.payload.to_bytes()) <= 4096 for r in raw) and len(raw) > 1
    cap = protocol.join(json.loads(r.ok.payload.to_bytes()) for r in raw)
    assert cap["status"] == "solved" and cap["id"] == "fsw-capture" and cap["verification"]["passed"]
    check_limits(cap, info)
    assert np.allclose(cap["velocity"][-1], 0.0, atol=POS_TOL)  # the relative motion brought to rest
    # an independent re-simulation of the reassembled plan
    assert check_reply(cap, capture)["passed"]

    end = cap["pose"][-1]
    align = {"kind": "align", "id": "fsw-align", "start": {"pose": end}, "grid": GRID, "timeout": 60.0,
             "payload": capture["payload"]}
    al = ask(live, align)
    assert al["status"] == "solved" and al["id"] == "fsw-align" and al["verification"]["passed"]
    check_limits(al, info)
    assert np.allclose(al["pose"][0], end, atol=1e-9)
    assert np.allclose(al["pose"][-1][1:3], 0.0, atol=POS_TOL) and np.allclose(al["pose"][-1][3:], 0.0, atol=ANG_TOL)
    assert np.allclose(al["velocity"][-1], 0.0, atol=POS_TOL)  # at rest, coaxial (x is free: service/API.md)

    retract = {"kind": "retract", "id": "fsw-retract", "start": {"pose": al["pose"][-1]}, "grid": GRID,
               "timeout": 60.0, "payload": capture["payload"], "reply": {"fields": ["t", "tau", "pose"]}}
    rt = ask(live, retract)
    assert rt["status"] == "solved" and rt["verification"]["passed"]
    assert "alpha" not in rt and "velocity" not in rt  # reply.fields honoured
    check_limits(rt, info)
    assert rt["pose"][-1][0] == pytest.approx(info["model"]["x_retracted"], abs=POS_TOL)


BAD = [
    (b"\x00\x01 not json", None),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, NaN, 0]}}', "start.pose[4]"),
    (b'{"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0], "velocity": [1e999, 0, 0, 0, 0, 0]}}',
     "start.velocity[0]"),
    (json.dumps({"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0]}}).encode(), "start.pose"),
    (json.dumps({"kind": "capture"}).encode(), "start"),
    (json.dumps({"kind": "berth", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}}).encode(), "kind"),
    (json.dumps({"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "speed": 1}).encode(), "speed"),
    (json.dumps({"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "grid": {"intervals": "many"}}).encode(),
     "grid.intervals"),
    (json.dumps({"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "payload": {"mass": -5}}).encode(),
     "payload.mass"),
    (json.dumps({"kind": "capture", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "pad": "x" * (5 << 20)}).encode(), None),
]


def test_bad_input_of_every_kind_is_refused_naming_the_field_and_the_service_goes_on(live):
    for payload, field in BAD:
        with pytest.raises(client.PlanError) as info:
            ask(live, payload, timeout=30.0)
        assert info.value.code == "invalid_request", info.value.reply
        assert info.value.field == field, info.value.reply
    ok = ask(live, {"kind": "retract", "id": "still-here", "start": {"pose": [0.5, 0, 0, 0, 0, 0]}, "grid": GRID})
    assert ok["status"] == "solved" and ok["id"] == "still-here"


def test_a_request_past_its_timeout_is_answered_timeout(live):
    from planner import default_request

    req = default_request()
    req.update(id="too-slow", timeout=0.05)
    with pytest.raises(client.PlanError) as info:
        ask(live, req)
    assert info.value.code == "timeout" and info.value.reply["id"] == "too-slow"


def test_a_worker_killed_mid_solve_fails_its_request_and_the_next_is_served(live):
    from planner import default_request

    zid = live["info"]["instance"]["zid"]
    # A shape no worker has built (the warm-up builds the default ones): a 200-interval sequence
    # takes seconds to build and solve, so the kill lands mid-solve.
    req = default_request()
    req.update(id="victim", timeout=60.0, grid={"intervals": 200})
    box: dict = {}

    def send():
        try:
            box["reply"] = ask(live, req)
        except client.ServiceError as exc:
            box["error"] = exc

    pids: list = [None]

    def ready() -> bool:  # None while a worker is being replaced (and warming up: using the CPU)
        pids[:] = client.service_info(session=live["session"], instance=zid)["instance"]["worker_pids"]
        return pids[0] is not None

    wait_until(ready, "a ready worker")
    pid = pids[0]
    idle = cpu_seconds(pid)
    th = threading.Thread(target=send)
    th.start()
    # The request is in the worker once the worker works: an idle worker uses no CPU time.
    wait_until(lambda: cpu_seconds(pid) > idle + BUSY_CPU, "the worker to take the request")
    os.kill(pid, signal.SIGKILL)
    th.join(WAIT)
    assert "error" in box, box
    assert box["error"].code == "internal" and "signal 9" in box["error"].message
    after = ask(live, {"kind": "align", "id": "next", "start": {"pose": [0.5, 0.01, 0, 0, 0, 0.01]}, "grid": GRID})
    assert after["status"] == "solved" and after["id"] == "next"
    assert client.service_info(session=live["session"])["instance"]["worker_pids"][0] != pid
