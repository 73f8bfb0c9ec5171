"""Projection and window matrices: perspective, frustum, ortho, the `x·e/(e − z)` form, viewport.

Part of `diffrast.transforms` (which re-exports every public name here; same conventions, see
its docstring): projections produce OpenGL clip coordinates, the camera looks down −z,
`ndc = clip[:3] / clip[3]` and the near plane lands on `z_ndc = −1`. Each public function
validates its arguments in Python, then calls a jitted core (`_name`); for traced values the
parameters are checked at run time (one `checks.check` per matrix: `eqx.error_if`, or NaN
inside `traced_checks("nan")`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._args import _as, _float_dtype, _rows, _validate, is_positive_int
from ._typing import Scalar

__all__ = ["perspective", "frustum", "ortho", "lecture_perspective", "viewport",
           "lecture_window"]


# --------------------------------------------------------------------------------------------
# Projections
# --------------------------------------------------------------------------------------------


def _scalars(fn: str, names: str, *values) -> list[Array]:
    dtype = _float_dtype(*values)
    return [_as(x, dtype, (), name, fn) for name, x in zip(names.split(), values)]


def _positive(name: str, x: Array) -> tuple:
    return (f"`{name}` must be > 0", lambda v: v <= 0, x)


def _depth_range(near: Array, far: Array) -> tuple:
    return ("`near` must be < `far`", lambda n, f: n >= f, near, far)


def _extent(left: Array, right: Array, bottom: Array, top: Array) -> tuple[tuple, tuple]:
    return (
        ("`left` must differ from `right`", lambda a, b: a == b, left, right),
        ("`bottom` must differ from `top`", lambda a, b: a == b, bottom, top),
    )


@jax.jit
def _perspective(fov_y, aspect, near, far) -> Float[Array, "4 4"]:
    f = 1 / jnp.tan(fov_y / 2)
    return _rows(
        fov_y.dtype,
        (f / aspect, 0, 0, 0),
        (0, f, 0, 0),
        (0, 0, (far + near) / (near - far), 2 * far * near / (near - far)),
        (0, 0, -1, 0),
    )


def perspective(
    fov_y: Scalar,
    aspect: Scalar,
    near: Scalar,
    far: Scalar,
) -> Float[Array, "4 4"]:
    """gluPerspective with `fov_y` in **radians**: with `f = 1/tan(fov_y/2)`,
    `[[f/aspect,0,0,0],[0,f,0,0],[0,0,(far+near)/(near−far),2·far·near/(near−far)],[0,0,−1,0]]`.

    Requires `0 < fov_y < π`, `aspect > 0`, `0 < near < far`.
    """
    args = _scalars("perspective", "fov_y aspect near far", fov_y, aspect, near, far)
    fov_y, aspect, near, far = args
    return _validate(
        _perspective(*args),
        "perspective",
        ("`fov_y` must be in (0, π) radians", lambda f: (f <= 0) | (f >= np.pi), fov_y),
        _positive("aspect", aspect),
        _positive("near", near),
        _positive("far", far),
        _depth_range(near, far),
    )


@jax.jit
def _frustum(l, r, b, t, n, f) -> Float[Array, "4 4"]:  # noqa: E741
    return _rows(
        l.dtype,
        (2 * n / (r - l), 0, (r + l) / (r - l), 0),
        (0, 2 * n / (t - b), (t + b) / (t - b), 0),
        (0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)),
        (0, 0, -1, 0),
    )


def frustum(
    left: Scalar,
    right: Scalar,
    bottom: Scalar,
    top: Scalar,
    near: Scalar,
    far: Scalar,
) -> Float[Array, "4 4"]:
    """glFrustum: the perspective volume with near-plane window `[left, right] × [bottom, top]`.

    `[[2n/(r−l),0,(r+l)/(r−l),0],[0,2n/(t−b),(t+b)/(t−b),0],[0,0,−(f+n)/(f−n),−2fn/(f−n)],
    [0,0,−1,0]]`. Requires `left ≠ right`, `bottom ≠ top`, `0 < near < far`.
    """
    names = "left right bottom top near far"
    args = _scalars("frustum", names, left, right, bottom, top, near, far)
    near, far = args[4:]
    return _validate(
        _frustum(*args),
        "frustum",
        *_extent(*args[:4]),
        _positive("near", near),
        _positive("far", far),
        _depth_range(near, far),
    )


@jax.jit
def _ortho(l, r, b, t, n, f) -> Float[Array, "4 4"]:  # noqa: E741
    return _rows(
        l.dtype,
        (2 / (r - l), 0, 0, -(r + l) / (r - l)),
        (0, 2 / (t - b), 0, -(t + b) / (t - b)),
        (0, 0, -2 / (f - n), -(f + n) / (f - n)),
        (0, 0, 0, 1),
    )


def ortho(
    left: Scalar,
    right: Scalar,
    bottom: Scalar,
    top: Scalar,
    near: Scalar,
    far: Scalar,
) -> Float[Array, "4 4"]:
    """glOrtho: `[[2/(r−l),0,0,−(r+l)/(r−l)],[0,2/(t−b),0,−(t+b)/(t−b)],
    [0,0,−2/(f−n),−(f+n)/(f−n)],[0,0,0,1]]` (`z = −near` → `z_ndc = −1`).

    `near` may be negative (as in glOrtho) but must be `< far`; `left ≠ right`, `bottom ≠ top`.
    """
    names = "left right bottom top near far"
    args = _scalars("ortho", names, left, right, bottom, top, near, far)
    return _validate(_ortho(*args), "ortho", *_extent(*args[:4]), _depth_range(*args[4:]))


@jax.jit
def _lecture_perspective(e) -> Float[Array, "4 4"]:
    return _rows(e.dtype, (e, 0, 0, 0), (0, e, 0, 0), (0, 0, 1, 0), (0, 0, -1, e))


def lecture_perspective(eye_distance: Scalar) -> Float[Array, "4 4"]:
    """`M_proj = [[e,0,0,0],[0,e,0,0],[0,0,1,0],[0,0,−1,e]]`, `e` = eye distance (screen at z = 0).

    The eye sits at `z = e` in front of the screen plane `z = 0`; after the divide by
    `w = e − z`, `x_p = x·e/(e − z)` and `y_p = y·e/(e − z)`. Requires `e > 0`.
    """
    (e,) = _scalars("lecture_perspective", "eye_distance", eye_distance)
    return _validate(
        _lecture_perspective(e), "lecture_perspective", _positive("eye_distance", e)
    )


# --------------------------------------------------------------------------------------------
# Window transforms
# --------------------------------------------------------------------------------------------


@jax.jit
def _viewport(x, y, w, h) -> Float[Array, "4 4"]:
    return _rows(
        x.dtype,
        (w / 2, 0, 0, x + w / 2),
        (0, h / 2, 0, y + h / 2),
        (0, 0, 0.5, 0.5),
        (0, 0, 0, 1),
    )


def viewport(
    x: Scalar,
    y: Scalar,
    width: Scalar,
    height: Scalar,
) -> Float[Array, "4 4"]:
    """glViewport(x, y, width, height) with glDepthRange(0, 1), as a 4x4 on NDC points.

    `x_w = x + (x_ndc + 1)·width/2`, `y_w = y + (y_ndc + 1)·height/2`, `z_w = (z_ndc + 1)/2`:
    NDC `(−1, −1)` is the bottom-left window corner, pixel `(i, j)` has its centre at
    `(x + i + 0.5, y + j + 0.5)`. Requires `width, height > 0`.
    """
    args = _scalars("viewport", "x y width height", x, y, width, height)
    return _validate(
        _viewport(*args), "viewport", _positive("width", args[2]), _positive("height", args[3])
    )


@functools.partial(jax.jit, static_argnums=(0, 1))
def _lecture_window(nx: int, ny: int, w, h) -> Float[Array, "3 3"]:
    return _rows(
        w.dtype,
        ((nx - 1) / w, 0, (nx - 1) / 2),
        (0, (ny - 1) / h, (ny - 1) / 2),
        (0, 0, 1),
    )


def lecture_window(
    nx: int, ny: int, w: Scalar, h: Scalar
) -> Float[Array, "3 3"]:
    """Window transform on `(x_p, y_p, 1)`: screen `W × H` (centred) → `Nx × Ny` pixels.

    Implements the formula `x_s = (x_p + W/2)·(Nx − 1)/W`,
    `y_s = (y_p + H/2)·(Ny − 1)/H`, i.e. the matrix
    `[[(Nx−1)/W, 0, (Nx−1)/2], [0, (Ny−1)/H, (Ny−1)/2], [0, 0, 1]]`, which maps
    `−W/2 … +W/2` onto `0 … Nx − 1` (pixel centres at integers, y up). (A matrix with `W/2`,
    `H/2` in the translation column would compute `x_p·(Nx−1)/W + W/2`, which is not this
    formula.)
    `nx`, `ny` are Python ints (static).
    """
    for name, value in (("nx", nx), ("ny", ny)):
        if not is_positive_int(value, numpy_ints=True):
            raise ValueError(f"lecture_window: `{name}` must be a positive int, got {value!r}")
    w, h = _scalars("lecture_window", "w h", w, h)
    return _validate(
        _lecture_window(int(nx), int(ny), w, h),
        "lecture_window",
        _positive("w", w),
        _positive("h", h),
    )
