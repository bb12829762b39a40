"""A video's binary masks held compactly: each frame as its bounding box and the box's bits,
packed and deflated.

A 4K frame's mask is 8.3 MB as a bool array; an object covering a tenth of the frame keeps in a
few kB this way, so the object stage holds every frame's mask of a long video without growing by
W x H bytes per frame. ``MaskStack`` reads like a (T, H, W) bool array where the stage needs it:
``stack[t]`` is one frame's (H, W) mask (a new array), ``stack[idx]`` (an index array, slice or
bool mask) is (N, H, W), ``stack[t] = mask`` stores one, and ``np.asarray(stack)`` is the whole
(T, H, W) array (small videos and tests). Areas and boxes are kept per frame, so the counts the
stage asks for every frame cost no decoding.
"""

from __future__ import annotations

import zlib

import numpy as np


class MaskStack:
    """T masks of H x W px. ``area`` (T,) int64: True pixels per frame."""

    dtype = np.dtype(bool)

    def __init__(self, frames: int, height: int, width: int):
        self.shape = (int(frames), int(height), int(width))
        self.area = np.zeros(self.shape[0], np.int64)
        self._box = np.zeros((self.shape[0], 4), np.int32)  # y0, y1, x0, x1 (empty: all 0)
        self._bits: list[bytes] = [b""] * self.shape[0]

    @classmethod
    def of(cls, masks) -> "MaskStack":
        """``masks`` itself when it is a MaskStack, else the stack of a (T, H, W) array."""
        if isinstance(masks, MaskStack):
            return masks
        masks = np.asarray(masks, bool)
        if masks.ndim != 3:
            raise ValueError(f"masks must be (T, H, W), got shape {masks.shape}")
        out = cls(*masks.shape)
        for t in range(len(masks)):
            out[t] = masks[t]
        return out

    def __len__(self) -> int:
        return self.shape[0]

    @property
    def nbytes(self) -> int:
        """Bytes held by the compressed masks (not counting the per-frame arrays)."""
        return sum(len(b) for b in self._bits)

    def box(self, t: int) -> tuple[int, int, int, int] | None:
        """(y0, y1, x0, x1) bounding box of frame t's mask (end exclusive), None when empty."""
        return None if self.area[t] == 0 else tuple(int(v) for v in self._box[t])

    def crop(self, t: int) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
        """(box, (y1 - y0, x1 - x0) bool mask inside it) of frame t, None when empty."""
        box = self.box(t)
        if box is None:
            return None
        y0, y1, x0, x1 = box
        n = (y1 - y0) * (x1 - x0)
        bits = np.unpackbits(np.frombuffer(zlib.decompress(self._bits[t]), np.uint8), count=n)
        return box, bits.reshape(y1 - y0, x1 - x0).view(bool)

    def _paste(self, t: int, out: np.ndarray) -> np.ndarray:
        c = self.crop(t)
        if c is not None:
            (y0, y1, x0, x1), m = c
            out[y0:y1, x0:x1] = m
        return out

    def __getitem__(self, key):
        if isinstance(key, tuple):  # stack[t, rows, cols]: the frames, then the rest of the index
            head, rest = key[0], key[1:]
            frames = self[head]
            return frames[rest] if frames.ndim == 2 else frames[(slice(None),) + rest]
        if isinstance(key, (int, np.integer)):
            t = range(len(self))[int(key)]  # negative indices; IndexError past the end
            return self._paste(t, np.zeros(self.shape[1:], bool))
        idx = np.arange(len(self))[key]
        out = np.zeros((len(idx),) + self.shape[1:], bool)
        for i, t in enumerate(idx):
            self._paste(int(t), out[i])
        return out

    def __setitem__(self, key, mask) -> None:
        if not isinstance(key, (int, np.integer)):
            raise TypeError("a MaskStack stores one frame at a time: stack[t] = mask (H, W)")
        t = range(len(self))[int(key)]
        mask = np.asarray(mask, bool)
        if mask.shape != self.shape[1:]:
            raise ValueError(f"mask of frame {t} is {mask.shape}, the stack holds {self.shape[1:]}")
        rows = np.flatnonzero(mask.any(1))
        if rows.size == 0:
            self.area[t], self._box[t], self._bits[t] = 0, 0, b""
            return
        cols = np.flatnonzero(mask.any(0))
        y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        crop = mask[y0:y1, x0:x1]
        self.area[t] = np.count_nonzero(crop)
        self._box[t] = (y0, y1, x0, x1)
        self._bits[t] = zlib.compress(np.packbits(crop).tobytes(), 1)  # level 1: masks deflate well at any level

    def copy(self) -> "MaskStack":
        out = MaskStack(*self.shape)
        out.area, out._box, out._bits = self.area.copy(), self._box.copy(), list(self._bits)
        return out

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self[np.arange(len(self))]
        return out if dtype is None else out.astype(dtype)

    def __repr__(self) -> str:
        return f"MaskStack(shape={self.shape}, non-empty={int((self.area > 0).sum())}, {self.nbytes} bytes)"
