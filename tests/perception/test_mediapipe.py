"""MediaPipe keypoints: decoding geometry (no models needed) and the real models on sample videos."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from hahoi_batch.perception import mediapipe as mp
from hahoi_batch.perception.mediapipe import (
    HAND_FROM_POSE,
    HAND_TRACKED,
    MediaPipeKeypoints,
    NoPersonError,
    Roi,
    SequenceKeypoints,
    keypoints_from_video,
)
from hahoi_batch.video import InputError, iter_frames
from tests.perception import models_dir, sample

L_SHOULDER, R_SHOULDER, L_WRIST, R_WRIST, L_HIP, R_HIP = 11, 12, 15, 16, 23, 24


# ---------------------------------------------------------------------------- no models needed


def test_anchor_counts_match_models():
    assert mp.ssd_anchors(224, (8, 16, 32, 32, 32)).shape == (2254, 2)
    assert mp.ssd_anchors(192, (8, 16, 16, 16)).shape == (2016, 2)
    a = mp.ssd_anchors(224, (8, 16, 32, 32, 32))
    assert a[0] == pytest.approx([0.5 / 28, 0.5 / 28]) and a[1] == pytest.approx(a[0])  # 2 per cell
    assert a[-1] == pytest.approx([6.5 / 7, 6.5 / 7])


def test_decode_and_weighted_nms():
    anchors = np.array([[0.5, 0.5], [0.5, 0.5], [0.1, 0.1]], np.float32)
    raw = np.zeros((3, 6), np.float32)
    raw[:, 2:4] = 22.4  # w = h = 0.1
    raw[1, 0] = 2.24  # shifted by 0.01 in x
    raw[:, 4:6] = [1.0, -1.0]  # keypoint offset in pixels
    logits = np.array([3.0, 1.0, -5.0], np.float32)
    dets = mp.decode_detections(raw, logits, anchors, 224, 1, 0.5)
    assert len(dets) == 2  # third below the score threshold
    out = mp.weighted_nms(dets, 0.3)
    assert len(out) == 1 and out.scores[0] == pytest.approx(1 / (1 + math.exp(-3)))
    w = np.array([1 / (1 + math.exp(-3)), 1 / (1 + math.exp(-1))])
    cx = (0.5 * w[0] + 0.51 * w[1]) / w.sum()
    assert (out.boxes[0, 0] + out.boxes[0, 2]) / 2 == pytest.approx(cx, abs=1e-6)
    assert out.keypoints[0, 0] == pytest.approx([0.5 + 1 / 224, 0.5 - 1 / 224], abs=1e-6)  # both at the anchor + offset


def test_roi_geometry():
    roi = Roi(100.0, 50.0, 80.0, math.pi / 2)
    # crop centre -> ROI centre; the crop's up direction points to the image's right (+x)
    assert roi.to_image(np.array([[128.0, 128.0]]), 256)[0] == pytest.approx([100, 50])
    up = roi.to_image(np.array([[128.0, 0.0]]), 256)[0]
    assert up == pytest.approx([140, 50])
    # the letterbox ROI maps the crop's middle band onto the whole frame
    img = mp._Image(np.zeros((480, 640, 3), np.uint8))
    whole = img.whole()
    corners = whole.to_image(np.array([[0.0, 28.0], [224.0, 196.0]]), 224)  # 480 / 640 * 224 = 168 rows
    assert corners[0] == pytest.approx([-0.5, -0.5]) and corners[1] == pytest.approx([639.5, 479.5])


def test_crop_samples_the_rotated_region():
    """A bright dot ends up where the ROI geometry says, at several rotations and scales."""
    frame = np.zeros((300, 400, 3), np.uint8)
    cv2.circle(frame, (260, 120), 4, (255, 255, 255), -1)
    for rot in (0.0, 0.7, math.pi / 2, -2.5):
        for size in (120.0, 700.0):  # 700 px into 128 px uses a downscaled level
            roi = Roi(230.0, 150.0, size, rot)
            crop = mp._Image(frame).crop(roi, 128)[..., 0]
            yy, xx = np.nonzero(crop > 0.5 * crop.max())
            centroid = np.array([xx.mean() + 0.5, yy.mean() + 0.5])  # crop coordinates
            assert roi.to_image(centroid[None], 128)[0] == pytest.approx([260, 120], abs=1.5 * max(1.0, size / 128))


def test_rect_transformation_shift_and_square():
    roi = mp._rect_to_roi(10.0, 20.0, 4.0, 8.0, 0.0, 2.0, -0.5)
    assert (roi.cx, roi.cy, roi.size) == pytest.approx((10.0, 16.0, 16.0))
    roi = mp._rect_to_roi(10.0, 20.0, 4.0, 8.0, math.pi / 2, 1.0, -0.5)  # shift follows the rotation
    assert (roi.cx, roi.cy) == pytest.approx((14.0, 20.0))


# ---------------------------------------------------------------------------- real models


@pytest.fixture(scope="session")
def cache(tmp_path_factory):
    return models_dir(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def detector(cache):
    return MediaPipeKeypoints(cache)


def _run_video(detector, name, mask_every=10):
    """(frames' FrameKeypoints, {index: frame} for every mask_every-th frame); masks kept only there."""
    detector.reset()
    results, frames = [], {}
    for i, _, frame in iter_frames(sample(name)):
        k = detector.process(frame)
        if i % mask_every == 0:
            frames[i] = frame
        else:
            k.mask = None
        results.append(k)
    return results, frames


@pytest.fixture(scope="module", params=["dumbbell_squat.mp4", "table_lift.mp4"])
def video(request, detector):
    results, frames = _run_video(detector, request.param)
    return request.param, results, frames


def test_person_found_in_most_frames(video):
    name, results, _ = video
    present = np.array([k.present for k in results])
    assert present.mean() >= 0.9, name
    # ROI re-use: the detector runs only to start and when tracking is lost
    assert sum(k.detected for k in results) <= max(3, 0.05 * len(results))


def test_landmarks_inside_image_and_mask(video):
    name, results, frames = video
    for k in results:
        if not k.present:
            continue
        x, y = k.landmarks[:, 0], k.landmarks[:, 1]
        assert np.all((x > -0.02 * k.width) & (x < 1.02 * k.width) & (y > -0.02 * k.height) & (y < 1.02 * k.height)), name
        assert np.all(np.isfinite(k.world_landmarks))
    near = []
    for i in frames:
        k = results[i]
        assert k.mask is not None and k.mask.shape == (k.height, k.width) and k.mask.dtype == np.float32
        r = int(0.02 * math.hypot(k.width, k.height))
        grown = cv2.dilate((k.mask > 0.5).astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8))
        xy = np.round(k.landmarks[k.visibility > 0.8, :2]).astype(int)
        xy = np.clip(xy, 0, [k.width - 1, k.height - 1])
        near.append(grown[xy[:, 1], xy[:, 0]].mean())
        assert 0.005 < (k.mask > 0.5).mean() < 0.6  # a person-sized region, not the frame
    assert np.mean(near) >= 0.95, name


def test_body_is_upright_and_wrists_located(video):
    name, results, _ = video
    p = [k for k in results if k.present]
    lm = np.array([k.landmarks for k in p])
    vis = np.array([k.visibility for k in p])
    hips_y = lm[:, [L_HIP, R_HIP], 1].mean(1)
    shoulders_y = lm[:, [L_SHOULDER, R_SHOULDER], 1].mean(1)
    assert (hips_y > shoulders_y).mean() >= 0.95
    assert (vis[:, [L_WRIST, R_WRIST]] > 0.5).mean(0).min() >= 0.6
    world = np.array([k.world_landmarks for k in p])
    assert np.abs(world[:, [L_HIP, R_HIP]].mean(1)).max() < 0.05  # hip-centred [m]
    shoulder_width = np.linalg.norm(world[:, L_SHOULDER] - world[:, R_SHOULDER], axis=1)
    assert 0.2 < np.median(shoulder_width) < 0.6
    # the person's left wrist is on the image right for a person facing the camera at the start
    k0 = p[0]
    if name == "dumbbell_squat.mp4":
        assert k0.landmarks[L_WRIST, 0] > k0.landmarks[R_WRIST, 0]


def test_hands(video):
    name, results, _ = video
    p = [k for k in results if k.present]
    present = np.array([k.hand_present for k in p])
    agree = []
    for k in p:
        for s, wrist in ((0, L_WRIST), (1, R_WRIST)):
            if k.hand_present[s]:
                hand = k.hand_landmarks[s]
                size = np.ptp(hand[:, :2], axis=0).max()
                # the hand's wrist sits at the body model's wrist (same side); a few frames with
                # fingers hidden behind the object get a poor hand estimate
                agree.append(np.linalg.norm(hand[0, :2] - k.landmarks[wrist, :2]) < max(1.0 * size, 15))
                assert np.all(np.isfinite(k.hand_world_landmarks[s]))
                assert 0.05 < np.ptp(k.hand_world_landmarks[s], axis=0).max() < 0.3  # a hand's extent [m]
    assert np.mean(agree) >= 0.95, name
    if name == "dumbbell_squat.mp4":  # both hands in full view all along
        assert present.mean(0).min() >= 0.9
        handed = np.array([k.handedness for k in p])
        assert (handed[present[:, 0], 0] < 0.5).mean() > 0.9 and (handed[present[:, 1], 1] > 0.5).mean() > 0.9
        sources = np.array([k.hand_source for k in p])
        assert (sources == HAND_TRACKED).mean() > 0.9 and HAND_FROM_POSE in sources[0]
    else:  # hands small and gripping the table edges: found in part of the clip
        assert present.any(axis=0).all()


def _frame(name, index):
    for i, _, frame in iter_frames(sample(name)):
        if i == index:
            return frame
    raise AssertionError


def _converged(detector, frame, passes=3):
    """Keypoints after a few passes over one frame (the ROI settles as on a still video)."""
    detector.reset()
    for _ in range(passes):
        k = detector.process(frame)
    return k


@pytest.mark.parametrize("name,index", [("dumbbell_squat.mp4", 40), ("table_lift.mp4", 100)])
def test_rotated_frame_gives_same_landmarks(detector, name, index):
    frame = _frame(name, index)
    h = frame.shape[0]
    a = _converged(detector, frame)
    b = _converged(detector, np.ascontiguousarray(np.rot90(frame, k=-1)))  # 90 deg clockwise
    assert a.present and b.present
    back = np.stack([b.landmarks[:, 1], h - 1 - b.landmarks[:, 0]], axis=1)  # rotate back
    err = np.linalg.norm(back - a.landmarks[:, :2], axis=1)[a.visibility > 0.5]
    assert np.median(err) < 3.0 and np.percentile(err, 90) < 8.0, err
    for s in (0, 1):
        if a.hand_present[s] and b.hand_present[s]:
            hb = b.hand_landmarks[s]
            herr = np.linalg.norm(np.stack([hb[:, 1], h - 1 - hb[:, 0]], 1) - a.hand_landmarks[s, :, :2], axis=1)
            assert np.median(herr) < 3.0
    iou = ((a.mask > 0.5) & (np.rot90(b.mask) > 0.5)).sum() / ((a.mask > 0.5) | (np.rot90(b.mask) > 0.5)).sum()
    assert iou > 0.9


def test_large_frame_reported_in_original_pixels(detector):
    frame = _frame("table_lift.mp4", 100)
    f = 3
    big = cv2.resize(frame, (frame.shape[1] * f, frame.shape[0] * f), interpolation=cv2.INTER_CUBIC)
    a = _converged(detector, frame)
    b = _converged(detector, big)
    assert b.mask.shape == big.shape[:2]
    err = np.linalg.norm((b.landmarks[:, :2] + 0.5) / f - 0.5 - a.landmarks[:, :2], axis=1)
    assert np.median(err) < 2.0


def test_palm_detector_finds_a_hand_without_a_body(detector):
    """A hand alone on a plain background: no body, so the palm detector must find it."""
    frame = _frame("table_lift.mp4", 100)
    k = _converged(detector, frame)
    assert k.hand_present[0]
    cx, cy = k.hand_landmarks[0, :, :2].mean(0).astype(int)
    half = 80  # about twice the hand's size
    canvas = np.full((480, 640, 3), 90, np.uint8)
    canvas[120:360, 200:440] = cv2.resize(frame[cy - half:cy + half, cx - half:cx + half], (240, 240),
                                          interpolation=cv2.INTER_CUBIC)
    detector.reset()
    r = detector.process(canvas)
    assert not r.present and r.hand_present.sum() == 1
    side = int(np.argmax(r.hand_present))
    assert r.hand_source[side] == mp.HAND_FROM_PALM
    # the hand lies where the patch put it (its wrist inside the pasted square)
    assert np.all((r.hand_landmarks[side, :, :2] > [190, 110]) & (r.hand_landmarks[side, :, :2] < [450, 370]))


@pytest.mark.parametrize("kind", ["blank", "noise"])
def test_no_person(detector, kind):
    rng = np.random.default_rng(0)
    img = np.zeros((480, 640, 3), np.uint8) if kind == "blank" else rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    detector.reset()
    for _ in range(2):
        k = detector.process(img)
        assert not k.present and k.detected and k.mask is None
        assert np.isnan(k.landmarks).all()


def test_no_person_video_raises(tmp_path, cache):
    import av

    path = tmp_path / "empty_room.mp4"
    rng = np.random.default_rng(1)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=10)
        s.width, s.height, s.pix_fmt = 320, 240, "yuv420p"
        for _ in range(5):
            img = rng.integers(0, 256, (240, 320, 3), dtype=np.uint8)
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)
    with pytest.raises(NoPersonError, match="no person found in any of its 5 frames") as exc:
        keypoints_from_video(path, cache, hands=False)
    assert isinstance(exc.value, InputError)  # an input problem: the runner does not retry it


def test_track_sequence_arrays(cache):
    det = MediaPipeKeypoints(cache, hands=True)
    frames = [(i, t, f) for i, t, f in iter_frames(sample("dumbbell_squat.mp4")) if i < 12]
    seq = det.track(frames)
    assert isinstance(seq, SequenceKeypoints) and len(seq) == 12
    assert seq.landmarks.shape == (12, 33, 3) and seq.world_landmarks.shape == (12, 33, 3)
    assert seq.hand_landmarks.shape == (12, 2, 21, 3) and seq.hand_present.shape == (12, 2)
    assert seq.masks.shape == (12, seq.height, seq.width) and seq.masks.dtype == np.uint8
    assert seq.times == pytest.approx([f[1] for f in frames])
    assert seq.present_fraction == 1.0 and seq.detected.sum() == 1
    k = seq.frame(5)
    assert k.present and k.mask.shape == (seq.height, seq.width)
    from hahoi_batch import npz  # stage outputs are stored as npz without pickle

    back = npz.loads(npz.dumps(seq), SequenceKeypoints)
    assert np.array_equal(back.hand_landmarks, seq.hand_landmarks, equal_nan=True)
    assert np.array_equal(back.masks, seq.masks) and back.width == seq.width


def _to_640x480(frame):
    """Pad to 4:3 (black) and resize to 640x480."""
    h, w = frame.shape[:2]
    big_w = max(w, h * 4 // 3)
    canvas = np.zeros((big_w * 3 // 4, big_w, 3), np.uint8)
    y0, x0 = (canvas.shape[0] - h) // 2, (big_w - w) // 2
    canvas[y0:y0 + h, x0:x0 + w] = frame
    return cv2.resize(canvas, (640, 480), interpolation=cv2.INTER_AREA)


def test_roi_is_reused_between_frames(cache):
    """The body detector runs on the first frame and when tracking is lost, not on every frame: the
    landmark ROI of one frame seeds the next (speed is measured by ``tools/bench.py human``, not
    here: timings on a shared machine are no test)."""
    for name in ("dumbbell_squat.mp4", "table_lift.mp4"):
        det = MediaPipeKeypoints(cache, hands=False)
        out = [det.process(_to_640x480(f)) for i, _, f in iter_frames(sample(name)) if i < 40]
        assert out[0].detected and np.mean([k.present for k in out]) > 0.9, name
        assert sum(k.detected for k in out) <= 4, (name, [k.detected for k in out])
