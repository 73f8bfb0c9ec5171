"""A functional OpenGL-style modelview matrix stack (glPushMatrix / glPopMatrix).

`MatrixStack` is an immutable equinox Module: every method returns a new stack and leaves
the old one unchanged, so it can be passed through `jit`/`grad`/`vmap` like any pytree (its
depth is part of the pytree structure, i.e. static). As in OpenGL, the modifiers
post-multiply the top matrix, `top ← top @ M`: the transform issued *last* acts on the
vertices *first*. The bicycle example reads

    stack = MatrixStack.create().translate(d)          # Td
    wheel = stack.push().translate(c).rotate(z, a).translate(-c).top   # Td·T(c)·R·T(−c)
    frame = stack.top                                  # Td

Angles are in radians (unlike glRotate's degrees), per the package's conventions.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import transforms
from ._args import _float_dtype
from ._typing import ArrayOrSequence, Mat4Like, Scalar, Vec3Like

__all__ = ["MatrixStack"]


class MatrixStack(eqx.Module):
    """An immutable stack of `[4, 4]` matrices; `matrices[-1]` is the current matrix."""

    matrices: tuple[Float[Array, "4 4"], ...]

    def __check_init__(self):
        if not isinstance(self.matrices, tuple) or not self.matrices:
            raise ValueError("MatrixStack: `matrices` must be a non-empty tuple of 4x4 arrays")
        for i, M in enumerate(self.matrices):
            if getattr(M, "shape", None) != (4, 4):
                shape = getattr(M, "shape", type(M).__name__)
                raise ValueError(
                    f"MatrixStack: `matrices[{i}]` must have shape (4, 4), got {shape}"
                )

    @classmethod
    def create(cls, dtype=jnp.float32) -> MatrixStack:
        """A stack holding only the identity (the state after glLoadIdentity)."""
        return cls((transforms.identity(dtype),))

    @property
    def top(self) -> Float[Array, "4 4"]:
        """The current matrix (the one glVertex would use)."""
        return self.matrices[-1]

    @property
    def depth(self) -> int:
        """The number of matrices on the stack (1 after `create`)."""
        return len(self.matrices)

    def push(self) -> MatrixStack:
        """glPushMatrix: duplicate the top matrix."""
        return MatrixStack(self.matrices + (self.top,))

    def pop(self) -> MatrixStack:
        """glPopMatrix: drop the top matrix, exposing the one saved by the matching `push`."""
        if len(self.matrices) == 1:
            raise IndexError(
                "MatrixStack.pop: cannot pop the last matrix (stack underflow: every pop "
                "needs a matching push)"
            )
        return MatrixStack(self.matrices[:-1])

    def _cast(self, x: ArrayOrSequence) -> Array:
        """`x` in the stack's dtype, promoted only by a wider floating array input."""
        return jnp.asarray(x, dtype=_float_dtype(self.top, x))

    def _matrix(self, M: ArrayOrSequence, method: str) -> Array:
        M = self._cast(M)
        if M.shape != (4, 4):
            raise ValueError(f"MatrixStack.{method}: `M` must have shape (4, 4), got {M.shape}")
        return M

    def load(self, M: Mat4Like) -> MatrixStack:
        """glLoadMatrix: replace the top matrix by `M`."""
        return MatrixStack(self.matrices[:-1] + (self._matrix(M, "load"),))

    def load_identity(self) -> MatrixStack:
        """glLoadIdentity: replace the top matrix by the identity."""
        return self.load(transforms.identity(self.top.dtype))

    def mult(self, M: Mat4Like) -> MatrixStack:
        """glMultMatrix: `top ← top @ M` (M acts on vertices before the current top)."""
        return self.load(self.top @ self._matrix(M, "mult"))

    def translate(self, t: Vec3Like) -> MatrixStack:
        """glTranslate: `top ← top @ T(t)`."""
        return self.mult(transforms.translate(self._cast(t)))

    def rotate(self, axis: Vec3Like, theta: Scalar) -> MatrixStack:
        """glRotate with `theta` in radians: `top ← top @ R(axis, θ)`."""
        return self.mult(transforms.rotate(self._cast(axis), self._cast(theta)))

    def scale(self, s: Vec3Like | Scalar) -> MatrixStack:
        """glScale: `top ← top @ S(s)` (a scalar scales uniformly)."""
        return self.mult(transforms.scale(self._cast(s)))
