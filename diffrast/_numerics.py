"""NaN-safe elementwise helpers shared by the pipeline (the double-where pattern).

Each helper returns finite values *and* finite gradients at its singular point, so the
renderer stays NaN-free for zero-area faces, a light on the surface, or `cos = 0` in a
specular power.
"""

import jax.numpy as jnp
from jaxtyping import Array, Float


def as_float(x, dtype=None) -> Array:
    """`x` as a floating JAX array; integers and Python numbers become the default float."""
    x = jnp.asarray(x, dtype=dtype)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


def safe_norm(v: Float[Array, "... 3"], axis: int = -1, keepdims: bool = False) -> Array:
    """Euclidean norm, exactly 0 with a zero (not NaN) gradient where `|v|² ≤ tiny`."""
    sq = jnp.sum(v * v, axis=axis, keepdims=keepdims)
    ok = sq > jnp.finfo(v.dtype).tiny
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1)), 0)


def safe_normalize(v: Float[Array, "... 3"], axis: int = -1) -> Array:
    """`v / |v|`, and the zero vector (with a finite gradient) where `|v| = 0`."""
    sq = jnp.sum(v * v, axis=axis, keepdims=True)
    ok = sq > jnp.finfo(v.dtype).tiny
    inv = jnp.where(ok, 1 / jnp.sqrt(jnp.where(ok, sq, 1)), 0)
    return v * inv


def safe_divide(num: Array, den: Array) -> Array:
    """`num / den`, and 0 where `den = 0` (finite gradient in both arguments)."""
    ok = den != 0
    return jnp.where(ok, num / jnp.where(ok, den, 1), 0)


def floored_reciprocal(den: Array) -> Array:
    """`1 / max(den, eps)` with `eps` the dtype's machine epsilon, as a select.

    For a denominator that is ≥ 0 by construction but may reach 0 (point-light attenuation at
    distance 0): the value stays finite (at most `1/eps`) and so does the gradient (0 below the
    floor, at most `1/eps²` above it), so `0 · att` terms are 0, never NaN.
    """
    floor = jnp.finfo(jnp.result_type(den)).eps
    return 1 / jnp.where(den > floor, den, floor)


def safe_pow(base: Array, exponent: Array) -> Array:
    """`max(base, 0) ** exponent` for `exponent > 0`; exactly 0 (finite gradients) at base ≤ 0.

    Written as `exp(exponent · log(base))` on the positive branch so the derivative with
    respect to the exponent (`base**e · log(base)`) is never `0 · (−inf)`.
    """
    pos = base > 0
    safe_base = jnp.where(pos, base, 1)
    return jnp.where(pos, jnp.exp(exponent * jnp.log(safe_base)), 0)


def ramp(x: Array, lo=0.0) -> Array:
    """`max(x, lo)` as a select.

    `jnp.maximum`'s derivative rule compares its operand with its own result; when XLA:CPU
    recomputes the operand in another fusion with different rounding, that comparison can
    fail and the derivative silently becomes 0 (or half). A select has no such comparison.
    """
    return jnp.where(x > lo, x, lo)


def clamp(x: Array, lo, hi) -> Array:
    """`clip(x, lo, hi)` as selects (see `ramp`)."""
    return jnp.where(x < lo, lo, jnp.where(x > hi, hi, x))
