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
