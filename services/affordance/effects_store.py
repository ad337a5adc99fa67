"""Effect experiences (f0, behaviour, rho_f, f1) and trained effect models in SQLite.

Like the grasp experiences: WAL with synchronous=FULL and one transaction per experience, so
an acknowledged ``add`` survives a SIGKILL the next instant. Its own file (``effects.sqlite``
beside the grasp store) keeps the two learners' schemas independent. Every trained model
is kept under an increasing version; the newest is what the service serves.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from services.common.codec import decode, encode
from services.common.store import open_sqlite
from services.contracts.state import FEATURES

FILE_NAME = "effects.sqlite"


class EffectStore:
    def __init__(self, path: Path | str, *, durable: bool = True) -> None:
        """``durable=False`` (synchronous=NORMAL) only to measure what FULL costs."""
        self.path = Path(path)
        self._db = open_sqlite(self.path, durable=durable)
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS effects (id INTEGER PRIMARY KEY AUTOINCREMENT,"
            " behavior TEXT NOT NULL, object TEXT NOT NULL, created REAL NOT NULL,"
            " n_features INTEGER NOT NULL, body BLOB NOT NULL)")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS effect_models (version INTEGER PRIMARY KEY"
            " AUTOINCREMENT, created REAL NOT NULL, body BLOB NOT NULL)")

    def __enter__(self) -> EffectStore:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def add(self, behavior: str, obj: str, f0: np.ndarray, rho_f: np.ndarray, f1: np.ndarray,
            meta: dict | None = None) -> int:
        body = encode({"f0": np.asarray(f0, dtype=np.float64),
                       "rho_f": np.asarray(rho_f, dtype=np.float64),
                       "f1": np.asarray(f1, dtype=np.float64), "features": list(FEATURES),
                       "meta": meta or {}})
        with self._db:
            self._db.execute("BEGIN")
            cur = self._db.execute(
                "INSERT INTO effects(behavior, object, created, n_features, body)"
                " VALUES(?, ?, ?, ?, ?)", (behavior, obj, time.time(), len(FEATURES), body))
        return int(cur.lastrowid)

    def load(self) -> dict:
        """Arrays of every experience recorded with the current feature set."""
        rows = self._db.execute(
            "SELECT id, behavior, object, body FROM effects WHERE n_features = ? ORDER BY id",
            (len(FEATURES),)).fetchall()
        f0, rho, f1, ids, beh, objs = [], [], [], [], [], []
        for r in rows:
            body = decode(r[3])
            if tuple(body.get("features", ())) != FEATURES:
                continue  # recorded with another feature definition
            ids.append(int(r[0]))
            beh.append(r[1])
            objs.append(r[2])
            f0.append(body["f0"])
            rho.append(body["rho_f"])
            f1.append(body["f1"])
        d = len(FEATURES)
        return {"id": np.array(ids, dtype=np.int64), "behavior": np.array(beh, dtype=object),
                "object": np.array(objs, dtype=object),
                "f0": np.array(f0, dtype=np.float64).reshape(-1, d),
                "rho_f": np.array(rho, dtype=np.float64).reshape(-1, 3),
                "f1": np.array(f1, dtype=np.float64).reshape(-1, d)}

    def counts(self) -> dict:
        rows = self._db.execute(
            "SELECT behavior, object, COUNT(*) FROM effects GROUP BY behavior, object").fetchall()
        out: dict = {"n": 0, "by_behavior": {}, "by_object": {}}
        for b, o, n in rows:
            out["n"] += n
            out["by_behavior"][b] = out["by_behavior"].get(b, 0) + n
            out["by_object"][o] = out["by_object"].get(o, 0) + n
        return out

    def put_model(self, body: dict) -> int:
        blob = encode(body)
        with self._db:
            self._db.execute("BEGIN")
            cur = self._db.execute("INSERT INTO effect_models(created, body) VALUES(?, ?)",
                                   (time.time(), blob))
        return int(cur.lastrowid)

    def latest_model(self) -> tuple[int, dict] | None:
        row = self._db.execute(
            "SELECT version, body FROM effect_models ORDER BY version DESC LIMIT 1").fetchone()
        return None if row is None else (int(row[0]), decode(row[1]))

    def close(self) -> None:
        self._db.close()
