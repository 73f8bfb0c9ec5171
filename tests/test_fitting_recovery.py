"""Recovery of pose, point light and material from synthetic targets (soft mode, float64).

One problem structure is shared by every test here (so the compiled solver step is reused):
the built-in asymmetric object at 48x48, soft mode, free = pose (6) + light[1].position (3) +
ka, kd, ks, shininess (4), RGB targets (no mask), plain per-pixel residuals (independent
pixels, so the standard errors are exact for the linearised model).
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import diffrast as dr
import fitting as ft
from helpers import params_for
from diffrast import scene_file as sf

pytestmark = pytest.mark.slow  # end-to-end fits (the solvers' own checks: test_fitting_solvers)

SIZE = 48
OBJECT_SIZE = 1.9  # the default object's diameter
FREE = "pose,light[1].position,material"


@pytest.fixture(scope="module")
def problem():
    spec = sf.with_overrides(sf.default_scene(), width=SIZE, height=SIZE, mode="soft")
    params, _, base = params_for(spec, FREE, dtype=jnp.float64)
    pose0 = np.asarray(base.model)
    initial = {"model": ft.synthetic.perturb_pose(pose0, 20.0, axis=(0.6, -0.5, 0.62),
                                                 shift=0.10 * OBJECT_SIZE * np.array(
                                                     [0.7, -0.5, 0.5]) / math.sqrt(0.99)),
               "lights[1].position": np.array([2.2, 3.4, 3.9]),
               "material.ka": 0.2, "material.kd": 0.5, "material.ks": 0.25,
               "material.shininess": 16.0}
    y_init = np.asarray(params.inverse(initial))
    settings = dr.RenderSettings(mode="soft", shading="phong", sigma=1e-4, gamma=1e-3)
    objective = ft.Objective.create(params, [np.zeros((SIZE, SIZE, 3))], settings,
                                    y=np.stack([params.y0(), y_init]))
    target = ft.synthesize(objective, None, params.y0())[0][..., :3]  # truth: y = 0
    return params, objective.with_targets([target]), y_init, target


def _errors(params, y, y_true):
    v, t = params.values(jnp.asarray(y)), params.values(jnp.asarray(y_true))
    deg, dist = ft.synthetic.pose_error(v["model"], t["model"])
    light = float(np.linalg.norm(np.asarray(v["lights[1].position"] - t["lights[1].position"])))
    material = {k: abs(float(v[k] - t[k])) / float(t[k])
                for k in ("material.ka", "material.kd", "material.ks", "material.shininess")}
    return deg, dist, light, material


def test_noise_free_recovery_of_pose_light_and_material(problem):
    params, objective, y_init, _ = problem
    deg0, dist0, light0, _ = _errors(params, y_init, params.y0())
    assert deg0 == pytest.approx(20.0) and dist0 == pytest.approx(0.19, rel=1e-6)
    result = ft.fit_objective(objective, steps=40, y0=y_init, patience=6,
                              loss_rtol=1e-14,
                    uncertainty=False, progress=False)
    deg, dist, light, material = _errors(params, result.y, params.y0())
    assert deg < 0.1, f"rotation error {deg} deg"
    assert dist < 1e-3 * OBJECT_SIZE, f"translation error {dist}"
    assert light < 1e-3 * OBJECT_SIZE, f"light position error {light}"
    assert max(material.values()) < 0.01, material
    assert result.loss < 1e-6 * result.initial_loss
    assert result.losses[0] == pytest.approx(result.initial_loss)
    assert len(result.frames) == len(result.losses) and result.frames[0].dtype == np.uint8


def test_errors_with_pixel_noise_are_within_three_standard_errors(problem):
    params, objective, _, target = problem
    noisy = ft.synthetic.add_noise(target, 0.01, seed=3)
    result = ft.fit_objective(objective.with_targets([noisy]), steps=12, patience=3,
                    progress=False)  # start at the truth: the noisy optimum is close to it
    unc = result.uncertainty
    assert unc.rank == params.size
    assert unc.s2 == pytest.approx(1e-4, rel=0.05)  # s² estimates the pixel noise variance
    err = np.asarray(list(result.values().values())) - np.asarray(
        list(result.values(np.zeros(params.size)).values()))
    z = err / unc.stderr
    assert np.all(np.isfinite(unc.stderr)) and np.all(unc.stderr > 0)
    assert np.all(np.abs(z) < 3), dict(zip(unc.labels, np.round(z, 2)))
    assert 0.1 < float(np.mean(z**2)) < 3.0  # the standard errors are the right size


def test_steps_and_annealing_do_not_recompile(problem):
    params, objective, y_init, _ = problem
    ft.fit_objective(objective, steps=2, y0=y_init, uncertainty=False, progress=False)
    before = ft.trace_count()
    schedule = [(1e-4, 1e-3, 2), (5e-5, 3e-4, 2)]  # σ, γ are array leaves
    result = ft.fit_objective(objective, schedule=schedule, y0=y_init, uncertainty=False,
                              progress=False)
    assert ft.trace_count() == before
    assert result.stage_ends == [2, 4] and len(result.losses) == 4
