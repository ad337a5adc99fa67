"""affordance service: holds the experience store; learners arrive with the grasp stages."""

from __future__ import annotations

from services.affordance.config import AffordanceConfig
from services.affordance.store import ExperienceStore
from services.common.service import Service


class AffordanceService(Service):
    name = "affordance"
    config: AffordanceConfig

    def setup(self) -> None:
        self.store = ExperienceStore(self.data_dir / self.config.db_name)

    def state(self) -> dict:
        return {"experiences": self.store.counts(), "db": str(self.data_dir / self.config.db_name)}

    def teardown(self) -> None:
        self.store.close()
