"""Typed config of the ingest stage (``stages.ingest``); pydantic only, so the job file can name it."""

from __future__ import annotations

from pydantic import Field

from hahoi_batch.configbase import StageConfig


class IngestConfig(StageConfig):
    """Reads the input: content hash, sidecar, and for videos a full decode check."""

    max_frames: int = Field(100_000, ge=1, description="Refuse longer inputs (frames) instead of running out of memory later.")
    max_pixels: int = Field(7680 * 4320, ge=1, description="Refuse frames larger than this (width x height) as corrupt or unreasonable.")
    min_frames: int = Field(2, ge=1, description="Refuse shorter videos (frames): one frame has no motion to reconstruct.")
    min_side: int = Field(64, ge=1, description="Refuse videos whose shorter side is below this [px]: too small to find a body.")
