"""Smooth reparameterisations: unconstrained offsets `u` (what the solvers see) ↔ user values.

Every reparameterisation stores the *initial* user value as `base` (an array leaf) and maps
an unconstrained offset `u` (flat, `[size]`) to a user value, with `u = 0` giving `base`:

| class           | user value                           | constraint kept       | `size`   |
|-----------------|--------------------------------------|-----------------------|----------|
| `Additive`      | `base + u`                           | none                  | base.size|
| `LogScale`      | `base · exp(u)`                      | `> 0`                 | base.size|
| `Logit`         | `sigmoid(logit(base) + u)`           | `∈ (0, 1)`            | base.size|
| `Rigid`         | `base · exp(δ)` (4x4, δ ∈ R⁶ twist)  | on SE(3)              | 6 (or 3) |
| `UnitDirection` | `exp([a·e₁ + b·e₂]×)·base`, u=(a, b) | unit length           | 2        |

`Rigid` is the right perturbation `M = M0 · exp(δ)` (δ expressed in the object's own frame;
see `fitting.lie`); `mode="rotation"` or `"translation"` frees only half of δ.
`UnitDirection` rotates the initial direction about axes `e₁, e₂ ⊥ base`, so its two
parameters are exactly the two degrees of freedom of a direction (no gauge freedom).
`inverse(value)` returns the `u` that reproduces `value` (the round trip).
`user_vector(value)` is the flat vector reported to users (with `labels`): the value itself,
except for `Rigid`, which reports `(translation[3], rotation_vector_deg[3])`.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import lie

__all__ = ["Additive", "LogScale", "Logit", "Rigid", "UnitDirection", "RIGID_MODES"]

RIGID_MODES = ("full", "rotation", "translation")


def _as_float(x) -> Array:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


def _flat_labels(name: str, shape: tuple[int, ...]) -> tuple[str, ...]:
    if shape == ():
        return (name,)
    if len(shape) == 1:
        return tuple(f"{name}[{i}]" for i in range(shape[0]))
    rows, cols = shape[0], math.prod(shape[1:])
    return tuple(f"{name}[{i}][{j}]" for i in range(rows) for j in range(cols))


class _Elementwise(eqx.Module):
    """Shared pieces of the element-wise reparameterisations (`base` any shape)."""

    base: Array

    @property
    def size(self) -> int:
        """Number of unconstrained parameters (static)."""
        return int(self.base.size)

    def labels(self, name: str) -> tuple[str, ...]:
        """One label per entry of `user_vector`, e.g. `light[1].position[0]`."""
        return _flat_labels(name, self.base.shape)

    def user_vector(self, value: Array) -> Array:
        """The value as a flat `[size]` vector in user units."""
        return jnp.ravel(value)


class Additive(_Elementwise):
    """`value = base + u` (positions, eye/target): no constraint."""

    def __init__(self, base):
        self.base = _as_float(base)

    def __call__(self, u: Float[Array, " n"]) -> Array:
        return self.base + u.reshape(self.base.shape)

    def inverse(self, value) -> Float[Array, " n"]:
        return jnp.ravel(_as_float(value) - self.base)


class LogScale(_Elementwise):
    """`value = base · exp(u)` for positive quantities (intensity, shininess)."""

    def __init__(self, base, *, name: str = "value"):
        base = _as_float(base)
        if not isinstance(base, jax.core.Tracer) and bool(jnp.any(base <= 0)):
            raise ValueError(f"{name}: a log-scale parameter needs an initial value > 0; got "
                             f"{jnp.ravel(base).tolist()}")
        self.base = base

    def __call__(self, u: Float[Array, " n"]) -> Array:
        return self.base * jnp.exp(u.reshape(self.base.shape))

    def inverse(self, value) -> Float[Array, " n"]:
        return jnp.ravel(jnp.log(_as_float(value) / self.base))


class Logit(_Elementwise):
    """`value = sigmoid(logit(base) + u)` for values in (0, 1) (ka, kd, ks, colours).

    `base` must lie in (0, 1); `base_logit` is stored so the map is exact at `u = 0`.
    """

    base_logit: Array

    def __init__(self, base, *, name: str = "value"):
        base = _as_float(base)
        if not isinstance(base, jax.core.Tracer) and bool(jnp.any((base <= 0) | (base >= 1))):
            raise ValueError(f"{name}: a logit parameter needs an initial value strictly inside "
                             f"(0, 1); got values in [{float(jnp.min(base))}, "
                             f"{float(jnp.max(base))}]")
        self.base = base
        self.base_logit = jnp.log(base) - jnp.log1p(-base)

    def __call__(self, u: Float[Array, " n"]) -> Array:
        return jax.nn.sigmoid(self.base_logit + u.reshape(self.base.shape))

    def inverse(self, value) -> Float[Array, " n"]:
        value = _as_float(value)
        return jnp.ravel(jnp.log(value) - jnp.log1p(-value) - self.base_logit)


class Rigid(eqx.Module):
    """`value = base · exp(δ)`: a rigid 4x4 pose updated on SE(3) (right perturbation).

    `mode="full"` frees the whole twist `δ = (ω, v)` (6 parameters); `"rotation"` only `ω`
    (rotation about the object's origin), `"translation"` only `v` (3 parameters each).
    """

    base: Float[Array, "4 4"]
    mode: str = eqx.field(static=True)

    def __init__(self, base, mode: str = "full"):
        if mode not in RIGID_MODES:
            raise ValueError(f"Rigid(mode=...) must be one of {RIGID_MODES}; got {mode!r}")
        base = _as_float(base)
        if base.shape != (4, 4):
            raise ValueError(f"Rigid(base=...) must be a 4x4 matrix; got shape {base.shape}")
        self.base = base
        self.mode = mode

    @property
    def size(self) -> int:
        return 6 if self.mode == "full" else 3

    def _twist(self, u: Array) -> Array:
        z = jnp.zeros((3,), u.dtype)
        if self.mode == "rotation":
            return jnp.concatenate([u, z])
        if self.mode == "translation":
            return jnp.concatenate([z, u])
        return u

    def __call__(self, u: Float[Array, " n"]) -> Float[Array, "4 4"]:
        return self.base @ lie.se3_exp(self._twist(u.astype(self.base.dtype)))

    def inverse(self, value) -> Float[Array, " n"]:
        delta = lie.se3_log(lie.rigid_inverse(self.base) @ _as_float(value))
        if self.mode == "rotation":
            return delta[:3]
        if self.mode == "translation":
            return delta[3:]
        return delta

    def labels(self, name: str) -> tuple[str, ...]:
        return (_flat_labels(f"{name}.translation", (3,))
                + _flat_labels(f"{name}.rotation_vector_deg", (3,)))

    def user_vector(self, value: Float[Array, "4 4"]) -> Float[Array, "6"]:
        """`(translation, rotation vector in degrees)` of the pose `value`."""
        return jnp.concatenate([value[:3, 3], jnp.rad2deg(lie.so3_log(value[:3, :3]))])


def _tangent_basis(d: Float[Array, "3"]) -> tuple[Array, Array]:
    """Two unit vectors `e₁, e₂` with `(e₁, e₂, d)` orthonormal, `d` unit."""
    helper = jnp.eye(3, dtype=d.dtype)[jnp.argmin(jnp.abs(d))]
    e1 = jnp.cross(d, helper)
    e1 = e1 / jnp.linalg.norm(e1)
    return e1, jnp.cross(d, e1)


class UnitDirection(eqx.Module):
    """A unit direction, rotated from its initial value by `exp([a·e₁ + b·e₂]×)`."""

    base: Float[Array, "3"]
    e1: Float[Array, "3"]
    e2: Float[Array, "3"]

    def __init__(self, base, *, name: str = "direction"):
        base = _as_float(base)
        if base.shape != (3,):
            raise ValueError(f"{name}: a direction must have shape (3,); got {base.shape}")
        norm = jnp.linalg.norm(base)
        if not isinstance(norm, jax.core.Tracer) and not float(norm) > 0:
            raise ValueError(f"{name}: a direction must be non-zero; got {base.tolist()}")
        self.base = base / norm
        self.e1, self.e2 = _tangent_basis(jax.lax.stop_gradient(self.base))

    @property
    def size(self) -> int:
        return 2

    def __call__(self, u: Float[Array, "2"]) -> Float[Array, "3"]:
        w = u[0] * self.e1 + u[1] * self.e2
        return lie.so3_exp(w) @ self.base

    def inverse(self, value) -> Float[Array, "2"]:
        d = _as_float(value)
        d = d / jnp.linalg.norm(d)
        axis = jnp.cross(self.base, d)
        s = jnp.linalg.norm(axis)
        angle = jnp.arctan2(s, self.base @ d)
        w = jnp.where(s > 0, axis * (angle / jnp.where(s > 0, s, 1)), 0)
        return jnp.stack([w @ self.e1, w @ self.e2])

    def labels(self, name: str) -> tuple[str, ...]:
        return _flat_labels(name, (3,))

    def user_vector(self, value: Array) -> Array:
        return value
