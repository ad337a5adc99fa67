"""A tree ticks again as soon as a request ends, not at its next period."""

from __future__ import annotations

import time
from typing import Any

import py_trees
from py_trees.common import Status

from orchestrator.nodes import request
from orchestrator.stages.curriculum import counter_delta
from orchestrator.trees import new_namespace, run_tree


class Instant:
    def __init__(self) -> None:
        self.n = 0

    def alive(self, timeout: float = 1.0) -> set[str]:
        return {"sim"}

    def request(self, service: str, path: str, payload: Any = None, *,
                timeout: float = 5.0) -> Any:
        self.n += 1
        return {}


def test_twenty_requests_do_not_wait_twenty_periods() -> None:
    ns = new_namespace("wake")
    bus = Instant()
    root = py_trees.composites.Sequence("steps", memory=True, children=[
        request(f"step {i}", "sim", "clock", {}, namespace=ns) for i in range(20)])
    t0 = time.monotonic()
    res = run_tree(root, bus, period_s=0.5)
    assert res.status == Status.SUCCESS and bus.n == 20
    assert time.monotonic() - t0 < 5.0  # on the timer alone: 20 x 0.5 s


def test_counter_delta_is_what_a_stage_cost() -> None:
    before = {"steps": 240, "idle_steps": 0, "frames": 10, "held_s": 1.0,
              "lockstep_wait_s": 2.0}
    after = {"steps": 720, "idle_steps": 120, "frames": 15, "held_s": 1.5,
             "lockstep_wait_s": 3.25}
    d = counter_delta(before, after)
    assert d["steps"] == 480 and d["sim_s"] == 2.0 and d["frames"] == 5
    assert d["idle_steps"] == 120 and d["idle_sim_s"] == 0.5
    assert d["held_s"] == 0.5 and d["lockstep_wait_s"] == 1.25
    assert counter_delta(None, after) == {}
