"""The imitation half's trees and commands against a fake stack at the bus seam.

The tree tests below are tree-wiring tests: the fake's observer and planner return the
expected answer, so they check the trees' steps, retries and reports, not segmentation or
planning (tests/unit/test_motionese_real.py runs the real segmenter and planner)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
from py_trees.common import Status

from orchestrator.cli import imitation as ic
from orchestrator.stages.curriculum import StagePlan, build_curriculum, curriculum_initial
from orchestrator.stages.explore import ExploreConfig, build_explore
from orchestrator.stages.imitation import (
    ImitationConfig,
    params_cm,
    pause_f1,
    still,
)
from orchestrator.trees import Timeouts, board, new_namespace, read_board, run_tree
from services.contracts.demo import load_demo
from tests.unit.conftest import FakeConnector
from tests.unit.fake_stack import FakeImitationStack

FAST = Timeouts(settle_s=0.0)


def run(build, initial: dict, fake: FakeImitationStack, keys: list[str]):
    ns = new_namespace("t")
    board(ns, initial)
    res = run_tree(build(ns), fake, out=io.StringIO(), period_s=0.001, tty=False)
    return res, read_board(ns, keys)


def imitate(fake: FakeImitationStack, demo: str = "fig8", mode: str = "imitation"):
    cfg = ImitationConfig(demo=load_demo(demo), mode=mode, settle_s=0.0, timeouts=FAST)
    return run(ic.imitate_tree(cfg), cfg.initial(), fake, ic.IMITATE_KEYS)


# --- pure parts -----------------------------------------------------------------------------


def test_params_cm_is_lateral_vertical_frontal() -> None:
    assert params_cm([0.04, -0.03, 0.21]) == [-3.0, 21.0, 4.0]


def test_still_means_the_same_objects_within_a_centimetre() -> None:
    def snap(*centres: list[float]) -> dict:
        return {"objects": [{"id": i, "center": c, "visible": True, "n_voxels": 30}
                            for i, c in enumerate(centres)]}

    a = snap([0.6, 0.0, 0.03], [0.6, 0.2, 0.06])
    assert still(a, snap([0.605, 0.2, 0.06], [0.6, 0.004, 0.03]))  # order does not matter
    assert not still(a, snap([0.6, 0.03, 0.03], [0.6, 0.2, 0.06]))  # a ball rolls on
    assert not still(a, snap([0.6, 0.2, 0.06]))  # one left the view since
    assert still(snap(), snap())


def test_pause_f1_matches_by_interval_overlap_one_to_one() -> None:
    true = [{"t0": 0, "t1": 2}, {"t0": 4, "t1": 5}, {"t0": 8, "t1": 10}]
    assert pause_f1(true, true)["f1"] == 1.0
    # one detected pause spanning two true ones matches only one; a spurious one is an FP
    det = [{"t0": 0.5, "t1": 4.5}, {"t0": 6.0, "t1": 6.5}, {"t0": 9, "t1": 11}]
    ev = pause_f1(det, true)
    assert (ev["tp"], ev["fp"], ev["fn"]) == (2, 1, 1)
    assert ev["f1"] == pytest.approx(2 / 3)
    # touching intervals do not overlap
    assert pause_f1([{"t0": 2, "t1": 3}], [{"t0": 0, "t1": 2}])["tp"] == 0


# --- trees on the fake stack -----------------------------------------------------------------


def test_fig8_imitation_reaches_every_subgoal_with_the_papers_behaviours() -> None:
    """Tree wiring: the fake plans Table I's sequence; the real planner's own test is in
    tests/unit/test_motionese_real.py."""
    fake = FakeImitationStack()
    res, v = imitate(fake)
    assert res.status == Status.SUCCESS, res.reason
    r = v["result"]
    assert [p["behavior"] for p in r["plan"]] == ["grasp", "grasp", "grasp", "release", "push"]
    assert [p["id"] for p in r["plan"]] == [0, 0, 0, 2, 1]
    assert len(r["subgoals"]) == 5 and [s["visible"] for s in r["subgoals"]][-1] is False
    assert r["success"] and len(r["errors_cm"]) == 4 and max(r["errors_cm"]) < 3.0
    assert r["achieved"][-1]["visible"] is False
    # the strict verdict: every true waypoint passed in order, each by its own step
    demo = v["evaluation"]["demo_score"]
    assert [w["step"] for w in demo["waypoints"]] == [0, 1, 2, 3, 4]
    assert demo["goal_reached"] and demo["n_steps"] == 5 and demo["replans"] == 0
    paths = fake.paths()
    # observed first, then the robot acts; the tutor's play lies between start and stop
    assert paths.index("imitation/observe/start") < paths.index("sim/tutor/play") \
        < paths.index("imitation/observe/stop") < paths.index("force_control/behavior")
    assert v["pause_eval"]["f1"] == 1.0
    # the behaviour acts on the perceived centre, never on ground truth
    first = next(c[2] for c in fake.calls if c[1] == "behavior")
    assert np.allclose(first["center"], [0.60, -0.07, 0.035])


def test_an_object_the_palm_hides_is_where_the_hand_is() -> None:
    fake = FakeImitationStack(hide_held=True)  # the camera never sees the held object
    res, v = imitate(fake)
    assert res.status == Status.SUCCESS, res.reason
    assert [s["held"] for s in v["steps"]] == [True, True, True, False, False]
    assert [s["perceived_visible"] for s in v["steps"]][:3] == [True] * 3
    assert v["result"]["success"]
    # the in-hand behaviours act on the hand point the previous reply gave
    calls = [c[2] for c in fake.calls if c[1] == "behavior"]
    assert np.allclose(calls[1]["center"], [0.60, -0.07, 0.245])


def test_a_released_object_with_a_new_track_id_is_still_the_same_row() -> None:
    from services.contracts.state import D
    from services.imitation.world_model import Rows, next_rows

    fake = FakeImitationStack()
    fake._sim_scene_spawn({"object": "b", "shape": {"shape": "box", "size": [0.06] * 3}})
    snap = fake._perception_snapshot({})
    snap["objects"][0]["id"] = 999  # perception lost the track while it fell
    prev = Rows([101], np.zeros((1, D)))
    prev.state[0, 0], prev.state[0, 1:4] = 1.0, [0.60, 0.0, 0.30]  # held 27 cm up
    rows = next_rows(snap, prev)
    assert rows.ids == [999] and rows.state[0, 0] == 1.0
    assert rows.state[0, 3] == pytest.approx(0.03)


def test_an_object_the_arm_partly_hides_keeps_its_state() -> None:
    """The arm lifting one object hides the top of another: it looks shorter and lower but
    did not move; a toppled one (longer in a new direction) did, and so does the acted one."""
    from services.contracts import state as E
    from services.imitation.world_model import Rows, next_rows

    def obj(i: int, c: list[float], e: list[float]) -> dict:
        return {"id": i, "center": c, "extent": e, "visible": True, "n_voxels": 40}

    prev = Rows([1, 2], np.zeros((2, E.D)))
    prev.state[:, E.VIS] = 1.0
    prev.state[0, E.POS], prev.state[0, E.EXT] = [0.6, -0.16, 0.03], [0.05] * 3
    prev.state[1, E.POS], prev.state[1, E.EXT] = [0.6, 0.0, 0.05], [0.05, 0.05, 0.10]
    hidden = {"objects": [obj(1, [0.6, -0.16, 0.03], [0.05] * 3),
                          obj(2, [0.6, -0.01, 0.027], [0.035, 0.02, 0.03])]}
    rows = next_rows(hidden, prev, acted=0)
    assert rows.state[1, E.POS].tolist() == [0.6, 0.0, 0.05]
    assert next_rows(hidden, prev, acted=1).state[1, 3] == pytest.approx(0.027)
    toppled = {"objects": [obj(1, [0.6, -0.16, 0.03], [0.05] * 3),
                           obj(2, [0.6, 0.05, 0.025], [0.05, 0.10, 0.05])]}
    assert next_rows(toppled, prev, acted=0).state[1, 3] == pytest.approx(0.025)


def test_a_missed_step_is_replanned_from_the_observed_state() -> None:
    fake = FakeImitationStack(miss=(1,))  # the second behaviour lands 6 cm off
    res, v = imitate(fake)
    assert res.status == Status.SUCCESS, res.reason
    steps = v["steps"]
    assert len(steps) == 6 and steps[1]["reached"] is False and steps[2]["reached"]
    assert any("re-planning from the observed state" in m for m in v["log"])
    plans = [c[2] for c in fake.calls if c[1] == "plan"]
    # the re-plan starts from where the object was seen after the miss
    seen = np.asarray(plans[2]["state"])[0]
    assert seen[2] == pytest.approx(-0.07 + 0.09 + 0.06, abs=1e-6)  # aimed 9 cm left, 6 more
    assert v["result"]["success"]


def test_a_subgoal_missed_every_time_is_given_up_after_the_retries() -> None:
    fake = FakeImitationStack(miss=tuple(range(1, 10)))
    cfg = ImitationConfig(demo=load_demo("fig8"), retries=1, settle_s=0.0, timeouts=FAST)
    res, v = run(ic.imitate_tree(cfg), cfg.initial(), fake, ic.IMITATE_KEYS)
    assert res.status == Status.SUCCESS, res.reason
    assert v["result"]["success"] is False
    assert any("not reached in 3 steps" in m for m in v["log"])


def test_auto_falls_back_to_goal_emulation_when_imitation_fails() -> None:
    fake = FakeImitationStack(infeasible=("imitation",))
    res, v = imitate(fake, mode="auto")
    assert res.status == Status.SUCCESS, res.reason
    assert v["attempts"] == ["imitation", "emulation"]
    assert any("falling back to goal emulation" in m for m in v["log"])
    assert [s["mode"] for s in v["steps"]] == ["emulation"]
    assert v["result"]["mode"] == "auto" and v["evaluation"]["used"] == "emulation"
    # and when imitation works, auto never emulates
    fake = FakeImitationStack()
    res, v = imitate(fake, mode="auto")
    assert v["attempts"] == ["imitation"] and v["result"]["success"]


def test_emulation_plans_the_goal_only() -> None:
    fake = FakeImitationStack()
    res, v = imitate(fake, mode="emulation")
    assert res.status == Status.SUCCESS, res.reason
    plans = [c[2] for c in fake.calls if c[1] == "plan"]
    assert all(len(p["goals"]) == 1 and p["mode"] == "emulation" for p in plans)
    assert [p["behavior"] for p in v["result"]["plan"]] == ["push"]


def test_imitation_without_an_effect_model_names_explore() -> None:
    fake = FakeImitationStack(effects=False)
    res, _ = imitate(fake)
    assert res.status == Status.FAILURE and "scaffold run explore" in res.reason
    assert "sim/tutor/play" not in fake.paths()


def test_explore_stores_one_sample_per_behaviour_and_trains() -> None:
    fake = FakeImitationStack()
    cfg = ExploreConfig(trials=6, settle_s=0.0, timeouts=FAST)
    res, v = run(lambda ns: build_explore(ns, cfg), cfg.initial(), fake,
                 ["samples", "trained"])
    assert res.status == Status.SUCCESS, res.reason
    plans = cfg.episodes()
    want = [a["behavior"] for p in plans for a in p["acts"]]
    assert [s["behavior"] for s in fake.effect_samples] == want
    assert {p["name"] for p in plans[:4]} == {"sphere", "cylinder", "lying_cylinder", "box"}
    assert "affordance/effect/train" in fake.paths() and v["trained"]["version"] == 1
    s = fake.effect_samples[1]  # grasp from the table: the object went up with the hand
    assert s["behavior"] == "grasp" and s["f1"][3] > s["f0"][3] + 0.05
    spawn = next(c[2] for c in fake.calls if c[1] == "scene/spawn")
    assert spawn["shape"]["shape"] == "sphere"


def test_explore_skips_in_hand_behaviours_when_the_grasp_did_not_hold() -> None:
    fake = FakeImitationStack(grasp_ok=False)
    cfg = ExploreConfig(trials=2, settle_s=0.0, timeouts=FAST)
    res, v = run(lambda ns: build_explore(ns, cfg), cfg.initial(), fake, ["samples"])
    assert res.status == Status.SUCCESS, res.reason
    # the grasp that did not hold is tried once more; the release never comes
    assert [s["behavior"] for s in fake.effect_samples] == ["push", "grasp", "grasp"]
    assert [s["meta"]["retry"] for s in fake.effect_samples] == [False, False, True]


def test_curriculum_skips_what_is_done_and_marks_what_it_ran(tmp_path: Path) -> None:
    from orchestrator.nodes import Compute

    ran: list[str] = []

    def stage(name: str):
        def build(ns: str):
            return Compute(f"do {name}", lambda _v: ran.append(name), namespace=ns)
        return build

    marker = tmp_path / "curriculum.json"
    marker.write_text(json.dumps({"b": {"at": "earlier"}}))
    plans = [StagePlan(n, new_namespace(n), stage(n)) for n in ("a", "b", "c")]
    res, v = run(lambda ns: build_curriculum(ns, plans, marker), curriculum_initial(),
                 FakeImitationStack(), ["ran", "skipped"])
    assert res.status == Status.SUCCESS, res.reason
    assert ran == ["a", "c"] and v["skipped"] == ["b"]
    assert set(json.loads(marker.read_text())) == {"a", "b", "c"}
    ran.clear()
    run(lambda ns: build_curriculum(ns, plans, marker), curriculum_initial(),
        FakeImitationStack(), [])
    assert ran == []  # everything resumed


# --- commands ----------------------------------------------------------------------------------


@pytest.fixture
def fake_services() -> FakeImitationStack:
    return FakeImitationStack()


def main(argv: list[str], out: io.StringIO, stack: FakeImitationStack | None = None) -> int:
    """scaffold ARGV against the fake stack (none: the commands that need no stack)."""
    from orchestrator.cli.app import main as scaffold

    return scaffold(argv, out=out, connect=None if stack is None else FakeConnector(stack))


def test_scaffold_imitate_json_is_exactly_the_contract(fake_services, tmp_path: Path) -> None:
    out = io.StringIO()
    rc = main(["imitate", "--demo", "short", "--json", "--no-report", "--settle-s", "0",
              "--data-dir", str(tmp_path)], out, fake_services)
    assert rc == 0
    doc = json.loads(out.getvalue())
    assert set(doc) == {"subgoals", "plan", "achieved", "errors_cm", "success", "mode"}
    assert doc["mode"] == "imitation" and doc["success"] is True
    assert [set(s) for s in doc["subgoals"]] == [{"position", "visible"}] * 2
    assert [p["behavior"] for p in doc["plan"]] == ["grasp", "release"]
    assert all(set(p) == {"behavior", "id", "params_cm"} and len(p["params_cm"]) == 3
               for p in doc["plan"])
    assert len(doc["achieved"]) == len(doc["plan"])
    assert len(doc["errors_cm"]) == 2 and all(isinstance(e, float) for e in doc["errors_cm"])
    # the observation is cached: --reuse imitates it without the tutor
    assert (tmp_path / "observations" / "short.json").is_file()
    fake_services.calls.clear()
    out = io.StringIO()
    main(["imitate", "--demo", "short", "--json", "--no-report", "--reuse", "--mode",
         "auto", "--settle-s", "0", "--data-dir", str(tmp_path)], out, fake_services)
    assert "sim/tutor/play" not in fake_services.paths()
    assert json.loads(out.getvalue())["mode"] == "auto"


def test_run_imitate_writes_the_report(fake_services, tmp_path: Path) -> None:
    out = io.StringIO()
    rc = main(["run", "imitate", "--demo", "fig8", "--runs-dir", str(tmp_path / "runs"),
              "--settle-s", "0", "--data-dir", str(tmp_path)], out, fake_services)
    assert rc == 0, out.getvalue()
    run_dir = next((tmp_path / "runs").iterdir())
    md = (run_dir / "report.md").read_text()
    assert "| Step | Beh. Id | Beh. Label | Beh. Param. | Explanation |" in md
    assert "| 1 | 0 | grasp | (+0, +21, +0) |" in md
    assert (run_dir / "fig8_paths.png").stat().st_size > 1000
    assert (run_dir / "pauses.png").stat().st_size > 1000


def test_bad_demo_and_missing_demo_are_clear_errors(fake_services, capsys) -> None:
    assert main(["imitate", "--demo", "nosuch"], io.StringIO(), fake_services) == 2
    assert "neither a bundled demo" in capsys.readouterr().err
    assert main(["run", "imitate"], io.StringIO(), fake_services) == 2
    assert "needs --demo" in capsys.readouterr().err


def test_scaffold_demos_lists_the_bundled_ones() -> None:
    out = io.StringIO()
    assert main(["demos"], out) == 0
    names = [line.split()[0] for line in out.getvalue().splitlines()[1:]]
    assert {"fig8", "short"} <= set(names)


def test_imitation_eval_compares_motionese_with_continuous(fake_services, tmp_path: Path
                                                          ) -> None:
    """Tree wiring: the fake observer answers what the demo says; the real segmenter's
    motionese-against-continuous test is in tests/unit/test_motionese_real.py."""
    out = io.StringIO()
    rc = main(["run", "imitation-eval", "--n", "2", "--json", "--settle-s", "0",
              "--runs-dir", str(tmp_path / "runs"), "--data-dir", str(tmp_path)], out,
              fake_services)
    assert rc == 0
    doc = json.loads(out.getvalue())
    rows = doc["rows"]
    assert [(r["seed"], r["pauses"]) for r in rows] == [(0, True), (0, False), (1, True),
                                                        (1, False)]
    # tree wiring only (the fake's planner and observer are not the real ones; the real
    # segmenter and planner are tested in test_imitation_pauses / test_imitation_planner):
    # the fake observer finds only the goal in a continuous demo, so the object skips the
    # tutor's intermediate waypoints, which the strict evaluation catches
    assert doc["success_continuous"] == 0.0
    assert 0.0 <= doc["success_with_pauses"] <= 1.0 and doc["pause_f1_pooled"] == 1.0
    run_dir = Path(doc["run_dir"])
    assert (run_dir / "motionese_vs_continuous.png").stat().st_size > 1000
    assert "imitation success with pauses:" in (run_dir / "report.md").read_text()


def test_imitation_eval_observe_only_measures_pause_f1(fake_services, tmp_path: Path) -> None:
    out = io.StringIO()
    rc = main(["run", "imitation-eval", "--n", "2", "--observe-only", "--json",
              "--settle-s", "0", "--runs-dir", str(tmp_path / "runs"), "--data-dir",
              str(tmp_path)], out, fake_services)
    assert rc == 0
    doc = json.loads(out.getvalue())
    assert [r["pauses"] for r in doc["rows"]] == [True, True]
    assert doc["pause_f1_pooled"] == 1.0 and doc["success_with_pauses"] is None
    assert "force_control/behavior" not in fake_services.paths()
    lines = (Path(doc["run_dir"]) / "rows.jsonl").read_text().splitlines()
    assert len(lines) == 2


def test_explore_takes_its_object_from_its_own_look_not_the_spawn_spot() -> None:
    """The explored object is the largest one perception sees, wherever it lies."""
    from orchestrator.stages.explore import explored_row

    def obj(i: int, x: float, n: int, visible: bool = True) -> dict:
        return {"id": i, "center": [x, 0.3, 0.05], "extent": [0.05, 0.05, 0.05],
                "visible": visible, "n_voxels": n}

    rows = explored_row({"objects": [obj(4, 0.3, 12), obj(9, 0.9, 300), obj(2, 0.6, 900,
                                                                            False)]})
    assert rows is not None and rows.ids == [9]
    np.testing.assert_allclose(rows.state[0, 1:4], [0.9, 0.3, 0.05])
    assert explored_row({"objects": [obj(1, 0.6, 50, False)]}) is None


def test_explore_skips_an_episode_whose_object_it_does_not_see() -> None:
    """Tree wiring: the first episode's object is not perceived (the view's edge, the arm):
    that episode is skipped and recorded, the rest are explored; the stage succeeds."""
    fake = FakeImitationStack()
    real = fake._perception_snapshot
    seen = {"n": 0}

    def blind_first(p: dict) -> dict:
        seen["n"] += 1
        out = real(p)
        return {**out, "objects": []} if seen["n"] == 1 else out

    fake.overrides[("perception", "snapshot")] = blind_first
    cfg = ExploreConfig(trials=3, settle_s=0.0, timeouts=FAST)
    res, v = run(lambda ns: build_explore(ns, cfg), cfg.initial(), fake,
                 ["samples", "outcomes"])
    assert res.status == Status.SUCCESS, res.reason
    assert [o["k"] for o in v["outcomes"] if o.get("skipped") == "object not seen"] == [0]
    plans = cfg.episodes()
    assert [s["behavior"] for s in fake.effect_samples] == [
        a["behavior"] for p in plans[1:] for a in p["acts"]]
