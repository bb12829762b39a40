"""Small inline SVG plots for the HTML report (no plotting library, no scripts)."""

from __future__ import annotations

import html
import math

import numpy as np

BAR = "#4a7bd0"
AXIS = "#555"


def _fmt(x: float) -> str:
    if x == 0 or not math.isfinite(x):
        return "0" if x == 0 else str(x)
    mag = abs(x)
    return f"{x:.0f}" if mag >= 100 else f"{x:.1f}" if mag >= 10 else f"{x:.2f}" if mag >= 0.1 else f"{x:.3g}"


def histogram(values, title: str, unit: str = "", bins: int = 20, width: int = 320, height: int = 170) -> str:
    """An SVG histogram of ``values`` (nulls and non-finite values left out), with its count,
    median and range. Booleans give a two-bar chart (false / true)."""
    vals = [v for v in values if v is not None]
    esc = html.escape
    head = (f'<svg xmlns="http://www.w3.org/2000/svg" class="hist" width="{width}" height="{height}" '
            f'viewBox="0 0 {width} {height}" role="img" aria-label="{esc(title)}">'
            f'<text x="4" y="14" font-size="12" font-weight="bold">{esc(title)}</text>')
    if not vals:
        return head + f'<text x="4" y="{height // 2}" font-size="12" fill="{AXIS}">no values</text></svg>'
    left, top, bottom = 8, 24, height - 30
    plot_w = width - 2 * left
    if all(isinstance(v, (bool, np.bool_)) for v in vals):
        counts = [sum(not v for v in vals), sum(bool(v) for v in vals)]
        labels = ["false", "true"]
    else:
        x = np.asarray(vals, np.float64)
        x = x[np.isfinite(x)]
        if not len(x):
            return head + f'<text x="4" y="{height // 2}" font-size="12" fill="{AXIS}">no finite values</text></svg>'
        lo, hi = float(x.min()), float(x.max())
        if hi <= lo:
            hi = lo + (abs(lo) * 0.01 or 1.0)
        counts, edges = np.histogram(x, bins=bins, range=(lo, hi))
        counts = counts.tolist()
        labels = None
    peak = max(counts) or 1
    n = len(counts)
    bw = plot_w / n
    parts = [head]
    for i, c in enumerate(counts):
        h = (bottom - top) * c / peak
        parts.append(f'<rect x="{left + i * bw + 1:.1f}" y="{bottom - h:.1f}" width="{max(bw - 2, 1):.1f}" '
                     f'height="{h:.1f}" fill="{BAR}"><title>{c}</title></rect>')
    parts.append(f'<line x1="{left}" y1="{bottom}" x2="{left + plot_w}" y2="{bottom}" stroke="{AXIS}"/>')
    if labels:
        for i, (lab, c) in enumerate(zip(labels, counts)):
            cx = left + (i + 0.5) * bw
            parts.append(f'<text x="{cx:.1f}" y="{bottom + 14}" font-size="11" text-anchor="middle">{lab} ({c})</text>')
        caption = f"n = {len(vals)}"
    else:
        u = f" {esc(unit)}" if unit else ""
        parts.append(f'<text x="{left}" y="{bottom + 14}" font-size="11">{_fmt(lo)}</text>')
        parts.append(f'<text x="{left + plot_w}" y="{bottom + 14}" font-size="11" text-anchor="end">{_fmt(hi)}{u}</text>')
        caption = f"n = {len(x)}, median {_fmt(float(np.median(x)))}{u}"
    parts.append(f'<text x="{left}" y="{height - 3}" font-size="11" fill="{AXIS}">{caption}</text></svg>')
    return "".join(parts)
