"""The OpenGL reference renderer (tests/gl_reference.py) against closed-form numpy.

No diffrast needed: pixel-centre coverage, exact ambient colour, the flat-shading formula,
window depth, culling / two-sided lighting, and a brute-force numpy ray caster
(`raycast_reference`). diffrast against this renderer is tests/test_opengl_diffrast.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from gl_reference import (
    illuminate_np,
    look_at_np,
    ortho_np,
    perspective_np,
    raycast_reference,
    render_gl,
    render_gl_image8,
    to_image8,
)
from gl_scenes import (
    GL_MARKS,
    LIGHTS_MULTI,
    QUAD_C,
    QUAD_F,
    QUAD_N,
    QUAD_V,
    TOL8,
    erode,
    hemisphere,
    icosphere,
    material,
    merge,
    rot,
    trs,
    vertex_colors,
)

pytestmark = GL_MARKS


def window_coords(vertices, model, view, projection, width, height):
    """Window coords (x_w, y_w, z_w) and image coords (x_img, y_img) of object vertices."""
    p = np.concatenate([vertices, np.ones((len(vertices), 1))], 1) @ (projection @ view @
                                                                       model).T
    ndc = p[:, :3] / p[:, 3:4]
    xw = (ndc[:, 0] + 1) * width / 2
    yw = (ndc[:, 1] + 1) * height / 2
    zw = (ndc[:, 2] + 1) / 2
    return np.stack([xw, yw, zw], -1), np.stack([xw, height - yw], -1)


def pixel_centre_coverage(tri_img, width, height):
    """(inside, min |signed distance| to the edges in pixels, barycentrics) at pixel centres.

    `tri_img` are the triangle's three image-space (y down) vertices.
    """
    cols, rows = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    q = np.stack([cols, rows], -1)
    a, b, c = tri_img

    def edge(p0, p1):
        d = p1 - p0
        return (d[0] * (q[..., 1] - p0[1]) - d[1] * (q[..., 0] - p0[0])), np.linalg.norm(d)

    e0, l0 = edge(b, c)
    e1, l1 = edge(c, a)
    e2, l2 = edge(a, b)
    area = e0 + e1 + e2
    sign = np.sign(area)
    inside = (e0 * sign > 0) & (e1 * sign > 0) & (e2 * sign > 0)
    dist = np.minimum(np.minimum(np.abs(e0) / l0, np.abs(e1) / l1), np.abs(e2) / l2)
    bary = np.stack([e0, e1, e2], -1) / area[..., None]
    return inside, dist, bary


def render_both(**kw):
    return render_gl(**kw), raycast_reference(**kw)


# --------------------------------------------------------------------------------------
# The GL harness against numpy
# --------------------------------------------------------------------------------------

W = H = 48
VIEW = look_at_np([0.3, 0.4, 3.5], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
PROJ = perspective_np(45.0, 1.0, 0.1, 100.0)


@pytest.mark.parametrize("shading", ["flat", "gouraud", "phong"])
def test_triangle_ambient_exact_and_pixel_centre_coverage(shading):
    width, height = 40, 32
    view = look_at_np([0.0, 0.0, 3.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    proj = perspective_np(50.0, width / height, 0.1, 100.0)
    v = np.array([[-1.13, -0.87, 0.1], [1.21, -0.61, -0.3], [0.07, 1.04, 0.2]])
    f = np.array([[0, 1, 2]])
    n = np.tile([0.0, 0.0, 1.0], (3, 1))
    c_obj = np.array([0.8, 0.5, 0.25])
    amb = {"type": "ambient", "color": [0.9, 0.7, 1.0], "intensity": 0.6}
    mat = material(color=list(c_obj), ka=0.7)
    bg = np.array([0.1, 0.2, 0.3])
    out = render_gl(vertices=v, faces=f, normals=n, colors=None, model=np.eye(4), view=view,
                    projection=proj, width=width, height=height, lights=[amb], material=mat,
                    shading=shading, cull_backfaces=True, background=bg)
    assert out["rgb"].shape == (height, width, 3) and out["rgb"].dtype == np.float32
    assert out["mask"].shape == (height, width) and out["mask"].dtype == bool
    assert out["depth"].shape == (height, width) and out["depth"].dtype == np.float32

    win, img = window_coords(v, np.eye(4), view, proj, width, height)
    inside, dist, bary = pixel_centre_coverage(img, width, height)
    clear = dist > 1 / 128  # beyond llvmpipe's 1/256-px vertex snapping
    assert clear.mean() > 0.95
    assert inside.sum() > 200
    np.testing.assert_array_equal(out["mask"][clear], inside[clear])
    # the triangle must not be flipped vertically: its apex (max y_w) is near the top rows
    rows = np.nonzero(out["mask"].any(axis=1))[0]
    assert abs(rows.min() - (height - win[2, 1])) < 1.5

    expected = np.float32(c_obj) * (np.float32(0.7) * np.float32(np.array([0.9, 0.7, 1.0])
                                                                  * 0.6))
    np.testing.assert_allclose(out["rgb"][out["mask"]], np.broadcast_to(
        expected, (out["mask"].sum(), 3)), rtol=0, atol=2e-7)
    np.testing.assert_array_equal(out["rgb"][~out["mask"]],
                                  np.broadcast_to(bg.astype(np.float32),
                                                  ((~out["mask"]).sum(), 3)))
    assert np.all(out["depth"][~out["mask"]] == 1.0)
    # window depth is affine in screen space: interpolate z_w with 2D barycentrics
    z_expect = bary @ win[:, 2]
    m = out["mask"] & clear
    np.testing.assert_allclose(out["depth"][m], z_expect[m], atol=2e-6)
    img8 = render_gl_image8(vertices=v, faces=f, normals=n, colors=None, model=np.eye(4),
                            view=view, projection=proj, width=width, height=height,
                            lights=[amb], material=mat, shading=shading, cull_backfaces=True,
                            background=bg)
    assert img8.dtype == np.uint8
    np.testing.assert_array_equal(img8, to_image8(out["rgb"]))


def _quad_faces_expected(model, view, proj, width, height, lights, mat, flip=False):
    """Per-face flat colour (numpy formula at the world centroid) and pixel ownership."""
    wv = QUAD_V @ model[:3, :3].T + model[:3, 3]
    eye = np.linalg.inv(view)[:3, 3]
    _, img = window_coords(QUAD_V, model, view, proj, width, height)
    colours, owners, clear = [], np.full((height, width), -1), np.ones((height, width), bool)
    for k, (a, b, c) in enumerate(QUAD_F):
        n = np.cross(wv[b] - wv[a], wv[c] - wv[b])
        cen = (wv[a] + wv[b] + wv[c]) / 3
        c_obj = QUAD_C[[a, b, c]].mean(0)
        colours.append(illuminate_np(cen[None], (-n if flip else n)[None], eye, c_obj[None],
                                     mat, lights)[0])
        inside, dist, _ = pixel_centre_coverage(img[[a, b, c]], width, height)
        owners[inside] = k
        clear &= dist > 1 / 128  # llvmpipe snaps vertices to 1/256 px
    return np.asarray(colours), owners, clear


@pytest.mark.parametrize("specular", ["blinn", "phong"])
def test_flat_quad_matches_formula(specular):
    width = height = W
    model = trs(t=(0.1, -0.05, 0.0), r=rot([0.3, 1.0, 0.1], 0.5), s=1.1)
    view = look_at_np([0.5, 0.6, 3.2], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    # directional light facing the quad, plus a point light and ambient: the two faces differ
    lights = [{"type": "ambient", "color": [1, 1, 1], "intensity": 0.25},
              {"type": "directional", "direction": list(model[:3, 2]), "color": [1, 1, 1],
               "intensity": 0.6},
              {"type": "point", "position": [0.5, 0.8, 1.5], "color": [1.0, 0.8, 0.6],
               "intensity": 0.8, "attenuation": [1.0, 0.2, 0.1]}]
    mat = material(specular, ks=0.5, shininess=8.0)
    out = render_gl(vertices=QUAD_V, faces=QUAD_F, normals=QUAD_N, colors=QUAD_C, model=model,
                    view=view, projection=PROJ, width=width, height=height, lights=lights,
                    material=mat, shading="flat", cull_backfaces=True, background=[0, 0, 0])
    colours, owners, clear = _quad_faces_expected(model, view, PROJ, width, height, lights, mat)
    assert np.abs(colours[0] - colours[1]).max() > 1e-3  # lit once per face, not per quad
    np.testing.assert_array_equal(out["mask"][clear], (owners >= 0)[clear])
    for k in range(2):
        m = (owners == k) & clear
        assert m.sum() > 50
        np.testing.assert_allclose(out["rgb"][m], np.broadcast_to(colours[k], (m.sum(), 3)),
                                   atol=2e-6)
        assert np.all(out["face_id"][m] == k)


@pytest.mark.parametrize("shading", ["flat", "phong"])
def test_quad_from_behind_culling_and_two_sided(shading):
    width = height = 32
    view = look_at_np([0.4, -0.3, -3.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0])  # behind (−z)
    lights = [{"type": "ambient", "color": [1, 1, 1], "intensity": 0.2},
              {"type": "directional", "direction": [0.0, 0.0, -1.0], "color": [1, 1, 1],
               "intensity": 0.7}]
    mat = material("blinn")
    kw = dict(vertices=QUAD_V, faces=QUAD_F, normals=QUAD_N, colors=QUAD_C, model=np.eye(4),
              view=view, projection=PROJ, width=width, height=height, lights=lights,
              material=mat, shading=shading, background=[0.0, 0.0, 0.0])
    culled = render_gl(cull_backfaces=True, **kw)
    assert not culled["mask"].any()
    two = render_gl(cull_backfaces=False, **kw)
    colours, owners, clear = _quad_faces_expected(np.eye(4), view, PROJ, width, height,
                                                  lights, mat, flip=True)
    np.testing.assert_array_equal(two["mask"][clear], (owners >= 0)[clear])
    if shading == "flat":
        for k in range(2):
            m = (owners == k) & clear
            np.testing.assert_allclose(two["rgb"][m], np.broadcast_to(colours[k],
                                                                      (m.sum(), 3)), atol=2e-6)
    # the flipped normal (0, 0, −1) faces the light: clearly brighter than ambient only
    assert two["rgb"][two["mask"]].mean() > 0.4
    ref = raycast_reference(cull_backfaces=False, **kw)
    inter = erode(two["mask"] & ref["mask"]) & (two["face_id"] == ref["face_id"])
    assert np.abs(to_image8(two["rgb"]).astype(int) - to_image8(ref["rgb"]))[inter].max() <= 1


def _compare_refs(gl, rc, label, min_interior=100, tol8=TOL8):
    agree = float(np.mean(gl["mask"] == rc["mask"]))
    inter = erode(gl["mask"] & rc["mask"]) & (gl["face_id"] == rc["face_id"])
    diff = np.abs(to_image8(gl["rgb"]).astype(int) - to_image8(rc["rgb"]).astype(int))
    maxdiff = int(diff[inter].max()) if inter.any() else 0
    face_agree = float(np.mean((gl["face_id"] == rc["face_id"])[gl["mask"] & rc["mask"]]))
    dz = float(np.abs(gl["depth"] - rc["depth"])[inter].max()) if inter.any() else 0.0
    msg = (f"{label}: mask agreement {agree:.4%}, face-id agreement {face_agree:.4%}, "
           f"{int(inter.sum())} interior px, max |diff| {maxdiff}/255, max |dz| {dz:.2e}")
    assert agree >= 0.99, msg
    assert face_agree >= 0.98, msg
    assert inter.sum() >= min_interior, msg
    assert maxdiff <= tol8, msg
    assert dz <= 1e-5, msg
    return msg


@pytest.mark.parametrize("proj_kind", ["perspective", "orthographic"])
@pytest.mark.parametrize("shading,specular", [("flat", "blinn"), ("gouraud", "phong"),
                                              ("phong", "blinn"), ("phong", "phong")])
def test_raycaster_matches_gl_sphere(proj_kind, shading, specular):
    v, f, n = icosphere(2, 1.0)
    model = trs(t=(0.05, -0.1, 0.0), r=rot([1.0, 2.0, 0.5], 0.7), s=1.2)
    proj = PROJ if proj_kind == "perspective" else ortho_np(-1.6, 1.6, -1.6, 1.6, 0.1, 100.0)
    gl, rc = render_both(vertices=v, faces=f, normals=n, colors=vertex_colors(n), model=model,
                         view=VIEW, projection=proj, width=W, height=H, lights=LIGHTS_MULTI,
                         material=material(specular), shading=shading, cull_backfaces=True,
                         background=[0.05, 0.05, 0.1])
    _compare_refs(gl, rc, f"sphere {proj_kind} {shading}/{specular}",
                  min_interior=40 if shading == "flat" else 400)


@pytest.mark.parametrize("cull", [True, False])
def test_raycaster_matches_gl_occlusion_and_open_mesh(cull):
    # two spheres, the small one partly in front of the big one, plus an open hemisphere
    # whose inside is visible (two-sided lighting when culling is off)
    s1 = icosphere(2, 0.8, center=(-0.3, 0.0, -0.3))
    s2 = icosphere(1, 0.45, center=(0.45, 0.2, 0.6))
    hv, hf, hn = hemisphere(2, 0.5)
    hv = hv @ rot([1, 0, 0], -2.2)[:3, :3].T + np.array([0.2, -0.75, 0.4])
    hn = hn @ rot([1, 0, 0], -2.2)[:3, :3].T
    v, f, n = merge(s1, s2, (hv, hf, hn))
    kw = dict(vertices=v, faces=f, normals=n, colors=vertex_colors(n), model=np.eye(4),
              view=VIEW, projection=PROJ, width=64, height=64, lights=LIGHTS_MULTI,
              material=material("blinn"), shading="phong", cull_backfaces=cull,
              background=[0.0, 0.0, 0.0])
    gl, rc = render_both(**kw)
    _compare_refs(gl, rc, f"occlusion cull={cull}", min_interior=500)
    # real occlusion: where the small front sphere overlaps the big one, the small one wins
    n1, n2 = len(s1[1]), len(s2[1])
    big_alone = render_gl(**{**kw, "faces": f[:n1]})["mask"]
    overlap = big_alone & (gl["face_id"] >= n1) & (gl["face_id"] < n1 + n2)
    assert overlap.sum() > 50
    if not cull:  # two-sided: the inside of the hemisphere is visible and lit
        wv = v
        fn = np.cross(wv[f[:, 1]] - wv[f[:, 0]], wv[f[:, 2]] - wv[f[:, 1]])
        eye = np.linalg.inv(VIEW)[:3, 3]
        back = np.sum(fn * (eye - wv[f[:, 0]]), -1) < 0
        assert back[gl["face_id"][gl["mask"]]].sum() > 50
