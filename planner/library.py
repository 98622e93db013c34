"""A plan library: plans precomputed over the capture envelope, whose nearest warm-starts a first capture.

A first plan has no earlier plan to continue; Ipopt starts it from the cheap guess and takes
6-9 iterations. A :class:`PlanLibrary` holds solved plans of one kind (captures, or the default
sequence) over the contact envelope (built offline, :func:`build`, ``python3 cli.py library -o
FILE``; saved as ``.npz``). A request of that kind that neither continues a plan nor has a
floating base or failed drives, on the library's parameters and grid, starts from the library
plan nearest to it by the scaled contact-state distance (:func:`distance`, settings ``[library]``): its states, twist rates and torques stretched
onto the request's horizon, the start difference faded out, and its constraint multipliers mapped
as a ``continue``'s are (:class:`planner.solve.Resume` with ``guess_only``: the problem stays the
request's own, planned and verified as any other). Nearer than ``[library] max_distance`` only; a
neighbour further off than that helps no more than the cheap guess.

:func:`use` makes libraries the process's (the service's workers load ``pool.library`` at
start; :func:`planner.api.plan_validated` consults them); :func:`current` is that tuple.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from typing import Any, Sequence

import numpy as np

from .config import Settings, default_settings
from .problem import Problem, Transcription
from .store import StoredPlan

__all__ = ["PlanLibrary", "LibraryError", "LIBRARY_KINDS", "distance", "features", "eligible", "grid_requests", "build",
           "build_file", "use", "current", "nearest", "FORMAT"]

log = logging.getLogger(__name__)

FORMAT = 1  # the version of the .npz layout (PlanLibrary.save)


class LibraryError(ValueError):
    """A library file that cannot be read (missing, damaged, of another layout)."""


def features(problem: Problem, settings: Settings) -> np.ndarray:
    """The scaled contact state of a capture (13,): the start pose and twist over the settings'
    ``[library]`` scales (position, angle, velocity, angular_velocity) and the log of the payload's
    mass over its scale (the inertia and centre of mass follow the mass for the envelope's
    vehicles of one shape)."""
    s = settings["library"]
    q, w = np.asarray(problem.start_pose, float), np.asarray(problem.start_velocity, float)
    scale = np.array([s["position"]] * 3 + [s["angle"]] * 3 + [s["velocity"]] * 3 + [s["angular_velocity"]] * 3)
    mass = max(float(problem.payload[0]), 1.0)  # kg: a point of the log scale even without a payload
    return np.concatenate([np.concatenate([q, w]) / scale, [math.log(mass) / s["mass"]]])


def distance(a: np.ndarray, b: np.ndarray) -> float:
    """The scaled contact-state distance of two :func:`features` vectors (Euclidean, 1)."""
    return float(np.linalg.norm(np.asarray(a, float) - np.asarray(b, float)))


# The plans a library holds: a capture, or the default sequence (capture, align, retract).
LIBRARY_KINDS = (("capture",), ("capture", "align", "retract"))


def eligible(problem: Problem) -> bool:
    """Whether a library plan can start ``problem``: a capture or the default sequence
    (:data:`LIBRARY_KINDS`), an inertial base, six healthy drives."""
    return tuple(ph.kind for ph in problem.phases) in LIBRARY_KINDS and problem.base is None and not problem.faults


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class PlanLibrary:
    """Solved captures and where they start.

    plans : the stored plans (:class:`~planner.store.StoredPlan`, multipliers kept), all of one
    parameter digest, method and grid; keys (n, 13): their :func:`features`; ids : the ids of the
    requests that made them; settings_scales : the ``[library]`` scales the keys were made with
    (a library built with other scales is re-keyed by its own requests' states: never mixed).
    """

    plans: tuple[StoredPlan, ...]
    keys: np.ndarray
    ids: tuple[str, ...]
    scales: tuple[float, ...]

    def __len__(self) -> int:
        return len(self.plans)

    @property
    def nbytes(self) -> int:
        """Memory of the arrays held [bytes]."""
        return int(self.keys.nbytes + sum(p.t.nbytes + p.x.nbytes + p.a.nbytes + p.tau.nbytes + p.phase.nbytes
                                          + (p.lam_g.nbytes if p.lam_g is not None else 0) for p in self.plans))

    def nearest(self, problem: Problem, transcription: Transcription, settings: Settings | None = None
                ) -> tuple[StoredPlan, float] | None:
        """The plan nearest to ``problem`` and its distance, when one can start it: the problem
        :func:`eligible`, of the library's kinds, parameters and grid (method, intervals, degree),
        the nearest within ``[library] max_distance``; else None."""
        s = settings if settings is not None else default_settings()
        if not self.plans or not eligible(problem):
            return None
        first = self.plans[0]
        n = tuple(transcription.per_phase(len(problem.phases)))
        if (tuple(ph.kind for ph in problem.phases) != first.kinds or problem.params.digest() != first.digest
                or transcription.method != first.method
                or n != tuple(first.intervals)
                or (first.method != "hermite-simpson" and transcription.degree != first.degree)):
            return None
        d = np.linalg.norm(self.keys - features(problem, s)[None, :], axis=1)
        k = int(np.argmin(d))
        if d[k] > s["library"]["max_distance"]:
            return None
        return self.plans[k], float(d[k])

    def save(self, path: str | os.PathLike) -> None:
        """Write the library as one ``.npz`` (stacked arrays; the plans are of one shape)."""
        P = self.plans
        if not P:
            raise ValueError("an empty plan library is not written")
        first = P[0]
        meta = {"format": FORMAT, "digest": first.digest, "kinds": list(first.kinds), "method": first.method,
                "intervals": list(first.intervals), "degree": first.degree, "ids": list(self.ids),
                "scales": list(self.scales)}
        np.savez(path, meta=np.array(json.dumps(meta)), keys=self.keys,
                 t=np.stack([p.t for p in P]), x=np.stack([p.x for p in P]), a=np.stack([p.a for p in P]),
                 tau=np.stack([p.tau for p in P]), horizons=np.stack([p.horizons for p in P]),
                 phase=np.stack([p.phase for p in P]), lam_g=np.stack([p.lam_g for p in P]))

    @classmethod
    def load(cls, path: str | os.PathLike, settings: Settings | None = None) -> "PlanLibrary":
        """A library written by :meth:`save`.

        Raises
        ------
        LibraryError
            The file is missing, damaged, of another layout, or keyed with other ``[library]``
            scales than ``settings``' (rebuild it).
        """
        s = settings if settings is not None else default_settings()
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                arrays = {k: np.array(z[k]) for k in ("keys", "t", "x", "a", "tau", "horizons", "phase", "lam_g")}
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
            raise LibraryError(f"{path}: not a plan library ({type(exc).__name__}: {exc})") from None
        if meta.get("format") != FORMAT:
            raise LibraryError(f"{path}: plan library format {meta.get('format')!r}, this planner reads {FORMAT}")
        if tuple(meta["scales"]) != _scales(s):
            raise LibraryError(f"{path}: keyed with the [library] scales {meta['scales']}, the settings' are "
                               f"{list(_scales(s))}: rebuild it (python3 cli.py library -o FILE)")
        plans = tuple(StoredPlan(digest=meta["digest"], kinds=tuple(meta["kinds"]), t=arrays["t"][i],
                                 x=arrays["x"][i], a=arrays["a"][i], tau=arrays["tau"][i],
                                 horizons=arrays["horizons"][i], phase=arrays["phase"][i], method=meta["method"],
                                 intervals=tuple(meta["intervals"]), degree=meta["degree"], lam_g=arrays["lam_g"][i])
                      for i in range(len(arrays["keys"])))
        return cls(plans=plans, keys=arrays["keys"], ids=tuple(meta["ids"]), scales=tuple(meta["scales"]))


def _scales(settings: Settings) -> tuple[float, ...]:
    s = settings["library"]
    return tuple(float(s[k]) for k in ("position", "angle", "velocity", "angular_velocity", "mass"))


def grid_requests(per_axis: int, *, grid: dict[str, Any] | None = None, kind: str = "capture"
                  ) -> list[dict[str, Any]]:
    """Requests of ``kind`` ("capture" or "sequence") on a grid of ``per_axis`` values along each of the capture envelope's
    three widest axes (planner/analyses/envelope.py's defaults: closing speed 0.05-0.10 m/s,
    lateral offset 0-0.10 m, payload mass 5-25 t geometrically), the other conditions at the
    middle of their ranges (lateral speed 0.02 m/s, tilt and roll 2 deg, rate 0.1 deg/s):
    ``per_axis``^3 requests; one value per axis is the middle. ``grid``: the requests' transcription."""
    if kind not in ("capture", "sequence"):
        raise ValueError(f"a plan library holds captures or sequences, not {kind!r}")
    from .analyses.envelope import EnvelopeSweep, envelope_cases
    from .contact import contact_request

    if per_axis < 1:
        raise ValueError(f"per_axis must be at least 1, got {per_axis}")
    env = EnvelopeSweep()

    def axis(values: Sequence[float], geometric: bool = False) -> tuple[float, ...]:
        lo, hi = min(values), max(values)
        if per_axis == 1:
            return (math.sqrt(lo * hi) if geometric else 0.5 * (lo + hi),)
        return tuple(float(v) for v in (np.geomspace(lo, hi, per_axis) if geometric else np.linspace(lo, hi, per_axis)))

    def middle(values: Sequence[float]) -> tuple[float, ...]:
        return (0.5 * (min(values) + max(values)),)

    sweep = EnvelopeSweep(closing_speed=axis(env.closing_speed), lateral_offset=axis(env.lateral_offset),
                          payload_mass=axis(env.payload_mass, geometric=True), lateral_speed=middle(env.lateral_speed),
                          tilt=middle(env.tilt), roll=middle(env.roll), rate=middle(env.rate), kind=kind)
    return envelope_cases(sweep, contact_request, request_grid=grid)


def build(requests: Sequence[dict[str, Any]], *, planner: Any, settings: Settings | None = None,
          progress: Any = None) -> PlanLibrary:
    """Solve ``requests`` (captures, or sequences: one kind) cold and keep the solved plans as a library.

    planner : the :class:`planner.solve.Planner` that solves them (a process's own is
    :func:`planner.api.shared_planner`); progress : called with
    (done, total) after each request. Requests not solved are left out (logged).

    Raises
    ------
    ValueError
        A request that is not a capture a library can hold (:func:`eligible`), or of other
        parameters or grid than the first one.
    """
    from .request import parse

    pl = planner
    s = settings if settings is not None else pl.settings
    plans, keys, ids = [], [], []
    shape = None
    for i, r in enumerate(requests):
        req = parse(r)
        pr = req.problem
        if not eligible(pr):
            raise ValueError(f"request {r.get('id', i)!r}: a plan library holds captures or default sequences of "
                             "an inertial base with six healthy drives")
        this = (tuple(ph.kind for ph in pr.phases), pr.params.digest(), req.transcription.method,
                tuple(req.transcription.per_phase(len(pr.phases))))
        if shape is not None and this != shape:
            raise ValueError(f"request {r.get('id', i)!r}: other kinds, parameters or grid than the library's first")
        shape = this
        plan = pl.solve(pr, req.transcription)
        if plan.status == "solved":
            plans.append(StoredPlan.of(pr, plan))
            keys.append(features(pr, s))
            ids.append(str(r.get("id", i)))
        else:
            log.warning("library: request %r not solved (%s): left out", r.get("id", i), plan.status)
        if progress is not None:
            progress(i + 1, len(requests))
    return PlanLibrary(plans=tuple(plans), keys=np.array(keys).reshape(len(keys), -1), ids=tuple(ids),
                       scales=_scales(s))


def build_file(path: str | os.PathLike, per_axis: int, intervals: int | None = None, *, planner: Any,
               kind: str = "capture", progress: Any = None) -> dict[str, Any]:
    """``python3 cli.py library``: the library of :func:`grid_requests` (``per_axis``^3 plans of
    ``kind``, ``intervals`` per phase, default the settings') built by ``planner`` and saved to
    ``path``; {"file", "plans", "bytes", "seconds" [s]}."""
    t0 = time.perf_counter()
    lib = build(grid_requests(per_axis, grid={"intervals": intervals} if intervals else None, kind=kind),
                planner=planner, progress=progress)
    lib.save(path)
    return {"file": str(path), "plans": len(lib), "bytes": lib.nbytes, "seconds": round(time.perf_counter() - t0, 3)}


_CURRENT: tuple[PlanLibrary, ...] = ()


def use(*libraries: PlanLibrary) -> None:
    """Make ``libraries`` this process's (none: no library): a first plan starts from the nearest
    plan of the first of them that fits it."""
    global _CURRENT
    _CURRENT = tuple(libraries)


def current() -> tuple[PlanLibrary, ...]:
    """This process's plan libraries (:func:`use`), possibly none."""
    return _CURRENT


def nearest(libraries: Sequence[PlanLibrary], problem: Problem, transcription: Transcription,
            settings: Settings | None = None) -> tuple[StoredPlan, float] | None:
    """:meth:`PlanLibrary.nearest` of the first of ``libraries`` that has a plan for ``problem``."""
    for lib in libraries:
        hit = lib.nearest(problem, transcription, settings)
        if hit is not None:
            return hit
    return None

