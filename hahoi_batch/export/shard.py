"""Dataset and shard writers: the only code that writes a hahoi dataset.

Layout of a dataset root::

    dataset.json                    schema version, conventions, body model, complete shards
    shards/shard-NNNNN/             complete shards (renamed into place after the manifest)
        frames.parquet sequences.parquet scenes/<id>.usdc trajectories/<id>.mcap meshes/<id>.ply
        manifest.json               written last
    shards/.staging-shard-NNNNN/    a shard being written; ignored by readers, rebuilt on resume

Usage, like a LeRobot dataset writer::

    ds = DatasetWriter.create(root, body, shard_size=64)      # or DatasetWriter.resume(root, body)
    with ds.shard(0) as shard:
        for seq in sequences_sorted_by_id:
            shard.add(seq)
    ds.finalize()

Every file is written under a temporary name and renamed; the shard directory itself becomes
visible only once its manifest exists, so a killed writer leaves nothing a reader accepts.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from hahoi_batch import __version__, atomic, schema
from hahoi_batch.bodies.base import BodyModel
from hahoi_batch.export import arrow
from hahoi_batch.structures import ObjectMesh, Sequence

SHARD_RE = re.compile(r"^shard-(\d{5})$")
SEQUENCE_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
STAGING_PREFIX = ".staging-"
ROW_GROUP_ROWS = 4096
"""Rows per Parquet row group: ~12 MB uncompressed for a 104-joint body, so a reader streams."""
PARQUET_OPTIONS = dict(compression="zstd", compression_level=3, write_statistics=True)


class DatasetError(RuntimeError):
    """A dataset root that cannot be written or read as asked."""


def shard_name(index: int) -> str:
    if not 0 <= index <= 99999:
        raise ValueError(f"shard index {index} out of range 0..99999")
    return f"shard-{index:05d}"


def body_model_meta(body: BodyModel) -> dict:
    """The ``body_model`` block of dataset.json."""
    return {
        "name": body.name,
        "joint_names": list(body.joint_names),
        "parents": [int(p) for p in body.parents],
        "shape_labels": list(body.shape_labels),
        "contact_parts": list(body.contact_parts),
    }


def read_manifest(shard_dir: Path) -> dict | None:
    """The shard's manifest if it exists and parses with a supported version, else None."""
    path = Path(shard_dir) / "manifest.json"
    try:
        with open(path, encoding="utf-8") as f:
            manifest = json.load(f)
        schema.check_version(manifest.get("schema_version", ""), str(path))
    except (OSError, ValueError):
        return None
    if schema.json_errors("manifest", manifest):
        return None
    return manifest


def complete_shards(root: Path) -> list[tuple[str, dict]]:
    """(name, manifest) of every shard with a valid manifest, by name."""
    shards = Path(root) / "shards"
    out = []
    if shards.is_dir():
        for d in sorted(shards.iterdir()):
            if SHARD_RE.match(d.name) and d.is_dir() and (m := read_manifest(d)) is not None:
                out.append((d.name, m))
    return out


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@dataclass
class ShardInfo:
    name: str
    sequences: int
    frames: int
    manifest_sha256: str


class ShardWriter:
    """Writes one shard into a staging directory; :meth:`finalize` makes it visible.

    Sequences must be added in ascending ``sequence_id`` order (frames.parquet is sorted by it).
    """

    def __init__(self, root: Path, index: int, body: BodyModel):
        self.root = Path(root)
        self.name = shard_name(index)
        self.body = body
        self.final_dir = self.root / "shards" / self.name
        if self.final_dir.exists():
            raise DatasetError(f"{self.final_dir}: shard already exists; refusing to overwrite it")
        self.dir = self.root / "shards" / f"{STAGING_PREFIX}{self.name}"
        if self.dir.exists():  # left by a killed run: rebuilt from scratch (writes are deterministic)
            shutil.rmtree(self.dir)
        self.dir.mkdir(parents=True)
        self._frames_tmp = self.dir / f"{atomic.TMP_PREFIX}frames.parquet"
        self._frames = pq.ParquetWriter(self._frames_tmp, schema.arrow_schema("frames"), **PARQUET_OPTIONS)
        self._pending: list[pa.Table] = []
        self._pending_rows = 0
        self._rows: list[dict] = []
        self._frame_rows = 0

    # -- writing ------------------------------------------------------------------------------

    def add(self, seq: Sequence) -> None:
        """Write the sequence's scene, trajectory and mesh files and buffer its rows."""
        from hahoi_batch.export import mcap, usd

        sid = seq.sequence_id
        if not SEQUENCE_ID_RE.match(sid):
            raise DatasetError(f"sequence id {sid!r} is not a safe file name ([A-Za-z0-9._-], max 128)")
        if self._rows and sid <= self._rows[-1]["sequence_id"]:
            raise DatasetError(f"sequences must be added in ascending id order: {sid!r} after {self._rows[-1]['sequence_id']!r}")
        joint_count = len(self.body.joint_names)
        for traj in seq.trajectories.values():
            if traj.body.joint_rot.shape[1] != joint_count:
                raise DatasetError(f"{sid}: {traj.kind} trajectory has {traj.body.joint_rot.shape[1]} joints, body model {self.body.name} has {joint_count}")
        files = {
            "scene": f"scenes/{sid}.usdc",
            "trajectory": f"trajectories/{sid}.mcap",
            "mesh": f"meshes/{sid}.ply",
        }
        # The scene animates the simulated trajectory only when it tracked the whole reference.
        kind = "physics" if seq.sim_ready else "kinematic"
        usd.write_scene(self.dir / files["scene"], seq, self.body, kind=kind)
        if seq.simulation is not None and seq.simulation.model_mjb.size:
            from hahoi_batch import npz

            files["simulation"] = f"simulation/{sid}.npz"
            (self.dir / "simulation").mkdir(exist_ok=True)
            npz.save(self.dir / files["simulation"], seq.simulation)
        mcap.write_trajectory(self.dir / files["trajectory"], seq, self.body, tuple(self.body.contact_parts))
        _write_mesh(self.dir / files["mesh"], seq.mesh)

        table = arrow.frames_table(seq)
        self._pending.append(table)
        self._pending_rows += table.num_rows
        self._frame_rows += table.num_rows
        if self._pending_rows >= ROW_GROUP_ROWS:
            self._flush(final=False)
        self._rows.append(arrow.sequence_row(seq, files, joint_count, usd.object_mass(seq.mesh)))

    def _flush(self, final: bool) -> None:
        if not self._pending:
            return
        table = pa.concat_tables(self._pending)
        whole = (table.num_rows // ROW_GROUP_ROWS) * ROW_GROUP_ROWS
        cut = table.num_rows if final else whole
        if cut:
            self._frames.write_table(table.slice(0, cut), row_group_size=ROW_GROUP_ROWS)
        rest = table.slice(cut)
        self._pending = [rest] if rest.num_rows else []
        self._pending_rows = rest.num_rows

    def finalize(self) -> ShardInfo:
        """Close the tables, write the manifest last, and rename the shard into place."""
        self._flush(final=True)
        self._frames.close()
        os.replace(self._frames_tmp, self.dir / "frames.parquet")
        with atomic.atomic_path(self.dir / "sequences.parquet") as tmp:
            pq.write_table(arrow.sequences_table(self._rows), tmp, **PARQUET_OPTIONS)

        entries = []
        for path in sorted(p for p in self.dir.rglob("*") if p.is_file()):
            rel = path.relative_to(self.dir).as_posix()
            digest, size = atomic.sha256_file(path)
            entries.append({"path": rel, "size": size, "sha256": digest})
        manifest = {
            "format": "hahoi-shard",
            "schema_version": schema.SCHEMA_VERSION,
            "shard": self.name,
            "created_by": f"hahoi-batch {__version__}",
            "files": entries,
            "rows": {"frames": self._frame_rows, "sequences": len(self._rows)},
            "sequence_ids": [r["sequence_id"] for r in self._rows],
        }
        text = json.dumps(manifest, indent=1, sort_keys=True) + "\n"
        for sub in {p.parent for p in self.dir.rglob("*")} | {self.dir}:
            _fsync_dir(sub)
        atomic.write_text(self.dir / "manifest.json", text)
        _fsync_dir(self.dir)
        os.replace(self.dir, self.final_dir)
        _fsync_dir(self.final_dir.parent)
        return ShardInfo(self.name, len(self._rows), self._frame_rows, hashlib.sha256(text.encode()).hexdigest())

    def abort(self) -> None:
        with contextlib.suppress(Exception):
            self._frames.close()
        shutil.rmtree(self.dir, ignore_errors=True)


def _write_mesh(path: Path, mesh: ObjectMesh) -> None:
    import trimesh

    tm = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), process=False)
    atomic.write_bytes(path, tm.export(file_type="ply", encoding="binary"))


class DatasetWriter:
    """Creates or resumes a dataset root and keeps ``dataset.json`` in step with its shards."""

    def __init__(self, root: Path, body: BodyModel, shard_size: int):
        self.root = Path(root)
        self.body = body
        self.shard_size = int(shard_size)

    @classmethod
    def create(cls, root, body: BodyModel, shard_size: int) -> "DatasetWriter":
        """A new dataset at ``root`` (which must be empty or absent)."""
        root = Path(root)
        if root.exists() and any(root.iterdir()):
            raise DatasetError(f"{root}: not empty; use DatasetWriter.resume() to continue a dataset")
        (root / "shards").mkdir(parents=True, exist_ok=True)
        writer = cls(root, body, shard_size)
        writer.finalize()
        return writer

    @classmethod
    def resume(cls, root, body: BodyModel, shard_size: int | None = None) -> "DatasetWriter":
        """Continue the dataset at ``root``; its body model and shard size must match."""
        root = Path(root)
        meta_path = root / "dataset.json"
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise DatasetError(f"{meta_path}: cannot resume, unreadable dataset.json ({e})") from e
        schema.check_version(meta.get("schema_version", ""), str(meta_path))
        if meta.get("body_model") != body_model_meta(body):
            raise DatasetError(f"{meta_path}: written with body model {meta.get('body_model', {}).get('name')!r} and another joint layout; cannot resume with {body.name!r}")
        if shard_size is not None and meta.get("shard_size") != shard_size:
            raise DatasetError(f"{meta_path}: shard_size is {meta.get('shard_size')}, job asks for {shard_size}; use a new output directory")
        return cls(root, body, int(meta["shard_size"]))

    @classmethod
    def open(cls, root, body: BodyModel, shard_size: int) -> "DatasetWriter":
        """Resume when ``root/dataset.json`` exists, else create."""
        root = Path(root)
        if (root / "dataset.json").exists():
            return cls.resume(root, body, shard_size)
        return cls.create(root, body, shard_size)

    def is_complete(self, index: int) -> bool:
        return read_manifest(self.root / "shards" / shard_name(index)) is not None

    @contextlib.contextmanager
    def shard(self, index: int):
        """Context manager yielding a ShardWriter; finalizes on success, removes staging on error."""
        writer = ShardWriter(self.root, index, self.body)
        try:
            yield writer
        except BaseException:
            writer.abort()
            raise
        writer.finalize()
        self.finalize()

    def finalize(self) -> dict:
        """Rewrite dataset.json from the complete shards on disk (atomic)."""
        shards = []
        for name, manifest in complete_shards(self.root):
            text = (self.root / "shards" / name / "manifest.json").read_bytes()
            shards.append({
                "name": name,
                "sequences": manifest["rows"]["sequences"],
                "frames": manifest["rows"]["frames"],
                "manifest_sha256": hashlib.sha256(text).hexdigest(),
            })
        meta = {
            "format": "hahoi",
            "schema_version": schema.SCHEMA_VERSION,
            "created_by": f"hahoi-batch {__version__}",
            "conventions": {
                "length_unit": "m", "time_unit": "s", "angle_unit": "rad", "up_axis": "z",
                "ground_z": 0.0, "gravity": [0.0, 0.0, -9.81], "quaternion_order": "xyzw",
            },
            "body_model": body_model_meta(self.body),
            "trajectory_kinds": ["kinematic", "physics"],
            "shard_size": self.shard_size,
            "counts": {
                "shards": len(shards),
                "sequences": sum(s["sequences"] for s in shards),
                "frames": sum(s["frames"] for s in shards),
            },
            "shards": shards,
        }
        atomic.write_text(self.root / "dataset.json", json.dumps(meta, indent=1) + "\n")
        return meta
