"""One guided-grasp episode through the real stack: `scaffold run guided-grasp`, as run by hand."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from deploy.compose import Stack
from services.common.bus import Bus

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


def test_one_guided_grasp_episode(stack: Stack, bus: Bus, tmp_path: Path) -> None:
    exe = str(Path(sys.executable).with_name("scaffold"))
    cmd = [exe, "run", "guided-grasp", "--orientations", "1", "--yaw-start", "180", "--json",
           "--allow-tare", "--runs-dir", str(tmp_path / "runs"), "--no-launch",
           "--ns", stack.ns, "--endpoint", stack.endpoint, "--data-dir", str(stack.data_dir)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=280,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    doc = json.loads(proc.stdout)
    assert doc["status"] == "SUCCESS" and doc["n"] == 1
    ep = doc["episodes"][0]
    assert ep["yaw_deg"] == 180.0 and isinstance(ep["success"], bool)
    assert isinstance(ep["lifted"], bool)  # ground truth, recorded apart from the judgement
    # the tree calibrated the camera first (a fresh stack is uncalibrated) and drew itself
    assert "calibrate (camera): SUCCESS" in proc.stderr
    assert "guided grasp 1 of 1" in proc.stderr
    stored = bus.request("affordance", "experiences", {"kind": "guided"}, timeout=10)
    exps = stored["experiences"]
    assert [e["id"] for e in exps] == [ep["experience"]]
    assert exps[0]["success"] is ep["success"] and exps[0]["object"] == "mug"
    full = bus.request("affordance", "experience/get", {"id": ep["experience"]}, timeout=10)
    assert full["voxels"].shape[0] > 50 and full["trajectory"].shape[1] == 23
    run_dir = Path(doc["run_dir"])
    assert (run_dir / "first_contacts.png").stat().st_size > 1000
    assert "guided grasps lifted" in (run_dir / "report.md").read_text()
    # the pictures: what the robot saw (through its calibration) and what the wrist felt
    assert (run_dir / "view_0.png").stat().st_size > 5000
    assert (run_dir / "wrench_pushes.png").stat().st_size > 5000
