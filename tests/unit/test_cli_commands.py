"""The scaffold CLI: argument parsing and command output, against a fake bus (no zenoh)."""

from __future__ import annotations

import io
import json
import socket
from collections.abc import Callable

import numpy as np
import pytest

from orchestrator.cli import common
from orchestrator.cli.app import main
from orchestrator.cli.parser import build_parser
from services.common.errors import RemoteError
from tests.unit.conftest import FakeConnector


class FakeBus:
    """Answers (service, path) from handlers; records every request."""

    def __init__(self, handlers: dict[tuple[str, str], Callable[[dict], object]]) -> None:
        self.handlers = handlers
        self.calls: list[tuple[str, str, dict]] = []

    def request(self, service: str, path: str, payload=None, *, timeout: float = 5.0):
        self.calls.append((service, path, payload or {}))
        return self.handlers[(service, path)](payload or {})


class Fake:
    """``fake(handlers)`` makes the bus; ``fake.run(argv)`` runs scaffold against it."""

    def __init__(self) -> None:
        self.connect: FakeConnector | None = None

    def __call__(self, handlers: dict[tuple[str, str], Callable[[dict], object]]) -> FakeBus:
        bus = FakeBus(handlers)
        self.connect = FakeConnector(bus)
        return bus

    def run(self, argv: list[str]) -> tuple[int, str]:
        return run(argv, self.connect)


@pytest.fixture
def fake() -> Fake:
    return Fake()


def run(argv: list[str], connect: FakeConnector | None = None) -> tuple[int, str]:
    out = io.StringIO()
    rc = main(argv, out=out, connect=connect)
    return rc, out.getvalue()


def snapshot() -> dict:
    return {"tick": 12, "t": 0.05, "frame": "robot", "objects": [{
        "id": 3, "center": np.array([0.551, 0.002, 0.05]), "extent": np.array([0.1, 0.08, 0.1]),
        "min": np.zeros(3), "max": np.ones(3), "n_points": 812, "n_voxels": 300, "visible": True,
        "points": np.zeros((812, 3), np.float32), "voxels": np.zeros((300, 3), np.float32)}]}


def test_every_command_takes_the_common_flags() -> None:
    parser = build_parser()
    common = ["--ns", "n1", "--endpoint", "tcp/127.0.0.1:7555", "--data-dir", "/tmp/x"]
    for argv in (["up", "--detach"], ["down"], ["status", "--json"], ["logs", "sim"],
                 ["state", "sim", "--json"], ["objects"], ["scene", "spawn", "--object", "mug"],
                 ["scene", "reset", "--seed", "4"], ["perceive", "--json"], ["calibrate"],
                 ["demo"]):
        a = parser.parse_args(argv + common)
        assert (a.ns, a.endpoint, a.data_dir) == ("n1", "tcp/127.0.0.1:7555", "/tmp/x"), argv


def test_spawn_arguments() -> None:
    a = build_parser().parse_args(
        ["scene", "spawn", "--object", "mug", "--xy", "0.1,-0.05", "--yaw", "90"])
    assert a.xy == (0.1, -0.05) and a.yaw == 90.0 and a.object == "mug"
    for bad in (["--xy", "0.1"], ["--xy", "a,b"], ["--yaw", "nan"]):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["scene", "spawn", "--object", "mug", *bad])
    with pytest.raises(SystemExit):
        build_parser().parse_args(["scene", "spawn"])  # --object is required


def test_no_launch_without_a_stack_is_a_clear_error(capsys: pytest.CaptureFixture) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, not listening: nothing accepts
        rc, _ = run(["perceive", "--no-launch", "--endpoint", f"tcp/127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert rc == 3 and "no scaffold stack at" in err and "scaffold up" in err
    assert "Traceback" not in err


def test_state_json_has_arrays_as_lists(fake) -> None:
    fake({("sim", "state"): lambda _p: {"q": np.arange(23.0), "img": np.zeros((100, 100)),
                                        "bus": {"queries": 3}}})
    rc, out = fake.run(["state", "sim", "--json"])
    doc = json.loads(out)
    assert rc == 0 and doc["q"] == list(range(23)) and len(doc["img"]) == 100
    rc, out = fake.run(["state", "sim"])
    doc = json.loads(out)
    assert doc["img"] == "<float64 array 100x100>" and doc["q"][-1] == 22


def test_remote_error_prints_code_and_field_and_exits_3(fake, capsys) -> None:
    def spawn(_p):
        raise RemoteError("impossible", "(0.65, 0.0) is off the table", "xy",
                          "scaffold/x/sim/spawn")

    bus = fake({("sim", "scene/spawn"): spawn})
    rc, _ = fake.run(["scene", "spawn", "--object", "mug", "--xy", "0.05,0", "--yaw", "30"])
    err = capsys.readouterr().err
    assert rc == 3
    assert err.strip() == "error: impossible: (0.65, 0.0) is off the table (field xy)"
    payload = bus.calls[0][2]
    assert payload["object"] == "mug" and payload["yaw_deg"] == 30.0
    assert payload["xy"].dtype == np.float64 and payload["xy"].tolist() == [0.05, 0.0]
    rc, _ = fake.run(["scene", "spawn", "--object", "mug", "--json"])
    doc = json.loads(capsys.readouterr().err)
    assert rc == 3 and doc["error"]["kind"] == "service" and doc["error"]["field"] == "xy"


def test_an_unknown_object_is_a_usage_error_before_any_stack(fake, capsys) -> None:
    bus = fake({})
    rc, _ = fake.run(["scene", "spawn", "--object", "zz"])
    err = capsys.readouterr().err
    assert rc == 2 and "--object" in err and "'zz'" in err and "mug" in err
    assert bus.calls == []


def test_spawn_passes_local_paths_absolute(fake, tmp_path, monkeypatch) -> None:
    (tmp_path / "cup.urdf").write_text("<robot name='cup'/>")
    monkeypatch.chdir(tmp_path)
    bus = fake({("sim", "scene/spawn"): lambda p: {"id": 1, "name": "cup", "path": p["object"]}})
    rc, out = fake.run(["scene", "spawn", "--object", "cup.urdf"])
    assert rc == 0 and bus.calls[0][2]["object"] == str(tmp_path / "cup.urdf")
    assert "spawned cup (id 1)" in out


def test_perceive_text_and_json(fake) -> None:
    fake({("perception", "snapshot"): lambda p: snapshot() if p.get("fresh") else None})
    rc, out = fake.run(["perceive"])
    assert rc == 0 and "1 object(s)" in out and "[0.551, 0.002, 0.050]" in out
    rc, out = fake.run(["perceive", "--json"])
    obj = json.loads(out)["objects"][0]
    assert "points" not in obj and "voxels" not in obj and obj["n_points"] == 812
    rc, out = fake.run(["perceive", "--json", "--points"])
    obj = json.loads(out)["objects"][0]
    assert len(obj["points"]) == 812 and obj["points"][0] == [0.0, 0.0, 0.0]


def test_objects_table_is_read_locally(fake) -> None:
    bus = fake({})
    rc, out = fake.run(["objects"])
    lines = out.splitlines()
    assert rc == 0 and lines[0].startswith("NAME") and bus.calls == []
    mug = next(line for line in lines if line.split()[0] == "mug")
    assert mug.split()[1] == "yes"


def test_demo_uses_existing_calibration_and_reports_error_vs_truth(fake) -> None:
    bus = fake({
        ("perception", "calibration"): lambda _p: {"calibrated": True, "rms_m": 0.002},
        ("sim", "scene/reset"): lambda p: {"seed": p["seed"]},
        ("sim", "scene/spawn"): lambda p: {"id": 7, "name": p["object"], "path": "/m.urdf"},
        ("perception", "snapshot"): lambda _p: snapshot(),
        ("sim", "gt/objects"): lambda _p: {"objects": [
            {"id": 7, "name": "mug", "position": np.array([0.551, 0.012, 0.0]),
             "orientation": np.array([0, 0, 0, 1.0]), "yaw_deg": 0.0}]},
    })
    rc, out = fake.run(["demo", "--seed", "3"])
    assert rc == 0
    assert [c[:2] for c in bus.calls] == [("perception", "calibration"), ("sim", "scene/reset"),
                                          ("sim", "scene/spawn"), ("perception", "snapshot"),
                                          ("sim", "gt/objects")]
    assert bus.calls[1][2] == {"seed": 3} and bus.calls[2][2]["object"] == "mug"
    assert "1.0 cm from the mug's true horizontal position" in out


def test_to_json_handles_numpy_and_nonfinite() -> None:
    doc = common.to_json({"a": np.float32(1.5), "b": np.array([1, 2], np.uint8), "c": float("nan"),
                       "d": (1, 2), "e": b"xyz"})
    assert doc == {"a": 1.5, "b": [1, 2], "c": None, "d": [1, 2], "e": "<3 bytes>"}
    json.dumps(doc)
