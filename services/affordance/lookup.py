"""The lookup table of paper 2.5.3: handle position relative to the object centre -> trajectory.

Keys are 3-vectors (metres, robot frame); retrieval is the nearest key. Only successful
experiences become entries: a failed trajectory is nothing to repeat.

The distance weighs the vertical difference by ``z_weight`` (0.25): objects stand upright,
so where the handle points about the vertical decides the reach, while the height of a
detected region's centroid mostly says which part of the handle one view showed (measured:
4-6 cm apart at neighbouring yaws of one mug), which made plain Euclidean retrieval pick a
grasp 20 deg away over the one 5 deg away.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class LookupEntry:
    experience_id: int
    object: str
    orientation_deg: float | None
    key: np.ndarray  # f64[3]
    trajectory: np.ndarray  # f64[T,23]
    key_source: str = "handle"  # "handle" (detected region) | "touch" (touch region)

    def to_dict(self) -> dict:
        return {"experience_id": self.experience_id, "object": self.object,
                "orientation_deg": self.orientation_deg, "key": self.key,
                "trajectory": self.trajectory, "key_source": self.key_source}

    @classmethod
    def from_dict(cls, d: dict) -> LookupEntry:
        return cls(int(d["experience_id"]), str(d["object"]), d.get("orientation_deg"),
                   np.array(d["key"], dtype=np.float64),
                   np.array(d["trajectory"], dtype=np.float64), str(d.get("key_source", "")))


@dataclass
class LookupTable:
    entries: list[LookupEntry] = field(default_factory=list)
    z_weight: float = 0.25

    def __len__(self) -> int:
        return len(self.entries)

    def add(self, entry: LookupEntry) -> None:
        self.entries.append(entry)

    def nearest(self, offset: np.ndarray, exclude: Iterable[int] = ()) -> tuple[LookupEntry,
                                                                              float]:
        """The entry whose key is closest to ``offset`` and the distance, skipping the
        experience ids in ``exclude`` (a retry's next candidate); ValueError if none is left."""
        skip = set(int(x) for x in exclude)
        entries = [e for e in self.entries if e.experience_id not in skip]
        if not entries:
            raise ValueError("the lookup table is empty" if not self.entries
                             else "every lookup entry was tried already")
        keys = np.stack([e.key for e in entries])
        w = np.array([1.0, 1.0, self.z_weight])
        d = np.linalg.norm((keys - np.asarray(offset, dtype=np.float64)[None, :]) * w, axis=1)
        k = int(np.argmin(d))
        return entries[k], float(d[k])

    def to_dict(self) -> dict:
        return {"entries": [e.to_dict() for e in self.entries]}

    @classmethod
    def from_dict(cls, d: dict) -> LookupTable:
        return cls([LookupEntry.from_dict(e) for e in d.get("entries", [])])
