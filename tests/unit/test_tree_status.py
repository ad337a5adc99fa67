"""A stage tree's status changes go out on orchestrator/status (for recordings and viewers)."""

from __future__ import annotations

from typing import Any

import py_trees

from orchestrator.trees import run_tree


class PutBus:
    """Only what run_tree needs, plus the publications it makes."""

    def __init__(self) -> None:
        self.puts: list[tuple[str, str, dict]] = []

    def alive(self) -> set[str]:
        return set()

    def put(self, service: str, path: str, obj: Any) -> None:
        self.puts.append((service, path, obj))


def test_leaf_and_root_changes_are_published_in_order() -> None:
    root = py_trees.composites.Sequence("stage", memory=True, children=[
        py_trees.behaviours.Success("first"),
        py_trees.behaviours.Failure("second"),
    ])
    bus = PutBus()
    run_tree(root, bus, period_s=0.001)
    msgs = [(m["node"], m["status"]) for s, p, m in bus.puts
            if (s, p) == ("orchestrator", "status")]
    assert msgs == [("first", "SUCCESS"), ("second", "FAILURE"), ("stage", "FAILURE")]
    assert all(m["tree"] == "stage" for _s, _p, m in bus.puts)
