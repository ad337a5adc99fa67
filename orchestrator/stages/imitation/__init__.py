"""Observing a demonstration and imitating it (paper section 3.4-3.5), as py_trees trees.

The robot decides from its own sensors only: rows, association, occlusion and "held" live
in the imitation service (services/imitation/world_model.py); these trees only sequence.

- config.py: ImitationConfig, the modes, behaviour ids, tolerances and camera rates
- rows.py: the robot's rows and perception's snapshots read without a bus
- scene.py: spawning the demo's objects, the camera's rate, the hand out of view, looking
  until the scene is still
- observe.py: ``observe-demo``, the demonstration watched and its pauses and sub-goals
- world.py: S0 and the goal states from the world model
- imitate.py: ``imitate``, the plan-execute-check-re-plan attempt and the auto selector
- evaluation.py: ground truth for the report only (pause F1, true references, the summary)
"""

from orchestrator.stages.imitation.config import (
    ACT_HZ,
    BEHAVIOR_IDS,
    MODES,
    OBSERVE_HZ,
    TOL_M,
    ImitationConfig,
    demo_spawns,
)
from orchestrator.stages.imitation.evaluation import (
    eval_rows,
    gt_center,
    gt_lookup,
    intervals_overlap,
    pause_f1,
    row_spec,
    subgoal_references,
    summarise,
)
from orchestrator.stages.imitation.imitate import RepeatUntil, attempt, build_imitate
from orchestrator.stages.imitation.observe import build_observe, observe_nodes
from orchestrator.stages.imitation.rows import (
    act_of,
    held_index,
    names_index,
    params_cm,
    position_slice,
    robot_objects,
    target_of,
    visible_index,
    visible_objects,
)
from orchestrator.stages.imitation.scene import (
    CLEAR_POSITION,
    STILL_EVERY_S,
    STILL_M,
    STILL_MAX_S,
    camera_rate,
    clear_view,
    settle_and_perceive,
    spawn_objects,
    still,
)
from orchestrator.stages.imitation.world import world_nodes, world_reset_payload

__all__ = [
    "ACT_HZ", "BEHAVIOR_IDS", "CLEAR_POSITION", "MODES", "OBSERVE_HZ", "STILL_EVERY_S",
    "STILL_M", "STILL_MAX_S", "TOL_M", "ImitationConfig", "RepeatUntil", "act_of", "attempt",
    "build_imitate", "build_observe", "camera_rate", "clear_view", "demo_spawns", "eval_rows",
    "gt_center", "gt_lookup", "held_index", "intervals_overlap", "names_index",
    "observe_nodes", "params_cm", "pause_f1", "position_slice", "robot_objects", "row_spec",
    "settle_and_perceive", "spawn_objects", "still", "subgoal_references", "summarise",
    "target_of", "visible_index", "visible_objects", "world_nodes", "world_reset_payload",
]
