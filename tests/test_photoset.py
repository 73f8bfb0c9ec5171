"""Lights from photos (`fitting.photoset`): exact recovery on photos rendered by diffrast
itself, the saturation and mask rules, and the DiLiGenT ball (real photos) when
`../shared/datasets` is present."""

import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

import diffrast as dr
import fitting as ft

SIZE = 40
DATA = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "diligent_ball"


def _angles(a, b):
    a = np.asarray(a) / np.linalg.norm(a, axis=1, keepdims=True)
    b = np.asarray(b) / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, 1), -1, 1)))


def _sphere_scene(material):
    cam = dr.OrthographicCamera.in_pixels(SIZE, SIZE, principal=(19.3, 20.1))
    return dr.Scene(dr.icosphere(4, radius=15.0, dtype=jnp.float64), cam,
                    (dr.DirectionalLight(direction=(0.0, 0.0, 1.0)),), material)


def _synthetic(specular="blinn", n=6, seed=0):
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0.1, 0.7, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    dirs = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    ints = rng.uniform(0.4, 0.7, (n, 3))  # the renders stay below 1 (not clamped)
    mat = dr.Material(color=(0.9, 0.7, 0.5), ka=0.0, kd=1.0, ks=0.3 if specular else 0.0,
                      shininess=25.0, specular=specular or "blinn")
    scene = _sphere_scene(mat)
    images = []
    for d, e in zip(dirs, ints):
        lit = dr.Scene(scene.mesh, scene.camera,
                       (dr.DirectionalLight(direction=d, color=e, intensity=1.0),), mat)
        images.append(np.asarray(dr.render(lit, dr.RenderSettings(shading="phong")).rgb))
    return scene, np.stack(images), dirs, ints, mat


@pytest.mark.parametrize("specular", ["blinn", None])
def test_recovers_lights_from_its_own_renders(specular):
    scene, images, dirs, ints, mat = _synthetic(specular)
    start = dr.Material(ks=0.1, shininess=10.0, specular=specular or "blinn")
    scene = dr.Scene(scene.mesh, scene.camera, scene.lights, start)
    photos = ft.PhotoSet.create(images, saturation=None, dtype=jnp.float64)
    fit = ft.fit_lights(scene, photos, specular=specular, rtol=1e-12)
    assert fit.converged
    assert np.max(_angles(fit.directions, dirs)) < 1e-5
    # Intensities and colour are known up to one common scale (fixed by max(colour) = 1);
    # without highlights the colour is not identifiable: white, the intensities carry it.
    color = np.asarray(mat.color)
    scale = float(np.max(color)) if specular else 1.0
    expected_ints = ints * scale if specular else ints * color
    np.testing.assert_allclose(np.asarray(fit.intensities), expected_ints, rtol=1e-6)
    np.testing.assert_allclose(fit.material.color, color / scale if specular else 1.0,
                               rtol=1e-6)
    if specular:
        np.testing.assert_allclose(float(fit.material.shininess), 25.0, rtol=1e-5)
        np.testing.assert_allclose(float(fit.material.ks) * scale, 0.3, rtol=1e-5)
    else:
        assert float(fit.material.ks) == 0.0
    assert float(fit.rms) < 1e-9
    covered = np.asarray(fit.gbuffer.covered)[..., None]
    np.testing.assert_allclose(fit.render(2), images[2] * covered, atol=1e-9)


def test_pixel_albedo_is_recovered_by_alternation():
    """A texture-like albedo (two halves of different colours): `albedo="pixel"` recovers it
    (up to the common scale) and the lights."""
    scene, _, dirs, ints, _ = _synthetic(None)
    g = dr.gbuffer(scene)
    albedo = np.where(np.asarray(g.position)[..., :1] > 0, [0.8, 0.4, 0.3], [0.3, 0.6, 0.9])
    N = np.asarray(g.normal)
    images = np.stack([e * albedo * np.maximum(N @ d, 0)[..., None] for d, e in zip(dirs, ints)])
    photos = ft.PhotoSet.create(images, saturation=None, dtype=jnp.float64)
    fit = ft.fit_lights(scene, photos, specular=None, albedo="pixel", rounds=60, rtol=1e-12)
    assert np.max(_angles(fit.directions, dirs)) < 5e-3  # alternation: linear convergence
    assert not fit.converged  # 60 rounds do not reach a relative change of 1e-12
    # With noise the cost levels off at the noise floor, and the alternation stops itself.
    noisy = images + 1e-3 * np.random.default_rng(1).standard_normal(images.shape)
    loose = ft.fit_lights(scene, ft.PhotoSet.create(noisy, saturation=None, dtype=jnp.float64),
                          specular=None, albedo="pixel", rounds=60, rtol=1e-4)
    assert loose.converged and loose.steps < fit.steps
    assert np.max(_angles(loose.directions, dirs)) < 0.1
    cov = np.asarray(g.covered)
    ratio = np.asarray(fit.albedo)[cov] / albedo[cov]
    # Known up to one scale per channel (no highlights to tie the channels together).
    np.testing.assert_allclose(ratio / ratio.mean(0), 1.0, atol=1e-3)


def test_photoset_weights_exclude_saturated_and_masked_pixels():
    images = np.zeros((2, 6, 5, 3), np.uint16)
    images[0, 2, 3, 1] = 65535           # one saturated channel
    images[1, 0, 0] = 65535
    mask = np.ones((6, 5), bool)
    mask[5, :] = False
    p = ft.PhotoSet.create(images, mask, saturation_margin=1)
    w = np.asarray(p.weights)
    assert p.levels == 65535
    assert w[0, 2, 3] == 0 and w[0, 1, 2] == 0 and w[0, 3, 4] == 0   # dilated by one pixel
    assert w[0, 0, 0] == 1 and w[1, 0, 0] == 0 and w[1, 1, 1] == 0 and w[1, 2, 2] == 1
    assert np.all(w[:, 5] == 0)
    np.testing.assert_allclose(np.asarray(p.images)[0, 2, 3, 1], 1.0)
    p0 = ft.PhotoSet.create(images, saturation=None, saturation_margin=0)
    assert float(np.asarray(p0.weights).min()) == 1.0


@pytest.mark.parametrize("kwargs,match", [
    (dict(images=np.zeros((2, 4, 4, 4))), "images"),
    (dict(images=np.zeros((2, 4, 4, 3), np.int32)), "uint8 or uint16"),
    (dict(images=np.full((1, 4, 4, 3), np.nan)), "non-finite"),
    (dict(images=np.zeros((2, 4, 4, 3)), mask=np.ones((3, 3))), "mask"),
    (dict(images=np.zeros((2, 4, 4, 3)), saturation=2.0), "saturation"),
    (dict(images=np.zeros((2, 4, 4, 3)), saturation_margin=-1), "saturation_margin"),
])
def test_photoset_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ft.PhotoSet.create(**kwargs)


def test_fit_lights_rejects_bad_arguments():
    scene = _sphere_scene(dr.Material())
    photos = ft.PhotoSet.create(np.zeros((2, SIZE, SIZE, 3)))
    with pytest.raises(ValueError, match="light"):
        ft.fit_lights(scene, photos, light="spot")
    with pytest.raises(ValueError, match="albedo"):
        ft.fit_lights(scene, photos, albedo="vertex")
    with pytest.raises(ValueError, match="rounds"):
        ft.fit_lights(scene, photos, rounds=0)
    with pytest.raises(ValueError, match="30x30"):
        ft.fit_lights(scene, ft.PhotoSet.create(np.zeros((2, 30, 30, 3))))
    with pytest.raises(ValueError, match="pixels"):
        ft.fit_lights(scene, ft.PhotoSet.create(np.zeros((2, SIZE, SIZE, 3)),
                                                np.zeros((SIZE, SIZE))))
    saturated = np.zeros((2, SIZE, SIZE, 3), np.uint16)
    saturated[1] = 65535
    with pytest.raises(ValueError, match="photo 1 has only 0 usable pixels"):
        ft.fit_lights(scene, ft.PhotoSet.create(saturated))


@pytest.mark.optimized  # runs long: see tests/conftest.py
@pytest.mark.slow
@pytest.mark.skipif(not (DATA / "filenames.txt").is_file(), reason="../shared/datasets absent")
def test_diligent_ball_lights_from_real_photos(tmp_path):
    """`examples/diligent_lights.py` on the 96 real photos, as a user runs it: the fitted
    directions and intensities against the calibrated ones, bounded by the figures achieved
    (2026-12-17: mean 0.633°, median 0.593°, max 1.216°, intensities 1.32 % mean; the
    least-squares Lambertian baseline with the true normals: 0.768° / 1.525° / 1.38 %)."""
    import json
    import os
    import subprocess
    import sys

    example = pathlib.Path(__file__).resolve().parents[1] / "examples" / "diligent_lights.py"
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    proc = subprocess.run([sys.executable, str(example), "--data", str(DATA), "-o",
                           str(tmp_path)], capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    result = json.loads((tmp_path / "lights.json").read_text())
    ours, baseline = result["rows"]
    assert result["converged"] and result["photos"] == 96
    assert ours["mean_deg"] <= 0.65 and ours["median_deg"] <= 0.61 and ours["max_deg"] <= 1.25
    assert ours["intensity_mean"] <= 0.0135
    assert ours["mean_deg"] < baseline["mean_deg"] - 0.1
    assert ours["max_deg"] < baseline["max_deg"] - 0.2
    assert 0.74 <= baseline["mean_deg"] <= 0.80  # the baseline itself is as the data README says


@pytest.mark.parametrize("light,specular", [("directional", "blinn"), ("point", "phong")])
def test_photo_model_gradients_match_finite_differences(light, specular):
    """The per-photo residuals `fit_lights` differentiates (forward mode in `block_lm`), in
    the light's direction/position, log-intensity and the shared albedo, ks and shininess:
    float64, forward and reverse mode."""
    from jax.test_util import check_grads

    from fitting.photoset import _Model, _view_vectors

    rng = np.random.default_rng(3)
    n = rng.normal(size=(3, 50))
    n /= np.linalg.norm(n, axis=0)
    n[2] = np.abs(n[2])
    points = jnp.asarray(5.0 * n)
    view = _view_vectors(jnp.array([0.0, 0.0, 1.0, 0.0]), points)
    data = dict(I=jnp.asarray(rng.uniform(0, 0.5, (3, 50))), w=jnp.ones(50))
    model = _Model(light, specular)
    where0 = jnp.array([0.3, 0.2, 0.93]) if light == "directional" else jnp.array([8.0, 5.0, 20.0])

    def f(where, log_e, log_color, log_ks, log_ns):
        s = dict(points=points, normals=jnp.asarray(n), view=view, albedo=jnp.ones((3, 50)),
                 log_color=log_color, log_ks=log_ks, log_ns=log_ns)
        return model(s, dict(where=where, log_e=log_e), data)

    check_grads(f, (where0, jnp.array([0.1, -0.2, 0.0]), jnp.array([-0.1, 0.0, 0.2]),
                    jnp.array(-1.5), jnp.array(2.5)), order=1, modes=("fwd", "rev"),
                atol=1e-6, rtol=1e-6, eps=1e-6)
