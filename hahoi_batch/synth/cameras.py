"""Camera trajectories for rendering a synthetic sequence: static, orbit and handheld.

Every function returns a :class:`hahoi_batch.structures.Camera` for one image size: intrinsics
(T, 4) fx, fy, cx, cy [px] and world_to_camera (T, 3, 4) ``[R | t]`` with x_cam = R x_world + t
(OpenCV axes: x right, y down, z forward), float32. All three start from the static camera that
``synth.motion.generate`` chose for the sequence (its position, orientation and horizontal field of
view), so a sequence rendered with each camera is seen from about the same side:

* ``static``: that camera, with its intrinsics rescaled to the image size (the horizontal field of
  view is kept; the principal point is the image centre). When the size equals the sequence's own
  camera size, it is the sequence's camera unchanged.
* ``orbit``: the camera circles the action centre at a constant height and radius, looking at it,
  at a seeded 8-15 degrees per second (seeded direction), starting at the static camera's place.
* ``handheld``: the static camera plus a smooth seeded shake: up to 3 cm of translation and 1.5
  degrees of rotation per camera axis, each a sum of three low-frequency sinusoids (0.1-1.2 Hz),
  on top of a slow pan (yaw) of a seeded 2-4 degrees amplitude and a 20 s period.

Framing: the *action* is the body (every ``FOCUS_STRIDE``-th vertex) and the object (its mesh
vertices) of each frame. A trajectory is accepted when, in every frame, every action point of that
frame projects inside the image with a ``MARGIN`` border and lies at least ``MIN_DEPTH`` in front
of the camera; otherwise the camera is moved back (the orbit radius grows, the static and handheld
cameras step back along their optical axis) by 8% at a time until it is.

Randomness comes from ``numpy.random.default_rng([seed, crc32(sequence_id), kind])``, so one seed
gives different but reproducible cameras for the sequences of a corpus.
"""

from __future__ import annotations

import zlib

import numpy as np

from hahoi_batch.geometry.camera import project  # noqa: F401 - re-exported for the synthetic camera checks

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.structures import Camera, Sequence

CAMERAS = ("static", "orbit", "handheld")
"""Camera trajectory kinds, as accepted by :func:`make_camera`."""

MARGIN = 0.05
"""Border (fraction of the image width / height) the action must stay inside."""

MIN_DEPTH = 1.0
"""Smallest camera depth [m] of an action point."""

FOCUS_STRIDE = 25
"""Every this many-th body vertex is an action point for the framing test."""

_UP = np.array([0.0, 0.0, 1.0])
_FIT_STEPS = 60
_FIT_GROWTH = 1.08


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """World-to-camera rotations (..., 3, 3) of cameras at ``eye`` (..., 3) looking at ``target``
    (..., 3) [m] with the world z axis up in the image (OpenCV axes; rows are the camera axes)."""
    z = _unit(np.asarray(target, np.float64) - np.asarray(eye, np.float64))
    x = _unit(np.cross(z, _UP))
    return np.stack([x, np.cross(z, x), z], axis=-2)


def in_frame(camera: Camera, focus: np.ndarray, margin: float = MARGIN) -> np.ndarray:
    """(T,) bool: whether every action point (T, N, 3) of each frame is inside the image (with a
    ``margin`` border) and at least ``MIN_DEPTH`` in front of the camera."""
    uv, z = project(focus, camera)
    W, H = camera.width, camera.height
    inside = (
        (uv[..., 0] > margin * W)
        & (uv[..., 0] < (1 - margin) * W)
        & (uv[..., 1] > margin * H)
        & (uv[..., 1] < (1 - margin) * H)
        & (z > MIN_DEPTH)
    )
    return inside.all(axis=1)


def focus_points(seq: Sequence, body, stride: int = FOCUS_STRIDE, chunk: int = 128) -> np.ndarray:
    """Action points (T, N, 3) float64 [m]: every ``stride``-th posed body vertex and every object
    vertex, per frame (the body is skinned ``chunk`` frames at a time)."""
    traj = seq.trajectories["kinematic"]
    b, o = traj.body, traj.object
    out = []
    for s in range(0, traj.num_frames, chunk):
        sl = slice(s, s + chunk)
        v = body.forward(b.shape, b.root_pos[sl], b.joint_rot[sl], with_vertices=True).vertices
        obj = rot.rotate(o.quat[sl, None], seq.mesh.vertices[None]) + o.pos[sl, None]
        out.append(np.concatenate([v[:, ::stride], obj], axis=1).astype(np.float64))
    return np.concatenate(out)


def _rng(seq: Sequence, seed: int, kind: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(seq.sequence_id.encode()), CAMERAS.index(kind)])


def _intrinsics(seq: Sequence, size: tuple[int, int]) -> np.ndarray:
    """(T, 4) intrinsics for ``size`` keeping the sequence camera's horizontal field of view."""
    cam = seq.trajectories["kinematic"].camera
    W, H = size
    fx = np.asarray(cam.intrinsics, np.float64)[:, 0] * (W / cam.width)
    fy = np.asarray(cam.intrinsics, np.float64)[:, 1] * (W / cam.width)
    return np.stack([fx, fy, np.full_like(fx, W / 2), np.full_like(fx, H / 2)], -1)


def _camera(intrinsics: np.ndarray, R: np.ndarray, eye: np.ndarray, size) -> Camera:
    """Camera from (T, 4) intrinsics, (T, 3, 3) world-to-camera rotations, (T, 3) centres."""
    t = -np.einsum("tij,tj->ti", R, eye)
    return Camera(
        intrinsics=np.asarray(intrinsics, np.float32),
        world_to_camera=np.concatenate([R, t[..., None]], axis=-1).astype(np.float32),
        width=int(size[0]),
        height=int(size[1]),
    )


def _centre(focus: np.ndarray) -> np.ndarray:
    """(3,) centre of the bounding box of every action point of every frame [m]."""
    flat = focus.reshape(-1, 3)
    return (flat.min(axis=0) + flat.max(axis=0)) / 2


def _fit(build, focus: np.ndarray, what: str) -> Camera:
    """Call ``build(scale)`` with scale = 1, 1.08, 1.08^2, ... until its camera frames the action
    in every frame; ValueError after ``_FIT_STEPS`` tries."""
    scale = 1.0
    for _ in range(_FIT_STEPS):
        cam = build(scale)
        if in_frame(cam, focus).all():
            return cam
        scale *= _FIT_GROWTH
    raise ValueError(f"{what}: cannot frame the action (it does not fit the image)")


def _static_pose(seq: Sequence, size, focus: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intrinsics (T, 4), rotation (3, 3) and centre (3,) of the fitted static camera."""
    cam = seq.trajectories["kinematic"].camera
    e = np.asarray(cam.world_to_camera[0], np.float64)
    R, eye0 = e[:, :3], -e[:, :3].T @ e[:, 3]
    K = _intrinsics(seq, size)
    distance = float(np.linalg.norm(eye0 - _centre(focus)))
    T = len(K)

    def build(scale):  # step back along the optical axis by (scale - 1) x the distance
        eye = eye0 - (scale - 1.0) * distance * R[2]
        return _camera(K, np.repeat(R[None], T, 0), np.repeat(eye[None], T, 0), size)

    fitted = _fit(build, focus, f"{seq.sequence_id}: static camera")
    e = np.asarray(fitted.world_to_camera[0], np.float64)
    return K, R, -R.T @ e[:, 3]


def static_camera(seq: Sequence, body, size=(640, 480), seed: int = 0, focus=None) -> Camera:
    """The sequence's own static camera for an image ``size`` (W, H) [px]; see the module
    docstring. ``seed`` is unused (the static camera is the sequence's). ``focus``: precomputed
    :func:`focus_points`."""
    cam = seq.trajectories["kinematic"].camera
    focus = focus_points(seq, body) if focus is None else focus
    if (cam.width, cam.height) == tuple(size) and in_frame(cam, focus).all():
        return Camera(
            intrinsics=np.array(cam.intrinsics, np.float32),
            world_to_camera=np.array(cam.world_to_camera, np.float32),
            width=int(cam.width),
            height=int(cam.height),
        )
    K, R, eye = _static_pose(seq, size, focus)
    T = len(K)
    return _camera(K, np.repeat(R[None], T, 0), np.repeat(eye[None], T, 0), size)


def orbit_camera(
    seq: Sequence, body, size=(640, 480), seed: int = 0, focus=None, speed_deg: float | None = None
) -> Camera:
    """A camera circling the action centre, looking at it (see the module docstring).

    speed_deg: angular speed [deg/s]; default a seeded 8-15 deg/s. The sign (direction) is seeded.
    """
    rng = _rng(seq, seed, "orbit")
    focus = focus_points(seq, body) if focus is None else focus
    K, R, eye0 = _static_pose(seq, size, focus)
    centre = _centre(focus)
    speed = np.deg2rad(rng.uniform(8.0, 15.0) if speed_deg is None else float(speed_deg))
    speed *= 1.0 if rng.random() < 0.5 else -1.0
    T = len(K)
    angle = np.arctan2(eye0[1] - centre[1], eye0[0] - centre[0]) + speed * np.arange(T) / seq.fps
    radius = float(np.hypot(*(eye0[:2] - centre[:2])))

    def build(scale):
        eye = np.stack(
            [
                centre[0] + scale * radius * np.cos(angle),
                centre[1] + scale * radius * np.sin(angle),
                np.full(T, eye0[2]),
            ],
            -1,
        )
        return _camera(K, look_at(eye, np.broadcast_to(centre, eye.shape)), eye, size)

    return _fit(build, focus, f"{seq.sequence_id}: orbit camera")


def _wobble(rng, t: np.ndarray, amplitude: float, f_lo: float = 0.1, f_hi: float = 1.2) -> np.ndarray:
    """(T,) smooth zero-mean signal: three sinusoids of seeded frequency [Hz] and phase, scaled
    so that the peak is about ``amplitude``."""
    freqs = rng.uniform(f_lo, f_hi, 3)
    phases = rng.uniform(0.0, 2 * np.pi, 3)
    weights = rng.uniform(0.5, 1.0, 3)
    s = (weights[:, None] * np.sin(2 * np.pi * freqs[:, None] * t[None] + phases[:, None])).sum(0)
    return amplitude * s / weights.sum()


def handheld_camera(
    seq: Sequence,
    body,
    size=(640, 480),
    seed: int = 0,
    focus=None,
    shake_m: float = 0.03,
    shake_deg: float = 1.5,
) -> Camera:
    """The static camera held by hand (see the module docstring).

    shake_m: peak translation per camera axis [m]; shake_deg: peak rotation per axis [deg]
    (pitch, yaw, roll), plus a slow pan (yaw) of a seeded 2-4 degrees amplitude, 20 s period.
    """
    rng = _rng(seq, seed, "handheld")
    focus = focus_points(seq, body) if focus is None else focus
    K, R0, eye0 = _static_pose(seq, size, focus)
    T = len(K)
    t = np.arange(T) / seq.fps
    shift = np.stack([_wobble(rng, t, shake_m * s) for s in rng.uniform(0.6, 1.0, 3)], -1)  # camera axes
    angles = np.deg2rad(np.stack([_wobble(rng, t, shake_deg * s) for s in rng.uniform(0.6, 1.0, 3)], -1))
    angles[:, 1] += np.deg2rad(rng.uniform(2.0, 4.0)) * np.sin(2 * np.pi * t / 20.0 + rng.uniform(0, 2 * np.pi))
    # rotation of the camera about its own axes: R = dR R0 with dR from (pitch, yaw, roll)
    dR = rot.to_matrix(rot.from_axis_angle(angles))
    R = np.einsum("tij,jk->tik", dR, R0)
    distance = float(np.linalg.norm(eye0 - _centre(focus)))

    def build(scale):
        eye = eye0 - (scale - 1.0) * distance * R0[2] + shift @ R0  # R0^T shift
        return _camera(K, R, eye, size)

    return _fit(build, focus, f"{seq.sequence_id}: handheld camera")


_BUILDERS = {"static": static_camera, "orbit": orbit_camera, "handheld": handheld_camera}


def make_camera(kind: str, seq: Sequence, body, size=(640, 480), seed: int = 0, focus=None) -> Camera:
    """Camera trajectory ``kind`` (one of ``CAMERAS``) for ``seq`` at image ``size`` (W, H) [px]."""
    if kind not in _BUILDERS:
        raise ValueError(f"unknown camera {kind!r}; choose from {', '.join(CAMERAS)}")
    W, H = (int(v) for v in size)
    if W < 16 or H < 16:
        raise ValueError(f"image size must be at least 16x16 px, got {W}x{H}")
    return _BUILDERS[kind](seq, body, (W, H), seed, focus)
