"""imitation settings: pause detection, recording limits, the planner's search, the model fetch."""

from __future__ import annotations

from dataclasses import dataclass

from services.common.errors import ConfigError


@dataclass(frozen=True)
class ImitationConfig:
    """Pause thresholds (see services/imitation/pauses.py for how they were chosen).

    model_timeout_s bounds how long a plan request waits for affordance/effect/model on the
    main thread (the cached model is used if the affordance service is silent).
    """

    pause_speed_mps: float = 0.03
    pause_min_s: float = 0.5
    smooth_s: float = 0.6
    n_candidates: int = 5
    pause_exit_speed_mps: float = 0.045  # hysteresis: a pause ends above this speed
    pause_merge_gap_s: float = 0.4  # still stretches this close in time and place are one
    pause_merge_m: float = 0.02
    max_record_s: float = 600.0
    max_depth: int = 3
    n_samples: int = 160
    beam: int = 3
    model_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        if self.pause_speed_mps <= 0:
            raise ConfigError("pause_speed_mps", "must be > 0")
        if self.pause_min_s <= 0:
            raise ConfigError("pause_min_s", "must be > 0")
        if self.pause_exit_speed_mps < self.pause_speed_mps:
            raise ConfigError("pause_exit_speed_mps", "must be >= pause_speed_mps")
        if not (0.0 <= self.pause_merge_gap_s <= 2.0 and 0.0 <= self.pause_merge_m <= 0.1):
            raise ConfigError("pause_merge_gap_s", "merge gap in 0..2 s, distance in 0..0.1 m")
        if not 0.05 <= self.smooth_s <= 5.0:
            raise ConfigError("smooth_s", "must be in 0.05..5 s")
        if not 1 <= self.n_candidates <= 50:
            raise ConfigError("n_candidates", "must be in 1..50")
        if self.max_record_s <= 0:
            raise ConfigError("max_record_s", "must be > 0")
        if not 1 <= self.max_depth <= 5:
            raise ConfigError("max_depth", "must be in 1..5")
        if not 8 <= self.n_samples <= 5000:
            raise ConfigError("n_samples", "must be in 8..5000")
        if not 1 <= self.beam <= 20:
            raise ConfigError("beam", "must be in 1..20")
        if not 0.1 <= self.model_timeout_s <= 60:
            raise ConfigError("model_timeout_s", "must be in 0.1..60 s")
