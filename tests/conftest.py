"""Shared fixtures: one default Model per session, and seeded factories of states near home.

Poses are drawn in a box around home (axial excursion |dx| <= 0.15 m about h_0, lateral
<= 0.1 m, angles <= 0.1 rad) and kept only inside the workspace (tests/test_model.py checks
that this rejects little).
"""
from __future__ import annotations

import numpy as np
import pytest

import models
import reference
from helpers import WAIT

SEED = 20240611
POSE_BOX = np.array([0.15, 0.10, 0.10, 0.10, 0.10, 0.10])  # |q - q_home| per component [m, rad]


def in_workspace(q: np.ndarray, params: models.Params | None = None) -> bool:
    """Stroke, cone and singularity margin of model.md, by the reference (not models/)."""
    p = params or models.default()
    mech = reference.Mechanism.from_mapping(p.to_dict())
    L = reference.leg_lengths(mech, q)
    u = reference.leg_vectors(mech, q) / L[:, None]
    x_R = reference.rotation(q[3:]) @ reference.E_X
    cos_min = np.cos(p.cone)
    det_ratio = (np.linalg.det(reference.leg_matrix(mech, q))
                 / np.linalg.det(reference.leg_matrix(mech, p.q_home)))
    return bool(np.all((p.L_min < L) & (L < p.L_max)) and np.all(u[:, 0] > cos_min)
                and np.all(u @ x_R > cos_min) and det_ratio > p.singularity_margin)


def sample_pose(rng: np.random.Generator, params: models.Params | None = None) -> np.ndarray:
    """A pose uniformly in the box POSE_BOX around home, inside the workspace, (6,).

    About 1 % of the box (corners combining x = h_0 - 0.15 m with full tilt and offset) is
    outside the stroke; such draws are rejected.
    """
    p = params or models.default()
    while True:
        q = p.q_home + rng.uniform(-1.0, 1.0, 6) * POSE_BOX
        if in_workspace(q, p):
            return q


def sample_twist(rng: np.random.Generator, speed: float = 0.2, rate: float = 0.3) -> np.ndarray:
    """A twist (v [m/s], omega [rad/s]) with components up to speed and rate, (6,)."""
    return np.concatenate([rng.uniform(-speed, speed, 3), rng.uniform(-rate, rate, 3)])


def sample_payload(rng: np.random.Generator, mass: float = 500.0) -> np.ndarray:
    """A payload 10-vector with offset centre of mass and a full (non-diagonal) inertia.

    The inertia is R diag(I) R^T with principal moments satisfying the triangle inequality.
    """
    d = rng.uniform(1.0, 2.0, 3) * mass * 0.1
    d[2] = min(d[2], d[0] + d[1])
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    I = Q @ np.diag(d) @ Q.T
    com = np.array([rng.uniform(0.2, 1.0), *rng.uniform(-0.1, 0.1, 2)])
    return models.payload_vector(mass, I, com)


@pytest.fixture(scope="session")
def model() -> models.Model:
    """The default model (Functions built once for the whole session)."""
    m = models.Model()
    m.functions  # noqa: B018 - build now, not inside the first test
    return m


@pytest.fixture(scope="session")
def mech() -> reference.Mechanism:
    """The default mechanism in the reference's terms (tests/reference.py, not models/)."""
    return reference.Mechanism.from_mapping(models.default().to_dict())


@pytest.fixture(scope="module")
def planner():
    """A Planner with the default settings, one per test file (its built NLPs shared by the file's tests)."""
    from planner import Planner

    return Planner()


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh generator with the suite's seed (each test sees the same stream)."""
    return np.random.default_rng(SEED)


@pytest.fixture(scope="session")
def poses() -> list[np.ndarray]:
    """Eight seeded poses in the box around home, the home pose first."""
    r = np.random.default_rng(SEED)
    return [models.default().q_home] + [sample_pose(r) for _ in range(7)]


@pytest.fixture(scope="session")
def states() -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Six seeded pose-space states (q, w, wdot, payload): payload none, 500 kg or 12 t.

    Twist rates are up to 0.5 m/s^2 and 0.5 rad/s^2 (well beyond docking figures, so every
    term is exercised).
    """
    r = np.random.default_rng(SEED + 1)
    out = []
    for mass in (0.0, 500.0, 12000.0, 0.0, 500.0, 12000.0):
        pl = sample_payload(r, mass) if mass > 0 else np.zeros(models.PAYLOAD_SIZE)
        out.append((sample_pose(r), sample_twist(r), sample_twist(r, 0.5, 0.5), pl))
    return out


@pytest.fixture
def fake_log(tmp_path, monkeypatch):
    """The file service.testing.fake_plan logs its calls to (``<id> <pid>`` a line), set for this
    test in ``$DOCKPLAN_FAKE_LOG`` (the workers it starts inherit it); read it with
    helpers.fake_calls and helpers.fake_pids."""
    from service.testing import FAKE_LOG_ENV

    log = tmp_path / "calls.log"
    monkeypatch.setenv(FAKE_LOG_ENV, str(log))
    return log


@pytest.fixture(scope="module")
def live():
    """A planner service with the real planner (one worker, a queue of one) on a free loopback
    port, and a client session to it: service.testing.serving's {"endpoint", "session", "info"}."""
    from service.testing import serving

    with serving(wait=WAIT, workers=1, queue=1) as svc:
        yield svc
