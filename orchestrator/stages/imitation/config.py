"""What an observation or imitation run is configured with (ImitationConfig) and the
constants the trees share: the modes, the paper's behaviour ids, tolerances, camera rates.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from orchestrator.trees import Timeouts
from services.common.errors import ConfigError

MODES = ("imitation", "emulation", "auto")
BEHAVIOR_IDS = {"grasp": 0, "push": 1, "release": 2}  # the paper's Table I ids
TOL_M = 0.03  # a visible sub-goal is reached within 3 cm
OBSERVE_HZ = 30.0  # the demonstration is recorded at the camera's full rate (>= 30 Hz)
ACT_HZ = 5.0  # while the robot acts it perceives only before and after: frames cost physics


def demo_spawns(demo: Mapping[str, Any]) -> list[dict]:
    """The experimenter's spawn requests (the demonstrated object first, then the scene
    objects): for the sim only, never for the robot's rows."""
    from services.contracts.demo import spawn_requests  # one spawn rule

    return spawn_requests(dict(demo))


@dataclass(frozen=True)
class ImitationConfig:
    """One observation / imitation run."""

    demo: Mapping[str, Any] = field(default_factory=dict)  # a loaded demo (demo.load_demo)
    mode: str = "imitation"
    seed: int = 0
    retries: int = 2  # re-plans of one missed sub-goal before moving on
    tol_m: float = TOL_M  # the evaluation's: a visible sub-goal is met within 3 cm
    # the robot's own: it plans and checks its steps to within 2 cm of the *perceived*
    # sub-goal, so that perception's 1-2 cm errors (a palm-hidden object is the hand point,
    # a put-down drifts as the fingers open) still land within tol_m of the true one;
    # measured: with 3 cm here too, 5 of 10 random demos missed a sub-goal by 3.0-3.4 cm
    aim_m: float = 0.02
    settle_s: float = 0.6  # after a behaviour: let a released or pushed object come to rest
    observe: bool = True  # False: reuse the observation already on the board
    tutor_hand: bool = False  # the tutor's (black) hand is visible while it demonstrates
    act_hz: float = ACT_HZ  # camera rate while acting
    timeouts: Timeouts = field(default_factory=Timeouts)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("mode", f"must be one of {MODES}, not {self.mode!r}")
        if self.retries < 0:
            raise ConfigError("retries", "must be >= 0")
        if not 0.0 < self.tol_m <= 0.2:
            raise ConfigError("tol_m", "must be in (0, 0.2] m")
        if not 0.005 <= self.aim_m <= self.tol_m:
            raise ConfigError("aim_m", "must be in [0.005 m, tol_m]")
        if self.settle_s < 0:
            raise ConfigError("settle_s", "must be >= 0")

    def demo_seconds(self) -> float:
        d = self.demo
        return float(d.get("initial_pause", 0.0)) + float(d.get("final_pause", 0.0)) + sum(
            float(w.get("duration", 0.0)) + float(w.get("pause", 0.0))
            for w in d.get("waypoints", []))

    def initial(self) -> dict[str, Any]:
        spawns = demo_spawns(self.demo)
        return {"demo": dict(self.demo), "spawns": spawns, "steps": [], "log": [],
                "attempts": [], "replans": []}
