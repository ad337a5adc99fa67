"""The pybullet world: table, robot on its stand, objects, sensors, caregiver pushes.

Pure simulation, no bus: `World(cfg).step(q_cmd) -> RobotState`. The world owns its
pybullet client, `World.physics` (a services.common.physics.Physics: every pybullet call goes
through it; no module-global physics state). Per-tick work is kept to a handful of
pybullet calls (a motor command only when a target changes, the step, one getJointStates
incl. the F/T joint, one getLinkState of the palm, one getContactPoints) because this is the
control loop's hot path. pybullet's link frames as a step leaves them are those from before
its last position update (a tick behind the joints) until a read with
computeForwardKinematics refreshes them: the F/T's gravity term and a push read the palm
without, the caregiver with, as they always have, so the palm is not read once and shared
(the sensor stream would change); tests/unit/test_world_trace.py holds the stream.
Reset rebuilds the whole simulation so a seed gives the same run every time.

Honesty rules kept here: joints are only ever reset at `reset()`; the caregiver acts by
external forces on the palm; grasps are friction only (nothing ever attaches an object to
the robot). The one constraint the world creates is the simulated tutor's hand on the
object it demonstrates with (bounded force, services/sim/tutor.py).
"""

from __future__ import annotations

import math
import operator
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb

from services.common import robot_model as rm
from services.common.errors import BadRequest, ConfigError, Impossible
from services.common.physics import Physics, has_display
from services.contracts import scene
from services.sim import config as C
from services.sim.camera import RangeCamera, VisibilityProbe
from services.sim.caregiver import Bar, Caregiver, CaregiverConfig, find_bar
from services.sim.config import SimConfig
from services.sim.objects import body_aabb, resolve, urdf_problem, write_shape
from services.sim.sensors import CableModel, NoiseBlock, TouchMap
from services.sim.tutor import Tutor, visible_mask

LED_ON_RGBA = (1.0, 1.0, 1.0, 1.0)
LED_OFF_RGBA = (0.03, 0.03, 0.03, 1.0)
TABLE_RGBA = (0.03, 0.03, 0.03, 1.0)
FLOOR_RGBA = (0.08, 0.08, 0.08, 1.0)

_POS, _VEL = operator.itemgetter(0), operator.itemgetter(1)  # of a getJointStates row
_F64 = np.dtype(np.float64)


@dataclass(slots=True)
class RobotState:
    """What the robot's own sensors say after tick `tick`."""

    tick: int
    t: float
    q: np.ndarray  # (23,)
    dq: np.ndarray  # (23,)
    wrench: np.ndarray  # (6,) raw F/T reading, palm frame
    touch: np.ndarray  # (len(TOUCH_LINKS),) uint8

    def to_msg(self) -> dict:
        return {"tick": self.tick, "t": self.t, "q": self.q, "dq": self.dq,
                "wrench": self.wrench, "touch": self.touch}


@dataclass
class SpawnedObject:
    id: int
    uid: int
    name: str
    path: Path
    handle_links: tuple[int, ...]
    rest_z: float = 0.0  # URDF base origin height as placed on the table
    bar: Bar | None = None  # the handle's bar (what the caregiver guides the hand to)


class World:
    """One simulated scene; use as a context manager or call close()."""

    def __init__(self, cfg: SimConfig | None = None, data_dir: Path | None = None) -> None:
        self.cfg = cfg or SimConfig()
        self._tmp = None if data_dir is not None else tempfile.TemporaryDirectory(
            prefix="scaffold_sim_")
        self.data_dir = Path(data_dir) if data_dir is not None else Path(self._tmp.name)
        self.tutor = Tutor()
        if self.cfg.gui and not has_display():
            raise ConfigError("gui", "pybullet's GUI needs a display (DISPLAY and "
                                     "WAYLAND_DISPLAY are unset); set sim.gui=false")
        self.physics = Physics(pb.GUI if self.cfg.gui else pb.DIRECT)
        self.seed = self.cfg.seed
        self.scene = -1  # scene resets so far: a frame's ``scene`` tells a new episode
        self.caregiver = Caregiver(CaregiverConfig())
        self.probe: VisibilityProbe | None = None
        self.reset(self.cfg.seed)

    # ---- lifecycle ------------------------------------------------------------------------
    def close(self) -> None:
        self.physics.disconnect()
        if self.probe is not None:
            self.probe.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def reset(self, seed: int | None = None) -> int:
        """Rebuild the scene: no objects, robot at HOME_Q, caregiver idle, LED off."""
        cfg, phys = self.cfg, self.physics
        self.seed = int(self.cfg.seed if seed is None else seed)
        self.scene += 1
        ss = np.random.SeedSequence(self.seed)
        ft_ss, cam_ss = ss.spawn(2)
        phys.resetSimulation()
        phys.setGravity(0, 0, -9.81)
        phys.setTimeStep(cfg.dt)
        phys.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations,
                                       deterministicOverlappingPairs=1)
        if cfg.gui:
            phys.configureDebugVisualizer(pb.COV_ENABLE_GUI, 0)
        self._build_static()
        self._build_robot()
        self.objects: dict[int, SpawnedObject] = {}
        self._next_id = 1
        self.tick = 0
        self.t = 0.0
        self._push_f = np.zeros(3)
        self._push_m = np.zeros(3)
        self._push_ticks = 0
        self.led_on = False
        self.caregiver.restart()
        self.tutor.forget()
        self.cable = CableModel(cfg.cable_force, cfg.cable_torque, cfg.cable_quad, cfg.ft_bias)
        sigma = np.array([cfg.ft_noise_force] * 3 + [cfg.ft_noise_torque] * 3)
        self._ft_noise = NoiseBlock(np.random.default_rng(ft_ss), sigma)
        self._cam_seed = int(cam_ss.generate_state(1)[0])
        self.camera = RangeCamera(phys, cfg, np.random.default_rng(cam_ss))
        if self.probe is not None:
            self.probe.close()  # its copies are of bodies gone with the old scene
        self.probe = VisibilityProbe(self.camera)
        self._label_tick = -1
        self._luts: tuple[np.ndarray, np.ndarray] | None = None
        self.state = self._read()
        return self.seed

    def _build_static(self) -> None:
        phys = self.physics
        hx = (scene.TABLE_X[1] - scene.TABLE_X[0]) / 2
        hy = (scene.TABLE_Y[1] - scene.TABLE_Y[0]) / 2
        half = [hx, hy, scene.TABLE_THICKNESS / 2]
        centre = [(scene.TABLE_X[0] + scene.TABLE_X[1]) / 2,
                  (scene.TABLE_Y[0] + scene.TABLE_Y[1]) / 2,
                  scene.TABLE_TOP_Z - scene.TABLE_THICKNESS / 2]
        self.table = phys.createMultiBody(
            0, phys.createCollisionShape(pb.GEOM_BOX, halfExtents=half),
            phys.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=TABLE_RGBA),
            basePosition=centre)
        phys.changeDynamics(self.table, -1, lateralFriction=0.6)
        fh = [3.0, 3.0, 0.01]
        self.floor = phys.createMultiBody(
            0, phys.createCollisionShape(pb.GEOM_BOX, halfExtents=fh),
            phys.createVisualShape(pb.GEOM_BOX, halfExtents=fh, rgbaColor=FLOOR_RGBA),
            basePosition=[0.5, 0.0, C.FLOOR_Z - 0.01])

    def _build_robot(self) -> None:
        cfg, phys = self.cfg, self.physics
        self.robot = phys.loadURDF(str(rm.urdf_path()), [0, 0, 0], [0, 0, 0, 1], useFixedBase=True,
                                   flags=pb.URDF_USE_INERTIA_FROM_FILE)
        joints = rm.joint_indices(phys, self.robot)
        links = rm.link_indices(phys, self.robot)
        self.q_idx = [joints[j] for j in rm.JOINTS]
        self.arm_idx = self.q_idx[: rm.N_ARM]
        self.hand_idx = self.q_idx[rm.N_ARM:]
        self.ft_idx = joints[rm.FT_JOINT]
        self.palm = links[rm.PALM_LINK]
        self.marker = links[rm.MARKER_LINK]
        self._read_idx = self.q_idx + [self.ft_idx]
        phys.enableJointForceTorqueSensor(self.robot, self.ft_idx, True)
        for name in rm.TOUCH_LINKS:
            phys.changeDynamics(self.robot, links[name], lateralFriction=cfg.friction_hand,
                                spinningFriction=cfg.spinning_friction)
        for j in self.hand_idx:
            phys.changeDynamics(self.robot, j, maxJointVelocity=cfg.hand_max_velocity)
        for j, v in zip(self.arm_idx, rm.ARM_MAX_VELOCITY, strict=True):
            phys.changeDynamics(self.robot, j, maxJointVelocity=float(v))
        arm_links = {joints[j] for j in rm.ARM_JOINTS}
        self._hand_links = {i for i in links.values() if i not in arm_links and i >= 0}
        self.touch_map = TouchMap(self.robot, {links[n]: i for i, n in enumerate(rm.TOUCH_LINKS)},
                                  phys.getNumJoints(self.robot))
        for j, v in zip(self.q_idx, rm.HOME_Q, strict=True):
            phys.resetJointState(self.robot, j, float(v), 0.0)
        # the targets as plain float lists: a tick's command work is a few list operations
        # (numpy's small-array calls cost several µs each right after a physics step)
        home = [float(v) for v in rm.HOME_Q]
        self._limits = [(float(lo), float(hi)) for lo, hi in zip(rm.LOWER, rm.UPPER, strict=True)]
        self._arm_target = home[: rm.N_ARM]  # smoothed toward the commanded arm targets
        self._arm_cmd = home[: rm.N_ARM]
        self._hand_target = home[rm.N_ARM:]
        self._q_last: list = []  # the last command's targets as given (before clipping)
        self._arm_forces = [float(f) for f in rm.ARM_MAX_FORCE]
        self._arm_gains = [cfg.arm_position_gain] * rm.N_ARM
        self._hand_force = cfg.hand_max_force
        self._hand_gains = [cfg.hand_position_gain] * rm.N_HAND
        self._send_arm()
        self._send_hand()

    # ---- control --------------------------------------------------------------------------
    def _send_arm(self) -> None:
        self.physics.setJointMotorControlArray(
            self.robot, self.arm_idx, pb.POSITION_CONTROL, targetPositions=self._arm_target,
            forces=self._arm_forces, positionGains=self._arm_gains)

    def _send_hand(self) -> None:
        self.physics.setJointMotorControlArray(
            self.robot, self.hand_idx, pb.POSITION_CONTROL, targetPositions=self._hand_target,
            forces=[self._hand_force] * rm.N_HAND, positionGains=self._hand_gains)

    def command(self, q: np.ndarray, hand_max_force: float | None = None) -> None:
        """New joint position targets (23,), clipped to the limits; arm targets are smoothed."""
        if type(q) is not np.ndarray or q.dtype is not _F64:  # the controller's is already
            q = np.asarray(q, dtype=float)
        ql = q.tolist()
        if ql == self._q_last and (hand_max_force is None or hand_max_force == self._hand_force):
            return  # what the last command set (23 finite floats, a force in range)
        if q.shape != (rm.N_JOINTS,) or not all(map(math.isfinite, ql)):
            raise BadRequest(f"expected {rm.N_JOINTS} finite joint targets", "q")
        force = self._hand_force if hand_max_force is None else float(hand_max_force)
        if not (math.isfinite(force) and 0.0 <= force <= 20.0):
            raise BadRequest("must be in [0, 20] N·m", "hand_max_force")
        # np.clip(q, LOWER, UPPER) element by element (the same values for finite q)
        c = [lo if x < lo else (hi if x > hi else x)
             for x, (lo, hi) in zip(ql, self._limits, strict=True)]
        self._q_last = ql
        self._arm_cmd = c[: rm.N_ARM]
        hand = c[rm.N_ARM:]
        if force != self._hand_force or hand != self._hand_target:
            self._hand_target = hand
            self._hand_force = force
            self._send_hand()

    def step(self, q: np.ndarray | None = None, hand_max_force: float | None = None) -> RobotState:
        """Apply a command (optional: else keep the last targets), step once, read sensors."""
        if q is not None:
            self.command(q, hand_max_force)
        phys = self.physics
        tgt = self._arm_target
        if self._arm_cmd != tgt:
            a = self.cfg.arm_smoothing
            # tgt += a (cmd - tgt), as floats
            new = [t + a * (c - t) for t, c in zip(tgt, self._arm_cmd, strict=True)]
            # a target that stops a few ulps short of the command stays there: the motors
            # already hold it, so only a changed target is sent (the same physics)
            if new != tgt:
                self._arm_target = new
                self._send_arm()
        if self._push_ticks > 0:
            pos = phys.getLinkState(self.robot, self.palm)[0]
            phys.applyExternalForce(self.robot, self.palm, self._push_f.tolist(), pos,
                                    pb.WORLD_FRAME)
            if np.any(self._push_m):
                phys.applyExternalTorque(self.robot, self.palm, self._push_m.tolist(),
                                         pb.WORLD_FRAME)
            self._push_ticks -= 1
        if self.caregiver.cfg.enabled:
            self.caregiver.step(self)
        if self.tutor.active:
            self.tutor.step(self)
        phys.stepSimulation()
        self.tick += 1
        self.t = self.tick * self.cfg.dt
        self.state = self._read()
        return self.state

    def _read(self) -> RobotState:
        phys, robot = self.physics, self.robot
        js = phys.getJointStates(robot, self._read_idx)
        n = rm.N_JOINTS
        q = np.fromiter(map(_POS, js), float, n)  # the first n rows: the F/T joint is last
        dq = np.fromiter(map(_VEL, js), float, n)
        orn = phys.getLinkState(robot, self.palm)[5]
        m = pb.getMatrixFromQuaternion(orn)  # row-major R; g = R^T (0, 0, -1) = -(row 3)
        wrench = np.array(self.cable.reading(js[n][2], -m[6], -m[7], -m[8],
                                             self._ft_noise.next_list()))
        touch = self.touch_map.read(phys.getContactPoints(bodyA=robot))
        return RobotState(self.tick, self.t, q, dq, wrench, touch)

    def palm_link_state(self) -> tuple:
        """The palm's getLinkState with velocities and refreshed link frames: where the hand
        is now (the caregiver's view; the frames a step leaves are a tick old)."""
        return self.physics.getLinkState(self.robot, self.palm, computeLinkVelocity=1,
                                         computeForwardKinematics=True)

    # ---- caregiver and LED ----------------------------------------------------------------
    def push(self, force: np.ndarray, torque: np.ndarray | None = None,
             duration_s: float = 0.5) -> dict:
        """Push the palm with a world-frame force/torque for duration_s (0 stops a push)."""
        cfg = self.cfg
        f = np.asarray(force, dtype=float).reshape(3)
        m = np.zeros(3) if torque is None else np.asarray(torque, dtype=float).reshape(3)
        if not (np.isfinite(f).all() and np.isfinite(m).all()):
            raise BadRequest("must be finite", "force")
        if not (math.isfinite(duration_s) and 0.0 <= duration_s <= cfg.push_max_duration_s):
            raise BadRequest(f"must be in [0, {cfg.push_max_duration_s}] s", "duration_s")
        clipped = False
        nf, nm = float(np.linalg.norm(f)), float(np.linalg.norm(m))
        if nf > cfg.push_max_force:
            f, clipped = f * (cfg.push_max_force / nf), True
        if nm > cfg.push_max_torque:
            m, clipped = m * (cfg.push_max_torque / nm), True
        self._push_f, self._push_m = f, m
        self._push_ticks = int(round(duration_s / cfg.dt))
        return {"applied_force": f.copy(), "applied_torque": m.copy(), "clipped": clipped,
                "ticks": self._push_ticks}

    @property
    def pushing(self) -> bool:
        return self._push_ticks > 0

    @property
    def acting(self) -> bool:
        """A simulated human or an external push is moving something: time must pass."""
        return self._push_ticks > 0 or self.tutor.active or self.caregiver.acting

    def set_led(self, on: bool) -> bool:
        self.led_on = bool(on)
        self.physics.changeVisualShape(self.robot, self.marker,
                                       rgbaColor=LED_ON_RGBA if self.led_on else LED_OFF_RGBA)
        return self.led_on

    # ---- objects --------------------------------------------------------------------------
    def spawn(self, obj: str, xy: tuple[float, float] | np.ndarray = (0.0, 0.0),
              yaw_deg: float = 0.0, shape: dict | None = None) -> dict:
        """Place an object on the table at spot + xy, yaw.

        ``obj`` is a bundled name or URDF path; with ``shape`` ({shape, size, mass?,
        lying?}) it is just a name and the URDF is generated under data_dir/objects.
        The reply says whether the object has a ``handle*`` link (``handled``, for scoring)
        and whether it stands inside the camera's view (``in_view``; a ``warning`` when not
        wholly): placing it out of view is allowed, but perception will not see it there.
        A URDF that does not load fails naming the file and why; nothing is left behind.
        """
        phys = self.physics
        if shape is not None:
            name, path = write_shape(shape, obj, self.data_dir / "objects")
        else:
            name, path = resolve(obj)
        xy = np.asarray(xy, dtype=float).reshape(2)
        if not (np.isfinite(xy).all() and math.isfinite(yaw_deg)):
            raise BadRequest("must be finite", "xy")
        x, y = np.asarray(self.cfg.object_spot) + xy
        m = 0.03
        on_x = scene.TABLE_X[0] + m <= x <= scene.TABLE_X[1] - m
        if not (on_x and scene.TABLE_Y[0] + m <= y <= scene.TABLE_Y[1] - m):
            raise Impossible(f"({x:.3f}, {y:.3f}) is off the table", "xy")
        orn = pb.getQuaternionFromEuler([0.0, 0.0, math.radians(yaw_deg)])
        try:
            uid = phys.loadURDF(str(path), [x, y, 1.0], orn, flags=pb.URDF_USE_INERTIA_FROM_FILE)
        except pb.error as exc:
            why = urdf_problem(path) or f"pybullet says {exc}"
            raise Impossible(f"cannot load {path}: {why}", "object") from exc
        try:
            rec = self._place(uid, name, path)
        except BaseException as exc:
            # a body that loaded but could not be placed must not stay in the world
            phys.removeBody(uid)
            if isinstance(exc, pb.error):
                raise Impossible(f"cannot place {path}: pybullet says {exc}", "object") from exc
            raise
        self._next_id += 1
        self.objects[rec.id] = rec
        self._luts = None
        self.caregiver.new_episode()
        out: dict = {"id": rec.id, "name": name, "path": str(path),
                     "handled": bool(rec.handle_links)}
        seen = self.view_fraction(uid)
        out["in_view"] = seen > 0.0
        where = f"{name} at ({x:.3f}, {y:.3f}) (xy offset ({xy[0]:g}, {xy[1]:g}))"
        if seen == 0.0:
            out["warning"] = (f"{where} is outside the camera's view: perception will not "
                              "see it")
        elif seen < 1.0:
            out["warning"] = (f"{where} is partly outside the camera's view: perception may "
                              "not see it")
        return out

    def _place(self, uid: int, name: str, path: Path) -> SpawnedObject:
        """Rest a loaded body on the table top; find its handle links and bar."""
        phys = self.physics
        n_links = phys.getNumJoints(uid)
        shift = body_aabb(phys, uid)[0][2] - (scene.TABLE_TOP_Z + 0.0005)
        com, corn = phys.getBasePositionAndOrientation(uid)
        phys.resetBasePositionAndOrientation(uid, [com[0], com[1], com[2] - shift], corn)
        handles = tuple(
            i for i in range(n_links)
            if phys.getJointInfo(uid, i)[12].decode().startswith("handle"))
        if phys.getBodyInfo(uid)[0].decode().startswith("handle"):
            handles = (-1, *handles)
        rest = self._origin_pose(uid)[0][2]
        return SpawnedObject(self._next_id, uid, name, path, handles, rest,
                             find_bar(phys, uid, handles) if handles else None)

    def view_fraction(self, uid: int) -> float:
        """How much of a body's bounding box the camera's frustum holds: 0 none, 1 all.

        The box's 8 corners are projected through the camera's (private) pose and pinhole
        intrinsics; the share of their image rectangle inside the image, 0 when the box is
        nearer than ``camera_near`` or farther than ``camera_far``. Occlusion is not
        considered. Evaluation and messages only: perception never reads it.
        """
        phys, cam, cfg = self.physics, self.camera, self.cfg
        lo, hi = body_aabb(phys, uid)
        corners = np.array([[a, b, c] for a in (lo[0], hi[0]) for b in (lo[1], hi[1])
                            for c in (lo[2], hi[2])])
        pose = cam.pose()
        p = (corners - pose[:3, 3]) @ pose[:3, :3]  # camera frame: R^T (x - t)
        z = p[:, 2]
        if z.max() <= cfg.camera_near or z.min() >= cfg.camera_far:
            return 0.0
        if z.min() <= cfg.camera_near:
            return 1.0  # straddles the camera's plane: too near to judge, assume seen
        k = cam.intrinsics
        u, v = k.fx * p[:, 0] / z + k.cx, k.fy * p[:, 1] / z + k.cy
        w = max(u.max() - u.min(), 1e-9)
        h = max(v.max() - v.min(), 1e-9)
        iw = min(u.max(), k.width - 0.5) - max(u.min(), -0.5)
        ih = min(v.max(), k.height - 0.5) - max(v.min(), -0.5)
        if iw <= 0 or ih <= 0:
            return 0.0
        return float(min(iw / w, 1.0) * min(ih / h, 1.0))

    def visibility(self) -> dict[int, dict]:
        """Ground truth per object id: {visible_fraction, in_view} in the current state.

        visible_fraction: the share of what the object would show the camera unoccluded
        that it shows now (other bodies, the robot's hand, the image's edges hide it).
        in_view: some of its camera-facing surface is inside the camera's frustum and
        perception's workspace box (the volume perception keeps), hidden or not.
        Evaluation only (one scene render plus one small one per object): never the robot's.
        """
        if not self.objects:
            return {}
        probe = self.probe
        mask = probe.scene_mask()
        cam = self.camera.pose()
        out = {}
        for rec in self.objects.values():
            pts = probe.alone(rec.uid, str(rec.path))
            out[rec.id] = {"visible_fraction": probe.fraction(mask, rec.uid, len(pts)),
                           "in_view": bool(len(pts)) and bool(
                               visible_mask(pts, self.cfg, cam).any())}
        return out

    def remove(self, object_id: int) -> None:
        rec = self.objects.pop(object_id, None)
        if rec is None:
            raise Impossible(f"no object {object_id}", "id")
        if self.tutor.active and self.tutor.rec is rec:
            self.tutor.stop(self)
        self.physics.removeBody(rec.uid)
        self._luts = None

    def _origin_pose(self, uid: int) -> tuple[tuple, tuple]:
        phys = self.physics
        com, corn = phys.getBasePositionAndOrientation(uid)
        lpos, lorn = phys.getDynamicsInfo(uid, -1)[3:5]
        ipos, iorn = pb.invertTransform(lpos, lorn)
        return pb.multiplyTransforms(com, corn, ipos, iorn)

    def handle_position(self, rec: SpawnedObject) -> np.ndarray | None:
        """World centre of the handle links' bounding box (None without a handle)."""
        if not rec.handle_links:
            return None
        lo, hi = body_aabb(self.physics, rec.uid, rec.handle_links)
        return (lo + hi) / 2

    def object_poses(self) -> list[dict]:
        """Ground truth: URDF base origin pose of every object (not the centre of mass)."""
        out = []
        for rec in self.objects.values():
            pos, orn = self._origin_pose(rec.uid)
            yaw = math.degrees(pb.getEulerFromQuaternion(orn)[2])
            item = {"id": rec.id, "name": rec.name, "position": np.array(pos),
                    "orientation": np.array(orn), "yaw_deg": yaw, "rest_z": rec.rest_z}
            hp = self.handle_position(rec)
            if hp is not None:
                item["handle_position"] = hp
            out.append(item)
        return out

    def lifted(self, object_id: int | None = None, min_height_m: float = 0.05) -> dict:
        """Ground truth: raised >= min_height_m above its rest AND touching only the hand."""
        if object_id is None:
            if not self.objects:
                raise Impossible("no object on the table", "id")
            object_id = next(iter(self.objects))
        rec = self.objects.get(object_id)
        if rec is None:
            raise Impossible(f"no object {object_id}", "id")
        phys = self.physics
        height = float(self._origin_pose(rec.uid)[0][2] - rec.rest_z)
        names = {self.table: "table", self.floor: "floor"}
        names.update({o.uid: o.name for o in self.objects.values()})
        touching: set[str] = set()
        for c in phys.getContactPoints(bodyA=rec.uid):
            other, link = c[2], c[4]
            if other == self.robot:
                touching.add("hand" if link in self._hand_links else f"robot:{link}")
            elif other != rec.uid:
                touching.add(names.get(other, f"body:{other}"))
        only_hand = touching <= {"hand"}
        return {"id": object_id, "lifted": bool(height >= min_height_m and only_hand
                                                and "hand" in touching),
                "lift_height_m": height, "touching": sorted(touching)}

    # ---- camera ---------------------------------------------------------------------------
    def render(self) -> dict:
        """Render one range frame now; it becomes the frame sim/gt/labels describes."""
        emitters = (self.robot + ((self.marker + 1) << 24),) if self.led_on else ()
        # the noise is a function of the seed and the tick, not of how many frames were
        # rendered before: an extra look (a capture, a re-rendered held frame) shifts nothing
        self.camera.rng = np.random.default_rng([self._cam_seed, self.tick])
        rng, amp = self.camera.render(emitters)
        k = self.camera.intrinsics
        self._label_tick = self.tick
        return {"tick": self.tick, "t": self.t, "scene": self.scene, "range": rng,
                "amplitude": amp,
                "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}

    def labels(self) -> dict:
        """Per-pixel object id (-1 none) and handle flag of the last rendered frame."""
        if self._luts is None:
            self._luts = self._build_luts()
        obj, handle = self.camera.labels(*self._luts)
        return {"tick": self._label_tick, "object": obj, "handle": handle}

    def _build_luts(self) -> tuple[np.ndarray, np.ndarray]:
        phys = self.physics
        n_bodies = max([phys.getBodyUniqueId(i)
                        for i in range(phys.getNumBodies())] + [0]) + 1
        max_links = max([phys.getNumJoints(r.uid)
                         for r in self.objects.values()] + [0]) + 1
        obj = np.full(n_bodies, -1, dtype=np.int32)
        handle = np.zeros((n_bodies, max_links), dtype=np.uint8)
        for rec in self.objects.values():
            obj[rec.uid] = rec.id
            for link in rec.handle_links:
                handle[rec.uid, link + 1] = 1
        return handle, obj

    # ---- introspection --------------------------------------------------------------------
    def palm_pose(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.physics.getLinkState(self.robot, self.palm, computeForwardKinematics=True)
        return np.array(s[4]), np.array(s[5])

    def marker_position(self) -> np.ndarray:
        s = self.physics.getLinkState(self.robot, self.marker, computeForwardKinematics=True)
        return np.array(s[4])
