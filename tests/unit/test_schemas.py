import numpy as np
import pytest

from services.common.errors import BadRequest
from services.contracts.keys import Field, Schema, all_keys

S = Schema(
    "t",
    [
        Field("q", "array", dtype="float64", shape=(23,), finite=True),
        Field("pts", "array", dtype=("float32", "float64"), shape=(None, 3), required=False),
        Field("n", "int", min=1, max=10, required=False, default=3),
        Field("mode", "str", choices=("a", "b"), required=False, default="a"),
        Field("on", "bool", required=False, default=False),
        Field("x", "float", required=False, default=0.0, finite=True),
    ],
)


def test_valid_fills_defaults_and_coerces() -> None:
    out = S.validate({"q": [0.0] * 23, "x": 2})
    assert out["q"].dtype == np.float64 and out["q"].shape == (23,)
    assert out["n"] == 3 and out["mode"] == "a" and out["x"] == 2.0 and out["on"] is False


@pytest.mark.parametrize(
    "msg,field",
    [
        ({}, "q"),
        ({"q": np.zeros(22)}, "q"),
        ({"q": np.full(23, np.nan)}, "q"),
        ({"q": np.zeros(23), "pts": np.zeros((4, 2))}, "pts"),
        ({"q": np.zeros(23), "n": 0}, "n"),
        ({"q": np.zeros(23), "n": 2.5}, "n"),
        ({"q": np.zeros(23), "mode": "c"}, "mode"),
        ({"q": np.zeros(23), "on": 1}, "on"),
        ({"q": np.zeros(23), "x": float("inf")}, "x"),
        ({"q": np.zeros(23), "zzz": 1}, "zzz"),
        ({"q": "abc"}, "q"),
    ],
)
def test_invalid_names_the_field(msg: dict, field: str) -> None:
    with pytest.raises(BadRequest) as info:
        S.validate(msg)
    assert info.value.field == field


def test_not_a_map() -> None:
    with pytest.raises(BadRequest) as info:
        S.validate([1, 2])
    assert info.value.field == "payload"


def test_nested_item_schema_path() -> None:
    inner = Schema("p", [Field("v", "float")])
    outer = Schema("o", [Field("items", "list", item=inner)])
    with pytest.raises(BadRequest) as info:
        outer.validate({"items": [{"v": 1.0}, {"v": "x"}]})
    assert info.value.field == "items[1].v"


def test_registry_has_health_and_state_for_every_service() -> None:
    keys = {(k.service, k.path) for k in all_keys()}
    for svc in ("sim", "perception", "force_control", "affordance", "imitation"):
        assert (svc, "health") in keys and (svc, "state") in keys


def test_an_array_over_its_row_limit_is_refused_naming_the_field() -> None:
    import numpy as np
    import pytest

    from services.common.errors import BadRequest
    from services.contracts.keys.affordance import CLASSIFY, MAX_VOXELS

    ok = {"voxels": np.zeros((10, 3), np.float32), "center": np.zeros(3)}
    CLASSIFY.validate(ok)
    with pytest.raises(BadRequest) as info:
        CLASSIFY.validate({**ok, "voxels": np.zeros((MAX_VOXELS + 1, 3), np.float32)})
    assert info.value.field == "voxels" and "limit of 50000" in info.value.message
