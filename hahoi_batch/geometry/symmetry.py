"""Rotational symmetries of a rigid object, for pose errors that do not punish the impossible.

A box looks the same after a half turn about any of its axes; a silhouette (or any image) cannot
tell those poses apart, and neither can a simulator. :func:`symmetries` finds the rotations (about
the object's centre) that map the mesh onto itself: candidates are the 24 rotations of the cube
group and turns in 10 degree steps about each axis, in the object's own axes and in its principal
axes;
a candidate counts when the symmetric Chamfer distance between the mesh's surface samples and
their rotated copy is within ``tolerance`` times the mesh's size of the distance between two
independent sample sets of the same surface (the sampling's own noise).

:func:`rotation_error_deg` is then the smallest angle between the prediction and the ground truth
composed with any symmetry. Quaternions xyzw; vertices in the object frame [m].
"""

from __future__ import annotations

import itertools

import numpy as np

from hahoi_batch.geometry import rotations as rot


def _cube_group() -> np.ndarray:
    """(24, 3, 3) proper rotations that permute and flip the coordinate axes."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            m = np.zeros((3, 3))
            m[range(3), perm] = signs
            if np.linalg.det(m) > 0:
                out.append(m)
    return np.stack(out)


def cube_rotations() -> np.ndarray:
    """(24, 4) xyzw rotations of the cube group (identity first): the turns that permute and flip
    an object's axes."""
    return rot.from_matrix(_cube_group())


def symmetries(vertices: np.ndarray, faces: np.ndarray, tolerance: float = 0.01, samples: int = 2000) -> np.ndarray:
    """(S, 4) xyzw rotations R (identity first) with R(mesh) ~= mesh, about the vertices' origin
    (the object frame's centre)."""
    from hahoi_batch.geometry.metrics import chamfer_distance, sample_surface

    v = np.asarray(vertices, np.float64)
    pts = sample_surface(v, np.asarray(faces), samples, seed=0)
    centred = pts - pts.mean(0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)  # rows: principal directions
    P = axes.T  # object frame <- principal frame
    if np.linalg.det(P) < 0:
        P[:, 2] *= -1
    cands = []
    for F in (np.eye(3), P):  # the object's own axes (primitives, most templates) and its principal axes
        cands += [F @ g @ F.T for g in _cube_group()]
        for k in range(3):
            for a in np.deg2rad(np.arange(10, 360, 10)):
                cands.append(rot.to_matrix(rot.from_axis_angle(F[:, k] * a)))
    size = float(np.linalg.norm(v.max(0) - v.min(0)))
    noise = chamfer_distance(pts, sample_surface(v, np.asarray(faces), samples, seed=1))
    keep = [np.eye(3)]
    for R in cands:
        if any(np.allclose(R, k, atol=1e-3) for k in keep):
            continue
        if chamfer_distance(pts, pts @ R.T) < noise + tolerance * size:
            keep.append(R)
    return rot.from_matrix(np.stack(keep))


def rotation_error_deg(pred: np.ndarray, gt: np.ndarray, sym: np.ndarray | None = None) -> np.ndarray:
    """(T,) smallest angle [deg] between rotations pred (T, 4) and gt (T, 4) composed with any
    symmetry sym (S, 4) (object-frame rotations; None = no symmetry)."""
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    if sym is None:
        return np.rad2deg(rot.angle_between(pred, gt))
    errs = [rot.angle_between(pred, rot.multiply(gt, np.broadcast_to(s, gt.shape))) for s in np.asarray(sym)]
    return np.rad2deg(np.min(errs, axis=0))
