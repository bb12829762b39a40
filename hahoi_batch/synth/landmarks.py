"""Exact keypoints of a known body motion, in the keypoint detector's format: the benchmark's way to
split the human error into the detector's share and the fit's.

The landmarks are the fit's own model points (``fit_rig().landmark_weights`` over the posed
vertices, the 2 x 21 hand points of the body model) seen through the given camera, with full
visibility and confidence: a fit to them carries no detector error, only what the fit's priors,
schedule and monocular depth leave. ``ExactKeypoints`` serves them frame by frame where
``stages.human.reconstruct_human`` expects a detector.
"""

from __future__ import annotations

import numpy as np

from hahoi_batch.fitting.skeleton import BODY_POINTS, POINT
from hahoi_batch.perception.mediapipe import NUM_BODY, FrameKeypoints, SequenceKeypoints
from hahoi_batch.structures import Camera
from hahoi_batch.synth.cameras import project

_POINTS = np.array(BODY_POINTS)
_HIPS = [POINT["left_hip"], POINT["right_hip"]]


def exact_keypoints(body_model, shape, root_pos, joint_rot, world_to_camera, intrinsics, width: int, height: int,
                    times) -> SequenceKeypoints:
    """Detections of a body motion seen by a pinhole camera.

    body_model: the body model the motion is in; shape (P,), root_pos (T, 3) [m], joint_rot (T, J, 4)
    xyzw as in ``BodyTrack``; world_to_camera: (3, 4) or (T, 3, 4) ``[R | t]`` (OpenCV axes);
    intrinsics: (4,) or (T, 4) fx, fy, cx, cy [px]; times: (T,) [s].
    Returns ``SequenceKeypoints`` with the 21 modelled body landmarks (pixels, and hip-centred
    world landmarks in camera axes [m]) and both hands (pixels, wrist-centred world points [m]),
    visibility / presence / hand scores 1; the other 12 body landmarks are NaN with visibility 0.
    """
    posed = body_model.forward(shape, root_pos, joint_rot, with_vertices=True)
    T = len(posed.joints)
    E = np.broadcast_to(np.asarray(world_to_camera, np.float64), (T, 3, 4))
    K = np.broadcast_to(np.asarray(intrinsics, np.float64), (T, 4))
    camera = Camera(intrinsics=K, world_to_camera=E, width=int(width), height=int(height))
    weights = np.asarray(body_model.fit_rig().landmark_weights, np.float64)
    body = np.einsum("kv,tvd->tkd", weights, posed.vertices.astype(np.float64))  # (T, 21, 3) world
    hands = posed.hand_pos.astype(np.float64).reshape(T, 2, 21, 3)
    uv, z = project(np.concatenate([body, hands.reshape(T, 42, 3)], 1), camera)  # one projection of all 63 points
    R = E[:, :, :3]  # (T, 3, 3): relative points need the rotation only
    hips = body[:, _HIPS].mean(1, keepdims=True)
    landmarks = np.full((T, NUM_BODY, 3), np.nan, np.float32)
    landmarks[:, _POINTS, :2] = uv[:, :21]
    zb = z[:, :21]
    landmarks[:, _POINTS, 2] = (zb - zb[:, _HIPS].mean(1, keepdims=True)) * K[:, None, 0] / zb
    visibility = np.zeros((T, NUM_BODY), np.float32)
    visibility[:, _POINTS] = 1.0
    world = np.full((T, NUM_BODY, 3), np.nan, np.float32)
    world[:, _POINTS] = np.einsum("tij,tnj->tni", R, body - hips)  # hip-centred, camera axes
    hand_2d = np.zeros((T, 2, 21, 3), np.float32)
    hand_2d[..., :2] = uv[:, 21:].reshape(T, 2, 21, 2)
    ones = np.ones((T, 2), np.float32)
    return SequenceKeypoints(
        width=int(width), height=int(height), times=np.asarray(times, np.float64), present=np.ones(T, bool),
        pose_score=np.ones(T, np.float32), detected=np.zeros(T, bool), landmarks=landmarks, visibility=visibility,
        presence=visibility.copy(), world_landmarks=world, hand_present=np.ones((T, 2), bool), hand_score=ones,
        handedness=np.tile(np.array([0.0, 1.0], np.float32), (T, 1)), hand_landmarks=hand_2d,
        hand_world_landmarks=np.einsum("tij,tnkj->tnki", R, hands - hands[:, :, :1]).astype(np.float32),
        hand_source=np.ones((T, 2), np.int8),
        pose_roi=np.full((T, 4), np.nan, np.float32), hand_rois=np.full((T, 2, 4), np.nan, np.float32),
    )


class ExactKeypoints:
    """A detector stand-in (``reset()``, ``process(rgb)``) that returns the exact keypoints of a
    rendered synthetic sequence, frame after frame.

    trajectory: the sequence's ``Trajectory`` as rendered (``RenderedSequence.sequence``'s
    kinematic one: its camera is the rendering camera); body_model: the model of its body;
    person_masks: (T, H, W) bool rendered person masks (``synth.video.load_masks``), handed on as
    the detector's person mask so that camera-motion tracking masks the person out as it does with
    the real detector; None: no mask.
    """

    def __init__(self, body_model, trajectory, person_masks: np.ndarray | None = None):
        b, cam = trajectory.body, trajectory.camera
        self.keypoints = exact_keypoints(body_model, b.shape, b.root_pos, b.joint_rot, cam.world_to_camera,
                                         cam.intrinsics, cam.width, cam.height, trajectory.source_time)
        if person_masks is not None:  # stored as the detector's masks are: probability x 255
            self.keypoints.masks = np.asarray(person_masks, bool).astype(np.uint8) * 255
        self._t = 0

    def reset(self) -> None:
        self._t = 0

    def process(self, frame_rgb_uint8: np.ndarray) -> FrameKeypoints:
        """The next frame's exact keypoints; ``frame_rgb_uint8`` (H, W, 3) must be the rendered size."""
        kp, t = self.keypoints, self._t
        if t >= len(kp):
            raise IndexError(f"exact keypoints: frame {t} asked for, the sequence has {len(kp)}")
        if frame_rgb_uint8.shape[:2] != (kp.height, kp.width):
            raise ValueError(f"exact keypoints: frame of {frame_rgb_uint8.shape[1]}x{frame_rgb_uint8.shape[0]} px, "
                             f"the camera renders {kp.width}x{kp.height}")
        self._t += 1
        return kp.frame(t)
