"""imitation service: watches perception for demonstrations; planners arrive with section 3."""

from __future__ import annotations

from services.common.service import Service
from services.common.store import KVStore
from services.imitation.config import ImitationConfig


class ImitationService(Service):
    name = "imitation"
    config: ImitationConfig

    def setup(self) -> None:
        self.store = KVStore(self.data_dir / "imitation.sqlite")
        self.frames_seen = 0
        self.add_subscription("perception", "objects", self._on_objects, latest=True)

    def _on_objects(self, _msg: dict) -> None:
        self.frames_seen += 1

    def state(self) -> dict:
        return {
            "demonstrations": len(self.store.keys("demo/")),
            "perception_frames_seen": self.frames_seen,
            "pause_speed_mps": self.config.pause_speed_mps,
            "pause_min_s": self.config.pause_min_s,
        }

    def teardown(self) -> None:
        self.store.close()
