"""The plan store: recent plans by ``plan_id``, what a later request's ``continue`` warms up from.

A solved plan gets a ``plan_id`` (``<tag>-<counter>``: the tag names the store's owner, e.g. the
Zenoh id of the instance whose serving process keeps it, so that a client can route a
``continue`` to that instance; a process-wide store in a process without Zenoh uses a random
tag) and is kept as a :class:`StoredPlan`: its samples (t, x, a, tau), phase horizons and
phase kinds, and the digest of its parameters. :class:`PlanStore` keeps the most recently used
``[store] plans`` of them (planner/settings.toml), thread-safe. :func:`shared_store` is the
process's own (``planner.api.plan_request`` and the command line use it).

A worker process of the service keeps no plans: the serving process hands it the stored plan
of a ``continue`` with the job and the id the new plan gets, in a :class:`JobStore`, and files
the new plan in its own store when the worker returns it (``JobStore.added``). Anything with
``get``, ``put`` and ``new_id`` serves as a store.
"""
from __future__ import annotations

import collections
import dataclasses
import itertools
import secrets
import threading
from typing import Protocol

from typing import TYPE_CHECKING

import numpy as np

from .config import Settings, default_settings

if TYPE_CHECKING:  # results imports CasADi, which the serving process holding a store does not need
    from .results import Plan

__all__ = ["StoredPlan", "Store", "PlanStore", "JobStore", "shared_store", "instance_of"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class StoredPlan:
    """A solved plan as a warm start needs it.

    plan_id : its name; digest : 16 hex digits of the parameters it was planned with;
    kinds : its phase kinds; its samples t (N,) [s], x (N, 12), a (N, 6), tau (N, 6) [N m],
    horizons (P,) [s], phase (N,); method, intervals (per phase) and degree of its mesh; lam_g
    (ng,): the constraint multipliers of its NLP (None when not kept), which a ``continue`` maps
    onto its own (:func:`planner.solve.resume_multipliers`). Plain numpy data: a serving
    process keeps and pickles it without the planner's CasADi.
    """

    plan_id: str
    digest: str
    kinds: tuple[str, ...]
    t: np.ndarray
    x: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    horizons: np.ndarray
    phase: np.ndarray
    method: str
    intervals: tuple[int, ...]
    degree: int | None
    lam_g: np.ndarray | None = None

    @classmethod
    def of(cls, plan_id: str, digest: str, kinds: tuple[str, ...], plan: "Plan") -> "StoredPlan":
        """The stored form of a solved :class:`~planner.results.Plan`."""
        s, st = plan.solver, plan.solver_state
        return cls(plan_id=plan_id, digest=digest, kinds=tuple(kinds), t=plan.t, x=plan.x, a=plan.a, tau=plan.tau,
                   horizons=plan.horizons, phase=plan.phase, method=s.method, intervals=tuple(s.intervals),
                   degree=s.degree, lam_g=None if st is None else st.lam_g)

    def as_plan(self) -> "Plan":
        """The solved :class:`~planner.results.Plan` of these samples (for :meth:`Plan.sample`)."""
        from .results import Plan, SolverStats

        return Plan(status="solved", t=self.t, x=self.x, a=self.a, tau=self.tau, horizons=self.horizons,
                    phase=self.phase, solver=SolverStats(method=self.method, intervals=self.intervals,
                                                         degree=self.degree))

    def torque(self, t: np.ndarray) -> np.ndarray:
        """The plan's torque (M, 6) [N m] at its own times t (M,) [s]: linear between its samples,
        its last sample after the end (the holding torque), its first before the start."""
        t = np.clip(np.asarray(t, float), 0.0, float(self.t[-1]))
        return np.stack([np.interp(t, self.t, self.tau[:, j]) for j in range(self.tau.shape[1])], axis=-1)

    def mesh_knots(self) -> np.ndarray:
        """The ends of its mesh intervals [s], (sum(intervals) + 1,): every knot, phase joins included."""
        d = (len(self.t) - 1) // max(sum(self.intervals), 1)
        return self.t[::d]

    def knots(self) -> np.ndarray:
        """The times [s] where its torque may kink: the ends of its intervals (the samples at
        which the torque's slope changes), (K,)."""
        p = self
        slope = np.diff(p.tau, axis=0) / np.maximum(np.diff(p.t), 1e-300)[:, None]
        kink = np.any(np.abs(np.diff(slope, axis=0)) > 1e-9 * (1.0 + np.abs(slope[1:])), axis=1)
        return p.t[1:-1][kink]


class Store(Protocol):
    """What :func:`planner.api.plan_request` needs of a store."""

    def get(self, plan_id: str) -> StoredPlan | None: ...

    def put(self, stored: StoredPlan) -> None: ...

    def new_id(self) -> str: ...


class PlanStore:
    """The ``size`` most recently used plans, by id; thread-safe.

    Parameters
    ----------
    tag : str, optional
        What plan ids of this store start with (default: 16 random hex digits, so that ids of
        different processes never collide); no ``-`` in it.
    size : int, optional
        Plans kept (default: settings ``[store] plans``).
    """

    def __init__(self, tag: str | None = None, size: int | None = None, *, settings: Settings | None = None):
        s = settings if settings is not None else default_settings()
        self.size = int(s["store"]["plans"] if size is None else size)
        if self.size < 1:
            raise ValueError(f"a plan store keeps at least 1 plan, got {self.size}")
        self.tag = secrets.token_hex(8) if tag is None else str(tag)
        if not self.tag or "-" in self.tag:
            raise ValueError(f"a store tag is non-empty and has no '-', got {tag!r}")
        self._plans: collections.OrderedDict[str, StoredPlan] = collections.OrderedDict()
        self._lock = threading.Lock()
        self._count = itertools.count(1)

    def new_id(self) -> str:
        """A plan id no plan of this store has had: ``<tag>-<counter>``."""
        with self._lock:
            return f"{self.tag}-{next(self._count)}"

    def get(self, plan_id: str) -> StoredPlan | None:
        """The plan of that id (now the most recently used), or None."""
        with self._lock:
            sp = self._plans.get(plan_id)
            if sp is not None:
                self._plans.move_to_end(plan_id)
            return sp

    def put(self, stored: StoredPlan) -> None:
        """Keep a plan; the least recently used goes when more than ``size`` are kept."""
        with self._lock:
            self._plans[stored.plan_id] = stored
            self._plans.move_to_end(stored.plan_id)
            while len(self._plans) > self.size:
                self._plans.popitem(last=False)

    def __len__(self) -> int:
        with self._lock:
            return len(self._plans)

    def __contains__(self, plan_id: object) -> bool:
        with self._lock:
            return plan_id in self._plans


class JobStore:
    """The store of one job in a worker: the stored plan handed with it (or None), the id the
    new plan gets, and the plan filed (``added``), for the serving process to keep."""

    def __init__(self, plan_id: str, given: StoredPlan | None = None):
        self.plan_id = plan_id
        self.given = given
        self.added: StoredPlan | None = None

    def new_id(self) -> str:
        return self.plan_id

    def get(self, plan_id: str) -> StoredPlan | None:
        return self.given if self.given is not None and self.given.plan_id == plan_id else None

    def put(self, stored: StoredPlan) -> None:
        self.added = stored


def instance_of(plan_id: str) -> str | None:
    """The tag (the instance's Zenoh id for plans of the service) a plan id starts with."""
    tag, sep, n = str(plan_id).rpartition("-")
    return tag if sep and tag and n.isdigit() else None


_SHARED: PlanStore | None = None
_SHARED_LOCK = threading.Lock()


def shared_store() -> PlanStore:
    """This process's plan store (default settings), made on first use."""
    global _SHARED
    with _SHARED_LOCK:
        if _SHARED is None:
            _SHARED = PlanStore()
        return _SHARED
