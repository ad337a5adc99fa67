"""The caregiver, gt/lifted and the object catalog, on the World without zenoh."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from services.common import robot_model as rm
from services.common.errors import ConfigError, Impossible
from services.sim.caregiver import CaregiverConfig, Stage
from services.sim.config import SimConfig
from services.sim.objects import catalog
from services.sim.world import World

HOME = np.array(rm.HOME_Q)


@pytest.fixture(scope="module")
def world():
    with World(SimConfig(camera_rate_hz=0.0)) as w:
        yield w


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
    # the aim is beside the handle (toward the robot), not the body centre
    assert cg.target_p[0] < 0.56
    assert not pb.getNumConstraints(physicsClientId=world.client)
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
