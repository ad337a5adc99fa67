"""The range camera: intrinsics, range vs ray casts, amplitude, noise, ground-truth labels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.common import robot_model as rm
from services.sim.config import SimConfig
from services.sim.world import World

HOME = np.array(rm.HOME_Q)


def _facing_camera_yaw(cfg: SimConfig) -> float:
    """Yaw that points the mug's handle (+x of the object) at the camera."""
    dx = cfg.camera_eye[0] - cfg.object_spot[0]
    dy = cfg.camera_eye[1] - cfg.object_spot[1]
    return math.degrees(math.atan2(dy, dx))


@pytest.fixture(scope="module")
def exact():
    """A noiseless camera, mug with its handle toward the camera, box beside it."""
    cfg = SimConfig(range_noise_m=0.0, amplitude_noise=0.0, camera_rate_hz=0.0)
    with World(cfg) as w:
        w.spawn("mug", yaw_deg=_facing_camera_yaw(cfg))
        w.spawn("box", xy=(-0.05, -0.2))
        for _ in range(60):
            w.step(HOME)
        yield w


def test_intrinsics_match_the_sr4000_field_of_view(exact):
    f = exact.render()
    assert f["range"].shape == (144, 176) and f["range"].dtype == np.float32
    assert f["amplitude"].shape == (144, 176) and f["amplitude"].dtype == np.uint16
    hfov = 2 * math.degrees(math.atan(88 / f["fx"]))
    vfov = 2 * math.degrees(math.atan(72 / f["fy"]))
    assert hfov == pytest.approx(43.6, abs=0.05) and vfov == pytest.approx(34.6, abs=0.05)
    assert (f["cx"], f["cy"]) == (87.5, 71.0)


def test_range_matches_ray_casts(exact):
    f = exact.render()
    pose = exact.camera.pose()
    v, u = np.mgrid[2:144:6, 2:176:6]
    d_cam = np.stack([(u - f["cx"]) / f["fx"], (v - f["cy"]) / f["fy"], np.ones(u.shape)], -1)
    d_cam /= np.linalg.norm(d_cam, axis=-1, keepdims=True)
    d_world = d_cam.reshape(-1, 3) @ pose[:3, :3].T
    eye = pose[:3, 3]
    far = 4.0
    hits = exact.physics.rayTestBatch([eye.tolist()] * len(d_world), (eye + far * d_world).tolist())
    ray = np.array([h[2] * far if h[0] >= 0 else 0.0 for h in hits])
    img = f["range"][v, u].ravel()
    both = (ray > 0) & (img > 0)
    assert both.mean() > 0.8
    err = np.abs(img[both] - ray[both])
    # silhouette pixels may see the other surface; the rest agree to the millimetre
    assert np.median(err) < 0.002 and np.percentile(err, 90) < 0.005


def test_noise_is_about_a_centimetre_on_bright_surfaces():
    cfg = SimConfig(camera_rate_hz=0.0)
    with World(cfg) as w:
        w.spawn("cylinder", xy=(0.0, 0.0))
        for _ in range(240):  # settled: the next tick's frame differs by its noise only
            w.step(HOME)
        a = w.render()
        again = w.render()
        w.step(HOME)
        b = w.render()
        obj = w.labels()["object"] == 1
        # the noise is the seed's and the tick's: a second look at one tick is the same
        assert np.array_equal(a["range"], again["range"])
        diff = (a["range"] - b["range"])[obj]
        assert obj.sum() > 100
        assert 0.008 < diff.std() / math.sqrt(2) < 0.02
        # dark surfaces (the table) are noisier, as on the SR-4000
        dark = (w.labels()["object"] < 0) & (a["range"] > 0) & (b["range"] > 0)
        assert (a["range"] - b["range"])[dark].std() > diff.std()


def test_black_surfaces_read_low_amplitude(exact):
    f = exact.render()
    lab = exact.labels()["object"]
    amp = f["amplitude"].astype(float)
    background = (lab < 0) & (f["range"] > 0)
    assert np.median(amp[lab == 1]) > 5 * np.median(amp[background])
    assert np.median(amp[lab == 2]) > 5 * np.median(amp[background])
    assert np.all(f["amplitude"][f["range"] == 0] == 0)


def test_labels_mark_the_mug_handle(exact):
    exact.render()
    lab = exact.labels()
    assert lab["tick"] == exact.tick
    obj, handle = lab["object"], lab["handle"]
    assert obj.dtype == np.int32 and handle.dtype == np.uint8
    assert set(np.unique(obj)) == {-1, 1, 2}
    assert handle.sum() > 30
    assert np.all(obj[handle == 1] == 1)  # handle pixels belong to the mug
    assert (obj == 1).sum() > 3 * handle.sum()


def test_handle_hidden_when_facing_away():
    cfg = SimConfig(range_noise_m=0.0, camera_rate_hz=0.0)
    with World(cfg) as w:
        w.spawn("mug", yaw_deg=_facing_camera_yaw(cfg) + 180.0)
        w.step(HOME)
        w.render()
        lab = w.labels()
        assert lab["handle"].sum() < 20 and (lab["object"] == 1).sum() > 300


def test_led_switches_marker_brightness(exact):
    links = rm.link_indices(exact.physics, exact.robot)
    exact.set_led(False)
    off = exact.render()["amplitude"].astype(float)
    seg = exact.camera.seg
    marker = (seg >= 0) & ((seg & 0xFFFFFF) == exact.robot) & ((seg >> 24) - 1 == links["marker"])
    exact.set_led(True)
    on = exact.render()["amplitude"].astype(float)
    exact.set_led(False)
    assert marker.sum() >= 2
    assert on[marker].mean() > 10 * off[marker].mean()
