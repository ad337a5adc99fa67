"""recorder settings: where the MCAP goes, how often transforms are sampled, chunking."""

from __future__ import annotations

from dataclasses import dataclass

from services.common.errors import ConfigError


@dataclass(frozen=True)
class RecorderConfig:
    """``path`` empty: ``<data_dir>/recordings/<UTC timestamp>.mcap``.

    A chunk is written (and the file flushed) at ``chunk_kb`` of messages or every
    ``flush_s`` seconds, whichever comes first, so a killed recorder leaves a file readable
    up to its last chunk. ``max_queue`` bounds the messages waiting to be written: beyond it
    the newest are dropped and counted (``<ns>/recorder/state``), never memory without end.
    """

    path: str = ""
    tf_hz: float = 30.0
    camera_hz: float = 0.0  # at most this many camera frames per sim second (0: every one)
    chunk_kb: int = 1024
    flush_s: float = 2.0
    max_queue: int = 20000
    compression: str = "zstd"

    def __post_init__(self) -> None:
        if not 0.0 <= self.camera_hz <= 1000.0:
            raise ConfigError("camera_hz", "must be in 0..1000 (0: every frame)")
        if not 0.0 <= self.tf_hz <= 1000.0:
            raise ConfigError("tf_hz", "must be in 0..1000 (0: no transforms)")
        if not 16 <= self.chunk_kb <= 65536:
            raise ConfigError("chunk_kb", "must be in 16..65536")
        if not 0.1 <= self.flush_s <= 60.0:
            raise ConfigError("flush_s", "must be in 0.1..60 s")
        if not 100 <= self.max_queue <= 1_000_000:
            raise ConfigError("max_queue", "must be in 100..1000000")
        if self.compression not in ("zstd", "lz4", "none"):
            raise ConfigError("compression", "one of zstd, lz4, none")
