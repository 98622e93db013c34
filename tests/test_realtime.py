"""Real time: the compiled fixed costs against their interpreted originals, the reply's part 0
within zenoh-pico's 4096 bytes, the hold torque of a replan, the compiled fast path of every
caller, and the plan library's first plans.

Independent computations: the interpreted model Functions for the compiled limit checks and
linearization (to round-off), scipy's balanced-QZ Riccati solver and its matrix exponential for
the gains' own (to 1e-9 relative), the continued reply's own samples (numpy, linear between
them) for the hold torque, cold solves of the same requests for the library's optima.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg

import models
from planner import feedback as fb
from planner import library as plan_library
from planner import verify as ver
from planner.analyses import envelope
from planner.api import plan_request, plan_validated, warm
from planner.bench import cases
from planner.config import Settings, default_settings
from planner.contact import contact_request
from planner.jit import Loaded, jit_mode
from planner.request import parse
from planner.solve import Planner
from service import protocol

GRID = {"intervals": 20}  # enough for these captures to pass verification without refinement


def _settings(jit: bool | str) -> Settings:
    s = default_settings().to_dict()
    s["nlp"]["jit"] = s["simulation"]["jit"] = jit
    return Settings(s, f"planner/settings.toml, jit {jit}")


COMPILED = _settings(True)  # compile what is not cached now (once per machine: then loaded)
INTERPRETED = _settings(False)


@pytest.fixture(scope="module")
def capture():
    """The benchmark's IDSS-corner capture of a 12 t vehicle, solved on compiled blocks."""
    req = parse(dict(cases()["capture"], grid=GRID))
    plan = Planner(COMPILED).solve(req.problem, req.transcription)
    assert plan.status == "solved", plan.reason
    return req, plan


# -- compiled fixed costs ---------------------------------------------------------------------
def _report(plan, pr, settings):
    return ver.limit_report(pr.params, plan.x, plan.tau, np.asarray(pr.payload), pr.constraints, plan.t, settings)


def test_the_compiled_limit_checks_equal_the_interpreted_ones(capture):
    req, plan = capture
    pr = req.problem
    a, b = _report(plan, pr, COMPILED), _report(plan, pr, INTERPRETED)
    assert ver._limit_functions(pr.params, COMPILED, False) is not None  # the compiled path ran
    assert ver._limit_functions(pr.params, INTERPRETED, False) is None
    assert a["violations"].keys() == b["violations"].keys() and a["worst"].keys() == b["worst"].keys()
    for k in a["worst"]:
        wa, wb = a["worst"][k], b["worst"][k]
        assert wa["leg"] == wb["leg"] and wa["t"] == wb["t"] and wa["limit"] == wb["limit"], k
        assert wa["value"] == pytest.approx(wb["value"], rel=1e-12, abs=1e-12), k
        assert a["violations"][k] == pytest.approx(b["violations"][k], abs=1e-12), k
    # beyond a limit too: the same excess from both (a torque limit a third of the plan's peak)
    low = dataclasses.replace(pr.params, tau_max=float(np.abs(plan.tau).max()) / 3)
    ra = ver.limit_report(low, plan.x, plan.tau, np.asarray(pr.payload), pr.constraints, plan.t, COMPILED)
    rb = ver.limit_report(low, plan.x, plan.tau, np.asarray(pr.payload), pr.constraints, plan.t, INTERPRETED)
    assert ra["violations"]["torque"] == pytest.approx(2.0, rel=1e-12) == rb["violations"]["torque"]


def test_a_floating_bases_compiled_checks_equal_the_interpreted_ones():
    req = parse(dict(cases()["capture"], grid={"intervals": 16}, base=envelope.base_of_mass(26000.0)))
    plan = Planner(COMPILED).solve(req.problem, req.transcription)
    assert plan.status == "solved", plan.reason
    pr = req.problem
    payload = ver.problem_samples(pr, plan.phase)[0]
    both = dict(base=pr.base, base_pose=plan.base_pose, base_velocity=plan.base_velocity)
    a = ver.verify(pr.params, plan.t, plan.x, plan.tau, payload, pr.constraints, COMPILED, **both).verification
    b = ver.verify(pr.params, plan.t, plan.x, plan.tau, payload, pr.constraints, INTERPRETED, **both).verification
    assert a.passed and b.passed
    for k, wb in b.worst.items():
        assert a.worst[k]["value"] == pytest.approx(wb["value"], rel=1e-9, abs=1e-12), k


def test_the_compiled_linearization_equals_the_interpreted_one(capture):
    req, plan = capture
    pr = req.problem
    args = (pr.params, np.asarray(pr.payload), plan.x, plan.a, plan.tau)
    A1, B1 = fb.linearization(*args, settings=COMPILED)
    A0, B0 = fb.linearization(*args)
    assert np.abs(A1 - A0).max() <= 1e-12 * np.abs(A0).max() and np.abs(B1 - B0).max() <= 1e-12 * np.abs(B0).max()


def test_the_gains_own_riccati_solver_and_exponential_equal_scipys(capture):
    """The gains' stationary solution (Laub's Schur method) against scipy's balanced QZ, and their
    Paterson-Stockmeyer exponential against scipy's Pade: 1e-9 relative, on the plan's own A, B."""
    req, plan = capture
    pr = req.problem
    A, B = fb.linearization(pr.params, np.asarray(pr.payload), plan.x, plan.a, plan.tau)
    w = fb.Weights.from_settings(default_settings())
    q, r = np.asarray(w.Q), np.asarray(w.R)
    c = 1.0 / math.sqrt(q.max() * r.max())  # as planner.feedback.gains scales them
    Q, R = np.diag(q * c), np.diag(r * c)
    for k in (0, len(A) // 2, len(A) - 1):
        P = fb.stationary_cost(A[k], B[k], Q, R)
        P_ref = scipy.linalg.solve_continuous_are(A[k], B[k], Q, R)
        assert np.abs(P - P_ref).max() <= 1e-9 * np.abs(P_ref).max()
    H = fb._hamiltonian(A[:8], B[:8], np.linalg.inv(R), Q) * -0.03  # about a substep's 4 time constants
    E = fb._expm(H)
    for k in range(len(H)):
        ref = scipy.linalg.expm(H[k])
        assert np.abs(E[k] - ref).max() <= 1e-12 * np.abs(ref).max()


def _taylor_expm(Ms: np.ndarray) -> np.ndarray:
    """The gains' exponential as it was before this pass: the degree-12 Taylor sum term by term,
    scaled to 1-norm 1/2 and squared back."""
    norm = np.abs(Ms).sum(axis=-2).max()
    sq = max(0, math.ceil(math.log2(max(norm, 1e-300) / 0.5)))
    X = Ms / 2.0 ** sq
    E = np.broadcast_to(np.eye(Ms.shape[-1]), Ms.shape).copy()
    term = E.copy()
    for i in range(1, 13):
        term = term @ X / i
        E += term
    for _ in range(sq):
        E = E @ E
    return E


def test_the_compiled_gains_equal_the_interpreted_ones_and_those_before_this_pass(capture, monkeypatch):
    """Compiled linearization, Schur stationary designs and Paterson-Stockmeyer exponentials against
    the interpreted linearization, scipy's CARE and the term-by-term Taylor exponential the gains
    used before: the same gains to 1e-9 relative."""
    req, plan = capture
    pr = req.problem
    f = default_settings()["feedback"]
    args = (pr.params, np.asarray(pr.payload), plan.t, plan.x, plan.a, plan.tau,
            fb.Weights.from_settings(default_settings()), f["substep"])
    kw = dict(max_pole=f["pole_per_cycle"] * f["control_rate"])
    K1, K0 = fb.gains(*args, **kw, settings=COMPILED), fb.gains(*args, **kw)
    assert np.abs(K1 - K0).max() <= 1e-9 * np.abs(K0).max()
    monkeypatch.setattr(fb, "_schur_care", lambda *a: None)  # scipy's solver decides every design
    monkeypatch.setattr(fb, "_expm", _taylor_expm)
    before = fb.gains(*args, **kw)
    assert np.abs(K1 - before).max() <= 1e-9 * np.abs(before).max()


def test_a_loaded_function_is_swapped_for_its_compiled_code_once_cached(tmp_path, monkeypatch):
    import casadi as ca

    monkeypatch.setenv("DOCKPLAN_CACHE", str(tmp_path))
    x = ca.SX.sym("x")
    f = ca.Function("rt_probe", [x], [ca.sin(x) * 2])
    cache = Loaded()
    first = cache.get("probe", lambda: f, COMPILED, "cached")
    assert first is f and not cache.compiled("probe")  # not in the cache: interpreted, nothing compiled
    assert not list(tmp_path.iterdir())
    cache.get("other", lambda: f, COMPILED, "wait")  # compiles it (another key, the same Function)
    second = cache.get("probe", lambda: f, COMPILED, "cached")
    assert second is not f and cache.compiled("probe") and float(second(0.5)) == pytest.approx(2 * math.sin(0.5))
    assert jit_mode("cached") == "cached"


# -- part 0 of a split reply --------------------------------------------------------------------
ID = "port1-0042"  # a deployment's request id (service/API.md's example)


def _head(reply: dict) -> int:
    """The bytes of part 0 with no samples, with the room the plan id takes (service.protocol.split)."""
    return protocol.least_max_bytes(reply)[0] + protocol.PLAN_ID_ROOM


@pytest.mark.parametrize("extra", [
    {"base": {**envelope.base_of_mass(26000.0), "rate_max": 0.02, "angle_max": 0.1}},
    {"faults": [{"leg": 3, "mode": "shorted"}]},
    {"base": {**envelope.base_of_mass(26000.0), "rate_max": 0.02, "angle_max": 0.1},
     "faults": [{"leg": 3, "mode": "shorted"}]},
], ids=["floating", "faulted", "floating-faulted"])
def test_part_0_of_a_floating_or_faulted_reply_fits_zenoh_picos_buffer(extra):
    """Measured: the scalar fields of these replies, the plan id's room included, within 4096 bytes
    (zenoh-pico's default), so that ``reply.max_bytes`` 4096 splits them; the plan's arrays are
    sent at full precision, the diagnostics at 6 significant digits."""
    reply = plan_request(dict(cases()["capture"], grid={"intervals": 16}, id=ID, **extra, reply={"max_bytes": 4096}))
    assert reply["status"] == "solved", reply.get("reason") or reply.get("error")
    assert _head(reply) <= 4096, _head(reply)
    parts = protocol.split(reply, 4096, room=protocol.PLAN_ID_ROOM)
    assert all(len(protocol.encode(p)) + protocol.PLAN_ID_ROOM * (p["part"] == 0) <= 4096 for p in parts)
    assert protocol.join(parts) == reply
    v = reply["verification"]
    assert v["max_pose_error"] == float(f"{v['max_pose_error']:.7g}")  # rounded diagnostics
    assert reply["tau"][5][0] != float(f"{reply['tau'][5][0]:.7g}") or reply["tau"][5][0] == 0.0  # arrays are not


def test_the_encoding_is_compact_ascii_and_null_for_non_finite_numbers():
    body = protocol.encode({"id": "é", "a": [1.0, math.nan, -math.inf], "b": 1e-5})
    assert body.isascii() and protocol.decode(body) == {"id": "é", "a": [1.0, None, None], "b": 1e-5}
    assert protocol.encode({"a": [0.1, 2.5e-300, 123456789.123]}) == b'{"a":[0.1,2.5e-300,123456789.123]}'


# -- the hold torque of a replan ------------------------------------------------------------------
CORNER = dict(lateral_offset=(0.0707, 0.0707), lateral_speed=(0.0283, 0.0283),
              misalignment=(0.0698, 0.0494, 0.0494), rates=(0.0035, 0.0025, 0.0025))


def _lin(t, T, Y):
    return np.stack([np.interp(t, T, Y[:, j]) for j in range(Y.shape[1])], axis=-1)


@pytest.fixture(scope="module")
def first():
    req = contact_request(0.10, **CORNER, payload_mass=12000.0, grid=GRID)
    reply = plan_request(req)
    assert reply["status"] == "solved", reply
    return req, reply


@pytest.mark.parametrize("hold", [0.0, 0.05])
def test_a_replan_starts_from_the_torque_the_drives_hold(first, hold):
    """The drives cannot step their torque: a replan 0.25 s in starts from the continued plan's
    torque there (up to 0.7 N m, where the capture's rule would start from zero), hold or not,
    and its torque rate at the start is within the limit."""
    req, reply = first
    at = 0.25
    T, x = np.array(reply["t"]), np.hstack([reply["pose"], reply["velocity"]])
    s = _lin(np.array([at]), T, x)[0]
    start = {"pose": list(s[:6]), "velocity": list(s[6:]), **({"hold": hold} if hold else {})}
    new = plan_request({**req, "start": start, "duration": reply["horizon"] - at,
                        "continue": {"id": reply["plan_id"], "at": at}})
    assert new["status"] == "solved" and new["solver"]["warm_start"]
    held = _lin(np.array([at]), T, np.array(reply["tau"]))[0]
    assert np.abs(held).max() > 0.1  # the step the capture's rule would make
    assert np.abs(np.array(new["tau"][0]) - held).max() <= 1e-9
    rate = np.abs(np.diff(np.array(new["tau"])[:2], axis=0)) / np.diff(new["t"][:2])
    assert rate.max() <= models.default().tau_dot_max


# -- one fast path for every caller ----------------------------------------------------------------
def test_a_plan_says_when_it_ran_interpreted_and_warm_makes_every_caller_compiled(tmp_path, monkeypatch):
    """With nothing cached (an empty cache) the library's default ("cached") plans interpreted and
    says so in solver.note, compiling nothing; after :func:`planner.api.warm` (``cli.py warm``)
    a fresh planner of the default settings runs compiled blocks and says nothing of the kind."""
    assert jit_mode(default_settings()["nlp"]["jit"]) == "cached"
    req = parse(dict(cases()["capture"], grid=GRID))
    monkeypatch.setenv("DOCKPLAN_CACHE", str(tmp_path))
    cold, _ = plan_validated(req, planner=Planner())
    assert cold["status"] == "solved" and "interpreted" in cold["solver"]["note"] and "cli.py warm" in cold["solver"]["note"]
    assert not list(tmp_path.glob("*.so"))  # nothing compiled behind the caller's back
    monkeypatch.delenv("DOCKPLAN_CACHE")
    assert warm(("capture",))["statuses"] == ["solved"]
    pl = Planner()
    first, _ = plan_validated(req, planner=pl)
    assert first["status"] == "solved" and "interpreted" not in first["solver"].get("note", "")
    assert "NLP built" in first["solver"]["note"]  # the first of its shape here
    second, _ = plan_validated(req, planner=pl)
    assert "note" not in second["solver"] and second["objective"] == pytest.approx(cold["objective"], rel=1e-6)


# -- the plan library -------------------------------------------------------------------------------
def _capture(closing: float, offset: float, mass: float, **extra) -> dict:
    c = default_settings()["default_case"]
    d = offset / math.sqrt(2)
    return contact_request(closing, (d, d), c["lateral_speed"], c["misalignment"], c["rates"], payload_mass=mass,
                           grid=GRID, **extra)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """A library of two captures near the IDSS corner, saved and loaded back."""
    pl = Planner(COMPILED)
    lib = plan_library.build([_capture(0.10, 0.10, 12000.0, id="a"), _capture(0.06, 0.0, 6000.0, id="b")], planner=pl)
    path = tmp_path_factory.mktemp("library") / "plans.npz"
    lib.save(path)
    return plan_library.PlanLibrary.load(path), lib, pl


def test_the_library_round_trips_and_refuses_a_damaged_file(library, tmp_path):
    loaded, built, _ = library
    assert len(loaded) == len(built) == 2 and loaded.ids == ("a", "b") and loaded.nbytes > 0
    for p, q in zip(loaded.plans, built.plans):
        assert np.array_equal(p.x, q.x) and np.array_equal(p.lam_g, q.lam_g) and p.intervals == q.intervals
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a library")
    with pytest.raises(plan_library.LibraryError, match="not a plan library"):
        plan_library.PlanLibrary.load(bad)


@pytest.mark.parametrize("closing, offset, mass", [(0.097, 0.09, 12500.0), (0.065, 0.02, 6500.0)])
def test_a_first_capture_from_the_library_is_verified_and_optimal(library, closing, offset, mass):
    """A neighbour of a library plan starts from it (solver.library_distance), takes fewer
    iterations than cold, passes its verification and ends within 0.5 % of the cold optimum."""
    lib, _, pl = library
    req = parse(_capture(closing, offset, mass))
    warm_reply, _ = plan_validated(req, planner=pl, library=lib)
    cold_reply, _ = plan_validated(req, planner=pl, library=plan_library.PlanLibrary(
        plans=(), keys=np.zeros((0, 13)), ids=(), scales=lib.scales))
    assert warm_reply["status"] == cold_reply["status"] == "solved"
    assert warm_reply["verification"]["passed"] and warm_reply["solver"]["warm_start"] is False
    assert 0 < warm_reply["solver"]["library_distance"] <= default_settings()["library"]["max_distance"]
    assert "library_distance" not in cold_reply["solver"]
    assert warm_reply["solver"]["iterations"] < cold_reply["solver"]["iterations"]
    assert abs(warm_reply["objective"] - cold_reply["objective"]) <= 5e-3 * cold_reply["objective"]


def test_the_library_starts_only_what_it_fits(library):
    lib, _, _ = library
    near = _capture(0.097, 0.09, 12500.0)
    assert lib.nearest(parse(near).problem, parse(near).transcription) is not None
    for other in ({**near, "faults": [{"leg": 2, "mode": "free"}]}, {**near, "grid": {"intervals": 24}},
                  {**near, "model": {"tau_max": 5.0}}, {**near, "kind": "sequence"},
                  _capture(0.02, 0.10, 25000.0)):  # far off
        r = parse(other)
        assert lib.nearest(r.problem, r.transcription) is None, other


def test_a_replan_without_hold_reaches_the_optimum_of_its_problem_from_the_cheap_guess(first, monkeypatch):
    """The warm start changes the start, not the problem: the continue 0.25 s in (no hold) and the
    same problem (its start torque the continued plan's) from the cheap guess without multipliers
    end within 0.5 % of each other."""
    import planner.solve as solve

    req, reply = first
    at = 0.25
    T, x = np.array(reply["t"]), np.hstack([reply["pose"], reply["velocity"]])
    s = _lin(np.array([at]), T, x)[0]
    cont = {**req, "start": {"pose": list(s[:6]), "velocity": list(s[6:])}, "duration": reply["horizon"] - at,
            "continue": {"id": reply["plan_id"], "at": at}}
    warm_reply = plan_request(cont)
    monkeypatch.setattr(solve, "resume_multipliers", lambda *a, **k: {})
    monkeypatch.setattr(solve.Planner, "_guess_from_remainder",
                        lambda self, nlp, problem, frac, resume: self.guess(nlp, problem, frac))
    cold = plan_request(cont)
    assert warm_reply["status"] == cold["status"] == "solved"
    assert cold["solver"]["iterations"] > warm_reply["solver"]["iterations"] <= 2
    assert warm_reply["objective"] == pytest.approx(cold["objective"], rel=5e-3)


def test_a_first_sequence_starts_from_a_sequence_library_and_the_process_libraries_are_searched_in_turn(library):
    """A library of sequences (the default phases) starts a neighbouring sequence; the process's
    libraries (planner.library.use, what a worker loads from pool.library) are searched in turn,
    each for the requests of its kind."""
    captures, _, pl = library
    seqs = plan_library.build([dict(_capture(0.10, 0.10, 12000.0, id="s"), kind="sequence")], planner=pl)
    assert seqs.plans[0].kinds == ("capture", "align", "retract")
    req = parse(dict(_capture(0.097, 0.09, 12500.0), kind="sequence"))
    cap = parse(_capture(0.097, 0.09, 12500.0))
    try:
        plan_library.use(captures, seqs)
        assert plan_library.current() == (captures, seqs)
        first, _ = plan_validated(req, planner=pl)
        cap_first, _ = plan_validated(cap, planner=pl)
    finally:
        plan_library.use()
    cold, _ = plan_validated(req, planner=pl)
    assert plan_library.current() == () and "library_distance" not in cold["solver"]
    assert first["status"] == "solved" and first["verification"]["passed"] and "library_distance" in first["solver"]
    assert first["solver"]["iterations"] < cold["solver"]["iterations"]
    assert abs(first["objective"] - cold["objective"]) <= 5e-3 * cold["objective"]
    assert "library_distance" in cap_first["solver"]  # the capture from the capture library
