"""affordance settings: the store's file and the detector's defaults."""

from __future__ import annotations

from dataclasses import dataclass

from services.affordance.detector import TAU_RULES
from services.common.errors import ConfigError


@dataclass(frozen=True)
class AffordanceConfig:
    """Detector defaults; a train request may override the detector, delta_m, bins, tau,
    tau_rule, smooth_m. ``detector``: shape (the default, see services/affordance/shape.py)
    or paper (distance histograms only; delta_m and bins are its parameters).

    delta_m = 6 cm spans the 3 cm handle-body gap plus the 2 cm bar with a margin: a
    voxel on the far side of a handle still sees the body. It scored best of 4-16 cm on the
    synthetic one-view objects in tests (the mug, pan and bucket together), and it bounds
    the pair count, hence the classification time (about 15 ms for 3,000 voxels).
    touch_radius_m = finger radius 8 mm + half a 1 cm voxel diagonal (8.7 mm) + 3 mm margin,
    for touch points on the finger link axes.
    occlusion_m, ray_m: with the camera's viewpoint, the visible voxels up to occlusion_m in
    front of a touch point and within ray_m of the camera's ray to it are contacted too (a
    2 cm handle bar touched from inside its gap shows only its outer face, + 1 cm noise).
    """

    db_name: str = "affordance.sqlite"
    detector: str = "shape"
    delta_m: float = 0.06
    bins: int = 20
    tau_rule: str = "loeo-youden"
    smooth_m: float = 0.025
    voxel_m: float = 0.01
    touch_radius_m: float = 0.02
    occlusion_m: float = 0.03
    ray_m: float = 0.012
    min_region_voxels: int = 2

    def __post_init__(self) -> None:
        if not self.db_name or "/" in self.db_name:
            raise ConfigError("db_name", f"{self.db_name!r} must be a plain file name")
        if self.detector not in ("shape", "paper"):
            raise ConfigError("detector", f"{self.detector!r} is not shape or paper")
        if not 0.01 <= self.delta_m <= 0.5:
            raise ConfigError("delta_m", "must be in 0.01..0.5 m")
        if not 2 <= self.bins <= 200:
            raise ConfigError("bins", "must be in 2..200")
        if self.tau_rule not in TAU_RULES:
            raise ConfigError("tau_rule", f"{self.tau_rule!r} not in {TAU_RULES}")
        if not 0.0 <= self.smooth_m <= 0.1:
            raise ConfigError("smooth_m", "must be in 0..0.1 m")
        if not 0.001 <= self.voxel_m <= 0.1:
            raise ConfigError("voxel_m", "must be in 0.001..0.1 m")
        if not 0.0 < self.touch_radius_m <= 0.1:
            raise ConfigError("touch_radius_m", "must be in (0, 0.1] m")
        if not (0.0 <= self.occlusion_m <= 0.1 and 0.0 < self.ray_m <= 0.05):
            raise ConfigError("occlusion_m", "occlusion_m in [0, 0.1] m, ray_m in (0, 0.05] m")
        if self.min_region_voxels < 1:
            raise ConfigError("min_region_voxels", "must be >= 1")
