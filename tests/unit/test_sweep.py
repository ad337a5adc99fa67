"""``scaffold sweep`` without processes: parsing, trials, figures, statistics, resume, summary."""

from __future__ import annotations

import io
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

from orchestrator import stats, sweep
from orchestrator.cli import sweep as sweep_cli
from orchestrator.cli.app import main
from orchestrator.cli.parser import STAGES, build_parser, stage_parsers
from orchestrator.sweep import SweepUsageError, TrialSpec
from services.common.config import load_config
from services.sim.config import SimConfig

PARSERS = stage_parsers()  # each `scaffold run STAGE` parser, as the command line gives them

# --- seeds, stages --------------------------------------------------------------------


@pytest.mark.parametrize("text, seeds", [
    ("100-109", list(range(100, 110))),
    ("100,105,107", [100, 105, 107]),
    ("100-102,200", [100, 101, 102, 200]),
    (" 7 ", [7]),
    ("3 - 4, 9", [3, 4, 9]),
    ("0", [0]),
])
def test_seeds_ranges_and_lists(text: str, seeds: list[int]) -> None:
    assert sweep.parse_seeds(text) == seeds
    assert sweep.parse_seeds(sweep.format_seeds(seeds)) == seeds


def test_format_seeds_compresses_runs() -> None:
    assert sweep.format_seeds([100, 101, 102, 200, 5]) == "100-102,200,5"


@pytest.mark.parametrize("text, why", [
    ("", "empty"), ("a", "'a'"), ("5-3", "backwards"), ("1,1", "seed 1 given twice"),
    ("1-3,2", "seed 2 given twice"), ("1-", "'1-'"), ("-3", "'-3'"), ("1.5", "'1.5'"),
    ("1,,2", "''"), ("0-20000", "more than"),
])
def test_bad_seeds_say_what_is_wrong(text: str, why: str) -> None:
    with pytest.raises(SweepUsageError, match="--seeds") as exc:
        sweep.parse_seeds(text)
    assert why in str(exc.value)


def test_stages_sequence_and_errors() -> None:
    assert sweep.parse_stages("guided-grasp,autonomous-grasp", STAGES) == (
        "guided-grasp", "autonomous-grasp")
    assert sweep.parse_stages("curriculum", STAGES) == ("curriculum",)
    assert set(STAGES) >= {"calibrate", "guided-grasp", "imitate", "curriculum"}
    with pytest.raises(SweepUsageError, match="unknown stage 'calibrat'.*did you mean calibrate"):
        sweep.parse_stages("calibrat", STAGES)
    with pytest.raises(SweepUsageError, match="calibrate given twice"):
        sweep.parse_stages("calibrate,calibrate", STAGES)
    with pytest.raises(SweepUsageError, match="empty"):
        sweep.parse_stages(" , ", STAGES)


# --- --set / --grid ---------------------------------------------------------------------


def test_service_setting_becomes_the_env_var_the_service_reads(
        monkeypatch: pytest.MonkeyPatch) -> None:
    name, value = sweep.service_env("sim.range_noise_m", "0.02")
    assert (name, value) == ("SCAFFOLD_SIM_RANGE_NOISE_M", "0.02")
    monkeypatch.setenv(name, value)
    assert load_config(SimConfig, None, "sim").range_noise_m == pytest.approx(0.02)
    assert sweep.service_env(sweep.normalise_key("Sim.Range-Noise-M"), "0.01")[0] \
        == "SCAFFOLD_SIM_RANGE_NOISE_M"
    assert sweep.service_env("force_control.ik_damping", "0.1") == (
        "SCAFFOLD_FORCE_CONTROL_IK_DAMPING", "0.1")


def test_every_section_maps_to_its_config_dataclass() -> None:
    import dataclasses

    for section in sweep.SECTIONS:
        cls = sweep.config_class(section)
        first = next(f for f in dataclasses.fields(cls) if f.init)
        assert sweep.env_name(section, first.name) == \
            f"SCAFFOLD_{section.upper()}_{first.name.upper()}"


@pytest.mark.parametrize("key, value, words", [
    ("simm.range_noise_m", "0.02", ["simm", "unknown service section"]),
    ("sim.range_nose_m", "0.02", ["sim.range_nose_m", "SimConfig", "range_nose_m",
                                  "did you mean sim.range_noise_m"]),
    ("perception.nope", "1", ["perception.nope", "PerceptionConfig"]),
    ("sim.range_noise_m", "abc", ["sim.range_noise_m=abc"]),
    ("sim.mode", "warp", ["sim.mode=warp", "lockstep"]),
])
def test_bad_service_setting_names_the_key(key: str, value: str, words: list[str]) -> None:
    with pytest.raises(SweepUsageError) as exc:
        sweep.service_env(key, value)
    for w in words:
        assert w in str(exc.value)


def test_stage_options_become_flags() -> None:
    assert sweep.stage_flags("orientations", "3", PARSERS) == ["--orientations=3"]
    assert sweep.stage_flags("xy", "-0.02,0.01", PARSERS) == ["--xy=-0.02,0.01"]
    assert sweep.stage_flags("camera_only", "true", PARSERS) == ["--camera-only"]
    assert sweep.stage_flags("camera_only", "False", PARSERS) == []
    assert sweep.stage_flags(sweep.normalise_key("eval-every"), "2", PARSERS) == [
        "--eval-every=2"]


@pytest.mark.parametrize("key, value, words", [
    ("orientation", "3", ["--set orientation", "no option --orientation"]),
    ("camera_only", "maybe", ["camera_only=maybe", "true or false"]),
    ("seed", "3", ["--set seed", "the sweep sets"]),
    ("runs_dir", "x", ["--set runs_dir"]),
    ("no_launch", "true", ["--set no_launch"]),
])
def test_bad_stage_option_names_the_key(key: str, value: str, words: list[str]) -> None:
    with pytest.raises(SweepUsageError) as exc:
        sweep.stage_flags(key, value, PARSERS)
    for w in words:
        assert w in str(exc.value)


def test_stage_values_are_checked_by_the_real_parser() -> None:
    sweep.check_stage_argv("guided-grasp", ["--orientations=3"], PARSERS["guided-grasp"])
    sweep.check_stage_argv("calibrate", ["--camera-only"], PARSERS["calibrate"])
    with pytest.raises(SweepUsageError, match="--orientations=abc.*not an integer"):
        sweep.check_stage_argv("guided-grasp", ["--orientations=abc"], PARSERS["guided-grasp"])
    with pytest.raises(SweepUsageError, match="--mode=sideways"):
        sweep.check_stage_argv("autonomous-grasp", ["--mode=sideways"],
                               PARSERS["autonomous-grasp"])
    with pytest.raises(SweepUsageError, match="--camera-only"):  # calibrate's, not guided's
        sweep.check_stage_argv("guided-grasp", ["--camera-only"], PARSERS["guided-grasp"])


def test_assignments_and_grid_items() -> None:
    assert sweep.parse_assignment("sim.range_noise_m=0.02") == ("sim.range_noise_m", "0.02")
    assert sweep.parse_assignment("eval-every = 2") == ("eval_every", "2")
    assert sweep.parse_grid_item("orientations=3,6") == ("orientations", ["3", "6"])
    assert sweep.parse_grid_item("xy=0,0|0.02,0") == ("xy", ["0,0", "0.02,0"])
    for bad, why in (("orientations", "KEY=VALUE"), ("=3", "empty key"),
                     ("orientations=3,", "empty value"), ("orientations=3,3", "twice")):
        with pytest.raises(SweepUsageError, match=why):
            (sweep.parse_grid_item if "," in bad else sweep.parse_assignment)(bad)


# --- trials -------------------------------------------------------------------------------


def _trials(tmp_path: Path, seeds: Sequence[int] = (1, 2, 3), **kw: Any) -> list[TrialSpec]:
    return sweep.build_trials(kw.pop("stages", ("guided-grasp",)), seeds,
                              kw.pop("settings", {}), kw.pop("grid", {}), PARSERS,
                              out_dir=tmp_path,
                              sweep_id="abc123", **kw)


def test_grid_product_times_seeds(tmp_path: Path) -> None:
    trials = _trials(tmp_path, settings={"sim.range_noise_m": "0.02", "camera_only": "true"},
                     grid={"orientations": ["3", "6"], "perception.jump_m": ["0.01", "0.02"]},
                     stages=("calibrate", "guided-grasp"))
    assert len(trials) == 2 * 2 * 3
    assert len({t.trial_id for t in trials}) == len({t.ns for t in trials}) == 12
    assert {t.index for t in trials} == set(range(12))
    t = next(t for t in trials if t.seed == 2 and dict(t.grid) == {
        "orientations": "6", "perception.jump_m": "0.01"})
    assert t.trial_id == "orientations-6_perception.jump_m-0.01-s2"
    assert set(t.flags) == {"--camera-only", "--orientations=6"}
    # each stage gets the options its parser has
    assert dict(t.per_stage) == {"calibrate": ("--camera-only",),
                                   "guided-grasp": ("--orientations=6",)}
    assert dict(t.env) == {"SCAFFOLD_SIM_RANGE_NOISE_M": "0.02",
                           "SCAFFOLD_PERCEPTION_JUMP_M": "0.01"}
    assert t.grid_label == "orientations=6 perception.jump_m=0.01"
    assert t.dir == tmp_path / "trials" / t.trial_id


def test_without_grid_the_trial_is_named_by_its_seed(tmp_path: Path) -> None:
    trials = _trials(tmp_path, seeds=[100, 105])
    assert [t.trial_id for t in trials] == ["s100", "s105"]
    assert [t.grid_label for t in trials] == ["-", "-"]


def test_long_or_alike_grid_points_get_distinct_ids() -> None:
    points = [(("a", "x y"),), (("a", "x/y"),), (("b", "v" * 80),)]
    ids = [i for _p, _s, i in sweep.trial_ids(points, [1])]
    assert len(set(ids)) == 3 and all(len(i) < 70 for i in ids)


def test_set_and_grid_may_not_share_a_key(tmp_path: Path) -> None:
    with pytest.raises(SweepUsageError, match="orientations is given by both"):
        _trials(tmp_path, settings={"orientations": "3"}, grid={"orientations": ["6"]})


def test_a_bad_grid_value_fails_before_anything_runs(tmp_path: Path) -> None:
    with pytest.raises(SweepUsageError, match="sim.range_noise_m=abc"):
        _trials(tmp_path, grid={"sim.range_noise_m": ["0.01", "abc"]})


def test_fingerprint_is_what_the_trial_does(tmp_path: Path) -> None:
    a, b = _trials(tmp_path, seeds=[1, 2])
    (a2,) = _trials(tmp_path / "elsewhere", seeds=[1])
    (a3,) = _trials(tmp_path, seeds=[1], settings={"orientations": "3"})
    (a4,) = _trials(tmp_path, seeds=[1], settings={"sim.range_noise_m": "0.02"})
    (a5,) = _trials(tmp_path, seeds=[1], stages=("guided-grasp", "autonomous-grasp"))
    assert a.fingerprint == a2.fingerprint  # the sweep id and directory do not matter
    assert len({a.fingerprint, b.fingerprint, a3.fingerprint, a4.fingerprint,
                a5.fingerprint}) == 5


def test_stage_argv_is_the_cli_contract(tmp_path: Path) -> None:
    (t,) = _trials(tmp_path, seeds=[7], settings={"orientations": "3"})
    st = sweep.TrialStack(popen=None, ns=t.ns, endpoint="tcp/127.0.0.1:7999",  # type: ignore
                          data_dir=tmp_path / "d", log=tmp_path / "l")
    argv = sweep.stage_argv(t, "guided-grasp", st, tmp_path / "d")
    assert argv[1:5] == ["-m", "orchestrator.cli", "run", "guided-grasp"]
    args = build_parser().parse_args(argv[3:])
    assert (args.seed, args.json, args.no_launch, args.ns, args.endpoint, args.orientations) \
        == (7, True, True, t.ns, "tcp/127.0.0.1:7999", 3)
    assert Path(args.runs_dir) == t.dir / "runs"


def test_a_stage_option_goes_to_each_stage_whose_parser_has_it(tmp_path: Path) -> None:
    (t,) = _trials(tmp_path, seeds=[1], stages=("self-explore", "explore", "autonomous-grasp"),
                   settings={"trials": "5", "mode": "lookup"})
    st = sweep.TrialStack(popen=None, ns=t.ns, endpoint="tcp/127.0.0.1:7999",  # type: ignore
                          data_dir=tmp_path / "d", log=tmp_path / "l")
    argv = {s: sweep.stage_argv(t, s, st, tmp_path / "d") for s in t.stages}
    assert argv["self-explore"][-2:] == ["--trials=5", "--mode=lookup"]
    assert argv["explore"][-1] == "--trials=5" and "--mode=lookup" not in argv["explore"]
    assert argv["autonomous-grasp"][-1] == "--mode=lookup"
    assert "--trials=5" not in argv["autonomous-grasp"]
    assert t.flags == ("--trials=5", "--mode=lookup")  # the fingerprint's, as before
    for stage in t.stages:  # each stage's command line parses
        build_parser().parse_args(argv[stage][3:])
    (c,) = _trials(tmp_path, seeds=[1], stages=("curriculum",),
                   settings={"teach": "mug,pan", "trials": "4", "demo": "short"})
    assert set(dict(c.per_stage)["curriculum"]) == {"--teach=mug,pan", "--trials=4",
                                                      "--demo=short"}
    with pytest.raises(SweepUsageError,
                       match=r"`scaffold run guided-grasp\|explore` has no option --camera-only"):
        _trials(tmp_path, seeds=[1], stages=("guided-grasp", "explore"),
                settings={"camera_only": "true"})


def test_trial_env_drops_the_workers_own_settings(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SCAFFOLD_SIM_SEED", "9")
    monkeypatch.setenv("SCAFFOLD_ENDPOINT", "tcp/127.0.0.1:1")
    (t,) = _trials(tmp_path, seeds=[1], settings={"sim.range_noise_m": "0.02"})
    env = sweep.trial_env(t)
    assert env["SCAFFOLD_SIM_RANGE_NOISE_M"] == "0.02"
    assert "SCAFFOLD_SIM_SEED" not in env and "SCAFFOLD_ENDPOINT" not in env
    assert env["PYTHONUNBUFFERED"] == "1" and "PATH" in env


def test_last_json_document_on_stdout() -> None:
    doc1 = json.dumps({"a": 1, "x": [{"inner": 2}]}, indent=2)
    doc2 = json.dumps({"tree": "calibrate", "status": "SUCCESS", "nested": {"k": [1, 2]},
                       "list": [{"z": 1}, {"z": 2}]}, indent=2)
    text = f"progress {{not json\n{doc1}\nsome line\n{doc2}\nreport: x\n"
    assert sweep.last_json(text)["tree"] == "calibrate"
    assert sweep.last_json(doc1) == {"a": 1, "x": [{"inner": 2}]}
    assert sweep.last_json("no json here\n{broken\n") is None
    flat = {"a": [{"b": 1}, {"c": 2}], "z": {"y": 1}}  # indent=0: inner objects at column 0
    assert sweep.last_json("x\n" + json.dumps(flat, indent=0) + "\n") == flat
    assert sweep.last_json("") is None


# --- figures and statistics -----------------------------------------------------------


def grasp_doc(k: int, lifted: int, n: int = 6, wall: float = 50.0,
              curve: list[tuple[int, float]] | None = None) -> dict[str, Any]:
    return {"tree": "guided-grasp", "status": "SUCCESS", "wall_s": wall, "object": "mug",
            "n": n, "successes": k, "lifted": lifted, "episodes": [],
            "curve": [{"trials": x, "rate": r, "n": 5} for x, r in (curve or [])],
            "run_dir": "/x"}


def test_grasp_figures_and_generic_fallback() -> None:
    ms = {m.name: m for m in sweep.extract("guided-grasp", grasp_doc(5, 4, curve=[(2, .2)]))}
    assert set(ms) == {"judged", "lifted", "wall_s", "curve"}  # n/successes are not values
    assert (ms["judged"].k, ms["judged"].n, ms["lifted"].k) == (5, 6, 4)
    assert ms["curve"].points == ((2.0, 0.2),)
    assert ms["wall_s"].value == 50.0
    odd = {m.name: m for m in sweep.extract("some-new-stage", {
        "tree": "x", "status": "SUCCESS", "score": 1.5, "ok": True, "name": "s", "nan": None})}
    assert set(odd) == {"score", "ok"}
    assert odd["score"].kind == "value" and (odd["ok"].kind, odd["ok"].k, odd["ok"].n) == (
        "rate", 1, 1)


def test_other_stage_figures() -> None:
    cal = {m.name: m.value for m in sweep.extract("calibrate", {
        "status": "SUCCESS", "wall_s": 40.0,
        "calibration": {"camera": {"rms_m": 0.0025, "max_m": 0.005},
                        "wrench": {"rms_force_n": 0.01, "rms_torque_nm": 0.001}}})}
    assert cal["camera_rms_mm"] == pytest.approx(2.5) and cal["wall_s"] == 40.0
    assert cal["wrench_rms_force_n"] == 0.01
    imit = {m.name: m for m in sweep.extract("imitate", {
        "tree": "imitate", "success": True, "errors_cm": [1.0, None, 3.0], "plan": [{}, {}]})}
    assert (imit["success"].k, imit["success"].n) == (1, 1)
    assert imit["error_mean_cm"].value == 2.0 and imit["error_max_cm"].value == 3.0
    assert imit["plan_steps"].value == 2
    ev = {m.name: m for m in sweep.extract("imitation-eval", {
        "wall_s": 9.0, "pause_f1_pooled": 1.0, "n_demos": 2, "success_with_pauses": 0.5,
        "rows": [{"pauses": True, "success": True}, {"pauses": True, "success": False},
                 {"pauses": False, "success": False}, {"pauses": False, "success": None}]})}
    assert (ev["success_with_pauses"].k, ev["success_with_pauses"].n) == (1, 2)
    assert (ev["success_continuous"].k, ev["success_continuous"].n) == (0, 1)
    assert ev["pause_f1_pooled"].value == 1.0 and ev["n_demos"].value == 2
    cur = {m.name: m for m in sweep.extract("curriculum", {
        "wall_s": 449.0, "stages": [{"stage": "calibrate", "ran": True, "wall_s": 36.0},
                                    {"stage": "explore", "ran": False, "wall_s": 0.0}],
        "guided": {"n": 6, "successes": 6}, "imitate": {"success": False,
                                                        "errors_cm": [2.0]}})}
    assert "wall_s[calibrate]" in cur and "wall_s[explore]" not in cur
    assert (cur["guided_judged"].k, cur["imitate_success"].k) == (6, 0)


def _result(t: TrialSpec, status: str = "done", wall: float = 10.0,
            failed_stage: str | None = None) -> dict[str, Any]:
    stages = {s: {"status": "done", "log": "l"} for s in t.stages}
    if failed_stage:
        stages[failed_stage] = {"status": "failed", "log": "l"}
    return {"trial_id": t.trial_id, "status": status, "fingerprint": t.fingerprint,
            "wall_s": wall, "error": None if status == "done" else "calibrate: exit 1: boom",
            "exit_code": None if status == "done" else 1, "log": f"/logs/{t.trial_id}.log",
            "failed_stage": failed_stage, "stages": stages}


def test_rates_get_pooled_wilson_and_per_seed_t(tmp_path: Path) -> None:
    trials = _trials(tmp_path, seeds=[1, 2, 3, 4])
    docs = {trials[0].trial_id: {"guided-grasp": grasp_doc(4, 3, curve=[(2, .2), (4, .6)])},
            trials[1].trial_id: {"guided-grasp": grasp_doc(5, 5, curve=[(2, .4), (4, .8)])},
            trials[2].trial_id: {"guided-grasp": grasp_doc(6, 6, curve=[(2, .2), (4, 1.0)])},
            trials[3].trial_id: {"guided-grasp": grasp_doc(0, 0)}}
    results = {t.trial_id: _result(t) for t in trials[:3]}
    results[trials[3].trial_id] = _result(trials[3], "failed", failed_stage="guided-grasp")
    figs = {f["id"]: f for f in sweep.summarise_figures(trials, results, docs)}
    judged = figs["guided-grasp:judged"]
    assert [e["seed"] for e in judged["per_seed"]] == [1, 2, 3]  # the failed trial is out
    assert judged["pooled"] == stats.wilson(15, 18).to_dict()
    assert judged["interval"] == stats.t_interval([4 / 6, 5 / 6, 1.0]).to_dict()
    assert judged["mean"] == pytest.approx(0.8333333)
    assert figs["guided-grasp:lifted"]["pooled"] == stats.pooled_rate([3, 5, 6],
                                                                      [6, 6, 6]).to_dict()
    wall = figs["guided-grasp:wall_s"]
    assert wall["kind"] == "value" and wall["interval"]["method"] == "t"
    pts = {p["x"]: p for p in figs["guided-grasp:curve"]["points"]}
    assert pts[4.0]["values"] == [0.6, 0.8, 1.0]
    assert pts[4.0]["interval"] == stats.t_interval([0.6, 0.8, 1.0]).to_dict()
    assert pts[2.0]["mean"] == pytest.approx(0.8 / 3)
    done = figs["guided-grasp:completed"]  # completion counts the failure
    assert [e["k"] for e in done["per_seed"]] == [1, 1, 1, 0]
    assert done["pooled"] == stats.wilson(3, 4).to_dict()


def test_a_stage_that_completed_counts_even_if_a_later_one_failed(tmp_path: Path) -> None:
    a, b = _trials(tmp_path, seeds=[1, 2], stages=("guided-grasp", "autonomous-grasp"))
    docs = {a.trial_id: {"guided-grasp": grasp_doc(6, 6),
                         "autonomous-grasp": dict(grasp_doc(4, 3, n=5), tree="autonomous")},
            b.trial_id: {"guided-grasp": grasp_doc(3, 2)}}
    results = {a.trial_id: _result(a),
               b.trial_id: _result(b, "failed", failed_stage="autonomous-grasp")}
    figs = {f["id"]: f for f in sweep.summarise_figures([a, b], results, docs)}
    assert [e["k"] for e in figs["guided-grasp:judged"]["per_seed"]] == [6, 3]
    assert [e["k"] for e in figs["autonomous-grasp:judged"]["per_seed"]] == [4]
    assert [e["k"] for e in figs["autonomous-grasp:completed"]["per_seed"]] == [1, 0]
    assert list(figs)[:2] == ["guided-grasp:completed", "guided-grasp:judged"]  # by stage


def test_figures_are_per_grid_point(tmp_path: Path) -> None:
    trials = _trials(tmp_path, seeds=[1, 2], grid={"orientations": ["3", "6"]})
    docs = {t.trial_id: {"guided-grasp": grasp_doc(int(dict(t.grid)["orientations"]) - 1, 0,
                                                   n=int(dict(t.grid)["orientations"]))}
            for t in trials}
    figs = sweep.summarise_figures(trials, {t.trial_id: _result(t) for t in trials}, docs)
    judged = {f["grid_label"]: f for f in figs if f["name"] == "judged"}
    assert set(judged) == {"orientations=3", "orientations=6"}
    assert judged["orientations=6"]["pooled"]["mean"] == pytest.approx(10 / 12)
    assert len(judged["orientations=3"]["per_seed"]) == 2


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


def test_plots_survive_an_interval_a_rounding_error_past_its_mean(tmp_path) -> None:
    """59/60 over ten seeds once put the t interval's low 2e-16 above the mean; the plot
    must still be drawn (and with it the summary's PNG)."""
    from orchestrator.sweep import write_plots

    iv = {"mean": 1.0, "low": 1.0000000000000002, "high": 1.0000000000000002, "n": 3,
          "method": "t"}
    fig = {"id": "guided-grasp:judged", "stage": "guided-grasp", "name": "judged",
           "kind": "rate", "grid_label": "-", "grid": {}, "interval": iv, "pooled": iv,
           "per_seed": [{"seed": 100 + i, "k": 6, "n": 6, "rate": 1.0} for i in range(3)]}
    val = dict(fig, name="wall_s", kind="value", per_seed=[{"seed": 100, "value": 1.0}])
    paths = write_plots(tmp_path, [fig, val])
    assert [p.name for p in paths] == ["success_rates.png", "values.png"]
    assert all(p.stat().st_size > 1000 for p in paths)


def test_grasp_and_detector_figures_carry_truth_agreement_and_the_paper_detector() -> None:
    from orchestrator.sweep import grasp_figures, train_figures

    doc = {"n": 5, "successes": 3, "lifted": 2, "agreement": 0.8, "unreachable": 1,
           "episodes": [{"lifted": True}, {"lifted": True}, {"lifted": False},
                        {"lifted": False}, {"lifted": False}]}
    by = {m.name: m for m in grasp_figures(doc)}
    assert (by["lifted"].k, by["lifted"].n) == (2, 5)
    assert (by["agreement"].k, by["agreement"].n) == (4, 5)
    assert (by["unreachable"].k, by["unreachable"].n) == (1, 5)
    t = {m.name: m for m in train_figures({"sets": {"novel": {
        "f1": 0.8, "precision": 0.7, "recall": 0.9, "compare": {"f1": 0.4}}}})}
    assert t["f1[novel]"].value == 0.8 and t["compare_f1[novel]"].value == 0.4


def test_first_try_figures_with_and_without_retries() -> None:
    from orchestrator.sweep import grasp_figures

    with_tries = {"mode": "retarget", "n": 5, "lifted": 3, "first_try_lifted": 2,
                  "episodes": [{"tries": [{}]}]}
    old = {"mode": "retarget", "n": 5, "lifted": 3, "episodes": [{"lifted": True}]}
    guided = {"n": 3, "lifted": 3, "episodes": [{"lifted": True}]}
    first = [{m.name: m for m in grasp_figures(d)}.get("first_try_lifted")
             for d in (with_tries, old, guided)]
    assert (first[0].k, first[1].k) == (2, 3) and first[2] is None


def test_an_evaluation_over_objects_gives_per_object_and_reachable_figures() -> None:
    from orchestrator.sweep import extract

    doc = {"mode": "fit", "n": 6, "lifted": 2, "unreachable": 2, "first_try_lifted": 1,
           "by_object": {"pitcher": {"n": 3, "lifted": 2, "first_try_lifted": 1,
                                     "unreachable": 0},
                         "bucket": {"n": 3, "lifted": 0, "first_try_lifted": 0,
                                    "unreachable": 2}}}
    by = {m.name: m for m in extract("autonomous-grasp", doc)}
    assert (by["lifted_of_reachable"].k, by["lifted_of_reachable"].n) == (2, 4)
    assert (by["lifted[pitcher]"].k, by["lifted[pitcher]"].n) == (2, 3)
    assert (by["unreachable[bucket]"].k, by["unreachable[bucket]"].n) == (2, 3)
    assert "by_object" not in by
