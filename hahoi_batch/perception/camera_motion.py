"""Camera rotation over a video from the background: corner features outside the person mask,
tracked frame to frame with pyramidal Lucas-Kanade, and a rotation fitted to their viewing rays.
The inlier tracks carry on to the next pair (corner detection is most of the cost) and are
detected afresh when too few survive or every ``redetect_every`` frames.

Hand-held and panning cameras mostly rotate (a few centimetres of translation against metres of
scene depth), so each frame pair is modelled as a pure rotation: rays ``K^-1 [u, v, 1]`` of
matched points satisfy ``r_t = R r_{t-1}``. Outliers (moving people or objects the mask missed)
are removed with RANSAC over two-point samples of that rotation before a Kabsch fit of the inlier
rays. ``rotations[t]`` maps camera-0 coordinates to camera-t coordinates (identity for a static
camera, up to noise).

Each frame is fitted against the keyframe where its tracks were detected, not against the frame
before it: an object the mask missed that moves slowly (a pushed cart, under a pixel a frame) is an
inlier of every single pair and would bias each pair's rotation the same way, a drift that adds up
over the clip; against the keyframe its tracks soon lie pixels off the background's motion and are
dropped. Rotations chain only from keyframe to keyframe.
"""

from __future__ import annotations

import cv2
import numpy as np

from hahoi_batch.perception.config import CameraMotionConfig


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation R (3, 3) minimising ||R a_i - b_i|| for unit rays a, b (N, 3)."""
    u, _, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


class CameraMotion:
    """Accumulates frame-to-frame rotations; feed frames in order with ``update``.

    K: (4,) fx, fy, cx, cy [px] of the full-size frame.
    """

    def __init__(self, intrinsics, config: CameraMotionConfig | None = None):
        self.config = config or CameraMotionConfig()
        self.k = np.asarray(intrinsics, np.float64)
        self._prev = None
        self._prev_mask = None
        self._scale = 1.0
        self._tracks = None  # (N, 1, 2) float32 inlier points of the last frame [px of the working image]
        self._anchors = None  # (N, 1, 2) the same points in the keyframe where they were detected
        self._key = np.eye(3)  # the keyframe's rotation (camera-0 -> keyframe coordinates)
        self._age = 0  # pairs since the tracks were detected
        self._detected = 0  # how many corners that detection found
        self.rotations_: list[np.ndarray] = []
        self.failed_pairs = 0
        self.inliers: list[int] = []

    def _rays(self, pts: np.ndarray) -> np.ndarray:
        fx, fy, cx, cy = self.k * self._scale  # intrinsics of the working image
        r = np.stack([(pts[:, 0] - cx) / fx, (pts[:, 1] - cy) / fy, np.ones(len(pts))], 1)
        return r / np.linalg.norm(r, axis=1, keepdims=True)

    def update(self, rgb: np.ndarray, person_mask: np.ndarray | None = None) -> None:
        """Next frame: rgb (H, W, 3) uint8; person_mask (H, W) probability in [0, 1] or None."""
        c = self.config
        h, w = rgb.shape[:2]
        self._scale = min(1.0, c.max_side / max(h, w))
        size = (max(1, round(w * self._scale)), max(1, round(h * self._scale)))
        gray = cv2.cvtColor(cv2.resize(rgb, size, interpolation=cv2.INTER_AREA) if self._scale < 1 else rgb, cv2.COLOR_RGB2GRAY)
        background = np.full(gray.shape, 255, np.uint8)
        if person_mask is not None:
            person = cv2.resize((person_mask > 0.5).astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
            grow = int(c.mask_dilation * gray.shape[0]) * 2 + 1
            person = cv2.dilate(person, np.ones((grow, grow), np.uint8))
            background[person > 0] = 0
        if not self.rotations_:
            self.rotations_.append(np.eye(3))
        else:
            self.rotations_.append(self._pair(self._prev, gray, self._prev_mask))
        self._prev, self._prev_mask = gray, background

    def _pair(self, prev: np.ndarray, cur: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The current frame's rotation (camera-0 -> camera-t), from the tracks carried since their
        keyframe or from corners detected afresh in ``prev`` (which becomes the keyframe)."""
        c = self.config
        last = self.rotations_[-1]
        carried = self._carried(mask)
        if carried is None:
            p0, self._age = cv2.goodFeaturesToTrack(prev, c.max_corners, 0.01, c.min_distance, mask=mask), 0
            self._detected = 0 if p0 is None else len(p0)
            anchors, self._key = p0, last
        else:
            p0, anchors = carried
        self._tracks = self._anchors = None
        self._age += 1
        if p0 is None or len(p0) < c.min_matches:
            return self._failed(0)
        p1, status, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, winSize=(21, 21), maxLevel=3)
        ok = status.reshape(-1) == 1
        a, b = anchors.reshape(-1, 2)[ok], p1.reshape(-1, 2)[ok]
        if len(a) < c.min_matches:
            return self._failed(len(a))
        R, keep = self._ransac(a, b)
        if keep.sum() < c.min_matches:
            return self._failed(int(keep.sum()))
        self.inliers.append(int(keep.sum()))
        self._tracks = b[keep].reshape(-1, 1, 2).astype(np.float32)
        self._anchors = a[keep].reshape(-1, 1, 2).astype(np.float32)
        return R @ self._key

    def _ransac(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rotation (3, 3) taking keyframe points a (N, 2) to current points b (N, 2) [px of the
        working image], and its inliers (N,) bool: RANSAC over two-point samples of the rotation
        itself, then Kabsch refits on the inliers. A homography's eight degrees of freedom can
        tilt to take in a slowly moving region beside the background; a rotation's three cannot."""
        c = self.config
        ra, rb = self._rays(a), self._rays(b)
        rng = np.random.default_rng(0)  # the same video gives the same rotations
        pick = rng.integers(0, len(a), (c.ransac_samples, 2))
        cov = np.einsum("hki,hkj->hij", rb[pick], ra[pick])
        u, _, vt = np.linalg.svd(cov)
        d = np.sign(np.linalg.det(u @ vt))
        u[:, :, 2] *= d[:, None]
        hyp = u @ vt  # (S, 3, 3)
        counts = (self._residual_px(ra @ hyp.transpose(0, 2, 1), b) < c.ransac_px).sum(1)  # (S, N, 3) rays
        R = hyp[int(counts.argmax())]
        keep = self._residual_px(ra @ R.T, b) < c.ransac_px
        for _ in range(2):
            if keep.sum() < 3:
                break
            R = _kabsch(ra[keep], rb[keep])
            keep = self._residual_px(ra @ R.T, b) < c.ransac_px
        return R, keep

    def _residual_px(self, rays: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Distance [px of the working image] of rays (..., N, 3) projected from points b (N, 2)."""
        fx, fy, cx, cy = self.k * self._scale
        z = np.maximum(rays[..., 2], 1e-9)
        return np.hypot(fx * rays[..., 0] / z + cx - b[:, 0], fy * rays[..., 1] / z + cy - b[:, 1])

    def _failed(self, matches: int) -> np.ndarray:
        """A pair without enough matches: counted, and the last rotation kept."""
        self.failed_pairs += 1
        self.inliers.append(int(matches))
        return self.rotations_[-1]

    def _carried(self, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The last pair's inlier tracks that lie on this frame's background and their keyframe
        points, or None when they are too few or too old to reuse."""
        c = self.config
        if self._tracks is None or self._age >= c.redetect_every:
            return None
        xy = np.rint(self._tracks.reshape(-1, 2)).astype(int)
        h, w = mask.shape
        inside = (xy[:, 0] >= 0) & (xy[:, 0] < w) & (xy[:, 1] >= 0) & (xy[:, 1] < h)
        on_background = np.zeros(len(xy), bool)
        on_background[inside] = mask[xy[inside, 1], xy[inside, 0]] > 0
        if on_background.sum() < max(c.min_matches, c.min_track_share * self._detected):
            return None
        return self._tracks[on_background], self._anchors[on_background]

    def rotations(self) -> np.ndarray:
        """(T, 3, 3): camera-0 coordinates -> camera-t coordinates."""
        return np.stack(self.rotations_) if self.rotations_ else np.zeros((0, 3, 3))


def rotation_angles_deg(rotations: np.ndarray) -> np.ndarray:
    """(T,) angle of each rotation [deg]."""
    tr = np.clip((np.trace(rotations, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    return np.degrees(np.arccos(tr))
