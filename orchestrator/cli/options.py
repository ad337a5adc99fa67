"""The option groups of ``scaffold run``'s stages, and the stages themselves.

parser.py builds the command tree from these; each stage's parser holds only the options
that stage reads. The choices mirror the stages' constants (tests/unit/test_cli_help.py
checks they agree), so building a parser imports no stage module.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

from orchestrator.cli.common import finite_float, float_list, name_list, parse_xy, positive_int

SERVICES = ("sim", "perception", "force_control", "affordance", "imitation")
GRASP_STAGES = ("calibrate", "guided-grasp", "train-handles", "autonomous-grasp", "self-explore")
IMITATION_STAGES = ("explore", "observe-demo", "imitate", "curriculum", "imitation-eval")
STAGES = GRASP_STAGES + IMITATION_STAGES
# the stages' constants (orchestrator/stages/, services/contracts/keys/affordance.py)
GRASP_MODES = ("lookup", "retarget", "fit")
IMITATION_MODES = ("imitation", "emulation", "auto")
DETECTORS = ("shape", "paper")
GUIDED_YAWS_N = 3  # len(orchestrator.stages.grasping.GUIDED_YAWS)
EXPLORE_SHAPES = ("sphere", "cylinder", "lying_cylinder", "box")
EXPLORE_AREAS = ("table", "spot")
EXPLORE_ACTS = "push,grasp+grasp+release,push,grasp+release,push,grasp+grasp+release,grasp+push"
EXPLORE_TRIALS = 32  # explore's own default (orchestrator/stages/explore.py)
SELF_EXPLORE_TRIALS = 60
HELD_OUT_SEEDS = "100-119"  # imitation-eval's default; development uses seeds below 100

Adder = Callable[[argparse.ArgumentParser], None]

def _json(p: argparse.ArgumentParser, text: str = "print one JSON document on stdout "
          "(progress goes to stderr)") -> None:
    p.add_argument("--json", action="store_true", help=text)


# --- option groups of the stages -----------------------------------------------------------------


def _run_base(p: argparse.ArgumentParser) -> None:
    """Every stage: the sweep gives these to each stage it runs."""
    _json(p)
    p.add_argument("--seed", type=int, default=0, help="the run's seed (scene, caregiver)")
    p.add_argument("--runs-dir", default="runs", help="where runs/<timestamp>/ go")
    p.add_argument("--no-report", action="store_true", help="write no runs/<timestamp>/")


def _motion(p: argparse.ArgumentParser) -> None:
    p.add_argument("--motion-timeout", type=float, default=180.0,
                   help="seconds per reach / replay before it is cancelled")


def _learner(p: argparse.ArgumentParser) -> None:
    p.add_argument("--learner", help="learner name (default scaffold)")


def _detector(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tau", type=finite_float,
                   help="handle threshold (default: the learner's automatic tau)")
    p.add_argument("--detector", choices=DETECTORS, default=None,
                   help="handle detector to train: shape (local geometry, the default) "
                        "or paper (distance histograms, paper 2.4)")


def _reach(p: argparse.ArgumentParser) -> None:
    """The object and how a reach is judged: every stage that grasps."""
    p.add_argument("--object", default="mug", help="bundled name or URDF path")
    p.add_argument("--xy", type=parse_xy, default=(0.0, 0.0), metavar="DX,DY",
                   help="offset in metres from the default object spot")
    p.add_argument("--lift-m", type=finite_float, help="how high a grasp lifts, metres")
    p.add_argument("--rise-m", type=finite_float, default=0.03,
                   help="perceived rise that counts as lifted off the table")
    p.add_argument("--allow-tare", action="store_true",
                   help="follow pushes on a tare instead of calibrating the wrench model first")
    _motion(p)


def _training_yaws(p: argparse.ArgumentParser) -> None:
    p.add_argument("--orientations", type=positive_int, default=GUIDED_YAWS_N,
                   help="how many training orientations")
    p.add_argument("--yaw-start", type=finite_float, default=None, metavar="DEG",
                   help="spread --orientations over the full turn from here (default: over "
                        "the yaws this arm can hook: 45,150,180 for 3)")
    p.add_argument("--yaws", type=float_list, metavar="D1,D2,...",
                   help="explicit training orientations (overrides --orientations)")


def _evaluation(p: argparse.ArgumentParser, *, modes: tuple[str, ...] = GRASP_MODES,
                mode_help: str = "how an autonomous grasp places the hand") -> None:
    """An autonomous evaluation: autonomous-grasp, and the learning curves' points."""
    p.add_argument("--eval-yaws", type=float_list, metavar="D1,D2,...",
                   help="the fixed evaluation orientations (default 15,30,60,165,195: each "
                        ">= 15 deg from every default training yaw)")
    p.add_argument("--eval-objects", metavar="O1,O2,...",
                   help="grasp each of these objects (names, URDF paths; 'novel', 'training' "
                        "= a bundled set) at every --eval-yaws instead of --object")
    p.add_argument("--mode", choices=modes, default="retarget", help=mode_help)
    p.add_argument("--grasp-retries", type=int, default=2, choices=range(0, 6),
                   metavar="N", help="after a failure the robot judged, look again and try "
                                     "the next candidate, N times at most")
    _detector(p)


def _curve(p: argparse.ArgumentParser) -> None:
    p.add_argument("--eval-every", type=int, default=0,
                   help="train and evaluate after every K trials (the learning curve)")
    p.add_argument("--stop-at", type=finite_float, default=0.8, metavar="RATE",
                   help="a learning curve stops once a point's ground-truth rate reaches "
                        "RATE (default 0.8; above 1: never)")


def _teach(p: argparse.ArgumentParser) -> None:
    p.add_argument("--teach", metavar="O1,O2,...",
                   help="the caregiver teaches on these objects (names, URDF paths; "
                        "'training' = the bundled training set), each at --per-object of the "
                        "training yaws; autonomous stages still use --object")
    p.add_argument("--per-object", type=positive_int, default=None,
                   help="with --teach: guided grasps per object (default: every training yaw)")


def _explore(p: argparse.ArgumentParser) -> None:
    p.add_argument("--trials", type=positive_int, default=EXPLORE_TRIALS,
                   help=f"explore episodes (default {EXPLORE_TRIALS})")
    p.add_argument("--explore-shapes", metavar="S1,S2,...",
                   help=f"explore: objects, cycled (default {','.join(EXPLORE_SHAPES)})")
    p.add_argument("--explore-area", choices=EXPLORE_AREAS, default="table",
                   help="explore: where episodes put the object (default table: anywhere "
                        "reachable and in view; spot: within 5 cm of the default spot)")
    p.add_argument("--explore-acts", metavar="A,B+C,...",
                   help=f"explore: what an episode does, cycled (default {EXPLORE_ACTS})")


def _settle(p: argparse.ArgumentParser) -> None:
    p.add_argument("--settle-s", type=float, default=None, metavar="S",
                   help="wall seconds to let objects come to rest after a spawn or a behaviour "
                        "(default 0.6)")


def _tutor(p: argparse.ArgumentParser, *, demo: bool = True, demo_required: bool = False,
           reuse: bool = True) -> None:
    """A demonstration and its presentation: observe-demo, imitate, curriculum."""
    if demo:
        p.add_argument("--demo", required=demo_required, metavar="NAME|PATH",
                       help="a bundled demonstration (scaffold demos) or a demo JSON file")
    if reuse:
        p.add_argument("--reuse", action="store_true",
                       help="imitate the cached observation of this demo instead of observing "
                            "again")
    _settle(p)
    p.add_argument("--tutor-hand", action="store_true",
                   help="the tutor's hand is visible (black, as in the paper) and hides part of "
                        "the object while it demonstrates")


def _imitation_mode(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", dest="imitate_mode", choices=IMITATION_MODES, default=None,
                   help="imitation (through the sub-goals), emulation (the goal only), "
                        "auto (imitation, else emulation)")
    p.add_argument("--retries", type=int, default=2,
                   help="re-plans of a missed sub-goal before going on")


# --- scaffold run STAGE --------------------------------------------------------------------------


CAMERA_GRIDS = ("fine", "coarse")


def camera_grid(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera-grid", choices=CAMERA_GRIDS, default="fine",
                   help="marker poses for the camera fit: fine (19, the default) or coarse "
                        "(9: the grid's corners and centre, about half the time)")


def _stage_calibrate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--wrench-poses", type=int, help="orientations for the wrench fit")
    camera_grid(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--camera-only", action="store_true", help="the camera extrinsic only")
    g.add_argument("--wrench-only", action="store_true", help="the wrench model only")


def _stage_guided(p: argparse.ArgumentParser) -> None:
    _reach(p)
    _training_yaws(p)
    _teach(p)
    _evaluation(p)
    _curve(p)


def _stage_train(p: argparse.ArgumentParser) -> None:
    _learner(p)
    _detector(p)
    _motion(p)
    p.add_argument("--kinds", type=name_list, default=["guided"],
                   help="experience kinds to train on (default guided)")
    p.add_argument("--objects", type=name_list,
                   help="objects to score (default: every handled object)")
    p.add_argument("--detect-yaws", type=float_list, metavar="D1,D2,...",
                   help="scoring yaws (default 30)")
    p.add_argument("--no-score", action="store_true", help="train only")


def _stage_autonomous(p: argparse.ArgumentParser) -> None:
    _reach(p)
    _learner(p)
    _evaluation(p)


def _stage_self_explore(p: argparse.ArgumentParser) -> None:
    _reach(p)
    _training_yaws(p)
    _evaluation(p)
    _curve(p)
    p.add_argument("--trials", type=positive_int, default=SELF_EXPLORE_TRIALS,
                   help=f"self-exploration reaches (default {SELF_EXPLORE_TRIALS})")


def _stage_explore(p: argparse.ArgumentParser) -> None:
    _explore(p)
    _settle(p)
    _motion(p)


def _stage_observe(p: argparse.ArgumentParser) -> None:
    _tutor(p, reuse=False)
    _motion(p)


def _stage_imitate(p: argparse.ArgumentParser) -> None:
    _tutor(p)
    _imitation_mode(p)
    _motion(p)


def _stage_curriculum(p: argparse.ArgumentParser) -> None:
    """Everything the curriculum forwards to its stages."""
    _reach(p)
    _training_yaws(p)
    _teach(p)
    _learner(p)
    _evaluation(p, modes=GRASP_MODES + IMITATION_MODES,
                mode_help="the grasp stages': lookup|retarget|fit; imitate's: "
                          "imitation|emulation|auto")
    _curve(p)
    _explore(p)
    p.add_argument("--demo", metavar="NAME|PATH", default=None,
                   help="the demonstration to observe and imitate (default fig8)")
    _tutor(p, demo=False, reuse=False)
    p.add_argument("--retries", type=int, default=2,
                   help="re-plans of a missed sub-goal before going on")
    p.add_argument("--camera-hz", type=float, default=5.0,
                   help="camera rate between recordings (default 5 Hz)")


def _stage_imitation_eval(p: argparse.ArgumentParser) -> None:
    _imitation_mode(p)
    _tutor(p, demo=False, reuse=False)
    _motion(p)
    p.add_argument("--seeds", metavar="SEEDS", default=None,
                   help="one generated demonstration (random:SEED) per seed, each shown with "
                        "and without pauses, with its own tutor seed; e.g. 100-109 or 100,105 "
                        f"(default {HELD_OUT_SEEDS}, held out: development uses seeds below "
                        "100). On Dask, one demonstration per trial: "
                        "`scaffold sweep explore,imitation-eval --seeds 100-119`")
    p.add_argument("--n", type=int, default=None,
                   help="instead of --seeds, the N seeds from --seed")
    p.add_argument("--observe-only", action="store_true",
                   help="pause detection only (the demos with pauses)")


RUN_STAGES: dict[str, tuple[str, str, Adder]] = {
    "calibrate": ("wrench compensation and camera-to-robot transform, as a tree",
                  "orchestrator.cli.grasp:calibrate", _stage_calibrate),
    "guided-grasp": ("caregiver-guided grasps (paper 2.3); --eval-every: the learning curve",
                     "orchestrator.cli.grasp:guided", _stage_guided),
    "train-handles": ("train the handle detector, score it on training and novel objects",
                      "orchestrator.cli.grasp:train", _stage_train),
    "autonomous-grasp": ("grasps alone at the evaluation yaws (paper 2.5)",
                         "orchestrator.cli.grasp:autonomous", _stage_autonomous),
    "self-explore": ("the baseline: random reaches, no caregiver, learner self",
                     "orchestrator.cli.grasp:self_explore", _stage_self_explore),
    "explore": ("push and grasp shapes, learn the effect model",
                "orchestrator.cli.imitation:explore", _stage_explore),
    "observe-demo": ("watch a demonstration: pauses, sub-goals (cached for --reuse)",
                     "orchestrator.cli.imitation:observe", _stage_observe),
    "imitate": ("observe a demonstration (or --reuse it) and imitate it",
                "orchestrator.cli.imitation:imitate_stage", _stage_imitate),
    "curriculum": ("every stage in order, each skipped when its result is stored",
                   "orchestrator.cli.curriculum:run", _stage_curriculum),
    "imitation-eval": ("generated demonstrations with and without pauses: success, pause F1",
                       "orchestrator.cli.imitation_eval:run", _stage_imitation_eval),
}
assert tuple(RUN_STAGES) == STAGES
