"""The stage trees against a fake stack at the bus seam (no zenoh, no processes)."""

from __future__ import annotations

import io

import numpy as np
import py_trees
import pytest
from py_trees.common import Status
from scipy.spatial.transform import Rotation

from orchestrator.stages.grasping import (
    GraspConfig,
    build_autonomous,
    build_guided,
    build_self_explore,
    curve_rates,
    evaluation_plan,
)
from orchestrator.stages.handles import DetectConfig, build_train, detect_initial
from orchestrator.trees import (
    LiveDisplay,
    Timeouts,
    board,
    new_namespace,
    read_board,
    run_tree,
)
from services.common.errors import ConfigError
from tests.unit.fake_stack import FakeStack


def run(build, initial: dict, fake: FakeStack, keys: list[str], out=None):
    ns = new_namespace("t")
    board(ns, initial)
    root = build(ns)
    result = run_tree(root, fake, out=out, period_s=0.001, tty=False)
    return result, read_board(ns, keys)


def fast(**kw) -> GraspConfig:
    return GraspConfig(timeouts=Timeouts(settle_s=0.01), **kw)


def test_guided_grasp_ticks_to_success_and_stores_every_attempt() -> None:
    fake = FakeStack()
    cfg = fast(yaws=(0.0, 120.0, 240.0))
    res, v = run(lambda ns: build_guided(ns, cfg), cfg.initial(), fake, ["episodes"])
    assert res.status == Status.SUCCESS, res.reason
    eps = v["episodes"]
    assert [e["yaw_deg"] for e in eps] == [0.0, 120.0, 240.0]
    assert all(e["success"] and e["lifted"] for e in eps)
    assert [e["kind"] for e in fake.experiences] == ["guided"] * 3
    exp = fake.experiences[0]
    assert exp["touch_points"].shape == (1, 3) and exp["trajectory"].shape == (50, 23)
    paths = fake.paths()
    reach = [c for c in fake.calls if c[1] == "reach_grasp_lift"][0][2]
    assert reach["admittance"] is True and np.allclose(reach["target"], [0.6, 0.0, 0.05])
    cg = [c[2] for c in fake.calls if c[1] == "caregiver/config"]
    assert cg[0]["enabled"] is True and cg[-1] == {"enabled": False}
    # the reach goes to the perceived centre: perception is asked before the reach
    assert paths.index("perception/snapshot") < paths.index("force_control/reach_grasp_lift")


def test_success_is_the_robots_perception_not_ground_truth() -> None:
    fake = FakeStack(lift_ok=lambda _p: False)
    fake.overrides[("sim", "gt/lifted")] = lambda _p: {"id": 7, "lifted": True,
                                                       "lift_height_m": 0.2, "touching": []}
    cfg = fast(yaws=(0.0,))
    res, v = run(lambda ns: build_guided(ns, cfg), cfg.initial(), fake, ["episodes"])
    assert res.status == Status.SUCCESS
    ep = v["episodes"][0]
    assert ep["success"] is False and ep["lifted"] is True  # judged apart
    assert fake.experiences[0]["success"] is False
    assert fake.experiences[0]["meta"]["lifted_gt"] is True


def test_a_failing_reply_fails_the_tree_with_its_reason() -> None:
    fake = FakeStack()
    cfg = fast(object="zz", yaws=(0.0,))
    res, _ = run(lambda ns: build_guided(ns, cfg), cfg.initial(), fake, [])
    assert res.status == Status.FAILURE
    assert "spawn" in res.reason and "unknown object 'zz'" in res.reason
    # retried once (Retry decorator), then gave up
    assert fake.paths().count("sim/scene/spawn") == 2


def test_uncalibrated_camera_runs_the_calibration_first() -> None:
    fake = FakeStack(calibrated=False)
    cfg = fast(yaws=(0.0,))
    res, _ = run(lambda ns: build_guided(ns, cfg), cfg.initial(), fake, [])
    # the fake cannot calibrate: calibration is attempted (and fails) before any grasp
    assert res.status == Status.FAILURE and "calibrate (wrench)" in res.reason
    assert "force_control/reach_grasp_lift" not in fake.paths()
    assert "force_control/compensation/calibrate" in fake.paths()
    fake = FakeStack(calibrated=False)
    cfg = fast(yaws=(0.0,), admittance=False)  # no pushes to follow: the camera only
    res, _ = run(lambda ns: build_guided(ns, cfg), cfg.initial(), fake, [])
    assert res.status == Status.FAILURE and "calibrate (camera)" in res.reason
    assert "force_control/compensation/calibrate" not in fake.paths()
    assert ("sim", "hand/led", {"on": True}) in fake.calls


def test_autonomous_without_a_detector_names_the_command_to_run() -> None:
    fake = FakeStack(learners=())
    cfg = fast()
    res, _ = run(lambda ns: build_autonomous(ns, cfg), cfg.initial(), fake, [])
    assert res.status == Status.FAILURE and "scaffold run guided-grasp" in res.reason
    assert "affordance/train" not in fake.paths()


def test_autonomous_trains_the_detector_first_when_experiences_exist() -> None:
    fake = FakeStack(learners=())
    gcfg = fast(yaws=(0.0,))
    run(lambda ns: build_guided(ns, gcfg), gcfg.initial(), fake, [])
    cfg = fast(eval_yaws=(0.0,))
    res, v = run(lambda ns: build_autonomous(ns, cfg), cfg.initial(), fake, ["evaluation"])
    assert res.status == Status.SUCCESS, res.reason
    paths = fake.paths()
    assert paths.index("affordance/train") < paths.index("affordance/classify")


def test_an_evaluation_over_several_objects_spawns_each_at_every_yaw() -> None:
    fake = FakeStack()
    objs, yaws = evaluation_plan(("mug", "pan"), (15.0, 60.0))
    assert objs == ("mug", "mug", "pan", "pan") and yaws == (15.0, 60.0, 15.0, 60.0)
    cfg = fast(eval_objects=objs, eval_yaws=yaws)
    res, v = run(lambda ns: build_autonomous(ns, cfg), cfg.initial(), fake, ["evaluation"])
    assert res.status == Status.SUCCESS, res.reason
    spawned = [(c[2]["object"], c[2]["yaw_deg"]) for c in fake.calls if c[1] == "scene/spawn"]
    assert spawned == list(zip(objs, yaws, strict=True))
    assert [r["object"] for r in v["evaluation"]] == list(objs)
    with pytest.raises(ConfigError, match="eval_objects"):
        fast(eval_objects=("pan",), eval_yaws=(15.0, 60.0))


def test_a_learning_curve_needs_a_fresh_store() -> None:
    fake = FakeStack()
    gcfg = fast(yaws=(0.0,))
    run(lambda ns: build_guided(ns, gcfg), gcfg.initial(), fake, [])
    cfg = fast(yaws=(0.0, 180.0), eval_every=1)
    res, _ = run(lambda ns: build_guided(ns, cfg), cfg.initial(), fake, [])
    assert res.status == Status.FAILURE and "fresh --data-dir" in res.reason


def test_guided_grasp_with_a_scaffolded_curve() -> None:
    fake = FakeStack()
    cfg = fast(yaws=(0.0, 180.0), eval_every=1, eval_yaws=(0.0, 90.0), stop_at=1.5)
    res, v = run(lambda ns: build_guided(ns, cfg), cfg.initial(), fake, ["curve", "episodes"])
    assert res.status == Status.SUCCESS, res.reason
    assert [(p["trials"], p["rate"], p["n"]) for p in v["curve"]] == [(1, 1.0, 2), (2, 1.0, 2)]
    assert len(v["episodes"]) == 2
    assert [c[2]["kinds"] for c in fake.calls if c[1] == "train"] == [["guided"]] * 2


def test_autonomous_retarget_rotates_to_the_perceived_handle() -> None:
    fake = FakeStack()
    cfg = fast(mode="retarget", eval_yaws=(90.0,))
    res, v = run(lambda ns: build_autonomous(ns, cfg), cfg.initial(), fake, ["evaluation"])
    assert res.status == Status.SUCCESS, res.reason
    rt = [c[2] for c in fake.calls if c[1] == "retarget"]
    assert len(rt) == 1
    assert abs(rt[0]["yaw_rad"] - np.pi / 2) < 0.2  # handle at 90 deg, key at 0 deg
    assert np.allclose(rt[0]["pivot"], [0.6, 0.0, 0.05])
    replay = [c[2] for c in fake.calls if c[1] == "replay"][0]
    assert replay["close_on_touch"] is True
    assert [c[2]["enabled"] for c in fake.calls if c[1] == "caregiver/config"] == [False] * 2
    assert v["evaluation"][0]["success"] is True


def test_autonomous_fit_moves_the_taught_grasp_onto_the_seen_handle() -> None:
    """mode fit: the seen bar's pose against the taught one's (a mug at 0 deg): the move is
    the 90 deg turn; an unfollowable candidate gives way to the next; none is unreachable."""
    fake = FakeStack()
    cfg = fast(mode="fit", eval_yaws=(90.0,))
    res, v = run(lambda ns: build_autonomous(ns, cfg), cfg.initial(), fake, ["evaluation"])
    assert res.status == Status.SUCCESS, res.reason
    (rt,) = [c[2] for c in fake.calls if c[1] == "retarget"]
    turn = Rotation.from_matrix(rt["rotation"]).as_rotvec()
    assert abs(turn[2] - np.pi / 2) < 0.2 and np.linalg.norm(turn[:2]) < 0.1
    assert v["evaluation"][0]["plan"]["candidate"] == 1 and v["evaluation"][0]["success"]

    fake = FakeStack()
    errors = iter([0.05, 0.004])
    fake.overrides[("force_control", "retarget")] = lambda p: {
        "trajectory": np.asarray(p["trajectory"]), "max_error_m": next(errors)}
    res, v = run(lambda ns: build_autonomous(ns, cfg), cfg.initial(), fake, ["evaluation"])
    assert res.status == Status.SUCCESS and v["evaluation"][0]["plan"]["candidate"] == 2

    fake = FakeStack()
    fake.overrides[("force_control", "retarget")] = lambda p: {
        "trajectory": np.asarray(p["trajectory"]), "max_error_m": 0.06}
    res, v = run(lambda ns: build_autonomous(ns, cfg), cfg.initial(), fake, ["evaluation"])
    rec = v["evaluation"][0]
    assert res.status == Status.SUCCESS and rec["success"] is False and rec["unreachable"]
    assert "unreachable" in rec["reason"] and "force_control/replay" not in fake.paths()


def test_a_grasp_judged_failed_is_retried_with_the_next_candidate() -> None:
    outcomes = iter([False, True])
    fake = FakeStack(lift_ok=lambda _p: next(outcomes))
    cfg = fast(mode="lookup", eval_yaws=(0.0,), retries=2)
    res, v = run(lambda ns: build_autonomous(ns, cfg), cfg.initial(), fake, ["evaluation"])
    assert res.status == Status.SUCCESS, res.reason
    (rec,) = v["evaluation"]
    assert [t["success"] for t in rec["tries"]] == [False, True] and rec["success"] is True
    lookups = [c[2] for c in fake.calls if c[1] == "lookup"]
    assert len(lookups) == 2 and "exclude" not in lookups[0] and lookups[1]["exclude"] == [1]
    assert len([c for c in fake.calls if c[1] == "snapshot"]) == 4  # looks again to retry

    fake = FakeStack(lift_ok=lambda _p: False)
    res, v = run(lambda ns: build_autonomous(ns, cfg), cfg.initial(), fake, ["evaluation"])
    assert len(v["evaluation"][0]["tries"]) == 3 and not v["evaluation"][0]["success"]
    fake = FakeStack(lift_ok=lambda _p: False)
    res, v = run(lambda ns: build_autonomous(ns, fast(mode="lookup", eval_yaws=(0.0,),
                                                      retries=0)), cfg.initial(), fake,
                 ["evaluation"])
    assert len(v["evaluation"][0]["tries"]) == 1


def test_autonomous_lookup_replays_the_trajectory_as_learned() -> None:
    fake = FakeStack()
    cfg = fast(mode="lookup", eval_yaws=(0.0, 180.0))
    res, v = run(lambda ns: build_autonomous(ns, cfg), cfg.initial(), fake, ["evaluation"])
    assert res.status == Status.SUCCESS and len(v["evaluation"]) == 2
    assert "force_control/retarget" not in fake.paths()


def test_no_handle_found_is_a_failed_attempt_not_a_failed_tree() -> None:
    fake = FakeStack()
    fake.overrides[("affordance", "classify")] = lambda p: {
        "handle": np.zeros(len(p["voxels"]), np.uint8), "score": np.zeros(len(p["voxels"])),
        "tau": 0.1, "regions": []}
    cfg = fast(eval_yaws=(0.0,))
    res, v = run(lambda ns: build_autonomous(ns, cfg), cfg.initial(), fake, ["evaluation"])
    assert res.status == Status.SUCCESS
    assert v["evaluation"][0]["success"] is False
    assert "force_control/replay" not in fake.paths()


def test_train_handles_needs_guided_experiences_first() -> None:
    fake = FakeStack()
    cfg = DetectConfig()
    res, _ = run(lambda ns: build_train(ns, cfg), detect_initial(cfg), fake, [])
    assert res.status == Status.FAILURE and "scaffold run guided-grasp" in res.reason


def test_train_handles_scores_objects_against_projected_labels() -> None:
    fake = FakeStack()
    gcfg = fast(yaws=(0.0,))
    run(lambda ns: build_guided(ns, gcfg), gcfg.initial(), fake, [])
    cfg = DetectConfig(timeouts=Timeouts(settle_s=0.01),
                       objects=({"object": "mug", "set": "training", "yaw": 30.0},
                                {"object": "pan", "set": "novel", "yaw": 200.0}))
    res, v = run(lambda ns: build_train(ns, cfg), detect_initial(cfg), fake,
                 ["trained", "detections"])
    assert res.status == Status.SUCCESS, res.reason
    dets = v["detections"]
    assert [d["set"] for d in dets] == ["training", "novel"]
    for d in dets:
        assert d["gt_handle"].sum() == 7 and d["f1"] == 1.0
        assert d["compare"]["learner"] == "scaffold-paper"


def test_self_explore_stores_self_experiences_and_draws_a_curve() -> None:
    fake = FakeStack(lift_ok=lambda p: np.asarray(p["target"])[0] > 0.6)
    cfg = fast(yaws=(0.0,) * 4, learner="self", eval_every=2, eval_yaws=(0.0,))
    res, v = run(lambda ns: build_self_explore(ns, cfg), cfg.initial(), fake,
                 ["episodes", "curve"])
    assert res.status == Status.SUCCESS, res.reason
    assert [e["kind"] for e in fake.experiences] == ["self"] * 4
    targets = [np.asarray(c[2]["target"]) for c in fake.calls if c[1] == "reach_grasp_lift"]
    assert len({tuple(np.round(t, 4)) for t in targets[:4]}) == 4  # random offsets
    assert [p["trials"] for p in v["curve"]] == [2, 4]
    trains = [c[2] for c in fake.calls if c[1] == "train"]
    assert trains[0] == {"learner": "self", "kinds": ["self"]}


def test_a_curve_point_is_ground_truth_with_the_robots_judgement_beside_it() -> None:
    ev = [{"success": True, "lifted": False}, {"success": True, "lifted": True},
          {"success": False, "lifted": False}, {"success": False, "lifted": None}]
    p = curve_rates(ev)
    assert (p["k"], p["n"], p["rate"]) == (1, 4, 0.25)
    assert (p["judged_k"], p["judged_rate"]) == (2, 0.5)
    assert p["agreement"] == 2 / 3  # over the three attempts whose ground truth is known


def test_display_prints_progress_lines_when_not_a_tty() -> None:
    fake = FakeStack()
    cfg = fast(yaws=(0.0, 180.0))
    out = io.StringIO()
    run(lambda ns: build_guided(ns, cfg), cfg.initial(), fake, [], out=out)
    text = out.getvalue()
    assert "guided grasp 1 of 2" in text and "guided grasp 2 of 2" in text
    assert "judge by perception: SUCCESS" in text and "guided-grasp: SUCCESS" in text
    assert "\x1b[" not in text


def test_display_redraws_the_tree_on_a_tty() -> None:
    root = py_trees.composites.Sequence("root", memory=True, children=[
        py_trees.behaviours.Success("a"), py_trees.behaviours.Running("b")])
    tree = py_trees.trees.BehaviourTree(root)
    out = io.StringIO()
    tree.add_post_tick_handler(LiveDisplay(out, tty=True, min_redraw_s=0.0))
    tree.tick()
    text = out.getvalue()
    assert text.startswith("\x1b[H\x1b[2J") and "root" in text and "b" in text


def test_calibrate_tree_wraps_the_calibration_procedure() -> None:
    from orchestrator.stages.calibrate import build_calibrate
    from tests.unit.test_cli_calibration import FakeRobot, hidden_pose

    class Robot(FakeRobot):
        def alive(self, timeout: float = 1.0) -> set[str]:
            return {"sim", "perception", "force_control"}

        def request(self, service, path, payload=None, *, timeout=5.0):
            if (service, path) == ("sim", "state"):  # the camera goes off for the wrench
                return {"camera_rate_hz": 5.0}
            if (service, path) == ("sim", "camera/config"):
                return {"rate_hz": payload["rate_hz"]}
            if (service, path) == ("sim", "scene/reset"):
                self.log.append((service, path))
                return {"seed": 0}
            if (service, path) == ("force_control", "compensation/calibrate"):
                self.log.append((service, path))
                return {"rms_force_n": 0.1, "rms_torque_nm": 0.01, "n": 24}
            return super().request(service, path, payload, timeout=timeout)

    robot = Robot(hidden_pose(), noise=0.001)
    res, v = run(lambda ns: build_calibrate(ns, Timeouts()), {}, robot, ["calibration"])
    assert res.status == Status.SUCCESS, res.reason
    assert robot.log[:2] == [("sim", "scene/reset"), ("force_control", "compensation/calibrate")]
    cam = v["calibration"]["camera"]
    assert np.allclose(cam["transform"], hidden_pose(), atol=0.01) and cam["n"] == 19
    assert v["calibration"]["wrench"]["n"] == 24


def test_a_curve_stops_once_a_point_reaches_the_stop_rate() -> None:
    fake = FakeStack()
    cfg = fast(yaws=(0.0, 180.0, 0.0, 180.0), eval_every=2, eval_yaws=(0.0, 90.0))
    res, v = run(lambda ns: build_guided(ns, cfg), cfg.initial(), fake, ["curve", "episodes"])
    assert res.status == Status.SUCCESS, res.reason
    assert [(p["trials"], p["rate"]) for p in v["curve"]] == [(2, 1.0)]
    assert len(v["episodes"]) == 2  # trials 3 and 4 were not run
    with pytest.raises(ConfigError, match="stop_at"):
        fast(stop_at=0.0)


def test_a_curve_point_before_any_success_is_zero() -> None:
    fake = FakeStack(lift_ok=lambda _p: False)

    def train(p):
        from services.common.errors import RemoteError
        raise RemoteError("not_ready", "no successful self experience with contacts", "kinds")

    fake.overrides[("affordance", "train")] = train
    cfg = fast(yaws=(0.0, 0.0), learner="self", eval_every=1, eval_yaws=(0.0,))
    res, v = run(lambda ns: build_self_explore(ns, cfg), cfg.initial(), fake, ["curve"])
    assert res.status == Status.SUCCESS, res.reason
    assert [(p["trials"], p["rate"], p.get("untrained")) for p in v["curve"]] == [
        (1, 0.0, True), (2, 0.0, True)]
