"""Exact keypoints of a rendered synthetic clip: the fit's own error on them (no detector), and the
stand-in detector's checks."""

from __future__ import annotations

import numpy as np
import pytest

from hahoi_batch.fitting.metrics import human_metrics, main_joint_indices
from hahoi_batch.synth.landmarks import ExactKeypoints


@pytest.fixture(scope="module")
def rendered(anny, tmp_path_factory):
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.synth.video import render_sequence

    seq = generate(SynthSpec.from_dict({"seed": 100, "motion": "lift", "object": "box", "frames": 40}), anny)
    return render_sequence(seq, anny, tmp_path_factory.mktemp("exact"), size=(320, 240), camera="handheld",
                           ground_truth=False)


def test_exact_keypoints_project_the_fit_points(anny, rendered):
    """The left hip's 2D landmark lies on the rendered person, world landmarks are hip-centred,
    the person mask comes from the rendered masks, and frames of the wrong size or past the end
    are refused."""
    from hahoi_batch.synth.video import load_masks

    gt = rendered.sequence.trajectories["kinematic"]
    masks = load_masks(rendered.masks)["person"]
    det = ExactKeypoints(anny, gt, masks)
    assert np.allclose(det.keypoints.times, gt.source_time)
    f = det.process(np.zeros((240, 320, 3), np.uint8))
    assert f.present and f.mask is not None and f.mask.shape == (240, 320)
    hips = f.world_landmarks[[23, 24]]
    assert np.abs(hips.mean(0)).max() < 1e-5
    u, v = f.landmarks[23, :2].round().astype(int)
    assert masks[0, v, u]  # the left hip lies on the rendered person
    assert np.isnan(f.landmarks[1]).all() and f.visibility[1] == 0  # inner eye: not modelled
    assert f.hand_present.all() and np.isfinite(f.hand_landmarks).all()
    with pytest.raises(ValueError, match="320x240"):
        det.process(np.zeros((480, 640, 3), np.uint8))
    det.reset()
    for _ in range(gt.num_frames):
        det.process(np.zeros((240, 320, 3), np.uint8))
    with pytest.raises(IndexError, match="frame 40"):
        det.process(np.zeros((240, 320, 3), np.uint8))


def test_fit_on_exact_keypoints_meets_the_targets(anny, rendered):
    """Through the whole human stage (hand-held camera: camera motion, fit, world frame), exact
    landmarks give errors well inside the issue's targets (PA-MPJPE 50 mm, world MPJPE 100 mm):
    what the benchmark loses beyond this is the detector's. Measured 2026-12-18: PA 14, W 28 mm."""
    from hahoi_batch.stages.human import reconstruct_human
    from hahoi_batch.synth.video import load_masks

    gt = rendered.sequence.trajectories["kinematic"]
    det = ExactKeypoints(anny, gt, load_masks(rendered.masks)["person"])
    res = reconstruct_human(rendered.video, anny, intrinsics=np.asarray(gt.camera.intrinsics[0], np.float64), detector=det)
    main = main_joint_indices(anny)
    m = human_metrics(res.body.joint_pos[:, main], gt.body.joint_pos[:, main], rendered.sequence.fps)
    assert m["pa_mpjpe_mm"] < 30, m
    assert m["w_mpjpe_mm"] < 60, m
    assert res.qc["reproj_median_frac"] < 0.005
