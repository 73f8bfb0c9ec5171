"""Triangle setup and fragment slots: which pixels each triangle may touch, with static shapes.

Pipeline position: after the transforms and near-plane clipping, before visibility.

* `setup_triangles` turns clip-space vertices into window-space sub-triangles (`T = 2F`
  slots, see `diffrast.clip`), differentiably, with a validity mask: clipped away, degenerate
  (zero area), back-facing when culling, or wholly beyond the far plane.
* `pixel_bounds` gives each triangle's bounding box of candidate pixel centres, widened by the
  soft cut-off radius (discrete, under `stop_gradient`).
* `expand_fragments` lays every candidate (pixel, triangle) pair of all boxes end to end into
  one buffer of static `capacity` ("fragment slots"). Cost and memory are
  `O(F + Σ box areas)` — never pixels × faces. When the boxes need more slots than the buffer
  holds, `overflow` is set and the caller raises (or re-plans); nothing is dropped silently.
* `edge_functions` / `covers` evaluate the pixel-centre coverage test with a top-left fill rule,
  so an edge shared by two triangles is drawn exactly once (watertight, as in OpenGL).

Window coordinates are OpenGL's (origin bottom-left, pixel centres at +0.5); fragment slots
store image-space pixels `(row, col)` with row 0 at the **top**, so pixel `(row, col)` has its
centre at window `(col + 0.5, H − row − 0.5)`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .clip import clip_near


class Triangles(eqx.Module):
    """Window-space sub-triangles (`T = 2F`; slot `t` belongs to original face `t // 2`).

    **Fields:** `xy` Float[T 3 2] window coordinates, `z` Float[T 3] NDC depth,
    `w` Float[T 3] clip w (1 for orthographic), `weights` Float[T 3 3] barycentric weights of
    each sub-triangle vertex over the original face, `area2` Float[T] twice the signed window
    area (> 0 for counter-clockwise = front-facing), `valid` Bool[T].
    """

    xy: Float[Array, "T 3 2"]
    z: Float[Array, "T 3"]
    w: Float[Array, "T 3"]
    weights: Float[Array, "T 3 3"]
    area2: Float[Array, " T"]
    valid: Bool[Array, " T"]

    @property
    def face(self) -> Int[Array, " T"]:
        return jnp.arange(self.valid.shape[0], dtype=jnp.int32) // 2


def setup_triangles(
    clip_vertices: Float[Array, "V 4"],
    faces: Int[Array, "F 3"],
    width: int,
    height: int,
    cull_backfaces: bool,
) -> Triangles:
    """Clip, divide and map to the window every face (differentiable in `clip_vertices`)."""
    cf = clip_vertices[faces]  # [F, 3, 4]
    weights, clip_valid = clip_near(cf)
    sub = jnp.sum(weights[..., None] * cf[:, None, None, :, :], axis=-2).reshape(-1, 3, 4)
    weights = weights.reshape(-1, 3, 3)
    clip_valid = clip_valid.reshape(-1)
    w = sub[..., 3]
    w_ok = jnp.all(jax.lax.stop_gradient(w) > 0, axis=-1)
    w_safe = jnp.where(w_ok[:, None], w, 1)
    ndc = sub[..., :3] / w_safe[..., None]
    x = (ndc[..., 0] + 1) * (width / 2)
    y = (ndc[..., 1] + 1) * (height / 2)
    xy = jnp.stack([x, y], axis=-1)
    z = ndc[..., 2]
    area2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    a2 = jax.lax.stop_gradient(area2)
    valid = clip_valid & w_ok & (a2 != 0) & ~jnp.all(jax.lax.stop_gradient(z) > 1, axis=-1)
    if cull_backfaces:
        valid = valid & (a2 > 0)
    return Triangles(xy=xy, z=z, w=w_safe, weights=weights, area2=area2, valid=valid)


class Bounds(eqx.Module):
    """Per-triangle box of candidate pixels: rows `row0 … row0+rows−1`, cols likewise."""

    row0: Int[Array, " T"]
    col0: Int[Array, " T"]
    rows: Int[Array, " T"]
    cols: Int[Array, " T"]

    @property
    def count(self) -> Int[Array, " T"]:
        return self.rows * self.cols


def pixel_bounds(tris: Triangles, width: int, height: int, radius_px) -> Bounds:
    """Pixels whose centre lies within `radius_px` of each valid triangle's bounding box."""
    xy = jax.lax.stop_gradient(tris.xy)
    r = jax.lax.stop_gradient(radius_px)
    lo = jnp.min(xy, axis=1) - r
    hi = jnp.max(xy, axis=1) + r
    # Column c has its centre at x = c + 0.5; window row j at y = j + 0.5; image row = H-1-j.
    c_lo = jnp.ceil(jnp.clip(lo[:, 0] - 0.5, -1, width))
    c_hi = jnp.floor(jnp.clip(hi[:, 0] - 0.5, -1, width))
    j_lo = jnp.ceil(jnp.clip(lo[:, 1] - 0.5, -1, height))
    j_hi = jnp.floor(jnp.clip(hi[:, 1] - 0.5, -1, height))
    c_lo = jnp.maximum(c_lo, 0).astype(jnp.int32)
    c_hi = jnp.minimum(c_hi, width - 1).astype(jnp.int32)
    j_lo = jnp.maximum(j_lo, 0).astype(jnp.int32)
    j_hi = jnp.minimum(j_hi, height - 1).astype(jnp.int32)
    cols = jnp.where(tris.valid, jnp.maximum(c_hi - c_lo + 1, 0), 0)
    rows = jnp.where(tris.valid, jnp.maximum(j_hi - j_lo + 1, 0), 0)
    return Bounds(row0=(height - 1 - j_hi).astype(jnp.int32), col0=c_lo, rows=rows, cols=cols)


class Slots(eqx.Module):
    """Fragment slots: slot `k` pairs triangle `tri[k]` with image pixel `pixel[k]`.

    `pixel = row · W + col`; unused slots have `valid = False` (and `pixel = P`, a dump index
    that scatters drop). `needed` is the number of slots the boxes asked for (a float, so a
    count beyond the int32 range is still reported), `overflow` whether it exceeded capacity.
    """

    tri: Int[Array, " C"]
    pixel: Int[Array, " C"]
    row: Int[Array, " C"]
    col: Int[Array, " C"]
    valid: Bool[Array, " C"]
    needed: Float[Array, ""]
    overflow: Bool[Array, ""]


def expand_fragments(bounds: Bounds, width: int, height: int, capacity: int) -> Slots:
    """Lay out all boxes' pixels in `capacity` slots (discrete bookkeeping, no gradients)."""
    counts = bounds.count
    needed = jnp.sum(counts.astype(jnp.float32))
    ends = jnp.cumsum(counts)
    starts = ends - counts
    total = ends[-1] if counts.shape[0] else jnp.int32(0)
    t_ids = jnp.arange(counts.shape[0], dtype=jnp.int32)
    where_start = jnp.where(counts > 0, starts, capacity)
    marker = jnp.full((capacity,), -1, jnp.int32).at[where_start].max(t_ids, mode="drop")
    tri = jax.lax.cummax(marker)
    k = jnp.arange(capacity, dtype=jnp.int32)
    valid = (k < total) & (tri >= 0)
    tri = jnp.maximum(tri, 0)
    local = k - starts[tri]
    cols = jnp.maximum(bounds.cols[tri], 1)
    row = bounds.row0[tri] + local // cols
    col = bounds.col0[tri] + local % cols
    valid = valid & (row < height) & (col < width)
    pixel = jnp.where(valid, row * width + col, width * height)
    return Slots(tri=tri, pixel=pixel, row=row, col=col, valid=valid, needed=needed,
                 overflow=needed > capacity)


def pixel_centres(row: Int[Array, " N"], col: Int[Array, " N"], height: int, dtype):
    """Window coordinates of image pixels `(row, col)`: `(col + 0.5, H − row − 0.5)`."""
    return jnp.stack([col.astype(dtype) + 0.5, (height - row).astype(dtype) - 0.5], axis=-1)


def edge_functions(xy: Float[Array, "N 3 2"], p: Float[Array, "N 2"]) -> Float[Array, "N 3"]:
    """`E_i(p)`: twice the signed area of `(v_{i+1}, v_{i+2}, p)`; `Σ E_i = area2`.

    `E_i / area2` are the screen-space barycentric coordinates of `p`.
    """
    a = jnp.roll(xy, -1, axis=1)  # v_{i+1}
    b = jnp.roll(xy, -2, axis=1)  # v_{i+2}
    d = p[:, None, :] - a
    e = b - a
    return e[..., 0] * d[..., 1] - e[..., 1] * d[..., 0]


def covers(xy: Float[Array, "N 3 2"], area2: Float[Array, " N"], p: Float[Array, "N 2"]):
    """Pixel-centre coverage with a top-left fill rule (either winding).

    Returns `(covered, edges)` with `edges` the edge functions of `edge_functions`.
    """
    e = edge_functions(xy, p)
    s = jnp.sign(area2)[:, None]
    es = e * s
    a = jnp.roll(xy, -1, axis=1)
    b = jnp.roll(xy, -2, axis=1)
    d = (b - a) * s[..., None]  # edge directions in counter-clockwise orientation
    # Interior is to the left of a CCW edge (y up): "top" edges run towards −x, "left" edges
    # towards −y. Exactly one of two opposite directed edges satisfies this.
    owned = (d[..., 1] < 0) | ((d[..., 1] == 0) & (d[..., 0] < 0))
    inside = (es > 0) | ((es == 0) & owned)
    return jnp.all(inside, axis=-1), e
