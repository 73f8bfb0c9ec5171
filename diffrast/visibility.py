"""Visibility: the discrete decisions, all under `stop_gradient`.

* `zbuffer` — the lecture's z-buffer over fragment slots: for each pixel the nearest covering
  triangle (depth test on NDC z with GL_LESS; ties keep the smaller triangle index, i.e. the
  face drawn first).
* `soft_candidates` — for the soft z-buffer: every (pixel, triangle) pair whose pixel centre
  lies inside the triangle or within the cut-off radius of it, plus each pixel's maximum
  normalised inverse depth (the softmax shift, exact because it cancels).

Both scan over fixed-size chunks of slots so temporaries stay `O(chunk)`; the per-pixel
outputs are `O(P)`. No gradient flows through anything here: differentiable quantities are
recomputed for the winners / candidates in `diffrast.fragments`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .fragments import make_fragments
from .raster import Slots, Triangles, covers, pixel_centres


def chunked(x: Array, chunk: int) -> Array:
    """Reshape a `[C, ...]` slot array to `[C // chunk, chunk, ...]`."""
    return x.reshape((x.shape[0] // chunk, chunk) + x.shape[1:])


def zbuffer(tris: Triangles, slots: Slots, width: int, height: int, chunk: int
            ) -> Int[Array, " P"]:
    """Index of the visible triangle at every pixel (`T`, one past the last, where none)."""
    tris = jax.lax.stop_gradient(tris)
    num_pixels = width * height
    num_tris = tris.valid.shape[0]
    xs = (chunked(slots.tri, chunk), chunked(slots.row, chunk), chunked(slots.col, chunk),
          chunked(slots.pixel, chunk), chunked(slots.valid, chunk))
    dtype = tris.xy.dtype

    def depth_key(tri, row, col, valid):
        p = pixel_centres(row, col, height, dtype)
        cov, e = covers(tris.xy[tri], tris.area2[tri], p)
        z = jnp.sum(e * tris.z[tri], axis=-1) / tris.area2[tri]
        ok = valid & cov & (z >= -1) & (z <= 1)
        return jnp.where(ok, z, jnp.inf)

    def pass_depth(zbuf, x):
        tri, row, col, pixel, valid = x
        key = depth_key(tri, row, col, valid)
        return zbuf.at[pixel].min(key, mode="drop"), key

    zbuf0 = jnp.full((num_pixels,), jnp.inf, dtype)
    zbuf, keys = jax.lax.scan(pass_depth, zbuf0, xs)

    def pass_winner(win, x):
        (tri, _, _, pixel, _), key = x
        best = (key < jnp.inf) & (key == zbuf.at[pixel].get(mode="fill", fill_value=-jnp.inf))
        return win.at[pixel].min(jnp.where(best, tri, num_tris), mode="drop"), None

    win0 = jnp.full((num_pixels,), num_tris, jnp.int32)
    winner, _ = jax.lax.scan(pass_winner, win0, (xs, keys))
    return winner


def soft_candidates(
    tris: Triangles,
    slots: Slots,
    width: int,
    height: int,
    chunk: int,
    radius_px: Float[Array, ""],
    depth_of,
    background_depth: Float[Array, ""],
) -> tuple[Bool[Array, " C"], Bool[Array, " C"], Float[Array, " P"]]:
    """Pairs within the soft cut-off, their inside flags, and each pixel's softmax shift.

    `depth_of(frags)` returns the normalised inverse depth `z_norm ∈ [0, 1]` (1 at the near
    plane) of fragments; the shift is `max(background_depth, max z_norm)` per pixel.
    """
    tris = jax.lax.stop_gradient(tris)
    r2 = jax.lax.stop_gradient(radius_px) ** 2
    num_pixels = width * height
    dtype = tris.xy.dtype
    xs = (chunked(slots.tri, chunk), chunked(slots.row, chunk), chunked(slots.col, chunk),
          chunked(slots.pixel, chunk), chunked(slots.valid, chunk))

    def body(zmax, x):
        tri, row, col, pixel, valid = x
        p = pixel_centres(row, col, height, dtype)
        inside, _ = covers(tris.xy[tri], tris.area2[tri], p)
        frags = make_fragments(tris, tri, p, inside, with_distance=True)
        near_enough = inside | (-frags.signed_dist2 <= r2)
        cand = valid & near_enough & (frags.z_ndc >= -1) & (frags.z_ndc <= 1)
        zn = jax.lax.stop_gradient(depth_of(frags))
        zmax = zmax.at[pixel].max(jnp.where(cand, zn, -jnp.inf), mode="drop")
        return zmax, (cand, inside)

    zmax0 = jnp.full((num_pixels,), background_depth, dtype)
    zmax, (cand, inside) = jax.lax.scan(body, jax.lax.stop_gradient(zmax0), xs)
    return cand.reshape(-1), inside.reshape(-1), zmax
