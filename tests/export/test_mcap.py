"""Round trips of hahoi_batch.export.mcap: write a small real sequence, read it back with the mcap
reader, and check the checker on good and broken files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from hahoi_batch.bodies.base import PosedBody, RestBody
from hahoi_batch.export import mcap as mcap_export
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.schema import SCHEMA_VERSION, json_errors
from hahoi_batch.structures import (
    BodyTrack,
    Camera,
    ObjectMesh,
    ObjectTrack,
    Sequence,
    Trajectory,
)

FPS = 30.0
T = 12


class ChainBody:
    """A 5-joint kinematic chain along +z: root -> spine -> chest -> arm.L -> hand.L."""

    name = "chain5"
    joint_names = ("root", "spine", "chest", "arm.L", "hand.L")
    parents = (-1, 0, 1, 2, 3)
    shape_labels = ("height",)
    contact_parts = ("hand.L", "torso")
    faces = np.zeros((0, 3), dtype=np.int32)
    offsets = np.array(
        [[0, 0, 0], [0, 0, 0.2], [0, 0, 0.2], [0.15, 0, 0.1], [0.25, 0, 0]], dtype=np.float64
    )

    def default_shape(self) -> np.ndarray:
        return np.ones(1, dtype=np.float32)

    def rest(self, shape: np.ndarray) -> RestBody:
        joints = np.cumsum(self.offsets * shape[0], axis=0)
        return RestBody(
            joints,
            joints.copy(),
            np.arange(5, dtype=np.int32)[:, None],
            np.ones((5, 1), np.float32),
        )

    def forward(self, shape, root_pos, joint_rot, with_vertices=False) -> PosedBody:
        T_, J = joint_rot.shape[:2]
        world_q = np.zeros((T_, J, 4))
        world_p = np.zeros((T_, J, 3))
        for j, p in enumerate(self.parents):
            if p < 0:
                world_q[:, j] = joint_rot[:, j]
                world_p[:, j] = root_pos
            else:
                world_q[:, j] = rot.multiply(world_q[:, p], joint_rot[:, j])
                world_p[:, j] = world_p[:, p] + rot.rotate(
                    world_q[:, p], self.offsets[j] * shape[0]
                )
        # 21 keypoints per hand: the left hand fans out of joint 4, the right hand mirrors it.
        fan = np.linspace(0.0, 0.1, 21)[:, None] * np.array([1.0, 0.0, 0.0])
        left = world_p[:, 4, None] + rot.rotate(world_q[:, 4, None], fan)
        right = left * np.array([-1.0, 1.0, 1.0])
        hands = np.stack([left, right], axis=1)
        return PosedBody(
            world_p.astype(np.float32), world_q.astype(np.float32), None, hands.astype(np.float32)
        )

    def part_of_vertex(self) -> np.ndarray:
        return self.part_of_joint()

    def part_of_joint(self) -> np.ndarray:
        return np.array([1, 1, 1, -1, 0])

    def fit_rig(self):
        raise NotImplementedError("a test body for the writers: not fitted to keypoints")


def box_mesh(size=0.3) -> ObjectMesh:
    corners = (
        np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float32)
        * size
        / 2
    )
    faces = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ],
        dtype=np.int32,
    )
    return ObjectMesh(corners, faces, scale=1.0, category="box")


def make_trajectory(kind: str, body: ChainBody, seed: int) -> Trajectory:
    rng = np.random.default_rng(seed)
    joint_rot = rot.normalize(rot.from_axis_angle(rng.normal(scale=0.3, size=(T, 5, 3)))).astype(
        np.float32
    )
    root_pos = (np.array([0.0, 0.0, 0.9]) + rng.normal(scale=0.05, size=(T, 3))).astype(np.float32)
    shape = body.default_shape()
    posed = body.forward(shape, root_pos, joint_rot)
    contacts = np.zeros((T, 2), dtype=bool)
    contacts[3:8, 0] = True  # hand.L
    contacts[5, 1] = True  # torso
    mode = np.zeros(T, dtype=np.int8)
    mode[4] = 1
    return Trajectory(
        kind=kind,
        frame_index=np.arange(T, dtype=np.int32),
        source_frame_index=np.arange(T, dtype=np.int32) * 2 + 1,
        source_time=(np.arange(T) * 2 + 1) / 60.0,
        body=BodyTrack(
            shape, root_pos, joint_rot[:, 0].copy(), joint_rot, posed.joints, posed.hand_pos
        ),
        object=ObjectTrack(
            pos=rng.normal(size=(T, 3)).astype(np.float32),
            quat=rot.normalize(rng.normal(size=(T, 4))).astype(np.float32),
            health=rng.uniform(size=T).astype(np.float32),
            mode=mode,
        ),
        camera=Camera(
            intrinsics=np.tile(np.array([900.0, 900.0, 640.0, 360.0], np.float32), (T, 1)),
            world_to_camera=np.tile(
                np.hstack([np.eye(3), [[0.1], [0.2], [3.0]]]).astype(np.float32), (T, 1, 1)
            ),
            width=1280,
            height=720,
        ),
        contacts=contacts,
    )


@pytest.fixture
def body() -> ChainBody:
    return ChainBody()


@pytest.fixture
def seq(body) -> Sequence:
    return Sequence(
        sequence_id="seq-0001",
        fps=FPS,
        source_uri="file:///corpus/seq-0001.mp4",
        source_sha256="0" * 64,
        body_model=body.name,
        mesh=box_mesh(),
        trajectories={
            "kinematic": make_trajectory("kinematic", body, 1),
            "physics": make_trajectory("physics", body, 2),
        },
    )


@pytest.fixture
def written(tmp_path, seq, body):
    path = tmp_path / "trajectories" / "seq-0001.mcap"
    mcap_export.write_trajectory(path, seq, body, body.contact_parts)
    return path


def read_all(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [
            (c.topic, s.name, m.log_time, m.publish_time, json.loads(m.data))
            for s, c, m in reader.iter_messages(log_time_order=False)
        ]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return summary, messages, metadata


def test_channels_schemas_and_metadata(written):
    summary, _, metadata = read_all(written)
    topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert set(topics) == {
        f"/{k}/{x}" for k in ("kinematic", "physics") for x in ("tf", "scene")
    } | {"/hahoi/kinematic/frame", "/hahoi/physics/frame"}
    schema_of = {
        "tf": "foxglove.FrameTransforms",
        "scene": "foxglove.SceneUpdate",
        "frame": "hahoi.FrameVectors",
    }
    for topic, schema in topics.items():
        assert schema.encoding == "jsonschema"
        expected = schema_of[topic.rsplit("/", 1)[1]]
        assert schema.name == expected
        assert json.loads(schema.data)["title"] == expected
    assert all(c.message_encoding == "json" for c in summary.channels.values())
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    meta = metadata["hahoi"]
    assert meta["sequence_id"] == "seq-0001"
    assert meta["schema_version"] == SCHEMA_VERSION
    assert float(meta["fps"]) == FPS
    assert json.loads(meta["kinds"]) == ["kinematic", "physics"]
    assert json.loads(meta["joint_names"]) == list(ChainBody.joint_names)
    assert json.loads(meta["contact_parts"]) == list(ChainBody.contact_parts)


def test_every_message_round_trips(written, seq, body):
    _, messages, _ = read_all(written)
    assert len(messages) == 2 * 3 * T
    times = [m[2] for m in messages]
    assert times == sorted(times)
    for kind, traj in seq.trajectories.items():
        posed = body.forward(traj.body.shape, traj.body.root_pos, traj.body.joint_rot)

        frames = [m for m in messages if m[0] == f"/hahoi/{kind}/frame"]
        assert len(frames) == T
        for t, (_, _, log_time, publish_time, doc) in enumerate(frames):
            assert log_time == publish_time == round(t / FPS * 1e9)
            assert json_errors("mcap/hahoi.FrameVectors", doc) == []
            assert (doc["sequence_id"], doc["kind"], doc["frame_index"]) == ("seq-0001", kind, t)
            assert doc["timestamp"] == t / FPS
            assert doc["source_frame_index"] == traj.source_frame_index[t]
            assert doc["source_time"] == traj.source_time[t]
            expected = {
                "root_pos": traj.body.root_pos[t],
                "root_quat": traj.body.root_quat[t],
                "joint_rot": traj.body.joint_rot[t],
                "joint_pos": traj.body.joint_pos[t],
                "hand_pos": traj.body.hand_pos[t].reshape(42, 3),
                "object_pos": traj.object.pos[t],
                "object_quat": traj.object.quat[t],
                "tracker_health": traj.object.health[t],
                "camera_intrinsics": traj.camera.intrinsics[t],
                "world_to_camera": traj.camera.world_to_camera[t].reshape(12),
            }
            for key, value in expected.items():
                np.testing.assert_allclose(
                    np.asarray(doc[key]), value, atol=1e-6, rtol=0, err_msg=key
                )
            assert doc["contact"] == traj.contacts[t].tolist()
            assert doc["tracker_mode"] == ("degraded" if t == 4 else "healthy")

        tfs = [m for m in messages if m[0] == f"/{kind}/tf"]
        assert len(tfs) == T
        for t, (_, _, log_time, _, doc) in enumerate(tfs):
            assert json_errors("mcap/foxglove.FrameTransforms", doc) == []
            transforms = doc["transforms"]
            assert len(transforms) == 1 + len(body.joint_names)
            children = [f"{kind}/object"] + [f"{kind}/{n}" for n in body.joint_names]
            assert [x["child_frame_id"] for x in transforms] == children
            assert {x["parent_frame_id"] for x in transforms} == {"world"}
            assert all(
                x["timestamp"] == {"sec": log_time // 10**9, "nsec": log_time % 10**9}
                for x in transforms
            )
            pos = np.array([[x["translation"][a] for a in "xyz"] for x in transforms])
            quat = np.array([[x["rotation"][a] for a in "xyzw"] for x in transforms])
            np.testing.assert_allclose(pos[0], traj.object.pos[t], atol=1e-6)
            np.testing.assert_allclose(quat[0], traj.object.quat[t], atol=1e-6)
            np.testing.assert_allclose(pos[1:], posed.joints[t], atol=1e-6)
            np.testing.assert_allclose(quat[1:], posed.joint_world_quat[t], atol=1e-6)

        scenes = [m for m in messages if m[0] == f"/{kind}/scene"]
        assert len(scenes) == T
        for t, (_, _, _, _, doc) in enumerate(scenes):
            assert json_errors("mcap/foxglove.SceneUpdate", doc) == []
            entities = {e["id"]: e for e in doc["entities"]}
            expected_ids = {f"{kind}/skeleton", f"{kind}/contacts"} | (
                {f"{kind}/object/mesh"} if t == 0 else set()
            )
            assert set(entities) == expected_ids
            skeleton = entities[f"{kind}/skeleton"]["lines"][0]
            assert skeleton["type"] == 2 and len(skeleton["points"]) == 2 * (
                len(body.joint_names) - 1
            )
            # Contact spheres: hand.L -> joint 4 + 21 left-hand keypoints; torso -> joints 0, 1, 2.
            spheres = entities[f"{kind}/contacts"]["spheres"]
            expected_points = []
            if traj.contacts[t, 0]:
                expected_points += [posed.joints[t, 4], *traj.body.hand_pos[t, 0]]
            if traj.contacts[t, 1]:
                expected_points += list(posed.joints[t, :3])
            assert len(spheres) == len(expected_points)
            if spheres:
                got = np.array([[s["pose"]["position"][a] for a in "xyz"] for s in spheres])
                np.testing.assert_allclose(
                    np.sort(got, axis=0), np.sort(np.array(expected_points), axis=0), atol=1e-6
                )
        mesh = {e["id"]: e for e in scenes[0][4]["entities"]}[f"{kind}/object/mesh"]
        assert mesh["frame_id"] == f"{kind}/object" and mesh["frame_locked"] is True
        tri = mesh["triangles"][0]
        assert len(tri["indices"]) // 3 == len(seq.mesh.faces) == 12
        assert len(tri["points"]) == len(seq.mesh.vertices)
        assert tri["indices"] == seq.mesh.faces.reshape(-1).tolist()


def test_check_accepts_a_good_file(written):
    assert mcap_export.check_trajectory(written, expected_frames=T) == []
    assert mcap_export.check_trajectory(written) == []
    assert (
        mcap_export.check_trajectory(written, expected_frames=T, kinds=["kinematic", "physics"])
        == []
    )


def test_check_reports_frame_count(written):
    lines = mcap_export.check_trajectory(
        written, expected_frames=T + 1, display_name="trajectories/x.mcap"
    )
    assert len(lines) == 6
    assert (
        f"trajectories/x.mcap: channel /hahoi/kinematic/frame: {T} messages, expected {T + 1}"
        in lines
    )


def test_check_reports_missing_kind(tmp_path, seq, body):
    path = tmp_path / "k.mcap"
    seq.trajectories.pop("physics")
    mcap_export.write_trajectory(path, seq, body, body.contact_parts)
    assert mcap_export.check_trajectory(path, expected_frames=T) == []
    lines = mcap_export.check_trajectory(
        path, kinds=["kinematic", "physics"], display_name="k.mcap"
    )
    assert "k.mcap: missing channel /hahoi/physics/frame (hahoi.FrameVectors)" in lines
    assert len(lines) == 3


def test_check_truncated_file(tmp_path, written):
    data = written.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    lines = mcap_export.check_trajectory(cut, display_name="trajectories/cut.mcap")
    assert len(lines) == 1
    assert lines[0].startswith("trajectories/cut.mcap: truncated or corrupt MCAP file")


def test_check_zero_byte_and_text_and_absent_files(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    assert mcap_export.check_trajectory(empty, display_name="e.mcap") == [
        "e.mcap: empty file (0 bytes), expected an MCAP file"
    ]
    text = tmp_path / "text.mcap"
    text.write_text("this is not an MCAP file\n" * 10)
    assert mcap_export.check_trajectory(text, display_name="t.mcap") == [
        "t.mcap: not an MCAP file (no MCAP magic bytes at the start)"
    ]
    lines = mcap_export.check_trajectory(tmp_path / "absent.mcap", display_name="a.mcap")
    assert len(lines) == 1 and lines[0].startswith("a.mcap: cannot read file")


def rewrite(src, dst, drop_topic=None, edit=None):
    """Copy an MCAP file record by record, leaving out one channel or editing messages:
    ``edit(topic, n, data, log_time)`` of the n-th message of a topic returns the new
    ``(data, log_time)``, or None to drop the message."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
        messages = list(reader.iter_messages(log_time_order=False))
    with open(dst, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start()
        schema_ids = {
            sid: writer.register_schema(s.name, s.encoding, s.data)
            for sid, s in summary.schemas.items()
        }
        channel_ids = {
            cid: writer.register_channel(
                c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata
            )
            for cid, c in summary.channels.items()
            if c.topic != drop_topic
        }
        for m in metadata:
            writer.add_metadata(m.name, m.metadata)
        seen: dict[str, int] = {}
        for _, channel, message in messages:
            if channel.topic == drop_topic:
                continue
            n = seen[channel.topic] = seen.get(channel.topic, -1) + 1
            data, log_time = message.data, message.log_time
            if edit is not None:
                edited = edit(channel.topic, n, data, log_time)
                if edited is None:
                    continue
                data, log_time = edited
            writer.add_message(channel_ids[channel.id], log_time, data, log_time)
        writer.finish()


def test_check_file_missing_a_channel(tmp_path, written):
    broken = tmp_path / "missing.mcap"
    rewrite(written, broken, drop_topic="/physics/tf")
    assert mcap_export.check_trajectory(broken, expected_frames=T, display_name="m.mcap") == [
        "m.mcap: missing channel /physics/tf (foxglove.FrameTransforms)"
    ]


def test_check_schema_violation_and_count(tmp_path, written):
    def edit(topic, n, data, log_time):
        if topic == "/hahoi/kinematic/frame":
            doc = json.loads(data)
            if n == 3:
                doc["root_pos"] = doc["root_pos"][:2]
            if n == T - 1:
                return None  # drop the last frame
            return json.dumps(doc).encode(), log_time
        return data, log_time

    broken = tmp_path / "bad.mcap"
    rewrite(written, broken, edit=edit)
    lines = mcap_export.check_trajectory(broken, expected_frames=T, display_name="b.mcap")
    assert len(lines) == 2, lines
    assert lines[0].startswith(
        "b.mcap: channel /hahoi/kinematic/frame: 1 message(s) violate the channel's JSON schema; first: message 3 at root_pos"
    )
    assert lines[1] == f"b.mcap: channel /hahoi/kinematic/frame: {T - 1} messages, expected {T}"


def test_check_non_json_and_unordered(tmp_path, written):
    def edit(topic, n, data, log_time):
        if topic == "/kinematic/scene" and n >= 6:
            return b'{"deletions": [], "entities": NaN}', log_time
        if topic == "/physics/tf" and n == 4:
            return data, round(2 / FPS * 1e9)  # goes back in time to frame 2
        return data, log_time

    broken = tmp_path / "nan.mcap"
    rewrite(written, broken, edit=edit)
    lines = mcap_export.check_trajectory(broken, display_name="n.mcap")
    assert lines == [
        f"n.mcap: channel /kinematic/scene: {T - 6} message(s) not valid JSON; first: message 6: non-standard JSON constant NaN",
        f"n.mcap: channel /physics/tf: 1 message(s) out of time order; first: message 4 has log time {round(2 / FPS * 1e9)} ns"
        f" <= {round(3 / FPS * 1e9)} ns of the one before",
    ]


def test_writer_refuses_bad_input(tmp_path, seq, body):
    seq.trajectories["kinematic"].object.pos[2, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite values in object_pos"):
        mcap_export.write_trajectory(tmp_path / "x.mcap", seq, body, body.contact_parts)
    with pytest.raises(ValueError, match="contacts has shape"):
        mcap_export.write_trajectory(tmp_path / "x.mcap", seq, body, ("hand.L",))
    assert not list(tmp_path.iterdir())  # nothing left behind, not even a temporary file


def test_hand_side():
    names = ("hand.L", "hand.R", "left_hand", "RightHand", "l_hand", "head", "handle")
    assert [mcap_export._hand_side(n) for n in names] == [0, 1, 0, 1, 0, None, None]


def test_check_validates_a_sample_of_messages(tmp_path, written):
    def edit(topic, n, data, log_time):
        if topic == "/physics/tf" and n in (5, T - 1):
            doc = json.loads(data)
            del doc["transforms"][2]["rotation"]["w"]
            return json.dumps(doc).encode(), log_time
        return data, log_time

    broken = tmp_path / "sampled.mcap"
    rewrite(written, broken, edit=edit)
    every = mcap_export.check_trajectory(broken, display_name="s.mcap", schema_sample=None)
    assert every == [
        "s.mcap: channel /physics/tf: 2 message(s) violate the channel's JSON schema; "
        "first: message 5 at transforms/2/rotation: 'w' is a required property"
    ]
    # First, middle and last message of each channel: message 5 is skipped, the last one is not.
    sampled = mcap_export.check_trajectory(broken, display_name="s.mcap", schema_sample=3)
    assert sampled == [
        "s.mcap: channel /physics/tf: 1 message(s) violate the channel's JSON schema; "
        f"first: message {T - 1} at transforms/2/rotation: 'w' is a required property"
    ]
