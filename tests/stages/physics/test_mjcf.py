"""The generated humanoid: loads in MuJoCo and Newton, one topology for all shapes, mass and height
follow the shape, kinematics agree with the body model, reference conversion round-trips."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.stages.physics import mjcf as M


def _topology(m: mujoco.MjModel):
    return (
        [m.body(i).name for i in range(m.nbody)],
        m.body_parentid.tolist(),
        [m.joint(i).name for i in range(m.njnt)],
        m.jnt_type.tolist(),
        m.jnt_bodyid.tolist(),
        m.geom_type.tolist(),
    )


def test_loads_in_mujoco_without_actuators(humanoids):
    for xml, spec in humanoids.values():
        m = mujoco.MjModel.from_xml_string(xml)
        assert m.nbody == 1 + spec.num_links == 34
        assert m.nv == 6 + spec.num_dofs == 78 and m.nq == 79
        assert m.nu == 0  # PD drives come from Newton joint targets, not <motor>
        assert np.isclose(m.body_mass.sum(), spec.total_mass, rtol=1e-5)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        assert np.all(np.isfinite(d.xpos))


def test_same_topology_for_every_shape(humanoids):
    models = [mujoco.MjModel.from_xml_string(xml) for xml, _ in humanoids.values()]
    first = _topology(models[0])
    for m in models[1:]:
        assert _topology(m) == first
    specs = [s for _, s in humanoids.values()]
    for s in specs[1:]:
        assert s.link_names == specs[0].link_names and s.dof_names == specs[0].dof_names
        assert np.array_equal(s.link_parent, specs[0].link_parent)
    # Sizes do differ.
    assert not np.allclose(models[0].geom_size, models[-1].geom_size)


def test_loads_in_newton_with_the_spec_layout(humanoids):
    import newton

    counts = []
    for xml, spec in humanoids.values():
        b = newton.ModelBuilder(up_axis=newton.Axis.Z)
        b.add_mjcf(xml, floating=True, parse_sites=False)
        counts.append((b.body_count, b.joint_count, b.joint_dof_count, b.joint_coord_count))
        assert [lbl.rsplit("/", 1)[-1] for lbl in b.body_label] == list(spec.link_names)
        assert b.joint_coord_count == spec.num_q
        assert np.isclose(sum(b.body_mass), spec.total_mass, rtol=1e-5)
        assert b.joint_q[:7] == pytest.approx(
            [0.0, 0.0, spec.root_height, 0.0, 0.0, 0.0, 1.0], abs=1e-6
        )
    assert len(set(counts)) == 1


def test_mass_and_height_follow_the_shape(humanoids, anny, shapes):
    specs = [s for _, s in humanoids.values()]  # short_light, default, tall_heavy
    masses = [s.total_mass for s in specs]
    heights = [s.height for s in specs]
    assert masses[0] < masses[1] < masses[2]
    assert heights[0] < heights[1] < heights[2]
    assert 55.0 < masses[1] < 80.0  # average adult
    for name, (_, spec) in humanoids.items():
        mesh_height = float(np.ptp(anny.rest(shapes[name]).vertices[:, 2]))
        assert spec.height == pytest.approx(mesh_height, rel=0.05)
        assert spec.link_mass.min() > 0
        # kp follows mass: load-bearing gains scale with the total mass
        assert spec.kp[spec.dof_names.index("L_thigh_x")] == pytest.approx(15.0 * spec.total_mass)


def _random_qpos(spec, rng, T=4):
    q = np.zeros((T, spec.num_q))
    q[:, :3] = rng.normal(size=(T, 3)) * 0.2 + [0.0, 0.0, 1.0]
    q[:, 3:7] = rot.normalize(rng.normal(size=(T, 4)))
    lo, hi = np.maximum(spec.dof_lower, -1.3), np.minimum(
        spec.dof_upper, 1.3
    )  # keep off gimbal lock
    q[:, 7:] = rng.uniform(lo, hi, size=(T, spec.num_dofs))
    return q


def test_kinematics_agree_with_mujoco_and_the_body_model(humanoids, anny):
    xml, spec = humanoids["default"]
    q = _random_qpos(spec, np.random.default_rng(1))
    track = M.qpos_to_body_track(spec, q, anny)
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    posed = anny.forward(spec.shape, q[:, :3], track.joint_rot)
    for t in range(len(q)):
        d.qpos[:] = np.concatenate(
            [q[t, :3], q[t, [6, 3, 4, 5]], q[t, 7:]]
        )  # MuJoCo quats are wxyz
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.xpos[1:], track.joint_pos[t, spec.link_bone], atol=1e-5)
        mj_quat = d.xquat[1:][:, [1, 2, 3, 0]]
        assert rot.angle_between(mj_quat, posed.joint_world_quat[t, spec.link_bone]).max() < 1e-4


def test_reference_round_trip_is_exact_on_mapped_joints(humanoids, anny):
    _, spec = humanoids["tall_heavy"]
    rng = np.random.default_rng(2)
    q = _random_qpos(spec, rng)
    q2 = M.reference_to_qpos(spec, M.qpos_to_body_track(spec, q, anny))
    np.testing.assert_allclose(q2, q, atol=1e-6)

    # An arbitrary body-model pose (every bone rotated): 3-hinge links keep their bones' world
    # orientation exactly; expanding and reducing again is idempotent.
    T, J = 3, len(anny.joint_names)
    joint_rot = rot.from_axis_angle(rng.normal(size=(T, J, 3)) * 0.3)
    posed = anny.forward(spec.shape, np.zeros((T, 3)), joint_rot)
    from hahoi_batch.structures import BodyTrack

    track = BodyTrack(
        spec.shape, np.zeros((T, 3)), joint_rot[:, 0], joint_rot, posed.joints, posed.hand_pos
    )
    qa = M.reference_to_qpos(spec, track)
    back = M.qpos_to_body_track(spec, qa, anny)
    world_back = M.world_rotations(back.joint_rot, spec.bone_parent)
    xyz_links = [b for b, k in enumerate(spec.link_kind) if k in ("xyz", "free")]
    bones = spec.link_bone[xyz_links]
    assert rot.angle_between(world_back[:, bones], posed.joint_world_quat[:, bones]).max() < 1e-4
    np.testing.assert_allclose(M.reference_to_qpos(spec, back), qa, atol=1e-6)


def test_hinges_flex_toward_the_palm(humanoids, anny):
    _, spec = humanoids["default"]
    q = np.zeros((3, spec.num_q))
    q[:, 6] = 1.0
    for name in spec.dof_names:
        if name.endswith("_flex") and ("fingers" in name or "thumb" in name):
            q[1, 7 + spec.dof_names.index(name)] = 1.0  # flexion
            q[2, 7 + spec.dof_names.index(name)] = -1.0  # extension
    hand = M.qpos_to_body_track(spec, q, anny).hand_pos  # (3, 2, 21, 3) MediaPipe order
    for side in (0, 1):
        palm = hand[0, side, [0, 5, 9, 13, 17]].mean(axis=0)
        for tip in (4, 8, 12, 16, 20):
            flexed, extended = (np.linalg.norm(hand[t, side, tip] - palm) for t in (1, 2))
            assert flexed < extended


def test_euler_helpers_invert_each_other():
    rng = np.random.default_rng(3)
    e = rng.uniform([-3.0, -1.5, -3.0], [3.0, 1.5, 3.0], size=(100, 3))
    np.testing.assert_allclose(M.euler_xyz_from_quat(M.quat_from_euler_xyz(e)), e, atol=1e-9)


def test_unknown_body_model_is_refused(anny):
    class Other:
        name = "mano"

    with pytest.raises(ValueError, match="no reduced humanoid skeleton"):
        M.build_humanoid_mjcf(Other(), np.zeros(10))


def test_smplx_humanoid_has_the_same_topology(humanoids, smplx_body):
    """SMPL-X maps onto the same 33 links and 72 hinges (so its worlds batch like Anny's), with a
    plausible adult's mass, and the link kinematics agree with the body model."""
    xml, spec = M.build_humanoid_mjcf(smplx_body, smplx_body.default_shape())
    _, anny_spec = humanoids["default"]
    assert spec.link_names == anny_spec.link_names and spec.dof_names == anny_spec.dof_names
    assert np.array_equal(spec.link_parent, anny_spec.link_parent)
    m = mujoco.MjModel.from_xml_string(xml)
    assert _topology(m)[:5] == _topology(mujoco.MjModel.from_xml_string(humanoids["default"][0]))[:5]
    assert 40.0 < spec.total_mass < 90.0 and 1.5 < spec.height < 1.95
    q = _random_qpos(spec, np.random.default_rng(4))
    track = M.qpos_to_body_track(spec, q, smplx_body)
    d = mujoco.MjData(m)
    posed = smplx_body.forward(spec.shape, q[:, :3], track.joint_rot)
    for t in range(len(q)):
        d.qpos[:] = np.concatenate([q[t, :3], q[t, [6, 3, 4, 5]], q[t, 7:]])
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.xpos[1:], posed.joints[t, spec.link_bone], atol=1e-4)
    np.testing.assert_allclose(M.reference_to_qpos(spec, track), q, atol=1e-5)
