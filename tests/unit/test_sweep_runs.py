"""``scaffold sweep`` without processes: resume, progress, runs, summary, the command line."""

from __future__ import annotations

import io
import json
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from orchestrator import stats, sweep
from orchestrator.cli import sweep as sweep_cli
from orchestrator.cli.app import main
from orchestrator.cli.parser import build_parser
from orchestrator.sweep import TrialSpec
from tests.unit.sweep_trials import _result, _trials

# --- resume, progress -------------------------------------------------------------------


def test_resume_skips_done_reruns_failed_changed_and_missing(tmp_path: Path) -> None:
    a, b, c, d = _trials(tmp_path, seeds=[1, 2, 3, 4])
    changed = dict(_result(c), fingerprint="0" * 16)
    todo, skip = sweep.plan_resume([a, b, c, d], {a.trial_id: _result(a),
                                                  b.trial_id: _result(b, "failed"),
                                                  c.trial_id: changed, d.trial_id: None})
    assert skip == [a] and todo == [b, c, d]
    assert not sweep.is_reusable(a, dict(_result(a), status="running"))


def test_a_rerun_sets_the_previous_attempt_aside(tmp_path: Path) -> None:
    (t,) = _trials(tmp_path, seeds=[1])
    assert sweep._set_aside(t) == 1  # nothing there yet
    for attempt in (1, 2):
        (t.dir / "logs").mkdir(parents=True)
        (t.dir / "logs" / "stack.log").write_text(f"attempt {attempt}\n")
        assert sweep._set_aside(t) == attempt + 1
        assert not t.dir.exists()
        kept = tmp_path / "previous" / f"s1.attempt-{attempt}" / "logs" / "stack.log"
        assert kept.read_text() == f"attempt {attempt}\n"


def test_progress_counts_and_estimate() -> None:
    now = [0.0]
    err = io.StringIO()
    p = sweep.Progress(total=5, done=1, workers=2, err=err, clock=lambda: now[0])
    assert (p.running, p.left, p.remaining_s()) == (2, 4, None)
    now[0] = 30.0
    p.finished({"status": "done", "wall_s": 20.0})
    p.finished({"status": "failed", "wall_s": 10.0})
    assert (p.done, p.failed, p.left, p.running) == (2, 1, 2, 2)
    assert p.remaining_s() == pytest.approx(15.0 * 2 / 2)
    p.show()
    p.show()  # unchanged: not printed again
    assert err.getvalue() == ("sweep: 2 done, 2 running, 1 failed / 5 trials; elapsed 30s, "
                              "remaining ~15s\n")
    assert sweep.fmt_duration(3725) == "1h02m" and sweep.fmt_duration(65) == "1m05s"


class FakeRunner:
    """Stands in for Dask: each trial's outcome from a table, and what was submitted."""

    def __init__(self, outcomes: dict[int, str]) -> None:
        self.outcomes = outcomes
        self.submitted: list[str] = []
        self.info = {"kind": "fake", "scheduler": "tcp://127.0.0.1:1", "nthreads": 1}
        self.nthreads = 1

    def __call__(self, trials: Sequence[TrialSpec]) -> Iterator[tuple[TrialSpec, dict]]:
        for t in trials:
            self.submitted.append(t.trial_id)
            status = self.outcomes[t.seed]
            res = _result(t, status, failed_stage=None if status == "done" else "calibrate")
            docs = {"calibrate": {"tree": "calibrate", "status": "SUCCESS", "wall_s": 30.0 + t.seed,
                                  "calibration": {"camera": {"rms_m": 0.002 + t.seed / 1e4,
                                                             "max_m": 0.004}}}}
            yield t, {**res, "docs": docs if status == "done" else {}}


def _plan(tmp_path: Path, seeds: Sequence[int]) -> sweep.SweepPlan:
    trials = _trials(tmp_path, seeds=seeds, stages=("calibrate",),
                     settings={"camera_only": "true"})
    return sweep.SweepPlan(stages=("calibrate",), seeds=list(seeds),
                           settings={"camera_only": "true"}, grid={}, out_dir=tmp_path,
                           trials=trials, argv=["scaffold", "sweep", "calibrate"])


def test_a_failed_trial_is_recorded_and_rerun_on_resume(tmp_path: Path) -> None:
    first = FakeRunner({1: "done", 2: "failed"})
    s1 = sweep.run_sweep(_plan(tmp_path, [1, 2]), first, io.StringIO())
    assert first.submitted == ["s1", "s2"]
    assert sweep.exit_code(s1) == 1 and s1["status"] == "failed"
    row = {t["trial_id"]: t for t in s1["trials"]}
    assert row["s2"]["status"] == "failed" and row["s2"]["error"] == "calibrate: exit 1: boom"
    assert row["s2"]["exit_code"] == 1 and row["s2"]["log"] == "/logs/s2.log"
    assert row["s1"]["figures"]["calibrate:camera_rms_mm"] == pytest.approx(2.1)
    assert json.loads((tmp_path / "trials" / "s2" / "result.json").read_text())["status"] \
        == "failed"
    assert (tmp_path / "trials" / "s1" / "calibrate.json").is_file()
    for name in ("summary.json", "summary.md", "sweep.json", "values.png",
                 "success_rates.png"):
        assert (tmp_path / name).is_file(), name
    again = FakeRunner({1: "done", 2: "done"})
    s2 = sweep.run_sweep(_plan(tmp_path, [1, 2]), again, io.StringIO())
    assert again.submitted == ["s2"]
    assert sweep.exit_code(s2) == 0 and s2["counts"] == {
        "total": 2, "done": 2, "failed": 0, "not_run": 0, "resumed": 1, "trial_wall_s": 20.0}
    assert [t["resumed"] for t in s2["trials"]] == [True, False]
    rms = next(f for f in s2["figures"] if f["id"] == "calibrate:camera_rms_mm")
    assert [e["seed"] for e in rms["per_seed"]] == [1, 2]  # the resumed trial's value is read
    assert len(json.loads((tmp_path / "sweep.json").read_text())["history"]) == 2
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["counts"]["done"] == 2 and on_disk["spec"]["set"] == {"camera_only": "true"}
    third = FakeRunner({})
    sweep.run_sweep(_plan(tmp_path, [1, 2]), third, io.StringIO())
    assert third.submitted == []  # nothing left: not even a cluster


def test_an_interrupted_sweep_still_writes_its_summary(tmp_path: Path) -> None:
    plan = _plan(tmp_path, [1, 2, 3])

    def runner(trials: Sequence[TrialSpec]) -> Iterator[tuple[TrialSpec, dict]]:
        yield from FakeRunner({1: "done"})(trials[:1])
        sweep._write_json(trials[1].dir / "result.json", dict(_result(trials[1]),
                                                              status="running"))
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(plan, runner, io.StringIO())
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "interrupted"
    assert [t["status"] for t in s["trials"]] == ["done", "interrupted", "not run"]
    assert s["counts"]["not_run"] == 2 and s["counts"]["failed"] == 0
    again = FakeRunner({2: "done", 3: "done"})
    assert sweep.exit_code(sweep.run_sweep(plan, again, io.StringIO())) == 0
    assert again.submitted == ["s2", "s3"]


def test_summary_records_spec_provenance_and_figure_values(tmp_path: Path) -> None:
    s = sweep.run_sweep(_plan(tmp_path, [1, 2, 3]), FakeRunner({1: "done", 2: "done",
                                                                 3: "failed"}), io.StringIO())
    assert s["spec"]["stages"] == ["calibrate"] and s["spec"]["seeds"] == [1, 2, 3]
    assert {"grid", "workers", "scheduler", "set"} <= set(s["spec"])
    prov = s["provenance"]
    assert {"git", "packages", "cpu_count", "argv", "started_at", "ended_at", "wall_s"} <= set(
        prov)
    assert {"numpy", "dask", "distributed", "pybullet"} <= set(prov["packages"])
    assert prov["argv"] == ["scaffold", "sweep", "calibrate"]
    assert s["cluster"]["kind"] == "fake"
    fig = next(f for f in s["figures"] if f["id"] == "calibrate:wall_s")
    assert [e["value"] for e in fig["per_seed"]] == [31.0, 32.0]
    assert fig["interval"] == stats.t_interval([31.0, 32.0]).to_dict()


def test_summary_md_tables(tmp_path: Path) -> None:
    s = sweep.run_sweep(_plan(tmp_path, [1, 2, 3]), FakeRunner({1: "done", 2: "done",
                                                                 3: "failed"}), io.StringIO())
    md = (tmp_path / "summary.md").read_text()
    assert md.startswith("# scaffold sweep: calibrate (failed)")
    assert "- seeds: 1-3 (3)" in md and "- set: camera_only=true" in md
    assert "2 done, 1 failed, 0 not run" in md
    wall = stats.t_interval([31.0, 32.0])
    assert f"| - | calibrate | wall_s | 2 | 31, 32 | {stats.fmt_interval(wall)} | - |" in md
    done = stats.wilson(2, 3)
    assert f"| 2/3: {stats.fmt_interval(done)} |" in md  # completion, pooled Wilson
    assert "| s3 | 3 | - | failed | 10 | calibrate: exit 1: boom | /logs/s3.log |" in md
    assert "![success_rates](success_rates.png)" in md
    assert md == sweep.summary_md(s)


# --- the command line ---------------------------------------------------------------------


def run_cli(argv: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    return main(argv, out=out), out.getvalue()


@pytest.mark.parametrize("argv, words", [
    (["sweep", "calibrate", "--seeds", "3-1"], "backwards"),
    (["sweep", "calibrate", "--seeds", "1", "--set", "sim.nope=1"], "sim.nope"),
    (["sweep", "guided-grasp", "--seeds", "1", "--grid", "orientations=a,b"], "not an integer"),
    # no stage of the trial has the option: refused, naming the stages
    (["sweep", "calibrate", "--seeds", "1", "--grid", "orientations=3,6"],
     "`scaffold run calibrate` has no option --orientations"),
    (["sweep", "calibrate"], "--seeds is required"),
    (["sweep", "--seeds", "1"], "STAGES is required"),
    (["sweep", "calibrate", "--seeds", "1", "--endpoint", "tcp/127.0.0.1:7448"], "--endpoint"),
    (["sweep", "calibrate", "--seeds", "1", "--scheduler", "127.0.0.1:8786"], "tcp://"),
])
def test_usage_errors_exit_2(argv: list[str], words: str, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    rc, out = run_cli([*argv, "--out", str(tmp_path / "sw")])
    assert rc == 2 and out == ""
    assert words in capsys.readouterr().err
    assert not (tmp_path / "sw").exists()


def test_resume_needs_a_sweep_directory(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    rc, _ = run_cli(["sweep", "--resume", str(tmp_path)])
    assert rc == 2 and "no sweep.json" in capsys.readouterr().err


def test_plan_from_args_and_resume_fill_in(tmp_path: Path) -> None:
    args = build_parser().parse_args([
        "sweep", "guided-grasp,autonomous-grasp", "--seeds", "1-2", "--set",
        "sim.range_noise_m=0.02", "--grid", "orientations=3,6", "--out", str(tmp_path)])
    plan = sweep_cli.plan_from_args(args)
    assert plan.stages == ("guided-grasp", "autonomous-grasp") and len(plan.trials) == 4
    # the suite keeps reply validation on (tests/conftest.py); a sweep passes it to its trials
    assert plan.env == {"SCAFFOLD_SIM_RANGE_NOISE_M": "0.02", "SCAFFOLD_VALIDATE_REPLIES": "1"}
    assert plan.out_dir == tmp_path.resolve() and plan.trials[0].topology
    (tmp_path / "sweep.json").write_text(json.dumps(plan.spec_doc()))
    again = sweep_cli.plan_from_args(build_parser().parse_args(["sweep", "--resume",
                                                                str(tmp_path)]))
    assert [t.fingerprint for t in again.trials] == [t.fingerprint for t in plan.trials]
    assert [t.trial_id for t in again.trials] == [t.trial_id for t in plan.trials]
