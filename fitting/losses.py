"""Image losses: residual vectors for least squares, scalars for minimisers.

* `rgb_residuals(rgb, target, mask)`: per-pixel colour differences `[H·W·3]`, multiplied by
  the mask (the alpha channel of an RGBA target: 1 = compare, 0 = ignore).
* `silhouette_residuals(alpha, mask)`: the rendered coverage minus the target mask `[H·W]`
  (soft mode gives these gradients at the silhouette).
* `gaussian_pyramid(image, levels)` and `pyramid_residuals(diff, levels)`: a 5-tap binomial
  blur and 2x decimation per level; the levels are concatenated coarse to fine, so the
  residual vector has a static length.
* Robust variants: `robust_residuals(r, kind, scale)` returns `r̃` with `½ r̃² = ρ(r)` (so a
  least-squares solver minimises `Σ ρ`), `robust_loss(r, kind, scale)` returns `Σ ρ(r)`.
  `kind` is `"l2"` (ρ = ½ r²), `"huber"` (quadratic up to `scale`, then linear) or `"cauchy"`
  (`ρ = ½ c² log(1 + (r/c)²)`). Both are smooth, with finite gradients at `r = 0`.
* `sum_of_squares(r)` = `½ Σ r²`, the scalar every solver's loss history reports.
* `fade_to_background(rgb, alpha, background)` = `f·rgb + (1 − f)·background` with
  `f = min(alpha / 0.5, 1)`: the colour `LossConfig(fade=True)` compares (targets for such a
  fit are formed the same way).

Shapes: images are `[H, W, C]` (top row first, like every image in diffrast), masks
`[H, W]`; residual vectors are flat.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

__all__ = [
    "ROBUST_KINDS",
    "fade_to_background",
    "rgb_residuals",
    "silhouette_residuals",
    "gaussian_pyramid",
    "pyramid_residuals",
    "robust_rho",
    "robust_residuals",
    "robust_loss",
    "sum_of_squares",
]

ROBUST_KINDS = ("l2", "huber", "cauchy")

_BINOMIAL = (1 / 16, 4 / 16, 6 / 16, 4 / 16, 1 / 16)


def _check_image(image, name: str, fn: str) -> Array:
    image = jnp.asarray(image)
    if image.ndim != 3:
        raise ValueError(f"{fn}: `{name}` must be an image of shape (H, W, C); got shape "
                         f"{image.shape}")
    return image


def _check_mask(mask, shape: tuple[int, int], fn: str) -> Array:
    mask = jnp.asarray(mask)
    if mask.shape != shape:
        raise ValueError(f"{fn}: `mask` must have shape {shape} (the image's H, W); got "
                         f"{mask.shape}")
    return mask


def rgb_residuals(rgb: Float[Array, "H W C"], target: Float[Array, "H W C"],
                  mask: Float[Array, "H W"] | None = None) -> Float[Array, " HWC"]:
    """`mask · (rgb − target)`, flattened to `[H·W·C]` (no mask: every pixel counts)."""
    rgb = _check_image(rgb, "rgb", "rgb_residuals")
    target = _check_image(target, "target", "rgb_residuals")
    if rgb.shape != target.shape:
        raise ValueError(f"rgb_residuals: `rgb` {rgb.shape} and `target` {target.shape} must "
                         f"have the same shape")
    diff = rgb - target
    if mask is not None:
        diff = diff * _check_mask(mask, rgb.shape[:2], "rgb_residuals")[..., None]
    return diff.ravel()


def silhouette_residuals(alpha: Float[Array, "H W"],
                         mask: Float[Array, "H W"]) -> Float[Array, " HW"]:
    """`alpha − mask`, flattened to `[H·W]`: rendered coverage against the target mask."""
    alpha = jnp.asarray(alpha)
    if alpha.ndim != 2:
        raise ValueError(f"silhouette_residuals: `alpha` must have shape (H, W); got "
                         f"{alpha.shape}")
    return (alpha - _check_mask(mask, alpha.shape, "silhouette_residuals")).ravel()


def _blur_axis(x: Array, axis: int) -> Array:
    """5-tap binomial blur along `axis` with edge replication (static shapes)."""
    n = x.shape[axis]
    pad = [(0, 0)] * x.ndim
    pad[axis] = (2, 2)
    xp = jnp.pad(x, pad, mode="edge")
    out = 0
    for k, w in enumerate(_BINOMIAL):
        out = out + w * jnp.take(xp, jnp.arange(k, k + n), axis=axis)
    return out


def _down(x: Float[Array, "H W C"]) -> Array:
    """Blur then keep every second row and column: `[H, W, C] -> [⌈H/2⌉, ⌈W/2⌉, C]`."""
    return _blur_axis(_blur_axis(x, 0), 1)[::2, ::2]


def gaussian_pyramid(image: Float[Array, "H W C"], levels: int) -> list[Array]:
    """`[image, down(image), down²(image), …]`, `levels` images, finest first."""
    image = _check_image(image, "image", "gaussian_pyramid")
    if not isinstance(levels, int) or isinstance(levels, bool) or levels < 1:
        raise ValueError(f"gaussian_pyramid: `levels` must be a positive int; got {levels!r}")
    out = [image]
    for _ in range(levels - 1):
        out.append(_down(out[-1]))
    return out


def pyramid_residuals(diff: Float[Array, "H W C"], levels: int,
                      level_weights=None) -> Float[Array, " N"]:
    """Gaussian-pyramid levels of an image difference, concatenated **coarse to fine**.

    The pyramid is linear, so `pyramid(render) − pyramid(target) = pyramid(diff)`.
    `level_weights` (length `levels`, finest first; default: `2^k` for level `k`, which gives
    every level about the same total weight since a level has 4x fewer pixels) scale each
    level. The length is `Σ_k ⌈H/2^k⌉·⌈W/2^k⌉·C` (static).
    """
    pyr = gaussian_pyramid(diff, levels)
    if level_weights is None:
        level_weights = [2.0**k for k in range(levels)]
    if len(level_weights) != levels:
        raise ValueError(f"pyramid_residuals: `level_weights` needs {levels} entries; got "
                         f"{len(level_weights)}")
    parts = [w * p.ravel() for w, p in zip(level_weights, pyr)]
    return jnp.concatenate(parts[::-1])


def _check_kind(kind: str, fn: str) -> None:
    if kind not in ROBUST_KINDS:
        raise ValueError(f"{fn}: `kind` must be one of {ROBUST_KINDS}; got {kind!r}")


def robust_rho(r: Array, kind: str = "l2", scale=0.1) -> Array:
    """Element-wise `ρ(r)`: l2 `½r²`; huber `½r²` for `|r| ≤ δ`, else `δ(|r| − δ/2)`;
    cauchy `½c²·log(1 + (r/c)²)` (`δ`, `c` = `scale`)."""
    _check_kind(kind, "robust_rho")
    if kind == "l2":
        return 0.5 * r * r
    if kind == "huber":
        a = jnp.abs(r)
        return jnp.where(a <= scale, 0.5 * r * r, scale * (a - 0.5 * scale))
    return 0.5 * scale * scale * jnp.log1p((r / scale) ** 2)


def _root_weight(r: Float[ArrayLike, "*shape"], kind: str, scale) -> Float[Array, "*shape"]:
    """`w(r) = sqrt(2ρ(r))/|r|`, a smooth function with `w(0) = 1` (double where)."""
    if kind == "huber":
        a = jnp.abs(r)
        big = a > scale
        a_safe = jnp.where(big, a, 2 * scale)
        return jnp.where(big, jnp.sqrt(scale * (2 * a_safe - scale)) / a_safe, 1.0)
    x = (r / scale) ** 2  # cauchy: 2ρ/r² = log1p(x)/x
    small = x < 1e-3
    x_safe = jnp.where(small, 1.0, x)
    ratio = jnp.where(small, 1 - x / 2 + x * x / 3, jnp.log1p(x_safe) / x_safe)
    return jnp.sqrt(ratio)


def robust_residuals(
    r: Float[ArrayLike, "*shape"], kind: str = "l2", scale=0.1
) -> Float[ArrayLike, "*shape"]:
    """Reweighted residuals `r̃ = r·sqrt(2ρ(r))/|r|`, so `½ Σ r̃² = Σ ρ(r)` (for least squares)."""
    _check_kind(kind, "robust_residuals")
    if kind == "l2":
        return r
    return r * _root_weight(r, kind, scale)


def robust_loss(r: Array, kind: str = "l2", scale=0.1) -> Array:
    """`Σ ρ(r)`, the scalar loss for minimisers (equal to `sum_of_squares(robust_residuals)`)."""
    return jnp.sum(robust_rho(r, kind, scale))


def sum_of_squares(r: Array) -> Array:
    """`½ Σ r²` (the loss least-squares solvers minimise)."""
    return 0.5 * jnp.sum(r * r)


FADE_ALPHA = 0.5


def fade_to_background(rgb: Float[Array, "H W 3"], alpha: Float[Array, "H W"],
                       background) -> Float[Array, "H W 3"]:
    """`f·rgb + (1 − f)·background`, `f = min(alpha / 0.5, 1)` (see the module docstring)."""
    f = jnp.clip(jnp.asarray(alpha)[..., None] / FADE_ALPHA, 0, 1)
    return f * rgb + (1 - f) * jnp.asarray(background, f.dtype)
