"""COCO-WholeBody keypoint files: both layouts, the mapping onto MediaPipe slots, clear errors, and
a 2D-only fit on exact projected keypoints of a synthetic clip."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hahoi_batch.perception.mediapipe import BODY_LANDMARKS
from hahoi_batch.perception.precomputed import _COCO17, load_coco_wholebody, person_box_mask
from hahoi_batch.video import InputError


def _entry(t, rng, layout="split"):
    body = np.concatenate([rng.uniform(0, 600, (17, 2)), rng.uniform(0.5, 1, (17, 1))], 1)
    feet = np.concatenate([rng.uniform(0, 600, (6, 2)), np.ones((6, 1))], 1)
    hands = [np.concatenate([rng.uniform(0, 600, (21, 2)), np.full((21, 1), 0.9)], 1) for _ in range(2)]
    if layout == "split":
        e = {"frame_index": t, "keypoints": body.ravel().tolist(), "foot_kpts": feet.ravel().tolist(),
             "lefthand_kpts": hands[0].ravel().tolist(), "righthand_kpts": hands[1].ravel().tolist()}
    else:  # mmpose: 133 [x, y] pairs + scores
        allp = np.concatenate([body, feet, np.zeros((68, 3)), hands[0], hands[1]])
        e = {"frame_index": t, "keypoints": allp[:, :2].tolist(), "keypoint_scores": allp[:, 2].tolist()}
    return e, body, feet, hands


@pytest.mark.parametrize("layout", ["split", "mmpose"])
def test_layouts_map_onto_mediapipe_slots(tmp_path, layout):
    rng = np.random.default_rng(0)
    entries, truth = [], {}
    for t in (0, 1, 3):
        e, body, feet, hands = _entry(t, rng, layout)
        entries.append(e)
        truth[t] = (body, feet, hands)
    path = tmp_path / "kp.json"
    path.write_text(json.dumps({"format": "coco-wholebody", "frames": entries}))
    kp = load_coco_wholebody(path, 5, 640, 480)
    assert len(kp) == 5 and kp.present.tolist() == [True, True, False, True, False]
    body, feet, hands = truth[3]
    for k, name in enumerate(_COCO17):
        assert np.allclose(kp.landmarks[3, BODY_LANDMARKS.index(name), :2], body[k, :2])
        assert np.isclose(kp.visibility[3, BODY_LANDMARKS.index(name)], body[k, 2])
    assert np.allclose(kp.landmarks[3, BODY_LANDMARKS.index("left_heel"), :2], feet[2, :2])
    assert np.allclose(kp.landmarks[3, BODY_LANDMARKS.index("right_foot_index"), :2], feet[3, :2])
    assert np.allclose(kp.hand_landmarks[3, 1, :, :2], hands[1][:, :2]) and kp.hand_present[3].all()
    assert np.isnan(kp.world_landmarks).all() and np.isnan(kp.landmarks[2]).all()
    mask = person_box_mask(kp, 3)
    assert mask.shape == (480, 640) and mask.sum() > 0 and person_box_mask(kp, 2) is None


@pytest.mark.parametrize(
    "doc,message",
    [
        ("not json", "not valid JSON"),
        ({"frames": []}, "expected {'format': 'coco-wholebody'"),
        ({"format": "coco-wholebody", "frames": [{"keypoints": [0] * 51}]}, "needs an integer 'frame_index'"),
        ({"format": "coco-wholebody", "frames": [{"frame_index": 9, "keypoints": [0] * 51}]}, "outside the video's 5 frames"),
        ({"format": "coco-wholebody", "frames": [{"frame_index": 0, "keypoints": [0] * 50}]}, "17 or 133 points"),
        ({"format": "coco-wholebody", "frames": [{"frame_index": 0, "keypoints": [0] * 51}] * 2}, "listed twice"),
        ({"format": "coco-wholebody", "frames": [{"frame_index": 0, "keypoints": [float("nan")] * 51}]}, "NaN"),
        ({"format": "coco-wholebody", "frames": []}, "no frame lists a person"),
    ],
)
def test_bad_files_name_the_file_and_the_problem(tmp_path, doc, message):
    path = tmp_path / "kp.json"
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(InputError, match=message) as e:
        load_coco_wholebody(path, 5, 640, 480)
    assert str(path) in str(e.value)
    with pytest.raises(InputError, match="not found"):
        load_coco_wholebody(tmp_path / "missing.json", 5, 640, 480)


def test_two_d_only_fit_on_exact_keypoints(anny, tmp_path):
    """Exact projections of a synthetic carry written as COCO-WholeBody: the 2D-only fit
    reprojects within 1% of the image height and stays within a regression bound in 3D."""
    from hahoi_batch.fitting.metrics import human_metrics, main_joint_indices
    from hahoi_batch.stages.human import HumanConfig, fit_world, intrinsics_prior
    from hahoi_batch.synth.motion import SynthSpec, generate
    from tests.fitting.test_fit import _camera, _keypoints

    seq = generate(SynthSpec.from_dict({"seed": 5, "motion": "carry", "object": "box", "frames": 30}), anny)
    K = intrinsics_prior(640, 480, 60.0)
    R, t = _camera(10.0)
    full = _keypoints(anny, seq.trajectories["kinematic"].body, seq.fps, R, t, K, 640, 480)
    coco = [BODY_LANDMARKS.index(n) for n in _COCO17]
    feet = [BODY_LANDMARKS.index(n) for n in ("left_foot_index", "left_foot_index", "left_heel",
                                               "right_foot_index", "right_foot_index", "right_heel")]
    frames = []
    for f in range(len(full)):
        pts = lambda idx: np.concatenate([full.landmarks[f, idx, :2], np.ones((len(idx), 1))], 1).ravel().tolist()  # noqa: E731
        hand = lambda s: np.concatenate([full.hand_landmarks[f, s, :, :2], np.ones((21, 1))], 1).ravel().tolist()  # noqa: E731
        frames.append({"frame_index": f, "keypoints": pts(coco), "foot_kpts": pts(feet),
                       "lefthand_kpts": hand(0), "righthand_kpts": hand(1)})
    path = tmp_path / "kp.json"
    path.write_text(json.dumps({"format": "coco-wholebody", "frames": frames}))
    kp = load_coco_wholebody(path, len(full), 640, 480)
    fit, frame, body = fit_world(kp, K, seq.fps, anny, HumanConfig())
    assert np.nanmedian(fit.reproj_px) < 0.01 * 480
    main = main_joint_indices(anny)
    m = human_metrics(body.joint_pos[:, main], seq.trajectories["kinematic"].body.joint_pos[:, main], seq.fps)
    assert m["pa_mpjpe_mm"] < 120, m
