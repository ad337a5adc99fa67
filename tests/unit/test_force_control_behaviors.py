"""force_control/behavior in process: the real World and Controller, no bus.

A 5 cm cube is grasped from the table and lifted, then carried while held (the initial
re-positioning is skipped because the robot's own touch and joint sensors say it holds the
object), and bad requests are refused naming the field. The perceived centre here is the
object's ground-truth box (perception is tested elsewhere).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from services.common.errors import BadRequest, Impossible
from services.contracts.keys import force_control as S
from services.force_control.activity import ActivityKind

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
from behavior_harness import Harness, in_view  # noqa: E402


@pytest.fixture(scope="module")
def h():
    hh = Harness()
    yield hh
    hh.world.close()
    hh.kin.close()


def test_grasp_lifts_then_carries_a_held_cube(h):
    h.reset(0)
    oid = h.spawn("cube", size=[0.05, 0.05, 0.05], mass=0.1, friction=1.0)
    h.settle(0.3)
    c0, _ = h.box_of(oid)
    r = h.behave("grasp", oid, np.array([0.0, 0.0, 0.15]))
    h.settle(0.5)
    c1, _ = h.box_of(oid)
    assert r["touched"] and not r["in_hand_before"] and not r["skipped_initial"]
    assert r["in_hand_after"]
    assert c1[2] - c0[2] >= 0.10, c1
    assert h.world.lifted(oid)["lifted"]
    # held: the hand starts where it is and the object moves with it by about rho_f
    r2 = h.behave("grasp", oid, np.array([0.0, 0.08, 0.05]))
    c2, _ = h.box_of(oid)
    assert r2["in_hand_before"] and r2["skipped_initial"] and r2["in_hand_after"]
    assert r2["final_error_m"] < 0.02
    assert np.linalg.norm((c2 - c1) - np.array([0.0, 0.08, 0.05])) < 0.03, c2 - c1


def test_release_puts_the_held_cube_down_and_opens(h):
    # continues from the held cube of the previous test when run in order; else grasp first
    oid = next(iter(h.world.objects), None)
    if oid is None or not h.world.lifted(oid)["lifted"]:
        h.reset(1)
        oid = h.spawn("cube", size=[0.05, 0.05, 0.05], mass=0.1, friction=1.0)
        h.settle(0.3)
        h.behave("grasp", oid, np.array([0.0, 0.0, 0.12]))
    # another object elsewhere is not the one in the hand: that request starts from scratch
    act = h.ctl.start(ActivityKind.BEHAVIOR, {"behavior": "push", "rho_f": np.zeros(3),
                                               "center": np.array([0.6, -0.3, 0.03])})
    h.tick()
    assert not act.in_hand_before and not act.skipped_initial
    assert h.ctl.cancel()
    h.run(ActivityKind.HAND, {"action": "close"})  # it had begun to open: keep the grip
    c, ext = h.box_of(oid)
    r = h.behave("release", oid, np.array([0.0, 0.0, -(c[2] - ext[2] / 2)]))
    h.settle(0.8)
    c1, _ = h.box_of(oid)
    assert r["skipped_initial"] and not r["in_hand_after"]
    assert abs(c1[2] - 0.025) < 0.01, c1  # resting on the table (the 5 cm cube)
    assert "hand" not in h.world.lifted(oid)["touching"]


@pytest.mark.parametrize("rho_y,side", [(0.12, 1.0), (-0.2, -1.0)])
def test_push_works_from_the_side_opposite_its_direction(h, rho_y, side):
    """Leftwards the finger pads push from the ball's right; rightwards the hand works from
    its left with the backs of the fingers and sweeps it off the near edge, out of view.
    (A struck ball rolls on: leftwards it ends off the far edge.)"""
    h.reset(2)
    oid = h.spawn("sphere", xy=(0.0, -0.15), size=[0.035], mass=0.05, friction=1.0)
    h.settle(0.3)
    c0, _ = h.box_of(oid)
    act = h.ctl.start(ActivityKind.BEHAVIOR, {"behavior": "push", "center": c0,
                                               "extent": np.full(3, 0.07),
                                               "rho_f": np.array([0.0, rho_y, 0.0])})
    assert act.side == side
    assert h.ctl.cancel()
    r = h.behave("push", oid, np.array([0.0, rho_y, 0.0]))
    h.settle(2.0)
    c1, _ = h.box_of(oid)
    assert r["touched"]
    if side > 0:
        assert c1[1] - c0[1] > 0.05, c1
    else:
        assert c1[1] < -0.5 and not in_view(c1), c1  # off the table's near edge (y -0.5)


def test_bad_requests_name_the_field(h):
    ok = {"behavior": "grasp", "center": np.array([0.6, 0.0, 0.03]), "rho_f": np.zeros(3)}
    cases = [({"behavior": "throw"}, "behavior"), ({"center": np.array([0.6, 0.0])}, "center"),
             ({"rho_f": np.array([np.nan, 0.0, 0.0])}, "rho_f"),
             ({"rho_f": np.array([0.0, 0.0, 2.0])}, "rho_f"),
             ({"extent": np.array([0.05, -0.01, 0.05])}, "extent")]
    for bad, field in cases:
        with pytest.raises(BadRequest) as ei:
            h.ctl.start(ActivityKind.BEHAVIOR, {**ok, **bad})
        assert ei.value.field == field
    with pytest.raises(Impossible) as ei:
        h.ctl.start(ActivityKind.BEHAVIOR, {**ok, "center": np.array([3.0, 0.0, 0.0])})
    assert ei.value.field == "center"
    with pytest.raises(BadRequest) as ei:
        S.BEHAVIOR.validate({**ok, "behavior": "kick"})
    assert "behavior" in str(ei.value.field)
