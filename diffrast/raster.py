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
* `covers` is the pixel-centre coverage test with a top-left fill rule, decided exactly on
  window coordinates snapped to 1/256 px (`diffrast._exact`), so an edge shared by two
  triangles is drawn exactly once on every machine (watertight, as in OpenGL);
  `edge_functions` are the floating-point edge functions the differentiable quantities use.

Window coordinates are OpenGL's (origin bottom-left, pixel centres at +0.5); fragment slots
store image-space pixels `(row, col)` with row 0 at the **top**, so pixel `(row, col)` has its
centre at window `(col + 0.5, H − row − 0.5)`.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int, Shaped

from . import _exact
from .clip import clip_near_rows

# Structure-of-arrays rows: one value per sub-triangle (`T = 2F`), per vertex `k` in a 3-tuple.
TriRow = Float[Array, " T"]
TriRows3 = tuple[TriRow, TriRow, TriRow]
IntRows3 = tuple[Int[Array, " T"], Int[Array, " T"], Int[Array, " T"]]
# The same per (pixel, triangle) pair: `N` pairs.
PairRows3 = tuple[Float[Array, " N"], Float[Array, " N"], Float[Array, " N"]]


class Triangles(eqx.Module):
    """Window-space sub-triangles (`T = 2F`): slot `t = s·F + f` is sub-triangle `s` of face `f`.

    Structure of arrays: `x`, `y`, `z`, `w` are 3-tuples of `[T]` rows, one per vertex `k`
    (tuples, not `[3, T]` arrays: slicing a stacked array differentiates into padded copies).
    (Sub-triangle-major, not interleaved: copying per-face values to both slots is then a
    concatenation, whose derivative is two slices — an interleaving repeat differentiates
    into a reduction over an axis of 2, which XLA:CPU runs very slowly.)

    **Fields:**

    - `x`, `y`: window coordinates, each a 3-tuple (one per vertex `k`) of `[T]` floats.
    - `z`: NDC depth, a 3-tuple of `[T]`.
    - `w`: clip w (1 for orthographic), a 3-tuple of `[T]`.
    - `weights`: `weights[k][i]` (`[T]`) is the barycentric weight of original face vertex
        `i` in sub-triangle vertex `k`.
    - `area2`: `[T]` twice the signed window area (> 0 for counter-clockwise = front-facing).
    - `valid`: `[T]` bool (its orientation test is exact in hard mode, see
        `setup_triangles`).

    The discrete coverage data of the hard z-buffer (no gradient, `diffrast._exact`):

    - `xq`, `yq`: 3-tuples of `[T]` ints, the vertices snapped to 1/256 px.
    - `code`: `[T]` int, which packs the orientation used by the fill rule (`code & 3` is
        `sign + 1`: exact from the snapped vertices when all three are inside the guard band;
        0 + 1 for a triangle that snaps to zero area, or to back-facing when culling) and, in
        bit `2 + i`, whether edge `i` (from vertex `i+1` to `i+2`) is decided exactly.
    """

    x: TriRows3
    y: TriRows3
    z: TriRows3
    w: TriRows3
    weights: tuple[TriRows3, TriRows3, TriRows3]
    area2: Float[Array, " T"]
    valid: Bool[Array, " T"]
    xq: IntRows3
    yq: IntRows3
    code: Int[Array, " T"]

    @property
    def face(self) -> Int[Array, " T"]:
        return jnp.arange(self.valid.shape[0], dtype=jnp.int32) % (self.valid.shape[0] // 2)


def both_slots(x: Array) -> Array:
    """Per-face values `[..., F]` copied to both sub-triangle slots: `[..., 2F]`."""
    return jnp.concatenate([x, x], axis=-1)


def setup_triangles(
    clip_vertices: Float[Array, "V 4"],
    faces: Int[Array, "F 3"],
    width: int,
    height: int,
    cull_backfaces: bool,
    exact: bool = True,
) -> Triangles:
    """Clip, divide and map to the window every face (differentiable in `clip_vertices`).

    `exact` (static): validity and culling from the snapped vertices (hard mode, see
    `covers`) or from the float ones (soft mode).
    """
    # cf[i][c]: clip component c of face vertex i, gathered row-wise (a gather of [F, 3, 4]
    # differentiates into a slow transposing copy).
    cols = [clip_vertices[:, c] for c in range(4)]
    cf = [[cols[c][faces[:, i]] for c in range(4)] for i in range(3)]
    first, second, clip_valid = clip_near_rows([cf[i][2] + cf[i][3] for i in range(3)])
    wts = [[jnp.concatenate([first[k][i], second[k][i]]) for i in range(3)] for k in range(3)]
    corner = [[both_slots(cf[i][c]) for c in range(4)] for i in range(3)]  # [i][c]: [T]
    # Sub-triangle vertex k, clip component c: sum_i weights[k, i] * corner[i][c], row-wise.
    sub = [[wts[k][0] * corner[0][c] + wts[k][1] * corner[1][c] + wts[k][2] * corner[2][c]
            for c in range(4)] for k in range(3)]
    clip_valid = jnp.concatenate(clip_valid)
    wts = tuple(tuple(row) for row in wts)
    w = [sub[k][3] for k in range(3)]
    w_ok = functools.reduce(jnp.logical_and, [jax.lax.stop_gradient(wk) > 0 for wk in w])
    w_safe = tuple(jnp.where(w_ok, wk, 1) for wk in w)
    x = tuple((sub[k][0] / w_safe[k] + 1) * (width / 2) for k in range(3))
    y = tuple((sub[k][1] / w_safe[k] + 1) * (height / 2) for k in range(3))
    z = tuple(sub[k][2] / w_safe[k] for k in range(3))
    area2 = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0])
    xq, yq, code = _snap_triangles(x, y, area2, cull_backfaces)
    a2 = jax.lax.stop_gradient(area2)
    beyond_far = functools.reduce(jnp.logical_and, [jax.lax.stop_gradient(zk) > 1 for zk in z])
    # Hard mode (`exact`): degeneracy and culling follow the snapped orientation, like the
    # coverage test. Soft mode: the float area, so that the image stays continuous in the
    # vertices (see `covers`).
    orient = (code & 3) - 1 if exact else jnp.sign(a2)
    valid = clip_valid & w_ok & (orient != 0) & ~beyond_far
    if cull_backfaces:
        valid = valid & (orient > 0)
    return Triangles(x=x, y=y, z=z, w=w_safe, weights=wts, area2=area2, valid=valid,
                     xq=xq, yq=yq, code=code)


def _snap_triangles(x: tuple, y: tuple, area2: Array, cull_backfaces: bool):
    """Snapped vertices and the packed `code` of `Triangles`.

    The orientation (front/back, degenerate) is the exact sign of the snapped triangle's
    area when all three vertices are inside the guard band, else the sign of the float
    `area2`. A triangle that snaps to zero area covers no pixel centre (as in OpenGL), and so
    does one that snaps to back-facing when culling: its orientation in `code` is 0.
    """
    snapped = [(_exact.snap(x[k]), _exact.snap(y[k])) for k in range(3)]
    xq = tuple(sx[0] for sx, _ in snapped)
    yq = tuple(sy[0] for _, sy in snapped)
    ok = [sx[1] & sy[1] for sx, sy in snapped]
    exact_area = _exact.det2_sign(xq[1] - xq[0], xq[2] - xq[0], yq[1] - yq[0], yq[2] - yq[0])
    float_area = jnp.sign(jax.lax.stop_gradient(area2)).astype(jnp.int32)
    orient = jnp.where(ok[0] & ok[1] & ok[2], exact_area, float_area)
    if cull_backfaces:
        orient = jnp.maximum(orient, 0)
    code = orient + 1
    for i in range(3):
        edge_exact = ok[(i + 1) % 3] & ok[(i + 2) % 3]
        code = code | (edge_exact.astype(jnp.int32) << (2 + i))
    return xq, yq, code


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
    x = jax.lax.stop_gradient(tris.x)
    y = jax.lax.stop_gradient(tris.y)
    # Snapping moves a vertex by at most 1/512 px: widen by 1/256 px so that a centre on a
    # snapped edge just outside the float box is still a candidate.
    r = jax.lax.stop_gradient(radius_px) + 1 / _exact.SUBPIXEL
    lo = (jnp.minimum(jnp.minimum(x[0], x[1]), x[2]) - r,
          jnp.minimum(jnp.minimum(y[0], y[1]), y[2]) - r)
    hi = (jnp.maximum(jnp.maximum(x[0], x[1]), x[2]) + r,
          jnp.maximum(jnp.maximum(y[0], y[1]), y[2]) + r)
    # Column c has its centre at x = c + 0.5; window row j at y = j + 0.5; image row = H-1-j.
    c_lo = jnp.ceil(jnp.clip(lo[0] - 0.5, -1, width))
    c_hi = jnp.floor(jnp.clip(hi[0] - 0.5, -1, width))
    j_lo = jnp.ceil(jnp.clip(lo[1] - 0.5, -1, height))
    j_hi = jnp.floor(jnp.clip(hi[1] - 0.5, -1, height))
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
    that scatters drop). Slots are filled from the front: only the first `used` can be
    valid, so chunks beyond it are skipped. `needed` is the number of slots the boxes asked
    for (a float, so a count beyond the int32 range is still reported), `overflow` whether it
    exceeded capacity.
    """

    tri: Int[Array, " C"]
    pixel: Int[Array, " C"]
    row: Int[Array, " C"]
    col: Int[Array, " C"]
    valid: Bool[Array, " C"]
    used: Int[Array, ""]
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
    used = jnp.minimum(total, capacity).astype(jnp.int32)
    return Slots(tri=tri, pixel=pixel, row=row, col=col, valid=valid, used=used, needed=needed,
                 overflow=needed > capacity)


def pixel_grid(width: int, height: int) -> tuple[Int[Array, " P"], Int[Array, " P"]]:
    """`(row, col)` of every image pixel in image order (`P = W·H`, row-major), built by
    broadcasting, not by dividing a flat index: the integer division, fused into every
    consumer of the pixel centres, was ~1,500 of the hard render gradient's 27,000 HLO
    instructions."""
    rows = jnp.broadcast_to(jnp.arange(height, dtype=jnp.int32)[:, None], (height, width))
    cols = jnp.broadcast_to(jnp.arange(width, dtype=jnp.int32)[None, :], (height, width))
    return rows.reshape(-1), cols.reshape(-1)


def pixel_centres(row: Int[Array, " N"], col: Int[Array, " N"], height: int, dtype):
    """Window coordinates `(x, y)` of image pixels `(row, col)`: `(col + 0.5, H − row − 0.5)`.
    """
    return col.astype(dtype) + 0.5, (height - row).astype(dtype) - 0.5


def gather_corners(
    a: TriRows3 | IntRows3, tri: Int[Array, " N"]
) -> tuple[Shaped[Array, " N"], Shaped[Array, " N"], Shaped[Array, " N"]]:
    """`(a[0][tri], a[1][tri], a[2][tri])`: one corner quantity of the triangles `tri`."""
    return a[0][tri], a[1][tri], a[2][tri]


def edge_functions(
    x: PairRows3, y: PairRows3, px: Float[Array, " N"], py: Float[Array, " N"]
) -> PairRows3:
    """`E_i(p)`: twice the signed area of `(v_{i+1}, v_{i+2}, p)`; `Σ E_i = area2`.

    `x`, `y` are the vertices' window coordinates as 3-tuples of `[N]` arrays (one triangle
    per point). `E_i / area2` are the screen-space barycentric coordinates of `p`.
    """
    out = []
    for i in range(3):
        a, b = (i + 1) % 3, (i + 2) % 3
        out.append((x[b] - x[a]) * (py - y[a]) - (y[b] - y[a]) * (px - x[a]))
    return tuple(out)


def covers(tris: Triangles, tri: Int[Array, " N"], row: Int[Array, " N"], col: Int[Array, " N"],
           height: int, exact: bool = True) -> tuple[Bool[Array, " N"], tuple]:
    """Whether triangle `tri` covers the centre of image pixel `(row, col)`: the top-left rule.

    **Arguments:**

    - `tris`: the window-space triangles `[T]`.
    - `tri`: `[N]` one triangle index per pair.
    - `row`, `col`: `[N]` the image pixel of each pair.
    - `height`: the image height.
    - `exact`: (static) decide on the snapped vertices (the hard z-buffer) or on the float
        ones (soft mode).

    **Returns:**

    `(covered, edges)`: `covered` `[N]` bool, and `edges` the floating-point
    `edge_functions` at the pixel centres, a 3-tuple of `[N]` (for depth and barycentrics).

    With `exact`, the decision is made on the snapped vertices in integer arithmetic
    (`diffrast._exact`): the same on every machine, so hard coverage is watertight. Soft
    mode needs the opposite: its inside/outside flag picks the sign of the signed distance
    and the barycentrics' clamping, which are continuous in the vertices only if the flag
    agrees with the float geometry they are computed from (a snapped flag makes the image
    jump by ~d²/σ within 1/512 px of an edge, enough to stall Levenberg–Marquardt). Soft
    coverage is a probability, 1/2 on an edge for both triangles that share it, so no fill
    rule is needed for watertightness there.

    The rule, for either winding: a centre strictly inside every edge is covered; a centre
    exactly on an edge is covered only if that edge is a "top" or "left" edge. With the
    edges oriented counter-clockwise (interior on the left, y up), top edges run towards −x
    and left edges towards −y; of the two opposite directed copies of a shared edge exactly
    one satisfies this, so the centre goes to exactly one of the two triangles.
    """
    tris = jax.lax.stop_gradient(tris)
    dtype = tris.area2.dtype
    x, y = gather_corners(tris.x, tri), gather_corners(tris.y, tri)
    px, py = pixel_centres(row, col, height, dtype)
    e = edge_functions(x, y, px, py)

    def sign(v):
        return jnp.sign(v).astype(jnp.int32)

    if exact:
        xq, yq = gather_corners(tris.xq, tri), gather_corners(tris.yq, tri)
        code = tris.code[tri]
        s = (code & 3) - 1
        qx, qy = _exact.pixel_centre_fixed(row, col, height)
        lx = [_exact.limbs(xq[k] - qx) for k in range(3)]
        ly = [_exact.limbs(yq[k] - qy) for k in range(3)]
    else:
        s = sign(tris.area2[tri])
    covered = None
    for i in range(3):
        a, b = (i + 1) % 3, (i + 2) % 3
        side, dx, dy = sign(e[i]), sign(x[b] - x[a]), sign(y[b] - y[a])
        if exact:
            on_grid = ((code >> (2 + i)) & 1) == 1
            # E_i = X_a·Y_b − X_b·Y_a with X, Y relative to the pixel centre.
            side = jnp.where(on_grid, _exact.det2_sign_limbs(lx[a], lx[b], ly[a], ly[b]), side)
            dx = jnp.where(on_grid, jnp.sign(xq[b] - xq[a]), dx)
            dy = jnp.where(on_grid, jnp.sign(yq[b] - yq[a]), dy)
        # Oriented counter-clockwise (times s): a top edge runs towards −x, a left edge
        # towards −y.
        dx, dy, side = dx * s, dy * s, side * s
        owned = (dy < 0) | ((dy == 0) & (dx < 0))
        inside = (side > 0) | ((side == 0) & owned)
        covered = inside if covered is None else covered & inside
    return covered, e

