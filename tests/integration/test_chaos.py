"""bench.chaos: five rounds of stages with a process SIGKILLed in each lose no acknowledged
write, end every stage with a clear answer and heal the stack; and its checks catch what
they are meant to catch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench import chaos
from bench.stackrun import CliRun


@pytest.mark.integration
@pytest.mark.timeout(420)
def test_five_rounds_of_kills_lose_nothing_and_fail_clearly(tmp_path: Path) -> None:
    # seed 4 kills perception, force_control, the router, affordance (while explore stores
    # effects) and the sim, one per round
    out = chaos.measure(rounds=5, seed=4, baseline=False, warmup="quick", do_eval=False,
                        deadline_s=150.0, recovery_timeout_s=90.0, keep=tmp_path)
    s = out["summary"]
    chaos.print_summary(s)
    assert s["rounds"] == 5 and s["kills"] == 5
    assert s["acknowledged"] >= 1  # round 0 is a guided grasp: something was stored
    assert s["lost"] == 0, s["lost_items"]
    assert s["outcomes"]["failed-unclear"] == 0 and s["outcomes"]["hung"] == 0, s["unclear"]
    assert s["not_recovered"] == 0, [r for r in out["chaos"]["rounds"]
                                     if r.get("recovery_s") is None]
    assert sum(s["outcomes"].values()) == 5


def _round(doc: bool, **kw: object) -> dict:
    base = {"round": 0, "stage": "guided-grasp", "doc": doc,
            "acked_ids": {"experience": [], "effect": [], "effect_model": [], "learner": []},
            "acked_counts": {"experience": 0, "effect": 0, "effect_model": 0, "learner": 0}}
    base.update(kw)
    return base


def test_verify_finds_an_acknowledged_experience_that_is_missing_or_changed() -> None:
    exp = {"id": 7, "kind": "guided", "object": "mug", "orientation_deg": 150.0,
           "success": True}
    r = _round(True, acked_ids={"experience": [exp], "effect": [], "effect_model": [],
                                "learner": []})
    row = {"kind": "guided", "object": "mug", "success": True, "orientation_deg": 150.0}
    files = {"experiences": {7: row}, "effects": [], "effect_models": []}
    snap = {"experiences": {7: row}, "learners": {}}
    assert chaos.verify([r], snap, files)["lost"] == 0
    assert chaos.verify([r], {"experiences": {}, "learners": {}}, files)["lost"] == 1
    other = {"experiences": {7: {**row, "object": "box"}}, "effects": [], "effect_models": []}
    assert chaos.verify([r], snap, other)["lost"] == 1
    # its progress lines said two adds were answered, but the round added one row
    short = {**r, "new_rows": {"experience": 1, "effect": 0},
             "acked_counts": {"experience": 2, "effect": 0, "effect_model": 0, "learner": 0}}
    assert chaos.verify([short], snap, files)["lost"] == 1


def test_verify_matches_effect_samples_by_content_and_counts_a_failed_stage() -> None:
    f0, f1 = [1.0, 0.1, 0.2, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0], [0.0] * 9
    s = {"behavior": "push", "object": "sphere", "f0": f0, "f1": f1}
    r = _round(True, stage="explore",
               acked_ids={"experience": [], "effect": [s, s], "effect_model": [2],
                          "learner": []})
    row = {"id": 1, "behavior": "push", "object": "sphere", "f0": np.array(f0),
           "f1": np.array(f1)}
    one = {"experiences": {}, "effects": [row], "effect_models": [1, 2]}
    two = {**one, "effects": [row, {**row, "id": 2}]}
    assert chaos.verify([r], None, two)["lost"] == 0
    assert chaos.verify([r], None, one)["lost"] == 1  # one row cannot stand for two acks
    failed = _round(False, stage="explore", new_rows={"experience": 0, "effect": 1},
                    acked_counts={"experience": 0, "effect": 2, "effect_model": 0,
                                  "learner": 0})
    got = chaos.verify([failed], None, one)
    assert got["acknowledged"] == 2 and got["lost"] == 1


def test_classify_tells_a_clear_failure_from_a_traceback_and_a_hang() -> None:
    def run(rc: int | None, err: str, hung: bool = False) -> CliRun:
        return CliRun(["x"], rc, 1.0, "", err, hung)

    gone = '{"error": {"kind": "service", "message": "sim went away while answering ' \
           'sim/scene/reset", "exit_code": 3}}'
    assert chaos.classify(run(0, ""))[0] == "completed"
    assert chaos.classify(run(3, "[ 1.0 s] reset: FAILURE\n" + gone)) == (
        "failed-clear", "sim went away while answering sim/scene/reset")
    assert chaos.classify(run(1, "Traceback (most recent call last):\n  File x\nKeyError: 3"
                              ))[0] == "failed-unclear"
    assert chaos.classify(run(1, "error: something"))[0] == "failed-unclear"
    assert chaos.classify(run(None, "", hung=True))[0] == "hung"


def test_acknowledged_writes_are_counted_from_progress_lines() -> None:
    err = ("[   4.9 s] store effect: SUCCESS -- affordance/effect/add answered\n"
           "[   5.0 s] store effect: FAILURE -- no reply from x\n"
           "[   9.0 s] store experience: SUCCESS -- affordance/experience/add answered\n"
           "[   9.1 s] train scaffold: SUCCESS -- affordance/train answered\n")
    assert chaos.acked_counts(err) == {"experience": 1, "effect": 1, "effect_model": 0,
                                       "learner": 1}


def test_the_result_file_follows_the_results_schema() -> None:
    from bench.results import validate

    recs = [{"round": i, "seed": 100 + i, "stage": chaos.STAGES[i], "victim": v,
             "killed_pid": 10 + i, "during_stage": True, "recovery_s": 1.5 + i,
             "outcome": o, "message": m}
            for i, (v, o, m) in enumerate([("sim", "completed", ""),
                                           ("router", "failed-clear", "no reply from x/y")])]
    chaos_run = {"rounds": recs, "checks": {"acknowledged": 4, "lost": 0, "lost_items": []},
                 "restarts": {"sim": 1, "router": 1},
                 "evaluation": {"handle_f1_mug": 0.7, "lifted": 2, "n": 5}}
    base = {"evaluation": {"handle_f1_mug": 0.75, "lifted": 1, "n": 5}}
    s = chaos.summarise(chaos_run, base)
    assert s["outcomes"] == {"completed": 1, "failed-clear": 1, "failed-unclear": 0, "hung": 0}
    assert s["learner"]["normal"] is True
    doc = chaos.result_doc({"summary": s, "chaos": chaos_run}, "python -m bench chaos")
    doc.update(commit="abcdef0", date="2026-01-01", dev_seeds=False)
    got = validate(doc, "chaos.json")
    assert got["seeds"] == [100, 101] and got["figures"][0]["met"] is True
    worse = chaos.summarise({**chaos_run, "evaluation": {"handle_f1_mug": 0.3, "lifted": 0,
                                                         "n": 5}}, base)
    assert worse["learner"]["normal"] is False
