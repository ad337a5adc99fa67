"""One imitation of the short demonstration through the real stack.

Separate processes (router, sim, perception, force_control, affordance, imitation) on the
module's own namespace and port. The effect model is learned first from a few real
grasp-then-release episodes on the short demo's cube (``scaffold run explore``, which
calibrates first), then ``scaffold imitate --demo short --json`` observes the tutor (lift,
pause, put down) and imitates it. The pipeline is what this test checks: the sub-goals the
pauses gave, a plan that starts with a grasp, that grasp physically lifting the cube (ground
truth), the JSON contract. Whether the whole imitation succeeds depends on the effect
model's quality and is measured in the README, not asserted here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.compose import Stack

pytestmark = [pytest.mark.integration, pytest.mark.timeout(480)]


def scaffold(stack: Stack, *args: str, timeout: float) -> subprocess.CompletedProcess:
    exe = str(Path(sys.executable).with_name("scaffold"))
    cmd = [exe, *args, "--no-launch", "--ns", stack.ns, "--endpoint", stack.endpoint,
           "--data-dir", str(stack.data_dir)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_imitate_the_short_demo(stack: Stack, tmp_path: Path) -> None:
    proc = scaffold(stack, "run", "explore", "--trials", "4", "--explore-shapes", "box",
                    "--explore-acts", "grasp+release", "--settle-s", "0.3", "--json",
                    "--runs-dir", str(tmp_path / "runs"), timeout=330)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    explored = json.loads(proc.stdout)
    assert explored["by_behavior"].get("grasp", 0) >= 4, explored
    proc = scaffold(stack, "imitate", "--demo", "short", "--json", "--settle-s", "0.3",
                    "--retries", "0", "--runs-dir", str(tmp_path / "runs"), timeout=200)
    assert proc.returncode in (0, 1), proc.stdout[-2000:] + proc.stderr[-3000:]
    doc = json.loads(proc.stdout)
    # exit 1 is the robot's own verdict that the imitation failed (its document still printed)
    assert proc.returncode == (0 if doc["success"] else 1)
    assert set(doc) == {"subgoals", "plan", "achieved", "errors_cm", "success", "mode"}
    # the tutor paused once with the cube 15 cm up, then put it down: two visible sub-goals
    assert len(doc["subgoals"]) == 2 and all(s["visible"] for s in doc["subgoals"])
    assert doc["subgoals"][0]["position"][2] > doc["subgoals"][1]["position"][2] + 0.1
    plan = doc["plan"]
    assert plan and plan[0]["behavior"] == "grasp" and plan[0]["id"] == 0
    assert plan[0]["params_cm"][1] > 5.0  # upward: toward the lifted sub-goal
    assert len(doc["achieved"]) == len(plan) and len(doc["errors_cm"]) == 2
    # the first grasp held the cube by friction and lifted it (ground truth, metres)
    assert doc["achieved"][0]["position"][2] > 0.10, doc["achieved"]
    assert isinstance(doc["success"], bool) and doc["mode"] == "imitation"
    assert "hand out of the tutor's way: SUCCESS" in proc.stderr
