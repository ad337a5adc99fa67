"""The parser: every help renders, each stage shows only its own options, every handler
resolves, and the parser's copies of the stages' constants agree with the stages."""

from __future__ import annotations

import argparse
import io
import subprocess
import sys

import pytest

from orchestrator.cli.app import main, resolve
from orchestrator.cli.parser import build_parser, stage_parsers
from tests.unit.conftest import FakeConnector
from tests.unit.fake_stack import FakeStack

COMMANDS = ("up", "down", "status", "logs", "state", "config", "objects", "scene", "perceive",
            "calibrate", "demo", "run", "detect-handles", "grasp", "imitate", "demos", "sweep")


def _parsers(p: argparse.ArgumentParser):
    yield p
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _parsers(sub)


def _options(p: argparse.ArgumentParser) -> set[str]:
    return {o for a in p._actions for o in a.option_strings}


def test_every_help_renders() -> None:
    seen = 0
    for p in _parsers(build_parser()):
        assert p.format_help()
        seen += 1
    assert seen > 10


def test_every_option_has_help() -> None:
    missing = {(p.prog, a.option_strings[0]) for p in _parsers(build_parser())
               for a in p._actions if a.option_strings and not a.help}
    assert not missing, sorted(missing)


def test_every_handler_resolves_to_a_function() -> None:
    handlers = {p.get_default("handler") for p in _parsers(build_parser())} - {None}
    assert len(handlers) > 20
    for h in handlers:
        assert callable(resolve(h)), h


def test_top_level_help_lists_every_command() -> None:
    text = build_parser().format_help()
    for name in COMMANDS:
        assert f"    {name}" in text, name
    run = stage_parsers()
    run_help = next(s for s in _parsers(build_parser()) if s.prog == "scaffold run")
    for stage in run:
        assert stage in run_help.format_help(), stage


@pytest.mark.parametrize("stage, absent", [
    ("guided-grasp", ["--demo", "--trials", "--camera-only", "--explore-shapes", "--seeds",
                      "--learner", "--kinds"]),
    ("explore", ["--teach", "--object", "--mode", "--orientations", "--demo", "--tau"]),
    ("calibrate", ["--object", "--motion-timeout", "--learner", "--demo"]),
    ("train-handles", ["--object", "--teach", "--mode", "--trials"]),
    ("autonomous-grasp", ["--teach", "--orientations", "--trials", "--eval-every"]),
    ("self-explore", ["--teach", "--learner", "--demo"]),
    ("observe-demo", ["--object", "--mode", "--reuse", "--seeds"]),
    ("imitate", ["--object", "--seeds", "--camera-hz"]),
    ("imitation-eval", ["--demo", "--object", "--reuse"]),
])
def test_each_stage_shows_only_its_own_options(stage: str, absent: list[str]) -> None:
    p = stage_parsers()[stage]
    text = p.format_help()
    for opt in absent:
        assert opt not in _options(p) and f"{opt} " not in text, (stage, opt)
    for opt in ("--seed", "--json", "--runs-dir", "--no-report", "--no-launch", "--set"):
        assert opt in _options(p), (stage, opt)  # the sweep gives these to every stage


def test_the_curriculum_takes_what_it_forwards() -> None:
    own = _options(stage_parsers()["curriculum"])
    for stage in ("guided-grasp", "autonomous-grasp", "explore"):
        assert _options(stage_parsers()[stage]) <= own, stage
    assert {"--demo", "--retries", "--settle-s", "--tutor-hand", "--camera-hz"} <= own


def test_per_stage_defaults_without_reparsing() -> None:
    p = build_parser()
    assert p.parse_args(["run", "explore"]).trials == 32
    assert p.parse_args(["run", "self-explore"]).trials == 60
    assert p.parse_args(["run", "curriculum"]).trials == 32  # its explore stage's
    assert p.parse_args(["run", "explore", "--trials", "5"]).trials == 5
    assert p.parse_args(["run", "curriculum", "--mode", "auto"]).mode == "auto"
    assert p.parse_args(["run", "imitate", "--mode", "emulation"]).imitate_mode == "emulation"
    with pytest.raises(SystemExit):
        p.parse_args(["run", "guided-grasp", "--mode", "auto"])


def test_the_parsers_constants_are_the_stages() -> None:
    from orchestrator.cli import options as cli_options
    from orchestrator.stages import explore, grasping, imitation
    from services.contracts.keys.affordance import DETECTORS

    assert cli_options.GRASP_MODES == grasping.MODES
    assert cli_options.IMITATION_MODES == imitation.MODES
    assert cli_options.GUIDED_YAWS_N == len(grasping.GUIDED_YAWS)
    assert cli_options.DETECTORS == DETECTORS
    assert cli_options.EXPLORE_SHAPES == explore.SHAPE_NAMES
    assert cli_options.EXPLORE_AREAS == explore.AREAS
    assert cli_options.EXPLORE_ACTS == ",".join("+".join(k) for k in explore.KINDS)
    assert cli_options.EXPLORE_TRIALS == explore.EXPLORE_TRIALS == explore.ExploreConfig().trials


def test_the_injected_connector_is_used_with_each_commands_needs() -> None:
    connect = FakeConnector(FakeStack())
    nowhere = ["--no-launch", "--endpoint", "tcp/127.0.0.1:1"]  # the stack's connector fails
    out = io.StringIO()
    assert main(["run", "guided-grasp", "--orientations", "1", "--no-report", "--json",
                 *nowhere], out=out, connect=connect) == 0
    assert connect.needs == [["sim", "perception", "force_control", "affordance"]]
    assert main(["detect-handles", "--object", "mug", "--json", *nowhere], out=io.StringIO(),
                connect=connect) == 0
    assert connect.needs[-1] == ["sim", "perception", "force_control", "affordance"]


def test_help_imports_no_command_module() -> None:
    code = ("import sys\nfrom orchestrator.cli.parser import build_parser\n"
            "build_parser().format_help()\n"
            "heavy = [m for m in sys.modules if m.startswith(('orchestrator.cli.grasp', "
            "'orchestrator.cli.imitation', 'orchestrator.cli.curriculum', 'orchestrator.stages',"
            " 'orchestrator.trees', 'py_trees', 'zenoh'))]\nprint(heavy)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == "[]"
