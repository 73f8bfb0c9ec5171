"""Cameras: look-at, pose, orthographic, OpenCV interop (pixel conventions), projection."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import diffrast as dr
from diffrast import transforms as tf


def _opencv_project(K, R, t, X):
    x = (R @ X.T).T + t
    uv = (K @ x.T).T
    return uv[:, :2] / uv[:, 2:]


def test_from_opencv_projects_like_opencv():
    rng = np.random.default_rng(0)
    K = np.array([[572.4, 0.3, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
    R = Rotation.from_rotvec([0.2, -0.4, 0.1]).as_matrix()
    t = np.array([0.05, -0.1, 1.2])
    cam = dr.Camera.from_opencv(K, R, t, width=640, height=480, near=0.1, far=10.0)
    X = rng.normal(size=(20, 3)) * 0.1
    uv = _opencv_project(K, R, t, X)
    win = np.asarray(dr.project(cam, jnp.asarray(X)))
    # Window (origin bottom-left, centres at +0.5) → image coordinates → OpenCV pixels.
    x_img = win[:, 0]
    y_img = 480 - win[:, 1]
    np.testing.assert_allclose(x_img - 0.5, uv[:, 0], atol=1e-9)
    np.testing.assert_allclose(y_img - 0.5, uv[:, 1], atol=1e-9)
    # Depth: eye-space z is −(OpenCV z).
    eye_z = (np.asarray(cam.view) @ np.c_[X, np.ones(20)].T)[2]
    np.testing.assert_allclose(-eye_z, ((R @ X.T).T + t)[:, 2], atol=1e-12)


def test_opencv_round_trip():
    K = np.array([[500.0, 0.0, 319.5], [0.0, 510.0, 250.0], [0.0, 0.0, 1.0]])
    R = Rotation.from_rotvec([0.3, 0.2, -0.5]).as_matrix()
    t = np.array([0.1, 0.2, 2.0])
    cam = dr.Camera.from_opencv(K, R, t, width=640, height=480)
    K2, R2, t2 = cam.to_opencv()
    np.testing.assert_allclose(K2, K, atol=1e-9)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, t, atol=1e-12)


def test_opencv_pixel_lands_on_its_pixel():
    # A point that OpenCV projects to pixel (u, v) = (5, 2) is rendered in image row 2, col 5.
    K = np.array([[20.0, 0, 7.5], [0, 20.0, 5.5], [0, 0, 1.0]])
    cam = dr.Camera.from_opencv(K, np.eye(3), np.zeros(3), width=16, height=12)
    u, v, z = 5.0, 2.0, 2.0
    centre = np.array([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])
    d = 0.02
    tri = np.array([centre + [-d, -d, 0], centre + [0, d, 0], centre + [d, -d, 0]])
    # OpenCV y is down, so this triangle is counter-clockwise as seen by the GL camera.
    mesh = dr.Mesh(vertices=jnp.asarray(tri), faces=jnp.array([[0, 1, 2]]))
    scene = dr.Scene(mesh, cam, (dr.AmbientLight(),), dr.Material())
    out = dr.render(scene, dr.RenderSettings(mode="hard", cull_backfaces=False))
    assert np.argwhere(np.asarray(out.alpha) > 0).tolist() == [[2, 5]]


def test_look_at_eye_and_pose():
    eye = jnp.array([1.0, 2.0, 3.0])
    cam = dr.Camera.look_at(eye, jnp.array([0.0, 0.5, 0.0]), width=32, height=24)
    np.testing.assert_allclose(cam.eye, eye, atol=1e-12)
    pose = tf.invert_affine(cam.view)
    cam2 = dr.Camera.from_pose(pose, width=32, height=24)
    np.testing.assert_allclose(cam2.view, cam.view, atol=1e-12)
    np.testing.assert_allclose(cam2.projection, cam.projection, atol=1e-12)
    # The target projects to the image centre.
    win = np.asarray(dr.project(cam, jnp.array([[0.0, 0.5, 0.0]])))
    np.testing.assert_allclose(win[0, :2], [16.0, 12.0], atol=1e-9)


def test_orthographic_spans_height_world():
    cam = dr.Camera.orthographic_look_at(jnp.array([0.0, 0.0, 5.0]), jnp.zeros(3),
                                         height_world=4.0, width=40, height=20)
    win = np.asarray(dr.project(cam, jnp.array([[0.0, 2.0, 0.0], [4.0, -2.0, 1.0]])))
    np.testing.assert_allclose(win[:, :2], [[20.0, 20.0], [40.0, 0.0]], atol=1e-9)


def test_bad_camera_arguments_are_named():
    with pytest.raises(ValueError, match="width"):
        dr.Camera.look_at(jnp.ones(3), jnp.zeros(3), width=0)
    with pytest.raises(ValueError, match="near"):
        dr.Camera.look_at(jnp.ones(3), jnp.zeros(3), near=-1.0)
    with pytest.raises(ValueError, match="far"):
        dr.Camera.look_at(jnp.ones(3), jnp.zeros(3), near=1.0, far=0.5)
    with pytest.raises(ValueError, match="fov_y"):
        dr.Camera.look_at(jnp.ones(3), jnp.zeros(3), fov_y=200.0)
    with pytest.raises(ValueError, match="K"):
        dr.Camera.from_opencv(np.eye(2), np.eye(3), np.zeros(3), width=4, height=4)


def _cameras():
    K = np.array([[300.0, 0.7, 61.0], [0.0, 310.0, 52.0], [0.0, 0.0, 1.0]])
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    t = np.array([0.1, -0.2, 2.5])
    eye, target = np.array([1.0, 2.0, 3.0]), np.array([0.2, -0.1, 0.3])
    pose = np.asarray(tf.invert_affine(dr.Camera.look_at(eye, target).view))
    return {
        "look_at": dr.Camera.look_at(eye, target),
        "orthographic_look_at": dr.Camera.orthographic_look_at(eye, target, height_world=3.0),
        "from_opencv": dr.Camera.from_opencv(K, R, t, width=120, height=100),
        "from_pose": dr.Camera.from_pose(pose),
        "PerspectiveCamera": dr.PerspectiveCamera(eye, target, fov_y=30.0),
        "OrthographicCamera": dr.OrthographicCamera(eye, target, height_world=2.0),
        "OpenCVCamera": dr.OpenCVCamera.from_K(K, R, t, width=120, height=100),
        "in_pixels": dr.OrthographicCamera.in_pixels(182, 160, principal=(90.87, 80.2)),
    }


@pytest.mark.parametrize("name", list(_cameras()))
def test_viewer_matches_numpy(name):
    """`camera.viewer` (cofactors of the projection) against `viewer_np` (the inverse view's
    origin or +z axis, chosen from the projection's last row) for every camera kind."""
    from numpy_reference import viewer_np

    cam = _cameras()[name]
    np.testing.assert_allclose(cam.viewer, viewer_np(cam.view, cam.projection), atol=1e-12)
    if "rtho" in name or name == "in_pixels":
        assert float(cam.viewer[3]) == 0.0  # exactly: the shading's direction test
    else:
        np.testing.assert_allclose(cam.viewer[:3], cam.eye, atol=1e-12)


def test_viewer_derivatives_are_finite_and_correct():
    """The viewer of an orthographic camera is the unit direction towards the eye: its
    Jacobian with respect to `eye` is that of `normalize(eye − target)` (no NaN from the
    vanishing cofactors)."""
    import jax

    target = jnp.array([0.2, -0.1, 0.3])

    def viewer(eye):
        return dr.OrthographicCamera(eye, target, height_world=2.0).viewer

    eye = jnp.array([1.0, 2.0, 3.0])
    J = np.asarray(jax.jacfwd(viewer)(eye))
    Jr = np.asarray(jax.jacrev(viewer)(eye))
    d = np.asarray(eye - target)
    n = np.linalg.norm(d)
    expected = (np.eye(3) - np.outer(d, d) / n**2) / n
    np.testing.assert_allclose(J[:3], expected, atol=1e-12)
    np.testing.assert_allclose(Jr[:3], expected, atol=1e-12)
    np.testing.assert_array_equal(J[3], 0.0)


def test_in_pixels_maps_the_photometric_stereo_frame():
    """World `(col − cx, cy − row, z)` lands on the centre of pixel `(row, col)` at any z
    between the clip planes, and the viewer looks along −z from +z."""
    cam = dr.OrthographicCamera.in_pixels(40, 30, principal=(12.3, 20.7))
    rows, cols = np.array([0, 5, 29, 17]), np.array([0, 39, 3, 12])
    z = np.array([-30.0, 0.0, 12.0, 39.0])
    points = np.stack([cols - 12.3, 20.7 - rows, z], axis=1)
    win = np.asarray(dr.project(cam, jnp.asarray(points)))
    np.testing.assert_allclose(win[:, 0], cols + 0.5, atol=1e-9)
    np.testing.assert_allclose(win[:, 1], 30 - rows - 0.5, atol=1e-9)
    assert np.all((win[:, 2] > 0) & (win[:, 2] < 1))
    np.testing.assert_allclose(cam.viewer, [0.0, 0.0, 1.0, 0.0], atol=1e-15)
    with pytest.raises(ValueError, match="depth"):
        dr.OrthographicCamera.in_pixels(40, 30, depth=0.0)


@pytest.mark.parametrize("name", list(_cameras()))
def test_downscaled_divides_window_coordinates(name):
    """`camera.downscaled(f)`: the same view on a grid `f` times coarser — every point's
    window x, y divide by `f`, its depth is unchanged, the type is kept."""
    cam = _cameras()[name]
    X = jnp.asarray(np.random.default_rng(2).normal(0.0, 0.4, (25, 3)))
    for f in (2, 5) if cam.width % 5 == 0 and cam.height % 5 == 0 else (2,):
        small = cam.downscaled(f)
        assert type(small) is type(cam)
        assert (small.width, small.height) == (cam.width // f, cam.height // f)
        full, coarse = np.asarray(dr.project(cam, X)), np.asarray(dr.project(small, X))
        np.testing.assert_allclose(coarse[:, :2], full[:, :2] / f, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(coarse[:, 2], full[:, 2], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(small.viewer, cam.viewer, atol=1e-12)


@pytest.mark.slow  # two render programs: kept out of the fast subset's budget
def test_downscaled_render_samples_the_block_centres():
    """With an odd factor a coarse pixel's centre is the centre pixel of its block: the hard
    render on the grid 3× coarser is the full render's every third pixel (rows and columns
    1, 4, 7, …), here through an OpenCV camera, whose intrinsics the coarser grid rescales."""
    K = np.array([[62.0, 0.4, 23.2], [0.0, 59.0, 17.9], [0.0, 0.0, 1.0]])
    R = Rotation.from_rotvec([0.2, -0.3, 0.1]).as_matrix()
    cam = dr.OpenCVCamera.from_K(K, R, np.array([0.05, -0.02, 3.0]), width=48, height=36)
    scene = dr.Scene(dr.default_object(dtype=jnp.float64), cam,
                     (dr.AmbientLight(intensity=0.3), dr.PointLight(jnp.array([2.0, 3.0, 4.0]))),
                     dr.Material())
    settings = dr.RenderSettings(mode="hard")
    full = dr.render(scene, settings)
    coarse = dr.render(dr.Scene(scene.mesh, cam.downscaled(3), scene.lights, scene.material),
                       settings)
    assert coarse.rgb.shape == (12, 16, 3)
    np.testing.assert_array_equal(coarse.alpha, full.alpha[1::3, 1::3])
    assert 0.2 < float(coarse.alpha.mean()) < 0.9  # the object covers part of the image
    np.testing.assert_allclose(coarse.rgb, full.rgb[1::3, 1::3], atol=1e-10)


def test_downscaled_refuses_a_factor_that_does_not_divide_the_size():
    cam = dr.PerspectiveCamera(np.ones(3), np.zeros(3), width=30, height=20)
    for bad in (0, -2, True):
        with pytest.raises(ValueError, match="positive int"):
            cam.downscaled(bad)
    with pytest.raises(ValueError, match="30x20 is not divisible by 3"):
        cam.downscaled(3)
    assert cam.downscaled(1) == cam
