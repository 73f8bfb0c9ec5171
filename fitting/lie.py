"""SO(3) and SE(3) exponential and logarithm maps (4x4 homogeneous matrices, column vectors).

A twist `δ = (ω, v)` ∈ R⁶ has a rotation part `ω` (a rotation vector: axis·angle, radians)
and a translation part `v`. Its exponential is the rigid motion

    exp(δ) = [[R, V·v], [0, 1]],   R = exp([ω]×),   V = I + B·K + C·K²,   K = [ω]×,
    B = (1 − cos θ)/θ²,  C = (θ − sin θ)/θ³,  θ = |ω|,

which equals the matrix exponential of the 4x4 twist matrix `[[K, v], [0, 0]]`. `R` comes
from `diffrast.transforms.rotation_from_rotvec` (NaN-free at 0 and π); `B` and `C` are
evaluated as smooth functions of `θ²` with a Taylor branch near 0 behind a double `where`,
so values *and* gradients are finite and accurate at `δ = 0`, at tiny angles and at `θ = π`.
`log` is the inverse for rotation angles in [0, π] (at exactly π the sign of ω is a branch
choice). Every function follows the floating dtype of its input and works under
jit/vmap/grad/jvp.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from diffrast import transforms as tf

__all__ = ["hat", "so3_exp", "so3_log", "se3_exp", "se3_log", "rigid_inverse"]

# Below this θ² the series are used: with terms through θ¹⁰ their truncation error is
# ≲ 1e-16 relative, and above it the closed forms lose at most ~6·eps/θ² ≈ 3e-6 (float32).
_SERIES_THETA2 = 0.25


def _vector(x, n: int, name: str, fn: str) -> Array:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    if x.shape != (n,):
        raise ValueError(f"{fn}: `{name}` must have shape ({n},), got {x.shape}")
    return x


def hat(w: Float[ArrayLike, "3"]) -> Float[Array, "3 3"]:
    """The cross-product matrix `[w]×` (`[w]× @ b = w × b`), `[3] -> [3, 3]`."""
    return tf.cross_matrix(_vector(w, 3, "w", "hat"))


def _series_or(theta2: Array, coefficients: tuple[float, ...], closed_form) -> Array:
    """`Σ c_k θ^{2k}` for small `θ²`, else `closed_form(θ)` (double where: finite gradients)."""
    small = theta2 < _SERIES_THETA2
    series = jnp.zeros_like(theta2)
    for c in reversed(coefficients):
        series = series * theta2 + c
    theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
    return jnp.where(small, series, closed_form(theta))


def _b_coefficient(theta2: Array) -> Array:
    """`(1 − cos θ)/θ²` = 1/2 − θ²/24 + θ⁴/720 − …"""
    coeffs = (1 / 2, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800, -1 / 479001600)
    return _series_or(theta2, coeffs, lambda t: (1 - jnp.cos(t)) / (t * t))


def _c_coefficient(theta2: Array) -> Array:
    """`(θ − sin θ)/θ³` = 1/6 − θ²/120 + θ⁴/5040 − …"""
    coeffs = (1 / 6, -1 / 120, 1 / 5040, -1 / 362880, 1 / 39916800, -1 / 6227020800)
    return _series_or(theta2, coeffs, lambda t: (t - jnp.sin(t)) / (t * t * t))


def so3_exp(w: Float[ArrayLike, "3"]) -> Float[Array, "3 3"]:
    """Rotation matrix `exp([w]×)` of a rotation vector `w` (`[3] -> [3, 3]`)."""
    w = _vector(w, 3, "w", "so3_exp")
    return tf.rotation_from_rotvec(w)[:3, :3]


def so3_log(R: Float[ArrayLike, "3 3"]) -> Float[Array, "3"]:
    """Rotation vector (angle in [0, π]) of a rotation matrix (`[3, 3]` or `[4, 4]` -> `[3]`)."""
    return tf.rotvec_from_rotation(R)


def _left_jacobian(w: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """`V = I + B·K + C·K²` (the SO(3) left Jacobian), `[3] -> [3, 3]`."""
    K = hat(w)
    theta2 = w @ w
    eye = jnp.eye(3, dtype=w.dtype)
    return eye + _b_coefficient(theta2) * K + _c_coefficient(theta2) * (K @ K)


def se3_exp(delta: Float[ArrayLike, "6"]) -> Float[Array, "4 4"]:
    """Rigid motion `exp(δ)` of a twist `δ = (ω, v)` (`[6] -> [4, 4]`, see the module doc)."""
    delta = _vector(delta, 6, "delta", "se3_exp")
    w, v = delta[:3], delta[3:]
    R = so3_exp(w)
    t = _left_jacobian(w) @ v
    M = jnp.eye(4, dtype=delta.dtype)
    return M.at[:3, :3].set(R).at[:3, 3].set(t)


def se3_log(M: Float[ArrayLike, "4 4"]) -> Float[Array, "6"]:
    """The twist `δ = (ω, v)` with `se3_exp(δ) = M` for a rigid `M` (`[4, 4] -> [6]`).

    `ω = so3_log(R)` (angle in [0, π]) and `v = V(ω)⁻¹·t`; `V` is invertible for θ < 2π.
    """
    M = jnp.asarray(M)
    if M.shape != (4, 4):
        raise ValueError(f"se3_log: `M` must have shape (4, 4), got {M.shape}")
    w = so3_log(M[:3, :3])
    v = jnp.linalg.solve(_left_jacobian(w), M[:3, 3])
    return jnp.concatenate([w, v])


def rigid_inverse(M: Float[ArrayLike, "4 4"]) -> Float[Array, "4 4"]:
    """Inverse of a rigid motion `[[R, t], [0, 1]]`: `[[Rᵀ, −Rᵀ·t], [0, 1]]`."""
    M = jnp.asarray(M)
    if M.shape != (4, 4):
        raise ValueError(f"rigid_inverse: `M` must have shape (4, 4), got {M.shape}")
    Rt = M[:3, :3].T
    out = jnp.eye(4, dtype=M.dtype)
    return out.at[:3, :3].set(Rt).at[:3, 3].set(-Rt @ M[:3, 3])
