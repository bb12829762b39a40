"""Typed configuration of the perception backends: keypoints, camera motion, object masks, scale
search and tracking (pydantic only, so the job file can name it without importing cv2)."""

from __future__ import annotations

from pydantic import Field

from hahoi_batch.configbase import Strict


class CameraMotionConfig(Strict):
    """Background feature tracking."""

    enabled: bool = Field(True, description="Estimate camera rotation (off: the camera is taken as static).")
    max_corners: int = Field(400, ge=8, description="Corner features per frame.")
    min_distance: int = Field(8, ge=1, description="Minimum distance between corners [px of the working image].")
    mask_dilation: float = Field(0.05, ge=0, description="Person mask grown by this share of the image height before features are taken.")
    ransac_px: float = Field(1.5, gt=0, description="RANSAC reprojection threshold [px of the working image].")
    ransac_samples: int = Field(100, ge=1, description="RANSAC hypotheses (two-point samples of the rotation) per frame.")
    max_side: int = Field(640, ge=64, description="Frames are tracked at most this large (longest side) [px].")
    redetect_every: int = Field(10, ge=1, description="Corners are detected afresh at least this often [frames]; in between the inlier tracks carry on (1: every frame).")
    min_track_share: float = Field(0.5, ge=0, le=1, description="Fewer carried tracks than this share of the corners last detected: corners are detected afresh.")
    min_matches: int = Field(12, ge=4, description="Fewer inlier matches: the pair's rotation is taken as identity (and counted).")
    static_below_deg: float = Field(1.0, ge=0, description="A camera that never turns further than this from its first frame is taken as static (tracking drift on a tripod is not worth its noise) [deg].")


class KeypointConfig(Strict):
    """Keypoint detector options (MediaPipe models, ``hahoi-batch models pull``)."""

    hands: bool = Field(True, description="Run the hand landmark models (both hands).")
    threads: int | None = Field(None, ge=1, description="Inference threads (None: up to 4).")
    models_dir: str | None = Field(None, description="Model cache directory (None: $HAHOI_MODELS or ~/.cache/hahoi-batch/models).")


class ObjectMaskConfig(Strict):
    """Object mask segmenter options (lengths relative to the object's size are shares of the
    longest side of its bounding box)."""

    max_side: int = Field(96, ge=24, description="GrabCut crops are downscaled to at most this longest side [px]; cost grows about quadratically.")
    init_max_side: int = Field(192, ge=24, description="Longest side of the crop of the initialising GrabCut [px].")
    iterations: int = Field(1, ge=1, description="GrabCut iterations per tracked frame.")
    init_iterations: int = Field(1, ge=1, description="GrabCut iterations when initialising from a prompt (more let a textured object's colours drift into the background model).")
    box_core: float = Field(0.1, ge=0, lt=0.5, description="A prompt box shrunk by this share of its size on each side is certain object; 0 = none.")
    fg_model: str = Field("frozen", pattern="^(adapt|frozen)$", description="Object colour model: re-learnt each frame (adapt) or kept from the start (frozen).")
    band: float = Field(0.2, gt=0, description="The object may move or grow this far beyond its predicted mask in one frame [share of its size].")
    min_band: float = Field(4.0, ge=1, description="Smallest such band [px].")
    core: float = Field(0.2, ge=0, description="Predicted mask eroded by this much is certain object [share of its size]; 0 = none.")
    min_area: int = Field(12, ge=1, description="Masks smaller than this are empty [px].")
    same_threshold: float = Field(45.0, ge=0, description="Predicted object pixels whose colour changed less than this since the last frame (motion compensated) are certain object [0-255 RGB units]; 0 = off.")
    bg_lock: int = Field(0, ge=-1, description="Background pixels this far [px] from the object and the occluder that look as they did keep their label; -1 = off. "
        "0: right up to the object's outline, so an unchanged shadow or floor beside it is never absorbed (with 2 px a mask crept 2 px a frame into a "
        "box's floor shadow, and each absorbed pixel was then locked as object).")
    remember_hidden: bool = Field(True, description="Keep the occluded part of the object (amodal mask) while it is hidden.")
    lost_ratio: float = Field(0.2, gt=0, lt=1, description="Lost when the visible area drops below this share of the predicted visible area.")
    point_window: float = Field(0.3, gt=0, le=1, description="A point prompt first searches a square of this share of the image's shorter side.")
    seed: int = Field(0, description="Seed of OpenCV's RNG before each GrabCut (its k-means), for reproducible masks.")
    # initialisation without a prompt
    detect_side: int = Field(240, ge=32, description="Detection runs at most this longest side [px].")
    history_frames: int = Field(30, ge=2, description="Frames back the detector may look for a frame in which the hands were elsewhere.")
    min_hand_motion: float = Field(0.02, gt=0, description="A hand must have moved this far since that frame [share of the image diagonal].")
    hand_reach: float = Field(0.06, gt=0, description="A candidate must come this close to a hand [share of the image diagonal].")
    confirm_frames: int = Field(5, ge=2, description="A detection is accepted once this many of the last confirm_window frames had a candidate of steady area.")
    confirm_window: int = Field(10, ge=2, description="Frames over which confirm_frames candidates are counted.")
    steady_area: float = Field(0.3, gt=0, le=1, description="Steady area: the smallest counted candidate is at least this share of the largest.")
    motion_threshold: float = Field(8.0, gt=0, description="A carried pixel differs from the camera-motion-compensated earlier frame by more than this (5x5 mean) [0-255 RGB units].")
    max_detect_area: float = Field(0.25, gt=0, le=1, description="Largest detected object [share of the image area].")
    refine_window: float = Field(1.0, gt=0, description="A detection is refined by GrabCut in a window this much larger on each side [share of its size].")
    refine_grow: float = Field(0.15, ge=0, description="The detection grown by this much is probable object [share of its size].")
    refine_iterations: int = Field(4, ge=1, description="GrabCut iterations refining a detection.")
    occluder_margin: float = Field(0.0075, ge=0, description="Detection ignores pixels this close to the occluder (its edge colours bleed; a fitted silhouette is off by a few pixels) [share of the image diagonal].")
    min_detect_area: float = Field(0.001, gt=0, description="Smallest detected object [share of the image area].")


class ScaleConfig(Strict):
    """Scale search (paper numbers)."""

    lo: float = Field(0.5, gt=0, description="Smallest scale tried (paper: 0.5).")
    hi: float = Field(1.5, gt=0, description="Largest scale tried (paper: 1.5).")
    steps: int = Field(13, ge=2, description="Scales tried, evenly spaced (paper: 13).")
    reference_frames: int = Field(8, ge=1, description="Clean reference frames scored (paper: 8).")
    depth_sigma: float = Field(0.05, gt=0, description="Depth tolerance sigma of the score [m] (paper: 0.05).")
    reregister_above: float = Field(0.25, ge=0, description="Re-register the poses and search again once when |s* - 1| exceeds this (paper: 0.25).")
    min_area: int = Field(200, ge=1, description="Reference frames need at least this many mask pixels.")
    refine: bool = Field(True, description="Interpolate s* between grid steps: the vertex of the parabola through the best score and its two "
        "neighbours (our addition; False keeps the paper's grid value). One grid step is 8% of s at s = 1.")
    rounds: int = Field(2, ge=1, description="Estimate-and-re-track rounds of the object stage: the poses tracked at the old scale pull s* towards it, "
        "so each round's s* moves part of the way and the next starts from poses re-tracked at it.")
    pose_rounds: int = Field(6, ge=1, description="Tracker rounds that refine each reference pose at each scale before it is scored.")
    max_occlusion: float = Field(0.2, ge=0, le=1, description="Reference frames may have at most this share of the mask's outline region covered by occluders.")


class TrackerConfig(Strict):
    """Tracker settings; thresholds and cooldown are the paper's numbers."""

    a_depth: float = Field(0.5, ge=0, description="Weight of the depth cue in the health score.")
    a_mask: float = Field(0.5, ge=0, description="Weight of the mask cue in the health score.")
    healthy_above: float = Field(0.20, description="h above this: healthy (paper: 0.20).")
    reregister_at: float = Field(0.15, description="h at or below this: re-registration (paper: 0.15).")
    cooldown_frames: int = Field(10, ge=0, description="Frames after a re-registration before the next one (paper: 10).")
    interpolate: bool = Field(True, description="Interpolate frozen low-confidence stretches from healthy neighbours.")
    depth_sigma: float = Field(0.05, gt=0, description="Depth tolerance of h_depth [m].")
    hypotheses: int = Field(64, ge=4, description="Pose hypotheses rendered per refinement round.")
    rounds: int = Field(4, ge=1, description="Refinement rounds of a healthy frame.")
    elites: int = Field(4, ge=1, description="Best poses kept between rounds; each round samples around them.")
    motion_penalty: float = Field(0.001, ge=0, description="Score lost per degree and per cm away from the predicted pose (temporal prior).")
    degraded_rounds: int = Field(4, ge=0, description="Extra rounds of a degraded frame.")
    sigma_trans: float = Field(0.03, gt=0, description="Initial translation spread [m] (doubled along the viewing ray).")
    sigma_rot_deg: float = Field(8.0, gt=0, description="Initial rotation spread [deg].")
    shrink: float = Field(0.55, gt=0, le=1, description="Spread factor per round.")
    render_size: int = Field(96, ge=16, description="Largest side [px] of the square crop hypotheses are rendered and compared in.")
    render_min: int = Field(64, ge=16, description="Smallest crop side [px]: the crop is rendered at the image's own resolution between the two (rounded up to 8 px), so a large object keeps the pixels that fix its depth and a small one is not upsampled.")
    register_yaws: int = Field(24, ge=1, description="Yaw steps per up-axis in the global search.")
    register_keep: int = Field(8, ge=1, description="Best global hypotheses refined further.")
    min_mask_px: int = Field(30, ge=1, description="A mask smaller than this is no observation (object hidden).")
    floor_penalty: float = Field(0.05, ge=0, description="Score lost per cm below the floor z = 0.")
    support_penalty: float = Field(0.02, ge=0, description="Score lost per cm of gap to the nearest support (floor or hands); 0 disables the prior.")
    support_tolerance: float = Field(0.03, ge=0, description="Gap to a support [m] that costs nothing.")
    body_penalty: float = Field(0.0, ge=0, description="Score lost per cm that the deepest of the body's points (``ObjectTracker.set_body``: the object stage gives the torso, head and upper arms) lies inside the object beyond ``body_tolerance``; 0 disables it. "
        "The occluder only says the object is behind the person's front surface, and inside the torso is behind it too: a carried box was tracked 11 cm deep in the back of the person carrying it. "
        "Off by default: at 0.05 it took that box out of the torso in one run of the benchmark job (CD-o 54.9 -> 16.4 cm) and put it 50 cm beyond the person in another (99.3 cm), "
        "and with the whole body in it a seated person's chair was pushed away (docs/benchmarks.md).")
    body_tolerance: float = Field(0.02, ge=0, description="Depth of a body point inside the object [m] that costs nothing (the fitted body is not the person's exact surface).")
    grasp_penalty: float = Field(0.02, ge=0, description="Score lost per cm that a grasping hand slides over the object between frames; 0 disables the grasp prior.")
    grasp_tolerance: float = Field(0.02, ge=0, description="Slide of a grasping hand's centroid over the object [m] (in the object's frame) that costs nothing.")
    grasp_engage: float = Field(0.03, ge=0, description="A hand grasps when one of its points is this close to the object's surface [m] at the accepted pose.")
    seed: int = Field(0, description="Random seed of the hypothesis sampling (tracking is deterministic).")
