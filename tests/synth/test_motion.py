"""Synthetic kinematic source: spec validation, determinism, and the physical plausibility of
every motion x object (feet on the floor, objects on or above it, hands on held objects, seat
contact, little interpenetration, camera framing)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

from hahoi_batch.bodies.anny import AnnyBody
from hahoi_batch.geometry import rotations as rot
from hahoi_batch.structures import TRACKER_MODES, Sequence
from hahoi_batch.synth.motion import (
    CART_MOTIONS,
    MOTIONS,
    OBJECTS,
    SynthSpec,
    generate,
    ground_truth_vertices,
)

HELD = [o for o in OBJECTS if o != "cart"]  # objects that are also lifted, carried and sat on
# every motion with every object, but a cart, which is only pushed or pulled (last: the older
# combinations keep their place in the lists below)
COMBOS = list(itertools.product(MOTIONS, HELD)) + [(m, "cart") for m in CART_MOTIONS]


@pytest.fixture(scope="module")
def body() -> AnnyBody:
    return AnnyBody.load()


@pytest.fixture(scope="module")
def generated(body) -> dict:
    """(motion, object) -> (sequence, body vertices (T, V, 3), object vertices (T, O, 3))."""
    out = {}
    for motion, obj in COMBOS:
        seq = generate(SynthSpec(seed=7, motion=motion, object=obj), body)
        out[motion, obj] = (seq, *ground_truth_vertices(seq, body))
    return out


def _part(body, name):
    return body.contact_parts.index(name)


def _hull_depth(seq: Sequence, points_local: np.ndarray) -> np.ndarray:
    """Penetration depth [m] of object-frame points (N, 3) into the object's convex parts."""
    depth = np.zeros(len(points_local))
    for v, f in seq.mesh.hulls:
        hull = trimesh.Trimesh(v, f)
        signed = points_local @ hull.face_normals.T - np.sum(
            hull.face_normals * hull.triangles[:, 0], axis=1
        )
        inside = np.all(signed < 0, axis=1)
        depth = np.maximum(depth, np.where(inside, -signed.max(axis=1), 0.0))
    return depth


def _deepest(seq: Sequence, body_vertices: np.ndarray, columns=slice(None, None, 5)) -> float:
    """Deepest penetration [m] of the body vertices (T, V, 3) (``columns`` of them) into the
    object over every third frame of the kinematic trajectory."""
    tr = seq.trajectories["kinematic"]
    worst = 0.0
    for f in range(0, tr.num_frames, 3):
        local = rot.rotate(rot.conjugate(tr.object.quat[f]), body_vertices[f, columns] - tr.object.pos[f])
        worst = max(worst, float(_hull_depth(seq, local).max()))
    return worst


# --- spec --------------------------------------------------------------------------------------


def test_spec_from_dict_defaults_and_validation():
    spec = SynthSpec.from_dict({"seed": 3, "motion": "lift", "object": "box"})
    assert (spec.frames, spec.fps, spec.width, spec.height) == (90, 30.0, 640, 480)
    assert spec.sequence_id == "synth-lift-box-000003"
    with pytest.raises(ValueError, match="motion"):
        SynthSpec.from_dict({"seed": 3, "motion": "dance", "object": "box"})
    with pytest.raises(ValueError, match="Additional properties"):
        SynthSpec.from_dict({"seed": 3, "motion": "lift", "object": "box", "colour": "red"})
    with pytest.raises(ValueError, match="seed"):
        SynthSpec.from_dict({"motion": "lift", "object": "box"})
    with pytest.raises(ValueError):
        SynthSpec(seed=-1, motion="lift", object="box")
    with pytest.raises(ValueError):
        SynthSpec(seed=1, motion="lift", object="box", frames=1)
    assert SynthSpec.from_dict({"seed": 3, "motion": "pull", "object": "cart"}).object == "cart"
    for motion in ("lift", "carry", "sit"):
        with pytest.raises(ValueError, match="a cart supports push and pull"):
            SynthSpec.from_dict({"seed": 3, "motion": motion, "object": "cart"})
        with pytest.raises(ValueError, match="a cart supports push and pull"):
            SynthSpec(seed=3, motion=motion, object="cart")


# --- structure and determinism -----------------------------------------------------------------


@pytest.mark.parametrize("motion,obj", COMBOS)
def test_sequence_structure(generated, body, motion, obj):
    seq, bv, ov = generated[motion, obj]
    T, J = 90, len(body.joint_names)
    assert seq.sequence_id == f"synth-{motion}-{obj}-000007"
    assert seq.fps == 30.0 and seq.body_model == "anny"
    assert seq.source_uri == "" and seq.source_sha256 == ""
    assert list(seq.trajectories) == ["kinematic"]
    tr = seq.trajectories["kinematic"]
    assert tr.kind == "kinematic" and tr.num_frames == T
    assert np.array_equal(tr.frame_index, np.arange(T)) and tr.frame_index.dtype == np.int32
    assert np.array_equal(tr.source_frame_index, tr.frame_index)
    assert np.allclose(tr.source_time, np.arange(T) / 30.0) and tr.source_time.dtype == np.float64
    b = tr.body
    assert b.shape.shape == (len(body.shape_labels),) and b.shape.dtype == np.float32
    assert b.root_pos.shape == (T, 3) and b.root_quat.shape == (T, 4)
    assert b.joint_rot.shape == (T, J, 4) and b.joint_pos.shape == (T, J, 3)
    assert b.hand_pos.shape == (T, 2, 21, 3)
    for a in (b.root_pos, b.root_quat, b.joint_rot, b.joint_pos, b.hand_pos):
        assert a.dtype == np.float32 and np.isfinite(a).all()
    assert np.array_equal(b.root_quat, b.joint_rot[:, 0])
    o = tr.object
    assert o.pos.shape == (T, 3) and o.quat.shape == (T, 4)
    assert np.all(o.health == 1.0) and o.mode.dtype == np.int8
    assert np.all(o.mode == TRACKER_MODES.index("ground_truth"))
    assert tr.contacts.shape == (T, len(body.contact_parts)) and tr.contacts.dtype == bool
    cam = tr.camera
    assert cam.intrinsics.shape == (T, 4) and cam.world_to_camera.shape == (T, 3, 4)
    assert (cam.width, cam.height) == (640, 480)
    assert seq.mesh.category == obj and seq.mesh.vertices.dtype == np.float32
    assert seq.mesh.faces.dtype == np.int32 and seq.mesh.hulls
    assert bv.shape[:2] == (T, body.rest(b.shape).vertices.shape[0]) and ov.shape[0] == T


@pytest.mark.parametrize("motion,obj", COMBOS)
def test_unit_quaternions_and_consistent_kinematics(generated, body, motion, obj):
    seq, _, _ = generated[motion, obj]
    tr = seq.trajectories["kinematic"]
    assert np.allclose(np.linalg.norm(tr.body.joint_rot, axis=-1), 1.0, atol=1e-5)
    assert np.allclose(np.linalg.norm(tr.object.quat, axis=-1), 1.0, atol=1e-5)
    posed = body.forward(tr.body.shape, tr.body.root_pos, tr.body.joint_rot)
    assert np.abs(posed.joints - tr.body.joint_pos).max() < 1e-5
    assert np.abs(posed.hand_pos - tr.body.hand_pos).max() < 1e-5
    assert np.allclose(tr.body.joint_pos[:, 0], tr.body.root_pos, atol=1e-5)


def test_deterministic_for_a_seed_and_varied_across_seeds(body, generated):
    seq_a, _, _ = generated["carry", "box"]
    seq_b = generate(SynthSpec(seed=7, motion="carry", object="box"), body)
    ta, tb = seq_a.trajectories["kinematic"], seq_b.trajectories["kinematic"]
    for x, y in [
        (ta.body.shape, tb.body.shape),
        (ta.body.root_pos, tb.body.root_pos),
        (ta.body.joint_rot, tb.body.joint_rot),
        (ta.body.hand_pos, tb.body.hand_pos),
        (ta.object.pos, tb.object.pos),
        (ta.object.quat, tb.object.quat),
        (ta.contacts, tb.contacts),
        (ta.camera.world_to_camera, tb.camera.world_to_camera),
        (ta.camera.intrinsics, tb.camera.intrinsics),
        (seq_a.mesh.vertices, seq_b.mesh.vertices),
    ]:
        assert np.array_equal(x, y)
    tc = generate(SynthSpec(seed=8, motion="carry", object="box"), body).trajectories["kinematic"]
    assert not np.array_equal(ta.body.shape, tc.body.shape)
    assert not np.allclose(ta.body.root_pos, tc.body.root_pos)
    assert not np.allclose(ta.camera.world_to_camera, tc.camera.world_to_camera)


# --- plausibility --------------------------------------------------------------------------------


@pytest.mark.parametrize("motion,obj", COMBOS)
def test_feet_on_the_floor_and_object_not_below_it(generated, body, motion, obj):
    seq, bv, ov = generated[motion, obj]
    lowest = bv[:, :, 2].min(axis=1)  # per frame: some part of a foot touches the floor
    assert lowest.min() >= -0.02 and lowest.max() <= 0.05
    feet = [body.joint_index("foot.L"), body.joint_index("foot.R")]
    assert seq.trajectories["kinematic"].body.joint_pos[:, feet, 2].min() > 0.03
    assert ov[:, :, 2].min() >= -0.01
    if motion in ("push", "sit", "pull"):  # resting on the floor all along
        assert np.abs(ov[:, :, 2].min(axis=1)).max() < 0.005
    if motion == "lift":  # on the floor at the start, lifted at the end
        assert abs(ov[0, :, 2].min()) < 0.005 and ov[-1, :, 2].min() > 0.2


@pytest.mark.parametrize("motion,obj", [c for c in COMBOS if c[0] != "sit"])
def test_hands_touch_the_object(generated, body, motion, obj):
    seq, _, _ = generated[motion, obj]
    contacts = seq.trajectories["kinematic"].contacts
    hands = [_part(body, "left_hand"), _part(body, "right_hand")]
    T = contacts.shape[0]
    assert contacts[T // 2, hands].all() and contacts[-1, hands].all()
    if motion == "lift":
        assert not contacts[0, hands].any()  # standing up straight, the box on the floor ahead
    else:
        assert contacts[:, hands].all()  # held / pushed over the whole clip


@pytest.mark.parametrize("obj", HELD)
def test_held_object_moves_rigidly_with_the_hands(generated, obj):
    for motion in ("lift", "carry"):
        seq, _, _ = generated[motion, obj]
        tr = seq.trajectories["kinematic"]
        moved = np.linalg.norm(tr.object.pos - tr.object.pos[0], axis=1) > 1e-6
        held = np.arange(len(moved)) if motion == "carry" else np.flatnonzero(moved)
        assert len(held) > 20
        palms = tr.body.hand_pos[held][:, :, [0, 5, 9, 13, 17]].mean(axis=2)  # (H, 2, 3)
        local = rot.rotate(
            rot.conjugate(tr.object.quat[held])[:, None], palms - tr.object.pos[held][:, None]
        )
        assert np.abs(local - local[0]).max() < 0.01  # palm centres fixed on the object


@pytest.mark.parametrize("obj", OBJECTS)
def test_pushed_object_slides_with_the_body(generated, obj):
    seq, _, _ = generated["push", obj]
    tr = seq.trajectories["kinematic"]
    moved = tr.object.pos[:, :2] - tr.object.pos[0, :2]
    walked = tr.body.root_pos[:, :2] - tr.body.root_pos[0, :2]
    assert np.abs(moved - walked).max() < 1e-5
    assert np.linalg.norm(moved[-1]) > 0.2
    assert rot.angle_between(tr.object.quat, tr.object.quat[:1]).max() < 1e-5


@pytest.mark.parametrize("obj", OBJECTS)
def test_pulled_object_slides_with_the_body_walking_backwards(generated, body, obj):
    """Pull: the body keeps facing the object and walks backwards (pelvis and both feet move
    against the facing direction); the object stays in front, slides on the floor with the
    pelvis without turning, and the palms keep their place on it."""
    seq, _, ov = generated["pull", obj]
    tr = seq.trajectories["kinematic"]
    root = tr.body.root_pos
    facing = rot.rotate(tr.body.root_quat, np.array([0.0, -1.0, 0.0]))[:, :2]  # rest: faces -y
    facing /= np.linalg.norm(facing, axis=1, keepdims=True)
    assert np.abs(facing - facing[0]).max() < 1e-3  # no turning
    walked = root[:, :2] - root[0, :2]
    assert walked[-1] @ facing[0] < -0.2  # backwards [m]
    feet = [body.joint_index("foot.L"), body.joint_index("foot.R")]
    ankles = tr.body.joint_pos[:, feet, :2]
    assert np.all((ankles[-1] - ankles[0]) @ facing[0] < -0.2)  # both feet stepped back
    moved = tr.object.pos[:, :2] - tr.object.pos[0, :2]
    assert np.abs(moved - walked).max() < 1e-5  # the object follows the pelvis
    assert rot.angle_between(tr.object.quat, tr.object.quat[:1]).max() < 1e-5
    assert np.abs(ov[:, :, 2].min(axis=1)).max() < 0.005  # on the floor all along
    ahead = np.sum((tr.object.pos[:, :2] - root[:, :2]) * facing, axis=1)
    assert ahead.min() > 0.3  # in front of the body [m]
    palms = tr.body.hand_pos[:, :, [0, 5, 9, 13, 17]].mean(axis=2)  # (T, 2, 3)
    local = rot.rotate(rot.conjugate(tr.object.quat)[:, None], palms - tr.object.pos[:, None])
    assert np.abs(local - local[0]).max() < 0.01  # palm centres fixed on the object [m]
    assert np.abs(local[0, :, 0]).min() > 0.1  # on its two sides, apart


@pytest.mark.parametrize("obj", OBJECTS)
def test_pulled_object_touches_only_the_gripping_arms(generated, body, obj):
    """While the body walks backwards with the object in front, only the hands (and forearms,
    along the object's sides) touch it, and nothing sinks deeper than the grip."""
    seq, bv, _ = generated["pull", obj]
    tr = seq.trajectories["kinematic"]
    arms = [_part(body, p) for p in ("left_hand", "right_hand", "left_forearm", "right_forearm")]
    others = np.setdiff1d(np.arange(len(body.contact_parts)), arms)
    assert tr.contacts[:, arms[:2]].all() and not tr.contacts[:, others].any()
    assert _deepest(seq, bv) < 0.02


@pytest.mark.parametrize("motion", CART_MOTIONS)
def test_cart_rolls_on_its_wheels_held_by_its_handle(generated, body, motion):
    """A pushed or pulled cart slides with the pelvis on its four wheels (the only parts on the
    floor), the hands on it every frame and nothing else, the palm centres at its handle bar
    (within the palm's thickness of it, at its height), and no deep penetration."""
    seq, bv, ov = generated[motion, "cart"]
    tr = seq.trajectories["kinematic"]
    moved = tr.object.pos[:, :2] - tr.object.pos[0, :2]
    walked = tr.body.root_pos[:, :2] - tr.body.root_pos[0, :2]
    assert np.abs(moved - walked).max() < 1e-5 and np.linalg.norm(moved[-1]) > 0.2
    assert rot.angle_between(tr.object.quat, tr.object.quat[:1]).max() < 1e-5
    assert np.abs(ov[:, :, 2].min(axis=1)).max() < 0.001  # wheels on the floor [m]
    lowest = [float(v[:, 2].min()) for v, _ in seq.mesh.hulls]  # object frame, upright
    on_floor = np.flatnonzero(np.isclose(lowest, min(lowest), atol=1e-4))
    assert len(on_floor) == 4  # four wheels
    assert all(len(seq.mesh.hulls[i][0]) > 8 for i in on_floor)  # cylinders, not boxes
    hands = [_part(body, "left_hand"), _part(body, "right_hand")]
    others = np.setdiff1d(np.arange(len(body.contact_parts)), hands)
    assert tr.contacts[:, hands].all() and not tr.contacts[:, others].any()

    # the handle: the highest part, a bar across the cart at its rear (+y, towards the body)
    v = seq.mesh.hulls[int(np.argmax([h[0][:, 2].max() for h in seq.mesh.hulls]))][0]
    lo, hi = v.min(axis=0), v.max(axis=0)
    assert hi[0] - lo[0] > 0.3 and (hi - lo)[1:].max() < 0.04
    assert abs(hi[1] - seq.mesh.vertices[:, 1].max()) < 1e-6
    palms = tr.body.hand_pos[:, :, [0, 5, 9, 13, 17]].mean(axis=2)  # (T, 2, 3)
    local = rot.rotate(rot.conjugate(tr.object.quat)[:, None], palms - tr.object.pos[:, None])
    q = np.abs(local - (lo + hi) / 2) - (hi - lo) / 2
    to_bar = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)
    assert to_bar.max() < 0.03  # palm centres a palm's thickness from the bar [m]
    assert np.abs(local[..., 2] - (lo[2] + hi[2]) / 2).max() < 0.01  # at its height
    assert np.abs(local - local[0]).max() < 0.01  # the palms keep their place on it
    assert _deepest(seq, bv) < 0.01


@pytest.mark.parametrize("obj", HELD)
def test_sit_ends_on_the_seat(generated, body, obj):
    seq, _, _ = generated["sit", obj]
    tr = seq.trajectories["kinematic"]
    seat = [_part(body, p) for p in ("pelvis", "left_thigh", "right_thigh")]
    assert tr.contacts[-1, seat].any() and not tr.contacts[0, seat].any()
    assert not tr.contacts[:, [_part(body, "left_hand"), _part(body, "right_hand")]].any()
    root = tr.body.root_pos
    assert root[-1, 2] < root[0, 2] - 0.2  # pelvis lowered onto the seat
    walked = np.linalg.norm(root[:, :2] - root[:1, :2], axis=1).max()
    assert walked > 0.3
    yaw_change = rot.angle_between(tr.body.root_quat[0], tr.body.root_quat[-1])
    assert yaw_change > 2.5  # turned around before sitting


@pytest.mark.parametrize("motion,obj", COMBOS)
def test_little_interpenetration(generated, motion, obj):
    seq, bv, _ = generated[motion, obj]
    tr = seq.trajectories["kinematic"]
    sample = np.arange(0, bv.shape[1], 5)
    assert _deepest(seq, bv, sample) < 0.04


@pytest.mark.parametrize("motion,obj", COMBOS)
def test_camera_frames_the_action(generated, motion, obj):
    seq, bv, ov = generated[motion, obj]
    cam = seq.trajectories["kinematic"].camera
    R, t = cam.world_to_camera[0, :, :3], cam.world_to_camera[0, :, 3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-5) and np.linalg.det(R) > 0
    assert np.allclose(cam.world_to_camera, cam.world_to_camera[:1])  # static
    eye = -R.T @ t
    assert 2.9 < np.linalg.norm(eye[:2] - bv[:, :, :2].mean(axis=(0, 1))) < 8.0
    assert R[1] @ np.array([0.0, 0.0, 1.0]) < 0  # camera y points down
    points = np.concatenate([bv[:, ::50], ov[:, ::4]], axis=1).reshape(-1, 3)
    pc = points @ R.T + t
    fx, fy, cx, cy = cam.intrinsics[0]
    u, v = fx * pc[:, 0] / pc[:, 2] + cx, fy * pc[:, 1] / pc[:, 2] + cy
    assert pc[:, 2].min() > 1.0
    assert np.all((u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height))


def test_object_meshes(generated):
    for obj in OBJECTS:
        seq, _, _ = generated["push", obj]
        mesh = trimesh.Trimesh(seq.mesh.vertices, seq.mesh.faces, process=False)
        assert mesh.is_watertight
        assert np.abs(mesh.center_mass).max() < 1e-3  # canonical frame at the centre of mass
        assert 0.2 < np.ptp(seq.mesh.vertices[:, 0]) < 1.0
        assert len(seq.mesh.hulls) == {"chair": 6, "cart": 8}.get(obj, 1)
        for v, f in seq.mesh.hulls:
            assert len(v) <= 64 and trimesh.Trimesh(v, f).is_convex


def test_every_motion_and_object_runs_short_and_long(body):
    lengths = itertools.cycle([(2, 30), (7, 10), (150, 60)])
    for (motion, obj), (frames, fps) in zip(COMBOS, lengths):
        seq = generate(SynthSpec(seed=1, motion=motion, object=obj, frames=frames, fps=fps), body)
        tr = seq.trajectories["kinematic"]
        assert tr.num_frames == frames
        assert np.isfinite(tr.body.joint_rot).all() and np.isfinite(tr.object.pos).all()
        assert tr.body.joint_pos[:, :, 2].min() > -0.02


def test_gait_keeps_the_weight_over_the_stance_foot():
    """While one foot swings the pendulum path leans over the other (zero-moment point on the
    stance foot), and it stays at the feet's midpoint while both stand."""
    from hahoi_batch.synth.motion import _balanced_xy

    fps, T = 30.0, 90
    ankle = np.zeros((T, 2, 2))
    ankle[:, 0, 0], ankle[:, 1, 0] = 0.1, -0.1  # feet 0.2 m apart along x, standing still
    swinging = np.zeros((T, 2), dtype=bool)
    swinging[30:45, 1] = True  # foot 1 lifts for 0.5 s: foot 0 bears the weight
    path = _balanced_xy(ankle, swinging, 0.9, fps)
    assert abs(path[0, 0]) < 1e-6 and abs(path[-1, 0]) < 1e-6  # both feet down at the ends
    assert path[37, 0] > 0.05  # mid-swing: well over the stance foot (at x = 0.1)
    assert np.all(path[:, 0] <= 0.1 + 1e-6)  # never beyond it
    still = _balanced_xy(ankle, np.zeros((T, 2), dtype=bool), 0.9, fps)
    np.testing.assert_allclose(still, 0.0, atol=1e-12)
