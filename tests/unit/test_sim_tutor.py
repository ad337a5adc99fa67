"""The simulated tutor and shape spawning in a bare World (no zenoh), plus the service seam."""

from __future__ import annotations

import numpy as np
import pytest

from services.common import robot_model as rm
from services.common.config import BusConfig
from services.common.errors import BadRequest, Busy, Impossible, RequestError
from services.contracts.demo import (
    bundled_demos,
    load_demo,
    rest_height,
    spawn_requests,
    true_subgoals,
    validate_demo,
)
from services.contracts.keys import sim as S
from services.contracts.scene import WATCH_ARM_Q
from services.sim.config import SimConfig
from services.sim.service import SimService
from services.sim.tutor import min_jerk, visible_mask
from services.sim.world import World

AWAY = np.concatenate([WATCH_ARM_Q, rm.HAND_OPEN_Q])  # the arm out of the tutor's way


def _scene(w: World, demo: dict, settle: int = 480, q: np.ndarray = AWAY) -> list[int]:
    w.reset(0)
    ids = [w.spawn(r["object"], r["xy"], 0.0, shape=r.get("shape"))["id"]
           for r in spawn_requests(demo)]
    for _ in range(settle):
        w.step(q)
    return ids


def _play(w: World, demo: dict, oid: int, sample: int = 4, **kw) -> tuple[dict, np.ndarray]:
    """Run the demo to its end; the track (t, x, y, z) of the object centre every few ticks."""
    w.tutor.play(w, demo, oid, **kw)
    track = []
    while w.tutor.result is None:
        w.step()
        if w.tick % sample == 0 and w.tutor.active:
            track.append((w.t, *w.tutor.centre()))
    res, w.tutor.result = w.tutor.result, None
    return res, np.array(track)


def _targets(start: np.ndarray, demo: dict) -> np.ndarray:
    return start + np.cumsum([wp["move"] for wp in demo["waypoints"]], axis=0)


def test_min_jerk_profile():
    s = np.linspace(0, 1, 101)
    p = np.array([min_jerk(x) for x in s])
    assert p[0] == 0.0 and p[-1] == 1.0 and abs(p[50] - 0.5) < 1e-12
    v = np.gradient(p, s)
    assert abs(v.max() - 1.875) < 0.01 and v[0] < 1e-3 and v[-1] < 1e-3


def test_short_demo_tracks_waypoints_and_pauses(world):
    demo = load_demo("short")
    (oid,) = _scene(world, demo)
    c0 = _aabb_centre(world, oid)
    res, track = _play(world, demo, oid)
    tgt = _targets(c0, demo)
    got = np.array([w["position"] for w in res["waypoints"]])
    err = np.linalg.norm(got - tgt, axis=1)
    assert got.shape == (2, 3) and err.max() < 0.01, err
    assert res["tracking_error_m"] < 0.01 and not res["robot_contact"]
    assert all(w["visible"] for w in res["waypoints"])
    kinds = [p["kind"] for p in res["pauses"]]
    durs = [p["t1"] - p["t0"] for p in res["pauses"]]
    assert kinds == ["initial", "subgoal", "final"]
    assert np.allclose(durs, [demo["initial_pause"], demo["waypoints"][0]["pause"],
                              demo["final_pause"]])
    total = demo["initial_pause"] + demo["final_pause"] + sum(
        w["duration"] + w["pause"] for w in demo["waypoints"])
    assert abs(res["duration_s"] - total) <= 2 * world.cfg.dt
    assert abs(res["pauses"][0]["t0"] - res["t_start"]) < 1e-9
    # still during each true pause, moving (minimum-jerk speed) between them
    t, pos = track[:, 0], track[:, 1:]
    speed = np.linalg.norm(np.diff(pos, axis=0), axis=1) / np.diff(t)
    tm = (t[1:] + t[:-1]) / 2
    for p in res["pauses"]:
        inside = (tm > p["t0"] + 0.05) & (tm < p["t1"] - 0.05)
        assert inside.sum() > 10 and speed[inside].max() < 0.005
    seg = demo["waypoints"][0]
    peak = 1.875 * np.linalg.norm(seg["move"]) / seg["duration"]
    moving = (tm > res["pauses"][0]["t1"]) & (tm < res["pauses"][1]["t0"])
    assert abs(speed[moving].max() - peak) < 0.1 * peak
    # put down and let go: it stays where it is
    end = _aabb_centre(world, oid)
    for _ in range(240):
        world.step()
    assert np.linalg.norm(_aabb_centre(world, oid) - end) < 0.003
    assert not world.tutor.active and world.tutor.constraint == -1


def _aabb_centre(w: World, oid: int) -> np.ndarray:
    lo, hi = w.physics.getAABB(w.objects[oid].uid, -1)
    return (np.array(lo) + np.array(hi)) / 2


def test_out_of_view_segment_and_parking(world):
    demo = validate_demo({
        "object": {"shape": "sphere", "size": [0.04]}, "initial_pause": 0.5,
        "waypoints": [{"move": [0, 0, 0.12], "duration": 0.8, "pause": 0.5},
                      {"move": [0, -0.2, 0.0], "duration": 0.8, "out_of_view": True}],
        "final_pause": 0.5})
    (oid,) = _scene(world, demo, settle=240)
    res, _ = _play(world, demo, oid)
    first, out = res["waypoints"]
    assert first["visible"] and not out["visible"]
    # carried on beyond the nominal (still visible) endpoint, off the table
    assert out["position"][1] < -0.5
    pose = world.camera.pose()
    assert not visible_mask(out["position"], world.cfg, pose)[0]
    for _ in range(480):
        world.step()
    c = _aabb_centre(world, oid)
    assert c[2] < -0.5 and not visible_mask(c, world.cfg, pose)[0]  # parked on the floor


def test_visible_mask_frustum_and_workspace():
    cfg = SimConfig()
    from services.common.geometry import look_at
    cam = look_at(cfg.camera_eye, cfg.camera_target)
    pts = np.array([[0.60, 0.0, 0.05],  # the object spot
                    [0.60, 0.0, 0.60],  # above the workspace
                    [0.60, 0.6, 0.10],  # off the table (left)
                    [0.10, 0.0, 0.10],  # off the table (robot side)
                    [1.00, -0.45, 0.05],  # in the workspace, outside the frustum (near corner)
                    [0.60, 0.45, 0.40],  # in the workspace, above the frustum's top edge
                    [0.60, 0.3, 0.2]])
    assert visible_mask(pts, cfg, cam).tolist() == [True, False, False, False, False, False,
                                                    True]


def test_spawn_shapes_sizes_and_lying(world):
    world.reset(0)
    specs = [({"shape": "sphere", "size": [0.05]}, (0.1, 0.2), (0.1, 0.1, 0.1)),
             ({"shape": "cylinder", "size": [0.03, 0.14], "lying": True}, (0.0, -0.2),
              (0.06, 0.14, 0.06)),
             ({"shape": "cylinder", "size": [0.03, 0.14]}, (0.2, -0.2), (0.06, 0.06, 0.14)),
             ({"shape": "box", "size": [0.04, 0.06, 0.08], "mass": 0.3}, (0.2, 0.2),
              (0.04, 0.06, 0.08))]
    for spec, xy, ext in specs:
        spec = S.SHAPE_SPEC.validate(spec)
        out = world.spawn(f"my_{spec['shape']}", xy, 0.0, shape=spec)
        assert out["name"] == f"my_{spec['shape']}"
        assert str(world.data_dir / "objects") in out["path"]
        uid = world.objects[out["id"]].uid
        lo, hi = world.physics.getAABB(uid, -1)
        ext_got = np.subtract(hi, lo)  # + Bullet collision margins
        assert np.allclose(ext_got, ext, atol=0.007), (spec, ext_got)
        mass = world.physics.getDynamicsInfo(uid, -1)[0]
        assert abs(mass - spec["mass"]) < 1e-9
    for _ in range(240):
        world.step()
    for o in world.object_poses():
        assert abs(o["position"][2]) < 0.003  # resting on the table, none fell or rolled off
    for bad, field in [({"shape": "sphere", "size": np.array([0.05, 0.1])}, "shape.size"),
                       ({"shape": "box", "size": np.array([0.05, 0.05, 0.5])}, "shape.size[2]"),
                       ({"shape": "box", "size": np.array([0.05] * 3), "lying": True},
                        "shape.lying")]:
        with pytest.raises(BadRequest) as info:
            world.spawn("bad", (0.0, 0.0), 0.0, shape=bad)
        assert info.value.field == field
    with pytest.raises(BadRequest) as info:
        S.SPAWN_IN.validate({"object": "x", "shape": {"shape": "cone", "size": [0.1]}})
    assert info.value.field == "shape.shape"


def test_a_lying_cylinder_and_a_sphere_roll(world):
    world.reset(0)
    ids = [world.spawn("s", (0.0, -0.2), 0.0, shape={"shape": "sphere", "size": [0.04]})["id"],
           world.spawn("c", (0.0, 0.2), 0.0, shape={"shape": "cylinder", "size": [0.035, 0.1],
                                                      "lying": True})["id"]]
    for _ in range(120):
        world.step()
    c0 = [_aabb_centre(world, i) for i in ids]
    for i, r in zip(ids, (0.04, 0.035), strict=True):
        world.physics.resetBaseVelocity(world.objects[i].uid, [0.2, 0, 0], [0, 0.2 / r, 0])
    for _ in range(240):
        world.step()
    for i, c in zip(ids, c0, strict=True):
        assert _aabb_centre(world, i)[0] - c[0] > 0.1  # kept rolling for > 10 cm in 1 s


def test_play_errors_stop_and_robot_in_the_way(world):
    demo = validate_demo({"object": {"shape": "box", "size": [0.05, 0.05, 0.05]},
                          "initial_pause": 0.2,
                          "waypoints": [{"move": [0, 0, 0.3], "duration": 1.0}],
                          "final_pause": 0.2})
    (oid,) = _scene(world, demo, settle=240, q=np.array(rm.HOME_Q))  # hand above the spot
    with pytest.raises(Impossible) as info:
        world.tutor.play(world, demo, 99)
    assert info.value.field == "object_id"
    res, _ = _play(world, demo, oid)
    assert res["robot_contact"] and res["tracking_error_m"] > 0.02  # the palm was in the way
    world.tutor.play(world, demo, oid)
    with pytest.raises(Busy):
        world.tutor.play(world, demo, oid)
    for _ in range(120):
        world.step()
    assert world.tutor.state(world.t)["playing"] and world.tutor.state(world.t)["segment"] == 0
    assert world.tutor.stop(world) and not world.tutor.stop(world)
    assert world.tutor.result is None


def test_tremor_is_seeded_and_small(world):
    demo = validate_demo({"object": {"shape": "box", "size": [0.05, 0.05, 0.05]},
                          "initial_pause": 1.0,
                          "waypoints": [{"move": [0, 0, 0.1], "duration": 0.8}],
                          "final_pause": 0.5})
    runs = []
    for seed in (3, 3, 4):
        (oid,) = _scene(world, demo, settle=120)
        _, track = _play(world, demo, oid, sample=1, seed=seed, tremor_m=0.003)
        runs.append(track)
    still = runs[0][runs[0][:, 0] < runs[0][0, 0] + 0.9, 1:]
    spread = np.ptp(still, axis=0).max()
    assert 0.001 < spread < 0.008
    assert np.allclose(runs[0], runs[1]) and not np.allclose(runs[0], runs[2])


class _Req:
    def __init__(self, payload: dict) -> None:
        self.payload = payload
        self.replied: dict | None = None
        self.failed: RequestError | None = None

    def reply(self, obj: dict) -> None:
        self.replied = obj

    def fail(self, exc: RequestError) -> None:
        self.failed = exc


def test_service_play_is_deferred_and_stop_fails_it(tmp_path):
    svc = SimService(BusConfig(), tmp_path, SimConfig(camera_rate_hz=0.0))
    svc.world = World(svc.config, data_dir=tmp_path)
    try:
        svc._state_pub = svc._frame_pub = type("P", (), {"put": lambda self, m: None})()
        svc._restart_clock()
        demo = load_demo("short")
        spawn = S.SPAWN_IN.validate(spawn_requests(demo)[0])
        oid = svc._q_spawn(_Req(spawn))["id"]
        bad = S.TUTOR_PLAY_IN.validate({"demo": {**demo, "waypoints": [{"move": [0, 0, 0.1],
                                                                        "duration": -1}]},
                                        "object_id": oid})
        with pytest.raises(BadRequest) as info:
            svc._q_tutor_play(_Req(bad))
        assert info.value.field == "demo.waypoints[0].duration"
        req = _Req(S.TUTOR_PLAY_IN.validate({"demo": demo, "object_id": oid}))
        assert svc._q_tutor_play(req) is None
        n = 0
        while req.replied is None and n < 3000:
            svc._advance(None)
            n += 1
        out = S.TUTOR_PLAY_OUT.validate(req.replied)
        assert len(out["waypoints"]) == 2 and len(out["pauses"]) == 3
        assert svc.state()["tutor"]["segment"] == 2
        req2 = _Req(S.TUTOR_PLAY_IN.validate({"demo": demo, "object_id": oid}))
        svc._q_tutor_play(req2)
        for _ in range(10):
            svc._advance(None)
        assert svc._q_tutor_stop(_Req({})) == {"stopped": True}
        assert isinstance(req2.failed, Impossible) and req2.replied is None
    finally:
        svc.teardown()


def test_watch_pose_keeps_the_arm_out_of_view_and_out_of_the_demos(world):
    world.reset(0)
    for _ in range(480):
        world.step(AWAY)
    n = world.physics.getNumJoints(world.robot)
    boxes = np.array([world.physics.getAABB(world.robot, i)
                      for i in range(n)])  # (n, 2, 3)
    corners = boxes[:, [[0, 0, 0], [1, 1, 1], [0, 1, 0], [1, 0, 1]], [0, 1, 2]]
    assert not visible_mask(corners.reshape(-1, 3), world.cfg, world.camera.pose()).any()
    for d in bundled_demos():
        demo = load_demo(d["path"])
        r = rest_height(demo["object"])
        path = np.array([s["position"] for s in true_subgoals(demo)])
        seg = path[:-1, None] + np.linspace(0, 1, 20)[None, :, None] * np.diff(path, axis=0)[
            :, None]
        pts = seg.reshape(-1, 3)
        lo, hi = boxes[:, 0] - r - 0.02, boxes[:, 1] + r + 0.02
        inside = ((pts[:, None] >= lo[None]) & (pts[:, None] <= hi[None])).all(axis=2)
        assert not inside.any(), d["name"]
