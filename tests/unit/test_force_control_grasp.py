"""force_control's grasp additions: link surface points, retarget, release, Idle when holding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.common import robot_model as rm
from services.force_control.config import ForceControlConfig
from services.force_control.controller import Controller
from services.force_control.kinematics import (
    DlsIk,
    LinkSurfaces,
    retarget,
    solve_ik,
)


def test_surface_points_lie_on_the_touching_links(kin):
    surf = LinkSurfaces(kin)
    q = np.array(rm.HOME_Q)
    pts = surf.points(q, ["index_distal"])
    kin.set_q(q)
    tip_frame = kin.link_positions([kin.link_index["index_distal"]])[0]
    d = np.linalg.norm(pts - tip_frame, axis=1)
    assert len(pts) > 10 and d.max() < 0.04  # a 22 mm phalanx, 8 mm radius
    both = surf.points(q, ["index_distal", "palm"])
    assert len(both) > len(pts)
    assert surf.points(q, []).shape == (0, 3)


def _reach_rows(kin, move: list[float], n: int) -> tuple[DlsIk, np.ndarray]:
    """A joint trajectory from home to the palm moved by ``move``, n rows."""
    ik = DlsIk(kin, damping=0.04, rot_weight=0.5)
    q0 = np.array(rm.HOME_Q)
    p_a, _ = kin.palm(q0)
    qb, _, _ = solve_ik(ik, q0[:7], p_a + np.array(move), None)
    return ik, np.linspace(q0, np.concatenate([qb, q0[7:]]), n)


def test_retarget_rotates_palm_poses_about_the_pivot(kin):
    ik, rows = _reach_rows(kin, [0.0, 0.0, -0.1], 20)
    pivot = np.array([0.60, 0.0, 0.0])
    out, err, _ = retarget(ik, rows, math.radians(20.0), pivot)
    assert out.shape == rows.shape and err < 0.005
    assert np.array_equal(out[:, 7:], rows[:, 7:])  # the hand is kept
    p_src, R_src = kin.palm(rows[-1])
    p_new, R_new = kin.palm(out[-1])
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    assert np.linalg.norm(p_new - (Rz @ (p_src - pivot) + pivot)) < 0.005
    assert np.linalg.norm(R_new - Rz @ R_src) < 0.05


def test_retarget_moves_palm_poses_by_a_rigid_transform(kin):
    """A tilted turn and a shift: every palm pose goes to R (p - pivot) + pivot + t."""
    from scipy.spatial.transform import Rotation

    ik, rows = _reach_rows(kin, [0.0, 0.05, -0.08], 12)
    pivot = np.array([0.60, 0.0, 0.1])
    rot = Rotation.from_rotvec([0.15, -0.1, 0.3]).as_matrix()
    shift = np.array([0.02, -0.01, 0.015])
    out, err, err_r = retarget(ik, rows, 0.0, pivot, rotation=rot, translation=shift)
    assert err < 0.005 and err_r < 0.05
    for src, new in ((rows[0], out[0]), (rows[-1], out[-1])):
        p_src, r_src = kin.palm(src)
        p_new, r_new = kin.palm(new)
        assert np.linalg.norm(p_new - (rot @ (p_src - pivot) + pivot + shift)) < 0.005
        assert np.linalg.norm(r_new - rot @ r_src) < 0.05
    with pytest.raises(ValueError, match="rotation"):
        retarget(ik, rows, 0.0, pivot, rotation=np.diag([1.0, 1.0, -1.0]))


def test_retarget_can_keep_only_the_approach_near_a_point(kin):
    ik, rows = _reach_rows(kin, [0.0, 0.0, -0.2], 21)
    end, _ = kin.palm(rows[-1])
    out, err, _ = retarget(ik, rows, 0.0, np.zeros(3), start_near=end, start_within_m=0.05)
    # the rows from the first within 5 cm of the end are kept, the one before is farther
    k = len(rows) - len(out)
    assert 2 <= len(out) < 10 and err < 0.005
    assert np.linalg.norm(kin.palm(out[0])[0] - end) <= 0.05
    assert np.linalg.norm(kin.palm(rows[k - 1])[0] - end) > 0.05
    assert np.allclose(out[-1], retarget(ik, rows, 0.0, np.zeros(3))[0][-1], atol=1e-3)


def test_idle_pauses_admittance_while_holding(kin):
    ctl = Controller(kin, ForceControlConfig(admittance=True))
    state = {"tick": 0, "t": 0.0, "q": np.array(rm.HOME_Q), "dq": np.zeros(23),
             "wrench": np.zeros(6), "touch": np.zeros(16, dtype=np.uint8)}
    ctl.tick(state)
    assert ctl.admittance_active()
    touch = np.zeros(16, dtype=np.uint8)
    touch[[3, 6]] = 1  # index and middle proximal: something in the hand
    ctl.tick({**state, "tick": 1, "t": 1 / 240, "touch": touch})
    assert ctl.holding() and not ctl.admittance_active()
