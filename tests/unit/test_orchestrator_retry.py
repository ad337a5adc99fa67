"""Stage requests across a service restart: a read is sent again once its service is back;
a request that changes state is not (it may have taken effect) and fails saying so."""

from __future__ import annotations

import time
from typing import Any

import pytest
from py_trees.common import Status

from orchestrator import nodes
from orchestrator.nodes import NotRetried, is_read_only, request_retrying
from services.common.errors import BusTimeout, RemoteError, ServiceGone
from tests.unit.fake_stack import FakeStack


class RestartingStack(FakeStack):
    """The fake stack whose ``gone`` service drops out of each of its first ``n`` requests
    (ServiceGone, as the bus raises it) and is back for ``wait_for``."""

    def __init__(self, gone: str, n: int = 1, error: type[Exception] = ServiceGone) -> None:
        super().__init__()
        self.gone, self.left, self.error = gone, n, error
        self.waited: list[list[str]] = []

    def request(self, service: str, path: str, payload: Any = None, *,
                timeout: float = 5.0) -> Any:
        if service == self.gone and self.left > 0:
            self.left -= 1
            with self.lock:
                self.calls.append((service, path, dict(payload or {})))
            if self.error is ServiceGone:
                raise ServiceGone(service, f"scaffold/t/{service}/{path}")
            raise self.error(f"no reply from {service}/{path}")
        return super().request(service, path, payload, timeout=timeout)

    def wait_for(self, services: list[str], timeout: float = 30.0) -> None:
        self.waited.append(list(services))


def test_the_read_only_keys() -> None:
    assert is_read_only("sim", "health") and is_read_only("affordance", "state")
    assert is_read_only("perception", "snapshot") and is_read_only("imitation", "plan")
    assert is_read_only("sim", "gt/objects") and is_read_only("force_control", "fk")
    assert not is_read_only("sim", "scene/spawn")
    assert not is_read_only("force_control", "reach_grasp_lift")
    assert not is_read_only("affordance", "experience/add")
    assert not is_read_only("sim", "no/such/key")  # undeclared: never sent twice


@pytest.mark.parametrize("error", [ServiceGone, BusTimeout])
def test_a_read_is_retried_once_its_service_is_back(error: type[Exception]) -> None:
    stack = RestartingStack("sim", error=error)
    reply = request_retrying(stack, "sim", "scene/catalog", {})
    assert reply == stack._sim_scene_catalog({})
    assert stack.paths() == ["sim/scene/catalog", "sim/scene/catalog"]
    assert stack.waited == [["sim"]]


def test_a_read_is_retried_a_bounded_number_of_times() -> None:
    stack = RestartingStack("sim", n=5)
    with pytest.raises(ServiceGone):
        request_retrying(stack, "sim", "scene/catalog", {}, attempts=3)
    assert stack.paths() == ["sim/scene/catalog"] * 3


@pytest.mark.parametrize("error", [ServiceGone, BusTimeout])
def test_a_write_is_not_retried(error: type[Exception]) -> None:
    stack = RestartingStack("sim", error=error)
    with pytest.raises(NotRetried, match=r"sim/scene/spawn failed .*not retried"):
        request_retrying(stack, "sim", "scene/spawn", {"object": "mug"})
    assert stack.paths() == ["sim/scene/spawn"] and stack.waited == []


def test_other_errors_are_never_retried() -> None:
    stack = RestartingStack("sim", error=ServiceGone)
    stack.left = 0
    stack.overrides[("sim", "scene/catalog")] = lambda _p: (_ for _ in ()).throw(
        RemoteError("busy", "try later"))
    with pytest.raises(RemoteError, match="busy"):
        request_retrying(stack, "sim", "scene/catalog", {})
    assert stack.paths() == ["sim/scene/catalog"]


def test_the_predicate_decides() -> None:
    stack = RestartingStack("sim")
    request_retrying(stack, "sim", "scene/spawn", {"object": "mug"},
                     read_only=lambda _s, _p: True)
    assert stack.paths() == ["sim/scene/spawn"] * 2


def run_node(node: nodes.BusRequest) -> Status:
    node.setup(bus=node.bus)
    node.initialise()
    deadline = time.monotonic() + 5.0
    while (status := node.update()) == Status.RUNNING and time.monotonic() < deadline:
        time.sleep(0.01)
    return status


def test_a_tree_request_node_retries_reads_and_not_writes() -> None:
    stack = RestartingStack("sim")
    read = nodes.BusRequest("catalog", "sim", "scene/catalog", namespace="/t1",
                            result_key="catalog", bus=stack)
    assert run_node(read) == Status.SUCCESS
    assert stack.paths() == ["sim/scene/catalog"] * 2
    stack = RestartingStack("sim")
    write = nodes.BusRequest("spawn", "sim", "scene/spawn", {"object": "mug"},
                             namespace="/t2", bus=stack)
    assert run_node(write) == Status.FAILURE
    assert "not retried" in write.feedback_message
    assert stack.paths() == ["sim/scene/spawn"]
