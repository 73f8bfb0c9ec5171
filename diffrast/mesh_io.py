"""Reading and writing meshes through trimesh (OBJ, PLY, STL, OFF, GLB/GLTF, ...).

`load_mesh` and `save_mesh` are re-exported from `diffrast.io` and `diffrast`. Every writer
is atomic (`diffrast.io.atomic_path`); colours go to 8 bits with `diffrast.io.to_uint8`.
"""

from __future__ import annotations

import pathlib

import jax.numpy as jnp
import numpy as np
from jaxtyping import DTypeLike
from PIL import Image

from diffrast.io import PathLike, _atomic_write, _existing_file, to_uint8
from diffrast.mesh import Mesh, merge_meshes

__all__ = ["load_mesh", "save_mesh"]


# --------------------------------------------------------------------------- meshes: loading


def _material_image(material) -> Image.Image | None:
    """The colour texture of a trimesh material (SimpleMaterial.image, PBR baseColorTexture)."""
    for attr in ("image", "baseColorTexture"):
        image = getattr(material, attr, None)
        if image is not None:
            return image
    return None


def _image_to_float(image: Image.Image) -> np.ndarray:
    """PIL image → `[H, W, 3]` float32 RGB in [0, 1], top row first."""
    return np.asarray(image.convert("RGB"), dtype=np.float32) / 255.0


def _geometry_arrays(geometry, textures: dict) -> dict:
    """The arrays of one trimesh geometry in its own frame (NumPy, float64).

    Normals only when the file provided them (trimesh keeps loaded normals in its cache and
    would otherwise compute them on access). `textures` caches converted images by identity
    so geometries that share a material share one texture array.
    """
    out = {
        "vertices": np.asarray(geometry.vertices, dtype=np.float64),
        "faces": np.asarray(geometry.faces, dtype=np.int64),
        "normals": None,
        "colors": None,
        "uvs": None,
        "texture": None,
    }
    if "vertex_normals" in geometry._cache.cache:
        out["normals"] = np.asarray(geometry.vertex_normals, dtype=np.float64)
    visual = geometry.visual
    if visual.kind in ("vertex", "face"):  # face colours are averaged onto vertices by trimesh
        out["colors"] = np.asarray(visual.vertex_colors[:, :3], dtype=np.float64) / 255.0
    elif visual.kind == "texture" and getattr(visual, "uv", None) is not None:
        out["uvs"] = np.asarray(visual.uv, dtype=np.float64)
        image = _material_image(visual.material)
        if image is not None:
            if id(image) not in textures:
                textures[id(image)] = _image_to_float(image)
            out["texture"] = textures[id(image)]
    return out


def _apply_transform(arrays: dict, matrix: np.ndarray) -> dict:
    """Move the arrays of `_geometry_arrays` by a 4x4 affine scene-graph transform."""
    if np.allclose(matrix, np.eye(4)):
        return arrays
    linear, t = matrix[:3, :3], matrix[:3, 3]
    out = dict(arrays, vertices=arrays["vertices"] @ linear.T + t)
    if arrays["normals"] is not None:
        n = arrays["normals"] @ np.linalg.inv(linear)  # rows n^T A^{-1}, i.e. A^{-T} n
        out["normals"] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    if np.linalg.det(linear) < 0:
        out["faces"] = arrays["faces"][:, ::-1]
    return out


def _check_obj_indices(path: pathlib.Path) -> None:
    """Reject OBJ face indices trimesh would misread or report obscurely.

    OBJ indices are 1-based (negative ones count back from the last vertex read so far);
    trimesh silently turns an index 0 into the last vertex, so it is rejected here, as are
    indices past the vertex count, with the line number.
    """
    n_v, top, top_line = 0, 0, 0
    with open(path, "rb") as fh:
        for lineno, line in enumerate(fh, 1):
            head = line[:2]
            if head in (b"v ", b"v\t"):
                n_v += 1
            elif head in (b"f ", b"f\t"):
                for token in line.split()[1:]:
                    try:
                        index = int(token.split(b"/")[0])
                    except ValueError:
                        break  # not ours to judge: trimesh reports what it cannot parse
                    if index == 0:
                        raise ValueError(
                            f"load_mesh: '{path}' line {lineno}: face index 0 is invalid (OBJ "
                            f"indices start at 1; negative ones count back from the last vertex)"
                        )
                    if index < 0 and -index > n_v:
                        raise ValueError(
                            f"load_mesh: '{path}' line {lineno}: face index {index} is out of "
                            f"range (only {n_v} vertices precede it)"
                        )
                    if index > top:
                        top, top_line = index, lineno
    if top > n_v:
        raise ValueError(
            f"load_mesh: '{path}' line {top_line}: face index {top} is out of range (the file "
            f"has {n_v} vertices)"
        )


def _to_mesh(arrays: dict, dtype: DTypeLike, cast_textures: dict) -> Mesh:
    """A `Mesh` from `_geometry_arrays` output; `cast_textures` maps `id(numpy texture)` to
    its cast array, so geometries sharing a texture keep sharing it (see `merge_meshes`)."""

    def cast(a):
        return None if a is None else jnp.asarray(a, dtype=dtype)

    texture = None
    if arrays["uvs"] is not None and arrays["texture"] is not None:
        key = id(arrays["texture"])
        if key not in cast_textures:
            cast_textures[key] = cast(arrays["texture"])
        texture = cast_textures[key]
    return Mesh(
        vertices=cast(arrays["vertices"]),
        faces=jnp.asarray(arrays["faces"], dtype=jnp.int32),
        normals=cast(arrays["normals"]),
        colors=cast(arrays["colors"]),
        uvs=cast(arrays["uvs"]),
        texture=texture,
    )


def load_mesh(
    path: PathLike, *, process: bool = False, dtype: DTypeLike = jnp.float32
) -> Mesh:
    """Read a triangle mesh with trimesh (any format it reads: OBJ, PLY, STL, OFF, GLB/GLTF, ...).

    **Arguments:**

    - `path`: the file.
    - `process`: passed to trimesh; False (default) keeps the file's vertices and their order,
        True lets trimesh merge duplicate vertices and drop degenerate faces.
    - `dtype`: floating dtype of the returned arrays (float32 by default).

    **Returns:**

    A `Mesh`. Polygons are triangulated by trimesh as a fan from their first corner
    (right for convex polygons only); OBJ line and point elements (fewer than 3 indices)
    are dropped. A scene (GLB, multi-object OBJ, ...)
    is flattened into one mesh with each geometry's scene-graph transform applied; units
    are untouched. `colors`: the file's vertex colours as RGB in [0, 1] (the stored
    values / 255, no colour-space conversion; face colours are averaged onto vertices);
    `uvs` and `texture` (RGB in [0, 1], top row first) for textured geometry;
    `normals` only when the file stores vertex normals, else None. Attributes that only
    some geometries of a scene have are dropped (see `merge_meshes`).

    Raises `FileNotFoundError` when there is no file at `path`, and `ValueError` when trimesh
    cannot read it, it contains no triangles, a vertex (or normal, colour, uv) is NaN/inf, or
    (OBJ) a face index is 0 or out of range; the message names the file (and the line for OBJ
    indices).
    """
    path = _existing_file(path, "load_mesh")
    if path.suffix.lower() == ".obj":
        _check_obj_indices(path)
    import trimesh  # imported on first use: it takes ~0.5 s, most runs never read a mesh

    try:
        loaded = trimesh.load(path, process=process)
    except Exception as err:  # trimesh raises many types for unreadable files
        raise ValueError(f"load_mesh: trimesh could not read '{path}': {err}") from err

    if isinstance(loaded, trimesh.Scene):
        parts = []
        for node in loaded.graph.nodes_geometry:
            matrix, name = loaded.graph[node]
            parts.append((loaded.geometry[name], np.asarray(matrix, dtype=np.float64)))
    else:
        parts = [(loaded, np.eye(4))]
    textures: dict = {}
    arrays = [
        _apply_transform(_geometry_arrays(geometry, textures), matrix)
        for geometry, matrix in parts
        if isinstance(geometry, trimesh.Trimesh) and len(geometry.faces)
    ]
    if not arrays:
        raise ValueError(f"load_mesh: '{path}' contains no triangles")
    cast_textures: dict = {}
    try:
        meshes = [_to_mesh(a, dtype, cast_textures) for a in arrays]
    except ValueError as err:  # e.g. NaN/inf vertices: say which file
        raise ValueError(f"load_mesh: '{path}': {err}") from err
    return meshes[0] if len(meshes) == 1 else merge_meshes(meshes)


# --------------------------------------------------------------------------- meshes: saving

_MESH_FORMATS = ("obj", "ply", "stl", "off", "glb", "gltf")


def _to_trimesh(mesh: Mesh, name: str):
    """`mesh` as a `trimesh.Trimesh` (with its texture or vertex colours)."""
    import trimesh

    tm = trimesh.Trimesh(
        vertices=np.asarray(mesh.vertices, dtype=np.float64),
        faces=np.asarray(mesh.faces, dtype=np.int64),
        vertex_normals=None if mesh.normals is None else np.asarray(mesh.normals, np.float64),
        process=False,
    )
    if mesh.uvs is not None and mesh.texture is not None:
        material = trimesh.visual.material.SimpleMaterial(
            image=Image.fromarray(to_uint8(mesh.texture)), name=name
        )
        tm.visual = trimesh.visual.TextureVisuals(uv=np.asarray(mesh.uvs), material=material)
    elif mesh.colors is not None:
        rgb = to_uint8(mesh.colors)
        rgba = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
        tm.visual = trimesh.visual.ColorVisuals(tm, vertex_colors=rgba)
    return tm


def save_mesh(mesh: Mesh, path: PathLike) -> None:
    """Write `mesh` to `path` atomically; the format comes from the suffix.

    Formats: OBJ, PLY (binary), STL (binary), OFF, GLB, GLTF (buffers embedded). Vertex
    colours are written as 8-bit RGBA where the format has them (PLY, OBJ, GLB/GLTF; STL and
    OFF store geometry only). Normals are written where the format has them. A textured mesh
    (uvs + texture) is written with its texture instead of its vertex colours (one visual per
    trimesh mesh); for OBJ the texture goes to `<stem>.png` and the material to
    `<stem>.mtl` next to the file (each also written atomically).
    """
    path = pathlib.Path(path)
    file_type = path.suffix.lower().lstrip(".")
    if file_type not in _MESH_FORMATS:
        raise ValueError(
            f"save_mesh: cannot write '{path}': unknown format {path.suffix!r}; use one of "
            f"{', '.join('.' + f for f in _MESH_FORMATS)}"
        )
    import trimesh.exchange.gltf
    import trimesh.exchange.obj

    tm = _to_trimesh(mesh, name=path.stem)
    if file_type == "obj":
        text, extra = trimesh.exchange.obj.export_obj(
            tm, include_texture=True, return_texture=True, mtl_name=f"{path.stem}.mtl"
        )
        for name, data in extra.items():
            _atomic_write(path.parent / name, data)
        _atomic_write(path, text)
    elif file_type == "gltf":
        files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(tm), embed_buffers=True)
        _atomic_write(path, files["model.gltf"])
    else:
        _atomic_write(path, tm.export(file_type=file_type))
