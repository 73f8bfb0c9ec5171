"""Exact integer geometry for the discrete coverage decision (watertight rasterization).

Floating-point edge functions are not reproducible: fused multiply-add contraction and the
order of operations differ between CPUs, GPUs and compiler versions, so a pixel centre that
lies exactly on an edge shared by two triangles can be given to both, or to neither. As GPUs
do, the coverage decision therefore works on window coordinates snapped to a fixed sub-pixel
grid (`SUBPIXEL_BITS = 8`, i.e. 1/256 px, the precision OpenGL implementations commonly use)
and evaluates the signs of the edge functions exactly in integer arithmetic. Integer
arithmetic has no rounding, so the decision is the same on every machine, eagerly and under
`jit`, in float32 and float64.

The exact sign of a 2×2 determinant `a·d − b·c` of int32 values needs 64 bits; JAX runs in
32-bit integers by default, so the products are computed on 12-bit limbs (`v = l2·2²⁴ + l1·2¹²
+ l0`, with `0 ≤ l0, l1 < 2¹²` and a signed top limb), subtracted limb by limb and normalised
with carries; the sign is that of the top limb, or of the remainder where the top limb is 0.

Range: a vertex is snapped when `|x|, |y| < GUARD_BAND_PX` (2²² = 4,194,304 px from the window
origin, so that a fixed-point coordinate fits in 30 bits and every difference in 31). An edge
whose two end points are both inside this guard band is decided exactly. An edge with an end
point beyond it (only possible for slivers of very large triangles clipped at a very near
plane) falls back to the floating-point edge function; the decision for such an edge is
still the same for the two triangles that share it, but exact ties on it follow the rounding.

All functions here are discrete bookkeeping: they carry no gradient.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Int

SUBPIXEL_BITS = 8
SUBPIXEL = 1 << SUBPIXEL_BITS
GUARD_BAND_PX = 1 << 22
_FIXED_LIMIT = GUARD_BAND_PX * SUBPIXEL  # 2**30: |fixed coordinate| < this
_LIMB_BITS = 12
_LIMB_MASK = (1 << _LIMB_BITS) - 1


def snap(v: Array) -> tuple[Int[Array, "*shape"], Bool[Array, "*shape"]]:
    """Window coordinates to fixed point: `(round(v · 256), inside the guard band)`.

    **Arguments:**

    - `v`: float window coordinates, any shape `[*shape]`.

    **Returns:**

    `(q, ok)`, both `[*shape]`: int32 fixed-point coordinates in units of 1/256 px (0 where
    not `ok`) and whether `|v| < GUARD_BAND_PX` (False for NaN and ±inf). Scaling by a power
    of two and rounding to an integer are exact, so `q` does not depend on rounding either.
    """
    s = jnp.round(jax.lax.stop_gradient(v) * SUBPIXEL)
    ok = jnp.abs(s) < _FIXED_LIMIT
    return jnp.where(ok, s, 0).astype(jnp.int32), ok


def unsnap(q: Int[Array, "*shape"], dtype) -> Array:
    """Fixed-point coordinates back to window coordinates (exact for `|v| < 2¹⁶` px in
    float32, and everywhere in float64)."""
    return q.astype(dtype) / SUBPIXEL


def pixel_centre_fixed(row: Int[Array, " N"], col: Int[Array, " N"], height: int):
    """Fixed-point window coordinates of image pixel centres: `(col + ½, H − row − ½) · 256`."""
    half = SUBPIXEL // 2
    return col * SUBPIXEL + half, (height - row) * SUBPIXEL - half


def limbs(v: Int[Array, "*shape"]) -> tuple:
    """Split int32 `v` (`|v| < 2³¹`) into `(l0, l1, l2)`, `v = l2·2²⁴ + l1·2¹² + l0` exactly."""
    return v & _LIMB_MASK, (v >> _LIMB_BITS) & _LIMB_MASK, v >> (2 * _LIMB_BITS)


def _product(a: tuple, b: tuple) -> list:
    """Limb convolution of two `limbs` triples: five unnormalised int32 coefficients."""
    return [a[0] * b[0],
            a[0] * b[1] + a[1] * b[0],
            a[0] * b[2] + a[1] * b[1] + a[2] * b[0],
            a[1] * b[2] + a[2] * b[1],
            a[2] * b[2]]


def det2_sign_limbs(a: tuple, b: tuple, c: tuple, d: tuple) -> Int[Array, "*shape"]:
    """Exact `sign(a·d − b·c)` (−1, 0 or 1, int32) from the `limbs` of four int32 values.

    Every intermediate stays below 2²⁷ in magnitude, so nothing overflows.
    """
    ad, bc = _product(a, d), _product(b, c)
    r = [p - q for p, q in zip(ad, bc)]
    for k in range(4):
        r[k + 1] = r[k + 1] + (r[k] >> _LIMB_BITS)
        r[k] = r[k] & _LIMB_MASK
    rest = ((r[0] | r[1] | r[2] | r[3]) != 0).astype(jnp.int32)
    return jnp.where(r[4] != 0, jnp.sign(r[4]), rest)


def det2_sign(a, b, c, d) -> Int[Array, "*shape"]:
    """Exact `sign(a·d − b·c)` for int32 `a, b, c, d` with magnitudes below 2³¹."""
    return det2_sign_limbs(limbs(a), limbs(b), limbs(c), limbs(d))
