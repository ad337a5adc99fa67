"""sim keys: robot state and command (the control loop), camera, scene, ground truth, humans."""

from services.common.robot_model import N_JOINTS, TOUCH_LINKS
from services.contracts.keys import EMPTY, Field, KeyDoc, Schema, register

V3 = dict(dtype="float64", shape=(3,), finite=True)
N_TOUCH = len(TOUCH_LINKS)

ROBOT_STATE = Schema(
    "sim.robot_state",
    [
        Field("tick", "int", min=0, doc="physics steps since reset"),
        Field("t", "float", doc="sim time, s"),
        Field("q", "array", dtype="float64", shape=(N_JOINTS,), doc="joint angles, rad"),
        Field("dq", "array", dtype="float64", shape=(N_JOINTS,), doc="joint velocities"),
        Field("wrench", "array", dtype="float64", shape=(6,),
              doc="raw wrist F/T reading in the palm frame: fx fy fz N, mx my mz N·m"),
        Field("touch", "array", dtype="uint8", shape=(N_TOUCH,),
              doc="1 = that TOUCH_LINKS link touches something"),
    ],
)
ROBOT_COMMAND = Schema(
    "sim.robot_command",
    [
        Field("tick", "int", min=0, doc="the state tick this command answers"),
        Field("q", "array", dtype="float64", shape=(N_JOINTS,), finite=True,
              doc="joint position targets (clipped to the limits)"),
        Field("hand_max_force", "float", required=False, finite=True, min=0.0, max=20.0,
              doc="finger motor force limit, N·m"),
        Field("idle", "bool", required=False,
              doc="the controller has nothing to do: the sim may hold still (absent = acting)"),
    ],
)
CAMERA_FRAME = Schema(
    "sim.camera_frame",
    [
        Field("tick", "int", min=0),
        Field("t", "float"),
        Field("range", "array", dtype="float32", shape=(None, None), doc="radial, m; 0 = none"),
        Field("amplitude", "array", dtype="uint16", shape=(None, None)),
        Field("fx", "float"),
        Field("fy", "float"),
        Field("cx", "float"),
        Field("cy", "float"),
        Field("held", "bool", required=False,
              doc="lockstep: the sim holds still at this tick (nothing acts) until woken"),
        Field("scene", "int", required=False, min=0,
              doc="scene resets so far: a new value is a new episode (tracks start afresh)"),
    ],
)
CAMERA_CONFIG_IN = Schema(
    "sim.camera_config_in",
    [Field("rate_hz", "float", finite=True, min=0.0, max=1000.0, doc="sim-time rate; 0 = off")],
)
CAMERA_CONFIG_OUT = Schema("sim.camera_config", [Field("rate_hz", "float")])
SHAPE_SPEC = Schema(
    "sim.shape_spec",
    [
        Field("shape", "str", choices=("sphere", "cylinder", "box")),
        Field("size", "array", dtype="float64", shape=(None,), finite=True,
              doc="sphere [r], cylinder [r, length], box [x, y, z]; metres"),
        Field("mass", "float", required=False, default=0.1, finite=True, min=0.01, max=3.0,
              doc="kg"),
        Field("lying", "bool", required=False, default=False,
              doc="cylinder only: axis horizontal (rolls)"),
        Field("friction", "float", required=False, default=0.6, finite=True, min=0.1, max=2.0,
              doc="lateral friction (Bullet multiplies it by the hand's 1.0)"),
    ],
)
SPAWN_IN = Schema(
    "sim.spawn_in",
    [
        Field("object", "str",
              doc="bundled name (sim/scene/catalog) or URDF path; with shape: a name"),
        Field("xy", "array", required=False, default=(0.0, 0.0), dtype="float64", shape=(2,),
              finite=True, doc="offset from the default object spot, m"),
        Field("yaw_deg", "float", required=False, default=0.0, finite=True),
        Field("shape", "map", required=False, item=SHAPE_SPEC,
              doc="a primitive: the sim writes its URDF under the data dir"),
    ],
)
SPAWN_OUT = Schema("sim.spawn", [
    Field("id", "int"), Field("name", "str"), Field("path", "str"),
    Field("handled", "bool", required=False, doc="has a handle* link (ground truth exists)"),
    Field("in_view", "bool", required=False, doc="inside the camera's view"),
    Field("warning", "str", required=False, doc="e.g. placed out of the camera's view"),
])
RESET_IN = Schema("sim.reset_in", [Field("seed", "int", required=False, min=0, max=2**32 - 1)])
RESET_OUT = Schema("sim.reset", [Field("seed", "int")])
CATALOG_ITEM = Schema(
    "sim.catalog_item",
    [Field("name", "str"), Field("path", "str"), Field("handled", "bool"),
     Field("set", "str", required=False, choices=("training", "novel", "shape"),
           doc="training | novel (handled objects of the two stages) | shape")],
)
CATALOG_OUT = Schema("sim.catalog", [Field("objects", "list", item=CATALOG_ITEM)])
GT_OBJECT = Schema(
    "sim.gt_object",
    [
        Field("id", "int"),
        Field("name", "str"),
        Field("position", "array", **V3, doc="URDF base origin (not the centre of mass)"),
        Field("orientation", "array", dtype="float64", shape=(4,), doc="xyzw"),
        Field("yaw_deg", "float"),
        Field("rest_z", "float", required=False, doc="origin height as placed on the table"),
        Field("handle_position", "array", required=False, **V3,
              doc="world centre of the handle links (handled objects)"),
        Field("visible_fraction", "float", required=False, finite=True, min=0.0, max=1.0,
              doc="(visibility asked for) share of what it would show the camera unoccluded "
                  "that it shows now (other bodies, the hand, the image's edges hide it)"),
        Field("in_view", "bool", required=False,
              doc="some of it is inside the camera's frustum and perception's workspace "
                  "box, hidden or not"),
    ],
)
GT_OBJECTS_OUT = Schema("sim.gt_objects", [Field("objects", "list", item=GT_OBJECT)])
GT_OBJECTS_IN = Schema("sim.gt_objects_in", [
    Field("visibility", "bool", required=False,
          doc="also each object's visible_fraction and in_view (one extra segmentation "
              "render per object, about 0.2 s; what the imitation evaluation asks for)"),
])
GT_LABELS_OUT = Schema(
    "sim.gt_labels",
    [
        Field("tick", "int", doc="tick of the last rendered frame (-1: none yet)"),
        Field("object", "array", dtype="int32", shape=(None, None), doc="object id, -1 none"),
        Field("handle", "array", dtype="uint8", shape=(None, None), doc="1 on handle links"),
    ],
)
PUSH_IN = Schema(
    "sim.push_in",
    [
        Field("force", "array", dtype="float64", shape=(3,), finite=True, doc="world frame, N"),
        Field("torque", "array", required=False, default=(0.0, 0.0, 0.0), dtype="float64",
              shape=(3,), finite=True, doc="world frame, N·m"),
        Field("duration_s", "float", finite=True, min=0.0, doc="0 stops the current push"),
    ],
)
PUSH_OUT = Schema(
    "sim.push",
    [
        Field("applied_force", "array", **V3),
        Field("applied_torque", "array", **V3),
        Field("clipped", "bool", doc="the request exceeded the bound and was scaled down"),
        Field("ticks", "int", doc="physics steps the push lasts"),
    ],
)
GT_LIFTED_IN = Schema("sim.gt_lifted_in", [
    Field("id", "int", required=False, min=0, doc="object id (default: the first object)"),
])
GT_LIFTED_OUT = Schema("sim.gt_lifted", [
    Field("id", "int"),
    Field("lifted", "bool", doc="raised >= 5 cm above its rest AND touching nothing but the hand"),
    Field("lift_height_m", "float"),
    Field("touching", "list", doc="what the object touches: hand, table, floor, robot:<link>"),
])
CAREGIVER_CONFIG_IN = Schema("sim.caregiver_config_in", [
    Field("enabled", "bool"),
    Field("gain", "float", required=False, finite=True, min=0.0, max=1000.0, doc="N per m"),
    Field("delay_s", "float", required=False, finite=True, min=0.0, max=5.0,
          doc="reaction delay"),
    Field("aim_noise_m", "float", required=False, finite=True, min=0.0, max=0.05),
    Field("max_force_n", "float", required=False, finite=True, min=0.0, max=30.0),
    Field("seed", "int", required=False, min=0, max=2**32 - 1),
])
CAREGIVER_CONFIG_OUT = Schema("sim.caregiver_config", [
    Field("enabled", "bool"), Field("gain", "float"), Field("delay_s", "float"),
    Field("aim_noise_m", "float"), Field("max_force_n", "float"), Field("seed", "int"),
])
CAREGIVER_STATE_OUT = Schema("sim.caregiver_state", [
    Field("enabled", "bool"), Field("pushing", "bool"),
    Field("pushes", "int", doc="episodes with any push"),
    Field("impulse_ns", "float", doc="total |F| dt"), Field("last_force", "array", **V3),
    Field("target", "array", required=False, **V3,
          doc="where it aims the palm now (ground truth)"),
], allow_extra=True)
LED_IN = Schema("sim.led_in", [Field("on", "bool")])
LED_OUT = Schema("sim.led", [Field("on", "bool")])
CLOCK_IN = Schema(
    "sim.clock_in",
    [
        Field("mode", "str", required=False, choices=("lockstep", "realtime")),
        Field("stall_limit_s", "float", required=False, finite=True, min=0.01, max=86_400.0,
              doc="lockstep: how long to wait for force_control's command before stalling"),
        Field("step_s", "float", required=False, finite=True, min=0.0, max=600.0,
              doc="let this much sim time pass (deferred: replies when it has)"),
        Field("steps", "int", required=False, min=0, max=10_000_000,
              doc="let this many ticks pass (deferred: replies when they have)"),
    ],
)
CLOCK_OUT = Schema("sim.clock", [
    Field("mode", "str"), Field("stall_limit_s", "float"), Field("tick", "int"),
    Field("t", "float"), Field("held", "bool", doc="the sim holds still: nothing acts"),
])
TUTOR_PLAY_IN = Schema("sim.tutor_play_in", [
    Field("demo", "map", doc="a demo file's map (services/contracts/demo.py validates it)"),
    Field("object_id", "int", min=0, doc="the object the tutor moves (where it is now)"),
    Field("seed", "int", required=False, default=0, min=0, max=2**32 - 1,
          doc="seeds the tremor, pace, pause lengths and hesitations"),
    Field("tremor_m", "float", required=False, finite=True, min=0.0, max=0.01,
          doc="hand tremor amplitude per axis (absent: the sim's tutor_tremor_m, 3 mm; 0 = off)"),
    Field("ideal", "bool", required=False, default=False,
          doc="the idealised tutor: steady (unless tremor_m), the demo's durations and pauses "
          "exactly, no hesitations"),
    Field("tutor_hand", "bool", required=False, default=False,
          doc="a visible (black) hand holds the object and hides part of it"),
])
TUTOR_PAUSE = Schema("sim.tutor_pause", [
    Field("t0", "float"), Field("t1", "float"),
    Field("kind", "str", choices=("initial", "subgoal", "final")),
    Field("nominal_s", "float", required=False, doc="the demo's length for this pause"),
])
TUTOR_HESITATION = Schema("sim.tutor_hesitation", [
    Field("t0", "float"), Field("t1", "float", doc="a brief (< 0.3 s) stop inside a move"),
    Field("segment", "int", doc="the waypoint being moved to"),
])
TUTOR_WAYPOINT = Schema("sim.tutor_waypoint", [
    Field("t", "float", doc="sim time the motion to this waypoint ended"),
    Field("position", "array", **V3, doc="ground-truth object centre (bounding box)"),
    Field("visible", "bool", doc="centre inside the camera frustum and the workspace box"),
])
TUTOR_PLAY_OUT = Schema("sim.tutor_play", [
    Field("t_start", "float"), Field("t_end", "float"), Field("duration_s", "float"),
    Field("pauses", "list", item=TUTOR_PAUSE, doc="true pauses, sim time"),
    Field("waypoints", "list", item=TUTOR_WAYPOINT),
    Field("tracking_error_m", "float", required=False,
          doc="largest distance of a waypoint's object centre from where the tutor aimed"),
    Field("robot_contact", "bool", required=False,
          doc="the object touched the robot during the demo (the arm was in the way)"),
    Field("hesitations", "list", required=False, item=TUTOR_HESITATION,
          doc="brief stops inside moves: not sub-goals, not in pauses"),
    Field("pace", "array", required=False, dtype="float64", shape=(None,),
          doc="per waypoint: its move's duration / the demo's (1 = as written)"),
    Field("tremor_m", "float", required=False, doc="tremor amplitude per axis applied"),
    Field("tremor_rms_m", "float", required=False, doc="the tremor's 3-D RMS"),
    Field("tutor_hand", "bool", required=False, doc="a visible hand held the object"),
])
TUTOR_STATE_OUT = Schema("sim.tutor_state", [
    Field("playing", "bool"), Field("t", "float", doc="sim time now"),
    Field("segment", "int", doc="waypoint being moved to or paused at; -1 initial pause; "
          "n_segments when done"),
    Field("n_segments", "int"),
])
TUTOR_STOP_OUT = Schema("sim.tutor_stop", [
    Field("stopped", "bool", doc="a demo was playing (the tutor let go where it was)")])

CAREGIVER_PUSH = Schema("sim.gt_caregiver", [
    Field("tick", "int"), Field("t", "float"),
    Field("force", "array", dtype="float64", shape=(3,), doc="N, on the palm, world frame"),
    Field("torque", "array", dtype="float64", shape=(3,)),
])

register(
    KeyDoc("sim", "robot/state", "pub", None, ROBOT_STATE, "every tick"),
    KeyDoc("sim", "gt/caregiver", "pub", None, CAREGIVER_PUSH,
           "ground truth: the caregiver's push while it lasts (every 4th tick), then a zero"),
    KeyDoc("sim", "robot/command", "sub", ROBOT_COMMAND, None,
           "lockstep: the sim steps once the command for its tick arrives; idle lets it hold",
           extra={"owner": "force_control"}),
    KeyDoc("sim", "camera/range", "pub", None, CAMERA_FRAME, "at the camera rate, sim time"),
    KeyDoc("sim", "camera/capture", "query", EMPTY, CAMERA_FRAME, "one frame rendered now"),
    KeyDoc("sim", "camera/config", "query", CAMERA_CONFIG_IN, CAMERA_CONFIG_OUT,
           "camera publication rate"),
    KeyDoc("sim", "scene/spawn", "query", SPAWN_IN, SPAWN_OUT, "place an object on the table"),
    KeyDoc("sim", "scene/reset", "query", RESET_IN, RESET_OUT,
           "remove objects, robot home, humans idle; deterministic for a seed"),
    KeyDoc("sim", "scene/catalog", "query", EMPTY, CATALOG_OUT, "bundled objects"),
    KeyDoc("sim", "gt/objects", "query", GT_OBJECTS_IN, GT_OBJECTS_OUT,
           "ground truth poses (evaluation, simulated humans only)"),
    KeyDoc("sim", "gt/labels", "query", EMPTY, GT_LABELS_OUT,
           "ground truth per-pixel object/handle labels of the last frame"),
    KeyDoc("sim", "caregiver/push", "query", PUSH_IN, PUSH_OUT,
           "external force/torque on the palm for a duration (<= 30 N)"),
    KeyDoc("sim", "gt/lifted", "query", GT_LIFTED_IN, GT_LIFTED_OUT,
           "ground truth for evaluation: lifted >= 5 cm and held only by the hand"),
    KeyDoc("sim", "caregiver/config", "query", CAREGIVER_CONFIG_IN, CAREGIVER_CONFIG_OUT,
           "the simulated caregiver: on/off, gain, reaction delay, aim noise, force bound, seed"),
    KeyDoc("sim", "caregiver/state", "query", EMPTY, CAREGIVER_STATE_OUT,
           "whether it pushes, pushes per episode, impulse, its current aim"),
    KeyDoc("sim", "hand/led", "query", LED_IN, LED_OUT, "the calibration LED on the hand"),
    KeyDoc("sim", "clock", "query", CLOCK_IN, CLOCK_OUT,
           "lockstep / realtime, stall limit; step_s / steps: let sim time pass (deferred)"),
    KeyDoc("sim", "tutor/play", "query", TUTOR_PLAY_IN, TUTOR_PLAY_OUT,
           "deferred: the simulated tutor demonstrates with an object; replies at the end"),
    KeyDoc("sim", "tutor/state", "query", EMPTY, TUTOR_STATE_OUT, "the tutor's progress"),
    KeyDoc("sim", "tutor/stop", "query", EMPTY, TUTOR_STOP_OUT,
           "end a demo now (the tutor lets go; a pending play gets an error)"),
)
