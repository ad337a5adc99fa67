"""zenoh sessions for scaffold: one router per host, every program a client of it.

Scouting (multicast and gossip) is always off and endpoints are loopback only, so a stack
never reaches past this machine. Keys are ``scaffold/<ns>/<service>/<path>``; a namespace
isolates one robot or experiment (and one test) from the others on the same router.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any

import zenoh

from services.common.codec import decode, encode
from services.common.config import BusConfig
from services.common.errors import BusTimeout, CodecError, RemoteError, RequestError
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


def alive_key(ns: str, service: str) -> str:
    return f"{ROOT}/{ns}/alive/{service}"


def zenoh_config(cfg: BusConfig, mode: str = "client") -> zenoh.Config:
    """A zenoh config with scouting off; a router listens on, a client connects to, the endpoint."""
    if mode not in ("client", "router"):
        raise ValueError(f"mode must be client or router, not {mode!r}")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if mode == "router":
        conf.insert_json5("listen/endpoints", json.dumps([cfg.endpoint]))
    else:
        conf.insert_json5("connect/endpoints", json.dumps([cfg.endpoint]))
        conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("adminspace/enabled", "false")
    conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
    return conf


def open_session(cfg: BusConfig, mode: str = "client", timeout: float = 10.0) -> zenoh.Session:
    """Open a session, retrying while the router is not up yet."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(zenoh_config(cfg, mode))
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                raise BusTimeout(f"cannot reach a zenoh router at {cfg.endpoint}: {exc}") from exc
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


class Bus:
    """A client session bound to one namespace."""

    def __init__(self, cfg: BusConfig, *, connect_timeout: float = 10.0) -> None:
        self.cfg = cfg
        self.ns = cfg.ns
        self.session = open_session(cfg, "client", connect_timeout)
        self.dropped: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._handles: list[Any] = []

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
                raw = sample.payload.to_bytes()
                if len(raw) > MAX_PAYLOAD_BYTES:
                    raise CodecError(f"{len(raw) / 1e6:.1f} MB, more than the limit of "
                                     f"{MAX_PAYLOAD_BYTES / 1e6:.0f} MB", "payload")
                obj = decode(raw)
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
        replies = self.session.get(key, payload=body, timeout=timeout)
        for reply in replies:
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes())
            err_bytes = reply.err.payload.to_bytes()
            try:
                err = decode(err_bytes)
            except CodecError:
                err = {"code": "transport", "message": err_bytes.decode(errors="replace")}
            if not isinstance(err, dict):
                err = {"code": "transport", "message": str(err)}
            raise RemoteError(
                str(err.get("code", "error")), str(err.get("message", "")), err.get("field"), key
            )
        raise BusTimeout(f"no reply from {key} within {timeout:g} s (is the service up?)")

    def alive(self, timeout: float = 1.0) -> set[str]:
        """Names of the services holding a liveliness token in this namespace."""
        prefix = f"{ROOT}/{self.ns}/alive/"
        names = set()
        for reply in self.session.liveliness().get(prefix + "*", timeout=timeout):
            if reply.ok is not None:
                names.add(str(reply.ok.key_expr)[len(prefix):])
        return names

    def wait_for(self, services: Iterable[str], timeout: float = 30.0) -> None:
        want = set(services)
        deadline = time.monotonic() + timeout
        while True:
            missing = want - self.alive()
            if not missing:
                return
            if time.monotonic() >= deadline:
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
