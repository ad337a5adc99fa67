"""The thin bus nodes on a fake bus: non-blocking requests, failure, timeout, cancel."""

from __future__ import annotations

import time

import py_trees
import pytest
from py_trees.common import Status

from orchestrator.nodes import BusRequest, Compute, SetupError, StepFailed, request
from orchestrator.trees import board, new_namespace, read_board, run_tree
from services.common.errors import RemoteError
from tests.unit.fake_stack import FakeStack


def tick_until_done(root: py_trees.behaviour.Behaviour, limit_s: float = 5.0) -> int:
    n, end = 0, time.monotonic() + limit_s
    while root.status not in (Status.SUCCESS, Status.FAILURE) and time.monotonic() < end:
        root.tick_once()
        n += 1
        time.sleep(0.005)
    return n


def test_request_does_not_block_the_tick_and_stores_the_reply() -> None:
    fake = FakeStack(delay_s=1.0)
    ns = new_namespace("t")
    node = BusRequest("reach", "force_control", "reach_grasp_lift",
                      {"target": [0.6, 0.0, 0.05]}, namespace=ns, result_key="act")
    node.setup(bus=fake, alive={"force_control"})
    t0 = time.monotonic()
    node.tick_once()
    # the tick only sends the request: one that waited would take the whole 1 s motion
    # (0.5 s leaves room for a loaded machine)
    assert time.monotonic() - t0 < 0.5 and node.status == Status.RUNNING
    tick_until_done(node)
    assert node.status == Status.SUCCESS
    assert read_board(ns, ["act"])["act"]["grasped"] is True


def test_payload_is_built_from_the_blackboard_at_initialise() -> None:
    fake = FakeStack()
    ns = new_namespace("t")
    board(ns, {"object": "pan", "yaw": 30.0})
    node = BusRequest("spawn", "sim", "scene/spawn",
                      lambda v: {"object": v["object"], "yaw_deg": v["yaw"]},
                      namespace=ns, reads=["object", "yaw"], result_key="spawned", bus=fake)
    node.setup(alive={"sim"})
    tick_until_done(node)
    assert fake.calls[-1] == ("sim", "scene/spawn", {"object": "pan", "yaw_deg": 30.0})
    assert read_board(ns, ["spawned"])["spawned"]["name"] == "pan"


def test_an_error_reply_is_failure_with_its_message() -> None:
    fake = FakeStack()
    node = BusRequest("spawn", "sim", "scene/spawn", {"object": "zz"},
                      namespace=new_namespace("t"))
    node.setup(bus=fake, alive={"sim"})
    tick_until_done(node)
    assert node.status == Status.FAILURE
    assert node.feedback_message == "impossible: unknown object 'zz' (field object)"


def test_check_turns_an_answer_into_failure() -> None:
    def check(_v, reply):
        if not reply["calibrated"]:
            raise StepFailed("the camera is not calibrated")

    node = BusRequest("cal?", "perception", "calibration", namespace=new_namespace("t"),
                      check=check)
    node.setup(bus=FakeStack(calibrated=False), alive={"perception"})
    tick_until_done(node)
    assert node.status == Status.FAILURE and "not calibrated" in node.feedback_message


def test_setup_checks_the_service_is_alive() -> None:
    fake = FakeStack()
    fake.alive_set = {"sim"}
    node = BusRequest("r", "force_control", "fk", namespace=new_namespace("t"))
    with pytest.raises(SetupError, match="force_control"):
        node.setup(bus=fake)
    with pytest.raises(SetupError, match="no bus"):
        BusRequest("r", "sim", "x", namespace=new_namespace("t")).setup()


def test_timeout_decorator_fires_and_terminate_cancels_the_motion() -> None:
    fake = FakeStack(delay_s=5.0)
    ns = new_namespace("t")
    root = request("reach", "force_control", "reach_grasp_lift", {"target": [0.6, 0, 0.05]},
                   namespace=ns, timeout_s=0.2, cancel=("force_control", "cancel"))
    for n in root.iterate():
        n.setup(bus=fake, alive={"force_control"})
    t0 = time.monotonic()
    tick_until_done(root)
    # gave up at its 0.2 s timeout, not when the 5 s motion would have answered
    assert root.status == Status.FAILURE and time.monotonic() - t0 < 2.0
    assert "timed out" in root.feedback_message
    assert ("force_control", "cancel", {}) in fake.calls
    assert fake.cancelled.is_set()  # the fake motion saw the cancel and stopped
    inner = root.decorated
    assert inner.status == Status.INVALID and inner.cancels == 1


def test_retry_decorator_repeats_a_failed_request() -> None:
    fake = FakeStack()
    answers = iter([RemoteError("busy", "another activity"), {"q": 1}])

    def flaky(_p):
        a = next(answers)
        if isinstance(a, Exception):
            raise a
        return a

    fake.overrides[("force_control", "fk")] = flaky
    root = request("fk", "force_control", "fk", namespace=new_namespace("t"), retries=1)
    result = run_tree(root, fake, alive={"force_control"}, period_s=0.001)
    assert result.status == Status.SUCCESS
    assert [c[1] for c in fake.calls] == ["fk", "fk"]


def test_compute_failure_names_the_reason() -> None:
    def fn(_v):
        raise StepFailed("perception sees no object on the table")

    node = Compute("attend", fn, namespace=new_namespace("t"))
    node.tick_once()
    assert node.status == Status.FAILURE and "no object" in node.feedback_message


def test_a_payload_that_cannot_be_built_fails_the_step_not_the_process() -> None:
    fake = FakeStack()
    ns = new_namespace("t")
    board(ns, {"target": None})
    node = BusRequest("reach", "force_control", "reach_grasp_lift",
                      lambda v: {"target": v["target"]["center"]}, namespace=ns,
                      reads=["target"], bus=fake)
    node.setup(alive={"force_control"})
    tick_until_done(node)
    assert node.status == Status.FAILURE and "cannot build the request" in node.feedback_message
    assert fake.calls == []
