"""Recording records round-trip exactly; the recorder's queue is bounded; optional processes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from deploy.compose import load_topology
from services.common.errors import ConfigError
from services.contracts.keys import sim as S
from services.recorder.bridge import SampleQueue, SimClock
from services.recorder.records import from_record, json_schema, to_record
from services.recorder.replay import raw_image


def test_a_robot_state_round_trips_through_json_with_its_dtypes() -> None:
    rng = np.random.default_rng(0)
    msg = {"tick": 7, "t": 0.029, "q": rng.normal(size=23), "dq": rng.normal(size=23),
           "wrench": rng.normal(size=6), "touch": rng.integers(0, 2, 16).astype(np.uint8)}
    back = from_record(json.loads(json.dumps(to_record(msg))), S.ROBOT_STATE)
    for k in ("q", "dq", "wrench", "touch"):
        assert back[k].dtype == msg[k].dtype and np.array_equal(back[k], msg[k]), k
    assert back["tick"] == 7 and back["t"] == 0.029


def test_a_large_array_keeps_its_bytes_and_nan_survives() -> None:
    img = np.random.default_rng(1).random((9, 11)).astype(np.float32)
    img[2, 3] = np.nan
    small = np.array([1.0, np.nan, 3.0])
    rec = json.loads(json.dumps(to_record({"range": img, "v": small}), allow_nan=False))
    back = from_record(rec, None)
    assert back["range"].dtype == np.float32 and back["range"].tobytes() == img.tobytes()
    assert rec["v"] == [1.0, None, 3.0]


def test_json_schema_names_every_declared_field() -> None:
    doc = json_schema(S.ROBOT_STATE, "scaffold.sim/robot/state")
    assert doc["title"] == "scaffold.sim/robot/state"
    assert set(doc["properties"]) == {f.name for f in S.ROBOT_STATE.fields}


def test_raw_image_reads_the_foxglove_protobuf() -> None:
    from foxglove import messages as fm

    img = np.arange(12, dtype=np.uint16).reshape(3, 4)
    data = fm.RawImage(width=4, height=3, encoding="16UC1", step=8, data=img.tobytes()).encode()
    assert np.array_equal(raw_image(data), img)


def test_the_queue_drops_the_newest_when_full() -> None:
    q = SampleQueue(3)
    for i in range(5):
        q.put(i, "k")
    seen: list[int] = []
    assert q.drain(lambda _k, v: seen.append(v), 10) == 3
    assert seen == [0, 1, 2] and q.dropped == 2


def test_sim_time_continues_across_resets() -> None:
    c = SimClock()
    assert c.advance(1.0) == 1_000_000_000
    assert c.advance(0.5) == 1_500_000_000  # a reset: the new episode follows the old one
    assert c.ns() == 1_500_000_000


def test_optional_processes_start_only_when_asked_for() -> None:
    topo = load_topology()
    assert "recorder" not in topo.default().names
    assert "recorder" in topo.default(["recorder"]).names
    with pytest.raises(ConfigError):
        topo.default(["nonesuch"])


def test_without_rewires_dependents_to_what_the_dropped_one_needed() -> None:
    topo = load_topology().without(["sim"])
    assert "sim" not in topo.names
    assert topo.get("perception").depends_on == ("router",)


def test_the_shipped_foxglove_layout_is_current() -> None:
    from services.recorder import layout

    assert layout.main(["--check", str(layout.DEFAULT_PATH)]) == 0
    doc = json.loads(layout.DEFAULT_PATH.read_text())
    text = json.dumps(doc)
    for topic in ("/camera/range", "/perception/objects", "/affordance/voxels", "/log"):
        assert topic in text


def test_camera_hz_thins_the_recorded_frames(tmp_path) -> None:
    import foxglove

    from services.recorder.bridge import Bridge

    b = Bridge("t", foxglove.Context(), camera_hz=10.0)
    frame = {"range": np.ones((4, 4), np.float32), "amplitude": np.ones((4, 4), np.uint16),
             "fx": 1.0, "fy": 1.0, "cx": 2.0, "cy": 2.0}
    for k in range(30):  # 30 frames over one sim second
        b.handle("scaffold/t/sim/robot/state", {"t": k / 30})
        b.handle("scaffold/t/sim/camera/range", {**frame, "tick": k, "t": k / 30})
    assert b.counts["sim/camera/range"] == 10 and b.skipped_frames == 20


def test_frames_match_in_order_and_missing_ones_are_passed_over() -> None:
    from services.recorder.replay import match_frames

    live = [{"tick": k % 4, "t": (k % 4) / 30, "objects": []} for k in range(8)]  # a reset
    again = [live[1], live[3], live[6]]
    pairs = match_frames(live, again)
    assert [p[1] is q for p, q in zip(pairs, again, strict=True)] == [True] * 3


def test_a_frame_published_twice_pairs_in_order() -> None:
    from services.recorder.replay import match_frames

    a1, a2 = {"tick": 5, "t": 0.1, "objects": [1]}, {"tick": 5, "t": 0.1, "objects": [1, 2]}
    b1, b2 = dict(a1), dict(a2)
    assert match_frames([a1, a2], [b1, b2]) == [(a1, b1), (a2, b2)]
