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

    **Arguments:** `clip` the clip-space vertices of each face (`[F, 3, 4]`, CCW order).

    **Returns:** `(weights, valid)`: `weights[f, s]` (`[3, 3]`) expresses sub-triangle `s` of
    face `f` in barycentric coordinates of the original face (row = sub-triangle vertex), with
    the original winding preserved; `valid[f, s]` says whether that slot holds a triangle.
    """
    dtype = clip.dtype
    d = clip[..., 2] + clip[..., 3]  # [F, 3] signed distance to the near plane (≥ 0 inside)
    inside = jax.lax.stop_gradient(d) >= 0
    n_in = jnp.sum(inside, axis=-1)
    # Rotate each face so the "odd" vertex is first: the single inside vertex (1 inside)
    # or the single outside vertex (2 inside). The rotation keeps the winding.
    odd = jnp.where((n_in == 1)[:, None], inside, ~inside)
    k = jnp.argmax(odd, axis=-1)
    k = jnp.where((n_in == 1) | (n_in == 2), k, 0)
    order = (k[:, None] + jnp.arange(3)[None, :]) % 3  # [F, 3]
    perm = jax.nn.one_hot(order, 3, dtype=dtype)  # perm[f, j, i] = 1 if rotated j = original i
    dr = jnp.take_along_axis(d, order, axis=-1)
    da, db, dc = dr[:, 0], dr[:, 1], dr[:, 2]
    t_ab = safe_divide(da, da - db)
    t_ac = safe_divide(da, da - dc)
    t_ca = safe_divide(dc, dc - da)
    eye = jnp.eye(3, dtype=dtype)
    ea, eb, ec = eye[0], eye[1], eye[2]

    def lerp(p, q, t):
        return p[None, :] * (1 - t)[:, None] + q[None, :] * t[:, None]

    ones = jnp.ones_like(da)
    # One inside vertex a: triangle (a, a→b, a→c).
    one_in = jnp.stack([lerp(ea, ea, ones * 0), lerp(ea, eb, t_ab), lerp(ea, ec, t_ac)], axis=1)
    # Two inside (b, c), a outside: quad (a→b, b, c, c→a) as two triangles.
    p_ab = lerp(ea, eb, t_ab)
    p_ca = lerp(ec, ea, t_ca)
    eb_f = jnp.broadcast_to(eb, p_ab.shape)
    ec_f = jnp.broadcast_to(ec, p_ab.shape)
    two_in_0 = jnp.stack([p_ab, eb_f, ec_f], axis=1)
    two_in_1 = jnp.stack([p_ab, ec_f, p_ca], axis=1)
    ident = jnp.broadcast_to(eye, one_in.shape)
    zero = jnp.zeros_like(one_in)
    first = jnp.where((n_in == 1)[:, None, None], one_in,
                      jnp.where((n_in == 2)[:, None, None], two_in_0, ident))
    second = jnp.where((n_in == 2)[:, None, None], two_in_1, zero)
    rotated = jnp.stack([first, second], axis=1)  # [F, 2, 3, 3] weights over rotated vertices
    # Explicit multiply-and-sum: XLA:CPU runs tiny batched dot_generals very slowly.
    weights = jnp.sum(rotated[..., :, None] * perm[:, None, None, :, :], axis=-2)
    valid = jnp.stack([n_in >= 1, n_in == 2], axis=1)
    return weights, valid
