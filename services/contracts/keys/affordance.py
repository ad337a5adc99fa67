"""affordance keys: the experience store, handle-detector training, classification, lookup;
the effect experiences and the effect model."""

from services.common.robot_model import LOWER, UPPER
from services.contracts.keys import Field, KeyDoc, Schema, register
from services.contracts.scene import WORKSPACE_BOX
from services.contracts.state import BEHAVIORS, CUE_NAMES, FEATURES

V3 = dict(dtype="float64", shape=(3,), finite=True)
#: a position in the robot frame: inside the workspace box (services.contracts.scene)
P3 = dict(V3, bounds=WORKSPACE_BOX)
KINDS = ("guided", "self", "autonomous")
MAX_VOXELS, MAX_TRAJECTORY_ROWS = 50_000, 100_000
#: measured joint angles pass a limit under contact (pybullet's limits are soft: a finger
#: closing on a handle was read 0.2 rad past its own); a quarter turn past one is garbage
JOINT_MARGIN_RAD = 1.5708
JOINT_BOUNDS = tuple((float(lo) - JOINT_MARGIN_RAD, float(hi) + JOINT_MARGIN_RAD)
                     for lo, hi in zip(LOWER, UPPER, strict=True))
MAX_EXTENT_M = 2.0  # an object's bounding box, per axis
MAX_OFFSET_M = 1.0  # the hand's final offset from an object's centre, per axis
CUE_MARGIN = 0.1  # the shape cues are in [0, 1]; an estimate of one may stray a little
#: one (lo, hi) per feature (services.contracts.state.FEATURES): visible and held are 0/1,
#: the position is in the workspace, the extent non-negative, the shape cues about [0, 1]
FEATURE_BOUNDS = ((0.0, 1.0), *WORKSPACE_BOX, *[(0.0, MAX_EXTENT_M)] * 3,
                  *[(-CUE_MARGIN, 1.0 + CUE_MARGIN)] * len(CUE_NAMES), (0.0, 1.0))
assert len(FEATURE_BOUNDS) == len(FEATURES)
VOXELS = Field("voxels", "array", dtype="float32", shape=(None, 3), finite=True,
               max_rows=MAX_VOXELS, bounds=WORKSPACE_BOX,
               doc="perceived object voxel centres, robot frame (m)")
LEARNER = Field("learner", "str", required=False, default="scaffold",
                doc="learner name (scaffold, self, ...)")

EXPERIENCE_ADD = Schema("affordance.experience_add", [
    Field("kind", "str", choices=KINDS),
    Field("object", "str"),
    Field("orientation_deg", "float", required=False, bounds=(-720.0, 720.0)),
    VOXELS,
    Field("center", "array", **P3, doc="perceived object centre"),
    Field("touch_points", "array", dtype="float64", shape=(None, 3), finite=True,
          bounds=WORKSPACE_BOX,
          doc="touching finger points at the first touch (forward kinematics)"),
    Field("trajectory", "array", dtype="float64", shape=(None, 23), finite=True,
          max_rows=MAX_TRAJECTORY_ROWS, bounds=JOINT_BOUNDS,
          doc="hand-arm joint trajectory (rad), within the joint limits +- "
              f"{JOINT_MARGIN_RAD:g}"),
    Field("viewpoint", "array", dtype="float64", shape=(3,), finite=True, required=False,
          bounds=WORKSPACE_BOX,
          doc="the camera's position (perception's viewpoint): occlusion-aware contacts"),
    Field("success", "bool"),
    Field("meta", "map", required=False, default=None),
])
EXPERIENCE_ADD_OUT = Schema("affordance.experience_add_out", [
    Field("id", "int"),
    Field("contacted", "int", doc="voxels within touch_radius of the touch points"),
    Field("region_offset", "array", **V3,
          doc="largest touch region centroid - center (zeros without a region)"),
    Field("region_n", "int", doc="voxels in the largest touch region (0 = none)"),
])
EXPERIENCES = Schema("affordance.experiences", [
    Field("kind", "str", required=False, choices=KINDS),
    Field("object", "str", required=False),
])
EXPERIENCES_OUT = Schema("affordance.experiences_out", [
    Field("experiences", "list", doc="{id, kind, object, orientation_deg, success, n_voxels,"
          " contacted, region_offset, region_n}"),
])
EXPERIENCE_GET = Schema("affordance.experience_get", [Field("id", "int", min=1)])
EXPERIENCE_GET_OUT = Schema("affordance.experience_get_out", [
    Field("id", "int"), Field("kind", "str"), Field("object", "str"),
    Field("voxels", "array", dtype="float32", shape=(None, 3)),
    Field("contacted", "array", dtype="int64", shape=(None,)),
    Field("trajectory", "array", dtype="float64", shape=(None, 23)),
], allow_extra=True)
DETECTORS = ("shape", "paper")
TRAIN = Schema("affordance.train", [
    LEARNER,
    Field("detector", "str", required=False, default=None, choices=DETECTORS,
          doc="shape (local geometry + logistic regression, the default) or paper "
              "(distance histograms, eq. 1-3)"),
    Field("kinds", "list", required=False, default=None, doc="experience kinds (default guided)"),
    Field("objects", "list", required=False, default=None, doc="only these objects"),
    Field("delta_m", "float", required=False, min=0.02, max=0.5, finite=True),
    Field("bins", "int", required=False, min=2, max=200),
    Field("tau", "float", required=False, finite=True, doc="absent = automatic"),
    Field("tau_rule", "str", required=False, choices=("loeo-youden", "loeo-f1")),
    Field("smooth_m", "float", required=False, min=0.0, max=0.1, finite=True,
          doc="score smoothing radius (0 = the paper's per-voxel decision)"),
])
TRAIN_OUT = Schema("affordance.train_out", [
    Field("learner", "str"),
    Field("detector", "str", choices=DETECTORS),
    Field("p_h", "array", dtype="float64", shape=(None,), required=False,
          doc="paper detector only"),
    Field("p_b", "array", dtype="float64", shape=(None,), required=False,
          doc="paper detector only"),
    Field("tau", "float"), Field("tau_rule", "str"),
    Field("n_experiences", "int"), Field("n_handle_voxels", "int"), Field("n_body_voxels", "int"),
    Field("train_precision", "float"), Field("train_recall", "float"), Field("train_f1", "float"),
    Field("n_lookup", "int", doc="lookup entries (successful experiences)"),
], allow_extra=True)
CLASSIFY = Schema("affordance.classify", [
    VOXELS,
    Field("center", "array", **P3),
    LEARNER,
    Field("tau", "float", required=False, finite=True, doc="override the learner's tau"),
])
CLASSIFY_OUT = Schema("affordance.classify_out", [
    Field("handle", "array", dtype="uint8", shape=(None,)),
    Field("score", "array", dtype="float64", shape=(None,), doc="sim_H - sim_B (inf = isolated)"),
    Field("tau", "float"),
    Field("regions", "list", doc="{n, centroid, offset}, largest first"),
    Field("region", "array", dtype="int32", shape=(None,),
          doc="region index per voxel, -1 = body"),
])
CLASSIFIED = Schema("affordance.classified", [
    Field("learner", "str"), VOXELS, Field("center", "array", **V3),
    *CLASSIFY_OUT.fields])
LOOKUP = Schema("affordance.lookup", [
    Field("offset", "array", **V3, doc="largest handle region centroid - object centre"),
    LEARNER,
    Field("exclude", "list", required=False, default=None,
          doc="experience ids not to return (a retry's next candidate)"),
])
LOOKUP_OUT = Schema("affordance.lookup_out", [
    Field("experience_id", "int"), Field("key", "array", **V3), Field("distance_m", "float"),
    Field("trajectory", "array", dtype="float64", shape=(None, 23)),
    Field("object", "str"), Field("orientation_deg", "float", required=False),
    Field("key_source", "str", required=False,
          doc="where the entry's key came from: handle (the detected region) | touch"),
])

register(
    KeyDoc("affordance", "experience/add", "query", EXPERIENCE_ADD, EXPERIENCE_ADD_OUT,
           "store one grasp attempt (one SQLite transaction); contacts by KD-tree"),
    KeyDoc("affordance", "experiences", "query", EXPERIENCES, EXPERIENCES_OUT,
           "experience summaries"),
    KeyDoc("affordance", "experience/get", "query", EXPERIENCE_GET, EXPERIENCE_GET_OUT,
           "one experience with its arrays"),
    KeyDoc("affordance", "train", "query", TRAIN, TRAIN_OUT,
           "fit p_H, p_B, tau and the lookup table of a learner; persisted"),
    KeyDoc("affordance", "classified", "pub", None, CLASSIFIED,
           "each classification as it is answered (for viewers and recordings)"),
    KeyDoc("affordance", "classify", "query", CLASSIFY, CLASSIFY_OUT,
           "handle voxels (sim_H - sim_B < tau) and their connected regions"),
    KeyDoc("affordance", "lookup", "query", LOOKUP, LOOKUP_OUT,
           "nearest lookup key -> learned hand-arm trajectory"),
)

# ---- effects (Eq. 4: the effect predictor) -----------------------------------------------------
FVEC = dict(dtype="float64", shape=(len(FEATURES),), finite=True)
FROW = dict(FVEC, bounds=FEATURE_BOUNDS)
EFFECT_ADD = Schema("affordance.effect_add", [
    Field("behavior", "str", choices=BEHAVIORS),
    Field("object", "str"),
    Field("f0", "array", **FROW, doc="features before (services.contracts.state.FEATURES)"),
    Field("rho_f", "array", **V3, bounds=(-MAX_OFFSET_M, MAX_OFFSET_M),
          doc="final hand offset from the object centre (m)"),
    Field("f1", "array", **FROW, doc="features after (visible 0 = out of view)"),
    Field("meta", "map", required=False, default=None),
])
EFFECT_ADD_OUT = Schema("affordance.effect_add_out", [Field("id", "int")])
EFFECT_TRAIN = Schema("affordance.effect_train", [
    Field("holdout", "float", required=False, default=0.25, min=0.0, max=0.9, finite=True,
          doc="share of each behaviour's samples held out for the metrics"),
    Field("seed", "int", required=False, default=0),
])
EFFECT_TRAIN_OUT = Schema("affordance.effect_train_out", [
    Field("n", "int"), Field("n_by_behavior", "map"),
    Field("metrics", "map", doc="{behavior: {position_rmse_m, visibility_accuracy, n_test,"
          " baseline_rmse_m}}"),
    Field("version", "int"),
], allow_extra=True)
EFFECT_MODEL = Schema("affordance.effect_model", [
    Field("version", "int", required=False,
          doc="the caller's cached version: the same one is answered without the model"),
])
EFFECT_MODEL_OUT = Schema("affordance.effect_model_out", [
    Field("version", "int"), Field("features", "list"),
    Field("model", "map", required=False, doc="EffectModel.to_dict(); absent if unchanged"),
    Field("unchanged", "bool", required=False),
], allow_extra=True)
EFFECT_PREDICT = Schema("affordance.effect_predict", [
    Field("behavior", "str", choices=BEHAVIORS),
    Field("f0", "array", **FVEC),
    Field("rho_f", "array", dtype="float64", shape=(None, 3), finite=True,
          doc="K candidate parameters"),
])
EFFECT_PREDICT_OUT = Schema("affordance.effect_predict_out", [
    Field("delta", "array", dtype="float64", shape=(None, len(FEATURES))),
    Field("visibility", "array", dtype="float64", shape=(None,), required=False),
])

register(
    KeyDoc("affordance", "effect/add", "query", EFFECT_ADD, EFFECT_ADD_OUT,
           "store one behaviour's effect (f0, rho_f, f1); one SQLite transaction"),
    KeyDoc("affordance", "effect/train", "query", EFFECT_TRAIN, EFFECT_TRAIN_OUT,
           "fit the effect model (Eq. 4), held-out metrics, persisted as a new version"),
    KeyDoc("affordance", "effect/model", "query", EFFECT_MODEL, EFFECT_MODEL_OUT,
           "the trained effect model (cached by version); not_ready before training"),
    KeyDoc("affordance", "effect/predict", "query", EFFECT_PREDICT, EFFECT_PREDICT_OUT,
           "delta f for K candidate rho_f"),
)
