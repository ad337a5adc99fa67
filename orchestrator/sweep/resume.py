"""Resume and progress: a trial that finished as the same experiment is reused, every other
one runs again; the progress line estimates what is left from the trials done so far.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from orchestrator.sweep.figures import _num
from orchestrator.sweep.files import RESULT, _read_json
from orchestrator.sweep.spec import TrialSpec


def read_result(out_dir: str | Path, trial_id: str) -> dict[str, Any] | None:
    doc = _read_json(Path(out_dir) / "trials" / trial_id / RESULT)
    return doc if isinstance(doc, dict) else None


def read_docs(out_dir: str | Path, trial: TrialSpec) -> dict[str, Any]:
    out = {}
    for stage in trial.stages:
        doc = _read_json(Path(out_dir) / "trials" / trial.trial_id / f"{stage}.json")
        if isinstance(doc, dict):
            out[stage] = doc
    return out


def is_reusable(trial: TrialSpec, result: Mapping[str, Any] | None) -> bool:
    """A trial is skipped on resume only if it finished and was the same experiment."""
    return bool(result) and result.get("status") == "done" \
        and result.get("fingerprint") == trial.fingerprint


def plan_resume(trials: Sequence[TrialSpec], existing: Mapping[str, Mapping[str, Any] | None]
                ) -> tuple[list[TrialSpec], list[TrialSpec]]:
    """(to run, to skip): failed, unfinished, changed and new trials run again."""
    todo, skip = [], []
    for t in trials:
        (skip if is_reusable(t, existing.get(t.trial_id)) else todo).append(t)
    return todo, skip


def fmt_duration(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "?"
    s = int(round(s))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


def progress_line(done: int, running: int, failed: int, total: int, elapsed_s: float,
                  remaining_s: float | None) -> str:
    return (f"sweep: {done} done, {running} running, {failed} failed / {total} trials; "
            f"elapsed {fmt_duration(elapsed_s)}, remaining ~{fmt_duration(remaining_s)}")


class Progress:
    """Counts and the estimate: mean trial time x trials left / workers."""

    def __init__(self, total: int, done: int, workers: int, err: TextIO,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.total, self.done, self.failed = total, done, 0
        self.workers = max(1, workers)
        self.walls: list[float] = []
        self.err, self.clock = err, clock
        self.t0 = clock()
        self._last = ""

    @property
    def left(self) -> int:
        return self.total - self.done - self.failed

    @property
    def running(self) -> int:
        return min(self.left, self.workers)

    def remaining_s(self) -> float | None:
        if not self.left:
            return 0.0
        if not self.walls:
            return None
        return sum(self.walls) / len(self.walls) * self.left / self.workers

    def finished(self, result: Mapping[str, Any]) -> None:
        if result.get("status") == "done":
            self.done += 1
        else:
            self.failed += 1
        if _num(result.get("wall_s")) is not None:
            self.walls.append(float(result["wall_s"]))

    def line(self) -> str:
        return progress_line(self.done, self.running, self.failed, self.total,
                             self.clock() - self.t0, self.remaining_s())

    def show(self, note: str = "") -> None:
        text = self.line() + (f"  ({note})" if note else "")
        if text != self._last:
            self.err.write(text + "\n")
            self.err.flush()
            self._last = text
