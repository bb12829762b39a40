"""Health-gated 6-DoF object tracking by render-and-compare (the seed paper's tracker,
``../shared/DESIGN.md`` section 2).

The object is a rigid metric mesh; its pose is ``world_from_object`` ``[x, y, z, qx, qy, qz, qw]``
[m, xyzw] in the human stage's world frame (z-up, ground z = 0). Per frame t the inputs are the
observed object mask M (H, W), the camera (intrinsics, world_to_camera), optionally an occluder O
(H, W) and a calibrated depth map D (H, W) [m]. The occluder is the person: either a bool mask
(the object is taken to be behind it wherever unseen), or, better, its depth [m] (0 = no person
there, e.g. the fitted body rendered): an unseen pixel is then excused only for hypotheses that put
the object behind the person there, so a hypothesis cannot grow into the person's region for free.

Per frame:

1. **refine**: rounds of sampling-based local search from the previous pose (and its constant
   velocity prediction). Each round renders ``hypotheses`` perturbed poses in one batched Warp
   launch (``geometry.render.render_silhouettes``: one BVH, rays moved into each hypothesis's
   object frame) in a square crop around the object, at the image's own resolution (between
   ``render_min`` and ``render_size`` pixels a side), scores them and keeps the best; the spread
   shrinks every round.
2. **health** ``h = a_depth * h_depth + a_mask * h_mask`` (weights renormalised over the cues
   present: without a depth map h = h_mask). ``h_mask`` is the IoU of the rendered and observed
   masks over the pixels that are neither occluded nor outside the image; ``h_depth`` is
   ``exp(-0.5 (dz / depth_sigma)^2)`` with dz the median depth difference where both cover.
3. **mode** (``ModeMachine``): healthy when h > 0.20; degraded when 0.15 < h <= 0.20 (more
   refinement rounds); h <= 0.15 triggers a re-registration (``register``: a global search over
   many rendered rotation x placement hypotheses, the best few refined), at most once per
   cooldown of 10 frames. When the object comes back after frozen frames (e.g. fully hidden), the
   first frame is also re-registered (cooldown permitting) and the better pose kept. A frame still
   at h <= 0.15 is frozen (pose held); frozen stretches are finally interpolated between their healthy neighbours (position linearly, rotation by slerp)
   and marked ``interpolated``.

Selection adds two physical terms (health itself is image evidence only): hypotheses that push the
object below z = 0 lose ``floor_penalty`` per centimetre, and, when hand points are given, a
support prior: an object rests on the floor or in the hands, so the gap between the object and
its nearest support (its lowest point above z = 0, or the nearest hand point off its surface)
beyond ``support_tolerance`` costs ``support_penalty`` per centimetre. A silhouette alone barely
constrains the object's distance along the viewing ray; the supports anchor it to the human's
metric world. A hand *grasps* when its centroid kept its place in the object's frame since the
last frame, with a point within ``grasp_engage`` of the surface. While it still moves with the
object in the image, it *holds* it: its centroid should keep the place it had when the grasp
began (hands may pivot on it), so sliding beyond ``grasp_tolerance`` costs ``grasp_penalty`` per
centimetre, and the last pose carried along by the hand is one more starting hypothesis.
Silhouettes pin a held object across the viewing ray; the grasp pins it along the ray, where a
mask a few pixels too small would otherwise push it away frame after frame.
When body points are given (``set_body``: the object stage gives the fitted torso, head and upper
arms) and ``body_penalty`` is on (off by default: its benchmark results are mixed), a
pose that puts one of them deeper than ``body_tolerance`` inside the object loses ``body_penalty``
per centimetre: the occluder says only that a hidden object lies behind the person's front
surface, and inside the torso is behind it too.

Shapes: B hypotheses, crops (B, S, S) with S between ``render_min`` and ``render_size``; V mesh vertices.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.perception.config import TrackerConfig
from hahoi_batch.structures import TRACKER_MODES, ObjectMesh

SUPPORT_HAND_POINTS = (0, 4, 5, 8, 9, 12, 16, 17, 20)
"""MediaPipe hand landmarks used by the support prior (wrist, knuckles and fingertips): enough to
cover the palm and fingers, few enough to be cheap."""

HEALTHY, DEGRADED, REREGISTER, INTERPOLATED = (TRACKER_MODES.index(m) for m in ("healthy", "degraded", "reregister", "interpolated"))


@dataclass
class FrameResult:
    """One tracked frame: pose (7,), health h, mode index into ``TRACKER_MODES``, frozen (held
    pose, to be interpolated), iou (h_mask), rendered (hypotheses rendered this frame)."""

    pose: np.ndarray
    health: float
    mode: int
    frozen: bool
    iou: float
    rendered: int


@dataclass
class TrackResult:
    """A tracked clip: poses (T, 7) world_from_object; health (T,); mode (T,) int8 into
    ``TRACKER_MODES``; iou (T,); reregistrations: count; rendered: hypotheses rendered."""

    poses: np.ndarray
    health: np.ndarray
    mode: np.ndarray
    iou: np.ndarray
    reregistrations: int
    rendered: int
    frames: list[FrameResult] = field(default_factory=list, repr=False)


# --- mode machine (pure logic) ----------------------------------------------------------------


class ModeMachine:
    """The health gate of one clip, independent of rendering so it can be tested on scripted
    health values. ``step`` gets the health after the normal refinement and two callbacks that
    do more work and return the new health."""

    def __init__(self, config: TrackerConfig):
        self.config = config
        self.cooldown_left = 0
        self.reregistrations = 0

    def step(self, h: float, refine_more: Callable[[], float], reregister: Callable[[], float],
             observed: bool = True) -> tuple[int, float, bool]:
        """-> (mode, final health, frozen). Unobserved frames (object hidden) are frozen without
        a re-registration attempt: there is nothing to register against."""
        c = self.config
        mode, frozen = HEALTHY, False
        if not observed:
            mode, frozen = DEGRADED, True
        elif h <= c.healthy_above:
            if h <= c.reregister_at and self.cooldown_left == 0:
                h = reregister()
                self.reregistrations += 1
                self.cooldown_left = c.cooldown_frames + 1  # this frame counts down below
                mode = REREGISTER
            else:
                h = refine_more()
                mode = DEGRADED
            frozen = h <= c.reregister_at
        self.cooldown_left = max(0, self.cooldown_left - 1)
        return mode, h, frozen


def interpolate_frozen(poses: np.ndarray, frozen: np.ndarray) -> np.ndarray:
    """Poses (T, 7) with each frozen stretch replaced by the interpolation between the nearest
    non-frozen frames on either side (held at the clip's ends; unchanged when all are frozen)."""
    poses = np.array(poses, dtype=np.float64)
    good = np.flatnonzero(~np.asarray(frozen, bool))
    if len(good) == 0 or len(good) == len(poses):
        return poses
    for t in np.flatnonzero(frozen):
        k = np.searchsorted(good, t)
        a, b = good[max(k - 1, 0)], good[min(k, len(good) - 1)]
        w = 0.0 if a == b else (t - a) / (b - a)
        poses[t, :3] = (1 - w) * poses[a, :3] + w * poses[b, :3]
        poses[t, 3:] = rot.slerp(poses[a, 3:], poses[b, 3:], w)
    return poses


# --- geometry helpers -------------------------------------------------------------------------


def _perturb(poses: np.ndarray, n: int, sigma_t: float, sigma_r: float, rays: np.ndarray, rng) -> np.ndarray:
    """(k * n, 7) poses, n around each of poses (k, 7): translation N(0, sigma_t^2) plus an extra
    2 sigma_t along the pose's unit viewing ray (rays (k, 3); depth is the least constrained
    direction), rotation by a random axis-angle of spread sigma_r [rad] applied in the world frame.
    The random draws go pose by pose (the stream of perturbing each pose alone), the arithmetic in one batch."""
    poses = np.asarray(poses, np.float64).reshape(-1, 7)
    rays = np.asarray(rays, np.float64).reshape(-1, 3)
    k = len(poses)
    dt = np.empty((k, n, 3))
    aa = np.empty((k, n, 3))
    for i in range(k):
        dt[i] = rng.normal(0.0, sigma_t, (n, 3)) + rng.normal(0.0, 2.0 * sigma_t, (n, 1)) * rays[i]
        aa[i] = rng.normal(0.0, sigma_r, (n, 3))
    out = np.empty((k, n, 7))
    out[..., :3] = poses[:, None, :3] + dt
    out[..., 3:] = rot.normalize(rot.multiply(rot.from_axis_angle(aa), np.broadcast_to(poses[:, None, 3:], (k, n, 4))))
    return out.reshape(k * n, 7)


def rotation_grid(yaws: int) -> np.ndarray:
    """(6 * yaws, 4) xyzw rotations: each of the object's six axis directions turned to world up,
    times ``yaws`` turns about world z (objects rest on a face, or are held roughly so)."""
    ups = [np.zeros(3), [np.pi / 2, 0, 0], [-np.pi / 2, 0, 0], [0, np.pi / 2, 0], [0, -np.pi / 2, 0], [np.pi, 0, 0]]
    base = rot.from_axis_angle(np.asarray(ups, dtype=np.float64))
    yaw = rot.from_axis_angle(np.outer(np.arange(yaws) * 2 * np.pi / yaws, [0.0, 0.0, 1.0]))
    return rot.normalize(rot.multiply(np.repeat(yaw, len(base), 0), np.tile(base, (yaws, 1))))


def _world_points(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(B, P, 3) object-frame points (P, 3) under poses (B, 7)."""
    R = rot.to_matrix(poses[:, 3:])
    return np.einsum("bij,pj->bpi", R, points) + poses[:, None, :3]


def _lowest_z(R: np.ndarray, z: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(B,) lowest world z [m] of object-frame points (P, 3) under rotations R (B, 3, 3) and
    heights z (B,): only the matrices' z rows are needed."""
    return (R[:, 2] @ points.T).min(1) + z


def _nearest_sq(points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(N,) squared distance [m^2] from each of points (N, 3) to its nearest of targets (M, 3),
    as |p|^2 - 2 p.q + |q|^2 from one float32 matrix product (no (N, M, 3) temporary; object-frame
    points within a few metres, so float32 is good to ~1e-6 m^2)."""
    p = np.asarray(points, np.float32)
    q = np.asarray(targets, np.float32)
    d2 = p @ (-2.0 * q.T)
    d2 += (q * q).sum(1)[None]
    return np.maximum(d2.min(1).astype(np.float64) + (p * p).sum(1), 0.0)


def depth_gaps(rendered_depth: np.ndarray, silhouette: np.ndarray, observed: np.ndarray, depth: np.ndarray,
               min_px: int) -> np.ndarray:
    """(B,) median rendered-minus-observed depth [m] of B renders (B, H, W) where the silhouette,
    the observed mask (H, W) or (B, H, W) and the depth map (> 0) all cover; NaN where fewer than
    ``min_px`` pixels do."""
    both = silhouette & observed & (depth > 0)
    depth = np.broadcast_to(depth, both.shape)
    return np.array([float(np.median(rendered_depth[b][both[b]] - depth[b][both[b]])) if both[b].sum() >= min_px else np.nan
                     for b in range(len(both))])


def shifted_along_rays(poses: np.ndarray, dz: np.ndarray, world_to_camera: np.ndarray) -> np.ndarray:
    """Poses (B, 7) moved along their viewing rays (scaled about the camera) so that their camera
    depth changes by -dz (B,) [m]; NaN dz leaves a pose. world_to_camera (3, 4) or (B, 3, 4)."""
    out = np.array(poses, np.float64)
    E = np.broadcast_to(world_to_camera, (len(out), 3, 4))
    for b in np.flatnonzero(np.isfinite(dz)):
        cam = -E[b][:, :3].T @ E[b][:, 3]
        z = float(E[b][2, :3] @ out[b, :3] + E[b][2, 3])
        out[b, :3] = cam + (out[b, :3] - cam) * (1.0 - dz[b] / max(z, 1e-6))
    return out


def _project(points_w: np.ndarray, K: np.ndarray, E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (..., 2) and camera depth (...,) of world points (..., 3)."""
    pc = points_w @ E[:, :3].T + E[:, 3]
    z = pc[..., 2]
    zs = np.where(z > 1e-6, z, 1e-6)
    return np.stack([K[0] * pc[..., 0] / zs + K[2], K[1] * pc[..., 1] / zs + K[3]], -1), z


@dataclass
class _Crop:
    """One frame's observation resampled to the tracker's square crop (``ObjectTracker._crop``):
    intrinsics (4,) of the crop, mask (S, S) bool, inside (S, S) bool (pixels in the image),
    occluder (S, S) float32 depth [m] (inf = nothing in front, 0 = a bool occluder) or None,
    depth (S, S) [m] or None."""

    intrinsics: np.ndarray
    mask: np.ndarray
    inside: np.ndarray
    occluder: np.ndarray | None
    depth: np.ndarray | None
    _device: tuple | None = None

    def on_device(self, device) -> tuple:
        """(mask, inside, occluder depth) as Warp arrays on ``device``, uploaded once per crop."""
        if self._device is None:
            import warp as wp

            S = self.mask.shape
            occ = np.full(S, np.inf, np.float32) if self.occluder is None else self.occluder
            self._device = tuple(wp.array(np.ascontiguousarray(a), device=device) for a in
                                 (self.mask.astype(np.uint8), self.inside.astype(np.uint8), occ.astype(np.float32)))
        return self._device


# --- the tracker ------------------------------------------------------------------------------


class ObjectTracker:
    """Render-and-compare tracker of one rigid mesh over one clip; feed frames in order with
    :meth:`update`, then :meth:`finish`. device: Warp device of the renderer (None = default)."""

    def __init__(self, mesh: ObjectMesh, config: TrackerConfig | None = None, device=None):
        from hahoi_batch.geometry.render import RenderMesh, Scene

        self.config = config or TrackerConfig()
        self.mesh = mesh
        v = np.asarray(mesh.vertices, np.float32)
        self.scene = Scene([RenderMesh(vertices=v, faces=np.asarray(mesh.faces, np.int32), instance_id=1)], device=device)
        self.overlap_on_device = self.scene.device.is_cuda  # IoU counts by kernel (GPU) or numpy (CPU: faster there)
        lo, hi = v.min(0), v.max(0)
        self.corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], np.float64)
        step = max(1, len(v) // 400)
        self.floor_points = v[::step].astype(np.float64)  # vertices tested against the floor
        from hahoi_batch.geometry.metrics import sample_surface

        self.surface = np.asarray(sample_surface(v, np.asarray(mesh.faces), 128, seed=0), np.float64)
        self.body: np.ndarray | None = None  # (N, 3) world body points of the current frame (``set_body``)
        self._sdf = None  # the object's signed distance grid, built when a body is first given
        self.hands: np.ndarray | None = None  # (N, 3) world hand points of the current frame
        self.hand_groups: list[np.ndarray | None] = []  # per hand (n, 3) world points, None = unknown
        self._grasp: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # hand -> (anchor: object-frame centroid (3,), image centroid (2,))
        self._local: dict[int, np.ndarray] = {}  # hand -> its centroid in the object frame at the last tracked pose
        self._mask_centre: np.ndarray | None = None  # (2,) the last tracked frame's mask centroid [px]
        self._held: list[tuple[int, np.ndarray, np.ndarray]] = []  # this frame's grasps: (hand, world centroid, anchor)
        self.radius = float(np.linalg.norm(hi - lo) / 2)
        self.rng = np.random.default_rng(self.config.seed)
        self.machine = ModeMachine(self.config)
        self.frames: list[FrameResult] = []
        self._rendered = 0

    def set_hands(self, hands: np.ndarray | None) -> None:
        """Hand points of the current frame for the support prior: (N, 3) world [m], or (2, 21, 3)
        MediaPipe hands (the ``SUPPORT_HAND_POINTS`` are kept); None = no prior. NaN rows dropped."""
        groups: list[np.ndarray | None] = []
        if hands is not None:
            hands = np.asarray(hands, np.float64)
            if hands.shape[-2:] == (21, 3):
                hands = hands[..., SUPPORT_HAND_POINTS, :]
            groups = [g if np.isfinite(g).all() else None for g in hands.reshape(-1, *hands.shape[-2:])]
            hands = hands.reshape(-1, 3)
            hands = hands[np.isfinite(hands).all(1)]
        self.hands, self.hand_groups = hands, groups

    def set_body(self, points: np.ndarray | None) -> None:
        """Body points of the current frame that the object must not enclose: (N, 3) world [m]
        (the object stage gives the fitted torso, head and upper arms: the parts that hold, sit on
        or push an object are left out), or None."""
        self.body = None if points is None else np.asarray(points, np.float64).reshape(-1, 3)
        if self.body is not None and self._sdf is None and self.config.body_penalty > 0:
            from hahoi_batch.geometry.sdf_grid import SDFGrid

            v = np.asarray(self.mesh.vertices, np.float64)
            self._sdf = SDFGrid.from_mesh(v, np.asarray(self.mesh.faces), max_cells=32)
            self._reach = float(np.linalg.norm(v, axis=1).max())  # no point farther from the origin is inside

    def _body_depth(self, poses: np.ndarray, R: np.ndarray) -> np.ndarray:
        """(B,) how deep [m] the deepest body point lies inside the object at each pose (0 outside)."""
        local = (self.body[None] - poses[:, None, :3]) @ R  # (B, N, 3) object frame
        # points beyond the object's radius cannot be inside: query only the others
        near = np.linalg.norm(local, axis=-1) < self._reach
        depth = np.zeros(len(poses))
        if near.any():
            d = np.zeros(near.shape)
            d[near] = self._sdf.query_reference(local[near])
            depth = np.maximum(0.0, -d.min(1))
        return depth

    # --- observation of one frame ---

    def _crop(self, mask, K, E, poses, occluder, depth):
        """Square crop (x0, y0, side) around the observed mask and the projected poses, and the
        observation resampled to it: intrinsics (4,), mask (S, S), inside (S, S) bool, occluder depth
        (S, S) [m] (inf = none; 0 = a bool occluder, in front of everything) or None, depth or None."""
        import cv2

        H, W = mask.shape
        uv, _ = _project(_world_points(poses, self.corners).reshape(-1, 3), K, E)
        xs, ys = [uv[:, 0]], [uv[:, 1]]
        if mask.any():
            rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
            xs.append(np.array([cols[0], cols[-1] + 1.0]))
            ys.append(np.array([rows[0], rows[-1] + 1.0]))
        x = np.clip(np.concatenate(xs), -W, 2 * W)
        y = np.clip(np.concatenate(ys), -H, 2 * H)
        side = max(x.max() - x.min(), y.max() - y.min()) * 1.25 + 8.0
        x0, y0 = (x.max() + x.min() - side) / 2, (y.max() + y.min() - side) / 2
        c = self.config
        S = int(np.clip(8 * np.ceil(side / 8), min(c.render_min, c.render_size), c.render_size))
        k = S / side
        A = np.array([[k, 0, -x0 * k], [0, k, -y0 * k]], np.float64)
        m = cv2.warpAffine(mask.astype(np.float32), A, (S, S), flags=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR) > 0.5
        inside = cv2.warpAffine(np.ones((H, W), np.float32), A, (S, S), flags=cv2.INTER_LINEAR, borderValue=0) > 0.5
        occ = None  # (S, S) occluder depth [m]; inf = in front of everything (bool occluder)
        if occluder is not None:
            o = np.asarray(occluder)
            if o.dtype == bool:
                hit = cv2.warpAffine(o.astype(np.float32), A, (S, S), flags=cv2.INTER_LINEAR) > 0.5
                occ = np.where(hit, np.float32(0.0), np.float32(np.inf))
            else:
                occ = cv2.warpAffine(o.astype(np.float32), A, (S, S), flags=cv2.INTER_NEAREST)
                occ = np.where(occ > 0, occ, np.float32(np.inf))
            occ[m] = np.inf  # where the object is seen, nothing hides it
        d = None
        if depth is not None:
            d = cv2.warpAffine(np.asarray(depth, np.float32), A, (S, S), flags=cv2.INTER_NEAREST)
        Kc = np.array([K[0] * k, K[1] * k, (K[2] - x0) * k, (K[3] - y0) * k], np.float32)
        return _Crop(Kc, m, inside, occ, d)

    def _score(self, poses, K, E, obs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(health (B,), iou (B,), selection score (B,)) of pose hypotheses (B, 7)."""
        from hahoi_batch.geometry.render import render_silhouettes, silhouette_overlap

        Kc, m, inside, occ, d = obs.intrinsics, obs.mask, obs.inside, obs.occluder, obs.depth
        S = m.shape[0]
        c = self.config
        with_depth = d is not None and c.a_depth > 0
        # on a GPU without a depth cue only the pixel counts leave the device; on the CPU numpy's
        # reductions beat Warp's single-threaded CPU kernel
        on_host = with_depth or not self.overlap_on_device
        r = render_silhouettes(self.scene, Kc, E.astype(np.float32), S, S, poses.astype(np.float32), to_numpy=on_host)
        self._rendered += len(poses)
        if on_host:
            sil = r["silhouette"] & inside
            if occ is not None:  # hidden: rendered behind the occluder (and not seen)
                sil = sil & ~(r["depth"] >= occ)
            mv = m & inside
            counts = np.stack([(sil & mv).reshape(len(poses), -1).sum(1), (sil | mv).reshape(len(poses), -1).sum(1)], 1)
        else:
            counts = silhouette_overlap(r, 1, *obs.on_device(self.scene.device))
        iou = counts[:, 0] / np.maximum(counts[:, 1], 1)
        h = iou.copy()
        if with_depth:
            hd = np.zeros(len(poses))
            for b in range(len(poses)):
                both = sil[b] & mv & (d > 0)
                if both.any():
                    dz = float(np.median(r["depth"][b][both] - d[both]))
                    hd[b] = np.exp(-0.5 * (dz / c.depth_sigma) ** 2)
            h = (c.a_depth * hd + c.a_mask * iou) / max(c.a_depth + c.a_mask, 1e-12)
        return h, iou, h - self._physics_cost(poses)

    def _physics_cost(self, poses: np.ndarray) -> np.ndarray:
        """(B,) score lost to the floor and support terms (module docstring)."""
        c = self.config
        R = rot.to_matrix(poses[:, 3:])  # (B, 3, 3) world_from_object
        low = _lowest_z(R, poses[:, 2], self.floor_points)
        cost = c.floor_penalty * 100.0 * np.maximum(0.0, -low)
        if self.hands is not None and len(self.hands) and c.support_penalty > 0:
            local = (self.hands[None] - poses[:, None, :3]) @ R  # hand points in each hypothesis's object frame
            gap_hand = np.sqrt(_nearest_sq(local.reshape(-1, 3), self.surface).reshape(len(poses), -1).min(1))
            gap = np.minimum(np.abs(low), gap_hand)
            cost = cost + c.support_penalty * 100.0 * np.maximum(0.0, gap - c.support_tolerance)
        if self._sdf is not None and self.body is not None and len(self.body):  # the grid exists only with the term on
            cost = cost + c.body_penalty * 100.0 * np.maximum(0.0, self._body_depth(poses, R) - c.body_tolerance)
        if self._held and c.grasp_penalty > 0:
            for _, centre, anchor in self._held:
                slide = np.linalg.norm(((centre[None] - poses[:, :3])[:, None] @ R)[:, 0] - anchor, axis=1)
                cost = cost + c.grasp_penalty * 100.0 * np.maximum(0.0, slide - c.grasp_tolerance)
        return cost

    # --- the grasp prior ---

    def _hand_centre_px(self, centre: np.ndarray, K, E) -> np.ndarray:
        return _project(centre[None], K, E)[0][0]

    def _start_grasps(self, pixels, K, E, prev: np.ndarray) -> list[np.ndarray]:
        """Set this frame's grasps (``_held``): the hands that grasped at the last tracked pose and
        still move with the object in the image (their centroid's image motion within a tenth of
        the mask's size, at least 3 px, of the mask centroid's). -> the poses (7,) of ``prev``
        carried along by each of them (translation only). pixels: the mask's (xs, ys)."""
        self._held = []
        if not self._grasp or self._mask_centre is None or not self.config.grasp_penalty:
            return []
        xs, ys = pixels
        centre = np.array([xs.mean(), ys.mean()])
        tol = max(3.0, 0.1 * max(np.ptp(xs), np.ptp(ys)))
        moved = centre - self._mask_centre
        carried = []
        Rp = rot.to_matrix(prev[3:])
        for i, (anchor, px_before) in self._grasp.items():
            g = self.hand_groups[i] if i < len(self.hand_groups) else None
            if g is None or np.linalg.norm(self._hand_centre_px(g.mean(0), K, E) - px_before - moved) > tol:
                continue
            self._held.append((i, g.mean(0), anchor))
            p = prev.copy()
            p[:3] = g.mean(0) - Rp @ anchor
            carried.append(p)
        return carried

    def _end_grasps(self, pixels, K, E, pose: np.ndarray | None) -> None:
        """After a frame: which hands grasp the object at its accepted ``pose`` (None: the frame
        was not tracked, so nothing carries over). A hand held this frame keeps its anchor (its
        centroid in the object's frame when the grasp began: re-anchoring every frame would let
        the object slide by up to the tolerance per frame). A new grasp begins where a hand is
        within ``grasp_engage`` of the surface and its centroid kept its place in the object's
        frame since the last frame (within half the tolerance): a hand still closing in is not
        yet holding. pixels: the mask's (xs, ys)."""
        held = {i for i, _, _ in self._held}
        self._held = []
        grasp, self._grasp = self._grasp, {}
        last, self._local = self._local, {}
        xs, ys = pixels
        if pose is None or not len(xs):
            self._mask_centre = None
            return
        self._mask_centre = np.array([xs.mean(), ys.mean()])
        R = rot.to_matrix(pose[3:])
        c = self.config
        for i, g in enumerate(self.hand_groups):
            if g is None:
                continue
            centre = (g.mean(0) - pose[:3]) @ R  # R^T (p - t): the centroid in the object frame
            self._local[i] = centre
            px = self._hand_centre_px(g.mean(0), K, E)
            if i in held and i in grasp:
                self._grasp[i] = (grasp[i][0], px)
            elif i in last and np.linalg.norm(centre - last[i]) <= c.grasp_tolerance / 2:
                local = (g - pose[:3]) @ R
                if np.sqrt(_nearest_sq(local, self.surface).min()) <= c.grasp_engage:
                    self._grasp[i] = (centre, px)

    def _refine(self, pose, K, E, obs, rounds: int, extra=(), anchor: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
        """Local search from ``pose`` (and ``extra`` candidate poses); -> (best pose, h, iou).
        Each round samples around the ``elites`` best poses so far (a small cross-entropy search);
        ``anchor`` (7,): the predicted pose, departures from which cost ``motion_penalty``."""
        c = self.config
        cand = np.vstack([pose[None], *[p[None] for p in extra]])
        h, iou, score = self._score(cand, K, E, obs)
        score = score - self._motion_cost(cand, anchor)
        pool = [(score[i], h[i], iou[i], cand[i]) for i in range(len(cand))]
        cam = -E[:, :3].T @ E[:, 3]
        st, sr = c.sigma_trans, np.deg2rad(c.sigma_rot_deg)
        for _ in range(rounds):
            pool.sort(key=lambda e: -e[0])
            pool = pool[: c.elites]
            per = max(1, c.hypotheses // len(pool))
            centres = np.stack([e[3] for e in pool])
            rays = centres[:, :3] - cam
            rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-9)
            hyp = _perturb(centres, per, st, sr, rays, self.rng)
            h, iou, score = self._score(hyp, K, E, obs)
            score = score - self._motion_cost(hyp, anchor)
            pool += [(score[i], h[i], iou[i], hyp[i]) for i in range(len(hyp))]
            st, sr = st * c.shrink, sr * c.shrink
        s_best, h_best, iou_best, best = max(pool, key=lambda e: e[0])
        return best, float(h_best), float(iou_best)

    def refine(self, pose, mask, intrinsics, world_to_camera, occluder=None, depth=None,
               rounds: int | None = None, extra: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
        """Local render-and-compare search from ``pose`` (7,) on one frame -> (pose (7,), h, iou);
        the arguments are ``update``'s. The selection also weighs the floor and support terms
        (``set_hands``), not the motion prior. rounds: default ``config.rounds``; extra (k, 7):
        more starting poses, scored with ``pose`` before the first round (with a depth map, each
        first moved along its ray to meet it, as ``register`` does)."""
        K = np.asarray(intrinsics, np.float64)
        E = np.asarray(world_to_camera, np.float64)
        pose = np.asarray(pose, np.float64)
        extra = () if extra is None else np.asarray(extra, np.float64).reshape(-1, 7)
        obs = self._crop(np.asarray(mask, bool), K, E, pose[None], occluder, depth)
        if len(extra) and obs.depth is not None and self.config.a_depth > 0:
            extra = self._depth_matched(extra, K, E, obs)
        return self._refine(pose, K, E, obs, self.config.rounds if rounds is None else rounds, extra=extra)

    def support_cost(self, poses: np.ndarray) -> np.ndarray:
        """(B,) score lost by poses (B, 7) to the floor and support terms (the hands of
        ``set_hands``): the metric part of the objective."""
        return self._physics_cost(np.asarray(poses, np.float64).reshape(-1, 7))

    def _motion_cost(self, poses: np.ndarray, anchor: np.ndarray | None) -> np.ndarray:
        """(B,) score lost per degree of rotation and per centimetre away from the predicted pose:
        among poses the silhouette cannot tell apart, the one that moved least wins."""
        c = self.config
        if anchor is None or c.motion_penalty == 0:
            return np.zeros(len(poses))
        deg = np.rad2deg(rot.angle_between(poses[:, 3:], np.broadcast_to(anchor[3:], (len(poses), 4))))
        cm = 100.0 * np.linalg.norm(poses[:, :3] - anchor[:3], axis=1)
        return c.motion_penalty * (deg + cm)

    def register(self, mask, K, E, occluder=None, depth=None, depth_hint: float | None = None,
                 prior: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
        """Global pose search on one frame -> (pose (7,), h, iou). Rotations: ``rotation_grid``
        (plus the prior's); placements along the ray through the mask's centroid at the depth
        that matches the silhouette's size and, where it lies in front of the camera, at the
        depth that rests the object on the floor. The best ``register_keep`` are refined."""
        c = self.config
        K = np.asarray(K, np.float64)
        E = np.asarray(E, np.float64)
        ys, xs = np.nonzero(mask)
        if len(xs) < c.min_mask_px:
            raise ValueError(f"cannot register on a mask of {len(xs)} px (< min_mask_px {c.min_mask_px})")
        Rc, tc = E[:, :3], E[:, 3]
        cam = -Rc.T @ tc
        ray = Rc.T @ np.array([(xs.mean() + 0.5 - K[2]) / K[0], (ys.mean() + 0.5 - K[3]) / K[1], 1.0])
        ray /= np.linalg.norm(ray)
        quats = rotation_grid(c.register_yaws)
        if prior is not None:
            quats = np.vstack([quats, prior[3:][None]])
        d0 = float(depth_hint) if depth_hint else (float(np.linalg.norm(prior[:3] - cam)) if prior is not None else 2.0)
        n = len(quats)
        poses = np.zeros((n, 7))
        poses[:, :3] = cam + d0 * ray
        poses[:, 3:] = quats
        # size: full-frame silhouette areas at depth d0 -> the depth where the area matches the
        # mask, as seen (the object is in front of the person) and corrected for the share the
        # occluder may hide; and the person's own distance (held objects are near the hands)
        rendered = np.maximum(self._full_areas(poses, K, E, mask.shape), 1.0)
        share = self._occluded_share(mask, occluder)
        cand = []
        for area in {len(xs), len(xs) / max(1e-6, 1.0 - share)}:
            d_size = d0 * np.sqrt(rendered / area)
            cand.append(np.column_stack([cam + d_size[:, None] * ray, quats]))
        if depth_hint:
            cand.append(np.column_stack([np.broadcast_to(cam + float(depth_hint) * ray, (n, 3)), quats]))
        # floor: lowest point at z = 0 (the centre's height above its lowest point, per rotation)
        low = _lowest_z(rot.to_matrix(quats), np.zeros(n), self.floor_points)
        if abs(ray[2]) > 1e-6:
            d_floor = (-low - cam[2]) / ray[2]
            ok = d_floor > 0.1
            cand.append(np.column_stack([cam + d_floor[ok, None] * ray, quats[ok]]))
        if prior is not None:
            cand.append(np.asarray(prior, np.float64)[None])
        cand = np.vstack(cand)
        # coarse: every candidate in one crop around the mask; fine: each of the best in a crop
        # around the mask and itself (a wide crop would blur the comparison)
        obs = self._crop(mask, K, E, cand[:0], occluder, depth)
        h, iou, score = self._score(cand, K, E, obs)
        # ranked on the mask alone: the coarse placements along the ray are guesses, and depth
        # agreement at a guessed distance says little about the rotation (refinement weighs it)
        score = score - h + iou
        top = list(np.argsort(score)[::-1][: c.register_keep])
        if prior is not None and len(cand) - 1 not in top:
            top.append(len(cand) - 1)  # the prior is always refined: the object may not have moved far
        if obs.depth is not None and c.a_depth > 0:  # then start each where its depth meets the map's
            cand[top] = self._depth_matched(cand[top], K, E, obs)
        best = (None, -np.inf, 0.0, -np.inf)
        for i in top:
            fine = self._crop(mask, K, E, cand[i][None], occluder, depth)
            p, hh, ii = self._refine(cand[i], K, E, fine, c.rounds + c.degraded_rounds)
            s = hh - float(self._physics_cost(p[None])[0])
            if s > best[3]:
                best = (p, hh, ii, s)
        return best[0], best[1], best[2]

    def _depth_matched(self, poses, K, E, obs: _Crop) -> np.ndarray:
        """Poses (B, 7) moved along their viewing rays by the median depth difference between
        their rendering and the observed depth map where both cover (unchanged where none do)."""
        from hahoi_batch.geometry.render import render_silhouettes

        S = obs.mask.shape[0]
        r = render_silhouettes(self.scene, obs.intrinsics, E.astype(np.float32), S, S, poses.astype(np.float32))
        self._rendered += len(poses)
        return shifted_along_rays(poses, depth_gaps(r["depth"], r["silhouette"], obs.mask & obs.inside, obs.depth, 10), E)

    def _occluded_share(self, mask, occluder) -> float:
        """Share of the mask's bounding box, grown by a quarter, that the occluder covers: a rough
        correction of the visible area for hidden parts."""
        if occluder is None:
            return 0.0
        rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
        gy, gx = (rows[-1] - rows[0]) // 4 + 2, (cols[-1] - cols[0]) // 4 + 2  # the box grown by a quarter
        box = np.asarray(occluder)[max(rows[0] - gy, 0):rows[-1] + gy + 1, max(cols[0] - gx, 0):cols[-1] + gx + 1] > 0
        return float(min(box.mean(), 0.8))

    def _full_areas(self, poses, K, E, shape) -> np.ndarray:
        """Silhouette areas [px of the full frame] of poses (B, 7), rendered at reduced size."""
        from hahoi_batch.geometry.render import render_silhouettes

        H, W = shape
        k = min(1.0, 160.0 / max(H, W))
        w, h = max(int(W * k), 1), max(int(H * k), 1)
        Kc = np.array([K[0] * k, K[1] * k, K[2] * k, K[3] * k], np.float32)
        r = render_silhouettes(self.scene, Kc, E.astype(np.float32), w, h, poses.astype(np.float32))
        self._rendered += len(poses)
        return r["silhouette"].reshape(len(poses), -1).sum(1) / (k * k)

    # --- per frame ---

    def update(self, mask: np.ndarray, intrinsics, world_to_camera, occluder: np.ndarray | None = None,
               depth: np.ndarray | None = None, depth_hint: float | None = None,
               init_pose: np.ndarray | None = None, hands: np.ndarray | None = None,
               body: np.ndarray | None = None) -> FrameResult:
        """Track one frame. mask (H, W) bool observed object pixels; intrinsics (4,) fx, fy, cx,
        cy [px]; world_to_camera (3, 4); occluder (H, W) bool or None; depth (H, W) [m] (0 =
        unknown) or None; depth_hint: rough camera distance [m] for a global search (e.g. the
        person's); init_pose (7,): use instead of searching when nothing is tracked yet; hands:
        (N, 3) world points of the hands [m] or (2, 21, 3) MediaPipe hands (support prior), or None;
        body: (N, 3) world body points the object must not enclose (``set_body``), or None."""
        c = self.config
        self.set_hands(hands)
        self.set_body(body)
        mask = np.asarray(mask, bool)
        K = np.asarray(intrinsics, np.float64)
        E = np.asarray(world_to_camera, np.float64)
        before = self._rendered
        ys, xs = np.nonzero(mask)  # once per frame: the grasp prior's mask centroid and size
        pixels = (xs, ys)
        observed = len(xs) >= c.min_mask_px
        last = next((f for f in reversed(self.frames) if not f.frozen), None)
        if last is None and init_pose is None:
            if not observed:  # nothing to start from yet: an empty frame, filled in at the end
                res = FrameResult(np.array([0, 0, 0, 0, 0, 0, 1.0]), 0.0, DEGRADED, True, 0.0, 0)
                self.frames.append(res)
                return res
            self._held = []
            pose, h, iou = self.register(mask, K, E, occluder, depth, depth_hint)
            self.machine.reregistrations += 1
            self.machine.cooldown_left = c.cooldown_frames
            mode, frozen = REREGISTER, h <= c.reregister_at
        else:
            prev = last.pose if last is not None else np.asarray(init_pose, np.float64)
            if not observed:
                mode, h, frozen = self.machine.step(0.0, lambda: 0.0, lambda: 0.0, observed=False)
                res = FrameResult(prev.copy(), 0.0, mode, True, 0.0, 0)
                self.frames.append(res)
                self._end_grasps(pixels, K, E, None)
                return res
            carried = self._start_grasps(pixels, K, E, prev)  # the last pose moved by each grasping hand
            pred = None
            good = [f for f in self.frames[-2:] if not f.frozen]
            if len(good) == 2 and len(self.frames) >= 2 and not self.frames[-1].frozen and not self.frames[-2].frozen:
                a, b = good[0].pose, good[1].pose  # constant-velocity prediction
                pred = b.copy()
                pred[:3] = 2 * b[:3] - a[:3]
                pred[3:] = rot.normalize(rot.multiply(rot.multiply(b[3:], rot.conjugate(a[3:])), b[3:]))
            extra = ([] if pred is None else [pred]) + carried
            obs = self._crop(mask, K, E, np.vstack([prev[None], *[e[None] for e in extra]]), occluder, depth)
            anchor = prev if pred is None else pred
            pose, h, iou = self._refine(prev, K, E, obs, c.rounds, extra, anchor=anchor)
            reacquired = False
            if self.frames and self.frames[-1].frozen and self.machine.cooldown_left == 0:
                # the object is back after a frozen stretch: it may have moved anywhere meanwhile,
                # so search globally too, whatever the local fit's health
                p2, h2, i2 = self.register(mask, K, E, occluder, depth, depth_hint, prior=prev)
                self.machine.reregistrations += 1
                self.machine.cooldown_left = c.cooldown_frames
                if h2 > h:
                    pose, h, iou, reacquired = p2, h2, i2, True
            state = {"pose": pose, "iou": iou}

            def refine_more():
                p, hh, ii = self._refine(state["pose"], K, E, obs, c.degraded_rounds, anchor=anchor)
                state.update(pose=p, iou=ii)
                return hh

            def reregister():
                p, hh, ii = self.register(mask, K, E, occluder, depth, depth_hint, prior=prev)
                if hh < h:  # keep the better of the two
                    return h
                state.update(pose=p, iou=ii)
                return hh

            mode, h, frozen = self.machine.step(h, refine_more, reregister)
            pose, iou = state["pose"], state["iou"]
            if reacquired and mode == HEALTHY:
                mode = REREGISTER
            if frozen:
                pose = prev.copy()
        res = FrameResult(np.asarray(pose, np.float64), float(h), mode, bool(frozen), float(iou), self._rendered - before)
        self.frames.append(res)
        self._end_grasps(pixels, K, E, None if frozen else res.pose)
        return res

    def finish(self) -> TrackResult:
        """The clip: frozen stretches interpolated (``config.interpolate``) and marked."""
        if not self.frames:
            raise ValueError("no frames were tracked")
        poses = np.stack([f.pose for f in self.frames])
        frozen = np.array([f.frozen for f in self.frames])
        mode = np.array([f.mode for f in self.frames], np.int8)
        if frozen.all():
            raise ValueError("the object was never tracked with confidence (every frame frozen)")
        if self.config.interpolate:
            poses = interpolate_frozen(poses, frozen)
            mode[frozen] = INTERPOLATED
        else:  # hold the first confident pose before it (the frames before it have no pose at all)
            first = int(np.flatnonzero(~frozen)[0])
            poses[:first] = poses[first]
        return TrackResult(
            poses=poses, health=np.array([f.health for f in self.frames]), mode=mode,
            iou=np.array([f.iou for f in self.frames]), reregistrations=self.machine.reregistrations,
            rendered=self._rendered, frames=self.frames,
        )


def track(mesh: ObjectMesh, masks: np.ndarray, intrinsics: np.ndarray, world_to_camera: np.ndarray,
          occluders: np.ndarray | None = None, depth: np.ndarray | None = None,
          config: TrackerConfig | None = None, depth_hint: np.ndarray | None = None,
          hands: np.ndarray | None = None, device=None, log=None) -> TrackResult:
    """Track a whole clip held in memory: masks (T, H, W), intrinsics (T, 4), world_to_camera
    (T, 3, 4), occluders (T, H, W) or None, depth (T, H, W) or None, depth_hint (T,) or None,
    hands (T, N, 3) world hand points or None."""
    tracker = ObjectTracker(mesh, config, device=device)
    for t in range(len(masks)):
        tracker.update(masks[t], intrinsics[t], world_to_camera[t],
                       None if occluders is None else occluders[t], None if depth is None else depth[t],
                       None if depth_hint is None else float(depth_hint[t]),
                       hands=None if hands is None else hands[t])
        if log and (t + 1) % 50 == 0:
            log(f"tracked {t + 1}/{len(masks)} frames")
    return tracker.finish()
