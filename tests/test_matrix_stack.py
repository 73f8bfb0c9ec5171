"""diffrast.matrix_stack: OpenGL modelview-stack semantics, functional style."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import unchecked

from diffrast import transforms as T
from diffrast.matrix_stack import MatrixStack


def close(a, b, atol=1e-12):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=atol)


def rz(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def tr(t):
    M = np.eye(4)
    M[:3, 3] = t
    return M


def test_create_holds_the_identity():
    stack = MatrixStack.create(jnp.float64)
    assert stack.depth == 1
    close(stack.top, np.eye(4))
    assert stack.top.dtype == jnp.float64
    assert MatrixStack.create().top.dtype == jnp.float32


def test_modifiers_post_multiply_like_opengl():
    t, s, theta = np.array([1.0, 2.0, 3.0]), np.array([2.0, 0.5, 1.5]), 0.7
    stack = MatrixStack.create(jnp.float64).translate(t).rotate([0.0, 0.0, 2.0], theta).scale(s)
    expected = tr(t) @ rz(theta) @ np.diag([*s, 1.0])
    close(stack.top, expected)  # the transform issued last acts on vertices first
    p = np.array([0.3, -1.0, 2.0, 1.0])
    close(stack.top @ p, tr(t) @ (rz(theta) @ (np.diag([*s, 1.0]) @ p)))
    M = np.arange(16.0).reshape(4, 4)
    close(stack.mult(M).top, expected @ M)
    close(MatrixStack.create(jnp.float64).scale(2.0).top, np.diag([2.0, 2.0, 2.0, 1.0]))


def test_push_pop_restore_and_are_functional():
    base = MatrixStack.create(jnp.float64).translate([5.0, 0.0, 0.0])
    pushed = base.push()
    assert pushed.depth == 2
    close(pushed.top, base.top)  # push duplicates the top
    modified = pushed.rotate([0.0, 0.0, 1.0], 0.4)
    close(modified.matrices[0], tr([5.0, 0.0, 0.0]))  # the saved copy is untouched
    popped = modified.pop()
    assert popped.depth == 1
    close(popped.top, base.top)
    close(base.top, tr([5.0, 0.0, 0.0]))  # the original stack never changed
    assert pushed.depth == 2 and base.depth == 1


def test_pop_of_the_last_matrix_raises():
    with pytest.raises(IndexError, match="last matrix"):
        MatrixStack.create().pop()
    with pytest.raises(IndexError, match="last matrix"):
        MatrixStack.create().push().pop().pop()


def test_load_and_load_identity():
    M = np.arange(16.0).reshape(4, 4)
    stack = MatrixStack.create(jnp.float64).translate([1.0, 2.0, 3.0]).push().load(M)
    close(stack.top, M)
    close(stack.matrices[0], tr([1.0, 2.0, 3.0]))
    close(stack.load_identity().top, np.eye(4))


@unchecked()  # ill-typed input on purpose
def test_bad_matrices_raise_naming_the_argument():
    with pytest.raises(ValueError, match="`M`"):
        MatrixStack.create().load(np.eye(3))
    with pytest.raises(ValueError, match="`M`"):
        MatrixStack.create().mult(np.eye(3))
    with pytest.raises(ValueError, match="matrices"):
        MatrixStack(())
    with pytest.raises(ValueError, match=r"matrices\[1\]"):
        MatrixStack((jnp.eye(4), jnp.eye(3)))


def test_dtype_follows_the_stack():
    stack = MatrixStack.create(jnp.float32).translate([1.0, 2.0, 3.0]).rotate([0, 0, 1], 0.5)
    assert stack.top.dtype == jnp.float32  # Python numbers do not promote
    assert stack.scale(np.ones(3, np.float64)).top.dtype == jnp.float64  # a wider array does


def test_lecture_bike_sequence():
    """The slide: Td; push; T(+c)·R·T(−c); render wheel; pop; render frame."""
    d, c, angle = np.array([2.0, 0.0, -1.0]), np.array([0.5, 0.35, 0.0]), 0.9
    stack = MatrixStack.create(jnp.float64).translate(d)
    wheel = stack.push().translate(c).rotate([0.0, 0.0, 1.0], angle).translate(-c)
    close(wheel.top, tr(d) @ tr(c) @ rz(angle) @ tr(-c))
    close(wheel.top @ np.append(c, 1.0), np.append(d + c, 1.0))  # the hub only moves by Td
    close(wheel.pop().top, tr(d))


def test_stack_is_a_pytree_under_jit_and_grad():
    def wheel_x(angle):
        stack = MatrixStack.create(jnp.float64).push().rotate([0.0, 0.0, 1.0], angle)
        return (stack.top @ jnp.array([1.0, 0.0, 0.0, 1.0]))[0]

    close(jax.jit(wheel_x)(0.3), np.cos(0.3))
    close(jax.grad(wheel_x)(0.3), -np.sin(0.3))
    stack = MatrixStack.create(jnp.float64).translate([1.0, 0.0, 0.0])
    moved = jax.jit(lambda s: s.push().scale(2.0))(stack)
    assert moved.depth == 2
    close(moved.top, tr([1.0, 0.0, 0.0]) @ np.diag([2.0, 2.0, 2.0, 1.0]))
    close(T.compose(*moved.matrices[:1]), stack.top)
