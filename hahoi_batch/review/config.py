"""Typed options of the previews ``convert`` writes (``previews:`` in a job file)."""

from __future__ import annotations

from pydantic import Field

from hahoi_batch.configbase import Strict


class PreviewConfig(Strict):
    """Previews of converted sequences: an MP4 and a contact sheet each, under ``<output>/previews``.

    The frame and size caps bound the cost on long or 4K videos: a preview shows at most
    ``max_frames`` frames spread evenly over the sequence, each panel ``height`` pixels high.
    """

    enabled: bool = Field(True, description="Write previews during convert.")
    synthetic: bool = Field(False, description="Also for synthetic specs (no video to overlay); videos always get one when enabled.")
    max_frames: int = Field(120, ge=2, le=10_000, description="At most this many frames per preview, spread evenly over the sequence.")
    height: int = Field(240, ge=64, le=1080, description="Panel height [px] (the overlay keeps the video's aspect).")
    sheet_frames: int = Field(4, ge=1, le=16, description="Frames on the contact sheet (PNG).")
    device: str | None = Field(None, description="Warp device of the renderer ('cpu', 'cuda:0'; None = Warp's default).")
