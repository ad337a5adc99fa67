"""The self-exploration baseline's search space holds the hook poses the caregiver teaches."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from orchestrator.stages.reach_sampler import ReachSampler, palm_rotation
from services.sim.objects import body_aabb
from services.sim.world import World


def _object_box(world: World, oid: int) -> tuple[np.ndarray, np.ndarray]:
    """A stand-in for the perceived object: its AABB corners and their centre."""
    lo, hi = body_aabb(world.physics, world.objects[oid].uid)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    return corners, 0.5 * (lo + hi)


@pytest.mark.parametrize("name,yaw", [("mug", 45.0), ("mug", 150.0), ("mug", 180.0),
                                      ("cup", 150.0), ("stein", 45.0)])
def test_the_search_space_contains_the_taught_hook_pose(world, name: str, yaw: float) -> None:
    world.reset(seed=0)
    oid = world.spawn(name, (0.0, 0.0), yaw)["id"]
    rec = world.objects[oid]
    _, p1, rot = world.caregiver.hook_frames(world, rec.bar, np.eye(3))
    voxels, centre = _object_box(world, oid)
    sampler = ReachSampler()
    assert sampler.contains(centre, voxels, p1, rot), (p1, rot)
    assert abs(rot[2, 2]) < 0.2  # the taught fingers are horizontal: the old straight-down
    # explorer could not reach this pose; fingers pointing up are outside this space
    up = palm_rotation(np.array([0.0, 0.0, 1.0]), 0.0).as_matrix()
    assert not sampler.contains(centre, voxels, p1, up)
    assert not sampler.contains(centre, voxels, p1 + [0.3, 0.0, 0.0], rot)


def test_draws_cover_the_space_and_are_reproducible(world) -> None:
    world.reset(seed=0)
    oid = world.spawn("mug", (0.0, 0.0), 150.0)["id"]
    voxels, centre = _object_box(world, oid)
    sampler = ReachSampler()
    draws = [sampler.sample(np.random.default_rng([3, k]), centre, voxels) for k in range(2000)]
    again = sampler.sample(np.random.default_rng([3, 0]), centre, voxels)
    assert np.array_equal(draws[0].target, again.target)
    t = np.array([d.target for d in draws])
    a = np.array([d.approach_dir for d in draws])
    r = np.hypot(t[:, 0] - centre[0], t[:, 1] - centre[1])
    assert r.max() <= sampler.radius_m + 1e-9 and r.max() > 0.9 * sampler.radius_m
    assert (a[:, 2] >= 0).all() and (a[:, 2] < 0.05).any()  # near-horizontal approaches too
    for d in draws[:50]:  # the fingers point along the approach, into the object
        rot = np.array(pb.getMatrixFromQuaternion(d.orientation)).reshape(3, 3)
        assert np.allclose(rot[:, 2], -d.approach_dir, atol=1e-9)
        assert sampler.contains(centre, voxels, d.target, rot)
    p = sampler.hit_probability(centre, voxels, 0.02, 15.0)
    assert 1e-7 < p < 1e-3  # a random hit is rare: the baseline must learn from its own


def test_palm_rotation_is_a_rotation_with_the_fingers_where_asked() -> None:
    for fingers in ([1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.3, -0.4, -0.5]):
        m = palm_rotation(np.array(fingers), 0.7).as_matrix()
        assert np.allclose(m.T @ m, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(m), 1)
        assert np.allclose(m[:, 2], np.array(fingers) / np.linalg.norm(fingers))
