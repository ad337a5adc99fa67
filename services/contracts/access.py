"""Who may do what on the key space: the roles of a stack and what each query does.

Every query key is one of three effects:

- ``read``: answers from state and changes nothing; an observer may call it, and a stage
  may retry it after its service came back;
- ``write``: changes learner state (stores an experience, fits a model, records a demo);
- ``actuate``: moves the robot or changes the world (a motion, a push, a scene reset).

The router's access-control list (``services.common.auth.acl_config``) is generated from
this table and the key declarations, so a new key without an effect fails a test instead
of being silently open or closed.
"""

from __future__ import annotations

from services.contracts.keys.common import PROCESSES

#: the CLI and its stages: calls every key, publishes only its own status
ORCHESTRATOR = "orchestrator"
#: a viewer or a student's notebook: reads and subscribes, never actuates nor writes
OBSERVER = "observer"
#: another host's router, joined to this one (two hosts): forwards everything
ROUTER = "router"
ROLES: tuple[str, ...] = (*PROCESSES, ORCHESTRATOR, OBSERVER, ROUTER)

EFFECTS = ("read", "write", "actuate")

#: ``service/path`` of the queries that change nothing (``health`` and ``state`` of every
#: service too); every other query is listed in WRITES or ACTUATES
READS: frozenset[str] = frozenset({
    "sim/scene/catalog", "sim/gt/objects", "sim/gt/labels", "sim/gt/lifted",
    "sim/caregiver/state", "sim/tutor/state", "sim/camera/capture",
    "perception/snapshot", "perception/marker", "perception/calibration",
    "perception/calibration/history",
    "force_control/fk", "force_control/retarget",
    "affordance/experiences", "affordance/experience/get", "affordance/classify",
    "affordance/lookup", "affordance/effect/model", "affordance/effect/predict",
    "imitation/segment", "imitation/demos", "imitation/demo/get", "imitation/plan",
    "imitation/world/goals",
})

#: learner state or stored configuration changes
WRITES: frozenset[str] = frozenset({
    "sim/camera/config", "sim/caregiver/config", "sim/clock",
    "perception/calibrate", "perception/calibration/restore",
    "force_control/admittance", "force_control/compensation/calibrate",
    "affordance/experience/add", "affordance/train", "affordance/effect/add",
    "affordance/effect/train",
    "imitation/observe/start", "imitation/observe/stop", "imitation/world/reset",
    "imitation/world/update",
})

#: the robot moves or the world changes
ACTUATES: frozenset[str] = frozenset({
    "sim/scene/spawn", "sim/scene/reset", "sim/caregiver/push", "sim/hand/led",
    "sim/tutor/play", "sim/tutor/stop",
    "force_control/move_joints", "force_control/move_to", "force_control/hand",
    "force_control/reach_grasp_lift", "force_control/replay", "force_control/release",
    "force_control/behavior", "force_control/cancel",
})


def effect(service: str, path: str) -> str:
    """``read``, ``write`` or ``actuate`` for a query key; an unlisted key counts as
    ``actuate`` (the safe side: not retried, not allowed to an observer)."""
    if path in ("health", "state"):
        return "read"
    name = f"{service}/{path}"
    if name in READS:
        return "read"
    if name in WRITES:
        return "write"
    return "actuate"


def publisher(service: str, path: str) -> str:
    """The one role that may publish on ``service/path``: the ``owner`` its declaration
    names (the sim's command key is force_control's), else the service itself."""
    from services.contracts.keys import all_keys

    for k in all_keys():
        if (k.service, k.path) == (service, path) and "owner" in k.extra:
            return str(k.extra["owner"])
    return service


def is_read(key: str) -> bool:
    """For a full key ``scaffold/<ns>/<service>/<path>``: does it only read?"""
    parts = key.split("/", 3)
    return len(parts) == 4 and effect(parts[2], parts[3]) == "read"
