import numpy as np
import pytest

from hahoi_batch.perception.mask_stack import MaskStack


def _masks(T=6, H=37, W=53, seed=0):
    rng = np.random.default_rng(seed)
    masks = rng.random((T, H, W)) < 0.3
    masks[2] = False  # an empty frame
    masks[4] = False
    masks[4, 5:9, 40:53] = True  # a box at the right border
    return masks


def test_round_trip_and_indexing_read_like_the_array():
    masks = _masks()
    s = MaskStack.of(masks)
    assert s.shape == masks.shape and len(s) == 6 and s.dtype == bool
    np.testing.assert_array_equal(np.asarray(s), masks)
    for t in range(6):
        np.testing.assert_array_equal(s[t], masks[t])
    np.testing.assert_array_equal(s[-1], masks[-1])
    np.testing.assert_array_equal(s[[3, 0, 3]], masks[[3, 0, 3]])
    np.testing.assert_array_equal(s[1:5:2], masks[1:5:2])
    np.testing.assert_array_equal(s[masks.any((1, 2))], masks[masks.any((1, 2))])
    np.testing.assert_array_equal(s[4, 5:9, 40:], masks[4, 5:9, 40:])
    np.testing.assert_array_equal(s[:, ::2, ::3], masks[:, ::2, ::3])
    np.testing.assert_array_equal(s.area, masks.reshape(6, -1).sum(1))
    assert s.box(2) is None and s.crop(2) is None
    assert s.box(4) == (5, 9, 40, 53)
    (y0, y1, x0, x1), crop = s.crop(4)
    assert crop.shape == (4, 13) and crop.all()
    with pytest.raises(IndexError):
        s[6]


def test_writes_are_per_frame_and_copies_are_independent():
    masks = _masks()
    s = MaskStack.of(masks)
    c = s.copy()
    c[0] = np.zeros(masks.shape[1:], bool)
    c[2] = masks[1]
    c[3] &= masks[5]  # augmented assignment reads the frame, then stores it
    np.testing.assert_array_equal(np.asarray(s), masks)  # the original is untouched
    np.testing.assert_array_equal(c[0], np.zeros_like(masks[0]))
    np.testing.assert_array_equal(c[2], masks[1])
    np.testing.assert_array_equal(c[3], masks[3] & masks[5])
    assert c.area[0] == 0 and c.area[2] == masks[1].sum()
    with pytest.raises(ValueError, match="frame 1"):
        c[1] = np.zeros((3, 3), bool)
    with pytest.raises(TypeError):
        c[0:2] = masks[:2]
    with pytest.raises(ValueError):
        MaskStack.of(np.zeros((4, 4), bool))


def test_a_4k_object_mask_keeps_in_a_few_kilobytes():
    """The point of the stack: a 4K frame's mask is 8.3 MB as bool, a tenth of the frame's area
    as an ellipse keeps in well under 10 kB."""
    H, W = 2160, 3840
    s = MaskStack(3, H, W)
    yy, xx = np.ogrid[:H, :W]
    blob = ((yy - 1200) / 450.0) ** 2 + ((xx - 1900) / 600.0) ** 2 < 1
    for t in range(3):
        s[t] = np.roll(blob, 40 * t, axis=1)
    assert s.nbytes < 3 * 10_000
    np.testing.assert_array_equal(s[2], np.roll(blob, 80, axis=1))
    assert s.area[0] == blob.sum()
