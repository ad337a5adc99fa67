"""Control-loop benchmark: lockstep sim + force_control in separate processes, admittance on.

The bare pybullet step rate of the same scene (arm + hand in free space, camera off) is
measured in the same run, before the stack starts, so the ratio compares like with like, and
so is the cost of one damped-least-squares IK step, which force_control takes every tick.

    python -m bench.control_loop [--seconds 8] [--latency 0 1]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

from bench.record import BEFORE_NOTE, command_line, record_if
from bench.stackrun import environ, free_port
from deploy.compose import Stack
from services.common import robot_model as rm
from services.common.bus import Bus
from services.force_control.kinematics import DlsIk, Kinematics, RobotSpec
from services.sim.config import SimConfig
from services.sim.world import World

# the loop's goal is 1,000 ticks/s: 1 ms a tick for the physics step, both hops and the
# controller, so the IK step the controller takes every tick should stay within half of it
IK_STEP_GOAL_US = 500.0


def bare_rates(n: int = 3000) -> dict:
    """pybullet's own step, and World.step (motors + step + sensors), same scene."""
    world = World(SimConfig(camera_rate_hz=0.0))
    try:
        q = np.array(rm.HOME_Q)
        for _ in range(200):
            world.step(q)
        t0 = time.perf_counter()
        for _ in range(n):
            world.physics.stepSimulation()
        bare = n / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        for _ in range(n):
            world.step(q)
        stepped = n / (time.perf_counter() - t0)
    finally:
        world.close()
    return {"bare_steps_per_s": bare, "world_steps_per_s": stepped}


def ik_step_cost(n: int = 500) -> dict:
    """Mean wall time of one DlsIk step, tracking a palm goal 5 cm off home."""
    kin = Kinematics(RobotSpec.from_robot_model())
    try:
        ik = DlsIk(kin)
        q = np.array(kin.spec.home_q)[:7]
        p0, R0 = kin.palm(q)
        goal = p0 + 0.05
        t0 = time.perf_counter()
        for _ in range(n):
            q, _, _ = ik.step(q, goal, R0)
        us = (time.perf_counter() - t0) / n * 1e6
    finally:
        kin.close()
    return {"ik_step_us": us, "ik_step_goal_us": IK_STEP_GOAL_US,
            "ik_step_meets_goal": us < IK_STEP_GOAL_US}


def stack_rate(latency: int, seconds: float) -> dict:
    env = {"SCAFFOLD_SIM_CAMERA_RATE_HZ": "0", "SCAFFOLD_SIM_LOCKSTEP_LATENCY": str(latency)}
    ns = f"bench{uuid.uuid4().hex[:6]}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with environ(env):
        with tempfile.TemporaryDirectory() as data_dir, \
                Stack(ns, endpoint, data_dir, services=["sim", "force_control"]) as _stack, \
                Bus(_stack.bus_cfg) as bus:
            bus.request("force_control", "admittance", {"enabled": True}, timeout=10)
            time.sleep(1.0)  # warm up
            s0 = bus.request("sim", "state", timeout=10)
            w0 = time.perf_counter()
            time.sleep(seconds)
            s1 = bus.request("sim", "state", timeout=10)
            w1 = time.perf_counter()
            fc = bus.request("force_control", "state", timeout=10)
    ticks = s1["tick"] - s0["tick"]
    loop = fc.get("loop") or {}
    tick_us = (w1 - w0) / max(ticks, 1) * 1e6
    wait_us = (s1["lockstep_wait_s"] - s0["lockstep_wait_s"]) / max(ticks, 1) * 1e6
    ctl_us = float(loop.get("compute_us_mean") or 0.0)
    return {
        # where a tick goes: the sim's own part (World.step, publishing the state, reading
        # the command) and its wait for the command: force_control's handler (its control
        # step and publishing) and the rest (both hops through the router, decoding, the
        # handoff to force_control's main thread)
        "breakdown_us": {"tick": tick_us, "sim_own": tick_us - wait_us, "sim_wait": wait_us,
                         "controller": ctl_us, "hops_and_handoff": wait_us - ctl_us},
        "latency_ticks": latency,
        "ticks_per_s": ticks / (w1 - w0),
        "tick_p50_us": s1["tick_p50_us"],
        "tick_p99_us": s1["tick_p99_us"],
        "uncommanded_steps": s1["uncommanded_steps"] - s0["uncommanded_steps"],
        "stale_commands": s1["stale_commands"] - s0["stale_commands"],
        "sim_s_per_wall_s": (s1["t"] - s0["t"]) / (w1 - w0),
        "force_control_loop": fc.get("loop"),
    }


WORLD_GOAL = 0.85  # World.step against the bare step
STRICT_GOAL = 1500.0  # strict lockstep, ticks/s
PIPELINED_GOAL = 0.70  # pipelined lockstep against the bare step


def measure_once(latencies: list[int], seconds: float) -> dict:
    bare = bare_rates()
    ik = ik_step_cost()
    runs = [stack_rate(lat, seconds) for lat in latencies]
    for r in runs:
        r["ratio_to_bare"] = r["ticks_per_s"] / bare["bare_steps_per_s"]
    return {**bare, **ik, "world_ratio": bare["world_steps_per_s"] / bare["bare_steps_per_s"],
            "runs": runs}


def repeats_of(doc: dict) -> list[dict]:
    """The repeats of a --json output (an older single-run output is one repeat)."""
    return list(doc["repeats"]) if "repeats" in doc else [doc]


def _run(rep: dict, latency: int) -> dict | None:
    return next((r for r in rep["runs"] if r["latency_ticks"] == latency), None)


def figures(reps: list[dict]) -> list[tuple[str, list[float], str, float, bool]]:
    """(name, per-repeat values, unit, goal, higher is better) for every figure measured."""
    out = [("bare pybullet step of the scene", [r["bare_steps_per_s"] for r in reps],
            "steps/s", 0.0, True),
           ("World.step against the bare step", [r["world_ratio"] for r in reps], "ratio",
            WORLD_GOAL, True)]
    strict = [x["ticks_per_s"] for r in reps if (x := _run(r, 0))]
    if strict:
        out.append(("strict lockstep", strict, "ticks/s", STRICT_GOAL, True))
    pipe = [x["ratio_to_bare"] for r in reps if (x := _run(r, 1))]
    if pipe:
        out.append(("pipelined lockstep against the bare step", pipe, "ratio", PIPELINED_GOAL,
                    True))
    return out


def _median(values: list[float]) -> float:
    return float(np.median(values))


def result_doc(reps: list[dict], command: str, before: list[dict] | None,
               before_commit: str | None) -> dict:
    old = {name: vals for name, vals, *_ in figures(before)} if before else {}
    figs = []
    for name, vals, unit, goal, _hi in figures(reps):
        f = {"name": name, "kind": "continuous", "unit": unit,
             "per_seed": [{"seed": i, "value": round(float(v), 4)} for i, v in enumerate(vals)]}
        if goal:
            shown = f"{goal:g} ticks/s" if unit == "ticks/s" else f"{goal:.0%} of bare"
            f.update(goal=f">= {shown}", met=bool(_median(vals) >= goal))
        if name in old:
            f["note"] = (f"before ({before_commit}, same machine, same day): median "
                         f"{_median(old[name]):.3g} over {len(old[name])}")
        elif before:
            f["note"] = (f"before ({before_commit}): not measured (that version's pipelined "
                         "stack never answered sim/state: the sim waited for the answer to a "
                         "state its controller never got)")
        figs.append(f)
    for lat in (0, 1):
        b = [x["breakdown_us"] for r in reps if (x := _run(r, lat)) and "breakdown_us" in x]
        if b:
            parts = {k: _median([d[k] for d in b]) for k in b[0]}
            world = _median([1e6 / r["world_steps_per_s"] for r in reps])
            figs.append({"name": f"where a {'strict' if lat == 0 else 'pipelined'} tick goes "
                                 "(median µs)", "kind": "text",
                         "text": (f"tick {parts['tick']:.0f} = sim's own {parts['sim_own']:.0f}"
                                  f" (World.step {world:.0f}) + its wait for the command "
                                  f"{parts['sim_wait']:.0f} (controller {parts['controller']:.0f}"
                                  f", hops and handoff {parts['hops_and_handoff']:.0f})")})
    return {"id": "control_loop", "section": "performance",
            "title": "The control loop against bare physics: sim + force_control processes "
                     "in lockstep through the router, admittance on, camera off",
            "paper": None, "goal": None, "command": command, "seeds": [], "figures": figs,
            "notes": "each value is one repeat of the whole measurement (bare step, "
                     "World.step, then a stack per lockstep mode)"
                     + ("; " + BEFORE_NOTE.replace("BENCH", "bench.control_loop") if before
                        else "")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench.control_loop")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--latency", type=int, nargs="+", default=[0, 1], choices=(0, 1))
    ap.add_argument("--repeat", type=int, default=1, help="whole measurements to take")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--before", type=Path, help="--json output of the same bench at an "
                    "earlier commit on this machine, shown beside each figure")
    ap.add_argument("--before-commit", default=None, help="that earlier commit")
    ap.add_argument("--record", action="store_true",
                    help="store docs/results/control_loop.json")
    args = ap.parse_args(argv)
    reps = [measure_once(args.latency, args.seconds) for _ in range(args.repeat)]
    out = {"repeats": reps, "cpu_count": os.cpu_count()}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for rep in reps:
            print_repeat(rep)
        for name, vals, unit, goal, _hi in figures(reps):
            med = _median(vals)
            shown = f"{med:.0f} {unit}" if unit != "ratio" else f"{med:.0%}"
            target = ("" if not goal else f"  goal >= "
                      f"{goal:g} {unit}" if unit != "ratio" else f"  goal >= {goal:.0%}")
            verdict = "" if not goal else ("  met" if med >= goal else "  MISSED")
            print(f"{name:<44} {shown:>14}{target}{verdict}  (median of {len(vals)})")
    before = repeats_of(json.loads(args.before.read_text())) if args.before else None
    record_if(args, lambda: result_doc(reps, command_line("python -m bench.control_loop", argv),
                                       before, args.before_commit))
    return 0


def print_repeat(rep: dict) -> None:
    print(f"bare pybullet step: {rep['bare_steps_per_s']:.0f} steps/s; "
          f"World.step (motors + sensors): {rep['world_steps_per_s']:.0f} steps/s")
    print(f"DLS IK step: {rep['ik_step_us']:.0f} µs (goal < {IK_STEP_GOAL_US:.0f} µs): "
          f"{'met' if rep['ik_step_meets_goal'] else 'NOT met'}")
    print(f"{'latency':>7} {'ticks/s':>8} {'p50 µs':>7} {'p99 µs':>7} {'uncmd':>6} "
          f"{'of bare':>7} {'sim s / wall s':>14}")
    for r in rep["runs"]:
        print(f"{r['latency_ticks']:7d} {r['ticks_per_s']:8.0f} {r['tick_p50_us']:7.0f} "
              f"{r['tick_p99_us']:7.0f} {r['uncommanded_steps']:6d} {r['ratio_to_bare']:7.0%} "
              f"{r['sim_s_per_wall_s']:14.2f}")
    world_us = 1e6 / rep["world_steps_per_s"]
    bare_us = 1e6 / rep["bare_steps_per_s"]
    for r in rep["runs"]:
        b = r["breakdown_us"]
        print(f"latency {r['latency_ticks']}: tick {b['tick']:.0f} µs = sim's own "
              f"{b['sim_own']:.0f} (World.step {world_us:.0f}, of it physics {bare_us:.0f})"
              f" + wait for the command {b['sim_wait']:.0f} (controller {b['controller']:.0f}"
              f", hops and handoff {b['hops_and_handoff']:.0f})")


if __name__ == "__main__":
    sys.exit(main())
