"""The wrench calibration samples with the camera off, and the rate comes back after."""

from __future__ import annotations

from typing import Any

import pytest

from orchestrator.stages.calibrate import calibration_procedure, camera_off
from services.common.errors import BusTimeout


class Sim:
    def __init__(self, rate: float | None = 5.0, fail_wrench: bool = False) -> None:
        self.rate = rate
        self.fail_wrench = fail_wrench
        self.log: list[tuple[str, str, float | None]] = []

    def request(self, service: str, path: str, payload: Any = None, *,
                timeout: float = 5.0) -> Any:
        self.log.append((service, path, self.rate))
        if (service, path) == ("sim", "state"):
            if self.rate is None:
                raise BusTimeout("no reply from sim/state")
            return {"camera_rate_hz": self.rate}
        if (service, path) == ("sim", "camera/config"):
            self.rate = float(payload["rate_hz"])
            return {"rate_hz": self.rate}
        if (service, path) == ("sim", "scene/reset"):
            return {"seed": 0}
        if (service, path) == ("force_control", "compensation/calibrate"):
            if self.fail_wrench:
                raise BusTimeout("no reply from force_control/compensation/calibrate")
            return {"n": 30}
        raise AssertionError(f"unexpected {service}/{path}")


def test_the_wrench_is_sampled_with_the_camera_off() -> None:
    sim = Sim()
    out = calibration_procedure(camera=False)(sim, None, lambda _m: None)
    assert out["wrench"]["n"] == 30
    assert ("force_control", "compensation/calibrate", 0.0) in sim.log
    assert sim.rate == 5.0


def test_the_rate_comes_back_when_the_wrench_fails() -> None:
    sim = Sim(fail_wrench=True)
    with pytest.raises(BusTimeout):
        calibration_procedure(camera=False)(sim, None, lambda _m: None)
    assert sim.rate == 5.0


def test_a_sim_that_does_not_say_its_rate_keeps_it() -> None:
    sim = Sim(rate=None)
    with camera_off(sim):
        pass
    assert [p for _s, p, _r in sim.log] == ["state"]
