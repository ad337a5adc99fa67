"""The caregiver, gt/lifted and the object catalog, on the World without zenoh."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from services.common import robot_model as rm
from services.common.errors import ConfigError, Impossible
from services.sim.caregiver import CaregiverConfig, Stage
from services.sim.objects import catalog

HOME = np.array(rm.HOME_Q)


def test_catalog_sets():
    sets = {o["name"]: o["set"] for o in catalog()}
    training = [n for n, s in sets.items() if s == "training"]
    novel = [n for n, s in sets.items() if s == "novel"]
    assert "mug" in training and len(training) >= 6
    assert {"pan", "pitcher", "kettle", "bucket", "basket", "toolbox"} <= set(novel)
    assert sets["box"] == "shape"
    assert all(o["handled"] for o in catalog() if o["set"] != "shape")


@pytest.mark.parametrize("field,value", [("max_force_n", 31.0), ("gain", -1.0),
                                         ("delay_s", float("nan"))])
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ConfigError) as exc:
        CaregiverConfig(**{field: value})
    assert exc.value.field == field


def test_every_handled_object_has_a_bar(world):
    for o in catalog():
        if o["set"] == "shape":
            continue
        world.reset(0)
        world.spawn(o["name"])
        (rec,) = world.objects.values()
        assert rec.bar is not None and max(rec.bar.size) >= 0.09, o["name"]
        truth = world.object_poses()[0]
        assert truth["rest_z"] == pytest.approx(truth["position"][2], abs=1e-3)
        assert "handle_position" in truth


def test_no_push_without_a_reach_or_when_disabled(world):
    world.reset(0)
    world.caregiver.configure(CaregiverConfig(enabled=True, seed=1))
    world.spawn("mug", yaw_deg=180.0)
    for _ in range(240):  # the hand holds still at home: no reach, no push
        world.step(HOME)
    cg = world.caregiver
    assert cg.stage is Stage.IDLE and not cg.pushing and cg.impulse_ns == 0.0
    world.caregiver.configure(CaregiverConfig(enabled=False))


def test_pushes_toward_the_handle_bounded_and_stops_at_touch(world):
    world.reset(0)
    world.caregiver.configure(CaregiverConfig(enabled=True, seed=2, delay_s=0.0))
    world.spawn("mug", yaw_deg=180.0)
    q = HOME.copy()
    forces = []
    for k in range(600):  # the arm starts a reach by moving its first joint
        q[0] = HOME[0] - 0.2 * min(1.0, k / 120)
        world.step(q)
        forces.append(np.linalg.norm(world.caregiver.last_force))
    cg = world.caregiver
    assert cg.pushes == 1 and cg.stage in (Stage.ABOVE, Stage.BESIDE)
    assert 0.0 < max(forces) <= 30.0 + 1e-9
    assert cg.target_p is not None
    # the aim (once the hand is clear of the mug's top) is beside the handle, toward the
    # robot, not the body centre
    (rec,) = world.objects.values()
    _, p1, R1 = cg.hook_frames(world, rec.bar, np.eye(3))
    assert cg._aims(p1, R1)[Stage.ALIGN][0] < 0.56
    assert not world.physics.getNumConstraints()
    world.caregiver.configure(CaregiverConfig(enabled=False))


def test_gt_lifted_needs_height_and_only_the_hand(world):
    world.reset(0)
    world.spawn("box")
    for _ in range(60):
        world.step(HOME)
    out = world.lifted()
    assert out["lifted"] is False and "table" in out["touching"]
    assert abs(out["lift_height_m"]) < 0.005
    with pytest.raises(Impossible):
        world.lifted(99)


@pytest.mark.parametrize("yaw", [0.0, 30.0, 90.0, 165.0, 195.0, 270.0])
def test_hook_keeps_the_index_side_up_and_prefers_the_gap_for_reachable_yaws(world, yaw):
    world.reset(0)
    world.caregiver.configure(CaregiverConfig(enabled=True))
    world.spawn("mug", yaw_deg=yaw)
    (rec,) = world.objects.values()
    _, R_home = world.palm_pose()
    R_hand = np.array(pb.getMatrixFromQuaternion(R_home)).reshape(3, 3)
    cg = world.caregiver
    c, p1, R = cg.hook_frames(world, rec.bar, R_hand)
    assert R[2, 1] > 0.99  # index (thumb) side up along the vertical bar
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9)
    # through the gap wherever the arm reaches that way (SIM_NOTES reach: 15..195 deg)
    if 15.0 <= yaw <= 195.0:
        assert cg._side == -1
    assert abs(p1[2] - c[2]) < 0.01  # at the bar's height
    world.caregiver.configure(CaregiverConfig(enabled=False))


def test_hook_can_be_forced_and_is_validated():
    assert CaregiverConfig(hook="outside").hook == "outside"
    with pytest.raises(ConfigError) as exc:
        CaregiverConfig(hook="sideways")
    assert exc.value.field == "hook"


def test_lifts_the_hand_clear_before_turning_it(world):
    """Right after the reaction delay the hand's fingertips are near the mug's top: the first
    pushes are up, with no turning torque beyond damping, until the hand is clear."""
    world.reset(0)
    world.caregiver.configure(CaregiverConfig(enabled=True, seed=4, delay_s=0.0))
    world.spawn("mug", yaw_deg=165.0)
    q = HOME.copy()
    low = []
    for k in range(900):
        q[0] = HOME[0] - 0.1 * min(1.0, k / 120)
        world.step(q)
        cg = world.caregiver
        if cg.stage is not Stage.ABOVE or not cg.pushing:
            continue
        if not cg._cleared:
            low.append((cg.last_force.copy(), float(np.linalg.norm(cg.last_torque))))
    assert low, "the hand started clear: the test no longer exercises the lift"
    assert all(f[2] > 0.0 for f, _ in low)
    assert max(m for _, m in low) < 1.0
    # (under joint position control the pushes barely move the hand, so it stays low;
    # turning once clear is measured by scripts/measure_guided.py on the full loop)
    world.caregiver.configure(CaregiverConfig(enabled=False))
