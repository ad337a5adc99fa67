"""services.common.physics.Physics: pybullet with the client id applied, bound once."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from services.common import robot_model as rm
from services.common.physics import Physics
from services.sim.config import SimConfig
from services.sim.world import World


def test_a_method_is_the_pybullet_function_with_the_client_id_bound_once():
    phys = Physics(pb.DIRECT)
    try:
        step = phys.stepSimulation
        assert step.func is pb.stepSimulation and step.args == ()
        assert list(step.keywords.values()) == [phys.id]  # the one keyword: the client id
        assert phys.stepSimulation is step  # kept on the instance: no per-call rebinding
        assert phys.JOINT_FIXED == pb.JOINT_FIXED and phys.error is pb.error
        with pytest.raises(AttributeError):
            phys.no_such_function  # noqa: B018
    finally:
        phys.disconnect()


def test_clients_are_separate_and_disconnect_forgets_the_bound_calls():
    a, b = Physics(pb.DIRECT), Physics(pb.DIRECT)
    try:
        assert a.id != b.id and a.connected and b.connected
        body = a.loadURDF(str(rm.urdf_path()), useFixedBase=True)
        assert a.getNumBodies() == 1 and b.getNumBodies() == 0
        assert rm.link_indices(a, body)[rm.PALM_LINK] >= 0
        count = a.getNumBodies
        a.disconnect()
        assert a.id == -1 and not a.connected
        assert a.getNumBodies is not count  # rebound to the dead id: fails as pybullet does
        with pytest.raises(pb.error):
            a.getNumBodies()
        a.disconnect()  # idempotent
        assert b.getNumBodies() == 0
    finally:
        a.disconnect()
        b.disconnect()


def _record(w: World, q: np.ndarray) -> np.ndarray:
    s = w.step(q)
    return np.concatenate([s.q, s.dq, s.wrench, s.touch, *(np.r_[p["position"], p["orientation"]]
                                                          for p in w.object_poses())])


def test_two_worlds_stepped_in_turn_in_one_process_agree_exactly(tmp_path):
    """Each World's calls reach its own client only: interleaved, the runs are identical."""
    cfg = SimConfig(camera_rate_hz=0.0)
    with World(cfg, data_dir=tmp_path / "a") as a, World(cfg, data_dir=tmp_path / "b") as b:
        assert a.physics.id != b.physics.id
        runs: tuple[list, list] = ([], [])
        for w in (a, b):
            w.reset(3)
            w.spawn("sphere", (0.05, -0.08))
            w.spawn("mug", (-0.04, 0.07), yaw_deg=30.0)
        q = np.array(rm.HOME_Q)
        for k in range(150):
            q[0] = rm.HOME_Q[0] - 0.2 * min(1.0, k / 60)
            q[7:] = rm.HAND_CLOSED_Q if k > 90 else rm.HAND_OPEN_Q
            if k == 30:
                for w in (a, b):
                    w.push(np.array([0.0, 3.0, -2.0]), duration_s=0.1)
            for w, out in zip((a, b), runs, strict=True):
                out.append(_record(w, q))
        assert np.array_equal(np.array(runs[0]), np.array(runs[1]))
        fa, fb = a.render(), b.render()
        assert np.array_equal(fa["range"], fb["range"])
        assert np.array_equal(fa["amplitude"], fb["amplitude"])
        assert np.array_equal(a.labels()["object"], b.labels()["object"])
