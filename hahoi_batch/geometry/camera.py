"""Pinhole camera maths on ``structures.Camera`` tracks: projection and camera centres."""

from __future__ import annotations

import numpy as np


def project(points: np.ndarray, camera) -> tuple[np.ndarray, np.ndarray]:
    """Project per-frame world points (T, N, 3) [m] with ``camera`` (a ``structures.Camera`` of T frames).

    Returns pixel coordinates (T, N, 2) [px] (continuous: pixel (col, row) covers
    [col, col + 1) x [row, row + 1)) and camera depth (T, N) [m] along the optical axis.
    """
    p = np.asarray(points, np.float64)
    e = np.asarray(camera.world_to_camera, np.float64)
    pc = np.einsum("tij,tnj->tni", e[:, :, :3], p) + e[:, None, :, 3]
    k = np.asarray(camera.intrinsics, np.float64)[:, None]
    z = pc[..., 2]
    safe = np.where(np.abs(z) > 1e-9, z, 1e-9)
    uv = np.stack([k[..., 0] * pc[..., 0] / safe + k[..., 2], k[..., 1] * pc[..., 1] / safe + k[..., 3]], -1)
    return uv, z


def centres(world_to_camera: np.ndarray) -> np.ndarray:
    """(T, 3) world positions [m] of the cameras [R | t] (T, 3, 4): -R^T t."""
    E = np.asarray(world_to_camera, np.float64)
    return -np.einsum("tji,tj->ti", E[:, :, :3], E[:, :, 3])
