"""World.step's sensor stream is bit for bit the recorded one (tests/data/world_trace.npz).

The fixture holds a guided reach-grasp-lift of the mug with the caregiver pushing (its
commands) and a tutor demo with an external push, and per tick the RobotState the world
produced when it was recorded (``python -m tests.unit.world_trace`` writes it). Any change to
the physics, to the order of the pybullet calls that affects it, to a sensor term (cable,
bias, noise) or to the noise draws shows here as the first tick and field that differ.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.unit import world_trace as wt


@pytest.fixture(scope="module")
def replayed() -> tuple[dict[str, np.ndarray], dict, dict]:
    ref = dict(np.load(wt.TRACE))
    full, facts = wt.streams(ref["guided_cmd_int"] * wt.CMD_SCALE)
    return ref, full, facts


def test_the_trace_covers_a_push_a_grasp_a_lift_and_a_demo(replayed: tuple) -> None:
    ref, _full, facts = replayed
    assert facts == {"caregiver_pushes": 1, "lifted": True, "tutor_done": True}
    assert len(ref["guided_tick"]) > 3000 and len(ref["tutor_tick"]) == 360
    assert ref["guided_touch_snap"].any()  # the hand held the mug


@pytest.mark.parametrize("part", ["guided", "tutor"])
def test_the_sensor_stream_is_unchanged(replayed: tuple, part: str) -> None:
    ref, full, _facts = replayed
    stream = {k: full[f"{part}_{k}"] for k in wt.FIELDS}
    got = wt.summarise(stream)
    np.testing.assert_array_equal(got["tick"], ref[f"{part}_tick"])
    assert got["t"].dtype == ref[f"{part}_t"].dtype
    np.testing.assert_array_equal(got["t"], ref[f"{part}_t"])
    for k in wt.DIGESTED:
        assert stream[k].dtype == ref[f"{part}_{k}_snap"].dtype, k
        bad = np.flatnonzero(got[f"{k}_digest"] != ref[f"{part}_{k}_digest"])
        if len(bad):
            i = int(bad[0])
            j = -(-i // wt.SNAPSHOT_EVERY)  # the first snapshot at or after it
            gap = (float(np.abs(got[f"{k}_snap"][j].astype(float)
                                - ref[f"{part}_{k}_snap"][j]).max())
                   if j < len(got[f"{k}_snap"]) else float("nan"))
            ticks = ref[f"{part}_tick"]
            at = ticks[min(j * wt.SNAPSHOT_EVERY, len(ticks) - 1)]
            pytest.fail(f"{part}: {k} differs from tick {ticks[i]} on ({len(bad)} ticks); "
                        f"{gap:.3g} apart at tick {at}")
        np.testing.assert_array_equal(got[f"{k}_snap"], ref[f"{part}_{k}_snap"])
