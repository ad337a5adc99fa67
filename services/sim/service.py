"""The sim service: maps the sim key space onto a World and owns the clock.

Lockstep (default): publish sim/robot/state for tick t, then run queued queries until the
sim/robot/command for tick t arrives, apply it, step once. It never steps without that
command: a long wait is logged and counted, and past ``stall_limit_s`` the sim stalls and
time-bound requests fail naming force_control. When the command says the controller is
idle and nothing else acts (caregiver, tutor, push, a sim/clock step request), the sim
holds still: it publishes one ``held`` frame and waits for a request or a wake command, so
a request lands on a tick that does not depend on when it was sent, and a run is a
function of its seed. Realtime: one step per dt of wall time with the latest command.
Queries run between ticks on the main thread, so physics is single-threaded.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import os
import threading
import time
from typing import Any

import numpy as np
import zenoh

from services.common import robot_model as rm
from services.common.bus import alive_key
from services.common.codec import decode
from services.common.errors import (
    BadRequest,
    CodecError,
    ConfigError,
    Impossible,
    RequestError,
)
from services.common.service import Request, Service
from services.contracts.demo import validate_demo
from services.contracts.keys import sim as S
from services.sim.config import SimConfig
from services.sim.objects import catalog
from services.sim.tutor import Style
from services.sim.world import World

HOLD_POLL_S = 0.05  # held: how often a wake command is looked for (idle CPU vs wake latency)


class Inbox:
    """force_control's commands as zenoh's thread hands them over, read by the main thread
    without a callback of its own: it polls while it spins, and past the spin it sleeps until
    a command comes (woken at once, not at the next poll) or the poll period ends."""

    __slots__ = ("_q", "_ev")

    def __init__(self) -> None:
        # bounded: only force_control may publish here (the router's access list), and it
        # answers each state once; a flood past this drops the oldest
        self._q: collections.deque = collections.deque(maxlen=1024)
        self._ev = threading.Event()

    def put(self, sample: Any) -> None:
        self._q.append(sample)
        self._ev.set()

    def try_recv(self) -> Any:
        return self._q.popleft() if self._q else None

    def wait(self, timeout: float) -> bool:
        """Until a command is waiting, or ``timeout`` seconds; True if one is."""
        if self._q:
            return True
        self._ev.clear()
        if self._q:
            return True
        return self._ev.wait(timeout)


class SimService(Service):
    name = "sim"

    def __init__(self, bus_cfg: Any, data_dir: Any, config: SimConfig | None = None) -> None:
        super().__init__(bus_cfg, data_dir, config or SimConfig())
        cfg: SimConfig = self.config
        self.world: World | None = None
        self.mode = cfg.mode
        self.stall_limit_s = cfg.stall_limit_s
        self.camera_rate = cfg.camera_rate_hz
        self.uncommanded = 0  # lockstep steps taken without a command (latency 1's first)
        self.gaps = 0  # pipelined: answers never sent (a state the controller did not get)
        self.long_waits = 0
        self.stalled: dict | None = None
        self.held = False
        self.holds = 0
        self._was_pushing = False
        self.controller_up = False  # force_control holds its liveliness token
        self.heartbeats = 0
        self._steps: list[tuple[int, Request]] = []  # sim/clock step requests: (tick, req)
        self.stale = 0
        self.commands = 0
        self.frames = 0
        # where the sim's time goes (never reset: a run's stages are told apart by deltas)
        self.steps = 0  # physics steps taken, across scene resets
        self.idle_steps = 0  # of ``steps``: on a command that said the controller was idle
        self.held_frames = 0  # of ``frames``: rendered while held (the still scene)
        self.captures = 0  # of ``frames``: sim/camera/capture
        self.held_s = 0.0  # wall time spent held (the stack idle, or the orchestrator busy)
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
        self._push_pub = self.publisher("gt/caregiver", express=False)
        # every frame reaches perception (blocking, never dropped): its tracker's history,
        # and so the run, is then the seed's
        self._frame_pub = self.publisher("camera/range", express=False, block=True)
        # the command key lands in an inbox the main thread reads itself while it spins and
        # sleeps on past the spin (woken by zenoh's thread): that is the lockstep loop's latency
        self._cmd_key = self.bus.key("sim", "robot/command")
        self._cmd_sub = Inbox()
        self.declare(self.bus.session.declare_subscriber(self._cmd_key, self._cmd_sub.put),
                     "sim/robot/command")
        # with no controller up, no command can be in flight: requests are served while the
        # sim waits (a sim-only stack, or a controller of one's own not started yet)
        self._ctl_sub = self.declare(self.bus.session.liveliness().declare_subscriber(
            alive_key(self.bus_cfg.ns, "force_control"), self._on_controller, history=True))
        self.add_query("camera/capture", self._q_capture)
        self.add_query("camera/config", self._q_camera_config)
        self.add_query("scene/spawn", self._q_spawn)
        self.add_query("scene/reset", self._q_reset)
        self.add_query("scene/catalog", lambda _r: {"objects": catalog()})
        self.add_query("gt/objects", self._q_gt_objects)
        self.add_query("gt/labels", lambda _r: self.world.labels())
        self.add_query("caregiver/push", self._q_push)
        self.add_query("caregiver/config", self._q_caregiver_config)
        self.add_query("caregiver/state", lambda _r: self.world.caregiver.state())
        self.add_query("gt/lifted", lambda r: self.world.lifted(r.payload.get("id")))
        self.add_query("hand/led", self._q_led)
        self.add_query("clock", self._q_clock)
        self.add_query("tutor/play", self._q_tutor_play)
        self.add_query("tutor/state", lambda _r: self.world.tutor.state(self.world.t))
        self.add_query("tutor/stop", self._q_tutor_stop)

    def teardown(self) -> None:
        self._fail_play("the sim is shutting down")
        for _, r in self._steps:
            r.fail(Impossible("the sim is shutting down", "steps"))
        self._steps = []
        if self.world is not None:
            self.world.close()
            self.world = None

    def state(self) -> dict:
        w = self.world
        return {
            "tick": w.tick, "t": w.t, "seed": w.seed, "mode": self.mode,
            "stall_limit_s": self.stall_limit_s, "uncommanded_steps": self.uncommanded,
            "pipeline_gaps": self.gaps,
            "controller_up": self.controller_up,
            "long_waits": self.long_waits, "stalled": self.stalled, "held": self.held,
            "holds": self.holds, "hold_when_idle": self.config.hold_when_idle,
            "heartbeats": self.heartbeats, "acting": w.acting,
            "pending_steps": len(self._steps),
            "stale_commands": self.stale, "commands": self.commands,
            "steps_per_s": self.steps_per_s, "camera_rate_hz": self.camera_rate,
            "frames": self.frames, "held_frames": self.held_frames,
            "captures": self.captures, "steps": self.steps, "idle_steps": self.idle_steps,
            "held_s": self.held_s,
            "pushing": w.pushing, "led": w.led_on,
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
        """Wait for the command of this tick (never step without it); then, with the command
        known, either hold (all idle) or answer what was asked and step."""
        epoch = self._epoch
        self._expected = self.world.tick - self.latency
        if self._expected < self._tick0:
            # nothing can answer yet (latency 1, first tick)
            self._advance(self._last_cmd, commanded=False)
            return
        self._cmd = self._early.pop(self._expected, None)
        if self._cmd is None and not self._wait_command(epoch):
            return
        # pipelined: no command, but a newer state's answer came first, so this one's was
        # never sent (force_control answers every state it gets, in order: it missed this
        # one, e.g. published before it subscribed). Step once on the last command, as on
        # the first tick; the next tick's answer is the newer one, and the pipeline is full.
        gap = self._cmd is None
        self.gaps += gap
        if not gap and self._may_hold(self._cmd):
            if not self._hold(epoch):
                return
        else:
            # requests are served only once this tick's command is known, so one that came
            # while the command was in flight is served exactly as one that came after it
            self.step(0.0)
            if self._interrupted(epoch):
                return
            self._answer_steps()
        self._advance(self._last_cmd if gap else self._cmd, commanded=not gap)

    def _interrupted(self, epoch: int) -> bool:
        return self.stopping or epoch != self._epoch or self.mode != "lockstep"

    def _wait_command(self, epoch: int) -> bool:
        """Spin briefly (the usual case), then sleep; False if stopped. Requests wait for the
        command, however long, until the sim stalls (a stalled sim answers again)."""
        cfg = self.config
        t0 = time.perf_counter()
        spin_until = t0 + cfg.spin_us * 1e-6
        slow_after = t0 + 0.05  # then poll every 2 ms: a long wait costs no CPU
        beat = t0 + cfg.heartbeat_s
        warned = False
        while True:
            self._drain_commands()
            if self._cmd is not None or self._early:
                break
            now = time.perf_counter()
            if now < spin_until:
                os.sched_yield()
                continue
            # waiting for the controller is the loop turning, not a hang: the watchdog
            # (health) must not restart a sim whose force_control is slow
            self._loop_seen = time.monotonic()
            waited = now - t0
            if waited >= cfg.stall_warn_s:
                if not warned:
                    warned = True
                    self.long_waits += 1
                    self.log.warning("waiting %.1f s for force_control's sim/robot/command "
                                     "for tick %d (the sim never steps without it)%s", waited,
                                     self._expected,
                                     "" if self.controller_up else "; no force_control is up")
                if waited >= self.stall_limit_s and self.stalled is None:
                    self._stall(waited)
            if waited >= self.stall_limit_s or (not self.controller_up and now >= slow_after):
                # stalled, or no controller up: requests are served (time-bound ones fail
                # naming force_control once stalled); before that they wait, so that one
                # served during a long wait is served as any other, once the command is known
                self.step(0.0)
                if self._interrupted(epoch):
                    return False
            if now >= beat:  # a restarted or late controller gets the state again
                self._publish_state()
                self.heartbeats += 1
                beat = now + cfg.heartbeat_s
            self._cmd_sub.wait(cfg.poll_us * 1e-6 if now < slow_after else 0.002)
            if self.stopping:
                return False
        if self.stalled is not None:
            self.log.warning("force_control answers again (tick %d)", self._expected)
            self.stalled = None
        self.wait_s += time.perf_counter() - t0
        return True

    def _on_controller(self, sample: zenoh.Sample) -> None:
        self.controller_up = sample.kind == zenoh.SampleKind.PUT

    def _may_hold(self, cmd: dict) -> bool:
        return (self.config.hold_when_idle and cmd.get("idle") is True
                and not self.world.acting and not self._steps_pending())

    def _steps_pending(self) -> bool:
        tick = self.world.tick
        return any(target > tick for target, _ in self._steps)

    def _hold(self, epoch: int) -> bool:
        """Hold still until woken: a controller that has work, something acting, a step
        request. True to step on with ``self._cmd``; False after a reset, mode change, stop."""
        cfg = self.config
        w = self.world
        self.held = True
        self.holds += 1
        self._early.clear()
        if self.camera_rate > 0.0:
            self._publish_frame(held=True)
        self._answer_steps()  # after the held frame: the caller's next look sees this tick
        t_held = time.perf_counter()
        beat = t_held + cfg.heartbeat_s
        wait = 0.0  # requests first: one that came with the command is served held, too
        try:
            while True:
                self.step(wait)
                wait = HOLD_POLL_S
                if self._interrupted(epoch):
                    return False
                if w.acting or self._steps_pending():
                    break
                wake = self._drain_wake()
                if wake is not None:
                    self._cmd = wake
                    self.commands += 1
                    break
                now = time.perf_counter()
                if now >= beat:
                    self._publish_state()
                    self.heartbeats += 1
                    beat = now + cfg.heartbeat_s
        finally:
            self.held = False
            self.held_s += time.perf_counter() - t_held
        self._next_frame_tick = w.tick  # the first step after waking is seen moving
        return True

    def _drain_wake(self) -> dict | None:
        """A command for the held tick that is not idle; idle echoes are ignored."""
        sub = self._cmd_sub
        wake = None
        while True:
            sample = sub.try_recv()
            if sample is None:
                return wake
            msg = self._parse_command(sample.payload.to_bytes())
            if msg is None:
                continue
            if self._expected <= msg["tick"] <= self.world.tick:
                if not msg.get("idle") and wake is None:
                    wake = msg
            else:
                self.stale += 1

    def _answer_steps(self) -> None:
        if not self._steps:
            return
        w = self.world
        due = [r for target, r in self._steps if target <= w.tick]
        if due:
            self._steps = [(target, r) for target, r in self._steps if target > w.tick]
            for r in due:
                r.reply(self._clock_reply())

    def _stall_message(self) -> str:
        tick = self.stalled["tick"] if self.stalled else self._expected
        return (f"force_control stopped answering: no sim/robot/command for tick {tick} in "
                f"{self.stall_limit_s:g} s (lockstep never steps without one)")

    def _stall(self, waited: float) -> None:
        self.stalled = {"service": "force_control", "tick": self._expected,
                        "waited_s": round(waited, 3)}
        msg = self._stall_message()
        self.log.error(msg)
        self._fail_play(msg)
        steps, self._steps = self._steps, []
        for _, r in steps:
            r.fail(Impossible(msg, "force_control"))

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

    def _advance(self, cmd: dict | None, commanded: bool = True) -> None:
        w = self.world
        self.steps += 1
        if not commanded or (cmd is None and self.mode == "lockstep"):
            self.uncommanded += 1
        if cmd is not None:
            w.step(cmd["q"], cmd.get("hand_max_force"))
            self._last_cmd = cmd
            if cmd.get("idle") is True:
                self.idle_steps += 1
        else:
            w.step()
        self._cmd = None
        if self.mode != "lockstep" and self._steps:
            self._answer_steps()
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
        cg = self.world.caregiver
        if cg.pushing or self._was_pushing:  # ground truth for reports: the human's push
            self._was_pushing = cg.pushing
            if self.world.tick % 4 == 0 or not cg.pushing:
                self._push_pub.put({"tick": self.world.tick, "t": self.world.t,
                                    "force": cg.last_force, "torque": cg.last_torque})

    def _publish_frame(self, held: bool = False) -> None:
        frame = self.world.render()
        if self.mode == "lockstep" and self.config.hold_when_idle:
            frame["held"] = held  # perception answers a fresh look from a held frame
        self._frame_pub.put(frame)
        self.frames += 1
        self.held_frames += held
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
        self.captures += 1
        return self.world.render()

    def _q_gt_objects(self, req: Request) -> dict:
        """Poses, and true visibility when asked (evaluation, the simulated humans): never
        the robot's. Visibility renders once per object, so only the evaluation pays it."""
        poses = self.world.object_poses()
        if not req.payload.get("visibility"):
            return {"objects": poses}
        seen = self.world.visibility()
        return {"objects": [{**o, **seen[o["id"]]} for o in poses]}

    def _q_camera_config(self, req: Request) -> dict:
        self.camera_rate = float(req.payload["rate_hz"])
        self._next_frame_tick = self.world.tick
        self._refresh_held()
        return {"rate_hz": self.camera_rate}

    def _q_led(self, req: Request) -> dict:
        on = self.world.set_led(req.payload["on"])
        self._refresh_held()
        return {"on": on}

    def _q_spawn(self, req: Request) -> dict:
        p = req.payload
        out = self.world.spawn(p["object"], np.asarray(p["xy"], dtype=float), p["yaw_deg"],
                               shape=p.get("shape"))
        self._refresh_held()
        return out

    def _q_tutor_play(self, req: Request) -> None:
        p = req.payload
        if self.stalled is not None:
            raise Impossible(self._stall_message(), "force_control")
        demo = validate_demo(p["demo"], prefix="demo.")
        cfg = self.world.cfg
        # a human by default (the sim's tutor_* settings); ideal: steady, the demo's timing
        style = dataclasses.replace(Style() if p["ideal"] else Style.natural(cfg),
                                    hand=p["tutor_hand"])
        self.world.tutor.play(self.world, demo, p["object_id"], seed=p["seed"],
                              tremor_m=p["tremor_m"], style=style)
        self._play_req = req
        return None  # deferred: _finish_play answers when the demonstration has ended

    def _finish_play(self) -> None:
        req, self._play_req = self._play_req, None
        res, self.world.tutor.result = self.world.tutor.result, None
        if res["robot_contact"]:
            self.log.warning("the demonstrated object touched the robot (tracking error %.3f m):"
                             " move the arm out of the way first (scene.WATCH_ARM_Q)",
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
        steps, self._steps = self._steps, []
        for _, r in steps:
            r.fail(Impossible("the scene was reset while time was passing", "steps"))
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

    def _clock_reply(self) -> dict:
        w = self.world
        return {"mode": self.mode, "stall_limit_s": self.stall_limit_s, "tick": w.tick,
                "t": w.t, "held": self.held}

    def _q_clock(self, req: Request) -> dict | None:
        p = req.payload
        if p.get("stall_limit_s") is not None:
            self.stall_limit_s = max(float(p["stall_limit_s"]), self.config.stall_warn_s)
        if p.get("mode") is not None and p["mode"] != self.mode:
            self.mode = p["mode"]
            self._restart_clock()
            self._publish_state()
        n = p.get("steps")
        if p.get("step_s") is not None:
            n = max(n or 0, int(round(float(p["step_s"]) / self.config.dt)))
        if not n:
            return self._clock_reply()
        if self.stalled is not None:
            raise Impossible(self._stall_message(), "force_control")
        self._steps.append((self.world.tick + int(n), req))
        return None  # deferred: answered once the ticks have passed (after the held frame)

    def _refresh_held(self) -> None:
        """The scene changed while held: a new held frame before the reply, so a look that
        follows the reply sees the change."""
        if self.held and self.camera_rate > 0.0:
            self._publish_frame(held=True)
