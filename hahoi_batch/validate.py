"""Shard and dataset validator: checks files against schemas/hahoi-v1, streaming.

``validate(path)`` accepts a dataset root (with ``dataset.json``) or one shard directory and
returns a :class:`Report` with one violation per problem: the file, where in it (row, field, prim,
channel) and expected vs. found. It never raises on bad data and reads every table row group by
row group, so memory stays bounded whatever the dataset size.

Tolerances: unit quaternions within ``QUAT_TOL`` of norm 1; timestamps within ``TIME_TOL`` of
frame_index / fps.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from hahoi_batch import layout, schema
from hahoi_batch.atomic import sha256_file
from hahoi_batch.export import arrow
from hahoi_batch.layout import (
    DATASET_JSON,
    FRAMES_PARQUET,
    MANIFEST_JSON,
    SEQUENCES_PARQUET,
    SHARD_RE,
    SHARDS_DIR,
    STAGING_PREFIX,
    TRAJECTORY_KINDS,
    Manifest,
)
from hahoi_batch.storage import Root
from hahoi_batch.structures import TRACKER_MODES

QUAT_TOL = 1e-3
TIME_TOL = 1e-6
MAX_PER_CHECK = 20
BATCH_ROWS = 2048
MCAP_SCHEMA_SAMPLE = 4
SCENE_KINDS = ("kinematic", "physics")
"""Kinds a USD scene may animate (``scene_trajectory``): physics when simulation-ready, else kinematic."""


@dataclass
class Violation:
    file: str
    where: str
    message: str

    def __str__(self) -> str:
        return f"{self.file}: {self.where}: {self.message}" if self.where else f"{self.file}: {self.message}"


@dataclass
class Report:
    path: str
    violations: list[Violation] = field(default_factory=list)
    checked: Counter = field(default_factory=Counter)
    _per_check: Counter = field(default_factory=Counter)

    def add(self, file: str, where: str, message: str, check: str | None = None) -> None:
        """Record a violation; after MAX_PER_CHECK of one (file, check) only a count is kept."""
        key = (file, check or message)
        self._per_check[key] += 1
        n = self._per_check[key]
        if n <= MAX_PER_CHECK:
            self.violations.append(Violation(file, where, message))

    @property
    def ok(self) -> bool:
        return not self.violations

    def lines(self) -> list[str]:
        out = [str(v) for v in self.violations]
        for (file, check), n in self._per_check.items():
            if n > MAX_PER_CHECK:
                out.append(f"{file}: {n - MAX_PER_CHECK} more violations of this kind ({check})")
        return out

    def to_json(self) -> dict:
        return {
            "path": self.path,
            "valid": self.ok,
            "violations": [v.__dict__ for v in self.violations],
            "suppressed": {f"{f}: {c}": n - MAX_PER_CHECK for (f, c), n in self._per_check.items() if n > MAX_PER_CHECK},
            "checked": dict(self.checked),
        }


def validate(path: str | Path) -> Report:
    """Validate a dataset root or a single shard directory, local or under an fsspec URI (a
    remote shard is downloaded to a temporary directory, one shard at a time, and checked there:
    every byte is hashed either way)."""
    try:
        root = Root.of(path)
    except OSError as e:
        report = Report(str(path))
        report.add(str(path), "", str(e))
        return report
    report = Report(root.uri)
    if not root.exists():
        report.add(root.uri, "", "does not exist")
    elif root.is_file(DATASET_JSON) or root.is_dir(SHARDS_DIR):
        _validate_dataset(root, report)
    elif root.is_dir():
        body = None
        parent = PurePosixPath(root.uri)
        if parent.parent.name == SHARDS_DIR:
            meta_root = Root.of(root.uri.rsplit("/", 2)[0] if root.remote else Path(root.uri).parent.parent)
            if meta_root.is_file(DATASET_JSON):
                body = _load_json(meta_root, DATASET_JSON, report, DATASET_JSON)
                body = body.get("body_model") if isinstance(body, dict) else None
        with root.local_dir() as d:
            _validate_shard(d, parent.name, body, report)
    else:
        report.add(root.uri, "", "is neither a dataset root (with dataset.json) nor a shard directory")
    return report


# --- dataset -------------------------------------------------------------------------------


def _load_json(root: Root | Path, rel: str, report: Report, name: str):
    try:
        return json.loads(Root.of(root).read_bytes(rel).decode("utf-8"))
    except FileNotFoundError:
        report.add(name, "", "missing")
    except (OSError, UnicodeDecodeError, ValueError) as e:
        report.add(name, "", f"not valid JSON ({e})")
    return None


def _check_version(doc: dict, name: str, report: Report) -> tuple[int, int, int] | None:
    try:
        return schema.check_version(doc.get("schema_version", ""), name)
    except schema.SchemaVersionError as e:
        report.add(name, "schema_version", str(e).split(": ", 1)[-1])  # the message without its file name
        return None


def _validate_dataset(root: Root, report: Report) -> None:
    # dataset.json is walked as parsed JSON, not as a layout.DatasetInfo: a document that breaks
    # its schema is reported, and its shards are still checked against what it does say.
    meta = _load_json(root, DATASET_JSON, report, DATASET_JSON)
    body = None
    listed: dict[str, dict] = {}
    if isinstance(meta, dict):
        if _check_version(meta, DATASET_JSON, report) is None:
            return
        for err in schema.json_errors("dataset", meta):
            report.add(DATASET_JSON, "", err)
        body = meta.get("body_model") if isinstance(meta.get("body_model"), dict) else None
        shards = meta.get("shards")
        listed = {s.get("name"): s for s in (shards if isinstance(shards, list) else []) if isinstance(s, dict)}
    on_disk = root.listdir(SHARDS_DIR, dirs_only=True)
    if root.remote:  # an upload that has not written its manifest yet is a shard being written
        on_disk = [n for n in on_disk if n in listed or layout.read_manifest(layout.shard_root(root, n)) is not None]
    for name in on_disk:
        if name.startswith(STAGING_PREFIX):
            continue  # a shard being written; not part of the dataset yet
        if not SHARD_RE.match(name):
            report.add(f"{SHARDS_DIR}/{name}", "", "unexpected directory (shards are named shard-NNNNN)")
            continue
        if name not in listed and meta is not None:
            report.add(f"{SHARDS_DIR}/{name}", "", f"not listed in {DATASET_JSON}")
    for name, entry in listed.items():
        if not isinstance(name, str) or not root.is_dir(f"{SHARDS_DIR}/{name}"):
            report.add(DATASET_JSON, f"shards[{name}]", f"shard directory {SHARDS_DIR}/{name} is missing")
            continue
        with root.local_dir(f"{SHARDS_DIR}/{name}") as d:
            manifest_path = d / MANIFEST_JSON
            if manifest_path.is_file():
                digest = hashlib.sha256(manifest_path.read_bytes()).hexdigest()
                if digest != entry.get("manifest_sha256"):
                    report.add(DATASET_JSON, f"shards[{name}].manifest_sha256", f"expected {entry.get('manifest_sha256')}, found {digest}")
            counts = _validate_shard(d, f"{SHARDS_DIR}/{name}", body, report)
        if counts is not None:
            for key in ("sequences", "frames"):
                if counts[key] != entry.get(key):
                    report.add(DATASET_JSON, f"shards[{name}].{key}", f"expected {counts[key]} (from the shard), found {entry.get(key)}")
    for name in on_disk:
        if SHARD_RE.match(name) and name not in listed:
            with root.local_dir(f"{SHARDS_DIR}/{name}") as d:
                _validate_shard(d, f"{SHARDS_DIR}/{name}", body, report)
    if isinstance(meta, dict) and isinstance(meta.get("counts"), dict):
        for key in ("sequences", "frames"):
            total = sum(int(s.get(key, 0) or 0) for s in listed.values())
            if meta["counts"].get(key) != total:
                report.add(DATASET_JSON, f"counts.{key}", f"expected {total} (sum over shards), found {meta['counts'].get(key)}")
        if meta["counts"].get("shards") != len(listed):
            report.add(DATASET_JSON, "counts.shards", f"expected {len(listed)}, found {meta['counts'].get('shards')}")


# --- shard ---------------------------------------------------------------------------------


def _safe_relpath(rel: str) -> bool:
    p = PurePosixPath(rel)
    return bool(rel) and not p.is_absolute() and ".." not in p.parts and "\\" not in rel and not re.match(r"^[A-Za-z]:", rel)


def _validate_shard(d: Path, label: str, body: dict | None, report: Report) -> dict | None:
    """Validate one shard; returns its (sequences, frames) counts when readable."""
    report.checked["shards"] += 1
    mname = f"{label}/{MANIFEST_JSON}"
    if not (d / MANIFEST_JSON).is_file():
        report.add(mname, "", "missing: the shard is incomplete (a shard becomes valid only once its manifest is written)")
        return None
    doc = _load_json(d, MANIFEST_JSON, report, mname)
    if not isinstance(doc, dict):
        return None
    version = _check_version(doc, mname, report)
    if version is None:
        return None
    errors = schema.json_errors("manifest", doc)
    for err in errors:
        report.add(mname, "", err)
    if errors:
        return None
    manifest = Manifest.from_json(doc)

    # files: safe paths, present, sizes and hashes, nothing unlisted
    listed = set()
    for i, entry in enumerate(manifest.files):
        rel = entry.path
        if not _safe_relpath(rel) or not (d / rel).resolve().is_relative_to(d.resolve()):
            report.add(mname, f"files[{i}].path", f"{rel!r} escapes the shard directory (paths must be relative, without '..')")
            continue
        listed.add(rel)
        f = d / rel
        if not f.is_file():
            report.add(f"{label}/{rel}", "", "listed in manifest.json but missing")
            continue
        digest, size = sha256_file(f)
        report.checked["files"] += 1
        if size != entry.size:
            report.add(f"{label}/{rel}", "size", f"expected {entry.size} bytes (manifest), found {size}")
        if digest != entry.sha256:
            report.add(f"{label}/{rel}", "sha256", f"expected {entry.sha256} (manifest), found {digest}")
    for f in sorted(p for p in d.rglob("*") if p.is_file()):
        rel = f.relative_to(d).as_posix()
        if rel != MANIFEST_JSON and rel not in listed:
            report.add(f"{label}/{rel}", "", f"not listed in {MANIFEST_JSON}")
    for required in (FRAMES_PARQUET, SEQUENCES_PARQUET):
        if required not in listed:
            report.add(mname, "files", f"{required} is not listed")

    seqs = _validate_sequences(d, label, manifest, version, body, report)
    frames = _validate_frames(d, label, manifest, version, body, seqs, report) if seqs is not None else None
    if seqs is not None:
        _validate_sequence_files(d, label, seqs, listed, body, report)
    return {"sequences": len(seqs) if seqs is not None else None, "frames": frames}


def _open_table(path: Path, name: str, label: str, version, report: Report):
    """Open a shard's table ``name`` (``frames`` / ``sequences``) at ``path`` and compare its schema
    with the contract; None when unreadable."""
    fname = f"{label}/{path.name}"
    try:
        pf = pq.ParquetFile(path)
        found = pf.schema_arrow
    except FileNotFoundError:
        report.add(fname, "", "missing")
        return None
    except Exception as e:  # noqa: BLE001 - any read error is a violation, never a crash
        report.add(fname, "", f"not a readable Parquet file ({type(e).__name__}: {e})")
        return None
    expected = schema.arrow_schema(name)
    since = {f["name"]: schema.parse_version(f["since"]) for f in schema.table_spec(name)["fields"] if "since" in f}
    ok = True
    for f in expected:
        idx = found.get_field_index(f.name)
        if idx < 0 and f.nullable and f.name in since and since[f.name] > tuple(version):
            continue  # a nullable column added after the shard's version: readers fill it with nulls
        if idx < 0:
            report.add(fname, f"column {f.name}", "missing column")
            ok = False
            continue
        g = found.field(idx)
        if not g.type.equals(f.type):
            report.add(fname, f"column {f.name}", f"expected type {schema.format_type(f.type)}, found {schema.format_type(g.type)}")
            ok = False
        if g.nullable != f.nullable:
            report.add(fname, f"column {f.name}", f"expected nullable={f.nullable}, found nullable={g.nullable}")
            ok = False
    newer_minor = version[1] > schema.SCHEMA_MINOR
    for g in found:
        if expected.get_field_index(g.name) < 0:
            if not newer_minor:
                report.add(fname, f"column {g.name}", f"unexpected column (not in schema {schema.SCHEMA_VERSION}; later minor versions may add nullable columns)")
                ok = False
            elif not g.nullable:
                report.add(fname, f"column {g.name}", "column added by a later minor version must be nullable")
                ok = False
    return pf if ok else None


def _validate_sequences(d: Path, label: str, manifest: Manifest, version, body: dict | None, report: Report):
    """Check sequences.parquet; returns {sequence_id: row} or None."""
    fname = f"{label}/{SEQUENCES_PARQUET}"
    pf = _open_table(d / SEQUENCES_PARQUET, "sequences", label, version, report)
    if pf is None:
        return None
    try:
        rows = pf.read(columns=[f.name for f in schema.arrow_schema("sequences")]).to_pylist()
    except Exception as e:  # noqa: BLE001
        report.add(fname, "", f"cannot read rows ({type(e).__name__}: {e})")
        return None
    seqs = {}
    ids = [r["sequence_id"] for r in rows]
    if ids != sorted(ids):
        report.add(fname, "sequence_id", "rows are not sorted by sequence_id")
    if tuple(ids) != manifest.sequence_ids:
        report.add(fname, "sequence_id", f"expected the manifest's {len(manifest.sequence_ids)} ids, found {len(ids)} ({sorted(set(ids) ^ set(manifest.sequence_ids))[:5]} differ)")
    if len(rows) != manifest.rows.sequences:
        report.add(fname, "", f"expected {manifest.rows.sequences} rows (manifest), found {len(rows)}")
    for i, r in enumerate(rows):
        sid = r["sequence_id"]
        where = f"row {i} ({sid})"
        report.checked["sequences"] += 1
        if sid in seqs:
            report.add(fname, where, "duplicate sequence_id")
        seqs[sid] = r
        if not (isinstance(r["fps"], float) and math.isfinite(r["fps"]) and r["fps"] > 0):
            report.add(fname, f"{where}: fps", f"expected a finite positive number, found {r['fps']}")
        if r["frame_count"] <= 0:
            report.add(fname, f"{where}: frame_count", f"expected > 0, found {r['frame_count']}")
        bad_kinds = [k for k in r["kinds"] if k not in TRAJECTORY_KINDS] or ([] if r["kinds"] else ["(none)"])
        if bad_kinds:
            report.add(fname, f"{where}: kinds", f"expected a non-empty subset of {list(TRAJECTORY_KINDS)}, found {r['kinds']}")
        elif "coarse" in r["kinds"] and "kinematic" not in r["kinds"]:
            report.add(fname, f"{where}: kinds", f"expected kinematic beside coarse (tau0 is kept only next to the refined tau*), found {r['kinds']}")
        scene_kind = r.get("scene_trajectory")
        if scene_kind is not None and (scene_kind not in SCENE_KINDS or scene_kind not in r["kinds"]):
            report.add(fname, f"{where}: scene_trajectory", f"expected one of {[k for k in SCENE_KINDS if k in r['kinds']]} (a kind of the sequence), found {scene_kind!r}")
        for col, value in r.items():
            if isinstance(value, float) and not math.isfinite(value):
                report.add(fname, f"{where}: {col}", f"expected a finite value, found {value}", check=f"finite {col}")
        if any(not math.isfinite(x) for x in r["body_shape"]):
            report.add(fname, f"{where}: body_shape", "expected finite values, found NaN/inf")
        if body is not None:
            if r["body_model"] != body.get("name"):
                report.add(fname, f"{where}: body_model", f"expected {body.get('name')!r} (dataset.json), found {r['body_model']!r}")
            joints, shapes = _count(body, "joint_names"), _count(body, "shape_labels")
            if joints is not None and r["joint_count"] != joints:
                report.add(fname, f"{where}: joint_count", f"expected {joints} (body model joints), found {r['joint_count']}")
            if shapes is not None and len(r["body_shape"]) != shapes:
                report.add(fname, f"{where}: body_shape", f"expected {shapes} shape parameters, found {len(r['body_shape'])}")
    return seqs


def _count(body: dict | None, key: str) -> int | None:
    """len(body[key]) where dataset.json's body model gives that list; None where it does not (a
    broken dataset.json is reported on its own; the shard is checked against the rest)."""
    value = body.get(key) if isinstance(body, dict) else None
    return len(value) if isinstance(value, list) else None


def _validate_frames(d: Path, label: str, manifest: Manifest, version, body: dict | None, seqs: dict, report: Report):
    """Stream frames.parquet; returns its row count or None."""
    fname = f"{label}/{FRAMES_PARQUET}"
    pf = _open_table(d / FRAMES_PARQUET, "frames", label, version, report)
    if pf is None:
        return None
    n_total = pf.metadata.num_rows
    if n_total != manifest.rows.frames:
        report.add(fname, "", f"expected {manifest.rows.frames} rows (manifest), found {n_total}")
    joints = _count(body, "joint_names")
    parts = _count(body, "contact_parts")
    fps_of = {sid: r["fps"] for sid, r in seqs.items()}
    expected_counts = {(sid, k): r["frame_count"] for sid, r in seqs.items() for k in r["kinds"]}
    counts: Counter = Counter()
    seen_keys: set = set()
    prev = None  # (sequence_id, kind, frame_index) of the previous row
    row0 = 0
    columns = [f.name for f in schema.arrow_schema("frames")]
    try:
        for batch in pf.iter_batches(batch_size=BATCH_ROWS, columns=columns):
            t = pa.Table.from_batches([batch])
            prev = _check_frame_batch(t, row0, fname, prev, seen_keys, counts, fps_of, seqs, joints, parts, report)
            row0 += t.num_rows
    except Exception as e:  # noqa: BLE001 - a truncated/corrupt file must not crash the validator
        report.add(fname, f"row {row0}", f"cannot read rows ({type(e).__name__}: {e})")
        return None
    report.checked["frames"] += row0
    for key, n in expected_counts.items():
        if counts.get(key, 0) != n:
            report.add(fname, f"sequence {key[0]} kind {key[1]}", f"expected {n} rows (sequences.parquet frame_count), found {counts.get(key, 0)}")
    for key in counts:
        if key not in expected_counts and key[0] in seqs:
            report.add(fname, f"sequence {key[0]} kind {key[1]}", f"kind not listed in sequences.parquet kinds {seqs[key[0]]['kinds']}")
    return row0


def _check_frame_batch(t, row0, fname, prev, seen_keys, counts, fps_of, seqs, joints, parts, report):
    n = t.num_rows
    sid = np.asarray(t["sequence_id"].to_pylist(), dtype=object)
    kind = np.asarray(t["kind"].to_pylist(), dtype=object)
    fi = t["frame_index"].to_numpy()

    def where(i):
        return f"row {row0 + i} ({sid[i]}, {kind[i]}, frame {fi[i]})"

    # ordering and contiguity of frame_index within each (sequence_id, kind)
    prev_sid = np.concatenate([[prev[0] if prev else None], sid[:-1]])
    prev_kind = np.concatenate([[prev[1] if prev else None], kind[:-1]])
    prev_fi = np.concatenate([[prev[2] if prev else -1], fi[:-1]])
    same = (sid == prev_sid) & (kind == prev_kind)
    expected_fi = np.where(same, prev_fi + 1, 0)
    for i in np.flatnonzero(fi != expected_fi):
        report.add(fname, f"{where(i)}: frame_index", f"expected {expected_fi[i]}, found {fi[i]} (frame indices must be contiguous from 0 per sequence and kind)", check="frame_index")
    for i in np.flatnonzero(~same):
        key = (sid[i], kind[i])
        if key in seen_keys:
            report.add(fname, f"{where(i)}", "rows of this sequence and kind are not contiguous (file must be sorted by sequence_id, kind, frame_index)", check="sorted")
        seen_keys.add(key)
    for key, c in Counter(zip(sid.tolist(), kind.tolist())).items():
        counts[key] += c

    unknown = [i for i in range(n) if sid[i] not in seqs]
    for i in unknown:
        report.add(fname, f"{where(i)}: sequence_id", "not in sequences.parquet", check="unknown sequence")

    # timestamps
    fps = np.asarray([fps_of.get(s, np.nan) for s in sid], dtype=np.float64)
    ts = t["timestamp"].to_numpy()
    bad = np.flatnonzero(~(np.abs(ts - fi / fps) <= TIME_TOL) & np.isfinite(fps))
    for i in bad:
        report.add(fname, f"{where(i)}: timestamp", f"expected frame_index / fps = {fi[i] / fps[i]:.9f}, found {ts[i]:.9f}", check="timestamp")

    # per-column value checks
    for f in schema.arrow_schema("frames"):
        col = t[f.name]
        if col.null_count:
            i = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
            report.add(fname, f"{where(i)}: {f.name}", f"expected a value, found null ({col.null_count} nulls in this batch)", check=f"null {f.name}")
            continue
        base = f.type
        while pa.types.is_list(base) or pa.types.is_fixed_size_list(base):
            base = base.value_type
        if f.name in ("joint_rot", "joint_pos", "contact"):
            lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
            want = parts if f.name == "contact" else joints
            if want is not None:
                for i in np.flatnonzero(lengths != want)[:MAX_PER_CHECK]:
                    report.add(fname, f"{where(i)}: {f.name}", f"expected {want} entries ({'contact parts' if f.name == 'contact' else 'body model joints'}), found {lengths[i]}", check=f"length {f.name}")
            elif len(set(lengths.tolist())) > 1:
                report.add(fname, f.name, "rows have different list lengths", check=f"length {f.name}")
        if not pa.types.is_floating(base):
            continue
        try:
            values = arrow.to_numpy(col)
        except ValueError:
            continue  # lengths differ: reported above
        flat = values.reshape(n, -1).astype(np.float64)
        finite = np.isfinite(flat).all(axis=1)
        for i in np.flatnonzero(~finite):
            report.add(fname, f"{where(i)}: {f.name}", "expected finite values, found NaN or inf", check=f"finite {f.name}")
        if f.name in ("root_quat", "joint_rot", "object_quat"):
            norms = np.linalg.norm(values.reshape(n, -1, 4).astype(np.float64), axis=-1)
            badq = np.abs(norms - 1.0) > QUAT_TOL
            for i in np.flatnonzero(badq.any(axis=1) & finite):
                j = int(np.flatnonzero(badq[i])[0])
                entry = f"[{j}]" if f.name == "joint_rot" else ""
                report.add(fname, f"{where(i)}: {f.name}{entry}", f"expected a unit quaternion (|q| = 1 +- {QUAT_TOL}), found |q| = {norms[i, j]:.6f}", check=f"unit {f.name}")
        if f.name == "tracker_health":
            for i in np.flatnonzero(finite & ((flat[:, 0] < 0) | (flat[:, 0] > 1))):
                report.add(fname, f"{where(i)}: tracker_health", f"expected a value in [0, 1], found {flat[i, 0]}", check="health range")
    modes = np.asarray(t["tracker_mode"].to_pylist(), dtype=object)
    for i in np.flatnonzero(~np.isin(modes, TRACKER_MODES)):
        report.add(fname, f"{where(i)}: tracker_mode", f"expected one of {list(TRACKER_MODES)}, found {modes[i]!r}", check="tracker_mode")
    return (sid[-1], kind[-1], fi[-1]) if n else prev


def _validate_sequence_files(d: Path, label: str, seqs: dict, listed: set, body: dict | None, report: Report) -> None:
    from hahoi_batch.export import mcap, usd

    fname = f"{label}/{SEQUENCES_PARQUET}"
    for i, (sid, r) in enumerate(seqs.items()):
        for col in ("scene", "trajectory", "object_mesh"):
            rel = r[col]
            if rel not in listed:
                report.add(fname, f"row {i} ({sid}): {col}", f"{rel!r} is not a file of this shard's manifest")
                r[col] = None
        if r["scene"]:
            name = f"{label}/{r['scene']}"
            joint_count = _count(body, "joint_names") or r["joint_count"]
            _add_lines(report, name, usd.check_scene(d / r["scene"], expected_fps=r["fps"], expected_frames=r["frame_count"],
                                                     joint_count=joint_count, display_name=name))
            report.checked["scenes"] += 1
        if r["trajectory"]:
            name = f"{label}/{r['trajectory']}"
            # every message is parsed and checked for order and count; MCAP_SCHEMA_SAMPLE of each
            # channel are also validated against their JSON Schema (jsonschema costs ~5 ms a message)
            _add_lines(report, name, mcap.check_trajectory(d / r["trajectory"], expected_frames=r["frame_count"],
                                                           kinds=r["kinds"], display_name=name,
                                                           schema_sample=MCAP_SCHEMA_SAMPLE))
            report.checked["trajectories"] += 1
        if r["object_mesh"]:
            _check_mesh(d / r["object_mesh"], f"{label}/{r['object_mesh']}", report)


def _check_mesh(path: Path, name: str, report: Report) -> None:
    try:
        import trimesh

        tm = trimesh.load(path, process=False, force="mesh")
        v, f = np.asarray(tm.vertices), np.asarray(tm.faces)
    except Exception as e:  # noqa: BLE001
        report.add(name, "", f"not a readable mesh ({type(e).__name__}: {e})")
        return
    if len(v) == 0 or len(f) == 0:
        report.add(name, "", f"expected a non-empty triangle mesh, found {len(v)} vertices and {len(f)} faces")
    elif not np.isfinite(v).all():
        report.add(name, "vertices", "expected finite values, found NaN or inf")
    elif f.min() < 0 or f.max() >= len(v):
        report.add(name, "faces", f"expected indices in [0, {len(v) - 1}], found [{f.min()}, {f.max()}]")


def _add_lines(report: Report, name: str, lines: list[str]) -> None:
    """Record the violation lines of a file checker (which prefix them with the file name)."""
    for line in lines:
        report.add(name, "", line[len(name) + 2:] if line.startswith(f"{name}: ") else line)
