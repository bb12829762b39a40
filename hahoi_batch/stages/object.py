"""Object stage: object-follow reconstruction relative to the human anchor. Video + ``HumanResult``
-> canonical metric mesh + 6-DoF pose per frame in the human's world frame, with health and mode
per frame, and the coarse interaction trajectory tau0 (``assemble_kinematic``).

Steps (``reconstruct_object``):

1. **mesh** (``canonical_mesh``): the sidecar's ``object.template`` (metric with
   ``object.template_unit``), else ``precomputed.object_mesh`` (image-to-3D output: unknown scale),
   else a primitive (``object.category`` when it is one of box / cylinder / chair / table, else a
   box) whose dimensions are fitted to clean frames (``fit_primitive``).
2. **occluder**: the fitted body rendered per frame (its depth, ``config.occluder_max_side``): the
   object is hidden where the body is in front of it. Hands: the fitted body's hand keypoints.
3. **masks**: ``precomputed.masks`` (PNG folder, COCO RLE, npz), else the embedded segmenter
   (``perception.object_masks``: prompt box/point from the sidecar, else the region next to a hand
   that moves with it; propagated by GrabCut), streamed forwards; the frames before the object is
   found are buffered (at most ``max_buffered_frames`` and ``max_buffered_mb``) and segmented
   backwards from there. Masks are held as a ``MaskStack`` (each frame's box, bit-packed and
   deflated) and the occluder as cropped, deflated depth: neither grows by W x H per frame.
4. **depth**: ``precomputed.depth`` (MoGe-style relative maps) calibrated to the human anchor
   (``fitting.depth``), read and calibrated a frame at a time (``DepthMaps``: an .npy is
   memory-mapped, not loaded); by default none: the tracker's support prior (floor or hands) and the
   metric mesh's size place the object along the viewing ray.
5. **poses**: ``precomputed.object_poses`` (FoundationPose-style camera_from_object), scored with
   the tracker's health; else the health-gated render-and-compare tracker
   (``perception.object_tracker``).
6. **scale** when the mesh is not metric (``scale_mode``): with a depth map the paper's estimator
   (``perception.object_scale``: 13 scales, 8 reference frames, IoU x depth score, one
   re-registration); without one, the same scales and frames scored by the tracker's objective
   (the floor and hands are the metric cue, ``_estimate_scale``). A scale s* != 1 re-tracks.
7. **mask refinement** (segmenter masks only, ``mask_refine_rounds``): each mask is cut to the
   tracked object's silhouette grown by a margin (``refine_masks``), and the clip is tracked again
   when masks changed: a segmenter that crept into a shadow or the body cannot drag a rigid mesh
   all the way with it.

QC (``ObjectResult.qc``): mean health, share of frames re-registered / interpolated / with a
visible mask, deepest object point below the floor [m], the mesh and mask sources, s*, and the
median IoU of the tracked object's rendered silhouette against the masks (``rendered_mask_iou``,
over the visible frames that were tracked, not interpolated).
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.perception.mask_stack import MaskStack
from hahoi_batch.perception.object_mesh import PRIMITIVES, load_template, primitive_dims_from_extent, primitive_mesh
from hahoi_batch.perception.object_tracker import (
    HEALTHY, INTERPOLATED, REREGISTER, ObjectTracker, TrackResult, depth_gaps, interpolate_frozen, rotation_grid,
    shifted_along_rays,
)
from hahoi_batch.stages.base import Stage
from hahoi_batch.stages.object_config import ObjectConfig
from hahoi_batch.structures import ObjectMesh, ObjectTrack, Trajectory, TRACKER_MODES
from hahoi_batch.video import InputError

CONTACT_DISTANCE = 0.02
"""A body part touches the object when one of its (subsampled) vertices is this close [m]."""


class NoObjectError(InputError):
    """The object was (almost) never visible: nothing to reconstruct."""


@dataclass
class ObjectResult:
    """The object stage's output for one video of T frames.

    mesh: metric ``ObjectMesh`` (object frame at its centre of mass); track: world poses, health
    and tracker mode per frame; visible: (T,) a mask was observed; qc: QC figures; timings:
    seconds per step; sources: where the mesh, masks, depth and poses came from.
    """

    mesh: ObjectMesh
    track: ObjectTrack
    visible: np.ndarray
    qc: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    sources: dict = field(default_factory=dict)
    masks: MaskStack | None = None
    """(T, H, W) observed masks (``np.asarray`` gives the bool array), only with
    ``reconstruct_object(..., keep_masks=True)``."""


# --- mesh ---------------------------------------------------------------------------------------


def canonical_mesh(sidecar: dict, config: ObjectConfig) -> tuple[ObjectMesh | None, dict]:
    """(mesh or None when a primitive must be fitted, info {source, metric, kind, ...})."""
    obj = sidecar.get("object", {}) or {}
    pre = sidecar.get("precomputed", {}) or {}
    category = obj.get("category", "object")
    if obj.get("template"):
        mesh, report = load_template(obj["template"], unit=obj.get("template_unit", "m"), category=category, mass=obj.get("mass"))
        return mesh, {"source": "template", "metric": "template_unit" in obj, **report}
    if pre.get("object_mesh"):
        mesh, report = load_template(pre["object_mesh"], unit="m", category=category, mass=obj.get("mass"))
        return mesh, {"source": "precomputed", "metric": False, **report}
    kind = config.primitive.kind
    if kind == "auto":
        kind = category if category in PRIMITIVES else "box"
    return None, {"source": "primitive", "metric": True, "kind": kind}


def fit_primitive(kind: str, masks, occluders, intrinsics, world_to_camera, hands, frames, config: ObjectConfig,
                  depth_hint, device=None, log=None) -> tuple[ObjectMesh, dict]:
    """A primitive's dimensions fitted to the masks of clean ``frames``: the initial guess from the
    first frame's mask size at the person's distance, then coordinate descent over per-dimension
    factors, each candidate scored by the median over frames of the best refined pose's score
    (IoU minus the floor/support terms). Poses are registered once, with the initial guess."""
    K, E = intrinsics, world_to_camera
    t0 = frames[0]
    ys, xs = np.nonzero(masks[t0])
    d = float(depth_hint[t0])
    ex = (xs.max() - xs.min() + 1) * d / K[t0][0]
    ez = (ys.max() - ys.min() + 1) * d / K[t0][1]
    dims = np.asarray(primitive_dims_from_extent(kind, (ex, ex, ez)), np.float64)
    tcfg = config.tracker.model_copy(update={"rounds": 2, "register_keep": 4})
    tracker = ObjectTracker(primitive_mesh(kind, dims), tcfg, device=device)
    poses = []
    for t in frames:
        tracker.set_hands(hands[t])
        poses.append(tracker.register(masks[t], K[t], E[t], occluders(t), None, float(depth_hint[t]))[0])

    def score(dims_try) -> float:
        tr = ObjectTracker(primitive_mesh(kind, dims_try), tcfg, device=device)
        vals = []
        for t, p in zip(frames, poses):
            tr.set_hands(hands[t])
            occ = occluders(t)
            obs = tr._crop(masks[t], K[t], E[t], p[None], occ, None)
            best, h, _ = tr._refine(p, K[t], E[t], obs, 2)
            vals.append(h - float(tr._physics_cost(best[None])[0]))
        return float(np.median(vals))

    best = score(dims)
    tried = 1
    for _ in range(config.primitive.sweeps):
        for i in range(len(dims)):
            for f in config.primitive.factors:
                if f == 1.0:
                    continue
                cand = dims.copy()
                cand[i] *= f
                s = score(cand)
                tried += 1
                if s > best:
                    best, dims = s, cand
    if log:
        log(f"primitive {kind}: dims {np.round(dims, 3).tolist()} m (score {best:.3f}, {tried} candidates)")
    return primitive_mesh(kind, dims), {"dims": dims.tolist(), "score": best, "candidates": tried}


# --- per-frame observations ---------------------------------------------------------------------


BODY_TERM_PARTS = ("torso", "head", "left_upper_arm", "right_upper_arm")
"""Body parts (``BodyModel.contact_parts``) whose vertices the tracker's body term keeps out of the object."""


class BodyOccluder:
    """The fitted body's depth per frame [m] (0 = no body), rendered at most ``max_side`` px and
    upsampled to the frame: where the body is in front of the object, the object is hidden."""

    def __init__(self, body_model, body, camera, max_side: int, device=None):
        from hahoi_batch.geometry.render import RenderMesh, Scene

        self.body_model, self.body, self.camera = body_model, body, camera
        self.k = min(1.0, max_side / max(camera.width, camera.height))
        self.size = (max(1, round(camera.width * self.k)), max(1, round(camera.height * self.k)))
        first = body_model.forward(body.shape, body.root_pos[:1], body.joint_rot[:1], with_vertices=True).vertices[0]
        self.scene = Scene([RenderMesh(vertices=first.astype(np.float32), faces=body_model.faces, instance_id=1)], device=device)
        # per rendered frame: the body's box in the reduced image and its depth there, deflated
        # (a 4K video's 320 px depths would hold 115 kB a frame as they are)
        self._small: list[tuple[tuple[int, int, int, int], bytes]] = []
        self._chunk, self._start = None, -1

    def vertices(self, t: int) -> np.ndarray:
        """(V, 3) world vertices [m] of the fitted body at frame t (posed 32 frames at a time)."""
        if self._chunk is None or not (self._start <= t < self._start + len(self._chunk)):
            b = self.body
            sl = slice(t, min(t + 32, len(b.root_pos)))
            self._chunk = self.body_model.forward(b.shape, b.root_pos[sl], b.joint_rot[sl], with_vertices=True).vertices
            self._start = t
        return self._chunk[t - self._start]

    def render(self, t: int) -> np.ndarray:
        """(h, w) float16 body depth of frame t at the reduced size (kept for :meth:`full`)."""
        from hahoi_batch.geometry.render import render_batch

        self.scene.update(0, vertices=self.vertices(t).astype(np.float32))
        K = self.camera.intrinsics[t] * np.float32(self.k)
        w, h = self.size
        d = render_batch(self.scene, K, self.camera.world_to_camera[t], w, h, shade=False)["depth"][0].astype(np.float16)
        rows, cols = np.flatnonzero(d.any(1)), np.flatnonzero(d.any(0))
        box = (rows[0], rows[-1] + 1, cols[0], cols[-1] + 1) if rows.size else (0, 0, 0, 0)
        self._small.append((box, zlib.compress(d[box[0]:box[1], box[2]:box[3]].tobytes(), 1)))
        return d

    def __len__(self) -> int:
        """Frames rendered so far."""
        return len(self._small)

    def small(self, t: int) -> np.ndarray:
        """(h, w) float16 body depth of frame t at the reduced size (0 = no body)."""
        (y0, y1, x0, x1), data = self._small[t]
        out = np.zeros(self.size[::-1], np.float16)
        out[y0:y1, x0:x1] = np.frombuffer(zlib.decompress(data), np.float16).reshape(y1 - y0, x1 - x0)
        return out

    def silhouettes(self) -> "_Silhouettes":
        """The body silhouettes of the rendered frames, indexable like a (T, H, W) bool array at
        the frame's size (each frame built when read: the primitive fit and the scale search gate
        reference frames on them)."""
        return _Silhouettes(self)

    def full(self, t: int) -> np.ndarray:
        """(H, W) float32 body depth of frame t at the frame's size."""
        import cv2

        return cv2.resize(self.small(t).astype(np.float32), (self.camera.width, self.camera.height), interpolation=cv2.INTER_NEAREST)


class _Silhouettes:
    """``BodyOccluder``'s silhouettes: ``sil[t]`` is frame t's (H, W) bool body silhouette."""

    def __init__(self, occluder: BodyOccluder):
        self.occluder = occluder

    def __len__(self) -> int:
        return len(self.occluder)

    def __getitem__(self, t: int) -> np.ndarray:
        return self.occluder.full(int(t)) > 0


def _hand_centres(hand_pos: np.ndarray, E: np.ndarray) -> np.ndarray:
    """(2, 3) camera coordinates [m] of the two hands' centres (mean of the 21 keypoints)."""
    return np.asarray(hand_pos, np.float64).mean(axis=1) @ E[:, :3].T + E[:, 3]


def _hand_pixels(hand_pos: np.ndarray, K: np.ndarray, E: np.ndarray) -> np.ndarray:
    """(2, 2) pixel positions of the two hands' centres [px]."""
    pc = _hand_centres(hand_pos, E)
    z = np.maximum(pc[:, 2], 1e-6)
    return np.stack([K[0] * pc[:, 0] / z + K[2], K[1] * pc[:, 1] / z + K[3]], -1)


def _camera_distance(pos: np.ndarray, E: np.ndarray) -> float:
    return float(np.linalg.norm(pos @ E[:, :3].T + E[:, 3]))


# --- the stage ----------------------------------------------------------------------------------


def reconstruct_object(video_path, human, body_model, sidecar: dict | None = None, config: ObjectConfig | None = None,
                       log=None, keep_masks: bool = False) -> ObjectResult:
    """Run the object stage on one video whose human stage gave ``human`` (``HumanResult``).

    sidecar: the sequence's sidecar (``stages.ingest.read_sidecar``: precomputed paths already
    resolved). Raises ``InputError`` for unusable inputs (bad precomputed files, templates) and
    ``NoObjectError`` when the object's mask is (almost) always empty."""
    from hahoi_batch.perception.object_masks import ObjectSegmenter
    from hahoi_batch.perception.precomputed_object import load_depth_maps, load_object_masks, load_object_poses
    from hahoi_batch.video import iter_frames

    config = config or ObjectConfig()
    sidecar = sidecar or {}
    pre = sidecar.get("precomputed", {}) or {}
    cam, body = human.camera, human.body
    T, W, H = len(human.times), cam.width, cam.height
    K = cam.intrinsics.astype(np.float64)
    E = cam.world_to_camera.astype(np.float64)
    timings: dict = {}
    sources: dict = {}
    depth_hint = np.array([_camera_distance(body.root_pos[t].astype(np.float64), E[t]) for t in range(T)])

    # 1-3: occluder and masks (one pass over the video)
    t0 = time.perf_counter()
    occluder = BodyOccluder(body_model, body, cam, config.occluder_max_side, device=config.device)
    if pre.get("masks"):
        masks = load_object_masks(pre["masks"], T, W, H)
        for t in range(T):
            occluder.render(t)
        sources["masks"] = "precomputed"
    else:
        prompt = sidecar.get("prompt")
        seg = ObjectSegmenter(config.masks, prompt=prompt, frames=T, static_camera=human.qc.get("camera_moving") is False)
        prompt_region = _prompt_region(prompt, W, H) if prompt else None
        masks = MaskStack(T, H, W)
        waiting: dict[int, np.ndarray] = {}  # frames before the object is found (prompt-less or a later prompt)
        # bounded memory: at most max_buffered_frames, and at most max_buffered_mb of them (4K: 24.9 MB a frame)
        keep = min(config.max_buffered_frames, int(config.max_buffered_mb * 2**20 // (3 * W * H)))
        n, last = 0, None
        for t, _, rgb in iter_frames(video_path):
            if t >= T:
                break
            occluder.render(t)
            hands_px = _hand_pixels(body.hand_pos[t], K[t], E[t])
            hint = last if last is not None and last.any() else (prompt_region if prompt and prompt["frame"] == t else None)
            never = _never_object(occluder, t, hint, body.hand_pos[t], E[t], config.occluder_front_m)
            if seg.start < 0 and hint is None:
                never = _visible_part(never, human.person_mask(t, W, H), config.masks.occluder_margin)
            last = seg.update(rgb, never, hands_px).mask  # the next frame's hint, without decoding it back
            masks[t] = last
            if seg.start < 0:
                waiting[t] = rgb
                if len(waiting) > keep:  # the oldest stay empty
                    waiting.pop(min(waiting))
            elif waiting:
                waiting[t] = rgb
                _segment_backwards(waiting, masks, seg.start, occluder, body, K, E, config)
                waiting = {}
            n += 1
        if n < T:
            raise InputError(f"{video_path}: decoded {n} frames, but the human stage has {T}")
        sources["masks"] = "segmenter"
    timings["masks_s"] = time.perf_counter() - t0
    visible = _visible(masks, config)
    if visible.mean() < config.min_visible_fraction:
        sidecar = Path(str(video_path)).with_suffix(".json").name
        raise NoObjectError(
            f"{video_path}: the object was found in {int(visible.sum())} of {T} frames (need {config.min_visible_fraction:.0%}). "
            f"Give its box on one frame where it is visible in the sidecar {sidecar}: "
            f'{{"prompt": {{"frame": {T // 2}, "box": [x0, y0, x1, y1]}}}} (pixels of the upright frame; or "point": [x, y]), '
            f"or per-frame masks as precomputed.masks; try a box first with "
            f"`hahoi-batch object {Path(str(video_path)).name} --prompt-box X0 Y0 X1 Y1 --prompt-frame {T // 2}`")

    # 4: depth
    depth = None
    if pre.get("depth"):
        from hahoi_batch.fitting.depth import calibrate_depth

        rel = load_depth_maps(pre["depth"], T, W, H)
        frames = np.linspace(0, T - 1, min(T, 8)).round().astype(int)
        body_d = np.stack([occluder.full(t) for t in frames])
        # the body's rendered depth is the ruler, except where the object hides the body
        cal = calibrate_depth(rel[frames], body_d, person_mask=~masks[frames])
        # calibrated a frame at a time when read: a whole (T, H, W) stack would not fit for a long 4K video
        depth = rel.mapped(cal.apply)
        sources["depth"] = f"precomputed ({cal.kind} scale {cal.scale:.4g} shift {cal.shift:.4g}, residual {cal.residual_m:.3f} m)"

    def occ(t):
        return occluder.full(t)

    # the body the object must not enclose: every 8th vertex of the torso, head and upper arms.
    # Hands and forearms hold objects; the pelvis, thighs, shins and feet sit on them, push them
    # and stand beside them, where a template's solid block (a chair's under its seat) is empty
    # in reality.
    parts = list(body_model.contact_parts)
    enclosing = [parts.index(p) for p in BODY_TERM_PARTS if p in parts]
    kept = np.flatnonzero(np.isin(np.asarray(body_model.part_of_vertex()), enclosing))[::8]

    def posed_body(t):
        return occluder.vertices(t)[kept]

    body_points = posed_body if config.tracker.body_penalty > 0 else None  # off: no second posing pass

    # 1 (continued): the mesh
    t0 = time.perf_counter()
    mesh, mesh_info = canonical_mesh(sidecar, config)
    sources["mesh"] = mesh_info["source"]
    hands = body.hand_pos.astype(np.float64)
    if mesh is None:
        ref = _clean_frames(masks, occluder, config.primitive.frames)
        mesh, fit_info = fit_primitive(mesh_info["kind"], masks, occ, K, E, hands, ref, config, depth_hint,
                                       device=config.device, log=log)
        mesh_info.update(fit_info)
    timings["mesh_s"] = time.perf_counter() - t0

    # 5: poses
    t0 = time.perf_counter()
    if pre.get("object_poses"):
        result = _score_precomputed(load_object_poses(pre["object_poses"], T), mesh, masks, occ, K, E, depth, config)
        sources["poses"] = "precomputed"
    else:
        result = _track(mesh, masks, occ, K, E, depth, hands, depth_hint, config, log, body_points)
        sources["poses"] = "tracker"
    timings["track_s"] = time.perf_counter() - t0

    # 6: scale
    scale = 1.0
    if config.scale_mode == "estimate" or (config.scale_mode == "auto" and not mesh_info["metric"]):
        t0 = time.perf_counter()
        for _ in range(config.scale.rounds):
            # the tracked poses carry the old scale's compromise (between silhouette and depth or
            # supports): another round from the re-tracked poses moves s* further
            s, reregistered = _estimate_scale(mesh, result, masks, occluder, occ, K, E, W, H, depth, hands, depth_hint, config, log)
            mesh_info["scale_reregistered"] = mesh_info.get("scale_reregistered", False) or reregistered
            if abs(s - 1.0) < 1e-3:
                break
            scale *= s
            mesh = _scaled(mesh, s)
            if sources["poses"] == "tracker":
                result = _track(mesh, masks, occ, K, E, depth, hands, depth_hint, config, log, body_points)
        timings["scale_s"] = time.perf_counter() - t0
    # 7: masks refined by the tracked object (the segmenter's, not precomputed ones)
    if config.mask_refine_rounds and sources["masks"] == "segmenter" and sources["poses"] == "tracker":
        t0 = time.perf_counter()
        for k in range(config.mask_refine_rounds):
            refined, changed = refine_masks(mesh, result, masks, K, E, W, H, config)
            if log:
                log(f"object: mask refinement {k + 1}: {int(changed.sum())} of {T} masks cut to the tracked silhouette")
            if not changed.any():
                break
            masks = refined
            result = _track(mesh, masks, occ, K, E, depth, hands, depth_hint, config, log, body_points)
        timings["refine_s"] = time.perf_counter() - t0
        visible = _visible(masks, config)
    timings["frames"] = T
    timings["track_fps"] = T / max(timings["track_s"], 1e-9)

    track = ObjectTrack(pos=result.poses[:, :3].astype(np.float32), quat=rot.normalize(result.poses[:, 3:]).astype(np.float32),
                        health=result.health.astype(np.float32), mode=result.mode.astype(np.int8))
    qc = object_qc(mesh, track, visible)
    tracked = visible & (result.mode != INTERPOLATED)
    # the tracked object's rendered silhouette against the masks it followed: how well one rigid
    # mesh explains the masks, where no ground truth exists (real footage)
    qc.update(scale=scale, mesh_source=sources["mesh"], masks_source=sources["masks"], reregistrations=result.reregistrations,
              rendered_mask_iou=float(np.median(result.iou[tracked])) if tracked.any() else None)
    sources["mesh_info"] = {k: v for k, v in mesh_info.items() if k != "source"}
    if "mass" in (sidecar.get("object") or {}):  # the sidecar's mass holds whatever the mesh's volume
        mesh.mass = float(sidecar["object"]["mass"])
    return ObjectResult(mesh=mesh, track=track, visible=visible, qc=qc, timings=timings, sources=sources,
                        masks=masks if keep_masks else None)


def _visible(masks: np.ndarray, config: ObjectConfig) -> np.ndarray:
    """(T,) bool: frames whose mask (T, H, W) is large enough to be an observation."""
    return MaskStack.of(masks).area >= config.tracker.min_mask_px


def refine_masks(mesh: ObjectMesh, result: TrackResult, masks, K: np.ndarray, E: np.ndarray, W: int, H: int,
                 config: ObjectConfig, chunk: int = 32) -> tuple[MaskStack, np.ndarray]:
    """Masks (T, H, W) (a ``MaskStack`` or bool array) cut to the tracked object's silhouette, as a
    new MaskStack, and (T,) bool: the masks that changed.

    The object alone is rendered at each tracked pose (its whole silhouette: the visible mask lies
    inside it) and grown by ``config.mask_refine_margin``. Only healthy and degraded frames cut:
    re-registered and interpolated poses are not trusted. A segmenter that crept into a shadow
    or the body grew a mask no rigid pose of the mesh explains; the tracker, fitting the whole
    mask, is pulled only part of the way, so its silhouette cuts most of the leak.
    K (T, 4), E (T, 3, 4) world_to_camera, ``result.poses`` (T, 7) world_from_object."""
    from hahoi_batch.geometry.render import RenderMesh, render_silhouettes
    from hahoi_batch.perception.object_masks import _dilate
    from hahoi_batch.perception.object_tracker import DEGRADED

    rm = RenderMesh(vertices=np.asarray(mesh.vertices, np.float32), faces=np.asarray(mesh.faces, np.int32))
    masks = MaskStack.of(masks)
    trusted = np.isin(result.mode, (HEALTHY, DEGRADED)) & (masks.area > 0)
    out = masks.copy()
    changed = np.zeros(len(masks), bool)
    idx = np.flatnonzero(trusted)
    for i in range(0, len(idx), chunk):
        ts = idx[i:i + chunk]
        sil = render_silhouettes(rm, K[ts].astype(np.float32), E[ts].astype(np.float32), W, H,
                                 result.poses[ts].astype(np.float32), device=config.device)["silhouette"]
        for s, t in zip(sil, ts):
            if not s.any():
                continue
            ys, xs = np.nonzero(s)
            m = masks[t]
            cut = m & _dilate(s, max(2.0, config.mask_refine_margin * max(np.ptp(ys), np.ptp(xs))))
            out[t] = cut
            # the cut lies inside the mask: IoU = |cut| / |mask|
            changed[t] = np.count_nonzero(cut) / max(int(masks.area[t]), 1) < config.mask_refine_changed
    return out, changed


def _prompt_region(prompt: dict, width: int, height: int) -> np.ndarray:
    """(H, W) bool: the prompt's box (or a small square around its point), where the object is
    in front of the body on the prompt's frame."""
    out = np.zeros((height, width), bool)
    if "box" in prompt:
        x0, y0, x1, y1 = (int(round(v)) for v in prompt["box"])
    else:
        x, y = prompt["point"]
        r = max(4, int(0.02 * max(width, height)))
        x0, y0, x1, y1 = int(x) - r, int(y) - r, int(x) + r + 1, int(y) + r + 1
    out[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)] = True
    return out


def _mask_occluder(body_depth: np.ndarray, previous: np.ndarray | None, hand_depth: np.ndarray | None = None,
                   front_m: float | None = None) -> np.ndarray:
    """The segmenter's "never object" pixels (H, W) bool: the fitted body's silhouette (its depth
    ``body_depth`` (H, W) [m] > 0), except around where the object was seen in the previous frame,
    or the prompt's region on its frame (grown by 15% of its size): a held object is in front of
    the body there, and the silhouette alone would erase it. With the hands' camera depths
    ``hand_depth`` (2,) [m] and ``front_m`` [m], only body pixels behind the nearer hand by more
    than ``front_m`` are released there: an arm across the object's front is in front of it, the
    torso behind."""
    import cv2

    body = body_depth > 0
    if previous is None or not previous.any():
        return body
    ys, xs = np.nonzero(previous)
    r = max(2, int(0.15 * max(ys.max() - ys.min(), xs.max() - xs.min())))
    grown = cv2.dilate(previous.view(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0
    if front_m is not None and hand_depth is not None and np.isfinite(hand_depth).any():
        grown &= body_depth > np.nanmin(hand_depth) + front_m
    return body & ~grown


def _visible_part(never: np.ndarray, person: np.ndarray | None, margin: float) -> np.ndarray:
    """Before the object is found, the fitted body's silhouette ``never`` (H, W) less what the
    detector saw of the person (``person``, grown by 2 x ``margin`` of the image diagonal): body
    pixels that look like no person are covered by something, such as a pushed chair or box in
    front of the legs, which the silhouette alone would hide from detection."""
    import cv2

    if person is None or not person.any():
        return never
    H, W = never.shape
    r = max(1, int(round(2 * margin * np.hypot(W, H))))
    grown = cv2.dilate(person.view(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))) > 0
    return never & grown


def _never_object(occluder: "BodyOccluder", t: int, previous, hand_pos, E, front_m: float | None) -> np.ndarray:
    """The segmenter's "never object" pixels of frame t (``_mask_occluder``); the hands' depths
    are only worked out when ``front_m`` asks for them."""
    depths = None if front_m is None else _hand_centres(hand_pos, E)[:, 2]
    return _mask_occluder(occluder.full(t), previous, depths, front_m)


def _segment_backwards(frames: dict, masks: MaskStack, start: int, occluder: "BodyOccluder", body, K, E,
                       config: ObjectConfig) -> None:
    """Fill the masks of the buffered frames before ``start`` (where the object was found) by
    tracking backwards from its mask there."""
    from hahoi_batch.perception.object_masks import ObjectSegmenter

    if not masks.area[start]:
        return
    back = ObjectSegmenter(config.masks, {"frame": 0, "mask": masks[start]}, start + 1)
    for t in range(start, -1, -1):
        if t not in frames:
            break
        nxt = masks[t + 1] if t + 1 < len(masks) else None
        never = _never_object(occluder, t, nxt, body.hand_pos[t], E[t], config.occluder_front_m)
        r = back.update(frames[t], never, _hand_pixels(body.hand_pos[t], K[t], E[t]))
        if t != start:
            masks[t] = r.mask


def _clean_frames(masks, occluder: BodyOccluder, n: int) -> np.ndarray:
    """Up to n frames for the primitive fit: the scale estimator's quality gates
    (``select_reference_frames``) with the body as the occluder."""
    from hahoi_batch.perception.config import ScaleConfig
    from hahoi_batch.perception.object_scale import select_reference_frames

    ref = select_reference_frames(masks, occluder.silhouettes(), ScaleConfig(reference_frames=n))
    if len(ref) == 0:  # nothing passes the gates: the largest masks
        ref = np.sort(np.argsort(MaskStack.of(masks).area)[::-1][:n])
    return ref


def _scaled(mesh: ObjectMesh, s: float) -> ObjectMesh:
    from hahoi_batch.structures import replace

    return replace(mesh, vertices=(np.asarray(mesh.vertices) * np.float32(s)).astype(np.float32), scale=float(mesh.scale * s), hulls=[])


def _track(mesh, masks, occ, K, E, depth, hands, depth_hint, config: ObjectConfig, log, body=None) -> TrackResult:
    """The tracker over the clip; body: t -> (N, 3) world body points the object must not enclose, or None."""
    tracker = ObjectTracker(mesh, config.tracker, device=config.device)
    for t in range(len(masks)):
        tracker.update(masks[t], K[t], E[t], occ(t), None if depth is None else depth[t], float(depth_hint[t]), hands=hands[t],
                       body=None if body is None else body(t))
        if log and (t + 1) % 50 == 0:
            f = tracker.frames[-1]
            log(f"object: tracked {t + 1}/{len(masks)} frames (h {f.health:.2f}, {TRACKER_MODES[f.mode]})")
    return tracker.finish()


def _score_precomputed(cam_from_obj, mesh, masks, occ, K, E, depth, config: ObjectConfig) -> TrackResult:
    """Precomputed camera_from_object poses (T, 4, 4) -> world poses, health from rendering them
    against the masks; missing frames (NaN) and h <= reregister_at are interpolated."""
    T = len(masks)
    tracker = ObjectTracker(mesh, config.tracker, device=config.device)
    poses = np.zeros((T, 7))
    health = np.zeros(T)
    iou = np.zeros(T)
    frozen = np.zeros(T, bool)
    for t in range(T):
        M = cam_from_obj[t]
        if not np.isfinite(M).all():
            frozen[t] = True
            poses[t, 6] = 1.0
            continue
        R = E[t][:, :3].T @ M[:3, :3]  # world_from_object = camera_to_world @ camera_from_object
        p = E[t][:, :3].T @ (M[:3, 3] - E[t][:, 3])
        poses[t] = np.concatenate([p, rot.from_matrix(R)])
        if masks.area[t] >= config.tracker.min_mask_px:
            obs = tracker._crop(masks[t], K[t], E[t], poses[t][None], occ(t), None if depth is None else depth[t])
            h, i, _ = tracker._score(poses[t][None], K[t], E[t], obs)
            health[t], iou[t] = h[0], i[0]
        frozen[t] = health[t] <= config.tracker.reregister_at
    if frozen.all():
        raise InputError("precomputed object poses: no frame agrees with the object masks (every health <= "
                         f"{config.tracker.reregister_at})")
    mode = np.where(health > config.tracker.healthy_above, HEALTHY, TRACKER_MODES.index("degraded")).astype(np.int8)
    if config.tracker.interpolate:
        poses = interpolate_frozen(poses, frozen)
        mode[frozen] = INTERPOLATED
    return TrackResult(poses=poses, health=health, mode=mode, iou=iou, reregistrations=0, rendered=tracker._rendered)


def _estimate_scale(mesh, result: TrackResult, masks, occluder, occ, K, E, W, H, depth, hands, depth_hint,
                    config: ObjectConfig, log=None) -> tuple[float, bool]:
    """s* over clean reference frames. With a depth map: the paper's estimator
    (``perception.object_scale``: IoU x depth agreement, one re-registration of the reference
    frames at s* when |s* - 1| is large), each scale scored at the tracked poses moved along their
    viewing rays until its rendered depth meets the observed depth. Without one a silhouette cannot tell a
    large far object from a small near one, so each scale is scored by the tracker's full
    objective instead: the tracked pose moved along its viewing ray so that the silhouette keeps
    its size, refined, then IoU minus the floor / support terms (the floor and the hands are
    metric); the median over the frames picks s*."""
    from hahoi_batch.perception.object_scale import best_scale, estimate_scale, select_reference_frames

    ref = select_reference_frames(masks, occluder.silhouettes(), config.scale)
    ref = ref[result.mode[ref] != INTERPOLATED]
    if len(ref) == 0:  # nothing passes the gates: the best-tracked frames
        ref = np.sort(np.argsort(result.health)[::-1][: config.scale.reference_frames])
    if log:
        log(f"object scale: reference frames {ref.tolist()}")
    if depth is None:
        scales = np.linspace(config.scale.lo, config.scale.hi, config.scale.steps)
        scores = np.zeros((len(scales), len(ref)))
        for i, s in enumerate(scales):
            start = result.poses[ref].copy()
            for j, t in enumerate(ref):  # scaled about the camera: the silhouette keeps its size
                cam = -E[t][:, :3].T @ E[t][:, 3]
                start[j, :3] = cam + s * (start[j, :3] - cam)
            _, scores[i] = _refine_reference(_scaled(mesh, s), start, ref, masks, occ, K, E, None, hands, config)
        med = np.median(scores, axis=1)
        if log:
            log("object scale scores: " + ", ".join(f"{s:.2f}:{m:.3f}" for s, m in zip(scales, med)))
        return best_scale(scales, med, config.scale.refine), False

    ref_depth = depth[ref]  # (N, H, W) [m], read once for the scales' alignments and the estimator
    at_ref = dict(zip((int(t) for t in ref), ref_depth))  # frame -> (H, W): each scale's re-registration and refinement reads these

    def reregister(s: float) -> np.ndarray:
        tr = ObjectTracker(_scaled(mesh, s), config.tracker, device=config.device)
        out = []
        for t in ref:
            tr.set_hands(hands[t])
            out.append(tr.register(masks[t], K[t], E[t], occ(t), at_ref[int(t)], float(depth_hint[t]), prior=result.poses[t])[0])
        return np.stack(out)

    def align(s: float, poses: np.ndarray) -> np.ndarray:
        # each scale is scored at its own poses: moved along the ray until its depth meets the
        # observed depth, then refined on mask and depth (poses tracked at the old scale lean
        # the box to make up for its wrong size)
        scaled = _scaled(mesh, s)
        poses = _depth_aligned(scaled, poses, K[ref], E[ref], W, H, masks[ref], ref_depth, config.device)
        return _refine_reference(scaled, poses, ref, masks, occ, K, E, at_ref, hands, config)[0]

    est = estimate_scale(mesh, result.poses[ref], K[ref], E[ref], W, H, masks[ref], ref_depth, config.scale,
                         reregister=reregister, device=config.device, align=align, occluders=np.stack([occ(t) for t in ref]))
    if log:
        log("object scale scores: " + ", ".join(f"{s:.2f}:{m:.3f}" for s, m in zip(est.scales, est.scores)))
    return float(est.scale), bool(est.reregistered)


def _refine_reference(mesh, poses, ref, masks, occ, K, E, depth, hands, config: ObjectConfig):
    """Poses (N, 7) of the reference frames ``ref`` refined with ``mesh`` (``scale.pose_rounds`` tracker rounds, on
    mask and ``depth`` when given: indexable by frame, (H, W) [m]) -> (refined poses (N, 7), scores (N,): health minus the floor and
    support terms). With depth each also starts from turned copies of its pose (the cube group's
    24 turns and the register's upright grid, each moved to meet the depth map): a mesh of the
    wrong size was tracked showing whichever face best makes up for it (a 0.8x near-cube turned a
    third about its diagonal), and a local search does not turn it back at the right size.
    Without depth the copies cannot be placed, and they made the no-depth estimate worse
    (1.3x mesh: +11.2% -> +17.3%)."""
    from hahoi_batch.geometry.symmetry import cube_rotations

    if depth is not None:
        turns, grid = cube_rotations()[1:], rotation_grid(config.tracker.register_yaws)

    def turned(p):  # (24 - 1 + grid, 7) starts: the turns act in the object's frame, the grid's rotations are absolute
        q = np.vstack([rot.multiply(np.broadcast_to(p[3:], turns.shape), turns), grid])
        return np.column_stack([np.broadcast_to(p[:3], (len(q), 3)), q])

    tr = ObjectTracker(mesh, config.tracker.model_copy(update={"rounds": config.scale.pose_rounds}), device=config.device)
    out, scores = np.zeros((len(ref), 7)), np.zeros(len(ref))
    for n, t in enumerate(ref):
        tr.set_hands(hands[t])
        p = np.asarray(poses[n], np.float64)
        out[n], h, _ = tr.refine(p, masks[t], K[t], E[t], occ(t), None if depth is None else depth[t],
                                 extra=None if depth is None else turned(p))
        scores[n] = h - float(tr.support_cost(out[n])[0])
    return out, scores


def _depth_aligned(mesh, poses, K, E, W, H, masks, depth, device=None) -> np.ndarray:
    """Poses (N, 7) moved along their viewing rays so that the rendered object's median depth
    matches the observed depth on the mask: depth places the object, the silhouette then tells the
    scale (a tracker that balanced both at the wrong scale sits in between)."""
    from hahoi_batch.geometry.render import RenderMesh, render_silhouettes

    m = RenderMesh(vertices=np.asarray(mesh.vertices, np.float32), faces=np.asarray(mesh.faces, np.int32))
    r = render_silhouettes(m, K.astype(np.float32), E.astype(np.float32), W, H, np.asarray(poses, np.float32), device=device)
    return shifted_along_rays(poses, depth_gaps(r["depth"], r["silhouette"], masks, depth, 20), E)


# --- QC and tau0 --------------------------------------------------------------------------------


def object_qc(mesh: ObjectMesh, track: ObjectTrack, visible: np.ndarray) -> dict:
    """mean_health, reregistered_share, interpolated_share, visible_share, below_floor_max_m (the
    deepest object vertex below z = 0 over the clip)."""
    v = np.asarray(mesh.vertices, np.float64)
    lowest = (rot.rotate(track.quat[:, None].astype(np.float64), v[None]) + track.pos[:, None])[..., 2].min(1)
    mode = np.asarray(track.mode)
    return {
        "mean_health": float(np.mean(track.health)),
        "reregistered_share": float(np.mean(mode == REREGISTER)),
        "interpolated_share": float(np.mean(mode == INTERPOLATED)),
        "visible_share": float(np.mean(visible)),
        "below_floor_max_m": float(max(0.0, -lowest.min())),
    }


def proximity_contacts(body_model, body, mesh: ObjectMesh, track: ObjectTrack, distance: float = CONTACT_DISTANCE,
                       per_part: int = 60) -> np.ndarray:
    """(T, C) bool per contact part of the body model: one of the part's (subsampled) vertices is
    within ``distance`` [m] of the object's surface (signed distance, ``geometry.metrics``)."""
    from hahoi_batch.geometry.metrics import MeshSDF

    part = np.asarray(body_model.part_of_vertex())
    C = len(body_model.contact_parts)
    sample = np.concatenate([np.flatnonzero(part == c)[:: max(1, int(np.sum(part == c)) // per_part)] for c in range(C)])
    sdf = MeshSDF(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces))
    radius = float(np.linalg.norm(np.abs(mesh.vertices).max(0)))
    T = body.num_frames
    out = np.zeros((T, C), bool)
    for start in range(0, T, 32):
        sl = slice(start, min(start + 32, T))
        verts = body_model.forward(body.shape, body.root_pos[sl], body.joint_rot[sl], with_vertices=True).vertices[:, sample]
        pos, quat = track.pos[sl].astype(np.float64), track.quat[sl].astype(np.float64)
        near = np.linalg.norm(verts - pos[:, None], axis=-1) < radius + distance
        f, i = np.nonzero(near)
        if len(f) == 0:
            continue
        local = rot.rotate(rot.conjugate(quat[f]), verts[f, i] - pos[f])
        touch = sdf(local) < distance
        out[start + f[touch], part[sample[i[touch]]]] = True
    return out


def assemble_kinematic(human, obj: ObjectResult, body_model) -> Trajectory:
    """tau0: the human stage's body and camera with the object stage's track, contacts by
    proximity, frame indices and source times of the video."""
    T = len(human.times)
    return Trajectory(
        kind="kinematic", frame_index=np.arange(T, dtype=np.int32), source_frame_index=np.arange(T, dtype=np.int32),
        source_time=np.asarray(human.times, np.float64), body=human.body, object=obj.track, camera=human.camera,
        contacts=proximity_contacts(body_model, human.body, obj.mesh, obj.track),
    )


def _run(inp) -> ObjectResult:
    """The stage's run (``stages.base.Stage``): the ingested video, its sidecar and the human anchor."""
    ingested = inp.load("ingest")
    return reconstruct_object(ingested.local_path, inp.load("human"), inp.body, ingested.sidecar, inp.config)


STAGE = Stage("object", ObjectResult, _run, needs=("ingest", "human"), applies=lambda kind: kind == "video", config=ObjectConfig,
              qc=lambda result: result.qc)
"""The object of a video, relative to the human anchor: mesh, scale, world track with health."""


__all__ = ["ObjectConfig", "ObjectResult", "NoObjectError", "reconstruct_object", "canonical_mesh", "fit_primitive",
           "object_qc", "proximity_contacts", "assemble_kinematic", "BodyOccluder"]
