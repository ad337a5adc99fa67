"""force_control keys: joint and Cartesian motion, hand, admittance, compensation, primitives."""

from services.contracts.keys import EMPTY, Field, KeyDoc, Schema, register

_F = dict(finite=True)
V3 = dict(dtype="float64", shape=(3,), finite=True)
QUAT = dict(dtype="float64", shape=(4,), finite=True)
DURATION = Field("duration_s", "float", required=False, min=0.0, max=120.0, finite=True,
                 doc="motion time; omitted = from the configured speed")

MOVE_JOINTS = Schema("force_control.move_joints", [
    Field("q", "array", dtype="float64", shape=(None,), finite=True,
          doc="7 arm joints or all 23 (rad)"),
    DURATION,
])
MOVE_JOINTS_OUT = Schema("force_control.move_joints_out", [
    Field("q", "array", dtype="float64", shape=(23,)), Field("error_rad", "float"),
    Field("clipped", "bool", doc="the goal was clamped to the joint limits"),
])
MOVE_TO = Schema("force_control.move_to", [
    Field("position", "array", **V3, doc="palm frame origin, robot frame (m)"),
    Field("orientation", "array", required=False, **QUAT, doc="xyzw; omitted = keep"),
    DURATION,
])
MOVE_TO_OUT = Schema("force_control.move_to_out", [
    Field("position", "array", **V3), Field("error_m", "float"),
    Field("orientation_error_rad", "float"), Field("reached", "bool"),
])
HAND = Schema("force_control.hand", [Field("action", "str", choices=("open", "close"))])
HAND_OUT = Schema("force_control.hand_out", [
    Field("touch", "list", doc="names of touch links in contact"),
    Field("q_hand", "array", dtype="float64", shape=(16,)),
])
ADMITTANCE = Schema("force_control.admittance", [
    Field("enabled", "bool"),
    Field("k_f", "float", required=False, min=0.0, max=0.5, **_F, doc="m/s per N"),
    Field("k_m", "float", required=False, min=0.0, max=10.0, **_F, doc="rad/s per N.m"),
    Field("deadband_n", "float", required=False, min=0.0, max=50.0, **_F),
    Field("deadband_nm", "float", required=False, min=0.0, max=10.0, **_F),
    Field("smoothing", "float", required=False, min=0.001, max=1.0, **_F,
          doc="low-pass weight of each new sample"),
])
ADMITTANCE_OUT = Schema("force_control.admittance_out", [
    Field("enabled", "bool"), Field("k_f", "float"), Field("k_m", "float"),
    Field("deadband_n", "float"), Field("deadband_nm", "float"), Field("smoothing", "float"),
    Field("compensation", "str", doc="model | tare (before calibration)"),
])
CALIBRATE = Schema("force_control.compensation_calibrate", [
    Field("n_poses", "int", required=False, min=12, max=500),
])
CALIBRATE_OUT = Schema("force_control.compensation_calibrate_out", [
    Field("rms_force_n", "float"), Field("rms_torque_nm", "float"), Field("n", "int"),
    Field("features", "str", doc="linear | quadratic (chosen by leave-one-out error)"),
    Field("loo_force_n", "float"), Field("loo_torque_nm", "float"),
])
REACH_GRASP_LIFT = Schema("force_control.reach_grasp_lift", [
    Field("target", "array", **V3, doc="point the palm reaches for (robot frame)"),
    Field("approach_m", "float", required=False, min=0.0, max=0.5, **_F),
    Field("lift_m", "float", required=False, min=0.0, max=0.5, **_F),
    Field("admittance", "bool", required=False, doc="follow pushes during the reach"),
    Field("orientation", "array", required=False, **QUAT, doc="palm xyzw; omitted = keep"),
    Field("approach_dir", "array", required=False, **V3,
          doc="world direction of the pre-reach offset (default up)"),
])
FIRST_TOUCH = Schema("force_control.first_touch", [
    Field("tick", "int"), Field("t", "float", required=False),
    Field("q", "array", dtype="float64", shape=(None,)), Field("links", "list"),
    Field("points", "array", required=False, dtype="float64", shape=(None, 3),
          doc="surface points of the touching links, robot frame, by forward kinematics"),
    Field("row", "int", required=False, doc="trajectory row of the first touch"),
])
REACH_GRASP_LIFT_OUT = Schema("force_control.reach_grasp_lift_out", [
    Field("touched", "bool"), Field("first_touch", "map", item=FIRST_TOUCH),
    Field("grasped", "bool", doc=">= min_grasp_links finger links touching after the hold"),
    Field("touch", "list"),
    Field("trajectory", "array", dtype="float64", shape=(None, 23),
          doc="measured joints per recorded tick"),
    Field("dt", "float", doc="seconds between trajectory rows"),
    Field("lifted_by_force", "bool", required=False,
          doc="grasped and the wrist felt the load (>= lift_load_min_n) while holding"),
    Field("load_n", "float", required=False, doc="extra downward wrist force while holding"),
])
REPLAY = Schema("force_control.replay", [
    Field("trajectory", "array", dtype="float64", shape=(None, 23), finite=True,
          max_rows=100_000),
    Field("dt", "float", required=False, min=1e-4, max=1.0, **_F, doc="s per row"),
    Field("close_on_touch", "bool", required=False,
          doc="stop at the first touch, close the fingers, lift, hold"),
    Field("lift_m", "float", required=False, min=0.0, max=0.5, **_F),
])
REPLAY_OUT = Schema("force_control.replay_out", [
    Field("q", "array", dtype="float64", shape=(23,)), Field("clipped", "bool"),
    Field("error_rad", "float"),
    Field("touched", "bool", required=False), Field("first_touch", "map", required=False,
                                                    item=FIRST_TOUCH),
    Field("grasped", "bool", required=False), Field("lifted_by_force", "bool", required=False),
], allow_extra=True)
RETARGET = Schema("force_control.retarget", [
    Field("trajectory", "array", dtype="float64", shape=(None, 23), finite=True,
          max_rows=100_000),
    Field("yaw_rad", "float", **_F, min=-6.3, max=6.3, required=False, default=0.0,
          doc="rotation about the vertical axis"),
    Field("pivot", "array", **V3, doc="a point on the vertical axis (robot frame)"),
    Field("rotation", "array", required=False, dtype="float64", shape=(3, 3), finite=True,
          doc="a rotation about pivot instead of yaw_rad"),
    Field("translation", "array", required=False, **V3, doc="then shifted by this (m)"),
    Field("start_near", "array", required=False, **V3,
          doc="keep only the rows from the first whose palm is within start_within_m of this "
              "point (before the move): the approach, without the far part of the reach"),
    Field("start_within_m", "float", **_F, min=0.01, max=1.0, required=False, default=0.12),
])
RETARGET_OUT = Schema("force_control.retarget_out", [
    Field("trajectory", "array", dtype="float64", shape=(None, 23)),
    Field("max_error_m", "float", doc="largest palm position error of the re-solved IK"),
    Field("max_error_rad", "float", required=False),
    Field("dropped", "int", required=False, doc="leading rows left out (start_near)"),
])
RELEASE_OUT = Schema("force_control.release_out", [
    Field("touch", "list"), Field("position", "array", **V3),
])
FK = Schema("force_control.fk", [
    Field("q", "array", required=False, dtype="float64", shape=(23,), finite=True,
          doc="omitted = the last measured joints"),
])
FK_OUT = Schema("force_control.fk_out", [
    Field("palm_position", "array", **V3), Field("palm_orientation", "array", **QUAT),
    Field("marker", "array", **V3),
    Field("fingers", "array", dtype="float64", shape=(None, 3), doc="touch-link origins"),
    Field("touch_links", "list"),
])
BEHAVIOR = Schema("force_control.behavior", [
    Field("behavior", "str", choices=("grasp", "release", "push")),
    Field("center", "array", **V3, doc="perceived object centre, robot frame (m)"),
    Field("extent", "array", required=False, **V3, doc="perceived size (m); omitted = 8 cm"),
    Field("rho_f", "array", **V3,
          doc="final hand point offset from center (m): where the object centre should go"),
])
BEHAVIOR_OUT = Schema("force_control.behavior_out", [
    Field("behavior", "str"),
    Field("in_hand_before", "bool",
          doc="fingers flexed, >= 2 touch links (>= 1 a finger) in contact"),
    Field("in_hand_after", "bool"),
    Field("skipped_initial", "bool", doc="held already: no re-positioning to the initial point"),
    Field("touched", "bool", doc="the hand touched something on the way to the target"),
    Field("hand_final", "array", **V3, doc="hand point (palm + object offset) at the end"),
    Field("final_error_m", "float", doc="|hand_final - (center + rho_f)|, clamps included"),
    Field("put_down", "bool", required=False,
          doc="a release onto the table: lowered until the wrist felt support, then opened"),
    Field("support_sensed", "bool", required=False,
          doc="the put-down's lowering ended on the wrist's sensed support (not its floor)"),
    Field("lowered_m", "float", required=False, doc="how far the put-down lowered the hand"),
    Field("duration_s", "float", doc="sim time"),
])
CANCEL_OUT = Schema("force_control.cancel_out", [Field("cancelled", "bool")])
COMMAND = Schema("force_control.command", [
    Field("tick", "int", doc="the state tick this answers"),
    Field("q", "array", dtype="float64", shape=(23,)),
])

register(
    KeyDoc("force_control", "move_joints", "query", MOVE_JOINTS, MOVE_JOINTS_OUT,
           "deferred: min-jerk joint motion; replies when arrived"),
    KeyDoc("force_control", "move_to", "query", MOVE_TO, MOVE_TO_OUT,
           "deferred: min-jerk Cartesian palm motion (composes with admittance)"),
    KeyDoc("force_control", "hand", "query", HAND, HAND_OUT, "deferred: open/close the fingers"),
    KeyDoc("force_control", "admittance", "query", ADMITTANCE, ADMITTANCE_OUT,
           "dp = k_f f_glob, dtheta = k_m m per tick, deadband + low-pass"),
    KeyDoc("force_control", "compensation/calibrate", "query", CALIBRATE, CALIBRATE_OUT,
           "deferred: sample static wrist poses, fit the wrench model, persist it"),
    KeyDoc("force_control", "reach_grasp_lift", "query", REACH_GRASP_LIFT, REACH_GRASP_LIFT_OUT,
           "deferred: reach (admittance: pushes reshape it), close on first touch, lift, hold; "
           "first-touch surface points, recorded trajectory"),
    KeyDoc("force_control", "replay", "query", REPLAY, REPLAY_OUT,
           "deferred: play a recorded joint trajectory; close_on_touch: grasp at first touch"),
    KeyDoc("force_control", "retarget", "query", RETARGET, RETARGET_OUT,
           "move a trajectory's palm poses rigidly (a turn about pivot, a shift), re-solve IK "
           "(hand kept)"),
    KeyDoc("force_control", "release", "query", EMPTY, RELEASE_OUT,
           "deferred: open the hand, retreat up"),
    KeyDoc("force_control", "behavior", "query", BEHAVIOR, BEHAVIOR_OUT,
           "deferred: grasp, release or push (paper 3.5.1): initial, target, final = center + "
           "rho_f (kept above the table); initial skipped if the object is already held"),
    KeyDoc("force_control", "fk", "query", FK, FK_OUT, "forward kinematics of the self-model"),
    KeyDoc("force_control", "cancel", "query", EMPTY, CANCEL_OUT,
           "stop the running activity (its caller gets an error reply)"),
    KeyDoc("sim", "robot/command", "pub", None, COMMAND,
           "published by force_control once per sim/robot/state, same tick",
           extra={"owner": "force_control"}),
)
