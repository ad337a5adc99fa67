"""force_control service: the Controller on the bus, in lockstep with the sim.

Every ``sim/robot/state`` (tick t) is answered at once with ``sim/robot/command`` for tick
t; that is the control-loop hot path, so it does no logging, no schema walk and reuses its
buffers. Motion queries start an activity and are answered (deferred) when it finishes,
fails or is cancelled. The compensation model persists in the data dir.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from services.common.errors import BadRequest, ConfigError, NotReady, RequestError
from services.common.service import Request, Service, main_for
from services.common.store import KVStore
from services.contracts.keys import EMPTY
from services.contracts.keys import force_control as S
from services.force_control.activity import ActivityKind
from services.force_control.admittance import AdmittanceParams
from services.force_control.compensation import CompensationModel
from services.force_control.config import ForceControlConfig
from services.force_control.controller import Controller
from services.force_control.kinematics import Kinematics, RobotSpec, retarget

STORE_KEY = "compensation/model"

# motion queries: key path -> (activity, input schema)
MOTIONS: dict[str, tuple[ActivityKind, Any]] = {
    "move_joints": (ActivityKind.MOVE_JOINTS, S.MOVE_JOINTS),
    "move_to": (ActivityKind.MOVE_TO, S.MOVE_TO),
    "hand": (ActivityKind.HAND, S.HAND),
    "reach_grasp_lift": (ActivityKind.REACH_GRASP_LIFT, S.REACH_GRASP_LIFT),
    "replay": (ActivityKind.REPLAY, S.REPLAY),
    "release": (ActivityKind.RELEASE, EMPTY),
    "compensation/calibrate": (ActivityKind.CALIBRATE, S.CALIBRATE),
    "behavior": (ActivityKind.BEHAVIOR, S.BEHAVIOR),
}


class TickStats:
    """Ticks per second (wall) and compute time per tick, over ~1 s windows."""

    __slots__ = ("n", "sum_s", "max_s", "w_start", "w_n", "rate", "mean_us", "max_us", "total")

    def __init__(self) -> None:
        self.n = 0
        self.sum_s = 0.0
        self.max_s = 0.0
        self.w_start = time.perf_counter()
        self.w_n = 0
        self.rate = 0.0
        self.mean_us = 0.0
        self.max_us = 0.0
        self.total = 0

    def add(self, t0: float, t1: float) -> None:
        d = t1 - t0
        self.n += 1
        self.total += 1
        self.sum_s += d
        if d > self.max_s:
            self.max_s = d
        if t1 - self.w_start >= 1.0:
            self.rate = self.n / (t1 - self.w_start)
            self.mean_us = self.sum_s / self.n * 1e6
            self.max_us = self.max_s * 1e6
            self.n = 0
            self.sum_s = 0.0
            self.max_s = 0.0
            self.w_start = t1

    def summary(self) -> dict:
        return {"ticks": self.total, "ticks_per_s": self.rate,
                "compute_us_mean": self.mean_us, "compute_us_max": self.max_us}


class ForceControlService(Service):
    name = "force_control"

    def setup(self) -> None:
        cfg: ForceControlConfig = self.config or ForceControlConfig()
        self.cfg = cfg
        self.spec = RobotSpec.from_robot_model()
        self.kin = Kinematics(self.spec)
        self.ctl = Controller(self.kin, cfg)
        self.n = self.kin.n
        self.store = KVStore(self.data_dir / "force_control.sqlite")
        saved = self.store.get(STORE_KEY)
        if saved is not None:
            try:
                self.ctl.set_compensation(CompensationModel.from_dict(saved))
            except (KeyError, ValueError, TypeError) as exc:
                self.log.warning("ignoring the stored compensation model: %s", exc)
        self.stats = TickStats()
        self.bad_states = 0
        self.last_state_wall = 0.0
        self._cmd = {"tick": 0, "q": None, "idle": True}
        self._last_state: tuple[int, float] | None = None
        self.cmd_pub = self.publisher("robot/command", service="sim", express=True)
        # every state is answered, in order: with pipelined lockstep two can be in flight
        self.add_subscription("sim", "robot/state", self._on_state, hot=True)
        for path, (kind, _schema) in MOTIONS.items():
            self.add_query(path, self._motion_handler(kind))
        self.add_query("admittance", self._q_admittance)
        self.add_query("fk", self._q_fk)
        self.add_query("retarget", self._q_retarget)
        self.add_query("cancel", self._q_cancel)

    def teardown(self) -> None:
        kin = getattr(self, "kin", None)
        if kin is not None:
            kin.close()
        store = getattr(self, "store", None)
        if store is not None:
            store.close()

    # ---------------------------------------------------------------- hot path
    def _on_state(self, msg: Any) -> None:
        t0 = time.perf_counter()
        if not self._valid_state(msg):
            self.bad_states += 1
            return
        key = (msg["tick"], float(msg["t"]))
        if key == self._last_state and self._cmd["q"] is not None:
            # the sim republished a state it holds or waits on: the same command again (a
            # repeated tick must not advance the controller), awake if work came meanwhile
            self._cmd["idle"] = self.ctl.quiescent()
            self.cmd_pub.put(self._cmd)
            self.last_state_wall = time.monotonic()
            return
        try:
            q = self.ctl.tick(msg)
        except Exception:  # noqa: BLE001 - a bad tick must not stop the loop; logged once
            self.bad_states += 1
            if self.bad_states < 5:
                self.log.exception("controller tick failed")
            return
        cmd = self._cmd
        cmd["tick"] = msg["tick"]
        cmd["q"] = q
        cmd["idle"] = self.ctl.quiescent()
        self.cmd_pub.put(cmd)
        self._last_state = key
        self.last_state_wall = time.monotonic()
        self.stats.add(t0, time.perf_counter())

    def _valid_state(self, msg: Any) -> bool:
        """Cheap structural check (no schema walk on the hot path)."""
        if not isinstance(msg, dict):
            return False
        q, w, tick, t = msg.get("q"), msg.get("wrench"), msg.get("tick"), msg.get("t")
        if not isinstance(tick, int) or isinstance(tick, bool) or not isinstance(t, (int, float)):
            return False
        if not isinstance(q, np.ndarray) or q.shape != (self.n,) or q.dtype.kind != "f":
            return False
        if not isinstance(w, np.ndarray) or w.shape != (6,) or w.dtype.kind != "f":
            return False
        return bool(np.isfinite(q).all() and np.isfinite(w).all() and math.isfinite(t))

    # ---------------------------------------------------------------- queries
    def _require_sim(self) -> None:
        if time.monotonic() - self.last_state_wall > 2.0:
            raise NotReady("no sim/robot/state received in the last 2 s (is the sim running?)")

    def _motion_handler(self, kind: ActivityKind):
        def handler(req: Request) -> None:
            self._require_sim()

            def done(result: dict | None, err: RequestError | None) -> None:
                if err is not None:
                    req.fail(err)
                    return
                if kind is ActivityKind.CALIBRATE and self.ctl.compensation is not None:
                    self.store.put(STORE_KEY, self.ctl.compensation.to_dict())
                req.reply(result)

            try:
                self.ctl.start(kind, req.payload, done)
            except ValueError as exc:
                raise BadRequest(str(exc)) from exc
            self._wake()
            return None

        return handler

    def _wake(self) -> None:
        """The sim may hold still on our last (idle) command: send it again, awake."""
        cmd = self._cmd
        if cmd["q"] is not None and cmd["idle"] and not self.ctl.quiescent():
            cmd["idle"] = False
            self.cmd_pub.put(cmd)

    def _q_admittance(self, req: Request) -> dict:
        p = req.payload
        adm = self.ctl.admittance
        cur = adm.params
        try:
            params = AdmittanceParams(
                k_f=cur.k_f if p.get("k_f") is None else p["k_f"],
                k_m=cur.k_m if p.get("k_m") is None else p["k_m"],
                deadband_n=cur.deadband_n if p.get("deadband_n") is None else p["deadband_n"],
                deadband_nm=cur.deadband_nm if p.get("deadband_nm") is None else p["deadband_nm"],
                smoothing=cur.smoothing if p.get("smoothing") is None else p["smoothing"],
                max_speed=cur.max_speed, max_rot_speed=cur.max_rot_speed)
        except ConfigError as exc:
            raise BadRequest(exc.message, exc.field) from exc
        if p["enabled"] and not adm.enabled:
            adm.reset_filter()
            self.ctl.retare()
        adm.params = params
        adm.enabled = bool(p["enabled"])
        self._wake()  # a compliant robot must feel pushes: the sim steps while it is
        return {"enabled": adm.enabled, "k_f": params.k_f, "k_m": params.k_m,
                "deadband_n": params.deadband_n, "deadband_nm": params.deadband_nm,
                "smoothing": params.smoothing,
                "compensation": "model" if self.ctl.compensation is not None else "tare"}

    def _q_fk(self, req: Request) -> dict:
        q = req.payload.get("q")
        if q is None:
            if self.ctl.tick_no < 0:
                raise NotReady("no joint state yet; pass q", "q")
            q = self.ctl.q
        out = self.kin.fk(np.asarray(q, dtype=np.float64))
        out.pop("palm_rotation")
        return out

    def _q_retarget(self, req: Request) -> dict:
        p = req.payload
        try:
            given = np.asarray(p["trajectory"], dtype=np.float64)
            traj, err_m, err_rad = retarget(
                self.ctl.ik, given, float(p["yaw_rad"] or 0.0),
                np.asarray(p["pivot"], dtype=float), rotation=p.get("rotation"),
                translation=p.get("translation"), start_near=p.get("start_near"),
                start_within_m=float(p.get("start_within_m") or 0.12))
        except ValueError as exc:
            raise BadRequest(str(exc), "rotation") from exc
        # the controller's own kinematics model was used for planning: restore its state
        self.ctl._R_q = None
        return {"trajectory": traj, "max_error_m": err_m, "max_error_rad": err_rad,
                "dropped": len(given) - len(traj)}

    def _q_cancel(self, _req: Request) -> dict:
        return {"cancelled": self.ctl.cancel()}

    def state(self) -> dict:
        out = self.ctl.status()
        out["loop"] = self.stats.summary()
        out["bad_states"] = self.bad_states
        out["resyncs"] = self.ctl.resyncs
        return out


def main(argv: list[str] | None = None) -> int:
    return main_for(ForceControlService, ForceControlConfig, argv)
