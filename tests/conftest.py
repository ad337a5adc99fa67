"""Shared fixtures: every multi-process test gets its own port and namespace."""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator

import pytest

from services.common.bus import open_session
from services.common.config import BusConfig

# every reply a service sends in the suite (and in the stacks it starts) is checked against
# its key's declared output schema: a mismatch fails the request, naming the field
os.environ.setdefault("SCAFFOLD_VALIDATE_REPLIES", "1")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def bus_cfg() -> BusConfig:
    """A fresh loopback endpoint and namespace for one test."""
    return BusConfig(endpoint=f"tcp/127.0.0.1:{free_port()}", ns=f"t{uuid.uuid4().hex[:10]}")


@pytest.fixture
def router(bus_cfg: BusConfig) -> Iterator[BusConfig]:
    """An in-process zenoh router on the test's own port."""
    session = open_session(bus_cfg, "router")
    try:
        yield bus_cfg
    finally:
        session.close()


@pytest.fixture(autouse=True)
def _no_global_endpoint(monkeypatch: pytest.MonkeyPatch) -> None:
    """Tests never inherit a user's endpoint, namespace or settings from the environment;
    reply validation stays on for every test (and for module-scoped stacks started before
    this fixture runs, which is why it is also set at import)."""
    for k in list(os.environ):
        if k.startswith("SCAFFOLD_") and k != "SCAFFOLD_VALIDATE_REPLIES":
            monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("SCAFFOLD_VALIDATE_REPLIES", "1")


# test files by their measured cost on 2 cores, the longest first. With ``--dist loadfile``
# (pyproject's addopts) a file runs on one worker, so its module fixtures (a stack, a world)
# start once; handing out the longest files first lets the two workers finish together
# instead of one running the long tail alone. Files not named keep their order, after these.
LONGEST_FIRST = (
    "test_determinism.py", "test_chaos.py", "test_imitation_stack.py", "test_soak.py",
    "test_guided_grasp.py", "test_sweep.py", "test_orchestrator_grasp.py", "test_two_hosts.py",
    "test_stack.py", "test_watchdog.py", "test_compose.py", "test_recorder.py",
    "test_tutor_realism.py", "test_compose_supervisor.py", "test_access.py",
    "test_sim_service.py", "test_force_control_behaviors.py", "test_sim_tutor.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.name, len(rank)))
