"""Trials and their results built without processes, shared by the sweep's test files."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from orchestrator import sweep
from orchestrator.cli.parser import stage_parsers
from orchestrator.sweep import TrialSpec

PARSERS = stage_parsers()  # each `scaffold run STAGE` parser, as the command line gives them


def _trials(tmp_path: Path, seeds: Sequence[int] = (1, 2, 3), **kw: Any) -> list[TrialSpec]:
    return sweep.build_trials(kw.pop("stages", ("guided-grasp",)), seeds,
                              kw.pop("settings", {}), kw.pop("grid", {}), PARSERS,
                              out_dir=tmp_path,
                              sweep_id="abc123", **kw)


def _result(t: TrialSpec, status: str = "done", wall: float = 10.0,
            failed_stage: str | None = None) -> dict[str, Any]:
    stages = {s: {"status": "done", "log": "l"} for s in t.stages}
    if failed_stage:
        stages[failed_stage] = {"status": "failed", "log": "l"}
    return {"trial_id": t.trial_id, "status": status, "fingerprint": t.fingerprint,
            "wall_s": wall, "error": None if status == "done" else "calibrate: exit 1: boom",
            "exit_code": None if status == "done" else 1, "log": f"/logs/{t.trial_id}.log",
            "failed_stage": failed_stage, "stages": stages}
