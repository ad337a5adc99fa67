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

import numpy as np

from deploy.compose import Stack
from services.common import robot_model as rm
from services.common.bus import Bus
from services.force_control.kinematics import DlsIk, Kinematics, RobotSpec
from services.sim.config import SimConfig
from services.sim.world import World

# the loop's goal is 1,000 ticks/s: 1 ms a tick for the physics step, both hops and the
# controller, so the IK step the controller takes every tick should stay within half of it
IK_STEP_GOAL_US = 500.0


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
    env_keys = {"SCAFFOLD_SIM_CAMERA_RATE_HZ": "0", "SCAFFOLD_SIM_LOCKSTEP_LATENCY": str(latency)}
    old = {k: os.environ.get(k) for k in env_keys}
    os.environ.update(env_keys)
    ns = f"bench{uuid.uuid4().hex[:6]}"
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    try:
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
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench.control_loop")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--latency", type=int, nargs="+", default=[0, 1], choices=(0, 1))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    bare = bare_rates()
    ik = ik_step_cost()
    runs = [stack_rate(lat, args.seconds) for lat in args.latency]
    for r in runs:
        r["ratio_to_bare"] = r["ticks_per_s"] / bare["bare_steps_per_s"]
    out = {**bare, **ik, "runs": runs, "cpu_count": os.cpu_count()}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"bare pybullet step: {bare['bare_steps_per_s']:.0f} steps/s; "
              f"World.step (motors + sensors): {bare['world_steps_per_s']:.0f} steps/s")
        print(f"DLS IK step: {ik['ik_step_us']:.0f} µs (goal < {IK_STEP_GOAL_US:.0f} µs): "
              f"{'met' if ik['ik_step_meets_goal'] else 'NOT met'}")
        print(f"{'latency':>7} {'ticks/s':>8} {'p50 µs':>7} {'p99 µs':>7} {'uncmd':>6} "
              f"{'of bare':>7} {'sim s / wall s':>14}")
        for r in runs:
            print(f"{r['latency_ticks']:7d} {r['ticks_per_s']:8.0f} {r['tick_p50_us']:7.0f} "
                  f"{r['tick_p99_us']:7.0f} {r['uncommanded_steps']:6d} {r['ratio_to_bare']:7.0%} "
                  f"{r['sim_s_per_wall_s']:14.2f}")
        world_us = 1e6 / bare["world_steps_per_s"]
        bare_us = 1e6 / bare["bare_steps_per_s"]
        for r in runs:
            b = r["breakdown_us"]
            print(f"latency {r['latency_ticks']}: tick {b['tick']:.0f} µs = sim's own "
                  f"{b['sim_own']:.0f} (World.step {world_us:.0f}, of it physics {bare_us:.0f})"
                  f" + wait for the command {b['sim_wait']:.0f} (controller {b['controller']:.0f}"
                  f", hops and handoff {b['hops_and_handoff']:.0f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
