"""Motion-imitation exporters: ProtoMotions ``.motion`` and Isaac Lab AMP ``.npz``.

Uses a tiny but real body model written here (a 5-joint chain with forward kinematics from
``hahoi_batch.geometry.rotations``), so these tests do not depend on Anny or SMPL-X.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hahoi_batch.bodies.base import BodyModel, PosedBody, RestBody
from hahoi_batch.export.formats import FORMATS, export_sequence, isaaclab_amp, protomotions
from hahoi_batch.geometry import rotations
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
S = np.sqrt(0.5)


class ChainBody:
    """pelvis -> spine -> chest -> arm -> hand, each 0.2 m above/along its parent in the rest
    pose; shape = one uniform length scale."""

    name = "test-chain"
    joint_names = ("pelvis", "spine", "chest", "arm", "hand")
    parents = (-1, 0, 1, 2, 3)
    shape_labels = ("scale",)
    contact_parts = ("torso", "hand")
    faces = np.zeros((0, 3), dtype=np.int32)
    offsets = np.array([[0, 0, 0], [0, 0, 0.2], [0, 0, 0.2], [0.2, 0, 0], [0.2, 0, 0]], float)

    def default_shape(self) -> np.ndarray:
        return np.ones(1, dtype=np.float32)

    def rest(self, shape: np.ndarray) -> RestBody:
        joints = np.cumsum(self.offsets * float(shape[0]), axis=0)
        return RestBody(
            joints=joints,
            vertices=joints.copy(),
            skin_indices=np.arange(5, dtype=np.int32)[:, None],
            skin_weights=np.ones((5, 1), dtype=np.float32),
        )

    def forward(self, shape, root_pos, joint_rot, with_vertices=False) -> PosedBody:
        n = root_pos.shape[0]
        pos = np.zeros((n, 5, 3))
        quat = np.zeros((n, 5, 4))
        pos[:, 0], quat[:, 0] = root_pos, joint_rot[:, 0]
        for j in range(1, 5):
            p = self.parents[j]
            quat[:, j] = rotations.multiply(quat[:, p], joint_rot[:, j])
            pos[:, j] = pos[:, p] + rotations.rotate(quat[:, p], self.offsets[j] * shape[0])
        return PosedBody(
            joints=pos,
            joint_world_quat=quat,
            vertices=pos.copy() if with_vertices else None,
            hand_pos=np.zeros((n, 2, 21, 3)),
        )

    def part_of_vertex(self) -> np.ndarray:
        return self.part_of_joint()

    def part_of_joint(self) -> np.ndarray:
        return np.array([0, 0, 0, -1, 1])  # the arm belongs to no contact part

    def fit_rig(self):
        raise NotImplementedError("a test body for the writers: not fitted to keypoints")


ROOT_VEL = np.array([0.5, -0.25, 0.1])  # m/s, constant
ARM_RATE = 1.5  # rad/s about the arm's local y axis
CHEST_AA = np.array([0.3, 0.0, 0.0])  # fixed chest rotation, axis-angle [rad]


def make_sequence(body: BodyModel) -> Sequence:
    """Root translating at ROOT_VEL and turned 90 deg about z, chest bent by CHEST_AA, arm
    spinning at ARM_RATE about local y; hand in contact on frames 4..7; object moving along x."""
    t = np.arange(T) / FPS
    root_pos = np.array([1.0, 2.0, 0.9]) + t[:, None] * ROOT_VEL
    joint_rot = rotations.identity(T, 5)
    joint_rot[:, 0] = rotations.from_axis_angle(np.array([0, 0, np.pi / 2]))
    joint_rot[:, 2] = rotations.from_axis_angle(CHEST_AA)
    joint_rot[:, 3] = rotations.from_axis_angle(np.outer(ARM_RATE * t, [0, 1, 0]))
    shape = body.default_shape()
    posed = body.forward(shape, root_pos, joint_rot)
    contacts = np.zeros((T, 2), dtype=bool)
    contacts[4:8, 1] = True
    obj_quat = np.tile(rotations.from_axis_angle(np.array([0.0, 0.0, np.pi / 2])), (T, 1))
    traj = Trajectory(
        kind="kinematic",
        frame_index=np.arange(T, dtype=np.int32),
        source_frame_index=np.arange(T, dtype=np.int32),
        source_time=t,
        body=BodyTrack(
            shape=shape,
            root_pos=root_pos.astype(np.float32),
            root_quat=joint_rot[:, 0].astype(np.float32),
            joint_rot=joint_rot.astype(np.float32),
            joint_pos=posed.joints.astype(np.float32),
            hand_pos=np.zeros((T, 2, 21, 3), dtype=np.float32),
        ),
        object=ObjectTrack(
            pos=(np.array([1.5, 2.0, 0.8]) + t[:, None] * [0.2, 0, 0]).astype(np.float32),
            quat=obj_quat.astype(np.float32),
            health=np.ones(T, dtype=np.float32),
            mode=np.zeros(T, dtype=np.int8),
        ),
        camera=Camera(
            intrinsics=np.tile([500.0, 500.0, 320.0, 240.0], (T, 1)),
            world_to_camera=np.tile(np.eye(3, 4), (T, 1, 1)),
            width=640,
            height=480,
        ),
        contacts=contacts,
    )
    return Sequence(
        sequence_id="seq-0001",
        fps=FPS,
        source_uri="file:///videos/seq-0001.mp4",
        source_sha256="0" * 64,
        body_model=body.name,
        mesh=ObjectMesh(
            vertices=np.zeros((4, 3), np.float32), faces=np.array([[0, 1, 2]], np.int32)
        ),
        trajectories={"kinematic": traj},
    )


@pytest.fixture
def body() -> ChainBody:
    b = ChainBody()
    assert isinstance(b, BodyModel)
    return b


@pytest.fixture
def seq(body) -> Sequence:
    return make_sequence(body)


@pytest.fixture
def pm(tmp_path, seq, body) -> dict:
    path = protomotions.export(seq, body, tmp_path / "a.motion")
    return torch.load(path, weights_only=True)


@pytest.fixture
def il(tmp_path, seq, body):
    path = isaaclab_amp.export(seq, body, tmp_path / "a.npz")
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


# -- file structure ----------------------------------------------------------------------------


def test_protomotions_keys_shapes_dtypes(pm):
    assert set(pm) == set(protomotions.KEYS)
    assert pm["fps"] == FPS
    shapes = {
        "rigid_body_pos": (T, 5, 3),
        "rigid_body_rot": (T, 5, 4),
        "rigid_body_vel": (T, 5, 3),
        "rigid_body_ang_vel": (T, 5, 3),
        "dof_pos": (T, 12),
        "dof_vel": (T, 12),
        "local_rigid_body_rot": (T, 5, 4),
        "rigid_body_contacts": (T, 5),
        "object_pos": (T, 3),
        "object_rot": (T, 4),
    }
    for key, shape in shapes.items():
        assert isinstance(pm[key], torch.Tensor), key
        assert tuple(pm[key].shape) == shape, key
        want = torch.bool if key == "rigid_body_contacts" else torch.float32
        assert pm[key].dtype == want, key


def test_isaaclab_keys_shapes_dtypes(il):
    assert set(il) == set(isaaclab_amp.KEYS)
    # what MotionLoader does with them
    assert 1.0 / il["fps"] == pytest.approx(1 / FPS)
    dof_names = [f"{j}_{a}" for j in ChainBody.joint_names[1:] for a in "xyz"]
    assert il["dof_names"].tolist() == dof_names
    assert il["body_names"].tolist() == list(ChainBody.joint_names)
    assert str(il["quat_order"]) == "wxyz"
    shapes = {
        "dof_positions": (T, 12),
        "dof_velocities": (T, 12),
        "body_positions": (T, 5, 3),
        "body_rotations": (T, 5, 4),
        "body_linear_velocities": (T, 5, 3),
        "body_angular_velocities": (T, 5, 3),
        "body_contacts": (T, 5),
        "object_positions": (T, 3),
        "object_rotations": (T, 4),
    }
    for key, shape in shapes.items():
        assert il[key].shape == shape, key
        want = np.bool_ if key == "body_contacts" else np.float32
        assert il[key].dtype == want, key


# -- quaternion order --------------------------------------------------------------------------


def test_quaternion_order(pm, il, tmp_path, seq, body):
    z90_xyzw = np.tile([0.0, 0.0, S, S], (T, 1))  # 90 deg about z
    z90_wxyz = np.tile([S, 0.0, 0.0, S], (T, 1))
    np.testing.assert_allclose(pm["rigid_body_rot"][:, 0].numpy(), z90_xyzw, atol=1e-6)
    np.testing.assert_allclose(il["body_rotations"][:, 0], z90_wxyz, atol=1e-6)
    np.testing.assert_allclose(pm["object_rot"].numpy(), z90_xyzw, atol=1e-6)
    np.testing.assert_allclose(il["object_rotations"], z90_wxyz, atol=1e-6)
    # Isaac Lab 3.x order on request
    path = isaaclab_amp.export(seq, body, tmp_path / "b.npz", quat_order="xyzw")
    with np.load(path, allow_pickle=False) as data:
        np.testing.assert_allclose(data["body_rotations"][:, 0], z90_xyzw, atol=1e-6)
        assert str(data["quat_order"]) == "xyzw"
    with pytest.raises(ValueError, match="quat_order"):
        isaaclab_amp.export(seq, body, tmp_path / "c.npz", quat_order="zyxw")


def test_body_positions_are_forward_kinematics(pm, il, seq, body):
    track = seq.trajectories["kinematic"].body
    posed = body.forward(track.shape, track.root_pos, track.joint_rot)
    np.testing.assert_allclose(pm["rigid_body_pos"].numpy(), posed.joints, atol=1e-6)
    np.testing.assert_allclose(il["body_positions"], posed.joints, atol=1e-6)
    # root turned 90 deg about z: the spine->chest offset stays vertical, the chest->arm offset
    # (+x in the rest pose) is bent by the chest's 0.3 rad about x (no effect on +x), turned to +y
    arm_from_chest = posed.joints[0, 3] - posed.joints[0, 2]
    np.testing.assert_allclose(arm_from_chest, [0.0, 0.2, 0.0], atol=1e-6)


# -- velocities --------------------------------------------------------------------------------


def test_constant_translation_velocity(pm, il):
    # pelvis, spine and chest only translate (the arm and hand also swing)
    for lin in (pm["rigid_body_vel"].numpy(), il["body_linear_velocities"]):
        np.testing.assert_allclose(lin[:, :3], np.broadcast_to(ROOT_VEL, (T, 3, 3)), atol=1e-5)
    for ang in (pm["rigid_body_ang_vel"].numpy(), il["body_angular_velocities"]):
        np.testing.assert_allclose(ang[:, :3], 0.0, atol=1e-5)


def test_angular_velocity_of_spinning_joint(pm, il):
    # arm spins about its local y; its parent frame (chest) is z90 * x(0.3): world axis =
    # Rz(90) Rx(0.3) y = Rz(90) (0, cos .3, sin .3) = (-cos .3, 0, sin .3)
    world_axis = np.array([-np.cos(0.3), 0.0, np.sin(0.3)])
    for ang in (pm["rigid_body_ang_vel"].numpy(), il["body_angular_velocities"]):
        np.testing.assert_allclose(ang[:, 3], np.tile(ARM_RATE * world_axis, (T, 1)), atol=1e-4)
        np.testing.assert_allclose(ang[:, 4], ang[:, 3], atol=1e-4)  # hand rides on the arm


def test_dof_positions_and_velocities(pm, il):
    t = np.arange(T) / FPS
    arm = slice(6, 9)  # dofs of joint 3 (joint j>0 owns columns 3(j-1) .. 3j)
    chest = slice(3, 6)
    for dof_pos in (pm["dof_pos"].numpy(), il["dof_positions"]):
        np.testing.assert_allclose(dof_pos[:, chest], np.tile(CHEST_AA, (T, 1)), atol=1e-6)
        np.testing.assert_allclose(dof_pos[:, arm], np.outer(ARM_RATE * t, [0, 1, 0]), atol=1e-6)
        np.testing.assert_allclose(dof_pos[:, 0:3], 0.0, atol=1e-7)
    for dof_vel in (pm["dof_vel"].numpy(), il["dof_velocities"]):
        np.testing.assert_allclose(dof_vel[:, arm], np.tile([0, ARM_RATE, 0], (T, 1)), atol=1e-4)
        np.testing.assert_allclose(dof_vel[:, chest], 0.0, atol=1e-5)


def test_local_rotations(pm, seq):
    want = rotations.normalize(seq.trajectories["kinematic"].body.joint_rot)
    np.testing.assert_allclose(pm["local_rigid_body_rot"].numpy(), want, atol=1e-6)


# -- contacts and object -----------------------------------------------------------------------


def test_contacts_mapped_to_bodies(pm, il):
    want = np.zeros((T, 5), dtype=bool)
    want[4:8, 4] = True  # part "hand" -> joint "hand"; arm has no part; torso never in contact
    np.testing.assert_array_equal(pm["rigid_body_contacts"].numpy(), want)
    np.testing.assert_array_equal(il["body_contacts"], want)


def test_object_trajectory(pm, il, seq):
    want = seq.trajectories["kinematic"].object.pos
    np.testing.assert_allclose(pm["object_pos"].numpy(), want, atol=1e-6)
    np.testing.assert_allclose(il["object_positions"], want, atol=1e-6)


# -- registry ----------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_export_sequence_names_and_atomicity(tmp_path, seq, body, fmt):
    path = export_sequence(seq, body, fmt, tmp_path / "out")
    assert path == tmp_path / "out" / f"seq-0001.kinematic{FORMATS[fmt][1]}"
    assert path.is_file()
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary left behind


def test_export_sequence_errors(tmp_path, seq, body):
    with pytest.raises(ValueError, match="unknown export format"):
        export_sequence(seq, body, "bvh", tmp_path)
    with pytest.raises(KeyError, match="physics"):
        export_sequence(seq, body, "protomotions", tmp_path, kind="physics")
    assert list(tmp_path.iterdir()) == []
