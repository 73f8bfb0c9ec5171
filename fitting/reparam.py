"""Smooth reparameterisations: unconstrained offsets `u` (what the solvers see) ↔ user values.

Every reparameterisation is built as `Kind(base, name=label, **options)` from the initial user
value, which it stores as `base` (an array leaf), and maps
an unconstrained offset `u` (flat, `[size]`) to a user value, with `u = 0` giving `base`:

| class           | user value                           | constraint kept       | `size`   |
|-----------------|--------------------------------------|-----------------------|----------|
| `Additive`      | `base + u`                           | none                  | base.size|
| `LogScale`      | `base · exp(u)`                      | `> 0`                 | base.size|
| `Logit`         | `sigmoid(logit(base) + u)`           | `∈ (0, 1)`            | base.size|
| `Rigid`         | `P0 · exp(δ) · S` (4x4, δ ∈ R⁶)      | on SE(3), scale kept  | 6 (or 3) |
| `UnitDirection` | `exp([a·e₁ + b·e₂]×)·base`, u=(a, b) | unit length           | 2        |

`Rigid` is the right perturbation `M = P0 · exp(δ) · S` of a T·R·S matrix `M0 = P0 · S` (δ
expressed in the object's own frame; see `fitting.lie`); `mode="rotation"` or
`"translation"` frees only half of δ; a stack `[K 4 4]` (a multi-part scene's model) is K
such poses (`6K` parameters).
`UnitDirection` rotates the initial direction about axes `e₁, e₂ ⊥ base`, so its two
parameters are exactly the two degrees of freedom of a direction (no gauge freedom).
`inverse(value)` returns the `u` that reproduces `value` (the round trip). `deviation(value)`
(`Rigid` only; the others use `inverse`) measures `value` against `base` in the coordinates
a `fitting.Prior` is given in.

Start values on a bound. `u = 0` reproduces the initial value exactly, so a value the map
cannot reach is refused rather than moved: `LogScale` needs values `> 0` and `Logit` values
strictly inside (0, 1); a coefficient of exactly 0 (say `ks = 0` of a Lambertian set-up)
raises a `ValueError` naming the parameter and saying what to do (start it at a small
positive value such as 0.01, or keep it fixed). For arrays where values at 0 or 1 are normal
(texels, vertex colours) `Logit(..., clip=True)` (`fitting.Free(..., ft.Logit, clip=True)`)
starts those entries at `MARGIN` / `1 − MARGIN` instead, with a `StartValueWarning` saying
how many moved.
`user_vector(value)` is the flat vector reported to users (with `labels`): the value itself,
except for `Rigid`, which reports `(translation[3], rotation_vector_deg[3])`.
"""

from __future__ import annotations

import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from . import lie
from ._warnings import StartValueWarning

__all__ = ["Additive", "LogScale", "Logit", "Rigid", "UnitDirection", "RIGID_MODES", "MARGIN",
           "StartValueWarning"]

RIGID_MODES = ("full", "rotation", "translation")
MARGIN = 1e-3


def _shown(x) -> str:
    flat = [float(v) for v in jnp.ravel(x)[:6]]
    text = ", ".join(f"{v:g}" for v in flat)
    return text if x.size == 1 else f"[{text}{', ...' if x.size > 6 else ''}]"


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


def _labels(parts) -> tuple[str, ...]:
    return tuple(lab for name, shape in parts for lab in _flat_labels(name, shape))


class _Elementwise(eqx.Module):
    """Shared pieces of the element-wise reparameterisations (`base` any shape)."""

    base: Array

    @property
    def size(self) -> int:
        """Number of unconstrained parameters (static)."""
        return int(self.base.size)

    def parts(self, name: str) -> tuple[tuple[str, tuple[int, ...]], ...]:
        """`((label, shape), ...)`: how `user_vector` splits into named values."""
        return ((name, tuple(self.base.shape)),)

    def labels(self, name: str) -> tuple[str, ...]:
        """One label per entry of `user_vector`, e.g. `lights[1].position[0]`."""
        return _labels(self.parts(name))

    def user_vector(self, value: Array) -> Array:
        """The value as a flat `[size]` vector in user units."""
        return jnp.ravel(value)


class Additive(_Elementwise):
    """`value = base + u` (positions, eye/target): no constraint."""

    def __init__(self, base, *, name: str = "value"):
        del name  # any value is allowed
        self.base = _as_float(base)

    def __call__(self, u: Float[ArrayLike, " n"]) -> Array:
        return self.base + u.reshape(self.base.shape)

    def inverse(self, value) -> Float[Array, " n"]:
        return jnp.ravel(_as_float(value) - self.base)


class LogScale(_Elementwise):
    """`value = base · exp(u)` for positive quantities (intensity, shininess)."""

    def __init__(self, base, *, name: str = "value"):
        base = _as_float(base)
        if not isinstance(base, jax.core.Tracer) and bool(jnp.any(base <= 0)):
            raise ValueError(f"{name}: a log-scale parameter needs an initial value > 0 (it "
                             f"keeps the sign and never reaches 0); got {_shown(base)}: start "
                             f"it at a small positive value (e.g. 0.01) or keep it fixed")
        self.base = base

    def __call__(self, u: Float[ArrayLike, " n"]) -> Array:
        return self.base * jnp.exp(u.reshape(self.base.shape))

    def inverse(self, value) -> Float[Array, " n"]:
        return jnp.ravel(jnp.log(_as_float(value) / self.base))


class Logit(_Elementwise):
    """`value = sigmoid(logit(base) + u)` for values in (0, 1) (ka, kd, ks, colours, texels).

    `base` must lie in [0, 1], and strictly inside (0, 1) unless `clip=True`: a logit cannot
    start at 0 or 1, and moving the start silently would fit from a value the user did not
    give (a `ValueError` names the parameter and what to do). With `clip=True` (texels and
    vertex colours, where 0 and 1 are ordinary values) entries outside
    `[MARGIN, 1 − MARGIN]` (1e-3) start at that margin, with a `StartValueWarning`.
    `base_logit` is stored so the map is exact at `u = 0`.
    """

    base_logit: Array

    def __init__(self, base, *, name: str = "value", clip: bool = False):
        base = _as_float(base)
        if not isinstance(base, jax.core.Tracer):
            lo, hi = float(jnp.min(base)), float(jnp.max(base))
            if not (lo >= 0 and hi <= 1):
                raise ValueError(f"{name}: initial value(s) in [{lo:g}, {hi:g}] lie outside "
                                 f"[0, 1]; a fitted {name} is kept in (0, 1)")
            if clip:
                moved = int(jnp.sum((base < MARGIN) | (base > 1 - MARGIN)))
                if moved:
                    warnings.warn(f"{name}: {moved} of {base.size} initial value(s) at (or "
                                  f"within {MARGIN:g} of) 0 or 1 start at {MARGIN:g} / "
                                  f"{1 - MARGIN:g} (a logit parameter stays inside (0, 1))",
                                  StartValueWarning, stacklevel=2)
            elif lo <= 0 or hi >= 1:
                bound = 0 if lo <= 0 else 1
                raise ValueError(
                    f"{name}: initial value {_shown(base)} is on the bound {bound} of (0, 1), "
                    f"where a logit parameter cannot start (it would start at "
                    f"{MARGIN if bound == 0 else 1 - MARGIN:g} and could never return to "
                    f"{bound}); start it inside, e.g. {0.01 if bound == 0 else 0.99:g}, or "
                    f"keep it fixed")
        if clip or isinstance(base, jax.core.Tracer):
            base = jnp.clip(base, MARGIN, 1 - MARGIN)
        self.base = base
        self.base_logit = jnp.log(base) - jnp.log1p(-base)

    def __call__(self, u: Float[ArrayLike, " n"]) -> Array:
        return jax.nn.sigmoid(self.base_logit + u.reshape(self.base.shape))

    def inverse(self, value) -> Float[Array, " n"]:
        value = _as_float(value)
        return jnp.ravel(jnp.log(value) - jnp.log1p(-value) - self.base_logit)


@jax.jit
def _split_scale(M):
    """`(base, scale, nonzero)`: `M`'s rotation block divided by its column norms `scale`
    (the first negated for a reflection, so that `base` is a rotation), and whether no
    column is zero. One compiled program (not one per operation) when called eagerly."""
    A = M[..., :3, :3]
    scale = jnp.linalg.norm(A, axis=-2)
    nonzero = jnp.all(scale > 0)
    sign = jnp.where(jnp.linalg.det(A) < 0, -1.0, 1.0)
    scale = scale.at[..., 0].multiply(sign)
    return M.at[..., :3, :3].set(A / scale[..., None, :]), scale, nonzero


@eqx.filter_jit
def _apply_compiled(rigid, u):
    return rigid._apply(u)


class Rigid(eqx.Module):
    """`value = P0 · exp(δ) · S`: a 4x4 model (or camera) matrix `M0 = P0 · S` whose rigid
    part `P0` (rotation and translation) is updated on SE(3) by a right perturbation (δ in
    the object's own, unscaled frame, see `fitting.lie`), its scale `S = diag(scale)` kept.

    `mode="full"` frees the whole twist `δ = (ω, v)` (6 parameters); `"rotation"` only `ω`
    (rotation about the object's origin), `"translation"` only `v` (3 parameters each).
    `scale` are the column norms of `M0`'s linear part (the first negated when its
    determinant is negative): exact for a T·R·S matrix, and `S = I` for a rigid one.

    A stack of matrices `[K 4 4]` (the model of a multi-part scene, `diffrast.parts`) is
    `K` independent poses: `u` is their twists one after another (`6K` or `3K` values),
    labelled `name[k].translation`, `name[k].rotation_vector_deg`.
    """

    base: Float[Array, "4 4"] | Float[Array, "K 4 4"]
    scale: Float[Array, "3"] | Float[Array, "K 3"]
    mode: str = eqx.field(static=True)

    def __init__(self, base, mode: str = "full", *, name: str = "pose"):
        if mode not in RIGID_MODES:
            raise ValueError(f"Rigid(mode=...) must be one of {RIGID_MODES}; got {mode!r}")
        M = _as_float(base)
        if M.shape[-2:] != (4, 4) or M.ndim not in (2, 3):
            raise ValueError(f"{name}: a rigid parameter needs a 4x4 matrix (or a stack "
                             f"[K, 4, 4] of them); got shape {M.shape}")
        self.base, self.scale, nonzero = _split_scale(M)
        if not isinstance(nonzero, jax.core.Tracer) and not bool(nonzero):
            raise ValueError(f"{name}: the matrix has a zero column (scale 0); it cannot be "
                             f"fitted on SE(3)")
        self.mode = mode

    @property
    def count(self) -> int | None:
        """`K` for a stack of matrices, None for one."""
        return self.base.shape[0] if self.base.ndim == 3 else None

    @property
    def size(self) -> int:
        return (6 if self.mode == "full" else 3) * (self.count or 1)

    def _each(self, fn, *args):
        """`fn(base, scale, *args)` on the one matrix, or mapped over the stack."""
        if self.count is None:
            return fn(self.base, self.scale, *args)
        return jax.vmap(fn)(self.base, self.scale, *args)

    def _twist(self, u: Float[ArrayLike, " k"]) -> Float[ArrayLike, "6"]:
        z = jnp.zeros((3,), u.dtype)
        if self.mode == "rotation":
            return jnp.concatenate([u, z])
        if self.mode == "translation":
            return jnp.concatenate([z, u])
        return u

    def __call__(self, u: Float[ArrayLike, " n"]) -> Float[Array, "4 4"] | Float[Array, "K 4 4"]:
        u = jnp.asarray(u)
        if isinstance(u, jax.core.Tracer):
            return self._apply(u)
        # Called eagerly (a fitted scene, a report): one compiled program, shared by every
        # `Rigid` of this shape and mode, not one small program per operation.
        return _apply_compiled(self, u)

    def _apply(self, u):
        def one(base, scale, u):
            P = base @ lie.se3_exp(self._twist(u.astype(base.dtype)))
            return P.at[:3, :3].multiply(scale[None, :])

        return self._each(one, u if self.count is None else u.reshape(self.count, -1))

    def _rigid(self, value) -> Float[Array, "4 4"] | Float[Array, "K 4 4"]:
        value = _as_float(value)
        return value.at[..., :3, :3].divide(self.scale[..., None, :])

    def inverse(self, value) -> Float[Array, " n"]:
        def one(base, _, rigid):
            delta = lie.se3_log(lie.rigid_inverse(base) @ rigid)
            if self.mode == "rotation":
                return delta[:3]
            if self.mode == "translation":
                return delta[3:]
            return delta

        return jnp.ravel(self._each(one, self._rigid(value)))

    def deviation(self, value) -> Float[Array, " n"]:
        """`(ω, t)` of `P0⁻¹ · rigid(value)`: the rotation vector (radians) and translation
        (scene units, in the base's object frame) of `value` relative to the base, in `u`'s
        order and mode (ω only for `"rotation"`, t only for `"translation"`). What a
        `fitting.Prior` on a pose measures: unlike the twist's `v`, `t` is the displacement
        of the object's origin, decoupled from the rotation."""
        def one(base, _, rigid):
            D = lie.rigid_inverse(base) @ rigid
            w, t = lie.so3_log(D[:3, :3]), D[:3, 3]
            return {"full": jnp.concatenate([w, t]), "rotation": w, "translation": t}[self.mode]

        return jnp.ravel(self._each(one, self._rigid(value)))

    def parts(self, name: str) -> tuple[tuple[str, tuple[int, ...]], ...]:
        if self.count is None:
            return ((f"{name}.translation", (3,)), (f"{name}.rotation_vector_deg", (3,)))
        return tuple(part for k in range(self.count)
                     for part in ((f"{name}[{k}].translation", (3,)),
                                  (f"{name}[{k}].rotation_vector_deg", (3,))))

    def labels(self, name: str) -> tuple[str, ...]:
        return _labels(self.parts(name))

    def user_vector(self, value) -> Float[Array, " m"]:
        """`(translation, rotation vector in degrees)` of the rigid part of `value` (of
        each matrix in turn for a stack)."""
        def one(_, __, rigid, value):
            return jnp.concatenate([value[:3, 3], jnp.rad2deg(lie.so3_log(rigid[:3, :3]))])

        return jnp.ravel(self._each(one, self._rigid(value), _as_float(value)))

    def twist_names(self, name: str) -> list[str]:
        """One name per entry of `u`: `name.rotation` / `name.translation` (with `[k]` for a
        stack), the halves of each twist `(ω, v)`."""
        halves = {"full": ("rotation", "translation"), "rotation": ("rotation",),
                  "translation": ("translation",)}[self.mode]
        heads = [name] if self.count is None else [f"{name}[{k}]" for k in range(self.count)]
        return [f"{head}.{h}" for head in heads for h in halves for _ in range(3)]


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

    def parts(self, name: str) -> tuple[tuple[str, tuple[int, ...]], ...]:
        return ((name, (3,)),)

    def labels(self, name: str) -> tuple[str, ...]:
        return _labels(self.parts(name))

    def user_vector(self, value: Array) -> Array:
        return value
