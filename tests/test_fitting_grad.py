"""Gradient checks (fwd and rev) of the pose parameterisation and of the whole residual
function with respect to `y`, on a tiny soft-mode scene in float64."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import diffrast as dr
import fitting as ft
from helpers import light_fit_problem, params_for
from diffrast import scene_file as sf


@pytest.mark.parametrize("rotvec", [np.zeros(3), np.array([1e-7, -2e-7, 1e-7]),
                                    np.array([0.0, 0.0, math.pi]),
                                    np.array([math.pi / math.sqrt(2), math.pi / math.sqrt(2), 0])])
def test_pose_parameterisation_gradients(rotvec):
    base = np.eye(4)
    base[:3, :3] = np.asarray(ft.lie.so3_exp(jnp.asarray(rotvec)))
    base[:3, 3] = [0.3, -0.2, 1.0]
    rigid = ft.Rigid(base)
    for u in (np.zeros(6), np.array([1e-8, 0, 0, 0, 0, 0]),
              np.array([math.pi - 1e-3, 0.0, 0.0, 0.1, 0.2, 0.3])):
        check_grads(rigid, (jnp.asarray(u),), order=1, modes=("fwd", "rev"), atol=1e-6,
                    rtol=1e-6, eps=1e-6)
        assert np.all(np.isfinite(np.asarray(jax.jacrev(rigid)(jnp.asarray(u)))))


@pytest.fixture(scope="module")
def tiny():
    spec = sf.SceneSpec(
        mesh=sf.MeshSpec(builtin="icosphere", subdivisions=1),
        transform=sf.TransformSpec(scale=(1.0, 0.8, 0.6), rotation=(1.0, 2.0, 0.5, 25.0)),
        camera=sf.CameraSpec(eye=(0.5, 0.8, 3.0), fov_y=50.0, width=16, height=16),
        render=sf.RenderSpec(mode="soft", sigma=2e-3, gamma=5e-2))
    params, _, base = params_for(spec, "pose,light[1].position,light.intensity,material",
                                 dtype=jnp.float64)
    settings = dr.RenderSettings(mode="soft", shading="phong", sigma=2e-3, gamma=5e-2)
    rng = np.random.default_rng(0)
    objective = ft.Objective.create(params, [rng.uniform(size=(16, 16, 4))], settings,
                                    margin=2.0)
    y = jnp.asarray(rng.standard_normal(params.size) * 0.02)
    return objective, y


def test_residual_function_gradients_soft_mode(tiny):
    objective, y = tiny

    def f(y):
        return ft.residual_fn(y, objective)[0]

    check_grads(f, (y,), order=1, modes=("fwd", "rev"), atol=2e-5, rtol=2e-5, eps=1e-6)


def test_lsq_fn_has_the_same_linearisation(tiny):
    objective, y = tiny
    # The soft objective of the check above: the residual_fn jvp compiled there is reused.
    t = jnp.asarray(np.random.default_rng(1).standard_normal(y.shape))
    (r1, _), (t1, _) = jax.jvp(lambda y: ft.objective.lsq_fn(y, objective), (y,), (t,))
    (r2, _), (t2, _) = jax.jvp(lambda y: ft.residual_fn(y, objective), (y,), (t,))
    np.testing.assert_allclose(r1, r2, atol=1e-12)
    np.testing.assert_allclose(t1, t2, rtol=1e-9, atol=1e-12)


@pytest.fixture(scope="module")
def light():
    params, objective, _ = light_fit_problem(8)
    return objective, jnp.full(params.size, 0.05)


def test_linearising_lsq_fn_binds_its_jacobian_whole(light):
    # What keeps a fit's tracing short (fitting.objective._value_and_jacobian): optimistix's
    # linearisation of lsq_fn binds the Jacobian's custom_jvp call as it is (its inputs are
    # all known) instead of partially evaluating the program inside it.
    objective, y = light
    jaxpr = jax.make_jaxpr(lambda y: jax.linearize(
        lambda y: ft.objective.lsq_fn(y, objective), y, has_aux=True)[0])(y)
    assert [e.primitive.name for e in jaxpr.jaxpr.eqns] == ["custom_jvp_call"]


@pytest.mark.slow
def test_the_jacobian_wrapper_keeps_its_derivative(light):
    # The wrapper's own rule (second derivatives of the residuals, for whoever differentiates
    # the Jacobian) against central differences, forward and reverse.
    objective, y = light

    def jacobian(y):
        return ft.objective._value_and_jacobian(y, objective)[1]

    check_grads(jacobian, (y,), order=1, modes=("fwd", "rev"), atol=1e-5, rtol=1e-5,
                eps=1e-6)
