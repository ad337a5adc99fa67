"""World.step's cheaper paths keep their meaning: a repeated command, touch, noise."""

from __future__ import annotations

import numpy as np
import pytest

from services.common import robot_model as rm
from services.common.errors import BadRequest
from services.sim.sensors import NoiseBlock, TouchMap


def test_a_repeated_command_still_takes_a_new_hand_force(world) -> None:
    world.reset(0)
    q = np.array(rm.HOME_Q, dtype=float)
    world.step(q)
    world.step(q, hand_max_force=3.0)
    assert world._hand_force == 3.0
    world.step(q.tolist())  # a list of the same targets: nothing new, the force stays
    assert world._hand_force == 3.0
    with pytest.raises(BadRequest):
        world.step(q, hand_max_force=float("nan"))
    with pytest.raises(BadRequest):
        world.step(q, hand_max_force=25.0)
    bad = q.copy()
    bad[3] = np.inf
    with pytest.raises(BadRequest):
        world.step(bad)


def test_targets_are_clipped_as_np_clip_does(world) -> None:
    world.reset(0)
    q = np.array(rm.HOME_Q, dtype=float) + np.linspace(-9.0, 9.0, rm.N_JOINTS)
    world.step(q)
    clipped = np.clip(q, rm.LOWER, rm.UPPER)
    assert world._arm_cmd == clipped[: rm.N_ARM].tolist()
    assert world._hand_target == clipped[rm.N_ARM:].tolist()


def _contact(body_b: int, link_a: int) -> tuple:
    return (0, 1, body_b, link_a, -1, (0.0,) * 3, (0.0,) * 3, (0.0, 0.0, 1.0), 0.0, 1.0)


def test_touch_counts_other_bodies_on_touch_links_only() -> None:
    robot = 1
    tm = TouchMap(robot, {4: 0, 7: 1, 9: 2}, n_links=12)
    contacts = (_contact(5, 7), _contact(robot, 4), _contact(3, 2), _contact(6, 7))
    touch = tm.read(contacts)
    assert touch.dtype == np.uint8 and touch.tolist() == [0, 1, 0]
    assert tm.read(()).tolist() == [0, 0, 0]
    assert tm.read((_contact(2, 9), _contact(2, -1))).tolist() == [0, 0, 1]


def test_the_noise_rows_as_lists_are_the_array_rows() -> None:
    sigma = np.array([0.05] * 3 + [0.005] * 3)
    a = NoiseBlock(np.random.default_rng(7), sigma, block=5)
    b = NoiseBlock(np.random.default_rng(7), sigma, block=5)
    rows = [a.next() for _ in range(12)]
    lists = [b.next_list() for _ in range(12)]
    assert all(r.tolist() == x for r, x in zip(rows, lists, strict=True))
