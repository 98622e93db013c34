"""The plan store: recent solved plans by ``plan_id``, what a later request's ``continue`` warms up from.

A solved plan is kept as a :class:`StoredPlan` (its samples t, x, a, tau, phase horizons and
kinds, the digest of its parameters: plain numpy data, no CasADi) and named when it is filed:
:meth:`PlanStore.add` gives it the next id of the store, ``<tag>-<n>`` (:func:`plan_id`, read
back by :func:`instance_of`: the one place of the format; the tag names the store's owner, the
Zenoh id of the instance whose serving process keeps it, so that a client routes a ``continue``
there; a store of a process without Zenoh has a random tag; ``n`` counts its plans from 1). No
id is drawn for anything but a solved plan. :class:`PlanStore` keeps the most recently used ``[store] plans`` of them
(planner/settings.toml), thread-safe; :func:`shared_store` is the process's own
(``planner.api.plan_request``, the command line, a local batch).

A worker process of the service keeps no plans: the serving process hands it the plan a
``continue`` names (``service.handler.Job.continued``) and files what it returns.
"""
from __future__ import annotations

import collections
import dataclasses
import itertools
import re
import secrets
import threading
from typing import TYPE_CHECKING

import numpy as np

from .config import Settings, default_settings

if TYPE_CHECKING:  # results imports CasADi, which the serving process holding a store does not need
    from .problem import Problem
    from .results import Plan

__all__ = ["StoredPlan", "PlanStore", "shared_store", "TAG_MAX", "PLAN_ID_MAX", "check_tag", "plan_id", "instance_of"]

# A tag is what a Zenoh id is (128 bits: at most 32 hex digits) or a random tag like it; letters,
# digits and "_" only, so that it is a key chunk and JSON needs no escape for it.
TAG_MAX = 32
_TAG = re.compile(rf"[A-Za-z0-9_]{{1,{TAG_MAX}}}")
# The counter of a store is at most 20 digits (a 64-bit count): the longest id.
PLAN_ID_MAX = TAG_MAX + 1 + 20


def check_tag(tag: str) -> str:
    """``tag`` when it can start plan ids; else ValueError naming it."""
    if not isinstance(tag, str) or not _TAG.fullmatch(tag):
        raise ValueError(f"a plan-id tag is 1 to {TAG_MAX} letters, digits or '_' (no '-'), got {tag!r}")
    return tag


def plan_id(tag: str, n: int) -> str:
    """The ``n``-th (from 1) plan id of the store tagged ``tag``: ``<tag>-<n>``."""
    out = f"{check_tag(tag)}-{int(n)}"
    if n < 1 or len(out) > PLAN_ID_MAX:
        raise ValueError(f"plan number {n} is outside 1 .. 10**20 - 1")
    return out


def instance_of(pid: str) -> str | None:
    """The tag a plan id starts with (the Zenoh id of the instance that filed it, for plans of the
    service); None when ``pid`` is no plan id."""
    tag, sep, n = str(pid).rpartition("-")
    return tag if sep and _TAG.fullmatch(tag) and n.isdigit() else None


@dataclasses.dataclass(frozen=True, kw_only=True)
class StoredPlan:
    """A solved plan as a warm start needs it.

    digest : 16 hex digits of the parameters it was planned with; kinds : its phase kinds; its
    samples t (N,) [s], x (N, 12), a (N, 6), tau (N, 6) [N m], horizons (P,) [s], phase (N,);
    method, intervals (per phase) and degree of its mesh; lam_g (ng,): the constraint
    multipliers of its NLP (None when not kept), which a ``continue`` maps onto its own
    (:func:`planner.solve.resume_multipliers`); floating : whether it was planned with a floating
    base (a continue's remainder is a guess only for a problem of the same kind of base). Plain
    numpy data: a serving process keeps and pickles it without the planner's CasADi. Its name is
    the store's (:meth:`PlanStore.add`).
    """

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
    floating: bool = False

    @classmethod
    def of(cls, problem: "Problem", plan: "Plan") -> "StoredPlan":
        """The stored form of a solved :class:`~planner.results.Plan` of ``problem``."""
        s, st = plan.solver, plan.solver_state
        return cls(digest=problem.params.digest(), kinds=tuple(ph.kind for ph in problem.phases), t=plan.t,
                   x=plan.x, a=plan.a, tau=plan.tau, horizons=plan.horizons, phase=plan.phase, method=s.method,
                   intervals=tuple(s.intervals), degree=s.degree, lam_g=None if st is None else st.lam_g,
                   floating=problem.base is not None)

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


class PlanStore:
    """The ``size`` most recently used plans, by id; thread-safe.

    Parameters
    ----------
    tag : str, optional
        What plan ids of this store start with (default: 16 random hex digits, so that ids of
        different processes never collide): letters, digits or ``_``, at most :data:`TAG_MAX`
        (a Zenoh id is one).
    size : int, optional
        Plans kept (default: settings ``[store] plans``).
    """

    def __init__(self, tag: str | None = None, size: int | None = None, *, settings: Settings | None = None):
        s = settings if settings is not None else default_settings()
        self.size = int(s["store"]["plans"] if size is None else size)
        if self.size < 1:
            raise ValueError(f"a plan store keeps at least 1 plan, got {self.size}")
        self.tag = check_tag(secrets.token_hex(8) if tag is None else tag)
        self._plans: collections.OrderedDict[str, StoredPlan] = collections.OrderedDict()
        self._lock = threading.Lock()
        self._count = itertools.count(1)

    def add(self, stored: StoredPlan) -> str:
        """File a solved plan under the next id of this store (``<tag>-<n>``); that id. The
        least recently used plan goes when more than ``size`` are kept."""
        with self._lock:
            pid = plan_id(self.tag, next(self._count))
            self._plans[pid] = stored
            while len(self._plans) > self.size:
                self._plans.popitem(last=False)
            return pid

    def get(self, pid: str) -> StoredPlan | None:
        """The plan of id ``pid`` (now the most recently used), or None."""
        with self._lock:
            sp = self._plans.get(pid)
            if sp is not None:
                self._plans.move_to_end(pid)
            return sp

    def __len__(self) -> int:
        with self._lock:
            return len(self._plans)

    def __contains__(self, pid: object) -> bool:
        with self._lock:
            return pid in self._plans


_SHARED: PlanStore | None = None
_SHARED_LOCK = threading.Lock()


def shared_store() -> PlanStore:
    """This process's plan store (default settings), made on first use."""
    global _SHARED
    with _SHARED_LOCK:
        if _SHARED is None:
            _SHARED = PlanStore()
        return _SHARED
