"""`fitting.block_lm` (Schur-complement Levenberg–Marquardt) against scipy's least_squares on
the same problem written as one flat parameter vector."""

import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares

from fitting.block_lm import block_lm

T = np.linspace(0.0, 2.0, 25)


def _residual(s, l_j, d_j):
    """Item j: y = s0·exp(−l0·t) + s1·sin(l1·t) (shared amplitudes, local rates)."""
    t = d_j["t"]
    return s[0] * jnp.exp(-l_j[0] * t) + s[1] * jnp.sin(l_j[1] * t) - d_j["y"]


def _local_only(s, l_j, d_j):
    return l_j[2] * jnp.exp(-l_j[0] * d_j["t"]) + jnp.sin(l_j[1] * d_j["t"]) - d_j["y"]


def _data(items, seed=0):
    rng = np.random.default_rng(seed)
    s_true = np.array([1.5, 0.7])
    l_true = np.stack([rng.uniform(0.5, 2.0, items), rng.uniform(1.0, 3.0, items)], 1)
    y = s_true[0] * np.exp(-l_true[:, :1] * T) + s_true[1] * np.sin(l_true[:, 1:] * T)
    y = y + 0.01 * rng.normal(size=y.shape)
    return s_true, l_true, y


def test_matches_scipy_on_the_flat_problem():
    items = 7
    s_true, l_true, y = _data(items)
    s0 = np.array([1.0, 1.0])
    l0 = l_true * 0.8 + 0.1
    data = dict(t=jnp.broadcast_to(jnp.asarray(T), y.shape), y=jnp.asarray(y))
    res = block_lm(_residual, jnp.asarray(s0), jnp.asarray(l0), data, n_shared=2, n_local=2,
                   max_steps=200, rtol=jnp.asarray(1e-14), gtol=jnp.asarray(1e-12))

    def flat(x):
        s, l = x[:2], x[2:].reshape(items, 2)
        return np.concatenate([np.asarray(_residual(s, l[j], dict(t=T, y=y[j])))
                               for j in range(items)])

    ref = least_squares(flat, np.concatenate([s0, l0.ravel()]), method="lm", xtol=1e-15,
                        ftol=1e-15, gtol=1e-15)
    assert bool(res.converged)
    np.testing.assert_allclose(res.shared, ref.x[:2], rtol=1e-7)
    np.testing.assert_allclose(res.local, ref.x[2:].reshape(items, 2), rtol=1e-7)
    np.testing.assert_allclose(float(res.cost), ref.cost, rtol=1e-9)
    assert float(res.cost) < float(res.initial_cost)
    np.testing.assert_allclose(float(jnp.sum(res.item_cost)), float(res.cost), rtol=1e-12)


def test_no_shared_parameters_is_a_batch_of_independent_fits():
    items = 4
    _, l_true, y = _data(items, seed=1)
    y = l_true[:, :1] * 0 + 0.9 * np.exp(-l_true[:, :1] * T) + np.sin(l_true[:, 1:] * T)
    l0 = np.concatenate([l_true * 0.9, np.full((items, 1), 0.5)], 1)
    data = dict(t=jnp.broadcast_to(jnp.asarray(T), y.shape), y=jnp.asarray(y))
    res = block_lm(_local_only, jnp.zeros((0,)), jnp.asarray(l0), data, n_shared=0,
                   n_local=3, max_steps=200, rtol=jnp.asarray(1e-14))
    for j in range(items):
        ref = least_squares(lambda x: np.asarray(_local_only(None, x, dict(t=T, y=y[j]))),
                            l0[j], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        np.testing.assert_allclose(res.local[j], ref.x, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(res.local[:, 2], 0.9, rtol=1e-6)


def test_retractions_keep_a_manifold_state():
    """A unit-direction local state, moved by `normalize(d + δ1·e1 + δ2·e2)`, converges to
    the direction that the data were made with and stays unit length."""
    rng = np.random.default_rng(2)
    normals = rng.normal(size=(200, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    true = np.array([[0.3, 0.2, 0.93], [-0.5, 0.1, 0.86]])
    true /= np.linalg.norm(true, axis=1, keepdims=True)
    y = np.maximum(normals @ true.T, 0).T

    def residual(s, d, data):
        return jnp.maximum(jnp.asarray(normals) @ d, 0) - data

    def plus(d, delta):
        e1 = jnp.cross(d, jnp.array([1.0, 0.0, 0.0]))
        e1 = e1 / jnp.linalg.norm(e1)
        moved = d + delta[0] * e1 + delta[1] * jnp.cross(d, e1)
        return moved / jnp.linalg.norm(moved)

    start = jnp.asarray(np.tile([[0.0, 0.0, 1.0]], (2, 1)))
    res = block_lm(residual, jnp.zeros((0,)), start, jnp.asarray(y), n_shared=0, n_local=2,
                   local_plus=plus, max_steps=100, rtol=jnp.asarray(1e-14))
    np.testing.assert_allclose(res.local, true, atol=1e-8)
    np.testing.assert_allclose(jnp.linalg.norm(res.local, axis=1), 1.0, atol=1e-12)
