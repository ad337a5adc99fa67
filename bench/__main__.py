"""Run the benchmarks: ``python -m bench all``, or by name (bus control_loop perception ...)."""

from __future__ import annotations

import importlib
import importlib.util
import sys

BENCHES = ("bus", "control_loop", "perception", "detector", "planner", "imitation", "curriculum")


def main(argv: list[str]) -> int:
    names = list(BENCHES) if not argv or argv == ["all"] else argv
    if not argv or argv == ["all"]:  # a bench another engineer has not delivered yet
        names = [n for n in names if importlib.util.find_spec(f"bench.{n}") is not None]
    for name in names:
        if name not in BENCHES:
            print(f"unknown benchmark {name!r}; choose from {', '.join(BENCHES)} or all")
            return 2
    for name in names:
        print(f"== bench.{name}", flush=True)
        rc = importlib.import_module(f"bench.{name}").main([])
        if rc:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
