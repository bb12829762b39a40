"""Body (33) and hand (2 x 21) keypoints plus the person mask, with MediaPipe's models on LiteRT.

This re-implements, in numpy + OpenCV, the parts of MediaPipe's pose and holistic graphs that turn
the ``.tflite`` outputs into landmarks (the graph options quoted below are read off
``google-ai-edge/mediapipe``'s ``mediapipe/modules/*/*.pbtxt``); the models themselves run under
``ai_edge_litert.interpreter.Interpreter``. Model files come from ``perception.models`` (Apache-2.0,
``hahoi-batch models pull``).

Per frame (``MediaPipeKeypoints.process``):

1. Body ROI. With no ROI from the previous frame, the BlazePose detector runs on the whole frame
   letterboxed to 224x224 (input in [-1, 1], zero border), SSD anchors of ``SsdAnchorsCalculator``
   (5 layers, strides 8/16/32/32/32, fixed anchor size, 2 anchors per layer and cell: 2254),
   sigmoid scores (logits clipped to +-100), weighted NMS (IoU > 0.3). Its keypoints 0 (mid hip) and
   1 (size/rotation point) give a square ROI: centre = hip, side = 2 |kp1 - kp0| * 1.25, rotation =
   90 deg - angle(kp0 -> kp1), so that the body is upright in the crop (``PoseDetectionToRoi``).
2. The ROI is cropped with an affine warp (edge pixels replicated outside the frame) to 256x256
   ([0, 1]) for ``pose_landmark_full``: 39 points
   (33 body + 2 auxiliary alignment points + 4 unused), refined on the 64x64 heatmap (7x7 window),
   the pose flag (person present when >= ``min_tracking_confidence``), world landmarks and the
   segmentation logits. Everything is mapped back to original image pixels by inverting the crop.
3. Tracking: the next frame's ROI comes from the auxiliary points 33 (hip centre) and 34 (scale
   point) the same way (``PoseLandmarksToRoi``, x1.25), so the detector runs only when the
   person was lost. Unlike MediaPipe (which waits for the next frame), a frame whose tracked ROI
   fails is retried at once with a fresh detection, since this is offline processing.
4. Hands (``HandLandmarksLeftAndRight`` of holistic): per side, an ROI from the pose wrist, pinky
   and index points (centre = estimated middle-finger point (2 index + pinky) / 3, side = 2 x its
   distance to the wrist x 2.7, shifted by -0.1 side along the hand, rotated so the fingers point
   up) when the pose wrist's visibility exceeds 0.1. Holistic then re-crops with a small
   ``hand_recrop`` model, which is not among the embedded files. Here the hand-landmark model
   (224x224, [0, 1]) runs on that pose ROI (scaled x2.3 instead: ``POSE_HAND_ROI_SCALE``) and then,
   as the re-crop, up to twice on the ROI of its own landmarks (``HandLandmarksToRect``: palm points,
   rotation wrist -> middle MCP, x2.0, shift -0.1). A hand is present when its presence score is
   >= 0.5. The following frames track the ROI from the previous hand landmarks while it stays near
   the pose ROI. Sides the pose could not place (no body, or wrist not visible) fall back to the
   palm detector (192x192, [0, 1], 4 layers, strides 8/16/16/16, 2016 anchors, score >= 0.5,
   weighted NMS), run on the body ROI (or the whole frame without a body), with MediaPipe's palm
   ROI (box, rotation wrist -> middle MCP, x2.6, shift -0.5). A palm-found hand goes to the side
   whose pose wrist is nearest, or by the hand model's handedness without a pose. The hand model
   assumes mirrored (selfie) images, so for ordinary video its "Left" score is the probability of
   a right hand: that is ``handedness`` here.

Coordinates: image pixels of the frame passed in (upright, original resolution), x right, y down,
OpenCV convention (pixel centres at integer coordinates). Rotations are in radians, clockwise on
screen. Large frames are resized (area filter) for the model crops; results are always reported in
original pixels. Hands are indexed by the *person's* side: slot 0 = left hand (pose landmarks 15,
17, 19, 21), slot 1 = right hand.

Not done here (MediaPipe does them in its live graphs): landmark smoothing (One-Euro filter) and
segmentation smoothing between frames; temporal smoothing belongs to the body-model fit.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from hahoi_batch.perception.models import model_path
from hahoi_batch.video import InputError, iter_frames

BODY_LANDMARKS = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel", "right_heel",
    "left_foot_index", "right_foot_index",
)
"""The 33 BlazePose body landmarks; left/right are the person's own sides."""

HAND_LANDMARKS = (
    "wrist", "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip", "index_mcp", "index_pip",
    "index_dip", "index_tip", "middle_mcp", "middle_pip", "middle_dip", "middle_tip", "ring_mcp",
    "ring_pip", "ring_dip", "ring_tip", "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)
"""The 21 hand landmarks of MediaPipe's hand model."""

HAND_SIDES = ("left", "right")
"""Hand slot order in every hand array: 0 = the person's left hand, 1 = the right hand."""

NUM_BODY = 33
NUM_HAND = 21

# Pose wrist / pinky / index landmarks per hand slot (HandLandmarksLeftAndRight).
_POSE_HAND_POINTS = ((15, 17, 19), (16, 18, 20))

# Scale of the hand ROI from the pose points. Holistic uses 2.7 for the input of its hand_recrop
# model; without that model the hand-landmark model runs on this ROI directly, and a tighter 2.3
# finds the hand in the first pass more often (sample videos: 96% vs 64% of frames).
POSE_HAND_ROI_SCALE = 2.3

# Hand points that define the next frame's hand ROI (HandLandmarksToRectCalculator).
_PALM_POINTS = [0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18]

# Hand-ROI provenance codes (FrameKeypoints.hand_source).
HAND_NONE, HAND_FROM_POSE, HAND_TRACKED, HAND_FROM_PALM = 0, 1, 2, 3


class NoPersonError(InputError):
    """No person was found in any frame of a video (an input problem: not retried)."""


# --------------------------------------------------------------------------------------------
# Geometry: rotated square ROIs and the affine crop.


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.clip(x, -80.0, 80.0)))


def _normalize_radians(a: float) -> float:
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


@dataclass(frozen=True)
class Roi:
    """A rotated square region of the image, the input of a model crop.

    cx, cy: centre [px, original image]; size: side length [px]; rotation [rad], clockwise on
    screen: the crop's up direction is the image direction (sin r, -cos r).
    """

    cx: float
    cy: float
    size: float
    rotation: float

    def as_array(self) -> np.ndarray:
        """(4,) float32: cx, cy, size, rotation."""
        return np.array([self.cx, self.cy, self.size, self.rotation], dtype=np.float32)

    def crop_to_image(self, n: int) -> np.ndarray:
        """(2, 3) affine matrix: crop coordinates of an n x n crop -> image pixels.

        Crop coordinates are continuous with the crop spanning [0, n] (the models' convention:
        normalized output x n); image pixels are OpenCV-convention (centres at integers).
        """
        k = self.size / n
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        a = np.array([[c * k, -s * k], [s * k, c * k]])
        b = np.array([self.cx, self.cy]) - a @ np.array([n / 2.0, n / 2.0])
        return np.hstack([a, b[:, None]])

    def to_image(self, pts: np.ndarray, n: int) -> np.ndarray:
        """Map (..., 2) crop coordinates of an n x n crop to image pixels."""
        m = self.crop_to_image(n)
        return pts @ m[:, :2].T + m[:, 2]

    def rotate_vectors(self, v: np.ndarray) -> np.ndarray:
        """Rotate (..., 2+) vectors' x, y from the crop frame into the image frame (z unchanged)."""
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        out = np.array(v, dtype=np.float64, copy=True)
        out[..., 0] = c * v[..., 0] - s * v[..., 1]
        out[..., 1] = s * v[..., 0] + c * v[..., 1]
        return out


def _rect_to_roi(cx, cy, w, h, rotation, scale, shift_y=0.0) -> Roi:
    """MediaPipe's RectTransformationCalculator (square_long, scale_x = scale_y, shift_x = 0), px."""
    cx = cx - h * shift_y * math.sin(rotation)
    cy = cy + h * shift_y * math.cos(rotation)
    return Roi(float(cx), float(cy), float(max(w, h) * scale), float(rotation))


def _rotation(p0, p1, target=math.pi / 2) -> float:
    """Rotation that turns the vector p0 -> p1 (image px) to ``target`` (DetectionsToRects)."""
    return _normalize_radians(target - math.atan2(-(p1[1] - p0[1]), p1[0] - p0[0]))


def _alignment_roi(center, scale_point, scale: float) -> Roi:
    """AlignmentPointsRects + RectTransformation: square of side 2 |scale_point - center| * scale."""
    size = 2.0 * math.hypot(scale_point[0] - center[0], scale_point[1] - center[1])
    return _rect_to_roi(center[0], center[1], size, size, _rotation(center, scale_point), scale)


def _landmarks_rect(pts: np.ndarray, rotation: float):
    """Tight rectangle of (N, 2) image points in a frame rotated by ``rotation``:
    (cx, cy, w, h) [px] (HandLandmarksToRectCalculator)."""
    c0 = (pts.min(0) + pts.max(0)) / 2.0
    c, s = math.cos(-rotation), math.sin(-rotation)
    d = pts - c0
    proj = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]], axis=1)
    lo, hi = proj.min(0), proj.max(0)
    pc = (lo + hi) / 2.0
    c, s = math.cos(rotation), math.sin(rotation)
    cx = c * pc[0] - s * pc[1] + c0[0]
    cy = s * pc[0] + c * pc[1] + c0[1]
    return cx, cy, hi[0] - lo[0], hi[1] - lo[1]


class _Image:
    """One RGB frame plus lazily built area-downscaled copies for large crops."""

    def __init__(self, rgb: np.ndarray):
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected an RGB uint8 image (H, W, 3), got {rgb.dtype} {rgb.shape}")
        self.rgb = np.ascontiguousarray(rgb)
        self.height, self.width = rgb.shape[:2]
        self._levels = {0: self.rgb}

    def _level(self, level: int) -> np.ndarray:
        if level not in self._levels:
            f = 2 ** level
            size = (max(1, round(self.width / f)), max(1, round(self.height / f)))
            self._levels[level] = cv2.resize(self.rgb, size, interpolation=cv2.INTER_AREA)
        return self._levels[level]

    def whole(self) -> Roi:
        """The letterbox ROI: the whole frame centred in a square (zero border)."""
        return Roi((self.width - 1) / 2.0, (self.height - 1) / 2.0, float(max(self.width, self.height)), 0.0)

    def square_tiles(self, min_aspect: float = 1.5) -> list[Roi]:
        """Square ROIs of side min(W, H) along the long side, overlapping by half or more; none
        for a frame closer to square than ``min_aspect``."""
        short, long = min(self.width, self.height), max(self.width, self.height)
        if long < min_aspect * short:
            return []
        count = math.ceil((long - short) / (0.5 * short)) + 1
        centres = np.linspace(short / 2.0, long - short / 2.0, count) - 0.5
        mid = (short - 1) / 2.0
        return [Roi(float(c), mid, float(short), 0.0) if self.width >= self.height else Roi(mid, float(c), float(short), 0.0)
                for c in centres]

    def crop(self, roi: Roi, n: int, replicate: bool = False) -> np.ndarray:
        """(n, n, 3) float32 crop with values 0..255 (bilinear). Outside the frame: black, or the
        nearest edge pixel with ``replicate`` (MediaPipe's default border for landmark crops;
        its detectors use the black border)."""
        m = roi.crop_to_image(n)
        # crop pixel centres (integers) sit at crop coordinates +0.5
        m[:, 2] += m[:, :2] @ np.array([0.5, 0.5])
        level = max(0, math.floor(math.log2(max(roi.size / n, 1.0))))
        src = self._level(level)
        if level:
            sx, sy = src.shape[1] / self.width, src.shape[0] / self.height
            m = np.diag([sx, sy]) @ m
            m[:, 2] += np.array([0.5 * sx - 0.5, 0.5 * sy - 0.5])
        border = cv2.BORDER_REPLICATE if replicate else cv2.BORDER_CONSTANT
        out = cv2.warpAffine(src, m, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=border, borderValue=0)
        return out.astype(np.float32)


# --------------------------------------------------------------------------------------------
# SSD detection decoding (SsdAnchorsCalculator, TensorsToDetectionsCalculator, NMS).


def ssd_anchors(input_size: int, strides: tuple[int, ...]) -> np.ndarray:
    """(N, 2) anchor centres x, y in [0, 1] for MediaPipe's fixed-size SSD anchors.

    Options as in the pose/palm graphs: aspect ratio 1.0 plus the interpolated-scale anchor
    (2 anchors per layer), fixed anchor size (w = h = 1), offset 0.5; layers with the same stride
    share one grid with all their anchors per cell.
    """
    anchors = []
    i = 0
    while i < len(strides):
        j = i
        while j < len(strides) and strides[j] == strides[i]:
            j += 1
        per_cell = 2 * (j - i)
        fm = math.ceil(input_size / strides[i])
        ys, xs = np.meshgrid(np.arange(fm), np.arange(fm), indexing="ij")
        centres = np.stack([(xs + 0.5) / fm, (ys + 0.5) / fm], axis=-1).reshape(-1, 1, 2)
        anchors.append(np.repeat(centres, per_cell, axis=1).reshape(-1, 2))
        i = j
    return np.concatenate(anchors).astype(np.float32)


@dataclass
class Detections:
    """SSD detections in normalized crop coordinates (after ``weighted_nms``: best first).

    boxes: (M, 4) xmin, ymin, xmax, ymax; keypoints: (M, K, 2) x, y; scores: (M,) in [0, 1].
    """

    boxes: np.ndarray
    keypoints: np.ndarray
    scores: np.ndarray

    def __len__(self) -> int:
        return len(self.scores)


def decode_detections(raw: np.ndarray, logits: np.ndarray, anchors: np.ndarray, input_size: int,
                      num_keypoints: int, min_score: float) -> Detections:
    """Decode SSD outputs (x, y, w, h, then keypoint x, y pairs, in input pixels relative to the
    anchor centre) into detections with sigmoid score >= min_score (unsorted, before NMS)."""
    scores = _sigmoid(np.clip(logits.reshape(-1).astype(np.float64), -100.0, 100.0))
    keep = np.nonzero(scores >= min_score)[0]
    r = raw[keep].astype(np.float64) / input_size
    a = anchors[keep].astype(np.float64)
    cx, cy = r[:, 0] + a[:, 0], r[:, 1] + a[:, 1]
    w, h = r[:, 2], r[:, 3]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    kps = r[:, 4:4 + 2 * num_keypoints].reshape(-1, num_keypoints, 2) + a[:, None, :]
    return Detections(boxes, kps, scores[keep].astype(np.float64))


def _area(b: np.ndarray) -> np.ndarray:
    return np.clip(b[..., 2] - b[..., 0], 0, None) * np.clip(b[..., 3] - b[..., 1], 0, None)


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one (4,) box with (M, 4) boxes (xmin, ymin, xmax, ymax)."""
    ix = np.clip(np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0]), 0, None)
    iy = np.clip(np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1]), 0, None)
    inter = ix * iy
    union = _area(box) + _area(boxes) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def weighted_nms(dets: Detections, iou_threshold: float = 0.3, max_detections: int | None = None) -> Detections:
    """MediaPipe's WEIGHTED non-max suppression: each kept detection's box and keypoints are the
    score-weighted mean of all detections overlapping it by IoU > iou_threshold (its own score is
    kept)."""
    order = np.argsort(-dets.scores, kind="stable")
    boxes, kps, scores = dets.boxes[order], dets.keypoints[order], dets.scores[order]
    out_b, out_k, out_s = [], [], []
    remaining = np.arange(len(scores))
    while len(remaining) and (max_detections is None or len(out_s) < max_detections):
        first = remaining[0]
        overlap = _iou(boxes[first], boxes[remaining]) > iou_threshold
        overlap[0] = True
        cand = remaining[overlap]
        w = scores[cand] / scores[cand].sum()
        out_b.append((boxes[cand] * w[:, None]).sum(0))
        out_k.append((kps[cand] * w[:, None, None]).sum(0))
        out_s.append(scores[first])
        remaining = remaining[~overlap]
    k = dets.keypoints.shape[1]
    return Detections(np.array(out_b).reshape(-1, 4), np.array(out_k).reshape(-1, k, 2), np.array(out_s))


# --------------------------------------------------------------------------------------------
# Models.


class _Model:
    """A LiteRT interpreter with one (1, size, size, 3) float32 image input; outputs in the order
    of their names (Identity, Identity_1, ...), which is the order of MediaPipe's graphs."""

    def __init__(self, path: Path, num_threads: int, size: int):
        from ai_edge_litert.interpreter import Interpreter

        self.interpreter = Interpreter(model_path=str(path), num_threads=num_threads)
        self.interpreter.allocate_tensors()
        inp = self.interpreter.get_input_details()[0]
        self.input_index = inp["index"]
        if tuple(int(v) for v in inp["shape"]) != (1, size, size, 3):
            raise RuntimeError(f"{path.name}: input shape {tuple(inp['shape'])}, expected (1, {size}, {size}, 3)")

        def key(d):
            name = d["name"]
            tail = name.rsplit("_", 1)[-1]
            return (name.rsplit("_", 1)[0] if tail.isdigit() else name, int(tail) if tail.isdigit() else -1)

        self.output_indices = [d["index"] for d in sorted(self.interpreter.get_output_details(), key=key)]

    def __call__(self, x: np.ndarray) -> list[np.ndarray]:
        self.interpreter.set_tensor(self.input_index, x[None].astype(np.float32, copy=False))
        self.interpreter.invoke()
        return [self.interpreter.get_tensor(i)[0] for i in self.output_indices]


def _refine_from_heatmap(xy: np.ndarray, heatmap: np.ndarray, kernel: int = 7, min_conf: float = 0.5) -> np.ndarray:
    """RefineLandmarksFromHeatmapCalculator: (N, 2) normalized crop x, y -> refined, using the
    sigmoid-weighted mean over a kernel x kernel window of each landmark's (H, W, N) heatmap."""
    hh, hw, _ = heatmap.shape
    out = xy.copy()
    off = (kernel - 1) // 2
    for i, (x, y) in enumerate(xy):
        col, row = int(x * hw), int(y * hh)
        if not (0 <= col < hw and 0 <= row < hh) or not (x >= 0 and y >= 0):
            continue
        r0, r1, c0, c1 = max(0, row - off), min(hh, row + off + 1), max(0, col - off), min(hw, col + off + 1)
        conf = _sigmoid(heatmap[r0:r1, c0:c1, i].astype(np.float64))
        total = conf.sum()
        if conf.max() >= min_conf and total > 0:
            rows, cols = np.mgrid[r0:r1, c0:c1]
            out[i] = ((cols * conf).sum() / hw / total, (rows * conf).sum() / hh / total)
    return out


@dataclass
class _Pose:
    score: float
    landmarks: np.ndarray  # (33, 3) px
    visibility: np.ndarray
    presence: np.ndarray
    world: np.ndarray  # (33, 3) m
    mask_logits: np.ndarray  # (256, 256)
    roi: Roi
    next_roi: Roi | None


@dataclass
class _Hand:
    score: float
    handedness: float  # P(right hand), un-mirrored image
    landmarks: np.ndarray  # (21, 3) px
    world: np.ndarray  # (21, 3) m
    roi: Roi
    next_roi: Roi


# --------------------------------------------------------------------------------------------
# Results.


def _nan(*shape) -> np.ndarray:
    return np.full(shape, np.nan, dtype=np.float32)


@dataclass
class FrameKeypoints:
    """Keypoints of one frame. Pixel coordinates are in the original frame (x right, y down,
    pixel centres at integers); missing values are NaN.

    present: a person was found (pose flag >= min_tracking_confidence).
    width, height: frame size [px].
    pose_score: the landmark model's pose flag in [0, 1] (0 when no ROI could be formed).
    landmarks: (33, 3) float32 x, y [px] and z: depth relative to the hips in the same pixel scale
        as x (smaller = nearer the camera), ``BODY_LANDMARKS`` order.
    visibility, presence: (33,) float32 in [0, 1]: the point is visible (not occluded) / inside the
        frame, as the model judges.
    world_landmarks: (33, 3) float32 [m], origin between the hips, axes of the image (x right,
        y down, z away from the camera).
    mask: (H, W) float32 person probability in [0, 1] from the landmark model, or None when no
        person (or masks were not asked for).
    hand_present: (2,) bool, slots ``HAND_SIDES`` (person's left, right).
    hand_score: (2,) float32 hand-presence score of the hand found (0 when none).
    handedness: (2,) float32 the hand model's probability that the hand is a right hand.
    hand_landmarks: (2, 21, 3) float32 x, y [px], z relative depth to the wrist [px scale].
    hand_world_landmarks: (2, 21, 3) float32 [m], origin near the hand's centre, image axes.
    hand_source: (2,) int8 how the hand ROI was found: HAND_NONE, HAND_FROM_POSE, HAND_TRACKED,
        HAND_FROM_PALM.
    pose_roi: (4,) float32 cx, cy, size [px], rotation [rad] the landmarks were computed in (NaN
        when none); hand_rois: (2, 4) the same for the hands.
    detected: the pose detector ran on this frame (tracking was lost or had not started).
    """

    present: bool
    width: int
    height: int
    pose_score: float = 0.0
    landmarks: np.ndarray = field(default_factory=lambda: _nan(NUM_BODY, 3))
    visibility: np.ndarray = field(default_factory=lambda: np.zeros(NUM_BODY, np.float32))
    presence: np.ndarray = field(default_factory=lambda: np.zeros(NUM_BODY, np.float32))
    world_landmarks: np.ndarray = field(default_factory=lambda: _nan(NUM_BODY, 3))
    mask: np.ndarray | None = None
    hand_present: np.ndarray = field(default_factory=lambda: np.zeros(2, bool))
    hand_score: np.ndarray = field(default_factory=lambda: np.zeros(2, np.float32))
    handedness: np.ndarray = field(default_factory=lambda: _nan(2))
    hand_landmarks: np.ndarray = field(default_factory=lambda: _nan(2, NUM_HAND, 3))
    hand_world_landmarks: np.ndarray = field(default_factory=lambda: _nan(2, NUM_HAND, 3))
    hand_source: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int8))
    pose_roi: np.ndarray = field(default_factory=lambda: _nan(4))
    hand_rois: np.ndarray = field(default_factory=lambda: _nan(2, 4))
    detected: bool = False


_PER_FRAME_ARRAYS = ("landmarks", "visibility", "presence", "world_landmarks", "hand_present", "hand_score",
                     "handedness", "hand_landmarks", "hand_world_landmarks", "hand_source", "pose_roi", "hand_rois")


@dataclass
class SequenceKeypoints:
    """``FrameKeypoints`` of T frames stacked along a leading axis (same units and conventions).

    width, height: frame size [px]; times: (T,) float64 [s] (frame index / 30 when unknown... or
        the times given to ``track``; NaN when none were given).
    present: (T,) bool; pose_score: (T,) float32; detected: (T,) bool.
    landmarks (T, 33, 3), visibility (T, 33), presence (T, 33), world_landmarks (T, 33, 3),
    hand_present (T, 2), hand_score (T, 2), handedness (T, 2), hand_landmarks (T, 2, 21, 3),
    hand_world_landmarks (T, 2, 21, 3), hand_source (T, 2) int8, pose_roi (T, 4), hand_rois (T, 2, 4).
    masks: (T, H, W) uint8 person probability x 255 (0 where no person), or None when not kept.
    """

    width: int
    height: int
    times: np.ndarray
    present: np.ndarray
    pose_score: np.ndarray
    detected: np.ndarray
    landmarks: np.ndarray
    visibility: np.ndarray
    presence: np.ndarray
    world_landmarks: np.ndarray
    hand_present: np.ndarray
    hand_score: np.ndarray
    handedness: np.ndarray
    hand_landmarks: np.ndarray
    hand_world_landmarks: np.ndarray
    hand_source: np.ndarray
    pose_roi: np.ndarray
    hand_rois: np.ndarray
    masks: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.present)

    @property
    def present_fraction(self) -> float:
        """Fraction of frames with a person."""
        return float(self.present.mean()) if len(self) else 0.0

    def mask(self, t: int) -> np.ndarray | None:
        """(H, W) float32 person probability of frame t, or None when masks were not kept."""
        return None if self.masks is None else self.masks[t].astype(np.float32) / 255.0

    def frame(self, t: int) -> FrameKeypoints:
        """Frame t as a FrameKeypoints."""
        kw = {k: getattr(self, k)[t].copy() for k in _PER_FRAME_ARRAYS}
        return FrameKeypoints(present=bool(self.present[t]), width=self.width, height=self.height,
                              pose_score=float(self.pose_score[t]), mask=self.mask(t),
                              detected=bool(self.detected[t]), **kw)

    @classmethod
    def stack(cls, frames: list[FrameKeypoints], times=None, keep_masks: bool = True) -> SequenceKeypoints:
        """Stack frames (all of one size) into a sequence; times: (T,) [s] or None."""
        if not frames:
            raise ValueError("no frames")
        w, h = frames[0].width, frames[0].height
        if any((f.width, f.height) != (w, h) for f in frames):
            raise ValueError("frames differ in size")
        arrays = {k: np.stack([getattr(f, k) for f in frames]) for k in _PER_FRAME_ARRAYS}
        masks = None
        if keep_masks:
            masks = np.stack([_mask_u8(f.mask, h, w) for f in frames])
        t = np.full(len(frames), np.nan) if times is None else np.asarray(times, dtype=np.float64)
        return cls(width=w, height=h, times=t, present=np.array([f.present for f in frames]),
                   pose_score=np.array([f.pose_score for f in frames], np.float32),
                   detected=np.array([f.detected for f in frames]), masks=masks, **arrays)


def _mask_u8(mask: np.ndarray | None, h: int, w: int) -> np.ndarray:
    if mask is None:
        return np.zeros((h, w), np.uint8)
    return np.clip(mask * 255.0 + 0.5, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------------------------
# The detector.


def _default_threads() -> int:
    return max(1, min(4, os.cpu_count() or 1))


class MediaPipeKeypoints:
    """Body + hand keypoints and person mask over the frames of one video (stateful: it tracks the
    body and hand ROIs from frame to frame; call ``reset()`` between videos, ``track`` does).

    cache_dir: model cache (default ``perception.models.default_cache_dir()``); raises
        ``ModelsMissing`` when the files were not pulled.
    num_threads: LiteRT CPU threads per model (default min(4, CPU count)).
    hands: run the hand models (False: body and mask only).
    masks: compute the person mask (warped back to full frame size, ~1 ms per 640x480 frame).
    min_detection_confidence: pose detector score threshold (MediaPipe default 0.5).
    min_tracking_confidence: pose flag threshold for a person to be present (default 0.5).
    min_hand_confidence: hand presence threshold (0.5) and palm detector score threshold (0.5).
    """

    POSE_DETECTION_SIZE = 224
    POSE_LANDMARK_SIZE = 256
    PALM_SIZE = 192
    HAND_SIZE = 224

    def __init__(self, cache_dir: str | os.PathLike | None = None, num_threads: int | None = None, *,
                 hands: bool = True, masks: bool = True, min_detection_confidence: float = 0.5,
                 min_tracking_confidence: float = 0.5, min_hand_confidence: float = 0.5):
        n = num_threads or _default_threads()
        self.hands = hands
        self.masks = masks
        self.min_detection_confidence = min_detection_confidence
        self.min_tracking_confidence = min_tracking_confidence
        self.min_hand_confidence = min_hand_confidence
        self._pose_detector = _Model(model_path("pose_detection", cache_dir), n, self.POSE_DETECTION_SIZE)
        self._pose_landmarker = _Model(model_path("pose_landmark_full", cache_dir), n, self.POSE_LANDMARK_SIZE)
        self._pose_anchors = ssd_anchors(self.POSE_DETECTION_SIZE, (8, 16, 32, 32, 32))
        if hands:
            self._palm_detector = _Model(model_path("palm_detection_full", cache_dir), n, self.PALM_SIZE)
            self._hand_landmarker = _Model(model_path("hand_landmark_full", cache_dir), n, self.HAND_SIZE)
            self._palm_anchors = ssd_anchors(self.PALM_SIZE, (8, 16, 16, 16))
        self.reset()

    def reset(self) -> None:
        """Forget the tracked ROIs (the next frame runs the detectors)."""
        self._pose_roi: Roi | None = None
        self._hand_rois: list[Roi | None] = [None, None]

    # ---- body

    def detect_pose(self, image: np.ndarray | _Image) -> Roi | None:
        """Run the pose detector on the whole (letterboxed) frame: the body ROI of the best
        detection, or None."""
        img = image if isinstance(image, _Image) else _Image(image)
        found = self._detect_pose_in(img, img.whole())
        if found is None:
            # Letterboxed, a wide frame (two people side by side, 21:9) shrinks each person below
            # what the detector finds: look again in square tiles of the frame's height (or width).
            tiles = [f for f in (self._detect_pose_in(img, t) for t in img.square_tiles()) if f is not None]
            found = max(tiles, key=lambda f: f[1]) if tiles else None
        return None if found is None else found[0]

    def _detect_pose_in(self, img: _Image, region: Roi) -> tuple[Roi, float] | None:
        """(body ROI, score) of the best pose detection in ``region`` of ``img``, or None."""
        n = self.POSE_DETECTION_SIZE
        raw, logits = self._pose_detector(img.crop(region, n) / 127.5 - 1.0)
        dets = decode_detections(raw, logits, self._pose_anchors, n, 4, self.min_detection_confidence)
        if not len(dets):
            return None
        dets = weighted_nms(dets, 0.3, max_detections=1)
        kps = region.to_image(dets.keypoints[0] * n, n)
        roi = _alignment_roi(kps[0], kps[1], 1.25)
        return (roi, float(dets.scores[0])) if roi.size >= 8 else None

    def _pose_landmarks(self, img: _Image, roi: Roi) -> _Pose:
        n = self.POSE_LANDMARK_SIZE
        raw, flag, seg, heatmap, world = self._pose_landmarker(img.crop(roi, n, replicate=True) / 255.0)
        lm = raw.reshape(39, 5).astype(np.float64)
        xy = _refine_from_heatmap(lm[:, :2] / n, heatmap) * n
        pts = roi.to_image(xy, n)
        z = lm[:, 2] * roi.size / n
        landmarks = np.concatenate([pts, z[:, None]], axis=1)
        next_roi = _alignment_roi(pts[33], pts[34], 1.25)
        world = roi.rotate_vectors(world.reshape(39, 3)[:NUM_BODY].astype(np.float64))
        return _Pose(
            score=float(flag.reshape(-1)[0]),
            landmarks=landmarks[:NUM_BODY].astype(np.float32),
            visibility=_sigmoid(lm[:NUM_BODY, 3]).astype(np.float32),
            presence=_sigmoid(lm[:NUM_BODY, 4]).astype(np.float32),
            world=world.astype(np.float32),
            mask_logits=seg[..., 0],
            roi=roi,
            next_roi=next_roi if next_roi.size >= 8 else None,
        )

    def _mask(self, img: _Image, pose: _Pose) -> np.ndarray:
        """(H, W) float32 person probability: the crop's mask warped back into the frame."""
        n = self.POSE_LANDMARK_SIZE
        m = pose.roi.crop_to_image(n)
        m[:, 2] += m[:, :2] @ np.array([0.5, 0.5])
        prob = _sigmoid(pose.mask_logits.astype(np.float32))
        return cv2.warpAffine(prob, m, (img.width, img.height), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    # ---- hands

    def _hand_landmarks(self, img: _Image, roi: Roi) -> _Hand:
        n = self.HAND_SIZE
        raw, presence, handedness, world = self._hand_landmarker(img.crop(roi, n, replicate=True) / 255.0)
        lm = raw.reshape(NUM_HAND, 3).astype(np.float64)
        pts = roi.to_image(lm[:, :2], n)
        z = lm[:, 2] / 0.4 * roi.size / n  # normalize_z 0.4 of the hand graph, scaled as x
        # HandLandmarksToRect: rotation wrist -> mean of the middle MCP and the index/ring MCP
        # midpoint; the rectangle encloses the palm and lower finger points only.
        rotation = _rotation(pts[0], 0.5 * (pts[9] + 0.5 * (pts[5] + pts[13])))
        cx, cy, w, h = _landmarks_rect(pts[_PALM_POINTS], rotation)
        return _Hand(
            score=float(presence.reshape(-1)[0]),
            handedness=float(handedness.reshape(-1)[0]),
            landmarks=np.concatenate([pts, z[:, None]], axis=1).astype(np.float32),
            world=roi.rotate_vectors(world.reshape(NUM_HAND, 3).astype(np.float64)).astype(np.float32),
            roi=roi,
            next_roi=_rect_to_roi(cx, cy, w, h, rotation, 2.0, -0.1),
        )

    @staticmethod
    def _pose_hand_roi(pose: _Pose, side: int) -> Roi | None:
        """Hand ROI from the pose wrist/pinky/index points (HandLandmarksFromPoseToRecropRoi), or
        None when the pose wrist is not visible (visibility <= 0.1)."""
        wi, pi, ii = _POSE_HAND_POINTS[side]
        if not pose.visibility[wi] > 0.1:
            return None
        wrist, pinky, index = (pose.landmarks[k, :2].astype(np.float64) for k in (wi, pi, ii))
        middle = (2.0 * index + pinky) / 3.0
        size = 2.0 * float(np.hypot(*(middle - wrist)))
        if size < 2:
            return None
        return _rect_to_roi(middle[0], middle[1], size, size, _rotation(wrist, middle), POSE_HAND_ROI_SCALE, -0.1)

    def _run_hand(self, img: _Image, roi: Roi, refine: bool) -> _Hand | None:
        """Hand model on ``roi``; None when no hand is present.

        With refine (a loose ROI from the pose or a palm), the model runs again on the ROI of the
        landmarks it found, up to twice more, taking the first tight-crop result that passes: the
        loose pass often places the hand well but scores it low (the hand is small and off-centre
        in the crop). It stops when the score falls, and then keeps the loose result if that passed.
        """
        first = hand = self._hand_landmarks(img, roi)
        for _ in range(2 if refine else 0):
            again = self._hand_landmarks(img, hand.next_roi)
            if again.score >= self.min_hand_confidence:
                return again
            if again.score < hand.score:
                break
            hand = again
        return first if first.score >= self.min_hand_confidence else None

    def _detect_palms(self, img: _Image, region: Roi) -> list[Roi]:
        """Palm detector on ``region`` (192x192 crop): hand ROIs in image pixels, best first."""
        n = self.PALM_SIZE
        raw, logits = self._palm_detector(img.crop(region, n) / 255.0)
        dets = decode_detections(raw, logits, self._palm_anchors, n, 7, self.min_hand_confidence)
        if not len(dets):
            return []
        dets = weighted_nms(dets, 0.3)
        rois = []
        for box, kps in zip(dets.boxes, dets.keypoints):
            c = region.to_image(np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2]) * n, n)
            w, h = (box[2] - box[0]) * region.size, (box[3] - box[1]) * region.size
            k = region.to_image(kps * n, n)
            rot = _rotation(k[0], k[2])  # wrist centre -> middle-finger MCP
            rois.append(_rect_to_roi(c[0], c[1], w, h, rot, 2.6, -0.5))
        return rois

    def _hands(self, img: _Image, pose: _Pose | None) -> tuple[list[_Hand | None], list[int]]:
        """Both hands of this frame (slots left, right) and how each was found; updates the
        tracked hand ROIs."""
        found: list[_Hand | None] = [None, None]
        source = [HAND_NONE, HAND_NONE]
        pose_rois = [self._pose_hand_roi(pose, side) if pose is not None else None for side in (0, 1)]
        for side in (0, 1):
            pose_roi = pose_rois[side]
            prev = self._hand_rois[side]
            near_pose = pose_roi is None or (prev is not None and _distance(prev, pose_roi) < 0.5 * pose_roi.size)
            if prev is not None and near_pose:
                found[side] = self._run_hand(img, prev, refine=False)
                source[side] = HAND_TRACKED
            if found[side] is None and pose_roi is not None:
                found[side] = self._run_hand(img, pose_roi, refine=True)
                source[side] = HAND_FROM_POSE
            if found[side] is None:
                source[side] = HAND_NONE
        if found[0] is not None and found[1] is not None and _same_hand(found[0], found[1]):
            # both slots locked onto one hand: keep the slot its handedness agrees with
            drop = 0 if found[0].handedness > 0.5 else 1
            found[drop], source[drop] = None, HAND_NONE
        # the palm detector looks for the hands the pose could not place (no pose, wrist hidden)
        missing = [s for s in (0, 1) if found[s] is None and pose_rois[s] is None]
        if missing:
            region = pose.roi if pose is not None else img.whole()
            for roi in self._detect_palms(img, region):
                if not missing:
                    break
                if any(h is not None and _inside(roi, h) for h in found):
                    continue
                hand = self._run_hand(img, roi, refine=True)
                if hand is None or any(h is not None and _same_hand(hand, h) for h in found):
                    continue
                side = _assign_side(hand, pose, missing)
                if side is None:
                    continue
                found[side], source[side] = hand, HAND_FROM_PALM
                missing.remove(side)
        self._hand_rois = [h.next_roi if h is not None else None for h in found]
        return found, source

    # ---- per frame

    def process(self, frame_rgb_uint8: np.ndarray) -> FrameKeypoints:
        """Keypoints of the next frame of the video: (H, W, 3) RGB uint8 -> FrameKeypoints."""
        img = _Image(frame_rgb_uint8)
        detected = False
        roi = self._pose_roi
        if roi is None:
            roi, detected = self.detect_pose(img), True
        pose = self._pose_landmarks(img, roi) if roi is not None else None
        if (pose is None or pose.score < self.min_tracking_confidence) and not detected:
            roi, detected = self.detect_pose(img), True  # tracking lost: re-detect on this frame
            pose = self._pose_landmarks(img, roi) if roi is not None else None
        out = FrameKeypoints(present=False, width=img.width, height=img.height, detected=detected)
        if pose is None or pose.score < self.min_tracking_confidence:
            self._pose_roi = None
            if pose is not None:
                out.pose_score = pose.score
            pose = None
        else:
            self._pose_roi = pose.next_roi
            out.present = True
            out.pose_score = pose.score
            out.landmarks, out.visibility, out.presence = pose.landmarks, pose.visibility, pose.presence
            out.world_landmarks, out.pose_roi = pose.world, pose.roi.as_array()
            if self.masks:
                out.mask = self._mask(img, pose)
        if self.hands:
            hands, source = self._hands(img, pose)
            for s, hand in enumerate(hands):
                out.hand_source[s] = source[s]
                if hand is None:
                    continue
                out.hand_present[s] = True
                out.hand_score[s] = hand.score
                out.handedness[s] = hand.handedness
                out.hand_landmarks[s] = hand.landmarks
                out.hand_world_landmarks[s] = hand.world
                out.hand_rois[s] = hand.roi.as_array()
        return out

    def track(self, frames: Iterable, keep_masks: bool = True) -> SequenceKeypoints:
        """Process a whole video: ``frames`` yields RGB uint8 (H, W, 3) arrays, or the
        (index, time, frame) tuples of ``video.iter_frames``. Resets the tracking state first.

        Kept masks take H x W bytes per frame (269 MB for 342 frames of 1024x768); pass
        ``keep_masks=False``, or stream with ``iter_keypoints``, when that is too much.
        """
        self.reset()
        results, times = [], []
        for item in frames:
            if isinstance(item, tuple):
                times.append(float(item[1]))
                item = item[-1]
            results.append(self.process(item))
        return SequenceKeypoints.stack(results, times if len(times) == len(results) else None,
                                       keep_masks=keep_masks and self.masks)


def _distance(a: Roi, b: Roi) -> float:
    return math.hypot(a.cx - b.cx, a.cy - b.cy)


def _hand_box(hand: _Hand) -> np.ndarray:
    p = hand.landmarks[:, :2]
    return np.concatenate([p.min(0), p.max(0)])


def _same_hand(a: _Hand, b: _Hand) -> bool:
    """Two results cover the same hand: their landmark boxes overlap by IoU > 0.5."""
    return float(_iou(_hand_box(a), _hand_box(b)[None])[0]) > 0.5


def _inside(roi: Roi, hand: _Hand) -> bool:
    """The ROI centre lies in the found hand's landmark box (a palm detection of a known hand)."""
    x0, y0, x1, y1 = _hand_box(hand)
    return x0 <= roi.cx <= x1 and y0 <= roi.cy <= y1


def _assign_side(hand: _Hand, pose: _Pose | None, missing: list[int]) -> int | None:
    """Slot for a palm-found hand: the side whose pose wrist is nearest (within 1.5 hand sizes),
    or without a pose the hand model's handedness; None when that slot is taken."""
    if pose is not None:
        wrist = hand.landmarks[0, :2]
        d = [float(np.hypot(*(pose.landmarks[_POSE_HAND_POINTS[s][0], :2] - wrist))) for s in (0, 1)]
        side = int(np.argmin(d))
        if d[side] > 1.5 * hand.roi.size:
            return None
    else:
        side = 1 if hand.handedness > 0.5 else 0
    return side if side in missing else None


def keypoints_from_video(path: str | os.PathLike, cache_dir: str | os.PathLike | None = None, *,
                         detector: MediaPipeKeypoints | None = None, keep_masks: bool = True,
                         **options) -> SequenceKeypoints:
    """Keypoints of every frame of a video file (upright frames from ``video.iter_frames``).

    ``options`` go to ``MediaPipeKeypoints`` when no ``detector`` is given.
    Raises NoPersonError when no frame has a person, ModelsMissing when the models are not pulled,
    InputError for unreadable videos.
    """
    det = detector or MediaPipeKeypoints(cache_dir, **options)
    seq = det.track(iter_frames(path), keep_masks=keep_masks)
    if not seq.present.any():
        raise NoPersonError(f"{path}: no person found in any of its {len(seq)} frames")
    return seq


def iter_keypoints(frames: Iterable, detector: MediaPipeKeypoints) -> Iterator[FrameKeypoints]:
    """Stream FrameKeypoints over frames (bounded memory; the caller keeps what it needs)."""
    detector.reset()
    for item in frames:
        yield detector.process(item[-1] if isinstance(item, tuple) else item)
