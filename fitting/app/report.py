"""Report images drawn with NumPy and Pillow (no plotting library).

* `comparison(target, initial, fitted)` → uint8 `[H', W', 3]`: four panels
  target | initial | fitted | |fitted − target| with a label strip, small images enlarged
  (nearest neighbour) to at least 128 px high; several views stack as rows.
* `loss_plot(losses, stage_ends)` → uint8 `[H, W, 3]`: the loss per step on a log axis,
  with decade ticks, step ticks and dashed lines where annealing stages end.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

__all__ = ["comparison", "loss_plot", "to_uint8"]

_BG = (255, 255, 255)
_FG = (30, 30, 30)
_GRID = (220, 220, 220)
_LINE = (31, 119, 180)


def to_uint8(image) -> np.ndarray:
    """Float in [0, 1] (or uint8) `[H W 3|4]` → uint8 `[H W 3]` (`round(255·clip)`)."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        image = (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)
    if image.ndim != 3 or image.shape[-1] not in (3, 4):
        raise ValueError(f"to_uint8: expected an image (H, W, 3|4); got shape {image.shape}")
    return image[..., :3]


def _font():
    return ImageFont.load_default()


def _enlarge(image: np.ndarray, factor: int) -> np.ndarray:
    return np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)


def comparison(targets, initials, fitteds, *, min_height: int = 128) -> np.ndarray:
    """The comparison image (see the module docstring). Each argument is one image
    `[H W 3]` or a list of them (one per view, same order)."""
    if not isinstance(targets, (list, tuple)):
        targets, initials, fitteds = [targets], [initials], [fitteds]
    if not len(targets) == len(initials) == len(fitteds):
        raise ValueError("comparison: give as many initial and fitted images as targets")
    rows = []
    for t, i, f in zip(targets, initials, fitteds):
        t, i, f = (np.asarray(x, np.float64)[..., :3] if np.asarray(x).dtype != np.uint8
                   else np.asarray(x)[..., :3] / 255.0 for x in (t, i, f))
        if not t.shape == i.shape == f.shape:
            raise ValueError(f"comparison: image shapes differ: {t.shape}, {i.shape}, {f.shape}")
        diff = np.abs(f - t)
        factor = max(1, math.ceil(min_height / t.shape[0]))
        panels = [_enlarge(to_uint8(x), factor) for x in (t, i, f, diff)]
        gap = np.full((panels[0].shape[0], 4, 3), 255, np.uint8)
        rows.append(np.concatenate([panels[0], gap, panels[1], gap, panels[2], gap,
                                    panels[3]], axis=1))
    width = max(r.shape[1] for r in rows)
    body = np.concatenate([np.pad(r, ((0, 4), (0, width - r.shape[1]), (0, 0)),
                                  constant_values=255) for r in rows], axis=0)
    header = Image.new("RGB", (width, 16), _BG)
    draw = ImageDraw.Draw(header)
    panel_w = (rows[0].shape[1] - 12) // 4
    for k, label in enumerate(("target", "initial", "fitted", "|fitted - target|")):
        draw.text((k * (panel_w + 4) + 2, 2), label, fill=_FG, font=_font())
    return np.concatenate([np.asarray(header), body], axis=0)


def _nice_step(span: float | int, target_ticks: int = 6) -> int:
    raw = max(span / target_ticks, 1.0)
    mag = 10 ** math.floor(math.log10(raw))
    for m in (1, 2, 5, 10):
        if raw <= m * mag:
            return int(m * mag)
    return int(10 * mag)


def loss_plot(losses: Sequence[float], stage_ends: Sequence[int] = (), *, width: int = 560,
              height: int = 360, title: str = "loss 0.5*|r|^2 per step (log scale)") -> np.ndarray:
    """The loss curve image (see the module docstring)."""
    y = np.asarray([v for v in losses], np.float64)
    image = Image.new("RGB", (width, height), _BG)
    draw = ImageDraw.Draw(image)
    font = _font()
    left, right, top, bottom = 64, 16, 28, 36
    x0, x1, y0, y1 = left, width - right, top, height - bottom
    draw.text((left, 8), title, fill=_FG, font=font)
    draw.rectangle([x0, y0, x1, y1], outline=_FG)
    finite = y[np.isfinite(y) & (y > 0)]
    if finite.size == 0:
        draw.text((x0 + 10, (y0 + y1) // 2), "no loss values", fill=_FG, font=font)
        return np.asarray(image)
    lo, hi = math.floor(math.log10(finite.min())), math.ceil(math.log10(finite.max()))
    if hi == lo:
        hi = lo + 1
    n = max(len(y), 2)

    def px(i, v):
        fx = i / (n - 1)
        fy = (math.log10(max(v, 10.0**lo)) - lo) / (hi - lo)
        return x0 + fx * (x1 - x0), y1 - fy * (y1 - y0)

    decade = max(1, math.ceil((hi - lo) / 8))
    for e in range(lo, hi + 1, decade):
        _, yy = px(0, 10.0**e)
        draw.line([x0, yy, x1, yy], fill=_GRID)
        draw.text((4, yy - 6), f"1e{e}", fill=_FG, font=font)
    step = _nice_step(n - 1)
    for i in range(0, n, step):
        xx, _ = px(i, 10.0**lo)
        draw.line([xx, y1, xx, y1 + 4], fill=_FG)
        draw.text((xx - 6, y1 + 8), str(i + 1), fill=_FG, font=font)
    draw.text(((x0 + x1) // 2 - 12, height - 14), "step", fill=_FG, font=font)
    for end in stage_ends[:-1]:
        xx, _ = px(max(end - 0.5, 0), 10.0**lo)
        for yy in range(y0, y1, 8):
            draw.line([xx, yy, xx, min(yy + 4, y1)], fill=(150, 150, 150))
    points = [px(i, v) for i, v in enumerate(y) if np.isfinite(v) and v > 0]
    if len(points) > 1:
        draw.line(points, fill=_LINE, width=2)
    for p in points:
        draw.ellipse([p[0] - 2, p[1] - 2, p[0] + 2, p[1] + 2], fill=_LINE)
    return np.asarray(image)
