"""Where everything lives in a hahoi dataset, and the two JSON documents that describe it.

Layout of a dataset root::

    dataset.json                    DatasetInfo: schema version, conventions, body model, complete shards
    shards/shard-NNNNN/             a complete shard (renamed into place after its manifest)
        frames.parquet sequences.parquet
        scenes/<id>.usdc trajectories/<id>.mcap meshes/<id>.ply [simulation/<id>.npz]
        manifest.json               Manifest: written last
    shards/.staging-shard-NNNNN/    a shard being written; ignored by readers, rebuilt on resume

``<id>`` is a sequence id (``SEQUENCE_ID_PATTERN``), so every per-sequence path is a safe file
name. The per-sequence paths are stored relative to the shard directory in ``sequences.parquet``.

Like LeRobot's dataset metadata, the JSON documents are typed here (:class:`DatasetInfo`,
:class:`Manifest`) and serialised only by their ``dumps``: the bytes are part of the contract,
since ``dataset.json`` holds each manifest's SHA-256. The JSON Schemas in ``schemas/hahoi-v1/``
say what a valid document is; ``from_json`` expects one.

Standard library only, so the config and the corpus can import it without pyarrow or numpy.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from hahoi_batch.storage import Root

if TYPE_CHECKING:
    from hahoi_batch.bodies.base import BodyModel

# --- names and paths -----------------------------------------------------------------------

DATASET_JSON = "dataset.json"
SHARDS_DIR = "shards"
MANIFEST_JSON = "manifest.json"
FRAMES_PARQUET = "frames.parquet"
SEQUENCES_PARQUET = "sequences.parquet"
STAGING_PREFIX = ".staging-"
"""Prefix of a shard directory being written (``shards/.staging-shard-NNNNN``)."""
SHARD_RE = re.compile(r"^shard-(\d{5})$")
"""A complete shard's directory name; group 1 is its index."""

DATASET_FORMAT = "hahoi"
MANIFEST_FORMAT = "hahoi-shard"


def shard_name(index: int) -> str:
    """``shard-NNNNN`` for ``index`` in 0..99999."""
    if not 0 <= index <= 99999:
        raise ValueError(f"shard index {index} out of range 0..99999")
    return f"shard-{index:05d}"


def shard_index(name: str) -> int:
    """The index of a shard named ``shard-NNNNN``; ValueError for any other name."""
    m = SHARD_RE.match(name)
    if not m:
        raise ValueError(f"{name!r} is not a shard name (shard-NNNNN)")
    return int(m.group(1))


def shard_dir(root: str | Path, name: str) -> Path:
    """The directory of the complete shard ``name`` under the dataset ``root``."""
    return Path(root) / SHARDS_DIR / name


def staging_dir(root: str | Path, name: str) -> Path:
    """The directory shard ``name`` is written in before it is renamed to :func:`shard_dir`."""
    return Path(root) / SHARDS_DIR / f"{STAGING_PREFIX}{name}"


def scene_path(sequence_id: str) -> str:
    """USD scene of a sequence, relative to its shard."""
    return f"scenes/{sequence_id}.usdc"


def trajectory_path(sequence_id: str) -> str:
    """MCAP trajectories of a sequence, relative to its shard."""
    return f"trajectories/{sequence_id}.mcap"


def mesh_path(sequence_id: str) -> str:
    """Object mesh (binary PLY) of a sequence, relative to its shard."""
    return f"meshes/{sequence_id}.ply"


def simulation_path(sequence_id: str) -> str:
    """Replay record (``structures.Simulation`` as npz) of a sequence, relative to its shard."""
    return f"simulation/{sequence_id}.npz"


# --- sequence ids and trajectory kinds -----------------------------------------------------

SEQUENCE_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$"
"""A sequence id: a safe file name of 1..128 characters. The sidecar JSON Schema states the same."""
SEQUENCE_ID_RE = re.compile(SEQUENCE_ID_PATTERN)


def is_sequence_id(text: str) -> bool:
    """Whether ``text`` is a valid sequence id (the whole string: a trailing newline is not)."""
    return SEQUENCE_ID_RE.fullmatch(text) is not None


TRAJECTORY_KINDS = ("kinematic", "physics", "coarse")
"""``kinematic`` = tau* (the contact-refined reconstruction of a video, tau0 where no contact
stage ran, or ground truth for synthetic data; the physics reference); ``physics`` = tau_phys (one
rollout of the trained controller in simulation); ``coarse`` = tau0, the reconstruction before
contact refinement (videos only, where refinement ran). A sequence's frames rows come in this
order; ``coarse`` is last (schema 1.2.0), so sequences without it are written as before."""


# --- dataset.json --------------------------------------------------------------------------


@dataclass(frozen=True)
class Conventions:
    """Units and axes of every value in the dataset (constants of schema hahoi-v1)."""

    length_unit: str = "m"
    time_unit: str = "s"
    angle_unit: str = "rad"
    up_axis: str = "z"
    ground_z: float = 0.0
    gravity: tuple[float, ...] = (0.0, 0.0, -9.81)
    """[m/s^2] in the world frame."""
    quaternion_order: str = "xyzw"

    @classmethod
    def from_json(cls, doc: dict) -> Conventions:
        return cls(
            length_unit=doc["length_unit"],
            time_unit=doc["time_unit"],
            angle_unit=doc["angle_unit"],
            up_axis=doc["up_axis"],
            ground_z=doc["ground_z"],
            gravity=tuple(doc["gravity"]),
            quaternion_order=doc["quaternion_order"],
        )

    def to_json(self) -> dict:
        return {
            "length_unit": self.length_unit,
            "time_unit": self.time_unit,
            "angle_unit": self.angle_unit,
            "up_axis": self.up_axis,
            "ground_z": self.ground_z,
            "gravity": list(self.gravity),
            "quaternion_order": self.quaternion_order,
        }


@dataclass(frozen=True)
class BodyModelInfo:
    """The body model every sequence of the dataset uses: J joints, P shape parameters, C
    contact parts. ``parents[j]`` is joint j's parent (-1 for the root)."""

    name: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    shape_labels: tuple[str, ...]
    contact_parts: tuple[str, ...]

    @classmethod
    def of(cls, body: BodyModel) -> BodyModelInfo:
        return cls(
            name=body.name,
            joint_names=tuple(body.joint_names),
            parents=tuple(int(p) for p in body.parents),
            shape_labels=tuple(body.shape_labels),
            contact_parts=tuple(body.contact_parts),
        )

    @classmethod
    def from_json(cls, doc: dict) -> BodyModelInfo:
        return cls(
            name=doc["name"],
            joint_names=tuple(doc["joint_names"]),
            parents=tuple(doc["parents"]),
            shape_labels=tuple(doc["shape_labels"]),
            contact_parts=tuple(doc["contact_parts"]),
        )

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "joint_names": list(self.joint_names),
            "parents": list(self.parents),
            "shape_labels": list(self.shape_labels),
            "contact_parts": list(self.contact_parts),
        }


@dataclass(frozen=True)
class ShardEntry:
    """One complete shard as dataset.json lists it; ``manifest_sha256`` is of its manifest's bytes."""

    name: str
    sequences: int
    frames: int
    manifest_sha256: str

    @classmethod
    def from_json(cls, doc: dict) -> ShardEntry:
        return cls(doc["name"], doc["sequences"], doc["frames"], doc["manifest_sha256"])

    def to_json(self) -> dict:
        return {"name": self.name, "sequences": self.sequences, "frames": self.frames, "manifest_sha256": self.manifest_sha256}


@dataclass(frozen=True)
class Counts:
    """Totals over the complete shards; ``frames`` counts frames-table rows (one per frame and
    trajectory kind)."""

    shards: int
    sequences: int
    frames: int

    @classmethod
    def of(cls, shards: tuple[ShardEntry, ...]) -> Counts:
        return cls(len(shards), sum(s.sequences for s in shards), sum(s.frames for s in shards))

    @classmethod
    def from_json(cls, doc: dict) -> Counts:
        return cls(doc["shards"], doc["sequences"], doc["frames"])

    def to_json(self) -> dict:
        return {"shards": self.shards, "sequences": self.sequences, "frames": self.frames}


@dataclass(frozen=True)
class DatasetInfo:
    """``dataset.json``: rewritten after every complete shard, it lists only complete shards.
    Keys a later minor schema version adds are ignored on reading."""

    schema_version: str
    created_by: str
    body_model: BodyModelInfo
    shard_size: int
    """Sequences per shard (the last shard may hold fewer)."""
    counts: Counts
    shards: tuple[ShardEntry, ...]
    conventions: Conventions = Conventions()
    trajectory_kinds: tuple[str, ...] = TRAJECTORY_KINDS

    @classmethod
    def from_json(cls, doc: dict) -> DatasetInfo:
        return cls(
            schema_version=doc["schema_version"],
            created_by=doc["created_by"],
            body_model=BodyModelInfo.from_json(doc["body_model"]),
            shard_size=doc["shard_size"],
            counts=Counts.from_json(doc["counts"]),
            shards=tuple(ShardEntry.from_json(s) for s in doc["shards"]),
            conventions=Conventions.from_json(doc["conventions"]),
            trajectory_kinds=tuple(doc["trajectory_kinds"]),
        )

    def to_json(self) -> dict:
        """The document, keys in the order dataset.json has them."""
        return {
            "format": DATASET_FORMAT,
            "schema_version": self.schema_version,
            "created_by": self.created_by,
            "conventions": self.conventions.to_json(),
            "body_model": self.body_model.to_json(),
            "trajectory_kinds": list(self.trajectory_kinds),
            "shard_size": self.shard_size,
            "counts": self.counts.to_json(),
            "shards": [s.to_json() for s in self.shards],
        }

    def dumps(self) -> str:
        """The bytes of dataset.json (as text): keys in document order, not sorted."""
        return json.dumps(self.to_json(), indent=1) + "\n"


# --- manifest.json -------------------------------------------------------------------------


@dataclass(frozen=True)
class FileEntry:
    """One file of a shard: POSIX ``path`` relative to the shard directory, ``size`` [bytes],
    ``sha256`` (hex)."""

    path: str
    size: int
    sha256: str

    @classmethod
    def from_json(cls, doc: dict) -> FileEntry:
        return cls(doc["path"], doc["size"], doc["sha256"])

    def to_json(self) -> dict:
        return {"path": self.path, "size": self.size, "sha256": self.sha256}


@dataclass(frozen=True)
class Rows:
    """Row counts of a shard's tables."""

    frames: int
    sequences: int

    @classmethod
    def from_json(cls, doc: dict) -> Rows:
        return cls(doc["frames"], doc["sequences"])

    def to_json(self) -> dict:
        return {"frames": self.frames, "sequences": self.sequences}


@dataclass(frozen=True)
class Manifest:
    """A shard's ``manifest.json``, written last: a shard with a valid one is complete. ``files``
    lists every other file of the shard (sorted by path); ``sequence_ids`` are in table order."""

    schema_version: str
    shard: str
    created_by: str
    files: tuple[FileEntry, ...]
    rows: Rows
    sequence_ids: tuple[str, ...]

    @classmethod
    def from_json(cls, doc: dict) -> Manifest:
        return cls(
            schema_version=doc["schema_version"],
            shard=doc["shard"],
            created_by=doc["created_by"],
            files=tuple(FileEntry.from_json(f) for f in doc["files"]),
            rows=Rows.from_json(doc["rows"]),
            sequence_ids=tuple(doc["sequence_ids"]),
        )

    def to_json(self) -> dict:
        return {
            "format": MANIFEST_FORMAT,
            "schema_version": self.schema_version,
            "shard": self.shard,
            "created_by": self.created_by,
            "files": [f.to_json() for f in self.files],
            "rows": self.rows.to_json(),
            "sequence_ids": list(self.sequence_ids),
        }

    def dumps(self) -> str:
        """The bytes of manifest.json (as text): keys sorted."""
        return json.dumps(self.to_json(), indent=1, sort_keys=True) + "\n"


# --- reading -------------------------------------------------------------------------------
# The JSON Schemas are checked through hahoi_batch.schema, imported when a document is read:
# it loads pyarrow for the Arrow schemas, which importing this module must not.


def read_dataset_info(root: str | Path | Root) -> DatasetInfo:
    """The ``dataset.json`` of the dataset at ``root`` (a directory or an fsspec URI).
    FileNotFoundError when there is none; ``schema.SchemaVersionError`` for another major version;
    ValueError when it is not valid JSON or not valid against dataset.schema.json."""
    from hahoi_batch import schema

    root = Root.of(root)
    where = root.display(DATASET_JSON)
    try:
        data = root.read_bytes(DATASET_JSON)
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
        raise FileNotFoundError(f"{where}: no {DATASET_JSON}; is {root} a hahoi dataset root?") from None
    try:
        doc = json.loads(data.decode("utf-8"))
    except ValueError as e:
        raise ValueError(f"{where}: not valid JSON ({e})") from e
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: invalid {DATASET_JSON}: not a JSON object")
    schema.check_version(doc.get("schema_version", ""), where)
    errors = schema.json_errors("dataset", doc)
    if errors:
        raise ValueError(f"{where}: invalid {DATASET_JSON}: {errors[0]}")
    return DatasetInfo.from_json(doc)


def read_manifest(shard_dir: str | Path | Root) -> Manifest | None:
    """The shard's manifest if it exists, parses and is valid with a supported version, else None."""
    from hahoi_batch import schema

    d = Root.of(shard_dir)
    try:
        doc = json.loads(d.read_bytes(MANIFEST_JSON).decode("utf-8"))
        schema.check_version(doc.get("schema_version", ""), d.display(MANIFEST_JSON))
    except (OSError, ValueError, AttributeError):  # AttributeError: JSON that is not an object
        return None
    if schema.json_errors("manifest", doc):
        return None
    return Manifest.from_json(doc)


def shard_root(root: str | Path | Root, name: str) -> Root:
    """The complete shard ``name`` of ``root`` as a :class:`Root` (local or remote)."""
    return Root.of(root).child(f"{SHARDS_DIR}/{name}")


def complete_shards(root: str | Path | Root) -> list[tuple[str, Manifest]]:
    """(directory name, manifest) of every shard of ``root`` with a valid manifest, by name."""
    root = Root.of(root)
    out = []
    for name in root.listdir(SHARDS_DIR, dirs_only=True):
        if SHARD_RE.match(name) and (m := read_manifest(shard_root(root, name))) is not None:
            out.append((name, m))
    return out
