"""Gravity-aligned world frame from a camera-frame body fit (static camera).

The ground is the plane the feet stand on: foot points (heels, toes) in stance, i.e. while they
barely move, fitted robustly. Its normal is "up" (gravity is -up) when the stance points span
enough of the floor to tilt a plane; otherwise (feet planted the whole clip) up is the body's
mean head-over-feet direction in its most upright frames. The world is z-up with z = 0 on the
ground, its origin under the first observed frame's pelvis, x along the camera's x projected on
the ground. The camera's world-to-camera extrinsics follow: ``x_cam = R x_world + t``.

Shapes: T frames; points in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hahoi_batch.fitting.config import WorldConfig
from hahoi_batch.fitting.skeleton import POINT

FOOT_POINTS = (POINT["left_heel"], POINT["left_foot_index"], POINT["right_heel"], POINT["right_foot_index"])
"""Indices into the modelled body points of the sole points: left heel, left toe, right heel, right toe."""


@dataclass
class WorldFrame:
    """World-from-camera transform: x_world = rotation @ (x_cam - origin).

    rotation: (3, 3); origin: (3,) world origin in camera coordinates [m]; up_source: ``"ground"``
    (fitted plane normal) or ``"body"`` (upright-body prior); stance: (T, 4) bool per sole point.
    """

    rotation: np.ndarray
    origin: np.ndarray
    up_source: str
    stance: np.ndarray

    def to_world(self, x: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points -> world points."""
        return (np.asarray(x) - self.origin) @ self.rotation.T

    def world_to_camera(self) -> np.ndarray:
        """(3, 4) [R | t] with x_cam = R x_world + t."""
        return np.concatenate([self.rotation.T, self.origin[:, None]], axis=1)


def _unit(v):
    return v / max(float(np.linalg.norm(v)), 1e-12)


def _plane(points: np.ndarray, config: WorldConfig, prior_up: np.ndarray):
    """RANSAC plane (normal facing ``prior_up``, offset) of points (N, 3) and its inlier mask."""
    rng = np.random.default_rng(config.seed)
    best, best_n = None, -1
    cos_max = np.cos(np.deg2rad(config.max_tilt_deg))
    for _ in range(config.ransac_iterations):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-9:
            continue
        n = _unit(n) * np.sign(np.dot(n, prior_up) or 1.0)
        if np.dot(n, prior_up) < cos_max:
            continue
        inl = np.abs((points - a) @ n) < config.inlier_distance
        if inl.sum() > best_n:
            best, best_n = inl, int(inl.sum())
    if best is None or best_n < 3:
        return None, None
    p = points[best]
    centre = p.mean(0)
    n = np.linalg.svd(p - centre)[2][-1]
    n = n * np.sign(np.dot(n, prior_up))
    return n, best


def foot_speed(points: np.ndarray, fps: float, window_s: float) -> np.ndarray:
    """Speed [m/s] of points (T, N, 3) over a centred window of about ``window_s`` seconds, (T, N).

    A window rather than neighbouring frames: a monocular fit's foot points jitter by a
    centimetre or two a frame, which alone reads as 0.3-0.6 m/s at 30 fps."""
    T = points.shape[0]
    if T < 2:
        return np.zeros(points.shape[:2])
    h = max(1, int(round(window_s * fps / 2)))
    idx = np.arange(T)
    lo, hi = np.maximum(idx - h, 0), np.minimum(idx + h, T - 1)
    return np.linalg.norm(points[hi] - points[lo], axis=-1) * fps / (hi - lo)[:, None]


def estimate_world(body_points: np.ndarray, pelvis: np.ndarray, observed: np.ndarray, fps: float,
                   sole_heights: np.ndarray, config: WorldConfig | None = None) -> WorldFrame:
    """World frame of a static-camera fit.

    body_points: (T, 21, 3) modelled body landmarks and pelvis: (T, 3) root joint, camera frame;
    observed: (T,) bool; sole_heights: (4,) height [m] of the ``FOOT_POINTS`` above the sole when
    standing (the ground lies that far below them).
    """
    config = config or WorldConfig()
    T = body_points.shape[0]
    feet = body_points[:, FOOT_POINTS]  # (T, 4, 3)
    speed = foot_speed(feet, fps, config.stance_window_s)
    stance = (speed < config.stance_speed) & observed[:, None]

    # Up prior: shoulders over feet in the most upright third of the frames.
    top = body_points[:, [POINT["left_shoulder"], POINT["right_shoulder"]]].mean(1)
    bottom = body_points[:, [POINT["left_ankle"], POINT["right_ankle"]]].mean(1)
    span = np.linalg.norm(top - bottom, axis=1)
    ok = np.flatnonzero(observed)
    upright = ok[np.argsort(-span[ok])[: max(1, len(ok) // 3)]]
    up = _unit((top - bottom)[upright].mean(0))

    source = "body"
    pts = (feet - sole_heights[None, :, None] * up)[stance]  # sole contact points
    if len(pts) >= 3:
        n, inl = _plane(pts, config, up)
        if n is not None:
            q = pts[inl] - pts[inl].mean(0)
            u = _unit(np.cross(n, [1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.cross(n, [0.0, 1.0, 0.0]))
            v = np.cross(n, u)
            extent = min(np.ptp(q @ u), np.ptp(q @ v))
            if extent >= config.min_extent and inl.mean() >= config.min_inlier_share:
                up, source = n, "ground"
    if len(pts) < config.min_stance_points:  # (almost) never in stance: the lowest sole points over the clip
        pts = (feet - sole_heights[None, :, None] * up)[observed].reshape(-1, 3)
        height = np.quantile(pts @ up, 0.02)
    else:
        height = float(np.median(pts @ up)) if source == "body" else float(np.median(pts[inl] @ up))

    x = np.array([1.0, 0.0, 0.0]) - up[0] * up  # camera x on the ground
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 0.0, 1.0]) - up[2] * up
    x = _unit(x)
    R = np.stack([x, np.cross(up, x), up])
    p0 = pelvis[ok[0]]
    origin = p0 - (np.dot(p0, up) - height) * up  # on the ground, under the first pelvis
    return WorldFrame(rotation=R, origin=origin, up_source=source, stance=stance)
