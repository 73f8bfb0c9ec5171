"""`fitting.starts`: evenly spread multi-start rotations (`rotation_starts`, checked with
scipy's rotations) and the pose fit's start rows built from them (`pose_starts`)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import fitting as ft
from fitting.starts import pose_starts, rotation_starts
from helpers import default_spec, params_for


def _nearest_deg(draws: Rotation, rotvecs: np.ndarray) -> np.ndarray:
    """Each draw's angle to the nearest rotation of `rotvecs` (scipy's geodesic distance)."""
    return np.min([np.degrees((draws * Rotation.from_rotvec(v).inv()).magnitude())
                   for v in rotvecs], axis=0)


def test_the_formula_against_scipys_quaternions():
    # The spiral's quaternions (Alexa 2022) written out here, converted by scipy.
    n = 50
    s = np.arange(n - 1) + 0.5
    t = s / (n - 1)
    psi = np.real(max(r for r in np.roots([1, 0, 0, -1, -4]) if abs(r.imag) < 1e-12))
    a, b = 2 * np.pi * s / np.sqrt(2), 2 * np.pi * s / psi
    q = np.stack([np.sqrt(t) * np.sin(a), np.sqrt(t) * np.cos(a),
                  np.sqrt(1 - t) * np.sin(b), np.sqrt(1 - t) * np.cos(b)], 1)
    got = rotation_starts(n)
    assert got.shape == (n, 3) and got.dtype == np.float64
    np.testing.assert_array_equal(got[0], 0.0)  # the initial guess itself
    np.testing.assert_allclose(got[1:], Rotation.from_quat(q).as_rotvec(), atol=1e-12)
    assert np.all(np.linalg.norm(got, axis=1) <= np.pi + 1e-12)
    np.testing.assert_array_equal(rotation_starts(n), got)  # deterministic


def test_240_starts_cover_so3_as_documented():
    starts = rotation_starts(240)
    draws = Rotation.random(20_000, random_state=0)
    nearest = _nearest_deg(draws, starts)
    assert nearest.max() < 38.5  # the module's "within about 38°" (`--start-coverage`: 37.8°)
    assert np.mean(nearest < 30) > 0.96  # "98 % within 30°"
    # Evenly spread: no two starts closer than 18°, unlike random rotations.
    q = Rotation.from_rotvec(starts).as_quat()
    gap = np.degrees(2 * np.arccos(np.clip(np.abs(q @ q.T), -1, 1)))
    np.fill_diagonal(gap, np.inf)
    assert gap.min() > 18.0
    random_q = Rotation.random(240, random_state=0).as_quat()
    random_gap = np.degrees(2 * np.arccos(np.clip(np.abs(random_q @ random_q.T), -1, 1)))
    np.fill_diagonal(random_gap, np.inf)
    assert random_gap.min() < 10.0


def test_more_starts_cover_better_than_the_icosahedral_group():
    draws = Rotation.random(20_000, random_state=1)
    group = _nearest_deg(draws, Rotation.create_group("I").as_rotvec())
    ours = [_nearest_deg(draws, rotation_starts(n)) for n in (120, 240)]
    assert group.max() < 44.5  # the group's covering radius, 44.3°
    assert np.mean(ours[0] < 30) > np.mean(group < 30) + 0.2
    assert ours[1].max() < ours[0].max() < 48.0


def test_exported_and_validated():
    assert ft.starts.rotation_starts is rotation_starts
    np.testing.assert_array_equal(rotation_starts(1), np.zeros((1, 3)))
    assert rotation_starts(np.int64(3)).shape == (3, 3)
    for bad in (0, -2, 2.0, True, "8", None):
        with pytest.raises(ValueError, match=r"rotation_starts\(n=...\) must be a positive int"):
            rotation_starts(bad)


@pytest.mark.parametrize("free", ["pose,material", "material,pose.rotation"])
def test_pose_starts_rotate_the_initial_pose_about_the_object_origin(free):
    params, _, scene = params_for(default_spec(), free)
    ys = pose_starts(params, 5)
    assert ys.shape == (5, params.size) and ys.dtype == np.float64
    np.testing.assert_array_equal(ys[0], 0.0)  # the initial guess itself
    M0 = np.asarray(scene.model, np.float64)
    for y, w in zip(ys, rotation_starts(5)):
        values = params.values(y)
        M = np.asarray(values["model"], np.float64)
        expected = M0[:3, :3] @ Rotation.from_rotvec(w).as_matrix()  # P0 · exp(ω)
        np.testing.assert_allclose(M[:3, :3], expected, atol=1e-5)
        np.testing.assert_allclose(M[:3, 3], M0[:3, 3], atol=1e-6)  # about the origin
        for name, v in values.items():  # every other parameter at its initial value
            if name != "model":
                np.testing.assert_allclose(v, params.values(params.y0())[name], atol=1e-6)


@pytest.mark.parametrize("free, leaf, message", [
    ("material", None, "needs exactly one free pose that frees the rotation .*got none"),
    ("pose.translation", None, "got none"),
    ("pose", "camera", r"pose_starts\(leaf='camera'\): not a free pose .* those are: model"),
])
def test_pose_starts_refuse_what_has_no_rotation_to_start(free, leaf, message):
    params, _, _ = params_for(default_spec(), free)
    with pytest.raises(ValueError, match=message):
        pose_starts(params, 4, leaf=leaf)
