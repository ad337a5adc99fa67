"""Bus messages -> Foxglove channels, for a recording (MCAP) and the live view (WebSocket).

One ``Bridge`` turns what the stack publishes into the messages robotics viewers draw:
the range and amplitude images (``foxglove.RawImage``, 32FC1 metres and 16UC1) with the
camera's intrinsics, the perceived objects (``SceneUpdate`` boxes with their ids), the
classified voxels (``PointCloud`` coloured by handle score, class in a field), the robot's
links (``FrameTransforms`` from the joint states through the robot's own URDF, and its
shape once as a frame-locked ``SceneUpdate``), service logs and the tree's status changes
(``Log``), and every bus message as well on a JSON channel ``/bus/<service>/<path>`` with
its declared schema (``records.py``), which is what ``scaffold replay`` reads back.

The camera is placed where the robot believes it is: the calibration perception holds,
never the simulator's pose. Time is sim time, continued across scene resets (the sim's
clock restarts at 0 with each reset; the recording's does not go back).
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from typing import Any

import foxglove
import numpy as np
from foxglove import channels as fch
from foxglove import messages as fm
from scipy.spatial.transform import Rotation

from services.common.bus import ROOT
from services.contracts.keys import KeyDoc, all_keys
from services.recorder.records import json_schema, to_record
from services.recorder.robot import RobotShape

BASE_FRAME = "base"  # the robot frame perception reports in
CAMERA_FRAME = "camera"  # optical: x right, y down, z forward (as perception's rays)
IMAGE_TAG = "$image"  # a bus record's field held by the RawImage channel it names
IMAGE_FIELDS = {"sim/camera/range": {"range": "/camera/range", "amplitude": "/camera/amplitude"}}
LEVELS = {"DEBUG": fm.LogLevel.Debug, "INFO": fm.LogLevel.Info, "WARNING": fm.LogLevel.Warning,
          "ERROR": fm.LogLevel.Error, "CRITICAL": fm.LogLevel.Fatal}


def _stamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _v3(v: Any) -> fm.Vector3:
    return fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _quat(q: Any) -> fm.Quaternion:
    return fm.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def matrix_pose(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 4x4 rigid transform as (translation, quaternion x y z w)."""
    m = np.asarray(matrix, dtype=np.float64)
    return m[:3, 3].copy(), Rotation.from_matrix(m[:3, :3]).as_quat()


def transform_message(parent: str, child: str, pose: tuple[Any, Any], ns: int
                      ) -> fm.FrameTransform:
    return fm.FrameTransform(timestamp=_stamp(ns), parent_frame_id=parent, child_frame_id=child,
                             translation=_v3(pose[0]), rotation=_quat(pose[1]))


class SimClock:
    """Sim time in ns, continued across resets: a drop of the sim's ``t`` starts a new
    episode whose time is added after the last one's."""

    def __init__(self) -> None:
        self.offset = 0.0
        self.last = 0.0

    def advance(self, t: float) -> int:
        """From the clock's owner (sim/robot/state): may start a new episode."""
        if t + 1e-9 < self.last:
            self.offset += self.last
        self.last = t
        return self.ns(t)

    def ns(self, t: float | None = None) -> int:
        return int(round((self.offset + (self.last if t is None else t)) * 1e9))


def perception_calibration(bus: Any) -> np.ndarray | None:
    """The camera -> robot transform perception holds (None before a calibration, or with
    no perception up): where the viewers draw the camera."""
    from services.common.errors import BusTimeout, RemoteError

    try:
        reply = bus.request("perception", "calibration", {}, timeout=0.5)
    except (BusTimeout, RemoteError):
        return None
    tf = reply.get("transform") if reply.get("calibrated") else None
    return None if tf is None else np.asarray(tf, dtype=np.float64)


def image_message(img: np.ndarray, encoding: str, stamp: fm.Timestamp) -> fm.RawImage:
    """32FC1 (range, m) or 16UC1 (amplitude), little-endian rows."""
    h, w = img.shape
    dtype, size = ("<f4", 4) if encoding == "32FC1" else ("<u2", 2)
    return fm.RawImage(timestamp=stamp, frame_id=CAMERA_FRAME, width=w, height=h,
                       encoding=encoding, step=size * w,
                       data=np.ascontiguousarray(img, dtype).tobytes())


class SampleQueue:
    """Samples from zenoh's threads to one consumer, bounded: when full, the newest are
    dropped and counted (memory stays bounded however far the consumer falls behind)."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.items: collections.deque[tuple[str, Any]] = collections.deque()
        self.dropped = 0
        self.ready = threading.Event()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self.items)

    def put(self, obj: Any, key: str) -> None:
        with self._lock:
            if len(self.items) >= self.limit:
                self.dropped += 1
                return
            self.items.append((key, obj))
        self.ready.set()

    def drain(self, handle: Callable[[str, Any], None], limit: int) -> int:
        """Hand up to ``limit`` queued samples to ``handle`` (key, obj), oldest first."""
        n = 0
        while n < limit:
            with self._lock:
                if not self.items:
                    self.ready.clear()
                    break
                key, obj = self.items.popleft()
            handle(key, obj)
            n += 1
        return n


def _declared() -> dict[str, KeyDoc]:
    return {f"{k.service}/{k.path}": k for k in all_keys() if k.kind == "pub"}


class Bridge:
    """Translates one namespace's publications into channels of a foxglove ``Context``.

    ``calibration()`` returns perception's camera -> robot transform (4x4) or None; it is
    asked on the first camera frame and again every ``calibration_every_s`` of sim time.
    """

    def __init__(self, ns: str, context: foxglove.Context, *, tf_hz: float = 30.0,
                 calibration: Callable[[], np.ndarray | None] | None = None,
                 calibration_every_s: float = 5.0, camera_hz: float = 0.0) -> None:
        self.ns = ns
        self.prefix = f"{ROOT}/{ns}/"
        self.ctx = context
        self.clock = SimClock()
        self.tf_period = 1.0 / tf_hz if tf_hz > 0 else float("inf")
        # the range images are most of a recording's bytes: a rate cap thins them
        self.camera_period = 1.0 / camera_hz if camera_hz > 0 else 0.0
        self._next_camera = -1.0
        self.skipped_frames = 0
        self._next_tf = -1.0
        self._calibration = calibration
        self._cal_every = calibration_every_s
        self._next_cal = -1.0
        self.camera_pose: tuple[np.ndarray, np.ndarray] | None = None
        self.declared = _declared()
        self._json: dict[str, foxglove.Channel] = {}
        self.counts: dict[str, int] = {}
        c = context
        self.range_ch = fch.RawImageChannel("/camera/range", context=c)
        self.amp_ch = fch.RawImageChannel("/camera/amplitude", context=c)
        self.cal_ch = fch.CameraCalibrationChannel("/camera/calibration", context=c)
        self.objects_ch = fch.SceneUpdateChannel("/perception/objects", context=c)
        self.voxels_ch = fch.PointCloudChannel("/affordance/voxels", context=c)
        self.tf_ch = fch.FrameTransformsChannel("/tf", context=c)
        self.model_ch = fch.SceneUpdateChannel("/robot/model", context=c)
        self.log_ch = fch.LogChannel("/log", context=c)
        self.robot: RobotShape | None = None
        self._model_sent = False
        self._handlers: dict[str, Callable[[dict, int], None]] = {
            "sim/robot/state": self._robot_state,
            "sim/camera/range": self._camera,
            "perception/objects": self._objects,
            "affordance/classified": self._voxels,
        }

    # ---- entry ---------------------------------------------------------------------------
    def handle(self, key: str, obj: Any) -> None:
        """One decoded sample published on ``key`` (a full zenoh key of this namespace)."""
        if not key.startswith(self.prefix):
            return
        rel = key[len(self.prefix):]
        if rel.startswith("alive/"):
            return
        t = obj.get("t") if isinstance(obj, dict) else None
        if rel == "sim/robot/state" and isinstance(t, (int, float)):
            ns = self.clock.advance(float(t))
        else:
            ns = self.clock.ns(float(t) if isinstance(t, (int, float)) else None)
        if rel == "sim/camera/range" and self.camera_period > 0:
            sim_t = ns / 1e9
            if sim_t < self._next_camera:
                self.skipped_frames += 1
                return
            self._next_camera = sim_t + self.camera_period
        handler = self._handlers.get(rel)
        if handler is not None and isinstance(obj, dict):
            handler(obj, ns)  # before the record: replay finds a frame's images first
        elif rel.endswith("/log") and isinstance(obj, dict):
            self.log(str(obj.get("message", "")), str(obj.get("logger", rel[: -len("/log")])),
                     str(obj.get("level", "INFO")), ns)
        elif rel == "orchestrator/status" and isinstance(obj, dict):
            status = str(obj.get("status", ""))
            msg = f"{obj.get('node')}: {status}"
            if obj.get("message"):
                msg += f" -- {obj['message']}"
            self.log(msg, f"tree/{obj.get('tree')}",
                     "WARNING" if status == "FAILURE" else "INFO", ns)
        self._record(rel, obj, ns)

    def log(self, message: str, name: str, level: str = "INFO", ns: int | None = None) -> None:
        ns = self.clock.ns() if ns is None else ns
        self.log_ch.log(fm.Log(timestamp=_stamp(ns), level=LEVELS.get(level, fm.LogLevel.Info),
                               message=message, name=name), log_time=ns)

    # ---- every message, as JSON ----------------------------------------------------------
    def _record(self, rel: str, obj: Any, ns: int) -> None:
        ch = self._json.get(rel)
        if ch is None:
            doc = self.declared.get(rel)
            schema = (doc.schema_out or doc.schema_in) if doc is not None else None
            ch = foxglove.Channel(f"/bus/{rel}", schema=json_schema(schema, f"scaffold.{rel}"),
                                  context=self.ctx, metadata={"key": rel})
            self._json[rel] = ch
        self.counts[rel] = self.counts.get(rel, 0) + 1
        if rel in IMAGE_FIELDS and isinstance(obj, dict):
            # the images are on their RawImage channels, bytes exact: refer to them
            obj = {k: ({IMAGE_TAG: IMAGE_FIELDS[rel][k]} if k in IMAGE_FIELDS[rel] else v)
                   for k, v in obj.items()}
        ch.log(to_record(obj) if isinstance(obj, dict) else {"value": to_record(obj)},
               log_time=ns)

    # ---- typed views -----------------------------------------------------------------------
    def _robot_state(self, msg: dict, ns: int) -> None:
        t = float(msg.get("t", 0.0))
        sim_t = self.clock.offset + t
        if sim_t < self._next_tf:
            return
        self._next_tf = sim_t + self.tf_period
        q = np.asarray(msg.get("q"), dtype=np.float64)
        if q.shape != (23,):
            return
        if self.robot is None:
            self.robot = RobotShape()
        tfs = [transform_message(BASE_FRAME, name, m, ns)
               for name, m in self.robot.link_poses(q).items()]
        if self.camera_pose is not None:
            tfs.append(transform_message(BASE_FRAME, CAMERA_FRAME, self.camera_pose, ns))
        self.tf_ch.log(fm.FrameTransforms(transforms=tfs), log_time=ns)
        if not self._model_sent:
            self.model_ch.log(self.robot.scene_update(_stamp(ns)), log_time=ns)
            self._model_sent = True

    def _camera(self, msg: dict, ns: int) -> None:
        sim_t = self.clock.offset + float(msg.get("t", 0.0))
        if self._calibration is not None and sim_t >= self._next_cal:
            self._next_cal = sim_t + self._cal_every
            tf = self._calibration()
            if tf is not None:
                self.camera_pose = matrix_pose(tf)
        rng = msg.get("range")
        amp = msg.get("amplitude")
        stamp = _stamp(ns)
        if isinstance(rng, np.ndarray) and rng.ndim == 2:
            h, w = rng.shape
            self.range_ch.log(image_message(rng, "32FC1", stamp), log_time=ns)
            fx, fy = float(msg.get("fx", 1.0)), float(msg.get("fy", 1.0))
            cx, cy = float(msg.get("cx", 0.0)), float(msg.get("cy", 0.0))
            self.cal_ch.log(fm.CameraCalibration(
                timestamp=stamp, frame_id=CAMERA_FRAME, width=w, height=h,
                distortion_model="plumb_bob", D=[0.0] * 5,
                K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
                R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]), log_time=ns)
        if isinstance(amp, np.ndarray) and amp.ndim == 2:
            self.amp_ch.log(image_message(amp, "16UC1", stamp), log_time=ns)

    def _objects(self, msg: dict, ns: int) -> None:
        frame = BASE_FRAME if msg.get("frame") == "robot" else CAMERA_FRAME
        stamp = _stamp(ns)
        entities = []
        for o in msg.get("objects", []):
            c = np.asarray(o.get("center"), dtype=np.float64)
            e = np.asarray(o.get("extent"), dtype=np.float64)
            if c.shape != (3,) or e.shape != (3,):
                continue
            seen = bool(o.get("visible", True))
            colour = fm.Color(r=0.1, g=0.6, b=1.0, a=0.35) if seen else \
                fm.Color(r=0.6, g=0.6, b=0.6, a=0.2)
            pose = fm.Pose(position=_v3(c), orientation=fm.Quaternion(w=1.0))
            label = fm.Pose(position=_v3(c + np.array([0.0, 0.0, e[2] / 2 + 0.02])),
                            orientation=fm.Quaternion(w=1.0))
            oid = str(o.get("id"))
            entities.append(fm.SceneEntity(
                timestamp=stamp, frame_id=frame, id=f"object-{oid}",
                cubes=[fm.CubePrimitive(pose=pose, size=_v3(e), color=colour)],
                texts=[fm.TextPrimitive(pose=label, billboard=True, font_size=14.0,
                                        scale_invariant=True, text=f"#{oid}",
                                        color=fm.Color(r=1.0, g=1.0, b=1.0, a=1.0))]))
        self.objects_ch.log(fm.SceneUpdate(
            deletions=[fm.SceneEntityDeletion(timestamp=stamp,
                                              type=fm.SceneEntityDeletionType.All)],
            entities=entities), log_time=ns)

    def _voxels(self, msg: dict, ns: int) -> None:
        vox = np.asarray(msg.get("voxels"), dtype=np.float32)
        if vox.ndim != 2 or vox.shape[1] != 3:
            return
        n = len(vox)
        score = np.asarray(msg.get("score", np.zeros(n)), dtype=np.float64)
        handle = np.asarray(msg.get("handle", np.zeros(n)), dtype=np.uint8)
        if score.shape != (n,) or handle.shape != (n,):
            return
        self.voxels_ch.log(voxel_cloud(vox, score, handle, _stamp(ns)), log_time=ns)


def voxel_cloud(vox: np.ndarray, score: np.ndarray, handle: np.ndarray,
                stamp: fm.Timestamp) -> fm.PointCloud:
    """x, y, z, the handle score (finite: infinities clipped to +-1) and the class as
    fields, plus an rgba the 3D panel shows as is: handle voxels red-yellow by score,
    body voxels grey."""
    n = len(vox)
    rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("score", "<f4"),
                             ("handle", "u1"), ("r", "u1"), ("g", "u1"), ("b", "u1"),
                             ("a", "u1")])
    rec["x"], rec["y"], rec["z"] = vox[:, 0], vox[:, 1], vox[:, 2]
    s = np.clip(np.nan_to_num(score, nan=0.0, posinf=1.0, neginf=-1.0), -1.0, 1.0)
    rec["score"] = s
    rec["handle"] = handle
    hot = handle.astype(bool)
    w = (np.clip(-s, 0.0, 1.0) * 255).astype(np.uint8)  # lower score: more handle-like
    rec["r"] = np.where(hot, 255, 150)
    rec["g"] = np.where(hot, 255 - w, 150)
    rec["b"] = np.where(hot, 0, 150)
    rec["a"] = 255
    T = fm.PackedElementFieldNumericType
    fields = [fm.PackedElementField(name=nm, offset=off, type=tp) for nm, off, tp in (
        ("x", 0, T.Float32), ("y", 4, T.Float32), ("z", 8, T.Float32), ("score", 12, T.Float32),
        ("handle", 16, T.Uint8), ("red", 17, T.Uint8), ("green", 18, T.Uint8),
        ("blue", 19, T.Uint8), ("alpha", 20, T.Uint8))]
    return fm.PointCloud(timestamp=stamp, frame_id=BASE_FRAME,
                         pose=fm.Pose(position=fm.Vector3(), orientation=fm.Quaternion(w=1.0)),
                         point_stride=rec.dtype.itemsize, fields=fields, data=rec.tobytes())
