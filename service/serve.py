"""The Zenoh shell of the planner service: queryables, liveliness, leader election, the pool.

Its keys are :func:`service.protocol.keys` (service/API.md, "Over Zenoh"). Exactly one
instance answers ``<prefix>/plan``. Zenoh does not do that by itself: a query
reaches every matching queryable (all solve, and the default consolidation waits for all),
and ``complete=True`` queryables, of which a BEST_MATCHING query reaches one, lose their
route in clients when one of them is undeclared (seen with zenoh 1.10). Declaring and
undeclaring the shared queryable as leadership moves is not safe either: with zenoh 1.10 a
queryable undeclared and then its session closed leaves the router routing the later queries
of earlier queriers to it (each ends with a Zenoh "Timeout" error at its timeout), and a
client may find no route for a moment between one undeclaration and the next declaration.
So every instance declares ``<prefix>/plan`` and ``<prefix>/info`` once, for its whole life
(nothing but liveliness tokens is ever undeclared; the session's close removes the rest),
and the instances elect the one that answers:
each watches the ``<prefix>/planners/*`` tokens, and the one with the smallest Zenoh id (in
string order) answers and declares ``<prefix>/leader/<zid>``; the others drop the shared
queries at once, in the callback, which finishes their part of the query without a reply.
When the leader goes (its token vanishes: at shutdown, or when its session dies) the next
smallest id answers. A newcomer with a smaller id answers at once, and the old leader stops
when it sees the newcomer's leader token (and ``handover_linger`` more): for the moment of a
takeover two instances may both answer a query, never none; the client library keeps the
first instance's reply. A leader shutting down first withdraws its planner token and keeps
answering until a successor's leader token appears (bounded by ``handover_timeout``).
Batches spread over every instance through their own keys (see
:func:`service.client.plan_many`).

A request's way through an instance (each step one function)::

    Zenoh callback  Service._on_query         the query into the inbox (busy when it is full)
    dispatcher      Service._dispatch         its catch-all; Service._plan:
                    handler.prepare           parsed and validated once: a Job (the Request, its
                                              budget, the plan its continue names, from the store)
                    WorkerPool.submit         (busy when workers + queue are in flight)
    worker          handler.answer            plan_with_planner -> planner.api.plan_validated:
                                              Planner.solve (Ipopt), Planner.resampled,
                                              reply_from_plan; the reply encoded (parts), the
                                              solved plan with it, unnamed
    runner          WorkerPool._run_slot      its catch-all; WorkerPool._serve: deadlines,
                                              crashes, the worker's Answer as a JobResult to done:
                    handler.finish            the solved plan filed in the store, its plan_id
                                              written into the encoded reply
                    Service._send             reply / reply_err (application/json), then drop

Plans for ``continue`` live in the serving process, in a bounded :class:`planner.store.PlanStore`
tagged with the instance's Zenoh id (plan ids ``<zid>-<n>``, :func:`planner.store.plan_id`):
a job goes to its worker with the plan its ``continue`` names when it is held here, and a
solved plan is named and filed here when the worker returns it (before the reply is sent, so
that a ``continue`` that follows finds it). A ``continue`` of a plan another instance made is
planned cold (``solver.warm_start: false``); :func:`service.client.plan` sends a ``continue``
to the instance named in its plan id while that instance is alive.
"""
from __future__ import annotations

import errno
import json
import logging
import os
import queue as queue_mod
import signal
import socket
import sys
import threading
import time
from typing import Any, Callable, Sequence

import zenoh

from planner.errors import Busy, PlannerError
from planner.store import PlanStore

from . import protocol
from .handler import Body, WorkerPlan, error_body, finish, plan_with_planner, prepare
from .pool import SHUTTING_DOWN, JobResult, WorkerPool
from .settings import file_config, settings

__all__ = ["Service", "ServeError", "make_config", "check_listen", "main"]

log = logging.getLogger(__name__)

JSON = zenoh.Encoding.APPLICATION_JSON


class ServeError(RuntimeError):
    """The service cannot start: its Zenoh session does not open (an endpoint already in use, a
    router that does not answer, a bad configuration). The message names the endpoints and the
    flag to change."""


def make_config(*, mode: str | None = None, listen: Sequence[str] | None = None,
                connect: Sequence[str] | None = None, config: str | os.PathLike | None = None) -> zenoh.Config:
    """The zenoh.Config of the service's flags.

    Without ``config``: multicast scouting off and explicit endpoints only. ``mode`` defaults
    to "peer", or "client" when ``connect`` is given without ``listen`` (an instance behind a
    router; peers without a listener cannot reach each other through a router). A peer or
    router with neither ``listen`` nor ``connect`` listens on ``zenoh.default_listen``
    (tcp/127.0.0.1:7447): the embedded default, no router and no file.

    With ``config`` (a Zenoh json5 file, passed through): the file as it is, with only the
    flags given applied on top.
    """
    listen = list(listen or [])
    connect = list(connect or [])
    if config is not None:
        return file_config(config, mode=mode, listen=listen, connect=connect)
    if mode is None:
        mode = "client" if connect and not listen else "peer"
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"mode must be peer, client or router, got {mode!r}")
    if mode == "client" and listen:
        raise ValueError("a Zenoh client does not listen: use --mode peer or router with --listen")
    if mode == "client" and not connect:
        raise ValueError("a Zenoh client needs --connect (a router or peer to join)")
    if mode != "client" and not listen and not connect:
        listen = [settings()["zenoh"]["default_listen"]]
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


def _endpoints(config: zenoh.Config) -> dict[str, Any]:
    """The mode and the listen/connect endpoints of a Zenoh configuration (what a message names)."""
    out: dict[str, Any] = {}
    for name, path in (("mode", "mode"), ("listen", "listen/endpoints"), ("connect", "connect/endpoints")):
        try:
            out[name] = json.loads(config.get_json(path))
        except zenoh.ZError:  # a missing entry
            out[name] = None
    for name in ("listen", "connect"):  # a per-mode map {"peer": [...], ...} in json5 files
        if isinstance(out[name], dict):
            out[name] = out[name].get(out["mode"] or "peer", [])
    return out


def _zenoh_text(exc: BaseException) -> str:
    """A Zenoh error as one line, without the source location it appends (brackets closed)."""
    text = str(exc).split(" at /", 1)[0].strip().rstrip(".")
    return text + "]" * max(0, text.count("[") - text.count("]"))


def _open(config: zenoh.Config) -> zenoh.Session:
    """``zenoh.open(config)``, or :class:`ServeError` naming the endpoints and the flag to change."""
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        ep = _endpoints(config)
        listen = ", ".join(ep["listen"] or []) or "nothing"
        connect = ", ".join(ep["connect"] or []) or "nothing"
        text = _zenoh_text(exc)
        if "listener" in text or "in use" in text:
            hint = ("another service or Zenoh router may hold that endpoint: stop it, or listen on another "
                    "endpoint with --listen (e.g. another port)")
        elif "connect" in text.lower():
            hint = "start the router or peer it joins first, or check --connect"
        else:
            hint = "check --listen, --connect, --mode and --config"
        raise ServeError(f"cannot open the Zenoh session ({ep['mode'] or 'peer'}, listening on {listen}, connecting "
                         f"to {connect}): {text}; {hint}") from None


class Service:
    """One planner instance on a Zenoh session; see the module docstring.

    Parameters
    ----------
    config : zenoh.Config
        The session's configuration (:func:`make_config`).
    prefix : str
        Key prefix, e.g. ``dockplan/port1``.
    workers : int, optional
        Worker processes (default ``os.cpu_count()``).
    queue : int, optional
        Requests that may wait beyond those being solved (default settings ``pool.queue``).
    plan : WorkerPlan
        Plan function of the workers, a module-level function (default
        :func:`service.handler.plan_with_planner`, the planner's own).
    kill_grace : float, optional
        Seconds past a request's budget before its worker is killed (default settings).
    inbox_max : int, optional
        Queries that may wait for validation; one more is answered ``busy`` by Zenoh's callback
        itself (default settings ``zenoh.inbox_max``; 0 answers every query ``busy``).
    warm_up : bool
        With the planner's own plan function, every worker builds and solves the default
        shapes, with compiled element blocks, before the instance declares its liveliness
        token (:func:`service.pool.warm_up`): the first plan is served as fast as the next.
    """

    def __init__(self, config: zenoh.Config, *, prefix: str | None = None, workers: int | None = None,
                 queue: int | None = None, plan: WorkerPlan = plan_with_planner,
                 kill_grace: float | None = None, inbox_max: int | None = None, warm_up: bool = True):
        zs = settings()["zenoh"]
        self.prefix = (prefix or zs["prefix"]).strip("/")
        if not self.prefix or any(c in self.prefix for c in "*$?#"):
            raise ValueError(f"prefix must be a key expression without wildcards, got {prefix!r}")
        self.inbox_max = int(zs["inbox_max"] if inbox_max is None else inbox_max)
        if self.inbox_max < 0:
            raise ValueError(f"inbox_max must be >= 0, got {inbox_max!r}")
        self._config = config
        # Workers of the planner warm up (default shapes built and solved once, compiled
        # blocks loaded or compiled) before the pool starts: the token is declared after that.
        self.pool = WorkerPool(workers, plan=plan, queue=queue, kill_grace=kill_grace, warm_up=warm_up)
        self._handover_timeout = float(zs["handover_timeout"])
        self._linger = float(zs["handover_linger"])
        self._discovery_timeout = float(zs["discovery_timeout"])
        self._inbox: queue_mod.SimpleQueue = queue_mod.SimpleQueue()
        self._lock = threading.RLock()
        self._planners: set[str] = set()
        self._leaders: set[str] = set()
        self._changed = threading.Condition(self._lock)
        self._decl = threading.Lock()
        self._generation = 0  # bumped by every token change: no change is lost between turns
        self._token = None
        self._closing = False
        self._refusing = False  # shutting down: callbacks answer busy themselves
        self._leading = False
        self._leader_token = None
        self._declared: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._planner_info: dict[str, Any] | None = None
        self.session: zenoh.Session | None = None
        self.zid: str | None = None
        self.started = threading.Event()
        self.store: PlanStore | None = None  # made with the Zenoh id, in start()

    # ------------------------------------------------------------------------------ status
    @property
    def is_leader(self) -> bool:
        """Whether this instance answers ``<prefix>/plan`` now."""
        with self._lock:
            return self._leading

    def planners(self) -> set[str]:
        """The live instances this one knows of (itself included)."""
        with self._lock:
            return set(self._planners) | ({self.zid} if self.zid and not self._closing else set())

    # ----------------------------------------------------------------------------- startup
    def start(self) -> "Service":
        """Open the session, start the workers, declare the keys and elect; returns self.

        Raises
        ------
        ServeError
            The Zenoh session does not open (the message names the endpoints and the flag).
        """
        try:
            self.session = _open(self._config)  # first: a refused endpoint fails before workers spawn
            self.pool.start()
            self.zid = str(self.session.zid())
            self.store = PlanStore(tag=self.zid)
            k = protocol.keys(self.prefix, self.zid)
            s = self.session
            self._threads = [threading.Thread(target=self._dispatch, name="dockplan-dispatch", daemon=True),
                             threading.Thread(target=self._elect_loop, name="dockplan-elect", daemon=True)]
            self._threads[0].start()
            self._declared += [s.declare_queryable(k["own_plan"], self._on_query("plan", k["own_plan"])),
                               s.declare_queryable(k["own_info"], self._on_query("info", k["own_info"])),
                               s.declare_queryable(k["plan"], self._on_query("plan", k["plan"], shared=True)),
                               s.declare_queryable(k["info"], self._on_query("info", k["info"], shared=True))]
            lv = s.liveliness()
            self._declared.append(lv.declare_subscriber(k["planners"], self._on_token(self._planners),
                                                        history=True))
            self._declared.append(lv.declare_subscriber(k["leaders"], self._on_token(self._leaders),
                                                        history=True))
            for rep in lv.get(k["planners"], timeout=self._discovery_timeout):
                if rep.ok is not None:
                    with self._lock:
                        self._planners.add(protocol.zid_of(str(rep.ok.key_expr)))
            self._token = lv.declare_token(k["token"])
            with self._lock:
                self._planners.add(self.zid)
            self._reconcile()
            self._threads[1].start()
        except BaseException:
            self.close(grace=0.0)
            raise
        log.info("planner %s serving %s/plan with %d workers (queue %d)%s", self.zid, self.prefix,
                 self.pool.size, self.pool.queue, " as leader" if self.is_leader else "")
        self.started.set()
        return self

    def __enter__(self) -> "Service":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ---------------------------------------------------------------------------- election
    def _on_token(self, into: set[str]) -> Callable[[zenoh.Sample], None]:
        def cb(sample: zenoh.Sample) -> None:
            zid = protocol.zid_of(str(sample.key_expr))
            with self._lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    into.add(zid)
                else:
                    into.discard(zid)
                self._generation += 1
                self._changed.notify_all()
        return cb

    def _elect_loop(self) -> None:
        seen = -1  # reconcile at once: changes may have come before this thread started
        while True:
            with self._lock:
                while self._generation == seen and not self._closing:
                    self._changed.wait()
                if self._closing:
                    return
                seen = self._generation  # changes from now on are seen at the next turn
            self._reconcile()

    def _reconcile(self) -> None:
        """Answer the shared keys exactly when this instance has the smallest live id.

        Zenoh calls are made outside ``_lock`` (which Zenoh's callbacks take), serialized by
        ``_decl``.
        """
        with self._decl:
            with self._lock:
                if self._closing or self.session is None:
                    return
                live = self._planners | {self.zid}
                lead = min(live) == self.zid
                leading = self._leading
                # stop only once the successor answers (its leader token): an overlap of two
                # answerers for a moment, never a gap without one
                successor_ready = min(live) in self._leaders
            if lead and not leading:
                with self._lock:
                    self._leading = True
                token = self.session.liveliness().declare_token(protocol.keys(self.prefix, self.zid)["leader"])
                with self._lock:
                    self._leader_token = token
                log.info("planner %s leads %s (live: %s)", self.zid, self.prefix, sorted(live))
            elif not lead and leading and successor_ready:
                time.sleep(self._linger)  # still answering while the successor's token spreads
                self._step_down()
                log.info("planner %s hands %s over to %s", self.zid, self.prefix, min(live))

    def _step_down(self) -> None:
        """Stop answering the shared keys; withdraw the leader token (call with ``_decl`` held)."""
        with self._lock:
            self._leading = False
            token, self._leader_token = self._leader_token, None
        if token is not None:
            token.undeclare()

    # ------------------------------------------------------------------------------ queries
    def _on_query(self, kind: str, key: str, shared: bool = False) -> Callable[[zenoh.Query], None]:
        def cb(query: zenoh.Query) -> None:  # on Zenoh's thread: no work here
            if shared and not self._leading:
                query.drop()  # the leader answers; dropping at once lets the query finish
                return
            if self._refusing:
                self._refuse(query, key, SHUTTING_DOWN)
                return
            if self._inbox.qsize() >= self.inbox_max:
                self._refuse(query, key, "the service's inbox is full; retry later or on another instance")
                return
            self._inbox.put((kind, key, query, time.perf_counter()))
        return cb

    def _refuse(self, query: zenoh.Query, key: str, message: str, request_id: str | None = None) -> None:
        self._send(query, key, [error_body(Busy(message), request_id)])

    def _send(self, query: zenoh.Query, key: str, bodies: list[Body], attachment: bytes | None = None) -> None:
        """Reply ``bodies`` to ``query`` and drop it."""
        try:
            for ok, body in bodies:
                if ok:
                    query.reply(key, body, encoding=JSON, attachment=attachment)
                else:
                    query.reply_err(body, encoding=JSON)
        except zenoh.ZError:  # the client may be gone; the query must still be dropped
            log.exception("could not reply on %s", key)
        finally:
            query.drop()

    def _dispatch(self) -> None:
        """The dispatcher thread: each query of the inbox answered or handed to the pool; the
        serving process's catch-all of a query (whatever goes wrong, an error reply)."""
        while True:
            item = self._inbox.get()
            if item is None:
                return
            kind, key, query, arrived = item
            try:
                if kind == "info":
                    self._send(query, key, [(True, protocol.encode(self.service_info()))])
                else:
                    self._plan(query, key, arrived)
            except Exception as exc:  # noqa: BLE001 - the dispatcher's boundary: answer, whatever went wrong
                log.exception("dispatch failed on %s", key)
                self._send(query, key, [error_body(exc)])

    def _plan(self, query: zenoh.Query, key: str, arrived: float) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        store = self.store
        try:
            job = prepare(payload, store=store)
        except PlannerError as exc:
            self._send(query, key, [error_body(exc)])
            return
        zid = self.zid

        def done(result: JobResult) -> None:
            bodies = finish(result, store)  # filed before the reply: a continue that follows finds it
            att = protocol.encode({"instance": zid, "plan_time": result.plan_time, "wait_time": result.wait_time,
                                   "service_time": time.perf_counter() - arrived})
            self._send(query, key, bodies, att)

        if not self.pool.submit(job, done):
            if self._closing:
                self._refuse(query, key, SHUTTING_DOWN, job.id)
            else:
                self._refuse(query, key, f"all {self.pool.size} workers are busy and the queue of "
                                         f"{self.pool.queue} is full; retry later or on another instance", job.id)

    def service_info(self) -> dict[str, Any]:
        """The ``<prefix>/info`` document: :func:`planner.api.planner_info` plus ``instance``: this
        instance's Zenoh id, prefix, workers, queue, whether it leads, the live planners it knows,
        the process ids of the service and of its workers."""
        if self._planner_info is None:
            # Imported at the first info query, not with this module: planner.api loads CasADi,
            # which the serving process (validation only; the workers solve) does not need.
            from planner.api import planner_info

            self._planner_info = dict(planner_info())
        doc = dict(self._planner_info)
        doc["instance"] = {"zid": self.zid, "prefix": self.prefix, "workers": self.pool.size,
                          "queue": self.pool.queue, "leader": self.is_leader,
                          "planners": sorted(self.planners()), "pid": os.getpid(),
                          "worker_pids": self.pool.pids()}
        return doc

    # ---------------------------------------------------------------------------- shutdown
    def close(self, grace: float | None = None) -> None:
        """Stop serving: hand the shared keys over, then answer or refuse every request in flight.

        ``grace`` [s]: how long solves under way may finish (default settings
        ``pool.shutdown_grace``).
        """
        with self._lock:
            if self._closing:
                return
            self._closing = True
            self._changed.notify_all()
            others = self._planners - {self.zid}
            leading = self._leading
        with self._decl:
            if self._token is not None:
                self._token.undeclare()  # the others elect a successor now
                self._token = None
        if leading and others:
            end = time.monotonic() + self._handover_timeout
            with self._lock:
                while not (self._leaders - {self.zid}) and time.monotonic() < end:
                    self._changed.wait(timeout=max(0.0, end - time.monotonic()))
                handed = bool(self._leaders - {self.zid})
            if handed:
                time.sleep(self._linger)  # still answering while the successor's routes spread
        with self._decl:
            self._step_down()
        # From here on the callbacks refuse by themselves. The queryables and subscribers are
        # not undeclared: the session's close removes them. (zenoh 1.10: a queryable undeclared
        # and then its session closed leaves its routers expecting an answer from it; every
        # later query of a client that had queried it waits out its timeout.)
        self._refusing = True
        if self._threads and self._threads[0].is_alive():
            self._inbox.put(None)
            self._threads[0].join(timeout=30.0)
        self.pool.stop(grace)
        while True:  # anything that slipped in after the dispatcher stopped
            try:
                item = self._inbox.get_nowait()
            except queue_mod.Empty:
                break
            if item is not None:
                self._refuse(item[2], item[1], SHUTTING_DOWN)
        if self.session is not None:
            self.session.close()
        self._declared = []
        log.info("planner %s stopped", self.zid)


# ---------------------------------------------------------------------------------- main
_PORT_MAX = 65535  # the largest TCP port


def check_listen(*, mode: str | None = None, listen: Sequence[str] | None = None,
                 connect: Sequence[str] | None = None, config: str | os.PathLike | None = None) -> None:
    """Refuse, before anything starts, a TCP or TLS endpoint the service would listen on (the
    flags' ``listen``, or the embedded default; a ``config`` file's own endpoints are left to
    Zenoh) that is malformed or whose address is taken.

    Raises
    ------
    ValueError
        An endpoint without a valid ``HOST:PORT``, or flags that make no session.
    ServeError
        The address is in use, or cannot be resolved or bound; the message names the endpoint
        and the flag to change.
    """
    if config is None:
        listen = _endpoints(make_config(mode=mode, listen=listen, connect=connect))["listen"]
    for e in listen or []:
        proto, _, rest = e.partition("/")
        if proto not in ("tcp", "tls"):
            continue
        host, sep, port = rest.split("#", 1)[0].split("?", 1)[0].rpartition(":")
        if not sep or not host or not port.isdigit() or int(port) > _PORT_MAX:
            raise ValueError(f"--listen {e}: not an endpoint {proto}/HOST:PORT (PORT 0-{_PORT_MAX})")
        if int(port) == 0:  # any free port
            continue
        try:
            family, kind, number, _, address = socket.getaddrinfo(
                host.strip("[]"), int(port), type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)[0]
        except socket.gaierror as exc:
            raise ServeError(f"--listen {e}: cannot resolve {host!r} ({exc.strerror})") from None
        with socket.socket(family, kind, number) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Zenoh: TIME_WAIT is no conflict
            try:
                s.bind(address)
            except OSError as exc:
                why = ("the address is already in use (another planner or Zenoh router?)"
                       if exc.errno == errno.EADDRINUSE else exc.strerror or str(exc))
                raise ServeError(f"cannot listen on {e}: {why}; choose another with --listen tcp/HOST:PORT") from None


def main(*, mode: str | None = None, listen: Sequence[str] | None = None,
         connect: Sequence[str] | None = None, prefix: str | None = None, workers: int | None = None,
         config: str | os.PathLike | None = None, queue: int | None = None,
         plan: WorkerPlan = plan_with_planner, ready: threading.Event | None = None,
         stop: threading.Event | None = None, grace: float | None = None) -> int:
    """Run one planner instance until ``stop`` is set (or SIGINT/SIGTERM); blocking.

    The keyword arguments: see :func:`make_config` and :class:`Service` (``cli.py serve`` maps
    its flags onto them). ``ready`` is set once the instance serves. One line on stderr says
    when it is ready (endpoints, mode, prefix, workers, queue) and one when it has stopped;
    stdout stays clean.

    Returns
    -------
    int
        0 after an orderly stop.

    Raises
    ------
    ServeError
        The Zenoh session does not open (e.g. ``--listen`` on an endpoint already in use).
    ValueError
        Inconsistent flags (e.g. ``mode="client"`` with ``listen``).
    """
    cfg = make_config(mode=mode, listen=listen, connect=connect, config=config)
    stop = stop or threading.Event()
    restore = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            restore[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        svc = Service(cfg, prefix=prefix, workers=workers, queue=queue, plan=plan)
        svc.start()
        try:
            ep = _endpoints(cfg)
            _say(f"planner {svc.zid} ready: {ep['mode'] or 'peer'}, listening on "
                 f"{', '.join(ep['listen'] or []) or 'nothing'}, connected to {', '.join(ep['connect'] or []) or 'nothing'}; "
                 f"answering {svc.prefix}/plan and {svc.prefix}/info with {svc.pool.size} "
                 f"worker{'' if svc.pool.size == 1 else 's'}, queue "
                 f"{svc.pool.queue}{' (leader)' if svc.is_leader else ''}")
            if ready is not None:
                ready.set()
            while not stop.wait(timeout=3600.0):
                pass
        finally:
            svc.close(grace)
            _say(f"planner {svc.zid} stopped ({svc.prefix})")
    finally:
        for sig, old in restore.items():
            signal.signal(sig, old)
    return 0


def _say(line: str) -> None:
    """One status line of ``main`` on stderr (stdout stays clean for the command line's output)."""
    print(f"dockplan serve: {line}", file=sys.stderr, flush=True)
