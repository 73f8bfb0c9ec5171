"""Scenes shared by the OpenGL comparison tests (test_opengl.py, test_opengl_diffrast.py).

numpy only, so that the GL-harness tests depend on nothing in diffrast: meshes (icosphere,
torus, hemisphere, a two-face quad), model matrices, lights and materials in gl_reference's
dict format, 3x3 erosion, the 8-bit interior tolerance, and the pytest marks that skip a
module without a headless OpenGL context.
"""

from __future__ import annotations

import numpy as np
import pytest

from gl_reference import gl_available

GL_MARKS = [  # the GL test modules set `pytestmark = GL_MARKS`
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


QUAD_V = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
QUAD_F = np.array([[0, 1, 2], [0, 2, 3]])
QUAD_N = np.tile([0.0, 0.0, 1.0], (4, 1))
QUAD_C = np.array([[0.9, 0.2, 0.2], [0.2, 0.9, 0.2], [0.2, 0.2, 0.9], [0.8, 0.8, 0.2]])


def erode(mask):
    """3x3 erosion (pixels outside the image count as uncovered)."""
    p = np.pad(mask, 1, constant_values=False)
    h, w = mask.shape
    out = np.ones_like(mask)
    for dy in range(3):
        for dx in range(3):
            out &= p[dy:dy + h, dx:dx + w]
    return out
