"""A run is a function of its seed: the same commands on fresh data dirs give the same
results alone and beside a CPU-burning process (bench.determinism burns two, on an idle
machine; here the suite's other worker loads the machine too, so one is enough)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.determinism import SCENARIOS, diff, run_pass, strip_wall
from tests.conftest import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(900)]


def test_same_seed_same_results_idle_and_under_load(tmp_path: Path) -> None:
    cmds = SCENARIOS["grasp-short"]
    idle = run_pass(cmds, 101, port=free_port(), ns="det-idle", data_dir=tmp_path / "idle")
    busy = run_pass(cmds, 101, port=free_port(), ns="det-busy", data_dir=tmp_path / "busy",
                    burners=1, burn_limit_s=600.0)
    for p in (idle, busy):
        assert all("exit_code" not in d for d in p["docs"]), p["docs"]
        assert p["sim"]["uncommanded_steps"] == 0 and p["sim"]["stalled"] is None
    a, b = strip_wall(idle["docs"]), strip_wall(busy["docs"])
    assert a[1]["n"] == 1 and a[2]["n"] == 1  # one guided grasp, one autonomous grasp
    assert diff(a, b) == []
    assert idle["sim"]["tick"] == busy["sim"]["tick"]
