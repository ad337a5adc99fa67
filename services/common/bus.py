"""zenoh sessions for scaffold: one router per host, every program a client of it.

Scouting (multicast and gossip) is always off and endpoints are loopback only, so a stack
never reaches past this machine. Keys are ``scaffold/<ns>/<service>/<path>``; a namespace
isolates one robot or experiment (and one test) from the others on the same router.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import zenoh

from services.common import auth
from services.common.codec import decode, encode
from services.common.config import BusConfig
from services.common.errors import (
    AnswerConflict,
    BusTimeout,
    CodecError,
    RemoteError,
    RequestError,
    ServiceGone,
)
from services.contracts.access import OBSERVER, is_read
from services.contracts.keys import Schema

ROOT = "scaffold"
log = logging.getLogger("scaffold.bus")


MAX_PAYLOAD_BYTES = 32 * 1024 * 1024  # a payload larger than this is refused unread
#: zenoh's reassembly limit (transport/link/rx/max_message_size, default 1 GiB): a message
#: larger than a payload and its headers is dropped by the receiving link before it is buffered
MAX_MESSAGE_BYTES = MAX_PAYLOAD_BYTES + 64 * 1024


def keyexpr(ns: str, service: str, *path: str) -> str:
    """``scaffold/<ns>/<service>/<path...>``."""
    parts = [ROOT, ns, service, *[p.strip("/") for p in path if p]]
    return "/".join(parts)


def alive_key(ns: str, service: str, zid: str = "*") -> str:
    """A service's liveliness token, ``scaffold/<ns>/alive/<service>/<zenoh id>``: the id
    says which session is the registered one, so a reply from any other is detected."""
    return f"{ROOT}/{ns}/alive/{service}/{zid}"


def zenoh_config(cfg: BusConfig, mode: str = "client") -> zenoh.Config:
    """A zenoh config with scouting off; a router listens on, a client connects to, the
    endpoint. With the stack's credentials present the session logs in as ``cfg.role``; a
    router then demands a login from every session and enforces the access-control list."""
    if mode not in ("client", "router"):
        raise ValueError(f"mode must be client or router, not {mode!r}")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if mode == "router":
        conf.insert_json5("listen/endpoints", json.dumps([cfg.endpoint]))
        conf.insert_json5("connect/endpoints", json.dumps(list(cfg.peers)))
    else:
        conf.insert_json5("connect/endpoints", json.dumps([cfg.endpoint]))
        conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("adminspace/enabled", "false")
    conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
    # zenoh's shared memory maps a segment per peer process and never unmaps it: a router
    # grew by ~300 MB in 5 min of stage commands coming and going (bench soak)
    conf.insert_json5("transport/shared_memory/enabled", "false")
    if cfg.authenticated:
        assert cfg.credentials is not None
        creds = Path(cfg.credentials)
        users = auth.load_credentials(creds)  # once: every entry below comes from one read
        role = auth.ROUTER if mode == "router" else cfg.role
        usrpwd = {"user": role, "password": auth.password_for(users, role, creds)}
        if mode == "router":
            usrpwd["dictionary_file"] = str(auth.write_dictionary(
                users, creds.with_name(f".router-users-{cfg.port}.txt")))
            conf.insert_json5("id", json.dumps(auth.router_id(users, cfg.endpoint)))
            conf.insert_json5("access_control", json.dumps(auth.acl_config(
                [auth.router_id(users, p) for p in cfg.peers])))
        conf.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))
    if cfg.tls_root_ca:
        tls: dict[str, Any] = {"root_ca_certificate": cfg.tls_root_ca,
                               "enable_mtls": cfg.tls_mtls}
        if cfg.tls_cert and cfg.tls_key:
            tls.update(connect_certificate=cfg.tls_cert, connect_private_key=cfg.tls_key)
            if mode == "router":
                tls.update(listen_certificate=cfg.tls_cert, listen_private_key=cfg.tls_key)
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    return conf


def open_session(cfg: BusConfig, mode: str = "client", timeout: float = 10.0) -> zenoh.Session:
    """Open a session, retrying while the router is not up yet."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(zenoh_config(cfg, mode))
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                role = auth.ROUTER if mode == "router" else cfg.role
                login = (f"logging in as {role!r} with {cfg.credentials}"
                         if cfg.authenticated else
                         f"without credentials (none at {cfg.credentials}; a stack started "
                         "by `scaffold up` needs its data dir's credentials.json)")
                raise BusTimeout(f"cannot reach a zenoh router at {cfg.endpoint}, "
                                 f"{login}: {exc}") from exc
            time.sleep(0.2)


class Pub:
    """A declared publisher that encodes what it is given."""

    def __init__(self, publisher: zenoh.Publisher) -> None:
        self._pub = publisher
        self.key = str(publisher.key_expr)

    def put(self, obj: Any) -> None:
        self._pub.put(encode(obj))

    def put_raw(self, data: bytes) -> None:
        self._pub.put(data)

    def undeclare(self) -> None:
        self._pub.undeclare()


_DONE = object()  # a request's replies are all in
_GONE = object()  # the service a request went to dropped its token


class Bus:
    """A client session bound to one namespace.

    It watches the namespace's liveliness tokens, so a request knows which session is the
    registered service for its key: a reply from another session, or from two, fails with
    AnswerConflict, and a request whose service's token disappears fails at once with
    ServiceGone instead of waiting out its timeout.
    """

    def __init__(self, cfg: BusConfig, *, connect_timeout: float = 10.0) -> None:
        self.cfg = cfg
        self.ns = cfg.ns
        self.session = open_session(cfg, "client", connect_timeout)
        self.dropped: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._handles: list[Any] = []
        self._tokens: dict[str, set[str]] = {}  # service -> zenoh ids holding its token
        self._waiting: dict[str, set[queue.SimpleQueue]] = {}
        self._alive_prefix = f"{ROOT}/{self.ns}/alive/"
        self._handles.append(self.session.liveliness().declare_subscriber(
            self._alive_prefix + "*/*", self._on_token, history=True))
        self.tokens()  # a new session's first liveliness ask can come back empty: spend it here

    def _on_token(self, sample: zenoh.Sample) -> None:
        service, _, zid = str(sample.key_expr)[len(self._alive_prefix):].partition("/")
        with self._lock:
            zids = self._tokens.setdefault(service, set())
            if sample.kind == zenoh.SampleKind.DELETE:
                zids.discard(zid)
                waiting = list(self._waiting.get(service, ()))
            else:
                zids.add(zid)
                waiting = []
        for q in waiting:
            q.put((_GONE, zid))

    def tokens(self, timeout: float = 1.0) -> dict[str, set[str]]:
        """service -> the zenoh ids holding its liveliness token: asked of the router now,
        joined with what the watch has seen (the watch is never fed from this answer, so a
        token that has since gone cannot come back into it)."""
        out: dict[str, set[str]] = {}
        for reply in self.session.liveliness().get(self._alive_prefix + "*/*", timeout=timeout):
            if reply.ok is not None:
                service, _, zid = str(reply.ok.key_expr)[len(self._alive_prefix):].partition("/")
                out.setdefault(service, set()).add(zid)
        with self._lock:  # a new session's first ask can miss what its watch has seen
            for service, zids in self._tokens.items():
                out.setdefault(service, set()).update(zids)
        return {s: z for s, z in out.items() if z}

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def key(self, service: str, path: str) -> str:
        return keyexpr(self.ns, service, path)

    def publisher(self, service: str, path: str, *, express: bool = True,
                  block: bool = False) -> Pub:
        """``block``: congestion blocks the publisher instead of dropping the sample (a
        stream whose every sample matters, such as a lockstep sim's camera frames)."""
        cc = zenoh.CongestionControl.BLOCK if block else None
        return Pub(self.session.declare_publisher(self.key(service, path), express=express,
                                                  congestion_control=cc))

    def put(self, service: str, path: str, obj: Any) -> None:
        self.session.put(self.key(service, path), encode(obj))

    def subscribe(
        self,
        service: str,
        path: str,
        callback: Callable[[Any, str], None],
        *,
        schema: Schema | None = None,
    ) -> Any:
        """Decode (and validate) on zenoh's thread; drop and count what does not decode."""
        key = self.key(service, path)

        def on_sample(sample: zenoh.Sample) -> None:
            k = str(sample.key_expr)
            try:
                payload = sample.payload
                size = len(payload)
                if size > MAX_PAYLOAD_BYTES:  # refused from its size, before it is copied
                    raise CodecError(f"{size / 1e6:.1f} MB, more than the limit of "
                                     f"{MAX_PAYLOAD_BYTES / 1e6:.0f} MB", "payload")
                obj = decode(payload.to_bytes())
                if schema is not None:
                    obj = schema.validate(obj)
            except (CodecError, RequestError) as exc:
                with self._lock:
                    self.dropped[k] += 1
                if self.dropped[k] <= 3 or self.dropped[k] % 1000 == 0:
                    log.warning("dropped malformed sample on %s (%d so far): %s", k,
                                self.dropped[k], exc)
                return
            callback(obj, k)

        sub = self.session.declare_subscriber(key, on_sample)
        self._handles.append(sub)
        return sub

    def request(
        self, service: str, path: str, payload: Any = None, *, timeout: float = 5.0
    ) -> Any:
        """One query, first reply; an error reply raises RemoteError, silence BusTimeout."""
        key = self.key(service, path)
        body = encode(payload if payload is not None else {})
        return self.request_raw(key, body, timeout=timeout)

    def request_raw(self, key: str, body: bytes, *, timeout: float = 5.0) -> Any:
        parts = key.split("/", 3)
        service = parts[2] if len(parts) == 4 else ""
        if self.cfg.role == OBSERVER and not is_read(key):  # the router would drop it anyway
            raise RemoteError("forbidden", f"the {OBSERVER} role may only call queries that "
                              f"read, and {key} does not", None, key)
        q: queue.SimpleQueue = queue.SimpleQueue()
        with self._lock:
            expect = set(self._tokens.get(service, ()))
            self._waiting.setdefault(service, set()).add(q)
        replies: list[zenoh.Reply] = []
        try:
            self.session.get(key, zenoh.handlers.Callback(q.put, lambda: q.put(_DONE),
                                                          indirect=False),
                             payload=body, timeout=timeout, target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE)
            t0 = time.monotonic()
            deadline = t0 + timeout + 1.0
            while True:
                try:
                    item = q.get(timeout=max(0.0, deadline - time.monotonic()))
                except queue.Empty:
                    break
                if item is _DONE:
                    break
                if isinstance(item, tuple):  # (_GONE, zid)
                    if not expect or item[1] in expect:
                        raise ServiceGone(service, key)
                    continue
                replies.append(item)
        finally:
            with self._lock:
                self._waiting[service].discard(q)
        answers: list[tuple[zenoh.Reply, Any]] = []  # the service's, decoded
        transport: list[str] = []  # zenoh's own error replies (its query timeout)
        for reply in replies:
            if reply.ok is not None:
                answers.append((reply, None))
                continue
            err_bytes = reply.err.payload.to_bytes()
            try:
                err = decode(err_bytes)
            except CodecError:
                transport.append(err_bytes.decode(errors="replace"))
                continue
            if not isinstance(err, dict):
                err = {"code": "transport", "message": str(err)}
            answers.append((reply, err))
        if not answers:
            if transport:
                raise RemoteError("transport", transport[0], None, key)
            waited = time.monotonic() - t0
            if waited < 0.9 * timeout:  # the query ended early: nobody to route it to
                raise BusTimeout(f"no reply from {key}: the query ended after {waited:.2f} s "
                                 f"unanswered (no {service or 'service'} answers it, or the "
                                 "router connection was lost)")
            raise BusTimeout(f"no reply from {key} within {timeout:g} s (is the service up?)")
        self._check_answerer(service, key, [r for r, _ in answers])
        reply, err = answers[0]
        if err is None:
            return decode(reply.ok.payload.to_bytes())
        raise RemoteError(
            str(err.get("code", "error")), str(err.get("message", "")), err.get("field"), key
        )

    def _check_answerer(self, service: str, key: str, replies: list[zenoh.Reply]) -> None:
        """One answerer, and it holds the service's liveliness token, or AnswerConflict."""
        zids = sorted({str(r.replier_id.zid) for r in replies if r.replier_id is not None})
        with self._lock:
            registered = set(self._tokens.get(service, ()))
        if len(zids) > 1:
            raise AnswerConflict(f"{len(zids)} sessions answered {key} ({', '.join(zids)}); "
                                 f"the registered {service} is "
                                 f"{', '.join(sorted(registered)) or 'none'}", key)
        if not zids or zids[0] in registered:
            return
        registered = self.tokens().get(service, set())  # the watch may lag a new token
        if zids[0] not in registered:
            raise AnswerConflict(
                f"{key} was answered by session {zids[0]}, which is not the registered "
                f"{service} ({', '.join(sorted(registered)) or 'no token held'})", key)

    def alive(self, timeout: float = 1.0) -> set[str]:
        """Names of the services holding exactly one liveliness token in this namespace (a
        service with two is a conflict, not ready: see ``conflicts``)."""
        return {s for s, zids in self.tokens(timeout).items() if len(zids) == 1}

    def conflicts(self, timeout: float = 1.0) -> dict[str, set[str]]:
        """Services whose token more than one session holds, with those sessions' ids."""
        return {s: z for s, z in self.tokens(timeout).items() if len(z) > 1}

    def wait_for(self, services: Iterable[str], timeout: float = 30.0) -> None:
        want = set(services)
        deadline = time.monotonic() + timeout
        while True:
            tokens = self.tokens()
            missing = {s for s in want if len(tokens.get(s, ())) != 1}
            if not missing:
                return
            if time.monotonic() >= deadline:
                doubled = {s: sorted(tokens[s]) for s in missing if len(tokens.get(s, ())) > 1}
                if doubled:
                    raise AnswerConflict(f"more than one session holds the liveliness token "
                                         f"of {doubled}", self._alive_prefix)
                raise BusTimeout(f"services not up after {timeout:g} s: {sorted(missing)}")
            time.sleep(0.1)

    def close(self) -> None:
        for h in self._handles:
            try:
                h.undeclare()
            except zenoh.ZError:
                pass
        self._handles.clear()
        if not self.session.is_closed():
            self.session.close()
