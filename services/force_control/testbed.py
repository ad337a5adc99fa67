"""A minimal physics loop for testing the Controller without the sim service or zenoh.

It loads the robot URDF into its own DIRECT client, drives the joints with position
control the way the sim does, reads the wrist F/T sensor (optionally adding a synthetic
orientation-dependent cable load and noise) and can push the palm with an external force.
Test and benchmark use only; the real world lives in services/sim.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pybullet as pb

from services.common.physics import Physics
from services.force_control.kinematics import RobotSpec


class PhysicsBed:
    """Robot in free space; ``step(q_cmd)`` advances one physics step and returns a state."""

    def __init__(self, spec: RobotSpec, dt: float = 1.0 / 240.0, *,
                 q0: np.ndarray | None = None, noise_n: float = 0.0,
                 cable: Callable[[np.ndarray], np.ndarray] | None = None, seed: int = 0,
                 arm_force: float | np.ndarray = 200.0, hand_force: float = 3.0) -> None:
        self.spec = spec
        self.dt = dt
        self.physics = Physics(pb.DIRECT)
        phys = self.physics
        phys.setGravity(0, 0, -9.81)
        phys.setTimeStep(dt)
        phys.setPhysicsEngineParameter(numSolverIterations=50)
        self.body = phys.loadURDF(spec.urdf, [0, 0, 0], [0, 0, 0, 1], useFixedBase=True,
                                  flags=pb.URDF_USE_INERTIA_FROM_FILE)
        names, links = {}, {}
        for j in range(phys.getNumJoints(self.body)):
            info = phys.getJointInfo(self.body, j)
            names[info[1].decode()] = j
            links[info[12].decode()] = j
        order = list(spec.arm_joints) + list(spec.hand_joints)
        self.joints = [names[n] for n in order]
        self.n_arm = len(spec.arm_joints)
        self.palm = links[spec.palm_link]
        self.ft = names[spec.ft_joint] if spec.ft_joint else None
        if self.ft is not None:
            phys.enableJointForceTorqueSensor(self.body, self.ft, True)
        q0 = np.array(spec.home_q if q0 is None else q0, dtype=np.float64)
        for j, v in zip(self.joints, q0, strict=True):
            phys.resetJointState(self.body, j, float(v))
        n = len(self.joints)
        af = np.broadcast_to(np.asarray(arm_force, dtype=np.float64), (self.n_arm,))
        self.forces = [float(x) for x in af] + [hand_force] * (n - self.n_arm)
        self.gains = [0.3] * self.n_arm + [0.3] * (n - self.n_arm)
        self.push = np.zeros(3)
        self.noise_n = noise_n
        self.cable = cable
        self.rng = np.random.default_rng(seed)
        self.tick = 0
        self.t = 0.0
        self._cmd = list(q0)
        self.touch_links = [links[n] for n in spec.touch_links]
        self.obstacles: list[int] = []

    def add_box(self, center: np.ndarray, half: np.ndarray) -> int:
        """A static box the hand can touch (touch sensing reports contacts with it)."""
        phys = self.physics
        col = phys.createCollisionShape(pb.GEOM_BOX, halfExtents=list(half))
        body = phys.createMultiBody(0.0, col, -1, list(center))
        self.obstacles.append(body)
        return body

    def close(self) -> None:
        self.physics.disconnect()

    def __enter__(self) -> PhysicsBed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def palm_pose(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.physics.getLinkState(self.body, self.palm, computeForwardKinematics=True)
        return np.array(s[4]), np.array(pb.getMatrixFromQuaternion(s[5])).reshape(3, 3)

    def state(self) -> dict:
        phys = self.physics
        js = phys.getJointStates(self.body, self.joints)
        q = np.array([s[0] for s in js])
        dq = np.array([s[1] for s in js])
        w = np.zeros(6)
        if self.ft is not None:
            w[:] = phys.getJointState(self.body, self.ft)[2]
        if self.cable is not None or self.noise_n > 0:
            s = phys.getLinkState(self.body, self.palm)
            R = np.array(pb.getMatrixFromQuaternion(s[1])).reshape(3, 3)
            if self.cable is not None:
                w += self.cable(R)
            if self.noise_n > 0:
                w[:3] += self.rng.normal(0.0, self.noise_n, 3)
                w[3:] += self.rng.normal(0.0, self.noise_n * 0.01, 3)
        touch = np.zeros(len(self.touch_links), dtype=np.uint8)
        for ob in self.obstacles:
            for c in phys.getContactPoints(self.body, ob):
                if c[3] in self.touch_links:
                    touch[self.touch_links.index(c[3])] = 1
        return {"tick": self.tick, "t": self.t, "q": q, "dq": dq, "wrench": w, "touch": touch}

    def step(self, q_cmd: np.ndarray) -> dict:
        phys = self.physics
        phys.setJointMotorControlArray(
            self.body, self.joints, pb.POSITION_CONTROL, targetPositions=[float(x) for x in q_cmd],
            forces=self.forces, positionGains=self.gains)
        if self.push.any():
            s = phys.getLinkState(self.body, self.palm)
            phys.applyExternalForce(self.body, self.palm, self.push.tolist(), s[0],
                                    pb.WORLD_FRAME)
        phys.stepSimulation()
        self.tick += 1
        self.t = self.tick * self.dt
        return self.state()
