"""imitation service: records demonstrations from perception, finds their pauses, plans.

While observing, every perception/objects frame is kept (time, and per tracked object its
centre, extent and visibility). On stop the moved object's track (the object that travelled
furthest) is segmented by its pauses and the demo is stored in SQLite. Plans use the effect
model the affordance service learned, fetched over the bus and cached by version; the fetch
has a timeout, so a missing affordance service never blocks this one's main thread for long.

The robot's world model while it imitates (``world_model.World``: state rows, association,
occlusion, "held") lives here too, behind imitation/world/*: it starts from what this service
observed (the moved object's start, the scene at the observation's start) and is one bus
round trip per look, small beside a behaviour's seconds; the orchestrator only sequences.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from services.common.errors import (
    BadRequest,
    BusTimeout,
    Impossible,
    NotReady,
    RemoteError,
    RequestError,
)
from services.common.service import Request, Service
from services.common.store import KVStore
from services.contracts.scene import WORKSPACE_BOX
from services.contracts.state import check_state
from services.imitation import pauses as P
from services.imitation.config import ImitationConfig
from services.imitation.planner import PlannerParams, plan
from services.imitation.world_model import ASSOCIATE_M, World, observed_scene
from services.models.effects import EffectModel

EXPLORE = "scaffold run explore"


def _track_arrays(frames: list[tuple[float, list[tuple[int, np.ndarray, np.ndarray, bool]]]]
                  ) -> tuple[np.ndarray, list[dict]]:
    """Frame list -> (t f64[N], per object {object_id, position, extent, visible})."""
    t = np.array([f[0] for f in frames], dtype=np.float64)
    ids = sorted({o[0] for f in frames for o in f[1]})
    col = {i: k for k, i in enumerate(ids)}
    n, m = len(frames), len(ids)
    pos = np.full((m, n, 3), np.nan)
    ext = np.full((m, n, 3), np.nan)
    vis = np.zeros((m, n), dtype=bool)
    for j, (_, objs) in enumerate(frames):  # per frame (the objects: a handful)
        for oid, c, e, v in objs:
            k = col[oid]
            pos[k, j], ext[k, j], vis[k, j] = c, e, v
    tracks = []
    for k, oid in enumerate(ids):
        have = np.isfinite(pos[k, :, 0])
        first = int(np.argmax(have))
        idx = np.where(have, np.arange(n), first)
        idx = np.maximum.accumulate(idx)  # unseen frames keep the last known values
        tracks.append({"object_id": int(oid), "position": pos[k, idx], "extent": ext[k, idx],
                       "visible": vis[k] & have})
    return t, tracks


STITCH_SPEED_MPS = 1.0  # faster than a tutor carries an object: bounds a re-identification
STITCH_SLACK_M = 0.05


def _stitch(t: np.ndarray, tracks: list[dict]) -> list[dict]:
    """Join tracks of one object that perception gave new ids (lost a few frames, re-found).

    A track that first shows after another was last seen, near where it was last seen
    (within STITCH_SLACK_M + STITCH_SPEED_MPS x the gap), continues it.
    """
    spans = []
    for tr in tracks:
        seen = np.flatnonzero(tr["visible"])
        if len(seen):
            spans.append((int(seen[0]), int(seen[-1]), tr))
    spans.sort(key=lambda s: s[0])
    chains: list[list] = []  # [first, last, track]
    for first, last, tr in spans:  # per track: a handful
        best, best_d = None, np.inf
        for ch in chains:
            if ch[1] >= first:
                continue
            gap = t[first] - t[ch[1]]
            d = float(np.linalg.norm(tr["position"][first] - ch[2]["position"][ch[1]]))
            if d <= STITCH_SLACK_M + STITCH_SPEED_MPS * gap and d < best_d:
                best, best_d = ch, d
        if best is None:
            chains.append([first, last, {k: (v.copy() if isinstance(v, np.ndarray) else v)
                                         for k, v in tr.items()}])
            continue
        dst = best[2]
        take = np.arange(len(t)) >= first  # from its first sighting on, the new id speaks
        for k in ("position", "extent"):
            dst[k][take] = tr[k][take]
        dst["visible"] = np.where(take, tr["visible"], dst["visible"])
        dst.setdefault("merged_ids", []).append(tr["object_id"])
        best[1] = last
    return [c[2] for c in chains]


def _travel(track: dict) -> float:
    """How far an object went from where it started (visible frames, robust to noise)."""
    p = track["position"][track["visible"]]
    if len(p) < 3:
        return 0.0
    start = np.median(p[: max(3, len(p) // 20)], axis=0)
    return float(np.percentile(np.linalg.norm(p - start, axis=1), 90))


_BOX = np.asarray(WORKSPACE_BOX, dtype=np.float64)
MAX_EXTENT_M = 2.0


def frame_ok(t: float, centers: np.ndarray, extents: np.ndarray) -> bool:
    """A frame a demonstration may keep: finite time, every object's centre in the workspace
    box and its extent in [0, MAX_EXTENT_M] (what goes into the stored demo)."""
    return bool(np.isfinite(t) and np.isfinite(centers).all() and np.isfinite(extents).all()
                and ((centers >= _BOX[:, 0]) & (centers <= _BOX[:, 1])).all()
                and ((extents >= 0.0) & (extents <= MAX_EXTENT_M)).all())


STOP_WAIT_S = 30.0  # observe/stop with t_end: how long to wait for perception to catch up


class ImitationService(Service):
    name = "imitation"
    config: ImitationConfig

    def setup(self) -> None:
        # the demonstrations: each observe/stop's record is synced before its reply
        self.store = KVStore(self.data_dir / "imitation.sqlite", durable=True)
        self.frames_seen = 0
        self.frames_bad = 0
        self.recording: dict | None = None
        self.model: EffectModel | None = None
        self.model_version = 0
        self.last_plan: dict | None = None
        # every frame, not only the latest: a demonstration is recorded at the camera rate
        self.add_subscription("perception", "objects", self._on_objects)
        self.add_query("observe/start", self._q_observe_start)
        self.add_query("observe/stop", self._q_observe_stop)
        self._stop_wait: tuple[Request, float] | None = None  # (request, wall deadline)
        self.add_query("segment", self._q_segment)
        self.add_query("demos", self._q_demos)
        self.add_query("demo/get", self._q_demo_get)
        self.add_query("plan", self._q_plan)
        self.world: World | None = None
        self.add_query("world/reset", self._q_world_reset)
        self.add_query("world/update", self._q_world_update)
        self.add_query("world/goals", self._q_world_goals)

    # ---- recording ------------------------------------------------------------------------
    def _params(self, p: dict | None = None) -> P.PauseParams:
        c = self.config
        base = P.PauseParams(c.pause_speed_mps, c.pause_min_s, c.smooth_s, c.n_candidates,
                             exit_speed_mps=c.pause_exit_speed_mps,
                             merge_gap_s=c.pause_merge_gap_s, merge_m=c.pause_merge_m)
        if p:
            over = {k: p[k] for k in ("pause_speed_mps", "pause_min_s", "smooth_s", "seed")
                    if p.get(k) is not None}
            base = replace(base, **over)
        return base

    def _on_objects(self, msg: dict) -> None:
        self.frames_seen += 1
        rec = self.recording
        if rec is None:
            return
        try:
            t = float(msg["t"])
            objs = [(int(o["id"]), np.asarray(o["center"], dtype=np.float64).reshape(3),
                     np.asarray(o["extent"], dtype=np.float64).reshape(3), bool(o["visible"]))
                    for o in msg["objects"]]
        except (KeyError, TypeError, ValueError):  # a malformed frame: drop, count
            self.frames_bad += 1
            return
        if not frame_ok(t, np.array([o[1] for o in objs]).reshape(-1, 3),
                        np.array([o[2] for o in objs]).reshape(-1, 3)):
            self.frames_bad += 1  # NaN or out of the workspace: never into a stored demo
            return
        if rec["frames"] and t <= rec["frames"][-1][0]:
            return  # a repeated or older frame
        if rec["frames"] and t - rec["frames"][0][0] > self.config.max_record_s:
            rec["truncated"] = True
            return
        rec["frames"].append((t, objs))
        if self._stop_wait is not None and t >= rec.get("t_end", np.inf):
            req, self._stop_wait = self._stop_wait[0], None
            self._answer_stop(req)

    def loop(self) -> None:
        while not self.stopping:
            self.step(0.1)
            if self._stop_wait is not None and time.monotonic() > self._stop_wait[1]:
                req, self._stop_wait = self._stop_wait[0], None
                self.log.warning("observe/stop: no frame as late as t_end arrived in %g s; "
                                 "stopping with what was recorded", STOP_WAIT_S)
                self._answer_stop(req)

    def _answer_stop(self, req: Request) -> None:
        try:
            req.reply(self._finish_stop())
        except RequestError as exc:
            req.fail(exc)

    def _q_observe_start(self, req: Request) -> dict:
        name = req.payload["name"] or time.strftime("demo-%Y%m%d-%H%M%S")
        self.recording = {"name": name, "frames": [], "started": time.time(),
                          "truncated": False}
        return {"recording": True, "name": name}

    def _q_observe_stop(self, req: Request) -> dict | None:
        """Stop now, or (t_end given) once a frame that late arrived: perception may still be
        working through the frames of the demonstration's last moments."""
        rec = self.recording
        if rec is None or self._stop_wait is not None:
            raise NotReady("not recording: call imitation/observe/start first", "recording")
        p = req.payload
        if p.get("t_start") is not None:
            rec["t_start"] = float(p["t_start"])
        if p.get("t_end") is not None:
            rec["t_end"] = float(p["t_end"])
            if not rec["frames"] or rec["frames"][-1][0] < rec["t_end"]:
                self._stop_wait = (req, time.monotonic() + STOP_WAIT_S)
                return None
        return self._finish_stop()

    def _finish_stop(self) -> dict:
        rec = self.recording
        self.recording = None
        lo, hi = rec.get("t_start", -np.inf), rec.get("t_end", np.inf)
        # after t_start only: the held frame at t_start itself may reach us before or after
        # observe/start (it was rendered before the tutor began), so it is never kept
        frames = [f for f in rec["frames"] if lo < f[0] <= hi]
        if len(frames) < 2:
            raise Impossible(f"only {len(frames)} perception frame(s) arrived while observing"
                             " (is perception running and the camera on?)", "frames")
        t, tracks = _track_arrays(frames)
        tracks = _stitch(t, tracks)
        if not tracks:
            raise Impossible("perception saw no object while observing", "frames")
        moved = max(tracks, key=_travel)
        seg = P.segment(t, moved["position"], moved["visible"], self._params())
        demo_id = int(self.store.get("meta/next_demo_id", 1))
        duration = float(t[-1] - t[0])
        record = {"demo_id": demo_id, "name": rec["name"], "created": time.time(),
                  "n_frames": len(t), "rate_hz": (len(t) - 1) / duration if duration else 0.0,
                  "duration_s": duration, "object_id": moved["object_id"],
                  "truncated": rec["truncated"], "t": t, "tracks": tracks,
                  "scene": observed_scene(t, tracks, moved["object_id"]), **seg}
        self.store.put(f"demo/{demo_id:06d}", record)  # committed before the reply
        self.store.put(f"summary/{demo_id:06d}", {
            "demo_id": demo_id, "name": rec["name"], "n_frames": len(t),
            "n_subgoals": len(seg["subgoals"]), "duration_s": duration})
        self.store.put("meta/next_demo_id", demo_id + 1)
        return {k: v for k, v in record.items() if k not in ("t", "tracks", "created")}

    def _q_segment(self, req: Request) -> dict:
        p = req.payload
        return P.segment(p["t"], p["position"], p["visible"], self._params(p))

    def _q_demos(self, _req: Request) -> dict:
        have = set(self.store.keys("summary/"))
        out = []
        for key in self.store.keys("demo/"):  # a demo killed before its summary: read it
            summary = f"summary/{key[len('demo/'):]}"
            d = self.store.get(summary if summary in have else key)
            out.append({"demo_id": d["demo_id"], "name": d["name"], "n_frames": d["n_frames"],
                        "n_subgoals": d.get("n_subgoals", len(d.get("subgoals", []))),
                        "duration_s": d["duration_s"]})
        return {"demos": out}

    def _q_demo_get(self, req: Request) -> dict:
        d = self.store.get(f"demo/{req.payload['demo_id']:06d}")
        if d is None:
            raise Impossible(f"no demonstration {req.payload['demo_id']}", "demo_id")
        return d

    # ---- planning -------------------------------------------------------------------------
    def _fetch_model(self) -> EffectModel:
        ask = {"version": self.model_version} if self.model is not None else {}
        try:
            rep = self.bus.request("affordance", "effect/model", ask,
                                   timeout=self.config.model_timeout_s)
        except RemoteError as exc:
            if exc.code == "not_ready":
                raise NotReady(f"no effect model yet: run {EXPLORE}", "model") from exc
            raise Impossible(f"affordance/effect/model failed: {exc}", "model") from exc
        except BusTimeout as exc:
            if self.model is not None:
                self.log.warning("affordance silent; planning with cached model v%d",
                                 self.model_version)
                return self.model
            raise NotReady(f"affordance/effect/model did not answer in"
                           f" {self.config.model_timeout_s:g} s: start the stack, then run"
                           f" {EXPLORE}", "model") from exc
        if not rep.get("unchanged") or self.model is None:
            self.model = EffectModel.from_dict(rep["model"])
            self.model_version = int(rep["version"])
        return self.model

    def _q_plan(self, req: Request) -> dict:
        p = req.payload
        state = check_state(p["state"], "state")
        goals = [check_state(g, f"goals[{i}]") for i, g in enumerate(p["goals"])]
        cands = [check_state(c, f"candidates[{i}]") for i, c in enumerate(p["candidates"] or [])]
        if p["candidates"] is not None and p["mode"] != "imitation":
            raise BadRequest("candidates only make sense in imitation mode", "candidates")
        model = self._fetch_model()
        c = self.config
        params = PlannerParams(n_samples=c.n_samples, beam=c.beam, seed=p["seed"],
                               max_depth=p["max_depth"] or c.max_depth,
                               **({"tol_m": float(p["tol_m"])} if p["tol_m"] else {}))
        out = plan(model, state, goals, p["mode"], cands or None, params)
        out["model_version"] = self.model_version
        self.last_plan = {"mode": p["mode"], "feasible": out["feasible"],
                          "plan_time_s": out["plan_time_s"], "n_goals": len(goals),
                          "behaviors": [s["behavior"] for s in out["plan"]],
                          "params_cm": [s["params_cm"] for s in out["plan"]],
                          "fallback": out.get("fallback"), "model_version": self.model_version}
        return out

    # ---- the world model ------------------------------------------------------------------
    def _q_world_reset(self, req: Request) -> dict:
        p = req.payload
        world = World.reset(p["objects"], p["moved_start"], p["subgoals"], p["others_start"],
                            p["candidates"], p["max_m"] or ASSOCIATE_M)
        self.world = world  # replaced only once the whole first look is usable
        return {"ids": list(world.rows.ids), "state": world.rows.state,
                "association": world.association, "moved_row": world.moved_row}

    def _need_world(self) -> World:
        if self.world is None:
            raise NotReady("no world model: call imitation/world/reset first", "world")
        return self.world

    def _q_world_update(self, req: Request) -> dict:
        p = req.payload
        return self._need_world().update(p["objects"], p["act"], p["acted"], p["goal"],
                                         p["tol_m"], p["hand"], p["viewpoint"])

    def _q_world_goals(self, req: Request) -> dict:
        return self._need_world().goals(int(req.payload["retries"]))

    def state(self) -> dict:
        rec = self.recording
        return {
            "demonstrations": len(self.store.keys("demo/")),
            "demos": [self.store.get(k) for k in self.store.keys("summary/")[-20:]],
            "recording": None if rec is None else {"name": rec["name"],
                                                   "frames": len(rec["frames"]),
                                                   "truncated": rec["truncated"]},
            "perception_frames_seen": self.frames_seen,
            "perception_frames_bad": self.frames_bad,
            "model_version": self.model_version,
            "last_plan": self.last_plan,
            "world": None if self.world is None else self.world.summary(),
            "pause_speed_mps": self.config.pause_speed_mps,
            "pause_min_s": self.config.pause_min_s,
            "smooth_s": self.config.smooth_s,
        }

    def teardown(self) -> None:
        if self._stop_wait is not None:
            self._stop_wait[0].fail(NotReady("imitation is stopping"))
            self._stop_wait = None
        self.store.close()
