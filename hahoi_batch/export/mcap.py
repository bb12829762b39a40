"""MCAP trajectories (``trajectories/<sequence_id>.mcap`` of a shard), viewable in Foxglove as is.

File layout: zstd-compressed chunks, schema encoding ``jsonschema``, message encoding ``json``; the
schemas are the files of ``schemas/hahoi-v1/mcap/`` (Foxglove well-known schemas and
``hahoi.FrameVectors``), embedded as they are. For every trajectory kind ``K`` present in the
sequence (``kinematic``, ``physics``, ``coarse``) there are three channels, each with exactly one
message per frame:

=================  ==========================  ==================================================
topic              schema                      content of the message of frame t
=================  ==========================  ==================================================
``/K/tf``          foxglove.FrameTransforms    ``world -> K/object`` and ``world -> K/<joint>``
                                               for every body joint (world pose of each joint
                                               frame, from ``BodyModel.forward``)
``/K/scene``       foxglove.SceneUpdate        entity ``K/skeleton`` (parent-child segments,
                                               frame ``world``) and entity ``K/contacts``
                                               (spheres at the joints and hand keypoints whose
                                               contact part is in contact, frame ``world``);
                                               frame 0 also carries ``K/object/mesh``: the object
                                               mesh as one TriangleListPrimitive in frame
                                               ``K/object``, frame_locked, lifetime 0
``/hahoi/K/frame`` hahoi.FrameVectors          the frames.parquet row (sequence_id, K, t)
=================  ==========================  ==================================================

One ``/K/tf`` per kind rather than one shared ``/tf``: every channel then holds one message per
frame whatever kinds are present, and a viewer can hide a kind by topic; the frame ids are
kind-prefixed, so all kinds show in one 3D scene (fixed frame ``world``, z-up, metres).

Times: ``log_time = publish_time = round(timestamp * 1e9)`` ns with ``timestamp = frame_index /
fps``; the Foxglove ``timestamp`` fields hold the same time. Messages are written in frame order
(all kinds of frame t before frame t + 1). Floats are rounded to 7 decimal places (0.1 um, below
float32 resolution for magnitudes >= 1).

A metadata record ``hahoi`` holds ``sequence_id``, ``schema_version``, ``fps``, ``kinds``,
``body_model``, ``joint_names`` and ``contact_parts`` (MCAP metadata values are strings: lists are
JSON arrays, ``fps`` is ``repr(float)``).
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from mcap.exceptions import InvalidMagic
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from hahoi_batch.atomic import atomic_path
from hahoi_batch.bodies.base import BodyModel
from hahoi_batch.schema import SCHEMA_MAJOR, SCHEMA_VERSION, json_schema, json_validator, parse_version
from hahoi_batch.structures import TRACKER_MODES, TRAJECTORY_KINDS, Sequence, Trajectory

TF_SCHEMA = "foxglove.FrameTransforms"
SCENE_SCHEMA = "foxglove.SceneUpdate"
FRAME_SCHEMA = "hahoi.FrameVectors"
METADATA_NAME = "hahoi"
WORLD_FRAME = "world"
DECIMALS = 7
"""Floats are written rounded to this many decimal places."""
SCHEMA_SAMPLE = 16
"""check_trajectory validates this many messages per channel against the channel's JSON Schema."""

CONTACT_SPHERE_DIAMETER = 0.03  # [m]
SKELETON_THICKNESS = 0.01  # [m]
_KIND_COLORS = {"kinematic": (0.25, 0.55, 0.95), "physics": (0.95, 0.55, 0.2), "coarse": (0.6, 0.6, 0.6)}
_CONTACT_COLOR = {"r": 1.0, "g": 0.1, "b": 0.1, "a": 0.9}
_IDENTITY_POSE = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
_ZERO_DURATION = {"sec": 0, "nsec": 0}


def channel_topics(kind: str) -> dict[str, str]:
    """Topic -> schema name of the channels of one trajectory kind."""
    return {f"/{kind}/tf": TF_SCHEMA, f"/{kind}/scene": SCENE_SCHEMA, f"/hahoi/{kind}/frame": FRAME_SCHEMA}


def _schema_file(schema_name: str) -> str:
    """Schema name -> argument of :func:`hahoi_batch.schema.json_schema`."""
    return f"mcap/{schema_name}"


def log_time_ns(frame_index: int, fps: float) -> int:
    """Log time [ns] of a frame: round(frame_index / fps * 1e9)."""
    return round(frame_index / fps * 1e9)


# --- writing ------------------------------------------------------------------------------------


def write_trajectory(path: str | os.PathLike, seq: Sequence, body: BodyModel, contact_parts: tuple[str, ...]) -> None:
    """Write the MCAP file of one sequence atomically (see the module docstring for the layout).

    seq: the sequence; every trajectory in ``seq.trajectories`` gets its channels.
    body: the body model the trajectories were made with (joint names, parents, forward
        kinematics for the joint frames, ``part_of_joint`` for contact spheres).
    contact_parts: (C,) part names of the columns of ``Trajectory.contacts``.

    Raises ValueError on inconsistent shapes or non-finite values (JSON has no NaN).
    """
    if not seq.trajectories:
        raise ValueError(f"sequence {seq.sequence_id}: no trajectories to write")
    if not (seq.fps > 0 and math.isfinite(seq.fps)):
        raise ValueError(f"sequence {seq.sequence_id}: fps must be positive, got {seq.fps}")
    kinds = [k for k in TRAJECTORY_KINDS if k in seq.trajectories]
    unknown = set(seq.trajectories) - set(kinds)
    if unknown:
        raise ValueError(
            f"sequence {seq.sequence_id}: unknown trajectory kinds {sorted(unknown)}, expected {TRAJECTORY_KINDS}"
        )

    mesh_points, mesh_indices = _mesh_lists(seq)
    streams = [
        _KindStream(k, seq, seq.trajectories[k], body, tuple(contact_parts), mesh_points, mesh_indices)
        for k in kinds
    ]
    metadata = {
        "sequence_id": seq.sequence_id,
        "schema_version": SCHEMA_VERSION,
        "fps": repr(float(seq.fps)),
        "kinds": json.dumps(kinds),
        "body_model": seq.body_model,
        "joint_names": json.dumps(list(body.joint_names)),
        "contact_parts": json.dumps(list(contact_parts)),
    }

    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library="hahoi-batch")
        schema_ids = {}
        for name in (TF_SCHEMA, SCENE_SCHEMA, FRAME_SCHEMA):
            data = json.dumps(json_schema(_schema_file(name)), separators=(",", ":")).encode()
            schema_ids[name] = writer.register_schema(name=name, encoding="jsonschema", data=data)
        for s in streams:
            s.channel_ids = [
                writer.register_channel(
                    topic=topic, message_encoding="json", schema_id=schema_ids[name], metadata={"hahoi.kind": s.kind}
                )
                for topic, name in channel_topics(s.kind).items()
            ]
        writer.add_metadata(METADATA_NAME, metadata)
        for t in range(max(s.num_frames for s in streams)):
            for s in streams:
                if t >= s.num_frames:
                    continue
                ns = s.log_times[t]
                for channel_id, message in zip(s.channel_ids, s.messages(t)):
                    writer.add_message(channel_id, log_time=ns, data=message, publish_time=ns, sequence=t)
        writer.finish()


def _rounded(a: np.ndarray) -> list:
    """Array -> nested lists of Python floats rounded to ``DECIMALS``."""
    return np.round(np.asarray(a, dtype=np.float64), DECIMALS).tolist()


def _dumps(doc) -> bytes:
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()


def _require_finite(seq_id: str, kind: str, **arrays: np.ndarray) -> None:
    for name, a in arrays.items():
        if not np.all(np.isfinite(a)):
            raise ValueError(f"sequence {seq_id}, {kind} trajectory: non-finite values in {name}")


def _mesh_lists(seq: Sequence) -> tuple[list[dict], list[int]]:
    """Object mesh as Foxglove points (V dicts) and flat triangle indices (3F ints)."""
    v = np.asarray(seq.mesh.vertices)
    faces = np.asarray(seq.mesh.faces)
    _require_finite(seq.sequence_id, "mesh", vertices=v)
    if faces.size and (faces.min() < 0 or faces.max() >= len(v)):
        raise ValueError(f"sequence {seq.sequence_id}: mesh face indices outside 0..{len(v) - 1}")
    points = [{"x": x, "y": y, "z": z} for x, y, z in _rounded(v.reshape(-1, 3))]
    return points, faces.reshape(-1).astype(np.int64).tolist()


def _time(ns: int) -> dict:
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _entity(
    stamp: dict, frame_id: str, entity_id: str, frame_locked: bool, metadata: dict | None = None, **primitives
) -> dict:
    """A foxglove.SceneEntity with every primitive list present (empty unless given)."""
    entity = {
        "timestamp": stamp,
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": _ZERO_DURATION,
        "frame_locked": frame_locked,
        "metadata": [{"key": k, "value": str(v)} for k, v in (metadata or {}).items()],
    }
    for name in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        entity[name] = primitives.pop(name, [])
    if primitives:
        raise TypeError(f"unknown primitive lists {sorted(primitives)}")
    return entity


def _hand_side(part: str) -> int | None:
    """0 for a left-hand part name, 1 for a right-hand one, None otherwise.

    Recognises names whose words include ``hand`` plus ``l``/``left`` or ``r``/``right``:
    ``hand.L``, ``left_hand``, ``LeftHand``, ``r_hand``...
    """
    words = set(re.split(r"[^a-z]+", re.sub(r"([a-z])([A-Z])", r"\1_\2", part).lower()))
    if "hand" not in words:
        return None
    if words & {"l", "left"}:
        return 0
    if words & {"r", "right"}:
        return 1
    return None


class _KindStream:
    """Pre-computed per-frame data of one trajectory kind, turned into the three JSON messages of a
    frame by :meth:`messages`."""

    def __init__(self, kind: str, seq: Sequence, traj: Trajectory, body: BodyModel, contact_parts: tuple[str, ...],
                 mesh_points: list[dict], mesh_indices: list[int]):
        self.kind = kind
        self.seq_id = seq.sequence_id
        if traj.kind != kind:
            raise ValueError(f"sequence {seq.sequence_id}: trajectory under key {kind!r} has kind {traj.kind!r}")
        T = traj.num_frames
        J = len(body.joint_names)
        b, o, cam = traj.body, traj.object, traj.camera
        self._check_shapes(traj, T, J, len(contact_parts))
        _require_finite(
            seq.sequence_id, kind, root_pos=b.root_pos, root_quat=b.root_quat, joint_rot=b.joint_rot,
            joint_pos=b.joint_pos, hand_pos=b.hand_pos, object_pos=o.pos, object_quat=o.quat,
            tracker_health=o.health, camera_intrinsics=cam.intrinsics, world_to_camera=cam.world_to_camera,
            source_time=traj.source_time,
        )
        posed = body.forward(b.shape, b.root_pos, b.joint_rot)
        _require_finite(
            seq.sequence_id, kind, forward_joints=posed.joints, forward_joint_world_quat=posed.joint_world_quat
        )

        self.num_frames = T
        self.frame_index = traj.frame_index.astype(np.int64).tolist()
        self.log_times = [log_time_ns(i, seq.fps) for i in self.frame_index]
        self.timestamps = [i / seq.fps for i in self.frame_index]
        self.channel_ids: list[int] = []

        # /K/tf
        self.child_ids = [f"{kind}/object"] + [f"{kind}/{name}" for name in body.joint_names]
        self.tf_pos = _rounded(np.concatenate([o.pos[:, None], posed.joints], axis=1))  # (T, 1+J, 3)
        self.tf_quat = _rounded(np.concatenate([o.quat[:, None], posed.joint_world_quat], axis=1))  # (T, 1+J, 4)

        # /K/scene
        r, g, bl = _KIND_COLORS.get(kind, (0.7, 0.7, 0.7))
        self.mesh_entity_args = dict(
            frame_id=f"{kind}/object", entity_id=f"{kind}/object/mesh", frame_locked=True,
            metadata={"category": seq.mesh.category, "scale": repr(float(seq.mesh.scale))},
            triangles=[{"pose": _IDENTITY_POSE, "points": mesh_points, "color": {"r": r, "g": g, "b": bl, "a": 0.8},
                        "colors": [], "indices": mesh_indices}],
        )
        self.bone_color = {"r": r, "g": g, "b": bl, "a": 1.0}
        self.bone_ends = [i for j, p in enumerate(body.parents) if p >= 0 for i in (p, j)]  # (2 (J-1),)
        self.world_joints = _rounded(posed.joints)  # (T, J, 3)
        self.contact_points = self._contact_points(traj, body, contact_parts, posed.joints)

        # /hahoi/K/frame
        self.vectors = {
            "root_pos": _rounded(b.root_pos), "root_quat": _rounded(b.root_quat),
            "joint_rot": _rounded(b.joint_rot), "joint_pos": _rounded(b.joint_pos),
            "hand_pos": _rounded(np.asarray(b.hand_pos).reshape(T, 42, 3)),
            "object_pos": _rounded(o.pos), "object_quat": _rounded(o.quat),
            "contact": np.asarray(traj.contacts, dtype=bool).reshape(T, -1).tolist(),
            "tracker_health": _rounded(o.health),
            "camera_intrinsics": _rounded(cam.intrinsics),
            "world_to_camera": _rounded(np.asarray(cam.world_to_camera).reshape(T, 12)),
        }
        self.source_frame_index = traj.source_frame_index.astype(np.int64).tolist()
        self.source_time = np.asarray(traj.source_time, dtype=np.float64).tolist()
        self.tracker_mode = [TRACKER_MODES[m] for m in np.asarray(o.mode).tolist()]

    def _check_shapes(self, traj: Trajectory, T: int, J: int, C: int) -> None:
        b, o, cam = traj.body, traj.object, traj.camera
        expected = {
            "frame_index": (traj.frame_index, (T,)), "source_frame_index": (traj.source_frame_index, (T,)),
            "source_time": (traj.source_time, (T,)), "root_pos": (b.root_pos, (T, 3)),
            "root_quat": (b.root_quat, (T, 4)), "joint_rot": (b.joint_rot, (T, J, 4)),
            "joint_pos": (b.joint_pos, (T, J, 3)), "hand_pos": (b.hand_pos, (T, 2, 21, 3)),
            "object.pos": (o.pos, (T, 3)), "object.quat": (o.quat, (T, 4)), "object.health": (o.health, (T,)),
            "object.mode": (o.mode, (T,)), "camera.intrinsics": (cam.intrinsics, (T, 4)),
            "camera.world_to_camera": (cam.world_to_camera, (T, 3, 4)), "contacts": (traj.contacts, (T, C)),
        }
        where = f"sequence {self.seq_id}, {self.kind} trajectory"
        for name, (a, shape) in expected.items():
            if np.shape(a) != shape:
                raise ValueError(f"{where}: {name} has shape {np.shape(a)}, expected {shape}")
        modes = np.asarray(o.mode)
        if T and (modes.min() < 0 or modes.max() >= len(TRACKER_MODES)):
            raise ValueError(f"{where}: object.mode outside 0..{len(TRACKER_MODES) - 1}")

    @staticmethod
    def _contact_points(
        traj: Trajectory, body: BodyModel, contact_parts: tuple[str, ...], joints: np.ndarray
    ) -> list[list]:
        """Per frame, the world points [m] to mark as in contact: the joints whose part (by
        ``body.part_of_joint``) is in contact, and the 21 keypoints of a hand part in contact."""
        T = traj.num_frames
        part_of_joint = np.asarray(body.part_of_joint())
        column = {name: c for c, name in enumerate(contact_parts)}
        joints_of_column: list[np.ndarray] = [np.zeros(0, dtype=np.int64) for _ in contact_parts]
        for p, name in enumerate(body.contact_parts):
            if name in column:
                joints_of_column[column[name]] = np.flatnonzero(part_of_joint == p)
        hands = np.asarray(traj.body.hand_pos, dtype=np.float64).reshape(T, 2, 21, 3)
        contacts = np.asarray(traj.contacts, dtype=bool).reshape(T, -1)
        out = []
        for t in range(T):
            pts = []
            for c in np.flatnonzero(contacts[t]):
                pts.append(joints[t, joints_of_column[c]])
                side = _hand_side(contact_parts[c])
                if side is not None:
                    pts.append(hands[t, side])
            out.append(_rounded(np.concatenate(pts)) if pts else [])
        return out

    def messages(self, t: int) -> tuple[bytes, bytes, bytes]:
        """JSON messages of frame t for the channels /K/tf, /K/scene, /hahoi/K/frame."""
        stamp = _time(self.log_times[t])
        tf = {"transforms": [
            {"timestamp": stamp, "parent_frame_id": WORLD_FRAME, "child_frame_id": cid,
             "translation": {"x": p[0], "y": p[1], "z": p[2]},
             "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}}
            for cid, p, q in zip(self.child_ids, self.tf_pos[t], self.tf_quat[t])
        ]}

        joints = self.world_joints[t]
        segment_points = []  # LINE_LIST: parent, child, parent, child, ...
        for i in self.bone_ends:
            x, y, z = joints[i]
            segment_points.append({"x": x, "y": y, "z": z})
        skeleton = _entity(stamp, WORLD_FRAME, f"{self.kind}/skeleton", False, lines=[{
            "type": 2, "pose": _IDENTITY_POSE, "thickness": SKELETON_THICKNESS, "scale_invariant": False,
            "points": segment_points, "color": self.bone_color, "colors": [], "indices": [],
        }])
        size = {"x": CONTACT_SPHERE_DIAMETER, "y": CONTACT_SPHERE_DIAMETER, "z": CONTACT_SPHERE_DIAMETER}
        spheres = [
            {"pose": {"position": {"x": x, "y": y, "z": z}, "orientation": _IDENTITY_POSE["orientation"]},
             "size": size, "color": _CONTACT_COLOR}
            for x, y, z in self.contact_points[t]
        ]
        entities = [skeleton, _entity(stamp, WORLD_FRAME, f"{self.kind}/contacts", False, spheres=spheres)]
        if t == 0:
            entities.insert(0, _entity(stamp, **self.mesh_entity_args))
        scene = {"deletions": [], "entities": entities}

        v = self.vectors
        frame = {
            "sequence_id": self.seq_id, "kind": self.kind, "frame_index": self.frame_index[t],
            "timestamp": self.timestamps[t], "source_frame_index": self.source_frame_index[t],
            "source_time": self.source_time[t], "root_pos": v["root_pos"][t], "root_quat": v["root_quat"][t],
            "joint_rot": v["joint_rot"][t], "joint_pos": v["joint_pos"][t], "hand_pos": v["hand_pos"][t],
            "object_pos": v["object_pos"][t], "object_quat": v["object_quat"][t], "contact": v["contact"][t],
            "tracker_health": v["tracker_health"][t], "tracker_mode": self.tracker_mode[t],
            "camera_intrinsics": v["camera_intrinsics"][t], "world_to_camera": v["world_to_camera"][t],
        }
        return _dumps(tf), _dumps(scene), _dumps(frame)


# --- checking -----------------------------------------------------------------------------------


@functools.cache
def _validator(schema_name: str):
    """Compiled jsonschema validator of a channel schema, from the schema file."""
    return json_validator(_schema_file(schema_name))


def _reject_constant(name: str):
    raise ValueError(f"non-standard JSON constant {name}")


def check_trajectory(
    path: str | os.PathLike,
    expected_frames: int | None = None,
    kinds: Iterable[str] | None = None,
    display_name: str | None = None,
    schema_sample: int | None = SCHEMA_SAMPLE,
) -> list[str]:
    """Check an MCAP trajectory file against the layout of this module; never raises.

    Streams the file chunk by chunk (``mcap.reader.make_reader``, chunk CRCs checked; one chunk of
    ~1 MiB in memory at a time) and checks: MCAP structure, the ``hahoi`` metadata record, the
    channels of every kind (topic, schema name and encoding, message encoding), no unexpected
    channels, message counts, strictly increasing log times per channel (publish time = log
    time), and on ``/hahoi/<kind>/frame`` frame_index = message number and log time =
    round(frame_index / fps * 1e9).

    Every message is parsed as strict JSON (no NaN/Infinity) and must be a JSON object; only a
    sample is validated against the JSON Schema file of its channel (compiled jsonschema
    validators): ``schema_sample`` messages per channel, evenly spaced, first and last included
    (None = all). Full validation costs ~5-11 ms per message of a 104-joint body (~25 ms per
    frame and kind, ~7.5 s per kind of a 300-frame file); with the default sample the check takes
    ~0.6 s per kind of such a file, mostly JSON parsing.

    expected_frames: messages each channel must hold; None = as many as ``/hahoi/<kind>/frame``.
    kinds: trajectory kinds that must be present; None = those of the ``hahoi`` metadata record
        (or of the channels found, when that record is missing, which is itself reported).
    display_name: how the file is named in the lines (default: ``path``).
    schema_sample: messages per channel validated against the schema; None = every message.

    Returns one line per problem, ``"<display_name>: <problem>"``, e.g.
    ``"trajectories/x.mcap: channel /hahoi/kinematic/frame: 299 messages, expected 300"``;
    [] for a good file.
    """
    name = display_name if display_name is not None else str(path)
    problems: list[str] = []
    try:
        _check(Path(path), expected_frames, None if kinds is None else list(kinds), schema_sample, problems)
    except Exception as e:  # noqa: BLE001 - the contract is to report, never raise
        problems.append(f"unexpected error while checking: {type(e).__name__}: {e}")
    return [f"{name}: {p}" for p in problems]


def _check(path: Path, expected_frames: int | None, kinds: list[str] | None, schema_sample: int | None,
           problems: list[str]) -> None:
    try:
        size = path.stat().st_size
    except OSError as e:
        problems.append(f"cannot read file: {e.strerror or e}")
        return
    if size == 0:
        problems.append("empty file (0 bytes), expected an MCAP file")
        return
    with open(path, "rb") as f:
        try:
            reader = make_reader(f, validate_crcs=True)
        except InvalidMagic:
            problems.append("not an MCAP file (no MCAP magic bytes at the start)")
            return
        except Exception as e:  # noqa: BLE001
            problems.append(f"not an MCAP file: {type(e).__name__}: {e}")
            return
        try:
            summary = reader.get_summary()
        except Exception as e:  # noqa: BLE001
            problems.append(
                f"truncated or corrupt MCAP file: no valid footer and summary at the end ({type(e).__name__}: {e})"
            )
            return
        if summary is None:
            problems.append("MCAP file has no summary section (written without an index); rewrite it")
            return

        meta = _check_metadata(reader, problems)
        channels = {c.topic: c for c in summary.channels.values()}
        if kinds is None:
            kinds = meta.get("kinds") or sorted(
                {m[1] for t in channels if (m := re.fullmatch(r"/hahoi/([^/]+)/frame", t))}
            )
            if not kinds:
                problems.append("no trajectory channels (/hahoi/<kind>/frame) found")
                return
        for k in kinds:
            if k not in TRAJECTORY_KINDS:
                problems.append(f"unknown trajectory kind {k!r}, expected one of {list(TRAJECTORY_KINDS)}")
        expected_topics = {topic: schema for k in kinds for topic, schema in channel_topics(k).items()}

        for topic in sorted(set(channels) - set(expected_topics)):
            problems.append(f"unexpected channel {topic}")
        to_validate: dict[int, str] = {}
        for topic, schema_name in expected_topics.items():
            channel = channels.get(topic)
            if channel is None:
                problems.append(f"missing channel {topic} ({schema_name})")
                continue
            schema = summary.schemas.get(channel.schema_id)
            ok = True
            if schema is None:
                problems.append(f"channel {topic}: no schema, expected {schema_name}")
                ok = False
            else:
                if schema.name != schema_name:
                    problems.append(f"channel {topic}: schema {schema.name!r}, expected {schema_name!r}")
                    ok = False
                if schema.encoding != "jsonschema":
                    problems.append(f"channel {topic}: schema encoding {schema.encoding!r}, expected 'jsonschema'")
            if channel.message_encoding != "json":
                problems.append(f"channel {topic}: message encoding {channel.message_encoding!r}, expected 'json'")
                ok = False
            if ok:
                to_validate[channel.id] = schema_name

        counts = _stream_messages(reader, summary, to_validate, meta.get("fps"), schema_sample, problems)
        if counts is None:
            return
        for k in kinds:
            want = expected_frames if expected_frames is not None else counts.get(f"/hahoi/{k}/frame")
            if want is None:
                continue
            for topic in channel_topics(k):
                if topic in channels and counts.get(topic, 0) != want:
                    problems.append(f"channel {topic}: {counts.get(topic, 0)} messages, expected {want}")


def _check_metadata(reader, problems: list[str]) -> dict:
    """Parsed ``hahoi`` metadata record (kinds as list, fps as float), {} when absent or broken."""
    try:
        records = [m for m in reader.iter_metadata() if m.name == METADATA_NAME]
    except Exception as e:  # noqa: BLE001
        problems.append(f"cannot read metadata records: {type(e).__name__}: {e}")
        return {}
    if not records:
        problems.append(f"missing metadata record {METADATA_NAME!r}")
        return {}
    if len(records) > 1:
        problems.append(f"{len(records)} metadata records {METADATA_NAME!r}, expected 1")
    data = dict(records[0].metadata)
    out: dict = {}
    missing = [k for k in ("sequence_id", "schema_version", "fps", "kinds") if k not in data]
    if missing:
        problems.append(f"metadata {METADATA_NAME!r}: missing keys {missing}")
    if "schema_version" in data:
        try:
            if parse_version(data["schema_version"])[0] != SCHEMA_MAJOR:
                problems.append(
                    f"metadata {METADATA_NAME!r}: schema_version {data['schema_version']} is not {SCHEMA_MAJOR}.x"
                )
        except ValueError as e:
            problems.append(f"metadata {METADATA_NAME!r}: {e}")
    if "fps" in data:
        try:
            fps = float(data["fps"])
            if not (fps > 0 and math.isfinite(fps)):
                raise ValueError
            out["fps"] = fps
        except ValueError:
            problems.append(f"metadata {METADATA_NAME!r}: fps {data['fps']!r} is not a positive number")
    if "kinds" in data:
        try:
            kinds = json.loads(data["kinds"])
            if not (isinstance(kinds, list) and kinds and all(isinstance(k, str) for k in kinds)):
                raise ValueError
            out["kinds"] = kinds
        except ValueError:
            problems.append(f"metadata {METADATA_NAME!r}: kinds {data['kinds']!r} is not a JSON list of kind names")
    return out


def _sample(n: int | None, k: int | None) -> set[int] | None:
    """Indices of k evenly spaced messages out of n, first and last included; None = all."""
    if k is None or n is None or n <= k:
        return None
    return set(np.linspace(0, n - 1, max(k, 2)).round().astype(int).tolist())


def _stream_messages(reader, summary, to_validate: dict[int, str], fps: float | None, schema_sample: int | None,
                     problems: list[str]):
    """Read every message once in file order: JSON parse, schema validation (of a sample), log-time
    order, and frame_index / log time agreement on the frame channels. Returns the message count by
    topic, or None when the data could not be read to the end."""
    stated = summary.statistics.channel_message_counts if summary.statistics is not None else {}
    samples = {cid: _sample(stated.get(cid), schema_sample) for cid in to_validate}
    counts: dict[str, int] = {}
    last_time: dict[str, int] = {}
    bad_json: dict[str, tuple[int, str]] = {}  # topic -> (count, first problem)
    invalid: dict[str, tuple[int, str]] = {}
    unordered: dict[str, tuple[int, str]] = {}
    frame_trouble: dict[str, tuple[int, str]] = {}

    def note(table, topic, text):
        n, first = table.get(topic, (0, text))
        table[topic] = (n + 1, first)

    n_read = 0
    try:
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            n_read += 1
            topic = channel.topic
            i = counts.get(topic, 0)
            counts[topic] = i + 1
            log_time = message.log_time
            if topic in last_time and log_time <= last_time[topic]:
                note(unordered, topic, f"message {i} has log time {log_time} ns <= {last_time[topic]} ns of the one before")
            last_time[topic] = log_time
            if message.publish_time != log_time:
                note(unordered, topic, f"message {i} has publish time {message.publish_time} ns != log time {log_time} ns")
            schema_name = to_validate.get(channel.id)
            if schema_name is None:
                continue
            try:
                doc = json.loads(message.data, parse_constant=_reject_constant)
                if not isinstance(doc, dict):
                    raise ValueError(f"a JSON {type(doc).__name__}, expected an object")
            except ValueError as e:
                note(bad_json, topic, f"message {i}: {e}")
                continue
            sample = samples[channel.id]
            if sample is None or i in sample:
                error = next(iter(_validator(schema_name).iter_errors(doc)), None)
                if error is not None:
                    where = "/".join(str(p) for p in error.absolute_path) or "(root)"
                    note(invalid, topic, f"message {i} at {where}: {error.message[:200]}")
                    continue
            if schema_name == FRAME_SCHEMA:
                if doc.get("frame_index") != i:
                    note(frame_trouble, topic, f"message {i} has frame_index {doc.get('frame_index')}")
                elif fps is not None and log_time != log_time_ns(i, fps):
                    note(frame_trouble, topic, f"message {i} has log time {log_time} ns, expected round({i} / {fps} * 1e9)")
    except Exception as e:  # noqa: BLE001
        problems.append(f"truncated or corrupt data after {n_read} messages: {type(e).__name__}: {e}")
        return None

    for table, what in ((bad_json, "not valid JSON"), (invalid, "violate the channel's JSON schema"),
                        (unordered, "out of time order"), (frame_trouble, "out of frame order")):
        for topic, (n, first) in sorted(table.items()):
            problems.append(f"channel {topic}: {n} message(s) {what}; first: {first}")
    if summary.statistics is not None:
        for channel_id, n in summary.statistics.channel_message_counts.items():
            channel = summary.channels.get(channel_id)
            found = counts.get(channel.topic, 0) if channel is not None else n
            if found != n:
                problems.append(f"channel {channel.topic}: summary says {n} messages, data holds {found}")
    return counts
