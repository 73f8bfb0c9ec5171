"""Deferred shading (`gbuffer` + `shade`) against the renderer's own hard Phong image, and its
gradients against finite differences."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import diffrast as dr
from helpers import textured_cube

SIZE = 40


def _scene(camera_kind: str, colors: str):
    mesh = dr.default_object(dtype=jnp.float64)
    if colors == "vertex":
        rng = np.random.default_rng(0)
        mesh = dataclasses.replace(mesh, colors=rng.uniform(0.2, 1.0, mesh.vertices.shape))
    elif colors == "texture":
        mesh = textured_cube()
        mesh = jax.tree_util.tree_map(
            lambda a: a.astype(jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a,
            mesh)
    if camera_kind == "perspective":
        cam = dr.PerspectiveCamera((0.4, 0.9, 3.2), (0.0, 0.0, 0.0), fov_y=45.0,
                                   width=SIZE, height=SIZE)
    else:
        cam = dr.OrthographicCamera((0.4, 0.9, 3.2), (0.0, 0.0, 0.0), height_world=2.4,
                                    width=SIZE, height=SIZE)
    lights = (dr.AmbientLight(intensity=0.3),
              dr.PointLight(position=(2.0, 1.5, 2.0), color=(1.0, 0.8, 0.7)),
              dr.DirectionalLight(direction=(-0.3, 0.5, 0.8), intensity=0.6))
    mat = dr.Material(color=(0.7, 0.5, 0.4), ka=0.2, kd=0.7, ks=0.5, shininess=20.0)
    return dr.Scene(mesh, cam, lights, mat)


@pytest.mark.parametrize("camera_kind,colors,cull", [("perspective", "material", False),
                                                     ("orthographic", "vertex", False),
                                                     ("perspective", "texture", True)])
def test_shade_of_gbuffer_is_the_hard_phong_render(camera_kind, colors, cull):
    scene = _scene(camera_kind, colors)
    settings = dr.RenderSettings(mode="hard", shading="phong", cull_backfaces=cull,
                                 background=(0.1, 0.2, 0.3))
    out = dr.render(scene, settings)
    g = dr.gbuffer(scene, settings)
    np.testing.assert_array_equal(np.asarray(g.covered), np.asarray(out.alpha) > 0)
    assert 0.1 < float(jnp.mean(g.covered)) < 0.9
    rgb = dr.shade(g, scene.material, scene.lights, settings.background)
    np.testing.assert_allclose(rgb, out.rgb, atol=1e-12)
    np.testing.assert_allclose(g.normal, out.normal, atol=1e-12)
    np.testing.assert_allclose(g.viewer, scene.camera.viewer, atol=0)
    # Positions project back onto their own pixel centres.
    rows, cols = np.nonzero(np.asarray(g.covered))
    win = np.asarray(dr.project(scene.camera, g.position[rows, cols]))
    np.testing.assert_allclose(win[:, 0], cols + 0.5, atol=1e-9)
    np.testing.assert_allclose(win[:, 1], SIZE - rows - 0.5, atol=1e-9)


def test_shade_under_vmap_over_lights_matches_renders():
    scene = _scene("perspective", "material")
    g = dr.gbuffer(scene)
    dirs = jnp.array([[0.0, 0.0, 1.0], [0.6, 0.2, 0.77], [-0.5, -0.5, 0.7]])

    def lit(d):
        return dr.shade(g, scene.material, (dr.DirectionalLight(direction=d),))

    batch = jax.vmap(lit)(dirs)
    for d, img in zip(dirs, batch):
        one = eqx.tree_at(lambda s: s.lights, scene, (dr.DirectionalLight(direction=d),))
        np.testing.assert_allclose(img, dr.render(one, dr.RenderSettings(shading="phong")).rgb,
                                   atol=1e-12)


def test_shade_gradients_match_finite_differences():
    """d shade / d (light direction, intensity, material coefficients, G-buffer normal), float64,
    forward and reverse mode."""
    scene = _scene("orthographic", "material")
    g = dr.gbuffer(scene)
    weights = jax.random.uniform(jax.random.PRNGKey(0), (SIZE, SIZE, 3), jnp.float64)

    def f(direction, intensity, kd, ks, shininess, normal):
        light = dr.DirectionalLight(direction=direction, intensity=intensity)
        mat = dr.Material(color=(0.7, 0.5, 0.4), ka=0.2, kd=kd, ks=ks, shininess=shininess)
        gg = eqx.tree_at(lambda x: x.normal, g, normal)
        return jnp.sum(weights * dr.shade(gg, mat, (dr.AmbientLight(intensity=0.2), light)))

    args = (jnp.array([0.2, 0.4, 0.9]), jnp.array(0.8), jnp.array(0.6), jnp.array(0.3),
            jnp.array(12.0), g.normal)
    check_grads(f, args, order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6, eps=1e-6)


def test_gbuffer_and_shade_reject_bad_arguments():
    scene = _scene("perspective", "material")
    # (The tests' jaxtyping/beartype hook may answer first: a TypeError naming the parameter.)
    with pytest.raises(TypeError, match="scene"):
        dr.gbuffer(scene.mesh)
    with pytest.raises(TypeError, match="settings"):
        dr.gbuffer(scene, {"mode": "hard"})
    g = dr.gbuffer(scene)
    with pytest.raises(TypeError, match="'g'|g=..."):
        dr.shade(scene, scene.material, scene.lights)
    with pytest.raises(TypeError, match="material"):
        dr.shade(g, scene.lights, scene.lights)
    with pytest.raises(ValueError, match="background"):
        dr.shade(g, scene.material, scene.lights, background=(0.0, 1.0))
    with pytest.raises(RuntimeError, match="gbuffer"):
        dr.gbuffer(scene, dr.RenderSettings(capacity=8, chunk=8))
