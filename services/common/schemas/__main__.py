"""Print the key space as a markdown table: ``python -m services.common.schemas``."""

from __future__ import annotations

import sys

from services.common.schemas import all_keys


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
        who = k.extra.get("owner", k.service) if k.kind == "pub" else k.service
        cin = k.schema_in.describe() if k.schema_in is not None else ""
        cout = k.schema_out.describe() if k.schema_out is not None else ""
        rows.append(
            f"| `{k.service}/{k.path}` | {who} | {kinds.get(k.kind, k.kind)} | {cin} | {cout} |"
            f" {k.doc} |"
        )
    return "\n".join(rows)


if __name__ == "__main__":
    sys.stdout.write(key_table() + "\n")
