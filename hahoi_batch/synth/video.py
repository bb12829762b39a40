"""Render a ground-truth synthetic sequence into a video benchmark item with exact ground truth.

:func:`render_sequence` ray-casts every frame of a ``synth.motion.generate`` sequence with the Warp
renderer (``hahoi_batch.geometry.render``) and streams it to disk: frames are rendered (a few at
once in threads on the CPU device), then encoded and written in order as they come, so memory does
not grow with the clip length (the masks and depth arrays are streamed into their .npz files).

The scene: the Anny body (skin plus seeded clothing colours by body part: shirt on the torso and
arms, optionally short sleeves; trousers or shorts; shoes), the object with a seeded two-tone
checker texture that moves with it, a checker ground plane at z = 0 and a square room of striped
walls around the action (so orbiting cameras always have a backdrop), under one directional light
from above and behind the camera, with hard shadows; empty pixels (above the walls) get a sky
colour. The ray caster resolves occlusion: the body hides the object, the object the hands.

Output layout under ``out_dir`` (``<id>`` is the sequence id)::

    <id>/<id>.mp4        H.264 (libx264, yuv420p, crf 18), the sequence's fps, one frame per
                         ground-truth frame
    <id>/<id>.mp4.json   sidecar (schemas/hahoi-v1/sidecar.schema.json): sequence_id, intrinsics
                         (the same in every frame), object category + template ("object.ply",
                         metres), a prompt box of the object in the first frame it is visible
    <id>/object.ply      the object's metric template mesh in its object frame (centre of mass at
                         the origin), as in the ground truth
    <id>/masks.npz       "masks": uint8 (T, 2, H, ceil(W / 8)), np.packbits along the last axis
                         (big bit order) of the visible person [:, 0] and object [:, 1] masks;
                         "width": W; "labels": ["person", "object"]. Read with :func:`load_masks`.
    <id>/depth.npz       "depth": float16 (T, H, W) metric depth [m] along the camera z axis of the
                         nearest surface (body, object, ground or wall), 0 where no surface is hit
                         (sky). float16 rounding: <= 1 mm below 4 m, <= 2 mm below 8 m,
                         <= 4 mm below 16 m.
    <id>/camera.json     the rendered camera: width, height, fps, frames, camera kind, seed,
                         "intrinsics" (T x [fx, fy, cx, cy] px), "world_to_camera" (T x 3 x 4
                         [R | t], x_cam = R x_world + t, OpenCV axes, world z-up, metres).
                         Read with :func:`load_camera`.
    ground_truth/        a hahoi dataset (DatasetWriter) with the sequence's ``kinematic``
                         ground truth, its camera replaced by the rendered camera, source_uri the
                         video's absolute path, source_sha256 the video's sha256. Several
                         :func:`render_sequence` calls into one ``out_dir`` add shards to it.

The video is named by its id (not ``video.mp4``) so that a file copied or listed alone still says
which sequence it is; the sidecar's ``sequence_id`` makes the corpus id the ground-truth id (the
corpus would otherwise derive ``<id>--<id>`` from the path).

``out_dir`` is then a corpus for ``hahoi-batch convert`` (the videos are its inputs, the
sidecars name each sequence by its ground-truth id; the .npz/.json/.ply files are not inputs), and
``hahoi-batch evaluate PRED --gt out_dir/ground_truth`` scores a conversion of it. Every file is
written under a temporary name and renamed when complete.

Instance ids of the renderer's ``instance`` image: ``PERSON`` 1, ``OBJECT`` 2, ``GROUND`` 3,
``WALL`` 4, -1 = sky. Units: metres, seconds, pixels.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import zipfile
import zlib
from collections import Counter, deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hahoi_batch import layout
from hahoi_batch.geometry import render as R
from hahoi_batch.structures import Camera, Sequence, replace
from hahoi_batch.synth import cameras
from hahoi_batch.video import VideoWriter

PERSON, OBJECT, GROUND, WALL = 1, 2, 3, 4
"""Instance ids of the rendered meshes (-1 = sky)."""

GROUND_TRUTH_DIR = "ground_truth"
GROUND_TRUTH_SHARD_SIZE = 64
"""Sequences per shard of the ground-truth dataset."""

CRF = 18
"""libx264 constant rate factor of the videos (18: visually about lossless)."""

ROOM_MARGIN = 1.5
"""Distance [m] from the farthest camera position (or action point) to the room walls."""
WALL_HEIGHT = 5.0
SKY = (0.78, 0.84, 0.90)
AMBIENT = 0.4

# --- appearance ------------------------------------------------------------------------------

_SKIN = [(0.96, 0.80, 0.69), (0.89, 0.69, 0.55), (0.78, 0.58, 0.43), (0.58, 0.40, 0.28), (0.38, 0.26, 0.18)]
_SHIRT = [(0.80, 0.15, 0.15), (0.15, 0.35, 0.75), (0.15, 0.55, 0.30), (0.90, 0.75, 0.15), (0.10, 0.55, 0.60),
          (0.92, 0.92, 0.90), (0.35, 0.35, 0.38), (0.90, 0.45, 0.10), (0.50, 0.25, 0.60)]
_TROUSERS = [(0.20, 0.27, 0.45), (0.10, 0.10, 0.12), (0.70, 0.62, 0.45), (0.40, 0.40, 0.42), (0.35, 0.25, 0.18),
             (0.33, 0.37, 0.22)]
_SHOES = [(0.95, 0.95, 0.95), (0.08, 0.08, 0.08), (0.40, 0.25, 0.15), (0.75, 0.15, 0.15)]
_OBJECT = {
    "box": [((0.72, 0.55, 0.35), (0.60, 0.44, 0.27)), ((0.85, 0.20, 0.15), (0.95, 0.85, 0.80)),
            ((0.25, 0.45, 0.70), (0.85, 0.88, 0.92))],
    "chair": [((0.55, 0.36, 0.20), (0.45, 0.28, 0.15)), ((0.90, 0.90, 0.88), (0.70, 0.72, 0.75)),
              ((0.15, 0.15, 0.17), (0.35, 0.35, 0.38))],
    "cylinder": [((0.20, 0.40, 0.80), (0.85, 0.85, 0.90)), ((0.80, 0.20, 0.20), (0.95, 0.95, 0.95)),
                 ((0.20, 0.60, 0.30), (0.90, 0.90, 0.70))],
}
_GROUND = [((0.62, 0.60, 0.55), (0.45, 0.43, 0.40)), ((0.55, 0.50, 0.42), (0.40, 0.35, 0.28)),
           ((0.70, 0.70, 0.72), (0.50, 0.50, 0.55))]
_WALL = [((0.85, 0.82, 0.75), (0.75, 0.72, 0.66)), ((0.70, 0.78, 0.82), (0.60, 0.68, 0.72)),
         ((0.82, 0.75, 0.70), (0.72, 0.62, 0.58))]


@dataclass(frozen=True)
class Appearance:
    """Seeded colours (RGB in [0, 1]) and textures of one rendered sequence."""

    skin: tuple
    shirt: tuple
    trousers: tuple
    shoes: tuple
    short_sleeves: bool
    shorts: bool
    object_texture: R.Texture
    ground_texture: R.Texture
    wall_colors: tuple


def appearance(seq: Sequence, seed: int = 0) -> Appearance:
    """The appearance of ``seq`` for ``seed`` (deterministic; differs between sequences)."""
    rng = np.random.default_rng([int(seed), zlib.crc32(seq.sequence_id.encode()), 7])

    def pick(options):
        return options[int(rng.integers(len(options)))]

    a, b = pick(_OBJECT.get(seq.mesh.category, _OBJECT["box"]))
    ga, gb = pick(_GROUND)
    return Appearance(
        skin=pick(_SKIN),
        shirt=pick(_SHIRT),
        trousers=pick(_TROUSERS),
        shoes=pick(_SHOES),
        short_sleeves=bool(rng.random() < 0.5),
        shorts=bool(rng.random() < 0.25),
        # a checker over the planes (x + z, y + z): every face of a box gets a 2-D pattern
        object_texture=R.Texture("checker", float(rng.uniform(0.07, 0.12)), a, b, (1.0, 0.0, 1.0), (0.0, 1.0, 1.0)),
        ground_texture=R.Texture("checker", float(rng.uniform(0.4, 0.6)), ga, gb),
        wall_colors=pick(_WALL),
    )


def body_colors(body, look: Appearance) -> np.ndarray:
    """(V, 3) float32 per-vertex colour of the body: skin, clothing by ``body.part_of_vertex()``."""
    parts = list(body.contact_parts)
    part = body.part_of_vertex()
    colors = np.tile(np.asarray(look.skin, np.float32), (len(part), 1))
    clothing = {
        "torso": look.shirt, "pelvis": look.trousers,
        "left_upper_arm": look.shirt, "right_upper_arm": look.shirt,
        "left_thigh": look.trousers, "right_thigh": look.trousers,
        "left_foot": look.shoes, "right_foot": look.shoes,
    }
    if not look.short_sleeves:
        clothing.update(left_forearm=look.shirt, right_forearm=look.shirt)
    if not look.shorts:
        clothing.update(left_shin=look.trousers, right_shin=look.trousers)
    for name, color in clothing.items():
        if name in parts:
            colors[part == parts.index(name)] = color
    return colors


# --- scene -----------------------------------------------------------------------------------


@dataclass
class Room:
    """Square room around the action: centre (3,) on the floor, unit horizontal axes ``a`` (camera
    0's viewing direction) and ``b``, half side [m], wall height [m]."""

    centre: np.ndarray
    a: np.ndarray
    b: np.ndarray
    half: float
    height: float = WALL_HEIGHT


def room_for(seq: Sequence, camera: Camera) -> Room:
    """A room enclosing every camera centre and the action with ``ROOM_MARGIN`` to spare."""
    traj = seq.trajectories["kinematic"]
    e = np.asarray(camera.world_to_camera, np.float64)
    eyes = -np.einsum("tji,tj->ti", e[:, :, :3], e[:, :, 3])  # -R^T t
    action = np.concatenate([traj.body.root_pos, traj.object.pos]).astype(np.float64)
    centre = (action.min(0) + action.max(0)) / 2
    centre[2] = 0.0
    a = np.array([e[0, 2, 0], e[0, 2, 1], 0.0])  # horizontal part of camera 0's z axis
    a = a / max(np.linalg.norm(a), 1e-9) if np.linalg.norm(a) > 1e-6 else np.array([1.0, 0.0, 0.0])
    b = np.array([-a[1], a[0], 0.0])
    points = np.concatenate([eyes, action]) - centre
    half = float(np.max(np.abs(np.stack([points @ a, points @ b])))) + ROOM_MARGIN
    return Room(centre, a, b, half)


def _faces_camera(camera: Camera, normal: np.ndarray) -> bool:
    """Whether some view ray of some frame points along ``normal`` (3,), i.e. a wall with that
    outward normal can be seen from inside the room (the image corners span every view ray)."""
    W, H = camera.width, camera.height
    corners = np.array([[0, 0, 1], [W, 0, 1], [0, H, 1], [W, H, 1]], np.float64)
    k = np.asarray(camera.intrinsics, np.float64)
    rays = np.stack([(corners[:, 0] - k[:, 2:3]) / k[:, 0:1], (corners[:, 1] - k[:, 3:4]) / k[:, 1:2],
                     np.ones((len(k), 4))], -1)  # (T, 4, 3) camera frame
    world = np.einsum("tji,tcj->tci", np.asarray(camera.world_to_camera, np.float64)[:, :, :3], rays)
    return bool(np.any(world @ normal > 0))


def room_meshes(room: Room, look: Appearance, camera: Camera | None = None) -> list[R.RenderMesh]:
    """Ground quad (instance ``GROUND``, checker along the room axes) and the room's walls as one
    mesh (``WALL``; the same checker in the room axes shows as vertical stripes on every wall),
    world coordinates. With a ``camera``, walls that no frame can see (behind every view) are
    left out: each mesh and triangle costs ray-query time at every pixel."""
    c, a, b, h = room.centre, room.a, room.b, room.half
    up = np.array([0.0, 0.0, 1.0])
    gv, gf = R.quad_mesh(c, h * a, h * b)
    meshes = [R.RenderMesh(gv, gf, GROUND, texture=look.ground_texture)]
    verts, faces = [], []
    for normal, along in ((a, b), (-a, b), (b, a), (-b, a)):
        if camera is None or _faces_camera(camera, normal):
            v, f = R.quad_mesh(c + h * normal + 0.5 * room.height * up, h * along, 0.5 * room.height * up)
            faces.append(f + 4 * len(verts))
            verts.append(v)
    if verts:
        wa, wb = look.wall_colors
        stripes = R.Texture("checker", 0.35, wa, wb, tuple(a), tuple(b))
        meshes.append(R.RenderMesh(np.concatenate(verts), np.concatenate(faces), WALL, texture=stripes))
    return meshes


def light_direction(camera: Camera) -> np.ndarray:
    """(3,) unit world direction towards the light: above, behind and a little right of camera 0."""
    Rm = np.asarray(camera.world_to_camera[0, :, :3], np.float64)
    back = -np.array([Rm[2, 0], Rm[2, 1], 0.0])
    right = np.array([Rm[0, 0], Rm[0, 1], 0.0])
    d = 0.45 * back / max(np.linalg.norm(back), 1e-9) + 0.3 * right + np.array([0.0, 0.0, 0.85])
    return d / np.linalg.norm(d)


def _object_pose(seq: Sequence, t: int) -> np.ndarray:
    o = seq.trajectories["kinematic"].object
    return np.concatenate([o.pos[t], o.quat[t]]).astype(np.float32)


@dataclass
class Frame:
    """One rendered frame: rgb (H, W, 3) uint8, depth (H, W) float32 [m] along camera z
    (0 = sky), instance (H, W) int32 (``PERSON``, ``OBJECT``, ``GROUND``, ``WALL``, -1 = sky)."""

    index: int
    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray

    @property
    def person_mask(self) -> np.ndarray:
        """(H, W) bool: visible body pixels."""
        return self.instance == PERSON

    @property
    def object_mask(self) -> np.ndarray:
        """(H, W) bool: visible object pixels."""
        return self.instance == OBJECT


def _workers(device) -> int:
    """Default render threads: Warp runs a CPU kernel on one thread, so on the CPU device one
    scene per core (up to 4) renders consecutive frames in parallel; one on a GPU."""
    import warp as wp

    wp.init()  # idempotent
    return min(4, os.cpu_count() or 1) if wp.get_device(device).is_cpu else 1


def render_frames(
    seq: Sequence,
    body,
    camera: Camera,
    seed: int = 0,
    device=None,
    chunk: int = 32,
    shadows: bool = True,
    workers: int | None = None,
) -> Iterator[Frame]:
    """Render every frame of ``seq``'s kinematic trajectory through ``camera``, in order.

    The body is skinned ``chunk`` frames at a time and copied into a Warp mesh per frame (BVH
    refit); the object keeps one BVH and moves by its pose. ``device``: Warp device ("cpu",
    "cuda:0"; None = Warp's default). ``seed`` picks the appearance (:func:`appearance`).
    ``workers``: scenes rendering consecutive frames in parallel threads (Warp releases the GIL
    while a kernel runs); default :func:`_workers`. At most ``workers`` frames are in flight.
    """
    traj = seq.trajectories["kinematic"]
    b = traj.body
    T = traj.num_frames
    if camera.intrinsics.shape[0] != T or camera.world_to_camera.shape[0] != T:
        raise ValueError(f"camera has {camera.intrinsics.shape[0]} frames, the sequence {T}")
    look = appearance(seq, seed)
    first = body.forward(b.shape, b.root_pos[:1], b.joint_rot[:1], with_vertices=True).vertices[0]
    meshes = [
        R.RenderMesh(first, body.faces, PERSON, vertex_colors=body_colors(body, look), smooth=True),
        R.RenderMesh(seq.mesh.vertices, seq.mesh.faces, OBJECT, texture=look.object_texture,
                     pose=_object_pose(seq, 0)),
        *room_meshes(room_for(seq, camera), look, camera),
    ]
    n = max(1, min(int(workers or _workers(device)), T))
    scenes = [R.Scene(meshes, device=device) for _ in range(n)]
    light = light_direction(camera)
    W, H = camera.width, camera.height

    def draw(t: int, vertices: np.ndarray) -> Frame:
        scene = scenes[t % n]  # frame t - n, the scene's previous frame, is done before t starts
        scene.update(0, vertices=vertices)
        scene.update(1, pose=_object_pose(seq, t))
        out = R.render(
            scene, camera.intrinsics[t], camera.world_to_camera[t], W, H,
            light_dir=light, ambient=AMBIENT, shadows=shadows, background=SKY,
        )
        return Frame(t, out["rgb"], out["depth"], out["instance"])

    def posed() -> Iterator[tuple[int, np.ndarray]]:
        for start in range(0, T, chunk):
            sl = slice(start, min(start + chunk, T))
            vertices = body.forward(b.shape, b.root_pos[sl], b.joint_rot[sl], with_vertices=True).vertices
            yield from enumerate(vertices, start)

    if n == 1:
        for t, v in posed():
            yield draw(t, v)
        return
    with ThreadPoolExecutor(n, thread_name_prefix="hahoi-render") as pool:
        pending: deque = deque()
        for t, v in posed():
            if len(pending) == n:
                yield pending.popleft().result()
            pending.append(pool.submit(draw, t, v))
        while pending:
            yield pending.popleft().result()


# --- streamed writers ------------------------------------------------------------------------


class _NpyStream:
    """Writes one array of known shape (N, ...) and dtype into an open zip (an .npz), one
    (...)-shaped slice at a time."""

    def __init__(self, archive: zipfile.ZipFile, name: str, shape: tuple, dtype):
        self.shape, self.dtype = tuple(int(s) for s in shape), np.dtype(dtype)
        self.count = 0
        self._file = archive.open(f"{name}.npy", "w", force_zip64=True)
        header = {"descr": np.lib.format.dtype_to_descr(self.dtype), "fortran_order": False, "shape": self.shape}
        np.lib.format.write_array_header_1_0(self._file, header)

    def write(self, item: np.ndarray) -> None:
        item = np.ascontiguousarray(item, dtype=self.dtype)
        if item.shape != self.shape[1:] or self.count >= self.shape[0]:
            raise ValueError(f"slice {self.count} of shape {item.shape} does not fit an array {self.shape}")
        self._file.write(item.tobytes())
        self.count += 1

    def close(self) -> None:
        """Finish the array; ValueError when fewer slices than its shape says were written."""
        self._file.close()
        if self.count != self.shape[0]:
            raise ValueError(f"wrote {self.count} of {self.shape[0]} slices")


    def abort(self) -> None:
        """Close the zip entry if still open (after an error), so the archive can be closed."""
        if not self._file.closed:
            with contextlib.suppress(Exception):
                self._file.close()


def _add_array(archive: zipfile.ZipFile, name: str, value) -> None:
    with archive.open(f"{name}.npy", "w") as f:
        np.lib.format.write_array(f, np.asarray(value), allow_pickle=False)


# --- readers ---------------------------------------------------------------------------------


def load_masks(path) -> dict[str, np.ndarray]:
    """``masks.npz`` -> {"person": (T, H, W) bool, "object": (T, H, W) bool}."""
    with np.load(path) as z:
        bits = np.unpackbits(z["masks"], axis=-1, count=int(z["width"])).astype(bool)
        labels = [str(s) for s in z["labels"]]
    return {name: bits[:, i] for i, name in enumerate(labels)}


def load_depth(path) -> np.ndarray:
    """``depth.npz`` -> (T, H, W) float16 depth [m] along camera z (0 = no surface)."""
    with np.load(path) as z:
        return z["depth"]


def load_camera(path) -> Camera:
    """``camera.json`` -> :class:`Camera` (float32 arrays)."""
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    return Camera(
        intrinsics=np.asarray(doc["intrinsics"], np.float32).reshape(-1, 4),
        world_to_camera=np.asarray(doc["world_to_camera"], np.float32).reshape(-1, 3, 4),
        width=int(doc["width"]),
        height=int(doc["height"]),
    )


# --- ground truth ----------------------------------------------------------------------------


def write_ground_truth(root, sequences: list[Sequence], body, shard_size: int = GROUND_TRUTH_SHARD_SIZE) -> Path:
    """Add ``sequences`` to the ground-truth dataset at ``root`` (created when absent) as new
    shards of up to ``shard_size`` sequences (sorted by id). ValueError when an id is already in
    the dataset or given twice. Returns ``root``."""
    from hahoi_batch.export.shard import DatasetWriter

    root = Path(root)
    writer = DatasetWriter.open(root, body, shard_size)
    existing: set[str] = set()
    index = 0
    for name, manifest in layout.complete_shards(root):
        existing.update(manifest.sequence_ids)
        index = max(index, layout.shard_index(name) + 1)
    seqs = sorted(sequences, key=lambda s: s.sequence_id)
    counts = Counter(s.sequence_id for s in seqs)
    clash = sorted(i for i, n in counts.items() if i in existing or n > 1)
    if clash:
        raise ValueError(f"{root}: ground truth already holds (or was given twice) {', '.join(clash)}")
    for start in range(0, len(seqs), shard_size):
        with writer.shard(index) as shard:
            for seq in seqs[start : start + shard_size]:
                shard.add(seq)
        index += 1
    return root


def ground_truth_ids(root) -> set[str]:
    """Sequence ids in the (complete shards of the) dataset at ``root``; empty when absent."""
    return {sid for _, m in layout.complete_shards(root) for sid in m.sequence_ids}


# --- one sequence ----------------------------------------------------------------------------


@dataclass
class RenderedSequence:
    """What :func:`render_sequence` wrote (see the module docstring for the formats).

    sequence: the ground-truth sequence as stored in the ground-truth dataset (rendered camera,
    source_uri / source_sha256 of the video). ground_truth: the dataset root, None when not
    written. frames: T; seconds: wall time of rendering + encoding [s].
    """

    directory: Path
    video: Path
    sidecar: Path
    template: Path
    masks: Path
    depth: Path
    camera: Path
    ground_truth: Path | None
    sequence: Sequence
    frames: int
    seconds: float

    @property
    def fps(self) -> float:
        """Rendering speed [frames/s]."""
        return self.frames / max(self.seconds, 1e-9)


def _check_size(size) -> tuple[int, int]:
    try:
        W, H = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ValueError(f"size must be (width, height), got {size!r}") from None
    if W < 16 or H < 16 or W % 2 or H % 2:
        raise ValueError(f"size must be even and at least 16x16 px (yuv420p video), got {W}x{H}")
    return W, H


def _ply_bytes(mesh) -> bytes:
    """Binary PLY of an ObjectMesh (its vertices [m] in the object frame and faces)."""
    import trimesh

    tm = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), process=False)
    return tm.export(file_type="ply", encoding="binary")


def _sidecar(seq: Sequence, camera: Camera, prompt: dict | None, kind: str, seed: int) -> dict:
    fx, fy, cx, cy = (float(v) for v in camera.intrinsics[0])
    obj = {"category": seq.mesh.category, "template": "object.ply", "template_unit": "m"}
    if seq.mesh.mass is not None:
        obj["mass"] = float(seq.mesh.mass)
    doc = {
        "sequence_id": seq.sequence_id,
        "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
        "object": obj,
        "notes": f"synthetic benchmark video (hahoi-batch synth, camera={kind}, seed={seed}); "
        f"ground truth: ../{GROUND_TRUTH_DIR}",
    }
    if prompt is not None:
        doc["prompt"] = prompt
    return doc


def render_sequence(
    seq: Sequence,
    body,
    out_dir,
    size=(640, 480),
    camera: str = "static",
    seed: int = 0,
    device=None,
    ground_truth: bool = True,
    workers: int | None = None,
) -> RenderedSequence:
    """Render ``seq`` (a ground-truth sequence, e.g. from ``synth.motion.generate``) into
    ``out_dir`` in the layout of the module docstring.

    size: (W, H) [px], even; camera: ``static`` | ``orbit`` | ``handheld``
    (``synth.cameras``); seed: camera and appearance seed; device: Warp device (None = default);
    ground_truth: add the sequence to ``out_dir/ground_truth`` (False: the caller collects
    ``result.sequence`` and calls :func:`write_ground_truth` itself, as the CLI does);
    workers: render threads (see :func:`render_frames`).
    """
    import time

    from hahoi_batch import __version__, atomic

    W, H = _check_size(size)
    if camera not in cameras.CAMERAS:
        raise ValueError(f"unknown camera {camera!r}; choose from {', '.join(cameras.CAMERAS)}")
    sid = seq.sequence_id
    out_dir = Path(out_dir)
    gt_root = out_dir / GROUND_TRUTH_DIR
    if ground_truth and sid in ground_truth_ids(gt_root):
        raise ValueError(f"{gt_root}: already holds the ground truth of {sid}")
    d = out_dir / sid
    d.mkdir(parents=True, exist_ok=True)
    paths = {
        "video": d / f"{sid}.mp4", "sidecar": d / f"{sid}.mp4.json", "template": d / "object.ply",
        "masks": d / "masks.npz", "depth": d / "depth.npz", "camera": d / "camera.json",
    }

    started = time.perf_counter()
    cam = cameras.make_camera(camera, seq, body, (W, H), seed, cameras.focus_points(seq, body))
    T = seq.num_frames
    prompt = None
    with contextlib.ExitStack() as stack:
        video_tmp = stack.enter_context(atomic.atomic_path(paths["video"]))
        masks_tmp = stack.enter_context(atomic.atomic_path(paths["masks"]))
        depth_tmp = stack.enter_context(atomic.atomic_path(paths["depth"]))
        video = VideoWriter(video_tmp, W, H, seq.fps, crf=CRF)
        stack.callback(video.abort)  # after an error: close the handles, then drop the temporaries
        masks_zip = stack.enter_context(zipfile.ZipFile(masks_tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=6))
        depth_zip = stack.enter_context(zipfile.ZipFile(depth_tmp, "w", zipfile.ZIP_DEFLATED, compresslevel=1))
        masks = _NpyStream(masks_zip, "masks", (T, 2, H, (W + 7) // 8), np.uint8)
        stack.callback(masks.abort)
        depth = _NpyStream(depth_zip, "depth", (T, H, W), np.float16)
        stack.callback(depth.abort)
        for frame in render_frames(seq, body, cam, seed=seed, device=device, workers=workers):
            video.write(frame.rgb)
            obj = frame.object_mask
            masks.write(np.packbits(np.stack([frame.person_mask, obj]), axis=-1))
            depth.write(frame.depth)
            if prompt is None and obj.any():
                rows, cols = np.flatnonzero(obj.any(1)), np.flatnonzero(obj.any(0))
                box = [int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1]
                prompt = {"frame": frame.index, "box": box}
        video.close()
        masks.close()
        depth.close()
        _add_array(masks_zip, "width", W)
        _add_array(masks_zip, "labels", np.array(["person", "object"]))
    seconds = time.perf_counter() - started

    camera_doc = {
        "camera": camera, "seed": int(seed), "width": W, "height": H, "fps": float(seq.fps), "frames": T,
        "conventions": "intrinsics fx, fy, cx, cy [px]; world_to_camera [R | t] with x_cam = R x_world + t, "
        "OpenCV axes (x right, y down, z forward); world z-up, metres",
        "intrinsics": cam.intrinsics.astype(np.float64).tolist(),  # float32 values, exactly
        "world_to_camera": cam.world_to_camera.astype(np.float64).tolist(),
    }
    atomic.write_text(paths["camera"], json.dumps(camera_doc) + "\n")
    atomic.write_bytes(paths["template"], _ply_bytes(seq.mesh))
    sidecar = _sidecar(seq, cam, prompt, camera, seed)
    atomic.write_text(paths["sidecar"], json.dumps(sidecar, indent=1) + "\n")

    traj = seq.trajectories["kinematic"]
    render_params = {"camera": camera, "seed": int(seed), "size": [W, H], "crf": CRF}
    gt = replace(
        seq,
        trajectories={**seq.trajectories, "kinematic": replace(traj, camera=cam)},
        source_uri=str(paths["video"].resolve()),
        source_sha256=atomic.sha256_file(paths["video"])[0],
        config_hash=seq.config_hash or hashlib.sha256(json.dumps(render_params, sort_keys=True).encode()).hexdigest(),
        code_version=seq.code_version or __version__,
    )
    if ground_truth:
        write_ground_truth(gt_root, [gt], body)
    return RenderedSequence(
        directory=d, ground_truth=gt_root if ground_truth else None, sequence=gt, frames=T, seconds=seconds,
        **paths,
    )


def render_corpus(out: Path, specs: list[dict], size: tuple[int, int] = (640, 480), camera: str = "static",
                  seed: int = 0, device: str | None = None, log=None) -> list[RenderedSequence]:
    """Render synthetic specs (``runner.demo.demo_specs``) into a benchmark corpus at ``out``, with
    its ground-truth dataset in ``out / GROUND_TRUTH_DIR``; ``log`` gets one progress line per video."""
    import time

    from hahoi_batch.bodies import load_body
    from hahoi_batch.synth.motion import SynthSpec, generate

    body = load_body("anny")
    out = Path(out)
    width, height = size
    done, pending, frames, seconds = [], [], 0, 0.0
    started = time.perf_counter()
    for i, spec in enumerate(specs, start=1):
        seq = generate(SynthSpec.from_dict({**spec, "width": width, "height": height}), body)
        r = render_sequence(seq, body, out, size=size, camera=camera, seed=seed, device=device, ground_truth=False)
        frames, seconds = frames + r.frames, seconds + r.seconds
        if log:
            log(f"[{i}/{len(specs)}] {seq.sequence_id}: {r.frames} frames {width}x{height} {camera} camera, {r.seconds:.1f} s ({r.fps:.1f} frames/s)")
        pending.append(r.sequence)
        done.append(r)
        if len(pending) == GROUND_TRUTH_SHARD_SIZE or i == len(specs):
            write_ground_truth(out / GROUND_TRUTH_DIR, pending, body)
            pending = []
    if log:
        log(f"rendered {len(specs)} videos, {frames} frames in {time.perf_counter() - started:.1f} s ({frames / max(seconds, 1e-9):.1f} frames/s rendering)")
    return done
