"""Object collision geometry: convex decomposition (CoACD), hull limits, coverage, mass properties.

The paper's limits are <= 32 hulls and <= 64 vertices per hull (``CollisionConfig``). CoACD is run
with those limits (``max_convex_hull``, and ``max_ch_vertex`` with decimation on) and a fixed seed;
the result is then checked, and a hull still over the vertex limit is replaced by the convex hull
of a farthest-point subset of its vertices.
"""

from __future__ import annotations

import functools

import numpy as np
import trimesh
import warp as wp

from hahoi_batch.stages.physics.config import CollisionConfig
from hahoi_batch.structures import DEFAULT_OBJECT_DENSITY, ObjectMesh

Hull = tuple[np.ndarray, np.ndarray]
"""A convex piece: vertices (H, 3) float32 [m] and outward-wound triangles (G, 3) int32."""


# --- inside tests -------------------------------------------------------------------------------


@wp.kernel
def _winding_inside_kernel(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), inside: wp.array(dtype=wp.int32)):
    i = wp.tid()
    q = wp.mesh_query_point_sign_winding_number(mesh, points[i], 1.0e6)
    inside[i] = wp.where(q.result and q.sign < 0.0, 1, 0)


def points_inside_mesh(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, device: str = "cpu") -> np.ndarray:
    """(N,) bool: which points (N, 3) lie inside the triangle mesh (vertices (V, 3), faces (F, 3)).

    Uses the generalised winding number (robust to small holes and to overlapping parts, as in a
    chair made of touching boxes). Runs on Warp's ``device`` (CPU by default).
    """
    points = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    mesh = wp.Mesh(
        points=wp.array(np.ascontiguousarray(vertices, dtype=np.float32), dtype=wp.vec3, device=device),
        indices=wp.array(np.ascontiguousarray(faces, dtype=np.int32).reshape(-1), dtype=wp.int32, device=device),
        support_winding_number=True,
    )
    inside = wp.zeros(len(points), dtype=wp.int32, device=device)
    wp.launch(
        _winding_inside_kernel,
        dim=len(points),
        inputs=[mesh.id, wp.array(points, dtype=wp.vec3, device=device), inside],
        device=device,
    )
    return inside.numpy().astype(bool)


def points_inside_hulls(hulls: list[Hull], points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """(N,) bool: which points (N, 3) lie inside at least one convex hull."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    inside = np.zeros(len(points), dtype=bool)
    for v, _ in hulls:
        eq = ConvexHull(np.asarray(v, dtype=np.float64)).equations  # (K, 4): n . x + d <= 0 inside
        todo = ~inside
        inside[todo] = np.all(points[todo] @ eq[:, :3].T + eq[:, 3] <= tol, axis=1)
    return inside


# --- decomposition ----------------------------------------------------------------------------


def ConvexHull(points: np.ndarray):  # noqa: N802
    # scipy is imported here, not at module load: the GPU step never builds hulls (they come prepared)
    from scipy.spatial import ConvexHull as _ConvexHull

    return _ConvexHull(points)


@functools.cache
def _quiet_coacd() -> None:
    import coacd

    coacd.set_log_level("error")


def _hull(points: np.ndarray) -> Hull:
    """Convex hull of points as outward-wound triangles over its own (used) vertices."""
    points = np.asarray(points, dtype=np.float64)
    h = ConvexHull(points)
    used = np.unique(h.simplices)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    faces = remap[h.simplices]
    v = points[used]
    # Orient every triangle outward: its normal agrees with the facet plane's normal.
    tri = v[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("ij,ij->i", normal, h.equations[:, :3]) < 0
    faces[flip] = faces[flip][:, ::-1]
    return v.astype(np.float32), faces.astype(np.int32)


def _farthest_points(points: np.ndarray, k: int) -> np.ndarray:
    """k points of ``points`` by farthest-point sampling from the one farthest from the centroid."""
    points = np.asarray(points, dtype=np.float64)
    chosen = [int(np.argmax(np.linalg.norm(points - points.mean(axis=0), axis=1)))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(k - 1):
        i = int(np.argmax(dist))
        chosen.append(i)
        dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=1))
    return points[chosen]


def limit_hull_vertices(vertices: np.ndarray, max_vertices: int) -> Hull:
    """The convex hull of ``vertices``, with at most ``max_vertices`` vertices (a farthest-point
    subset of the hull's vertices when it has more; the result lies inside the original hull)."""
    v, f = _hull(vertices)
    k = max_vertices
    while len(v) > max_vertices:
        v, f = _hull(_farthest_points(v, k))
        k -= 1  # the hull of k points has <= k vertices, so this terminates at once in practice
    return v, f


def decompose(
    mesh: ObjectMesh,
    max_hulls: int = 32,
    max_hull_vertices: int = 64,
    config: CollisionConfig | None = None,
) -> list[Hull]:
    """Convex decomposition of the object mesh (object frame) with CoACD.

    Returns at most ``max_hulls`` convex pieces, each with at most ``max_hull_vertices`` vertices
    (checked; simplified with ``limit_hull_vertices`` where CoACD overshoots). Deterministic for a
    given mesh and ``config.seed``. ``config`` supplies CoACD's threshold, resolutions and seed.
    """
    import coacd

    config = config or CollisionConfig()
    _quiet_coacd()
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32)),
        threshold=config.threshold,
        max_convex_hull=max_hulls,
        preprocess_mode="auto",
        preprocess_resolution=config.preprocess_resolution,
        resolution=config.resolution,
        decimate=True,
        max_ch_vertex=max_hull_vertices,
        seed=config.seed,
    )
    hulls = []
    for v, _ in parts:
        if len(v) < 4 or np.linalg.matrix_rank(np.asarray(v) - np.mean(v, axis=0), tol=1e-9) < 3:
            continue  # degenerate (flat) piece: no volume to collide with
        hulls.append(limit_hull_vertices(v, max_hull_vertices))
    if not hulls:
        hulls = [limit_hull_vertices(mesh.vertices, max_hull_vertices)]
    if len(hulls) > max_hulls:  # CoACD honours max_convex_hull; keep the largest if not
        vol = [ConvexHull(v).volume for v, _ in hulls]
        hulls = [hulls[i] for i in np.argsort(vol)[::-1][:max_hulls]]
    return hulls


def coverage(mesh: ObjectMesh, hulls: list[Hull], samples: int = 200_000, seed: int = 0) -> float:
    """Share of the mesh's volume covered by the union of the hulls, in [0, 1].

    Samples ``samples`` points uniformly in the mesh's bounding box (seeded) and returns
    |inside mesh and inside some hull| / |inside mesh|.
    """
    rng = np.random.default_rng(seed)
    v = np.asarray(mesh.vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    points = rng.uniform(lo, hi, size=(samples, 3))
    in_mesh = points_inside_mesh(v, mesh.faces, points)
    if not in_mesh.any():
        return 0.0
    in_hull = points_inside_hulls(hulls, points[in_mesh])
    return float(in_hull.mean())


# --- mass properties ----------------------------------------------------------------------------


def mass_properties(mesh: ObjectMesh, density: float = DEFAULT_OBJECT_DENSITY) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass [kg], centre of mass (3,) [m] and inertia (3, 3) about the centre of mass [kg m^2] of
    the (closed) object mesh. ``mesh.mass`` overrides the mass (the inertia is scaled to it);
    otherwise mass = volume x density. Falls back to the convex hull for non-watertight meshes."""
    tm = trimesh.Trimesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces), process=False)
    if not tm.is_volume:
        tm = tm.convex_hull
    if tm.volume < 0:
        tm.invert()
    volume = float(abs(tm.volume))
    if volume <= 0:
        raise ValueError("object mesh has no volume")
    tm.density = 1.0
    unit_inertia = np.asarray(tm.moment_inertia, dtype=np.float64)  # about the centre of mass, density 1
    com = np.asarray(tm.center_mass, dtype=np.float64)
    mass = float(mesh.mass) if mesh.mass is not None else density * volume
    return mass, com, unit_inertia * (mass / volume)
