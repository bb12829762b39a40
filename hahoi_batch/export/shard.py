"""Dataset and shard writers: the only code that writes a hahoi dataset (its layout and JSON
documents are :mod:`hahoi_batch.layout`).

Usage, like a LeRobot dataset writer::

    ds = DatasetWriter.create(root, body, shard_size=64)      # or DatasetWriter.resume(root, body)
    with ds.shard(0) as shard:
        for seq in sequences_sorted_by_id:
            shard.add(seq)
    ds.finalize()

Every file is written under a temporary name and renamed; the shard directory itself becomes
visible only once its manifest exists, so a killed writer leaves nothing a reader accepts. The
root may be an object store (an fsspec URI, :mod:`hahoi_batch.storage`): a shard is then staged
locally and uploaded with its manifest last, to the same effect.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from hahoi_batch import __version__, atomic, layout, schema
from hahoi_batch.bodies.base import BodyModel
from hahoi_batch.export import arrow
from hahoi_batch.storage import Root
from hahoi_batch.layout import BodyModelInfo, DatasetInfo, Manifest, ShardEntry, shard_name
from hahoi_batch.structures import ObjectMesh, Sequence

CREATED_BY = f"hahoi-batch {__version__}"
ROW_GROUP_ROWS = 4096
"""Rows per Parquet row group: ~12 MB uncompressed for a 104-joint body, so a reader streams."""
PARQUET_OPTIONS = dict(compression="zstd", compression_level=3, write_statistics=True)


class DatasetError(RuntimeError):
    """A dataset root that cannot be written or read as asked."""


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


class ShardExists(DatasetError):
    """The shard is complete already (written by an earlier or a concurrent writer)."""


class ShardWriter:
    """Writes one shard into a staging directory; :meth:`finalize` makes it visible.

    Sequences must be added in ascending ``sequence_id`` order (frames.parquet is sorted by it).
    """

    def __init__(self, root: "str | Path | Root", index: int, body: BodyModel, scratch: str | Path | None = None,
                 lock: str | Path | None = None):
        """``root``: the dataset root (a directory or an fsspec URI). A local shard is staged in
        ``shards/.staging-shard-NNNNN`` and renamed into place; a remote one is staged in a
        temporary directory under ``scratch`` (default: the system's) and uploaded, manifest last.
        ``lock``: a file to hold an exclusive flock on while writing, so that two writers of the
        same shard (on hosts that share the file's storage) take turns."""
        self.root = Root.of(root)
        self.name = shard_name(index)
        self.body = body
        rel = f"{layout.SHARDS_DIR}/{self.name}"
        self._lock = None
        if lock is not None:
            # One writer per shard at a time: a writer orphaned by a killed driver (its embedded Ray
            # still up) may be staging the same shard. flock dies with its process.
            Path(lock).parent.mkdir(parents=True, exist_ok=True)
            self._lock = open(lock, "a")
            fcntl.flock(self._lock, fcntl.LOCK_EX)
        if layout.read_manifest(self.root.child(rel)) is not None or (not self.root.remote and self.root.exists(rel)):
            self._unlock()
            raise ShardExists(f"{self.root.display(rel)}: shard already exists; refusing to overwrite it")
        if self.root.remote:
            self.dir = Path(tempfile.mkdtemp(prefix=f"{layout.STAGING_PREFIX}{self.name}-", dir=scratch))
        else:
            self.dir = layout.staging_dir(self.root.local(), self.name)
            if self.dir.exists():  # left by a killed run: rebuilt from scratch (writes are deterministic)
                shutil.rmtree(self.dir)
            self.dir.mkdir(parents=True)
        self._frames_tmp = self.dir / f"{atomic.TMP_PREFIX}{layout.FRAMES_PARQUET}"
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
        if not layout.is_sequence_id(sid):
            raise DatasetError(f"sequence id {sid!r} is not a safe file name ({layout.SEQUENCE_ID_PATTERN})")
        if self._rows and sid <= self._rows[-1]["sequence_id"]:
            raise DatasetError(f"sequences must be added in ascending id order: {sid!r} after {self._rows[-1]['sequence_id']!r}")
        joint_count = len(self.body.joint_names)
        ref = seq.trajectories.get("kinematic") or next(iter(seq.trajectories.values()))
        for traj in seq.trajectories.values():
            if traj.body.joint_rot.shape[1] != joint_count:
                raise DatasetError(f"{sid}: {traj.kind} trajectory has {traj.body.joint_rot.shape[1]} joints, body model {self.body.name} has {joint_count}")
            if traj.num_frames != ref.num_frames:  # sequences.parquet has one frame_count per sequence
                raise DatasetError(f"{sid}: {traj.kind} trajectory has {traj.num_frames} frames, {ref.kind} has {ref.num_frames}")
        files = {
            "scene": layout.scene_path(sid),
            "trajectory": layout.trajectory_path(sid),
            "mesh": layout.mesh_path(sid),
        }
        # The scene animates the simulated trajectory only when it tracked the whole reference.
        kind = "physics" if seq.sim_ready else "kinematic"
        usd.write_scene(self.dir / files["scene"], seq, self.body, kind=kind)
        if seq.simulation is not None and seq.simulation.model_mjb.size:
            from hahoi_batch import npz

            files["simulation"] = layout.simulation_path(sid)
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

    def finalize(self) -> ShardEntry:
        """Close the tables, write the manifest last, and rename the shard into place. Returns
        the shard's entry for dataset.json."""
        self._flush(final=True)
        self._frames.close()
        os.replace(self._frames_tmp, self.dir / layout.FRAMES_PARQUET)
        with atomic.atomic_path(self.dir / layout.SEQUENCES_PARQUET) as tmp:
            pq.write_table(arrow.sequences_table(self._rows), tmp, **PARQUET_OPTIONS)

        entries = []
        for path in sorted(p for p in self.dir.rglob("*") if p.is_file()):
            digest, size = atomic.sha256_file(path)
            entries.append(layout.FileEntry(path.relative_to(self.dir).as_posix(), size, digest))
        text = Manifest(
            schema_version=schema.SCHEMA_VERSION,
            shard=self.name,
            created_by=CREATED_BY,
            files=tuple(entries),
            rows=layout.Rows(frames=self._frame_rows, sequences=len(self._rows)),
            sequence_ids=tuple(r["sequence_id"] for r in self._rows),
        ).dumps()
        if self.root.remote:
            self._upload(text)
        else:
            for sub in {p.parent for p in self.dir.rglob("*")} | {self.dir}:
                _fsync_dir(sub)
            atomic.write_text(self.dir / layout.MANIFEST_JSON, text)
            _fsync_dir(self.dir)
            final_dir = layout.shard_dir(self.root.local(), self.name)
            os.replace(self.dir, final_dir)
            _fsync_dir(final_dir.parent)
        self._unlock()
        return ShardEntry(self.name, len(self._rows), self._frame_rows, hashlib.sha256(text.encode()).hexdigest())

    def _upload(self, manifest_text: str) -> None:
        """Upload the staged files, then the manifest: until that last PUT, readers see no shard.
        Objects left under the shard's prefix by a killed upload are removed first."""
        rel = f"{layout.SHARDS_DIR}/{self.name}"
        self.root.remove_tree(rel)
        for path in sorted(p for p in self.dir.rglob("*") if p.is_file()):
            self.root.put_file(path, f"{rel}/{path.relative_to(self.dir).as_posix()}")
        self.root.write_text(f"{rel}/{layout.MANIFEST_JSON}", manifest_text)
        shutil.rmtree(self.dir, ignore_errors=True)

    def abort(self) -> None:
        with contextlib.suppress(Exception):
            self._frames.close()
        shutil.rmtree(self.dir, ignore_errors=True)
        self._unlock()

    def _unlock(self) -> None:
        if self._lock is not None:
            self._lock.close()  # releases the flock
            self._lock = None


def _write_mesh(path: Path, mesh: ObjectMesh) -> None:
    import trimesh

    tm = trimesh.Trimesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), process=False)
    atomic.write_bytes(path, tm.export(file_type="ply", encoding="binary"))


class DatasetWriter:
    """Creates or resumes a dataset root and keeps ``dataset.json`` in step with its shards."""

    def __init__(self, root: "str | Path | Root", body: BodyModel, shard_size: int):
        self.root = Root.of(root)
        self.body = body
        self.shard_size = int(shard_size)

    @classmethod
    def create(cls, root, body: BodyModel, shard_size: int) -> "DatasetWriter":
        """A new dataset at ``root`` (which must be empty or absent)."""
        root = Root.of(root)
        if root.listdir():
            raise DatasetError(f"{root}: not empty; use DatasetWriter.resume() to continue a dataset")
        root.makedirs(layout.SHARDS_DIR)
        writer = cls(root, body, shard_size)
        writer.finalize()
        return writer

    @classmethod
    def resume(cls, root, body: BodyModel, shard_size: int | None = None) -> "DatasetWriter":
        """Continue the dataset at ``root``; its body model and shard size must match."""
        root = Root.of(root)
        meta_path = root.display(layout.DATASET_JSON)
        try:
            info = layout.read_dataset_info(root)
        except schema.SchemaVersionError:
            raise  # another major version: the reader's error, not "unreadable"
        except (OSError, ValueError) as e:
            raise DatasetError(f"cannot resume: {e}") from e
        if info.body_model != BodyModelInfo.of(body):
            raise DatasetError(f"{meta_path}: written with body model {info.body_model.name!r} and another joint layout; cannot resume with {body.name!r}")
        if shard_size is not None and info.shard_size != shard_size:
            raise DatasetError(f"{meta_path}: shard_size is {info.shard_size}, job asks for {shard_size}; use a new output directory")
        return cls(root, body, info.shard_size)

    @classmethod
    def open(cls, root, body: BodyModel, shard_size: int) -> "DatasetWriter":
        """Resume when ``root/dataset.json`` exists, else create."""
        root = Root.of(root)
        if root.exists(layout.DATASET_JSON):
            return cls.resume(root, body, shard_size)
        return cls.create(root, body, shard_size)

    def is_complete(self, index: int) -> bool:
        return layout.read_manifest(layout.shard_root(self.root, shard_name(index))) is not None

    @contextlib.contextmanager
    def shard(self, index: int, scratch: str | Path | None = None):
        """Context manager yielding a ShardWriter; finalizes on success, removes staging on error.
        ``scratch``: where a shard of a remote dataset is staged."""
        writer = ShardWriter(self.root, index, self.body, scratch)
        try:
            yield writer
        except BaseException:
            writer.abort()
            raise
        writer.finalize()
        self.finalize()

    def finalize(self) -> DatasetInfo:
        """Rewrite dataset.json from the complete shards on disk (atomic)."""
        shards = []
        for name, manifest in layout.complete_shards(self.root):
            text = layout.shard_root(self.root, name).read_bytes(layout.MANIFEST_JSON)
            shards.append(ShardEntry(name, manifest.rows.sequences, manifest.rows.frames, hashlib.sha256(text).hexdigest()))
        info = DatasetInfo(
            schema_version=schema.SCHEMA_VERSION,
            created_by=CREATED_BY,
            body_model=BodyModelInfo.of(self.body),
            shard_size=self.shard_size,
            counts=layout.Counts.of(tuple(shards)),
            shards=tuple(shards),
        )
        self.root.write_text(layout.DATASET_JSON, info.dumps())
        return info
