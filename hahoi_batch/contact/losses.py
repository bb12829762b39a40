"""The loss terms of the contact optimisation, in torch, batched over frames.

Inputs are metres; every distance term returns **squared centimetres**: the paper's weights
(contact 50, penetration 20, temporal 3, PCA prior 3 per unit coefficient) balance distances of
the order of a centimetre against a unitless hand prior, which squared metres (1e-4 for a
centimetre) would drown. Every term is a mean over frames, so a weight does not depend on the
clip's length. Shapes: T frames, N body points, M object points.
"""

from __future__ import annotations

import torch

CM2 = 1.0e4
"""Square centimetres per square metre: the unit of every distance term."""


def nearest_sq(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(T, N, 3), (T, M, 3) -> (T, N) squared distance of each point of ``a`` to its nearest in ``b`` [m^2].

    The nearest neighbours are searched without autograd and the distances of the chosen pairs
    recomputed with it: the same value and (sub)gradient as a min over all pairs, without keeping
    the (T, N, M) distance table for the backward pass."""
    with torch.no_grad():
        # |a - b|^2 - |a|^2 = [a, 1] . [-2b, |b|^2]: one product of 4-vectors per pair, no (T, N, M) temporaries
        aa = torch.cat([a, torch.ones_like(a[..., :1])], -1)
        bb = torch.cat([-2.0 * b, (b * b).sum(-1, keepdim=True)], -1)
        idx = (aa @ bb.transpose(-1, -2)).argmin(-1)  # (T, N)
    nearest = torch.gather(b, -2, idx[..., None].expand(*idx.shape, b.shape[-1]))
    return ((a - nearest) ** 2).sum(-1)


def chamfer_contact(body: torch.Tensor, obj: torch.Tensor) -> torch.Tensor:
    """Bidirectional nearest-neighbour contact: body contact points (T, N, 3) onto the object's
    contact points (T, M, 3) and back; mean squared distances, summed over both directions,
    averaged over frames [cm^2]. Zero when the two sets coincide."""
    return CM2 * (nearest_sq(body, obj).mean(-1).mean() + nearest_sq(obj, body).mean(-1).mean())


def sdf_contact(sdf: torch.Tensor) -> torch.Tensor:
    """Body contact points on the surface: mean over frames of the mean squared signed distance of
    the points (T, N) [cm^2]. Zero when every point lies on the surface, inside or out."""
    return CM2 * (sdf * sdf).mean(-1).mean()


def penetration(sdf: torch.Tensor) -> torch.Tensor:
    """The paper's penetration: sum over points of max(0, -sdf)^2, averaged over frames; sdf (T, N) [cm^2]."""
    return CM2 * (torch.relu(-sdf) ** 2).sum(-1).mean()


def floor(height: torch.Tensor) -> torch.Tensor:
    """Points (T, N) below the floor (world z = 0): sum of max(0, -z)^2, averaged over frames
    [cm^2]; height: the points' world z [m]. Zero for an object on or above the floor."""
    return CM2 * (torch.relu(-height) ** 2).sum(-1).mean()


def repulsion(sdf: torch.Tensor, clearance: float) -> torch.Tensor:
    """Points (T, N) that should not touch kept ``clearance`` [m] off the surface: sum of
    max(0, clearance - sdf)^2, averaged over frames [cm^2]."""
    return CM2 * (torch.relu(clearance - sdf) ** 2).sum(-1).mean()


def coverage(obj: torch.Tensor, hand: torch.Tensor) -> torch.Tensor:
    """Each proposed object contact point (T, M, 3) has a hand point (T, N, 3) near: mean squared
    one-sided nearest-neighbour distance, averaged over frames [cm^2]."""
    return CM2 * nearest_sq(obj, hand).mean(-1).mean()


def temporal(x: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """Squared second differences along frames of ``scale * x`` (T, ...): summed over the other
    axes, averaged over frames (``scale=CM2 ** 0.5`` for positions in metres: cm^2). Zero for motion
    at constant velocity; 0 for fewer than 3 frames."""
    if x.shape[0] < 3:
        return x.sum() * 0.0
    acc = (x[2:] - 2.0 * x[1:-1] + x[:-2]) * scale
    return (acc * acc).reshape(acc.shape[0], -1).sum(-1).mean()


def drift(x: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """Squared first differences along frames of ``scale * x`` (T, ...): summed over the other
    axes, averaged over frames. On a correction (an offset from tau0) it says the correction
    changes slowly, as a tracker's bias does; 0 for a constant correction or fewer than 2 frames."""
    if x.shape[0] < 2:
        return x.sum() * 0.0
    step = (x[1:] - x[:-1]) * scale
    return (step * step).reshape(step.shape[0], -1).sum(-1).mean()


def pca_prior(coeffs: torch.Tensor, stdev: torch.Tensor) -> torch.Tensor:
    """Hand-pose prior: squared Mahalanobis norm of PCA coefficients (T, ..., K) with per-component
    standard deviations (K,), summed over components, averaged over the rest."""
    z = coeffs / stdev
    return (z * z).sum(-1).mean()


def image_plane(displacement: torch.Tensor, ray: torch.Tensor) -> torch.Tensor:
    """Anchor: mean squared displacement (T, M, 3) [m] perpendicular to the unit viewing rays
    (T, 3), the part of a move the camera sees; the move along the ray is free [cm^2]."""
    along = (displacement * ray[:, None]).sum(-1, keepdim=True) * ray[:, None]
    perp = displacement - along
    return CM2 * (perp * perp).sum(-1).mean()
