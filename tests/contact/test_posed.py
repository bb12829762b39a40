"""The contact stage's batched torch paths (used on a GPU) against the plain versions they replace,
run here on the CPU."""

import numpy as np
import pytest
import torch

from hahoi_batch.contact import proposals as prop
from hahoi_batch.contact.posed import DeviceBody, on_device, posed_vertices, to_object_frame
from hahoi_batch.geometry import rotations as rot


@pytest.fixture(scope="module")
def lift():
    from hahoi_batch.bodies import load_body
    from hahoi_batch.geometry.sdf_grid import SDFGrid
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.synth.perturb import perturb

    body = load_body("anny")
    gt = generate(SynthSpec.from_dict({"seed": 0, "motion": "lift", "object": "box", "frames": 40}), body)
    seq = perturb(gt, body, seed=1)
    sdf = SDFGrid.from_mesh(seq.mesh.vertices, seq.mesh.faces, max_cells=32, margin=0.1)
    return body, seq.trajectories["kinematic"], seq.mesh, sdf


def test_device_skinning_gives_the_body_models_vertices(lift):
    body, traj, _, _ = lift
    b = traj.body
    ref = body.forward(b.shape, b.root_pos, b.joint_rot, with_vertices=True)
    dev = DeviceBody(body, "cpu")  # the GPU path, run on the CPU
    posed = dev.forward(b.shape, b.root_pos, b.joint_rot, with_vertices=True)
    np.testing.assert_allclose(posed.vertices, ref.vertices, atol=1e-6)
    np.testing.assert_array_equal(posed.joints, ref.joints)
    ids, frames = np.array([3, 500, 7000, 13000]), np.arange(5, 30)
    np.testing.assert_allclose(posed_vertices(dev, b, ids, frames).numpy(), ref.vertices[frames][:, ids], atol=1e-6)
    np.testing.assert_array_equal(posed_vertices(body, b, ids, frames, chunk=7).numpy(), ref.vertices[frames][:, ids])
    assert on_device(body, "cpu") is body  # the CPU keeps the body model itself


def test_object_frame_and_distances_match_numpy(lift):
    body, traj, _, sdf = lift
    b = traj.body
    v = body.forward(b.shape, b.root_pos, b.joint_rot, with_vertices=True).vertices[:, ::50]
    np.testing.assert_allclose(to_object_frame(torch.as_tensor(v), traj.object.pos, traj.object.quat).numpy(),
                               prop.to_object_frame(v, traj), atol=1e-12)
    local, d = prop.object_distances(torch.as_tensor(v), traj, sdf)
    local_ref, d_ref = prop.object_distances_reference(v, traj, sdf)
    np.testing.assert_allclose(local, local_ref, atol=1e-12)
    np.testing.assert_allclose(d, d_ref, atol=1e-12)


def test_batched_overlap_matches_the_per_frame_loop():
    rng = np.random.default_rng(0)
    uv_h = rng.uniform(0, 100, (30, 21, 2))
    uv_o = rng.uniform(0, 100, (30, 50, 2)) + rng.uniform(0, 30, (30, 1, 1))
    uv_h[3] = np.nan  # a hand behind the camera
    uv_o[4, :40] = np.nan
    uv_o[5] = np.nan
    a, b = prop.overlap_frames_reference(uv_h, uv_o, 1.5), prop.overlap_frames(uv_h, uv_o, 1.5, chunk=7)
    np.testing.assert_array_equal(a, b)
    assert 0 < a.sum() < len(a)


def test_penetration_band_on_torch_matches_numpy(lift):
    from hahoi_batch.contact.optimize import _band_reference, _band_torch

    body, traj, _, sdf = lift
    groups = np.arange(len(body.part_of_vertex())) % 3
    for g in (None, groups):
        ids, pairs = _band_reference(body, traj, sdf, 0.03, 300, g)
        ids_t, pairs_t = _band_torch(DeviceBody(body, "cpu"), traj, sdf, 0.03, 300, g, "cpu", chunk=16)
        assert len(ids) and len(pairs)
        np.testing.assert_array_equal(ids, ids_t)
        np.testing.assert_array_equal(pairs, pairs_t)


def test_penetration_band_gives_every_region_its_turn():
    """Deepest first within each region, the regions taking turns: a region of many deep vertices
    (open fingers) does not take every place from a shallower one (the palm)."""
    from hahoi_batch.contact.optimize import _choose

    nearest = np.array([-0.05, -0.04, -0.03, -0.02, 0.01, 0.02, 0.5, -0.01])  # [m]
    groups = np.array([0, 0, 0, 0, 1, 1, 1, 0])
    assert _choose(nearest, 0.03, 4, None).tolist() == [0, 1, 2, 3]  # deepest over the whole body
    assert _choose(nearest, 0.03, 4, groups).tolist() == [0, 1, 4, 5]  # two of each; vertex 6 is out of the band
    assert _choose(nearest, 0.03, 100, groups).tolist() == [0, 1, 2, 3, 4, 5, 7]  # under the limit: every vertex in the band


def test_contact_distance_matches_the_reference(lift):
    from hahoi_batch.stages.contact import contact_distance_cm, contact_distance_cm_reference
    from hahoi_batch.stages.contact_config import ProposalConfig

    body, traj, mesh, sdf = lift
    proposals = prop.from_evidence(body, traj, mesh, sdf, 30.0, ProposalConfig())
    assert proposals.segments
    ref = contact_distance_cm_reference(body, traj, mesh, proposals)
    assert contact_distance_cm(DeviceBody(body, "cpu"), traj, mesh, proposals) == pytest.approx(ref, abs=1e-9)
    assert contact_distance_cm(body, traj, mesh, proposals) == pytest.approx(ref, abs=1e-12)


def test_rotate_formula_is_the_numpy_one():
    rng = np.random.default_rng(1)
    q = rot.normalize(rng.standard_normal((4, 4))).astype(np.float32)  # float32: not exactly unit
    x = rng.standard_normal((4, 6, 3))
    out = to_object_frame(torch.as_tensor(x), np.zeros((4, 3)), q).numpy()
    np.testing.assert_allclose(out, rot.rotate(rot.conjugate(q.astype(np.float64))[:, None], x), atol=1e-14)
