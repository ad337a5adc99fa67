"""What a grasping stage is configured with: GraspConfig, the orientations it trains and
evaluates on (kept apart, inside the arcs this arm can reach), and the plans that spread
several objects over them. Checked once, here, so that a tree never meets a bad value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from orchestrator.stages.judge import JudgeConfig
from orchestrator.trees import Timeouts
from services.common.errors import ConfigError

MODES = ("lookup", "retarget", "fit")


def even_yaws(n: int, start_deg: float = 0.0) -> list[float]:
    """n orientations spread evenly over the full turn."""
    return [float((start_deg + 360.0 * k / n) % 360.0) for k in range(n)]


# Where this arm can hook a handle at the default spot (measured, scripts/measure_guided.py):
# yaw 0 = handle pointing away from the robot. Outside these arcs the palm comes too close to
# the robot (75-135 deg) or the wrist and elbow run into their limits (205-360 deg).
REACHABLE_ARCS: tuple[tuple[float, float], ...] = ((15.0, 60.0), (140.0, 195.0))
# Training and evaluation orientations apart: every evaluation yaw is >= 15 deg from every
# training yaw and inside the arcs (30, 60, 150, 165, 180, 195 were each guided 6/6).
GUIDED_YAWS: tuple[float, ...] = (45.0, 150.0, 180.0)
EVAL_YAWS: tuple[float, ...] = (15.0, 30.0, 60.0, 165.0, 195.0)


def yaw_gap(evaluation: Sequence[float], training: Sequence[float]) -> float:
    """The smallest angle (deg) between an evaluation and a training orientation."""
    if not evaluation or not training:
        return 180.0
    d = np.subtract.outer(np.asarray(evaluation, float), np.asarray(training, float))
    return float(np.abs((d + 180.0) % 360.0 - 180.0).min())


def reachable_yaws(n: int) -> list[float]:
    """n training orientations: the default three for n = 3, else spread along the arcs."""
    if n == len(GUIDED_YAWS):
        return list(GUIDED_YAWS)
    total = sum(b - a for a, b in REACHABLE_ARCS)
    out = []
    for k in range(n):
        s = total * (k + 0.5) / n
        for a, b in REACHABLE_ARCS:
            if s <= b - a:
                out.append(float(a + s))
                break
            s -= b - a
    return out


@dataclass(frozen=True)
class GraspConfig:
    """One grasping stage: what object, which orientations, how to act and to judge.

    ``eval_yaws`` is the fixed evaluation set of the autonomous stage and the learning
    curve; by default each is >= 15 deg from every training yaw (EVAL_YAWS, GUIDED_YAWS).
    """

    object: str = "mug"
    # guided grasps on several objects: episode k teaches objects[k] at yaws[k] (empty: the
    # one object at every yaw); see teaching_plan
    objects: tuple[str, ...] = ()
    xy: tuple[float, float] = (0.0, 0.0)
    yaws: tuple[float, ...] = GUIDED_YAWS
    eval_yaws: tuple[float, ...] = EVAL_YAWS
    # evaluation on several objects: grasp k is of eval_objects[k] at eval_yaws[k] (empty:
    # ``object`` at every yaw); see evaluation_plan
    eval_objects: tuple[str, ...] = ()
    seed: int = 0
    lift_m: float | None = None
    admittance: bool = True
    learner: str = "scaffold"
    mode: str = "retarget"
    store: bool = True
    caregiver: dict[str, Any] = field(default_factory=dict)
    judge: JudgeConfig = field(default_factory=JudgeConfig)
    timeouts: Timeouts = field(default_factory=Timeouts)
    # self-exploration: palm poses drawn around the perceived object (reach_sampler.py):
    # targets within explore_radius_m of its axis, up to explore_above_m over its top
    explore_radius_m: float = 0.18
    explore_above_m: float = 0.06
    # the learning curve: train and evaluate after every k trials (0 = no curve)
    eval_every: int = 0
    # ... and stop once a curve point's ground-truth rate reaches this (> 1: never stop)
    stop_at: float = 0.8
    tau: float | None = None
    detector: str | None = None  # None: the affordance service's default (shape)
    retries: int = 2  # autonomous-grasp: more tries after a failure the robot judged
    # admittance needs the wrench model; a quick run may follow pushes on a tare instead
    require_wrench_model: bool = True
    # no voxel under tau (a handle seen from a side no training grasp showed): take the
    # largest connected set of this lowest-scoring fraction of the voxels (0 = give up)
    fallback_fraction: float = 0.1
    voxel_m: float = 0.01

    def __post_init__(self) -> None:
        if not self.yaws:
            raise ConfigError("yaws", "need at least one orientation")
        if not all(math.isfinite(y) for y in (*self.yaws, *self.eval_yaws)):
            raise ConfigError("yaws", "orientations must be finite")
        if self.mode not in MODES:
            raise ConfigError("mode", f"must be one of {MODES}, not {self.mode!r}")
        if not (0.02 <= self.explore_radius_m <= 0.4 and 0.0 <= self.explore_above_m <= 0.3):
            raise ConfigError("explore_radius_m", "radius in [0.02, 0.4] m, above in [0, 0.3] m")
        if self.eval_every < 0:
            raise ConfigError("eval_every", "must be >= 0")
        if not (math.isfinite(self.stop_at) and self.stop_at > 0.0):
            raise ConfigError("stop_at", "must be a rate > 0 (above 1: never stop)")
        if not 0 <= self.retries <= 5:
            raise ConfigError("retries", "must be in 0..5")
        if not 0.0 <= self.fallback_fraction < 0.5:
            raise ConfigError("fallback_fraction", "must be in [0, 0.5)")
        if self.lift_m is not None and not 0.0 < self.lift_m <= 0.5:
            raise ConfigError("lift_m", "must be in (0, 0.5] m")
        if not self.object:
            raise ConfigError("object", "empty")
        if self.objects and len(self.objects) != len(self.yaws):
            raise ConfigError("objects", f"{len(self.objects)} objects for {len(self.yaws)} "
                                         "yaws: one object per guided episode")
        if self.eval_objects and len(self.eval_objects) != len(self.eval_yaws):
            raise ConfigError("eval_objects", f"{len(self.eval_objects)} objects for "
                                              f"{len(self.eval_yaws)} evaluation yaws: one "
                                              "object per evaluation grasp")

    def initial(self) -> dict[str, Any]:
        """The blackboard inputs of a grasping tree."""
        return {"object": self.object, "xy": np.asarray(self.xy, dtype=np.float64),
                "yaws": list(self.yaws), "eval_yaws": list(self.eval_yaws), "episode": -1,
                "eval_k": -1, "episodes": [], "evaluation": [], "curve": [], "learner":
                self.learner, "plan": None, "teach": list(self.objects),
                "eval_objects": list(self.eval_objects)}


def evaluation_plan(objects: Sequence[str], yaws: Sequence[float]
                    ) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """(object, yaw) per evaluation grasp: every object at every yaw, object by object."""
    if not objects or not yaws:
        raise ConfigError("eval_objects", "need at least one object and one yaw to evaluate")
    pairs = [(o, float(y)) for o in objects for y in yaws]
    return tuple(o for o, _ in pairs), tuple(y for _, y in pairs)


def teaching_plan(objects: Sequence[str], yaws: Sequence[float], per_object: int | None
                  ) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """(object, yaw) per guided episode: each object at ``per_object`` of the yaws (all when
    None), the yaws rotating from object to object so that together they cover every yaw."""
    if not objects or not yaws:
        raise ConfigError("objects", "need at least one object and one yaw to teach")
    k = len(yaws) if per_object is None else int(per_object)
    if not 1 <= k <= len(yaws):
        raise ConfigError("per_object", f"must be in 1..{len(yaws)}, not {per_object}")
    objs: list[str] = []
    ys: list[float] = []
    for o, name in enumerate(objects):
        for m in range(k):
            objs.append(name)
            ys.append(float(yaws[(o * k + m) % len(yaws)]))
    return tuple(objs), tuple(ys)
