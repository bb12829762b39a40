"""Precomputed human-object contacts (InteractVLM-style per-vertex predictions), named in the
sidecar as ``precomputed.contacts``, read into :class:`PrecomputedContacts` for contact proposal.
The format is documented in ``docs/precomputed-contacts.md``; in short:

An ``.npz`` (numeric / string arrays only, read without pickle) or ``.json`` object with the keys

* ``segments``: optional (S, 2) int [start, end) frame ranges (0-based, decoded video) of the
  interaction segments, sorted, non-empty, not overlapping; absent = one segment over the video.
* ``body_contact``: (S, V) or (V,) per-vertex contact probabilities in [0, 1] on the job's body
  model mesh (V = its vertex count; a (V,) row holds for every segment), **or** ``body_parts``:
  the body model's ``contact_parts`` names in contact, one list per segment (JSON: a list of lists;
  .npz: (S, K) strings padded with "") or one list for all segments.
* ``object_contact``: optional. Contact points [m] in the object's canonical (template) frame:
  JSON a list of S lists of [x, y, z]; .npz (S, N, 3), or (N, 3) with ``object_contact_segment``
  (N,) int, the segment of each point. Or (S, Vo) / (Vo,) per-vertex probabilities on the
  sidecar's ``object.template`` mesh.
* ``threshold``: optional probability (default 0.5) at or above which a vertex is in contact.

Other keys are refused (a misspelt optional key would otherwise be silently ignored). Every
problem raises ``hahoi_batch.video.InputError`` naming the file and the problem.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hahoi_batch.video import InputError

DEFAULT_THRESHOLD = 0.5
KEYS = ("segments", "body_contact", "body_parts", "object_contact", "object_contact_segment", "threshold")


@dataclass(frozen=True)
class PrecomputedContacts:
    """Contacts of S interaction segments (arrays are read-only).

    segments: (S, 2) int64 [start, end) frames. body_vertices: S int64 arrays of body-model vertex
    indices in contact (per-vertex input), else None. body_parts: S tuples of ``contact_parts``
    names in contact (per-part input), else None; exactly one of the two is given.
    object_points: S (N_s, 3) float32 contact points [m] in the object's canonical frame, else
    None. object_vertices: S int64 arrays of object-mesh vertex indices in contact, else None (at
    most one of the two is given). threshold: the probability threshold applied. source: the file.
    """

    segments: np.ndarray
    body_vertices: tuple[np.ndarray, ...] | None
    body_parts: tuple[tuple[str, ...], ...] | None
    object_points: tuple[np.ndarray, ...] | None
    object_vertices: tuple[np.ndarray, ...] | None
    threshold: float
    source: Path

    def __len__(self) -> int:
        return len(self.segments)

    def segment_at(self, frame: int) -> int:
        """Index of the segment holding ``frame``, or -1 where none does."""
        s = int(np.searchsorted(self.segments[:, 0], frame, side="right")) - 1
        return s if s >= 0 and frame < self.segments[s, 1] else -1


def load_contacts(
    path,
    num_frames: int,
    num_body_vertices: int,
    contact_parts: tuple[str, ...],
    num_object_vertices: int | None = None,
) -> PrecomputedContacts:
    """Read a contact file (module docstring) for a video of ``num_frames`` frames.

    num_body_vertices: vertex count of the job's body model mesh; contact_parts: its part names;
    num_object_vertices: vertex count of the sidecar's ``object.template`` mesh, None without one
    (per-vertex object probabilities are then refused). Raises ``InputError`` naming the file and
    the problem.
    """
    if int(num_frames) < 1 or int(num_body_vertices) < 1:
        raise ValueError(f"num_frames and num_body_vertices must be positive, got {num_frames}, {num_body_vertices}")
    path = Path(path)
    doc = _read(path)
    unknown = sorted(set(doc) - set(KEYS))
    if unknown:
        raise InputError(f"{path}: unknown key(s) {', '.join(map(repr, unknown))} (accepted: {', '.join(KEYS)})")
    threshold = _threshold(doc, path)
    segments = _segments(doc, path, int(num_frames))
    S = len(segments)
    body_vertices = body_parts = None
    if "body_contact" in doc and "body_parts" in doc:
        raise InputError(f"{path}: give either 'body_contact' or 'body_parts', not both")
    if "body_contact" in doc:
        prob = _per_segment(
            doc, "body_contact", path, S, "segments" in doc, int(num_body_vertices),
            f"the job's body model has {int(num_body_vertices)}: the predictions must be on the job's body model "
            "mesh (InteractVLM's SMPL-X output fits body model smplx), or give 'body_parts' instead")
        body_vertices = tuple(_frozen(np.flatnonzero(row >= threshold)) for row in prob)
    elif "body_parts" in doc:
        body_parts = _parts(doc["body_parts"], path, S, tuple(contact_parts))
    else:
        raise InputError(f"{path}: missing 'body_contact' (per-vertex probabilities) or 'body_parts' (part names)")
    object_points, object_vertices = _object(doc, path, S, "segments" in doc, threshold, num_object_vertices)
    return PrecomputedContacts(
        segments=_frozen(segments), body_vertices=body_vertices, body_parts=body_parts,
        object_points=object_points, object_vertices=object_vertices, threshold=threshold, source=path,
    )


# --- reading ------------------------------------------------------------------------------------


def _read(path: Path) -> dict:
    """Key -> array (.npz) or JSON value (.json)."""
    if not path.exists():
        raise InputError(f"{path}: precomputed contact file not found")
    if not path.is_file():
        raise InputError(f"{path}: precomputed contacts must be a file (.npz or .json), not a folder")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        try:
            data = np.load(path, allow_pickle=False)
            if not hasattr(data, "files"):  # a bare .npy under an .npz name
                raise InputError(f"{path}: not an .npz archive (a single array); save the keys with np.savez")
            with data:
                return {k: data[k] for k in data.files}
        except InputError:
            raise
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
            raise InputError(f"{path}: not a readable .npz of numeric / string arrays ({e})") from None
    if suffix == ".json":
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as e:
            raise InputError(f"{path}: precomputed contacts are not valid JSON ({e})") from None
        if not isinstance(doc, dict):
            raise InputError(f"{path}: expected a JSON object with 'body_contact' or 'body_parts', got {type(doc).__name__}")
        return doc
    if suffix in (".pkl", ".pickle"):
        raise InputError(f"{path}: pickle files are not read (unpickling can run code); convert it to .npz or .json")
    raise InputError(f"{path}: unknown contact file type {path.suffix!r} (expected .npz or .json)")


def _numbers(value, key: str, path: Path) -> np.ndarray:
    """A numeric array of a JSON value or .npz array (bool and strings refused)."""
    try:
        a = np.asarray(value)
    except ValueError:  # ragged nested lists
        raise InputError(f"{path}: {key!r} is not a regular array (rows of different lengths)") from None
    if a.dtype == object:
        raise InputError(f"{path}: {key!r} is not a regular array of numbers (ragged rows or null values)")
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.number):
        raise InputError(f"{path}: {key!r} must hold numbers, got {a.dtype}")
    return a


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _threshold(doc: dict, path: Path) -> float:
    if "threshold" not in doc:
        return DEFAULT_THRESHOLD
    t = _numbers(doc["threshold"], "threshold", path)
    if t.size != 1:
        raise InputError(f"{path}: 'threshold' must be one number, got shape {t.shape}")
    t = float(t.reshape(()))
    if not 0.0 < t <= 1.0:  # 0 would put every vertex in contact
        raise InputError(f"{path}: 'threshold' {t} must be in (0, 1]")
    return t


def _segments(doc: dict, path: Path, num_frames: int) -> np.ndarray:
    if "segments" not in doc:
        return np.array([[0, num_frames]], np.int64)
    a = _numbers(doc["segments"], "segments", path)
    if a.ndim != 2 or a.shape[1] != 2 or len(a) == 0:
        raise InputError(f"{path}: 'segments' has shape {a.shape}, expected (S, 2) [start, end) frame ranges, S >= 1")
    if not np.issubdtype(a.dtype, np.integer):
        raise InputError(f"{path}: 'segments' must be integer frame indices, got {a.dtype}")
    a = a.astype(np.int64)
    for i, (start, end) in enumerate(a):
        if start < 0 or end > num_frames:
            raise InputError(f"{path}: segment {i} [{start}, {end}) is not within the video's {num_frames} frames "
                             f"(frames 0 to {num_frames - 1}, end exclusive)")
        if end <= start:
            raise InputError(f"{path}: segment {i} [{start}, {end}) is empty (end must be after start)")
        if i and start < a[i - 1, 0]:
            raise InputError(f"{path}: segments are not sorted: segment {i} [{start}, {end}) starts before "
                             f"segment {i - 1} [{a[i - 1, 0]}, {a[i - 1, 1]})")
        if i and start < a[i - 1, 1]:
            raise InputError(f"{path}: segment {i} [{start}, {end}) overlaps segment {i - 1} [{a[i - 1, 0]}, {a[i - 1, 1]})")
    return a


def _rows(a: np.ndarray, key: str, path: Path, S: int, given: bool) -> np.ndarray:
    """(S, X) of an (S, X) or (X,) array (a single row holds for every segment)."""
    if a.ndim == 1:
        return np.broadcast_to(a, (S, len(a)))
    if a.ndim != 2:
        raise InputError(f"{path}: {key!r} has shape {a.shape}, expected (S, vertices) or (vertices,)")
    if len(a) != S:
        why = "" if given else " (without 'segments' there is one segment, over the whole video)"
        raise InputError(f"{path}: {key!r} has {len(a)} rows, expected one per segment: {S}{why}")
    return a


def _per_segment(doc: dict, key: str, path: Path, S: int, given: bool, count: int, hint: str) -> np.ndarray:
    """(S, count) float64 probabilities of ``doc[key]``, checked."""
    a = _rows(_numbers(doc[key], key, path), key, path, S, given)
    if a.shape[1] != count:
        raise InputError(f"{path}: {key!r} has {a.shape[1]} vertices per segment, {hint}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        raise InputError(f"{path}: {key!r} has NaN or infinite values")
    if a.size and (a.min() < 0 or a.max() > 1):
        raise InputError(f"{path}: {key!r} has probabilities outside [0, 1] (min {a.min():.4g}, max {a.max():.4g}); "
                         "give probabilities, not logits")
    return a


def _parts(value, path: Path, S: int, contact_parts: tuple[str, ...]) -> tuple[tuple[str, ...], ...]:
    """S tuples of part names; "" entries are padding."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "US" or value.ndim not in (1, 2):
            raise InputError(f"{path}: 'body_parts' must be a 1-D or (S, K) array of part names, got "
                             f"{value.dtype} {value.shape}")
        text = np.char.decode(value, "utf-8") if value.dtype.kind == "S" else value
        rows, shared = ([text.tolist()], True) if value.ndim == 1 else (text.tolist(), False)
    elif isinstance(value, list) and all(isinstance(n, str) for n in value):
        rows, shared = [value], True
    elif isinstance(value, list) and all(isinstance(r, list) and all(isinstance(n, str) for n in r) for r in value):
        rows, shared = value, False
    else:
        raise InputError(f"{path}: 'body_parts' must be a list of part names, or one such list per segment")
    if shared:
        rows = rows * S
    if len(rows) != S:
        raise InputError(f"{path}: 'body_parts' has {len(rows)} lists, expected one per segment: {S}")
    valid = set(contact_parts)
    out = []
    for i, row in enumerate(rows):
        names = [n for n in row if n != ""]
        bad = [n for n in names if n not in valid]
        if bad:
            raise InputError(f"{path}: 'body_parts' segment {i}: unknown part name(s) {', '.join(map(repr, bad))}; "
                             f"the body model's contact parts are: {', '.join(contact_parts)}")
        out.append(tuple(dict.fromkeys(names)))  # drop repeats, keep order
    return tuple(out)


def _is_point_lists(value) -> bool:
    """JSON points: a non-empty list of per-segment lists whose items are all [x, y, z] lists."""
    return (isinstance(value, list) and len(value) > 0
            and all(isinstance(r, list) and all(isinstance(p, list) for p in r) for r in value))


def _points(a: np.ndarray, key: str, path: Path, where: str = "") -> np.ndarray:
    if a.size == 0:
        return np.zeros((0, 3), np.float32)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{path}: {key!r}{where} has shape {a.shape}, expected (N, 3) points [m]")
    if not np.isfinite(a).all():
        raise InputError(f"{path}: {key!r}{where} has NaN or infinite values")
    return a.astype(np.float32)


def _object(doc: dict, path: Path, S: int, given: bool, threshold: float, num_object_vertices: int | None):
    """(object_points, object_vertices), at most one not None."""
    key = "object_contact"
    if key not in doc:
        if "object_contact_segment" in doc:
            raise InputError(f"{path}: 'object_contact_segment' given without 'object_contact'")
        return None, None
    value = doc[key]
    if "object_contact_segment" in doc:  # flat points with the segment of each
        pts = _points(_numbers(value, key, path), key, path)
        seg = _numbers(doc["object_contact_segment"], "object_contact_segment", path)
        if not np.issubdtype(seg.dtype, np.integer) or seg.shape != (len(pts),):
            raise InputError(f"{path}: 'object_contact_segment' must be ({len(pts)},) integers, one per point, "
                             f"got {seg.dtype} {seg.shape}")
        if len(seg) and (seg.min() < 0 or seg.max() >= S):
            bad = int(seg.max() if seg.max() >= S else seg.min())
            raise InputError(f"{path}: 'object_contact_segment' names segment {bad}, there are {S} (0 to {S - 1})")
        return tuple(_frozen(pts[seg == s]) for s in range(S)), None
    if _is_point_lists(value) or (isinstance(value, np.ndarray) and value.ndim == 3):
        rows = value if isinstance(value, list) else list(_numbers(value, key, path))
        if len(rows) != S:
            why = "" if given else " (without 'segments' there is one segment, over the whole video)"
            raise InputError(f"{path}: {key!r} has {len(rows)} point lists, expected one per segment: {S}{why}")
        return tuple(_frozen(_points(_numbers(r, key, path), key, path, f" segment {s}"))
                     for s, r in enumerate(rows)), None
    a = _numbers(value, key, path)
    if a.ndim == 2 and a.shape[1] == 3 and (num_object_vertices is None or num_object_vertices != 3):
        raise InputError(f"{path}: {key!r} has shape {a.shape}: for contact points give them per segment (.npz "
                         "(S, N, 3) or 'object_contact_segment' beside (N, 3)); per-vertex probabilities are "
                         "(S, Vo) or (Vo,)")
    if num_object_vertices is None:
        raise InputError(f"{path}: {key!r} holds per-vertex probabilities {a.shape}, which need the object mesh "
                         "(the sidecar's object.template); without one give contact points [m] instead")
    prob = _per_segment(
        doc, key, path, S, given, int(num_object_vertices),
        f"the object mesh (object.template) has {int(num_object_vertices)}: per-vertex predictions must be on "
        "that mesh, same vertices in the same order")
    return None, tuple(_frozen(np.flatnonzero(row >= threshold)) for row in prob)
