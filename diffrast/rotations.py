"""Rotations as 4x4 matrices: axis–angle (glRotate), quaternions and rotation vectors.

`rotate(axis, θ)`, `rotation_from_quaternion(q)`, `rotation_from_rotvec(r)` (the exponential
map) and its inverse `rotvec_from_rotation(R)`. Conventions as in `diffrast.transforms`, which
re-exports every public name here: column vectors, radians, θ > 0 counter-clockwise looking
down the axis towards the origin. Values and gradients are finite at the singular points
(zero axis when traced, θ = 0, θ = π).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._args import _as, _float_dtype, _homogeneous, _matrix, _require_nonzero, _rows
from ._numerics import safe_normalize
from ._typing import Mat3Like, Mat4Like, Scalar, Vec3Like, Vec4Like

__all__ = [
    "cross_matrix",
    "rotate",
    "rotation_from_quaternion",
    "rotation_from_rotvec",
    "rotvec_from_rotation",
]


def cross_matrix(a: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """`[a]×`, the matrix with `[a]× @ b = a × b`."""
    return _rows(a.dtype, (0, -a[2], a[1]), (a[2], 0, -a[0]), (-a[1], a[0], 0))


def _series_threshold(dtype, coefficient: float) -> float:
    """`t²` below which a series truncated before `coefficient·t⁶` is exact to rounding."""
    return float((jnp.finfo(dtype).eps / coefficient) ** (1 / 3))


def _sin_over_x(x2: Array) -> Array:
    """`sin(x)/x` as a smooth function of `x²` (Taylor branch near 0, double where)."""
    small = x2 < _series_threshold(x2.dtype, 1 / 5040)
    x = jnp.sqrt(jnp.where(small, 1, x2))
    return jnp.where(small, 1 - x2 / 6 + x2 * x2 / 120, jnp.sin(x) / x)


@jax.jit
def _rotate(axis: Float[Array, "3"], theta: Float[Array, ""]) -> Float[Array, "4 4"]:
    K = cross_matrix(safe_normalize(axis))
    I = jnp.eye(3, dtype=axis.dtype)  # noqa: E741
    return _homogeneous(I + jnp.sin(theta) * K + (1 - jnp.cos(theta)) * (K @ K))


def rotate(axis: Vec3Like, theta: Scalar) -> Float[Array, "4 4"]:
    """glRotate: rotation by `theta` (radians) about `axis` through the origin.

    `axis` (`[3]`) is normalised inside. The matrix is Rodrigues' formula
    `I + sin θ·K + (1 − cos θ)·K²` with `K = [a]×`, `a = axis/|axis|`, which expands to the
    glRotate matrix `c·I + s·[a]× + (1 − c)·a·aᵀ`. A concrete zero axis raises `ValueError`;
    a traced zero axis gives the identity (finite gradients).
    """
    dtype = _float_dtype(axis, theta)
    axis = _as(axis, dtype, (3,), "axis", "rotate")
    theta = _as(theta, dtype, (), "theta", "rotate")
    _require_nonzero(axis, "axis", "rotate")
    return _rotate(axis, theta)


@jax.jit
def _rotation_from_quaternion(q: Float[Array, "4"]) -> Float[Array, "4 4"]:
    n2 = q @ q
    ok = n2 > 0
    s = jnp.where(ok, 2 / jnp.where(ok, n2, 1), 0)  # 2/|q|²: normalises without a sqrt
    w, x, y, z = q
    return _homogeneous(
        _rows(
            q.dtype,
            (1 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)),
            (s * (x * y + w * z), 1 - s * (x * x + z * z), s * (y * z - w * x)),
            (s * (x * z - w * y), s * (y * z + w * x), 1 - s * (x * x + y * y)),
        )
    )


def rotation_from_quaternion(q: Vec4Like) -> Float[Array, "4 4"]:
    """Rotation matrix of the quaternion `q = (w, x, y, z)` (scalar first), normalised inside.

    `q` and `−q` give the same matrix. A concrete zero quaternion raises `ValueError`; a
    traced one gives the identity (finite gradients).
    """
    q = _as(q, _float_dtype(q), (4,), "q", "rotation_from_quaternion")
    _require_nonzero(q, "q", "rotation_from_quaternion")
    return _rotation_from_quaternion(q)


@jax.jit
def _rotation_from_rotvec(r: Float[Array, "3"]) -> Float[Array, "4 4"]:
    theta2 = r @ r
    a = _sin_over_x(theta2)  # sin θ / θ
    b = 0.5 * _sin_over_x(theta2 / 4) ** 2  # (1 − cos θ) / θ²
    K = cross_matrix(r)
    return _homogeneous(jnp.eye(3, dtype=r.dtype) + a * K + b * (K @ K))


def rotation_from_rotvec(r: Vec3Like) -> Float[Array, "4 4"]:
    """Rotation by the angle `|r|` about the axis `r/|r|` (the exponential map).

    `R = I + A·K + B·K²` with `K = [r]×`, `A = sin θ/θ`, `B = (1 − cos θ)/θ² =
    ½·(sin(θ/2)/(θ/2))²`, `θ = |r|`. Both coefficients are evaluated as smooth functions of
    `θ²` (a Taylor branch near 0 behind a double `where`), so values and gradients are finite
    and accurate at `r = 0`, at tiny angles and at `θ = π`.
    """
    return _rotation_from_rotvec(_as(r, _float_dtype(r), (3,), "r", "rotation_from_rotvec"))


def _quaternion_from_matrix(R: Float[Array, "3 3"]) -> Float[Array, "4"]:
    """An unnormalised quaternion `(w, x, y, z)` of `R` with `w ≥ 0` (Shepperd's method).

    For a rotation, `4·q·qᵀ` equals the symmetric matrix below; each of its columns is
    proportional to `q`. Shepperd's choice takes the column with the largest diagonal entry
    (that entry is ≥ 1), so the result is far from zero and every entry is a polynomial in
    `R`: no square root, no division, finite gradients everywhere.
    """
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    diag = jnp.stack([1 + tr, 1 + 2 * R[0, 0] - tr, 1 + 2 * R[1, 1] - tr, 1 + 2 * R[2, 2] - tr])
    wx, wy, wz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    xy, xz, yz = R[0, 1] + R[1, 0], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1]
    columns = _rows(
        R.dtype,
        (diag[0], wx, wy, wz),
        (wx, diag[1], xy, xz),
        (wy, xy, diag[2], yz),
        (wz, xz, yz, diag[3]),
    )
    q = columns[jnp.argmax(jax.lax.stop_gradient(diag))]
    return jnp.where(q[0] < 0, -q, q)


@jax.jit
def _rotvec_from_rotation(R: Float[Array, "3 3"]) -> Float[Array, "3"]:
    q = _quaternion_from_matrix(R)
    w, v = q[0], q[1:]
    s2 = v @ v
    small = s2 < _series_threshold(R.dtype, 1 / 7) * w * w  # t = |v|/w = tan(θ/2) is small
    w_safe = jnp.where(small, w, 1)
    t2 = jnp.where(small, s2 / (w_safe * w_safe), 0)
    s = jnp.sqrt(jnp.where(small, 1, s2))
    factor = jnp.where(
        small,
        2 / w_safe * (1 - t2 / 3 + t2 * t2 / 5),  # 2·atan(t)/(t·w)
        2 * jnp.arctan2(s, w) / s,
    )
    return factor * v


def rotvec_from_rotation(
    R: Mat3Like | Mat4Like,
) -> Float[Array, "3"]:
    """The rotation vector `θ·axis` of a rotation (`[3, 3]`, or the linear part of `[4, 4]`).

    Inverse of `rotation_from_rotvec` with `θ ∈ [0, π]`: quaternion by Shepperd's method,
    then `θ = 2·atan2(|v|, w)` and `r = θ·v/|v|`. The factor `2·atan2(s, w)/s` uses its
    Taylor series near the identity (double `where`), so the identity gives `r = 0` with
    finite gradients. At `θ = π` the sign of `r` is a branch choice (`r` and `−r` are the
    same rotation); values and gradients stay finite there.
    """
    R = _matrix(R, "R", "rotvec_from_rotation", ((3, 3), (4, 4)))
    return _rotvec_from_rotation(R[:3, :3])
