"""4x4 homogeneous transforms: the lecture's transform chapter, viewing and projection.

Conventions (docs/DESIGN.md): right-handed, column vectors `p' = M @ p`, angles in radians,
θ > 0 rotates counter-clockwise when looking down the axis towards the origin (so
`rotate_z(θ)` turns x̂ towards ŷ). Projections produce OpenGL clip coordinates: the camera
looks down −z, `ndc = clip[:3] / clip[3]` and the near plane lands on `z_ndc = −1`.

Every function is pure `jax.numpy`, works under `jit`, `grad`, `jvp` and `vmap`, and returns
arrays in the floating dtype of its array inputs; integers and plain Python numbers become
the default float (float32, or float64 with `jax_enable_x64`). Arguments are validated at the
boundary: wrong shapes always raise `ValueError` naming the argument; value checks (zero
axis, bad near/far, ...) raise `ValueError` for concrete values. For traced values, only the
projection and window parameters are checked at run time (one `eqx.error_if` per matrix);
degenerate traced inputs elsewhere give finite (documented) results, never NaN.

Each public function validates and converts its arguments in Python, then calls a jitted core
(`_name`), so eager calls cost one dispatch and nested use under `jit` simply inlines it.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ._numerics import safe_normalize

__all__ = [
    "identity",
    "translate",
    "scale",
    "rotate_x",
    "rotate_y",
    "rotate_z",
    "rotate",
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
# Boundary helpers: dtype, shapes, concrete-value checks
# --------------------------------------------------------------------------------------------


def _float_dtype(*xs) -> jnp.dtype:
    """The common floating dtype of the array-typed inputs; the default float otherwise."""
    floats = [
        jax.dtypes.canonicalize_dtype(x.dtype)  # float64 → float32 unless x64 is enabled
        for x in xs
        if hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jnp.floating)
    ]
    return jnp.result_type(*floats) if floats else jnp.result_type(float)


def _as(x, dtype, shape: tuple[int, ...], name: str, fn: str) -> Array:
    """`x` as a `dtype` array of exactly `shape`, else a `ValueError` naming `fn(name)`."""
    x = jnp.asarray(x, dtype=dtype)
    if x.shape != shape:
        raise ValueError(f"{fn}: `{name}` must have shape {shape}, got {x.shape}")
    return x


def _matrix(M, name: str, fn: str, shapes=((4, 4),)) -> Array:
    """`M` as a floating array whose shape is one of `shapes`."""
    M = jnp.asarray(M)
    M = M.astype(_float_dtype(M))
    if M.shape not in shapes:
        allowed = " or ".join(str(s) for s in shapes)
        raise ValueError(f"{fn}: `{name}` must have shape {allowed}, got {M.shape}")
    return M


def _concrete(x) -> np.ndarray | None:
    """The value of `x` as numpy, or None when `x` is traced (under jit/grad/vmap)."""
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _validate(out: Array, fn: str, *checks: tuple) -> Array:
    """`out`, after the `checks`: `(message, pred, *args)` with `pred` true for bad args.

    `pred` is written for NumPy and jnp alike. Concrete args are tested in NumPy and the first
    failing check raises `ValueError("fn: message")`; if any arg is traced, all checks are
    combined into a single run-time `eqx.error_if` (one scalar test per call).
    """
    values = [[_concrete(a) for a in args] for _, _, *args in checks]
    if all(v is not None for vals in values for v in vals):
        for (message, pred, *_), vals in zip(checks, values):
            if np.any(pred(*vals)):
                raise ValueError(f"{fn}: {message}")
        return out
    bad = functools.reduce(jnp.logical_or, [pred(*args) for _, pred, *args in checks])
    messages = "; ".join(message for message, *_ in checks)
    return eqx.error_if(out, bad, f"{fn}: invalid arguments ({messages})")


def _require_nonzero(v: Array, name: str, fn: str) -> None:
    """Reject a concrete all-zero vector (a traced one is handled by the caller)."""
    value = _concrete(v)
    if value is not None and not np.any(value):
        raise ValueError(f"{fn}: `{name}` must be a non-zero vector, got {value.tolist()}")


def _homogeneous(linear: Array, translation: Array | None = None) -> Array:
    """The 4x4 matrix `[[linear, translation], [0, 0, 0, 1]]`."""
    M = jnp.eye(4, dtype=linear.dtype).at[:3, :3].set(linear)
    if translation is not None:
        M = M.at[:3, 3].set(translation)
    return M


def _rows(dtype, *rows) -> Array:
    """A matrix from rows of scalars (arrays or Python numbers), all cast to `dtype`."""
    return jnp.stack([jnp.stack([jnp.asarray(x, dtype) for x in row]) for row in rows])


def _cross_matrix(a: Float[Array, "3"]) -> Float[Array, "3 3"]:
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



# --------------------------------------------------------------------------------------------
# The lecture's basic matrices
# --------------------------------------------------------------------------------------------


def identity(dtype=jnp.float32) -> Float[Array, "4 4"]:
    """The 4x4 identity matrix in `dtype`."""
    return jnp.eye(4, dtype=dtype)


@jax.jit
def _translate(t: Float[Array, "3"]) -> Float[Array, "4 4"]:
    return _homogeneous(jnp.eye(3, dtype=t.dtype), t)


def translate(t: Float[ArrayLike, "3"]) -> Float[Array, "4 4"]:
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


def scale(s: Float[ArrayLike, "3"] | float) -> Float[Array, "4 4"]:
    """Scale about the origin `S(s) = diag(sx, sy, sz, 1)`; a scalar `s` scales uniformly."""
    return _scale(_scale_vector(s, _float_dtype(s), "s", "scale"))


@functools.partial(jax.jit, static_argnums=(1, 2))
def _plane_rotation(theta: Float[Array, ""], i: int, j: int) -> Float[Array, "4 4"]:
    """Rotation by `theta` in the (i, j) coordinate plane, turning axis i towards axis j."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    M = jnp.eye(4, dtype=theta.dtype)
    return M.at[i, i].set(c).at[i, j].set(-s).at[j, i].set(s).at[j, j].set(c)


def rotate_x(theta: Float[ArrayLike, ""]) -> Float[Array, "4 4"]:
    """The lecture's `R_x(θ)`: `[[1,0,0],[0,c,−s],[0,s,c]]` (turns ŷ towards ẑ)."""
    return _plane_rotation(_as(theta, _float_dtype(theta), (), "theta", "rotate_x"), 1, 2)


def rotate_y(theta: Float[ArrayLike, ""]) -> Float[Array, "4 4"]:
    """The lecture's `R_y(θ)`: `[[c,0,s],[0,1,0],[−s,0,c]]` (turns ẑ towards x̂)."""
    return _plane_rotation(_as(theta, _float_dtype(theta), (), "theta", "rotate_y"), 2, 0)


def rotate_z(theta: Float[ArrayLike, ""]) -> Float[Array, "4 4"]:
    """The lecture's `R_z(θ)`: `[[c,−s,0],[s,c,0],[0,0,1]]` (turns x̂ towards ŷ)."""
    return _plane_rotation(_as(theta, _float_dtype(theta), (), "theta", "rotate_z"), 0, 1)


@jax.jit
def _rotate(axis: Float[Array, "3"], theta: Float[Array, ""]) -> Float[Array, "4 4"]:
    K = _cross_matrix(safe_normalize(axis))
    I = jnp.eye(3, dtype=axis.dtype)  # noqa: E741
    return _homogeneous(I + jnp.sin(theta) * K + (1 - jnp.cos(theta)) * (K @ K))


def rotate(axis: Float[ArrayLike, "3"], theta: Float[ArrayLike, ""]) -> Float[Array, "4 4"]:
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


def rotation_from_quaternion(q: Float[ArrayLike, "4"]) -> Float[Array, "4 4"]:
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
    K = _cross_matrix(r)
    return _homogeneous(jnp.eye(3, dtype=r.dtype) + a * K + b * (K @ K))


def rotation_from_rotvec(r: Float[ArrayLike, "3"]) -> Float[Array, "4 4"]:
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
    R: Float[ArrayLike, "3 3"] | Float[ArrayLike, "4 4"],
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


# --------------------------------------------------------------------------------------------
# Composition, transformation about a point, inverses
# --------------------------------------------------------------------------------------------


def compose(*Ms: Float[ArrayLike, "4 4"]) -> Float[Array, "4 4"]:
    """`M1 @ M2 @ … @ Mk`: the rightmost matrix acts on points first (at least one matrix)."""
    if not Ms:
        raise ValueError("compose: needs at least one matrix")
    mats = [_matrix(M, f"Ms[{i}]", "compose") for i, M in enumerate(Ms)]
    return functools.reduce(jnp.matmul, mats)


def trs(
    translation: Float[ArrayLike, "3"],
    rotation: Float[ArrayLike, "4 4"] | Float[ArrayLike, "3 3"],
    scale: Float[ArrayLike, "3"] | float,
) -> Float[Array, "4 4"]:
    """`T(translation) · R · S(scale)`: scale first, then rotate, then translate (lecture's `M_t`).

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
    point: Float[ArrayLike, "3"], axis: Float[ArrayLike, "3"], theta: Float[ArrayLike, ""]
) -> Float[Array, "4 4"]:
    """Rotation about the line through `point` along `axis`: `T(p) · R(axis, θ) · T(−p)`."""
    dtype = _float_dtype(point, axis, theta)
    p = _as(point, dtype, (3,), "point", "rotate_about")
    axis = _as(axis, dtype, (3,), "axis", "rotate_about")
    theta = _as(theta, dtype, (), "theta", "rotate_about")
    _require_nonzero(axis, "axis", "rotate_about")
    return _about(p, _rotate(axis, theta))


def scale_about(
    point: Float[ArrayLike, "3"], s: Float[ArrayLike, "3"] | float
) -> Float[Array, "4 4"]:
    """Scale about `point` (which stays fixed): `T(p) · S(s) · T(−p)`."""
    dtype = _float_dtype(point, s)
    p = _as(point, dtype, (3,), "point", "scale_about")
    return _about(p, _scale(_scale_vector(s, dtype, "s", "scale_about")))


@jax.jit
def _invert_affine(M: Float[Array, "4 4"]) -> Float[Array, "4 4"]:
    A_inv = jnp.linalg.inv(M[:3, :3])
    return _homogeneous(A_inv, -A_inv @ M[:3, 3])


def invert_affine(M: Float[ArrayLike, "4 4"]) -> Float[Array, "4 4"]:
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


def normal_matrix(M: Float[ArrayLike, "4 4"] | Float[ArrayLike, "3 3"]) -> Float[Array, "3 3"]:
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
    M: Float[ArrayLike, "4 4"], p: Float[ArrayLike, "N 3"]
) -> Float[Array, "N 3"]:
    """Affine image of points (`w = 1`, no divide): `p @ A.T + t` for `M = [[A, t], ...]`.

    `p` is `[N, 3]` (any leading dimensions are kept).
    """
    M, p = _matrix_and_points(M, p, "p", "transform_points")
    return p @ M[:3, :3].T + M[:3, 3]


def transform_points_homogeneous(
    M: Float[ArrayLike, "4 4"], p: Float[ArrayLike, "N 3"]
) -> Float[Array, "N 4"]:
    """`M @ [p, 1]` for each point: `[N, 3]` → `[N, 4]` (e.g. clip coordinates)."""
    M, p = _matrix_and_points(M, p, "p", "transform_points_homogeneous")
    return p @ M[:, :3].T + M[:, 3]


def transform_vectors(
    M: Float[ArrayLike, "4 4"], v: Float[ArrayLike, "N 3"]
) -> Float[Array, "N 3"]:
    """Directions (`w = 0`, translation ignored): `v @ A.T`. For normals use `normal_matrix`."""
    M, v = _matrix_and_points(M, v, "v", "transform_vectors")
    return v @ M[:3, :3].T


def perspective_divide(clip: Float[ArrayLike, "N 4"]) -> Float[Array, "N 3"]:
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
    eye: Float[ArrayLike, "3"], target: Float[ArrayLike, "3"], up: Float[ArrayLike, "3"]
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
    eye: Float[ArrayLike, "3"], target: Float[ArrayLike, "3"], up: Float[ArrayLike, "3"]
) -> Float[Array, "4 4"]:
    """The lecture's viewing transform `M_view = R_view · T_view` with Cop = `eye`.

    `R_view` has rows `u, v, n` (see `look_at_basis`), `T_view = T(−eye)`: the eye maps to
    the origin and the target onto the −z axis. Identical to `gluLookAt(eye, target, up)`.
    """
    return _look_at(*_look_at_args(eye, target, up, "look_at"))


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
    fov_y: Float[ArrayLike, ""],
    aspect: Float[ArrayLike, ""],
    near: Float[ArrayLike, ""],
    far: Float[ArrayLike, ""],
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
    left: Float[ArrayLike, ""],
    right: Float[ArrayLike, ""],
    bottom: Float[ArrayLike, ""],
    top: Float[ArrayLike, ""],
    near: Float[ArrayLike, ""],
    far: Float[ArrayLike, ""],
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
    left: Float[ArrayLike, ""],
    right: Float[ArrayLike, ""],
    bottom: Float[ArrayLike, ""],
    top: Float[ArrayLike, ""],
    near: Float[ArrayLike, ""],
    far: Float[ArrayLike, ""],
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


def lecture_perspective(eye_distance: Float[ArrayLike, ""]) -> Float[Array, "4 4"]:
    """The lecture's `M_proj = [[e,0,0,0],[0,e,0,0],[0,0,1,0],[0,0,−1,e]]`, `e` = eye distance.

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
    x: Float[ArrayLike, ""],
    y: Float[ArrayLike, ""],
    width: Float[ArrayLike, ""],
    height: Float[ArrayLike, ""],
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
    nx: int, ny: int, w: Float[ArrayLike, ""], h: Float[ArrayLike, ""]
) -> Float[Array, "3 3"]:
    """The lecture's window transform on `(x_p, y_p, 1)`: screen `W × H` → `Nx × Ny` pixels.

    Implements the slide's **formula** `x_s = (x_p + W/2)·(Nx − 1)/W`,
    `y_s = (y_p + H/2)·(Ny − 1)/H`, i.e. the matrix
    `[[(Nx−1)/W, 0, (Nx−1)/2], [0, (Ny−1)/H, (Ny−1)/2], [0, 0, 1]]`, which maps
    `−W/2 … +W/2` onto `0 … Nx − 1` (pixel centres at integers, y up). The matrix printed on
    the slide has `W/2`, `H/2` in the translation column; that would compute
    `x_p·(Nx−1)/W + W/2` and does not reproduce the slide's own formula, so it is not used.
    `nx`, `ny` are Python ints (static).
    """
    for name, value in (("nx", nx), ("ny", ny)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"lecture_window: `{name}` must be a positive int, got {value!r}")
    w, h = _scalars("lecture_window", "w h", w, h)
    return _validate(
        _lecture_window(int(nx), int(ny), w, h),
        "lecture_window",
        _positive("w", w),
        _positive("h", h),
    )
