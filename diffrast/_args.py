"""Argument handling at the API boundary: dtypes, shapes, traced-or-concrete tests, value checks,
and small matrix builders (shared by transforms, rotations, mesh, shading and render)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from .checks import check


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


def is_traced(tree) -> bool:
    """Whether any leaf of `tree` is a JAX tracer (under jit/grad/vmap): values unknown."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def is_positive_int(value, *, numpy_ints: bool = False) -> bool:
    """`value` is an int ≥ 1 (not a bool); with `numpy_ints`, NumPy integers count too."""
    types = (int, np.integer) if numpy_ints else int
    return isinstance(value, types) and not isinstance(value, bool) and value >= 1


def _validate(out: Array, fn: str, *checks: tuple) -> Array:
    """`out`, after the `checks`: `(message, pred, *args)` with `pred` true for bad args.

    `pred` is written for NumPy and jnp alike. Concrete args are tested in NumPy and the first
    failing check raises `ValueError("fn: message")`; if any arg is traced, all checks are
    combined into a single run-time `checks.check` (one scalar test per call: `eqx.error_if`, or
    NaN outputs inside `traced_checks("nan")`).
    """
    values = [[_concrete(a) for a in args] for _, _, *args in checks]
    if all(v is not None for vals in values for v in vals):
        for (message, pred, *_), vals in zip(checks, values):
            if np.any(pred(*vals)):
                raise ValueError(f"{fn}: {message}")
        return out
    bad = functools.reduce(jnp.logical_or, [pred(*args) for _, pred, *args in checks])
    messages = "; ".join(message for message, *_ in checks)
    return check(out, bad, f"{fn}: invalid arguments ({messages})")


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
