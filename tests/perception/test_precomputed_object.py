"""Precomputed object masks, depth maps and poses: every accepted layout round-trips exactly,
COCO RLE is column-major, sizes are resized by nearest neighbour, and bad input names the file."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from hahoi_batch.perception.precomputed_object import (
    load_depth_maps,
    load_object_masks,
    load_object_poses,
    rle_decode,
)
from hahoi_batch.video import InputError

T, H, W = 5, 12, 16


def _masks(seed: int = 0, shape=(T, H, W)) -> np.ndarray:
    return np.random.default_rng(seed).random(shape) > 0.6


# --- a hand-made COCO RLE encoder (pycocotools' rleEncode + rleToString) -------------------------


def _runs(mask: np.ndarray) -> list[int]:
    """Run lengths of a (h, w) bool mask in column-major order, starting with a 0-run."""
    flat = mask.reshape(-1, order="F").astype(np.int8)
    runs, current, n = [], 0, 0
    for v in flat:
        if v != current:
            runs.append(n)
            current, n = v, 0
        n += 1
    runs.append(n)
    return runs


def _rle_string(runs: list[int]) -> str:
    out = []
    for i, x in enumerate(runs):
        if i > 2:
            x -= runs[i - 2]
        more = True
        while more:
            c = x & 0x1F
            x >>= 5
            more = x != -1 if c & 0x10 else x != 0
            if more:
                c |= 0x20
            out.append(chr(c + 48))
    return "".join(out)


def test_rle_decoder_matches_hand_encoder_and_is_column_major():
    # known pycocotools output: a 3x2 mask with only the top-right pixel set -> runs [3, 1, 2]
    m = np.zeros((3, 2), bool)
    m[0, 1] = True
    assert _runs(m) == [3, 1, 2]
    np.testing.assert_array_equal(rle_decode({"size": [3, 2], "counts": [3, 1, 2]}), m)
    assert not np.array_equal(rle_decode({"size": [3, 2], "counts": [3, 1, 2]}),
                              np.repeat([False, True, False], [3, 1, 2]).reshape(3, 2))  # not C order
    rng = np.random.default_rng(3)
    for h, w in [(1, 1), (7, 5), (40, 33)]:
        # large runs (multi-group numbers) and negative differences both occur
        mask = rng.random((h, w)) > rng.uniform(0.05, 0.95)
        mask[: h // 2, : w // 3] = True
        runs = _runs(mask)
        np.testing.assert_array_equal(rle_decode({"size": [h, w], "counts": _rle_string(runs)}), mask)
        np.testing.assert_array_equal(rle_decode({"size": [h, w], "counts": runs}), mask)
    # worked by hand with pycocotools' rleToString rules: a 4x4 mask with a 2x2 square in rows
    # 1-2, columns 1-2 has runs [5, 2, 2, 2, 5]; the 4th and 5th are stored as differences (0, 3)
    assert _rle_string([5, 2, 2, 2, 5]) == "52203"
    sq = np.zeros((4, 4), bool)
    sq[1:3, 1:3] = True
    np.testing.assert_array_equal(rle_decode({"size": [4, 4], "counts": "52203"}), sq)


def test_masks_png_folder(tmp_path):
    masks = _masks()
    folder = tmp_path / "masks"
    folder.mkdir()
    for t in (0, 2, 4):  # frames 1 and 3 have no file
        name = f"{t:06d}.png" if t != 2 else "mask_cam1_2.png"  # last integer = frame index
        img = masks[t].astype(np.uint8) * (255 if t else 1)
        if t == 4:
            img = np.dstack([np.zeros_like(img), img, np.zeros_like(img)])  # colour, green channel
        assert cv2.imwrite(str(folder / name), img)
    (folder / "notes.txt").write_text("ignored")
    (folder / "._000001.png").write_bytes(b"macOS resource fork, ignored")
    out = load_object_masks(folder, T, W, H)
    assert out.dtype == bool and out.shape == (T, H, W)
    for t in (0, 2, 4):
        np.testing.assert_array_equal(out[t], masks[t])
    assert not out[1].any() and not out[3].any()


def test_masks_png_resized_nearest_and_aspect_checked(tmp_path):
    small = np.zeros((6, 8), np.uint8)
    small[1:3, 2:5] = 255
    folder = tmp_path / "m"
    folder.mkdir()
    cv2.imwrite(str(folder / "0.png"), small)
    out = load_object_masks(folder, 1, 16, 12)
    expected = np.zeros((12, 16), bool)
    expected[2:6, 4:10] = True
    np.testing.assert_array_equal(out[0], expected)
    cv2.imwrite(str(folder / "0.png"), np.zeros((6, 10), np.uint8))  # 5:3 vs 4:3
    with pytest.raises(InputError, match=r"0\.png.*aspect ratio"):
        load_object_masks(folder, 1, 16, 12)


def test_masks_png_errors(tmp_path):
    with pytest.raises(InputError, match=r"missing.*not found"):
        load_object_masks(tmp_path / "missing", T, W, H)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match=r"empty.*no PNG mask files"):
        load_object_masks(empty, T, W, H)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "000001.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match=r"000001\.png.*cannot decode"):
        load_object_masks(bad, T, W, H)
    late = tmp_path / "late"
    late.mkdir()
    cv2.imwrite(str(late / "frame_7.png"), np.zeros((H, W), np.uint8))
    with pytest.raises(InputError, match=r"frame_7\.png.*frame index 7"):
        load_object_masks(late, T, W, H)
    twice = tmp_path / "twice"
    twice.mkdir()
    cv2.imwrite(str(twice / "1.png"), np.zeros((H, W), np.uint8))
    cv2.imwrite(str(twice / "001.png"), np.zeros((H, W), np.uint8))
    with pytest.raises(InputError, match=r"frame 1 already given"):
        load_object_masks(twice, T, W, H)


@pytest.mark.parametrize("layout", ["list", "dict"])
def test_masks_coco_rle_json(tmp_path, layout):
    masks = _masks(1)
    half = _masks(2)
    anns = [
        {"frame_index": 0, "segmentation": {"size": [H, W], "counts": _rle_string(_runs(masks[0]))}},
        {"image_id": 3, "segmentation": {"size": [H, W], "counts": _runs(masks[3])}},
        # frame 3 again: OR-ed, given at half resolution (resized)
        {"image_id": 3, "segmentation": {"size": [H // 2, W // 2], "counts": _rle_string(_runs(half[0, :6, :8]))}},
    ]
    path = tmp_path / "masks.json"
    path.write_text(json.dumps(anns if layout == "list" else {"annotations": anns}))
    out = load_object_masks(path, T, W, H)
    np.testing.assert_array_equal(out[0], masks[0])
    up = np.repeat(np.repeat(half[0, :6, :8], 2, axis=0), 2, axis=1)
    np.testing.assert_array_equal(out[3], masks[3] | up)
    assert not out[[1, 2, 4]].any()


def test_masks_coco_rle_errors(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("{not json")
    with pytest.raises(InputError, match=r"bad\.json.*not valid JSON"):
        load_object_masks(path, T, W, H)
    cases = [
        ([{"frame_index": 0, "segmentation": {"size": [H, W], "counts": [5, 3]}}], "sum to 8"),
        ([{"frame_index": 9, "segmentation": {"size": [H, W], "counts": [H * W]}}], "frame index 9"),
        ([{"segmentation": {"size": [H, W], "counts": [H * W]}}], "frame_index"),
        ([{"frame_index": 0, "segmentation": [[0, 0, 1, 1, 2, 0]]}], "polygon"),
        ([{"frame_index": 0, "segmentation": {"size": [H, W], "counts": "0"}}], "sum to 0"),
        ([{"frame_index": 0, "segmentation": {"size": [H, W], "counts": "\x7f"}}], "invalid character"),
        ([{"frame_index": 0, "segmentation": {"size": [H, W], "counts": "1h"}}], "ends inside a number"),
        ([], "no annotations"),
    ]
    for doc, message in cases:
        path.write_text(json.dumps(doc))
        with pytest.raises(InputError, match=rf"bad\.json.*{message}"):
            load_object_masks(path, T, W, H)


def test_masks_npz_plain_and_renderer_packed(tmp_path):
    masks = _masks(4, (T, H, 13))  # width not a multiple of 8
    person = _masks(5, (T, H, 13))
    plain = tmp_path / "plain.npz"
    np.savez(plain, masks=masks[:3].astype(np.uint8))  # 3 of 5 frames
    out = load_object_masks(plain, T, 13, H)
    np.testing.assert_array_equal(out[:3], masks[:3])
    assert not out[3:].any()
    packed = tmp_path / "masks.npz"  # exactly what hahoi_batch.synth.video writes
    np.savez_compressed(packed, masks=np.packbits(np.stack([person, masks], axis=1), axis=-1),
                        width=13, labels=np.array(["person", "object"]))
    np.testing.assert_array_equal(load_object_masks(packed, T, 13, H), masks)
    from hahoi_batch.synth.video import load_masks  # the renderer's own reader agrees

    np.testing.assert_array_equal(load_object_masks(packed, T, 13, H), load_masks(packed)["object"])
    # resized to twice the size
    big = load_object_masks(packed, T, 26, 2 * H)
    np.testing.assert_array_equal(big[:, ::2, ::2], masks)
    np.savez(tmp_path / "long.npz", masks=np.zeros((T + 1, H, 13), bool))
    with pytest.raises(InputError, match=r"long\.npz.*frame index 5"):
        load_object_masks(tmp_path / "long.npz", T, 13, H)
    np.savez(tmp_path / "nokey.npz", other=np.zeros(3))
    with pytest.raises(InputError, match=r"nokey\.npz.*'masks'"):
        load_object_masks(tmp_path / "nokey.npz", T, 13, H)
    (tmp_path / "broken.npz").write_bytes(b"PK garbage")
    with pytest.raises(InputError, match=r"broken\.npz.*cannot read"):
        load_object_masks(tmp_path / "broken.npz", T, 13, H)
    with pytest.raises(InputError, match=r"masks\.txt.*unknown"):
        (tmp_path / "masks.txt").write_text("")
        load_object_masks(tmp_path / "masks.txt", T, 13, H)


# --- depth --------------------------------------------------------------------------------------


def _depth(seed: int = 0) -> np.ndarray:
    d = np.random.default_rng(seed).uniform(0.5, 6.0, (T, H, W)).astype(np.float32)
    d[0, 0, 0] = 0.0
    d[1, 2, 3] = np.nan
    d[2, 1, 1] = -1.0
    d[3, 4, 4] = np.inf
    return d


def _cleaned(d: np.ndarray) -> np.ndarray:
    d = d.astype(np.float32).copy()
    d[~(np.isfinite(d) & (d > 0))] = 0
    return d


def test_depth_npz_float16_and_npy(tmp_path):
    d = _depth()
    np.savez_compressed(tmp_path / "depth.npz", depth=d.astype(np.float16))
    out = load_depth_maps(tmp_path / "depth.npz", T, W, H)
    assert out.dtype == np.float32 and out.shape == (T, H, W)
    np.testing.assert_array_equal(out, _cleaned(d.astype(np.float16)))
    from hahoi_batch.synth.video import load_depth

    np.testing.assert_array_equal(out, _cleaned(load_depth(tmp_path / "depth.npz")))
    assert out[0, 0, 0] == 0 and out[1, 2, 3] == 0 and out[2, 1, 1] == 0 and out[3, 4, 4] == 0
    np.save(tmp_path / "depth.npy", d[:4].astype(np.float64))  # last frame missing
    out = load_depth_maps(tmp_path / "depth.npy", T, W, H)
    np.testing.assert_array_equal(out[:4], _cleaned(d[:4]))
    assert not out[4].any()
    # nearest-neighbour resize: no depth blended across an edge
    out = load_depth_maps(tmp_path / "depth.npy", T, 2 * W, 2 * H)
    np.testing.assert_array_equal(out[:4, ::2, ::2], _cleaned(d[:4]))
    assert set(np.unique(out[0])) <= set(np.unique(_cleaned(d[0])))
    np.save(tmp_path / "int.npy", np.ones((T, H, W), np.uint16))
    with pytest.raises(InputError, match=r"int\.npy.*float"):
        load_depth_maps(tmp_path / "int.npy", T, W, H)
    np.save(tmp_path / "flat.npy", np.ones((H, W), np.float32))
    with pytest.raises(InputError, match=r"flat\.npy.*shape"):
        load_depth_maps(tmp_path / "flat.npy", T, W, H)


def test_depth_folder_png_and_npy(tmp_path):
    d = _depth(1)
    folder = tmp_path / "depth"
    folder.mkdir()
    mm = np.round(np.nan_to_num(d[0], nan=0, posinf=0, neginf=0).clip(0) * 1000).astype(np.uint16)
    assert cv2.imwrite(str(folder / "depth_000000.png"), mm)
    np.save(folder / "000002.npy", d[2])
    out = load_depth_maps(folder, T, W, H)
    np.testing.assert_allclose(out[0], mm / 1000.0, rtol=1e-6)
    np.testing.assert_array_equal(out[2], _cleaned(d[2]))
    assert not out[[1, 3, 4]].any()
    out = load_depth_maps(folder, T, W, H, png_scale=1.0)
    np.testing.assert_array_equal(out[0], mm.astype(np.float32))
    cv2.imwrite(str(folder / "000003.png"), (mm // 256).astype(np.uint8))
    with pytest.raises(InputError, match=r"000003\.png.*16-bit"):
        load_depth_maps(folder, T, W, H)
    (folder / "000003.png").unlink()
    np.save(folder / "000004.npy", np.ones((5, 5), np.float32))  # 1:1 vs 4:3
    with pytest.raises(InputError, match=r"000004\.npy.*aspect ratio"):
        load_depth_maps(folder, T, W, H)
    with pytest.raises(InputError, match=r"nowhere.*not found"):
        load_depth_maps(tmp_path / "nowhere", T, W, H)


def _resized(d: np.ndarray, width: int, height: int) -> np.ndarray:
    """The whole-stack result the loader gave before it streamed: each frame cleaned, then
    resized by nearest neighbour."""
    return np.stack([cv2.resize(_cleaned(f), (width, height), interpolation=cv2.INTER_NEAREST) for f in d])


def _depth_inputs(tmp_path, d: np.ndarray) -> dict:
    """The same (T', H, W) maps as .npy (float64), .npz (float16) and a folder of per-frame .npy
    (float32) and 16-bit PNG files (frame 1 left out: missing), with what each should read as."""
    np.save(tmp_path / "depth.npy", d.astype(np.float64))
    np.savez_compressed(tmp_path / "depth.npz", depth=d.astype(np.float16))
    folder = tmp_path / "folder"
    folder.mkdir()
    mm = np.round(np.nan_to_num(d[0], nan=0, posinf=0, neginf=0).clip(0) * 1000).astype(np.uint16)
    assert cv2.imwrite(str(folder / "f0.png"), mm)
    for t in range(2, len(d)):
        np.save(folder / f"f{t}.npy", d[t])
    in_folder = d.copy()
    in_folder[0], in_folder[1] = mm.astype(np.float32) / np.float32(1000), 0
    return {"npy": (tmp_path / "depth.npy", d.astype(np.float64)),
            "npz": (tmp_path / "depth.npz", d.astype(np.float16)),
            "folder": (folder, in_folder)}


def test_depth_frames_read_one_at_a_time_equal_the_whole_stack(tmp_path):
    """Every source, resized (x2) and not, last frame not given: each frame, index arrays and the
    whole stack equal the frame-by-frame cleaned and resized maps exactly."""
    d = _depth(2)[:4]
    for name, (path, given) in _depth_inputs(tmp_path, d).items():
        for width, height in ((W, H), (2 * W, 2 * H)):
            want = np.zeros((T, height, width), np.float32)
            want[:4] = _resized(given, width, height)
            maps = load_depth_maps(path, T, width, height)
            assert len(maps) == T and maps.shape == (T, height, width) and maps.dtype == np.float32, name
            for t in range(T):
                f = maps[t]
                assert f.dtype == np.float32 and f.shape == (height, width), name
                np.testing.assert_array_equal(f, want[t], err_msg=f"{name} frame {t}")
            np.testing.assert_array_equal(np.asarray(maps), want, err_msg=name)
            np.testing.assert_array_equal(maps[[3, 0, 3]], want[[3, 0, 3]], err_msg=name)
            np.testing.assert_array_equal(maps[np.array([4, 1])], want[[4, 1]], err_msg=name)
            np.testing.assert_array_equal(maps[1:3], want[1:3], err_msg=name)
            np.testing.assert_array_equal(maps[-1], want[-1], err_msg=name)
            np.testing.assert_array_equal(maps[2, 1:4, 5], want[2, 1:4, 5], err_msg=name)
            assert maps[0, 0, 0] == 0 and maps[2, 2 * (height // H), 2 * (width // W)] > 0
            with pytest.raises(IndexError):
                maps[T]


def test_depth_mapped_view_calibrates_each_frame_as_the_whole_stack_did(tmp_path):
    """The object stage's calibrated view: frame t is cal.apply(maps[t]), exactly the stack that
    calibrating the whole (T, H, W) array frame by frame gave."""
    from hahoi_batch.fitting.depth import DepthCalibration

    path, _ = _depth_inputs(tmp_path, _depth(3))["npy"]
    maps = load_depth_maps(path, T, 2 * W, 2 * H)
    whole = np.asarray(maps)
    for cal in (DepthCalibration(0.4, 0.7, "affine", 0.0, 0), DepthCalibration(2.0, -0.5, "inverse", 0.0, 0)):
        view = maps.mapped(cal.apply)
        want = np.stack([cal.apply(f) for f in whole])
        assert len(view) == T and view.shape == maps.shape
        np.testing.assert_array_equal(view[3], want[3])
        np.testing.assert_array_equal(view[np.array([4, 0])], want[[4, 0]])
        np.testing.assert_array_equal(np.asarray(view), want)
        twice = view.mapped(lambda f: 2 * f)  # views compose: the calibration first
        np.testing.assert_array_equal(twice[1], 2 * want[1])
    np.testing.assert_array_equal(np.asarray(maps), whole)  # the source is not changed by a view


def test_depth_npy_is_memory_mapped_not_loaded(tmp_path):
    """A 46 MB .npy stack is a memory map: loading it and reading its 60 frames one at a time
    allocates a few frames' worth, not the stack (loading it whole allocates all of it)."""
    import tracemalloc

    frames, h, w = 60, 240, 320
    rng = np.random.default_rng(0)
    stack = np.lib.format.open_memmap(tmp_path / "long.npy", "w+", np.float64, (frames, h, w))
    for t in range(frames):
        stack[t] = rng.uniform(0.5, 6.0, (h, w))
    stack.flush()
    del stack
    size = frames * h * w * 8
    tracemalloc.start()
    try:
        maps = load_depth_maps(tmp_path / "long.npy", frames, w, h)
        assert isinstance(maps.array, np.memmap) and maps.array.dtype == np.float64
        total = 0.0
        for t in range(frames):
            total += float(maps[t].sum())
        _, streamed = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        whole = np.load(tmp_path / "long.npy")
        _, loaded = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert total == pytest.approx(float(whole.astype(np.float32).sum(dtype=np.float64)), rel=1e-5)
    assert loaded >= size and streamed < size / 20, (streamed, loaded)


def test_depth_errors_name_the_file_when_loading(tmp_path):
    """What the headers tell is checked when loading (no frame read yet); a PNG that cannot be
    decoded past its header raises when its frame is read, naming it."""
    np.save(tmp_path / "long.npy", np.ones((T + 1, H, W), np.float32))
    with pytest.raises(InputError, match=r"long\.npy.*frame index 5 outside"):
        load_depth_maps(tmp_path / "long.npy", T, W, H)
    np.save(tmp_path / "square.npy", np.ones((2, H, H), np.float32))
    with pytest.raises(InputError, match=r"square\.npy: frame 0: size 12 x 12 has another aspect ratio"):
        load_depth_maps(tmp_path / "square.npy", T, W, H)
    np.savez(tmp_path / "int.npz", depth=np.ones((T, H, W), np.int32))
    with pytest.raises(InputError, match=r"int\.npz.*float"):
        load_depth_maps(tmp_path / "int.npz", T, W, H)
    np.savez(tmp_path / "nokey.npz", other=np.ones((T, H, W), np.float32))
    with pytest.raises(InputError, match=r"nokey\.npz.*no 'depth' array"):
        load_depth_maps(tmp_path / "nokey.npz", T, W, H)
    (tmp_path / "broken.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(InputError, match=r"broken\.npy.*cannot read"):
        load_depth_maps(tmp_path / "broken.npy", T, W, H)
    with open(tmp_path / "zipped.npy", "wb") as f:  # an archive under an .npy name
        np.savez(f, depth=np.ones((T, H, W), np.float32))
    with pytest.raises(InputError, match=r"zipped\.npy.*not an \.npy array"):
        load_depth_maps(tmp_path / "zipped.npy", T, W, H)
    (tmp_path / "depth.exr").write_bytes(b"")
    with pytest.raises(InputError, match=r"depth\.exr.*unknown depth format"):
        load_depth_maps(tmp_path / "depth.exr", T, W, H)

    def folder(name: str, files: dict) -> object:
        f = tmp_path / name
        f.mkdir()
        for file, write in files.items():
            write(f / file)
        return f

    def png(image):
        return lambda p: cv2.imwrite(str(p), image)

    mm = np.full((H, W), 1500, np.uint16)
    cases = [
        ("rgb16", {"000001.png": png(np.dstack([mm] * 3))}, r"000001\.png.*16-bit single-channel, got 16-bit RGB"),
        ("grey8", {"000002.png": png((mm // 256).astype(np.uint8))}, r"000002\.png.*16-bit single-channel, got 8-bit grey"),
        ("pngaspect", {"000003.png": png(mm[:, :H])}, r"000003\.png: frame 3: size 12 x 12 has another aspect ratio"),
        ("npyint", {"000001.npy": lambda p: np.save(p, np.ones((H, W), np.int16))}, r"000001\.npy.*float"),
        ("npy3d", {"000002.npy": lambda p: np.save(p, np.ones((1, H, W), np.float32))},
         r"000002\.npy.*shape \(1, 12, 16\), expected \(height, width\)"),
        ("npyaspect", {"000004.npy": lambda p: np.save(p, np.ones((5, 5), np.float32))}, r"000004\.npy.*aspect ratio"),
        ("notpng", {"000001.png": lambda p: p.write_bytes(b"not an image")}, r"000001\.png.*cannot decode"),
        ("late", {"000009.npy": lambda p: np.save(p, np.ones((H, W), np.float32))}, r"000009\.npy.*frame index 9 outside"),
    ]
    for name, files, message in cases:
        with pytest.raises(InputError, match=message):
            load_depth_maps(folder(name, files), T, W, H)
    # a PNG cut short after its header: found when frame 2 is read
    truncated = tmp_path / "truncated"
    truncated.mkdir()
    cv2.imwrite(str(truncated / "000002.png"), np.random.default_rng(0).integers(1, 60000, (H, W)).astype(np.uint16))
    np.save(truncated / "000000.npy", np.ones((H, W), np.float32))
    (truncated / "000002.png").write_bytes((truncated / "000002.png").read_bytes()[:60])
    maps = load_depth_maps(truncated, T, W, H)
    assert maps[0].sum() == H * W and not maps[1].any()
    with pytest.raises(InputError, match=r"000002\.png.*cannot decode"):
        maps[2]
    with pytest.raises(InputError, match=r"000002\.png.*cannot decode"):
        np.asarray(maps)


# --- poses --------------------------------------------------------------------------------------


def _pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    m = np.eye(4)
    m[:3, :3] = q
    m[:3, 3] = rng.uniform(-1, 1, 3) + [0, 0, 2]
    return m


def test_poses_folder_npy_json(tmp_path):
    poses = np.stack([_pose(i) for i in range(T)])
    folder = tmp_path / "ob_in_cam"
    folder.mkdir()
    for t in (0, 1, 3):
        np.savetxt(folder / f"{t:06d}.txt", poses[t])
    out = load_object_poses(folder, T)
    assert out.dtype == np.float64 and out.shape == (T, 4, 4)
    np.testing.assert_allclose(out[[0, 1, 3]], poses[[0, 1, 3]], rtol=0, atol=1e-15)
    assert np.isnan(out[[2, 4]]).all()

    arr = poses[:4].copy()
    arr[1] = np.nan  # missing frame
    np.save(tmp_path / "poses.npy", arr)
    out = load_object_poses(tmp_path / "poses.npy", T)
    np.testing.assert_array_equal(out[[0, 2, 3]], poses[[0, 2, 3]])
    assert np.isnan(out[[1, 4]]).all()

    doc = {"poses": [{"frame_index": t, "camera_from_object": poses[t].tolist()} for t in (4, 2)]}
    (tmp_path / "poses.json").write_text(json.dumps(doc))
    out = load_object_poses(tmp_path / "poses.json", T)
    np.testing.assert_array_equal(out[[2, 4]], poses[[2, 4]])
    assert np.isnan(out[[0, 1, 3]]).all()


def test_pose_validation_names_file_and_frame(tmp_path):
    good = _pose(0)
    scaled = good.copy()
    scaled[:3, :3] *= 1.01
    bottom = good.copy()
    bottom[3] = [0, 0, 1, 1]
    mirror = good.copy()
    mirror[:3, 0] *= -1
    for bad, message in [(scaled, "orthonormal"), (bottom, "last row"), (mirror, "reflection")]:
        doc = {"poses": [{"frame_index": 0, "camera_from_object": good.tolist()},
                         {"frame_index": 3, "camera_from_object": bad.tolist()}]}
        (tmp_path / "p.json").write_text(json.dumps(doc))
        with pytest.raises(InputError, match=rf"p\.json: frame 3: .*{message}"):
            load_object_poses(tmp_path / "p.json", T)
    nearly = good.copy()
    nearly[:3, :3] *= 1 + 2e-4  # within 1e-3
    np.save(tmp_path / "ok.npy", nearly[None])
    assert np.isfinite(load_object_poses(tmp_path / "ok.npy", T)[0]).all()
    partial = good.copy()
    partial[0, 3] = np.nan
    np.save(tmp_path / "partial.npy", partial[None])
    with pytest.raises(InputError, match=r"partial\.npy: frame 0: .*NaN"):
        load_object_poses(tmp_path / "partial.npy", T)
    folder = tmp_path / "txt"
    folder.mkdir()
    np.savetxt(folder / "000002.txt", good[:3])
    with pytest.raises(InputError, match=r"000002\.txt.*4 x 4"):
        load_object_poses(folder, T)
    np.savetxt(folder / "000002.txt", scaled)
    with pytest.raises(InputError, match=r"000002\.txt: frame 2: .*orthonormal"):
        load_object_poses(folder, T)
    np.savetxt(folder / "000002.txt", good)
    np.savetxt(folder / "000009.txt", good)
    with pytest.raises(InputError, match=r"000009\.txt.*frame index 9"):
        load_object_poses(folder, T)
    np.save(tmp_path / "long.npy", np.stack([good] * (T + 1)))
    with pytest.raises(InputError, match=r"long\.npy.*frame index 5"):
        load_object_poses(tmp_path / "long.npy", T)
    entry = {"frame_index": 1, "camera_from_object": good.tolist()}
    (tmp_path / "dup.json").write_text(json.dumps({"poses": [entry, entry]}))
    with pytest.raises(InputError, match=r"dup\.json.*frame 1 is given twice"):
        load_object_poses(tmp_path / "dup.json", T)
    entry = {"frame_index": 1, "camera_from_object": [[1, 0], [0, 1]]}
    (tmp_path / "shape.json").write_text(json.dumps({"poses": [entry]}))
    with pytest.raises(InputError, match=r"shape\.json.*4 x 4"):
        load_object_poses(tmp_path / "shape.json", T)
