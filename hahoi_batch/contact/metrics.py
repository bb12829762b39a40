"""Contact figures against ground truth: which body vertices touch the object in a ground-truth
trajectory, and how far a reconstruction holds those vertices from the object's surface."""

from __future__ import annotations

import numpy as np

from hahoi_batch.contact.proposals import to_object_frame
from hahoi_batch.structures import ObjectMesh, Trajectory

GT_CONTACT_M = 0.005
"""A ground-truth body vertex is in contact when it lies within this of the object's surface [m]."""


def signed_distances(body, traj: Trajectory, sdf, frames: np.ndarray, vertices: np.ndarray | None = None,
                     clamp: float | None = None) -> np.ndarray:
    """(len(frames), N) signed distance [m] of the body vertices ``vertices`` (default: all) to the
    object in ``traj``'s frames; ``sdf``: the object's ``geometry.metrics.MeshSDF`` (``clamp`` as there)."""
    b = traj.body
    out = []
    for s in range(0, len(frames), 16):
        f = frames[s:s + 16]
        v = body.forward(b.shape, b.root_pos[f], b.joint_rot[f], with_vertices=True).vertices
        out.append(sdf(to_object_frame(v if vertices is None else v[:, vertices], traj, f), clamp=clamp))
    return np.concatenate(out)


def _distances(body, traj: Trajectory, mesh: ObjectMesh, frames: np.ndarray) -> np.ndarray:
    """(len(frames), V) signed distance of every body vertex to the object, capped at 5 cm [m]."""
    from hahoi_batch.geometry.metrics import MeshSDF

    return signed_distances(body, traj, MeshSDF(mesh.vertices, mesh.faces), frames, clamp=0.05)


def ground_truth_contacts(body, gt: Trajectory, mesh: ObjectMesh, distance: float = GT_CONTACT_M) -> np.ndarray:
    """(T, V) bool: body vertex within ``distance`` [m] of the object's surface (inside included)."""
    return _distances(body, gt, mesh, np.arange(gt.num_frames)) < distance


def contact_distance_cm(body, traj: Trajectory, mesh: ObjectMesh, contacts: np.ndarray) -> float | None:
    """Mean over frames with a contact of the mean unsigned distance of the contact vertices
    (``contacts`` (T, V) bool, e.g. ``ground_truth_contacts``) to the object in ``traj`` [cm];
    None when no frame has one. Distances are capped at 5 cm."""
    frames = np.flatnonzero(np.asarray(contacts).any(1))
    if not len(frames):
        return None
    d = np.abs(_distances(body, traj, mesh, frames))
    return float(np.mean([d[k][contacts[t]].mean() for k, t in enumerate(frames)]) * 100.0)
