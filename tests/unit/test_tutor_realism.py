"""The realistic tutor in a bare World (no zenoh): tremor, pace, pauses, hesitations, hand.

Each draw is checked against the range it is specified in, and against an independent
reference where one exists: the tremor against the same demo played with a steady hand
(the timing draws are a separate stream, so both runs share every phase), the hand's
occlusion against the same frame rendered with the hand moved away.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.common import robot_model as rm
from services.common.config import BusConfig
from services.common.errors import ConfigError
from services.common.geometry import look_at
from services.contracts.demo import load_demo, spawn_requests, validate_demo
from services.contracts.keys import sim as S
from services.contracts.scene import WATCH_ARM_Q
from services.perception.config import PerceptionConfig
from services.perception.pipeline import process_frame
from services.sim.config import SimConfig
from services.sim.service import SimService
from services.sim.tutor import Style, pause_length
from services.sim.world import World

AWAY = np.concatenate([WATCH_ARM_Q, rm.HAND_OPEN_Q])  # the arm out of the tutor's way
CFG = SimConfig(camera_rate_hz=0.0)
NATURAL = Style.natural(CFG)
#: four moves of 1.2-1.6 s (long enough to hesitate in), ordinary 1 s sub-goal pauses
LONG = validate_demo({
    "object": {"shape": "box", "size": [0.05, 0.05, 0.05]}, "initial_pause": 1.0,
    "waypoints": [{"move": [0, 0, 0.15], "duration": 1.4, "pause": 1.0},
                  {"move": [0, 0.12, 0], "duration": 1.6, "pause": 1.0},
                  {"move": [0, -0.12, 0], "duration": 1.6, "pause": 1.0},
                  {"move": [0, 0, -0.15], "duration": 1.2}],
    "final_pause": 1.0})


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    with World(CFG, data_dir=tmp_path_factory.mktemp("sim")) as w:
        yield w


def _scene(w: World, demo: dict, settle: int = 240) -> int:
    w.reset(0)
    ids = [w.spawn(r["object"], r["xy"], 0.0, shape=r.get("shape"))["id"]
           for r in spawn_requests(demo)]
    for _ in range(settle):
        w.step(AWAY)
    return ids[0]


def _play(w: World, demo: dict, style: Style, seed: int = 0) -> tuple[dict, np.ndarray]:
    """Play to the end from a fresh scene: (reply, track (t, x, y, z) every tick)."""
    oid = _scene(w, demo)
    w.tutor.play(w, demo, oid, seed=seed, style=style)
    track = []
    while w.tutor.result is None:
        w.step()
        if w.tutor.active:
            track.append((w.t, *w.tutor.centre()))
    res, w.tutor.result = w.tutor.result, None
    return res, np.array(track)


def _speed(track: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t, p = track[:, 0], track[:, 1:]
    return (t[1:] + t[:-1]) / 2, np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)


def test_style_defaults_come_from_the_sim_config():
    assert NATURAL.tremor_m == 0.003 and NATURAL.pace_jitter == 0.3
    assert NATURAL.pause_s == (0.5, 1.5) and NATURAL.max_hesitations == 2
    assert abs(NATURAL.tremor_rms_m - 0.003 / np.sqrt(2)) < 1e-12
    assert Style() == Style(0.0, 0.0, None, 0)  # the idealised tutor
    with pytest.raises(ConfigError) as info:
        Style(hesitation_s=(0.1, 0.35))  # as long as a pause: not a hesitation
    assert info.value.field == "hesitation_s"
    with pytest.raises(ConfigError) as info:
        SimConfig(tutor_pause_s=(1.5, 0.5))
    assert info.value.field == "tutor_pause_s"


def test_pause_length_rule():
    r = (0.5, 1.5)
    assert pause_length(1.0, 0.0, r) == 0.5 and pause_length(1.0, 0.999999, r) < 1.5
    assert pause_length(0.8, 0.0, r) == 0.5 and abs(pause_length(0.8, 1.0, r) - 1.3) < 1e-12
    assert abs(pause_length(1.4, 0.0, r) - 0.9) < 1e-12 and pause_length(1.4, 1.0, r) == 1.5
    for nominal in (0.0, 0.3, 3.0):  # none, or a deliberate short/long one: as the demo says
        assert pause_length(nominal, 0.7, r) == nominal
    assert pause_length(1.0, 0.7, None) == 1.0


def test_tremor_is_about_3_mm_around_the_smooth_path(world):
    demo = load_demo("short")
    steady, a = _play(world, demo, dataclasses.replace(NATURAL, tremor_m=0.0), seed=5)
    shaky, b = _play(world, demo, NATURAL, seed=5)
    assert steady["pauses"] == shaky["pauses"] and steady["hesitations"] == shaky["hesitations"]
    assert a.shape == b.shape and np.allclose(a[:, 0], b[:, 0])
    dev = b[:, 1:] - a[:, 1:]
    rms = float(np.sqrt((dev ** 2).sum(axis=1).mean()))
    assert shaky["tremor_m"] == 0.003 and steady["tremor_m"] == 0.0
    # the hand's 2.1 mm RMS (3 mm per-axis amplitude); the held object follows the 4-9 Hz
    # sines a little behind (measured 1.6-1.7 mm RMS, 2.3-2.5 mm at most per axis)
    assert 0.6 * shaky["tremor_rms_m"] < rms < 1.05 * shaky["tremor_rms_m"], rms
    assert 0.002 < np.abs(dev).max() < 0.0035
    # 4-9 Hz, not a drift: the deviation averages out over a second
    k = int(round(1.0 / CFG.dt))
    assert np.abs(np.convolve(dev[:, 2], np.ones(k) / k, mode="valid")).max() < 0.001


def test_pace_varies_within_30_percent_and_stays_minimum_jerk(world):
    # steady: a per-tick speed would be the tremor's (up to 0.1 m/s at 4-9 Hz)
    res, track = _play(world, LONG, dataclasses.replace(NATURAL, max_hesitations=0,
                                                        tremor_m=0.0), seed=3)
    pace = res["pace"]
    assert pace.shape == (4,) and ((pace >= 0.7) & (pace <= 1.3)).all()
    assert pace.std() > 0.03 and not np.allclose(pace, 1.0)
    nominal = np.array([w["duration"] for w in LONG["waypoints"]])
    pauses = res["pauses"]
    ends = np.array([w["t"] for w in res["waypoints"]])
    starts = np.array([p["t1"] for p in pauses[:-1]])  # every move starts as a pause ends
    assert np.allclose(ends - starts, nominal * pace, atol=2 * CFG.dt)
    held = sum(p["t1"] - p["t0"] for p in pauses)
    assert abs(res["duration_s"] - held - (nominal * pace).sum()) <= 2 * CFG.dt
    tm, v = _speed(track)
    for i, wp in enumerate(LONG["waypoints"]):  # the minimum-jerk peak of the paced move
        inside = (tm > starts[i]) & (tm < ends[i])
        peak = 1.875 * np.linalg.norm(wp["move"]) / (nominal[i] * pace[i])
        assert abs(v[inside].max() - peak) < 0.15 * peak, (i, v[inside].max(), peak)


def _planned(w: World, demo: dict, style: Style, seed: int) -> tuple[list[dict], list[dict]]:
    """(pauses, hesitations) as the tutor plans them at play(), without playing it out.

    The timing is fixed when the tutor takes hold (test_pace_... checks it is then kept)."""
    oid = _scene(w, demo, settle=1)
    w.tutor.play(w, demo, oid, seed=seed, style=style)
    pauses = [{"t0": p.t0, "t1": p.t1, "kind": p.pause_kind, "nominal_s": p.nominal}
              for p in w.tutor.phases if p.kind == "pause"]
    ends = [w.tutor.t_start] + [p.t1 for p in w.tutor.phases if p.kind == "move" and p.leg_end]
    hes = [dict(h, move=(ends[h["segment"]], ends[h["segment"] + 1]))
           for h in w.tutor.hesitations]
    w.tutor.stop(w)
    return pauses, hes


def test_subgoal_pauses_vary_in_half_to_one_and_a_half_seconds(world):
    lengths = []
    for seed in range(20):
        pauses, _ = _planned(world, LONG, NATURAL, seed)
        assert [p["kind"] for p in pauses] == ["initial", "subgoal", "subgoal", "subgoal",
                                               "final"]
        for p in pauses:
            d = p["t1"] - p["t0"]
            if p["kind"] == "subgoal":
                assert 0.5 <= d <= 1.5 and p["nominal_s"] == 1.0
                lengths.append(d)
            else:  # the start and goal states: held as the demo says
                assert abs(d - p["nominal_s"]) < 1e-9 and p["nominal_s"] == 1.0
    assert np.ptp(lengths) > 0.8 and 0.85 < np.mean(lengths) < 1.15, lengths
    # a demo's deliberate 3 s pause and its "no pause" stay as written
    odd = validate_demo({**LONG, "waypoints": [dict(LONG["waypoints"][0], pause=3.0),
                                               dict(LONG["waypoints"][1], pause=0.0),
                                               *LONG["waypoints"][2:]]})
    pauses, _ = _planned(world, odd, NATURAL, 1)
    sub = [p for p in pauses if p["kind"] == "subgoal"]
    assert len(sub) == 2 and abs(sub[0]["t1"] - sub[0]["t0"] - 3.0) < 1e-9


def test_hesitations_are_brief_stops_inside_moves_and_not_pauses(world):
    counts = []
    for seed in range(20):
        pauses, hes = _planned(world, LONG, NATURAL, seed)
        counts.append(len(hes))
        assert len(pauses) == 5
        for h in hes:
            assert 0.1 <= h["t1"] - h["t0"] < 0.28
            m0, m1 = h["move"]
            assert m0 < h["t0"] < h["t1"] < m1  # inside its move,
            for p in pauses:  # apart from every true pause
                assert h["t1"] <= p["t0"] or h["t0"] >= p["t1"]
    assert set(counts) == {0, 1, 2}, counts  # 0-2 per demo
    # played out (steady hand): a stop in the middle of a move, reported apart from pauses
    seed = next(k for k, n in enumerate(counts) if n == 2)
    res, track = _play(world, LONG, dataclasses.replace(NATURAL, tremor_m=0.0), seed=seed)
    S.TUTOR_PLAY_OUT.validate(res)
    assert len(res["hesitations"]) == 2 and len(res["pauses"]) == 5
    tm, v = _speed(track)
    for h in res["hesitations"]:
        assert not any(p["t0"] <= h["t0"] < p["t1"] for p in res["pauses"])
        inside = (tm > h["t0"] + 0.02) & (tm < h["t1"] - 0.02)
        assert inside.any() and v[inside].max() < 0.01  # a (near-)stop
        before = (tm > h["t0"] - 0.5) & (tm < h["t0"] - 0.3)
        assert v[before].max() > 0.05  # in the middle of a move


def test_same_seed_same_demo_other_seed_other(world):
    demo = load_demo("short")
    a, ta = _play(world, demo, NATURAL, seed=7)
    b, tb = _play(world, demo, NATURAL, seed=7)
    c, tc = _play(world, demo, NATURAL, seed=8)
    assert np.array_equal(ta, tb) and a["pauses"] == b["pauses"]
    assert np.array_equal(a["pace"], b["pace"]) and a["hesitations"] == b["hesitations"]
    assert not np.array_equal(a["pace"], c["pace"]) and a["pauses"] != c["pauses"]
    assert ta.shape != tc.shape or not np.allclose(ta, tc)


def test_ideal_style_is_the_demo_as_written(world):
    demo = load_demo("short")
    res, _ = _play(world, demo, Style(), seed=7)
    assert np.array_equal(res["pace"], np.ones(2)) and res["hesitations"] == []
    assert [p["t1"] - p["t0"] for p in res["pauses"]] == pytest.approx([1.5, 1.0, 1.5])
    assert res["tremor_m"] == 0.0 and not res["tutor_hand"]


def test_the_visible_hand_occludes_is_not_perceived_and_goes(world):
    demo = load_demo("short")
    oid = _scene(world, demo)
    n_bodies = world.physics.getNumBodies()
    pcfg = PerceptionConfig()
    cam = look_at(CFG.camera_eye, CFG.camera_target)
    world.tutor.play(world, demo, oid, seed=2, style=dataclasses.replace(NATURAL, hand=True))
    hand = world.tutor.hand
    assert hand >= 0 and world.physics.getNumBodies() == n_bodies + 1
    hidden, errs, shift, base = [], [], [], []
    while world.tutor.result is None:
        world.step()
        if world.tick % 24 or not world.tutor.active:
            continue
        true = world.tutor.centre()
        centres, obj_px = [], []
        for away in (False, True):  # this frame with the hand, then with it moved away
            if away:
                world.physics.resetBasePositionAndOrientation(hand, [0, 0, -5], [0, 0, 0, 1])
            f = world.render()
            labels = world.labels()["object"]
            if not away:
                on_hand = world.camera.seg == hand
                assert on_hand.sum() > 200 and (labels[on_hand] == -1).all()
            obj_px.append(int((labels == oid).sum()))
            res = process_frame(f["range"], f["amplitude"], (f["fx"], f["fy"], f["cx"], f["cy"]),
                                pcfg, cam)
            assert len(res.objects) == 1  # the hand is no object of its own...
            centres.append(res.objects[0].center)
        hidden.append(1.0 - obj_px[0] / obj_px[1])
        errs.append(float(np.linalg.norm(centres[0] - true)))
        base.append(float(np.linalg.norm(centres[1] - true)))
        shift.append(float(np.linalg.norm(centres[0] - centres[1])))
    res = world.tutor.result
    world.tutor.result = None
    assert res["tutor_hand"] and len(errs) > 40
    assert np.mean(hidden) > 0.1 and min(hidden) > 0.0  # the thumb hides part of the front
    # ...nor part of the object: the centre stays where it is seen without the hand (the
    # single oblique view itself puts a bounding-box centre 1-2 cm from the true one;
    # measured: median 1.7 cm, max 2.3 cm without the hand, 1.5 / 2.9 cm with it)
    assert np.median(errs) < 0.02 and max(errs) < 0.03, (np.median(errs), max(errs))
    assert np.median(errs) < np.median(base) + 0.005, (np.median(errs), np.median(base))
    assert np.median(shift) < 0.006 and max(shift) < 0.015, (np.median(shift), max(shift))
    assert world.tutor.hand == -1 and world.physics.getNumBodies() == n_bodies


def test_the_hand_goes_on_stop_and_on_reset(world):
    demo = load_demo("short")
    oid = _scene(world, demo)
    n = world.physics.getNumBodies()
    world.tutor.play(world, demo, oid, style=Style(hand=True))
    for _ in range(10):
        world.step()
    assert world.physics.getNumBodies() == n + 1
    assert world.tutor.stop(world) and world.tutor.hand == -1
    assert world.physics.getNumBodies() == n
    world.tutor.play(world, demo, oid, style=Style(hand=True))
    world.step()
    world.reset(0)
    assert world.tutor.hand == -1 and not world.tutor.active
    assert world.physics.getNumBodies() == n - 1  # the object went too


class _Req:
    def __init__(self, payload: dict) -> None:
        self.payload = payload
        self.replied: dict | None = None
        self.failed = None

    def reply(self, obj: dict) -> None:
        self.replied = obj

    def fail(self, exc: object) -> None:
        self.failed = exc


def test_service_plays_the_realistic_tutor_by_default(tmp_path):
    svc = SimService(BusConfig(), tmp_path, CFG)
    svc.world = World(svc.config, data_dir=tmp_path)
    try:
        svc._state_pub = svc._frame_pub = type("P", (), {"put": lambda self, m: None})()
        svc._restart_clock()
        demo = load_demo("short")
        out = {}
        for name, extra in (("default", {}), ("ideal", {"ideal": True, "tutor_hand": True}),
                            ("still", {"tremor_m": 0.0})):
            svc._q_reset(_Req({"seed": 0}))
            oid = svc._q_spawn(_Req(S.SPAWN_IN.validate(spawn_requests(demo)[0])))["id"]
            req = _Req(S.TUTOR_PLAY_IN.validate({"demo": demo, "object_id": oid, "seed": 4,
                                                 **extra}))
            svc._q_tutor_play(req)
            for _ in range(4000):
                if req.replied is not None:
                    break
                svc._advance(None)
            out[name] = S.TUTOR_PLAY_OUT.validate(req.replied)
        d, i, s = out["default"], out["ideal"], out["still"]
        assert d["tremor_m"] == 0.003 and s["tremor_m"] == 0.0 and i["tremor_m"] == 0.0
        assert not np.allclose(d["pace"], 1.0) and np.array_equal(i["pace"], [1.0, 1.0])
        assert np.array_equal(d["pace"], s["pace"]) and d["pauses"] == s["pauses"]
        assert i["tutor_hand"] and not d["tutor_hand"]
    finally:
        svc.teardown()
