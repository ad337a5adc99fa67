"""imitation keys: demonstration recording, pause segmentation, goal emulation / imitation plans."""

from services.contracts.keys import EMPTY, Field, KeyDoc, Schema, register
from services.contracts.state import FEATURES

_STATE_DOC = f"f64[m, {len(FEATURES)}] object feature rows ({', '.join(FEATURES)})"
_PAUSE_FIELDS = [
    Field("pause_speed_mps", "float", required=False, min=1e-4, max=1.0, finite=True),
    Field("pause_min_s", "float", required=False, min=0.05, max=30.0, finite=True),
    Field("smooth_s", "float", required=False, min=0.05, max=5.0, finite=True),
    Field("seed", "int", required=False, doc="the no-pause fallback's random pick"),
]

OBSERVE_START = Schema("imitation.observe_start", [
    Field("name", "str", required=False, default="", doc="a label for the demonstration"),
])
OBSERVE_STOP = Schema("imitation.observe_stop", [
    Field("t_start", "float", required=False, finite=True, min=0.0,
          doc="sim time the demonstration began (sim/tutor/play's t_start): earlier frames out"),
    Field("t_end", "float", required=False, finite=True, min=0.0,
          doc="sim time it ended: the stop waits until a frame this late arrives, later out"),
])
OBSERVE_START_OUT = Schema("imitation.observe_start_out", [
    Field("recording", "bool"), Field("name", "str"),
], allow_extra=True)
SEGMENTATION = [
    Field("pauses", "list", doc="{t0, t1, kind: initial|subgoal|final, visible}"),
    Field("subgoals", "list", doc="{t, position, visible} in order; the last is the goal"),
    Field("fallback", "str", required=False, doc="why an intermediate state stands in"),
    Field("candidates", "list", required=False,
          doc="intermediate states (no sub-goal pause): for imitation/plan's candidates"),
    Field("initial", "map", required=False),
]
OBSERVE_STOP_OUT = Schema("imitation.observe_stop_out", [
    Field("demo_id", "int"), Field("name", "str"), Field("n_frames", "int"),
    Field("rate_hz", "float"), Field("duration_s", "float"),
    Field("object_id", "int", required=False, doc="perception's id of the moved object"),
    Field("scene", "list", required=False,
          doc="{object_id, position, extent, moved} per object seen at the observation's start"),
] + SEGMENTATION, allow_extra=True)
SEGMENT = Schema("imitation.segment", [
    Field("t", "array", dtype="float64", shape=(None,), finite=True, doc="sim time (s)"),
    Field("position", "array", dtype="float64", shape=(None, 3), finite=True),
    Field("visible", "array", dtype=("bool", "uint8"), shape=(None,)),
] + _PAUSE_FIELDS)
SEGMENT_OUT = Schema("imitation.segment_out", SEGMENTATION, allow_extra=True)
DEMOS_OUT = Schema("imitation.demos_out", [
    Field("demos", "list", doc="{demo_id, name, n_frames, n_subgoals, duration_s}"),
])
DEMO_GET = Schema("imitation.demo_get", [Field("demo_id", "int", min=1)])
DEMO_GET_OUT = Schema("imitation.demo_get_out", [
    Field("demo_id", "int"), Field("name", "str"),
    Field("t", "array", dtype="float64", shape=(None,)),
    Field("tracks", "list", doc="{object_id, position f64[N,3], visible bool[N],"
          " extent f64[N,3]} per perceived object"),
] + SEGMENTATION, allow_extra=True)
PLAN = Schema("imitation.plan", [
    Field("state", "array", dtype="float64", shape=(None, len(FEATURES)), finite=True,
          doc=_STATE_DOC),
    Field("goals", "list", doc="sub-goal states in order (each like state); last = goal"),
    Field("mode", "str", required=False, default="imitation",
          choices=("imitation", "emulation")),
    Field("candidates", "list", required=False, default=None,
          doc="intermediate states for the no-pause fallback"),
    Field("seed", "int", required=False, default=0),
    Field("max_depth", "int", required=False, min=1, max=5,
          doc="behaviours per sub-goal (default 3)"),
    Field("tol_m", "float", required=False, min=0.005, max=0.2, finite=True,
          doc="a goal is reached within this (default 0.03 m)"),
])
PLAN_OUT = Schema("imitation.plan_out", [
    Field("plan", "list", doc="{behavior, object, rho_f, params_cm [lateral, vertical,"
          " frontal], predicted, goal_index, cost}"),
    Field("plan_time_s", "float"), Field("feasible", "bool"),
    Field("fallback", "map", required=False, doc="{index, reason, costs}"),
    Field("model_version", "int", required=False),
], allow_extra=True)

_OBJECT = Schema("imitation.object", [
    Field("id", "int", doc="perception's track id"),
    Field("center", "array", dtype="float64", shape=(3,), finite=True),
    Field("extent", "array", dtype="float64", shape=(3,), finite=True),
    Field("visible", "bool", required=False, default=True),
    Field("n_voxels", "int", required=False),
    Field("voxels", "array", dtype=("float32", "float64"), shape=(None, 3), required=False,
          finite=True, doc="for the shape cue"),
], allow_extra=True)
_SUBGOAL = Schema("imitation.subgoal", [
    Field("position", "array", dtype="float64", shape=(3,), finite=True),
    Field("visible", "bool", required=False, default=True),
    Field("t", "float", required=False, finite=True),
], allow_extra=True)
_ACT = Schema("imitation.act", [
    Field("behavior", "str", required=False),
    Field("in_hand_after", "bool", required=False, default=False,
          doc="the finger sensors after the behaviour"),
    Field("hand_final", "array", dtype="float64", shape=(3,), required=False, finite=True,
          doc="the hand point from the joints"),
], allow_extra=True)
_OBJECTS = Field("objects", "list", item=_OBJECT, doc="perception/snapshot's objects")
WORLD_RESET = Schema("imitation.world_reset", [
    _OBJECTS,
    Field("moved_start", "array", dtype="float64", shape=(3,), finite=True,
          doc="where the observation saw the demonstrated object start (its initial state)"),
    Field("others_start", "array", dtype="float64", shape=(None, 3), required=False,
          finite=True, doc="where it saw each other object at the observation's start"),
    Field("subgoals", "list", item=_SUBGOAL, doc="the observation's sub-goals, last = goal"),
    Field("candidates", "list", item=_SUBGOAL, required=False, default=None,
          doc="the no-pause fallback's intermediate states"),
    Field("max_m", "float", required=False, min=0.01, max=0.5, finite=True,
          doc="association distance on the table plane (default 0.15 m)"),
])
WORLD_RESET_OUT = Schema("imitation.world_reset_out", [
    Field("ids", "list", doc="perception's track id per row (row 0: the moved object)"),
    Field("state", "array", dtype="float64", shape=(None, len(FEATURES)), doc=_STATE_DOC),
    Field("association", "list", doc="{row, object_id, distance_m, anchor, source}"),
    Field("moved_row", "int"),
], allow_extra=True)
WORLD_UPDATE = Schema("imitation.world_update", [
    _OBJECTS,
    Field("act", "map", item=_ACT, required=False,
          doc="the last behaviour's reply (force_control/behavior)"),
    Field("acted", "int", required=False, min=0, doc="the row that behaviour acted on"),
    Field("goal", "array", dtype="float64", shape=(None, len(FEATURES)), required=False,
          finite=True, doc="the sub-goal state to check the rows against"),
    Field("tol_m", "float", required=False, default=0.03, min=0.005, max=0.2, finite=True),
    Field("hand", "array", dtype="float64", shape=(3,), required=False, finite=True,
          doc="the hand's position now (from the joints): what it hides"),
    Field("viewpoint", "array", dtype="float64", shape=(3,), required=False, finite=True,
          doc="the camera's position (perception/snapshot's viewpoint)"),
])
WORLD_UPDATE_OUT = Schema("imitation.world_update_out", [
    Field("ids", "list"),
    Field("state", "array", dtype="float64", shape=(None, len(FEATURES)), doc=_STATE_DOC),
    Field("held", "list", doc="rows the hand holds (finger sensors)"),
    Field("notes", "list", doc="{row, kind: hidden|partly_hidden|lost, message}"),
    Field("why", "list", doc="why a re-plan: {row, kind: missed|visibility|lost|"
          "not_where_released, distance_m?, message}"),
    Field("reached", "bool", required=False), Field("error_m", "float", required=False),
    Field("errors_m", "array", dtype="float64", shape=(None,), required=False),
], allow_extra=True)
WORLD_GOALS = Schema("imitation.world_goals", [
    Field("retries", "int", required=False, default=2, min=0, max=10,
          doc="re-plans of one missed sub-goal"),
])
WORLD_GOALS_OUT = Schema("imitation.world_goals_out", [
    Field("goals", "list", doc="one state per perceived sub-goal: S0 with the object moved"),
    Field("candidates", "list"), Field("s0", "array", dtype="float64",
                                       shape=(None, len(FEATURES))),
    Field("moved_row", "int"),
    Field("budget", "map", doc="{imitation, emulation}: {n_subgoals, steps_per_subgoal,"
          " max_steps, max_replans, rule}"),
], allow_extra=True)

register(
    KeyDoc("imitation", "observe/start", "query", OBSERVE_START, OBSERVE_START_OUT,
           "record every perception/objects frame from now"),
    KeyDoc("imitation", "observe/stop", "query", OBSERVE_STOP, OBSERVE_STOP_OUT,
           "stop, segment the moved object's track by its pauses, store the demo (SQLite); "
           "t_start/t_end: exactly the frames of that sim-time window"),
    KeyDoc("imitation", "segment", "query", SEGMENT, SEGMENT_OUT,
           "the pure pause segmenter on one track"),
    KeyDoc("imitation", "demos", "query", EMPTY, DEMOS_OUT, "recorded demonstrations"),
    KeyDoc("imitation", "demo/get", "query", DEMO_GET, DEMO_GET_OUT,
           "one demonstration with its track arrays"),
    KeyDoc("imitation", "plan", "query", PLAN, PLAN_OUT,
           "goal emulation / imitation plan (Eq. 5-7) against affordance/effect/model"),
    KeyDoc("imitation", "world/reset", "query", WORLD_RESET, WORLD_RESET_OUT,
           "the robot's world model from its first look: rows by association to what the "
           "observation saw (Hungarian, max_m), never by spawn positions"),
    KeyDoc("imitation", "world/update", "query", WORLD_UPDATE, WORLD_UPDATE_OUT,
           "one look after a behaviour: rows tracked, held and hidden objects kept, the "
           "sub-goal checked, why a re-plan"),
    KeyDoc("imitation", "world/goals", "query", WORLD_GOALS, WORLD_GOALS_OUT,
           "goal states from S0 and the perceived sub-goals, and the step budget"),
)
