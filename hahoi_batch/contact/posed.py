"""Body-model vertices skinned on the contact stage's torch device.

The contact stage poses the whole body over every frame several times (the evidence for the
proposals, the penetration band, the optimisation's vertex table, QC); on the CPU the body model's
skinning is most of that time. ``DeviceBody`` wraps a body model and skins its vertices on a GPU:
Anny's linear blend skinning with all its influences, in float64 like the model, as one GEMM per
chunk of frames. Forward kinematics (a few numbers per joint) stays in numpy, in float64, as in
``bodies.anny.AnnyBody.forward``; the vertices agree with the body model's to float32 rounding
(``tests/contact/test_posed.py``).

``on_device(body, device)`` gives the wrapper only where it pays off: an Anny body and a CUDA
device. Anything else (the CPU, other body models) keeps the body model itself, so CPU results do
not change.

Shapes: T frames, J joints, V body vertices, N chosen vertices.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from hahoi_batch.geometry import rotations as rot

CHUNK = 256
"""Frames skinned per GEMM (full body, float64: ~13,700 x 256 x 3 x 8 B = 84 MB of output)."""


def on_device(body, device) -> object:
    """``DeviceBody(body, device)`` for an Anny body on a CUDA device, else ``body``."""
    device = torch.device(device)
    if device.type == "cuda" and hasattr(body, "_rest_cache_entry") and hasattr(body, "model"):
        return DeviceBody(body, device)
    return body


class DeviceBody:
    """``body`` (an ``AnnyBody``) with its vertices skinned on ``device``; every other attribute
    and method is the body's. ``forward(..., with_vertices=True)`` returns numpy like the body's;
    ``vertices`` keeps them on the device."""

    def __init__(self, body, device):
        self._body = body
        self.device = torch.device(device)
        self._weights: dict = {}  # (shape key, vertex ids key) -> (weights (N, 4J), ...)

    def __getattr__(self, name):
        return getattr(self._body, name)

    @property
    def body(self):
        """The wrapped body model."""
        return self._body

    def forward(self, shape, root_pos, joint_rot, with_vertices: bool = False):
        """As ``body.forward``; the vertices come from ``vertices``."""
        posed = self._body.forward(shape, root_pos, joint_rot)
        if not with_vertices:
            return posed
        return dataclasses.replace(posed, vertices=self.vertices(shape, root_pos, joint_rot).cpu().numpy())

    def _skin_weights(self, shape, ids) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(weights (N, 4J) float64, ref_from_rest (J, 3, 3), heads (J, 3)) on the device: the
        columns (j, b) hold W_nj r_nb (r: Anny's rest vertex), the last J columns W_nj, so that
        v_n = weights_n . [rows (j, b): column b of the bone's linear part; rows j: its translation]."""
        entry = self._body._rest_cache_entry(shape)
        key = (tuple(np.round(np.asarray(shape, np.float64).reshape(-1), 9).tolist()), None if ids is None else np.asarray(ids).tobytes())
        if key not in self._weights:
            model, dev = self._body.model, self.device
            J = len(self._body.joint_names)
            rest = entry["anny_rest_vertices"][0].to(dev, torch.float64)  # (V, 3)
            idx = model.vertex_bone_indices.to(dev).long()
            w = model.vertex_bone_weights.to(dev, torch.float64)
            if ids is not None:
                sel = torch.as_tensor(np.asarray(ids, np.int64), device=dev)
                rest, idx, w = rest[sel], idx[sel], w[sel]
            dense = torch.zeros(len(rest), J, dtype=torch.float64, device=dev).scatter_add_(1, idx, w)  # (N, J)
            weights = torch.cat([(dense[:, :, None] * rest[:, None, :]).reshape(len(rest), J * 3), dense], 1)
            if len(self._weights) > 8:
                self._weights.clear()
            self._weights[key] = (weights, entry["ref_from_rest"].to(dev, torch.float64), entry["anny_heads"].to(dev, torch.float64))
        return self._weights[key]

    def vertices(self, shape, root_pos, joint_rot, ids=None) -> torch.Tensor:
        """(T, N, 3) float32 world vertices [m] on the device, of the vertex ids ``ids`` (N,)
        (None: all V); arguments as ``body.forward``'s."""
        body, dev = self._body, self.device
        entry = body._rest_cache_entry(shape)
        root_pos = np.asarray(root_pos, np.float64)
        q = rot.normalize(np.asarray(joint_rot, np.float64))
        T, J = q.shape[:2]
        # forward kinematics, one tree level at a time, as AnnyBody.forward
        world_q = np.empty_like(q)
        joints = np.empty((T, J, 3))
        world_q[:, 0] = q[:, 0]
        joints[:, 0] = root_pos
        for bones, parents in body._levels:
            world_q[:, bones] = rot.multiply(world_q[:, parents], q[:, bones])
            joints[:, bones] = joints[:, parents] + rot.rotate(world_q[:, parents], entry["offsets"][bones])
        weights, ref_from_rest, heads = self._skin_weights(shape, ids)
        out = torch.empty((T, len(weights), 3), dtype=torch.float32, device=dev)
        for s in range(0, T, CHUNK):
            sl = slice(s, min(T, s + CHUNK))
            n = sl.stop - sl.start
            # skinning transforms [G B | x - G B h] (see AnnyBody.forward)
            linear = torch.as_tensor(rot.to_matrix(world_q[sl]), device=dev) @ ref_from_rest  # (n, J, 3, 3)
            trans = torch.as_tensor(joints[sl], device=dev) - (linear @ heads[..., None])[..., 0]  # (n, J, 3)
            # rows (j, b): linear[:, j, :, b]; rows j: trans[:, j]; columns (t, a)
            M = torch.cat([linear.permute(1, 3, 0, 2).reshape(J * 3, n * 3), trans.permute(1, 0, 2).reshape(J, n * 3)], 0)
            out[sl] = (weights @ M).reshape(-1, n, 3).transpose(0, 1).float()
        return out


def posed_vertices(body, track, ids=None, frames=None, device="cpu", chunk: int = 64) -> torch.Tensor:
    """(T', N, 3) float32 world vertices [m] on ``device`` of ``track`` (a ``BodyTrack``) in
    ``frames`` (None: all), vertex ids ``ids`` (None: all): ``DeviceBody.vertices`` when ``body``
    is one, else the body model's ``forward`` in chunks of ``chunk`` frames (the reference)."""
    root_pos, joint_rot = track.root_pos, track.joint_rot
    if frames is not None:
        root_pos, joint_rot = root_pos[frames], joint_rot[frames]
    if isinstance(body, DeviceBody):
        return body.vertices(track.shape, root_pos, joint_rot, ids).to(device)
    T = len(root_pos)
    parts = []
    for s in range(0, T, chunk):
        v = body.forward(track.shape, root_pos[s:s + chunk], joint_rot[s:s + chunk], with_vertices=True).vertices
        parts.append(v if ids is None else v[:, ids])
    V = body.rest(track.shape).vertices.shape[0] if ids is None else len(ids)
    return torch.as_tensor(np.concatenate(parts) if parts else np.zeros((0, V, 3), np.float32), device=device)


def to_object_frame(points: torch.Tensor, pos: np.ndarray, quat: np.ndarray) -> torch.Tensor:
    """World points (T, N, 3) -> object frame R^T (x - p), float64 on their device; pos (T, 3),
    quat (T, 4) xyzw the object's poses. The same arithmetic as ``proposals.to_object_frame``
    (``geometry.rotations.rotate`` by the conjugate), batched."""
    dev = points.device
    q = torch.as_tensor(np.asarray(quat, np.float64), device=dev)
    u, w = -q[:, None, :3], q[:, None, 3:]  # the conjugate's vector and scalar parts
    x = points.double() - torch.as_tensor(np.asarray(pos, np.float64), device=dev)[:, None]
    t = 2.0 * torch.linalg.cross(u.expand_as(x), x)
    return x + w * t + torch.linalg.cross(u.expand_as(t), t)
