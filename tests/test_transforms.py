"""diffrast.transforms against independent references.

References: hand-written NumPy matrices (the lecture's slides, the OpenGL/GLU man pages) and
`scipy.spatial.transform.Rotation` for axis-angle. Quaternion and rotation-vector tests
(diffrast.rotations) are in tests/test_rotations.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import unchecked
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

from diffrast import transforms as T

RNG = np.random.default_rng(0)
X, Y, Z = np.eye(3)


def close(a, b, atol=1e-12):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=atol)


def grads(f, *args, atol=1e-6, eps=1e-6):
    check_grads(f, args, order=1, modes=("fwd", "rev"), atol=atol, rtol=atol, eps=eps)


def homog(p):
    return np.append(p, 1.0)


def random_unit(n=3):
    v = RNG.normal(size=n)
    return v / np.linalg.norm(v)


# ------------------------------------------------------------------ lecture's basic matrices


def test_identity_and_dtype_argument():
    close(T.identity(), np.eye(4))
    assert T.identity().dtype == jnp.float32
    assert T.identity(jnp.float64).dtype == jnp.float64


def test_translate_and_scale_match_lecture_matrices():
    t = np.array([4.0, 2.0, -1.0])
    close(T.translate(t), [[1, 0, 0, 4], [0, 1, 0, 2], [0, 0, 1, -1], [0, 0, 0, 1]])
    close(T.translate(t) @ homog([1.0, 1.0, 1.0]), [5, 3, 0, 1])
    close(T.scale([0.5, 2.0, 3.0]), np.diag([0.5, 2.0, 3.0, 1.0]))
    close(T.scale(2.0), np.diag([2.0, 2.0, 2.0, 1.0]))


def lecture_rz(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def lecture_rx(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def lecture_ry(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])


@pytest.mark.parametrize("theta", [0.0, 0.3, -1.2, np.pi, 2.5])
def test_axis_rotations_match_lecture_matrices(theta):
    close(T.rotate_x(theta), lecture_rx(theta))
    close(T.rotate_y(theta), lecture_ry(theta))
    close(T.rotate_z(theta), lecture_rz(theta))


def test_rotation_direction_is_counter_clockwise():
    q = np.pi / 2
    close(T.rotate_z(q)[:3, :3] @ X, Y)  # x̂ → ŷ
    close(T.rotate_x(q)[:3, :3] @ Y, Z)  # ŷ → ẑ
    close(T.rotate_y(q)[:3, :3] @ Z, X)  # ẑ → x̂
    # The lecture's 2D derivation: (r cos φ, r sin φ) → (r cos(φ+θ), r sin(φ+θ)).
    r, phi, theta = 2.0, 0.4, 0.25
    p = homog([r * np.cos(phi), r * np.sin(phi), 0.0])
    close(T.rotate_z(theta) @ p, [r * np.cos(phi + theta), r * np.sin(phi + theta), 0, 1])
    for axis in (X, Y, Z):  # the generic rotate agrees with the per-axis ones
        close(T.rotate(axis, q), {0: T.rotate_x, 1: T.rotate_y, 2: T.rotate_z}[np.argmax(axis)](q))


def gl_rotate(axis, theta):
    """glRotate's matrix as written in its man page (axis normalised)."""
    x, y, z = np.asarray(axis) / np.linalg.norm(axis)
    c, s = np.cos(theta), np.sin(theta)
    return np.array(
        [
            [x * x * (1 - c) + c, x * y * (1 - c) - z * s, x * z * (1 - c) + y * s, 0],
            [y * x * (1 - c) + z * s, y * y * (1 - c) + c, y * z * (1 - c) - x * s, 0],
            [x * z * (1 - c) - y * s, y * z * (1 - c) + x * s, z * z * (1 - c) + c, 0],
            [0, 0, 0, 1],
        ]
    )


@pytest.mark.parametrize("seed", range(4))
def test_rotate_matches_gl_rotate_and_scipy(seed):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3) * 3.0  # not normalised: rotate normalises inside
    theta = rng.uniform(-np.pi, np.pi)
    close(T.rotate(axis, theta), gl_rotate(axis, theta))
    unit = axis / np.linalg.norm(axis)
    close(T.rotate(axis, theta)[:3, :3], Rotation.from_rotvec(theta * unit).as_matrix())



# ------------------------------------------------------------------ composition, inverses


def test_compose_and_trs_order_on_points():
    t, s = np.array([1.0, -2.0, 0.5]), np.array([2.0, 0.5, 3.0])
    R = Rotation.from_rotvec([0.2, 0.7, -0.4]).as_matrix()
    p = RNG.normal(size=3)
    M = T.trs(t, T.rotation_from_rotvec([0.2, 0.7, -0.4]), s)
    close(M @ homog(p), homog(t + R @ (s * p)))  # scale, then rotate, then translate
    close(T.trs(t, R, s), M)  # a [3, 3] rotation is accepted too
    A, B, C = (RNG.normal(size=(4, 4)) for _ in range(3))
    close(T.compose(A, B, C), A @ B @ C)
    close(T.compose(A), A)
    with pytest.raises(ValueError, match="compose"):
        T.compose()


def test_rotate_and_scale_about_a_point_keep_it_fixed():
    p, axis, theta = np.array([1.0, 2.0, -3.0]), np.array([0.3, -1.0, 0.4]), 0.8
    M = T.rotate_about(p, axis, theta)
    close(M @ homog(p), homog(p))
    close(M @ homog(p + 2.5 * axis), homog(p + 2.5 * axis))  # the whole axis line is fixed
    ref = T.translate(p) @ gl_rotate(axis, theta) @ T.translate(-p)
    close(M, ref)
    S = T.scale_about(p, [2.0, 3.0, 0.5])
    close(S @ homog(p), homog(p))
    close(S @ homog(p + X), homog(p + 2 * X))
    close(T.scale_about(p, 2.0) @ homog(p + Y + Z), homog(p + 2 * Y + 2 * Z))


def test_invert_affine():
    M = T.trs([1.0, 2.0, 3.0], T.rotate([1.0, 1.0, 0.0], 0.6), [2.0, 0.5, 1.5])
    close(T.invert_affine(M) @ M, np.eye(4))
    close(T.invert_affine(M), np.linalg.inv(np.asarray(M)))
    with pytest.raises(ValueError, match="affine"):
        T.invert_affine(T.perspective(1.0, 1.0, 0.1, 10.0))


def test_normal_matrix_keeps_normals_perpendicular_to_tangents():
    M = T.trs([0.3, 0.0, -1.0], T.rotate([0.2, 1.0, 0.5], 1.1), [3.0, 0.5, 1.2])
    A, N = np.asarray(M)[:3, :3], np.asarray(T.normal_matrix(M))
    close(N, np.linalg.inv(A).T)
    n = random_unit()
    tangents = np.cross(n, RNG.normal(size=(5, 3)))  # all perpendicular to n
    assert np.allclose(tangents @ n, 0)
    close((tangents @ A.T) @ (N @ n), np.zeros(5), atol=1e-12)
    close(T.normal_matrix(A), N)  # a [3, 3] input works too


def test_transform_points_vectors_homogeneous_and_divide():
    M = RNG.normal(size=(4, 4))
    M[3] = [0, 0, 0, 1]
    p = RNG.normal(size=(7, 3))
    ph = np.concatenate([p, np.ones((7, 1))], axis=1)
    close(T.transform_points(M, p), (ph @ M.T)[:, :3])
    close(T.transform_vectors(M, p), p @ M[:3, :3].T)
    P = np.asarray(T.perspective(1.0, 1.3, 0.5, 20.0))
    clip = T.transform_points_homogeneous(P, p)
    close(clip, ph @ P.T)
    close(T.perspective_divide(clip), (ph @ P.T)[:, :3] / (ph @ P.T)[:, 3:])


# ------------------------------------------------------------------ viewing transform


def glu_look_at(eye, center, up):
    """gluLookAt as written in its man page."""
    f = (center - eye) / np.linalg.norm(center - eye)
    s = np.cross(f, up / np.linalg.norm(up))
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    M = np.eye(4)
    M[0, :3], M[1, :3], M[2, :3] = s, u, -f
    return M @ np.asarray(T.translate(-eye))


LOOKS = [
    (np.array([3.0, 2.0, 5.0]), np.array([0.0, 0.5, 0.0]), np.array([0.0, 1.0, 0.0])),
    (np.array([-1.0, 4.0, 0.5]), np.array([1.0, -1.0, 2.0]), np.array([0.3, 0.2, 1.0])),
    (np.array([0.0, 0.0, 3.0]), np.zeros(3), np.array([0.0, 1.0, 0.0])),
]


@pytest.mark.parametrize("eye,target,up", LOOKS)
def test_look_at_basis_and_matrix(eye, target, up):
    u, v, n = (np.asarray(a) for a in T.look_at_basis(eye, target, up))
    B = np.stack([u, v, n])
    close(B @ B.T, np.eye(3))
    close(np.cross(u, v), n)  # right-handed
    close(n, (eye - target) / np.linalg.norm(eye - target))
    assert np.dot(v, up) > 0  # screen up leans towards the up vector
    M = np.asarray(T.look_at(eye, target, up))
    close(M, glu_look_at(eye, target, up))
    close(M @ homog(eye), [0, 0, 0, 1])  # Cop → origin
    close(M @ homog(target), [0, 0, -np.linalg.norm(target - eye), 1])  # target on −z
    # The lecture's M_view = R_view · T_view with rows u, v, n and T_view = T(−Cop).
    R_view = np.eye(4)
    R_view[:3, :3] = B
    close(M, R_view @ np.asarray(T.translate(-eye)))


@pytest.mark.parametrize("up", [np.array([0.0, 1.0, 0.0]), np.array([0.0, -2.0, 0.0])])
def test_look_at_with_up_parallel_to_view_direction(up):
    eye, target = np.array([0.0, 5.0, 0.0]), np.zeros(3)
    u, v, n = (np.asarray(a) for a in T.look_at_basis(eye, target, up))
    B = np.stack([u, v, n])
    close(B @ B.T, np.eye(3))
    close(np.cross(u, v), n)
    close(T.look_at(eye, target, up) @ homog(target), [0, 0, -5, 1])
    for jacobian in (jax.jacfwd, jax.jacrev):
        jacs = jacobian(T.look_at, argnums=(0, 1))(jnp.asarray(eye), jnp.asarray(target), up)
        assert all(np.all(np.isfinite(np.asarray(j))) for j in jacs)


@pytest.mark.parametrize("eye,target,up", LOOKS[:2])
def test_look_at_gradients(eye, target, up):
    grads(lambda e, t: T.look_at(e, t, up), jnp.asarray(eye), jnp.asarray(target))


# ------------------------------------------------------------------ projections


def glu_perspective(fovy, aspect, n, f):
    c = 1 / np.tan(fovy / 2)
    return np.array(
        [[c / aspect, 0, 0, 0], [0, c, 0, 0], [0, 0, (f + n) / (n - f), 2 * f * n / (n - f)],
         [0, 0, -1, 0]]
    )


def gl_frustum(l, r, b, t, n, f):
    return np.array(
        [[2 * n / (r - l), 0, (r + l) / (r - l), 0], [0, 2 * n / (t - b), (t + b) / (t - b), 0],
         [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)], [0, 0, -1, 0]]
    )


def gl_ortho(l, r, b, t, n, f):
    return np.array(
        [[2 / (r - l), 0, 0, -(r + l) / (r - l)], [0, 2 / (t - b), 0, -(t + b) / (t - b)],
         [0, 0, -2 / (f - n), -(f + n) / (f - n)], [0, 0, 0, 1]]
    )


def ndc(P, p):
    c = np.asarray(P) @ homog(p)
    return c[:3] / c[3]


def test_perspective_matches_glu_and_maps_near_far():
    fovy, aspect, n, f = np.deg2rad(60.0), 1.5, 0.5, 40.0
    P = T.perspective(fovy, aspect, n, f)
    close(P, glu_perspective(fovy, aspect, n, f))
    top = n * np.tan(fovy / 2)
    close(P, gl_frustum(-top * aspect, top * aspect, -top, top, n, f))
    close(ndc(P, [0.1, -0.2, -n])[2], -1.0)  # near plane → z_ndc = −1
    close(ndc(P, [3.0, 1.0, -f])[2], 1.0)  # far plane → z_ndc = +1
    close(ndc(P, [top * aspect, top, -n]), [1.0, 1.0, -1.0])  # near-plane corner
    z = -7.0  # the top edge of the view volume at any depth
    close(ndc(P, [0.0, -z * np.tan(fovy / 2), z])[1], 1.0)


def test_frustum_and_ortho_match_gl():
    args = (-0.7, 1.1, -0.4, 0.9, 0.3, 25.0)
    close(T.frustum(*args), gl_frustum(*args))
    l, r, b, t, n, f = args
    close(ndc(T.frustum(*args), [l, b, -n]), [-1, -1, -1])
    close(ndc(T.frustum(*args), [r * f / n, t * f / n, -f]), [1, 1, 1])
    oargs = (-2.0, 3.0, -1.0, 1.5, -1.0, 10.0)  # glOrtho allows a negative near
    close(T.ortho(*oargs), gl_ortho(*oargs))
    l, r, b, t, n, f = oargs
    close(ndc(T.ortho(*oargs), [l, b, -n]), [-1, -1, -1])
    close(ndc(T.ortho(*oargs), [r, t, -f]), [1, 1, 1])


def test_lecture_perspective_divide_gives_x_eye_over_eye_minus_z():
    e = 2.5
    P = T.lecture_perspective(e)
    close(P, [[e, 0, 0, 0], [0, e, 0, 0], [0, 0, 1, 0], [0, 0, -1, e]])
    pts = RNG.normal(size=(6, 3))
    proj = T.perspective_divide(T.transform_points_homogeneous(P, pts))
    x, y, z = pts.T
    close(proj[:, 0], x * e / (e - z))
    close(proj[:, 1], y * e / (e - z))


def test_perspective_gradients():
    grads(lambda fov: T.perspective(fov, 1.3, 0.1, 50.0), jnp.asarray(0.9))
    grads(lambda n, f: T.perspective(0.9, 1.3, n, f), jnp.asarray(0.2), jnp.asarray(30.0))
    grads(lambda e: T.lecture_perspective(e), jnp.asarray(1.7))


# ------------------------------------------------------------------ window transforms


def test_viewport_maps_ndc_corners_and_pixel_centres():
    W, H = 64.0, 48.0
    V = np.asarray(T.viewport(0, 0, W, H))
    close(V @ [-1, -1, -1, 1], [0, 0, 0, 1])  # bottom-left, near
    close(V @ [1, 1, 1, 1], [W, H, 1, 1])  # top-right, far
    close(V @ [-1, 1, 0, 1], [0, H, 0.5, 1])
    i, j = 5, 17  # pixel (i, j)'s centre is at window (i + 0.5, j + 0.5)
    x_ndc, y_ndc = 2 * (i + 0.5) / W - 1, 2 * (j + 0.5) / H - 1
    close(V @ [x_ndc, y_ndc, 0, 1], [i + 0.5, j + 0.5, 0.5, 1])
    close(T.viewport(10, 20, W, H) @ np.array([-1.0, -1, 0, 1]), [10, 20, 0.5, 1])


def test_lecture_window_implements_the_slide_formula():
    nx, ny, W, H = 640, 480, 4.0, 3.0
    M = np.asarray(T.lecture_window(nx, ny, W, H))
    for xp, yp in [(-W / 2, -H / 2), (W / 2, H / 2), (0.0, 0.0), (0.7, -1.1)]:
        xs = (xp + W / 2) * (nx - 1) / W
        ys = (yp + H / 2) * (ny - 1) / H
        close(M @ [xp, yp, 1], [xs, ys, 1])
    close(M @ [-W / 2, -H / 2, 1], [0, 0, 1])
    close(M @ [W / 2, H / 2, 1], [nx - 1, ny - 1, 1])
    # The matrix as printed on the slide (W/2, H/2 in the last column) disagrees with the
    # slide's formula: it does not send the screen's right edge to pixel Nx − 1.
    slide = np.array([[(nx - 1) / W, 0, W / 2], [0, (ny - 1) / H, H / 2], [0, 0, 1]])
    assert not np.isclose((slide @ [W / 2, H / 2, 1])[0], nx - 1)


# ------------------------------------------------------------------ validation, dtypes, jit/vmap


def test_errors_name_the_argument():
    cases = [
        (lambda: T.translate([1.0, 2.0]), "`t`"),
        (lambda: T.scale(np.ones(4)), "`s`"),
        (lambda: T.rotate_z(np.ones(2)), "`theta`"),
        (lambda: T.rotate([0.0, 0.0, 0.0], 1.0), "`axis`"),
        (lambda: T.rotate([1.0, 0.0], 1.0), "`axis`"),
        (lambda: T.rotation_from_quaternion(np.zeros(4)), "`q`"),
        (lambda: T.rotation_from_rotvec(np.zeros(4)), "`r`"),
        (lambda: T.rotvec_from_rotation(np.eye(2)), "`R`"),
        (lambda: T.look_at([1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [0.0, 1.0, 0.0]), "`target`"),
        (lambda: T.look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]), "`up`"),
        (lambda: T.look_at([0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]), "`eye`"),
        (lambda: T.perspective(1.0, 1.0, 0.0, 10.0), "`near`"),
        (lambda: T.perspective(1.0, 1.0, 1.0, -10.0), "`far`"),
        (lambda: T.perspective(1.0, 1.0, 5.0, 5.0), "`near` must be < `far`"),
        (lambda: T.perspective(4.0, 1.0, 1.0, 5.0), "`fov_y`"),
        (lambda: T.perspective(1.0, -1.0, 1.0, 5.0), "`aspect`"),
        (lambda: T.frustum(1.0, 1.0, -1.0, 1.0, 1.0, 5.0), "`left`"),
        (lambda: T.frustum(-1.0, 1.0, -1.0, 1.0, -1.0, 5.0), "`near`"),
        (lambda: T.ortho(-1.0, 1.0, 2.0, 2.0, 1.0, 5.0), "`bottom`"),
        (lambda: T.ortho(-1.0, 1.0, -1.0, 1.0, 5.0, 1.0), "`near` must be < `far`"),
        (lambda: T.lecture_perspective(0.0), "`eye_distance`"),
        (lambda: T.viewport(0, 0, 0, 10), "`width`"),
        (lambda: T.lecture_window(0, 10, 1.0, 1.0), "`nx`"),
        (lambda: T.lecture_window(10, 10, 1.0, -1.0), "`h`"),
        (lambda: T.transform_points(np.eye(4), np.ones((5, 2))), "`p`"),
        (lambda: T.transform_points(np.eye(3), np.ones((5, 3))), "`M`"),
        (lambda: T.perspective_divide(np.ones((5, 3))), "`clip`"),
    ]
    for fn, needle in cases:
        with pytest.raises(ValueError, match=needle.replace("(", r"\(")), unchecked():
            fn()


def test_traced_projection_parameters_are_checked_at_run_time(raising_checks):
    f = jax.jit(lambda n: T.perspective(1.0, 1.0, n, 10.0))
    f(0.5).block_until_ready()
    with pytest.raises(Exception, match="near"):
        f(-0.5).block_until_ready()


def test_traced_degenerate_inputs_stay_finite():
    @jax.jit
    def degenerate(zero3, zero4):
        up = jnp.array([0.0, 1.0, 0.0])
        return T.rotate(zero3, 0.4), T.rotation_from_quaternion(zero4), T.look_at(up, up, up)

    rotation, quaternion, view = degenerate(jnp.zeros(3), jnp.zeros(4))
    close(rotation, np.eye(4))
    close(quaternion, np.eye(4))
    assert np.all(np.isfinite(np.asarray(view)))
    jac = jax.jacrev(lambda a: T.rotate(a, 0.4))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(jac)))


def test_dtypes_follow_inputs():
    f32, f64 = jnp.float32, jnp.float64
    assert T.translate(np.ones(3, np.float32)).dtype == f32
    assert T.translate(np.ones(3)).dtype == f64
    assert T.translate([1, 2, 3]).dtype == jnp.result_type(float)  # ints → default float
    assert T.perspective(f32(1.0), 1.0, 0.1, 10.0).dtype == f32  # Python floats do not promote
    assert T.perspective(1.0, 1.0, 0.1, 10.0).dtype == f64  # x64 is on in the tests
    x32, e32 = jnp.ones(3, f32), jnp.eye(3, dtype=f32)
    cases = [  # the same dtype logic runs under tracing; eval_shape avoids compiling
        (T.rotate_z, (f32(0.3),)),
        (lambda a: T.rotate(a, 0.3), (x32,)),
        (T.rotation_from_rotvec, (x32,)),
        (T.rotation_from_quaternion, (jnp.ones(4, f32),)),
        (T.rotvec_from_rotation, (e32,)),
        (lambda e, t: T.look_at(e, t, [0.0, 1.0, 0.0]), (x32, 2 * x32)),
        (lambda e, t: T.look_at_basis(e, t, [0.0, 1.0, 0.0])[0], (x32, 2 * x32)),
        (lambda w: T.lecture_window(10, 10, w, w), (f32(2.0),)),
        (T.normal_matrix, (e32,)),
        (lambda p: T.transform_points(np.eye(4, dtype=np.float32), p), (e32,)),
    ]
    for fn, args in cases:
        assert jax.eval_shape(fn, *args).dtype == f32, fn


def test_float32_small_angles_are_accurate():
    for angle in (0.0, 1e-4, 0.1, 0.28, 0.3, 1.0, np.pi):
        r = (angle * random_unit()).astype(np.float32)
        R = T.rotation_from_rotvec(r)
        close(R[:3, :3], Rotation.from_rotvec(r.astype(np.float64)).as_matrix(), atol=2e-7)
        if angle < 3:
            close(T.rotvec_from_rotation(R), r, atol=1e-6)


def test_jit_and_vmap():
    thetas = jnp.linspace(-1.0, 1.0, 5)
    close(jax.vmap(T.rotate_z)(thetas), np.stack([lecture_rz(t) for t in np.asarray(thetas)]))
    rvs = jnp.asarray(RNG.normal(size=(6, 3)))
    close(jax.vmap(T.rotvec_from_rotation)(jax.vmap(T.rotation_from_rotvec)(rvs)),
          np.stack([Rotation.from_rotvec(r).as_rotvec() for r in np.array(rvs)]))
    fovs = jnp.linspace(0.5, 1.5, 4)
    Ps = jax.jit(jax.vmap(lambda f: T.perspective(f, 1.0, 0.1, 10.0)))(fovs)
    close(Ps, np.stack([glu_perspective(f, 1.0, 0.1, 10.0) for f in np.asarray(fovs)]))
    eye, target, up = LOOKS[0]
    close(jax.jit(T.look_at)(eye, target, up), glu_look_at(eye, target, up))
    close(jax.jit(T.viewport)(0.0, 0.0, 8.0, 6.0), T.viewport(0, 0, 8, 6))
