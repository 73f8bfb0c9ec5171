"""Component-wise 3-vectors: the structure-of-arrays form of the per-fragment math.

A `Vec3` is a tuple `(x, y, z)` of equally shaped arrays. The hot stages (fragments, shading,
blending) work on these instead of `[N, 3]` arrays because XLA:CPU is 8–16× slower on arrays
reduced over a tiny trailing axis than on whole rows (measured; see benchmarks/RESULTS.md).
Every helper is NaN-safe in value and gradient, like `diffrast._numerics`.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

# (x, y, z): arrays of one shape, or scalars (0-d arrays, Python floats) that broadcast
# against it (see `const`).
_Component = Float[Array, "..."] | float
Vec3 = tuple[_Component, _Component, _Component]


def unstack(v: Array) -> Vec3:
    """`[..., 3]` → `(x, y, z)`."""
    return v[..., 0], v[..., 1], v[..., 2]


def stack(v) -> Array:
    """`(x, y, z, ...)` → `[..., K]`, one channel per element of `v`.

    Written as one `dynamic_update_slice` per channel, not `jnp.stack`: XLA:CPU fuses the
    whole producer graph into a concatenate and emits it as slow per-element code (measured:
    a Phong-shaded 256² image 16 ms as channel updates, 380 ms as a stack).
    """
    v = jnp.broadcast_arrays(*v)
    out = jnp.zeros(v[0].shape + (len(v),), v[0].dtype)
    for c, vc in enumerate(v):
        out = out.at[..., c].set(vc)
    return out


def const(c: Array) -> Vec3:
    """A `[3]` array as a `Vec3` of scalars (broadcasts against any shape)."""
    return c[0], c[1], c[2]


def add(a: Vec3, b: Vec3) -> Vec3:
    return a[0] + b[0], a[1] + b[1], a[2] + b[2]


def sub(a: Vec3, b: Vec3) -> Vec3:
    return a[0] - b[0], a[1] - b[1], a[2] - b[2]


def scale(a: Vec3, s) -> Vec3:
    return a[0] * s, a[1] * s, a[2] * s


def mul(a: Vec3, b: Vec3) -> Vec3:
    return a[0] * b[0], a[1] * b[1], a[2] * b[2]


def dot(a: Vec3, b: Vec3) -> Array:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def where(mask, a: Vec3, b: Vec3) -> Vec3:
    return tuple(jnp.where(mask, ai, bi) for ai, bi in zip(a, b))


def norm(a: Vec3) -> Array:
    """`|a|`, with a zero (not NaN) gradient at the zero vector."""
    sq = dot(a, a)
    ok = sq > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1)), 0)


def normalize(a: Vec3) -> Vec3:
    """`a / |a|`, and the zero vector (finite gradient) where `|a| = 0`."""
    sq = dot(a, a)
    ok = sq > jnp.finfo(jnp.result_type(sq)).tiny
    inv = jnp.where(ok, 1 / jnp.sqrt(jnp.where(ok, sq, 1)), 0)
    return scale(a, inv)
