"""The service base over a real router: error replies, deferred replies, dropped samples."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from services.common.bus import Bus
from services.common.config import BusConfig
from services.common.errors import BusTimeout, Impossible, RemoteError
from services.common.service import Request, Service
from services.common.store import KVStore
from services.contracts.keys import EMPTY, KEYS, Field, KeyDoc, Schema, register

PTS = Schema("pts", [Field("x", "array", dtype="float64", shape=(None, 3))])
# a test service declares its keys like any other (its handlers are registered against
# them); only while it runs, so the project's key table never lists them
ECHO_KEYS = [*(KeyDoc("echo", path, "query", schema, None) for path, schema in (
    ("double", PTS), ("later", None), ("boom", None), ("impossible", None))),
    KeyDoc("echo", "health", "query", EMPTY, None), KeyDoc("echo", "state", "query", EMPTY)]


class Echo(Service):
    name = "echo"

    def setup(self) -> None:
        self.pending: list[Request] = []
        self.samples: list[dict] = []
        self.add_query("double", lambda r: {"x": r.payload["x"] * 2})
        self.add_query("later", self.pending.append)
        self.add_query("boom", lambda r: 1 / 0)
        self.add_query("impossible", self._impossible)
        self.add_subscription("echo", "in", self.samples.append, PTS)

    def _impossible(self, _r: Request) -> dict:
        raise Impossible("target out of reach", "target")

    def state(self) -> dict:
        return {"samples": len(self.samples)}

    def loop(self) -> None:
        while not self.stopping:
            self.step(0.01)
            if self.pending and time.monotonic() - self.pending[0].received > 0.3:
                self.pending.pop(0).reply({"late": True})


@pytest.fixture
def echo(router: BusConfig, tmp_path: Path) -> Iterator[Bus]:
    register(*ECHO_KEYS)
    try:
        yield from _run_echo(router, tmp_path)
    finally:
        for k in ECHO_KEYS:
            if k in KEYS:
                KEYS.remove(k)


def _run_echo(router: BusConfig, tmp_path: Path) -> Iterator[Bus]:
    svc = Echo(router, tmp_path)
    th = threading.Thread(target=svc.run, daemon=True)
    th.start()
    with Bus(router) as bus:
        bus.wait_for(["echo"], timeout=10)
        yield bus
    svc.stop()
    th.join(5)
    assert not th.is_alive()


def test_reply_and_validation(echo: Bus) -> None:
    out = echo.request("echo", "double", {"x": np.ones((2, 3))})
    np.testing.assert_array_equal(out["x"], np.full((2, 3), 2.0))
    for bad, field in [({"x": np.ones((2, 2))}, "x"), ({}, "x"), ({"x": 1, "y": 2}, "x")]:
        with pytest.raises(RemoteError) as info:
            echo.request("echo", "double", bad)
        assert info.value.code == "bad_request" and info.value.field == field


def test_garbage_bytes_get_error_reply(echo: Bus) -> None:
    for raw in (b"\xc1\xff", b"\x92\x01", b"plain text"):
        with pytest.raises(RemoteError) as info:
            echo.request_raw(echo.key("echo", "double"), raw)
        assert info.value.code == "bad_request"
    assert echo.request("echo", "health")["ok"] is True


def test_deferred_internal_and_impossible(echo: Bus) -> None:
    t0 = time.monotonic()
    assert echo.request("echo", "later", timeout=5) == {"late": True}
    assert time.monotonic() - t0 >= 0.25
    with pytest.raises(RemoteError) as info:
        echo.request("echo", "boom")
    assert info.value.code == "internal" and "ZeroDivisionError" in info.value.message
    with pytest.raises(RemoteError) as info:
        echo.request("echo", "impossible")
    assert info.value.code == "impossible" and info.value.field == "target"
    assert echo.request("echo", "health")["ok"] is True


def test_malformed_publication_dropped_and_counted(echo: Bus) -> None:
    key = echo.key("echo", "in")
    echo.session.put(key, b"\xc1garbage")
    echo.put("echo", "in", {"x": np.ones((1, 2))})
    echo.put("echo", "in", {"x": np.ones((1, 3))})
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        st = echo.request("echo", "state")
        if st["samples"] == 1 and sum(st["bus"]["dropped"].values()) == 2:
            break
        time.sleep(0.05)
    assert st["samples"] == 1
    assert st["bus"]["dropped"] == {key: 2}


def test_nobody_answers_is_a_timeout(echo: Bus) -> None:
    t0 = time.monotonic()
    with pytest.raises(BusTimeout, match="the query ended after .* unanswered"):
        echo.request("nosuch", "state", timeout=30)  # nobody to route it to: ends at once
    assert time.monotonic() - t0 < 5
    assert echo.alive() == {"echo"}


def test_kvstore_persists(tmp_path: Path) -> None:
    with KVStore(tmp_path / "s.sqlite") as s:
        s.put("calib/camera", {"T": np.eye(4)})
        s.put("a_b", 1)
        s.put("axb", 2)
    with KVStore(tmp_path / "s.sqlite") as s:
        np.testing.assert_array_equal(s.get("calib/camera")["T"], np.eye(4))
        assert s.keys("a_") == ["a_b"]
        assert s.get("missing", 5) == 5
