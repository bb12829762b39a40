"""Numpy <-> Arrow conversion driven by the schema's types, and the row layout of a sequence.

``to_arrow`` turns an (N, ...) numpy array into an Arrow array of a (nested) list type without a
Python loop; ``to_numpy`` is its inverse for columns whose lists have one length per column.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from hahoi_batch import schema
from hahoi_batch.structures import TRACKER_MODES, TRAJECTORY_KINDS, Sequence, Trajectory


def _numpy_dtype(t: pa.DataType):
    return np.dtype(t.to_pandas_dtype()) if not pa.types.is_string(t) else object


def to_arrow(values, t: pa.DataType) -> pa.Array:
    """(N, ...) array -> Arrow array of type ``t``.

    ``list<X>`` takes the second axis as the (equal) list length; ``fixed_size_list<X, n>`` needs
    that axis to be n.
    """
    if pa.types.is_fixed_size_list(t) or pa.types.is_list(t):
        arr = np.asarray(values)
        n, length = arr.shape[0], arr.shape[1]
        if pa.types.is_fixed_size_list(t) and length != t.list_size:
            raise ValueError(f"expected lists of {t.list_size}, got {length}")
        inner = to_arrow(arr.reshape(n * length, *arr.shape[2:]), t.value_type)
        if pa.types.is_fixed_size_list(t):
            return pa.FixedSizeListArray.from_arrays(inner, t.list_size)
        offsets = pa.array(np.arange(n + 1, dtype=np.int32) * length, type=pa.int32())
        return pa.ListArray.from_arrays(offsets, inner, type=t)
    if pa.types.is_string(t):
        return pa.array(list(values), type=t)
    return pa.array(np.ascontiguousarray(values, dtype=_numpy_dtype(t)), type=t)


def to_numpy(column: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """Inverse of :func:`to_arrow`: a column of (nested) lists of one length -> (N, ...) array.

    Raises ValueError when the lists of a ``list<...>`` column differ in length.
    """
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks() if column.num_chunks != 1 else column.chunk(0)
    t = column.type
    n = len(column)
    if pa.types.is_fixed_size_list(t) or pa.types.is_list(t):
        if pa.types.is_fixed_size_list(t):
            length = t.list_size
            inner = column.flatten()  # honours the array's offset
        else:
            offsets = np.asarray(column.offsets)
            lengths = np.diff(offsets)
            if n and np.any(lengths != lengths[0]):
                raise ValueError("lists of different lengths in one column")
            length = int(lengths[0]) if n else 0
            inner = column.values.slice(int(offsets[0]), int(offsets[-1] - offsets[0])) if n else column.values.slice(0, 0)
        sub = to_numpy(inner)
        return sub.reshape(n, length, *sub.shape[1:])
    if pa.types.is_string(t):
        return np.asarray(column.to_pylist(), dtype=object)
    return column.to_numpy(zero_copy_only=False)


# --- the row layout of one trajectory -------------------------------------------------------


def trajectory_columns(seq: Sequence, traj: Trajectory) -> dict[str, np.ndarray]:
    """The ``frames`` columns of one trajectory as numpy arrays, keyed like the schema."""
    T = traj.num_frames
    b, o, c = traj.body, traj.object, traj.camera
    modes = np.asarray(TRACKER_MODES, dtype=object)[np.asarray(o.mode, dtype=np.int64)]
    return {
        "sequence_id": np.full(T, seq.sequence_id, dtype=object),
        "kind": np.full(T, traj.kind, dtype=object),
        "frame_index": traj.frame_index,
        "timestamp": np.asarray(traj.frame_index, dtype=np.float64) / seq.fps,
        "source_frame_index": traj.source_frame_index,
        "source_time": traj.source_time,
        "root_pos": b.root_pos,
        "root_quat": b.root_quat,
        "joint_rot": b.joint_rot,
        "joint_pos": b.joint_pos,
        "hand_pos": np.asarray(b.hand_pos).reshape(T, 42, 3),
        "object_pos": o.pos,
        "object_quat": o.quat,
        "contact": np.asarray(traj.contacts, dtype=bool),
        "tracker_health": o.health,
        "tracker_mode": modes,
        "camera_intrinsics": c.intrinsics,
        "world_to_camera": np.asarray(c.world_to_camera).reshape(T, 12),
    }


def frames_table(seq: Sequence, kinds: tuple[str, ...] | None = None) -> pa.Table:
    """All ``frames`` rows of a sequence (kinds in TRAJECTORY_KINDS order), as an Arrow table."""
    target = schema.arrow_schema("frames")
    tables = []
    for kind in TRAJECTORY_KINDS:
        if kind in seq.trajectories and (kinds is None or kind in kinds):
            cols = trajectory_columns(seq, seq.trajectories[kind])
            tables.append(pa.Table.from_arrays([to_arrow(cols[f.name], f.type) for f in target], schema=target))
    return pa.concat_tables(tables)


def sequence_row(seq: Sequence, files: dict[str, str], joint_count: int, object_mass: float) -> dict:
    """The ``sequences`` row of a sequence as a dict of Python values (QC figures default to null).
    Image size and body shape are the kinematic trajectory's (every kind shares them)."""
    traj = seq.trajectories.get("kinematic") or next(iter(seq.trajectories.values()))
    row = {
        "sequence_id": seq.sequence_id,
        "source_uri": seq.source_uri,
        "source_sha256": seq.source_sha256,
        "fps": float(seq.fps),
        "frame_count": int(seq.num_frames),
        "kinds": [k for k in TRAJECTORY_KINDS if k in seq.trajectories],
        "image_width": int(traj.camera.width),
        "image_height": int(traj.camera.height),
        "body_model": seq.body_model,
        "body_shape": [float(x) for x in np.asarray(traj.body.shape).ravel()],
        "joint_count": int(joint_count),
        "object_category": seq.mesh.category,
        "object_mesh": files["mesh"],
        "object_scale": float(seq.mesh.scale),
        "object_mass": float(object_mass),
        "scene": files["scene"],
        "trajectory": files["trajectory"],
        "config_hash": seq.config_hash,
        "code_version": seq.code_version,
        "sim_ready": seq.sim_ready,
        "physics_failure": None if seq.simulation is None or seq.sim_ready else seq.simulation.reason,
        "scene_trajectory": "physics" if seq.sim_ready else "kinematic",
        "simulation": files.get("simulation"),
    }
    for f in schema.arrow_schema("sequences"):
        if f.name.startswith("qc_"):
            v = seq.qc.get(f.name[3:])
            row[f.name] = None if v is None else (bool(v) if pa.types.is_boolean(f.type) else float(v))
    return row


def sequences_table(rows: list[dict]) -> pa.Table:
    target = schema.arrow_schema("sequences")
    return pa.Table.from_pylist(rows, schema=target)
