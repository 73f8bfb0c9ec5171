"""Views: the camera of one target image, kept as look-at parameters so eye/target can be fitted.

`View.look_at(...)` / `View.orthographic(...)` store `eye`, `target`, `up` (array leaves), the
lens (`fov_y` in degrees or `ortho_height` in world units), `near`, `far` and the image size;
`view.camera(eye, target)` builds the `diffrast.Camera` (differentiable in eye and target).
`View.fixed(camera)` wraps any `diffrast.Camera` (e.g. from OpenCV intrinsics); such a view
cannot have its eye/target fitted. `View.from_spec(camera_spec)` reads a scene file's
`[camera]` table (`diffrast.scene_file.CameraSpec`).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

import diffrast as dr

__all__ = ["View", "PROJECTIONS"]

PROJECTIONS = ("perspective", "orthographic", "fixed")


class View(eqx.Module):
    """One camera. **Fields:** `eye`, `target`, `up` `[3]`; `lens` the vertical field of view
    (degrees, perspective) or the world height of the image (orthographic); `near`, `far`;
    `width`, `height`, `projection` (static); `fixed_camera` the camera of a fixed view."""

    eye: Float[Array, "3"]
    target: Float[Array, "3"]
    up: Float[Array, "3"]
    lens: Float[Array, ""]
    near: Float[Array, ""]
    far: Float[Array, ""]
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    projection: str = eqx.field(static=True)
    fixed_camera: dr.Camera | None

    def __init__(self, eye, target, up, lens, near, far, width: int, height: int,
                 projection: str, fixed_camera: dr.Camera | None = None, *, dtype=None):
        if projection not in PROJECTIONS:
            raise ValueError(f"View(projection=...) must be one of {PROJECTIONS}; got "
                             f"{projection!r}")
        for name, v in (("width", width), ("height", height)):
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"View({name}=...) must be a positive int; got {v!r}")
        if dtype is None:  # JAX's default float (float32, float64 with jax_enable_x64)
            dtype = jnp.result_type(float)
        for name, v, shape in (("eye", eye, (3,)), ("target", target, (3,)), ("up", up, (3,)),
                               ("lens", lens, ()), ("near", near, ()), ("far", far, ())):
            a = jnp.asarray(v, dtype)
            if a.shape != shape:
                raise ValueError(f"View({name}=...) must have shape {shape}; got {a.shape}")
            setattr(self, name, a)
        self.width = width
        self.height = height
        self.projection = projection
        if (projection == "fixed") != (fixed_camera is not None):
            raise ValueError("View(fixed_camera=...) is given exactly when projection='fixed'")
        self.fixed_camera = fixed_camera

    @classmethod
    def look_at(cls, eye, target, up=(0.0, 1.0, 0.0), *, fov_y=45.0, near=0.1, far=100.0,
                width: int = 64, height: int = 64, dtype=None) -> View:
        """A perspective view (gluLookAt + gluPerspective; `fov_y` in degrees)."""
        view = cls(eye, target, up, fov_y, near, far, width, height, "perspective", dtype=dtype)
        view.camera()  # validates eye != target, up, fov_y, near < far (concrete values)
        return view

    @classmethod
    def orthographic(cls, eye, target, up=(0.0, 1.0, 0.0), *, ortho_height=2.0, near=0.1,
                     far=100.0, width: int = 64, height: int = 64, dtype=None) -> View:
        """An orthographic view whose image height spans `ortho_height` world units."""
        view = cls(eye, target, up, ortho_height, near, far, width, height, "orthographic",
                   dtype=dtype)
        view.camera()
        return view

    @classmethod
    def fixed(cls, camera: dr.Camera) -> View:
        """A view with a given camera (its eye and target cannot be fitted)."""
        if not isinstance(camera, dr.Camera):
            raise TypeError(f"View.fixed(camera=...) must be a diffrast.Camera; got "
                            f"{type(camera).__name__}")
        eye = camera.eye
        return cls(eye, eye - camera.view[2, :3], camera.view[1, :3], 0.0, camera.near,
                   camera.far, camera.width, camera.height, "fixed", camera,
                   dtype=camera.view.dtype)

    @classmethod
    def from_spec(cls, spec, *, dtype=None) -> View:
        """From a `diffrast.scene_file.CameraSpec` (a scene file's `[camera]` table)."""
        if spec.projection == "perspective":
            return cls.look_at(spec.eye, spec.target, spec.up, fov_y=spec.fov_y,
                               near=spec.near, far=spec.far, width=spec.width,
                               height=spec.height, dtype=dtype)
        return cls.orthographic(spec.eye, spec.target, spec.up, ortho_height=spec.ortho_height,
                                near=spec.near, far=spec.far, width=spec.width,
                                height=spec.height, dtype=dtype)

    @property
    def can_move(self) -> bool:
        """Whether eye/target can be fitted (a look-at view)."""
        return self.projection != "fixed"

    def camera(self, eye: Array | None = None, target: Array | None = None) -> dr.Camera:
        """The `diffrast.Camera` at `eye`/`target` (default: this view's own)."""
        if self.projection == "fixed":
            return self.fixed_camera
        eye = self.eye if eye is None else eye
        target = self.target if target is None else target
        if self.projection == "perspective":
            return dr.Camera.look_at(eye, target, self.up, fov_y=self.lens, near=self.near,
                                     far=self.far, width=self.width, height=self.height)
        return dr.Camera.orthographic_look_at(eye, target, self.up, height_world=self.lens,
                                              near=self.near, far=self.far, width=self.width,
                                              height=self.height)
