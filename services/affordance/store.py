"""The experience store: one SQLite transaction per experience, so nothing acknowledged is lost.

WAL journal with synchronous=FULL: an experience whose ``add`` returned is in the database
file even if the service is SIGKILLed the next instant. Arrays are stored as codec blobs
(raw bytes, no lists). Learner state (detector, lookup table) is kept per learner name in
the same database, so a restarted service resumes with counts, learners and table intact.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.common.codec import decode, encode
from services.common.store import open_sqlite

SCHEMA_VERSION = 2
_COLUMNS = {
    "orientation_deg": "REAL",
    "n_voxels": "INTEGER NOT NULL DEFAULT 0",
    "n_contacted": "INTEGER NOT NULL DEFAULT 0",
    "region_n": "INTEGER NOT NULL DEFAULT 0",
    "offset_x": "REAL NOT NULL DEFAULT 0",
    "offset_y": "REAL NOT NULL DEFAULT 0",
    "offset_z": "REAL NOT NULL DEFAULT 0",
}


@dataclass
class Experience:
    """One grasp attempt: what was seen, where the fingers first touched, how the arm moved."""

    kind: str
    object: str
    voxels: np.ndarray  # f32[N,3]
    center: np.ndarray  # f64[3]
    touch_points: np.ndarray  # f64[K,3]
    trajectory: np.ndarray  # f64[T,23]
    success: bool
    contacted: np.ndarray  # i64[M] voxel indices
    region_offset: np.ndarray  # f64[3] largest touch region centroid - center
    region_n: int = 0
    orientation_deg: float | None = None
    meta: dict = field(default_factory=dict)
    id: int | None = None
    created: float = 0.0

    def summary(self) -> dict:
        return {
            "id": self.id, "kind": self.kind, "object": self.object,
            "orientation_deg": self.orientation_deg, "success": self.success,
            "n_voxels": int(len(self.voxels)), "contacted": int(len(self.contacted)),
            "region_offset": np.asarray(self.region_offset, dtype=np.float64),
            "region_n": self.region_n,
        }

    def to_dict(self) -> dict:
        out = self.summary()
        out.update(voxels=self.voxels, center=self.center, touch_points=self.touch_points,
                   trajectory=self.trajectory, contacted=self.contacted, meta=self.meta,
                   created=self.created)
        return out


class ExperienceStore:
    """Experiences and learner state in one SQLite file; a context manager."""

    def __init__(self, path: Path | str, *, durable: bool = True) -> None:
        """``durable=False`` (synchronous=NORMAL) only to measure what FULL costs."""
        self.path = Path(path)
        self._db = open_sqlite(self.path, durable=durable)
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS experiences (id INTEGER PRIMARY KEY AUTOINCREMENT,"
            " kind TEXT NOT NULL, object TEXT NOT NULL, success INTEGER NOT NULL,"
            " created REAL NOT NULL, body BLOB NOT NULL)"
        )
        have = {row[1] for row in self._db.execute("PRAGMA table_info(experiences)")}
        for name, decl in _COLUMNS.items():  # the issue-2 table lacked the summary columns
            if name not in have:
                self._db.execute(f"ALTER TABLE experiences ADD COLUMN {name} {decl}")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS learners (name TEXT PRIMARY KEY, updated REAL NOT NULL,"
            " body BLOB NOT NULL)"
        )
        self._db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
        self._db.execute(
            "INSERT INTO meta(key, value) VALUES('schema_version', ?) ON CONFLICT(key)"
            " DO UPDATE SET value = excluded.value", (str(SCHEMA_VERSION),),
        )

    def __enter__(self) -> ExperienceStore:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # ---- experiences ----------------------------------------------------------------------
    def add(self, exp: Experience) -> int:
        """Insert in one transaction; returns the id (also set on ``exp``)."""
        exp.created = exp.created or time.time()
        body = encode({
            "voxels": np.ascontiguousarray(exp.voxels, dtype=np.float32),
            "center": np.asarray(exp.center, dtype=np.float64),
            "touch_points": np.ascontiguousarray(exp.touch_points, dtype=np.float64),
            "trajectory": np.ascontiguousarray(exp.trajectory, dtype=np.float64),
            "contacted": np.asarray(exp.contacted, dtype=np.int64),
            "meta": exp.meta,
        })
        off = np.asarray(exp.region_offset, dtype=np.float64)
        with self._db:
            self._db.execute("BEGIN")
            cur = self._db.execute(
                "INSERT INTO experiences(kind, object, success, created, body, orientation_deg,"
                " n_voxels, n_contacted, region_n, offset_x, offset_y, offset_z)"
                " VALUES(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (exp.kind, exp.object, int(bool(exp.success)), exp.created, body,
                 exp.orientation_deg, int(len(exp.voxels)), int(len(exp.contacted)),
                 int(exp.region_n), float(off[0]), float(off[1]), float(off[2])),
            )
        exp.id = int(cur.lastrowid)
        return exp.id

    _SUMMARY = ("SELECT id, kind, object, success, orientation_deg, n_voxels, n_contacted,"
                " region_n, offset_x, offset_y, offset_z FROM experiences")

    @staticmethod
    def _where(kinds: list[str] | None, objects: list[str] | None,
               success: bool | None) -> tuple[str, list[Any]]:
        clauses, args = [], []
        if kinds:
            clauses.append(f"kind IN ({','.join('?' * len(kinds))})")
            args.extend(kinds)
        if objects:
            clauses.append(f"object IN ({','.join('?' * len(objects))})")
            args.extend(objects)
        if success is not None:
            clauses.append("success = ?")
            args.append(int(success))
        return (" WHERE " + " AND ".join(clauses) if clauses else ""), args

    def list(self, kinds: list[str] | None = None, objects: list[str] | None = None,
             success: bool | None = None) -> list[dict]:
        """Summaries (no arrays but the offset), oldest first."""
        where, args = self._where(kinds, objects, success)
        rows = self._db.execute(self._SUMMARY + where + " ORDER BY id", args).fetchall()
        return [{
            "id": r[0], "kind": r[1], "object": r[2], "success": bool(r[3]),
            "orientation_deg": r[4], "n_voxels": r[5], "contacted": r[6], "region_n": r[7],
            "region_offset": np.array(r[8:11], dtype=np.float64),
        } for r in rows]

    def get(self, exp_id: int) -> Experience | None:
        row = self._db.execute(
            "SELECT id, kind, object, success, created, body, orientation_deg, region_n,"
            " offset_x, offset_y, offset_z FROM experiences WHERE id = ?", (exp_id,)
        ).fetchone()
        return None if row is None else self._row(row)

    def load(self, kinds: list[str] | None = None, objects: list[str] | None = None,
             success: bool | None = None) -> list[Experience]:
        where, args = self._where(kinds, objects, success)
        rows = self._db.execute(
            "SELECT id, kind, object, success, created, body, orientation_deg, region_n,"
            " offset_x, offset_y, offset_z FROM experiences" + where + " ORDER BY id", args
        ).fetchall()
        return [self._row(r) for r in rows]

    @staticmethod
    def _row(row: tuple) -> Experience:
        body = decode(row[5])
        return Experience(
            id=int(row[0]), kind=row[1], object=row[2], success=bool(row[3]), created=row[4],
            voxels=body["voxels"], center=body["center"], touch_points=body["touch_points"],
            trajectory=body["trajectory"], contacted=body["contacted"],
            meta=dict(body.get("meta") or {}), orientation_deg=row[6], region_n=int(row[7]),
            region_offset=np.array(row[8:11], dtype=np.float64),
        )

    def counts(self) -> dict:
        """Totals by kind, object and success."""
        rows = self._db.execute(
            "SELECT kind, object, success, COUNT(*) FROM experiences GROUP BY kind, object, success"
        ).fetchall()
        out: dict = {"total": 0, "success": 0, "failure": 0, "by_kind": {}, "by_object": {}}
        for kind, obj, success, n in rows:
            tag = "success" if success else "failure"
            out["total"] += n
            out[tag] += n
            per_kind = out["by_kind"].setdefault(kind, {"success": 0, "failure": 0, "objects": {}})
            per_kind[tag] += n
            per_kind["objects"].setdefault(obj, {"success": 0, "failure": 0})[tag] += n
            out["by_object"].setdefault(obj, {"success": 0, "failure": 0})[tag] += n
        return out

    # ---- learners -------------------------------------------------------------------------
    def put_learner(self, name: str, state: dict) -> None:
        blob = encode(state)
        with self._db:
            self._db.execute("BEGIN")
            self._db.execute(
                "INSERT INTO learners(name, updated, body) VALUES(?, ?, ?) ON CONFLICT(name)"
                " DO UPDATE SET updated = excluded.updated, body = excluded.body",
                (name, time.time(), blob),
            )

    def get_learner(self, name: str) -> dict | None:
        row = self._db.execute("SELECT body FROM learners WHERE name = ?", (name,)).fetchone()
        return None if row is None else decode(row[0])

    def learners(self) -> dict[str, dict]:
        rows = self._db.execute("SELECT name, body FROM learners ORDER BY name").fetchall()
        return {name: decode(body) for name, body in rows}

    def close(self) -> None:
        self._db.close()
