"""The scale estimator on a rendered box at a known scale (DESIGN section 2 numbers), its
re-registration path, and the reference-frame quality gates."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hahoi_batch.geometry import rotations as rot
from hahoi_batch.geometry.render import RenderMesh, render_silhouettes
from hahoi_batch.perception.object_scale import ScaleConfig, best_scale, estimate_scale, hidden_pixels, select_reference_frames
from hahoi_batch.structures import ObjectMesh

W, H = 160, 120
K = np.array([150.0, 150.0, W / 2, H / 2], np.float32)


def _views(n=8):
    """n poses of the object in front of a fixed camera (x right, y down, z forward = world)."""
    rng = np.random.default_rng(0)
    E = np.tile(np.concatenate([np.eye(3), np.zeros((3, 1))], 1), (n, 1, 1)).astype(np.float32)
    pos = np.stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.2, n), rng.uniform(2.2, 2.8, n)], 1)
    quat = rot.from_axis_angle(rng.normal(0, 0.6, (n, 3)))
    return np.concatenate([pos, quat], 1).astype(np.float32), np.tile(K, (n, 1)), E


@pytest.fixture(scope="module")
def template():
    box = trimesh.creation.box((0.3, 0.2, 0.25))
    return ObjectMesh(vertices=box.vertices.astype(np.float32), faces=box.faces.astype(np.int32))


def _observe(template, s, poses, intr, E):
    mesh = RenderMesh(vertices=template.vertices * np.float32(s), faces=template.faces)
    r = render_silhouettes(mesh, intr, E, W, H, poses, device="cpu")
    return r["silhouette"], r["depth"]


@pytest.mark.parametrize("truth", [1.25, 0.8, 1.1])
def test_known_scale_is_recovered_within_one_step(template, truth):
    poses, intr, E = _views()
    masks, depth = _observe(template, truth, poses, intr, E)
    est = estimate_scale(template, poses, intr, E, W, H, masks, depth, device="cpu")
    step = (1.5 - 0.5) / 12
    assert len(est.scales) == 13 and est.scales[0] == 0.5 and est.scales[-1] == 1.5
    assert abs(est.scale - truth) <= step + 1e-6, (est.scale, truth)
    assert not est.reregistered
    # depth alone discriminates too: masks swapped for the right silhouettes at another scale
    wrong_masks, _ = _observe(template, 1.0, poses, intr, E)
    est_d = estimate_scale(template, poses, intr, E, W, H, wrong_masks, depth, device="cpu")
    assert est_d.scores.max() <= est.scores.max()


@pytest.mark.parametrize("truth", [1.25, 0.8, 1.1, 0.77])
def test_refined_scale_is_within_five_percent(template, truth):
    """Between grid steps (0.77 lies between 0.75 and 0.833) the parabola through the best
    score and its neighbours lands within the issue's 5%; the paper's grid alone returns a grid value."""
    poses, intr, E = _views()
    masks, depth = _observe(template, truth, poses, intr, E)
    est = estimate_scale(template, poses, intr, E, W, H, masks, depth, device="cpu")
    assert abs(est.scale / truth - 1) <= 0.05, (est.scale, truth)
    grid = estimate_scale(template, poses, intr, E, W, H, masks, depth, ScaleConfig(refine=False), device="cpu")
    assert np.isclose(grid.scales, grid.scale).any()
    assert abs(est.scale - truth) <= abs(grid.scale - truth) + 0.01


def test_best_scale_interpolates_only_inside_a_concave_peak():
    scales = np.linspace(0.5, 1.5, 13)
    step = scales[1] - scales[0]
    peak = 0.8
    scores = 1 - (scales - peak) ** 2  # a parabola: its vertex exactly
    assert np.isclose(best_scale(scales, scores), peak)
    assert best_scale(scales, scores, refine=False) == scales[np.argmax(scores)]
    assert best_scale(scales, scales) == 1.5  # best at the end of the range: the grid value
    flat = np.r_[np.zeros(5), 1.0, 1.0, np.zeros(6)]  # two equal best: within half a step of the first
    assert abs(best_scale(scales, flat) - scales[5]) <= step / 2 + 1e-9


def test_large_scale_triggers_one_reregistration(template):
    poses, intr, E = _views()
    masks, depth = _observe(template, 1.45, poses, intr, E)
    calls = []

    def reregister(s):
        calls.append(s)
        return poses

    est = estimate_scale(template, poses, intr, E, W, H, masks, depth, reregister=reregister, device="cpu")
    assert est.reregistered and len(calls) == 1 and abs(calls[0] - 1.45) <= 1 / 12 + 1e-6
    assert abs(est.scale - 1.45) <= 1 / 12 + 1e-6


def test_reference_frames_pass_the_quality_gates():
    T = 30
    masks = np.zeros((T, H, W), bool)
    occl = np.zeros((T, H, W), bool)
    for t in range(T):
        masks[t, 40:70, 50:90] = True
    masks[3] = False  # empty
    masks[5, :, :5] = True  # touches the border
    masks[7, 40:42, 50:52] = True
    masks[7, 42:, :] = False
    masks[7, :40, :] = False
    occl[9, 40:70, 50:90] = True  # hidden by the hands
    picked = select_reference_frames(masks, occl, ScaleConfig())
    assert len(picked) == 8 and not set(picked) & {3, 5, 9}
    assert np.all(np.diff(picked) > 0) and picked[-1] - picked[0] >= 15  # spread over the clip


def test_hidden_pixels_are_those_behind_the_occluder_and_unseen():
    sil = np.zeros((1, 4, 4), bool)
    sil[0, 1:3, 1:3] = True
    depth = np.where(sil, 2.0, 0.0).astype(np.float32)
    masks = np.zeros_like(sil)
    masks[0, 1, 1] = True  # seen: never hidden
    occ = np.zeros((1, 4, 4), np.float32)
    occ[0, :, 2] = 1.5  # the person in front of column 2
    occ[0, 2, 1] = 3.0  # behind the object there: it does not hide it
    hidden = hidden_pixels(sil, depth, masks, occ)
    assert hidden.sum() == 2 and hidden[0, 1, 2] and hidden[0, 2, 2]
    assert hidden_pixels(sil, depth, masks, occ > 0).sum() == 3  # a bool occluder is in front of everything
    assert not hidden_pixels(sil, depth, masks, None).any()
