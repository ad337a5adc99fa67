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

    def __init__(self, client: int, cfg: SimConfig, rng: np.random.Generator) -> None:
        self.client = client
        self.cfg = cfg
        self.rng = rng
        w, h = cfg.camera_width, cfg.camera_height
        th = math.tan(math.radians(cfg.camera_hfov_deg) / 2)
        tv = math.tan(math.radians(cfg.camera_vfov_deg) / 2)
        # TinyRenderer's rows sit half a pixel lower than OpenGL's convention: cy = h/2 - 1
        # (measured against ray casts, tests/unit/test_sim_camera.py)
        self.intrinsics = Intrinsics(w / (2 * th), h / (2 * tv), w / 2 - 0.5, h / 2 - 1.0, w, h)
        self._view = pb.computeViewMatrix(cfg.camera_eye, cfg.camera_target, (0.0, 0.0, 1.0),
                                          physicsClientId=client)
        self._proj = pb.computeProjectionMatrixFOV(cfg.camera_vfov_deg, th / tv, cfg.camera_near,
                                                   cfg.camera_far, physicsClientId=client)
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
        _, _, rgb, depth, seg = pb.getCameraImage(
            k.width, k.height, self._view, self._proj, shadow=0,
            lightDirection=(0.3, -0.4, 1.0), lightAmbientCoeff=0.6, lightDiffuseCoeff=0.4,
            lightSpecularCoeff=0.0,
            flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
            renderer=self.renderer, physicsClientId=self.client)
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
