"""diffrast's hard image formation against real OpenGL (Mesa llvmpipe, headless EGL).

Part 1 checks the GL harness itself against closed-form numpy (no diffrast needed):
pixel-centre coverage, exact ambient colour, the flat-shading formula, window depth,
culling / two-sided lighting, and a brute-force numpy ray caster (`raycast_reference`).
Part 2 compares `diffrast.render` with `render_gl`: coverage agreement >= 99.9 % of the
pixels and max |diff| <= 2/255 (8-bit) on interior pixels; the near-hard soft renderer
(sigma = gamma = 1e-7) must reach PSNR >= 40 dB. Part 2 skips until `diffrast.render` exists.

"Interior" pixels: covered in both images with their whole 3x3 neighbourhood covered in both,
and (from GL's gl_PrimitiveID) not on a depth/occlusion discontinuity: for flat shading all
nine pixels show the same face, for smooth shading all nine faces share a vertex with the
centre pixel's face. Pixels whose centre lies within llvmpipe's 1/256-pixel vertex snapping of
an edge may legitimately go to the other face; those are exactly the pixels excluded here.
"""

from __future__ import annotations

import numpy as np
import pytest

from gl_reference import (
    gl_available,
    illuminate_np,
    look_at_np,
    ortho_np,
    perspective_np,
    raycast_reference,
    render_gl,
    render_gl_image8,
    to_image8,
)

pytestmark = [
    pytest.mark.gl,
    pytest.mark.skipif(not gl_available(),
                       reason="no headless OpenGL context (needs libegl1, libgl1-mesa-dri, "
                              "libegl-mesa0 and moderngl)"),
]

TOL8 = 2  # interior tolerance in 8-bit levels (2/255)

# --------------------------------------------------------------------------------------
# Meshes (numpy, built here so that these tests depend on nothing in diffrast)
# --------------------------------------------------------------------------------------


def icosphere(subdivisions=2, radius=1.0, center=(0.0, 0.0, 0.0)):
    """Icosphere by midpoint subdivision; CCW (outward) faces; unit radial normals."""
    t = (1.0 + 5.0 ** 0.5) / 2.0
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    verts = [np.asarray(p, np.float64) / np.linalg.norm(p) for p in v]
    for _ in range(subdivisions):
        cache = {}

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        nf = []
        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        f = nf
    unit = np.asarray(verts)
    return unit * radius + np.asarray(center), np.asarray(f, np.int64), unit.copy()


def torus(major=1.0, minor=0.4, nu=32, nv=16):
    """Torus around z, CCW outward faces, analytic unit normals, no duplicated seam."""
    u = np.arange(nu) * 2 * np.pi / nu
    w = np.arange(nv) * 2 * np.pi / nv
    uu, ww = np.meshgrid(u, w, indexing="ij")
    centre = np.stack([np.cos(uu), np.sin(uu), np.zeros_like(uu)], -1)
    normal = np.stack([np.cos(ww) * np.cos(uu), np.cos(ww) * np.sin(uu), np.sin(ww)], -1)
    verts = (major * centre + minor * normal).reshape(-1, 3)
    normal = normal.reshape(-1, 3)
    idx = np.arange(nu * nv).reshape(nu, nv)
    i0, j0 = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a, b = idx[i0, j0], idx[(i0 + 1) % nu, j0]
    c, d = idx[(i0 + 1) % nu, (j0 + 1) % nv], idx[i0, (j0 + 1) % nv]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)])
    return verts, faces, normal


def hemisphere(subdivisions=2, radius=1.0):
    """Open mesh: the faces of an icosphere with centroid z > 0 (the +z cap)."""
    v, f, n = icosphere(subdivisions, radius)
    keep = v[f].mean(axis=1)[:, 2] > 0
    return v, f[keep], n


def vertex_colors(normals):
    return 0.25 + 0.5 * (0.5 + 0.5 * normals)


def merge(*meshes):
    vs, fs, ns, off = [], [], [], 0
    for v, f, n in meshes:
        vs.append(v)
        fs.append(f + off)
        ns.append(n)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(ns)


def rot(axis, angle):
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) * c + s * k + (1 - c) * np.outer(axis, axis)
    return m


def trs(t=(0, 0, 0), r=np.eye(4), s=(1, 1, 1)):
    tm = np.eye(4)
    tm[:3, 3] = t
    sm = np.diag([*np.broadcast_to(np.asarray(s, np.float64), (3,)), 1.0])
    return tm @ r @ sm


LIGHTS_MULTI = [
    {"type": "ambient", "color": [1.0, 1.0, 1.0], "intensity": 0.2},
    {"type": "point", "position": [2.0, 2.5, 3.0], "color": [1.0, 0.9, 0.8],
     "intensity": 1.2, "attenuation": [1.0, 0.05, 0.02]},
    {"type": "point", "position": [-3.0, 0.5, 2.0], "color": [0.4, 0.6, 1.0],
     "intensity": 0.9, "attenuation": [0.8, 0.1, 0.01]},
    {"type": "directional", "direction": [0.0, 0.6, 0.8], "color": [0.9, 1.0, 0.9],
     "intensity": 0.35},
]


def material(specular="blinn", **kw):
    m = {"color": [0.8, 0.55, 0.3], "ka": 0.6, "kd": 0.75, "ks": 0.45, "shininess": 24.0,
         "specular": specular}
    m.update(kw)
    return m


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


def erode(mask):
    """3x3 erosion (pixels outside the image count as uncovered)."""
    p = np.pad(mask, 1, constant_values=False)
    h, w = mask.shape
    out = np.ones_like(mask)
    for dy in range(3):
        for dx in range(3):
            out &= p[dy:dy + h, dx:dx + w]
    return out


def neighbourhood(a, fill=-1):
    """[9, H, W] stack of the 3x3 neighbourhood values of an int image."""
    p = np.pad(a, 1, constant_values=fill)
    h, w = a.shape
    return np.stack([p[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)])


def same_surface(face_id, faces, flat):
    """True where the 3x3 neighbourhood in GL's face-id image has no surface discontinuity."""
    nb = neighbourhood(face_id)  # [9, H, W]
    centre = face_id[None]
    if flat:
        return np.all(nb == centre, axis=0)
    ok = (nb >= 0) & (centre >= 0)
    fc = faces[np.maximum(centre, 0)]  # [1, H, W, 3]
    fn = faces[np.maximum(nb, 0)]  # [9, H, W, 3]
    share = np.any(fc[..., :, None] == fn[..., None, :], axis=(-1, -2))
    return np.all(ok & share, axis=0)


def render_both(**kw):
    return render_gl(**kw), raycast_reference(**kw)


# --------------------------------------------------------------------------------------
# Part 1: the GL harness against numpy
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


QUAD_V = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
QUAD_F = np.array([[0, 1, 2], [0, 2, 3]])
QUAD_N = np.tile([0.0, 0.0, 1.0], (4, 1))
QUAD_C = np.array([[0.9, 0.2, 0.2], [0.2, 0.9, 0.2], [0.2, 0.2, 0.9], [0.8, 0.8, 0.2]])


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


# --------------------------------------------------------------------------------------
# Part 2: diffrast against GL
# --------------------------------------------------------------------------------------

_DR_NAMES = ("render", "Mesh", "Camera", "Scene", "RenderSettings", "Material",
             "AmbientLight", "PointLight", "DirectionalLight")


@pytest.fixture(scope="module")
def dr():
    try:
        import diffrast
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"diffrast does not import yet: {exc!r}")
    missing = [n for n in _DR_NAMES if not hasattr(diffrast, n)]
    if missing:
        pytest.skip(f"diffrast does not export {missing} yet")
    return diffrast


# One mesh for every diffrast scene, so that jit compiles once per static configuration
# (shading, specular model, culling, mode) and not once per scene: four groups of objects far
# apart, and each scene's camera looks at one group.
GROUP_CENTRES = {"spheres": np.array([0.0, 0.0, 0.0]), "torus": np.array([30.0, 0.0, 0.0]),
                 "hemisphere": np.array([0.0, 30.0, 0.0]), "quad": np.array([-30.0, 0.0, 0.0])}
DR_SIZE = (96, 96)  # (width, height) of every diffrast scene


def _placed(mesh, r, t):
    v, f, n = mesh
    return v @ r[:3, :3].T + t, f, n @ r[:3, :3].T


_UNIVERSAL = {}


def universal_mesh():
    """(vertices, faces, normals, colours, {group: face range}) of the shared scene mesh."""
    if not _UNIVERSAL:
        groups = {
            # occlusion: the small sphere is partly in front of the big one
            "spheres": merge(icosphere(2, 0.8, center=(-0.25, 0.0, -0.3)),
                             icosphere(1, 0.42, center=(0.45, 0.2, 0.55))),
            # self-occlusion: a torus seen at an angle
            "torus": _placed(torus(0.9, 0.35, 32, 16), rot([1.0, 0.2, 0.0], 1.1),
                             GROUP_CENTRES["torus"]),
            # an open mesh whose inside faces the cameras (two-sided lighting)
            "hemisphere": _placed(hemisphere(2, 0.9), rot([1.0, 0.3, 0.0], -2.3),
                                  GROUP_CENTRES["hemisphere"]),
            # a quad seen from behind
            "quad": _placed((QUAD_V, QUAD_F, QUAD_N), rot([0.2, 1.0, 0.0], 2.7),
                            GROUP_CENTRES["quad"]),
        }
        vs, fs, ns, cs, ranges, off_v, off_f = [], [], [], [], {}, 0, 0
        for name, (v, f, n) in groups.items():
            vs.append(v)
            fs.append(f + off_v)
            ns.append(n)
            cs.append(QUAD_C if name == "quad" else vertex_colors(n))
            ranges[name] = (off_f, off_f + len(f))
            off_v += len(v)
            off_f += len(f)
        _UNIVERSAL["mesh"] = (np.concatenate(vs), np.concatenate(fs), np.concatenate(ns),
                              np.concatenate(cs), ranges)
    return _UNIVERSAL["mesh"]


def _about(centre, m):
    """T(c)·M·T(−c): a model matrix acting about a group's centre."""
    return trs(t=centre) @ m @ trs(t=-centre)


# Static configurations, each compiles once (about 8 s on a CPU): between them they cover
# the three shading modes, both specular models, culling on and off, vertex and material
# colours. With culling off, closed meshes must render exactly as with culling on (the
# back faces lose the depth test), and open meshes show their lit insides.
CONFIGS = {
    "phong_blinn_twosided": dict(shading="phong", specular="blinn", cull=False, colors=True),
    "gouraud_phong_cull_matcolor": dict(shading="gouraud", specular="phong", cull=True,
                                        colors=False),
    "flat_phong_twosided": dict(shading="flat", specular="phong", cull=False, colors=True),
}
SOFT_CONFIG = dict(shading="phong", specular="blinn", cull=True, colors=True)

# name: (config, group, projection, model about the group's centre)
RIGID = trs(r=rot([1.0, 2.0, 0.5], 0.7), s=1.15)  # rotation + uniform scale
NONUNIFORM = trs(r=rot([0.0, 1.0, 1.0], 0.4), s=(1.0, 0.7, 0.9))  # exercises the normal matrix
HARD_SCENES = {
    "phong_blinn/spheres/persp": ("phong_blinn_twosided", "spheres", "perspective", None),
    "phong_blinn/spheres/ortho": ("phong_blinn_twosided", "spheres", "orthographic", None),
    "phong_blinn/spheres/persp/rigid": ("phong_blinn_twosided", "spheres", "perspective",
                                        RIGID),
    "phong_blinn/torus/persp": ("phong_blinn_twosided", "torus", "perspective", None),
    "phong_blinn/hemisphere/persp": ("phong_blinn_twosided", "hemisphere", "perspective",
                                     None),
    "phong_blinn/quad_behind/ortho": ("phong_blinn_twosided", "quad", "orthographic", None),
    "gouraud_phong/spheres/persp/cull": ("gouraud_phong_cull_matcolor", "spheres",
                                         "perspective", None),
    "gouraud_phong/torus/ortho/cull": ("gouraud_phong_cull_matcolor", "torus",
                                       "orthographic", None),
    "gouraud_phong/spheres/ortho/nonuniform/cull": ("gouraud_phong_cull_matcolor", "spheres",
                                                    "orthographic", NONUNIFORM),
    "flat_phong/spheres/persp": ("flat_phong_twosided", "spheres", "perspective", None),
    "flat_phong/quad_behind/persp": ("flat_phong_twosided", "quad", "perspective", None),
    "flat_phong/hemisphere/ortho": ("flat_phong_twosided", "hemisphere", "orthographic",
                                    RIGID),
}


def _spec(config, group, projection, model=None):
    cfg = SOFT_CONFIG if config == "soft" else CONFIGS[config]
    v, f, n, c, ranges = universal_mesh()
    centre = GROUP_CENTRES[group]
    if projection == "perspective":
        cam = {"kind": "perspective", "eye": centre + [0.4, 0.5, 3.6], "target": centre,
               "up": [0.0, 1.0, 0.0], "fov_y": 45.0}
    else:
        cam = {"kind": "orthographic", "eye": centre + [0.6, 0.3, 3.0], "target": centre,
               "up": [0.0, 1.0, 0.0], "height_world": 2.6}
    lights = [dict(light) for light in LIGHTS_MULTI]
    for light in lights:  # the point lights follow the group
        if light["type"] == "point":
            light["position"] = list(np.asarray(light["position"]) + centre)
    return dict(mesh=(v, f, n, c if cfg["colors"] else None), group=ranges[group],
                camera=cam, model=np.eye(4) if model is None else _about(centre, model),
                lights=lights, material=material(cfg["specular"]), shading=cfg["shading"],
                cull=cfg["cull"], background=[0.05, 0.05, 0.1], width=DR_SIZE[0],
                height=DR_SIZE[1])


def _dr_scene(dr, spec):
    import jax.numpy as jnp

    v, f, n, c = spec["mesh"]
    mesh = dr.Mesh(vertices=jnp.asarray(v), faces=jnp.asarray(f, dtype=jnp.int32),
                   normals=jnp.asarray(n), colors=None if c is None else jnp.asarray(c))
    cam = spec["camera"]
    common = dict(near=0.1, far=100.0, width=spec["width"], height=spec["height"])
    eye, target, up = (jnp.asarray(np.asarray(cam[k], np.float64)) for k in
                       ("eye", "target", "up"))
    if cam["kind"] == "perspective":
        camera = dr.Camera.look_at(eye, target, up, fov_y=cam.get("fov_y", 45.0), **common)
    else:
        camera = dr.Camera.orthographic_look_at(eye, target, up,
                                                height_world=cam.get("height_world", 2.0),
                                                **common)
    lights = []
    for light in spec["lights"]:
        col = jnp.asarray(light["color"], jnp.float64)
        inten = jnp.asarray(light["intensity"], jnp.float64)
        if light["type"] == "ambient":
            lights.append(dr.AmbientLight(color=col, intensity=inten))
        elif light["type"] == "point":
            lights.append(dr.PointLight(position=jnp.asarray(light["position"], jnp.float64),
                                        color=col, intensity=inten,
                                        attenuation=jnp.asarray(light.get(
                                            "attenuation", [1.0, 0.0, 0.0]), jnp.float64)))
        else:
            lights.append(dr.DirectionalLight(
                direction=jnp.asarray(light["direction"], jnp.float64), color=col,
                intensity=inten))
    m = spec["material"]
    mat = dr.Material(color=jnp.asarray(m["color"], jnp.float64),
                      ka=jnp.asarray(m["ka"], jnp.float64), kd=jnp.asarray(m["kd"], jnp.float64),
                      ks=jnp.asarray(m["ks"], jnp.float64),
                      shininess=jnp.asarray(m["shininess"], jnp.float64),
                      specular=m["specular"])
    scene = dr.Scene(mesh=mesh, camera=camera, lights=tuple(lights), material=mat,
                     model=jnp.asarray(spec["model"], jnp.float64))
    return scene, camera


def _render_dr_and_gl(dr, spec, min_capacity=1 << 15, **settings_kw):
    import jax.numpy as jnp

    scene, camera = _dr_scene(dr, spec)

    def settings(**extra):
        return dr.RenderSettings(shading=spec["shading"], cull_backfaces=spec["cull"],
                                 background=jnp.asarray(spec["background"], jnp.float64),
                                 **settings_kw, **extra)

    extra = {}
    if hasattr(dr, "plan_capacity"):  # one fixed capacity → one compile per configuration
        extra["capacity"] = max(int(dr.plan_capacity(scene, settings())), min_capacity)
    out = dr.render(scene, settings(**extra))
    v, f, n, c = spec["mesh"]
    gl = render_gl(vertices=v, faces=f, normals=n, colors=c, model=spec["model"],
                   view=np.asarray(camera.view, np.float64),
                   projection=np.asarray(camera.projection, np.float64),
                   width=spec["width"], height=spec["height"], lights=spec["lights"],
                   material=spec["material"], shading=spec["shading"],
                   cull_backfaces=spec["cull"], background=spec["background"])
    return out, gl


@pytest.mark.parametrize("name", list(HARD_SCENES))
def test_diffrast_hard_matches_gl(dr, name):
    spec = _spec(*HARD_SCENES[name])
    out, gl = _render_dr_and_gl(dr, spec, mode="hard")
    rgb = np.asarray(out.rgb, np.float64)
    alpha = np.asarray(out.alpha, np.float64)
    h, w = spec["height"], spec["width"]
    assert rgb.shape == (h, w, 3) and alpha.shape == (h, w)
    mask = alpha > 0.5
    agree = float(np.mean(mask == gl["mask"]))
    inter = erode(mask & gl["mask"]) & same_surface(gl["face_id"], spec["mesh"][1],
                                                    flat=spec["shading"] == "flat")
    diff = np.abs(to_image8(rgb).astype(int) - to_image8(gl["rgb"]).astype(int))
    maxdiff = int(diff[inter].max()) if inter.any() else -1
    both = mask & gl["mask"]
    mean_all = float(diff[both].mean()) / 255 if both.any() else 0.0
    bg8 = to_image8(np.asarray(spec["background"]))
    bg_bad = int(np.sum(np.any(to_image8(rgb)[~mask & ~gl["mask"]] != bg8, axis=-1)))
    lo, hi = spec["group"]
    in_group = float(np.mean((gl["face_id"][gl["mask"]] >= lo) & (gl["face_id"][gl["mask"]]
                                                                   < hi)))
    msg = (f"{name}: mask agreement {agree:.4%} ({int((mask != gl['mask']).sum())} px differ "
           f"of {h * w}); {int(inter.sum())} interior px, max |diff| {maxdiff}/255 "
           f"(tolerance {TOL8}/255); mean |diff| on covered px {mean_all:.2e}; "
           f"{bg_bad} background px not the background colour")
    assert gl["mask"].sum() > 0.05 * h * w and in_group > 0.99, msg  # the scene is in view
    assert agree >= 0.999, msg
    assert inter.sum() >= (0.02 if spec["shading"] == "flat" else 0.1) * gl["mask"].sum(), msg
    assert maxdiff <= TOL8, msg
    assert bg_bad == 0, msg
    assert np.all((alpha < 1e-6) | (alpha > 1 - 1e-6)), f"{name}: hard alpha is not 0/1"


def test_diffrast_hard_culling_hides_quad_from_behind(dr):
    spec = _spec("gouraud_phong_cull_matcolor", "quad", "perspective")
    out, gl = _render_dr_and_gl(dr, spec, mode="hard")
    assert not gl["mask"].any()
    assert float(np.asarray(out.alpha).max()) < 1e-6
    np.testing.assert_allclose(np.asarray(out.rgb), np.broadcast_to(
        np.asarray(spec["background"]), (spec["height"], spec["width"], 3)), atol=1e-6)


def psnr(a, b):
    mse = float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


@pytest.mark.parametrize("group", ["spheres", "torus"])
def test_diffrast_soft_near_hard_matches_gl(dr, group):
    import jax.numpy as jnp

    spec = _spec("soft", group, "perspective")
    out, gl = _render_dr_and_gl(dr, spec, min_capacity=1 << 16, mode="soft",
                                sigma=jnp.array(1e-7), gamma=jnp.array(1e-7))
    value = psnr(np.asarray(out.rgb), gl["rgb"])
    assert value >= 40.0, (f"{group}: soft (sigma = gamma = 1e-7) vs GL PSNR {value:.2f} dB "
                           f"< 40 dB")
