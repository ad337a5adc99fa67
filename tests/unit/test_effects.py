"""The effect learner: features, state distance, recovery of a known effect function."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.common.codec import decode, encode
from services.common.errors import BadRequest
from services.common.geometry import look_at
from services.contracts import state as E
from services.imitation import synthetic as sy
from services.models import features as F
from services.models.effects import EffectModel
from services.perception.config import PerceptionConfig
from services.perception.core import PerceptionCore
from services.sim.assets import objects
from services.sim.config import SimConfig
from services.sim.world import World


def _ball(rng: np.random.Generator) -> np.ndarray:
    """1 cm voxels of the camera-facing upper part of a 4 cm ball's surface."""
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[(d[:, 2] > 0.25) & (d[:, 1] < 0.3)] * 0.04  # what one view keeps of it
    return (np.unique(np.floor(d / 0.01), axis=0) + 0.5) * 0.01


def _box() -> np.ndarray:
    """Top and camera-facing side of a 7 x 7 x 10 cm box (1 cm grid)."""
    xs = np.arange(7) * 0.01
    top = np.array([(x, y, 0.095) for x in xs for y in xs])
    side = np.array([(x, 0.0, z) for x in xs for z in np.arange(10) * 0.01])
    return np.vstack([top, side])


def test_shape_cue_separates_round_from_flat() -> None:
    rng = np.random.default_rng(0)
    ball = F.shape_cues(_ball(rng))
    box = F.shape_cues(_box())
    assert ball[0] > 0.5 > box[0]
    assert F.shape_cues(np.zeros((3, 3))).tolist() == [0.0]  # too few voxels


def _lying_cylinder(tmp_path: Path) -> str:
    src = (Path(objects.__file__).parent / "cylinder.urdf").read_text()
    urdf = src.replace('<origin xyz="0 0 0.065" rpy="0 0 0"/><geometry><cylinder',
                       '<origin xyz="0 0 0.035" rpy="1.5708 0 0"/><geometry><cylinder')
    assert urdf != src
    path = tmp_path / "lying_cylinder.urdf"
    path.write_text(urdf)
    return str(path)


def test_shape_cue_on_real_perceived_voxels(tmp_path: Path) -> None:
    """The sim's one oblique range view through the perception pipeline: round vs flat."""
    cfg = SimConfig(camera_rate_hz=0.0)
    core = PerceptionCore(PerceptionConfig())
    core.set_calibration({"transform": look_at(cfg.camera_eye, cfg.camera_target),
                          "rms_m": 0.0})
    slant = {}
    with World(cfg) as w:
        for name, obj, yaw in (("sphere", "sphere", 0.0), ("cylinder", "cylinder", 0.0),
                               ("box", "box", 30.0), ("lying", _lying_cylinder(tmp_path), 60.0)):
            w.reset(0)
            w.spawn(obj, (0.0, 0.0), yaw)
            for _ in range(60):
                w.step()
            core.set_calibration(core.fit)
            core.process(w.render())
            objs = core.message(clouds=True)["objects"]
            assert len(objs) == 1, name
            slant[name] = F.object_features(objs[0])[E.CUES.start]
    assert min(slant["sphere"], slant["lying"]) > 0.5 > max(slant["cylinder"], slant["box"]), \
        slant


def test_object_features_and_invisible() -> None:
    obj = {"center": [0.6, 0.0, 0.05], "extent": [0.07, 0.07, 0.1], "voxels": _box(),
           "visible": True}
    f = F.object_features(obj)
    assert f.shape == (E.D,) and f[E.VIS] == 1.0 and f[E.POS].tolist() == [0.6, 0.0, 0.05]
    hidden = E.invisible_features(f)
    assert hidden[E.VIS] == 0.0 and np.array_equal(hidden[1:], f[1:])
    assert E.invisible_features(None).tolist() == [0.0] * E.D
    with pytest.raises(BadRequest) as info:
        F.object_features({"center": [0.6, 0.0], "extent": [0.1, 0.1, 0.1]})
    assert info.value.field == "center"
    with pytest.raises(BadRequest) as info:
        F.object_features({"center": [0, 0, 0], "extent": [0, 0, 0], "voxels": np.zeros((4, 2))})
    assert info.value.field == "voxels"


def test_state_distance_and_goal_state() -> None:
    s0 = np.stack([sy.features("sphere"), sy.features("box", (0.6, 0.2))])
    g = E.goal_state(s0, 0, s0[0, E.POS] + [0, 0, 0.2], True)
    d = E.state_distance(s0, g)
    assert d[0] == pytest.approx(0.2) and d[1] == 0.0
    hidden = E.goal_state(s0, 1, s0[1, E.POS], False)
    assert E.state_distance(s0, hidden)[1] == E.INVISIBLE_PENALTY
    gone = s0.copy()
    gone[1, E.VIS] = 0.0
    assert E.state_distance(gone, hidden)[1] == 0.0 and E.reached(gone, hidden)
    assert E.state_distance(gone, s0)[1] == E.INVISIBLE_PENALTY  # hidden but wanted in view
    with pytest.raises(BadRequest) as info:
        E.goal_state(s0, 5, [0, 0, 0], True)
    assert info.value.field == "obj_index"


def test_learner_recovers_known_effects_from_few_samples() -> None:
    train = sy.samples(40, seed=1)
    test = sy.samples(40, seed=2)
    m = EffectModel().fit(*train)
    assert m.behaviors == ["grasp", "push", "release"]
    ev = m.evaluate(*test)
    for b in ("grasp", "release", "push"):
        assert ev[b]["n_test"] == 40
        # noise floor: 0.5 cm per axis (0.9 cm 3-D); the mean-effect baseline is far worse
        assert ev[b]["position_rmse_m"] < 0.02, (b, ev[b])
        assert ev[b]["position_rmse_m"] < 0.3 * ev[b]["baseline_rmse_m"], (b, ev[b])
    assert ev["push"]["visibility_accuracy"] >= 0.85
    assert ev["grasp"]["visibility_accuracy"] == 1.0
    # the qualitative effects (paper 3.5.3): a hard push rolls the ball out of view, the
    # same push slides the box; a grasp carries the object with the hand
    rho = np.array([[0.0, -0.11, 0.02]])
    ball, box = sy.features("sphere"), sy.features("box")
    assert m.predict(ball, "push", rho)[0, E.VIS] == -1.0
    assert m.predict(box, "push", rho)[0, E.VIS] == 0.0
    d = m.predict(ball, "grasp", np.array([[0.0, 0.05, 0.2]]))[0]
    assert np.linalg.norm(d[E.POS] - [0.0, 0.05, 0.2]) < 0.03


def test_predict_is_vectorised_and_round_trips() -> None:
    m = EffectModel().fit(*sy.samples(30, seed=3))
    rho = np.random.default_rng(0).uniform(-0.1, 0.1, (64, 3))
    f0 = sy.features("cylinder")
    d = m.predict(f0, "grasp", rho)
    assert d.shape == (64, E.D)
    one = np.array([m.predict(f0, "grasp", r[None])[0] for r in rho[:5]])
    np.testing.assert_allclose(d[:5], one, atol=1e-9)
    back = EffectModel.from_dict(decode(encode(m.to_dict())))
    np.testing.assert_allclose(back.predict(f0, "grasp", rho), d, atol=1e-12)
    lo, hi = back.rho_bounds("push")
    assert (lo < hi).all()


@pytest.mark.parametrize("change,field", [
    ({"f0": np.zeros((5, 4))}, "f0"),
    ({"rho_f": np.zeros((5, 2))}, "rho_f"),
    ({"behavior": ["grasp"] * 4 + ["fly"]}, "behavior[4]"),
    ({"f1": np.full((5, E.D), np.nan)}, "f1"),
    ({"behavior": ["grasp"] * 3}, "behavior"),
])
def test_bad_input_names_the_field(change: dict, field: str) -> None:
    args = {"f0": np.zeros((5, E.D)), "behavior": ["grasp"] * 5, "rho_f": np.zeros((5, 3)),
            "f1": np.zeros((5, E.D))}
    args.update(change)
    with pytest.raises(BadRequest) as info:
        EffectModel().fit(args["f0"], args["behavior"], args["rho_f"], args["f1"])
    assert info.value.field == field


def test_unknown_behaviour_and_damaged_model() -> None:
    f0, b, r, f1 = sy.samples(10, seed=4)
    keep = b != "push"
    m = EffectModel().fit(f0[keep], b[keep], r[keep], f1[keep])
    with pytest.raises(BadRequest) as info:
        m.predict(f0[0], "push", np.zeros((1, 3)))
    assert info.value.field == "behavior"
    with pytest.raises(BadRequest) as info:
        EffectModel.from_dict({"behaviors": {"grasp": {"mu": [1]}}})
    assert info.value.field == "model"


def _grasp_world(n: int, seed: int) -> tuple[np.ndarray, ...]:
    """Grasps on a table: a ball is held and goes where the hand goes (c + rho_f), an upright
    cylinder slips and stays; held is what the finger sensors would say."""
    rng = np.random.default_rng(seed)
    kinds = np.where(rng.random(n) < 0.5, "sphere", "cylinder")
    f0 = np.array([sy.features(k) for k in kinds])
    f0[:, E.POS] += rng.uniform(-0.04, 0.04, (n, 3)) * [1, 1, 0]
    rho = rng.uniform([-0.05, -0.1, 0.08], [0.05, 0.1, 0.3], (n, 3))
    held = kinds == "sphere"
    f1 = f0.copy()
    f1[held, 1:4] += rho[held]
    f1[:, E.HELD] = held
    f1[:, 1:4] += rng.normal(0.0, 0.005, (n, 3))
    return f0, np.array(["grasp"] * n, dtype=object), rho, f1


def test_the_hold_split_predicts_each_outcome_not_their_mean() -> None:
    """Bimodal grasps: without the finger sensors' label the regression blurs the two
    outcomes; with it, the held ball goes to c + rho_f and the slipping cylinder stays."""
    f0, b, rho, f1 = _grasp_world(24, seed=0)
    tf0, tb, trho, tf1 = _grasp_world(40, seed=1)
    unlabelled = f1.copy()
    unlabelled[:, E.HELD] = 0.0
    plain = EffectModel().fit(f0, b, rho, unlabelled)
    split = EffectModel().fit(f0, b, rho, f1)
    ev_plain = plain.evaluate(tf0, tb, trho, tf1)["grasp"]
    ev_split = split.evaluate(tf0, tb, trho, tf1)["grasp"]
    assert ev_split["hold_accuracy"] >= 0.95, ev_split
    assert ev_split["position_rmse_m"] < 0.02, ev_split
    assert ev_split["position_rmse_m"] < 0.5 * ev_plain["position_rmse_m"], (ev_split,
                                                                             ev_plain)
    r = np.array([[0.0, 0.05, 0.2]])
    d, _, hold = split.predict_outcome(sy.features("sphere"), "grasp", r)
    assert hold[0] > 0.5 and np.linalg.norm(d[0, E.POS] - r[0]) < 0.02
    d, _, hold = split.predict_outcome(sy.features("cylinder"), "grasp", r)
    assert hold[0] < 0.5 and np.linalg.norm(d[0, E.POS]) < 0.02
    back = EffectModel.from_dict(decode(encode(split.to_dict())))
    np.testing.assert_allclose(back.predict(tf0, "grasp", trho), split.predict(tf0, "grasp",
                                                                              trho), atol=1e-12)


def test_a_rare_drop_is_its_own_outcome_not_averaged_into_the_carries() -> None:
    """Carries from the hand: five held objects go exactly where the hand went, one slipped
    out and fell 28 cm. Too few drops for a regression of their own, so they are a constant
    effect at their frequency: a carry still predicts that the object follows the hand,
    away from the samples too (one regression over all six had a carry rise 13 cm)."""
    rng = np.random.default_rng(3)
    f0 = np.array([sy.features("box", lift=0.2) for _ in range(6)])
    f0[:, E.HELD] = 1.0
    f0[:, 3] += rng.uniform(-0.05, 0.1, 6)
    rho = rng.uniform([-0.06, -0.13, -0.07], [0.04, 0.08, 0.13], (6, 3))
    f1 = f0.copy()
    f1[:, 1:4] += rho
    f1[5, 1:4] = f0[5, 1:4] + [0.04, -0.17, -0.28]
    f1[5, E.HELD] = 0.0
    m = EffectModel().fit(f0, ["grasp"] * 6, rho, f1)
    probe = sy.features("box", lift=0.35)
    probe[E.HELD] = 1.0
    want = np.array([[-0.006, 0.032, 0.005], [0.0, -0.1, 0.1], [0.03, 0.0, -0.05]])
    d, _, hold = m.predict_outcome(probe, "grasp", want)
    np.testing.assert_allclose(hold, 5 / 6)
    assert np.abs(d[:, E.POS] - want).max() < 0.005, d[:, E.POS] - want


def test_a_behaviour_is_modelled_per_context_and_unknown_where_never_tried() -> None:
    """Pushes on the table slide the object by about rho_f; pushes from the hand (held 1)
    drop it to the table. Each context has its own model; a release tried only from the
    hand is unknown from the table, and the planner is told so (knows)."""
    rng = np.random.default_rng(0)
    rows = []
    for k in range(16):
        held = k % 2 == 1
        f0 = sy.features("box", lift=0.2 if held else 0.0)
        f0[E.HELD] = 1.0 if held else 0.0
        rho = rng.uniform([-0.03, -0.3, 0.0], [0.03, 0.1, 0.03])
        f1 = f0.copy()
        f1[E.HELD] = 0.0
        f1[1:3] += rho[:2]
        if held:
            f1[3] = sy.features("box")[3]
        rows.append(("push", f0, rho, f1))
    for _ in range(5):
        f0 = sy.features("box", lift=0.2)
        f0[E.HELD] = 1.0
        rho = rng.uniform([-0.03, -0.03, -0.25], [0.03, 0.03, -0.15])
        f1 = f0.copy()
        f1[E.HELD] = 0.0
        f1[1:3] += rho[:2]
        f1[3] = sy.features("box")[3]
        rows.append(("release", f0, rho, f1))
    b = np.array([r[0] for r in rows], dtype=object)
    f0, rho, f1 = (np.array([r[i] for r in rows]) for i in (1, 2, 3))
    m = EffectModel().fit(f0, b, rho, f1)
    assert m.behaviors == ["push", "release"]
    table, hand = sy.features("box"), sy.features("box", lift=0.2)
    hand[E.HELD] = 1.0
    assert m.knows("push", table) and m.knows("push", hand)
    assert m.knows("release", hand) and not m.knows("release", table)
    r = np.array([[0.0, -0.1, 0.0]])
    d_hand = m.predict(hand, "push", r)[0]
    assert d_hand[E.POS.start + 2] < -0.15 and d_hand[E.HELD] == -1.0  # dropped, let go
    assert abs(m.predict(table, "push", r)[0][E.POS.start + 2]) < 0.02  # slid
    with pytest.raises(BadRequest) as info:
        m.predict(table, "release", r)
    assert info.value.field == "behavior" and "from the table" in str(info.value)
    back = EffectModel.from_dict(decode(encode(m.to_dict())))
    np.testing.assert_allclose(back.predict(hand, "push", r), m.predict(hand, "push", r))


def test_a_vanishing_is_believed_only_near_the_pushes_that_made_one() -> None:
    """Every explored push swept the ball 25-45 cm right, off the table and out of view. A
    long rightward push is predicted to make it vanish; a short forward one, unlike any
    explored, leaves it in view (object permanence, not the samples' mean)."""
    rng = np.random.default_rng(5)
    n = 8
    f0 = np.array([sy.features("sphere") for _ in range(n)])
    f0[:, E.POS] += rng.uniform(-0.1, 0.1, (n, 3)) * [1, 1, 0]
    rho = np.c_[rng.uniform(-0.03, 0.03, n), rng.uniform(-0.45, -0.25, n),
                rng.uniform(0.01, 0.04, n)]
    f1 = np.array([E.invisible_features(f) for f in f0])
    m = EffectModel().fit(f0, ["push"] * n, rho, f1)
    _, vis, _ = m.predict_outcome(sy.features("sphere"), "push",
                                  np.array([[0.0, -0.35, 0.02], [0.06, 0.0, 0.04]]))
    assert vis[0] < 0.5 < vis[1], vis
    back = EffectModel.from_dict(decode(encode(m.to_dict())))
    np.testing.assert_allclose(back.predict_outcome(sy.features("sphere"), "push",
                                                    np.array([[0.06, 0.0, 0.04]]))[1], vis[1:])
