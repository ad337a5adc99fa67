"""A recorded World.step stream: the commands and the RobotState stream they produced.

``python -m tests.unit.world_trace`` writes tests/data/world_trace.npz from the world as it
is; tests/unit/test_world_trace.py replays the commands and compares every tick's sensors
with the stored stream. The commands come from the controller of tests/support/physics.py
(a guided reach-grasp-lift of the mug with the caregiver pushing, then a tutor demo and an
external push), recorded once so that the test replays them without the controller: it checks
the world, not the controller.
"""

from __future__ import annotations

import hashlib
import sys
import tempfile
from pathlib import Path

import numpy as np

from services.common import robot_model as rm
from services.sim.caregiver import CaregiverConfig
from services.sim.config import SimConfig
from services.sim.world import World

TRACE = Path(__file__).resolve().parent.parent / "data" / "world_trace.npz"
SEED = 3
MUG_YAW = 165.0
DEMO = {"initial_pause": 0.1, "final_pause": 0.1,
        "waypoints": [{"move": [0.0, 0.06, 0.08], "duration": 0.6, "pause": 0.1,
                       "out_of_view": False},
                      {"move": [0.0, -0.04, -0.05], "duration": 0.4, "pause": 0.0,
                       "out_of_view": False}]}
PUSH_AT = 60  # ticks into the tutor part: an external push on the palm
FIELDS = ("tick", "t", "q", "dq", "wrench", "touch")
DIGESTED = ("q", "dq", "wrench", "touch")  # stored as one 64-bit digest per tick and field
SNAPSHOT_EVERY = 100  # and in full every this many ticks (to show how far a change went)
CMD_SCALE = 1e-5  # commands are stored as integers of 1e-5 rad (replayed as exactly that)


def new_world() -> World:
    return World(SimConfig(camera_rate_hz=0.0, seed=SEED))


def setup_guided(world: World) -> None:
    """The guided part's scene: the mug, the caregiver enabled (seeded)."""
    world.reset(SEED)
    world.caregiver.configure(CaregiverConfig(enabled=True, seed=SEED))
    world.spawn("mug", (0.0, 0.0), MUG_YAW)


def setup_tutor(world: World) -> None:
    """The tutor part, on a fresh scene: a cup the tutor moves, the caregiver off."""
    world.reset(SEED + 1)
    world.caregiver.configure(CaregiverConfig(enabled=False))
    oid = world.spawn("cup", (0.06, -0.12), 0.0)["id"]
    world.tutor.play(world, DEMO, oid, seed=SEED)


def replay(world: World, setup, cmds: np.ndarray, push_at: int = -1) -> dict[str, np.ndarray]:
    """Step the world through ``cmds`` after ``setup(world)``; the RobotState stream."""
    setup(world)
    out: dict[str, list] = {k: [] for k in FIELDS}
    for i, q in enumerate(cmds):
        if i == push_at:
            world.push(np.array([0.0, 6.0, 4.0]), np.array([0.0, 0.0, 0.3]), 0.15)
        s = world.step(q)
        for k in FIELDS:
            out[k].append(getattr(s, k))
    return {k: np.array(v) for k, v in out.items()}


def tutor_commands(n: int = 360) -> np.ndarray:
    """The arm and hand wave about home while the tutor moves the cup (seeded)."""
    rng = np.random.default_rng(SEED)
    wave = np.sin(np.linspace(0.0, 3.0 * np.pi, n))[:, None] * rng.normal(0.0, 0.05, rm.N_JOINTS)
    return np.array(rm.HOME_Q, dtype=float) + wave


def guided_commands() -> np.ndarray:
    """The controller's commands over a guided reach-grasp-lift of the mug (about 15 s)."""
    from services.force_control.activity import ActivityKind
    from tests.support.physics import Harness, centre_of

    guided: list[np.ndarray] = []
    with Harness() as h, tempfile.TemporaryDirectory() as tmp:
        h.load_or_calibrate(Path(tmp) / "compensation.pkl")  # admittance needs the model
        setup_guided(h.world)
        h.q = h.ctl.tick(h.world.state.to_msg())
        for _ in range(72):
            guided.append(h.q.copy())
            h.tick()
        target = centre_of(h.world)
        box: dict = {}
        h.ctl.start(ActivityKind.REACH_GRASP_LIFT, {"target": target, "admittance": True},
                    lambda r, e: box.update(r=r, e=e))
        while not box and len(guided) < 12000:
            guided.append(h.q.copy())
            h.tick()
        for _ in range(120):  # held up after the lift
            guided.append(h.q.copy())
            h.tick()
        print("guided:", len(guided), "ticks; caregiver", h.world.caregiver.state()["pushes"],
              "pushes; result", {k: box.get("r", {}).get(k) for k in ("touched", "grasped")},
              h.world.lifted(), file=sys.stderr)
    return np.array(guided)


def streams(guided_cmds: np.ndarray) -> tuple[dict[str, np.ndarray], dict]:
    """Both parts replayed on one fresh world, in order: {part_field: (ticks, ...)}, and what
    happened in them (so a test knows the trace still covers a push, a lift, a demo)."""
    out: dict[str, np.ndarray] = {}
    with new_world() as w:
        a = replay(w, setup_guided, guided_cmds)
        facts = {"caregiver_pushes": w.caregiver.pushes, "lifted": w.lifted()["lifted"]}
        b = replay(w, setup_tutor, tutor_commands(), PUSH_AT)
        facts["tutor_done"] = w.tutor.result is not None
    out.update({f"guided_{k}": v for k, v in a.items()})
    out.update({f"tutor_{k}": v for k, v in b.items()})
    return out, facts


def digests(values: np.ndarray) -> np.ndarray:
    """One 64-bit BLAKE2b digest of each row's bytes: equal iff the row is bit for bit."""
    rows = np.ascontiguousarray(values).reshape(len(values), -1)
    return np.array([int.from_bytes(hashlib.blake2b(r.tobytes(), digest_size=8).digest(),
                                    "little") for r in rows], dtype=np.uint64)


def summarise(stream: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """What the fixture keeps of a stream: tick and t whole, digests, snapshots."""
    out = {"tick": stream["tick"].astype(np.int64), "t": stream["t"]}
    for k in DIGESTED:
        out[f"{k}_digest"] = digests(stream[k])
        out[f"{k}_snap"] = stream[k][::SNAPSHOT_EVERY]
    return out


def main() -> int:
    cmd_int = np.round(guided_commands() / CMD_SCALE).astype(np.int32)
    full, facts = streams(cmd_int * CMD_SCALE)
    print(facts, file=sys.stderr)
    arrays = {"guided_cmd_int": cmd_int}
    for part in ("guided", "tutor"):
        s = summarise({k: full[f"{part}_{k}"] for k in FIELDS})
        arrays.update({f"{part}_{k}": v for k, v in s.items()})
    TRACE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(TRACE, **arrays)
    print(f"wrote {TRACE}: {len(cmd_int)} + {len(tutor_commands())} ticks", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
