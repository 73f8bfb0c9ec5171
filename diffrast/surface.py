"""The shading stage: per-vertex / per-face inputs and the colour of any fragment.

Three shading methods, as in the lecture:

* **flat** — lit once per face, at its centroid, with the face normal (from CCW winding);
  `C_obj` is the mean of the face's vertex colours (or the texture at the centroid's UV).
* **gouraud** — lit at the vertices with the vertex normals (the lecture's normalised sum of
  face normals unless the mesh carries normals); the clamped colours are interpolated
  (perspective-correct); with a texture, `C_obj` is sampled at the vertex UVs.
* **phong** — position, normal and `C_obj` interpolated, the normal renormalised, lit per pixel.

With back-face culling off, every shading point whose normal faces away from the eye is lit
with the normal turned towards the viewer (two-sided lighting).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float, Int

from . import transforms as tf
from ._numerics import safe_normalize
from .fragments import Fragments, interpolate
from .mesh import face_normals, vertex_normals
from .shading import Material, illuminate, sample_texture

SHADING_MODES = ("flat", "gouraud", "phong")


class Surface(eqx.Module):
    """Everything a fragment's colour depends on, in world space.

    `c_obj` is per-vertex `C_obj` (vertex colours, else the material colour); `lit` holds the
    pre-lit colours for flat (`[F 3]`) and Gouraud (`[V 3]`) shading, `None` for Phong.
    """

    faces: Int[Array, "F 3"]
    world: Float[Array, "V 3"]
    view_depth: Float[Array, " V"]
    normals: Float[Array, "V 3"]
    face_normals: Float[Array, "F 3"]
    c_obj: Float[Array, "V 3"]
    uvs: Float[Array, "V 2"] | None
    texture: Float[Array, "Ht Wt 3"] | None
    eye: Float[Array, "3"]
    lit: Float[Array, "_ 3"] | None
    shading: str = eqx.field(static=True)
    two_sided: bool = eqx.field(static=True)


def _towards_eye(normals, points, eye):
    facing = jnp.sum(normals * (eye - points), axis=-1, keepdims=True)
    return jnp.where(facing < 0, -normals, normals)


def prepare_surface(mesh, model, camera, material: Material, lights, shading: str,
                    two_sided: bool) -> Surface:
    """World-space geometry and (for flat/Gouraud) the lit colours, differentiably."""
    if shading not in SHADING_MODES:
        raise ValueError(f"shading must be one of {SHADING_MODES}; got {shading!r}")
    world = tf.transform_points(model, mesh.vertices)
    view_depth = -tf.transform_points(camera.view, world)[:, 2]
    if mesh.normals is None:
        obj_normals = vertex_normals(mesh.vertices, mesh.faces)
    else:
        obj_normals = mesh.normals
    normals = safe_normalize(obj_normals @ tf.normal_matrix(model).T)
    fn = face_normals(world, mesh.faces)
    eye = camera.eye
    dtype = world.dtype
    if mesh.colors is not None:
        c_obj = mesh.colors.astype(dtype)
    else:
        c_obj = jnp.broadcast_to(material.color.astype(dtype), world.shape)
    textured = mesh.texture is not None and mesh.uvs is not None
    lit = None
    if shading == "flat":
        corners = world[mesh.faces]
        centroid = jnp.mean(corners, axis=1)
        if textured:
            col = sample_texture(mesh.texture, jnp.mean(mesh.uvs[mesh.faces], axis=1))
        else:
            col = jnp.mean(c_obj[mesh.faces], axis=1)
        n = _towards_eye(fn, centroid, eye) if two_sided else fn
        lit = illuminate(centroid, n, eye, col, material, lights)
    elif shading == "gouraud":
        col = sample_texture(mesh.texture, mesh.uvs) if textured else c_obj
        n = _towards_eye(normals, world, eye) if two_sided else normals
        lit = illuminate(world, n, eye, col, material, lights)
    return Surface(faces=mesh.faces, world=world, view_depth=view_depth, normals=normals,
                   face_normals=fn, c_obj=c_obj, uvs=mesh.uvs if textured else None,
                   texture=mesh.texture if textured else None, eye=eye, lit=lit,
                   shading=shading, two_sided=two_sided)


def fragment_depth(surface: Surface, frags: Fragments) -> Float[Array, " N"]:
    """Eye-space depth (distance along the viewing direction, > 0 in front of the camera)."""
    return interpolate(surface.view_depth[:, None], surface.faces, frags)[:, 0]


def shade(surface: Surface, frags: Fragments, material: Material, lights):
    """`(rgb [N 3], normal [N 3], depth [N])` of fragments; normal = world shading normal."""
    depth = fragment_depth(surface, frags)
    if surface.shading == "flat":
        rgb = surface.lit[frags.face]
        normal = surface.face_normals[frags.face]
        if surface.two_sided:
            centroid = jnp.mean(surface.world[surface.faces[frags.face]], axis=1)
            normal = _towards_eye(normal, centroid, surface.eye)
        return rgb, normal, depth
    normal = safe_normalize(interpolate(surface.normals, surface.faces, frags))
    if surface.shading == "gouraud":
        rgb = interpolate(surface.lit, surface.faces, frags)
        if surface.two_sided:
            p = interpolate(surface.world, surface.faces, frags)
            normal = _towards_eye(normal, p, surface.eye)
        return rgb, normal, depth
    p = interpolate(surface.world, surface.faces, frags)
    if surface.two_sided:
        normal = _towards_eye(normal, p, surface.eye)
    if surface.texture is not None:
        c_obj = sample_texture(surface.texture, interpolate(surface.uvs, surface.faces, frags))
    else:
        c_obj = interpolate(surface.c_obj, surface.faces, frags)
    rgb = illuminate(p, normal, surface.eye, c_obj, material, lights)
    return rgb, normal, depth
