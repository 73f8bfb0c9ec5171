"""Triangle meshes: the `Mesh` container, face/vertex normals, merging and transforming.

Conventions (docs/DESIGN.md): faces are counter-clockwise seen from the outside, so the face
normal of `(v0, v1, v2)` is `normalize((v1 − v0) × (v2 − v1))` (`e1 × e2 / |e1 × e2|` with
`e1 = v1 − v0`, `e2 = v2 − v1`).
Every function follows the floating dtype of its inputs and is jit/vmap/grad-compatible.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ._args import is_traced
from ._numerics import safe_norm
from ._typing import Mat4Like, Vec3Like

__all__ = [
    "Mesh",
    "face_areas",
    "face_normals",
    "merge_meshes",
    "transform_mesh",
    "vertex_normals",
]

Weighting = Literal["uniform", "area", "angle"]
_WEIGHTINGS = ("uniform", "area", "angle")


# --------------------------------------------------------------------------- conversion helpers


def _describe(x) -> str:
    """`float32[12,3]`-style description of an array (or the Python type of a non-array)."""
    if not hasattr(x, "shape") or not hasattr(x, "dtype"):
        return type(x).__name__
    return f"{np.dtype(x.dtype).name}[{','.join(str(d) for d in x.shape)}]"


def _float_field(x, name: str, *, scale_hint: bool = False):
    """Convert `x` for field `name`: floating arrays keep their dtype (float64 stays float64
    only with x64 on), lists and integer arrays become float32. With `scale_hint` (colours,
    textures) integer input is an error, since 0–255 values would silently be 255× too bright."""
    if x is None:
        return None
    if not isinstance(x, jax.Array):
        given_array = isinstance(x, (np.ndarray, np.generic))
        x = np.asarray(x)
        if x.dtype == object:
            raise TypeError(f"Mesh({name}=...) must be a numeric array; got a ragged/object array")
        if not given_array and x.dtype.kind == "f":
            x = x.astype(np.float32)  # Python floats: the float32 default
    if jnp.issubdtype(x.dtype, jnp.floating):
        return jnp.asarray(x)
    if scale_hint:
        raise TypeError(
            f"Mesh({name}=...) must be a floating array with RGB values in [0, 1]; got "
            f"{_describe(x)} (divide 8-bit values by 255)"
        )
    if x.dtype.kind in "iub":
        return jnp.asarray(x, dtype=jnp.float32)
    raise TypeError(f"Mesh({name}=...) must be a real floating array; got {_describe(x)}")


def _converter(name: str, *, scale_hint: bool = False):
    return functools.partial(_float_field, name=name, scale_hint=scale_hint)


def _index_field(x):
    """Integer face arrays become int32; anything else is left for `__check_init__` to reject
    with a message that shows what was passed."""
    if not isinstance(x, jax.Array):
        x = np.asarray(x)
        if x.size == 0 and x.dtype.kind in "fiu":
            x = x.astype(np.int32).reshape(0, 3)  # `[]` or np.zeros((0, 3)) means "no faces"
        if x.dtype.kind in "iu" and x.size and (x.max() > np.iinfo(np.int32).max or x.min() < 0):
            raise ValueError(
                f"Mesh(faces=...) indices must lie in [0, V); got values in "
                f"[{x.min()}, {x.max()}]"
            )
    if jnp.issubdtype(x.dtype, jnp.integer):
        return jnp.asarray(x, dtype=jnp.int32)
    return x


def _check_finite(x, name: str) -> None:
    """Reject NaN/inf in a concrete float field (traced fields are not checked)."""
    if x is None or is_traced(x):
        return
    a = np.asarray(x)
    finite = np.isfinite(a)
    if not finite.all():
        bad = np.argwhere(~finite.reshape(a.shape[0], -1).all(axis=1))[:, 0]
        row = a[bad[0]]
        what = ("texture row", "texture rows") if name == "texture" else ("vertex", "vertices")
        raise ValueError(
            f"Mesh({name}=...) must be finite; got NaN/inf at {len(bad)} "
            f"{what[len(bad) > 1]}, the first at {what[0]} {bad[0]}"
            + (f": {row.tolist()}" if row.ndim == 1 else "")
        )


# --------------------------------------------------------------------------- the Mesh


class Mesh(eqx.Module):
    """A triangle mesh (a pytree: every array is a leaf, so it passes through jit/vmap/grad).

    **Fields:**

    - `vertices`: `[V, 3]` float positions.
    - `faces`: `[F, 3]` int32 vertex indices, counter-clockwise seen from outside.
    - `normals`: `[V, 3]` float unit vertex normals, or None (see `Mesh.with_vertex_normals`).
    - `colors`: `[V, 3]` float linear RGB in [0, 1] per vertex, or None.
    - `uvs`: `[V, 2]` float texture coordinates, OpenGL/OBJ convention: `(0, 0)` is the
        bottom-left corner of the texture image and `(1, 1)` the top-right one.
    - `texture`: `[Ht, Wt, 3]` float RGB in [0, 1], stored top row first (like every image in
        diffrast), so `v` maps to row `(1 − v)·Ht`; requires `uvs`.

    The constructor converts lists and NumPy arrays (floating arrays keep their dtype, float64
    only when x64 is enabled; Python lists and integer vertices → float32; faces → int32) and
    validates shapes and dtypes; colours and textures must be floats (integer 0–255 input is
    rejected rather than guessed).
    Out-of-range face indices and NaN/inf values (vertices, normals, colours, uvs, texture)
    are rejected whenever the arrays are concrete (not traced). A mesh may have no faces
    (`faces=[]`), but `diffrast.Scene` refuses to render one.
    """

    vertices: Float[Array, "V 3"] = eqx.field(converter=_converter("vertices"))
    faces: Int[Array, "F 3"] = eqx.field(converter=_index_field)
    normals: Float[Array, "V 3"] | None = eqx.field(default=None, converter=_converter("normals"))
    colors: Float[Array, "V 3"] | None = eqx.field(
        default=None, converter=_converter("colors", scale_hint=True)
    )
    uvs: Float[Array, "V 2"] | None = eqx.field(default=None, converter=_converter("uvs"))
    texture: Float[Array, "Ht Wt 3"] | None = eqx.field(
        default=None, converter=_converter("texture", scale_hint=True)
    )

    def __check_init__(self):
        v = self.vertices
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(
                f"Mesh(vertices=...) must be a float array of shape (V, 3); got {_describe(v)}"
            )
        f = self.faces
        if not (hasattr(f, "dtype") and jnp.issubdtype(f.dtype, jnp.integer)):
            raise TypeError(
                f"Mesh(faces=...) must be an integer array of shape (F, 3); got {_describe(f)}"
            )
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(
                f"Mesh(faces=...) must be an integer array of shape (F, 3); got {_describe(f)}"
            )
        n_v = v.shape[0]
        for name, width in (("normals", 3), ("colors", 3), ("uvs", 2)):
            a = getattr(self, name)
            if a is not None and a.shape != (n_v, width):
                raise ValueError(
                    f"Mesh({name}=...) must have shape ({n_v}, {width}) to match the "
                    f"{n_v} vertices; got {_describe(a)}"
                )
        t = self.texture
        if t is not None:
            if t.ndim != 3 or t.shape[2] != 3:
                raise ValueError(
                    f"Mesh(texture=...) must be an RGB image of shape (Ht, Wt, 3); got "
                    f"{_describe(t)}"
                )
            if self.uvs is None:
                raise ValueError("Mesh(texture=...) needs uvs=... to map the texture")
        for name in ("vertices", "normals", "colors", "uvs", "texture"):
            _check_finite(getattr(self, name), name)
        if f.shape[0] and not is_traced(f):
            concrete = np.asarray(f)
            lo, hi = int(concrete.min()), int(concrete.max())
            if lo < 0 or hi >= n_v:
                raise ValueError(
                    f"Mesh(faces=...) indices must lie in [0, {n_v}) for {n_v} vertices; got "
                    f"values in [{lo}, {hi}]"
                )

    @property
    def num_vertices(self) -> int:
        """V, the number of vertices (static)."""
        return self.vertices.shape[0]

    @property
    def num_faces(self) -> int:
        """F, the number of triangles (static)."""
        return self.faces.shape[0]

    def with_vertex_normals(self, weighting: Weighting = "uniform") -> Mesh:
        """A copy with `normals` set to `vertex_normals` of this mesh (`[V, 3]`)."""
        return dataclasses.replace(
            self, normals=vertex_normals(self.vertices, self.faces, weighting)
        )


# --------------------------------------------------------------------------- normals and areas


def _safe_normalize(x: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """`x / |x|`, and the zero vector (with zero gradient) where `|x| = 0`."""
    norm = safe_norm(x)
    ok = norm > 0  # safe_norm is exactly 0 where |x|² ≤ tiny, and > 0 elsewhere
    return jnp.where(ok[..., None], x / jnp.where(ok, norm, 1)[..., None], 0)


def _corners(vertices, faces):
    return vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]


def _face_cross(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"]) -> Float[Array, "F 3"]:
    """`(v1 − v0) × (v2 − v1)` per face: direction of the CCW normal, length twice the area."""
    v0, v1, v2 = _corners(vertices, faces)
    return jnp.cross(v1 - v0, v2 - v1)


@jax.jit
def face_normals(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"]) -> Float[Array, "F 3"]:
    """Unit normals `normalize((v1 − v0) × (v2 − v1))` of the triangles, `[F, 3]`.

    Counter-clockwise faces (seen from outside) get outward normals. Zero-area faces give the
    zero vector, and the gradient stays finite (zero) there.
    """
    return _safe_normalize(_face_cross(vertices, faces))


@jax.jit
def face_areas(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"]) -> Float[Array, " F"]:
    """Triangle areas `|(v1 − v0) × (v2 − v1)| / 2`, `[F]` (NaN-free gradient at 0)."""
    return 0.5 * safe_norm(_face_cross(vertices, faces))


def _corner_angles(vertices: Float[Array, "V 3"], faces: Int[Array, "F 3"]) -> Float[Array, "F 3"]:
    """Interior angle of every face at each of its three corners, `[F, 3]` radians."""
    v0, v1, v2 = _corners(vertices, faces)
    a = jnp.stack([v1 - v0, v2 - v1, v0 - v2], axis=1)  # edge leaving corner k
    b = jnp.stack([v2 - v0, v0 - v1, v1 - v2], axis=1)  # other edge leaving corner k
    sin = safe_norm(jnp.cross(a, b))
    cos = jnp.sum(a * b, axis=-1)
    ok = (sin > 0) | (cos != 0)
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, sin, 0), jnp.where(ok, cos, 1)), 0)


@functools.partial(jax.jit, static_argnames="weighting")
def vertex_normals(
    vertices: Float[Array, "V 3"],
    faces: Int[Array, "F 3"],
    weighting: Weighting = "uniform",
) -> Float[Array, "V 3"]:
    """Unit vertex normals, `[V, 3]`: the normalised weighted sum of adjacent face normals.

    **Arguments:**

    - `vertices`: `[V, 3]` positions.
    - `faces`: `[F, 3]` CCW vertex indices.
    - `weighting`: `"uniform"` — `Σ n_f / |Σ n_f|` over the unit normals
        of the faces sharing the vertex; `"area"` — each face weighted by its area;
        `"angle"` — each face weighted by its interior angle at the vertex.

    **Returns:**

    `[V, 3]` unit normals. Vertices used by no face (or whose normals cancel) get the zero
    vector, NaN-free.
    """
    if weighting not in _WEIGHTINGS:
        raise ValueError(f"vertex_normals(weighting=...) must be one of {_WEIGHTINGS}; got "
                         f"{weighting!r}")
    cross = _face_cross(vertices, faces)
    if weighting == "area":
        per_corner = jnp.repeat(cross[:, None, :], 3, axis=1)  # |cross| = 2·area
    else:
        unit = _safe_normalize(cross)
        per_corner = jnp.repeat(unit[:, None, :], 3, axis=1)
        if weighting == "angle":
            per_corner = per_corner * _corner_angles(vertices, faces)[..., None]
    summed = jax.ops.segment_sum(
        per_corner.reshape(-1, 3), faces.reshape(-1), num_segments=vertices.shape[0]
    )
    return _safe_normalize(summed)


# --------------------------------------------------------------------------- merge / transform


def _concat_optional(arrays: list, fill_rows=None):
    """Concatenate when every entry is present, else use `fill_rows(i)` for the missing ones
    (or return None when no filler is given)."""
    if all(a is not None for a in arrays):
        return jnp.concatenate(arrays, axis=0)
    if fill_rows is None or all(a is None for a in arrays):
        return None
    return jnp.concatenate(
        [a if a is not None else fill_rows(i) for i, a in enumerate(arrays)], axis=0
    )


def merge_meshes(
    meshes: Sequence[Mesh], *, fill_color: Vec3Like | None = None
) -> Mesh:
    """Concatenate meshes into one: vertices stacked, faces offset by the preceding vertex counts.

    **Arguments:**

    - `meshes`: the meshes, at least one.
    - `fill_color`: `[3]` RGB for the meshes without vertex colours, or None (keyword only).

    Optional attributes:

    - `colors` are kept when every mesh has them. When only some do, the others are filled
        with `fill_color` if it is given; otherwise colours are dropped, so the whole merged
        mesh falls back to the material colour consistently.
    - `normals` are kept when every mesh has them, else dropped (recompute with
        `Mesh.with_vertex_normals`).
    - `uvs` (and `texture`) are kept only when every mesh has uvs and all meshes share
        the same texture object (or all have none); a merged mesh cannot hold two textures.

    **Returns:**

    A `Mesh` with `ΣV` vertices and `ΣF` faces.
    """
    meshes = list(meshes)
    if not meshes:
        raise ValueError("merge_meshes needs at least one mesh; got an empty sequence")
    offsets = np.cumsum([0] + [m.num_vertices for m in meshes[:-1]])
    vertices = jnp.concatenate([m.vertices for m in meshes], axis=0)
    faces = jnp.concatenate([m.faces + int(o) for m, o in zip(meshes, offsets)], axis=0)

    fill = None
    if fill_color is not None:
        color = jnp.asarray(fill_color, dtype=vertices.dtype).reshape(3)

        def fill(i):
            return jnp.broadcast_to(color, (meshes[i].num_vertices, 3))

    colors = _concat_optional([m.colors for m in meshes], fill)
    normals = _concat_optional([m.normals for m in meshes])
    texture = meshes[0].texture
    same_texture = all(m.texture is texture for m in meshes)
    uvs = _concat_optional([m.uvs for m in meshes]) if same_texture else None
    return Mesh(
        vertices=vertices,
        faces=faces,
        normals=normals,
        colors=colors,
        uvs=uvs,
        texture=texture if uvs is not None else None,
    )


@jax.jit
def transform_mesh(mesh: Mesh, matrix: Mat4Like) -> Mesh:
    """Apply an affine 4x4 matrix `M` (column vectors, `p' = M @ p`) to a mesh.

    Vertices: `p' = A p + t` with `A = M[:3, :3]`, `t = M[:3, 3]` (the bottom row is
    taken to be `(0, 0, 0, 1)`). Normals, when present, are mapped by the inverse transpose
    `A^{-T}` and renormalised. When `det A < 0` (a reflection) every face's winding is
    reversed, so faces stay counter-clockwise seen from outside. `M` is cast to the vertex
    dtype. Differentiable in `M` and in the mesh.
    """
    m = jnp.asarray(matrix, dtype=mesh.vertices.dtype)
    if m.shape != (4, 4):
        raise ValueError(f"transform_mesh(matrix=...) must have shape (4, 4); got {_describe(m)}")
    linear, t = m[:3, :3], m[:3, 3]
    vertices = mesh.vertices @ linear.T + t
    normals = None
    if mesh.normals is not None:
        # n' = A^{-T} n  ⇔  n'ᵀ = nᵀ A^{-1}
        normals = _safe_normalize(jnp.linalg.solve(linear.T, mesh.normals.T).T)
    flipped = jnp.where(jnp.linalg.det(linear) < 0, mesh.faces[:, ::-1], mesh.faces)
    return dataclasses.replace(mesh, vertices=vertices, faces=flipped, normals=normals)
