"""Procedural meshes: icosphere, cube, torus and the asymmetric demo object.

Every primitive is closed, wound counter-clockwise seen from outside (outward face normals),
and returned as a `Mesh` with vertex normals filled by the uniform rule
(`vertex_normals(..., "uniform")`). Geometry is built in float64 NumPy and cast to `dtype`
(float32 by default; float64 needs `jax_enable_x64`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import DTypeLike

from diffrast.mesh import Mesh, vertex_normals

__all__ = ["cube", "default_object", "icosphere", "torus"]

_GOLDEN = (1.0 + 5.0**0.5) / 2.0
_ICOSAHEDRON_VERTICES = np.array(
    [
        [-1, _GOLDEN, 0], [1, _GOLDEN, 0], [-1, -_GOLDEN, 0], [1, -_GOLDEN, 0],
        [0, -1, _GOLDEN], [0, 1, _GOLDEN], [0, -1, -_GOLDEN], [0, 1, -_GOLDEN],
        [_GOLDEN, 0, -1], [_GOLDEN, 0, 1], [-_GOLDEN, 0, -1], [-_GOLDEN, 0, 1],
    ],
    dtype=np.float64,
)  # fmt: skip
_ICOSAHEDRON_FACES = np.array(
    [
        [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
        [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
        [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
        [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
    ],
    dtype=np.int64,
)  # fmt: skip


def _finish(
    vertices: np.ndarray, faces: np.ndarray, dtype: DTypeLike, colors: np.ndarray | None = None
) -> Mesh:
    """Cast NumPy geometry `[V, 3]`/`[F, 3]` to a `Mesh` with uniform vertex normals."""
    v = jnp.asarray(vertices, dtype=dtype)
    f = jnp.asarray(faces, dtype=jnp.int32)
    c = None if colors is None else jnp.asarray(colors, dtype=dtype)
    return Mesh(vertices=v, faces=f, normals=vertex_normals(v, f, "uniform"), colors=c)


def _subdivide(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every triangle into four at its edge midpoints (shared midpoints are reused).

    `(a, b, c)` becomes `(a, ab, ca)`, `(b, bc, ab)`, `(c, ca, bc)`, `(ab, bc, ca)`,
    which keeps the winding. Returns the new `[V', 3]` vertices and `[4F, 3]` faces.
    """
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])  # [3F, 2]
    unique, inverse = np.unique(np.sort(edges, axis=1), axis=0, return_inverse=True)
    midpoints = 0.5 * (vertices[unique[:, 0]] + vertices[unique[:, 1]])
    mid = (len(vertices) + inverse.reshape(3, -1)).T  # [F, 3]: ab, bc, ca
    a, b, c = faces.T
    ab, bc, ca = mid.T
    new_faces = np.concatenate(
        [
            np.stack([a, ab, ca], axis=1),
            np.stack([b, bc, ab], axis=1),
            np.stack([c, ca, bc], axis=1),
            np.stack([ab, bc, ca], axis=1),
        ]
    )
    return np.concatenate([vertices, midpoints]), new_faces


def _unit_icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit-sphere vertices `[10·4^n + 2, 3]` and CCW faces `[20·4^n, 3]` (float64)."""
    if subdivisions < 0:
        raise ValueError(f"icosphere(subdivisions=...) must be >= 0; got {subdivisions}")
    vertices = _ICOSAHEDRON_VERTICES / np.linalg.norm(_ICOSAHEDRON_VERTICES, axis=1, keepdims=True)
    faces = _ICOSAHEDRON_FACES
    for _ in range(subdivisions):
        vertices, faces = _subdivide(vertices, faces)
        vertices = vertices / np.linalg.norm(vertices, axis=1, keepdims=True)
    return vertices, faces


def icosphere(
    subdivisions: int = 3, radius: float = 1.0, *, dtype: DTypeLike = jnp.float32
) -> Mesh:
    """A geodesic sphere centred at the origin: a subdivided icosahedron.

    `20·4^n` faces and `10·4^n + 2` vertices for `n = subdivisions` (1,280 faces at
    n = 3, 20,480 at n = 5); every vertex lies exactly on the sphere of the given `radius`.
    """
    vertices, faces = _unit_icosphere(subdivisions)
    return _finish(radius * vertices, faces, dtype)


def cube(size: float = 2.0, *, dtype: DTypeLike = jnp.float32) -> Mesh:
    """An axis-aligned cube of edge length `size` centred at the origin: 12 triangles.

    Each of the 6 sides has its own 4 vertices (24 vertices in all, every corner duplicated
    three times), so the uniform vertex normals equal the side's face normal and flat shading
    and Gouraud/Phong shading both show crisp edges. The surface is geometrically closed
    (watertight once coincident vertices are merged), but not index-connected across sides.
    """
    h = 0.5 * size
    vertices, faces = [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            u = np.zeros(3)
            u[(axis + 1) % 3] = 1.0
            v = np.cross(n, u)  # (u, v, n) is right-handed, so u → v turns CCW about n
            base = len(vertices)
            for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                vertices.append(h * (n + du * u + dv * v))
            faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return _finish(np.array(vertices), np.array(faces), dtype)


def torus(
    major_radius: float = 1.0,
    minor_radius: float = 0.3,
    major_segments: int = 32,
    minor_segments: int = 16,
    *,
    dtype: DTypeLike = jnp.float32,
) -> Mesh:
    """A ring torus around the z axis, centred at the origin.

    Vertex `(i, j)` is `((R + r cos φ) cos θ, (R + r cos φ) sin θ, r sin φ)` with
    `θ = 2πi / major_segments`, `φ = 2πj / minor_segments`: `major_segments ·
    minor_segments` vertices (no seam duplicates, so the mesh is watertight) and twice as
    many faces.
    """
    if not 0 < minor_radius < major_radius:
        raise ValueError(
            f"torus needs 0 < minor_radius < major_radius; got minor_radius={minor_radius}, "
            f"major_radius={major_radius}"
        )
    if major_segments < 3 or minor_segments < 3:
        raise ValueError(
            f"torus needs at least 3 segments each way; got major_segments={major_segments}, "
            f"minor_segments={minor_segments}"
        )
    theta = 2 * np.pi * np.arange(major_segments) / major_segments
    phi = 2 * np.pi * np.arange(minor_segments) / minor_segments
    t, p = np.meshgrid(theta, phi, indexing="ij")  # [major, minor]
    ring = major_radius + minor_radius * np.cos(p)
    vertices = np.stack([ring * np.cos(t), ring * np.sin(t), minor_radius * np.sin(p)], axis=-1)
    i, j = np.meshgrid(np.arange(major_segments), np.arange(minor_segments), indexing="ij")
    i1, j1 = (i + 1) % major_segments, (j + 1) % minor_segments

    def idx(a, b):
        return (a * minor_segments + b).ravel()

    # ∂p/∂θ × ∂p/∂φ points outward, so (i, j) → (i+1, j) → (i+1, j+1) → (i, j+1) is CCW.
    a, b, c, d = idx(i, j), idx(i1, j), idx(i1, j1), idx(i, j1)
    faces = np.concatenate([np.stack([a, b, c], axis=1), np.stack([a, c, d], axis=1)])
    return _finish(vertices.reshape(-1, 3), faces, dtype)


def _bump(directions: np.ndarray, centre, width: float) -> np.ndarray:
    """Smooth bump on the unit sphere: `exp(−(1 − d·c) / width)`, 1 at `c`."""
    c = np.asarray(centre, dtype=np.float64)
    return np.exp(-(1.0 - directions @ (c / np.linalg.norm(c))) / width)


def default_object(*, dtype: DTypeLike = jnp.float32) -> Mesh:
    """The asymmetric demo object for renders and pose fitting: 1,280 faces, 642 vertices.

    A level-3 icosphere is deformed by smooth, orientation-preserving, injective maps, so it
    stays closed, consistently wound and CCW-outward, and does not fold onto itself:

    1. radial bumps `r(d) = 1 + Σ a_k exp(−(1 − d·c_k)/w_k)` at four unrelated directions
       (a big lobe, a nose, a dent, a small knob) — the surface stays star-shaped;
    2. an anisotropic scale `(1.0, 0.78, 0.6)`, so the three principal moments differ;
    3. a twist about z (angle `0.5·z`) and a bend `x += 0.3·z²`.

    The result is centred on its volume centroid and scaled so that its farthest vertex is at
    distance 0.95 (it fits in the unit ball). It has no rotational or mirror symmetry.
    Vertex colours are smooth sinusoids of the undeformed direction (different per channel,
    values in [0.08, 0.92]), so colour varies over the surface and also constrains the pose.
    """
    d, faces = _unit_icosphere(3)
    radius = (
        1.0
        + 0.35 * _bump(d, (0.8, 0.3, 0.5), 0.15)
        + 0.55 * _bump(d, (-0.4, 0.9, -0.2), 0.04)
        - 0.25 * _bump(d, (-0.3, -0.5, 0.8), 0.08)
        + 0.30 * _bump(d, (0.1, -0.7, -0.7), 0.03)
    )
    p = radius[:, None] * d * np.array([1.0, 0.78, 0.6])
    angle = 0.5 * p[:, 2]
    cos, sin = np.cos(angle), np.sin(angle)
    x, y, z = p.T
    p = np.stack([cos * x - sin * y + 0.3 * z**2, sin * x + cos * y, z], axis=1)
    p = p - _volume_centroid(p, faces)
    p = p * (0.95 / np.linalg.norm(p, axis=1).max())

    colors = np.stack(
        [
            0.5 + 0.42 * np.sin(2.3 * d[:, 0] + 0.9 * d[:, 1] + 0.4),
            0.5 + 0.42 * np.sin(1.9 * d[:, 1] - 1.3 * d[:, 2] + 1.1),
            0.5 + 0.42 * np.sin(2.6 * d[:, 2] + 1.1 * d[:, 0] - 0.6),
        ],
        axis=1,
    )
    return _finish(p, faces, dtype, colors=colors)


def _volume_centroid(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Centroid of the solid bounded by a closed CCW mesh (signed tetrahedra from the origin)."""
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    vol = np.einsum("ij,ij->i", v0, np.cross(v1, v2)) / 6.0
    return (vol[:, None] * (v0 + v1 + v2) / 4.0).sum(axis=0) / vol.sum()
