"""A signed-distance grid of an object mesh, queried by trilinear interpolation in torch.

``SDFGrid`` samples the exact signed distance of ``geometry.metrics.MeshSDF`` (negative inside,
positive outside, metres) at the nodes of a regular grid in the object's canonical frame, and
interpolates it at query points with a differentiable, batched torch function. It serves the
contact optimisation: penetration sum max(0, -sdf)^2 of body vertices and contact distance |sdf|
of hand vertices, over points of shape (T, N, 3) for hundreds of iterations.

Query rule. Inside the grid box the value is the trilinear interpolant of the node values (exact
at nodes, continuous, piecewise smooth: the gradient jumps across cell faces). Outside, the point
p is projected onto the box (q, the nearest box point) and the value is sdf_grid(q) + |p - q|:
continuous across the box, gradient (p - q) / |p - q| along the clamped axes pointing away from
the box (descent moves points back towards it). For a closed mesh inside the box this is never
below the true distance (1-Lipschitz: sdf(p) <= sdf(q) + |p - q|) up to the interpolation error,
and over-estimates by at most sdf(q) (as sdf(p) >= |p - q|); it is exact where p - q is along the
surface normal at q's closest point, e.g. beyond a box mesh's face or along a sphere's axes.

Cost (CPU, torch 2.13, measured on a shared 2-core machine under load, best of 15 runs):

* build, 64 cells along the longest side (up to 65^3 = 274,625 nodes, each an exact ``MeshSDF``
  distance): ~1.6 s for a box (12 faces, 65 x 53 x 40 nodes), ~12-16 s for an icosphere of 1,280
  faces (65^3 nodes); the cost grows with the node count (cells^3) and with the faces near each
  node. Build once per object.
* query, forward + backward of 600,000 float32 points (T=300, N=2,000) through
  sum(max(0, -sdf)^2), one torch thread: ~65 ms with the kernel below (forward alone, no
  gradient: ~37 ms), against ~120 ms with ``torch.nn.functional.grid_sample`` (5-D, trilinear,
  align_corners=True) plus autograd and ~120 ms with autograd through a hand-written gather of
  the 8 corners. On the loaded machine two torch threads were slower (0.13-0.5 s), not faster.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch


class _Tables(NamedTuple):
    """Torch copies of a grid on one (device, dtype)."""

    coef: torch.Tensor  # (8, cells) trilinear polynomial coefficients per cell, see ``_coefficients``
    origin: torch.Tensor  # (3, 1) [m]
    top: torch.Tensor  # (3, 1) last node index per axis (X-1, Y-1, Z-1), as floats
    strides: torch.Tensor  # (3, 1) int64 cell-index strides


@dataclass(frozen=True, eq=False)
class SDFGrid:
    """A signed-distance grid in an object's frame (negative inside, positive outside).

    values: (X, Y, Z) float32 signed distance [m] at the grid nodes, X, Y, Z >= 2; node (i, j, k)
        lies at origin + spacing * (i, j, k).
    origin: (3,) float64 position [m] of node (0, 0, 0) in the object frame.
    spacing: node spacing [m] (cubic cells).

    The arrays are stored read-only, so that the torch copies cached per (device, dtype) (see
    ``to``) stay valid.
    """

    values: np.ndarray
    origin: np.ndarray
    spacing: float
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        values = np.array(self.values, dtype=np.float32, order="C")
        origin = np.array(self.origin, dtype=np.float64).reshape(-1)
        spacing = float(self.spacing)
        if values.ndim != 3 or min(values.shape) < 2:
            raise ValueError(f"values must be (X, Y, Z) with at least 2 nodes per axis, got {values.shape}")
        if not np.all(np.isfinite(values)):
            raise ValueError("values must be finite")
        if origin.shape != (3,) or not np.all(np.isfinite(origin)):
            raise ValueError(f"origin must be 3 finite numbers, got {self.origin!r}")
        if not (np.isfinite(spacing) and spacing > 0):
            raise ValueError(f"spacing must be positive and finite, got {self.spacing!r}")
        values.flags.writeable = False
        origin.flags.writeable = False
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "spacing", spacing)

    # --- construction ---------------------------------------------------------------------------

    @classmethod
    def from_mesh(
        cls,
        vertices: np.ndarray,
        faces: np.ndarray,
        cell: float | None = None,
        max_cells: int = 64,
        margin: float = 0.10,
    ) -> "SDFGrid":
        """Grid of a closed triangle mesh's exact signed distance (``metrics.MeshSDF``).

        vertices: (V, 3) [m] in the object frame; faces: (F, 3) int.
        cell: node spacing [m]; default: the longest side of the grown box / ``max_cells``.
        max_cells: cap on the cells along every axis, applied to an explicit ``cell`` too (the
            cell grows to longest side / max_cells), bounding the build cost (cells^3 nodes).
        margin: the mesh's bounding box is grown by this [m] on every side; the grid is centred
            on the grown box and covers it (sides rounded up to whole cells).
        Raises ValueError for an empty mesh, non-finite vertices, bad face indices or parameters.
        The sign is meaningful only for a closed mesh (``MeshSDF.watertight``).
        """
        from hahoi_batch.geometry.metrics import MeshSDF

        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise ValueError(f"vertices must be a non-empty (V, 3) array, got shape {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"faces must be a non-empty (F, 3) array, got shape {f.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("vertices must be finite")
        if not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"faces must be integer indices into the {len(v)} vertices")
        max_cells = int(max_cells)
        if max_cells < 1:
            raise ValueError(f"max_cells must be >= 1, got {max_cells}")
        if not (np.isfinite(margin) and margin >= 0):
            raise ValueError(f"margin must be >= 0, got {margin!r}")
        if cell is not None and not (np.isfinite(cell) and cell > 0):
            raise ValueError(f"cell must be positive, got {cell!r}")

        lo, hi = v.min(axis=0) - margin, v.max(axis=0) + margin
        extent = hi - lo
        longest = float(extent.max())
        if longest <= 0:
            raise ValueError("the mesh is a single point and margin is 0: no grid to build")
        h = longest / max_cells if cell is None else max(float(cell), longest / max_cells)
        # 1e-9 absorbs rounding so that an exact multiple of the cell does not gain a cell.
        cells = np.maximum(np.ceil(extent / h - 1e-9), 1).astype(np.int64)
        origin = 0.5 * (lo + hi) - 0.5 * h * cells
        axes = [origin[a] + h * np.arange(cells[a] + 1) for a in range(3)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        values = MeshSDF(v, f)(nodes.reshape(-1, 3)).reshape(nodes.shape[:-1])
        return cls(values.astype(np.float32), origin, h)

    # --- torch ------------------------------------------------------------------------------------

    @property
    def upper(self) -> np.ndarray:
        """(3,) position [m] of the last node (X-1, Y-1, Z-1): the grid box is [origin, upper]."""
        return self.origin + self.spacing * (np.asarray(self.values.shape) - 1)

    def to(self, device=None, dtype: torch.dtype = torch.float32) -> "SDFGrid":
        """Uploads the grid to ``device`` (default CPU) as ``dtype`` and returns self.

        The torch copy (the per-cell trilinear coefficients: 8 numbers per cell, ~8 MB for 64^3
        float32 cells) is cached per (device, dtype); ``query`` uses (and fills) the same cache for
        the points' device and dtype, so repeated queries do not upload again. Calling this first
        just moves the upload out of the first query.
        """
        # A tensor's device carries its index ("cuda" -> "cuda:0"), as the points' device will.
        self._tables(torch.empty(0, device=device).device, dtype)
        return self

    def _tables(self, device: torch.device, dtype: torch.dtype) -> _Tables:
        key = (device, dtype)
        tables = self._cache.get(key)
        if tables is None:
            shape = self.values.shape
            # np.array copies: torch warns about (and must not alias) the read-only arrays.
            def as_t(a):
                return torch.from_numpy(np.array(a, dtype=np.float64)).to(device=device, dtype=dtype)

            tables = _Tables(
                coef=as_t(_coefficients(self.values)),
                origin=as_t(self.origin[:, None]),
                top=as_t(np.asarray(shape, dtype=np.float64)[:, None] - 1),
                strides=torch.tensor([[(shape[1] - 1) * (shape[2] - 1)], [shape[2] - 1], [1]], device=device),
            )
            self._cache[key] = tables
        return tables

    def query(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance [m] at object-frame points, differentiable w.r.t. the points.

        points: (..., 3) float tensor [m], any device. Returns (...,) of the points' dtype and
        device (the grid is cast to them, cached). Rule (see the module docstring): trilinear
        inside the grid box, sdf(nearest box point) + distance to the box outside. The gradient is
        computed in the forward pass (only when the points require it) and is first-order only.
        Non-finite points give non-finite values.
        """
        if not torch.is_tensor(points) or not points.is_floating_point():
            raise TypeError("points must be a floating-point torch tensor")
        if points.shape[-1:] != (3,):
            raise ValueError(f"points must have shape (..., 3), got {tuple(points.shape)}")
        tables = self._tables(points.device, points.dtype)
        return _GridSDF.apply(points, tables, self.spacing)

    def query_reference(self, points: np.ndarray) -> np.ndarray:
        """The same rule as ``query`` in plain float64 numpy, from the 8 node values of each cell
        (no gradient): points (..., 3) [m] -> (...,) float64 [m]."""
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError(f"points must have shape (..., 3), got {p.shape}")
        q = np.clip(p, self.origin, self.upper)
        u = (q - self.origin) / self.spacing
        top = np.asarray(self.values.shape) - 1
        i = np.clip(np.floor(u), 0, top - 1).astype(np.int64)
        f = u - i
        out = np.zeros(p.shape[:-1])
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    w = (
                        (f[..., 0] if dx else 1 - f[..., 0])
                        * (f[..., 1] if dy else 1 - f[..., 1])
                        * (f[..., 2] if dz else 1 - f[..., 2])
                    )
                    out += w * self.values[i[..., 0] + dx, i[..., 1] + dy, i[..., 2] + dz]
        return out + np.linalg.norm(p - q, axis=-1)


def _coefficients(values: np.ndarray) -> np.ndarray:
    """(X, Y, Z) node values -> (8, (X-1)(Y-1)(Z-1)) float64 coefficients a of each cell's
    trilinear polynomial a0 + a1 x + a2 y + a3 z + a4 xy + a5 xz + a6 yz + a7 xyz in the cell's
    local coordinates (x, y, z) in [0, 1]^3. One gather of 8 numbers per point then gives the
    value and its gradient with a few multiply-adds."""
    v = np.asarray(values, dtype=np.float64)
    X, Y, Z = v.shape
    corners = [(dx, dy, dz) for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
    c = {k: v[k[0] : X - 1 + k[0], k[1] : Y - 1 + k[1], k[2] : Z - 1 + k[2]].reshape(-1) for k in corners}
    return np.stack(
        [
            c[0, 0, 0],
            c[1, 0, 0] - c[0, 0, 0],
            c[0, 1, 0] - c[0, 0, 0],
            c[0, 0, 1] - c[0, 0, 0],
            c[1, 1, 0] - c[1, 0, 0] - c[0, 1, 0] + c[0, 0, 0],
            c[1, 0, 1] - c[1, 0, 0] - c[0, 0, 1] + c[0, 0, 0],
            c[0, 1, 1] - c[0, 1, 0] - c[0, 0, 1] + c[0, 0, 0],
            c[1, 1, 1] - c[1, 1, 0] - c[1, 0, 1] - c[0, 1, 1] + c[1, 0, 0] + c[0, 1, 0] + c[0, 0, 1] - c[0, 0, 0],
        ]
    )


class _GridSDF(torch.autograd.Function):
    """points (..., 3) -> (...,) signed distance; the gradient comes out of the forward pass (a
    few more multiply-adds on the gathered coefficients) and backward is one multiply: about half
    the CPU time of autograd through ``grid_sample`` or through a hand-written corner gather."""

    @staticmethod
    def forward(ctx, points: torch.Tensor, t: _Tables, spacing: float):
        shape = points.shape[:-1]
        p = points.detach().reshape(-1, 3).T  # (3, N): per-axis rows are contiguous after the ops
        inv_h = 1.0 / spacing
        u = (p - t.origin) * inv_h  # node coordinates
        uc = torch.minimum(u.clamp(min=0), t.top)  # nearest point of the box
        i0 = torch.minimum(torch.floor(uc), t.top - 1)  # the last node belongs to the last cell
        fx, fy, fz = uc - i0
        # The clamp keeps NaN points from indexing out of range (their value stays NaN via f).
        cell = (i0.long() * t.strides).sum(0).clamp_(0, t.coef.shape[1] - 1)
        a0, a1, a2, a3, a4, a5, a6, a7 = t.coef.index_select(1, cell)
        # Horner-style evaluation sharing the partial derivatives.
        fyz = fy * fz
        gx = a1 + a4 * fy + a5 * fz + a7 * fyz  # d/dx
        tz = a3 + a6 * fy
        value = a0 + a2 * fy + tz * fz + gx * fx
        off = (u - uc) * spacing  # p - q [m]; zero on the axes where p is inside the box
        dist = off.square().sum(0).sqrt()
        if ctx.needs_input_grad[0]:
            gy = a2 + a6 * fz + (a4 + a7 * fz) * fx
            gz = tz + (a5 + a7 * fy) * fx
            grad = torch.stack([gx, gy, gz]) * inv_h
            # Clamped axes: the interpolant is constant there, the distance term takes over.
            grad = torch.where(off == 0, grad, off / dist.clamp_min(torch.finfo(dist.dtype).tiny))
            ctx.save_for_backward(grad)
        ctx.shape = shape
        return (value + dist).reshape(shape)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        (grad,) = ctx.saved_tensors
        return (grad * grad_out.reshape(1, -1)).T.reshape(*ctx.shape, 3), None, None
