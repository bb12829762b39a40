"""HaMeR-style precomputed hands: the file format and its errors, merging into the keypoints, and
the fit using them (exact hands from a synthetic clip bring the fitted fingers to the truth)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hahoi_batch.perception.precomputed_hands import HAND_PRECOMPUTED, apply_hands, load_hamer_hands
from hahoi_batch.video import InputError


def _hand(is_right: bool, seed: int = 0, offset=(100.0, 80.0), with_3d=True, score=0.9) -> dict:
    rng = np.random.default_rng(seed)
    h = {"is_right": is_right, "keypoints_2d": (np.asarray(offset) + rng.uniform(0, 40, (21, 2))).tolist(), "score": score}
    if with_3d:
        h["keypoints_3d"] = (np.array([0.1, 0.0, 2.0]) + rng.uniform(-0.08, 0.08, (21, 3))).tolist()
    return h


def _write(path, frames) -> str:
    path.write_text(json.dumps({"format": "hamer-hands", "frames": frames}))
    return str(path)


def test_load_places_hands_by_side_and_frame(tmp_path):
    f = _write(tmp_path / "hands.json", [
        {"frame_index": 0, "hands": [_hand(True, 1), _hand(False, 2, with_3d=False, score=0.5)]},
        {"frame_index": 2, "hands": [_hand(False, 3)]},
    ])
    h = load_hamer_hands(f, 4, 320, 240)
    assert h.present.tolist() == [[True, True], [False, False], [True, False], [False, False]]
    assert h.score[0].tolist() == pytest.approx([0.5, 0.9])
    assert np.allclose(h.landmarks[0, 1, :, :2], _hand(True, 1)["keypoints_2d"]) and (h.landmarks[0, 1, :, 2] == 0).all()
    assert np.isnan(h.world[0, 0]).all()  # 2D only: no 3D shape for the fit
    w = h.world[2, 0]
    assert np.allclose(w[0], 0) and np.allclose(w, np.asarray(_hand(False, 3)["keypoints_3d"]) - _hand(False, 3)["keypoints_3d"][0], atol=1e-6)


def test_apply_replaces_only_given_hands():
    from hahoi_batch.perception.mediapipe import SequenceKeypoints

    T = 3
    nan = lambda *s: np.full(s, np.nan, np.float32)  # noqa: E731
    kp = SequenceKeypoints(
        width=320, height=240, times=np.arange(T) / 30.0, present=np.ones(T, bool), pose_score=np.ones(T, np.float32),
        detected=np.ones(T, bool), landmarks=nan(T, 33, 3), visibility=np.zeros((T, 33), np.float32),
        presence=np.zeros((T, 33), np.float32), world_landmarks=nan(T, 33, 3),
        hand_present=np.ones((T, 2), bool), hand_score=np.full((T, 2), 0.7, np.float32), handedness=np.full((T, 2), 0.5, np.float32),
        hand_landmarks=np.ones((T, 2, 21, 3), np.float32), hand_world_landmarks=np.ones((T, 2, 21, 3), np.float32),
        hand_source=np.ones((T, 2), np.int8), pose_roi=nan(T, 4), hand_rois=nan(T, 2, 4))
    from hahoi_batch.perception.precomputed_hands import PrecomputedHands

    present = np.zeros((T, 2), bool)
    present[1, 1] = True
    lm = np.full((T, 2, 21, 3), np.nan, np.float32)
    lm[1, 1] = 5.0
    out = apply_hands(kp, PrecomputedHands(present=present, score=np.where(present, 0.95, 0).astype(np.float32),
                                           landmarks=lm, world=np.full((T, 2, 21, 3), np.nan, np.float32)))
    assert (out.hand_landmarks[1, 1] == 5).all() and np.isnan(out.hand_world_landmarks[1, 1]).all()
    assert out.hand_source[1, 1] == HAND_PRECOMPUTED and out.hand_score[1, 1] == pytest.approx(0.95) and out.handedness[1, 1] == 1.0
    assert (out.hand_landmarks[0] == 1).all() and (out.hand_landmarks[1, 0] == 1).all() and out.hand_source[1, 0] == 1
    assert (kp.hand_landmarks == 1).all()  # the input is not modified


@pytest.mark.parametrize("frames,match", [
    ({"frames": []}, "expected"),
    ([{"frame_index": 9, "hands": []}], "outside the video's 4 frames"),
    ([{"frame_index": 0}], "integer 'frame_index' and a list 'hands'"),
    ([{"frame_index": 0, "hands": [{"keypoints_2d": []}]}], "boolean 'is_right'"),
    ([{"frame_index": 0, "hands": [_hand(True), _hand(True)]}], "two right hands"),
    ([{"frame_index": 0, "hands": [{**_hand(True), "keypoints_2d": [[1, 2]] * 20}]}], "21 points of 2 numbers"),
    ([{"frame_index": 0, "hands": [{**_hand(True), "keypoints_2d": (np.random.rand(21, 2) * 5000).tolist()}]}], "far outside"),
    ([{"frame_index": 0, "hands": [{**_hand(True), "keypoints_3d": (np.random.rand(21, 3) * 100).tolist()}]}], "expected metres"),
    ([{"frame_index": 0, "hands": [{**_hand(True), "score": 3}]}], "'score' must be"),
    ([{"frame_index": 0, "hands": []}], "no frame lists a hand"),
])
def test_bad_files_name_the_file_and_the_problem(tmp_path, frames, match):
    path = tmp_path / "bad.json"
    if isinstance(frames, dict):
        path.write_text(json.dumps(frames))
    else:
        _write(path, frames)
    with pytest.raises(InputError, match=match) as e:
        load_hamer_hands(path, 4, 320, 240)
    assert "bad.json" in str(e.value)


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_hamer_hands(tmp_path / "none.json", 4, 320, 240)
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_hamer_hands(tmp_path / "x.json", 4, 320, 240)


def test_fit_follows_precomputed_hands(anny, tmp_path):
    """Exact body keypoints of a synthetic clip without hands leave the hands unfitted; the same
    with exact HaMeR-style hands (2D and 3D from the ground truth) fits them to the truth
    (median wrist-relative error of the 21 hand points)."""
    from hahoi_batch.stages.human import HumanConfig, fit_world, intrinsics_prior
    from hahoi_batch.synth.motion import SynthSpec, generate
    from tests.fitting.test_fit import _camera, _keypoints

    seq = generate(SynthSpec.from_dict({"seed": 5, "motion": "carry", "object": "box", "frames": 20}), anny)
    W, H = 640, 480
    K = intrinsics_prior(W, H, 60.0)
    R, t = _camera(15.0)
    exact = _keypoints(anny, seq.trajectories["kinematic"].body, seq.fps, R, t, K, W, H)
    bare = apply_hands(exact, load_hamer_hands(_write(tmp_path / "one.json", [{"frame_index": 0, "hands": [_hand(True)]}]), 20, W, H))
    bare.hand_present[:] = False  # no hands at all (the one written above only makes a valid file)
    frames = []
    for i in range(len(exact)):
        frames.append({"frame_index": i, "hands": [
            {"is_right": bool(s), "keypoints_2d": exact.hand_landmarks[i, s, :, :2].tolist(),
             "keypoints_3d": exact.hand_world_landmarks[i, s].tolist(), "score": 1.0} for s in (0, 1)]})
    with_hands = apply_hands(bare, load_hamer_hands(_write(tmp_path / "hands.json", frames), len(exact), W, H))
    gt = anny.forward(seq.trajectories["kinematic"].body.shape, seq.trajectories["kinematic"].body.root_pos,
                      seq.trajectories["kinematic"].body.joint_rot).hand_pos.astype(np.float64)
    gt_rel = gt - gt[:, :, :1]
    err = {}
    for name, kp in (("none", bare), ("hamer", with_hands)):
        _, _, body = fit_world(kp, K, seq.fps, anny, HumanConfig())
        hp = anny.forward(body.shape, body.root_pos, body.joint_rot).hand_pos.astype(np.float64)
        err[name] = float(np.median(np.linalg.norm((hp - hp[:, :, :1]) - gt_rel, axis=-1)))
    # measured: 3.2 cm without hands (fingers at rest), 1.2 cm with them (16.8 / 1.5 cm before the world
    # refinement got most of the iterations)
    assert err["hamer"] < 0.5 * err["none"] and err["hamer"] < 0.02, err
