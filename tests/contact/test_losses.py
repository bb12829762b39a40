"""Each loss term of the contact optimisation against a known minimum."""

import numpy as np
import pytest
import torch

from hahoi_batch.contact import losses


def test_chamfer_contact_is_the_squared_gap_of_a_hand_at_a_known_distance():
    pts = torch.rand(4, 30, 3)
    gap = torch.tensor([0.0, 0.0, 0.03])
    assert float(losses.chamfer_contact(pts, pts)) == pytest.approx(0.0, abs=1e-3)  # float32 rounding, cm^2
    # every point has its twin 3 cm away (and nothing nearer when the cloud is sparse in z)
    flat = pts.clone()
    flat[..., 2] = 0.0
    assert float(losses.chamfer_contact(flat, flat + gap)) == pytest.approx(2 * 3.0**2, rel=1e-4)  # cm^2


def test_chamfer_contact_minimised_by_adam_brings_the_hand_onto_the_object():
    obj = torch.rand(2, 20, 3) * 0.1
    shift = torch.tensor([0.05, -0.02, 0.04], requires_grad=True)
    opt = torch.optim.Adam([shift], lr=0.005)
    for _ in range(400):
        opt.zero_grad()
        loss = losses.chamfer_contact(obj + shift, obj)
        loss.backward()
        opt.step()
    assert float(shift.detach().norm()) < 2e-3


def test_penetration_of_a_sphere_in_a_box_is_zero_outside_and_squared_depth_inside():
    # signed distance of a unit box [-0.5, 0.5]^3, and points of a sphere of radius 0.1
    def box_sdf(p):
        q = p.abs() - 0.5
        return q.clamp(min=0).norm(dim=-1) + q.max(-1).values.clamp(max=0)

    d = torch.randn(1, 200, 3)
    sphere = 0.1 * d / d.norm(dim=-1, keepdim=True)
    outside = sphere + torch.tensor([1.0, 0.0, 0.0])
    assert float(losses.penetration(box_sdf(outside))) == 0.0
    inside = sphere + torch.tensor([0.45, 0.0, 0.0])  # the sphere pokes 0.05 out of the +x face
    sdf = box_sdf(inside)
    expected = 1e4 * float((torch.relu(-sdf) ** 2).sum())
    assert float(losses.penetration(sdf)) == pytest.approx(expected)
    centre = box_sdf(torch.zeros(1, 1, 3))
    assert float(losses.penetration(centre)) == pytest.approx(2500.0)  # 50 cm deep, squared


def test_sdf_contact_repulsion_and_coverage_minima():
    on = torch.zeros(3, 10)
    assert float(losses.sdf_contact(on)) == 0.0
    assert float(losses.sdf_contact(on + 0.02)) == pytest.approx(4.0)
    assert float(losses.repulsion(on + 0.01, 0.005)) == 0.0
    assert float(losses.repulsion(on, 0.005)) == pytest.approx(10 * 0.5**2)
    hand = torch.rand(3, 40, 3)
    assert float(losses.coverage(hand[:, :5], hand)) == pytest.approx(0.0, abs=1e-3)


def test_temporal_is_zero_at_constant_velocity_and_counts_a_jerk():
    t = torch.arange(10.0)[:, None] * torch.tensor([[0.01, 0.0, 0.02]])
    assert float(losses.temporal(t)) == pytest.approx(0.0, abs=1e-9)
    t[5, 0] += 0.01  # one frame 1 cm off: second differences +-1, -2 cm around it
    assert float(losses.temporal(t)) == pytest.approx((1 + 4 + 1) * 1e-4 / 8, rel=1e-4)
    assert float(losses.temporal(t, 100.0)) == pytest.approx(6.0 / 8, rel=1e-4)  # in cm
    assert float(losses.temporal(t[:2])) == 0.0


def test_drift_is_zero_for_a_constant_correction_and_counts_each_step():
    offset = torch.tensor([[0.02, -0.01, 0.03]]).repeat(10, 1)  # one rigid offset: a tracker's bias
    assert float(losses.drift(offset)) == pytest.approx(0.0, abs=1e-12)
    offset[6:, 2] += 0.01  # the correction jumps 1 cm once: one step of 1 cm^2 over 9 steps
    assert float(losses.drift(offset, 100.0)) == pytest.approx(1.0 / 9, rel=1e-5)
    ramp = torch.arange(5.0)[:, None] * 0.01 * torch.ones(1, 3)  # 1 cm per frame along each axis
    assert float(losses.drift(ramp, 100.0)) == pytest.approx(3.0, rel=1e-5)
    assert float(losses.drift(offset[:1])) == 0.0


def test_pca_prior_and_image_plane_anchor():
    std = torch.tensor([1.0, 0.5])
    assert float(losses.pca_prior(torch.zeros(4, 2), std)) == 0.0
    assert float(losses.pca_prior(torch.tensor([[1.0, 0.5]]), std)) == pytest.approx(2.0)
    ray = torch.tensor([[0.0, 0.0, 1.0]])
    along = torch.tensor([[[0.0, 0.0, 0.3]]])
    assert float(losses.image_plane(along, ray)) == pytest.approx(0.0)
    across = torch.tensor([[[0.03, 0.04, 0.3]]])
    assert float(losses.image_plane(across, ray)) == pytest.approx(25.0)


def test_nearest_sq_matches_brute_force():
    a, b = torch.rand(2, 7, 3), torch.rand(2, 11, 3)
    brute = ((a[:, :, None] - b[:, None]) ** 2).sum(-1).min(-1).values
    np.testing.assert_allclose(losses.nearest_sq(a, b).numpy(), brute.numpy(), atol=1e-6)


def test_nearest_sq_gradient_matches_brute_force():
    """The pairs are searched without autograd; the gradient is still the min's."""
    a, b = torch.rand(2, 7, 3, dtype=torch.float64), torch.rand(2, 11, 3, dtype=torch.float64)
    a1, b1 = a.clone().requires_grad_(True), b.clone().requires_grad_(True)
    losses.nearest_sq(a1, b1).sum().backward()
    a2, b2 = a.clone().requires_grad_(True), b.clone().requires_grad_(True)
    ((a2[:, :, None] - b2[:, None]) ** 2).sum(-1).min(-1).values.sum().backward()
    np.testing.assert_allclose(a1.grad.numpy(), a2.grad.numpy(), atol=1e-12)
    np.testing.assert_allclose(b1.grad.numpy(), b2.grad.numpy(), atol=1e-12)


def test_floor_is_zero_above_and_the_squared_depth_below():
    z = torch.tensor([[0.02, 0.0, -0.01], [0.5, -0.03, 0.1]])  # (T, N) heights [m]
    # frame 0: 1 cm below -> 1 cm^2; frame 1: 3 cm below -> 9 cm^2; mean over frames
    assert float(losses.floor(z)) == pytest.approx(5.0)
    assert float(losses.floor(torch.tensor([[0.0, 0.2]]))) == 0.0
    h = torch.tensor([[-0.04]], requires_grad=True)  # Adam lifts a point out of the floor; above it nothing pulls
    opt = torch.optim.Adam([h], lr=0.002)
    for _ in range(200):
        opt.zero_grad()
        losses.floor(h).backward()
        opt.step()
    assert -0.002 < h.item() < 0.02  # Adam's momentum carries it a little past z = 0
