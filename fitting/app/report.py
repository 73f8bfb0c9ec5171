"""Report images: the comparison panels (NumPy and Pillow) and the loss curve (matplotlib).

* `comparison(target, initial, fitted, exposure=1, gamma=1)` → uint8 `[H', W', 3]`: four
  panels target | initial | fitted | |fitted − target| with a label strip, small images
  enlarged (nearest neighbour) to at least 128 px high; several views stack as rows.
* `display(image, exposure, gamma)`: the display mapping of report images,
  `clip(exposure · x, 0, 1) ** (1 / gamma)`; `auto_exposure(targets)` the exposure that maps
  the 99th percentile of the targets to 1. Linear data (16-bit photos, HDR-ish renders) is
  mostly dark when written as is; exposure `auto` and gamma 2.2 (roughly sRGB) make it
  visible. This is for the eye only: residuals, fits and the `*_view{k}.png` renders never
  pass through it.
* `loss_plot(losses, stage_ends)` → uint8 `[H, W, 3]`: the loss per step on a log axis
  (matplotlib), with dashed lines where annealing stages end.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

import diffrast as dr

__all__ = ["comparison", "loss_plot", "to_uint8", "display", "auto_exposure",
           "AUTO_PERCENTILE"]

AUTO_PERCENTILE = 99.0

_BG = (255, 255, 255)
_FG = (30, 30, 30)


def to_uint8(image) -> np.ndarray:
    """Float in [0, 1] (or uint8) `[H W 3|4]` → uint8 `[H W 3]` (`diffrast.to_uint8`)."""
    image = np.asarray(image)
    return (image if image.dtype == np.uint8 else dr.to_uint8(image))[..., :3]


def display(image, exposure: float = 1.0, gamma: float = 1.0) -> np.ndarray:
    """`clip(exposure · image, 0, 1) ** (1 / gamma)` (float64; uint8 input is read as /255).

    **Arguments:**

    - `image`: `[H W C]` float (linear values) or uint8.
    - `exposure`: scale before clipping, > 0 (1: as is; see `auto_exposure`).
    - `gamma`: display gamma, > 0 (1: linear; 2.2: roughly sRGB encoding of linear data).

    **Returns:** the display values in [0, 1].
    """
    for name, v in (("exposure", exposure), ("gamma", gamma)):
        if not (math.isfinite(float(v)) and float(v) > 0):
            raise ValueError(f"display({name}=...) must be a finite number > 0; got {v!r}")
    image = np.asarray(image)
    x = image / 255.0 if image.dtype == np.uint8 else np.asarray(image, np.float64)
    x = np.clip(x * float(exposure), 0.0, 1.0)
    return x if float(gamma) == 1.0 else x ** (1.0 / float(gamma))


def auto_exposure(targets, percentile: float = AUTO_PERCENTILE) -> float:
    """The exposure that maps the `percentile`-th percentile of the targets' values (all
    views, pixels and channels; uint8 read as /255) to 1; 1.0 when that value is not > 0.

    **Arguments:**

    - `targets`: one image `[H W C]` or a sequence of them.
    - `percentile`: in (0, 100].

    **Returns:** the exposure, a float > 0.
    """
    if not 0 < percentile <= 100:
        raise ValueError(f"auto_exposure(percentile=...) must be in (0, 100]; got {percentile!r}")
    if not isinstance(targets, (list, tuple)):
        targets = [targets]
    values = [(np.asarray(t)[..., :3] / 255.0 if np.asarray(t).dtype == np.uint8
               else np.asarray(t, np.float64)[..., :3]).ravel() for t in targets]
    values = np.concatenate(values) if values else np.zeros(1)
    values = values[np.isfinite(values)]
    top = float(np.percentile(values, percentile)) if values.size else 0.0
    return 1.0 / top if top > 0 else 1.0


def _font():
    return ImageFont.load_default()


def _enlarge(image: np.ndarray, factor: int) -> np.ndarray:
    return np.repeat(np.repeat(image, factor, axis=0), factor, axis=1)


def comparison(targets, initials, fitteds, *, min_height: int = 128, exposure: float = 1.0,
               gamma: float = 1.0) -> np.ndarray:
    """The comparison image (see the module docstring). Each of `targets`, `initials`,
    `fitteds` is one image `[H W 3]` or a list of them (one per view, same order); every panel,
    the difference included, is shown through `display(·, exposure, gamma)`."""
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
        panels = [_enlarge(to_uint8(display(x, exposure, gamma)), factor)
                  for x in (t, i, f, diff)]
        gap = np.full((panels[0].shape[0], 4, 3), 255, np.uint8)
        rows.append(np.concatenate([panels[0], gap, panels[1], gap, panels[2], gap,
                                    panels[3]], axis=1))
    width = max(r.shape[1] for r in rows)
    body = np.concatenate([np.pad(r, ((0, 4), (0, width - r.shape[1]), (0, 0)),
                                  constant_values=255) for r in rows], axis=0)
    mapped = float(exposure) != 1.0 or float(gamma) != 1.0
    header = Image.new("RGB", (width, 28 if mapped else 16), _BG)
    draw = ImageDraw.Draw(header)
    panel_w = (rows[0].shape[1] - 12) // 4
    for k, label in enumerate(("target", "initial", "fitted", "|fitted - target|")):
        draw.text((k * (panel_w + 4) + 2, 2), label, fill=_FG, font=_font())
    if mapped:
        draw.text((2, 14), f"shown with exposure x{float(exposure):.3g}, gamma "
                           f"{float(gamma):g} (display only)", fill=_FG, font=_font())
    return np.concatenate([np.asarray(header), body], axis=0)


def loss_plot(losses: Sequence[float], stage_ends: Sequence[int] = (), *, width: int = 560,
              height: int = 360, title: str = "loss ½‖r‖² per step") -> np.ndarray:
    """The loss curve (matplotlib, log axis, dashed lines where annealing stages end) as an
    RGB uint8 image `[height, width, 3]`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    y = np.asarray(list(losses), np.float64)
    fig = Figure(figsize=(width / 100, height / 100), dpi=100)
    ax = fig.add_subplot()
    steps = np.arange(1, len(y) + 1)
    good = np.isfinite(y) & (y > 0)
    if good.any():
        ax.semilogy(steps[good], y[good], "o-", color="#1f77b4", markersize=3, linewidth=1.5)
    else:
        ax.text(0.5, 0.5, "no loss values", ha="center", va="center", transform=ax.transAxes)
    for end in list(stage_ends)[:-1]:
        ax.axvline(end + 0.5, color="0.6", linestyle="--", linewidth=1)
    ax.set_xlabel("step")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="major", color="0.88")
    fig.tight_layout()
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
