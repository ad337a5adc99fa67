"""bench.soak, briefly: a stack runs stages in a loop and every process gets its memory and
descriptor slopes (the half-hour run is the bench's, on an idle machine)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench import soak
from bench.stackrun import PROCESSES


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_half_a_minute_of_soak_reports_slopes_for_every_process(tmp_path: Path) -> None:
    out = soak.measure(minutes=0.5, interval_s=2.0, warmup_s=120.0, seed=3, keep=tmp_path)
    soak.print_summary(out)
    procs = out["processes"]
    assert set(procs) == {*PROCESSES, soak.RUNNER, soak.SELF}
    for name, p in procs.items():
        assert p["n_fitted"] >= 3, name
        assert p["rss_slope_mb_per_h"] is not None and p["fd_slope_per_h"] is not None, name
        assert p["rss_start_mb"] > 1.0 and p["fd_start"] >= 3, name
    assert len(procs["sim"]["pids"]) == 1  # nothing restarted while it ran
    assert out["stages"]["n"] >= 1 and out["stages"]["hung"] == 0
    assert out["stages"]["ok"] >= 1, out["stage_runs"]
    assert out["whole_at_end"]


def test_slope_is_the_least_squares_rate_per_hour() -> None:
    t = [0.0, 10.0, 20.0, 30.0]
    assert soak.slope_per_hour(t, [100.0, 101.0, 102.0, 103.0]) == pytest.approx(360.0)
    assert soak.slope_per_hour(t[:2], [1.0, 2.0]) is None
    rows = [(float(s), 42, 50.0 + s, 10) for s in range(0, 200, 10)]
    got = soak.per_process({"x": rows}, warmup_s=100.0)["x"]
    assert got["n_fitted"] == 10 and got["rss_slope_mb_per_h"] == pytest.approx(3600.0)
    assert got["fd_slope_per_h"] == pytest.approx(0.0) and got["rss_start_mb"] == 50.0


def test_the_result_file_follows_the_results_schema() -> None:
    from bench.results import validate

    rows = {"router": [(float(s), 7, 80.0 + s / 100, 30) for s in range(0, 300, 10)],
            soak.RUNNER: [(float(s), 8 + s, 150.0, 22) for s in range(0, 300, 10)]}
    out = {"minutes": 5.0, "interval_s": 10.0, "warmup_excluded_s": 100.0,
           "processes": soak.per_process(rows, 100.0), "restarts": {"router": 0},
           "stages": {"n": 9, "ok": 9, "failed": 0, "hung": 0}, "goal": "flat", "met": True}
    doc = soak.result_doc(out, "python -m bench soak --minutes 5")
    doc.update(commit="abcdef0", date="2026-01-01", dev_seeds=False)
    got = validate(doc, "soak.json")
    router = next(f for f in got["figures"] if f["name"].startswith("router: RSS"))
    assert router["met"] is False and router["per_seed"][0]["value"] == pytest.approx(36.0)
