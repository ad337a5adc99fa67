"""The learners' stores take only values that can be real: finite, positions in the workspace,
joint angles within the limits, 0/1 flags in [0, 1]; a refused write leaves them as they were.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.affordance import synthetic as sy
from services.affordance.effects_store import EffectStore
from services.affordance.store import ExperienceStore
from services.common.errors import BadRequest
from services.common.store import KVStore, synchronous
from services.contracts.keys import Field, all_keys
from services.contracts.keys import affordance as A
from services.contracts.scene import WORKSPACE_BOX
from services.contracts.state import FEATURES
from services.imitation.service import frame_ok
from tests.unit.affordance_helpers import call, make_service


def _bounded_fields() -> list[tuple[str, Field]]:
    out = []
    for k in all_keys():
        for f in k.schema_in.fields if k.schema_in is not None else ():
            if f.bounds is not None:
                out.append((f"{k.service}/{k.path}:{f.name}", f))
    return out


def test_the_learners_inputs_are_bounded() -> None:
    names = {n for n, _ in _bounded_fields()}
    for want in ("experience/add:voxels", "experience/add:center", "experience/add:trajectory",
                 "experience/add:touch_points", "effect/add:f0", "effect/add:f1",
                 "effect/add:rho_f", "classify:voxels"):
        assert f"affordance/{want}" in names


@pytest.mark.parametrize("name,f", _bounded_fields(), ids=lambda x: x if isinstance(x, str)
                         else "")
def test_every_bounded_field_refuses_nan_and_out_of_range_naming_itself(name: str,
                                                                        f: Field) -> None:
    """Generated from the declarations: the middle of the range passes, NaN and one value
    past either end of any column are refused with the field's name."""
    lo, hi = f._limits()
    if f.kind == "float":
        assert f.check(float((lo + hi) / 2), f.name) == pytest.approx((lo + hi) / 2)
        for bad in (float("nan"), float("inf"), float(hi) + 1.0, float(lo) - 1.0):
            with pytest.raises(BadRequest) as info:
                f.check(bad, f.name)
            assert info.value.field == f.name
        return
    shape = tuple(2 if s is None else s for s in f.shape)
    dtype = f.dtypes[0] if f.dtypes else "float64"
    mid = np.broadcast_to((lo + hi) / 2, shape).astype(dtype)
    f.check(mid.copy(), f.name)
    cols = shape[-1]
    for c in range(cols):
        for bad in (np.nan, (hi if np.ndim(hi) == 0 else hi[c]) + 0.5,
                    (lo if np.ndim(lo) == 0 else lo[c]) - 0.5):
            v = mid.copy()
            v[(..., c)] = bad
            with pytest.raises(BadRequest) as info:
                f.check(v, f.name)
            assert info.value.field == f.name


def test_the_message_names_the_first_value_out_of_range() -> None:
    traj = np.zeros((5, 23))
    traj[3, 9] = 3.5  # a finger joint, limit 1.4 + a quarter turn
    with pytest.raises(BadRequest) as info:
        A.EXPERIENCE_ADD.fields[[f.name for f in A.EXPERIENCE_ADD.fields].index(
            "trajectory")].check(traj, "trajectory")
    assert info.value.field == "trajectory"
    assert "[3, 9] = 3.5 outside [-1.5708, 2.9708]" in info.value.message


def test_bounds_are_declared_sensibly() -> None:
    assert "in [-2,2]x[-2,2]x[-1,2]" in A.VOXELS.describe()
    assert len(A.FEATURE_BOUNDS) == len(FEATURES)
    with pytest.raises(ValueError, match="last dimension is 2"):
        Field("x", "array", shape=(None, 3), bounds=((0, 1), (0, 1)))
    with pytest.raises(ValueError, match="lo <= hi"):
        Field("x", "float", bounds=(1.0, 0.0))
    assert Field("x", "int", bounds=(0, 3)).check(2, "x") == 2


def _experience(rng: np.random.Generator, yaw: float) -> dict:
    o = sy.mug(rng, yaw_deg=yaw, view=None)
    return {"kind": "guided", "object": "mug", "orientation_deg": float(yaw),
            "voxels": o.voxels, "center": o.center, "touch_points": sy.finger_points(o, rng),
            "trajectory": np.full((6, 23), 0.1), "success": True}


def _effect(rng: np.random.Generator) -> dict:
    f0 = np.zeros(len(FEATURES))
    f0[:4] = (1.0, 0.6, 0.0, 0.05)
    f0[4:7] = 0.08
    return {"behavior": "push", "object": "box", "f0": f0, "rho_f": rng.normal(0, 0.05, 3),
            "f1": f0 + np.r_[0.0, 0.05, 0.0, 0.0, np.zeros(len(FEATURES) - 4)]}


def test_a_refused_write_leaves_both_stores_as_they_were(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    svc = make_service(tmp_path)
    try:
        for yaw in (90, 180, 270):
            call(svc._q_experience_add, A.EXPERIENCE_ADD, _experience(rng, yaw))
        for _ in range(4):
            call(svc._q_effect_add, A.EFFECT_ADD, _effect(rng))
        good, eff = _experience(rng, 45), _effect(rng)
        vox_nan = good["voxels"].copy()
        vox_nan[7, 1] = np.nan
        far = good["voxels"].copy()
        far[0] = (600.0, 0.0, 50.0)  # millimetres where metres belong
        bad_traj = good["trajectory"].copy()
        bad_traj[2, 0] = 5.0  # a quarter turn past the base joint's limit (2.97)
        visible2 = eff["f0"].copy()
        visible2[0] = 2.0
        for schema, handler, msg, field in (
                (A.EXPERIENCE_ADD, svc._q_experience_add, {**good, "voxels": vox_nan}, "voxels"),
                (A.EXPERIENCE_ADD, svc._q_experience_add, {**good, "voxels": far}, "voxels"),
                (A.EXPERIENCE_ADD, svc._q_experience_add,
                 {**good, "center": np.array([0.6, 0.0, -3.0])}, "center"),
                (A.EXPERIENCE_ADD, svc._q_experience_add,
                 {**good, "trajectory": bad_traj}, "trajectory"),
                (A.EXPERIENCE_ADD, svc._q_experience_add,
                 {**good, "orientation_deg": float("inf")}, "orientation_deg"),
                (A.EFFECT_ADD, svc._q_effect_add, {**eff, "f0": visible2}, "f0"),
                (A.EFFECT_ADD, svc._q_effect_add,
                 {**eff, "rho_f": np.array([0.0, 5.0, 0.0])}, "rho_f"),
                (A.EFFECT_ADD, svc._q_effect_add,
                 {**eff, "f1": np.full(len(FEATURES), np.inf)}, "f1")):
            with pytest.raises(BadRequest) as info:
                call(handler, schema, msg)
            assert info.value.field == field, (field, info.value.message)
        st = svc.state()
        assert st["experiences"]["total"] == 3
        exps = svc.store.load()
        assert len(exps) == 3 and all(np.isfinite(e.voxels).all() for e in exps)
        assert svc.effects.counts()["n"] == 4 and len(svc.effects.load()["id"]) == 4
    finally:
        svc.teardown()


def test_the_learners_stores_sync_every_commit(tmp_path: Path) -> None:
    """synchronous=FULL (2): an acknowledged write survives a power cut, not only a kill."""
    with ExperienceStore(tmp_path / "a.sqlite") as a, EffectStore(tmp_path / "e.sqlite") as e, \
            KVStore(tmp_path / "kv.sqlite") as kv:
        assert synchronous(a._db) == synchronous(e._db) == synchronous(kv._db) == 2
    with KVStore(tmp_path / "cheap.sqlite", durable=False) as cheap:
        assert synchronous(cheap._db) == 1


def test_imitation_keeps_its_demos_in_a_synced_store(tmp_path: Path) -> None:
    from tests.unit.test_imitation_service import _service

    svc, _bus = _service(tmp_path)
    try:
        assert synchronous(svc.store._db) == 2
    finally:
        svc.teardown()


def test_a_demo_frame_with_nan_or_outside_the_workspace_is_not_kept() -> None:
    c, e = np.array([[0.6, 0.0, 0.05]]), np.array([[0.08, 0.08, 0.1]])
    assert frame_ok(1.0, c, e)
    assert not frame_ok(float("nan"), c, e)
    assert not frame_ok(1.0, c + [0.0, np.nan, 0.0], e)
    assert not frame_ok(1.0, c + [0.0, 0.0, WORKSPACE_BOX[2][1] + 0.1], e)
    assert not frame_ok(1.0, c, -e)
    assert frame_ok(1.0, np.zeros((0, 3)), np.zeros((0, 3)))
