"""Measurements become result files through bench.record: the docs/results schema holds."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench import determinism, idle, record
from bench.results import ResultsError, validate


def _det_out(identical: bool) -> dict:
    sim = {"tick": 3016, "uncommanded_steps": 0, "long_waits": 0, "stalled": None}
    return {"scenario": "grasp", "seed": 100, "commands": ["run guided-grasp"],
            "identical": identical, "n_differences": 0 if identical else 3, "n_compared": 40,
            "burners": 2, "ignored_wall_clock_fields": ["wall_s"],
            "idle": {"wall_s": 90.0, "sim": sim}, "busy": {"wall_s": 120.0, "sim": sim}}


def test_determinism_result_validates_and_says_whether_met(tmp_path: Path) -> None:
    doc = determinism.result_doc(_det_out(True), "python -m bench.determinism")
    path = record.write(doc, tmp_path)
    stored = json.loads(path.read_text())
    assert stored["figures"][0]["met"] is True and stored["seeds"] == [100]
    assert not stored["dev_seeds"]
    bad = determinism.result_doc(_det_out(False), "python -m bench.determinism")
    assert bad["figures"][0]["met"] is False and "3 of 40" in bad["figures"][0]["text"]


def test_idle_result_validates(tmp_path: Path) -> None:
    out = {"window_s": 60.0, "cpu_percent_of_one_core": {"sim": 0.7, "router": 0.3},
           "stack_total_percent": 1.9, "with_supervisor_percent": 2.5,
           "ticks_during_window": 0}
    stored = json.loads(record.write(idle.result_doc(out, "python -m bench.idle"),
                                     tmp_path).read_text())
    assert stored["figures"][0]["met"] is True


def test_sweep_figures_keep_each_seeds_count() -> None:
    summary = {"figures": [
        {"id": "autonomous-grasp:lifted", "stage": "autonomous-grasp", "name": "lifted",
         "kind": "rate", "per_seed": [{"seed": 100, "k": 3, "n": 5},
                                      {"seed": 101, "k": 5, "n": 5}]},
        {"id": "autonomous-grasp:wall_s", "stage": "autonomous-grasp", "name": "wall_s",
         "kind": "value", "per_seed": [{"seed": 100, "value": 50.0}]}]}
    figs = record.from_sweep(summary)
    assert figs[0]["per_seed"][1] == {"seed": 101, "k": 5, "n": 5} and figs[1]["unit"] == "s"
    assert record.from_sweep(summary, only=["autonomous-grasp:wall_s"])[0]["kind"] == \
        "continuous"


def test_a_malformed_group_is_refused_before_it_is_stored(tmp_path: Path) -> None:
    doc = determinism.result_doc(_det_out(True), "x")
    doc["figures"][1]["per_seed"][0]["value"] = float("nan")
    with pytest.raises(ResultsError):
        record.write(doc, tmp_path)
    assert not list(tmp_path.iterdir())
    validate(determinism.result_doc(_det_out(True), "x") | {"commit": "abcdef0",
                                                            "date": "2026-12-18",
                                                            "dev_seeds": False}, "x.json")


def _sweep(root: Path, name: str, lifted: int, wall: float) -> Path:
    d = root / name
    t = d / "trials" / "s100"
    t.mkdir(parents=True)
    (t / "guided-grasp.json").write_text(json.dumps({"n": 6, "lifted": lifted, "wall_s": wall}))
    (d / "summary.json").write_text(json.dumps({"wall_s": wall, "trials": [
        {"trial_id": "s100", "status": "done", "dir": str(t)}]}))
    return d


def test_compare_sweeps_ignores_wall_time_and_finds_a_changed_number(tmp_path: Path) -> None:
    a = _sweep(tmp_path, "a", 6, 100.0)
    b = _sweep(tmp_path, "b", 6, 250.0)
    c = _sweep(tmp_path, "c", 5, 100.0)
    same = determinism.compare_sweeps([a, b])
    assert same["identical"] and same["n_compared"] == 2 and same["trials"] == ["s100"]
    other = determinism.compare_sweeps([a, c])
    assert not other["identical"] and other["differences"] == ["s100/guided-grasp/lifted: 6 != 5"]
