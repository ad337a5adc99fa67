"""The imitation service's handlers behind a fake bus: record, segment, store, plan."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from services.common.config import BusConfig
from services.common.errors import BusTimeout, NotReady, RemoteError
from services.contracts.keys import imitation as S
from services.contracts.state import POS, goal_state
from services.imitation import synthetic as sy
from services.imitation.config import ImitationConfig
from services.imitation.service import ImitationService
from services.models.effects import EffectModel
from tests.unit.conftest import Req
from tests.unit.fakes import FakeBus

FIG8 = [(0.0, -0.03, 0.21), (0.0, 0.09, 0.13), (0.0, -0.21, 0.05), (0.0, 0.0, -0.39),
        (0.0, -0.6, 0.0)]


class _FakeBus(FakeBus):
    """The service seam, plus the affordance service answering effect/model requests."""

    def __init__(self) -> None:
        super().__init__()
        self.model: dict | None = None
        self.version = 1
        self.asked: list[dict] = []
        self.silent = False

    def request(self, service: str, path: str, payload: dict, *, timeout: float) -> dict:
        assert (service, path) == ("affordance", "effect/model") and timeout <= 5
        self.asked.append(payload)
        if self.silent:
            raise BusTimeout("no reply")
        if self.model is None:
            raise RemoteError("not_ready", "no effect model yet", "version")
        if payload.get("version") == self.version:
            return {"version": self.version, "features": [], "unchanged": True}
        return {"version": self.version, "features": [], "model": self.model}


def _service(tmp_path: Path) -> tuple[ImitationService, _FakeBus]:
    svc = ImitationService(BusConfig(), tmp_path, ImitationConfig())
    bus = _FakeBus()
    svc.bus = bus  # type: ignore[assignment]
    svc.setup()
    return svc, bus


def _call(handler, schema, msg: dict) -> dict:  # noqa: ANN001
    return handler(SimpleNamespace(payload=schema.validate(msg)))


def test_observe_segment_store(tmp_path: Path) -> None:
    svc, _ = _service(tmp_path)
    with pytest.raises(NotReady):
        _call(svc._q_observe_stop, S.EMPTY, {})
    t, p, v, truth = sy.track(FIG8, [1.0, 1.0, 1.0, 1.0, 0.0], out_of_view_end=True, seed=2)
    svc._on_objects({"t": 0.0, "objects": []})  # before recording: ignored
    assert _call(svc._q_observe_start, S.OBSERVE_START, {"name": "fig8"})["recording"]
    box = np.array([0.6, 0.25, 0.05])
    for i in range(len(t)):  # a moved ball (id 3) and a box that stays (id 1)
        objs = [{"id": 1, "center": box, "extent": np.full(3, 0.07), "visible": True}]
        if v[i] or i % 2:  # once out of view, perception drops the track now and then
            objs.append({"id": 3, "center": p[i], "extent": np.full(3, 0.05),
                         "visible": bool(v[i])})
        svc._on_objects({"t": float(t[i]), "objects": objs})
    svc._on_objects({"t": 1.0, "objects": [{"id": 1}]})  # malformed: counted, dropped
    assert svc.state()["recording"]["frames"] == len(t)
    out = _call(svc._q_observe_stop, S.EMPTY, {})
    assert out["object_id"] == 3 and out["n_frames"] == len(t) and out["demo_id"] == 1
    assert abs(out["rate_hz"] - 30.0) < 0.1
    assert len(out["subgoals"]) == 5 and out["subgoals"][-1]["visible"] is False
    assert out["fallback"] is None
    assert svc.state()["perception_frames_bad"] == 1
    svc.teardown()
    again, _ = _service(tmp_path)  # stored: a restart lists and returns it
    demos = _call(again._q_demos, S.EMPTY, {})["demos"]
    assert demos == [{"demo_id": 1, "name": "fig8", "n_frames": len(t), "n_subgoals": 5,
                      "duration_s": pytest.approx(out["duration_s"])}]
    d = _call(again._q_demo_get, S.DEMO_GET, {"demo_id": 1})
    assert d["t"].shape == (len(t),) and len(d["tracks"]) == 2
    seg = _call(again._q_segment, S.SEGMENT, {"t": t, "position": p, "visible": v})
    assert len(seg["subgoals"]) == 5
    again.teardown()


def test_plan_fetches_model_once_per_version(tmp_path: Path) -> None:
    svc, bus = _service(tmp_path)
    s0 = sy.features("sphere")[None, :]
    goal = goal_state(s0, 0, s0[0, POS] + [0, 0, 0.2], True)
    msg = {"state": s0, "goals": [goal]}
    with pytest.raises(NotReady) as info:
        _call(svc._q_plan, S.PLAN, msg)
    assert "scaffold run explore" in info.value.message
    bus.silent = True
    with pytest.raises(NotReady) as info:
        _call(svc._q_plan, S.PLAN, msg)
    assert "scaffold run explore" in info.value.message
    bus.silent = False
    bus.model = EffectModel().fit(*sy.samples(30, seed=1)).to_dict()
    out = _call(svc._q_plan, S.PLAN, msg)
    assert out["feasible"] and out["plan"][0]["behavior"] == "grasp"
    assert out["model_version"] == 1
    _call(svc._q_plan, S.PLAN, msg)
    assert bus.asked[-1] == {"version": 1}  # cached: only the version check
    bus.silent = True
    assert _call(svc._q_plan, S.PLAN, msg)["feasible"]  # affordance gone: the cached model
    st = svc.state()
    assert st["model_version"] == 1 and st["last_plan"]["behaviors"] == ["grasp"]
    svc.teardown()


def test_plan_rejects_bad_states(tmp_path: Path) -> None:
    from services.common.errors import BadRequest

    svc, bus = _service(tmp_path)
    bus.model = EffectModel().fit(*sy.samples(10, seed=1)).to_dict()
    s0 = sy.features("sphere")[None, :]
    with pytest.raises(BadRequest) as info:
        _call(svc._q_plan, S.PLAN, {"state": s0, "goals": [np.zeros((1, 3))]})
    assert info.value.field == "goals[0]"
    with pytest.raises(BadRequest) as info:
        S.PLAN.validate({"state": np.zeros((1, 4)), "goals": []})
    assert info.value.field == "state"
    svc.teardown()


def test_a_re_identified_object_is_one_track(tmp_path: Path) -> None:
    """Perception loses the carried ball for 8 frames and finds it again under a new id."""
    svc, _ = _service(tmp_path)
    t, p, v, _ = sy.track(FIG8, [1.0, 1.0, 1.0, 1.0, 0.0], out_of_view_end=True, seed=4)
    _call(svc._q_observe_start, S.OBSERVE_START, {})
    cut = int(np.searchsorted(t, 5.0))  # during the second move
    for i in range(len(t)):
        objs = [{"id": 1, "center": np.array([0.6, 0.25, 0.05]), "extent": np.full(3, 0.07),
                 "visible": True}]
        if not cut <= i < cut + 8:
            objs.append({"id": 3 if i < cut else 7, "center": p[i], "extent": np.full(3, 0.05),
                         "visible": bool(v[i])})
        svc._on_objects({"t": float(t[i]), "objects": objs})
    out = _call(svc._q_observe_stop, S.EMPTY, {})
    assert out["object_id"] == 3 and len(out["subgoals"]) == 5
    d = _call(svc._q_demo_get, S.DEMO_GET, {"demo_id": out["demo_id"]})
    moved = next(tr for tr in d["tracks"] if tr["object_id"] == 3)
    assert moved["merged_ids"] == [7] and len(d["tracks"]) == 2
    svc.teardown()


def test_observe_stop_keeps_exactly_the_tutors_window(tmp_path: Path) -> None:
    """The frame at t_start (rendered while the sim held, before the tutor began) may come
    before or after observe/start: it is never kept; the stop waits for a frame as late as
    t_end, and later ones are left out, so the recording does not depend on timing."""
    svc, _ = _service(tmp_path)
    t, p, v, _truth = sy.track(FIG8, [1.0, 1.0, 1.0, 1.0, 0.0], seed=3)
    t0 = 2.5

    def frame(k: int) -> dict:
        return {"t": t0 + float(t[k]), "objects": [
            {"id": 3, "center": p[k], "extent": np.full(3, 0.05), "visible": bool(v[k])}]}

    assert _call(svc._q_observe_start, S.OBSERVE_START, {"name": "w"})["recording"]
    n = len(t)
    for k in range(n - 5):  # k = 0 is the held frame at t_start
        svc._on_objects(frame(k))
    req = Req(S.OBSERVE_STOP.validate({"t_start": t0 + float(t[0]),
                                        "t_end": t0 + float(t[n - 3])}))
    assert svc._q_observe_stop(req) is None and not req.replies  # perception is still behind
    for k in range(n - 5, n):
        svc._on_objects(frame(k))
    assert len(req.replies) == 1 and not req.errors
    assert req.replies[0]["n_frames"] == n - 3  # frames 1 .. n-3
    svc.teardown()
