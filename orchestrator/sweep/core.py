"""Running a sweep: what is not done yet, every trial recorded as it finishes, the summary
written whatever happens (a sweep cut short says so), and the exit code.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import sys
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TextIO

from orchestrator.sweep.files import RESULT, _now, _read_json, _write_json
from orchestrator.sweep.resume import Progress, plan_resume, read_docs, read_result
from orchestrator.sweep.runner import Runner
from orchestrator.sweep.spec import SweepPlan, SweepUsageError
from orchestrator.sweep.summary import _cell, build_summary, write_summary


@contextlib.contextmanager
def _locked(out_dir: Path) -> Iterator[None]:
    """One sweep at a time per output directory."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(out_dir / "sweep.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SweepUsageError(f"another sweep is running in {out_dir}") from None
        yield
    finally:
        os.close(fd)


def run_sweep(plan: SweepPlan, runner: Runner, err: TextIO | None = None) -> dict[str, Any]:
    """Run what is not done yet, record every trial, write summary.json/.md and the plots."""
    err = err or sys.stderr
    started = time.time()
    with _locked(plan.out_dir):
        saved = _read_json(plan.out_dir / "sweep.json") or {}
        history = [*(saved.get("history") or []), {"argv": plan.argv, "started_at": _now()}]
        _write_json(plan.out_dir / "sweep.json", {**plan.spec_doc(), "history": history})
        existing = {t.trial_id: read_result(plan.out_dir, t.trial_id) for t in plan.trials}
        todo, skipped = plan_resume(plan.trials, existing)
        results: dict[str, dict[str, Any]] = {t.trial_id: dict(existing[t.trial_id] or {})
                                              for t in skipped}
        docs = {t.trial_id: read_docs(plan.out_dir, t) for t in skipped}
        resumed = {t.trial_id for t in skipped}
        progress = Progress(len(plan.trials), len(skipped), plan.workers, err)
        if skipped:
            err.write(f"sweep: {len(skipped)} trial(s) already done in {plan.out_dir}; "
                      f"running {len(todo)}\n")
        progress.show()
        if hasattr(runner, "on_ready"):  # the real thread count, once the cluster is up
            runner.on_ready = lambda n: (setattr(progress, "workers", max(1, n)),
                                         progress.show())
        interrupted = False
        try:
            if todo:
                with contextlib.closing(iter(runner(todo))) as it:
                    for t, res in it:
                        res = dict(res)
                        tdocs = res.pop("docs", None)
                        tdocs = tdocs if tdocs is not None else read_docs(plan.out_dir, t)
                        for stage, doc in tdocs.items():  # a worker on another file system
                            path = t.dir / f"{stage}.json"
                            if not path.exists():
                                _write_json(path, doc)
                        _write_json(t.dir / RESULT, res)
                        results[t.trial_id], docs[t.trial_id] = res, tdocs
                        progress.finished(res)
                        note = f"{t.trial_id} {res.get('status')}"
                        if res.get("status") != "done":
                            note += f": {_cell(res.get('error'), 160)}"
                        progress.show(note)
        except KeyboardInterrupt:
            interrupted = True
            raise
        finally:
            for t in todo:  # cut short while running: its directory says so
                r = results.get(t.trial_id) or read_result(plan.out_dir, t.trial_id)
                if t.trial_id not in results and r and r.get("status") == "running":
                    results[t.trial_id] = {**r, "status": "interrupted"}
            summary = build_summary(plan, results, docs, resumed, started, time.time(),
                                    getattr(runner, "info", None), interrupted)
            summary["history"] = history
            write_summary(plan, summary)
            err.write(f"sweep: summary in {plan.out_dir / 'summary.md'}\n")
    return summary



def exit_code(summary: Mapping[str, Any]) -> int:
    c = summary["counts"]
    return 0 if c["done"] == c["total"] else 1
