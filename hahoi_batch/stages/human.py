"""Human stage: the interaction anchor. Video -> keypoints -> temporal body fit -> gravity-aligned
world frame -> ``BodyTrack`` + ``Camera`` per frame, with QC figures.

Steps (``reconstruct_human``):

1. keypoints of every frame (``perception.mediapipe``: body 33 + both hands, original pixels,
   rotation metadata applied by ``video.iter_frames``);
2. intrinsics from the sidecar, else the prior: principal point at the centre, horizontal field of
   view ``HumanConfig.hfov_deg`` (typical of phone and webcam lenses);
3. the camera-frame fit (``fitting.fit``), the world frame from the feet (``fitting.world``), then
   a world-frame refinement that keeps soles on the ground and planted feet still;
4. exact forward kinematics of the body model in the world frame.

Camera motion: the camera's rotation is tracked on the background (``perception.camera_motion``;
person masked out) and kept out of the body's trajectory: the fit lives in the first frame's
camera coordinates, and every frame gets its own extrinsics. Camera translation is not estimated
(hand-held shake and pans are rotation-dominated; an orbiting camera is not supported). Frames
without a person (someone leaving and re-entering the view) are interpolated between the nearest
observed frames (``bridge_gaps``: root linearly, joint rotations by slerp) and flagged in
``HumanResult.observed``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from hahoi_batch.fitting.fit import Ground, HumanFit, fit_sequence
from hahoi_batch.fitting.skeleton import Skeleton, sole_heights
from hahoi_batch.fitting.world import FOOT_POINTS, WorldFrame, estimate_world
from hahoi_batch.stages.base import SetupError, Stage
from hahoi_batch.stages.human_config import HumanConfig
from hahoi_batch.structures import BodyTrack, Camera


def intrinsics_prior(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """(4,) fx, fy, cx, cy [px]: square pixels, centred principal point, the given field of view."""
    f = 0.5 * width / np.tan(np.deg2rad(hfov_deg) / 2)
    return np.array([f, f, width / 2.0, height / 2.0])


@dataclass
class HumanResult:
    """The human stage's output for one video of T frames.

    body: world-frame ``BodyTrack``; camera: intrinsics and world-to-camera extrinsics per frame;
    times: (T,) source presentation times [s]; observed: (T,) a person was detected;
    stance: (T, 4) sole points in stance (left heel, left toe, right heel, right toe);
    keypoints_2d: (T, 21, 2) detected body landmarks used by the fit [px] (NaN where missing);
    qc: QC figures (see ``human_qc``); timings: seconds per step.
    """

    body: BodyTrack
    camera: Camera
    times: np.ndarray
    observed: np.ndarray
    stance: np.ndarray
    qc: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    person_masks: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0), np.uint8))
    """(T, h, ceil(w / 8)) uint8: the detector's visible-person mask of each frame, long side
    ``PERSON_MASK_SIDE`` px, bit-packed along x (``np.packbits``); empty where the stage kept none
    (precomputed keypoints or body). Unlike the fitted body's silhouette, it leaves out what covers
    the person: a pushed chair in front of the legs."""
    person_mask_width: int = 0
    """w of ``person_masks`` [px]."""

    def person_mask(self, t: int, width: int, height: int) -> np.ndarray | None:
        """Frame t's visible-person mask at (height, width) [px] as bool, or None when not kept."""
        if len(self.person_masks) <= t or not self.person_mask_width:
            return None
        import cv2

        small = np.unpackbits(self.person_masks[t], axis=-1, count=self.person_mask_width)
        return cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR) > 0


PERSON_MASK_SIDE = 96
"""Long side [px] of the visible-person masks a HumanResult keeps (about 700 bytes per frame)."""


def _small_person_mask(mask: np.ndarray | None, width: int, height: int) -> np.ndarray:
    """A detector mask (H, W) (probabilities, or None) -> (h, ceil(w / 8)) packed bits."""
    import cv2

    s = PERSON_MASK_SIDE / max(width, height)
    w, h = max(1, round(width * s)), max(1, round(height * s))
    if mask is None:
        return np.zeros((h, (w + 7) // 8), np.uint8)
    small = cv2.resize(np.asarray(mask, np.float32), (w, h), interpolation=cv2.INTER_AREA) > 0.5
    return np.packbits(small, axis=-1)


def human_qc(body_model, body: BodyTrack, fit: HumanFit, frame: WorldFrame, fps: float, height: int) -> dict:
    """QC figures of a world-frame fit (``fit`` and ``body`` in world coordinates).

    reproj_median_px / reproj_median_frac: median 2D error of the confident body landmarks [px] /
    [image heights]; below_ground_max_m: deepest any body vertex goes below z = 0 over the clip;
    foot_slide_median_mps: median horizontal speed of sole points in stance [m/s];
    stance_fraction: share of (frame, sole point) pairs in stance; present_fraction; up_source.
    """
    # posed in chunks: a whole clip's vertices at once would hold (T, V, 3) floats
    lowest = np.concatenate([body_model.forward(body.shape, body.root_pos[s:s + 128], body.joint_rot[s:s + 128],
                                                with_vertices=True).vertices[..., 2].min(axis=1)
                             for s in range(0, body.num_frames, 128)])
    feet = fit.body_points[:, FOOT_POINTS]  # the fit is in world coordinates
    st = frame.stance[1:] & frame.stance[:-1]
    slide = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1) * fps
    med = float(np.nanmedian(fit.reproj_px)) if np.isfinite(fit.reproj_px).any() else float("nan")
    return {
        "reproj_median_px": med,
        "reproj_median_frac": med / height,
        "below_ground_max_m": float(max(0.0, -lowest.min())),
        "foot_slide_median_mps": float(np.median(slide[st])) if st.any() else 0.0,
        "stance_fraction": float(frame.stance.mean()),
        "present_fraction": float(fit.observed.mean()),
        "up_source": frame.up_source,
    }


def _torch_device(name: str) -> str:
    import warnings

    import torch

    if name.startswith("cuda") and not torch.cuda.is_available():
        warnings.warn(f"fit.device {name!r}: no CUDA device visible, fitting on the CPU", stacklevel=3)
        return "cpu"
    return name


def bridge_gaps(root_pos: np.ndarray, joint_rot: np.ndarray, observed: np.ndarray):
    """Frames without a person: root positions (T, 3) interpolated linearly and joint rotations
    (T, J, 4) by slerp between the nearest observed frames on either side (held at the clip's
    ends). Observed frames are returned unchanged."""
    from hahoi_batch.geometry import rotations as rot

    root_pos, joint_rot = root_pos.copy(), joint_rot.copy()
    seen = np.flatnonzero(observed)
    if len(seen) == 0 or len(seen) == len(observed):
        return root_pos, joint_rot
    for t in np.flatnonzero(~np.asarray(observed, bool)):
        k = np.searchsorted(seen, t)
        a, b = seen[max(k - 1, 0)], seen[min(k, len(seen) - 1)]
        w = 0.0 if a == b else (t - a) / (b - a)  # a == b before the first / after the last observed frame
        root_pos[t] = (1 - w) * root_pos[a] + w * root_pos[b]
        joint_rot[t] = rot.slerp(joint_rot[a], joint_rot[b], w)
    return root_pos, joint_rot


def fit_world(kp, intrinsics: np.ndarray, fps: float, body_model, config: HumanConfig, log=None,
              camera_rotations: np.ndarray | None = None):
    """Keypoints -> (HumanFit in world coordinates, WorldFrame, BodyTrack). camera_rotations:
    (T, 3, 3) camera-0 to camera-t rotations (None: static camera)."""
    skeleton = Skeleton(body_model, device=_torch_device(config.fit.device))
    cam_fit = fit_sequence(kp, intrinsics, skeleton, config.fit, log=log, camera_rotations=camera_rotations)
    soles = sole_heights(skeleton, cam_fit.shape, FOOT_POINTS)
    frame = estimate_world(cam_fit.body_points, cam_fit.joints[:, 0], cam_fit.observed, fps, soles, config.world)
    R = frame.rotation
    init = HumanFit(
        shape=cam_fit.shape, root_pos=frame.to_world(cam_fit.root_pos),
        root_rot=np.einsum("ij,tjk->tik", R, cam_fit.root_rot), pose=cam_fit.pose,
        joints=frame.to_world(cam_fit.joints), body_points=frame.to_world(cam_fit.body_points),
        hand_points=frame.to_world(cam_fit.hand_points), reproj_px=cam_fit.reproj_px,
        observed=cam_fit.observed, seconds=cam_fit.seconds,
    )
    ground = Ground(rotation=R.T, translation=frame.origin, stance=frame.stance, sole_heights=soles, points=FOOT_POINTS)
    fit = fit_sequence(kp, intrinsics, skeleton, config.fit, log=log, ground=ground, init=init,
                       camera_rotations=camera_rotations)
    fit.seconds += cam_fit.seconds
    root_pos, joint_rot = bridge_gaps(fit.root_pos, fit.joint_rotations(skeleton), fit.observed)
    posed = body_model.forward(fit.shape, root_pos, joint_rot)
    body = BodyTrack(
        shape=fit.shape.astype(np.float32), root_pos=root_pos.astype(np.float32),
        root_quat=joint_rot[:, 0].astype(np.float32), joint_rot=joint_rot.astype(np.float32),
        joint_pos=posed.joints, hand_pos=posed.hand_pos,
    )
    return fit, frame, body


def reconstruct_human(video_path, body_model, config: HumanConfig | None = None, *,
                      intrinsics: np.ndarray | None = None, keypoints_file=None, detector=None, hands_file=None,
                      params_file=None, log=None) -> HumanResult:
    """Run the human stage on one video file.

    intrinsics: (4,) fx, fy, cx, cy [px] of the upright original frame (sidecar), else the prior.
    keypoints_file: precomputed COCO-WholeBody keypoints (``perception.precomputed``) used
    instead of the embedded detector (2D only: the fit skips its 3D terms).
    hands_file: precomputed HaMeR-style hands (``perception.precomputed_hands``) in place of the
    keypoint source's hands, for the frames and sides they give.
    params_file: precomputed world-grounded SMPL-X parameters (GVHMR / WHAM style,
    ``perception.precomputed_body``): the body is taken from them (``human_from_params``), no
    keypoints are detected and nothing is fitted; needs an SMPL-X / SMPL-H ``body_model``.
    Raises ``video.InputError`` for unreadable videos or keypoint files, ``NoPersonError`` when
    (almost) no frame has a person, ``ModelsMissing`` when the keypoint models are not pulled.
    """
    from hahoi_batch.perception.camera_motion import CameraMotion, rotation_angles_deg
    from hahoi_batch.perception.mediapipe import MediaPipeKeypoints, NoPersonError, SequenceKeypoints
    from hahoi_batch.perception.precomputed import load_coco_wholebody, person_box_mask
    from hahoi_batch.video import InputError, iter_frames, probe

    config = config or HumanConfig()
    info = probe(video_path)
    K = np.asarray(intrinsics, np.float64) if intrinsics is not None else intrinsics_prior(info.width, info.height, config.hfov_deg)
    if params_file is not None:
        from hahoi_batch.perception.precomputed_body import load_smpl_world_params

        times = np.asarray(info.times, np.float64)
        params = load_smpl_world_params(params_file, len(times))
        return human_from_params(params, body_model, K, times, info.width, info.height, config, source=str(params_file))
    motion = CameraMotion(K, config.camera_motion) if config.camera_motion.enabled else None
    hands = None
    if hands_file is not None:  # read first: a bad file fails before minutes of detection
        from hahoi_batch.perception.precomputed_hands import apply_hands, load_hamer_hands

        hands = load_hamer_hands(hands_file, info.frame_count, info.width, info.height)
    t0 = time.perf_counter()
    person_masks: list[np.ndarray] = []
    mask_width = 0
    if keypoints_file is not None:
        kp = load_coco_wholebody(keypoints_file, info.frame_count, info.width, info.height, info.times)
        if motion is not None:
            for t, _, rgb in iter_frames(video_path):
                motion.update(rgb, person_box_mask(kp, t) if t < len(kp) else None)
    else:
        det = detector or MediaPipeKeypoints(config.keypoints.models_dir, num_threads=config.keypoints.threads,
                                             hands=config.keypoints.hands)
        frames = []
        det.reset()
        for _, _, rgb in iter_frames(video_path):
            fk = det.process(rgb)
            if motion is not None:
                motion.update(rgb, fk.mask)
            person_masks.append(_small_person_mask(fk.mask, rgb.shape[1], rgb.shape[0]))
            mask_width = max(1, round(rgb.shape[1] * PERSON_MASK_SIDE / max(rgb.shape[:2])))
            fk.mask = None  # full-size masks cost H x W bytes per frame: only the small copy is kept
            frames.append(fk)
        if not frames:
            raise InputError(f"{video_path}: no frames decoded")
        kp = SequenceKeypoints.stack(frames, info.times[: len(frames)], keep_masks=False)
    if hands is not None:
        kp = apply_hands(kp, hands)
    t_kp = time.perf_counter() - t0
    if kp.present_fraction < max(config.min_present_fraction, 1e-9):
        raise NoPersonError(f"{video_path}: a person was found in {int(kp.present.sum())} of {len(kp)} frames "
                            f"(need {config.min_present_fraction:.0%})")
    times = np.asarray(info.times[: len(kp)], dtype=np.float64)
    fps = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 and times[-1] > times[0] else info.fps
    rotations = np.tile(np.eye(3), (len(kp), 1, 1))
    turned = 0.0
    if motion is not None:
        estimate = motion.rotations()[: len(kp)]
        turned = float(rotation_angles_deg(estimate).max())
        if turned > config.camera_motion.static_below_deg:
            rotations = estimate
    fit, frame, body = fit_world(kp, K, fps, body_model, config, log=log, camera_rotations=rotations)
    T = len(kp)
    E = frame.world_to_camera()
    camera = Camera(
        intrinsics=np.tile(K.astype(np.float32), (T, 1)),
        world_to_camera=np.einsum("tij,jk->tik", rotations, E).astype(np.float32),
        width=kp.width, height=kp.height,
    )
    qc = human_qc(body_model, body, fit, frame, fps, kp.height)
    qc["camera_rotation_max_deg"] = turned  # as tracked (the fit used it only above static_below_deg)
    qc["camera_moving"] = bool(turned > config.camera_motion.static_below_deg)
    kept = np.stack(person_masks[:T]) if len(person_masks) >= T else np.zeros((0, 0, 0), np.uint8)
    return HumanResult(
        body=body, camera=camera, times=times, observed=fit.observed, stance=frame.stance, qc=qc,
        timings={"keypoints_s": t_kp, "fit_s": fit.seconds, "frames": T,
                 "keypoints_ms_per_frame": 1000 * t_kp / T, "fit_ms_per_frame": 1000 * fit.seconds / T},
        person_masks=kept, person_mask_width=mask_width if len(kept) else 0,
    )


def human_from_params(params, body_model, intrinsics: np.ndarray, times: np.ndarray, width: int, height: int,
                      config: HumanConfig | None = None, source: str = "precomputed") -> HumanResult:
    """The human stage's result from precomputed world-grounded SMPL parameters
    (``perception.precomputed_body.SmplWorldParams``) instead of a fit: the body as given, its
    world re-expressed in ours (ground z = 0 and gravity from the feet in stance, origin under the
    first pelvis: ``fitting.world.estimate_world``), the camera from the in-camera parameters.

    body_model: an SMPL-X / SMPL-H body (``bodies.smplx_body.SmplxBody``), the model the
    parameters were estimated with; intrinsics: (4,) or (T, 4) fx, fy, cx, cy [px] (the file's
    own ``K`` wins when it has one); times: (T,) frame times [s]. Raises ``InputError`` when the
    body model cannot take SMPL parameters.
    """
    from smplx.joint_names import JOINT_NAMES

    from hahoi_batch.bodies.smplx_body import C
    from hahoi_batch.geometry import rotations as rot
    from hahoi_batch.video import InputError

    config = config or HumanConfig()
    if not hasattr(body_model, "from_smpl_params"):
        raise InputError(f"{source}: SMPL parameters need body_model smplx or smplh, not {body_model.name!r}")
    T = len(params)
    poses = {JOINT_NAMES[1 + k]: params.body_pose[:, k] for k in range(21)}
    if params.hand_pose is not None:  # SMPL-X order: left fingers are joints 25-39, right 40-54
        for side, first in ((0, 25), (1, 40)):
            poses.update({JOINT_NAMES[first + k]: params.hand_pose[:, side, k] for k in range(15)})
    shape, root_p, q = body_model.from_smpl_params(params.betas, params.global_orient, params.transl, poses)

    # Ground and gravity from the feet, as for a fit (the parameters' world may have any axes).
    rig = body_model.fit_rig()
    rest = body_model.rest(shape)
    feet = list(FOOT_POINTS)
    soles = rig.landmark_weights[feet] @ rest.vertices[:, 2].astype(np.float64) - float(rest.vertices[:, 2].min())
    points = np.zeros((T, len(rig.landmark_weights), 3))
    for s in range(0, T, 128):  # the modelled landmarks, from the posed mesh, a chunk at a time
        verts = body_model.forward(shape, root_p[s:s + 128], q[s:s + 128], with_vertices=True).vertices
        points[s:s + 128] = np.einsum("kv,tvd->tkd", rig.landmark_weights, verts.astype(np.float64))
    fps = (T - 1) / (times[-1] - times[0]) if T > 1 and times[-1] > times[0] else 30.0
    observed = np.ones(T, bool)
    frame = estimate_world(points, root_p, observed, fps, soles, config.world)
    Rf = frame.rotation
    joint_rot = q.copy()
    joint_rot[:, 0] = rot.multiply(np.broadcast_to(rot.from_matrix(Rf), (T, 4)), q[:, 0])
    root_pos = frame.to_world(root_p)
    joints, hands, lowest = [], [], np.inf
    for s in range(0, T, 128):  # the world-frame body, and its lowest vertex for the QC, in one pass
        c = body_model.forward(shape, root_pos[s:s + 128], joint_rot[s:s + 128], with_vertices=True)
        joints.append(c.joints)
        hands.append(c.hand_pos)
        lowest = min(lowest, float(c.vertices[..., 2].min()))
    body = BodyTrack(shape=shape.astype(np.float32), root_pos=root_pos.astype(np.float32),
                     root_quat=joint_rot[:, 0].astype(np.float32), joint_rot=joint_rot.astype(np.float32),
                     joint_pos=np.concatenate(joints), hand_pos=np.concatenate(hands))

    # Camera: x_cam = R_ws x_smpl + t_ws (SMPL rotates about J_0), x_smpl = C^T x_p, x_p = Rf^T x_world + origin.
    j0 = body_model.smpl_pelvis(shape)
    Rw = rot.to_matrix(rot.from_axis_angle(params.global_orient))
    Rc = rot.to_matrix(rot.from_axis_angle(params.cam_orient))
    R_ws = Rc @ np.swapaxes(Rw, 1, 2)
    t_ws = j0 + params.cam_transl - np.einsum("tij,tj->ti", R_ws, j0 + params.transl)
    R = R_ws @ C.T @ Rf.T
    t = np.einsum("tij,j->ti", R_ws @ C.T, frame.origin) + t_ws
    K = params.intrinsics if params.intrinsics is not None else np.broadcast_to(np.asarray(intrinsics, np.float64), (T, 4))
    camera = Camera(intrinsics=np.asarray(K, np.float32), world_to_camera=np.concatenate([R, t[..., None]], axis=2).astype(np.float32),
                    width=width, height=height)

    world_points = frame.to_world(points)
    st = frame.stance[1:] & frame.stance[:-1]
    slide = np.linalg.norm(np.diff(world_points[:, feet, :2], axis=0), axis=-1) * fps
    qc = {
        "source": "precomputed_smpl",
        "below_ground_max_m": float(max(0.0, -lowest)),
        "foot_slide_median_mps": float(np.median(slide[st])) if st.any() else 0.0,
        "stance_fraction": float(frame.stance.mean()),
        "present_fraction": 1.0,
        "up_source": frame.up_source,
    }
    return HumanResult(body=body, camera=camera, times=np.asarray(times, np.float64), observed=observed,
                       stance=frame.stance, qc=qc, timings={"frames": T})


__all__ = ["HumanConfig", "HumanResult", "intrinsics_prior", "reconstruct_human", "fit_world", "human_qc",
           "human_from_params"]


def _run(inp) -> HumanResult:
    """The stage's run (``stages.base.Stage``): the ingested video and its sidecar's inputs."""
    from hahoi_batch.perception.models import ModelsMissing
    from hahoi_batch.stages.ingest import sidecar_intrinsics
    from hahoi_batch.stages.sidecar import precomputed_inputs

    ingested = inp.load("ingest")
    try:
        return reconstruct_human(ingested.local_path, inp.body, inp.config, intrinsics=sidecar_intrinsics(ingested.sidecar),
                                 **precomputed_inputs(ingested.sidecar, "human"))
    except ModelsMissing as e:
        raise SetupError(str(e)) from e


STAGE = Stage("human", HumanResult, _run, needs=("ingest",), applies=lambda kind: kind == "video", config=HumanConfig,
              qc=lambda result: result.qc)
"""The human anchor of a video: keypoints, temporal fit, world frame, camera."""
