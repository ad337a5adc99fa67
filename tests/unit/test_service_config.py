"""The service base puts its effective config in the state reply (the reports' provenance)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from services.common.codec import decode, encode
from services.common.config import BusConfig
from services.common.service import Service
from tests.unit.fakes import FakeBus


@dataclass(frozen=True)
class Inner:
    gain: float = 0.5
    axes: tuple[str, ...] = ("x", "y")


@dataclass(frozen=True)
class Cfg:
    rate_hz: float = 30.0
    eye: tuple[float, ...] = (0.6, -0.95, 0.8)
    name: str = "probe"
    inner: Inner = field(default_factory=Inner)
    where: Path = Path("/tmp/db.sqlite")


class Probe(Service):
    name = "probe"

    def state(self) -> dict:
        return {"ticks": 3}


def reply(config: object) -> dict:
    svc = Probe(BusConfig(), Path("/tmp"), config)
    svc.bus = FakeBus()  # type: ignore[assignment]
    return svc._state_reply(None)  # type: ignore[arg-type]


def test_state_reply_carries_the_config_as_plain_data() -> None:
    out = reply(Cfg(rate_hz=5.0))
    assert out["ticks"] == 3 and "bus" in out
    assert out["config"] == {"rate_hz": 5.0, "eye": [0.6, -0.95, 0.8], "name": "probe",
                             "inner": {"gain": 0.5, "axes": ["x", "y"]},
                             "where": "/tmp/db.sqlite"}
    assert json.loads(json.dumps(out["config"])) == out["config"]
    assert decode(encode(out))["config"] == out["config"]  # what the bus carries


def test_state_reply_without_a_config_says_none() -> None:
    assert reply(None)["config"] is None
    assert reply({"a": (1, 2)})["config"] == {"a": [1, 2]}
