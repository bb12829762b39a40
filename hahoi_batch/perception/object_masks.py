"""Object masks for real footage: the embedded default segmenter (OpenCV GrabCut, CPU only).

Per frame the input is the RGB image, an *occluder* mask (the person: the fitted body model's
rendered silhouette; its pixels are never object) and optionally the two hand positions. The
object is found once (*initialisation*) and then *tracked* frame to frame:

* initialisation, with a sidecar prompt (``{"frame": i, "box": [x0, y0, x1, y1]}`` or
  ``{"frame": i, "point": [x, y]}``): GrabCut on the prompt frame, seeded from the box (outside:
  background; inside: probable object) or from a disc around the point;
* initialisation without a prompt: a background model (per-pixel median of recent frames, the
  camera motion compensated by background homographies), foreground = differs from it, is no
  occluder and no shadow; the foreground component nearest a hand is the object (the object is
  "what the hands reach"), once it is seen in ``confirm_frames`` consecutive frames at the same
  place;
* tracking: the previous frame's (amodal) mask is moved by the median Lucas-Kanade motion of
  corners on the object (or the hands' motion when it has too few), and GrabCut runs on a crop
  around it, downscaled to at most ``max_side``: the moved mask seeds probable object (its core
  certain object), a band around it probable background, the rest of the crop and the occluder
  certain background. The colour models (two 5-component GMMs) are carried from frame to frame.
  Occluded parts of the object are remembered (amodal mask) so the object reappears where a hand
  uncovers it; an object whose visible area collapses is *lost* and re-detected near the hands or
  its last place by the colour model.

:func:`segment_object` runs a whole clip and, when the object is found after the first frame,
also tracks it backwards from there to the start.

Shapes: images (H, W, 3) uint8 RGB, masks (H, W) bool, hands (2, 2) [px] (left, right; x, y;
NaN when unknown). Units: pixels of the full-size frame unless a name says otherwise.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np
from pydantic import Field

from hahoi_batch.configbase import Strict

GMM_SIZE = 65
"""Length of an OpenCV GrabCut colour model (5 components x (1 weight + 3 mean + 9 covariance))."""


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
    bg_lock: int = Field(2, ge=-1, description="Background pixels this far [px] from the object and the occluder that look as they did keep their label; -1 = off.")
    remember_hidden: bool = Field(True, description="Keep the occluded part of the object (amodal mask) while it is hidden.")
    lost_ratio: float = Field(0.2, gt=0, lt=1, description="Lost when the visible area drops below this share of the predicted visible area.")
    point_window: float = Field(0.3, gt=0, le=1, description="A point prompt first searches a square of this share of the image's shorter side.")
    seed: int = Field(0, description="Seed of OpenCV's RNG before each GrabCut (its k-means), for reproducible masks.")
    # initialisation without a prompt
    background_frames: int = Field(15, ge=3, description="Frames kept for the background median.")
    background_stride: int = Field(3, ge=1, description="Every this many-th frame enters the background buffer.")
    detect_side: int = Field(320, ge=32, description="Background model and detection run at most this longest side [px].")
    diff_threshold: float = Field(30.0, gt=0, description="Foreground: colour distance to the background above this [0-255 RGB units].")
    hand_reach: float = Field(0.06, gt=0, description="A foreground component counts when it is within this share of the image diagonal of a hand.")
    confirm_frames: int = Field(3, ge=1, description="A detection without a prompt is accepted after this many consecutive agreeing frames.")
    min_detect_area: float = Field(0.0005, gt=0, description="Smallest detected object [share of the image area].")


@dataclass
class ObjectMaskFrame:
    """One frame's result: mask (H, W) bool of visible object pixels; confidence in [0, 1] (0 when
    the mask is empty); state: ``waiting`` (not found yet), ``tracking``, ``hidden`` (behind the
    occluder) or ``lost``."""

    mask: np.ndarray
    confidence: float
    state: str


@dataclass
class ObjectMasks:
    """A clip's result: masks (T, H, W) bool, confidence (T,) float in [0, 1], states (T,) str,
    start: the frame the object was found on (-1: never)."""

    masks: np.ndarray
    confidence: np.ndarray
    states: list[str]
    start: int


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks of one shape; 1.0 when both are empty."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"mask shapes differ: {a.shape} vs {b.shape}")
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


@dataclass(frozen=True)
class Prompt:
    """A validated prompt: frame index and a box (x0, y0, x1, y1) [px, end exclusive, inside the
    image], a point (x, y) [px] or a mask (H, W) bool."""

    frame: int
    box: tuple[int, int, int, int] | None = None
    point: tuple[float, float] | None = None
    mask: np.ndarray | None = None


def validate_prompt(prompt: dict, width: int, height: int, frames: int | None = None) -> Prompt:
    """Check a sidecar prompt ``{"frame": i, "box": [x0, y0, x1, y1]}`` or ``{"frame": i,
    "point": [x, y]}`` (or ``"mask"``: (H, W) bool) against the image size [px] and the clip
    length (None: unknown). A box partly outside the image is clipped to it. ValueError says what
    is wrong."""
    if not isinstance(prompt, dict):
        raise ValueError(f"prompt must be a dict with 'frame' and 'box' or 'point', got {type(prompt).__name__}")
    frame = prompt.get("frame", 0)
    if isinstance(frame, bool) or not isinstance(frame, (int, np.integer)) or frame < 0:
        raise ValueError(f"prompt frame must be an integer >= 0, got {frame!r}")
    frame = int(frame)
    if frames is not None and frame >= frames:
        raise ValueError(f"prompt frame {frame} is beyond the clip ({frames} frames: 0..{frames - 1})")
    kinds = [k for k in ("box", "point", "mask") if prompt.get(k) is not None]
    if len(kinds) != 1:
        raise ValueError(f"prompt needs exactly one of 'box', 'point' or 'mask', got {sorted(prompt)}")
    if kinds[0] == "mask":
        mask = np.asarray(prompt["mask"], bool)
        if mask.shape != (height, width):
            raise ValueError(f"prompt mask has shape {mask.shape}, the frames are {height}x{width}")
        if not mask.any():
            raise ValueError("prompt mask is empty")
        return Prompt(frame, mask=mask)
    values = np.asarray(prompt[kinds[0]], np.float64).ravel()
    if kinds[0] == "point":
        if values.shape != (2,) or not np.all(np.isfinite(values)):
            raise ValueError(f"prompt point must be [x, y], got {prompt['point']!r}")
        x, y = values
        if not (0 <= x < width and 0 <= y < height):
            raise ValueError(f"prompt point ({x:g}, {y:g}) is outside the {width}x{height} image")
        return Prompt(frame, point=(float(x), float(y)))
    if values.shape != (4,) or not np.all(np.isfinite(values)):
        raise ValueError(f"prompt box must be [x0, y0, x1, y1], got {prompt['box']!r}")
    x0, y0, x1, y1 = values
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"prompt box {prompt['box']!r} is empty (needs x0 < x1 and y0 < y1)")
    cx0, cy0 = max(0, int(np.floor(x0))), max(0, int(np.floor(y0)))
    cx1, cy1 = min(width, int(np.ceil(x1))), min(height, int(np.ceil(y1)))
    if cx1 - cx0 < 2 or cy1 - cy0 < 2:
        raise ValueError(f"prompt box {prompt['box']!r} is outside the {width}x{height} image")
    return Prompt(frame, box=(cx0, cy0, cx1, cy1))


# --- small helpers -----------------------------------------------------------------------------


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) end exclusive of a bool mask, None when empty."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if len(rows) == 0:
        return None
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def _grow(box, pad: float, width: int, height: int) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = box
    p = int(np.ceil(pad))
    return max(0, x0 - p), max(0, y0 - p), min(width, x1 + p), min(height, y1 + p)


def _disc(radius: float) -> np.ndarray:
    r = max(1, int(round(radius)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _warp(mask: np.ndarray, A: np.ndarray) -> np.ndarray:
    """mask moved by the (2, 3) affine map A [px] (nearest pixel; what leaves the image is
    dropped)."""
    if np.allclose(A, [[1, 0, 0], [0, 1, 0]], atol=0.05):
        return mask.copy()
    h, w = mask.shape
    return cv2.warpAffine(mask.view(np.uint8), A, (w, h), flags=cv2.INTER_NEAREST).astype(bool)


def _gmm_loglik(model: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """log density (N,) of pixels (N, 3) float under an OpenCV GrabCut GMM (1, 65)."""
    m = np.asarray(model, np.float64).ravel()
    k = 5
    w, mu, cov = m[:k], m[k:4 * k].reshape(k, 3), m[4 * k:].reshape(k, 3, 3)
    out = np.full((len(pixels), k), -np.inf)
    for i in range(k):
        if w[i] <= 0:
            continue
        c = cov[i] + np.eye(3) * 1e-2
        try:
            inv, det = np.linalg.inv(c), np.linalg.det(c)
        except np.linalg.LinAlgError:
            continue
        if det <= 0:
            continue
        d = pixels - mu[i]
        out[:, i] = np.log(w[i]) - 0.5 * np.einsum("ni,ij,nj->n", d, inv, d) - 0.5 * np.log(det) - 1.5 * np.log(2 * np.pi)
    top = out.max(1, keepdims=True)
    top[~np.isfinite(top)] = -1e9
    return (top + np.log(np.exp(out - top).sum(1, keepdims=True))).ravel()


def _fg_probability(bgd: np.ndarray, fgd: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Posterior (N,) in [0, 1] that pixels (N, 3) are object under the two colour models
    (equal priors)."""
    d = _gmm_loglik(bgd, pixels) - _gmm_loglik(fgd, pixels)
    return 1.0 / (1.0 + np.exp(np.clip(d, -50, 50)))


def _hands_array(hands, valid_shape=(2, 2)) -> np.ndarray | None:
    """Valid hand positions (N, 2) [px] or None."""
    if hands is None:
        return None
    h = np.asarray(hands, np.float64).reshape(-1, 2)
    h = h[np.all(np.isfinite(h), 1)]
    return h if len(h) else None


def _box_distance(box, points: np.ndarray) -> np.ndarray:
    """Distance (N,) [px] of points (N, 2) to a box (x0, y0, x1, y1); 0 inside."""
    x0, y0, x1, y1 = box
    dx = np.maximum(np.maximum(x0 - points[:, 0], points[:, 0] - (x1 - 1)), 0)
    dy = np.maximum(np.maximum(y0 - points[:, 1], points[:, 1] - (y1 - 1)), 0)
    return np.hypot(dx, dy)


# --- background model (initialisation without a prompt) ---------------------------------------


class _Background:
    """Per-pixel median of recent frames at a working size, with the camera motion compensated:
    each buffered frame keeps its homography to the current frame (chained from background
    Lucas-Kanade corner tracks, RANSAC), and is warped into the current frame for the median."""

    def __init__(self, config: ObjectMaskConfig):
        self.c = config
        self.frames: deque = deque(maxlen=config.background_frames)  # (image float32 with NaN on occluder, H_to_current)
        self.prev_gray: np.ndarray | None = None
        self.count = 0

    def update(self, small: np.ndarray, occluder: np.ndarray) -> None:
        """Next frame: small (h, w, 3) uint8 working image, occluder (h, w) bool."""
        gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
        if self.prev_gray is not None:
            H = self._homography(self.prev_gray, gray, self.prev_occ)
            self.frames = deque(((f, H @ h) for f, h in self.frames), maxlen=self.c.background_frames)
        if self.count % self.c.background_stride == 0:
            img = small.astype(np.float32)
            img[occluder] = np.nan  # the person hides the background: left out of the median
            self.frames.append((img, np.eye(3)))
        self.prev_gray, self.prev_occ = gray, occluder
        self.count += 1

    @staticmethod
    def _homography(prev: np.ndarray, cur: np.ndarray, occluder: np.ndarray) -> np.ndarray:
        keep = np.where(cv2.dilate(occluder.view(np.uint8), _disc(4)) > 0, 0, 255).astype(np.uint8)
        pts = cv2.goodFeaturesToTrack(prev, 200, 0.01, 6, mask=keep)
        if pts is None or len(pts) < 8:
            return np.eye(3)
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, pts, None, winSize=(15, 15), maxLevel=2)
        ok = st.ravel() == 1
        if ok.sum() < 8:
            return np.eye(3)
        H, inl = cv2.findHomography(pts[ok], nxt[ok], cv2.RANSAC, 1.5)
        return H if H is not None and inl.sum() >= 8 else np.eye(3)

    def model(self) -> np.ndarray | None:
        """(h, w, 3) float32 median background in the current frame (NaN: never seen), or None
        before enough frames."""
        if len(self.frames) < 3:
            return None
        h, w = self.prev_gray.shape
        stack = np.stack([
            f if np.allclose(H, np.eye(3), atol=1e-3) else cv2.warpPerspective(f, H, (w, h), flags=cv2.INTER_LINEAR, borderValue=np.nan)
            for f, H in self.frames
        ])
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                return np.nanmedian(stack, axis=0)


# --- the segmenter -----------------------------------------------------------------------------


class ObjectSegmenter:
    """Streams frames in order through :meth:`update` and returns each frame's object mask.

    prompt: a sidecar prompt (see :func:`validate_prompt`) or None (the object is found from the
    background model and the hands). frames: the clip length when known (checks the prompt's
    frame). Frames before a prompt's frame, and before a detection without one, get empty masks.
    """

    def __init__(self, config: ObjectMaskConfig | None = None, prompt: dict | None = None, frames: int | None = None):
        self.config = config or ObjectMaskConfig()
        self._raw_prompt = prompt
        self._frames = frames
        self.prompt: Prompt | None = None
        self.t = 0
        self.state = "waiting"
        self.start = -1
        self._bgd = np.zeros((1, GMM_SIZE), np.float64)
        self._fgd = np.zeros((1, GMM_SIZE), np.float64)
        self._amodal: np.ndarray | None = None  # (H, W) bool: visible + remembered occluded object pixels
        self._visible: np.ndarray | None = None
        self._area = 0.0  # last visible area [px]
        self._velocity = np.zeros(2)
        self._prev_gray = None
        self._prev_hands = None
        self._background: _Background | None = None
        self._candidates: deque = deque()
        self._size = None
        self._rng = np.random.default_rng(0)  # occluder fill colours (reproducible)

    # -- public --

    def update(self, rgb: np.ndarray, occluder: np.ndarray, hands=None) -> ObjectMaskFrame:
        """Next frame: rgb (H, W, 3) uint8, occluder (H, W) bool (never object), hands (2, 2) [px]
        or None. Returns the frame's :class:`ObjectMaskFrame`."""
        rgb = np.ascontiguousarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        H, W = rgb.shape[:2]
        occ = np.asarray(occluder, bool)
        if occ.shape != (H, W):
            raise ValueError(f"occluder has shape {occ.shape}, the frame is {H}x{W}")
        if self._size is None:
            self._size = (H, W)
            if self._raw_prompt is not None:
                self.prompt = validate_prompt(self._raw_prompt, W, H, self._frames)
        elif self._size != (H, W):
            raise ValueError(f"frame {self.t} is {H}x{W}, earlier frames {self._size[0]}x{self._size[1]}")
        hand_pts = _hands_array(hands)
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        mask, conf = None, 0.0
        if self.state == "waiting":
            if self.prompt is not None:
                if self.t == self.prompt.frame:
                    mask = self._init_prompt(rgb, occ)
            else:
                mask = self._detect(rgb, occ, hand_pts)
            if mask is not None:
                self.start = self.t
                conf = self._start(rgb, occ, mask)
        else:
            conf = self._track(rgb, gray, occ, hand_pts)
        self._prev_gray, self._prev_rgb, self._prev_occ, self._prev_hands = gray, rgb, occ, hand_pts
        self.t += 1
        vis = self._visible if self.state == "tracking" and self._visible is not None else np.zeros((H, W), bool)
        return ObjectMaskFrame(vis, float(conf) if vis.any() else 0.0, self.state)

    # -- initialisation --

    def _grabcut(self, rgb: np.ndarray, seeds: np.ndarray, box, side: int, iterations: int, init: bool,
                 occ: np.ndarray | None = None) -> np.ndarray | None:
        """GrabCut on the crop ``box`` of ``rgb`` with full-size seeds (GC_* labels, (H, W)
        uint8) downscaled to at most ``side``; returns the full-size bool object mask or None when
        the seeds lack object or background pixels."""
        x0, y0, x1, y1 = box
        w, h = x1 - x0, y1 - y0
        s = min(1.0, side / max(w, h))
        crop, lab = rgb[y0:y1, x0:x1], seeds[y0:y1, x0:x1]
        if s < 1:
            size = (max(1, round(w * s)), max(1, round(h * s)))
            crop = cv2.resize(crop, size, interpolation=cv2.INTER_AREA)
            lab = cv2.resize(lab, size, interpolation=cv2.INTER_NEAREST)
        lab = np.ascontiguousarray(lab)
        fg = np.count_nonzero((lab == cv2.GC_FGD) | (lab == cv2.GC_PR_FGD))
        if fg < 8 or lab.size - fg < 8:
            return None
        if occ is not None:
            # GrabCut learns its background colours from every background-labelled pixel: the
            # occluder's (a red shirt by a red box) would teach it the object's colours. Its pixels
            # get colours drawn from the crop's real background instead.
            o = occ[y0:y1, x0:x1]
            if s < 1:
                o = cv2.resize(o.view(np.uint8), crop.shape[1::-1], interpolation=cv2.INTER_NEAREST) > 0
            free = (lab == cv2.GC_BGD) | (lab == cv2.GC_PR_BGD)
            free &= ~o
            if o.any() and free.any():
                crop = crop.copy()
                pool = crop[free]
                crop[o] = pool[self._rng.integers(0, len(pool), np.count_nonzero(o))]
        mode = cv2.GC_INIT_WITH_MASK if init else cv2.GC_EVAL
        cv2.setRNGSeed(self.config.seed)  # GrabCut's k-means draws from OpenCV's (thread-local) RNG
        if not init and self.config.fg_model == "frozen":
            # background learnt on this crop, object model kept from the start
            cv2.grabCut(np.ascontiguousarray(crop), lab.copy(), None, self._bgd, self._fgd, 0, cv2.GC_INIT_WITH_MASK)
            self._fgd[:] = self._fgd0
            mode = cv2.GC_EVAL_FREEZE_MODEL
        cv2.grabCut(np.ascontiguousarray(crop), lab, None, self._bgd, self._fgd, iterations, mode)
        if iterations == 0:
            return None
        obj = ((lab == cv2.GC_FGD) | (lab == cv2.GC_PR_FGD)).astype(np.uint8)
        if s < 1:
            obj = cv2.resize(obj * 255, (w, h), interpolation=cv2.INTER_LINEAR) > 127
        out = np.zeros(seeds.shape, bool)
        out[y0:y1, x0:x1] = obj
        return out

    def _init_prompt(self, rgb, occ) -> np.ndarray | None:
        H, W = occ.shape
        p, c = self.prompt, self.config
        if p.mask is not None:
            return p.mask & ~occ
        if p.box is not None:
            x0, y0, x1, y1 = p.box
            seeds = np.full((H, W), cv2.GC_BGD, np.uint8)
            seeds[y0:y1, x0:x1] = cv2.GC_PR_FGD
            if c.box_core > 0:  # a tight box's middle is object: it keeps the object's colours in its model
                mx, my = c.box_core * (x1 - x0), c.box_core * (y1 - y0)
                seeds[int(y0 + my):int(np.ceil(y1 - my)), int(x0 + mx):int(np.ceil(x1 - mx))] = cv2.GC_FGD
            seeds[occ] = cv2.GC_BGD
            crop = _grow(p.box, 0.25 * max(x1 - x0, y1 - y0) + 4, W, H)
            return self._grabcut(rgb, seeds, crop, c.init_max_side, c.init_iterations, True, occ)
        # point: a disc of probable object around it; grow the window while the object reaches its border
        x, y = p.point
        half = 0.5 * c.point_window * min(H, W)
        for _ in range(3):
            box = _grow((int(x), int(y), int(x) + 1, int(y) + 1), half, W, H)
            seeds = np.full((H, W), cv2.GC_BGD, np.uint8)
            bx0, by0, bx1, by1 = box
            seeds[by0 + 1:by1 - 1, bx0 + 1:bx1 - 1] = cv2.GC_PR_BGD
            cv2.circle(seeds, (int(x), int(y)), max(2, int(half / 3)), cv2.GC_PR_FGD, -1)
            cv2.circle(seeds, (int(x), int(y)), max(1, int(half / 10)), cv2.GC_FGD, -1)
            seeds[occ] = cv2.GC_BGD
            mask = self._grabcut(rgb, seeds, box, c.init_max_side, c.init_iterations, True, occ)
            if mask is None:
                return None
            n, labels = cv2.connectedComponents(mask.view(np.uint8))
            mask = labels == labels[int(y), int(x)] if mask[int(y), int(x)] else mask
            b = _bbox(mask)
            touches = b is not None and ((b[0] <= bx0 + 1 and bx0 > 0) or (b[1] <= by0 + 1 and by0 > 0)
                                         or (b[2] >= bx1 - 1 and bx1 < W) or (b[3] >= by1 - 1 and by1 < H))
            if not touches:
                break
            half *= 2
        return mask

    def _start(self, rgb, occ, mask) -> float:
        """Begin tracking from an initial mask: learn the colour models from it (object) and a
        ring around it (background), without a cut."""
        mask = mask & ~occ
        if np.count_nonzero(mask) < self.config.min_area:
            self.state = "lost" if self.prompt is not None else "waiting"
            return 0.0
        self._learn(rgb, occ, mask)
        self._set(mask, occ)
        self.state = "tracking"
        return 1.0

    def _learn(self, rgb, occ, mask) -> None:
        """Fresh colour models: object from ``mask``, background from a ring around it (k-means
        initialisation of OpenCV's GMMs, no iterations)."""
        H, W = occ.shape
        b = _bbox(mask)
        L = max(b[2] - b[0], b[3] - b[1])
        box = _grow(b, 0.5 * L + 4, W, H)
        seeds = np.full((H, W), cv2.GC_BGD, np.uint8)
        seeds[mask] = cv2.GC_FGD
        self._bgd[:] = 0
        self._fgd[:] = 0
        self._grabcut(rgb, seeds, box, self.config.init_max_side, 0, True, occ)
        self._fgd0 = self._fgd.copy()

    def _set(self, visible: np.ndarray, occ: np.ndarray, predicted: np.ndarray | None = None) -> None:
        """Accept this frame's visible mask; the amodal mask adds the predicted object pixels the
        occluder hides now (uncovered later, they seed the object again)."""
        self._visible = visible
        self._area = float(np.count_nonzero(visible))
        if predicted is None or not self.config.remember_hidden:
            self._amodal = visible.copy()
        else:
            self._amodal = visible | (predicted & occ)

    @staticmethod
    def _keep_connected(mask: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Components of mask with at least a quarter of their pixels in reference."""
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
        if n <= 2:
            return mask if n == 2 and np.any(reference & mask) else np.zeros_like(mask)
        overlap = np.bincount(labels[reference], minlength=n)
        keep = overlap >= 0.25 * stats[:, cv2.CC_STAT_AREA]
        keep[0] = False
        return keep[labels]

    # -- tracking --

    def _motion(self, gray, occ, hand_pts) -> np.ndarray:
        """(2, 3) affine map [px] of the object from the previous frame to this one: a similarity
        fitted (RANSAC) to Lucas-Kanade tracks of corners on its visible part; with too few
        tracks the hands' mean motion when a hand is at the object, else the last velocity
        (halved each frame)."""
        H, W = occ.shape
        b = _bbox(self._amodal)
        L = max(b[2] - b[0], b[3] - b[1])
        if self._visible is not None and self._area >= 30:
            x0, y0, x1, y1 = _grow(_bbox(self._visible), 0.5 * L + 16, W, H)
            src = cv2.erode(np.ascontiguousarray(self._visible[y0:y1, x0:x1]).view(np.uint8), _disc(1))
            a, c = self._prev_gray[y0:y1, x0:x1], gray[y0:y1, x0:x1]
            pts = cv2.goodFeaturesToTrack(a, 50, 0.01, 3, mask=src)
            if pts is not None and len(pts) >= 4:
                nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, c, pts, None, winSize=(11, 11), maxLevel=3)
                back, st2, _ = cv2.calcOpticalFlowPyrLK(c, a, nxt, None, winSize=(11, 11), maxLevel=3)
                ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm((back - pts).reshape(-1, 2), axis=1) < 1.0)
                p0, p1 = pts.reshape(-1, 2)[ok] + (x0, y0), nxt.reshape(-1, 2)[ok] + (x0, y0)
                q = np.clip(p1.round().astype(int), 0, [W - 1, H - 1])
                free = ~occ[q[:, 1], q[:, 0]]  # a track that ends on the occluder followed the hand
                p0, p1 = p0[free], p1[free]
                if len(p0) >= 3:
                    A = None
                    if len(p0) >= 6:
                        A, inl = cv2.estimateAffinePartial2D(p0, p1, method=cv2.RANSAC, ransacReprojThreshold=1.0)
                        if A is not None and (inl.sum() < 4 or abs(np.sqrt(abs(np.linalg.det(A[:, :2]))) - 1) > 0.2):
                            A = None
                    if A is None:
                        A = np.float64([[1, 0, 0], [0, 1, 0]])
                        A[:, 2] = np.median(p1 - p0, axis=0)
                    self._velocity = A[:, 2] + A[:, :2] @ self._centre(self._visible) - self._centre(self._visible)
                    return A
        d = None
        if hand_pts is not None and self._prev_hands is not None and len(hand_pts) == len(self._prev_hands):
            near = _box_distance(b, self._prev_hands) < 0.25 * L + 8
            if near.any():
                d = np.mean(hand_pts[near] - self._prev_hands[near], axis=0)
        self._velocity = 0.5 * self._velocity if d is None else d
        return np.float64([[1, 0, self._velocity[0]], [0, 1, self._velocity[1]]])

    def _bg_motion(self, gray, occ, box, pred) -> np.ndarray:
        """(2, 3) similarity [px] of the background around the object from the last frame
        (Lucas-Kanade tracks of corners in ``box`` off the object and the occluder, RANSAC);
        identity when there are too few."""
        x0, y0, x1, y1 = box
        away = ~(self._visible | pred | self._prev_occ | occ)[y0:y1, x0:x1]
        away = cv2.erode(away.view(np.uint8), _disc(2))
        a, c = self._prev_gray[y0:y1, x0:x1], gray[y0:y1, x0:x1]
        pts = cv2.goodFeaturesToTrack(a, 40, 0.01, 3, mask=away)
        identity = np.float64([[1, 0, 0], [0, 1, 0]])
        if pts is None or len(pts) < 6:
            return identity
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, c, pts, None, winSize=(11, 11), maxLevel=2)
        ok = st.ravel() == 1
        if ok.sum() < 6:
            return identity
        B, inl = cv2.estimateAffinePartial2D(pts.reshape(-1, 2)[ok], nxt.reshape(-1, 2)[ok], method=cv2.RANSAC, ransacReprojThreshold=1.0)
        if B is None or inl.sum() < 5:
            return identity
        # back to full-frame coordinates: x' = B (x - o) + o
        o = np.array([x0, y0], np.float64)
        B = B.astype(np.float64)
        B[:, 2] += o - B[:, :2] @ o
        return B

    @staticmethod
    def _centre(mask) -> np.ndarray:
        b = _bbox(mask)
        return np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2])

    def _track(self, rgb, gray, occ, hand_pts) -> float:
        """One tracked frame (module docstring); returns the confidence."""
        c = self.config
        H, W = occ.shape
        if self.state == "lost":
            return self._redetect(rgb, occ, hand_pts)
        A = self._motion(gray, occ, hand_pts)
        pred = _warp(self._amodal, A)
        b = _bbox(pred)
        if b is None:  # moved out of the image
            self.state, self._visible = "lost", None
            return 0.0
        pred_area = np.count_nonzero(pred & ~occ)
        if pred_area < c.min_area:  # behind the occluder: keep the amodal mask, show nothing
            self._amodal, self._visible, self._area = pred, None, 0.0
            self.state = "hidden"
            return 0.0
        L = max(b[2] - b[0], b[3] - b[1])
        band = max(c.min_band, c.band * L)
        x0, y0, x1, y1 = box = _grow(b, 2 * band, W, H)
        scale = min(1.0, c.max_side / max(x1 - x0, y1 - y0))
        sub = np.ascontiguousarray(pred[y0:y1, x0:x1]).view(np.uint8)
        seeds = np.full((H, W), cv2.GC_BGD, np.uint8)
        crop = seeds[y0:y1, x0:x1]
        crop[cv2.dilate(sub, _disc(band)) > 0] = cv2.GC_PR_BGD
        crop[sub > 0] = cv2.GC_PR_FGD
        if c.core > 0:
            crop[cv2.erode(sub, _disc(max(c.core * L, 2 / scale))) > 0] = cv2.GC_FGD
        if self._visible is not None and c.same_threshold > 0:
            # Pixels that look as they did a frame ago keep their label: object pixels moved by the
            # object's motion A, background pixels by the background's B. GrabCut alone would
            # nibble at an edge where the object's colours meet similar background, or absorb an
            # adjacent shadow, and each such error would feed the next frame's colour models.
            cw, ch = x1 - x0, y1 - y0
            cur = rgb[y0:y1, x0:x1].astype(np.int16)
            thin = _disc(max(1, 1 / scale))
            Bm = self._bg_motion(gray, occ, box, pred)
            locks = [(A, cv2.GC_FGD, self._visible)]
            if c.bg_lock >= 0:
                near = cv2.dilate((self._visible | self._prev_occ).view(np.uint8), _disc(c.bg_lock)) if c.bg_lock > 0 else (self._visible | self._prev_occ)
                locks.append((Bm, cv2.GC_BGD, ~(near > 0)))
            for M, label, was in locks:
                M = M.copy()
                M[:, 2] -= (x0, y0)
                was_c = cv2.warpAffine(np.ascontiguousarray(was).view(np.uint8), M, (cw, ch), flags=cv2.INTER_NEAREST)
                then = cv2.warpAffine(self._prev_rgb, M, (cw, ch), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                same = np.abs(cur - then).max(2) < c.same_threshold
                keep = cv2.erode(((was_c > 0) & same).view(np.uint8), thin) > 0
                if label == cv2.GC_BGD:
                    crop[keep & (crop == cv2.GC_FGD)] = cv2.GC_PR_FGD  # both (uniform colours): undecided
                    crop[keep & (crop != cv2.GC_FGD) & (crop != cv2.GC_PR_FGD)] = cv2.GC_BGD
                else:
                    crop[keep] = cv2.GC_FGD
        seeds[occ] = cv2.GC_BGD
        out = self._grabcut(rgb, seeds, box, c.max_side, c.iterations, False, occ)
        if out is None:
            self.state, self._visible = "lost", None
            return 0.0
        out = self._keep_connected(out & ~occ, pred)
        area = np.count_nonzero(out)
        if area < max(c.min_area, c.lost_ratio * pred_area):
            self.state, self._visible = "lost", None
            return 0.0
        self._set(out, occ, pred)
        self.state = "tracking"
        # confidence: colour agreement (object posterior of the mask's pixels) x area stability
        px = rgb[out][:: max(1, area // 2000)].astype(np.float64)
        agree = float(np.mean(_fg_probability(self._bgd, self._fgd, px)))
        stable = min(area, pred_area) / max(area, pred_area)
        return agree * stable

    # -- (re)detection --

    def _redetect(self, rgb, occ, hand_pts) -> float:
        """Lost object: the colour model's object pixels near the hands / the last place."""
        c = self.config
        H, W = occ.shape
        b = _bbox(self._amodal) if self._amodal is not None and self._amodal.any() else None
        if b is None:
            return 0.0
        L = max(b[2] - b[0], b[3] - b[1])
        centres = [((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)]
        if hand_pts is not None:
            centres += [tuple(h) for h in hand_pts]
        best, best_score = None, 0.0
        for cx, cy in centres:
            box = _grow((int(cx), int(cy), int(cx) + 1, int(cy) + 1), 1.5 * L, W, H)
            x0, y0, x1, y1 = box
            s = min(1.0, c.max_side / max(x1 - x0, y1 - y0))
            crop = rgb[y0:y1, x0:x1]
            size = (max(1, round((x1 - x0) * s)), max(1, round((y1 - y0) * s)))
            small = cv2.resize(crop, size, interpolation=cv2.INTER_AREA) if s < 1 else crop
            p = _fg_probability(self._bgd, self._fgd, small.reshape(-1, 3).astype(np.float64)).reshape(small.shape[:2])
            occ_s = cv2.resize(occ[y0:y1, x0:x1].view(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
            cand = ((p > 0.8) & ~occ_s).astype(np.uint8)
            cand = cv2.morphologyEx(cand, cv2.MORPH_OPEN, _disc(1))
            n, labels, stats, _ = cv2.connectedComponentsWithStats(cand)
            for i in range(1, n):
                a = stats[i, cv2.CC_STAT_AREA] / (s * s)
                score = min(a, self._ref_area()) / max(a, self._ref_area())
                if score > best_score and a >= c.min_area:
                    m = np.zeros((H, W), bool)
                    m[y0:y1, x0:x1] = cv2.resize((labels == i).astype(np.uint8), (x1 - x0, y1 - y0), interpolation=cv2.INTER_NEAREST) > 0
                    best, best_score = m, score
        if best is None or best_score < 0.3:
            return 0.0
        self._amodal = best
        self._visible = best
        self.state = "tracking"
        return self._track_from(rgb, occ, best)

    def _ref_area(self) -> float:
        return max(float(np.count_nonzero(self._amodal)), 1.0)

    def _track_from(self, rgb, occ, mask) -> float:
        self._set(mask, occ)
        return 0.5

    def _detect(self, rgb, occ, hand_pts) -> np.ndarray | None:
        """No prompt: the foreground component (background model) nearest a hand, once stable."""
        c = self.config
        H, W = occ.shape
        s = min(1.0, c.detect_side / max(H, W))
        size = (max(1, round(W * s)), max(1, round(H * s)))
        small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA) if s < 1 else rgb
        occ_s = cv2.resize(occ.view(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
        if self._background is None:
            self._background = _Background(c)
        bg = self._background.model()
        self._background.update(small, occ_s)
        if bg is None or hand_pts is None:
            return None
        img = small.astype(np.float32)
        diff = np.linalg.norm(img - bg, axis=2)
        # shadows: darker than the background with about its chromaticity
        ratio = img.sum(2) / np.maximum(bg.sum(2), 1)
        chroma = np.linalg.norm(img / np.maximum(img.sum(2, keepdims=True), 1) - bg / np.maximum(bg.sum(2, keepdims=True), 1), axis=2)
        shadow = (ratio > 0.3) & (ratio < 0.95) & (chroma < 0.03)
        fg = (diff > c.diff_threshold) & ~shadow & ~occ_s & np.isfinite(diff)
        fg = fg & ~(cv2.dilate(occ_s.view(np.uint8), _disc(1)) > 0)  # the occluder's edge pixels are mixed
        fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, _disc(1))
        fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, _disc(2))
        n, labels, stats, _ = cv2.connectedComponentsWithStats(fg)
        reach = c.hand_reach * np.hypot(*size)
        best, best_d = None, np.inf
        for i in range(1, n):
            if stats[i, cv2.CC_STAT_AREA] < c.min_detect_area * size[0] * size[1]:
                continue
            x, y, w, h = stats[i, :4]
            dist = _box_distance((x, y, x + w, y + h), hand_pts * s).min()
            if dist < reach and dist < best_d:
                # the box test is loose: measure the distance to the component's pixels
                ys, xs = np.nonzero(labels[y:y + h, x:x + w] == i)
                pd = np.min(np.hypot(xs[:, None] + x - hand_pts[None, :, 0] * s, ys[:, None] + y - hand_pts[None, :, 1] * s))
                if pd < reach and pd < best_d:
                    best, best_d = i, pd
        if best is None:
            self._candidates.clear()
            return None
        m = labels == best
        self._candidates.append(m)
        while len(self._candidates) > c.confirm_frames:
            self._candidates.popleft()
        if len(self._candidates) < c.confirm_frames:
            return None
        if any(mask_iou(a, b) < 0.3 for a, b in zip(list(self._candidates)[:-1], list(self._candidates)[1:])):
            return None
        full = cv2.resize(m.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0 if s < 1 else m
        return full & ~occ


def segment_object(frames, occluders, hands=None, prompt: dict | None = None,
                   config: ObjectMaskConfig | None = None) -> ObjectMasks:
    """Object masks of a whole clip. frames: (T, H, W, 3) uint8 (array or sequence of frames);
    occluders: (T, H, W) bool; hands: (T, 2, 2) [px] (NaN = unknown) or None; prompt: a sidecar
    prompt or None. The clip is tracked forwards from the frame the object is found on (the
    prompt's, or the first confident detection) and backwards from there to frame 0."""
    T = len(frames)
    if T == 0:
        return ObjectMasks(np.zeros((0, 0, 0), bool), np.zeros(0), [], -1)
    H, W = np.asarray(frames[0]).shape[:2]
    if len(occluders) != T:
        raise ValueError(f"{len(occluders)} occluder masks for {T} frames")
    if hands is not None and len(hands) != T:
        raise ValueError(f"{len(hands)} hand positions for {T} frames")
    if prompt is not None:
        validate_prompt(prompt, W, H, T)
    hand = (lambda t: None) if hands is None else (lambda t: hands[t])
    masks = np.zeros((T, H, W), bool)
    conf = np.zeros(T)
    states = ["waiting"] * T
    seg = ObjectSegmenter(config, prompt, T)
    for t in range(T):
        r = seg.update(frames[t], occluders[t], hand(t))
        masks[t], conf[t], states[t] = r.mask, r.confidence, r.state
    start = seg.start
    if start > 0 and masks[start].any():
        back = ObjectSegmenter(config, {"frame": 0, "mask": masks[start]}, start + 1)
        for i, t in enumerate(range(start, -1, -1)):
            r = back.update(frames[t], occluders[t], hand(t))
            if i:
                masks[t], conf[t], states[t] = r.mask, r.confidence, r.state
    return ObjectMasks(masks, conf, states, start)
