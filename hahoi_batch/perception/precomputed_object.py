"""Precomputed object data from other tools (SAM 2, Depth Anything, FoundationPose, our synthetic
renderer, ...), named in the per-sequence sidecar as ``precomputed.masks``,
``precomputed.depth`` and ``precomputed.object_poses``. Read-only loaders; every problem with the
input raises ``hahoi_batch.video.InputError`` naming the file and the problem.

Frame indices are 0-based indices into the decoded video (``frames`` frames of ``width`` x
``height`` pixels, upright). An index ``>= frames`` is an error; frames a file does not give are
"missing" (all-False mask, all-zero depth, NaN pose).

Per-frame file names: in the folder formats the frame index is the *last* integer in the file name
without its extension: ``000012.png``, ``mask_12.png`` and ``cam0_frame12.png`` are all frame 12.
Two files of one index are an error. Only files of the format's extensions (case-insensitive)
are read; other files and hidden files (name starting with ".") in the folder are ignored.

Resizing: a mask or depth map whose size differs from ``height`` x ``width`` is resized with
nearest-neighbour interpolation (``cv2.INTER_NEAREST``: no blended labels, no depth values
interpolated across object edges), provided its aspect ratio is within 2 % of the video's;
otherwise it is an error (a crop or a different video).

Object masks (:func:`load_object_masks` -> (T, H, W) bool, True = object)

- a folder of PNG files, one per frame (8- or 16-bit, grey or colour): a pixel is object where it
  is non-zero (colour: in any colour channel; an alpha channel is ignored). Frames without a file
  are all-False.
- a COCO RLE JSON file (``.json``): a list of annotations or ``{"annotations": [...]}``, each::

      {"frame_index": 12,                     # or "image_id": 12
       "segmentation": {"size": [h, w],       # mask height, width [px]
                        "counts": "..."}}     # compressed COCO RLE string (pycocotools format),
                                              # or a list of run lengths (uncompressed RLE)

  Runs alternate background / object starting with background (a first run may be 0) and must
  sum to h * w. Pixels run in column-major (Fortran) order, as in pycocotools. Several
  annotations of one frame are OR-ed; frames without an annotation are all-False. Polygon
  segmentations are not supported.
- an ``.npz`` file with key ``"masks"``, either (T', H, W) bool / integer (non-zero = object), or
  the packed layout of our synthetic renderer (``hahoi_batch.synth.video``): uint8
  (T', 2, H, ceil(W / 8)) packed with ``np.packbits`` along the last axis, with ``"width"`` (W) and
  ``"labels"`` (``["person", "object"]``) beside it; the ``"object"`` channel is taken. Row t is
  frame t; T' < frames leaves the last frames all-False, T' > frames is an error.

Depth maps (:func:`load_depth_maps` -> ``DepthMaps``: (T, H, W) float32, relative or metric depth,
read a frame at a time)

- an ``.npz`` file with key ``"depth"``: (T', H, W), any float dtype (our renderer writes float16
  metres, 0 = no surface);
- an ``.npy`` file: (T', H, W), any float dtype;
- a folder of per-frame files: ``.npy`` (H, W) float arrays, or 16-bit single-channel PNGs whose
  integer values are divided by ``png_scale`` (default 1000: millimetres -> metres). 8-bit PNGs
  (visualisations, not depth) are rejected.

Values are used as given (the unit is the producer's: metres, or unit-less relative depth); 0,
negative and non-finite values mean "no depth" and are stored as 0. Integer .npy/.npz arrays are
rejected (their scale is unknown: write 16-bit PNGs or floats). Missing frames are all zeros;
T' < frames leaves the last frames zero, T' > frames is an error.

Memory: an .npy stack is memory-mapped and a folder's files are read when their frame is, so
only the frames in use are held at the video's size (a 4K float32 frame is 33 MB). An .npz
archive is compressed and cannot be read a frame at a time: its array is held in memory as stored
(a 10-minute 4K float16 clip is 300 GB), so give long videos as an .npy or a folder. The format,
dtypes, shapes and frame indices are checked when loading (a folder's PNGs by their headers); a
PNG that cannot be decoded past its header raises when its frame is read.

Object poses (:func:`load_object_poses` -> (T, 4, 4) float64 camera_from_object [m], NaN = missing)

A pose maps object-frame points to camera-frame points, ``x_cam = R x_obj + t`` (OpenCV camera
axes: x right, y down, z forward), translation in metres.

- a FoundationPose-style folder of per-frame text files (``.txt``, e.g. ``ob_in_cam/000012.txt``),
  each holding one 4 x 4 matrix (16 whitespace-separated numbers, 4 per line);
- an ``.npy`` file (T', 4, 4); a frame whose 16 values are all NaN is missing;
- a JSON file ``{"poses": [{"frame_index": i, "camera_from_object": [[4 x 4]]}, ...]}``.

Every given pose is validated: finite, last row [0, 0, 0, 1] (within 1e-6), rotation part
orthonormal (max |R^T R - I| <= 1e-3) with determinant +1 (not a reflection).
"""

from __future__ import annotations

import json
import re
import zipfile
from pathlib import Path

import cv2
import numpy as np

from hahoi_batch.video import InputError

ASPECT_TOLERANCE = 0.02  # relative aspect-ratio difference accepted when resizing
ORTHONORMAL_TOLERANCE = 1e-3  # max |R^T R - I| of a pose's rotation part
LAST_ROW_TOLERANCE = 1e-6  # max |last row - [0, 0, 0, 1]|

_INT = re.compile(r"\d+")


# --- shared helpers -----------------------------------------------------------------------------


def _check_size(frames: int, width: int, height: int | None = None) -> None:
    if int(frames) < 1 or int(width) < 1 or (height is not None and int(height) < 1):
        raise ValueError(f"frames, width, height must be positive, got {frames}, {width}, {height}")


def _existing(path, what: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: precomputed {what} not found")
    return path


def _frame_files(folder: Path, suffixes: tuple[str, ...], frames: int, what: str) -> dict[int, Path]:
    """{frame index: file} of the files in ``folder`` with one of ``suffixes`` (lower case, with
    the dot), the index being the last integer of the file stem."""
    files: dict[int, Path] = {}
    for f in sorted(folder.iterdir()):
        if not f.is_file() or f.suffix.lower() not in suffixes or f.name.startswith("."):
            continue
        numbers = _INT.findall(f.stem)
        if not numbers:
            raise InputError(f"{f}: no frame index (an integer) in the {what} file name")
        t = int(numbers[-1])
        if t >= frames:
            raise InputError(f"{f}: frame index {t} outside the video's {frames} frames")
        if t in files:
            raise InputError(f"{f}: frame {t} already given by {files[t].name}")
        files[t] = f
    if not files:
        raise InputError(f"{folder}: no {what} files ({', '.join(suffixes)}) found in the folder")
    return files


def _check_aspect(h: int, w: int, width: int, height: int, path: Path, frame: int | None) -> None:
    """An (h, w) map can be resized to (height, width): the same size or the aspect ratio within 2 %."""
    if (h, w) == (height, width):
        return
    where = f"frame {frame}: " if frame is not None else ""
    if h < 1 or w < 1 or abs((w / h) / (width / height) - 1.0) > ASPECT_TOLERANCE:
        raise InputError(
            f"{path}: {where}size {w} x {h} has another aspect ratio than the video's {width} x {height}"
        )


def _fit(a: np.ndarray, width: int, height: int, path: Path, frame: int | None) -> np.ndarray:
    """(h, w) array -> (height, width) by nearest-neighbour resizing (aspect ratio within 2 %).
    ``a`` is uint8 or float32."""
    h, w = a.shape
    _check_aspect(h, w, width, height, path, frame)
    if (h, w) == (height, width):
        return a
    return cv2.resize(a, (width, height), interpolation=cv2.INTER_NEAREST)


def _read_image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"{path}: cannot decode the PNG file")
    return image


def _load_array(path: Path, key: str | None, mmap: bool = False) -> dict[str, np.ndarray] | np.ndarray:
    """An .npy array (``key`` None; ``mmap``: memory-mapped read-only, only its header read
    here) or all arrays of an .npz file, read without pickle."""
    try:
        if key is None:
            return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
        with np.load(path, allow_pickle=False) as z:
            if key not in z.files:
                raise InputError(f"{path}: no {key!r} array in the .npz file (has {', '.join(z.files)})")
            return {name: z[name] for name in z.files}
    except InputError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise InputError(f"{path}: cannot read the array file ({e})") from None


def _stacked(a: np.ndarray, frames: int, path: Path, what: str) -> np.ndarray:
    """Check a (T', H, W) stack: 3 dimensions, T' <= frames."""
    if a.ndim != 3:
        raise InputError(f"{path}: {what} array has shape {a.shape}, expected (frames, height, width)")
    if a.shape[0] > frames:
        raise InputError(f"{path}: frame index {a.shape[0] - 1} outside the video's {frames} frames "
                         f"({a.shape[0]} {what} frames given)")
    return a


# --- masks --------------------------------------------------------------------------------------


def load_object_masks(path, frames: int, width: int, height: int) -> "MaskStack":
    """Object masks of a video of ``frames`` frames of ``width`` x ``height`` px from a PNG folder,
    a COCO RLE JSON file or an .npz file (module docstring).

    Returns a ``MaskStack`` (frames, height, width), True = object (``np.asarray`` gives the bool
    array); frames not given are all-False. Raises ``InputError`` naming the file and the problem.
    """
    from hahoi_batch.perception.mask_stack import MaskStack

    _check_size(frames, width, height)
    path = _existing(path, "object masks")
    out = MaskStack(frames, height, width)
    if path.is_dir():
        for t, f in _frame_files(path, (".png",), frames, "PNG mask").items():
            image = _read_image(f)
            if image.ndim == 3:
                image = image[..., :3].max(axis=2) if image.shape[2] >= 3 else image[..., 0]
            out[t] = _fit((image != 0).astype(np.uint8), width, height, f, t) != 0
        return out
    suffix = path.suffix.lower()
    if suffix == ".json":
        for t, mask in _rle_masks(path, frames):
            out[t] = out[t] | (_fit(mask.astype(np.uint8), width, height, path, t) != 0)
        return out
    if suffix == ".npz":
        masks = _npz_masks(path, frames)
        for t in range(masks.shape[0]):
            out[t] = _fit(masks[t].astype(np.uint8), width, height, path, t) != 0
        return out
    raise InputError(f"{path}: unknown object mask format (expected a folder of PNGs, .json or .npz)")


def _npz_masks(path: Path, frames: int) -> np.ndarray:
    """(T', H, W) bool object masks of an .npz file (plain or packed renderer layout)."""
    z = _load_array(path, "masks")
    masks = z["masks"]
    if masks.ndim == 4:
        if masks.dtype != np.uint8 or masks.shape[1] != 2 or "width" not in z or "labels" not in z:
            raise InputError(f"{path}: a 4-D 'masks' array must be the packed renderer layout: uint8 "
                             f"(T, 2, H, ceil(W/8)) with 'width' and 'labels' (got {masks.dtype} {masks.shape})")
        w = int(z["width"])
        labels = [str(s) for s in np.asarray(z["labels"]).reshape(-1)]
        if "object" not in labels or len(labels) != 2:
            raise InputError(f"{path}: 'labels' must name the 2 channels, one 'object' (got {labels})")
        if not 0 < w <= 8 * masks.shape[3] or (w + 7) // 8 != masks.shape[3]:
            raise InputError(f"{path}: 'width' {w} does not match the packed width {masks.shape[3]} bytes")
        masks = np.unpackbits(masks[:, labels.index("object")], axis=-1, count=w)
    elif not (masks.dtype == np.bool_ or np.issubdtype(masks.dtype, np.integer)):
        raise InputError(f"{path}: 'masks' must be bool or integer, got {masks.dtype}")
    return _stacked(masks, frames, path, "mask") != 0


def _rle_masks(path: Path, frames: int):
    """Yield (frame index, (h, w) bool mask) per annotation of a COCO RLE JSON file."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise InputError(f"{path}: object masks are not valid JSON ({e})") from None
    if isinstance(doc, dict):
        doc = doc.get("annotations")
    if not isinstance(doc, list):
        raise InputError(f"{path}: expected a list of annotations or {{'annotations': [...]}}")
    if not doc:
        raise InputError(f"{path}: no annotations (no mask frames found)")
    for i, ann in enumerate(doc):
        if not isinstance(ann, dict):
            raise InputError(f"{path}: annotation {i} is not an object")
        t = ann.get("frame_index", ann.get("image_id"))
        if isinstance(t, bool) or not isinstance(t, int) or t < 0:
            raise InputError(f"{path}: annotation {i} needs a non-negative integer 'frame_index' or 'image_id'")
        if t >= frames:
            raise InputError(f"{path}: annotation {i}: frame index {t} outside the video's {frames} frames")
        seg = ann.get("segmentation")
        if isinstance(seg, list):
            raise InputError(f"{path}: annotation {i}: polygon segmentations are not supported (use RLE)")
        if not isinstance(seg, dict) or "size" not in seg or "counts" not in seg:
            raise InputError(f"{path}: annotation {i} needs 'segmentation': {{'size': [h, w], 'counts': ...}}")
        yield t, rle_decode(seg, where=f"{path}: annotation {i}")


def rle_decode(segmentation: dict, where: str = "RLE") -> np.ndarray:
    """COCO RLE ``{"size": [h, w], "counts": str | list[int]}`` -> (h, w) bool mask.

    ``counts`` is a compressed RLE string (pycocotools' ``rleToString`` format) or a list of run
    lengths; runs alternate 0 / 1 starting with 0, in column-major (Fortran) pixel order.
    Raises ``InputError`` (prefixed with ``where``) on malformed data.
    """
    size = segmentation.get("size")
    if (not isinstance(size, (list, tuple)) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)):
        raise InputError(f"{where}: RLE 'size' must be [height, width] positive integers, got {size!r}")
    h, w = size
    counts = segmentation.get("counts")
    if isinstance(counts, str):
        runs = _rle_from_string(counts, where)
    elif isinstance(counts, list) and all(isinstance(c, int) and not isinstance(c, bool) for c in counts):
        runs = np.asarray(counts, dtype=np.int64)
    else:
        raise InputError(f"{where}: RLE 'counts' must be a string or a list of integers")
    if (runs < 0).any():
        raise InputError(f"{where}: RLE has negative run lengths")
    if int(runs.sum()) != h * w:
        raise InputError(f"{where}: RLE counts sum to {int(runs.sum())}, expected h * w = {h * w}")
    flat = np.repeat(np.arange(runs.size) % 2 == 1, runs)
    return flat.reshape((h, w), order="F")


def _rle_from_string(s: str, where: str) -> np.ndarray:
    """Run lengths of a compressed COCO RLE string (inverse of pycocotools' ``rleToString``):
    each count is a little-endian series of 5-bit groups (char - 48; bit 0x20 = more groups
    follow, bit 0x10 of the last group = sign), and from the 4th count on it is stored as the
    difference to the count two before."""
    runs: list[int] = []
    p, n = 0, len(s)
    while p < n:
        x, k, more = 0, 0, True
        while more:
            if p >= n:
                raise InputError(f"{where}: RLE counts string ends inside a number")
            c = ord(s[p]) - 48
            if not 0 <= c < 64:
                raise InputError(f"{where}: RLE counts string has an invalid character {s[p]!r}")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and c & 0x10:
                x |= -1 << (5 * k)
        if len(runs) > 2:
            x += runs[-2]
        runs.append(x)
    return np.asarray(runs, dtype=np.int64)


# --- depth --------------------------------------------------------------------------------------


class DepthMaps:
    """A video's depth maps read a frame at a time: reads like a (frames, height, width) float32
    array where the object stage needs it. ``maps[t]`` is frame t's (height, width) depth (a new
    array, resized to the video and cleaned: 0 = no depth), ``maps[idx]`` (an index array, list,
    slice or bool mask) is (N, height, width), ``len(maps)`` is ``frames`` and ``np.asarray(maps)``
    is the whole stack (small videos and tests: a 4K frame is 33 MB).

    Made by :func:`load_depth_maps`, which validates the input. Sources: an .npy stack is
    memory-mapped (``array`` is the ``np.memmap``), an .npz stack is held as stored (``array``:
    the archive's array in its own dtype, e.g. float16; a compressed archive cannot be read a
    frame at a time), a folder keeps its file per frame (``files``; ``array`` is None).
    ``mapped(fn)`` is a view whose frames are ``fn(maps[t])`` (e.g. a calibration to metres).
    """

    dtype = np.dtype(np.float32)
    ndim = 3

    def __init__(self, path: Path, frames: int, width: int, height: int, array: np.ndarray | None = None,
                 files: dict[int, Path] | None = None, png_scale: float = 1000.0, fn=None):
        self.path = path
        self.shape = (int(frames), int(height), int(width))
        self.array = array  # (T', h, w) float, T' <= frames; None for a folder
        self.files = files  # {frame index: .npy / .png file} of a folder
        self.png_scale = float(png_scale)
        self._fn = fn

    def mapped(self, fn) -> "DepthMaps":
        """A view of the same maps whose frame t is ``fn(self[t])``: fn maps an (H, W) float32
        depth to an (H, W) float32 array (e.g. ``DepthCalibration.apply``)."""
        inner = self._fn
        frames, height, width = self.shape
        return DepthMaps(self.path, frames, width, height, self.array, self.files, self.png_scale,
                         fn if inner is None else (lambda d: fn(inner(d))))

    def __len__(self) -> int:
        return self.shape[0]

    def _frame(self, t: int) -> np.ndarray:
        """(H, W) float32 depth of frame t (0 = no depth; all 0 for a frame not given)."""
        _, height, width = self.shape
        if self.array is not None:
            if t >= len(self.array):
                return np.zeros((height, width), np.float32)
            # asarray: the memmap's frame as a plain array (read from the file only here)
            return _fit(_valid_depth(np.asarray(self.array[t])), width, height, self.path, t)
        f = self.files.get(t)
        if f is None:
            return np.zeros((height, width), np.float32)
        if f.suffix.lower() == ".png":  # its header was checked when loading, its pixels only now
            image = _read_depth_png(f)
            d = image.astype(np.float32) / np.float32(self.png_scale)
        else:
            d = _depth_file_array(f, mmap=False)
        return _fit(_valid_depth(d), width, height, f, t)

    def __getitem__(self, key):
        if isinstance(key, tuple):  # maps[t, rows, cols]: the frames, then the rest of the index
            head, rest = key[0], key[1:]
            frames = self[head]
            return frames[rest] if frames.ndim == 2 else frames[(slice(None),) + rest]
        if isinstance(key, (int, np.integer)):
            t = range(len(self))[int(key)]  # negative indices; IndexError past the end
            d = self._frame(t)
            return d if self._fn is None else self._fn(d)
        idx = np.arange(len(self))[key]
        out = np.zeros((len(idx),) + self.shape[1:], np.float32)
        for i, t in enumerate(idx):
            out[i] = self[int(t)]
        return out

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self[np.arange(len(self))]
        return out if dtype is None else out.astype(dtype)

    def __repr__(self) -> str:
        source = "folder" if self.array is None else type(self.array).__name__
        return f"DepthMaps({self.path}, shape={self.shape}, {source}{', mapped' if self._fn else ''})"


def load_depth_maps(path, frames: int, width: int, height: int, png_scale: float = 1000.0) -> DepthMaps:
    """Depth maps of a video of ``frames`` frames of ``width`` x ``height`` px from an .npz
    ("depth"), an .npy or a folder of per-frame .npy / 16-bit PNG files (module docstring).

    png_scale: 16-bit PNG values are divided by it (1000: millimetres -> metres).
    Returns a ``DepthMaps`` (frames, height, width) float32 in the producer's unit (metres or
    relative), read a frame at a time; 0 = no depth (also for missing frames and 0 / negative /
    non-finite input values). Raises ``InputError`` naming the file and the problem: the format,
    dtype, shapes and frame indices are checked here; a folder's PNG that cannot be decoded past
    its header raises when its frame is read.
    """
    _check_size(frames, width, height)
    if not png_scale > 0:
        raise ValueError(f"png_scale must be positive, got {png_scale}")
    path = _existing(path, "depth maps")
    if path.is_dir():
        files = _frame_files(path, (".npy", ".png"), frames, "depth")
        for t, f in files.items():  # shapes and dtypes from the headers, no pixel data read
            if f.suffix.lower() == ".png":
                h, w = _depth_png_size(f)
            else:
                h, w = _depth_file_array(f, mmap=True).shape
            _check_aspect(h, w, width, height, f, t)
        return DepthMaps(path, frames, width, height, files=files, png_scale=png_scale)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        depth = _load_array(path, "depth")["depth"]
    elif suffix == ".npy":
        depth = _load_array(path, None, mmap=True)
        if not isinstance(depth, np.ndarray):
            raise InputError(f"{path}: not an .npy array file")
    else:
        raise InputError(f"{path}: unknown depth format (expected .npz, .npy or a folder of .npy/.png)")
    depth = _stacked(_float_array(depth, path), frames, path, "depth")
    if len(depth):
        _check_aspect(depth.shape[1], depth.shape[2], width, height, path, 0)
    return DepthMaps(path, frames, width, height, array=depth)


def _depth_file_array(f: Path, mmap: bool) -> np.ndarray:
    """The (h, w) float array of a folder's per-frame .npy file (memory-mapped: header only)."""
    d = _float_array(_load_array(f, None, mmap=mmap), f)
    if d.ndim != 2:
        raise InputError(f"{f}: per-frame depth array has shape {d.shape}, expected (height, width)")
    return d


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_COLOUR = {0: "grey", 2: "RGB", 3: "palette", 4: "grey + alpha", 6: "RGBA"}


def _check_depth_png(f: Path, ok: bool, got: str) -> None:
    if not ok:
        raise InputError(f"{f}: depth PNGs must be 16-bit single-channel, got {got}")


def _read_depth_png(f: Path) -> np.ndarray:
    """A depth PNG's pixels, decoded whole: (h, w) uint16."""
    image = _read_image(f)
    _check_depth_png(f, image.dtype == np.uint16 and image.ndim == 2, f"{image.dtype} with shape {image.shape}")
    return image


def _depth_png_size(f: Path) -> tuple[int, int]:
    """(height, width) of a 16-bit grey PNG from its IHDR header (26 bytes read). A file that
    is not a PNG by its signature is decoded whole, as cv2 reads images by their content."""
    try:
        with open(f, "rb") as fh:
            head = fh.read(26)
    except OSError as e:
        raise InputError(f"{f}: cannot read the PNG file ({e})") from None
    if len(head) < 26 or not head.startswith(_PNG_SIGNATURE) or head[12:16] != b"IHDR":
        return _read_depth_png(f).shape
    w, h = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    bits, colour = head[24], head[25]
    _check_depth_png(f, bits == 16 and colour == 0, f"{bits}-bit {_PNG_COLOUR.get(colour, f'colour type {colour}')}")
    return h, w


def _float_array(a: np.ndarray, path: Path) -> np.ndarray:
    if not np.issubdtype(a.dtype, np.floating):
        raise InputError(f"{path}: depth array must be float (any precision), got {a.dtype}; "
                         "write integer depth as 16-bit PNGs")
    return a


def _valid_depth(d: np.ndarray) -> np.ndarray:
    """(H, W) float32 copy with 0 for non-finite and non-positive values."""
    d = d.astype(np.float32)
    d[~(np.isfinite(d) & (d > 0))] = 0.0
    return d


# --- poses --------------------------------------------------------------------------------------


def load_object_poses(path, frames: int) -> np.ndarray:
    """camera_from_object poses of a video of ``frames`` frames from a folder of per-frame 4 x 4
    text files, an .npy (T', 4, 4) or a JSON file (module docstring).

    Returns (frames, 4, 4) float64, translation in metres; NaN for frames not given.
    Raises ``InputError`` naming the file and the problem (and the frame of an invalid pose).
    """
    _check_size(frames, 1)
    path = _existing(path, "object poses")
    out = np.full((frames, 4, 4), np.nan)
    if path.is_dir():
        for t, f in _frame_files(path, (".txt",), frames, "pose").items():
            try:
                m = np.loadtxt(f, dtype=np.float64, ndmin=1)
            except (OSError, ValueError) as e:
                raise InputError(f"{f}: cannot read the pose matrix ({e})") from None
            if m.size != 16:
                raise InputError(f"{f}: expected a 4 x 4 matrix (16 numbers), got {m.size} numbers")
            out[t] = _valid_pose(m.reshape(4, 4), f, t)
        return out
    suffix = path.suffix.lower()
    if suffix == ".npy":
        poses = _load_array(path, None)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or not np.issubdtype(poses.dtype, np.number):
            raise InputError(f"{path}: pose array has shape {poses.shape} ({poses.dtype}), expected (frames, 4, 4)")
        if poses.shape[0] > frames:
            raise InputError(f"{path}: frame index {poses.shape[0] - 1} outside the video's {frames} frames")
        for t, m in enumerate(poses.astype(np.float64)):
            if not np.isnan(m).all():
                out[t] = _valid_pose(m, path, t)
        return out
    if suffix == ".json":
        for t, m in _json_poses(path, frames):
            if not np.isnan(out[t]).all():
                raise InputError(f"{path}: frame {t} is given twice")
            out[t] = _valid_pose(m, path, t)
        return out
    raise InputError(f"{path}: unknown object pose format (expected a folder of .txt, .npy or .json)")


def _json_poses(path: Path, frames: int):
    """Yield (frame index, (4, 4) float64) per entry of a pose JSON file."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise InputError(f"{path}: object poses are not valid JSON ({e})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("poses"), list):
        raise InputError(f"{path}: expected {{'poses': [{{'frame_index': i, 'camera_from_object': 4x4}}, ...]}}")
    if not doc["poses"]:
        raise InputError(f"{path}: no poses given")
    for i, entry in enumerate(doc["poses"]):
        t = entry.get("frame_index") if isinstance(entry, dict) else None
        if isinstance(t, bool) or not isinstance(t, int) or t < 0:
            raise InputError(f"{path}: pose entry {i} needs a non-negative integer 'frame_index'")
        if t >= frames:
            raise InputError(f"{path}: pose entry {i}: frame index {t} outside the video's {frames} frames")
        try:
            m = np.asarray(entry.get("camera_from_object"), dtype=np.float64)
        except (TypeError, ValueError):
            m = np.zeros(0)
        if m.shape != (4, 4):
            raise InputError(f"{path}: pose entry {i} (frame {t}): 'camera_from_object' must be a 4 x 4 matrix")
        yield t, m


def _valid_pose(m: np.ndarray, path: Path, t: int) -> np.ndarray:
    """Check one (4, 4) rigid transform; returns it."""
    if not np.isfinite(m).all():
        raise InputError(f"{path}: frame {t}: pose has NaN or infinite values")
    if np.abs(m[3] - [0.0, 0.0, 0.0, 1.0]).max() > LAST_ROW_TOLERANCE:
        raise InputError(f"{path}: frame {t}: pose's last row is {m[3].tolist()}, expected [0, 0, 0, 1]")
    r = m[:3, :3]
    err = np.abs(r.T @ r - np.eye(3)).max()
    if err > ORTHONORMAL_TOLERANCE:
        raise InputError(f"{path}: frame {t}: rotation part is not orthonormal (max |R^T R - I| = {err:.2g}; "
                         "scaled or sheared transform?)")
    if np.linalg.det(r) < 0:
        raise InputError(f"{path}: frame {t}: rotation part is a reflection (determinant -1)")
    return m
