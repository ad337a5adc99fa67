"""A run is a function of its seed: the same commands on fresh data dirs, idle and beside
CPU burners, must print the same results.

Each pass starts its own stack (compose, detached, its own namespace, port and data dir),
runs the scenario's commands with ``--json``, stops the stack. The second pass runs with
``--burners`` busy-loop processes on the machine (bounded: each stops by itself after
``--burn-limit-s``, and is killed by its pid when the pass ends). The JSON documents are
compared after dropping the fields that are wall-clock measurements (named in the output);
every other number must be equal.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bench.stackrun import task_doc

# fields that measure wall time or name a run's own directory, not what the robot did
WALL_KEYS = frozenset({"wall_s", "run_dir", "written", "plan_time_s", "wall_time_s",
                       "elapsed_wall_s", "provenance"})

SCENARIOS: dict[str, list[list[str]]] = {
    # one guided grasp (calibrating first, as the stage does on a fresh data dir) and one
    # autonomous grasp at a yaw the training did not use
    "grasp": [["run", "guided-grasp", "--orientations", "1"],
              ["run", "autonomous-grasp", "--eval-yaws", "170"]],
    # the same, shorter (the suite's): a wrench model from 12 poses instead of 30, the
    # coarse camera grid (9 poses), one try
    "grasp-short": [["run", "calibrate", "--wrench-poses", "12", "--camera-grid", "coarse"],
                    ["run", "guided-grasp", "--orientations", "1"],
                    ["run", "autonomous-grasp", "--eval-yaws", "170", "--grasp-retries", "0"]],
    # a short exploration, the fig8 demonstration observed, imitated once
    "fig8": [["run", "explore", "--trials", "8"],
             ["imitate", "--demo", "fig8", "--mode", "imitation"]],
}


def strip_wall(obj: Any) -> Any:
    """The document without wall-clock fields (recursively)."""
    if isinstance(obj, dict):
        return {k: strip_wall(v) for k, v in obj.items() if k not in WALL_KEYS}
    if isinstance(obj, list):
        return [strip_wall(v) for v in obj]
    return obj


def diff(a: Any, b: Any, path: str = "") -> list[str]:
    """Every leaf where two documents differ, as 'path: a != b'."""
    if isinstance(a, dict) and isinstance(b, dict):
        out: list[str] = []
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only in {'second' if k not in a else 'first'}")
            else:
                out += diff(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} items != {len(b)}"]
        out = []
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            out += diff(x, y, f"{path}[{i}]")
        return out
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def leaves(obj: Any) -> int:
    """How many numbers, strings and flags a document holds (what the comparison covers)."""
    if isinstance(obj, dict):
        return sum(leaves(v) for v in obj.values())
    if isinstance(obj, list):
        return sum(leaves(v) for v in obj)
    return 1


def _burn(limit_s: float) -> subprocess.Popen:
    code = f"import time\nt=time.monotonic()+{limit_s}\nwhile time.monotonic()<t: pass\n"
    return subprocess.Popen([sys.executable, "-c", code])


def run_pass(cmds: Sequence[Sequence[str]], seed: int, *, port: int, ns: str,
             data_dir: Path, burners: int = 0, burn_limit_s: float = 1800.0,
             timeout_s: float = 1800.0) -> dict[str, Any]:
    """One pass of the scenario on a fresh stack; the stages' JSON documents and timings."""
    endpoint = f"tcp/127.0.0.1:{port}"
    common = ["--ns", ns, "--endpoint", endpoint, "--data-dir", str(data_dir)]
    cli = [sys.executable, "-m", "orchestrator.cli"]
    env = dict(os.environ)
    burn = [_burn(burn_limit_s) for _ in range(burners)]
    docs: list[Any] = []
    t0 = time.monotonic()
    try:
        subprocess.run([*cli, "up", "--detach", *common], check=True, env=env,
                       stdout=subprocess.DEVNULL, timeout=300)
        try:
            for cmd in cmds:
                full = [*cli, *cmd, *common, "--no-launch", "--json", "--seed", str(seed),
                        "--runs-dir", str(data_dir / "runs")]
                res = subprocess.run(full, capture_output=True, text=True, env=env,
                                     timeout=timeout_s)
                (data_dir / f"{cmd[1] if cmd[0] == 'run' else cmd[0]}.err").write_text(
                    res.stderr)
                doc = task_doc(res.returncode, res.stdout)
                if doc is None:
                    docs.append({"command": cmd, "exit_code": res.returncode,
                                 "error": res.stderr.strip().splitlines()[-1:]})
                    continue
                docs.append(doc)
            sim = subprocess.run([*cli, "state", "sim", *common, "--no-launch", "--json"],
                                 capture_output=True, text=True, env=env, timeout=60)
            state = json.loads(sim.stdout) if sim.returncode == 0 else {}
        finally:
            subprocess.run([*cli, "down", *common], env=env, stdout=subprocess.DEVNULL,
                           timeout=300)
    finally:
        for p in burn:
            p.kill()
            p.wait()
    return {"docs": docs, "wall_s": round(time.monotonic() - t0, 1), "burners": burners,
            "sim": {k: state.get(k) for k in ("tick", "uncommanded_steps", "long_waits",
                                              "stalled", "holds", "stale_commands")}}


def measure(scenario: str, seed: int, burners: int = 2, port: int = 7701,
            keep: Path | None = None) -> dict[str, Any]:
    cmds = SCENARIOS[scenario]
    with tempfile.TemporaryDirectory(prefix="scaffold_det_") as tmp:
        root = keep or Path(tmp)
        idle = run_pass(cmds, seed, port=port, ns=f"det-{scenario}-idle",
                        data_dir=root / "idle")
        busy = run_pass(cmds, seed, port=port + 1, ns=f"det-{scenario}-busy",
                        data_dir=root / "busy", burners=burners)
    a, b = strip_wall(idle["docs"]), strip_wall(busy["docs"])
    d = diff(a, b)
    return {"scenario": scenario, "seed": seed, "commands": [" ".join(c) for c in cmds],
            "identical": not d, "differences": d[:50], "n_differences": len(d),
            "n_compared": leaves(a), "burners": burners,
            "ignored_wall_clock_fields": sorted(WALL_KEYS),
            "idle": {k: v for k, v in idle.items() if k != "docs"},
            "busy": {k: v for k, v in busy.items() if k != "docs"},
            "results": a}


def compare_sweeps(dirs: Sequence[Path]) -> dict[str, Any]:
    """The same trials of several sweeps (other worker counts, other load): every stage
    JSON of every seed they share, compared as above."""
    runs = []
    for d in dirs:
        summary = json.loads((Path(d) / "summary.json").read_text())
        runs.append({"dir": str(d), "wall_s": summary.get("wall_s"),
                     "trials": {t["trial_id"]: t for t in summary["trials"]
                                if t["status"] == "done"}})
    shared = sorted(set.intersection(*(set(r["trials"]) for r in runs)))
    diffs: list[str] = []
    n = 0
    for tid in shared:
        docs = []
        for r in runs:
            tdir = Path(r["trials"][tid]["dir"])
            docs.append({p.stem: strip_wall(json.loads(p.read_text()))
                         for p in sorted(tdir.glob("*.json")) if p.stem != "result"})
        n += leaves(docs[0])
        for other in docs[1:]:
            diffs += [f"{tid}{x}" for x in diff(docs[0], other)]
    return {"sweeps": [r["dir"] for r in runs], "trials": shared, "n_compared": n,
            "n_differences": len(diffs), "differences": diffs[:50],
            "identical": bool(shared) and not diffs}


def result_doc(out: dict[str, Any], command: str) -> dict[str, Any]:
    """The measurement as a docs/results group (bench/results.py's schema)."""
    seed = int(out["seed"])
    busy, idle = out["busy"], out["idle"]
    return {
        "id": f"determinism_{out['scenario'].replace('-', '_')}",
        "title": f"Same seed, idle against {out['burners']} CPU burners: "
                 + "; ".join(out["commands"]),
        "section": "determinism", "paper": None,
        "goal": "identical --json results (an empty diff); 0 steps without a command",
        "command": command.replace(" --record", ""), "seeds": [seed],
        "figures": [
            {"name": "numbers that differ between the idle and the loaded pass", "kind": "text",
             "text": f"{out['n_differences']} of {out['n_compared']} compared values "
                     + ("(identical)" if out["identical"] else "(differ)"),
             "met": bool(out["identical"])},
            {"name": "lockstep steps without a command, loaded pass", "kind": "continuous",
             "per_seed": [{"seed": seed, "value": float(busy["sim"]["uncommanded_steps"])}],
             "goal": "0", "met": busy["sim"]["uncommanded_steps"] == 0},
            {"name": "long waits for a command (> 2 s), loaded pass", "kind": "continuous",
             "per_seed": [{"seed": seed, "value": float(busy["sim"]["long_waits"])}]},
            {"name": "wall time idle / loaded", "kind": "text",
             "text": f"{idle['wall_s']:g} s / {busy['wall_s']:g} s; final tick "
                     f"{idle['sim']['tick']} / {busy['sim']['tick']}"}],
        "notes": "Wall-clock fields are left out of the comparison: "
                 + ", ".join(out["ignored_wall_clock_fields"]) + "."}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.determinism", description=__doc__)
    ap.add_argument("--scenario", choices=sorted(SCENARIOS), default="grasp")
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--burners", type=int, default=2)
    ap.add_argument("--port", type=int, default=7701)
    ap.add_argument("--keep", type=Path, help="keep both passes' data dirs here")
    ap.add_argument("--json", action="store_true", help="(the output is always JSON)")
    ap.add_argument("--record", action="store_true",
                    help="store the figure as docs/results/determinism_<scenario>.json")
    ap.add_argument("--compare-sweeps", nargs="+", type=Path, metavar="DIR",
                    help="instead: compare the shared trials of these sweep directories")
    args = ap.parse_args(argv)
    if args.compare_sweeps:
        cmp = compare_sweeps(args.compare_sweeps)
        print(json.dumps(cmp, indent=2))
        return 0 if cmp["identical"] else 1
    out = measure(args.scenario, args.seed, args.burners, args.port, args.keep)
    print(json.dumps(out, indent=2))
    if args.record:
        from bench.record import write

        print(write(result_doc(out, " ".join(["python -m bench.determinism", *(argv or
                                                                            sys.argv[1:])]))),
              file=sys.stderr)
    return 0 if out["identical"] else 1


if __name__ == "__main__":
    sys.exit(main())
