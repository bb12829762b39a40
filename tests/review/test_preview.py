"""Previews: the overlay against the synthetic ground truth's masks, the files, failure marking."""

from __future__ import annotations

import numpy as np
import pytest

from hahoi_batch.review import preview as P
from hahoi_batch.review.config import PreviewConfig
from hahoi_batch.structures import Simulation, replace
from hahoi_batch.video import probe

SIZE = (160, 120)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Two rendered synthetic videos with their masks and exact ground-truth sequences."""
    from hahoi_batch.synth import video

    out = tmp_path_factory.mktemp("corpus")
    specs = [{"seed": 0, "motion": "lift", "object": "box", "frames": 16},
             {"seed": 1, "motion": "carry", "object": "cylinder", "frames": 12}]
    return out, video.render_corpus(out, specs, size=SIZE, device="cpu")


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_frame_indices():
    assert P.frame_indices(10, 120).tolist() == list(range(10))
    idx = P.frame_indices(1000, 120)
    assert len(idx) <= 120 and idx[0] == 0 and np.all(np.diff(idx) == 9)
    with pytest.raises(ValueError, match="no frames"):
        P.frame_indices(0, 10)


def test_overlay_covers_the_ground_truth_masks(rendered, anny):
    from hahoi_batch.synth.video import load_masks

    _, seqs = rendered
    for r in seqs:
        masks = load_masks(r.masks)
        cfg = PreviewConfig(height=SIZE[1], max_frames=1000, device="cpu")
        frames = list(P.render_preview(r.sequence, anny, cfg, video=r.video))
        assert [f.index for f in frames] == list(range(r.sequence.num_frames))
        person = [_iou(f.overlay_instance == P.PERSON, masks["person"][f.index]) for f in frames]
        obj = [_iou(f.overlay_instance == P.OBJECT, masks["object"][f.index]) for f in frames if masks["object"][f.index].any()]
        assert min(person) >= 0.8 and min(obj) >= 0.8, (r.sequence.sequence_id, min(person), min(obj))
        assert np.mean(person) > 0.95  # the same body and camera: only pixel-edge differences
        h, w = frames[0].overlay_instance.shape
        assert (h, w) == (SIZE[1], SIZE[0]) and frames[0].image.shape == (h, w + 2 * P._even(h * 4 / 3), 3)


def test_write_preview_files(rendered, anny, tmp_path):
    import cv2

    _, seqs = rendered
    r = seqs[0]
    cfg = PreviewConfig(height=96, max_frames=6, sheet_frames=3, device="cpu")
    files = P.write_preview(r.sequence, anny, tmp_path, cfg, video=r.video)
    assert files.frames == 6  # 16 frames, every 3rd
    info = probe(files.video)
    assert info.frame_count == 6 and info.height == 96
    assert info.fps == pytest.approx(r.sequence.fps / 3, rel=1e-3)
    sheet = cv2.imread(str(files.sheet))
    assert sheet.shape[0] == 3 * 96 and sheet.shape[1] == info.width
    thumb = cv2.imread(str(files.thumbnail))
    assert thumb.shape[0] == 160
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"{r.sequence.sequence_id}{e}" for e in (".mp4", ".png", ".thumb.jpg"))  # no temporaries left


def test_panel_a_shows_the_video_and_says_when_it_is_missing(rendered, anny, tmp_path):
    _, seqs = rendered
    r = seqs[0]
    cfg = PreviewConfig(height=SIZE[1], max_frames=2, device="cpu")
    with_video = next(P.render_preview(r.sequence, anny, cfg, video=r.video))
    without = next(P.render_preview(r.sequence, anny, cfg, video=None))
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(200))
    unreadable = next(P.render_preview(r.sequence, anny, cfg, video=broken))
    bg = with_video.overlay_instance < 0
    w = SIZE[0]
    # background pixels: the video's room in one, a flat grey in the others
    assert with_video.image[:, :w][bg].std() > 10 and without.image[60:, :w][bg[60:]].std() < 1
    assert np.array_equal(without.image[40:, :w], unreadable.image[40:, :w])


def test_physics_failure_is_marked(rendered, anny):
    _, seqs = rendered
    seq = replace(seqs[0].sequence, simulation=Simulation(status="failed", reason="body error 0.41 m at frame 9",
                                                           controller="mpc", engine="mujoco"))
    cfg = PreviewConfig(height=96, max_frames=2, device="cpu")
    frame = next(P.render_preview(seq, anny, cfg))
    wa = frame.overlay_instance.shape[1]
    panel_c = frame.image[:, wa + P._even(96 * 4 / 3):]
    assert np.all(panel_c[:3] == P.FAIL_RED) and np.all(panel_c[:, -3:] == P.FAIL_RED)
    ok = next(P.render_preview(seqs[0].sequence, anny, cfg))  # no simulation: not framed
    assert not np.all(ok.image[:3, -10:] == P.FAIL_RED)


def test_source_video():
    assert P.source_video("s3://bucket/a.mp4") is None and P.source_video("/nonexistent/a.mp4") is None
    assert P.source_video("x.synth.json") is None


def test_preview_cli_on_a_dataset_and_a_shard(rendered, tmp_path):
    from hahoi_batch.cli import main
    from hahoi_batch.synth.video import GROUND_TRUTH_DIR

    out, seqs = rendered
    gt = out / GROUND_TRUTH_DIR
    sid = seqs[1].sequence.sequence_id
    assert main(["preview", str(gt), "--sequence", sid, "--out", str(tmp_path / "a"), "--max-frames", "3", "--height", "64", "--device", "cpu"]) == 0
    assert (tmp_path / "a" / f"{sid}.mp4").is_file() and len(list((tmp_path / "a").iterdir())) == 3
    shard = next((gt / "shards").iterdir())
    assert main(["preview", str(shard), "--out", str(tmp_path / "b"), "--max-frames", "2", "--height", "64", "--device", "cpu"]) == 0
    assert len(list((tmp_path / "b").glob("*.mp4"))) == 2
    assert main(["preview", str(gt), "--sequence", "nope", "--out", str(tmp_path / "c")]) == 1
