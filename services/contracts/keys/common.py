"""Keys every service has: health and state (answered), log (published); and the tree's
status changes the orchestrator publishes."""

from services.contracts.keys import EMPTY, Field, KeyDoc, Schema, register

HEALTH_OUT = Schema(
    "health",
    [
        Field("service", "str"),
        Field("ok", "bool"),
        Field("pid", "int"),
        Field("ns", "str"),
        Field("uptime_s", "float"),
        Field("loop_age_s", "float", doc="seconds since the main loop last ran"),
        Field("reason", "str", required=False,
              doc="why ok is false: stopping, main loop stalled, a handler running too long"),
    ],
)

LOG = Schema("log", [
    Field("level", "str", choices=("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")),
    Field("logger", "str"),
    Field("message", "str"),
    Field("wall_t", "float", doc="seconds since the epoch"),
])
TREE_STATUS = Schema("orchestrator.status", [
    Field("tree", "str", doc="the stage tree's root"),
    Field("node", "str"),
    Field("status", "str", choices=("RUNNING", "SUCCESS", "FAILURE")),
    Field("message", "str", doc="the node's feedback"),
    Field("wall_s", "float", doc="since the tree started"),
])

SERVICES = ("sim", "perception", "force_control", "affordance", "imitation")
PROCESSES = SERVICES + ("recorder",)  # every process built on the service base

for _svc in PROCESSES:
    register(
        KeyDoc(_svc, "health", "query", EMPTY, HEALTH_OUT, "liveness, loop age"),
        KeyDoc(_svc, "state", "query", EMPTY, None, "state map + bus counters"),
        KeyDoc(_svc, "log", "pub", None, LOG, "its log records, INFO and up, at most 50/s"),
    )
register(KeyDoc("orchestrator", "status", "pub", None, TREE_STATUS,
                "each status change of a stage tree's leaves and root, while one runs"))
