"""Camera rotation from the background on frames warped by known rotations (K R K^-1), with a
moving 'person' patch masked out."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.perception.camera_motion import CameraMotion, rotation_angles_deg
from hahoi_batch.perception.config import CameraMotionConfig

W, H = 640, 480
K = np.array([520.0, 520.0, W / 2, H / 2])
KM = np.array([[K[0], 0, K[2]], [0, K[1], K[3]], [0, 0, 1]])


def _scene(rng) -> np.ndarray:
    """A textured panorama larger than the view (so rotated views stay filled)."""
    big = rng.integers(0, 255, (H // 8, W // 8, 3), dtype=np.uint8)
    big = cv2.resize(big, (W, H), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(big, (3, 3), 0)


def _view(scene: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The scene seen by a camera rotated by R (camera-0 -> camera-t coordinates)."""
    Hm = KM @ R @ np.linalg.inv(KM)
    return cv2.warpPerspective(scene, Hm, (W, H), borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("redetect_every", [1, 10])
def test_recovers_known_rotations_with_a_moving_person_masked(redetect_every, monkeypatch):
    detections = []
    detect = cv2.goodFeaturesToTrack
    monkeypatch.setattr(cv2, "goodFeaturesToTrack", lambda *a, **k: detections.append(1) or detect(*a, **k))
    rng = np.random.default_rng(0)
    scene = _scene(rng)
    T = 12
    angles = np.stack([np.linspace(0, 0.03, T), np.linspace(0, -0.02, T), 0.01 * np.sin(np.arange(T))], 1)
    truth = rot.to_matrix(rot.from_axis_angle(angles))
    cm = CameraMotion(K, CameraMotionConfig(redetect_every=redetect_every))
    for t in range(T):
        frame = _view(scene, truth[t])
        mask = np.zeros((H, W), np.float32)
        x = 200 + 10 * t  # a person crossing: its pixels move unlike the background
        frame[100:400, x:x + 120] = rng.integers(0, 255, (300, 120, 3), dtype=np.uint8)
        mask[100:400, x:x + 120] = 1.0
        cm.update(frame, mask)
    est = cm.rotations()
    assert est.shape == (T, 3, 3) and np.allclose(est[0], np.eye(3))
    err = rotation_angles_deg(np.einsum("tij,tkj->tik", est, truth))
    assert err.max() < 0.15, err  # of up to ~2 degrees of motion
    assert cm.failed_pairs == 0
    # tracks carried across pairs (the crossing person's pixels dropped as it moves onto them)
    assert len(detections) == (T - 1 if redetect_every == 1 else 2)


def test_static_camera_stays_identity_and_blank_frames_do_not_fail():
    rng = np.random.default_rng(1)
    scene = _scene(rng)
    cm = CameraMotion(K)
    for _ in range(4):
        cm.update(scene.copy())
    cm.update(np.zeros_like(scene))  # no texture: the pair is counted as failed, rotation kept
    assert rotation_angles_deg(cm.rotations()).max() < 0.01
    assert cm.failed_pairs == 1


def test_a_slow_object_the_mask_missed_does_not_turn_a_static_camera():
    """A textured patch sliding under a pixel a frame (a pushed cart outside the person mask) is an
    inlier of every frame pair; fitted pair by pair its motion biased each rotation the same way
    (about 1 degree over such a clip). Fitted against the keyframe, its tracks are dropped."""
    rng = np.random.default_rng(2)
    scene = _scene(rng)
    big = _scene(np.random.default_rng(3))[:160, :400]  # textured like the background, a tenth of its area
    cm = CameraMotion(K)
    T = 60
    for t in range(T):
        frame = scene.copy()
        x = 0.6 * t  # sub-pixel steps, drawn with a sub-pixel shift
        shifted = cv2.warpAffine(big, np.float32([[1, 0, x], [0, 1, 0]]), (400, 160), borderMode=cv2.BORDER_REFLECT)
        frame[280:440, 120:320] = shifted[:, 100:300]
        cm.update(frame)
    assert cm.failed_pairs == 0
    assert rotation_angles_deg(cm.rotations()).max() < 0.1
