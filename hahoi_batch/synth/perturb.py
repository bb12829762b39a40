"""Perturbed ground truth: a synthetic sequence made to look like a monocular reconstruction, to
test what contact refinement recovers.

``perturb`` moves the object by one rigid offset over the whole clip (a tracker's bias: a
translation of ``translation_m`` in a random direction and a rotation of ``rotation_deg`` about a
random axis through its centre) and opens the fingers (every finger joint at rest), as a
keypoint fit without hand detail leaves them. The body is otherwise the ground truth's.
"""

from __future__ import annotations

import numpy as np

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.structures import ObjectTrack, Sequence, replace


def perturb(seq: Sequence, body, seed: int = 0, translation_m: tuple[float, float] = (0.02, 0.05),
            rotation_deg: tuple[float, float] = (5.0, 15.0), open_fingers: bool = True) -> Sequence:
    """A copy of ``seq`` whose kinematic trajectory has the object offset and the fingers opened.

    translation_m / rotation_deg: (low, high) ranges the offset's size is drawn from (uniform).
    The drawn sizes are returned in the sequence's ``qc`` as ``perturb_translation_cm`` and
    ``perturb_rotation_deg``.
    """
    rng = np.random.default_rng(seed)
    traj = seq.trajectories["kinematic"]
    d = rng.normal(size=3)
    shift = d / np.linalg.norm(d) * rng.uniform(*translation_m)
    axis = rng.normal(size=3)
    angle = np.radians(rng.uniform(*rotation_deg))
    turn = rot.from_axis_angle(axis / np.linalg.norm(axis) * angle)
    q = rot.normalize(rot.multiply(traj.object.quat.astype(np.float64), turn[None]))
    obj = ObjectTrack(pos=(traj.object.pos + shift).astype(np.float32), quat=q.astype(np.float32), health=traj.object.health,
                      mode=traj.object.mode)
    b = traj.body
    if open_fingers:
        joint_rot = b.joint_rot.copy()
        joint_rot[:, np.asarray(body.fit_rig().fingers, np.int64)] = rot.identity(1, 1).astype(np.float32)
        posed = body.forward(b.shape, b.root_pos, joint_rot)
        b = replace(b, joint_rot=joint_rot, joint_pos=posed.joints, hand_pos=posed.hand_pos)
    qc = {**seq.qc, "perturb_translation_cm": float(np.linalg.norm(shift) * 100.0), "perturb_rotation_deg": float(np.degrees(angle))}
    return replace(seq, trajectories={"kinematic": replace(traj, body=b, object=obj)}, qc=qc)
