"""The object mask segmenter on small rendered clips with exact ground truth (the synthetic
benchmark's masks), plus its edge cases: no object, a hidden object, bad prompts.

Thresholds are the median per-frame IoUs measured on these clips (OpenCV RNG seeds 0-3) less a
margin: carry/box static 240x180 with the prompt 0.885-0.893 (test >= 0.75), without it, from the
hands, 0.571-0.585 (test >= 0.45); carry/box handheld with the prompt 0.704-0.737 (test >= 0.6).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hahoi_batch.perception.object_masks import (
    ObjectMaskConfig,
    ObjectSegmenter,
    mask_iou,
    segment_object,
    validate_prompt,
)

SIZE = (240, 180)


def _hand_pixels(seq) -> np.ndarray:
    """(T, 2, 2) [px]: the mean of each hand's 21 ground-truth keypoints, projected."""
    traj = seq.trajectories["kinematic"]
    pts = np.asarray(traj.body.hand_pos, np.float64).mean(2)  # (T, 2, 3) world [m]
    e = np.asarray(traj.camera.world_to_camera, np.float64)
    k = np.asarray(traj.camera.intrinsics, np.float64)
    cam = np.einsum("tij,tnj->tni", e[:, :, :3], pts) + e[:, None, :, 3]
    return np.stack([k[:, None, 0] * cam[..., 0] / cam[..., 2] + k[:, None, 2],
                     k[:, None, 1] * cam[..., 1] / cam[..., 2] + k[:, None, 3]], -1)


def _clip(out, body, motion, obj, camera, seed, frames):
    from hahoi_batch.synth.motion import SynthSpec, generate
    from hahoi_batch.synth.video import load_masks, render_sequence
    from hahoi_batch.video import iter_frames

    spec = {"seed": seed, "motion": motion, "object": obj, "frames": frames, "width": SIZE[0], "height": SIZE[1]}
    r = render_sequence(generate(SynthSpec.from_dict(spec), body), body, out, size=SIZE, camera=camera, ground_truth=False)
    m = load_masks(r.masks)
    rgb = np.stack([img for _, _, img in iter_frames(r.video)])
    prompt = json.loads(r.sidecar.read_text())["prompt"]
    return {"rgb": rgb, "person": m["person"], "object": m["object"], "hands": _hand_pixels(r.sequence), "prompt": prompt}


@pytest.fixture(scope="module")
def clips(tmp_path_factory, anny):
    out = tmp_path_factory.mktemp("object-masks")
    return {
        "static": _clip(out, anny, "carry", "box", "static", 0, 40),
        "handheld": _clip(out, anny, "carry", "box", "handheld", 1, 36),
    }


def _median_iou(masks, truth) -> float:
    return float(np.median([mask_iou(m, g) for m, g in zip(masks, truth) if g.any()]))


# --- IoU on the benchmark ------------------------------------------------------------------------


@pytest.mark.parametrize("camera, least", [("static", 0.75), ("handheld", 0.6)])
def test_prompt_box(clips, camera, least):
    c = clips[camera]
    r = segment_object(c["rgb"], c["person"], c["hands"], c["prompt"])
    assert r.start == c["prompt"]["frame"]
    assert _median_iou(r.masks, c["object"]) >= least
    assert not (r.masks & c["person"]).any()  # occluder pixels are never object
    assert r.confidence.shape == (len(c["rgb"]),) and np.all((r.confidence >= 0) & (r.confidence <= 1))
    assert np.all(r.confidence[~r.masks.any((1, 2))] == 0)


def test_no_prompt_from_the_hands(clips):
    c = clips["static"]
    r = segment_object(c["rgb"], c["person"], c["hands"], None)
    assert r.start > 0  # found once the hands had moved it; the frames before are tracked backwards
    assert r.masks[0].any()
    assert _median_iou(r.masks, c["object"]) >= 0.45
    assert not (r.masks & c["person"]).any()


def test_streaming_matches_the_clip_function(clips):
    c = clips["static"]
    seg = ObjectSegmenter(prompt=c["prompt"], frames=len(c["rgb"]))
    streamed = np.stack([seg.update(c["rgb"][t], c["person"][t], c["hands"][t]).mask for t in range(len(c["rgb"]))])
    np.testing.assert_array_equal(streamed, segment_object(c["rgb"], c["person"], c["hands"], c["prompt"]).masks)


def test_prompt_on_a_later_frame_is_tracked_backwards(clips):
    c = clips["static"]
    k = 10
    box = validate_prompt({"frame": 0, "box": _box(c["object"][k])}, *SIZE).box
    seg = ObjectSegmenter(prompt={"frame": k, "box": list(box)})
    states = [seg.update(c["rgb"][t], c["person"][t]).state for t in range(k + 1)]
    assert states[:k] == ["waiting"] * k and states[k] == "tracking"
    r = segment_object(c["rgb"], c["person"], None, {"frame": k, "box": list(box)})
    assert r.start == k
    assert mask_iou(r.masks[0], c["object"][0]) > 0.6


def _box(mask):
    ys, xs = np.nonzero(mask)
    return [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]


# --- no object, hidden object ----------------------------------------------------------------


def _still_scene(T=12, H=120, W=160):
    """A static textured scene (no object) with a 'person' rectangle sliding across it and its
    'hands' at the rectangle's corners."""
    rng = np.random.default_rng(1)
    tiles = rng.integers(40, 220, (H // 10, W // 10, 3)).astype(np.uint8)
    scene = np.kron(tiles, np.ones((10, 10, 1), np.uint8))
    rgb, occ, hands = [], [], []
    for t in range(T):
        x = 20 + 4 * t
        img = scene.copy()
        img[30:100, x:x + 30] = (200, 40, 40)
        o = np.zeros((H, W), bool)
        o[30:100, x:x + 30] = True
        rgb.append(img)
        occ.append(o)
        hands.append([[x, 60.0], [x + 30, 60.0]])
    return np.stack(rgb), np.stack(occ), np.array(hands)


def test_no_object_gives_empty_masks():
    rgb, occ, hands = _still_scene()
    r = segment_object(rgb, occ, hands, None)
    assert r.start == -1 and not r.masks.any() and not r.confidence.any()
    assert set(r.states) == {"waiting"}
    r = segment_object(rgb, occ, None, None)  # no hands either
    assert not r.masks.any()


def test_hidden_object_gives_empty_masks_and_comes_back(clips):
    c = clips["static"]
    occ = c["person"].copy()
    occ[5:8] = True  # the whole frame hidden for three frames
    r = segment_object(c["rgb"], occ, c["hands"], c["prompt"])
    assert not r.masks[5:8].any() and not r.confidence[5:8].any()
    assert r.states[5] == "hidden"
    assert mask_iou(r.masks[12], c["object"][12]) > 0.6


def test_empty_clip():
    r = segment_object(np.zeros((0, 8, 8, 3), np.uint8), np.zeros((0, 8, 8), bool))
    assert r.masks.shape[0] == 0 and r.start == -1


# --- bad input -----------------------------------------------------------------------------


@pytest.mark.parametrize("prompt, message", [
    ({"frame": 0, "box": [300, 200, 400, 260]}, "outside the 240x180 image"),
    ({"frame": 0, "box": [50, 50, 40, 80]}, "is empty"),
    ({"frame": 0, "box": [1, 2, 3]}, r"must be \[x0, y0, x1, y1\]"),
    ({"frame": 0, "point": [-5, 20]}, "outside the 240x180 image"),
    ({"frame": 40, "box": [10, 10, 50, 50]}, "beyond the clip"),
    ({"frame": -1, "box": [10, 10, 50, 50]}, "integer >= 0"),
    ({"frame": 0}, "exactly one of"),
    ({"frame": 0, "box": [10, 10, 50, 50], "point": [20, 20]}, "exactly one of"),
])
def test_bad_prompt(prompt, message):
    with pytest.raises(ValueError, match=message):
        validate_prompt(prompt, *SIZE, frames=40)


def test_bad_prompt_is_refused_by_the_segmenter_and_the_clip_function():
    rgb = np.zeros((3, 180, 240, 3), np.uint8)
    occ = np.zeros((3, 180, 240), bool)
    with pytest.raises(ValueError, match="beyond the clip"):
        segment_object(rgb, occ, None, {"frame": 3, "box": [10, 10, 50, 50]})
    with pytest.raises(ValueError, match="outside"):
        ObjectSegmenter(prompt={"frame": 0, "box": [500, 10, 600, 50]}).update(rgb[0], occ[0])
    with pytest.raises(ValueError, match="occluder has shape"):
        ObjectSegmenter().update(rgb[0], occ[0, :10])


def test_a_box_partly_outside_is_clipped():
    assert validate_prompt({"frame": 2, "box": [-10, 5.5, 250, 90]}, *SIZE).box == (0, 5, 240, 90)


def test_mask_iou():
    a = np.zeros((4, 4), bool)
    b = a.copy()
    assert mask_iou(a, b) == 1.0  # both empty
    a[:2] = True
    b[1:3] = True
    assert mask_iou(a, b) == pytest.approx(4 / 12)
    with pytest.raises(ValueError):
        mask_iou(a, b[:2])


def test_config_is_strict():
    with pytest.raises(ValueError):
        ObjectMaskConfig(no_such_option=1)
    with pytest.raises(ValueError):
        ObjectMaskConfig(fg_model="sometimes")
