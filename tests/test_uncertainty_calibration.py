"""Standard errors are honest: seeded synthetic light fits to 8-bit, 16-bit and noisy targets.

Each fit recovers the ambient intensity and a point light's position and intensity from a
target rendered by diffrast at a random true point and then rounded to 8 or 16 bits (and,
in the third group, with Gaussian noise of σ = 0.01 added before rounding). Over all fits and
parameters, `|fitted − true| / stderr < 3` must hold in at least 95 % of the cases; and the
errors must not be grossly overstated either (median ratio above 0.2), so an infinitely
cautious estimate cannot pass. Before the rounding term of `fitting.uncertainty`, the plain
`s²(JᵀJ)⁻¹` estimate was several standard errors off for many 8-bit fits.
"""

import numpy as np
import pytest

import fitting as ft

from helpers import light_problem

SEEDS = 50


def _target(image, kind, rng):
    if kind == "16-bit":
        return ft.Target(np.round(np.clip(image, 0, 1) * 65535).astype(np.uint16))
    if kind == "noisy 8-bit":
        image = image + rng.normal(0, 0.01, image.shape)
    return ft.Target(np.round(np.clip(image, 0, 1) * 255).astype(np.uint8))


@pytest.mark.slow
def test_standard_errors_are_calibrated_for_quantised_and_noisy_targets():
    params, objective = light_problem()
    ratios = {"8-bit": [], "16-bit": [], "noisy 8-bit": []}
    seed, fits = 0, 0
    while fits < SEEDS:
        rng = np.random.default_rng(seed)
        seed += 1
        y_true = rng.normal(0, 0.15, params.size)
        image = ft.render_views(objective, y_true)[0][..., :3]
        if image.max() >= 0.999:  # saturated pixels (clipped by the renderer): another seed
            continue
        fits += 1
        for kind in ratios:
            target = _target(image, kind, rng)
            assert round(1 / float(target.step)) == (65535 if kind == "16-bit" else 255)
            result = ft.fit_objective(
                objective.with_targets([target]), steps=30,
                y0=y_true + rng.normal(0, 0.05, params.size),
                solver=ft.make_solver("lm", rtol=1e-10, atol=1e-12), patience=30,
                frame_every=0, progress=False)
            truth = result.values(y_true)
            err = np.array([result.values()[k] - truth[k] for k in truth])
            se = np.array([result.stderr()[k] for k in truth])
            assert np.all(np.isfinite(se)) and np.all(se > 0)
            ratios[kind].append(np.abs(err) / se)
    assert seed < 2 * SEEDS
    for kind, r in ratios.items():
        r = np.concatenate(r)
        assert np.mean(r < 3) >= 0.95, (kind, np.mean(r < 3))
        assert np.median(r) > 0.2, (kind, np.median(r))


def test_integer_targets_carry_their_levels():
    t8 = ft.Target(np.full((2, 2, 3), 255, np.uint8))
    t16 = ft.Target(np.full((2, 2, 4), 65535, np.uint16))
    tf = ft.Target(np.ones((2, 2, 3), np.float32))
    assert float(t8.step) == pytest.approx(1 / 255) and float(t8.rgb.max()) == 1.0
    assert float(t16.step) == pytest.approx(1 / 65535) and t16.mask is not None
    assert float(tf.step) == 0.0
    assert float(ft.Target(np.ones((2, 2, 3)), levels=255).step) == pytest.approx(1 / 255)
    with pytest.raises(ValueError, match="levels"):
        ft.Target(np.ones((2, 2, 3)), levels=-1)
    with pytest.raises(ValueError, match="uint8 or uint16"):
        ft.Target(np.ones((2, 2, 3), np.int64))
