"""The JSON files a sweep leaves and the time stamps in them: everything a trial leaves is
on disk (written whole, never half), so a sweep cut short resumes where it stopped.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path
from typing import Any

RESULT = "result.json"


def _now() -> str:
    return _dt.datetime.now().astimezone().isoformat(timespec="seconds")



def _write_json(path: Path, doc: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    tmp.replace(path)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
