"""Canonical object meshes as ``hahoi_batch.structures.ObjectMesh``: user templates
(:func:`load_template`) and parametric primitives (:func:`primitive_mesh`).

Object frame (both): metres, origin at the centre of mass of the solid (uniform density, the
volume centroid of the closed mesh), axes as in the template file; primitives are z-up with their
bottom at ``z = -(height of the centre of mass above the bottom)`` so they rest flat on a floor.
``ObjectMesh.scale`` is 1.0 (the unit conversion is applied to the vertices; a fitted metric scale
is a later step) and ``hulls`` is left empty (convex decomposition is the physics stage's job).

Template repair (:func:`load_template`), in order:

1. load any format trimesh reads (OBJ, PLY, STL, GLB/GLTF, OFF, ...); a scene is flattened into one
   mesh with each node's transform applied; visuals (UVs, colours, normals) are dropped;
2. scale to metres (``unit`` "m", "cm" or "mm") and check the size: a largest extent below 5 mm or
   above 5 m is an ``InputError`` that suggests the sidecar's ``object.template_unit``;
3. clean: merge vertices at equal positions (formats split them at UV / normal seams), drop
   degenerate (zero-area) and duplicate faces and unreferenced vertices. ``watertight_input`` in
   the report is whether the mesh is closed at this point;
4. fix the winding (consistent face orientation, per connected body, outward normals);
5. if not watertight: fill each hole (boundary loop) with a fan of triangles around the loop's
   centroid (exact for planar convex holes, an approximation for others) -> ``"filled"``;
6. if still not a closed, consistently oriented mesh of positive volume (non-manifold edges,
   self-overlapping fills, ...): replace it by its convex hull -> ``"convex_hull"`` (always
   closed; loses concavities, e.g. a mug's inside);
7. translate so that the volume centroid is at the origin.

Primitives (:func:`primitive_mesh`, dims in metres): "box" (x, y, z full sizes), "cylinder"
(radius, height; axis z; 32 segments), "chair" (width x, depth y, seat height, back height:
seat slab, four square legs, backrest at the rear +y, front -y), "table" (width x, depth y,
height: top slab, four square legs). Chair and table are unions of axis-aligned boxes built
exactly, as one closed manifold mesh, by extracting the boundary of the parts' occupancy on the
rectilinear grid of all box bounds (:func:`box_union`). This needs no boolean backend (trimesh's
``boolean.union`` requires manifold3d or Blender, neither of which is installed); the parts touch
without overlapping, so the volume and centre of mass are exact.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from hahoi_batch.structures import ObjectMesh
from hahoi_batch.video import InputError

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}  # metres per template unit
MIN_EXTENT = 0.005  # [m] smallest plausible largest extent of a template
MAX_EXTENT = 5.0  # [m] largest plausible largest extent of a template
PRIMITIVES = ("box", "cylinder", "chair", "table")
CYLINDER_SEGMENTS = 32
_DIMS = {"box": 3, "cylinder": 2, "chair": 4, "table": 3}
_DIM_NAMES = {
    "box": "x, y, z",
    "cylinder": "radius, height",
    "chair": "width, depth, seat height, back height",
    "table": "width, depth, height",
}


# --- templates ----------------------------------------------------------------------------------


def load_template(path, unit: str = "m", category: str = "object",
                  mass: float | None = None) -> tuple[ObjectMesh, dict]:
    """Load, convert and repair a template mesh file (module docstring for the steps).

    unit: the file's length unit, "m", "cm" or "mm". category: stored in the mesh.
    mass: [kg] or None (= volume x density, later).
    Returns (mesh, report), report = {"watertight_input": bool, "repaired": "none" | "filled" |
    "convex_hull", "extent_m": [x, y, z] bounding box size [m], "volume_m3": float [m^3]}.
    Raises ``InputError`` for a missing / unreadable / empty / flat / implausibly sized file,
    ``ValueError`` for a bad ``unit`` or ``mass``.
    """
    if unit not in UNITS:
        raise ValueError(f"unit must be one of {', '.join(UNITS)}, got {unit!r}")
    if mass is not None and not (np.isfinite(mass) and mass > 0):
        raise ValueError(f"mass must be positive [kg], got {mass}")
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: object template not found")
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as e:  # noqa: BLE001 - trimesh's loaders raise anything on a bad file
        raise InputError(f"{path}: cannot load the object template ({type(e).__name__}: {e})") from None
    vertices, faces = _triangles(loaded, path)
    vertices = vertices * UNITS[unit]
    _check_extent(vertices, path, unit)

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    _clean(mesh)
    if len(mesh.faces) == 0:
        raise InputError(f"{path}: the object template has no non-degenerate faces")
    watertight_input = bool(mesh.is_watertight)
    repaired = "none"
    with np.errstate(divide="ignore", invalid="ignore"):  # flat input: zero volume in the checks
        trimesh.repair.fix_normals(mesh, multibody=True)
        if not mesh.is_watertight:
            repaired = "filled"
            fill_holes(mesh)
            _clean(mesh)
            trimesh.repair.fix_normals(mesh, multibody=True)
    if not _is_volume(mesh):
        repaired = "convex_hull"
        mesh = _convex_hull(mesh, path)

    com = np.asarray(mesh.center_mass, dtype=np.float64)
    v = np.asarray(mesh.vertices, dtype=np.float64) - com
    report = {
        "watertight_input": watertight_input,
        "repaired": repaired,
        "extent_m": [float(e) for e in v.max(axis=0) - v.min(axis=0)],
        "volume_m3": float(mesh.volume),
    }
    obj = ObjectMesh(vertices=v.astype(np.float32), faces=np.asarray(mesh.faces, dtype=np.int32),
                     scale=1.0, category=category, mass=None if mass is None else float(mass))
    return obj, report


def _triangles(loaded, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices, (F, 3) int64 faces of a loaded Trimesh or Scene (transforms
    applied, all triangle meshes concatenated)."""
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
    elif isinstance(loaded, trimesh.Trimesh):
        geoms = [loaded]
    else:
        geoms = []
    geoms = [g for g in geoms if len(g.faces) > 0]
    if not geoms:
        raise InputError(f"{path}: the object template holds no triangle mesh (got {type(loaded).__name__})")
    vertices, faces, offset = [], [], 0
    for g in geoms:
        vertices.append(np.asarray(g.vertices, dtype=np.float64))
        faces.append(np.asarray(g.faces, dtype=np.int64) + offset)
        offset += len(g.vertices)
    v, f = np.concatenate(vertices), np.concatenate(faces)
    if not np.isfinite(v).all():
        raise InputError(f"{path}: the object template has NaN or infinite vertex coordinates")
    return v, f


def _check_extent(vertices: np.ndarray, path: Path, unit: str) -> None:
    """Raise ``InputError`` when the largest bounding-box extent [m] is implausible."""
    largest = float((vertices.max(axis=0) - vertices.min(axis=0)).max())
    if MIN_EXTENT <= largest <= MAX_EXTENT:
        return
    raw = largest / UNITS[unit]
    fits = [u for u, s in UNITS.items() if u != unit and MIN_EXTENT <= raw * s <= MAX_EXTENT]
    hint = f" (as {' or '.join(fits)} it would be plausible)" if fits else ""
    raise InputError(
        f"{path}: object template is {largest:.4g} m across read as {unit!r}, outside "
        f"{MIN_EXTENT * 1000:g} mm .. {MAX_EXTENT:g} m; set the sidecar's object.template_unit "
        f"to the file's unit{hint}"
    )


def _clean(mesh: trimesh.Trimesh) -> None:
    """In place: merge equal vertices, drop degenerate / duplicate faces and unused vertices."""
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()


def fill_holes(mesh: trimesh.Trimesh) -> int:
    """Close each boundary loop of ``mesh`` in place with a fan of triangles around the loop's
    centroid (a triangle hole gets one triangle), oriented like the faces around it.

    Loops are followed along the boundary's directed edges; a boundary vertex with several
    outgoing boundary edges (non-manifold) stops that loop and leaves it open.
    Returns the number of holes filled.
    """
    faces = np.asarray(mesh.faces, dtype=np.int64)
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    undirected = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    boundary = directed[counts[inverse.reshape(-1)] == 1]
    following: dict[int, int] = {}
    ambiguous: set[int] = set()
    for a, b in boundary.tolist():
        if a in following:
            ambiguous.add(a)
        following[a] = b
    vertices = [np.asarray(mesh.vertices, dtype=np.float64)]
    new_faces: list[list[int]] = []
    n_vertices = len(vertices[0])
    done: set[int] = set()
    filled = 0
    for start in list(following):
        if start in done or start in ambiguous:
            continue
        loop, v = [start], following[start]
        while v != start and v in following and v not in ambiguous and v not in done and len(loop) <= len(following):
            loop.append(v)
            v = following[v]
        done.update(loop)
        if v != start or len(loop) < 3:
            continue
        filled += 1
        if len(loop) == 3:  # boundary a->b->c->a; the new face runs against it
            new_faces.append([loop[0], loop[2], loop[1]])
            continue
        centre = n_vertices
        n_vertices += 1
        vertices.append(vertices[0][loop].mean(axis=0, keepdims=True))
        for a, b in zip(loop, loop[1:] + loop[:1]):
            new_faces.append([b, a, centre])  # edge b->a pairs with the boundary edge a->b
    if new_faces:
        mesh.vertices = np.concatenate(vertices)
        mesh.faces = np.concatenate([faces, np.asarray(new_faces, dtype=np.int64)])
    return filled


def _is_volume(mesh: trimesh.Trimesh) -> bool:
    """Closed, consistently wound, positive finite volume (no warning for a flat mesh)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return bool(mesh.is_volume)


def _convex_hull(mesh: trimesh.Trimesh, path: Path) -> trimesh.Trimesh:
    try:
        with np.errstate(divide="ignore", invalid="ignore"):  # flat input: zero volume
            hull = mesh.convex_hull
    except Exception as e:  # noqa: BLE001 - qhull raises its own errors on flat input
        raise InputError(f"{path}: object template is flat or degenerate, no volume ({e})") from None
    if not _is_volume(hull):
        raise InputError(f"{path}: object template is flat or degenerate, its convex hull has no volume")
    return hull


# --- primitives ---------------------------------------------------------------------------------


def primitive_mesh(kind: str, dims) -> ObjectMesh:
    """Closed primitive mesh of ``kind`` in PRIMITIVES with ``dims`` [m] (module docstring):
    z up, centre of mass at the origin, flat bottom; category = kind.

    Part sizes of chair / table: seat thickness min(5 cm, seat height / 10), leg side
    min(4 cm, min(width, depth) / 10), backrest thickness min(4 cm, depth / 10); table top
    thickness min(4 cm, height / 10), leg side min(5 cm, min(width, depth) / 10).
    Raises ``ValueError`` for an unknown kind or a wrong count / non-positive dims.
    """
    d = _check_dims(kind, dims)
    if kind == "box":
        mesh = trimesh.creation.box(extents=d)
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=d[0], height=d[1], sections=CYLINDER_SEGMENTS)
    else:
        v, f = box_union(_chair_boxes(*d) if kind == "chair" else _table_boxes(*d))
        mesh = trimesh.Trimesh(v, f, process=False)
    if not mesh.is_volume:  # a construction bug, not an input problem
        raise RuntimeError(f"primitive {kind} {d.tolist()} is not a closed mesh")
    v = np.asarray(mesh.vertices, dtype=np.float64) - np.asarray(mesh.center_mass, dtype=np.float64)
    return ObjectMesh(vertices=v.astype(np.float32), faces=np.asarray(mesh.faces, dtype=np.int32),
                      scale=1.0, category=kind)


def _check_dims(kind: str, dims) -> np.ndarray:
    if kind not in PRIMITIVES:
        raise ValueError(f"unknown primitive {kind!r}, expected one of {', '.join(PRIMITIVES)}")
    d = np.asarray(dims, dtype=np.float64).reshape(-1)
    if d.size != _DIMS[kind]:
        raise ValueError(f"{kind} needs {_DIMS[kind]} dims ({_DIM_NAMES[kind]}) [m], got {d.size}")
    if not (np.isfinite(d).all() and (d > 0).all()):
        raise ValueError(f"{kind} dims ({_DIM_NAMES[kind]}) must be positive [m], got {d.tolist()}")
    return d


Box = tuple[np.ndarray, np.ndarray]  # (lo (3,), hi (3,)) corners [m]


def _box(lo, hi) -> Box:
    return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)


def _legs(width: float, depth: float, side: float, top: float) -> list[Box]:
    """Four square legs of ``side`` [m] from z = 0 to ``top`` at the corners of width x depth."""
    legs = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            x0 = width / 2 - side if sx > 0 else -width / 2
            y0 = depth / 2 - side if sy > 0 else -depth / 2
            legs.append(_box([x0, y0, 0.0], [x0 + side, y0 + side, top]))
    return legs


def _chair_boxes(width: float, depth: float, seat_height: float, back_height: float) -> list[Box]:
    """Seat slab, four legs below it, backrest on its rear (+y) edge; floor at z = 0."""
    seat_t = min(0.05, seat_height / 10)
    leg = min(0.04, min(width, depth) / 10)
    back_t = min(0.04, depth / 10)
    seat = _box([-width / 2, -depth / 2, seat_height - seat_t], [width / 2, depth / 2, seat_height])
    back = _box([-width / 2, depth / 2 - back_t, seat_height], [width / 2, depth / 2, seat_height + back_height])
    return [seat, back, *_legs(width, depth, leg, seat_height - seat_t)]


def _table_boxes(width: float, depth: float, height: float) -> list[Box]:
    """Top slab and four legs below it; floor at z = 0."""
    top_t = min(0.04, height / 10)
    leg = min(0.05, min(width, depth) / 10)
    top = _box([-width / 2, -depth / 2, height - top_t], [width / 2, depth / 2, height])
    return [top, *_legs(width, depth, leg, height - top_t)]


def box_union(boxes: list[Box]) -> tuple[np.ndarray, np.ndarray]:
    """Surface of the union of axis-aligned boxes as one closed mesh: the boxes are rasterised
    onto the rectilinear grid of all their bounds and the faces between occupied and empty cells
    are emitted (two triangles per cell face, outward), so adjacent faces share whole edges.

    boxes: [(lo (3,), hi (3,))] [m]. Returns vertices (V, 3) float64 [m], faces (F, 3) int64.
    Manifold as long as no two occupied cells touch along an edge only (true for chairs, tables).
    """
    grid = [np.unique(np.concatenate([[lo[a], hi[a]] for lo, hi in boxes])) for a in range(3)]
    inside = np.zeros([len(g) + 1 for g in grid], dtype=bool)  # one empty cell of padding each side
    for lo, hi in boxes:
        i0 = [int(np.searchsorted(grid[a], lo[a])) + 1 for a in range(3)]
        i1 = [int(np.searchsorted(grid[a], hi[a])) + 1 for a in range(3)]
        inside[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]] = True
    index: dict[tuple[int, int, int], int] = {}
    faces: list[list[int]] = []

    def vertex(key: tuple[int, int, int]) -> int:
        return index.setdefault(key, len(index))

    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3  # (a, b, c) right-handed
        step = np.zeros(3, dtype=int)
        step[a] = 1
        for cell in np.argwhere(inside):
            for sign in (1, -1):
                n = cell + sign * step
                if inside[tuple(n)]:
                    continue
                # cell (i, j, k) spans grid corners [i - 1, i] (padding offset); the face is at
                # corner index cell[a] - 1 (sign -1) or cell[a] (sign +1) along a
                base = cell - 1
                base[a] += sign > 0
                corners = []
                for db, dc in ((0, 0), (1, 0), (1, 1), (0, 1)):  # counter-clockwise about +a
                    p = base.copy()
                    p[b] += db
                    p[c] += dc
                    corners.append(vertex(tuple(int(x) for x in p)))
                if sign < 0:
                    corners.reverse()
                faces.append([corners[0], corners[1], corners[2]])
                faces.append([corners[0], corners[2], corners[3]])
    keys = np.array(list(index), dtype=int)
    vertices = np.stack([grid[a][keys[:, a]] for a in range(3)], axis=1)
    return vertices, np.asarray(faces, dtype=np.int64)


def primitive_dims_from_extent(kind: str, extent_xyz) -> tuple[float, ...]:
    """Plausible :func:`primitive_mesh` dims [m] for a bounding box of size ``extent_xyz``
    (x, y, z) [m], to initialise a fit: box -> (x, y, z); cylinder -> (mean(x, y) / 2, z);
    chair -> (x, y, 0.53 z, 0.47 z) (a 45 cm seat of an 85 cm chair); table -> (x, y, z).
    Raises ``ValueError`` for an unknown kind or a non-positive extent.
    """
    if kind not in PRIMITIVES:
        raise ValueError(f"unknown primitive {kind!r}, expected one of {', '.join(PRIMITIVES)}")
    e = np.asarray(extent_xyz, dtype=np.float64).reshape(-1)
    if e.size != 3 or not (np.isfinite(e).all() and (e > 0).all()):
        raise ValueError(f"extent_xyz must be 3 positive sizes [m], got {np.asarray(extent_xyz).tolist()}")
    x, y, z = (float(v) for v in e)
    if kind == "box":
        return x, y, z
    if kind == "cylinder":
        return (x + y) / 4, z
    if kind == "chair":
        return x, y, 0.53 * z, 0.47 * z
    return x, y, z
