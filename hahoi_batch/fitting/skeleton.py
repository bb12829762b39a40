"""A differentiable skeleton of a body model for fitting: batched forward kinematics in torch and
the model's points that the detectors see (MediaPipe body landmarks and the 2 x 21 hand points).

Each observed point is attached rigidly to one bone: ``x = x_bone + G_bone (p_rest - rest_bone)``
with ``G_bone`` the bone's world rotation relative to the rest pose (the body model's kinematics,
``bodies/base.py``); which points and joints play which role comes from the model's
``fit_rig()``. Rest joints and rest points depend on the shape; here they are linear in it
around a base shape (a Jacobian from finite differences of the body model: exact for SMPL-X's
betas, and exact enough for the small phenotype updates a fit of Anny makes), which keeps every
iteration a few small matrix products.
Call ``relinearize`` to move the base when the shape has moved far.

Shapes: T frames, J joints, K fitted bones, N observed points, P shape parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from hahoi_batch.bodies.base import FIT_LANDMARKS
from hahoi_batch.perception.mediapipe import BODY_LANDMARKS

BODY_POINTS = tuple(BODY_LANDMARKS.index(name) for name in FIT_LANDMARKS)
"""MediaPipe body landmark indices the skeleton models (``bodies.base.FIT_LANDMARKS``, 21 of 33)."""
POINT = {name: k for k, name in enumerate(FIT_LANDMARKS)}
"""MediaPipe landmark name -> index into the modelled body points (``BODY_POINTS`` order)."""


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle [rad] -> (..., 3, 3) rotation matrices (Rodrigues, smooth at 0)."""
    theta2 = (aa * aa).sum(-1, keepdim=True)
    theta = torch.sqrt(theta2 + 1e-12)
    small = theta2 < 1e-8
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / (theta2 + 1e-12))
    x, y, z = aa.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*aa.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand_as(k)
    return eye + a[..., None] * k + b[..., None] * (k @ k)


@dataclass
class Posed:
    """Forward kinematics of a batch.

    joints: (T, J, 3) joint positions; rotations: (T, J, 3, 3) world rotations relative to rest;
    body: (T, len(BODY_POINTS), 3) modelled body landmarks; hands: (T, 2, 21, 3) hand points.
    """

    joints: torch.Tensor
    rotations: torch.Tensor
    body: torch.Tensor
    hands: torch.Tensor


class Skeleton:
    """Differentiable skeleton of a body model (see the module docstring), built from its
    ``fit_rig()``.

    fitted: (K,) joint indices whose rotations are free parameters (all but the root, which gets
    its own root rotation, and the rig's frozen joints); ``knee`` / ``elbow`` / ``fingers``: indices
    into ``fitted`` of the shins, forearms and finger joints.
    """

    def __init__(self, body, base_shape: np.ndarray | None = None, dtype=torch.float32, device="cpu"):
        self.body = body
        self.rig = rig = body.fit_rig()
        self.dtype, self.device = dtype, torch.device(device)
        self.parents = np.asarray(body.parents)
        J = len(self.parents)
        depth = np.zeros(J, dtype=np.int64)
        for j in range(1, J):
            depth[j] = depth[self.parents[j]] + 1
        # Tree levels, each a block of joints whose parents all sit in the block before: forward
        # kinematics then builds each level from the previous one alone, and one gather at the end
        # restores the joint order (no full-size copy per level, forwards or backwards).
        order = np.argsort(depth, kind="stable")
        position = np.empty(J, dtype=np.int64)
        position[order] = np.arange(J)
        starts = np.searchsorted(depth[order], np.arange(int(depth.max()) + 2))
        self._levels = []
        for d in range(1, int(depth.max()) + 1):
            bones = order[starts[d]:starts[d + 1]]
            parent_in_previous = position[self.parents[bones]] - starts[d - 1]
            self._levels.append((torch.as_tensor(bones, device=self.device),
                                 torch.as_tensor(parent_in_previous, device=self.device)))
        self._unsort = torch.as_tensor(position, device=self.device)
        frozen = set(np.asarray(rig.frozen).tolist())
        self.fitted = np.array([j for j in range(1, J) if j not in frozen])
        k_of = {int(j): k for k, j in enumerate(self.fitted)}
        self.knee = np.array([k_of[int(j)] for j in rig.shins])
        self.elbow = np.array([k_of[int(j)] for j in rig.forearms])
        self.fingers = np.array([k_of[int(j)] for j in rig.fingers if int(j) in k_of], dtype=np.int64)
        self._body_weights = np.asarray(rig.landmark_weights, np.float64)  # (Nb, V)
        self._body_bone = np.asarray(rig.landmark_bones, np.int64)
        self._hand_joint = np.asarray(rig.hand_joints, np.int64).copy()  # (2, 21)
        self._tip_vertex = np.asarray(rig.tip_vertices, np.int64).copy()  # (2, 5)
        self.shape_low, self.shape_high = np.asarray(rig.shape_low, np.float64), np.asarray(rig.shape_high, np.float64)
        self.relinearize(body.default_shape() if base_shape is None else base_shape)

    def clamp_shape(self, shape: torch.Tensor) -> torch.Tensor:
        """``shape`` (P,) within the body model's bounds."""
        lo = torch.as_tensor(self.shape_low, dtype=shape.dtype, device=shape.device)
        hi = torch.as_tensor(self.shape_high, dtype=shape.dtype, device=shape.device)
        return torch.minimum(torch.maximum(shape, lo), hi)

    # --- shape linearisation -----------------------------------------------------------------

    def _rest_quantities(self, shape: np.ndarray) -> np.ndarray:
        """Flat vector of rest joints (J, 3), body points (Nb, 3), fingertip points (2, 5, 3)."""
        joints, verts = self.rig.rest_points(np.asarray(shape, dtype=np.float64))
        body = self._body_weights @ verts
        tips = verts[self._tip_vertex]
        return np.concatenate([joints.reshape(-1), body.reshape(-1), tips.reshape(-1)])

    def relinearize(self, shape: np.ndarray) -> None:
        """Rest quantities and their shape Jacobian (central differences) around ``shape`` (P,)."""
        shape = np.clip(np.asarray(shape, dtype=np.float64), self.shape_low, self.shape_high)
        step = self.rig.shape_step
        base = self._rest_quantities(shape)
        jac = np.zeros((base.shape[0], shape.shape[0]))
        for k in range(shape.shape[0]):
            lo, hi = shape.copy(), shape.copy()
            lo[k], hi[k] = max(shape[k] - step, self.shape_low[k]), min(shape[k] + step, self.shape_high[k])
            jac[:, k] = (self._rest_quantities(hi) - self._rest_quantities(lo)) / (hi[k] - lo[k])
        t = lambda a: torch.as_tensor(a, dtype=self.dtype, device=self.device)  # noqa: E731
        self.base_shape = t(shape)
        self._base, self._jac = t(base), t(jac)

    def rest(self, shape: torch.Tensor):
        """Rest joints (J, 3), body points (Nb, 3) and fingertips (2, 5, 3) of ``shape`` (P,)."""
        flat = self._base + self._jac @ (shape - self.base_shape)
        J, Nb = len(self.parents), len(BODY_POINTS)
        joints = flat[: 3 * J].reshape(J, 3)
        body = flat[3 * J : 3 * (J + Nb)].reshape(Nb, 3)
        tips = flat[3 * (J + Nb) :].reshape(2, 5, 3)
        return joints - joints[:1], body - joints[:1], tips - joints[:1]

    # --- forward kinematics ------------------------------------------------------------------

    def forward(self, shape: torch.Tensor, root_pos: torch.Tensor, root_rot: torch.Tensor,
                pose: torch.Tensor) -> Posed:
        """Pose the skeleton. shape (P,); root_pos (T, 3) [m]; root_rot (T, 3, 3) world rotation of
        the root; pose (T, K, 3) axis-angle [rad] of the ``fitted`` joints (others at rest)."""
        T = root_pos.shape[0]
        J = len(self.parents)
        rest_j, rest_b, rest_tips = self.rest(shape)
        offsets = rest_j - rest_j[torch.as_tensor(np.maximum(self.parents, 0), device=self.device)]
        local = torch.eye(3, dtype=self.dtype, device=self.device).repeat(T, J, 1, 1)
        local = local.index_copy(1, torch.as_tensor(self.fitted, device=self.device), axis_angle_to_matrix(pose))
        # One tree level at a time: G_c = G_p L_c, x_c = x_p + G_p (rest_c - rest_p).
        Gs, Xs = [root_rot[:, None]], [root_pos[:, None]]
        for bones, parents in self._levels:
            Gp = Gs[-1][:, parents]
            Gs.append(Gp @ local[:, bones])
            Xs.append(Xs[-1][:, parents] + (Gp @ offsets[bones][..., None])[..., 0])
        G = torch.cat(Gs, 1)[:, self._unsort]
        X = torch.cat(Xs, 1)[:, self._unsort]
        bb = torch.as_tensor(self._body_bone, device=self.device)
        body = X[:, bb] + (G[:, bb] @ (rest_b - rest_j[bb])[..., None])[..., 0]
        hj = torch.as_tensor(self._hand_joint, device=self.device)
        hands = X[:, hj]  # (T, 2, 21, 3)
        tip_bones = hj[:, 4::4]
        tips = X[:, tip_bones] + (G[:, tip_bones] @ (rest_tips - rest_j[tip_bones])[..., None])[..., 0]
        hands = torch.cat([hands[:, :, :4], tips[:, :, :1], hands[:, :, 5:8], tips[:, :, 1:2], hands[:, :, 9:12],
                           tips[:, :, 2:3], hands[:, :, 13:16], tips[:, :, 3:4], hands[:, :, 17:20], tips[:, :, 4:5]], dim=2)
        return Posed(joints=X, rotations=G, body=body, hands=hands)

    def full_rotations(self, pose: np.ndarray, root_quat: np.ndarray) -> np.ndarray:
        """(T, J, 4) xyzw local joint rotations of a fit: root_quat (T, 4) world rotation of the
        root, pose (T, K, 3) axis-angle of the ``fitted`` joints, every other joint at rest."""
        from hahoi_batch.geometry import rotations as rot

        T = pose.shape[0]
        q = rot.identity(T, len(self.parents))
        q[:, self.fitted] = rot.from_axis_angle(pose.astype(np.float64))
        q[:, 0] = root_quat
        return q


NUM_BODY_POINTS = len(BODY_POINTS)


def sole_heights(skeleton: Skeleton, shape: np.ndarray, foot_points) -> np.ndarray:
    """Height [m] of the given body points (indices into ``BODY_POINTS``) above the lowest
    vertex of the body standing in the rest pose (its soles), for ``shape`` (P,)."""
    verts = skeleton.body.rest(np.asarray(shape)).vertices
    with torch.no_grad():
        _, body, _ = skeleton.rest(torch.as_tensor(np.asarray(shape), dtype=skeleton.dtype, device=skeleton.device))
    return body[list(foot_points), 2].cpu().numpy().astype(np.float64) - float(verts[:, 2].min())
