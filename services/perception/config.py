"""Perception settings: every threshold of the paper's section 2.2 pipeline in one place.

The workspace box (table height and extent) is a fixed fact of the scene, not something the
robot reads from the simulator; the defaults are services/contracts/scene.py's table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.common.errors import ConfigError
from services.contracts.scene import TABLE_TOP_Z, TABLE_X, TABLE_Y


@dataclass(frozen=True)
class PerceptionConfig:
    """Thresholds of the range-image pipeline, tracker, marker detector and calibration."""

    # black removal: surfaces of the table, the robot and the demonstrator read low amplitude
    min_amplitude: int = 2000
    # region of interest in the image (rows/cols, half-open) and in range
    roi_row_min: int = 0
    roi_row_max: int = 144
    roi_col_min: int = 0
    roi_col_max: int = 176
    min_range_m: float = 0.1
    max_range_m: float = 5.0
    # connected components on depth
    jump_m: float = 0.02
    label_prefilter: int = 5  # median window on range before the jump test (0 = none, 3, 5)
    boundary_at_invalid: bool = True  # pixels next to a removed pixel are boundary too
    min_component_px: int = 20
    merge_gap_m: float = 0.02  # image components closer than this in 3-D are one object (0 = off)
    # a component with at most attach_share of the points of one within attach_m is a part
    # of it (0 = off): a handle seen apart from its body
    attach_m: float = 0.06
    attach_share: float = 0.4
    # per-object smoothing on range
    median_ksize: int = 5
    gaussian_ksize: int = 5
    gaussian_sigma_px: float = 1.0
    # the workspace box over the table, robot frame (metres)
    table_z_m: float = TABLE_TOP_Z
    table_x_min_m: float = TABLE_X[0]
    table_x_max_m: float = TABLE_X[1]
    table_y_min_m: float = TABLE_Y[0]
    table_y_max_m: float = TABLE_Y[1]
    roi_min_height_m: float = 0.005
    roi_max_height_m: float = 0.5
    # per-object features
    voxel_m: float = 0.01
    min_object_points: int = 20
    # tracking
    track_max_dist_m: float = 0.08
    track_max_missing: int = 5
    # calibration marker: the LED on the back of the hand is a small very bright blob
    # the LED saturates its ToF pixels (65535); white objects read 20000-34000 at 1 m
    marker_min_amplitude: int = 62000
    marker_min_px: int = 2
    marker_max_px: int = 120
    marker_min_fill: float = 0.3
    calib_min_poses: int = 8
    # a fit worse than this is refused (the usual fit: about 2.5 mm rms); the last
    # calib_history fits are kept, and any can be restored
    calib_max_rms_m: float = 0.02
    calib_history: int = 20
    # deferred replies (snapshot, marker) give up after this long without a frame
    wait_timeout_s: float = 5.0
    # every frame in order (a lockstep sim: the tracker's history, and so a run, is then a
    # function of the seed); false: only the newest (a real-time camera that outruns us)
    every_frame: bool = True
    # a fresh look waits for a held frame (the sim holds still): after this many newer
    # frames that are not held it takes the newest instead (a sim that does not hold)
    held_wait_frames: int = 3

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, msg: str) -> None:
            if not ok:
                raise ConfigError(name, msg)

        for name in (
            "min_range_m", "max_range_m", "jump_m", "gaussian_sigma_px", "table_z_m",
            "table_x_min_m", "table_x_max_m", "table_y_min_m", "table_y_max_m",
            "roi_min_height_m", "roi_max_height_m", "voxel_m", "track_max_dist_m",
            "marker_min_fill", "wait_timeout_s", "merge_gap_m",
        ):
            need(math.isfinite(getattr(self, name)), name, "must be finite")
        need(0 <= self.min_amplitude <= 65535, "min_amplitude", "must be in 0..65535")
        need(0 <= self.marker_min_amplitude <= 65535, "marker_min_amplitude",
             "must be in 0..65535")
        need(0 <= self.roi_row_min < self.roi_row_max, "roi_row_max", "need 0 <= min < max")
        need(0 <= self.roi_col_min < self.roi_col_max, "roi_col_max", "need 0 <= min < max")
        need(0 <= self.min_range_m < self.max_range_m, "max_range_m", "need 0 <= min < max")
        need(self.jump_m > 0, "jump_m", "must be > 0")
        need(self.label_prefilter in (0, 1, 3, 5), "label_prefilter", "must be 0, 1, 3 or 5")
        need(self.min_component_px >= 1, "min_component_px", "must be >= 1")
        need(0 <= self.merge_gap_m <= 0.2, "merge_gap_m", "must be in 0..0.2 m")
        need(0 <= self.attach_m <= 0.3, "attach_m", "must be in 0..0.3 m")
        need(0 < self.attach_share < 1, "attach_share", "must be in (0, 1)")
        for name in ("median_ksize", "gaussian_ksize"):
            k = getattr(self, name)
            need(k >= 1 and k % 2 == 1 and k <= 15, name, "must be odd, 1..15")
        need(self.gaussian_sigma_px > 0, "gaussian_sigma_px", "must be > 0")
        need(self.table_x_min_m < self.table_x_max_m, "table_x_max_m", "need min < max")
        need(self.table_y_min_m < self.table_y_max_m, "table_y_max_m", "need min < max")
        need(self.roi_min_height_m < self.roi_max_height_m, "roi_max_height_m",
             "need min < max")
        need(0.001 <= self.voxel_m <= 0.5, "voxel_m", "must be in 0.001..0.5 m")
        need(self.min_object_points >= 1, "min_object_points", "must be >= 1")
        need(self.track_max_dist_m > 0, "track_max_dist_m", "must be > 0")
        need(self.track_max_missing >= 0, "track_max_missing", "must be >= 0")
        need(1 <= self.marker_min_px <= self.marker_max_px, "marker_max_px",
             "need 1 <= marker_min_px <= marker_max_px")
        need(0 < self.marker_min_fill <= 1, "marker_min_fill", "must be in (0, 1]")
        need(self.calib_min_poses >= 3, "calib_min_poses", "must be >= 3")
        need(0.0 < self.calib_max_rms_m <= 0.5, "calib_max_rms_m", "must be in (0, 0.5] m")
        need(1 <= self.calib_history <= 1000, "calib_history", "must be in [1, 1000]")
        need(self.wait_timeout_s > 0, "wait_timeout_s", "must be > 0")
        need(1 <= self.held_wait_frames <= 1000, "held_wait_frames", "must be in [1, 1000]")
