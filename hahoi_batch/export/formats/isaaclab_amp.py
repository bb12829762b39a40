"""Export one trajectory as an Isaac Lab AMP motion ``.npz`` file.

Target: the ``MotionLoader`` of Isaac Lab's direct AMP task,
``source/isaaclab_tasks/isaaclab_tasks/direct/humanoid_amp/motions/motion_loader.py``
(isaac-sim/IsaacLab). It reads the file with ``np.load(path)`` (so ``allow_pickle=False``: names
must be unicode arrays, not object arrays), takes ``dof_names`` / ``body_names`` with
``.tolist()``, converts every array with ``torch.tensor(..., dtype=torch.float32)`` and sets
``dt = 1.0 / data["fps"]``. ``humanoid_amp_env.py`` then looks dofs and bodies up by name
(every robot joint name must be in ``dof_names``; bodies "torso", "right_hand", ... by name), so
the robot asset must use the names written here.

Conventions of the file: **z-up** world, metres, seconds, radians. Quaternions are **wxyz**
(scalar first) by default: the convention of Isaac Lab 2.x and of the loader's documentation
("body rotations ... as wxyz quaternion"). Isaac Lab 3.0 switched all of its quaternions to
**xyzw** (isaac-sim/IsaacLab PR #4437, "Changes Quaternion convention from WXYZ to XYZW"); pass
``quat_order="xyzw"`` for it. The order used is recorded in the file as ``quat_order``.

``T`` frames, ``B`` bodies (the body model's joints, in ``body.joint_names`` order),
``D = 3 (B - 1)`` dofs. Keys:

- ``fps``: 0-d float64, frames per second.
- ``dof_names`` (D,) unicode: ``<joint>_x``, ``<joint>_y``, ``<joint>_z`` per non-root joint.
- ``body_names`` (B,) unicode: body-model joint names; index 0 is the root.
- ``dof_positions`` (T, D) float32: exponential map of each non-root joint's local rotation [rad].
- ``dof_velocities`` (T, D) float32: time derivative of ``dof_positions`` [rad/s] (central
  differences, one-sided at the ends).
- ``body_positions`` (T, B, 3) float32: world positions [m].
- ``body_rotations`` (T, B, 4) float32: world orientations, ``quat_order``.
- ``body_linear_velocities`` (T, B, 3) float32: world linear velocities [m/s].
- ``body_angular_velocities`` (T, B, 3) float32: world angular velocities [rad/s].

Extra keys (the loader reads keys by name and ignores these): ``quat_order`` (0-d unicode),
``body_contacts`` (T, B) bool (body in contact with the object, from the per-part contact flags
through ``body.part_of_joint()``), ``object_positions`` (T, 3) float32 [m] and
``object_rotations`` (T, 4) float32 in ``quat_order``, the object's world pose.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from hahoi_batch.atomic import atomic_path
from hahoi_batch.bodies.base import BodyModel
from hahoi_batch.export.formats._motion import body_motion, xyzw_to_wxyz
from hahoi_batch.structures import Sequence

QUAT_ORDERS = ("wxyz", "xyzw")

KEYS = (
    "fps",
    "dof_names",
    "body_names",
    "dof_positions",
    "dof_velocities",
    "body_positions",
    "body_rotations",
    "body_linear_velocities",
    "body_angular_velocities",
    "quat_order",
    "body_contacts",
    "object_positions",
    "object_rotations",
)
"""Every key of a file written by :func:`export`."""


def motion_arrays(
    seq: Sequence, body: BodyModel, kind: str = "kinematic", quat_order: str = "wxyz"
) -> dict[str, np.ndarray]:
    """The ``.npz`` arrays of one trajectory (see the module docstring for keys/shapes)."""
    if quat_order not in QUAT_ORDERS:
        raise ValueError(f"quat_order must be one of {QUAT_ORDERS}, got {quat_order!r}")
    m = body_motion(seq, body, kind)

    def quat(q: np.ndarray) -> np.ndarray:
        return (xyzw_to_wxyz(q) if quat_order == "wxyz" else q).astype(np.float32)

    return {
        "fps": np.asarray(m.fps, dtype=np.float64),
        "dof_names": np.asarray(m.dof_names, dtype=np.str_),
        "body_names": np.asarray(m.body_names, dtype=np.str_),
        "dof_positions": m.dof_pos.astype(np.float32),
        "dof_velocities": m.dof_vel_derivative().astype(np.float32),
        "body_positions": m.body_pos.astype(np.float32),
        "body_rotations": quat(m.body_quat),
        "body_linear_velocities": m.body_lin_vel.astype(np.float32),
        "body_angular_velocities": m.body_ang_vel.astype(np.float32),
        "quat_order": np.asarray(quat_order, dtype=np.str_),
        "body_contacts": m.contacts,
        "object_positions": m.object_pos.astype(np.float32),
        "object_rotations": quat(m.object_quat),
    }


def export(
    seq: Sequence,
    body: BodyModel,
    out_path: str | os.PathLike,
    kind: str = "kinematic",
    quat_order: str = "wxyz",
) -> Path:
    """Write trajectory ``kind`` of ``seq`` to ``out_path`` as an Isaac Lab AMP ``.npz``,
    atomically; ``quat_order`` "wxyz" (Isaac Lab 2.x, default) or "xyzw" (Isaac Lab 3.x).
    Returns the path."""
    out_path = Path(out_path)
    arrays = motion_arrays(seq, body, kind, quat_order)
    with atomic_path(out_path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
    return out_path
