"""contact.posing against the body model's own forward kinematics."""

import numpy as np
import pytest
import torch

from hahoi_batch.contact.posing import BodyPosing, with_local_rotations
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.structures import BodyTrack


@pytest.fixture(scope="module")
def posed_track():
    from hahoi_batch.bodies import load_body

    body = load_body("anny")
    T, J = 6, len(body.joint_names)
    rng = np.random.default_rng(0)
    q = rot.normalize(rot.identity(T, J) + 0.05 * rng.standard_normal((T, J, 4))).astype(np.float32)
    shape = body.default_shape()
    root = np.tile(np.array([[0.0, 0.0, 1.0]], np.float32), (T, 1))
    p = body.forward(shape, root, q, with_vertices=True)
    track = BodyTrack(shape=shape, root_pos=root, root_quat=q[:, 0], joint_rot=q, joint_pos=p.joints, hand_pos=p.hand_pos)
    rig = body.fit_rig()
    free = np.concatenate([rig.forearms, rig.hand_joints[:, 0], rig.fingers[:8]])
    hands = np.flatnonzero(np.isin(body.part_of_vertex(), [body.contact_parts.index(n) for n in ("left_hand", "right_hand", "left_forearm")]))
    return body, track, free, hands[::7], p


def test_no_turn_gives_the_body_models_vertices_and_joints(posed_track):
    body, track, free, verts, p = posed_track
    posing = BodyPosing(body, track, free, verts)
    v, j = posing.forward(posing.rotations(torch.zeros(track.num_frames, len(free), 3)))
    np.testing.assert_allclose(v.numpy(), p.vertices[:, verts], atol=2e-6)
    np.testing.assert_allclose(j.numpy(), p.joints, atol=2e-6)


def test_turns_match_forward_kinematics_and_skinning(posed_track):
    body, track, free, verts, _ = posed_track
    posing = BodyPosing(body, track, free, verts)
    turn = 0.3 * np.random.default_rng(1).standard_normal((track.num_frames, len(free), 3)).astype(np.float32)
    v, j = posing.forward(posing.rotations(torch.as_tensor(turn)))
    q = track.joint_rot.astype(np.float64).copy()
    q[:, free] = rot.multiply(q[:, free], rot.from_axis_angle(turn.astype(np.float64)))
    ref = body.forward(track.shape, track.root_pos, q.astype(np.float32), with_vertices=True)
    np.testing.assert_allclose(j.numpy(), ref.joints, atol=1e-5)  # joints exact
    err = np.linalg.norm(v.numpy() - ref.vertices[:, verts], axis=-1)
    assert np.median(err) < 1e-4 and err.max() < 0.01  # the blend of 4 influences vs the model's skinning
    new = with_local_rotations(track, body, free, posing.rotations(torch.as_tensor(turn)).numpy())
    np.testing.assert_allclose(new.joint_pos, ref.joints, atol=1e-5)


def test_gradients_reach_the_turns(posed_track):
    body, track, free, verts, _ = posed_track
    posing = BodyPosing(body, track, free, verts)
    turn = torch.zeros(track.num_frames, len(free), 3, requires_grad=True)
    v, _ = posing.forward(posing.rotations(turn))
    v[..., 2].sum().backward()
    assert torch.isfinite(turn.grad).all() and turn.grad.abs().sum() > 0
