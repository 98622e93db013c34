"""Helpers for testing the service without the solver and without a network beyond loopback.

* :func:`fake_plan`, a stand-in plan function of the workers' contract
  (:data:`service.handler.WorkerPlan`: a :class:`~service.handler.Job` in, a
  :class:`~service.handler.Planned` out, passed by reference like the planner's own) whose
  behaviour the request's ``id`` selects (:func:`fake_plan_reply`), so that a test can make a
  worker slow, hang, crash or fail with a request that still passes the real validation (the
  service's tests and the batch's); a solved reply comes with a plan to file
  (:func:`fake_stored`); with ``$DOCKPLAN_FAKE_LOG`` set it appends ``<id> <pid>`` per call to
  that file, so that a test counts the solves the workers really ran;
* :func:`free_port`, :func:`loopback_config`: Zenoh configurations on ``tcp/127.0.0.1`` with
  multicast scouting off;
* :func:`make_pki`: a throw-away certificate authority, server and client certificates for
  the TLS tests (written at test time into a temporary folder; no key is ever committed).
"""
from __future__ import annotations

import contextlib
import dataclasses
import datetime
import ipaddress
import json
import math
import os
import socket
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator, Mapping, Sequence

if TYPE_CHECKING:  # the helpers below that need them import them when called
    from planner.request import Request
    from planner.store import StoredPlan

    from .handler import Job, Planned

__all__ = ["fake_plan", "fake_plan_reply", "fake_reply", "fake_stored", "request_view", "valid_request",
           "free_port", "loopback_config", "start_all", "serving", "Pki", "make_pki", "FAKE_LOG_ENV"]

# Samples of a fake reply when the request gives no reply.samples: about the size of a real
# 40-interval Hermite-Simpson plan (81 nodes).
FAKE_SAMPLES = 81
# Environment variable naming the file fake_plan logs its calls to ("<id> <pid>" per line).
FAKE_LOG_ENV = "DOCKPLAN_FAKE_LOG"


def valid_request(**fields: Any) -> dict[str, Any]:
    """A small request that passes planner.request.parse (an align from the home pose)."""
    req: dict[str, Any] = {"kind": "align", "start": {"pose": [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]}}
    req.update(fields)
    return req


def fake_reply(request: dict[str, Any], samples: int | None = None) -> dict[str, Any]:
    """A "solved" reply shaped like the planner's, with ``samples`` samples of every array."""
    from .protocol import SAMPLE_ARRAYS

    reply_opts = request.get("reply", {})
    n = samples or reply_opts.get("samples") or FAKE_SAMPLES
    horizon = 8.0
    t = [horizon * i / (n - 1) for i in range(n)]
    six = lambda f: [[f(i, j) for j in range(6)] for i in range(n)]  # noqa: E731
    arrays: dict[str, Any] = {
        "t": t,
        "alpha": six(lambda i, j: 0.1 * math.sin(t[i] + j)),
        "alpha_dot": six(lambda i, j: 0.1 * math.cos(t[i] + j)),
        "tau": six(lambda i, j: math.sin(0.3 * t[i] * (j + 1)) / 3.0),
        "pose": six(lambda i, j: 0.5 - 0.01 * t[i] if j == 0 else 1e-3 * math.cos(t[i])),
        "velocity": six(lambda i, j: -0.01 if j == 0 else -1e-3 * math.sin(t[i])),
        "leg_length": six(lambda i, j: 0.6 + 0.001 * j - 0.004 * t[i]),
        "interface_load": [[10.0 * math.sin(t[i]), 1.0, 0.5, 0.1] for i in range(n)],
        "phase": [0] * n,
    }
    fields = reply_opts.get("fields")
    keep = SAMPLE_ARRAYS if fields is None else fields
    reply: dict[str, Any] = {
        "status": "solved", "reason": "", "kind": request.get("kind", "align"), "horizon": horizon,
        "phases": [{"kind": request.get("kind", "align"), "t_start": 0.0, "t_end": horizon}],
        "objective": 1.2345,
        "verification": {"max_state_error": 1e-9, "max_pose_error": 1e-9, "max_angle_error": 1e-9,
                         "max_limit_violation": 0.0, "limit_violations": {}, "passed": True},
        "solver": {"status": "Solve_Succeeded", "iterations": 12, "solve_time": 0.0, "build_time": 0.0,
                   "method": "hermite-simpson", "intervals": 40, "refinements": 0},
        "peaks": {"tau": [0.3] * 6, "alpha_dot": [0.1] * 6,
                  "interface": {"axial": 10.0, "lateral": 1.0, "bending": 0.5, "torsion": 0.1}},
        "limits": {"tau_max": 4.0, "alpha_dot_max": 0.5, "L_min": 0.5, "L_max": 0.8, "cone": 0.5,
                   "axial_max": 1e4, "lateral_max": 1e4, "bending_max": 1e4, "torsion_max": 1e4},
        "model_digest": "fake",
        **{k: v for k, v in arrays.items() if k in keep},
    }
    if "id" in request:
        reply["id"] = request["id"]
    return reply


def fake_stored(reply: Mapping[str, Any]) -> "StoredPlan":
    """The plan to file of a solved fake reply (its t, pose, velocity and tau; twist rates zero)."""
    import numpy as np

    from planner.store import StoredPlan

    t = np.asarray(reply["t"], float)
    n = len(t)
    x = np.hstack([np.asarray(reply.get("pose", np.zeros((n, 6))), float),
                   np.asarray(reply.get("velocity", np.zeros((n, 6))), float)])
    return StoredPlan(digest=str(reply.get("model_digest", "fake")), kinds=(str(reply.get("kind", "align")),), t=t,
                      x=x, a=np.zeros((n, 6)), tau=np.asarray(reply.get("tau", np.zeros((n, 6))), float),
                      horizons=np.array([float(t[-1])]), phase=np.zeros(n, int), method="hermite-simpson",
                      intervals=(n - 1,), degree=None)


def request_view(req: "Request") -> dict[str, Any]:
    """A validated request as plain data, what the fake plan echoes: ``id``, ``kind``, ``timeout``,
    ``model`` (the parameters that differ from the defaults), ``grid`` (the transcription),
    ``reply`` (``fields``, ``samples``, ``max_bytes`` given) and ``continue`` ({id, at, hold})."""
    from models import default

    base = default().to_dict()
    tr = req.transcription
    reply = {k: v for k, v in (("fields", None if req.fields is None else list(req.fields)),
                               ("samples", req.samples), ("max_bytes", req.max_bytes)) if v is not None}
    c = req.continuation
    out: dict[str, Any] = {
        "kind": req.problem.kind, "timeout": req.timeout,
        "model": {k: v for k, v in req.problem.params.to_dict().items() if v != base[k]},
        "grid": {"method": tr.method, "intervals": tr.intervals if isinstance(tr.intervals, int) else list(tr.intervals),
                 "degree": tr.degree},
        "reply": reply,
    }
    if req.id is not None:
        out["id"] = req.id
    if c is not None:
        out["continue"] = {"id": c.plan_id, "at": c.at, "hold": c.hold}
    return out


def fake_plan_reply(request: Mapping[str, Any], budget: float | None = None) -> dict[str, Any]:
    """The reply of the fake plan to a request (plain data: a request dict, or :func:`request_view`
    of a parsed one); its ``id`` picks the behaviour.

    ``"sleep:S"``  sleep S seconds, then answer (a ``timeout`` error reply when S exceeds the
                   budget [s], as the real planner stops itself at its budget);
    ``"hang"``     sleep without end, ignoring the budget (the pool must kill the worker);
    ``"crash"``    the process exits at once (``os._exit``);
    ``"raise"``    raises RuntimeError;
    ``"infeasible"`` an infeasible reply; ``"echo"`` a solved reply whose ``echo`` field is the
    request as given and ``budget`` the budget [s]; anything else: a solved :func:`fake_reply`.
    A suffix ``"#..."`` is ignored (``"sleep:1#3"`` sleeps 1 s).
    """
    from planner.errors import Timeout, error_reply

    rid = str(request.get("id", ""))
    log = os.environ.get(FAKE_LOG_ENV)
    if log:
        with open(log, "a", encoding="utf-8") as fh:
            fh.write(f"{rid or None} {os.getpid()}\n")
    how = rid.split("#", 1)[0]  # "#..." tells requests of the same behaviour apart
    if how.startswith("sleep:"):
        s = float(how.split(":", 1)[1])
        if budget is not None and s > budget:
            time.sleep(budget)
            return error_reply(Timeout(f"fake solve of {s} s exceeds the budget of {budget} s"), rid)
        time.sleep(s)
    elif how == "hang":
        while True:
            time.sleep(3600)
    elif how == "crash":
        os._exit(70)
    elif how == "raise":
        raise RuntimeError("fake planner failure")
    elif how == "infeasible":
        return {"status": "infeasible", "id": rid, "reason": "fake: the torque limit is too low",
                "verification": {"max_state_error": 0.0, "max_limit_violation": 0.0},
                "solver": {"status": "Infeasible_Problem_Detected", "iterations": 30, "solve_time": 0.1}}
    elif how == "echo":
        return {**fake_reply(dict(request)), "echo": dict(request), "budget": budget}
    return fake_reply(dict(request))


def fake_plan(job: "Job") -> "Planned":
    """A plan function for tests, of the workers' contract: :func:`fake_plan_reply` of the job's
    request (:func:`request_view`) and budget; a solved reply comes with its plan to file
    (:func:`fake_stored`). Raises TypeError when the job holds no validated Request."""
    from planner.request import Request

    from .handler import Planned

    if not isinstance(job.request, Request):
        raise TypeError(f"the fake plan got {type(job.request).__name__}, not a validated Request")
    reply = fake_plan_reply(request_view(job.request), job.budget)
    return Planned(reply=reply, solved=fake_stored(reply) if reply.get("status") == "solved" else None)


# ------------------------------------------------------------------------------------ Zenoh
def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_all(configs: Sequence[Any], prefix: str, **options: Any) -> list[Any]:
    """Start one :class:`service.serve.Service` per Zenoh config concurrently (each spawns its
    workers; ``options`` as Service takes them, e.g. plan, workers, queue); raises the first
    start error."""
    import threading

    from .serve import Service

    svcs = [Service(c, prefix=prefix, **options) for c in configs]
    errors: list[BaseException] = []

    def go(s: Any) -> None:
        try:
            s.start()
        except BaseException as exc:  # noqa: BLE001 - raised below
            errors.append(exc)

    ts = [threading.Thread(target=go, args=(s,)) for s in svcs]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    if errors:
        raise errors[0]
    return svcs


@contextlib.contextmanager
def serving(*, wait: float, info: bool = True, **options: Any) -> Iterator[dict[str, Any]]:
    """A planner service (:func:`service.serve.main` with ``options``, e.g. workers, queue,
    plan) listening on a free loopback port, in a thread, for a test: yields {"endpoint",
    "session" (a client session connected to it), "info" (its info document, when ``info``)}
    once it answers (within ``wait`` [s]), and stops it (and checks it stopped) on exit."""
    import threading

    import zenoh

    from . import client, serve

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ready, stop = threading.Event(), threading.Event()
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            serve.main(listen=[endpoint], ready=ready, stop=stop, grace=0.0, **options)
        except BaseException as exc:  # noqa: BLE001 - reported to the test
            box["error"] = exc
            ready.set()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        if not ready.wait(wait) or "error" in box:
            raise RuntimeError(f"the service did not start: {box.get('error', 'no ready within the wait')}")
        s = zenoh.open(client.session_config(connect=endpoint))
        try:
            out: dict[str, Any] = {"endpoint": endpoint, "session": s}
            end = time.monotonic() + wait
            while info:  # the client's session may open before the queryables reach it
                try:
                    out["info"] = client.service_info(session=s, timeout=2.0)
                    break
                except client.NoReply:  # NoPlanner (at once) until the routes reach the client
                    if time.monotonic() > end:
                        raise RuntimeError(f"no answer on dockplan/info within {wait} s") from None
                    time.sleep(0.05)
            yield out
        finally:
            s.close()
    finally:
        stop.set()
        th.join(wait)
        if th.is_alive():
            raise RuntimeError(f"the service did not stop within {wait} s")


def loopback_config(mode: str, *, listen: Sequence[str] = (), connect: Sequence[str] = (),
                    base: str | os.PathLike | None = None):
    """A zenoh.Config on explicit endpoints with multicast scouting off (``base``: a json5 file)."""
    import zenoh

    cfg = zenoh.Config.from_file(str(base)) if base is not None else zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return cfg


# -------------------------------------------------------------------------------------- TLS
@dataclasses.dataclass(frozen=True)
class Pki:
    """Paths of a throw-away PKI: the CA certificate, and a (certificate, key) pair per name."""

    ca: Path
    pairs: dict[str, tuple[Path, Path]]

    def cert(self, name: str) -> str:
        return str(self.pairs[name][0])

    def key(self, name: str) -> str:
        return str(self.pairs[name][1])


def make_pki(folder: str | os.PathLike, names: Sequence[str]) -> Pki:
    """Write a CA and one certificate per common name in ``names`` into ``folder``.

    EC P-256, valid one day. Every certificate serves both ways (server and client
    authentication) for the host names localhost and 127.0.0.1, so that the same pair can be
    a router's listener certificate and its client certificate towards another router.
    Private keys are written with mode 0600 and belong in a temporary folder: never commit one.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)
    life = (now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=1))

    def subject(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    def pem_key(key) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    usage = dict(content_commitment=False, key_encipherment=False, data_encipherment=False,
                 key_agreement=False, encipher_only=False, decipher_only=False)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = (x509.CertificateBuilder().subject_name(subject("dockplan test CA"))
               .issuer_name(subject("dockplan test CA")).public_key(ca_key.public_key())
               .serial_number(x509.random_serial_number()).not_valid_before(life[0]).not_valid_after(life[1])
               .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, **usage),
                              critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
               .sign(ca_key, hashes.SHA256()))
    ca_path = out / "ca.pem"
    ca_path.write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    pairs = {}
    for cn in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(subject(cn)).issuer_name(ca_cert.subject)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(life[0]).not_valid_after(life[1])
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False, **usage),
                               critical=True)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                               critical=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName([
                    x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                    x509.DNSName(cn)]), critical=False)
                .sign(ca_key, hashes.SHA256()))
        c, k = out / f"{cn}.pem", out / f"{cn}-key.pem"
        c.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        k.write_bytes(pem_key(key))
        k.chmod(0o600)
        pairs[cn] = (c, k)
    return Pki(ca=ca_path, pairs=pairs)
