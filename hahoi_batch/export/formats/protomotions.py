"""Export one trajectory as a ProtoMotions ``.motion`` file.

Target: ProtoMotions v3 (NVlabs/ProtoMotions, read at commit 607ca7a0, 2026-08). A ``.motion``
file is ``torch.save`` of ``RobotState.to_dict()``; ``MotionLib._load_motions`` reads it with
``torch.load`` and ``RobotState.from_dict(..., state_conversion=StateConversion.COMMON)``
(``protomotions/components/motion_lib.py``, ``protomotions/simulator/base_simulator/
simulator_state.py``; the writer we mirror is ``save_motion`` in
``data/scripts/convert_amass_to_proto.py``). Checked against the shipped examples
(``examples/data/smpl_humanoid_sit_armchair.motion``: 24 bodies, 69 = 23 x 3 dofs, fps 30).

Conventions of the file: **z-up** world, metres, seconds, radians; quaternions **xyzw** (the
"common" state ProtoMotions shares across simulators, IsaacGym order). ``T`` frames, ``J``
bodies, ``D = 3 (J - 1)`` dofs. Keys (all tensors float32 unless stated):

- ``fps``: Python float, frames per second.
- ``rigid_body_pos`` (T, J, 3): world body positions [m]; body 0 is the root.
- ``rigid_body_rot`` (T, J, 4): world body orientations, xyzw.
- ``rigid_body_vel`` (T, J, 3): world linear velocities [m/s] (central differences).
- ``rigid_body_ang_vel`` (T, J, 3): world angular velocities [rad/s] (central differences).
- ``dof_pos`` (T, D): exponential map of each non-root joint's local rotation [rad], 3 per joint
  in joint order (``<joint>_x/_y/_z``); the root is the free joint and has no dofs.
- ``dof_vel`` (T, D): angular velocity of each local joint rotation in its parent frame
  [rad/s], as ProtoMotions' converters compute it for 3-dof exp-map joints.
- ``local_rigid_body_rot`` (T, J, 4): joint rotations relative to the parent, xyzw (entry 0 is
  the root's world rotation). ``MotionLib`` uses it to interpolate ``dof_pos`` between frames.
- ``rigid_body_contacts`` (T, J) bool: body in contact with the object (from the trajectory's
  per-part contact flags through ``body.part_of_joint()``). ``MotionLib`` drops all-false
  contacts with a warning.

Extra keys (not ``RobotState`` fields: ``MotionLib`` prints one "not a valid field" warning per
key and ignores them): ``object_pos`` (T, 3) [m] and ``object_rot`` (T, 4) xyzw, the object's
world pose. In ProtoMotions an object motion is given to the scene library instead, e.g.
``MeshSceneObject(translation=object_pos, rotation=object_rot, fps=fps, ...)``
(``protomotions/components/scene_lib.py``, ``SceneObject``: rotation xyzw).

The file holds only tensors and numbers, so it loads with ``torch.load(path, weights_only=True)``
(ProtoMotions' own converters also store a ``state_conversion`` enum, which would not; the loader
sets that field itself). The bodies are the body model's joints in ``body.joint_names`` order:
the robot asset ProtoMotions simulates must list its bodies (and dofs) in that same order.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from hahoi_batch.atomic import atomic_path
from hahoi_batch.bodies.base import BodyModel
from hahoi_batch.export.formats._motion import body_motion
from hahoi_batch.structures import Sequence

KEYS = (
    "fps",
    "rigid_body_pos",
    "rigid_body_rot",
    "rigid_body_vel",
    "rigid_body_ang_vel",
    "dof_pos",
    "dof_vel",
    "local_rigid_body_rot",
    "rigid_body_contacts",
    "object_pos",
    "object_rot",
)
"""Every key of a file written by :func:`export`."""


def _f32(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))


def motion_dict(seq: Sequence, body: BodyModel, kind: str = "kinematic") -> dict:
    """The ``.motion`` contents of one trajectory (see the module docstring for keys/shapes)."""
    m = body_motion(seq, body, kind)
    return {
        "fps": m.fps,
        "rigid_body_pos": _f32(m.body_pos),
        "rigid_body_rot": _f32(m.body_quat),
        "rigid_body_vel": _f32(m.body_lin_vel),
        "rigid_body_ang_vel": _f32(m.body_ang_vel),
        "dof_pos": _f32(m.dof_pos),
        "dof_vel": _f32(m.dof_vel_local_angular()),
        "local_rigid_body_rot": _f32(m.local_quat),
        "rigid_body_contacts": torch.from_numpy(m.contacts.copy()),
        "object_pos": _f32(m.object_pos),
        "object_rot": _f32(m.object_quat),
    }


def export(
    seq: Sequence, body: BodyModel, out_path: str | os.PathLike, kind: str = "kinematic"
) -> Path:
    """Write trajectory ``kind`` of ``seq`` to ``out_path`` as a ProtoMotions ``.motion`` file,
    atomically; returns the path."""
    out_path = Path(out_path)
    data = motion_dict(seq, body, kind)
    with atomic_path(out_path) as tmp, open(tmp, "wb") as f:
        torch.save(data, f)
    return out_path
