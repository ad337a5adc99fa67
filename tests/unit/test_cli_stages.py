"""CLI contracts of the grasp stages (run <tree>, detect-handles, grasp) against a fake stack."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from orchestrator.cli.parser import build_parser
from tests.unit.conftest import run_cli
from tests.unit.fake_stack import FakeStack


@pytest.fixture
def fake() -> FakeStack:
    return FakeStack()


run = run_cli


COMMON = ["--ns", "n1", "--endpoint", "tcp/127.0.0.1:7555", "--data-dir", "/tmp/x",
          "--no-launch"]


def test_contract_arguments_parse() -> None:
    p = build_parser()
    a = p.parse_args(["run", "guided-grasp", "--object", "mug", "--orientations", "4",
                      "--json", *COMMON])
    assert (a.tree, a.object, a.orientations, a.json) == ("guided-grasp", "mug", 4, True)
    assert (a.ns, a.data_dir, a.no_launch) == ("n1", "/tmp/x", True)
    a = p.parse_args(["detect-handles", "--object", "./x.urdf", "--xy", "0.02,-0.01",
                      "--yaw", "45", "--json", *COMMON])
    assert (a.object, a.xy, a.yaw) == ("./x.urdf", (0.02, -0.01), 45.0)
    a = p.parse_args(["grasp", "--object", "mug", "--mode", "lookup", "--json", *COMMON])
    assert a.mode == "lookup"
    assert p.parse_args(["grasp", "--object", "mug"]).mode == "retarget"
    assert p.parse_args(["run", "guided-grasp"]).orientations == 3
    assert p.parse_args(["run", "guided-grasp"]).object == "mug"
    for tree in ("calibrate", "train-handles", "autonomous-grasp", "self-explore"):
        assert p.parse_args(["run", tree]).tree == tree
    for bad in (["run", "nope"], ["run", "guided-grasp", "--orientations", "0"],
                ["grasp", "--object", "mug", "--mode", "teleport"], ["detect-handles"],
                ["grasp"], ["detect-handles", "--object", "mug", "--yaw", "inf"]):
        with pytest.raises(SystemExit):
            p.parse_args(bad)


def test_guided_grasp_json_and_report(fake: FakeStack, tmp_path: Path,
                                      capsys: pytest.CaptureFixture) -> None:
    rc, out = run(["run", "guided-grasp", "--orientations", "2", "--json",
                   "--runs-dir", str(tmp_path)], fake)
    assert rc == 0
    doc = json.loads(out)
    assert doc["status"] == "SUCCESS" and doc["n"] == 2 and doc["successes"] == 2
    assert [e["yaw_deg"] for e in doc["episodes"]] == [40.0, 170.0]  # reachable arcs
    assert {"success", "lifted", "lift_height_m", "n_touch_points"} <= set(doc["episodes"][0])
    run_dir = Path(doc["run_dir"])
    assert (run_dir / "first_contacts.png").stat().st_size > 1000
    rep = json.loads((run_dir / "report.json").read_text())
    assert rep["tree"] == "guided-grasp" and rep["results"]["successes"] == 2
    md = (run_dir / "report.md").read_text()
    assert "| guided grasps lifted (robot's judgement) | 6/6 | 2/2 |" in md
    assert "guided grasp 2 of 2" in capsys.readouterr().err  # the live tree, on stderr


def test_detect_handles_json_contract(fake: FakeStack, tmp_path: Path) -> None:
    rc, out = run(["detect-handles", "--object", "mug", "--yaw", "30", "--json"], fake)
    assert rc == 0
    doc = json.loads(out)
    assert list(doc) == ["object_pose", "voxels", "handle", "gt_handle", "tau", "precision",
                         "recall", "f1"]
    assert list(doc["object_pose"]) == ["position", "yaw_deg"]
    assert len(doc["object_pose"]["position"]) == 3 and doc["object_pose"]["yaw_deg"] == 30.0
    n = len(doc["voxels"])
    assert n > 0 and all(len(v) == 3 for v in doc["voxels"])
    assert len(doc["handle"]) == n and len(doc["gt_handle"]) == n
    assert set(doc["handle"]) <= {0, 1} and set(doc["gt_handle"]) <= {0, 1}
    assert sum(doc["gt_handle"]) == 7 and doc["f1"] == 1.0
    assert all(isinstance(doc[k], float) for k in ("tau", "precision", "recall", "f1"))


def test_detect_handles_without_a_detector_says_what_to_run(
        fake: FakeStack, capsys: pytest.CaptureFixture) -> None:
    fake.learners.clear()
    rc, _ = run(["detect-handles", "--object", "mug"], fake)
    err = capsys.readouterr().err
    assert rc == 1 and "scaffold run guided-grasp" in err and "Traceback" not in err


def test_grasp_json_contract(fake: FakeStack) -> None:
    rc, out = run(["grasp", "--object", "mug", "--yaw", "90", "--mode", "lookup", "--json"], fake)
    assert rc == 0
    doc = json.loads(out)
    assert doc == {"success": True, "lifted": True, "lift_height_m": 0.1, "mode": "lookup"}
    spawn = [c[2] for c in fake.calls if c[1] == "scene/spawn"][0]
    assert spawn["yaw_deg"] == 90.0


def test_grasp_reports_a_failed_lift_by_the_robots_own_judgement(fake: FakeStack) -> None:
    fake.lift_ok = lambda _p: False
    rc, out = run(["grasp", "--object", "mug", "--json"], fake)
    assert rc == 1 and json.loads(out) == {"success": False, "lifted": False,
                                           "lift_height_m": 0.0, "mode": "retarget"}


def test_train_handles_scores_training_and_novel_sets(fake: FakeStack, tmp_path: Path) -> None:
    assert run(["run", "guided-grasp", "--orientations", "1", "--no-report"], fake)[0] == 0
    rc, out = run(["run", "train-handles", "--json", "--runs-dir", str(tmp_path)], fake)
    assert rc == 0
    doc = json.loads(out)
    assert set(doc["sets"]) == {"training", "novel"}  # mug trained; pan novel; box unhandled
    assert doc["sets"]["novel"]["objects"] == ["pan"]
    assert doc["sets"]["training"]["compare"]["learner"] == "scaffold-paper"
    run_dir = Path(doc["run_dir"])
    assert (run_dir / "detector.png").exists() and (run_dir / "classification.png").exists()
    views = np.load(run_dir / "views.npz")
    assert len(views["index"]) == len(doc["detections"]) and views["0_gt"].dtype == bool


def test_a_stage_failure_exits_1_with_the_reason(fake: FakeStack,
                                                capsys: pytest.CaptureFixture) -> None:
    rc, _ = run(["run", "train-handles", "--no-report"], fake)
    err = capsys.readouterr().err
    assert rc == 1 and "scaffold run guided-grasp" in err


def test_learning_curves_both_ways_and_their_comparison(fake: FakeStack,
                                                       tmp_path: Path) -> None:
    rc, out = run(["run", "guided-grasp", "--orientations", "2", "--eval-every", "1",
                   "--stop-at", "2", "--eval-yaws", "40", "--json", "--runs-dir", str(tmp_path)],
                  fake)
    assert rc == 0
    doc = json.loads(out)
    assert [p["trials"] for p in doc["curve"]] == [1, 2]
    assert all(0.0 <= p["rate"] <= 1.0 and p["n"] == 1 for p in doc["curve"])
    assert (Path(doc["run_dir"]) / "learning_curve.png").stat().st_size > 1000
    # a later guided run without a curve does not hide the measured one
    assert run(["run", "guided-grasp", "--orientations", "1", "--json", "--runs-dir",
                str(tmp_path)], fake)[0] == 0
    rc, out = run(["run", "self-explore", "--trials", "2", "--eval-every", "1",
                   "--eval-yaws", "40", "--json", "--runs-dir", str(tmp_path)], fake)
    assert rc == 0
    self_doc = json.loads(out)
    run_dir = Path(self_doc["run_dir"])
    assert (run_dir / "learning_curves_compared.png").stat().st_size > 1000
    md = (run_dir / "report.md").read_text()
    # the fake grasps every time: both reach 80 % after one trial
    assert "| trials to 80 % autonomous success, scaffolded | (not measured) | 1 |" in md
    assert "| trials to 80 % autonomous success, self-explored | (not measured) | 1 |" in md
    assert "| 1.0x fewer with scaffolding |" in md


def test_train_handles_pools_each_object_over_its_yaws(fake: FakeStack, tmp_path: Path) -> None:
    assert run(["run", "guided-grasp", "--orientations", "1", "--no-report"], fake)[0] == 0
    rc, out = run(["run", "train-handles", "--objects", "pan", "--detect-yaws", "30,90",
                   "--json", "--runs-dir", str(tmp_path)], fake)
    assert rc == 0
    doc = json.loads(out)
    pan = doc["by_object"]["pan"]
    assert pan["set"] == "novel" and pan["yaws"] == [30.0, 90.0]
    assert len(pan["f1_per_yaw"]) == 2 and 0.0 <= pan["f1"] <= 1.0
    assert "| pan | novel | 30, 90 |" in (Path(doc["run_dir"]) / "report.md").read_text()


def test_guided_grasp_teaches_on_several_objects(fake: FakeStack, tmp_path: Path) -> None:
    rc, out = run(["run", "guided-grasp", "--teach", "mug,pan,mug", "--per-object", "1",
                   "--json", "--no-report"], fake)
    assert rc == 0
    doc = json.loads(out)
    assert [(e["object"], e["yaw_deg"]) for e in doc["episodes"]] == [
        ("mug", 45.0), ("pan", 150.0), ("mug", 180.0)]
    spawned = [c[2]["object"] for c in fake.calls if c[1] == "scene/spawn"]
    assert spawned == ["mug", "pan", "mug"]
    assert [e["object"] for e in fake.experiences] == ["mug", "pan", "mug"]
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "guided-grasp", "--per-object", "0"])


def test_a_failed_grasp_stage_reports_the_episodes_it_got_through(tmp_path: Path) -> None:
    """A stage that fails after some episodes writes its FAILED report with them (it once
    raised while writing, so the user saw a traceback instead of the reason)."""
    import argparse

    import py_trees

    from orchestrator.cli.grasp import _failure_report
    from orchestrator.trees import RunResult

    args = argparse.Namespace(runs_dir=str(tmp_path / "runs"), argv=["run", "guided-grasp"])
    rec = {"object": "mug", "yaw_deg": 180.0, "success": True, "lifted": True,
           "lift_height_m": 0.2, "rise_m": 0.21, "touched": True, "experience": 1}
    result = RunResult(py_trees.common.Status.FAILURE, ticks=10, wall_s=1.0,
                       reason="store experience: bad_request")
    run_dir = _failure_report(args, "guided-grasp", result, {"episodes": [rec]},
                              result.reason)
    assert run_dir is not None
    text = (run_dir / "report.md").read_text()
    assert "store experience: bad_request" in text and "| 180.0 | True | True |" in text
