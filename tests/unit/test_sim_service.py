"""The sim service's clock and handlers against a fake bus seam (no zenoh)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from services.common import robot_model as rm
from services.common.codec import decode, encode
from services.common.config import BusConfig
from services.contracts.keys import sim as S
from services.sim.config import SimConfig
from services.sim.service import SimService
from services.sim.world import World
from tests.unit.conftest import Req
from tests.unit.fakes import FakeBus, FakePub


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

    def wait(self, timeout: float) -> bool:
        if not self.samples:
            time.sleep(timeout)
        return bool(self.samples)


def later(delay_s: float, fn) -> threading.Timer:
    """Run fn on the sim's main thread after delay_s (as a query arriving would)."""
    t = threading.Timer(delay_s, lambda: SVC_POST[0](fn))
    t.start()
    return t


SVC_POST: list = [None]


@pytest.fixture()
def svc(tmp_path: Path):
    s = SimService(BusConfig(), tmp_path, SimConfig(camera_rate_hz=0.0, stall_warn_s=0.02,
                                                   stall_limit_s=0.05, spin_us=100.0,
                                                   poll_us=50.0))
    s.bus = FakeBus()
    s.world = World(s.config)
    s._restart_clock()
    s._state_pub, s._frame_pub, s._push_pub = FakePub(), FakePub(), FakePub()
    s._cmd_sub = FakeSub()
    s._cmd_key = "scaffold/test/sim/robot/command"
    s.controller_up = True  # as in a stack: force_control holds its liveliness token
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
    assert svc.world.tick == 200 and svc.uncommanded == 0 and svc.commands == 200
    last = svc._state_pub.sent[-1]
    S.ROBOT_STATE.validate(last)
    assert last["tick"] == 200
    assert np.abs(last["q"][7:] - rm.HOME_Q[7:]).max() > 0.3  # the fingers moved


def test_lockstep_never_steps_without_its_command(svc):
    """A stale command does not count; a long wait is reported, then a stall names
    force_control and fails time-bound requests, and still no step is taken."""
    svc._cmd_sub.samples.append(_cmd(7))
    step = Req(S.CLOCK_IN.validate({"steps": 5}))
    assert svc._q_clock(step) is None  # deferred
    stopper = threading.Timer(0.3, svc.stop)
    stopper.start()
    svc._lockstep_tick()
    stopper.join()
    assert svc.world.tick == 0 and svc.uncommanded == 0 and svc.stale == 1
    assert svc.long_waits == 1 and svc.stalled["service"] == "force_control"
    assert step.errors and "force_control" in step.errors[0].message
    assert svc.heartbeats == 0 or svc._state_pub.sent[-1]["tick"] == 0


def test_pipelined_lockstep_steps_past_a_state_the_controller_never_got(svc):
    """Latency 1: the answer to state t drives step t+1. A controller that subscribed after
    state 0 was published answers state 1 first; the sim must not wait for state 0's answer
    forever, but step once uncommanded and go on with the pipeline full."""
    svc.latency = 1
    stopper = threading.Timer(5.0, svc.stop)  # the bug this pins was a wait without end
    stopper.start()
    try:
        svc._lockstep_tick()  # tick 0: nothing can answer yet
        assert svc.world.tick == 1 and svc.uncommanded == 1
        svc._cmd_sub.samples.append(_cmd(1))  # state 0's answer was never sent
        svc._lockstep_tick()
        assert svc.world.tick == 2 and svc.gaps == 1 and svc.uncommanded == 2
        for tick in (2, 3):
            svc._cmd_sub.samples.append(_cmd(tick))
            svc._lockstep_tick()  # consumes the answer to state tick - 1
    finally:
        stopper.cancel()
    assert not svc.stopping and svc.world.tick == 4
    assert svc.gaps == 1 and svc.uncommanded == 2 and svc.commands == 3 and svc.stale == 0


def test_requests_wait_for_the_command_unless_no_controller_is_up(svc):
    """With force_control up, a request waits for the tick's command; with none up (a
    sim-only stack) it is served while the sim waits, and still no step is taken."""
    SVC_POST[0] = svc.post
    served: list[float] = []
    spawn = Req(S.SPAWN_IN.validate({"object": "box"}))

    def ask() -> None:
        svc._dispatch(svc._q_spawn, spawn)
        served.append(time.monotonic())

    svc.stall_limit_s = 10.0
    later(0.05, ask)
    later(0.4, lambda: svc._cmd_sub.samples.append(_cmd(0)))
    t0 = time.monotonic()
    svc._lockstep_tick()
    # served only once the command came, at 0.4 s (a lower bound: load only delays it)
    assert served and served[0] - t0 >= 0.39 and svc.world.tick == 1
    svc.controller_up = False
    served.clear()
    later(0.05, ask)
    stopper = threading.Timer(1.0, svc.stop)  # not through the sim's queue
    stopper.start()
    t0 = time.monotonic()
    svc._lockstep_tick()
    stopper.join()
    # asked at 0.05 s, the wait ends at 1 s: 0.8 s leaves room for a loaded machine
    assert served and served[0] - t0 < 0.8, "served only after the wait ended"
    assert svc.world.tick == 1 and len(svc.world.object_poses()) == 2


def test_an_idle_sim_holds_still_until_something_acts(svc):
    """An idle command holds the sim: one held frame, no ticks, whatever the wall time; a
    step request lets exactly its ticks pass and is answered after the held frame."""
    SVC_POST[0] = svc.post
    svc.camera_rate = 30.0
    svc._cmd_sub.samples.append(_cmd(0, idle=True))
    step = Req(S.CLOCK_IN.validate({"steps": 3}))
    later(0.2, lambda: svc._dispatch(svc._q_clock, step))
    t0 = time.monotonic()
    svc._lockstep_tick()  # holds at tick 0 until the step request arrives
    assert time.monotonic() - t0 >= 0.19 and svc.world.tick == 1 and svc.holds == 1
    held = [f for f in svc._frame_pub.sent if f.get("held")]
    assert [f["tick"] for f in held] == [0]
    for tick in (1, 2):
        svc._cmd_sub.samples.append(_cmd(tick, idle=True))
        svc._lockstep_tick()  # time passes while the step request is pending
    assert svc.world.tick == 3 and not step.replies
    assert svc.idle_steps == 3  # each on an idle command
    svc._cmd_sub.samples.append(_cmd(3, idle=True))
    wake = _cmd(3, idle=False)
    later(0.2, lambda: svc._cmd_sub.samples.append(wake))
    svc._lockstep_tick()  # holds at 3, answers the step request, then woken by the command
    assert step.replies and step.replies[0]["tick"] == 3 and step.replies[0]["held"]
    assert svc.world.tick == 4 and svc.holds == 2 and svc.idle_steps == 3
    assert [f["tick"] for f in svc._frame_pub.sent if f.get("held")] == [0, 3]
    moving = [f for f in svc._frame_pub.sent if f.get("held") is False]
    assert moving and moving[-1]["tick"] == 4  # the first step after waking is seen


def test_a_command_that_does_not_say_idle_never_holds(svc):
    for tick in range(5):
        svc._cmd_sub.samples.append(_cmd(tick))
        svc._lockstep_tick()
    assert svc.world.tick == 5 and svc.holds == 0 and svc.idle_steps == 0


def test_malformed_commands_are_dropped_and_counted(svc):
    for bad in (b"\xc1garbage", encode({"tick": 0, "q": [1.0, 2.0]}), encode([1, 2]),
                encode({"tick": 0, "q": np.full(23, np.nan)})):
        svc._cmd_sub.samples.append(_Sample(bad))
    svc._cmd_sub.samples.append(_cmd(0, hand_max_force=2.5))
    svc._lockstep_tick()
    assert svc.bus.dropped[svc._cmd_key] == 4
    assert svc.uncommanded == 0 and svc.world.tick == 1 and svc.world._hand_force == 2.5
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
    out = svc._q_clock(Req({"mode": "realtime", "stall_limit_s": None}))
    assert out["mode"] == "realtime" and out["stall_limit_s"] == 0.05 and out["tick"] == 0
    S.GT_LABELS_OUT.validate(decode(encode(svc.world.labels())))


def test_the_caregivers_push_is_published_as_ground_truth_while_it_lasts(svc):
    cg = svc.world.caregiver
    svc._publish_state()
    assert svc._push_pub.sent == []  # nobody pushes: nothing
    cg.last_force = np.array([1.5, 0.0, -0.5])
    for _ in range(8):
        svc._publish_state()
        svc.world.tick += 1
    cg.last_force, cg.last_torque = np.zeros(3), np.zeros(3)
    svc._publish_state()  # the end of the push is published once
    svc._publish_state()
    sent = svc._push_pub.sent
    assert 2 <= len(sent) <= 4 and np.allclose(sent[0]["force"], [1.5, 0.0, -0.5])
    assert np.allclose(sent[-1]["force"], 0.0)


def test_the_command_inbox_wakes_its_reader_when_a_command_comes():
    """Past its spin the sim sleeps on the inbox: a command from zenoh's thread wakes it at
    once (not at the end of the poll period), and commands come out in order."""
    from services.sim.service import Inbox

    box = Inbox()
    assert box.try_recv() is None and box.wait(0.01) is False
    threading.Timer(0.05, lambda: (box.put("a"), box.put("b"))).start()
    t0 = time.monotonic()
    assert box.wait(5.0) is True
    assert time.monotonic() - t0 < 2.0  # woken by the put, long before the 5 s
    time.sleep(0.01)
    assert [box.try_recv(), box.try_recv(), box.try_recv()] == ["a", "b", None]
    assert box.wait(0.0) is False
