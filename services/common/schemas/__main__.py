"""Print the key space as a markdown table: ``python -m services.common.schemas``."""

from __future__ import annotations

import sys

from services.common.schemas import all_keys


def key_table() -> str:
    kinds = {"pub": "publishes", "sub": "subscribes", "query": "answers"}
    rows = ["| key (under `scaffold/<ns>/`) | who | kind | payload in | payload out | notes |",
            "| --- | --- | --- | --- | --- | --- |"]
    for k in sorted(all_keys(), key=lambda k: (k.service, k.kind != "pub", k.path)):
        who = k.extra.get("owner", k.service)
        cin = k.schema_in.describe() if k.schema_in is not None else ""
        cout = k.schema_out.describe() if k.schema_out is not None else ""
        rows.append(
            f"| `{k.service}/{k.path}` | {who} | {kinds.get(k.kind, k.kind)} | {cin} | {cout} |"
            f" {k.doc} |"
        )
    return "\n".join(rows)


if __name__ == "__main__":
    sys.stdout.write(key_table() + "\n")
