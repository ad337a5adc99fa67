"""The robot's link frames and shape from its own URDF, for the viewers.

A private pybullet client (DIRECT) holds the robot alone: given the joint angles of
``sim/robot/state`` it answers each link's pose in the base frame, as a real robot's
robot_state_publisher does from its URDF. The shape is sent once as frame-locked primitives
per link, so a viewer draws the arm moving with the transforms alone.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb
from foxglove import messages as fm

from services.common import robot_model as rm
from services.common.physics import Physics

_GEOM = {pb.GEOM_BOX: "box", pb.GEOM_SPHERE: "sphere", pb.GEOM_CYLINDER: "cylinder",
         pb.GEOM_CAPSULE: "capsule"}


def _matrix(pos: tuple, orn: tuple) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = np.asarray(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
    m[:3, 3] = pos
    return m


def _pose(m: np.ndarray) -> fm.Pose:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(m[:3, :3]).as_quat()
    return fm.Pose(position=fm.Vector3(x=float(m[0, 3]), y=float(m[1, 3]), z=float(m[2, 3])),
                   orientation=fm.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                             w=float(q[3])))


class RobotShape:
    """Link poses (base frame) from joint angles, and the link primitives."""

    def __init__(self) -> None:
        self.physics = Physics(pb.DIRECT)
        phys = self.physics
        self.body = phys.loadURDF(str(rm.urdf_path()), [0, 0, 0], [0, 0, 0, 1],
                                  useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE)
        links = rm.link_indices(phys, self.body)
        self.base_name = next(n for n, i in links.items() if i == -1)
        self.names = [n for n, i in sorted(links.items(), key=lambda kv: kv[1]) if i >= 0]
        self.index = [links[n] for n in self.names]
        self.q_idx = [int(i) for i in rm.q_indices(phys, self.body)]
        self._zero = [[0.0]] * len(self.q_idx)

    def close(self) -> None:
        self.physics.disconnect()

    def link_poses(self, q: np.ndarray) -> dict[str, tuple[tuple, tuple]]:
        """Each link's frame (the URDF's, not its centre of mass) in the base frame, as
        (position, quaternion x y z w)."""
        phys = self.physics
        phys.resetJointStatesMultiDof(self.body, self.q_idx, [[float(v)] for v in q],
                                      self._zero)
        states = phys.getLinkStates(self.body, self.index, computeForwardKinematics=True)
        return {n: (s[4], s[5]) for n, s in zip(self.names, states, strict=True)}

    def scene_update(self, stamp: fm.Timestamp) -> fm.SceneUpdate:
        """One frame-locked entity per link with its visual primitives (capsules drawn as a
        cylinder and two spheres)."""
        phys = self.physics
        phys.resetJointStatesMultiDof(self.body, self.q_idx, [[0.0]] * len(self.q_idx),
                                      self._zero)
        states = phys.getLinkStates(self.body, self.index, computeForwardKinematics=True)
        # visual frames are relative to each link's inertial frame: bring them to the link's
        # (the base link's frame is the origin: the robot is loaded there)
        com_in_link = {-1: _matrix(*phys.getBasePositionAndOrientation(self.body))}
        for i, s in zip(self.index, states, strict=True):
            com_in_link[i] = np.linalg.inv(_matrix(s[4], s[5])) @ _matrix(s[0], s[1])
        frame_of = {-1: self.base_name, **dict(zip(self.index, self.names, strict=True))}
        grey = fm.Color(r=0.75, g=0.75, b=0.78, a=1.0)
        prims: dict[int, dict[str, list]] = {}
        for vis in phys.getVisualShapeData(self.body):
            link, geom, dims, pos, orn = vis[1], vis[2], vis[3], vis[5], vis[6]
            kind = _GEOM.get(geom)
            if kind is None or link not in com_in_link:
                continue
            m = com_in_link[link] @ _matrix(pos, orn)
            p = prims.setdefault(link, {"cubes": [], "spheres": [], "cylinders": []})
            if kind == "box":
                p["cubes"].append(fm.CubePrimitive(pose=_pose(m), color=grey, size=fm.Vector3(
                    x=float(dims[0]), y=float(dims[1]), z=float(dims[2]))))
            elif kind == "sphere":
                d = 2.0 * float(dims[0])
                p["spheres"].append(fm.SpherePrimitive(pose=_pose(m), color=grey,
                                                       size=fm.Vector3(x=d, y=d, z=d)))
            else:  # cylinder / capsule: dims = (length, radius, ...)
                length, d = float(dims[0]), 2.0 * float(dims[1])
                p["cylinders"].append(fm.CylinderPrimitive(
                    pose=_pose(m), color=grey, size=fm.Vector3(x=d, y=d, z=length),
                    bottom_scale=1.0, top_scale=1.0))
                if kind == "capsule":
                    for end in (-0.5, 0.5):
                        e = m.copy()
                        e[:3, 3] = m[:3, 3] + m[:3, 2] * end * length
                        p["spheres"].append(fm.SpherePrimitive(pose=_pose(e), color=grey,
                                                               size=fm.Vector3(x=d, y=d, z=d)))
        entities = [fm.SceneEntity(timestamp=stamp, frame_id=frame_of[link], id=f"link-{link}",
                                   frame_locked=True, **p) for link, p in prims.items()]
        return fm.SceneUpdate(entities=entities)
