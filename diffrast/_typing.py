"""Annotations for inputs that are converted to float arrays (`_numerics.as_float`).

Such a parameter takes a JAX or NumPy array of any real dtype, a Python or NumPy scalar, or
(nested) sequences of scalars, such as `(0.0, 1.0, 0.0)`. jaxtyping checks them during the
tests (`--jaxtyping-packages` in pyproject.toml); a sequence's length is not checked.
"""

from __future__ import annotations

from collections.abc import Sequence

from jaxtyping import ArrayLike, Real

Scalar = Real[ArrayLike, ""]
"""A real number: `int`, `float`, a NumPy scalar or a 0-d array (also traced)."""

ArrayOrSequence = ArrayLike | Sequence
"""Any shape: an array, a scalar or a (nested) sequence of scalars."""

Vec3Like = Real[ArrayLike, "3"] | Sequence[Scalar]
Vec4Like = Real[ArrayLike, "4"] | Sequence[Scalar]
Mat3Like = Real[ArrayLike, "3 3"] | Sequence[Sequence[Scalar]]
Mat4Like = Real[ArrayLike, "4 4"] | Sequence[Sequence[Scalar]]
Points3Like = Real[ArrayLike, "N 3"] | Sequence[Sequence[Scalar]]
Points4Like = Real[ArrayLike, "N 4"] | Sequence[Sequence[Scalar]]
