"""The affordance service's effect keys behind a fake bus: add, train, model, predict, state."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from services.affordance.effects_store import FILE_NAME, EffectStore
from services.common.errors import BadRequest, NotReady
from services.contracts.keys import affordance as S
from services.contracts.state import D
from services.imitation import synthetic as sy
from services.models.effects import EffectModel
from tests.unit.affordance_helpers import call, make_service

_service, _call = make_service, call


def test_add_train_model_predict_and_restart(tmp_path: Path) -> None:
    svc = _service(tmp_path)
    with pytest.raises(NotReady) as info:
        _call(svc._q_effect_model, S.EFFECT_MODEL, {})
    assert "scaffold run explore" in info.value.message
    with pytest.raises(NotReady):
        _call(svc._q_effect_train, S.EFFECT_TRAIN, {})
    f0, b, rho, f1 = sy.samples(24, seed=5)
    for i in range(len(b)):
        out = _call(svc._q_effect_add, S.EFFECT_ADD, {
            "behavior": b[i], "object": "sphere", "f0": f0[i], "rho_f": rho[i], "f1": f1[i]})
        assert out["id"] == i + 1
    tr = _call(svc._q_effect_train, S.EFFECT_TRAIN, {"holdout": 0.25, "seed": 1})
    assert tr["n"] == 72 and tr["n_by_behavior"] == {"grasp": 24, "push": 24, "release": 24}
    assert tr["version"] == 1 and set(tr["metrics"]) == {"grasp", "push", "release"}
    assert tr["metrics"]["grasp"]["n_test"] == 6
    assert tr["metrics"]["grasp"]["position_rmse_m"] < 0.03
    mo = _call(svc._q_effect_model, S.EFFECT_MODEL, {})
    assert mo["version"] == 1 and len(mo["features"]) == D
    model = EffectModel.from_dict(mo["model"])
    same = _call(svc._q_effect_model, S.EFFECT_MODEL, {"version": 1})
    assert same["unchanged"] and "model" not in same
    rho_k = np.array([[0.0, 0.0, 0.2], [0.0, 0.1, 0.1]])
    pr = _call(svc._q_effect_predict, S.EFFECT_PREDICT,
               {"behavior": "grasp", "f0": f0[0], "rho_f": rho_k})
    assert pr["delta"].shape == (2, D)
    np.testing.assert_allclose(pr["delta"], model.predict(f0[0], "grasp", rho_k))
    st = svc.state()["effects"]
    assert st["n"] == 72 and st["by_object"] == {"sphere": 72} and st["version"] == 1
    assert st["by_behavior"]["push"] == 24 and "grasp" in st["metrics"]
    svc.teardown()

    again = _service(tmp_path)  # a restarted service serves the same model
    assert again.state()["effects"]["version"] == 1
    pr2 = _call(again._q_effect_predict, S.EFFECT_PREDICT,
                {"behavior": "grasp", "f0": f0[0], "rho_f": rho_k})
    np.testing.assert_allclose(pr2["delta"], pr["delta"])
    assert _call(again._q_effect_train, S.EFFECT_TRAIN, {})["version"] == 2
    again.teardown()


@pytest.mark.parametrize("msg,field", [
    ({"behavior": "throw"}, "behavior"),
    ({"f0": np.zeros(D - 1)}, "f0"),
    ({"rho_f": [0.0, np.inf, 0.0]}, "rho_f"),
    ({"f1": np.full(D, 0.5)}, "f1"),
    ({"object": ""}, "object"),
])
def test_add_rejects_bad_fields(tmp_path: Path, msg: dict, field: str) -> None:
    svc = _service(tmp_path)
    good = {"behavior": "push", "object": "box", "f0": np.r_[1.0, np.zeros(D - 1)],
            "rho_f": np.zeros(3), "f1": np.r_[1.0, np.zeros(D - 1)]}
    with pytest.raises(BadRequest) as info:
        _call(svc._q_effect_add, S.EFFECT_ADD, {**good, **msg})
    assert info.value.field == field
    assert svc.state()["effects"]["n"] == 0
    svc.teardown()


def test_acknowledged_effect_survives_sigkill(tmp_path: Path) -> None:
    code = (
        "import os, signal, numpy as np\n"
        "from services.affordance.effects_store import EffectStore\n"
        f"s = EffectStore({str(tmp_path / FILE_NAME)!r})\n"
        f"i = s.add('push', 'ball', np.ones({D}), np.zeros(3), np.zeros({D}))\n"
        "print(i, flush=True)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == -9 and out.stdout.strip() == "1"
    with EffectStore(tmp_path / FILE_NAME) as store:
        assert store.counts()["n"] == 1 and store.load()["f0"].shape == (1, D)
