"""The scene constants are the ones every part uses, and the watch poses say what they are."""

from __future__ import annotations

import numpy as np

from services.common import robot_model as rm
from services.contracts import scene
from services.perception.config import PerceptionConfig
from services.perception.synthetic import Camera
from services.sim.config import SimConfig


def test_the_joint_watch_pose_is_home_turned_a_quarter_about_the_base() -> None:
    q = np.asarray(scene.WATCH_ARM_Q)
    assert np.array_equal(q[1:], rm.ARM_HOME_Q[1:])
    assert abs(q[0] - (rm.ARM_HOME_Q[0] + np.pi / 2)) < 1e-3


def test_the_sim_and_perception_defaults_are_the_scenes() -> None:
    cfg, pc = SimConfig(), PerceptionConfig()
    assert cfg.object_spot == scene.OBJECT_SPOT
    assert (cfg.camera_eye, cfg.camera_target) == (scene.CAMERA_EYE, scene.CAMERA_TARGET)
    assert Camera().eye == scene.CAMERA_EYE
    assert (pc.table_x_min_m, pc.table_x_max_m) == scene.TABLE_X
    assert (pc.table_y_min_m, pc.table_y_max_m) == scene.TABLE_Y
    assert pc.table_z_m == scene.TABLE_TOP_Z

