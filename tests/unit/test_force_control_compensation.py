"""Wrench compensation: the least-squares fit recovers a known model, picks the bigger feature
set only when it helps, removes the static load with the right sign, and persists."""

import numpy as np
import pytest

from services.common.store import KVStore
from services.force_control.compensation import (
    CompensationModel,
    TareCompensation,
    fit,
    phi_linear,
    phi_quadratic,
    sample_wrist_poses,
)
from services.force_control.kinematics import rotvec_to_matrix


def _rotations(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.array([rotvec_to_matrix(rng.normal(size=3) * 1.2) for _ in range(n)])


COM = np.array([0.0, 0.0, 0.03])


def _weight_reading(R, m=0.7, com=COM):
    """What a wrist sensor reads statically: the arm holds the hand up (sensor frame)."""
    f_world = np.array([0.0, 0.0, m * 9.81])
    f = R.T @ f_world
    return np.concatenate([f, np.cross(-com, f)])


def test_linear_model_recovered_with_noise_level_residual():
    Rs = _rotations(40)
    rng = np.random.default_rng(1)
    cable_world = np.array([0.4, -0.2, 0.9])  # constant pull in the world
    bias = np.array([0.3, -0.1, 0.2, 0.01, 0.0, -0.02])
    Y = np.array([_weight_reading(R) + np.concatenate([R.T @ cable_world, np.zeros(3)]) + bias
                  for R in Rs])
    Y_noisy = Y + rng.normal(0, [0.05] * 3 + [0.002] * 3, Y.shape)
    model = fit(Rs, Y_noisy)
    assert model.features == "linear"
    assert model.rms_force_n < 0.1 and model.rms_torque_nm < 0.005
    R_new = _rotations(10, seed=7)
    for R in R_new:
        truth = _weight_reading(R) + np.concatenate([R.T @ cable_world, np.zeros(3)]) + bias
        assert np.abs(model.predict(R) - truth)[:3].max() < 0.1


def test_quadratic_chosen_when_load_depends_on_orientation():
    Rs = _rotations(120, seed=3)
    rng = np.random.default_rng(2)

    def cable(R):  # a load that grows with the tilt of the palm z axis: quadratic in R
        tilt = R[2, 2] ** 2
        return np.array([1.5 * tilt, 0.8 * R[0, 2] * R[1, 2], 0.0, 0.0, 0.05 * tilt, 0.0])

    Y = np.array([_weight_reading(R) + cable(R) for R in Rs]) + rng.normal(0, 0.02, (120, 6))
    model = fit(Rs, Y)
    assert model.features == "quadratic"
    assert model.rms_force_n < 0.06
    lin = fit(Rs, Y, candidates=("linear",))
    assert lin.rms_force_n > 3 * model.rms_force_n


def test_compensate_sign_gives_world_external_force():
    Rs = _rotations(30, seed=4)
    model = fit(Rs, np.array([_weight_reading(R) for R in Rs]))
    R = _rotations(1, seed=9)[0]
    push_world = np.array([5.0, -3.0, 2.0])
    # the arm must now hold back the push as well: reading = static - R^T push
    raw = _weight_reading(R) - np.concatenate([R.T @ push_world, np.zeros(3)])
    f, m = model.compensate(raw, R)
    assert np.allclose(f, push_world, atol=1e-6)
    tare = TareCompensation(_weight_reading(R)[:3], _weight_reading(R)[3:])
    f2, _ = tare.compensate(raw, R)
    assert np.allclose(f2, push_world, atol=1e-9)


def test_features_match_design_and_model_persists(tmp_path):
    R = _rotations(1)[0]
    assert phi_linear(R).shape == (10,) and phi_quadratic(R).shape == (55,)
    Rs = _rotations(20)
    model = fit(Rs, np.array([_weight_reading(R) for R in Rs]))
    with KVStore(tmp_path / "fc.sqlite") as store:
        store.put("m", model.to_dict())
    with KVStore(tmp_path / "fc.sqlite") as store:
        back = CompensationModel.from_dict(store.get("m"))
    assert np.allclose(back.predict(R), model.predict(R))
    assert back.summary()["n"] == 20


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError):
        fit(np.zeros((5, 3)), np.zeros((5, 6)))
    with pytest.raises(ValueError):
        fit(_rotations(20), np.full((20, 6), np.nan))
    with pytest.raises(ValueError):
        CompensationModel(W=np.zeros((6, 3)), features="linear", rms_force_n=0, rms_torque_nm=0,
                          loo_force_n=0, loo_torque_nm=0, n=1)


def test_sample_wrist_poses_deterministic_and_filtered():
    base = np.zeros(7)
    lo, hi = -np.ones(7) * 2, np.ones(7) * 2
    a = sample_wrist_poses(base, 15, lo, hi, seed=3)
    b = sample_wrist_poses(base, 15, lo, hi, seed=3)
    assert np.array_equal(a, b) and a.shape == (15, 7)
    assert np.all(a[:, :3] == 0)  # shoulder joints stay
    c = sample_wrist_poses(base, 5, lo, hi, height_ok=lambda q: q[6] > 0)
    assert np.all(c[:, 6] > 0)
    with pytest.raises(ValueError):
        sample_wrist_poses(base, 5, lo, hi, height_ok=lambda q: False, max_tries=50)
