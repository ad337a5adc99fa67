"""The recorder on a real stack: an MCAP every tool can open, replayed into perception alone,
and the live Foxglove view over a WebSocket."""

from __future__ import annotations

import json
import struct
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from deploy.compose import Stack
from services.common.bus import Bus
from services.recorder.replay import read_streams
from services.recorder.view import LiveView
from tests.conftest import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    """A stack with the recorder: spawn a mug, look at it, move the arm, then stop."""
    data_dir = tmp_path_factory.mktemp("data")
    path = data_dir / "rec.mcap"
    mp = pytest.MonkeyPatch()
    mp.setenv("SCAFFOLD_RECORDER_PATH", str(path))
    ns = f"rec{uuid.uuid4().hex[:8]}"
    st = Stack(ns, f"tcp/127.0.0.1:{free_port()}", data_dir, extra=["recorder"])
    st.start(wait=True, timeout=180)
    live: dict = {}
    try:
        with Bus(st.bus_cfg) as bus:
            view = LiveView(bus, port=0)
            try:
                got = _ws_messages(view.port, ("/camera/range", "/tf"), bus)
            finally:
                view.close()
            live["ws"] = got
            bus.request("sim", "scene/reset", {"seed": 3}, timeout=30)
            bus.request("sim", "scene/spawn", {"object": "mug", "xy": np.zeros(2),
                                               "yaw_deg": 30.0}, timeout=30)
            for _ in range(3):
                bus.request("perception", "snapshot", {"fresh": True}, timeout=30)
            bus.request("force_control", "move_joints",
                        {"q": np.array([0.5, 0.6, -0.5, -1.6, 0.5, 0.7, 1.1]),
                         "duration_s": 0.5}, timeout=60)
            for _ in range(2):
                bus.request("perception", "snapshot", {"fresh": True}, timeout=30)
            live["state"] = bus.request("recorder", "state", {}, timeout=10)
    finally:
        st.stop()
        mp.undo()
    yield {"path": path, "data_dir": data_dir, **live}


def _ws_messages(port: int, topics: tuple[str, ...], bus: Bus) -> dict[str, int]:
    """Subscribe like Foxglove does; count binary messages per topic for a few seconds."""
    from websockets.sync.client import connect

    counts = dict.fromkeys(topics, 0)
    stop = threading.Event()

    def poke() -> None:  # keep frames coming while the client listens
        while not stop.is_set():
            try:
                bus.request("sim", "camera/capture", {}, timeout=5)
                bus.request("sim", "clock", {"step_s": 0.05}, timeout=5)
            except Exception:  # noqa: BLE001 - only a source of traffic
                pass
            time.sleep(0.05)

    th = threading.Thread(target=poke, daemon=True)
    th.start()
    try:
        with connect(f"ws://127.0.0.1:{port}",
                     subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
            channels: dict[int, str] = {}
            subs: dict[int, str] = {}
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not all(counts.values()):
                try:
                    msg = ws.recv(timeout=1.0)
                except TimeoutError:
                    continue
                if isinstance(msg, str):
                    doc = json.loads(msg)
                    if doc.get("op") == "advertise":
                        new = []
                        for ch in doc["channels"]:
                            channels[ch["id"]] = ch["topic"]
                            if ch["topic"] in topics:
                                sid = len(subs) + 1
                                subs[sid] = ch["topic"]
                                new.append({"id": sid, "channelId": ch["id"]})
                        if new:
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                elif msg[0] == 1:
                    (sid,) = struct.unpack_from("<I", msg, 1)
                    if sid in subs:
                        counts[subs[sid]] += 1
    finally:
        stop.set()
        th.join(timeout=10)
    return counts


def test_live_view_serves_images_and_transforms(recorded: dict) -> None:
    assert recorded["ws"]["/camera/range"] > 0 and recorded["ws"]["/tf"] > 0, recorded["ws"]


def test_recording_opens_and_every_channel_has_a_schema(recorded: dict) -> None:
    from mcap.reader import make_reader

    with open(recorded["path"], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {}
    for ch in summary.channels.values():
        assert ch.schema_id in summary.schemas, ch.topic
        topics[ch.topic] = summary.schemas[ch.schema_id].name
    for t, schema in (("/camera/range", "foxglove.RawImage"), ("/tf", "foxglove.FrameTransforms"),
                      ("/perception/objects", "foxglove.SceneUpdate"),
                      ("/bus/sim/robot/state", "scaffold.sim/robot/state")):
        assert topics.get(t) == schema, (t, topics)
    counts = summary.statistics.channel_message_counts
    assert all(counts.get(ch.id, 0) > 0 for ch in summary.channels.values()
               if ch.topic in ("/camera/range", "/tf", "/bus/sim/robot/state"))
    assert recorded["state"]["dropped"] == 0


def test_replay_gives_perception_the_same_objects(recorded: dict) -> None:
    """Perception alone (no sim) on the replayed frames finds what it found live."""
    from bench.recording import compare_replay

    out = compare_replay(recorded["path"], recorded["data_dir"])
    assert out["published"].get("sim/camera/range", 0) > 0
    assert out["live_frames"] and any(m["objects"] for _t, _k, m in read_streams(
        recorded["path"], ["perception/objects"])), "no objects were perceived live"
    assert out["matched"] >= 0.9 * out["live_frames"], out
    assert out["count_mismatch"] == 0 and out["max_centre_diff_m"] <= 1e-3, out


def test_a_killed_recorder_leaves_a_readable_file(tmp_path: Path, recorded: dict) -> None:
    """Cut the file mid-way (as a kill leaves it): read up to the last whole chunk."""
    data = recorded["path"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    status: dict = {}
    n = sum(1 for _ in read_streams(cut, ["sim/robot/state"], status))
    assert status["truncated"] and n > 0


def test_scaffold_replay_starts_perception_alone_and_publishes(recorded: dict) -> None:
    import io

    from orchestrator.cli.app import main

    out = io.StringIO()
    rc = main(["replay", str(recorded["path"]), "--rate", "0", "--json",
               "--endpoint", f"tcp/127.0.0.1:{free_port()}", "--ns", f"cr{uuid.uuid4().hex[:6]}",
               "--data-dir", str(recorded["data_dir"])], out=out)
    doc = json.loads(out.getvalue())
    assert rc == 0 and doc["published"]["sim/camera/range"] > 0
    assert doc["published"]["sim/robot/state"] > 0 and doc["truncated"] is False


def test_up_detach_record_runs_the_recorder_until_down(tmp_path: Path) -> None:
    import io

    from mcap.reader import make_reader

    from orchestrator.cli.app import main

    common = ["--endpoint", f"tcp/127.0.0.1:{free_port()}", "--ns", f"up{uuid.uuid4().hex[:6]}",
              "--data-dir", str(tmp_path / "data")]
    assert main(["up", "--detach", "--record", "--runs-dir", str(tmp_path / "runs"), *common],
                out=io.StringIO()) == 0
    try:
        out = io.StringIO()
        assert main(["status", "--json", *common], out=out) == 0
        names = {p["name"] for p in json.loads(out.getvalue())["processes"]}
        assert {"recorder", "sim", "perception"} <= names
        time.sleep(2.0)
    finally:
        assert main(["down", *common], out=io.StringIO()) == 0
    (rec,) = list((tmp_path / "runs").glob("*/recording.mcap"))
    with open(rec, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and any(c.topic == "/bus/sim/robot/state"
                                       for c in summary.channels.values())
