"""Fit reports a user can trust: warnings when the targets do not determine the free
parameters separately (`fitting.IdentifiabilityWarning`) and when the residuals are far from
the independent noise the standard errors assume (`fitting.NoiseModelWarning`), and silence on
well-posed synthetic fits.

The checks run on `fitting.uncertainty.from_jacobian` with made-up Jacobians (no rendering),
then through real fits: `kd` and a light's intensity with `ks = 0` (they only enter as a
product), the light problem of `tests/helpers.py` on 8-bit, noisy and float targets (silent),
and the same problem on a target with a smooth shading error the model cannot produce
(model misfit, as on real photos: the plain errors are many times too small, the spatial ones
cover the actual errors).
"""

import dataclasses
import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import default_spec, light_problem, params_for

import fitting as ft
from fitting.uncertainty import from_jacobian

SIZE = 48


@pytest.fixture(scope="module")
def two_intensities():
    """Params of two free scalars (the two lights' intensities, user value = exp(y)·1)."""
    params, _, _ = params_for(default_spec(24), "light[0].intensity,light[1].intensity",
                              dtype=jnp.float64)
    return params


def _box(x, k):
    """`k`x`k` moving sums of an image `[H W]` (valid part)."""
    c = np.pad(x, ((1, 0), (1, 0))).cumsum(0).cumsum(1)
    return c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]


def test_a_direction_the_residuals_do_not_see_names_its_parameters():
    params, _, _ = params_for(default_spec(24), "pose,light[1].intensity", dtype=jnp.float64)
    rng = np.random.default_rng(0)
    J = rng.standard_normal((400, params.size))
    J[:, 6] = 2.0 * J[:, 1]  # the intensity moves the image like the 2nd rotation component
    r = rng.normal(0, 0.01, 400)
    unc = from_jacobian(params, params.y0(), r, J, 400.0)
    assert unc.rank == params.size - 1 and unc.condition == np.inf
    (group,) = unc.unidentified  # y is the twist (ω, v): y[1] is a rotation component
    assert sorted(group) == ["lights[1].intensity", "model.rotation"]
    (w,) = unc.warnings
    assert isinstance(w, ft.IdentifiabilityWarning)
    assert f"{group[0]} and {group[1]} separately" in str(w) and "rank 6 of 7" in str(w)
    # Nearly unidentifiable: a tiny difference between the columns, a huge condition number.
    J[:, 6] += 1e-4 * rng.standard_normal(400)
    unc = from_jacobian(params, params.y0(), r, J, 400.0)
    assert unc.rank == params.size and ft.uncertainty.CONDITION_LIMIT < unc.condition < np.inf
    assert "condition number" in str(unc.warnings[0])
    J[:, 6] = 0.0  # the intensity changes nothing (say, the light is behind the object)
    unc = from_jacobian(params, params.y0(), r, J, 400.0)
    assert unc.unidentified == (("lights[1].intensity",),)
    assert "not determine lights[1].intensity (changing it alone" in str(unc.warnings[0])
    assert unc.stderr[-1] == np.inf and np.all(np.isfinite(unc.stderr[:-1]))
    J[:, 6] = rng.standard_normal(400)  # independent: silent
    unc = from_jacobian(params, params.y0(), r, J, 400.0)
    assert unc.warnings == () and unc.unidentified == () and unc.condition < 10


def test_spatial_errors_match_the_scatter_of_estimates_under_correlated_noise(two_intensities):
    # Smooth Jacobian columns (a constant and a ramp) over a 48² image; residuals = white
    # noise, or white noise smoothed by a 5x5 box (correlated like a misfit). Over many
    # draws, the scatter of the least-squares estimates is what stderr_spatial says; the
    # plain stderr is right for white noise and ~5x too small for the correlated noise.
    params = two_intensities
    xx = np.mgrid[0:SIZE, 0:SIZE][1] / SIZE
    J = np.stack([np.ones(SIZE * SIZE), (xx - 0.5).ravel()], axis=1)
    A = np.linalg.pinv(J)
    _, G = ft.uncertainty.user_jacobian(params, params.y0())  # y -> user units (intensities)
    layout = ((0, SIZE, SIZE, 1),)
    rng = np.random.default_rng(1)
    for smooth, expected in ((1, 1.0), (5, 5.0)):
        estimates, plain, spatial = [], [], []
        for _ in range(150):
            noise = _box(rng.standard_normal((SIZE + smooth - 1,) * 2), smooth) / smooth
            r = noise.ravel()
            unc = from_jacobian(params, params.y0(), r, J, float(r.size), layout=layout)
            estimates.append(G @ A @ r)  # the estimate's deviation from the truth (y = 0)
            plain.append(unc.stderr)
            spatial.append(unc.stderr_spatial)
        scatter = np.std(estimates, axis=0)
        assert np.all(np.abs(np.median(spatial, axis=0) / scatter - 1) < 0.35), smooth
        assert np.all(np.abs(scatter / np.median(plain, axis=0) / expected - 1) < 0.35), smooth
        if smooth == 1:
            assert all(not isinstance(w, ft.NoiseModelWarning) for w in unc.warnings)
        else:
            assert isinstance(unc.warnings[-1], ft.NoiseModelWarning)
            assert unc.stderr_factor > 3 and "too small" in str(unc.warnings[-1])


# ------------------------------------------------------------------ through real fits


def test_kd_and_a_light_intensity_are_not_identifiable_without_specular():
    spec = default_spec(24)
    spec = dataclasses.replace(spec, material=dataclasses.replace(spec.material, ks=0.0))
    _, settings, scene = params_for(spec, "material.kd")
    free = [ft.Free(lambda s: s.material.kd, ft.Logit),
            ft.Free(lambda s: s.lights[1].intensity, ft.LogScale),
            ft.Free(lambda s: s.lights[0].intensity, ft.LogScale)]
    truth = dataclasses.replace(scene, lights=(scene.lights[0], dataclasses.replace(
        scene.lights[1], intensity=jnp.asarray(0.8, scene.lights[1].intensity.dtype))))
    params = ft.Params.create(truth, free)
    objective = ft.Objective.create(params, None, settings)
    target = ft.render_views(objective, params.y0())[0][..., :3]
    target = np.round(np.clip(target, 0, 1) * 255).astype(np.uint8)
    with pytest.warns(ft.IdentifiabilityWarning,
                      match=r"(material\.kd and lights\[1\]\.intensity|lights\[1\]\.intensity "
                            r"and material\.kd) separately"):
        result = ft.fit(scene, [target], free, ft.make_solver("lm"), settings=settings,
                        steps=15, progress=False)
    assert result.uncertainty.unidentified in ((("material.kd", "lights[1].intensity"),),
                                                (("lights[1].intensity", "material.kd"),))
    se = result.stderr()
    assert se["material.kd"] == np.inf and se["lights[1].intensity"] == np.inf
    assert np.isfinite(se["lights[0].intensity"])  # the ambient light is determined
    assert [type(w) for w in result.warnings] == [ft.IdentifiabilityWarning]


@pytest.fixture(scope="module")
def light_fit():
    params, objective = light_problem()
    y_true = np.array([0.1, -0.15, 0.2, 0.05, -0.1])
    image = ft.render_views(objective, y_true)[0][..., :3]

    def fit(target, seed=0):
        y0 = y_true + np.random.default_rng(seed).normal(0, 0.05, params.size)
        return ft.fit_objective(objective.with_targets([target]), steps=30, y0=y0,
                                solver=ft.make_solver("lm", rtol=1e-10, atol=1e-12),
                                patience=30, frame_every=0, progress=False)

    return params, image, y_true, fit


def test_a_well_posed_synthetic_fit_is_silent(light_fit):
    params, image, _, fit = light_fit
    rng = np.random.default_rng(2)
    targets = {"8-bit": np.round(np.clip(image, 0, 1) * 255).astype(np.uint8),
               "16-bit": np.round(np.clip(image, 0, 1) * 65535).astype(np.uint16),
               "noisy 8-bit": np.round(np.clip(image + rng.normal(0, 0.01, image.shape), 0, 1)
                                       * 255).astype(np.uint8),
               "float": image + rng.normal(0, 0.01, image.shape)}
    for kind, target in targets.items():
        with warnings.catch_warnings():
            warnings.simplefilter("error", ft.FitWarning)
            result = fit(target)
        unc = result.uncertainty
        assert result.warnings == () and unc.unidentified == (), kind
        assert unc.rank == params.size and unc.condition < 1e4, kind
        assert unc.stderr_factor < ft.uncertainty.FACTOR_LIMIT, (kind, unc.stderr_factor)


def test_model_misfit_warns_that_the_errors_are_too_small_and_says_by_how_much(light_fit):
    _, image, y_true, fit = light_fit
    # A smooth shading error (10 % brighter at the right, 10 % darker at the left), which no
    # light of the model produces: the residuals are misfit, not noise.
    ramp = np.linspace(-0.1, 0.1, image.shape[1])[None, :, None]
    target = np.round(np.clip(image * (1 + ramp), 0, 1) * 255).astype(np.uint8)
    with pytest.warns(ft.NoiseModelWarning, match=r"likely about \d+(\.\d)?x too small"):
        result = fit(target)
    unc = result.uncertainty
    truth = result.values(y_true)
    error = np.abs([result.values()[k] - truth[k] for k in truth])
    assert unc.stderr_factor > 3 and f"{unc.stderr_factor:.1f}x" in str(result.warnings[0])
    # The plain errors are far too small for the misfit; the spatial ones much less so (a
    # misfit smooth across the whole image is a bias beyond any local correlation, so
    # they still understate it: the warning says "or more").
    assert np.max(error / unc.stderr) > 10
    assert np.max(error / unc.stderr_spatial) < np.max(error / unc.stderr) / 3


@pytest.mark.slow
def test_on_a_real_photo_the_warning_fires_and_the_spatial_errors_cover_the_error(shared_dir):
    # DiLiGenT ball, photo 001 (16-bit linear): a Lambertian sphere under one directional
    # light, direction and albedo colour free, saturated and shadowed pixels masked out. The
    # residuals are misfit (the ball is shiny), so the plain standard errors are many times
    # too small against the calibrated direction; the warning says so.
    import json

    import diffrast as dr

    folder = shared_dir / "datasets" / "diligent_ball"
    if not folder.is_dir():
        pytest.skip("../shared/datasets/diligent_ball is not present")
    sphere = json.loads((folder / "meta.json").read_text())["sphere_fit_from_normal_gt"]
    true_direction = np.loadtxt(folder / "light_directions.txt")[0]
    intensity = np.loadtxt(folder / "light_intensities.txt")[0]
    name = (folder / "filenames.txt").read_text().split()[0]
    image = dr.load_image_levels(folder / "images" / name)[..., :3].astype(np.float64)
    rgb = image / 65535 / intensity
    mask = ((dr.load_image_levels(folder / "mask.png")[..., 0] > 127)
            & ~(image >= 65535).any(-1) & (rgb.sum(-1) > 0.02 * rgb.max()))
    rgb = np.clip(rgb / np.percentile(rgb[mask], 99.5) * 0.9, 0, 1)
    size = image.shape[0]
    centre = jnp.array([sphere["cx_col"] + 0.5 - size / 2, size / 2 - sphere["cy_row"] - 0.5,
                        0.0])
    ball = dr.icosphere(5, sphere["radius_px"], dtype=jnp.float64)
    camera = dr.OrthographicCamera(jnp.array([0.0, 0.0, 500.0]), jnp.zeros(3),
                                   height_world=float(size), near=1.0, far=1000.0,
                                   width=size, height=size)
    light = dr.DirectionalLight(jnp.asarray(true_direction + np.array([0.1, -0.05, 0.0])))
    scene = dr.Scene(dr.Mesh(ball.vertices + centre, ball.faces), camera, (light,),
                     dr.Material(color=(0.5, 0.5, 0.5), ka=0.0, kd=1.0, ks=0.0))
    free = [ft.Free(lambda s: s.lights[0].direction, ft.UnitDirection),
            ft.Free(lambda s: s.material.color, ft.Logit)]
    with pytest.warns(ft.NoiseModelWarning, match="too small"):
        result = ft.fit(scene, [ft.Target(rgb, mask=mask.astype(np.float64), levels=65535)],
                        free, ft.make_solver("lm"), loss=ft.LossConfig(silhouette_weight=0.0),
                        settings=dr.RenderSettings(mode="hard", shading="phong"), steps=30,
                        progress=False)
    estimate = result.estimates["lights[0].direction"]
    error = np.abs(estimate.value / np.linalg.norm(estimate.value) - true_direction)
    unc = result.uncertainty
    assert np.degrees(np.arccos(estimate.value @ true_direction /
                                np.linalg.norm(estimate.value))) < 1.5  # a good fit, yet ...
    assert np.max(error / estimate.stderr) > 5  # ... its plain errors are far too small
    assert unc.stderr_factor > 5
    assert np.max(error / unc.stderr_spatial[:3]) < 3
