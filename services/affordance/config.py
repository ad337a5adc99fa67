"""affordance settings."""

from __future__ import annotations

from dataclasses import dataclass

from services.common.errors import ConfigError


@dataclass(frozen=True)
class AffordanceConfig:
    """Where the experience store lives, relative to the data directory."""

    db_name: str = "affordance.sqlite"

    def __post_init__(self) -> None:
        if not self.db_name or "/" in self.db_name:
            raise ConfigError("db_name", f"{self.db_name!r} must be a plain file name")
