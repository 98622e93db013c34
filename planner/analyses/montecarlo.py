"""Dispersion studies: the probability of a capture within every limit under dispersed contact
states and vehicle properties.

A study (:class:`Study`, read by :func:`load_study` from a JSON or TOML file, format in the
README "Envelope studies" and ``planner/examples/dispersion.toml``) is a nominal request and,
per quantity, a distribution: ``normal`` (mean, sigma), ``uniform`` (low, high) or
``truncnormal`` (mean, sigma, low, high); a mean left out is the nominal's value.
:func:`draw` takes ``n`` points of a seeded quasi-random design in the unit cube
(``scipy.stats.qmc``: scrambled Sobol or Latin hypercube) and maps each coordinate through
its distribution's inverse CDF; :func:`sample_cases` makes one request per point (batch
:class:`~planner.analyses.cases.Case` objects, so that the batch runner plans them: one reply per
sample, resumable). :func:`dispersion_report` turns the replies into the report: the capture
probability with its confidence interval, each limit's margin distribution and the worst
samples with their requests. :func:`run_study` does it all in a results folder through a
runner passed in (:class:`planner.analyses.runner.PlanMany`: a local worker pool, or Zenoh).

Quantities (:data:`QUANTITIES`, SI units and radians): ``closing_speed`` (-v_x), the start
pose's ``x_c``, ``lateral_offset_y``/``_z``, ``roll``, ``pitch``, ``yaw``; the start twist's
``lateral_speed_y``/``_z``, ``omega_x``/``_y``/``_z``; the vehicle's ``payload_mass`` (its
inertia scaled with it: the same shape) and ``com_x``/``_y``/``_z``; a floating base's (the
nominal request's ``base``) ``base_mass`` (its inertia scaled with it), ``base_inertia`` (a
factor on its inertia, nominal 1) and ``base_com_x``/``_y``/``_z``; and any model parameter as
``model.<name>`` (e.g. ``model.tau_max``). A quantity of an optional part of the request (the
base) needs the nominal to have that part.

A failed drive is drawn too when the study has ``faults`` (:class:`FaultDraw`): with its
``probability`` a sample has one failed drive, its leg uniform over 1..6, its mode by the
``modes`` weights (a weak drive with ``torque_scale``, default studies.toml ``[faults]
weak_scale``), from one more coordinate of the same design; a locked drive is locked from
latching, so the sample's start twist keeps that leg still (:func:`planner.analyses.faults.still_start`).
The report then gives the capture probability per fault mode (``by_fault``) beside the whole.

A limit's margin in a solved sample is how far the re-simulated motion stays from it, as a
fraction of the limit: 1 - peak/limit for an upper limit, (lowest - limit)/limit for a lower
one (the leg stroke's L_min, the singularity keep-out), read from the reply's verification
(``worst``), that is from the re-simulation and not from the solver.
"""
from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
import tomllib
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..errors import InvalidRequest
from ..json_input import check_plain, finite_number, read_json
from ..limits import BASE_LIMITS, LIMITS
from ..problem import FAULT_MODES, N_LEGS
from .cases import Case
from .faults import fault_name, with_faults
from .runner import BatchResult, PlanMany, run_batch
from .studies import SAMPLERS, StudySettings, study_settings

__all__ = ["Dispersion", "FaultDraw", "Study", "QUANTITIES", "DISTRIBUTIONS", "SAMPLERS", "load_study", "study_from_dict",
           "draw", "sample_requests", "sample_cases", "dispersion_report", "format_report", "wilson_interval",
           "clopper_pearson_interval", "limit_margins", "sample_fault", "StudyError", "StudyRun", "run_study", "STUDY_FILE",
           "SAMPLES_FILE", "REPORT_FILE", "sample_count"]

DISTRIBUTIONS = ("normal", "uniform", "truncnormal")
# The design's coordinates are kept inside (eps, 1 - eps) (see :func:`draw`): a distribution's
# draws lie between its inverse CDF at these two.
_DESIGN_ENDS = (float(np.finfo(float).eps), 1.0 - float(np.finfo(float).eps))

# name -> (request field, index, sign, unit): the value goes to field[index] times sign.
QUANTITIES: dict[str, tuple[str, int, float, str]] = {
    "closing_speed": ("start.velocity", 0, -1.0, "m/s"),
    "lateral_speed_y": ("start.velocity", 1, 1.0, "m/s"),
    "lateral_speed_z": ("start.velocity", 2, 1.0, "m/s"),
    "omega_x": ("start.velocity", 3, 1.0, "rad/s"),
    "omega_y": ("start.velocity", 4, 1.0, "rad/s"),
    "omega_z": ("start.velocity", 5, 1.0, "rad/s"),
    "x_c": ("start.pose", 0, 1.0, "m"),
    "lateral_offset_y": ("start.pose", 1, 1.0, "m"),
    "lateral_offset_z": ("start.pose", 2, 1.0, "m"),
    "roll": ("start.pose", 3, 1.0, "rad"),
    "pitch": ("start.pose", 4, 1.0, "rad"),
    "yaw": ("start.pose", 5, 1.0, "rad"),
    "payload_mass": ("payload.mass", 0, 1.0, "kg"),
    "com_x": ("payload.com", 0, 1.0, "m"),
    "com_y": ("payload.com", 1, 1.0, "m"),
    "com_z": ("payload.com", 2, 1.0, "m"),
    "base_mass": ("base.mass", 0, 1.0, "kg"),
    "base_inertia": ("base.inertia", 0, 1.0, "1"),
    "base_com_x": ("base.com", 0, 1.0, "m"),
    "base_com_y": ("base.com", 1, 1.0, "m"),
    "base_com_z": ("base.com", 2, 1.0, "m"),
}
# The request's objects whose quantities above need the nominal to have them (the vehicle; the
# optional floating base).
_OBJECTS = ("payload", "base")

# The checks of the limit registry by key (the verification's ``worst`` keys), a floating base's too.
_CHECKS = {c.key: c for lim in (*LIMITS, *BASE_LIMITS) for c in lim.checks}


class StudyError(ValueError):
    """A study file that cannot be used; the message names the field (``dispersions.<q>.<key>``)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Dispersion:
    """The distribution of one quantity (units: the quantity's, see :data:`QUANTITIES`).

    distribution : "normal" (mean, sigma), "uniform" (low, high) or "truncnormal" (mean,
    sigma, low, high: the normal restricted to [low, high]).
    """

    quantity: str
    distribution: str
    mean: float | None = None
    sigma: float | None = None
    low: float | None = None
    high: float | None = None

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """The inverse CDF at u in (0, 1) (shape kept)."""
        from scipy import stats

        u = np.asarray(u, dtype=float)
        if self.distribution == "uniform":  # as weights of the ends: high - low may be beyond floats
            return self.low * (1.0 - u) + self.high * u
        if self.distribution == "normal":
            return self.mean + self.sigma * stats.norm.ppf(u)
        a, b = (self.low - self.mean) / self.sigma, (self.high - self.mean) / self.sigma
        return stats.truncnorm.ppf(u, a, b, loc=self.mean, scale=self.sigma)

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclasses.dataclass(frozen=True, kw_only=True)
class FaultDraw:
    """A failed drive drawn per sample: with ``probability`` (in [0, 1]) one drive fails, its leg
    uniform over 1..6, its mode by ``modes`` (mode -> weight >= 0, at least one positive; the
    modes of :data:`planner.problem.FAULT_MODES`); a weak drive gives ``torque_scale`` (in (0, 1))."""

    probability: float
    modes: dict[str, float]
    torque_scale: float

    def pick(self, u: float) -> list[dict[str, Any]]:
        """The fault list of a design coordinate u in (0, 1): empty when u >= probability, else
        u / probability split uniformly over the legs, then over the modes by weight."""
        if not u < self.probability:
            return []
        v = min(u / self.probability, 1.0 - 1e-16) * N_LEGS
        leg = int(v)
        w, total, acc = v - leg, sum(self.modes.values()), 0.0
        names = [m for m in FAULT_MODES if self.modes.get(m, 0.0) > 0]
        mode = names[-1]
        for m in names:
            acc += self.modes[m] / total
            if w < acc:
                mode = m
                break
        return [{"leg": leg + 1, "mode": mode, **({"torque_scale": self.torque_scale} if mode == "weak" else {})}]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, spec: Any, where: str, settings: StudySettings | None = None) -> "FaultDraw":
        """From a study's ``faults`` table {probability, modes, torque_scale (optional)}.

        Raises
        ------
        StudyError
            Naming the key (``faults.modes.jammed``) of what is missing or impossible.
        """
        if not isinstance(spec, Mapping):
            raise StudyError(f"{where}: must be a table with probability, modes and (optional) torque_scale")
        extra = set(spec) - {"probability", "modes", "torque_scale"}
        if extra:
            raise StudyError(f"{where}.{sorted(extra)[0]}: unknown key (known: probability, modes, torque_scale)")
        for k in ("probability", "modes"):
            if k not in spec:
                raise StudyError(f"{where}.{k}: missing")
        prob = _number(spec["probability"], f"{where}.probability")
        if not 0.0 <= prob <= 1.0:
            raise StudyError(f"{where}.probability: must lie in [0, 1], got {prob!r}")
        modes = spec["modes"]
        if not isinstance(modes, Mapping) or not modes:
            raise StudyError(f"{where}.modes: must be a table mode -> weight (modes: {', '.join(FAULT_MODES)})")
        weights = {}
        for m, w in modes.items():
            if m not in FAULT_MODES:
                raise StudyError(f"{where}.modes.{m}: unknown mode (known: {', '.join(FAULT_MODES)})")
            weights[m] = _number(w, f"{where}.modes.{m}")
            if weights[m] < 0:
                raise StudyError(f"{where}.modes.{m}: a weight must be >= 0, got {weights[m]!r}")
        if not sum(weights.values()) > 0:
            raise StudyError(f"{where}.modes: at least one weight must be positive")
        scale = (settings or study_settings()).weak_scale
        if "torque_scale" in spec:
            scale = _number(spec["torque_scale"], f"{where}.torque_scale")
            if not 0.0 < scale < 1.0:
                raise StudyError(f"{where}.torque_scale: a weak drive's must lie in (0, 1), got {scale!r}")
        return cls(probability=prob, modes=weights, torque_scale=scale)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Study:
    """A dispersion study: the nominal request, the dispersed quantities (in file order) and,
    optionally, a failed drive drawn per sample (``faults``).

    digest : a hash of them (a results folder belongs to one study).
    """

    nominal: dict[str, Any]
    dispersions: tuple[Dispersion, ...]
    source: str = "<dict>"
    faults: FaultDraw | None = None

    @property
    def digest(self) -> str:
        data: dict[str, Any] = {"nominal": self.nominal, "dispersions": [d.to_dict() for d in self.dispersions]}
        if self.faults is not None:  # a study without faults keeps the digest it had before they existed
            data["faults"] = self.faults.to_dict()
        return hashlib.sha1(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]

    @property
    def quantities(self) -> list[str]:
        return [d.quantity for d in self.dispersions]


def _unit(quantity: str) -> str:
    return QUANTITIES[quantity][3] if quantity in QUANTITIES else "(the parameter's unit, models/MODEL.md)"


def _number(v: Any, where: str) -> float:
    if not finite_number(v):
        raise StudyError(f"{where}: must be a finite number, got {_text(v)}")
    return float(v)


def _text(v: Any) -> str:
    """A value as a message quotes it: cut, and an integer beyond floats by its size."""
    if isinstance(v, int) and not isinstance(v, bool) and v.bit_length() > 1024:
        return f"an integer of about {int(v.bit_length() * math.log10(2)) + 1} digits"
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _get(request: Mapping[str, Any], quantity: str) -> float | None:
    """The nominal request's value of ``quantity`` (None when the request does not give it)."""
    if quantity.startswith("model."):
        v = (request.get("model") or {}).get(quantity[6:])
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None
    field, i, sign, _ = QUANTITIES[quantity]
    if quantity == "base_inertia":  # a factor on the nominal's own
        return 1.0 if isinstance(request.get("base"), Mapping) else None
    node: Any = request
    for k in field.split("."):
        node = node.get(k) if isinstance(node, Mapping) else None
    if field == "start.velocity" and node is None:
        return 0.0
    if isinstance(node, list):
        node = node[i] if i < len(node) else None
    return sign * float(node) if isinstance(node, (int, float)) and not isinstance(node, bool) else None


def _set(request: dict[str, Any], quantity: str, value: float, nominal: Mapping[str, Any]) -> None:
    if quantity.startswith("model."):
        request["model"] = {**(request.get("model") or {}), quantity[6:]: float(value)}
        return
    field, i, sign, _ = QUANTITIES[quantity]
    if quantity in ("base_mass", "base_inertia"):  # the current inertia scaled: commutes with the other
        b = dict(request["base"])
        k = float(value) / float(b["mass"]) if quantity == "base_mass" else float(value)
        b["inertia"] = (np.asarray(b["inertia"], dtype=float) * k).tolist()
        if quantity == "base_mass":
            b["mass"] = float(value)
        request["base"] = b
        return
    if quantity == "payload_mass":
        pl = dict(request.get("payload") or {})
        m0 = float((nominal.get("payload") or {}).get("mass") or 0.0)
        inertia = (nominal.get("payload") or {}).get("inertia")
        if inertia is not None and m0 > 0:  # the same vehicle shape, scaled
            pl["inertia"] = (np.asarray(inertia, dtype=float) * (float(value) / m0)).tolist()
        pl["mass"] = float(value)
        request["payload"] = pl
        return
    head, tail = field.split(".")
    node = dict(request.get(head) or {})
    vec = list(node.get(tail) or ([0.0] * 6 if tail == "velocity" else [0.0] * 3))
    vec[i] = sign * float(value)
    node[tail] = vec
    request[head] = node


def study_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Study:
    """A :class:`Study` from ``{"nominal": request, "dispersions": {quantity: {...}}}``.

    Raises
    ------
    StudyError
        A missing or unknown field, an unknown quantity or distribution, a parameter missing or
        impossible (sigma <= 0, low >= high, a mean outside a truncated normal's bounds); the
        message names the field.
    """
    if not isinstance(data, Mapping):
        raise StudyError(f"{source}: a study is an object with 'nominal' and 'dispersions'")
    unknown = set(data) - {"nominal", "dispersions", "faults"}
    if unknown:
        raise StudyError(f"{source}: unknown field {sorted(unknown)[0]!r} (known: nominal, dispersions, faults)")
    nominal = data.get("nominal")
    if not isinstance(nominal, Mapping):
        raise StudyError(f"{source}: 'nominal' (the nominal request, service/API.md) is missing or not an object")
    from ..errors import InvalidRequest
    from ..request import parse

    try:
        parse(dict(nominal))
    except InvalidRequest as exc:
        raise StudyError(f"{source}: nominal{'.' + exc.field if exc.field else ''}: {exc.message}") from None
    disp = data.get("dispersions")
    if not isinstance(disp, Mapping) or not disp:
        raise StudyError(f"{source}: 'dispersions' (quantity -> distribution) is missing or empty")
    out = []
    for q, spec in disp.items():
        where = f"{source}: dispersions.{q}"
        if q not in QUANTITIES and not (q.startswith("model.") and len(q) > 6):
            raise StudyError(f"{where}: unknown quantity (known: {', '.join(QUANTITIES)}, or model.<parameter>)")
        if not isinstance(spec, Mapping):
            raise StudyError(f"{where}: must be a table with 'distribution' and its parameters")
        kind = spec.get("distribution")
        if kind not in DISTRIBUTIONS:
            raise StudyError(f"{where}.distribution: must be one of {', '.join(DISTRIBUTIONS)}, got {kind!r}")
        need = {"normal": {"sigma"}, "uniform": {"low", "high"}, "truncnormal": {"sigma", "low", "high"}}[kind]
        allowed = need | {"distribution"} | ({"mean"} if kind != "uniform" else set())
        extra = set(spec) - allowed
        if extra:
            raise StudyError(f"{where}.{sorted(extra)[0]}: not a parameter of a {kind} distribution "
                             f"(it takes {', '.join(sorted(allowed - {'distribution'}))})")
        for k in sorted(need - set(spec)):
            raise StudyError(f"{where}.{k}: missing (a {kind} distribution needs {', '.join(sorted(need))})")
        head = "" if q.startswith("model.") else QUANTITIES[q][0].split(".")[0]
        if head in _OBJECTS and not isinstance(nominal.get(head), Mapping):
            raise StudyError(f"{where}: the nominal request has no {head} to disperse")
        vals = {k: _number(spec[k], f"{where}.{k}") for k in need | ({"mean"} & set(spec))}
        if kind != "uniform" and "mean" not in vals:
            m = _get(nominal, q)
            if m is None:
                raise StudyError(f"{where}.mean: missing, and the nominal request gives no {q}")
            vals["mean"] = m
        if "sigma" in vals and not vals["sigma"] > 0:
            raise StudyError(f"{where}.sigma: must be positive, got {vals['sigma']!r}")
        if "low" in vals and not vals["high"] > vals["low"]:
            raise StudyError(f"{where}: high ({vals['high']!r}) must exceed low ({vals['low']!r})")
        if kind == "truncnormal" and not vals["low"] <= vals["mean"] <= vals["high"]:
            raise StudyError(f"{where}.mean: {vals['mean']!r} is outside [low, high]")
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow here is what is refused below
            ends = Dispersion(quantity=q, distribution=kind, **vals).ppf(np.array(_DESIGN_ENDS))
            if q == "payload_mass":  # the inertia scales with the mass: it must stay a number too
                m0 = _get(nominal, q) or 0.0
                inertia = np.abs(np.asarray((nominal.get("payload") or {}).get("inertia") or [0.0], float))
                ends = np.append(ends, ends * (inertia.max() / m0) if m0 > 0 else [])
        if not np.all(np.isfinite(ends)):  # the draws must be numbers a request can carry
            raise StudyError(f"{where}: draws values beyond the float range (from {ends[0]:g} to {ends[1]:g}"
                             f"{', the inertia scaled with them' if q == 'payload_mass' else ''}); give a narrower "
                             f"distribution")
        out.append(Dispersion(quantity=q, distribution=kind, **vals))
    faults = FaultDraw.from_dict(data["faults"], f"{source}: faults") if "faults" in data else None
    if faults is not None and nominal.get("faults"):
        raise StudyError(f"{source}: faults: the nominal request has faults of its own; draw them or give them")
    return Study(nominal=copy.deepcopy(dict(nominal)), dispersions=tuple(out), source=source, faults=faults)


def load_study(path: str | os.PathLike) -> Study:
    """Read a study file: ``.toml``, else JSON.

    Raises
    ------
    OSError
        Unreadable. StudyError : not a study (the field named).
    """
    p = Path(path)
    fmt = "TOML" if p.suffix.lower() == ".toml" else "JSON"
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise StudyError(f"{p}: not {fmt} text (not UTF-8: {exc.reason} at byte {exc.start})") from None
    try:
        data = tomllib.loads(text) if fmt == "TOML" else read_json(text)
    except RecursionError:
        raise StudyError(f"{p}: not {fmt} a study can be (nested too deeply)") from None
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        raise StudyError(f"{p}: not {fmt} ({exc})") from None
    try:  # numbers beyond floats, nesting and sizes, named by their path, as a request's
        check_plain(data)
    except InvalidRequest as exc:
        raise StudyError(f"{p}: {exc.field + ': ' if exc.field else ''}{exc.message}") from None
    return study_from_dict(data, str(p))


def sample_count(n: int, settings: StudySettings | None = None) -> int:
    """``n`` when a study may draw that many samples (1 to studies.toml ``montecarlo.max_samples``).

    Raises
    ------
    StudyError
        Otherwise, saying the range.
    """
    most = (settings if settings is not None else study_settings()).max_samples
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= most:
        raise StudyError(f"the number of samples must be 1 to {most} (planner/analyses/studies.toml "
                         f"montecarlo.max_samples), got {n!r}")
    return n


def draw(study: Study, n: int, *, seed: int = 0, sampler: str = "sobol") -> np.ndarray:
    """(n, d) values of the d dispersed quantities (columns in :attr:`Study.quantities` order);
    with ``faults`` one more column, the fault's design coordinate in (0, 1) (:meth:`FaultDraw.pick`).

    ``sobol``: scrambled Sobol points (balanced when n is a power of two); ``lhs``: a Latin
    hypercube; both seeded by ``seed``. Each coordinate u goes through its distribution's
    inverse CDF (kept inside (0, 1): an end point of the design would map to an infinite value).
    """
    from scipy.stats import qmc

    sample_count(n)
    d = len(study.dispersions) + (study.faults is not None)
    if sampler == "sobol":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "balance properties ... power of 2"
            u = qmc.Sobol(d, scramble=True, seed=seed).random(n)
    elif sampler == "lhs":
        u = qmc.LatinHypercube(d, seed=seed).random(n)
    else:
        raise ValueError(f"sampler {sampler!r} is not one of {', '.join(SAMPLERS)}")
    u = np.clip(u, *_DESIGN_ENDS)
    cols = [disp.ppf(u[:, j]) for j, disp in enumerate(study.dispersions)]
    return np.column_stack(cols + ([u[:, -1]] if study.faults is not None else []))


def sample_requests(study: Study, values: np.ndarray) -> list[dict[str, Any]]:
    """One request per row of ``values`` (n, d) (:func:`draw`): the nominal with each quantity set
    (and the drawn fault, :func:`sample_fault`), and an ``id`` ``<nominal id or "sample">-<k>`` (k from 1)."""
    base = study.nominal.get("id") if isinstance(study.nominal.get("id"), str) else "sample"
    out = []
    for k, row in enumerate(np.atleast_2d(values), start=1):
        r = copy.deepcopy(study.nominal)
        for disp, v in zip(study.dispersions, row):
            _set(r, disp.quantity, float(v), study.nominal)
        if study.faults is not None:
            r = with_faults(r, sample_fault(study, row))
        r["id"] = f"{base[:200]}-{k:05d}"
        out.append(r)
    return out


def sample_fault(study: Study, row: Sequence[float]) -> list[dict[str, Any]]:
    """The failed drives of a sample (its row of :func:`draw`): none without ``study.faults``."""
    return study.faults.pick(float(row[len(study.dispersions)])) if study.faults is not None else []


def sample_cases(study: Study, values: np.ndarray) -> list[Case]:
    """The samples as batch cases, named ``sample-<k>`` (the reply files' stems)."""
    return [Case(name=f"sample-{k:05d}", source=f"{study.source} sample {k}",
                 text=json.dumps(r, separators=(",", ":")), request=r)
            for k, r in enumerate(sample_requests(study, values), start=1)]


# -- the report --------------------------------------------------------------------------------
def wilson_interval(k: int, n: int, confidence: float) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n at ``confidence`` (two-sided)."""
    from scipy.stats import norm

    if n == 0:
        return 0.0, 1.0
    z = float(norm.ppf(0.5 + confidence / 2))
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, c - h), min(1.0, c + h)


def clopper_pearson_interval(k: int, n: int, confidence: float) -> tuple[float, float]:
    """Clopper-Pearson ("exact") interval of k/n at ``confidence`` (two-sided)."""
    from scipy.stats import beta

    if n == 0:
        return 0.0, 1.0
    a = 1 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def limit_margins(reply: Mapping[str, Any]) -> dict[str, float]:
    """Margin of each verified check of a solved reply (see the module docstring), from its
    ``verification.worst``: {check key: margin}, 0 at the limit, < 0 past it."""
    worst = ((reply.get("verification") or {}).get("worst") or {})
    out = {}
    for key, w in worst.items():
        c = _CHECKS.get(key)
        if c is None or not isinstance(w, Mapping):
            continue
        v, lim = w.get("value"), w.get("limit")
        if not isinstance(v, (int, float)) or not isinstance(lim, (int, float)) or lim == 0:
            continue
        out[key] = (v - lim) / lim if c.below else 1 - v / lim
    return out


def dispersion_report(study: Study, values: np.ndarray, cases: Sequence[Case], replies: Mapping[str, Mapping],
                      *, seed: int, sampler: str, settings: StudySettings | None = None) -> dict[str, Any]:
    """The report of a study (plain data, ``report.json``).

    Parameters
    ----------
    values : (n, d) the drawn values; cases : the n sample cases; replies : case name -> reply
    (the samples done; a missing one counts as missing).

    Returns
    -------
    dict
        ``study`` (source, digest, n, seed, sampler, dispersions), ``counts`` per status,
        ``capture`` (probability = solved / (solved + infeasible), ``captured``, ``determined``,
        ``errors`` and ``missing`` (excluded from the probability), ``confidence``, the
        ``wilson`` and ``clopper_pearson`` intervals, and ``if_errors`` the range the
        probability would span were every error either), ``margins`` per check key (``label``,
        ``n``, ``percentiles`` [%] -> margin, ``histogram`` edges and counts over [0, 1]; a
        margin beyond either end counts in the end bin), ``worst`` (the infeasible samples,
        then the solved ones of least margin: name, status, values, min margin and its check,
        reason, request), ``samples`` (per sample: name, status, values, margins, min margin).
    """
    st = settings if settings is not None else study_settings()
    qs = study.quantities
    samples = []
    for case, row in zip(cases, np.atleast_2d(values)):
        r = replies.get(case.name)
        status = "missing" if r is None else (r.get("status") if r.get("status") in ("solved", "infeasible") else "error")
        margins = limit_margins(r) if status == "solved" else {}
        low = min(margins.items(), key=lambda kv: kv[1]) if margins else (None, None)
        err = (r or {}).get("error") if isinstance((r or {}).get("error"), Mapping) else {}
        fault = {"fault": fault_name(sample_fault(study, row))} if study.faults is not None else {}
        samples.append({"name": case.name, "status": status, "values": dict(zip(qs, map(float, row))), **fault,
                        "margins": margins, "min_margin": low[1], "min_margin_check": low[0],
                        "reason": (r or {}).get("reason") if status == "infeasible" else
                        (f"{err.get('code')}: {err.get('message')}" if status == "error" else None)})
    counts = {s: sum(x["status"] == s for x in samples) for s in ("solved", "infeasible", "error", "missing")}
    k, m = counts["solved"], counts["solved"] + counts["infeasible"]
    e, n = counts["error"], len(samples)
    conf = st.confidence
    capture = {"probability": (k / m) if m else None, "captured": k, "determined": m, "errors": e,
               "missing": counts["missing"], "confidence": conf,
               "wilson": list(wilson_interval(k, m, conf)), "clopper_pearson": list(clopper_pearson_interval(k, m, conf)),
               "if_errors": [k / (m + e), (k + e) / (m + e)] if (m + e) else None}
    edges = np.linspace(0.0, 1.0, st.histogram_bins + 1)
    margins: dict[str, Any] = {}
    for key, c in _CHECKS.items():
        vals = np.array([x["margins"][key] for x in samples if key in x["margins"]])
        if vals.size == 0:
            continue
        counts_h, _ = np.histogram(np.clip(vals, 0.0, 1.0), bins=edges)
        margins[key] = {"label": c.label, "n": int(vals.size),
                        "percentiles": {f"{q:g}": float(np.percentile(vals, q)) for q in st.percentiles},
                        "histogram": {"edges": edges.tolist(), "counts": counts_h.tolist()}}
    by_name = {c.name: c for c in cases}
    ranked = sorted((x for x in samples if x["status"] in ("infeasible", "solved")),
                    key=lambda x: (x["status"] != "infeasible", x["min_margin"] if x["min_margin"] is not None else 0.0))
    worst = [{**{k2: x[k2] for k2 in ("name", "status", "values", "fault", "min_margin", "min_margin_check",
                                      "reason") if k2 in x},
              "request": by_name[x["name"]].request} for x in ranked[:st.worst]]
    out = {"study": {"source": study.source, "digest": study.digest, "n": n, "seed": seed, "sampler": sampler,
                     "dispersions": [{**d.to_dict(), "unit": _unit(d.quantity)} for d in study.dispersions]},
           "counts": counts, "capture": capture, "margins": margins, "worst": worst, "samples": samples}
    if study.faults is not None:
        out["study"]["faults"] = study.faults.to_dict()
        out["by_fault"] = _by_fault(samples, conf)
    return out


def _by_fault(samples: Sequence[Mapping[str, Any]], confidence: float) -> dict[str, Any]:
    """Per fault mode ("healthy" for a sample without a failed drive, then the modes in
    :data:`~planner.problem.FAULT_MODES` order): captured, determined, the probability and its
    Wilson interval (errors and missing samples left out, as in the whole)."""
    out = {}
    for mode in ("healthy", *FAULT_MODES):
        of = [x for x in samples if (x["fault"] == "healthy") == (mode == "healthy")
              and (mode == "healthy" or x["fault"].split("-", 1)[1].startswith(mode))]
        if not of:
            continue
        k = sum(x["status"] == "solved" for x in of)
        m = k + sum(x["status"] == "infeasible" for x in of)
        out[mode] = {"n": len(of), "captured": k, "determined": m, "probability": k / m if m else None,
                     "wilson": list(wilson_interval(k, m, confidence))}
    return out


def format_report(report: Mapping[str, Any]) -> str:
    """The printed summary of a report (a few lines)."""
    s, c, cap = report["study"], report["counts"], report["capture"]
    lines = [f"study         {s['source']}: {s['n']} samples ({s['sampler']}, seed {s['seed']}) of "
             + ", ".join(f"{d['quantity']} {d['distribution']}" for d in s["dispersions"]),
             "results       " + ", ".join(f"{v} {k}" for k, v in c.items() if v)]
    if cap["probability"] is None:
        lines.append("capture       no sample determined (solved or infeasible)")
    else:
        pct = int(round(100 * cap["confidence"]))
        lines.append(f"capture       P = {cap['probability']:.4f} ({cap['captured']}/{cap['determined']}); {pct} % "
                     f"Wilson [{cap['wilson'][0]:.4f}, {cap['wilson'][1]:.4f}], Clopper-Pearson "
                     f"[{cap['clopper_pearson'][0]:.4f}, {cap['clopper_pearson'][1]:.4f}]")
    if cap["errors"] or cap["missing"]:
        lines.append(f"not counted   {cap['errors']} error, {cap['missing']} missing"
                     + (f" (with the errors either way P would be in [{cap['if_errors'][0]:.4f}, "
                        f"{cap['if_errors'][1]:.4f}])" if cap["errors"] and cap["if_errors"] else ""))
    if report["margins"]:
        lines.append("margins       check               min     p5    p50  (fraction of the limit left, re-simulated)")
        for key, mg in sorted(report["margins"].items(), key=lambda kv: kv[1]["percentiles"].get("0", 0.0)):
            p = mg["percentiles"]
            lines.append(f"              {key:<16} {p.get('0', float('nan')):6.3f} {p.get('5', float('nan')):6.3f} "
                         f"{p.get('50', float('nan')):6.3f}")
    pct = int(round(100 * cap["confidence"]))
    for mode, b in (report.get("by_fault") or {}).items():
        p = "-" if b["probability"] is None else f"{b['probability']:.4f}"
        lines.append(f"{'by fault' if mode == next(iter(report['by_fault'])) else '':<14}{mode:<8} P = {p} "
                     f"({b['captured']}/{b['determined']}); {pct} % Wilson [{b['wilson'][0]:.4f}, {b['wilson'][1]:.4f}]")
    for w in report["worst"]:
        what = (w["reason"] or "").split("binding: ")[-1].split("; ")[0] if w["status"] == "infeasible" else \
            f"min margin {w['min_margin']:.3f} ({w['min_margin_check']})"
        vals = ", ".join(([w["fault"]] if "fault" in w else []) + [f"{k}={v:.4g}" for k, v in w["values"].items()])
        lines.append(f"worst         {w['name']} {w['status']}: {what}; {vals}")
    return "\n".join(lines)


# -- a study run -------------------------------------------------------------------------------
STUDY_FILE = "study.json"    # DIR/study.json: the study, design and drawn values DIR holds
SAMPLES_FILE = "samples.jsonl"  # DIR/samples.jsonl: the sample requests, a CASES file
REPORT_FILE = "report.json"


@dataclasses.dataclass(frozen=True)
class StudyRun:
    """What :func:`run_study` did.

    report : dict (:func:`dispersion_report`); report_path : Path of report.json;
    result : the batch's result (``planned``, ``skipped``, ``missing``, ``interrupted``,
    ``failure``, ``rows``: see :class:`planner.analyses.runner.BatchResult`).
    """

    report: dict[str, Any]
    report_path: Path
    result: BatchResult


def _write_json(obj: Any, path: Path) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def run_study(study: Study, n: int, out_dir: str | os.PathLike, plan_many: PlanMany, *, seed: int = 0,
              sampler: str = "sobol", overrides: Mapping[str, Any] | None = None, retry_errors: bool = False,
              progress: bool | None = None, settings: StudySettings | None = None) -> StudyRun:
    """Draw the samples, plan them through ``plan_many`` and write the report.

    Parameters
    ----------
    study : Study
    n : int
        Samples.
    out_dir : path
        The results folder: ``study.json`` (the study's digest, n, seed, sampler, overrides and
        the drawn values), ``samples.jsonl`` (the requests), what ``run`` writes (one
        ``sample-<k>.json`` per sample, ``requests/``, ``summary.csv``) and ``report.json``.
    plan_many : PlanMany
        The runner (``service.batch.LocalPlanMany`` or ``ZenohPlanMany``); the samples go through
        :func:`planner.analyses.runner.run_batch`, which skips those done, so a rerun resumes.
    seed, sampler : the design (see :func:`draw`).
    overrides : dict, optional
        Command-line overrides (``model``, ``model_base``, ``timeout``, ``grid``) applied to every
        sample (recorded: a folder belongs to one set).
    retry_errors, progress : as :func:`planner.analyses.runner.run_batch`.

    Raises
    ------
    StudyError
        ``out_dir`` already holds another study, design or set of overrides.
    """
    sample_count(n, settings)  # before any file is made
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    meta = json.loads(json.dumps({"study": study.digest, "n": n, "seed": seed, "sampler": sampler,
                                  "overrides": dict(overrides or {})}))
    meta_file = out / STUDY_FILE
    if meta_file.exists():
        try:
            old = json.loads(meta_file.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = None
        if not isinstance(old, dict) or {k: old.get(k) for k in meta} != meta:
            raise StudyError(f"{out} holds another study or design ({meta_file}): use another folder, or the "
                             "same file, number of samples, seed, sampler and overrides to resume")
    values = draw(study, n, seed=seed, sampler=sampler)
    cases = sample_cases(study, values)
    quantities = study.quantities + (["fault"] if study.faults is not None else [])  # the fault's design coordinate
    _write_json({**meta, "source": study.source, "quantities": quantities, "values": values.tolist()},
                meta_file)
    from .cases import write_cases
    from ..reports.replyfiles import read_reply

    write_cases([c.request for c in cases], out / SAMPLES_FILE)
    result = run_batch(cases, out, plan_many, **dict(overrides or {}), retry_errors=retry_errors, progress=progress)
    replies = {}
    for c in cases:
        f = out / f"{c.name}.json"
        if f.exists():
            try:
                replies[c.name] = read_reply(f)
            except (OSError, ValueError):
                pass
    report = dispersion_report(study, values, cases, replies, seed=seed, sampler=sampler, settings=settings)
    path = out / REPORT_FILE
    _write_json(report, path)
    return StudyRun(report=report, report_path=path, result=result)
