"""Unit-test fixtures shared across modules."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from services.force_control.kinematics import Kinematics, RobotSpec


@pytest.fixture(scope="module")
def kin() -> Iterator[Kinematics]:
    """The robot's self-model (its own pybullet DIRECT client), one per test module."""
    k = Kinematics(RobotSpec.from_robot_model())
    yield k
    k.close()
