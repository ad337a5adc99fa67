"""Bad inputs fail clearly and lose nothing: a URDF that does not load, an object with no
handle link, an object off the table or out of the camera's view, a detector not trained.

Each case names what is wrong (the file, the field, what to run) and leaves what is already
stored (the world's objects, the affordance learners and store, the calibration) as it was.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
from py_trees.common import Status

from orchestrator.stages.handles import build_detect, by_object, summarise
from orchestrator.stages.judge import NothingSeen, pick_object, prf
from orchestrator.trees import Timeouts, board, new_namespace, read_board, run_tree
from services.affordance import synthetic as sy
from services.common.config import BusConfig
from services.common.errors import Impossible, NotReady
from services.contracts.keys import affordance as A
from services.contracts.keys import sim as S
from services.sim import world as world_mod
from services.sim.config import SimConfig
from services.sim.service import SimService
from services.sim.world import World
from tests.unit.affordance_helpers import call, make_service
from tests.unit.conftest import Req
from tests.unit.fake_stack import FakeStack

MALFORMED = """<?xml version="1.0"?>
<robot name="bad">
  <link name="body">
    <visual><geometry><box size="0.1 0.1 0.1"/></geometry>
  </link>
</robot>
"""
MISSING_MESH = """<?xml version="1.0"?>
<robot name="nomesh">
  <link name="body">
    <inertial><mass value="0.1"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <visual><geometry><box size="0.1 0.1 0.1"/></geometry></visual>
    <collision><geometry><mesh filename="meshes/missing.obj"/></geometry></collision>
  </link>
</robot>
"""
OUT_OF_VIEW_XY = (0.42, -0.45)  # on the table (the far right corner), outside the frustum


def _bodies(w: World) -> int:
    return w.physics.getNumBodies()


# --- 1. a URDF that does not load -------------------------------------------------------------


@pytest.mark.parametrize("name,text,why", [
    ("malformed.urdf", MALFORMED, "malformed XML (mismatched tag: line 5"),
    ("nomesh.urdf", MISSING_MESH, "mesh 'meshes/missing.obj' (collision of link 'body')"),
])
def test_a_urdf_that_does_not_load_names_the_file_and_why(world: World, tmp_path: Path,
                                                          name: str, text: str,
                                                          why: str) -> None:
    """pybullet only says "Cannot load URDF file."; the user needs the file and the cause."""
    world.reset(0)
    first = world.spawn("mug")
    n = _bodies(world)
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(Impossible) as info:
        world.spawn(str(path))
    assert info.value.field == "object"
    assert str(path.resolve()) in info.value.message and why in info.value.message
    assert _bodies(world) == n and list(world.objects) == [first["id"]]  # nothing lost
    assert world.spawn("box")["id"] == first["id"] + 1  # and the world still works


def test_a_missing_urdf_file_is_named(world: World, tmp_path: Path) -> None:
    missing = tmp_path / "nowhere" / "thing.urdf"
    with pytest.raises(Impossible) as info:
        world.spawn(str(missing))
    assert info.value.field == "object" and str(missing) in info.value.message
    assert "does not exist" in info.value.message


@pytest.mark.parametrize("exc", [pb.error("no AABB"), RuntimeError("a bug")])
def test_a_body_that_loaded_but_cannot_be_placed_is_removed(
        world: World, monkeypatch: pytest.MonkeyPatch, exc: Exception) -> None:
    """A failure after loadURDF (placing, finding the handle bar) leaves no half body."""
    world.reset(0)
    first = world.spawn("box")
    n = _bodies(world)

    def broken(*_a: object, **_k: object) -> None:
        raise exc

    monkeypatch.setattr(world_mod, "find_bar", broken)  # the mug has a handle: it is asked
    with pytest.raises(Impossible if isinstance(exc, pb.error) else RuntimeError) as info:
        world.spawn("mug")
    if isinstance(exc, pb.error):
        assert "mug.urdf" in info.value.message and info.value.field == "object"
    assert _bodies(world) == n and list(world.objects) == [first["id"]]


def test_sim_scene_spawn_replies_impossible_naming_the_file(tmp_path: Path) -> None:
    """At the service's handler seam: the error reply a client sees names the file."""
    bad = tmp_path / "malformed.urdf"
    bad.write_text(MALFORMED)
    svc = SimService(BusConfig(), tmp_path, SimConfig(camera_rate_hz=0.0))
    svc.world = World(svc.config, data_dir=tmp_path)
    try:
        req = Req(S.SPAWN_IN.validate({"object": str(bad)}))
        svc._dispatch(svc._q_spawn, req)
        assert not req.replies and len(req.errors) == 1
        reply = req.errors[0].to_reply()
        assert reply["code"] == "impossible" and reply["field"] == "object"
        assert str(bad.resolve()) in reply["message"] and "malformed XML" in reply["message"]
        assert not svc.world.objects
    finally:
        svc.world.close()


# --- 2. an object with no handle link ---------------------------------------------------------


def test_the_spawn_reply_says_whether_the_object_has_a_handle_link(world: World) -> None:
    world.reset(0)
    assert world.spawn("mug")["handled"] is True
    for name in ("box", "cylinder", "sphere"):
        assert world.spawn(name, xy=(0.0, 0.2))["handled"] is False
    shaped = world.spawn("block", xy=(0.1, 0.0), shape={"shape": "box", "size": [0.05] * 3})
    assert shaped["handled"] is False


def _run(fake: FakeStack, initial: dict, keys: list[str], **kw: object):
    ns = new_namespace("bad")
    board(ns, initial)
    root = build_detect(ns, Timeouts(settle_s=0.01), **kw)
    return run_tree(root, fake, period_s=0.001, tty=False), read_board(ns, keys)


def _detect(spawn_reply: dict | None = None, snapshot: dict | None = None,
            obj: str = "box"):
    fake = FakeStack()
    if spawn_reply is not None:
        fake.overrides[("sim", "scene/spawn")] = lambda _p: dict(spawn_reply)
    if snapshot is not None:
        fake.overrides[("perception", "snapshot")] = lambda _p: dict(snapshot)
    initial = {"object": obj, "yaw": 30.0, "xy": np.zeros(2), "episode": 0}
    res, v = _run(fake, initial, ["detection"], compare_tau=0.13)
    return fake, res, v


def test_detection_without_a_handle_link_has_null_scores_and_a_reason() -> None:
    """The robot's classification runs as ever; scoring says there is nothing to score."""
    _, res, v = _detect({"id": 7, "name": "box", "path": "/x/box.urdf", "handled": False,
                         "in_view": True})
    assert res.status == Status.SUCCESS, res.reason
    d = v["detection"]
    assert len(d["handle"]) > 0 and d["handle"].sum() > 0  # classified, unaffected
    for k in ("precision", "recall", "f1", "tp", "fp", "fn"):
        assert d[k] is None and d["compare"][k] is None
    assert "box has no handle link" in d["gt_reason"]
    _, res, v = _detect(obj="mug")  # the same view of a handled object is scored
    assert res.status == Status.SUCCESS and v["detection"]["f1"] == 1.0
    assert "gt_reason" not in v["detection"]


def _record(obj: str, set_: str, pred: list[int], gt: list[int], handled: bool) -> dict:
    p, g = np.array(pred, np.uint8), np.array(gt, np.uint8)
    m = prf(p, g) if handled else dict.fromkeys(("precision", "recall", "f1", "tp", "fp",
                                                  "fn"))
    rec = {"object": obj, "set": set_, "yaw_deg": 30.0, "tau": 0.1, "handle": p,
           "gt_handle": g, **m, "compare": {"tau": 0.13, **m, "learner": None}}
    if not handled:
        rec["gt_reason"] = f"{obj} has no handle link"
    return rec


def test_pooling_skips_records_without_scores() -> None:
    mug = _record("mug", "novel", [1, 1, 0, 0], [1, 0, 0, 1], True)
    box = _record("box", "novel", [1, 1, 1, 1], [0, 0, 0, 0], False)
    alone = _record("sphere", "shape", [1, 0], [0, 0], False)
    sets = summarise([mug, box, alone])
    ref = summarise([mug])["novel"]
    assert set(sets) == {"novel"}  # nothing scorable in "shape": no set of misleading zeros
    novel = sets["novel"]
    assert novel["unscored"] == {"box@30": "box has no handle link"}
    assert {k: novel[k] for k in ref} == ref and novel["objects"] == ["mug"]
    assert novel["precision"] == 0.5 and novel["compare"]["recall"] == 0.5
    assert by_object([mug, box, alone]) == by_object([mug])
    assert summarise([box]) == {} and by_object([box]) == {}


# --- 3. off the table, out of view ------------------------------------------------------------


def test_off_the_table_is_impossible_naming_xy(world: World) -> None:
    world.reset(0)
    n = _bodies(world)
    with pytest.raises(Impossible) as info:
        world.spawn("box", xy=(2.0, 0.0))
    assert info.value.field == "xy" and "off the table" in info.value.message
    assert _bodies(world) == n and not world.objects


def test_out_of_view_is_allowed_but_warned_and_truly_unseen(world: World) -> None:
    """in_view agrees with what the camera renders: no pixel of the object out of view."""
    world.reset(0)
    out = world.spawn("box", xy=OUT_OF_VIEW_XY)
    assert out["in_view"] is False and out["id"] in world.objects  # physically placed
    assert "(1.020, -0.450)" in out["warning"]
    assert "outside the camera's view" in out["warning"]
    world.render()
    assert not (world.labels()["object"] == out["id"]).any()
    world.reset(0)
    seen = world.spawn("box")
    assert seen["in_view"] is True and "warning" not in seen
    world.render()
    assert (world.labels()["object"] == seen["id"]).sum() > 100


def test_nothing_seen_says_so_and_passes_on_the_spawn_warning() -> None:
    warning = "box at (1.020, -0.450) is outside the camera's view: perception will not see it"
    with pytest.raises(NothingSeen) as info:
        pick_object({"objects": []}, {"id": 1, "in_view": False, "warning": warning})
    assert "no object was seen" in str(info.value) and warning in str(info.value)
    with pytest.raises(NothingSeen) as info:
        pick_object({"objects": [{"id": 3, "n_voxels": 0}]})
    assert "no object was seen" in str(info.value) and "camera's view" in str(info.value)


def test_a_detection_that_sees_nothing_fails_clearly_and_changes_nothing() -> None:
    fake, res, _ = _detect({"id": 7, "name": "box", "path": "/x/box.urdf", "handled": False,
                            "in_view": False, "warning": "box is outside the camera's view"},
                           {"tick": 1, "t": 0.0, "frame": "robot", "objects": []})
    assert res.status == Status.FAILURE and "no object was seen" in res.reason
    paths = fake.paths()
    assert "affordance/classify" not in paths  # the robot did not act on nothing
    assert not [p for p in paths if p.endswith(("/calibrate", "/train", "/experience/add"))]


# --- 4. a detector not trained yet ------------------------------------------------------------


def _add_mugs(svc: object, rng: np.random.Generator) -> None:
    for yaw in (90, 150, 210):
        o = sy.mug(rng, yaw_deg=yaw, view=None)
        call(svc._q_experience_add, A.EXPERIENCE_ADD, {  # type: ignore[attr-defined]
            "kind": "guided", "object": "mug", "orientation_deg": float(yaw),
            "voxels": o.voxels, "center": o.center, "touch_points": sy.finger_points(o, rng),
            "trajectory": np.zeros((10, 23)), "success": True})


def test_untrained_classify_and_lookup_say_what_to_run(tmp_path: Path) -> None:
    svc = make_service(tmp_path)
    try:
        for handler, schema, msg in (
                (svc._q_classify, A.CLASSIFY, {"voxels": np.zeros((3, 3), np.float32),
                                             "center": np.zeros(3)}),
                (svc._q_lookup, A.LOOKUP, {"offset": np.zeros(3)})):
            with pytest.raises(NotReady) as info:
                call(handler, schema, msg)
            assert info.value.field == "learner"
            assert "no trained detector 'scaffold'" in info.value.message
            assert "run scaffold run train-handles" in info.value.message
        with pytest.raises(NotReady) as info:
            call(svc._q_train, A.TRAIN, {})
        assert "run scaffold run guided-grasp" in info.value.message
        assert svc.state()["learners"] == {}
    finally:
        svc.teardown()


def test_a_failed_train_leaves_the_learners_and_store_intact(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    svc = make_service(tmp_path)
    _add_mugs(svc, rng)
    call(svc._q_train, A.TRAIN, {"detector": "paper"})
    test = sy.mug(rng, yaw_deg=170, view=None)
    ask = {"voxels": test.voxels, "center": test.center}
    before = call(svc._q_classify, A.CLASSIFY, ask)
    learner = svc.state()["learners"]["scaffold"]
    for msg, says in (({"kinds": ["self"]}, "run an exploration stage"),
                      ({"objects": ["kettle"]}, "for kettle: run scaffold run guided-grasp"),
                      ({"learner": "other", "kinds": ["self"]}, "run an exploration stage")):
        with pytest.raises(NotReady) as info:
            call(svc._q_train, A.TRAIN, msg)
        assert says in info.value.message and "no successful" in info.value.message

    def same(svc_: object) -> None:
        st = svc_.state()  # type: ignore[attr-defined]
        assert set(st["learners"]) == {"scaffold"} and st["experiences"]["total"] == 3
        now = st["learners"]["scaffold"]
        assert now["trained_at"] == learner["trained_at"] and now["tau"] == learner["tau"]
        assert np.array_equal(now["p_h"], learner["p_h"])
        assert now["lookup"][0]["experience_id"] == learner["lookup"][0]["experience_id"]
        after = call(svc_._q_classify, A.CLASSIFY, ask)  # type: ignore[attr-defined]
        assert np.array_equal(after["score"], before["score"])

    same(svc)
    svc.teardown()
    again = make_service(tmp_path)  # and what was persisted is the same learner
    try:
        same(again)
    finally:
        again.teardown()
