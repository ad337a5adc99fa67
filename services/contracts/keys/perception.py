"""perception keys: objects on the table, snapshots with point clouds, marker, calibration."""

from services.contracts.keys import EMPTY, Field, KeyDoc, Schema, register

V3 = dict(dtype="float64", shape=(3,), finite=True)

# What perception needs from sim/camera/range (the sim may send more; extras pass through).
CAMERA_FRAME = Schema(
    "perception.camera_frame",
    [
        Field("tick", "int", min=0),
        Field("t", "float", finite=True),
        Field("range", "array", dtype="float32", shape=(None, None), finite=True,
              doc="radial range in m, 0 = no return"),
        Field("amplitude", "array", dtype="uint16", shape=(None, None)),
        Field("fx", "float", finite=True, min=1e-6),
        Field("fy", "float", finite=True, min=1e-6),
        Field("cx", "float", finite=True),
        Field("cy", "float", finite=True),
    ],
    allow_extra=True,
)

_OBJECT_FIELDS = [
    Field("id", "int", doc="stable across frames while tracked"),
    Field("center", "array", **V3, doc="bounding-box centre"),
    Field("centroid", "array", **V3, doc="mean of the voxel centres"),
    Field("extent", "array", **V3, doc="bounding-box size"),
    Field("min", "array", **V3),
    Field("max", "array", **V3),
    Field("n_points", "int", min=0),
    Field("n_voxels", "int", min=0),
    Field("visible", "bool", doc="seen in this frame; false = last seen values (occluded)"),
    Field("missing", "int", min=0, doc="consecutive frames unseen"),
]
OBJECT = Schema("perception.object", _OBJECT_FIELDS)
SNAPSHOT_OBJECT = Schema(
    "perception.snapshot_object",
    _OBJECT_FIELDS + [
        Field("points", "array", dtype="float32", shape=(None, 3), doc="filtered point cloud"),
        Field("voxels", "array", dtype="float32", shape=(None, 3), doc="voxel centres"),
    ],
)

_FRAME_FIELDS = [
    Field("tick", "int"),
    Field("t", "float"),
    Field("frame", "str", choices=("robot", "camera")),
    Field("viewpoint", "array", dtype="float64", shape=(3,), required=False,
          doc="the camera's origin in that frame (from the calibration)"),
]
OBJECTS = Schema("perception.objects", _FRAME_FIELDS + [Field("objects", "list", item=OBJECT)])
SNAPSHOT_OUT = Schema(
    "perception.snapshot",
    _FRAME_FIELDS + [Field("objects", "list", item=SNAPSHOT_OBJECT)],
)
SNAPSHOT_IN = Schema(
    "perception.snapshot_in",
    [Field("fresh", "bool", required=False, default=True,
           doc="wait for the next processed frame (else the last one)")],
)
MARKER_IN = Schema(
    "perception.marker_in",
    [Field("frames", "int", required=False, default=1, min=1, max=30,
           doc="average the LED centroid over this many frames")],
)
MARKER_OUT = Schema(
    "perception.marker",
    [
        Field("found", "bool"),
        Field("camera_xyz", "array", **V3),
        Field("n_pixels", "int", min=0),
        Field("n_frames", "int", min=0, doc="frames in which the LED was found"),
    ],
)
CALIBRATE_IN = Schema(
    "perception.calibrate_in",
    [
        Field("camera", "array", dtype="float64", shape=(None, 3), finite=True,
              doc="LED positions in the camera frame"),
        Field("robot", "array", dtype="float64", shape=(None, 3), finite=True,
              doc="the same LED positions in the robot frame (forward kinematics)"),
    ],
)
CALIBRATION_FIT = Schema("perception.calibration_fit", [
    Field("index", "int"), Field("rms_m", "float"), Field("max_m", "float"), Field("n", "int"),
    Field("at", "float", doc="when it was fitted (seconds since the epoch; 0 unknown)"),
    Field("transform", "array", dtype="float64", shape=(4, 4)),
])
CALIBRATION_HISTORY_OUT = Schema("perception.calibration_history", [
    Field("fits", "list", item=CALIBRATION_FIT)])
CALIBRATION_RESTORE = Schema("perception.calibration_restore", [
    Field("index", "int", min=0, doc="a kept fit (calibration/history)")])
CALIBRATE_OUT = Schema(
    "perception.calibrate",
    [
        Field("transform", "array", dtype="float64", shape=(4, 4), doc="camera -> robot"),
        Field("rms_m", "float"),
        Field("max_m", "float"),
        Field("n", "int"),
        Field("residuals_m", "array", dtype="float64", shape=(None,)),
        Field("persisted", "bool", doc="written to the data dir (survives a restart)"),
    ],
)
CALIBRATION_OUT = Schema(
    "perception.calibration",
    [
        Field("calibrated", "bool"),
        Field("transform", "array", required=False, dtype="float64", shape=(4, 4)),
        Field("rms_m", "float", required=False),
        Field("max_m", "float", required=False),
        Field("n", "int", required=False),
    ],
)

register(
    KeyDoc("perception", "objects", "pub", None, OBJECTS, "objects in each processed frame"),
    KeyDoc("perception", "snapshot", "query", SNAPSHOT_IN, SNAPSHOT_OUT,
           "objects with point clouds and voxel sets"),
    KeyDoc("perception", "marker", "query", MARKER_IN, MARKER_OUT,
           "the hand's LED in the next frame(s), camera frame"),
    KeyDoc("perception", "calibrate", "query", CALIBRATE_IN, CALIBRATE_OUT,
           "fit camera -> robot from >= 8 LED poses; persisted"),
    KeyDoc("perception", "calibration", "query", EMPTY, CALIBRATION_OUT,
           "the current camera -> robot transform"),
    KeyDoc("perception", "calibration/history", "query", EMPTY, CALIBRATION_HISTORY_OUT,
           "the kept fits, newest first"),
    KeyDoc("perception", "calibration/restore", "query", CALIBRATION_RESTORE, CALIBRATION_OUT,
           "install a kept fit again (and persist it)"),
)
