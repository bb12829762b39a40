"""Reader API for consumers of a hahoi dataset.

Three lines from a training loop::

    from hahoi_batch.dataset import open_dataset
    ds = open_dataset("out/demo").filter(sim_ready=True)   # simulation-ready demonstrations
    for batch in ds.iter_frames(batch_size=4096, kind="physics", as_torch=True): ...

Only shards with a valid manifest are read; a dataset whose ``dataset.json`` has another major
schema version is refused. Columns of a later minor version are ignored.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from hahoi_batch import layout, schema
from hahoi_batch.export import arrow
from hahoi_batch.layout import BodyModelInfo, DatasetInfo
from hahoi_batch.storage import Root
from hahoi_batch.structures import (
    TRACKER_MODES,
    BodyTrack,
    Camera,
    ObjectMesh,
    ObjectTrack,
    Sequence,
    Simulation,
    Trajectory,
)


def _known_columns(table: str) -> list[str]:
    return [f.name for f in schema.arrow_schema(table)]


class Dataset:
    """A read-only view of a dataset root, optionally restricted to some sequences."""

    def __init__(self, root: Root, meta: DatasetInfo, shards: list[str], sequences: pa.Table):
        self.root = root
        """Where the dataset lives (``storage.Root``: a directory or an fsspec URI)."""
        self.meta = meta
        """The dataset's ``dataset.json``."""
        self.shards = shards
        self.sequences = sequences
        """pa.Table of the ``sequences`` rows (plus a ``shard`` column), one per sequence."""
        self._shard_of = dict(zip(sequences["sequence_id"].to_pylist(), sequences["shard"].to_pylist()))

    # -- metadata -----------------------------------------------------------------------------

    @property
    def body_model(self) -> BodyModelInfo:
        """name, joint_names, parents, shape_labels, contact_parts."""
        return self.meta.body_model

    @property
    def sequence_ids(self) -> list[str]:
        return self.sequences["sequence_id"].to_pylist()

    def __len__(self) -> int:
        return self.sequences.num_rows

    def info(self, sequence_id: str) -> dict:
        """The ``sequences`` row of one sequence as a dict."""
        self._check(sequence_id)
        mask = pc.equal(self.sequences["sequence_id"], sequence_id)
        return self.sequences.filter(mask).to_pylist()[0]

    def filter(self, predicate: Callable[[dict], bool] | None = None, **qc) -> "Dataset":
        """Sequences whose QC figures pass. Keyword forms: ``sim_ready=True`` (equality on a
        column), ``physics_success=True`` (equality on ``qc_physics_success``),
        ``max_penetration_cm=1.0`` / ``min_mean_health=0.5`` (bounds on ``qc_*``); null fails a
        bound. ``predicate`` gets the sequence row as a dict."""
        mask = np.ones(len(self), dtype=bool)
        for key, value in qc.items():
            bound, name = (key[:3], key[4:]) if key[:4] in ("max_", "min_") else ("eq", key)
            col = key if bound == "eq" and key in self.sequences.column_names else f"qc_{name}"
            if col not in self.sequences.column_names:
                raise KeyError(f"no QC figure {col!r}; have {[c for c in self.sequences.column_names if c.startswith('qc_')]}")
            vals = self.sequences[col].to_pylist()
            ok = [v is not None and (v <= value if bound == "max" else v >= value if bound == "min" else v == value) for v in vals]
            mask &= np.asarray(ok, dtype=bool)
        if predicate is not None:
            mask &= np.asarray([bool(predicate(r)) for r in self.sequences.to_pylist()], dtype=bool)
        return Dataset(self.root, self.meta, self.shards, self.sequences.filter(pa.array(mask)))

    # -- frames -------------------------------------------------------------------------------

    def _file(self, shard: str, rel: str) -> str:
        """A shard file's path as ``self.root``'s filesystem names it."""
        return self.root.join(f"{layout.SHARDS_DIR}/{shard}/{rel}")

    def _check(self, sequence_id: str) -> str:
        try:
            return self._shard_of[sequence_id]
        except KeyError:
            raise KeyError(f"sequence {sequence_id!r} is not in this dataset (or was filtered out)") from None

    def load(self, sequence_id: str, kind: str = "kinematic", as_torch: bool = False) -> dict:
        """All frames of one sequence and kind: {column: (T, ...) array}; ``joint_rot`` (T, J, 4),
        ``hand_pos`` (T, 42, 3), ``world_to_camera`` (T, 12) etc. as in schemas/README.md."""
        shard = self._check(sequence_id)
        table = pq.read_table(
            self._file(shard, layout.FRAMES_PARQUET),
            filesystem=self.root.arrow_filesystem,
            columns=_known_columns("frames"),
            filters=[("sequence_id", "=", sequence_id), ("kind", "=", kind)],
        )
        if table.num_rows == 0:
            raise KeyError(f"sequence {sequence_id!r} has no {kind!r} trajectory; it has {self.info(sequence_id)['kinds']}")
        table = table.sort_by("frame_index")
        return _columns(table, as_torch)

    def iter_frames(
        self,
        batch_size: int = 4096,
        kind: str | None = None,
        columns: list[str] | None = None,
        as_torch: bool = False,
    ) -> Iterator[dict]:
        """Stream frames of the selected sequences in batches of up to ``batch_size`` rows, in
        dataset order, in bounded memory (one row group at a time)."""
        wanted = set(self.sequence_ids)
        cols = columns or _known_columns("frames")
        read_cols = list(dict.fromkeys(["sequence_id", "kind", *cols]))
        for shard in self.shards:
            rel = f"{layout.SHARDS_DIR}/{shard}/{layout.FRAMES_PARQUET}"
            if not self.root.exists(rel):
                continue
            pf = pq.ParquetFile(self.root.join(rel), filesystem=self.root.arrow_filesystem)
            for batch in pf.iter_batches(batch_size=batch_size, columns=read_cols):
                table = pa.Table.from_batches([batch])
                mask = pc.is_in(table["sequence_id"], pa.array(sorted(wanted)))
                if kind is not None:
                    mask = pc.and_(mask, pc.equal(table["kind"], kind))
                table = table.filter(mask).select(cols)
                if table.num_rows:
                    yield _columns(table, as_torch)

    def mesh(self, sequence_id: str) -> ObjectMesh:
        """The metric object mesh of a sequence."""
        import trimesh

        info = self.info(sequence_id)
        with self.root.open(f"{layout.SHARDS_DIR}/{info['shard']}/{info['object_mesh']}") as f:
            tm = trimesh.load(f, file_type="ply", process=False, force="mesh")
        return ObjectMesh(
            vertices=np.asarray(tm.vertices, np.float32),
            faces=np.asarray(tm.faces, np.int32),
            scale=float(info["object_scale"]),
            category=info["object_category"],
            mass=float(info["object_mass"]),
        )

    def load_sequence(self, sequence_id: str) -> Sequence:
        """Rebuild the full :class:`~hahoi_batch.structures.Sequence` (every kind, mesh, QC)."""
        info = self.info(sequence_id)
        trajectories = {kind: _trajectory(self.load(sequence_id, kind), info) for kind in info["kinds"]}
        qc = {k[3:]: v for k, v in info.items() if k.startswith("qc_")}
        simulation = self.simulation(sequence_id)
        if simulation is None and info.get("physics_failure"):
            simulation = Simulation(status="failed", reason=info["physics_failure"], controller="", engine="")
        return Sequence(
            sequence_id=sequence_id,
            fps=info["fps"],
            source_uri=info["source_uri"],
            source_sha256=info["source_sha256"],
            body_model=info["body_model"],
            mesh=self.mesh(sequence_id),
            trajectories=trajectories,
            qc=qc,
            config_hash=info["config_hash"],
            code_version=info["code_version"],
            simulation=simulation,
        )

    def simulation(self, sequence_id: str) -> Simulation | None:
        """The replay record of one sequence (``structures.Simulation``: compiled MuJoCo model,
        initial state, per-step PD targets, settings), or None when none was stored. Replay it
        with ``replay(sim)``."""
        from hahoi_batch import npz

        info = self.info(sequence_id)
        rel = info.get("simulation")
        if not rel:
            return None
        return npz.loads(self.root.read_bytes(f"{layout.SHARDS_DIR}/{self._shard_of[sequence_id]}/{rel}"), Simulation)


def _columns(table: pa.Table, as_torch: bool) -> dict:
    out = {}
    for name in table.column_names:
        values = arrow.to_numpy(table[name])
        if as_torch and values.dtype != object:
            import torch

            values = torch.from_numpy(np.require(values, requirements=["C", "W"]))  # Arrow buffers are read-only
        out[name] = values
    return out


def _trajectory(cols: dict, info: dict) -> Trajectory:
    T = len(cols["frame_index"])
    mode_index = {m: i for i, m in enumerate(TRACKER_MODES)}
    return Trajectory(
        kind=str(cols["kind"][0]),
        frame_index=cols["frame_index"],
        source_frame_index=cols["source_frame_index"],
        source_time=cols["source_time"],
        body=BodyTrack(
            shape=np.asarray(info["body_shape"], np.float32),
            root_pos=cols["root_pos"],
            root_quat=cols["root_quat"],
            joint_rot=cols["joint_rot"],
            joint_pos=cols["joint_pos"],
            hand_pos=cols["hand_pos"].reshape(T, 2, 21, 3),
        ),
        object=ObjectTrack(
            pos=cols["object_pos"],
            quat=cols["object_quat"],
            health=cols["tracker_health"],
            mode=np.asarray([mode_index[m] for m in cols["tracker_mode"]], np.int8),
        ),
        camera=Camera(
            intrinsics=cols["camera_intrinsics"],
            world_to_camera=cols["world_to_camera"].reshape(T, 3, 4),
            width=int(info["image_width"]),
            height=int(info["image_height"]),
        ),
        contacts=cols["contact"].astype(bool),
    )


def _read_sequences(path: str, filesystem=None) -> pa.Table:
    """A shard's sequences table in this schema's columns; columns a shard of an earlier minor
    version lacks (all nullable) are null."""
    target = schema.arrow_schema("sequences")
    present = set(pq.read_schema(path, filesystem=filesystem).names)
    t = pq.read_table(path, columns=[f.name for f in target if f.name in present], filesystem=filesystem)
    cols = [t[f.name] if f.name in present else pa.nulls(t.num_rows, f.type) for f in target]
    return pa.Table.from_arrays(cols, schema=target)


def replay(sim: Simulation) -> np.ndarray:
    """Re-simulate a stored ``Simulation`` in MuJoCo: (Tc, nq) MuJoCo ``qpos`` at every control
    step (humanoid root position, wxyz quaternion, hinges, then the object's position and wxyz
    quaternion), Tc = len(sim.controls) + 1. Needs ``mujoco`` (the version in
    ``sim.mujoco_version`` for bit-identical results)."""
    import mujoco

    if not sim.initial_state.size:
        raise ValueError(f"this simulation record ({sim.controller} on {sim.engine}) holds no initial state")
    m = sim.mj_model()
    d = mujoco.MjData(m)
    mujoco.mj_setState(m, d, np.asarray(sim.initial_state, np.float64), mujoco.mjtState.mjSTATE_FULLPHYSICS)
    mujoco.mj_forward(m, d)
    out = [d.qpos.copy()]
    for u in np.asarray(sim.controls, np.float64):
        d.ctrl[:] = u
        for _ in range(int(sim.substeps)):
            mujoco.mj_step(m, d)
        out.append(d.qpos.copy())
    return np.asarray(out)


def open_dataset(path: str | Path) -> Dataset:
    """Open a dataset root: the directory holding ``dataset.json``, or its fsspec URI
    (``s3://bucket/prefix``; credentials from the filesystem's environment). FileNotFoundError when
    there is none, ValueError when it is unreadable, invalid or of another major schema version."""
    root = Root.of(path)
    meta = layout.read_dataset_info(root)
    shards = [name for name, _ in layout.complete_shards(root)]
    tables = []
    for name in shards:
        t = _read_sequences(root.join(f"{layout.SHARDS_DIR}/{name}/{layout.SEQUENCES_PARQUET}"), root.arrow_filesystem)
        tables.append(t.append_column("shard", pa.array([name] * t.num_rows, pa.string())))
    if tables:
        sequences = pa.concat_tables(tables)
    else:
        sequences = schema.arrow_schema("sequences").empty_table().append_column("shard", pa.array([], pa.string()))
    return Dataset(root, meta, shards, sequences)
