"""Chaos: SIGKILL a random process of a running stack while stages run; nothing acknowledged
may be lost, every stage must end with a clear answer, the stack must heal, and the learner
must still learn: ``python -m bench chaos --rounds 40 --seed 100``.

A composed stack (compose's Stack: router + five services on their own loopback port,
namespace and data dir) is warmed up without chaos (calibration; with ``--warmup full`` also
three guided grasps, a trained handle detector and an effect model). Then each round runs one
stage as a user would (``python -m orchestrator.cli run <stage> --json --no-launch``, cycling
through guided-grasp, train-handles, autonomous-grasp and explore with small trial counts)
and, at a random moment during it, SIGKILLs a random one of sim, perception, force_control,
affordance, imitation or the router (its pid from the stack's status). Per round it records:

- the stage's outcome: completed (exit 0), failed-clear (exit 1 or 3 with the CLI's JSON
  error naming what went wrong, no traceback), failed-unclear (a traceback, another exit
  code, no error document) or hung (still running at ``--stage-deadline``; then stopped);
- what was acknowledged: the ids in the stage's JSON (experience ids, effect samples, effect
  model versions, trained learners) for a stage that finished, and for every stage the count
  of acknowledged writes in its progress lines (a "store experience: SUCCESS" line is
  printed only once affordance answered the add);
- recovery: from the kill until compose shows every process up and ready again (the victim
  with a new pid; after a router kill, until every service was seen alive by a probe made
  after the new router accepted).

After the rounds every acknowledged write is looked for: over the bus (affordance's
experiences and state) on the running stack, and once the stack is stopped in its SQLite
files (experiences, effect samples by content, effect model versions). Lost = acknowledged
but absent (goal 0). Then a short evaluation without chaos (train-handles F1 on the mug,
autonomous-grasp lifted at the five evaluation yaws) is compared with the same rounds run
without kills on a fresh stack with the same seeds (``--baseline``, the default).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import sqlite3
import sys
import tempfile
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.record import record_if
from bench.stackrun import (
    CALIBRATE,
    PROCESSES,
    CliProcess,
    CliRun,
    Target,
    run_cli,
    start_stack,
    wait_whole,
    whole,
)
from deploy.compose import Stack
from orchestrator.stats import fmt_interval, t_interval, wilson

STAGES = ("guided-grasp", "train-handles", "autonomous-grasp", "explore")
TRAINING_YAWS = (45.0, 150.0, 180.0)
# a stage's typical wall time from its start on 2 cores (CLI start-up included): the kill
# moment is drawn from [0.5 s, this], refined by the rounds' own durations
EST_S = {"guided-grasp": 20.0, "train-handles": 4.0, "autonomous-grasp": 16.0,
         "explore": 14.0}
OUTCOMES = ("completed", "failed-clear", "failed-unclear", "hung")
ACK_LINES = {"experience": re.compile(r"\] store experience: SUCCESS"),
             "effect": re.compile(r"\] store effect: SUCCESS"),
             "effect_model": re.compile(r"\] train the effect model: SUCCESS"),
             "learner": re.compile(r"\] train [^:]+: SUCCESS -- affordance/train answered")}
# a step the kill broke (no reply, the answerer gone, an internal error, the sim restarted
# under a motion) inside a stage that went on
BUS_STEP_FAILED = re.compile(r"FAILURE -- (.*(no reply from|went away|cannot reach)|internal:"
                             r"|gone:|.*state jumped)")
PROBE_S = 1.2  # compose probes a ready process about once a second


def stage_args(stage: str, seed: int, rng: random.Random) -> list[str]:
    """One round's stage with trial counts small enough for a round of <= 30 s."""
    common = ["--json", "--no-launch", "--wait", "60", "--no-report", "--seed", str(seed)]
    if stage == "guided-grasp":
        return ["run", stage, "--yaws", f"{rng.choice(TRAINING_YAWS):g}", *common]
    if stage == "train-handles":
        return ["run", stage, "--objects", "mug", *common]
    if stage == "autonomous-grasp":
        return ["run", stage, "--eval-yaws", f"{rng.choice((15, 30, 60, 165, 195))}", *common]
    if stage == "explore":
        return ["run", stage, "--trials", "2", "--explore-acts", "push,grasp+release", *common]
    raise ValueError(stage)


def classify(run: CliRun) -> tuple[str, str]:
    """completed / failed-clear / failed-unclear / hung, and the message that says why."""
    if run.hung:
        return "hung", f"still running after {run.wall_s:.0f} s"
    if run.rc == 0:
        return "completed", ""
    if "Traceback (most recent call last)" in run.stderr:
        tail = [ln for ln in run.stderr.splitlines() if ln.strip()][-1:]
        return "failed-unclear", "traceback: " + " ".join(tail)[:300]
    err = run.error()
    msg = str((err or {}).get("message") or "").strip()
    if run.rc in (1, 3) and msg:
        return "failed-clear", msg[:500]
    return "failed-unclear", f"exit {run.rc}; " + (msg or "no error document")[:300]


def acked_counts(stderr: str) -> dict[str, int]:
    """Acknowledged writes counted from the progress lines (each printed after the reply)."""
    return {k: len(rx.findall(stderr)) for k, rx in ACK_LINES.items()}


def acked_ids(stage: str, doc: dict[str, Any] | None) -> dict[str, list[Any]]:
    """What a finished stage's JSON says was stored, item by item, to look for later."""
    out: dict[str, list[Any]] = {"experience": [], "effect": [], "effect_model": [],
                                 "learner": []}
    if not doc:
        return out
    if stage == "guided-grasp":
        for e in doc.get("episodes") or []:
            if e.get("experience") is not None:
                out["experience"].append({"id": int(e["experience"]), "kind": "guided",
                                          "object": e.get("object"),
                                          "orientation_deg": e.get("yaw_deg"),
                                          "success": bool(e.get("success"))})
    elif stage == "explore":
        for s in doc.get("samples") or []:
            out["effect"].append({"behavior": s["behavior"], "object": s["object"],
                                  "f0": s["f0"], "f1": s["f1"]})
        if doc.get("version") is not None:
            out["effect_model"].append(int(doc["version"]))
    elif stage == "train-handles":
        tr = doc.get("trained") or {}
        if tr.get("learner"):
            out["learner"].append({"learner": tr["learner"],
                                   "n_experiences": int(tr.get("n_experiences") or 0)})
    return out


# --- the store, over the bus and on disk ------------------------------------------------------


def snapshot(target: Target, name: str, tries: int = 3) -> dict[str, Any] | None:
    """Affordance's experiences, effect count, model version and learners, over the bus."""
    for i in range(tries):
        ex = run_cli(["call", "affordance/experiences", "--json", "--no-launch", "--wait", "60"],
                     target, f"{name}-experiences-{i}", 120.0)
        st = run_cli(["state", "affordance", "--json", "--no-launch", "--wait", "60"],
                     target, f"{name}-state-{i}", 120.0)
        exd, std = ex.doc(), st.doc()
        if ex.rc == 0 and st.rc == 0 and exd is not None and std is not None:
            eff = std.get("effects") or {}
            return {"experiences": {int(e["id"]): e for e in exd.get("experiences", [])},
                    "effects_n": int(eff.get("n") or 0), "effect_version": eff.get("version"),
                    "learners": {k: int(v.get("n_experiences") or 0)
                                 for k, v in (std.get("learners") or {}).items()}}
        time.sleep(2.0)
    return None


def read_files(data_dir: Path) -> dict[str, Any]:
    """The stores as the stopped stack left them on disk (read-only)."""
    from services.common.codec import decode

    def ro(name: str) -> sqlite3.Connection:
        return sqlite3.connect(f"file:{data_dir / name}?mode=ro", uri=True)

    out: dict[str, Any] = {"experiences": {}, "effects": [], "effect_models": []}
    if (data_dir / "affordance.sqlite").exists():
        with ro("affordance.sqlite") as db:
            for r in db.execute("SELECT id, kind, object, success, orientation_deg "
                                "FROM experiences"):
                out["experiences"][int(r[0])] = {"kind": r[1], "object": r[2],
                                                 "success": bool(r[3]), "orientation_deg": r[4]}
    if (data_dir / "effects.sqlite").exists():
        with ro("effects.sqlite") as db:
            for r in db.execute("SELECT id, behavior, object, body FROM effects"):
                body = decode(r[3])
                out["effects"].append({"id": int(r[0]), "behavior": r[1], "object": r[2],
                                       "f0": np.asarray(body["f0"]),
                                       "f1": np.asarray(body["f1"])})
            out["effect_models"] = [int(r[0]) for r in
                                    db.execute("SELECT version FROM effect_models")]
    return out


def _same_experience(want: dict[str, Any], have: dict[str, Any] | None) -> bool:
    if have is None:
        return False
    yaw = have.get("orientation_deg")
    return (have.get("kind") == want["kind"] and have.get("object") == want["object"]
            and bool(have.get("success")) == want["success"]
            and (want["orientation_deg"] is None or yaw is None
                 or abs(float(yaw) - float(want["orientation_deg"])) < 1e-6))


def verify(rounds: Sequence[dict[str, Any]], bus_snap: dict[str, Any] | None,
           files: dict[str, Any]) -> dict[str, Any]:
    """Every acknowledged write, looked for; ``lost`` lists each one not found."""
    lost: list[str] = []
    unverified: list[str] = []
    n_acked = 0
    pool = list(files["effects"])
    exp_bus = (bus_snap or {}).get("experiences", {})
    learners = (bus_snap or {}).get("learners", {})
    for r in rounds:
        tag = f"round {r['round']} ({r['stage']})"
        ids = r["acked_ids"]
        lost_before = len(lost)
        if r["doc"]:  # a finished stage: each item by identity
            for e in ids["experience"]:
                n_acked += 1
                if bus_snap is not None and not _same_experience(e, exp_bus.get(e["id"])):
                    lost.append(f"{tag}: experience {e['id']} not served as acknowledged")
                elif not _same_experience(e, files["experiences"].get(e["id"])):
                    lost.append(f"{tag}: experience {e['id']} not in affordance.sqlite")
            for s in ids["effect"]:
                n_acked += 1
                hit = next((i for i, row in enumerate(pool)
                            if row["behavior"] == s["behavior"] and row["object"] == s["object"]
                            and np.allclose(row["f0"], s["f0"], equal_nan=True)
                            and np.allclose(row["f1"], s["f1"], equal_nan=True)), None)
                if hit is None:
                    lost.append(f"{tag}: {s['behavior']} effect sample on {s['object']} "
                                "not in effects.sqlite")
                else:
                    pool.pop(hit)
            for v in ids["effect_model"]:
                n_acked += 1
                if v not in files["effect_models"]:
                    lost.append(f"{tag}: effect model v{v} not in effects.sqlite")
            for ln in ids["learner"]:
                n_acked += 1
                if bus_snap is not None and learners.get(ln["learner"], -1) < ln[
                        "n_experiences"]:
                    lost.append(f"{tag}: learner {ln['learner']} (trained on "
                                f"{ln['n_experiences']}) not served")
        c, new = r["acked_counts"], r.get("new_rows")
        if r["doc"]:  # and its progress lines against the rows the round added
            if new is not None and len(lost) == lost_before:
                lost += [f"{tag}: {c[k]} {k} writes acknowledged, {new[k]} rows added"
                         for k in ("experience", "effect") if c[k] > new[k]]
        else:  # a stage that failed: acknowledged counts against the rows it added
            n_acked += c["experience"] + c["effect"]
            if new is None:
                if c["experience"] or c["effect"]:
                    unverified.append(f"{tag}: the store did not answer after the round")
                continue
            for kind in ("experience", "effect"):
                if c[kind] > new[kind]:
                    lost.append(f"{tag}: {c[kind]} {kind} writes acknowledged, "
                                f"{new[kind]} rows added")
        for i in r.get("vanished") or []:
            lost.append(f"{tag}: experience {i} present before the round, gone after")
    return {"acknowledged": n_acked, "lost": len(lost), "lost_items": lost,
            "unverified": unverified}


# --- one stack, its rounds ----------------------------------------------------------------------


def _recovered(stack: Stack, victim: str, old_pid: int, since: float) -> bool:
    """Whole again after killing ``victim``: it has a new pid and everything is ready; after a
    router kill, ready as seen by probes made after the new router was up."""
    st = stack.status()
    if not whole(st):
        return False
    me = next(p for p in st["processes"] if p["name"] == victim)
    if me["pid"] == old_pid:
        return False
    if victim == "router":
        return time.time() - float(me.get("started_at") or 0.0) >= PROBE_S
    return True


def run_round(stack: Stack, target: Target, i: int, stage: str, seed: int,
              rng: random.Random, est: dict[str, float], chaos: bool, deadline_s: float,
              recovery_timeout_s: float, before: dict[str, Any] | None) -> dict[str, Any]:
    args = stage_args(stage, seed, rng)
    victim = rng.choice(PROCESSES) if chaos else None
    kill_at = rng.uniform(0.5, max(1.0, est[stage])) if chaos else None
    rec: dict[str, Any] = {"round": i, "seed": seed, "stage": stage, "args": args,
                           "victim": victim, "kill_at_s": kill_at}
    proc = CliProcess(args, target, f"round{i:03d}-{stage}")
    t_kill = old_pid = None
    if chaos:
        assert victim is not None and kill_at is not None
        while time.monotonic() < proc.started + kill_at and proc.poll() is None:
            time.sleep(0.02)
        rec["during_stage"] = proc.poll() is None
        old_pid = stack.pid(victim)
        if old_pid:
            os.kill(old_pid, signal.SIGKILL)
            t_kill = time.monotonic()
            rec["killed_pid"] = old_pid
            rec["kill_at_s"] = round(t_kill - proc.started, 2)
        else:
            rec["note"] = f"{victim} was not up at the kill moment"
    recovery = None
    if t_kill is not None:
        assert victim is not None and old_pid is not None
        deadline = t_kill + recovery_timeout_s
        while time.monotonic() < deadline:
            if _recovered(stack, victim, old_pid, t_kill):
                recovery = time.monotonic() - t_kill
                break
            time.sleep(0.05)
        rec["recovery_s"] = None if recovery is None else round(recovery, 2)
    run = proc.finish(deadline_s)
    if not wait_whole(stack, recovery_timeout_s):
        rec["not_whole"] = stack.status()["processes"]
    outcome, msg = classify(run)
    doc = run.doc() if outcome == "completed" or run.rc == 1 else None
    if doc is not None and doc.get("status") not in ("SUCCESS", "FAILURE"):
        doc = None
    rec.update(rc=run.rc, wall_s=round(run.wall_s, 2), outcome=outcome, message=msg,
               doc=doc is not None, acked_counts=acked_counts(run.stderr),
               bus_step_failed=bool(BUS_STEP_FAILED.search(run.stderr)),
               acked_ids=acked_ids(stage, doc))
    if outcome == "completed" and not (chaos and rec.get("during_stage")):
        est[stage] = 0.5 * est[stage] + 0.5 * run.wall_s
    after = snapshot(target, f"round{i:03d}-after")
    if before is not None and after is not None:
        rec["new_rows"] = {
            "experience": len(set(after["experiences"]) - set(before["experiences"])),
            "effect": after["effects_n"] - before["effects_n"]}
        rec["vanished"] = sorted(set(before["experiences"]) - set(after["experiences"]))
    rec["_after"] = after
    return rec


def warm_up(target: Target, seed: int, full: bool, deadline_s: float) -> list[dict[str, Any]]:
    """Calibrate (and, ``full``, teach 3 grasps, train, explore) without chaos."""
    steps = [("calibrate", [*CALIBRATE, "--json", "--no-launch", "--no-report"])]
    if full:
        common = ["--json", "--no-launch", "--no-report", "--seed", str(seed)]
        steps += [("guided-grasp", ["run", "guided-grasp", "--orientations", "3", *common]),
                  ("train-handles", ["run", "train-handles", "--objects", "mug", *common]),
                  ("explore", ["run", "explore", "--trials", "4", "--explore-acts", "push",
                               *common])]
    out = []
    for stage, args in steps:
        run = run_cli(args, target, f"warmup-{stage}", deadline_s * 4)
        outcome, msg = classify(run)
        if stage == "calibrate" and run.rc != 0:  # nothing can run without it
            raise RuntimeError(f"warm-up calibration failed (exit {run.rc}): "
                               f"{msg or run.stderr[-500:]}")
        doc = run.doc()
        out.append({"round": f"warm-up {stage}", "stage": stage, "doc": doc is not None,
                    "acked_ids": acked_ids(stage, doc), "acked_counts": acked_counts(run.stderr),
                    "wall_s": round(run.wall_s, 1), "outcome": outcome, "message": msg})
    return out


def evaluate(target: Target, seed: int, deadline_s: float) -> dict[str, Any]:
    """The learner's figures without chaos: handle F1 on the mug, autonomous grasps lifted."""
    common = ["--json", "--no-launch", "--no-report", "--seed", str(seed)]
    th = run_cli(["run", "train-handles", "--objects", "mug", "--detect-yaws", "30,60,165",
                  *common], target, "eval-train-handles", deadline_s)
    ag = run_cli(["run", "autonomous-grasp", *common], target, "eval-autonomous-grasp",
                 deadline_s * 4)
    thd, agd = th.doc() or {}, ag.doc() or {}
    f1 = ((thd.get("sets") or {}).get("training") or {}).get("f1")
    f1 = None if f1 is None else round(float(f1), 3)
    return {"handle_f1_mug": f1, "lifted": agd.get("lifted"), "n": agd.get("n"),
            "errors": [m for r in (th, ag) for o, m in [classify(r)] if o != "completed"]}


def run_stack(rounds: int, seed: int, root: Path, chaos: bool, warmup: str, do_eval: bool,
              deadline_s: float, recovery_timeout_s: float, log: Any) -> dict[str, Any]:
    """One stack: warm-up, the rounds (with kills when ``chaos``), checks, evaluation."""
    tag = "chaos" if chaos else "baseline"
    data = root / tag / "data"
    ns = f"{tag}{uuid.uuid4().hex[:8]}"
    stack = start_stack(ns, data)
    target = Target(ns, stack.endpoint, data, root / tag / "out")
    rng = random.Random(seed)
    est = dict(EST_S)
    recs: list[dict[str, Any]] = []
    t0 = time.monotonic()
    try:
        warm = warm_up(target, seed, warmup == "full", deadline_s)
        print(f"[{tag}] warm-up done in {time.monotonic() - t0:.0f} s", file=log, flush=True)
        before = snapshot(target, "warmup-after")
        for i in range(rounds):
            stage = STAGES[i % len(STAGES)]
            rec = run_round(stack, target, i, stage, seed + i, rng, est, chaos, deadline_s,
                            recovery_timeout_s, before)
            before = rec.pop("_after")
            recs.append(rec)
            print(f"[{tag}] round {i} {stage}: kill {rec['victim']} at {rec['kill_at_s']} s"
                  f" -> {rec['outcome']} in {rec['wall_s']} s, recovery "
                  f"{rec.get('recovery_s')} s {rec['message'][:120]}", file=log, flush=True)
        final = snapshot(target, "final")
        evaluation = evaluate(target, seed, deadline_s) if do_eval else None
        restarts = {p["name"]: p["restarts"] for p in stack.status()["processes"]}
    finally:
        stack.stop()
    checks = verify([*warm, *recs], final, read_files(data))
    return {"rounds": recs, "warm_up": warm, "checks": checks, "evaluation": evaluation,
            "restarts": restarts, "wall_s": round(time.monotonic() - t0, 1)}


# --- summary ------------------------------------------------------------------------------------


def summarise(chaos: dict[str, Any], base: dict[str, Any] | None) -> dict[str, Any]:
    recs = chaos["rounds"]
    n = len(recs)
    counts = {o: sum(r["outcome"] == o for r in recs) for o in OUTCOMES}
    rec_s = [r["recovery_s"] for r in recs if r.get("recovery_s") is not None]
    kills = sum(1 for r in recs if r.get("killed_pid"))
    out: dict[str, Any] = {
        "rounds": n, "kills": kills,
        "kills_during_stage": sum(1 for r in recs if r.get("killed_pid") and r.get("during_stage")),
        "outcomes": counts,
        "completed_after_a_failed_step": sum(1 for r in recs if r["outcome"] == "completed"
                                             and r.get("bus_step_failed")),
        "rates": {o: wilson(k, n).to_dict() for o, k in counts.items()} if n else {},
        "acknowledged": chaos["checks"]["acknowledged"], "lost": chaos["checks"]["lost"],
        "lost_items": chaos["checks"]["lost_items"],
        "unverified": chaos["checks"].get("unverified", []),
        "recovery_s": t_interval(rec_s).to_dict() if rec_s else None,
        "recovery_max_s": max(rec_s) if rec_s else None,
        "not_recovered": kills - len(rec_s),
        "by_victim": {}, "restarts": chaos["restarts"], "evaluation": chaos["evaluation"],
        "baseline_evaluation": base["evaluation"] if base else None,
        "unclear": [{"round": r["round"], "stage": r["stage"], "victim": r["victim"],
                     "outcome": r["outcome"], "message": r["message"]}
                    for r in recs if r["outcome"] in ("failed-unclear", "hung")],
        "failures": [f"round {r['round']} {r['stage']} (killed {r['victim']}): {r['message']}"
                     for r in recs if r["outcome"] == "failed-clear"],
    }
    for r in recs:
        v = out["by_victim"].setdefault(r["victim"] or "-", {o: 0 for o in OUTCOMES})
        v[r["outcome"]] += 1
    out["learner"] = compare(chaos["evaluation"], base["evaluation"] if base else None)
    return out


def compare(ev: dict[str, Any] | None, base: dict[str, Any] | None) -> dict[str, Any] | None:
    """The chaos run's figures against the no-chaos run's: lifted inside the baseline's
    Wilson interval, handle F1 within 0.1."""
    if ev is None:
        return None
    out: dict[str, Any] = {"handle_f1_mug": ev.get("handle_f1_mug"), "lifted": ev.get("lifted"),
                           "n": ev.get("n")}
    if base is None:
        out["normal"] = None
        out["note"] = ("no baseline run: compare with docs/results.md (autonomous retarget "
                       "9/25, handle F1 on the mug 0.75)")
        return out
    ok = []
    if base.get("n") and ev.get("n") is not None and ev.get("lifted") is not None:
        iv = wilson(int(base["lifted"]), int(base["n"]))
        rate = ev["lifted"] / ev["n"]
        out["lifted_baseline"] = f"{base['lifted']}/{base['n']} ({fmt_interval(iv)})"
        ok.append(iv.low - 1e-9 <= rate <= iv.high + 1e-9)
    if base.get("handle_f1_mug") is not None and ev.get("handle_f1_mug") is not None:
        out["handle_f1_baseline"] = base["handle_f1_mug"]
        ok.append(abs(ev["handle_f1_mug"] - base["handle_f1_mug"]) <= 0.1)
    out["normal"] = bool(ok) and all(ok)
    return out


def print_summary(s: dict[str, Any], file: Any = sys.stderr) -> None:
    """Each figure beside its goal."""
    n = s["rounds"]

    def rate(k: int) -> str:
        return f"{k}/{n} ({fmt_interval(wilson(k, n))})" if n else "-"

    o = s["outcomes"]
    rec = s["recovery_s"]
    lines = [
        f"chaos: {n} rounds, {s['kills']} kills ({s['kills_during_stage']} while the stage ran)",
        f"  acknowledged writes lost   {s['lost']} of {s['acknowledged']}      goal 0 "
        f"{'met' if s['lost'] == 0 else 'NOT MET'}",
        f"  stages completed           {rate(o['completed'])} ("
        f"{s['completed_after_a_failed_step']} of them went on past a step the kill failed)",
        f"  failed with a clear message {rate(o['failed-clear'])}",
        f"  failed unclearly           {rate(o['failed-unclear'])}      goal 0 "
        f"{'met' if o['failed-unclear'] == 0 else 'NOT MET'}",
        f"  hung                       {rate(o['hung'])}      goal 0 "
        f"{'met' if o['hung'] == 0 else 'NOT MET'}",
        "  recovery after a kill      " + (
            f"{fmt_interval(_iv(rec))} s, max {s['recovery_max_s']:.2f} s" if rec else "-")
        + f", not recovered {s['not_recovered']}      goal 0 "
        + ("met" if s["not_recovered"] == 0 else "NOT MET"),
    ]
    ln = s.get("learner")
    if ln:
        lines.append(f"  learner after chaos        lifted {ln['lifted']}/{ln['n']}, handle F1 "
                     f"{ln['handle_f1_mug']}; baseline lifted {ln.get('lifted_baseline')}, F1 "
                     f"{ln.get('handle_f1_baseline')}      goal: within the no-chaos range "
                     f"{'met' if ln['normal'] else ('NOT MET' if ln['normal'] is False else '-')}")
    lines.append("  by killed process: " + "; ".join(
        f"{v}: " + ", ".join(f"{k} {c}" for k, c in outs.items() if c)
        for v, outs in sorted(s["by_victim"].items())))
    for item in s["lost_items"]:
        lines.append(f"  LOST: {item}")
    for item in s.get("unverified", []):
        lines.append(f"  UNVERIFIED: {item}")
    for u in s["unclear"]:
        lines.append(f"  UNCLEAR: round {u['round']} {u['stage']} (killed {u['victim']}): "
                     f"{u['outcome']}: {u['message']}")
    print("\n".join(lines), file=file, flush=True)


def _iv(d: dict[str, Any]) -> Any:
    from orchestrator.stats import Interval

    return Interval(d["mean"], d["low"], d["high"], d["n"], d["method"])


def result_doc(out: dict[str, Any], command: str) -> dict[str, Any]:
    """The results file (bench/results.py's schema): one entry per round seed."""
    s = out["summary"]
    recs = out["chaos"]["rounds"]
    seeds = [r["seed"] for r in recs]

    def per(outcome: str) -> list[dict[str, int]]:
        return [{"seed": r["seed"], "k": int(r["outcome"] == outcome), "n": 1} for r in recs]

    figs: list[dict[str, Any]] = [
        {"name": "acknowledged writes lost", "kind": "text",
         "text": f"{s['lost']} of {s['acknowledged']}", "goal": "0", "met": s["lost"] == 0},
        {"name": "stages completed", "kind": "rate", "per_seed": per("completed")},
        {"name": "stages failed with a clear message", "kind": "rate",
         "per_seed": per("failed-clear")},
        {"name": "stages failed unclearly (traceback, no error)", "kind": "rate",
         "per_seed": per("failed-unclear"), "goal": "0",
         "met": s["outcomes"]["failed-unclear"] == 0},
        {"name": "stages hung past the deadline", "kind": "rate", "per_seed": per("hung"),
         "goal": "0", "met": s["outcomes"]["hung"] == 0}]
    rec = [{"seed": r["seed"], "value": float(r["recovery_s"])} for r in recs
           if r.get("recovery_s") is not None]
    if rec:
        figs.append({"name": "recovery: kill -> every process up and ready", "kind":
                     "continuous", "per_seed": rec, "unit": "s",
                     "goal": "every kill recovered", "met": s["not_recovered"] == 0})
    ln = s.get("learner")
    if ln:
        figs.append({"name": "learner after the chaos (autonomous lifted; handle F1, mug)",
                     "kind": "text", "text": f"lifted {ln['lifted']}/{ln['n']}, F1 "
                     f"{ln['handle_f1_mug']}; without chaos {ln.get('lifted_baseline')}, F1 "
                     f"{ln.get('handle_f1_baseline')}", "goal": "within the no-chaos range",
                     "met": ln["normal"]})
    figs.append({"name": "outcomes by killed process", "kind": "text", "text": "; ".join(
        f"{v}: " + ", ".join(f"{k} {n}" for k, n in c.items() if n)
        for v, c in s["by_victim"].items())})
    return {"id": "chaos", "title": f"Chaos: one process SIGKILLed in each of {len(recs)} "
            "stages", "section": "determinism", "paper": None, "goal": None,
            "command": command, "seeds": seeds, "figures": figs, "notes": None}


def measure(rounds: int, seed: int, baseline: bool, warmup: str, do_eval: bool,
            deadline_s: float, recovery_timeout_s: float, keep: Path | None = None
            ) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="scaffold_chaos_") as tmp:
        root = keep or Path(tmp)
        base = (run_stack(rounds, seed, root, False, warmup, do_eval, deadline_s,
                          recovery_timeout_s, sys.stderr) if baseline else None)
        chaos = run_stack(rounds, seed, root, True, warmup, do_eval, deadline_s,
                          recovery_timeout_s, sys.stderr)
    out = {"chaos": chaos, "baseline": base}
    out["summary"] = summarise(chaos, base)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench chaos", description=__doc__.split(
        "\n\n")[0])
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--seed", type=int, default=100, help="first round's seed (>= 100 for a "
                                                         "reported run)")
    ap.add_argument("--no-baseline", dest="baseline", action="store_false",
                    help="skip the same rounds without kills (the learner's reference)")
    ap.add_argument("--no-eval", dest="do_eval", action="store_false",
                    help="skip the learner's evaluation after the rounds")
    ap.add_argument("--warmup", choices=("full", "quick"), default="full",
                    help="quick: calibrate only (the test's)")
    ap.add_argument("--stage-deadline", type=float, default=180.0,
                    help="a stage still running this long after its start is a hang")
    ap.add_argument("--recovery-timeout", type=float, default=120.0)
    ap.add_argument("--keep", type=Path, help="keep the stacks' data and outputs here")
    ap.add_argument("--json", action="store_true", help="(the output is always JSON)")
    ap.add_argument("--record", action="store_true", help="store docs/results/chaos.json")
    args = ap.parse_args(argv)
    if not args.do_eval:
        args.baseline = False
    out = measure(args.rounds, args.seed, args.baseline, args.warmup, args.do_eval,
                  args.stage_deadline, args.recovery_timeout, args.keep)
    print(json.dumps(out, indent=2, default=str))
    print_summary(out["summary"])
    # the command as run, options and all (a figure must say what made it)
    record_if(args, lambda: result_doc(out, "python -m bench chaos " + " ".join(
        a for a in (argv if argv is not None else sys.argv[1:]) if a != "--record")))
    s = out["summary"]
    bad = s["lost"] or s["outcomes"]["failed-unclear"] or s["outcomes"]["hung"] or s[
        "not_recovered"]
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
