"""Warp ray-casting renderer: analytic depth, masks, Warp vs numpy reference, batching, occlusion.

Runs on Warp's CPU device, and on ``cuda:0`` too where a CUDA device is present.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from hahoi_batch.geometry import render as R
from hahoi_batch.geometry import rotations as rot

R._ensure_init()
DEVICES = ["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() > 0 else [])


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(3, 4) world_to_camera of a camera at ``eye`` looking at ``target`` (OpenCV axes)."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rm = np.stack([x, y, z])
    return np.hstack([rm, (-rm @ eye)[:, None]])


def project(points, intrinsics, world_to_camera) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) and camera depth (N,) of world points (N, 3)."""
    pc = points @ world_to_camera[:, :3].T + world_to_camera[:, 3]
    fx, fy, cx, cy = intrinsics
    return np.stack([fx * pc[:, 0] / pc[:, 2] + cx, fy * pc[:, 1] / pc[:, 2] + cy], 1), pc[:, 2]


def uv_sphere(radius: float, n_lat: int = 32, n_lon: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Sphere centred at the origin: vertices (V, 3), faces (F, 3)."""
    theta = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(
        -1, 3
    )
    verts = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]]) * radius
    faces = []
    for j in range(n_lon):
        k = (j + 1) % n_lon
        faces.append([0, 1 + j, 1 + k])
        for i in range(n_lat - 3):
            a, b = 1 + i * n_lon + j, 1 + i * n_lon + k
            faces += [[a, a + n_lon, b + n_lon], [a, b + n_lon, b]]
        last = 1 + (n_lat - 2) * n_lon
        faces.append([last - n_lon + j, len(verts) - 1, last - n_lon + k])
    return verts.astype(np.float32), np.asarray(faces, np.int32)


def pose(pos, quat=(0.0, 0.0, 0.0, 1.0)) -> np.ndarray:
    return np.concatenate([np.asarray(pos, float), np.asarray(quat, float)])


K64 = np.array([60.0, 60.0, 32.0, 24.0])  # 64 x 48


@pytest.mark.parametrize("device", DEVICES)
def test_plane_depth_and_lambert_shading(device):
    """A plane perpendicular to the optical axis at distance d has depth d at every pixel (depth
    is along camera z, not along the ray), and Lambert + ambient gives the analytic colour."""
    d = 2.0
    gv, gf = R.quad_mesh((0.3, -0.2, 0.0), (20.0, 0.0, 0.0), (0.0, 20.0, 0.0))
    ground = R.RenderMesh(gv, gf, instance_id=4, color=(0.5, 0.5, 0.5))
    cam = look_at((0.3, -0.2, d), (0.3, -0.2, 0.0), up=(0.0, 1.0, 0.0))
    out = R.render(
        [ground], K64, cam, 64, 48, device=device, light_dir=(0, 0, 1), ambient=0.3, normals=True
    )
    assert out["depth"].shape == (48, 64) and out["depth"].dtype == np.float32
    np.testing.assert_allclose(out["depth"], d, atol=1e-5)
    assert np.all(out["instance"] == 4)
    assert out["rgb"].shape == (48, 64, 3) and out["rgb"].dtype == np.uint8
    assert np.all(out["rgb"] == 128)  # 0.5 * (0.3 + 0.7 * cos 0) * 255
    np.testing.assert_allclose(out["normal"], np.broadcast_to([0, 0, 1], (48, 64, 3)), atol=1e-6)
    # light at 60 degrees from the normal: 0.5 * (0.3 + 0.7 * 0.5) * 255 = 82.9
    tilted = R.render(
        [ground],
        K64,
        cam,
        64,
        48,
        device=device,
        light_dir=(np.sin(np.pi / 3), 0, 0.5),
        ambient=0.3,
    )
    assert np.all(tilted["rgb"] == 83)


def test_cube_face_depth_and_mask():
    """Unit cube 5 m in front of the camera: its front face has depth 4.5 m and covers exactly the
    pixels whose centre rays pass through it."""
    v, f = R.box_mesh((0.5, 0.5, 0.5))
    cube = R.RenderMesh(v, f, instance_id=1, pose=pose((0.0, 0.0, 5.0)))
    cam = np.hstack([np.eye(3), np.zeros((3, 1))])  # camera frame = world frame here
    out = R.render([cube], K64, cam, 64, 48)
    xs = (np.arange(64) + 0.5 - K64[2]) / K64[0] * 4.5  # where pixel-centre rays cross z = 4.5
    ys = (np.arange(48) + 0.5 - K64[3]) / K64[1] * 4.5
    inside = (np.abs(ys)[:, None] < 0.5) & (np.abs(xs)[None, :] < 0.5)
    assert inside.sum() > 100
    np.testing.assert_array_equal(out["instance"] == 1, inside)
    np.testing.assert_allclose(out["depth"][inside], 4.5, atol=1e-5)
    assert np.all(out["depth"][~inside] == 0.0) and np.all(out["instance"][~inside] == -1)
    # the same cube given by world vertices instead of a pose renders the same
    moved = R.RenderMesh(v + np.float32([0, 0, 5]), f, instance_id=1)
    np.testing.assert_allclose(
        R.render([moved], K64, cam, 64, 48)["depth"], out["depth"], atol=1e-5
    )


def test_sphere_depth_and_silhouette():
    """Sphere: depth matches the analytic ray-sphere hit up to tessellation error, and >= 99% of
    its projected visible vertices fall inside the instance mask."""
    r, centre = 0.5, np.array([0.2, 2.0, 1.0])
    sv, sf = uv_sphere(r)
    sphere = R.RenderMesh(sv, sf, instance_id=2, pose=pose(centre))
    eye = np.array([0.0, 0.0, 1.2])
    cam = look_at(eye, (0.0, 2.0, 1.0))
    K = np.array([120.0, 120.0, 80.0, 60.0])
    out = R.render([sphere], K, cam, 160, 120)

    # analytic: unit rays through pixel centres against the exact sphere
    xs, ys = np.meshgrid(np.arange(160) + 0.5, np.arange(120) + 0.5)
    dc = np.stack([(xs - K[2]) / K[0], (ys - K[3]) / K[1], np.ones_like(xs)], -1)
    dc /= np.linalg.norm(dc, axis=-1, keepdims=True)
    dw = dc @ cam[:, :3]
    oc = eye - centre
    b = dw @ oc
    disc = b * b - (oc @ oc - r * r)
    t = -b - np.sqrt(np.maximum(disc, 0))
    hit = disc > 0
    normal = (eye + t[..., None] * dw - centre) / r
    facing = -np.sum(normal * dw, -1)  # cos of the incidence angle
    core = hit & (facing > 0.5)
    err = np.abs(out["depth"] - t * dc[..., 2])[core]
    assert core.sum() > 500 and err.max() < 6e-3  # sagitta of the 32 x 64 tessellation ~2.4 mm
    # silhouette agrees with the exact disc except in a one-pixel rim
    assert np.mean((out["instance"] == 2) != hit) < 0.02

    # projected visible vertices lie in the mask (vertices within ~15 degrees of the rim project
    # onto rim pixels whose centre ray may miss the polygonal sphere: left out)
    vw = sv + centre
    vn = sv / r
    front = np.sum(vn * (eye - vw), -1) / np.linalg.norm(eye - vw, axis=-1) > 0.25
    uv, _ = project(vw[front], K, cam)
    px = np.floor(uv).astype(int)
    ok = (px[:, 0] >= 0) & (px[:, 0] < 160) & (px[:, 1] >= 0) & (px[:, 1] < 120)
    inside = (out["instance"] == 2)[px[ok, 1], px[ok, 0]]
    assert ok.sum() > 300 and inside.mean() >= 0.99


def _test_scene():
    v, f = R.box_mesh((0.25, 0.2, 0.3))
    sv, sf = uv_sphere(0.3, 12, 24)
    gv, gf = R.quad_mesh((0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (0.0, 3.0, 0.0))
    q = rot.from_axis_angle(np.array([0.3, -0.2, 0.9]))
    return [
        R.RenderMesh(v, f, instance_id=1, pose=pose((0.3, 0.4, 0.3), q)),
        R.RenderMesh(sv, sf, instance_id=2, pose=pose((-0.4, 0.8, 0.5))),
        R.RenderMesh(gv, gf, instance_id=0, texture=R.Texture("checker", 0.5)),
    ]


@pytest.mark.parametrize("device", DEVICES)
def test_warp_matches_numpy_reference(device):
    """64 x 48 view of a rotated box, a sphere and the ground: same depth (1e-4 m) and normals
    wherever the instance agrees; instances differ only on edges."""
    meshes = _test_scene()
    cam = look_at((1.6, -2.0, 1.5), (0.0, 0.5, 0.4))
    out = R.render(meshes, K64, cam, 64, 48, device=device, normals=True)
    ref = R.render_reference(meshes, K64, cam, 64, 48)
    same = out["instance"] == ref["instance"]
    assert len(np.unique(ref["instance"])) == 4  # box, sphere, ground and background all visible
    np.testing.assert_allclose(out["depth"][same], ref["depth"][same], atol=1e-4)
    both = same & (ref["instance"] >= 0)
    assert np.all(np.sum(out["normal"][both] * ref["normal"][both], -1) > 0.999)
    # every disagreement is on an edge of the reference instance map (3 x 3 neighbourhood)
    inst = np.pad(ref["instance"], 1, mode="edge")
    nb = np.stack(
        [inst[1 + dy : 49 + dy, 1 + dx : 65 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    )
    edge = np.any(nb != ref["instance"], axis=0)
    assert np.all(edge[~same]) and np.mean(~same) < 0.02


def test_batched_hypotheses_equal_individual_renders():
    """B pose hypotheses of one object (one BVH, rays moved into the object frame), occluded by a
    fixed box, equal B separate renders."""
    v, f = R.box_mesh((0.2, 0.15, 0.1))
    ov, of = R.box_mesh((0.05, 0.05, 0.4))
    scene = R.Scene(
        [R.RenderMesh(v, f, instance_id=7), R.RenderMesh(ov, of, 3, pose=pose((0.05, -0.4, 1.0)))]
    )
    cam = look_at((0.5, -2.0, 1.3), (0.0, 0.0, 1.0))
    K = np.array([80.0, 80.0, 40.0, 30.0])  # 80 x 60
    rng = np.random.default_rng(3)
    B = 6
    quats = rot.from_axis_angle(rng.normal(0, 0.6, (B, 3)))
    hyps = np.concatenate([np.array([0, 0, 1.0]) + rng.normal(0, 0.08, (B, 3)), quats], 1)
    out = R.render_silhouettes(scene, K, cam, 80, 60, hyps)
    assert out["silhouette"].shape == (B, 60, 80) and out["silhouette"].dtype == bool
    assert out["depth"].shape == (B, 60, 80)
    for b in range(B):
        scene.update(0, pose=hyps[b])
        one = R.render(scene, K, cam, 80, 60)
        np.testing.assert_array_equal(out["silhouette"][b], one["instance"] == 7)
        np.testing.assert_allclose(out["depth"][b], one["depth"], atol=1e-6)
    assert np.any(out["instance"] == 3)  # the occluder is in front of some hypotheses
    assert all(out["silhouette"][b].sum() > 20 for b in range(B))


@pytest.mark.parametrize("device", DEVICES)
def test_silhouette_overlap_matches_numpy_reference(device):
    """The device-side IoU counts of rendered hypotheses equal the numpy reference, with a depth
    occluder (a pixel hidden only where the object is behind it), a bool-like one (0 = always
    hidden) and pixels outside the image."""
    v, f = R.box_mesh((0.2, 0.15, 0.1))
    scene = R.Scene([R.RenderMesh(v, f, instance_id=1)], device=device)
    cam = look_at((0.5, -2.0, 1.3), (0.0, 0.0, 1.0))
    K = np.array([80.0, 80.0, 40.0, 30.0])
    rng = np.random.default_rng(5)
    B = 9
    hyps = np.concatenate([np.array([0, 0, 1.0]) + rng.normal(0, 0.08, (B, 3)), rot.from_axis_angle(rng.normal(0, 0.6, (B, 3)))], 1)
    gpu = R.render_silhouettes(scene, K, cam, 80, 60, hyps.astype(np.float32), to_numpy=False)
    host = {k: val.numpy() for k, val in gpu.items()}
    observed = R.render_silhouettes(scene, K, cam, 80, 60, hyps[:1].astype(np.float32))["silhouette"][0]
    inside = np.ones((60, 80), bool)
    inside[:, 70:] = False
    d = host["depth"][host["depth"] > 0]
    occ = np.full((60, 80), np.inf, np.float32)
    occ[10:40, 20:50] = float(np.median(d))  # in front of part of each hypothesis, behind the rest
    occ[45:, :30] = 0.0
    ref = R.silhouette_overlap_reference(host["instance"], host["depth"], 1, observed, inside, occ)
    out = R.silhouette_overlap(gpu, 1, observed, inside, occ)
    np.testing.assert_array_equal(out, ref)
    assert out.shape == (B, 2) and (out[:, 0] <= out[:, 1]).all() and out[0, 0] > 100
    assert ref[0, 0] < (observed & inside).sum()  # the occluder hid some of hypothesis 0's own pixels


def test_batched_cameras_and_vertices():
    """Per-view cameras and per-view (B, V, 3) vertices in one launch equal separate renders."""
    sv, sf = uv_sphere(0.3, 12, 24)
    B = 3
    offsets = np.array([[0.0, 0.0, 0.0], [0.2, 0.1, 0.0], [-0.1, 0.0, 0.2]], np.float32)
    per_view = sv[None] * np.float32([1.0, 1.2, 0.8])[:, None, None] + offsets[:, None]
    cams = np.stack([look_at((0.3 * b, -2.0, 0.5), (0.0, 0.0, 0.0)) for b in range(B)])
    ks = np.array([[60.0, 60.0, 32.0, 24.0], [70.0, 70.0, 30.0, 25.0], [55.0, 55.0, 33.0, 23.0]])
    mesh = R.RenderMesh(per_view, sf, instance_id=1, smooth=True)
    out = R.render_batch([mesh], ks, cams, 64, 48)
    assert out["rgb"].shape == (B, 48, 64, 3)
    for b in range(B):
        one = R.render(
            [R.RenderMesh(per_view[b], sf, instance_id=1, smooth=True)], ks[b], cams[b], 64, 48
        )
        for key in ("depth", "instance", "rgb"):
            np.testing.assert_array_equal(out[key][b], one[key])


def test_occlusion_order():
    """A nearer mesh hides a farther one, whatever the order of the mesh list."""
    v, f = R.box_mesh((0.3, 0.3, 0.3))
    near = R.RenderMesh(v, f, instance_id=1, pose=pose((0.0, 0.0, 3.0)))
    far = R.RenderMesh(v * 4, f, instance_id=2, pose=pose((0.0, 0.0, 6.0)))
    cam = np.hstack([np.eye(3), np.zeros((3, 1))])
    a = R.render([near, far], K64, cam, 64, 48)
    b = R.render([far, near], K64, cam, 64, 48)
    np.testing.assert_array_equal(a["instance"], b["instance"])
    np.testing.assert_array_equal(a["depth"], b["depth"])
    assert a["instance"][24, 32] == 1 and a["depth"][24, 32] == pytest.approx(2.7, abs=1e-5)
    ring = a["instance"] == 2
    assert ring.sum() > 0 and np.allclose(a["depth"][ring], 4.8, atol=1e-5)
    alone = R.render([far], K64, cam, 64, 48)
    assert alone["instance"][24, 32] == 2


def test_refit_matches_rebuild():
    """Scene.update(vertices=...) (copy + BVH refit) renders like a freshly built scene."""
    sv, sf = uv_sphere(0.4, 16, 32)
    cam = look_at((0.0, -2.5, 0.8), (0.0, 0.0, 0.5))
    scene = R.Scene([R.RenderMesh(sv, sf, instance_id=1, smooth=True)])
    R.render(scene, K64, cam, 64, 48)
    moved = sv * np.float32([1.3, 0.9, 1.1]) + np.float32([0.2, 0.0, 0.5])
    scene.update(0, vertices=moved)
    a = R.render(scene, K64, cam, 64, 48)
    b = R.render([R.RenderMesh(moved, sf, instance_id=1, smooth=True)], K64, cam, 64, 48)
    for key in ("depth", "instance", "rgb"):
        np.testing.assert_array_equal(a[key], b[key])


def test_appearance_texture_vertex_colors_and_shadows():
    gv, gf = R.quad_mesh((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), (0.0, 4.0, 0.0))
    tex = R.Texture("checker", 1.0, color_a=(1.0, 0.0, 0.0), color_b=(0.0, 0.0, 1.0))
    ground = R.RenderMesh(gv, gf, instance_id=0, texture=tex)
    cam = look_at((0.0, -3.0, 1.0), (0.0, 0.0, 0.0))
    K = np.array([80.0, 80.0, 40.0, 30.0])
    v, f = R.box_mesh((0.3, 0.3, 0.3))
    green = np.zeros((8, 3), np.uint8)
    green[:, 1] = 255
    box = R.RenderMesh(v, f, instance_id=1, vertex_colors=green, pose=pose((0.0, 0.0, 0.8)))
    light = (0.0, 0.0, 1.0)
    lit = R.render([ground, box], K, cam, 80, 60, light_dir=light, ambient=0.2)
    dark = R.render([ground, box], K, cam, 80, 60, light_dir=light, ambient=0.2, shadows=True)

    def pixel(p):
        uv, _ = project(np.array([p], float), K, cam)
        return int(uv[0, 1]), int(uv[0, 0])

    # checker cells: (0.5, 0.5) is in cell (0, 0) -> colour a (red); (-0.5, 0.5) -> b (blue)
    assert tuple(lit["rgb"][pixel((0.5, 0.5, 0.0))]) == (255, 0, 0)
    assert tuple(lit["rgb"][pixel((-0.5, 0.5, 0.0))]) == (0, 0, 255)
    # vertex colours: the box is green only
    box_px = lit["rgb"][lit["instance"] == 1]
    assert (
        len(box_px) > 0
        and np.all(box_px[:, 0] == 0)
        and np.all(box_px[:, 2] == 0)
        and box_px[:, 1].max() > 0
    )
    # hard shadow of the box straight below it, none elsewhere: ambient 0.2 of red = 51
    under = pixel((0.1, 0.1, 0.0))
    assert lit["instance"][under] == 0 and tuple(dark["rgb"][under]) == (51, 0, 0)
    assert tuple(lit["rgb"][under]) == (255, 0, 0)
    away = pixel((1.5, 0.5, 0.0))
    np.testing.assert_array_equal(dark["rgb"][away], lit["rgb"][away])


def test_input_errors():
    v, f = R.box_mesh((0.5, 0.5, 0.5))
    cam = np.hstack([np.eye(3), np.zeros((3, 1))])
    with pytest.raises(ValueError):
        R.render([R.RenderMesh(v, f, pose=np.zeros(6))], K64, cam, 64, 48)
    with pytest.raises(ValueError):
        R.render([R.RenderMesh(v, f)], K64[:3], cam, 64, 48)
    with pytest.raises(ValueError):
        R.render_batch(
            [R.RenderMesh(v, f, pose=np.tile(pose((0, 0, 5)), (3, 1)))],
            np.tile(K64, (2, 1)),
            cam,
            64,
            48,
        )
    with pytest.raises(ValueError):
        R.Texture("marble")


def test_update_vertex_colors_recolours_a_kept_scene():
    cam = look_at((0.0, -3.0, 1.0), (0.0, 0.0, 0.0))
    K = np.array([80.0, 80.0, 40.0, 30.0])
    v, f = R.box_mesh((0.3, 0.3, 0.3))
    red, blue = np.zeros((8, 3), np.uint8), np.zeros((8, 3), np.uint8)
    red[:, 0], blue[:, 2] = 255, 255
    scene = R.Scene([R.RenderMesh(v, f, instance_id=1, vertex_colors=red, pose=pose((0.0, 0.0, 0.8)))])
    before = R.render(scene, K, cam, 80, 60)
    scene.update(0, vertex_colors=blue)
    after = R.render(scene, K, cam, 80, 60)
    fresh = R.render([R.RenderMesh(v, f, instance_id=1, vertex_colors=blue, pose=pose((0.0, 0.0, 0.8)))], K, cam, 80, 60)
    hit = after["instance"] == 1
    assert hit.any() and np.all(before["rgb"][hit][:, 2] == 0) and np.all(after["rgb"][hit][:, 0] == 0)
    np.testing.assert_array_equal(after["rgb"], fresh["rgb"])
