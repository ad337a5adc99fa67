"""Unit-test fixtures shared across modules."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from typing import Any

import pytest

from services.force_control.kinematics import Kinematics, RobotSpec


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """One headless sim world per test module (camera off; tests render when they need)."""
    from services.sim.config import SimConfig
    from services.sim.world import World

    with World(SimConfig(camera_rate_hz=0.0), data_dir=tmp_path_factory.mktemp("sim")) as w:
        yield w


@pytest.fixture(scope="module")
def kin() -> Iterator[Kinematics]:
    """The robot's self-model (its own pybullet DIRECT client), one per test module."""
    k = Kinematics(RobotSpec.from_robot_model())
    yield k
    k.close()


class Req:
    """A request at the handler seam: its payload, and what was replied or failed."""

    def __init__(self, payload: dict) -> None:
        self.payload = payload
        self.replies: list[dict] = []
        self.errors: list = []

    def reply(self, obj: dict) -> None:
        self.replies.append(obj)

    def fail(self, exc: Any) -> None:
        self.errors.append(exc)


class FakeConnector:
    """A Connector yielding ``bus`` (a fake at the bus seam) instead of reaching a stack;
    it records the services each command asked for."""

    def __init__(self, bus: Any) -> None:
        self.bus = bus
        self.needs: list[list[str]] = []

    @contextlib.contextmanager
    def __call__(self, _args: Any, needs: Any) -> Iterator[Any]:
        self.needs.append(list(needs))
        yield self.bus


def run_cli(argv: list[str], bus: Any = None) -> tuple[int, str]:
    """``scaffold ARGV`` in-process (against ``bus`` when given): exit code and stdout."""
    from orchestrator.cli.app import main

    out = io.StringIO()
    rc = main(argv, out=out, connect=None if bus is None else FakeConnector(bus))
    return rc, out.getvalue()
