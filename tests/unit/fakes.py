"""The bus seam a ``services.common.service.Service`` uses, faked for unit tests (no zenoh).

``FakeBus`` records what a service declares in ``setup()``: queryables by key, subscriptions
(callback, schema) and publishers by ``service/path``; ``dropped`` counts malformed samples
as the real bus does. ``FakePub`` keeps what was put (through the real codec) and
``FakeQuery`` stands in for a zenoh query handed to a queryable's callback.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from services.common.codec import decode, encode


class FakePub:
    """A publisher (or any declared handle): ``sent`` holds each put, decoded again."""

    def __init__(self) -> None:
        self.sent: list[dict] = []

    def put(self, obj: Any) -> None:
        self.sent.append(decode(encode(obj)))  # through the real codec

    def undeclare(self) -> None:
        pass


class FakeQuery:
    """A query on ``key`` carrying ``payload`` (encoded unless bytes); the reply lands in
    ``ok`` (decoded) or ``err`` (the decoded error map)."""

    def __init__(self, key: str, payload: Any) -> None:
        self.key_expr = key
        self.parameters: list = []
        raw = encode(payload) if not isinstance(payload, bytes) else payload
        self.payload = type("P", (), {"to_bytes": lambda _s: raw, "__len__": lambda _s: len(raw)})()
        self.ok: Any = None
        self.err: Any = None

    def reply(self, _key: Any, data: bytes) -> None:
        self.ok = decode(data)

    def reply_err(self, data: bytes) -> None:
        self.err = decode(data)

    def drop(self) -> None:
        pass


class _Session:
    def __init__(self, bus: FakeBus) -> None:
        self._bus = bus

    def declare_queryable(self, key: str, cb: Any) -> FakePub:
        self._bus.queryables[key] = cb
        return FakePub()


class FakeBus:
    """The seam the Service base uses: key(), publisher(), subscribe(), session queryables,
    and the ``dropped`` counter. Keys are ``service/path`` (no namespace prefix)."""

    def __init__(self) -> None:
        self.queryables: dict[str, Any] = {}
        self.subs: dict[str, tuple[Any, Any]] = {}
        self.pubs: dict[str, FakePub] = {}
        self.dropped: Counter[str] = Counter()
        self.session = _Session(self)

    def key(self, service: str, path: str) -> str:
        return f"{service}/{path}"

    def publisher(self, service: str, path: str, *, express: bool = True,
                  block: bool = False) -> FakePub:
        self.pubs[f"{service}/{path}"] = FakePub()
        return self.pubs[f"{service}/{path}"]

    def subscribe(self, service: str, path: str, callback: Any, *,
                  schema: Any = None) -> FakePub:
        self.subs[f"{service}/{path}"] = (callback, schema)
        return FakePub()
