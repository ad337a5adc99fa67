"""What the controller is doing: an activity kind, its status, and the base class.

Each activity is a small state machine stepped once per control tick by the Controller;
the Controller picks the class from a registry keyed by ``ActivityKind`` (no string
dispatch). An activity finishes by returning DONE (its ``result()`` is the reply) or by
raising a RequestError (the reply is that error).
"""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from services.force_control.controller import Controller


class ActivityKind(enum.Enum):
    IDLE = "idle"
    MOVE_JOINTS = "move_joints"
    MOVE_TO = "move_to"
    HAND = "hand"
    REACH_GRASP_LIFT = "reach_grasp_lift"
    REPLAY = "replay"
    RELEASE = "release"
    CALIBRATE = "compensation_calibrate"
    BEHAVIOR = "behavior"


class Status(enum.Enum):
    RUNNING = 0
    DONE = 1


class Activity:
    """Base: ``start`` once on the first tick it owns, then ``step`` every tick."""

    kind: ClassVar[ActivityKind]
    #: whether the admittance offset may move the hand during this activity
    admittance: bool = True

    def __init__(self, ctl: Controller, params: dict[str, Any]) -> None:
        self.ctl = ctl
        self.params = params
        self.t_start = 0.0
        self.phase = "start"

    def start(self, t: float) -> None:
        self.t_start = t

    def step(self, t: float, dt: float) -> Status:
        raise NotImplementedError

    def result(self) -> dict:
        return {}

    def describe(self) -> dict:
        return {"kind": self.kind.value, "phase": self.phase,
                "elapsed_s": max(0.0, self.ctl.t - self.t_start)}
