"""Typed configuration of the temporal fit and the world frame (pydantic only, so the job file
can name it without importing torch)."""

from __future__ import annotations

from pydantic import Field

from hahoi_batch.configbase import Strict


class FitConfig(Strict):
    """Weights and schedule of the temporal fit (engineering choices; the paper fits with GVHMR,
    which is not available here)."""

    iterations: tuple[int, int, int] = Field((40, 80, 0), description="Adam iterations of stage 1 (root on torso), 2 (all) and 3 (all, shape relinearised; 0: none). The camera-frame stages stop early: the world refinement after them fixes what monocular depth leaves loose.")
    ik_iterations: int = Field(80, ge=0, description="Adam iterations between stages 1 and 2 that pose the body on the 3D world landmarks alone (a well-conditioned start for deep bends, where 2D alone has local minima).")
    lr: float = Field(0.005, gt=0, description="Adam learning rate (radians / metres / shape units per step, roughly). Adam moves every joint about this far per step: at 0.03 the fit ended jittering around its optimum (PA-MPJPE 43 mm on exact keypoints of a rendered lift; 19 mm at 0.01).")
    w_2d: float = Field(1.0, ge=0, description="2D reprojection term (error in units of the image height).")
    w_hand_2d: float = Field(0.5, ge=0, description="2D reprojection of the hand landmarks.")
    w_3d: float = Field(1.0, ge=0, description="Body world landmarks vs the model's points, both hip-centred [m].")
    w_hand_3d: float = Field(0.3, ge=0, description="Hand world landmarks vs the model's hand points, both wrist-centred [m].")
    w_pose: float = Field(2e-4, ge=0, description="Pose prior: mean squared joint rotation angle [rad^2].")
    w_finger: float = Field(1e-4, ge=0, description="Pose prior of the finger joints.")
    w_limits: float = Field(0.05, ge=0, description="Knee hyper-extension (knees are hinges; negative flexion is penalised) [rad^2].")
    w_shape: float = Field(1e-3, ge=0, description="Shape prior towards the body model's average adult.")
    w_smooth: float = Field(20.0, ge=0, description="Squared second differences of the model's points [m^2] (per frame).")
    robust_scale: float = Field(0.02, gt=0, description="Charbonnier scale of the 2D residuals [image heights].")
    min_confidence: float = Field(0.3, ge=0, le=1, description="Body landmarks below this visibility x presence count zero.")
    min_hand_score: float = Field(0.5, ge=0, le=1, description="Hands below this presence score count zero.")
    world_iterations: int = Field(220, ge=0, description="Adam iterations of the world-frame refinement (ground contact, no foot sliding). Planted feet hold the body's distance where the camera-frame fit drifts along the viewing rays (deep bends): on the rendered clips, moving 140 of the camera-frame stages' 260 iterations here cut the median world MPJPE from 136 to 114 mm at the same cost.")
    w_ground: float = Field(200.0, ge=0, description="Sole points below the ground, squared [m^2].")
    w_stance: float = Field(20.0, ge=0, description="Sole points in stance: height above the ground squared [m^2].")
    w_skate: float = Field(200.0, ge=0, description="Sole points in stance: horizontal motion between frames squared [m^2].")
    threads: int | None = Field(None, ge=1, description="torch threads (None: torch's default).")
    device: str = Field("cpu", description="torch device of the fit ('cpu', 'cuda', 'cuda:1'); 'cuda' falls back to the CPU with a warning when no GPU is visible.")


class WorldConfig(Strict):
    """Stance detection and ground fitting."""

    stance_speed: float = Field(0.25, gt=0, description="A foot point is in stance below this speed [m/s].")
    stance_window_s: float = Field(0.2, ge=0, description="Foot speeds are measured over a centred window this long [s], not between neighbouring frames: "
        "a monocular fit's feet jitter 1-2 cm a frame, which alone reads as 0.3-0.6 m/s at 30 fps (0: neighbouring frames).")
    min_stance_points: int = Field(12, ge=1, description="Fewer stance points than this give no floor height: the lowest sole points over the clip do "
        "(a person hidden behind a pushed box is in stance in a handful of frames, whose median height is noise).")
    min_extent: float = Field(0.4, gt=0, description="Stance points must span this much [m] in both floor directions for the plane's tilt to be trusted. "
        "0.4: a person who turns and shifts in place spans 0.4-0.5 m, and there the plane's tilt beats the body's lean (which is what the "
        "fallback, shoulders over ankles, measures).")
    min_inlier_share: float = Field(0.8, ge=0, le=1, description="Share of the stance points the plane must explain for its tilt to be trusted: "
        "a seated person's feet rest at two heights, and a plane through half of them is tilted by tens of degrees.")
    max_tilt_deg: float = Field(30.0, gt=0, le=90, description="Largest angle between the fitted ground normal and the body's up direction [deg].")
    inlier_distance: float = Field(0.03, gt=0, description="RANSAC inlier distance to the plane [m].")
    ransac_iterations: int = Field(200, ge=1, description="RANSAC plane hypotheses.")
    seed: int = Field(0, description="RANSAC seed.")
