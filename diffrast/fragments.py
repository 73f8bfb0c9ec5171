"""Differentiable fragment quantities, recomputed from the vertices for selected pairs only.

Visibility (`diffrast.visibility`) decides *which* (pixel, triangle) pairs matter, under
`stop_gradient`. This module recomputes, for exactly those pairs, everything that carries
gradients: screen-space and perspective-correct barycentrics (mapped back to the original,
unclipped face), NDC depth, and the signed distance from the pixel centre to the triangle.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._numerics import safe_divide
from .raster import Triangles, edge_functions


class Fragments(eqx.Module):
    """Per-pair geometry. `N` pairs; `face` indexes the original mesh faces.

    **Fields:** `face` Int[N], `bary` Float[N 3] perspective-correct barycentrics over the
    original face (clamped onto the triangle for pixels outside it), `z_ndc` Float[N],
    `inside` Bool[N] (pixel centre inside the triangle), `dist2` Float[N] squared distance in
    pixels from the pixel centre to the triangle (0 inside… see `signed_dist2`),
    `signed_dist2` Float[N]: `+d²` inside, `−d²` outside, where `d` is the distance to the
    triangle's boundary.
    """

    face: Int[Array, " N"]
    bary: Float[Array, "N 3"]
    z_ndc: Float[Array, " N"]
    inside: Bool[Array, " N"]
    signed_dist2: Float[Array, " N"]


def _segment_dist2(p, a, b):
    """Squared distance from points `p` [N,2] to segments `a→b` [N,2] (zero-length safe)."""
    e = b - a
    len2 = jnp.sum(e * e, axis=-1)
    t = jnp.clip(safe_divide(jnp.sum((p - a) * e, axis=-1), len2), 0, 1)
    q = a + t[:, None] * e - p
    return jnp.sum(q * q, axis=-1)


def make_fragments(
    tris: Triangles,
    tri: Int[Array, " N"],
    p: Float[Array, "N 2"],
    inside: Bool[Array, " N"],
    with_distance: bool,
) -> Fragments:
    """Recompute the fragment geometry of triangles `tri` at window points `p`.

    `inside` is the (discrete) coverage decision from visibility; it selects between the
    interior barycentrics and the clamped ones used for soft-edge pixels outside the triangle.
    With `with_distance=False` (hard rendering) the distance is not computed (zeros).
    """
    xy = tris.xy[tri]
    area2 = tris.area2[tri]
    lam = safe_divide(edge_functions(xy, p), area2[:, None])  # screen-space barycentrics
    # Outside the triangle (soft edges) interpolate at the nearest point's barycentrics,
    # approximated by clamping to the simplex (SoftRas does the same).
    lam_c = jnp.maximum(lam, 0)
    lam_c = safe_divide(lam_c, jnp.sum(lam_c, axis=-1, keepdims=True))
    lam = jnp.where(inside[:, None], lam, lam_c)
    z_ndc = jnp.sum(lam * tris.z[tri], axis=-1)
    q = safe_divide(lam, tris.w[tri])
    b_sub = safe_divide(q, jnp.sum(q, axis=-1, keepdims=True))
    bary = jnp.sum(b_sub[:, :, None] * tris.weights[tri], axis=1)  # no tiny batched dots
    if with_distance:
        d2 = jnp.minimum(
            jnp.minimum(_segment_dist2(p, xy[:, 0], xy[:, 1]), _segment_dist2(p, xy[:, 1], xy[:, 2])),
            _segment_dist2(p, xy[:, 2], xy[:, 0]),
        )
        signed = jnp.where(inside, d2, -d2)
    else:
        signed = jnp.zeros_like(z_ndc)
    return Fragments(face=tri // 2, bary=bary, z_ndc=z_ndc, inside=inside, signed_dist2=signed)


def interpolate(
    attributes: Float[Array, "V C"], faces: Int[Array, "F 3"], frags: Fragments
) -> Float[Array, "N C"]:
    """Interpolate per-vertex `attributes` at the fragments (perspective-correct)."""
    corner = attributes[faces[frags.face]]  # [N, 3, C]
    return jnp.sum(frags.bary[:, :, None] * corner, axis=1)


def select(mask: Bool[Array, " N"], x: Array, fill=0) -> Array:
    """`x` where `mask`, else `fill` (broadcast over trailing axes)."""
    return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, fill)
