"""The pybullet World without zenoh: F/T, pushes, touch, reset determinism, objects."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from services.common import robot_model as rm
from services.common.errors import BadRequest, Impossible
from services.common.physics import Physics
from services.sim.config import SimConfig
from services.sim.objects import catalog, resolve
from services.sim.sensors import CableModel
from services.sim.world import World

HOME = np.array(rm.HOME_Q)


def _settle(w: World, n: int = 240) -> None:
    for _ in range(n):
        w.step(HOME)


def _palm_rot(w: World) -> np.ndarray:
    _, orn = w.palm_pose()
    return np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)


def _physics_part(w: World, wrench: np.ndarray) -> np.ndarray:
    return wrench - w.cable.wrench(_palm_rot(w))


def _hand_mass(w: World) -> float:
    links = rm.link_indices(w.physics, w.robot)
    return sum(w.physics.getDynamicsInfo(w.robot, i)[0]
               for n, i in links.items() if n != "base" and not n.startswith("arm_"))


def test_catalog_and_resolve():
    names = {o["name"]: o for o in catalog()}
    assert {"mug", "box", "cylinder", "sphere"} <= set(names)
    assert names["mug"]["handled"] and not names["box"]["handled"]
    assert resolve("mug")[1].is_file()
    with pytest.raises(Impossible) as exc:
        resolve("no_such_thing")
    assert exc.value.field == "object"


def test_ft_reads_hand_weight_when_static(world):
    world.reset(1)
    _settle(world, 360)
    readings = np.array([_physics_part(world, world.step(HOME).wrench) for _ in range(120)])
    mean = readings.mean(axis=0)
    weight = _hand_mass(world) * 9.81
    expected = _palm_rot(world).T @ np.array([0.0, 0.0, weight])  # the arm holds the hand up
    assert np.linalg.norm(mean[:3] - expected) < 0.1
    assert abs(np.linalg.norm(mean[:3]) - weight) < 0.1
    # noise is there and about as configured
    assert 0.02 < readings[:, 0].std() < 0.12


def test_cable_load_is_smooth_and_orientation_dependent():
    cable = CableModel((0.35, -0.2, 0.25), (0.02, 0.015, -0.01), 0.15, (0,) * 6)
    r0 = np.eye(3)
    rx = np.array(pb.getMatrixFromQuaternion(pb.getQuaternionFromEuler([1.0, 0, 0]))).reshape(3, 3)
    rx2 = np.array(pb.getMatrixFromQuaternion(pb.getQuaternionFromEuler([1.001, 0, 0]))).reshape(
        3, 3)
    assert np.linalg.norm(cable.wrench(r0) - cable.wrench(rx)) > 0.1
    assert np.linalg.norm(cable.wrench(rx) - cable.wrench(rx2)) < 1e-3


def test_push_changes_reading_by_pushed_force(world):
    world.reset(2)
    _settle(world, 360)
    before = np.array([_physics_part(world, world.step(HOME).wrench) for _ in range(60)])
    f = np.array([6.0, -4.0, 5.0])
    reply = world.push(f, duration_s=1.0)
    assert not reply["clipped"] and np.allclose(reply["applied_force"], f)
    for _ in range(120):  # let the position-controlled arm take the load
        world.step(HOME)
    during = np.array([_physics_part(world, world.step(HOME).wrench) for _ in range(60)])
    delta = during.mean(axis=0)[:3] - before.mean(axis=0)[:3]
    expected = -_palm_rot(world).T @ f  # external world force = -R (f - f0)
    assert np.linalg.norm(delta - expected) < 0.1 * np.linalg.norm(f)


def test_push_is_bounded(world):
    reply = world.push(np.array([100.0, 0.0, 0.0]), duration_s=0.1)
    assert reply["clipped"] and np.isclose(np.linalg.norm(reply["applied_force"]), 30.0)
    world.push(np.zeros(3), duration_s=0.0)
    assert not world.pushing
    with pytest.raises(BadRequest):
        world.push(np.array([np.nan, 0, 0]), duration_s=1.0)


def test_touch_detects_contact_with_an_object(world):
    world.reset(3)
    _settle(world, 120)
    assert not world.state.touch.any()
    links = rm.link_indices(world.physics, world.robot)
    tip = np.array(world.physics.getLinkState(world.robot, links["middle_distal"])[0])
    # a fixed block whose surface reaches 3 mm into the middle fingertip
    half = 0.02
    centre = tip + np.array([0.0, 0.0, -(half + rm.FINGER_RADIUS - 0.003)])
    block = world.physics.createMultiBody(
        0, world.physics.createCollisionShape(pb.GEOM_BOX, halfExtents=[half] * 3),
        basePosition=centre.tolist())
    touch = world.step(HOME).touch
    assert touch.dtype == np.uint8 and touch.shape == (len(rm.TOUCH_LINKS),)
    assert touch[rm.TOUCH_LINKS.index("middle_distal")] == 1
    assert touch[rm.TOUCH_LINKS.index("thumb_proximal")] == 0
    world.physics.removeBody(block)


def test_spawn_places_objects_on_table(world):
    world.reset(4)
    info = world.spawn("mug", xy=(0.02, -0.03), yaw_deg=30.0)
    assert info["name"] == "mug" and info["id"] == 1
    for _ in range(120):
        world.step(HOME)
    (pose,) = world.object_poses()
    assert np.allclose(pose["position"][:2], [0.62, -0.03], atol=2e-3)
    assert abs(pose["position"][2]) < 3e-3  # URDF origin at the bottom, resting on z = 0
    assert abs(pose["yaw_deg"] - 30.0) < 0.5
    with pytest.raises(Impossible):
        world.spawn("box", xy=(2.0, 0.0))
    with pytest.raises(Impossible):
        world.spawn("/no/such.urdf")


def _run(w: World, seed: int) -> np.ndarray:
    w.reset(seed)
    w.spawn("mug", yaw_deg=45.0)
    w.spawn("sphere", xy=(0.1, 0.15))
    out = []
    q = HOME.copy()
    for k in range(150):
        q[7:] = rm.HAND_CLOSED_Q if k > 50 else rm.HAND_OPEN_Q
        if k == 20:
            w.push(np.array([0.0, 5.0, 0.0]), duration_s=0.1)
        s = w.step(q)
        out.append(np.concatenate([s.q, s.dq, s.wrench, s.touch]))
    out.append(np.concatenate([p["position"] for p in w.object_poses()]))
    return np.concatenate(out)


def test_reset_is_deterministic_for_a_seed(world):
    a = _run(world, 11)
    b = _run(world, 11)
    c = _run(world, 12)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert world.tick == 150 and world.seed == 12


def test_command_is_validated_and_clipped(world):
    world.reset(5)
    with pytest.raises(BadRequest) as exc:
        world.step(np.zeros(5))
    assert exc.value.field == "q"
    with pytest.raises(BadRequest):
        world.step(HOME, hand_max_force=-1.0)
    q = HOME.copy()
    q[7:] = 10.0  # far beyond the finger limits: clipped, never an error
    for _ in range(480):
        s = world.step(q)
    assert np.all(s.q[7:] <= rm.UPPER[7:] + 0.02)


def test_hand_closes_and_arm_tracks(world):
    world.reset(6)
    q = HOME.copy()
    q[7:] = rm.HAND_CLOSED_Q
    q[0] += 0.2
    for _ in range(480):
        s = world.step(q)
    assert np.abs(s.q[:7] - q[:7]).max() < 0.02
    assert np.abs(s.q[7:] - q[7:]).max() < 0.05


def _dls_to(kin: tuple[Physics, int, int], q: np.ndarray, pos: np.ndarray, orn: np.ndarray,
            iters: int = 15) -> np.ndarray:
    """Damped least squares on a kinematics-only copy of the robot (as force_control does)."""
    from scipy.spatial.transform import Rotation

    phys, body, palm = kin
    idx = rm.q_indices(phys, body)
    q = q.copy()
    target = Rotation.from_quat(orn)
    for _ in range(iters):
        for j, v in zip(idx, q, strict=True):
            phys.resetJointState(body, int(j), float(v))
        s = phys.getLinkState(body, palm, computeForwardKinematics=True)
        e = np.concatenate([pos - np.array(s[4]),
                            (target * Rotation.from_quat(s[5]).inv()).as_rotvec()])
        jl, ja = phys.calculateJacobian(body, palm, [0, 0, 0], q.tolist(), [0.0] * 23, [0.0] * 23)
        jac = np.vstack([np.array(jl), np.array(ja)])[:, :7]
        q[:7] = np.clip(q[:7] + jac.T @ np.linalg.solve(jac @ jac.T + 0.0025 * np.eye(6), e),
                        rm.LOWER[:7], rm.UPPER[:7])
    return q


def test_hand_hooks_the_mug_handle_and_lifts_it_by_friction():
    """Fingers through the handle's gap, close, lift 12 cm: the mug comes along upright."""
    from scipy.spatial.transform import Rotation, Slerp

    kp = Physics(pb.DIRECT)
    kb = kp.loadURDF(str(rm.urdf_path()), useFixedBase=True)
    kin = (kp, kb, rm.link_indices(kp, kb)[rm.PALM_LINK])
    try:
        with World(SimConfig(camera_rate_hz=0.0)) as w:
            w.spawn("mug", yaw_deg=180.0)  # handle toward the robot
            c = np.array([*w.cfg.object_spot, 0.0])
            d, up = np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
            x, y = d, up  # palm faces out of the gap, index side up
            z = np.cross(x, y)  # fingers along the handle's gap
            rot = Rotation.from_matrix(np.stack([x, y, z], 1))
            grasp = c + d * (0.055 + 0.015) + up * 0.065 - z * (0.03 + 0.0475)
            q = np.array(rm.HOME_Q)

            def path(p1: np.ndarray, ticks: int, hand: np.ndarray) -> None:
                nonlocal q
                p0, o0 = w.palm_pose()
                slerp = Slerp([0, 1], Rotation.concatenate([Rotation.from_quat(o0), rot]))
                n = ticks // 8
                for k in range(1, n + 1):
                    a = k / n
                    q = _dls_to(kin, q, p0 + (p1 - p0) * a, slerp(a).as_quat())
                    for _ in range(8):
                        w.step(np.concatenate([q[:7], hand]))

            pre = grasp - z * 0.09
            path(pre + up * 0.15, 600, rm.HAND_OPEN_Q)
            path(pre, 400, rm.HAND_OPEN_Q)
            path(grasp, 400, rm.HAND_OPEN_Q)
            for _ in range(300):
                w.step(np.concatenate([q[:7], rm.HAND_CLOSED_Q]))
            path(grasp + up * 0.12, 600, rm.HAND_CLOSED_Q)
            for _ in range(240):
                s = w.step(np.concatenate([q[:7], rm.HAND_CLOSED_Q]))
            (pose,) = w.object_poses()
            tilt = np.degrees(np.arccos(Rotation.from_quat(pose["orientation"]).apply(up)[2]))
            assert pose["position"][2] > 0.09 and tilt < 30.0
            assert s.touch[:-1].sum() >= 4  # held by the fingers
            assert not w.physics.getNumConstraints()  # friction only
    finally:
        kp.disconnect()


def test_bundled_object_urdfs_match_their_generator():
    from services.sim.assets import make_objects

    for name, text in make_objects.build().items():
        assert (make_objects.OBJECTS_DIR / f"{name}.urdf").read_text() == text
