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


def serve(monkeypatch: pytest.MonkeyPatch, bus: Any) -> Any:
    """The CLI's services() yields ``bus`` (a fake at the bus seam) instead of a stack."""
    from orchestrator import cli

    @contextlib.contextmanager
    def services(_args: Any, _needs: Any) -> Iterator[Any]:
        yield bus

    monkeypatch.setattr(cli, "services", services)
    return bus


def run_cli(argv: list[str]) -> tuple[int, str]:
    """``scaffold ARGV`` in-process: exit code and what it printed on stdout."""
    from orchestrator import cli

    out = io.StringIO()
    rc = cli.main(argv, out=out)
    return rc, out.getvalue()
