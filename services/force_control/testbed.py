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

from services.force_control.kinematics import RobotSpec


class PhysicsBed:
    """Robot in free space; ``step(q_cmd)`` advances one physics step and returns a state."""

    def __init__(self, spec: RobotSpec, dt: float = 1.0 / 240.0, *,
                 q0: np.ndarray | None = None, noise_n: float = 0.0,
                 cable: Callable[[np.ndarray], np.ndarray] | None = None, seed: int = 0,
                 arm_force: float | np.ndarray = 200.0, hand_force: float = 3.0) -> None:
        self.spec = spec
        self.dt = dt
        self.cid = pb.connect(pb.DIRECT)
        cid = self.cid
        pb.setGravity(0, 0, -9.81, physicsClientId=cid)
        pb.setTimeStep(dt, physicsClientId=cid)
        pb.setPhysicsEngineParameter(numSolverIterations=50, physicsClientId=cid)
        self.body = pb.loadURDF(spec.urdf, [0, 0, 0], [0, 0, 0, 1], useFixedBase=True,
                                flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        names, links = {}, {}
        for j in range(pb.getNumJoints(self.body, physicsClientId=cid)):
            info = pb.getJointInfo(self.body, j, physicsClientId=cid)
            names[info[1].decode()] = j
            links[info[12].decode()] = j
        order = list(spec.arm_joints) + list(spec.hand_joints)
        self.joints = [names[n] for n in order]
        self.n_arm = len(spec.arm_joints)
        self.palm = links[spec.palm_link]
        self.ft = names[spec.ft_joint] if spec.ft_joint else None
        if self.ft is not None:
            pb.enableJointForceTorqueSensor(self.body, self.ft, True, physicsClientId=cid)
        q0 = np.array(spec.home_q if q0 is None else q0, dtype=np.float64)
        for j, v in zip(self.joints, q0, strict=True):
            pb.resetJointState(self.body, j, float(v), physicsClientId=cid)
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
        cid = self.cid
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(half), physicsClientId=cid)
        body = pb.createMultiBody(0.0, col, -1, list(center), physicsClientId=cid)
        self.obstacles.append(body)
        return body

    def close(self) -> None:
        if self.cid >= 0:
            pb.disconnect(self.cid)
            self.cid = -1

    def __enter__(self) -> PhysicsBed:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def palm_pose(self) -> tuple[np.ndarray, np.ndarray]:
        s = pb.getLinkState(self.body, self.palm, computeForwardKinematics=True,
                            physicsClientId=self.cid)
        return np.array(s[4]), np.array(pb.getMatrixFromQuaternion(s[5])).reshape(3, 3)

    def state(self) -> dict:
        cid = self.cid
        js = pb.getJointStates(self.body, self.joints, physicsClientId=cid)
        q = np.array([s[0] for s in js])
        dq = np.array([s[1] for s in js])
        w = np.zeros(6)
        if self.ft is not None:
            w[:] = pb.getJointState(self.body, self.ft, physicsClientId=cid)[2]
        if self.cable is not None or self.noise_n > 0:
            s = pb.getLinkState(self.body, self.palm, physicsClientId=cid)
            R = np.array(pb.getMatrixFromQuaternion(s[1])).reshape(3, 3)
            if self.cable is not None:
                w += self.cable(R)
            if self.noise_n > 0:
                w[:3] += self.rng.normal(0.0, self.noise_n, 3)
                w[3:] += self.rng.normal(0.0, self.noise_n * 0.01, 3)
        touch = np.zeros(len(self.touch_links), dtype=np.uint8)
        for ob in self.obstacles:
            for c in pb.getContactPoints(self.body, ob, physicsClientId=cid):
                if c[3] in self.touch_links:
                    touch[self.touch_links.index(c[3])] = 1
        return {"tick": self.tick, "t": self.t, "q": q, "dq": dq, "wrench": w, "touch": touch}

    def step(self, q_cmd: np.ndarray) -> dict:
        cid = self.cid
        pb.setJointMotorControlArray(
            self.body, self.joints, pb.POSITION_CONTROL, targetPositions=[float(x) for x in q_cmd],
            forces=self.forces, positionGains=self.gains, physicsClientId=cid)
        if self.push.any():
            s = pb.getLinkState(self.body, self.palm, physicsClientId=cid)
            pb.applyExternalForce(self.body, self.palm, self.push.tolist(), s[0],
                                  pb.WORLD_FRAME, physicsClientId=cid)
        pb.stepSimulation(physicsClientId=cid)
        self.tick += 1
        self.t = self.tick * self.dt
        return self.state()
