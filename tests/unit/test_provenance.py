"""Provenance: every report.json says which code, packages, configs and seeds made it."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import pytest

from orchestrator import provenance, report
from services.common.errors import BusTimeout
from tests.unit.conftest import run_cli
from tests.unit.fake_stack import FakeImitationStack, FakeStack

HEX40 = re.compile(r"^[0-9a-f]{40}$")


def test_collect_without_a_bus() -> None:
    p = provenance.collect(argv=["scaffold", "run", "guided-grasp", "--seed", "3"],
                           seeds=3, wall_s=12.3456)
    git = p["git"]
    assert git["commit"] is None or HEX40.match(git["commit"])
    if git["commit"] is not None:  # this checkout
        assert isinstance(git["dirty"], bool)
    assert p["cpu_count"] == os.cpu_count() and p["wall_s"] == 12.346
    assert set(provenance.PACKAGES) | {"python"} == set(p["packages"])
    assert p["packages"]["numpy"] != "absent" and re.match(r"^\d+\.\d+", p["packages"]["python"])
    assert p["services"] is None and p["seeds"] == 3
    assert p["command"] == "scaffold run guided-grasp --seed 3"
    json.dumps(p)  # plain data


def test_absent_packages_and_a_tree_outside_git(tmp_path: Path) -> None:
    assert provenance.package_versions(["no-such-dist-xyz"])["no-such-dist-xyz"] == "absent"
    assert provenance.git_state(tmp_path)["commit"] is None


class Bus:
    def __init__(self, configs: dict[str, Any], alive: set[str] | None = None) -> None:
        self.configs = configs
        self.asked: list[str] = []
        if alive is not None:
            self.alive = lambda: set(alive)

    def request(self, service: str, path: str, payload: Any = None, *,
                timeout: float = 5.0) -> Any:
        assert path == "state" and timeout <= 5.0
        self.asked.append(service)
        if service not in self.configs:
            raise BusTimeout(f"no reply from {service}/state")
        return {"uptime": 1, "config": self.configs[service]}


def test_collect_reads_each_service_config_and_records_one_that_fails() -> None:
    bus = Bus({"sim": {"dt": 0.004, "seed": 0}, "perception": None})
    p = provenance.collect(argv=None, seeds={"train": [0, 1]}, wall_s=None, bus=bus,
                           services=("sim", "perception", "affordance"))
    assert p["services"]["sim"] == {"dt": 0.004, "seed": 0}
    assert p["services"]["perception"] is None  # a service without a config
    assert "BusTimeout" in p["services"]["affordance"]["error"]
    assert p["seeds"] == {"train": [0, 1]} and p["wall_s"] is None and p["argv"]


def test_services_without_a_liveliness_token_are_not_asked() -> None:
    bus = Bus({"sim": {"dt": 1}}, alive={"sim"})
    out = provenance.service_configs(bus, ("sim", "imitation"))
    assert bus.asked == ["sim"] and "not running" in out["imitation"]["error"]


# --- the reports of the CLI carry it ----------------------------------------------------------


def _fake(stack: FakeStack) -> FakeStack:
    own = getattr(stack, "_sim_state", lambda _p: {})
    stack.overrides[("sim", "state")] = lambda p: {**own(p), "config": {"dt": 0.004}}
    return stack


run = run_cli


def test_a_stage_run_report_has_provenance(tmp_path: Path) -> None:
    stack = _fake(FakeStack())
    rc, out = run(["run", "guided-grasp", "--orientations", "1", "--seed", "7", "--json",
                   "--runs-dir", str(tmp_path)], stack)
    assert rc == 0
    doc = json.loads(out)  # stdout stays one JSON document
    rep = json.loads((Path(doc["run_dir"]) / "report.json").read_text())
    assert rep["status"] == "success"
    prov = rep["provenance"]
    assert prov["seeds"] == 7 and prov["argv"][:3] == ["scaffold", "run", "guided-grasp"]
    assert prov["services"]["sim"] == {"dt": 0.004}
    assert "error" in prov["services"]["imitation"]
    md = (Path(doc["run_dir"]) / "report.md").read_text()
    assert md.splitlines()[0] == "# scaffold run: guided-grasp"


def test_a_failed_stage_run_still_writes_its_report(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    stack = _fake(FakeStack())  # no guided experiences: train-handles fails
    rc, out = run(["run", "train-handles", "--json", "--runs-dir", str(tmp_path)], stack)
    err = capsys.readouterr().err
    assert rc == 1 and out == "" and "scaffold run guided-grasp" in err
    (run_dir,) = [p.parent for p in tmp_path.glob("*/report.json")]
    assert str(run_dir / "report.md") in err
    rep = json.loads((run_dir / "report.json").read_text())
    assert rep["status"] == "failure" and "scaffold run guided-grasp" in rep["error"]
    assert rep["provenance"]["services"]["sim"] == {"dt": 0.004}
    md = (run_dir / "report.md").read_text()
    assert md.startswith("# scaffold run: train-handles — FAILED\n")
    # a failed run never counts as the stage's newest measurement
    assert report.latest_results(tmp_path) == {}


def test_no_report_collects_nothing(tmp_path: Path) -> None:
    stack = _fake(FakeStack())
    assert run(["run", "guided-grasp", "--orientations", "1", "--no-report"], stack)[0] == 0
    assert ("sim", "state", {}) not in stack.calls


def test_imitation_reports_have_provenance_and_failures_are_headed(tmp_path: Path) -> None:
    stack = _fake(FakeImitationStack())
    base = ["--settle-s", "0", "--data-dir", str(tmp_path), "--runs-dir", str(tmp_path / "r")]
    rc, out = run(["run", "imitate", "--demo", "short", "--json", *base], stack)
    assert rc == 0
    run_dir = Path(json.loads(out)["run_dir"])
    rep = json.loads((run_dir / "report.json").read_text())
    assert rep["status"] == "success" and rep["provenance"]["services"]["sim"] == {"dt": 0.004}
    assert "| Step | Beh. Id |" in (run_dir / "report.md").read_text()
    stack.effects_trained = False  # imitate now fails: no effect model
    rc, out = run(["run", "imitate", "--demo", "short", "--json", *base], stack)
    assert rc == 1 and out == ""
    failed = [p.parent for p in (tmp_path / "r").glob("*/report.json") if p.parent != run_dir]
    rep = json.loads((failed[0] / "report.json").read_text())
    assert rep["status"] == "failure" and "effect model" in rep["error"]
    assert rep["provenance"]["seeds"] == 0
    assert (failed[0] / "report.md").read_text().startswith("# scaffold run: imitate — FAILED")
