"""Metric scale of an object template from clean reference frames (the seed paper's estimator,
``../shared/DESIGN.md`` section 2).

The template (canonical mesh, unknown scale) is rendered at each candidate scale s in
``ScaleConfig.steps`` values over [lo, hi] at the reference frames' object poses. Each frame
scores ``IoU(rendered silhouette, observed mask) * exp(-0.5 (dz / sigma)^2)``, with dz the
median depth difference [m] between the rendered object and the observed (human-anchored) depth
on the pixels both cover. The scale's score is the median over frames; s* is the best, by default
interpolated between grid steps (``ScaleConfig.refine``, ``best_scale``). When
|s* - 1| > ``reregister_above`` the poses are re-registered at s* (a caller-supplied function) and
the search runs once more.

A caller with a depth map may pass ``align(s, poses)``: each scale is then scored at poses moved
for that scale (e.g. along the viewing rays until the rendered depth meets the observed depth).
Without it every scale is rendered at the same poses, which were fitted at the old scale: their
depth agrees best with s = 1 and pulls s* towards it.

Reference frames come from ``select_reference_frames``: quality gates on the observed masks (large
enough, clear of the image border, little covered by occluders such as the hands), spread over time.

Shapes: N reference frames, S scales, masks and depth (N, H, W).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from hahoi_batch.perception.config import ScaleConfig
from hahoi_batch.perception.mask_stack import MaskStack
from hahoi_batch.structures import ObjectMesh


@dataclass
class ScaleEstimate:
    """scale: s*; scales: (S,) tried; scores: (S,) median frame score; frame_scores: (S, N);
    reregistered: the poses were re-registered and the search re-run."""

    scale: float
    scales: np.ndarray
    scores: np.ndarray
    frame_scores: np.ndarray
    reregistered: bool


def select_reference_frames(masks, occluders=None, config: ScaleConfig | None = None) -> np.ndarray:
    """Indices (<= n,) of clean frames of ``masks`` (T, H, W) (a ``MaskStack`` or bool array;
    ``occluders[t]`` an (H, W) occluder mask): mask area >= min_area, bounding box clear of the image
    border, occluders (e.g. the person mask) covering at most ``max_occlusion`` of the mask grown
    by a few pixels; among those, the frames whose area is closest to the median, spread evenly
    over time."""
    config = config or ScaleConfig()
    masks = MaskStack.of(masks)
    T, H, W = masks.shape
    area = masks.area
    ok = area >= config.min_area
    for t in np.flatnonzero(ok):
        y0, y1, x0, x1 = masks.box(t)
        if y0 == 0 or x0 == 0 or y1 == H or x1 == W:
            ok[t] = False
        elif occluders is not None:
            y0, y1, x0, x1 = max(y0 - 3, 0), y1 + 3, max(x0 - 3, 0), x1 + 3
            covered = np.asarray(occluders[t][y0:y1, x0:x1], bool).sum()
            ok[t] = covered <= config.max_occlusion * area[t]
    cand = np.flatnonzero(ok)
    if len(cand) <= config.reference_frames:
        return cand
    median = np.median(area[cand])
    keep = cand[np.argsort(np.abs(area[cand] - median), kind="stable")[: 2 * config.reference_frames]]
    keep = np.sort(keep)
    pick = np.linspace(0, len(keep) - 1, config.reference_frames).round().astype(int)
    return keep[np.unique(pick)]


def hidden_pixels(silhouette: np.ndarray, rendered_depth: np.ndarray, masks: np.ndarray, occluders: np.ndarray | None) -> np.ndarray:
    """(N, H, W) rendered object pixels an occluder hides: not in the observed mask and behind the
    occluder there. occluders (N, H, W): bool (in front of everything) or depth [m] (0 = none)."""
    if occluders is None:
        return np.zeros_like(silhouette)
    o = np.asarray(occluders)
    front = o if o.dtype == bool else (o > 0) & (rendered_depth >= o)
    return silhouette & front & ~masks


def score_scales(mesh: ObjectMesh, poses: np.ndarray, intrinsics: np.ndarray, world_to_camera: np.ndarray,
                 width: int, height: int, masks: np.ndarray, depth: np.ndarray | None, scales: np.ndarray,
                 config: ScaleConfig, device=None, align: Callable | None = None,
                 occluders: np.ndarray | None = None) -> np.ndarray:
    """(S, N) frame scores of each scale (module docstring). poses (N, 7) world_from_object
    [x, y, z, qx, qy, qz, qw]; intrinsics (N, 4); world_to_camera (N, 3, 4); align(s, poses) ->
    the poses (N, 7) at which scale s is scored (default: ``poses``); occluders (N, H, W) as in
    ``hidden_pixels``: the rendered pixels they hide count for neither side of the IoU (the masks
    only show what is seen, so a larger scale would otherwise pay for the hidden part)."""
    from hahoi_batch.geometry.render import RenderMesh, render_silhouettes

    masks = np.asarray(masks, bool)
    out = np.zeros((len(scales), len(poses)))
    for i, s in enumerate(scales):
        mesh_s = RenderMesh(vertices=np.asarray(mesh.vertices, np.float32) * np.float32(s), faces=np.asarray(mesh.faces, np.int32))
        at = poses if align is None else np.asarray(align(float(s), poses), np.float32)
        r = render_silhouettes(mesh_s, intrinsics, world_to_camera, width, height, at, device=device)
        sil, rdepth = r["silhouette"], r["depth"]
        if occluders is not None:
            sil = sil & ~hidden_pixels(sil, rdepth, masks, occluders)
        inter = (sil & masks).reshape(len(poses), -1).sum(1)
        union = (sil | masks).reshape(len(poses), -1).sum(1)
        iou = inter / np.maximum(union, 1)
        factor = np.ones(len(poses))
        if depth is not None:
            for n in range(len(poses)):
                both = sil[n] & masks[n] & (depth[n] > 0)
                if both.any():
                    dz = float(np.median(rdepth[n][both] - depth[n][both]))
                    factor[n] = np.exp(-0.5 * (dz / config.depth_sigma) ** 2)
                else:
                    factor[n] = 0.0
        out[i] = iou * factor
    return out


def best_scale(scales: np.ndarray, scores: np.ndarray, refine: bool = True) -> float:
    """s* of evenly spaced ``scales`` (S,) with ``scores`` (S,): the best grid value, or with
    ``refine`` the vertex of the parabola through it and its neighbours (kept within half a step;
    the grid value at either end of the range or where the scores are not concave there)."""
    i = int(np.argmax(scores))
    s = float(scales[i])
    if not refine or i == 0 or i == len(scales) - 1:
        return s
    a, b, c = (float(x) for x in scores[i - 1:i + 2])
    curvature = a - 2 * b + c
    if curvature >= 0:
        return s
    offset = float(np.clip(0.5 * (a - c) / curvature, -0.5, 0.5))
    return s + offset * float(scales[1] - scales[0])


def estimate_scale(mesh: ObjectMesh, poses: np.ndarray, intrinsics: np.ndarray, world_to_camera: np.ndarray,
                   width: int, height: int, masks: np.ndarray, depth: np.ndarray | None = None,
                   config: ScaleConfig | None = None,
                   reregister: Callable[[float], np.ndarray] | None = None, device=None,
                   align: Callable[[float, np.ndarray], np.ndarray] | None = None,
                   occluders: np.ndarray | None = None) -> ScaleEstimate:
    """s* of the template ``mesh`` at the reference frames (see the module docstring).
    reregister(s) -> new poses (N, 7) at scale s, called at most once when |s* - 1| is large;
    align(s, poses) -> the poses (N, 7) at which scale s is scored; occluders (N, H, W): see
    ``score_scales``."""
    config = config or ScaleConfig()
    if config.hi <= config.lo:
        raise ValueError(f"scale range [{config.lo}, {config.hi}] is empty")
    scales = np.linspace(config.lo, config.hi, config.steps)
    args = (np.asarray(intrinsics, np.float32), np.asarray(world_to_camera, np.float32), width, height, masks, depth, scales, config)
    frame = score_scales(mesh, np.asarray(poses, np.float32), *args, device=device, align=align, occluders=occluders)
    scores = np.median(frame, axis=1)
    best = best_scale(scales, scores, config.refine)
    rereg = False
    if reregister is not None and abs(best - 1.0) > config.reregister_above:
        frame = score_scales(mesh, np.asarray(reregister(best), np.float32), *args, device=device, align=align, occluders=occluders)
        scores = np.median(frame, axis=1)
        best, rereg = best_scale(scales, scores, config.refine), True
    return ScaleEstimate(scale=best, scales=scales, scores=scores, frame_scores=frame, reregistered=rereg)
