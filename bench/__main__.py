"""Run the benchmarks: ``python -m bench all``, or by name (bus control_loop perception ...).

Each benchmark runs with ``--json`` (every one prints its result as one JSON document, shown
as it runs), and the run writes ``runs/bench-<timestamp>/report.json``: every benchmark's
result, exit code and wall time, and the run's provenance (``--runs-dir``, ``--no-report``).

``python -m bench chaos [--rounds N --seed S]`` and ``python -m bench soak [--minutes M]``
take their own options and run only by name (bench/chaos.py, bench/soak.py).

``python -m bench results [--check]`` writes docs/results.md from docs/results/*.json (see
bench/results.py).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import importlib
import importlib.util
import io
import json
import sys
import time
import traceback
from pathlib import Path
from typing import Any, TextIO

BENCHES = ("bus", "control_loop", "perception", "detector", "planner", "imitation", "curriculum",
           "store", "memory", "access", "scaling", "hops")
# long runs with options of their own (``python -m bench chaos --rounds 40``), run by name only
LONG = ("chaos", "soak", "supervision")


class _Tee(io.TextIOBase):
    """Show a benchmark's output as it comes, and keep it to read its JSON result."""

    def __init__(self, shown: TextIO) -> None:
        self.shown = shown
        self.kept = io.StringIO()

    def write(self, text: str) -> int:
        self.shown.write(text)
        self.shown.flush()
        return self.kept.write(text)


def parse_result(text: str) -> Any:
    """The benchmark's JSON document: all of its output, else the last JSON object in it."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        pass
    dec = json.JSONDecoder()
    found: Any = None
    for i, ch in enumerate(text):
        if ch == "{" and (i == 0 or text[i - 1] == "\n"):
            try:
                found, _end = dec.raw_decode(text, i)
            except json.JSONDecodeError:
                continue
    return found if found is not None else {"output_tail": text[-2000:]}


def run_bench(name: str) -> dict[str, Any]:
    """One benchmark: its exit code, wall time and JSON result (never raises)."""
    tee = _Tee(sys.stdout)
    t0 = time.monotonic()
    error = None
    try:
        with contextlib.redirect_stdout(tee):
            rc = importlib.import_module(f"bench.{name}").main(["--json"])
    except Exception as exc:  # a broken benchmark is reported, and the run says so
        rc, error = 1, f"{type(exc).__name__}: {exc}"
        traceback.print_exc(file=sys.stderr)
    out: dict[str, Any] = {"rc": int(rc or 0), "wall_s": round(time.monotonic() - t0, 2),
                           "result": parse_result(tee.kept.getvalue())}
    if error is not None:
        out["error"] = error
    return out


def _run_dir(runs_dir: Path) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    for n in range(100):
        path = runs_dir / (f"bench-{stamp}" if n == 0 else f"bench-{stamp}-{n}")
        try:
            path.mkdir(parents=True, exist_ok=False)
        except FileExistsError:
            continue
        return path
    raise FileExistsError(f"cannot make a run directory under {runs_dir}")


def write_report(runs_dir: Path, argv: list[str], results: dict[str, dict], wall_s: float
                 ) -> Path:
    """runs/bench-<timestamp>/report.json (+ a short report.md headed FAILED on a failure)."""
    from orchestrator import provenance
    from orchestrator.report import jsonable

    failed = [n for n, r in results.items() if r["rc"]]
    status = "failure" if failed else "success"
    command = "python -m bench " + " ".join(argv)
    doc = {"kind": "bench", "benchmarks": list(results), "status": status, "command": command,
           "results": jsonable(results),
           "written": _dt.datetime.now().isoformat(timespec="seconds"),
           "provenance": jsonable(provenance.collect(
               argv=[sys.executable, "-m", "bench", *argv], seeds=None, wall_s=wall_s))}
    if failed:
        doc["error"] = f"failed: {', '.join(failed)}"
    run_dir = _run_dir(runs_dir)
    (run_dir / "report.json").write_text(json.dumps(doc, indent=2) + "\n")
    title = "# scaffold benchmarks" + (f" — FAILED ({', '.join(failed)})" if failed else "")
    lines = [title, "", f"`{command}`", "", "| benchmark | exit | wall (s) |",
             "| --- | --- | --- |"]
    lines += [f"| {n} | {r['rc']} | {r['wall_s']:.1f} |" for n, r in results.items()]
    (run_dir / "report.md").write_text("\n".join(lines) + "\n")
    return run_dir


_UMBRELLA = ("--runs-dir", "--no-report", "-h", "--help")


def main(argv: list[str]) -> int:
    if argv[:1] == ["results"]:
        from bench import results

        return results.main(argv[1:])
    if argv[:1] and argv[0] in LONG:  # its own options; never part of "all"
        return importlib.import_module(f"bench.{argv[0]}").main(argv[1:])
    own = [a for a in argv[1:] if a.startswith("-") and a.split("=")[0] not in _UMBRELLA]
    if argv[:1] and argv[0] in BENCHES and own:
        # one benchmark with options of its own (``python -m bench scaling --record``): it
        # runs as ``python -m bench.scaling --record`` does, without the umbrella's report
        return importlib.import_module(f"bench.{argv[0]}").main(argv[1:])
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", metavar="all|NAME|results",
                    help=f"benchmarks: {', '.join(BENCHES)}")
    ap.add_argument("--runs-dir", type=Path, default=Path("runs"))
    ap.add_argument("--no-report", action="store_true")
    args = ap.parse_args(argv)
    every = not args.names or args.names == ["all"]
    names = list(BENCHES) if every else args.names
    if every:  # a bench module not present in this version
        names = [n for n in names if importlib.util.find_spec(f"bench.{n}") is not None]
    for name in names:
        if name not in BENCHES:
            print(f"unknown benchmark {name!r}; choose from {', '.join(BENCHES)}, all or "
                  "results")
            return 2
    t0 = time.monotonic()
    results: dict[str, dict] = {}
    rc = 0
    for name in names:
        print(f"== bench.{name}", flush=True)
        results[name] = run_bench(name)
        rc = results[name]["rc"]
        if rc:
            break
    if not args.no_report:
        run_dir = write_report(args.runs_dir, argv, results, time.monotonic() - t0)
        print(f"report: {run_dir / 'report.json'}")
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
