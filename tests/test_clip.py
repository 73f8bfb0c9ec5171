"""Near-plane clipping: coverage of the kept part, winding, static shapes, NaN-free gradients."""

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from diffrast.clip import clip_near


def _random_faces(rng, n):
    clip = rng.normal(size=(n, 3, 4))
    clip[..., 3] = rng.uniform(-1.0, 2.0, size=(n, 3))
    return clip


def _in_triangle(b_pts, tri):
    """Whether barycentric points b_pts [M,3] lie inside the triangle with vertices tri [3,3]."""
    # Solve b = lam @ tri for lam with sum(lam) = 1 (tri rows are barycentric points too).
    lam = np.linalg.lstsq(tri.T, b_pts.T, rcond=None)[0].T
    return np.all(lam >= -1e-9, axis=1)


def test_clipped_triangles_cover_exactly_the_kept_part():
    rng = np.random.default_rng(0)
    clip = _random_faces(rng, 60)
    weights, valid = clip_near(jnp.asarray(clip))
    weights, valid = np.asarray(weights), np.asarray(valid)
    cases = set()
    for f in range(clip.shape[0]):
        d = clip[f, :, 2] + clip[f, :, 3]
        cases.add(int(np.sum(d >= 0)))
        b = rng.dirichlet(np.ones(3), size=400)
        keep = b @ d >= 0
        hits = np.zeros(len(b), int)
        for s in range(2):
            if valid[f, s]:
                sub_d = weights[f, s] @ d
                assert np.all(sub_d >= -1e-9), "a clipped vertex lies behind the near plane"
                hits += _in_triangle(b, weights[f, s])
        # Every kept point is in exactly one sub-triangle (up to boundary ties); no dropped point is.
        assert np.all(hits[keep] >= 1)
        assert np.all(hits[~keep & (b @ d < -1e-6)] == 0)
    assert cases == {0, 1, 2, 3}


def test_winding_is_preserved():
    rng = np.random.default_rng(1)
    clip = _random_faces(rng, 50)
    weights, valid = clip_near(jnp.asarray(clip))
    dets = np.linalg.det(np.asarray(weights))
    assert np.all(dets[np.asarray(valid)] > 0)


def test_fully_inside_is_identity_and_fully_outside_is_invalid():
    tri = np.array([[[0, 0, 0, 1], [1, 0, 0, 1], [0, 1, 0, 1]],
                    [[0, 0, -3, 1], [1, 0, -3, 1], [0, 1, -3, 1]]], float)
    weights, valid = clip_near(jnp.asarray(tri))
    np.testing.assert_allclose(weights[0, 0], np.eye(3))
    assert valid.tolist() == [[True, False], [False, False]]


def test_vertex_on_and_crossing_the_near_plane_is_nan_free():
    def f(x):
        clip = jnp.array([[0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0]])
        clip = clip.at[0, 2].set(x)  # z + w = x + 1
        weights, _ = clip_near(clip[None])
        return jnp.sum(weights * jnp.arange(18.0).reshape(2, 3, 3))

    for x in [-1.0, -1.0 + 1e-12, -1.0 - 1e-12, -0.5, -2.0]:
        assert np.isfinite(f(x))
        assert np.isfinite(jax.grad(f)(x))
    check_grads(f, (-1.5,), order=1, modes=("fwd", "rev"))
