"""Video decoding and encoding with PyAV: metadata, rotation, variable frame rate, streaming frames.

Frames are yielded upright (rotation metadata applied) in their original resolution; the
presentation time of every frame is kept, so variable-frame-rate sources keep their timing.
:func:`frames_at` reads a few frames of a long video (seeking past the gaps, scaled on decoding);
:class:`VideoWriter` encodes H.264 MP4 one frame at a time.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np


class InputError(ValueError):
    """The input itself is unusable (corrupt, empty, not a video...). Not retried."""


@dataclass(frozen=True)
class VideoInfo:
    """What a full decode pass learned about a video.

    width, height: upright frame size [px] (after rotation).
    fps: nominal frame rate [1/s] (average rate of the stream, or frames / duration).
    frame_count: decoded frames.
    rotation: clockwise degrees the stored frames must be rotated to be upright (0/90/180/270).
    times: (frame_count,) presentation times [s], from 0.
    variable_rate: True when frame intervals differ by more than 10% from 1/fps.
    codec: codec name.
    """

    width: int
    height: int
    fps: float
    frame_count: int
    rotation: int
    times: tuple[float, ...]
    variable_rate: bool
    codec: str


def _open(path: Path):
    import av

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: file not found")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: empty file (0 bytes)")
    try:
        container = av.open(str(path), metadata_errors="ignore")
    except av.error.FFmpegError as e:  # InvalidDataError and friends
        raise InputError(f"{path}: not a readable video file ({e.__class__.__name__}: {e})") from None
    if not container.streams.video:
        container.close()
        raise InputError(f"{path}: no video stream (streams: {[s.type for s in container.streams] or 'none'})")
    return container


def _rotation(stream, first_frame) -> int:
    """Clockwise rotation [deg] to make frames upright, from the display matrix or 'rotate' tag."""
    deg = None
    rot = getattr(first_frame, "rotation", None)  # PyAV >= 13: counter-clockwise display rotation
    if rot is not None:
        deg = -int(rot)
    if not deg:
        tag = stream.metadata.get("rotate") if stream.metadata else None
        if tag is not None:
            try:
                deg = int(float(tag))
            except ValueError:
                deg = 0
    return int(round((deg or 0) / 90.0)) * 90 % 360


def probe(path: str | Path, max_frames: int = 100_000, max_pixels: int = 7680 * 4320) -> VideoInfo:
    """Decode the whole video once (without converting pixels) and return its metadata.

    Raises InputError for files that are missing, empty, not video, have no decodable frame, are
    truncated (a decoding error, or decoded frames ending before the duration the container
    presents), or exceed the limits.

    The frame count is what the decoder presents, with edit lists applied. The container's sample
    count is not evidence of truncation: an MP4 cut without re-encoding (``ffmpeg -ss ... -c copy``)
    keeps the samples before its first presented frame, hidden by its edit list.
    """
    import av

    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        presented_end = _presented_end(container, stream)
        times = []
        rotation = 0
        width = height = 0
        tb = float(stream.time_base) if stream.time_base else None
        try:
            for i, frame in enumerate(container.decode(stream)):
                if i == 0:
                    rotation = _rotation(stream, frame)
                    width, height = frame.width, frame.height
                    if width * height > max_pixels:
                        raise InputError(f"{path}: frame size {width}x{height} exceeds max_pixels={max_pixels}")
                if i >= max_frames:
                    raise InputError(f"{path}: more than max_frames={max_frames} frames")
                t = frame.time if frame.time is not None else (frame.pts * tb if frame.pts is not None and tb else None)
                times.append(float(t) if t is not None else float("nan"))
        except av.error.FFmpegError as e:
            if not times:
                raise InputError(f"{path}: cannot decode any frame ({e.__class__.__name__}: {e})") from None
            raise InputError(f"{path}: decoding failed after {len(times)} frames, file is corrupt or truncated ({e})") from None
        if not times:
            raise InputError(f"{path}: the video stream has no decodable frames")
        rate = stream.average_rate or stream.guessed_rate
        fps = float(rate) if rate else 0.0
        t = np.asarray(times, dtype=np.float64)
        if presented_end is not None and not np.isnan(t).any() and len(t) > 1:
            step = float(np.median(np.diff(t))) if len(t) > 2 else t[1] - t[0]
            span = t[-1] - t[0] + step  # the last frame is shown for one interval
            presented = presented_end - t[0]  # from the first presented frame (a stream may start late)
            if span < 0.9 * presented - 2 * step:
                raise InputError(f"{path}: truncated: frames end at {span:.2f} s of the {presented:.2f} s the container "
                                 f"presents ({len(t)} frames decoded)")
        if np.isnan(t).any():  # no timestamps: assume a constant rate
            t = np.arange(len(t)) / (fps or 30.0)
        t = t - t[0]
        if not (fps > 0 and math.isfinite(fps)):
            fps = (len(t) - 1) / t[-1] if len(t) > 1 and t[-1] > 0 else 30.0
        dt = np.diff(t)
        variable = bool(len(dt) and np.any(np.abs(dt - 1.0 / fps) > 0.1 / fps))
        if rotation in (90, 270):
            width, height = height, width
        return VideoInfo(width, height, fps, len(t), rotation, tuple(t.tolist()), variable, stream.codec_context.name)
    finally:
        container.close()


def _presented_end(container, stream) -> float | None:
    """Presentation time [s] at which the video ends, in the stream's clock (edit lists applied), or
    None when the container does not say. Durations count from the stream's (or container's)
    start time, which need not be 0."""
    if stream.duration and stream.time_base:
        tb = float(stream.time_base)
        return (stream.start_time or 0) * tb + stream.duration * tb
    if container.duration:  # AV_TIME_BASE; some muxers (Matroska) count the duration from 0, not from the start
        start, dur = (container.start_time or 0) / 1_000_000, container.duration / 1_000_000
        return dur if dur > start else start + dur
    return None


def iter_frames(path: str | Path, rotation: int | None = None) -> Iterator[tuple[int, float, np.ndarray]]:
    """Yield (index, time [s], upright RGB uint8 frame (H, W, 3)) one at a time (bounded memory)."""
    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        t0 = None
        for i, frame in enumerate(container.decode(stream)):
            if rotation is None:
                rotation = _rotation(stream, frame)
            img = frame.to_ndarray(format="rgb24")
            if rotation:
                img = np.ascontiguousarray(np.rot90(img, k=-rotation // 90))
            t = float(frame.time) if frame.time is not None else float("nan")
            t0 = t if t0 is None else t0
            yield i, t - t0, img
    finally:
        container.close()


SEEK_GAP_S = 5.0
""":func:`frames_at` seeks (to the keyframe before the next wanted time) when that time lies more
than this many seconds [s] past the last decoded frame; shorter gaps are decoded through."""


def frames_at(path: str | Path, times, size: tuple[int, int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """Yield ``(k, upright RGB uint8 frame (h, w, 3))`` for each wanted time ``times[k]``.

    times: (N,) non-decreasing presentation times [s] from the first frame (as in :func:`probe`
        and a trajectory's ``source_time``); each gets the first frame at or after it (within a
        quarter of a frame interval). Times past the last frame get nothing.
    size: (w, h) [px] of the upright output (scaled while decoding), or None for the original.

    Only the wanted frames are converted to pixels, and gaps longer than ``SEEK_GAP_S`` are
    skipped by seeking, so a few frames of a long 4K video cost little. Raises InputError as
    :func:`probe` does for unreadable files.
    """
    want = np.asarray(times, np.float64).reshape(-1)
    if np.any(np.diff(want) < 0):
        raise ValueError("frames_at: times must be non-decreasing")
    container = _open(Path(path))
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        rate = stream.average_rate or stream.guessed_rate
        tol = 0.25 / float(rate) if rate else 1e-3
        tb = float(stream.time_base) if stream.time_base else None
        t0 = rotation = None
        k, last = 0, -math.inf
        hold = -math.inf  # no new seek before decoding reaches the last seek's target: it would land there again
        while k < len(want):
            seek_to = None
            for frame in container.decode(stream):
                if t0 is None:
                    rotation = _rotation(stream, frame)
                    t0 = float(frame.time) if frame.time is not None else 0.0
                t = (float(frame.time) - t0) if frame.time is not None else last + 2 * tol  # no timestamps: in order
                last = t
                while k < len(want) and t >= want[k] - tol:
                    yield k, _upright(frame, rotation, size)
                    k += 1
                if k == len(want):
                    return
                if tb and frame.time is not None and want[k] - t > SEEK_GAP_S and t >= hold:
                    seek_to = want[k]
                    break
            if seek_to is None:
                return  # the video ended before the remaining times
            hold = seek_to - 1.0
            container.seek(int((t0 + hold) / tb), stream=stream, backward=True, any_frame=False)
    finally:
        container.close()


def _upright(frame, rotation: int, size: tuple[int, int] | None) -> np.ndarray:
    """RGB pixels of a decoded frame, rotated upright and scaled to ``size`` (w, h) on the way."""
    if size is None:
        img = frame.to_ndarray(format="rgb24")
    else:
        w, h = (size[1], size[0]) if rotation in (90, 270) else size  # the stored frame is not rotated yet
        img = frame.reformat(width=int(w), height=int(h), format="rgb24").to_ndarray()
    if rotation:
        img = np.ascontiguousarray(np.rot90(img, k=-rotation // 90))
    return img


class VideoWriter:
    """H.264 MP4 encoder (libx264, yuv420p): :meth:`write` one RGB frame (H, W, 3) uint8 at a time.

    width, height [px] must be even (yuv420p); fps [1/s]; crf: libx264 constant rate factor (18
    is visually about lossless, 23 libx264's default, higher is smaller).
    """

    def __init__(self, path: str | Path, width: int, height: int, fps: float, crf: int = 18):
        import av

        if width % 2 or height % 2:
            raise ValueError(f"video size must be even (yuv420p), got {width}x{height}")
        self._av = av
        self._container = av.open(str(path), "w", format="mp4")
        self._stream = self._container.add_stream("libx264", rate=Fraction(fps).limit_denominator(100_000))
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, "yuv420p"
        self._stream.options = {"crf": str(int(crf)), "preset": "veryfast"}

    def write(self, rgb: np.ndarray) -> None:
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)

    def close(self) -> None:
        """Flush the encoder and finish the file."""
        if self._container is None:
            return
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._container = None

    def abort(self) -> None:
        """Close the file without flushing (after an error; the file is discarded)."""
        if self._container is not None:
            with contextlib.suppress(Exception):
                self._container.close()
            self._container = None
