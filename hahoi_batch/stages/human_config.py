"""Typed configuration of the human stage, composed of its algorithms' configs (keypoints and
camera motion from ``perception.config``, temporal fit and world frame from ``fitting.config``);
no heavy imports, so the job file can name it."""

from __future__ import annotations

from pydantic import Field

from hahoi_batch.configbase import StageConfig
from hahoi_batch.fitting.config import FitConfig, WorldConfig
from hahoi_batch.perception.config import CameraMotionConfig, KeypointConfig


class HumanConfig(StageConfig):
    """Human stage: keypoints, temporal fit, world frame."""

    keypoints: KeypointConfig = KeypointConfig()
    fit: FitConfig = FitConfig()
    world: WorldConfig = WorldConfig()
    camera_motion: CameraMotionConfig = CameraMotionConfig()
    hfov_deg: float = Field(55.0, gt=10, lt=170, description="Horizontal field of view [deg] of the intrinsics prior, used when the sidecar gives none.")
    min_present_fraction: float = Field(0.2, ge=0, le=1, description="Fail the sequence when a person is found in fewer frames than this share.")
