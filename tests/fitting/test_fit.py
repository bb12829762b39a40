"""Skeleton kinematics against the body model, and the temporal fit + world frame on keypoints made
by projecting a ground-truth synthetic motion through a known, tilted camera (no detector)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from hahoi_batch.fitting.fit import axis_angle_to_matrix
from hahoi_batch.fitting.metrics import human_metrics, main_joint_indices
from hahoi_batch.fitting.skeleton import POINT, Skeleton
from hahoi_batch.fitting.world import FOOT_POINTS, WorldConfig, estimate_world
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.perception.mediapipe import SequenceKeypoints
from hahoi_batch.stages.human import HumanConfig, fit_world, intrinsics_prior
from hahoi_batch.synth.landmarks import exact_keypoints


@pytest.fixture(scope="module")
def skeleton(anny):
    return Skeleton(anny, dtype=torch.float64)


def test_axis_angle_matches_rotations_module():
    aa = np.random.default_rng(0).normal(0, 1.0, (50, 3))
    aa[0] = 0.0
    ours = axis_angle_to_matrix(torch.tensor(aa)).numpy()
    assert np.abs(ours - rot.to_matrix(rot.from_axis_angle(aa))).max() < 1e-9


def test_forward_matches_the_body_model(anny, skeleton):
    rng = np.random.default_rng(1)
    T = 4
    pose = rng.normal(0, 0.3, (T, len(skeleton.fitted), 3))
    root_q = rot.normalize(rng.normal(size=(T, 4)))
    root_p = rng.normal(size=(T, 3))
    shape = skeleton.base_shape.numpy()
    ref = anny.forward(shape, root_p, skeleton.full_rotations(pose, root_q), with_vertices=True)
    out = skeleton.forward(torch.tensor(shape), torch.tensor(root_p), torch.tensor(rot.to_matrix(root_q)), torch.tensor(pose))
    assert np.abs(out.joints.numpy() - ref.joints).max() < 1e-5
    assert np.abs(out.hands.numpy() - ref.hand_pos).max() < 1e-5
    # body points = the COCO-WholeBody regressor of the posed vertices (rigid with one bone)
    regressed = np.einsum("kv,tvd->tkd", skeleton._body_weights, ref.vertices.astype(np.float64))
    assert np.median(np.linalg.norm(out.body.numpy() - regressed, axis=-1)) < 0.02


def test_shape_linearisation_tracks_the_model(anny, skeleton):
    shape = skeleton.base_shape.numpy() + 0.02
    joints, _, _ = skeleton.rest(torch.tensor(shape))
    exact = anny.rest(shape).joints
    assert np.abs(joints.numpy() - exact).max() < 0.01


def _camera(pitch_deg: float, distance: float = 3.5):
    """World-to-camera (R, t) of a camera at 1.2 m height looking along +y at the person, pitched
    down by ``pitch_deg``; the person (Anny faces -y) faces it."""
    base = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # cam x = x, cam y = -z, cam z = y
    a = np.deg2rad(pitch_deg)
    tilt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    R = tilt @ base
    centre = np.array([0.0, -distance, 1.2])
    return R, -R @ centre


def _keypoints(body_model, body, fps, R, t, K, W, H) -> SequenceKeypoints:
    """Exact detections of ``body`` (shape, root_pos, joint_rot) seen by camera (R, t), K."""
    T = len(body.root_pos)
    return exact_keypoints(body_model, body.shape, body.root_pos, body.joint_rot, np.concatenate([R, t[:, None]], 1),
                           K, W, H, np.arange(T) / fps)


@pytest.mark.parametrize("motion,obj", [("lift", "box"), ("carry", "box")])
def test_fit_recovers_motion_and_gravity(anny, motion, obj):
    """Exact keypoints of a synthetic clip seen by a camera pitched 15 degrees down: the fit
    reprojects within 1% of the image height, finds the world's up axis within a few degrees of
    gravity and keeps the feet on the ground. Without detector error the fit is well inside the
    issue's targets (measured PA-MPJPE 16 / 8 mm, world MPJPE 23 / 10 mm for lift / carry); the
    bounds leave room for the platform's arithmetic."""
    from hahoi_batch.synth.motion import SynthSpec, generate

    seq = generate(SynthSpec.from_dict({"seed": 5, "motion": motion, "object": obj, "frames": 45}), anny)
    W, H = 640, 480
    K = intrinsics_prior(W, H, 60.0)
    R, t = _camera(15.0)
    kp = _keypoints(anny, seq.trajectories["kinematic"].body, seq.fps, R, t, K, W, H)
    config = HumanConfig()
    fit, frame, body = fit_world(kp, K, seq.fps, anny, config)
    gt = seq.trajectories["kinematic"].body
    main = main_joint_indices(anny)
    m = human_metrics(body.joint_pos[:, main], gt.joint_pos[:, main], seq.fps)
    assert m["pa_mpjpe_mm"] < 30, m
    assert m["w_mpjpe_mm"] < 50, m
    assert np.nanmedian(fit.reproj_px) < 0.01 * H
    # gravity: world up in camera coordinates vs the true one (R maps world z to camera)
    up_true = R @ np.array([0.0, 0.0, 1.0])
    assert np.degrees(np.arccos(np.clip(frame.rotation[2] @ up_true, -1, 1))) < 6.0
    posed = anny.forward(body.shape, body.root_pos, body.joint_rot, with_vertices=True)
    assert posed.vertices[..., 2].min() > -0.05  # nothing deeper than 5 cm below the ground
    assert abs(float(np.median(posed.vertices[..., 2].min(axis=1)))) < 0.04  # standing on it


def test_world_frame_from_a_tilted_floor():
    """Stance points on a plane tilted 20 degrees in camera coordinates: the plane's normal is up,
    the origin lies on it under the first pelvis, and the frame is right-handed."""
    rng = np.random.default_rng(0)
    T = 60
    a = np.deg2rad(20)
    up = np.array([0.0, -np.cos(a), -np.sin(a)])  # camera y is down
    u = np.array([1.0, 0.0, 0.0])
    v = np.cross(up, u)
    # feet walking over a 1 m x 1 m patch, each foot planted for 10 frames at a time
    points = np.zeros((T, 21, 3))
    centre = np.array([0.0, 1.5, 4.0])
    for k in range(4):
        steps = rng.uniform(-0.6, 0.6, (T // 10, 2)).repeat(10, axis=0)
        points[:, FOOT_POINTS[k]] = centre + steps[:, :1] * u + steps[:, 1:] * v
    points[:, [POINT["left_shoulder"], POINT["right_shoulder"]]] = centre + 1.4 * up
    points[:, [POINT["left_ankle"], POINT["right_ankle"]]] = centre + 0.1 * up
    pelvis = np.tile(centre + 0.95 * up, (T, 1))
    frame = estimate_world(points, pelvis, np.ones(T, bool), 30.0, np.zeros(4), WorldConfig(min_extent=0.3))
    assert frame.up_source == "ground"
    assert np.degrees(np.arccos(frame.rotation[2] @ up)) < 1.0
    assert np.allclose(frame.rotation @ frame.rotation.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(frame.rotation) > 0.999
    assert abs(frame.to_world(pelvis[:1])[0, 2] - 0.95) < 1e-6
    assert np.abs(frame.to_world(pelvis[:1])[0, :2]).max() < 1e-6


def _squat(body, frames=45, fps=30.0):
    """A squat of ``body`` (any body model with SMPL-X joint names): (shape, root_pos, joint_rot)."""
    t = np.arange(frames) / fps
    idx = body.joint_index
    aa = np.zeros((frames, len(body.joint_names), 3))
    bend = 0.5 * (1 - np.cos(2 * np.pi * t / 1.5))
    for s, sign in (("left", 1.0), ("right", -1.0)):
        aa[:, idx(f"{s}_hip"), 0] = -1.0 * bend
        aa[:, idx(f"{s}_knee"), 0] = 1.6 * bend
        aa[:, idx(f"{s}_ankle"), 0] = -0.6 * bend
        aa[:, idx(f"{s}_shoulder"), 1] = sign * 0.9
        aa[:, idx(f"{s}_elbow"), 1] = sign * 0.8 * bend
    shape = np.zeros(len(body.shape_labels), np.float32)
    shape[:2] = 0.8, -0.5
    root = np.zeros((frames, 3))
    root[:, 2] = -body.rest(shape).vertices[:, 2].min() - 0.25 * bend
    return shape, root, rot.from_axis_angle(aa)


def test_fit_of_an_smplx_body(smplx_body):
    """The same fit with SMPL-X (a synthetic model file in the official layout): exact keypoints of a
    squat, camera pitched 15 degrees down. The fitter reads the landmarks and joint roles from the
    model's ``fit_rig``; nothing in it is Anny-specific."""
    body = smplx_body
    shape, root, joint_rot = _squat(body)
    posed = body.forward(shape, root, joint_rot, with_vertices=True)
    rig = body.fit_rig()
    W, H = 640, 480
    K = intrinsics_prior(W, H, 60.0)
    R, t = _camera(15.0)
    skeleton = Skeleton(body)
    assert np.allclose(skeleton._body_weights, rig.landmark_weights)
    truth = SimpleNamespace(shape=shape, root_pos=root, joint_rot=joint_rot)
    kp = _keypoints(body, truth, 30.0, R, t, K, W, H)
    fit, frame, track = fit_world(kp, K, 30.0, body, HumanConfig())
    assert np.nanmedian(fit.reproj_px) < 0.005 * H
    main = [body.joint_index(n) for n in ("pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
                                          "right_ankle", "spine3", "neck", "head", "left_shoulder", "right_shoulder",
                                          "left_elbow", "right_elbow", "left_wrist", "right_wrist")]
    m = human_metrics(track.joint_pos[:, main], posed.joints[:, main], 30.0)
    assert m["pa_mpjpe_mm"] < 30 and m["w_mpjpe_mm"] < 60, m
    up_true = R @ np.array([0.0, 0.0, 1.0])
    assert np.degrees(np.arccos(np.clip(frame.rotation[2] @ up_true, -1, 1))) < 3.0
    verts = body.forward(track.shape, track.root_pos, track.joint_rot, with_vertices=True).vertices
    assert verts[..., 2].min() > -0.05
