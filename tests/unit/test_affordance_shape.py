"""The shape detector: its local-geometry features and its transfer from mugs to other kinds."""

from __future__ import annotations

import numpy as np
import pytest

from services.affordance import detector as det
from services.affordance import shape
from services.affordance import synthetic as sy

F = {name: k for k, name in enumerate(shape.FEATURES)}


def _grid(points: np.ndarray) -> np.ndarray:
    return (np.unique(np.floor(points / 0.01).astype(np.int64), axis=0) + 0.5) * 0.01


def ring_and_wall() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A cylinder wall (r 5.5 cm) and a ring-shaped handle bar 3 cm off it; voxels, labels."""
    th = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    z = np.linspace(0.0, 0.12, 13)
    wall = np.c_[np.repeat(0.055 * np.cos(th)[None], 13, 0).ravel(),
                 np.repeat(0.055 * np.sin(th)[None], 13, 0).ravel(), np.repeat(z, 400)]
    a = np.linspace(-np.pi / 2, np.pi / 2, 200)  # a half ring in the x-z plane beside the wall
    ring = np.c_[0.055 + 0.03 + 0.04 * np.cos(a), np.zeros_like(a), 0.06 + 0.04 * np.sin(a)]
    vw, vr = _grid(wall), _grid(ring)
    vr = vr[np.min(np.linalg.norm(vr[:, None] - vw[None], axis=2), axis=1) > 0.005]
    v = np.vstack([vw, vr]) + [0.6, 0.0, 0.05]
    lab = np.r_[np.zeros(len(vw), bool), np.ones(len(vr), bool)]
    return v, lab, np.array([0.6, 0.0, 0.11])


def test_a_ring_handle_is_linear_and_off_centre_where_the_wall_is_planar() -> None:
    v, lab, c = ring_and_wall()
    f = shape.features(v, c)
    assert f.shape == (len(v), len(shape.FEATURES)) and np.isfinite(f).all()
    lin, pla = F["linearity@2cm"], F["planarity@3.5cm"]
    assert np.median(f[lab, lin]) > 0.6 > np.median(f[~lab, lin])
    assert np.median(f[~lab, pla]) > np.median(f[lab, pla]) + 0.2
    off = F["offcentre@3.5cm"]  # a bar's neighbourhood leans over the gap towards the body
    assert np.median(f[lab, off]) > np.median(f[~lab, off])


def _samples(objs: list[sy.SyntheticObject], rng: np.random.Generator) -> list:
    out = []
    for o in objs:
        c = det.contacted_voxels(o.voxels, sy.finger_points(o, rng), 0.02)
        m = np.zeros(len(o.voxels), dtype=bool)
        m[c] = True  # the robot's own labels: what the fingers touched, part of a handle
        out.append(shape.ShapeSample(o.voxels, m, o.center))
    return out


def test_trained_on_mug_contacts_it_finds_the_handles_of_other_kinds() -> None:
    """One-view synthetic mugs, first-contact labels; scored on a pan's rod and a bucket's
    bail, kinds it never saw, better than the paper's histogram detector."""
    rng = np.random.default_rng(4)
    train = _samples([sy.mug(rng, yaw_deg=y) for y in (90, 120, 150, 180, 210, 240)], rng)
    sd = shape.train_shape(train)
    pd = det.train([det.TrainingSample(s.voxels, s.contacted) for s in train], 0.06, 20,
                   smooth_m=0.025)
    assert sd.metrics["loeo"] and "leave-one-experience-out" in sd.tau_rule
    for obj in (sy.mug(rng, yaw_deg=135), sy.pan(rng, yaw_deg=150), sy.bucket(rng)):
        h, _ = sd.classify(obj.voxels, center=obj.center)
        f1 = det.prf(h, obj.handle)[2]
        f1_paper = det.prf(pd.classify(obj.voxels)[0], obj.handle)[2]
        assert f1 >= 0.8 and f1 > f1_paper + 0.2, (f1, f1_paper)


def test_round_trip_and_paper_rows_without_a_kind() -> None:
    rng = np.random.default_rng(1)
    train = _samples([sy.mug(rng, yaw_deg=y) for y in (90, 180)], rng)
    sd = shape.train_shape(train)
    again = shape.load(sd.to_dict())
    v = train[0].voxels
    assert np.array_equal(again.score(v, train[0].center), sd.score(v, train[0].center))
    paper = det.train([det.TrainingSample(s.voxels, s.contacted) for s in train]).to_dict()
    paper.pop("kind")
    assert isinstance(shape.load(paper), det.HandleDetector)
    with pytest.raises(ValueError, match="other features"):
        shape.load({**sd.to_dict(), "features": ["x"]})


def test_nothing_contacted_is_refused() -> None:
    v, _, c = ring_and_wall()
    with pytest.raises(ValueError, match="no contacted voxel"):
        shape.train_shape([shape.ShapeSample(v, np.zeros(len(v), bool), c)])
