"""The synthetic pause-F1 benchmark: its result's shape, and that a broken rule scores lower."""

from __future__ import annotations

from dataclasses import replace

from bench import pauses
from services.imitation.pauses import PauseParams


def test_pause_f1_per_seed_and_a_broken_rule_scores_lower() -> None:
    good = pauses.run([100, 101], hand=True)
    assert good["n_seeds"] == 2 and len(good["per_seed"]) == 2
    assert good["f1_mean"] >= 0.9 and good["hesitations_taken"] == 0
    broken = pauses.run([100, 101], hand=True, params=replace(PauseParams(), pause_min_s=2.0))
    assert broken["f1_mean"] < good["f1_mean"]
    assert pauses.parse_seeds("100-102,7") == [100, 101, 102, 7]
