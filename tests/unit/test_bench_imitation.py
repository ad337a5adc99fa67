"""bench.imitation's figures from the model directories a run leaves, and an earlier
version's values beside each figure."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.imitation import figure_group, model_rows
from bench.record import earlier_notes


def _model(root: Path, m: int, fig8_ok: bool, detour: tuple[bool, bool]) -> None:
    d = root / f"model-{m}"
    d.mkdir(parents=True)
    plan = [{"behavior": b} for b in ("grasp", "grasp", "grasp", "release", "push")]
    (d / "fig8.json").write_text(json.dumps({"success": fig8_ok, "plan": plan,
                                             "replans": [], "errors_cm": [1.0]}))
    for name, ok in zip(("detour_imitation", "detour_emulation"), detour, strict=True):
        (d / f"{name}.json").write_text(json.dumps({"success": ok, "plan": []}))


def test_figures_from_model_dirs_with_earlier_values(tmp_path: Path) -> None:
    _model(tmp_path, 101, True, (True, False))
    _model(tmp_path, 102, False, (True, True))
    rows = model_rows(tmp_path)
    args = argparse.Namespace(results=str(tmp_path / "x.json"), seeds="100-101", argv=[])
    group = figure_group(rows, args, "abc1234")
    fig8, table_i, detour = group["figures"][:3]
    assert [p["k"] for p in fig8["per_seed"]] == [1, 0]
    assert [p["k"] for p in table_i["per_seed"]] == [1, 1]  # Table I's plan, no re-plan
    assert [p["k"] for p in detour["per_seed"]] == [1, 0]  # emulation must fail too
    earlier = {"commit": "0ld", "date": "2026-01-01", "figures": [
        {"name": "fig8 imitation, strict success (other details)", "kind": "rate",
         "per_seed": [{"seed": 101, "k": 0, "n": 1}, {"seed": 102, "k": 1, "n": 1}]},
        {"name": "pause F1 on the stack, realistic tutor", "kind": "continuous",
         "per_seed": [{"seed": 101, "value": 0.9}]}]}
    earlier_notes(group["figures"], earlier)
    assert fig8["note"] == "earlier (0ld, 2026-01-01): 1/2 (101: 0/1, 102: 1/1)"
    assert "earlier" not in (detour.get("note") or "")  # no earlier figure of that name
