"""Seeded random demonstrations: deterministic, valid, varied, reachable, loadable by name."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from services.common.errors import BadRequest
from services.common.geometry import look_at
from services.contracts.demo import (
    rest_height,
    to_jsonable,
    true_subgoals,
    validate_demo,
)
from services.contracts.scene import REACH_POLYGON, reachable
from services.evaluation import random_demos as rd
from services.evaluation.random_demos import random_demo
from services.sim.config import SimConfig
from services.sim.tutor import visible_mask

SEEDS = range(200)
EXPLORED = {"ball": [0.035], "cube": [0.05], "upright_cylinder": [0.03, 0.10],
            "lying_cylinder": [0.03, 0.10]}


def kind_of(obj: dict) -> str:
    if obj["shape"] == "sphere":
        return "ball"
    if obj["shape"] == "box":
        return "cube"
    return "lying_cylinder" if obj["lying"] else "upright_cylinder"


@pytest.fixture(scope="module")
def demos() -> list[dict]:
    return [random_demo(s) for s in SEEDS]


def test_the_seed_decides_the_demo(demos: list[dict]) -> None:
    for s in range(0, 200, 17):
        assert json.dumps(to_jsonable(random_demo(s))) == json.dumps(to_jsonable(demos[s]))
    texts = {json.dumps(to_jsonable(d)["waypoints"]) + json.dumps(to_jsonable(d)["object"])
             for d in demos}
    assert len(texts) == len(demos)  # no two seeds of 200 alike


def test_every_demo_validates_as_a_file_would(demos: list[dict]) -> None:
    for d in demos:
        again = validate_demo(json.loads(json.dumps(to_jsonable(d))))
        assert json.dumps(to_jsonable(again)) == json.dumps(to_jsonable(d))


def test_objects_subgoals_and_out_of_view_ends_are_all_covered(demos: list[dict]) -> None:
    kinds = [kind_of(d["object"]) for d in demos]
    assert set(kinds) == set(rd.KINDS) and min(kinds.count(k) for k in rd.KINDS) >= 30
    n = [len(d["waypoints"]) for d in demos]
    assert set(n) == {2, 3, 4}
    ov = [[w["out_of_view"] for w in d["waypoints"]] for d in demos]
    assert not any(any(o[:-1]) for o in ov)  # only an end leaves the view
    assert 0.15 <= np.mean([o[-1] for o in ov]) <= 0.45
    # sizes and masses beyond the explored ones, both ways, for every kind
    for k, explored in EXPLORED.items():
        sizes = np.array([d["object"]["size"][:len(explored)] for d, kk in
                          zip(demos, kinds, strict=True) if kk == k])
        assert (sizes.min(axis=0) < explored).all() and (sizes.max(axis=0) > explored).all()
    masses = np.array([d["object"]["mass"] for d in demos])
    assert masses.min() < 0.05 and masses.max() > 0.2


def test_starts_spread_over_the_reachable_area_and_every_subgoal_stays_in_it(
        demos: list[dict]) -> None:
    cfg = SimConfig()
    cam = look_at(cfg.camera_eye, cfg.camera_target)
    starts = np.array([true_subgoals(d)[0]["position"][:2] for d in demos])
    assert reachable(starts).all()
    lo, hi = REACH_POLYGON.min(axis=0), REACH_POLYGON.max(axis=0)
    assert (starts.min(axis=0) < lo + 0.05).all() and (starts.max(axis=0) > hi - 0.05).all()
    # every cell of a 3 x 3 split of the area's box that the area covers holds a start
    cells = {tuple(c) for c in np.floor((starts - lo) / (hi - lo) * 3).astype(int)}
    assert len(cells) >= 8
    for d in demos:
        h = rest_height(d["object"])
        sg = true_subgoals(d)
        vis = np.array([s["position"] for s in sg if not s["out_of_view"]])
        assert reachable(vis[:, :2]).all(), d["name"]
        assert (vis[:, 0] >= 0.45).all()  # well clear of the robot's column and shoulder
        assert (vis[:, 2] >= h - 1e-9).all() and (vis[:, 2] - h).max() <= 0.20 + 1e-9
        # the camera sees each visible sub-goal's object whole (centre and top)
        assert visible_mask(np.vstack([vis, vis + [0, 0, h]]), cfg, cam).all(), d["name"]
        moves = np.linalg.norm(np.diff(np.array([s["position"] for s in sg]), axis=0), axis=1)
        assert moves.min() >= rd.MOVE_M[0] - 0.002, d["name"]  # millimetre rounding
        if sg[-1]["out_of_view"]:
            assert d["waypoints"][-1]["move"][1] <= -0.3  # towards the near (right) edge


def test_the_arm_reaches_the_extreme_subgoals_with_the_behaviours_hand_pose(
        demos: list[dict]) -> None:
    """The kinematic model, as force_control's grasp would: the palm at the object's right
    side (and the approach point 8 cm further right), sideways, from HOME."""
    from services.common import robot_model as rm
    from services.force_control.behaviors import R_SIDE
    from services.force_control.kinematics import DlsIk, Kinematics, RobotSpec, solve_ik

    pts = []
    for d in demos:
        half_y = rest_height(d["object"]) if d["object"]["shape"] != "cylinder" or not \
            d["object"]["lying"] else d["object"]["size"][1] / 2
        if d["object"]["shape"] == "cylinder" and not d["object"]["lying"]:
            half_y = d["object"]["size"][0]
        pts += [(s["position"], half_y) for s in true_subgoals(d) if not s["out_of_view"]]
    xyz = np.array([p for p, _ in pts])
    pick = {int(np.argmin(xyz[:, 0])), int(np.argmax(xyz[:, 0])), int(np.argmin(xyz[:, 1])),
            int(np.argmax(xyz[:, 1])), int(np.argmax(xyz[:, 2])),
            int(np.argmax(xyz[:, 1] - 2.0 * xyz[:, 0])),  # the near-left cut of the area
            int(np.argmin(xyz[:, 1] + xyz[:, 0]))}
    with Kinematics(RobotSpec.from_robot_model()) as kin:
        ik = DlsIk(kin)
        for i in sorted(pick):
            c, half_y = pts[i]
            palm = np.array([c[0] - 0.02, c[1] - half_y - 0.015, max(c[2] + 0.01, 0.045)])
            for p in (palm, palm + [-0.04, -0.08, 0.04]):
                _q, pe, re = solve_ik(ik, rm.ARM_HOME_Q, p, R_SIDE, iters=300)
                assert pe < 0.01 and re < 0.1, (c.round(3).tolist(), p.round(3).tolist(), pe)


def test_the_continuous_presentation_is_the_same_path_without_subgoal_pauses() -> None:
    for s in range(30):
        a, b = random_demo(s, pauses=True), random_demo(s, pauses=False)
        wa, wb = a["waypoints"], b["waypoints"]
        assert len(wa) == len(wb)
        assert to_jsonable(a)["object"] == to_jsonable(b)["object"]
        for x, y in zip(wa, wb, strict=True):
            assert np.array_equal(x["move"], y["move"]) and x["duration"] == y["duration"]
            assert x["out_of_view"] == y["out_of_view"]
        assert all(w["pause"] == 0.0 for w in wb) and wa[-1]["pause"] == 0.0
        assert all(0.8 <= w["pause"] < min(a["initial_pause"], a["final_pause"])
                   for w in wa[:-1])
        assert (a["initial_pause"], a["final_pause"]) == (b["initial_pause"], b["final_pause"])
        assert np.array_equal(a["start"], b["start"])


def test_random_names_load_through_the_evaluation_loader() -> None:
    load_demo = rd.load_demo
    d = load_demo("random:123")
    assert d["name"] == "random:123"
    assert json.dumps(to_jsonable(d)) == json.dumps(to_jsonable(random_demo(123)))
    c = load_demo("random:123:continuous")
    assert c["name"] == "random:123:continuous" and all(w["pause"] == 0 for w in
                                                        c["waypoints"])
    assert json.dumps(to_jsonable(load_demo("random:123:pauses"))["waypoints"]) == json.dumps(
        to_jsonable(d)["waypoints"])
    for bad in ("random:", "random:x", "random:-1", "random:5:slow", "random:1:2:3"):
        with pytest.raises(BadRequest) as info:
            load_demo(bad)
        assert info.value.field == "demo" and "random:" in info.value.message
    assert load_demo("fig8")["name"] == "fig8"  # any other name: the demo format's loader


def test_options_narrow_the_draw_and_bad_ones_name_themselves() -> None:
    balls = [random_demo(s, kinds=("ball",), n_subgoals=(4, 4), out_of_view_p=0.0)
             for s in range(10)]
    assert all(d["object"]["shape"] == "sphere" and len(d["waypoints"]) == 4
               and not d["waypoints"][-1]["out_of_view"] for d in balls)
    with pytest.raises(BadRequest) as info:
        random_demo(1, kinds=("pyramid",))
    assert "kinds" in info.value.message
    with pytest.raises(BadRequest) as info:
        random_demo(1, n_subgoals=(3, 2))
    assert "n_subgoals" in info.value.message


def test_imitation_eval_seeds_default_to_the_held_out_ones() -> None:
    from orchestrator.cli.common import StageFailed
    from orchestrator.cli.imitation_eval import eval_seeds
    from orchestrator.cli.parser import build_parser

    parser = build_parser()
    args = parser.parse_args(["run", "imitation-eval"])
    seeds = eval_seeds(args)
    assert seeds == list(range(100, 120)) and min(seeds) >= 100
    args = parser.parse_args(["run", "imitation-eval", "--seeds", "100-102,150"])
    assert eval_seeds(args) == [100, 101, 102, 150]
    args = parser.parse_args(["run", "imitation-eval", "--n", "2", "--seed", "7"])
    assert eval_seeds(args) == [7, 8]
    for argv in (["--seeds", "5-3"], ["--seeds", "x"], ["--seeds", "1", "--n", "2"],
                 ["--n", "0"]):
        with pytest.raises(StageFailed) as info:
            eval_seeds(parser.parse_args(["run", "imitation-eval", *argv]))
        assert "--seeds" in str(info.value) or "--n" in str(info.value)
    assert isinstance(args, argparse.Namespace)


def test_a_sweep_trial_evaluates_its_own_seeds_demonstration(tmp_path) -> None:
    from orchestrator import sweep
    from orchestrator.cli.parser import stage_parsers

    trials = sweep.build_trials(["explore", "imitation-eval"], [105], {}, {}, stage_parsers(),
                                out_dir=tmp_path, sweep_id="t", base_env={},
                                stage_timeout_s=10.0, startup_timeout_s=10.0, topology=None,
                                config=None, cwd=str(tmp_path))

    class Stack:
        ns, endpoint = "n", "tcp/127.0.0.1:1"

    argv = sweep.stage_argv(trials[0], "imitation-eval", Stack(), tmp_path)
    assert argv[argv.index("--seeds") + 1] == "105" and argv[argv.index("--seed") + 1] == "105"
    assert "--seeds" not in sweep.stage_argv(trials[0], "explore", Stack(), tmp_path)
    with pytest.raises(sweep.SweepUsageError):
        sweep.stage_flags("seeds", "1-3", {"imitation-eval": stage_parsers()["imitation-eval"]})
