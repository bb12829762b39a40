"""Resampling of time series (values, quaternions) from one set of sample times to another; the
physics stage moves references to its control rate and rollouts back, scenes resample replays."""

from __future__ import annotations

import numpy as np

from hahoi_batch.geometry import rotations as rot


def bracket(t_src: np.ndarray, t_dst: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices i0, i1 into t_src around each t_dst and the weight w of i1 (t_src ascending)."""
    if len(t_src) == 1:  # a single sample holds everywhere
        zero = np.zeros(len(t_dst), dtype=np.int64)
        return zero, zero, np.zeros(len(t_dst))
    i1 = np.clip(np.searchsorted(t_src, t_dst, side="left"), 1, len(t_src) - 1)
    i0 = i1 - 1
    span = np.maximum(t_src[i1] - t_src[i0], 1e-12)
    w = np.clip((t_dst - t_src[i0]) / span, 0.0, 1.0)
    return i0, i1, w


def resample_linear(t_src: np.ndarray, x: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """(T_src, ...) values at times t_src -> (T_dst, ...) at t_dst, linear in between."""
    i0, i1, w = bracket(t_src, t_dst)
    w = w.reshape((-1,) + (1,) * (x.ndim - 1))
    return (1.0 - w) * x[i0] + w * x[i1]


def resample_quat(t_src: np.ndarray, q: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """(T_src, ..., 4) xyzw -> (T_dst, ..., 4) by slerp."""
    i0, i1, w = bracket(t_src, t_dst)
    w = np.broadcast_to(w.reshape((-1,) + (1,) * (q.ndim - 2)), (len(t_dst),) + q.shape[1:-1])
    return rot.slerp(q[i0], q[i1], w)


def resample_nearest(t_src: np.ndarray, x: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """(T_src, ...) -> (T_dst, ...) taking the nearest sample."""
    i0, i1, w = bracket(t_src, t_dst)
    return x[np.where(w < 0.5, i0, i1)]
