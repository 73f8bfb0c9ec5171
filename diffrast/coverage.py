"""The soft-coverage model (soft mode), in one place.

A pixel centre at signed squared distance `d²` (pixels², > 0 inside) from a triangle is
covered with probability `D = sigmoid(d²·s/σ)`, `s = (2/min(W, H))²` turning pixels² into
NDC units², floored at `eps` and rescaled: `(D − eps)/(1 − eps)`, 0 beyond the cut-off radius
`sqrt(σ·ln(1/eps − 1))` NDC units. `log(1 − D)` is `−softplus(d²·s/σ)`, never `log 0`. Depth
enters the softmax as `z_norm = (far − depth)/(far − near)` (1 at the near plane).
`visibility.soft_candidates` and `blend.soft_blend` both read it from a `SoftCoverage`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._numerics import ramp


def ndc_per_px(width: int, height: int) -> float:
    """NDC units per pixel, `2/min(W, H)` (the shorter image side spans [−1, 1])."""
    return 2.0 / min(width, height)


class SoftCoverage(eqx.Module):
    """The soft rasteriser's coverage and depth model for one `W × H` image.

    **Fields:**

    - `sigma`: `[]` σ, blur of the coverage (NDC units²).
    - `gamma`: `[]` γ, softmax temperature of the depth.
    - `eps`: `[]` coverage floor, in (0, 0.5).
    - `near`, `far`: `[]` the camera's planes.
    - `background_depth`: `[]` `z_norm` of the background.
    - `width`, `height`: static ints, the image size.
    """

    sigma: Float[Array, ""]
    gamma: Float[Array, ""]
    eps: Float[Array, ""]
    near: Float[Array, ""]
    far: Float[Array, ""]
    background_depth: Float[Array, ""]
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)

    def radius_px(self) -> Float[Array, ""]:
        """Cut-off radius in pixels: `sqrt(σ·ln(1/eps − 1))` NDC units times `min(W, H)/2`."""
        r_ndc = jnp.sqrt(self.sigma * jnp.log(1 / self.eps - 1))
        return r_ndc * (min(self.width, self.height) / 2)

    def coverage(self, signed_dist2: Array) -> tuple[Array, Array]:
        """`(D, log(1 − D))` for signed squared distances in pixels² (any shape)."""
        px_to_ndc2 = ndc_per_px(self.width, self.height) ** 2
        arg = signed_dist2 * px_to_ndc2 / self.sigma
        coverage = ramp(jax.nn.sigmoid(arg) - self.eps) / (1 - self.eps)
        log_uncovered = -ramp(jax.nn.softplus(arg) + jnp.log1p(-self.eps))
        return coverage, log_uncovered

    def normalised_depth(self, depth: Array) -> Array:
        """`z_norm = (far − depth)/(far − near)`: 1 at the near plane, 0 at the far plane."""
        return (self.far - depth) / (self.far - self.near)
