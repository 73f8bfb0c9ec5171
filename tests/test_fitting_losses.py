"""fitting.losses: residual shapes and masks, the pyramid, robust reweighting."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import unchecked
from jax.test_util import check_grads

from fitting import losses

RNG = np.random.default_rng(2)


def test_rgb_residuals_with_mask():
    a = jnp.asarray(RNG.uniform(size=(5, 7, 3)))
    b = jnp.asarray(RNG.uniform(size=(5, 7, 3)))
    mask = jnp.zeros((5, 7)).at[1:3, 2:5].set(1.0)
    r = losses.rgb_residuals(a, b, mask).reshape(5, 7, 3)
    np.testing.assert_allclose(r[1:3, 2:5], (a - b)[1:3, 2:5])
    assert float(jnp.abs(r).sum() - jnp.abs(r[1:3, 2:5]).sum()) == 0
    assert losses.rgb_residuals(a, b).shape == (5 * 7 * 3,)
    with pytest.raises(ValueError, match="mask"), unchecked():
        losses.rgb_residuals(a, b, jnp.ones((7, 5)))
    with pytest.raises(ValueError, match="same shape"), unchecked():
        losses.rgb_residuals(a, b[:4])


def test_silhouette_residuals():
    alpha = jnp.asarray(RNG.uniform(size=(4, 6)))
    mask = (alpha > 0.5).astype(alpha.dtype)
    np.testing.assert_allclose(losses.silhouette_residuals(alpha, mask), (alpha - mask).ravel())


def test_pyramid_shapes_and_constants():
    img = jnp.full((13, 10, 3), 0.25)
    pyr = losses.gaussian_pyramid(img, 4)
    assert [p.shape[:2] for p in pyr] == [(13, 10), (7, 5), (4, 3), (2, 2)]
    for p in pyr:  # the binomial filter preserves constants (edge padding)
        np.testing.assert_allclose(p, 0.25, atol=1e-15)
    r = losses.pyramid_residuals(img, 4)
    assert r.shape == (3 * (13 * 10 + 7 * 5 + 4 * 3 + 2 * 2),)
    # coarse to fine: the first values belong to the coarsest level (weight 2^3)
    np.testing.assert_allclose(r[:12], 0.25 * 8)


def test_pyramid_is_linear():
    a = jnp.asarray(RNG.standard_normal((8, 8, 3)))
    b = jnp.asarray(RNG.standard_normal((8, 8, 3)))
    np.testing.assert_allclose(losses.pyramid_residuals(a - b, 3),
                               losses.pyramid_residuals(a, 3) - losses.pyramid_residuals(b, 3),
                               atol=1e-12)
    with pytest.raises(ValueError, match="levels"):
        losses.gaussian_pyramid(a, 0)


@pytest.mark.parametrize("kind", ["l2", "huber", "cauchy"])
def test_robust_residuals_square_to_rho(kind):
    r = jnp.asarray(np.concatenate([RNG.standard_normal(50) * 0.3, [0.0, 1e-9, 0.1, -0.1]]))
    rt = losses.robust_residuals(r, kind, 0.1)
    np.testing.assert_allclose(0.5 * rt**2, losses.robust_rho(r, kind, 0.1), rtol=1e-10,
                               atol=1e-18)
    np.testing.assert_allclose(losses.sum_of_squares(rt), losses.robust_loss(r, kind, 0.1),
                               rtol=1e-10)
    assert np.all(np.sign(rt) == np.sign(r))


@pytest.mark.parametrize("kind", ["huber", "cauchy"])
def test_robust_residuals_gradients(kind):
    for x in (0.0, 1e-6, 0.05, 0.3, -2.0):
        g = jax.grad(lambda v: losses.robust_residuals(v, kind, 0.1))(jnp.asarray(x))
        assert np.isfinite(g)
    check_grads(lambda v: losses.robust_residuals(v, kind, 0.1), (jnp.array([0.03, -0.4, 0.7]),),
                order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6)


def test_robust_downweights_outliers():
    big = jnp.asarray(10.0)
    assert float(losses.robust_rho(big, "huber", 0.1)) < float(losses.robust_rho(big, "l2"))
    assert float(losses.robust_rho(big, "cauchy", 0.1)) < float(
        losses.robust_rho(big, "huber", 0.1))
    with pytest.raises(ValueError, match="kind"):
        losses.robust_rho(big, "tukey")
