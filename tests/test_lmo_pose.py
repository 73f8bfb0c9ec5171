"""`examples/lmo_pose.py`: pose refinement on real LM-O photos (issue 13), its crop camera
and resampling against direct computations, and a few real instances when ../shared is there."""

import json
import os
import pathlib
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import diffrast as dr

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))
import lmo_pose


def test_crop_camera_maps_the_photo_pixels_onto_the_crop():
    """A point seen at photo pixel `(u, v)` (OpenCV: centres at integers) lands in the crop at
    `(u − x0 + 0.5)/s − 0.5` (`s = side/size`), through `diffrast.project` of the crop's
    camera, with the world in units of `scale` mm."""
    K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
    box, size, scale = (301.3, 270.8, 77.5), 96, 51.0
    rng = np.random.default_rng(0)
    p = rng.uniform([-30, -30, 900], [30, 30, 1100], (20, 3))  # mm, camera frame
    uv = (p[:, :2] / p[:, 2:]) @ K[:2, :2].T + K[:2, 2]
    s = box[2] / size
    expected = (uv - np.array(box[:2]) + 0.5) / s - 0.5
    camera = lmo_pose.crop_camera(K, box, size, scale)
    win = np.asarray(dr.project(camera, jnp.asarray(p / scale, jnp.float32)), np.float64)
    col, row = win[:, 0] - 0.5, size - win[:, 1] - 0.5  # window (bottom-left) -> image
    np.testing.assert_allclose(np.stack([col, row], 1), expected, atol=2e-3)


def test_resample_samples_the_crop_pixel_centres():
    """Resampling reproduces a linear ramp exactly at the crop's sample points
    `x0 + (j + 0.5)·s − 0.5`: bilinear for s < 1; for s > 1 after a box prefilter of width s
    that must be centred (an off-centre one shifts the crop); a constant stays constant."""
    H, W = 60, 80
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
    image = np.stack([cols, rows, 2 * cols + rows], -1)
    box, size = (10.3, 7.9, 40.0), 48
    out = lmo_pose.resample(image, box, size)
    s = box[2] / size
    c = box[0] + (np.arange(size) + 0.5) * s - 0.5
    r = box[1] + (np.arange(size) + 0.5) * s - 0.5
    np.testing.assert_allclose(out[..., 0], np.broadcast_to(c, (size, size)), atol=1e-9)
    np.testing.assert_allclose(out[..., 1], np.broadcast_to(r[:, None], (size, size)), atol=1e-9)
    flat = lmo_pose.resample(np.full((H, W, 3), 0.25), (5.0, 5.0, 50.0), 20)
    np.testing.assert_allclose(flat, 0.25, atol=1e-12)
    for side in (30.0, 41.0, 47.0):  # s = 1.5, 2.05, 2.35: the centred box keeps a ramp
        box, size = (12.2, 6.7, side), 20
        out = lmo_pose.resample(image, box, size)
        s = side / size
        c = box[0] + (np.arange(size) + 0.5) * s - 0.5
        r = box[1] + (np.arange(size) + 0.5) * s - 0.5
        np.testing.assert_allclose(out[..., 0], np.broadcast_to(c, (size, size)), atol=1e-9)
        np.testing.assert_allclose(out[..., 1], np.broadcast_to(r[:, None], (size, size)),
                                   atol=1e-9)


def test_pose_errors_against_brute_force():
    """ADD is the mean point distance; ADD-S the mean distance to the closest point (a loop);
    the rotation error is the angle of `Rᵀ R_gt`."""
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(50, 3)) * 40
    R_gt, t_gt = np.eye(3), np.array([0.0, 0.0, 1000.0])
    R = Rotation.from_rotvec([0.0, np.radians(7.0), 0.0]).as_matrix()
    t = t_gt + np.array([3.0, 0.0, 4.0])
    rot, trans, add = lmo_pose.pose_errors(R, t, R_gt, t_gt, pts, symmetric=False)
    a, b = pts @ R.T + t, pts @ R_gt.T + t_gt
    assert abs(rot - 7.0) < 1e-9 and abs(trans - 5.0) < 1e-12
    assert abs(add - np.mean(np.linalg.norm(a - b, axis=1))) < 1e-9
    _, _, adds = lmo_pose.pose_errors(R, t, R_gt, t_gt, pts, symmetric=True)
    brute = np.mean([min(np.linalg.norm(x - y) for y in b) for x in a])
    assert abs(adds - brute) < 1e-9 and adds <= add


def test_perturbation_is_ten_degrees_and_ten_mm():
    rng = np.random.default_rng(0)
    R0, t0 = np.eye(3), np.array([10.0, -20.0, 900.0])
    R, t = lmo_pose.perturb(R0, t0, rng)
    rot, trans, _ = lmo_pose.pose_errors(R, t, R0, t0, np.zeros((1, 3)), symmetric=False)
    assert abs(rot - 10.0) < 1e-9 and abs(trans - 10.0) < 1e-9


@pytest.mark.optimized  # runs long: see tests/conftest.py
@pytest.mark.slow
@pytest.mark.skipif(not (lmo_pose.DATA / "test" / "000002" / "scene_gt.json").is_file(),
                    reason="../shared/datasets/lmo_scene2_subset absent")
def test_lmo_pose_refinement_on_real_photos(tmp_path):
    """The example on two real instances of the cat (frames 3 and 47), as a user runs it
    (with its default prior on the start, `--prior-noise 3`), bounded by the figures
    achieved (2026-12-22): rotation 9.9° -> 5.0° and 9.9° -> 8.2°, ADD 6.1 and 9.5 mm of the
    15.5 mm threshold (10 % of the diameter), with the start's depth 6.1 and 10.0 mm."""
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    proc = subprocess.run([sys.executable, str(EXAMPLES / "lmo_pose.py"), "--objects", "6",
                           "--frames", "3,47", "-o", str(tmp_path)],
                          check=False, capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    result = json.loads((tmp_path / "results.json").read_text())
    rows = result["instances"]
    assert [(r["image"], r["name"]) for r in rows] == [(3, "cat"), (47, "cat")]
    for r in rows:
        assert abs(r["rot_deg"][0] - 9.9) < 0.1 and abs(r["trans_mm"][0] - 10.0) < 1e-6
        assert r["success"][1] and r["depth_kept"]["success"]
    assert rows[0]["rot_deg"][1] < 6.5 and rows[1]["rot_deg"][1] < 9.5  # the rotation is refined
    assert result["summary"]["add_success_after"] == 1.0


@pytest.mark.parametrize("argv", [["--prior-noise", "-1"], ["--prior-noise", "inf"],
                                  ["--size", "0"], ["--objects", "a,b"], ["--limit", "-2"]])
def test_bad_arguments_are_one_line_errors_with_exit_code_2(argv, capsys):
    with pytest.raises(SystemExit) as exit_:
        lmo_pose.main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(err) and ": error: argument --" in err[-1]


@pytest.mark.slow
@pytest.mark.skipif(not (lmo_pose.DATA / "test" / "000002" / "scene_gt.json").is_file(),
                    reason="../shared/datasets/lmo_scene2_subset absent")
def test_soft_silhouette_depth_bias_shrinks_with_sigma(tmp_path):
    """`benchmarks/silhouette_bias.py` at two σ: fitted from the true pose against its exact
    hard mask, the ape (frame 79) ends 26.4 mm too far at σ = 1e-4 and 1.3 mm at 1e-6
    (2026-12-22, 30 steps; README)."""
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    proc = subprocess.run([sys.executable, "-m", "benchmarks.silhouette_bias", "--sigmas",
                           "1e-4,1e-6", "--no-start", "-o", str(tmp_path)],
                          cwd=EXAMPLES.parent, check=False, capture_output=True, text=True,
                          timeout=600, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    rows = json.loads((tmp_path / "silhouette_bias.json").read_text())["rows"]
    assert [r["sigma"] for r in rows] == [1e-4, 1e-6]
    assert 18 < rows[0]["depth_mm"] < 35  # too far: the blurred silhouette is wider
    assert abs(rows[1]["depth_mm"]) < 4 and rows[1]["add_mm"] < 5
    assert (tmp_path / "silhouette_bias.md").read_text().count("\n| 1e-0") == 2


def test_silhouette_bias_refuses_bad_arguments(capsys):
    from benchmarks import silhouette_bias

    for argv in (["--sigmas", "0"], ["--sigmas", "1e-4,x"], ["--size", "0"]):
        with pytest.raises(SystemExit) as exit_:
            silhouette_bias.main(argv)
        assert exit_.value.code == 2
        assert ": error: argument --" in capsys.readouterr().err.strip().splitlines()[-1]
