"""`fitting.Prior`: Gaussian priors on free leaves (MAP fits), against direct computations."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import unchecked
from scipy.spatial.transform import Rotation

import diffrast as dr
import fitting as ft
from diffrast import scene_file as sf
from jax.test_util import check_grads

from fitting.app.scenes import scene_from_spec

RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def scene():
    spec = sf.with_overrides(sf.default_scene(), width=24, height=20)
    spec = dataclasses.replace(spec, material=dataclasses.replace(spec.material, ks=0.0))
    return scene_from_spec(spec, dtype=jnp.float64)[0]


def _pose(w, t):
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec(w).as_matrix()
    M[:3, 3] = t
    return M


def test_rigid_deviation_is_the_rotation_vector_and_translation_of_the_relative_pose():
    mean = _pose([0.3, -0.2, 0.5], [1.0, 2.0, 3.0])
    w, t = np.array([0.1, 0.25, -0.05]), np.array([0.02, -0.3, 0.1])
    value = mean @ _pose(w, t)
    np.testing.assert_allclose(ft.Rigid(mean).deviation(jnp.asarray(value)), [*w, *t],
                               atol=1e-12)
    np.testing.assert_allclose(ft.Rigid(mean, "rotation").deviation(jnp.asarray(value)), w,
                               atol=1e-12)
    np.testing.assert_allclose(ft.Rigid(mean, "translation").deviation(jnp.asarray(value)), t,
                               atol=1e-12)
    # the scale of a T·R·S matrix is divided out (a prior on the rigid part only)
    S = np.diag([2.0, 0.5, 1.5, 1.0])
    np.testing.assert_allclose(ft.Rigid(mean @ S).deviation(jnp.asarray(value @ S)),
                               [*w, *t], atol=1e-12)


def test_prior_residuals_of_every_kind(scene):
    free = [ft.Free(lambda s: s.model, ft.Rigid, prior=ft.Prior(sigma=[.1, .1, .1, 2, 2, 2])),
            ft.Free(lambda s: s.lights[1].position, prior=ft.Prior(0.5, mean=[3.0, 5.0, 2.0])),
            ft.Free(lambda s: s.lights[0].intensity, ft.LogScale),  # no prior
            ft.Free(lambda s: s.material.shininess, ft.LogScale, prior=ft.Prior(0.25))]
    params = ft.Params.create(scene, free)
    assert params.prior_size == 6 + 3 + 1
    np.testing.assert_allclose(params.prior_residuals(params.y0()),
                               [0] * 6 + [0, -2, 2] + [0], atol=1e-12)
    y = jnp.asarray(RNG.standard_normal(params.size) * 0.2)
    vals = params.values(y)
    M0 = np.asarray(scene.model)
    rel = np.linalg.inv(M0) @ np.asarray(vals["model"])
    expected = np.concatenate([
        np.concatenate([Rotation.from_matrix(rel[:3, :3]).as_rotvec(), rel[:3, 3]])
        / [.1, .1, .1, 2, 2, 2],
        (np.asarray(vals["lights[1].position"]) - [3.0, 5.0, 2.0]) / 0.5,
        [np.log(float(vals["material.shininess"]) / float(scene.material.shininess)) / 0.25]])
    np.testing.assert_allclose(params.prior_residuals(y), expected, atol=1e-10)


@pytest.mark.parametrize("at", ["mean", "away"])
def test_pose_prior_gradients_match_finite_differences(scene, at):
    """Also at the mean itself (the rotation logarithm at the identity): finite, and equal
    to central differences in both modes."""
    mean = None if at == "mean" else np.asarray(scene.model) @ _pose([0.2, 0.1, -0.3],
                                                                        [0.1, 0.0, 0.2])
    params = ft.Params.create(scene, ft.Free(lambda s: s.model, ft.Rigid,
                                             prior=ft.Prior(0.3, mean=mean)))
    y = params.y0() if at == "mean" else jnp.asarray(RNG.standard_normal(6) * 0.3)
    check_grads(params.prior_residuals, (y,), order=1, modes=("fwd", "rev"), atol=1e-7,
                rtol=1e-7, eps=1e-6)


def test_the_objective_appends_the_prior_residuals(scene):
    free = ft.Free(lambda s: s.material.color, prior=ft.Prior(0.1))
    params = ft.Params.create(scene, free)
    obj = ft.Objective.create(params, [np.zeros((20, 24, 3))],
                              dr.RenderSettings(mode="hard"))
    y = jnp.array([0.05, -0.1, 0.2])
    r, _ = ft.residual_fn(y, obj)
    assert r.shape == (obj.num_residuals,) == (20 * 24 * 3 + 3,)
    np.testing.assert_allclose(r[-3:], np.asarray(y) / 0.1, atol=1e-12)
    assert obj.effective_count() == 20 * 24 * 3 + 3
    assert sum(h * w * c for _, h, w, c in obj.residual_layout()) == 20 * 24 * 3


def test_map_fit_equals_the_closed_form_of_a_linear_problem(scene):
    """With the specular term off, the render is linear in (ka, kd) (`rgb = ka·a + kd·d`):
    the MAP estimate under a Gaussian prior N(m, diag(s²)) solves
    `(AᵀA + S⁻²) x = Aᵀt + S⁻² m`, computed here in numpy from two renders."""
    hard = dr.RenderSettings(mode="hard")

    def render(ka, kd):
        s = dataclasses.replace(scene, material=dataclasses.replace(
            scene.material, ka=jnp.asarray(ka, jnp.float64), kd=jnp.asarray(kd, jnp.float64)))
        return np.asarray(dr.render(s, hard).rgb, np.float64)

    a, d = render(1.0, 0.0), render(0.0, 1.0)
    np.testing.assert_allclose(render(0.3, 0.6), 0.3 * a + 0.6 * d, atol=1e-12)  # linear
    target = 0.2 * a + 0.5 * d + RNG.normal(scale=0.05, size=a.shape)
    mean, sigma = np.array([0.1, 0.7]), np.array([0.01, 0.02])
    A = np.stack([a.ravel(), d.ravel()], axis=1)
    P = np.diag(1 / sigma**2)
    expected = np.linalg.solve(A.T @ A + P, A.T @ target.ravel() + P @ mean)
    plain = np.linalg.lstsq(A, target.ravel(), rcond=None)[0]
    assert np.all(np.abs(expected - plain) > 1e-3)  # the prior matters here
    free = [ft.Free(lambda s: s.material.ka, prior=ft.Prior(sigma[0], mean=mean[0])),
            ft.Free(lambda s: s.material.kd, prior=ft.Prior(sigma[1], mean=mean[1]))]
    result = ft.fit(scene, [target], free, ft.solvers.LevenbergMarquardt(rtol=1e-12, atol=1e-14),
                    settings=hard, steps=20, uncertainty=False, progress=False)
    got = [float(result.scene.material.ka), float(result.scene.material.kd)]
    np.testing.assert_allclose(got, expected, atol=1e-8)


@pytest.mark.parametrize("make, message", [
    (lambda: ft.Prior(0.0), r"Prior\(sigma=...\) must be a positive finite"),
    (lambda: ft.Prior([1.0, -1.0]), r"Prior\(sigma=...\) must be a positive finite"),
    (lambda: ft.Prior(np.ones((2, 2))), r"Prior\(sigma=...\) must be a positive finite"),
    (lambda: ft.Free(lambda s: s.model, ft.Rigid, prior=0.1),
     r"Free\(prior=...\) must be a fitting.Prior or None; got float"),
])
def test_bad_priors_name_the_argument(make, message):
    with unchecked(), pytest.raises((ValueError, TypeError), match=message):
        make()


def test_prior_shapes_are_checked_against_the_leaf(scene):
    with pytest.raises(ValueError, match=r"free\[0\]: Prior\(sigma=...\) of model must be a "
                                         r"scalar or have 6 values .* got 3"):
        ft.Params.create(scene, ft.Free(lambda s: s.model, ft.Rigid,
                                        prior=ft.Prior([1.0, 1.0, 1.0])))
    with pytest.raises(ValueError, match=r"free\[0\]: Prior\(mean=...\) of lights\[1\]."
                                         r"position must have the leaf's shape \(3,\)"):
        ft.Params.create(scene, ft.Free(lambda s: s.lights[1].position,
                                        prior=ft.Prior(1.0, mean=[1.0, 2.0])))
