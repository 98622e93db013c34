"""The wire format of the service: its keys, plan ids, JSON bodies, and replies split into parts.

Keys (``<prefix>`` defaults to ``dockplan``, one prefix per docking port; service/API.md, "Over
Zenoh"), built by :func:`keys` and :func:`query_key` only::

    <prefix>/plan                   GET: the request in the payload; answered by ONE instance
    <prefix>/info                   GET: the info document
    <prefix>/planner/<zid>/plan     the same, answered by the instance <zid> only
    <prefix>/planner/<zid>/info
    <prefix>/planners/<zid>         liveliness token: the instance <zid> is up and serving
    <prefix>/leader/<zid>           liveliness token: <zid> answers <prefix>/plan and /info now

A solved reply gets its ``plan_id`` (``<tag>-<n>``, the format of :mod:`planner.store`, which
names the plans it files) after the worker has encoded it: :func:`with_plan_id`, exact and
cheap (no second encoding).

A client with a small receive buffer (zenoh-pico's default build takes messages of at most
4096 bytes) asks for ``reply.max_bytes``; the service then sends the reply as several Zenoh
replies, each a JSON object of at most that many bytes::

    {"id": "...", "part": 0, "parts": 3, "first": 0, <every scalar field>, "t": [...], ...}
    {"id": "...", "part": 1, "parts": 3, "first": 41, "t": [...], "tau": [...], ...}
    {"id": "...", "part": 2, "parts": 3, "first": 83, "t": [...], "tau": [...], ...}

``part`` is 0-based, ``first`` the index of the part's first sample, and each part carries its
slice of every returned array (all arrays are sliced at the same samples, so a part can be
used on its own: sample ``first + i`` of every array). The scalar and object fields (status,
verification, solver, peaks, ...) come in part 0 only; part 0 may carry no samples when they
fill it. :func:`join` rebuilds the reply; :func:`least_max_bytes` tells, before a solve, the
bytes a reply's floor needs. The bodies are compact ASCII JSON (no NaN or
Infinity: a non-finite number, which JSON cannot carry, is sent as ``null``), so a C parser on
a flight computer reads them as they are.

The parts of one reply share a key expression, so a client must query with consolidation
NONE (zenoh-pico: ``z_query_consolidation_none()``): the default consolidation keeps only the
last reply per key.
"""
from __future__ import annotations

import json
import math
from typing import Any, Iterable, Mapping

import orjson

from planner.errors import InvalidRequest
from planner.store import PLAN_ID_MAX

__all__ = ["SAMPLE_ARRAYS", "ENVELOPE", "keys", "query_key", "zid_of", "PLAN_ID_ROOM", "with_plan_id", "encode",
           "decode", "split", "join", "is_part", "least_max_bytes"]

# The per-sample arrays of a reply (service/API.md; the same names as planner.request.REPLY_FIELDS,
# which a test checks). Only these are sliced, by their first axis (gain's samples are 6 x 12);
# every other field is scalar and goes in part 0.
SAMPLE_ARRAYS = ("t", "alpha", "alpha_dot", "tau", "pose", "velocity", "leg_length", "interface_load", "phase",
                 "base_pose", "base_velocity", "gain")
# The fields each part adds to the reply's own.
ENVELOPE = ("part", "parts", "first")


# ------------------------------------------------------------------------------------ keys
def keys(prefix: str, zid: str | None = None) -> dict[str, str]:
    """The key expressions of the service under ``prefix`` (no leading or trailing ``/``):
    ``plan``, ``info`` (the shared keys), ``planners``, ``leaders`` (the liveliness tokens, a
    wildcard each) and, of the instance ``zid`` when given, ``own_plan``, ``own_info``,
    ``token`` and ``leader``."""
    k = {"plan": f"{prefix}/plan", "info": f"{prefix}/info", "planners": f"{prefix}/planners/*",
         "leaders": f"{prefix}/leader/*"}
    if zid is not None:
        k.update({"own_plan": f"{prefix}/planner/{zid}/plan", "own_info": f"{prefix}/planner/{zid}/info",
                  "token": f"{prefix}/planners/{zid}", "leader": f"{prefix}/leader/{zid}"})
    return k


def query_key(prefix: str, what: str, instance: str | None = None) -> str:
    """The key to query for ``what`` ("plan" or "info"): the shared one, or instance ``instance``'s own."""
    if what not in ("plan", "info"):
        raise ValueError(f"the service answers plan and info, not {what!r}")
    return keys(prefix, instance)[f"own_{what}" if instance else what]


def zid_of(token_key: str) -> str:
    """The Zenoh id a liveliness token's key ends with (``<prefix>/planners/<zid>``, ``<prefix>/leader/<zid>``)."""
    return str(token_key).rsplit("/", 1)[-1]


# -------------------------------------------------------------------------------- plan ids
# The bytes ',"plan_id":"<id>"' that part 0 of a split reply keeps free for the plan id the
# serving process writes into it (with_plan_id); the id's format is planner.store's.
PLAN_ID_ROOM = len(',"plan_id":""') + PLAN_ID_MAX


def with_plan_id(body: bytes, plan_id: str) -> bytes:
    """An encoded reply (or part 0 of one) with ``"plan_id": plan_id`` added as its last field.

    Exactly the body :func:`encode` gives for the reply with that field last (a solved reply's
    order), without encoding the reply again (a plan's reply of tens of kB takes milliseconds
    to encode; this is a copy of its bytes). Part 0 of a split reply has :data:`PLAN_ID_ROOM`
    bytes kept free for it (:func:`split` ``room``).
    """
    if not body.endswith(b"}") or body == b"{}":
        raise ValueError("a plan id goes into an encoded reply object with at least one field")
    return body[:-1] + b',"plan_id":' + encode(plan_id) + b"}"


# ------------------------------------------------------------------------------ JSON bodies
def _plain(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def encode(obj: Any) -> bytes:
    """Compact ASCII JSON bytes of ``obj``; NaN and Infinity become ``null``.

    By orjson (a reply's arrays of tens of thousands of floats: about 50x faster than the
    standard library, the floats in the same shortest round-trip digits, NaN and Infinity as
    null), unless the text is not ASCII (a non-ASCII string, which the standard library escapes
    as ``\\uXXXX``) or orjson refuses the value (a non-string key, an integer beyond 64 bits):
    then by the standard library, with the same meaning."""
    try:
        body = orjson.dumps(obj)
        if body.isascii():
            return body
    except TypeError:  # orjson.JSONEncodeError is a TypeError
        pass
    try:
        text = json.dumps(obj, separators=(",", ":"), allow_nan=False)
    except ValueError:
        text = json.dumps(_plain(obj), separators=(",", ":"), allow_nan=False)
    return text.encode("ascii")


def decode(body: bytes | bytearray | memoryview | str) -> Any:
    """The JSON value of a reply body."""
    if isinstance(body, (bytes, bytearray, memoryview)):
        body = bytes(body).decode("utf-8")
    return json.loads(body)


def is_part(obj: Any) -> bool:
    """Whether a decoded reply body is one part of a split reply."""
    return isinstance(obj, Mapping) and "part" in obj and "parts" in obj and "first" in obj


def _arrays(reply: Mapping[str, Any]) -> tuple[list[str], int]:
    names = [k for k in SAMPLE_ARRAYS if isinstance(reply.get(k), list)]
    lengths = {k: len(reply[k]) for k in names}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"the reply's arrays differ in length: {lengths}")
    return names, (next(iter(lengths.values())) if lengths else 0)


class _Layout:
    """The sizes :func:`split` packs by: a reply's arrays, scalar fields and sample widths."""

    def __init__(self, reply: Mapping[str, Any]):
        self.names, self.n = _arrays(reply)
        self.rid = reply.get("id")
        self.scalars = {k: v for k, v in reply.items() if k not in self.names and k not in ENVELOPE and k != "id"}
        self.rows = {k: [encode(v) for v in reply[k]] for k in self.names}
        self.width = [sum(len(self.rows[k][i]) for k in self.names) for i in range(self.n)]
        self._empty = {k: [] for k in self.names}

    def base(self, part: int, parts: int, first: int, extra: Mapping[str, Any]) -> int:
        """Bytes of a part with no samples (its envelope, ``extra`` and the empty arrays)."""
        return len(encode({"id": self.rid, "part": part, "parts": parts, "first": first, **extra, **self._empty}))

    def head(self) -> int:
        """Bytes of part 0 with no samples: the scalar fields."""
        return self.base(0, 1, 0, self.scalars)

    def one_sample(self) -> int:
        """Bytes of a later part carrying the widest sample alone."""
        return self.base(1, 2, 0, {}) + (max(self.width) if self.width else 0)


def least_max_bytes(reply: Mapping[str, Any]) -> tuple[int, int]:
    """``(head, one_sample)``: the bytes :func:`split` needs for part 0 without samples, and for
    a part carrying one sample, of ``reply``; ``max_bytes`` must be at least both.

    Given a floor of the reply (its scalar fields at their shortest and one sample of its arrays,
    :func:`planner.request.reply_floor`), both are lower bounds known before the solve.
    """
    lay = _Layout(reply)
    return lay.head(), lay.one_sample()


def split(reply: Mapping[str, Any], max_bytes: int, *, room: int = 0) -> list[dict[str, Any]]:
    """Cut ``reply`` into parts whose compact JSON (:func:`encode`) is at most ``max_bytes``.

    Parameters
    ----------
    reply : mapping
        An service/API.md reply (any status); its arrays of :data:`SAMPLE_ARRAYS`, all of N samples.
    max_bytes : int
        The request's ``reply.max_bytes``.
    room : int
        Bytes part 0 keeps free for a field added after the split (:data:`PLAN_ID_ROOM`: the
        ``plan_id`` the serving process gives a solved plan, :func:`with_plan_id`).

    Returns
    -------
    list of dict
        The parts, in order (``part`` 0 .. ``parts`` - 1); a reply without arrays is one part.

    Raises
    ------
    planner.errors.InvalidRequest
        ``field`` "reply.max_bytes", when ``max_bytes`` cannot carry the scalar fields in part 0,
        or one sample of the requested arrays in a part.
    """
    lay = _Layout(reply)
    names, n, width, scalars = lay.names, lay.n, lay.width, lay.scalars

    def pack(parts_guess: int) -> list[tuple[int, int]] | None:
        """Greedy: a part of samples i..j-1 costs its envelope + sum(width) + (j-i-1) commas
        per array. None when a sample does not fit in a part of its own."""
        bounds: list[tuple[int, int]] = []
        i = 0
        while True:
            p = len(bounds)
            size = lay.base(p, parts_guess, i, scalars if p == 0 else {}) + (room if p == 0 else 0)
            j = i
            while j < n and size + width[j] + (len(names) if j > i else 0) <= max_bytes:
                size += width[j] + (len(names) if j > i else 0)
                j += 1
            if j == i and p > 0:
                return None
            bounds.append((i, j))
            if j >= n:
                return bounds
            i = j

    if lay.head() + room > max_bytes:
        raise InvalidRequest(f"{max_bytes} bytes cannot carry the reply's scalar fields "
                             f"({lay.head() + room} bytes needed in part 0)", "reply.max_bytes")
    # First with the parts count at its largest (samples + 1: its digits bound every index),
    # then at what that packing gave: the envelopes only shrink, so the second packing fits
    # too and is exact.
    bounds = pack(n + 1)
    if bounds is None:
        raise InvalidRequest(f"{max_bytes} bytes cannot carry one sample of the requested arrays "
                             f"({lay.one_sample()} bytes needed); ask for more bytes, or fewer arrays with "
                             "reply.fields", "reply.max_bytes")
    bounds = pack(len(bounds)) or bounds
    parts = []
    for p, (a, b) in enumerate(bounds):
        part: dict[str, Any] = {"id": lay.rid, "part": p, "parts": len(bounds), "first": a}
        if p == 0:
            part.update(scalars)
        for k in names:
            part[k] = list(reply[k][a:b])
        parts.append(part)
    for part in parts:  # the bound above is exact up to digits; check what is sent
        size = len(encode(part)) + (room if part["part"] == 0 else 0)
        if size > max_bytes:
            raise RuntimeError(f"part {part['part']} is {size} bytes > {max_bytes} (packing bound broken)")
    return parts


def join(parts: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """The reply that :func:`split` cut into ``parts`` (in any order).

    Raises ValueError when parts are missing, repeated, of different replies, or do not follow
    each other sample by sample.
    """
    got = sorted(parts, key=lambda p: p.get("part", -1))
    if not got:
        raise ValueError("no parts")
    total = got[0].get("parts")
    if not isinstance(total, int) or [p.get("part") for p in got] != list(range(total)):
        raise ValueError(f"parts {[p.get('part') for p in got]} do not make 0..{total}-1")
    if any(p.get("parts") != total or p.get("id") != got[0].get("id") for p in got):
        raise ValueError("the parts come from different replies")
    head = got[0]
    names = [k for k in SAMPLE_ARRAYS if isinstance(head.get(k), list)]
    out: dict[str, Any] = {k: v for k, v in head.items() if k not in ENVELOPE}
    if out.get("id") is None:
        out.pop("id", None)
    for k in names:
        out[k] = list(head[k])
    for p in got[1:]:
        n = len(out[names[0]]) if names else 0
        if p.get("first") != n:
            raise ValueError(f"part {p['part']} starts at sample {p.get('first')}, expected {n}")
        for k in names:
            if not isinstance(p.get(k), list):
                raise ValueError(f"part {p['part']} lacks the array {k!r}")
            out[k].extend(p[k])
    return out

