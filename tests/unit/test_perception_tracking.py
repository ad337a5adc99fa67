"""Stable ids across frames: Hungarian matching with a gate, new ids, dropping lost tracks."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.tracking import Tracker


def ids(tracks):
    return {t.id: t.det for t in tracks}


def test_ids_stable_under_motion_and_reordering():
    tr = Tracker(max_dist=0.05, max_missing=2)
    a, b = np.array([0.5, 0.0, 0.05]), np.array([0.7, 0.2, 0.05])
    first = ids(tr.update(np.stack([a, b])))
    assert sorted(first) == [1, 2]
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = a + rng.normal(0, 0.005, 3)
        b = b + rng.normal(0, 0.005, 3)
        got = ids(tr.update(np.stack([b, a])))  # detection order flips every frame
        assert got == {1: 1, 2: 0}


def test_new_object_gets_new_id_and_far_jump_is_a_new_object():
    tr = Tracker(max_dist=0.05, max_missing=0)
    tr.update(np.array([[0.5, 0.0, 0.0]]))
    got = ids(tr.update(np.array([[0.5, 0.0, 0.0], [0.8, 0.0, 0.0]])))
    assert got == {1: 0, 2: 1}
    got = ids(tr.update(np.array([[0.5, 0.3, 0.0], [0.8, 0.0, 0.0]])))
    assert got[2] == 1 and 1 not in got and got[3] == 0  # 30 cm jump: not the same object


def test_missing_tracks_kept_k_frames_then_dropped():
    tr = Tracker(max_dist=0.05, max_missing=2)
    tr.update(np.array([[0.5, 0.0, 0.0]]))
    for k in (1, 2):
        (t,) = tr.update(np.zeros((0, 3)))
        assert t.id == 1 and t.det == -1 and t.missing == k
    assert tr.update(np.zeros((0, 3))) == []
    (t,) = tr.update(np.array([[0.5, 0.0, 0.0]]))
    assert t.id == 2  # ids are never reused


def test_reappearing_within_k_frames_keeps_the_id():
    tr = Tracker(max_dist=0.05, max_missing=3)
    tr.update(np.array([[0.5, 0.0, 0.0]]))
    tr.update(np.zeros((0, 3)))
    (t,) = tr.update(np.array([[0.51, 0.0, 0.0]]))
    assert t.id == 1 and t.missing == 0


def test_gate_prefers_feasible_assignment():
    # greedy nearest would steal; the assignment keeps both tracks
    tr = Tracker(max_dist=0.06, max_missing=0)
    tr.update(np.array([[0.0, 0, 0], [0.1, 0, 0]]))
    got = ids(tr.update(np.array([[0.05, 0, 0], [0.15, 0, 0]])))
    assert got == {1: 0, 2: 1}


def test_bad_parameters():
    with pytest.raises(ValueError):
        Tracker(0.0, 1)
    with pytest.raises(ValueError):
        Tracker(0.1, -1)
