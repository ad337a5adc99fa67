"""imitation settings."""

from __future__ import annotations

from dataclasses import dataclass

from services.common.errors import ConfigError


@dataclass(frozen=True)
class ImitationConfig:
    """Pause detection thresholds used when a demonstration is recorded."""

    pause_speed_mps: float = 0.02
    pause_min_s: float = 0.4

    def __post_init__(self) -> None:
        if self.pause_speed_mps <= 0:
            raise ConfigError("pause_speed_mps", "must be > 0")
        if self.pause_min_s <= 0:
            raise ConfigError("pause_min_s", "must be > 0")
