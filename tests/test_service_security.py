"""The secured deployment of service/DEPLOY.md, with the shipped json5 files, on loopback.

The port router (service/router-secure.json5: TLS only, mutual TLS, access control by the
certificate's common name), a planner (planner-secure.json5), a flight computer's session
with mutual TLS only (what zenoh-pico can do), and the operators' gateway
(gateway-secure.json5: TLS, user/password, access control by user name) with an operator's
client (client-secure.json5). Certificates come from a throw-away CA made in a temporary
folder. Only endpoints, file paths and passwords are set on top of the shipped files.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import zenoh

from service import client, protocol
from service.protocol import keys
from service.serve import Service
from service.testing import fake_plan, free_port, make_pki, valid_request

SERVICE = Path(__file__).resolve().parents[1] / "service"
FAKE = fake_plan
PREFIX = "dockplan"
PASSWORDS = {"operator": "operator-pw"}
WAIT = 60.0
NAMES = ["dockplan-router", "dockplan-gateway", "dockplan-planner", "dockplan-flight", "intruder"]


def put(cfg: zenoh.Config, key: str, value) -> None:
    cfg.insert_json5(key, json.dumps(value))


def tls(cfg, pki, name: str | None, *, listen: bool = False, connect: bool = True) -> None:
    put(cfg, "transport/link/tls/root_ca_certificate", str(pki.ca))
    for side, on in (("listen", listen), ("connect", connect)):
        if on and name is not None:
            put(cfg, f"transport/link/tls/{side}_certificate", pki.cert(name))
            put(cfg, f"transport/link/tls/{side}_private_key", pki.key(name))


def member(base: str, endpoint: str, pki, name: str | None = None, user: str | None = None,
           password: str | None = None, *, mode: str = "client") -> zenoh.Config:
    """A session's config from a shipped file, with the given certificate and credentials only."""
    cfg = zenoh.Config.from_file(str(SERVICE / base))
    put(cfg, "mode", mode)
    put(cfg, "connect/endpoints", [endpoint])
    put(cfg, "scouting/timeout", 300)  # ms: a refused client fails fast
    tls(cfg, pki, name)
    if name is None:
        cfg.insert_json5("transport/link/tls/enable_mtls", "false")
        for k in ("connect_certificate", "connect_private_key"):
            cfg.insert_json5(f"transport/link/tls/{k}", "null")
    cfg.insert_json5("transport/auth/usrpwd", "{}")
    if user is not None:
        put(cfg, "transport/auth/usrpwd/user", user)
        put(cfg, "transport/auth/usrpwd/password", password if password is not None else PASSWORDS[user])
    return cfg


def flight(pki, endpoint, name="dockplan-flight", **kw):
    return member("planner-secure.json5", endpoint, pki, name, **kw)


def operator(pki, endpoint, user="operator", password=None, **kw):
    return member("client-secure.json5", endpoint, pki, None, user, password, **kw)


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    pki = make_pki(d, NAMES)
    other = make_pki(d / "other-ca", ["dockplan-flight"])
    users = d / "users.txt"
    users.write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))
    core_ep, gw_ep = f"tls/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"

    core_cfg = zenoh.Config.from_file(str(SERVICE / "router-secure.json5"))
    put(core_cfg, "listen/endpoints", [core_ep])
    tls(core_cfg, pki, "dockplan-router", listen=True, connect=False)
    core = zenoh.open(core_cfg)

    gw_cfg = zenoh.Config.from_file(str(SERVICE / "gateway-secure.json5"))
    put(gw_cfg, "listen/endpoints", [gw_ep])
    (uplink,) = json.loads(gw_cfg.get_json("connect/endpoints"))
    put(gw_cfg, "connect/endpoints", [core_ep + uplink[uplink.index("#"):]])  # keep the file's link options
    tls(gw_cfg, pki, "dockplan-gateway", listen=True)
    put(gw_cfg, "transport/auth/usrpwd/dictionary_file", str(users))
    gateway = zenoh.open(gw_cfg)

    svc = Service(member("planner-secure.json5", core_ep, pki, "dockplan-planner"), prefix=PREFIX,
                  workers=1, queue=1, plan=FAKE).start()
    yield {"pki": pki, "other": other, "core": core_ep, "gateway": gw_ep, "svc": svc}
    svc.close(grace=0.0)
    gateway.close()
    core.close()


def ask(session, key=f"{PREFIX}/plan", request=None, timeout=5.0) -> list[tuple[bool, dict]]:
    payload = json.dumps(request or valid_request(id="sec")).encode()
    out = []
    for r in session.get(key, payload=payload, consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout):
        out.append((r.ok is not None, json.loads((r.ok or r.err).payload.to_bytes())))
    return out


def eventually_answers(session, key=f"{PREFIX}/plan", request=None) -> list[tuple[bool, dict]]:
    end = time.monotonic() + WAIT
    while True:
        got = ask(session, key, request)
        if got or time.monotonic() > end:
            return got
        time.sleep(0.05)


@pytest.mark.slow
def test_an_operator_with_a_password_gets_plans_through_the_gateway(secure):
    with zenoh.open(operator(secure["pki"], secure["gateway"])) as s:
        got = eventually_answers(s)
        assert got == [(True, got[0][1])] and got[0][1]["status"] == "solved" and got[0][1]["id"] == "sec"
        assert client.discover(session=s, prefix=PREFIX) == [secure["svc"].zid]
        assert client.plan(valid_request(id="lib"), session=s, prefix=PREFIX, timeout=10)["id"] == "lib"


def test_a_flight_computer_with_mutual_tls_only_gets_a_plan_in_parts(secure):
    with zenoh.open(flight(secure["pki"], secure["core"])) as s:
        req = valid_request(id="pico", reply={"max_bytes": 4096})
        got = eventually_answers(s, request=req)
        assert len(got) >= 2 and all(ok for ok, _ in got)
        assert all(len(protocol.encode(b)) <= 4096 for _, b in got)
        assert protocol.join([b for _, b in got])["id"] == "pico"


@pytest.mark.parametrize("case", ["plain tcp", "no certificate", "certificate of another CA",
                                  "no password", "wrong password", "unknown user"])
def test_a_client_without_credentials_cannot_connect(secure, case):
    pki, core, gw = secure["pki"], secure["core"], secure["gateway"]
    cfg = {
        "plain tcp": lambda: flight(pki, core.replace("tls/", "tcp/")),
        "no certificate": lambda: flight(pki, core, None),
        "certificate of another CA": lambda: flight(secure["other"], core),
        "no password": lambda: member("client-secure.json5", gw, pki),
        "wrong password": lambda: operator(pki, gw, password="guess"),
        "unknown user": lambda: operator(pki, gw, user="mallory", password="x"),
    }[case]()
    if case == "plain tcp":
        put(cfg, "transport/link/protocols", ["tcp"])
    with pytest.raises(zenoh.ZError):
        zenoh.open(cfg)


def test_an_unauthenticated_peer_gets_nothing(secure):
    """A peer opens without any connection; its queries reach no planner."""
    cfg = flight(secure["pki"], secure["core"], None, mode="peer")
    put(cfg, "listen/endpoints", [])
    with zenoh.open(cfg) as s:
        assert ask(s, timeout=1.0) == []
        assert ask(s, keys(PREFIX)["info"], timeout=1.0) == []


def test_a_certificate_without_a_role_is_denied_everything(secure):
    """The project's CA, but a common name that no policy names: the ACL's default deny."""
    with zenoh.open(flight(secure["pki"], secure["core"], "intruder")) as s:
        assert ask(s, timeout=1.0) == []
        assert client.discover(session=s, prefix=PREFIX, timeout=1.0) == []


@pytest.mark.parametrize("who", ["flight computer", "operator"])
def test_an_authenticated_client_cannot_declare_a_rogue_planner(secure, who):
    pki, svc = secure["pki"], secure["svc"]
    make = (lambda: flight(pki, secure["core"])) if who == "flight computer" else \
        (lambda: operator(pki, secure["gateway"]))
    rogue_calls = []

    def rogue(query):
        rogue_calls.append(1)
        query.reply(query.key_expr, b'{"status":"solved","id":"rogue"}')
        query.drop()

    with zenoh.open(make()) as bad, zenoh.open(flight(pki, secure["core"])) as good:
        fake_zid = "1"  # smaller than any real id: it would win the election if let in
        decls = [bad.declare_queryable(f"{PREFIX}/plan", rogue),
                 bad.declare_queryable(f"{PREFIX}/planner/{fake_zid}/plan", rogue),
                 bad.liveliness().declare_token(f"{PREFIX}/planners/{fake_zid}")]
        eventually_answers(good)
        time.sleep(0.5)  # time for a rogue declaration to spread, were it let through
        for _ in range(3):
            assert [(ok, b["id"]) for ok, b in ask(good)] == [(True, "sec")]
        assert ask(good, f"{PREFIX}/planner/{fake_zid}/plan", timeout=1.0) == []
        assert client.discover(session=good, prefix=PREFIX) == [svc.zid]
        assert svc.is_leader and svc.planners() == {svc.zid}
        assert rogue_calls == []
        for d in decls:
            d.undeclare()
