"""``scaffold sweep`` without processes: seeds, stages, ``--set``/``--grid``, trials."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from orchestrator import sweep
from orchestrator.cli.parser import STAGES, build_parser
from orchestrator.sweep import SweepUsageError
from services.common.config import load_config
from services.sim.config import SimConfig
from tests.unit.sweep_trials import PARSERS, _trials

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
