"""A small Python client of the planner service.

* :func:`plan` sends one request to ``<prefix>/plan`` (or to one instance) and returns the
  reply dict, reassembling the parts of ``reply.max_bytes``; an error reply raises
  :class:`PlanError` carrying the error body.
* :func:`plan_many` spreads a batch over every live instance (found through their liveliness
  tokens ``<prefix>/planners/<zid>``), as many requests in flight per instance as it has
  workers, re-sending a request answered ``busy``; it returns one reply dict per request (error
  replies included, as dicts).
* :func:`service_info` and :func:`discover`: the service's info document, the live instances.

A request with ``continue`` goes to the instance that made the plan it continues (the Zenoh id
its ``plan_id`` starts with, ``<prefix>/planner/<zid>/plan``) while that instance is alive (its
liveliness token), else to ``<prefix>/plan``, where an instance that does not hold the plan
plans cold (``solver.warm_start: false``).

Every function takes either an open ``session`` (kept open) or the options of one
(``connect``, ``mode``, ``config``), opened and closed around the call.

Keys are :mod:`service.protocol`'s, plan ids :mod:`planner.store`'s. Errors (each says what was tried, the key and
the endpoints, and what to do; every error reply the client makes itself comes from
:func:`planner.errors.error_reply`, the service's shape)::

    ServiceError                      .reply: a service/API.md error reply dict; .code, .message, .field
    +-- PlanError                     the service answered with an error reply (its body)
    +-- NoReply (TimeoutError)        no planner answered within the wait (Zenoh's timeout)
        +-- NoPlanner                 no planner serves the key: the query ended at once, unanswered
    ConnectFailed (zenoh.ZError, ConnectionError)   no Zenoh session could be opened

Queries use consolidation NONE, so that the parts of a reply all arrive and no query waits on
more than the instance that answers; when two instances answer (a leader takeover), the first
one's reply is kept.
"""
from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from collections import defaultdict
from typing import Any, Iterator, Mapping, Sequence

import zenoh

from planner.errors import PlannerError, Timeout, error_reply
from planner.store import instance_of

from . import protocol
from .settings import file_config, settings

__all__ = ["ServiceError", "PlanError", "NoReply", "NoPlanner", "ConnectFailed", "plan", "plan_many",
           "service_info", "discover", "open_session", "session_config"]


class ServiceError(Exception):
    """Base of the client's errors; ``reply`` is a service/API.md error reply dict."""

    def __init__(self, reply: Mapping[str, Any]):
        self.reply = dict(reply)
        err = self.reply.get("error") or {}
        self.code: str = err.get("code", "internal")
        self.message: str = err.get("message", "")
        self.field: str | None = err.get("field")
        where = f" (field {self.field})" if self.field else ""
        super().__init__(f"{self.code}: {self.message}{where}")

    def to_dict(self) -> dict[str, Any]:
        """The error reply dict (a copy of ``reply``)."""
        return dict(self.reply)


class PlanError(ServiceError):
    """The service answered with an error reply (refused or failed); ``reply`` is its body."""


class NoReply(ServiceError, TimeoutError):
    """No planner answered on ``key`` within ``timeout`` seconds (reply code "timeout")."""

    def __init__(self, key: str, timeout: float, detail: str = "", via: str = ""):
        self.key, self.timeout = key, timeout
        super().__init__(error_reply(Timeout(self._text(key, timeout, detail, via))))

    @staticmethod
    def _text(key: str, timeout: float, detail: str, via: str) -> str:
        return (f"no planner answered on {key}{via} within {timeout:g} s{detail}; a plan may need a longer wait "
                f"(--wait), or every instance is busy")


class NoPlanner(NoReply):
    """No planner serves ``key``: Zenoh ended the query at once without a reply (no queryable
    matched it, or the instances reached declined it); raised without waiting out the timeout."""

    @staticmethod
    def _text(key: str, timeout: float, detail: str, via: str) -> str:
        prefix = key.rsplit("/", 1)[0]
        return (f"no planner answered on {key}{via}: none serves this key{detail} (the query ended at once, "
                f"unanswered); start one (`dockplan serve --prefix {prefix}`), or check --prefix and --connect")


class ConnectFailed(zenoh.ZError, ConnectionError):
    """No Zenoh session could be opened: nothing answers on the endpoints tried (no reply to
    carry, so not a :class:`ServiceError`; a ``zenoh.ZError`` still, as callers caught before);
    ``endpoints`` are those tried."""

    def __init__(self, endpoints: Sequence[str], detail: str):
        self.endpoints = list(endpoints)
        where = ", ".join(self.endpoints) or "the configured endpoints"
        super().__init__(f"cannot connect to {where} ({detail}); start the planner service there "
                         f"(`dockplan serve`) or its router, or check --connect")


def session_config(*, connect: str | Sequence[str] | None = None, mode: str | None = None,
                   config: str | os.PathLike | None = None) -> zenoh.Config:
    """A client session's zenoh.Config: ``config`` (json5 file) with the flags on top, or a
    Zenoh client of ``connect`` (default the embedded service, tcp/127.0.0.1:7447) with
    multicast scouting off."""
    if isinstance(connect, str):
        connect = [connect]
    connect = list(connect or [])
    if config is not None:
        return file_config(config, mode=mode, connect=connect)
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode or "client"))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("connect/endpoints", json.dumps(connect or [settings()["client"]["connect"]]))
    return cfg


@contextlib.contextmanager
def open_session(session: zenoh.Session | None = None, **options: Any) -> Iterator[zenoh.Session]:
    """``session`` itself, or a session opened from :func:`session_config` options and closed after.

    Raises
    ------
    ConnectFailed
        Zenoh cannot open the session (nothing answers on the endpoints).
    """
    if session is not None:
        yield session
        return
    cfg = session_config(**options)
    try:
        s = zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise ConnectFailed(_connect_endpoints(cfg), str(exc).split(" at /", 1)[0].strip()) from None
    try:
        yield s
    finally:
        s.close()


def _connect_endpoints(cfg: zenoh.Config) -> list[str]:
    """The endpoints a session of ``cfg`` connects to (what an error message names)."""
    try:
        tried = json.loads(cfg.get_json("connect/endpoints"))
    except zenoh.ZError:  # no such entry
        return []
    if isinstance(tried, dict):  # a per-mode map in a json5 file
        tried = [e for v in tried.values() for e in v]
    return [str(e) for e in tried]


def _via(session: zenoh.Session | None, **options: Any) -> str:
    """" via <endpoints>" of the session the options open ("" for a session given)."""
    if session is not None:
        return ""
    try:
        tried = _connect_endpoints(session_config(**options))
    except zenoh.ZError:  # a bad configuration file: open_session reports it
        tried = []
    return f" via {', '.join(tried) or 'the configured endpoints'}"


def _payload(request: Mapping[str, Any] | bytes | str) -> bytes:
    if isinstance(request, (bytes, bytearray, memoryview)):
        return bytes(request)
    if isinstance(request, str):
        return request.encode("utf-8")
    return json.dumps(request, separators=(",", ":"), allow_nan=False).encode("utf-8")


def _replier(reply: zenoh.Reply) -> str | None:
    try:
        rid = reply.replier_id
    except AttributeError:  # unstable API: absent in some builds
        return None
    return None if rid is None else str(rid.zid)


def _decode(body: bytes) -> Any:
    try:
        return protocol.decode(body)
    except (ValueError, UnicodeDecodeError):
        return error_reply(PlannerError(f"the service sent a body that is not JSON: {body[:80]!r}"))


# The body of the error reply Zenoh itself sends when a query's timeout runs out.
_ZENOH_TIMEOUT = b"Timeout"


def _get(session: zenoh.Session, key: str, payload: bytes | None, timeout: float,
         via: str = "") -> tuple[bool, Any, dict]:
    """Query ``key``; ``(ok, reply dict, attachment dict)`` of the first instance that answers
    completely, ignoring the replies of any other.

    Raises NoReply when the wait ran out, NoPlanner when Zenoh ended the query unanswered.
    """
    groups: dict[str | None, list[Any]] = defaultdict(list)
    timed_out = False
    handler = session.get(key, payload=payload, encoding=zenoh.Encoding.APPLICATION_JSON,
                          consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout)
    for reply in handler:
        who = _replier(reply)
        if reply.ok is not None:
            sample = reply.ok
            body = _decode(sample.payload.to_bytes())
            att = {}
            if sample.attachment is not None:
                with contextlib.suppress(ValueError, UnicodeDecodeError):
                    att = protocol.decode(sample.attachment.to_bytes())
            if not protocol.is_part(body):
                return True, body, att
            parts = groups[who]
            parts.append(body)
            if len(parts) == body["parts"]:
                try:
                    return True, protocol.join(parts), att
                except ValueError as exc:
                    return False, error_reply(PlannerError(f"bad parts from {who}: {exc}")), att
        else:
            raw = reply.err.payload.to_bytes()
            if raw == _ZENOH_TIMEOUT:  # Zenoh's own (the service's bodies are JSON): the wait ran out
                timed_out = True
                continue
            body = _decode(raw)
            if not isinstance(body, dict) or "error" not in body:
                body = error_reply(PlannerError(f"error reply: {body!r}"))
            return False, body, {}
    missing = "".join(f"; {len(p)} of {p[0]['parts']} parts from {w}" for w, p in groups.items() if p)
    if timed_out or missing:
        raise NoReply(key, timeout, missing, via)
    raise NoPlanner(key, timeout, "", via)


def _continued_instance(request: Mapping[str, Any] | bytes | str) -> str | None:
    """The Zenoh id named by the plan id of a request's ``continue`` (None: no continue)."""
    data = request
    if isinstance(request, (bytes, bytearray, memoryview, str)):
        try:
            data = json.loads(bytes(request) if not isinstance(request, str) else request)
        except (ValueError, UnicodeDecodeError):
            return None
    cont = data.get("continue") if isinstance(data, Mapping) else None
    pid = cont.get("id") if isinstance(cont, Mapping) else None
    return instance_of(pid) if isinstance(pid, str) else None


def _prefix(prefix: str | None) -> str:
    """The key prefix of the planners (default: settings ``zenoh.prefix``)."""
    return (prefix or settings()["zenoh"]["prefix"]).strip("/")


def _alive(session: zenoh.Session, prefix: str | None, zid: str, timeout: float) -> bool:
    """Whether instance ``zid`` (a plan id's tag: no wildcard in it) is up (its liveliness token answers)."""
    key = protocol.keys(_prefix(prefix), zid)["token"]
    return any(r.ok is not None for r in session.liveliness().get(key, timeout=timeout))


def _key(prefix: str | None, what: str, instance: str | None) -> str:
    return protocol.query_key(_prefix(prefix), what, instance)


def plan(request: Mapping[str, Any] | bytes | str, *, timeout: float | None = None, prefix: str | None = None,
         session: zenoh.Session | None = None, instance: str | None = None,
         connect: str | Sequence[str] | None = None, mode: str | None = None,
         config: str | os.PathLike | None = None) -> dict[str, Any]:
    """Ask the service for one plan.

    Parameters
    ----------
    request : dict, bytes or str
        The service/API.md request (a dict is sent as JSON).
    timeout : float, optional
        How long to wait for the reply [s] (default settings ``client.timeout``). The solve's
        own budget is the request's ``timeout``.
    prefix : str, optional
        Key prefix of the planners (default ``dockplan``).
    session : zenoh.Session, optional
        An open session to use; else one is opened from ``connect``/``mode``/``config``.
    instance : str, optional
        The Zenoh id of one instance to ask (``<prefix>/planner/<zid>/plan``). Without it, a
        request with ``continue`` goes to the instance its plan id names when that one is
        alive, else to ``<prefix>/plan``.

    Returns
    -------
    dict
        The service/API.md reply, as :func:`planner.api.plan_request` returns it: status "solved" (with
        the arrays) or "infeasible" (with ``reason``); the parts of ``reply.max_bytes`` joined.

    Raises
    ------
    PlanError
        The service answered with an error reply (status "error": refused or failed; ``.reply``
        the body, ``.code``, ``.message``, ``.field``).
    NoPlanner
        No planner serves the key (Zenoh ended the query at once, unanswered).
    NoReply
        No answer within ``timeout`` (NoPlanner is a NoReply too).
    ConnectFailed
        No Zenoh session could be opened from ``connect``/``mode``/``config``.
    """
    timeout = float(settings()["client"]["timeout"] if timeout is None else timeout)
    via = _via(session, connect=connect, mode=mode, config=config)
    with open_session(session, connect=connect, mode=mode, config=config) as s:
        if instance is None:
            made_by = _continued_instance(request)
            if made_by is not None and _alive(s, prefix, made_by, float(settings()["client"]["info_timeout"])):
                instance = made_by
        key = _key(prefix, "plan", instance)
        ok, body, _ = _get(s, key, _payload(request), timeout, via)
    if not ok:
        raise PlanError(body)
    return body


def service_info(*, timeout: float | None = None, prefix: str | None = None, session: zenoh.Session | None = None,
                 instance: str | None = None, connect: str | Sequence[str] | None = None, mode: str | None = None,
                 config: str | os.PathLike | None = None) -> dict[str, Any]:
    """The service's info document (``GET <prefix>/info``, or of one instance).

    Returns
    -------
    dict
        The planner's info (version, ``model`` parameters and ``digest``, kinds, methods,
        objectives, constraints, defaults) plus ``instance``: its Zenoh id, prefix, workers,
        queue, whether it leads, the live planners it knows, its process ids.

    Raises
    ------
    PlanError, NoPlanner, NoReply, ConnectFailed
        As :func:`plan`.
    """
    timeout = float(settings()["client"]["info_timeout"] if timeout is None else timeout)
    key = _key(prefix, "info", instance)
    via = _via(session, connect=connect, mode=mode, config=config)
    with open_session(session, connect=connect, mode=mode, config=config) as s:
        ok, body, _ = _get(s, key, None, timeout, via)
    if not ok:
        raise PlanError(body)
    return body


def discover(*, timeout: float | None = None, prefix: str | None = None, session: zenoh.Session | None = None,
             connect: str | Sequence[str] | None = None, mode: str | None = None,
             config: str | os.PathLike | None = None) -> list[str]:
    """The Zenoh ids of the live planner instances on ``prefix`` (their liveliness tokens).

    Returns
    -------
    list of str
        The ids, sorted; empty when none is live (no error: nothing to wait for).

    Raises
    ------
    ConnectFailed
        No Zenoh session could be opened.
    """
    timeout = float(settings()["client"]["info_timeout"] if timeout is None else timeout)
    key = protocol.keys(_prefix(prefix))["planners"]
    with open_session(session, connect=connect, mode=mode, config=config) as s:
        got = {protocol.zid_of(str(r.ok.key_expr)) for r in s.liveliness().get(key, timeout=timeout)
               if r.ok is not None}
    return sorted(got)


def plan_many(requests: Sequence[Mapping[str, Any] | bytes | str], *, timeout: float | None = None,
              prefix: str | None = None, session: zenoh.Session | None = None,
              connect: str | Sequence[str] | None = None, mode: str | None = None,
              config: str | os.PathLike | None = None, per_instance: int | None = None,
              retries: int | None = None, served_by: list | None = None) -> list[dict[str, Any]]:
    """Plan a batch on every live instance; one reply dict per request, in order.

    Each instance gets as many requests in flight as it has workers (its info's
    ``instance.workers``; or ``per_instance``). A request answered ``busy`` is sent again (to
    whichever instance is free next) up to ``retries`` times after a growing pause; an instance
    that stops answering is dropped and its request sent elsewhere. Error replies are returned
    as dicts (status "error"), not raised. ``served_by``, when given, is filled with the Zenoh
    id of the instance that answered each request.

    Returns
    -------
    list of dict
        One service/API.md reply per request, in order: solved, infeasible or error replies (an
        error reply is returned, not raised; a request no instance could take gets an
        "internal" error reply saying so).

    Raises
    ------
    NoPlanner
        No instance is live on the prefix.
    ConnectFailed
        No Zenoh session could be opened.
    """
    cs = settings()["client"]
    retries = int(cs["busy_retries"] if retries is None else retries)
    timeout = float(cs["timeout"] if timeout is None else timeout)
    n = len(requests)
    results: list[dict[str, Any] | None] = [None] * n
    who: list[str | None] = [None] * n
    with open_session(session, connect=connect, mode=mode, config=config) as s:
        zids = discover(session=s, prefix=prefix) if n else []
        if n and not zids:
            raise NoPlanner(_key(prefix, "plan", None), float(cs["info_timeout"]), " (no live instance)",
                            _via(session, connect=connect, mode=mode, config=config))
        slots: list[str] = []
        for z in zids:
            k = per_instance
            if k is None:
                try:
                    k = int(service_info(session=s, prefix=prefix, instance=z)["instance"]["workers"])
                except (ServiceError, KeyError, TypeError, ValueError):
                    k = 1
            slots += [z] * max(1, k)
        cond = threading.Condition()
        todo = list(range(n))[::-1]
        tries = [0] * n
        dead: set[str] = set()
        state = {"open": n}

        def settle(i: int, body: dict[str, Any], zid: str | None) -> None:
            results[i], who[i] = body, zid
            state["open"] -= 1
            cond.notify_all()

        def run(zid: str) -> None:
            while True:
                with cond:
                    while not todo and state["open"] > 0 and zid not in dead:
                        cond.wait()
                    if state["open"] == 0 or zid in dead:
                        return
                    i = todo.pop()
                try:
                    ok, body, att = _get(s, _key(prefix, "plan", zid), _payload(requests[i]), timeout)
                except NoReply as exc:
                    with cond:
                        dead.add(zid)
                        todo.append(i)
                        if not set(slots) - dead:  # nobody left: every open request fails
                            while todo:
                                settle(todo.pop(), exc.reply, None)
                        cond.notify_all()
                    return
                if not ok and body.get("error", {}).get("code") == "busy" and tries[i] < retries:
                    tries[i] += 1
                    time.sleep(min(float(cs["busy_backoff"]) * 2 ** (tries[i] - 1), float(cs["busy_backoff_max"])))
                    with cond:
                        todo.append(i)
                        cond.notify_all()
                    continue
                with cond:
                    settle(i, body, att.get("instance", zid) if isinstance(att, dict) else zid)

        threads = [threading.Thread(target=run, args=(z,), daemon=True) for z in slots]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    if served_by is not None:
        served_by[:] = who
    return [r if r is not None else error_reply(PlannerError("no instance could take this request"))
            for r in results]
