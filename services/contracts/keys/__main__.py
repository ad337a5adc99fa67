"""The key space as markdown, generated from the schemas the services validate with.

``python -m services.contracts.keys`` prints the key table;
``python -m services.contracts.keys --write docs/keys.md`` regenerates docs/keys.md;
``python -m services.contracts.keys --check docs/keys.md`` exits 1 when that file is stale.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.contracts.access import publisher
from services.contracts.keys import all_keys

REGENERATE = "python -m services.contracts.keys --write docs/keys.md"


def key_table() -> str:
    kinds = {"pub": "publishes", "sub": "subscribes", "query": "answers"}
    rows = ["| key (under `scaffold/<ns>/`) | who | kind | payload in | payload out | notes |",
            "| --- | --- | --- | --- | --- | --- |"]
    keys = all_keys()
    shared = [k for k in keys if k.path in ("health", "state")]
    for path in ("health", "state"):
        k = next(k for k in shared if k.path == path)
        cout = k.schema_out.describe() if k.schema_out is not None else "the service's state map"
        rows.append(f"| `<service>/{path}` | every service | answers | {{}} | {cout} | {k.doc} |")
    for k in sorted((k for k in keys if k not in shared),
                    key=lambda k: (k.path.split("/")[0] != "robot", k.service, k.path, k.kind)):
        who = publisher(k.service, k.path) if k.kind == "pub" else k.service
        cin = k.schema_in.describe() if k.schema_in is not None else ""
        cout = k.schema_out.describe() if k.schema_out is not None else ""
        rows.append(
            f"| `{k.service}/{k.path}` | {who} | {kinds.get(k.kind, k.kind)} | {cin} | {cout} |"
            f" {k.doc} |"
        )
    return "\n".join(rows)


def keys_doc() -> str:
    """The whole of docs/keys.md: a short header, then the key table."""
    head = [
        "# Key space",
        "",
        f"Generated from the schemas (`services/contracts/keys/`) by `{REGENERATE}`; do not",
        "edit by hand. `tests/unit/test_readme.py` fails when this file is stale.",
        "",
        "Every key is `scaffold/<ns>/<service>/<path>`; every service answers `health` and",
        "`state` and holds the liveliness token `scaffold/<ns>/alive/<service>/<zenoh id>`",
        "while up. Who may publish, answer and ask what: [deploy.md](deploy.md).",
        "Payload fields marked `?` are optional; `float64[N,3]` is a numpy array of that dtype",
        "and shape (N any length). \"deferred\" queries reply when the action ends. How the",
        "services use these keys: [architecture.md](architecture.md).",
        "",
    ]
    return "\n".join(head) + key_table() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.contracts.keys",
                                     description="print or write the key-space table")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", metavar="PATH", help="write the key-space doc (docs/keys.md)")
    group.add_argument("--check", metavar="PATH", help="exit 1 if PATH is not current")
    args = parser.parse_args(argv)
    if args.write:
        Path(args.write).write_text(keys_doc())
        return 0
    if args.check:
        path = Path(args.check)
        if not path.exists() or path.read_text() != keys_doc():
            sys.stderr.write(f"{path} is stale: run `{REGENERATE}`\n")
            return 1
        return 0
    sys.stdout.write(key_table() + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
