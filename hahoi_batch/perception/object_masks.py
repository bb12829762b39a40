"""Object masks for real footage: the embedded default segmenter (OpenCV GrabCut, CPU only).

Per frame the input is the RGB image, an *occluder* mask (the person: the fitted body model's
rendered silhouette; its pixels are never object) and optionally the two hand positions. The
object is found once (*initialisation*) and then *tracked* frame to frame.

Initialisation

* with a sidecar prompt ``{"frame": i, "box": [x0, y0, x1, y1]}``: one GrabCut iteration on a
  crop around the box (outside: background; inside: probable object, its middle certain object;
  more iterations let a two-tone texture's lighter tone drift into the background model);
  ``{"frame": i, "point": [x, y]}``: a disc of probable object around the point in a window that
  doubles while the object reaches its border (weaker than a box);
* without a prompt, from the hands: the object is what the hands carry. Against an earlier frame
  in which a hand was elsewhere, pixels next to the hand that are explained better moved by the
  hand's motion than by the camera's (a background homography) form a candidate (shadows, and
  pixels near the person now or then, are left out); a candidate seen in ``confirm_frames``
  consecutive frames with a steady area is refined by GrabCut. An object that never moves with
  the hands (a chair sat on) is not found.

Tracking (each later frame)

* the previous frame's amodal mask (visible + remembered occluded part) is moved by a similarity
  fitted to Lucas-Kanade tracks of corners on the object (the hands' motion, or the last
  velocity, when it has too few);
* GrabCut (``iterations``) runs on a crop around it, downscaled to at most ``max_side`` px: the
  moved mask is probable object (its core certain), a band around it probable background, the
  rest and the occluder certain background. Occluder pixels get colours drawn from the crop's
  background, or GrabCut would learn the person's colours as background (a red shirt, a red box);
* pixels that look as they did a frame ago keep their label (object pixels moved by the object's
  motion, background pixels beyond ``bg_lock`` px (default 0) of the object and the person by the
  background's): without this, GrabCut nibbles where the object's colours meet similar
  background and absorbs adjacent shadows, and each error feeds the next frame's colour models;
* the object colour model is learnt once, at the start (``fg_model="frozen"``); the background
  model is re-learnt on each crop;
* an object whose predicted visible part is under the occluder is *hidden* (empty mask, the
  amodal mask moves with the hands); one whose visible area collapses is *lost* and re-detected
  near its last place and the hands by the colour models.

:func:`segment_object` runs a whole clip; when the object is found after the first frame (a
prompt on a later frame, or a detection) it also tracks backwards from there to frame 0.

Confidence per frame: the mean object posterior of the mask's pixels under the colour models
times the area stability (visible area / predicted visible area, the smaller over the larger);
0 for an empty mask.

Shapes: images (H, W, 3) uint8 RGB, masks (H, W) bool, hands (2, 2) [px] (left, right; x, y;
NaN when unknown). Units: pixels of the full-size frame unless a name says otherwise.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import cv2
import numpy as np

from hahoi_batch.perception.config import ObjectMaskConfig

GMM_SIZE = 65
"""Length of an OpenCV GrabCut colour model (5 components x (1 weight + 3 mean + 9 covariance))."""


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


@dataclass
class _Seen:
    """The last frame the object was seen in: rgb (H, W, 3), gray (H, W), its visible mask and
    the occluder (H, W) bool, and motion: the (2, 3) affine map of the object since then (the
    identity unless it has been hidden since)."""

    rgb: np.ndarray
    gray: np.ndarray
    visible: np.ndarray
    occ: np.ndarray
    motion: np.ndarray


def _compose(second: np.ndarray, first: np.ndarray) -> np.ndarray:
    """The (2, 3) affine map ``first`` then ``second``."""
    return np.concatenate([second[:, :2] @ first[:, :2], (second[:, :2] @ first[:, 2] + second[:, 2])[:, None]], 1)


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) end exclusive of a bool mask, None when empty."""
    x, y, w, h = cv2.boundingRect(np.ascontiguousarray(mask).view(np.uint8))
    return None if w == 0 else (x, y, x + w, y + h)


def _grow(box, pad: float, width: int, height: int) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = box
    p = int(np.ceil(pad))
    return max(0, x0 - p), max(0, y0 - p), min(width, x1 + p), min(height, y1 + p)


def _disc(radius: float) -> np.ndarray:
    r = max(1, int(round(radius)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _erode(mask: np.ndarray, radius: float) -> np.ndarray:
    """bool mask eroded by a disc of ``radius`` [px] (distance transform: linear time in any radius)."""
    if radius < 0.5:
        return mask.copy()
    m = np.pad(mask, 1).view(np.uint8)  # the image border is not background
    return cv2.distanceTransform(m, cv2.DIST_L2, 3)[1:-1, 1:-1] > radius


def _dilate(mask: np.ndarray, radius: float) -> np.ndarray:
    """bool mask dilated by a disc of ``radius`` [px]."""
    if radius < 0.5:
        return mask.copy()
    return cv2.distanceTransform((~mask).view(np.uint8), cv2.DIST_L2, 3) <= radius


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


def _no_hands(hands) -> bool:
    """True when no hand position is given (None or all NaN)."""
    return hands is None or not np.any(np.all(np.isfinite(np.asarray(hands, np.float64).reshape(-1, 2)), 1))


def _hands_array(hands) -> np.ndarray | None:
    """Valid hand positions (N, 2) [px] or None."""
    if hands is None:
        return None
    h = np.asarray(hands, np.float64).reshape(-1, 2)
    h = h[np.all(np.isfinite(h), 1)]
    return h if len(h) else None


def _homography(cur: np.ndarray, ref: np.ndarray, occluder: np.ndarray) -> np.ndarray:
    """(3, 3) homography [px] taking points of gray image ``cur`` to ``ref`` (h, w) uint8, fitted
    (RANSAC) to Lucas-Kanade tracks of corners off the occluder (h, w) bool (the background: the
    camera's motion); identity with too few tracks."""
    keep = np.where(cv2.dilate(occluder.view(np.uint8), _disc(3)) > 0, 0, 255).astype(np.uint8)
    pts = cv2.goodFeaturesToTrack(cur, 200, 0.01, 5, mask=keep)
    if pts is None or len(pts) < 10:
        return np.eye(3)
    nxt, st, _ = cv2.calcOpticalFlowPyrLK(cur, ref, pts, None, winSize=(15, 15), maxLevel=3)
    ok = st.ravel() == 1
    if ok.sum() < 10:
        return np.eye(3)
    Hm, inl = cv2.findHomography(pts[ok], nxt[ok], cv2.RANSAC, 1.0)
    return Hm if Hm is not None and inl.sum() >= 10 else np.eye(3)


def _box_distance(box, points: np.ndarray) -> np.ndarray:
    """Distance (N,) [px] of points (N, 2) to a box (x0, y0, x1, y1); 0 inside."""
    x0, y0, x1, y1 = box
    dx = np.maximum(np.maximum(x0 - points[:, 0], points[:, 0] - (x1 - 1)), 0)
    dy = np.maximum(np.maximum(y0 - points[:, 1], points[:, 1] - (y1 - 1)), 0)
    return np.hypot(dx, dy)


# --- the segmenter -----------------------------------------------------------------------------


class ObjectSegmenter:
    """Streams frames in order through :meth:`update` and returns each frame's object mask.

    prompt: a sidecar prompt (see :func:`validate_prompt`) or None (the object is found from the
    hands' motion). frames: the clip length when known (checks the prompt's frame). Frames before
    a prompt's frame, and before a detection without one, get empty masks (:func:`segment_object`
    fills them by tracking backwards).
    """

    def __init__(self, config: ObjectMaskConfig | None = None, prompt: dict | None = None, frames: int | None = None,
                 static_camera: bool = False):
        """``static_camera``: the camera does not move (the human stage found no rotation), so
        detection compares frames directly instead of through a fitted homography, which a large
        textured object moving with the hands (a pushed box) would capture."""
        self.config = config or ObjectMaskConfig()
        self.static_camera = static_camera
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
        self._area_ref = 0.0  # running mean of the visible area [px], for re-detection
        self._ref: _Seen | None = None
        self._velocity = np.zeros(2)
        self._prev_gray = None
        self._prev_hands = None
        self._history: deque = deque(maxlen=self.config.history_frames)  # (gray, occluder, hands) at the detection size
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
        self._prev_gray, self._prev_hands = gray, hand_pts
        self.t += 1
        vis = self._visible if self.state == "tracking" and self._visible is not None else np.zeros((H, W), bool)
        return ObjectMaskFrame(vis, float(conf) if vis.any() else 0.0, self.state)

    # -- initialisation --

    def _grabcut(self, rgb: np.ndarray, seeds: np.ndarray, box, side: int, iterations: int, init: bool,
                 occ: np.ndarray | None = None) -> np.ndarray | None:
        """GrabCut on the crop ``box`` of ``rgb`` downscaled to at most ``side``, with seeds (GC_*
        labels, uint8) and occluder (bool) of the full frame (H, W) or of the crop only; returns
        the bool object mask of the same extent, or None when the seeds lack object or
        background pixels (or ``iterations`` is 0: the colour models are only learnt)."""
        x0, y0, x1, y1 = box
        w, h = x1 - x0, y1 - y0
        s = min(1.0, side / max(w, h))
        local = seeds.shape == (h, w) != rgb.shape[:2]  # seeds (and occ) given for the crop only
        crop, lab = rgb[y0:y1, x0:x1], (seeds if local else seeds[y0:y1, x0:x1])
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
            o = occ if local else occ[y0:y1, x0:x1]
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
        if local:
            return obj.astype(bool)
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
        # point: a disc of probable object around it, its middle certain; the window doubles while
        # the object reaches its border
        x, y = p.point
        half = 0.5 * c.point_window * min(H, W)
        for _ in range(3):
            box = bx0, by0, bx1, by1 = _grow((int(x), int(y), int(x) + 1, int(y) + 1), half, W, H)
            seeds = np.full((H, W), cv2.GC_BGD, np.uint8)
            seeds[by0 + 1:by1 - 1, bx0 + 1:bx1 - 1] = cv2.GC_PR_BGD
            cv2.circle(seeds, (int(x), int(y)), max(2, int(half / 3)), cv2.GC_PR_FGD, -1)
            cv2.circle(seeds, (int(x), int(y)), max(1, int(half / 10)), cv2.GC_FGD, -1)
            seeds[occ] = cv2.GC_BGD
            mask = self._grabcut(rgb, seeds, box, c.init_max_side, c.init_iterations, True, occ)
            if mask is None:
                return None
            _, labels = cv2.connectedComponents(mask.view(np.uint8))
            if mask[int(y), int(x)]:
                mask = labels == labels[int(y), int(x)]
            b = _bbox(mask)
            if b is None or not ((b[0] <= bx0 + 1 and bx0 > 0) or (b[1] <= by0 + 1 and by0 > 0)
                                 or (b[2] >= bx1 - 1 and bx1 < W) or (b[3] >= by1 - 1 and by1 < H)):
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
        self._set(rgb, occ, mask)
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

    def _set(self, rgb, occ: np.ndarray, visible: np.ndarray, predicted: np.ndarray | None = None) -> None:
        """Accept this frame's visible mask (it becomes the reference of the next frame's label
        locks); the amodal mask adds the predicted object pixels the occluder hides now
        (uncovered later, they seed the object again)."""
        self._ref = _Seen(rgb, cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), visible, occ, np.float64([[1, 0, 0], [0, 1, 0]]))
        self._visible = visible
        self._area = float(np.count_nonzero(visible))
        self._area_ref = self._area if self._area_ref == 0 else 0.9 * self._area_ref + 0.1 * self._area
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
        """(2, 3) similarity [px] of the background around the object from the reference frame
        (Lucas-Kanade tracks of corners in ``box`` off the object and the occluder, RANSAC);
        identity when there are too few."""
        x0, y0, x1, y1 = box
        sl = np.s_[y0:y1, x0:x1]
        ref = self._ref
        away = _erode(~(ref.visible[sl] | pred[sl] | ref.occ[sl] | occ[sl]), 2).view(np.uint8)
        a, c = ref.gray[y0:y1, x0:x1], gray[y0:y1, x0:x1]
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
        since_ref = _compose(A, self._ref.motion)  # the object's motion since it was last seen
        pred_area = np.count_nonzero(pred & ~occ)
        if pred_area < c.min_area:  # behind the occluder: keep the amodal mask, show nothing
            self._amodal, self._visible, self._area = pred, None, 0.0
            self._ref.motion = since_ref
            self.state = "hidden"
            return 0.0
        L = max(b[2] - b[0], b[3] - b[1])
        band = max(c.min_band, c.band * L)
        x0, y0, x1, y1 = box = _grow(b, 2 * band, W, H)
        scale = min(1.0, c.max_side / max(x1 - x0, y1 - y0))
        sub, occ_c = pred[y0:y1, x0:x1], occ[y0:y1, x0:x1]
        crop = np.full(sub.shape, cv2.GC_BGD, np.uint8)  # seeds of the crop
        crop[_dilate(sub, band)] = cv2.GC_PR_BGD
        crop[sub] = cv2.GC_PR_FGD
        if c.core > 0:
            crop[_erode(sub, max(c.core * L, 2 / scale))] = cv2.GC_FGD
        if c.same_threshold > 0:
            # Pixels that look as they did when the object was last seen (the last frame, or the
            # last before it was hidden) keep their label: object pixels moved by the object's
            # motion, background pixels by the background's. GrabCut alone would nibble where the
            # object's colours meet similar background, or absorb an adjacent shadow, and each
            # such error would feed the next frame's colour models.
            cw, ch = x1 - x0, y1 - y0
            cur = rgb[y0:y1, x0:x1].astype(np.int16)
            ref = self._ref
            locks = [(since_ref, cv2.GC_FGD, ref.visible)]
            if c.bg_lock >= 0:  # background: away from the object and the person, by bg_lock px
                locks.append((self._bg_motion(gray, occ, box, pred), cv2.GC_BGD, ref.visible | ref.occ))
            for M, label, was in locks:
                M = M.copy()
                M[:, 2] -= (x0, y0)
                was_c = cv2.warpAffine(was.view(np.uint8), M, (cw, ch), flags=cv2.INTER_NEAREST) > 0
                if label == cv2.GC_BGD:
                    was_c = ~_dilate(was_c, c.bg_lock)
                then = cv2.warpAffine(ref.rgb, M, (cw, ch), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                same = np.abs(cur - then).max(2) < c.same_threshold
                keep = _erode(was_c & same, max(1, 1 / scale))
                if label == cv2.GC_BGD:
                    crop[keep & (crop == cv2.GC_FGD)] = cv2.GC_PR_FGD  # both (uniform colours): undecided
                    crop[keep & (crop != cv2.GC_FGD) & (crop != cv2.GC_PR_FGD)] = cv2.GC_BGD
                else:
                    crop[keep] = cv2.GC_FGD
        crop[occ_c] = cv2.GC_BGD
        out_c = self._grabcut(rgb, crop, box, c.max_side, c.iterations, False, occ_c)
        if out_c is None:
            self.state, self._visible = "lost", None
            return 0.0
        out_c = self._keep_connected(out_c & ~occ_c, sub)
        area = np.count_nonzero(out_c)
        if area < max(c.min_area, c.lost_ratio * pred_area):
            self.state, self._visible = "lost", None
            return 0.0
        out = np.zeros((H, W), bool)
        out[y0:y1, x0:x1] = out_c
        self._set(rgb, occ, out, pred)
        self.state = "tracking"
        # confidence: colour agreement (object posterior of the mask's pixels) x area stability
        px = rgb[y0:y1, x0:x1][out_c][:: max(1, area // 500)].astype(np.float64)
        agree = float(np.mean(_fg_probability(self._bgd, self._fgd, px)))
        stable = min(area, pred_area) / max(area, pred_area)
        return agree * stable

    # -- (re)detection --

    def _redetect(self, rgb, occ, hand_pts) -> float:
        """Lost object: around its last place and the hands, the largest compact region the
        colour models call object (posterior > 0.8) of about its last area, refined by GrabCut
        and accepted when its colours still agree with the object model."""
        c = self.config
        H, W = occ.shape
        b = _bbox(self._amodal)
        L = max(b[2] - b[0], b[3] - b[1])
        centres = [((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)] + ([] if hand_pts is None else [tuple(h) for h in hand_pts])
        ref_area = max(self._area_ref, float(c.min_area))
        best, best_score = None, 0.3
        for cx, cy in centres:
            x0, y0, x1, y1 = _grow((int(cx), int(cy), int(cx) + 1, int(cy) + 1), 1.5 * L, W, H)
            s = min(1.0, c.max_side / max(x1 - x0, y1 - y0))
            size = (max(1, round((x1 - x0) * s)), max(1, round((y1 - y0) * s)))
            small = cv2.resize(rgb[y0:y1, x0:x1], size, interpolation=cv2.INTER_AREA)
            prob = _fg_probability(self._bgd, self._fgd0, small.reshape(-1, 3).astype(np.float64)).reshape(small.shape[:2])
            occ_s = cv2.resize(occ[y0:y1, x0:x1].view(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
            cand = cv2.morphologyEx(((prob > 0.8) & ~occ_s).view(np.uint8), cv2.MORPH_OPEN, _disc(1))
            n, labels, stats, _ = cv2.connectedComponentsWithStats(cand)
            for i in range(1, n):
                area = stats[i, cv2.CC_STAT_AREA] / (s * s)
                score = min(area, ref_area) / max(area, ref_area)  # about the size it had
                if score > best_score and area >= c.min_area:
                    m = np.zeros((H, W), bool)
                    m[y0:y1, x0:x1] = cv2.resize((labels == i).view(np.uint8), (x1 - x0, y1 - y0), interpolation=cv2.INTER_NEAREST) > 0
                    best, best_score = m, score
        if best is None:
            return 0.0
        refined = self._refine(rgb, occ, best & ~occ)
        self._fgd[:] = self._fgd0  # the refining GrabCut learnt its own models; the object's stays
        if refined is None:
            return 0.0
        px = rgb[refined][:: max(1, np.count_nonzero(refined) // 2000)].astype(np.float64)
        agree = float(np.mean(_fg_probability(self._bgd, self._fgd0, px)))
        if agree < 0.6:
            return 0.0
        self._set(rgb, occ, refined)
        self.state = "tracking"
        return agree * best_score

    def _detect(self, rgb, occ, hand_pts) -> np.ndarray | None:
        """No prompt: the candidate of :meth:`_co_moving`, accepted once found in
        ``confirm_frames`` consecutive frames with a steady area (the union of those frames'
        candidates, moved with the hands), refined by GrabCut. Returns the full-size mask or None."""
        c = self.config
        H, W = occ.shape
        s = min(1.0, c.detect_side / max(H, W))
        size = (max(1, round(W * s)), max(1, round(H * s)))
        small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA) if s < 1 else rgb
        occ_s = cv2.resize(occ.view(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
        hands_s = None if _no_hands(hand_pts) else np.asarray(hand_pts, np.float64).reshape(-1, 2) * s
        cand = None if hands_s is None else self._co_moving(small, occ_s, hands_s, size)
        if cand is not None and not cand.any():
            cand = None
        self._history.append((small, occ_s, hands_s))
        # the last confirm_window frames' candidates (None where a frame had none): a texture-poor
        # object shows motion evidence in most frames of a lift or push, not in every one
        self._candidates.append(None if cand is None else (cand, np.nanmean(hands_s, axis=0)))
        while len(self._candidates) > max(c.confirm_window, c.confirm_frames):
            self._candidates.popleft()
        seen = [x for x in self._candidates if x is not None]
        if cand is None or len(seen) < c.confirm_frames:
            return None
        areas = np.array([np.count_nonzero(m) for m, _ in seen])
        if areas.min() < c.steady_area * areas.max():
            return None
        # each frame sees the parts whose texture its motion reveals: unite them, moved as the hands
        here = seen[-1][1]
        cand = np.zeros_like(cand)
        for m, h in seen:
            d = here - h
            cand |= _warp(m, np.float64([[1, 0, d[0]], [0, 1, d[1]]]))
        full = cv2.resize(cand.view(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0 if s < 1 else cand
        return self._refine(rgb, occ, full & ~occ)

    def _co_moving(self, img, occ_s, hands_s, size) -> np.ndarray | None:
        """(h, w) bool candidate at the working size, or None: next to a hand, the largest
        component of pixels that an earlier frame (the latest in which that hand was at least
        ``min_hand_motion`` away) explains better moved by the hand's motion than by the
        camera's (a background homography): what the hand carries."""
        c = self.config
        diag = np.hypot(*size)
        ref = None
        for g, o, h in reversed(self._history):
            if h is not None and len(h) == len(hands_s):
                moved = np.linalg.norm(h - hands_s, axis=1)
                if np.any(moved[np.isfinite(moved)] >= c.min_hand_motion * diag):
                    ref = (g, o, h)
                    break
        if ref is None:
            return None
        g0, o0, h0 = ref
        hgt, wid = img.shape[:2]
        Hm = np.eye(3) if self.static_camera else _homography(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.cvtColor(g0, cv2.COLOR_RGB2GRAY), occ_s | o0)
        cur = img.astype(np.float32)
        blur = (5, 5)
        still = cv2.warpPerspective(g0, Hm, (wid, hgt), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                    borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
        err_cam = cv2.blur(np.abs(cur - still).mean(2), blur)
        # the person's shadow moves with the hands too: darker than the background, its chromaticity
        ratio = cv2.blur(cur.sum(2), blur) / np.maximum(cv2.blur(still.sum(2), blur), 1)
        chroma = np.abs(cur / np.maximum(cur.sum(2, keepdims=True), 1) - still / np.maximum(still.sum(2, keepdims=True), 1)).max(2)
        # and it keeps the texture it darkens (the earlier frame scaled by the darkening explains
        # it); a dark gray object moving over a gray floor is as dark and as colourless, but not that
        scaled = cv2.blur(np.abs(cur - ratio[..., None] * still).mean(2), blur)
        shadow = (ratio < 0.95) & (cv2.blur(chroma, blur) < 0.04) & (scaled < c.motion_threshold)
        # where the person was in the earlier frame, nothing is known of the background
        was = cv2.dilate(o0.view(np.uint8), _disc(c.occluder_margin * diag))
        was_still = cv2.warpPerspective(was, Hm, (wid, hgt), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0
        grown = (cv2.dilate(occ_s.view(np.uint8), _disc(c.occluder_margin * diag)) > 0) | shadow | was_still
        reach = c.hand_reach * diag
        best, best_area = None, 0
        for i in range(len(hands_s)):
            if not (np.all(np.isfinite(hands_s[i])) and np.all(np.isfinite(h0[i]))):
                continue
            d = h0[i] - hands_s[i]  # this frame -> the earlier one, as the hand moved
            if np.linalg.norm(d) < c.min_hand_motion * diag:
                continue
            moved = cv2.warpAffine(g0, np.float64([[1, 0, d[0]], [0, 1, d[1]]]), (wid, hgt),
                                   flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
            err_hand = cv2.blur(np.abs(cur - moved).mean(2), blur)
            was_moved = cv2.warpAffine(was, np.float64([[1, 0, d[0]], [0, 1, d[1]]]), (wid, hgt),
                                       flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0
            carried = (err_hand < 0.5 * err_cam) & (err_cam > c.motion_threshold) & ~grown & ~was_moved
            carried = cv2.morphologyEx(carried.view(np.uint8), cv2.MORPH_OPEN, _disc(1))
            n, labels, stats, _ = cv2.connectedComponentsWithStats(carried)
            x, y = hands_s[i]
            for j in range(1, n):
                area = stats[j, cv2.CC_STAT_AREA]
                if area < c.min_detect_area * hgt * wid or area > c.max_detect_area * hgt * wid or area <= best_area:
                    continue
                bx, by, bw, bh = stats[j, :4]
                if _box_distance((bx, by, bx + bw, by + bh), hands_s[i:i + 1])[0] >= reach:
                    continue
                m = labels == j
                py, px = np.nonzero(m)
                if np.min(np.hypot(px - x, py - y)) < reach:
                    best, best_area = m, area
        if best is None:
            return None
        # the hand's translation explains only part of a carried object (it also turns): fit the
        # object's own motion to corner tracks on and around the candidate and take every pixel
        # near it that this motion explains better than the camera's
        b = _bbox(best)
        L = max(b[2] - b[0], b[3] - b[1])
        x0, y0, x1, y1 = _grow(b, L, wid, hgt)
        g_cur, g_ref = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.cvtColor(g0, cv2.COLOR_RGB2GRAY)
        seedm = (_dilate(best, 0.25 * L) & ~grown).view(np.uint8)
        pts = cv2.goodFeaturesToTrack(g_cur, 60, 0.01, 2, mask=seedm)
        if pts is None or len(pts) < 6:
            return best
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(g_cur, g_ref, pts, None, winSize=(9, 9), maxLevel=3)
        ok = st.ravel() == 1
        if ok.sum() < 6:
            return best
        S, inl = cv2.estimateAffinePartial2D(pts.reshape(-1, 2)[ok], nxt.reshape(-1, 2)[ok], method=cv2.RANSAC, ransacReprojThreshold=1.0)
        if S is None or inl.sum() < 5:
            return best
        moved = cv2.warpAffine(g0, S, (wid, hgt), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        err_obj = cv2.blur(np.abs(cur - moved).mean(2), blur)
        was_obj = cv2.warpAffine(was, S, (wid, hgt), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0
        more = (err_obj < 0.5 * err_cam) & (err_cam > c.motion_threshold) & ~grown & ~was_obj
        window = np.zeros_like(more)
        window[y0:y1, x0:x1] = True
        more = cv2.morphologyEx((more & window).view(np.uint8), cv2.MORPH_OPEN, _disc(1)) > 0
        grown_cand = self._keep_connected(more | best, best)
        return grown_cand if np.count_nonzero(grown_cand) <= c.max_detect_area * hgt * wid else best

    def _refine(self, rgb, occ, mask) -> np.ndarray | None:
        """GrabCut around a rough, partial object mask: its eroded core certain object, the mask
        grown by ``refine_grow`` probable object, a window of ``refine_window`` around it
        probable background; the components overlapping the rough mask."""
        c = self.config
        H, W = occ.shape
        b = _bbox(mask)
        if b is None:
            return None
        L = max(b[2] - b[0], b[3] - b[1])
        core = cv2.erode(mask.view(np.uint8), _disc(max(1, 0.1 * L))) > 0
        rough = mask
        for _ in range(3):  # grow the window while the object reaches its border
            x0, y0, x1, y1 = box = _grow(b, c.refine_window * L + 4, W, H)
            seeds = np.full((H, W), cv2.GC_BGD, np.uint8)
            sub = np.ascontiguousarray(rough[y0:y1, x0:x1]).view(np.uint8)
            crop = seeds[y0:y1, x0:x1]
            crop[1:-1, 1:-1] = cv2.GC_PR_BGD
            crop[cv2.dilate(sub, _disc(c.refine_grow * L)) > 0] = cv2.GC_PR_FGD
            seeds[core] = cv2.GC_FGD
            seeds[occ] = cv2.GC_BGD
            out = self._grabcut(rgb, seeds, box, c.init_max_side, c.refine_iterations, True, occ)
            if out is None:
                return None
            out = self._keep_connected(out & ~occ, mask)
            ob = _bbox(out)
            if ob is None or not ((ob[0] <= x0 + 1 and x0 > 0) or (ob[1] <= y0 + 1 and y0 > 0)
                                  or (ob[2] >= x1 - 1 and x1 < W) or (ob[3] >= y1 - 1 and y1 < H)):
                break
            b, rough = ob, out
            L = max(b[2] - b[0], b[3] - b[1])
        return out if out is not None and np.count_nonzero(out) >= c.min_area else None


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
