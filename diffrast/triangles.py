"""The setup stage of a render: the world-space mesh and its window-space triangles."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from . import transforms as tf
from .mesh import Mesh, vertex_normals
from .parts import world_points, world_winding
from .raster import Triangles, setup_triangles

if TYPE_CHECKING:
    from .render import RenderSettings, Scene

__all__ = ["window_triangles", "world_mesh"]


def world_mesh(scene: Scene) -> Mesh:
    """`scene.mesh` with its faces counter-clockwise seen from outside *in the world*.

    A mirroring model (`det(model[:3, :3]) < 0`; per part in a multi-part scene) reverses
    the winding of its faces, as `transform_mesh` does, so rendering with `model` equals
    rendering `transform_mesh(mesh, model)` (back-face culling and face normals included).
    Vertex normals are taken from the object-space mesh before the flip (then mapped by the
    normal matrix), so they stay outward too.
    """
    mesh = scene.mesh
    normals = mesh.normals if mesh.normals is not None else vertex_normals(mesh.vertices,
                                                                           mesh.faces)
    faces = world_winding(scene.model, scene.parts, mesh.faces)
    return dataclasses.replace(mesh, faces=faces, normals=normals)


def window_triangles(scene: Scene, settings: RenderSettings, mesh: Mesh | None = None
                     ) -> Triangles:
    """The setup stage: model → world → clip → near-plane clipping → window-space triangles.

    **Arguments:**

    - `scene`, `settings`: the render inputs (culling and hard/soft mode are read).
    - `mesh`: `world_mesh(scene)` when already computed.

    **Returns:**

    `Triangles` with `T = 2F` rows (`raster.setup_triangles`).
    """
    cam = scene.camera
    mesh = world_mesh(scene) if mesh is None else mesh
    world = world_points(scene.model, scene.parts, mesh.vertices)
    clip = tf.transform_points_homogeneous(cam.projection @ cam.view, world)
    return setup_triangles(clip, mesh.faces, cam.width, cam.height, settings.cull_backfaces,
                           exact=settings.mode == "hard")
