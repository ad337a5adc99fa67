"""True visibility of objects (sim/gt/objects): what the camera sees of each, and whether any
of it is where perception looks. Evaluation only; the robot never reads it."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from services.common.config import BusConfig
from services.contracts.keys import sim as S
from services.sim.config import SimConfig
from services.sim.service import SimService
from services.sim.world import World

BALL = {"shape": "sphere", "size": np.array([0.035])}
WALL = {"shape": "box", "size": np.array([0.16, 0.03, 0.22]), "mass": 3.0}


def _settle(w: World, n: int = 120) -> None:
    for _ in range(n):
        w.step()


def _move(w: World, object_id: int, xyz: tuple[float, float, float]) -> None:
    uid = w.objects[object_id].uid
    w.physics.resetBasePositionAndOrientation(uid, xyz, (0, 0, 0, 1))


def test_an_object_in_the_open_shows_all_it_can(world):
    world.reset(3)
    ball = world.spawn("ball", (0.0, 0.1), shape=BALL)["id"]
    mug = world.spawn("mug", (0.1, -0.1), yaw_deg=30.0)["id"]
    _settle(world)
    seen = world.visibility()
    # relative to its own unoccluded view: a convex ball all of it, the mug's rim and
    # bottom edge a few pixels less (the table meets it)
    assert seen[ball]["visible_fraction"] > 0.95 and seen[ball]["in_view"]
    assert seen[mug]["visible_fraction"] > 0.9 and seen[mug]["in_view"]


def test_an_object_behind_another_shows_less(world):
    world.reset(3)
    ball = world.spawn("ball", (0.0, 0.1), shape=BALL)["id"]
    _settle(world)
    open_ = world.visibility()[ball]["visible_fraction"]
    # a wall between the camera (robot's right, up) and the ball hides most of it
    world.spawn("wall", (0.0, -0.05), shape=WALL)
    _settle(world)
    hidden = world.visibility()[ball]
    assert hidden["visible_fraction"] < 0.5 * open_
    assert hidden["in_view"]  # hidden is not out of view


def test_an_object_under_the_robots_hand_shows_little(world):
    world.reset(3)
    ball = world.spawn("ball", (0.0, 0.0), shape=BALL)["id"]
    _settle(world, 10)
    palm, _ = world.palm_pose()
    eye = np.array(world.cfg.camera_eye)
    _move(world, ball, tuple(eye + 1.2 * (palm - eye)))  # just beyond the palm, from the camera
    seen = world.visibility()[ball]
    assert seen["visible_fraction"] < 0.3 and seen["in_view"]


def test_an_object_out_of_the_frustum_or_workspace_is_out_of_view(world):
    world.reset(3)
    ball = world.spawn("ball", (0.0, 0.0), shape=BALL)["id"]
    _settle(world, 10)
    _move(world, ball, (0.6, 0.9, -0.5))  # off the table, down by the floor
    seen = world.visibility()[ball]
    assert not seen["in_view"] and seen["visible_fraction"] == 0.0
    # centred on the image's right edge, over the table: about half of it shows, in view
    pose = world.camera.pose()
    k = world.camera.intrinsics
    z = 1.0
    edge = pose[:3, :3] @ np.array([(k.width - 0.5 - k.cx) / k.fx * z, 0.0, z]) + pose[:3, 3]
    _move(world, ball, tuple(edge))
    seen = world.visibility()[ball]
    assert seen["in_view"] and 0.2 < seen["visible_fraction"] < 0.8


def test_gt_objects_reply_carries_visibility_when_asked(tmp_path: Path):
    svc = SimService(BusConfig(), tmp_path, SimConfig(camera_rate_hz=0.0))
    svc.world = World(svc.config)
    try:
        svc.world.spawn("ball", (0.0, 0.0), shape=BALL)
        ask = lambda msg: S.GT_OBJECTS_OUT.validate(svc._q_gt_objects(  # noqa: E731
            SimpleNamespace(payload=S.GT_OBJECTS_IN.validate(msg))))
        (obj,) = ask({"visibility": True})["objects"]
        assert obj["in_view"] and obj["visible_fraction"] > 0.9
        # poses alone unless asked: the grasp judges do not pay a render per object
        (plain,) = ask({})["objects"]
        assert plain.get("visible_fraction") is None and plain.get("in_view") is None
        np.testing.assert_allclose(plain["position"], obj["position"])
    finally:
        svc.world.close()
