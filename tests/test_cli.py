"""cli.py through its runner (cli.main in-process): the parser, exit codes, help texts and the
``model`` commands, each checked against an independent computation.

The model commands print JSON; the checks recompute what they print from the geometry of
models/MODEL.md with numpy (leg lengths, alpha = (L - L0) / lambda), from the closed-form statics of
an axial force at home, and by round trips (ik then fk). Tolerances: round-off, relative 1e-9
(metre-scale lengths, a 6x6 Newton solve of condition about 10; see tests/test_model.py).
"""
from __future__ import annotations

import json
import logging
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cli
import models
from helpers import run

ROOT = Path(__file__).resolve().parents[1]
RTOL = 1e-9


def run_json(capsys, *argv: str) -> dict:
    code, out, err = run(capsys, *argv)
    assert code == 0, err
    return json.loads(out)


def rot(psi: float, theta: float, phi: float) -> np.ndarray:
    """R_BR = Rz(phi) Ry(theta) Rx(psi), written out independently of models/."""
    cx, sx, cy, sy, cz, sz = (math.cos(psi), math.sin(psi), math.cos(theta), math.sin(theta),
                              math.cos(phi), math.sin(phi))
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def legs(params: models.Params, q) -> np.ndarray:
    """Leg vectors l_i = p + R b_i - a_i (6, 3) from the geometry of models/MODEL.md."""
    q = np.asarray(q, float)
    a = np.array([[0.0, params.r_b * math.cos(b), params.r_b * math.sin(b)] for b in params.beta])
    b = np.array([[0.0, params.r_r * math.cos(r), params.r_r * math.sin(r)] for r in params.rho])
    return q[:3] + b @ rot(*q[3:]).T - a


# -- parser, help, exit codes ------------------------------------------------------------------
COMMANDS = [["plan"], ["batch"], ["envelope"], ["check"], ["model"], ["model", "info"], ["model", "ik"],
            ["model", "fk"], ["model", "dynamics"], ["serve"], ["query"], ["boundary"], ["montecarlo"], ["fly"],
            ["bench"]]


@pytest.mark.parametrize("command", COMMANDS, ids=" ".join)
def test_every_command_has_help_with_exit_codes(capsys, command):
    code, out, _ = run(capsys, *command, "--help")
    assert code == 0
    assert "exit codes:" in out and "130" in out and "infeasible" in out
    assert "usage: dockplan " + " ".join(command) in out


@pytest.mark.parametrize("command, unit", [
    (["plan"], "[N m]"), (["batch"], "[s]"), (["envelope"], "[m/s]"), (["envelope"], "[deg]"),
    (["envelope"], "[kg]"), (["model", "dynamics"], "[rad/s^2]"), (["model", "ik"], "[rad]"),
    (["query"], "[s]"), (["check"], "[rad/s]"),
])
def test_help_gives_units(capsys, command, unit):
    _, out, _ = run(capsys, *command, "--help")
    assert unit in out


def test_no_command_is_a_usage_error(capsys):
    code, _, err = run(capsys)
    assert code == cli.EXIT_INVALID
    assert "usage: dockplan" in err


def test_model_without_subcommand_is_a_usage_error(capsys):
    code, _, err = run(capsys, "model")
    assert code == cli.EXIT_INVALID
    assert "info, ik, fk or dynamics" in err


@pytest.mark.parametrize("command", [["model", "info"], ["plan"], ["batch", "c.jsonl", "-o", "out"], ["serve"]],
                         ids=" ".join)
def test_unknown_option_prints_the_usage_of_its_command(capsys, command):
    code, out, err = run(capsys, *command, "--bogus")
    assert code == 2 and out == ""
    assert err.startswith(f"usage: dockplan {' '.join(command[:2] if command[0] == 'model' else command[:1])}")
    assert f"dockplan {' '.join(command[:2] if command[0] == 'model' else command[:1])}: error: unrecognized " \
           "arguments: --bogus" in err
    code, _, err = run(capsys, "--bogus")
    assert code == 2 and err.startswith("usage: dockplan [-h]") and "unrecognized arguments: --bogus" in err


@pytest.mark.parametrize("argv, level", [
    ([], logging.WARNING), (["-v"], logging.INFO), (["-vv"], logging.DEBUG),
    (["-v", "model", "-v", "info"], logging.DEBUG), (["model", "info", "-v"], logging.INFO),
    (["model", "-v", "info"], logging.INFO), (["model", "info", "--verbose", "--verbose"], logging.DEBUG),
], ids=lambda x: " ".join(x) if isinstance(x, list) else str(x))
def test_verbose_works_anywhere_on_the_line(capsys, monkeypatch, argv, level):
    seen = []
    monkeypatch.setattr(logging, "basicConfig", lambda **kw: seen.append(kw["level"]))
    if "info" not in argv:
        argv = [*argv, "model", "info"]
    assert cli.main(argv) == 0, capsys.readouterr().err
    assert seen == [level]


def test_exit_code_of_replies():
    assert cli.exit_code({"status": "solved"}) == 0
    assert cli.exit_code({"status": "infeasible", "reason": "x"}) == 3
    assert cli.exit_code({"status": "error", "error": {"code": "invalid_request"}}) == 2
    for code in ("timeout", "busy", "solver_failed", "internal"):
        assert cli.exit_code({"status": "error", "error": {"code": code}}) == 4
    assert cli.exit_code({"status": "nonsense"}) == 4


def test_exit_codes_are_one_table_that_the_help_prints():
    from planner.reports import exits

    table = exits.exit_codes_help()
    assert cli.EPILOG.startswith(table)
    for c in exits.EXIT_CODES:
        assert getattr(cli, c.name) == getattr(exits, c.name) == c.code
        assert [line.split()[0] for line in table.splitlines()[1:] if not line.startswith("       ")].count(str(c.code)) == 1
    assert (exits.run_exit_code(True, "x"), exits.run_exit_code(False, "no router"), exits.run_exit_code(False, None)) \
        == (cli.EXIT_INTERRUPTED, cli.EXIT_ERROR, cli.EXIT_OK)


@pytest.mark.slow
def test_the_model_commands_load_no_solver_and_the_planner_no_service():
    """`model info` (and the help) never import CasADi, jsonschema or matplotlib; the analyses, reports and the
    flight loop depend on no module of service/ (the runners and the plan function come from the caller)."""
    probe = ("import contextlib, io, sys, cli\nwith contextlib.redirect_stdout(io.StringIO()): cli.main(['model', 'info'])"
             "\nprint(sorted(m for m in ('casadi', 'jsonschema', 'matplotlib') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr
    probe = ("import sys, planner.analyses.boundary, planner.analyses.montecarlo, planner.analyses.runner, "
             "planner.analyses.envelope, planner.flight.mockup, planner.flight.plant, planner.reports.bench, "
             "planner.reports.mechanism, planner.reports.summary, planner.reports.replyfiles\n"
             "print(sorted(m for m in sys.modules if m.split('.')[0] == 'service'))")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_console_script_and_python_cli_py_agree():
    """`python cli.py` runs the same main() as the installed `dockplan` console script."""
    from importlib.metadata import entry_points

    r = subprocess.run([sys.executable, str(ROOT / "cli.py"), "model", "info"], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["digest"] == models.default().digest()
    (ep,) = entry_points(group="console_scripts", name="dockplan")
    assert ep.load() is cli.main


# -- model info and overrides ------------------------------------------------------------------
def test_model_info_prints_parameters_units_and_digest(capsys):
    d = run_json(capsys, "model", "info")
    p = models.default()
    assert d["digest"] == p.digest()
    assert d["parameters"] == json.loads(json.dumps(p.to_dict()))
    assert d["units"]["tau_max"] == "N m" and d["units"]["beta"] == "rad"
    # Every name of the default table of models/MODEL.md is there.
    for name in ("r_b", "r_r", "beta", "rho", "h_0", "x_retracted", "lead", "J_in", "tau_max",
                 "alpha_dot_max", "L_min", "L_max", "cone", "m_r", "I_r", "axial_max",
                 "lateral_max", "bending_max", "torsion_max"):
        assert name in d["parameters"]
    assert d["derived"]["lambda"] == pytest.approx(p.lead / (2 * math.pi), rel=1e-15)
    L0 = np.linalg.norm(legs(p, p.q_home), axis=1)
    np.testing.assert_allclose(d["derived"]["L0"], L0, rtol=RTOL)


def test_set_overrides_a_parameter_and_changes_the_digest(capsys):
    d = run_json(capsys, "model", "info", "--set", "tau_max=5", "--set", "g=[0,0,-9.81]")
    assert d["parameters"]["tau_max"] == 5.0 and d["parameters"]["g"] == [0.0, 0.0, -9.81]
    expected = models.load(None, {"tau_max": 5, "g": [0, 0, -9.81]}).digest()
    assert d["digest"] == expected != models.default().digest()
    assert d["overrides"] == {"tau_max": 5, "g": [0, 0, -9.81]}


def test_global_overrides_before_the_command(capsys):
    d = run_json(capsys, "--set", "tau_max=5", "--set", "m_r=50", "model", "info", "--set", "tau_max=6")
    assert d["parameters"]["tau_max"] == 6.0 and d["parameters"]["m_r"] == 50.0  # after the command wins
    code, _, err = run(capsys, "--set", "tau_max=5", "bench")
    assert code == 2 and "do not apply to bench" in err


@pytest.mark.parametrize("setting, match", [
    ("bogus=1", "bogus: unknown parameter"),
    ("tau_max=-1", "tau_max: must be positive"),
    ("L_min=0.9", "L_min: must be below L_max"),
    ("tau_max", "expected name=value"),
    ("tau_max=abc", "must be a JSON number or list"),
    ("tau_max=NaN", "must be a JSON number or list"),
])
def test_bad_overrides_are_refused_with_the_name(capsys, setting, match):
    code, out, err = run(capsys, "model", "info", "--set", setting)
    assert code == cli.EXIT_INVALID
    assert match in err and out == ""


def test_model_file_replaces_the_default(capsys, tmp_path):
    text = models.DEFAULT_FILE.read_text().replace("[tau_max]\nvalue = 4.0", "[tau_max]\nvalue = 6.5")
    assert "value = 6.5" in text
    f = tmp_path / "unit.toml"
    f.write_text(text)
    d = run_json(capsys, "model", "info", "--model-file", str(f))
    assert d["parameters"]["tau_max"] == 6.5
    assert d["digest"] == models.load(f).digest()
    code, _, err = run(capsys, "model", "info", "--model-file", str(tmp_path / "missing.toml"))
    assert code == 2 and "no such file" in err
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[m_r]\nvalue = 40.0", "[m_r]\nvalue = -40.0"))
    code, _, err = run(capsys, "model", "info", "--model-file", str(bad))
    assert code == 2 and "m_r: must be positive" in err


# -- vectors -----------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, option, match", [
    (["model", "ik", "--pose", "0.5,0,0,0,0"], "--pose", "got 5"),
    (["model", "ik", "--pose", "0.5,0,0,0,0,0,0"], "--pose", "got 7"),
    (["model", "ik", "--pose", "0.5,0,zero,0,0,0"], "--pose", "'zero' is not a number"),
    (["model", "ik", "--pose", "0.5,0,0,0,0,nan"], "--pose", "'nan' is not a finite number"),
    (["model", "ik", "--pose", "0.5,0,0,0,0,inf"], "--pose", "'inf' is not a finite number"),
    (["model", "ik", "--pose", ""], "--pose", "'' is not a number"),
    (["model", "fk", "--alpha", "1,2,3"], "--alpha", "got 3"),
    (["model", "dynamics", "--pose", "0.5,0,0,0,0,0", "--velocity", "0,0,0,0,0,x"], "--velocity", "'x'"),
    (["model", "dynamics", "--pose", "0.5,0,0,0,0,0", "--acceleration", "1,2"], "--acceleration", "got 2"),
    (["model", "dynamics", "--pose", "0.5,0,0,0,0,0", "--wrench", "1,2,3,4,5,NaN"], "--wrench", "finite"),
    (["model", "ik"], "--pose", "required"),
])
def test_bad_vectors_name_the_option(capsys, argv, option, match):
    code, out, err = run(capsys, *argv)
    assert code == cli.EXIT_INVALID
    assert option in err and match in err
    assert out == ""


def test_vector_errors_state_the_units(capsys):
    _, _, err = run(capsys, "model", "dynamics", "--pose", "0.5,0,0,0,0,0", "--velocity", "1")
    assert "[m/s]" in err and "[rad/s]" in err


def test_negative_numbers_may_follow_the_option(capsys):
    d = run_json(capsys, "model", "dynamics", "--pose", "0.5,-0.02,0,0,0,0", "--velocity", "-0.1,0,0,0,0,0")
    assert d["velocity"][0] == -0.1 and d["pose"][1] == -0.02


# -- kinematics --------------------------------------------------------------------------------
POSES = [[0.5, 0, 0, 0, 0, 0], [0.45, 0.05, -0.03, 0.04, -0.05, 0.06], [0.6, -0.08, 0.02, -0.05, 0.03, -0.02]]


@pytest.mark.parametrize("q", POSES)
def test_ik_matches_the_geometry(capsys, q):
    p = models.default()
    d = run_json(capsys, "model", "ik", "--pose", ",".join(map(repr, q)))
    l = legs(p, q)
    L = np.linalg.norm(l, axis=1)
    L0 = np.linalg.norm(legs(p, p.q_home), axis=1)
    np.testing.assert_allclose(d["leg_length"], L, rtol=RTOL)
    np.testing.assert_allclose(d["alpha"], (L - L0) / (p.lead / (2 * math.pi)), rtol=RTOL, atol=RTOL)
    np.testing.assert_allclose(d["leg_direction"], l / L[:, None], rtol=RTOL, atol=RTOL)
    np.testing.assert_allclose(d["base_angle"], np.arccos(l[:, 0] / L), rtol=1e-7, atol=1e-9)
    assert d["within_limits"] == {"stroke": True, "cone": True, "singularity": True}


def test_ik_flags_a_pose_outside_the_stroke(capsys):
    code, out, err = run(capsys, "model", "ik", "--pose", "0.95,0,0,0,0,0")
    d = json.loads(out)
    p = models.default()
    L = np.linalg.norm(legs(p, [0.95, 0, 0, 0, 0, 0]), axis=1)
    assert np.all(L > p.L_max)
    assert code == 0 and d["within_limits"]["stroke"] is False
    # Named on stderr, leg by leg, with units.
    lines = err.splitlines()
    assert len([x for x in lines if x.startswith("model ik: outside the limits: stroke: leg")]) == 6
    assert f"stroke: leg 1 length {L[0]:.4g} m above {p.L_max:g} m" in err


def test_ik_flags_the_singularity_margin(capsys):
    """A pose inside the stroke and cone whose det ratio is under the margin is flagged."""
    q = [0.5, 0.0, 0.0, 0.3, 0.0, 0.0]
    L = np.linalg.norm(legs(models.default(), q), axis=1)
    assert np.all((L > models.default().L_min) & (L < models.default().L_max))
    code, out, err = run(capsys, "model", "ik", "--pose", ",".join(map(str, q)), "--set", "singularity_margin=0.95")
    d = json.loads(out)
    det = d["conditioning"]["det_ratio"]
    assert 0 < det < 0.95
    assert d["within_limits"] == {"stroke": True, "cone": True, "singularity": False}
    assert f"singularity: det(A)/det(A at home) {det:.4g} below singularity_margin 0.95" in err
    d = run_json(capsys, "model", "ik", "--pose", ",".join(map(str, q)))  # the default margin 0.25
    assert d["within_limits"]["singularity"] is True


def test_fk_flags_angles_that_leave_the_stroke(capsys):
    """alpha = 500 rad on every leg is reachable by Newton but far past the upper stop."""
    p = models.default()
    code, out, err = run(capsys, "model", "fk", "--alpha", ",".join(["500"] * 6))
    assert code == 0, err
    d = json.loads(out)
    # Independent: every leg is L0 + lambda alpha long (alpha = (L - L0) / lambda).
    L0 = np.linalg.norm(legs(p, p.q_home), axis=1)
    np.testing.assert_allclose(d["leg_length"], L0 + p.lead / (2 * math.pi) * 500.0, rtol=1e-9)
    assert d["within_limits"]["stroke"] is False
    assert "model fk: outside the limits: stroke: leg 1 length" in err and f"above {p.L_max:g} m" in err


def test_dynamics_flags_speed_and_torque(capsys):
    p = models.default()
    code, out, err = run(capsys, "model", "dynamics", "--pose", "0.5,0,0,0,0,0", "--velocity", "1,0,0,0,0,0",
                         "--acceleration", "50,0,0,0,0,0")
    d = json.loads(out)
    assert code == 0
    ad = np.abs(d["alpha_dot"])
    tau = np.abs(d["tau"])
    assert d["within_limits"]["speed"] is bool(np.all(ad <= p.alpha_dot_max))
    assert d["within_limits"]["torque"] is bool(np.all(tau <= p.tau_max)) is False
    assert "torque: leg 1 |tau|" in err and f"above {p.tau_max:g} N m" in err


def test_model_info_describes_every_parameter(capsys):
    d = run_json(capsys, "model", "info")
    assert set(d["descriptions"]) == set(d["parameters"])
    assert all(len(v) > 10 for v in d["descriptions"].values()), d["descriptions"]
    assert "home" in d["descriptions"]["h_0"].lower() and "singular" not in d["descriptions"]["h_0"]
    assert "det" in d["descriptions"]["singularity_margin"]
    assert "base" in d["descriptions"]["beta"].lower() and "ring" in d["descriptions"]["rho"].lower()


@pytest.mark.parametrize("q", POSES[1:])
def test_fk_inverts_ik_through_the_cli(capsys, q):
    alpha = run_json(capsys, "model", "ik", "--pose", ",".join(map(repr, q)))["alpha"]
    d = run_json(capsys, "model", "fk", "--alpha", ",".join(map(repr, alpha)))
    # Newton stops at a leg-length residual of 1e-12 m; with a Jacobian of condition ~10 the
    # pose is within about 1e-11 m / rad of the exact one.
    np.testing.assert_allclose(d["pose"], q, atol=1e-9)


def test_fk_refuses_unreachable_angles(capsys):
    code, out, err = run(capsys, "model", "fk", "--alpha", "5000,5000,5000,-5000,-5000,-5000")
    assert code == cli.EXIT_INVALID and out == ""
    assert "--alpha" in err and "did not converge" in err


# -- dynamics ----------------------------------------------------------------------------------
def test_dynamics_static_axial_force_at_home_is_shared_equally(capsys):
    """F along x at home: the legs balance it equally, f_i = -F / (6 u_x), tau_i = lambda f_i."""
    p = models.default()
    F = 250.0
    d = run_json(capsys, "model", "dynamics", "--pose", "0.5,0,0,0,0,0", "--wrench", f"{F},0,0,0,0,0")
    l = legs(p, p.q_home)
    u_x = l[:, 0] / np.linalg.norm(l, axis=1)
    np.testing.assert_allclose(d["tau"], -p.lead / (2 * math.pi) * F / (6 * u_x), rtol=RTOL)
    assert d["alpha"] == pytest.approx([0.0] * 6, abs=1e-12)
    assert d["alpha_dot"] == [0.0] * 6 and d["alpha_ddot"] == [0.0] * 6


def test_dynamics_at_rest_is_inertia_times_acceleration(capsys, tmp_path):
    """Zero velocity and load: tau = M alpha_ddot (Newton-Euler tau against the Lagrange M)."""
    payload = {"mass": 12000.0, "inertia": [20000.0, 30000.0, 30000.0], "com": [1.2, 0.05, -0.02]}
    f = tmp_path / "payload.json"
    f.write_text(json.dumps(payload))
    q, acc = "0.48,0.03,-0.02,0.02,-0.03,0.01", "0.02,-0.01,0.005,0.001,0.002,-0.001"
    d = run_json(capsys, "model", "dynamics", "--pose", q, "--acceleration", acc, "--payload", str(f))
    M = np.array(d["M"])
    assert M.shape == (6, 6)
    np.testing.assert_allclose(M, M.T, rtol=1e-12, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    tau = np.array(d["tau"])
    np.testing.assert_allclose(M @ np.array(d["alpha_ddot"]), tau, rtol=1e-8, atol=1e-9 * np.abs(tau).max())
    assert d["payload"] == payload
    # The payload is in M: the same state without it has a far smaller inertia.
    d0 = run_json(capsys, "model", "dynamics", "--pose", q, "--acceleration", acc)
    assert np.trace(M) > 100 * np.trace(np.array(d0["M"]))


def test_dynamics_matches_the_model_with_velocity(capsys):
    """The printed state is the model's (wiring check; the model itself is tested in test_model)."""
    q = np.array([0.52, 0.01, 0.02, 0.01, 0.02, -0.01])
    w = np.array([-0.08, 0.01, -0.02, 0.002, -0.003, 0.001])
    wd = np.array([0.05, 0.0, 0.01, 0.0, 0.001, 0.0])
    W = np.array([10.0, -5.0, 2.0, 1.0, 0.5, -0.5])
    pl = {"mass": 5000.0, "inertia": [9000.0, 12000.0, 12000.0], "com": [1.0, 0.0, 0.0]}
    fmt = lambda a: ",".join(map(repr, a.tolist()))  # noqa: E731
    d = run_json(capsys, "model", "dynamics", "--pose", fmt(q), "--velocity", fmt(w), "--acceleration",
                 fmt(wd), "--wrench", fmt(W), "--payload", json.dumps(pl))
    m = models.Model(payload=models.payload_from_request(pl))
    a, ad, add = m.alpha_state(q, w, wd)
    np.testing.assert_allclose(d["alpha"], a, rtol=1e-12)
    np.testing.assert_allclose(d["alpha_dot"], ad, rtol=1e-12)
    np.testing.assert_allclose(d["alpha_ddot"], add, rtol=1e-12)
    np.testing.assert_allclose(d["tau"], m.inverse_dynamics_pose(q, w, wd, W), rtol=1e-12)
    # alpha_dot is lambda^-1 dL/dt: check against a finite difference of the leg lengths along w.
    p = models.default()
    h = 1e-6
    # Pose rate from (v, omega) for this angle convention: omega = E(theta, phi) d(angles)/dt.
    th, ph = q[4], q[5]
    E = np.array([[math.cos(th) * math.cos(ph), -math.sin(ph), 0], [math.cos(th) * math.sin(ph), math.cos(ph), 0],
                  [-math.sin(th), 0, 1]])
    qdot = np.concatenate([w[:3], np.linalg.solve(E, w[3:])])
    Lp = np.linalg.norm(legs(p, q + h * qdot), axis=1)
    Lm = np.linalg.norm(legs(p, q - h * qdot), axis=1)
    # Central difference: truncation ~ h^2 |L'''| ~ 1e-12, round-off ~ 1e-16 / h = 1e-10 m/s.
    np.testing.assert_allclose(d["alpha_dot"], (Lp - Lm) / (2 * h) / p.lam, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("payload, match", [
    ('{"mass": -1}', "--payload.mass"),
    ('{"mass": 100, "inertia": [1, 1, 5]}', "triangle inequality"),
    ('{"mass": 100, "colour": "red"}', "--payload.colour: unknown field"),
    ('{"mass": NaN}', "not valid JSON"),
    ("{not json", "not valid JSON"),
    ("missing-file.json", "neither a JSON object nor a readable file"),
])
def test_bad_payload_is_refused(capsys, payload, match):
    code, out, err = run(capsys, "model", "dynamics", "--pose", "0.5,0,0,0,0,0", "--payload", payload)
    assert code == cli.EXIT_INVALID and out == ""
    assert match in err


def test_model_commands_honour_overrides(capsys):
    """--set lead=0.02 doubles lambda: the same pose gives half the angles."""
    q = "0.55,0.02,0,0,0.03,0"
    a1 = np.array(run_json(capsys, "model", "ik", "--pose", q)["alpha"])
    a2 = np.array(run_json(capsys, "model", "ik", "--pose", q, "--set", "lead=0.02")["alpha"])
    np.testing.assert_allclose(a2, a1 / 2, rtol=RTOL)
