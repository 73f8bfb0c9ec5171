"""Hard rasterization against a naive per-pixel × per-face numpy loop, and the conventions."""

import jax.numpy as jnp
import numpy as np
import pytest

import diffrast as dr


def naive_zbuffer(clip_vertices, faces, width, height, cull):
    """The lecture's z-buffer, pixel by pixel and face by face (independent of diffrast.raster).

    Works on clip coordinates with all w > 0 (no near-plane crossing). Returns face ids [H, W]
    (−1 where empty), top row first.
    """
    ndc = clip_vertices[:, :3] / clip_vertices[:, 3:]
    xw = (ndc[:, 0] + 1) * width / 2
    yw = (ndc[:, 1] + 1) * height / 2
    zbuf = np.full((height, width), np.inf)
    ids = np.full((height, width), -1)
    for f, (a, b, c) in enumerate(faces):
        x0, y0, x1, y1, x2, y2 = xw[a], yw[a], xw[b], yw[b], xw[c], yw[c]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0 or (cull and area < 0):
            continue
        for row in range(height):
            for col in range(width):
                px, py = col + 0.5, height - row - 0.5
                e0 = (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)
                e1 = (x0 - x2) * (py - y2) - (y0 - y2) * (px - x2)
                e2 = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
                if area < 0:
                    e0, e1, e2 = -e0, -e1, -e2
                if min(e0, e1, e2) <= 0:  # test scenes avoid exact edge hits
                    continue
                s = abs(area)
                z = (abs(e0) * ndc[a, 2] + abs(e1) * ndc[b, 2] + abs(e2) * ndc[c, 2]) / s
                if -1 <= z <= 1 and z < zbuf[row, col]:
                    zbuf[row, col] = z
                    ids[row, col] = f
    return ids


def _scene(mesh, eye=(0.4, 0.3, 3.0), width=24, height=20, **cam):
    camera = dr.Camera.look_at(jnp.asarray(eye), jnp.zeros(3), fov_y=40.0, width=width,
                               height=height, **cam)
    lights = (dr.AmbientLight(intensity=0.3), dr.PointLight(position=(2.0, 2.0, 2.0)))
    return dr.Scene(mesh, camera, lights, dr.Material())


def _two_spheres():
    a = dr.icosphere(1, radius=0.8)
    b = dr.icosphere(1, radius=0.5)
    b = dr.Mesh(vertices=b.vertices + jnp.array([0.45, 0.2, 0.7]), faces=b.faces)
    return dr.merge_meshes([dr.Mesh(vertices=a.vertices, faces=a.faces), b])


@pytest.mark.parametrize("cull", [True, False])
def test_face_ids_match_naive_zbuffer(cull):
    mesh = _two_spheres()
    scene = _scene(mesh)
    out = dr.render(scene, dr.RenderSettings(mode="hard", cull_backfaces=cull))
    cam = scene.camera
    v = np.asarray(mesh.vertices)
    clip = (np.asarray(cam.projection @ cam.view) @ np.c_[v, np.ones(len(v))].T).T
    ref = naive_zbuffer(clip, np.asarray(mesh.faces), cam.width, cam.height, cull)
    got = np.asarray(out.face)
    assert (ref >= 0).sum() > 100
    np.testing.assert_array_equal(got, ref)
    np.testing.assert_array_equal(np.asarray(out.alpha) > 0, ref >= 0)


# The one- and two-triangle scenes below are all SIZE x SIZE with a fixed capacity, so that
# they share a few compiled programs (one per mode, culling and face count).
SIZE = 16
FLAT_CAPACITY = 1024


def _hard(**kw):
    return dr.RenderSettings(mode="hard", capacity=FLAT_CAPACITY, **kw)


def _ortho(width, height, span=None):
    span = float(height) if span is None else span
    return dr.Camera.orthographic_look_at(jnp.array([0.0, 0.0, 5.0]), jnp.zeros(3),
                                          height_world=span, width=width, height=height)


def _flat_scene(vertices, faces, camera):
    mesh = dr.Mesh(vertices=jnp.asarray(vertices, float), faces=jnp.asarray(faces))
    return dr.Scene(mesh, camera, (dr.AmbientLight(intensity=1.0),),
                    dr.Material(color=(1.0, 1.0, 1.0), ka=1.0, kd=0.0, ks=0.0))


def test_pixel_centre_convention_and_top_row_first():
    # Orthographic camera with 1 world unit per pixel, world origin at the image centre.
    w = h = SIZE
    cam = _ortho(w, h)
    # Window pixel centre of image (row 1, col 5): x = 5.5 - w/2, y = (h - 1 - 0.5) - h/2.
    cx, cy = 5.5 - w / 2, (h - 1 - 0.5) - h / 2
    tri = np.array([[cx - 0.3, cy - 0.2, 0], [cx + 0.3, cy - 0.2, 0], [cx, cy + 0.3, 0]])
    out = dr.render(_flat_scene(tri, [[0, 1, 2]], cam), _hard())
    covered = np.argwhere(np.asarray(out.alpha) > 0)
    assert covered.tolist() == [[1, 5]]
    # An up-facing point (y > 0 in the world) appears in the top half of the image.
    assert covered[0][0] < h / 2


def test_shared_edges_are_drawn_exactly_once():
    # A square split along a diagonal that passes exactly through pixel centres (both faces
    # face the camera; culling off, as in the near-plane test: one compiled program).
    w = h = SIZE
    cam = _ortho(w, h)
    sq = np.array([[-2.2, -2.2, 0], [1.8, -2.2, 0], [1.8, 1.8, 0], [-2.2, 1.8, 0]])
    faces = [[0, 1, 2], [0, 2, 3]]
    scene = _flat_scene(sq, faces, cam)
    out = dr.render(scene, _hard(cull_backfaces=False))
    face = np.asarray(out.face)
    # Pixel centres inside the square: cols/rows with centre in (-2.2, 1.8).
    inside = np.zeros((h, w), bool)
    for row in range(h):
        for col in range(w):
            x, y = col + 0.5 - w / 2, h - row - 0.5 - h / 2
            inside[row, col] = -2.2 < x < 1.8 and -2.2 < y < 1.8
    np.testing.assert_array_equal(face >= 0, inside)
    diagonal = [(r, c) for r in range(h) for c in range(w)
                if inside[r, c] and np.isclose(c + 0.5 - w / 2, h - r - 0.5 - h / 2)]
    assert len(diagonal) == 4
    # Each centre on the diagonal belongs to exactly one of the two faces; with the two faces
    # drawn in either order the coverage is the same (no gaps, no double draw).
    flipped = _flat_scene(sq, faces[::-1], cam)
    out2 = dr.render(flipped, _hard(cull_backfaces=False))
    np.testing.assert_array_equal(np.asarray(out2.face) >= 0, inside)
    for r, c in diagonal:
        assert face[r, c] == 1 - np.asarray(out2.face)[r, c]


def test_backface_culling_is_the_lecture_condition():
    # CCW triangle seen from the front (vp·n < 0) is drawn; from behind (vp·n > 0) it is culled.
    tri = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]])
    n = np.cross(tri[1] - tri[0], tri[2] - tri[1])
    for eye, expect in [((0.0, 0.0, 3.0), True), ((0.0, 0.0, -3.0), False)]:
        vp = tri.mean(axis=0) - np.asarray(eye)  # view direction to the face
        assert (vp @ n > 0) == (not expect)
        cam = dr.Camera.look_at(jnp.asarray(eye), jnp.zeros(3), width=SIZE, height=SIZE)
        out = dr.render(_flat_scene(tri, [[0, 1, 2]], cam), _hard())
        assert (float(out.alpha.sum()) > 0) == expect
        out = dr.render(_flat_scene(tri, [[0, 1, 2]], cam), _hard(cull_backfaces=False))
        assert float(out.alpha.sum()) > 0


def test_faces_outside_the_frustum_cost_nothing():
    tri = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]])
    cam = dr.Camera.look_at(jnp.array([0.0, 0.0, 3.0]), jnp.zeros(3), width=SIZE,
                            height=SIZE, far=10.0)
    for shift in ([0, 0, 5.0], [0, 0, -20.0], [30.0, 0, 0], [0, -30.0, 0]):
        scene = _flat_scene(tri + np.asarray(shift), [[0, 1, 2]], cam)
        for mode in ("hard", "soft"):
            out = dr.render(scene, dr.RenderSettings(mode=mode, cull_backfaces=False,
                                                     capacity=FLAT_CAPACITY))
            assert float(out.fragments_needed) == 0
            assert float(out.alpha.sum()) == 0


def test_overflow_is_an_error_or_a_flag():
    scene = _scene(_two_spheres())  # the planned render is test_face_ids_match_naive_zbuffer's
    needed = float(dr.render(scene, dr.RenderSettings(mode="hard")).fragments_needed)
    assert needed > 256
    with pytest.raises(Exception, match="plan_capacity"):
        dr.render(scene, dr.RenderSettings(mode="hard", capacity=256)).rgb.block_until_ready()
    out = dr.render(scene, dr.RenderSettings(mode="hard", capacity=256, on_overflow="flag"))
    assert bool(out.overflow)
    cap = dr.plan_capacity(scene, dr.RenderSettings(mode="hard"))
    assert cap >= needed
    out = dr.render(scene, dr.RenderSettings(mode="hard", capacity=cap))
    assert not bool(out.overflow)


def test_near_plane_crossing_matches_ray_casting():
    # A floor quad running from in front of the camera to behind it.
    quad = np.array([[-2.0, -0.5, 2.0], [2.0, -0.5, 2.0], [2.0, -0.5, -6.0], [-2.0, -0.5, -6.0]])
    faces = [[0, 1, 2], [0, 2, 3]]
    w = h = SIZE
    eye = np.array([0.0, 0.0, 1.0])
    cam = dr.Camera.look_at(jnp.asarray(eye), jnp.array([0.0, -0.2, -1.0]), near=0.5, far=20.0,
                            width=w, height=h)
    scene = _flat_scene(quad, faces, cam)
    out = dr.render(scene, _hard(cull_backfaces=False))
    assert np.all(np.isfinite(np.asarray(out.rgb)))
    # Ray cast: pixel centre → NDC → world ray; hit the plane y = -0.5 beyond the near plane.
    inv = np.linalg.inv(np.asarray(cam.projection @ cam.view))
    view = np.asarray(cam.view)
    ref = np.zeros((h, w), bool)
    for row in range(h):
        for col in range(w):
            ndc = np.array([(col + 0.5) / w * 2 - 1, 1 - (row + 0.5) / h * 2])
            a = inv @ np.array([*ndc, -1.0, 1.0])
            b = inv @ np.array([*ndc, 1.0, 1.0])
            a, b = a[:3] / a[3], b[:3] / b[3]
            d = b - a
            if abs(d[1]) < 1e-12:
                continue
            t = (-0.5 - a[1]) / d[1]
            p = a + t * d
            depth = -(view @ np.r_[p, 1.0])[2]
            ref[row, col] = (0 <= t <= 1 and -2 < p[0] < 2 and -6 < p[2] < 2
                             and 0.5 <= depth <= 20.0)
    got = np.asarray(out.alpha) > 0
    assert ref.sum() > 50
    assert (got != ref).sum() <= 2, f"{(got != ref).sum()} pixels differ"


@pytest.mark.parametrize("fraction", [0.0, 0.3, 1.0])
def test_pack_is_a_stable_partition(fraction):
    """`visibility.pack`: the kept slots' indices in order at the front (what the soft
    blend shades), the others after them, a permutation of every slot; `prefix_count`
    equals numpy's cumsum."""
    from diffrast.visibility import pack, prefix_count

    keep = np.random.default_rng(3).uniform(size=5000) < fraction
    packed = pack(jnp.asarray(keep))
    index = np.asarray(packed.index)
    assert int(packed.count) == keep.sum()
    np.testing.assert_array_equal(index[:keep.sum()], np.flatnonzero(keep))
    np.testing.assert_array_equal(index[keep.sum():], np.flatnonzero(~keep))
    np.testing.assert_array_equal(np.asarray(prefix_count(jnp.asarray(keep))), np.cumsum(keep))
    np.testing.assert_array_equal(np.asarray(packed.valid(jnp.int32(4990), 20)),
                                  4990 + np.arange(20) < keep.sum())


def test_prefix_count_is_exact_at_every_block_boundary():
    """`prefix_count` (blocks of `PREFIX_BLOCK`, one level per factor of 32) equals numpy's
    cumsum for lengths below, at and past one, two and three levels of blocks."""
    from diffrast.visibility import PREFIX_BLOCK, prefix_count

    rng = np.random.default_rng(5)
    b = PREFIX_BLOCK
    for n in (1, 2, b - 1, b, b + 1, b * b - 1, b * b, b * b + 1, b ** 3 + 7, 70_001):
        for fraction in (0.0, 0.5, 1.0):
            keep = rng.uniform(size=n) < fraction
            np.testing.assert_array_equal(np.asarray(prefix_count(jnp.asarray(keep))),
                                          np.cumsum(keep), err_msg=f"n={n}")
