"""The shape every benchmark's command line shares: its options, ``run``, a readable summary
unless ``--json``, then the result as one JSON document on the last line (what ``python -m
bench`` reads)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import Any


def bench_main(prog: str, doc: str | None, argv: list[str] | None,
               options: Callable[[argparse.ArgumentParser], None],
               run: Callable[[argparse.Namespace], dict[str, Any]],
               describe: Callable[[dict[str, Any]], list[str]]) -> int:
    ap = argparse.ArgumentParser(prog=prog, description=doc)
    options(ap)
    ap.add_argument("--json", action="store_true", help="print only the JSON")
    args = ap.parse_args(argv)
    out = run(args)
    if not args.json:
        print("\n".join(describe(out)))
    print(json.dumps(out))
    return 0
