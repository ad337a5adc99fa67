"""Who may reach the stack and what they may do: logins, the access-control list, TLS, and a
second answerer on a service's key (a hijack) detected on every request."""

from __future__ import annotations

import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from deploy.compose import Stack
from services.common.auth import ensure_credentials
from services.common.bus import Bus, alive_key, open_session
from services.common.config import BusConfig
from services.common.errors import (
    AnswerConflict,
    BusTimeout,
    ConfigError,
    RemoteError,
    ServiceGone,
)
from services.common.service import Request, Service
from services.contracts.keys import EMPTY, KEYS, KeyDoc, register
from tests.conftest import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    """A router with its access-control list, and the sim, logged in as compose starts them."""
    import uuid

    data = tmp_path_factory.mktemp("access")
    st = Stack(f"acl{uuid.uuid4().hex[:8]}", f"tcp/127.0.0.1:{free_port()}", data,
               services=["sim"])
    st.start(wait=True, timeout=120)
    try:
        yield st
    finally:
        st.stop()


def test_credentials_file_is_private(stack: Stack) -> None:
    assert stack.credentials.stat().st_mode & 0o777 == 0o600
    stack.credentials.chmod(0o644)
    try:
        with pytest.raises(ConfigError, match="readable by other users"):
            ensure_credentials(stack.credentials.parent)
    finally:
        stack.credentials.chmod(0o600)


def test_a_session_without_credentials_is_refused(stack: Stack, tmp_path: Path) -> None:
    with pytest.raises(BusTimeout, match="without credentials"):
        Bus(BusConfig(endpoint=stack.endpoint, ns=stack.ns), connect_timeout=1.0)
    forged = ensure_credentials(tmp_path)  # a well-formed file with other passwords
    with pytest.raises(BusTimeout, match="logging in as 'orchestrator'"):
        Bus(replace(stack.bus_cfg, credentials=str(forged)), connect_timeout=1.0)
    with Bus(stack.bus_cfg) as bus:  # the stack's own file logs in
        assert "sim" in bus.alive()


def _collector(bus: Bus, key: str) -> list[bytes]:
    got: list[bytes] = []
    bus._handles.append(bus.session.declare_subscriber(key, lambda s: got.append(
        s.payload.to_bytes())))
    time.sleep(0.3)
    return got


def test_an_observer_reads_but_cannot_actuate_nor_publish_commands(stack: Stack) -> None:
    with Bus(stack.bus_cfg) as ops, Bus(replace(stack.bus_cfg, role="observer")) as obs, \
            Bus(replace(stack.bus_cfg, role="force_control")) as fc:
        assert obs.request("sim", "scene/catalog", timeout=10)["objects"]
        assert obs.request("sim", "health", timeout=10)["ok"]
        with pytest.raises(RemoteError, match="observer role may only call queries that read"):
            obs.request("sim", "scene/reset", {"seed": 1}, timeout=5)
        # past the client's own check, the router drops the query: nobody answers it
        key = obs.key("sim", "scene/reset")
        assert list(obs.session.get(key, payload=b"\x80", timeout=1.0)) == []
        assert ops.request("sim", "scene/reset", {"seed": 1}, timeout=30)  # the orchestrator may
        command = ops.key("sim", "robot/command")
        got = _collector(ops, command)
        obs.session.put(command, b"observer")
        fc.session.put(command, b"force_control")
        time.sleep(0.5)
        assert got == [b"force_control"]


def test_a_service_cannot_answer_or_hold_the_token_of_another(stack: Stack) -> None:
    with Bus(stack.bus_cfg) as ops, Bus(replace(stack.bus_cfg, role="perception")) as rogue:
        own = rogue.session.declare_queryable(
            rogue.key("perception", "probe"), lambda q: q.reply(q.key_expr, b"mine"))
        theirs = rogue.session.declare_queryable(
            rogue.key("sim", "scene/catalog"), lambda q: q.reply(q.key_expr, b"\x80"))
        token = rogue.session.liveliness().declare_token(
            alive_key(stack.ns, "sim", str(rogue.session.zid())))
        time.sleep(0.5)
        try:
            replies = list(ops.session.get(ops.key("perception", "probe"), timeout=2.0))
            assert [r.ok.payload.to_bytes() for r in replies] == [b"mine"]
            for _ in range(5):  # the sim's catalog, answered by the sim alone
                assert ops.request("sim", "scene/catalog", timeout=10)["objects"]
            assert len(ops.tokens()["sim"]) == 1 and ops.alive() >= {"sim"}
        finally:
            for h in (own, theirs, token):
                h.undeclare()


# ---- with authentication off: a rogue answerer is still detected ---------------------------

KEYS_ = [KeyDoc("probe", p, "query", EMPTY, None) for p in ("ask", "slow", "health", "state")]


class Probe(Service):
    name = "probe"

    def setup(self) -> None:
        self.pending: list[Request] = []
        self.add_query("ask", lambda _r: {"from": "probe"})
        self.add_query("slow", self.pending.append)


@pytest.fixture
def probe(router: BusConfig, tmp_path: Path) -> Iterator[tuple[Probe, Bus]]:
    register(*KEYS_)
    svc = Probe(router, tmp_path)
    th = threading.Thread(target=svc.run, daemon=True)
    th.start()
    try:
        with Bus(router) as bus:
            bus.wait_for(["probe"], timeout=10)
            yield svc, bus
    finally:
        svc.stop()
        th.join(5)
        for k in KEYS_:
            if k in KEYS:
                KEYS.remove(k)


def test_a_rogue_queryable_is_detected_on_every_request(probe: tuple[Probe, Bus],
                                                        router: BusConfig) -> None:
    _svc, bus = probe
    assert bus.request("probe", "ask", timeout=5) == {"from": "probe"}
    with Bus(router) as rogue_bus:
        from services.common.codec import encode

        rogue = rogue_bus.session.declare_queryable(
            bus.key("probe", "ask"), lambda q: q.reply(q.key_expr, encode({"from": "rogue"})))
        time.sleep(0.3)
        detected = 0
        for _ in range(30):
            try:
                bus.request("probe", "ask", timeout=5)
            except AnswerConflict as exc:
                assert "2 sessions answered" in str(exc) and "registered probe" in str(exc)
                detected += 1
        assert detected == 30
        rogue.undeclare()
        # a rogue that answers alone (the service's queryable gone) is not the registered one
        _svc.stop()
        time.sleep(0.5)
        lone = rogue_bus.session.declare_queryable(
            bus.key("probe", "ask"), lambda q: q.reply(q.key_expr, encode({"from": "rogue"})))
        token = rogue_bus.session.liveliness().declare_token(
            alive_key(router.ns, "other", str(rogue_bus.session.zid())))
        time.sleep(0.3)
        with pytest.raises(AnswerConflict, match="not the registered probe"):
            bus.request("probe", "ask", timeout=5)
        lone.undeclare()
        token.undeclare()


def test_a_second_token_for_a_service_is_a_conflict_not_readiness(
        probe: tuple[Probe, Bus], router: BusConfig) -> None:
    _svc, bus = probe
    with Bus(router) as rogue_bus:
        token = rogue_bus.session.liveliness().declare_token(
            alive_key(router.ns, "probe", str(rogue_bus.session.zid())))
        time.sleep(0.3)
        assert "probe" not in bus.alive() and len(bus.conflicts()["probe"]) == 2
        with pytest.raises(AnswerConflict, match="more than one session"):
            bus.wait_for(["probe"], timeout=0.5)
        token.undeclare()
        time.sleep(0.3)
        assert "probe" in bus.alive()


def test_a_request_fails_at_once_when_its_service_goes_away(probe: tuple[Probe, Bus]) -> None:
    svc, bus = probe
    threading.Timer(0.5, svc.stop).start()
    t0 = time.monotonic()
    with pytest.raises(ServiceGone, match="probe went away while answering"):
        bus.request("probe", "slow", timeout=60)
    assert time.monotonic() - t0 < 5.0


# ---- TLS ------------------------------------------------------------------------------------


def _certs(d: Path) -> Path:
    ext = d / "ext.cnf"
    ext.write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    run = lambda *a: subprocess.run(["openssl", *a], check=True, capture_output=True)  # noqa: E731
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(d / "ca.key"),
        "-out", str(d / "ca.pem"), "-days", "2", "-subj", "/CN=scaffold-test-ca")
    for n in ("router", "client"):
        run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(d / f"{n}.key"),
            "-out", str(d / f"{n}.csr"), "-subj", f"/CN={n}")
        run("x509", "-req", "-in", str(d / f"{n}.csr"), "-CA", str(d / "ca.pem"), "-CAkey",
            str(d / "ca.key"), "-CAcreateserial", "-out", str(d / f"{n}.pem"), "-days", "2",
            "-extfile", str(ext))
    return d


@pytest.mark.skipif(subprocess.run(["which", "openssl"], capture_output=True).returncode != 0,
                    reason="needs openssl to make test certificates")
def test_tls_and_mutual_tls_with_logins(tmp_path: Path) -> None:
    d = _certs(tmp_path)
    creds = str(ensure_credentials(tmp_path))
    ep = f"tls/127.0.0.1:{free_port()}"
    with pytest.raises(ConfigError, match="tls_root_ca"):
        BusConfig(endpoint=ep, ns="tls")
    router = BusConfig(endpoint=ep, ns="tls", credentials=creds, tls_root_ca=str(d / "ca.pem"),
                       tls_cert=str(d / "router.pem"), tls_key=str(d / "router.key"),
                       tls_mtls=True)
    session = open_session(router, "router")
    try:
        client = replace(router, tls_cert=str(d / "client.pem"), tls_key=str(d / "client.key"))
        with Bus(client) as bus:
            assert bus.alive() == set()
        anonymous = BusConfig(endpoint=ep, ns="tls", credentials=creds,
                              tls_root_ca=str(d / "ca.pem"))
        with pytest.raises(BusTimeout):  # mutual TLS: no client certificate, no session
            Bus(anonymous, connect_timeout=1.0)
    finally:
        session.close()


def test_remote_endpoints_need_allow_remote_and_credentials(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not a loopback address"):
        BusConfig(endpoint="tcp/10.1.2.3:7448")
    with pytest.raises(ConfigError, match="authentication on"):
        BusConfig(endpoint="tcp/10.1.2.3:7448", allow_remote=True,
                  credentials=str(tmp_path / "none.json"))
    creds = str(ensure_credentials(tmp_path))
    cfg = BusConfig(endpoint="tcp/robot-lab.local:7448", allow_remote=True, credentials=creds)
    assert cfg.authenticated
    with pytest.raises(ConfigError, match="not a loopback address"):
        BusConfig(endpoint="tcp/127.0.0.1:7448", peers=("tcp/10.1.2.3:7448",), credentials=creds)


def test_router_ids_are_valid_zenoh_ids(tmp_path: Path) -> None:
    """A router's id comes from the stack's secret; zenoh refuses one with a leading 0."""
    import json

    import zenoh

    from services.common.auth import load_credentials, router_id

    users = load_credentials(ensure_credentials(tmp_path))
    ids = {router_id(users, f"tcp/127.0.0.{i % 250 + 2}:{7000 + i}") for i in range(64)}
    assert len(ids) == 64 and not any(i.startswith("0") for i in ids)
    for rid in list(ids)[:16]:
        zenoh.Config().insert_json5("id", json.dumps(rid))  # raises on an invalid id
