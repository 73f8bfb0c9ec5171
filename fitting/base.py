"""`SceneBase`: every value of a scene that a fit may change, in user units (a pytree).

`SceneBase(mesh, lights, material, pose, scale, views)`: the model matrix is split into a
rigid `pose` (`[4 4]`, T·R) and a fixed `scale` (`[3]`), `model = pose · S(scale)`, so a pose
fitted on SE(3) can always be written back as translation / axis-angle / scale. `views` holds
one `fitting.View` per target image. Build it from a scene file (`SceneBase.from_spec`) or
from diffrast objects (`SceneBase.from_scene`).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

import diffrast as dr
from diffrast import scene_file as sf
from diffrast.shading import check_lights

from .views import View

__all__ = ["SceneBase", "decompose_model", "settings_from_spec"]


def settings_from_spec(spec: sf.SceneSpec, *, dtype=None) -> dr.RenderSettings:
    """The `diffrast.RenderSettings` of a scene file's `[render]` table (as `build_scene`
    makes them, without building the scene); `dtype` defaults to JAX's default float."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    r = spec.render
    return dr.RenderSettings(mode=r.mode, shading=r.shading, sigma=jnp.asarray(r.sigma, dtype),
                             gamma=jnp.asarray(r.gamma, dtype),
                             background=jnp.asarray(r.background, dtype),
                             cull_backfaces=r.cull_backfaces)


def decompose_model(M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a 4x4 model matrix `T·R·S` into `(translation[3], R[3 3], scale[3])` (NumPy).

    `scale` are the column norms of the linear part (one negated when the determinant is
    negative); `R` is the rotation nearest to `A·S⁻¹` (SVD), exact for a T·R·S matrix.
    """
    M = np.asarray(M, dtype=np.float64)
    if M.shape != (4, 4):
        raise ValueError(f"decompose_model: `M` must be 4x4; got shape {M.shape}")
    A = M[:3, :3]
    s = np.linalg.norm(A, axis=0)
    if np.any(s == 0):
        raise ValueError("decompose_model: the model matrix has a zero column (scale 0)")
    if np.linalg.det(A) < 0:
        s[0] = -s[0]
    U, _, Vt = np.linalg.svd(A / s)
    R = U @ Vt
    if np.linalg.det(R) < 0:  # only for a badly sheared matrix
        U[:, -1] = -U[:, -1]
        R = U @ Vt
    return M[:3, 3].copy(), R, s


class SceneBase(eqx.Module):
    """Fields: `mesh` (`diffrast.Mesh`), `lights` (tuple), `material`, `pose` `[4 4]` rigid,
    `scale` `[3]`, `views` (tuple of `View`, one per target image)."""

    mesh: dr.Mesh
    lights: tuple
    material: dr.Material
    pose: Float[Array, "4 4"]
    scale: Float[Array, "3"]
    views: tuple

    def __init__(self, mesh, lights, material, pose, scale, views):
        if not isinstance(mesh, dr.Mesh):
            raise TypeError(f"SceneBase(mesh=...) must be a diffrast.Mesh; got "
                            f"{type(mesh).__name__}")
        if not isinstance(material, dr.Material):
            raise TypeError(f"SceneBase(material=...) must be a diffrast.Material; got "
                            f"{type(material).__name__}")
        views = tuple(views)
        if not views:
            raise ValueError("SceneBase(views=...) needs at least one view")
        for i, v in enumerate(views):
            if not isinstance(v, View):
                raise TypeError(f"SceneBase(views[{i}]) must be a fitting.View; got "
                                f"{type(v).__name__}")
        dtype = mesh.vertices.dtype
        self.mesh = mesh
        self.lights = check_lights(lights)
        self.material = material
        self.pose = jnp.asarray(pose, dtype)
        self.scale = jnp.asarray(scale, dtype)
        if self.pose.shape != (4, 4) or self.scale.shape != (3,):
            raise ValueError(f"SceneBase: `pose` must be 4x4 and `scale` [3]; got "
                             f"{self.pose.shape}, {self.scale.shape}")
        self.views = views

    @classmethod
    def from_spec(cls, spec: sf.SceneSpec, views=None, *, dtype=None) -> SceneBase:
        """From a scene file's values; `views` (default: the file's camera) are
        `CameraSpec`s or `View`s, one per target image. `dtype` defaults to JAX's default
        float (float32, or float64 with `jax_enable_x64`, which optimistix's internal
        scalars follow too)."""
        dtype = jnp.result_type(float) if dtype is None else dtype
        scene, _ = sf.build_scene(spec, dtype=dtype)
        dtype = scene.mesh.vertices.dtype
        tr = spec.transform
        pose = dr.transforms.compose(
            dr.transforms.translate(jnp.asarray(tr.translation, dtype)),
            dr.transforms.rotate(jnp.asarray(tr.rotation[:3], dtype),
                                 jnp.asarray(math.radians(tr.rotation[3]), dtype)))
        if views is None:
            views = [spec.camera]
        views = [v if isinstance(v, View) else View.from_spec(v, dtype=dtype) for v in views]
        return cls(scene.mesh, scene.lights, scene.material, pose, tr.scale, views)

    @classmethod
    def from_scene(cls, scene: dr.Scene, views=None) -> SceneBase:
        """From a `diffrast.Scene`; `views` default to its (fixed) camera."""
        if not isinstance(scene, dr.Scene):
            raise TypeError(f"SceneBase.from_scene(scene=...) must be a diffrast.Scene; got "
                            f"{type(scene).__name__}")
        t, R, s = decompose_model(scene.model)
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = R, t
        if views is None:
            views = [View.fixed(scene.camera)]
        return cls(scene.mesh, scene.lights, scene.material, pose, s, views)

    def model(self, pose: Array | None = None) -> Float[Array, "4 4"]:
        """`pose · S(scale)` (default: the base pose)."""
        pose = self.pose if pose is None else pose
        return pose.at[:3, :3].multiply(self.scale[None, :])

    def scenes(self) -> tuple:
        """The `diffrast.Scene` of every view at the base values."""
        model = self.model()
        return tuple(dr.Scene(self.mesh, v.camera(), self.lights, self.material, model)
                     for v in self.views)
