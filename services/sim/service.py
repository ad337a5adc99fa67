"""The sim service: maps the sim key space onto a World and owns the clock.

Lockstep (default): publish sim/robot/state for tick t, then run queued queries and
commands (Service.step) until the sim/robot/command for tick t arrives or the timeout
passes (a missed tick, counted), apply it, step once. Realtime: one step per dt of wall
time with the latest command. Queries (spawn, push, camera...) run between ticks on the
main thread, so physics is single-threaded.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from typing import Any

import numpy as np
import zenoh

from services.common import robot_model as rm
from services.common.codec import decode
from services.common.demo import validate_demo
from services.common.errors import (
    BadRequest,
    CodecError,
    ConfigError,
    Impossible,
    RequestError,
)
from services.common.schemas import sim as S
from services.common.service import Request, Service
from services.sim.config import SimConfig
from services.sim.objects import catalog
from services.sim.world import World


class SimService(Service):
    name = "sim"

    def __init__(self, bus_cfg: Any, data_dir: Any, config: SimConfig | None = None) -> None:
        super().__init__(bus_cfg, data_dir, config or SimConfig())
        cfg: SimConfig = self.config
        self.world: World | None = None
        self.mode = cfg.mode
        self.timeout_s = cfg.command_timeout_ms / 1000.0
        self.camera_rate = cfg.camera_rate_hz
        self.missed = 0
        self.stale = 0
        self.commands = 0
        self.frames = 0
        self.steps_per_s = 0.0
        self.wait_s = 0.0
        self.latency = cfg.lockstep_latency
        self._cmd: dict | None = None
        self._last_cmd: dict | None = None
        self._early: dict[int, dict] = {}  # commands for a later tick (latency 1 pipelining)
        self._expected = 0  # the state tick whose answer the next step waits for
        self._tick_s = np.zeros(4096)  # wall time of the last ticks, for p50/p99
        self._tick_n = 0
        self._tick_mark = time.perf_counter()
        self._epoch = 0
        self._next_frame_tick = 0
        self._rate_mark = (0, time.perf_counter())
        self._play_req: Request | None = None  # the deferred sim/tutor/play

    @staticmethod
    def add_args(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--gui", action="store_true", help="show the pybullet GUI")

    @classmethod
    def apply_args(cls, config: SimConfig, args: argparse.Namespace) -> SimConfig:
        return dataclasses.replace(config, gui=True) if getattr(args, "gui", False) else config

    # ---- lifecycle ------------------------------------------------------------------------
    def setup(self) -> None:
        self.world = World(self.config, data_dir=self.data_dir)
        self._restart_clock()
        self._state_pub = self.publisher("robot/state")
        self._frame_pub = self.publisher("camera/range", express=False)
        # the command key is read by the main thread itself from a FIFO channel (no Python
        # callback thread, no queue hop): that is the lockstep loop's latency
        self._cmd_key = self.bus.key("sim", "robot/command")
        self._cmd_sub = self.bus.session.declare_subscriber(
            self._cmd_key, zenoh.handlers.FifoChannel(256))
        self._declared.append(self._cmd_sub)
        self.subscribed.append("sim/robot/command")
        self.add_query("camera/capture", self._q_capture, S.EMPTY)
        self.add_query("camera/config", self._q_camera_config, S.CAMERA_CONFIG_IN)
        self.add_query("scene/spawn", self._q_spawn, S.SPAWN_IN)
        self.add_query("scene/reset", self._q_reset, S.RESET_IN)
        self.add_query("scene/catalog", lambda _r: {"objects": catalog()}, S.EMPTY)
        self.add_query("gt/objects", lambda _r: {"objects": self.world.object_poses()}, S.EMPTY)
        self.add_query("gt/labels", lambda _r: self.world.labels(), S.EMPTY)
        self.add_query("caregiver/push", self._q_push, S.PUSH_IN)
        self.add_query("caregiver/config", self._q_caregiver_config, S.CAREGIVER_CONFIG_IN)
        self.add_query("caregiver/state", lambda _r: self.world.caregiver.state(), S.EMPTY)
        self.add_query("gt/lifted", lambda r: self.world.lifted(r.payload.get("id")),
                       S.GT_LIFTED_IN)
        self.add_query("hand/led", lambda r: {"on": self.world.set_led(r.payload["on"])}, S.LED_IN)
        self.add_query("clock", self._q_clock, S.CLOCK_IN)
        self.add_query("tutor/play", self._q_tutor_play, S.TUTOR_PLAY_IN)
        self.add_query("tutor/state", lambda _r: self.world.tutor.state(self.world.t), S.EMPTY)
        self.add_query("tutor/stop", self._q_tutor_stop, S.EMPTY)

    def teardown(self) -> None:
        self._fail_play("the sim is shutting down")
        if self.world is not None:
            self.world.close()
            self.world = None

    def state(self) -> dict:
        w = self.world
        return {
            "tick": w.tick, "t": w.t, "seed": w.seed, "mode": self.mode,
            "timeout_ms": self.timeout_s * 1000.0, "missed_ticks": self.missed,
            "stale_commands": self.stale, "commands": self.commands,
            "steps_per_s": self.steps_per_s, "camera_rate_hz": self.camera_rate,
            "frames": self.frames, "pushing": w.pushing, "led": w.led_on,
            "tutor": w.tutor.state(w.t),
            "caregiver": {"enabled": w.caregiver.cfg.enabled, "stage": w.caregiver.stage.value,
                          "pushes": w.caregiver.pushes},
            "lockstep_wait_s": self.wait_s, "lockstep_latency": self.latency,
            **self._tick_stats(),
            "objects": [{"id": o.id, "name": o.name} for o in w.objects.values()],
            "touch_links": list(rm.TOUCH_LINKS), "joints": list(rm.JOINTS),
        }

    def _tick_stats(self) -> dict:
        n = min(self._tick_n, self._tick_s.size)
        if n == 0:
            return {"tick_p50_us": None, "tick_p99_us": None, "ticks_timed": 0}
        p50, p99 = np.percentile(self._tick_s[:n], (50, 99)) * 1e6
        return {"tick_p50_us": float(p50), "tick_p99_us": float(p99), "ticks_timed": n}

    # ---- the clock ------------------------------------------------------------------------
    def loop(self) -> None:
        self._publish_state()
        while not self.stopping:
            if self.mode == "lockstep":
                self._lockstep_tick()
            else:
                self._realtime_tick()

    def _lockstep_tick(self) -> None:
        """Wait for the command of this tick: spin briefly (the usual case), then block."""
        epoch = self._epoch
        self._expected = self.world.tick - self.latency
        if self._expected < self._tick0:
            self._advance(self._last_cmd)  # nothing can answer yet (latency 1, first tick)
            return
        self._cmd = self._early.pop(self._expected, None)
        t0 = time.perf_counter()
        deadline = t0 + self.timeout_s
        spin_until = t0 + self.config.spin_us * 1e-6
        while True:
            self._drain_commands()
            if self._cmd is not None:
                break
            if not self._events.empty():
                self.step(0.0)
                if self.stopping or epoch != self._epoch or self.mode != "lockstep":
                    return  # reset or mode change: state republished, the loop re-enters
                continue
            now = time.perf_counter()
            if now >= deadline:
                self.missed += 1
                break
            if now < spin_until:
                os.sched_yield()
            else:
                self.step(min(self.config.poll_us * 1e-6, deadline - now))
                if self.stopping or epoch != self._epoch or self.mode != "lockstep":
                    return
        self.wait_s += time.perf_counter() - t0
        self._advance(self._cmd)

    def _drain_commands(self) -> None:
        sub = self._cmd_sub
        while True:
            sample = sub.try_recv()
            if sample is None:
                return
            msg = self._parse_command(sample.payload.to_bytes())
            if msg is not None:
                self._on_command(msg)

    def _parse_command(self, raw: bytes) -> dict | None:
        """Fast check of a well-formed command; the schema names the field otherwise."""
        try:
            msg = decode(raw)
            if type(msg) is dict and len(msg) <= 3 and type(msg.get("tick")) is int:
                q = msg.get("q")
                if (isinstance(q, np.ndarray) and q.dtype == np.float64
                        and q.shape == (rm.N_JOINTS,) and np.isfinite(q).all()
                        and (len(msg) == 2 or "hand_max_force" in msg)):
                    f = msg.get("hand_max_force")
                    if f is None or (type(f) is float and 0.0 <= f <= 20.0):
                        return msg
            return S.ROBOT_COMMAND.validate(msg)
        except (CodecError, RequestError) as exc:
            self.bus.dropped[self._cmd_key] += 1
            if self.bus.dropped[self._cmd_key] <= 3:
                self.log.warning("dropped malformed command: %s", exc)
            return None

    def _realtime_tick(self) -> None:
        epoch = self._epoch
        due = self._rt_start + (self.world.tick - self._rt_tick0 + 1) * self.config.dt
        while True:
            remaining = due - time.perf_counter()
            if remaining <= 0.0:
                break
            self.step(remaining)
            if self.stopping or epoch != self._epoch or self.mode != "realtime":
                return
        self.step(0.0)
        self._drain_commands()
        self._advance(self._cmd or self._last_cmd)

    def _advance(self, cmd: dict | None) -> None:
        w = self.world
        if cmd is not None:
            w.step(cmd["q"], cmd.get("hand_max_force"))
            self._last_cmd = cmd
        else:
            w.step()
        self._cmd = None
        self._publish_state()
        now = time.perf_counter()
        self._tick_s[self._tick_n & 4095] = now - self._tick_mark
        self._tick_n += 1
        self._tick_mark = now
        if self.camera_rate > 0.0 and w.tick >= self._next_frame_tick:
            self._publish_frame()
        if self._play_req is not None and not w.tutor.active:
            if w.tutor.result is not None:
                self._finish_play()
            else:
                self._fail_play("the demonstration ended early (its object was removed)")
        if w.tick & 255 == 0:
            now = time.perf_counter()
            t0, p0 = self._rate_mark
            if now > p0:
                self.steps_per_s = (w.tick - t0) / (now - p0)
            self._rate_mark = (w.tick, now)

    def _publish_state(self) -> None:
        self._state_pub.put(self.world.state.to_msg())

    def _publish_frame(self) -> None:
        self._frame_pub.put(self.world.render())
        self.frames += 1
        period = max(1, round(1.0 / (self.camera_rate * self.config.dt)))
        self._next_frame_tick = self.world.tick + period

    def _on_command(self, msg: dict) -> None:
        tick = msg["tick"]
        if self.mode == "lockstep" and tick == self._expected and self._cmd is None:
            self._cmd = msg
            self.commands += 1
        elif self.mode == "lockstep" and self._expected < tick <= self.world.tick:
            self._early[tick] = msg  # pipelined: the answer to a newer state came first
            self.commands += 1
        elif self.mode == "realtime":
            self._cmd = msg  # realtime: the latest command wins, whatever its tick
            self.commands += 1
        else:
            self.stale += 1

    def _restart_clock(self) -> None:
        self._epoch += 1
        self._tick0 = self.world.tick
        self._early.clear()
        self._tick_n = 0
        self._tick_mark = time.perf_counter()
        self._cmd = None
        self._last_cmd = None
        self._rt_start = time.perf_counter()
        self._rt_tick0 = self.world.tick
        self._rate_mark = (self.world.tick, time.perf_counter())
        self._next_frame_tick = self.world.tick

    # ---- queries --------------------------------------------------------------------------
    def _q_capture(self, _req: Request) -> dict:
        self.frames += 1
        return self.world.render()

    def _q_camera_config(self, req: Request) -> dict:
        self.camera_rate = float(req.payload["rate_hz"])
        self._next_frame_tick = self.world.tick
        return {"rate_hz": self.camera_rate}

    def _q_spawn(self, req: Request) -> dict:
        p = req.payload
        return self.world.spawn(p["object"], np.asarray(p["xy"], dtype=float), p["yaw_deg"],
                                shape=p.get("shape"))

    def _q_tutor_play(self, req: Request) -> None:
        p = req.payload
        demo = validate_demo(p["demo"], prefix="demo.")
        self.world.tutor.play(self.world, demo, p["object_id"], seed=p["seed"],
                              tremor_m=p["tremor_m"])
        self._play_req = req
        return None  # deferred: _finish_play answers when the demonstration has ended

    def _finish_play(self) -> None:
        req, self._play_req = self._play_req, None
        res, self.world.tutor.result = self.world.tutor.result, None
        if res["robot_contact"]:
            self.log.warning("the demonstrated object touched the robot (tracking error %.3f m):"
                             " move the arm out of the way first (demo.WATCH_ARM_Q)",
                             res["tracking_error_m"])
        req.reply(res)

    def _fail_play(self, why: str) -> None:
        if self._play_req is not None:
            req, self._play_req = self._play_req, None
            req.fail(Impossible(why, "demo"))

    def _q_tutor_stop(self, _req: Request) -> dict:
        stopped = self.world.tutor.stop(self.world)
        self._fail_play("stopped by sim/tutor/stop")
        return {"stopped": stopped}

    def _q_reset(self, req: Request) -> dict:
        self._fail_play("the scene was reset during the demonstration")
        seed = self.world.reset(req.payload.get("seed"))
        self._restart_clock()
        self._publish_state()
        return {"seed": seed}

    def _q_push(self, req: Request) -> dict:
        p = req.payload
        return self.world.push(p["force"], p["torque"], p["duration_s"])

    def _q_caregiver_config(self, req: Request) -> dict:
        p = req.payload
        cg = self.world.caregiver
        try:
            cfg = cg.cfg.with_(enabled=p["enabled"], gain=p.get("gain"),
                               delay_s=p.get("delay_s"), aim_noise_m=p.get("aim_noise_m"),
                               max_force_n=p.get("max_force_n"), seed=p.get("seed"))
        except ConfigError as exc:
            raise BadRequest(exc.message, exc.field) from exc
        cg.configure(cfg)
        return {"enabled": cfg.enabled, "gain": cfg.gain, "delay_s": cfg.delay_s,
                "aim_noise_m": cfg.aim_noise_m, "max_force_n": cfg.max_force_n,
                "seed": int(cfg.seed)}

    def _q_clock(self, req: Request) -> dict:
        p = req.payload
        if p.get("timeout_ms") is not None:
            self.timeout_s = float(p["timeout_ms"]) / 1000.0
        if p.get("mode") is not None and p["mode"] != self.mode:
            self.mode = p["mode"]
            self._restart_clock()
            self._publish_state()
        return {"mode": self.mode, "timeout_ms": self.timeout_s * 1000.0}
