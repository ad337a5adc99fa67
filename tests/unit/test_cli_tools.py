"""The bus tools (keys, echo, hz, call, graph), --version, and the exit-code and JSON
conventions over the commands, against fakes at the bus seam."""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np
import pytest

from orchestrator.cli.app import main
from services.common.errors import RemoteError
from tests.unit.conftest import FakeConnector


class ToolBus:
    """Requests answered from ``handlers``; a subscription gets ``samples`` at once."""

    def __init__(self, handlers: dict | None = None, samples: list | None = None) -> None:
        self.handlers = handlers or {}
        self.samples = samples or []
        self.calls: list[tuple[str, str, Any]] = []
        self.subscribed: list[tuple[str, str]] = []

    def request(self, service: str, path: str, payload: Any = None, *, timeout: float = 5.0
                ) -> Any:
        self.calls.append((service, path, payload))
        return self.handlers[(service, path)](payload)

    def subscribe(self, service: str, path: str, callback: Any, **_kw: Any) -> None:
        self.subscribed.append((service, path))
        for s in self.samples:
            callback(s, f"scaffold/t/{service}/{path}")


def run(argv: list[str], bus: Any = None) -> tuple[int, str]:
    out = io.StringIO()
    rc = main(argv, out=out, connect=FakeConnector(bus if bus is not None else ToolBus()))
    return rc, out.getvalue()


def test_keys_lists_every_declared_key() -> None:
    rc, out = run(["keys", "--json"])
    docs = json.loads(out)
    by_key = {(d["key"], d["kind"]): d for d in docs}
    assert rc == 0 and ("sim/robot/state", "publishes") in by_key
    assert by_key[("sim/robot/command", "publishes")]["who"] == "force_control"
    assert ("sim/robot/command", "subscribes") in by_key
    assert ("perception/snapshot", "answers") in by_key
    rc, out = run(["keys", "--service", "perception"])
    assert rc == 0 and "perception/snapshot" in out and "sim/scene/spawn" not in out
    assert run(["keys", "--service", "nosuch"])[0] == 2


def test_graph_is_dot_with_publishers_and_subscribers() -> None:
    rc, out = run(["graph"])
    assert rc == 0 and out.startswith("digraph scaffold {") and out.rstrip().endswith("}")
    assert '"sim" -> "sim/robot/state";' in out
    assert '"force_control" -> "sim/robot/command";' in out


def test_call_sends_json_as_arrays_and_prints_the_reply() -> None:
    bus = ToolBus({("force_control", "fk"): lambda p: {"palm_position": np.array(
        [0.6, 0.0, 0.3]), "echo": p["q"].dtype.str}})
    rc, out = run(["call", "force_control/fk", json.dumps({"q": [0.0] * 23})], bus)
    doc = json.loads(out)
    assert rc == 0 and doc["palm_position"] == [0.6, 0.0, 0.3] and doc["echo"] == "<f8"
    assert run(["call", "force_control/fk", "{bad"], bus)[0] == 2
    assert run(["call", "nokey", "{}"], bus)[0] == 2

    def refuse(_p: Any) -> Any:
        raise RemoteError("bad_request", "expected 23 values", "q", "scaffold/t/force_control/fk")

    assert run(["call", "force_control/fk", "{}"], ToolBus({("force_control", "fk"): refuse})
               )[0] == 3


def test_echo_prints_one_json_line_per_sample_up_to_n() -> None:
    samples = [{"tick": i, "t": i / 240, "q": np.zeros(23)} for i in range(5)]
    rc, out = run(["echo", "sim/robot/state", "--n", "2"], ToolBus(samples=samples))
    lines = [json.loads(x) for x in out.splitlines()]
    assert rc == 0 and len(lines) == 2 and lines[1]["sample"]["tick"] == 1
    assert lines[0]["key"] == "sim/robot/state"


def test_hz_counts_samples_and_their_sim_rate() -> None:
    samples = [{"tick": i, "t": i / 240} for i in range(25)]
    rc, out = run(["hz", "sim/robot/state", "--seconds", "0.05", "--json"],
                  ToolBus(samples=samples))
    doc = json.loads(out)
    assert rc == 0 and doc["samples"] == 25 and doc["hz_sim"] == pytest.approx(240.0)


def test_version(capsys: pytest.CaptureFixture) -> None:
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("scaffold ")


def _snapshot(_p: Any) -> dict:
    return {"tick": 1, "t": 0.1, "frame": "robot", "objects": [{
        "id": 1, "center": np.array([0.6, 0.0, 0.05]), "extent": np.full(3, 0.08),
        "min": np.zeros(3), "max": np.ones(3), "n_points": 10, "n_voxels": 5, "visible": True,
        "points": np.zeros((10, 3), np.float32), "voxels": np.zeros((5, 3), np.float32)}]}


def _refuse_spawn(_p: Any) -> Any:
    raise RemoteError("impossible", "off the table", "xy", "scaffold/t/sim/scene/spawn")


DEMO = {("perception", "calibration"): lambda _p: {"calibrated": True, "rms_m": 0.002},
        ("sim", "scene/reset"): lambda p: {"seed": p["seed"]},
        ("sim", "scene/spawn"): lambda p: {"id": 1, "name": p["object"], "path": "/m.urdf"},
        ("perception", "snapshot"): _snapshot,
        ("sim", "gt/objects"): lambda _p: {"objects": [
            {"id": 1, "name": "mug", "position": np.array([0.6, 0.0, 0.0])}]}}

# (argv, handlers, exit code): every row also runs with --json, where stdout must be one JSON
# document (or empty) and stderr a JSON error object when the code is not 0
TABLE = [
    (["objects"], {}, 0),
    (["keys"], {}, 0),
    (["perceive"], {("perception", "snapshot"): _snapshot}, 0),
    (["demo", "--seed", "3"], DEMO, 0),
    (["scene", "spawn", "--object", "mug"], {("sim", "scene/spawn"): _refuse_spawn}, 3),
    (["scene", "spawn", "--object", "no-such-object"], {}, 2),
    (["run", "observe-demo"], {}, 2),
    (["imitate", "--demo", "no-such-demo"], {}, 2),
    (["run", "guided-grasp", "--no-such-flag"], {}, 2),
    (["call", "sim/scene/catalog", "[1, 2]"], {}, 2),
]


@pytest.mark.parametrize(("argv", "handlers", "code"), TABLE,
                         ids=[" ".join(r[0]) for r in TABLE])
def test_exit_codes_and_json_output(argv: list[str], handlers: dict, code: int,
                                    capsys: pytest.CaptureFixture) -> None:
    rc, _out = run(argv, ToolBus(handlers))
    assert rc == code
    capsys.readouterr()
    rc, out = run([*argv, "--json"], ToolBus(handlers))
    err = capsys.readouterr().err
    assert rc == code
    if out.strip():
        json.loads(out)  # exactly one document
    if code != 0:
        lines = [x for x in err.splitlines() if x.strip()]
        doc = json.loads(lines[-1])
        assert doc["error"]["exit_code"] == code and doc["error"]["message"]


def test_help_lists_the_exit_codes(capsys: pytest.CaptureFixture) -> None:
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    assert "exit codes: 0 done; 1 the task failed" in text and "3 a service" in text


def test_record_reserves_the_run_dir_and_the_report_lands_beside_it(tmp_path) -> None:
    import argparse

    from orchestrator.cli.common import recording_path, run_dir_for

    args = argparse.Namespace(record=True, runs_dir=str(tmp_path), tree="guided-grasp")
    path = recording_path(args, args.tree)
    assert path is not None and path.name == "recording.mcap"
    assert path.parent == args.run_dir.resolve() and args.run_dir.parent == tmp_path
    assert run_dir_for(args, "guided-grasp") == args.run_dir
    assert recording_path(argparse.Namespace(record=False), "x") is None


def test_gui_without_a_display_is_a_clear_usage_error(monkeypatch, capsys) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    for argv in (["up", "--gui"], ["sim", "--gui"]):
        assert main([*argv, "--data-dir", "/tmp/scaffold-no-such"]) == 2
        assert "no display" in capsys.readouterr().err


def test_the_sim_refuses_a_gui_without_a_display(monkeypatch) -> None:
    from services.common.errors import ConfigError
    from services.sim.config import SimConfig
    from services.sim.world import World

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ConfigError, match="display"):
        World(SimConfig(gui=True))


def test_a_bad_demo_file_names_the_file_and_the_field(tmp_path, capsys) -> None:
    from services.contracts.demo import load_demo, to_jsonable

    doc = to_jsonable(load_demo("fig8"))
    doc["waypoints"][1]["pause"] = "long"
    bad = tmp_path / "mine.json"
    bad.write_text(json.dumps(doc))
    rc, _ = run(["imitate", "--demo", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and str(bad) in err and "waypoints[1].pause" in err
