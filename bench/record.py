"""Store a measurement as a docs/results/<id>.json file (the input of docs/results.md).

A measurement's own output (a sweep's summary.json, bench.determinism's or bench.idle's
JSON) is turned into the result schema of bench/results.py here, so no figure is typed by
hand: ``python -m bench.record sweep runs/sweep-X/summary.json --id grasp_sweep ...``.
The commit and date are the measured run's (its provenance) where it has one.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import re
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bench.results import RESULTS_DIR, validate

ROOT = Path(__file__).resolve().parents[1]


def _head() -> str:
    out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                         text=True, check=False)
    return out.stdout.strip() or "0000000"


def write(doc: dict[str, Any], out_dir: Path = RESULTS_DIR) -> Path:
    """Validate a result group (bench.results' schema) and store it as <id>.json."""
    doc.setdefault("commit", _head())
    doc.setdefault("date", _dt.date.today().isoformat())
    doc.setdefault("dev_seeds", any(int(s) < 100 for s in doc.get("seeds", [])))
    path = Path(out_dir) / f"{doc['id']}.json"
    validate(doc, str(path))
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def command_line(prog: str, argv: Sequence[str] | None) -> str:
    """The bench's command as run, without ``--before FILE``/``--before-commit REV`` (a
    local file of an earlier commit's run: the notes say how it was made)."""
    args = list(sys.argv[1:] if argv is None else argv)
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
            continue
        if a in ("--before", "--before-commit"):
            skip = True
            continue
        if a.startswith(("--before=", "--before-commit=")):
            continue
        out.append(a)
    return " ".join([prog, *out])


BEFORE_NOTE = ("'before' figures: the same bench at that commit, run just before on the same "
               "machine (`git worktree add /tmp/before REV && PYTHONPATH=/tmp/before python -m "
               "BENCH --json`), its output passed with --before")


def record_if(args: argparse.Namespace, make: Any) -> None:
    """A bench's ``--record``: store the result group ``make()`` builds, say where (stderr)."""
    if getattr(args, "record", False):
        print(write(make()), file=sys.stderr)


def _figure_key(name: str) -> str:
    """A figure's name without its parenthesised details (seed ranges change between runs)."""
    return re.sub(r"\s*\([^()]*\)", "", name).strip()


def _summary(fig: dict[str, Any]) -> str:
    per = fig.get("per_seed") or []
    if fig.get("kind") == "rate":
        k, n = sum(int(p["k"]) for p in per), sum(int(p["n"]) for p in per)
        return f"{k}/{n} (" + ", ".join(f"{p['seed']}: {p['k']}/{p['n']}" for p in per) + ")"
    return ", ".join(f"{p['seed']}: {p['value']}" for p in per)


def earlier_notes(figs: list[dict[str, Any]], earlier: dict[str, Any]) -> None:
    """Each figure's value in an earlier version's result group, in its note: the same
    figure from the same bench, so a change shows beside the figure."""
    old = {_figure_key(f["name"]): f for f in earlier.get("figures", [])}
    stamp = f"{earlier.get('commit', '?')}, {earlier.get('date', '?')}"
    for f in figs:
        prev = old.get(_figure_key(f["name"]))
        if prev is not None:
            text = f"earlier ({stamp}): {_summary(prev)}"
            f["note"] = f"{f['note']}; {text}" if f.get("note") else text


def from_sweep(summary: dict[str, Any], only: Sequence[str] | None = None) -> list[dict]:
    """The sweep's figures (rates as k/n per seed, values per seed) in the result schema."""
    figs = []
    for f in summary.get("figures", []):
        if only and f["id"] not in only:
            continue
        grid = f.get("grid_label")
        label = f"{f['stage']}: {f['name']}" + (f" ({grid})" if grid and grid != "-" else "")
        if f["kind"] == "rate":
            per = [{"seed": int(e["seed"]), "k": int(e["k"]), "n": int(e["n"])}
                   for e in f["per_seed"]]
            figs.append({"name": label, "kind": "rate", "per_seed": per})
        elif f["kind"] in ("value", "continuous"):
            per = [{"seed": int(e["seed"]), "value": float(e["value"])} for e in f["per_seed"]]
            figs.append({"name": label, "kind": "continuous", "per_seed": per,
                         "unit": "s" if f["name"].endswith("wall_s") else None})
    return figs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.record", description=__doc__)
    sub = ap.add_subparsers(dest="kind", required=True)
    p = sub.add_parser("sweep", help="a scaffold sweep's summary.json")
    p.add_argument("summary", type=Path)
    p.add_argument("--only", default="", help="comma-separated figure ids (stage:name)")
    p.add_argument("--extra-json", default="{}", help="more figures/fields as JSON")
    p.add_argument("--figure", action="append", default=[], metavar="ID:FIELD=TEXT",
                   help="a field of one figure, e.g. 'autonomous-grasp:lifted:goal=>= 80 %%'")
    for q in (p,):
        q.add_argument("--id", required=True)
        q.add_argument("--title", required=True)
        q.add_argument("--section", required=True)
        q.add_argument("--command", required=True)
        q.add_argument("--paper")
        q.add_argument("--goal")
        q.add_argument("--notes")
    p = sub.add_parser("doc", help="a whole result group given as JSON (figures computed "
                                   "by a bench module), validated and stored")
    p.add_argument("json", type=Path)
    args = ap.parse_args(argv)
    if args.kind == "doc":
        print(write(json.loads(args.json.read_text())))
        return 0
    summary = json.loads(args.summary.read_text())
    only = [x for x in args.only.split(",") if x]
    prov = summary.get("provenance") or {}
    git = prov.get("git") or {}
    doc: dict[str, Any] = {
        "id": args.id, "title": args.title, "section": args.section, "paper": args.paper,
        "goal": args.goal, "command": args.command,
        "seeds": sorted({int(t["seed"]) for t in summary.get("trials", [])}),
        "figures": from_sweep(summary, only), "notes": args.notes}
    if git.get("commit"):
        doc["commit"] = git["commit"]
    for item in args.figure:
        fid, _, rest = item.rpartition(":")
        field, _, text = rest.partition("=")
        name = fid.replace(":", ": ", 1)
        hit = [f for f in doc["figures"] if f["name"] == name]
        if not hit or field not in ("goal", "note", "paper"):
            raise SystemExit(f"--figure {item!r}: no figure {name!r} or field not goal/note")
        if field == "paper":
            hit[0]["note"] = f"paper: {text}" + (f"; {hit[0]['note']}" if hit[0].get("note")
                                                  else "")
        else:
            hit[0][field] = text
    extra = json.loads(args.extra_json)
    doc["figures"] += extra.pop("figures", [])
    doc.update(extra)
    print(write(doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
