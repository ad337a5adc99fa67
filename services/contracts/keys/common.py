"""Keys every service answers: health and state."""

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
    ],
)

SERVICES = ("sim", "perception", "force_control", "affordance", "imitation")

for _svc in SERVICES:
    register(
        KeyDoc(_svc, "health", "query", EMPTY, HEALTH_OUT, "liveness, loop age"),
        KeyDoc(_svc, "state", "query", EMPTY, None, "state map + bus counters"),
    )
