"""The experience store: one SQLite transaction per experience, so nothing acknowledged is lost."""

from __future__ import annotations

import sqlite3
from pathlib import Path

SCHEMA_VERSION = 1


class ExperienceStore:
    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(str(path), isolation_level=None, timeout=10.0)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS experiences (id INTEGER PRIMARY KEY AUTOINCREMENT,"
            " kind TEXT NOT NULL, object TEXT NOT NULL, success INTEGER NOT NULL,"
            " created REAL NOT NULL, body BLOB NOT NULL)"
        )
        self._db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
        self._db.execute(
            "INSERT OR IGNORE INTO meta(key, value) VALUES('schema_version', ?)",
            (str(SCHEMA_VERSION),),
        )

    def counts(self) -> dict:
        rows = self._db.execute(
            "SELECT kind, object, success, COUNT(*) FROM experiences GROUP BY kind, object, success"
        ).fetchall()
        out: dict = {"total": 0, "by_kind": {}}
        for kind, obj, success, n in rows:
            out["total"] += n
            per_kind = out["by_kind"].setdefault(kind, {})
            entry = per_kind.setdefault(obj, {"success": 0, "failure": 0})
            entry["success" if success else "failure"] += n
        return out

    def close(self) -> None:
        self._db.close()
