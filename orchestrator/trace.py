"""What the wrist felt during a stage, for its report: the robot's wrench over sim time and
the caregiver's pushes (ground truth, published by the sim for the reader), per episode.

The CLI attaches a ``WrenchTrace`` to the bus while a guided-grasp stage runs; it never
feeds the tree. Samples are decimated (``hz`` of sim time) and bounded, so a long stage
costs a few MB at most. A new episode starts where the sim's clock restarts (a scene reset).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Episode:
    t: list[float] = field(default_factory=list)
    wrench: list[np.ndarray] = field(default_factory=list)
    push_t: list[float] = field(default_factory=list)
    push_force: list[np.ndarray] = field(default_factory=list)

    @property
    def pushed(self) -> float:
        """The largest push force of the episode (N)."""
        return max((float(np.linalg.norm(f)) for f in self.push_force), default=0.0)


class WrenchTrace:
    def __init__(self, bus: Any, *, hz: float = 60.0, max_samples: int = 200_000) -> None:
        self.period = 1.0 / hz
        self.max_samples = max_samples
        self.n = 0
        self.episodes: list[Episode] = [Episode()]
        self._last_t = -1.0
        self._next = 0.0
        self._lock = threading.Lock()
        subscribe = getattr(bus, "subscribe", None)
        if subscribe is not None:  # a fake bus without subscriptions: an empty trace
            subscribe("sim", "robot/state", self._on_state)
            subscribe("sim", "gt/caregiver", self._on_push)

    def _episode(self, t: float) -> Episode:
        if t + 1e-9 < self._last_t:  # the sim's clock restarted: a new scene
            self.episodes.append(Episode())
            self._next = 0.0
        self._last_t = t
        return self.episodes[-1]

    def _on_state(self, msg: Any, _key: str) -> None:
        t = float(msg.get("t", 0.0))
        with self._lock:
            ep = self._episode(t)
            if t < self._next or self.n >= self.max_samples:
                return
            self._next = t + self.period
            ep.t.append(t)
            ep.wrench.append(np.asarray(msg.get("wrench"), dtype=np.float64).copy())
            self.n += 1

    def _on_push(self, msg: Any, _key: str) -> None:
        with self._lock:
            ep = self.episodes[-1]
            ep.push_t.append(float(msg.get("t", 0.0)))
            ep.push_force.append(np.asarray(msg.get("force"), dtype=np.float64).copy())

    def most_guided(self) -> Episode | None:
        """The episode the caregiver pushed hardest in (a guided grasp), if any."""
        with self._lock:
            eps = [e for e in self.episodes if e.t and e.push_t]
        return max(eps, key=lambda e: e.pushed) if eps else None
