"""bench.handles: the grasp half's held-out groups read from a sweep's trial directories."""

from __future__ import annotations

import json
from pathlib import Path

from bench.handles import groups


def _trial(root: Path, seed: int, mode: str, f1: float, lifted: int) -> None:
    d = root / "trials" / f"mode-{mode}-s{seed}"
    d.mkdir(parents=True)
    (d / "result.json").write_text(json.dumps({"seed": seed, "grid": {"mode": mode}}))
    sets = {"training": {"f1": f1, "compare": {"f1": 0.1}},
            "unseen training-set": {"f1": 0.7}, "novel": {"f1": 0.8}}
    (d / "train-handles.json").write_text(json.dumps({"sets": sets}))
    (d / "autonomous-grasp.json").write_text(json.dumps({
        "n": 5, "first_try_lifted": lifted, "lifted": lifted + 1, "successes": lifted,
        "agreement": 0.8}))


def test_groups_from_trials(tmp_path: Path) -> None:
    _trial(tmp_path, 101, "lookup", 0.75, 1)
    _trial(tmp_path, 101, "retarget", 0.99, 3)  # the detector figures come from lookup's
    _trial(tmp_path, 102, "lookup", 0.70, 0)
    (tmp_path / "trials" / "mode-lookup-s103").mkdir()  # unfinished: no result.json
    handles, grasps = groups(tmp_path, None, None)
    mug = handles["figures"][0]
    assert mug["name"].startswith("mug-taught") and mug["goal"] == ">= 0.9"
    assert [(p["seed"], p["value"]) for p in mug["per_seed"]] == [(101, 0.75), (102, 0.7)]
    assert handles["figures"][1]["per_seed"][0]["value"] == 0.1  # the paper detector
    by = {f["name"]: f["per_seed"] for f in grasps["figures"]}
    assert by["lookup: lifted at the first try (ground truth)"] == [
        {"seed": 101, "k": 1, "n": 5}, {"seed": 102, "k": 0, "n": 5}]
    assert by["retarget: lifted with up to 2 retries (ground truth)"] == [
        {"seed": 101, "k": 4, "n": 5}]
    assert by["retarget: the robot's judgement agrees with ground truth"][0]["k"] == 4
    assert grasps["seeds"] == [101, 102]
