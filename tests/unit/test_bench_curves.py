"""The two learning curves pooled over seeds, and what may be claimed from them."""

from __future__ import annotations

import json
from pathlib import Path

from bench import curves


def _sweep(root: Path, stage: str, per_seed: dict[int, list[tuple[int, int, int]]]) -> Path:
    for seed, pts in per_seed.items():
        d = root / "trials" / f"s{seed}"
        d.mkdir(parents=True)
        (d / "result.json").write_text(json.dumps({"seed": seed}))
        (d / f"{stage}.json").write_text(json.dumps({"curve": [
            {"trials": t, "k": k, "n": n, "rate": k / n, "judged_k": k} for t, k, n in pts]}))
    return root


def test_curves_pool_over_seeds_and_claim_only_what_was_reached(tmp_path: Path) -> None:
    s = _sweep(tmp_path / "s", "guided-grasp", {101: [(3, 2, 5), (6, 4, 5)],
                                                102: [(3, 1, 5), (6, 5, 5)]})
    e = _sweep(tmp_path / "e", "self-explore", {101: [(50, 0, 5), (100, 1, 5)],
                                                102: [(50, 0, 5), (100, 0, 5)]})
    out = tmp_path / "g.json"
    assert curves.main(["--scaffold", str(s), "--self", str(e), "--fig",
                        str(tmp_path / "c.png"), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    by = {f["name"]: f for f in doc["figures"]}
    six = by["scaffolded: lifted after 6 trials (ground truth)"]["per_seed"]
    assert [(r["seed"], r["k"], r["n"]) for r in six] == [(101, 4, 5), (102, 5, 5)]
    reach = by["trials to 80 % autonomous success"]
    assert "scaffolded: 80 % after 6 trials" in reach["text"]
    assert "self-explored: not reached in 100 trials (best 10%, 1/10 after 100)" in reach["text"]
    assert reach["met"] is False
    assert by["scaffolding against self-exploration"]["text"].startswith(">= 16.7x fewer")
    assert (tmp_path / "c.png").stat().st_size > 1000
    assert doc["seeds"] == [101, 102] and doc["dev_seeds"] is False


def test_no_ratio_when_neither_curve_reached(tmp_path: Path) -> None:
    s = _sweep(tmp_path / "s", "guided-grasp", {101: [(3, 1, 5)]})
    e = _sweep(tmp_path / "e", "self-explore", {101: [(50, 0, 5)]})
    doc = curves.group({"scaffolded": curves.seed_curves(s, "guided-grasp"),
                        "self-explored": curves.seed_curves(e, "self-explore")}, "c", "abc1234")
    ratio = {f["name"]: f for f in doc["figures"]}["scaffolding against self-exploration"]
    assert ratio["text"].startswith("no ratio") and ratio["met"] is False
