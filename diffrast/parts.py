"""Scenes of several parts (meshes with their own material and model matrix) and padded
batches of different meshes.

**Parts.** A multi-part `Scene` holds one mesh, the parts' vertices and faces concatenated,
each part in its own object coordinates; `Scene.parts` (`[V]` int) names the part of every
vertex; `Scene.model` is `[K 4 4]`, one T·R·S matrix per part; `Scene.material` is a
stacked `Material` (`stack_materials`: `color` `[K 3]`, `ka`/`kd`/`ks`/`shininess` `[K]`).
The renderer maps every vertex by its part's matrix (normals by its normal matrix, winding
flipped where that matrix mirrors) and shades every fragment, flat face or Gouraud vertex
with its part's material: the image equals rendering the parts one at a time and keeping
the nearest surface at every pixel (tests/test_parts.py checks this, and the gradients).
Build one with `Scene.from_parts` or, from a scene graph, `Scene.from_graph`.

**Padded batches.** `pad_meshes` stacks meshes of different sizes into one `Mesh` pytree
with a leading batch axis (for `vmap`): vertices padded with zeros, faces padded with
`(0, 0, 0)`. A face whose three corners are one vertex has exactly zero window area on every
machine, so the renderer drops it (`raster.setup_triangles`' validity) in hard and soft
mode, and it adds nothing to vertex normals: a padded mesh renders exactly like the
original (PyTorch3D's padded `Meshes`, without a mask to thread through the stages).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from . import transforms as tf
from ._args import is_traced
from .mesh import Mesh, merge_meshes
from .shading import Material

__all__ = ["face_parts", "is_stacked", "material_rows", "merge_parts", "pad_meshes",
           "stack_materials", "world_normals", "world_points", "world_winding"]


def _sequence_of(values, cls, where: str) -> list:
    """`values` as a non-empty list of `cls` instances; errors name `where` and the index."""
    values = list(values)
    if not values:
        raise ValueError(f"{where} needs at least one {cls.__name__}")
    for i, v in enumerate(values):
        if not isinstance(v, cls):
            raise TypeError(f"{where}[{i}] must be a diffrast.{cls.__name__}; got "
                            f"{type(v).__name__}")
    return values


# --------------------------------------------------------------------------- materials


def stack_materials(materials: Sequence[Material]) -> Material:
    """One `Material` whose leaves have a leading part axis `[K]` (`color` `[K 3]`).

    **Arguments:**

    - `materials`: `K ≥ 1` materials with the same `specular` model (a static choice).

    **Returns:** the stacked `Material`, for `Scene(..., parts=...)` (or `vmap` over
    materials).
    """
    materials = _sequence_of(materials, Material, "stack_materials(materials=...)")
    for i, m in enumerate(materials):
        if is_stacked(m):
            raise ValueError(f"stack_materials(materials=...)[{i}] is already stacked")
    models = sorted({m.specular for m in materials})
    if len(models) > 1:
        raise ValueError(f"stack_materials(materials=...) must share one specular model; got "
                         f"{models} (it is static: render the parts with different models "
                         f"separately)")
    dtype = jnp.result_type(*[m.ka.dtype for m in materials])
    return jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(a, dtype) for a in x]),
                                  *materials)


def is_stacked(material: Material) -> bool:
    """Whether `material` has a leading part axis (`stack_materials`)."""
    return jnp.ndim(material.ka) == 1


def material_rows(material: Material, index: Int[Array, "*N"] | None) -> Material:
    """The material of shading points `[*N]`: a stacked material gathered by part `index`
    (leaves `[*N]`, `color` `[*N 3]`); an unstacked one (or `index=None`) as it is."""
    if index is None or not is_stacked(material):
        return material
    return jax.tree_util.tree_map(lambda x: x[index], material)


# --------------------------------------------------------------------------- geometry


def face_parts(parts: Int[Array, " V"] | None, faces: Int[Array, "F 3"]
               ) -> Int[Array, " F"] | None:
    """The part of every face (that of its first corner; a face never spans two parts)."""
    return None if parts is None else parts[faces[:, 0]]


def world_points(model: Float[Array, "4 4"] | Float[Array, "K 4 4"],
                 parts: Int[Array, " V"] | None, points: Float[Array, "V 3"]
                 ) -> Float[Array, "V 3"]:
    """`model @ p` per vertex: one matrix, or the matrix of each vertex's part."""
    if parts is None:
        return tf.transform_points(model, points)
    dtype = jnp.result_type(model.dtype, points.dtype)  # as transform_points
    m, points = model.astype(dtype)[parts], points.astype(dtype)  # [V 4 4], [V 3]
    # Row-wise products (a batched 3x3 matmul over V is slow on XLA:CPU).
    return jnp.stack([m[:, i, 0] * points[:, 0] + m[:, i, 1] * points[:, 1]
                      + m[:, i, 2] * points[:, 2] + m[:, i, 3] for i in range(3)], axis=-1)


def world_normals(model: Float[Array, "4 4"] | Float[Array, "K 4 4"],
                  parts: Int[Array, " V"] | None, normals: Float[Array, "V 3"]
                  ) -> Float[Array, "V 3"]:
    """Object-space normals mapped by the (per-part) normal matrix, not yet normalised."""
    if parts is None:
        return normals @ tf.normal_matrix(model).T
    dtype = jnp.result_type(model.dtype, normals.dtype)
    n = jax.vmap(tf.normal_matrix)(model.astype(dtype))[parts]  # [V 3 3]
    normals = normals.astype(dtype)
    return jnp.stack([n[:, i, 0] * normals[:, 0] + n[:, i, 1] * normals[:, 1]
                      + n[:, i, 2] * normals[:, 2] for i in range(3)], axis=-1)


def world_winding(model: Float[Array, "4 4"] | Float[Array, "K 4 4"],
                  parts: Int[Array, " V"] | None, faces: Int[Array, "F 3"]
                  ) -> Int[Array, "F 3"]:
    """Faces reversed where their (part's) model mirrors (`det < 0`), so they stay
    counter-clockwise seen from outside in the world."""
    mirror = jnp.linalg.det(model[..., :3, :3]) < 0
    if parts is not None:
        mirror = mirror[face_parts(parts, faces)][:, None]
    return jnp.where(mirror, faces[:, ::-1], faces)


# --------------------------------------------------------------------------- building


def merge_parts(meshes: Sequence[Mesh], name: str = "Scene.from_parts"
                ) -> tuple[Mesh, Int[Array, " V"]]:
    """Concatenate part meshes for a multi-part scene: `(mesh, parts)`.

    `merge_meshes`, after checks that it drops nothing: vertex colours must be on every part
    or none (a part without them is coloured by its own material), uvs likewise with one
    shared texture; vertex normals are kept, and computed for the parts without them.
    """
    meshes = _sequence_of(meshes, Mesh, f"{name}(meshes=...)")
    for field in ("colors", "uvs"):
        have = [getattr(m, field) is not None for m in meshes]
        if any(have) and not all(have):
            raise ValueError(
                f"{name}(meshes=...): parts {[i for i, h in enumerate(have) if h]} have "
                f"{field} and parts {[i for i, h in enumerate(have) if not h]} do not; give "
                f"every part {field} or none")
    if meshes[0].uvs is not None and any(m.texture is not meshes[0].texture for m in meshes):
        raise ValueError(f"{name}(meshes=...): the parts have different textures; a scene "
                         f"holds one texture (atlas them into one image)")
    if any(m.normals is not None for m in meshes):
        meshes = [m if m.normals is not None else m.with_vertex_normals() for m in meshes]
    mesh = merge_meshes(meshes)  # checked above: nothing of it is dropped
    parts = jnp.asarray(np.repeat(np.arange(len(meshes), dtype=np.int32),
                                  [m.num_vertices for m in meshes]))
    return mesh, parts


def pad_meshes(meshes: Sequence[Mesh], num_vertices: int | None = None,
               num_faces: int | None = None) -> Mesh:
    """Meshes of different sizes as one batched `Mesh` pytree (leading axis `B`), for `vmap`.

    **Arguments:**

    - `meshes`: `B ≥ 1` meshes; optional fields (normals, colours, uvs) on all or none;
      textures, when present, of one shape.
    - `num_vertices`, `num_faces`: the padded sizes (default: the largest; give fixed sizes
      so that batches of other meshes reuse one compiled program).

    **Returns:** a `Mesh` whose leaves have a leading `B` axis: `vertices` `[B V 3]`, `faces`
    `[B F 3]`, … Padding vertices are zeros (normals, colours and uvs too) and padding faces
    `(0, 0, 0)`, which render nothing (see the module docstring). Index it with
    `jax.tree_util.tree_map(lambda x: x[b], padded)` or map over it with `vmap`.
    """
    meshes = _sequence_of(meshes, Mesh, "pad_meshes(meshes=...)")
    n_v = max(m.num_vertices for m in meshes)
    n_f = max(m.num_faces for m in meshes)
    for arg, given, need in (("num_vertices", num_vertices, n_v), ("num_faces", num_faces, n_f)):
        if given is None:
            continue
        if not isinstance(given, (int, np.integer)) or isinstance(given, bool):
            raise TypeError(f"pad_meshes({arg}=...) must be an int; got {given!r}")
        if given < need:
            raise ValueError(f"pad_meshes({arg}=...) must be at least {need} (the largest "
                             f"mesh); got {given}")
    n_v = n_v if num_vertices is None else int(num_vertices)
    n_f = n_f if num_faces is None else int(num_faces)
    for field in ("normals", "colors", "uvs", "texture"):
        have = [getattr(m, field) is not None for m in meshes]
        if any(have) and not all(have):
            missing = [i for i, h in enumerate(have) if not h]
            raise ValueError(f"pad_meshes(meshes=...): meshes {missing} have no {field} and the "
                             f"others do; give all or none")
    if meshes[0].texture is not None and len({m.texture.shape for m in meshes}) > 1:
        raise ValueError(f"pad_meshes(meshes=...): textures of different shapes "
                         f"{sorted({m.texture.shape for m in meshes})}; resize them to one")
    if len({m.vertices.dtype for m in meshes}) > 1:
        raise ValueError(f"pad_meshes(meshes=...): vertices of different dtypes "
                         f"{sorted({str(m.vertices.dtype) for m in meshes})}")

    def pad(x, rows):
        return jnp.pad(x, [(0, rows - x.shape[0])] + [(0, 0)] * (x.ndim - 1))

    padded = [dataclasses.replace(
        m, vertices=pad(m.vertices, n_v), faces=pad(m.faces, n_f),
        **{f: pad(getattr(m, f), n_v) for f in ("normals", "colors", "uvs")
           if getattr(m, f) is not None}) for m in meshes]
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *padded)


def graph_parts(root, parent=None, material: Material | None = None):
    """`(meshes, models, materials, names)` of a scene graph's nodes with a mesh, in
    `world_matrices` order: each node's object-space mesh, its world matrix (differentiable
    in the graph's transforms) and its material (the node's own, else `material`)."""
    from .scene_graph import _walk

    meshes, models, materials, names = [], [], [], []
    for node, world in _walk(root, parent):
        if node.mesh is None:
            continue
        mat = node.material if node.material is not None else material
        if mat is None:
            raise ValueError(f"Scene.from_graph: node {node.name!r} has no material and no "
                             f"default material= was given")
        meshes.append(node.mesh)
        models.append(world)
        materials.append(mat)
        names.append(node.name)
    if not meshes:
        raise ValueError(f"Scene.from_graph: no node under {root.name!r} has a mesh")
    return meshes, models, materials, names


def check_parts(parts, num_vertices: int, model, material: Material):
    """Validate a multi-part scene's `parts`, `model` and `material` (see `Scene`); returns
    `parts` as int32."""
    parts = jnp.asarray(parts)
    if not jnp.issubdtype(parts.dtype, jnp.integer) or parts.shape != (num_vertices,):
        raise ValueError(f"Scene(parts=...) must be an int array of shape ({num_vertices},) "
                         f"(the part of every vertex); got {parts.dtype}{list(parts.shape)}")
    if model.ndim != 3 or model.shape[1:] != (4, 4):
        raise ValueError(f"Scene(model=...) of a multi-part scene must have shape (K, 4, 4), "
                         f"one matrix per part; got shape {model.shape}")
    k = model.shape[0]
    if not is_stacked(material) or material.ka.shape != (k,) or material.color.shape != (k, 3):
        raise ValueError(f"Scene(material=...) of a multi-part scene must be stacked with {k} "
                         f"parts (diffrast.stack_materials); got ka of shape "
                         f"{tuple(material.ka.shape)}")
    parts = parts.astype(jnp.int32)
    if not is_traced(parts) and parts.size:
        lo, hi = int(parts.min()), int(parts.max())
        if lo < 0 or hi >= k:
            raise ValueError(f"Scene(parts=...) must lie in [0, {k}) for {k} model matrices; "
                             f"got values in [{lo}, {hi}]")
    return parts
