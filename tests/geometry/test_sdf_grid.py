"""SDFGrid: node values, interpolation against exact distances, the outside rule, gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from hahoi_batch.geometry.metrics import MeshSDF
from hahoi_batch.geometry.sdf_grid import SDFGrid

R = 0.1  # sphere radius [m]
HALF = np.array([0.15, 0.10, 0.05])  # box half extents [m]
CELLS = 24  # coarse grids keep the exact-SDF build fast


def box_sdf(p: np.ndarray) -> np.ndarray:
    """Analytic signed distance of the axis-aligned box [-HALF, HALF]."""
    d = np.abs(p) - HALF
    return np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(d.max(axis=-1), 0)


@pytest.fixture(scope="module")
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=R)
    return mesh, SDFGrid.from_mesh(mesh.vertices, mesh.faces, max_cells=CELLS)


@pytest.fixture(scope="module")
def box():
    mesh = trimesh.creation.box(extents=2 * HALF)
    return mesh, SDFGrid.from_mesh(mesh.vertices, mesh.faces, max_cells=CELLS)


def inside_grid(grid: SDFGrid, n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(grid.origin, grid.upper, (n, 3))


def test_layout_covers_the_grown_box(box):
    mesh, grid = box
    h = grid.spacing
    assert h == pytest.approx((2 * HALF[0] + 0.2) / CELLS)
    extent = 2 * HALF + 0.2
    assert grid.values.dtype == np.float32 and grid.values.shape == tuple(np.ceil(extent / h).astype(int) + 1)
    assert np.all(grid.origin <= mesh.bounds[0] - 0.1 + 1e-12)
    assert np.all(grid.upper >= mesh.bounds[1] + 0.1 - 1e-12)
    assert np.all(grid.upper - grid.origin < extent + h)  # at most one cell of rounding
    np.testing.assert_allclose(grid.origin + grid.upper, 0, atol=1e-12)  # centred on the mesh box
    # An explicit cell is kept when it fits max_cells, else it grows to longest side / max_cells.
    assert SDFGrid.from_mesh(mesh.vertices, mesh.faces, cell=0.05).spacing == 0.05
    assert SDFGrid.from_mesh(mesh.vertices, mesh.faces, cell=1e-4, max_cells=8).spacing == pytest.approx(0.5 / 8)
    with pytest.raises(ValueError, match="read-only"):
        grid.values[0, 0, 0] = 1.0


def test_node_values_are_the_exact_sdf(sphere):
    mesh, grid = sphere
    i = np.random.default_rng(1).integers(0, np.array(grid.values.shape), (200, 3))
    nodes = grid.origin + grid.spacing * i
    exact = MeshSDF(mesh.vertices, mesh.faces)(nodes)
    np.testing.assert_allclose(grid.values[i[:, 0], i[:, 1], i[:, 2]], exact, atol=1e-6)
    np.testing.assert_allclose(grid.query_reference(nodes), exact, atol=1e-6)


def test_interpolation_within_a_cell_of_the_exact_distance(sphere, box):
    for (mesh, grid), analytic in ((sphere, lambda p: np.linalg.norm(p, axis=-1) - R), (box, box_sdf)):
        p = inside_grid(grid, 1000)
        got = grid.query(torch.tensor(p)).numpy()
        exact = MeshSDF(mesh.vertices, mesh.faces)(p)
        assert np.abs(got - exact).max() < grid.spacing
        # The icosphere's facets lie within 1 mm of the analytic sphere.
        assert np.abs(got - analytic(p)).max() < grid.spacing + 1e-3
        if grid is sphere[1]:  # near a smooth surface interpolation is much better than a cell
            near = np.abs(exact) < 0.02
            assert near.sum() > 50 and np.abs(got - exact)[near].max() < 0.1 * grid.spacing


def test_outside_the_grid(sphere, box):
    rng = np.random.default_rng(2)
    # Beyond a face of the box mesh (lateral offset within the face) the rule is exact.
    _, grid = box
    p = rng.uniform(-HALF, HALF, (3, 2, 40, 3))
    for axis in range(3):
        p[axis, :, :, axis] = np.array([[1], [-1]]) * (grid.upper[axis] + 0.3)
    np.testing.assert_allclose(grid.query_reference(p), box_sdf(p), atol=grid.spacing)
    # Along a sphere's axes and diagonals, 0.3 m beyond the grid, likewise.
    _, grid = sphere
    dirs = np.concatenate([np.eye(3), -np.eye(3), np.array([[1, 1, 1], [-1, 1, -1]]) / np.sqrt(3)])
    p = dirs / np.abs(dirs).max(1, keepdims=True) * grid.upper[0] + 0.3 * dirs  # box point + 0.3 m
    np.testing.assert_allclose(np.linalg.norm(p - np.clip(p, grid.origin, grid.upper), axis=1), 0.3)
    np.testing.assert_allclose(grid.query(torch.tensor(p)).numpy(), np.linalg.norm(p, axis=1) - R, atol=grid.spacing)
    # Anywhere outside: never below the distance, above it by at most the value at the box point.
    p = rng.normal(size=(500, 3))
    p *= (np.linalg.norm(grid.upper) + rng.uniform(0, 1, (500, 1))) / np.linalg.norm(p, axis=1, keepdims=True)
    true = np.linalg.norm(p, axis=1) - R
    q = np.clip(p, grid.origin, grid.upper)
    got = grid.query_reference(p)
    assert np.all(got >= true - 1e-3) and np.all(got <= true + grid.query_reference(q) + 1e-3)
    np.testing.assert_allclose(got - grid.query_reference(q), np.linalg.norm(p - q, axis=1), atol=1e-12)


def test_torch_matches_reference(sphere):
    _, grid = sphere
    p = np.random.default_rng(3).uniform(-0.6, 0.6, (300, 7, 3))  # inside and outside the grid
    ref = grid.query_reference(p)
    for dtype in (torch.float32, torch.float64):
        got = grid.query(torch.tensor(p, dtype=dtype))
        assert got.shape == (300, 7) and got.dtype == dtype
        np.testing.assert_allclose(got.numpy(), ref, atol=1e-5 if dtype == torch.float32 else 1e-12)


def test_gradcheck(sphere, box):
    rng = np.random.default_rng(4)
    for _, grid in (sphere, box):
        # Cell-interior points inside the grid (the gradient jumps across cell faces) and
        # points outside it (away from the box planes).
        cells = rng.integers(0, np.array(grid.values.shape) - 1, (6, 3))
        inside = grid.origin + grid.spacing * (cells + rng.uniform(0.2, 0.8, (6, 3)))
        outside = np.array([[0.9, 0.01, -0.02], [0.5, -0.6, 0.03], [-0.7, 0.8, -0.9]])
        p = torch.tensor(np.concatenate([inside, outside]), requires_grad=True)
        assert torch.autograd.gradcheck(grid.query, (p,), eps=1e-7, atol=1e-6)


def test_gradient_is_the_outward_normal_on_the_sphere(sphere):
    _, grid = sphere
    n = np.random.default_rng(5).normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = torch.tensor(R * n, dtype=torch.float32, requires_grad=True)
    grid.query(p).sum().backward()
    g = p.grad.numpy().astype(np.float64)
    cos = np.sum(g * n, axis=1) / np.linalg.norm(g, axis=1)
    assert cos.min() > 0.98
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=0.1)


def test_penetration_descent_ends_on_the_surface(box):
    _, grid = box
    # Not within a cell of the box's mid-plane z = 0 when z is the nearest face: the grid's
    # nodes straddle that ridge of the distance field symmetrically, so it is flat in z there.
    start = np.array([[0.05, 0.02, 0.025], [-0.1, -0.06, -0.03], [0.12, -0.02, 0.0]])
    x = torch.tensor(start, dtype=torch.float32, requires_grad=True)
    # Light momentum: Adam's default beta1 = 0.9 coasts ~10 steps past the surface, where the
    # loss (and so its pull back) is zero.
    opt = torch.optim.Adam([x], lr=1e-3, betas=(0.5, 0.999))
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, 0.99)
    depth = -box_sdf(start)
    assert np.all(depth > 0.015)
    for _ in range(300):
        opt.zero_grad()
        loss = (torch.relu(-grid.query(x)) ** 2).sum()
        loss.backward()
        opt.step()
        sched.step()
    end = x.detach().numpy().astype(np.float64)
    assert np.all(box_sdf(end) > -1e-4) and np.all(box_sdf(end) < 2e-3)  # on the surface ...
    # ... having left through the nearest face, by about the shortest way.
    assert np.all(np.linalg.norm(end - start, axis=1) < 1.1 * depth + 2e-3)


def test_dtype_device_shape_and_cache(sphere):
    _, grid = sphere
    assert grid.to("cpu", torch.float64) is grid
    tables = grid._tables(torch.device("cpu"), torch.float64)
    p = torch.zeros(2, 4, 3, dtype=torch.float64)
    out = grid.query(p)
    assert out.shape == (2, 4) and out.dtype == torch.float64 and out.device == p.device
    assert grid._tables(torch.device("cpu"), torch.float64) is tables  # no second upload
    assert grid.query(torch.zeros(0, 3)).shape == (0,)
    assert out[0, 0].item() == pytest.approx(-R, abs=grid.spacing)
    assert not grid.query(torch.zeros(5, 3)).requires_grad
    assert torch.isnan(grid.query(torch.tensor([[np.nan, 0.0, 0.0]]))).all()
    with pytest.raises(TypeError):
        grid.query(torch.zeros(3, 3, dtype=torch.int64))
    with pytest.raises(ValueError):
        grid.query(torch.zeros(3, 2))


def test_bad_input_raises():
    box = trimesh.creation.box()
    with pytest.raises(ValueError, match="vertices"):
        SDFGrid.from_mesh(np.zeros((0, 3)), np.zeros((0, 3), int))
    with pytest.raises(ValueError, match="faces"):
        SDFGrid.from_mesh(box.vertices, np.zeros((0, 3), int))
    bad = box.vertices.copy()
    bad[0, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        SDFGrid.from_mesh(bad, box.faces)
    with pytest.raises(ValueError, match="indices"):
        SDFGrid.from_mesh(box.vertices, box.faces + 100)
    with pytest.raises(ValueError, match="cell"):
        SDFGrid.from_mesh(box.vertices, box.faces, cell=0.0)
    with pytest.raises(ValueError, match="values"):
        SDFGrid(np.zeros((1, 4, 4)), np.zeros(3), 0.1)
    with pytest.raises(ValueError, match="spacing"):
        SDFGrid(np.zeros((2, 2, 2)), np.zeros(3), -1.0)
