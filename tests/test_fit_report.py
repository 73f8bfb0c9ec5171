"""Report images a user can read: the display mapping (exposure, gamma) of comparison.png and
progress.gif, which makes linear (16-bit) data visible and never touches the fit."""

import numpy as np
import pytest

from fitting.app import report


def test_display_is_exposure_then_clip_then_gamma():
    x = np.array([[[0.0, 0.01, 0.1], [0.2, 0.5, 1.0]]])
    np.testing.assert_array_equal(report.display(x), x)  # (1, 1): as is
    np.testing.assert_allclose(report.display(x, 4.0, 2.2),
                               np.clip(4 * x, 0, 1) ** (1 / 2.2), rtol=1e-12)
    np.testing.assert_allclose(report.display(np.array([[[255, 0, 51]]], np.uint8), 2.0),
                               [[[1.0, 0.0, 0.4]]])
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="exposure"):
            report.display(x, bad)
        with pytest.raises(ValueError, match="gamma"):
            report.display(x, 1.0, bad)


def test_auto_exposure_maps_the_99th_percentile_to_one():
    rng = np.random.default_rng(0)
    dark = rng.uniform(0, 0.2, (32, 32, 3))
    e = report.auto_exposure([dark, dark[::-1]])
    assert e == pytest.approx(1 / np.percentile(dark, 99), rel=1e-3)
    assert np.mean(report.display(dark, e) >= 1.0) == pytest.approx(0.01, abs=0.005)
    assert report.auto_exposure(np.zeros((4, 4, 3))) == 1.0  # nothing to scale
    assert report.auto_exposure(np.full((4, 4, 3), 255, np.uint8)) == pytest.approx(1.0)


def test_a_dark_linear_comparison_is_visible_with_the_display_mapping():
    rng = np.random.default_rng(1)
    target = rng.uniform(0, 0.05, (16, 16, 3))  # a linear photo: 5 % of full scale
    fitted = target * 1.1
    plain = report.comparison(target, target, fitted)
    e = report.auto_exposure(target)
    shown = report.comparison(target, target, fitted, exposure=e, gamma=2.2)
    # The target panel (left, below the label strip) is dark as is and bright when mapped.
    panel = lambda img, top: img[top:top + 128, :128].mean() / 255
    assert panel(plain, 16) < 0.05
    assert panel(shown, 28) > 0.6
    assert shown.shape[0] == plain.shape[0] + 12  # one more label line says how it is shown
