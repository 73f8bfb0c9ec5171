"""Watertight coverage: exact on every machine, whatever the floating-point rounding.

The coverage decision of `diffrast.raster.covers` is checked pair by pair (every pixel ×
every triangle, which is fine at test sizes) against an independent reference: the top-left
rule written with Python integers on the vertices snapped to 1/256 px. The watertightness
properties are checked on adversarial inputs: fans around a vertex on a pixel centre, shared
edges through many pixel centres at many slopes, and closed meshes rotated in small steps
(every ray through a pixel centre enters a closed surface as often as it leaves it, so the
number of front-facing triangles covering each centre equals the number of back-facing ones).
"""

from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffrast as dr
from diffrast import _exact
from diffrast import transforms as tf
from diffrast.raster import covers, setup_triangles

W = H = 32


def _pairs(num_tris, width, height):
    tri = jnp.repeat(jnp.arange(num_tris, dtype=jnp.int32), width * height)
    pix = jnp.tile(jnp.arange(width * height, dtype=jnp.int32), num_tris)
    return tri, pix // width, pix % width


def _coverage(clip, faces, width, height, cull):
    """Bool[T, H·W]: which (valid) sub-triangle covers which pixel centre."""
    tris = setup_triangles(clip, faces, width, height, cull)
    num_tris = tris.valid.shape[0]
    tri, row, col = _pairs(num_tris, width, height)
    cov, _ = covers(tris, tri, row, col, height)
    cov = cov & tris.valid[tri]
    return cov.reshape(num_tris, height * width), tris


_coverage_jit = jax.jit(_coverage, static_argnums=(2, 3, 4))


def _window_clip(xy, width, height, dtype, seed=0):
    """Clip coordinates (w = 1, z = 0) whose window coordinates are `xy` plus noise below
    1/1024 px: not on any dyadic grid (so float edge functions round), but snapping to 1/256
    px gives back exactly `xy` (given on that grid)."""
    xy = np.asarray(xy, np.float64)
    xy = xy + np.random.default_rng(seed).uniform(-1 / 1100, 1 / 1100, xy.shape)
    ndc = np.stack([2 * xy[:, 0] / width - 1, 2 * xy[:, 1] / height - 1], axis=1)
    clip = np.concatenate([ndc, np.zeros((len(xy), 1)), np.ones((len(xy), 1))], axis=1)
    return jnp.asarray(clip, dtype)


def _reference(xy, faces, width, height, cull):
    """The top-left rule in Python integers on 1/256-px snapped vertices: Bool[F, H·W]."""
    q = [(int(round(Fraction(x) * 256)), int(round(Fraction(y) * 256))) for x, y in xy]
    out = np.zeros((len(faces), width * height), bool)
    for f, face in enumerate(faces):
        v = [q[i] for i in face]
        area = (v[1][0] - v[0][0]) * (v[2][1] - v[0][1]) - (v[2][0] - v[0][0]) * (v[1][1] - v[0][1])
        if area == 0 or (cull and area < 0):
            continue
        s = 1 if area > 0 else -1
        for row in range(height):
            for col in range(width):
                px, py = 256 * col + 128, 256 * (height - 1 - row) + 128
                ok = True
                for i in range(3):
                    (xa, ya), (xb, yb) = v[(i + 1) % 3], v[(i + 2) % 3]
                    e = s * ((xb - xa) * (py - ya) - (yb - ya) * (px - xa))
                    dx, dy = s * (xb - xa), s * (yb - ya)
                    top_left = dy < 0 or (dy == 0 and dx < 0)
                    if e < 0 or (e == 0 and not top_left):
                        ok = False
                        break
                out[f, row * width + col] = ok
    return out


def _strictly_inside_convex(poly, width, height):
    """Pixel centres strictly inside the CCW convex polygon `poly` (exact, with Fractions)."""
    out = np.zeros(width * height, bool)
    pts = [(Fraction(x), Fraction(y)) for x, y in poly]
    for row in range(height):
        for col in range(width):
            p = (Fraction(2 * col + 1, 2), Fraction(2 * (height - 1 - row) + 1, 2))
            out[row * width + col] = all(
                (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]) > 0
                for a, b in zip(pts, pts[1:] + pts[:1]))
    return out


def test_det2_sign_is_exact_over_the_int32_range():
    rng = np.random.default_rng(0)
    cols = [rng.integers(-s, s + 1, size=(4, 20000)) for s in (2**31 - 1, 2**24, 4096, 3)]
    cols.append(np.array([[7], [3], [14], [6]]) * rng.integers(1, 2**27, size=2000))  # ties
    cols.append(np.array([[2**31 - 1, -2**31, -2**31, 2**31 - 1],
                          [-2**31, -2**31, -2**31, -2**31],
                          [2**31 - 1, 1, 2**31 - 1, 1]]).T)
    a = np.concatenate(cols, axis=1)
    obj = a.astype(object)
    ref = np.array([(p > 0) - (p < 0) for p in obj[0] * obj[3] - obj[1] * obj[2]])
    got = jax.jit(_exact.det2_sign)(*[jnp.asarray(x, jnp.int32) for x in a])
    np.testing.assert_array_equal(np.asarray(got), ref)
    assert (ref == 0).sum() >= 2000


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_snap_rounds_to_a_256th_and_flags_the_guard_band(dtype):
    v = jnp.asarray([0.0, 1.0 / 512, 3.0 / 512, -2.7, 1e6, 2.0**22, -2.0**22 + 1, np.inf, np.nan],
                    dtype)
    q, ok = _exact.snap(v)
    np.testing.assert_array_equal(np.asarray(ok), [1, 1, 1, 1, 1, 0, 1, 0, 0])
    np.testing.assert_array_equal(np.asarray(q)[:5],
                                  [0, 0, 2, round(-2.7 * 256), 256_000_000])


def _fan(n, radius, on_centres, phase):
    """A CCW fan of `n` triangles around the pixel centre (16.5, 16.5)."""
    c = (16.5, 16.5)
    outer = []
    for j in range(n):
        t = phase + 2 * np.pi * j / n
        x, y = c[0] + radius * np.cos(t), c[1] + radius * np.sin(t)
        if on_centres:  # spokes through pixel centres at many slopes
            x, y = np.floor(x) + 0.5, np.floor(y) + 0.5
        else:
            x, y = np.round(x * 256) / 256, np.round(y * 256) / 256
        outer.append((x, y))
    xy = [c] + outer
    faces = [[0, 1 + j, 1 + (j + 1) % n] for j in range(n)]
    return xy, faces, outer


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("n,on_centres,phase", [
    (3, True, 0.1), (4, True, 0.0), (8, True, 0.0), (16, True, 0.3), (37, True, 0.05),
    (64, False, 0.0), (64, True, 0.0), (13, False, 0.7)])
def test_fan_around_a_pixel_centre_covers_every_centre_once(n, on_centres, phase, dtype):
    xy, faces, outer = _fan(n, 13.0, on_centres, phase)
    cov, _ = _coverage_jit(_window_clip(xy, W, H, dtype), jnp.asarray(faces), W, H, False)
    cov = np.asarray(cov)[:n]  # sub-triangle slot 0 of each face (no near-plane clipping)
    np.testing.assert_array_equal(cov, _reference(xy, faces, W, H, False))
    counts = cov.sum(axis=0)
    assert counts.max() <= 1
    inside = _strictly_inside_convex(outer, W, H)
    assert inside.sum() > 100
    np.testing.assert_array_equal(counts[inside], 1)
    centre = (H - 1 - 16) * W + 16  # pixel (row, col) with centre (16.5, 16.5)
    assert counts[centre] == 1


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_shared_edges_through_pixel_centres_at_many_slopes(dtype):
    # For each slope p/q, a quad split along an edge through many pixel centres, both orders
    # of the two triangles and both diagonal directions.
    cases = []
    for p, q in [(0, 1), (1, 0), (1, 1), (1, -1), (1, 2), (2, 1), (1, 3), (3, -2), (2, 5),
                 (5, 2), (1, 7), (-4, 3)]:
        k = 24 // max(abs(p), abs(q))
        a = (4.5 if q >= 0 else 28.5, 4.5 if p >= 0 else 28.5)
        b = (a[0] + q * k, a[1] + p * k)
        # Offsets perpendicular to a→b (left and right), not on the pixel grid.
        nx, ny = -p / np.hypot(p, q) * 5.3, q / np.hypot(p, q) * 5.3
        def dyadic(v):  # exactly representable after the NDC round trip, also in float32
            return float(np.round(v * 256) / 256)

        left = (dyadic((a[0] + b[0]) / 2 + nx), dyadic((a[1] + b[1]) / 2 + ny))
        right = (dyadic((a[0] + b[0]) / 2 - nx), dyadic((a[1] + b[1]) / 2 - ny))
        cases.append(([a, b, left, right], [[0, 1, 2], [1, 0, 3]], a, b))
    for xy, faces, a, b in cases:
        for order in (faces, faces[::-1]):
            cov, _ = _coverage_jit(_window_clip(xy, W, H, dtype), jnp.asarray(order), W, H, True)
            cov = np.asarray(cov)[:2]
            np.testing.assert_array_equal(cov, _reference(xy, order, W, H, True))
            counts = cov.sum(axis=0)
            assert counts.max() <= 1
            # Every pixel centre on the open segment a→b is drawn exactly once.
            on_edge = []
            for row in range(H):
                for col in range(W):
                    c = (col + 0.5, H - row - 0.5)
                    cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
                    t = ((c[0] - a[0]) * (b[0] - a[0]) + (c[1] - a[1]) * (b[1] - a[1])) / (
                        (b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2)
                    if cross == 0 and 0 < t < 1:
                        on_edge.append(row * W + col)
            assert len(on_edge) >= 2
            np.testing.assert_array_equal(counts[on_edge], 1)


def _closed_mesh_counts(mesh, angle, axis, dtype, width=40, height=40):
    cam = dr.Camera.look_at(jnp.asarray([0.3, 0.2, 3.5], dtype), jnp.zeros(3, dtype), fov_y=40.0,
                            width=width, height=height)
    model = tf.rotate(jnp.asarray(axis, dtype), jnp.asarray(angle, dtype))
    world = tf.transform_points(model, mesh.vertices.astype(dtype))
    clip = tf.transform_points_homogeneous(cam.projection @ cam.view, world)
    cov, tris = _coverage_jit(clip, mesh.faces, width, height, False)
    front = np.asarray(((tris.code & 3) == 2)[:, None] & cov).sum(axis=0)
    back = np.asarray(((tris.code & 3) == 0)[:, None] & cov).sum(axis=0)
    return front, back


@pytest.mark.optimized  # runs long: see tests/conftest.py
@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_closed_meshes_rotated_in_small_steps_enter_as_often_as_they_leave(dtype):
    meshes = {"icosphere": dr.icosphere(2), "torus": dr.torus(), "object": dr.default_object()}
    for name, mesh in meshes.items():
        for step in range(12):
            angle = 1e-3 * step * step  # 0 to 0.121 rad, finest steps near 0
            front, back = _closed_mesh_counts(mesh, angle, (1.0, 2.0, 3.0), dtype)
            assert front.sum() > 200, name
            np.testing.assert_array_equal(front, back, err_msg=f"{name}, angle {angle}")
            if name == "icosphere":  # convex: every centre inside the silhouette exactly once
                assert front.max() == 1


def test_coverage_is_the_same_eagerly_and_under_jit():
    xy, faces, _ = _fan(16, 13.0, True, 0.3)
    clip = _window_clip(xy, W, H, jnp.float32)
    eager, _ = _coverage(clip, jnp.asarray(faces), W, H, False)
    jitted, _ = _coverage_jit(clip, jnp.asarray(faces), W, H, False)
    np.testing.assert_array_equal(np.asarray(eager), np.asarray(jitted))


def test_hard_render_of_a_split_square_is_deterministic_and_gap_free():
    # End to end through render (orthographic camera, pixel-aligned world units): every centre
    # of the square is drawn, by exactly the face the fill rule gives it, every run.
    cam = dr.Camera.orthographic_look_at(jnp.array([0.0, 0.0, 5.0]), jnp.zeros(3),
                                         height_world=16.0, width=16, height=16)
    sq = np.array([[-6.0, -6.0, 0], [5.0, -6.0, 0], [5.0, 5.0, 0], [-6.0, 5.0, 0]])
    mesh = dr.Mesh(vertices=jnp.asarray(sq), faces=jnp.asarray([[0, 1, 2], [0, 2, 3]]))
    scene = dr.Scene(mesh, cam, (dr.AmbientLight(intensity=1.0),),
                     dr.Material(color=(1.0, 1.0, 1.0), ka=1.0, kd=0.0, ks=0.0))
    faces = [np.asarray(dr.render(scene, dr.RenderSettings(mode="hard")).face) for _ in range(3)]
    for f in faces[1:]:
        np.testing.assert_array_equal(f, faces[0])
    xy = [(x + 8.0, y + 8.0) for x, y, _ in sq]
    ref = _reference(xy, [[0, 1, 2], [0, 2, 3]], 16, 16, True)
    assert ref.sum(axis=0).max() == 1
    expect = np.where(ref[0], 0, np.where(ref[1], 1, -1)).reshape(16, 16)
    np.testing.assert_array_equal(faces[0], expect)
    assert (expect >= 0).sum() == 11 * 11
