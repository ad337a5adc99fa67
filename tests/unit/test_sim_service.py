"""The sim service's clock and handlers against a fake bus seam (no zenoh)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from services.common import robot_model as rm
from services.common.codec import decode, encode
from services.common.config import BusConfig
from services.common.schemas import sim as S
from services.sim.config import SimConfig
from services.sim.service import SimService
from services.sim.world import World


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Sample:
    def __init__(self, data: bytes) -> None:
        self.payload = _Payload(data)


class FakeSub:
    def __init__(self) -> None:
        self.samples: list[_Sample] = []

    def try_recv(self) -> _Sample | None:
        return self.samples.pop(0) if self.samples else None


class FakePub:
    def __init__(self) -> None:
        self.sent: list[dict] = []

    def put(self, obj: dict) -> None:
        self.sent.append(decode(encode(obj)))  # through the real codec


class FakeBus:
    def __init__(self) -> None:
        self.dropped: Counter[str] = Counter()


class Req:
    def __init__(self, payload: dict) -> None:
        self.payload = payload


@pytest.fixture()
def svc(tmp_path: Path):
    s = SimService(BusConfig(), tmp_path, SimConfig(camera_rate_hz=0.0, command_timeout_ms=5.0,
                                                   spin_us=100.0, poll_us=50.0))
    s.bus = FakeBus()
    s.world = World(s.config)
    s._restart_clock()
    s._state_pub, s._frame_pub = FakePub(), FakePub()
    s._cmd_sub = FakeSub()
    s._cmd_key = "scaffold/test/sim/robot/command"
    yield s
    s.teardown()


def _cmd(tick: int, q: np.ndarray | None = None, **extra) -> _Sample:
    return _Sample(encode({"tick": tick, "q": np.array(rm.HOME_Q if q is None else q), **extra}))


def test_lockstep_applies_the_command_for_its_tick(svc):
    q = np.array(rm.HOME_Q)
    q[7:] = rm.HAND_CLOSED_Q
    for tick in range(200):
        svc._cmd_sub.samples.append(_cmd(tick, q))
        svc._lockstep_tick()
    assert svc.world.tick == 200 and svc.missed == 0 and svc.commands == 200
    last = svc._state_pub.sent[-1]
    S.ROBOT_STATE.validate(last)
    assert last["tick"] == 200
    assert np.abs(last["q"][7:] - rm.HOME_Q[7:]).max() > 0.3  # the fingers moved


def test_lockstep_counts_missed_and_stale(svc):
    svc._cmd_sub.samples.append(_cmd(7))  # a stale/future tick is ignored
    svc._lockstep_tick()  # times out after 5 ms and steps anyway
    assert svc.missed == 1 and svc.stale == 1 and svc.world.tick == 1


def test_malformed_commands_are_dropped_and_counted(svc):
    for bad in (b"\xc1garbage", encode({"tick": 0, "q": [1.0, 2.0]}), encode([1, 2]),
                encode({"tick": 0, "q": np.full(23, np.nan)})):
        svc._cmd_sub.samples.append(_Sample(bad))
    svc._cmd_sub.samples.append(_cmd(0, hand_max_force=2.5))
    svc._lockstep_tick()
    assert svc.bus.dropped[svc._cmd_key] == 4
    assert svc.missed == 0 and svc.world.tick == 1 and svc.world._hand_force == 2.5
    # a well-formed command with an int force still passes (through the schema path)
    assert svc._parse_command(encode({"tick": 1, "q": np.array(rm.HOME_Q),
                                      "hand_max_force": 2})) is not None


def test_camera_published_at_its_sim_rate(svc):
    svc.camera_rate = 30.0
    svc._next_frame_tick = svc.world.tick
    for tick in range(48):
        svc._cmd_sub.samples.append(_cmd(tick))
        svc._lockstep_tick()
    frames = svc._frame_pub.sent
    assert len(frames) == 6  # 48 ticks at 240 Hz = 0.2 s -> 6 frames at 30 Hz
    assert [f["tick"] for f in frames[:2]] == [1, 9]
    S.CAMERA_FRAME.validate(frames[0])


def test_handlers(svc):
    out = svc._q_spawn(Req(S.SPAWN_IN.validate({"object": "mug", "xy": [0.0, 0.05]})))
    assert out["id"] == 1
    push = svc._q_push(Req(S.PUSH_IN.validate({"force": [0.0, 40.0, 0.0], "duration_s": 0.5})))
    assert push["clipped"] and np.isclose(push["applied_force"][1], 30.0)
    S.PUSH_OUT.validate(decode(encode(push)))
    st = svc.state()
    assert st["objects"] == [{"id": 1, "name": "mug"}] and st["pushing"]
    assert svc._q_reset(Req({"seed": 9})) == {"seed": 9}
    assert svc.world.tick == 0 and not svc.world.objects and not svc.world.pushing
    assert svc._q_clock(Req({"mode": "realtime", "timeout_ms": None})) == {
        "mode": "realtime", "timeout_ms": 5.0}
    S.GT_LABELS_OUT.validate(decode(encode(svc.world.labels())))
