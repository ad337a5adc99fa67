"""A small SQLite key -> msgpack blob store: learner state that survives a killed service.

Each put is its own transaction (WAL mode, synchronous=FULL), so what a service acknowledged
is on disk: these stores hold what the robot learned (experiences, demonstrations, the
calibration, the wrench model), written rarely and expensive to lose.
"""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path
from typing import Any

from services.common.codec import decode, encode


def open_sqlite(path: Path, *, durable: bool = True) -> sqlite3.Connection:
    """One SQLite file in WAL mode, autocommit (callers open their own transactions).

    ``durable`` syncs every commit to disk (synchronous=FULL): an acknowledged experience
    survives a killed process and a lost power supply alike.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    # a service's main lock serialises its use: a hot subscription's handler (on zenoh's
    # thread) may finish an activity that stores, as the main thread does
    db = sqlite3.connect(str(path), isolation_level=None, timeout=10.0,
                         check_same_thread=False)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute(f"PRAGMA synchronous={'FULL' if durable else 'NORMAL'}")
    return db


def synchronous(db: sqlite3.Connection) -> int:
    """The connection's ``PRAGMA synchronous``: 0 OFF, 1 NORMAL, 2 FULL, 3 EXTRA."""
    return int(db.execute("PRAGMA synchronous").fetchone()[0])


class KVStore:
    """key -> msgpack blob; ``durable=False`` only for state that is cheap to lose."""

    def __init__(self, path: Path | str, *, durable: bool = True) -> None:
        self.path = Path(path)
        self._db = open_sqlite(self.path, durable=durable)
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS kv (key TEXT PRIMARY KEY, value BLOB NOT NULL,"
            " updated REAL NOT NULL)"
        )

    def __enter__(self) -> KVStore:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def get(self, key: str, default: Any = None) -> Any:
        row = self._db.execute("SELECT value FROM kv WHERE key = ?", (key,)).fetchone()
        return default if row is None else decode(row[0])

    def put(self, key: str, value: Any) -> None:
        blob = encode(value)
        with self._db:
            self._db.execute("BEGIN")
            self._db.execute(
                "INSERT INTO kv(key, value, updated) VALUES(?, ?, ?) ON CONFLICT(key) DO UPDATE"
                " SET value = excluded.value, updated = excluded.updated",
                (key, blob, time.time()),
            )

    def delete(self, key: str) -> None:
        with self._db:
            self._db.execute("BEGIN")
            self._db.execute("DELETE FROM kv WHERE key = ?", (key,))

    def keys(self, prefix: str = "") -> list[str]:
        rows = self._db.execute(
            "SELECT key FROM kv WHERE key LIKE ? ESCAPE '\\' ORDER BY key",
            (prefix.replace("%", "\\%").replace("_", "\\_") + "%",),
        ).fetchall()
        return [r[0] for r in rows]

    def close(self) -> None:
        self._db.close()
