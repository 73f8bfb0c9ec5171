"""Cameras: a view matrix, a projection matrix and the image size (OpenGL conventions).

`clip = projection @ view @ world`. The camera looks down −z of eye space with +y up; the
window transform is glViewport(0, 0, width, height) and images are returned top row first
(see docs/DESIGN.md). Constructors take the parameters users optimise (eye, target, fov, or an
OpenCV K, R, t) so gradients flow from them into the matrices.

OpenCV interop: OpenCV's camera frame is x right, y down, z forward, and its pixel (0, 0) has its
centre at (0, 0) in pixel coordinates. So `R_gl = diag(1, −1, −1) · R_cv`, and the projection
matrix is built so that a point with OpenCV pixel coordinates `(u, v)` lands at image
coordinates `(u + 0.5, v + 0.5)`, i.e. exactly on pixel `(row = v, col = u)`.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import transforms as tf
from ._numerics import as_float


def _check_size(width, height):
    for name, v in (("width", width), ("height", height)):
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise ValueError(f"Camera {name} must be a positive int; got {v!r}")


def _check_near_far(near, far):
    try:
        n, f = float(near), float(far)
    except Exception:  # traced values are checked by the caller's own logic
        return
    if not (n > 0):
        raise ValueError(f"Camera near must be > 0; got {n}")
    if not (f > n):
        raise ValueError(f"Camera far must be > near; got near={n}, far={f}")


class AbstractCamera(eqx.Module):
    """What the renderer needs of a camera: `view` (world → eye, `[4 4]`), `projection`
    (eye → clip, `[4 4]`), `near`, `far` (the clip planes' distances, which also normalise depth
    in soft blending), `width`, `height` (the image size in pixels, static) and `eye` (the
    centre of projection in world space, `[3]`).

    `Camera` stores the two matrices; `PerspectiveCamera`, `OrthographicCamera` and
    `OpenCVCamera` store the parameters users fit (eye, target, field of view, focal length…)
    as array leaves and compute the matrices from them, so a fit can free any of them with
    `eqx.tree_at`-style selectors and get exact gradients. Every subclass provides the
    values above as fields or properties (they are not declared here, so each subclass
    chooses which are fields, and `dataclasses.replace(camera, fov_y=...)` works).
    """

    @property
    def viewer(self) -> Float[Array, "4"]:
        """The viewer in homogeneous world coordinates, `[4]`: `(eye, 1)` for a perspective
        camera and `(d, 0)` for an orthographic one, `d` the unit direction towards the
        viewer (an orthographic viewer is at infinity). Shading takes the view vector
        `E = normalize(viewer[:3] − viewer[3]·P)` from it, so orthographic highlights do not
        depend on where the eye point is put.

        It is the centre of projection: the homogeneous point that the projection maps to
        clip `x = y = w = 0`, the null vector of rows 0, 1 and 3 of `projection` (by
        cofactors, so any projective camera, oblique or skewed, is covered), signed so that
        it lies behind the image plane (`E` points towards the camera), taken to world space
        by the inverse view.
        """
        rows = self.projection[jnp.array([0, 1, 3])]
        cols = [rows[:, j] for j in range(4)]

        def det3(a, b, c):  # a polynomial: smooth derivatives even where it is 0
            return jnp.dot(a, jnp.cross(b, c))

        c = jnp.stack([(-1.0) ** i * det3(*(cols[:i] + cols[i + 1:])) for i in range(4)])
        # E at a point straight ahead, p = (0, 0, −1, 1) in eye space, is (c_x, c_y, c_z + c_w).
        c = jnp.where(c[2] + c[3] < 0, -c, c)
        world = tf.invert_affine(self.view) @ c  # world[3] = c[3]: exactly 0 for glOrtho
        direction = world[3] == 0
        scale = jnp.where(direction, jnp.linalg.norm(world[:3]), world[3])
        return world / scale

    def downscaled(self, factor: int):
        """The same camera on a pixel grid `factor` times coarser: the image is `width /
        factor` × `height / factor` pixels, each covering a `factor` × `factor` block of the
        original, and a point's window coordinates divide by `factor` (depth unchanged), so a
        render is the original's view sampled at the blocks' centres. Used for the start phase
        of a multi-start fit (`fitting.fit(start_scale=...)`).

        **Arguments:**

        - `factor`: a positive int that divides `width` and `height`.

        **Returns:** a camera of the same type. The view and projection (NDC) are unchanged;
        `OpenCVCamera` rescales its pixel-unit intrinsics to keep them so.
        """
        if not isinstance(factor, int) or isinstance(factor, bool) or factor < 1:
            raise ValueError(f"downscaled(factor=...) must be a positive int; got {factor!r}")
        if self.width % factor or self.height % factor:
            raise ValueError(f"downscaled(factor={factor}): the image size {self.width}x"
                             f"{self.height} is not divisible by {factor}")
        return self._with_size(self.width // factor, self.height // factor, factor)

    def _with_size(self, width: int, height: int, factor: int):
        # Width and height enter every other camera's projection through the aspect ratio
        # only, which an integer factor keeps; `OpenCVCamera` overrides this.
        return dataclasses.replace(self, width=width, height=height)

    def to_opencv(self):
        """`(K, R, t)` of this (perspective) camera in OpenCV's conventions."""
        p, w, h = self.projection, self.width, self.height
        fx = p[0, 0] * w / 2
        s = -p[0, 1] * w / 2
        cx = ((1 - p[0, 2]) * w - 1) / 2
        fy = p[1, 1] * h / 2
        cy = ((1 + p[1, 2]) * h - 1) / 2
        one, zero = jnp.ones_like(fx), jnp.zeros_like(fx)
        K = jnp.stack([jnp.stack([fx, s, cx]), jnp.stack([zero, fy, cy]),
                       jnp.stack([zero, zero, one])])
        flip = _flip(p.dtype)
        R = flip @ self.view[:3, :3]
        t = flip @ self.view[:3, 3]
        return K, R, t


def _flip(dtype) -> Float[Array, "3 3"]:
    """OpenCV's camera frame (x right, y down, z forward) ↔ OpenGL's eye frame."""
    return jnp.diag(jnp.array([1.0, -1.0, -1.0], dtype))


def _opencv_view(R: Float[Array, "3 3"], t: Float[Array, "3"]) -> Float[Array, "4 4"]:
    flip = _flip(R.dtype)
    return jnp.eye(4, dtype=R.dtype).at[:3, :3].set(flip @ R).at[:3, 3].set(flip @ t)


def _opencv_projection(fx, fy, cx, cy, s, near, far, width: int, height: int):
    """The OpenGL projection of intrinsics `fx, fy, cx, cy, s` (pixel centres at integers):
    a point at OpenCV pixel `(u, v)` lands at image coordinates `(u + 0.5, v + 0.5)`."""
    zero = jnp.zeros((), fx.dtype)
    n, f = near, far
    return jnp.stack([
        jnp.stack([2 * fx / width, -2 * s / width, 1 - (2 * cx + 1) / width, zero]),
        jnp.stack([zero, 2 * fy / height, (2 * cy + 1) / height - 1, zero]),
        jnp.stack([zero, zero, -(f + n) / (f - n), -2 * f * n / (f - n)]),
        jnp.stack([zero, zero, -jnp.ones((), fx.dtype), zero]),
    ])


def _check_fov(fov_y) -> None:
    try:
        fv = float(fov_y)
    except TypeError:  # traced
        return
    if not 0 < fv < 180:
        raise ValueError(f"Camera fov_y must be in (0, 180) degrees; got {fv}")


class Camera(AbstractCamera):
    """A pinhole (perspective) or orthographic camera.

    **Fields:** `view` Float[4 4] world → eye, `projection` Float[4 4] eye → clip,
    `near`, `far` the clip planes' distances (used to normalise depth in soft blending),
    `width`, `height` the image size in pixels (static: they define shapes).
    """

    view: Float[Array, "4 4"]
    projection: Float[Array, "4 4"]
    near: Float[Array, ""]
    far: Float[Array, ""]
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)

    def __init__(self, view, projection, near, far, width: int, height: int):
        _check_size(width, height)
        view, projection = as_float(view), as_float(projection)
        for name, m in (("view", view), ("projection", projection)):
            if m.shape != (4, 4):
                raise ValueError(f"Camera {name} must be a 4x4 matrix; got shape {m.shape}")
        _check_near_far(near, far)
        self.view = view
        self.projection = projection
        self.near = as_float(near, view.dtype)
        self.far = as_float(far, view.dtype)
        self.width = width
        self.height = height

    # ---------------------------------------------------------------- constructors
    @classmethod
    def look_at(cls, eye, target, up=(0.0, 1.0, 0.0), *, fov_y=45.0, near=0.1, far=100.0,
                width: int = 256, height: int = 256) -> Camera:
        """Perspective camera at `eye` looking at `target` (gluLookAt + gluPerspective).

        `fov_y` is the full vertical field of view in **degrees**.
        """
        _check_size(width, height)
        _check_near_far(near, far)
        _check_fov(fov_y)
        eye, target, up = as_float(eye), as_float(target), as_float(up)
        fov = as_float(fov_y, eye.dtype) * (math.pi / 180)
        view = tf.look_at(eye, target, up)
        proj = tf.perspective(fov, width / height, as_float(near, eye.dtype),
                              as_float(far, eye.dtype))
        return cls(view, proj, near, far, width, height)

    @classmethod
    def orthographic_look_at(cls, eye, target, up=(0.0, 1.0, 0.0), *, height_world=2.0,
                             near=0.1, far=100.0, width: int = 256,
                             height: int = 256) -> Camera:
        """Orthographic camera (glOrtho) whose image height spans `height_world` world units."""
        _check_size(width, height)
        _check_near_far(near, far)
        eye, target, up = as_float(eye), as_float(target), as_float(up)
        h = as_float(height_world, eye.dtype) / 2
        w = h * (width / height)
        view = tf.look_at(eye, target, up)
        proj = tf.ortho(-w, w, -h, h, as_float(near, eye.dtype), as_float(far, eye.dtype))
        return cls(view, proj, near, far, width, height)

    @classmethod
    def from_opencv(cls, K, R, t, *, width: int, height: int, near=0.1, far=100.0) -> Camera:
        """Camera from OpenCV intrinsics `K` [3 3] and extrinsics `R` [3 3], `t` [3].

        `x_cam = R @ x_world + t` in OpenCV's frame (x right, y down, z forward); pixel
        `(u, v) = (K @ x_cam)[:2] / z`, with pixel centres at integers.
        """
        _check_size(width, height)
        _check_near_far(near, far)
        K, R, t = as_float(K), as_float(R), as_float(t)
        if K.shape != (3, 3) or R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"Camera.from_opencv expects K [3,3], R [3,3], t [3]; got "
                             f"{K.shape}, {R.shape}, {t.shape}")
        n, f = as_float(near, K.dtype), as_float(far, K.dtype)
        proj = _opencv_projection(K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], n, f, width,
                                  height)
        view = _opencv_view(R, t)
        return cls(view, proj, near, far, width, height)

    @classmethod
    def from_pose(cls, camera_to_world, *, fov_y=45.0, near=0.1, far=100.0, width: int = 256,
                  height: int = 256) -> Camera:
        """Perspective camera from its pose: the 4x4 rigid transform camera → world.

        The camera looks down its own −z axis with +y up (OpenGL); `view = inverse(pose)`.
        """
        pose = as_float(camera_to_world)
        if pose.shape != (4, 4):
            raise ValueError(f"Camera.from_pose(camera_to_world=...) must be 4x4; got {pose.shape}")
        _check_size(width, height)
        _check_near_far(near, far)
        fov = as_float(fov_y, pose.dtype) * (math.pi / 180)
        proj = tf.perspective(fov, width / height, as_float(near, pose.dtype),
                              as_float(far, pose.dtype))
        return cls(tf.invert_affine(pose), proj, near, far, width, height)

    # ---------------------------------------------------------------- derived values
    @property
    def eye(self) -> Float[Array, "3"]:
        """World-space centre of projection (the view matrix's inverse applied to the origin)."""
        origin = jnp.zeros((4,), self.view.dtype).at[3].set(1)
        h = jnp.linalg.solve(self.view, origin)
        return h[:3] / h[3]



def _field(x, dtype, shape, cls: str, name: str) -> Array:
    x = as_float(x, dtype)
    if x.shape != shape:
        raise ValueError(f"{cls}({name}=...) must have shape {shape}; got {x.shape}")
    return x


def _look_at_fields(camera, eye, target, up, lens_name: str, lens, near, far, width, height):
    """Validate and set the fields shared by the look-at cameras (in `eye`'s float dtype)."""
    _check_size(width, height)
    _check_near_far(near, far)
    eye = as_float(eye)
    name = type(camera).__name__
    values = {"eye": (eye, (3,)), "target": (target, (3,)), "up": (up, (3,)),
              lens_name: (lens, ()), "near": (near, ()), "far": (far, ())}
    for field, (value, shape) in values.items():
        object.__setattr__(camera, field, _field(value, eye.dtype, shape, name, field))
    object.__setattr__(camera, "width", width)
    object.__setattr__(camera, "height", height)
    tf.look_at(camera.eye, camera.target, camera.up)  # validates eye != target, up ∦ view


class _LookAtCamera(AbstractCamera):
    """The fields and the view of the two look-at cameras (a camera at `eye` looking at
    `target`, `up` towards the image's +y; `view = look_at(eye, target, up)`)."""

    eye: Float[Array, "3"]
    target: Float[Array, "3"]
    up: Float[Array, "3"]
    near: Float[Array, ""]
    far: Float[Array, ""]
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)

    @property
    def view(self) -> Float[Array, "4 4"]:
        return tf.look_at(self.eye, self.target, self.up)


class PerspectiveCamera(_LookAtCamera):
    """A look-at perspective camera (gluLookAt + gluPerspective) kept as its parameters.

    **Arguments:**

    - `eye`, `target`, `up`: `[3]` world positions / direction; the camera sits at `eye`,
      looks at `target`, with `up` projected to the image's +y.
    - `fov_y`: `[]` the full vertical field of view in **degrees**, in (0, 180).
    - `near`, `far`: `[]` clip-plane distances, `0 < near < far`.
    - `width`, `height`: the image size in pixels (static).

    `view` and `projection` are computed from these array leaves, so each one can be fitted.
    """

    fov_y: Float[Array, ""]

    def __init__(self, eye, target, up=(0.0, 1.0, 0.0), *, fov_y=45.0, near=0.1, far=100.0,
                 width: int = 256, height: int = 256):
        _check_fov(fov_y)
        _look_at_fields(self, eye, target, up, "fov_y", fov_y, near, far, width, height)

    @property
    def projection(self) -> Float[Array, "4 4"]:
        fov = self.fov_y * (math.pi / 180)
        return tf.perspective(fov, self.width / self.height, self.near, self.far)


class OrthographicCamera(_LookAtCamera):
    """A look-at orthographic camera (glOrtho) whose image height spans `height_world` world
    units, kept as its parameters.

    **Arguments:**

    - `eye`, `target`, `up`: `[3]`, as for `PerspectiveCamera`.
    - `height_world`: `[]` world units spanned by the image height (> 0).
    - `near`, `far`: `[]` clip-plane distances along the view direction.
    - `width`, `height`: the image size in pixels (static).
    """

    height_world: Float[Array, ""]

    def __init__(self, eye, target, up=(0.0, 1.0, 0.0), *, height_world=2.0, near=0.1,
                 far=100.0, width: int = 256, height: int = 256):
        _look_at_fields(self, eye, target, up, "height_world", height_world, near, far, width,
                        height)

    @classmethod
    def in_pixels(cls, width: int, height: int, *, principal=None, depth=None,
                  dtype=None) -> OrthographicCamera:
        """An orthographic camera whose world units are pixels, in the frame photometric-stereo
        data use (DiLiGenT): `x = col − cx` (image right), `y = −(row − cy)` (image up), `z`
        towards the camera, which looks down −z.

        **Arguments:**

        - `width`, `height`: the image size in pixels (static).
        - `principal`: `(cx, cy)`, the image point (pixel centres at integer `(col, row)`,
          row 0 at the top) where the world origin projects; default the image centre
          `((width − 1)/2, (height − 1)/2)`.
        - `depth`: the eye's height above the `z = 0` plane; the clip planes keep
          `−depth < z < depth` (default `max(width, height)`).
        - `dtype`: the float dtype of the fields (default float32, or float64 with x64).

        **Returns:** an `OrthographicCamera`; world `(col − cx, cy − row, 0)` lands on the
        centre of pixel `(row, col)`.
        """
        _check_size(width, height)
        cx, cy = ((width - 1) / 2, (height - 1) / 2) if principal is None else principal
        depth = float(max(width, height)) if depth is None else depth
        if not float(depth) > 0:
            raise ValueError(f"OrthographicCamera.in_pixels(depth=...) must be > 0; got {depth}")
        dtype = dtype or jnp.zeros(()).dtype
        ex = jnp.asarray(width / 2 - 0.5, dtype) - jnp.asarray(cx, dtype)
        ey = jnp.asarray(cy, dtype) + jnp.asarray(0.5 - height / 2, dtype)
        d = jnp.asarray(depth, dtype)
        return cls(jnp.stack([ex, ey, d]), jnp.stack([ex, ey, jnp.zeros_like(d)]),
                   jnp.asarray([0.0, 1.0, 0.0], dtype), height_world=float(height),
                   near=d / 2 ** 10, far=2 * d, width=width, height=height)

    @property
    def projection(self) -> Float[Array, "4 4"]:
        h = self.height_world / 2
        w = h * (self.width / self.height)
        return tf.ortho(-w, w, -h, h, self.near, self.far)


class OpenCVCamera(AbstractCamera):
    """A pinhole camera in OpenCV's form, kept as intrinsics and extrinsics.

    **Arguments:**

    - `focal`: `[2]` `(fx, fy)` in pixels; `principal`: `[2]` `(cx, cy)` in pixels (pixel
      centres at integers); `skew`: `[]` the `K[0, 1]` entry (default 0).
    - `world_to_camera`: `[4 4]` the rigid extrinsics `[R t; 0 1]`, `x_cam = R @ x_world + t`
      in OpenCV's camera frame (x right, y down, z forward).
    - `width`, `height`: the image size in pixels (static); `near`, `far` the clip planes.

    `OpenCVCamera.from_K(K, R, t, ...)` builds one from a `[3 3]` intrinsic matrix. Same
    matrices as `Camera.from_opencv`; the focal length, principal point and pose are array
    leaves that a fit can free (the pose on SE(3)).
    """

    focal: Float[Array, "2"]
    principal: Float[Array, "2"]
    skew: Float[Array, ""]
    world_to_camera: Float[Array, "4 4"]
    near: Float[Array, ""]
    far: Float[Array, ""]
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)

    def __init__(self, focal, principal, world_to_camera, *, skew=0.0, width: int,
                 height: int, near=0.1, far=100.0):
        _check_size(width, height)
        _check_near_far(near, far)
        name = type(self).__name__
        focal = as_float(focal)
        self.focal = _field(focal, focal.dtype, (2,), name, "focal")
        self.principal = _field(principal, focal.dtype, (2,), name, "principal")
        self.skew = _field(skew, focal.dtype, (), name, "skew")
        self.world_to_camera = _field(world_to_camera, focal.dtype, (4, 4), name,
                                      "world_to_camera")
        self.near = _field(near, focal.dtype, (), name, "near")
        self.far = _field(far, focal.dtype, (), name, "far")
        self.width, self.height = width, height

    @classmethod
    def from_K(cls, K, R, t, *, width: int, height: int, near=0.1, far=100.0) -> OpenCVCamera:
        """From intrinsics `K` `[3 3]` and extrinsics `R` `[3 3]`, `t` `[3]` (OpenCV)."""
        K = as_float(K)
        name = cls.__name__
        K = _field(K, K.dtype, (3, 3), name, "K")
        R = _field(R, K.dtype, (3, 3), name, "R")
        t = _field(t, K.dtype, (3,), name, "t")
        pose = jnp.eye(4, dtype=K.dtype).at[:3, :3].set(R).at[:3, 3].set(t)
        return cls(jnp.stack([K[0, 0], K[1, 1]]), jnp.stack([K[0, 2], K[1, 2]]), pose,
                   skew=K[0, 1], width=width, height=height, near=near, far=far)

    def _with_size(self, width: int, height: int, factor: int):
        # NDC x = 2·fx/W · x/z − 2·s/W · y/z + 1 − (2·cx + 1)/W (and likewise y) is unchanged
        # by W → W/f with fx, s → ·/f and cx + 1/2 → (cx + 1/2)/f.
        return OpenCVCamera(self.focal / factor, (self.principal + 0.5) / factor - 0.5,
                            self.world_to_camera, skew=self.skew / factor, width=width,
                            height=height, near=self.near, far=self.far)

    @property
    def K(self) -> Float[Array, "3 3"]:
        (fx, fy), (cx, cy), s = self.focal, self.principal, self.skew
        zero, one = jnp.zeros_like(fx), jnp.ones_like(fx)
        return jnp.stack([jnp.stack([fx, s, cx]), jnp.stack([zero, fy, cy]),
                          jnp.stack([zero, zero, one])])

    @property
    def view(self) -> Float[Array, "4 4"]:
        return _opencv_view(self.world_to_camera[:3, :3], self.world_to_camera[:3, 3])

    @property
    def projection(self) -> Float[Array, "4 4"]:
        (fx, fy), (cx, cy) = self.focal, self.principal
        return _opencv_projection(fx, fy, cx, cy, self.skew, self.near, self.far, self.width,
                                  self.height)

    @property
    def eye(self) -> Float[Array, "3"]:
        R, t = self.world_to_camera[:3, :3], self.world_to_camera[:3, 3]
        return -(R.T @ t)


def check_camera(camera: AbstractCamera) -> None:
    """Validate a camera with concrete values on the host: computing its `view` and
    `projection` runs the matrix builders' checks in NumPy (eye ≠ target, 0 < fov < 180°,
    0 < near < far, …) and raises `ValueError` naming the bad parameter. `render` calls it
    before it runs its program with NaN checks (`diffrast.checks`), so a camera edited with
    `eqx.tree_at` (which skips `__init__`) still gets a clear error."""
    camera.view, camera.projection  # noqa: B018 (evaluated for their checks)


def project(camera: AbstractCamera, points: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
    """World points → window coordinates `(x_w, y_w, z_w)`: origin bottom-left, depth in [0, 1].

    Image pixel `(row, col)` has its centre at `(col + 0.5, H − row − 0.5)`.
    """
    clip = tf.transform_points_homogeneous(camera.projection @ camera.view, points)
    ndc = tf.perspective_divide(clip)
    win = tf.transform_points(tf.viewport(0, 0, camera.width, camera.height), ndc)
    return win
