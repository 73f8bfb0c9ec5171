"""Visibility: the discrete decisions, all under `stop_gradient`.

* `zbuffer` — the z-buffer over fragment slots: for each pixel the nearest covering
  triangle (depth test on NDC z with GL_LESS; ties keep the smaller triangle index, i.e. the
  face drawn first).
* `soft_candidates` — for the soft z-buffer: every (pixel, triangle) pair whose pixel centre
  lies inside the triangle or within the cut-off radius of it, packed to the front of the
  slot array (`pack`) so the blend shades only those, plus each pixel's maximum normalised
  inverse depth (the softmax shift, exact because it cancels).

Both scan over fixed-size chunks of slots so temporaries stay `O(chunk)`; the per-pixel
outputs are `O(P)`. No gradient flows through anything here: differentiable quantities are
recomputed for the winners / candidates in `diffrast.fragments`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ._scan import chunk_starts, chunked, scan, skip_unused
from .coverage import SoftCoverage
from .fragments import make_fragments
from .raster import Slots, Triangles, covers, gather_corners, pixel_centres
from .surface import Surface, fragment_depth


def zbuffer(tris: Triangles, slots: Slots, width: int, height: int, chunk: int
            ) -> Int[Array, " P"]:
    """Index of the visible triangle at every pixel (`T`, one past the last, where none)."""
    tris = jax.lax.stop_gradient(tris)
    num_pixels = width * height
    num_tris = tris.valid.shape[0]
    xs = (chunked(slots.tri, chunk), chunked(slots.row, chunk), chunked(slots.col, chunk),
          chunked(slots.pixel, chunk), chunked(slots.valid, chunk))
    dtype = tris.area2.dtype

    def depth_key(tri, row, col, valid):
        area2 = tris.area2[tri]
        cov, e = covers(tris, tri, row, col, height)
        zc = gather_corners(tris.z, tri)
        # A sliver whose float area is 0 but whose snapped area is not: its corners' mean.
        z = jnp.where(area2 != 0, (e[0] * zc[0] + e[1] * zc[1] + e[2] * zc[2])
                      / jnp.where(area2 != 0, area2, 1), (zc[0] + zc[1] + zc[2]) / 3)
        ok = valid & cov & (z >= -1) & (z <= 1)
        return jnp.where(ok, z, jnp.inf)

    def pass_depth(zbuf, x):
        tri, row, col, pixel, valid = x
        key = depth_key(tri, row, col, valid)
        return zbuf.at[pixel].min(key, mode="drop"), key

    zbuf0 = jnp.full((num_pixels,), jnp.inf, dtype)
    starts = chunk_starts(slots, chunk)
    zbuf, keys = scan(skip_unused(pass_depth, slots.used), zbuf0, (starts, xs))

    num_faces = num_tris // 2

    def pass_winner(win, x):
        (tri, _, _, pixel, _), key = x
        best = (key < jnp.inf) & (key == zbuf.at[pixel].get(mode="fill", fill_value=-jnp.inf))
        # Depth ties go to the face drawn first: order by (face, sub-triangle), not by slot.
        # tri is in [0, 2F): no division (jnp.divmod's sign fix-ups, fused into every
        # consumer, were ~1,200 HLO instructions of a small render's gradient).
        sub = (tri >= num_faces).astype(jnp.int32)
        face = tri - sub * num_faces
        order = jnp.where(best, 2 * face + sub, num_tris)
        return win.at[pixel].min(order, mode="drop"), None

    win0 = jnp.full((num_pixels,), num_tris, jnp.int32)
    order, _ = scan(skip_unused(pass_winner, slots.used), win0, (starts, (xs, keys)))
    face, sub = order >> 1, order & 1  # order = 2·face + sub >= 0
    return jnp.where(order < num_tris, sub * num_faces + face, num_tris)


def soft_candidates(
    tris: Triangles,
    slots: Slots,
    surface: Surface,
    soft: SoftCoverage,
    chunk: int,
) -> tuple[Packed, Bool[Array, " C"], Float[Array, " P"]]:
    """The pairs within the soft cut-off, packed to the front, and each pixel's softmax shift.

    **Arguments:**

    - `tris`: the window-space triangles `[T]` (`raster.setup_triangles`).
    - `slots`: the fragment slots `[C]` (`raster.expand_fragments`), `C` a multiple of `chunk`.
    - `surface`: the shading inputs (`surface.prepare_surface`), for the fragments' depth.
    - `soft`: the coverage model (cut-off radius, depth normalisation, background depth).
    - `chunk`: slots per scan step.

    **Returns:**

    `(cands, inside[C], zmax[P])`. `cands` (`Packed`) lists the candidate slots (centre
    inside or within the cut-off radius, depth in the view volume) in slot order, packed to
    the front, so the blend pass, which skips chunks past `cands.count`, shades candidates
    only (a bounding box's corners lie outside the cut-off: at σ = 1e-4, 256², a quarter of
    the slots; at 1e-5, a third). `inside[C]` (slot order) says whether a slot's pixel centre
    is inside its triangle; `zmax` is per pixel
    `max(background_depth, max z_norm)` with `z_norm = soft.normalised_depth(depth)`. No
    gradient flows through any of them.
    """
    tris = jax.lax.stop_gradient(tris)
    width, height = soft.width, soft.height
    r2 = jax.lax.stop_gradient(soft.radius_px()) ** 2
    num_pixels = width * height
    dtype = tris.area2.dtype
    xs = (chunked(slots.tri, chunk), chunked(slots.row, chunk), chunked(slots.col, chunk),
          chunked(slots.pixel, chunk), chunked(slots.valid, chunk))

    def body(zmax, x):
        tri, row, col, pixel, valid = x
        px, py = pixel_centres(row, col, height, dtype)
        inside, _ = covers(tris, tri, row, col, height, exact=False)  # see `covers`
        frags = make_fragments(tris, tri, px, py, inside, distance=True, ndc_depth=True)
        near_enough = inside | (-frags.signed_dist2 <= r2)
        cand = valid & near_enough & (frags.z_ndc >= -1) & (frags.z_ndc <= 1)
        zn = jax.lax.stop_gradient(soft.normalised_depth(fragment_depth(surface, frags)))
        zmax = zmax.at[pixel].max(jnp.where(cand, zn, -jnp.inf), mode="drop")
        return zmax, (cand, inside)

    zmax0 = jnp.full((num_pixels,), soft.background_depth, dtype)
    zmax, (cand, inside) = scan(skip_unused(body, slots.used), jax.lax.stop_gradient(zmax0),
                                (chunk_starts(slots, chunk), xs))
    return pack(cand.reshape(-1)), inside.reshape(-1), zmax


class Packed(eqx.Module):
    """Which slots are kept, packed to the front in slot order: `index[k]` is the slot of the
    `k`-th kept one for `k < count`; past `count` the other slots follow in order (valid
    indices, whose results the user masks with `valid`).

    **Fields:** `index` `[C]` int; `count` `[]` int.
    """

    index: Int[Array, " C"]
    count: Int[Array, ""]

    def valid(self, start: Int[Array, ""], size: int) -> Bool[Array, " N"]:
        """Whether entries `start … start + size − 1` hold a kept slot."""
        return start + jnp.arange(size, dtype=jnp.int32) < self.count


def pack(keep: Bool[Array, " C"]) -> Packed:
    """The indices of the slots with `keep` set, in order, to the front (a stable partition:
    a prefix sum and one scatter, `O(C)`; the others follow in order)."""
    capacity = keep.shape[0]
    kept = prefix_count(keep)
    count = kept[-1]
    slot = jnp.arange(capacity, dtype=jnp.int32)
    # A permutation (kept slots to 0 … count − 1, the others after them), so the scatter may
    # promise unique in-bounds indices: 3× faster on XLA:CPU than dropping the others.
    dest = jnp.where(keep, kept - 1, count + slot - kept)
    index = jnp.zeros((capacity,), jnp.int32).at[dest].set(
        slot, unique_indices=True, mode="promise_in_bounds")
    return Packed(index=index, count=count)


PREFIX_BLOCK = 32


def prefix_count(flags: Bool[Array, " N"]) -> Int[Array, " N"]:
    """`cumsum(flags)` as int32, exact, in blocks: each block of `PREFIX_BLOCK` flags summed
    by an integer product with a triangular matrix of ones, the block totals the same way
    one level up (`⌈log32 N⌉` levels), each block then offset by the totals before it.

    On XLA:CPU, for 1.18 M flags (the standard soft scene's slots): 1.3 ms against 4.4 ms
    for `jnp.cumsum` and 1.1 ms for `lax.associative_scan`, whose tree of strided slices is
    ~740 HLO instructions (this: 78) and cost each soft render program 0.3–1 s of
    compilation (benchmarks/RESULTS.md, "fifth look").
    """
    def level(x):
        n = x.shape[0]
        rows = jnp.pad(x, (0, -n % PREFIX_BLOCK)).reshape(-1, PREFIX_BLOCK)
        upper = jnp.triu(jnp.ones((PREFIX_BLOCK, PREFIX_BLOCK), jnp.int32))  # [i ≤ j]
        inclusive = jax.lax.dot(rows, upper, preferred_element_type=jnp.int32)
        totals = inclusive[:, -1]
        if totals.shape[0] > 1:
            inclusive = inclusive + (level(totals) - totals)[:, None]  # totals before
        return inclusive.reshape(-1)[:n]

    return level(flags.astype(jnp.int32))
