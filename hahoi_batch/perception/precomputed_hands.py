"""Precomputed hands: HaMeR-style MANO hand reconstructions, named in the sidecar as
``precomputed.mano``. For the frames and sides they give, they replace the hand landmarks of
the keypoint source (the embedded MediaPipe hand model or a COCO-WholeBody file): 21 joints per
hand in pixels (the fit's 2D hand term) and in metres (its 3D hand term, wrist-relative).

Accepted JSON (frames not listed, and sides not given, keep the keypoint source's hands)::

    {"format": "hamer-hands",
     "frames": [{"frame_index": 0,
                 "hands": [{"is_right": true,
                            "keypoints_2d": [[x, y], ...],        # 21 points [px]
                            "keypoints_3d": [[x, y, z], ...],     # 21 points [m], optional
                            "score": 0.93},                       # optional, default 1
                           ...]},
                ...]}

Joint order is MANO's 21 OpenPose hand joints (wrist; thumb, index, middle, ring and little finger, each
from base to tip), the same as MediaPipe's hand landmarks. ``keypoints_2d`` are pixels of the
upright, original-resolution frame (HaMeR's ``pred_keypoints_2d`` are in its crop's normalised
coordinates: map them back through the crop box first). ``keypoints_3d`` are in camera axes (x
right, y down, z away from the camera) with any origin: only the shape relative to the wrist is
used. HaMeR runs left hands mirrored; un-mirror them (x -> -x) before writing. ``is_right``
is the person's right hand. At most one hand per side and frame.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hahoi_batch.perception.mediapipe import NUM_HAND, SequenceKeypoints
from hahoi_batch.video import InputError

HAND_PRECOMPUTED = 4
"""``hand_source`` code of a hand taken from a precomputed file (after mediapipe's codes 0-3)."""


@dataclass
class PrecomputedHands:
    """Hands of T frames from a file; slots (person's left, right) as in ``SequenceKeypoints``.

    present: (T, 2) bool; score: (T, 2) float32 in [0, 1]; landmarks: (T, 2, 21, 3) float32
    x, y [px], z 0 (NaN where absent); world: (T, 2, 21, 3) float32 [m], camera axes, origin at
    the wrist (NaN where absent or not given).
    """

    present: np.ndarray
    score: np.ndarray
    landmarks: np.ndarray
    world: np.ndarray


def _array(value, cols: int, what: str, path: Path, i: int) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{path}: frame entry {i}: '{what}' must be a list of numbers") from None
    if a.size != NUM_HAND * cols:
        raise InputError(f"{path}: frame entry {i}: '{what}' must hold {NUM_HAND} points of {cols} numbers, not {a.size} numbers")
    a = a.reshape(NUM_HAND, cols)
    if not np.isfinite(a).all():
        raise InputError(f"{path}: frame entry {i}: '{what}' has NaN or infinite values")
    return a


def load_hamer_hands(path, num_frames: int, width: int, height: int) -> PrecomputedHands:
    """Read a hand file (module docstring) for a video of ``num_frames`` frames of ``width`` x
    ``height`` pixels. Raises ``InputError`` naming the file and the problem."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: precomputed hand file not found") from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise InputError(f"{path}: precomputed hands are not valid JSON ({e})") from None
    if not isinstance(doc, dict) or doc.get("format") != "hamer-hands" or not isinstance(doc.get("frames"), list):
        raise InputError(f"{path}: expected {{'format': 'hamer-hands', 'frames': [...]}}")
    T = int(num_frames)
    present = np.zeros((T, 2), bool)
    score = np.zeros((T, 2), np.float32)
    lm = np.full((T, 2, NUM_HAND, 3), np.nan, np.float32)
    world = np.full((T, 2, NUM_HAND, 3), np.nan, np.float32)
    for i, entry in enumerate(doc["frames"]):
        if not isinstance(entry, dict) or not isinstance(entry.get("frame_index"), int) or not isinstance(entry.get("hands"), list):
            raise InputError(f"{path}: frame entry {i} needs an integer 'frame_index' and a list 'hands'")
        t = entry["frame_index"]
        if not 0 <= t < T:
            raise InputError(f"{path}: frame entry {i}: frame_index {t} outside the video's {T} frames")
        for hand in entry["hands"]:
            if not isinstance(hand, dict) or not isinstance(hand.get("is_right"), bool) or "keypoints_2d" not in hand:
                raise InputError(f"{path}: frame entry {i}: each hand needs a boolean 'is_right' and 'keypoints_2d'")
            s = int(hand["is_right"])
            if present[t, s]:
                raise InputError(f"{path}: frame {t} lists two {'right' if s else 'left'} hands")
            p2 = _array(hand["keypoints_2d"], 2, "keypoints_2d", path, i)
            if (p2 < -width).any() or (p2 > 2 * width).any() or (p2[:, 1] < -height).any() or (p2[:, 1] > 2 * height).any():
                raise InputError(f"{path}: frame entry {i}: 'keypoints_2d' lie far outside the {width}x{height} frame "
                                 "(normalised crop coordinates? map them to image pixels)")
            sc = hand.get("score", 1.0)
            if not isinstance(sc, (int, float)) or not 0.0 <= float(sc) <= 1.0:
                raise InputError(f"{path}: frame entry {i}: 'score' must be a number in [0, 1]")
            present[t, s], score[t, s] = True, float(sc)
            lm[t, s, :, :2], lm[t, s, :, 2] = p2, 0.0
            if hand.get("keypoints_3d") is not None:
                p3 = _array(hand["keypoints_3d"], 3, "keypoints_3d", path, i)
                span = float(np.linalg.norm(p3 - p3[0], axis=1).max())
                if not 0.03 < span < 0.5:
                    raise InputError(f"{path}: frame entry {i}: 'keypoints_3d' span {span:.3g} from the wrist; expected metres "
                                     "(a hand reaches 0.1-0.25 m)")
                world[t, s] = p3 - p3[0]
    if not present.any():
        raise InputError(f"{path}: no frame lists a hand")
    return PrecomputedHands(present=present, score=score, landmarks=lm, world=world)


def apply_hands(kp: SequenceKeypoints, hands: PrecomputedHands) -> SequenceKeypoints:
    """``kp`` with the hands of ``hands`` in place of its own, where they are present (the
    shorter of the two lengths is used; ``kp``'s other frames and sides are unchanged)."""
    T = min(len(kp), len(hands.present))
    on = np.zeros_like(kp.hand_present)
    on[:T] = hands.present[:T]
    out = {name: np.array(getattr(kp, name), copy=True) for name in
           ("hand_present", "hand_score", "handedness", "hand_landmarks", "hand_world_landmarks", "hand_source")}
    out["hand_present"][on] = True
    out["hand_score"][on] = hands.score[:T][on[:T]]
    out["handedness"][on] = np.broadcast_to(np.array([0.0, 1.0], np.float32), on.shape)[on]
    out["hand_landmarks"][on] = hands.landmarks[:T][on[:T]]
    out["hand_world_landmarks"][on] = hands.world[:T][on[:T]]
    out["hand_source"][on] = HAND_PRECOMPUTED
    return dataclasses.replace(kp, **out)
