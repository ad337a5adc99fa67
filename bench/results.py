"""docs/results.md, generated from the stored result files docs/results/*.json.

The README's figures must be traceable to a measurement: each figure group is one JSON file
(written once by whoever measured it, with the command that reproduces it), and this module
alone turns them into docs/results.md. ``python -m bench results`` writes it;
``python -m bench results --check`` exits 1 with a diff when the stored file is stale (a
unit test runs the same comparison).

Schema of a docs/results/<id>.json file (one JSON object; unknown keys are errors, so a
typo cannot silently drop a field)::

    {
      "id":        str, unique over the files (the file's stem by convention),
      "title":     str, what the group measures,
      "section":   str, "determinism" | "grasp" | "imitation" | "performance" (others sort
                   after these, alphabetically),
      "paper":     str | null, the paper's figure for comparison (optional),
      "goal":      str | null, the group's goal, shown beside its first figure (optional;
                   a figure's own goal wins),
      "command":   str, the exact command that reproduces the group,
      "commit":    str, the git commit measured (7-40 lower-case hex digits),
      "date":      "YYYY-MM-DD", when it was measured,
      "seeds":     [int, ...], the seeds run; empty for a group without seeds (timings),
                   whose per_seed "seed" is then just the repetition's index,
      "dev_seeds": bool, true if measured on development seeds (< 100),
      "figures": [                       # at least one
        {
          "name": str,
          "kind": "rate" | "continuous" | "text",
          "per_seed": [{"seed": int, "k": int, "n": int}, ...]    # kind rate (0 <= k <= n)
                    | [{"seed": int, "value": float}, ...],       # kind continuous (finite)
          "text":  str,                                           # kind text instead
          "unit":  str | null, "goal": str | null, "met": bool | null,
          "note":  str | null                                     # all four optional
        }
      ],
      "notes":     str | null (optional)
    }

A rate is pooled over its seeds (sum k / sum n) with the Wilson 95 % interval; a continuous
figure is the mean over its seeds with the Student-t 95 % interval (orchestrator/stats.py,
the same intervals a sweep reports). Held-out discipline: figures are reported on seeds >=
100; a group measured on seeds < 100 must say ``"dev_seeds": true`` and is flagged.
The output is deterministic: sections in the order above, groups by id, no timestamps but
the files' own dates.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import difflib
import json
import math
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from orchestrator.stats import Interval, fmt_interval, pooled_rate, t_interval

ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = ROOT / "docs" / "results"
OUTPUT = ROOT / "docs" / "results.md"
COMMAND = "python -m bench results"
SECTIONS = ("determinism", "grasp", "imitation", "performance")
DEV_SEED_LIMIT = 100
KINDS = ("rate", "continuous", "text")

_TOP_REQUIRED = ("id", "title", "section", "command", "commit", "date", "seeds", "dev_seeds",
                 "figures")
_TOP_OPTIONAL = ("paper", "goal", "notes")
_FIG_REQUIRED = ("name", "kind")
_FIG_OPTIONAL = ("per_seed", "text", "unit", "goal", "met", "note")
_COMMIT_RE = re.compile(r"^[0-9a-f]{7,40}$")
_DATE_RE = re.compile(r"^\d{4}-\d{2}-\d{2}$")


class ResultsError(ValueError):
    """A stored result file is malformed; the message names the file and the field."""

    def __init__(self, path: Path | str, field: str, message: str) -> None:
        super().__init__(f"{path}: {field}: {message}")
        self.path = str(path)
        self.field = field


# --- validation ------------------------------------------------------------------------------


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x: Any) -> bool:
    return (isinstance(x, (int, float)) and not isinstance(x, bool)
            and math.isfinite(float(x)))


def _keys(path: Path, where: str, obj: Mapping[str, Any], required: Sequence[str],
          optional: Sequence[str]) -> None:
    for k in required:
        if k not in obj:
            raise ResultsError(path, f"{where}{k}", "missing")
    extra = sorted(set(obj) - set(required) - set(optional))
    if extra:
        raise ResultsError(path, f"{where}{extra[0]}", "unknown field (see bench/results.py)")


def _str(path: Path, field: str, v: Any, *, nullable: bool = False) -> None:
    if v is None and nullable:
        return
    if not isinstance(v, str) or not v.strip():
        want = "a non-empty string" + (" or null" if nullable else "")
        raise ResultsError(path, field, f"want {want}, got {v!r}")


def _per_seed(path: Path, where: str, kind: str, rows: Any, seeds: Sequence[int]) -> None:
    if not isinstance(rows, list) or not rows:
        raise ResultsError(path, f"{where}per_seed", f"a {kind} figure wants a non-empty list")
    seen: set[int] = set()
    for i, row in enumerate(rows):
        at = f"{where}per_seed[{i}]"
        if not isinstance(row, dict):
            raise ResultsError(path, at, f"want an object, got {row!r}")
        names = ("seed", "k", "n") if kind == "rate" else ("seed", "value")
        _keys(path, f"{at}.", row, names, ())
        seed = row["seed"]
        if not _is_int(seed):
            raise ResultsError(path, f"{at}.seed", f"want an integer, got {seed!r}")
        if seed in seen:
            raise ResultsError(path, f"{at}.seed", f"seed {seed} listed twice")
        seen.add(seed)
        if seeds and seed not in seeds:
            raise ResultsError(path, f"{at}.seed", f"seed {seed} is not in the group's seeds")
        if kind == "rate":
            k, n = row["k"], row["n"]
            if not _is_int(n) or n <= 0:
                raise ResultsError(path, f"{at}.n", f"want an integer > 0, got {n!r}")
            if not _is_int(k) or not 0 <= k <= n:
                raise ResultsError(path, f"{at}.k", f"want an integer in [0, n={n}], got {k!r}")
        elif not _is_num(row["value"]):
            raise ResultsError(path, f"{at}.value", f"want a finite number, got {row['value']!r}")


def _figure(path: Path, i: int, fig: Any, seeds: Sequence[int]) -> dict[str, Any]:
    where = f"figures[{i}]."
    if not isinstance(fig, dict):
        raise ResultsError(path, f"figures[{i}]", f"want an object, got {fig!r}")
    _keys(path, where, fig, _FIG_REQUIRED, _FIG_OPTIONAL)
    _str(path, f"{where}name", fig["name"])
    kind = fig["kind"]
    if kind not in KINDS:
        raise ResultsError(path, f"{where}kind", f"want one of {', '.join(KINDS)}, got {kind!r}")
    if kind == "text":
        _str(path, f"{where}text", fig.get("text"))
        if "per_seed" in fig:
            raise ResultsError(path, f"{where}per_seed", "a text figure has no per_seed")
    else:
        if "text" in fig:
            raise ResultsError(path, f"{where}text", f"a {kind} figure has no text")
        _per_seed(path, where, kind, fig.get("per_seed"), seeds)
    for k in ("unit", "goal", "note"):
        _str(path, f"{where}{k}", fig.get(k), nullable=True)
    if fig.get("met") is not None and not isinstance(fig["met"], bool):
        raise ResultsError(path, f"{where}met", f"want true, false or null, got {fig['met']!r}")
    return {k: fig.get(k) for k in (*_FIG_REQUIRED, *_FIG_OPTIONAL)}


def validate(doc: Any, path: Path | str) -> dict[str, Any]:
    """The file's document, checked field by field (ResultsError names the first bad one)."""
    path = Path(path)
    if not isinstance(doc, dict):
        raise ResultsError(path, "(top)", f"want a JSON object, got {type(doc).__name__}")
    _keys(path, "", doc, _TOP_REQUIRED, _TOP_OPTIONAL)
    for k in ("id", "title", "section", "command"):
        _str(path, k, doc[k])
    for k in ("paper", "goal", "notes"):
        _str(path, k, doc.get(k), nullable=True)
    if not isinstance(doc["commit"], str) or not _COMMIT_RE.match(doc["commit"]):
        raise ResultsError(path, "commit", f"want 7-40 lower-case hex digits, got "
                                           f"{doc['commit']!r}")
    date = doc["date"]
    try:
        if not isinstance(date, str) or not _DATE_RE.match(date):
            raise ValueError
        _dt.date.fromisoformat(date)
    except ValueError:
        raise ResultsError(path, "date", f"want YYYY-MM-DD, got {date!r}") from None
    seeds = doc["seeds"]
    if not isinstance(seeds, list) or not all(_is_int(s) for s in seeds):
        raise ResultsError(path, "seeds", f"want a list of integers, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        raise ResultsError(path, "seeds", "a seed is listed twice")
    if not isinstance(doc["dev_seeds"], bool):
        raise ResultsError(path, "dev_seeds", f"want true or false, got {doc['dev_seeds']!r}")
    if any(s < DEV_SEED_LIMIT for s in seeds) and not doc["dev_seeds"]:
        raise ResultsError(path, "dev_seeds", f"seeds below {DEV_SEED_LIMIT} are development "
                                              "seeds: say \"dev_seeds\": true")
    figs = doc["figures"]
    if not isinstance(figs, list) or not figs:
        raise ResultsError(path, "figures", "want a non-empty list")
    out = {k: doc.get(k) for k in (*_TOP_REQUIRED, *_TOP_OPTIONAL)}
    out["figures"] = [_figure(path, i, f, seeds) for i, f in enumerate(figs)]
    out["file"] = path.name
    return out


def load(directory: Path = RESULTS_DIR) -> list[dict[str, Any]]:
    """Every docs/results/*.json, validated, in output order; a missing directory is empty."""
    docs: list[dict[str, Any]] = []
    ids: dict[str, str] = {}
    for path in sorted(Path(directory).glob("*.json")):
        try:
            raw = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ResultsError(path, "(file)", f"not JSON: {exc}") from None
        doc = validate(raw, path)
        if doc["id"] in ids:
            raise ResultsError(path, "id", f"{doc['id']!r} is also the id of {ids[doc['id']]}")
        ids[doc["id"]] = path.name
        docs.append(doc)
    return sorted(docs, key=lambda d: (_section_rank(d["section"]), d["id"]))


# --- rendering --------------------------------------------------------------------------------


def _section_rank(section: str) -> tuple[int, str]:
    return (SECTIONS.index(section), "") if section in SECTIONS else (len(SECTIONS), section)


def _digits(iv: Interval) -> int:
    """Three significant figures of the mean (at most 4 decimals)."""
    m = max(abs(iv.mean), abs(iv.high - iv.low) / 10, 1e-12)
    return int(min(4, max(0, 2 - math.floor(math.log10(m)))))


def measured(fig: Mapping[str, Any]) -> str:
    """'0.80 [0.49, 0.94] (8/10)' for a rate, '12.3 [11.0, 13.6] ms' for a continuous one."""
    if fig["kind"] == "text":
        return str(fig["text"])
    rows = fig["per_seed"]
    if fig["kind"] == "rate":
        ks, ns = [r["k"] for r in rows], [r["n"] for r in rows]
        return f"{fmt_interval(pooled_rate(ks, ns))} ({sum(ks)}/{sum(ns)})"
    iv = t_interval([float(r["value"]) for r in rows])
    unit = f" {fig['unit']}" if fig.get("unit") else ""
    text = fmt_interval(iv, digits=_digits(iv)) + unit
    return text + (" (n=1)" if iv.n == 1 else "")


def seeds_text(seeds: Sequence[int]) -> str:
    """'10 (100-109)'; '-' for a figure without seeds."""
    if not seeds:
        return "-"
    lo, hi = min(seeds), max(seeds)
    gaps = "" if hi - lo + 1 == len(seeds) else ", not contiguous"
    return f"{len(seeds)} ({lo}-{hi}{gaps})" if lo != hi else f"1 ({lo})"


def _fig_seeds(doc: Mapping[str, Any], fig: Mapping[str, Any]) -> list[int]:
    """The seeds behind a figure (none for a group without seeds)."""
    if not doc["seeds"]:
        return []
    return sorted(r["seed"] for r in fig["per_seed"]) if fig.get("per_seed") else doc["seeds"]


def _seeds_cell(doc: Mapping[str, Any], fig: Mapping[str, Any]) -> str:
    seeds = _fig_seeds(doc, fig)
    if not seeds and fig.get("per_seed"):
        text = f"none ({len(fig['per_seed'])} runs)"
    else:
        text = seeds_text(seeds)
    return text + (" **dev seeds**" if _dev(doc, seeds) else "")


def _cell(text: Any) -> str:
    return "-" if text is None or text == "" else str(text).replace("|", "\\|").replace(
        "\n", " ")


def _goal(doc: Mapping[str, Any], fig: Mapping[str, Any], first: bool) -> str:
    goal = fig.get("goal") or (doc.get("goal") if first else None)
    met = fig.get("met")
    verdict = "" if met is None else (" (met)" if met else " (**not met**)")
    return _cell(goal) + verdict if goal or verdict else "-"


def _dev(doc: Mapping[str, Any], seeds: Sequence[int]) -> bool:
    return bool(doc["dev_seeds"]) or any(s < DEV_SEED_LIMIT for s in seeds)


def render(docs: Sequence[Mapping[str, Any]]) -> str:
    """The whole of docs/results.md for these (validated, ordered) documents."""
    lines = ["# Results", "",
             f"Generated by `{COMMAND}` from the stored result files `docs/results/*.json` "
             "(one per figure group; their schema is at the top of `bench/results.py`). Do not "
             f"edit by hand: change or add a result file and run `{COMMAND}`; "
             f"`{COMMAND} --check` fails when this file is stale.", "",
             f"Held-out discipline: figures are reported on seeds >= {DEV_SEED_LIMIT}; seeds < "
             f"{DEV_SEED_LIMIT} were used for development. A figure measured on development "
             "seeds is flagged **dev seeds**.", "",
             "Rates are pooled over seeds with the Wilson 95 % interval, `mean [low, high] "
             "(k/n)`; continuous figures are the mean over seeds with the Student-t 95 % "
             "interval.", ""]
    if not docs:
        lines += ["No figures are stored yet: add a `docs/results/<id>.json` per figure group "
                  f"(the schema is in `bench/results.py`) and run `{COMMAND}`.", ""]
        return "\n".join(lines)
    section = None
    notes: list[str] = []

    def flush() -> None:
        if notes:
            lines.extend(["", *notes])
            notes.clear()
        lines.append("")

    for doc in docs:
        if doc["section"] != section:
            if section is not None:
                flush()
            section = doc["section"]
            lines += [f"## {section[:1].upper()}{section[1:]}", "",
                      "| figure | paper | goal | measured | seeds | commit | command |",
                      "| --- | --- | --- | --- | --- | --- | --- |"]
        commit = f"`{doc['commit'][:10]}` {doc['date']}"
        for i, fig in enumerate(doc["figures"]):
            lines.append(f"| {_cell(doc['title'])}: {_cell(fig['name'])} | "
                         f"{_cell(doc.get('paper'))} | {_goal(doc, fig, i == 0)} | "
                         f"{_cell(measured(fig))} | {_seeds_cell(doc, fig)} | {commit} | "
                         f"`{_cell(doc['command'])}` |")
            if fig.get("note"):
                notes.append(f"- {doc['title']}, {fig['name']}: {fig['note']}")
        if doc.get("notes"):
            notes.append(f"- {doc['title']} (`{doc['id']}`): {doc['notes']}")
    flush()
    return "\n".join(lines)


def generate(directory: Path = RESULTS_DIR) -> str:
    return render(load(directory))


def main(argv: list[str] | None = None) -> int:
    """`python -m bench results [--check]`: write docs/results.md, or check it is current."""
    ap = argparse.ArgumentParser(prog="python -m bench results")
    ap.add_argument("--check", action="store_true",
                    help="exit 1 with a diff if the stored docs/results.md is stale")
    ap.add_argument("--dir", type=Path, default=RESULTS_DIR, help="the result files")
    ap.add_argument("--out", type=Path, default=OUTPUT, help="the generated markdown")
    args = ap.parse_args(argv)
    try:
        docs = load(args.dir)
    except ResultsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    text = render(docs)
    if args.check:
        old = args.out.read_text() if args.out.is_file() else ""
        if old == text:
            print(f"{args.out} is up to date")
            return 0
        sys.stdout.writelines(difflib.unified_diff(
            old.splitlines(keepends=True), text.splitlines(keepends=True),
            f"{args.out} (stored)", f"{args.out} (from {args.dir})"))
        print(f"\n{args.out} is stale: run `{COMMAND}`")
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out} ({sum(len(d['figures']) for d in docs)} figures from "
          f"{len(docs)} files)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
