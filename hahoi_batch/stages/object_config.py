"""Typed config of the object stage (``stages.object``); the numbers of the seed paper live in the
sub-configs (``ScaleConfig``, ``TrackerConfig``)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from hahoi_batch.configbase import StageConfig, Strict
from hahoi_batch.perception.config import ObjectMaskConfig, ScaleConfig, TrackerConfig


class PrimitiveConfig(Strict):
    """The fitted primitive used when the sidecar names no template and no precomputed mesh."""

    kind: Literal["auto", "box", "cylinder", "chair", "table"] = Field(
        "auto", description="Primitive shape; auto: the sidecar's object.category when it is one, else box.")
    factors: list[float] = Field([0.7, 0.85, 1.0, 1.2, 1.45], min_length=1,
                                 description="Per-dimension factors tried by each sweep of the dimension search.")
    sweeps: int = Field(2, ge=0, description="Coordinate-descent sweeps over the dimensions (0: keep the initial guess).")
    frames: int = Field(4, ge=1, description="Clean frames the dimensions are fitted on.")


class ObjectConfig(StageConfig):
    """Object stage: masks, canonical mesh, metric scale, health-gated tracking."""

    masks: ObjectMaskConfig = ObjectMaskConfig()
    tracker: TrackerConfig = TrackerConfig()
    scale: ScaleConfig = ScaleConfig()
    scale_mode: Literal["auto", "estimate", "off"] = Field(
        "auto", description="auto: estimate s* unless the mesh is metric (a template with template_unit, or a fitted primitive); "
        "estimate: always; off: never (s = 1).")
    primitive: PrimitiveConfig = PrimitiveConfig()
    occluder_max_side: int = Field(320, ge=32, description="The fitted body's depth (the occluder) is rendered at most this large [px], then upsampled.")
    occluder_front_m: float | None = Field(None, ge=0.0, description="Near a held object, body pixels are released from the masks' \"never object\" set "
        "only when they lie behind the nearer hand by more than this [m] (an arm across the object's front stays out of its mask); None: all of them are "
        "released (the default: a fitted torso close behind the hands, as in a goblet squat, would cut the object's mask).")
    mask_refine_rounds: int = Field(0, ge=0, description="Rounds of refining the segmenter's masks by the tracked object: each mask is cut to the "
        "rendered silhouette of its tracked pose (healthy and degraded frames) grown by ``mask_refine_margin``, and the clip is tracked again when a mask "
        "changed. A rigid mesh cannot follow a mask that creeps into a shadow or the body, so its silhouette bounds the leak; 0 = off.")
    mask_refine_margin: float = Field(0.06, ge=0, description="Growth of the tracked silhouette that a refined mask may fill [share of the silhouette's longest side; at least 2 px].")
    mask_refine_changed: float = Field(0.97, gt=0, le=1, description="A mask changed when its IoU with the refined one is below this; the clip is re-tracked only then.")
    max_buffered_frames: int = Field(600, ge=0, description="Frames kept in memory while the object is not found yet, to segment them backwards once it is.")
    max_buffered_mb: float = Field(2048, ge=0, description="At most this much [MiB] of such frames (RGB, W x H x 3 bytes each: 4K keeps 82 frames, 1080p 345).")
    device: str | None = Field(None, description="Warp device of the renderer (None: Warp's default, CUDA when present).")
    min_visible_fraction: float = Field(0.1, ge=0, le=1, description="Fail the sequence when the object's mask is empty in more than 1 - this share of frames.")
