"""The grasping trees: guided grasps, autonomous grasps, self-exploration, and the curve.

One attempt is the same shape in all three: set the scene, perceive, act, perceive again,
judge by perception, read ground truth for evaluation, store the experience, record. What
differs is the act: a reach toward the perceived centre with the caregiver pushing (guided),
a reach toward a random point near the object without one (self), or the learned
trajectory looked up from the largest handle region (autonomous).

- config.py: GraspConfig, the training and evaluation orientations, the teaching and
  evaluation plans over several objects
- attempt.py: the shared steps of an attempt (attend, reach, judge, ground truth, store,
  look, record)
- learner.py: a trained learner, a fresh store for a curve, training
- autonomous.py: classify, handle region (and its fallback), lookup, retarget or fit,
  replay; retries and the evaluation loop
- curves.py: the learning curve's points and rates
- trees.py: build_guided, build_autonomous, build_self_explore
"""

from orchestrator.stages.grasping.attempt import (
    attend,
    caregiver_off,
    episode_object,
    first_touch_fk,
    ground_truth,
    judge,
    look,
    reach,
    record,
    store,
)
from orchestrator.stages.grasping.autonomous import (
    FIT_APPROACH_M,
    FIT_MAX_IK_M,
    FIT_TILT_DEG,
    autonomous_act,
    autonomous_attempt,
    evaluation,
    fallback_regions,
)
from orchestrator.stages.grasping.config import (
    EVAL_YAWS,
    GUIDED_YAWS,
    MODES,
    REACHABLE_ARCS,
    GraspConfig,
    evaluation_plan,
    even_yaws,
    reachable_yaws,
    teaching_plan,
    yaw_gap,
)
from orchestrator.stages.grasping.curves import curve_point, curve_rates, until_reached
from orchestrator.stages.grasping.learner import (
    ensure_learner,
    learner_info,
    require_experiences,
    require_fresh,
    train,
)
from orchestrator.stages.grasping.trees import build_autonomous, build_guided, build_self_explore

__all__ = [
    "EVAL_YAWS", "FIT_APPROACH_M", "FIT_MAX_IK_M", "FIT_TILT_DEG", "GUIDED_YAWS", "MODES",
    "REACHABLE_ARCS", "GraspConfig", "attend", "autonomous_act", "autonomous_attempt",
    "build_autonomous", "build_guided", "build_self_explore", "caregiver_off", "curve_point",
    "curve_rates", "ensure_learner", "episode_object", "evaluation", "evaluation_plan",
    "even_yaws", "fallback_regions", "first_touch_fk", "ground_truth", "judge",
    "learner_info", "look", "reach", "reachable_yaws", "record", "require_experiences",
    "require_fresh", "store", "teaching_plan", "train", "until_reached", "yaw_gap",
]
