"""The affordance service's handlers behind a fake bus: add, train, classify, lookup, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.affordance import detector as det
from services.affordance import synthetic as sy
from services.common.errors import BadRequest, Impossible, NotReady
from services.contracts.keys import affordance as S
from tests.unit.affordance_helpers import call, make_service

_service, _call = make_service, call


def test_add_train_classify_lookup_and_restart(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    svc = _service(tmp_path)
    with pytest.raises(NotReady) as info:
        _call(svc._q_classify, S.CLASSIFY, {"voxels": np.zeros((3, 3), np.float32),
                                          "center": np.zeros(3)})
    assert "train-handles" in info.value.message and info.value.field == "learner"
    with pytest.raises(NotReady):
        _call(svc._q_train, S.TRAIN, {})
    for k, yaw in enumerate((90, 150, 210, 240)):
        o = sy.mug(rng, yaw_deg=yaw, view=None)
        out = _call(svc._q_experience_add, S.EXPERIENCE_ADD, {
            "kind": "guided", "object": "mug", "orientation_deg": float(yaw),
            "voxels": o.voxels, "center": o.center, "touch_points": sy.finger_points(o, rng),
            "trajectory": np.full((10, 23), 0.1 * k), "success": k != 3})
        assert out["contacted"] > 0 and out["region_n"] > 0
        assert out["region_offset"][:2] @ o.handle_dir[:2] > 0.03  # the touch is on the handle
    tr = _call(svc._q_train, S.TRAIN, {"delta_m": 0.10, "smooth_m": 0.035, "detector": "paper"})
    assert tr["n_experiences"] == 3 and tr["n_lookup"] == 3 and len(tr["p_h"]) == 20
    assert tr["detector"] == "paper"
    sh = _call(svc._q_train, S.TRAIN, {"learner": "shape"})  # the default detector
    assert sh["detector"] == "shape" and "linearity@2cm" in sh["weights"] and "p_h" not in sh
    test = sy.mug(rng, yaw_deg=170, view=None)
    cl = _call(svc._q_classify, S.CLASSIFY, {"voxels": test.voxels, "center": test.center})
    assert cl["handle"].dtype == np.uint8 and len(cl["score"]) == len(test.voxels)
    assert cl["regions"] and det.prf(cl["handle"].astype(bool), test.handle)[2] > 0.6
    lk = _call(svc._q_lookup, S.LOOKUP, {"offset": cl["regions"][0]["offset"]})
    assert lk["orientation_deg"] == 150.0 and lk["trajectory"].shape == (10, 23)
    st = svc.state()
    assert st["experiences"]["total"] == 4 and st["experiences"]["failure"] == 1
    learner = st["learners"]["scaffold"]
    assert learner["delta_m"] == 0.10 and "leave-one-experience-out" in learner["tau_rule"]
    assert st["learners"]["shape"]["detector"] == "shape"
    assert [e["orientation_deg"] for e in learner["lookup"]] == [90.0, 150.0, 210.0]
    svc.teardown()

    again = _service(tmp_path)  # a restarted service resumes
    assert again.state()["experiences"]["total"] == 4
    lk2 = _call(again._q_lookup, S.LOOKUP, {"offset": cl["regions"][0]["offset"]})
    assert lk2["experience_id"] == lk["experience_id"]
    both = [_call(again._q_classify, S.CLASSIFY, {"voxels": test.voxels, "center": test.center,
                                                "learner": name})["score"]
            for name in ("scaffold", "shape")]
    assert np.array_equal(both[0], cl["score"]) and not np.array_equal(both[0], both[1])
    got = _call(again._q_experience_get, S.EXPERIENCE_GET, {"id": lk["experience_id"]})
    assert got["object"] == "mug"
    assert len(_call(again._q_experiences, S.EXPERIENCES, {"kind": "guided"})["experiences"]) == 4
    again.teardown()


@pytest.mark.parametrize("msg,field", [
    ({"kind": "nope"}, "kind"),
    ({"voxels": np.zeros((2, 2), np.float32)}, "voxels"),
    ({"trajectory": np.zeros((3, 22))}, "trajectory"),
    ({"center": [0.0, np.nan, 0.0]}, "center"),
    ({"success": 1}, "success"),
])
def test_add_rejects_bad_fields(msg: dict, field: str) -> None:
    good = {"kind": "guided", "object": "mug", "voxels": np.zeros((2, 3), np.float32),
            "center": np.zeros(3), "touch_points": np.zeros((0, 3)),
            "trajectory": np.zeros((3, 23)), "success": True}
    with pytest.raises(BadRequest) as info:
        S.EXPERIENCE_ADD.validate({**good, **msg})
    assert info.value.field == field


def test_train_rejects_bad_kind_list(tmp_path: Path) -> None:
    svc = _service(tmp_path)
    with pytest.raises(BadRequest) as info:
        _call(svc._q_train, S.TRAIN, {"kinds": ["guided", "bogus"]})
    assert info.value.field == "kinds[1]"
    svc.teardown()


def test_lookup_skips_the_tried_entries(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    svc = _service(tmp_path)
    for k, yaw in enumerate((90, 150, 210)):
        o = sy.mug(rng, yaw_deg=yaw, view=None)
        _call(svc._q_experience_add, S.EXPERIENCE_ADD, {
            "kind": "guided", "object": "mug", "orientation_deg": float(yaw),
            "voxels": o.voxels, "center": o.center, "touch_points": sy.finger_points(o, rng),
            "trajectory": np.full((10, 23), 0.1 * k), "success": True})
    _call(svc._q_train, S.TRAIN, {})
    key = _call(svc._q_lookup, S.LOOKUP, {"offset": np.array([-0.08, 0.0, 0.0])})
    tried = [key["experience_id"]]
    nxt = _call(svc._q_lookup, S.LOOKUP, {"offset": np.array([-0.08, 0.0, 0.0]),
                                        "exclude": tried})
    assert nxt["experience_id"] not in tried and nxt["distance_m"] >= key["distance_m"]
    with pytest.raises(Impossible, match="tried already"):
        _call(svc._q_lookup, S.LOOKUP, {"offset": np.zeros(3), "exclude": [1, 2, 3]})
    with pytest.raises(BadRequest) as info:
        _call(svc._q_lookup, S.LOOKUP, {"offset": np.zeros(3), "exclude": ["x"]})
    assert info.value.field == "exclude[0]"
    svc.teardown()
