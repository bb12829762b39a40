"""Previews of one sequence: the reconstruction drawn over its video, in 3D, and through physics.

Each preview frame is three panels side by side, ``height`` pixels high:

- (a) **overlay**: body and object rendered with the stored camera over the input video frame;
- (b) **kinematic**: the kinematic trajectory (tau*) from a fixed three-quarter camera, with the
  ground;
- (c) **physics**: the physics trajectory from the same camera, or, where the sequence is not
  simulation-ready, the kinematic reference dimmed, framed in red and labelled with the reason.

Body parts in contact with the object (the trajectory's ``contacts``) are drawn in orange. The
renderer is the project's own (``geometry.render``, Warp on the CPU or a GPU).
:func:`write_preview` writes ``<id>.mp4``, ``<id>.png`` (a contact sheet) and ``<id>.thumb.jpg``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hahoi_batch import atomic, layout
from hahoi_batch.geometry import render as R
from hahoi_batch.review.config import PreviewConfig
from hahoi_batch.structures import Sequence, Trajectory
from hahoi_batch.video import InputError, VideoWriter, frames_at

PERSON, OBJECT, GROUND = 1, 2, 3
"""Instance ids of the preview's meshes (-1 = background)."""

BODY_COLOR = (0.55, 0.70, 0.92)
CONTACT_COLOR = (1.0, 0.45, 0.1)
OBJECT_COLOR = (0.95, 0.80, 0.30)
OVERLAY_ALPHA = 0.6
"""Weight of the rendered meshes over the video in panel (a)."""
FAIL_RED = (230, 40, 40)
OK_GREEN = (60, 200, 90)
VIEW_DIRECTION = np.array([1.0, -1.3, 0.8])
"""From the scene's centre towards the three-quarter camera of panels (b) and (c) (world, z up)."""


@dataclass
class PreviewFrame:
    """One preview frame.

    index: frame index in the sequence; image: (h, W, 3) uint8 RGB, the three panels side by side;
    overlay_instance: (h, w) int32 instance ids of panel (a) (``PERSON``, ``OBJECT``, -1).
    """

    index: int
    image: np.ndarray
    overlay_instance: np.ndarray


@dataclass
class PreviewFiles:
    """What :func:`write_preview` wrote: video (MP4), sheet (PNG), thumbnail (JPEG); frames shown."""

    sequence_id: str
    video: Path
    sheet: Path
    thumbnail: Path
    frames: int


def frame_indices(num_frames: int, max_frames: int) -> np.ndarray:
    """(K,) int frame indices, every ``ceil(T / max_frames)``-th frame from 0 (K <= max_frames)."""
    if num_frames <= 0:
        raise ValueError("the sequence has no frames")
    stride = -(-num_frames // max_frames)
    return np.arange(0, num_frames, stride)


def source_video(uri: str) -> Path | None:
    """The local video file behind a sequence's ``source_uri``, or None (remote, missing, or a
    synthetic spec)."""
    path = uri[len("file://"):] if uri.startswith("file://") else uri
    if re.match(r"^[a-z][a-z0-9+.-]*://", path) or path.endswith(".synth.json"):
        return None
    p = Path(path)
    return p if p.is_file() else None


def view_camera(trajectories: list[Trajectory], width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The fixed three-quarter camera of panels (b) and (c): intrinsics (4,) and world_to_camera
    (3, 4), framing every trajectory's body and object over the whole sequence."""
    from hahoi_batch.synth.cameras import look_at

    pts = np.concatenate([np.concatenate([t.body.joint_pos.reshape(-1, 3), t.object.pos]) for t in trajectories])
    lo, hi = pts.min(0), pts.max(0)
    target = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, max(0.5, (lo[2] + hi[2]) / 2)])
    f = 1.1 * width
    extent = max(float(np.linalg.norm(hi - lo)), 1.2) + 0.6
    dist = 0.8 * extent * f / min(width, height)
    eye = target + dist * VIEW_DIRECTION / np.linalg.norm(VIEW_DIRECTION)
    rot = look_at(eye, target)
    w2c = np.concatenate([rot, (-rot @ eye)[:, None]], axis=1).astype(np.float32)
    return np.array([f, f, width / 2, height / 2], np.float32), w2c


def _pose(traj: Trajectory, t: int) -> np.ndarray:
    return np.concatenate([traj.object.pos[t], traj.object.quat[t]]).astype(np.float32)


def _even(x: float) -> int:
    return max(2, int(round(x / 2)) * 2)


def _label(img: np.ndarray, text: str, color=(255, 255, 255), row: int = 0) -> None:
    import cv2

    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.42, 1)
    y = 15 + 16 * row
    img[max(0, y - th - 3):y + 4, :tw + 9] //= 3  # a dark band keeps the text readable on any background
    cv2.putText(img, text, (5, y), cv2.FONT_HERSHEY_SIMPLEX, 0.42, color, 1, cv2.LINE_AA)


class _Panel:
    """One view of one trajectory: a kept scene (body, object, optional ground) whose body is
    re-posed and recoloured per frame."""

    def __init__(self, seq: Sequence, body, traj: Trajectory, ground: np.ndarray | None, device):
        """ground: (x, y, half side) [m] of a checker ground square at z = 0, or None for none."""
        self.traj = traj
        self.part_of_vertex = np.asarray(body.part_of_vertex())
        b = traj.body
        first = body.forward(b.shape, b.root_pos[:1], b.joint_rot[:1], with_vertices=True).vertices[0]
        meshes = [
            R.RenderMesh(first, body.faces, PERSON, vertex_colors=self._colors(traj.contacts[0]), smooth=True),
            R.RenderMesh(seq.mesh.vertices, seq.mesh.faces, OBJECT, color=OBJECT_COLOR, pose=_pose(traj, 0)),
        ]
        if ground is not None:
            gv, gf = R.quad_mesh((ground[0], ground[1], 0.0), (ground[2], 0.0, 0.0), (0.0, ground[2], 0.0))
            meshes.append(R.RenderMesh(gv, gf, GROUND, texture=R.Texture("checker", 0.5)))
        self.scene = R.Scene(meshes, device=device)
        self.contact_row = np.asarray(traj.contacts[0], bool)

    def _colors(self, contact_row) -> np.ndarray:
        colors = np.tile(np.asarray(BODY_COLOR, np.float32), (len(self.part_of_vertex), 1))
        parts = np.flatnonzero(np.asarray(contact_row, bool))
        colors[np.isin(self.part_of_vertex, parts)] = CONTACT_COLOR
        return colors

    def draw(self, t: int, vertices: np.ndarray, K, w2c, width: int, height: int, background=(0.93, 0.93, 0.95)) -> dict:
        self.scene.update(0, vertices=vertices)
        row = np.asarray(self.traj.contacts[t], bool)
        if not np.array_equal(row, self.contact_row):  # re-upload colours only when the contact set changes
            self.scene.update(0, vertex_colors=self._colors(row))
            self.contact_row = row
        self.scene.update(1, pose=_pose(self.traj, t))
        return R.render(self.scene, K, w2c, width, height, background=background)


def render_preview(seq: Sequence, body, config: PreviewConfig = PreviewConfig(), video: Path | None = None,
                   chunk: int = 32) -> Iterator[PreviewFrame]:
    """Yield the preview frames of ``seq`` (at most ``config.max_frames``), in order.

    body: the sequence's body model (``bodies.load_body``); video: the source video for panel (a)
    (None: a plain background). A video that cannot be read gives a plain background too (the
    preview says so), so a preview never fails on its input.
    """
    if seq.body_model != body.name:
        raise ValueError(f"sequence {seq.sequence_id!r} uses body model {seq.body_model!r}, not {body.name!r}")
    kin = seq.trajectories["kinematic"]
    phys = seq.trajectories.get("physics")
    T = kin.num_frames
    idx = frame_indices(T, config.max_frames)
    cam = kin.camera
    h = _even(config.height)
    s = h / cam.height
    wa, w3 = _even(cam.width * s), _even(h * 4 / 3)
    K3, w2c3 = view_camera([kin] + ([phys] if phys is not None else []), w3, h)
    # the ground: a square (x, y, half side) [m] under the body, reaching past the 3D camera
    eye = -w2c3[:, :3].T @ w2c3[:, 3]
    under = kin.body.root_pos[:, :2].mean(0)
    ground = np.array([under[0], under[1], 4.0 + float(np.linalg.norm(eye[:2] - under))])
    device = config.device
    overlay = _Panel(seq, body, kin, None, device)
    kin3 = _Panel(seq, body, kin, ground, device)
    phys3 = _Panel(seq, body, phys, ground, device) if phys is not None else None
    sim = seq.simulation
    status = "not run" if sim is None else sim.status
    reason = None if sim is None else sim.reason

    frames = _video_frames(video, kin.source_time[idx], (wa, h))
    note = None if video is not None else "no source video"
    for start in range(0, len(idx), chunk):
        sel = idx[start:start + chunk]
        v_kin = body.forward(kin.body.shape, kin.body.root_pos[sel], kin.body.joint_rot[sel], with_vertices=True).vertices
        v_phys = (body.forward(phys.body.shape, phys.body.root_pos[sel], phys.body.joint_rot[sel], with_vertices=True).vertices
                  if phys is not None else None)
        for j, t in enumerate(sel):
            t = int(t)
            bg = next(frames, None)
            if bg is None:
                if note is None:
                    note = "source video unreadable"
                bg = np.full((h, wa, 3), 60, np.uint8)
            Ka = cam.intrinsics[t] * np.float32(s)
            a = overlay.draw(t, v_kin[j], Ka, cam.world_to_camera[t], wa, h, background=(0, 0, 0))
            hit = (a["instance"] >= 0)[..., None]
            panel_a = np.where(hit, (OVERLAY_ALPHA * a["rgb"] + (1 - OVERLAY_ALPHA) * bg).astype(np.uint8), bg)
            _label(panel_a, f"overlay  frame {t + 1}/{T}")
            if note:
                _label(panel_a, note, (255, 210, 120), row=1)
            kin_rgb = kin3.draw(t, v_kin[j], K3, w2c3, w3, h)["rgb"]
            panel_b = kin_rgb.copy()
            _label(panel_b, "kinematic")
            if phys3 is not None:
                panel_c = phys3.draw(t, v_phys[j], K3, w2c3, w3, h)["rgb"].copy()
                _label(panel_c, f"physics: {status}", OK_GREEN if status == "success" else FAIL_RED)
            else:
                panel_c = (kin_rgb * 0.45).astype(np.uint8)  # the reference, dimmed: the same render as (b)
                colour = FAIL_RED if sim is not None else (200, 200, 200)
                _label(panel_c, f"physics: {status}", colour)
                if reason:
                    for k, line in enumerate(_wrap(reason, 40)[:3]):
                        _label(panel_c, line, colour, row=1 + k)
                if sim is not None:
                    panel_c[:3], panel_c[-3:], panel_c[:, :3], panel_c[:, -3:] = FAIL_RED, FAIL_RED, FAIL_RED, FAIL_RED
            yield PreviewFrame(t, np.concatenate([panel_a, panel_b, panel_c], axis=1), a["instance"])


def _wrap(text: str, width: int) -> list[str]:
    words, lines, cur = text.split(), [], ""
    for w in words:
        if cur and len(cur) + 1 + len(w) > width:
            lines.append(cur)
            cur = w
        else:
            cur = f"{cur} {w}".strip()
    return lines + ([cur] if cur else [])


def _video_frames(video: Path | None, times: np.ndarray, size: tuple[int, int]) -> Iterator[np.ndarray]:
    """The video's frames at ``times`` (upright, ``size`` (w, h)); stops early on a decoding error."""
    if video is None:
        return
    import av

    try:
        for _, img in frames_at(video, times, size=size):
            yield img
    except (InputError, OSError, ValueError, av.error.FFmpegError):
        return


def _encode(path: Path, image: np.ndarray, ext: str, params=()) -> None:
    import cv2

    ok, buf = cv2.imencode(ext, np.ascontiguousarray(image[..., ::-1]), list(params))
    if not ok:
        raise RuntimeError(f"could not encode {path}")
    atomic.write_bytes(path, buf.tobytes())


def write_preview(seq: Sequence, body, out_dir: str | Path, config: PreviewConfig = PreviewConfig(),
                  video: Path | None = None) -> PreviewFiles:
    """Write ``<out_dir>/<id>.mp4``, ``<id>.png`` (``config.sheet_frames`` frames stacked) and
    ``<id>.thumb.jpg`` (panel (a) of the middle frame, 160 px high). Each file is written atomically."""
    import cv2

    if not re.fullmatch(layout.SEQUENCE_ID_PATTERN, seq.sequence_id):
        raise ValueError(f"not a sequence id: {seq.sequence_id!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    idx = frame_indices(seq.num_frames, config.max_frames)
    want_sheet = set(np.unique(np.linspace(0, len(idx) - 1, config.sheet_frames).round().astype(int)).tolist())
    middle = len(idx) // 2
    stride = int(idx[1] - idx[0]) if len(idx) > 1 else 1
    paths = {k: out / f"{seq.sequence_id}{ext}" for k, ext in (("video", ".mp4"), ("sheet", ".png"), ("thumb", ".thumb.jpg"))}
    sheet, thumb, n = [], None, 0
    with atomic.atomic_path(paths["video"]) as tmp:
        writer = None
        try:
            for k, frame in enumerate(render_preview(seq, body, config, video)):
                if writer is None:
                    h, w = frame.image.shape[:2]
                    writer = VideoWriter(tmp, w, h, max(1.0, seq.fps / stride), crf=26)
                writer.write(frame.image)
                if k in want_sheet:
                    sheet.append(frame.image)
                if k == middle:
                    wa = frame.overlay_instance.shape[1]
                    a = frame.image[:, :wa]
                    thumb = cv2.resize(a, (_even(wa * 160 / a.shape[0]), 160), interpolation=cv2.INTER_AREA)
                n += 1
            writer.close()
        except BaseException:
            if writer is not None:
                writer.abort()
            raise
    _encode(paths["sheet"], np.concatenate(sheet, axis=0), ".png", (cv2.IMWRITE_PNG_COMPRESSION, 9))
    _encode(paths["thumb"], thumb, ".jpg", (cv2.IMWRITE_JPEG_QUALITY, 85))
    return PreviewFiles(seq.sequence_id, paths["video"], paths["sheet"], paths["thumb"], n)


def preview_dataset(path: str | Path, sequence_ids: list[str] | None = None, out: str | Path | None = None,
                    config: PreviewConfig = PreviewConfig(), body_loader=None, log=None) -> list[PreviewFiles]:
    """Previews of the sequences of a dataset root or of one shard directory (all, or
    ``sequence_ids``) into ``out`` (default ``<root>/previews``). ``body_loader``: the dataset's
    body-model name -> body model (default ``bodies.load_body``); ``log`` gets one line per sequence."""
    from hahoi_batch.bodies import load_body
    from hahoi_batch.dataset import open_dataset

    p = Path(path)
    shard = None
    if (p / layout.MANIFEST_JSON).is_file() and not (p / layout.DATASET_JSON).is_file():
        shard, p = p.name, p.parent.parent
    ds = open_dataset(p)
    if shard is not None:
        ds = ds.filter(lambda row: row["shard"] == shard)
    ids = ds.sequence_ids if not sequence_ids else list(sequence_ids)
    missing = [i for i in ids if i not in set(ds.sequence_ids)]
    if missing:
        raise KeyError(f"{path}: no sequence {', '.join(map(repr, missing[:5]))} (it has {len(ds)})")
    body = (body_loader or load_body)(ds.body_model.name)
    out_dir = Path(out) if out is not None else p / PREVIEW_DIR
    written = []
    for i, sid in enumerate(ids, 1):
        seq = ds.load_sequence(sid)
        files = write_preview(seq, body, out_dir, config, source_video(seq.source_uri))
        written.append(files)
        if log:
            log(f"[{i}/{len(ids)}] {sid}: {files.frames} frames -> {files.video}")
    return written


PREVIEW_DIR = "previews"
"""Previews of a dataset live in ``<root>/previews`` (beside ``job_report.json``, outside the shards)."""
