"""The perception service behind a fake bus: frames in, objects out, deferred replies,
calibration that survives a restart, and refusals that name the field."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from services.common.codec import decode, encode
from services.common.config import BusConfig
from services.common.errors import RequestError
from services.contracts.keys.perception import (
    CALIBRATE_OUT,
    CAMERA_FRAME,
    MARKER_OUT,
    OBJECTS,
    SNAPSHOT_OUT,
)
from services.perception import synthetic as S
from services.perception.config import PerceptionConfig
from services.perception.service import PerceptionService
from tests.unit.fakes import FakeBus, FakeQuery

CAM = S.Camera()


def make(tmp_path: Path, **cfg) -> PerceptionService:
    svc = PerceptionService(BusConfig(), tmp_path, PerceptionConfig(**cfg))
    svc.bus = FakeBus()  # type: ignore[assignment]
    svc.setup()
    return svc


def query(svc: PerceptionService, path: str, payload=None) -> FakeQuery:
    q = FakeQuery(f"perception/{path}", payload if payload is not None else {})
    svc.bus.queryables[f"perception/{path}"](q)
    svc.step(0)
    return q


def frame_msg(tick: int, shapes, noise=0.01) -> dict:
    r, a = S.render(CAM, shapes, table=S.table_box(), noise_m=noise, seed=tick)
    fx, fy, cx, cy = CAM.intrinsics
    return {"tick": tick, "t": tick / 30, "range": r, "amplitude": a,
            "fx": fx, "fy": fy, "cx": cx, "cy": cy, "extra": "ignored"}


def send(svc: PerceptionService, msg: dict) -> None:
    cb, schema = svc.bus.subs["sim/camera/range"]
    cb(schema.validate(decode(encode(msg))), "sim/camera/range")
    svc.step(0)


MUG = [S.Cylinder(0.55, 0.0, 0.05, 0.0, 0.11)]


def calibrate(svc: PerceptionService) -> FakeQuery:
    rng = np.random.default_rng(0)
    rob = np.c_[rng.uniform(0.3, 0.8, 9), rng.uniform(-0.3, 0.3, 9), rng.uniform(0.1, 0.4, 9)]
    inv = np.linalg.inv(CAM.pose)
    cam = rob @ inv[:3, :3].T + inv[:3, 3]
    return query(svc, "calibrate", {"camera": cam, "robot": rob})


def test_objects_published_per_frame_with_stable_ids(tmp_path):
    svc = make(tmp_path)
    for tick in range(5):
        send(svc, frame_msg(tick, MUG))
    sent = svc.bus.pubs["perception/objects"].sent
    assert len(sent) == 5
    for msg in sent:
        OBJECTS.validate(msg)
        assert msg["frame"] == "camera" and [o["id"] for o in msg["objects"]] == [1]
    st = svc.state()
    assert st["frames_processed"] == 5 and not st["calibrated"]
    assert st["ms_mean"] > 0 and st["ms_p99"] >= st["ms_mean"] * 0.5
    assert st["tracked_objects"] == 1 and st["dropped_frames"] == 0


def test_calibrate_then_robot_frame_and_survives_restart(tmp_path):
    svc = make(tmp_path)
    q = calibrate(svc)
    assert q.err is None, q.err
    CALIBRATE_OUT.validate(q.ok)
    assert q.ok["rms_m"] < 1e-6 and q.ok["n"] == 9 and q.ok["persisted"]
    np.testing.assert_allclose(q.ok["transform"], CAM.pose, atol=1e-6)
    send(svc, frame_msg(1, MUG))
    (obj,) = svc.bus.pubs["perception/objects"].sent[-1]["objects"]
    assert svc.bus.pubs["perception/objects"].sent[-1]["frame"] == "robot"
    assert np.hypot(obj["center"][0] - 0.55, obj["center"][1]) < 0.02
    svc.teardown()

    again = make(tmp_path)  # a restarted service reads the stored calibration
    q = query(again, "calibration")
    assert q.ok["calibrated"] and q.ok["rms_m"] < 1e-6
    np.testing.assert_allclose(q.ok["transform"], CAM.pose, atol=1e-6)
    assert again.state()["calibrated"]
    again.teardown()


def test_snapshot_fresh_is_answered_by_the_next_frame(tmp_path):
    svc = make(tmp_path)
    q = query(svc, "snapshot", {"fresh": True})
    assert q.ok is None and q.err is None  # deferred
    assert svc.state()["waiting"]["snapshot"] == 1
    send(svc, frame_msg(7, MUG))
    assert q.ok is not None
    SNAPSHOT_OUT.validate(q.ok)
    (obj,) = q.ok["objects"]
    assert q.ok["tick"] == 7
    assert obj["points"].dtype == np.float32 and obj["points"].shape == (obj["n_points"], 3)
    assert obj["voxels"].shape == (obj["n_voxels"], 3)
    stale = query(svc, "snapshot", {"fresh": False})
    assert stale.ok["tick"] == 7  # immediately, from the last frame


def test_marker_query_waits_for_frames(tmp_path):
    svc = make(tmp_path)
    q = query(svc, "marker", {"frames": 2})
    led = S.Sphere((0.6, 0.0, 0.3), 0.012)
    send(svc, frame_msg(1, [led]))
    assert q.ok is None
    send(svc, frame_msg(2, [led]))
    MARKER_OUT.validate(q.ok)
    assert q.ok["found"] and q.ok["n_frames"] == 2 and q.ok["n_pixels"] > 3
    inv = np.linalg.inv(CAM.pose)
    truth = inv[:3, :3] @ np.array(led.center) + inv[:3, 3]
    assert np.linalg.norm(q.ok["camera_xyz"] - truth) < 0.02
    q2 = query(svc, "marker")
    send(svc, frame_msg(3, MUG))
    assert q2.ok["found"] is False and q2.ok["n_frames"] == 0


def test_waiters_expire_with_not_ready(tmp_path):
    svc = make(tmp_path, wait_timeout_s=0.01)
    q = query(svc, "snapshot")
    m = query(svc, "marker")
    svc._expire(time.monotonic() + 1.0)
    assert q.err["code"] == "not_ready" and m.err["code"] == "not_ready"


@pytest.mark.parametrize("path,payload,field", [
    ("calibrate", {"camera": np.zeros((3, 3)), "robot": np.zeros((3, 3))}, "camera"),
    ("calibrate", {"camera": np.zeros((9, 2)), "robot": np.zeros((9, 3))}, "camera"),
    ("calibrate", {"camera": np.random.rand(9, 3)}, "robot"),
    ("calibrate", {"camera": np.random.rand(9, 3), "robot": np.random.rand(8, 3)}, "robot"),
    ("snapshot", {"fresh": "yes"}, "fresh"),
    ("marker", {"frames": 0}, "frames"),
    ("marker", {"bogus": 1}, "bogus"),
    ("calibration", [1, 2], "payload"),
])
def test_bad_requests_name_the_field(tmp_path, path, payload, field):
    svc = make(tmp_path)
    q = query(svc, path, payload)
    assert q.ok is None and q.err["code"] == "bad_request" and q.err["field"] == field


def test_garbage_bytes_get_an_error_reply(tmp_path):
    svc = make(tmp_path)
    q = query(svc, "calibrate", b"\xc1\xff\x00")
    assert q.err["code"] == "bad_request"
    assert query(svc, "calibration").ok == {"calibrated": False}


def test_malformed_frames_are_rejected_or_skipped_never_fatal(tmp_path):
    svc = make(tmp_path)
    good = frame_msg(1, MUG)
    with pytest.raises(RequestError):
        CAMERA_FRAME.validate(dict(good, range=np.full((144, 176), np.nan, np.float32)))
    with pytest.raises(RequestError):
        CAMERA_FRAME.validate(dict(good, amplitude=good["amplitude"].astype(np.float32)))
    bad = dict(good, amplitude=good["amplitude"][:10])  # passes the schema, fails the frame
    send(svc, bad)
    assert svc.state()["bad_frames"] == 1 and svc.state()["frames_processed"] == 0
    send(svc, good)
    assert svc.state()["frames_processed"] == 1


def test_every_frame_is_processed_in_order_by_default(tmp_path):
    """A lockstep sim's frames are all processed: the tracker's history is then the seed's."""
    svc = make(tmp_path)
    cb, schema = svc.bus.subs["sim/camera/range"]
    for t in range(4):
        cb(schema.validate(frame_msg(t, MUG)), "sim/camera/range")
    svc.step(0)
    st = svc.state()
    assert st["dropped_frames"] == 0 and st["frames_processed"] == 4 and st["last_tick"] == 3


def held_msg(tick: int, held: bool) -> dict:
    return dict(frame_msg(tick, MUG), held=held)


def test_a_fresh_look_is_answered_by_the_held_frame(tmp_path):
    """While the sim moves, a fresh look waits for the frame of the tick it holds at; once
    held, a look is answered at once from that frame, however late it is asked."""
    svc = make(tmp_path)
    send(svc, held_msg(1, False))
    q = query(svc, "snapshot", {"fresh": True})
    send(svc, held_msg(2, False))
    assert q.ok is None  # a moving frame does not answer
    send(svc, held_msg(3, True))
    assert q.ok is not None and q.ok["tick"] == 3
    again = query(svc, "snapshot", {"fresh": True})
    assert again.ok is not None and again.ok["tick"] == 3  # held: at once, the same tick
    send(svc, held_msg(4, False))  # woken: the held frame no longer answers
    late = query(svc, "snapshot", {"fresh": True})
    assert late.ok is None
    for k in range(5, 5 + PerceptionConfig().held_wait_frames):
        send(svc, held_msg(k, False))  # a sim that never holds: the newest after a few
    assert late.ok is not None
    svc.teardown()


def test_a_marker_look_on_a_held_frame_needs_one_frame(tmp_path):
    svc = make(tmp_path)
    send(svc, held_msg(1, True))
    q = query(svc, "marker", {"frames": 5})
    assert q.ok is not None and q.ok["n_frames"] <= 1
    svc.teardown()


def test_a_marker_look_while_moving_is_read_from_the_held_frame(tmp_path):
    """A look asked just before the sim holds is read from the held frame, as one asked just
    after (the arm's last moving frame is not what the camera sees once it stops)."""
    svc = make(tmp_path)
    led_moving = S.Sphere((0.6, 0.05, 0.3), 0.012)
    led_held = S.Sphere((0.6, 0.0, 0.3), 0.012)
    q = query(svc, "marker")
    send(svc, dict(frame_msg(1, [led_moving]), held=False))
    assert q.ok is None
    send(svc, dict(frame_msg(2, [led_held]), held=True))
    late = query(svc, "marker")
    assert q.ok["found"] and late.ok["found"]
    assert np.allclose(q.ok["camera_xyz"], late.ok["camera_xyz"])
    send(svc, dict(frame_msg(3, [led_moving]), held=False))
    never = query(svc, "marker")  # a sim that moves on: the newest frame after a few
    for k in range(PerceptionConfig().held_wait_frames):
        assert never.ok is None
        send(svc, dict(frame_msg(4 + k, [led_moving]), held=False))
    assert never.ok["found"] and never.ok["n_frames"] == 1
    svc.teardown()


def test_newest_only_drops_frames_that_arrive_faster_than_processing(tmp_path):
    svc = make(tmp_path, every_frame=False)
    cb, schema = svc.bus.subs["sim/camera/range"]
    msgs = [schema.validate(frame_msg(t, MUG)) for t in range(4)]
    for m in msgs:
        cb(m, "sim/camera/range")  # no main-thread step in between
    svc.step(0)
    st = svc.state()
    assert st["dropped_frames"] == 3 and st["frames_processed"] == 1 and st["last_tick"] == 3


def test_corrupt_stored_calibration_is_ignored(tmp_path):
    svc = make(tmp_path)
    svc.store.put("calibration", {"transform": np.eye(4) * 3, "rms_m": 0.0})
    svc.teardown()
    again = make(tmp_path)
    assert not again.state()["calibrated"]
    again.teardown()


def test_a_new_scene_forgets_the_old_tracks(tmp_path):
    """A held sim shows a reset scene in one frame: the old object must not linger as an
    unseen track (it would on its own for track_max_missing frames)."""
    svc = make(tmp_path)
    send(svc, dict(frame_msg(1, MUG), scene=0, held=True))
    assert len(svc.core.objects) == 1
    send(svc, dict(frame_msg(2, []), scene=0, held=True))
    assert len(svc.core.objects) == 1  # the same scene: an unseen track lives on a while
    send(svc, dict(frame_msg(3, []), scene=1, held=True))
    assert svc.core.objects == []
    svc.teardown()


def test_a_bad_fit_is_refused_and_kept_fits_can_be_listed_and_restored(tmp_path):
    svc = make(tmp_path)
    assert calibrate(svc).err is None  # a good fit (rms ~0)
    rng = np.random.default_rng(0)
    cam = rng.uniform(-0.3, 0.3, (9, 3)) + [0, 0, 1.0]
    q = query(svc, "calibrate", {"camera": cam, "robot": rng.uniform(-1, 1, (9, 3))})
    assert q.err is not None and q.err["field"] == "camera" and "over the limit" in q.err["message"]
    kept = query(svc, "calibration").ok
    assert kept["calibrated"] and kept["rms_m"] < 1e-6  # the one in use stays
    assert calibrate(svc).err is None
    fits = query(svc, "calibration/history").ok["fits"]
    assert [f["index"] for f in fits] == [0, 1] and all(f["rms_m"] < 1e-6 for f in fits)
    assert query(svc, "calibration/restore", {"index": 1}).ok["calibrated"]
    q = query(svc, "calibration/restore", {"index": 5})
    assert q.err["field"] == "index" and "2 kept" in q.err["message"]
    svc.teardown()


def test_an_oversized_request_is_refused_unread(tmp_path):
    from services.common.bus import MAX_PAYLOAD_BYTES

    svc = make(tmp_path)
    q = query(svc, "calibrate", b"\x00" * (MAX_PAYLOAD_BYTES + 1))
    assert q.err is not None and q.err["field"] == "payload" and "limit" in q.err["message"]
    assert query(svc, "calibration").ok["calibrated"] is False  # nothing stored changed
    svc.teardown()
