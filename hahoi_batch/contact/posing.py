"""Differentiable posing of a few body vertices when a few joints turn: the part of the body model
the contact optimisation moves (arms, wrists, fingers), in torch, batched over frames.

Everything else of the body stays at tau0. Forward kinematics is re-run only for the joints below
the free ones (``x_c = x_p + G_p (rest_c - rest_p)``, ``G_c = G_p L_c``, the convention of
``bodies.base``), and the chosen vertices are skinned with the rest body's linear blend skinning
(``v = sum_k w_k (G_k (v_rest - rest_k) + x_k)``). The body model's own vertices can differ from
that blend by a few millimetres (Anny skins with more influences than ``RestBody`` keeps), so the
difference at tau0 is added back as a constant: at tau0 the posed vertices are the model's exactly,
and a small turn moves them as the blend does.

Shapes: T frames, J joints, F free joints, N posed vertices, K skinning influences.
"""

from __future__ import annotations

import numpy as np
import torch

from hahoi_batch.fitting.skeleton import axis_angle_to_matrix
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.structures import BodyTrack


def _mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Products of many 3x3 matrices (..., 3, 3) @ (..., 3, 3), as broadcast multiply-adds: on the
    CPU a batched matmul of 3x3 blocks costs far more than the arithmetic."""
    return (a[..., :, :, None] * b[..., None, :, :]).sum(-2)


def _mv(a: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) @ (..., 3) as a broadcast multiply-add."""
    return (a * v[..., None, :]).sum(-1)


def matrix_to_axis_angle(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 3) axis-angle [rad] (through quaternions, numpy)."""
    q = rot.normalize(rot.from_matrix(m.detach().cpu().numpy().astype(np.float64)))
    return torch.as_tensor(rot.to_axis_angle(q), dtype=m.dtype, device=m.device)


class BodyPosing:
    """Posed positions of ``vertices`` (and of every joint) with new local rotations of ``free``.

    body: the ``BodyModel``; track: tau0's ``BodyTrack`` (T frames); free: (F,) joint indices whose
    local rotation the caller sets; vertices: (N,) vertex indices to pose; rest_vertices0: (T, N, 3)
    the body model's posed vertices at tau0 (None: computed here).
    """

    def __init__(self, body, track: BodyTrack, free, vertices, device="cpu", dtype=torch.float32,
                 vertices0: np.ndarray | None = None):
        self.device, self.dtype = torch.device(device), dtype
        self.free = np.asarray(free, np.int64)
        self.vertices = np.asarray(vertices, np.int64)
        parents = np.asarray(body.parents)
        J = len(parents)
        rest = body.rest(track.shape)
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype, device=self.device)  # noqa: E731

        posed = body.forward(track.shape, track.root_pos, track.joint_rot, with_vertices=vertices0 is None)
        world = rot.to_matrix(posed.joint_world_quat.astype(np.float64))
        self.world0 = t(world)  # (T, J, 3, 3)
        self.joints0 = t(posed.joints)  # (T, J, 3)
        self.local0 = t(rot.to_matrix(rot.normalize(track.joint_rot.astype(np.float64))))  # (T, J, 3, 3)
        self.free_local0 = self.local0[:, self.free]  # (T, F, 3, 3)

        # The joints whose frames change: the free ones and everything below them, by tree level.
        moved = np.zeros(J, bool)
        moved[self.free] = True
        for j in range(1, J):
            moved[j] |= moved[parents[j]]
        depth = np.zeros(J, np.int64)
        for j in range(1, J):
            depth[j] = depth[parents[j]] + 1
        slot = {int(j): k for k, j in enumerate(self.free)}
        self._levels = []
        for d in np.unique(depth[moved]):
            c = np.flatnonzero(moved & (depth == d))
            is_free = np.array([int(j) in slot for j in c])
            self._levels.append((torch.as_tensor(c, device=self.device), torch.as_tensor(parents[c], device=self.device),
                                 torch.as_tensor([slot.get(int(j), -1) for j in c], device=self.device), bool(is_free.any()),
                                 torch.as_tensor(is_free, device=self.device)))
        offsets = rest.joints - rest.joints[np.maximum(parents, 0)]
        self._offsets = t(offsets)  # (J, 3)

        # Linear blend skinning as one GEMM per frame over the joints that skin these vertices (a few
        # dozen): v_n = sum_j W_nj (G_j (r_n - rest_j) + x_j) = sum_j [W_nj r_n, W_nj] . [G_j^T ; c_j]
        # with c_j = x_j - G_j rest_j, so the rest vertices r_n fold into the weights and the product
        # gives the vertices directly, instead of per-vertex matrices applied after.
        idx, w = rest.skin_indices[self.vertices], rest.skin_weights[self.vertices]  # (N, K)
        used = np.unique(idx)
        N, U = len(self.vertices), len(used)
        dense = np.zeros((N, U), np.float64)
        np.add.at(dense, (np.arange(N)[:, None].repeat(idx.shape[1], 1), np.searchsorted(used, idx)), w)
        r = rest.vertices[self.vertices].astype(np.float64)  # (N, 3)
        weights = np.concatenate([(dense[:, :, None] * r[:, None, :]).reshape(N, U * 3), dense], 1)  # (N, 4U)
        self._skin_joints = torch.as_tensor(used, dtype=torch.long, device=self.device)
        self._skin_w = t(weights.astype(np.float32))  # (N, 4U): columns (j, b) for G_j[:, b], then j for c_j
        self._rest_j = t(rest.joints[used])  # (U, 3)
        v0 = posed.vertices[:, self.vertices] if vertices0 is None else vertices0
        with torch.no_grad():
            blend0 = self._skin(self.world0, self.joints0)
        self._residual = t(v0) - blend0  # the model's own skinning minus the blend, at tau0

    def _skin(self, world: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
        """world (T, J, 3, 3), joints (T, J, 3) -> the blend's vertices (T, N, 3)."""
        G = world[:, self._skin_joints]  # (T, U, 3, 3)
        c = joints[:, self._skin_joints] - _mv(G, self._rest_j)  # (T, U, 3)
        T, U = G.shape[:2]
        # rows (j, b) hold G_j[:, b] (column b of G_j), then rows j hold c_j: (T, 4U, 3)
        M = torch.cat([G.transpose(-1, -2).reshape(T, U * 3, 3), c], 1)
        # one GEMM over all frames: (N, 4U) @ (4U, T * 3)
        v = self._skin_w @ M.transpose(0, 1).reshape(4 * U, T * 3)
        return v.reshape(-1, T, 3).transpose(0, 1)

    def forward(self, free_local: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """free_local: (T, F, 3, 3) local rotations of the free joints -> (vertices (T, N, 3) [m],
        joints (T, J, 3) [m]), differentiable in ``free_local``."""
        world, joints = self.world0.clone(), self.joints0.clone()
        for c, p, k, any_free, is_free in self._levels:
            local = self.local0[:, c]
            if any_free:
                local = torch.where(is_free[None, :, None, None], free_local[:, k.clamp(min=0)], local)
            Gp = world[:, p]
            world[:, c] = _mm(Gp, local)
            joints[:, c] = joints[:, p] + _mv(Gp, self._offsets[c])
        return self._skin(world, joints) + self._residual, joints

    def rotations(self, axis_angle: torch.Tensor, free: slice = slice(None)) -> torch.Tensor:
        """(T, F', 3) axis-angle turns [rad] of the free joints ``free`` applied after tau0's local
        rotations -> (T, F', 3, 3)."""
        return _mm(self.free_local0[:, free], axis_angle_to_matrix(axis_angle))


def with_local_rotations(track: BodyTrack, body, free, local: np.ndarray) -> BodyTrack:
    """tau0's ``BodyTrack`` with new local rotations (T, F, 3, 3) of the joints ``free``; joint
    positions and hand points by the body model's forward kinematics."""
    q = track.joint_rot.astype(np.float64).copy()
    q[:, np.asarray(free, np.int64)] = rot.normalize(rot.from_matrix(np.asarray(local, np.float64)))
    q = rot.normalize(q).astype(np.float32)
    posed = body.forward(track.shape, track.root_pos, q)
    return BodyTrack(shape=track.shape, root_pos=track.root_pos, root_quat=q[:, 0].copy(), joint_rot=q,
                     joint_pos=posed.joints, hand_pos=posed.hand_pos)
