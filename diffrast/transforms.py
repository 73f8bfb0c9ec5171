"""4x4 homogeneous transforms: translate, scale, rotate, compose, viewing and projection.

The projection and window matrices (`perspective`, `frustum`, `ortho`, `lecture_perspective`,
`viewport`, `lecture_window`) live in `diffrast.projections` and are re-exported here.

Conventions (docs/DESIGN.md): right-handed, column vectors `p' = M @ p`, angles in radians,
θ > 0 rotates counter-clockwise when looking down the axis towards the origin (so
`rotate_z(θ)` turns x̂ towards ŷ). Projections produce OpenGL clip coordinates: the camera
looks down −z, `ndc = clip[:3] / clip[3]` and the near plane lands on `z_ndc = −1`.

Every function is pure `jax.numpy`, works under `jit`, `grad`, `jvp` and `vmap`, and returns
arrays in the floating dtype of its array inputs; integers and plain Python numbers become
the default float (float32, or float64 with `jax_enable_x64`). Arguments are validated at the
boundary: wrong shapes always raise `ValueError` naming the argument; value checks (zero
axis, bad near/far, ...) raise `ValueError` for concrete values. For traced values, only the
projection and window parameters are checked at run time (one `checks.check` per matrix);
degenerate traced inputs elsewhere give finite (documented) results, never NaN.

Each public function validates and converts its arguments in Python, then calls a jitted core
(`_name`), so eager calls cost one dispatch and nested use under `jit` simply inlines it.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._args import (
    _as,
    _concrete,
    _float_dtype,
    _homogeneous,
    _matrix,
    _require_nonzero,
)
from ._numerics import safe_normalize
from ._typing import Mat3Like, Mat4Like, Points3Like, Points4Like, Scalar, Vec3Like
from .projections import frustum as frustum
from .projections import lecture_perspective as lecture_perspective
from .projections import lecture_window as lecture_window
from .projections import ortho as ortho
from .projections import perspective as perspective
from .projections import viewport as viewport
from .rotations import _rotate
from .rotations import cross_matrix as cross_matrix
from .rotations import rotate as rotate
from .rotations import rotation_from_quaternion as rotation_from_quaternion
from .rotations import rotation_from_rotvec as rotation_from_rotvec
from .rotations import rotvec_from_rotation as rotvec_from_rotation

__all__ = [
    "identity",
    "translate",
    "scale",
    "rotate_x",
    "rotate_y",
    "rotate_z",
    "rotate",
    "cross_matrix",
    "rotation_from_quaternion",
    "rotation_from_rotvec",
    "rotvec_from_rotation",
    "compose",
    "trs",
    "rotate_about",
    "scale_about",
    "invert_affine",
    "normal_matrix",
    "transform_points",
    "transform_points_homogeneous",
    "transform_vectors",
    "perspective_divide",
    "look_at_basis",
    "look_at",
    "perspective",
    "frustum",
    "ortho",
    "lecture_perspective",
    "viewport",
    "lecture_window",
]


# --------------------------------------------------------------------------------------------
# Basic matrices: translation, scale, rotation about a coordinate axis
# --------------------------------------------------------------------------------------------


def identity(dtype=jnp.float32) -> Float[Array, "4 4"]:
    """The 4x4 identity matrix in `dtype`."""
    return jnp.eye(4, dtype=dtype)


@jax.jit
def _translate(t: Float[Array, "3"]) -> Float[Array, "4 4"]:
    return _homogeneous(jnp.eye(3, dtype=t.dtype), t)


def translate(t: Vec3Like) -> Float[Array, "4 4"]:
    """Translation `T(t)`: `[[I, t], [0, 1]]`, so `T(t) @ [p, 1] = [p + t, 1]`."""
    return _translate(_as(t, _float_dtype(t), (3,), "t", "translate"))


def _scale_vector(s, dtype, name: str, fn: str) -> Float[Array, "3"]:
    """`s` (a scalar or `[3]`) as a `[3]` vector of `dtype`."""
    s = jnp.asarray(s, dtype=dtype)
    if s.shape == ():
        s = jnp.broadcast_to(s, (3,))
    if s.shape != (3,):
        raise ValueError(f"{fn}: `{name}` must be a scalar or have shape (3,), got {s.shape}")
    return s


@jax.jit
def _scale(s: Float[Array, "3"]) -> Float[Array, "4 4"]:
    return _homogeneous(jnp.diag(s))


def scale(s: Vec3Like | Scalar) -> Float[Array, "4 4"]:
    """Scale about the origin `S(s) = diag(sx, sy, sz, 1)`; a scalar `s` scales uniformly."""
    return _scale(_scale_vector(s, _float_dtype(s), "s", "scale"))


@functools.partial(jax.jit, static_argnums=(1, 2))
def _plane_rotation(theta: Float[Array, ""], i: int, j: int) -> Float[Array, "4 4"]:
    """Rotation by `theta` in the (i, j) coordinate plane, turning axis i towards axis j."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    M = jnp.eye(4, dtype=theta.dtype)
    return M.at[i, i].set(c).at[i, j].set(-s).at[j, i].set(s).at[j, j].set(c)


def rotate_x(theta: Scalar) -> Float[Array, "4 4"]:
    """`R_x(θ)`: `[[1,0,0],[0,c,−s],[0,s,c]]` (turns ŷ towards ẑ)."""
    return _plane_rotation(_as(theta, _float_dtype(theta), (), "theta", "rotate_x"), 1, 2)


def rotate_y(theta: Scalar) -> Float[Array, "4 4"]:
    """`R_y(θ)`: `[[c,0,s],[0,1,0],[−s,0,c]]` (turns ẑ towards x̂)."""
    return _plane_rotation(_as(theta, _float_dtype(theta), (), "theta", "rotate_y"), 2, 0)


def rotate_z(theta: Scalar) -> Float[Array, "4 4"]:
    """`R_z(θ)`: `[[c,−s,0],[s,c,0],[0,0,1]]` (turns x̂ towards ŷ)."""
    return _plane_rotation(_as(theta, _float_dtype(theta), (), "theta", "rotate_z"), 0, 1)


# --------------------------------------------------------------------------------------------
# Composition, transformation about a point, inverses
# --------------------------------------------------------------------------------------------


def compose(*Ms: Mat4Like) -> Float[Array, "4 4"]:
    """`M1 @ M2 @ … @ Mk`: the rightmost matrix acts on points first (at least one matrix)."""
    if not Ms:
        raise ValueError("compose: needs at least one matrix")
    mats = [_matrix(M, f"Ms[{i}]", "compose") for i, M in enumerate(Ms)]
    return functools.reduce(jnp.matmul, mats)


def trs(
    translation: Vec3Like,
    rotation: Mat4Like | Mat3Like,
    scale: Vec3Like | Scalar,
) -> Float[Array, "4 4"]:
    """`T(translation) · R · S(scale)`: scale first, then rotate, then translate (`M_t`).

    `rotation` is a `[4, 4]` (or `[3, 3]`) rotation matrix, `scale` a `[3]` vector or scalar.
    """
    dtype = _float_dtype(translation, rotation, scale)
    t = _as(translation, dtype, (3,), "translation", "trs")
    R = _matrix(jnp.asarray(rotation, dtype), "rotation", "trs", ((3, 3), (4, 4)))
    return _trs(t, R[:3, :3], _scale_vector(scale, dtype, "scale", "trs"))


@jax.jit
def _trs(t: Float[Array, "3"], R: Float[Array, "3 3"], s: Float[Array, "3"]) -> Array:
    return _homogeneous(R * s, t)  # R @ diag(s) scales the columns


@jax.jit
def _about(p: Float[Array, "3"], M: Float[Array, "4 4"]) -> Float[Array, "4 4"]:
    """`T(p) · M · T(−p)`."""
    return _translate(p) @ M @ _translate(-p)


def rotate_about(
    point: Vec3Like, axis: Vec3Like, theta: Scalar
) -> Float[Array, "4 4"]:
    """Rotation about the line through `point` along `axis`: `T(p) · R(axis, θ) · T(−p)`."""
    dtype = _float_dtype(point, axis, theta)
    p = _as(point, dtype, (3,), "point", "rotate_about")
    axis = _as(axis, dtype, (3,), "axis", "rotate_about")
    theta = _as(theta, dtype, (), "theta", "rotate_about")
    _require_nonzero(axis, "axis", "rotate_about")
    return _about(p, _rotate(axis, theta))


def scale_about(
    point: Vec3Like, s: Vec3Like | Scalar
) -> Float[Array, "4 4"]:
    """Scale about `point` (which stays fixed): `T(p) · S(s) · T(−p)`."""
    dtype = _float_dtype(point, s)
    p = _as(point, dtype, (3,), "point", "scale_about")
    return _about(p, _scale(_scale_vector(s, dtype, "s", "scale_about")))


@jax.jit
def _invert_affine(M: Float[Array, "4 4"]) -> Float[Array, "4 4"]:
    A_inv = jnp.linalg.inv(M[:3, :3])
    return _homogeneous(A_inv, -A_inv @ M[:3, 3])


def invert_affine(M: Mat4Like) -> Float[Array, "4 4"]:
    """Inverse of an affine `M = [[A, t], [0, 1]]`: `[[A⁻¹, −A⁻¹·t], [0, 1]]`.

    A concrete `M` whose last row is not `(0, 0, 0, 1)` raises `ValueError` (use
    `jnp.linalg.inv` for projective matrices).
    """
    M = _matrix(M, "M", "invert_affine")
    row = _concrete(M[3])
    if row is not None and not np.allclose(row, [0, 0, 0, 1]):
        raise ValueError(f"invert_affine: `M` is not affine, its last row is {row.tolist()}")
    return _invert_affine(M)


@jax.jit
def _normal_matrix(A: Float[Array, "3 3"]) -> Float[Array, "3 3"]:
    return jnp.linalg.inv(A).T


def normal_matrix(M: Mat4Like | Mat3Like) -> Float[Array, "3 3"]:
    """`(A⁻¹)ᵀ` for the linear part `A` of `M`: maps normals so they stay perpendicular to the
    transformed tangents (`A·t`). The result is not normalised; renormalise the normals."""
    return _normal_matrix(_matrix(M, "M", "normal_matrix", ((3, 3), (4, 4)))[:3, :3])


# --------------------------------------------------------------------------------------------
# Applying matrices to point sets
# --------------------------------------------------------------------------------------------


def _points(p, dtype, name: str, fn: str, width: int = 3) -> Array:
    p = jnp.asarray(p, dtype=dtype)
    if p.ndim < 1 or p.shape[-1] != width:
        raise ValueError(f"{fn}: `{name}` must have shape [N, {width}], got {p.shape}")
    return p


def _matrix_and_points(M, p, name: str, fn: str) -> tuple[Array, Array]:
    M = _matrix(M, "M", fn)
    dtype = _float_dtype(M, p)
    return M.astype(dtype), _points(p, dtype, name, fn)


def transform_points(
    M: Mat4Like, p: Points3Like
) -> Float[Array, "N 3"]:
    """Affine image of points (`w = 1`, no divide): `p @ A.T + t` for `M = [[A, t], ...]`.

    `p` is `[N, 3]` (any leading dimensions are kept).
    """
    M, p = _matrix_and_points(M, p, "p", "transform_points")
    return p @ M[:3, :3].T + M[:3, 3]


def transform_points_homogeneous(
    M: Mat4Like, p: Points3Like
) -> Float[Array, "N 4"]:
    """`M @ [p, 1]` for each point: `[N, 3]` → `[N, 4]` (e.g. clip coordinates)."""
    M, p = _matrix_and_points(M, p, "p", "transform_points_homogeneous")
    return p @ M[:, :3].T + M[:, 3]


def transform_vectors(
    M: Mat4Like, v: Points3Like
) -> Float[Array, "N 3"]:
    """Directions (`w = 0`, translation ignored): `v @ A.T`. For normals use `normal_matrix`."""
    M, v = _matrix_and_points(M, v, "v", "transform_vectors")
    return v @ M[:3, :3].T


def perspective_divide(clip: Points4Like) -> Float[Array, "N 3"]:
    """`clip[:, :3] / clip[:, 3]` (NDC). No guard: clip against the near plane first
    (`diffrast.clip`), which keeps `w > 0`."""
    clip = _points(clip, _float_dtype(clip), "clip", "perspective_divide", width=4)
    return clip[..., :3] / clip[..., 3:]


# --------------------------------------------------------------------------------------------
# Viewing transform
# --------------------------------------------------------------------------------------------


@jax.jit
def _look_at_basis(eye: Array, target: Array, up: Array) -> tuple[Array, Array, Array]:
    dtype = eye.dtype
    n = safe_normalize(eye - target)
    side = jnp.cross(up, n)
    parallel = side @ side <= jnp.finfo(dtype).eps * (up @ up)
    fallback = jnp.eye(3, dtype=dtype)[jnp.argmin(jnp.abs(jax.lax.stop_gradient(n)))]
    u = safe_normalize(jnp.where(parallel, jnp.cross(fallback, n), side))
    return u, jnp.cross(n, u), n


def _look_at_args(eye, target, up, fn: str) -> tuple[Array, Array, Array]:
    dtype = _float_dtype(eye, target, up)
    eye = _as(eye, dtype, (3,), "eye", fn)
    target = _as(target, dtype, (3,), "target", fn)
    up = _as(up, dtype, (3,), "up", fn)
    e, t = _concrete(eye), _concrete(target)
    if e is not None and t is not None and np.array_equal(e, t):
        raise ValueError(f"{fn}: `eye` and `target` must differ, both are {e.tolist()}")
    _require_nonzero(up, "up", fn)
    return eye, target, up


def look_at_basis(
    eye: Vec3Like, target: Vec3Like, up: Vec3Like
) -> tuple[Float[Array, "3"], Float[Array, "3"], Float[Array, "3"]]:
    """The camera's orthonormal, right-handed basis `(u, v, n)` (`u × v = n`).

    `n = normalize(eye − target)` (the camera looks down −n), `u = normalize(up × n)`,
    `v = n × u`. When `up ∥ n` (`|up × n|² ≤ ε·|up|²`, ε the dtype's machine epsilon) the
    fallback up vector is the coordinate axis least aligned with `n` (smallest `|n_i|`), so
    values and gradients stay finite. Concrete `eye == target` or a zero `up` raise
    `ValueError`; traced ones give zero vectors instead of NaN.
    """
    return _look_at_basis(*_look_at_args(eye, target, up, "look_at_basis"))


@jax.jit
def _look_at(eye: Array, target: Array, up: Array) -> Float[Array, "4 4"]:
    R = jnp.stack(_look_at_basis(eye, target, up))
    return _homogeneous(R, -R @ eye)


def look_at(
    eye: Vec3Like, target: Vec3Like, up: Vec3Like
) -> Float[Array, "4 4"]:
    """The viewing transform `M_view = R_view · T_view` with the centre of projection at `eye`.

    `R_view` has rows `u, v, n` (see `look_at_basis`), `T_view = T(−eye)`: the eye maps to
    the origin and the target onto the −z axis. Identical to `gluLookAt(eye, target, up)`.
    """
    return _look_at(*_look_at_args(eye, target, up, "look_at"))
