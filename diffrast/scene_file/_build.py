"""Scene-file values into diffrast objects: `build_scene(spec) -> (Scene, RenderSettings)`."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import transforms
from ..camera import OrthographicCamera, PerspectiveCamera
from ..io import load_mesh
from ..primitives import cube, default_object, icosphere, torus
from ..render import RenderSettings, Scene
from ..shading import AmbientLight, DirectionalLight, Material, PointLight
from ._schema import CameraSpec, MeshSpec, SceneFileError, SceneSpec


def _build_mesh(spec: MeshSpec, dtype):
    if spec.path is not None:
        try:
            mesh = load_mesh(spec.path)
        except (OSError, ValueError) as e:
            raise SceneFileError("mesh.path", f"cannot load mesh {spec.path}: {e}") from e
    elif spec.builtin == "icosphere":
        mesh = icosphere(spec.subdivisions, dtype=dtype)
    elif spec.builtin == "cube":
        mesh = cube(dtype=dtype)
    elif spec.builtin == "torus":
        mesh = torus(dtype=dtype)
    else:
        mesh = default_object(dtype=dtype)

    def cast(x):
        if isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jnp.floating):
            return x.astype(dtype)
        return x

    mesh = jax.tree_util.tree_map(cast, mesh)
    if spec.color is not None:
        n = mesh.vertices.shape[0]
        colors = jnp.broadcast_to(jnp.asarray(spec.color, dtype), (n, 3))
        mesh = eqx.tree_at(
            lambda m: (m.colors, m.texture), mesh, (colors, None), is_leaf=lambda x: x is None
        )
    return mesh


def build_camera(c: CameraSpec, *, dtype=None):
    """The camera of a `[camera]` table: a `diffrast.PerspectiveCamera` or
    `diffrast.OrthographicCamera`, whose eye, target, up and lens are array leaves (so a fit
    can free them); every float is `dtype` (default float32)."""
    dtype = jnp.float32 if dtype is None else dtype

    def arr(x):
        return jnp.asarray(x, dtype=dtype)

    if c.projection == "perspective":
        return PerspectiveCamera(arr(c.eye), arr(c.target), arr(c.up), fov_y=arr(c.fov_y),
                                 near=arr(c.near), far=arr(c.far), width=c.width,
                                 height=c.height)
    return OrthographicCamera(arr(c.eye), arr(c.target), arr(c.up),
                              height_world=arr(c.ortho_height), near=arr(c.near),
                              far=arr(c.far), width=c.width, height=c.height)


def build_scene(spec: SceneSpec, *, dtype=None):
    """Turn a `SceneSpec` into `(diffrast.Scene, diffrast.RenderSettings)`.

    Every float array is `dtype` (default float32, the project's default). A mesh file that
    cannot be read raises `SceneFileError` for `mesh.path`.
    """
    dtype = jnp.float32 if dtype is None else dtype

    def arr(x):
        return jnp.asarray(x, dtype=dtype)

    mesh = _build_mesh(spec.mesh, dtype)

    tr = spec.transform
    axis, degrees = tr.rotation[:3], tr.rotation[3]
    model = transforms.compose(
        transforms.translate(arr(tr.translation)),
        transforms.rotate(arr(axis), arr(math.radians(degrees))),
        transforms.scale(arr(tr.scale)),
    )

    camera = build_camera(spec.camera, dtype=dtype)

    lights = []
    for light in spec.lights:
        if light.type == "ambient":
            lights.append(AmbientLight(color=arr(light.color), intensity=arr(light.intensity)))
        elif light.type == "point":
            lights.append(
                PointLight(
                    position=arr(light.position), color=arr(light.color),
                    intensity=arr(light.intensity), attenuation=arr(light.attenuation),
                )
            )
        else:
            lights.append(
                DirectionalLight(
                    direction=arr(light.direction), color=arr(light.color),
                    intensity=arr(light.intensity),
                )
            )

    m = spec.material
    material = Material(
        color=arr(m.color), ka=arr(m.ka), kd=arr(m.kd), ks=arr(m.ks),
        shininess=arr(m.shininess), specular=m.specular,
    )
    scene = Scene(
        mesh=mesh, camera=camera, lights=tuple(lights), material=material, model=model
    )
    r = spec.render
    settings = RenderSettings(
        mode=r.mode, shading=r.shading, sigma=arr(r.sigma), gamma=arr(r.gamma),
        background=arr(r.background), cull_backfaces=r.cull_backfaces,
    )
    return scene, settings
