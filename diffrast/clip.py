"""Near-plane clipping in homogeneous clip space, with static shapes.

OpenGL keeps the part of a triangle with `z_clip ≥ −w_clip` (the near plane, `z_ndc = −1`).
A triangle with one vertex in front of the plane becomes one smaller triangle; with two, a
quad, i.e. two triangles. So every face maps to exactly **two** slots (`2F` sub-triangles),
each with a validity flag.

Each sub-triangle is described by a `[3, 3]` matrix of barycentric weights: row `k` gives its
vertex `k` as a combination of the original face's three vertices. Because clip coordinates
(and world positions and every attribute) are affine in the original vertices, the clipped
vertex positions are `weights @ clip_vertices` and any fragment's barycentrics with respect to
the original face are `b_sub @ weights` — so attributes always interpolate over the original
face. Only the integer case analysis is discrete; the intersection parameters
`t = d_a/(d_a − d_b)` are differentiable (the division is guarded, so values and gradients stay
finite for vertices exactly on, or crossing, the near plane).

The remaining clip planes need no geometry: the x/y planes are the viewport scissor, and the far
plane is the per-fragment depth-range test, which is what OpenGL's clipping amounts to in pixels.
"""

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from ._numerics import safe_divide


def clip_near(
    clip: Float[Array, "F 3 4"],
) -> tuple[Float[Array, "F 2 3 3"], Bool[Array, "F 2"]]:
    """Clip each triangle against the near plane `z + w ≥ 0`.

    **Arguments:**

    - `clip`: `[F, 3, 4]` the clip-space vertices of each face, CCW order.

    **Returns:**

    `(weights, valid)`, `[F, 2, 3, 3]` and `[F, 2]`: `weights[f, s]` (`[3, 3]`) expresses
    sub-triangle `s` of face `f` in barycentric coordinates of the original face (row =
    sub-triangle vertex), with the original winding preserved; `valid[f, s]` says whether that
    slot holds a triangle.
    """
    first, second, valid = clip_near_rows([clip[:, i, 2] + clip[:, i, 3] for i in range(3)])
    weights = jnp.stack([jnp.stack([jnp.stack(row, axis=-1) for row in sub], axis=-2)
                         for sub in (first, second)], axis=1)  # [F, 2, 3, 3]
    return weights, jnp.stack(valid, axis=1)


def clip_near_rows(d: list) -> tuple[list, list, list]:
    """`clip_near` on rows: `d[i]` (`[F]`) is vertex `i`'s signed distance `z + w` to the plane.

    Returns `(first, second, valid)`: `first[k][i]` / `second[k][i]` (`[F]`) are the weights of
    original vertex `i` in vertex `k` of sub-triangle 0 / 1, `valid = [valid0, valid1]`.
    """
    inside = [jax.lax.stop_gradient(di) >= 0 for di in d]
    n_in = inside[0].astype(jnp.int32) + inside[1].astype(jnp.int32) + inside[2].astype(jnp.int32)
    one_in, two_in = n_in == 1, n_in == 2
    zero = jnp.zeros_like(d[0])
    one = jnp.ones_like(d[0])
    # Row-wise throughout (XLA:CPU is slow on tiny trailing axes). For each rotation r, the
    # "odd" vertex a = r (the single inside vertex with 1 inside, the single outside vertex
    # with 2 inside), b = r+1, c = r+2 keep the winding; weights are built over the original
    # vertices directly and the rotation is chosen per face with selects.
    first = [[one if kk == i else zero for i in range(3)] for kk in range(3)]  # identity
    second = [[zero] * 3 for _ in range(3)]
    for r in range(3):
        a, b, c = r, (r + 1) % 3, (r + 2) % 3
        t_ab = safe_divide(d[a], d[a] - d[b])
        t_ac = safe_divide(d[a], d[a] - d[c])
        t_ca = safe_divide(d[c], d[c] - d[a])

        def point(**w):
            out = [zero, zero, zero]
            for name, val in w.items():
                out[{"a": a, "b": b, "c": c}[name]] = val
            return out

        p_ab = point(a=1 - t_ab, b=t_ab)
        # One inside vertex a: triangle (a, a→b, a→c).
        tri_one = [point(a=one), p_ab, point(a=1 - t_ac, c=t_ac)]
        # Two inside (b, c), a outside: quad (a→b, b, c, c→a) as two triangles.
        tri_two_0 = [p_ab, point(b=one), point(c=one)]
        tri_two_1 = [p_ab, point(c=one), point(c=1 - t_ca, a=t_ca)]
        odd = inside[a] & ~inside[b] & ~inside[c]  # a is the one inside vertex
        use_one = one_in & odd
        use_two = two_in & ~inside[a] & inside[b] & inside[c]
        for kk in range(3):
            for i in range(3):
                first[kk][i] = jnp.where(use_one, tri_one[kk][i],
                                         jnp.where(use_two, tri_two_0[kk][i], first[kk][i]))
                second[kk][i] = jnp.where(use_two, tri_two_1[kk][i], second[kk][i])
    return first, second, [n_in >= 1, two_in]
