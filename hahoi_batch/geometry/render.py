"""Batched ray-casting renderer on Warp: RGB, depth, instance ids and normals of triangle meshes.

One primary ray per pixel through the pixel centre, closest hit over every mesh of the scene with
``wp.mesh_query_ray`` (one BVH per mesh), Lambert + ambient shading under one directional light,
optional hard shadows (one any-hit shadow ray per lit pixel).

Conventions: metres; z-up world; quaternions xyzw; cameras are pinhole with intrinsics
``(fx, fy, cx, cy)`` [pixels] and ``world_to_camera = [R | t]`` (x_cam = R @ x_world + t, OpenCV
axes: x right, y down, z forward), as in :class:`hahoi_batch.structures.Camera`. Pixel ``(x, y)``
(column, row) is sampled at its centre ``(x + 0.5, y + 0.5)``.

Outputs of every render call:

- ``depth``: float32 [m], distance along the camera z axis (not along the ray); **0 where no mesh
  is hit** (the usual depth-map convention, so ``depth > 0`` is the coverage mask);
- ``instance``: int32 :attr:`RenderMesh.instance_id` of the visible mesh, **-1 for background**;
- ``rgb``: uint8 shaded colour (``background`` where empty), when shading is on;
- ``normal``: float32 unit world normal of the visible surface, turned to face the camera
  (0 where empty), when asked for.

Batching. :func:`render_batch` renders ``B`` views in one kernel launch, ``dim = (B, H, W)``. Any of
the per-view inputs may vary over ``B``: the camera (intrinsics, extrinsics), each mesh's rigid pose
``world_from_local`` (``(B, 7)``), and each mesh's vertices (``(B, V, 3)``, one BVH per view). A
rigid object's pose hypotheses therefore cost no BVH work at all: the ray of each view is moved into
the object's local frame by the inverse of that view's pose and cast against the one shared BVH.
:func:`render_silhouettes` wraps that for the scale estimator and the tracker.

Animated meshes (the body) live in a :class:`Scene`, whose :meth:`Scene.update` copies new vertex
positions into the existing ``wp.Mesh`` and refits its BVH instead of rebuilding it.

:func:`render_reference` is a slow numpy implementation (Möller-Trumbore) of the same geometry
(depth, instance, normal), kept to check the Warp kernels on small images.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import warp as wp

DEFAULT_LIGHT_DIR = (0.35, -0.45, 0.82)
"""Direction from the surface towards the (directional) light, world frame, z-up: from above,
slightly to the side. Normalised before use."""

DEFAULT_AMBIENT = 0.35
"""Ambient fraction: a surface facing away from the light gets ``ambient * albedo``, one facing
it gets ``albedo``."""

DEFAULT_FAR = 1.0e3
"""Rays stop after this distance [m]."""

SHADOW_OFFSET = wp.constant(1.0e-3)
"""Shadow rays start this far [m] off the surface, along its normal, to avoid self-hits."""

_TEXTURE_KINDS = {"checker": 1, "stripes": 2}

_init_lock = threading.Lock()
_initialized = False


def _ensure_init() -> None:
    """``wp.init()`` once per process (safe to call from several threads)."""
    global _initialized
    with _init_lock:
        if not _initialized:
            wp.init()
            _initialized = True


# --------------------------------------------------------------------------------------------
# Scene description
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Texture:
    """Procedural texture, evaluated in the mesh's local frame (= world for a mesh without pose,
    e.g. ground and backdrop; it moves with a posed object).

    kind: ``"checker"`` (squares on the plane spanned by ``u_axis`` and ``v_axis``) or
        ``"stripes"`` (bands across ``u_axis``).
    size: side of a checker square / width of a stripe [m].
    color_a, color_b: RGB in [0, 1] of the two kinds of cell.
    u_axis, v_axis: (3,) local directions of the pattern axes (need not be unit length: the
        pattern coordinate is ``dot(p, axis) / size``). Defaults suit the ground plane (x, y);
        use ``v_axis=(0, 0, 1)`` for a backdrop facing -y.
    """

    kind: str = "checker"
    size: float = 0.5
    color_a: tuple[float, float, float] = (0.75, 0.75, 0.72)
    color_b: tuple[float, float, float] = (0.35, 0.35, 0.38)
    u_axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    v_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)

    def __post_init__(self):
        if self.kind not in _TEXTURE_KINDS:
            raise ValueError(f"Texture.kind must be one of {sorted(_TEXTURE_KINDS)}, got {self.kind!r}")
        if not self.size > 0:
            raise ValueError(f"Texture.size must be > 0 m, got {self.size}")


@dataclass
class RenderMesh:
    """One triangle mesh of a scene.

    vertices: (V, 3) float32 positions [m] in the mesh's local frame, or (B, V, 3) for a mesh
        whose shape differs per view (one BVH per view). Local = world when ``pose`` is None.
    faces: (F, 3) int32 vertex indices (either winding: shading is two-sided).
    instance_id: written to the ``instance`` image where this mesh is visible (>= 0).
    color: RGB in [0, 1] used when neither ``vertex_colors`` nor ``texture`` is given.
    vertex_colors: (V, 3) per-vertex RGB, float in [0, 1] or uint8, interpolated barycentrically.
    texture: procedural texture; overrides ``color`` and ``vertex_colors``.
    pose: world_from_local rigid transform(s) ``[x, y, z, qx, qy, qz, qw]`` [m, xyzw], shape (7,)
        or (B, 7) for one pose per view (pose hypotheses); None = identity.
    smooth: interpolate area-weighted vertex normals for shading (for curved meshes such as the
        body) instead of flat face normals. Depth, instance and silhouettes do not depend on it.
    """

    vertices: np.ndarray
    faces: np.ndarray
    instance_id: int = 0
    color: tuple[float, float, float] = (0.7, 0.7, 0.7)
    vertex_colors: np.ndarray | None = None
    texture: Texture | None = None
    pose: np.ndarray | None = None
    smooth: bool = False


def box_mesh(half_extents) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box centred at the origin: vertices (8, 3) float32 [m], faces (12, 3) int32
    (outward winding)."""
    h = np.asarray(half_extents, dtype=np.float32).reshape(3)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32)
    faces = np.array(
        [
            [0, 1, 3], [0, 3, 2],  # -x
            [4, 6, 7], [4, 7, 5],  # +x
            [0, 4, 5], [0, 5, 1],  # -y
            [2, 3, 7], [2, 7, 6],  # +y
            [0, 2, 6], [0, 6, 4],  # -z
            [1, 5, 7], [1, 7, 3],  # +z
        ],
        np.int32,
    )
    return corners * h, faces


def quad_mesh(centre, u_half, v_half) -> tuple[np.ndarray, np.ndarray]:
    """Rectangle ``centre + a * u_half + b * v_half`` for a, b in [-1, 1] (e.g. ground or
    backdrop): vertices (4, 3) float32 [m], faces (2, 3) int32, normal along cross(u, v)."""
    c = np.asarray(centre, np.float32)
    u = np.asarray(u_half, np.float32)
    v = np.asarray(v_half, np.float32)
    verts = np.stack([c - u - v, c + u - v, c + u + v, c - u + v]).astype(np.float32)
    return verts, np.array([[0, 1, 2], [0, 2, 3]], np.int32)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) float32 of vertices (V, 3) and faces (F, 3)
    (zero for unreferenced vertices)."""
    v = np.asarray(vertices, np.float32)
    f = np.asarray(faces, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # |fn| = 2 * area
    idx = f.reshape(-1)
    n = np.stack(
        [np.bincount(idx, weights=np.repeat(fn[:, k], 3), minlength=len(v)) for k in range(3)], axis=1
    )
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.maximum(length, 1e-20)).astype(np.float32)


def _pose_rows(pose) -> np.ndarray:
    """None / (7,) / (B, 7) -> (B, 7) float32 with unit quaternions."""
    if pose is None:
        return np.array([[0, 0, 0, 0, 0, 0, 1]], np.float32)
    p = np.asarray(pose, np.float64)
    if p.ndim == 1:
        p = p[None]
    if p.ndim != 2 or p.shape[1] != 7:
        raise ValueError(f"pose must be (7,) or (B, 7) [x, y, z, qx, qy, qz, qw], got {p.shape}")
    q = p[:, 3:]
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    if np.any(norm < 1e-8):
        raise ValueError("pose quaternion has zero length")
    return np.concatenate([p[:, :3], q / norm], axis=1).astype(np.float32)


def _colors01(colors: np.ndarray) -> np.ndarray:
    c = np.asarray(colors)
    if c.dtype == np.uint8:
        return c.astype(np.float32) / 255.0
    return np.clip(c.astype(np.float32), 0.0, 1.0)


class Scene:
    """Device-side copy of a list of :class:`RenderMesh`: one ``wp.Mesh`` (BVH) per mesh, or per
    view for meshes with (B, V, 3) vertices, plus the appearance tables the kernels read.

    Keep a Scene alive across frames and call :meth:`update` for animated meshes (refit, no
    rebuild) and moving rigid objects (pose only). ``device``: any Warp device string ("cpu",
    "cuda:0"); None = Warp's default device (CUDA when present).

    ``meshes`` keeps the descriptions as given (appearance, instance ids); after :meth:`update`
    the current vertices and poses live only in the device copy.
    """

    def __init__(self, meshes: Sequence[RenderMesh], device=None):
        _ensure_init()
        if len(meshes) == 0:
            raise ValueError("a Scene needs at least one mesh")
        self.device = wp.get_device(device)
        self.meshes = list(meshes)
        self._faces: list[wp.array] = []
        self._wp_meshes: list[list[wp.Mesh]] = []
        self._normals: list[list[np.ndarray] | None] = []
        self._poses: list[np.ndarray] = []
        self._appearance_ready = False
        for m in self.meshes:
            faces = np.ascontiguousarray(m.faces, dtype=np.int32)
            if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
                raise ValueError(f"faces must be (F, 3) with F > 0, got {faces.shape}")
            if int(m.instance_id) < 0:
                raise ValueError("instance_id must be >= 0 (-1 means background)")
            self._faces.append(wp.array(faces.reshape(-1), dtype=wp.int32, device=self.device))
            self._wp_meshes.append([])
            self._normals.append(None)
            self._poses.append(_pose_rows(m.pose))
        for i, m in enumerate(self.meshes):
            self._set_geometry(i, m.vertices)
        self._build_appearance()

    def __len__(self) -> int:
        return len(self.meshes)

    # --- geometry ---------------------------------------------------------------------------

    def _set_geometry(self, index: int, vertices) -> None:
        verts = np.asarray(vertices, dtype=np.float32)
        if verts.ndim == 2:
            verts = verts[None]
        if verts.ndim != 3 or verts.shape[2] != 3:
            raise ValueError(f"vertices must be (V, 3) or (B, V, 3), got {np.shape(vertices)}")
        faces = self.meshes[index].faces
        if np.max(faces) >= verts.shape[1] or np.min(faces) < 0:
            raise ValueError("faces index outside the vertex array")
        old = self._wp_meshes[index]
        if len(old) == len(verts) and old[0].points.shape[0] == verts.shape[1]:
            for wm, v in zip(old, verts):  # same topology: copy points, refit the BVH
                wm.points.assign(np.ascontiguousarray(v))
                wm.refit()
            rebuilt = False
        else:
            self._wp_meshes[index] = [
                wp.Mesh(
                    points=wp.array(np.ascontiguousarray(v), dtype=wp.vec3, device=self.device),
                    indices=self._faces[index],
                )
                for v in verts
            ]
            rebuilt = True
        if self.meshes[index].smooth:
            self._normals[index] = [vertex_normals(v, faces) for v in verts]
        self._normals_dirty = True
        if rebuilt and self._appearance_ready:  # the vertex count may have changed
            self._build_appearance()

    def update(self, index: int, *, vertices=None, pose=None, vertex_colors=None) -> None:
        """Change mesh ``index``: new ``vertices`` (V, 3) / (B, V, 3) [m, local frame] (same
        shape as before: points copied and BVH refitted; otherwise rebuilt), a new ``pose``
        (7,) / (B, 7) world_from_local and/or new ``vertex_colors`` (V, 3) (float in [0, 1] or
        uint8; the appearance tables are uploaded again, so change them only when they differ)."""
        if vertices is not None:
            self._set_geometry(index, vertices)
        if pose is not None:
            self._poses[index] = _pose_rows(pose)
        if vertex_colors is not None:
            self.meshes[index] = dataclasses.replace(self.meshes[index], vertex_colors=vertex_colors)
            self._build_appearance()

    # --- appearance ---------------------------------------------------------------------------

    def _build_appearance(self) -> None:
        """Upload per-mesh appearance tables (M,) and concatenated vertex colours / normals."""
        dev = self.device
        M = len(self.meshes)
        color_offset = np.full(M, -1, np.int32)
        colors = [np.zeros((1, 3), np.float32)]
        n_colors = 1
        tex_kind = np.zeros(M, np.int32)
        tex_size = np.ones(M, np.float32)
        tex_a = np.zeros((M, 3), np.float32)
        tex_b = np.zeros((M, 3), np.float32)
        tex_u = np.zeros((M, 3), np.float32)
        tex_v = np.zeros((M, 3), np.float32)
        base = np.zeros((M, 3), np.float32)
        for i, m in enumerate(self.meshes):
            base[i] = _colors01(np.asarray(m.color, np.float32).reshape(3))
            if m.vertex_colors is not None:
                vc = _colors01(m.vertex_colors).reshape(-1, 3)
                if len(vc) != self._wp_meshes[i][0].points.shape[0]:
                    raise ValueError(f"mesh {i}: vertex_colors must be (V, 3)")
                color_offset[i] = n_colors
                colors.append(vc)
                n_colors += len(vc)
            if m.texture is not None:
                t = m.texture
                tex_kind[i] = _TEXTURE_KINDS[t.kind]
                tex_size[i] = t.size
                tex_a[i], tex_b[i] = t.color_a, t.color_b
                tex_u[i], tex_v[i] = t.u_axis, t.v_axis
        self._instance_ids = wp.array(np.array([m.instance_id for m in self.meshes], np.int32), device=dev)
        self._base_color = wp.array(base, dtype=wp.vec3, device=dev)
        self._color_offset = wp.array(color_offset, device=dev)
        self._vertex_colors = wp.array(np.concatenate(colors), dtype=wp.vec3, device=dev)
        self._tex_kind = wp.array(tex_kind, device=dev)
        self._tex_size = wp.array(tex_size, device=dev)
        self._tex_a = wp.array(tex_a, dtype=wp.vec3, device=dev)
        self._tex_b = wp.array(tex_b, dtype=wp.vec3, device=dev)
        self._tex_u = wp.array(tex_u, dtype=wp.vec3, device=dev)
        self._tex_v = wp.array(tex_v, dtype=wp.vec3, device=dev)
        self._upload_normals()
        self._appearance_ready = True

    def _upload_normals(self) -> None:
        """Concatenate the smooth meshes' vertex normals; offsets (M, slots) with -1 = flat."""
        chunks = [np.zeros((1, 3), np.float32)]
        total = 1
        self._normal_offsets: list[list[int]] = []
        for normals in self._normals:
            offs = []
            for n in normals or []:
                offs.append(total)
                chunks.append(n)
                total += len(n)
            self._normal_offsets.append(offs)
        self._vertex_normals = wp.array(np.concatenate(chunks), dtype=wp.vec3, device=self.device)
        self._normals_dirty = False

    # --- per-launch tables ----------------------------------------------------------------------

    def _batch_tables(self, batch: int, poses: Mapping[int, np.ndarray] | None):
        """(B, M) mesh ids, world_from_local transforms and normal offsets for one launch."""
        if self._normals_dirty:
            self._upload_normals()
        M = len(self.meshes)
        ids = np.zeros((batch, M), np.uint64)
        xf = np.zeros((batch, M, 7), np.float32)
        noff = np.full((batch, M), -1, np.int32)
        for i in range(M):
            pose = self._poses[i] if poses is None or i not in poses else _pose_rows(poses[i])
            wms = self._wp_meshes[i]
            ids[:, i] = [wm.id for wm in wms] if len(wms) > 1 else wms[0].id
            xf[:, i] = pose
            if self._normal_offsets[i]:
                noff[:, i] = self._normal_offsets[i] if len(wms) > 1 else self._normal_offsets[i][0]
        dev = self.device
        return (
            wp.array(ids, dtype=wp.uint64, device=dev),
            wp.array(xf, dtype=wp.transform, device=dev),
            wp.array(noff, dtype=wp.int32, device=dev),
        )

    def batch_size(self, poses: Mapping[int, np.ndarray] | None = None) -> int:
        """Views implied by the meshes' vertex and pose batches (1 when nothing is batched)."""
        sizes = [len(w) for w in self._wp_meshes]
        for i in range(len(self.meshes)):
            p = self._poses[i] if poses is None or i not in poses else _pose_rows(poses[i])
            sizes.append(len(p))
        return max(sizes)


# --------------------------------------------------------------------------------------------
# Kernels
# --------------------------------------------------------------------------------------------


@wp.struct
class _Hit:
    t: float  # distance along the unit world ray [m]
    mesh: int  # scene mesh index, -1 = none
    face: int
    u: float  # barycentric weight of the face's first vertex
    v: float  # ... of its second vertex
    normal: wp.vec3  # unit face normal, world frame, winding-oriented
    local: wp.vec3  # hit point in the mesh's local frame [m]


@wp.func
def _camera_ray(intr: wp.vec4, rot: wp.mat33, trans: wp.vec3, x: int, y: int):
    """World origin, unit world direction and camera-z component of the ray through the centre
    of pixel (x, y)."""
    dc = wp.normalize(
        wp.vec3((float(x) + 0.5 - intr[2]) / intr[0], (float(y) + 0.5 - intr[3]) / intr[1], 1.0)
    )
    rt = wp.transpose(rot)
    return -(rt @ trans), rt @ dc, dc[2]


@wp.func
def _closest_hit(
    ids: wp.array2d(dtype=wp.uint64),
    xforms: wp.array2d(dtype=wp.transform),
    b: int,
    origin: wp.vec3,
    direction: wp.vec3,
    far: float,
):
    """Nearest hit of a unit world ray over the M meshes of view b."""
    hit = _Hit()
    hit.t = far
    hit.mesh = -1
    for m in range(ids.shape[1]):
        x = xforms[b, m]
        inv = wp.transform_inverse(x)
        ol = wp.transform_point(inv, origin)
        dl = wp.transform_vector(inv, direction)  # still unit length: t stays in metres
        q = wp.mesh_query_ray(ids[b, m], ol, dl, hit.t)
        if q.result:
            hit.t = q.t
            hit.mesh = m
            hit.face = q.face
            hit.u = q.u
            hit.v = q.v
            hit.normal = wp.transform_vector(x, q.normal)
            hit.local = ol + q.t * dl
    return hit


@wp.func
def _occluded(
    ids: wp.array2d(dtype=wp.uint64),
    xforms: wp.array2d(dtype=wp.transform),
    b: int,
    origin: wp.vec3,
    direction: wp.vec3,
    far: float,
):
    """True when the unit world ray hits any mesh of view b within ``far``."""
    blocked = int(0)
    for m in range(ids.shape[1]):
        inv = wp.transform_inverse(xforms[b, m])
        if wp.mesh_query_ray_anyhit(
            ids[b, m], wp.transform_point(inv, origin), wp.transform_vector(inv, direction), far
        ):
            blocked = 1
    return blocked != 0


@wp.kernel
def _depth_kernel(
    ids: wp.array2d(dtype=wp.uint64),
    xforms: wp.array2d(dtype=wp.transform),
    intr: wp.array(dtype=wp.vec4),
    rot: wp.array(dtype=wp.mat33),
    trans: wp.array(dtype=wp.vec3),
    instance_ids: wp.array(dtype=wp.int32),
    far: float,
    depth: wp.array3d(dtype=wp.float32),
    instance: wp.array3d(dtype=wp.int32),
):
    """Geometry only: depth [m] along camera z (0 = empty) and instance id (-1 = empty)."""
    b, y, x = wp.tid()
    origin, direction, cz = _camera_ray(intr[b], rot[b], trans[b], x, y)
    hit = _closest_hit(ids, xforms, b, origin, direction, far)
    if hit.mesh < 0:
        depth[b, y, x] = 0.0
        instance[b, y, x] = -1
    else:
        depth[b, y, x] = hit.t * cz
        instance[b, y, x] = instance_ids[hit.mesh]


@wp.kernel
def _shade_kernel(
    ids: wp.array2d(dtype=wp.uint64),
    xforms: wp.array2d(dtype=wp.transform),
    intr: wp.array(dtype=wp.vec4),
    rot: wp.array(dtype=wp.mat33),
    trans: wp.array(dtype=wp.vec3),
    instance_ids: wp.array(dtype=wp.int32),
    far: float,
    base_color: wp.array(dtype=wp.vec3),
    color_offset: wp.array(dtype=wp.int32),
    vertex_colors: wp.array(dtype=wp.vec3),
    normal_offset: wp.array2d(dtype=wp.int32),
    vertex_normals: wp.array(dtype=wp.vec3),
    tex_kind: wp.array(dtype=wp.int32),
    tex_size: wp.array(dtype=wp.float32),
    tex_a: wp.array(dtype=wp.vec3),
    tex_b: wp.array(dtype=wp.vec3),
    tex_u: wp.array(dtype=wp.vec3),
    tex_v: wp.array(dtype=wp.vec3),
    light_dir: wp.vec3,
    ambient: float,
    shadows: int,
    background: wp.vec3,
    write_normal: int,
    depth: wp.array3d(dtype=wp.float32),
    instance: wp.array3d(dtype=wp.int32),
    rgb: wp.array4d(dtype=wp.uint8),
    normal_out: wp.array3d(dtype=wp.vec3),
):
    """Depth, instance, Lambert + ambient RGB (uint8) and optionally the world normal."""
    b, y, x = wp.tid()
    origin, direction, cz = _camera_ray(intr[b], rot[b], trans[b], x, y)
    hit = _closest_hit(ids, xforms, b, origin, direction, far)
    color = background
    n = wp.vec3(0.0, 0.0, 0.0)
    if hit.mesh < 0:
        depth[b, y, x] = 0.0
        instance[b, y, x] = -1
    else:
        m = hit.mesh
        depth[b, y, x] = hit.t * cz
        instance[b, y, x] = instance_ids[m]

        # geometric normal, turned towards the camera (two-sided surfaces)
        n = wp.normalize(hit.normal)
        if wp.dot(n, direction) > 0.0:
            n = -n
        mesh = wp.mesh_get(ids[b, m])
        i0 = mesh.indices[hit.face * 3 + 0]
        i1 = mesh.indices[hit.face * 3 + 1]
        i2 = mesh.indices[hit.face * 3 + 2]
        w0 = hit.u
        w1 = hit.v
        w2 = 1.0 - hit.u - hit.v

        shading_n = n
        no = normal_offset[b, m]
        if no >= 0:
            s = w0 * vertex_normals[no + i0] + w1 * vertex_normals[no + i1] + w2 * vertex_normals[no + i2]
            s = wp.transform_vector(xforms[b, m], s)
            if wp.length(s) > 1.0e-8:
                s = wp.normalize(s)
                if wp.dot(s, n) < 0.0:
                    s = -s
                shading_n = s

        albedo = base_color[m]
        co = color_offset[m]
        if co >= 0:
            albedo = w0 * vertex_colors[co + i0] + w1 * vertex_colors[co + i1] + w2 * vertex_colors[co + i2]
        kind = tex_kind[m]
        if kind > 0:
            cell = wp.floor(wp.dot(hit.local, tex_u[m]) / tex_size[m])
            if kind == 1:
                cell = cell + wp.floor(wp.dot(hit.local, tex_v[m]) / tex_size[m])
            if cell - 2.0 * wp.floor(0.5 * cell) < 0.5:
                albedo = tex_a[m]
            else:
                albedo = tex_b[m]

        lam = wp.max(wp.dot(shading_n, light_dir), 0.0)
        if shadows != 0 and lam > 0.0:
            p = origin + hit.t * direction + SHADOW_OFFSET * n
            if _occluded(ids, xforms, b, p, light_dir, far):
                lam = 0.0
        color = albedo * (ambient + (1.0 - ambient) * lam)

    for k in range(3):
        rgb[b, y, x, k] = wp.uint8(int(wp.clamp(color[k], 0.0, 1.0) * 255.0 + 0.5))
    if write_normal != 0:
        normal_out[b, y, x] = n


# --------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------


def _as_scene(scene, device) -> Scene:
    if isinstance(scene, Scene):
        if device is not None and wp.get_device(device) != scene.device:
            raise ValueError(f"scene lives on {scene.device}, not on {device}")
        return scene
    if isinstance(scene, RenderMesh):
        scene = [scene]
    return Scene(scene, device)


def _camera_tables(intrinsics, world_to_camera):
    """(B, 4) intrinsics, (B, 3, 3) rotations, (B, 3) translations (B = 1 when unbatched)."""
    k = np.asarray(intrinsics, np.float32)
    e = np.asarray(world_to_camera, np.float32)
    k = k[None] if k.ndim == 1 else k
    e = e[None] if e.ndim == 2 else e
    if k.ndim != 2 or k.shape[1] != 4:
        raise ValueError(f"intrinsics must be (4,) or (B, 4) fx, fy, cx, cy, got {np.shape(intrinsics)}")
    if e.ndim != 3 or e.shape[1:] != (3, 4):
        raise ValueError(f"world_to_camera must be (3, 4) or (B, 3, 4), got {np.shape(world_to_camera)}")
    return k, np.ascontiguousarray(e[:, :, :3]), np.ascontiguousarray(e[:, :, 3])


def _broadcast(name: str, arr: np.ndarray, batch: int) -> np.ndarray:
    if len(arr) == batch:
        return arr
    if len(arr) == 1:
        return np.repeat(arr, batch, axis=0)
    raise ValueError(f"{name} has batch {len(arr)}, but the render batch is {batch}")


def render_batch(
    scene: Scene | Sequence[RenderMesh],
    intrinsics,
    world_to_camera,
    width: int,
    height: int,
    *,
    poses: Mapping[int, np.ndarray] | None = None,
    device=None,
    shade: bool = True,
    light_dir=DEFAULT_LIGHT_DIR,
    ambient: float = DEFAULT_AMBIENT,
    shadows: bool = False,
    background=(0.0, 0.0, 0.0),
    normals: bool = False,
    far: float = DEFAULT_FAR,
    to_numpy: bool = True,
) -> dict:
    """Render B views in one kernel launch.

    scene: a :class:`Scene` (kept across calls) or a list of :class:`RenderMesh` (a Scene is
        built for this call on ``device``).
    intrinsics: (4,) or (B, 4) fx, fy, cx, cy [pixels].
    world_to_camera: (3, 4) or (B, 3, 4) [R | t], OpenCV camera axes.
    width, height: image size [pixels].
    poses: optional ``{mesh index: (7,) or (B, 7)}`` world_from_local overriding the scene's
        poses for this call (pose hypotheses of a rigid object).
    device: Warp device for a scene built here (None = Warp's default device); must match a
        given Scene's device.
    shade: False renders geometry only (depth + instance), which is cheaper.
    light_dir: (3,) world direction towards the light; ambient: ambient fraction in [0, 1].
    shadows: cast one shadow ray per lit pixel (hard shadows).
    background: RGB in [0, 1] of empty pixels.
    normals: also return world normals.
    far: maximum ray length [m].
    to_numpy: return numpy arrays (default) or the Warp device arrays (``wp.to_torch`` shares
        their memory).

    B is the largest batch among the cameras, mesh poses and (B, V, 3) mesh vertices; each of
    them must have batch 1 (shared) or B.

    Returns dict with ``depth`` (B, H, W) float32 [m] along camera z (0 = empty), ``instance``
    (B, H, W) int32 (-1 = empty), and when shading ``rgb`` (B, H, W, 3) uint8, when asked
    ``normal`` (B, H, W, 3) float32 world unit normals facing the camera (0 = empty).
    """
    sc = _as_scene(scene, device)
    k, r, t = _camera_tables(intrinsics, world_to_camera)
    batch = max(len(k), sc.batch_size(poses))
    k, r, t = (_broadcast(n, a, batch) for n, a in (("intrinsics", k), ("world_to_camera", r), ("world_to_camera", t)))
    if not (width > 0 and height > 0):
        raise ValueError(f"image size must be positive, got {width}x{height}")
    for i in range(len(sc)):
        n_views = len(sc._wp_meshes[i])
        n_poses = len(sc._poses[i] if poses is None or i not in poses else _pose_rows(poses[i]))
        if n_views not in (1, batch) or n_poses not in (1, batch):
            raise ValueError(f"mesh {i}: vertex batch {n_views} / pose batch {n_poses} vs render batch {batch}")
    ids, xforms, noff = sc._batch_tables(batch, poses)
    dev = sc.device
    cam = [
        wp.array(k, dtype=wp.vec4, device=dev),
        wp.array(r, dtype=wp.mat33, device=dev),
        wp.array(t, dtype=wp.vec3, device=dev),
    ]
    shape = (batch, height, width)
    depth = wp.empty(shape, dtype=wp.float32, device=dev)
    instance = wp.empty(shape, dtype=wp.int32, device=dev)
    out = {"depth": depth, "instance": instance}
    if not shade:
        wp.launch(
            _depth_kernel,
            dim=shape,
            inputs=[ids, xforms, *cam, sc._instance_ids, float(far)],
            outputs=[depth, instance],
            device=dev,
        )
    else:
        light = np.asarray(light_dir, np.float64).reshape(3)
        light = light / np.linalg.norm(light)
        rgb = wp.empty((*shape, 3), dtype=wp.uint8, device=dev)
        normal = wp.empty(shape if normals else (1, 1, 1), dtype=wp.vec3, device=dev)
        wp.launch(
            _shade_kernel,
            dim=shape,
            inputs=[
                ids, xforms, *cam, sc._instance_ids, float(far),
                sc._base_color, sc._color_offset, sc._vertex_colors, noff, sc._vertex_normals,
                sc._tex_kind, sc._tex_size, sc._tex_a, sc._tex_b, sc._tex_u, sc._tex_v,
                wp.vec3(*light.astype(np.float32)), float(ambient), int(bool(shadows)),
                wp.vec3(*np.asarray(background, np.float32).reshape(3)), int(bool(normals)),
            ],
            outputs=[depth, instance, rgb, normal],
            device=dev,
        )
        out["rgb"] = rgb
        if normals:
            out["normal"] = normal
    if to_numpy:
        out = {key: val.numpy() for key, val in out.items()}
    return out


def render(
    scene: Scene | Sequence[RenderMesh],
    intrinsics,
    world_to_camera,
    width: int,
    height: int,
    *,
    device=None,
    light_dir=DEFAULT_LIGHT_DIR,
    ambient: float = DEFAULT_AMBIENT,
    shadows: bool = False,
    background=(0.0, 0.0, 0.0),
    normals: bool = False,
    far: float = DEFAULT_FAR,
) -> dict:
    """Render one view: intrinsics (4,), world_to_camera (3, 4); see :func:`render_batch`.

    Returns ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 [m] along camera z (0 = empty),
    ``instance`` (H, W) int32 (-1 = empty) and, when ``normals``, ``normal`` (H, W, 3) float32.
    """
    if np.ndim(intrinsics) != 1 or np.ndim(world_to_camera) != 2:
        raise ValueError("render() takes one camera; use render_batch() for several")
    out = render_batch(
        scene, intrinsics, world_to_camera, width, height, device=device, light_dir=light_dir,
        ambient=ambient, shadows=shadows, background=background, normals=normals, far=far,
    )
    if len(out["depth"]) != 1:
        raise ValueError("the scene has batched poses or vertices; use render_batch()")
    return {key: val[0] for key, val in out.items()}


def render_silhouettes(
    scene: Scene | RenderMesh | Sequence[RenderMesh],
    intrinsics,
    world_to_camera,
    width: int,
    height: int,
    poses,
    *,
    mesh_index: int = 0,
    device=None,
    far: float = DEFAULT_FAR,
    to_numpy: bool = True,
) -> dict:
    """Silhouettes and depth of B pose hypotheses of one rigid mesh, in one launch, from one BVH.

    scene: the object alone (a RenderMesh with vertices in its object frame) or a scene in which
        other meshes (the body, the ground) occlude it.
    poses: (B, 7) world_from_object ``[x, y, z, qx, qy, qz, qw]`` of mesh ``mesh_index``.
    intrinsics (4,) or (B, 4), world_to_camera (3, 4) or (B, 3, 4) as in :func:`render_batch`.

    Returns ``silhouette`` (B, H, W) bool (visible pixels of that mesh, after occlusion),
    ``depth`` (B, H, W) float32 [m] along camera z of the nearest surface (0 = empty) and
    ``instance`` (B, H, W) int32. With ``to_numpy=False``: ``depth`` and ``instance`` as Warp
    device arrays (no silhouette; :func:`silhouette_overlap` compares them on the device).
    """
    sc = _as_scene(scene, device)
    out = render_batch(
        sc, intrinsics, world_to_camera, width, height, poses={mesh_index: poses}, shade=False,
        far=far, to_numpy=to_numpy,
    )
    if to_numpy:
        out["silhouette"] = out["instance"] == int(sc.meshes[mesh_index].instance_id)
    return out


@wp.kernel
def _overlap_kernel(
    instance: wp.array3d(dtype=wp.int32),
    depth: wp.array3d(dtype=wp.float32),
    target: int,
    observed: wp.array2d(dtype=wp.uint8),
    inside: wp.array2d(dtype=wp.uint8),
    occluder: wp.array2d(dtype=wp.float32),
    counts: wp.array2d(dtype=wp.int32),
):
    """One thread per (view, row): intersection and union pixel counts of the row."""
    b, y = wp.tid()
    inter = int(0)
    union = int(0)
    for x in range(instance.shape[2]):
        if inside[y, x] != 0:
            seen = instance[b, y, x] == target and depth[b, y, x] < occluder[y, x]
            obs = observed[y, x] != 0
            if seen and obs:
                inter += 1
            if seen or obs:
                union += 1
    wp.atomic_add(counts, b, 0, inter)
    wp.atomic_add(counts, b, 1, union)


def silhouette_overlap(rendered: Mapping, target: int, observed, inside, occluder_depth) -> np.ndarray:
    """Intersection and union [px] of B rendered silhouettes with one observed mask, on the device.

    rendered: :func:`render_batch` output with ``to_numpy=False`` (``instance`` and ``depth``
        (B, H, W) device arrays).
    target: instance id of the object.
    observed, inside: (H, W) uint8/bool masks, as Warp arrays on the render device or numpy: the
        observed object pixels, and the pixels that count (e.g. inside the image).
    occluder_depth: (H, W) float32 [m]: a rendered pixel counts as seen only where its depth is
        below this (inf = nothing in front, 0 = always hidden).

    Returns (B, 2) int64 (intersection, union) over the ``inside`` pixels: the silhouette is the
    target's pixels in front of the occluder. :func:`silhouette_overlap_reference` is the numpy
    version.
    """
    inst, depth = rendered["instance"], rendered["depth"]
    dev = inst.device
    B, H, W = inst.shape

    def dev_array(a, dtype):
        if isinstance(a, wp.array):
            return a
        return wp.array(np.ascontiguousarray(a, dtype=dtype), device=dev)

    counts = wp.zeros((B, 2), dtype=wp.int32, device=dev)
    wp.launch(
        _overlap_kernel, dim=(B, H),
        inputs=[inst, depth, int(target), dev_array(observed, np.uint8), dev_array(inside, np.uint8),
                dev_array(occluder_depth, np.float32)],
        outputs=[counts], device=dev,
    )
    return counts.numpy().astype(np.int64)


def silhouette_overlap_reference(instance: np.ndarray, depth: np.ndarray, target: int, observed, inside,
                                 occluder_depth) -> np.ndarray:
    """numpy version of :func:`silhouette_overlap`: instance, depth (B, H, W) numpy arrays."""
    inside = np.asarray(inside, bool)
    seen = (instance == target) & (depth < np.asarray(occluder_depth, np.float32)) & inside
    obs = np.asarray(observed, bool) & inside
    B = len(instance)
    return np.stack([(seen & obs).reshape(B, -1).sum(1), (seen | obs).reshape(B, -1).sum(1)], 1).astype(np.int64)


# --------------------------------------------------------------------------------------------
# numpy reference
# --------------------------------------------------------------------------------------------


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def render_reference(
    meshes: Sequence[RenderMesh],
    intrinsics,
    world_to_camera,
    width: int,
    height: int,
    far: float = DEFAULT_FAR,
    chunk: int = 256,
) -> dict:
    """Slow numpy ray caster (Möller-Trumbore, float64) of one view, for tests on small images.

    Same ray model as the Warp kernels (pixel centres, closest hit over all meshes, unbatched
    (V, 3) vertices and (7,) poses only). Returns ``depth`` (H, W) float32 [m] along camera z
    (0 = empty), ``instance`` (H, W) int32 (-1 = empty), ``normal`` (H, W, 3) float32 world unit
    face normals facing the camera (0 = empty).
    """
    fx, fy, cx, cy = np.asarray(intrinsics, np.float64)
    e = np.asarray(world_to_camera, np.float64)
    R, t = e[:, :3], e[:, 3]
    xs, ys = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    dc = np.stack([(xs - cx) / fx, (ys - cy) / fy, np.ones_like(xs)], -1).reshape(-1, 3)
    dc /= np.linalg.norm(dc, axis=1, keepdims=True)
    d = dc @ R  # = (R^T dc^T)^T
    o = -R.T @ t
    n_rays = len(d)
    best_t = np.full(n_rays, far)
    best_inst = np.full(n_rays, -1, np.int32)
    best_n = np.zeros((n_rays, 3))
    for mesh in meshes:
        v = np.asarray(mesh.vertices, np.float64)
        if v.ndim != 2:
            raise ValueError("render_reference takes (V, 3) vertices only")
        pose = _pose_rows(mesh.pose).astype(np.float64)
        if len(pose) != 1:
            raise ValueError("render_reference takes one pose per mesh only")
        v = v @ _quat_to_matrix(pose[0, 3:]).T + pose[0, :3]
        f = np.asarray(mesh.faces, np.int64)
        for s in range(0, len(f), chunk):
            tri = v[f[s : s + chunk]]  # (C, 3, 3)
            p0 = tri[:, 0]
            e1 = tri[:, 1] - p0
            e2 = tri[:, 2] - p0
            pvec = np.cross(d[:, None, :], e2[None])  # (N, C, 3)
            det = np.einsum("nck,ck->nc", pvec, e1)
            ok = np.abs(det) > 1e-12
            inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
            tvec = o - p0  # (C, 3)
            u = np.einsum("nck,ck->nc", pvec, tvec) * inv
            qvec = np.cross(tvec, e1)  # (C, 3)
            w = np.einsum("nk,ck->nc", d, qvec) * inv
            tt = np.einsum("ck,ck->c", e2, qvec)[None] * inv
            hit = ok & (u >= 0) & (w >= 0) & (u + w <= 1) & (tt > 0)
            tt = np.where(hit, tt, np.inf)
            j = np.argmin(tt, axis=1)
            tmin = tt[np.arange(n_rays), j]
            closer = tmin < best_t
            if np.any(closer):
                fn = np.cross(e1, e2)
                fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
                best_t[closer] = tmin[closer]
                best_inst[closer] = mesh.instance_id
                best_n[closer] = fn[j[closer]]
    empty = best_inst < 0
    depth = np.where(empty, 0.0, best_t * dc[:, 2])
    flip = np.sum(best_n * d, axis=1) > 0
    best_n[flip] *= -1
    return {
        "depth": depth.reshape(height, width).astype(np.float32),
        "instance": best_inst.reshape(height, width),
        "normal": best_n.reshape(height, width, 3).astype(np.float32),
    }
