"""An SR-4000-like time-of-flight range camera rendered with pybullet's TinyRenderer.

Output per frame: radial range in metres (0 = no return) with seeded Gaussian noise that
grows on dark surfaces (sigma = range_noise * clip(sqrt(amplitude_ref / amplitude), 1, 5)),
and a uint16 amplitude channel = gain * surface brightness / range^2, so black surfaces
(table, robot) read low. Intrinsics follow the pinhole convention (x right, y down, z
forward; pixel centres at integer coordinates): u = fx * x / z + cx.
The segmentation of the last render is kept for ground-truth labels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from services.common.geometry import look_at
from services.common.physics import Physics
from services.sim.config import SimConfig

_SEG_MASK = (1 << 24) - 1


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


class RangeCamera:
    """Renders range + amplitude from a fixed pose; the pose never leaves the sim."""

    def __init__(self, physics: Physics, cfg: SimConfig, rng: np.random.Generator) -> None:
        self.physics = physics
        self.cfg = cfg
        self.rng = rng
        w, h = cfg.camera_width, cfg.camera_height
        th = math.tan(math.radians(cfg.camera_hfov_deg) / 2)
        tv = math.tan(math.radians(cfg.camera_vfov_deg) / 2)
        # TinyRenderer's rows sit half a pixel lower than OpenGL's convention: cy = h/2 - 1
        # (measured against ray casts, tests/unit/test_sim_camera.py)
        self.intrinsics = Intrinsics(w / (2 * th), h / (2 * tv), w / 2 - 0.5, h / 2 - 1.0, w, h)
        self._view = physics.computeViewMatrix(cfg.camera_eye, cfg.camera_target, (0.0, 0.0, 1.0))
        self._proj = physics.computeProjectionMatrixFOV(cfg.camera_vfov_deg, th / tv,
                                                        cfg.camera_near, cfg.camera_far)
        k = self.intrinsics
        u = (np.arange(w) - k.cx) / k.fx
        v = (np.arange(h) - k.cy) / k.fy
        self._ray = np.sqrt(1.0 + u[None, :] ** 2 + v[:, None] ** 2).astype(np.float32)
        self.seg: np.ndarray = np.full((h, w), -1, dtype=np.int32)
        self.renderer = pb.ER_TINY_RENDERER

    def pose(self) -> np.ndarray:
        """4x4 camera-to-world transform (optical frame: x right, y down, z forward).

        Private to sim (tests and evaluation only): perception must calibrate.
        """
        return look_at(self.cfg.camera_eye, self.cfg.camera_target)

    def render(self, emitters: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
        """One frame: (range f32[H,W] metres, amplitude u16[H,W]); keeps the segmentation.

        ``emitters`` are segmentation codes (uid + (link + 1) << 24) of active IR emitters,
        such as the calibration LED: they saturate the amplitude as an LED does a ToF pixel.
        """
        cfg, k = self.cfg, self.intrinsics
        _, _, rgb, depth, seg = self.physics.getCameraImage(
            k.width, k.height, self._view, self._proj, shadow=0,
            lightDirection=(0.3, -0.4, 1.0), lightAmbientCoeff=0.6, lightDiffuseCoeff=0.4,
            lightSpecularCoeff=0.0,
            flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            renderer=self.renderer)
        rgb = np.asarray(rgb, dtype=np.uint8).reshape(k.height, k.width, 4)
        depth = np.asarray(depth, dtype=np.float32).reshape(k.height, k.width)
        self.seg = np.asarray(seg, dtype=np.int32).reshape(k.height, k.width)
        near, far = cfg.camera_near, cfg.camera_far
        hit = depth < 0.99999
        z = far * near / (far - (far - near) * depth)
        rng = (z * self._ray).astype(np.float32)
        bright = (rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114) / 255.0
        r2 = np.maximum(rng, 0.1) ** 2
        amp = cfg.amplitude_gain * bright / r2
        amp += self.rng.standard_normal(amp.shape) * cfg.amplitude_noise
        amp = np.clip(amp, 1.0, 65535.0)
        for code in emitters:
            amp[self.seg == code] = 65535.0
        sigma = cfg.range_noise_m * np.clip(np.sqrt(cfg.amplitude_ref / amp), 1.0, 5.0)
        rng += (self.rng.standard_normal(rng.shape) * sigma).astype(np.float32)
        np.maximum(rng, 0.0, out=rng)
        rng[~hit] = 0.0
        amp[~hit] = 0.0
        return rng, amp.astype(np.uint16)

    def labels(self, handle_lut: np.ndarray,
               object_lut: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel object id (-1 none) and handle flag of the last render.

        object_lut[uid] = object id or -1; handle_lut[uid, link + 1] = 1 on handle links.
        """
        seg = self.seg
        valid = seg >= 0
        uid = np.where(valid, seg & _SEG_MASK, 0)
        link = np.where(valid, (seg >> 24) - 1, -1)
        uid = np.minimum(uid, len(object_lut) - 1)
        obj = np.where(valid, object_lut[uid], -1).astype(np.int32)
        lcol = np.clip(link + 1, 0, handle_lut.shape[1] - 1)
        handle = (valid & (handle_lut[uid, lcol] > 0)).astype(np.uint8)
        return obj, handle


class VisibilityProbe:
    """Ground truth of how much of an object the range camera sees (evaluation only).

    The scene is rendered once (segmentation only) from the camera's pose; each object is
    also rendered alone, at the same pose, in a private pybullet client, through a window
    of the same image plane at the same pixel pitch around the object's projected bounding
    box (an off-axis frustum, so it may reach past the image's edges, up to ``margin``
    times the field of view). The share of the lone render's pixels the scene render shows
    is the object's visible fraction: other bodies and the image's edges lower it; the
    object's own back, which no camera could see, does not. ``supersample`` renders both
    finer, for small objects' sake. The lone pixels, back-projected, are the object's
    camera-facing surface, which tells whether any of it lies in a volume (in_view).
    """

    def __init__(self, camera: RangeCamera, supersample: int = 2, margin: float = 3.0) -> None:
        if supersample < 1 or margin < 1.0:
            raise ValueError("supersample and margin must be >= 1")
        self.camera = camera
        cfg, k = camera.cfg, camera.intrinsics
        self.size = (k.width * supersample, k.height * supersample)
        self.th = math.tan(math.radians(cfg.camera_hfov_deg) / 2)
        self.tv = math.tan(math.radians(cfg.camera_vfov_deg) / 2)
        self.pitch = (2 * self.th / self.size[0], 2 * self.tv / self.size[1])  # per pixel
        self.margin = float(margin)
        self.physics: Physics | None = None  # the private client, opened on first use
        self._bodies: dict[int, tuple[str, int]] = {}  # scene uid -> (URDF path, lone uid)

    def close(self) -> None:
        if self.physics is not None:
            self.physics.disconnect()
            self.physics = None
        self._bodies = {}

    def scene_mask(self) -> np.ndarray:
        """Body uid per pixel (-1 none) of the whole scene, at the probe's resolution."""
        w, h = self.size
        cam = self.camera
        seg = cam.physics.getCameraImage(w, h, cam._view, cam._proj, shadow=0,
                                         renderer=cam.renderer)[4]
        return np.asarray(seg, dtype=np.int32).reshape(h, w)

    def alone(self, uid: int, path: str) -> np.ndarray:
        """World points (N,3) of the object's camera-facing surface, one per lone pixel."""
        lone = self._mirror(uid, path)
        cfg, phys = self.camera.cfg, self.physics
        pose = self.camera.pose()
        lo, hi = phys.getAABB(lone, -1)
        for j in range(phys.getNumJoints(lone)):
            a, b = phys.getAABB(lone, j)
            lo, hi = np.minimum(lo, a), np.maximum(hi, b)
        corners = np.array(np.meshgrid(*zip(lo, hi, strict=True))).reshape(3, -1).T
        pc = (corners - pose[:3, 3]) @ pose[:3, :3]
        z = pc[:, 2]
        if z.max() <= cfg.camera_near or z.min() >= cfg.camera_far:
            return np.zeros((0, 3))
        lim = np.array([self.margin * self.th, self.margin * self.tv])
        if z.min() <= cfg.camera_near:
            box = np.stack([-lim, lim])  # straddles the camera's plane: the whole margin
        else:
            xy = pc[:, :2] / z[:, None]
            box = np.clip(np.stack([xy.min(axis=0), xy.max(axis=0)]), -lim, lim)
        px = np.asarray(self.pitch)
        # the window's edges on the scene image's pixel grid: both sample the same points
        first = np.floor(box[0] / px) - 1
        n = (np.ceil(box[1] / px) + 1 - first).astype(int)
        if (n <= 0).any():
            return np.zeros((0, 3))
        x0, y0 = first * px
        x1, y1 = x0 + n[0] * px[0], y0 + n[1] * px[1]
        near = cfg.camera_near
        # OpenGL's frustum has y up, the optical frame y down
        proj = phys.computeProjectionMatrix(x0 * near, x1 * near, -y1 * near, -y0 * near, near,
                                            cfg.camera_far)
        _, _, _, depth, seg = phys.getCameraImage(int(n[0]), int(n[1]), self.camera._view, proj,
                                                  shadow=0, renderer=self.camera.renderer)
        seg = np.asarray(seg, dtype=np.int32).reshape(n[1], n[0])
        hit = seg == lone
        d = np.asarray(depth, dtype=np.float64).reshape(n[1], n[0])[hit]
        zc = cfg.camera_far * near / (cfg.camera_far - (cfg.camera_far - near) * d)
        rows, cols = np.nonzero(hit)
        rays = np.stack([x0 + (cols + 0.5) * px[0], y0 + (rows + 0.5) * px[1],
                         np.ones(len(cols))], axis=1)
        return (rays * zc[:, None]) @ pose[:3, :3].T + pose[:3, 3]

    def _mirror(self, uid: int, path: str) -> int:
        """The lone copy of a scene body, posed as it is now (base and movable joints)."""
        if self.physics is None:
            self.physics = Physics(pb.DIRECT)
        known = self._bodies.get(uid)
        if known is None or known[0] != path:
            if known is not None:
                self.physics.removeBody(known[1])
            lone = self.physics.loadURDF(path, flags=pb.URDF_USE_INERTIA_FROM_FILE)
            known = self._bodies[uid] = (path, lone)
        lone, src, phys = known[1], self.camera.physics, self.physics
        pos, orn = src.getBasePositionAndOrientation(uid)
        phys.resetBasePositionAndOrientation(lone, pos, orn)
        for j in range(src.getNumJoints(uid)):
            if src.getJointInfo(uid, j)[2] != pb.JOINT_FIXED:
                q = src.getJointState(uid, j)[0]
                phys.resetJointState(lone, j, q)
        return lone

    def fraction(self, mask: np.ndarray, uid: int, n_alone: int) -> float:
        """Visible share: the scene mask's pixels of uid against the lone render's count."""
        if n_alone == 0:
            return 0.0
        # both images sample the same image plane at the same pitch: counts compare as they are
        return float(min(1.0, np.count_nonzero(mask == uid) / n_alone))
