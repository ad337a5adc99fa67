"""In-process physics for tests and tuning: the real classes, stepped in one process, no bus.

Two beds. ``PhysicsBed`` is the robot alone in its own DIRECT client, for testing the
Controller without the sim. ``Harness`` is the sim's World (services/sim/world.py) and the
Controller (services/force_control/controller.py) in strict lockstep, with the helpers the
guided-grasp and behaviour tools share: the perceived centre and extent are the object's
ground-truth box (perception is not in the loop), success is judged on ground truth. The
real stack is tested in tests/integration.
"""

from __future__ import annotations

import pickle
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb

from services.common.physics import Physics
from services.force_control.activity import ActivityKind
from services.force_control.compensation import CompensationModel
from services.force_control.config import ForceControlConfig
from services.force_control.controller import Controller
from services.force_control.kinematics import Kinematics, RobotSpec
from services.sim.caregiver import CaregiverConfig
from services.sim.config import SimConfig
from services.sim.objects import write_shape
from services.sim.world import World

OBJECTS_DIR = Path(tempfile.gettempdir()) / "scaffold_behavior_objects"
# calibrating takes a while; the guided tools keep the model between runs
COMPENSATION_MODEL = Path("/tmp/scaffold_comp_model.pkl")
GUIDED_MAX_S = 120.0  # a guided reach-grasp-lift with the caregiver, or its replay

SHAPES: dict[str, tuple[str, list[float]]] = {
    "sphere": ("sphere", [0.04]),
    "cylinder": ("cylinder", [0.035, 0.13]),
    "cylinder_lying": ("cylinder", [0.035, 0.13]),
    "box": ("box", [0.07, 0.07, 0.07]),
    "cube": ("box", [0.06, 0.06, 0.06]),
}


class PhysicsBed:
    """Robot in free space; ``step(q_cmd)`` advances one physics step and returns a state.

    Joints are driven with position control the way the sim does; the wrist F/T reading can
    carry a synthetic orientation-dependent cable load and noise, and ``push`` is an external
    force on the palm.
    """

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


def object_urdf(shape: str, size: list[float], mass: float = 0.1, friction: float = 0.6,
                lying: bool = False) -> Path:
    """The sim's own URDF for a shape spec (services.sim.objects.write_shape), under /tmp."""
    spec = {"shape": shape, "size": size, "mass": mass, "lying": lying, "friction": friction}
    return write_shape(spec, shape, OBJECTS_DIR)[1]


class Harness:
    """World + Controller in lockstep: each tick steps the world with the last command and
    feeds its state to the controller, as the sim and force_control services do over the bus."""

    def __init__(self, fc: ForceControlConfig | None = None) -> None:
        self.world = World(SimConfig(camera_rate_hz=0.0))
        self.kin = Kinematics(RobotSpec.from_robot_model())
        self.ctl = Controller(self.kin, fc or ForceControlConfig())
        self.q = self.ctl.tick(self.world.state.to_msg())
        # per harness, so a tool can resize a shape without touching the module's table
        self.shapes = dict(SHAPES)

    def close(self) -> None:
        self.world.close()
        self.kin.close()

    def __enter__(self) -> Harness:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def tick(self) -> None:
        s = self.world.step(self.q)
        self.q = self.ctl.tick(s.to_msg())

    def run(self, kind: ActivityKind, params: dict, max_s: float = 60.0,
            watch: Callable[[Harness], None] | None = None) -> dict:
        """Start an activity and tick until it ends (its result, or its error raised);
        ``watch(self)`` runs after every tick."""
        box: dict = {}
        self.ctl.start(kind, params, lambda r, e: box.update(r=r, e=e))
        t_end = self.world.t + max_s
        while not box and self.world.t < t_end:
            self.tick()
            if watch is not None:
                watch(self)
        if not box:
            raise TimeoutError(kind)
        if box["e"] is not None:
            raise box["e"]
        return box["r"]

    def settle(self, s: float) -> None:
        for _ in range(int(s / self.world.cfg.dt)):
            self.tick()

    def reset(self, seed: int = 0) -> None:
        self.world.reset(seed)
        self.q = self.ctl.tick(self.world.state.to_msg())

    def load_or_calibrate(self, path: Path = COMPENSATION_MODEL) -> None:
        """The F/T compensation model from ``path``, else calibrate now and save it there."""
        if path.exists():
            self.ctl.set_compensation(CompensationModel.from_dict(pickle.loads(path.read_bytes())))
        else:
            self.run(ActivityKind.CALIBRATE, {}, max_s=GUIDED_MAX_S)
            path.write_bytes(pickle.dumps(self.ctl.compensation.to_dict()))

    def spawn(self, name: str, xy: tuple[float, float] = (0.0, 0.0), yaw: float = 0.0,
              mass: float = 0.1, friction: float = 0.6, size: list[float] | None = None,
              ) -> int:
        """One of ``self.shapes`` by name, written with this size, mass and friction."""
        shape, default = self.shapes[name]
        path = object_urdf(shape, size or default, mass, friction, lying=name.endswith("lying"))
        return self.world.spawn(str(path), xy, yaw)["id"]

    def box_of(self, oid: int) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth AABB centre and size (stands in for the perceived ones)."""
        uid = self.world.objects[oid].uid
        lo, hi = (np.array(v) for v in self.world.physics.getAABB(uid, -1))
        return (lo + hi) / 2, hi - lo

    def behave(self, behavior: str, oid: int, rho: np.ndarray, noise: float = 0.0,
               rng: np.random.Generator | None = None) -> dict:
        """Run one behaviour on the object's true box (plus uniform noise on the centre);
        the result gains the object's centre before and after and its error against rho."""
        c, ext = self.box_of(oid)
        if noise > 0 and rng is not None:
            c = c + rng.uniform(-noise, noise, 3)
        r = self.run(ActivityKind.BEHAVIOR, {"behavior": behavior, "center": c, "extent": ext,
                                             "rho_f": np.asarray(rho, dtype=float)})
        c1, _ = self.box_of(oid)
        r["obj_before"], r["obj_after"] = c, c1
        r["obj_error_m"] = float(np.linalg.norm(c1 - (c + rho)))
        return r


def in_view(p: np.ndarray, cfg: SimConfig | None = None) -> bool:
    """What perception can see of a point (ground truth): the sim's own rule
    (services.sim.tutor.visible_mask: the camera's frustum and the watched volume over the
    table; an object on the floor is outside it)."""
    from services.common.geometry import look_at
    from services.sim.tutor import visible_mask

    cfg = cfg or SimConfig()
    pose = look_at(np.array(cfg.camera_eye), np.array(cfg.camera_target))
    return bool(visible_mask(np.asarray(p, dtype=float)[None, :], cfg, pose)[0])


def centre_of(world: World) -> np.ndarray:
    """Approximate a perceived centre: the first object's body-link AABB centre."""
    rec = next(iter(world.objects.values()))
    lo, hi = world.physics.getAABB(rec.uid, -1)
    return (np.array(lo) + np.array(hi)) / 2


def episode(h: Harness, obj: str, yaw: float, caregiver: bool, seed: int = 0,
            verbose: bool = False) -> dict[str, Any]:
    """One reach-grasp-lift of a catalog object at the default spot, with or without the
    caregiver, aimed at its true centre; keys starting with ``_`` carry the trajectory."""
    h.reset(seed)
    h.world.caregiver.configure(CaregiverConfig(enabled=caregiver, seed=seed))
    h.world.spawn(obj, (0.0, 0.0), yaw)
    h.settle(0.3)
    target = centre_of(h.world)
    log = []

    def watch(hh: Harness) -> None:
        if verbose and hh.world.tick % 120 == 0:
            cg = hh.world.caregiver
            p, _ = hh.world.palm_pose()
            act = hh.ctl.activity
            log.append((round(hh.world.t, 2), act.phase if act else "-", cg.stage.value,
                        np.round(p, 3).tolist(), np.round(cg.last_force, 1).tolist(),
                        np.round(cg.last_torque, 2).tolist()))
            print(*log[-1])

    t0 = time.perf_counter()
    r = h.run(ActivityKind.REACH_GRASP_LIFT, {"target": target, "admittance": True},
              max_s=GUIDED_MAX_S, watch=watch)
    lifted = h.world.lifted()
    out = {"object": obj, "yaw": yaw, "caregiver": caregiver, "touched": r["touched"],
           "links": r["first_touch"]["links"], "grasped": r["grasped"],
           "lifted_by_force": r["lifted_by_force"], "load_n": round(r["load_n"], 2),
           "lifted": lifted["lifted"], "height": round(lifted["lift_height_m"], 3),
           "touching": lifted["touching"], "stage": h.world.caregiver.stage.value,
           "wall_s": round(time.perf_counter() - t0, 1), "sim_s": round(h.world.t, 1)}
    out["_traj"] = r["trajectory"]
    out["_dt"] = r["dt"]
    out["_ft"] = r["first_touch"]
    return out


def replay(h: Harness, obj: str, yaw: float, traj: np.ndarray, dt: float) -> dict[str, Any]:
    """Replay a recorded arm trajectory at a fresh object (caregiver off), closing on touch;
    what it touched and grasped, and the world's ground-truth lift."""
    h.reset(0)
    h.world.caregiver.configure(CaregiverConfig(enabled=False))
    h.world.spawn(obj, (0.0, 0.0), yaw)
    h.settle(0.3)
    r = h.run(ActivityKind.REPLAY, {"trajectory": traj, "dt": dt, "close_on_touch": True},
              max_s=GUIDED_MAX_S)
    return {"touched": r["touched"], "grasped": r["grasped"], **h.world.lifted()}
