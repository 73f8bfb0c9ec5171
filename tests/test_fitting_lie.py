"""fitting.lie: SO(3)/SE(3) exp and log against SciPy, and NaN-free gradients at 0 and π."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from helpers import unchecked
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

from fitting import lie

RNG = np.random.default_rng(0)


def _random_rotvecs(n):
    axes = RNG.standard_normal((n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = RNG.uniform(0, math.pi, n)
    return axes * angles[:, None]


SPECIAL = [np.zeros(3), np.array([1e-9, 0, 0]), np.array([1e-4, -2e-4, 3e-4]),
           np.array([0, 0, 0.49]), np.array([0, 0, 0.51]), np.array([math.pi, 0, 0]),
           np.array([0, math.pi / math.sqrt(2), math.pi / math.sqrt(2)])]


@pytest.mark.parametrize("w", SPECIAL + list(_random_rotvecs(20)))
def test_so3_exp_matches_scipy(w):
    R = np.asarray(lie.so3_exp(jnp.asarray(w)))
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-13)


def _twist_matrix(delta):
    w, v = delta[:3], delta[3:]
    X = np.zeros((4, 4))
    X[:3, :3] = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    X[:3, 3] = v
    return X


@pytest.mark.parametrize("w", SPECIAL + list(_random_rotvecs(20)))
def test_se3_exp_is_the_matrix_exponential(w):
    delta = np.concatenate([w, RNG.standard_normal(3)])
    M = np.asarray(lie.se3_exp(jnp.asarray(delta)))
    np.testing.assert_allclose(M, scipy.linalg.expm(_twist_matrix(delta)), atol=1e-12)
    np.testing.assert_allclose(M[:3, :3], Rotation.from_rotvec(w).as_matrix(), atol=1e-13)


@pytest.mark.parametrize("w", [v for v in SPECIAL if np.linalg.norm(v) < 3.1]
                         + list(_random_rotvecs(10) * 0.95))
def test_se3_log_inverts_exp(w):
    delta = np.concatenate([w, RNG.standard_normal(3)])
    back = np.asarray(lie.se3_log(lie.se3_exp(jnp.asarray(delta))))
    np.testing.assert_allclose(back, delta, atol=1e-10)


def test_so3_log_at_pi_gives_the_same_rotation():
    w = np.array([0.0, 0.0, math.pi])
    back = np.array(lie.so3_log(lie.so3_exp(jnp.asarray(w))))
    np.testing.assert_allclose(abs(back), abs(w), atol=1e-7)
    np.testing.assert_allclose(Rotation.from_rotvec(back).as_matrix(),
                               Rotation.from_rotvec(w).as_matrix(), atol=1e-12)


def test_rigid_inverse():
    M = np.asarray(lie.se3_exp(jnp.asarray(RNG.standard_normal(6))))
    np.testing.assert_allclose(np.asarray(lie.rigid_inverse(M)) @ M, np.eye(4), atol=1e-12)


@pytest.mark.parametrize("w", [np.zeros(3), np.array([1e-8, 2e-8, -1e-8]),
                               np.array([1e-3, 0.0, 2e-3]), np.array([0.3, -0.2, 0.4]),
                               np.array([math.pi, 0.0, 0.0]),
                               np.array([0.0, math.pi - 1e-6, 0.0])])
def test_se3_exp_gradients_fwd_and_rev(w):
    delta = jnp.concatenate([jnp.asarray(w), jnp.array([0.3, -0.1, 0.2])])
    check_grads(lie.se3_exp, (delta,), order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6,
                eps=1e-6)


@pytest.mark.parametrize("w", [np.zeros(3), np.array([math.pi, 0.0, 0.0])])
def test_se3_exp_gradients_are_finite_at_singular_points(w):
    delta = jnp.concatenate([jnp.asarray(w), jnp.ones(3)])
    J = jax.jacfwd(lie.se3_exp)(delta)
    Jr = jax.jacrev(lie.se3_exp)(delta)
    assert np.all(np.isfinite(J)) and np.all(np.isfinite(Jr))
    np.testing.assert_allclose(J, Jr, atol=1e-12)


def test_se3_exp_first_order_at_zero():
    # d/dδ exp(δ)|₀ is the twist matrix itself.
    J = np.asarray(jax.jacfwd(lie.se3_exp)(jnp.zeros(6)))
    for k in range(6):
        e = np.zeros(6)
        e[k] = 1
        np.testing.assert_allclose(J[..., k], _twist_matrix(e), atol=1e-15)


def test_float32_follows_input_dtype():
    M = lie.se3_exp(jnp.zeros(6, jnp.float32))
    assert M.dtype == jnp.float32


@unchecked()  # ill-typed input on purpose
def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="delta"):
        lie.se3_exp(jnp.zeros(5))
    with pytest.raises(ValueError, match="`w`"):
        lie.so3_exp(jnp.zeros(4))
    with pytest.raises(ValueError, match="`M`"):
        lie.se3_log(jnp.eye(3))
